"""The paper's experiment: ballistic deposit, piston compaction to a blocked state.

Configuration (:class:`CompactionConfig`, TOML, strict), the scene built from a deposit,
and the measurements of a blocked state.  The blocked-state criterion is
:mod:`cdjax.rest`, the chunked run (progress, checkpoints, the stop) :mod:`cdjax.driver`;
I/O (HDF5) is in :mod:`cdjax.io`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import numpy as np

from cdjax import driver
from cdjax.deposit import ballistic_deposit
from cdjax.driver import Progress
from cdjax.errors import InputError
from cdjax.measure import Stress, contact_statistics, porosity, stress
from cdjax.model import Model, State
from cdjax.params import (
    AT_LEAST_ONE,
    NON_NEGATIVE,
    PISTON_MASS,
    POSITIVE,
    ContactLaw,
    Interval,
    Param,
    Piston,
    Rows,
    SolverOptions,
    check_detection,
)
from cdjax.rest import RestConfig
from cdjax.scene import make_scene


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    n_particles: int = Param(1015, "-", "number of spheres N", kind=int, interval=AT_LEAST_ONE).field()
    box: tuple[float, float] = Param(
        (25.0, 25.0), "R", "periodic box lengths Lx, Ly", interval=POSITIVE, length=2
    ).field()
    seed: int = Param(0, "-", "PRNG seed of the deposit", kind=int, interval=NON_NEGATIVE).field()


@dataclasses.dataclass(frozen=True)
class DepositConfig:
    capture_radius: float = Param(
        3.0,
        "R",
        "centre-to-centre capture distance r_capt of the ballistic deposit (>= 2 R: contact)",
        interval=Interval(2.0),
    ).field()


@dataclasses.dataclass(frozen=True)
class PistonConfig:
    mass: float = PISTON_MASS.field()
    pressure: float = Param(
        0.0025, "F_coh/R²", "pressure p = F/(Lx·Ly) on the piston; paper F_coh/(400 R²)", interval=POSITIVE
    ).field()
    start_gap: float = Param(
        0.2, "R", "initial gap between the piston and the deposit's highest sphere", interval=NON_NEGATIVE
    ).field()


@dataclasses.dataclass(frozen=True)
class OutputConfig:
    series_every: int = Param(
        10, "steps", "steps between time-series samples", kind=int, interval=AT_LEAST_ONE
    ).field()
    chunk: int = Param(
        250,
        "steps",
        "steps per compiled chunk; progress, checkpoints and the rest criterion's "
        "decision come between chunks, so a run stops at most one chunk after its window passes",
        kind=int,
        interval=AT_LEAST_ONE,
    ).field()
    checkpoint_minutes: float = Param(5.0, "min", "wall time between checkpoints", interval=POSITIVE).field()

    def validate(self, prefix: str) -> None:
        if self.chunk % self.series_every:
            raise InputError(f"{prefix}.chunk must be a multiple of {prefix}.series_every.")


@dataclasses.dataclass(frozen=True)
class CompactionConfig:
    """A compaction run (``configs/paper.toml`` is the paper's scene)."""

    scene: SceneConfig = SceneConfig()
    deposit: DepositConfig = DepositConfig()
    law: ContactLaw = ContactLaw()
    piston: PistonConfig = PistonConfig()
    solver: SolverOptions = SolverOptions()
    rest: RestConfig = RestConfig()
    output: OutputConfig = OutputConfig()

    def validate(self, prefix: str) -> None:
        check_detection(self.law, self.solver)

    @property
    def load(self) -> float:
        """Piston force F = p·Lx·Ly, in F_coh."""
        return self.piston.pressure * self.scene.box[0] * self.scene.box[1]


def deposit(config: CompactionConfig) -> np.ndarray:
    """The ballistic deposit of ``config`` (deterministic in ``scene.seed``), float64."""
    key = jax.random.PRNGKey(config.scene.seed)
    x = ballistic_deposit(key, config.scene.n_particles, config.scene.box, config.deposit.capture_radius)
    return np.asarray(x, dtype=np.float64)


def deposit_porosity(positions: np.ndarray, box: tuple[float, float], radius: float = 1.0) -> float:
    """Porosity of a deposit measured up to its highest sphere's top."""
    height = float(np.max(positions[:, 2])) + radius
    return 1.0 - len(positions) * 4.0 / 3.0 * np.pi * radius**3 / (box[0] * box[1] * height)


def build(
    config: CompactionConfig, positions: np.ndarray | None = None, rows: Rows | None = None
) -> tuple[Model, State]:
    """Model and initial state: the deposit, with the piston ``start_gap`` above its top.

    ``rows``: the constraint rows to build (default: those the law needs; a batch gives
    the rows its whole grid needs).
    """
    x = deposit(config) if positions is None else positions
    piston = Piston(
        height=float(np.max(x[:, 2])) + 1.0 + config.piston.start_gap,
        mass=config.piston.mass,
        load=config.load,
    )
    return make_scene(
        x,
        box=config.scene.box,
        piston=piston,
        law=config.law,
        solver=config.solver,
        rows=rows,
    )


def state_stress(model: Model, state: State, progress: Progress | None = None) -> Stress:
    """The stress of a run's state: the mean over the rest window of ``progress``'s last
    verdict (:attr:`cdjax.rest.Verdict.stress`) if it has one, else the last step's."""
    v = None if progress is None else progress.verdict
    if v is not None and np.all(np.isfinite(v.stress)):
        return Stress(total=v.stress[0], plus=v.stress[1], minus=v.stress[2])
    return stress(model, state)


def measurements(
    model: Model, state: State, pressure: float, progress: Progress | None = None
) -> dict[str, float]:
    """The scalars reported for a (blocked) state; stresses (:func:`state_stress`) in
    units of the pressure p."""
    s = state_stress(model, state, progress)
    stats = contact_statistics(model, state)
    return {
        "porosity": float(porosity(model, state)),
        "sigma_zz": float(s.total[2, 2]) / pressure,
        "sigma_zz_plus": float(s.plus[2, 2]) / pressure,
        "sigma_zz_minus": float(s.minus[2, 2]) / pressure,
        "coordination": float(stats.coordination),
        "n_pair_contacts": int(stats.n_pairs),
        "n_floor_contacts": int(stats.n_floor),
        "n_piston_contacts": int(stats.n_piston),
        "sliding_fraction": float(stats.sliding),
        "rolling_fraction": float(stats.rolling),
        "twisting_fraction": float(stats.twisting),
        "piston_height": float(state.piston_height),
        "sim_time": float(state.time),
    }


def run(
    config: CompactionConfig,
    model: Model,
    state: State,
    progress: Progress,
    *,
    on_chunk: Callable[[State, Progress, float], None] | None = None,
    checkpoint: Callable[[State, Progress], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> tuple[State, Progress]:
    """Advance until blocked (:mod:`cdjax.rest`) or ``rest.max_time``, in chunks of
    ``output.chunk`` steps (:func:`cdjax.driver.run` on one scene).

    The callbacks are the driver's, for this one scene's progress: ``on_chunk(state,
    progress, steps_per_second)`` after every chunk, ``checkpoint(state, progress)``
    every ``output.checkpoint_minutes``, and a checkpoint and an early return with
    ``progress.finished == False`` once ``stop()`` is true.  Resuming is calling ``run``
    again with the checkpointed state and progress (bitwise the same result).
    """
    out = config.output
    state, _ = driver.run(
        driver.SingleScene(model),
        state,
        driver.scenes_of([progress]),
        config.rest,
        chunk=out.chunk,
        series_every=out.series_every,
        checkpoint_minutes=out.checkpoint_minutes,
        on_chunk=None if on_chunk is None else (lambda s, r, rate: on_chunk(s, r.scenes[0], rate)),
        checkpoint=None if checkpoint is None else (lambda s, r: checkpoint(s, r.scenes[0])),
        stop=stop,
    )
    return state, progress
