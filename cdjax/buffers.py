"""The static-size buffers of a scene: the neighbour list and the contact set.

JAX compiles for fixed shapes, so a scene's neighbour list (jax-md: pair capacity,
cell capacity, grid height) and its contact set (slots) have fixed sizes.  This module
owns them for single runs, batches and differentiated runs: how many slots to allocate
(:func:`contact_slots`), the first allocation (:func:`allocate`), growth after a step
that overflowed one (:func:`grow`), one size for every scene of a
batch (:func:`share`) and room for a whole compaction when nothing can be re-allocated
(:func:`sized_for_compaction`).  Every function here runs on the host.

A step that overflows a buffer says which (:attr:`cdjax.timestep.StepInfo.neighbor_overflow`,
:attr:`~cdjax.timestep.StepInfo.contact_overflow`), is not applied, and is redone after
:func:`grow`: no contact is ever dropped silently.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from cdjax import neighbors
from cdjax._pytree import replace
from cdjax.contacts import candidate_keys
from cdjax.model import ContactSet, Model, State, empty_contact_set, empty_key
from cdjax.neighbors import Neighbors, z_extent_of
from cdjax.timestep import StepInfo

#: Growth factor of a neighbour list that overflowed.
NEIGHBOR_GROWTH = 1.5
#: Head room of a contact buffer: it is allocated, and re-allocated when it overflows,
#: with this many slots per contact found.  The solver's cost is per slot, not per
#: contact in use (every Jacobi iteration scatters all slots), so the buffer follows the
#: contacts (experiments/results/speed_vs_error/README.md, "The step's cost").
CONTACT_HEADROOM = 1.25
#: Growth of a contact buffer that overflowed: at least this factor more slots.  Every
#: new size recompiles the step (in a 36-scene sweep ≈ 70 s a growth, as long as six
#: chunks' work): a compaction from a loose deposit (≈ 1 contact per sphere) to a dense
#: packing (≈ 2.4) grows twice at 1.5×, four times at 1.25×.
CONTACT_GROWTH = 1.5
#: Extra contact slots on top of the head room (small scenes).
CONTACT_SLACK = 8


def contact_slots(needed: int, n_spheres: int, current: int = 0) -> int:
    """Slots for a contact buffer that must hold ``needed`` contacts.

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


