"""Chunked time stepping of one scene, with overflow recovery.

The physics is in :func:`cdjax.timestep.step` (pure).  This module runs it in jit-compiled
``lax.scan`` chunks.  Buffers have static sizes (:mod:`cdjax.buffers`); a step that
overflows one of them is *not applied*: the chunk freezes at the last good state, the
host grows the buffer that overflowed and the step is redone.  No contact is ever
dropped silently.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from cdjax import buffers
from cdjax.model import Model, State
from cdjax.timestep import StepInfo, step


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
        Every call runs the same compiled chunk whatever ``n_steps`` (a shorter run
        stops inside it; the steps it skips cost nothing), so runs of any length on one
        scene compile once.
      callback: called after every chunk with the state and that chunk's step infos.

    Returns:
      The final state and the infos of all applied steps, stacked along axis 0.
    """
    if n_steps < 0:
        raise ValueError(f"n_steps must be >= 0, got {n_steps}")
    length = chunk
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
            state = buffers.grow(model, state, failed)
        if callback is not None:
            callback(state, infos[-1])
    if not infos:
        return state, empty_info(model, state)
    return state, jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *infos)
