"""File-backed runs: start or resume, checkpoint, stop on a signal, report progress.

A :class:`Run` is a batch of compactions tied to its file: one compaction (a compaction
file, :mod:`cdjax.io`), a sweep's grid (a sweep file) or a study's labelled scenes (a
batch file).  Every command and study script takes the same path through it::

    run = study.resume(path, study.Kind.SWEEP)      # or new_compaction / new_sweep / batch
    results = study.advance(run, on_chunk=show)     # checkpoints; Ctrl-C stops cleanly

:func:`advance` writes the file before the first chunk, every
``output.checkpoint_minutes`` and when a signal asks the run to stop, and once more at
the end; the file is always whole (:func:`cdjax.io.atomic_h5`).  Resuming an interrupted
run gives bitwise the uninterrupted result.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import signal
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from cdjax import batch, buffers, compaction, driver, io, sweep
from cdjax._pytree import replace
from cdjax.compaction import CompactionConfig
from cdjax.driver import RunProgress
from cdjax.errors import InputError
from cdjax.model import Model, State
from cdjax.params import Rows
from cdjax.rest import RestConfig
from cdjax.sweep import SweepConfig


class Kind(enum.StrEnum):
    """What a run's file holds (its layout: :mod:`cdjax.io`)."""

    COMPACTION = "compaction"  #: one compaction, with its results
    SWEEP = "sweep"  #: a grid of compactions (:mod:`cdjax.sweep`), with its results
    BATCH = "batch"  #: a study's labelled compactions, checkpoint only (the study keeps the results)


@dataclasses.dataclass
class Run:
    """A batch of compactions and the file it is saved to.

    Attributes:
      kind: the file's kind.
      path: the file.
      config: the run's config (a sweep's :class:`~cdjax.sweep.SweepConfig`; a batch's
        first scene's, whose ``output`` and ``rest`` every scene shares).
      text: the config's TOML text as given (empty for a batch).
      models, states: the stacked scenes (a compaction is a batch of one).
      progress: every scene's progress.
      initial: the deposits (N, 3) [R], one per scene.
      labels: a batch's scene labels (``None`` otherwise).
    """

    kind: Kind
    path: Path
    config: Any
    text: str
    models: Model
    states: State
    progress: RunProgress
    initial: list[np.ndarray]
    labels: list[str] | None = None

    @property
    def finished(self) -> bool:
        return self.progress.finished

    def save(self) -> Any:
        """Write the file (atomic); returns the results a compaction or sweep file holds
        (:func:`cdjax.compaction.save`, :func:`cdjax.sweep.save`), ``None`` for a batch."""
        return _save(self, self.states, self.progress)


def _save(run: Run, states: State, progress: RunProgress) -> Any:
    if run.kind is Kind.COMPACTION:
        model, state = batch.take(run.models, 0), batch.take(states, 0)
        return compaction.save(
            run.path, run.config, run.text, model, run.initial[0], state, progress.scenes[0]
        )
    if run.kind is Kind.SWEEP:
        return sweep.save(run.path, run.config, run.text, run.models, states, progress, run.initial)
    assert run.labels is not None
    io.write_batch(run.path, run.labels, states, progress, run.initial)
    return None


def _refuse_existing(path: str | Path, overwrite: bool, kind: Kind) -> None:
    """Raise :class:`~cdjax.errors.InputError` if a run would write over a file at
    ``path`` and ``overwrite`` is false (a finished result is one typo from loss)."""
    found = io.existing(path)
    if found is None or overwrite:
        return
    how = f"study.resume({str(path)!r}, Kind.{kind.name}) continues it, " if found.unfinished else ""
    raise InputError(f"{path} holds {found}: {how}overwrite=True replaces it.")


def new_compaction(config: CompactionConfig, text: str, path: str | Path, *, overwrite: bool = False) -> Run:
    """A compaction from its deposit (``text``: the config's TOML, stored in the file).

    Raises :class:`~cdjax.errors.InputError` if ``path`` exists, unless ``overwrite``
    (the file is replaced at the run's first checkpoint, atomically)."""
    _refuse_existing(path, overwrite, Kind.COMPACTION)
    initial = compaction.deposit(config)
    model, state = compaction.build(config, initial)
    return Run(
        Kind.COMPACTION,
        Path(path),
        config,
        text,
        batch.stack([model]),
        batch.stack([state]),
        driver.scenes_of([driver.Progress()]),
        [initial],
    )


