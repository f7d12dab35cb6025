"""Batches of scenes advanced by one compiled program, sharded over the devices.

A batch is B scenes whose models and states are stacked along a new leading axis (every
array leaf gets axis 0; static fields must agree, see :func:`stack`).  The scenes may
differ in their contact-law parameters, deposits, piston loads — anything that is an
array — but share one structure: the same constraint rows (pick the union of what the
scenes need: :meth:`cdjax.params.Rows.needed_by` of a law holding the whole grid's
values), the same neighbour-list and contact
buffer sizes (:func:`cdjax.buffers.share`).

Layout of the compiled chunk (:func:`run_chunk`):

* ``shard_map`` splits the batch axis over the devices of a 1-D mesh (:func:`scene_mesh`;
  on a CPU host, ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` makes one device
  per core, and XLA runs each device's work on its own core);
* inside each shard the scenes run in one of two :class:`Layout` s, chosen from the
  backend (:func:`default_layout`):

  - :attr:`Layout.MAP` (CPU): ``lax.map`` runs the single-scene chunk
    (:func:`steps_chunk`) scene after scene, so one scene's K Jacobi
    iterations run back to back on data that stays in cache — measured faster on a CPU
    than ``vmap`` (every op touching all scenes).  Every step runs under ``lax.cond``: a
    frozen scene (blocked, or its step budget spent) costs nothing;
  - :attr:`Layout.VMAP` (GPU, TPU): ``vmap`` over the shard's scenes, so every kernel
    works on all of them at once (``lax.map`` would launch each scene's small kernels
    one after another).  Under ``vmap`` the ``lax.cond`` becomes a select, so
    :func:`advance` passes only the scenes that still have steps to take, padded to a
    size bucket (:func:`bucket`) to bound the recompilations.

:func:`advance` is the host-side driver: per-scene step budgets, round-robin balancing
of the active scenes over the shards, and overflow handling (a step that overflows a
buffer is not applied; the shared buffers grow, :func:`cdjax.buffers.grow`, and that
scene redoes it; no contact is dropped).
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Callable, Sequence
from typing import TypeVar

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from cdjax import ahead, buffers, slots
from cdjax._pytree import replace
from cdjax.model import Model, State
from cdjax.timestep import StepInfo, info_shapes, step, zero_info

T = TypeVar("T")

#: Name of the batch axis of the device mesh.
AXIS = "scene"


class Layout(enum.Enum):
    """How one device runs its shard of the batch (module docstring)."""

    MAP = "map"
    VMAP = "vmap"


def default_layout(mesh: Mesh | None = None) -> Layout:
    """:attr:`Layout.MAP` on CPU devices, :attr:`Layout.VMAP` on accelerators."""
    platform = (jax.devices()[0] if mesh is None else mesh.devices.flat[0]).platform
    return Layout.MAP if platform == "cpu" else Layout.VMAP


def bucket(active: int, n_devices: int, size: int) -> int:
    """Number of scenes a :attr:`Layout.VMAP` chunk runs for ``active`` scenes with steps
    left: ``n_devices`` · 2^k ≥ ``active``, at most ``size`` (the padded batch).  At most
    log₂(B) + 1 sizes, each compiled once."""
    slots = n_devices
    while slots < active:
        slots *= 2
    return min(slots, size)


def stack(trees: Sequence[T]) -> T:
    """Stack pytrees of equal structure along a new leading axis (host side).

    Raises ``ValueError`` naming the first difference if the structures differ (e.g.
    different constraint rows or buffer sizes: build the scenes with common ``rows``
    and call :func:`cdjax.buffers.share` first).
    """
    if not trees:
        raise ValueError("cannot stack an empty batch")
    first = jax.tree_util.tree_structure(trees[0])
    for k, t in enumerate(trees[1:], 1):
        other = jax.tree_util.tree_structure(t)
        if other != first:
            raise ValueError(
                f"scene {k} differs in structure from scene 0 (static fields, rows or buffer "
                f"sizes); build all scenes with the same rows and call cdjax.buffers.share first.\n"
                f"scene 0: {first}\nscene {k}: {other}"
            )
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def take(tree: T, k: int) -> T:
    """Scene ``k`` of a stacked batch."""
    return jax.tree_util.tree_map(lambda a: a[k], tree)


def unstack(tree: T) -> list[T]:
    """The scenes of a stacked batch, as a list."""
    size = batch_size(tree)
    return [take(tree, k) for k in range(size)]


def batch_size(tree: object) -> int:
    """Length of the leading axis of a stacked batch."""
    return int(jax.tree_util.tree_leaves(tree)[0].shape[0])


def _permute(tree: T, order: np.ndarray) -> T:
    """The scenes ``order`` of a stacked batch (the batch itself for the identity: a
    gather per leaf costs a dispatch, per chunk, that a single scene need not pay)."""
    if np.array_equal(order, np.arange(batch_size(tree))):
        return tree
    index = jnp.asarray(order)
    return jax.tree_util.tree_map(lambda a: a[index], tree)


def scene_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: all of them) for the batch axis."""
    devs = np.asarray(jax.devices() if devices is None else list(devices))
    return Mesh(devs, (AXIS,))


