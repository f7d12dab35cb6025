"""Contact detection and the contact frame.

Candidates are sphere pairs from the jax-md neighbour list plus every sphere against
the floor and the piston.  Those with a surface gap below ``model.solver.margin`` become
contacts, stored in a fixed-capacity array sorted by ``key = i·(N+2) + j`` (so a
sphere's contacts are contiguous, and warm starting is a sorted search).
"""

from __future__ import annotations

import jax.numpy as jnp

from cdjax._pytree import pytree_dataclass
from cdjax.model import Model, empty_key, key_dtype
from cdjax.neighbors import Neighbors
from cdjax.space import periodic_xy_displacement

Array = jnp.ndarray


@pytree_dataclass
class ContactFrame:
    """Geometry of each contact slot at the start of a step.

    Attributes:
      key: (C,) sorted contact keys; :func:`cdjax.model.empty_key` marks empty slots.
      valid: (C,) whether the slot holds a contact.
      i, j: (C,) body indices, i < j (j = N floor, j = N + 1 piston).  Empty slots: 0, 0.
      normal: (C, 3) unit normal n from i towards j.
      tangent1, tangent2: (C, 3) orthonormal tangent directions, (n, t1, t2) right-handed.
      gap: (C,) surface gap g (negative for overlap), in R.
      lever_i, lever_j: (C,) distance from each centre to the contact point, which is
        the midpoint of the gap (r_i = lever_i·n, r_j = −lever_j·n), in R.  Using the
        common point makes the contact conserve angular momentum exactly.
      r_eff: (C,) effective radius (1/R_i + 1/R_j)⁻¹, R_i for a wall, in R.
    """

    key: Array
    valid: Array
    i: Array
    j: Array
    normal: Array
    tangent1: Array
    tangent2: Array
    gap: Array
    lever_i: Array
    lever_j: Array
    r_eff: Array


def effective_radius(r_i: Array, r_j: Array, is_pair: Array) -> Array:
    """r_eff = (1/R_i + 1/R_j)⁻¹ for sphere pairs, R_i for a sphere on a wall, in R."""
    return jnp.where(is_pair, r_i * r_j / jnp.where(is_pair, r_i + r_j, 1.0), r_i)


def safe_unit(v: Array, fallback: Array) -> Array:
    """``v / |v|`` along the last axis; ``fallback`` where |v| is (near) zero.

    Gradient-safe (no NaN at v = 0).
    """
    norm2 = jnp.sum(v * v, axis=-1, keepdims=True)
    ok = norm2 > jnp.finfo(v.dtype).eps ** 2
    norm = jnp.sqrt(jnp.where(ok, norm2, 1.0))
    return jnp.where(ok, v / norm, fallback)


def tangent_basis(normal: Array) -> tuple[Array, Array]:
    """Two unit tangents t1, t2 with (n, t1, t2) right-handed orthonormal."""
    e_z = jnp.array([0.0, 0.0, 1.0], normal.dtype)
    e_x = jnp.array([1.0, 0.0, 0.0], normal.dtype)
    helper = jnp.where(jnp.abs(normal[..., 2:3]) < 0.9, e_z, e_x)
    t1 = safe_unit(jnp.cross(helper, normal), e_x)
    t2 = jnp.cross(normal, t1)
    return t1, t2


def candidate_keys(model: Model, position: Array, piston_height: Array, neighbors: Neighbors) -> Array:
    """Keys of all candidates with gap < margin (others the empty key), unsorted."""
    n = model.n_spheres
    kd = key_dtype(n)
    empty = empty_key(kd)
    radius = model.radius
    stride = n + 2
    displacement = periodic_xy_displacement(model.box)

    pi, pj = neighbors.idx[0], neighbors.idx[1]
    listed = pj < n
    ci, cj = jnp.minimum(pi, n - 1), jnp.minimum(pj, n - 1)
    d = displacement(position[cj], position[ci])
    gap = jnp.sqrt(jnp.sum(d * d, axis=-1)) - radius[ci] - radius[cj]
    keys = [jnp.where(listed & (gap < model.solver.margin), ci.astype(kd) * stride + cj, empty)]

    sphere = jnp.arange(n, dtype=kd)
    if model.floor:
        gap_floor = position[:, 2] - radius
        keys.append(jnp.where(gap_floor < model.solver.margin, sphere * stride + n, empty))
    if model.piston:
        gap_piston = piston_height - position[:, 2] - radius
        keys.append(jnp.where(gap_piston < model.solver.margin, sphere * stride + n + 1, empty))
    return jnp.concatenate(keys).astype(kd)


