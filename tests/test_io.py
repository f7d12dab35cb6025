"""The readers of cdjax.io that studies use, on tiny hand-made files: a sweep's series
(scene numbers in the file's grid, a part holding some seeds) and a file's status."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from cdjax import io
from cdjax.errors import FileFormatError


def part_file(path: Path, series: bool = True) -> Path:
    """A sweep file of grid (2, 1) × 2 seeds holding seed 0 only: scenes 0 and 2."""
    with h5py.File(path, "w") as f:
        f.attrs.update({"format": io.SWEEP_FORMAT, "status": "finished", "wall_time_s": 12.5})
        f.create_dataset("porosity", data=np.full((2, 1, 2), 0.5))
        if series:
            for b, mu_t in ((0, 0.0), (2, 1.0)):
                g = f.create_group(f"series/scene_{b:03d}")
                g.attrs.update({"mu_t": mu_t, "seed": 0})
                g.create_dataset("time", data=np.arange(3.0) + b)
                g.create_dataset("porosity", data=np.array([0.9, 0.8, 0.7]))
    return path


def test_sweep_series_are_numbered_by_scene_in_the_files_grid(tmp_path: Path):
    stored = io.read_sweep_series(part_file(tmp_path / "part.h5"))
    assert stored.shape == (2, 1, 2) and list(stored.scenes) == [0, 2]
    assert stored.attrs["wall_time_s"] == 12.5 and stored.attrs["status"] == "finished"
    two = stored.scenes[2]
    assert two.attrs == {"mu_t": 1.0, "seed": 0} and isinstance(two.attrs["mu_t"], float)
    np.testing.assert_array_equal(two.arrays["time"], [2.0, 3.0, 4.0])
    only = io.read_sweep_series(tmp_path / "part.h5", ("time",))
    assert set(only.scenes[0].arrays) == {"time"}
    assert io.read_status(tmp_path / "part.h5", "sweep") == "finished"


def test_a_file_without_series_or_status_is_named(tmp_path: Path):
    """A merged sweep file holds no series (its parts do); a file without ``status`` is
    not a complete cdjax file; either error names the file and what it lacks."""
    path = part_file(tmp_path / "merged.h5", series=False)
    with pytest.raises(FileFormatError, match=r"merged\.h5 has no 'series'"):
        io.read_sweep_series(path)
    with h5py.File(path, "a") as f:
        del f.attrs["status"]
    with pytest.raises(FileFormatError, match=r"merged\.h5 has no 'status' attribute"):
        io.read_status(path, "sweep")
    with pytest.raises(FileFormatError, match="is a cdjax sweep file, not a compaction file"):
        io.read_run(path)
