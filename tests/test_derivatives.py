"""Derivatives through the simulation (cdjax.derivatives): analytic cases, finite
differences, forward = reverse mode, no NaN at the laws' kinks, clear errors."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scenes import MASS, column

from cdjax import ContactLaw, InputError, Rows, SolverOptions, buffers, compaction, derivatives, make_scene
from cdjax import config as cfgmod
from cdjax._pytree import replace
from cdjax.model import empty_contact_set
from cdjax.scene import Piston

DT = 0.1


def _sphere_on_floor(velocity: list[float], spin: list[float], law: ContactLaw):
    return make_scene(
        [[3.0, 3.0, 1.0]],
        box=(10.0, 10.0),
        velocities=[velocity],
        angular_velocities=[spin],
        law=law,
        rows=Rows(),
        solver=SolverOptions(dt=DT, iterations=50),
    )


def _final(model, state, names, n_steps, read):
    """values ↦ read(final state) and its forward- and reverse-mode Jacobians.

    The value and the forward Jacobian come from one compiled program (the value is the
    primal of the forward pass): one compilation fewer per call than jitting them apart."""

    def f(values):
        final, _, _ = derivatives.rollout(derivatives.with_parameters(model, names, values), state, n_steps)
        out = read(final)
        return out, out

    forward = jax.jit(jax.jacfwd(f, has_aux=True))
    return (
        lambda values: forward(values)[1],
        lambda values: forward(values)[0],
        jax.jit(lambda values: jax.jacrev(f, has_aux=True)(values)[0]),
    )


@pytest.mark.slow
def test_sliding_sphere_derivative_matches_discrete_analytic_solution() -> None:
    """A sphere sliding on the cohesive floor decelerates at μ F_coh/m until it rolls
    (v = 5/7 v0): past that kink, x(T) and dx/dμ are sums over the sliding steps."""
    v0, mu, n = 0.5, 0.3, 100
    model, state = _sphere_on_floor([v0, 0.0, 0.0], [0.0, 0.0, 0.0], ContactLaw(mu=mu, mu_t=0.0, mu_n=0.0))
    f, jf, jr = _final(model, state, ["mu"], n, lambda s: s.position[0, 0])
    a = mu / MASS  # |F_t| = μ Λ/dt = μ F_coh: the excluded force balances the cohesion
    v, w, k = v0, 0.0, 0
    while v - a * DT > w + 2.5 * a * DT:  # ω R grows at (5/2) a
        v, w, k = v - a * DT, w + 2.5 * a * DT, k + 1
    assert 5 < k < n - 5  # the kink is inside the run
    x = 3.0 + DT * (sum(v0 - j * a * DT for j in range(1, k + 1)) + (n - k) * 5.0 / 7.0 * v0)
    dx = -(1.0 / MASS) * DT * DT * k * (k + 1) / 2.0
    values = jnp.array([mu])
    assert float(f(values)) == pytest.approx(x, rel=1e-12)
    assert float(jf(values)[0]) == pytest.approx(dx, rel=1e-9)
    assert float(jr(values)[0]) == pytest.approx(dx, rel=1e-9)


@pytest.mark.slow
def test_rolling_sphere_derivative_matches_analytic_deceleration() -> None:
    """A sphere rolling without slip against rolling friction μ_t: v(T) = v0 − μ_t F_coh
    T/(1.4 m), so dv/dμ_t = −T/(1.4 m) (solid sphere, I = 0.4 m R²)."""
    v0, mu_t, n = 0.3, 0.02, 400
    model, state = _sphere_on_floor([v0, 0.0, 0.0], [0.0, v0, 0.0], ContactLaw(mu=0.3, mu_t=mu_t, mu_n=0.0))
    f, jf, jr = _final(model, state, ["mu_t"], n, lambda s: s.velocity[0, 0])
    values = jnp.array([mu_t])
    t = n * DT
    assert float(f(values)) == pytest.approx(v0 - mu_t * t / (1.4 * MASS), rel=1e-3)
    assert float(jf(values)[0]) == pytest.approx(-t / (1.4 * MASS), rel=1e-3)
    assert float(jr(values)[0]) == pytest.approx(float(jf(values)[0]), rel=1e-10)
    h = 1e-6
    fd = (float(f(values + h)) - float(f(values - h))) / (2 * h)
    assert float(jf(values)[0]) == pytest.approx(fd, rel=1e-6)


def _separating_pair(speed: float):
    x = np.array([[3.0, 3.0, 5.0], [5.0, 3.0, 5.0]])
    return make_scene(
        x,
        box=(12.0, 12.0),
        floor=False,
        velocities=[[-speed, 0.0, 0.0], [speed, 0.0, 0.0]],
        law=ContactLaw(mu=0.3, mu_t=0.1, mu_n=0.1, f_coh=1.0, d_coh=0.05),
        rows=Rows(),
        solver=SolverOptions(dt=DT),
    )


@pytest.mark.slow
def test_cohesive_pair_separation_derivatives_match_finite_differences() -> None:
    """Two spheres flying apart through the cohesion range: the final distance is smooth
    in F_coh (exact law); in d_coh only with the smoothed switch (the exact step has a
    zero pathwise derivative, which is why smoothing exists)."""
    model, state = _separating_pair(0.2)
    names = ["f_coh", "d_coh"]
    read = lambda s: s.position[1, 0] - s.position[0, 0]  # noqa: E731
    values = jnp.array([1.0, 0.05])
    for smoothing, check_d_coh in ((0.0, False), (0.2, True)):
        m = derivatives.smoothed(model, smoothing)
        f, jf, jr = _final(m, state, names, 60, read)
        dist = float(f(values))
        assert 2.3 < dist < 2.0 + 60 * DT * 0.4  # escaped, slowed down by the cohesion
        jac_f = np.asarray(jf(values))
        if smoothing:
            np.testing.assert_allclose(np.asarray(jr(values)), jac_f, rtol=1e-10, atol=1e-14)
        h = 1e-7
        fd = (float(f(values.at[0].add(h))) - float(f(values.at[0].add(-h)))) / (2 * h)
        assert jac_f[0] < 0 and jac_f[0] == pytest.approx(fd, rel=1e-5)
        if check_d_coh:
            fd = (float(f(values.at[1].add(h))) - float(f(values.at[1].add(-h)))) / (2 * h)
            assert jac_f[1] < 0 and jac_f[1] == pytest.approx(fd, rel=1e-5)
        else:
            assert jac_f[1] == 0.0


@pytest.mark.slow  # ~35 s each: kept out of the default run (CI time), run with -m slow
def test_no_nan_in_derivatives_at_kinks() -> None:
    """A column at rest on the floor (zero relative velocities, λ on the normal law's
    kink for the top sphere's free surface) with μ_t = μ_n = 0 exactly (zero
    thresholds): every parameter's derivative is finite in both modes."""
    model, state = make_scene(
        column(3),
        box=(10.0, 10.0),
        law=ContactLaw(mu=0.3, mu_t=0.0, mu_n=0.0, f_coh=1.0, d_coh=0.05),
        rows=Rows(),
        piston=Piston(height=6.0, mass=10.0, load=0.5),
        solver=SolverOptions(dt=DT),
    )
    values = jnp.array([0.3, 0.0, 0.0, 1.0, 0.05])
    for smoothing, modes in ((0.0, ("forward", "reverse")), (0.1, ("reverse",))):
        m = derivatives.smoothed(model, smoothing)
        for mode in modes:
            fn = derivatives.jacobian_function(derivatives.PARAMETERS, 20, mode)
            out, d, overflow = jax.jit(fn)(m, values, state)
            leaves = jax.tree_util.tree_leaves((out, d))
            assert not bool(overflow)
            assert all(np.all(np.isfinite(np.asarray(a))) for a in leaves), d


