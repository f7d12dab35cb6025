"""Measurements on a state: contact forces, energies, momenta."""

from __future__ import annotations

import jax.numpy as jnp

from cdjax._pytree import pytree_dataclass
from cdjax.model import EMPTY_KEY, Model, State

Array = jnp.ndarray


@pytree_dataclass
class ContactForces:
    """Forces and torques of every contact of the last step (impulses / dt).

    Attributes:
      i, j: (C,) bodies joined (i < j; j = N floor, N + 1 piston); empty slots: -1, -1.
      valid: (C,) slot in use.
      normal: (C, 3) unit normal from i towards j.
      gap: (C,) gap at the start of the step, in R.
      normal_force: (C,) F_n = F_exc − F_coh (repulsive positive), in F_coh (Eq. 1).
      force: (C, 3) total force on body j, in F_coh (the force on i is −force).  Applied
        at the contact point, midway across the gap.
      torsion: (C,) torsion torque T_n about the normal, on j, in F_coh·R (Eq. 3).
      rolling: (C, 3) rolling torque T_t (tangent plane), on j, in F_coh·R (Eq. 4).
    """

    i: Array
    j: Array
    valid: Array
    normal: Array
    gap: Array
    normal_force: Array
    force: Array
    torsion: Array
    rolling: Array


def contact_forces(model: Model, state: State) -> ContactForces:
    """The contact forces and torques of the step that produced ``state``."""
    c = state.contacts
    n = model.n_spheres
    dt = model.dt
    valid = c.key != EMPTY_KEY
    zeros = jnp.zeros_like(c.excluded)
    vec0 = jnp.zeros_like(c.normal)
    cohesion = zeros if c.cohesion is None else c.cohesion
    normal_force = (c.excluded - cohesion) / dt
    tangential = vec0 if c.sliding is None else c.sliding / dt
    return ContactForces(
        i=jnp.where(valid, c.key // (n + 2), -1),
        j=jnp.where(valid, c.key % (n + 2), -1),
        valid=valid,
        normal=c.normal,
        gap=c.gap,
        normal_force=normal_force,
        force=normal_force[:, None] * c.normal + tangential,
        torsion=zeros if c.torsion is None else c.torsion / dt,
        rolling=vec0 if c.rolling is None else c.rolling / dt,
    )


def kinetic_energy(model: Model, state: State) -> Array:
    """Translational + rotational kinetic energy of spheres and piston, in F_coh·R."""
    e = 0.5 * jnp.sum(jnp.sum(state.velocity**2, -1) / model.inv_mass)
    e = e + 0.5 * jnp.sum(jnp.sum(state.angular_velocity**2, -1) / model.inv_inertia)
    if model.piston:
        e = e + 0.5 * state.piston_velocity**2 / model.piston_inv_mass
    return e


def momentum(model: Model, state: State) -> Array:
    """Total linear momentum of the spheres (3,), in ρR⁴/τ."""
    return jnp.sum(state.velocity / model.inv_mass[:, None], axis=0)


def angular_momentum(model: Model, state: State) -> Array:
    """Total angular momentum of the spheres about the origin (3,).

    Σ m x × v + I ω (no periodic unwrapping: use it for scenes away from the boundary).
    """
    orbital = jnp.cross(state.position, state.velocity / model.inv_mass[:, None])
    spin = state.angular_velocity / model.inv_inertia[:, None]
    return jnp.sum(orbital + spin, axis=0)
