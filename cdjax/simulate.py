"""Host-side driver: buffer allocation, chunked time stepping, overflow recovery.

The physics is in :func:`cdjax.timestep.step` (pure).  This module runs it in jit-compiled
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

from cdjax import neighbors
from cdjax._pytree import replace
from cdjax.contacts import candidate_keys
from cdjax.model import EMPTY_KEY, ContactSet, Model, State, empty_contact_set
from cdjax.neighbors import Neighbors, z_extent_of
from cdjax.timestep import StepInfo, step

#: Growth factor of a neighbour list that overflowed.
GROWTH = 1.5
#: Head room of a contact buffer: it is allocated, and re-allocated when it overflows,
#: with this many slots per contact found.  The solver's cost is per slot, not per
#: contact in use (every Jacobi iteration scatters all slots), so the buffer follows the
#: contacts (experiments/results/speed_vs_error/README.md, "The step's cost").
CONTACT_HEADROOM = 1.25
#: Growth of a contact buffer that overflowed: at least this factor more slots.  Every
#: new size recompiles the step (in a 36-scene sweep ≈ 70 s a growth, as long as six
#: chunks' work): a compaction from a loose deposit (≈ 1 contact per sphere) to a dense
#: packing (≈ 2.4) grows twice at 1.5×, against four times at 1.25×.
CONTACT_GROWTH = 1.5
#: Extra contact slots on top of the head room (small scenes).
CONTACT_SLACK = 8


def contact_slots(needed: int, n_spheres: int, current: int = 0) -> int:
    """Slots for a contact buffer that must hold ``needed`` contacts (host side).

    ``⌈CONTACT_HEADROOM · needed⌉ + CONTACT_SLACK``, at least one slot per sphere (a
    settled deposit has about one contact per sphere) and, when a buffer of ``current``
    slots overflowed, at least ``⌈CONTACT_GROWTH · current⌉`` (geometric growth: a
    contact count that creeps up re-allocates O(log) times, not once per contact).
    """
    return max(
        math.ceil(CONTACT_HEADROOM * needed) + CONTACT_SLACK,
        math.ceil(CONTACT_GROWTH * current),
        n_spheres,
    )


def allocate_neighbors(
    model: Model,
    position: jax.Array,
    piston_height: jax.Array,
    min_capacity: int = 0,
    capacity: int | None = None,
    *,
    z_extent: float | None = None,
    cell_capacity: int | None = None,
) -> Neighbors:
    """A fresh neighbour list for ``position`` (see :func:`cdjax.neighbors.allocate`).

    The cell grid covers the spheres and the piston, or at least ``z_extent`` (R).
    """
    r_max = float(np.max(np.asarray(model.radius)))
    extent = z_extent_of(np.asarray(position), r_max, float(piston_height) if model.piston else None)
    if z_extent is not None:
        extent = max(extent, z_extent)
    cutoff = 2.0 * r_max + model.margin
    return neighbors.allocate(
        position, model.box, extent, cutoff, model.skin, min_capacity, capacity, cell_capacity
    )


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
        travel=grow(contacts.travel, 0),
    )


def reallocate(model: Model, state: State, info: StepInfo | None = None) -> State:
    """Grow the buffers of ``state`` that are too small (host side, not jittable).

    ``info`` is the step info of the overflowing step (if known): the neighbour list is
    rebuilt at ``state``'s positions with more head room when it overflowed, and the
    contact buffer grows to hold ``info.n_contacts`` with head room.
    """
    nbr_overflow = info is None or bool(state.neighbors.update(state.position).did_buffer_overflow)
    if info is not None:
        nbr_overflow = nbr_overflow or int(info.n_contacts) <= state.contacts.capacity
    if nbr_overflow:
        nbrs = allocate_neighbors(
            model,
            state.position,
            state.piston_height,
            min_capacity=math.ceil(GROWTH * state.neighbors.idx.shape[1]),
        )
        state = replace(state, neighbors=nbrs)
    needed = count_contacts(model, state)
    if info is not None:
        needed = max(needed, int(info.n_contacts))
    if needed > state.contacts.capacity:
        capacity = contact_slots(needed, model.n_spheres, state.contacts.capacity)
        state = replace(state, contacts=resize_contacts(state.contacts, capacity))
    return state


def initial_buffers(model: Model, state: State) -> State:
    """Allocate the neighbour list and an empty contact buffer sized for ``state``."""
    nbrs = allocate_neighbors(model, state.position, state.piston_height)
    state = replace(state, neighbors=nbrs)
    needed = count_contacts(model, state)
    capacity = contact_slots(needed, model.n_spheres)
    return replace(state, contacts=empty_contact_set(capacity, model.rows, state.position.dtype))


def _head(a: jax.Array, n: int) -> jax.Array:
    return a[:n]


def steps_chunk(
    model: Model, state: State, length: int, n_steps: jax.Array | int
) -> tuple[State, StepInfo, jax.Array]:
    """The body of :func:`run_steps` (not jitted; :mod:`cdjax.batch` maps it over scenes).

    Steps are taken under ``lax.cond``: once a step overflows or ``n_steps`` are done,
    the remaining iterations of the scan cost nothing (outside ``vmap``, which turns the
    condition into a select).  Skipped steps report an all-zero info.
    """
    _, info_shape = jax.eval_shape(step, model, state)
    skipped = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), info_shape)
    Carry = tuple[State, jax.Array]

    def take(current: State) -> tuple[State, StepInfo, jax.Array]:
        new, info = step(model, current)
        good = ~info.overflow
        kept = jax.tree_util.tree_map(lambda a, b: jnp.where(good, a, b), new, current)
        return kept, info, good

    def hold(current: State) -> tuple[State, StepInfo, jax.Array]:
        return current, skipped, jnp.asarray(False)

    def body(carry: Carry, k: jax.Array) -> tuple[Carry, tuple[StepInfo, jax.Array]]:
        current, ok = carry
        go = ok & (k < n_steps)
        current, info, good = jax.lax.cond(go, take, hold, current)
        applied = go & good
        return (current, ok & (applied | ~go)), (info, applied)

    (state, _), (info, applied) = jax.lax.scan(body, (state, jnp.asarray(True)), jnp.arange(length))
    return state, info, applied


@functools.partial(jax.jit, static_argnames="length")
def run_steps(
    model: Model, state: State, length: int, n_steps: jax.Array | int | None = None
) -> tuple[State, StepInfo, jax.Array]:
    """Up to ``n_steps`` (default ``length``) steps in one compiled ``lax.scan`` of
    ``length`` iterations.

    Steps after the first overflow, and after ``n_steps``, are not applied (the state
    stays at the last good step).  Returns the state, the per-step info (``length``
    long) and a per-step boolean ``applied``.  ``n_steps`` is dynamic, so a shorter
    run reuses the compiled chunk.
    """
    return steps_chunk(model, state, length, length if n_steps is None else n_steps)


def empty_info(model: Model, state: State) -> StepInfo:
    """Step infos of zero steps (arrays of length 0), e.g. of a run that did not move."""
    _, info = jax.eval_shape(step, model, state)
    return jax.tree_util.tree_map(lambda s: np.zeros((0, *s.shape), s.dtype), info)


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
      model, state: the scene (see :func:`cdjax.make_scene`).
      n_steps: number of time steps dt.
      chunk: steps per compiled chunk (the host looks in between: progress, overflow).
        Runs shorter than ``chunk`` compile a chunk of their own length.
      callback: called after every chunk with the state and that chunk's step infos.

    Returns:
      The final state and the infos of all applied steps, stacked along axis 0.
    """
    if n_steps < 0:
        raise ValueError(f"n_steps must be >= 0, got {n_steps}")
    length = min(chunk, n_steps)
    infos: list[StepInfo] = []
    done = 0
    while done < n_steps:
        todo = min(length, n_steps - done)
        new_state, info, applied = run_steps(model, state, length, todo)
        n_ok = int(np.sum(np.asarray(applied)))
        infos.append(jax.tree_util.tree_map(functools.partial(_head, n=n_ok), info))
        done += n_ok
        state = new_state
        if n_ok < todo:
            failed = jax.tree_util.tree_map(lambda a: a[n_ok], info)  # noqa: B023
            state = reallocate(model, state, failed)
        if callback is not None:
            callback(state, infos[-1])
    if not infos:
        return state, empty_info(model, state)
    return state, jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *infos)