def _config(seed: int = 0) -> compaction.CompactionConfig:
    """A deposit of 40 spheres in 6R × 6R (the paper's load per piston mass), K = 20."""
    config, _ = cfgmod.load(
        compaction.CompactionConfig,
        "configs/paper.toml",
        [
            "scene.n_particles=40",
            "scene.box=[6.0, 6.0]",
            "solver.iterations=20",
            "solver.dt=0.1",
            "piston.mass=57.6",
            f"scene.seed={seed}",
        ],
    )
    return config


def _small_deposit(seed: int = 0):
    config = _config(seed)
    model, state = compaction.build(config, rows=Rows())
    return config, model, buffers.sized_for_compaction([model], [state])[0]


@pytest.mark.slow
def test_forward_and_reverse_mode_agree_with_finite_differences_on_a_deposit() -> None:
    _, model, state = _small_deposit()
    model = derivatives.smoothed(model, 0.1)
    params = {"mu": 0.3, "mu_t": 0.3, "mu_n": 0.3, "f_coh": 1.0, "d_coh": 0.05}
    n_steps = 100
    out, d = derivatives.derivatives(model, state, params, n_steps, mode="forward")
    out_r, d_r = derivatives.derivatives(model, state, params, n_steps, mode="reverse", checkpoint_every=10)
    assert float(out_r.porosity) == float(out.porosity)
    f = jax.jit(functools.partial(derivatives.outcome_function(list(params), n_steps), model))
    values = jnp.asarray(list(params.values()))
    for k, name in enumerate(params):
        assert float(d_r[name].porosity) == pytest.approx(float(d[name].porosity), rel=1e-8, abs=1e-14)
        h = 1e-6 * float(values[k])
        up, down = f(values.at[k].add(h), state)[0], f(values.at[k].add(-h), state)[0]
        fd = (float(up.porosity) - float(down.porosity)) / (2 * h)
        assert float(d[name].porosity) == pytest.approx(fd, rel=1e-4, abs=1e-9), name
        fd_s = (float(up.sigma_zz_plus) - float(down.sigma_zz_plus)) / (2 * h)
        assert float(d[name].sigma_zz_plus) == pytest.approx(fd_s, rel=1e-3, abs=1e-6), name


