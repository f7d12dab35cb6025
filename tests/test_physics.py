"""Analytic single-contact cases: every contact law against its closed-form answer."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from scenes import INERTIA, MASS

import cdjax

MU = 0.3
F_COH = 1.0


def on_floor(
    load: float,
    *,
    force=(0.0, 0.0),
    torque=(0.0, 0.0, 0.0),
    law,
    spin=0.0,
    dtype=jnp.float64,
    dt=0.05,
    iterations=50,
):
    """One unit sphere resting on the floor, pressed down by ``load``."""
    f = np.array([[force[0], force[1], -load]])
    return cdjax.make_scene(
        [[5.0, 5.0, 1.0]],
        box=(10.0, 10.0),
        external_force=f,
        external_torque=[torque],
        angular_velocities=[[0.0, 0.0, spin]],
        law=law,
        solver=cdjax.SolverOptions(dt=dt, iterations=iterations, dtype=dtype),
    )


@pytest.mark.parametrize("dtype,tol", [(jnp.float64, 1e-9), (jnp.float32, 1e-4)])
@pytest.mark.parametrize("f_coh", [0.0, F_COH])
def test_sphere_pressed_on_floor(dtype, tol, f_coh):
    """Normal force equals the load; the overlap stays below 1e-9 R (f64) / 1e-5 R (f32)."""
    load = 3.7
    model, state = on_floor(load, law=cdjax.ContactLaw(mu=MU, f_coh=f_coh), dtype=dtype)
    state, info = cdjax.advance(model, state, 200)
    forces = cdjax.contact_forces(model, state)
    k = int(np.flatnonzero(np.asarray(forces.valid))[0])
    assert int(forces.j[k]) == 1  # the floor is body N = 1
    np.testing.assert_allclose(float(forces.normal_force[k]), load, rtol=tol)
    np.testing.assert_allclose(np.asarray(forces.force[k]), [0, 0, -load], atol=tol * load)
    overlap_tol = 1e-9 if dtype == jnp.float64 else 1e-5
    assert float(np.max(info.max_overlap)) < overlap_tol
    assert abs(float(state.position[0, 2]) - 1.0) < overlap_tol


def separating_pair(pull: float, *, d_coh: float, dt: float):
    """Two touching spheres on the x axis, each pulled outwards by ``pull``."""
    x = np.array([[10.0, 10.0, 10.0], [12.0, 10.0, 10.0]])
    f = np.array([[-pull, 0.0, 0.0], [pull, 0.0, 0.0]])
    law = cdjax.ContactLaw(mu=MU, f_coh=F_COH, d_coh=d_coh)
    return cdjax.make_scene(
        x,
        box=(20.0, 20.0),
        floor=False,
        external_force=f,
        law=law,
        solver=cdjax.SolverOptions(dt=dt, iterations=20),
    )


def pair_gap(state) -> float:
    return float(state.position[1, 0] - state.position[0, 0]) - 2.0


def test_cohesion_holds_below_f_coh():
    model, state = separating_pair(0.8 * F_COH, d_coh=0.05, dt=0.01)
    state, _ = cdjax.advance(model, state, 300)
    forces = cdjax.contact_forces(model, state)
    k = int(np.flatnonzero(np.asarray(forces.valid))[0])
    assert abs(pair_gap(state)) < 1e-10
    np.testing.assert_allclose(np.asarray(state.velocity), 0.0, atol=1e-12)
    np.testing.assert_allclose(float(forces.normal_force[k]), -0.8 * F_COH, rtol=1e-10)


def test_cohesion_breaks_above_f_coh_and_costs_f_coh_times_d_coh():
    """Above F_coh the pair separates, attracts with F_coh while the gap is below d_coh,
    then the contact breaks.  Energy balance: work of the pulls − kinetic energy = the
    cohesion work, which must equal F_coh·d_coh (tolerance 2%: the cohesion force is
    switched at step boundaries, and the pulls' work is O(dt) off the discrete one:
    both errors are about F·v·dt, here 1e-4 of the 0.05 cohesion energy)."""
    pull, d_coh, dt = 2.0, 0.05, 0.0005
    model, state = separating_pair(pull, d_coh=d_coh, dt=dt)
    opened_force = None
    broken = False
    while pair_gap(state) < 0.2:
        state, _ = cdjax.advance(model, state, 50)
        forces = cdjax.contact_forces(model, state)
        gap_now = float(np.max(np.where(forces.valid, forces.gap, -1.0)))
        in_list = bool(np.any(forces.valid))
        if in_list and 0.2 * d_coh < gap_now < 0.8 * d_coh:
            opened_force = float(forces.normal_force[np.argmax(np.asarray(forces.valid))])
        if pair_gap(state) > 1.5 * d_coh:
            # broken: no force at the contact any more, whether or not it is listed
            assert np.all(np.abs(np.asarray(forces.normal_force)) < 1e-12)
            broken = True
    assert broken
    np.testing.assert_allclose(opened_force, -F_COH, rtol=1e-12)  # open but still cohesive
    s = pair_gap(state)
    kinetic = 0.5 * MASS * float(np.sum(np.asarray(state.velocity) ** 2))
    work_cohesion = pull * s - kinetic
    np.testing.assert_allclose(work_cohesion, F_COH * d_coh, rtol=0.02)


@pytest.mark.parametrize("ratio", [0.5, 0.95, 1.1, 2.0])
def test_sliding_threshold_and_analytic_acceleration(ratio):
    """Sphere on the floor, rolling blocked (μ_t = 10), pushed at its centre by f."""
    load = 2.0
    limit = MU * (load + F_COH)
    f = ratio * limit
    law = cdjax.ContactLaw(mu=MU, mu_t=10.0, mu_n=0.0, f_coh=F_COH)
    model, state = on_floor(load, force=(f, 0.0), law=law)
    n = 100
    state, _ = cdjax.advance(model, state, n)
    vx = float(state.velocity[0, 0])
    expected = max(f - limit, 0.0) / MASS * n * float(model.solver.dt)
    np.testing.assert_allclose(vx, expected, atol=1e-9)
    np.testing.assert_allclose(np.asarray(state.angular_velocity), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(state.velocity[0, 1:]), 0.0, atol=1e-12)


@pytest.mark.parametrize("ratio", [0.5, 2.0])
@pytest.mark.parametrize("mu", [0.0, 1.0])
def test_rolling_threshold_and_angular_acceleration(ratio, mu):
    """A torque about y on a sphere on the floor.  Below μ_t λ R it stays at rest; above,
    with μ = 1 it rolls without slipping, α = (τ − μ_t λ R)/(I + m R²); with μ = 0 it
    spins in place, α = (τ − μ_t λ R)/I."""
    load, mu_t = 1.0, 0.2
    limit = mu_t * (load + F_COH) * 1.0
    tau = ratio * limit
    law = cdjax.ContactLaw(mu=mu, mu_t=mu_t, mu_n=0.0, f_coh=F_COH)
    model, state = on_floor(load, torque=(0.0, tau, 0.0), law=law)
    n = 100
    state, _ = cdjax.advance(model, state, n)
    t = n * float(model.solver.dt)
    inertia = INERTIA + (MASS if mu > 0 else 0.0)
    alpha = max(tau - limit, 0.0) / inertia
    np.testing.assert_allclose(float(state.angular_velocity[0, 1]), alpha * t, atol=1e-8)
    vx_expected = alpha * t if mu > 0 else 0.0  # rolling: v = ω R, contact point at rest
    np.testing.assert_allclose(float(state.velocity[0, 0]), vx_expected, atol=1e-8)


@pytest.mark.parametrize("ratio", [0.5, 2.0])
def test_torsion_threshold_and_angular_acceleration(ratio):
    load, mu_n = 1.0, 0.3
    limit = mu_n * (load + F_COH) * 1.0
    tau = ratio * limit
    law = cdjax.ContactLaw(mu=MU, mu_t=0.0, mu_n=mu_n, f_coh=F_COH)
    model, state = on_floor(load, torque=(0.0, 0.0, tau), law=law)
    n = 100
    state, _ = cdjax.advance(model, state, n)
    alpha = max(tau - limit, 0.0) / INERTIA
    np.testing.assert_allclose(
        float(state.angular_velocity[0, 2]), alpha * n * float(model.solver.dt), atol=1e-9
    )
    np.testing.assert_allclose(np.asarray(state.angular_velocity[0, :2]), 0.0, atol=1e-12)


def test_spin_about_normal_decays_at_analytic_rate():
    load, mu_n, spin = 1.0, 0.3, 0.5
    rate = mu_n * (load + F_COH) * 1.0 / INERTIA  # dω/dt, r_eff = R on a wall
    law = cdjax.ContactLaw(mu=MU, mu_t=0.0, mu_n=mu_n, f_coh=F_COH)
    model, state = on_floor(load, law=law, spin=spin)
    dt = float(model.solver.dt)
    for n in (10, 20):
        state, _ = cdjax.advance(model, state, 10)
        np.testing.assert_allclose(float(state.angular_velocity[0, 2]), spin - rate * n * dt, atol=1e-9)
    stop = int(np.ceil(spin / rate / dt)) + 5
    state, _ = cdjax.advance(model, state, stop - 20)
    assert abs(float(state.angular_velocity[0, 2])) < 1e-10  # stopped, does not reverse


@pytest.mark.slow
def test_wall_options_switch_off_cohesion_and_friction_at_walls_only():
    """``wall_cohesion=False``: a sphere on the floor pulled up by f < F_coh lifts off at
    a = f/m (with wall cohesion it stays).  ``wall_friction=False``: pushed sideways it
    slides at a = f/m whatever μ (sphere pairs keep their friction)."""
    law = cdjax.ContactLaw(mu=1.0, mu_t=1.0, mu_n=1.0, f_coh=F_COH, d_coh=0.05)
    n, dt = 20, 0.05
    for wall_cohesion, expected_vz in ((True, 0.0), (False, 0.5 / MASS * n * dt)):
        model, state = cdjax.make_scene(
            [[5.0, 5.0, 1.0]],
            box=(10.0, 10.0),
            external_force=[[0, 0, 0.5]],
            law=dataclasses.replace(law, wall_cohesion=wall_cohesion),
            solver=cdjax.SolverOptions(dt=dt),
        )
        state, _ = cdjax.advance(model, state, n)
        np.testing.assert_allclose(float(state.velocity[0, 2]), expected_vz, atol=1e-10)
    for wall_friction, expected_vx in ((True, 0.0), (False, 0.2 / MASS * n * dt)):
        model, state = cdjax.make_scene(
            [[5.0, 5.0, 1.0]],
            box=(10.0, 10.0),
            external_force=[[0.2, 0, -1.0]],
            law=dataclasses.replace(law, wall_friction=wall_friction),
            solver=cdjax.SolverOptions(dt=dt),
        )
        state, _ = cdjax.advance(model, state, n)
        np.testing.assert_allclose(float(state.velocity[0, 0]), expected_vx, atol=1e-10)