def new_sweep(
    config: SweepConfig,
    text: str,
    path: str | Path,
    scenes: list[int] | None = None,
    *,
    overwrite: bool = False,
) -> Run:
    """A sweep's scenes (all, or the numbers ``scenes``: one part of a split sweep).

    Raises :class:`~cdjax.errors.InputError` if ``path`` exists, unless ``overwrite``."""
    _refuse_existing(path, overwrite, Kind.SWEEP)
    models, states, initial = sweep.build_sweep(config, scenes=scenes)
    return Run(
        Kind.SWEEP, Path(path), config, text, models, states, sweep.new_progress(config, scenes), initial
    )


def batch_of(
    labels: Sequence[str],
    configs: Sequence[CompactionConfig],
    positions: Sequence[np.ndarray],
    path: str | Path,
    rows: Rows | None = None,
) -> Run:
    """A study's compactions (any array parameters apart, :func:`cdjax.sweep.build_scenes`),
    one per label, resumed from ``path`` if it holds a checkpoint of the same labels.

    Raises :class:`~cdjax.errors.InputError` if ``path`` holds other scenes.
    """
    models, states = sweep.build_scenes(configs, positions, rows)
    run = Run(
        Kind.BATCH,
        Path(path),
        configs[0],
        "",
        models,
        states,
        driver.scenes_of([driver.Progress() for _ in labels]),
        list(positions),
        list(labels),
    )
    if run.path.exists():
        stored_labels, stored = io.read_batch(run.path)
        if stored_labels != list(labels):
            raise InputError(f"{run.path} holds other scenes than this study's: move it away to start again.")
        run.states, run.progress = _restored(stored, models, states, configs[0].rest)
    return run


def _restored(
    stored: io.Checkpoint, models: Model, fresh: State, rest: RestConfig
) -> tuple[State, RunProgress]:
    """A checkpointed batch's stacked states and progress (``fresh``: the batch as built)."""
    states = compaction.restore_state(stored.state, fresh)
    progress = RunProgress(
        scenes=[
            compaction.restore_progress(p, batch.take(models, b), rest) for b, p in enumerate(stored.scenes)
        ],
        indices=list(range(len(stored.scenes))) if stored.indices is None else stored.indices,
        wall_time=stored.wall_time,
    )
    # the lists built afresh at the restored positions (at least as large as stored: the
    # pair set, not the list's size, decides the contacts); the contact sets as stored,
    # since one of another size would sum in another order
    shared = buffers.share(
        batch.unstack(models),
        batch.unstack(states),
        min_neighbor_capacity=stored.state.neighbor_capacity,
        rebuild=True,
    )
    return replace(batch.stack(shared), contacts=states.contacts), progress


def resume(path: str | Path, kind: Kind) -> Run:
    """The run stored in the compaction or sweep file ``path`` (a whole sweep or one part
    of a split one), ready to continue: config and models rebuilt from the stored config
    (deposits are deterministic in their seeds), states, buffers and rest monitors
    restored exactly.

    Raises :class:`~cdjax.errors.FileFormatError` if ``path`` is missing, not HDF5, of
    another kind, a results-only copy, or holds no usable checkpoint.
    """
    kind = Kind(kind)
    if kind is Kind.COMPACTION:
        return _resume_compaction(Path(path))
    if kind is not Kind.SWEEP:
        raise ValueError("a batch is resumed by batch_of, which rebuilds its scenes from the study's configs")
    stored = io.read_sweep_checkpoint(path, "`cdjax sweep --resume`")
    config = io.config_from_text(stored.config_text, SweepConfig, path)
    initial = list(stored.initial)
    indices = list(range(config.n_scenes)) if stored.indices is None else stored.indices
    labels = sweep.points(config)
    seeds = {labels[b].seed: x for b, x in zip(indices, initial, strict=True)}
    models, states, _ = sweep.build_sweep(config, seeds, indices)
    states, progress = _restored(stored, models, states, config.rest)
    return Run(kind, Path(path), config, stored.config_text, models, states, progress, initial)


def _resume_compaction(path: Path) -> Run:
    stored = io.read_run_checkpoint(path, "`cdjax compact --resume`")
    config = io.config_from_text(stored.config_text, CompactionConfig, path)
    model, fresh = compaction.build(config, stored.initial)
    state = compaction.restore_state(stored.state, fresh)
    # the stored sizes exactly: a contact buffer of another size would sum in another order
    nbrs = buffers.allocate_neighbors(
        model, state.position, state.piston_height, capacity=stored.state.neighbor_capacity
    )
    progress = driver.scenes_of([compaction.restore_progress(stored.scenes[0], model, config.rest)])
    stacked = batch.stack([model]), batch.stack([replace(state, neighbors=nbrs)])
    return Run(Kind.COMPACTION, path, config, stored.config_text, *stacked, progress, [stored.initial])


