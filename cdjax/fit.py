"""Fitting contact parameters to a target porosity (and σ⁺_zz) with optax.

The inverse of Fig. 5: which μ_t, μ_n (or μ, F_coh, d_coh) give a measured porosity?
Each iteration is one batched simulation of ``fit.seeds`` deposits (the same deposits
every iteration: common random numbers, so the objective is a deterministic function
of the parameters) over a fixed horizon (:mod:`cdjax.derivatives`), with the outcome's
forward-mode derivative combined over the seeds (``fit.seed_average``: the median by
default — pathwise derivatives through a compaction are heavy-tailed, one seed's can be
10⁵ times the slope of the seed-averaged curve, see ``experiments/gradient_quality.py``).
The runs use the laws of temperature ``fit.smoothing`` (default 0: the exact laws; the
study found smoothing the friction laws makes the pathwise derivatives worse, not
better); a fitted value is verified with the exact laws to the blocked state on fresh
seeds (:func:`verify`, ``experiments/fit_verify.py``).

Free parameters are groups of law parameters that share one value (``"mu_t"``, or
``"mu_t,mu_n"`` for μ_t = μ_n = μ̃), kept in [0, ``fit.upper``] by projection after each
step.  The loss is ((Ē − E*)/tol_E)² [+ ((σ̄⁺ − σ⁺*)/tol_σ)²]; the step is optax's
``adam`` (default) or a Gauss–Newton step (``fit.optimizer = "gauss-newton"``, capped
at ``fit.max_step``) from the Jacobian — the secant one through the evaluated points
once they span the free values (:func:`secant_jacobian`), the pathwise one before; for
one free value and a porosity target it is safeguarded: :func:`safeguarded_newton`.  A fit stops when
every target is met within its tolerance ("converged"), when a parameter sits on a
bound and the step points outwards (confirmed by a secant for one free value, twice
in a row for several; "unreachable", with the
porosity at the bound), or after ``fit.max_iterations`` ("not converged").  Several free
values that meet their targets but are not pinned down by them within the objective's
sampling error (``fit.determined``, :func:`determination`, with the secant Jacobian of the
evaluated points — where they do not span the free values yet, each value is first probed by
``fit.min_step``) end "undetermined": the fit names the ridge direction instead of returning
one point of it as the answer.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh

from cdjax import batch, buffers, derivatives, io, sweep
from cdjax.compaction import CompactionConfig, build, deposit
from cdjax.errors import InputError
from cdjax.model import Model, State
from cdjax.params import AT_LEAST_ONE, POSITIVE, SEEDS, SMOOTHING, Param, Rows
from cdjax.statistics import mean_sem


class Optimizer(enum.StrEnum):
    """The step of a fit iteration."""

    ADAM = "adam"  #: optax's adam
    GAUSS_NEWTON = "gauss-newton"  #: Gauss–Newton from the same Jacobian, capped at fit.max_step


class SeedAverage(enum.StrEnum):
    """How the seeds' pathwise derivatives are combined."""

    MEDIAN = "median"
    MEAN = "mean"


@dataclasses.dataclass(frozen=True)
class FitSettings:
    seeds: int = SEEDS.field(doc="deposits per evaluation, seeds scene.seed, scene.seed + 1, …")
    horizon: float = Param(
        800.0, "τ", "fixed simulated time of every run, long enough to block", interval=POSITIVE
    ).field()
    smoothing: float = SMOOTHING.field(doc="temperature of the smoothed laws in the fit runs (0: exact)")
    # (Param.field returns a dataclasses.field: an enum default is immutable)
    optimizer: Optimizer = Param(Optimizer.ADAM, "-", "the step", kind=Optimizer).field()  # noqa: RUF009
    learning_rate: float = Param(
        0.1, "-", "adam's step size, in units of the free parameters", interval=POSITIVE
    ).field()
    max_step: float = Param(0.3, "-", "largest Gauss–Newton step of a parameter", interval=POSITIVE).field()
    min_step: float = Param(
        0.05,
        "-",
        "smallest step of one free value while the target is missed by more than twice the "
        "tolerance, and the least spacing of two values whose secant is trusted (the objective "
        "cannot resolve closer values: it is rough on that scale)",
        interval=POSITIVE,
    ).field()
    max_iterations: int = Param(20, "-", "optimizer steps at most", kind=int, interval=AT_LEAST_ONE).field()
    tolerance: float = Param(
        0.01, "-", "|mean porosity − target| that counts as met", interval=POSITIVE
    ).field()
    sigma_tolerance: float = Param(
        0.1, "p", "|mean σ⁺_zz − target| that counts as met", interval=POSITIVE
    ).field()
    upper: float = Param(2.0, "-", "free parameters are kept in [0, upper]", interval=POSITIVE).field()
    neighbor_factor: float = Param(
        3.0, "-", "neighbour-list head room for the compaction", interval=AT_LEAST_ONE
    ).field()
    seed_average: SeedAverage = Param(  # noqa: RUF009
        SeedAverage.MEDIAN, "-", "how the seeds' derivatives are combined", kind=SeedAverage
    ).field()
    determined: float = Param(
        0.1,
        "-",
        "largest standard error of several fitted values along their worst-determined direction "
        "(the objective's sampling error through the Jacobian, in units of the free values: "
        "dimensionless for the friction thresholds) with which they count as determined",
        interval=POSITIVE,
    ).field()


