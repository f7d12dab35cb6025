"""A step on the smallest slot class that holds its contacts, not on the whole buffer.

The Jacobi iterations go over every slot of a contact buffer, used or not, and a batch's
scenes share one buffer sized for its densest scene (:func:`cdjax.buffers.share`): in
the Fig. 5 grid a blocked (1, 1) scene holds ~1 090 sphere pairs in contact (coordination
2.14, experiments/results/fig5/summary.json) in the 2 874 slots that (0, 0) needs, and a
compaction's buffer is sized for its end (≈ 2.4 contacts per sphere) from its start (≈ 1).
So a step takes a *prefix* of the buffer: the slots are sorted by key with the empty ones
last (:class:`cdjax.model.ContactSet`), so the first C_k slots hold
every contact whenever there are at most C_k.  The prefix sizes form a geometric ladder
(:func:`ladder`: ratio :data:`RATIO` from N — a loose deposit's ≈ 1 contact per sphere —
or :data:`MIN_SLOTS`, up to the buffer's capacity).  A step runs on the smallest class with
room for the last step's contacts plus :data:`MARGIN` (``lax.switch``: only that branch
runs) and is padded back to the buffer; if its contacts outgrow the class after all, it is
redone in the class of the contacts it found — the whole buffer at most, whose overflow is
the ordinary one (:func:`cdjax.batch.advance`
grows the buffer and redoes the step).

The class is chosen from the scene's own contacts, so a scene's trajectory no longer
depends on the buffer its batch shares with other scenes.  It does depend on the class at
the level of rounding: sums over contacts (the solver's reductions, the stress) are taken
over arrays of another length.  Measured on 16 deposits at (0, 0) and (1, 0) of the Fig. 5
grid, on against off: porosity differences −6e-7 ± 2.5e-6 and −2e-7 ± 2e-7, σ⁺ within
0.05%, the stop within one chunk — no bias (experiments/results/slot_classes.json, "bias").

**Off by default**, because on the 2-core CPU it did not pay for a whole sweep
(``python experiments/bench_slot_classes.py`` → experiments/results/slot_classes.json): the
(1, 1) scene 2 500 steps into its compaction, 1 132 contacts in the 2 874 slots of the
batch, steps in 0.61× the time, and the chunk of the Fig. 5 grid's 36 scenes then runs in
0.87× (rounds 0.82–0.88; 0.96× at 300 steps, when one class holds every scene), but every
buffer size compiles one copy of the step per class: the 32-scene sweep of (0, 0) and
(1, 0) on 16 deposits took 288 s of run against 271 s (318 s against 289 s per process,
compiles included; one run each).  A third of a step (contact detection over the neighbour list, the
bodies' arrays) does not shrink with the slots.  For long runs of batches whose scenes
differ in their contacts (a grid over friction or load), with a warm compilation cache, it
can pay: ``CDJAX_SLOT_CLASSES=on`` or ``advance(slot_classes=True)``.  Under ``vmap`` a
``lax.switch`` on a per-scene index computes every branch, so :attr:`cdjax.batch.Layout.VMAP`
always runs the whole buffer (:func:`cdjax.batch.steps_chunk`).
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Mapping

import jax
import jax.numpy as jnp

from cdjax._pytree import replace
from cdjax.buffers import resize_contacts
from cdjax.model import ContactSet, Model, State
from cdjax.timestep import StepInfo, step, zero_info

#: Ratio of consecutive slot classes.  Each class is one more copy of the step in the
#: compiled chunk (compile time), and a step wastes up to this factor of slots.
RATIO = 1.25
#: A step takes the smallest class with room for the last step's contacts plus this
#: fraction of them (at least :data:`SLACK`): contacts come and go by a few per step.
MARGIN = 0.05
#: Least number of free slots a class must leave above the last step's contacts.
SLACK = 8
#: The smallest class: below a few hundred slots a step's cost is its fixed overhead,
#: not its slots, and small scenes (tests, examples) keep one program of one step.
MIN_SLOTS = 512
#: Environment variable that turns slot classes on (``on``) where ``advance`` is not told.
ENV = "CDJAX_SLOT_CLASSES"


def enabled(env: Mapping[str, str] = os.environ) -> bool:
    """Whether batches run on slot classes by default (``$CDJAX_SLOT_CLASSES`` is ``on``)."""
    return env.get(ENV, "").strip().lower() == "on"


def ladder(capacity: int, n_spheres: int, ratio: float | None = None) -> tuple[int, ...]:
    """The slot classes of a buffer of ``capacity`` slots: ⌈S·ratio^k⌉ from
    S = max(N, :data:`MIN_SLOTS`) while below capacity/√ratio, then the capacity (always the last class; the
    only one if it is ≤ S).  ``ratio`` defaults to :data:`RATIO`."""
    ratio = RATIO if ratio is None else ratio
    if ratio <= 1.0:
        raise ValueError(f"the slot classes' ratio must be > 1, got {ratio}")
    classes = []
    size = float(max(n_spheres, MIN_SLOTS))
    # (a class within half a step of the capacity would save too little for its compile)
    while math.ceil(size) * math.sqrt(ratio) < capacity:
        classes.append(math.ceil(size))
        size *= ratio
    return (*classes, capacity)


def prefix(contacts: ContactSet, size: int) -> ContactSet:
    """The first ``size`` slots of ``contacts`` (all its contacts if it holds ≤ ``size``)."""
    return jax.tree_util.tree_map(lambda a: a[:size], contacts)


def in_class(model: Model, state: State, size: int) -> tuple[State, StepInfo]:
    """:func:`cdjax.timestep.step` on the first ``size`` slots of ``state``'s contact
    buffer, its new contacts padded back to the buffer's capacity."""
    capacity = state.contacts.capacity
    if size == capacity:
        return step(model, state)
    new, info = step(model, replace(state, contacts=prefix(state.contacts, size)))
    return replace(new, contacts=resize_contacts(new.contacts, capacity)), info


