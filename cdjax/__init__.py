"""cdjax: differentiable, batched contact dynamics of cohesive rigid spheres in JAX.

Reproduces Bartels, Unger, Kadau, Wolf & Kertész (2005), "The effect of contact torques
on porosity of cohesive powders".  Units: R = ρ = F_coh = 1, τ = sqrt(ρR⁴/F_coh) = 1.

The names below are imported on first use (PEP 562): importing jax-md starts JAX's
backend, and a program that wants several CPU devices (``XLA_FLAGS``) or
``jax.distributed`` must set that up first — ``cdjax sweep`` does, after ``import cdjax``.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "ContactForces": "cdjax.measure",
    "angular_momentum": "cdjax.measure",
    "contact_forces": "cdjax.measure",
    "kinetic_energy": "cdjax.measure",
    "momentum": "cdjax.measure",
    "ContactSet": "cdjax.model",
    "Model": "cdjax.model",
    "State": "cdjax.model",
    "Acceleration": "cdjax.params",
    "Cohesion": "cdjax.params",
    "ContactLaw": "cdjax.params",
    "Piston": "cdjax.params",
    "Precision": "cdjax.params",
    "Rows": "cdjax.params",
    "SlidingThreshold": "cdjax.params",
    "SolverOptions": "cdjax.params",
    "FileFormatError": "cdjax.errors",
    "InputError": "cdjax.errors",
    "make_scene": "cdjax.scene",
    "advance": "cdjax.simulate",
    "StepInfo": "cdjax.timestep",
    "step": "cdjax.timestep",
}

__all__ = sorted([*_EXPORTS, "__version__"])


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    try:
        return importlib.import_module(f"cdjax.{name}")  # submodules, e.g. cdjax.batch
    except ModuleNotFoundError as err:
        if err.name != f"cdjax.{name}":
            raise
        raise AttributeError(f"module 'cdjax' has no attribute {name!r}") from None


def __dir__() -> list[str]:
    return __all__
