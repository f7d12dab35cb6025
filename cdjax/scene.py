"""Build a scene (model and initial state) from plain arrays, with input validation.

This is the entry point for a user's own scene::

    import cdjax
    model, state = cdjax.make_scene(
        positions, radius=1.0, box=(10.0, 10.0), floor=True,
        piston=cdjax.Piston(height=8.0, mass=1000.0, load=0.25),
        law=cdjax.ContactLaw(mu=0.3, mu_t=0.1, mu_n=0.1, f_coh=1.0, d_coh=0.05),
        solver=cdjax.SolverOptions(dt=0.1, iterations=50))
    state, info = cdjax.advance(model, state, 1000)
    forces = cdjax.contact_forces(model, state)

Units: R = ρ = F_coh = τ = 1 (see the README).
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cdjax import buffers
from cdjax.errors import InputError
from cdjax.model import Model, State, key_dtype
from cdjax.params import (
    ContactLaw,
    Piston,
    Rows,
    SolverOptions,
    check_detection,
    check_float32_piston,
    check_governor,
    checked,
    law_as_arrays,
)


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


def _closest_pair(
    x: np.ndarray, radius: np.ndarray, box: tuple[float, float], cutoff: float
) -> tuple[float, int, int]:
    """Smallest sphere–sphere gap (min image in x, y) among the pairs whose centres are
    closer than ``cutoff``, and the pair; ``(inf, -1, -1)`` if there is none.

    A grid of cells at least ``cutoff`` wide: each sphere meets the spheres of the 27
    cells around its own, so the search is O(N) (a 260 000-sphere deposit in seconds).
    """
    period = np.asarray(box, dtype=np.float64)
    cells = np.maximum(1, np.floor(period / cutoff)).astype(np.int64)
    cxy = np.minimum((np.mod(x[:, :2], period) / (period / cells)).astype(np.int64), cells - 1)
    cz = np.floor((x[:, 2] - x[:, 2].min()) / cutoff).astype(np.int64)
    layers = int(cz.max()) + 1

    def key(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray) -> np.ndarray:
        return (iz * cells[1] + np.mod(iy, cells[1])) * cells[0] + np.mod(ix, cells[0])

    keys = key(cxy[:, 0], cxy[:, 1], cz)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    best, bi, bj = np.inf, -1, -1
    for dz, dy, dx in itertools.product((-1, 0, 1), repeat=3):
        inside = (cz + dz >= 0) & (cz + dz < layers)
        k = key(cxy[:, 0] + dx, cxy[:, 1] + dy, cz + dz)
        lo = np.searchsorted(sorted_keys, k, "left")
        hi = np.where(inside, np.searchsorted(sorted_keys, k, "right"), lo)
        for t in range(int(np.max(hi - lo, initial=0))):
            i = np.nonzero(lo + t < hi)[0]
            j = order[lo[i] + t]
            i, j = i[i != j], j[i != j]
            d = x[j] - x[i]
            d[:, :2] -= period * np.round(d[:, :2] / period)
            gap = np.sqrt(np.sum(d * d, -1)) - radius[i] - radius[j]
            if len(gap) and gap.min() < best:
                m = int(np.argmin(gap))
                best, bi, bj = float(gap[m]), int(min(i[m], j[m])), int(max(i[m], j[m]))
    return best, bi, bj


def _check_dtype(dtype: jnp.dtype) -> None:
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise InputError(
            "solver.dtype float64 needs 64-bit JAX: call cdjax.params.use_precision('float64') "
            "(or jax.config.update('jax_enable_x64', True)) before building the scene, or use "
            "SolverOptions(dtype='float32')."
        )


def _check_positions(positions: Any) -> np.ndarray:
    x = np.array(positions, dtype=np.float64)  # a copy: x, y are wrapped later
    if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] < 1:
        raise InputError(f"positions must have shape (N, 3) with N >= 1, got {x.shape}.")
    if not np.all(np.isfinite(x)):
        raise InputError("positions must be finite (no NaN or inf).")
    if key_dtype(x.shape[0]) == np.int64 and not jax.config.jax_enable_x64:
        raise InputError(
            f"positions: N = {x.shape[0]} spheres need 64-bit contact keys (above 46 338 spheres): "
            "call cdjax.params.use_precision('float64') or jax.config.update('jax_enable_x64', True) "
            "before building the scene (a float32 scene stays float32)."
        )
    return x


def check_box(
    box: tuple[float, float], r_max: float, margin: float, where: str = "box"
) -> tuple[float, float]:
    """``box`` as floats, checked against the contact range (``where``: the key named)."""
    box = (float(box[0]), float(box[1]))
    contact_range = 2.0 * r_max + margin
    if min(box) < 2.0 * contact_range:
        raise InputError(
            f"{where} {list(box)} is smaller than twice the contact range 2·(2 R_max + margin) = "
            f"{2 * contact_range:g} in x or y (about two sphere diameters): the minimum-image "
            "convention would miss contacts with a second image. Use a larger box."
        )
    return box


def _check_no_overlap(
    x: np.ndarray, r: np.ndarray, box: tuple[float, float], floor: bool, piston: Piston | None, tol: float
) -> None:
    """Reject a start in which spheres overlap each other or the walls by more than ``tol``."""
    if len(x) > 1:
        gap, a, b = _closest_pair(x, r, box, cutoff=2.0 * float(np.max(r)))
        if gap < -tol:
            raise InputError(
                f"positions: spheres {a} and {b} overlap by {-gap:.3g} R at the start "
                f"(overlap_tolerance = {tol})."
            )
    if floor and np.min(x[:, 2] - r) < -tol:
        k = int(np.argmin(x[:, 2] - r))
        raise InputError(f"positions: sphere {k} penetrates the floor by {-(x[k, 2] - r[k]):.3g} R.")
    if piston is not None and np.min(piston.height - x[:, 2] - r) < -tol:
        k = int(np.argmin(piston.height - x[:, 2] - r))
        raise InputError(f"positions: sphere {k} penetrates the piston (piston.height = {piston.height}).")


#: The solver options that are arrays of the scene's dtype (the others are static).
_SOLVER_ARRAYS = ("dt", "relaxation", "overlap_correction")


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
    solver: SolverOptions | None = None,
    rows: Rows | None = None,
    overlap_tolerance: float = 1e-3,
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
      piston: the piston (:class:`cdjax.params.Piston`), or ``None`` for no upper wall.
      law: contact-law parameters (:class:`cdjax.params.ContactLaw`, Eqs. 1–4), default
        ``ContactLaw()``.  The same laws act at the floor and the piston, with r_eff = R
        of the sphere, unless ``law.wall_friction`` / ``law.wall_cohesion`` are off.
      solver: numerical options (:class:`cdjax.params.SolverOptions`: time step,
        iterations, acceleration, dtype, margins), default ``SolverOptions()``.
      rows: which optional rows to build; default: those ``law`` needs (a mode whose
        coefficient is zero is left out).  Pass ``Rows()`` to build all of them.
      overlap_tolerance: largest initial overlap accepted, in R.

    Returns:
      ``(model, state)``; advance them with :func:`cdjax.advance`.

    Raises:
      InputError: naming the invalid field (``law.mu_t``, ``solver.dt``, ``positions``…).
    """
    law = checked(ContactLaw() if law is None else law, "law")
    solver = checked(SolverOptions() if solver is None else solver, "solver")
    check_detection(law, solver)
    dtype = solver.dtype.dtype
    _check_dtype(dtype)
    x, r, m, box = _checked_spheres(positions, radius, mass, density, box, solver.margin)
    if piston is not None:
        piston = checked(piston, "piston")
        check_governor(piston.max_speed, piston.load, piston.mass, float(np.max(np.asarray(solver.dt))))
        dt_min = float(np.min(np.asarray(solver.dt)))
        check_float32_piston(solver.dtype, piston.mass, piston.load, dt_min, float(np.max(r)))
    _check_no_overlap(x, r, box, floor, piston, overlap_tolerance)
    n = len(x)

    def array(name: str, value: Any, shape: tuple[int, ...]) -> jnp.ndarray:
        return jnp.asarray(_array(name, value, shape, np.float64), dtype)

    model = Model(
        radius=jnp.asarray(r, dtype),
        inv_mass=jnp.asarray(1.0 / m, dtype),
        inv_inertia=jnp.asarray(1.0 / (0.4 * m * r**2), dtype),
        external_force=array("external_force", external_force, (n, 3)),
        external_torque=array("external_torque", external_torque, (n, 3)),
        law=law_as_arrays(law, dtype),
        **_piston_arrays(piston, dtype),
        solver=dataclasses.replace(
            solver, **{k: jnp.asarray(getattr(solver, k), dtype) for k in _SOLVER_ARRAYS}
        ),
        box=box,
        floor=bool(floor),
        piston=piston is not None,
        rows=Rows.needed_by(law) if rows is None else rows,
    )
    v, w = array("velocities", velocities, (n, 3)), array("angular_velocities", angular_velocities, (n, 3))
    return model, _initial_state(model, jnp.asarray(x, dtype), v, w, piston)


