"""Batch files: the checkpoint of a study's batch of compactions (scenes named by labels;
no results — the study keeps its configs and results).  Layout in :func:`write_batch`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from cdjax import __version__
from cdjax.io.checkpoint import (
    Checkpoint,
    read_batch_checkpoint,
    read_state,
    write_batch_checkpoint,
    write_series,
)
from cdjax.io.common import BATCH_FORMAT, atomic_h5, decoded, open_file, require

if TYPE_CHECKING:  # annotations only: io imports no run module
    from cdjax.driver import RunProgress
    from cdjax.model import State


def write_batch(
    path: str | Path, labels: Sequence[str], states: State, progress: RunProgress, initial: list[np.ndarray]
) -> None:
    """Write the checkpoint of a study's batch of compactions (any scenes, each named by
    a label, e.g. its config overrides as JSON); atomic.  The study keeps its configs:
    this file holds what a resume needs and no results.

    Layout: attributes ``format`` ("cdjax.batch"), ``cdjax_version``, ``status``;
    dataset ``labels`` (B strings); ``initial/positions`` (B, N, 3) [R]; ``series/scene_BBB/``;
    ``checkpoint/`` as in a sweep file (:func:`cdjax.io.write_sweep`).
    """
    with atomic_h5(path) as f:
        f.attrs["format"] = BATCH_FORMAT
        f.attrs["cdjax_version"] = __version__
        f.create_dataset("labels", data=list(labels), dtype=h5py.string_dtype())
        f.attrs["status"] = "finished" if progress.finished else "interrupted"
        f.create_dataset("initial/positions", data=np.stack(initial))
        series = f.create_group("series")
        for b, p in zip(progress.indices, progress.scenes, strict=True):
            write_series(series.create_group(f"scene_{b:03d}"), p.series)
        write_batch_checkpoint(f.create_group("checkpoint"), states, progress)


def read_batch(path: str | Path, reader: str | None = None) -> tuple[list[str], Checkpoint]:
    """The labels and checkpoint that :func:`write_batch` wrote (``config_text`` empty)."""
    with open_file(path, "batch", reader) as f:
        labels = [decoded(x) for x in require(f, "labels", "batch")[()]]
        initial = np.asarray(require(f, "initial/positions", "batch"))
        g = require(f, "checkpoint", "batch")
        scenes, indices = read_batch_checkpoint(g, f["series"])
        return labels, Checkpoint("", initial, read_state(g), scenes, indices, float(g.attrs["wall_time"]))
