"""The model options against their analytic answers: bonded cohesion
(``law.cohesion = "bond"``), the compressive Coulomb threshold
(``law.sliding_threshold = "compressive"``), the piston's load ramp (``piston.ramp_time``)
and its speed governor (``piston.max_speed``), and their TOML keys.

Units: R = ρ = F_coh = τ = 1; sphere mass m = 4π/3, inertia I = (2/5) m R².
"""

from __future__ import annotations

import dataclasses
import functools
import tomllib
from pathlib import Path

import jax
import numpy as np
import pytest
from scenes import INERTIA, MASS

import cdjax
from cdjax import compaction
from cdjax import config as cfgmod
from cdjax._pytree import replace
from cdjax.params import TOUCH, Cohesion, Precision, SlidingThreshold, use_precision

use_precision("float64")  # conftest does it too; explicit, since every check is to round-off

F_COH = 1.0
TOUCH64 = TOUCH[Precision.FLOAT64]  # the touch tolerance of these float64 scenes [R]
CHUNK = 50  # steps per compiled chunk of :func:`trajectory` (one compile per scene kind)


# --- helpers ---------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames="n")
def _chunk(model, state, n):
    def body(s, _):
        new, info = cdjax.step(model, s)
        c = new.contacts
        rec = {
            "gap": c.gap,  # start-of-step gap of each slot
            "cohesion": c.cohesion,  # cohesion impulse of the step
            "excluded": c.excluded,  # excluded-volume impulse Λ of the step
            "valid": c.valid,
            "velocity": new.velocity,  # end of step
            "position": new.position,
            "angular_velocity": new.angular_velocity,
            "piston_height": new.piston_height,
            "piston_velocity": new.piston_velocity,
            "overflow": info.overflow,
        }
        return new, rec

    return jax.lax.scan(body, state, None, length=n)


