"""Host-side driver: buffer allocation, chunked time stepping, overflow recovery.

The physics is in :func:`cdjax.step.step` (pure).  This module runs it in jit-compiled
``lax.scan`` chunks.  Buffers have static sizes (jax-md neighbour list, contact
capacity); a step that overflows one of them is *not applied*: the chunk freezes at the
last good state, the host re-allocates larger buffers and the step is redone.  No
contact is ever dropped silently.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import dataclasses as jmd_dataclasses
from jax_md import partition

from cdjax._pytree import replace
from cdjax.contacts import candidate_keys
from cdjax.model import EMPTY_KEY, ContactSet, Model, State, empty_contact_set
from cdjax.space import neighbor_list_fn
from cdjax.step import StepInfo, step

#: Growth factor of a buffer that overflowed.
GROWTH = 1.5


@functools.lru_cache(maxsize=64)
def _neighbor_fn(
    box: tuple[float, float], z_extent: float, cutoff: float, skin: float, multiplier: float
) -> partition.NeighborListFns:
    # Cached so that scenes with the same box and cutoffs share the same (static)
    # update function, and hence the same compiled step.
    return neighbor_list_fn(box, z_extent, cutoff, skin, multiplier)


def _z_extent(model: Model, position: np.ndarray, piston_height: float) -> float:
    top = float(np.max(position[:, 2])) + float(np.max(np.asarray(model.radius)))
    if model.piston:
        top = max(top, float(piston_height))
    return 8.0 * math.ceil(max(top, 1.0) / 8.0)


def allocate_neighbors(
    model: Model, position: jax.Array, piston_height: jax.Array, min_capacity: int = 0
) -> partition.NeighborList:
    """A fresh neighbour list for ``position`` with at least ``min_capacity`` pair slots."""
    cutoff = 2.0 * float(np.max(np.asarray(model.radius))) + model.margin
    fn = _neighbor_fn(
        model.box,
        _z_extent(model, np.asarray(position), float(piston_height)),
        cutoff,
        model.skin,
        GROWTH,
    )
    nbrs = fn.allocate(position)
    capacity = nbrs.idx.shape[1]
    if capacity < min_capacity:
        pad = jnp.full((2, min_capacity - capacity), model.n_spheres, nbrs.idx.dtype)
        nbrs = jmd_dataclasses.replace(
            nbrs, idx=jnp.concatenate([nbrs.idx, pad], axis=1), max_occupancy=min_capacity
        )
    return nbrs


def count_contacts(model: Model, state: State) -> int:
    """Number of contacts (gap < margin) in ``state``'s configuration."""
    keys = candidate_keys(model, state.position, state.piston_height, state.neighbors)
    return int(jnp.sum(keys != EMPTY_KEY))


def resize_contacts(contacts: ContactSet, capacity: int) -> ContactSet:
    """Copy ``contacts`` into a buffer of ``capacity`` slots (keeps the sorted order)."""
    old = contacts.capacity
    if capacity < old:
        raise ValueError(f"cannot shrink a contact buffer from {old} to {capacity} slots")

    def grow(a: jax.Array | None, fill: float | int) -> jax.Array | None:
        if a is None:
            return None
        pad = jnp.full((capacity - old, *a.shape[1:]), fill, a.dtype)
        return jnp.concatenate([a, pad])

    return ContactSet(
        key=grow(contacts.key, EMPTY_KEY),
        normal=grow(contacts.normal, 0),
        gap=grow(contacts.gap, 0),
        excluded=grow(contacts.excluded, 0),
        cohesion=grow(contacts.cohesion, 0),
        sliding=grow(contacts.sliding, 0),
        torsion=grow(contacts.torsion, 0),
        rolling=grow(contacts.rolling, 0),
    )


def reallocate(model: Model, state: State, needed_contacts: int = 0) -> State:
    """Grow the neighbour list and contact buffer of ``state`` (host side, not jittable)."""
    nbrs = allocate_neighbors(
        model,
        state.position,
        state.piston_height,
        min_capacity=math.ceil(GROWTH * state.neighbors.idx.shape[1]),
    )
    state = replace(state, neighbors=nbrs)
    needed = max(needed_contacts, count_contacts(model, state))
    capacity = max(math.ceil(GROWTH * needed) + 8, state.contacts.capacity)
    if needed > state.contacts.capacity or capacity > state.contacts.capacity:
        state = replace(state, contacts=resize_contacts(state.contacts, capacity))
    return state


def initial_buffers(model: Model, state: State) -> State:
    """Allocate the neighbour list and an empty contact buffer sized for ``state``."""
    nbrs = allocate_neighbors(model, state.position, state.piston_height)
    state = replace(state, neighbors=nbrs)
    needed = count_contacts(model, state)
    capacity = math.ceil(GROWTH * needed) + 8
    return replace(state, contacts=empty_contact_set(capacity, model.rows, state.position.dtype))


def _head(a: jax.Array, n: int) -> jax.Array:
    return a[:n]


@functools.partial(jax.jit, static_argnames="n_steps")
def run_steps(model: Model, state: State, n_steps: int) -> tuple[State, StepInfo, jax.Array]:
    """``n_steps`` steps in one compiled ``lax.scan``.

    Stops applying steps at the first overflow (the state stays at the last good
    step).  Returns the state, the per-step info (n_steps long) and a per-step boolean
    ``applied``.
    """

    Carry = tuple[State, jax.Array]

    def body(carry: Carry, _: None) -> tuple[Carry, tuple[StepInfo, jax.Array]]:
        current, ok = carry
        new, info = step(model, current)
        good = ok & ~info.overflow
        current = jax.tree_util.tree_map(lambda a, b: jnp.where(good, a, b), new, current)
        return (current, good), (info, good)

    (state, _), (info, applied) = jax.lax.scan(body, (state, jnp.asarray(True)), None, length=n_steps)
    return state, info, applied


def advance(
    model: Model,
    state: State,
    n_steps: int,
    *,
    chunk: int = 500,
    callback: Callable[[State, StepInfo], None] | None = None,
) -> tuple[State, StepInfo]:
    """Advance ``state`` by exactly ``n_steps`` valid steps, re-allocating on overflow.

    Args:
      model, state: the scene (see :func:`cdjax.scene.make_scene`).
      n_steps: number of time steps dt.
      chunk: steps per compiled chunk; the host looks in between (progress, overflow).
      callback: called after every chunk with the state and that chunk's step infos.

    Returns:
      The final state and the infos of all applied steps, stacked along axis 0.
    """
    if n_steps < 0:
        raise ValueError(f"n_steps must be >= 0, got {n_steps}")
    infos: list[StepInfo] = []
    done = 0
    while done < n_steps:
        length = min(chunk, n_steps - done)
        new_state, info, applied = run_steps(model, state, length)
        n_ok = int(np.sum(np.asarray(applied)))
        infos.append(jax.tree_util.tree_map(functools.partial(_head, n=n_ok), info))
        done += n_ok
        state = new_state
        if n_ok < length:
            needed = int(np.asarray(info.n_contacts)[n_ok])
            state = reallocate(model, state, needed_contacts=needed)
        if callback is not None:
            callback(state, infos[-1])
    if not infos:
        _, info, _ = jax.eval_shape(lambda: run_steps(model, state, 1))
        empty = jax.tree_util.tree_map(lambda s: jnp.zeros((0, *s.shape[1:]), s.dtype), info)
        return state, empty
    return state, jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *infos)
