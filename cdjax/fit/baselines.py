"""The derivative-free baselines on the fit's own objective (:func:`bisection`, scipy's
optimisers: :func:`minimize`) and the check of a fitted value with the exact laws on
fresh deposits (:func:`verify`)."""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable, Sequence

import numpy as np
from scipy import optimize

from cdjax import batch, sweep
from cdjax.compaction import CompactionConfig
from cdjax.errors import InputError
from cdjax.fit import loop, objective, residuals
from cdjax.fit.residuals import Step
from cdjax.fit.results import FitResult
from cdjax.fit.settings import FitConfig, FitSettings, Targets


def bisection(
    config: FitConfig,
    group: tuple[str, ...],
    targets: Targets,
    lower: float = 0.0,
    upper: float | None = None,
) -> tuple[float, int, list[tuple[float, float]]]:
    """Bisection on the fit's own objective (same seeds, horizon, smoothing; runs without
    tangents): the derivative-free baseline.  Evaluates both ends, then halves the bracket until the
    mean porosity is within the target's tolerance (``Targets.tolerance``, else ``fit.tolerance``)
    of it (at most 30 halvings).

    Returns (value, simulations used, [(value, mean porosity) …]); value is NaN when
    the target is not bracketed by the ends (unreachable).
    """
    if targets.n_points != 1 or targets.sigma_zz_plus is not None:
        raise InputError("bisection fits one value to one porosity target at one load: use cdjax.fit.fit.")
    targets.validate(list(group))
    tolerance = float(targets.porosity_tolerance(config.fit.tolerance)[0])
    upper = config.fit.upper if upper is None else upper
    evaluate, scenes = objective.prepared(config, (group,), derivative=False)
    history: list[tuple[float, float]] = []

    def mean_at(x: float) -> float:
        e = float(np.mean(evaluate(np.array([x]), scenes)[0]))
        history.append((x, e))
        return e - targets.porosity[0]

    seeds = config.fit.seeds
    r_lo, r_hi = mean_at(lower), mean_at(upper)
    for x, r in ((lower, r_lo), (upper, r_hi)):
        if abs(r) <= tolerance:
            return x, seeds * len(history), history
    if np.sign(r_lo) == np.sign(r_hi):
        return float("nan"), seeds * len(history), history
    for _ in range(30):
        mid = 0.5 * (lower + upper)
        r = mean_at(mid)
        if abs(r) <= tolerance:
            return mid, seeds * len(history), history
        if np.sign(r) == np.sign(r_lo):
            lower, r_lo = mid, r
        else:
            upper = mid
    return 0.5 * (lower + upper), seeds * len(history), history


#: The scipy methods :func:`minimize` runs (bounded, derivative-free).
METHODS = ("Nelder-Mead", "Powell")


class Bounds(enum.StrEnum):
    """How :func:`minimize` keeps the free values in [0, ``fit.upper``].

    ``REFLECT`` is the default: in the calibration study (README, "Calibrating to a
    compaction curve") clipped Nelder–Mead of the truth (0.1, 0.1) flattened onto μ_t = 0
    and missed the curve in 33 evaluations, reflected Nelder–Mead met it in 24; on the
    grid's interpolant both gave the same points at the other three truths."""

    #: scipy's bounds: each trial point clipped into the range — a Nelder–Mead simplex
    #: whose vertices were all clipped onto one face stays on it (a search along it only)
    CLIP = "clip"
    #: an unbounded search whose points are mirrored into the range (θ = u reflected at 0
    #: and ``fit.upper``): no vertex sticks to a face, the objective is continuous
    REFLECT = "reflect"

    def into_range(self, u: np.ndarray, upper: float) -> np.ndarray:
        """The free values the search's point ``u`` stands for."""
        u = np.asarray(u, np.float64)
        return np.clip(u, 0.0, upper) if self is Bounds.CLIP else reflected(u, upper)

    def scipy_bounds(self, n_free: int, upper: float) -> list[tuple[float, float]] | None:
        """The ``bounds`` argument of :func:`scipy.optimize.minimize`: the range for
        clipping, none for a reflected (unbounded) search."""
        return [(0.0, upper)] * n_free if self is Bounds.CLIP else None