def _initial_state(
    model: Model,
    position: jnp.ndarray,
    velocity: jnp.ndarray,
    angular_velocity: jnp.ndarray,
    piston: Piston | None,
) -> State:
    """The state at t = 0, with its first buffers (:func:`cdjax.buffers.allocate`)."""
    dtype = position.dtype
    height = jnp.asarray(0.0 if piston is None else piston.height, dtype)
    nbrs, contacts = buffers.allocate(model, position, height)
    return State(
        position=position,
        velocity=velocity,
        angular_velocity=angular_velocity,
        piston_height=height,
        piston_velocity=jnp.asarray(0.0 if piston is None else piston.velocity, dtype),
        time=jnp.asarray(0.0, dtype),
        step=jnp.asarray(0, jnp.int32),
        contacts=contacts,
        neighbors=nbrs,
        **compensation(position, height),
    )


def compensation(position: jnp.ndarray, piston_height: jnp.ndarray) -> dict[str, jnp.ndarray | None]:
    """A state's rounding remainders at zero: compensated coordinates in float32 (an ulp
    of a coordinate is a large error there, :mod:`cdjax.compensated`), none in float64."""
    if position.dtype != jnp.float32:
        return {"position_low": None, "piston_height_low": None}
    return {"position_low": jnp.zeros_like(position), "piston_height_low": jnp.zeros_like(piston_height)}


