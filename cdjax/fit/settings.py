"""The declared fit parameters (``[fit]`` in a config), the targets and the free values,
with their validation."""

from __future__ import annotations

import dataclasses
import enum
import functools
from collections.abc import Mapping, Sequence

import numpy as np

from cdjax import derivatives
from cdjax.compaction import CompactionConfig
from cdjax.errors import InputError
from cdjax.params import AT_LEAST_ONE, NON_NEGATIVE, POSITIVE, SEEDS, SMOOTHING, Param, params_of


class Optimizer(enum.StrEnum):
    """The step of a fit iteration."""

    ADAM = "adam"  #: optax's adam
    #: Gauss–Newton from the same Jacobian, within ± fit.max_step and [0, fit.upper]
    GAUSS_NEWTON = "gauss-newton"
    #: Gauss–Newton from secants alone: no tangents (a plain simulation per scene), each
    #: free value probed by fit.min_step first
    SECANT = "secant"


class SeedAverage(enum.StrEnum):
    """How the seeds' pathwise derivatives are combined."""

    MEDIAN = "median"
    MEAN = "mean"


@dataclasses.dataclass(frozen=True)
class FitSettings:
    """How a fit runs (TOML ``[fit]``): its objective (seeds, horizon, smoothing), its step
    and when it stops; each field's unit and meaning are in its :class:`~cdjax.params.Param`."""

    seeds: int = SEEDS.field(doc="deposits per evaluation, seeds scene.seed, scene.seed + 1, …")
    horizon: float = Param(
        800.0,
        "τ",
        "fixed simulated time of every run at solver.dt, long enough to block: every scene runs "
        "round(horizon/solver.dt) steps, so a load point with a smaller gridded dt runs a "
        "proportionally shorter time (dt ∝ p^-½ keeps pace with the compaction's own time ∝ p^-½)",
        interval=POSITIVE,
    ).field()
    smoothing: float = SMOOTHING.field(doc="temperature of the smoothed laws in the fit runs (0: exact)")
    # (Param.field returns a dataclasses.field: an enum default is immutable)
    optimizer: Optimizer = Param(Optimizer.ADAM, "-", "the step", kind=Optimizer).field()  # noqa: RUF009
    learning_rate: float = Param(
        0.1, "-", "adam's step size, in units of the free parameters", interval=POSITIVE
    ).field()
    max_step: float = Param(
        0.3,
        "-",
        "largest step of a parameter (Gauss–Newton and the safeguarded Newton rule; not adam), and "
        "the offset of cdjax.fit.minimize's first Nelder–Mead simplex",
        interval=POSITIVE,
    ).field()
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
        0.01,
        "-",
        "|mean porosity − target| that counts as met (a target's own tolerance, Targets.tolerance "
        "or --tolerance, replaces it)",
        interval=POSITIVE,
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
        "dimensionless for the friction thresholds), and largest half-width of the values that meet "
        "every target within its tolerance, with which they count as determined",
        interval=POSITIVE,
    ).field()
    region_check: float = Param(
        2.0,
        "-",
        "before several free values are called determined (converged), the linear model's "
        "acceptable region is checked by simulation beyond its two faces along the value it spans "
        "most, pushed out by (this factor − 1) × its half-width there (2: half its extent beyond "
        "each face; at least fit.min_step): a check point that meets every target widens the region, "
        "and one wider than fit.determined makes the verdict undetermined (outcomes that saturate, a "
        "ridge that curves); 0 skips the check",
        interval=NON_NEGATIVE,
    ).field()


@dataclasses.dataclass(frozen=True)
class FitConfig(CompactionConfig):
    """A compaction config (its law gives the start values and the fixed parameters)
    plus the fit settings."""

    fit: FitSettings = FitSettings()


def _floats(value: float | Sequence[float] | None) -> tuple[float, ...] | None:
    if value is None:
        return None
    return (float(value),) if np.ndim(value) == 0 else tuple(float(v) for v in value)


