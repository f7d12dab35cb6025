"""Packing measures of host arrays (NumPy only, no JAX): what a picture or a report
computes from positions read from a file without building a scene.

Units: lengths in R (sphere radius).
"""

from __future__ import annotations

import numpy as np


def deposit_porosity(positions: np.ndarray, box: tuple[float, float], radius: float = 1.0) -> float:
    """Porosity (fraction, 0–1) of the spheres ``positions`` (N, 3) [R] of radius
    ``radius`` [R] in the periodic box ``box`` = (Lx, Ly) [R], measured from the floor up
    to the highest sphere's top."""
    height = float(np.max(positions[:, 2])) + radius
    return 1.0 - len(positions) * 4.0 / 3.0 * np.pi * radius**3 / (box[0] * box[1] * height)
