"""A converged solve of a blocked state's contact forces.

A compaction runs at the speed defaults (K = 20 Jacobi iterations, dt = 0.2 τ), whose
last-step residual is ~1e-3 R/τ.  A blocked state no longer moves, so its forces can be
solved again at any cost: the *polish* continues the blocked state for a few steps with
many iterations (and optionally another time step) and measures σ, σ⁺, σ⁻ of Eq. (8)
(mean over its steps) and the contact statistics of its last step.  Its warm start is the
blocked state's impulses rescaled to the polish's dt (the same forces), or zero.  The
state it returns is only for measuring: the run's result (positions, porosity) is the
blocked state's.

What it does not do (experiments/results/stress): remove the dt-dependence of σ⁺/σ⁻.  A
blocked cohesive packing is hyperstatic; its forces are not fixed by its positions, and a
converged solve keeps the self-stress it starts from (warm polishes of the default's
blocked states move σ⁺ by ≤ 3%, its bias against a dt = 0.05 τ run stays −18%; from zero
impulses the same positions carry 30% less).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from cdjax import batch
from cdjax._pytree import pytree_dataclass, replace
from cdjax.measure import contact_statistics
from cdjax.model import Model, State
from cdjax.params import AT_LEAST_ONE, NON_NEGATIVE, Param, Precision, check_float32_piston

Array = jnp.ndarray


@dataclasses.dataclass(frozen=True)
class PolishConfig:
    """How a blocked state's forces are solved again (module docstring)."""

    steps: int = Param(
        0, "-", "steps of the polish at the blocked state (0: no polish)", kind=int, interval=NON_NEGATIVE
    ).field()
    iterations: int = Param(
        200, "-", "Jacobi iterations K of each polish step", kind=int, interval=AT_LEAST_ONE
    ).field()
    dt: float = Param(0.0, "τ", "time step of the polish (0: the run's)", interval=NON_NEGATIVE).field()
    warm_start: bool = Param(
        True,
        "-",
        "start from the blocked state's contact impulses, rescaled to the polish's dt (False: from zero)",
        kind=bool,
    ).field()


@pytree_dataclass
class Polished:
    """What a polish measured, per scene of a stacked batch (leading axis B).

    Attributes:
      stress: (B, 3, 3, 3) mean σ, σ⁺, σ⁻ over the polish steps, in F_coh/R².
      coordination: (B,) of the last polish step (force-carrying sphere pairs per sphere).
      residual: (B,) the solver's largest velocity residual in the last step, in R/τ.
      displacement: (B,) largest distance a sphere moved over the polish, in R (a blocked
        state stays put: this checks it).
    """

    stress: Array
    coordination: Array
    residual: Array
    displacement: Array


def polish_models(models: Model, config: PolishConfig) -> Model:
    """The (stacked) models with the polish's iterations and time step."""
    solver = models.solver
    dt = solver.dt if config.dt == 0 else jnp.full_like(solver.dt, config.dt)
    return replace(models, solver=replace(solver, iterations=int(config.iterations), dt=dt))


def _check_float32(models: Model) -> None:
    """A smaller polish dt must not take a float32 scene past the piston float32 resolves
    (:func:`cdjax.params.check_float32_piston`, as at :func:`cdjax.make_scene`)."""
    dt = np.asarray(models.solver.dt)
    if dt.dtype != np.float32:
        return
    dt, inv_mass, load = np.broadcast_arrays(
        dt.astype(float), np.asarray(models.piston_inv_mass, float), np.asarray(models.piston_load, float)
    )
    r_max = float(np.max(np.asarray(models.radius)))
    for step_dt, inv_m, f in zip(dt.ravel(), inv_mass.ravel(), load.ravel(), strict=True):
        if inv_m > 0:
            check_float32_piston(Precision.FLOAT32, 1.0 / inv_m, f, step_dt, r_max)


def rescaled_impulses(states: State, ratio: Array) -> State:
    """The (stacked) states with their last step's contact impulses multiplied by
    ``ratio`` (B,) — the same forces at another time step: a warm start left at the old
    dt would start the polish from forces off by dt_old/dt_new, and in a hyperstatic
    packing the iteration settles near where it starts."""
    c = states.contacts
    impulses = ("excluded", "cohesion", "sliding", "torsion", "rolling")

    def scaled(a: Array) -> Array:
        return a * ratio.reshape((-1,) + (1,) * (a.ndim - 1)).astype(a.dtype)

    return replace(
        states,
        contacts=replace(c, **{k: scaled(getattr(c, k)) for k in impulses if getattr(c, k) is not None}),
    )


def polish(
    models: Model, states: State, config: PolishConfig, **advance_options: object
) -> tuple[State, Polished]:
    """Polish the stacked blocked ``states`` (``config.steps`` ≥ 1 steps; options of
    :func:`cdjax.batch.advance`, e.g. ``mesh``); returns the polished states and what
    was measured."""
    if config.steps < 1:
        raise ValueError("polish: config.steps must be ≥ 1 (0 means no polish: do not call it)")
    models_p = polish_models(models, config)
    _check_float32(models_p)
    ratio = models_p.solver.dt / models.solver.dt if config.warm_start else jnp.zeros_like(models.solver.dt)
    states = rescaled_impulses(states, ratio)
    size = batch.batch_size(states)
    start = np.asarray(states.position)
    out, infos = batch.advance(
        models_p, states, np.full(size, config.steps), chunk=config.steps, **advance_options
    )
    stats = jax.vmap(contact_statistics)(models_p, out)
    moved = np.asarray(out.position) - start
    box = np.asarray(models.box, float)
    moved[..., :2] -= box * np.round(moved[..., :2] / box)
    return out, Polished(
        stress=jnp.stack([jnp.mean(i.stress, axis=0) for i in infos]),
        coordination=stats.coordination,
        residual=jnp.stack([i.residual.max[-1] for i in infos]),
        displacement=jnp.asarray(np.max(np.linalg.norm(moved, axis=-1), axis=-1)),
    )


__all__ = ["PolishConfig", "Polished", "polish", "polish_models", "rescaled_impulses"]
