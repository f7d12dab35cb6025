"""Sweep files (``cdjax sweep``): writing one, a split sweep's merged file and a
results-only copy; reading the results, the checkpoint, the grid and result fields that
a report analyses (:class:`SweepData`, :func:`read_sweep`, several part files of one
sweep together) and the scenes' time series (:func:`read_sweep_series`).

The layout is in :func:`write_sweep`.
"""

from __future__ import annotations

import dataclasses
import functools
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import h5py
import numpy as np

from cdjax.errors import FileFormatError, InputError
from cdjax.io.checkpoint import (
    Checkpoint,
    read_batch_checkpoint,
    read_state,
    write_batch_checkpoint,
    write_series,
)
from cdjax.io.common import (
    SWEEP_FORMAT,
    atomic_h5,
    decoded,
    open_file,
    plain_attrs,
    require,
    stored_config,
    write_header,
)
from cdjax.tolerances import SAME_VALUE

if TYPE_CHECKING:  # annotations only: io imports no run module
    from cdjax.driver import RunProgress
    from cdjax.model import State

#: The axes of a version-1 sweep file.
SWEEP_V1_AXES = ("mu_t", "mu_n")


def part_path(path: str | Path, process: int, n_processes: int) -> str:
    """The file part ``process`` of a sweep split over ``n_processes`` writes: ``path``
    itself for one process, else ``STEM.partPofN.SUFFIX`` beside it."""
    if n_processes == 1:
        return str(path)
    p = Path(path)
    return str(p.with_name(f"{p.stem}.part{process}of{n_processes}{p.suffix}"))


def write_sweep(
    path: str | Path,
    config: Any,
    config_text: str,
    states: State,
    progress: RunProgress,
    initial: list[np.ndarray],
    results: dict[str, np.ndarray],
    labels: Sequence[Any],
) -> None:
    """Write a sweep file (results so far, series, checkpoint); atomic.

    ``config``: the :class:`cdjax.sweep.SweepConfig`; ``states``: the stacked states of
    the scenes ``progress`` holds; ``initial``: their deposits (N, 3) [R]; ``results``:
    the result arrays (axes …, n_seeds); ``labels``: the :class:`cdjax.sweep.ScenePoint`
    (gridded values and seed) of every scene of the sweep.  :func:`cdjax.sweep.save`
    computes them.

    Layout (public; see README), format "cdjax.sweep/2": attributes as a compaction file
    plus ``wall_time_s``, ``n_scenes`` and ``axes`` (one string per grid axis, in order:
    its parameters joined by commas, e.g. ``["mu", "mu_t,mu_n"]``); one dataset per
    gridded parameter, named after it, holding its values along its axis (e.g. ``mu``
    (n_mu), ``mu_t`` and ``mu_n`` (n_pairs)); ``seeds`` (n_seeds); and, of shape
    (axis lengths …, n_seeds), ``porosity``, ``sigma_zz``, ``sigma_zz_plus``,
    ``sigma_zz_minus`` (units of the scene's p), ``blocked``, ``finished``, ``steps``,
    ``sim_time`` (τ), ``initial_porosity``, ``coordination``, ``piston_height`` (R);
    ``series/scene_BBB/`` per scene (attributes: its gridded values and ``seed``);
    ``initial/positions`` (B, N, 3); ``checkpoint/`` (the stacked state's arrays,
    ``indices`` (B,), ``steps``, ``blocked``, ``finished`` (B,), attribute ``wall_time``,
    ``scene_BBB/`` each scene's rest monitor).  The Fig. 5 grid (axes ``mu_t``, ``mu_n``)
    has the layout of format "cdjax.sweep" (version 1) plus ``axes``.  Values of
    unfinished scenes are those of their current state.
    """
    if progress.finished:
        status = "finished"
    else:
        status = "interrupted" if any(p.steps for p in progress.scenes) else "running"
    with atomic_h5(path) as f:
        _write_sweep_results(f, config, config_text, status, results, progress.wall_time)
        f.attrs["scenes_held"] = len(progress.indices)
        f.create_dataset("initial/positions", data=np.stack(initial))
        series = f.create_group("series")
        for b, p in zip(progress.indices, progress.scenes, strict=True):
            g = series.create_group(f"scene_{b:03d}")
            g.attrs.update({**labels[b].values, "seed": labels[b].seed})
            if p.verdict is not None:
                g.attrs["stop_reason"] = p.verdict.summary(config.rest)
            write_series(g, p.series)
        write_batch_checkpoint(f.create_group("checkpoint"), states, progress)


