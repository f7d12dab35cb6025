"""What an evaluated point says about the targets: the :class:`Step` (the seeds' outcomes
and derivatives at one set of free values), its residuals, loss and verdict (met), the
secant Jacobian through several steps, and how well the targets determine the values."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from scipy import optimize

from cdjax.fit.settings import FitSettings, Targets
from cdjax.statistics import mean_sem


def _per_point(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P,) means and standard errors over the seeds of per-seed ``values`` (P, S)."""
    pairs = np.array([mean_sem(row) for row in values], np.float64).reshape(-1, 2)
    return pairs[:, 0], pairs[:, 1]


@dataclasses.dataclass
class Step:
    """One iteration of a fit at P load points and S deposits: the seeds' outcomes and
    their seed-combined derivatives (one load point may be given as (S,) and (G,) arrays)."""

    values: np.ndarray  # (G,) free values
    porosity: np.ndarray  # (P, S)
    sigma_zz_plus: np.ndarray  # (P, S) [p]
    gradient_porosity: np.ndarray  # (P, G) dE/d value, median (or mean) over the seeds; NaN: no tangents
    gradient_sigma: np.ndarray  # (P, G)
    loss: float
    wall_s: float
    gradient_loss: np.ndarray | None = None  # (G,) d loss / d values, pathwise
    #: the step taken from here (adam, newton, secant, bisection, capped, probe, gauss-newton,
    #: broyden gauss-newton, secant gauss-newton, secant minimax; Nelder-Mead or Powell for
    #: :func:`cdjax.fit.minimize`), or what the row is: "jacobian probe" (a point beside the
    #: one it precedes, for a secant Jacobian, mid-fit or for the verdict), "region check"
    #: (a point beyond the acceptable region, :func:`cdjax.fit.loop.conclude`); or why the
    #: fit stopped there (unreachable, saturated, least squares, bound); empty on the last
    kind: str = ""

    def __post_init__(self) -> None:
        for name in ("porosity", "sigma_zz_plus", "gradient_porosity", "gradient_sigma"):
            setattr(self, name, np.atleast_2d(np.asarray(getattr(self, name), np.float64)))

    @property
    def means(self) -> np.ndarray:
        """(P,) mean porosity over the seeds at each load point [-]."""
        return _per_point(self.porosity)[0]

    @property
    def sems(self) -> np.ndarray:
        """(P,) standard errors of :attr:`means` (:func:`cdjax.statistics.mean_sem`)."""
        return _per_point(self.porosity)[1]

    @property
    def sigma_means(self) -> np.ndarray:
        """(P,) mean σ⁺_zz over the seeds at each load point [p]."""
        return _per_point(self.sigma_zz_plus)[0]

    @property
    def sigma_sems(self) -> np.ndarray:
        """(P,) standard errors of :attr:`sigma_means` [p]."""
        return _per_point(self.sigma_zz_plus)[1]

    @property
    def mean(self) -> float:
        """The mean porosity of a step at one load point [-] (:attr:`means` at several)."""
        return float(self._one(self.means))

    @property
    def sem(self) -> float:
        """Its standard error [-]."""
        return float(self._one(self.sems))

    @property
    def sigma_sem(self) -> float:
        """The standard error of the mean σ⁺_zz at one load point [p]."""
        return float(self._one(self.sigma_sems))

    def _one(self, per_point: np.ndarray) -> float:
        if len(per_point) != 1:
            raise ValueError(
                f"a step at {len(per_point)} load points has one value per point: use means/sems."
            )
        return float(per_point[0])


def outcome_text(step: Step, targets: Targets) -> str:
    """The step's seed means ± SEM of the targeted outcomes, for messages: "mean porosity
    0.7512 ± 0.0031 (sem)[, sigma+ 1.402 ± 0.021 p]", one value per load point."""

    def joined(means: np.ndarray, sems: np.ndarray, digits: int) -> str:
        return ", ".join(f"{m:.{digits}f} ± {e:.{digits}f}" for m, e in zip(means, sems, strict=True))

    text = f"mean porosity {joined(step.means, step.sems, 4)} (sem)"
    if targets.sigma_zz_plus is not None:
        text += f", sigma+ {joined(step.sigma_means, step.sigma_sems, 3)} p"
    if targets.loads:
        text += " at " + "; ".join(f"{n} " + ", ".join(f"{v:g}" for v in vs) for n, vs in targets.loads)
    return text


