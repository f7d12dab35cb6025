"""The model (parameters, fixed during a run) and the state (what a time step changes).

Both are pytrees.  Array leaves can be batched with ``vmap`` and differentiated; the
static fields (box, which walls exist, which constraint rows exist, and the static
solver options: iteration count, acceleration, contact margin, …) are part of the tree
structure and trigger recompilation when changed.

Body indexing used throughout: spheres are bodies ``0 .. N-1``; body ``N`` is the floor
(plane z = 0, fixed) and body ``N + 1`` is the piston (a horizontal plane with one
degree of freedom, its height).  A contact joins bodies ``i < j``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cdjax import compilation_cache
from cdjax._pytree import pytree_dataclass, replace, static_field
from cdjax.neighbors import Neighbors
from cdjax.params import ContactLaw, Rows, SolverOptions

compilation_cache.enable_default()  # the first JAX module of cdjax: see cdjax.compilation_cache

Array = jnp.ndarray


def key_dtype(n_spheres: int) -> np.dtype:
    """The integer type of the contact keys ``i·(N+2) + j`` of a scene of ``n_spheres``:
    int32 while every key fits (N ≤ 46 338), else int64 (which needs 64-bit JAX)."""
    fits = (n_spheres + 2) ** 2 < np.iinfo(np.int32).max
    return np.dtype(np.int32) if fits else np.dtype(np.int64)


def empty_key(dtype: Any) -> int:
    """Key of an empty slot in a :class:`ContactSet` of keys of ``dtype`` (its largest
    value: it sorts after every real contact)."""
    return int(np.iinfo(dtype).max)


@pytree_dataclass
class Model:
    """Everything that defines a scene and does not change during a run.

    Attributes:
      radius: (N,) sphere radii, in R.
      inv_mass: (N,) inverse sphere masses, in 1/(ρR³).
      inv_inertia: (N,) inverse moments of inertia, in 1/(ρR⁵).
      external_force: (N, 3) constant force on each sphere, in F_coh.
      external_torque: (N, 3) constant torque on each sphere, in F_coh·R.
      law: contact-law parameters (Eqs. 1–4).
      piston_inv_mass: inverse piston mass, 1/(ρR³) (paper: mass 1000 ρR³).
      piston_load: downward force F on the piston, in F_coh (paper: p·Lx·Ly with
        p = F_coh/(400 R²)).
      piston_ramp_time: the load rises linearly to F over this time, in τ (0: at once).
      piston_max_speed: the load drives the piston down at most this fast, in R/τ (0: no
        cap); see :class:`cdjax.params.Piston`.
      solver: the numerical options (time step, iterations, …; MJX's ``Model.opt``).
      box: (Lx, Ly), periodic lengths in R (static).
      floor: whether the floor z = 0 exists (static).
      piston: whether the piston exists (static).
      rows: which optional constraint rows exist (static).
    """

    radius: Array
    inv_mass: Array
    inv_inertia: Array
    external_force: Array
    external_torque: Array
    law: ContactLaw
    piston_inv_mass: Array
    piston_load: Array
    piston_ramp_time: Array
    piston_max_speed: Array
    solver: SolverOptions
    box: tuple[float, float] = static_field()
    floor: bool = static_field()
    piston: bool = static_field()
    rows: Rows = static_field()

    @property
    def n_spheres(self) -> int:
        return self.radius.shape[-1]

    @property
    def n_bodies(self) -> int:
        """Spheres plus the two wall slots (floor, piston), present or not."""
        return self.n_spheres + 2


@pytree_dataclass
class ContactSet:
    """The contacts of the last step and their impulses, in the world frame.

    Serves as the warm start of the next step (matched by ``key``) and as the record of
    contact forces.  Slots are sorted by ``key = i·(N+2) + j``; empty slots hold
    :func:`empty_key` and zero impulses.  Rows the model does not build are ``None``.

    Attributes:
      key: (C,) contact keys (:func:`key_dtype`: int32, int64 above 46 338 spheres).
      normal: (C, 3) unit normal from body i towards body j.
      gap: (C,) surface gap at the start of the step, in R (negative: overlap).
      excluded: (C,) excluded-volume normal impulse Λ = λ·dt ≥ 0, in F_coh·τ.
      cohesion: (C,) cohesion impulse F_coh·dt applied at this contact (or ``None``).
      sliding: (C, 3) tangential impulse on j, world frame (or ``None``).
      torsion: (C,) torsion couple impulse on j about the normal (or ``None``).
      rolling: (C, 3) rolling couple impulse on j, world frame (or ``None``).
      travel: (C, 8) relative motion accumulated at the contact since it entered the set
        (gap < margin), in R: ``[0]`` the normal opening, ``[1:4]`` the sliding
        displacement of j's contact point relative to i's (world frame), ``[4:7]`` and
        ``[7]`` r_eff times the tangential (rolling) and normal (twist) relative rotation.
        The blocked-state criterion (:mod:`cdjax.rest`) takes its net change over a
        window: a jitter integrates to about zero, a slip or a roll to its length.
    """

    key: Array
    normal: Array
    gap: Array
    excluded: Array
    cohesion: Array | None
    sliding: Array | None
    torsion: Array | None
    rolling: Array | None
    travel: Array

    @property
    def capacity(self) -> int:
        return self.key.shape[-1]

    @property
    def valid(self) -> Array:
        return self.key != empty_key(self.key.dtype)


def empty_contact_set(capacity: int, rows: Rows, dtype: Any, n_spheres: int) -> ContactSet:
    """A :class:`ContactSet` of ``capacity`` empty slots (keys of a scene of ``n_spheres``)."""
    zeros = jnp.zeros((capacity,), dtype)
    vec = jnp.zeros((capacity, 3), dtype)
    return ContactSet(
        key=jnp.full((capacity,), empty_key(key_dtype(n_spheres)), key_dtype(n_spheres)),
        normal=vec,
        gap=zeros,
        excluded=zeros,
        cohesion=zeros if rows.cohesion else None,
        sliding=vec if rows.sliding else None,
        torsion=zeros if rows.torsion else None,
        rolling=vec if rows.rolling else None,
        travel=jnp.zeros((capacity, 8), dtype),
    )


@pytree_dataclass
class State:
    """Dynamic state of a scene.

    Attributes:
      position: (N, 3) sphere centres, in R (x, y wrapped into the box).
      velocity: (N, 3) in R/τ.
      angular_velocity: (N, 3) in 1/τ.  Spheres carry no orientation.
      piston_height: height of the piston plane, in R.
      piston_velocity: its velocity (positive up), in R/τ.
      time: simulated time, in τ.
      step: number of steps taken.
      contacts: contacts and impulses of the last step (warm start, force record).
      neighbors: neighbour list of sphere pairs (jax-md).
      position_low, piston_height_low: in float32, the rounding remainders of
        ``position`` and ``piston_height`` (the coordinate is ``hi + lo``,
        :mod:`cdjax.compensated`), in R; ``None`` in float64.
    """

    position: Array
    velocity: Array
    angular_velocity: Array
    piston_height: Array
    piston_velocity: Array
    time: Array
    step: Array
    contacts: ContactSet
    neighbors: Neighbors
    position_low: Array | None = None
    piston_height_low: Array | None = None


def with_solver(model: Model, **changes: Any) -> Model:
    """``model`` with some solver options changed, e.g. ``with_solver(model, dt=0.05)``
    (a static option recompiles).  A numeric option keeps the model's dtype (a Python
    float under 64-bit JAX would otherwise turn a float32 model's step into float64)."""

    def cast(name: str, value: Any) -> Any:
        old = getattr(model.solver, name)
        return jnp.asarray(value, old.dtype) if isinstance(old, jax.Array) else value

    return replace(model, solver=replace(model.solver, **{k: cast(k, v) for k, v in changes.items()}))
