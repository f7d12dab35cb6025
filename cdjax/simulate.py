"""Time stepping of one scene: a batch of one on one device (:func:`cdjax.batch.advance`).

The physics is in :func:`cdjax.timestep.step` (pure); :mod:`cdjax.batch` runs it in
compiled chunks with overflow recovery — a step that overflows a buffer is not applied,
the buffer grows and the step is redone, so no contact is ever dropped silently.
"""

from __future__ import annotations

from collections.abc import Callable

import jax

from cdjax import batch
from cdjax.model import Model, State
from cdjax.timestep import StepInfo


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

    def one(states: State, infos: list[StepInfo]) -> None:
        assert callback is not None
        callback(batch.take(states, 0), infos[0])

    states, infos = batch.advance(
        batch.stack([model]),
        batch.stack([state]),
        [n_steps],
        chunk=chunk,
        mesh=batch.scene_mesh(jax.devices()[:1]),
        callback=None if callback is None else one,
    )
    return batch.take(states, 0), infos[0]
