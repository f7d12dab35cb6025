"""Shared test setup: 64-bit JAX (enabled at import, before any array is built) and a
persistent compilation cache.

Most of the suite's time is XLA compiling small programs.  Compiled programs are cached
on disk (``.pytest_cache/jax``, or ``$CDJAX_JAX_CACHE``; ``CDJAX_JAX_CACHE=off`` turns it
off): the two xdist workers share what either compiled, and a second run of the suite
compiles almost nothing.  A cache hit is the same executable, so results do not change.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

_CACHE = os.environ.get("CDJAX_JAX_CACHE", str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax"))
if _CACHE != "off":
    jax.config.update("jax_compilation_cache_dir", _CACHE)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)

# Make ``import cdjax`` work under plain ``pytest`` too (not only ``python -m pytest``).
_ROOT = str(Path(__file__).resolve().parents[1])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

#: Sphere mass and moment of inertia in the units of the project (R = ρ = 1).
SPHERE_MASS = 4.0 * 3.141592653589793 / 3.0
SPHERE_INERTIA = 0.4 * SPHERE_MASS
