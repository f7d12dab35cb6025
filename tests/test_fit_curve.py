"""Fits to a compaction curve (targets at several loads): the scenes of each load point,
Gauss–Newton with pathwise and with secant-only Jacobians on objectives with known
answers, the verdicts (converged, unreachable at the least-squares point, undetermined
along the named direction), the fit file and the command line."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scenes import SMALL_FIT

from cdjax import InputError, fit, io
from cdjax import config as cfgmod
from cdjax.cli import main
from cdjax.model import State

SMALL = SMALL_FIT
#: Four loads F_coh/(pR²) = 1600, 400, 100, 25, with dt ∝ p^-½ above the paper's load.
LOADS = {"pressure": (6.25e-4, 2.5e-3, 1e-2, 4e-2), "dt": (0.2, 0.2, 0.1, 0.05)}
#: Per-deposit scatter about the seed means, 8 deposits: ±0.003 in the sign patterns of rows
#: 1… of an 8 × 8 Hadamard matrix — zero mean and uncorrelated across load points, so the
#: seed means are exact and the deposits' covariance is diagonal (0.003² per target).
NOISE = 0.003 * np.array([[(-1.0) ** bin(i & j).count("1") for j in range(8)] for i in range(1, 8)])


def _config(*extra: str) -> tuple[fit.FitConfig, str]:
    return cfgmod.load(fit.FitConfig, "configs/fit-small.toml", [*SMALL, *extra])


def curve(
    mean: Callable[[np.ndarray], np.ndarray],
    jacobian: Callable[[np.ndarray], np.ndarray],
    tangents_seen: list[bool] | None = None,
) -> Callable:
    """A stand-in for :func:`cdjax.fit.objective.prepared`: at load point k the porosity is
    ``mean(values)[k]`` (P,), scattered by ±0.003 over 8 deposits (NOISE); its pathwise
    derivatives are ``jacobian(values)`` (P, G) (``tangents_seen`` records whether each
    evaluator was asked for them)."""

    def prepared(config, groups, derivative=True, points=({},)):
        if tangents_seen is not None:
            tangents_seen.append(derivative)

        def evaluate(values, scenes):
            m = mean(values)
            assert len(points) == len(m)
            e = m[:, None] + NOISE[: len(m)]  # (P, S)
            s = 1.4 + 0.0 * e
            out = (e.ravel(), s.ravel())
            if not derivative:
                return out
            jac = np.repeat(jacobian(values), NOISE.shape[1], axis=0)  # (P·S, G)
            return (*out, jac, np.zeros_like(jac))

        return evaluate, None

    return prepared


def linear_curve(offset: np.ndarray, slope: np.ndarray, tangents_seen: list[bool] | None = None) -> Callable:
    """:func:`curve` with porosity ``offset[k] + slope[k] @ values`` at load point k."""
    return curve(lambda v: offset + slope @ v, lambda v: slope, tangents_seen)


def counting(prepared: Callable, calls: list[np.ndarray]) -> Callable:
    """``prepared`` whose evaluators append the values of every simulation to ``calls``."""

    def wrapped(*args, **kwargs):
        evaluate, scenes = prepared(*args, **kwargs)

        def counted(values, s):
            calls.append(values.copy())
            return evaluate(values, s)

        return counted, scenes

    return wrapped


def tangents_of(prepared: Callable, runs: list[bool], scale: float = 1.0) -> Callable:
    """``prepared`` whose evaluators append to ``runs`` whether each simulation carried
    tangents, and whose pathwise porosity derivatives are ``scale`` × the true ones."""

    def wrapped(config, groups, derivative=True, points=({},)):
        evaluate, scenes = prepared(config, groups, derivative, points)

        def scaled(values, s):
            runs.append(derivative)
            out = evaluate(values, s)
            return out if len(out) == 2 else (out[0], out[1], scale * out[2], out[3])

        return scaled, scenes

    return wrapped


def test_targets_at_several_loads_are_validated() -> None:
    free = ["mu_t", "mu_n"]
    good = fit.Targets(porosity=[0.8, 0.75, 0.7, 0.6], loads=LOADS)
    good.validate(free)
    assert good.n_points == 4 and good.points[3] == {"pressure": 0.04, "dt": 0.05}
    assert fit.Targets(porosity=0.75).points == ({},)
    bad = [
        (fit.Targets(porosity=[0.8, 0.7]), "name the load axis"),
        (fit.Targets(porosity=[0.8, 0.7], loads={"pressure": [0.01]}), "one per target"),
        (fit.Targets(porosity=[0.8, 0.7], loads={"weight": [1.0, 2.0]}), "not a grid parameter"),
        (fit.Targets(porosity=[0.8, 0.7], loads={"mu_t": [1.0, 2.0]}), "both free and a load axis"),
        (fit.Targets(porosity=[0.8, 0.7], loads={"pressure": [0.01, 0.01]}), "twice"),
        (fit.Targets(porosity=[0.8, 1.7], loads={"pressure": [0.01, 0.02]}), r"\(0, 1\)"),
        (fit.Targets(porosity=[0.8, 0.7], sigma_zz_plus=[1.0], loads={"pressure": [0.01, 0.02]}), "σ⁺_zz"),
        (
            fit.Targets(porosity=[0.8, 0.7], loads={"pressure": [0.01, 0.02]}, tolerance=[0.1] * 3),
            "tolerances",
        ),
        (fit.Targets(porosity=[0.8, 0.7], loads={"pressure": [0.01, 0.02]}, tolerance=-0.1), "> 0"),
    ]
    for targets, match in bad:
        with pytest.raises(InputError, match=match):
            targets.validate(free)
    with pytest.raises(InputError, match=r"load axis pressure\[1\] must be > 0"):
        fit.Targets(porosity=[0.8, 0.7], loads={"pressure": [0.01, -1.0]}).validate(free)
    # a load point that makes an invalid scene is refused with the scene's own message
    config, _ = _config()
    with pytest.raises(InputError, match=r"piston\.max_speed"):
        fit.build_batch(config, ({"pressure": 0.0025, "max_speed": 1e-4},))


def test_each_load_point_runs_the_same_deposits_at_its_own_load() -> None:
    config, _ = _config()
    points = ({"pressure": 0.0025, "dt": 0.1}, {"pressure": 0.01, "dt": 0.05})
    scenes = fit.build_batch(config, points)
    s = config.fit.seeds
    area = 6.0 * 6.0
    load = np.asarray(scenes.models.piston_load)
    np.testing.assert_allclose(load, np.repeat([0.0025 * area, 0.01 * area], s))
    np.testing.assert_allclose(np.asarray(scenes.models.solver.dt), np.repeat([0.1, 0.05], s))
    states: State = scenes.states
    x = np.asarray(states.position)
    np.testing.assert_array_equal(x[:s], x[s:])  # common deposits across the loads
    assert not np.array_equal(x[0], x[1])  # … and different ones across the seeds


def test_curve_fit_of_two_values_finds_the_values_that_made_it(monkeypatch: pytest.MonkeyPatch) -> None:
    """Porosities at 4 loads, linear in (μ_t, μ_n) with load-dependent slopes (rolling
    matters more at low load): Gauss–Newton meets the targets at the truth, and the
    verdict's errors are the deposits' scatter through the slopes (overdetermined).  The
    rows are nearly parallel: a tolerance of 0.002 would accept μ_n ± 0.19
    (undetermined); 0.0005 pins both within ± 0.1 (the acceptable region, which holds the truth)."""
    offset = np.array([0.70, 0.66, 0.58, 0.48])
    slope = np.array([[0.20, 0.08], [0.18, 0.06], [0.12, 0.05], [0.05, 0.03]])
    truth = np.array([0.4, 0.7])
    calls: list[np.ndarray] = []
    monkeypatch.setattr(fit.objective, "prepared", counting(linear_curve(offset, slope), calls))
    config, _ = _config("fit.optimizer='gauss-newton'", "fit.tolerance=0.0005")
    targets = fit.Targets(porosity=offset + slope @ truth, loads=LOADS)
    r = fit.fit(config, (("mu_t",), ("mu_n",)), targets, start=np.array([1.0, 0.1]))
    assert r.status == "converged", r.message
    assert np.array(list(r.fitted.values())) == pytest.approx(truth, abs=0.02)
    assert np.all(r.region.half_width <= 0.1) and np.all((r.region.low <= truth) & (truth <= r.region.high))
    # the weighted least-squares covariance of 4 targets over 2 values, SEM 0.003/√4·…
    sigma = np.cov(NOISE[:4]) / 8
    expected = np.sqrt(np.diag(np.linalg.pinv(slope.T @ np.linalg.pinv(sigma) @ slope)))
    assert r.determination is not None
    assert r.determination.sem == pytest.approx(expected, rel=0.3)
    assert r.simulations == 4 * 8 * len(calls)  # every load point × deposit of every evaluation
    # the linear region is checked beyond its faces along its widest value, and holds
    checks = [st for st in r.steps if st.kind == "region check"]
    assert 1 <= len(checks) <= 2 and r.steps[-1].kind == "" and "targets missed at" in r.message
    assert not any(fit.residuals.met(st, targets, config.fit) for st in checks)


#: Porosity linear in μ_t and in μ_n up to a knee at μ_n = 0.45, a tenth as steep beyond
#: (smoothly, over ≈ 0.03): as the fit scene's porosity saturates in μ_n above ≈ 0.4.
KNEE = (
    np.array([0.70, 0.66, 0.58, 0.48]),
    np.array([0.20, 0.15, 0.10, 0.05]),
    np.array([0.10, 0.12, 0.14, 0.16]),
)


def _knee(values: np.ndarray) -> np.ndarray:
    offset, a, b = KNEE
    mu_n = values[1]
    return offset + a * values[0] + b * (mu_n - 0.9 * 0.03 * np.logaddexp(0.0, (mu_n - 0.45) / 0.03))


def _knee_jacobian(values: np.ndarray) -> np.ndarray:
    _, a, b = KNEE
    return np.stack([a, b * (1.0 - 0.9 / (1.0 + np.exp(-(values[1] - 0.45) / 0.03)))], axis=1)


def test_a_curve_that_saturates_beyond_the_linear_region_is_undetermined(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Targets of the knee curve at the truth (0.3, 0.6), tolerance 0.005, from (0.8, 0.1):
    the secant fit meets them at μ_n ≈ 0.47, just above the knee, where its secant plane
    still leans on the steep side — its linear region (μ_n 0.44…0.56, ± < 0.1) would call
    the values determined and leave the truth out.  Checked by simulation beyond the
    region's faces along μ_n, the targets are met above it again and again (the curve is
    flat there): "undetermined", the region widened past ± fit.determined to hold the
    truth, and concluding the fit again from its steps re-simulates nothing."""
    calls: list[np.ndarray] = []
    monkeypatch.setattr(fit.objective, "prepared", counting(curve(_knee, _knee_jacobian), calls))
    targets = fit.Targets(porosity=_knee(np.array([0.3, 0.6])), loads=LOADS)
    groups, start = (("mu_t",), ("mu_n",)), np.array([0.8, 0.1])
    runs = {}
    for check in ("0", "2"):
        config, _ = _config("fit.optimizer='secant'", "fit.tolerance=0.005", f"fit.region_check={check}")
        runs[check] = fit.fit(config, groups, targets, start=start)
    unchecked, checked = runs["0"], runs["2"]
    assert unchecked.status == "converged", unchecked.message
    assert unchecked.region is not None and unchecked.region.high[1] < 0.6  # the truth left out
    assert checked.status == "undetermined", checked.message
    assert "too narrow" in checked.message and "mu_n" in checked.message
    assert np.array_equal(checked.steps[-1].values, unchecked.steps[-1].values)  # the same fitted point
    checks = [st for st in checked.steps if st.kind == "region check"]
    assert len(checked.steps) == len(unchecked.steps) + len(checks) and len(checks) >= 2
    assert all(st.values[0] == checked.steps[-1].values[0] for st in checks)  # μ_t at the fitted value
    met = [st.values[1] for st in checks if fit.residuals.met(st, targets, config.fit)]
    assert met and min(met) > unchecked.region.high[1]  # met above the linear region (and not below)
    assert checked.region is not None and checked.region.wider_than(config.fit.determined)
    assert checked.region.low[1] <= 0.6 <= checked.region.high[1]
    calls.clear()
    again = fit.FitResult(groups=groups, targets=targets, steps=list(checked.steps), start=start)
    fit.loop.conclude(again, fit.loop.evaluation(config, groups, targets, False, checked.steps), config.fit)
    assert calls == [] and again.status == checked.status and again.message == checked.message
    assert [st.kind for st in again.steps] == [st.kind for st in checked.steps]


