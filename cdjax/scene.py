"""Build a scene (model and initial state) from plain arrays, with input validation.

This is the entry point for a user's own scene::

    import cdjax
    model, state = cdjax.make_scene(
        positions, radius=1.0, box=(10.0, 10.0), floor=True,
        piston=cdjax.Piston(height=8.0, mass=1000.0, load=0.25),
        law=cdjax.ContactLaw(mu=0.3, mu_t=0.1, mu_n=0.1, f_coh=1.0, d_coh=0.05),
        dt=0.1, iterations=50)
    state, info = cdjax.advance(model, state, 1000)
    forces = cdjax.contact_forces(model, state)

Units: R = ρ = F_coh = τ = 1 (see the README).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cdjax.model import Model, State, empty_contact_set
from cdjax.params import ContactLaw, InputError, Rows, law_as_arrays, validate_law
from cdjax.simulate import allocate_neighbors, initial_buffers
from cdjax.solver import ACCELERATIONS


@dataclasses.dataclass(frozen=True)
class Piston:
    """The piston: a horizontal plane with one degree of freedom (its height).

    Attributes:
      height: initial height of the plane, in R.
      mass: in ρR³ (paper: 1000).
      load: constant downward force F on it, in F_coh (paper: p·Lx·Ly, p = 1/400).
      velocity: initial velocity (positive up), in R/τ.
    """

    height: float
    mass: float = 1000.0
    load: float = 0.0
    velocity: float = 0.0


def _array(name: str, value: Any, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
    try:
        arr = np.broadcast_to(np.asarray(value, dtype=np.float64), shape)
    except ValueError as err:
        raise InputError(
            f"{name} must have shape {shape} (or broadcast to it), got {np.shape(value)}."
        ) from err
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite (no NaN or inf).")
    return np.array(arr, dtype=dtype)


def _min_gaps(x: np.ndarray, radius: np.ndarray, box: tuple[float, float]) -> tuple[float, int, int]:
    """Smallest sphere–sphere gap (min image in x, y) and the pair where it occurs."""
    n = len(x)
    best, bi, bj = np.inf, -1, -1
    period = np.array(box)
    for start in range(0, n, 512):
        d = x[None, :, :] - x[start : start + 512, None, :]
        d[..., :2] -= period * np.round(d[..., :2] / period)
        gap = np.sqrt(np.sum(d * d, -1)) - radius[None, :] - radius[start : start + 512, None]
        rows = np.arange(start, min(start + 512, n))
        gap[np.arange(len(rows)), rows] = np.inf
        k = np.unravel_index(np.argmin(gap), gap.shape)
        if gap[k] < best:
            best, bi, bj = float(gap[k]), int(rows[k[0]]), int(k[1])
    return best, bi, bj


def make_scene(
    positions: Any,
    *,
    radius: Any = 1.0,
    box: tuple[float, float],
    velocities: Any = 0.0,
    angular_velocities: Any = 0.0,
    mass: Any = None,
    density: float = 1.0,
    external_force: Any = 0.0,
    external_torque: Any = 0.0,
    floor: bool = True,
    piston: Piston | None = None,
    law: ContactLaw | None = None,
    rows: Rows | None = None,
    dt: float = 0.1,
    iterations: int = 50,
    relaxation: float = 1.0,
    mass_splitting: bool = True,
    acceleration: str = "none",
    overlap_correction: float = 0.0,
    margin: float = 0.1,
    skin: float = 0.5,
    wall_friction: bool = True,
    wall_cohesion: bool = True,
    overlap_tolerance: float = 1e-3,
    dtype: Any = jnp.float64,
) -> tuple[Model, State]:
    """Build and validate a scene of N spheres.

    Args:
      positions: (N, 3) sphere centres, in R.  x, y are wrapped into the box.
      radius: scalar or (N,) radii, in R (> 0).
      box: (Lx, Ly) periodic box lengths, in R (each at least 2·(2 R_max + margin),
        about two sphere diameters).
      velocities, angular_velocities: (N, 3) or broadcastable, in R/τ and 1/τ.
      mass: (N,) sphere masses in ρR³; default density·(4π/3)R³.
      density: in ρ, used when ``mass`` is not given.
      external_force, external_torque: (N, 3) constant per-sphere force (F_coh) and
        torque (F_coh·R); e.g. gravity would be ``mass[:, None] * g``.
      floor: whether the plane z = 0 bounds the scene from below.
      piston: the piston, or ``None`` for no upper wall.
      law: contact-law parameters, default ``ContactLaw()``.  The same laws act at the
        floor and the piston, with r_eff = R of the sphere.
      rows: which optional rows to build; default: those ``law`` needs (a mode whose
        coefficient is zero is left out).  Pass ``Rows()`` to build all of them.
      dt: time step, in τ (> 0).
      iterations: Jacobi iterations per step K (>= 1).
      relaxation: Jacobi relaxation ω_r in (0, 2).
      mass_splitting: the solver's stabilisation (see :mod:`cdjax.solver`); ``False``
        gives plain Jacobi, for comparison only.
      acceleration: ``"none"`` or ``"nesterov"`` (see :func:`cdjax.solver.solve`).
      overlap_correction: β in [0, 1], fraction of an existing overlap removed per step
        through the velocity.  Default 0: with a finite K, any β > 0 pumps energy into
        a column under the heavy piston (measured: the piston is launched, see the
        README), while β = 0 comes to rest with overlaps bounded by the solver error.
      margin: contact detection distance, in R; must exceed d_coh.
      skin: neighbour-list skin, in R.
      wall_friction: friction laws (sliding, rolling, torsion) at the floor and piston.
      wall_cohesion: cohesion at the floor and piston.
      overlap_tolerance: largest initial overlap accepted, in R.
      dtype: ``jnp.float32`` or ``jnp.float64`` (the latter needs
        ``jax.config.update("jax_enable_x64", True)``).

    Returns:
      ``(model, state)``; advance them with :func:`cdjax.advance`.

    Raises:
      InputError: naming the invalid field.
    """
    dtype = jnp.dtype(dtype)
    law = ContactLaw() if law is None else law
    if dtype not in (jnp.float32, jnp.float64):
        raise InputError(f"dtype must be float32 or float64, got {dtype}.")
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise InputError(
            "dtype float64 needs 64-bit JAX: call jax.config.update('jax_enable_x64', True) "
            "before building the scene, or pass dtype=jnp.float32."
        )
    x = np.array(positions, dtype=np.float64)  # a copy: x, y are wrapped below
    if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] < 1:
        raise InputError(f"positions must have shape (N, 3) with N >= 1, got {x.shape}.")
    if not np.all(np.isfinite(x)):
        raise InputError("positions must be finite (no NaN or inf).")
    n = x.shape[0]
    if n * (n + 2) >= np.iinfo(np.int32).max:
        raise InputError(f"positions: N = {n} spheres is too many for int32 contact keys.")
    r = _array("radius", radius, (n,), np.float64)
    if np.any(r <= 0):
        raise InputError(f"radius must be > 0, got min {r.min()}.")
    box = (float(box[0]), float(box[1]))
    if not margin > 0:
        raise InputError(f"margin must be > 0, got {margin}.")
    contact_range = 2.0 * r.max() + margin
    if min(box) < 2.0 * contact_range:
        raise InputError(
            f"box {box} is smaller than twice the contact range 2·(2 R_max + margin) = "
            f"{2 * contact_range:g} in x or y (about two sphere diameters): the minimum-image "
            "convention would miss contacts with a second image. Use a larger box."
        )
    m = density * 4.0 / 3.0 * np.pi * r**3 if mass is None else _array("mass", mass, (n,), np.float64)
    if np.any(m <= 0):
        raise InputError(f"mass must be > 0, got min {np.min(m)}.")
    if not dt > 0:
        raise InputError(f"dt must be > 0, got {dt}.")
    if int(iterations) != iterations or iterations < 1:
        raise InputError(f"iterations must be an integer >= 1, got {iterations}.")
    if not 0 < relaxation < 2:
        raise InputError(f"relaxation must lie in (0, 2), got {relaxation}.")
    if acceleration not in ACCELERATIONS:
        raise InputError(f"acceleration must be one of {ACCELERATIONS}, got {acceleration!r}.")
    if not 0 <= overlap_correction <= 1:
        raise InputError(f"overlap_correction must lie in [0, 1], got {overlap_correction}.")
    validate_law(law)
    d_coh = float(np.max(np.asarray(law.d_coh)))
    if not margin > d_coh:
        raise InputError(
            f"margin ({margin}) must exceed law.d_coh ({d_coh}) so that every cohesive contact is detected."
        )
    if not skin >= 0:
        raise InputError(f"skin must be >= 0, got {skin}.")
    if piston is not None:
        if not piston.mass > 0:
            raise InputError(f"piston.mass must be > 0, got {piston.mass}.")
        if not piston.load >= 0:
            raise InputError(f"piston.load must be >= 0 (it pushes down), got {piston.load}.")

    period = np.array(box)
    x[:, :2] = np.mod(x[:, :2], period)
    if n > 1:
        gap, a, b = _min_gaps(x, r, box)
        if gap < -overlap_tolerance:
            raise InputError(
                f"positions: spheres {a} and {b} overlap by {-gap:.3g} R at the start "
                f"(overlap_tolerance = {overlap_tolerance})."
            )
    if floor and np.min(x[:, 2] - r) < -overlap_tolerance:
        k = int(np.argmin(x[:, 2] - r))
        raise InputError(f"positions: sphere {k} penetrates the floor by {-(x[k, 2] - r[k]):.3g} R.")
    if piston is not None and np.min(piston.height - x[:, 2] - r) < -overlap_tolerance:
        k = int(np.argmin(piston.height - x[:, 2] - r))
        raise InputError(f"positions: sphere {k} penetrates the piston (piston.height = {piston.height}).")

    inertia = 0.4 * m * r**2
    model = Model(
        radius=jnp.asarray(r, dtype),
        inv_mass=jnp.asarray(1.0 / m, dtype),
        inv_inertia=jnp.asarray(1.0 / inertia, dtype),
        external_force=jnp.asarray(_array("external_force", external_force, (n, 3), np.float64), dtype),
        external_torque=jnp.asarray(_array("external_torque", external_torque, (n, 3), np.float64), dtype),
        law=law_as_arrays(law, dtype),
        piston_inv_mass=jnp.asarray(0.0 if piston is None else 1.0 / piston.mass, dtype),
        piston_load=jnp.asarray(0.0 if piston is None else piston.load, dtype),
        dt=jnp.asarray(dt, dtype),
        relaxation=jnp.asarray(relaxation, dtype),
        overlap_correction=jnp.asarray(overlap_correction, dtype),
        box=box,
        floor=bool(floor),
        piston=piston is not None,
        rows=Rows.needed_by(law) if rows is None else rows,
        iterations=int(iterations),
        mass_splitting=bool(mass_splitting),
        margin=float(margin),
        skin=float(skin),
        wall_friction=bool(wall_friction),
        wall_cohesion=bool(wall_cohesion),
        acceleration=acceleration,
    )
    pos = jnp.asarray(x, dtype)
    height = jnp.asarray(0.0 if piston is None else piston.height, dtype)
    state = State(
        position=pos,
        velocity=jnp.asarray(_array("velocities", velocities, (n, 3), np.float64), dtype),
        angular_velocity=jnp.asarray(
            _array("angular_velocities", angular_velocities, (n, 3), np.float64), dtype
        ),
        piston_height=height,
        piston_velocity=jnp.asarray(0.0 if piston is None else piston.velocity, dtype),
        time=jnp.asarray(0.0, dtype),
        step=jnp.asarray(0, jnp.int32),
        contacts=empty_contact_set(1, model.rows, dtype),
        neighbors=allocate_neighbors(model, pos, height),
    )
    return model, initial_buffers(model, state)
