"""The Jacobi solver against the independent Gauss–Seidel reference, and balance laws."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from gs_compare import jacobi_errors, reference_of
from scenes import INERTIA, MASS, column, random_tree

import cdjax
from cdjax.model import with_solver
from cdjax.params import Acceleration

LAW = cdjax.ContactLaw(mu=0.3, mu_t=0.2, mu_n=0.1, f_coh=1.0, d_coh=0.05)


def perturbed_scene(x: np.ndarray, seed: int, force_bias: np.ndarray | float = 0.0, **kw):
    """A scene at ``x`` with small random velocities, spins, forces and torques."""
    rng = np.random.default_rng(seed)
    n = len(x)
    return cdjax.make_scene(
        x,
        law=LAW,
        solver=cdjax.SolverOptions(dt=0.1),
        velocities=0.05 * rng.normal(size=(n, 3)),
        angular_velocities=0.05 * rng.normal(size=(n, 3)),
        external_force=0.3 * rng.normal(size=(n, 3)) + force_bias,
        external_torque=0.1 * rng.normal(size=(n, 3)),
        **kw,
    )


def column_scene():
    piston = cdjax.Piston(height=10.0, mass=1000.0, load=2.0)
    return perturbed_scene(column(5), 1, box=(10.0, 10.0), piston=piston)


def heavy_chain_scene():
    x = np.array([[8.0, 10.0, 10.0], [10.0, 10.0, 10.0], [12.0, 10.0, 10.0]])
    mass = np.array([MASS, 1000.0 * MASS, MASS])
    squeeze = np.array([[1.0, 0, 0], [0, 0, 0], [-1.0, 0, 0]])
    return perturbed_scene(x, 2, squeeze, box=(20.0, 20.0), floor=False, mass=mass)


def tree_scene():
    x = random_tree(20, seed=3, centre=(15.0, 15.0, 15.0))
    return perturbed_scene(x, 3, box=(30.0, 30.0), floor=False)


# Tolerance reached at the largest K, relative to the largest contact force.  The
# column under the heavy piston (240 sphere masses) converges slowest: the piston must be
# stopped by the floor through light spheres, and a diagonal (Jacobi or Gauss–Seidel)
# update changes its velocity by only ~m/M of what is needed per iteration, so the
# contraction is ~1 − c·m/M per iteration (measured: error 0.16 at K = 10³, 0.086 at
# K = 4·10³).  The heavy sphere *inside* a free chain converges fast.
CASES = {
    "column5_piston": (column_scene, (10, 100, 1000, 10_000, 100_000), 1e-6),
    "chain3_heavy": (heavy_chain_scene, (10, 100, 1000, 4000), 1e-6),
    "tree20_cohesive": (tree_scene, (10, 100, 1000, 4000), 1e-6),
}


# 60-120 s each on 2 cores: with the long checks (-m slow); the Nesterov test below
# compares the same scenes with the reference in the default run
@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_jacobi_converges_to_gauss_seidel_reference(case):
    build, ks, tol = CASES[case]
    model, state = build()
    ref = reference_of(model, state)
    assert ref["converged"]
    assert len(ref["i"]) >= 2
    errors = jacobi_errors(model, state, ref, ks)
    print(case, dict(zip(ks, errors, strict=True)))
    assert np.all(np.diff(errors) <= 1e-12 + 1e-3 * errors[:-1])  # error decreases with K
    assert errors[-1] < tol


def free_cluster(n: int, seed: int, law: cdjax.ContactLaw, iterations: int = 50, **kw):
    rng = np.random.default_rng(seed)
    x = random_tree(n, seed=seed, centre=(20.0, 20.0, 20.0))
    # spheres move towards the cluster centre: collisions, sliding, rolling, twisting
    v = 0.1 * (x.mean(0) - x) / 4.0 + 0.05 * rng.normal(size=x.shape)
    return cdjax.make_scene(
        x,
        box=(40.0, 40.0),
        floor=False,
        law=law,
        solver=cdjax.SolverOptions(dt=0.05, iterations=iterations),
        velocities=v,
        angular_velocities=0.2 * rng.normal(size=x.shape),
        **kw,
    )


def test_momentum_and_angular_momentum_conserved():
    """Sphere–sphere contacts only: Newton's third law, with the lever arms to the common
    contact point, conserves both momenta to round-off, at any K."""
    model, state = free_cluster(12, 4, LAW, iterations=20)
    p0, l0 = cdjax.momentum(model, state), cdjax.angular_momentum(model, state)
    state, info = cdjax.advance(model, state, 100)
    assert int(np.max(info.n_contacts)) >= 11
    np.testing.assert_allclose(np.asarray(cdjax.momentum(model, state)), np.asarray(p0), atol=1e-12)
    np.testing.assert_allclose(np.asarray(cdjax.angular_momentum(model, state)), np.asarray(l0), atol=1e-10)


def test_contacts_never_create_energy():
    """No external work and no cohesion: the kinetic energy never increases (relative
    tolerance 1e-9 per step, at K = 200 where the solver is converged)."""
    law = dataclasses.replace(LAW, f_coh=0.0)
    model, state = free_cluster(12, 5, law, iterations=200)
    energies = [float(cdjax.kinetic_energy(model, state))]
    for _ in range(10):
        state, _ = cdjax.advance(model, state, 10)
        energies.append(float(cdjax.kinetic_energy(model, state)))
    e = np.array(energies)
    assert np.all(np.diff(e) <= 1e-9 * e[0])
    assert e[-1] < 0.99 * e[0]  # and contacts did dissipate


def test_energy_per_step_never_increases():
    law = dataclasses.replace(LAW, f_coh=0.0)
    model, state = free_cluster(12, 6, law, iterations=200)
    e0 = float(cdjax.kinetic_energy(model, state))
    prev = e0
    for _ in range(40):
        state, _ = cdjax.advance(model, state, 1)
        e = float(cdjax.kinetic_energy(model, state))
        assert e <= prev + 1e-9 * e0
        prev = e


@pytest.mark.slow
def test_reduced_model_equals_full_model_with_zero_coefficients():
    """Leaving out the rolling, torsion and cohesion rows (decided statically from zero
    coefficients) gives the same trajectory as building them with zero coefficients."""
    law = cdjax.ContactLaw(mu=0.3, mu_t=0.0, mu_n=0.0, f_coh=0.0, d_coh=0.05)
    reduced, state_r = free_cluster(10, 7, law, iterations=30)
    full, state_f = free_cluster(10, 7, law, iterations=30, rows=cdjax.Rows())
    assert reduced.rows == cdjax.Rows(sliding=True, rolling=False, torsion=False, cohesion=False)
    assert state_r.contacts.rolling is None and state_f.contacts.rolling is not None
    state_r, _ = cdjax.advance(reduced, state_r, 60)
    state_f, _ = cdjax.advance(full, state_f, 60)
    for name in ("position", "velocity", "angular_velocity"):
        np.testing.assert_allclose(
            np.asarray(getattr(state_r, name)), np.asarray(getattr(state_f, name)), atol=1e-13, rtol=0
        )
    fr, ff = cdjax.contact_forces(reduced, state_r), cdjax.contact_forces(full, state_f)
    np.testing.assert_allclose(np.asarray(fr.force), np.asarray(ff.force), atol=1e-13)
    assert np.all(np.asarray(ff.rolling) == 0) and np.all(np.asarray(ff.torsion) == 0)


def test_unused_inertia_constant():
    assert INERTIA == pytest.approx(0.4 * MASS)


def fcc_cluster(mass_splitting: bool = True):
    """A sphere with its 12 FCC neighbours (36 contacts), pushed together."""
    import itertools

    s = np.sqrt(2.0)
    shell = []
    for a, b in [(0, 1), (0, 2), (1, 2)]:
        for sa, sb in itertools.product([-1, 1], [-1, 1]):
            v = np.zeros(3)
            v[a], v[b] = sa * s, sb * s
            shell.append(v)
    shell = np.array(shell)
    x = np.vstack([[0.0, 0.0, 0.0], shell]) + 10.0
    f = np.vstack([[0.0, 0.0, 0.0], -0.25 * shell])
    return cdjax.make_scene(
        x,
        box=(20.0, 20.0),
        floor=False,
        law=LAW,
        external_force=f,
        solver=cdjax.SolverOptions(dt=0.1, iterations=50, mass_splitting=mass_splitting),
    )


@pytest.mark.slow
def test_mass_splitting_stabilises_a_body_with_many_contacts():
    """Evidence for the stabilisation: with mass splitting the 12-contact cluster is solved
    to round-off at K = 50 (median residual over 100 steps < 1e-12, overlap < 1e-8); plain
    Jacobi, same K, leaves a median residual above 1e-3 R/τ (measured 0.022) and overlaps above
    1e-3 R (measured 0.019)."""
    results = {}
    for split in (True, False):
        model, state = fcc_cluster(mass_splitting=split)
        state, info = cdjax.advance(model, state, 100)
        assert int(info.n_contacts[-1]) == 36
        # median over the run: robust to where an unconverged iteration happens to stop
        results[split] = (float(np.median(np.asarray(info.residual.max))), float(np.max(info.max_overlap)))
    assert results[True][0] < 1e-12 and results[True][1] < 1e-8
    assert results[False][0] > 1e-3 and results[False][1] > 1e-3


def heavy_column(piston_mass: float, load: float = 2.0):
    piston = cdjax.Piston(height=10.05, mass=piston_mass, load=load)
    law = cdjax.ContactLaw(mu=0.3, mu_t=0.0, mu_n=0.0, f_coh=1.0, d_coh=0.05)
    return cdjax.make_scene(
        column(5), box=(10.0, 10.0), piston=piston, law=law, solver=cdjax.SolverOptions(dt=0.1, iterations=50)
    )


@pytest.mark.slow
def test_paper_piston_on_column_comes_to_rest_and_balances():
    """The paper's piston (1000 ρR³, 240 sphere masses) dropped onto a column of 5 spheres
    under load 2, K = 50: no NaN, overlap < 5e-3 R, the piston comes to rest
    (|v| < 1e-6) and every contact carries the load (1e-5)."""
    model, state = heavy_column(1000.0)
    state, info = cdjax.advance(model, state, 3000)
    assert np.all(np.isfinite(np.asarray(state.position)))
    assert float(np.max(info.max_overlap)) < 5e-3
    assert abs(float(state.piston_velocity)) < 1e-6
    f = cdjax.contact_forces(model, state)
    np.testing.assert_allclose(np.asarray(f.normal_force)[np.asarray(f.valid)], 2.0, rtol=1e-5)


def test_piston_1000_sphere_masses_is_stable():
    """A piston of 1000 sphere masses: with K = 50 the column acts as a stiff spring
    (finite iterations make rigid bodies elastic, Unger et al. 2002), but the bounce is
    damped: overlap < 5e-3 R, shrinking, and no energy gain."""
    model, state = heavy_column(1000.0 * MASS)
    state, info = cdjax.advance(model, state, 3000)
    overlap = np.asarray(info.max_overlap)
    assert np.all(np.isfinite(np.asarray(state.position)))
    assert overlap.max() < 5e-3
    assert overlap[2000:].max() < 0.5 * overlap[:1000].max()
    assert abs(float(state.piston_height) - 10.0) < 0.05


# Nesterov momentum on the Jacobi sweep (with restarts) converges to the same fixed point
# and needs far fewer iterations where plain Jacobi is slow (measured, error relative to
# the largest force: column K = 10³: 3e-8 against 0.16 plain; tree K = 100: 1e-10
# against 3e-3 plain; the heavy chain, where plain Jacobi is already fast, 3e-14 at
# K = 100 against 1e-16).
NESTEROV = {
    "column5_piston": (column_scene, (1000,), 1e-6),
    "chain3_heavy": (heavy_chain_scene, (100,), 1e-10),
    "tree20_cohesive": (tree_scene, (100,), 1e-8),
}


@pytest.mark.parametrize(
    "case", [c if c == "chain3_heavy" else pytest.param(c, marks=pytest.mark.slow) for c in NESTEROV]
)
def test_nesterov_jacobi_converges_to_the_reference_in_fewer_iterations(case):
    build, ks, tol = NESTEROV[case]
    model, state = build()
    ref = reference_of(model, state)
    fast = jacobi_errors(with_solver(model, acceleration=Acceleration.NESTEROV), state, ref, ks)
    assert fast[-1] < tol
    if case != "chain3_heavy":
        plain = jacobi_errors(model, state, ref, ks)
        assert fast[-1] < 1e-3 * plain[-1]


def test_with_solver_keeps_the_models_dtype():
    """A Python float for a float32 model's dt (64-bit JAX on, as here) stays float32: the
    step runs in float32 instead of failing with a carry-dtype mismatch in the solver."""
    model, state = cdjax.make_scene(
        column(2), box=(10.0, 10.0), solver=cdjax.SolverOptions(dtype="float32", iterations=10)
    )
    fast = with_solver(model, dt=0.05, iterations=20)
    assert fast.solver.dt.dtype == jnp.float32 and float(fast.solver.dt) == pytest.approx(0.05)
    new, _ = cdjax.advance(fast, state, 2)
    assert new.position.dtype == jnp.float32 and float(new.time) == pytest.approx(0.1)
