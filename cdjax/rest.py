"""The blocked-state criterion: when has the piston come to rest on a packing that no
longer moves?

The paper ends a compaction "when the system reaches a blocked state, i.e. when the
piston comes to rest".  A fixed-iteration solver never brings velocities to zero: in
float32 at K = 20 they jitter at 10⁻⁴–10⁻³ R/τ, the heavy piston rings on the springy
packing with a period of ~200 τ, and at μ_n = 0 (μ_t = 0) spheres turn (swing) for ever
in the dissipation-free twist (rolling) mode.  None of these moves the packing.  A
criterion on instantaneous velocities or energies therefore fires late, by chance, or
never (experiments/results/rest/README.md).  This one tests *net changes over a window*
[t − W, t], which integrate a jitter or a ringing to about zero and a real slip or creep
to its length:

1. **piston at rest**: its drift, the net displacement 2·(mean height over the second
   half of the window − mean over the first half) per unit time, below ``piston_drift``
   — the creep speed for a steady creep, and insensitive to an oscillation much faster
   than W;
   — *or* **porosity steady**: over the longer ``porosity_window`` L (1 000 τ), the
   porosity of Eq. (5) the piston height implies, E = 1 − V_grains/(Lx·Ly·h), changed by
   less than ``porosity_change`` between the means over its two halves.  A packing far
   from the paper's load can keep a collective breathing of the piston (at F_coh/(pR²) =
   6 400: ±0.02 R at periods of 200–1 000 τ ≥ W, undamped: experiments/rest_low_load.py)
   whose drift over W stays above any absolute ``piston_drift``; in porosity — the
   scene's own scale (height and solid fraction) and the quantity a run reports — it is
   ±2e-5.  Before L of steady porosity has passed this alternative cannot fire, so a
   scene that blocks within L of its start, or by the drift test, stops as before.  It
   also passes a steady creep v with (1 − E)·v·(L/2)/h < ``porosity_change``: the
   creep that changes E by less than 1e-4 over L (at E = 0.92, h = 87 R: 1e-4 R/τ; at
   E = 0.6, h = 20 R: 5e-6 R/τ) — slow in the unit a run reports.
2. **piston carried**: the time-averaged support force within ``force_balance``·F of
   the load F (by the piston's momentum balance, this bounds its velocity change over
   the window by ``force_balance``·F·W/M);
3. **no contact creeps**: at every closed contact (gap < d_coh, or a normal impulse) the
   net relative motion accumulated over the window (:attr:`cdjax.model.ContactSet.travel`:
   normal opening, sliding, rolling, twist), counting only the modes that the law
   resists, is small.  A contact that was closed at the window's start and is
   gone at its end has moved.  As a rate: the largest net motion over the window divided
   by its length is below ``contact_drift`` — at all but ``moving_fraction`` (10⁻⁴) of
   the counted contacts, rounded down: every contact below 10⁴ of them (N ≲ 4 000, the
   paper's scene), while a scene of 10⁵ spheres does not wait for its slowest few
   contacts (an extreme value that grows with N: 9 of 146 000 crept at 1e-4–2e-4 R/τ
   for 400 τ after the porosity of a 64 960-sphere scene froze).

**Free modes.** A mode whose threshold is zero (twist at μ_n = 0, rolling at μ_t = 0,
sliding at μ = 0, and every friction mode at a frictionless wall) dissipates nothing: a
sphere in it keeps turning, swinging or orbiting, and knocks its neighbours now and then
without ever moving the piston (measured: at (μ_t, μ_n) = (0, 0) such knocks slide
contacts by 0.1–0.5 R every ~50 τ for thousands of τ after the porosity froze).  A sphere
whose contacts moved by more than ``contact_drift``·W in a free mode, or a sphere with no
closed contact at all, is *free*; its contacts are left out of condition 3.  The verdict
reports how many spheres are free and their kinetic energy: what still moves.

The monitor is host-side numpy.  It is fed a :class:`ContactSnapshot` of the scene after
every chunk of steps, and the chunk's per-step piston height and support; it decides at
chunk ends, so a run stops at the first chunk end whose window [t − W, t] passes.  Its
whole memory is :meth:`RestMonitor.to_arrays` (checkpoints restore it exactly).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

import numpy as np

from cdjax.laws import carried_cohesion
from cdjax.measure import solid_height
from cdjax.model import Model, State, empty_key
from cdjax.params import NON_NEGATIVE, POSITIVE, UNIT, Cohesion, Param, SlidingThreshold

#: Columns of :attr:`cdjax.model.ContactSet.travel`.
NORMAL, SLIDING, ROLLING, TWIST = slice(0, 1), slice(1, 4), slice(4, 7), slice(7, 8)


@dataclasses.dataclass(frozen=True)
class RestConfig:
    """Thresholds of the blocked-state criterion (module docstring)."""

    window: float = Param(100.0, "τ", "window W the criterion must hold over", interval=POSITIVE).field()
    piston_drift: float = Param(
        1e-5, "R/τ", "largest net piston displacement over the window, divided by W", interval=POSITIVE
    ).field()
    porosity_window: float = Param(
        1000.0,
        "τ",
        "window L of the porosity-steady alternative to the piston drift (0: no alternative)",
        interval=NON_NEGATIVE,
    ).field()
    porosity_change: float = Param(
        5e-5,
        "-",
        "largest |change of the porosity| between the halves of L (half-window means)",
        interval=POSITIVE,
    ).field()
    force_balance: float = Param(
        0.05, "-", "largest |time-averaged piston support − F|/F over the window", interval=POSITIVE
    ).field()
    contact_drift: float = Param(
        1e-4,
        "R/τ",
        "largest net relative motion of a closed contact over the window, divided by W",
        interval=POSITIVE,
    ).field()
    moving_fraction: float = Param(
        1e-4,
        "-",
        "the contact test allows floor(this × counted closed contacts) of them above contact_drift "
        "(0 below 10⁴ contacts, i.e. N ≲ 4 000: every contact must rest; a large scene otherwise "
        "waits for the slowest of ~10⁵ contacts)",
        interval=UNIT,
    ).field()
    max_time: float = Param(
        20000.0, "τ", 'give up (reported "not blocked") after this simulated time', interval=POSITIVE
    ).field()


@dataclasses.dataclass(frozen=True)
class FreeModes:
    """Which relative-motion modes a scene's law leaves unresisted (zero threshold).

    ``walls``: the floor and piston contacts have no friction (``wall_friction`` off),
    so all three friction modes are free there.
    """

    sliding: bool
    rolling: bool
    twist: bool
    walls: bool

    @classmethod
    def of(cls, model: Model) -> FreeModes:
        law = model.law

        def zero(x: Any) -> bool:
            return bool(np.all(np.asarray(x) == 0))

        return cls(
            sliding=zero(law.mu),
            rolling=zero(law.mu_t),
            twist=zero(law.mu_n),
            walls=not model.law.wall_friction,
        )


@dataclasses.dataclass(frozen=True)
class ContactSnapshot:
    """A scene's contacts at one time (host copy), as the criterion needs them.

    Attributes:
      time: simulated time, in τ.
      key: (M,) sorted keys of the contacts in the set (gap < margin).
      travel: (M, 8) their accumulated relative motion, in R (float32 suffices: it is
        compared over a window, to 10⁻³ R).
      closed: (M,) carrying a force: a positive normal impulse, or cohesion (the range
        law: gap < d_coh; the bond law: a bond).
      slide_free: (M,) the sliding mode has a zero threshold at this contact (a tensile
        contact under ``law.sliding_threshold = "compressive"``).
      energy: (N,) kinetic energy of each sphere, in F_coh·R.
      speed: (N,) max(|v|, R|ω|) of each sphere, in R/τ.
    """

    time: float
    key: np.ndarray
    travel: np.ndarray
    closed: np.ndarray
    energy: np.ndarray
    speed: np.ndarray
    slide_free: np.ndarray

    @classmethod
    def of(cls, model: Model, state: State, time: float) -> ContactSnapshot:
        """The snapshot of one scene's (host or device) state at ``time``."""
        c = state.contacts
        key = np.asarray(c.key)
        valid = key != empty_key(key.dtype)
        excluded = np.asarray(c.excluded)
        cohesion = np.zeros_like(excluded) if c.cohesion is None else np.asarray(c.cohesion)
        if model.law.cohesion == Cohesion.BOND:
            f_coh, dt = (float(np.asarray(x)) for x in (model.law.f_coh, model.solver.dt))
            closed = (excluded > 0) | carried_cohesion(cohesion, f_coh, dt, model.solver.smoothing)
        else:
            closed = (np.asarray(c.gap) < float(np.asarray(model.law.d_coh))) | (excluded > 0)
        slide_free = np.zeros_like(closed)
        if model.law.sliding_threshold == SlidingThreshold.COMPRESSIVE:
            slide_free = excluded <= cohesion
        inv_m, inv_i = np.asarray(model.inv_mass), np.asarray(model.inv_inertia)
        v, w = np.asarray(state.velocity), np.asarray(state.angular_velocity)
        energy = 0.5 * (np.sum(v**2, -1) / inv_m + np.sum(w**2, -1) / inv_i)
        speed = np.maximum(np.linalg.norm(v, axis=-1), np.asarray(model.radius) * np.linalg.norm(w, axis=-1))
        return cls(
            time=float(time),
            key=key[valid].astype(np.int64),
            travel=np.asarray(c.travel)[valid].astype(np.float32),
            closed=closed[valid],
            energy=energy,
            speed=speed,
            slide_free=slide_free[valid],
        )


