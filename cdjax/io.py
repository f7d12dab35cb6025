"""HDF5 files of compaction runs: results, time series, checkpoints (atomic writes).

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
* ``checkpoint/``: what :func:`load_checkpoint` needs to resume.

Every write goes to ``FILE.tmp`` first and is then renamed over ``FILE``: a crash or a
Ctrl-C never leaves a half-written file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import jax
import numpy as np

from cdjax import __version__
from cdjax import config as cfgmod
from cdjax._pytree import replace
from cdjax.batch import share_buffers, stack, unstack
from cdjax.batch import take as batch_take
from cdjax.compaction import CompactionConfig, build, measurements, state_stress
from cdjax.driver import Progress, Series
from cdjax.fit import FitConfig, FitResult
from cdjax.measure import branch_vectors, contact_forces
from cdjax.model import ContactSet, Model, State
from cdjax.params import InputError
from cdjax.rest import RestMonitor, Verdict
from cdjax.simulate import allocate_neighbors
from cdjax.sweep import GRID_FIELDS, SweepConfig, SweepProgress, build_sweep, merge, new_progress, points
from cdjax.sweep import results as sweep_results

FORMAT = "cdjax.compaction"


@contextlib.contextmanager
def atomic_h5(path: str | Path) -> Iterator[h5py.File]:
    """Open ``path.tmp`` for writing; on success rename it over ``path``."""
    path = Path(path)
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
                out[key] = v if isinstance(v, str) else np.asarray(v)

    walk(cfgmod.to_dict(config), "")
    return out


def _write_header(f: h5py.File, config: CompactionConfig, text: str, status: str, fmt: str = FORMAT) -> None:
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
    f.attrs["dtype"] = config.solver.dtype
    g = f.create_group("config")
    for k, v in _flat_config(config).items():
        g.attrs[k] = v


def _write_series(g: h5py.Group, series: Series) -> None:
    for k, v in series.arrays().items():
        g.create_dataset(k, data=v)


_STATE_ARRAYS = (
    "position",
    "velocity",
    "angular_velocity",
    "piston_height",
    "piston_velocity",
    "time",
    "step",
)


def _write_state(g: h5py.Group, state: State) -> None:
    """The arrays of a state (one scene, or a stacked batch with a leading axis)."""
    for name in _STATE_ARRAYS:
        g.create_dataset(name, data=np.asarray(getattr(state, name)))
    c = g.create_group("contacts")
    for field in dataclasses.fields(ContactSet):
        value = getattr(state.contacts, field.name)
        if value is not None:
            c.create_dataset(field.name, data=np.asarray(value))
    g.attrs["neighbor_capacity"] = state.neighbors.spec.capacity


def _restore_state(g: h5py.Group, fresh: State) -> State:
    """``fresh`` (same model, any buffers) with the arrays stored by :func:`_write_state`.

    The neighbour list is left as in ``fresh``: the caller re-allocates it with at least
    ``g.attrs["neighbor_capacity"]`` pairs.
    """
    dtype = fresh.position.dtype
    arrays = {k: np.asarray(g[k]) for k in _STATE_ARRAYS}
    contacts = {k: np.asarray(v) for k, v in g["contacts"].items()}
    if "travel" not in contacts:
        raise InputError(
            f"{g.file.filename} was written by an earlier cdjax (no contact travel, which the "
            "blocked-state criterion needs): it cannot be resumed; start the run again."
        )
    cast = {k: jax.numpy.asarray(v, np.int32 if k == "step" else dtype) for k, v in arrays.items()}
    return replace(
        fresh,
        **cast,
        contacts=ContactSet(
            **{fld.name: _maybe(contacts, fld.name) for fld in dataclasses.fields(ContactSet)}
        ),
    )


def _write_checkpoint(f: h5py.File, state: State, progress: Progress) -> None:
    g = f.create_group("checkpoint")
    _write_state(g, state)
    g.attrs["steps"] = progress.steps
    g.attrs["wall_time"] = progress.wall_time
    g.attrs["blocked"] = progress.blocked
    g.attrs["finished"] = progress.finished
    _write_monitor(g, progress)
    _write_series(g.create_group("series"), progress.series)


def _write_monitor(g: h5py.Group, progress: Progress) -> None:
    """The rest monitor's memory (``monitor/``) and its last verdict (``verdict`` attributes)."""
    if progress.monitor is not None:
        m = g.create_group("monitor")
        for k, v in progress.monitor.to_arrays().items():
            m.create_dataset(k, data=v)
    if progress.verdict is not None:
        v = g.create_group("verdict")
        v.attrs.update(dataclasses.asdict(progress.verdict))


