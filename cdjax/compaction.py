"""The paper's experiment: ballistic deposit, piston compaction to a blocked state.

Configuration (:class:`CompactionConfig`, TOML, strict), scene setup from a deposit,
the rest criterion, and the host-side driver that runs compiled chunks, records time
series, checkpoints and decides when the packing is blocked.  I/O (HDF5) is in
:mod:`cdjax.io`; this module only hands out plain data.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cdjax.deposit import ballistic_deposit
from cdjax.measure import contact_statistics, porosity, stress
from cdjax.model import Model, State
from cdjax.params import ContactLaw, InputError, Rows
from cdjax.scene import Piston, make_scene
from cdjax.simulate import advance
from cdjax.timestep import StepInfo


def _positive(prefix: str, **values: float) -> None:
    for name, v in values.items():
        if not v > 0:
            raise InputError(f"{prefix}.{name} must be > 0, got {v}.")


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    n_particles: int = 1015  # number of spheres N [-]
    box: tuple[float, float] = (25.0, 25.0)  # periodic box Lx, Ly [R]
    seed: int = 0  # PRNG seed of the deposit [-]

    def validate(self, prefix: str) -> None:
        if self.n_particles < 1:
            raise InputError(f"{prefix}.n_particles must be >= 1, got {self.n_particles}.")
        _positive(prefix, box_x=self.box[0], box_y=self.box[1])


@dataclasses.dataclass(frozen=True)
class DepositConfig:
    capture_radius: float = 3.0  # centre-to-centre capture distance r_capt [R]

    def validate(self, prefix: str) -> None:
        if not self.capture_radius >= 2.0:
            raise InputError(f"{prefix}.capture_radius must be >= 2 R (contact), got {self.capture_radius}.")


@dataclasses.dataclass(frozen=True)
class LawConfig:
    mu: float = 0.3  # sliding friction μ, Eq. (2) [-]
    mu_t: float = 0.0  # rolling friction μ_t, Eq. (4) [-]
    mu_n: float = 0.0  # torsion friction μ_n, Eq. (3) [-]
    f_coh: float = 1.0  # cohesion force F_coh [F_coh]
    d_coh: float = 0.05  # cohesion range [R]
    wall_friction: bool = True  # floor and piston have the friction laws too [-]
    wall_cohesion: bool = True  # floor and piston are cohesive too [-]

    def validate(self, prefix: str) -> None:
        for name in ("mu", "mu_t", "mu_n", "f_coh", "d_coh"):
            if getattr(self, name) < 0:
                raise InputError(f"{prefix}.{name} must be >= 0, got {getattr(self, name)}.")

    def law(self) -> ContactLaw:
        return ContactLaw(mu=self.mu, mu_t=self.mu_t, mu_n=self.mu_n, f_coh=self.f_coh, d_coh=self.d_coh)


@dataclasses.dataclass(frozen=True)
class PistonConfig:
    mass: float = 1000.0  # piston mass [ρR³]
    pressure: float = 0.0025  # p = F/(Lx·Ly); paper F_coh/(400 R²) [F_coh/R²]
    start_gap: float = 0.2  # initial gap above the deposit's highest sphere [R]

    def validate(self, prefix: str) -> None:
        _positive(prefix, mass=self.mass, pressure=self.pressure)
        if self.start_gap < 0:
            raise InputError(f"{prefix}.start_gap must be >= 0, got {self.start_gap}.")


@dataclasses.dataclass(frozen=True)
class SolverConfig:
    dt: float = 0.1  # time step [τ]
    iterations: int = 50  # projected Jacobi iterations per step K [-]
    relaxation: float = 1.0  # Jacobi relaxation ω_r in (0, 2) [-]
    acceleration: str = "none"  # "none" or "nesterov" (momentum with restarts) [-]
    overlap_correction: float = 0.0  # β: fraction of an overlap removed per step [-]
    margin: float = 0.1  # contact detection gap [R]
    skin: float = 0.5  # neighbour-list skin [R]
    dtype: str = "float64"  # "float32" or "float64"

    def validate(self, prefix: str) -> None:
        _positive(prefix, dt=self.dt, margin=self.margin)
        if self.iterations < 1:
            raise InputError(f"{prefix}.iterations must be >= 1, got {self.iterations}.")
        if self.acceleration not in ("none", "nesterov"):
            raise InputError(
                f"{prefix}.acceleration must be 'none' or 'nesterov', got {self.acceleration!r}."
            )
        if self.dtype not in ("float32", "float64"):
            raise InputError(f"{prefix}.dtype must be 'float32' or 'float64', got {self.dtype!r}.")


#: ``rest.energy`` → the :class:`cdjax.StepInfo` field the rest criterion bounds.
REST_ENERGIES = {"translational": "translational_energy", "contacts": "contact_energy"}


@dataclasses.dataclass(frozen=True)
class RestConfig:
    """The blocked-state criterion: the piston has come to rest (see :class:`RestMonitor`)."""

    window: float = 100.0  # time window the criterion must hold over [τ]
    piston_velocity: float = 1e-4  # max |v_piston| in the window [R/τ]
    kinetic_energy: float = 1e-6  # max kinetic energy per sphere (of ``energy``) in the window [F_coh·R]
    # which kinetic energy: "translational" (of spheres and piston) or "contacts" (of the
    # relative motion at the contacts, twist excluded, plus free spheres' translation:
    # also ends scenes caught in the dissipation-free twist mode at μ_n = 0)
    energy: str = "translational"
    force_balance: float = 0.01  # max |support − F|/F of the piston in the window [-]
    max_time: float = 20000.0  # give up (reported "not blocked") after this time [τ]

    def validate(self, prefix: str) -> None:
        _positive(
            prefix,
            window=self.window,
            piston_velocity=self.piston_velocity,
            kinetic_energy=self.kinetic_energy,
            force_balance=self.force_balance,
            max_time=self.max_time,
        )
        if self.energy not in REST_ENERGIES:
            raise InputError(
                f"{prefix}.energy must be one of {', '.join(map(repr, REST_ENERGIES))}, not {self.energy!r}."
            )


@dataclasses.dataclass(frozen=True)
class OutputConfig:
    series_every: int = 10  # steps between time-series samples [-]
    chunk: int = 500  # steps per compiled chunk (progress, checks between chunks) [-]
    checkpoint_minutes: float = 5.0  # wall time between checkpoints [min]

    def validate(self, prefix: str) -> None:
        if self.series_every < 1 or self.chunk < 1:
            raise InputError(f"{prefix}.series_every and {prefix}.chunk must be >= 1.")
        if self.chunk % self.series_every:
            raise InputError(f"{prefix}.chunk must be a multiple of {prefix}.series_every.")
        _positive(prefix, checkpoint_minutes=self.checkpoint_minutes)


@dataclasses.dataclass(frozen=True)
class CompactionConfig:
    """A compaction run (``configs/paper.toml`` is the paper's scene)."""

    scene: SceneConfig = SceneConfig()
    deposit: DepositConfig = DepositConfig()
    law: LawConfig = LawConfig()
    piston: PistonConfig = PistonConfig()
    solver: SolverConfig = SolverConfig()
    rest: RestConfig = RestConfig()
    output: OutputConfig = OutputConfig()

    def validate(self, prefix: str) -> None:
        if self.law.d_coh >= self.solver.margin:
            raise InputError(
                f"solver.margin ({self.solver.margin}) must exceed law.d_coh ({self.law.d_coh})."
            )

    @property
    def load(self) -> float:
        """Piston force F = p·Lx·Ly, in F_coh."""
        return self.piston.pressure * self.scene.box[0] * self.scene.box[1]


def dtype_of(config: CompactionConfig) -> Any:
    if config.solver.dtype == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    return jnp.dtype(config.solver.dtype)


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
    dtype = dtype_of(config)
    x = deposit(config) if positions is None else positions
    s = config.solver
    piston = Piston(
        height=float(np.max(x[:, 2])) + 1.0 + config.piston.start_gap,
        mass=config.piston.mass,
        load=config.load,
    )
    return make_scene(
        x,
        box=config.scene.box,
        piston=piston,
        law=config.law.law(),
        rows=rows,
        dt=s.dt,
        iterations=s.iterations,
        relaxation=s.relaxation,
        acceleration=s.acceleration,
        overlap_correction=s.overlap_correction,
        margin=s.margin,
        skin=s.skin,
        wall_friction=config.law.wall_friction,
        wall_cohesion=config.law.wall_cohesion,
        dtype=dtype,
    )


@dataclasses.dataclass
class RestMonitor:
    """Decides when the packing is blocked: the piston has come to rest *and* is carried.

    Blocked at time t when, for every step in the window [t − W, t]:
    |v_piston| < ``piston_velocity``, E/N < ``kinetic_energy`` and the packing carries
    the piston, |support − F| < ``force_balance``·F; and the piston moved by less than
    W·``piston_velocity`` over the window (no slow creep).  The window restarts whenever
    a step violates a bound.  The force condition matters: a heavy piston on a packing
    made springy by a finite K oscillates slowly with a velocity below any practical
    threshold while it is not yet in balance (σ_zz off p by 15% in a test scene).

    E is the energy ``config.energy`` names.  "translational" leaves out the spheres'
    spin: a sphere spinning about the axis through its one or two contacts never stops
    at μ_n = 0 and moves nothing (measured in a 300-sphere scene at (μ_t, μ_n) = (0, 0):
    5·10⁻⁶ per sphere of spin, constant for 2000 τ).  It still counts the translation
    of spheres carried by such a spin (an arm of two spheres turning about the normal of
    its one contact), which also lasts for thousands of τ; "contacts"
    (:func:`cdjax.timestep.contact_motion_energy`) counts only the relative motion at
    the contacts other than twist, and the translation of spheres without a contact.
    """

    config: RestConfig
    n_particles: int
    dt: float
    load: float
    quiet_since: float | None = None  # start of the current quiet stretch [τ]
    height_at_quiet: float | None = None

    def update(self, time_end: float, info: StepInfo) -> bool:
        """Feed one chunk of step infos ending at time ``time_end`` [τ]; True once blocked."""
        v = np.abs(np.asarray(info.piston_velocity))
        e = np.asarray(getattr(info, REST_ENERGIES[self.config.energy])) / self.n_particles
        h = np.asarray(info.piston_height)
        support = np.asarray(info.piston_support)
        n = len(v)
        loud = (
            (v >= self.config.piston_velocity)
            | (e >= self.config.kinetic_energy)
            | (np.abs(support - self.load) >= self.config.force_balance * self.load)
        )
        times = time_end - self.dt * (n - 1 - np.arange(n))
        if np.any(loud):
            last = int(np.flatnonzero(loud)[-1])
            if last == n - 1:
                self.quiet_since, self.height_at_quiet = None, None
                return False
            self.quiet_since, self.height_at_quiet = float(times[last + 1]), float(h[last + 1])
        elif self.quiet_since is None and n:
            self.quiet_since, self.height_at_quiet = float(times[0]), float(h[0])
        if self.quiet_since is None:
            return False
        quiet = time_end - self.quiet_since
        crept = abs(float(h[-1]) - self.height_at_quiet) if n else 0.0
        if crept >= self.config.window * self.config.piston_velocity:
            self.quiet_since, self.height_at_quiet = float(time_end), float(h[-1])
            return False
        return quiet >= self.config.window - 1e-9


@dataclasses.dataclass
class Series:
    """Time series sampled every ``series_every`` steps."""

    time: list[float] = dataclasses.field(default_factory=list)
    piston_height: list[float] = dataclasses.field(default_factory=list)
    piston_velocity: list[float] = dataclasses.field(default_factory=list)
    porosity: list[float] = dataclasses.field(default_factory=list)
    kinetic_energy: list[float] = dataclasses.field(default_factory=list)
    n_contacts: list[int] = dataclasses.field(default_factory=list)
    residual_max: list[float] = dataclasses.field(default_factory=list)
    max_overlap: list[float] = dataclasses.field(default_factory=list)

    def extend(
        self, info: StepInfo, first_step: int, dt: float, every: int, grains: float, area: float
    ) -> None:
        """Append the samples of a chunk whose first step has number ``first_step``."""
        n = len(np.asarray(info.piston_height))
        step_no = first_step + np.arange(n)
        pick = np.flatnonzero(step_no % every == 0)
        h = np.asarray(info.piston_height)[pick]
        self.time += (step_no[pick] * dt).tolist()
        self.piston_height += h.tolist()
        self.piston_velocity += np.asarray(info.piston_velocity)[pick].tolist()
        self.porosity += (1.0 - grains / (area * h)).tolist()
        self.kinetic_energy += np.asarray(info.kinetic_energy)[pick].tolist()
        self.n_contacts += np.asarray(info.n_contacts)[pick].tolist()
        self.residual_max += np.asarray(info.residual.max)[pick].tolist()
        self.max_overlap += np.asarray(info.max_overlap)[pick].tolist()

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in dataclasses.asdict(self).items()}