@dataclasses.dataclass(frozen=True)
class Verdict:
    """What the criterion found over the window [``window_start``, ``time``] (τ).

    Attributes:
      covered: the run is at least one window long (else nothing was tested).
      blocked: all three conditions hold, over a window that starts after the load
        ramp (``piston.ramp_time``).
      piston_drift: net piston displacement over the window per unit time, in R/τ
        (condition 1).
      support_error: time-averaged support / F − 1 (condition 2).
      contact_drift: largest net motion of a counted closed contact in a resisted mode
        over the window per unit time, in R/τ (condition 3; ``inf`` if a closed contact
        was lost).
      n_moving_contacts: counted contacts above ``contact_drift`` (lost ones included).
      n_allowed_moving: how many of them condition 3 allows (``moving_fraction``).
      n_free_spheres: spheres in a free mode or without a closed contact (not counted).
      free_energy: their kinetic energy at ``time``, in F_coh·R.
      n_moving_spheres: spheres faster than ``contact_drift`` at ``time`` (by |v| or
        R|ω|): in a blocked state, the ones in a free mode or carried by one.
      moving_energy: their kinetic energy, in F_coh·R.
      stress: (3, 3, 3) mean of σ, σ⁺, σ⁻ over the window's steps, in F_coh/R² (the
        blocked state's stress: one step's forces jitter with a finite K).
      porosity_change: mean porosity over the second half of the porosity window minus
        the mean over its first half (condition 1's alternative; ``inf`` until the run is
        one porosity window long after its load ramp, or without the scene's solid height).
    """

    time: float
    window_start: float
    covered: bool
    blocked: bool
    piston_drift: float
    support_error: float
    contact_drift: float
    n_moving_contacts: int
    n_free_spheres: int
    free_energy: float
    n_moving_spheres: int
    moving_energy: float
    stress: np.ndarray
    porosity_change: float = math.inf
    n_allowed_moving: int = 0

    def piston_at_rest(self, config: RestConfig) -> bool:
        """Condition 1: the piston's drift is small, or the porosity is steady."""
        steady = config.porosity_window > 0 and abs(self.porosity_change) < config.porosity_change
        return abs(self.piston_drift) < config.piston_drift or steady

    def failed(self, config: RestConfig) -> list[str]:
        """The conditions that do not hold, in words (empty when blocked)."""
        if not self.covered:
            return ["window not yet covered"]
        out = []
        if not self.piston_at_rest(config):
            change = self.porosity_change
            steady = f", porosity {change:+.1e} over L" if math.isfinite(change) else ""
            out.append(f"piston drifts {self.piston_drift:+.1e} R/τ{steady}")
        if not abs(self.support_error) < config.force_balance:
            out.append(f"support off F by {self.support_error:+.1e}")
        if self.n_moving_contacts > self.n_allowed_moving:
            allowed = f", {self.n_allowed_moving} allowed" if self.n_allowed_moving else ""
            out.append(f"{self.n_moving_contacts} contacts move (max {self.contact_drift:.1e} R/τ{allowed})")
        return out

    def summary(self, config: RestConfig) -> str:
        """One line: why the run stopped (or what still fails), and what still moves."""
        failed = "; ".join(self.failed(config))
        head = "blocked" if self.blocked else f"not blocked: {failed}"
        change = self.porosity_change
        steady = f"porosity {change:+.1e} over L, " if math.isfinite(change) else ""
        return (
            f"{head} over [{self.window_start:.0f}, {self.time:.0f}] τ (piston {self.piston_drift:+.1e} R/τ, "
            f"{steady}"
            f"support/F − 1 {self.support_error:+.1e}, contacts ≤ {self.contact_drift:.1e} R/τ); "
            f"still moving: {self.n_moving_spheres} spheres, E_kin {self.moving_energy:.1e} F_coh·R "
            f"({self.n_free_spheres} in a free mode or without contact)"
        )


