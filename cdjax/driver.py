"""The host driver shared by compactions, sweeps and fit verifications.

It runs one scene or a stacked batch chunk by chunk until every scene is blocked
(:mod:`cdjax.rest`) or at its time limit.  Per chunk: each unfinished scene advances by
up to ``chunk`` steps (a finished scene of a batch is frozen and costs nothing), its
time series and rest monitor are fed, the callback reports progress, and a checkpoint
is written every few minutes of wall time or when the caller asks the run to stop.
Resuming is calling :func:`run` again with the checkpointed states and progress; the
result is bitwise that of an uninterrupted run.

One scene is a batch of one: every run takes its steps with :func:`cdjax.batch.advance`
(sharded over the devices of a mesh, in the backend's layout).  Time is the step count times
the scene's own ``model.solver.dt`` (the value the step uses, in its dtype), porosity comes from
:func:`cdjax.measure.porosity_of_height`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from types import SimpleNamespace
from typing import Protocol

import jax
import numpy as np

from cdjax import batch
from cdjax.errors import InputError
from cdjax.measure import porosity_of_height
from cdjax.model import Model, State
from cdjax.params import AT_LEAST_ONE, POSITIVE, Param
from cdjax.rest import ContactSnapshot, RestConfig, RestMonitor, Verdict
from cdjax.timestep import StepInfo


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

    def extend(self, model: Model, info: StepInfo, first_step: int, every: int) -> None:
        """Append the samples of a chunk whose first step has number ``first_step``."""
        n = len(np.asarray(info.piston_height))
        step_no = first_step + np.arange(n)
        pick = np.flatnonzero(step_no % every == 0)
        h = np.asarray(info.piston_height)[pick]
        self.time += (step_no[pick] * float(model.solver.dt)).tolist()
        self.piston_height += h.tolist()
        self.piston_velocity += np.asarray(info.piston_velocity)[pick].tolist()
        self.porosity += np.asarray(porosity_of_height(model, h)).tolist()
        self.kinetic_energy += np.asarray(info.kinetic_energy)[pick].tolist()
        self.n_contacts += np.asarray(info.n_contacts)[pick].tolist()
        self.residual_max += np.asarray(info.residual.max)[pick].tolist()
        self.max_overlap += np.asarray(info.max_overlap)[pick].tolist()

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in dataclasses.asdict(self).items()}


@dataclasses.dataclass
class Progress:
    """What one scene's run has done (everything a checkpoint needs besides the state).

    ``verdict``: the rest criterion's last verdict (why the run stopped, or what fails).
    """

    steps: int = 0
    wall_time: float = 0.0
    blocked: bool = False
    finished: bool = False
    series: Series = dataclasses.field(default_factory=Series)
    monitor: RestMonitor | None = None
    verdict: Verdict | None = None


@dataclasses.dataclass
class RunProgress:
    """The progress of every scene a run holds, and its wall time.

    ``indices`` are the held scenes' numbers in the whole study (all of them, unless a
    sweep is split over processes).
    """

    scenes: list[Progress]
    indices: list[int]
    wall_time: float = 0.0

    @property
    def finished(self) -> bool:
        return all(p.finished for p in self.scenes)

    @property
    def n_blocked(self) -> int:
        return sum(p.blocked for p in self.scenes)

    @property
    def n_finished(self) -> int:
        return sum(p.finished for p in self.scenes)


def _monitored(states: State) -> list[SimpleNamespace]:
    """What the rest monitor reads of each scene of a stacked batch (its contacts and
    velocities), in one transfer for the whole batch."""
    contacts, v, w = jax.device_get((states.contacts, states.velocity, states.angular_velocity))
    return [
        SimpleNamespace(
            contacts=jax.tree_util.tree_map(lambda a: a[k], contacts),  # noqa: B023
            velocity=v[k],
            angular_velocity=w[k],
        )
        for k in range(len(v))
    ]


@dataclasses.dataclass(frozen=True)
class OutputConfig:
    """How a run is chunked, sampled and checkpointed (the ``[output]`` table of a config)."""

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


def max_steps(model: Model, rest: RestConfig) -> int:
    """Steps of ``model.solver.dt`` in ``rest.max_time``."""
    return math.ceil(rest.max_time / float(model.solver.dt) - 1e-9)


class RunConfig(Protocol):
    """What a run reads of its config (a compaction's, a sweep's): the rest criterion and
    the output options its scenes share."""

    @property
    def rest(self) -> RestConfig: ...

    @property
    def output(self) -> OutputConfig: ...


def run(
    config: RunConfig,
    models: Model,
    states: State,
    progress: RunProgress,
    *,
    mesh: jax.sharding.Mesh | None = None,
    layout: batch.Layout | None = None,
    on_chunk: Callable[[State, RunProgress, float], None] | None = None,
    checkpoint: Callable[[State, RunProgress], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> tuple[State, RunProgress]:
    """Advance every unfinished scene of the stacked batch ``models``, ``states``
    (:func:`cdjax.batch.stack`; one scene is a batch of one), ``config.output.chunk`` steps
    at a time, until each is blocked or at ``config.rest.max_time``, with
    :func:`cdjax.batch.advance` on ``mesh`` in ``layout`` (defaults: every device, the
    backend's layout).

    After every chunk: ``on_chunk(states, progress, steps_per_second)`` (the rate counts
    the steps of all scenes); ``checkpoint(states, progress)`` every
    ``output.checkpoint_minutes`` of wall time; and if ``stop()`` is true, a checkpoint and an
    early return with ``progress.finished == False`` (e.g. on Ctrl-C).  Resuming is calling
    ``run`` again with the checkpointed states and progress (bitwise the same result).
    """
    rest, output = config.rest, config.output
    scenes = batch.unstack(models)
    limits = [max_steps(m, rest) for m in scenes]
    for model, p, s in zip(scenes, progress.scenes, _monitored(states), strict=True):
        if p.monitor is None:
            p.monitor = RestMonitor.for_model(rest, model)
        if not p.monitor.snapshots:
            p.monitor.start(ContactSnapshot.of(model, s, p.steps * float(model.solver.dt)))
    last_checkpoint = time.perf_counter()
    while not progress.finished:
        budgets = np.array(
            [
                0 if p.finished else min(output.chunk, n - p.steps)
                for p, n in zip(progress.scenes, limits, strict=True)
            ]
        )
        t0 = time.perf_counter()
        states, infos = batch.advance(models, states, budgets, chunk=output.chunk, mesh=mesh, layout=layout)
        jax.block_until_ready(states)
        elapsed = time.perf_counter() - t0
        progress.wall_time += elapsed
        scene_states = _monitored(states)
        for k, (p, n) in enumerate(zip(progress.scenes, budgets, strict=True)):
            if n:
                p.wall_time += elapsed
                _record(p, scenes[k], infos[k], scene_states[k], int(n), output.series_every, limits[k])
        if on_chunk is not None:
            on_chunk(states, progress, float(budgets.sum()) / max(elapsed, 1e-9))
        if progress.finished:
            break
        now = time.perf_counter()
        if stop is not None and stop():
            if checkpoint is not None:
                checkpoint(states, progress)
            break
        if checkpoint is not None and now - last_checkpoint > 60 * output.checkpoint_minutes:
            checkpoint(states, progress)
            last_checkpoint = now
    return states, progress


def _record(p: Progress, model: Model, info: StepInfo, state: State, n: int, every: int, limit: int) -> None:
    """Feed a chunk of ``n`` applied steps to a scene's series and rest monitor."""
    assert p.monitor is not None
    dt = float(model.solver.dt)
    p.series.extend(model, info, p.steps + 1, every)
    times = (p.steps + 1 + np.arange(n)) * dt
    p.steps += n
    snapshot = ContactSnapshot.of(model, state, p.steps * dt)
    height, support = np.asarray(info.piston_height), np.asarray(info.piston_support)
    p.verdict = p.monitor.update(times, height, support, np.asarray(info.stress), snapshot)
    p.blocked = p.verdict.blocked
    p.finished = p.blocked or p.steps >= limit


def scenes_of(progress: Sequence[Progress]) -> RunProgress:
    """A :class:`RunProgress` holding ``progress`` (scenes 0, 1, …)."""
    return RunProgress(scenes=list(progress), indices=list(range(len(progress))))
