"""The grid surrogate of several free values and several targets: tabulate, interpolate,
minimise, confirm.

The derivative-free baseline of a compaction-curve fit (targets at P load points, G free
values), run with the sweep alone:

1. one sweep over a regular grid of the free values × the load points on the fit's own
   deposits, each scene run to the blocked state (:func:`table`: the seed means of every
   targeted outcome at every grid node);
2. each outcome interpolated multilinearly over the grid; the loss
   Σ ((f(θ) + b − t)/tol)² (b: the bias correction, 0 at first) minimised over the grid's
   box (a dense lattice, then L-BFGS-B from its best point);
3. one confirming batch at the minimiser on the same deposits (``confirm``): met within
   every tolerance → "converged"; else the bias b becomes the confirmed values minus the
   interpolant there (the surrogate is corrected where it was wrong) and step 2 is
   repeated, at most ``confirmations`` batches in all.

Where the least-squares point misses a target, a lattice point that meets every target
(on the surrogate) is taken instead, if there is one.  Where even the bias-corrected
surrogate's best point misses a target by more than twice its tolerance (judged after the
first confirmation: the interpolant alone can be off by a tolerance) the targets are
"unreachable" within the grid's box (the message names the missed ones).
A converged point also carries :func:`cdjax.fit.determination` with the interpolant's
Jacobian and the confirmation's per-deposit values, and the :class:`Region` of values that
meet every target within its tolerance over the whole box (the surrogate bias-corrected at
the fitted point): whether the targets determine the values (``"undetermined"`` otherwise,
naming the ridge's direction or the region's extent — a curved ridge the local Jacobian
does not see).

One grid serves every target curve on the same load points (the grid's cost, G^d nodes ×
P loads × S deposits, is paid once); its resolution bounds the first interpolation's
error, which the confirmations correct.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence

import numpy as np
from scipy import interpolate, optimize

from cdjax.errors import InputError
from cdjax.fit.residuals import Determination, Region, sampling_error, values_text
from cdjax.fit.settings import CONFIRMATIONS, Targets, fit_parameter
from cdjax.report import SweepData

#: Lattice points per free value of the first minimisation (before L-BFGS-B).
LATTICE = {1: 2001, 2: 201, 3: 61}


@dataclasses.dataclass(frozen=True)
class Table:
    """Outcomes on a regular grid of G free values: ``axes`` (G ascending arrays) and the
    per-deposit values ``outcomes`` (T, n_1, …, n_G, S) of the T targeted outcomes
    (porosity at each of ``n_points`` load points, then σ⁺_zz at each when it is a
    target), with ``steps`` (P, n_1, …, n_G, S) the time steps each scene took."""

    axes: tuple[np.ndarray, ...]
    outcomes: np.ndarray
    n_points: int = 1
    steps: np.ndarray | None = None

    @property
    def means(self) -> np.ndarray:
        """(T, n_1, …, n_G) seed means."""
        return np.mean(self.outcomes, axis=-1)

    @property
    def simulations(self) -> int:
        """Scenes the grid ran: one per node, load point and deposit (σ⁺ rows are the
        same scenes as the porosity rows)."""
        return int(np.prod(self.outcomes.shape[1:]) * self.n_points)


def table(
    data: SweepData, groups: Sequence[Sequence[str]], targets: Targets, require_blocked: bool = True
) -> Table:
    """The grid of ``groups``' values (each group's names share one value: a tied group
    takes the diagonal) × ``targets``' load points in sweep ``data``, every scene blocked
    (``require_blocked``; else every scene finished: blocked or at ``rest.max_time``).
    The sweep must grid each free value and hold every load point."""
    axes = []
    for group in groups:
        if group[0] not in data.parameters:
            raise InputError(
                f"{group[0]} is not gridded in this sweep (gridded: {list(data.parameters)}): "
                "list it in [sweep]."
            )
        axes.append(np.unique(np.asarray(data.values[group[0]], np.float64)))
    kinds = ["porosity"] + ([] if targets.sigma_zz_plus is None else ["sigma_zz_plus"])
    shape = tuple(len(a) for a in axes)
    out = np.full((len(kinds) * targets.n_points, *shape, data.n_seeds), np.nan)
    steps = np.full((targets.n_points, *shape, data.n_seeds), np.nan)
    for node in np.ndindex(*shape):
        where = {
            n: float(axes[g][i]) for g, (group, i) in enumerate(zip(groups, node, strict=True)) for n in group
        }
        for k, load in enumerate(targets.points):
            idx = data.index(**where, **load)
            if idx is None:
                raise InputError(
                    f"the sweep has no (single) scene group at {where | load}: grid the free values "
                    "× the load points."
                )
            wanted = "blocked" if require_blocked else "finished"
            if not np.all(data.fields[wanted][idx]):
                raise InputError(
                    f"the sweep's scenes at {where | load} are not all {wanted}: finish it "
                    "(cdjax sweep --resume FILE)."
                )
            for j, kind in enumerate(kinds):
                out[j * targets.n_points + k][node] = data.fields[kind][idx]
            if "steps" in data.fields:
                steps[k][node] = data.fields["steps"][idx]
    return Table(tuple(axes), out, targets.n_points, steps if "steps" in data.fields else None)


@dataclasses.dataclass
class SurfaceResult:
    """A surrogate fit: ``status`` "converged", "undetermined", "unreachable" or "not
    converged", the ``values`` (G,) it ended at, each confirmation (values, per-deposit
    outcomes (T, S)) and the determination of the last one."""

    values: np.ndarray
    status: str
    message: str
    grid_simulations: int
    confirm_simulations: int = 0
    confirmed: list[tuple[np.ndarray, np.ndarray]] = dataclasses.field(default_factory=list)
    determination: Determination | None = None
    region: Region | None = None

    @property
    def simulations(self) -> int:
        """Scenes run in all: the grid's and the confirming batches'."""
        return self.grid_simulations + self.confirm_simulations


def region(
    f: Callable[[np.ndarray], np.ndarray],
    axes: tuple[np.ndarray, ...],
    target: np.ndarray,
    tolerance: np.ndarray,
    bias: np.ndarray | None = None,
    lattice: np.ndarray | None = None,
) -> Region | None:
    """The :class:`~cdjax.fit.residuals.Region` where the surrogate ``f``
    (:func:`interpolant`) + ``bias`` (T,) meets every ``target`` (T,) within its
    ``tolerance`` (T,): the bounding box of those points of ``lattice`` (default
    :func:`_lattice` of ``axes``, the box's resolution); None where none does.

    Tolerances, not the sampling error, bound it: between the nodes of a coarse grid the
    multilinear interpolant is off by more than the objective's sampling error (by a
    fraction of a tolerance, which the confirmations correct at the fitted point only), so
    a statistical region on it would measure interpolation error."""
    points = _lattice(axes) if lattice is None else lattice
    residual = f(points) + (0.0 if bias is None else bias) - np.asarray(target, float)
    inside = points[np.all(np.abs(residual) <= np.asarray(tolerance, float), axis=-1)]
    return None if len(inside) == 0 else Region(inside.min(axis=0), inside.max(axis=0))


def interpolant(grid: Table) -> Callable[[np.ndarray], np.ndarray]:
    """θ (..., G) → the multilinear interpolation of the T seed means (..., T)."""
    means = np.moveaxis(grid.means, 0, -1)  # (n_1, …, n_G, T)
    f = interpolate.RegularGridInterpolator(grid.axes, means, method="linear")
    return lambda x: f(np.clip(x, [a[0] for a in grid.axes], [a[-1] for a in grid.axes]))


def _loss(
    f: Callable[[np.ndarray], np.ndarray],
    bias: np.ndarray,
    target: np.ndarray,
    tolerance: np.ndarray,
    x: np.ndarray,
) -> np.ndarray:
    """Σ ((f(θ) + b − t)/tol)² at points ``x`` (..., G)."""
    return np.sum(((f(x) + bias - target) / tolerance) ** 2, axis=-1)


def _lattice(axes: tuple[np.ndarray, ...]) -> np.ndarray:
    """(points, G): a dense regular lattice over the axes' box (:data:`LATTICE` per value)."""
    g = len(axes)
    mesh = np.meshgrid(*(np.linspace(a[0], a[-1], LATTICE.get(g, 21)) for a in axes), indexing="ij")
    return np.stack(mesh, -1).reshape(-1, g)


