"""The Moreau–Jean time step: free motion, contact impulses, velocity and position update.

One step of length dt (Unger & Kertész's contact dynamics, implicit in the velocities):

1. free velocities from the external forces: v_free = v + dt·F_ext/m (spheres), the
   piston's from its load, ω_free = ω + dt·T_ext/I;
2. contact impulses from :func:`cdjax.solver.solve` such that the end-of-step velocities
   satisfy the contact laws, the normal one on the predicted gap g + dt·u_n ≥ 0;
3. positions x ← x + dt·v_end (spheres carry no orientation), piston h ← h + dt·v_p.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from cdjax import compensated
from cdjax._pytree import pytree_dataclass, replace
from cdjax.contacts import ContactFrame, detect, local_to_world, world_to_local
from cdjax.laws import carried_cohesion, cohesion_switch
from cdjax.measure import kinetic_energy, stress
from cdjax.model import ContactSet, Model, State
from cdjax.neighbors import Neighbors
from cdjax.params import TOUCH, Cohesion
from cdjax.solver import (
    Impulses,
    Problem,
    Residual,
    local_blocks,
    relative_motion,
    solve,
    split_counts,
)
from cdjax.space import wrap_xy

Array = jnp.ndarray


@pytree_dataclass
class StepInfo:
    """Diagnostics of one step.

    Attributes:
      neighbor_overflow: the neighbour list was too small (pairs or cells).
      contact_overflow: the contact set was too small (``n_contacts`` > its slots).
        After either (:attr:`overflow`) the step's result is invalid and must be redone
        with larger buffers (:func:`cdjax.buffers.grow`; :func:`cdjax.simulate.advance`
        does this).
      n_contacts: number of contacts found (may exceed the contact capacity).
      residual: solver residual of the end-of-step velocities (R/τ).
      max_overlap: largest overlap −g at the start of the step, in R (0 if none).
      max_displacement: largest distance a sphere moved in the step, in R.  Must stay
        below ``model.solver.margin`` or approaching pairs may be missed (tunnelling).
      kinetic_energy: of spheres and piston at the end of the step, in F_coh·R.
      piston_height, piston_velocity: at the end of the step, in R and R/τ.
      piston_support: total upward contact force on the piston during the step, in F_coh
        (equals the load when the piston is in force balance).
      stress: (3, 3, 3) the stress tensors σ, σ⁺, σ⁻ of Eq. (8) of the step's contact
        forces, in F_coh/R² (zero without a piston: no volume).  A blocked state's stress
        is their mean over the rest window (:mod:`cdjax.rest`): with a finite K the
        forces of a single step jitter (float32, K = 20: the piston's support by ±35%).
    """

    neighbor_overflow: Array
    contact_overflow: Array
    n_contacts: Array
    residual: Residual
    max_overlap: Array
    max_displacement: Array
    kinetic_energy: Array
    piston_height: Array
    piston_velocity: Array
    piston_support: Array
    stress: Array

    @property
    def overflow(self) -> Array:
        """A buffer was too small: the step must be redone (see the attributes)."""
        return self.neighbor_overflow | self.contact_overflow


def body_arrays(model: Model, state: State) -> tuple[Array, Array]:
    """(B, 6) inverse masses and free velocities of all bodies (spheres, floor, piston).

    The floor has no degrees of freedom (zero inverse mass); the piston moves only in z.
    """
    dtype = state.position.dtype
    n = model.n_spheres
    inv_m = jnp.broadcast_to(model.inv_mass[:, None], (n, 3))
    inv_i = jnp.broadcast_to(model.inv_inertia[:, None], (n, 3))
    zero3 = jnp.zeros((1, 3), dtype)
    piston_inv = jnp.where(model.piston, model.piston_inv_mass, 0.0).astype(dtype)
    piston_row = jnp.concatenate([jnp.zeros((2,), dtype), piston_inv[None], jnp.zeros((3,), dtype)])
    inv_mass6 = jnp.concatenate(
        [
            jnp.concatenate([inv_m, inv_i], axis=1),
            jnp.zeros((1, 6), dtype),
            piston_row[None],
        ]
    )
    dt = model.solver.dt
    v = state.velocity + dt * model.external_force * model.inv_mass[:, None]
    w = state.angular_velocity + dt * model.external_torque * model.inv_inertia[:, None]
    vp = piston_free_velocity(model, state, piston_inv)
    piston_v = jnp.concatenate([jnp.zeros((2,), dtype), vp[None], jnp.zeros((3,), dtype)])
    velocity6 = jnp.concatenate(
        [jnp.concatenate([v, w], axis=1), jnp.concatenate([zero3, zero3], 1), piston_v[None]]
    )
    return inv_mass6, velocity6


def piston_load_at(model: Model, time: Array) -> Array:
    """The piston's load at ``time`` [τ], in F_coh: F, or F·t/T during a ramp of
    ``model.piston_ramp_time`` T > 0."""
    ramp = model.piston_ramp_time
    fraction = jnp.clip(time / jnp.where(ramp > 0, ramp, 1.0), 0.0, 1.0)
    return model.piston_load * jnp.where(ramp > 0, fraction, 1.0)


def piston_free_velocity(model: Model, state: State, piston_inv: Array) -> Array:
    """The piston's velocity before contact impulses: its velocity plus dt times the load
    over its mass (the load at mid-step, :func:`piston_load_at`: the exact impulse of a
    linear ramp).  With ``model.piston_max_speed`` v_max > 0 the load accelerates it to
    at most v_max downward: a governor on the drive, not a constraint — it never brakes a
    piston already faster (the contacts' impulses act in full either way)."""
    dt = model.solver.dt
    load = piston_load_at(model, (state.step.astype(dt.dtype) + 0.5) * dt)
    v = state.piston_velocity - dt * load * piston_inv
    cap = model.piston_max_speed
    governed = jnp.maximum(v, jnp.minimum(state.piston_velocity, -cap))
    return jnp.where(cap > 0, governed, v)


def persisting(previous: ContactSet, frame: ContactFrame) -> tuple[Array, Array]:
    """For every slot of ``frame``: its slot in ``previous`` and 1.0 if the contact was
    there (0.0 for a new contact or an empty slot)."""
    pos = jnp.clip(jnp.searchsorted(previous.key, frame.key), 0, previous.capacity - 1)
    found = frame.valid & (previous.key[pos] == frame.key)
    return pos, found.astype(frame.gap.dtype)


def bonded(model: Model, previous: ContactSet, frame: ContactFrame, pos: Array, keep: Array) -> Array:
    """(C,) 1.0 for the contacts that hold a bond at the step's start
    (:attr:`cdjax.params.Cohesion.BOND`): touching (gap ≤ :data:`cdjax.params.TOUCH`), or
    persisting (``pos``, ``keep``: :func:`persisting`) from a step in which they were
    pressed (Λ > 0) or bonded (:func:`cdjax.laws.carried_cohesion`).  Whether the bond
    still holds is then the cohesion switch's gap < d_coh: opened from contact, it breaks
    after the work F_coh·d_coh."""
    touching = frame.gap <= TOUCH[model.solver.dtype]
    if previous.cohesion is None:
        return touching.astype(frame.gap.dtype)
    law, solver = model.law, model.solver
    cohesive = carried_cohesion(previous.cohesion[pos], law.f_coh, solver.dt, solver.smoothing)
    held = (previous.excluded[pos] > 0) | cohesive
    return jnp.where(touching | ((keep > 0) & held), 1.0, 0.0).astype(frame.gap.dtype)


def warm_start(previous: ContactSet, frame: ContactFrame, pos: Array, keep: Array) -> Impulses:
    """Impulses of the previous step for contacts that persist, in the new local frames
    (``pos``, ``keep``: the match of :func:`persisting`)."""

    def vector(world: Array | None) -> Array | None:
        return None if world is None else keep[:, None] * world_to_local(frame, world[pos])

    def scalar(x: Array | None) -> Array | None:
        return None if x is None else keep * x[pos]

    return Impulses(
        normal=scalar(previous.excluded),
        sliding=vector(previous.sliding),
        torsion=scalar(previous.torsion),
        rolling=vector(previous.rolling),
    )


def travel_rate(frame: ContactFrame, v6: Array) -> Array:
    """(C, 8) rate of :attr:`cdjax.model.ContactSet.travel` under the velocities ``v6``,
    in R/τ: the contact points' relative normal velocity u_n, their tangential (sliding)
    velocity (3, world frame), and r_eff times the relative angular velocity's tangential
    (rolling, 3) and normal (twist, 1) parts."""
    u, omega = relative_motion(frame, v6)
    n = frame.normal
    u_n = jnp.sum(u * n, -1, keepdims=True)
    w_n = jnp.sum(omega * n, -1, keepdims=True)
    r = frame.r_eff[:, None]
    return jnp.concatenate([u_n, u - u_n * n, r * (omega - w_n * n), r * w_n], axis=-1)


def record(frame: ContactFrame, p: Impulses, cohesion: Array | None, travel: Array) -> ContactSet:
    """Store a step's contacts and impulses in the world frame."""

    def vector(local: Array | None) -> Array | None:
        return None if local is None else local_to_world(frame, local)

    return ContactSet(
        key=frame.key,
        normal=frame.normal,
        gap=frame.gap,
        excluded=p.normal,
        cohesion=cohesion,
        sliding=vector(p.sliding),
        torsion=p.torsion,
        rolling=vector(p.rolling),
        travel=travel,
    )


@pytree_dataclass
class Prepared:
    """What a step knows before its solve: the contact problem and its warm start.

    Attributes:
      problem: the solver's problem (:class:`cdjax.solver.Problem`).
      warm: impulses of the previous step for persisting contacts.
      travel: the persisting contacts' accumulated relative motion (0 for new ones).
      neighbors: the neighbour list updated to the step's start positions.
      n_found: number of contacts found (may exceed the buffer).
      neighbor_overflow, contact_overflow: a buffer was too small (see :class:`StepInfo`).
    """

    problem: Problem
    warm: Impulses
    travel: Array
    neighbors: Neighbors
    n_found: Array
    neighbor_overflow: Array
    contact_overflow: Array


def prepare(model: Model, state: State) -> Prepared:
    """Neighbour list, contact detection and frames, targets, local blocks (pure)."""
    dt = model.solver.dt
    n = model.n_spheres
    neighbors = state.neighbors.update(state.position)
    low = None if state.position_low is None else (state.position_low, state.piston_height_low)
    frame, n_found = detect(
        model, state.position, state.piston_height, neighbors, state.contacts.capacity, low
    )
    contact_overflow = n_found > state.contacts.capacity
    valid = frame.valid.astype(state.position.dtype)

    inv_mass6, velocity6 = body_arrays(model, state)
    gap = frame.gap
    beta = model.solver.overlap_correction
    target = -(jnp.maximum(gap, 0.0) + beta * jnp.minimum(gap, 0.0)) / dt
    wall = frame.j >= n
    pos, keep = persisting(state.contacts, frame)  # (one key match for all that persists)
    cohesion = None
    if model.rows.cohesion:
        cohesive = cohesion_switch(gap, model.law.d_coh, model.solver.smoothing)
        if model.law.cohesion == Cohesion.BOND:
            cohesive = cohesive * bonded(model, state.contacts, frame, pos, keep)
        if not model.law.wall_cohesion:
            cohesive = jnp.where(wall, 0.0, cohesive)
        cohesion = valid * cohesive * (model.law.f_coh * dt)
    problem = Problem(
        frame=frame,
        inv_mass6=inv_mass6,
        velocity6=velocity6,
        target=target,
        cohesion=cohesion,
        blocks=local_blocks(
            frame, inv_mass6, split_counts(frame, model.n_bodies, model.solver.mass_splitting)
        ),
        valid=valid,
        friction=None if model.law.wall_friction else jnp.where(wall, 0.0, 1.0).astype(valid.dtype),
    )
    warm = warm_start(state.contacts, frame, pos, keep)
    travel = keep[:, None] * state.contacts.travel[pos]
    return Prepared(
        problem, warm, travel, neighbors, n_found, neighbors.did_buffer_overflow, contact_overflow
    )


def step(model: Model, state: State) -> tuple[State, StepInfo]:
    """Advance ``state`` by one time step dt.  Pure, jit- and vmap-compatible.

    Check ``info.overflow``: when set, the returned state must be discarded and the step
    redone with larger buffers (see :func:`cdjax.simulate.advance`).
    """
    dt = model.solver.dt
    n = model.n_spheres
    prep = prepare(model, state)
    problem, frame = prep.problem, prep.problem.frame
    impulses, v6, res = solve(model, problem, prep.warm)
    velocity6, gap, cohesion = problem.velocity6, frame.gap, problem.cohesion

    velocity = v6[:n, :3]
    travel = prep.travel + dt * problem.valid[:, None] * travel_rate(frame, v6)
    piston_velocity = v6[n + 1, 2] if model.piston else state.piston_velocity
    new_state = replace(
        state,
        **moved(model, state, dt * velocity, dt * piston_velocity),
        velocity=velocity,
        angular_velocity=v6[:n, 3:],
        piston_velocity=piston_velocity,
        time=(state.step + 1).astype(dt.dtype) * dt,  # not accumulated: exact in float32
        step=state.step + 1,
        contacts=record(frame, impulses, cohesion, travel),
        neighbors=prep.neighbors,
    )
    info = StepInfo(
        neighbor_overflow=prep.neighbor_overflow,
        contact_overflow=prep.contact_overflow,
        n_contacts=prep.n_found.astype(jnp.int32),
        residual=res,
        max_overlap=jnp.max(jnp.where(frame.valid, -gap, 0.0), initial=0.0),
        max_displacement=dt * jnp.sqrt(jnp.max(jnp.sum(velocity**2, -1))),
        kinetic_energy=kinetic_energy(model, new_state),
        piston_height=new_state.piston_height,
        piston_velocity=new_state.piston_velocity,
        piston_support=(v6[n + 1, 2] - velocity6[n + 1, 2])
        / (dt * jnp.where(model.piston_inv_mass > 0, model.piston_inv_mass, 1.0)),
        stress=step_stress(model, new_state),
    )
    return new_state, info


def info_shapes(model: Model, state: State) -> StepInfo:
    """The shapes and dtypes of ``step(model, state)``'s info (traced, not run)."""
    return jax.eval_shape(step, model, state)[1]


def zero_info(model: Model, state: State) -> StepInfo:
    """An all-zero :class:`StepInfo` with the shapes of ``step(model, state)``'s (the info
    of a step not taken)."""
    return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), info_shapes(model, state))


