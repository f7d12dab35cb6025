"""The (μ_t, μ_n) porosity sweep of the paper's Fig. 5 as one batched program.

Every grid point × deposit seed is a scene of the paper's compaction
(:mod:`cdjax.compaction`); all of them advance together in one compiled, sharded chunk
(:mod:`cdjax.batch`).  Each scene has its own rest monitor; a scene that is blocked (or
reached ``rest.max_time``) is frozen while the others go on.  The batch ends when every
scene is finished.

Scenes are ordered (μ_t, μ_n, seed) in C order: scene b = (i·n_n + j)·n_seeds + s holds
μ_t = ``grid.mu_t[i]``, μ_n = ``grid.mu_n[j]`` and the deposit of seed
``scene.seed + s``.  Any scene can be re-run alone with ``cdjax compact`` on
:func:`scene_config` (same deposit, same law; the constraint rows of a batch are those
the whole grid needs, so a lone run with fewer rows agrees to round-off per step, not
bitwise over a chaotic run).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import numpy as np

from cdjax import batch, buffers, driver, io
from cdjax.compaction import (
    CompactionConfig,
    build,
    deposit,
    deposit_porosity,
    measurements,
    restore_progress,
    restore_state,
)
from cdjax.driver import Progress, RunProgress
from cdjax.errors import InputError
from cdjax.model import Model, State
from cdjax.params import SEEDS, Rows, law_parameter
from cdjax.rest import RestConfig

#: The paper's Fig. 5 grid of μ_t and μ_n (includes all of Table 1's points).
FIG5_VALUES = (0.0, 0.1, 0.2, 0.3, 0.5, 1.0)


@dataclasses.dataclass(frozen=True)
class GridConfig:
    mu_t: tuple[float, ...] = law_parameter("mu_t").listing(FIG5_VALUES, "rolling friction values").field()
    mu_n: tuple[float, ...] = law_parameter("mu_n").listing(FIG5_VALUES, "torsion friction values").field()
    seeds: int = SEEDS.field()

    def validate(self, prefix: str) -> None:
        for name in ("mu_t", "mu_n"):
            values = getattr(self, name)
            if len(set(values)) != len(values):
                raise InputError(f"{prefix}.{name} lists a value twice: {values}.")


@dataclasses.dataclass(frozen=True)
class SweepConfig(CompactionConfig):
    """A compaction config (``law.mu_t``/``law.mu_n`` are ignored) plus the grid."""

    sweep: GridConfig = GridConfig()

    @property
    def shape(self) -> tuple[int, int, int]:
        """(n_t, n_n, n_seeds)."""
        return len(self.sweep.mu_t), len(self.sweep.mu_n), self.sweep.seeds

    @property
    def n_scenes(self) -> int:
        return math.prod(self.shape)


def points(config: SweepConfig) -> list[tuple[float, float, int]]:
    """(μ_t, μ_n, seed) of every scene, in batch order (see module docstring)."""
    g = config.sweep
    return [(t, n, config.scene.seed + s) for t in g.mu_t for n in g.mu_n for s in range(g.seeds)]


def scene_config(config: SweepConfig, mu_t: float, mu_n: float, seed: int) -> CompactionConfig:
    """The single compaction of one scene of the sweep."""
    fields = {f.name: getattr(config, f.name) for f in dataclasses.fields(CompactionConfig)}
    fields["law"] = dataclasses.replace(config.law, mu_t=mu_t, mu_n=mu_n)
    fields["scene"] = dataclasses.replace(config.scene, seed=seed)
    return CompactionConfig(**fields)


def rows_of(config: SweepConfig) -> Rows:
    """The constraint rows the whole grid needs (shared by every scene of the batch)."""
    grid = config.sweep
    return Rows.needed_by(
        dataclasses.replace(config.law, mu_t=np.asarray(grid.mu_t), mu_n=np.asarray(grid.mu_n))
    )


def deposits(config: SweepConfig) -> dict[int, np.ndarray]:
    """The ballistic deposit of every seed (float64), computed once per seed."""
    seeds = sorted({s for _, _, s in points(config)})
    return {s: deposit(scene_config(config, 0.0, 0.0, s)) for s in seeds}


#: A sweep's progress: one :class:`cdjax.driver.Progress` per scene it holds.
SweepProgress = RunProgress


def owned(config: SweepConfig, process: int, n_processes: int) -> list[int]:
    """The scenes process ``process`` of ``n_processes`` runs (b ≡ process mod n)."""
    if not 0 <= process < n_processes:
        raise InputError(f"process id {process} is not in [0, {n_processes}).")
    return list(range(process, config.n_scenes, n_processes))


def build_sweep(
    config: SweepConfig,
    initial: dict[int, np.ndarray] | None = None,
    scenes: list[int] | None = None,
) -> tuple[Model, State, list[np.ndarray]]:
    """Stacked models and states of the sweep's scenes (all, or the numbers ``scenes``),
    buffers shared, and their deposits."""
    initial = deposits(config) if initial is None else initial
    every = points(config)
    chosen = [every[b] for b in (range(len(every)) if scenes is None else scenes)]
    positions = [initial[seed] for _, _, seed in chosen]
    configs = [scene_config(config, mu_t, mu_n, seed) for mu_t, mu_n, seed in chosen]
    models, states = build_scenes(configs, positions, rows_of(config))
    return models, states, positions


def build_scenes(
    configs: Sequence[CompactionConfig], positions: Sequence[np.ndarray], rows: Rows | None = None
) -> tuple[Model, State]:
    """Stacked models and states of compactions that may differ in any array parameter
    (law coefficients, load, loading protocol, time step, deposit ``positions`` (N, 3)
    [R]), with shared buffers and the constraint ``rows`` (default: the union of what
    each scene's law needs).  Their static options (N, box, the law's and the solver's
    static fields) must agree: :func:`cdjax.batch.stack` names the first difference."""
    if rows is None:
        rows = Rows.union(Rows.needed_by(c.law) for c in configs)
    built = [build(c, x, rows=rows) for c, x in zip(configs, positions, strict=True)]
    models = [m for m, _ in built]
    states = buffers.share(models, [s for _, s in built])
    return batch.stack(models), batch.stack(states)


def new_progress(config: SweepConfig, scenes: list[int] | None = None) -> SweepProgress:
    """A fresh progress for the sweep's scenes (all, or the numbers ``scenes``)."""
    indices = list(range(config.n_scenes)) if scenes is None else list(scenes)
    return RunProgress(scenes=[Progress() for _ in indices], indices=indices)


