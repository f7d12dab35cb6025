"""Ballistic deposition of the initial configuration (model.md, "The experiment" 1).

Spheres fall vertically, one by one, at uniformly random (x, y) in the periodic box.  As
soon as a falling sphere comes closer than the capture radius ``r_capt`` to the deposit
or to the floor, it is placed in contact and sticks for good.

The paper leaves two points open; cdjax's choices:

* **Distance**: ``r_capt`` is a *centre-to-centre* distance for sphere pairs (paper
  default 3R, i.e. capture at a surface gap of r_capt − 2R = R).  The floor captures at
  the same surface gap: when the centre height drops below r_capt − R.
* **Placing in contact**: the captured sphere moves along the line of centres onto the
  capturing sphere (to a centre distance 2R); captured by the floor it moves straight down
  onto it (z = R).  Since the sphere was at least r_capt from every other sphere when it
  was captured and moves by r_capt − 2R, it never overlaps another sphere.

The search for the first sphere hit looks only at the spheres whose centres lie in the
3 × 3 columns of a horizontal cell grid (cells at least r_capt wide) around the drop
point, in a compiled ``lax.fori_loop``: O(N) in all (the paper's 1015 spheres and 65 000
alike take seconds).  It finds the sphere an all-pairs search finds; the arithmetic on
differently shaped arrays may round differently (by ≤ 5e-16 R; bitwise on the paper's
scene).  A column holds at most a fixed number of spheres (about twice its mean); a
deposit that overflows one is redone with twice the capacity (which only bounds the search).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

from cdjax import compilation_cache

compilation_cache.enable_default()  # see cdjax.compilation_cache

Array = jax.Array


def ballistic_deposit(
    key: Array,
    n: int,
    box: tuple[float, float],
    capture_radius: float = 3.0,
    radius: float = 1.0,
) -> Array:
    """Centres (n, 3) of a ballistic deposit of ``n`` equal spheres.

    Args:
      key: JAX PRNG key; the deposit is a deterministic function of it.
      n: number of spheres.
      box: periodic lengths (Lx, Ly), in R.
      capture_radius: centre-to-centre capture distance r_capt (≥ 2·radius), in R.
      radius: sphere radius, in R.

    Returns:
      (n, 3) centres with x, y in [0, L), deposited on the floor z = 0.
    """
    cells = tuple(max(1, math.floor(float(length) / float(capture_radius))) for length in box)
    # a column's expected count, with room for the deposit's height fluctuations
    per_column = n / (cells[0] * cells[1])
    capacity = max(16, math.ceil(2.0 * per_column + 8.0 * math.sqrt(per_column)))
    while True:
        x, overflow = _deposit(key, n, cells, capacity, jnp.asarray(box), capture_radius, radius)
        if not bool(overflow):
            return x
        capacity *= 2


@functools.partial(jax.jit, static_argnames=("n", "cells", "capacity"))
def _deposit(
    key: Array,
    n: int,
    cells: tuple[int, int],
    capacity: int,
    box: Array,
    capture_radius: float | Array,
    radius: float | Array,
) -> tuple[Array, Array]:
    """The deposit and whether a column overflowed ``capacity`` (then it is incomplete)."""
    lengths = jnp.asarray(box, dtype=jnp.result_type(float))
    dtype = lengths.dtype
    rc = jnp.asarray(capture_radius, dtype)
    r = jnp.asarray(radius, dtype)
    drop_xy = jax.random.uniform(key, (n, 2), dtype) * lengths
    grid = jnp.asarray(cells)

    def column(xy: Array) -> Array:
        c = jnp.clip(jnp.floor(xy / lengths * grid).astype(jnp.int32), 0, grid - 1)
        return c[0] * cells[1] + c[1]

    around = jnp.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)], jnp.int32)

    def place(k: Array, carry: tuple[Array, Array, Array, Array]) -> tuple[Array, Array, Array, Array]:
        pos, members, count, overflow = carry
        xy = drop_xy[k]
        c = jnp.clip(jnp.floor(xy / lengths * grid).astype(jnp.int32), 0, grid - 1)
        near = jnp.mod(c + around, grid)
        candidates = members[near[:, 0] * cells[1] + near[:, 1]].reshape(-1)
        valid = candidates >= 0
        p = pos[jnp.where(valid, candidates, 0)]
        d = p[:, :2] - xy
        d = d - lengths * jnp.round(d / lengths)
        rho2 = jnp.sum(d * d, axis=-1)
        hit = valid & (rho2 < rc * rc)
        z_hit = jnp.where(hit, p[:, 2] + jnp.sqrt(jnp.where(hit, rc * rc - rho2, 0.0)), -jnp.inf)
        j = jnp.argmax(z_hit)
        z_capture = z_hit[j]
        by_sphere = z_capture > rc - r
        # captured by sphere j: move along the line of centres to contact (distance 2R)
        offset = jnp.concatenate([-d[j], (z_capture - p[j, 2])[None]])  # |offset| = r_capt
        on_sphere = p[j] + 2.0 * r * offset / rc
        on_floor = jnp.concatenate([xy, r[None]])
        new = jnp.where(by_sphere, on_sphere, on_floor)
        new = jnp.concatenate([jnp.mod(new[:2], lengths), new[2:]])
        home = column(new[:2])
        members = members.at[home, count[home]].set(k, mode="drop")
        overflow = overflow | (count[home] >= capacity)
        return pos.at[k].set(new), members, count.at[home].add(1), overflow

    members = jnp.full((cells[0] * cells[1], capacity), -1, jnp.int32)
    count = jnp.zeros(cells[0] * cells[1], jnp.int32)
    start = (jnp.zeros((n, 3), dtype), members, count, jnp.asarray(False))
    pos, _, _, overflow = jax.lax.fori_loop(0, n, place, start)
    return pos, overflow