def test_region_check_points_lie_beyond_the_faces_of_the_widest_value() -> None:
    settings = fit.FitSettings(upper=2.0, min_step=0.05, region_check=2.0)
    box = fit.Region(np.array([0.2, 0.4]), np.array([0.3, 0.8]))  # widest along value 1
    fitted = np.array([0.25, 0.5])
    ends = fit.residuals.region_ends(box, fitted, settings)
    assert [side for side, _ in ends] == [-1, 1]
    np.testing.assert_allclose([at for _, at in ends], [[0.25, 0.2], [0.25, 1.0]])  # ± half of 0.4
    ends = fit.residuals.region_ends(box, fitted, dataclasses.replace(settings, region_check=1.0))
    np.testing.assert_allclose([at for _, at in ends], [[0.25, 0.35], [0.25, 0.85]])  # ± min_step
    at_bounds = fit.Region(np.array([0.2, 0.0]), np.array([0.3, 1.98]))  # nothing beyond either face
    assert fit.residuals.region_ends(at_bounds, fitted, settings) == []


def test_pathwise_slopes_forty_times_too_steep_do_not_stall_the_curve_fit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The pathwise derivatives of a compaction are up to 40× the slope of the seed-mean
    curve: Gauss–Newton on them alone steps 1/40 of the way (here 0.012 from (1, 0.1)).
    Far from the targets the first step is fit.min_step long; Broyden's update corrects the
    slopes along it only, so the next step would run along the same line (on the fit scene
    it went back and forth on it): the fit probes across the move first, then has a secant
    Jacobian, and meets the curve in a few evaluations (15 on the pathwise slopes alone)
    of which only the first carries tangents."""
    offset = np.array([0.70, 0.66, 0.58, 0.48])
    slope = np.array([[0.20, 0.08], [0.18, 0.06], [0.12, 0.05], [0.05, 0.03]])
    truth = np.array([0.4, 0.7])
    tangent_runs: list[bool] = []
    steep = tangents_of(linear_curve(offset, slope), tangent_runs, scale=40.0)
    monkeypatch.setattr(fit.objective, "prepared", steep)
    config, _ = _config(
        "fit.optimizer='gauss-newton'", "fit.tolerance=0.0005", "fit.min_step=0.05", "fit.max_iterations=20"
    )
    r = fit.fit(
        config,
        (("mu_t",), ("mu_n",)),
        fit.Targets(porosity=offset + slope @ truth, loads=LOADS),
        start=np.array([1.0, 0.1]),
    )
    assert r.status == "converged", r.message
    assert [st.kind for st in r.steps[:3]] == ["gauss-newton", "jacobian probe", "secant gauss-newton"]
    move = r.steps[2].values - r.steps[0].values  # (the probe goes before the point it is beside)
    across = r.steps[1].values - r.steps[2].values
    assert np.max(np.abs(move)) == pytest.approx(0.05)
    assert np.linalg.norm(across) == pytest.approx(0.05) and abs(across @ move) < 1e-12
    assert tangent_runs == [True] + [False] * (len(r.steps) - 1)  # one tangent simulation
    assert len(r.steps) <= 8
    assert r.region is not None and np.all((r.region.low <= truth) & (truth <= r.region.high))
    assert np.array(list(r.fitted.values())) == pytest.approx(truth, abs=0.1)


def test_tangents_that_come_back_non_finite_are_not_asked_for_again(monkeypatch: pytest.MonkeyPatch) -> None:
    """A first evaluation whose pathwise derivatives are NaN (a tangent run that failed):
    the fit probes for a secant Jacobian with plain runs and goes on without tangents."""
    offset = np.array([0.70, 0.66, 0.58, 0.48])
    slope = np.array([[0.20, 0.08], [0.18, 0.06], [0.12, 0.05], [0.05, 0.03]])
    truth = np.array([0.4, 0.7])
    tangent_runs: list[bool] = []
    broken = tangents_of(linear_curve(offset, slope), tangent_runs, scale=np.nan)
    monkeypatch.setattr(fit.objective, "prepared", broken)
    config, _ = _config("fit.optimizer='gauss-newton'", "fit.tolerance=0.0005")
    targets = fit.Targets(porosity=offset + slope @ truth, loads=LOADS)
    r = fit.fit(config, (("mu_t",), ("mu_n",)), targets, start=np.array([1.0, 0.1]))
    assert r.status == "converged", r.message
    assert np.array(list(r.fitted.values())) == pytest.approx(truth, abs=0.02)
    assert tangent_runs == [True] + [False] * (len(r.steps) - 1)
    assert [st.kind for st in r.steps[:2]] == ["jacobian probe", "jacobian probe"]


def test_broyden_jacobian_reproduces_each_move_and_keeps_the_pathwise_slopes_across_it() -> None:
    """On a linear objective r = r0 + A x with pathwise slopes P ≠ A: after one move Δx,
    J Δx = A Δx exactly and J v = P v for v ⊥ Δx; each later move is reproduced by the
    update along it; a move shorter than fit.min_step is merged into the next one."""
    config, _ = _config("fit.min_step=0.05")
    settings = config.fit
    a = np.array([[0.20, 0.08], [0.18, 0.06], [0.12, 0.05], [0.05, 0.03]])
    pathwise = 40.0 * a + np.array([[0.0, 1.0], [0.5, 0.0], [0.0, 0.0], [1.0, 1.0]])
    offset = np.array([0.70, 0.66, 0.58, 0.48])
    targets = fit.Targets(porosity=[0.8, 0.75, 0.7, 0.6], loads=LOADS)

    def step(x: list[float], tangents: bool) -> fit.Step:
        e = (offset + a @ np.array(x))[:, None] + NOISE[:4]
        d = pathwise if tangents else np.full_like(pathwise, np.nan)
        return fit.Step(np.array(x), e, 1.4 + 0 * e, d, np.zeros_like(d), loss=0.0, wall_s=0.0)

    assert fit.broyden_jacobian([step([1.0, 0.1], False)], targets, settings) is None
    first = [step([1.0, 0.1], True)]
    np.testing.assert_allclose(fit.broyden_jacobian(first, targets, settings), pathwise)
    dx = np.array([-0.3, 0.4])
    moved = [*first, step([0.7, 0.5], False)]
    jac = fit.broyden_jacobian(moved, targets, settings)
    across = np.array([0.4, 0.3])
    np.testing.assert_allclose(jac @ dx, a @ dx, atol=1e-12)
    np.testing.assert_allclose(jac @ across, pathwise @ across, atol=1e-12)
    short = [*first, step([0.99, 0.11], False), step([0.7, 0.5], False)]  # 0.014 < min_step first
    np.testing.assert_allclose(fit.broyden_jacobian(short, targets, settings), jac, atol=1e-12)
    again = fit.broyden_jacobian([*moved, step([1.0, 0.5], False)], targets, settings)
    np.testing.assert_allclose(again @ [0.3, 0.0], a @ [0.3, 0.0], atol=1e-12)


def test_unmeasured_directions_are_those_the_displacements_do_not_resolve() -> None:
    """From the last point: no other point → every axis; collinear moves → the direction
    across them; moves spanning by at least fit.min_step → none; a spread below it → that
    direction again."""
    config, _ = _config("fit.min_step=0.05")

    def at(*xs: list[float]) -> list[fit.Step]:
        return [fit.Step(np.array(x), [0.5], [1.0], [[0.0, 0.0]], [[0.0, 0.0]], 0.0, 0.0) for x in xs]

    np.testing.assert_array_equal(fit.unmeasured_directions(at([0.5, 0.5]), config.fit), np.eye(2))
    line = fit.unmeasured_directions(at([0.5, 0.5], [0.3, 0.8], [0.4, 0.65]), config.fit)
    assert line.shape == (1, 2) and abs(line[0] @ np.array([-0.2, 0.3])) < 1e-12
    assert fit.unmeasured_directions(at([0.5, 0.5], [0.45, 0.55], [0.5, 0.55]), config.fit).shape == (0, 2)
    thin = fit.unmeasured_directions(at([0.5, 0.5], [0.02, 0.5], [0.5, 0.51]), config.fit)
    assert thin.shape == (1, 2) and abs(thin[0, 0]) < 0.1  # the spread along μ_n is 0.01


def test_a_curve_the_law_cannot_pass_through_is_unreachable_at_its_least_squares_point(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """One free value, two loads whose targets want opposite changes: the fit stops at
    the least-squares value (the mean of the two wanted values here) and says which
    targets it misses."""
    offset, slope = np.array([0.70, 0.60]), np.array([[0.1], [0.1]])
    monkeypatch.setattr(fit.objective, "prepared", linear_curve(offset, slope))
    config, _ = _config("fit.optimizer='gauss-newton'", "fit.min_step=0.05")
    # wanted: μ_t = 0.5 at the first load, 1.5 at the second; least squares: 1.0
    targets = fit.Targets(porosity=[0.75, 0.75], loads={"pressure": [0.001, 0.01]})
    r = fit.fit(config, (("mu_t",),), targets, start=np.array([0.2]))
    assert r.status == "unreachable", r.message
    assert r.steps[-1].kind == "least squares"
    assert r.fitted["mu_t"] == pytest.approx(1.0, abs=0.03)
    assert "least-squares best fit" in r.message and "porosity@0 off by" in r.message


def test_a_fit_of_two_values_stopped_at_a_bound_is_unreachable_only_where_the_box_cannot_help(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Porosities increasing in (μ_t, μ_n): targets 0.05 below E(0, 0) at every load are
    out of reach — the bounded Gauss–Newton steps walk to (0, 0), where a missed target
    lies below its outcome and moving either value inwards raises it.  Targets off the
    plane whose best point within the box is at μ_t = 0 with μ_n inside (0.33): the local
    model's best point is held at a bound, which proves nothing of the rest of the box —
    "not converged", pointing at the surrogate."""
    offset = np.array([0.70, 0.66, 0.58, 0.48])
    slope = np.array([[0.20, 0.08], [0.18, 0.06], [0.12, 0.05], [0.05, 0.03]])
    monkeypatch.setattr(fit.objective, "prepared", linear_curve(offset, slope))
    config, _ = _config("fit.optimizer='secant'")
    start, free = np.array([0.5, 0.5]), (("mu_t",), ("mu_n",))
    below = fit.fit(config, free, fit.Targets(porosity=offset - 0.05, loads=LOADS), start=start)
    assert below.status == "unreachable", below.message
    assert below.fitted == pytest.approx({"mu_t": 0.0, "mu_n": 0.0}) and below.steps[-1].kind == "bound"
    assert "a target beyond every bound" in below.message
    off_plane = offset + slope @ np.array([-0.2, 0.8]) + np.array([0.02, 0.0, -0.02, 0.0])
    r = fit.fit(config, free, fit.Targets(porosity=off_plane, loads=LOADS), start=start)
    assert r.status == "not converged" and r.steps[-1].kind == "bound", r.message
    assert r.fitted["mu_t"] == 0.0 and 0.2 < r.fitted["mu_n"] < 0.5
    assert "the bounded Gauss–Newton step is nil" in r.message and "fit on a grid" in r.message


