"""A derivative-free fit from one batched sweep: grid, interpolate, confirm.

The baseline a user can run with the sweep alone (``cdjax sweep``, no derivatives):

1. one batch over a grid of the free value on the fit's own deposits (``fit.seeds``
   deposits from ``scene.seed``), each scene run to the blocked state;
2. the seed-mean porosity along the grid (:func:`curve`) interpolated linearly to the
   target between the neighbouring grid values that bracket it (:func:`crossing`);
3. one confirming batch at the interpolated value on the same deposits
   (:func:`cdjax.fit.verify`); when it misses the target by more than
   ``fit.tolerance``, the confirmed point joins the table and step 2 is repeated, at
   most ``confirmations`` batches in all (:func:`fit`).  A grid value whose mean is
   already within the tolerance is the answer, without a confirming batch.

A target that no grid value brackets is *unreachable* within the grid's range, with the
reason (every mean above it; every mean below it, the largest at an interior value:
the porosity saturates).  One grid serves every target of the same free value, which is
where this baseline is cheapest (``experiments/fit_verify.py`` compares its cost with
the gradient fit and bisection).  One free value (or one tied group, μ_t = μ_n = μ̃)
and a porosity target only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from cdjax.errors import InputError
from cdjax.fit.settings import CONFIRMATIONS, Targets, fit_parameter
from cdjax.params import SAME_VALUE
from cdjax.report import SweepData
from cdjax.statistics import mean_sem


@dataclasses.dataclass(frozen=True)
class Curve:
    """Porosity along a grid of one free value: ``values`` (V,) ascending, ``porosity``
    and ``blocked`` per value and deposit (V, S), and the time steps each scene took
    (``steps``, V × S, where the sweep recorded them: the grid's cost)."""

    values: np.ndarray
    porosity: np.ndarray
    blocked: np.ndarray
    steps: np.ndarray | None = None

    @property
    def mean(self) -> np.ndarray:
        """(n,) the seed-mean porosity at each value."""
        return np.mean(self.porosity, axis=1)

    @property
    def sem(self) -> np.ndarray:
        """(n,) its standard error over the deposits."""
        return np.array([mean_sem(row)[1] for row in self.porosity])


def curve(
    data: SweepData,
    group: Sequence[str],
    fixed: Mapping[str, float] | None = None,
    require_blocked: bool = True,
) -> Curve:
    """The points of sweep ``data`` where the names of ``group`` share one value (the
    free value; a tied group ``("mu_t", "mu_n")`` takes the diagonal) and every parameter
    of ``fixed`` has the given value (e.g. ``{"mu_n": 0.0}`` for μ_t alone).  Parameters
    off the grid take their value from the stored config.  Every scene must have blocked
    (``require_blocked``; else only have a result)."""
    fixed = dict(fixed or {})
    name = ",".join(group)
    _check_gridded(data, group, fixed)
    xs, rows, blocked, steps = _on_line(data, group, fixed)
    if len(xs) < 2:
        raise InputError(
            f"the sweep holds {len(xs)} point(s) with {name} free and {fixed or 'nothing else'} fixed; "
            "a surrogate needs a grid of at least 2 values of the free parameter."
        )
    order = np.argsort(xs)
    values = np.asarray(xs)[order]
    if np.any(np.isclose(np.diff(values), 0.0, **SAME_VALUE)):
        raise InputError(
            f"the sweep holds several points at one value of {name} with {fixed or 'nothing'} fixed: "
            "fix the other gridded parameters (argument fixed)."
        )
    porosity, blocked_ = np.asarray(rows)[order], np.asarray(blocked)[order]
    bad = [
        f"{x:g}"
        for x, e, b in zip(values, porosity, blocked_, strict=True)
        if not ((np.all(b) or not require_blocked) and np.all(np.isfinite(e)))
    ]
    if bad:
        raise InputError(
            f"the sweep's scenes at {name} = {', '.join(bad)} are not all blocked (or have no result): "
            "finish the sweep (cdjax sweep --resume FILE) before interpolating on it."
        )
    return Curve(
        values=values,
        porosity=porosity,
        blocked=blocked_,
        steps=None if steps is None else np.asarray(steps)[order],
    )


def _check_gridded(data: SweepData, group: Sequence[str], fixed: Mapping[str, float]) -> None:
    """Refuse a sweep that does not grid the free value, or whose config gives a fixed
    parameter off the grid another value than ``fixed``."""
    if group[0] not in data.parameters:
        raise InputError(
            f"{group[0]} is not gridded in this sweep (gridded: {list(data.parameters)}): a surrogate "
            f"needs a sweep over the free value; list {group[0]} in [sweep]."
        )
    for k, v in fixed.items():
        if (
            k not in data.parameters
            and k in data.off_grid
            and not np.isclose(data.off_grid[k], v, **SAME_VALUE)
        ):
            raise InputError(
                f"{k} is not gridded in this sweep and is {data.off_grid[k]:g} in its config, not {v:g}."
            )


def _on_line(
    data: SweepData, group: Sequence[str], fixed: Mapping[str, float]
) -> tuple[list[float], list[np.ndarray], list[np.ndarray], list[np.ndarray] | None]:
    """The grid points on the line of the free value (every name of ``group`` at one value,
    ``fixed`` as given), in grid order: values, per-deposit porosity, blocked flags and
    time steps each scene took (None where the sweep has not recorded them)."""
    has_steps = "steps" in data.fields
    xs, rows, blocked, steps = [], [], [], []
    for idx, point in data.grid():
        merged = {**data.off_grid, **point}
        missing = [n for n in (*group, *fixed) if n not in merged]
        if missing:
            raise InputError(f"the sweep has no value of {missing}: it is not a grid of {list(group)}.")
        x = merged[group[0]]
        if not all(np.isclose(merged[n], x, **SAME_VALUE) for n in group[1:]):
            continue
        if not all(np.isclose(merged[k], v, **SAME_VALUE) for k, v in fixed.items()):
            continue
        xs.append(x)
        rows.append(data.fields["porosity"][idx])
        blocked.append(data.fields["blocked"][idx])
        steps.append(data.fields["steps"][idx] if has_steps else None)
    return xs, rows, blocked, steps if has_steps else None


@dataclasses.dataclass(frozen=True)
class Crossing:
    """Where a table of (value, mean porosity) crosses the target.

    ``value`` is NaN when no pair of neighbouring values brackets the target
    (``reachable`` false, ``message`` says why)."""

    value: float
    reachable: bool
    message: str


def crossing(values: np.ndarray, means: np.ndarray, sems: np.ndarray, target: float, name: str) -> Crossing:
    """Linear interpolation of ``means`` (at ascending ``values``; ``sems`` their standard
    errors, quoted where none crosses) to ``target`` between the first pair of neighbours on
    opposite sides of it (a value that hits the target exactly is returned as is);
    ``name`` of the value, for the messages.  Several crossings (a noisy plateau) are reported in the
    message; the first is taken."""
    values, means = np.asarray(values, float), np.asarray(means, float)
    if not (np.all(np.diff(values) > 0) and np.all(np.isfinite(means))):
        raise InputError(f"crossing needs ascending values and finite means, got {values} and {means}.")
    r = means - target
    hits = [k for k in range(len(values) - 1) if r[k] == 0 or r[k] * r[k + 1] < 0]
    if r[-1] == 0:
        hits.append(len(values) - 1)
    if not hits:
        lo, hi = int(np.argmin(means)), int(np.argmax(means))
        if r[lo] > 0:
            k, reason = lo, f"the lowest mean porosity on the grid, {means[lo]:.4f} ± {sems[lo]:.4f}"
        else:
            inside = 0 < hi < len(values) - 1
            k = hi
            reason = f"the highest mean porosity on the grid, {means[hi]:.4f} ± {sems[hi]:.4f}" + (
                " (the porosity saturates inside the grid)" if inside else ""
            )
        side = "above" if r[k] > 0 else "below"
        return Crossing(
            value=float("nan"),
            reachable=False,
            message=(
                f"cannot reach the target {target}: {reason} ({name} = {values[k]:g}) lies {side} it, "
                f"and no value of the grid [{values[0]:g}, {values[-1]:g}] crosses it; choose a target "
                f"within [{means.min():.4f}, {means.max():.4f}] or extend the grid"
            ),
        )
    k = hits[0]
    if r[k] == 0 or k == len(values) - 1:
        x = float(values[k])
    else:
        x = float(values[k] - r[k] * (values[k + 1] - values[k]) / (r[k + 1] - r[k]))
    note = f" (the grid crosses it {len(hits)} times: the first crossing is taken)" if len(hits) > 1 else ""
    return Crossing(value=x, reachable=True, message=f"interpolated {name} = {x:.4g}{note}")


@dataclasses.dataclass
class SurrogateResult:
    """A surrogate fit: ``status`` "converged", "unreachable" or "not converged"; the
    table of (value, mean porosity, sem) it interpolated on (grid, then confirmations)."""

    group: tuple[str, ...]
    target: float
    value: float
    status: str
    message: str
    grid_simulations: int
    confirm_simulations: int
    table: list[tuple[float, float, float]]
    confirmed: list[tuple[float, float, float]]

    @property
    def simulations(self) -> int:
        """Scenes run in all: the grid's and the confirming batches'."""
        return self.grid_simulations + self.confirm_simulations


def fit(
    grid: Curve,
    group: Sequence[str],
    target: float,
    tolerance: float,
    confirm: Callable[[float], np.ndarray],
    confirmations: int = 2,
) -> SurrogateResult:
    """Interpolate ``grid`` to ``target`` and confirm (module docstring).

    ``confirm(value)`` runs the confirming batch and returns the per-deposit blocked
    porosities on the grid's deposits (e.g. :func:`cdjax.fit.verify`'s ``porosity``).
    Converged when a confirmation is within ``tolerance`` of the target.
    """
    Targets(porosity=target).validate()
    CONFIRMATIONS.check("confirmations", confirmations)
    fit_parameter("tolerance").check("tolerance", tolerance)
    name = ",".join(group)
    seeds = grid.porosity.shape[1]
    table = [(float(x), float(m), float(s)) for x, m, s in zip(grid.values, grid.mean, grid.sem, strict=True)]
    result = SurrogateResult(
        group=tuple(group),
        target=target,
        value=float("nan"),
        status="not converged",
        message="",
        grid_simulations=grid.porosity.size,
        confirm_simulations=0,
        table=table,
        confirmed=[],
    )
    for _ in range(confirmations):
        xs, ms, ss = (np.array(c) for c in zip(*sorted(result.table), strict=True))
        best = int(np.argmin(np.abs(ms - target)))
        if not result.confirmed and abs(ms[best] - target) <= tolerance:  # the grid meets it
            result.value, result.status = float(xs[best]), "converged"
            result.message = (
                f"target met on the grid: {name} = {xs[best]:g} gives {ms[best]:.4f} ± {ss[best]:.4f} "
                f"(sem) on {seeds} deposits"
            )
            return result
        cross = crossing(xs, ms, ss, target, name)
        if not cross.reachable:
            result.status, result.message = "unreachable", cross.message
            return result
        e = np.asarray(confirm(cross.value), float)
        mean, sem = mean_sem(e)
        result.confirm_simulations += len(e)
        result.confirmed.append((cross.value, mean, sem))
        result.table.append((cross.value, mean, sem))
        result.value = cross.value
        if abs(mean - target) <= tolerance:
            result.status = "converged"
            result.message = (
                f"target met: {cross.message}, confirmed {mean:.4f} ± {sem:.4f} (sem) on {len(e)} deposits"
            )
            return result
    result.message = (
        f"no confirmation within {tolerance} of {target} in {confirmations} batch(es): last {name} = "
        f"{result.value:.4g} gave {result.confirmed[-1][1]:.4f}; allow more confirmations or refine "
        "the grid around it"
    )
    return result


__all__ = ["Crossing", "Curve", "SurrogateResult", "crossing", "curve", "fit"]