def _minimise(
    loss: Callable[[np.ndarray], np.ndarray], axes: tuple[np.ndarray, ...], lattice: np.ndarray
) -> np.ndarray:
    """The minimiser of ``loss`` over the axes' box: the best point of the dense
    ``lattice`` (:func:`_lattice`), polished by L-BFGS-B (the loss is piecewise smooth: the
    lattice finds its basin)."""
    start = lattice[int(np.argmin(loss(lattice)))]
    bounds = [(float(a[0]), float(a[-1])) for a in axes]
    polished = optimize.minimize(lambda x: float(loss(x[None])[0]), start, method="L-BFGS-B", bounds=bounds)
    return polished.x if polished.fun <= float(loss(start[None])[0]) else start


def fit(
    grid: Table,
    names: Sequence[str],
    target: np.ndarray,
    tolerance: np.ndarray,
    confirm: Callable[[np.ndarray], np.ndarray],
    confirmations: int = CONFIRMATIONS.default,
    determined: float = fit_parameter("determined").default,
) -> SurfaceResult:
    """Fit on the surrogate of ``grid`` (module docstring): ``target`` and ``tolerance``
    (T,) in the rows of the table; ``confirm(values)`` → per-deposit outcomes (T, S) on
    the grid's deposits (a fit objective without tangents, or a sweep to the blocked
    state); ``names`` of the free values (messages); at most ``confirmations`` confirming
    batches (each corrects the surrogate's bias at its point); ``determined`` as
    ``fit.determined``."""
    target, tolerance = np.asarray(target, float), np.asarray(tolerance, float)
    CONFIRMATIONS.check("confirmations", confirmations)
    fit_parameter("determined").check("determined", determined)
    if target.shape != (grid.outcomes.shape[0],) or tolerance.shape != target.shape:
        raise InputError(
            f"target {target.shape}, tolerance {tolerance.shape}: give one target and one tolerance per "
            f"row of the grid's table ({grid.outcomes.shape[0]}: the porosity per load point, then σ⁺_zz)."
        )
    f = interpolant(grid)
    result = SurfaceResult(
        values=np.full(len(names), np.nan),
        status="not converged",
        message="",
        grid_simulations=grid.simulations,
    )
    bias = np.zeros_like(target)
    lattice = _lattice(grid.axes)
    on_lattice = f(lattice)  # (the interpolant there, for every batch: only the bias changes)
    for _ in range(confirmations):
        theta = _minimise(functools.partial(_loss, f, bias, target, tolerance), grid.axes, lattice)
        predicted = f(theta[None])[0] + bias
        if np.any(np.abs(predicted - target) > tolerance):
            # the least-squares point misses a target: a point that meets them all, if any
            worst = np.max(np.abs(on_lattice + bias - target) / tolerance, axis=-1)
            if worst.min() <= 1.0:
                theta = lattice[int(np.argmin(worst))]
                predicted = f(theta[None])[0] + bias
        result.values = theta
        # (judged after one confirmation: the interpolant alone can be off by a tolerance)
        if result.confirmed and np.any(np.abs(predicted - target) > 2 * tolerance):
            result.status = "unreachable"
            result.message = (
                f"cannot meet the targets within the grid's box: its best point {values_text(names, theta)} "
                f"(bias-corrected by {len(result.confirmed)} confirmation(s)) is predicted "
                f"{_misses(predicted - target, tolerance)}"
            )
            return result
        per_seed = np.asarray(confirm(theta), float)
        result.confirm_simulations += grid.n_points * per_seed.shape[1]
        result.confirmed.append((theta.copy(), per_seed))
        mean = per_seed.mean(axis=1)
        bias = mean - f(theta[None])[0]  # (the surrogate through the confirmed point)
        if np.all(np.abs(mean - target) <= tolerance):
            result.region = region(f, grid.axes, target, tolerance, bias, np.vstack([lattice, theta]))
            result.status, result.message = _verdict(f, grid, names, theta, per_seed, determined, result)
            return result
    result.message = (
        f"no confirmation within the tolerances in {confirmations} batch(es): last "
        f"{values_text(names, result.values)} "
        f"gave {_misses(result.confirmed[-1][1].mean(axis=1) - target, tolerance)}; refine the grid"
    )
    return result


