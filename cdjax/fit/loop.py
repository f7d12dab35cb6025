"""The fit loop: evaluate the objective, judge the step, take the step rule's step, until
the targets are met or cannot be (the package docstring describes the method)."""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable, Sequence

import numpy as np

from cdjax.fit import objective
from cdjax.fit.residuals import (
    Determination,
    Region,
    Step,
    acceptable_region,
    broyden_jacobian,
    broyden_update,
    determination,
    has_pathwise,
    loss,
    met,
    outcome_text,
    region_ends,
    residuals,
    resolved,
    secant_jacobian,
    unmeasured_directions,
    values_text,
)
from cdjax.fit.results import FitResult
from cdjax.fit.settings import FitConfig, FitSettings, Optimizer, Targets, targets_of
from cdjax.fit.steps import GAUSS_NEWTON, STOPS, rule_for
from cdjax.statistics import sem_along


def fit(
    config: FitConfig,
    groups: tuple[tuple[str, ...], ...],
    targets: Targets,
    start: np.ndarray | None = None,
    on_step: Callable[[FitResult], None] | None = None,
    stop: Callable[[], bool] | None = None,
    known: Sequence[Step] = (),
) -> FitResult:
    """Fit the free ``groups`` to ``targets`` (the package docstring).

    ``start``: the free values to start from (default: the config's law, the first
    name of each group).  ``on_step`` is called after every iteration (progress,
    writing the result file); the fit ends ("interrupted") when ``stop()`` is true.
    ``known``: the steps of an interrupted fit of the same problem (same config, free
    values, targets and start): the objective is deterministic, so the fit retraces
    them without simulating and goes on from where they end.  (``fit.max_iterations``
    counts the iterations; the probes of a secant Jacobian come on top: one batch per
    unmeasured direction (at most G) each time they are needed.)  An evaluation carries
    tangents only where the step rule uses them (``StepRule.tangents``: every one for adam
    and the safeguarded Newton rule, the first one for Gauss–Newton); the rest, and every probe, are plain
    simulations — whose outcomes equal a tangent run's to round-off, which the compaction
    amplifies (0.0008 in the mean porosity at the lowest load of the calibration study).
    """
    targets.validate([n for g in groups for n in g])
    settings = config.fit
    tangents = settings.optimizer != Optimizer.SECANT
    plain = evaluation(config, groups, targets, False, known)
    with_tangents = evaluation(config, groups, targets, True, known) if tangents else plain
    values = np.array(
        [getattr(config.law, g[0]) for g in groups] if start is None else start, dtype=np.float64
    )
    values = np.clip(values, 0.0, settings.upper)
    result = FitResult(groups=groups, targets=targets, steps=[], start=values.copy())
    rule = rule_for(settings, len(groups), targets)
    rule_state = rule.init(values, settings)
    outward = 0  # consecutive steps that point out of the range at a bound
    for _ in range(settings.max_iterations):
        step = (with_tangents if tangents and rule.tangents(result.steps) else plain)(values)
        result.steps.append(step)
        if met(step, targets, settings):
            conclude(result, plain, settings)
            break
        unmeasured = rule is GAUSS_NEWTON and secant_jacobian(result.steps, targets, settings) is None
        if unmeasured and broyden_jacobian(result.steps, targets, settings) is None:
            # no Jacobian at all (a secant fit's start, or tangents that came back non-finite)
            result.steps[-1:-1] = _jacobian_probes(plain, values, settings)
            unmeasured = False
        delta, rule_state, step.kind = rule.update(result.steps, rule_state, targets, settings)
        if unmeasured:
            across = unmeasured_directions(result.steps, settings)
            if step.kind == "bound" or not resolved(np.linalg.norm(across @ delta), settings):
                # the Broyden-corrected slopes are measured along the moves so far only, across
                # them they are still the pathwise ones (up to 40× the seed-mean slope): a step
                # that adds no direction walks the same line again, a stop rests on them — so
                # measure across first (then the points span a secant)
                result.steps[-1:-1] = _jacobian_probes(plain, values, settings, across)
                delta, rule_state, step.kind = rule.update(result.steps, rule_state, targets, settings)
        proposal = values + delta
        at_bound = ((values <= 0.0) & (proposal < 0.0)) | (
            (values >= settings.upper) & (proposal > settings.upper)
        )
        outward = outward + 1 if np.any(at_bound) else 0  # (adam; Gauss–Newton steps stay inside)
        if step.kind == "bound":
            at_bound = (values <= 0.0) | (values >= settings.upper)
        if step.kind in STOPS or outward >= 2:
            result.status, result.message = "unreachable", _unreachable(result, at_bound, settings)
            several_outward = step.kind not in STOPS and len(groups) > 1  # (adam, twice)
            if (step.kind == "bound" or several_outward) and not _beyond_bounds(result, settings):
                result.status, result.message = "not converged", _stuck(result, at_bound, settings)
            break
        values = np.clip(proposal, 0.0, settings.upper)
        if on_step is not None:
            on_step(result)
        if stop is not None and stop():
            result.status = "interrupted"
            result.message = (
                f"interrupted after {len(result.steps)} evaluations (resume: `cdjax fit --resume FILE`, or "
                "fit.fit(..., known=fit.read_steps(FILE)): the stored steps are not simulated again)"
            )
            break
    else:
        result.status = "not converged"
        last = result.steps[-1]
        result.message = (
            f"no convergence in {settings.max_iterations} iterations: {outcome_text(last, targets)}"
        )
    if on_step is not None:
        on_step(result)
    return result


