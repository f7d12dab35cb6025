"""The sweep report: seed statistics, additivity (Eq. 7), Table 1, summary keys."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cdjax import report

GRID = np.array([0.0, 0.1, 0.2, 0.3, 0.5, 1.0])


def synthetic(interaction: float = 0.0, n_seeds: int = 4) -> report.SweepData:
    """E = 0.54 + 0.18 f(μ_t) + 0.08 f(μ_n) + c μ_t μ_n + seed offset (shared by all points)."""
    f = 1.0 - np.exp(-GRID / 0.15)
    f = f / f[-1]
    seeds = 0.01 * np.arange(n_seeds)
    e = (
        0.54
        + 0.18 * f[:, None, None]
        + 0.08 * f[None, :, None]
        + interaction * GRID[:, None, None] * GRID[None, :, None]
        + seeds[None, None, :]
    )
    shape = e.shape
    fields = {
        "porosity": e,
        "blocked": np.ones(shape, bool),
        "sigma_zz": np.ones(shape),
        "sigma_zz_plus": 1.5 + 0.1 * np.arange(n_seeds)[None, None, :] * np.ones(shape),
        "sigma_zz_minus": -0.5 * np.ones(shape),
    }
    return report.SweepData(
        (("mu_t",), ("mu_n",)),
        {"mu_t": GRID, "mu_n": GRID},
        fields,
        {"config": "[scene]\nn_particles = 1015\n", "wall_time_s": 1.0},
    )


def test_additive_porosity_has_zero_defect_and_paired_seeds_cancel():
    s = report.summary(synthetic())
    assert s["E_00"] == pytest.approx(0.54 + 0.015)
    assert s["E1_10"] == pytest.approx(0.18) and s["E1_10_sem"] == pytest.approx(0.0, abs=1e-12)
    assert s["E1_01"] == pytest.approx(0.08)
    assert s["ratio_rolling_torsion"] == pytest.approx(0.18 / 0.08)
    assert s["additivity_max_abs_dE"] == pytest.approx(0.0, abs=1e-12)
    f = 1.0 - np.exp(-GRID / 0.15)
    f = f / f[-1]
    assert s["saturation_rolling"] == pytest.approx(0.18 * (1 - f[4]))
    assert s["n_seeds"] == 4 and s["n_particles"] == 1015 and s["all_blocked"]
    # E_00's SEM is the seed spread: offsets 0, .01, .02, .03
    assert s["E_00_sem"] == pytest.approx(np.std([0, 0.01, 0.02, 0.03], ddof=1) / 2)


def test_interaction_term_shows_in_the_additivity_defect():
    c = 0.02
    rows = report.additivity(synthetic(interaction=c))
    assert len(rows) == 25
    for r in rows:
        assert r["dE"] == pytest.approx(c * r["mu_t"] * r["mu_n"])
    s = report.summary(synthetic(interaction=c))
    assert s["additivity_max_abs_dE"] == pytest.approx(c)
    assert s["additivity_mean_dE"] == pytest.approx(c * np.mean(GRID[1:]) ** 2)


def test_table1_rows_and_files(tmp_path):
    data = synthetic()
    rows = report.table1(data)
    assert len(rows) == 8
    r = next(r for r in rows if (r["mu_t"], r["mu_n"]) == (0.0, 1.0))
    assert r["paper"] == {"sigma_zz": 1.0, "sigma_zz_plus": 1.9, "sigma_zz_minus": -0.9}
    assert r["sigma_zz_plus"] == pytest.approx(1.65)
    text = report.table1_markdown(data)
    assert text.count("\n| ") == 9  # header + 8 rows
    # JSON without NaN (one seed: SEMs are null)
    one = report.summary(synthetic(n_seeds=1))
    json.dumps(one, allow_nan=False)
    assert one["E_00_sem"] is None


#: A three-axis grid as the sliding study's: μ × six zipped (μ_t, μ_n) pairs × seeds.
MU = np.array([0.0, 0.3, 1.0])
PAIRS = np.array([(0.0, 0.0), (0.3, 0.0), (0.0, 0.3), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)])


def synthetic_3d(c: float, d: float, n_seeds: int = 3) -> report.SweepData:
    """E = 0.5 + 0.1 μ + 0.2 μ_t + 0.05 μ_n + c μ (μ_t + μ_n) + d μ_t μ_n + seed offset."""
    mu = MU[:, None, None]
    t, n = PAIRS[None, :, 0, None], PAIRS[None, :, 1, None]
    e = 0.5 + 0.1 * mu + 0.2 * t + 0.05 * n + c * mu * (t + n) + d * t * n + 0.01 * np.arange(n_seeds)
    shape = e.shape
    fields = {"porosity": e, "blocked": np.ones(shape, bool)}
    for name in ("sigma_zz", "sigma_zz_plus", "sigma_zz_minus"):
        fields[name] = np.ones(shape)
    return report.SweepData(
        (("mu",), ("mu_t", "mu_n")),
        {"mu": MU, "mu_t": PAIRS[:, 0], "mu_n": PAIRS[:, 1]},
        fields,
        {"config": "[scene]\nn_particles = 1015\n", "wall_time_s": 1.0},
    )


def test_interaction_of_two_axes_is_the_mixed_second_difference():
    c, d = 0.04, -0.02
    data = synthetic_3d(c, d)
    (pair,) = report.interactions(data)
    assert (pair["a"], pair["b"]) == ("mu", "mu_t,mu_n")
    assert pair["reference"] == {"mu": 0.0, "mu_t": 0.0, "mu_n": 0.0}
    assert len(pair["rows"]) == 2 * 5  # μ past its reference × pairs past (0, 0)
    for r in pair["rows"]:
        mu, t, n = r["mu"], r["mu_t"], r["mu_n"]
        assert r["E1_a"] == pytest.approx(0.1 * mu)
        assert r["E1_b"] == pytest.approx(0.2 * t + 0.05 * n + d * t * n)
        assert r["dE"] == pytest.approx(c * mu * (t + n))
        assert r["dE_sem"] == pytest.approx(0.0, abs=1e-12)  # the seed offset cancels
    # Eq. (7) inside each μ slice of the zipped pairs: only (1, 1) has both partners
    rows = report.additivity(data)
    assert [(r["mu"], r["mu_t"], r["mu_n"]) for r in rows] == [(m, 1.0, 1.0) for m in MU]
    for r in rows:
        assert r["dE"] == pytest.approx(d)
    # the Fig. 5 headline numbers need (μ_t, μ_n) to fix the point: here μ does not
    s = report.summary(data)
    assert s["E_00"] is None and s["axes"] == ["mu", "mu_t,mu_n"]
    assert len(s["points"]) == 18 and s["points"][7]["mu"] == 0.3 and s["points"][7]["mu_t"] == 0.3
    assert s["points"][7]["porosity"] == pytest.approx(0.5 + 0.03 + 0.06 + c * 0.09 + 0.01)


def test_nd_report_files(tmp_path):
    written = report.report_data(synthetic_3d(0.04, 0.0), tmp_path)
    assert sorted(p.name for p in written) == [
        "additivity.md",
        "grid.png",
        "interactions.md",
        "points.md",
        "summary.json",
    ]
    assert (tmp_path / "points.md").read_text().count("\n| ") == 19  # header + 18 points
    json.loads((tmp_path / "summary.json").read_text())
