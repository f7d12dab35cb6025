"""Fitting (cdjax.fit, cdjax fit): a small fit converges, an unreachable target is said
to be unreachable, the result file holds the trajectory, bad input is refused."""

from __future__ import annotations

import dataclasses
import textwrap
from pathlib import Path

import numpy as np
import pytest
from multidevice import run_on_cpu_devices
from scenes import SMALL_FIT

from cdjax import InputError, batch, fit, io
from cdjax import config as cfgmod
from cdjax.cli import main

SMALL = SMALL_FIT


def _config(*extra: str) -> tuple[fit.FitConfig, str]:
    return cfgmod.load(fit.FitConfig, "configs/fit-small.toml", [*SMALL, *extra])


@pytest.fixture(scope="module")
def porosity_at() -> dict[float, float]:
    """Mean porosity of the small fit scene at a few μ_t (the fit's own objective)."""
    config, _ = _config()
    evaluate, states = fit.prepared(config, (("mu_t",),))
    return {m: float(np.mean(evaluate(np.array([m]), states)[0])) for m in (0.0, 0.2)}


@pytest.mark.slow
def test_small_fit_converges_to_the_value_that_made_the_target(porosity_at: dict[float, float]) -> None:
    target = porosity_at[0.2]
    assert target > porosity_at[0.0] + 1e-3  # μ_t matters in this scene
    config, _ = _config("fit.tolerance=1e-4", "fit.optimizer='gauss-newton'")
    result = fit.fit(config, (("mu_t",),), fit.Targets(porosity=target), start=np.array([0.05]))
    assert result.status == "converged", result.message
    assert abs(result.steps[-1].mean - target) <= 1e-4
    assert abs(result.fitted["mu_t"] - 0.2) < 0.05
    assert len(result.steps) <= 6
    # the derivative points the right way (porosity grows with rolling friction) and
    # the autodiff Newton step was used
    assert result.steps[0].gradient_porosity[0, 0] > 0
    assert result.steps[0].kind == "newton"


@pytest.mark.slow
def test_unreachable_target_is_reported(porosity_at: dict[float, float], tmp_path) -> None:
    """Below E(μ_t = 0) no μ_t ≥ 0 can go: the CLI says so and writes the trajectory."""
    out = tmp_path / "fit.h5"
    target = porosity_at[0.0] - 0.01
    args = ["fit", "configs/fit-small.toml", "--target-porosity", f"{target}", "--free", "mu_t"]
    args += [f"--set={s}" for s in [*SMALL, "fit.optimizer='adam'", "fit.learning_rate=0.3"]]
    code = main([*args, "--out", str(out)])
    assert code == 4
    data = io.read_fit(out)
    assert data["status"] == "unreachable"
    assert "mu_t" in data["message"] and "cannot reach" in data["message"]
    assert data["values"].shape[1] == 1 and data["values"][-1, 0] == 0.0
    assert data["porosity"].shape == (len(data["values"]), 2)
    assert data["simulations"] == 2 * len(data["values"])
    assert np.allclose(data["porosity_mean"], data["porosity"].mean(axis=1))
    first = data["step_kind"][0]
    assert (first.decode() if isinstance(first, bytes) else first) == "adam"


def test_bad_input_is_refused() -> None:
    with pytest.raises(InputError, match="distinct names"):
        fit.parse_free(["mu_t", "mu_t"])
    with pytest.raises(InputError, match="distinct names"):
        fit.parse_free(["mu_q"])
    assert fit.parse_free(["mu_t,mu_n"]) == (("mu_t", "mu_n"),)
    with pytest.raises(InputError, match="target porosity"):
        fit.Targets(porosity=1.2).validate()
    with pytest.raises(InputError, match="smoothing"):
        _config("fit.smoothing=0.9")
    with pytest.raises(InputError, match="optimizer"):
        _config("fit.optimizer='sgd'")


def _step(x: float, e: float, de: float) -> fit.Step:
    return fit.Step(
        values=np.array([x]),
        porosity=np.array([e, e]),
        sigma_zz_plus=np.zeros(2),
        gradient_porosity=np.array([de]),
        gradient_sigma=np.zeros(1),
        loss=0.0,
        wall_s=0.0,
    )


