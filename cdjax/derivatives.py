"""Derivatives of a compaction's outcome with respect to the contact parameters.

The outcome of a compaction (:class:`Outcome`: porosity, Eq. 5, and σ_zz, σ⁺_zz, σ⁻_zz,
Eq. 8, in units of the piston pressure p) is differentiated through the whole
simulation with JAX.  The blocked-state stop of :func:`cdjax.compaction.run` is a
host-side decision and not differentiable; here the run has a **fixed horizon** of
``n_steps`` steps, to be chosen long enough for the packing to block (check it with the
forward run: :func:`cdjax.compaction.run` reports when it blocked).

Two modes, both with bounded memory:

* ``"forward"`` (:func:`jax.jacfwd`): one tangent per free parameter carried along the
  run; memory of (1 + P) states whatever the horizon, cost about (1 + P)·forward.
  The cheaper mode here, where P ≤ 5 parameters and the state is large.
* ``"reverse"`` (:func:`jax.jacrev`) with checkpointing: the run is ``lax.scan`` over
  segments of ``checkpoint_every`` steps, each segment and each step inside it under
  :func:`jax.checkpoint`; the backward pass stores one state per segment and per step
  of one segment (memory ∝ n_steps/c + c states, minimal at c ≈ √n_steps) and
  recomputes the rest (about 3 forward runs in all).

Buffers (neighbour list, contact slots) must be large enough for the whole run, since
nothing can be re-allocated inside a differentiated program:
:func:`cdjax.buffers.sized_for_compaction` makes room, and a run that overflowed reports
it (``overflow``) — its derivative is invalid and :func:`derivatives` raises, naming
the fix.

Pathwise derivatives of a long, non-smooth, chaotic compaction are noisy and grow with
the horizon (``experiments/gradient_quality.py`` measures how); a model with
``smoothing`` > 0 (:func:`smoothed`, :mod:`cdjax.laws`) has smooth friction laws and
cohesion switch, whose bias is measured by the same study.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from cdjax import batch
from cdjax._pytree import pytree_dataclass, replace
from cdjax.errors import InputError
from cdjax.measure import porosity, stress
from cdjax.model import Model, State, with_solver
from cdjax.params import LAW_PARAMETERS, SMOOTHING, law_parameter
from cdjax.timestep import step

Array = jnp.ndarray

#: Contact parameters the outcome can be differentiated by (fields of ContactLaw).
PARAMETERS = LAW_PARAMETERS
#: Derivative modes of :func:`derivatives`.
MODES = ("forward", "reverse")


@pytree_dataclass
class Outcome:
    """What a compaction produces (each a scalar, or batched).

    Attributes:
      porosity: E of Eq. (5), V = Lx·Ly·(piston height) [-].
      sigma_zz, sigma_zz_plus, sigma_zz_minus: σ_zz of Eq. (8) and its compressive and
        tensile parts, of the last step, in units of the piston pressure p [-].
    """

    porosity: Array
    sigma_zz: Array
    sigma_zz_plus: Array
    sigma_zz_minus: Array


def piston_pressure(model: Model) -> Array:
    """The pressure p = F/(Lx·Ly) of the model's piston load, in F_coh/R²."""
    return model.piston_load / (model.box[0] * model.box[1])


def outcome(model: Model, state: State) -> Outcome:
    """The :class:`Outcome` of ``state``, stresses in units of the model's own piston
    pressure (:func:`piston_pressure`: each scene of a batch of loads its own).
    Differentiable."""
    if not model.piston:
        raise InputError(
            "the outcome's stresses are in units of the piston pressure: the scene needs a piston."
        )
    pressure = piston_pressure(model)
    s = stress(model, state)
    return Outcome(
        porosity=porosity(model, state),
        sigma_zz=s.total[2, 2] / pressure,
        sigma_zz_plus=s.plus[2, 2] / pressure,
        sigma_zz_minus=s.minus[2, 2] / pressure,
    )


def check_names(names: Sequence[str]) -> tuple[str, ...]:
    """``names`` as a tuple, or :class:`InputError` if one is not a contact parameter."""
    names = tuple(names)
    bad = [n for n in names if n not in PARAMETERS]
    if bad or not names or len(set(names)) != len(names):
        raise InputError(
            f"parameters {list(names)}: give one or more distinct names from {list(PARAMETERS)}."
        )
    return names