def moved(model: Model, state: State, displacement: Array, piston_displacement: Array) -> dict[str, Array]:
    """The state's positions after the step's displacements (x, y wrapped into the box):
    compensated sums where the state carries rounding remainders (float32)."""
    if state.position_low is None:
        return {
            "position": wrap_xy(state.position + displacement, model.box),
            "piston_height": state.piston_height + piston_displacement,
        }
    position, position_low = compensated.wrap_xy(
        *compensated.add(state.position, state.position_low, displacement), model.box
    )
    height, height_low = compensated.add(state.piston_height, state.piston_height_low, piston_displacement)
    return {
        "position": position,
        "position_low": position_low,
        "piston_height": height,
        "piston_height_low": height_low,
    }


def step_stress(model: Model, state: State) -> Array:
    """(3, 3, 3): σ, σ⁺, σ⁻ of ``state``'s contact forces (:func:`cdjax.measure.stress`)."""
    if not model.piston:
        return jnp.zeros((3, 3, 3), state.position.dtype)
    s = stress(model, state)
    return jnp.stack([s.total, s.plus, s.minus])


__all__ = [
    "Prepared",
    "StepInfo",
    "body_arrays",
    "bonded",
    "info_shapes",
    "moved",
    "persisting",
    "piston_free_velocity",
    "piston_load_at",
    "prepare",
    "record",
    "step",
    "step_stress",
    "travel_rate",
    "warm_start",
    "zero_info",
]