def on_mesh(tree: T, mesh: Mesh) -> T:
    """Place a stacked batch on ``mesh``, split along the batch axis.

    :func:`run_chunk` returns its states in this layout; giving it its inputs in the same
    layout from the first chunk on keeps it at one compilation per buffer size (host
    arrays in the first call and mesh-sharded ones after would compile it twice).
    """
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec(AXIS)))


def steps_chunk(
    model: Model, state: State, length: int, n_steps: jax.Array | int, sized: bool = False
) -> tuple[State, StepInfo, jax.Array]:
    """Up to ``n_steps`` of ``length`` steps of one scene (not jitted: :func:`run_chunk` maps it
    over the scenes of a batch).

    Steps are taken under ``lax.cond``: once a step overflows or ``n_steps`` are done,
    the remaining iterations of the scan cost nothing (outside ``vmap``, which turns the
    condition into a select).  Skipped steps report an all-zero info.  ``sized``: each
    step on its slot class (:func:`cdjax.slots.sized_step`; outside ``vmap`` only, which
    would compute every class), else on the whole contact buffer.
    """
    skipped = zero_info(model, state)
    Carry = tuple[State, jax.Array]

    def apply(current: State) -> tuple[State, StepInfo, jax.Array]:
        new, info = slots.sized_step(model, current) if sized else step(model, current)
        good = ~info.overflow
        kept = jax.tree_util.tree_map(lambda a, b: jnp.where(good, a, b), new, current)
        return kept, info, good

    def hold(current: State) -> tuple[State, StepInfo, jax.Array]:
        return current, skipped, jnp.asarray(False)

    def body(carry: Carry, k: jax.Array) -> tuple[Carry, tuple[StepInfo, jax.Array]]:
        current, ok = carry
        go = ok & (k < n_steps)
        current, info, good = jax.lax.cond(go, apply, hold, current)
        applied = go & good
        return (current, ok & (applied | ~go)), (info, applied)

    (state, _), (info, applied) = jax.lax.scan(body, (state, jnp.asarray(True)), jnp.arange(length))
    return state, info, applied


def empty_info(model: Model, state: State) -> StepInfo:
    """Step infos of zero steps (arrays of length 0), e.g. of a run that did not move."""
    return jax.tree_util.tree_map(lambda s: np.zeros((0, *s.shape), s.dtype), info_shapes(model, state))


