"""What a file holds to resume a run: a state's arrays, a scene's progress (series,
rest monitor, last verdict) and a batch's scenes — shared by compaction, sweep and batch
files (NumPy ↔ HDF5 groups; states are converted with NumPy, so no JAX is imported).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import h5py
import numpy as np

from cdjax.errors import FileFormatError

if TYPE_CHECKING:  # annotations only: io imports no run module
    from cdjax.driver import Progress, RunProgress, Series
    from cdjax.model import State

_STATE_ARRAYS = (
    "position",
    "velocity",
    "angular_velocity",
    "piston_height",
    "piston_velocity",
    "time",
    "step",
)
#: A float32 state's rounding remainders (compensated coordinates; none in float64).
_LOW_ARRAYS = ("position_low", "piston_height_low")


@dataclasses.dataclass
class StoredState:
    """A state's arrays as a file holds them (NumPy; one scene, or a stacked batch with a
    leading axis).  :func:`cdjax.compaction.restore_state` puts them into a fresh state.

    ``arrays``: ``position``, ``velocity``, ``angular_velocity`` (…, N, 3) [R, R/τ, 1/τ],
    ``piston_height`` [R], ``piston_velocity`` [R/τ], ``time`` [τ], ``step``, and a
    float32 state's ``position_low``, ``piston_height_low`` [R] (absent: zeros);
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


def write_series(g: h5py.Group, series: Series) -> None:
    for k, v in series.arrays().items():
        g.create_dataset(k, data=v)


def read_series(g: h5py.Group) -> dict[str, list]:
    return {k: np.asarray(v).tolist() for k, v in g.items()}


def write_state(g: h5py.Group, state: State) -> None:
    """The arrays of a state (one scene, or a stacked batch with a leading axis)."""
    for name in _STATE_ARRAYS + _LOW_ARRAYS:
        if getattr(state, name) is not None:
            g.create_dataset(name, data=np.asarray(getattr(state, name)))
    c = g.create_group("contacts")
    for field in dataclasses.fields(state.contacts):
        value = getattr(state.contacts, field.name)
        if value is not None:
            c.create_dataset(field.name, data=np.asarray(value))
    g.attrs["neighbor_capacity"] = state.neighbors.spec.capacity


def read_state(g: h5py.Group) -> StoredState:
    """What :func:`write_state` stored."""
    contacts = {k: np.asarray(v) for k, v in g["contacts"].items()}
    if "travel" not in contacts:
        raise FileFormatError(
            f"{g.file.filename} was written by an earlier cdjax (no contact travel, which the "
            "blocked-state criterion needs): it cannot be resumed; start the run again."
        )
    return StoredState(
        arrays={k: np.asarray(g[k]) for k in _STATE_ARRAYS + _LOW_ARRAYS if k in g},
        contacts=contacts,
        neighbor_capacity=int(g.attrs["neighbor_capacity"]),
    )


def write_monitor(g: h5py.Group, progress: Progress) -> None:
    """The rest monitor's memory (``monitor/``) and its last verdict (``verdict`` attributes)."""
    if progress.monitor is not None:
        m = g.create_group("monitor")
        for k, v in progress.monitor.to_arrays().items():
            m.create_dataset(k, data=v)
    if progress.verdict is not None:
        v = g.create_group("verdict")
        v.attrs.update(dataclasses.asdict(progress.verdict))


def read_monitor(g: h5py.Group) -> tuple[dict[str, np.ndarray] | None, dict[str, Any] | None]:
    """What :func:`write_monitor` stored: the monitor's arrays and the verdict's fields."""
    monitor = {k: np.asarray(v) for k, v in g["monitor"].items()} if "monitor" in g else None
    verdict = {k: _scalar(v) for k, v in g["verdict"].attrs.items()} if "verdict" in g else None
    return monitor, verdict


def _scalar(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


def write_batch_checkpoint(g: h5py.Group, states: State, progress: RunProgress) -> None:
    """A stacked batch's state, its scenes' numbers, steps, flags and rest monitors."""
    write_state(g, states)
    g.attrs["wall_time"] = progress.wall_time
    g.create_dataset("indices", data=np.asarray(progress.indices, np.int64))
    for name in ("steps", "blocked", "finished"):
        g.create_dataset(name, data=np.array([getattr(p, name) for p in progress.scenes]))
    for b, p in zip(progress.indices, progress.scenes, strict=True):
        write_monitor(g.create_group(f"scene_{b:03d}"), p)


def read_batch_checkpoint(g: h5py.Group, series: h5py.Group) -> tuple[list[StoredProgress], list[int] | None]:
    """The scenes' progress of what :func:`write_batch_checkpoint` stored (their series
    from ``series/scene_BBB``) and their numbers (None: a file from before split sweeps)."""
    indices = [int(b) for b in g["indices"]] if "indices" in g else None
    numbers = range(len(g["steps"])) if indices is None else indices
    scenes = []
    for k, b in enumerate(numbers):
        monitor, verdict = read_monitor(g[f"scene_{b:03d}"])
        scenes.append(
            StoredProgress(
                steps=int(g["steps"][k]),
                blocked=bool(g["blocked"][k]),
                finished=bool(g["finished"][k]),
                series=read_series(series[f"scene_{b:03d}"]),
                monitor=monitor,
                verdict=verdict,
            )
        )
    return scenes, indices