def _checked_spheres(
    positions: Any, radius: Any, mass: Any, density: float, box: tuple[float, float], margin: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[float, float]]:
    """Validated centres (x, y wrapped into the box) [R], radii [R], masses [ρR³] and box
    [R] of a scene (:func:`make_scene`'s arguments)."""
    x = _check_positions(positions)
    n = x.shape[0]
    r = _array("radius", radius, (n,), np.float64)
    if np.any(r <= 0):
        raise InputError(f"radius must be > 0, got min {r.min()}.")
    box = check_box(box, float(r.max()), margin)
    m = density * 4.0 / 3.0 * np.pi * r**3 if mass is None else _array("mass", mass, (n,), np.float64)
    if np.any(m <= 0):
        raise InputError(f"mass must be > 0, got min {np.min(m)}.")
    x[:, :2] = np.mod(x[:, :2], np.array(box))
    return x, r, m, box


def _piston_arrays(piston: Piston | None, dtype: Any) -> dict[str, jnp.ndarray]:
    """The model's piston fields (all zero without a piston)."""
    values = (
        (0.0, 0.0, 0.0, 0.0)
        if piston is None
        else (1.0 / piston.mass, piston.load, piston.ramp_time, piston.max_speed)
    )
    names = ("piston_inv_mass", "piston_load", "piston_ramp_time", "piston_max_speed")
    return {k: jnp.asarray(v, dtype) for k, v in zip(names, values, strict=True)}
