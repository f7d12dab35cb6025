"""The paper's experiment: ballistic deposit, piston compaction to a blocked state.

Configuration (:class:`CompactionConfig`, TOML, strict), the scene built from a deposit,
and the measurements of a blocked state.  The blocked-state criterion is
:mod:`cdjax.rest`, the chunked run (progress, checkpoints, the stop) :mod:`cdjax.driver`.
Saving a run and rebuilding one from its file (:func:`save`; :func:`cdjax.study.resume`) are at the
end; the file format (HDF5) is :mod:`cdjax.io`'s.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cdjax import batch, driver, io
from cdjax._pytree import replace
from cdjax.deposit import ballistic_deposit
from cdjax.driver import OutputConfig, Progress, Series
from cdjax.errors import InputError
from cdjax.geometry import deposit_porosity  # noqa: F401 (re-exported: the CLI and studies call it here)
from cdjax.measure import Stress, branch_vectors, contact_forces, contact_statistics, porosity, stress
from cdjax.model import ContactSet, Model, State
from cdjax.params import (
    AT_LEAST_ONE,
    MAX_SPEED,
    NON_NEGATIVE,
    PISTON_MASS,
    POSITIVE,
    RAMP_TIME,
    ContactLaw,
    Interval,
    Param,
    Piston,
    Rows,
    SolverOptions,
    check_detection,
    check_float32_piston,
    check_governor,
)
from cdjax.rest import RestConfig, RestMonitor, Verdict
from cdjax.scene import check_box, make_scene

#: The paper's scene (Bartels et al. 2005): N = 1015 spheres in a 25R × 25R box under a
#: piston of 1000 ρR³ — per unit area 1015/625 = 1.624 spheres/R² and 1.6 ρR.
PAPER_N_PARTICLES = 1015


def _given_or_per_area(given: float | None, per_area: float | None, area: float, paper: float) -> float:
    """A quantity given as a number, or per unit floor area ``area`` [R²], else the paper's."""
    if given is not None:
        return given
    return per_area * area if per_area is not None else paper


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """The deposit's size.  N is given either as a number or per unit area (the paper's
    experiment in a larger box keeps ``areal_density``); neither: the paper's 1015."""

    n_particles: int | None = Param(
        None,
        "-",
        "number of spheres N (unset: from areal_density, else the paper's 1015)",
        kind=int,
        interval=AT_LEAST_ONE,
        alternative="areal_density",
    ).field()
    areal_density: float | None = Param(
        None,
        "R⁻²",
        "spheres per unit floor area N/(Lx·Ly), N rounded to the nearest integer "
        "(the paper: 1015/625 = 1.624)",
        interval=POSITIVE,
        alternative="n_particles",
    ).field()
    box: tuple[float, float] = Param(
        (25.0, 25.0), "R", "periodic box lengths Lx, Ly", interval=POSITIVE, length=2
    ).field()
    seed: int = Param(0, "-", "PRNG seed of the deposit", kind=int, interval=NON_NEGATIVE).field()

    @property
    def area(self) -> float:
        """Floor area Lx·Ly, in R²."""
        return self.box[0] * self.box[1]

    @property
    def n(self) -> int:
        """The number of spheres N (given, from the areal density, or the paper's)."""
        return round(_given_or_per_area(self.n_particles, self.areal_density, self.area, PAPER_N_PARTICLES))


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
    """The piston's mass (as a number or per unit area: the paper's experiment in a larger
    box keeps ``mass_per_area``; neither: the paper's 1000 ρR³) and its load."""

    mass: float | None = PISTON_MASS.field(
        default=None,
        doc="piston mass M (unset: from mass_per_area, else the paper's 1000 ρR³)",
        alternative="mass_per_area",
    )
    mass_per_area: float | None = Param(
        None,
        "ρR",
        "piston mass per unit floor area M/(Lx·Ly) (the paper: 1000/625 = 1.6)",
        interval=POSITIVE,
        alternative="mass",
    ).field()
    pressure: float = Param(
        0.0025, "F_coh/R²", "pressure p = F/(Lx·Ly) on the piston; paper F_coh/(400 R²)", interval=POSITIVE
    ).field()
    start_gap: float = Param(
        0.2, "R", "initial gap between the piston and the deposit's highest sphere", interval=NON_NEGATIVE
    ).field()
    ramp_time: float = RAMP_TIME.field()
    max_speed: float = MAX_SPEED.field()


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
        check_consistency(self)

    @property
    def load(self) -> float:
        """Piston force F = p·Lx·Ly, in F_coh."""
        return self.piston.pressure * self.scene.area

    @property
    def n_particles(self) -> int:
        """The number of spheres N (see :class:`SceneConfig`)."""
        return self.scene.n

    @property
    def piston_mass(self) -> float:
        """The piston's mass M, in ρR³ (see :class:`PistonConfig`)."""
        p = self.piston
        return _given_or_per_area(p.mass, p.mass_per_area, self.scene.area, PISTON_MASS.default)


