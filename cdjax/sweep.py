"""Porosity sweeps over a grid of law and load parameters as one batched program.

Every grid point × deposit seed is a scene of the paper's compaction
(:mod:`cdjax.compaction`); all of them advance together in one compiled, sharded chunk
(:mod:`cdjax.batch`).  Each scene has its own rest monitor; a scene that is blocked (or
reached ``rest.max_time``) is frozen while the others go on.  The batch ends when every
scene is finished.

The grid (``[sweep]``, :class:`GridConfig`) is a product of *axes*.  Each parameter of
:data:`GRID_PARAMETERS` that ``[sweep]`` lists is an axis; parameters named together in
``sweep.zip`` share one axis (their k-th values form its k-th point, e.g. the six
(μ_t, μ_n) pairs of a study).  Axes come in the order of :data:`GRID_PARAMETERS` (a zipped
axis at its first member's place), then the seeds.  The paper's Fig. 5 is the grid
``mu_t × mu_n``.  A parameter that is not on the grid takes its value from its own
section (``[law]``, ``[piston]``, ``[solver]``).

Scenes are ordered in C order over (axis 0, axis 1, …, seed): :func:`points` lists
them, each with its parameter values and the deposit seed ``scene.seed + s``.  Any scene
can be re-run alone with ``cdjax compact`` on :func:`scene_config` (same deposit, same
law; the constraint rows of a batch are those the whole grid needs, so a lone run with
fewer rows agrees to round-off per step, not bitwise over a chaotic run).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from cdjax import batch, buffers, driver, io
from cdjax.compaction import (
    CompactionConfig,
    PistonConfig,
    build,
    check_consistency,
    deposit,
    measurements,
)
from cdjax.driver import Progress, RunProgress
from cdjax.errors import InputError
from cdjax.geometry import deposit_porosity
from cdjax.model import Model, State
from cdjax.params import (
    ANY_LENGTH,
    LAW_PARAMETERS,
    SEEDS,
    ContactLaw,
    Param,
    Rows,
    SolverOptions,
    params_of,
    replace_exclusive,
)
from cdjax.tolerances import SAME_VALUE

#: The parameters a sweep can grid over, in axis order: name → the config section
#: (a field of :class:`cdjax.compaction.CompactionConfig`) that holds it.  All are array
#: leaves of the model, so scenes that differ in them share one compiled program.
GRID_PARAMETERS: dict[str, str] = {
    **{name: "law" for name in LAW_PARAMETERS},
    "pressure": "piston",
    "mass": "piston",
    "mass_per_area": "piston",
    "ramp_time": "piston",
    "max_speed": "piston",
    "dt": "solver",
}

_SECTIONS: dict[str, type] = {"law": ContactLaw, "piston": PistonConfig, "solver": SolverOptions}


def grid_parameter(name: str) -> Param:
    """The declaration of grid parameter ``name`` in its section (unit, valid interval)."""
    return dict(params_of(_SECTIONS[GRID_PARAMETERS[name]]))[name]


def _axis_field(name: str) -> object:
    """The ``[sweep]`` field of grid parameter ``name``: its own declaration as a list."""
    param = grid_parameter(name)
    doc = f"grid values of {GRID_PARAMETERS[name]}.{name} ({param.doc}); absent or []: not on the grid"
    return param.listing((), doc, empty=True).field()


@dataclasses.dataclass(frozen=True)
class Axis:
    """One axis of a grid: the parameters ``names`` and, per name, its values along the axis
    (all of the same length: point k sets ``names[i]`` to ``values[i][k]``)."""

    names: tuple[str, ...]
    values: tuple[tuple[float, ...], ...]

    def __len__(self) -> int:
        return len(self.values[0])

    @property
    def label(self) -> str:
        """The axis's name: its parameters joined by commas (``"mu_t,mu_n"``)."""
        return ",".join(self.names)

    def point(self, k: int) -> dict[str, float]:
        """The parameter values of the axis's k-th point."""
        return {n: v[k] for n, v in zip(self.names, self.values, strict=True)}


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """The ``[sweep]`` table: the grid's axes (one list per gridded parameter, see the
    module docstring), which of them share an axis, and the deposits per point."""

    mu: tuple[float, ...] = _axis_field("mu")
    mu_t: tuple[float, ...] = _axis_field("mu_t")
    mu_n: tuple[float, ...] = _axis_field("mu_n")
    f_coh: tuple[float, ...] = _axis_field("f_coh")
    d_coh: tuple[float, ...] = _axis_field("d_coh")
    pressure: tuple[float, ...] = _axis_field("pressure")
    mass: tuple[float, ...] = _axis_field("mass")
    mass_per_area: tuple[float, ...] = _axis_field("mass_per_area")
    ramp_time: tuple[float, ...] = _axis_field("ramp_time")
    max_speed: tuple[float, ...] = _axis_field("max_speed")
    dt: tuple[float, ...] = _axis_field("dt")
    zip: tuple[str, ...] = Param(
        (),
        "-",
        "groups of listed parameters that share one axis, each as comma-separated names, "
        'e.g. ["mu_t,mu_n"] (their lists must have equal lengths)',
        kind=str,
        length=ANY_LENGTH,
        empty=True,
    ).field()
    seeds: int = SEEDS.field()

    def validate(self, prefix: str) -> None:
        where = f"{prefix}." if prefix else ""
        listed = [n for n in GRID_PARAMETERS if getattr(self, n)]
        grouped: dict[str, int] = {}
        for g, group in enumerate(self.zip):
            names = [n.strip() for n in group.split(",")]
            for n in names:
                if n not in GRID_PARAMETERS:
                    raise InputError(
                        f"{where}zip[{g}] names {n!r}, not a grid parameter (choose from "
                        f"{', '.join(GRID_PARAMETERS)})."
                    )
                if n not in listed:
                    raise InputError(f"{where}zip[{g}] names {n!r}, which [sweep] does not list.")
                if names.count(n) > 1:
                    raise InputError(f"{where}zip[{g}] = {group!r} names {n!r} twice.")
                if n in grouped:
                    raise InputError(f"{where}zip names {n!r} in two groups.")
                grouped[n] = g
            if len(names) < 2:
                raise InputError(
                    f"{where}zip[{g}] = {group!r} names one parameter: a group needs two or more."
                )
            lengths = {n: len(getattr(self, n)) for n in names}
            if len(set(lengths.values())) > 1:
                raise InputError(f"{where}zip[{g}]: the zipped lists differ in length {lengths}.")
        for axis in self.axes:
            pts = np.array(axis.values).T  # (points, names)
            same = np.all(np.isclose(pts[:, None], pts[None], **SAME_VALUE), axis=-1)
            if np.sum(same) > len(pts):
                listed_ = [tuple(p) for p in pts.tolist()]
                raise InputError(f"{where}{axis.label} lists a grid point twice: {listed_}.")

    @property
    def axes(self) -> tuple[Axis, ...]:
        """The grid's axes, in :data:`GRID_PARAMETERS` order (a zipped group at its first
        member's place)."""
        groups = [tuple(n.strip() for n in g.split(",")) for g in self.zip]
        out, seen = [], set()
        for name in GRID_PARAMETERS:
            if not getattr(self, name) or name in seen:
                continue
            names = next((g for g in groups if name in g), (name,))
            names = tuple(n for n in GRID_PARAMETERS if n in names)
            seen.update(names)
            out.append(Axis(names, tuple(tuple(getattr(self, n)) for n in names)))
        return tuple(out)

    @property
    def parameters(self) -> tuple[str, ...]:
        """Every gridded parameter, in axis order."""
        return tuple(n for a in self.axes for n in a.names)


