"""The grid surrogate of several free values (cdjax.fit.surface) on tables with known
answers: exact on a linear surface, corrected by its confirmations on a curved one, and
its verdicts (unreachable within the box, undetermined along a ridge)."""

from __future__ import annotations

import numpy as np
import pytest

from cdjax import InputError, fit
from cdjax.fit import surface
from cdjax.io import SweepData

AXES = (np.array([0.0, 0.25, 0.5, 1.0, 2.0]), np.array([0.0, 0.5, 1.0, 2.0]))
#: Per-deposit scatter about the seed means, 8 deposits: ±0.003 in the sign patterns of rows
#: 1… of an 8 × 8 Hadamard matrix — zero mean and uncorrelated across load points, so the
#: seed means are exact and the deposits' covariance is diagonal (0.003² per target).
NOISE = 0.003 * np.array([[(-1.0) ** bin(i & j).count("1") for j in range(8)] for i in range(1, 8)])


def _table(outcome) -> surface.Table:
    """The (T,) outcomes ``outcome(θ)`` at every node of AXES, 8 deposits each (NOISE)."""
    nodes = np.stack(np.meshgrid(*AXES, indexing="ij"), -1)  # (5, 4, 2)
    means = np.moveaxis(np.array([[outcome(x) for x in row] for row in nodes]), -1, 0)  # (T, 5, 4)
    noise = NOISE[: means.shape[0]].reshape(-1, 1, 1, 8)
    return surface.Table(AXES, means[..., None] + noise, n_points=means.shape[0])


def _confirming(outcome, calls: list[np.ndarray]):
    def confirm(theta: np.ndarray) -> np.ndarray:
        calls.append(theta.copy())
        out = np.asarray(outcome(theta))
        return out[:, None] + NOISE[: len(out)]

    return confirm


SLOPE = np.array([[0.20, 0.08], [0.18, 0.06], [0.12, 0.05], [0.05, 0.03]])
OFFSET = np.array([0.70, 0.66, 0.58, 0.48])
NAMES = ["mu_t", "mu_n"]


def test_a_linear_curve_is_fitted_exactly_with_one_confirmation() -> None:
    """At tolerances 0.0005 the targets pin (μ_t, μ_n) down; at 0.002 they are met over
    μ_n ± 0.18 (the curves' rows are nearly parallel): undetermined, with the acceptable
    region of the lattice equal to the linear model's tolerance polytope's bounding box
    (:func:`cdjax.fit.acceptable_region`, a linear program) to two lattice spacings."""
    truth = np.array([0.4, 0.7])

    def linear(x: np.ndarray) -> np.ndarray:
        return OFFSET + SLOPE @ x

    loose = surface.fit(_table(linear), NAMES, linear(truth), np.full(4, 0.002), _confirming(linear, []))
    exact = fit.acceptable_region(np.zeros(4), np.full(4, 0.002), SLOPE, truth, 2.0)
    assert loose.status == "undetermined" and "within its tolerance over mu_t 0.33…0.47" in loose.message
    # (a thin polytope's corners fall between lattice points: two spacings of 0.01)
    assert loose.region.low == pytest.approx(exact.low, abs=0.02)
    assert loose.region.high == pytest.approx(exact.high, abs=0.02)
    assert exact.half_width[1] > 0.1 > loose.determination.worst
    calls: list[np.ndarray] = []
    r = surface.fit(
        _table(linear), ["mu_t", "mu_n"], linear(truth), np.full(4, 0.0005), _confirming(linear, calls)
    )
    assert r.status == "converged", r.message
    assert (
        np.all(r.region.half_width <= 0.1)
        and np.all(r.region.low <= truth)
        and np.all(truth <= r.region.high)
    )
    assert r.values == pytest.approx(truth, abs=1e-4)
    assert len(calls) == 1 and r.confirm_simulations == 4 * 8
    assert r.grid_simulations == 5 * 4 * 4 * 8  # nodes × loads × deposits
    # the sampling error: the deposits' scatter through the slopes (4 targets, 2 values)
    sigma = np.cov(NOISE[:4]) / 8
    expected = np.sqrt(np.diag(np.linalg.pinv(SLOPE.T @ np.linalg.pinv(sigma) @ SLOPE)))
    assert r.determination is not None and r.determination.sem == pytest.approx(expected, rel=1e-6)


def test_confirmations_correct_a_coarse_grid_on_a_curved_surface() -> None:
    """Saturating porosities c_k + a_k(1 − e^(−2μ_t)) + b_k(1 − e^(−μ_n)), rolling the
    stronger at low load, torsion at high load: the multilinear interpolant between
    nodes 0.25–1 apart misses by up to ~0.01; the bias-corrected minimisation meets every
    target within 0.002 by the third confirmation."""
    a, b = np.array([0.25, 0.2, 0.12, 0.05]), np.array([0.03, 0.05, 0.08, 0.1])

    def curved(x: np.ndarray) -> np.ndarray:
        return OFFSET + a * (1 - np.exp(-2 * x[0])) + b * (1 - np.exp(-x[1]))

    truth = np.array([0.35, 0.8])
    calls: list[np.ndarray] = []
    tol = np.full(4, 0.002)
    r = surface.fit(_table(curved), ["mu_t", "mu_n"], curved(truth), tol, _confirming(curved, calls))
    assert r.status in ("converged", "undetermined"), r.message
    assert np.all(np.abs(curved(r.values) - curved(truth)) <= tol)
    assert 1 < len(calls) <= 3


