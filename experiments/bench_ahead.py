"""What compiling the next contact-buffer size ahead saves (issue 32, item 1).

    python experiments/bench_ahead.py [--repeats 3] [--max-time 450]   # run it on an idle machine

An 8-scene sweep of the paper's scene (configs/fig5.toml: (μ_t, μ_n) ∈ {0, 0.05}², 2 seeds)
from the deposit to ``--max-time`` τ — long enough for the shared contact buffer to grow
twice (1 277 → 1 916 → 2 874 slots near 220 τ and 410 τ) — as ``cdjax sweep`` processes
with JAX's persistent compilation cache off (every process compiles everything, as a first
run does), compiling ahead on and off (``CDJAX_COMPILE_AHEAD``), interleaved ``--repeats`` times.  Per
process: its wall time and the run's wall time (the CLI's).  The porosities of the two
modes must agree bitwise.  Output: experiments/results/compile_ahead.json.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import benchlib
import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "compile_ahead.json"
SCENES = ["sweep.mu_t=[0.0, 0.05]", "sweep.mu_n=[0.0, 0.05]", "sweep.seeds=2"]
#: ``cdjax sweep``'s exit status when a scene ended unblocked (here every scene: max_time)
NOT_BLOCKED = 3
#: a user's shell: the CLI makes its own CPU devices
USER_ENV = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}


def process(ahead: bool, max_time: float, out: Path) -> dict:
    """One ``cdjax sweep`` process: wall time, the run's wall time, the porosities."""
    sets = [*SCENES, f"rest.max_time={max_time!r}"]
    cmd = ["cdjax", "sweep", "configs/fig5.toml", "--out", str(out)]
    for s in sets:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    done = subprocess.run(
        cmd,
        cwd=ROOT,
        env={**USER_ENV, "CDJAX_JAX_CACHE": "off", "CDJAX_COMPILE_AHEAD": "on" if ahead else "off"},
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    if done.returncode not in (0, NOT_BLOCKED):  # the scenes stop at max_time unblocked
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr}")
    run = re.findall(r"wall\s+([0-9.]+) s", done.stdout)
    with h5py.File(out, "r") as f:
        porosity = np.asarray(f["porosity"]).ravel().tolist()
    return {"process_s": wall, "run_s": float(run[-1]) if run else None, "porosity": porosity}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--max-time", type=float, default=450.0)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="cdjax-ahead-"))
    rows: dict[str, list[dict]] = {"on": [], "off": []}
    for k in range(args.repeats):
        for mode in ("off", "on") if k % 2 == 0 else ("on", "off"):
            r = process(mode == "on", args.max_time, work / f"{mode}{k}.h5")
            rows[mode].append(r)
            print(f"{mode}: process {r['process_s']:.1f} s, run {r['run_s']:.1f} s", flush=True)
    same = all(a["porosity"] == rows["off"][0]["porosity"] for a in rows["on"] + rows["off"])
    median = {m: statistics.median(r["process_s"] for r in rows[m]) for m in rows}
    median_run = {m: statistics.median(r["run_s"] for r in rows[m]) for m in rows}
    summary = {
        "command": f"python experiments/bench_ahead.py --repeats {args.repeats} --max-time {args.max_time:g}",
        "machine": benchlib.machine(),
        "jax": __import__("jax").__version__,
        "dtype": "float64",
        "batch_size": 8,
        "sweep": ["configs/fig5.toml", *SCENES, f"rest.max_time={args.max_time:g}"],
        "compilation_cache": "off",
        "median_process_s": median,
        "median_run_s": median_run,
        "saved_s": median["off"] - median["on"],
        "ratio_on_over_off": median["on"] / median["off"],
        "porosity_bitwise_equal": same,
        "runs": rows,
    }
    benchlib.write_json(OUT, summary)
    print(
        f"compile ahead: {median['on']:.1f} s against {median['off']:.1f} s per process "
        f"(ratio {summary['ratio_on_over_off']:.3f}); porosities equal: {same}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