def evaluation(
    config: FitConfig,
    groups: tuple[tuple[str, ...], ...],
    targets: Targets,
    tangents: bool = True,
    known: Sequence[Step] = (),
) -> Callable[[np.ndarray], Step]:
    """The fit's objective as a function of the free values (G,) → :class:`Step`: one
    batched simulation of every load point × deposit (with the free values' tangents,
    or without: NaN derivatives at the cost of a plain simulation), reusing the steps
    of ``known`` at the same values."""
    evaluate, scenes = objective.prepared(config, groups, tangents, targets.points)
    evaluated = functools.partial(_evaluated, evaluate, scenes, targets, config.fit)
    return _reusing(known, evaluated, targets, config.fit)


def _reusing(
    known: Sequence[Step], evaluated: Callable[[np.ndarray], Step], targets: Targets, settings: FitSettings
) -> Callable[[np.ndarray], Step]:
    """``evaluated`` that returns a copy of the step of ``known`` at the same values
    (bitwise) instead of simulating it again (its loss and the loss's gradient computed
    again from its outcomes: a fit file does not store the gradient)."""

    def at(values: np.ndarray) -> Step:
        for st in known:
            if np.array_equal(st.values, values):
                step = dataclasses.replace(st, kind="")
                step.loss, step.gradient_loss = loss(step, targets, settings)
                return step
        return evaluated(values)

    return at


def _evaluated(
    evaluate: Callable[[np.ndarray, objective.Scenes], tuple[np.ndarray, ...]],
    scenes: objective.Scenes,
    targets: Targets,
    settings: FitSettings,
    at: np.ndarray,
) -> Step:
    """The step at free values ``at`` (G,): the seeds' outcomes at each load point, their
    derivatives combined over the seeds (``fit.seed_average``; NaN from an evaluator
    without tangents), the loss and its gradient."""
    average = np.median if settings.seed_average == "median" else np.mean
    p, g = targets.n_points, len(at)
    t0 = time.perf_counter()
    e, s, *d = evaluate(at, scenes)
    de, ds = d if d else (np.full((len(e), g), np.nan),) * 2
    step = Step(
        values=at.copy(),
        porosity=e.reshape(p, -1),
        sigma_zz_plus=s.reshape(p, -1),
        gradient_porosity=average(de.reshape(p, -1, g), axis=1),
        gradient_sigma=average(ds.reshape(p, -1, g), axis=1),
        loss=0.0,
        wall_s=time.perf_counter() - t0,
    )
    step.loss, step.gradient_loss = loss(step, targets, settings)
    return step