def run(
    config: CompactionConfig,
    models: Model,
    states: State,
    progress: SweepProgress,
    *,
    mesh: jax.sharding.Mesh | None = None,
    layout: batch.Layout | None = None,
    on_chunk: Callable[[State, SweepProgress, float], None] | None = None,
    checkpoint: Callable[[State, SweepProgress], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> tuple[State, SweepProgress]:
    """Advance every unfinished scene by ``output.chunk`` steps at a time until all are
    blocked or at ``rest.max_time`` (``config``: the sweep's, or any compaction config
    whose ``output`` and ``rest`` the batch shares) (:func:`cdjax.driver.run` on the batch; its
    callbacks, for the whole batch).  Resuming is calling ``run`` again with the
    checkpointed states and progress.  ``layout``: how each device runs its scenes
    (default: the backend's, :func:`cdjax.batch.default_layout`).
    """
    out = config.output
    return driver.run(
        driver.Batch(models, mesh, layout),
        states,
        progress,
        config.rest,
        chunk=out.chunk,
        series_every=out.series_every,
        checkpoint_minutes=out.checkpoint_minutes,
        on_chunk=on_chunk,
        checkpoint=checkpoint,
        stop=stop,
    )


#: Result arrays of a sweep, each of shape (n_t, n_n, n_seeds); stresses in units of p.
RESULT_FIELDS = (
    "porosity",
    "sigma_zz",
    "sigma_zz_plus",
    "sigma_zz_minus",
    "coordination",
    "sim_time",
    "piston_height",
)


def results(
    config: SweepConfig,
    models: Model,
    states: State,
    progress: SweepProgress,
    initial: list[np.ndarray],
) -> dict[str, np.ndarray]:
    """Results as arrays of shape (n_t, n_n, n_seeds).

    Scenes the progress does not hold (another process's) are NaN, ``blocked`` and
    ``finished`` false, ``steps`` −1; :func:`merge` combines the parts.
    """
    per_scene = [
        measurements(batch.take(models, k), batch.take(states, k), config.piston.pressure, p)
        for k, p in enumerate(progress.scenes)
    ]
    values: dict[str, list] = {k: [r[k] for r in per_scene] for k in RESULT_FIELDS}
    values["blocked"] = [p.blocked for p in progress.scenes]
    values["finished"] = [p.finished for p in progress.scenes]
    values["steps"] = [p.steps for p in progress.scenes]
    values["initial_porosity"] = [deposit_porosity(x, config.scene.box) for x in initial]
    out = {}
    for name, v in values.items():
        fill, dtype = MISSING[name] if name in MISSING else (np.nan, float)
        full = np.full(config.n_scenes, fill, dtype)
        full[progress.indices] = v
        out[name] = full.reshape(config.shape)
    return out


#: Every result array of a sweep file, shape (n_t, n_n, n_seeds) (public names).
GRID_FIELDS = (*RESULT_FIELDS, "blocked", "finished", "steps", "initial_porosity")

#: Fill value and dtype of a result array at scenes a part does not hold.
MISSING: dict[str, tuple[object, type]] = {
    "blocked": (False, bool),
    "finished": (False, bool),
    "steps": (-1, np.int64),
}


def merge(parts: list[dict[str, np.ndarray]], n_processes: int) -> dict[str, np.ndarray]:
    """Combine the result arrays of the ``n_processes`` parts of a split sweep: scene b
    comes from part b mod n_processes."""
    shape = parts[0]["porosity"].shape
    owner = (np.arange(math.prod(shape)).reshape(shape) % n_processes)[None]
    return {
        name: np.take_along_axis(np.stack([p[name] for p in parts]), owner, axis=0)[0] for name in parts[0]
    }


# --- saving a sweep, rebuilding one from its file, merging part files -------------------


def save(
    path: str | Path,
    config: SweepConfig,
    config_text: str,
    models: Model,
    states: State,
    progress: SweepProgress,
    initial: list[np.ndarray],
) -> dict[str, np.ndarray]:
    """Write the sweep to the sweep file ``path`` (atomic; layout in
    :func:`cdjax.io.write_sweep`): the :func:`results` so far, the series and the
    checkpoint that :func:`resume` continues.  Returns the results (arrays of shape
    (n_t, n_n, n_seeds), stresses in units of p).  Raises
    :class:`~cdjax.errors.InputError` if ``path``'s folder does not exist."""
    res = results(config, models, states, progress, initial)
    io.write_sweep(path, config, config_text, states, progress, initial, res, points(config))
    return res


def read_config(path: str | Path, reader: str | None = None) -> tuple[SweepConfig, str]:
    """The config stored in the sweep file ``path`` and its TOML text
    (:func:`cdjax.io.open_file`'s errors, naming ``reader``)."""
    return io.read_config(path, "sweep", SweepConfig, reader)


def resume(path: str | Path) -> tuple[SweepConfig, str, Model, State, SweepProgress, list[np.ndarray]]:
    """Everything needed to continue the sweep stored in ``path`` (a whole sweep or one
    part of a split one): config and TOML text, stacked models and states, progress and
    deposits (N, 3) [R]; :func:`run` on them gives bitwise the uninterrupted sweep.

    Raises :class:`~cdjax.errors.FileFormatError` if ``path`` is missing, not HDF5, not a
    sweep file, a results-only copy, or incomplete.
    """
    stored = io.read_sweep_checkpoint(path, "`cdjax sweep --resume`")
    config = io.config_from_text(stored.config_text, SweepConfig, path)
    initial = list(stored.initial)
    indices = list(range(config.n_scenes)) if stored.indices is None else stored.indices
    labels = points(config)
    seeds = {labels[b][2]: x for b, x in zip(indices, initial, strict=True)}
    models, fresh, _ = build_sweep(config, seeds, indices)
    states, progress = restore_scenes(stored, models, fresh, config.rest)
    return config, stored.config_text, models, states, progress, initial


def restore_scenes(
    stored: io.Checkpoint, models: Model, fresh: State, rest: RestConfig
) -> tuple[State, RunProgress]:
    """The stacked states and the progress of a checkpointed batch: ``fresh`` (the
    batch's states as built, in the stored scenes' order) with the stored arrays and
    buffers at least as large as the stored ones."""
    states = restore_state(stored.state, fresh)
    progress = RunProgress(
        scenes=[restore_progress(p, batch.take(models, b), rest) for b, p in enumerate(stored.scenes)],
        indices=list(range(len(stored.scenes))) if stored.indices is None else stored.indices,
        wall_time=stored.wall_time,
    )
    shared = buffers.share(
        batch.unstack(models), batch.unstack(states), min_neighbor_capacity=stored.state.neighbor_capacity
    )
    return batch.stack(shared), progress


def merge_files(path: str | Path, parts: list[str | Path]) -> dict[str, np.ndarray]:
    """Combine the part files of a split sweep (``cdjax sweep --num-processes N``, with or
    without a coordinator) into the combined file ``path``: results only, the series and
    checkpoints stay in the parts.  Part p must hold the scenes b ≡ p (mod N), in the order
    given; all parts must hold the same config (its values; the TOML text, comments
    included, is part 0's).  ``wall_time_s`` of the combined file is
    the sum of the parts' (the compute spent, whether they ran one after another or side
    by side); attribute ``parts_wall_time_s`` lists them.  Unfinished parts are merged
    too (status "interrupted").  Returns the merged result arrays.

    Raises :class:`~cdjax.errors.InputError` for fewer than 2 parts, parts out of order
    or of different sweeps, :class:`~cdjax.errors.FileFormatError` for a part that is
    not a sweep file.
    """
    n = len(parts)
    if n < 2:
        raise InputError(f"merging needs at least 2 part files, got {n}.")
    configs, texts, results_, walls = [], [], [], []
    for p, part in enumerate(parts):
        stored = io.read_sweep_results(part, GRID_FIELDS, "`cdjax merge`")
        config = io.config_from_text(stored.config_text, SweepConfig, part)
        expected = np.arange(p, config.n_scenes, n)
        if not np.array_equal(stored.indices, expected):
            raise InputError(
                f"{part} holds scenes {stored.indices.tolist()[:4]}…, not part {p} of {n} "
                f"(scenes {expected.tolist()[:4]}…): give the parts in order 0 … {n - 1}."
            )
        configs.append(config)
        texts.append(stored.config_text)
        results_.append(stored.arrays)
        walls.append(stored.wall_time)
    if any(c != configs[0] for c in configs):  # values, not text: comments may differ
        raise InputError("the part files hold different configs: they are not parts of one sweep.")
    res = merge(results_, n)
    names = [Path(q).name for q in parts]
    io.write_merged_sweep(path, configs[0], texts[0], res, sum(walls), names, {"parts_wall_time_s": walls})
    return res