@contextlib.contextmanager
def interruptible(
    signals: Sequence[signal.Signals] = (signal.SIGINT, signal.SIGTERM),
) -> Iterator[Callable[[], bool]]:
    """While inside, the first of ``signals`` only sets a flag (the run checkpoints and
    stops at the end of its chunk); a second Ctrl-C aborts.  Yields the flag's reader."""
    flag = {"set": False}

    def on_signal(signum: int, frame: object) -> None:
        if flag["set"] and signum == signal.SIGINT:
            raise KeyboardInterrupt
        flag["set"] = True
        print("\ninterrupt: finishing the current chunk and writing a checkpoint (Ctrl-C again to abort)")

    previous = {s: signal.signal(s, on_signal) for s in signals}
    try:
        yield lambda: flag["set"]
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def advance(
    run: Run,
    *,
    mesh: jax.sharding.Mesh | None = None,
    layout: batch.Layout | None = None,
    on_chunk: Callable[[State, RunProgress, float], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> Any:
    """Run every unfinished scene until blocked or at ``rest.max_time``
    (:func:`cdjax.driver.run`), saving ``run``'s file before the first chunk, every
    ``output.checkpoint_minutes``, on a stop and at the end; ``run`` holds the new states
    and progress.  Stops early (``run.finished`` false) when ``stop()`` is true or, without
    ``stop``, on SIGINT/SIGTERM (:func:`interruptible`).  ``mesh`` and ``layout``: as
    :func:`cdjax.batch.advance` (a compaction runs on one device).  Returns :meth:`Run.save`'s
    results.
    """
    if run.kind is Kind.COMPACTION and mesh is None:
        mesh = batch.scene_mesh(jax.devices()[:1])

    saved: dict[str, Any] = {}

    def checkpoint(states: State, progress: RunProgress) -> None:
        saved["results"] = _save(run, states, progress)

    with contextlib.ExitStack() as stack:
        if stop is None:
            stop = stack.enter_context(interruptible())
        checkpoint(run.states, run.progress)
        run.states, run.progress = driver.run(
            run.config,
            run.models,
            run.states,
            run.progress,
            mesh=mesh,
            layout=layout,
            on_chunk=on_chunk,
            checkpoint=checkpoint,
            stop=stop,
        )
    if not run.finished:  # stopped: the driver's checkpoint at the stop is the file
        return saved["results"]
    return run.save()


def gather_parts(
    run: Run, results: dict[str, np.ndarray], combined: str | Path, n_processes: int
) -> dict[str, np.ndarray]:
    """The merged results of a sweep's parts that ran together (``jax.distributed``;
    ``run`` is this process's part, ``results`` its :meth:`Run.save`'s); process 0 writes
    the combined file ``combined``, naming the part files."""
    from jax.experimental import multihost_utils

    gathered = {k: np.asarray(multihost_utils.process_allgather(v)) for k, v in results.items()}
    merged = sweep.merge([{k: v[p] for k, v in gathered.items()} for p in range(n_processes)], n_processes)
    merged = {k: v.astype(bool) if k in ("blocked", "finished") else v for k, v in merged.items()}
    wall = float(np.max(multihost_utils.process_allgather(np.asarray(run.progress.wall_time))))
    if jax.process_index() == 0:
        parts = [Path(io.part_path(combined, p, n_processes)).name for p in range(n_processes)]
        io.write_merged_sweep(combined, run.config, run.text, merged, wall, parts)
    multihost_utils.sync_global_devices("cdjax sweep written")
    return merged


def recompute_contacts(path: str | Path) -> dict[str, np.ndarray]:
    """:func:`cdjax.compaction.final_contacts` of the state checkpointed in the compaction
    file ``path``, for a file from a cdjax that did not store them (rebuilds the scene:
    :func:`resume`'s errors)."""
    return compaction.final_contacts(*scene(resume(path, Kind.COMPACTION)))


def scene(run: Run, k: int = 0) -> tuple[Model, State]:
    """Scene ``k``'s model and state (unstacked)."""
    return batch.take(run.models, k), batch.take(run.states, k)


__all__ = [
    "Kind",
    "Run",
    "advance",
    "batch_of",
    "gather_parts",
    "interruptible",
    "new_compaction",
    "new_sweep",
    "recompute_contacts",
    "resume",
    "scene",
]