def _write_sweep_results(
    f: h5py.File,
    config: Any,
    config_text: str,
    status: str,
    res: dict[str, np.ndarray],
    wall_time: float,
) -> None:
    write_header(f, config, config_text, status, SWEEP_FORMAT)
    f.attrs["wall_time_s"] = wall_time
    f.attrs["n_scenes"] = config.n_scenes
    f.attrs["all_blocked"] = bool(np.all(res["blocked"]))
    axes = config.sweep.axes
    f.attrs["axes"] = [a.label for a in axes]
    for axis in axes:
        for name, values in zip(axis.names, axis.values, strict=True):
            f.create_dataset(name, data=np.asarray(values))
    f.create_dataset("seeds", data=config.scene.seed + np.arange(config.sweep.seeds))
    for k, v in res.items():
        f.create_dataset(k, data=v)


def write_merged_sweep(
    path: str | Path,
    config: Any,
    config_text: str,
    res: dict[str, np.ndarray],
    wall_time: float,
    parts: list[str],
    attrs: dict[str, Any] | None = None,
) -> None:
    """The combined result file of a sweep split over processes (results only; the
    series and checkpoints stay in the part files named in attribute ``parts``);
    ``wall_time`` in s; ``attrs``: further file attributes.  Atomic."""
    status = "finished" if bool(np.all(res["finished"])) else "interrupted"
    with atomic_h5(path) as f:
        _write_sweep_results(f, config, config_text, status, res, wall_time)
        f.attrs["parts"] = parts
        f.attrs.update(attrs or {})


@dataclasses.dataclass
class SweepResults:
    """The results of a sweep file (or of one part of a split sweep): the effective
    config's TOML text, the scenes the file holds, the result arrays (axes …, n_seeds)
    by name, and ``wall_time_s`` [s]."""

    config_text: str
    indices: np.ndarray
    arrays: dict[str, np.ndarray]
    wall_time: float


def sweep_axes(f: h5py.File) -> list[tuple[str, ...]]:
    """The grid axes of the open sweep file ``f``, each as its parameters' names (a
    version-1 file: ``mu_t``, ``mu_n``)."""
    if "axes" not in f.attrs:
        return [(n,) for n in SWEEP_V1_AXES]
    return [tuple(decoded(a).split(",")) for a in f.attrs["axes"]]


def read_sweep_results(path: str | Path, fields: Sequence[str], reader: str | None = None) -> SweepResults:
    """The result arrays ``fields`` of the sweep file ``path`` and the scenes it holds
    (``checkpoint/indices``; a results-only copy keeps them).  :func:`open_file`'s
    errors, and :class:`~cdjax.errors.FileFormatError` if a field is missing."""
    with open_file(path, "sweep", reader) as f:
        indices = np.asarray(require(f, "checkpoint/indices", "sweep"))
        arrays = {k: np.asarray(require(f, k, "sweep")) for k in fields}
        wall = float(f.attrs.get("wall_time_s", np.nan))
        return SweepResults(stored_config(f, "sweep"), indices, arrays, wall)


def read_sweep_checkpoint(path: str | Path, reader: str | None = None) -> Checkpoint:
    """The ``checkpoint/`` of the sweep file ``path`` (every scene it holds).

    :func:`open_file`'s errors, and :class:`~cdjax.errors.FileFormatError` if the file is a
    results-only copy (:func:`results_only`) or incomplete.  :func:`cdjax.study.resume`
    rebuilds the sweep from it."""
    with open_file(path, "sweep", reader) as f:
        if f.attrs.get("results_only", False):
            raise FileFormatError(
                f"{path} is a results-only copy (`cdjax slim`, no checkpoint): it cannot be resumed."
            )
        text = stored_config(f, "sweep")
        initial = np.asarray(require(f, "initial/positions", "sweep"))
        g = require(f, "checkpoint", "sweep")
        scenes, indices = read_batch_checkpoint(g, f["series"])
        return Checkpoint(text, initial, read_state(g), scenes, indices, float(g.attrs["wall_time"]))


