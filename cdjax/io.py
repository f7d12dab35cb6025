"""HDF5 files of cdjax runs: their layouts, reading and writing them (atomic writes).

This module only serialises: file formats, HDF5 groups, attributes and datasets, state
arrays ↔ file.  It computes nothing and builds nothing: the run modules compute what is
written (:func:`cdjax.compaction.save`, :func:`cdjax.sweep.save`, :func:`cdjax.fit.save`)
and rebuild a run from what is read (:func:`cdjax.compaction.resume`,
:func:`cdjax.sweep.resume`).  It imports only :mod:`cdjax.config` (TOML text ↔ config
dataclass) and :mod:`cdjax.errors`.

Every reader opens its file with :func:`open_file`, which raises
:class:`~cdjax.errors.FileFormatError` (an :class:`~cdjax.errors.InputError`) naming the
file, what it is and what was expected when the file is missing, is a folder, is not
HDF5, or is not a cdjax file of the kind wanted (``format`` attribute, see
:data:`KINDS`).

Layout of a compaction file (the names are part of the public interface; see README):

* file attributes: ``format`` ("cdjax.compaction"), ``cdjax_version``, ``jax_version``,
  ``config`` (the effective config as TOML text), ``config_source`` (the file given, with
  ``--set`` overrides noted), ``status`` ("running", "interrupted", "blocked",
  "not blocked"), ``blocked`` (bool), ``device``, ``dtype``;
* ``config/``: attributes ``section.key`` → value;
* ``initial/positions`` (N, 3);
* ``final/positions``, ``final/velocities``, ``final/angular_velocities`` (N, 3), with
  attributes ``piston_height``, ``piston_velocity``, ``time``, ``step``;
* ``final/contacts/``: ``i``, ``j`` (C,) bodies (j = N floor, N + 1 piston), ``normal``
  (C, 3), ``gap``, ``normal_force`` (C,), ``force`` (C, 3, on body j), ``torsion`` (C,),
  ``rolling`` (C, 3), ``branch`` (C, 3);
* ``series/``: ``time``, ``piston_height``, ``piston_velocity``, ``porosity``, ``kinetic_energy``,
  ``n_contacts``, ``residual_max``, ``max_overlap``;
* ``results/``: attributes ``porosity``, ``sigma_zz``, ``sigma_zz_plus``,
  ``sigma_zz_minus`` (units of p), ``coordination``, contact counts and threshold
  fractions, ``blocked``, ``sim_time``, ``steps``, ``wall_time_s``; datasets ``sigma``,
  ``sigma_plus``, ``sigma_minus`` (3, 3), in units of p;
* ``checkpoint/``: what a resume needs (:func:`read_run_checkpoint`): the state's arrays
  (``position`` … ``step``, ``contacts/``; attribute ``neighbor_capacity``), attributes
  ``steps``, ``wall_time``, ``blocked``, ``finished``, the rest monitor's memory
  (``monitor/``) and last verdict (``verdict`` attributes), ``series/``.

The layouts of sweep and fit files are in :func:`write_sweep` and :func:`write_fit`.

Every write goes to ``FILE.tmp`` first and is then renamed over ``FILE``: a crash or a
Ctrl-C never leaves a half-written file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import tomllib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import h5py
import numpy as np

from cdjax import __version__
from cdjax import config as cfgmod
from cdjax.errors import FileFormatError, InputError

if TYPE_CHECKING:  # annotations only: io imports no run module
    from cdjax.driver import Progress, RunProgress, Series
    from cdjax.model import State

C = TypeVar("C")

#: The kinds of cdjax file: their ``format`` attribute and the command that writes them.
KINDS: dict[str, tuple[str, str]] = {
    "compaction": ("cdjax.compaction", "cdjax compact"),
    "sweep": ("cdjax.sweep/2", "cdjax sweep"),
    "fit": ("cdjax.fit", "cdjax fit"),
    "batch": ("cdjax.batch", "a study script (cdjax.io.write_batch)"),
}
FORMAT = KINDS["compaction"][0]
SWEEP_FORMAT = KINDS["sweep"][0]
FIT_FORMAT = KINDS["fit"][0]
BATCH_FORMAT = KINDS["batch"][0]

#: Earlier formats of a kind that this cdjax still reads.  "cdjax.sweep" (version 1):
#: the (μ_t, μ_n) grid only, no ``axes`` attribute (its axes are ``mu_t``, ``mu_n``).
OLDER_FORMATS: dict[str, tuple[str, ...]] = {"sweep": ("cdjax.sweep",)}

#: The axes of a version-1 sweep file.
SWEEP_V1_AXES = ("mu_t", "mu_n")


# --- opening, checking, writing -------------------------------------------------------


def _wanted(kind: str, reader: str | None) -> str:
    writer = KINDS[kind][1]
    if reader:
        return f"{reader} reads {kind} files (written by `{writer}`)"
    return f"expected a cdjax {kind} file (written by `{writer}`)"


def _text(value: Any) -> Any:
    return value.decode(errors="replace") if isinstance(value, bytes) else value


@contextlib.contextmanager
def open_file(path: str | Path, kind: str, reader: str | None = None) -> Iterator[h5py.File]:
    """Open the cdjax file ``path`` of kind ``kind`` (a key of :data:`KINDS`) for reading.

    ``reader``: who reads it, for the messages (e.g. "`cdjax report`").  Raises
    :class:`~cdjax.errors.FileFormatError` naming ``path``, what it is and what was
    expected if it is missing, a folder, unreadable, not HDF5, or not a cdjax ``kind``
    file (another kind, or a ``format`` this cdjax does not know).
    """
    fmt = KINDS[kind][0]
    wanted = _wanted(kind, reader)
    p = Path(path)
    if not p.exists():
        raise FileFormatError(f"{path} does not exist: {wanted}.")
    if p.is_dir():
        raise FileFormatError(f"{path} is a folder, not a file: {wanted}.")
    try:
        f = h5py.File(p, "r")
    except OSError as err:
        if not os.access(p, os.R_OK):
            raise FileFormatError(f"{path} cannot be read (permission denied).") from None
        if not h5py.is_hdf5(p):
            raise FileFormatError(f"{path} is not an HDF5 file: {wanted}.") from None
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise FileFormatError(
            f"{path} cannot be opened ({reason}): is another process writing it, or was it cut short?"
        ) from None
    with f:
        found = _text(f.attrs.get("format"))
        if found != fmt and found not in OLDER_FORMATS.get(kind, ()):
            other = [k for k, (form, _) in KINDS.items() if found in (form, *OLDER_FORMATS.get(k, ()))]
            if other:
                what = f"is a cdjax {other[0]} file, not a {kind} file"
            elif found is None:
                what = "is an HDF5 file but not a cdjax file (no 'format' attribute)"
            else:
                what = f"has format {found!r}, which cdjax {__version__} does not read"
            raise FileFormatError(f"{path} {what}: {wanted}.")
        yield f


def require(f: h5py.File, name: str, kind: str) -> Any:
    """``f[name]`` of the cdjax ``kind`` file ``f``, or
    :class:`~cdjax.errors.FileFormatError` naming the file if it lacks it."""
    if name not in f:
        raise FileFormatError(
            f"{f.filename} has no '{name}': not a complete cdjax {kind} file (cut short, or "
            "written by another cdjax)."
        )
    return f[name]


def _stored_config(f: h5py.File, kind: str) -> str:
    """The effective config (TOML text) a cdjax file holds in attribute ``config``."""
    if "config" not in f.attrs:
        raise FileFormatError(
            f"{f.filename} has no 'config' attribute: not a complete cdjax {kind} file (cut short, or "
            "written by another program)."
        )
    return str(_text(f.attrs["config"]))


def check_writable(path: str | Path) -> None:
    """Raise :class:`~cdjax.errors.InputError` unless a file can be written at ``path``:
    its folder exists and is writable, and ``path`` is not a folder.  (Cheap: call it
    before a run starts, not after.)"""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{path} is a folder: give a file name for the output, e.g. {p / 'out.h5'}.")
    parent = p.parent
    if not parent.is_dir():
        raise InputError(f"{path}: the folder {parent} does not exist (create it, or write elsewhere).")
    if not os.access(parent, os.W_OK):
        raise InputError(f"{path}: the folder {parent} is not writable.")


@contextlib.contextmanager
def atomic_h5(path: str | Path) -> Iterator[h5py.File]:
    """Open ``path.tmp`` for writing; on success rename it over ``path``.

    A failure (an exception in the ``with`` body, a crash) leaves ``path`` as it was and
    no ``path.tmp``.  Raises :class:`~cdjax.errors.InputError` if ``path``'s folder does
    not exist or ``path`` is a folder (:func:`check_writable`); ``OSError`` if the file
    cannot be written otherwise.
    """
    path = Path(path)
    check_writable(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with h5py.File(tmp, "w") as f:
            yield f
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _flat_config(config: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}

    def walk(d: dict[str, Any], prefix: str) -> None:
        for k, v in d.items():
            key = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                walk(v, key)
            else:
                strings = isinstance(v, str) or (isinstance(v, list) and v and isinstance(v[0], str))
                out[key] = v if strings else np.asarray(v)

    walk(cfgmod.to_dict(config), "")
    return out


def _write_header(f: h5py.File, config: Any, text: str, status: str, fmt: str = FORMAT) -> None:
    import jax  # (lazily: reading files needs no JAX)

    f.attrs["format"] = fmt
    f.attrs["cdjax_version"] = __version__
    f.attrs["jax_version"] = jax.__version__
    f.attrs["config"] = cfgmod.dumps(config)  # the effective config, overrides applied
    f.attrs["config_source"] = text  # the file as given, with the overrides noted
    f.attrs["status"] = status
    f.attrs["blocked"] = status == "blocked"
    devices = jax.devices()
    kind = str(devices[0].device_kind)
    f.attrs["device"] = kind if len(devices) == 1 else f"{len(devices)} x {kind}"
    f.attrs["dtype"] = str(config.solver.dtype)
    g = f.create_group("config")
    for k, v in _flat_config(config).items():
        g.attrs[k] = v


# --- configs --------------------------------------------------------------------------


def config_from_text(text: str, cls: type[C], source: str | Path) -> C:
    """The config dataclass ``cls`` of the TOML ``text`` stored in file ``source``.

    Raises :class:`~cdjax.errors.FileFormatError` naming ``source`` if the stored config
    is not one of ``cls`` (e.g. written by a cdjax with other config keys)."""
    try:
        return cfgmod.from_dict(cls, tomllib.loads(text))
    except (InputError, tomllib.TOMLDecodeError) as err:
        what = f"its stored config does not fit cdjax {__version__}"
        raise FileFormatError(f"{source}: {what}: {err}") from None


def read_config_text(path: str | Path, kind: str, reader: str | None = None) -> str:
    """The effective config (TOML text, attribute ``config``) of the cdjax ``kind`` file
    ``path`` (:func:`open_file`'s errors)."""
    with open_file(path, kind, reader) as f:
        return _stored_config(f, kind)


def read_config(path: str | Path, kind: str, cls: type[C], reader: str | None = None) -> tuple[C, str]:
    """The config stored in the cdjax ``kind`` file ``path``, as ``cls`` (e.g.
    ``read_config(path, "sweep", SweepConfig)``), and its TOML text."""
    text = read_config_text(path, kind, reader)
    return config_from_text(text, cls, path), text


# --- states and progress --------------------------------------------------------------

_STATE_ARRAYS = (
    "position",
    "velocity",
    "angular_velocity",
    "piston_height",
    "piston_velocity",
    "time",
    "step",
)


@dataclasses.dataclass
class StoredState:
    """A state's arrays as a file holds them (NumPy; one scene, or a stacked batch with a
    leading axis).  :func:`cdjax.compaction.restore_state` puts them into a fresh state.

    ``arrays``: ``position``, ``velocity``, ``angular_velocity`` (…, N, 3) [R, R/τ, 1/τ],
    ``piston_height`` [R], ``piston_velocity`` [R/τ], ``time`` [τ], ``step``;
    ``contacts``: the stored fields of the :class:`cdjax.ContactSet`;
    ``neighbor_capacity``: the neighbour-list capacity the run had (pairs).
    """

    arrays: dict[str, np.ndarray]
    contacts: dict[str, np.ndarray]
    neighbor_capacity: int


@dataclasses.dataclass
class StoredProgress:
    """One scene's progress as a file holds it (see :class:`cdjax.driver.Progress`;
    :func:`cdjax.compaction.restore_progress` rebuilds it).

    ``series``: the time series' lists by name; ``monitor``: the rest monitor's memory
    (:meth:`cdjax.rest.RestMonitor.to_arrays`) or None; ``verdict``: the fields of its last
    :class:`cdjax.rest.Verdict` or None; ``wall_time`` in s (0 for a scene of a sweep).
    """

    steps: int
    blocked: bool
    finished: bool
    series: dict[str, list]
    wall_time: float = 0.0
    monitor: dict[str, np.ndarray] | None = None
    verdict: dict[str, Any] | None = None


@dataclasses.dataclass
class Checkpoint:
    """What a file holds to resume its run: the config's TOML text, the deposits
    (N, 3) for a compaction or (B, N, 3) for a sweep [R], the state, one progress per
    scene, the scenes' numbers (None: a sweep file from before split sweeps, holding
    every scene) and the run's wall time [s]."""

    config_text: str
    initial: np.ndarray
    state: StoredState
    scenes: list[StoredProgress]
    indices: list[int] | None
    wall_time: float


def _write_series(g: h5py.Group, series: Series) -> None:
    for k, v in series.arrays().items():
        g.create_dataset(k, data=v)


def _read_series(g: h5py.Group) -> dict[str, list]:
    return {k: np.asarray(v).tolist() for k, v in g.items()}


def _write_state(g: h5py.Group, state: State) -> None:
    """The arrays of a state (one scene, or a stacked batch with a leading axis)."""
    for name in _STATE_ARRAYS:
        g.create_dataset(name, data=np.asarray(getattr(state, name)))
    c = g.create_group("contacts")
    for field in dataclasses.fields(state.contacts):
        value = getattr(state.contacts, field.name)
        if value is not None:
            c.create_dataset(field.name, data=np.asarray(value))
    g.attrs["neighbor_capacity"] = state.neighbors.spec.capacity


def _read_state(g: h5py.Group) -> StoredState:
    """What :func:`_write_state` stored."""
    contacts = {k: np.asarray(v) for k, v in g["contacts"].items()}
    if "travel" not in contacts:
        raise FileFormatError(
            f"{g.file.filename} was written by an earlier cdjax (no contact travel, which the "
            "blocked-state criterion needs): it cannot be resumed; start the run again."
        )
    return StoredState(
        arrays={k: np.asarray(g[k]) for k in _STATE_ARRAYS},
        contacts=contacts,
        neighbor_capacity=int(g.attrs["neighbor_capacity"]),
    )


def _write_monitor(g: h5py.Group, progress: Progress) -> None:
    """The rest monitor's memory (``monitor/``) and its last verdict (``verdict`` attributes)."""
    if progress.monitor is not None:
        m = g.create_group("monitor")
        for k, v in progress.monitor.to_arrays().items():
            m.create_dataset(k, data=v)
    if progress.verdict is not None:
        v = g.create_group("verdict")
        v.attrs.update(dataclasses.asdict(progress.verdict))


def _read_monitor(g: h5py.Group) -> tuple[dict[str, np.ndarray] | None, dict[str, Any] | None]:
    """What :func:`_write_monitor` stored: the monitor's arrays and the verdict's fields."""
    monitor = {k: np.asarray(v) for k, v in g["monitor"].items()} if "monitor" in g else None
    verdict = {k: _scalar(v) for k, v in g["verdict"].attrs.items()} if "verdict" in g else None
    return monitor, verdict


def _scalar(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


# --- compaction files -----------------------------------------------------------------


def write_run(
    path: str | Path,
    config: Any,
    config_text: str,
    initial: np.ndarray,
    state: State,
    progress: Progress,
    *,
    measurements: dict[str, float],
    stress: dict[str, np.ndarray],
    contacts: dict[str, np.ndarray],
) -> None:
    """Write a compaction file (layout: module docstring); atomic.

    ``config``: the :class:`cdjax.compaction.CompactionConfig`; ``initial``: the deposit
    (N, 3) [R]; ``state``, ``progress``: the run's; ``measurements``: the ``results/``
    attributes (stresses in units of p); ``stress``: ``sigma``, ``sigma_plus``,
    ``sigma_minus`` (3, 3) in units of p; ``contacts``: the ``final/contacts/`` datasets
    (the valid contacts only).  :func:`cdjax.compaction.save` computes them.
    """
    if progress.finished:
        status = "blocked" if progress.blocked else "not blocked"
    else:
        status = "interrupted" if progress.steps else "running"
    with atomic_h5(path) as f:
        _write_header(f, config, config_text, status)
        f.create_dataset("initial/positions", data=initial)
        fin = f.create_group("final")
        fin.create_dataset("positions", data=np.asarray(state.position))
        fin.create_dataset("velocities", data=np.asarray(state.velocity))
        fin.create_dataset("angular_velocities", data=np.asarray(state.angular_velocity))
        for name in ("piston_height", "piston_velocity", "time", "step"):
            fin.attrs[name] = np.asarray(getattr(state, name))
        cg = fin.create_group("contacts")
        for name, values in contacts.items():
            cg.create_dataset(name, data=values)
        _write_series(f.create_group("series"), progress.series)
        r = f.create_group("results")
        for name, tensor in stress.items():
            r.create_dataset(name, data=tensor)
        for k, v in measurements.items():
            r.attrs[k] = v
        r.attrs["blocked"] = progress.blocked
        r.attrs["finished"] = progress.finished
        r.attrs["steps"] = progress.steps
        r.attrs["wall_time_s"] = progress.wall_time
        if progress.verdict is not None:
            r.attrs["stop_reason"] = progress.verdict.summary(config.rest)
        g = f.create_group("checkpoint")
        _write_state(g, state)
        g.attrs["steps"] = progress.steps
        g.attrs["wall_time"] = progress.wall_time
        g.attrs["blocked"] = progress.blocked
        g.attrs["finished"] = progress.finished
        _write_monitor(g, progress)
        _write_series(g.create_group("series"), progress.series)


def read_run_checkpoint(path: str | Path, reader: str | None = None) -> Checkpoint:
    """The ``checkpoint/`` of the compaction file ``path`` (:func:`open_file`'s errors;
    :class:`~cdjax.errors.FileFormatError` if it is incomplete or from a cdjax without
    contact travel).  :func:`cdjax.compaction.resume` rebuilds the run from it."""
    with open_file(path, "compaction", reader) as f:
        text = _stored_config(f, "compaction")
        initial = np.asarray(require(f, "initial/positions", "compaction"))
        g = require(f, "checkpoint", "compaction")
        attrs = dict(g.attrs)
        monitor, verdict = _read_monitor(g)
        scene = StoredProgress(
            steps=int(attrs["steps"]),
            wall_time=float(attrs["wall_time"]),
            blocked=bool(attrs.get("blocked", False)),
            finished=bool(attrs.get("finished", False)),
            series=_read_series(g["series"]),
            monitor=monitor,
            verdict=verdict,
        )
        return Checkpoint(text, initial, _read_state(g), [scene], None, scene.wall_time)


# --- sweep files ----------------------------------------------------------------------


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
            _write_series(g, p.series)
        _write_batch_checkpoint(f.create_group("checkpoint"), states, progress)


def _write_batch_checkpoint(g: h5py.Group, states: State, progress: RunProgress) -> None:
    """A stacked batch's state, its scenes' numbers, steps, flags and rest monitors."""
    _write_state(g, states)
    g.attrs["wall_time"] = progress.wall_time
    g.create_dataset("indices", data=np.asarray(progress.indices, np.int64))
    for name in ("steps", "blocked", "finished"):
        g.create_dataset(name, data=np.array([getattr(p, name) for p in progress.scenes]))
    for b, p in zip(progress.indices, progress.scenes, strict=True):
        _write_monitor(g.create_group(f"scene_{b:03d}"), p)


def _read_batch_checkpoint(
    g: h5py.Group, series: h5py.Group
) -> tuple[list[StoredProgress], list[int] | None]:
    """The scenes' progress of what :func:`_write_batch_checkpoint` stored (their series
    from ``series/scene_BBB``) and their numbers (None: a file from before split sweeps)."""
    indices = [int(b) for b in g["indices"]] if "indices" in g else None
    numbers = range(len(g["steps"])) if indices is None else indices
    scenes = []
    for k, b in enumerate(numbers):
        monitor, verdict = _read_monitor(g[f"scene_{b:03d}"])
        scenes.append(
            StoredProgress(
                steps=int(g["steps"][k]),
                blocked=bool(g["blocked"][k]),
                finished=bool(g["finished"][k]),
                series=_read_series(series[f"scene_{b:03d}"]),
                monitor=monitor,
                verdict=verdict,
            )
        )
    return scenes, indices


def _write_sweep_results(
    f: h5py.File,
    config: Any,
    config_text: str,
    status: str,
    res: dict[str, np.ndarray],
    wall_time: float,
) -> None:
    _write_header(f, config, config_text, status, SWEEP_FORMAT)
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
    return [tuple(_text(a).split(",")) for a in f.attrs["axes"]]


def read_sweep_results(path: str | Path, fields: Sequence[str], reader: str | None = None) -> SweepResults:
    """The result arrays ``fields`` of the sweep file ``path`` and the scenes it holds
    (``checkpoint/indices``; a results-only copy keeps them).  :func:`open_file`'s
    errors, and :class:`~cdjax.errors.FileFormatError` if a field is missing."""
    with open_file(path, "sweep", reader) as f:
        indices = np.asarray(require(f, "checkpoint/indices", "sweep"))
        arrays = {k: np.asarray(require(f, k, "sweep")) for k in fields}
        wall = float(f.attrs.get("wall_time_s", np.nan))
        return SweepResults(_stored_config(f, "sweep"), indices, arrays, wall)


def read_sweep_checkpoint(path: str | Path, reader: str | None = None) -> Checkpoint:
    """The ``checkpoint/`` of the sweep file ``path`` (every scene it holds).

    :func:`open_file`'s errors, and :class:`~cdjax.errors.FileFormatError` if the file is a
    results-only copy (:func:`results_only`) or incomplete.  :func:`cdjax.sweep.resume`
    rebuilds the sweep from it."""
    with open_file(path, "sweep", reader) as f:
        if f.attrs.get("results_only", False):
            raise FileFormatError(
                f"{path} is a results-only copy (`cdjax slim`, no checkpoint): it cannot be resumed."
            )
        text = _stored_config(f, "sweep")
        initial = np.asarray(require(f, "initial/positions", "sweep"))
        g = require(f, "checkpoint", "sweep")
        scenes, indices = _read_batch_checkpoint(g, f["series"])
        return Checkpoint(text, initial, _read_state(g), scenes, indices, float(g.attrs["wall_time"]))


# --- batch files (studies) ------------------------------------------------------------


def write_batch(
    path: str | Path, labels: Sequence[str], states: State, progress: RunProgress, initial: list[np.ndarray]
) -> None:
    """Write the checkpoint of a study's batch of compactions (any scenes, each named by
    a label, e.g. its config overrides as JSON); atomic.  The study keeps its configs:
    this file holds what a resume needs and no results.

    Layout: attributes ``format`` ("cdjax.batch"), ``cdjax_version``, ``status``;
    dataset ``labels`` (B strings); ``initial/positions`` (B, N, 3) [R]; ``series/scene_BBB/``;
    ``checkpoint/`` as in a sweep file (:func:`write_sweep`).
    """
    with atomic_h5(path) as f:
        f.attrs["format"] = BATCH_FORMAT
        f.attrs["cdjax_version"] = __version__
        f.create_dataset("labels", data=list(labels), dtype=h5py.string_dtype())
        f.attrs["status"] = "finished" if progress.finished else "interrupted"
        f.create_dataset("initial/positions", data=np.stack(initial))
        series = f.create_group("series")
        for b, p in zip(progress.indices, progress.scenes, strict=True):
            _write_series(series.create_group(f"scene_{b:03d}"), p.series)
        _write_batch_checkpoint(f.create_group("checkpoint"), states, progress)


def read_batch(path: str | Path, reader: str | None = None) -> tuple[list[str], Checkpoint]:
    """The labels and checkpoint that :func:`write_batch` wrote (``config_text`` empty)."""
    with open_file(path, "batch", reader) as f:
        labels = [_text(x) for x in require(f, "labels", "batch")[()]]
        initial = np.asarray(require(f, "initial/positions", "batch"))
        g = require(f, "checkpoint", "batch")
        scenes, indices = _read_batch_checkpoint(g, f["series"])
        return labels, Checkpoint("", initial, _read_state(g), scenes, indices, float(g.attrs["wall_time"]))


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


# --- fit files ------------------------------------------------------------------------


def write_fit(
    path: str | Path,
    config: Any,
    config_text: str,
    status: str,
    attrs: dict[str, Any],
    datasets: dict[str, np.ndarray],
) -> None:
    """A fit's whole trajectory (atomic); :func:`cdjax.fit.save` gathers ``attrs`` and
    ``datasets`` (arrays of strings are stored as HDF5 strings).  Layout (public; see the
    README):

    file attributes as for a compaction file plus ``status`` ("running", "converged",
    "undetermined", "unreachable", "not converged", "interrupted"), ``message``, ``free`` (the groups, e.g.
    "mu_t" or "mu_t,mu_n", one string each), ``target_porosity``,
    ``target_sigma_zz_plus`` (NaN if none), ``simulations``, ``fitted_sem`` (G,) (the
    last values' sampling error, once converged or undetermined); datasets, one row per
    iteration: ``values`` (n, G), ``porosity`` and ``sigma_zz_plus`` (n, S) per seed,
    ``porosity_mean``, ``porosity_sem``, ``loss``, ``wall_s`` (n,),
    ``gradient_porosity`` and ``gradient_sigma_zz_plus`` (n, G) (seed means, per unit
    of each free value), ``step_kind`` (n,) (the step taken from that row: adam,
    newton, secant, bisection, capped, gauss-newton, secant gauss-newton; "jacobian probe"
    for a point beside the fitted one, measured for the verdict; empty on the last, or
    why the fit stopped: unreachable, saturated); ``seeds`` (S,).
    """
    with atomic_h5(path) as f:
        _write_header(f, config, config_text, status, FIT_FORMAT)
        f.attrs.update(attrs)
        for name, data in datasets.items():
            data = np.asarray(data)
            if data.dtype.kind == "U":
                f.create_dataset(name, data=data.astype(object), dtype=h5py.string_dtype())
            else:
                f.create_dataset(name, data=data)


def read_fit(path: str | Path) -> dict[str, Any]:
    """The datasets and attributes of a fit file, as NumPy arrays and Python values
    (:func:`open_file`'s errors)."""
    with open_file(path, "fit") as f:
        out: dict[str, Any] = {k: np.asarray(v) for k, v in f.items() if isinstance(v, h5py.Dataset)}
        out.update({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in f.attrs.items()})
    return out
