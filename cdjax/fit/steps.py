"""The step rules of a fit iteration, as pairs of pure functions in the manner of optax's
``GradientTransformation``: ``init`` makes the rule's state from the start values,
``update`` turns the trajectory so far into the change of the free values, the new state
and the kind of step taken.  The fit loop projects every step onto [0, ``fit.upper``]
(:func:`cdjax.fit.fit`); adam and the one-value rule propose unprojected changes (the loop
tells a step that points out of the range at a bound from them), the Gauss–Newton rule
steps within the range and says "bound" where its step is nil at one."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np
import optax
from scipy import optimize

from cdjax.fit.residuals import Step, broyden_update, residuals, resolved, secant_jacobian
from cdjax.fit.settings import FitSettings, Optimizer, Targets

#: A rule's state between iterations (adam's moments; None for the stateless rules).
RuleState = Any


class StepRule(NamedTuple):
    """A step rule: ``init(values, settings) -> state`` with the start values (G,);
    ``update(history, state, targets, settings) -> (delta, state, kind)`` from the steps
    so far (the last one is where the step starts): ``delta`` (G,) the change of the free
    values (their units, before the projection), ``kind`` the step's name in the fit file
    (a kind in :data:`STOPS` ends the fit: ``delta`` is then zero);
    ``tangents(history) -> bool``: whether the rule needs the pathwise derivatives of the
    next evaluation, given the steps so far (a tangent simulation costs several plain ones:
    ≈ 5× with two free values on the fit scene)."""

    init: Callable[[np.ndarray, FitSettings], RuleState]
    update: Callable[[Sequence[Step], RuleState, Targets, FitSettings], tuple[np.ndarray, RuleState, str]]
    tangents: Callable[[Sequence[Step]], bool]


#: Kinds of step with which a rule says the target cannot be reached (the fit ends).
STOPS = ("unreachable", "saturated", "least squares", "bound")


def _no_state(values: np.ndarray, settings: FitSettings) -> None:
    return None


def _always(history: Sequence[Step]) -> bool:
    return True


def _first_only(history: Sequence[Step]) -> bool:
    # the first point's derivatives, corrected along every move after it (broyden_update),
    # serve until the points span a secant: later tangents would go unused
    return not history


def _adam_init(values: np.ndarray, settings: FitSettings) -> RuleState:
    return optax.adam(settings.learning_rate).init(jnp.asarray(values))


def _adam_update(
    history: Sequence[Step], state: RuleState, targets: Targets, settings: FitSettings
) -> tuple[np.ndarray, RuleState, str]:
    # optax.adam is a pure function of its state and the learning rate: rebuilding it
    # from the settings each step gives the same updates as one kept between steps
    updates, state = optax.adam(settings.learning_rate).update(jnp.asarray(history[-1].gradient_loss), state)
    return np.asarray(updates), state, "adam"


#: optax's adam on the pathwise gradient of the loss (step size ``fit.learning_rate``).
ADAM = StepRule(_adam_init, _adam_update, _always)


def step_bounds(values: np.ndarray, settings: FitSettings) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) (G,) of a step δ from ``values``: |δ_j| ≤ ``fit.max_step`` and
    values + δ within [0, ``fit.upper``]."""
    return np.maximum(-settings.max_step, -values), np.minimum(settings.max_step, settings.upper - values)


def gauss_newton(
    step: Step, targets: Targets, settings: FitSettings, jacobian: np.ndarray | None = None
) -> np.ndarray:
    """The Gauss–Newton step: the least-squares δ of r + J δ in units of the tolerances,
    within :func:`step_bounds` (a bounded linear least-squares problem, scipy's BVLS: at a
    bound the other values still take their best step, which a clipped −J⁺r would not);
    J is ``jacobian`` (e.g. :func:`secant_jacobian`) or the step's seed-combined pathwise
    derivative."""
    r = residuals(step, targets, settings)
    jac = r.jacobian if jacobian is None else jacobian
    low, high = step_bounds(step.values, settings)
    a, b = jac / r.tolerance[:, None], -r.residual / r.tolerance
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise FloatingPointError(
            f"the fit's Jacobian or residuals at {step.values.tolist()} are not finite: "
            f"J = {jac.tolist()}, r = {r.residual.tolist()}"
        )
    solved = optimize.lsq_linear(a, b, bounds=(low, high), method="bvls")
    return np.clip(solved.x, low, high)  # (BVLS can return a bound missed by round-off)