@dataclasses.dataclass
class Progress:
    """What a run has done so far (everything a checkpoint needs besides the state)."""

    steps: int = 0
    wall_time: float = 0.0
    blocked: bool = False
    finished: bool = False
    series: Series = dataclasses.field(default_factory=Series)
    monitor: RestMonitor | None = None


def measurements(model: Model, state: State, pressure: float) -> dict[str, float]:
    """The scalars reported for a (blocked) state; stresses in units of the pressure p."""
    s = stress(model, state)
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
    """Advance until blocked or ``rest.max_time``, in chunks of ``output.chunk`` steps.

    After every chunk: ``on_chunk(state, progress, steps_per_second)`` (progress line);
    ``checkpoint(state, progress)`` every ``output.checkpoint_minutes`` of wall time; and
    if ``stop()`` is true, a checkpoint and an early return with
    ``progress.finished == False`` (e.g. on Ctrl-C).  Resuming is calling ``run`` again
    with the checkpointed state and progress; the result is bitwise the same as an
    uninterrupted run.
    """
    out = config.output
    dt = float(model.dt)
    if progress.monitor is None:
        progress.monitor = RestMonitor(config.rest, model.n_spheres, dt, config.load)
    grains = float(np.sum(4.0 / 3.0 * np.pi * np.asarray(model.radius) ** 3))
    area = model.box[0] * model.box[1]
    max_steps = math.ceil(config.rest.max_time / dt - 1e-9)
    last_checkpoint = time.perf_counter()
    while not progress.finished:
        n = min(out.chunk, max_steps - progress.steps)
        t0 = time.perf_counter()
        new_state, info = advance(model, state, n, chunk=out.chunk)
        jax.block_until_ready(new_state.position)
        elapsed = time.perf_counter() - t0
        progress.wall_time += elapsed
        state = new_state
        record_chunk(progress, info, n, dt, out.series_every, grains, area, max_steps)
        if on_chunk is not None:
            on_chunk(state, progress, n / max(elapsed, 1e-9))
        if progress.finished:
            break
        halt, last_checkpoint = checkpoint_or_stop(
            state, progress, checkpoint, stop, out.checkpoint_minutes, last_checkpoint
        )
        if halt:
            break
    return state, progress


def record_chunk(
    progress: Progress,
    info: StepInfo,
    n: int,
    dt: float,
    every: int,
    grains: float,
    area: float,
    max_steps: int,
) -> None:
    """Feed a chunk of ``n`` applied steps to a run's series and rest monitor."""
    assert progress.monitor is not None
    progress.series.extend(info, progress.steps + 1, dt, every, grains, area)
    progress.steps += n
    progress.blocked = progress.monitor.update(progress.steps * dt, info)
    progress.finished = progress.blocked or progress.steps >= max_steps


def checkpoint_or_stop(
    state: Any,
    progress: Any,
    checkpoint: Callable[[Any, Any], None] | None,
    stop: Callable[[], bool] | None,
    minutes: float,
    last: float,
) -> tuple[bool, float]:
    """Between chunks: if ``stop()``, checkpoint and return True (stop the run);
    otherwise checkpoint when ``minutes`` of wall time have passed since ``last``.
    Returns (stop, time of the last checkpoint)."""
    now = time.perf_counter()
    if stop is not None and stop():
        if checkpoint is not None:
            checkpoint(state, progress)
        return True, last
    if checkpoint is not None and now - last > 60 * minutes:
        checkpoint(state, progress)
        return False, now
    return False, last