def with_parameters(model: Model, names: Sequence[str], values: Array) -> Model:
    """``model`` with the law parameters ``names`` set to ``values`` (P,) (traceable).

    The rows of a free parameter must exist in the model (a friction coefficient that
    was zero when the scene was built has no rows: build it with ``rows=Rows()``).
    """
    names = check_names(names)
    missing = [n for n in names if not model.rows.has_row_of(n)]
    if missing:
        raise InputError(
            f"the model has no {[law_parameter(n).row for n in missing]} rows, so {missing} cannot "
            "vary: build "
            "the scene with rows=cdjax.Rows() (compaction.build(config, rows=Rows()))."
        )
    law = replace(model.law, **{n: values[k].astype(model.solver.dt.dtype) for k, n in enumerate(names)})
    return replace(model, law=law)


def smoothed(model: Model, smoothing: float) -> Model:
    """``model`` with the smoothed laws of temperature ``smoothing`` in [0, 1/2] (0: exact)."""
    return with_solver(model, smoothing=SMOOTHING.check("smoothing", smoothing))


def rollout(
    model: Model,
    state: State,
    n_steps: int,
    checkpoint_every: int | None = None,
    measure: Callable[[State], object] | None = None,
    every: int | None = None,
) -> tuple[State, Array, object]:
    """``n_steps`` time steps in one ``lax.scan`` (pure, differentiable).

    Returns the final state, whether any step overflowed a buffer (then the result is
    invalid) and ``measure(state)`` after every ``every`` steps (stacked; ``None``
    without ``measure``).  ``checkpoint_every`` = c: segments of c steps, each and each
    step in it under :func:`jax.checkpoint` (reverse mode); ``every`` and c must divide
    ``n_steps`` and, if both are given, be equal.
    """
    if checkpoint_every is not None and every is not None and checkpoint_every != every:
        raise InputError(f"checkpoint_every ({checkpoint_every}) and every ({every}) must be equal.")
    segment = checkpoint_every or every or n_steps
    if n_steps % segment:
        raise InputError(f"n_steps ({n_steps}) must be a multiple of the segment length {segment}.")
    checkpoint = checkpoint_every is not None

    def one(s: State, _: None) -> tuple[State, Array]:
        new, info = step(model, s)
        return new, info.overflow

    inner = jax.checkpoint(one) if checkpoint else one

    def run_segment(s: State, _: None) -> tuple[State, tuple[object, Array]]:
        new, overflow = jax.lax.scan(inner, s, None, length=segment)
        return new, (None if measure is None else measure(new), jnp.any(overflow))

    if checkpoint:
        run_segment = jax.checkpoint(run_segment)
    final, (series, overflow) = jax.lax.scan(run_segment, state, None, length=n_steps // segment)
    return final, jnp.any(overflow), series


def outcome_function(
    names: Sequence[str],
    n_steps: int,
    checkpoint_every: int | None = None,
    every: int | None = None,
) -> Callable[[Model, Array, State], tuple[Outcome, Array]]:
    """f(model, values (P,), initial state) → (outcome after ``n_steps``, overflow flag);
    ``values`` replace the model's law parameters ``names``.

    The model is an argument (as MJX's ``step(m, d)``), not a constant of the compiled
    program: one compilation serves every scene of the same structure, and a batch maps
    over models as over states.  With ``every``: the outcome after every ``every`` steps
    instead (fields of shape (n_steps/every,)): one run gives the derivative at every
    horizon.
    """
    names = check_names(names)

    def f(model: Model, values: Array, state: State) -> tuple[Outcome, Array]:
        m = with_parameters(model, names, values)

        def measure(s: State) -> Outcome:
            return outcome(m, s)

        segment = every or checkpoint_every or n_steps
        _, overflow, series = rollout(m, state, n_steps, checkpoint_every, measure, segment)
        return (series if every else jax.tree_util.tree_map(lambda a: a[-1], series)), overflow

    return f


def jacobian_function(
    names: Sequence[str],
    n_steps: int,
    mode: str = "forward",
    checkpoint_every: int | None = None,
    every: int | None = None,
    tie: np.ndarray | None = None,
) -> Callable[[Model, Array, State], tuple[Outcome, Outcome, Array]]:
    """f(model, values, state) → (outcome, its Jacobian by ``values`` (fields (..., P)),
    overflow); jittable (see :func:`outcome_function`).

    ``tie`` (P, G): the function takes G values, the names' values being ``tie @ values``
    (e.g. μ_t = μ_n = μ̃: a column of ones), and the Jacobian is by those G values — one
    tangent per value in forward mode, not one per name.

    ``mode``: ``"forward"`` or ``"reverse"`` (module docstring); reverse mode
    checkpoints every ``checkpoint_every`` steps (default ≈ √n_steps, a divisor).
    ``every``: outcomes and derivatives at every ``every`` steps (see
    :func:`outcome_function`; forward mode only).
    """
    if mode not in MODES:
        raise InputError(f"mode must be one of {MODES}, got {mode!r}.")
    if mode == "reverse":
        if every is not None:
            raise InputError("derivatives at every horizon (every=...) need mode='forward'.")
        if checkpoint_every is None:
            checkpoint_every = _divisor_near_sqrt(n_steps)
    else:
        checkpoint_every = None
    f = outcome_function(names, n_steps, checkpoint_every, every)

    matrix = None if tie is None else jnp.asarray(tie)

    def with_aux(values: Array, model: Model, state: State) -> tuple[Outcome, tuple[Outcome, Array]]:
        out, overflow = f(model, values if matrix is None else matrix.astype(values.dtype) @ values, state)
        return out, (out, overflow)

    jac = jax.jacfwd if mode == "forward" else jax.jacrev

    def g(model: Model, values: Array, state: State) -> tuple[Outcome, Outcome, Array]:
        d, (out, overflow) = jac(with_aux, has_aux=True)(values, model, state)
        return out, d, overflow

    return g


def _divisor_near_sqrt(n: int) -> int:
    best = 1
    for c in range(1, math.isqrt(n) + 1):
        if n % c == 0:
            best = c
    return best


def derivatives(
    model: Model,
    state: State,
    parameters: Mapping[str, float],
    n_steps: int,
    mode: str = "forward",
    checkpoint_every: int | None = None,
    every: int | None = None,
    *,
    mesh: Mesh | None = None,
    layout: batch.Layout | None = None,
) -> tuple[Outcome, dict[str, Outcome]]:
    """The outcome after ``n_steps`` and its derivative with respect to ``parameters``.

    Args:
      model, state: the scene (rows for every free parameter, buffers from
        :func:`cdjax.buffers.sized_for_compaction`); ``state`` may be a batch (leading
        axis) of deposits of this model, run over the devices of ``mesh`` in ``layout``
        (:func:`cdjax.batch.map_scenes`; defaults: every device, the backend's layout).
      parameters: name → value at which to differentiate (names from
        :data:`PARAMETERS`).
      n_steps: the horizon, in steps of ``model.solver.dt``.
      mode: ``"forward"`` or ``"reverse"``.
      checkpoint_every: reverse mode's segment length (default ≈ √n_steps).
      every: also the outcome and derivatives after every ``every`` steps (forward
        mode): each field gets a trailing axis of n_steps/every horizons.

    Returns:
      ``(outcome, {name: d outcome / d name})`` (batched like ``state``); stresses in
      units of the piston pressure p.

    Raises:
      InputError: if a buffer overflowed during the run (the derivative would be of
        another simulation); enlarge them with :func:`cdjax.buffers.sized_for_compaction`.
    """
    names = check_names(list(parameters))
    values = jnp.asarray([parameters[n] for n in names], model.solver.dt.dtype)
    if state.position.ndim == 3:
        mesh = batch.scene_mesh() if mesh is None else mesh
        layout = batch.default_layout(mesh) if layout is None else batch.Layout(layout)
        f = _compiled(names, n_steps, mode, checkpoint_every, every, mesh, layout)
        out, d, overflow = batch.map_padded(f, (model, values), (state,), mesh)
    else:
        out, d, overflow = _compiled(names, n_steps, mode, checkpoint_every, every)(model, values, state)
    if bool(np.any(np.asarray(overflow))):
        raise InputError(
            "a neighbour-list or contact buffer overflowed during the differentiated run; "
            "give the state larger buffers: "
            "cdjax.buffers.sized_for_compaction([model], [state], neighbor_factor=...)"
        )
    per_name = {n: jax.tree_util.tree_map(lambda a, k=k: a[..., k], d) for k, n in enumerate(names)}
    return out, per_name


@functools.lru_cache(maxsize=16)
def _compiled(
    names: tuple[str, ...],
    n_steps: int,
    mode: str,
    checkpoint_every: int | None,
    every: int | None,
    mesh: Mesh | None = None,
    layout: batch.Layout | None = None,
) -> Callable[..., tuple[Outcome, Outcome, Array]]:
    """The jitted :func:`jacobian_function` (mapped over the scenes on ``mesh`` when
    given), one per set of options, so that repeated calls compile once."""
    g = jacobian_function(names, n_steps, mode, checkpoint_every, every)
    return jax.jit(g if mesh is None else batch.map_scenes(g, mesh, layout, 2))


__all__ = [
    "MODES",
    "PARAMETERS",
    "Outcome",
    "check_names",
    "derivatives",
    "jacobian_function",
    "outcome",
    "outcome_function",
    "piston_pressure",
    "rollout",
    "smoothed",
    "with_parameters",
]