def test_targets_outside_the_grids_reach_are_unreachable_after_one_confirmation() -> None:
    def linear(x: np.ndarray) -> np.ndarray:
        return OFFSET + SLOPE @ x

    calls: list[np.ndarray] = []
    target = linear(np.array([0.4, 0.7])) + np.array([0.05, 0.0, 0.0, -0.05])  # no θ gives it
    r = surface.fit(_table(linear), ["mu_t", "mu_n"], target, np.full(4, 0.005), _confirming(linear, calls))
    assert r.status == "unreachable" and len(calls) == 1
    assert "target 0 off by" in r.message and "target 3 off by" in r.message
    confirm = _confirming(linear, calls)
    with pytest.raises(InputError, match="confirmations must be >= 1"):
        surface.fit(_table(linear), ["mu_t", "mu_n"], target, np.full(4, 0.005), confirm, confirmations=0)
    with pytest.raises(InputError, match="determined must be > 0"):
        surface.fit(_table(linear), ["mu_t", "mu_n"], target, np.full(4, 0.005), confirm, determined=0.0)
    with pytest.raises(InputError, match="one target and one tolerance per row"):
        surface.fit(_table(linear), ["mu_t", "mu_n"], target, np.full(3, 0.005), confirm)


def test_a_ridge_of_equal_curves_is_undetermined() -> None:
    slope = np.outer([0.20, 0.18, 0.12, 0.05], [1.0, 2.0])

    def ridge(x: np.ndarray) -> np.ndarray:
        return OFFSET + slope @ x

    calls: list[np.ndarray] = []
    r = surface.fit(
        _table(ridge),
        ["mu_t", "mu_n"],
        ridge(np.array([0.4, 0.3])),
        np.full(4, 0.002),
        _confirming(ridge, calls),
    )
    assert r.status == "undetermined", r.message
    assert "mu_t" in r.message and "mu_n" in r.message


def test_a_second_distant_answer_that_the_local_jacobian_cannot_see_is_undetermined() -> None:
    """Outcomes that depend on μ_n through (μ_n − 1)²: (0.4, 0.5) and (0.4, 1.5) give the
    same curve, yet at either the Jacobian is regular (rows (a_k, ∓b_k), differing
    ratios) and the sampling error small — a curved ridge.  The acceptable region over
    the grid's box spans both (on the interpolant, whose nodes at μ_n = 1, 2 put the mirror
    point at 1.25): undetermined."""
    a, b = np.array([0.2, 0.15, 0.1, 0.05]), np.array([0.02, 0.05, 0.1, 0.15])

    def folded(x: np.ndarray) -> np.ndarray:
        return OFFSET + a * x[0] + b * (x[1] - 1.0) ** 2

    truth = np.array([0.4, 0.5])
    r = surface.fit(
        _table(folded), ["mu_t", "mu_n"], folded(truth), np.full(4, 0.002), _confirming(folded, [])
    )
    assert r.determination.worst < 0.1  # the local check alone would call it determined
    assert r.region.low[1] <= 0.5 and r.region.high[1] >= 1.2
    assert r.status == "undetermined" and "a ridge of acceptable values" in r.message, r.message


def test_table_reads_a_sweep_of_the_free_values_times_the_load_points() -> None:
    mu_t, mu_n = np.array([0.0, 1.0]), np.array([0.0, 0.5, 1.0])
    pressure, dt = np.array([0.0025, 0.01]), np.array([0.2, 0.1])
    porosity = 0.6 + mu_t[:, None, None, None] * 0.1 + mu_n[None, :, None, None] * 0.05
    porosity = porosity - pressure[None, None, :, None] * 10 + NOISE[0, :4]  # (2, 3, 2, 4)
    data = SweepData(
        axes=(("mu_t",), ("mu_n",), ("pressure", "dt")),
        values={"mu_t": mu_t, "mu_n": mu_n, "pressure": pressure, "dt": dt},
        fields={
            "porosity": porosity,
            "blocked": np.ones_like(porosity, bool),
            "steps": np.full(porosity.shape, 10.0),
        },
        attrs={"config": ""},
    )
    targets = fit.Targets(porosity=[0.7, 0.6], loads={"pressure": [0.01, 0.0025], "dt": [0.1, 0.2]})
    t = surface.table(data, [("mu_t",), ("mu_n",)], targets)
    assert t.outcomes.shape == (2, 2, 3, 4)
    np.testing.assert_array_equal(t.outcomes[0], porosity[:, :, 1])  # the first load point: p = 0.01
    np.testing.assert_array_equal(t.outcomes[1], porosity[:, :, 0])
    assert t.simulations == 2 * 3 * 2 * 4
    with pytest.raises(InputError, match="not gridded"):
        surface.table(data, [("mu_t",), ("d_coh",)], targets)
    with pytest.raises(InputError, match="no \\(single\\) scene group"):
        surface.table(
            data, [("mu_t",), ("mu_n",)], fit.Targets(porosity=[0.7, 0.6], loads={"pressure": [0.01, 0.04]})
        )
    data.fields["blocked"][1, 2, 0, 3] = False
    with pytest.raises(InputError, match="not all blocked"):
        surface.table(data, [("mu_t",), ("mu_n",)], targets)
