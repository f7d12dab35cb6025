"""The blocked-state criterion (cdjax.rest): unit cases on synthetic snapshots, and the
adversarial physical cases — a packing that creeps below every velocity threshold is not
blocked, a free twist at μ_n = 0 and a float32 K = 20 jitter are."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scenes import INERTIA, MASS, TWIST_ARM_DT, TWIST_ARM_LAW, twist_arm

import cdjax
from cdjax import batch, compaction, driver
from cdjax import config as cfgmod
from cdjax.measure import porosity_of_height
from cdjax.params import checked
from cdjax.rest import ContactSnapshot, FreeModes, RestConfig, RestMonitor

N = 4  # spheres of the synthetic scenes; bodies 4 (floor) and 5 (piston)
REST = RestConfig(window=100.0, piston_drift=1e-5, force_balance=0.05, contact_drift=1e-4)
RESISTED = FreeModes(sliding=False, rolling=False, twist=False, walls=False)


def key(i: int, j: int) -> int:
    return i * (N + 2) + j


def snapshot(
    t: float, travel: dict[tuple[int, int], list[float]], closed: bool = True, slide_free=()
) -> ContactSnapshot:
    """``slide_free``: the contacts (i, j) whose sliding threshold is zero."""
    keys = sorted(key(*c) for c in travel)
    by_key = {key(*c): v for c, v in travel.items()}
    return ContactSnapshot(
        time=t,
        key=np.asarray(keys, np.int64),
        travel=np.asarray([by_key[k] for k in keys], np.float32).reshape(-1, 8),
        closed=np.full(len(keys), closed),
        energy=np.zeros(N),
        speed=np.zeros(N),
        slide_free=np.isin(keys, [key(*c) for c in slide_free]),
    )


def feed(
    monitor: RestMonitor,
    t_end: float,
    travel_of_t,
    height_of_t=lambda t: 10.0 + 0 * t,
    support=1.0,
    chunk: float = 25.0,
    dt: float = 0.5,
    slide_free=(),
):
    """Run the monitor from t = 0 to ``t_end`` in chunks; returns the verdicts."""
    monitor.start(snapshot(0.0, travel_of_t(0.0), slide_free=slide_free))
    verdicts = []
    t0 = 0.0
    while t0 < t_end - 1e-9:
        times = t0 + dt * np.arange(1, round(chunk / dt) + 1)
        stress = np.zeros((len(times), 3, 3, 3))
        verdicts.append(
            monitor.update(
                times,
                height_of_t(times),
                np.full(len(times), support),
                stress,
                snapshot(times[-1], travel_of_t(times[-1]), slide_free=slide_free),
            )
        )
        t0 = times[-1]
    return verdicts


def zeros() -> list[float]:
    return [0.0] * 8


def test_window_must_be_covered_and_a_still_packing_blocks():
    m = RestMonitor(REST, N, load=1.0, free=RESISTED)
    v = feed(m, 150.0, lambda t: {(0, 1): zeros(), (1, N): zeros()})
    assert [x.blocked for x in v] == [False, False, False, True, True, True]
    assert v[3].window_start == 0.0 and v[3].time == 100.0
    assert v[2].failed(REST) == ["window not yet covered"] and not v[2].covered


def test_jitter_integrates_to_nothing_and_creep_to_its_length():
    """A contact oscillating by ±5e-3 R in sliding, and a piston ringing by ±5e-3 R with a
    period of 10 τ, are blocked; a steady slip of 2e-4 R/τ (2e-2 R per window, far below
    any velocity threshold: the old criterion's kinetic bound 1e-6 per sphere was a speed
    of 7e-4 R/τ) is not, and neither is a piston creeping 2e-5 R/τ."""

    def jitter(t):
        return {(0, 1): [0, 5e-3 * np.sin(t), 0, 0, 0, 0, 0, 0], (1, N): zeros()}

    def ringing(t):
        return 10.0 + 5e-3 * np.sin(2 * np.pi * t / 10.0)

    m = RestMonitor(REST, N, load=1.0, free=RESISTED)
    assert feed(m, 125.0, jitter, ringing)[-1].blocked

    def creep(t):
        return {(0, 1): [0, 2e-4 * t, 0, 0, 0, 0, 0, 0], (1, N): zeros()}

    m = RestMonitor(REST, N, load=1.0, free=RESISTED)
    v = feed(m, 400.0, creep)
    assert not any(x.blocked for x in v)
    assert v[-1].n_moving_contacts == 1
    np.testing.assert_allclose(v[-1].contact_drift, 2e-4, rtol=1e-3)

    m = RestMonitor(REST, N, load=1.0, free=RESISTED)
    v = feed(m, 400.0, lambda t: {(0, 1): zeros()}, lambda t: 10.0 - 2e-5 * t)
    assert not any(x.blocked for x in v)
    np.testing.assert_allclose(v[-1].piston_drift, -2e-5, rtol=0.05)


@pytest.mark.parametrize(
    ("n_contacts", "creeping", "blocked"), [(9_999, 1, False), (10_000, 1, True), (10_000, 2, False)]
)
def test_a_large_scene_allows_a_fraction_of_creeping_contacts(n_contacts, creeping, blocked):
    """Condition 3 allows floor(moving_fraction · counted contacts) contacts above
    contact_drift (10⁻⁴: none below 10⁴ contacts, where every contact must rest, as in
    the paper's scene; one of 10⁴), and the verdict names how many it allowed."""
    n = n_contacts + 1  # a chain: sphere k touches k + 1
    stride = n + 2

    def chain(t: float) -> ContactSnapshot:
        travel = np.zeros((n_contacts, 8), np.float32)
        travel[:creeping, 1] = 2e-4 * t  # slipping at twice contact_drift
        keys = np.arange(n_contacts, dtype=np.int64) * stride + np.arange(1, n_contacts + 1)
        zero = np.zeros(n)
        return ContactSnapshot(
            t, keys, travel, np.ones(n_contacts, bool), zero, zero, np.zeros(n_contacts, bool)
        )

    m = RestMonitor(REST, n, load=1.0, free=RESISTED)
    m.start(chain(0.0))
    v = None
    for t0 in np.arange(0.0, 125.0, 25.0):
        times = t0 + 0.5 * np.arange(1, 51)
        v = m.update(times, np.full(50, 10.0), np.ones(50), np.zeros((50, 3, 3, 3)), chain(times[-1]))
    assert v.n_moving_contacts == creeping and v.n_allowed_moving == n_contacts // 10_000
    assert v.blocked is blocked
    assert (v.failed(REST) == []) is blocked


def test_a_breathing_piston_blocks_once_the_porosity_is_steady_and_a_creep_never():
    """The low-load case (F_coh/(pR²) = 6 400): a packing of solid height 6.8 R under a
    piston at 87 R (E = 0.922) breathing by ±0.025 R at periods of 600 and 250 τ (≥ W: its
    drift over W is 2e-5–3e-4 R/τ) is blocked by the porosity alternative — E moves by
    ±3e-6 — but not before L = 1 000 τ.  Without the alternative it is never blocked, nor
    is a piston creeping at 2e-4 R/τ — as fast as the breathing, but steadily: E changes by
    9e-5 between the halves of L.  A still piston still blocks at W by the drift test."""
    rest = dataclasses.replace(REST, porosity_window=1000.0, porosity_change=5e-5)
    solid = 0.078 * 87.0

    def still(t):
        return {(0, 1): zeros()}

    def breathing(t):  # phases where the drift over W stays above 1.8e-5 R/τ at every chunk end
        return (
            87.0
            + 0.015 * np.sin(2 * np.pi * (t / 600.0 + 0.56))
            + 0.01 * np.sin(2 * np.pi * (t / 250.0 + 0.08))
        )

    def monitor(config: RestConfig) -> RestMonitor:
        return RestMonitor(config, N, load=1.0, free=RESISTED, solid_height=solid)

    v = feed(monitor(rest), 1500.0, still, breathing)
    first = next(x for x in v if x.blocked)
    assert 1000.0 <= first.time <= 1100.0 and abs(first.piston_drift) > rest.piston_drift
    assert abs(first.porosity_change) < 5e-6
    assert "porosity" in first.summary(rest)
    assert not any(
        x.blocked
        for x in feed(monitor(dataclasses.replace(rest, porosity_window=0.0)), 1500.0, still, breathing)
    )
    creep = feed(monitor(rest), 2000.0, still, lambda t: 87.0 - 2e-4 * t)
    assert not any(x.blocked for x in creep)
    np.testing.assert_allclose(creep[-1].porosity_change, -solid * 2e-4 * 500.0 / 86.7**2, rtol=0.05)
    assert "porosity" in creep[-1].failed(rest)[0]
    assert feed(monitor(rest), 150.0, still)[3].blocked  # at W, by the drift test


def test_unsupported_piston_and_lost_contacts_are_not_blocked():
    m = RestMonitor(REST, N, load=1.0, free=RESISTED)
    assert not feed(m, 200.0, lambda t: {(0, 1): zeros()}, support=0.9)[-1].blocked
    m = RestMonitor(REST, N, load=1.0, free=RESISTED)
    v = feed(m, 200.0, lambda t: {(0, 1): zeros(), (2, 3): zeros()} if t < 120 else {(0, 1): zeros()})
    assert v[3].blocked and not v[4].blocked  # the contact 2–3 opened at t = 120
    assert v[4].contact_drift == np.inf


def test_free_modes_are_left_out_and_reported():
    """Rolling at μ_t = 0 is free: a sphere that keeps swinging in it (and its knocks on
    a neighbour: sliding) does not stop the rest; with μ_t > 0 the same motion does."""

    def swing(t):
        return {
            (0, 1): [0, 0, 0, 0, 0.01 * t, 0, 0, 0],  # sphere 0 rolls on 1
            (0, 2): [0, 0.001 * t, 0, 0, 0, 0, 0, 0],  # and slides on 2
            (1, N): zeros(),
            (2, N): zeros(),
        }

    free = dataclasses.replace(RESISTED, rolling=True)
    v = feed(RestMonitor(REST, N, load=1.0, free=free), 150.0, swing)
    assert v[-1].blocked and v[-1].n_free_spheres >= 1
    v = feed(RestMonitor(REST, N, load=1.0, free=RESISTED), 150.0, swing)
    assert not v[-1].blocked and v[-1].n_moving_contacts == 2


def test_a_ramped_load_blocks_only_on_a_window_after_the_ramp():
    """With ``piston.ramp_time`` T = 60 τ a still, supported packing is not blocked on a
    window that starts before T (it may not have felt the full load yet): the first
    blocked verdict is the first window starting at or after T, at t = T + W = 160 τ
    (against t = 100 τ without a ramp)."""
    still = lambda t: {(0, 1): zeros(), (1, N): zeros()}  # noqa: E731
    plain = feed(RestMonitor(REST, N, load=1.0, free=RESISTED), 200.0, still)
    ramped = feed(RestMonitor(REST, N, load=1.0, free=RESISTED, ramp_time=60.0), 200.0, still)
    first = [next(v.time for v in run if v.blocked) for run in (plain, ramped)]
    assert first == [100.0, 175.0]  # chunk ends every 25 τ: the first at or after 160
    assert all(v.window_start >= 60.0 for v in ramped if v.blocked)


def test_slip_at_a_tensile_contact_is_free_under_the_compressive_coulomb_limit():
    """Under ``law.sliding_threshold = "compressive"`` a tensile contact (Λ ≤ P_coh) has
    no sliding threshold: a steady slip there is a free mode (left out, reported), while
    at a contact marked resisted the same slip stops the rest."""

    def slip(t):
        return {(0, 1): [0, 1e-3 * t, 0, 0, 0, 0, 0, 0], (1, N): zeros()}

    free = feed(RestMonitor(REST, N, load=1.0, free=RESISTED), 150.0, slip, slide_free=[(0, 1)])
    assert free[-1].blocked and free[-1].n_free_spheres >= 1
    resisted = feed(RestMonitor(REST, N, load=1.0, free=RESISTED), 150.0, slip)
    assert not resisted[-1].blocked and resisted[-1].n_moving_contacts == 1


def test_monitor_memory_round_trips():
    def creep(t):
        return {(0, 1): [0, 1e-5 * t, 0, 0, 0, 0, 0, 0], (1, N): zeros()}

    a = RestMonitor(REST, N, load=1.0, free=RESISTED)
    feed(a, 100.0, creep)
    b = RestMonitor(REST, N, load=1.0, free=RESISTED)
    b.restore(a.to_arrays())
    times = 100.0 + 0.5 * np.arange(1, 51)
    args = (times, np.full(50, 10.0), np.ones(50), np.zeros((50, 3, 3, 3)), snapshot(125.0, creep(125.0)))
    va, vb = dataclasses.asdict(a.update(*args)), dataclasses.asdict(b.update(*args))
    for name, value in va.items():
        np.testing.assert_array_equal(value, vb[name], err_msg=name)


def test_bad_thresholds_are_rejected():
    with pytest.raises(cdjax.InputError, match=r"rest\.contact_drift"):
        checked(RestConfig(contact_drift=0.0), "rest")


# -- the physical cases -------------------------------------------------------------------


def _run(model, state, rest: RestConfig, chunk: int = 250):
    progress = driver.scenes_of([driver.Progress()])
    config = compaction.CompactionConfig(rest=rest, output=driver.OutputConfig(chunk=chunk))
    _, progress = driver.run(config, batch.stack([model]), batch.stack([state]), progress)
    return progress.scenes[0]


def test_a_slow_steady_slip_is_never_blocked():
    """A sphere pressed on the floor (external force 1 and cohesion 1: λ = 2) is pushed
    sideways by exactly the sliding threshold μλ = 0.6 and set sliding at 2e-4 R/τ:
    nothing accelerates or stops it, it creeps at constant speed, with a kinetic energy
    (8e-8) far below the old criterion's bound (1e-6 per sphere).  Over every window it
    slides 0.02 R: never blocked."""
    v0 = 2e-4
    model, state = cdjax.make_scene(
        [[5.0, 5.0, 1.0]],
        box=(10.0, 10.0),
        velocities=[[v0, 0.0, 0.0]],
        external_force=[[0.6, 0.0, -1.0]],
        law=cdjax.ContactLaw(mu=0.3, mu_t=1.0, mu_n=1.0, f_coh=1.0),
        solver=cdjax.SolverOptions(dt=0.1, iterations=50),
    )
    p = _run(model, state, dataclasses.replace(REST, max_time=500.0))
    assert p.finished and not p.blocked
    assert p.verdict.n_moving_contacts == 1
    np.testing.assert_allclose(p.verdict.contact_drift, v0, rtol=0.05)
    assert 0.5 * np.asarray(p.series.kinetic_energy)[-1] < 1e-7


def test_a_free_twist_is_blocked_and_reported():
    """The μ_n = 0 arm of test_measure: the pair turns for ever about the floor's normal,
    the carried sphere's centre moving at 0.07 R/τ — and the packing is blocked (nothing
    but the free twist moves), with the spinning spheres and their energy reported."""
    w = 0.05
    model, state = cdjax.make_scene(
        **twist_arm(w), law=cdjax.ContactLaw(**TWIST_ARM_LAW), solver=cdjax.SolverOptions(dt=TWIST_ARM_DT)
    )
    p = _run(model, state, dataclasses.replace(REST, window=50.0, max_time=500.0), chunk=500)
    assert p.blocked and p.verdict.time == pytest.approx(50.0)
    assert p.verdict.n_free_spheres == 1  # the one with the twisting contact
    assert p.verdict.n_moving_spheres == 2  # and the one it carries
    # translation of the carried one, m(√2 w)²/2, and both spins, I w²/2 each
    np.testing.assert_allclose(p.verdict.moving_energy, (MASS + INERTIA) * w**2, rtol=0.05)


@pytest.mark.slow
def test_a_float32_jittering_packing_blocks_soon_after_its_porosity_froze():
    """float32 at K = 20: the velocities never settle (the piston's support jitters from
    step to step), yet the compaction is blocked within W + 50 τ of the time its porosity
    came within 1e-4 of its value 300 τ after the stop, and does not move in those 300 τ."""
    data = {
        "scene": {"n_particles": 60, "box": [8.0, 8.0], "seed": 2},
        "solver": {"dtype": "float32", "iterations": 20, "acceleration": "nesterov"},
        "rest": {"max_time": 3000.0},
        "output": {"chunk": 250},
    }
    config = cfgmod.from_dict(compaction.CompactionConfig, data)
    model, state = compaction.build(config)
    state, p = compaction.run(config, model, state, compaction.Progress())
    assert p.blocked
    state, info = cdjax.advance(model, state, round(300.0 / float(model.solver.dt)))  # no monitor
    assert np.std(np.asarray(info.piston_support)) / config.load > 1e-3  # it does jitter
    e_final = float(porosity_of_height(model, np.asarray(info.piston_height)[-1]))
    series = p.series.arrays()
    frozen = series["time"][np.flatnonzero(np.abs(series["porosity"] - e_final) >= 1e-4)[-1] + 1]
    assert p.verdict.time - frozen <= config.rest.window + 50.0
    assert abs(e_final - series["porosity"][-1]) < 1e-4
