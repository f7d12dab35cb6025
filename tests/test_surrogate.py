"""The derivative-free surrogate fit (cdjax.fit.surrogate): curves out of a sweep's grid,
interpolation to the target, confirmation, unreachable targets with their reason."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cdjax import InputError, report
from cdjax.fit import surrogate

GRID = np.array([0.0, 0.1, 0.2, 0.5, 1.0, 2.0])


def rolling(x: np.ndarray) -> np.ndarray:
    """A saturating curve like E(μ_t, 0): 0.66 + 0.2 (1 − e^(−3x))."""
    return 0.66 + 0.2 * (1.0 - np.exp(-3.0 * np.asarray(x, float)))


def _curve(e: np.ndarray, spread: float = 0.004) -> surrogate.Curve:
    offsets = spread * np.array([-1.0, 1.0, -0.5, 0.5])  # four deposits, mean zero
    return surrogate.Curve(GRID, e[:, None] + offsets[None, :], np.ones((len(GRID), 4), bool))


def test_crossing_interpolates_between_the_bracketing_neighbours() -> None:
    e = 0.6 + 0.2 * GRID  # linear: interpolation is exact
    sem = np.zeros_like(e)
    assert surrogate.crossing(GRID, e, sem, 0.7, "mu_t").value == pytest.approx(0.5)
    assert surrogate.crossing(GRID, e, sem, 0.75, "mu_t").value == pytest.approx(0.75)
    assert surrogate.crossing(GRID, e, sem, 0.6, "mu_t").value == 0.0  # a grid value hit exactly
    assert surrogate.crossing(GRID, e, sem, 1.0, "mu_t").value == 2.0
    # a noisy plateau crossed three times: the first crossing, and the message says so
    noisy = np.array([0.70, 0.72, 0.731, 0.729, 0.7305, 0.732])
    c = surrogate.crossing(GRID, noisy, sem, 0.730, "mu_n")
    assert c.value == pytest.approx(0.1 + 0.1 * 0.010 / 0.011) and "3 times" in c.message


def test_targets_out_of_the_grid_are_unreachable_with_their_reason() -> None:
    e = rolling(GRID)
    low = surrogate.crossing(GRID, e, np.full(6, 0.003), 0.60, "mu_t")
    assert not low.reachable and np.isnan(low.value)
    assert "lowest mean porosity on the grid, 0.6600" in low.message and "mu_t = 0" in low.message
    plateau = np.array([0.66, 0.69, 0.71, 0.73, 0.735, 0.733])  # the torsion curve: maximum inside
    high = surrogate.crossing(GRID, plateau, np.full(6, 0.003), 0.80, "mu_n")
    assert not high.reachable and "highest mean porosity on the grid, 0.7350" in high.message
    assert "saturates inside the grid" in high.message and "mu_n = 1" in high.message


def test_a_grid_value_within_tolerance_is_the_answer_and_bad_tables_are_refused() -> None:
    """A target just past the grid's end but within tolerance of it (bisection accepts an
    end the same way), or met at an inner grid value: converged, no confirming batch."""
    e = np.array([0.60, 0.62, 0.64, 0.66, 0.68, 0.695])

    def confirm(x: float) -> np.ndarray:
        raise AssertionError("no confirming batch expected")

    r = surrogate.fit(_curve(e), ("mu_t",), 0.70, 0.006, confirm)
    assert r.status == "converged" and r.value == 2.0 and r.confirm_simulations == 0
    assert "on the grid" in r.message
    r = surrogate.fit(_curve(e), ("mu_t",), 0.641, 0.005, confirm)
    assert r.status == "converged" and r.value == pytest.approx(0.2)
    with pytest.raises(InputError, match="ascending"):
        surrogate.crossing(GRID[::-1], e, e, 0.65, "mu_t")
    with pytest.raises(InputError, match="finite"):
        surrogate.crossing(GRID, np.array([0.6, np.nan, 0.8, 0.8, 0.8, 0.8]), e, 0.7, "mu_t")
    with pytest.raises(InputError, match="tolerance must be > 0"):
        surrogate.fit(_curve(e), ("mu_t",), 0.70, 0.0, confirm)
    with pytest.raises(InputError, match="confirmations must be >= 1"):
        surrogate.fit(_curve(e), ("mu_t",), 0.70, 0.006, confirm, confirmations=0)


def test_surrogate_fit_converges_on_a_curved_objective() -> None:
    """Linear interpolation on the grid misses a curved E(μ_t); the confirmed points join
    the table until one is within tolerance.  Confirmation batches are counted."""
    calls = []

    def confirm(x: float) -> np.ndarray:
        calls.append(x)
        return rolling(np.array([x]))[0] + 0.004 * np.array([-1.0, 1.0, -0.5, 0.5])

    target = 0.78
    exact = -np.log(1.0 - (target - 0.66) / 0.2) / 3.0  # 0.3054
    r = surrogate.fit(_curve(rolling(GRID)), ("mu_t",), target, 0.002, confirm, confirmations=4)
    assert r.status == "converged", r.message
    assert abs(rolling(np.array([r.value]))[0] - target) <= 0.002
    assert r.value == pytest.approx(exact, abs=0.02)
    assert len(calls) >= 2  # the first interpolation (between 0.2 and 0.5) misses by > 0.002
    assert r.grid_simulations == 24 and r.confirm_simulations == 4 * len(calls)
    assert r.simulations == 24 + 4 * len(calls)
    # one batch allowed and it misses: not converged, the miss named
    r1 = surrogate.fit(_curve(rolling(GRID)), ("mu_t",), target, 0.0001, confirm, confirmations=1)
    assert r1.status == "not converged" and "1 batch(es)" in r1.message
    # unreachable: decided on the grid alone, no confirming batch
    calls.clear()
    r2 = surrogate.fit(_curve(rolling(GRID)), ("mu_t",), 0.62, 0.005, confirm)
    assert r2.status == "unreachable" and r2.confirm_simulations == 0 and not calls
    with pytest.raises(InputError, match="target porosity"):
        surrogate.fit(_curve(rolling(GRID)), ("mu_t",), 1.5, 0.005, confirm)


def test_curve_takes_the_free_value_out_of_a_zipped_grid() -> None:
    """The fit scene's grid (configs/fit-grid.toml): μ_t alone, μ_n alone and μ_t = μ_n
    zipped into one axis; a μ_t-only grid with μ_n from [law]."""
    g = [0.0, 0.5, 1.0]
    mu_t = np.array([*g, 0.0, 0.0, 0.5, 1.0])
    mu_n = np.array([0.0, 0.0, 0.0, 0.5, 1.0, 0.5, 1.0])
    e = 0.6 + 0.2 * mu_t + 0.1 * mu_n
    fields = {"porosity": e[:, None] + np.array([0.0, 0.01]), "blocked": np.ones((7, 2), bool)}
    config = "[scene]\nn_particles = 24\n[law]\nmu = 0.3\nmu_t = 0.0\nmu_n = 0.0\n"
    data = report.SweepData((("mu_t", "mu_n"),), {"mu_t": mu_t, "mu_n": mu_n}, fields, {"config": config})
    c = surrogate.curve(data, ("mu_t",), {"mu_n": 0.0})
    assert c.values.tolist() == g and c.mean == pytest.approx(0.6 + 0.2 * np.array(g) + 0.005)
    c = surrogate.curve(data, ("mu_n",), {"mu_t": 0.0})
    assert c.values.tolist() == g and c.mean == pytest.approx(0.605 + 0.1 * np.array(g))
    c = surrogate.curve(data, ("mu_t", "mu_n"))  # the diagonal, (0, 0) included
    assert c.values.tolist() == g and c.mean == pytest.approx(0.605 + 0.3 * np.array(g))
    assert c.sem == pytest.approx(0.005)
    with pytest.raises(InputError, match="several points"):
        surrogate.curve(data, ("mu_t",))  # (0, 0), (0, 0.5), (0, 1): μ_n not fixed
    with pytest.raises(InputError, match="d_coh is not gridded"):
        surrogate.curve(data, ("d_coh",))
    with pytest.raises(InputError, match=r"is 0\.3 in its config"):
        surrogate.curve(data, ("mu_t",), {"mu": 0.5})
    with pytest.raises(InputError, match="no value of"):
        surrogate.curve(data, ("mu_t",), {"f_coh": 1.0})  # not in this (short) config
    # a scene not blocked (cut at rest.max_time) or without a result: refused, named
    cut = dict(fields, blocked=fields["blocked"].copy())
    cut["blocked"][1, 0] = False
    unfinished = report.SweepData(data.axes, data.values, cut, data.attrs)
    with pytest.raises(InputError, match=r"mu_t = 0.5 are not all blocked"):
        surrogate.curve(unfinished, ("mu_t",), {"mu_n": 0.0})
    with pytest.raises(InputError, match="at least 2 values"):
        surrogate.curve(data, ("mu_t",), {"mu_n": 0.3})
    only_t = report.SweepData(
        (("mu_t",),), {"mu_t": np.array(g)}, {k: v[:3] for k, v in fields.items()}, {"config": config}
    )
    assert surrogate.curve(only_t, ("mu_t",), {"mu_n": 0.0}).values.tolist() == g


def test_the_fit_grid_runs_on_the_fit_objectives_deposits() -> None:
    """configs/fit-grid.toml is the surrogate grid of configs/fit.toml: the same scene,
    deposits, law (but the gridded thresholds), load, solver and rest criterion, and the
    fit objective's deposits."""
    from cdjax import config as cfgmod
    from cdjax import fit, sweep

    f, _ = cfgmod.load(fit.FitConfig, "configs/fit.toml", [])
    g, _ = cfgmod.load(sweep.SweepConfig, "configs/fit-grid.toml", [])
    for section in ("scene", "deposit", "piston", "solver", "output"):
        assert getattr(f, section) == getattr(g, section), section
    assert dataclasses.replace(f.law, mu_t=0.0, mu_n=0.0) == g.law
    assert g.sweep.seeds == f.fit.seeds
    assert dataclasses.replace(g.rest, max_time=f.rest.max_time) == f.rest
    # the paper's areal density and load per piston mass
    lx, ly = f.scene.box
    assert f.scene.n_particles / (lx * ly) == pytest.approx(1015 / 625, rel=0.002)
    assert f.piston.pressure * lx * ly / f.piston.mass == pytest.approx(0.0025 * 625 / 1000)
    values = {(p["mu_t"], p["mu_n"]) for p in sweep.grid_points(g)}
    line = (0.0, 0.1, 0.2, 0.3, 0.5, 1.0, f.fit.upper)
    assert values == {(x, 0.0) for x in line} | {(0.0, x) for x in line} | {(x, x) for x in line}