def trajectory(model, state, n: int):
    """``n`` steps (a multiple of :data:`CHUNK`): the final state and per-step records
    (NumPy, axis 0 = step)."""
    assert n % CHUNK == 0
    recs = []
    for _ in range(n // CHUNK):
        state, rec = _chunk(model, state, CHUNK)
        recs.append({k: np.asarray(v) for k, v in rec.items()})
    rec = {k: np.concatenate([r[k] for r in recs]) for k in recs[0]}
    assert not rec["overflow"].any()  # the buffers were large enough: every step is valid
    return state, rec


def single_contact(rec, name: str) -> np.ndarray:
    """Per step, ``rec[name]`` of the one listed contact (NaN when none is listed)."""
    valid = rec["valid"]
    assert np.all(valid.sum(axis=1) <= 1)
    picked = np.where(valid, rec[name], 0.0).sum(axis=1)
    return np.where(valid.any(axis=1), picked, np.nan)


def dimer(gap: float, *, pull: float = 0.0, v0: float = 0.0, d_coh: float, dt: float, cohesion: str):
    """Two unit spheres on the x axis (no floor, no piston, μ = 0: only the normal row and
    cohesion), ``gap`` apart, approaching each other at ``v0`` each, pulled apart by
    ``pull`` each along the line of centres."""
    return cdjax.make_scene(
        [[10.0, 10.0, 10.0], [12.0 + gap, 10.0, 10.0]],
        box=(20.0, 20.0),
        floor=False,
        velocities=[[v0, 0.0, 0.0], [-v0, 0.0, 0.0]],
        external_force=[[-pull, 0.0, 0.0], [pull, 0.0, 0.0]],
        law=cdjax.ContactLaw(mu=0.0, f_coh=F_COH, d_coh=d_coh, cohesion=cohesion),
        solver=cdjax.SolverOptions(dt=dt, iterations=20),
    )


def pulled(model, pull: float):
    """``model`` with the dimer's spheres pulled apart by ``pull`` each."""
    f = np.zeros((2, 3))
    f[0, 0], f[1, 0] = -pull, pull
    return replace(model, external_force=jax.numpy.asarray(f))


def pair_gap(position: np.ndarray) -> np.ndarray:
    """Surface gap of the dimer from its centres (no periodic wrap: the pair sits mid-box)."""
    return position[..., 1, 0] - position[..., 0, 0] - 2.0


def check_bond_breaks_at_d(rec, *, d_coh: float, dt: float) -> dict:
    """Assert the pulled dimer's cohesion acts from the first recorded step until its
    start-of-step gap first reaches d_coh, and that this gap lies in [d, d + dt·u_n)
    (u_n: the opening velocity entering that step).  Returns what the energy balance
    needs."""
    coh = single_contact(rec, "cohesion")
    gap = single_contact(rec, "gap")
    exc = single_contact(rec, "excluded")
    v = rec["velocity"]
    u = v[:, 1, 0] - v[:, 0, 0]  # opening velocity at each step's end
    off = np.flatnonzero(~(coh > 0))
    assert off.size, "the bond never broke"
    k = int(off[0])  # first step without cohesion
    assert k >= 2
    np.testing.assert_allclose(coh[:k], F_COH * dt, rtol=1e-14)  # attracted, F_coh·dt a step
    np.testing.assert_array_equal(exc[: k + 1], 0.0)  # opening: no excluded-volume impulse
    assert np.all(gap[:k] < d_coh)
    g_stop = gap[k]
    assert d_coh <= g_stop < d_coh + dt * u[k - 1], (g_stop, d_coh, dt * u[k - 1])
    assert np.all(np.nan_to_num(coh[k:]) == 0.0)  # broken for good
    return {"k_break": k, "g_stop": g_stop, "u": u}


# --- (a) a bonded dimer breaks after the work F_coh·d ----------------------------------


@pytest.mark.parametrize("d_coh", [1e-3, 0.05])
def test_bonded_dimer_breaks_after_work_f_coh_times_d(d_coh):
    """Two touching spheres pulled apart by ±F (F = 2 F_coh > F_coh) under ``"bond"``.

    (i) Cohesion acts (impulse F_coh·dt per step, Λ = 0) until the start-of-step gap
    first reaches d: that gap lies in [d, d + dt·u_n) — the bond breaks at d, not before.
    (ii) Energy.  Per step the opening rate u gains Δu = 2 dt f_k/m (f_k = F − F_coh while
    bonded, F after) and the gap grows by dt·u_{k+1}, so exactly
    KE_rel = (m/4)u² = F·s − F_coh·g_stop − (dt²/m)·Σ f_k²
    (s: the opening; the last term is the scheme's O(dt) deficit): checked to 1e-10.
    (iii) The cohesion work W − KE_rel = F_coh·d within 3 %: dt = t_b/200 (t_b the
    continuum break time sqrt(d·m/(F − F_coh))), so the overshoot dt·u_b ≤ 1 % of d and
    the deficit ≈ 1.5 % of F_coh·d; the same relative bound for d = 1e-3 and 0.05 shows
    that the work needed scales with d.
    """
    pull = 2.0 * F_COH
    t_break = np.sqrt(d_coh * MASS / (pull - F_COH))
    dt = t_break / 200
    model, state = dimer(0.0, pull=pull, d_coh=d_coh, dt=dt, cohesion="bond")
    _, rec = trajectory(model, state, 300)
    out = check_bond_breaks_at_d(rec, d_coh=d_coh, dt=dt)
    k, g_stop, u = out["k_break"], out["g_stop"], out["u"]
    assert 190 <= k <= 210  # about t_b/dt = 200 steps

    s = pair_gap(rec["position"][-1])  # opening from contact (gap 0)
    v = rec["velocity"][-1]
    np.testing.assert_allclose(v[0] + v[1], 0.0, atol=1e-14)  # centre of mass at rest
    ke_rel = 0.25 * MASS * u[-1] ** 2
    np.testing.assert_allclose(ke_rel, 0.5 * MASS * np.sum(v**2), rtol=1e-12)
    n = len(u)
    forces = np.where(np.arange(n) < k, pull - F_COH, pull)
    deficit = dt**2 / MASS * np.sum(forces**2)
    work_pull = pull * s
    np.testing.assert_allclose(ke_rel, work_pull - F_COH * g_stop - deficit, rtol=1e-10)
    np.testing.assert_allclose(work_pull - ke_rel, F_COH * d_coh, rtol=0.03)


# --- (b) an untouched pair inside d_coh does not attract -------------------------------


def test_untouched_pair_inside_d_coh_attracts_under_range_only():
    """Two spheres at rest at gap d/2, no force.  ``"bond"``: they never touched, so no
    cohesion — after 100 steps positions and velocities are exactly the initial ones and
    every cohesion impulse is 0.  ``"range"`` (the contrast): the first step gives each
    the impulse F_coh·dt towards the other (velocity ±F_coh·dt/m, to 1e-12), and the pair
    closes: it touches (|gap| < 1e-12) and comes to rest (|v| < 1e-12), held by cohesion."""
    d_coh, dt = 0.05, 0.01
    for cohesion in ("bond", "range"):
        model, state = dimer(0.5 * d_coh, d_coh=d_coh, dt=dt, cohesion=cohesion)
        x0 = np.asarray(state.position)
        _, rec = trajectory(model, state, 100)
        coh = single_contact(rec, "cohesion")
        if cohesion == "bond":
            np.testing.assert_array_equal(rec["position"], np.broadcast_to(x0, rec["position"].shape))
            np.testing.assert_array_equal(rec["velocity"], 0.0)
            np.testing.assert_array_equal(coh, 0.0)
        else:
            kick = F_COH * dt / MASS
            np.testing.assert_allclose(rec["velocity"][0, :, 0], [kick, -kick], rtol=1e-12)
            np.testing.assert_allclose(coh, F_COH * dt, rtol=1e-14)  # always inside d
            np.testing.assert_allclose(pair_gap(rec["position"][-1]), 0.0, atol=1e-12)
            np.testing.assert_allclose(rec["velocity"][-1], 0.0, atol=1e-12)


# --- (c) a bond forms on touch, breaks at d and does not re-form without touching --------


def test_bond_forms_on_touch_breaks_at_d_and_needs_a_new_touch():
    """Under ``"bond"`` (d = 0.05 R, dt = 0.002 τ):

    1. two spheres at gap d/2 approach at ±v0 = 0.045 R/τ: no attraction before they touch
       (velocities exactly ±v0, cohesion 0 until the closing step, whose Λ > 0); from the
       step after it (gap ≤ TOUCH) the bond holds (cohesion F_coh·dt) and the pair is at
       rest in contact (|v|, |gap| < 1e-12);
    2. pulled apart by ±F = ±2 F_coh it stays attracted until its start-of-step gap first
       reaches d, which lies in [d, d + dt·u_n), and no longer after (as in test (a));
    3. the broken pair, its contact still listed (gap < margin), is sent back at ±v0 with
       no force: inside d, untouched, it feels no cohesion (velocities exactly ±v0); stopped
       at a gap below d/2 it stays exactly at rest for 100 steps;
    4. sent on, it touches and bonds again (cohesion F_coh·dt after the touch).
    """
    d_coh, dt, v0, pull = 0.05, 0.002, 0.045, 2.0 * F_COH
    model, state = dimer(0.5 * d_coh, v0=v0, d_coh=d_coh, dt=dt, cohesion="bond")

    # 1. approach and touch
    state, rec = trajectory(model, state, 200)
    exc, coh = single_contact(rec, "excluded"), single_contact(rec, "cohesion")
    k_close = int(np.flatnonzero(exc > 0)[0])
    # the steps before it close the gap by 2·v0·dt each (d/2 is 138.9 of them)
    assert k_close == int(np.floor(0.5 * d_coh / (2 * v0 * dt)))
    np.testing.assert_array_equal(rec["velocity"][:k_close, :, 0], np.tile([v0, -v0], (k_close, 1)))
    np.testing.assert_array_equal(coh[: k_close + 1], 0.0)
    gap = single_contact(rec, "gap")
    assert gap[k_close + 1] <= TOUCH64
    np.testing.assert_allclose(coh[k_close + 1 :], F_COH * dt, rtol=1e-14)
    np.testing.assert_allclose(rec["velocity"][-1], 0.0, atol=1e-12)
    np.testing.assert_allclose(pair_gap(rec["position"][-1]), 0.0, atol=1e-12)

    # 2. pulled apart: until the break (continuum t_b = sqrt(d·m/(F − F_coh)) ≈ 229 steps)
    pulling = pulled(model, pull)
    recs = []
    while True:
        state, rec = trajectory(pulling, state, CHUNK)
        recs.append(rec)
        if np.any(single_contact(rec, "cohesion") == 0.0):
            break
        assert len(recs) < 10
    rec = {key: np.concatenate([r[key] for r in recs]) for key in recs[0]}
    check_bond_breaks_at_d(rec, d_coh=d_coh, dt=dt)
    g_broken = pair_gap(np.asarray(state.position))
    assert d_coh < g_broken < 0.1  # still listed (margin 0.1): its history is in the set

    # 3. back inside d without touching: no attraction; stopped there, it stays at rest
    state = replace(state, velocity=jax.numpy.asarray([[v0, 0.0, 0.0], [-v0, 0.0, 0.0]]))
    recs = []
    while pair_gap(np.asarray(state.position)) > 0.4 * d_coh:
        state, rec = trajectory(model, state, CHUNK)
        recs.append(rec)
    rec = {key: np.concatenate([r[key] for r in recs]) for key in recs[0]}
    gap = single_contact(rec, "gap")
    assert np.any((gap > TOUCH64) & (gap < d_coh))  # it did re-enter the range …
    assert np.all(gap > TOUCH64)  # … without touching
    np.testing.assert_array_equal(single_contact(rec, "cohesion"), 0.0)
    np.testing.assert_array_equal(rec["velocity"][..., 0], np.tile([v0, -v0], (len(gap), 1)))
    state = replace(state, velocity=jax.numpy.zeros((2, 3)))
    x_stop = np.asarray(state.position)
    state, rec = trajectory(model, state, 100)
    assert 0.0 < pair_gap(x_stop) < 0.5 * d_coh
    np.testing.assert_array_equal(rec["position"], np.broadcast_to(x_stop, rec["position"].shape))
    np.testing.assert_array_equal(rec["velocity"], 0.0)
    np.testing.assert_array_equal(single_contact(rec, "cohesion"), 0.0)

    # 4. a new touch bonds it again
    state = replace(state, velocity=jax.numpy.asarray([[v0, 0.0, 0.0], [-v0, 0.0, 0.0]]))
    state, rec = trajectory(model, state, 200)
    coh, gap = single_contact(rec, "cohesion"), single_contact(rec, "gap")
    touched = np.flatnonzero(gap <= TOUCH64)
    assert touched.size and touched[0] > 0
    np.testing.assert_array_equal(coh[: touched[0]], 0.0)
    np.testing.assert_allclose(coh[touched[0] :], F_COH * dt, rtol=1e-14)


# --- (d) the compressive Coulomb threshold ---------------------------------------------


def rolling_or_sliding(f_t: float, limit: float) -> tuple[str, float, float]:
    """A sphere on a wall pushed at its centre by f_t along x, no rolling resistance,
    friction limit ``limit`` (a force).  Rolling without slipping needs the friction
    f = f_t·I/(I + mR²) = (2/7) f_t; if that is within the limit it rolls, a = (5/7) f_t/m,
    α = a/R; else it slides with friction at the limit: a = (f_t − limit)/m, α = limit·R/I.
    Returns (regime, a, α)."""
    if 2.0 / 7.0 * f_t <= limit:
        a = 5.0 / 7.0 * f_t / MASS
        return "rolls", a, a
    return "slides", (f_t - limit) / MASS, limit / INERTIA


MU = 0.5

# (normal force P on the contact: > 0 pressed, < 0 pulled up; f_t; threshold; regime)
FLOOR_CASES = [
    # pressed by P = 0.5 < F_coh: cohesive limit μ(P + F_coh) = 0.75 ≥ (2/7)·2 = 0.571
    (0.5, 2.0, "cohesive", "rolls"),
    # compressive limit μP = 0.25 < 0.571: slides, a = 1.75/m, α = 0.25/I
    (0.5, 2.0, "compressive", "slides"),
    # pulled up by 0.7 < F_coh (held by cohesion, F_n = −0.7): compressive limit 0,
    # frictionless, a = f_t/m, no spin
    (-0.7, 0.4, "compressive", "slides"),
    # cohesive limit μ(F_coh − 0.7) = 0.15 ≥ (2/7)·0.4 = 0.114: rolls
    (-0.7, 0.4, "cohesive", "rolls"),
    # … but (2/7)·2 > 0.15: slides at the threshold, a = 1.85/m, α = 0.15/I
    (-0.7, 2.0, "cohesive", "slides"),
]


@pytest.mark.parametrize(("press", "f_t", "threshold", "regime"), FLOOR_CASES)
def test_sliding_threshold_on_the_floor(press, f_t, threshold, regime):
    """A sphere on the floor (wall friction μ = 0.5 and wall cohesion, μ_t = μ_n = 0),
    pressed down by P (or pulled up by −P < F_coh: it stays attached), pushed at its
    centre by f_t along x.  The Coulomb limit is μ(P + F_coh) (``"cohesive"``, the paper)
    or μ·max(P, 0) (``"compressive"``); the sphere then rolls without slipping or slides,
    with the accelerations of :func:`rolling_or_sliding`: after 100 steps of 0.05 τ,
    v_x = a·t and ω_y = α·t to 1e-9, no vertical motion, normal force P to 1e-9."""
    limit = MU * (press + F_COH) if threshold == "cohesive" else MU * max(press, 0.0)
    expected, a, alpha = rolling_or_sliding(f_t, limit)
    assert expected == regime  # the case is in the regime it was chosen for
    law = cdjax.ContactLaw(mu=MU, mu_t=0.0, mu_n=0.0, f_coh=F_COH, sliding_threshold=threshold)
    model, state = cdjax.make_scene(
        [[5.0, 5.0, 1.0]],
        box=(10.0, 10.0),
        external_force=[[f_t, 0.0, -press]],
        law=law,
        solver=cdjax.SolverOptions(dt=0.05, iterations=50),
    )
    state, _ = trajectory(model, state, 100)
    t = 100 * 0.05
    np.testing.assert_allclose(float(state.velocity[0, 0]), a * t, atol=1e-9)
    np.testing.assert_allclose(float(state.angular_velocity[0, 1]), alpha * t, atol=1e-9)
    np.testing.assert_allclose(np.asarray(state.velocity[0, 1:]), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(state.angular_velocity[0, [0, 2]]), 0.0, atol=1e-12)
    forces = cdjax.contact_forces(model, state)
    k = int(np.flatnonzero(np.asarray(forces.valid))[0])
    np.testing.assert_allclose(float(forces.normal_force[k]), press, atol=1e-9)


# --- (e), (f) the piston's load ramp and speed governor --------------------------------

PISTON_MASS, LOAD, DT, H0 = 10.0, 1.0, 0.1, 20.0


def falling_piston(*, ramp_time: float = 0.0, max_speed: float = 0.0):
    """A piston of mass M = 10 under the load F = 1, released at rest at height 20 R, far
    above the one sphere (resting on the floor: it never reaches it in these tests)."""
    piston = cdjax.Piston(height=H0, mass=PISTON_MASS, load=LOAD, ramp_time=ramp_time, max_speed=max_speed)
    return cdjax.make_scene(
        [[5.0, 5.0, 1.0]], box=(10.0, 10.0), piston=piston, solver=cdjax.SolverOptions(dt=DT)
    )


def check_heights(rec) -> None:
    """h_k = h_0 + dt·Σ_{i≤k} v_i (positions from the end-of-step velocities)."""
    expected = H0 + DT * np.cumsum(rec["piston_velocity"])
    np.testing.assert_allclose(rec["piston_height"], expected, rtol=1e-13)


@pytest.mark.parametrize("ramp_time", [2.0, 0.0])
def test_piston_load_ramp_gives_analytic_velocity(ramp_time):
    """Load F·min(1, t/T) at mid-step, T = 2 τ (20 steps) or 0 (at once).  The impulse of
    step k is then exact, so the velocity after k steps is the continuum one to
    round-off (rtol 1e-10): v = −(F/M)·t²/(2T) for t ≤ T, −(F/M)(t − T/2) after;
    T = 0: v = −(F/M)·t.  The sphere is untouched and the heights integrate the
    velocities."""
    model, state = falling_piston(ramp_time=ramp_time)
    _, rec = trajectory(model, state, 100)
    t = DT * np.arange(1, 101)
    if ramp_time > 0:
        v = -LOAD / PISTON_MASS * np.where(t <= ramp_time, t**2 / (2 * ramp_time), t - ramp_time / 2)
    else:
        v = -LOAD / PISTON_MASS * t
    np.testing.assert_allclose(rec["piston_velocity"], v, rtol=1e-10)
    check_heights(rec)
    np.testing.assert_array_equal(rec["velocity"], 0.0)  # the sphere on the floor stays
    assert rec["piston_height"][-1] > 10.0  # far from the sphere (top at 2 R)


def test_piston_ramp_not_a_multiple_of_dt_is_within_the_midpoint_error():
    """T = 1.97 τ ends inside step 19: the mid-step load misses that step's exact impulse
    by at most (F/M)·dt²/(8T) (the midpoint rule on the ramp's kink), the only error:
    every later velocity is within that of −(F/M)(t − T/2), the earlier ones exact."""
    ramp = 1.97
    model, state = falling_piston(ramp_time=ramp)
    _, rec = trajectory(model, state, 50)
    t = DT * np.arange(1, 51)
    v = -LOAD / PISTON_MASS * np.where(t <= ramp, t**2 / (2 * ramp), t - ramp / 2)
    before = t < 1.9 + 1e-9
    np.testing.assert_allclose(rec["piston_velocity"][before], v[before], rtol=1e-10)
    bound = LOAD / PISTON_MASS * DT**2 / (8 * ramp)
    assert np.max(np.abs(rec["piston_velocity"] - v)) <= bound * (1 + 1e-9)


@pytest.mark.parametrize("max_speed", [0.237, 0.0])
def test_piston_speed_cap(max_speed):
    """``max_speed`` v = 0.237 R/τ: the free fall v_k = −(F/M)·t_k = −0.01·k until that
    passes −v (step 24), then exactly −v, and the height falls linearly by v·dt a step.
    ``max_speed`` = 0: no cap, −0.01·k all along (to 1e-12)."""
    model, state = falling_piston(max_speed=max_speed)
    _, rec = trajectory(model, state, 100)
    t = DT * np.arange(1, 101)
    free = -LOAD / PISTON_MASS * t
    expected = np.maximum(free, -max_speed) if max_speed > 0 else free
    np.testing.assert_allclose(rec["piston_velocity"], expected, rtol=1e-12, atol=1e-15)
    check_heights(rec)
    if max_speed > 0:
        capped = np.flatnonzero(free < -max_speed)
        assert capped[0] == 23  # step 24 (index 23): 0.24 > 0.237
        np.testing.assert_array_equal(rec["piston_velocity"][capped], -max_speed)
        np.testing.assert_allclose(np.diff(rec["piston_height"][capped]), -max_speed * DT, rtol=1e-10)


def test_speed_cap_does_not_brake_a_faster_piston():
    """A piston released at −1 R/τ with ``max_speed`` 0.2: the governor withholds the
    drive but does not brake, so it keeps −1 exactly (no contact touches it); the
    uncapped one accelerates by −(F/M)·dt a step."""
    for cap, expected_step in ((0.2, 0.0), (0.0, -LOAD / PISTON_MASS * DT)):
        piston = cdjax.Piston(height=H0, mass=PISTON_MASS, load=LOAD, velocity=-1.0, max_speed=cap)
        model, state = cdjax.make_scene(
            [[5.0, 5.0, 1.0]], box=(10.0, 10.0), piston=piston, solver=cdjax.SolverOptions(dt=DT)
        )
        _, rec = trajectory(model, state, 50)
        v = rec["piston_velocity"]
        np.testing.assert_allclose(v, -1.0 + expected_step * np.arange(1, 51), rtol=1e-12)


def test_bond_law_bonds_every_deposit_contact_in_float32():
    """A ballistic deposit's contacts touch to round-off only: in float32 their gaps are
    up to ~3e-6 R (positions of 10–50 R).  Every one of them starts bonded under
    ``cohesion = "bond"`` (the touch tolerance follows the precision), exactly as in
    float64 — checked on the first step's cohesion impulses."""
    from cdjax import compaction
    from cdjax import config as cfgmod
    from cdjax.timestep import prepare

    config, _ = cfgmod.load(
        compaction.CompactionConfig,
        Path(__file__).resolve().parents[1] / "configs" / "quick.toml",
        ['law.cohesion="bond"'],
    )
    counts = {}
    for dtype in ("float32", "float64"):
        c = dataclasses.replace(config, solver=dataclasses.replace(config.solver, dtype=dtype))
        model, state = compaction.build(c)
        prep = prepare(model, state)
        pair = np.asarray(prep.problem.valid > 0) & (np.asarray(prep.problem.frame.gap) < 1e-4)
        cohesive = np.asarray(prep.problem.cohesion) > 0
        counts[dtype] = (int(pair.sum()), int((pair & cohesive).sum()))
    assert counts["float32"][0] >= 199  # a forest of 200 spheres: one contact each
    assert counts["float32"] == counts["float64"]
    assert counts["float32"][0] == counts["float32"][1]


# --- (g) the TOML keys reach the model ------------------------------------------------

OPTIONS_TOML = """
[scene]
n_particles = 3
box = [10.0, 10.0]

[law]
cohesion = "bond"
sliding_threshold = "compressive"

[piston]
ramp_time = 50.0
max_speed = 0.1
"""


def test_toml_options_reach_the_built_model(tmp_path: Path):
    """A compaction config with ``[law] cohesion = "bond"``, ``sliding_threshold =
    "compressive"``, ``[piston] ramp_time = 50``, ``max_speed = 0.1`` loads, survives the
    effective-TOML round trip (what a result file stores) and ``compaction.build`` gives
    a model with exactly these options; the defaults are "range", "cohesive", 0, 0."""
    path = tmp_path / "options.toml"
    path.write_text(OPTIONS_TOML, encoding="utf-8")
    config, _ = cfgmod.load(compaction.CompactionConfig, path)
    again = cfgmod.from_dict(compaction.CompactionConfig, cfgmod.to_dict(config))
    assert again == config
    assert cfgmod.from_dict(compaction.CompactionConfig, tomllib.loads(cfgmod.dumps(config))) == config
    x = np.array([[2.0, 2.0, 1.0], [5.0, 5.0, 1.0], [8.0, 8.0, 1.0]])
    model, _ = compaction.build(config, positions=x)
    assert model.law.cohesion is Cohesion.BOND
    assert model.law.sliding_threshold is SlidingThreshold.COMPRESSIVE
    assert float(model.piston_ramp_time) == 50.0
    assert float(model.piston_max_speed) == 0.1

    default, _ = compaction.build(compaction.CompactionConfig(), positions=x)
    assert default.law.cohesion is Cohesion.RANGE
    assert default.law.sliding_threshold is SlidingThreshold.COHESIVE
    assert float(default.piston_ramp_time) == 0.0 and float(default.piston_max_speed) == 0.0

    overridden, _ = cfgmod.load(
        compaction.CompactionConfig, path, ["piston.ramp_time=5", 'law.cohesion="range"']
    )
    assert overridden.piston.ramp_time == 5.0 and overridden.law.cohesion is Cohesion.RANGE


@pytest.mark.parametrize("key", ["ramp_time", "max_speed"])
def test_negative_piston_protocol_is_rejected_naming_the_key(key):
    """``piston.ramp_time`` and ``piston.max_speed`` must be ≥ 0: −1 is rejected with an
    InputError naming the key, from TOML and from ``make_scene``'s ``Piston``.  (Bad
    ``law.cohesion`` / ``law.sliding_threshold`` values are covered by
    tests/test_validation.py's schema test.)"""
    with pytest.raises(cdjax.InputError, match=rf"\bpiston\.{key}\b"):
        cfgmod.from_dict(compaction.CompactionConfig, {"piston": {key: -1.0}})
    with pytest.raises(cdjax.InputError, match=rf"\bpiston\.{key}\b"):
        cdjax.make_scene([[5.0, 5.0, 1.0]], box=(10.0, 10.0), piston=cdjax.Piston(height=10.0, **{key: -1.0}))


def test_a_speed_cap_below_one_steps_gain_is_rejected():
    """``max_speed`` ≤ dt·F/M (here 0.1·1/10 = 0.01 R/τ) would hold the piston below the
    speed one step of the load gives it, so the full load would never act: rejected, naming
    ``piston.max_speed``; just above it is accepted."""
    with pytest.raises(cdjax.InputError, match=r"piston\.max_speed"):
        falling_piston(max_speed=0.01)
    falling_piston(max_speed=0.0101)
