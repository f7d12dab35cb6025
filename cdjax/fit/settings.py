"""The declared fit parameters (``[fit]`` in a config), the targets and the free values,
with their validation."""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Sequence

from cdjax import derivatives
from cdjax.compaction import CompactionConfig
from cdjax.errors import InputError
from cdjax.params import AT_LEAST_ONE, POSITIVE, SEEDS, SMOOTHING, Param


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
    """How a fit runs (TOML ``[fit]``): its objective (seeds, horizon, smoothing), its step
    and when it stops; each field's unit and meaning are in its :class:`~cdjax.params.Param`."""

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


def targets_of(targets: Targets) -> list[str]:
    """The names of the targets: "porosity" [, "sigma_zz_plus"]."""
    return ["porosity"] + ([] if targets.sigma_zz_plus is None else ["sigma_zz_plus"])


__all__ = ["FitConfig", "FitSettings", "Optimizer", "SeedAverage", "Targets", "parse_free", "targets_of"]