def test_safeguarded_newton_uses_the_derivative_only_where_credible() -> None:
    settings = fit.FitSettings(max_step=0.3)
    target = fit.Targets(porosity=0.70)
    # credible derivative: the Newton step (0.1 → 0.1 + 0.05/0.5 = 0.2)
    delta, kind = fit.safeguarded_newton([_step(0.1, 0.65, 0.5)], target, settings)
    assert kind == "newton" and delta == pytest.approx(0.1)
    # derivative against the secant's sign (an exploded pathwise derivative): secant step
    history = [_step(0.1, 0.65, 0.5), _step(0.2, 0.67, -40.0)]
    delta, kind = fit.safeguarded_newton(history, target, settings)
    assert kind == "secant" and delta == pytest.approx(0.15)
    # a Newton step that leaves the bracket [0.2, 0.4]: bisection
    history = [_step(0.2, 0.67, 0.2), _step(0.4, 0.72, 0.01)]
    delta, kind = fit.safeguarded_newton(history, target, settings)
    assert kind == "bisection" and 0.4 + delta == pytest.approx(0.3)
    # no usable derivative, one point: the largest step, downhill by the derivative's sign
    delta, kind = fit.safeguarded_newton([_step(0.5, 0.75, float("nan"))], target, settings)
    assert kind == "capped" and delta == pytest.approx(-0.3)


def test_safeguarded_newton_distrusts_an_overestimated_derivative() -> None:
    """The 300-sphere fit scene's μ_t → 0.72 from 0.3: the median pathwise derivative
    (5.9, then 3.0) is 20–40× the slope of the seed-mean curve (~0.15–0.2).  Newton would
    creep by 0.009 per iteration, and the secant over so short a step is the objective's
    roughness (E rose from 0.7711 to 0.7716 going down): steps are at least min_step long,
    a secant needs values min_step apart, and a derivative far off that secant is not used."""
    settings = fit.FitSettings(max_step=0.3, min_step=0.05, tolerance=0.005)
    target = fit.Targets(porosity=0.72)
    delta, kind = fit.safeguarded_newton([_step(0.3, 0.7711, 5.93)], target, settings)
    assert kind == "newton" and delta == pytest.approx(-0.05)
    history = [_step(0.3, 0.7711, 5.93), _step(0.2914, 0.7716, 2.96)]  # too close for a secant
    delta, kind = fit.safeguarded_newton(history, target, settings)
    assert kind == "newton" and delta == pytest.approx(-0.05)
    # 0.05 apart: the secant (0.18) is trusted, the derivative (3.0) is 17× it: secant step
    history = [_step(0.3, 0.7711, 5.93), _step(0.25, 0.762, 3.0)]
    delta, kind = fit.safeguarded_newton(history, target, settings)
    assert kind == "secant" and 0.25 + delta == pytest.approx(0.25 - 0.042 / 0.182, abs=1e-3)
    # a derivative within 4× of the secant is used
    history = [_step(0.3, 0.7711, 5.93), _step(0.25, 0.762, 0.5)]
    assert fit.safeguarded_newton(history, target, settings)[1] == "newton"
    # inside a bracket a short step is allowed: the fit scene's μ_t → 0.72 cycled between
    # 0.0919 and 0.1419 when the bracket's midpoint (0.025 away) was lengthened to min_step
    history = [_step(0.3, 0.7711, 5.9), _step(0.0392, 0.6761, -327.0), _step(0.1446, 0.7366, 3.3)]
    history += [_step(0.0919, 0.7040, 5.5), _step(0.1419, 0.7324, -6.1)]
    delta, kind = fit.safeguarded_newton(history, target, settings)
    assert kind == "bisection" and 0.1419 + delta == pytest.approx(0.1169)
    history.append(_step(0.1169, 0.7150, 5.5))
    delta, kind = fit.safeguarded_newton(history, target, settings)
    x = 0.1169 + delta
    assert 0.1169 < x < 0.1419 and all(abs(x - h.values[0]) > 1e-9 for h in history)
    # close to the target (|r| <= 2 tol) a short Newton step stays short
    delta, kind = fit.safeguarded_newton([_step(0.2, 0.728, 2.0)], target, settings)
    assert kind == "newton" and delta == pytest.approx(-0.004)