@dataclasses.dataclass(frozen=True)
class Targets:
    """What to fit: a mean porosity E*_k [-] at each of P load points, optionally a mean
    σ⁺_zz [p] at each, with a tolerance per porosity target.

    ``loads`` names the load axis: grid parameters (:data:`cdjax.sweep.GRID_PARAMETERS`,
    e.g. ``{"pressure": (6.25e-4, 0.0025, 0.01, 0.04), "dt": (0.2, 0.2, 0.1, 0.05)}``),
    each with one value per load point (zipped, as ``sweep.zip``); the k-th target is the
    seed-mean porosity of the config with those values.  Without ``loads`` there is one
    point: the config's own load.  Single numbers are one-point tuples, so
    ``Targets(porosity=0.75)`` is one target at the config's load.

    ``tolerance`` (one per porosity target, or one for all) replaces ``fit.tolerance``;
    σ⁺ targets use ``fit.sigma_tolerance``.
    """

    porosity: tuple[float, ...]
    sigma_zz_plus: tuple[float, ...] | None = None
    loads: tuple[tuple[str, tuple[float, ...]], ...] = ()
    tolerance: tuple[float, ...] | None = None

    def __init__(
        self,
        porosity: float | Sequence[float],
        sigma_zz_plus: float | Sequence[float] | None = None,
        loads: Mapping[str, Sequence[float]] | Sequence[tuple[str, Sequence[float]]] = (),
        tolerance: float | Sequence[float] | None = None,
    ) -> None:
        items = loads.items() if isinstance(loads, Mapping) else loads
        set_ = functools.partial(object.__setattr__, self)  # (frozen: normalised once, here)
        set_("porosity", _floats(porosity))
        set_("sigma_zz_plus", _floats(sigma_zz_plus))
        set_("loads", tuple((str(name), _floats(values)) for name, values in items))
        set_("tolerance", _floats(tolerance))

    @property
    def n_points(self) -> int:
        """P, the number of load points (1 without ``loads``)."""
        return len(self.porosity)

    @property
    def points(self) -> tuple[dict[str, float], ...]:
        """The grid values of each load point (``{}`` for the config's own load)."""
        return tuple({name: v[k] for name, v in self.loads} for k in range(self.n_points))

    def porosity_tolerance(self, default: float) -> np.ndarray:
        """(P,) the porosity tolerances: ``tolerance`` or ``default`` (fit.tolerance) each."""
        tol = self.tolerance if self.tolerance is not None else (default,)
        return np.broadcast_to(np.asarray(tol, np.float64), (self.n_points,))

    def normalized(self, default_tolerance: float) -> Targets:
        """The same targets with one tolerance per porosity target (``default_tolerance``,
        fit.tolerance, where none was given): as a fit file stores them."""
        return Targets(
            self.porosity, self.sigma_zz_plus, self.loads, self.porosity_tolerance(default_tolerance)
        )

    def describe(self) -> str:
        """ "porosity 0.75" or "porosity 0.81, 0.78 at pressure 0.000625, 0.0025" """
        text = "porosity " + ", ".join(f"{e:g}" for e in self.porosity)
        if self.sigma_zz_plus is not None:
            text += ", sigma_zz+/p " + ", ".join(f"{s:g}" for s in self.sigma_zz_plus)
        return text + "".join(f" at {n} " + ", ".join(f"{v:g}" for v in vs) for n, vs in self.loads)

    def validate(self, free: Sequence[str] = ()) -> None:
        """Refuse targets that cannot be fitted (one line naming the field); ``free``: the
        free parameters' names (a load axis cannot be one of them)."""
        from cdjax.sweep import GRID_PARAMETERS, grid_parameter  # (it imports the compaction)

        p = self.n_points
        if p == 0:
            raise InputError("give at least one target porosity.")
        for e in self.porosity:
            if not 0 < e < 1:
                raise InputError(f"the target porosity must lie in (0, 1), got {e}.")
        if self.sigma_zz_plus is not None:
            if len(self.sigma_zz_plus) != p:
                raise InputError(
                    f"{len(self.sigma_zz_plus)} σ⁺_zz targets for {p} porosity targets: "
                    "give one per load point."
                )
            if not all(s >= 0 for s in self.sigma_zz_plus):
                raise InputError(f"the target σ⁺_zz must be >= 0 (units of p), got {self.sigma_zz_plus}.")
        if self.tolerance is not None:
            if len(self.tolerance) not in (1, p):
                raise InputError(
                    f"{len(self.tolerance)} tolerances for {p} targets: give one, or one per target."
                )
            if not all(t > 0 for t in self.tolerance):
                raise InputError(f"the tolerances must be > 0, got {self.tolerance}.")
        if p > 1 and not self.loads:
            raise InputError(
                f"{p} target porosities at one load: name the load axis they lie on "
                "(--load pressure=V1,V2,…; Targets(loads=…))."
            )
        names = [n for n, _ in self.loads]
        for name, values in self.loads:
            if name not in GRID_PARAMETERS:
                raise InputError(
                    f"load axis {name!r} is not a grid parameter: choose from {', '.join(GRID_PARAMETERS)}."
                )
            if names.count(name) > 1:
                raise InputError(f"load axis {name!r} is named twice.")
            if name in free:
                raise InputError(f"{name!r} is both free and a load axis: it can only be one of the two.")
            grid_parameter(name).listing((), "").check(f"load axis {name}", list(values))
            if len(values) != p:
                raise InputError(
                    f"load axis {name!r} has {len(values)} values for {p} targets: give one per target."
                )
        points = [tuple(v[k] for _, v in self.loads) for k in range(p)]
        if self.loads and len(set(points)) < p:
            raise InputError(f"the load axis {'/'.join(names)} lists a load point twice: {points}.")


#: The confirming batches a grid fit (cdjax.fit.surrogate, cdjax.fit.surface) runs at most.
CONFIRMATIONS = Param(
    3, "-", "confirming batches on the grid's deposits, at most", kind=int, interval=AT_LEAST_ONE
)


def fit_parameter(name: str) -> Param:
    """The :class:`Param` of ``fit.<name>`` (:class:`FitSettings`), for the functions that
    take one as an argument (its unit, doc and check in one place)."""
    found = dict(params_of(FitSettings))
    if name not in found:
        raise InputError(f"{name!r} is not a fit parameter: choose from {list(found)}.")
    return found[name]


def parse_free(free: Sequence[str]) -> tuple[tuple[str, ...], ...]:
    """``["mu_t", "mu_n"]`` → two free values; ``["mu_t,mu_n"]`` → one shared value."""
    groups = tuple(tuple(n.strip() for n in f.split(",")) for f in free)
    names = [n for g in groups for n in g]
    derivatives.check_names(names)
    return groups


def targets_of(targets: Targets) -> list[str]:
    """The names of the targets, one per residual row: "porosity" [, "sigma_zz_plus"] at
    one load point; "porosity@k" … [, "sigma_zz_plus@k" …] at several."""
    kinds = ["porosity"] + ([] if targets.sigma_zz_plus is None else ["sigma_zz_plus"])
    if targets.n_points == 1:
        return kinds
    return [f"{kind}@{k}" for kind in kinds for k in range(targets.n_points)]


__all__ = [
    "CONFIRMATIONS",
    "FitConfig",
    "FitSettings",
    "Optimizer",
    "SeedAverage",
    "Targets",
    "fit_parameter",
    "parse_free",
    "targets_of",
]