def detect(
    model: Model,
    position: Array,
    piston_height: Array,
    neighbors: Neighbors,
    capacity: int,
    low: tuple[Array, Array] | None = None,
) -> tuple[ContactFrame, Array]:
    """Find the contacts of a configuration and build their frames.

    Returns the frame (``capacity`` slots, sorted by key) and the number of contacts
    found.  If that number exceeds ``capacity`` the excess contacts are missing from
    the frame: the caller must treat the step as overflowed and redo it with a larger
    capacity.  ``low``: the rounding remainders of the position and the piston height
    (compensated float32 coordinates, :mod:`cdjax.compensated`), added to the frame's
    gaps and normals; the candidates' test against the margin needs no such precision.
    """
    keys = candidate_keys(model, position, piston_height, neighbors)
    n_found = jnp.sum(keys != empty_key(keys.dtype))
    if keys.shape[0] < capacity:
        keys = jnp.concatenate(
            [keys, jnp.full((capacity - keys.shape[0],), empty_key(keys.dtype), keys.dtype)]
        )
    keys = jnp.sort(keys)[:capacity]
    return frame_from_keys(model, position, piston_height, keys, low), n_found


def frame_from_keys(
    model: Model,
    position: Array,
    piston_height: Array,
    keys: Array,
    low: tuple[Array, Array] | None = None,
) -> ContactFrame:
    """Contact geometry (normal, tangents, gap, levers, r_eff) for sorted ``keys``
    (``low``: see :func:`detect`)."""
    n = model.n_spheres
    dtype = position.dtype
    radius = model.radius
    valid = keys != empty_key(keys.dtype)
    i = jnp.where(valid, keys // (n + 2), 0).astype(jnp.int32)
    j = jnp.where(valid, keys % (n + 2), 0).astype(jnp.int32)
    is_floor = j == n
    is_piston = j == n + 1
    is_pair = j < n
    jj = jnp.minimum(j, n - 1)

    r_i = radius[i]
    r_j = jnp.where(is_pair, radius[jj], 0.0)
    e_z = jnp.array([0.0, 0.0, 1.0], dtype)
    d = periodic_xy_displacement(model.box)(position[jj], position[i])
    if low is not None:  # the differences of nearby hi parts are exact: add the lo parts'
        position_low, piston_low = low
        d = d + (position_low[jj] - position_low[i])
    # an empty slot joins body 0 with itself (d = 0): keep sqrt away from 0 so that
    # derivatives stay finite (0·∞ would be NaN)
    dist = jnp.sqrt(jnp.where(valid & is_pair, jnp.sum(d * d, axis=-1), 1.0))
    normal_pair = safe_unit(d, e_z)
    z = position[i, 2]
    floor_gap, piston_gap = z - r_i, piston_height - z - r_i
    if low is not None:
        floor_gap = floor_gap + position_low[i, 2]
        piston_gap = piston_gap + (piston_low - position_low[i, 2])
    gap = jnp.where(is_floor, floor_gap, jnp.where(is_piston, piston_gap, dist - r_i - r_j))
    normal = jnp.where(is_floor[:, None], -e_z, jnp.where(is_piston[:, None], e_z, normal_pair))
    t1, t2 = tangent_basis(normal)
    lever_i = jnp.maximum(r_i + 0.5 * gap, 0.0)
    lever_j = jnp.where(is_pair, jnp.maximum(r_j + 0.5 * gap, 0.0), 0.0)
    r_eff = effective_radius(r_i, r_j, is_pair)
    return ContactFrame(
        key=keys,
        valid=valid,
        i=i,
        j=j,
        normal=normal,
        tangent1=t1,
        tangent2=t2,
        gap=jnp.where(valid, gap, 0.0),
        lever_i=lever_i,
        lever_j=lever_j,
        r_eff=r_eff,
    )


def local_to_world(frame: ContactFrame, local: Array) -> Array:
    """(C, 2) tangential components → (C, 3) world vectors."""
    return local[:, 0:1] * frame.tangent1 + local[:, 1:2] * frame.tangent2


def world_to_local(frame: ContactFrame, world: Array) -> Array:
    """(C, 3) world vectors → (C, 2) components along (t1, t2)."""
    return jnp.stack([jnp.sum(world * frame.tangent1, -1), jnp.sum(world * frame.tangent2, -1)], axis=-1)
