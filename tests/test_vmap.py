"""The time step is a pure function of pytrees: jit- and vmap-compatible."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scenes import random_tree

import cdjax


def scene(mu_t: float, mu_n: float, n: int = 8, tree_seed: int = 11):
    """A cohesive random tree of ``n`` spheres on the floor under a piston, all rows built."""
    x = random_tree(n, seed=tree_seed, centre=(10.0, 10.0, 1.0 + 6.0))
    x[:, 2] -= x[:, 2].min() - 1.0  # lowest sphere on the floor
    law = cdjax.ContactLaw(mu=0.3, mu_t=mu_t, mu_n=mu_n, f_coh=1.0, d_coh=0.05)
    piston = cdjax.Piston(height=float(x[:, 2].max()) + 1.05, mass=1000.0, load=2.0)
    return cdjax.make_scene(
        x,
        box=(20.0, 20.0),
        piston=piston,
        law=law,
        solver=cdjax.SolverOptions(dt=0.1, iterations=30),
        rows=cdjax.Rows(),
    )


@pytest.mark.slow
def test_vmap_over_contact_parameters_equals_separate_runs():
    """A batch of scenes differing in (μ_t, μ_n), advanced by ``vmap(step)`` inside one
    ``lax.scan``, equals the scenes advanced one by one (to round-off)."""
    params = [(0.0, 0.0), (0.3, 0.1), (1.0, 1.0)]
    scenes = [scene(*p) for p in params]
    models = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[m for m, _ in scenes])
    states = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[s for _, s in scenes])

    @jax.jit
    def run(models, states):
        def body(s, _):
            s, info = jax.vmap(cdjax.step)(models, s)
            return s, info.overflow

        return jax.lax.scan(body, states, None, length=40)

    batched, overflow = run(models, states)
    assert not bool(jnp.any(overflow))
    for k, (m, s) in enumerate(scenes):
        single, _ = cdjax.advance(m, s, 40)
        np.testing.assert_allclose(np.asarray(batched.position[k]), np.asarray(single.position), atol=1e-12)
        np.testing.assert_allclose(
            np.asarray(batched.piston_height[k]), float(single.piston_height), atol=1e-12
        )
    # and the parameters matter: the batch members differ
    assert float(jnp.max(jnp.abs(batched.angular_velocity[0] - batched.angular_velocity[2]))) > 1e-6