def test_safeguarded_newton_at_a_bound_probes_then_reports_unreachable() -> None:
    """The case of the tiny scene's fit of μ_t to E* = 0.62 < E(μ_t = 0): at the bound the
    pathwise derivative exploded (−1800), the secant from a different value decides, and
    the bound is never evaluated twice."""
    settings = fit.FitSettings(max_step=0.3)
    target = fit.Targets(porosity=0.62)
    # the first value sits on the bound and the derivative points outwards, nothing to
    # compare with: probe inwards
    delta, kind = fit.safeguarded_newton([_step(0.0, 0.658, 0.3)], target, settings)
    assert kind == "probe" and delta == pytest.approx(0.3)
    # 0.3 then 0.0: the secant (+0.31) says E grows inwards and E(0) > E*: unreachable
    history = [_step(0.3, 0.7526, 0.13), _step(0.0, 0.658, -1800.0)]
    assert fit.safeguarded_newton(history, target, settings) == (0.0, "unreachable")
    # at the upper bound with the target above: unreachable the same way
    high = fit.Targets(porosity=0.95)
    settings = fit.FitSettings(max_step=0.3, upper=2.0)
    history = [_step(1.7, 0.85, 0.05), _step(2.0, 0.86, 0.05)]
    assert fit.safeguarded_newton(history, high, settings) == (0.0, "unreachable")
    # on the bound but the target inside: an ordinary step inwards
    history = [_step(0.3, 0.7526, 0.13), _step(0.0, 0.658, 0.3)]
    delta, kind = fit.safeguarded_newton(history, fit.Targets(porosity=0.70), settings)
    assert kind == "newton" and delta > 0
    # a plateau short of the target (the tiny scene's torsion-only fit to 0.76): after
    # STALL iterations without progress, "saturated"
    target = fit.Targets(porosity=0.76)
    plateau = [(0.3, 0.710), (0.6, 0.718), (0.9, 0.727), (1.2, 0.731), (1.5, 0.7302), (1.2, 0.731)]
    history = [_step(x, e, 0.01) for x, e in plateau[:4]]
    assert fit.safeguarded_newton(history, target, settings)[1] != "saturated"  # still improving
    history = [_step(x, e, 0.01) for x, e in plateau]
    assert fit.safeguarded_newton(history, target, settings) == (0.0, "saturated")
    # the fit scene's μ_n → 0.78 climbing the torsion plateau: from 1.725 the secant turned
    # back to 1.425, already evaluated: saturated there, not evaluated again
    climb = [(0.3, 0.7205), (0.2254, 0.7125), (0.5254, 0.7292), (0.8254, 0.7320), (1.1254, 0.7358)]
    climb += [(1.4254, 0.7375), (1.7254, 0.7369)]
    history = [_step(x, e, 0.3) for x, e in climb]
    assert fit.safeguarded_newton(history, fit.Targets(porosity=0.78), settings) == (0.0, "saturated")
    # the secant ignores repeated values: it uses the latest different one
    history = [_step(0.3, 0.7526, 0.13), _step(0.0, 0.658, 0.3), _step(0.0, 0.658, 0.3)]
    delta, kind = fit.safeguarded_newton(history, fit.Targets(porosity=0.70), settings)
    assert kind == "newton"


def test_bisection_counts_simulations_and_detects_unreachable(monkeypatch: pytest.MonkeyPatch) -> None:
    """Bisection on a synthetic objective E(μ) = 0.6 + 0.2·μ (2 seeds per evaluation)."""

    def prepared(config, groups, derivative=True):
        assert derivative is False  # the baseline runs without tangents

        def evaluate(values, states):
            e = 0.6 + 0.2 * float(values[0])
            return np.array([e, e]), np.zeros(2)

        return evaluate, None

    monkeypatch.setattr(fit.objective, "prepared", prepared)
    config, _ = _config("fit.tolerance=0.001", "fit.upper=1.0")
    value, sims, history = fit.bisection(config, ("mu_t",), fit.Targets(porosity=0.7))
    assert value == pytest.approx(0.5, abs=0.005)
    assert sims == 2 * len(history) and len(history) == 3  # both ends, then the midpoint 0.5
    value, sims, history = fit.bisection(config, ("mu_t",), fit.Targets(porosity=0.55))
    assert np.isnan(value) and len(history) == 2
    # a target's own tolerance replaces fit.tolerance: 0.7 at the midpoint is within 0.05 of 0.74
    value, sims, history = fit.bisection(config, ("mu_t",), fit.Targets(porosity=0.74, tolerance=0.05))
    assert value == 0.5 and len(history) == 3
    with pytest.raises(InputError, match="target porosity"):
        fit.bisection(config, ("mu_t",), fit.Targets(porosity=1.5))


