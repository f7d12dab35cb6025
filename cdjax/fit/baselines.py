"""The derivative-free baseline on the fit's own objective (:func:`bisection`) and the
check of a fitted value with the exact laws on fresh deposits (:func:`verify`)."""

from __future__ import annotations

import dataclasses

import numpy as np

from cdjax import batch, sweep
from cdjax.compaction import CompactionConfig
from cdjax.fit import objective
from cdjax.fit.settings import FitConfig, Targets


def bisection(
    config: FitConfig,
    group: tuple[str, ...],
    targets: Targets,
    lower: float = 0.0,
    upper: float | None = None,
) -> tuple[float, int, list[tuple[float, float]]]:
    """Bisection on the fit's own objective (same seeds, horizon, smoothing; runs without
    tangents): the derivative-free baseline.  Evaluates both ends, then halves the bracket until the
    mean porosity is within ``fit.tolerance`` of the target (at most 30 halvings).

    Returns (value, simulations used, [(value, mean porosity) …]); value is NaN when
    the target is not bracketed by the ends (unreachable).
    """
    upper = config.fit.upper if upper is None else upper
    evaluate, scenes = objective.prepared(config, (group,), derivative=False)
    history: list[tuple[float, float]] = []

    def mean_at(x: float) -> float:
        e = float(np.mean(evaluate(np.array([x]), scenes)[0]))
        history.append((x, e))
        return e - targets.porosity

    seeds = config.fit.seeds
    r_lo, r_hi = mean_at(lower), mean_at(upper)
    for x, r in ((lower, r_lo), (upper, r_hi)):
        if abs(r) <= config.fit.tolerance:
            return x, seeds * len(history), history
    if np.sign(r_lo) == np.sign(r_hi):
        return float("nan"), seeds * len(history), history
    for _ in range(30):
        mid = 0.5 * (lower + upper)
        r = mean_at(mid)
        if abs(r) <= config.fit.tolerance:
            return mid, seeds * len(history), history
        if np.sign(r) == np.sign(r_lo):
            lower, r_lo = mid, r
        else:
            upper = mid
    return 0.5 * (lower + upper), seeds * len(history), history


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


__all__ = ["bisection", "verify"]