def test_the_proof_that_targets_lie_beyond_the_box() -> None:
    """fit.loop._beyond_bounds on a step at (0, 0) of outcomes increasing in both values:
    one missed target below its outcome suffices (whatever the others want); a missed
    target above its outcome is reachable inwards; a value inside the range, or a slope
    whose change over min_step is within the target's sampling error, proves nothing."""
    settings = fit.FitSettings(min_step=0.05)
    targets = fit.Targets(porosity=[0.60, 0.80], loads={"pressure": [0.001, 0.01]})

    def result(values, means, slopes) -> fit.FitResult:
        step = fit.Step(
            values=np.array(values),
            porosity=np.array(means)[:, None] + 0.002 * np.array([[-1.0, 1.0, -1.0, 1.0]] * 2),
            sigma_zz_plus=np.zeros((2, 4)),
            gradient_porosity=np.array(slopes),
            gradient_sigma=np.zeros((2, 2)),
            loss=0.0,
            wall_s=0.0,
        )
        return fit.FitResult(groups=(("mu_t",), ("mu_n",)), targets=targets, steps=[step])

    up = [[0.2, 0.1], [0.2, 0.1]]
    assert fit.loop._beyond_bounds(result([0.0, 0.0], [0.65, 0.70], up), settings)  # first: below E(0, 0)
    assert not fit.loop._beyond_bounds(result([0.0, 0.0], [0.55, 0.70], up), settings)  # both above: inwards
    assert not fit.loop._beyond_bounds(result([0.0, 0.3], [0.65, 0.70], up), settings)  # μ_n inside
    flat = [[0.2, 0.001], [0.2, 0.1]]  # 0.001 × 0.05 is within the SEM 0.001
    assert not fit.loop._beyond_bounds(result([0.0, 0.0], [0.65, 0.80], flat), settings)


