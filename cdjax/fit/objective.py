"""The fit's objective: the seeds' deposits and the compiled simulation that maps the free
values to per-seed porosity and σ⁺_zz and, with tangents, their derivatives."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from cdjax import batch, buffers, derivatives, sweep
from cdjax.compaction import build, check_consistency, deposit
from cdjax.errors import InputError
from cdjax.fit.settings import FitConfig, FitSettings
from cdjax.model import Model, State
from cdjax.params import Rows


class Scenes(NamedTuple):
    """The scenes a fit's objective runs: stacked models and their initial states, load
    point-major (scene k·S + s: load point k, deposit s of S)."""

    models: Model
    states: State


#: The grid values of each load point of a fit (:attr:`cdjax.fit.Targets.points`).
Points = tuple[Mapping[str, float], ...]


def build_batch(config: FitConfig, points: Points = ({},)) -> Scenes:
    """The scenes of the fit's seeds at each load point: models with every row and the
    laws of temperature ``fit.smoothing``, and their deposits (one per seed, the same at
    every load point: common random numbers) with buffers for the whole horizon.
    ``points``: the grid values of each load point (:func:`cdjax.sweep.scene_config`;
    ``({},)``: the config's own load)."""
    deposits = {}
    models, states = [], []
    for values in points:
        for k in range(config.fit.seeds):
            seed = config.scene.seed + k
            c = sweep.scene_config(config, values, seed)
            check_consistency(c)
            if seed not in deposits:
                deposits[seed] = deposit(c)
            m, s = build(c, deposits[seed], rows=Rows())
            models.append(derivatives.smoothed(m, config.fit.smoothing))
            states.append(s)
    states = buffers.sized_for_compaction(models, states, config.fit.neighbor_factor)
    return Scenes(batch.stack(models), batch.stack(states))


def evaluator(
    config: FitConfig,
    groups: tuple[tuple[str, ...], ...],
    derivative: bool = True,
    mesh: Mesh | None = None,
    layout: batch.Layout | None = None,
) -> Callable[[np.ndarray, Scenes], tuple[np.ndarray, ...]]:
    """(values (G,), :class:`Scenes`) → per-scene porosity and σ⁺_zz (P·S,: load point-
    major), and (``derivative``) their Jacobians (P·S, G).

    Compiled once per buffer size; the models are arguments, so scenes may differ in any
    array parameter (their loads, say).  The scenes are split over the devices of ``mesh``
    and run in ``layout`` (:func:`cdjax.batch.map_scenes`; defaults: every device — one
    XLA CPU device per core — and the backend's layout).  Without ``derivative`` the run
    carries no tangents: the objective alone, at the cost of one plain simulation per
    scene (the derivative-free baselines use it).
    """
    names = tuple(n for g in groups for n in g)
    column = np.array([k for k, g in enumerate(groups) for _ in g])
    n_steps = round(config.fit.horizon / config.solver.dt)
    tie = np.eye(len(groups))[column]  # (names, G): names ← groups
    if derivative:  # (one tangent per free value, not per name: μ̃ of μ_t = μ_n costs one)
        g = derivatives.jacobian_function(names, n_steps, "forward", tie=tie)

        def one(values: jax.Array, m: Model, s: State) -> tuple[jax.Array, ...]:
            out, d, overflow = g(m, values, s)
            return out.porosity, out.sigma_zz_plus, d.porosity, d.sigma_zz_plus, overflow

    else:
        f = derivatives.outcome_function(names, n_steps)

        def one(values: jax.Array, m: Model, s: State) -> tuple[jax.Array, ...]:
            out, overflow = f(m, jnp.asarray(tie, values.dtype) @ values, s)
            return out.porosity, out.sigma_zz_plus, overflow

    mesh = batch.scene_mesh() if mesh is None else mesh
    layout = batch.default_layout(mesh) if layout is None else batch.Layout(layout)
    run = jax.jit(batch.map_scenes(one, mesh, layout, n_shared=1))

    def evaluate(values: np.ndarray, scenes: Scenes) -> tuple[np.ndarray, ...]:
        dtype = scenes.models.solver.dt.dtype
        *outs, overflow = batch.map_padded(run, (jnp.asarray(values, dtype),), tuple(scenes), mesh)
        if bool(np.any(np.asarray(overflow))):
            raise InputError(
                "a buffer overflowed in a fit run: raise fit.neighbor_factor (now "
                f"{config.fit.neighbor_factor}) in the config."
            )
        return tuple(np.asarray(a, np.float64) for a in outs)

    return evaluate


def prepared(
    config: FitConfig, groups: tuple[tuple[str, ...], ...], derivative: bool = True, points: Points = ({},)
) -> tuple[Callable[[np.ndarray, Scenes], tuple[np.ndarray, ...]], Scenes]:
    """The compiled :func:`evaluator` and the scenes of a fit at load ``points``, shared by
    fits whose simulations are the same (they differ only in targets or optimizer
    settings)."""
    f = config.fit
    simulation = dataclasses.replace(
        config,
        fit=FitSettings(
            seeds=f.seeds, horizon=f.horizon, smoothing=f.smoothing, neighbor_factor=f.neighbor_factor
        ),
    )
    key = tuple(tuple(sorted(p.items())) for p in points)
    return _evaluator(simulation, groups, derivative), _scenes(simulation, key)


@functools.lru_cache(maxsize=4)
def _evaluator(config: FitConfig, groups: tuple[tuple[str, ...], ...], derivative: bool) -> Callable:
    return evaluator(config, groups, derivative)


@functools.lru_cache(maxsize=2)
def _scenes(config: FitConfig, points: tuple[tuple[tuple[str, float], ...], ...]) -> Scenes:
    # (the evaluators with and without tangents of one fit run the same scenes)
    return build_batch(config, tuple(dict(p) for p in points))