def _pinned(values: np.ndarray, delta: np.ndarray, settings: FitSettings) -> np.ndarray:
    """(G,) values at a bound of the range that the step leaves there."""
    held = 1e-9 * settings.min_step  # (round-off of a step held at the bound)
    return ((values <= 0.0) & (delta <= held)) | ((values >= settings.upper) & (delta >= -held))


def _gauss_newton_update(
    history: Sequence[Step], state: RuleState, targets: Targets, settings: FitSettings
) -> tuple[np.ndarray, RuleState, str]:
    step = history[-1]
    secant = secant_jacobian(history, targets, settings)
    broyden, updates = broyden_update(history, targets, settings)
    jac = broyden if secant is None else secant
    delta = gauss_newton(step, targets, settings, jac)
    r = residuals(step, targets, settings)
    name = "broyden gauss-newton" if updates else "gauss-newton"
    name = name if secant is None else "secant gauss-newton"
    low, high = step_bounds(step.values, settings)
    longest = float(np.max(np.abs(delta)))
    if secant is None and 0 < longest < settings.min_step and np.any(np.abs(r.residual) > 2 * r.tolerance):
        # far from the targets on pathwise slopes (often 4–40× the seed-mean slope, so the
        # step is that much too short; Broyden corrects them along the moves made only):
        # at least min_step, as the one-value rule, so that the evaluated points come to
        # span a secant Jacobian
        delta = np.clip(delta * settings.min_step / longest, low, high)
    if np.all(np.abs(r.residual + jac @ delta) <= r.tolerance):  # the model meets every target
        return delta, state, name
    if secant is not None:
        # the plane's least-squares point misses a target: a point of the plane that meets
        # every one (if one is within the step's bounds) is the better step
        minimax, worst = minimax_step(r.residual, r.tolerance, secant, low, high)
        if worst <= 1.0:
            return minimax, state, "secant minimax"
    if np.all(np.abs(delta) < 0.5 * settings.min_step):
        if np.any(_pinned(step.values, delta, settings)):
            # the model's best point within the range is here, held at a bound of it
            return np.zeros_like(delta), state, "bound"
        if secant is not None:
            # no point of the plane meets them all and its least-squares point is
            # here, closer than the objective resolves: no step can do better
            return np.zeros_like(delta), state, "least squares"
    return delta, state, name


def minimax_step(
    residual: np.ndarray, tolerance: np.ndarray, jacobian: np.ndarray, low: np.ndarray, high: np.ndarray
) -> tuple[np.ndarray, float]:
    """The step δ (``low`` ≤ δ ≤ ``high``, :func:`step_bounds`) that minimises the largest
    residual in units of its tolerance on the linear model r + J δ, and that largest value
    (≤ 1: every target met on the model) — a linear program (scipy's HiGHS)."""
    t, g = jacobian.shape
    scaled, jac = residual / tolerance, jacobian / tolerance[:, None]
    ones = np.ones((t, 1))
    a_ub = np.vstack([np.hstack([jac, -ones]), np.hstack([-jac, -ones])])
    b_ub = np.concatenate([-scaled, scaled])
    cost = np.zeros(g + 1)
    cost[-1] = 1.0
    bounds = [(float(lo), float(hi)) for lo, hi in zip(low, high, strict=True)] + [(0.0, None)]
    solved = optimize.linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if not solved.success:
        return np.zeros(g), float("inf")
    return np.clip(solved.x[:g], low, high), float(solved.x[-1])


#: :func:`gauss_newton` with the secant Jacobian once the evaluated points span the free
#: values, before that the first point's pathwise one corrected along each move since
#: (:func:`~cdjax.fit.residuals.broyden_update`; the step at least ``fit.min_step`` long
#: while a target is missed by more than twice its tolerance); only the first evaluation
#: carries tangents (where its derivatives are not finite, the loop probes for a secant).
#: Where the model misses a target at the step: "secant minimax", the step to a point of
#: the secant plane within the step's bounds that meets every target, if there is one;
#: else, with the step shorter than ``fit.min_step / 2``, a stop — "bound" where a value
#: is held at a bound of the range, "least squares" (secant only) where none is.
#: With ``fit.optimizer = "secant"`` the fit probes each free value by ``min_step`` first,
#: so the Jacobian is the secant's from the start (no tangents: :func:`cdjax.fit.fit`).
GAUSS_NEWTON = StepRule(_no_state, _gauss_newton_update, _first_only)