def reflected(u: np.ndarray, upper: float) -> np.ndarray:
    """``u`` mirrored into [0, ``upper``] (period 2·upper: 0 → 0, upper + d → upper − d,
    −d → d)."""
    u = np.mod(np.asarray(u, np.float64), 2.0 * upper)
    return np.where(u > upper, 2.0 * upper - u, u)


def minimize(
    config: FitConfig,
    groups: tuple[tuple[str, ...], ...],
    targets: Targets,
    start: np.ndarray,
    max_simulations: int,
    method: str = "Nelder-Mead",
    on_step: Callable[[FitResult], None] | None = None,
    known: Sequence[Step] = (),
    bounds: Bounds = Bounds.REFLECT,
) -> FitResult:
    """A derivative-free optimiser of scipy (``method``: "Nelder-Mead" or "Powell") on the
    fit's loss Σ ((mean − target)/tolerance)², on the fit's own objective without tangents
    (same deposits, horizon, load points): the library baseline of a fit.

    The free values are kept in [0, ``fit.upper``] (``start`` clipped into it; ``bounds``:
    :class:`Bounds` — reflection, the default, which keeps a simplex off the faces, or
    scipy's, which clip); the search is :func:`search`'s: Nelder–Mead starts from the
    simplex ``start`` + ``fit.max_step`` along each value, inwards where that would leave the
    range (scipy's default, 5% of the start, is below the scale ``fit.min_step`` on which
    the objective is resolved), and stops when the simplex is smaller than ``min_step / 2``
    and its losses agree within 1 (the loss is in units of the tolerances).  The run ends
    when a point meets every target (the same rule as :func:`cdjax.fit.fit`, whose verdict it then
    gets: converged or undetermined; its Jacobian probes and region checks come on top of
    ``max_simulations``), when the optimiser stops on its own ("not
    converged": its best point misses), or when the next point would pass
    ``max_simulations`` ("not converged"; the message names the best point, which need not
    be the last).  ``known`` as in :func:`cdjax.fit.fit`.
    """
    settings = config.fit
    targets.validate([n for g in groups for n in g])
    method, bounds = _search_options(method, bounds)
    per_point = targets.n_points * settings.seeds
    if max_simulations < per_point:
        raise InputError(
            f"max_simulations = {max_simulations} is less than one evaluation ({per_point} simulations: "
            f"{targets.n_points} load point(s) × fit.seeds = {settings.seeds}): raise it to at least "
            f"{per_point}."
        )
    evaluated = loop.evaluation(config, groups, targets, tangents=False, known=known)
    start = np.clip(np.asarray(start, float), 0.0, settings.upper)
    result = FitResult(groups=groups, targets=targets, steps=[], start=start)

    class _StopSearchError(Exception):
        pass

    def objective_loss(x: np.ndarray) -> float:
        if result.simulations + per_point > max_simulations:
            raise _StopSearchError("budget")
        step = dataclasses.replace(evaluated(x), kind=method)
        result.steps.append(step)
        if on_step is not None:
            on_step(result)
        if residuals.met(step, targets, settings):
            raise _StopSearchError("met")
        return step.loss

    g = len(groups)
    try:
        search(objective_loss, start, settings, method, bounds)
        why = f"{method} stopped on its own"
    except _StopSearchError as stop:
        why = str(stop)
    if why == "met":
        best = result.steps.pop()  # the meeting point ends the trajectory (its probes go before it)
        result.steps.append(dataclasses.replace(best, kind=""))
        loop.conclude(result, evaluated, settings)
    else:
        best = min(result.steps, key=lambda st: st.loss)
        result.status = "not converged"
        reason = f"the next point would pass {max_simulations} simulations" if why == "budget" else why
        result.message = (
            f"{reason} after {len(result.steps)} points; best {residuals.outcome_text(best, targets)} at "
            + residuals.values_text([",".join(gr) for gr in groups], best.values)
            + (_on_a_bound(result.steps[-(g + 1) :], groups, settings.upper) if bounds == Bounds.CLIP else "")
        )
    if on_step is not None:
        on_step(result)
    return result