def jacobian(
    f: Callable[[np.ndarray], np.ndarray], axes: tuple[np.ndarray, ...], theta: np.ndarray
) -> np.ndarray:
    """(T, G) Jacobian of the interpolant ``f`` (:func:`interpolant`) at ``theta``:
    differences over half the smallest grid cell of each axis, one-sided at the box's edge."""
    columns = []
    for i, axis in enumerate(axes):
        h = 0.5 * float(np.min(np.diff(axis)))
        hi, lo = theta.copy(), theta.copy()
        hi[i], lo[i] = min(theta[i] + h, axis[-1]), max(theta[i] - h, axis[0])
        columns.append((f(hi[None])[0] - f(lo[None])[0]) / (hi[i] - lo[i]))
    return np.stack(columns, axis=-1)


def _verdict(
    f: Callable[[np.ndarray], np.ndarray],
    grid: Table,
    names: Sequence[str],
    theta: np.ndarray,
    per_seed: np.ndarray,
    determined: float,
    result: SurfaceResult,
) -> tuple[str, str]:
    """Converged or undetermined: the confirmation's scatter through the interpolant's
    Jacobian (differences over half the smallest grid cell, one-sided at the box's edge),
    and over the whole box the :class:`Region` of values that meet every target within its
    tolerance (``result.region``): with several free values, a worst direction or a region
    wider than ± ``determined`` leaves them undetermined."""
    g = len(theta)
    d = sampling_error(per_seed, jacobian(f, grid.axes, theta))
    result.determination = d
    where = f"targets met at {values_text(names, theta)}, but they do not determine {list(names)}"
    box = result.region
    acceptable = "" if box is None else f"; every target is met within its tolerance over {box.text(names)}"
    if g > 1 and box is not None and box.wider_than(determined):
        return "undetermined", (
            f"{where}: the surrogate meets every target within its tolerance over {box.text(names)} "
            f"(±{np.max(box.half_width):.2g}: a ridge of acceptable values; the Jacobian at the fitted "
            f"point sees ±{d.worst:.2g}): tie the values, fix one, or add a target that separates them"
        )
    if d.reason == "unknown":  # fewer than 2 deposits, or no scatter: the error is not known
        return "converged", f"targets met at {values_text(names, theta)} (sampling error unknown){acceptable}"
    fitted = values_text(names, theta, d.sem)
    if g > 1 and (d.reason or d.worst > determined):
        along = ", ".join(f"{c:+.2f} {n}" for c, n in zip(d.direction, names, strict=True))
        return "undetermined", (
            f"{where}: along ({along}) the sampling error allows ±{d.worst:.2g} (interpolant's "
            f"Jacobian){acceptable}"
        )
    return "converged", (
        f"targets met, confirmed on {per_seed.shape[1]} deposits: {fitted} (sampling error){acceptable}"
    )


def _misses(residual: np.ndarray, tolerance: np.ndarray) -> str:
    return (
        "; ".join(
            f"target {k} off by {r:+.4f} (tolerance {t:g})"
            for k, (r, t) in enumerate(zip(residual, tolerance, strict=True))
            if abs(r) > t
        )
        or "within every tolerance"
    )


__all__ = ["LATTICE", "SurfaceResult", "Table", "fit", "interpolant", "jacobian", "region", "table"]