#: Iterations without progress after which a target outside every bracket is given up.
STALL = 3
#: The autodiff derivative is credible only within this factor of the secant's slope.
SECANT_RATIO = 4.0


class _Points(NamedTuple):
    """One free value's evaluated values and their residuals r = Ē − E* [-]: the last
    (``x``, ``r``), all of them (``xs``, ``rs``), the closest ``bracket`` of values with
    opposite signs of r, and the ``secant`` slope [1 / unit of the value] through the last
    value and the latest one at least ``min_step`` away (None where there is none)."""

    x: float
    r: float
    xs: np.ndarray
    rs: np.ndarray
    bracket: tuple[float, float] | None
    secant: float | None


def _points(history: Sequence[Step], targets: Targets, settings: FitSettings) -> _Points:
    last = history[-1]
    x = float(last.values[0])
    r = last.mean - targets.porosity[0]
    xs = np.array([float(h.values[0]) for h in history])
    rs = np.array([h.mean - targets.porosity[0] for h in history])
    below, above = xs[rs < 0], xs[rs > 0]
    bracket = None
    if len(below) and len(above):
        pairs = [(a, b) for a in below for b in above]
        a, b = min(pairs, key=lambda ab: abs(ab[0] - ab[1]))
        bracket = (min(a, b), max(a, b))
    secant = None
    other = np.flatnonzero(resolved(np.abs(xs[:-1] - x), settings))
    if len(other):
        k = other[-1]
        secant = (r - rs[k]) / (x - xs[k])
    return _Points(x, r, xs, rs, bracket, secant)


def _proposal(p: _Points, jac: float, settings: FitSettings) -> tuple[float, str]:
    """The root-finder's step from ``p`` with the autodiff derivative ``jac``: Newton where
    ``jac`` is credible, else bisection, secant or capped (:func:`safeguarded_newton`)."""
    x, r, bracket, secant = p.x, p.r, p.bracket, p.secant
    credible = np.isfinite(jac) and jac != 0
    if credible and secant is not None:
        credible = np.sign(jac) == np.sign(secant) and abs(jac) <= SECANT_RATIO * abs(secant)
        credible = credible and abs(jac) >= abs(secant) / SECANT_RATIO
    step, kind = None, ""
    if credible:
        newton = x - r / jac
        inside = bracket is None or bracket[0] < newton < bracket[1]
        if inside and abs(newton - x) <= settings.max_step:
            step, kind = newton - x, "newton"
    if step is None and bracket is not None:
        step, kind = 0.5 * (bracket[0] + bracket[1]) - x, "bisection"
    if step is None and secant is not None and secant != 0:
        step, kind = float(np.clip(-r / secant, -settings.max_step, settings.max_step)), "secant"
    if step is None:
        direction = -np.sign(r) * (np.sign(jac) if np.isfinite(jac) and jac != 0 else 1.0)
        step, kind = float(direction * settings.max_step), "capped"
    if bracket is None and abs(r) > 2 * settings.tolerance and 0 < abs(step) < settings.min_step:
        step = float(np.sign(step) * settings.min_step)
    return step, kind


def _guarded(p: _Points, step: float, kind: str, settings: FitSettings) -> tuple[float, str]:
    """``step`` from ``p`` unless it repeats a value, stalls or leaves the range at a
    bound: then bisection, "saturated", "unreachable" or an inward "probe"."""
    x, r, xs, rs, bracket, secant = p
    repeated = np.any(np.isclose(xs, x + step, rtol=0.0, atol=1e-12))
    if repeated and bracket is not None:
        step, kind = 0.5 * (bracket[0] + bracket[1]) - x, "bisection"  # never a value twice
    elif repeated and not (x + step < 0.0 or x + step > settings.upper):
        return 0.0, "saturated"  # the secant turns back to a value already seen: a plateau
    if bracket is None and len(xs) > STALL:
        best_before = np.min(np.abs(rs[:-STALL]))
        if np.min(np.abs(rs[-STALL:])) > best_before - 0.5 * settings.tolerance:
            return 0.0, "saturated"
    inward = 1.0 if x <= 0.0 else -1.0 if x >= settings.upper else 0.0
    if inward and step * inward < 0:  # at a bound, pointing out of the range
        if secant is not None and np.sign(secant) * np.sign(r) * inward > 0:
            return 0.0, "unreachable"
        return inward * settings.max_step, "probe"
    return step, kind


