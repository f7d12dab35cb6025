"""The two modules of jax-md cdjax uses (``partition``: neighbour lists, ``dataclasses``),
loaded without the rest of jax-md.

``import jax_md`` runs its package ``__init__``, which imports every module — energy
functions, the e3nn/NequIP networks (with SciPy), rigid bodies with their module-level
JAX computations: 7 s of every process's start on a 2-core machine, against 0.2 s for
what cdjax needs.  So when jax-md is not imported yet, its package is stood in for by an
empty module with jax-md's search path while those submodules load, and removed again:
a later ``import jax_md`` runs the real ``__init__`` and finds the same submodule objects
(one ``NeighborList`` class).  When jax-md is imported already, its modules are used as
they are.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types


def _load(*names: str) -> tuple[types.ModuleType, ...]:
    if "jax_md" in sys.modules:
        return tuple(importlib.import_module(f"jax_md.{n}") for n in names)
    spec = importlib.util.find_spec("jax_md")
    if spec is None or spec.submodule_search_locations is None:
        raise ModuleNotFoundError("cdjax needs jax-md: pip install 'jax-md>=0.2.29'", name="jax_md")
    stand_in = types.ModuleType("jax_md")
    stand_in.__path__ = list(spec.submodule_search_locations)
    stand_in.__spec__ = spec
    sys.modules["jax_md"] = stand_in
    try:
        return tuple(importlib.import_module(f"jax_md.{n}") for n in names)
    finally:
        if sys.modules.get("jax_md") is stand_in:
            del sys.modules["jax_md"]


partition, dataclasses = _load("partition", "dataclasses")

__all__ = ["dataclasses", "partition"]
