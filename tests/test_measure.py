"""Porosity (Eq. 5), stress (Eq. 8) with wall contacts and periodic branch vectors."""

from __future__ import annotations

import numpy as np
import pytest
from scenes import INERTIA, MASS, column

import cdjax
from cdjax.measure import contact_statistics, porosity, stress


def loaded_column(k: int, load: float = 1.5, box=(10.0, 10.0), x=5.0):
    law = cdjax.ContactLaw(mu=0.3, f_coh=1.0, d_coh=0.05)
    piston = cdjax.Piston(height=2.0 * k, mass=1000.0, load=load)
    model, state = cdjax.make_scene(column(k, x=x), box=box, piston=piston, law=law, dt=0.1, iterations=100)
    state, _ = cdjax.advance(model, state, 1500)
    return model, state


@pytest.mark.parametrize("k", [1, 3, 6])
def test_column_stress_equals_pressure(k):
    """σ_zz = F/(Lx Ly) exactly in a blocked column, because the floor and piston contacts
    are counted with the branch vector to the contact point (else it would be (k−1)/k)."""
    load = 1.5
    model, state = loaded_column(k, load)
    p = load / 100.0
    s = stress(model, state)
    # 1e-5: the heavy piston on a 6-column is still converging after 1500 steps
    np.testing.assert_allclose(float(s.total[2, 2]), p, rtol=1e-5)
    np.testing.assert_allclose(float(s.plus[2, 2]), p, rtol=1e-5)
    assert float(s.minus[2, 2]) == 0.0
    off = np.asarray(s.total).copy()
    off[2, 2] = 0.0
    assert np.max(np.abs(off)) < 1e-9 * p
    h = float(state.piston_height)
    assert abs(h - 2.0 * k) < 1e-3 * k  # overlaps stay small
    np.testing.assert_allclose(float(porosity(model, state)), 1 - k * 4 / 3 * np.pi / (100 * h), rtol=1e-12)


def test_column_across_the_periodic_boundary_and_tension():
    """A tilted, cohesive pair across the x boundary gives the stress of the same pair
    inside the box (branch vectors use the minimum image); a pair held together by
    cohesion against a pull is tensile (σ⁻ < 0, σ⁺ = 0)."""

    def pair(x0: float):
        x = np.array([[x0, 5.0, 5.0], [x0 + 1.6, 5.0, 6.2]])
        d = (x[1] - x[0]) / 2.0
        f = np.vstack([-0.4 * d, 0.4 * d])  # pull apart along the line of centres
        law = cdjax.ContactLaw(mu=0.3, f_coh=1.0, d_coh=0.05)
        model, state = cdjax.make_scene(
            x, box=(10.0, 10.0), floor=False, law=law, external_force=f, dt=0.1, iterations=50
        )
        state, _ = cdjax.advance(model, state, 20)
        return model, state

    m_in, s_in = pair(4.0)
    m_pb, s_pb = pair(9.2)  # the second sphere sits at x = 0.8 after wrapping
    assert float(s_pb.position[1, 0]) < 1.0
    a, b = stress(m_in, s_in, volume=1000.0), stress(m_pb, s_pb, volume=1000.0)
    assert np.all(np.isfinite(np.asarray(a.total)))
    np.testing.assert_allclose(np.asarray(b.total), np.asarray(a.total), atol=1e-12)
    assert float(a.minus[2, 2]) < 0 and float(a.minus[0, 0]) < 0
    assert np.all(np.asarray(a.plus) == 0)
    f = cdjax.contact_forces(m_in, s_in)
    np.testing.assert_allclose(float(f.normal_force[0]), -0.4, rtol=1e-9)
    # σ = −(1/V) F_on_i ⊗ l, F_on_i = 0.4 n (pulled towards j), l = 2 n: σ_zz = −0.8 n_z²/V
    np.testing.assert_allclose(float(a.total[2, 2]), -0.8 * 0.6**2 / 1000.0, rtol=1e-9)


def test_contact_statistics_of_a_sliding_sphere():
    law = cdjax.ContactLaw(mu=0.3, mu_t=10.0, mu_n=0.0, f_coh=1.0, d_coh=0.05)
    model, state = cdjax.make_scene(
        [[5.0, 5.0, 1.0]], box=(10.0, 10.0), external_force=[[2.0, 0.0, -1.0]], law=law, dt=0.1
    )
    state, _ = cdjax.advance(model, state, 10)
    st = contact_statistics(model, state)
    assert int(st.n_floor) == 1 and int(st.n_closed) == 1
    assert float(st.sliding) == 1.0 and float(st.rolling) == 0.0


def test_contact_motion_energy_of_a_pair_and_a_free_sphere():
    """½ m_ij (u_n² + |u_t|²) + ½ I_ij |ω_t|² per contact, no twist, plus free spheres'
    ½ m v²: a pair touching along x (sphere 0 approaching at a, rolling at b about y,
    twisting at c about x) and a free sphere moving at d."""
    a, b, c, d = 0.3, 0.2, 5.0, 0.1
    model, state = cdjax.make_scene(
        [[4.0, 5.0, 5.0], [6.0, 5.0, 5.0], [5.0, 5.0, 9.0]],
        box=(10.0, 10.0),
        velocities=[[a, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, d]],
        angular_velocities=[[c, b, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
        law=cdjax.ContactLaw(mu=0.3, mu_t=0.1, mu_n=0.1),
    )
    problem = cdjax.timestep.prepare(model, state).problem
    assert int(np.sum(np.asarray(problem.valid))) == 1
    energy = float(cdjax.timestep.contact_motion_energy(model, problem, problem.velocity6))
    expected = 0.5 * (MASS / 2) * (a**2 + b**2) + 0.5 * (INERTIA / 2) * b**2 + 0.5 * MASS * d**2
    np.testing.assert_allclose(energy, expected, rtol=1e-12)


def test_arm_carried_by_a_free_twist_has_no_contact_motion():
    """The μ_n = 0 mode of experiments/results/fig5 ("a dissipation-free mode"): a sphere
    pressed on the floor spins about the floor's normal, and a second one, stuck to it by
    cohesion and friction, is carried round.  Nothing resists the twist, so the pair keeps
    turning: its translational energy stays (≈ m ω² R², the rest criterion on it never
    holds), while the relative motion at the contacts other than twist is nil."""
    w = 0.05
    s = np.sqrt(2.0)
    model, state = cdjax.make_scene(
        [[5.0, 5.0, 1.0], [5.0 + s, 5.0, 1.0 + s]],
        box=(10.0, 10.0),
        velocities=[[0.0, 0.0, 0.0], [0.0, w * s, 0.0]],
        angular_velocities=[[0.0, 0.0, w], [0.0, 0.0, w]],
        external_force=[[0.0, 0.0, -1.0], [0.0, 0.0, 0.0]],
        law=cdjax.ContactLaw(mu=1.0, mu_t=1.0, mu_n=0.0, f_coh=1.0),
        dt=0.05,
    )
    _, info = cdjax.advance(model, state, 2000)  # 100 τ, 0.8 turns
    translational = np.asarray(info.translational_energy)
    relative = np.asarray(info.contact_energy)
    assert np.all(np.asarray(info.n_contacts) == 2)
    np.testing.assert_allclose(translational, MASS * w**2, rtol=0.05)
    bound = cdjax.compaction.RestConfig().kinetic_energy  # per sphere
    assert np.min(translational) / 2 > 1000 * bound
    assert np.max(relative[10:]) / 2 < 0.01 * bound  # (K = 50: ~2e-9 measured)
