"""The polish of a blocked state (cdjax.polish): a converged re-solve that leaves the
state where it is and measures the stress of Eq. (8)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from scenes import column

import cdjax
from cdjax import batch, polish


# slow (25 s from a fresh clone): with the long checks, which CI runs
@pytest.mark.slow
def test_polish_of_a_column_measures_the_load_and_leaves_it_in_place():
    """A column of 5 under a piston carrying F (cohesion 1 at every contact, load 1 per
    unit area of its 10R × 10R box): every contact is compressive, so σ_zz = σ⁺_zz = p
    and σ⁻ = 0 (Eq. 8, branch vectors to the walls included); a polish at K = 200 and a
    quarter of the run's dt measures that, each sphere moves by < 1e-5 R, and the
    coordination is that of a chain (2·4 pairs / 5 spheres)."""
    load, box = 1.0, (10.0, 10.0)
    model, state = cdjax.make_scene(
        column(5),
        box=box,
        piston=cdjax.Piston(height=10.0, mass=1000.0, load=load),
        law=cdjax.ContactLaw(mu=0.3, f_coh=1.0, d_coh=0.05),
        solver=cdjax.SolverOptions(dt=0.1, iterations=50, acceleration="nesterov"),
    )
    state, _ = cdjax.advance(model, state, 3000)
    models, states = batch.stack([model]), batch.stack([state])
    config = polish.PolishConfig(steps=20, iterations=200, dt=0.025)
    out, res = polish.polish(models, states, config)
    p = load / (box[0] * box[1])
    sigma = np.asarray(res.stress)[0, :, 2, 2] / p
    np.testing.assert_allclose(sigma, [1.0, 1.0, 0.0], atol=2e-3)
    assert float(res.displacement[0]) < 1e-5
    assert float(res.coordination[0]) == pytest.approx(8 / 5)
    assert float(np.asarray(polish.polish_models(models, config).solver.dt)[0]) == 0.025
    # the run's own state is not touched: the polished one is a copy at the new dt
    assert float(out.step[0]) == float(states.step[0]) + 20
    # the warm start carries the same forces at the new dt: impulses × dt_new/dt_old
    scaled = polish.rescaled_impulses(states, jnp.asarray([0.25]))
    np.testing.assert_allclose(scaled.contacts.excluded, 0.25 * np.asarray(states.contacts.excluded))
    # a chain is isostatic: its forces follow from the positions, so a polish from zero
    # impulses measures the same stress
    _, cold = polish.polish(models, states, dataclasses.replace(config, warm_start=False))
    np.testing.assert_allclose(np.asarray(cold.stress)[0, :, 2, 2] / p, [1.0, 1.0, 0.0], atol=2e-3)


def test_polish_settings_are_validated():
    with pytest.raises(cdjax.InputError, match=r"polish\.steps"):
        cdjax.params.checked(polish.PolishConfig(steps=-1), "polish")
    with pytest.raises(ValueError, match="steps must be"):
        polish.polish(None, None, polish.PolishConfig(steps=0))  # type: ignore[arg-type]
    assert jnp.asarray(polish.PolishConfig().iterations) == 200


def test_a_float32_polish_at_a_smaller_dt_is_refused_where_float32_cannot_resolve_the_piston():
    """M = 1000, F = 1: Π = M·ε/(dt²·F) = 0.012 at the run's dt = 0.1 (accepted), 0.19 at a
    polish dt of 0.025 — past float32's limit 0.05, refused with the pointer to float64."""
    model, state = cdjax.make_scene(
        column(3),
        box=(10.0, 10.0),
        piston=cdjax.Piston(height=6.0, mass=1000.0, load=1.0),
        solver=cdjax.SolverOptions(dt=0.1, dtype="float32"),
    )
    models, states = batch.stack([model]), batch.stack([state])
    with pytest.raises(cdjax.InputError, match="float64"):
        polish.polish(models, states, polish.PolishConfig(steps=1, iterations=10, dt=0.025))
