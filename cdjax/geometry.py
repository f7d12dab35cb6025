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


def slab_porosity(
    positions: np.ndarray, box: tuple[float, float], z_low: float, z_high: float, radius: float = 1.0
) -> float:
    """Porosity (fraction, 0–1) of the horizontal slab z_low < z < z_high [R] of the box:
    the exact volume of the spheres (radius ``radius`` [R]) inside it, caps included.

    Unlike Eq. (5)'s porosity, which counts the space up to the piston (or the highest
    sphere), a slab away from both walls sees the packing's bulk: its value does not
    depend on how far the top surface's highest asperity reaches.
    """
    z = np.asarray(positions, float)[:, 2]
    lo, hi = np.clip(z_low - z, -radius, radius), np.clip(z_high - z, -radius, radius)

    def primitive(u: np.ndarray) -> np.ndarray:  # ∫ π(R² − u²) du
        return np.pi * (radius**2 * u - u**3 / 3.0)

    solid = float(np.sum(primitive(hi) - primitive(lo)))
    return 1.0 - solid / (box[0] * box[1] * (z_high - z_low))
