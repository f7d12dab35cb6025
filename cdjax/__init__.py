"""cdjax: differentiable, batched contact dynamics of cohesive rigid spheres in JAX.

Reproduces Bartels, Unger, Kadau, Wolf & Kertész (2005), "The effect of contact torques
on porosity of cohesive powders".  Units: R = ρ = F_coh = 1, τ = sqrt(ρR⁴/F_coh) = 1.
"""

from cdjax.measure import ContactForces, angular_momentum, contact_forces, kinetic_energy, momentum
from cdjax.model import ContactSet, Model, State
from cdjax.params import ContactLaw, InputError, Rows
from cdjax.scene import Piston, make_scene
from cdjax.simulate import advance, run_steps
from cdjax.step import StepInfo, step

__version__ = "0.1.0"

__all__ = [
    "ContactForces",
    "ContactLaw",
    "ContactSet",
    "InputError",
    "Model",
    "Piston",
    "Rows",
    "State",
    "StepInfo",
    "__version__",
    "advance",
    "angular_momentum",
    "contact_forces",
    "kinetic_energy",
    "make_scene",
    "momentum",
    "run_steps",
    "step",
]