@pytest.mark.slow  # ~35 s each: kept out of the default run (CI time), run with -m slow
def test_batched_derivatives_equal_single_runs() -> None:
    from cdjax import batch

    built = [compaction.build(_config(seed), rows=Rows()) for seed in (0, 1)]
    model = built[0][0]
    states = buffers.sized_for_compaction([m for m, _ in built], [s for _, s in built])
    params = {"mu_t": 0.2}
    # batched, and at every horizon (25, 50 steps) in one run
    out, d = derivatives.derivatives(model, batch.stack(states), params, 50, every=25)
    assert out.porosity.shape == (2, 2)
    assert float(out.porosity[0, 1]) != float(out.porosity[1, 1])  # two different deposits
    for k, s in enumerate(states):
        for h, n_steps in enumerate((25, 50)):
            o, dk = derivatives.derivatives(model, s, params, n_steps)
            assert float(out.porosity[k, h]) == pytest.approx(float(o.porosity), rel=1e-12)
            got, want = float(d["mu_t"].porosity[k, h]), float(dk["mu_t"].porosity)
            assert got == pytest.approx(want, rel=1e-9, abs=1e-15)


@pytest.mark.slow
def test_overflow_and_bad_parameters_raise_clear_errors() -> None:
    _, model, state = _small_deposit()
    with pytest.raises(InputError, match="distinct names"):
        derivatives.derivatives(model, state, {"mu_x": 0.1}, 10)
    with pytest.raises(InputError, match="rows"):
        m0, s0 = make_scene([[3.0, 3.0, 1.0]], box=(10.0, 10.0), law=ContactLaw(mu_t=0.0))
        derivatives.derivatives(m0, s0, {"mu_t": 0.1}, 10)
    with pytest.raises(InputError, match="smoothing"):
        derivatives.smoothed(model, -1.0)
    tiny = replace(state, contacts=empty_contact_set(8, model.rows, state.position.dtype, model.n_spheres))
    with pytest.raises(InputError, match="overflowed"):
        derivatives.derivatives(model, tiny, {"mu_t": 0.1}, 5)


@pytest.mark.slow
def test_tied_values_take_one_tangent_and_the_chain_rule() -> None:
    """μ_t = μ_n = μ̃ (tie = a column of ones): dE/dμ̃ = ∂E/∂μ_t + ∂E/∂μ_n, from one tangent."""
    _, model, state = _small_deposit()
    n_steps = 60
    both = jax.jit(derivatives.jacobian_function(["mu_t", "mu_n"], n_steps))
    tied = jax.jit(derivatives.jacobian_function(["mu_t", "mu_n"], n_steps, tie=np.ones((2, 1))))
    out, d, _ = both(model, jnp.array([0.3, 0.3]), state)
    out_t, d_t, _ = tied(model, jnp.array([0.3]), state)
    assert float(out_t.porosity) == pytest.approx(float(out.porosity), abs=1e-12)
    assert d_t.porosity.shape == (1,) and d_t.sigma_zz_plus.shape == (1,)
    assert float(d_t.porosity[0]) == pytest.approx(float(np.sum(d.porosity)), rel=1e-8, abs=1e-12)
    assert float(d_t.sigma_zz_plus[0]) == pytest.approx(float(np.sum(d.sigma_zz_plus)), rel=1e-8, abs=1e-10)
    assert abs(float(np.sum(d.sigma_zz_plus))) > 1e-3  # the torques act on the stresses by then
