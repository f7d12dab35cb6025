"""Porosity (Eq. 5), stress (Eq. 8) with wall contacts and periodic branch vectors."""

from __future__ import annotations

import numpy as np
import pytest
from scenes import TWIST_ARM_DT, TWIST_ARM_LAW, column, twist_arm

import cdjax
from cdjax.measure import contact_statistics, porosity, stress


def loaded_column(k: int, load: float = 1.5, box=(10.0, 10.0), x=5.0):
    law = cdjax.ContactLaw(mu=0.3, f_coh=1.0, d_coh=0.05)
    piston = cdjax.Piston(height=2.0 * k, mass=1000.0, load=load)
    model, state = cdjax.make_scene(
        column(k, x=x), box=box, piston=piston, law=law, solver=cdjax.SolverOptions(dt=0.1, iterations=100)
    )
    state, _ = cdjax.advance(model, state, 1500)
    return model, state


@pytest.mark.parametrize(
    "k", [1, pytest.param(3, marks=pytest.mark.slow), pytest.param(6, marks=pytest.mark.slow)]
)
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
            x,
            box=(10.0, 10.0),
            floor=False,
            law=law,
            external_force=f,
            solver=cdjax.SolverOptions(dt=0.1, iterations=50),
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
        [[5.0, 5.0, 1.0]],
        box=(10.0, 10.0),
        external_force=[[2.0, 0.0, -1.0]],
        law=law,
        solver=cdjax.SolverOptions(dt=0.1),
    )
    state, _ = cdjax.advance(model, state, 10)
    st = contact_statistics(model, state)
    assert int(st.n_floor) == 1 and int(st.n_closed) == 1
    assert float(st.sliding) == 1.0 and float(st.rolling) == 0.0


def test_travel_rate_of_a_pair():
    """The rates of ContactSet.travel, in the frame n = +x from sphere 0 to sphere 1:
    sphere 0 approaches at a, rolls at b about y and twists at c about x.  Contact point
    velocity u = −v_0 − (ω_0 × n)·R = (−a, 0, b): normal −a, sliding (0, 0, b); relative
    rotation ω_1 − ω_0 = (−c, −b, 0): rolling r_eff·(0, −b, 0), twist −r_eff·c (r_eff = R/2)."""
    a, b, c = 0.3, 0.2, 5.0
    model, state = cdjax.make_scene(
        [[4.0, 5.0, 5.0], [6.0, 5.0, 5.0]],
        box=(10.0, 10.0),
        velocities=[[a, 0.0, 0.0], [0.0, 0.0, 0.0]],
        angular_velocities=[[c, b, 0.0], [0.0, 0.0, 0.0]],
        law=cdjax.ContactLaw(mu=0.3, mu_t=0.1, mu_n=0.1),
    )
    problem = cdjax.timestep.prepare(model, state).problem
    valid = np.asarray(problem.valid) > 0
    assert int(np.sum(valid)) == 1
    rate = np.asarray(cdjax.timestep.travel_rate(problem.frame, problem.velocity6))[valid][0]
    expected = [-a, 0.0, 0.0, b, 0.0, -0.5 * b, 0.0, -0.5 * c]
    np.testing.assert_allclose(rate, expected, atol=1e-12)


def test_arm_carried_by_a_free_twist_travels_only_in_twist():
    """The μ_n = 0 mode of experiments/results/fig5 ("a dissipation-free mode"): a sphere
    pressed on the floor spins about the floor's normal, and a second one, stuck to it by
    cohesion and friction, is carried round.  Nothing resists the twist, so the pair keeps
    turning (the second sphere's centre moves on a circle): the floor contact's twist
    travel grows as R·ω·t, while every other mode of both contacts stays at rest — what
    the blocked-state criterion (cdjax.rest) sees of it."""
    w = 0.05
    model, state = cdjax.make_scene(
        **twist_arm(w), law=cdjax.ContactLaw(**TWIST_ARM_LAW), solver=cdjax.SolverOptions(dt=TWIST_ARM_DT)
    )
    state, info = cdjax.advance(model, state, 2000)  # 100 τ, 0.8 turns
    assert np.all(np.asarray(info.n_contacts) == 2)
    c = state.contacts
    travel = np.asarray(c.travel)[np.asarray(c.valid)]
    keys = np.asarray(c.key)[np.asarray(c.valid)]
    floor = keys % (model.n_spheres + 2) == model.n_spheres
    np.testing.assert_allclose(travel[floor, 7], w * 100.0, rtol=0.02)  # r_eff = R at a wall
    # the rest: below the criterion's 1e-2 R per 100 τ (K = 50 leaves 6e-3 R of squeeze
    # on the pair contact and 4e-3 R of relative twist, measured)
    bound = cdjax.rest.RestConfig().contact_drift * 100.0
    assert np.all(np.abs(travel[floor, :7]) < 0.1 * bound)
    assert np.all(np.abs(travel[~floor]) < bound)
    moved = np.linalg.norm(np.asarray(state.position)[1] - twist_arm(w)["positions"][1])
    assert moved > 1.0  # the carried sphere itself went a long way