def search(
    loss_at: Callable[[np.ndarray], float],
    start: np.ndarray,
    settings: FitSettings,
    method: str = "Nelder-Mead",
    bounds: Bounds = Bounds.REFLECT,
) -> None:
    """scipy's ``method`` on ``loss_at(θ)`` (a loss in units of the tolerances), θ kept in
    [0, ``fit.upper``] by ``bounds``, until scipy stops (``loss_at`` raises to stop it
    sooner: a met target, a budget): :func:`minimize`'s search, also run on a stand-in
    for the simulation (a grid's interpolant, ``experiments/calibration_report.py``).
    Nelder–Mead starts from the simplex ``start`` + ``fit.max_step`` along each value,
    inwards where that would leave the range, and stops below ``fit.min_step / 2``."""
    method, bounds = _search_options(method, bounds)
    start = np.asarray(start, np.float64)
    options: dict[str, object] = {"maxfev": 10**6, "maxiter": 10**6}  # (the caller's budget is the limit)
    if method == "Nelder-Mead":
        inwards = np.where(start + settings.max_step <= settings.upper, 1.0, -1.0)
        simplex = np.vstack([start, start + settings.max_step * np.diag(inwards)])
        options |= {"initial_simplex": simplex, "xatol": settings.min_step / 2}
        options |= {"fatol": 1.0}  # (the loss is in units of the tolerances: < 1 is met)

    def at(u: np.ndarray) -> float:
        return loss_at(bounds.into_range(u, settings.upper))

    box = bounds.scipy_bounds(len(start), settings.upper)
    optimize.minimize(at, start, method=method, bounds=box, options=options)


def _search_options(method: str, bounds: Bounds | str) -> tuple[str, Bounds]:
    """``method`` and ``bounds`` checked (an :class:`InputError` naming the choices), ``bounds``
    as a :class:`Bounds`."""
    if method not in METHODS:
        raise InputError(f"method {method!r}: choose one of {', '.join(METHODS)}.")
    if bounds not in tuple(Bounds):
        raise InputError(f"bounds {bounds!r}: choose one of {', '.join(Bounds)}.")
    return method, Bounds(bounds)


def _on_a_bound(last: Sequence[Step], groups: tuple[tuple[str, ...], ...], upper: float) -> str:
    """The clause naming a bound that the last points all lie on ("" if none).  scipy's
    bounded optimisers clip each trial point into the range, so a Nelder–Mead simplex whose
    vertices were all clipped onto one bound stays on it: a search along that face only,
    whether or not the best point is there."""
    if len(last) < len(groups) + 1:  # (fewer points than a simplex's vertices)
        return ""
    values = np.array([st.values for st in last])
    for i, gr in enumerate(groups):
        for bound in (0.0, upper):
            if np.all(values[:, i] == bound):
                return (
                    f"; its last {len(last)} points lie on the bound {','.join(gr)} = {bound:g} "
                    "(the optimiser clips its points into the range: a simplex flattened onto a bound "
                    "searches along it only; bounds='reflect', the default, mirrors them instead)"
                )
    return ""


def verify(config: FitConfig, fitted: dict[str, float], seeds: int, first_seed: int) -> dict[str, np.ndarray]:
    """Re-simulate fitted parameters with the **exact** laws, run to the blocked state
    (:func:`cdjax.sweep.run`, batched over ``seeds`` fresh deposits from seed
    ``first_seed``).  ``fitted``: group name ("mu_t", "mu_t,mu_n") → value.

    Returns the sweep's result arrays for the one point, each of shape (seeds,).
    """
    law = config.law
    for group, value in fitted.items():
        law = dataclasses.replace(law, **{name: float(value) for name in group.split(",")})
    base = {f.name: getattr(config, f.name) for f in dataclasses.fields(CompactionConfig)}
    base["law"] = law
    base["scene"] = dataclasses.replace(config.scene, seed=first_seed)
    c = sweep.SweepConfig(**base, sweep=sweep.GridConfig(seeds=seeds))  # no axis: seed replicates
    models, states, initial = sweep.build_sweep(c)
    progress = sweep.new_progress(c)
    states, progress = sweep.run(c, models, states, progress, mesh=batch.scene_mesh())
    return {k: v.reshape(-1) for k, v in sweep.results(c, models, states, progress, initial).items()}


__all__ = ["Bounds", "bisection", "minimize", "reflected", "search", "verify"]