@dataclasses.dataclass(frozen=True)
class Residuals:
    """The targets of a step, one row each (porosity, then σ⁺_zz if it is a target):
    ``residual`` (T,) mean − target, ``tolerance`` (T,), ``jacobian`` (T, G) the
    seed-combined derivatives, ``per_seed`` (T, S) the seeds' values."""

    residual: np.ndarray
    tolerance: np.ndarray
    jacobian: np.ndarray
    per_seed: np.ndarray


def residuals(step: Step, targets: Targets, settings: FitSettings) -> Residuals:
    """The residuals of ``step`` at ``targets``, with the tolerances of ``settings``: the
    porosity at each load point, then σ⁺_zz at each when it is a target."""
    tolerance = targets.porosity_tolerance(settings.tolerance)
    rows = [
        (step.porosity[k], targets.porosity[k], tolerance[k], step.gradient_porosity[k])
        for k in range(targets.n_points)
    ]
    if targets.sigma_zz_plus is not None:
        rows += [
            (step.sigma_zz_plus[k], target, settings.sigma_tolerance, step.gradient_sigma[k])
            for k, target in enumerate(targets.sigma_zz_plus)
        ]
    return Residuals(
        residual=np.array([float(np.mean(v)) - t for v, t, _, _ in rows]),
        tolerance=np.array([tol for _, _, tol, _ in rows]),
        jacobian=np.array([d for _, _, _, d in rows], dtype=np.float64),
        per_seed=np.array([v for v, _, _, _ in rows], dtype=np.float64),
    )


def loss(step: Step, targets: Targets, settings: FitSettings) -> tuple[float, np.ndarray]:
    """The loss Σ ((mean − target)/tolerance)² over the targets, and its gradient in the
    free values through the step's seed-combined Jacobian."""
    r = residuals(step, targets, settings)
    scaled = r.residual / r.tolerance
    return float(scaled @ scaled), (2.0 * scaled / r.tolerance) @ r.jacobian


def met(step: Step, targets: Targets, settings: FitSettings) -> bool:
    """Whether every mean target of ``step`` is within its tolerance."""
    r = residuals(step, targets, settings)
    return bool(np.all(np.abs(r.residual) <= r.tolerance))


def resolved(distance: np.ndarray | float, settings: FitSettings) -> np.ndarray | bool:
    """Whether free values ``distance`` apart are resolved by the objective: at least
    ``fit.min_step`` (a probe of exactly min_step counts, round-off aside)."""
    return np.asarray(distance) >= settings.min_step * (1 - 1e-9)


def secant_jacobian(history: Sequence[Step], targets: Targets, settings: FitSettings) -> np.ndarray | None:
    """The Jacobian (targets × free values) of the mean targets from the evaluated points:
    a least-squares plane through the last point and the others nearest to it — up to 2G
    of them (G free values; all there are if fewer), more until their displacements from
    the last point span every direction by at least ``fit.min_step`` (smallest singular
    value) — or None if all the points together do not.  Unlike the seed-combined
    pathwise derivative it measures the slope of the seed-mean objective itself, at the
    scale ``min_step`` on which that objective is resolved."""
    if len(history) < 2:
        return None
    xs = np.array([st.values for st in history], dtype=np.float64)
    ys = np.array([residuals(st, targets, settings).residual for st in history])
    g = xs.shape[1]
    order = np.argsort(np.linalg.norm(xs - xs[-1], axis=1), kind="stable")
    near = order[: min(len(xs), 2 * g + 1)]
    for k in range(len(near), len(xs) + 1):  # the fewest nearest points that span
        near = order[:k]
        spread = np.linalg.svd(xs[near] - xs[-1], compute_uv=False)[-1]
        if len(near) > g and resolved(spread, settings):
            break
    else:
        return None
    d = xs[near] - xs[-1]
    design = np.hstack([np.ones((len(near), 1)), d])
    coefficients = np.linalg.lstsq(design, ys[near], rcond=None)[0]  # (1 + G, T)
    return coefficients[1:].T