@dataclasses.dataclass(frozen=True)
class FitConfig(CompactionConfig):
    """A compaction config (its law gives the start values and the fixed parameters)
    plus the fit settings."""

    fit: FitSettings = FitSettings()


@dataclasses.dataclass(frozen=True)
class Targets:
    """What to fit: a mean porosity E* [-] and optionally a mean σ⁺_zz [p]."""

    porosity: float
    sigma_zz_plus: float | None = None

    def validate(self) -> None:
        if not 0 < self.porosity < 1:
            raise InputError(f"the target porosity must lie in (0, 1), got {self.porosity}.")
        if self.sigma_zz_plus is not None and not self.sigma_zz_plus >= 0:
            raise InputError(f"the target σ⁺_zz must be >= 0 (units of p), got {self.sigma_zz_plus}.")


def parse_free(free: Sequence[str]) -> tuple[tuple[str, ...], ...]:
    """``["mu_t", "mu_n"]`` → two free values; ``["mu_t,mu_n"]`` → one shared value."""
    groups = tuple(tuple(n.strip() for n in f.split(",")) for f in free)
    names = [n for g in groups for n in g]
    derivatives.check_names(names)
    return groups


@dataclasses.dataclass
class Step:
    """One iteration of a fit (means over the seeds; per-seed values alongside)."""

    values: np.ndarray  # (G,) free values
    porosity: np.ndarray  # (S,)
    sigma_zz_plus: np.ndarray  # (S,) [p]
    gradient_porosity: np.ndarray  # (G,) dE/d value, median (or mean) over the seeds
    gradient_sigma: np.ndarray  # (G,)
    loss: float
    wall_s: float
    gradient_loss: np.ndarray | None = None  # (G,) d loss / d values, pathwise
    kind: str = ""  # step from here: adam, newton, secant, bisection, capped, probe, gauss-newton,
    # secant gauss-newton; "jacobian probe": a point beside the fitted one, for the verdict
    # (or why the fit stopped: unreachable, saturated)

    @property
    def mean(self) -> float:
        return float(np.mean(self.porosity))

    @property
    def sem(self) -> float:
        return mean_sem(self.porosity)[1]

    @property
    def sigma_sem(self) -> float:
        return mean_sem(self.sigma_zz_plus)[1]


@dataclasses.dataclass
class FitResult:
    groups: tuple[tuple[str, ...], ...]
    targets: Targets
    steps: list[Step]
    status: str = "running"  # "converged", "undetermined", "unreachable", "not converged"
    message: str = ""
    #: the free values' sampling error behind a "converged" or "undetermined" verdict
    determination: Determination | None = None

    @property
    def fitted(self) -> dict[str, float]:
        last = self.steps[-1].values
        return {",".join(g): float(v) for g, v in zip(self.groups, last, strict=True)}

    @property
    def simulations(self) -> int:
        return sum(len(s.porosity) for s in self.steps)


class Scenes(NamedTuple):
    """The scenes a fit's objective runs: stacked models and their initial states."""

    models: Model
    states: State


