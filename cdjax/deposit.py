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

The search for the first sphere hit is vectorised (O(N) per sphere, in a compiled
``lax.fori_loop``): the paper's 1015 spheres take well under a second.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from cdjax import compilation_cache

compilation_cache.enable_default()  # see cdjax.compilation_cache

Array = jax.Array


@functools.partial(jax.jit, static_argnames=("n",))
def ballistic_deposit(
    key: Array,
    n: int,
    box: tuple[float, float] | Array,
    capture_radius: float | Array = 3.0,
    radius: float | Array = 1.0,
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
    lengths = jnp.asarray(box, dtype=jnp.result_type(float))
    dtype = lengths.dtype
    rc = jnp.asarray(capture_radius, dtype)
    r = jnp.asarray(radius, dtype)
    drop_xy = jax.random.uniform(key, (n, 2), dtype) * lengths
    index = jnp.arange(n)

    def place(k: Array, pos: Array) -> Array:
        xy = drop_xy[k]
        d = pos[:, :2] - xy
        d = d - lengths * jnp.round(d / lengths)
        rho2 = jnp.sum(d * d, axis=-1)
        hit = (index < k) & (rho2 < rc * rc)
        z_hit = jnp.where(hit, pos[:, 2] + jnp.sqrt(jnp.where(hit, rc * rc - rho2, 0.0)), -jnp.inf)
        j = jnp.argmax(z_hit)
        z_capture = z_hit[j]
        by_sphere = z_capture > rc - r
        # captured by sphere j: move along the line of centres to contact (distance 2R)
        offset = jnp.concatenate([-d[j], (z_capture - pos[j, 2])[None]])  # |offset| = r_capt
        on_sphere = pos[j] + 2.0 * r * offset / rc
        on_floor = jnp.concatenate([xy, r[None]])
        new = jnp.where(by_sphere, on_sphere, on_floor)
        new = jnp.concatenate([jnp.mod(new[:2], lengths), new[2:]])
        return pos.at[k].set(new)

    return jax.lax.fori_loop(0, n, place, jnp.zeros((n, 3), dtype))