def conclude(result: FitResult, evaluated: Callable[[np.ndarray], Step], settings: FitSettings) -> None:
    """The verdict on a fit whose last step meets its targets (:func:`_verdict`).  It needs
    a measured Jacobian with several free values, and with one where the fitted point has
    no pathwise derivatives (evaluated without tangents: every Gauss–Newton evaluation
    after the first): where the steps so far do not span the free values, each is probed
    first, by plain simulations.  Several values found determined are checked beyond
    their linear region (:func:`_region_checked`: a few more plain simulations).  The
    probes and check points go before the fitted point, which stays the last step; a fit
    concluded again (read from its file) drops its check points first: the verdict comes
    from the fit's own steps, and the check from the verdict."""
    result.steps[:] = [st for st in result.steps if st.kind != REGION_CHECK]  # (concluded before)
    step = result.steps[-1]
    needs = len(result.groups) > 1 or not has_pathwise(step)
    if needs and secant_jacobian(result.steps, result.targets, settings) is None:
        result.steps[-1:-1] = _jacobian_probes(evaluated, step.values, settings)
    verdict = _verdict(result.groups, step, result.targets, settings, result.steps)
    status, _, _, box = verdict
    if status == "converged" and len(result.groups) > 1 and box is not None and settings.region_check > 0:
        verdict = _region_checked(result, evaluated, settings, verdict)
    result.status, result.message, result.determination, result.region = verdict


#: The kind of a step that checks a linear region by simulation (:func:`_region_checked`).
REGION_CHECK = "region check"


def _region_checked(
    result: FitResult,
    evaluated: Callable[[np.ndarray], Step],
    settings: FitSettings,
    verdict: tuple[str, str, Determination, Region],
) -> tuple[str, str, Determination, Region]:
    """The "converged" ``verdict`` of several values, checked by simulation: the linear
    model's acceptable region assumes outcomes linear in the values over its whole
    extent — where they saturate (the porosity in μ_n above ≈ 0.4 on the fit scene) or the
    ridge of acceptable values curves, answers outside it meet the targets as well.  So
    points beyond its faces along the value it spans most, pushed out by
    (``fit.region_check`` − 1) × its half-width there (:func:`region_ends`), are
    simulated: a check point that meets every target widens the region to hold it, and
    the check goes on beyond the widened face on that side until a point misses or the
    range ends there; a region wider than ± ``fit.determined`` makes the verdict
    "undetermined" (and ends the check).  Points that miss leave it standing — a check,
    not a proof: a region that is not convex, or that extends along another direction,
    is seen only by a grid (:mod:`cdjax.fit.surface`)."""
    status, message, d, box = verdict
    step, targets, names = result.steps[-1], result.targets, [",".join(g) for g in result.groups]
    wide, open_sides, checks = box, {-1, 1}, []
    while not wide.wider_than(settings.determined):
        ends = region_ends(wide, step.values, settings)
        ends = [(side, at) for side, at in ends if side in open_sides]
        if not ends:
            break
        for side, at in ends:
            check = dataclasses.replace(evaluated(at), kind=REGION_CHECK)
            checks.append(check)
            if met(check, targets, settings):
                wide = Region(np.minimum(wide.low, at), np.maximum(wide.high, at))
            else:
                open_sides.discard(side)
    result.steps[-1:-1] = checks
    if not checks:
        note = "not checked by simulation: the region reaches the range on both sides along its widest value"
        return status, f"{message}; {note}", d, box
    meeting = [c for c in checks if met(c, targets, settings)]
    missed = [c for c in checks if not met(c, targets, settings)]
    where = "; ".join(
        f"{what} at {', '.join(_point(c.values) for c in cs)}"
        for what, cs in (("met", meeting), ("missed", missed))
        if cs
    )
    note = f"checked by simulation beyond the linear region's faces along its widest value: targets {where}"
    if not wide.wider_than(settings.determined):
        within = "" if not meeting else f", so within at least {wide.text(names)}"
        return status, f"{message}; {note}{within}", d, wide
    return (
        "undetermined",
        (
            f"targets met ({outcome_text(step, targets)}) at {values_text(names, step.values)}, but "
            f"they do not determine {names}: the linear model's region {box.text(names)} is too narrow "
            f"({note}: the outcomes are not linear over the region, they saturate or the ridge of "
            f"acceptable values curves): every target is met over at least {wide.text(names)} "
            f"(±{np.max(wide.half_width):.3g} > fit.determined = {settings.determined}); fit on a grid "
            "(cdjax.fit.surface) to see the whole region, fix one value, or add a target that separates them"
        ),
        d,
        wide,
    )