def check_consistency(config: CompactionConfig) -> None:
    """The checks that involve several sections: the detection margin against the
    cohesion range, the piston's speed cap against one step's velocity gain, float32
    against the piston it must resolve."""
    check_scene_size(config)
    check_detection(config.law, config.solver)
    check_governor(config.piston.max_speed, config.load, config.piston_mass, config.solver.dt)
    check_float32_piston(config.solver.dtype, config.piston_mass, config.load, config.solver.dt, 1.0)


def check_scene_size(config: CompactionConfig) -> None:
    """The box against the contact range (one sphere must not meet two images of another)
    and N against the box (an areal density must give at least one sphere)."""
    scene = config.scene
    check_box(scene.box, 1.0, config.solver.margin, where="scene.box")
    need, have = memory_estimate(config.n_particles, config.solver.dtype), physical_memory()
    if have is not None and need > 0.8 * have:
        key = "scene.n_particles" if scene.n_particles is not None else "scene.areal_density"
        raise InputError(
            f"{key}: N = {config.n_particles} spheres need about {need / 1e9:.0f} GB "
            f"(measured: 1.2 GB + 17 kB per sphere in float64), more than 80% of this machine's "
            f"{have / 1e9:.0f} GB: use fewer spheres (a smaller scene.box) or a larger machine."
        )
    if config.n_particles < 1:
        raise InputError(
            f"scene.areal_density = {scene.areal_density:g} R⁻² gives no sphere in a box of "
            f"{scene.area:g} R²: raise it or the box."
        )


def memory_estimate(n_particles: int, dtype: Any) -> float:
    """Bytes a compaction of ``n_particles`` needs at its peak (RSS), from the measured
    1.25 GB at N = 1 015 and 2.31 GB at N = 64 960 in float64 (experiments/results/scale),
    halved per sphere in float32."""
    per_sphere = 1.7e4 if str(dtype) == "float64" else 0.9e4
    return 1.2e9 + per_sphere * n_particles