def test_gauss_newton_steps_are_the_bounded_least_squares_step() -> None:
    """At (0.5, 0.5), |δ| ≤ max_step = 0.3: the step minimises the tolerance-weighted
    residual over the box of allowed steps (checked against a fine lattice of it), where
    clipping the unbounded −J⁺r (here (−0.96, +1.44) → (−0.3, +0.3)) does not."""
    slope = np.array([[0.20, 0.08], [0.18, 0.06], [0.12, 0.05], [0.05, 0.03]])
    values = np.array([0.5, 0.5])
    settings = fit.FitSettings(max_step=0.3)
    target = 0.7 + slope @ np.array([-0.46, 1.94])
    step = fit.Step(
        values=values,
        porosity=(0.7 + slope @ values)[:, None] + NOISE[:4],
        sigma_zz_plus=np.full((4, 8), 1.4),
        gradient_porosity=slope,
        gradient_sigma=np.zeros_like(slope),
        loss=0.0,
        wall_s=0.0,
    )
    targets = fit.Targets(porosity=target, loads=LOADS)
    delta = fit.gauss_newton(step, targets, settings)

    def cost(d: np.ndarray) -> np.ndarray:
        return np.sum((0.7 + (values + d) @ slope.T - target) ** 2, axis=-1)

    lattice = np.stack(np.meshgrid(*[np.linspace(-0.3, 0.3, 601)] * 2, indexing="ij"), -1).reshape(-1, 2)
    best = lattice[np.argmin(cost(lattice))]
    assert delta == pytest.approx(best, abs=2e-3)
    assert cost(delta[None])[0] < cost(np.array([[-0.3, 0.3]]))[0]