def _two(de: list[float], ds: list[float], spread_e: float = 0.006, spread_s: float = 0.1) -> fit.Step:
    """A two-value step whose porosity and σ⁺ scatter independently over 4 deposits."""
    return fit.Step(
        values=np.array([0.2, 0.4]),
        porosity=0.78 + spread_e * np.array([-1.0, 1.0, -1.0, 1.0]),
        sigma_zz_plus=1.4 + spread_s * np.array([-1.0, -1.0, 1.0, 1.0]),
        gradient_porosity=np.array(de),
        gradient_sigma=np.array(ds),
        loss=0.0,
        wall_s=0.0,
    )


def test_determination_maps_the_objectives_sampling_error_through_the_jacobian() -> None:
    """Independent targets (E moves with μ_t only, σ⁺ with μ_n only): each value's error
    is its target's SEM over its slope.  Parallel gradients (a ridge of equal targets):
    the fit says the targets do not determine the values, and names the direction."""
    targets = fit.Targets(porosity=0.78, sigma_zz_plus=1.4)
    settings = fit.FitSettings(determined=0.1)
    st = _two([0.1, 0.0], [0.0, 2.0])
    sem_e, sem_s = st.sem, st.sigma_sem
    assert sem_e == pytest.approx(0.006 * np.sqrt(4 / 3) / 2)
    d = fit.determination(st, targets)
    assert d.reason == ""
    assert d.sem == pytest.approx([sem_e / 0.1, sem_s / 2.0])
    assert d.worst == pytest.approx(max(sem_e / 0.1, sem_s / 2.0))
    status, message, *_ = fit.loop._verdict((("mu_t",), ("mu_n",)), st, targets, settings)
    # 0.035, 0.029 < 0.1
    assert status == "converged" and f"mu_t = {st.values[0]:.4f} ± {sem_e / 0.1:.2g}" in message
    # correlated scatter (the same deposits are loose in both): the error of a
    # combination that cancels it shrinks
    corr = dataclasses.replace(st, sigma_zz_plus=1.4 + 0.1 * np.array([-1.0, 1.0, -1.0, 1.0]))
    assert fit.determination(corr, targets).sem == pytest.approx(d.sem)  # (J diagonal: unchanged)
    # a ridge: σ⁺ changes along the same direction as E (rolling and torsion trade off)
    ridge = _two([0.1, 0.05], [1.0, 0.5])
    assert fit.determination(ridge, targets).reason == "singular"
    status, message, *_ = fit.loop._verdict((("mu_t",), ("mu_n",)), ridge, targets, settings)
    assert status == "undetermined" and "cannot fix" in message and "--free mu_t,mu_n" in message
    # nearly a ridge: finite but large along the direction of equal E, ∝ (−0.05, 0.1)
    near = _two([0.1, 0.05], [1.0, 0.6])
    d = fit.determination(near, targets)
    assert 0.1 < d.worst < np.inf
    assert np.abs(d.direction) == pytest.approx(np.array([0.447, 0.894]), abs=0.05)
    status, message, *_ = fit.loop._verdict((("mu_t",), ("mu_n",)), near, targets, settings)
    assert status == "undetermined" and "ridge" in message and "fit.seeds" in message
    # two free values, one target: never determined
    one = fit.Targets(porosity=0.78)
    assert fit.determination(st, one).reason == "fewer targets than free values"
    # one free value: converged with its error (SEM / slope) in the message
    single = dataclasses.replace(_step(0.2, 0.70, 0.5), porosity=0.70 + 0.01 * np.array([-1.0, 1.0]))
    status, message, *_ = fit.loop._verdict((("mu_t",),), single, fit.Targets(porosity=0.70), settings)
    assert status == "converged" and f"fitted mu_t = 0.2000 ± {0.01 / 0.5:.2g} " in message
    # one deposit: the sampling error is unknown, not zero
    lone = dataclasses.replace(single, porosity=np.array([0.70]), sigma_zz_plus=np.zeros(1))
    assert fit.determination(lone, fit.Targets(porosity=0.70)).reason == "unknown"
    message = fit.loop._verdict((("mu_t",),), lone, fit.Targets(porosity=0.70), settings)[1]
    assert "fitted mu_t = 0.2000 (sampling error unknown" in message