def _read_monitor(g: h5py.Group, progress: Progress, model: Model, config: CompactionConfig) -> None:
    """Restore what :func:`_write_monitor` stored into ``progress``."""
    progress.monitor = RestMonitor.for_model(config.rest, model)
    if "monitor" in g:
        progress.monitor.restore({k: np.asarray(v) for k, v in g["monitor"].items()})
    if "verdict" in g:
        progress.verdict = Verdict(**{k: _scalar(v) for k, v in g["verdict"].attrs.items()})


def _scalar(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


def write_run(
    path: str | Path,
    config: CompactionConfig,
    config_text: str,
    model: Model,
    initial: np.ndarray,
    state: State,
    progress: Progress,
) -> dict[str, float]:
    """Write a run file (final results if finished, else a checkpoint); atomic."""
    if progress.finished:
        status = "blocked" if progress.blocked else "not blocked"
    else:
        status = "interrupted" if progress.steps else "running"
    p = config.piston.pressure
    results = measurements(model, state, p, progress)
    with atomic_h5(path) as f:
        _write_header(f, config, config_text, status)
        f.create_dataset("initial/positions", data=initial)
        fin = f.create_group("final")
        fin.create_dataset("positions", data=np.asarray(state.position))
        fin.create_dataset("velocities", data=np.asarray(state.velocity))
        fin.create_dataset("angular_velocities", data=np.asarray(state.angular_velocity))
        for name in ("piston_height", "piston_velocity", "time", "step"):
            fin.attrs[name] = np.asarray(getattr(state, name))
        forces = contact_forces(model, state)
        valid = np.asarray(forces.valid)
        cg = fin.create_group("contacts")
        for name in ("i", "j", "normal", "gap", "normal_force", "force", "torsion", "rolling"):
            cg.create_dataset(name, data=np.asarray(getattr(forces, name))[valid])
        cg.create_dataset("branch", data=np.asarray(branch_vectors(model, state, forces))[valid])
        _write_series(f.create_group("series"), progress.series)
        r = f.create_group("results")
        s = state_stress(model, state, progress)
        for name, tensor in (("sigma", s.total), ("sigma_plus", s.plus), ("sigma_minus", s.minus)):
            r.create_dataset(name, data=np.asarray(tensor) / p)
        for k, v in results.items():
            r.attrs[k] = v
        r.attrs["blocked"] = progress.blocked
        r.attrs["finished"] = progress.finished
        r.attrs["steps"] = progress.steps
        r.attrs["wall_time_s"] = progress.wall_time
        if progress.verdict is not None:
            r.attrs["stop_reason"] = progress.verdict.summary(config.rest)
        _write_checkpoint(f, state, progress)
    return results


def read_config(path: str | Path) -> tuple[CompactionConfig, str]:
    """The config stored in a run file."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path} is not a cdjax compaction file (format {f.attrs.get('format')!r}).")
        text = str(f.attrs["config"])
    return _config_from_text(text), text


def load_checkpoint(path: str | Path) -> tuple[CompactionConfig, str, Model, np.ndarray, State, Progress]:
    """Everything needed to continue the run stored in ``path``.

    The model is rebuilt from the stored config (the deposit is deterministic in the
    seed); the state, buffers and the rest monitor are restored exactly.
    """
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path} is not a cdjax compaction file.")
        text = str(f.attrs["config"])
        g = f["checkpoint"]
        series = Series(**{k: np.asarray(v).tolist() for k, v in g["series"].items()})
        attrs = dict(g.attrs)
        initial = np.asarray(f["initial/positions"])
        config = _config_from_text(text)
        model, fresh = build(config, initial)
        state = _restore_state(g, fresh)
        progress = Progress(steps=int(attrs["steps"]), wall_time=float(attrs["wall_time"]), series=series)
        progress.blocked = bool(attrs.get("blocked", False))
        progress.finished = bool(attrs.get("finished", False))
        _read_monitor(g, progress, model, config)
    state = replace(
        state,
        neighbors=allocate_neighbors(
            model, state.position, state.piston_height, capacity=int(attrs["neighbor_capacity"])
        ),
    )
    return config, text, model, initial, state, progress


def _maybe(arrays: dict[str, np.ndarray], name: str) -> Any:
    return jax.numpy.asarray(arrays[name]) if name in arrays else None


def _config_from_text(text: str) -> CompactionConfig:
    data = tomllib.loads(text)
    return cfgmod.from_dict(CompactionConfig, data)


SWEEP_FORMAT = "cdjax.sweep"


def write_sweep(
    path: str | Path,
    config: SweepConfig,
    config_text: str,
    models: Model,
    states: State,
    progress: SweepProgress,
    initial: list[np.ndarray],
) -> dict[str, np.ndarray]:
    """Write a sweep file (results so far, series, checkpoint); atomic.

    Layout (public; see README): attributes as a compaction file (``format``
    "cdjax.sweep") plus ``wall_time_s`` and ``n_scenes``; datasets ``mu_t`` (n_t),
    ``mu_n`` (n_n), ``seeds`` (n_seeds) and, of shape (n_t, n_n, n_seeds),
    ``porosity``, ``sigma_zz``, ``sigma_zz_plus``, ``sigma_zz_minus`` (units of p),
    ``blocked``, ``finished``, ``steps``, ``sim_time`` (τ), ``initial_porosity``,
    ``coordination``, ``piston_height`` (R); ``series/scene_BBB/`` per scene (attributes
    ``mu_t``, ``mu_n``, ``seed``); ``initial/positions`` (B, N, 3); ``checkpoint/``.
    Values of unfinished scenes are those of their current state.
    """
    if progress.finished:
        status = "finished"
    else:
        status = "interrupted" if any(p.steps for p in progress.scenes) else "running"
    res = sweep_results(config, models, states, progress, initial)
    with atomic_h5(path) as f:
        _write_sweep_results(f, config, config_text, status, res, progress.wall_time)
        f.attrs["scenes_held"] = len(progress.indices)
        f.create_dataset("initial/positions", data=np.stack(initial))
        series = f.create_group("series")
        labels = points(config)
        for b, p in zip(progress.indices, progress.scenes, strict=True):
            mu_t, mu_n, seed = labels[b]
            g = series.create_group(f"scene_{b:03d}")
            g.attrs.update({"mu_t": mu_t, "mu_n": mu_n, "seed": seed})
            if p.verdict is not None:
                g.attrs["stop_reason"] = p.verdict.summary(config.rest)
            _write_series(g, p.series)
        g = f.create_group("checkpoint")
        _write_state(g, states)
        g.attrs["wall_time"] = progress.wall_time
        g.create_dataset("indices", data=np.asarray(progress.indices, np.int64))
        for name in ("steps", "blocked", "finished"):
            g.create_dataset(name, data=np.array([getattr(p, name) for p in progress.scenes]))
        for b, p in zip(progress.indices, progress.scenes, strict=True):
            _write_monitor(g.create_group(f"scene_{b:03d}"), p)
    return res


def _write_sweep_results(
    f: h5py.File,
    config: SweepConfig,
    config_text: str,
    status: str,
    res: dict[str, np.ndarray],
    wall_time: float,
) -> None:
    _write_header(f, config, config_text, status, SWEEP_FORMAT)
    f.attrs["wall_time_s"] = wall_time
    f.attrs["n_scenes"] = config.n_scenes
    f.attrs["all_blocked"] = bool(np.all(res["blocked"]))
    f.create_dataset("mu_t", data=np.asarray(config.sweep.mu_t))
    f.create_dataset("mu_n", data=np.asarray(config.sweep.mu_n))
    f.create_dataset("seeds", data=config.scene.seed + np.arange(config.sweep.seeds))
    for k, v in res.items():
        f.create_dataset(k, data=v)


def write_merged_sweep(
    path: str | Path,
    config: SweepConfig,
    config_text: str,
    res: dict[str, np.ndarray],
    wall_time: float,
    parts: list[str],
    attrs: dict[str, Any] | None = None,
) -> None:
    """The combined result file of a sweep split over processes (results only; the
    series and checkpoints stay in the part files named in attribute ``parts``);
    ``attrs``: further file attributes."""
    status = "finished" if bool(np.all(res["finished"])) else "interrupted"
    with atomic_h5(path) as f:
        _write_sweep_results(f, config, config_text, status, res, wall_time)
        f.attrs["parts"] = parts
        f.attrs.update(attrs or {})


def merge_sweep_parts(path: str | Path, parts: list[str | Path]) -> dict[str, np.ndarray]:
    """Combine the part files of a split sweep (``cdjax sweep --num-processes N``, with or
    without a coordinator) into the combined file ``path``: results only, the series and
    checkpoints stay in the parts.  Part p must hold the scenes b ≡ p (mod N), in the order
    given; all parts must hold the same config (its values; the TOML text, comments
    included, is part 0's).  ``wall_time_s`` of the combined file is
    the sum of the parts' (the compute spent, whether they ran one after another or side
    by side); attribute ``parts_wall_time_s`` lists them.  Unfinished parts are merged
    too (status "interrupted").  Returns the merged result arrays."""
    n = len(parts)
    if n < 2:
        raise InputError(f"merging needs at least 2 part files, got {n}.")
    configs, texts, results, walls = [], [], [], []
    for p, part in enumerate(parts):
        config, text = read_sweep_config(part)
        texts.append(text)
        with h5py.File(part, "r") as f:
            indices = np.asarray(f["checkpoint/indices"])
            expected = np.arange(p, config.n_scenes, n)
            if not np.array_equal(indices, expected):
                raise InputError(
                    f"{part} holds scenes {indices.tolist()[:4]}…, not part {p} of {n} "
                    f"(scenes {expected.tolist()[:4]}…): give the parts in order 0 … {n - 1}."
                )
            results.append({k: np.asarray(f[k]) for k in GRID_FIELDS})
            walls.append(float(f.attrs["wall_time_s"]))
        configs.append(config)
    if any(c != configs[0] for c in configs):  # values, not text: comments may differ
        raise InputError("the part files hold different configs: they are not parts of one sweep.")
    res = merge(results, n)
    names = [Path(q).name for q in parts]
    write_merged_sweep(path, configs[0], texts[0], res, sum(walls), names, {"parts_wall_time_s": walls})
    return res


def results_only(src: str | Path, dst: str | Path) -> None:
    """Write a copy of the sweep file ``src`` without its checkpoint state and deposits:
    the result arrays, the series (gzip) and the scene indices, enough for ``cdjax merge``
    and ``cdjax report`` (a few MB instead of ~15 MB for 36 paper scenes), not for a
    resume.  Atomic."""
    with h5py.File(src, "r") as f, atomic_h5(dst) as g:
        if f.attrs.get("format") != SWEEP_FORMAT:
            raise InputError(f"{src} is not a cdjax sweep file (format {f.attrs.get('format')!r}).")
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
        g.create_dataset("checkpoint/indices", data=f["checkpoint/indices"][()])


def read_sweep_config(path: str | Path) -> tuple[SweepConfig, str]:
    """The config stored in a sweep file."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != SWEEP_FORMAT:
            raise ValueError(f"{path} is not a cdjax sweep file (format {f.attrs.get('format')!r}).")
        text = str(f.attrs["config"])
    return cfgmod.from_dict(SweepConfig, tomllib.loads(text)), text


def load_sweep(path: str | Path) -> tuple[SweepConfig, str, Model, State, SweepProgress, list[np.ndarray]]:
    """Everything needed to continue the sweep stored in ``path`` (bitwise resume)."""
    config, text = read_sweep_config(path)
    with h5py.File(path, "r") as f:
        if f.attrs.get("results_only", False):
            raise InputError(f"{path} is a results-only copy (no checkpoint): it cannot be resumed.")
        initial = list(np.asarray(f["initial/positions"]))
        g = f["checkpoint"]
        # files written before sweeps could be split over processes hold every scene
        indices = [int(b) for b in g["indices"]] if "indices" in g else list(range(config.n_scenes))
        labels = points(config)
        deposits = {labels[b][2]: x for b, x in zip(indices, initial, strict=True)}
        models, fresh, _ = build_sweep(config, deposits, indices)
        states = _restore_state(g, fresh)
        capacity = int(g.attrs["neighbor_capacity"])
        progress = new_progress(config, indices)
        progress.wall_time = float(g.attrs["wall_time"])
        for b, p in enumerate(progress.scenes):
            p.steps = int(g["steps"][b])
            p.blocked = bool(g["blocked"][b])
            p.finished = bool(g["finished"][b])
            _read_monitor(g[f"scene_{indices[b]:03d}"], p, batch_take(models, b), config)
            s = f[f"series/scene_{indices[b]:03d}"]
            p.series = Series(**{k: np.asarray(v).tolist() for k, v in s.items()})
    shared = share_buffers(unstack(models), unstack(states), min_neighbor_capacity=capacity)
    return config, text, models, stack(shared), progress, initial


FIT_FORMAT = "cdjax.fit"


def write_fit(path: str | Path, config: FitConfig, config_text: str, result: FitResult) -> None:
    """A fit's whole trajectory (atomic).  Layout (public; see the README):

    file attributes as for a compaction file plus ``status`` ("running", "converged",
    "unreachable", "not converged"), ``message``, ``free`` (the groups, e.g.
    "mu_t" or "mu_t,mu_n", one string each), ``target_porosity``,
    ``target_sigma_zz_plus`` (NaN if none), ``simulations``; datasets, one row per
    iteration: ``values`` (n, G), ``porosity`` and ``sigma_zz_plus`` (n, S) per seed,
    ``porosity_mean``, ``porosity_sem``, ``loss``, ``wall_s`` (n,),
    ``gradient_porosity`` and ``gradient_sigma_zz_plus`` (n, G) (seed means, per unit
    of each free value), ``step_kind`` (n,) (the step taken from that row: adam,
    newton, secant, bisection, capped, gauss-newton; empty on the last); ``seeds`` (S,).
    """
    steps = result.steps
    with atomic_h5(path) as f:
        _write_header(f, config, config_text, result.status, FIT_FORMAT)
        f.attrs["message"] = result.message
        f.attrs["free"] = [",".join(g) for g in result.groups]
        f.attrs["target_porosity"] = result.targets.porosity
        sigma = result.targets.sigma_zz_plus
        f.attrs["target_sigma_zz_plus"] = np.nan if sigma is None else sigma
        f.attrs["simulations"] = result.simulations
        f.create_dataset("seeds", data=config.scene.seed + np.arange(config.fit.seeds))
        g = len(result.groups)
        s = config.fit.seeds

        def rows(get: Any, width: int | None) -> np.ndarray:
            shape = (0,) if width is None else (0, width)
            return np.array([get(st) for st in steps]) if steps else np.zeros(shape)

        f.create_dataset("values", data=rows(lambda st: st.values, g))
        f.create_dataset("porosity", data=rows(lambda st: st.porosity, s))
        f.create_dataset("sigma_zz_plus", data=rows(lambda st: st.sigma_zz_plus, s))
        f.create_dataset("gradient_porosity", data=rows(lambda st: st.gradient_porosity, g))
        f.create_dataset("gradient_sigma_zz_plus", data=rows(lambda st: st.gradient_sigma, g))
        f.create_dataset("step_kind", data=np.array([st.kind for st in steps], dtype=h5py.string_dtype()))
        for name in ("mean", "sem", "loss", "wall_s"):
            key = {"mean": "porosity_mean", "sem": "porosity_sem"}.get(name, name)
            f.create_dataset(key, data=rows(lambda st, n=name: getattr(st, n), None))


def read_fit(path: str | Path) -> dict[str, Any]:
    """The datasets and attributes of a fit file, as NumPy arrays and Python values."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FIT_FORMAT:
            raise ValueError(f"{path} is not a cdjax fit file (format {f.attrs.get('format')!r}).")
        out: dict[str, Any] = {k: np.asarray(v) for k, v in f.items() if isinstance(v, h5py.Dataset)}
        out.update({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in f.attrs.items()})
    return out
