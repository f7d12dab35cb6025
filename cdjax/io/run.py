"""Compaction files (``cdjax compact``): writing one (:func:`write_run`), the checkpoint a
resume reads (:func:`read_run_checkpoint`), and the run that pictures and studies read
(:func:`read_run`).

Layout (the names are part of the public interface; see README):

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
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cdjax.io.checkpoint import (
    Checkpoint,
    StoredProgress,
    read_monitor,
    read_series,
    read_state,
    write_monitor,
    write_series,
    write_state,
)
from cdjax.io.common import atomic_h5, open_file, plain_attrs, require, stored_config, write_header

if TYPE_CHECKING:  # annotations only: io imports no run module
    from cdjax.driver import Progress
    from cdjax.model import State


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
        write_header(f, config, config_text, status)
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
        write_series(f.create_group("series"), progress.series)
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
        write_state(g, state)
        g.attrs["steps"] = progress.steps
        g.attrs["wall_time"] = progress.wall_time
        g.attrs["blocked"] = progress.blocked
        g.attrs["finished"] = progress.finished
        write_monitor(g, progress)
        write_series(g.create_group("series"), progress.series)


def read_run_checkpoint(path: str | Path, reader: str | None = None) -> Checkpoint:
    """The ``checkpoint/`` of the compaction file ``path`` (:func:`open_file`'s errors;
    :class:`~cdjax.errors.FileFormatError` if it is incomplete or from a cdjax without
    contact travel).  :func:`cdjax.study.resume` rebuilds the run from it."""
    with open_file(path, "compaction", reader) as f:
        text = stored_config(f, "compaction")
        initial = np.asarray(require(f, "initial/positions", "compaction"))
        g = require(f, "checkpoint", "compaction")
        attrs = dict(g.attrs)
        monitor, verdict = read_monitor(g)
        scene = StoredProgress(
            steps=int(attrs["steps"]),
            wall_time=float(attrs["wall_time"]),
            blocked=bool(attrs.get("blocked", False)),
            finished=bool(attrs.get("finished", False)),
            series=read_series(g["series"]),
            monitor=monitor,
            verdict=verdict,
        )
        return Checkpoint(text, initial, read_state(g), [scene], None, scene.wall_time)


@dataclasses.dataclass(frozen=True)
class RunData:
    """What a compaction file holds of its run, besides the checkpoint (NumPy arrays,
    attributes as Python values).

    ``initial``, ``final``: the deposit's and the final sphere centres (N, 3) [R];
    ``final_attrs``: ``piston_height`` [R], ``piston_velocity`` [R/τ], ``time`` [τ],
    ``step``; ``config``: the ``config/`` attributes (``section.key`` → value, e.g.
    ``scene.box`` [R], ``piston.pressure`` [F_coh/R²]); ``results``: the ``results/``
    attributes (stresses in units of p); ``attrs``: the file's attributes (``status``,
    ``device``, ``dtype`` …); ``contacts``: the ``final/contacts/`` datasets (forces in
    F_coh, lengths in R), or None for a file from a cdjax that did not store them (no
    ``branch``): :func:`cdjax.study.recompute_contacts` recomputes them from the
    checkpoint.
    """

    initial: np.ndarray
    final: np.ndarray
    final_attrs: dict[str, Any]
    config: dict[str, Any]
    results: dict[str, Any]
    attrs: dict[str, Any]
    contacts: dict[str, np.ndarray] | None


def read_run(path: str | Path, reader: str | None = None) -> RunData:
    """The run stored in the compaction file ``path`` (:func:`open_file`'s errors, naming
    ``reader``; :class:`~cdjax.errors.FileFormatError` if it lacks a group of the layout)."""
    with open_file(path, "compaction", reader) as f:
        final = require(f, "final", "compaction")
        contacts = None
        if "contacts/branch" in final:
            contacts = {k: np.asarray(v) for k, v in final["contacts"].items()}
        return RunData(
            initial=np.asarray(require(f, "initial/positions", "compaction")),
            final=np.asarray(require(f, "final/positions", "compaction")),
            final_attrs=plain_attrs(final),
            config=plain_attrs(require(f, "config", "compaction")),
            results=plain_attrs(require(f, "results", "compaction")),
            attrs=plain_attrs(f),
            contacts=contacts,
        )
