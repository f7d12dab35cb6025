"""Why a sweep scene does not block: the spheres that keep moving, and how.

    python experiments/diagnose_unblocked.py [--config configs/fig5.toml] [--mu-t 1.0]
                                             [--mu-n 0.0] [--seed 0] [--time 1300]

Runs one scene of the sweep (its grid point and deposit seed, the sweep's rows) on the
single-run path to ``--time`` τ, then lists the spheres whose translational kinetic
energy exceeds 1e-6 F_coh·R, with their contacts (gap, normal) and the test of a
rigid, torsion-only motion: for each moving sphere i held by a single contact to j,
whether v_i = ω_j × (x_i − x_j) (i carried by j's spin) and whether the relative
angular velocity ω_i − ω_j is along the contact normal (a pure torsion, free at
μ_n = 0, with the tangential part, resisted by rolling friction, at rest).

Writes experiments/results/fig5/unblocked_<mu_t>_<mu_n>_seed<seed>.json.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import benchlib  # (first: XLA CPU devices)
import numpy as np

from cdjax import compaction, simulate, sweep
from cdjax import config as cfgmod
from cdjax.measure import contact_forces

ROOT = Path(__file__).resolve().parents[1]
#: translational kinetic energy above which a sphere is listed (the former rest bound) [F_coh·R]
KE_LISTED = 1e-6


def unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(ROOT / "configs" / "fig5.toml"))
    ap.add_argument("--mu-t", type=float, default=1.0)
    ap.add_argument("--mu-n", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time", type=float, default=1300.0, help="simulated time before the analysis [τ]")
    args = ap.parse_args()
    config, _ = cfgmod.load(sweep.SweepConfig, args.config)
    single = sweep.scene_config(config, {"mu_t": args.mu_t, "mu_n": args.mu_n}, args.seed)
    model, state = compaction.build(single, rows=sweep.rows_of(config))
    steps = round(args.time / single.solver.dt)
    t0 = time.perf_counter()
    mass = 1.0 / np.asarray(model.inv_mass)
    done = 0
    while done < steps:
        n = min(single.output.chunk, steps - done)
        state, _ = simulate.advance(model, state, n, chunk=single.output.chunk)
        done += n
        v = np.asarray(state.velocity)
        ke = 0.5 * mass * np.sum(v * v, axis=1)
        print(
            f"t = {float(state.time):7.1f} τ  v_p = {float(state.piston_velocity):+.1e}  "
            f"mean KE_trans = {ke.mean():.2e}  largest: sphere {int(np.argmax(ke))} {ke.max():.2e}  "
            f"({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    x, v, w = (np.asarray(a) for a in (state.position, state.velocity, state.angular_velocity))
    ke = 0.5 * mass * np.sum(v * v, axis=1)
    f = contact_forces(model, state)
    fi, fj, valid = np.asarray(f.i), np.asarray(f.j), np.asarray(f.valid)
    normals, gaps = np.asarray(f.normal), np.asarray(f.gap)
    box = np.array(model.box)

    def contacts_of(i: int) -> list[dict]:
        out = []
        for c in np.where(valid & ((fi == i) | (fj == i)))[0]:
            other = int(fj[c] if fi[c] == i else fi[c])
            sign = 1.0 if fi[c] == i else -1.0  # normal from i towards the other
            out.append({"other": other, "gap": float(gaps[c]), "normal": (sign * normals[c]).tolist()})
        return out

    bound = KE_LISTED
    moving = [int(i) for i in np.argsort(ke)[::-1] if ke[i] > bound]
    report = {
        "point": {"mu_t": args.mu_t, "mu_n": args.mu_n, "seed": args.seed, "time": float(state.time)},
        "piston_velocity": float(state.piston_velocity),
        "mean_translational_ke": float(ke.mean()),
        "rest_bound_per_sphere": bound,
        "moving": [],
    }
    for i in moving[:10]:
        entry = {"sphere": i, "ke": float(ke[i]), "velocity": v[i].tolist(), "omega": w[i].tolist()}
        entry["contacts"] = contacts_of(i)
        if len(entry["contacts"]) == 1 and entry["contacts"][0]["other"] < model.n_spheres:
            j = entry["contacts"][0]["other"]
            r = x[i] - x[j]
            r[:2] -= box * np.round(r[:2] / box)
            carried = np.cross(w[j], r)
            rel = w[i] - w[j]
            n = unit(-r)  # from i towards j
            entry["holder"] = {
                "sphere": j,
                "contacts": contacts_of(j),
                "omega": w[j].tolist(),
                "velocity": v[j].tolist(),
                # |v_i − ω_j × r| / |v_i|: 0 when i is carried rigidly by j's spin
                "carried_mismatch": float(np.linalg.norm(v[i] - v[j] - carried) / np.linalg.norm(v[i])),
                # share of the relative spin that is torsion (about the i–j normal)
                "relative_spin_torsion_share": float(abs(rel @ n) / max(np.linalg.norm(rel), 1e-300)),
                # angle between ω_j and the normals of j's other contacts [deg]
                "spin_axis_vs_other_normals_deg": [
                    float(np.degrees(np.arccos(min(1.0, abs(unit(w[j]) @ np.array(c["normal"]))))))
                    for c in contacts_of(j)
                    if c["other"] != i
                ],
            }
        report["moving"].append(entry)
        print(entry, flush=True)
    name = f"unblocked_{args.mu_t:g}_{args.mu_n:g}_seed{args.seed}.json"
    benchlib.write_json(ROOT / "experiments" / "results" / "fig5" / name, report)


if __name__ == "__main__":
    main()
