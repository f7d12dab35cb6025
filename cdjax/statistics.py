"""Seed statistics: means and standard errors of replicate results (numpy only).

Every seed-mean ± SEM that cdjax or its studies report comes from here, so that an
estimate means the same thing everywhere: the sample standard deviation with Bessel's
correction (ddof = 1) over √n, NaN for a single value.
"""

from __future__ import annotations

import math

import numpy as np


def mean_sem(values: np.ndarray | None) -> tuple[float | None, float | None]:
    """Mean and standard error of the mean of all of ``values`` (e.g. one grid point's
    seeds); ``(None, None)`` for ``None``, SEM NaN for a single value, both NaN for none
    (e.g. every seed of a point cut)."""
    if values is None:
        return None, None
    v = np.asarray(values, float)
    n = v.size
    if n == 0:  # (np.mean would warn about the empty slice and give NaN)
        return math.nan, math.nan
    sem = float(np.std(v, ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
    return float(np.mean(v)), sem


def sem_along(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Standard errors of the mean along ``axis`` (NaN where fewer than two values;
    NaN entries are left out)."""
    v = np.asarray(values, float)
    n = np.sum(np.isfinite(v), axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        sd = np.nanstd(v, axis=axis, ddof=1) if v.shape[axis] > 1 else np.full(n.shape, np.nan)
        return np.where(n > 1, sd / np.sqrt(np.maximum(n, 1)), np.nan)


__all__ = ["mean_sem", "sem_along"]
