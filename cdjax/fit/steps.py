"""The step rules of a fit iteration."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cdjax.fit.residuals import Step, residuals, resolved
from cdjax.fit.settings import FitSettings, Targets


def gauss_newton(
    step: Step, targets: Targets, settings: FitSettings, jacobian: np.ndarray | None = None
) -> np.ndarray:
    """Least-squares step −J⁺r on the residuals in units of their tolerances, each
    parameter capped; J is ``jacobian`` (e.g. :func:`secant_jacobian`) or the step's
    seed-combined pathwise derivative."""
    r = residuals(step, targets, settings)
    jac = r.jacobian if jacobian is None else jacobian
    scale = r.tolerance[:, None]
    delta = -np.linalg.lstsq(jac / scale, r.residual / r.tolerance, rcond=None)[0]
    return np.clip(delta, -settings.max_step, settings.max_step)


#: Iterations without progress after which a target outside every bracket is given up.
STALL = 3
#: The autodiff derivative is credible only within this factor of the secant's slope.
SECANT_RATIO = 4.0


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
    last = history[-1]
    x = float(last.values[0])
    r = last.mean - targets.porosity
    xs = np.array([float(h.values[0]) for h in history])
    rs = np.array([h.mean - targets.porosity for h in history])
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
    jac = float(last.gradient_porosity[0])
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
    repeated = np.any(np.isclose(xs, x + step, rtol=0.0, atol=1e-12))
    if repeated and bracket is not None:
        step, kind = 0.5 * (bracket[0] + bracket[1]) - x, "bisection"  # never a value twice
    elif repeated and not (x + step < 0.0 or x + step > settings.upper):
        return 0.0, "saturated"  # the secant turns back to a value already seen: a plateau
    if bracket is None and len(history) > STALL:
        best_before = np.min(np.abs(rs[:-STALL]))
        if np.min(np.abs(rs[-STALL:])) > best_before - 0.5 * settings.tolerance:
            return 0.0, "saturated"
    inward = 1.0 if x <= 0.0 else -1.0 if x >= settings.upper else 0.0
    if inward and step * inward < 0:  # at a bound, pointing out of the range
        if secant is not None and np.sign(secant) * np.sign(r) * inward > 0:
            return 0.0, "unreachable"
        return inward * settings.max_step, "probe"
    return step, kind


__all__ = ["SECANT_RATIO", "STALL", "gauss_newton", "safeguarded_newton"]
