"""HDF5 files of cdjax runs: their layouts, reading and writing them (atomic writes).

This package only serialises: file formats, HDF5 groups, attributes and datasets, state
arrays ↔ file.  It computes nothing and builds nothing: the run modules compute what is
written (:func:`cdjax.compaction.save`, :func:`cdjax.sweep.save`, :func:`cdjax.fit.save`)
and rebuild a run from what is read (:func:`cdjax.study.resume`); the report and the
pictures analyse what is read.  It imports only :mod:`cdjax.config` (TOML text ↔ config
dataclass), :mod:`cdjax.errors` and :mod:`cdjax.tolerances` — no JAX (states are
converted with NumPy; a header being written imports JAX lazily to name the device).

One module per file kind, all re-exported here (``from cdjax import io; io.read_run``):

* :mod:`cdjax.io.common` — the kinds and formats (:data:`KINDS`), :func:`open_file`,
  :func:`atomic_h5`, the header, the stored config, :func:`read_status`,
  :func:`existing` (what a run would write over);
* :mod:`cdjax.io.checkpoint` — states, progress and batch checkpoints (what a resume
  reads), shared by the run, sweep and batch files;
* :mod:`cdjax.io.run` — compaction files (layout in its docstring);
* :mod:`cdjax.io.sweep` — sweep files (layout in :func:`write_sweep`), :class:`SweepData`;
* :mod:`cdjax.io.batch` — a study's batch checkpoints;
* :mod:`cdjax.io.fit` — fit files (layout in :func:`write_fit`).

Every reader opens its file with :func:`open_file`, which raises
:class:`~cdjax.errors.FileFormatError` (an :class:`~cdjax.errors.InputError`) naming the
file, what it is and what was expected when the file is missing, is a folder, is not
HDF5, or is not a cdjax file of the kind wanted (``format`` attribute, see
:data:`KINDS`).

Every write goes to ``FILE.tmp`` first and is then renamed over ``FILE``: a crash or a
Ctrl-C never leaves a half-written file.
"""

from __future__ import annotations

from cdjax.errors import FileFormatError, InputError
from cdjax.io.batch import read_batch, write_batch
from cdjax.io.checkpoint import Checkpoint, StoredProgress, StoredState
from cdjax.io.common import (
    BATCH_FORMAT,
    FIT_FORMAT,
    FORMAT,
    KINDS,
    OLDER_FORMATS,
    SWEEP_FORMAT,
    UNFINISHED,
    Existing,
    atomic_h5,
    check_writable,
    config_from_text,
    existing,
    open_file,
    read_config,
    read_config_text,
    read_status,
    require,
)
from cdjax.io.fit import read_fit, write_fit
from cdjax.io.run import RunData, read_run, read_run_checkpoint, write_run
from cdjax.io.sweep import (
    SWEEP_V1_AXES,
    SceneSeries,
    SweepData,
    SweepResults,
    SweepSeries,
    part_path,
    read_sweep,
    read_sweep_checkpoint,
    read_sweep_results,
    read_sweep_series,
    results_only,
    sweep_axes,
    write_merged_sweep,
    write_sweep,
)

__all__ = [
    "BATCH_FORMAT",
    "FIT_FORMAT",
    "FORMAT",
    "KINDS",
    "OLDER_FORMATS",
    "SWEEP_FORMAT",
    "SWEEP_V1_AXES",
    "UNFINISHED",
    "Checkpoint",
    "Existing",
    "FileFormatError",
    "InputError",
    "RunData",
    "SceneSeries",
    "StoredProgress",
    "StoredState",
    "SweepData",
    "SweepResults",
    "SweepSeries",
    "atomic_h5",
    "check_writable",
    "config_from_text",
    "existing",
    "open_file",
    "part_path",
    "read_batch",
    "read_config",
    "read_config_text",
    "read_fit",
    "read_run",
    "read_run_checkpoint",
    "read_status",
    "read_sweep",
    "read_sweep_checkpoint",
    "read_sweep_results",
    "read_sweep_series",
    "require",
    "results_only",
    "sweep_axes",
    "write_batch",
    "write_fit",
    "write_merged_sweep",
    "write_run",
    "write_sweep",
]