def map_scenes(fn: Callable[..., T], mesh: Mesh, layout: Layout, n_shared: int = 0) -> Callable[..., T]:
    """``fn`` of one scene, mapped over the scenes of stacked batches on ``mesh``.

    The one place where scenes meet devices: ``shard_map`` splits the batch axis over the
    mesh and each device runs its shard in ``layout`` (module docstring).  The mapped
    function takes ``n_shared`` leading arguments given whole to every scene (e.g. the
    free values of a fit) and then stacked batches whose size is a multiple of the mesh
    size; it returns ``fn``'s outputs stacked along the batch axis.  Trace it under
    :func:`jax.jit`.
    """
    scene = PartitionSpec(AXIS)

    def shard(*args: object) -> T:
        shared, scenes = args[:n_shared], args[n_shared:]

        def one(*per_scene: object) -> T:
            return fn(*shared, *per_scene)

        if layout is Layout.VMAP:
            return jax.vmap(one)(*scenes)
        return jax.lax.map(lambda xs: one(*xs), scenes)

    def mapped(*args: object) -> T:
        specs = tuple(PartitionSpec() if k < n_shared else scene for k in range(len(args)))
        # check_vma=False: constants built per scene (e.g. a skipped step's zero info) are
        # not marked as varying over the scene axis; every output is per scene anyway.
        return jax.shard_map(shard, mesh=mesh, in_specs=specs, out_specs=scene, check_vma=False)(*args)

    return mapped


def map_padded(mapped: Callable[..., T], shared: tuple, scenes: tuple, mesh: Mesh) -> T:
    """``mapped(*shared, *scenes)`` (a compiled :func:`map_scenes` function) for stacked
    batches ``scenes`` of any size: padded with copies of their last scene to a multiple
    of the mesh size, and the outputs cut back to the batch's scenes."""
    n = batch_size(scenes)
    out = mapped(*shared, *pad(scenes, mesh.size * math.ceil(n / mesh.size)))
    return jax.tree_util.tree_map(lambda a: a[:n], out)


@functools.partial(jax.jit, static_argnames=("length", "mesh", "layout", "sized"))
def run_chunk(
    model: Model,
    state: State,
    n_steps: jax.Array,
    length: int,
    mesh: Mesh,
    layout: Layout = Layout.MAP,
    sized: bool = False,
) -> tuple[State, StepInfo, jax.Array]:
    """Up to ``n_steps[b]`` steps of every scene b, in one compiled program.

    ``model`` and ``state`` are stacked batches whose size is a multiple of the mesh
    size.  Returns the stacked states, infos (B, length) and ``applied`` (B, length),
    with the semantics of :func:`steps_chunk` per scene (``sized``: on slot classes, in
    :attr:`Layout.MAP` only).
    """
    chunk = functools.partial(steps_chunk, length=length, sized=sized and layout is Layout.MAP)
    return map_scenes(lambda m, s, n: chunk(m, s, n_steps=n), mesh, layout)(model, state, n_steps)