def choose(classes: tuple[int, ...], n_contacts: jax.Array) -> jax.Array:
    """Index of the smallest class with room for ``n_contacts`` plus the margin."""
    need = n_contacts + jnp.maximum(SLACK, jnp.ceil(MARGIN * n_contacts).astype(n_contacts.dtype))
    return jnp.minimum(jnp.searchsorted(jnp.asarray(classes), need), len(classes) - 1)


def sized_step(model: Model, state: State, classes: tuple[int, ...] | None = None) -> tuple[State, StepInfo]:
    """One step of ``state`` on its slot class (module docstring); ``classes`` defaults
    to the :func:`ladder` of its buffer.  Same contract as :func:`cdjax.timestep.step`
    (check ``info.overflow``)."""
    classes = ladder(state.contacts.capacity, model.n_spheres) if classes is None else classes
    if classes[-1] != state.contacts.capacity:
        raise ValueError(
            f"the last slot class must be the buffer's {state.contacts.capacity} slots, got {classes}"
        )
    if len(classes) == 1:
        return step(model, state)
    top = len(classes) - 1
    branches = [functools.partial(in_class, model, size=size) for size in classes]
    Carry = tuple[jax.Array, State, StepInfo]

    def attempt(carry: Carry) -> Carry:
        k, _, _ = carry
        new, info = jax.lax.switch(k, branches, state)
        # outgrown its class: once more in the class of all the contacts it found, which
        # then holds them (-1: done; the whole buffer's overflow is the ordinary one)
        again = jnp.where(info.contact_overflow & (k < top), choose(classes, info.n_contacts), -1)
        return again.astype(k.dtype), new, info

    first = choose(classes, jnp.sum(state.contacts.valid)).astype(jnp.int32)
    start = (first, state, zero_info(model, state))
    _, new, info = jax.lax.while_loop(lambda c: c[0] >= 0, attempt, start)
    return new, info


__all__ = [
    "ENV",
    "MARGIN",
    "MIN_SLOTS",
    "RATIO",
    "SLACK",
    "choose",
    "enabled",
    "in_class",
    "ladder",
    "prefix",
    "sized_step",
]