def results_only(src: str | Path, dst: str | Path) -> None:
    """Write a copy of the sweep file ``src`` without its checkpoint state and deposits:
    the result arrays, the series (gzip) and the scene indices, enough for ``cdjax merge``
    and ``cdjax report`` (a few MB instead of ~15 MB for 36 paper scenes), not for a
    resume.  Atomic.  :func:`open_file`'s errors for ``src``; ``dst`` as
    :func:`atomic_h5`."""
    with open_file(src, "sweep", "`cdjax slim`") as f:
        indices = require(f, "checkpoint/indices", "sweep")[()]
        with atomic_h5(dst) as g:
            g.attrs.update(dict(f.attrs))
            g.attrs["results_only"] = True
            for name, item in f.items():
                if isinstance(item, h5py.Dataset):
                    g.create_dataset(name, data=item[()])
            if "series" in f:
                for scene, group in f["series"].items():
                    out = g.create_group(f"series/{scene}")
                    out.attrs.update(dict(group.attrs))
                    for k, v in group.items():
                        out.create_dataset(k, data=v[()], compression="gzip", shuffle=True)
            g.create_dataset("checkpoint/indices", data=indices)


@dataclasses.dataclass(frozen=True)
class SweepData:
    """The arrays of a sweep file: its grid ``axes`` (each a tuple of parameter names),
    each gridded parameter's ``values`` along its axis, the result ``fields`` of shape
    (axis lengths …, n_seeds) and the file's attributes."""

    axes: tuple[tuple[str, ...], ...]
    values: dict[str, np.ndarray]
    fields: dict[str, np.ndarray]
    attrs: dict[str, Any]

    @property
    def parameters(self) -> tuple[str, ...]:
        return tuple(n for a in self.axes for n in a)

    @property
    def n_seeds(self) -> int:
        return int(self.fields["porosity"].shape[-1])

    def grid(self) -> list[tuple[tuple[int, ...], dict[str, float]]]:
        """(index, parameter values) of every grid point, in C order."""
        shape = self.fields["porosity"].shape[:-1]
        return [
            (idx, {n: float(self.values[n][i]) for axis, i in zip(self.axes, idx, strict=True) for n in axis})
            for idx in np.ndindex(*shape)
        ]

    def index(self, **where: float) -> tuple[int, ...] | None:
        """Grid index of the one point at which every named parameter has the given value
        (a parameter off the grid: its value in the stored config must match), or None if
        the grid has no such point or several (an axis the names do not fix has more than
        one point)."""
        off = {k: v for k, v in where.items() if k not in self.parameters}
        fixed = self.off_grid
        if any(k not in fixed or not np.isclose(fixed[k], v, **SAME_VALUE) for k, v in off.items()):
            return None
        idx = []
        for axis in self.axes:
            hits = np.ones(len(self.values[axis[0]]), bool)
            for n in axis:
                if n in where:
                    hits &= np.isclose(self.values[n], where[n], **SAME_VALUE)
            if np.sum(hits) != 1:
                return None
            idx.append(int(np.flatnonzero(hits)[0]))
        return tuple(idx)

    @functools.cached_property
    def off_grid(self) -> dict[str, float]:
        """The numeric [law], [piston] and [solver] values of the stored config (the
        values of parameters that are not on the grid)."""
        config = tomllib.loads(str(self.attrs.get("config", "")))
        return {
            k: float(v)
            for section in ("law", "piston", "solver")
            for k, v in config.get(section, {}).items()
            if isinstance(v, int | float) and not isinstance(v, bool)
        }

    def at(self, name: str, **where: float) -> np.ndarray | None:
        """Per-seed values of field ``name`` at the point :meth:`index` finds."""
        idx = self.index(**where)
        return None if idx is None else self.fields[name][idx]


def _read_one(path: str | Path, reader: str | None) -> SweepData:
    """One sweep file's grid, result fields (every seed it has room for) and attributes."""
    with open_file(path, "sweep", reader) as f:
        axes = tuple(sweep_axes(f))
        values = {n: np.asarray(require(f, n, "sweep")) for a in axes for n in a}
        shape = require(f, "porosity", "sweep").shape
        if shape[:-1] != tuple(len(values[a[0]]) for a in axes):
            raise FileFormatError(
                f"{path}: its porosity has shape {shape}, not (axis lengths …, seeds) of its axes "
                f"{[','.join(a) for a in axes]}: not a complete cdjax sweep file."
            )
        grid = {*values, "seeds"}
        names = [k for k in f if isinstance(f[k], h5py.Dataset) and f[k].shape == shape and k not in grid]
        return SweepData(
            axes=axes,
            values=values,
            fields={k: np.asarray(f[k]) for k in names},
            attrs=plain_attrs(f),
        )