def test_acceptable_region_is_the_bounding_box_of_the_linear_models_tolerance_polytope() -> None:
    """Independent targets: each value within tolerance / slope of the fitted one, shifted
    by the residual and cut at the bounds.  Parallel rows (a ridge): the tighter row
    |2 δ_t + δ_n| ≤ 0.1 holds along the whole box, worked out by hand."""
    box = fit.acceptable_region(
        np.array([0.005, 0.0]),
        np.array([0.01, 0.01]),
        np.array([[0.1, 0.0], [0.0, 0.5]]),
        np.array([0.5, 0.5]),
        2.0,
    )
    assert box.low == pytest.approx([0.35, 0.48]) and box.high == pytest.approx([0.55, 0.52])
    cut = fit.acceptable_region(
        np.zeros(2), np.full(2, 0.01), np.diag([0.1, 0.5]), np.array([0.05, 1.99]), 2.0
    )
    assert cut.low == pytest.approx([0.0, 1.97]) and cut.high == pytest.approx([0.15, 2.0])
    ridge = fit.acceptable_region(
        np.zeros(2), np.full(2, 0.01), np.array([[0.1, 0.05], [0.2, 0.1]]), np.array([0.5, 0.5]), 2.0
    )
    assert ridge.low == pytest.approx([0.0, 0.0], abs=1e-9) and ridge.high == pytest.approx([0.8, 1.6])
    assert ridge.half_width == pytest.approx([0.4, 0.8])
    assert fit.acceptable_region(np.zeros(1), np.ones(1), np.array([[np.nan]]), np.array([0.5]), 2.0) is None


def test_targets_met_over_a_wide_band_within_their_tolerances_leave_the_values_undetermined() -> None:
    """Precise deposits (sampling error ±0.03 in μ_t) but a porosity tolerance of 0.01 on a
    slope of 0.05 per unit μ_t: every μ_t within ±0.2 is as acceptable, which the verdict
    says (and a tolerance of 0.002 pins μ_t to ±0.04: converged)."""
    targets = fit.Targets(porosity=0.78, sigma_zz_plus=1.4)
    st = _two([0.05, 0.0], [0.0, 2.0], spread_e=0.003)
    status, message, d, box = fit.loop._verdict((("mu_t",), ("mu_n",)), st, targets, fit.FitSettings())
    assert d.worst < 0.1 and box.half_width == pytest.approx([0.2, 0.05])
    assert status == "undetermined" and "within their tolerances" in message and "mu_t 0…0.4" in message
    tight = fit.FitSettings(tolerance=0.002)
    status, message, _, box = fit.loop._verdict((("mu_t",), ("mu_n",)), st, targets, tight)
    assert status == "converged" and box.half_width == pytest.approx([0.04, 0.05])
    assert "within every tolerance on the linear model: mu_t 0.16…0.24" in message


SHARDED_FIT = textwrap.dedent(
    """
    import json
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from cdjax import batch, fit
    from cdjax import config as cfgmod
    extra = ["fit.seeds=3", "fit.horizon=20.0"]
    config, _ = cfgmod.load(fit.FitConfig, "configs/fit-small.toml", {small!r} + extra)
    scenes = fit.build_batch(config)
    groups = (("mu_t",),)
    x = np.array([0.2])
    two = fit.evaluator(config, groups)(x, scenes)
    one = fit.evaluator(config, groups, mesh=batch.scene_mesh(jax.devices()[:1]))(x, scenes)
    plain = fit.evaluator(config, groups, derivative=False)(x, scenes)
    print(json.dumps({{
        "devices": len(jax.devices()),
        "shapes": [list(a.shape) for a in two],
        "max_diff": max(float(np.max(np.abs(a - b))) for a, b in zip(two, one)),
        "plain_diff": max(float(np.max(np.abs(a - b))) for a, b in zip(two[:2], plain)),
        "spread": float(np.ptp(two[0])),
    }}))
    """
)


@pytest.mark.slow
def test_fit_deposits_split_over_two_devices_equal_one_device() -> None:
    """3 deposits (padded to 4) over 2 host devices: the same porosities and Jacobians as
    on one device, and the run without tangents the same objective."""
    result = run_on_cpu_devices(SHARDED_FIT.format(small=SMALL))
    assert result["devices"] == 2
    assert result["shapes"] == [[3], [3], [3, 1], [3, 1]]
    assert result["spread"] > 1e-4  # three different deposits
    assert result["max_diff"] < 1e-10
    assert result["plain_diff"] < 1e-10