def build_batch(config: FitConfig) -> Scenes:
    """The scenes of the fit's seeds: models with every row and the laws of temperature
    ``fit.smoothing``, and their deposits with buffers for the whole horizon."""
    models, states = [], []
    for k in range(config.fit.seeds):
        scene = dataclasses.replace(config.scene, seed=config.scene.seed + k)
        c = dataclasses.replace(config, scene=scene)
        m, s = build(c, deposit(c), rows=Rows())
        models.append(derivatives.smoothed(m, config.fit.smoothing))
        states.append(s)
    states = buffers.sized_for_compaction(models, states, config.fit.neighbor_factor)
    return Scenes(batch.stack(models), batch.stack(states))


def evaluator(
    config: FitConfig,
    groups: tuple[tuple[str, ...], ...],
    derivative: bool = True,
    mesh: Mesh | None = None,
    layout: batch.Layout | None = None,
) -> Callable[[np.ndarray, Scenes], tuple[np.ndarray, ...]]:
    """(values (G,), :class:`Scenes`) → per-scene porosity and σ⁺_zz (S,),
    and (``derivative``) their Jacobians (S, G).

    Compiled once per buffer size; the models are arguments, so scenes may differ in any
    array parameter (their loads, say).  The scenes are split over the devices of ``mesh``
    and run in ``layout`` (:func:`cdjax.batch.map_scenes`; defaults: every device — one
    XLA CPU device per core — and the backend's layout).  Without ``derivative`` the run
    carries no tangents: the objective alone, at the cost of one plain simulation per
    scene (the derivative-free baselines use it).
    """
    names = tuple(n for g in groups for n in g)
    column = np.array([k for k, g in enumerate(groups) for _ in g])
    n_steps = round(config.fit.horizon / config.solver.dt)
    tie = np.eye(len(groups))[column]  # (P, G): names ← groups
    if derivative:  # (one tangent per free value, not per name: μ̃ of μ_t = μ_n costs one)
        g = derivatives.jacobian_function(names, n_steps, "forward", tie=tie)

        def one(values: jax.Array, m: Model, s: State) -> tuple[jax.Array, ...]:
            out, d, overflow = g(m, values, s)
            return out.porosity, out.sigma_zz_plus, d.porosity, d.sigma_zz_plus, overflow

    else:
        f = derivatives.outcome_function(names, n_steps)

        def one(values: jax.Array, m: Model, s: State) -> tuple[jax.Array, ...]:
            out, overflow = f(m, jnp.asarray(tie, values.dtype) @ values, s)
            return out.porosity, out.sigma_zz_plus, overflow

    mesh = batch.scene_mesh() if mesh is None else mesh
    layout = batch.default_layout(mesh) if layout is None else batch.Layout(layout)
    run = jax.jit(batch.map_scenes(one, mesh, layout, n_shared=1))

    def evaluate(values: np.ndarray, scenes: Scenes) -> tuple[np.ndarray, ...]:
        dtype = scenes.models.solver.dt.dtype
        *outs, overflow = batch.map_padded(run, (jnp.asarray(values, dtype),), tuple(scenes), mesh)
        if bool(np.any(np.asarray(overflow))):
            raise InputError(
                "a buffer overflowed in a fit run: raise fit.neighbor_factor (now "
                f"{config.fit.neighbor_factor}) in the config."
            )
        return tuple(np.asarray(a, np.float64) for a in outs)

    return evaluate


def prepared(
    config: FitConfig, groups: tuple[tuple[str, ...], ...], derivative: bool = True
) -> tuple[Callable, Scenes]:
    """The compiled :func:`evaluator` and the scenes of a fit, shared by fits whose
    simulations are the same (they differ only in targets or optimizer settings)."""
    f = config.fit
    simulation = dataclasses.replace(
        config,
        fit=FitSettings(
            seeds=f.seeds, horizon=f.horizon, smoothing=f.smoothing, neighbor_factor=f.neighbor_factor
        ),
    )
    return _prepared(simulation, groups, derivative)


@functools.lru_cache(maxsize=4)
def _prepared(
    config: FitConfig, groups: tuple[tuple[str, ...], ...], derivative: bool
) -> tuple[Callable, Scenes]:
    return evaluator(config, groups, derivative), build_batch(config)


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
    rows = [(step.porosity, targets.porosity, settings.tolerance, step.gradient_porosity)]
    if targets.sigma_zz_plus is not None:
        sigma = (step.sigma_zz_plus, targets.sigma_zz_plus, settings.sigma_tolerance, step.gradient_sigma)
        rows.append(sigma)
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
    r = residuals(step, targets, settings)
    return bool(np.all(np.abs(r.residual) <= r.tolerance))