def next_contact_slots(capacity: int, n_spheres: int) -> int:
    """The slots a buffer of ``capacity`` grows to when its contacts first outgrow it by
    one (:func:`contact_slots`): ``⌈CONTACT_GROWTH · capacity⌉`` once the buffer holds
    more than a few dozen slots, so also when they outgrow it by up to ~20% — the size a
    program is compiled ahead for (:mod:`cdjax.ahead`)."""
    return contact_slots(capacity + 1, n_spheres, capacity)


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

    The cell grid covers the spheres and the piston, or at least ``z_extent`` (R); the
    cutoff is the contact range 2 R_max + ``solver.margin``.
    """
    r_max = float(np.max(np.asarray(model.radius)))
    extent = z_extent_of(np.asarray(position), r_max, float(piston_height) if model.piston else None)
    if z_extent is not None:
        extent = max(extent, z_extent)
    cutoff = 2.0 * r_max + model.solver.margin
    return neighbors.allocate(
        position, model.box, extent, cutoff, model.solver.skin, min_capacity, capacity, cell_capacity
    )


def count_contacts(model: Model, position: jax.Array, piston_height: jax.Array, nbrs: Neighbors) -> int:
    """Number of contacts (gap < margin) of a configuration."""
    keys = candidate_keys(model, position, piston_height, nbrs)
    return int(jnp.sum(keys != empty_key(keys.dtype)))


def resize_contacts(contacts: ContactSet, capacity: int) -> ContactSet:
    """Copy ``contacts`` into a buffer of ``capacity`` slots (keeps the sorted order)."""
    old = contacts.capacity
    if capacity < old:
        raise ValueError(f"cannot shrink a contact buffer from {old} to {capacity} slots")
    if capacity == old:
        return contacts

    def grow(a: jax.Array | None, fill: float | int) -> jax.Array | None:
        if a is None:
            return None
        pad = jnp.full((capacity - old, *a.shape[1:]), fill, a.dtype)
        return jnp.concatenate([a, pad])

    return ContactSet(
        key=grow(contacts.key, empty_key(contacts.key.dtype)),
        normal=grow(contacts.normal, 0),
        gap=grow(contacts.gap, 0),
        excluded=grow(contacts.excluded, 0),
        cohesion=grow(contacts.cohesion, 0),
        sliding=grow(contacts.sliding, 0),
        torsion=grow(contacts.torsion, 0),
        rolling=grow(contacts.rolling, 0),
        travel=grow(contacts.travel, 0),
    )


def allocate(model: Model, position: jax.Array, piston_height: jax.Array) -> tuple[Neighbors, ContactSet]:
    """The first buffers of a scene: its neighbour list and an empty contact set sized
    for the contacts of ``position``."""
    nbrs = allocate_neighbors(model, position, piston_height)
    slots = contact_slots(count_contacts(model, position, piston_height, nbrs), model.n_spheres)
    return nbrs, empty_contact_set(slots, model.rows, position.dtype, model.n_spheres)


def share(
    models: Sequence[Model],
    states: Sequence[State],
    *,
    min_neighbor_capacity: int = 0,
    min_contact_capacity: int = 0,
    rebuild: bool = False,
) -> list[State]:
    """Give every scene of a batch the same neighbour-list spec and contact capacity.

    The batch takes the largest pair capacity, cell capacity and grid height of the
    scenes' lists (their own, built at their positions by :func:`allocate`, or with
    ``rebuild`` lists built afresh at the current positions, e.g. after an overflow), and
    each list gets the shared spec without being built again
    (:func:`cdjax.neighbors.with_spec`): every scene's list is built once.
    The contact buffer holds the most contacts any scene has, with head room
    (:func:`contact_slots`, as for a single run).  The contact sets are kept (sorted by
    key), so warm starts survive.
    """
    pairs = list(zip(models, states, strict=True))
    own = [allocate_neighbors(m, s.position, s.piston_height) if rebuild else s.neighbors for m, s in pairs]
    spec = neighbors.shared_spec([nb.spec for nb in own], min_neighbor_capacity)
    # the tallest grid's list first: it registers the shared spec's template
    tallest = max(range(len(own)), key=lambda k: own[k].spec.z_extent)
    first = neighbors.with_spec(own[tallest], spec)
    shared = [first if k == tallest else neighbors.with_spec(nb, spec) for k, nb in enumerate(own)]
    # (counted on the shared lists: one array shape for every scene, so the count's
    # operations compile once, not once per scene's own capacity)
    needed = max(
        count_contacts(m, s.position, s.piston_height, nb) for (m, s), nb in zip(pairs, shared, strict=True)
    )
    slots = max(
        min_contact_capacity,
        contact_slots(needed, models[0].n_spheres),
        *(s.contacts.capacity for s in states),
    )
    return [
        replace(s, neighbors=nb, contacts=resize_contacts(s.contacts, slots))
        for s, nb in zip(states, shared, strict=True)
    ]


def grow(models: Sequence[Model], states: State, infos: Sequence[StepInfo]) -> State:
    """``states`` (a stacked batch with shared buffers; ``models`` its scenes' models) with
    the buffers grown that the failed steps of ``infos`` overflowed.

    The two buffers independently: the neighbour lists are rebuilt (every scene's,
    :func:`share`, with ``NEIGHBOR_GROWTH`` times the pair capacity) only when one
    overflowed, and the contact sets are padded in place (on the stacked arrays) when the
    contacts outgrew them (:func:`contact_slots`) — the common case in a compaction,
    which then costs no neighbour-list work and no unstacking.
    """
    if any(bool(i.neighbor_overflow) for i in infos):
        scenes = [jax.tree_util.tree_map(lambda a, k=k: a[k], states) for k in range(len(models))]
        grown = math.ceil(NEIGHBOR_GROWTH * scenes[0].neighbors.spec.capacity)
        shared = share(models, scenes, min_neighbor_capacity=grown, rebuild=True)
        states = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *shared)
    needed = max(int(i.n_contacts) for i in infos)
    capacity = states.contacts.capacity
    if needed > capacity:
        slots = contact_slots(needed, models[0].n_spheres, capacity)
        states = replace(states, contacts=jax.vmap(lambda c: resize_contacts(c, slots))(states.contacts))
    return states


def sized_for_compaction(
    models: Sequence[Model],
    states: Sequence[State],
    neighbor_factor: float = 3.0,
    contacts_per_sphere: int = 4,
) -> list[State]:
    """Shared buffers (:func:`share`) large enough for a whole compaction, for runs
    that cannot re-allocate (differentiated ones, :mod:`cdjax.derivatives`).

    The neighbour list gets ``neighbor_factor`` times the capacity the deposit needs
    (a compaction raises the density from the deposit's towards a dense packing's: ~3×
    from a loose deposit) and at least ``contacts_per_sphere``·N contact slots.  Too
    small shows as an overflow, which the differentiated run reports.
    """
    needed = max(s.neighbors.spec.capacity for s in states)
    return share(
        models,
        states,
        min_neighbor_capacity=math.ceil(neighbor_factor * needed),
        min_contact_capacity=contacts_per_sphere * models[0].n_spheres,
    )