# slow (38 s from a fresh clone): with the long checks, which CI runs
@pytest.mark.slow
def test_fit_objective_is_the_same_under_vmap_as_under_lax_map() -> None:
    """The accelerator layout (every kernel over all deposits at once) computes the same
    objective and pathwise Jacobian as the CPU one (deposit after deposit), on CPU."""
    config, _ = _config("fit.seeds=2", "fit.horizon=5.0")
    scenes = fit.build_batch(config)
    x = np.array([0.2])
    mapped = fit.evaluator(config, (("mu_t",),), layout=batch.Layout.MAP)(x, scenes)
    vmapped = fit.evaluator(config, (("mu_t",),), layout=batch.Layout.VMAP)(x, scenes)
    assert mapped[0].shape == (2,) and mapped[2].shape == (2, 1)
    assert float(np.ptp(mapped[0])) > 1e-4  # two different deposits
    for a, b in zip(mapped, vmapped, strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)


def test_secant_jacobian_measures_the_slope_of_the_seed_mean_objective() -> None:
    """A linear objective E = 0.7 + 0.1 μ_t + 0.05 μ_n, σ⁺ = 1.4 − 0.5 μ_t + 0.8 μ_n, seen
    through pathwise derivatives 30× too large with the wrong sign on μ_n (as on the fit
    scene): the secant Jacobian through the evaluated points is the true one, and the
    verdict on a ridge uses it."""
    targets = fit.Targets(porosity=0.75, sigma_zz_plus=1.5)
    settings = fit.FitSettings(min_step=0.05, determined=0.1)
    true = np.array([[0.1, 0.05], [-0.5, 0.8]])

    def at(x: list[float], jac: np.ndarray = true) -> fit.Step:
        e, s = 0.7 + true[0] @ x, 1.4 + true[1] @ x
        return fit.Step(
            values=np.array(x, float),
            porosity=e + 0.004 * np.array([-1.0, 1.0, -1.0, 1.0]),
            sigma_zz_plus=s + 0.05 * np.array([-1.0, -1.0, 1.0, 1.0]),
            gradient_porosity=30 * jac[0] * np.array([1.0, -1.0]),
            gradient_sigma=30 * jac[1] * np.array([1.0, -1.0]),
            loss=0.0,
            wall_s=0.0,
        )

    history = [at([0.5, 0.1]), at([0.3, 0.3]), at([0.25, 0.2])]
    assert fit.secant_jacobian(history, targets, settings) == pytest.approx(true)
    assert fit.secant_jacobian(history[:1], targets, settings) is None
    close = [at([0.3, 0.3]), at([0.31, 0.3]), at([0.3, 0.31])]  # closer than min_step
    assert fit.secant_jacobian(close, targets, settings) is None
    line = [at([0.1, 0.1]), at([0.2, 0.2]), at([0.3, 0.3])]  # collinear: one direction only
    assert fit.secant_jacobian(line, targets, settings) is None
    # the Gauss–Newton step with the secant Jacobian solves the linear problem at once
    delta = fit.gauss_newton(
        history[-1],
        targets,
        dataclasses.replace(settings, max_step=1.0),
        fit.secant_jacobian(history, targets, settings),
    )
    x = history[-1].values + delta
    assert 0.7 + true[0] @ x == pytest.approx(0.75) and 1.4 + true[1] @ x == pytest.approx(1.5)
    # a ridge (σ⁺ parallel to E) hidden by pathwise derivatives that are not parallel:
    ridge = np.array([[0.1, 0.05], [1.0, 0.5]])
    true[:] = ridge
    skew = np.array([[0.1, 0.05], [-1.0, 0.9]])  # what the pathwise derivatives say
    hist = [at([0.5, 0.1], skew), at([0.3, 0.3], skew), at([0.25, 0.2], skew)]
    status, message, *_ = fit.loop._verdict((("mu_t",), ("mu_n",)), hist[-1], targets, settings, hist)
    assert status == "undetermined" and "cannot fix" in message
    # the pathwise Jacobian alone would have called the ridge point determined
    assert fit.loop._verdict((("mu_t",), ("mu_n",)), hist[-1], targets, settings)[0] == "converged"