def has_pathwise(step: Step) -> bool:
    """Whether ``step`` has finite pathwise derivatives of its porosity (NaN: evaluated
    without tangents)."""
    return bool(np.all(np.isfinite(step.gradient_porosity)))


def broyden_jacobian(history: Sequence[Step], targets: Targets, settings: FitSettings) -> np.ndarray | None:
    """The Jacobian (targets × free values: porosity rows per unit of each value, σ⁺_zz
    rows in p per unit) at the last of ``history``: :func:`broyden_update`'s."""
    return broyden_update(history, targets, settings)[0]


def broyden_update(
    history: Sequence[Step], targets: Targets, settings: FitSettings
) -> tuple[np.ndarray | None, int]:
    """(J, n): the pathwise Jacobian of the latest point of ``history`` whose target rows
    are finite (in a Gauss–Newton fit the first point, the only one run with tangents),
    corrected along each of the n later moves by Broyden's rank-one update
    J ← J + (Δr − J Δx) Δxᵀ / |Δx|² (|·| Euclidean): the updated J reproduces the measured
    change of the seed-mean residuals along the move and keeps the pathwise slopes across
    it.  A move shorter than ``fit.min_step`` is taken together with the next (the
    objective does not resolve it).  (None, 0) where no point has pathwise derivatives.

    Pathwise slopes through a compaction overestimate the seed-mean ones (4–40× on the
    300-sphere fit scene): a move corrects them along its direction at the cost of a plain
    simulation instead of a tangent one (≈ 5× a plain one there).  The first move runs from
    a tangent run to a plain one, whose outcomes differ by round-off amplified by the
    compaction (0.0008 in the mean porosity at the lowest load of the calibration study) —
    a perturbation of the kind any change of the values makes, which ``fit.min_step`` is
    chosen to resolve."""
    anchors = [
        k for k, st in enumerate(history) if np.all(np.isfinite(residuals(st, targets, settings).jacobian))
    ]
    if not anchors:
        return None, 0
    k = anchors[-1]
    anchor = residuals(history[k], targets, settings)
    jac, x, r, n = anchor.jacobian, history[k].values, anchor.residual, 0
    for st in history[k + 1 :]:
        dx = st.values - x
        if not resolved(np.linalg.norm(dx), settings):
            continue
        dr = residuals(st, targets, settings).residual - r
        jac = jac + np.outer(dr - jac @ dx, dx) / (dx @ dx)
        x, r, n = st.values, r + dr, n + 1
    return jac, n


def unmeasured_directions(history: Sequence[Step], settings: FitSettings) -> np.ndarray:
    """(k, G): an orthonormal basis of the directions of the free values along which the
    evaluated points do not resolve the objective at the last of ``history``: where the
    displacements of the others from it spread by less than ``fit.min_step`` (their right
    singular vectors of singular value below it, and the directions none of them has).
    Empty (k = 0) where a secant Jacobian can be measured (:func:`secant_jacobian`); the
    coordinate axes where no displacement is resolved."""
    xs = np.array([st.values for st in history], dtype=np.float64)
    g = xs.shape[1]
    d = xs[:-1] - xs[-1]
    if len(d) == 0:
        return np.eye(g)
    _, s, vt = np.linalg.svd(d, full_matrices=True)
    spread = np.zeros(g)
    spread[: len(s)] = s
    unresolved = ~resolved(spread, settings)
    return np.eye(g) if np.all(unresolved) else vt[unresolved]


@dataclasses.dataclass(frozen=True)
class Determination:
    """How well the targets pin the free values down at a step.

    ``sem`` (G,) the values' standard errors; ``direction`` (G,, unit) the worst-determined
    direction and ``worst`` its standard error, both in units of the free values.
    ``reason`` is "" when they are known, else why not: "fewer targets than free values",
    "singular" (the targets do not change along ``direction``: inf), or "unknown" (fewer
    than 2 deposits, or no spread among them: NaN)."""

    sem: np.ndarray
    direction: np.ndarray
    worst: float
    reason: str = ""


