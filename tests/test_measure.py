"""Porosity (Eq. 5), stress (Eq. 8) with wall contacts and periodic branch vectors."""

from __future__ import annotations

import numpy as np
import pytest
from scenes import column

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