def balance(active: np.ndarray, n_shards: int) -> np.ndarray:
    """A permutation of the (padded) batch dealing the active scenes round-robin to the
    shards, so that every device gets an equal share of the work.

    ``active`` has length B, a multiple of ``n_shards``; shard d holds slots
    [d·B/D, (d+1)·B/D) of the permuted batch.
    """
    size = len(active)
    per = size // n_shards
    dealt = np.concatenate([np.flatnonzero(active), np.flatnonzero(~active)])
    order = np.empty(size, np.int64)
    for slot, scene in enumerate(dealt):
        order[(slot % n_shards) * per + slot // n_shards] = scene
    return order


def pad(tree: T, size: int) -> T:
    """Pad a stacked batch to ``size`` scenes with copies of its last scene."""
    extra = size - batch_size(tree)
    if extra == 0:
        return tree
    return jax.tree_util.tree_map(
        lambda a: jnp.concatenate([a, jnp.broadcast_to(a[-1:], (extra, *a.shape[1:]))]), tree
    )


def _put(tree: T, index: np.ndarray, values: T) -> T:
    """``tree`` with its scenes ``index`` replaced by the scenes of ``values``."""
    at = jnp.asarray(index)
    return jax.tree_util.tree_map(lambda full, sub: full.at[at].set(sub), tree, values)


def _selection(todo: np.ndarray, size: int, n_dev: int, layout: Layout) -> np.ndarray:
    """Which scenes of the padded batch a chunk runs, in shard order (length a multiple
    of ``n_dev``): all of them dealt round-robin (:attr:`Layout.MAP`), or the ones with
    steps to take padded with frozen ones to a :func:`bucket` (:attr:`Layout.VMAP`)."""
    active = todo > 0
    if layout is Layout.MAP:
        return balance(active, n_dev)
    slots = bucket(int(active.sum()), n_dev, len(todo))
    chosen = np.concatenate([np.flatnonzero(active), np.flatnonzero(~active)])[:slots]
    return chosen[balance(todo[chosen] > 0, n_dev)]


def advance(
    models: Model,
    states: State,
    n_steps: Sequence[int] | np.ndarray,
    *,
    chunk: int = 500,
    mesh: Mesh | None = None,
    layout: Layout | None = None,
    callback: Callable[[State, list[StepInfo]], None] | None = None,
    compile_ahead: bool | None = None,
    slot_classes: bool | None = None,
) -> tuple[State, list[StepInfo]]:
    """Advance scene b of a stacked batch by exactly ``n_steps[b]`` valid steps.

    Args:
      models, states: stacked batch (:func:`stack`, after :func:`cdjax.buffers.share`).
      n_steps: (B,) step budgets; 0 freezes a scene.
      chunk: steps per compiled chunk.
      mesh: device mesh of the batch axis (default :func:`scene_mesh`).  The batch is
        padded to a multiple of its size with frozen copies.
      layout: how a device runs its scenes (default :func:`default_layout` of the mesh;
        :attr:`Layout.MAP` for one scene per device, e.g. a single scene).
      callback: called after every chunk with the states and, per scene, that chunk's
        infos of applied steps.
      compile_ahead: once a scene's contacts fill :data:`cdjax.ahead.AHEAD_AT` of the
        contact buffer, compile the chunk for the size the buffer will grow to in a
        background thread (:mod:`cdjax.ahead`; results are the same either way).  Default:
        on unless ``CDJAX_COMPILE_AHEAD=off`` (:func:`cdjax.ahead.enabled`).
      slot_classes: in :attr:`Layout.MAP`, each step on the smallest slot class that holds
        its contacts (:mod:`cdjax.slots`; the same results to round-off).  Default: off
        unless ``CDJAX_SLOT_CLASSES=on`` (:func:`cdjax.slots.enabled`).

    Returns:
      The states and, per scene, the infos of its applied steps (stacked along axis 0).
    """
    budget = np.asarray(n_steps, np.int64)
    size = batch_size(states)
    if budget.shape != (size,) or np.any(budget < 0):
        raise ValueError(f"n_steps must be {size} non-negative step counts, got {budget!r}")
    mesh = scene_mesh() if mesh is None else mesh
    n_dev = mesh.devices.size
    padded = n_dev * math.ceil(size / n_dev)
    if layout is None:  # one scene per device: nothing to vmap, and lax.cond skips the idle steps
        layout = Layout.MAP if padded == n_dev else default_layout(mesh)
    layout = Layout(layout)
    models_p = pad(models, padded)
    # a MAP chunk skips the steps past a scene's budget at no cost, so every call can run
    # one compiled length; under VMAP they would be computed and discarded
    length = chunk if layout is Layout.MAP else int(max(1, min(chunk, int(budget.max(initial=0)))))
    compile_ahead = ahead.enabled() if compile_ahead is None else compile_ahead
    # (under VMAP every step runs on the whole buffer: one program whatever was asked)
    sized = (slots.enabled() if slot_classes is None else slot_classes) and layout is Layout.MAP
    chunks = ahead.programs(run_chunk, (length, mesh, layout, sized))
    done = np.zeros(size, np.int64)
    pieces: list[list[StepInfo]] = [[] for _ in range(size)]
    while np.any(done < budget):
        todo = np.zeros(padded, np.int64)
        todo[:size] = np.minimum(length, budget - done)
        order = _selection(todo, size, n_dev, layout)
        args = on_mesh(
            (
                _permute(models_p, order),
                _permute(pad(states, padded), order),
                jnp.asarray(todo[order], jnp.int32),
            ),
            mesh,
        )
        new, info, applied = chunks(*args)
        states, chunk_infos, failed, n_ok = _taken(states, new, info, applied, order, todo[:size])
        for b in range(size):
            pieces[b].append(chunk_infos[b])
        done += n_ok
        if compile_ahead and not failed:
            _compile_next_size(chunks, args, chunk_infos, models_p.n_spheres)
        if failed:
            states = buffers.grow(unstack(models), states, failed)
        if callback is not None:
            callback(states, chunk_infos)
    if not any(pieces):  # nothing to do: no chunk ran
        empty = empty_info(take(models, 0), take(states, 0))
        return states, [empty for _ in range(size)]
    return states, [_concat(p) for p in pieces]


def _compile_next_size(chunks: ahead.Programs, args: tuple, infos: list[StepInfo], n_spheres: int) -> None:
    """Compile the chunk ``args`` ran for the contact buffer it will grow to
    (:func:`cdjax.buffers.next_contact_slots`) once a scene's contacts in ``infos`` fill
    :data:`cdjax.ahead.AHEAD_AT` of it."""
    models, states, todo = args
    capacity = states.contacts.capacity
    peak = max((int(np.max(i.n_contacts, initial=0)) for i in infos), default=0)
    if peak < ahead.AHEAD_AT * capacity:
        return
    grown_slots = buffers.next_contact_slots(capacity, n_spheres)
    # the shapes of buffers.grow's resize, on the batch's sharding
    shapes = jax.eval_shape(jax.vmap(lambda c: buffers.resize_contacts(c, grown_slots)), states.contacts)
    grown = jax.tree_util.tree_map(
        lambda s, a: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=a.sharding), shapes, states.contacts
    )
    chunks.prepare((models, replace(states, contacts=grown), todo))