def determination(step: Step, targets: Targets, jacobian: np.ndarray | None = None) -> Determination:
    """The free values' sampling error at ``step``: :func:`sampling_error` of its targets'
    per-deposit values (porosity at each load point, and σ⁺_zz when it is a target: they
    come from the same deposits, so their correlation counts) through the seed-combined
    Jacobian, or through ``jacobian`` (e.g. :func:`secant_jacobian`: the pathwise one
    overestimates slopes)."""
    r = residuals(step, targets, FitSettings())
    return sampling_error(r.per_seed, r.jacobian if jacobian is None else jacobian)


@dataclasses.dataclass(frozen=True)
class Region:
    """The free values that meet every target within its tolerance — the answers as
    acceptable as the fitted one: the bounding box ``low``, ``high`` (G,) of them.  Where
    the targets leave a ridge it is long along the ridge.  From a grid surrogate over its
    whole box (:func:`cdjax.fit.surface.region`: a curved ridge too) or from the linear
    model at the fitted point (:func:`acceptable_region`)."""

    low: np.ndarray
    high: np.ndarray

    @property
    def half_width(self) -> np.ndarray:
        """(G,) half the box's extent along each value."""
        return 0.5 * (np.asarray(self.high) - np.asarray(self.low))

    def wider_than(self, determined: float) -> bool:
        """Whether the values are not determined by it: a half-width above ``determined``
        (``fit.determined``) along some value."""
        return bool(np.max(self.half_width) > determined)

    def text(self, names: Sequence[str]) -> str:
        """ "mu_t 0.22…0.44, mu_n 0.15…2" for messages."""
        return ", ".join(
            f"{n} {lo:.3g}…{hi:.3g}" for n, lo, hi in zip(names, self.low, self.high, strict=True)
        )


def values_text(names: Sequence[str], values: np.ndarray, sem: np.ndarray | None = None) -> str:
    """ "mu_t = 0.3086, mu_n = 0.3721" (with ``sem``: "mu_t = 0.3086 ± 0.017, …") for messages."""
    if sem is None:
        return ", ".join(f"{n} = {v:.4f}" for n, v in zip(names, values, strict=True))
    return ", ".join(f"{n} = {v:.4f} ± {e:.2g}" for n, v, e in zip(names, values, sem, strict=True))


def acceptable_region(
    residual: np.ndarray, tolerance: np.ndarray, jacobian: np.ndarray, values: np.ndarray, upper: float
) -> Region | None:
    """The :class:`Region` of the linear model r + J (θ − θ̂) at the fitted values θ̂
    (``values`` (G,), ``residual``, ``tolerance`` (T,), ``jacobian`` (T, G)): the θ in
    [0, ``upper``]^G with every |r + J (θ − θ̂)| ≤ tolerance, each bound a linear program
    (scipy's HiGHS), clipped to the range; None where there is no such θ (the targets not
    met at θ̂ nor near it) or the Jacobian is not finite.  A linearisation over the whole
    range: it follows a straight ridge to the box's edge, not a curved one."""
    jac = np.asarray(jacobian, np.float64)
    values = np.asarray(values, np.float64)
    if not np.all(np.isfinite(jac)):
        return None
    a_ub = np.vstack([jac, -jac])
    b_ub = np.concatenate([tolerance - residual + jac @ values, tolerance + residual - jac @ values])
    bounds = [(0.0, upper)] * len(values)
    low, high = np.empty_like(values), np.empty_like(values)
    for g in range(len(values)):
        for sign, out in ((1.0, low), (-1.0, high)):
            cost = np.zeros_like(values)
            cost[g] = sign
            solved = optimize.linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
            if not solved.success:
                return None
            out[g] = solved.x[g]
    return Region(np.clip(low, 0.0, upper), np.clip(high, 0.0, upper))