def physical_memory() -> float | None:
    """This machine's memory in bytes (None where the OS does not say)."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def deposit(config: CompactionConfig) -> np.ndarray:
    """The ballistic deposit of ``config`` (deterministic in ``scene.seed``), float64."""
    key = jax.random.PRNGKey(config.scene.seed)
    x = ballistic_deposit(key, config.n_particles, config.scene.box, config.deposit.capture_radius)
    return np.asarray(x, dtype=np.float64)


def build(
    config: CompactionConfig,
    positions: np.ndarray | None = None,
    rows: Rows | None = None,
    overlap_tolerance: float = 1e-3,
) -> tuple[Model, State]:
    """Model and initial state: the deposit (or ``positions``, R), with the piston
    ``start_gap`` above its top.

    ``rows``: the constraint rows to build (default: those the law needs; a batch gives
    the rows its whole grid needs).  ``overlap_tolerance`` [R]: as
    :func:`cdjax.scene.make_scene` (a compacted packing overlaps by up to ~0.01 R).
    """
    x = deposit(config) if positions is None else positions
    piston = Piston(
        height=float(np.max(x[:, 2])) + 1.0 + config.piston.start_gap,
        mass=config.piston_mass,
        load=config.load,
        ramp_time=config.piston.ramp_time,
        max_speed=config.piston.max_speed,
    )
    return make_scene(
        x,
        box=config.scene.box,
        piston=piston,
        law=config.law,
        solver=config.solver,
        rows=rows,
        overlap_tolerance=overlap_tolerance,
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

    def one(states: State) -> State:
        return batch.take(states, 0)

    states, _ = driver.run(
        config,
        batch.stack([model]),
        batch.stack([state]),
        driver.scenes_of([progress]),
        mesh=batch.scene_mesh(jax.devices()[:1]),
        on_chunk=None if on_chunk is None else (lambda s, r, rate: on_chunk(one(s), r.scenes[0], rate)),
        checkpoint=None if checkpoint is None else (lambda s, r: checkpoint(one(s), r.scenes[0])),
        stop=stop,
    )
    return one(states), progress


# --- saving a run, and rebuilding one from its file -------------------------------------

#: The final contacts a compaction file holds (``final/contacts/``), besides ``branch``.
CONTACT_FIELDS = ("i", "j", "normal", "gap", "normal_force", "force", "torsion", "rolling")


def save(
    path: str | Path,
    config: CompactionConfig,
    config_text: str,
    model: Model,
    initial: np.ndarray,
    state: State,
    progress: Progress,
) -> dict[str, float]:
    """Write the run to the compaction file ``path`` (atomic; layout in :mod:`cdjax.io.run`):
    its final results if finished, else what it has so far, and the checkpoint that
    :func:`cdjax.study.resume` continues.  Returns the :func:`measurements` (stresses in units of p).

    ``initial``: the deposit (N, 3) [R]; ``config_text``: the config as given (TOML,
    stored as ``config_source``).  Raises :class:`~cdjax.errors.InputError` if ``path``'s
    folder does not exist, ``OSError`` if it cannot be written.
    """
    p = config.piston.pressure
    results = measurements(model, state, p, progress)
    s = state_stress(model, state, progress)
    sigma = {"sigma": s.total, "sigma_plus": s.plus, "sigma_minus": s.minus}
    io.write_run(
        path,
        config,
        config_text,
        initial,
        state,
        progress,
        measurements=results,
        stress={k: np.asarray(v) / p for k, v in sigma.items()},
        contacts=final_contacts(model, state),
    )
    return results


def final_contacts(model: Model, state: State) -> dict[str, np.ndarray]:
    """The contacts of ``state`` as a compaction file stores them (``final/contacts/``):
    the valid contacts' :data:`CONTACT_FIELDS` (forces in F_coh, lengths in R) and their
    branch vectors (C, 3) [R] (:func:`cdjax.measure.branch_vectors`)."""
    forces = contact_forces(model, state)
    valid = np.asarray(forces.valid)
    contacts = {name: np.asarray(getattr(forces, name))[valid] for name in CONTACT_FIELDS}
    contacts["branch"] = np.asarray(branch_vectors(model, state, forces))[valid]
    return contacts


def read_config(path: str | Path, reader: str | None = None) -> tuple[CompactionConfig, str]:
    """The config stored in the compaction file ``path`` and its TOML text
    (:func:`cdjax.io.open_file`'s errors, naming ``reader``)."""
    return io.read_config(path, "compaction", CompactionConfig, reader)


def restore_state(stored: io.StoredState, fresh: State) -> State:
    """``fresh`` (the same model's state, any buffers; one scene or a stacked batch) with
    the arrays of ``stored``, in ``fresh``'s dtype.

    The neighbour list is left as in ``fresh``: the caller re-allocates it with at least
    ``stored.neighbor_capacity`` pairs.
    """
    dtype = fresh.position.dtype
    cast = {k: jnp.asarray(v, np.int32 if k == "step" else dtype) for k, v in stored.arrays.items()}
    contacts = stored.contacts
    return replace(
        fresh,
        **cast,
        contacts=ContactSet(
            **{
                fld.name: jnp.asarray(contacts[fld.name]) if fld.name in contacts else None
                for fld in dataclasses.fields(ContactSet)
            }
        ),
    )


def restore_progress(stored: io.StoredProgress, model: Model, rest: RestConfig) -> Progress:
    """A scene's :class:`cdjax.driver.Progress` from its stored form: counters, series,
    and a rest monitor for ``model`` with the stored memory and last verdict."""
    progress = Progress(steps=stored.steps, wall_time=stored.wall_time, series=Series(**stored.series))
    progress.blocked = stored.blocked
    progress.finished = stored.finished
    progress.monitor = RestMonitor.for_model(rest, model)
    if stored.monitor is not None:
        progress.monitor.restore(stored.monitor)
    if stored.verdict is not None:
        progress.verdict = Verdict(**stored.verdict)
    return progress
