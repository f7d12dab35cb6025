"""Hard cases, in float32 and float64: no NaN/inf, bounded overlap, no energy from nowhere,
the right equilibrium forces.

The heavy-piston cases use the Nesterov-accelerated Jacobi sweep: plain Jacobi at K = 50
leaves a column of 20 spheres under the paper's piston out of balance after 200 τ (contact
forces 0.85 F, still oscillating), Nesterov balances it to 1e-8 (measured).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scenes import MASS, column

import cdjax
from cdjax.deposit import ballistic_deposit
from cdjax.errors import InputError
from cdjax.measure import contact_forces
from cdjax.params import check_float32_piston

DTYPES = [jnp.float32, jnp.float64]


#: Relative force-balance tolerance per dtype where the solver converges.
BALANCE = {jnp.float32: 0.02, jnp.float64: 1e-6}


def ids(dtype) -> str:
    return jnp.dtype(dtype).name


def finite(state: cdjax.State) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(a)))) for a in (state.position, state.velocity))


def assert_no_energy_from_nowhere(model, info, h0: float, n_contacts: int) -> None:
    """E_kin(t) ≤ work of the piston load F·(h0 − h(t)) + the most cohesion can do
    (F_coh·d_coh per contact), plus round-off."""
    load = float(model.piston_load)
    work = load * np.maximum.accumulate(np.maximum(h0 - np.asarray(info.piston_height, float), 0.0))
    cohesion = float(model.law.f_coh) * float(model.law.d_coh) * n_contacts
    assert np.all(np.asarray(info.kinetic_energy, float) <= work + cohesion + 1e-6)


def run_checked(model, state, steps: int, max_overlap: float, n_contacts: int):
    """Advance, asserting finite state, bounded overlap and no energy from nowhere."""
    h0 = float(state.piston_height)
    state, info = cdjax.advance(model, state, steps)
    assert finite(state)
    assert float(np.max(info.max_overlap)) < max_overlap
    assert_no_energy_from_nowhere(model, info, h0, n_contacts)
    return state, info


def normal_forces(model, state) -> np.ndarray:
    f = contact_forces(model, state)
    return np.asarray(f.normal_force)[np.asarray(f.valid)]


def column_under_piston(n: int, piston_mass: float, dtype, iterations: int = 50):
    piston = cdjax.Piston(height=2.0 * n, mass=piston_mass, load=1.0)
    law = cdjax.ContactLaw(mu=0.3, mu_t=0.0, mu_n=0.0, f_coh=1.0, d_coh=0.05)
    return cdjax.make_scene(
        column(n),
        box=(10.0, 10.0),
        piston=piston,
        law=law,
        solver=cdjax.SolverOptions(dt=0.1, iterations=iterations, acceleration="nesterov", dtype=dtype),
    )


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES, ids=ids)
def test_column_of_20_under_the_paper_piston(dtype):
    """Both come to rest: after 300 τ every contact carries F to 1e-6 in float64 and to 1%
    in float32 (measured 0.998 F at 300 τ, 1.000 from 400 τ).  Before float32's
    coordinates were compensated (:mod:`cdjax.compensated`) the float32 column kept
    oscillating like a spring, its forces 0.90–1.18 F to 1000 τ: the piston could move
    only by whole ulps of its height.  Asserted in both: the piston's momentum balance on
    time average (its mean support over the last 250 τ is F: the momentum it can have
    gained is ≤ 2 M·max|v_p|, a 0.2% bound here) and one force along the column."""
    model, state = column_under_piston(20, 1000.0, dtype)
    state, info = run_checked(model, state, 3000, 1e-3, 21)
    fn = normal_forces(model, state)
    assert len(fn) == 21  # floor, 19 pairs, piston
    support = np.asarray(info.piston_support, float)[500:]
    np.testing.assert_allclose(np.mean(support), 1.0, rtol=2e-3)
    np.testing.assert_allclose(fn, np.mean(fn), rtol=BALANCE[dtype])  # one force along it
    np.testing.assert_allclose(fn, 1.0, rtol=1e-6 if dtype == jnp.float64 else 1e-2)


@pytest.mark.slow
def test_piston_1e5_times_heavier_than_a_sphere():
    """Measured at K = 200 after 200 τ: balance to 1.7% in float64.  float32 is refused
    for it (its resolution Π = M·ε/(dt²·F) = 5, :func:`cdjax.params.check_float32_piston`)."""
    model, state = column_under_piston(5, 1e5 * MASS, jnp.float64, iterations=200)
    state, _ = run_checked(model, state, 2000, 1e-3, 6)
    np.testing.assert_allclose(normal_forces(model, state), 1.0, rtol=0.03)


def test_float32_is_refused_for_a_piston_it_cannot_resolve():
    """Π = M·ε/(dt²·F) above 0.05 (a 10⁵-mass piston: 5) is refused with a pointer to
    float64; a 10⁵-mass piston under a 100× larger load or at 10× the dt is accepted."""
    with pytest.raises(InputError, match=r"float32 cannot resolve this piston.*float64"):
        column_under_piston(5, 1e5 * MASS, jnp.float32, iterations=200)
    check_float32_piston("float32", 1e5 * MASS, 100.0, 0.1, 1.0)
    check_float32_piston("float32", 1e5 * MASS, 1.0, 1.0, 1.0)
    check_float32_piston("float64", 1e9, 1.0, 0.01, 1.0)  # float64: no limit


def test_float32_holds_a_piston_at_its_resolution_limit():
    """At Π = 0.05 (10³ sphere masses, dt = 0.1 τ, F = 1) the compensated float32 column
    carries F to 1% after 200 τ, as float64 does; without compensated coordinates its
    forces were 4.3 F at Π = 5 (the piston moved only in whole ulps of its height)."""
    for dtype in (jnp.float32, jnp.float64):
        model, state = column_under_piston(5, 1e3 * MASS, dtype, iterations=200)
        state, info = run_checked(model, state, 2000, 1e-3, 6)
        np.testing.assert_allclose(normal_forces(model, state), 1.0, rtol=0.01)
        np.testing.assert_allclose(np.mean(np.asarray(info.piston_support)[-500:]), 1.0, rtol=0.01)


def deposit_scene(dtype, law: cdjax.ContactLaw, n: int = 60, box: float = 8.0, seed: int = 0):
    x = np.asarray(ballistic_deposit(jax.random.PRNGKey(seed), n, (box, box)), float)
    load = 0.0025 * box * box
    piston = cdjax.Piston(height=float(x[:, 2].max()) + 1.2, mass=50.0, load=load)
    return cdjax.make_scene(
        x,
        box=(box, box),
        piston=piston,
        law=law,
        solver=cdjax.SolverOptions(dt=0.1, iterations=50, acceleration="nesterov", dtype=dtype),
    )


def compacted(dtype, law, steps: int):
    model, state = deposit_scene(dtype, law)
    state, info = run_checked(model, state, steps, 1e-2, 4 * model.n_spheres)
    return model, state, info


def porosity(model, state) -> float:
    return float(cdjax.measure.porosity(model, state))


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES, ids=ids)
def test_no_cohesion_no_friction_collapses_to_a_dense_packing(dtype):
    """Collapses to E ≈ 0.37, and the piston's mean support over the last 200 τ is F: by its
    momentum balance the error is M·Δv/(F·T) — over a 50 τ window one rattle of the
    frictionless pile left 5.1% (seed 0; 0.4% over 200 τ; seeds 1–3: ≤ 1.3%)."""
    law = cdjax.ContactLaw(mu=0.0, mu_t=0.0, mu_n=0.0, f_coh=0.0, d_coh=0.05)
    model, state, info = compacted(dtype, law, 6000)
    assert porosity(model, state) < 0.5  # from a deposit at ~0.9
    support = np.asarray(info.piston_support)[-2000:]
    np.testing.assert_allclose(support.mean(), float(model.piston_load), rtol=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES, ids=ids)
def test_cohesion_without_friction_collapses(dtype):
    law = cdjax.ContactLaw(mu=0.0, mu_t=0.0, mu_n=0.0, f_coh=1.0, d_coh=0.05)
    model, state, _ = compacted(dtype, law, 3000)
    assert porosity(model, state) < 0.65  # from ~0.9; cohesion keeps it looser than without


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES, ids=ids)
def test_thresholds_far_beyond_the_physical_range(dtype):
    """μ = μ_t = μ_n = 100: everything sticks; the deposit carries the piston almost as
    deposited (porosity stays near the deposit's), stably — in float32 too, whose
    Nesterov restarts on rounding once left it at plain Jacobi's convergence (kinetic
    energy 1.6e-3 after 200 τ; now 4.0e-6, float64 3.5e-6: asserted below 1e-4)."""
    law = cdjax.ContactLaw(mu=100.0, mu_t=100.0, mu_n=100.0, f_coh=1.0, d_coh=0.05)
    model, state, info = compacted(dtype, law, 2000)
    assert porosity(model, state) > 0.8
    assert float(np.asarray(info.kinetic_energy)[-1]) < 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES, ids=ids)
def test_dense_pile_at_rest_does_not_creep(dtype):
    """A compacted frictional pile left for 10⁴ more steps: over the last 5000 the piston
    moves by < 1e-3 R and the kinetic energy stays tiny."""
    law = cdjax.ContactLaw(mu=0.3, mu_t=0.0, mu_n=0.0, f_coh=0.0, d_coh=0.05)
    model, state, _ = compacted(dtype, law, 4000)
    state, info = cdjax.advance(model, state, 10_000, chunk=2500)
    assert finite(state)
    h = np.asarray(info.piston_height, float)[-5000:]
    assert np.ptp(h) < 1e-3
    per_sphere = np.asarray(info.kinetic_energy)[-5000:] / model.n_spheres
    assert float(np.max(per_sphere)) < 1e-6  # the rest criterion's bound (measured ~4e-7)


@pytest.mark.parametrize("dtype", DTYPES, ids=ids)
def test_fast_sphere_does_not_tunnel_at_the_largest_safe_speed(dtype):
    """A sphere moving at 0.95·margin/dt (the fastest a contact is still caught within
    one step) hits a resting one head on: no tunnelling, no overlap, momentum kept, and
    contact dynamics' perfectly inelastic normal impact (both move at v/2)."""
    margin, dt = 0.1, 0.1
    v = 0.95 * margin / dt
    x = np.array([[5.0, 5.0, 5.0], [7.0 + 3.3 * v * dt, 5.0, 5.0]])
    model, state = cdjax.make_scene(
        x,
        box=(20.0, 20.0),
        floor=False,
        velocities=np.array([[0.0, 0, 0], [-v, 0, 0]]),
        law=cdjax.ContactLaw(mu=0.3, f_coh=0.0),
        solver=cdjax.SolverOptions(dt=dt, margin=margin, iterations=50, dtype=dtype),
    )
    state, info = cdjax.advance(model, state, 20)
    assert float(np.max(info.max_displacement)) < margin
    vx = np.asarray(state.velocity)[:, 0]
    np.testing.assert_allclose(vx, [-v / 2, -v / 2], rtol=1e-5)
    assert float(np.max(info.max_overlap)) < 1e-5
    assert np.asarray(state.position)[1, 0] > np.asarray(state.position)[0, 0]  # not passed through


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES, ids=ids)
def test_pile_across_the_periodic_boundaries_equals_one_inside(dtype):
    """A pyramid of three spheres under the piston whose contacts cross the x and y
    boundaries gives the same contact forces as the same pyramid inside the box."""
    results = []
    pyramid = np.array([[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 0.0, 1.0 + np.sqrt(3.0)]])
    for xy in ((5.0, 5.0), (0.0, 9.9)):  # inside; across x (the two feet) and y (all three)
        x = pyramid + np.array([xy[0], xy[1], 0.0])
        x[:, :2] %= 10.0
        piston = cdjax.Piston(height=float(x[:, 2].max()) + 1.0, mass=1000.0, load=1.0)
        model, state = cdjax.make_scene(
            x,
            box=(10.0, 10.0),
            piston=piston,
            law=cdjax.ContactLaw(mu=0.3, mu_t=0.1, mu_n=0.1, f_coh=1.0, d_coh=0.05),
            solver=cdjax.SolverOptions(dt=0.1, iterations=50, acceleration="nesterov", dtype=dtype),
        )
        state, _ = cdjax.advance(model, state, 300)
        assert finite(state)
        results.append(np.sort(normal_forces(model, state)))
    # float64 agrees to 1e-9.  The frictional pyramid is statically indeterminate (the
    # floor contacts' share of the load is not unique), so float32's different rounding
    # at x ≈ 0 and x ≈ 5 selects slightly different force sets: 0.5% of the load measured.
    tol = 2e-2 if dtype == jnp.float32 else 1e-9
    np.testing.assert_allclose(results[1], results[0], atol=tol)
