"""Measurements on a state: contact forces, energies, momenta."""

from __future__ import annotations

import jax.numpy as jnp

from cdjax._pytree import pytree_dataclass
from cdjax.contacts import effective_radius
from cdjax.laws import coulomb_load
from cdjax.model import Model, State
from cdjax.space import periodic_xy_displacement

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
    dt = model.solver.dt
    valid = c.valid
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
    return translational_energy(model, state) + rotational_energy(model, state)


def rotational_energy(model: Model, state: State) -> Array:
    """Rotational kinetic energy of the spheres, in F_coh·R."""
    return 0.5 * jnp.sum(jnp.sum(state.angular_velocity**2, -1) / model.inv_inertia)


def translational_energy(model: Model, state: State) -> Array:
    """Translational kinetic energy of spheres and piston, in F_coh·R (the rest criterion's:
    at μ_n = 0 a sphere held by one or two contacts can turn forever about the axis
    through them, without sliding, and its spin never decays nor moves the packing)."""
    e = 0.5 * jnp.sum(jnp.sum(state.velocity**2, -1) / model.inv_mass)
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


def porosity(model: Model, state: State) -> Array:
    """Eq. (5): E = (V − V_grains)/V with V = Lx·Ly·(piston height)."""
    return porosity_of_height(model, state.piston_height)


def grains_volume(model: Model) -> Array:
    """V_grains = Σ 4πr³/3, in R³."""
    return jnp.sum(4.0 / 3.0 * jnp.pi * model.radius**3)


def solid_height(model: Model) -> Array:
    """V_grains/(Lx·Ly), in R: the height the spheres would fill without pores."""
    return grains_volume(model) / (model.box[0] * model.box[1])


def porosity_of_height(model: Model, height: Array) -> Array:
    """Eq. (5) for piston heights ``height`` (any shape), in R."""
    return 1.0 - grains_volume(model) / (model.box[0] * model.box[1] * height)


@pytree_dataclass
class Stress:
    """Eq. (8): σ = σ⁺ + σ⁻, each (3, 3), in F_coh/R² (compression positive).

    σ_ab = −(1/V) Σ_c F_a l_b with F the force on body i from body j and l the branch
    vector from i: the minimum-image centre-to-centre vector for sphere pairs, and the
    vector from the sphere's centre to its contact point on the wall plane for floor and
    piston contacts (without the wall contacts a column of k spheres would lose σ_zz/k;
    with the wall point the branch vectors of a column add up to the piston height
    exactly, so σ_zz = p holds to round-off at equilibrium, overlaps included).  σ⁺ sums the
    compressive contacts (F_n > 0), σ⁻ the tensile ones (F_n < 0).
    """

    total: Array
    plus: Array
    minus: Array


def branch_vectors(model: Model, state: State, forces: ContactForces) -> Array:
    """(C, 3) branch vectors l of every contact slot (zero for empty slots)."""
    n = model.n_spheres
    i = jnp.clip(forces.i, 0, n - 1)
    j = jnp.clip(forces.j, 0, n - 1)
    pair = forces.j < n
    d = periodic_xy_displacement(model.box)(state.position[j], state.position[i])
    to_wall = (model.radius[i] + forces.gap)[:, None] * forces.normal
    return jnp.where(forces.valid[:, None], jnp.where(pair[:, None], d, to_wall), 0.0)


def stress(model: Model, state: State, volume: Array | float | None = None) -> Stress:
    """The stress tensor of Eq. (8) and its compressive/tensile parts.

    ``volume`` defaults to V = Lx·Ly·(piston height); scenes without a piston must give it.
    """
    if volume is None:
        if not model.piston:
            raise ValueError("stress: this scene has no piston; pass the volume V explicitly.")
        volume = model.box[0] * model.box[1] * state.piston_height
    forces = contact_forces(model, state)
    branch = branch_vectors(model, state, forces)
    # −F_on_i ⊗ l / V summed over each sign class: one contraction over the contacts
    # each (a matrix product, not a (C, 3, 3) array)
    force = forces.force / volume

    def part(selected: Array) -> Array:
        return jnp.einsum("ca,cb->ab", jnp.where(selected[:, None], force, 0.0), branch)

    plus, minus = part(forces.normal_force > 0), part(forces.normal_force < 0)
    return Stress(total=plus + minus, plus=plus, minus=minus)


@pytree_dataclass
class ContactStatistics:
    """Counts and fractions over the force-carrying contacts of the last step.

    Attributes:
      coordination: mean number of force-carrying sphere–sphere contacts per sphere.
      n_pairs, n_floor, n_piston: force-carrying contacts of each kind.
      n_closed: contacts with λ > 0 (excluded-volume force), the ones with thresholds.
      sliding: fraction of closed contacts whose |F_t| is at the Coulomb limit μλ (or
        μ·max(F_n, 0), ``law.sliding_threshold``), within ``rel_tol``.
      rolling: fraction of closed contacts whose |T_t| is at μ_t λ r_eff.
      twisting: fraction of closed contacts whose |T_n| is at μ_n λ r_eff.
    """

    coordination: Array
    n_pairs: Array
    n_floor: Array
    n_piston: Array
    n_closed: Array
    sliding: Array
    rolling: Array
    twisting: Array


def contact_statistics(model: Model, state: State, rel_tol: float = 1e-3) -> ContactStatistics:
    """Coordination number and the fractions of contacts at a friction threshold."""
    forces = contact_forces(model, state)
    c = state.contacts
    n = model.n_spheres
    dt = model.solver.dt
    law = model.law
    i = jnp.clip(forces.i, 0, n - 1)
    j = jnp.clip(forces.j, 0, n - 1)
    pair = forces.valid & (forces.j < n)
    r_eff = effective_radius(model.radius[i], model.radius[j], pair)
    tangential = forces.force - forces.normal_force[:, None] * forces.normal
    carrying = forces.valid & ((jnp.abs(forces.normal_force) > 0) | (jnp.sum(tangential**2, -1) > 0))
    lam = c.excluded / dt
    cohesion_force = None if c.cohesion is None else c.cohesion / dt
    closed = forces.valid & (lam > 0)
    n_closed = jnp.sum(closed)

    def at_threshold(value: Array, limit: Array) -> Array:
        hit = closed & (limit > 0) & (value >= (1.0 - rel_tol) * limit)
        return jnp.sum(hit) / jnp.maximum(n_closed, 1)

    t_norm = jnp.sqrt(jnp.sum(tangential**2, -1))
    roll = jnp.sqrt(jnp.sum(forces.rolling**2, -1))
    return ContactStatistics(
        coordination=2.0 * jnp.sum(carrying & pair) / n,
        n_pairs=jnp.sum(carrying & pair),
        n_floor=jnp.sum(carrying & (forces.j == n)),
        n_piston=jnp.sum(carrying & (forces.j == n + 1)),
        n_closed=n_closed,
        sliding=at_threshold(t_norm, law.mu * coulomb_load(lam, cohesion_force, law.sliding_threshold)),
        rolling=at_threshold(roll, law.mu_t * lam * r_eff),
        twisting=at_threshold(jnp.abs(forces.torsion), law.mu_n * lam * r_eff),
    )