def read_sweep(*paths: str | Path, reader: str | None = None) -> SweepData:
    """The seeds of a sweep that are held at every grid point.

    One file (a whole sweep, or one part of a split sweep: its seeds), or several part
    files of one sweep (same config; e.g. the parts finished so far): each seed is taken
    from the file that holds it at every grid point.  ``wall_time_s`` is then the sum of
    the files' and attribute ``files`` names them.

    Raises :class:`~cdjax.errors.FileFormatError` if a path is not a sweep file
    (:func:`open_file`, naming ``reader``), :class:`~cdjax.errors.InputError` if the files are not
    parts of one sweep, hold a seed twice, or no seed at every grid point.
    """
    if not paths:
        raise InputError("read_sweep needs at least one sweep file.")
    parts = [_read_one(p, reader) for p in paths]
    first = parts[0]
    if len(parts) > 1:
        # the stored effective configs, compared as values (the TOML the files were given
        # with, comments included, may differ)
        config = tomllib.loads(str(first.attrs["config"]))
        for path, d in zip(paths[1:], parts[1:], strict=True):
            if tomllib.loads(str(d.attrs["config"])) != config:
                raise InputError(f"{path} holds another config than {paths[0]}: not parts of one sweep.")
    for path, d in zip(paths, parts, strict=True):
        if "steps" not in d.fields:
            raise FileFormatError(f"{path} has no 'steps': not a complete cdjax sweep file.")
    # a part of a split sweep holds only some seeds (the others: steps −1)
    held = [np.all(d.fields["steps"] >= 0, axis=tuple(range(len(d.axes)))) for d in parts]
    if any(np.any(a & b) for k, a in enumerate(held) for b in held[k + 1 :]):
        raise InputError(f"the files {[str(p) for p in paths]} hold the same seed twice.")
    owner = np.full(held[0].shape, -1)
    for k, h in enumerate(held):
        owner[h] = k
    keep = np.flatnonzero(owner >= 0)
    if not len(keep):
        names = ", ".join(map(str, paths))
        raise InputError(f"{names}: no seed is held at every grid point: nothing to report.")
    fields = {
        name: np.stack([parts[owner[s]].fields[name][..., s] for s in keep], axis=-1) for name in first.fields
    }
    attrs = dict(first.attrs)
    if len(parts) > 1:
        attrs["wall_time_s"] = float(sum(float(d.attrs.get("wall_time_s", np.nan)) for d in parts))
        attrs["files"] = [Path(p).name for p in paths]
    return SweepData(axes=first.axes, values=first.values, fields=fields, attrs=attrs)


@dataclasses.dataclass(frozen=True)
class SceneSeries:
    """One scene's time series in a sweep file (``series/scene_BBB``): ``attrs`` (its
    gridded values, ``seed``, ``stop_reason``) and ``arrays`` by name (``time`` [τ],
    ``porosity``, ``piston_height`` [R], ``max_overlap`` [R], ``n_contacts`` …)."""

    attrs: dict[str, Any]
    arrays: dict[str, np.ndarray]


@dataclasses.dataclass(frozen=True)
class SweepSeries:
    """The time series of the scenes a sweep file holds.

    ``shape``: the file's grid of scenes (axis lengths …, n_seeds) — scene B is its B-th
    point in C order, whether or not the file holds it (a part of a split sweep holds some
    seeds); ``scenes``: scene number → its series, in the file's order; ``attrs``: the
    file's attributes (``wall_time_s`` [s], ``config`` …)."""

    shape: tuple[int, ...]
    scenes: dict[int, SceneSeries]
    attrs: dict[str, Any]


def read_sweep_series(
    path: str | Path, names: Sequence[str] | None = None, reader: str | None = None
) -> SweepSeries:
    """The time series ``names`` (default: all) of every scene the sweep file ``path``
    holds (:func:`open_file`'s errors; :class:`~cdjax.errors.FileFormatError` if it has no
    ``porosity`` or no ``series/``, e.g. the merged file of a split sweep: its parts hold
    the series)."""
    with open_file(path, "sweep", reader) as f:
        shape = tuple(require(f, "porosity", "sweep").shape)
        scenes = {}
        for name, g in require(f, "series", "sweep").items():
            keys = g.keys() if names is None else names
            scenes[int(name.removeprefix("scene_"))] = SceneSeries(
                attrs=plain_attrs(g), arrays={k: np.asarray(g[k]) for k in keys}
            )
        return SweepSeries(shape, scenes, plain_attrs(f))