def _net_motion(start: ContactSnapshot, end: ContactSnapshot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per contact of ``end`` its travel over [start, end], and which ones count (closed at
    either time); and the keys of contacts closed at ``start`` and gone at ``end``."""
    pos = np.clip(np.searchsorted(start.key, end.key), 0, max(len(start.key) - 1, 0))
    found = (start.key[pos] == end.key) if len(start.key) else np.zeros(len(end.key), bool)
    before = np.where(found[:, None], start.travel[pos] if len(start.key) else 0.0, 0.0)
    net = end.travel.astype(np.float64) - before
    considered = end.closed | (found & (start.closed[pos] if len(start.key) else False))
    back = np.clip(np.searchsorted(end.key, start.key), 0, max(len(end.key) - 1, 0))
    kept = (end.key[back] == start.key) if len(end.key) else np.zeros(len(start.key), bool)
    return net, considered, start.key[start.closed & ~kept]


@dataclasses.dataclass
class RestMonitor:
    """The criterion's state for one scene (module docstring): recent snapshots and the
    piston's per-step height and support since the oldest of them.

    Build it with :meth:`for_model`; feed it with :meth:`start` once, then
    :meth:`update` after every chunk.
    """

    config: RestConfig
    n_spheres: int
    load: float
    free: FreeModes
    ramp_time: float = 0.0
    #: V_grains/(Lx·Ly) in R: E = 1 − solid_height/h (Eq. 5); NaN: no porosity test
    solid_height: float = math.nan
    snapshots: list[ContactSnapshot] = dataclasses.field(default_factory=list)
    piston_time: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    piston_height: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    piston_support: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    # per chunk between consecutive snapshots: the sum of the steps' stress, and steps
    stress_sum: list[np.ndarray] = dataclasses.field(default_factory=list)
    stress_steps: list[int] = dataclasses.field(default_factory=list)

    @classmethod
    def for_model(cls, config: RestConfig, model: Model) -> RestMonitor:
        """A monitor for a scene of ``model`` (one scene, not a stacked batch)."""
        return cls(
            config,
            model.n_spheres,
            float(np.asarray(model.piston_load)),
            FreeModes.of(model),
            float(np.asarray(model.piston_ramp_time)),
            float(np.asarray(solid_height(model))),
        )

    def start(self, snapshot: ContactSnapshot) -> None:
        """The scene at the start of the run (or of a continuation)."""
        self.snapshots = [snapshot]
        self.stress_sum, self.stress_steps = [], []

    def update(
        self,
        times: np.ndarray,
        height: np.ndarray,
        support: np.ndarray,
        stress: np.ndarray,
        snapshot: ContactSnapshot,
    ) -> Verdict:
        """Feed one chunk: per-step ``times`` (τ, the end of each step), piston ``height``
        (R), ``support`` (F_coh) and ``stress`` ((n, 3, 3, 3), :attr:`StepInfo.stress`),
        and the snapshot at its end; returns the verdict over the window ending there."""
        if not self.snapshots:
            raise RuntimeError("RestMonitor.update before start: feed the run's initial snapshot first.")
        self.piston_time = np.concatenate([self.piston_time, np.asarray(times, float)])
        self.piston_height = np.concatenate([self.piston_height, np.asarray(height, float)])
        self.piston_support = np.concatenate([self.piston_support, np.asarray(support, float)])
        self.stress_sum.append(np.sum(np.asarray(stress, float), axis=0))
        self.stress_steps.append(len(times))
        self.snapshots.append(snapshot)
        t = snapshot.time
        older = [k for k, s in enumerate(self.snapshots) if s.time <= t - self.config.window + 1e-9]
        if not older:
            return self._verdict_without_window(snapshot)
        first = older[-1]
        self.snapshots = self.snapshots[first:]
        self.stress_sum, self.stress_steps = self.stress_sum[first:], self.stress_steps[first:]
        # the piston samples of the window, and of the porosity window: from the last one at
        # or before t − L (times are sorted: each chunk's steps follow the last)
        times = self.piston_time
        kept = int(np.searchsorted(times, self.snapshots[0].time + 1e-9, side="right"))
        if self.config.porosity_window > 0 and not math.isnan(self.solid_height):
            at_l = int(np.searchsorted(times, t - self.config.porosity_window + 1e-9, "right")) - 1
            kept = min(kept, max(at_l, 0))
        self.piston_time, self.piston_height, self.piston_support = (
            a[kept:] for a in (self.piston_time, self.piston_height, self.piston_support)
        )
        return self._verdict(self.snapshots[0], snapshot)

    def _verdict_without_window(self, end: ContactSnapshot) -> Verdict:
        return Verdict(
            time=end.time,
            window_start=self.snapshots[0].time,
            covered=False,
            blocked=False,
            piston_drift=math.inf,
            support_error=math.inf,
            contact_drift=math.inf,
            n_moving_contacts=0,
            n_free_spheres=0,
            free_energy=0.0,
            **self._moving(end),
            stress=self.mean_stress(),
        )

    def _moving(self, end: ContactSnapshot) -> dict[str, Any]:
        fast = end.speed > self.config.contact_drift
        return {"n_moving_spheres": int(np.sum(fast)), "moving_energy": float(np.sum(end.energy[fast]))}

    def mean_stress(self) -> np.ndarray:
        """(3, 3, 3) mean σ, σ⁺, σ⁻ over the steps since the oldest snapshot kept."""
        steps = sum(self.stress_steps)
        return np.sum(self.stress_sum, axis=0) / steps if steps else np.full((3, 3, 3), np.nan)

    def _verdict(self, start: ContactSnapshot, end: ContactSnapshot) -> Verdict:
        cfg, n = self.config, self.n_spheres
        short = self.piston_time > start.time + 1e-9
        h = self.piston_height[short]
        half = len(h) // 2
        span = end.time - start.time
        drift = 2.0 * (float(np.mean(h[half:])) - float(np.mean(h[:half]))) / span if half else math.inf
        support_error = float(np.mean(self.piston_support[short])) / self.load - 1.0 if self.load > 0 else 0.0

        net, considered, lost = _net_motion(start, end)
        n_bodies = n + 2
        i, j = end.key // n_bodies, end.key % n_bodies
        wall = j >= n
        normal = np.abs(net[:, NORMAL][:, 0])
        modes = {
            "sliding": np.linalg.norm(net[:, SLIDING], axis=1),
            "rolling": np.linalg.norm(net[:, ROLLING], axis=1),
            "twist": np.abs(net[:, TWIST][:, 0]),
        }
        resisted = normal.copy()
        in_free_mode = np.zeros(len(net))
        for name, magnitude in modes.items():
            free = wall & self.free.walls if not getattr(self.free, name) else np.ones(len(net), bool)
            if name == "sliding":
                free = free | end.slide_free
            resisted = np.where(free, resisted, np.maximum(resisted, magnitude))
            in_free_mode = np.where(free, np.maximum(in_free_mode, magnitude), in_free_mode)
        # a sphere with no closed contact at either end of the window is free (one that
        # lost its contacts in the window has moved: its lost contacts count)
        free_sphere = np.ones(n, bool)
        for keys in (end.key[considered], start.key[start.closed]):
            a, b = keys // n_bodies, keys % n_bodies
            free_sphere[a] = False
            free_sphere[b[b < n]] = False
        limit = cfg.contact_drift * span
        swinging = considered & (in_free_mode > limit)
        free_sphere[i[swinging]] = True
        free_sphere[j[swinging & ~wall]] = True

        counted = considered & ~free_sphere[i] & ~(~wall & free_sphere[np.minimum(j, n - 1)])
        moving = counted & (resisted > limit)
        li, lj = lost // n_bodies, lost % n_bodies
        lost_counted = ~free_sphere[li] & ~((lj < n) & free_sphere[np.minimum(lj, n - 1)])
        n_moving = int(np.sum(moving) + np.sum(lost_counted))
        contact_drift = float(np.max(resisted[counted], initial=0.0)) / span
        if np.any(lost_counted):
            contact_drift = math.inf
        loaded = start.time >= self.ramp_time - 1e-9  # the whole window under the full load
        verdict = Verdict(
            time=end.time,
            window_start=start.time,
            covered=True,
            blocked=False,
            piston_drift=drift,
            support_error=support_error,
            contact_drift=contact_drift,
            n_moving_contacts=n_moving,
            n_free_spheres=int(np.sum(free_sphere)),
            free_energy=float(np.sum(end.energy[free_sphere])),
            **self._moving(end),
            stress=self.mean_stress(),
            porosity_change=self._porosity_change(end.time),
            n_allowed_moving=math.floor(cfg.moving_fraction * int(np.sum(counted))),
        )
        at_rest = verdict.piston_at_rest(cfg) and abs(support_error) < cfg.force_balance
        return dataclasses.replace(
            verdict, blocked=bool(loaded and at_rest and n_moving <= verdict.n_allowed_moving)
        )

    def _porosity_change(self, t: float) -> float:
        """Mean E over the second half of [t − L, t] minus the mean over its first half
        (``inf`` before the run has been one L long under the full load)."""
        window = self.config.porosity_window
        times = self.piston_time
        covered = len(times) and times[0] <= t - window + 1e-9 and t - window >= self.ramp_time - 1e-9
        if window <= 0 or not covered or math.isnan(self.solid_height):
            return math.inf
        porosity = 1.0 - self.solid_height / self.piston_height[times > t - window + 1e-9]
        half = len(porosity) // 2
        return float(np.mean(porosity[half:]) - np.mean(porosity[:half])) if half else math.inf

    # -- checkpoints --------------------------------------------------------------

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The monitor's memory as flat arrays (see :meth:`restore`)."""
        s = self.snapshots
        return {
            "snapshot_time": np.array([x.time for x in s], float),
            "snapshot_size": np.array([len(x.key) for x in s], np.int64),
            "snapshot_key": np.concatenate([x.key for x in s]) if s else np.zeros(0, np.int64),
            "snapshot_travel": np.concatenate([x.travel for x in s]) if s else np.zeros((0, 8), np.float32),
            "snapshot_closed": np.concatenate([x.closed for x in s]) if s else np.zeros(0, bool),
            "snapshot_slide_free": np.concatenate([x.slide_free for x in s]) if s else np.zeros(0, bool),
            "snapshot_energy": np.stack([x.energy for x in s]) if s else np.zeros((0, self.n_spheres)),
            "snapshot_speed": np.stack([x.speed for x in s]) if s else np.zeros((0, self.n_spheres)),
            "piston_time": self.piston_time,
            "piston_height": self.piston_height,
            "piston_support": self.piston_support,
            "stress_sum": np.asarray(self.stress_sum, float).reshape(-1, 3, 3, 3),
            "stress_steps": np.asarray(self.stress_steps, np.int64),
        }

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        """Set the memory from :meth:`to_arrays`' output."""
        bounds = np.concatenate([[0], np.cumsum(arrays["snapshot_size"])]).astype(int)
        self.snapshots = [
            ContactSnapshot(
                time=float(arrays["snapshot_time"][k]),
                key=np.asarray(arrays["snapshot_key"][a:b], np.int64),
                travel=np.asarray(arrays["snapshot_travel"][a:b], np.float32),
                closed=np.asarray(arrays["snapshot_closed"][a:b], bool),
                # checkpoints from before the compressive threshold: no free slip
                slide_free=np.asarray(arrays.get("snapshot_slide_free", np.zeros(b, bool))[a:b], bool),
                energy=np.asarray(arrays["snapshot_energy"][k]),
                speed=np.asarray(arrays["snapshot_speed"][k]),
            )
            for k, (a, b) in enumerate(itertools.pairwise(bounds))
        ]
        self.piston_time = np.asarray(arrays["piston_time"], float)
        self.piston_height = np.asarray(arrays["piston_height"], float)
        self.piston_support = np.asarray(arrays["piston_support"], float)
        self.stress_sum = list(np.asarray(arrays["stress_sum"], float))
        self.stress_steps = [int(n) for n in arrays["stress_steps"]]