def safeguarded_newton(history: Sequence[Step], targets: Targets, settings: FitSettings) -> tuple[float, str]:
    """Step of one free value towards E = E*: Newton with the autodiff derivative where
    it is credible, else secant or bisection (the root-finder's safeguard).

    With r = Ē − E* at the evaluated values: a *bracket* is the closest pair of values
    with opposite signs of r; the *secant* runs through the last value and the latest one
    at least ``min_step`` away from it (closer values differ by the objective's roughness,
    not its slope).  The autodiff derivative J is credible when it is finite, nonzero, and
    — where there is a secant — of its sign and within a factor ``SECANT_RATIO`` of it
    (pathwise derivatives through a compaction overestimate the slope of the seed-mean
    curve, by up to 40× on the 300-sphere fit scene).  The Newton step −r/J is taken when J
    is credible and the step lands inside the bracket (when there is one) within
    ``max_step``.  Otherwise: the bracket's midpoint, or the secant step (capped), or —
    with one point and no usable J — ``max_step`` in the direction the sign of J
    suggests.  Without a bracket, while |r| > 2·tolerance, a step is at least ``min_step``
    long (a derivative that overestimates the slope would otherwise creep); inside a
    bracket steps may be shorter.

    At a bound of [0, ``upper``], a step that points out of the range is not taken: if
    the secant confirms that the target lies outside (moving inwards takes Ē away from
    E*), the kind is "unreachable" (step 0); without a secant, a step of ``max_step``
    inwards probes it ("probe").  The objective is deterministic (common random
    numbers), so a value is never evaluated twice.  Without a bracket, when the last
    ``STALL`` values came no closer to the target (by half the tolerance) than the best
    before them, or when the step would return to a value already evaluated (the curve
    turned over), the porosity saturates short of the target inside the range: kind
    "saturated" (step 0).  Returns (step, kind).
    """
    tolerance = float(targets.porosity_tolerance(settings.tolerance)[0])  # the target's own
    settings = dataclasses.replace(settings, tolerance=tolerance)
    p = _points(history, targets, settings)
    step, kind = _proposal(p, float(history[-1].gradient_porosity[0, 0]), settings)
    return _guarded(p, step, kind, settings)


def _safeguarded_newton_update(
    history: Sequence[Step], state: RuleState, targets: Targets, settings: FitSettings
) -> tuple[np.ndarray, RuleState, str]:
    step, kind = safeguarded_newton(history, targets, settings)
    return np.array([step], dtype=np.float64), state, kind


#: :func:`safeguarded_newton`: one free value, a porosity target.
SAFEGUARDED_NEWTON = StepRule(_no_state, _safeguarded_newton_update, _always)


def rule_for(settings: FitSettings, n_free: int, targets: Targets) -> StepRule:
    """The rule of ``fit.optimizer`` for ``n_free`` free values: adam, or Gauss–Newton —
    safeguarded Newton for ``"gauss-newton"`` with one free value and one porosity target
    (one load point, no σ⁺); ``"secant"`` is always Gauss–Newton, the Jacobian from secants
    (the loop runs it without tangents)."""
    if settings.optimizer == Optimizer.ADAM:
        return ADAM
    if (
        settings.optimizer == Optimizer.GAUSS_NEWTON
        and n_free == 1
        and targets.n_points == 1
        and targets.sigma_zz_plus is None
    ):
        return SAFEGUARDED_NEWTON
    return GAUSS_NEWTON


__all__ = [
    "ADAM",
    "GAUSS_NEWTON",
    "SAFEGUARDED_NEWTON",
    "SECANT_RATIO",
    "STALL",
    "STOPS",
    "StepRule",
    "gauss_newton",
    "minimax_step",
    "rule_for",
    "safeguarded_newton",
]