@dataclasses.dataclass(frozen=True)
class SweepConfig(CompactionConfig):
    """A compaction config plus the grid (``[sweep]``): the gridded parameters' values in
    ``[law]``, ``[piston]``, ``[solver]`` are replaced point by point."""

    sweep: GridConfig = GridConfig()

    def validate(self, prefix: str) -> None:
        """The cross-section checks (:func:`cdjax.compaction.check_consistency`) at every
        grid point (the sections' own values of a gridded parameter are not used)."""
        for values in grid_points(self):
            try:
                check_consistency(scene_config(self, values, self.scene.seed))
            except InputError as err:
                where = ", ".join(f"sweep.{k} = {v:g}" for k, v in values.items())
                raise InputError(f"at the grid point {where}: {err}") from None

    @property
    def shape(self) -> tuple[int, ...]:
        """(length of each axis …, n_seeds)."""
        return (*(len(a) for a in self.sweep.axes), self.sweep.seeds)

    @property
    def n_scenes(self) -> int:
        return math.prod(self.shape)


@dataclasses.dataclass(frozen=True)
class ScenePoint:
    """One scene of a sweep: the gridded parameters' ``values`` and the deposit ``seed``."""

    values: Mapping[str, float]
    seed: int

    def describe(self, seed: bool = True) -> str:
        """ "mu 0.3, mu_t 1, seed 4" (``seed``: with the deposit seed)."""
        parts = [f"{k} {v:g}" for k, v in self.values.items()]
        return ", ".join(parts + [f"seed {self.seed}"] * seed)


