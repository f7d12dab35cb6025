"""Every parameter of a scene, defined once: its default, unit, meaning and check.

A parameter is a :class:`Param`: the value type it takes in a TOML file, its default,
its unit, what it means (with the paper's equation) and the condition its values must
meet.  The classes below declare their fields with :meth:`Param.field`; the TOML
sections (:mod:`cdjax.config`), :func:`cdjax.make_scene`, the sweep grids and the
derivative parameters are all built from these declarations, and :func:`checked` is
the one place a value is checked — a bad value is rejected naming its key
(``law.mu_t``, ``solver.dt``) from the CLI and the API alike.

Physics apart from numerics, as in MuJoCo MJX (``Model`` and ``Model.opt``):

* :class:`ContactLaw` — the four contact laws of Bartels et al. (2005), Eqs. (1)–(4),
  and whether the walls have them (TOML section ``[law]``);
* :class:`Piston` — the upper wall of a scene (mass, load);
* :class:`SolverOptions` — how the equations are solved: time step, iteration count,
  acceleration, relaxation, precision, detection margins (TOML section ``[solver]``).

Units (``shared/design/model.md``): radius R = 1, density ρ = 1, cohesion force
F_coh = 1, time τ = sqrt(ρ R⁴ / F_coh) = 1.  Lengths in R, forces in F_coh.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Iterable, Iterator
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np

from cdjax._pytree import pytree_dataclass
from cdjax.errors import InputError
from cdjax.tolerances import SAME_VALUE  # noqa: F401 (re-exported beside the parameters it compares)

T = TypeVar("T")

#: :attr:`Param.length` of a list parameter of any length ≥ 1 (e.g. a sweep grid).
ANY_LENGTH = -1


@dataclasses.dataclass(frozen=True)
class Interval:
    """The values a number may take: ``low`` < x (or ≤ if ``closed_low``), likewise ``high``."""

    low: float = -math.inf
    high: float = math.inf
    closed_low: bool = True
    closed_high: bool = True

    def contains(self, x: np.ndarray) -> bool:
        above = x >= self.low if self.closed_low else x > self.low
        below = x <= self.high if self.closed_high else x < self.high
        return bool(np.all(above & below))

    def __str__(self) -> str:
        if self.high == math.inf:
            return (">= " if self.closed_low else "> ") + f"{self.low:g}"
        if self.low == -math.inf:
            return ("<= " if self.closed_high else "< ") + f"{self.high:g}"
        lo, hi = "[" if self.closed_low else "(", "]" if self.closed_high else ")"
        return f"in {lo}{self.low:g}, {self.high:g}{hi}"


#: Common intervals.
POSITIVE = Interval(0.0, closed_low=False)
NON_NEGATIVE = Interval(0.0)
AT_LEAST_ONE = Interval(1.0)
UNIT = Interval(0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class Param:
    """One parameter.

    Attributes:
      default: its default value (``dataclasses.MISSING``: the value must be given).
      unit: in the project's units (R, τ, F_coh, ρR³, …; ``-`` if dimensionless).
      doc: what it is, with the paper's equation where it has one.
      kind: the type of one value: ``float``, ``int``, ``bool``, ``str`` or an
        :class:`enum.Enum` subclass (given in TOML as the member's value).
      interval: the values a number may take (``None``: any finite number).
      length: ``None`` for a scalar, ``n`` for a list of exactly n values, or
        :data:`ANY_LENGTH`.
      static: pytree metadata (part of the compiled program's structure; changing it
        recompiles) instead of an array leaf.
      row: the constraint row of :class:`Rows` the parameter acts in (law parameters).
      needs_row: a nonzero value needs that row to be built (the row's own threshold).
      empty: a list (``length`` :data:`ANY_LENGTH`) may be empty.
      alternative: the sibling field that sets the same quantity another way (e.g. a
        piston's mass or its mass per area): the two are exclusive, an unset one
        (default ``None``) is derived from the other or from the paper's value.
    """

    default: Any
    unit: str
    doc: str
    kind: type = float
    interval: Interval | None = None
    length: int | None = None
    static: bool = False
    row: str | None = None
    needs_row: bool = False
    empty: bool = False
    alternative: str | None = None

    def field(self, **overrides: Any) -> Any:
        """A dataclass field declared by this parameter (``overrides``: e.g. another
        default of the same parameter in another context)."""
        p = dataclasses.replace(self, **overrides) if overrides else self
        metadata = {"param": p, "static": p.static}
        if p.default is dataclasses.MISSING:
            return dataclasses.field(metadata=metadata)
        return dataclasses.field(default=p.default, metadata=metadata)

    def listing(self, default: tuple[Any, ...], doc: str, empty: bool = False) -> Param:
        """The same parameter as a list of values (a grid): same unit and check;
        ``empty``: an empty list is valid (e.g. a grid axis that is not used)."""
        return dataclasses.replace(
            self, default=default, doc=doc, length=ANY_LENGTH, static=False, empty=empty
        )

    def check(self, where: str, value: Any) -> Any:
        """``value`` checked (and normalised: lists to tuples, strings to enum members).

        Raises :class:`InputError` naming ``where`` (e.g. ``"law.mu_t"``) if the value
        is not valid.  Numbers may be arrays (batched scenes): every element is checked.
        ``None`` is valid for a parameter with an :attr:`alternative` (unset).
        """
        if value is None and self.alternative is not None:
            return None
        if self.length is not None:
            if isinstance(value, str) or not isinstance(value, list | tuple):
                raise InputError(f"{where} must be a list, got {value!r}.")
            if self.length == ANY_LENGTH and not value and not self.empty:
                raise InputError(f"{where} must list at least one value.")
            if self.length not in (ANY_LENGTH, len(value)):
                raise InputError(f"{where} must have {self.length} entries, got {len(value)}.")
            one = dataclasses.replace(self, length=None)
            return tuple(one.check(f"{where}[{k}]", v) for k, v in enumerate(value))
        return self._check_one(where, value)

    def _check_one(self, where: str, value: Any) -> Any:
        kind = self.kind
        if isinstance(kind, type) and issubclass(kind, enum.Enum):
            try:
                return kind(value)
            except ValueError:
                choices = ", ".join(repr(m.value) for m in kind)
                raise InputError(f"{where} must be one of {choices}, got {value!r}.") from None
        if kind is bool:
            if not isinstance(value, bool | np.bool_):
                raise InputError(f"{where} must be true or false, got {value!r}.")
            return bool(value)
        if kind is str:
            if not isinstance(value, str):
                raise InputError(f"{where} must be a string, got {value!r}.")
            return value
        if isinstance(value, bool | str) or value is None:
            raise InputError(f"{where} must be a number, got {value!r}.")
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{where} must be a number, got {value!r}.") from None
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{where} must be finite, got {value!r}.")
        if kind is int and not np.all(arr == np.round(arr)):
            raise InputError(f"{where} must be an integer, got {value!r}.")
        if self.interval is not None and not self.interval.contains(arr):
            shown = value if arr.ndim == 0 else arr.tolist()
            raise InputError(f"{where} must be {self.interval}, got {shown}.")
        if kind is int:
            return int(arr) if arr.ndim == 0 else value
        return float(arr) if isinstance(value, int | float | np.number) else value


def params_of(cls_or_obj: Any) -> Iterator[tuple[str, Param]]:
    """The (name, :class:`Param`) of every parameter field of a dataclass."""
    for f in dataclasses.fields(cls_or_obj):
        if "param" in f.metadata:
            yield f.name, f.metadata["param"]


def replace_exclusive(obj: T, **changes: Any) -> T:
    """``dataclasses.replace(obj, **changes)`` that unsets the :attr:`Param.alternative` of
    every changed field (a grid over ``piston.mass`` overrides a ``mass_per_area``)."""
    declared = dict(params_of(obj))
    for name in list(changes):
        other = declared[name].alternative if name in declared else None
        if other is not None and other not in changes:
            changes[other] = None
    return dataclasses.replace(obj, **changes)


def checked(obj: T, prefix: str) -> T:
    """``obj`` (a dataclass of :class:`Param` fields) with every field checked and
    normalised (:meth:`Param.check`); errors name ``prefix.field``."""
    values = {name: p.check(f"{prefix}.{name}", getattr(obj, name)) for name, p in params_of(obj)}
    return dataclasses.replace(obj, **values)  # type: ignore[type-var]


# --- physics ---------------------------------------------------------------------------


class Cohesion(enum.StrEnum):
    """Which pairs attract with F_coh (Eq. 1's cohesion; the paper's ref. 11 for ``BOND``)."""

    #: every pair whose gap is below d_coh, touched before or not; no history
    RANGE = "range"
    #: only bonded pairs: a bond forms on touch (gap ≤ :data:`TOUCH`, or a compressive
    #: excluded-volume impulse) and holds while the gap at a step's start stays below
    #: d_coh, so breaking it from contact takes the work F_coh·d_coh (Kadau et al. 2002)
    #: plus at most F_coh·u_n·dt (the step that crosses d_coh still attracts: at
    #: d_coh ≲ u_n·dt the time step sets the cohesion energy); an untouched pair inside
    #: d_coh does not attract
    BOND = "bond"


class SlidingThreshold(enum.StrEnum):
    """The normal force that Eq. (2)'s Coulomb limit scales."""

    #: |F_t| ≤ μ (F_n + F_coh) = μ λ: the paper's Eq. (2), friction from the cohesive load
    COHESIVE = "cohesive"
    #: |F_t| ≤ μ max(F_n, 0): Coulomb without the cohesion offset (a tensile contact
    #: slides freely)
    COMPRESSIVE = "compressive"


def _threshold(default: float, doc: str, row: str) -> Any:
    """A friction coefficient (dimensionless, ≥ 0) whose nonzero value needs ``row``."""
    return Param(default, "-", doc, interval=NON_NEGATIVE, row=row, needs_row=True).field()


@pytree_dataclass
class ContactLaw:
    """Parameters of the four contact laws of Bartels et al. (2005) (TOML ``[law]``).

    The five coefficients are array leaves (scalars, or batched under ``vmap``), so the
    laws can be differentiated with respect to them; the wall switches and the law
    variants (``cohesion``, ``sliding_threshold``) are static.
    ``cdjax.derivatives`` differentiates by the names in :data:`LAW_PARAMETERS`.
    """

    mu: Any = _threshold(0.3, "sliding friction μ of Eq. (2), |F_t| ≤ μ (F_n + F_coh)", "sliding")
    mu_t: Any = _threshold(0.0, "rolling friction μ_t of Eq. (4), |T_t| ≤ μ_t (F_n + F_coh) r_eff", "rolling")
    mu_n: Any = _threshold(0.0, "torsion friction μ_n of Eq. (3), |T_n| ≤ μ_n (F_n + F_coh) r_eff", "torsion")
    f_coh: Any = Param(
        1.0,
        "F_coh",
        "cohesion force F_coh of Eq. (1)",
        interval=NON_NEGATIVE,
        row="cohesion",
        needs_row=True,
    ).field()
    d_coh: Any = Param(
        0.05,
        "R",
        "cohesion range: a contact attracts with F_coh while its gap is below d_coh "
        "(cohesion energy F_coh·d_coh; not given in the paper)",
        interval=NON_NEGATIVE,
        row="cohesion",
    ).field()
    wall_friction: bool = Param(
        True,
        "-",
        "the floor and piston contacts have the friction laws too (the paper is silent)",
        kind=bool,
        static=True,
    ).field()
    wall_cohesion: bool = Param(
        True, "-", "the floor and piston are cohesive too", kind=bool, static=True
    ).field()
    cohesion: Cohesion = Param(
        Cohesion.RANGE,
        "-",
        'which pairs attract: "range" (every pair with gap < d_coh) or "bond" (pairs that '
        "touched, until their gap exceeds d_coh: breaking costs F_coh·d_coh)",
        kind=Cohesion,
        static=True,
    ).field()
    sliding_threshold: SlidingThreshold = Param(
        SlidingThreshold.COHESIVE,
        "-",
        'the force Eq. (2) scales: "cohesive" μ(F_n + F_coh) (the paper) or "compressive" μ·max(F_n, 0)',
        kind=SlidingThreshold,
        static=True,
    ).field()


#: The law parameters a model can be differentiated or swept by (array fields of
#: :class:`ContactLaw`).
LAW_PARAMETERS = tuple(name for name, p in params_of(ContactLaw) if not p.static)


def law_parameter(name: str) -> Param:
    """The :class:`Param` of law parameter ``name`` (one of :data:`LAW_PARAMETERS`)."""
    found = dict(params_of(ContactLaw))
    if name not in LAW_PARAMETERS:
        raise InputError(f"{name!r} is not a law parameter: choose from {list(LAW_PARAMETERS)}.")
    return found[name]


def law_as_arrays(law: ContactLaw, dtype: Any) -> ContactLaw:
    """``law`` with every coefficient a JAX array of ``dtype``."""
    return dataclasses.replace(law, **{k: jnp.asarray(getattr(law, k), dtype) for k in LAW_PARAMETERS})


#: Deposits (PRNG seeds scene.seed, scene.seed + 1, …) per grid point or fit evaluation.
SEEDS = Param(
    4, "-", "deposits per grid point: seeds scene.seed, scene.seed + 1, …", kind=int, interval=AT_LEAST_ONE
)

#: The piston's mass, a parameter of :class:`Piston` and of the compaction's TOML.
PISTON_MASS = Param(1000.0, "ρR³", "piston mass (paper: 1000 ρR³)", interval=POSITIVE)


#: The loading protocol of the piston, parameters of :class:`Piston` and of the TOML.
RAMP_TIME = Param(
    0.0,
    "τ",
    "the load rises linearly from 0 to F over this time (0: applied at once, the paper)",
    interval=NON_NEGATIVE,
)
MAX_SPEED = Param(
    0.0,
    "R/τ",
    "the load accelerates the piston down to at most this speed (a governor on the drive, "
    "which never brakes it; contact forces act as usual; must exceed dt·F/M or the load "
    "is never felt in full); 0: no cap, the paper",
    interval=NON_NEGATIVE,
)


@dataclasses.dataclass(frozen=True)
class Piston:
    """The piston: a horizontal plane with one degree of freedom (its height)."""

    height: float = Param(dataclasses.MISSING, "R", "initial height of the plane").field()
    mass: float = PISTON_MASS.field()
    load: float = Param(
        0.0,
        "F_coh",
        "downward force F on the piston, constant (the paper: p·Lx·Ly, p = F_coh/(400 R²)) "
        "or the end value of a ramp",
        interval=NON_NEGATIVE,
    ).field()
    velocity: float = Param(0.0, "R/τ", "initial velocity (positive up)").field()
    ramp_time: float = RAMP_TIME.field()
    max_speed: float = MAX_SPEED.field()


@dataclasses.dataclass(frozen=True)
class Rows:
    """Which optional constraint rows the model builds — decided statically.

    A scene whose parameters make a mode's coefficient zero everywhere does not need
    that mode's unknowns: leaving them out saves work in every Jacobi iteration.  The
    normal row always exists.  ``Rows`` is hashable and lives in the static part of
    :class:`cdjax.Model`, so changing it recompiles.
    """

    sliding: bool = True
    rolling: bool = True
    torsion: bool = True
    cohesion: bool = True

    @classmethod
    def needed_by(cls, law: ContactLaw) -> Rows:
        """Rows needed by ``law`` (a mode is kept if its coefficient is nonzero anywhere,
        e.g. in any scene of a batch).  ``law`` must hold concrete values."""
        return cls(
            **{
                p.row: bool(np.any(np.asarray(getattr(law, name)) != 0))
                for name, p in params_of(law)
                if p.needs_row
            }
        )

    @classmethod
    def union(cls, rows: Iterable[Rows]) -> Rows:
        """The rows any of ``rows`` has (those a batch of such scenes needs)."""
        every = list(rows)
        return cls(**{f.name: any(getattr(r, f.name) for r in every) for f in dataclasses.fields(cls)})

    def has_row_of(self, name: str) -> bool:
        """Whether the row that law parameter ``name`` acts in is built."""
        return bool(getattr(self, law_parameter(name).row))


# --- numerics --------------------------------------------------------------------------


class Acceleration(enum.StrEnum):
    """How the projected Jacobi sweep is iterated (:func:`cdjax.solver.solve`)."""

    NONE = "none"  #: plain projected Jacobi
    NESTEROV = "nesterov"  #: momentum on the sweep, with adaptive restart


#: The smoothing temperature, a solver option and a fit setting.
SMOOTHING = Param(
    0.0,
    "-",
    "temperature s of the smoothed friction projections and cohesion switch (cdjax.laws), "
    "for informative derivatives; 0 = the paper's exact laws",
    interval=Interval(0.0, 0.5),
    static=True,
)


class Precision(enum.StrEnum):
    """The floating-point type of a scene's arrays."""

    FLOAT32 = "float32"
    FLOAT64 = "float64"

    @classmethod
    def _missing_(cls, value: object) -> Precision | None:
        try:  # a dtype (jnp.float32, np.dtype("float64")) names its member
            name = np.dtype(value).name  # type: ignore[call-overload]
        except TypeError:
            return None
        return cls.__members__.get(name.upper())

    @property
    def dtype(self) -> jnp.dtype:
        return jnp.dtype(self.value)


#: The gap [R] below which a pair counts as touching for :attr:`Cohesion.BOND`, per
#: precision: the round-off of a deposit's exact contacts (float32 positions up to
#: ~100 R carry gaps of up to ~1.5e-5 R); a contact the solver closes is caught by its
#: impulse.
TOUCH = {Precision.FLOAT64: 1e-9, Precision.FLOAT32: 3e-5}


@pytree_dataclass
class SolverOptions:
    """How a scene's equations are solved (TOML ``[solver]``; MJX's ``Model.opt``).

    ``dt``, ``relaxation`` and ``overlap_correction`` are array leaves (they may differ
    between the scenes of a batch); the rest is static (changing it recompiles).
    """

    dt: Any = Param(0.1, "τ", "time step Δt", interval=POSITIVE).field()
    iterations: int = Param(
        50, "-", "projected Jacobi iterations per step K", kind=int, interval=AT_LEAST_ONE, static=True
    ).field()
    relaxation: Any = Param(
        1.0,
        "-",
        "Jacobi relaxation factor ω_r (1 = none)",
        interval=Interval(0.0, 2.0, closed_low=False, closed_high=False),
    ).field()
    acceleration: Acceleration = Param(
        Acceleration.NONE,
        "-",
        "the iteration: plain projected Jacobi or Nesterov momentum",
        kind=Acceleration,
        static=True,
    ).field()
    overlap_correction: Any = Param(
        0.0,
        "-",
        "fraction β of an existing overlap removed per step through the velocity (the "
        "normal law targets an end-of-step gap g + dt·u_n ≥ (1 − β)·min(g, 0)); any β > 0 pumps "
        "energy into a column under the heavy piston at finite K, see the README",
        interval=UNIT,
    ).field()
    mass_splitting: bool = Param(
        True,
        "-",
        "divide each body's mass among its contacts in the local blocks (the solver's "
        "stabilisation; false gives plain Jacobi, which diverges on dense packings)",
        kind=bool,
        static=True,
    ).field()
    margin: float = Param(
        0.1,
        "R",
        "contact detection gap: pairs closer than this enter the solver (must exceed "
        "law.d_coh and the largest relative motion per step)",
        interval=POSITIVE,
        static=True,
    ).field()
    skin: float = Param(0.5, "R", "neighbour-list skin", interval=NON_NEGATIVE, static=True).field()
    smoothing: float = SMOOTHING.field()
    dtype: Precision = Param(
        Precision.FLOAT64, "-", "floating-point type of the arrays", kind=Precision, static=True
    ).field()


def check_detection(law: ContactLaw, solver: SolverOptions) -> None:
    """The margin must exceed the cohesion range, or cohesive contacts go undetected."""
    d_coh = float(np.max(np.asarray(law.d_coh)))
    if not solver.margin > d_coh:
        raise InputError(
            f"solver.margin ({solver.margin}) must exceed law.d_coh ({d_coh}) so that every "
            "cohesive contact is detected."
        )


def check_governor(max_speed: float, load: float, mass: float, dt: float) -> None:
    """A piston speed cap ``max_speed`` [R/τ] at or below one step's velocity gain dt·F/M
    would never let the full load act (0: no cap)."""
    gain = dt * load / mass
    if 0 < max_speed <= gain:
        raise InputError(
            f"piston.max_speed ({max_speed} R/τ) must exceed the velocity the load adds in one "
            f"step, dt·F/M = {gain:.3g} R/τ, or the load never acts in full (0: no cap)."
        )


#: The largest float32 piston resolution Π = M·ε/(dt²·F) accepted (:func:`check_float32_piston`).
FLOAT32_PISTON_LIMIT = 0.05


def check_float32_piston(
    precision: Precision | str, mass: float, load: float, dt: float, r_max: float
) -> None:
    """Refuse float32 for a piston it cannot resolve.

    float32 knows a sphere–sphere gap to about ε = 2⁻²⁴·2R_max (the rounding of the
    centre distance; the coordinates themselves are compensated, :mod:`cdjax.compensated`).
    A gap wrong by ε asks the solver for a velocity ε/dt, which costs a piston of mass M
    an impulse M·ε/dt per step against its load's F·dt: the ratio Π = M·ε/(dt²·F).
    Measured (a column of 5 spheres under the piston, K = 200, 200 τ,
    tests/test_stability.py): at Π = 0.05 the support scatters by 0.24% per step, at
    Π = 0.1 by 7%, at Π = 0.5 by 30%, at Π = 5 by 180%.  The paper's piston has
    Π = 5·10⁻⁴ (1000 ρR³, dt = 0.2 τ, F = 6.25 F_coh).  Masses in ρR³, load in F_coh,
    dt in τ (the smallest of a grid), r_max in R.
    """
    if Precision(precision) is not Precision.FLOAT32 or load <= 0:
        return
    resolution = mass * 2.0**-24 * 2.0 * r_max / (dt**2 * load)
    if resolution > FLOAT32_PISTON_LIMIT:
        raise InputError(
            f"solver.dtype float32 cannot resolve this piston: mass·ε/(dt²·load) = {resolution:.2g} "
            f"> {FLOAT32_PISTON_LIMIT} (ε = 2⁻²⁴·2R, float32's gap resolution; its support would "
            "scatter by several % per step): use solver.dtype = 'float64', or a lighter piston, a "
            "larger dt or a larger load."
        )


def use_precision(precision: Precision | str, n_spheres: int = 0) -> jnp.dtype:
    """Switch JAX to 64-bit if ``precision`` is float64, or if a scene of ``n_spheres``
    needs 64-bit contact keys (:func:`cdjax.model.key_dtype`: above 46 338 spheres; its
    floats stay float32); return the dtype of ``precision``.

    A process-wide switch (``jax_enable_x64``): call it once, before any array is built.
    An application (the ``cdjax`` CLI, a study script) decides it; the library never
    flips it on its own.
    """
    from cdjax.model import key_dtype  # (the model module imports this one)

    precision = Precision(precision)
    wide_keys = key_dtype(n_spheres) == np.int64
    if (precision is Precision.FLOAT64 or wide_keys) and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    return precision.dtype
