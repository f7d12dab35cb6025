"""Does the blocked-state criterion stop the low-load packings whose piston breathes, and
stop them right? (issue 33, item 3)

    python experiments/rest_low_load.py     # ≈ 5 min on 2 cores; finished runs are reused

The four scenes of configs/beyond-pressure.toml that never blocked under the drift test
alone (experiments/results/beyond/tables.md, "Scenes not blocked"): the paper's scene at
F_coh/(pR²) = 6 400 and 3 200.  Each is run twice with `cdjax compact configs/paper.toml`:
with the default criterion (the porosity-steady alternative on, `rest.porosity_window` =
1 000 τ), and with a criterion that cannot fire to `rest.max_time` = 4 000 τ — the
continuation that says whether the stop was early (the same trajectory to the stop).
Freeze: the first series sample (1 τ) after which the porosity stays within 1e-4 of its
value at the stop (rest_study.freeze_time).  Output: experiments/results/rest/low_load.json.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import benchlib
import h5py
import numpy as np
from rest_study import freeze_time

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "runs" / "rest_low_load"
OUT = ROOT / "experiments" / "results" / "rest" / "low_load.json"
#: (μ_t, μ_n, p [F_coh/R²], deposit seed)
SCENES = [
    (1.0, 1.0, 0.00015625, 1),
    (1.0, 1.0, 0.00015625, 2),
    (1.0, 1.0, 0.0003125, 2),
    (1.0, 0.0, 0.00015625, 0),
]
#: the continuation: a criterion that cannot fire, to max_time
CONTINUED = ["rest.porosity_window=0.0", "rest.piston_drift=1e-12"]


def run(name: str, scene: tuple, extra: list[str]) -> Path:
    """`cdjax compact` of one scene (reused when its file is there)."""
    mu_t, mu_n, p, seed = scene
    path = RUNS / f"{name}_{mu_t}_{mu_n}_{p}_{seed}.h5"
    if not path.exists():
        RUNS.mkdir(parents=True, exist_ok=True)
        sets = [f"law.mu_t={mu_t}", f"law.mu_n={mu_n}", f"piston.pressure={p}", f"scene.seed={seed}"]
        sets += ["rest.max_time=4000.0", *extra]
        args = ["cdjax", "compact", "configs/paper.toml", "--out", str(path)]
        # exit status 3: finished but not blocked — what a continuation is for
        done = subprocess.run([*args, *(x for s in sets for x in ("--set", s))], cwd=ROOT, check=False)
        if done.returncode not in (0, 3) or not path.exists():
            raise SystemExit(f"cdjax compact failed ({done.returncode}) for {path.name}")
    return path


def series(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    with h5py.File(path) as f:
        return f["series/time"][:], f["series/porosity"][:], dict(f["results"].attrs)


def main() -> int:
    rows = []
    for scene in SCENES:
        t, e, attrs = series(run("default", scene, []))
        tc, ec, _ = series(run("continued", scene, CONTINUED))
        stop, e_stop = float(t[-1]), float(e[-1])
        after = tc > stop
        row = {
            "mu_t": scene[0],
            "mu_n": scene[1],
            "pressure": scene[2],
            "f_coh_over_p_r2": 1.0 / scene[2],
            "seed": scene[3],
            "blocked": bool(attrs.get("blocked", False)),
            "stop_t": stop,
            "porosity": e_stop,
            "stop_reason": str(attrs.get("stop_reason", "")),
            "freeze_t": freeze_time({"time": tc, "porosity": ec}, e_stop),
            "continued_to_t": float(tc[-1]),
            "continued_porosity": float(ec[-1]),
            "max_abs_dE_after_stop": float(np.max(np.abs(ec[after] - e_stop))),
            "same_trajectory_to_stop": bool(np.array_equal(ec[: len(e)], e)),
        }
        rows.append(row)
        print(
            f"({scene[0]}, {scene[1]}) F_coh/(pR²) = {1 / scene[2]:.0f} seed {scene[3]}: stop {stop:.0f} τ, "
            f"freeze {row['freeze_t']:.0f} τ, E {e_stop:.5f}, "
            f"max |ΔE| after {row['max_abs_dE_after_stop']:.1e}",
            flush=True,
        )
    benchlib.write_json(
        OUT,
        {
            "command": "python experiments/rest_low_load.py",
            "machine": benchlib.machine(),
            "all_blocked": all(r["blocked"] for r in rows),
            "max_abs_dE_after_stop": max(r["max_abs_dE_after_stop"] for r in rows),
            "scenes": rows,
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