def grid_points(config: SweepConfig) -> list[dict[str, float]]:
    """The parameter values of every grid point, in C order over the axes."""
    axes = config.sweep.axes
    return [
        {k: v for a, i in zip(axes, idx, strict=True) for k, v in a.point(i).items()}
        for idx in itertools.product(*(range(len(a)) for a in axes))
    ]


def points(config: SweepConfig) -> list[ScenePoint]:
    """Every scene, in batch order (see module docstring)."""
    seeds = [config.scene.seed + s for s in range(config.sweep.seeds)]
    return [ScenePoint(values, seed) for values in grid_points(config) for seed in seeds]


def scene_config(config: CompactionConfig, values: Mapping[str, float], seed: int) -> CompactionConfig:
    """The single compaction of the sweep's scene with gridded parameters ``values``
    (names of :data:`GRID_PARAMETERS`; others keep the sweep's) and deposit ``seed``
    (any compaction config: a fit's load points are made the same way)."""
    fields = {f.name: getattr(config, f.name) for f in dataclasses.fields(CompactionConfig)}
    for section in _SECTIONS:
        changes = {k: v for k, v in values.items() if GRID_PARAMETERS.get(k) == section}
        fields[section] = replace_exclusive(fields[section], **changes)
    unknown = set(values) - set(GRID_PARAMETERS)
    if unknown:
        raise InputError(f"{sorted(unknown)} are not grid parameters: choose from {list(GRID_PARAMETERS)}.")
    fields["scene"] = dataclasses.replace(config.scene, seed=seed)
    return CompactionConfig(**fields)


def scene_configs(config: SweepConfig) -> list[CompactionConfig]:
    """The compaction of every scene, in batch order."""
    return [scene_config(config, p.values, p.seed) for p in points(config)]


def rows_of(config: SweepConfig) -> Rows:
    """The constraint rows the whole grid needs (shared by every scene of the batch)."""
    return Rows.union(Rows.needed_by(scene_config(config, values, 0).law) for values in grid_points(config))


def deposits(config: SweepConfig) -> dict[int, np.ndarray]:
    """The ballistic deposit of every seed (float64), computed once per seed (no grid
    parameter changes the deposit)."""
    seeds = sorted({p.seed for p in points(config)})
    return {s: deposit(scene_config(config, {}, s)) for s in seeds}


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
    positions = [initial[p.seed] for p in chosen]
    configs = [scene_config(config, p.values, p.seed) for p in chosen]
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


#: Advance a sweep's (or any) stacked batch until every scene is blocked or at
#: ``rest.max_time``: :func:`cdjax.driver.run`, with the sweep's config (or any compaction
#: config whose ``output`` and ``rest`` the batch shares).
run = driver.run


#: Result arrays of a sweep, each of shape :attr:`SweepConfig.shape` (axes …, seeds);
#: stresses in units of each scene's p.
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
    """Results as arrays of shape :attr:`SweepConfig.shape` (axes …, seeds).

    Scenes the progress does not hold (another process's) are NaN, ``blocked`` and
    ``finished`` false, ``steps`` −1; :func:`merge` combines the parts.
    """
    every = scene_configs(config)
    per_scene = [
        measurements(batch.take(models, k), batch.take(states, k), every[b].piston.pressure, p)
        for k, (b, p) in enumerate(zip(progress.indices, progress.scenes, strict=True))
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


#: Every result array of a sweep file, shape :attr:`SweepConfig.shape` (public names).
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
    checkpoint that :func:`cdjax.study.resume` continues.  Returns the results (arrays of shape
    :attr:`SweepConfig.shape`, stresses in units of each scene's p).  Raises
    :class:`~cdjax.errors.InputError` if ``path``'s folder does not exist."""
    res = results(config, models, states, progress, initial)
    io.write_sweep(path, config, config_text, states, progress, initial, res, points(config))
    return res


def read_config(path: str | Path, reader: str | None = None) -> tuple[SweepConfig, str]:
    """The config stored in the sweep file ``path`` and its TOML text
    (:func:`cdjax.io.open_file`'s errors, naming ``reader``)."""
    return io.read_config(path, "sweep", SweepConfig, reader)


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
