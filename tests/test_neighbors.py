"""Buffer overflow recovery (neighbour list, contact buffer) and periodicity.

make_scene allocates buffers with head room (for two spheres the neighbour list already
holds every possible pair), so the overflow tests shrink a buffer of the initial state
by hand and let :func:`cdjax.advance` grow it back.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SPHERE_MASS

import cdjax
from cdjax._pytree import replace
from cdjax.buffers import CONTACT_GROWTH, CONTACT_HEADROOM, allocate_neighbors, contact_slots
from cdjax.model import empty_contact_set

BOX = (30.0, 30.0)
DT = 0.1


def _without_neighbor_slots(model: cdjax.Model, state: cdjax.State) -> cdjax.State:
    """``state`` with a neighbour list of zero pair slots (valid while no pair is listed)."""
    nbrs = state.neighbors
    assert np.all(np.asarray(nbrs.idx) == state.position.shape[0])  # nothing listed yet
    small = allocate_neighbors(model, state.position, state.piston_height, capacity=0)
    assert not bool(small.did_buffer_overflow)
    return replace(state, neighbors=small)


def _with_contact_slots(model: cdjax.Model, state: cdjax.State, capacity: int) -> cdjax.State:
    """``state`` with an empty contact buffer of ``capacity`` slots (no contacts yet)."""
    assert not np.any(np.asarray(state.contacts.valid))
    return replace(
        state, contacts=empty_contact_set(capacity, model.rows, state.position.dtype, model.n_spheres)
    )


# ------------------------------------------------------------------ buffer overflow
#
# One scene (12 spheres, like the periodicity scene, so eager helpers compile once) for
# both overflows:
#
# * spheres 0, 1 at z = 15 approach head on (velocities 0.6 and −0.2, no weight).
#   Centre distance 3 > cutoff 2R + margin + skin = 2.6, so no pair is listed and the
#   list is given zero pair slots; the list is rebuilt at step 5 (sphere 0 has moved
#   5 · 0.06 > skin/2), finds the pair and overflows.  The gap of 1 R closes at step ~12.
# * spheres 2 … 11 (gap 1 between neighbours, so never listed) fall onto the floor from
#   a floor gap 0.3 under a weight m·g (g = 1); the contact buffer is given 4 slots and
#   overflows when the 10 floor contacts appear at step 6.
#
# Every sphere moves less than the margin per step.

N_ROW = 10
Z0 = 1.3
N_STEPS = 25
ROW = [2 + k for k in range(N_ROW)]


def _overflow_scene() -> tuple[cdjax.Model, cdjax.State]:
    positions = [[13.5, 15.0, 15.0], [16.5, 15.0, 15.0]] + [[1.5 + 3.0 * k, 5.0, Z0] for k in range(N_ROW)]
    velocities = np.zeros((2 + N_ROW, 3))
    velocities[:2, 0] = [0.6, -0.2]
    weight = np.zeros((2 + N_ROW, 3))
    weight[2:, 2] = -SPHERE_MASS
    return cdjax.make_scene(
        positions,
        box=BOX,
        velocities=velocities,
        external_force=weight,
        floor=True,
        piston=None,
        law=cdjax.ContactLaw(mu=0.0, f_coh=1.0, d_coh=0.05),  # frictionless, cohesive
        solver=cdjax.SolverOptions(dt=DT),
    )


@pytest.fixture(scope="module")
def overflow() -> dict:
    model, state = _overflow_scene()
    small = _with_contact_slots(model, _without_neighbor_slots(model, state), 4)
    sizes: list[tuple[int, int]] = []

    def record(s: cdjax.State, _: cdjax.StepInfo) -> None:
        sizes.append((s.neighbors.idx.shape[1], s.contacts.capacity))

    final, info = cdjax.advance(model, small, N_STEPS, callback=record)
    return {"model": model, "state": state, "small": small, "final": final, "info": info, "sizes": sizes}


def test_overflow_buffers_start_small(overflow: dict) -> None:
    small = overflow["small"]
    assert small.neighbors.idx.shape[1] == 0
    assert small.contacts.capacity == 4


def test_overflow_buffers_grown(overflow: dict) -> None:
    final, info = overflow["final"], overflow["info"]
    assert final.neighbors.idx.shape[1] >= 1  # grown from 0 slots
    assert final.contacts.capacity >= N_ROW + 1  # grown from 4 slots
    # one re-allocation, at step 5: the list is rebuilt and with it the contact set sized
    # as a fresh scene's (a slot per sphere at least), so the floor contacts of step 6
    # fit; then a new chunk.  The callback sees the buffers after each chunk.
    assert len(overflow["sizes"]) == 2
    assert overflow["sizes"][0][0] >= 1 and overflow["sizes"][0][1] >= N_ROW + 1
    # exactly N_STEPS applied steps, none lost or repeated
    assert int(final.step) == N_STEPS
    assert float(final.time) == pytest.approx(N_STEPS * DT, abs=1e-12)
    assert np.asarray(info.n_contacts).shape == (N_STEPS,)
    assert not np.any(np.asarray(info.overflow))  # only applied steps are reported


def test_contact_overflow_alone_grows_the_contact_set(overflow: dict) -> None:
    """With an ample neighbour list, the 4 contact slots overflow when the 10 floor
    contacts appear at step 6: the step is redone with a grown set, and the run is the
    one with roomy buffers (contact for contact)."""
    model, state = overflow["model"], overflow["state"]
    sizes: list[int] = []
    final, info = cdjax.advance(
        model,
        _with_contact_slots(model, state, 4),
        N_STEPS,
        callback=lambda s, _: sizes.append(s.contacts.capacity),
    )
    assert len(sizes) == 2 and sizes[0] >= N_ROW + 1  # one growth, then a new chunk
    assert int(final.step) == N_STEPS
    np.testing.assert_array_equal(np.asarray(info.n_contacts), np.asarray(overflow["info"].n_contacts))
    np.testing.assert_allclose(
        np.asarray(final.position), np.asarray(overflow["final"].position), rtol=0, atol=1e-12
    )


def test_overflow_contact_counts(overflow: dict) -> None:
    n = np.asarray(overflow["info"].n_contacts)
    # discrete free fall: z at the start of step k is Z0 − g dt² k(k+1)/2, so the floor
    # gap first drops below the margin 0.1 at the start of step 6 (z = 1.09)
    np.testing.assert_array_equal(n[:6], 0)
    np.testing.assert_array_equal(n[6:12], N_ROW)
    assert n[-1] == N_ROW + 1  # and the pair collided
    assert set(n[12:].tolist()) <= {N_ROW, N_ROW + 1}


def test_overflow_collision_is_physical(overflow: dict) -> None:
    # Perfectly inelastic, frictionless, cohesive head-on collision: both spheres end
    # with the mean velocity 0.2 and touch (gap 0) with the centre of mass where it
    # would be without the collision: x_cm(2.5) = 15 + 0.2 · 2.5 = 15.5.
    model, final = overflow["model"], overflow["final"]
    v, x = np.asarray(final.velocity)[:2], np.asarray(final.position)[:2]
    np.testing.assert_allclose(v, [[0.2, 0.0, 0.0], [0.2, 0.0, 0.0]], rtol=0, atol=1e-12)
    np.testing.assert_allclose(x[:, 0], [14.5, 16.5], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(x[:, 1:], [[15.0, 15.0], [15.0, 15.0]])
    f = cdjax.contact_forces(model, final)
    pair = np.flatnonzero((np.asarray(f.i) == 0) & (np.asarray(f.j) == 1))
    assert len(pair) == 1
    np.testing.assert_allclose(np.asarray(f.gap)[pair], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(f.normal_force)[pair], 0.0, atol=1e-12)


def test_overflow_landing_is_physical(overflow: dict) -> None:
    model, final = overflow["model"], overflow["final"]
    np.testing.assert_allclose(np.asarray(final.position)[ROW, 2], 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(final.velocity)[ROW], 0.0, atol=1e-12)
    f = cdjax.contact_forces(model, final)
    floor = np.asarray(f.valid) & (np.asarray(f.j) == model.n_spheres)
    np.testing.assert_array_equal(np.asarray(f.i)[floor], ROW)
    # each sphere carries its weight: F_n = m g
    np.testing.assert_allclose(np.asarray(f.normal_force)[floor], SPHERE_MASS, rtol=1e-12)


def test_overflow_matches_preallocated_run(overflow: dict) -> None:
    # The same scene with make_scene's own buffers (large enough from the start): the
    # overflowing run must redo each failed step and give the identical trajectory.
    model, state, final = overflow["model"], overflow["state"], overflow["final"]
    sizes = (state.neighbors.idx.shape[1], state.contacts.capacity)
    assert sizes[0] >= 1 and sizes[1] >= N_ROW + 1
    ref, ref_info = cdjax.advance(model, state, N_STEPS)
    assert (ref.neighbors.idx.shape[1], ref.contacts.capacity) == sizes  # no re-allocation
    np.testing.assert_array_equal(np.asarray(ref_info.n_contacts), np.asarray(overflow["info"].n_contacts))
    for name in ("position", "velocity", "angular_velocity"):
        np.testing.assert_allclose(
            np.asarray(getattr(final, name)), np.asarray(getattr(ref, name)), rtol=1e-12, atol=0, err_msg=name
        )

    def by_key(s: cdjax.State) -> dict[int, float]:
        c = s.contacts
        valid = np.asarray(c.valid)
        keys, excluded = np.asarray(c.key)[valid].tolist(), np.asarray(c.excluded)[valid].tolist()
        return dict(zip(keys, excluded, strict=True))

    a, b = by_key(final), by_key(ref)
    assert a.keys() == b.keys()
    np.testing.assert_allclose([a[k] for k in a], [b[k] for k in a], rtol=1e-12)


# ------------------------------------------------------------------------ periodicity

# Three touching spheres, A pushed by B along x and by C along y (loads 0.5), so both
# contacts carry F_n = 0.5.  Four copies in one scene: in the middle of the box, across
# the x boundary, across the y boundary, and across the corner.  Positions are exact in
# binary, so every copy's contacts have gap exactly 0.
F_LOAD = 0.5
TRIPLET = np.array([[16.25, 16.25, 15.0], [14.25, 16.25, 15.0], [16.25, 14.25, 15.0]])
LOADS = np.array([[-F_LOAD, -F_LOAD, 0.0], [F_LOAD, 0.0, 0.0], [0.0, F_LOAD, 0.0]])
SHIFTS = {"middle": (0.0, 0.0), "across_x": (-16.0, 0.0), "across_y": (0.0, -16.0), "corner": (-16.0, -16.0)}


@pytest.fixture(scope="module")
def periodic() -> tuple[cdjax.Model, cdjax.State]:
    positions = np.concatenate([TRIPLET + np.array([sx, sy, 0.0]) for sx, sy in SHIFTS.values()])
    positions[:, :2] = np.mod(positions[:, :2], BOX)  # exact: −1.75 → 28.25
    model, state = cdjax.make_scene(
        positions,
        box=BOX,
        external_force=np.tile(LOADS, (len(SHIFTS), 1)),
        floor=False,
        law=cdjax.ContactLaw(mu=0.3, f_coh=1.0, d_coh=0.05),
        solver=cdjax.SolverOptions(dt=DT),
    )
    final, _ = cdjax.advance(model, state, 5)
    return model, final


def _copy(model: cdjax.Model, state: cdjax.State, k: int) -> dict[str, np.ndarray]:
    f = cdjax.contact_forces(model, state)
    valid = np.asarray(f.valid)
    i, j = np.asarray(f.i)[valid], np.asarray(f.j)[valid]
    rows = [np.flatnonzero((i == 3 * k) & (j == 3 * k + m))[0] for m in (1, 2)]
    return {
        name: np.asarray(getattr(f, name))[valid][rows] for name in ("normal_force", "normal", "force", "gap")
    }


def test_periodic_copies_have_two_contacts_each(periodic: tuple) -> None:
    model, state = periodic
    f = cdjax.contact_forces(model, state)
    valid = np.asarray(f.valid)
    pairs = sorted(zip(np.asarray(f.i)[valid].tolist(), np.asarray(f.j)[valid].tolist(), strict=True))
    assert pairs == [(3 * k, 3 * k + m) for k in range(len(SHIFTS)) for m in (1, 2)]


def test_middle_copy_is_static_equilibrium(periodic: tuple) -> None:
    model, state = periodic
    mid = _copy(model, state, 0)
    np.testing.assert_allclose(mid["normal_force"], [F_LOAD, F_LOAD], rtol=1e-9)
    np.testing.assert_allclose(mid["normal"], [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], atol=1e-9)
    np.testing.assert_allclose(mid["gap"], 0.0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(state.velocity), 0.0, atol=1e-10)


@pytest.mark.parametrize("copy", ["across_x", "across_y", "corner"])
def test_periodic_contact_equals_middle(periodic: tuple, copy: str) -> None:
    model, state = periodic
    k = list(SHIFTS).index(copy)
    mid, other = _copy(model, state, 0), _copy(model, state, k)
    for name in ("normal_force", "normal", "force", "gap"):
        np.testing.assert_allclose(other[name], mid[name], rtol=0, atol=1e-10, err_msg=name)
    # the copy kept its shape (minimum image in x, y)
    x = np.asarray(state.position)
    d = x[3 * k + 1 : 3 * k + 3] - x[3 * k]
    d[:, :2] -= np.array(BOX) * np.round(d[:, :2] / np.array(BOX))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 2.0, atol=1e-10)


# ------------------------------------------------------------------ contact buffer size


def test_contact_slots_follow_the_contacts() -> None:
    # The solver's cost is per slot: a buffer holds the contacts found with head room,
    # at least one slot per sphere, and grows geometrically when a creeping contact
    # count (a compaction from ~1 to ~2.4 contacts per sphere) overflows it.
    n = 1015
    assert contact_slots(0, 12) == 12
    cap = contact_slots(n, n)
    assert n < cap <= CONTACT_HEADROOM * n + 8 + 1
    grown = 0
    for needed in range(n, int(2.45 * n)):
        if needed > cap:
            new = contact_slots(needed, n, cap)
            assert new >= CONTACT_GROWTH * cap and new >= needed
            cap, grown = new, grown + 1
    # log(2.45 / 1.25) / log(1.5) ≈ 2 re-allocations (each a recompile), and the last
    # buffer at most 1.5× the largest contact count
    assert grown <= 2
    assert cap <= CONTACT_GROWTH * 2.45 * n