def _point(values: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.3g}" for v in values) + ")"


def _jacobian_probes(
    evaluated: Callable[[np.ndarray], Step],
    values: np.ndarray,
    settings: FitSettings,
    directions: np.ndarray | None = None,
) -> list[Step]:
    """One point beside ``values`` along each of ``directions`` (k, G) (unit vectors;
    default: each free value's axis), ``fit.min_step`` away — backwards where forwards
    leaves the range [0, ``fit.upper``]: the points a secant Jacobian at ``values`` needs."""
    probes = []
    for u in np.eye(len(values)) if directions is None else directions:
        at = values + settings.min_step * u
        if np.any(at < 0.0) or np.any(at > settings.upper):
            at = np.clip(values - settings.min_step * u, 0.0, settings.upper)
        probes.append(dataclasses.replace(evaluated(at), kind="jacobian probe"))
    return probes


def _unreachable(result: FitResult, at_bound: np.ndarray, settings: FitSettings) -> str:
    """Why the targets cannot be reached from the last step, by its kind: "unreachable"
    (the secant confirms the target lies beyond a bound), "saturated" (no value comes
    closer), "least squares" (no point of the secant plane within reach meets every
    target), else — "bound" (the bounded step is nil) or a step pointing out of the range
    for the second time in a row — the free values ``at_bound`` (G,) there."""
    groups, targets, step = result.groups, result.targets, result.steps[-1]
    values = step.values
    if step.kind == "unreachable":
        side = "lower" if values[0] <= 0.0 else "upper"
        return (
            f"cannot reach the target: {','.join(groups[0])} at its {side} bound "
            f"{values[0]:g} gives mean porosity {step.mean:.4f} ± {step.sem:.4f}, and moving "
            f"into [0, {settings.upper}] takes it further from {targets.porosity[0]}"
        )
    if step.kind == "saturated":
        best = min(result.steps, key=lambda st: abs(st.mean - targets.porosity[0]))
        tried = sorted({round(float(st.values[0]), 4) for st in result.steps})
        return (
            f"cannot reach the target: the mean porosity saturates at {best.mean:.4f} ± "
            f"{best.sem:.4f} ({','.join(groups[0])} = {best.values[0]:.4g}) short of "
            f"{targets.porosity[0]}; no value tried in [0, {settings.upper}] ({tried}) "
            f"comes closer"
        )
    if step.kind == "least squares":
        r = residuals(step, targets, settings)
        missed = [
            f"{name} off by {res:+.4g} (tolerance {tol:g})"
            for name, res, tol in zip(targets_of(targets), r.residual, r.tolerance, strict=True)
            if abs(res) > tol
        ]
        fitted = values_text([",".join(g) for g in groups], values)
        return (
            f"cannot meet every target: the least-squares best fit {fitted} gives "
            f"{outcome_text(step, targets)}, with {'; '.join(missed)}; the secant step from there "
            f"is shorter than fit.min_step / 2 = {settings.min_step / 2:g} and no point of the secant "
            f"plane within fit.max_step = {settings.max_step:g} and the range meets every target: the "
            "law's curve does not pass through the targets within their tolerances (targets measured "
            "on other deposits also differ by those deposits' sampling error)"
        )
    return (
        f"cannot reach the target: {_bound_names(result, at_bound)} at its bound "
        f"{values[at_bound].tolist()} gives {outcome_text(step, targets)} and the gradient still "
        f"points out of the range [0, {settings.upper}]"
        + (
            " (a target beyond every bound, the outcomes monotone in each value)"
            if step.kind == "bound"
            else ""
        )
    )