def test_one_value_fit_reports_its_error_from_the_secant() -> None:
    """The fit scene's μ_t → 0.72 (its six iterations): the last pathwise derivative, 46.9,
    would make the fitted value's error 8e-5; the secant through the nearest points that
    span min_step (0.092, 0.145, 0.039: slope ≈ 0.57) gives SEM/slope ≈ 0.006."""
    trajectory = [
        (0.3, 0.7711, 5.93),
        (0.25, 0.7613, -1.13),
        (0.0392, 0.6761, -327.1),
        (0.1446, 0.7366, 3.32),
        (0.0919, 0.7040, 5.51),
        (0.1183, 0.7213, 46.9),
    ]
    history = [
        dataclasses.replace(_step(x, e, de), porosity=e + 0.0037 * np.array([-1.0, 1.0]))
        for x, e, de in trajectory
    ]
    settings = fit.FitSettings(min_step=0.05)
    secant = fit.secant_jacobian(history, fit.Targets(porosity=0.72), settings)
    assert secant is not None and 0.4 < secant[0, 0] < 0.7
    status, message, *_ = fit.loop._verdict(
        (("mu_t",),), history[-1], fit.Targets(porosity=0.72), settings, history
    )
    assert status == "converged" and "secant Jacobian" in message
    error = float(message.split("mu_t = ")[1].split(" ± ")[1].split(" ")[0])
    assert 0.004 < error < 0.012


def test_two_target_fit_measures_its_jacobian_before_calling_the_point_determined(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """A linear objective over (μ_t, μ_n), met at the start: without a spanning secant the
    fit probes each value by min_step and judges from that.  A ridge (σ⁺ parallel to E),
    with pathwise derivatives that are not parallel (as on the fit scene), is called
    "undetermined"; independent targets are "converged" with the secant's errors (with
    tolerances tight enough that the values meeting them lie within ± fit.determined)."""
    signs_e, signs_s = np.array([-1.0, 1.0, -1.0, 1.0]), np.array([-1.0, -1.0, 1.0, 1.0])

    def objective(true: np.ndarray):
        def prepared(config, groups, derivative=True, points=({},)):
            def evaluate(values, states):
                e, s = 0.7 + true[0] @ values, 1.4 + true[1] @ values
                skew = np.array([[0.1, 0.05], [45.0, -221.0]])  # what pathwise derivatives say
                return (
                    e + 0.003 * signs_e,
                    s + 0.03 * signs_s,
                    np.tile(skew[0], (4, 1)),
                    np.tile(skew[1], (4, 1)),
                )

            return evaluate, None

        return prepared

    config, text = _config(
        "fit.optimizer='gauss-newton'", "fit.min_step=0.05", "fit.tolerance=0.005", "fit.sigma_tolerance=0.05"
    )
    start = np.array([0.36, 0.06])
    for true, status in (
        (np.array([[0.1, 0.05], [1.0, 0.5]]), "undetermined"),
        (np.array([[0.1, 0.05], [-0.5, 0.8]]), "converged"),
    ):
        monkeypatch.setattr(fit.objective, "prepared", objective(true))
        e0, s0 = 0.7 + true[0] @ start, 1.4 + true[1] @ start
        r = fit.fit(config, (("mu_t",), ("mu_n",)), fit.Targets(porosity=e0, sigma_zz_plus=s0), start=start)
        assert r.status == status, r.message
        checks = sum(st.kind == "region check" for st in r.steps)  # beyond the linear region: missed
        assert (checks >= 1) == (status == "converged")
        assert [st.kind for st in r.steps] == ["jacobian probe"] * 2 + ["region check"] * checks + [""]
        assert "targets missed at" in r.message or status != "converged"
        assert r.fitted == pytest.approx({"mu_t": 0.36, "mu_n": 0.06})
        assert r.simulations == (3 + checks) * 4
        assert "secant Jacobian" in r.message or "cannot fix" in r.message
        # the verdict's determination is the result's (the fitted values' errors)
        assert r.determination is not None
        assert (r.determination.worst > config.fit.determined) == (status == "undetermined")
        fit.save(tmp_path / "fit.h5", config, text, r)  # and the fit file records those errors
        assert io.read_fit(tmp_path / "fit.h5")["fitted_sem"] == pytest.approx(r.determination.sem.tolist())
