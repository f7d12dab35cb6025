"""No NaN or inf on degenerate input, and the right numbers where they are known.

To keep compilation cheap, every degenerate configuration lives in one scene (far apart,
so they do not interact) built once per dtype; the contact-law and overlap-correction
variants change only array leaves of the model, so they reuse the compiled step.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SPHERE_MASS

import cdjax
from cdjax._pytree import replace
from cdjax.model import with_solver
from cdjax.params import law_as_arrays

D_COH = 0.0625  # exactly representable, so "gap exactly d_coh" is exact
DT = 0.1
BELOW = 2.0**-20  # a gap this much below d_coh is cohesive
N_STEPS = 4

POSITIONS = np.array(
    [
        [5.0, 5.0, 20.0],  # 0 ┐ coincident centres
        [5.0, 5.0, 20.0],  # 1 ┘
        [15.0, 5.0, 1.0],  # 2 ┐ touching each other (gap exactly 0) and the floor
        [17.0, 5.0, 1.0],  # 3 ┘
        [25.0, 5.0, 1.0 + D_COH],  # 4   floor gap exactly d_coh
        [5.0, 15.0, 3.0],  # 5 ┐ pair gap exactly d_coh
        [7.0 + D_COH, 15.0, 3.0],  # 6 ┘
        [25.0, 15.0, 1.0 + D_COH - BELOW],  # 7 floor gap just below d_coh
        [15.0, 15.0, 1.0],  # 8   on the floor, sliding and spinning
        [25.0, 25.0, 1.0],  # 9   alone, exactly touching the floor
        [5.0, 25.0, 10.0],  # 10 ┐ exactly touching each other, in the air
        [7.0, 25.0, 10.0],  # 11 ┘
    ]
)
N = len(POSITIONS)
VELOCITIES = np.zeros((N, 3))
VELOCITIES[8] = [0.5, 0.0, 0.0]
SPIN = np.zeros((N, 3))
SPIN[8] = [0.3, 0.0, 0.2]  # rolling about x, twisting about z

LAWS = {
    "default": cdjax.ContactLaw(mu=0.3, mu_t=0.1, mu_n=0.1, f_coh=1.0, d_coh=D_COH),
    "zero_thresholds": cdjax.ContactLaw(mu=0.0, mu_t=0.0, mu_n=0.0, f_coh=1.0, d_coh=D_COH),
    "zero_cohesion": cdjax.ContactLaw(mu=0.3, mu_t=0.1, mu_n=0.1, f_coh=0.0, d_coh=D_COH),
}


def _scene(dtype: Any) -> tuple[cdjax.Model, cdjax.State]:
    return cdjax.make_scene(
        POSITIONS,
        box=(30.0, 30.0),
        velocities=VELOCITIES,
        angular_velocities=SPIN,
        law=LAWS["default"],
        rows=cdjax.Rows(),  # all rows, even where a coefficient is zero
        solver=cdjax.SolverOptions(dt=DT, overlap_correction=1.0, dtype=dtype),
        overlap_tolerance=10.0,
    )


def _run(model: cdjax.Model, state: cdjax.State) -> list[cdjax.State]:
    """States after steps 1 … N_STEPS (one compiled chunk length, reused)."""
    states: list[cdjax.State] = []
    cdjax.advance(model, state, N_STEPS, chunk=1, callback=lambda s, _: states.append(s))
    assert len(states) == N_STEPS
    return states


def _variant(model: cdjax.Model, law: str, beta: float = 1.0) -> cdjax.Model:
    dtype = model.solver.dt.dtype
    model = replace(model, law=law_as_arrays(LAWS[law], dtype))
    return with_solver(model, overlap_correction=jnp.asarray(beta, dtype))


@pytest.fixture(scope="module")
def runs() -> dict[str, tuple[cdjax.Model, list[cdjax.State]]]:
    model, state = _scene(jnp.float64)
    out = {}
    for law in LAWS:
        m = _variant(model, law)
        out[law] = (m, _run(m, state))
    m = _variant(model, "default", beta=0.0)
    out["no_overlap_correction"] = (m, _run(m, state))
    return out


def _assert_finite(model: cdjax.Model, state: cdjax.State) -> None:
    for name, leaf in jax.tree_util.tree_leaves_with_path(state):
        a = np.asarray(leaf)
        if np.issubdtype(a.dtype, np.floating):
            assert np.all(np.isfinite(a)), f"non-finite {jax.tree_util.keystr(name)}"
    forces = cdjax.contact_forces(model, state)
    for leaf in jax.tree_util.tree_leaves(forces):
        a = np.asarray(leaf)
        if np.issubdtype(a.dtype, np.floating):
            assert np.all(np.isfinite(a))


def _force(model: cdjax.Model, state: cdjax.State, i: int, j: int) -> float:
    f = cdjax.contact_forces(model, state)
    hit = np.flatnonzero((np.asarray(f.i) == i) & (np.asarray(f.j) == j))
    assert len(hit) == 1, f"no contact ({i}, {j})"
    return float(np.asarray(f.normal_force)[hit[0]])


def _net_contact_force(model: cdjax.Model, state: cdjax.State) -> np.ndarray:
    """(N, 3) sum of the contact forces on each sphere."""
    f = cdjax.contact_forces(model, state)
    valid = np.asarray(f.valid)
    i, j, force = np.asarray(f.i)[valid], np.asarray(f.j)[valid], np.asarray(f.force)[valid]
    net = np.zeros((model.n_spheres + 2, 3))
    np.add.at(net, j, force)
    np.add.at(net, i, -force)
    return net[: model.n_spheres]


@pytest.mark.parametrize("variant", [*LAWS, "no_overlap_correction"])
def test_everything_finite(runs: dict, variant: str) -> None:
    model, states = runs[variant]
    for s in states:
        _assert_finite(model, s)
    # all 10 contacts found in the first step; later only the coincident pair may leave
    assert int(np.sum(np.asarray(states[0].contacts.valid))) == 10
    assert all(int(np.sum(np.asarray(s.contacts.valid))) in (9, 10) for s in states)


def test_coincident_centres_separate_along_fallback_normal(runs: dict) -> None:
    _, states = runs["default"]
    x1 = np.asarray(states[0].position)
    # β = 1: the whole overlap 2R is removed in one step, symmetrically, along e_z
    np.testing.assert_allclose(x1[0], [5.0, 5.0, 19.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(x1[1], [5.0, 5.0, 21.0], rtol=0, atol=1e-12)
    # momentum of the pair stays zero
    v = np.asarray(states[-1].velocity)
    np.testing.assert_allclose(v[0] + v[1], 0.0, atol=1e-12)
    np.testing.assert_allclose(v[0, :2], 0.0, atol=0)
    np.testing.assert_allclose(np.asarray(states[0].contacts.normal)[0], [0.0, 0.0, 1.0], atol=0)
    np.testing.assert_allclose(np.asarray(states[0].contacts.gap)[0], -2.0, atol=0)


def test_coincident_centres_without_overlap_correction_stay_put(runs: dict) -> None:
    model, states = runs["no_overlap_correction"]
    x = np.asarray(states[-1].position)
    np.testing.assert_allclose(x[:2], POSITIONS[:2], atol=1e-12)
    assert _force(model, states[-1], 0, 1) >= -1.0 - 1e-12


@pytest.mark.parametrize("variant", ["default", "zero_thresholds"])
def test_exact_touching_rests(runs: dict, variant: str) -> None:
    model, states = runs[variant]
    s = states[-1]
    # (with friction the pair is statically indeterminate; K = 50 Jacobi iterations
    # leave a drift of ~1e-11)
    np.testing.assert_allclose(np.asarray(s.velocity)[2:4], 0.0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(s.angular_velocity)[2:4], 0.0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(s.position)[2:4], POSITIONS[2:4], atol=1e-9)
    # pair and floor contacts present; each sphere in equilibrium (no external force)
    for i, j in [(2, 3), (2, N), (3, N)]:
        assert np.isfinite(_force(model, s, i, j))
    net = _net_contact_force(model, s)[2:4]
    # impulse balance of the last step: Σ contact forces = m Δv / dt, and nearly zero
    dv = np.asarray(s.velocity)[2:4] - np.asarray(states[-2].velocity)[2:4]
    np.testing.assert_allclose(net, SPHERE_MASS * dv / DT, rtol=0, atol=1e-12)
    np.testing.assert_allclose(net, 0.0, atol=1e-7)


@pytest.mark.parametrize("variant", [*LAWS, "no_overlap_correction"])
def test_single_exact_contacts_rest_without_force(runs: dict, variant: str) -> None:
    # one contact per body: the Jacobi step solves it exactly, cohesion is balanced
    model, states = runs[variant]
    for s in states:
        assert _force(model, s, 9, N) == pytest.approx(0.0, abs=1e-12)
        assert _force(model, s, 10, 11) == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(np.asarray(s.velocity)[9:], 0.0, atol=1e-14)
        np.testing.assert_allclose(np.asarray(s.position)[9:], POSITIONS[9:], atol=1e-14)
        gaps = np.asarray(s.contacts.gap)[np.asarray(s.contacts.valid)]
        np.testing.assert_allclose(gaps[-2:], 0.0, atol=1e-14)  # keys (9, floor), (10, 11) sort last


def test_exact_touching_without_cohesion_carries_no_force(runs: dict) -> None:
    model, states = runs["zero_cohesion"]
    s = states[-1]
    for i, j in [(2, 3), (2, N), (3, N)]:
        assert _force(model, s, i, j) == 0.0
    np.testing.assert_array_equal(np.asarray(s.velocity)[2:4], 0.0)
    np.testing.assert_array_equal(np.asarray(s.position)[2:4], POSITIONS[2:4])


@pytest.mark.parametrize("variant", ["default", "zero_thresholds", "zero_cohesion"])
def test_gap_exactly_d_coh_is_not_cohesive(runs: dict, variant: str) -> None:
    model, states = runs[variant]
    s = states[-1]
    assert _force(model, s, 4, N) == 0.0
    assert _force(model, s, 5, 6) == 0.0
    np.testing.assert_array_equal(np.asarray(s.velocity)[4:7], 0.0)
    np.testing.assert_array_equal(np.asarray(s.position)[4:7], POSITIONS[4:7])


def test_gap_just_below_d_coh_attracts(runs: dict) -> None:
    model, states = runs["default"]
    for k, s in enumerate(states, start=1):
        # free fall under the cohesion force F_coh = 1 alone (the gap stays open)
        assert _force(model, s, 7, N) == pytest.approx(-1.0, abs=1e-12)
        np.testing.assert_allclose(np.asarray(s.velocity)[7], [0.0, 0.0, -k * DT / SPHERE_MASS], atol=1e-14)


def test_zero_thresholds_leave_sliding_and_spin_untouched(runs: dict) -> None:
    model, states = runs["zero_thresholds"]
    for s in states:
        np.testing.assert_array_equal(np.asarray(s.velocity)[8], VELOCITIES[8])
        np.testing.assert_array_equal(np.asarray(s.angular_velocity)[8], SPIN[8])
        c = s.contacts
        np.testing.assert_array_equal(np.asarray(c.sliding), 0.0)
        np.testing.assert_array_equal(np.asarray(c.torsion), 0.0)
        np.testing.assert_array_equal(np.asarray(c.rolling), 0.0)
    assert _force(model, states[-1], 8, N) == pytest.approx(0.0, abs=1e-12)


def test_zero_cohesion_open_contact_carries_no_friction(runs: dict) -> None:
    # Λ = 0 (no load, no cohesion): friction thresholds are zero, motion is free
    _, states = runs["zero_cohesion"]
    s = states[-1]
    np.testing.assert_array_equal(np.asarray(s.velocity)[8], VELOCITIES[8])
    np.testing.assert_array_equal(np.asarray(s.angular_velocity)[8], SPIN[8])
    moved = POSITIONS[8] + np.array([N_STEPS * DT * 0.5, 0.0, 0.0])
    np.testing.assert_allclose(np.asarray(s.position)[8], moved, atol=1e-12)


def test_friction_acts_with_nonzero_thresholds(runs: dict) -> None:
    # the contrast to the two tests above: same sphere, default law, friction slows it
    _, states = runs["default"]
    v, w = np.asarray(states[-1].velocity)[8], np.asarray(states[-1].angular_velocity)[8]
    assert v[0] < VELOCITIES[8, 0] - 1e-3
    assert abs(w[2]) < SPIN[8, 2] - 1e-3


def test_float32_coincident_and_touching() -> None:
    model, state = _scene(jnp.float32)
    assert state.position.dtype == jnp.float32
    states = _run(model, state)
    for s in states:
        _assert_finite(model, s)
        assert s.position.dtype == jnp.float32
    x1 = np.asarray(states[0].position)
    np.testing.assert_allclose(x1[0], [5.0, 5.0, 19.0], atol=1e-5)
    np.testing.assert_allclose(x1[1], [5.0, 5.0, 21.0], atol=1e-5)
    np.testing.assert_allclose(np.asarray(states[-1].position)[2:4], POSITIONS[2:4], atol=1e-5)
    np.testing.assert_allclose(np.asarray(states[-1].velocity)[2:7], 0.0, atol=1e-5)
