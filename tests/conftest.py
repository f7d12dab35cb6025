"""Shared test setup: 64-bit JAX (enabled at import, before any array is built)."""

from __future__ import annotations

import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

# Make ``import cdjax`` work under plain ``pytest`` too (not only ``python -m pytest``).
_ROOT = str(Path(__file__).resolve().parents[1])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

#: Sphere mass and moment of inertia in the units of the project (R = ρ = 1).
SPHERE_MASS = 4.0 * 3.141592653589793 / 3.0
SPHERE_INERTIA = 0.4 * SPHERE_MASS
