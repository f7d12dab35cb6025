"""Tolerances that several modules must share (no JAX, no NumPy): the sweep grids, the
sweep files' lookups and the surrogate decide alike when two values are the same.
"""

from __future__ import annotations

#: Two grid values closer than this (``numpy.isclose`` tolerances) are the same value.
SAME_VALUE = {"rtol": 1e-9, "atol": 1e-12}
