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
        GRID, GRID, fields, {"config": "[scene]\nn_particles = 1015\n", "wall_time_s": 1.0}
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