def region_ends(box: Region, values: np.ndarray, settings: FitSettings) -> list[tuple[int, np.ndarray]]:
    """Where to check an acceptable region ``box`` of the fitted values ``values`` (G,) by
    simulation: (side, point) for side −1 (below) and +1 (above) along the free value g
    the region spans most — its face there pushed out by (``fit.region_check`` − 1) × its
    half-width along g (2: half its extent beyond the face; at least ``fit.min_step``, the
    least distance the objective resolves), the other values at the fitted ones.  A face
    at the range [0, ``fit.upper``] has nothing beyond it: no point."""
    values = np.asarray(values, np.float64)
    low, high = np.asarray(box.low, np.float64), np.asarray(box.high, np.float64)
    g = int(np.argmax(high - low))
    push = max((settings.region_check - 1.0) * 0.5 * (high[g] - low[g]), settings.min_step)
    ends = []
    for side, face in ((-1, low[g]), (1, high[g])):
        at = values.copy()
        at[g] = np.clip(face + side * push, 0.0, settings.upper)
        if resolved(abs(at[g] - face), settings):
            ends.append((side, at))
    return ends


def mean_covariance(per_seed: np.ndarray) -> np.ndarray | None:
    """(T, T) covariance of the seed means of T outcomes from their values on S deposits
    (``per_seed`` (T, S)): the deposits' covariance over S.  With as many outcomes as
    deposits or more (T ≥ S) the T × T covariance cannot be estimated (rank ≤ S − 1: its
    inverse would call unobserved directions exact), so only its diagonal is kept (the
    outcomes' correlation left out).  None with fewer than 2 deposits or no spread."""
    per_seed = np.atleast_2d(np.asarray(per_seed, np.float64))
    t, n = per_seed.shape
    if n < 2:
        return None
    sigma = np.atleast_2d(np.cov(per_seed)) / n
    if t >= n:
        sigma = np.diag(np.diag(sigma))
    if not np.all(np.isfinite(sigma)) or np.any(np.diag(sigma) <= 0):
        return None
    return sigma


def sampling_error(per_seed: np.ndarray, jacobian: np.ndarray) -> Determination:
    """How well T targets pin G free values down: the covariance Σ of the mean targets
    over the S deposits (``per_seed`` (T, S)) mapped through the Jacobian J (T, G),
    C = J⁻¹ Σ J⁻ᵀ (as many targets as values; (Jᵀ Σ⁻¹ J)⁻¹ with more).  Values along a
    direction in which the targets hardly change (a ridge of equal targets) get a large
    error (:func:`mean_covariance`: its diagonal only with as many targets as deposits or
    more).  A linearisation at one point: a ridge that curves away from the Jacobian's
    weakest direction is not seen (:func:`cdjax.fit.surface.region` follows it over a grid)."""
    jac = np.asarray(jacobian, np.float64)
    t, g = jac.shape
    ok = np.all(np.isfinite(jac))
    _, sv, vt = np.linalg.svd(np.nan_to_num(jac))
    direction = vt[-1]
    if t < g:
        return Determination(np.full(g, np.inf), direction, float("inf"), "fewer targets than free values")
    if not ok or sv[-1] <= 1e-12 * sv[0] or sv[0] == 0:
        return Determination(np.full(g, np.inf), direction, float("inf"), "singular")
    sigma = mean_covariance(per_seed)
    if sigma is None:
        return Determination(np.full(g, np.nan), direction, float("nan"), "unknown")
    if t == g:  # C = J⁻¹ Σ J⁻ᵀ (Σ may be singular: perfectly correlated targets)
        inverse = np.linalg.inv(jac)
        cov = inverse @ sigma @ inverse.T
    else:  # more targets than values: the weighted least-squares covariance
        cov = np.linalg.pinv(jac.T @ np.linalg.pinv(sigma) @ jac)
    eigenvalues, vectors = np.linalg.eigh(cov)
    return Determination(np.sqrt(np.diag(cov)), vectors[:, -1], float(np.sqrt(eigenvalues[-1])))


__all__ = [
    "Determination",
    "Region",
    "Residuals",
    "Step",
    "acceptable_region",
    "broyden_jacobian",
    "broyden_update",
    "determination",
    "has_pathwise",
    "loss",
    "mean_covariance",
    "met",
    "outcome_text",
    "region_ends",
    "residuals",
    "resolved",
    "sampling_error",
    "secant_jacobian",
    "unmeasured_directions",
    "values_text",
]