def _taken(
    states: State, new: State, info: StepInfo, applied: jax.Array, order: np.ndarray, todo: np.ndarray
) -> tuple[State, list[StepInfo], list[StepInfo], np.ndarray]:
    """What a chunk run on the scenes ``order`` (slots of the chunk; numbers ≥ B are
    padding) did to the B scenes whose budgets were ``todo``: the states with the chunk's
    results put back, each scene's infos of its applied steps, the infos of the steps
    that overflowed (to grow the buffers for), and the applied step counts."""
    size = len(todo)
    # slot of each real scene in the chunk (a scene left out took no step)
    slot = np.full(size, -1, np.int64)
    real = order < size
    slot[order[real]] = np.flatnonzero(real)
    ran = np.flatnonzero(slot >= 0)
    states = _permute(new, slot) if len(ran) == size else _put(states, ran, _permute(new, slot[ran]))
    host_info = jax.tree_util.tree_map(np.asarray, info)
    n_ok = np.zeros(size, np.int64)
    n_ok[ran] = np.asarray(applied)[slot[ran]].sum(axis=1)
    failed, chunk_infos = [], []
    for b in range(size):
        k = max(slot[b], 0)
        chunk_infos.append(jax.tree_util.tree_map(lambda a: a[k, : n_ok[b]], host_info))  # noqa: B023
        if n_ok[b] < todo[b]:
            failed.append(jax.tree_util.tree_map(lambda a: a[k, n_ok[b]], host_info))  # noqa: B023
    return states, chunk_infos, failed, n_ok


def _concat(pieces: list[StepInfo]) -> StepInfo:
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *pieces)