def resolved(distance: np.ndarray | float, settings: FitSettings) -> np.ndarray | bool:
    """Whether free values ``distance`` apart are resolved by the objective: at least
    ``fit.min_step`` (a probe of exactly min_step counts, round-off aside)."""
    return np.asarray(distance) >= settings.min_step * (1 - 1e-9)


def secant_jacobian(history: Sequence[Step], targets: Targets, settings: FitSettings) -> np.ndarray | None:
    """The Jacobian (targets × free values) of the mean targets from the evaluated points:
    a least-squares plane through the last point and the others nearest to it — at least
    2G of them (G free values), more until their displacements from the last point span
    every direction by at least ``fit.min_step`` (smallest singular value) — or None if
    all the points together do not.  Unlike the seed-combined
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
    """The free values' sampling error at ``step``: the covariance Σ of the mean targets
    over the deposits (porosity, and σ⁺_zz when it is a target, with their correlation:
    they come from the same deposits) mapped through the seed-combined Jacobian J
    (targets × free values), C = J⁻¹ Σ J⁻ᵀ (as many targets as values; (Jᵀ Σ⁻¹ J)⁻¹
    with more).  Values along a direction in which the
    targets hardly change (a ridge of equal targets) get a large error.  ``jacobian``
    replaces J (e.g. :func:`secant_jacobian`: the pathwise one overestimates slopes)."""
    r = residuals(step, targets, FitSettings())
    jac = r.jacobian if jacobian is None else np.asarray(jacobian, np.float64)
    t, g = jac.shape
    ok = np.all(np.isfinite(jac))
    _, sv, vt = np.linalg.svd(np.nan_to_num(jac))
    direction = vt[-1]
    if t < g:
        return Determination(np.full(g, np.inf), direction, float("inf"), "fewer targets than free values")
    if not ok or sv[-1] <= 1e-12 * sv[0] or sv[0] == 0:
        return Determination(np.full(g, np.inf), direction, float("inf"), "singular")
    n = r.per_seed.shape[1]
    sigma = np.atleast_2d(np.cov(r.per_seed)) / n if n > 1 else np.full((t, t), np.nan)
    if not np.all(np.isfinite(sigma)) or np.any(np.diag(sigma) <= 0):
        return Determination(np.full(g, np.nan), direction, float("nan"), "unknown")
    if t == g:  # C = J⁻¹ Σ J⁻ᵀ (Σ may be singular: perfectly correlated targets)
        inverse = np.linalg.inv(jac)
        cov = inverse @ sigma @ inverse.T
    else:  # more targets than values: the weighted least-squares covariance
        cov = np.linalg.pinv(jac.T @ np.linalg.pinv(sigma) @ jac)
    eigenvalues, vectors = np.linalg.eigh(cov)
    return Determination(np.sqrt(np.diag(cov)), vectors[:, -1], float(np.sqrt(eigenvalues[-1])))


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


def fit(
    config: FitConfig,
    groups: tuple[tuple[str, ...], ...],
    targets: Targets,
    start: np.ndarray | None = None,
    on_step: Callable[[FitResult], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> FitResult:
    """Fit the free ``groups`` to ``targets`` (module docstring).

    ``start``: the free values to start from (default: the config's law, the first
    name of each group).  ``on_step`` is called after every iteration (progress,
    writing the result file); the fit ends ("interrupted") when ``stop()`` is true.
    """
    targets.validate()
    settings = config.fit
    evaluate, states = prepared(config, groups)
    values = np.array(
        [getattr(config.law, g[0]) for g in groups] if start is None else start, dtype=np.float64
    )
    values = np.clip(values, 0.0, settings.upper)
    result = FitResult(groups=groups, targets=targets, steps=[])
    optimizer = optax.adam(settings.learning_rate)
    opt_state = optimizer.init(jnp.asarray(values))
    outward = 0
    average = np.median if settings.seed_average == "median" else np.mean

    def evaluated(at: np.ndarray) -> Step:
        t0 = time.perf_counter()
        e, s, de, ds = evaluate(at, states)
        step = Step(
            values=at.copy(),
            porosity=e,
            sigma_zz_plus=s,
            gradient_porosity=average(de, axis=0),
            gradient_sigma=average(ds, axis=0),
            loss=0.0,
            wall_s=time.perf_counter() - t0,
        )
        step.loss, step.gradient_loss = loss(step, targets, settings)
        return step

    for _ in range(settings.max_iterations):
        step = evaluated(values)
        result.steps.append(step)
        if met(step, targets, settings):
            if len(groups) > 1 and secant_jacobian(result.steps, targets, settings) is None:
                # the verdict needs a measured Jacobian: probe each value by min_step (inwards
                # at a bound); the probes go before the fitted point, which stays the last step
                probes = []
                for i in range(len(groups)):
                    at = values.copy()
                    at[i] += (
                        settings.min_step
                        if values[i] + settings.min_step <= settings.upper
                        else -settings.min_step
                    )
                    probes.append(dataclasses.replace(evaluated(at), kind="jacobian probe"))
                result.steps[-1:-1] = probes
            result.status, result.message, result.determination = _verdict(
                result.groups, step, targets, settings, result.steps
            )
            break
        gradient = step.gradient_loss
        if settings.optimizer == "adam":
            updates, opt_state = optimizer.update(jnp.asarray(gradient), opt_state)
            proposal, step.kind = values + np.asarray(updates), "adam"
        elif len(groups) == 1 and targets.sigma_zz_plus is None:
            delta, step.kind = safeguarded_newton(result.steps, targets, settings)
            if step.kind == "unreachable":
                side = "lower" if values[0] <= 0.0 else "upper"
                result.status = "unreachable"
                result.message = (
                    f"cannot reach the target: {','.join(groups[0])} at its {side} bound "
                    f"{values[0]:g} gives mean porosity {step.mean:.4f} ± {step.sem:.4f}, and moving "
                    f"into [0, {settings.upper}] takes it further from {targets.porosity}"
                )
                break
            if step.kind == "saturated":
                best = min(result.steps, key=lambda st: abs(st.mean - targets.porosity))
                tried = sorted({round(float(st.values[0]), 4) for st in result.steps})
                result.status = "unreachable"
                result.message = (
                    f"cannot reach the target: the mean porosity saturates at {best.mean:.4f} ± "
                    f"{best.sem:.4f} ({','.join(groups[0])} = {best.values[0]:.4g}) short of "
                    f"{targets.porosity}; no value tried in [0, {settings.upper}] ({tried}) "
                    f"comes closer"
                )
                break
            proposal = values + delta
        else:
            secant = secant_jacobian(result.steps, targets, settings) if len(groups) > 1 else None
            proposal = values + gauss_newton(step, targets, settings, secant)
            step.kind = "gauss-newton" if secant is None else "secant gauss-newton"
        at_bound = ((values <= 0.0) & (proposal < 0.0)) | (
            (values >= settings.upper) & (proposal > settings.upper)
        )
        outward = outward + 1 if np.any(at_bound) else 0
        if outward >= 2:
            which = [",".join(g) for g, b in zip(groups, at_bound, strict=True) if b]
            result.status = "unreachable"
            result.message = (
                f"cannot reach the target: {which} at its bound {values[at_bound].tolist()} gives "
                f"mean porosity {step.mean:.4f} ± {step.sem:.4f} and the gradient still points out "
                f"of the range [0, {settings.upper}]"
            )
            break
        values = np.clip(proposal, 0.0, settings.upper)
        if on_step is not None:
            on_step(result)
        if stop is not None and stop():
            result.status = "interrupted"
            result.message = (
                f"interrupted after {len(result.steps)} iterations (restart from the last values)"
            )
            break
    else:
        result.status = "not converged"
        last = result.steps[-1]
        result.message = (
            f"no convergence in {settings.max_iterations} iterations: mean porosity {last.mean:.4f}"
        )
    if on_step is not None:
        on_step(result)
    return result


def _verdict(
    groups: tuple[tuple[str, ...], ...],
    step: Step,
    targets: Targets,
    settings: FitSettings,
    history: Sequence[Step] = (),
) -> tuple[str, str, Determination]:
    """Status, message and determination of a step that meets its targets: "converged",
    or with several free values "undetermined" when the targets leave a direction of them
    free within the objective's sampling error (:func:`determination`, with the secant
    Jacobian of ``history`` where the evaluated points span the free values, else the
    pathwise one)."""
    secant = secant_jacobian(history, targets, settings)
    d = determination(step, targets, secant)
    source = " (secant Jacobian)" if secant is not None else " (pathwise Jacobian)"
    names = [",".join(g) for g in groups]
    met_ = f"mean porosity {step.mean:.4f} ± {step.sem:.4f} (sem)"
    if targets.sigma_zz_plus is not None:
        met_ += f", sigma+ {float(np.mean(step.sigma_zz_plus)):.3f} ± {step.sigma_sem:.3f} p"
    along = ", ".join(f"{c:+.2f} {n}" for c, n in zip(d.direction, names, strict=True))
    if len(groups) > 1 and d.reason in ("fewer targets than free values", "singular"):
        return (
            "undetermined",
            (
                f"targets met ({met_}), but {len(targets_of(targets))} target(s) cannot fix {names}: "
                f"they do not change along ({along}); tie the values (--free mu_t,mu_n), fix one, or "
                "add a target that separates them (--target-sigma-plus)"
            ),
            d,
        )
    if len(groups) > 1 and d.reason == "" and d.worst > settings.determined:
        return (
            "undetermined",
            (
                f"targets met ({met_}), but they do not determine {names}: along the direction "
                f"({along}) the objective's sampling error allows ±{d.worst:.2g}{source} (fit.determined = "
                f"{settings.determined}); the fitted point is one of a ridge of equally good "
                "values: average more deposits (fit.seeds) or add a target that separates them"
            ),
            d,
        )
    if d.reason == "":
        errors = ", ".join(f"{n} ± {e:.2g}" for n, e in zip(names, d.sem, strict=True))
        return "converged", f"target met: {met_}; fitted values {errors} (sampling error{source})", d
    why = "with fewer than 2 deposits" if d.reason == "unknown" else "without a usable derivative"
    return "converged", f"target met: {met_}; sampling error of the fitted values unknown ({why})", d


def targets_of(targets: Targets) -> list[str]:
    """The names of the targets: "porosity" [, "sigma_zz_plus"]."""
    return ["porosity"] + ([] if targets.sigma_zz_plus is None else ["sigma_zz_plus"])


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
    evaluate, states = prepared(config, (group,), derivative=False)
    history: list[tuple[float, float]] = []

    def mean_at(x: float) -> float:
        e = float(np.mean(evaluate(np.array([x]), states)[0]))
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


def save(path: str | Path, config: FitConfig, config_text: str, result: FitResult) -> None:
    """Write the fit's trajectory so far to the fit file ``path`` (atomic; layout in
    :func:`cdjax.io.write_fit`): one row per step, per-seed values (S columns), the
    gradients per unit of each free value (G columns).  Raises
    :class:`~cdjax.errors.InputError` if ``path``'s folder does not exist."""
    steps = result.steps
    g = len(result.groups)
    s = config.fit.seeds

    def rows(get: Callable[[Step], object], width: int | None) -> np.ndarray:
        shape = (0,) if width is None else (0, width)
        return np.array([get(st) for st in steps]) if steps else np.zeros(shape)

    sigma = result.targets.sigma_zz_plus
    attrs = {
        "message": result.message,
        "free": [",".join(group) for group in result.groups],
        "target_porosity": result.targets.porosity,
        "target_sigma_zz_plus": np.nan if sigma is None else sigma,
        "simulations": result.simulations,
    }
    if result.determination is not None:
        attrs["fitted_sem"] = result.determination.sem
    datasets = {
        "seeds": config.scene.seed + np.arange(config.fit.seeds),
        "values": rows(lambda st: st.values, g),
        "porosity": rows(lambda st: st.porosity, s),
        "sigma_zz_plus": rows(lambda st: st.sigma_zz_plus, s),
        "gradient_porosity": rows(lambda st: st.gradient_porosity, g),
        "gradient_sigma_zz_plus": rows(lambda st: st.gradient_sigma, g),
        "step_kind": np.array([st.kind for st in steps], dtype=str),
        "porosity_mean": rows(lambda st: st.mean, None),
        "porosity_sem": rows(lambda st: st.sem, None),
        "loss": rows(lambda st: st.loss, None),
        "wall_s": rows(lambda st: st.wall_s, None),
    }
    io.write_fit(path, config, config_text, result.status, attrs, datasets)


__all__ = [
    "Determination",
    "FitConfig",
    "FitResult",
    "FitSettings",
    "Optimizer",
    "SeedAverage",
    "Step",
    "Targets",
    "bisection",
    "determination",
    "fit",
    "parse_free",
    "prepared",
    "safeguarded_newton",
    "save",
    "secant_jacobian",
    "verify",
]
