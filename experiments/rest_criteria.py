"""The two rest criteria on one trajectory: when does each call the packing blocked?

    python experiments/rest_criteria.py [--only NAME ...]

Each case is one compaction (single-run path, ``configs/paper.toml``, the scene and solver
of ``configs/fig5.toml``: K = 20
Nesterov, dt = 0.1 τ, every constraint row built as in the sweep) whose step infos feed
two :class:`cdjax.compaction.RestMonitor` at once: ``rest.energy = "translational"`` (the
default) and ``"contacts"`` (the kinetic energy of the relative motion at the contacts,
twist excluded, plus free spheres' translation), the other bounds those of fig5.toml.
The same trajectory for both, so the difference is the criterion's alone.  A case ends
when both have fired, or ``AFTER`` τ after one fired without the other, or at
``rest.max_time``.  For each criterion: the time it fired, and the porosity, σ_zz⁺ and
piston height then.

Cases: the small scene (N = 300, 12R × 12R) at (0, 0), seeds 0–3, and the paper's scene
at the three (μ_t, μ_n, seed) of the Fig. 5 sweep that ran to the 6000 τ cut in the twist
mode (``experiments/results/fig5/README.md``): (0, 0, 3), (1, 0, 0), (0.5, 0, 1).  A rerun
on this path need not enter the same mode (the dynamics are chaotic; the sweep's batched
program rounds differently).

Results: experiments/results/rest_criteria/summary.json (each case saved when done).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import benchlib  # (first: XLA CPU devices)
import jax

import cdjax
from cdjax import compaction
from cdjax import config as cfgmod

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "rest_criteria"
SMALL = ["scene.n_particles=300", "scene.box=[12.0, 12.0]", "piston.mass=230.4"]
#: name → (overrides of configs/paper.toml, μ_t, μ_n, seed)
CASES: dict[str, tuple[list[str], float, float, int]] = {
    **{f"small_00_seed{s}": (SMALL, 0.0, 0.0, s) for s in range(4)},
    "paper_00_seed3": ([], 0.0, 0.0, 3),
    "paper_10_seed0": ([], 1.0, 0.0, 0),
    "paper_0.5_0_seed1": ([], 0.5, 0.0, 1),
}
CRITERIA = ("translational", "contacts")
AFTER = 1000.0  # τ to run on after one criterion fired, waiting for the other
CHUNK = 500


def run_case(name: str) -> dict:
    overrides, mu_t, mu_n, seed = CASES[name]
    config, _ = cfgmod.load(
        compaction.CompactionConfig,
        ROOT / "configs" / "paper.toml",  # (the scene and solver of fig5.toml)
        [*overrides, f"law.mu_t={mu_t}", f"law.mu_n={mu_n}", f"scene.seed={seed}", "rest.max_time=6000.0"],
    )
    model, state = compaction.build(config, rows=cdjax.Rows())
    dt = float(model.dt)
    monitors = {
        c: compaction.RestMonitor(
            dataclasses.replace(config.rest, energy=c), config.scene.n_particles, dt, config.load
        )
        for c in CRITERIA
    }
    fired: dict[str, dict] = {}
    t0 = time.perf_counter()
    while True:
        state, info = cdjax.advance(model, state, CHUNK)
        t = float(state.time)
        m = compaction.measurements(model, state, config.piston.pressure)
        for c, mon in monitors.items():
            if c not in fired and mon.update(t, info):
                fired[c] = {"time": t, **m}
        n = config.scene.n_particles
        print(
            f"  {name}: t = {t:.0f} τ, h = {m['piston_height']:.3f} R, E = {m['porosity']:.4f}, "
            f"E_trans/N = {float(info.translational_energy[-1]) / n:.2e}, "
            f"E_contacts/N = {float(info.contact_energy[-1]) / n:.2e}, fired {sorted(fired)}, "
            f"{CHUNK / (time.perf_counter() - t0) * (t / dt / CHUNK):.0f} steps/s",
            flush=True,
        )
        first = min((f["time"] for f in fired.values()), default=None)
        if (
            len(fired) == len(CRITERIA)
            or t >= config.rest.max_time
            or (first is not None and t - first >= AFTER)
        ):
            break
    return {
        "mu_t": mu_t,
        "mu_n": mu_n,
        "seed": seed,
        "n_particles": config.scene.n_particles,
        "fired": {c: fired.get(c) for c in CRITERIA},
        "ran_to": t,
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="*", choices=sorted(CASES))
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / "summary.json"
    data = benchlib.read_json(path, {})
    data.setdefault(
        "meta",
        {"machine": benchlib.machine(), "jax_version": jax.__version__, "config": "configs/paper.toml"},
    )
    for name in args.only or list(CASES):
        if name in data:
            continue
        data[name] = run_case(name)
        benchlib.write_json(path, data)
        f = data[name]["fired"]
        print(
            name,
            {c: None if v is None else (v["time"], round(v["porosity"], 5)) for c, v in f.items()},
            flush=True,
        )


if __name__ == "__main__":
    main()