def _jacobian(
    history: Sequence[Step], targets: Targets, settings: FitSettings
) -> tuple[np.ndarray | None, str]:
    """(J, source): the Jacobian of the targets at the last of ``history`` — the secant one
    ("secant") where the evaluated points span the free values, else the pathwise one
    ("pathwise"), corrected along the moves since ("pathwise, Broyden-corrected":
    :func:`broyden_update`); J is None where there is neither (a fit without tangents)."""
    secant = secant_jacobian(history, targets, settings)
    if secant is not None:
        return secant, "secant"
    jac, updates = broyden_update(history, targets, settings)
    finite = jac is not None and bool(np.all(np.isfinite(jac)))
    return (jac if finite else None), "pathwise, Broyden-corrected" if updates else "pathwise"


def _beyond_bounds(result: FitResult, settings: FitSettings) -> bool:
    """Whether some target provably lies beyond the range [0, upper]^G at the last step of
    a fit stopped at a bound, for outcomes monotone in each value (as the porosity in the
    friction thresholds): every value at a bound, and a missed target whose outcome moves
    further from it when any value moves inwards (by the signs of the Jacobian,
    :func:`_jacobian`; a slope whose change over ``fit.min_step`` is within the target's
    sampling error counts as none) — then no point of the box meets it.  Otherwise the
    local model's best point at the bound says nothing of the rest of the box."""
    step = result.steps[-1]
    r = residuals(step, result.targets, settings)
    jac, _ = _jacobian(result.steps, result.targets, settings)
    inward = np.where(step.values <= 0.0, 1.0, np.where(step.values >= settings.upper, -1.0, 0.0))
    if jac is None or np.any(inward == 0):
        return False
    sem = np.nan_to_num(sem_along(r.per_seed, axis=1))  # (0 with fewer than 2 deposits)
    resolved = np.abs(jac) * settings.min_step > sem[:, None]
    away = resolved & (np.sign(jac * inward) == np.sign(r.residual)[:, None])  # (T, G)
    missed = np.abs(r.residual) > r.tolerance
    return bool(np.any(missed & np.all(away, axis=1)))


def _bound_names(result: FitResult, at_bound: np.ndarray) -> list[str]:
    return [",".join(g) for g, b in zip(result.groups, at_bound, strict=True) if b]


def _stuck(result: FitResult, at_bound: np.ndarray, settings: FitSettings) -> str:
    """The message of a fit stopped at a bound without proof that a target is out of reach
    (:func:`_beyond_bounds`)."""
    step = result.steps[-1]
    r = residuals(step, result.targets, settings)
    missed = np.abs(r.residual) > r.tolerance
    above, below = int(np.sum(missed & (r.residual < 0))), int(np.sum(missed & (r.residual > 0)))
    why = (
        f"the bounded Gauss–Newton step is nil here: the local linear model's best point within "
        f"[0, {settings.upper}]"
        if step.kind == "bound"
        else f"the step points out of [0, {settings.upper}] twice"
    )
    return (
        f"stopped at the bound of {_bound_names(result, at_bound)} ({step.values[at_bound].tolist()}): "
        f"{why}; {outcome_text(step, result.targets)}, with {above} missed target(s) above and "
        f"{below} below the outcomes — a local model cannot tell whether the targets are met "
        "elsewhere in the box: start elsewhere, or fit on a grid (cdjax.fit.surface), which sees all of it"
    )