def test_a_reachable_curve_is_met_where_its_least_squares_point_misses(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Three loads with one slope, targets off the model by (−0.9, −0.9, +0.9) tolerances at
    μ_t = 0.5: there every target is met, while the least-squares point (0.003 further) misses
    the third by 1.2 tolerances — the fit must step to the point that meets them all
    ("secant minimax"), not stop "unreachable"."""
    offset, slope = np.array([0.70, 0.66, 0.58]), np.array([[0.1], [0.1], [0.1]])
    monkeypatch.setattr(fit.objective, "prepared", linear_curve(offset, slope))
    config, _ = _config("fit.optimizer='gauss-newton'", "fit.tolerance=0.01")
    made = offset + slope @ np.array([0.5])
    targets = fit.Targets(
        porosity=made + np.array([0.009, 0.009, -0.009]), loads={"pressure": [1e-3, 1e-2, 4e-2]}
    )
    r = fit.fit(config, (("mu_t",),), targets, start=np.array([0.25]))  # (a step of 0.28 < max_step)
    assert r.status == "converged", r.message
    assert [st.kind for st in r.steps] == ["gauss-newton", "secant minimax", ""]
    assert np.all(np.abs(r.steps[-1].means - np.array(targets.porosity)) <= 0.01)


def test_secant_fit_carries_no_tangents(monkeypatch: pytest.MonkeyPatch) -> None:
    """fit.optimizer = "secant": the evaluator runs without tangents; each value is probed
    by min_step first, and the fit ends where the pathwise one does."""
    offset = np.array([0.70, 0.66, 0.58, 0.48])
    slope = np.array([[0.20, 0.08], [0.18, 0.06], [0.12, 0.05], [0.05, 0.03]])
    truth = np.array([0.4, 0.7])
    seen: list[bool] = []
    monkeypatch.setattr(fit.objective, "prepared", linear_curve(offset, slope, seen))
    config, _ = _config("fit.optimizer='secant'", "fit.tolerance=0.0005")
    targets = fit.Targets(porosity=offset + slope @ truth, loads=LOADS)
    r = fit.fit(config, (("mu_t",), ("mu_n",)), targets, start=np.array([1.0, 0.1]))
    assert seen == [False]
    assert r.status == "converged", r.message
    assert np.array(list(r.fitted.values())) == pytest.approx(truth, abs=0.02)
    assert [st.kind for st in r.steps[:2]] == ["jacobian probe", "jacobian probe"]
    assert np.all(np.isnan(r.steps[0].gradient_porosity))
    assert "secant Jacobian" in r.message


def test_a_curve_that_fixes_one_combination_leaves_the_other_undetermined(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Every load's porosity depends on μ_t + 2 μ_n alone: the fit meets the curve and
    names the free direction (2, −1)/√5 instead of returning one point as the answer."""
    offset = np.array([0.70, 0.66, 0.58, 0.48])
    slope = np.outer([0.20, 0.18, 0.12, 0.05], [1.0, 2.0])
    monkeypatch.setattr(fit.objective, "prepared", linear_curve(offset, slope))
    config, _ = _config("fit.optimizer='gauss-newton'")
    targets = fit.Targets(porosity=offset + slope @ np.array([0.4, 0.3]), loads=LOADS)
    r = fit.fit(config, (("mu_t",), ("mu_n",)), targets, start=np.array([0.3, 0.3]))
    assert r.status == "undetermined", r.message
    assert r.determination is not None
    direction = r.determination.direction * np.sign(r.determination.direction[0])
    assert direction == pytest.approx(np.array([2.0, -1.0]) / np.sqrt(5.0), abs=1e-6)
    assert "(+0.89 mu_t, -0.45 mu_n)" in r.message or "(-0.89 mu_t, +0.45 mu_n)" in r.message


def test_fit_file_and_command_line_with_a_load_axis(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    offset, slope = np.array([0.70, 0.60]), np.array([[0.1], [0.08]])
    monkeypatch.setattr(fit.objective, "prepared", linear_curve(offset, slope))
    out = tmp_path / "fit.h5"
    args = ["fit", "configs/fit-small.toml", *[a for s in SMALL for a in ("--set", s)], "--free", "mu_t"]
    args += ["--set", "fit.optimizer='gauss-newton'", "--out", str(out)]
    code = main([*args, "--target-porosity", "0.75,0.64", "--load", "pressure=0.001,0.01"])
    assert code == 0, capsys.readouterr()
    data = io.read_fit(out)
    n = len(data["values"])
    assert data["porosity"].shape == (n, 2, 8) and data["porosity_mean"].shape == (n, 2)
    assert data["gradient_porosity"].shape == (n, 2, 1)
    assert data["target_porosity"] == pytest.approx([0.75, 0.64])
    assert data["load_axes"] == ["pressure"] and data["loads"].tolist() == [[0.001, 0.01]]
    assert data["porosity_mean"][-1] == pytest.approx([0.75, 0.64], abs=0.01)
    for bad, match in (
        (["--target-porosity", "0.75,x", "--load", "pressure=0.001,0.01"], "numbers separated by commas"),
        (["--target-porosity", "0.75,0.64", "--load", "pressure"], "NAME=V1,V2"),
        (["--target-porosity", "0.75,0.64"], "name the load axis"),
    ):
        assert main([*args, "--overwrite", *bad]) == 2
        assert match in capsys.readouterr().err


def test_nelder_mead_baseline_meets_the_curve_within_its_budget_or_says_it_did_not(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    offset = np.array([0.70, 0.66, 0.58, 0.48])
    slope = np.array([[0.20, 0.08], [0.18, 0.06], [0.12, 0.05], [0.05, 0.03]])
    truth = np.array([0.4, 0.7])
    seen: list[bool] = []
    monkeypatch.setattr(fit.objective, "prepared", linear_curve(offset, slope, seen))
    config, _ = _config("fit.tolerance=0.005")
    targets = fit.Targets(porosity=offset + slope @ truth, loads=LOADS)
    groups, start = (("mu_t",), ("mu_n",)), np.array([1.0, 0.1])
    r = fit.minimize(config, groups, targets, start, max_simulations=200 * 32)
    assert seen == [False]  # no tangents
    assert r.status in ("converged", "undetermined"), r.message
    assert np.all(np.abs(r.steps[-1].means - targets.porosity) <= 0.005)
    assert r.simulations <= 200 * 32
    few = fit.minimize(config, groups, targets, start, max_simulations=3 * 32)
    assert few.status == "not converged" and "would pass 96 simulations" in few.message
    assert few.simulations == 3 * 32
    with pytest.raises(InputError, match="less than one evaluation"):
        fit.minimize(config, groups, targets, start, max_simulations=7)  # (fit.seeds = 2 here)
    with pytest.raises(InputError, match="choose one of"):
        fit.minimize(config, groups, targets, start, max_simulations=320, method="BFGS")
    # from the upper bound the simplex reaches inwards: its vertices are three distinct points
    edge = fit.minimize(config, groups, targets, np.array([2.0, 0.1]), max_simulations=3 * 32)
    assert len({tuple(st.values) for st in edge.steps}) == 3
    # with scipy's bounds its points are clipped into the range: here the simplex flattens onto
    # mu_t = 0 and stays there, though the truth (0.3, 0.1) lies inside it — the verdict says so
    inside = fit.Targets(porosity=offset + slope @ np.array([0.3, 0.1]), loads=LOADS)
    clipped = fit.minimize(config, groups, inside, np.array([0.5, 0.5]), 40 * 32, bounds=fit.Bounds.CLIP)
    assert clipped.status == "not converged"
    assert all(st.values[0] == 0.0 for st in clipped.steps[-3:])
    assert "its last 3 points lie on the bound mu_t = 0" in clipped.message, clipped.message
    assert "bounds='reflect'" in clipped.message
    assert "lie on the bound" not in few.message  # (its three points are the first simplex)
    # mirrored into the range instead (the default), the same simplex leaves the face and meets
    # the curve
    kept = fit.minimize(config, groups, inside, np.array([0.5, 0.5]), max_simulations=40 * 32)
    assert kept.status in ("converged", "undetermined"), kept.message
    assert all(np.all((0.0 <= st.values) & (st.values <= 2.0)) for st in kept.steps)
    assert sum(st.values[0] == 0.0 for st in kept.steps) < 3
    with pytest.raises(InputError, match="choose one of clip, reflect"):
        fit.minimize(config, groups, inside, start, 320, bounds="wrap")
    with pytest.raises(InputError, match="choose one of clip, reflect"):  # (the search alone, too)
        fit.baselines.search(lambda x: 0.0, start, config.fit, bounds="wrap")
    mirrored = fit.baselines.reflected(np.array([-0.3, 0.5, 2.4, 4.1]), 2.0)
    np.testing.assert_allclose(mirrored, [0.3, 0.5, 1.6, 0.1])


def test_an_interrupted_fit_resumes_from_its_file_without_simulating_again(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    offset = np.array([0.70, 0.66, 0.58, 0.48])
    slope = np.array([[0.20, 0.08], [0.18, 0.06], [0.12, 0.05], [0.05, 0.03]])
    truth = np.array([0.4, 0.7])
    calls: list[np.ndarray] = []
    monkeypatch.setattr(fit.objective, "prepared", counting(linear_curve(offset, slope), calls))
    for optimizer in ("secant", "gauss-newton", "adam"):
        _resume_retraces(optimizer, offset, slope, truth, calls, tmp_path)


def _resume_retraces(optimizer, offset, slope, truth, calls, tmp_path) -> None:
    config, text = _config(f"fit.optimizer='{optimizer}'", "fit.tolerance=0.002", "fit.learning_rate=0.2")
    targets = fit.Targets(porosity=offset + slope @ truth, loads=LOADS)
    groups, start = (("mu_t",), ("mu_n",)), np.array([1.0, 0.1])
    calls.clear()
    whole = fit.fit(config, groups, targets, start=start)
    n_whole = len(calls)
    calls.clear()
    path = tmp_path / f"fit-{optimizer}.h5"
    ticks = iter(range(100))
    cut = fit.fit(
        config,
        groups,
        targets,
        start=start,
        on_step=lambda r: fit.save(path, config, text, r),
        stop=lambda: next(ticks) >= 1,
    )
    assert cut.status == "interrupted" and len(calls) < n_whole
    calls.clear()
    known = fit.read_steps(path)
    assert [st.kind for st in known] == [st.kind for st in cut.steps]
    resumed = fit.fit(config, groups, targets, start=start, known=known)
    assert len(calls) == n_whole - len(known)  # only the new points were simulated
    assert resumed.status == whole.status and resumed.fitted == whole.fitted
    assert [st.kind for st in resumed.steps] == [st.kind for st in whole.steps]


def test_command_line_resumes_an_interrupted_fit(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """`cdjax fit --resume F.h5` goes on with the stored config, targets and start from
    the stored steps; a finished fit, or --resume with new targets, is refused."""
    offset, slope = np.array([0.70, 0.60]), np.array([[0.1], [0.08]])
    calls: list[np.ndarray] = []
    monkeypatch.setattr(fit.objective, "prepared", counting(linear_curve(offset, slope), calls))
    out = tmp_path / "fit.h5"
    args = ["fit", "configs/fit-small.toml", *[a for s in SMALL for a in ("--set", s)], "--free", "mu_t"]
    args += ["--set", "fit.optimizer='secant'", "--out", str(out), "--target-porosity", "0.75,0.64"]
    args += ["--load", "pressure=0.001,0.01", "--tolerance", "0.002"]
    assert main(args) == 0
    whole = io.read_fit(out)
    n_whole = len(calls)
    # the same fit cut after its first iteration (what Ctrl-C leaves: status "interrupted")
    config, text = _config("fit.optimizer='secant'")
    targets = fit.Targets(porosity=[0.75, 0.64], loads={"pressure": [0.001, 0.01]}, tolerance=0.002)
    ticks = iter(range(100))
    cut = fit.fit(
        config,
        (("mu_t",),),
        targets,
        on_step=lambda r: fit.save(out, config, text, r),
        stop=lambda: next(ticks) >= 0,
    )
    assert cut.status == "interrupted" and io.read_fit(out)["status"] == "interrupted"
    calls.clear()
    assert main(["fit", "--resume", str(out)]) == 0
    assert len(calls) == n_whole - len(cut.steps)
    resumed = io.read_fit(out)
    assert resumed["status"] == "converged"
    np.testing.assert_array_equal(resumed["values"], whole["values"])
    assert "resuming" in capsys.readouterr().out
    assert main(["fit", "--resume", str(out)]) == 2
    assert "finished fit (converged): nothing to resume" in capsys.readouterr().err
    assert main(["fit", "--resume", str(out), "--free", "mu_n"]) == 2
    assert "give no --free" in capsys.readouterr().err
    assert main(["fit", "configs/fit-small.toml", "--free", "mu_t", "--out", str(tmp_path / "g.h5")]) == 2
    assert "give --target-porosity" in capsys.readouterr().err


@pytest.mark.slow
def test_two_load_fit_of_the_small_scene_recovers_the_value_that_made_its_curve() -> None:
    """The real simulation: the small scene's porosity at two loads made by μ_t = 0.2
    (fit.seeds = 2 deposits, the 100 τ horizon of test_fit's small fit), fitted from
    μ_t = 0.05 with tangents."""
    config, _ = _config("fit.optimizer='gauss-newton'", "fit.tolerance=2e-4")
    points = ({"pressure": 0.0025}, {"pressure": 0.01})
    evaluate, scenes = fit.prepared(config, (("mu_t",),), points=points)

    def means(mu_t: float) -> np.ndarray:
        return evaluate(np.array([mu_t]), scenes)[0].reshape(2, -1).mean(axis=1)

    made = means(0.2)
    assert np.all(made > means(0.0) + 1e-3)  # μ_t matters at both loads
    assert made[1] < made[0]  # and the heavier load packs denser
    targets = fit.Targets(porosity=made, loads={"pressure": [0.0025, 0.01]})
    r = fit.fit(config, (("mu_t",),), targets, start=np.array([0.05]))
    assert r.status == "converged", r.message
    assert np.abs(r.steps[-1].means - made).max() <= 2e-4
    assert r.fitted["mu_t"] == pytest.approx(0.2, abs=0.05)
    assert r.steps[0].kind == "gauss-newton" and r.steps[0].gradient_porosity.shape == (2, 1)
