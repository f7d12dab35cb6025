"""The fit's objective: the seeds' deposits and the compiled simulation that maps the free
values to per-seed porosity and σ⁺_zz and, with tangents, their derivatives."""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from cdjax import batch, buffers, derivatives
from cdjax.compaction import build, deposit
from cdjax.errors import InputError
from cdjax.fit.settings import FitConfig, FitSettings
from cdjax.model import Model, State
from cdjax.params import Rows


def build_batch(config: FitConfig) -> tuple[Model, State]:
    """The model (smoothed, every row) and the stacked deposits of the fit's seeds."""
    models, states = [], []
    for k in range(config.fit.seeds):
        scene = dataclasses.replace(config.scene, seed=config.scene.seed + k)
        c = dataclasses.replace(config, scene=scene)
        m, s = build(c, deposit(c), rows=Rows())
        models.append(m)
        states.append(s)
    states = buffers.sized_for_compaction(models, states, config.fit.neighbor_factor)
    return derivatives.smoothed(models[0], config.fit.smoothing), batch.stack(states)


def evaluator(
    config: FitConfig,
    model: Model,
    groups: tuple[tuple[str, ...], ...],
    derivative: bool = True,
    mesh: Mesh | None = None,
) -> Callable[[np.ndarray, State], tuple[np.ndarray, ...]]:
    """values (G,) → per-seed porosity and σ⁺_zz (S,), and (``derivative``) their
    Jacobians (S, G).

    Compiled once.  The seeds are split over the devices of ``mesh`` (default
    :func:`cdjax.batch.scene_mesh`: every device, one XLA CPU device per core) and run
    one after another on each (``lax.map``).
    Without ``derivative`` the run carries no tangents: the objective alone, at the cost
    of one plain simulation per seed (the derivative-free baselines use it).
    """
    names = tuple(n for g in groups for n in g)
    column = np.array([k for k, g in enumerate(groups) for _ in g])
    n_steps = round(config.fit.horizon / config.solver.dt)
    tie = np.eye(len(groups))[column]  # (P, G): names ← groups
    if derivative:  # (one tangent per free value, not per name: μ̃ of μ_t = μ_n costs one)
        g = derivatives.jacobian_function(model, names, n_steps, config.piston.pressure, "forward", tie=tie)

        def one(values: jax.Array, s: State) -> tuple[jax.Array, ...]:
            out, d, overflow = g(values, s)
            return out.porosity, out.sigma_zz_plus, d.porosity, d.sigma_zz_plus, overflow

    else:
        f = derivatives.outcome_function(model, names, n_steps, config.piston.pressure)

        def one(values: jax.Array, s: State) -> tuple[jax.Array, ...]:
            out, overflow = f(jnp.asarray(tie, values.dtype) @ values, s)
            return out.porosity, out.sigma_zz_plus, overflow

    mesh = batch.scene_mesh() if mesh is None else mesh
    spec = PartitionSpec(batch.AXIS)

    @jax.jit
    def run(values: jax.Array, states: State) -> tuple[jax.Array, ...]:
        def shard(v: jax.Array, s: State) -> tuple[jax.Array, ...]:
            return jax.lax.map(lambda x: one(v, x), s)

        mapped = jax.shard_map(
            shard, mesh=mesh, in_specs=(PartitionSpec(), spec), out_specs=spec, check_vma=False
        )
        return mapped(values, states)

    def evaluate(values: np.ndarray, states: State) -> tuple[np.ndarray, ...]:
        n = batch.batch_size(states)
        padded = batch.pad(states, mesh.size * math.ceil(n / mesh.size))
        *outs, overflow = run(jnp.asarray(values, model.solver.dt.dtype), padded)
        if bool(np.any(np.asarray(overflow)[:n])):
            raise InputError(
                "a buffer overflowed in a fit run: raise fit.neighbor_factor (now "
                f"{config.fit.neighbor_factor}) in the config."
            )
        return tuple(np.asarray(a, np.float64)[:n] for a in outs)

    return evaluate


def prepared(
    config: FitConfig, groups: tuple[tuple[str, ...], ...], derivative: bool = True
) -> tuple[Callable, State]:
    """The compiled :func:`evaluator` and the deposits of a fit, shared by fits whose
    simulations are the same (they differ only in targets or optimizer settings)."""
    f = config.fit
    simulation = dataclasses.replace(
        config,
        fit=FitSettings(
            seeds=f.seeds, horizon=f.horizon, smoothing=f.smoothing, neighbor_factor=f.neighbor_factor
        ),
    )
    return _prepared(simulation, groups, derivative)


@functools.lru_cache(maxsize=4)
def _prepared(
    config: FitConfig, groups: tuple[tuple[str, ...], ...], derivative: bool
) -> tuple[Callable, State]:
    model, states = build_batch(config)
    return evaluator(config, model, groups, derivative), states


__all__ = ["build_batch", "evaluator", "prepared"]