def _verdict(
    groups: tuple[tuple[str, ...], ...],
    step: Step,
    targets: Targets,
    settings: FitSettings,
    history: Sequence[Step] = (),
) -> tuple[str, str, Determination, Region | None]:
    """Status, message, determination and acceptable region of a step that meets its
    targets: "converged", or with several free values "undetermined" when the targets
    leave a direction of them free within the objective's sampling error
    (:func:`determination`, with the secant Jacobian of ``history`` where the evaluated
    points span the free values, else the pathwise one, Broyden-corrected along the moves
    since the point it was taken at) or when, on the linear model
    through that Jacobian, every target is met within its tolerance over more than
    ± ``fit.determined`` of a value (:func:`acceptable_region`: a ridge of acceptable
    answers).  Both are local: a ridge that curves away from the fitted point is seen
    only by a grid (:func:`cdjax.fit.surface.region`)."""
    jac, kind = _jacobian(list(history) or [step], targets, settings)
    d = determination(step, targets, jac)
    r = residuals(step, targets, settings)
    # (one value's region from pathwise slopes alone, up to 40× too steep, would be too narrow)
    box = (
        None
        if jac is None or (kind != "secant" and len(groups) == 1)
        else acceptable_region(r.residual, r.tolerance, jac, step.values, settings.upper)
    )
    source = f" ({kind} Jacobian)"
    names = [",".join(g) for g in groups]
    fitted = values_text(names, step.values)
    met_ = outcome_text(step, targets)
    along = ", ".join(f"{c:+.2f} {n}" for c, n in zip(d.direction, names, strict=True))
    acceptable = "" if box is None else f"; within every tolerance on the linear model: {box.text(names)}"
    if len(groups) > 1 and d.reason in ("fewer targets than free values", "singular"):
        return (
            "undetermined",
            (
                f"targets met ({met_}), but {len(targets_of(targets))} target(s) cannot fix {names}: "
                f"they do not change along ({along}); tie the values (--free mu_t,mu_n), fix one, or "
                "add a target that separates them (--target-sigma-plus)"
            ),
            d,
            box,
        )
    if len(groups) > 1 and d.reason == "" and d.worst > settings.determined:
        return (
            "undetermined",
            (
                f"targets met ({met_}), but they do not determine {names}: along the direction "
                f"({along}) the objective's sampling error allows ±{d.worst:.2g}{source} (fit.determined = "
                f"{settings.determined}); the fitted point is one of a ridge of equally good "
                f"values: average more deposits (fit.seeds) or add a target that separates them{acceptable}"
            ),
            d,
            box,
        )
    if len(groups) > 1 and box is not None and box.wider_than(settings.determined):
        return (
            "undetermined",
            (
                f"targets met ({met_}) at {fitted}, but within their tolerances they do not determine "
                f"{names}: on the linear model{source} every target is met over {box.text(names)} "
                f"(±{np.max(box.half_width):.2g} > fit.determined = {settings.determined}): tighten the "
                "tolerances, tie the values, fix one, or add a target that separates them"
            ),
            d,
            box,
        )
    if d.reason == "":
        values = values_text(names, step.values, d.sem)
        message = f"target met: {met_}; fitted {values} (sampling error{source}){acceptable}"
        return "converged", message, d, box
    why = (
        "with fewer than 2 deposits or no spread among them"
        if d.reason == "unknown"
        else "without a usable derivative"
    )
    return "converged", f"target met: {met_}; fitted {fitted} (sampling error unknown: {why})", d, box


__all__ = ["conclude", "evaluation", "fit"]
