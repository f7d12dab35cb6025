"""How long does a process of the README's jobs take without the compilation cache, with a
cold one and with a warm one? (issue 32, item 1)

    python experiments/bench_startup.py     # ≈ 5 min on 2 cores; run it on an idle machine

`cdjax compact configs/quick.toml` (float32) and `configs/paper.toml` (float64), each as
separate processes: with ``CDJAX_JAX_CACHE=off``, then with a fresh cache folder (cold: it
compiles and stores every program), then ``REPEATS`` times with that folder (warm).  Per
process: its wall time, the run's own wall time (the CLI's "wall"), the porosity (the same
in every mode: a cache hit is the same executable).  Output:
experiments/results/startup.json.
"""

from __future__ import annotations

import os
import re
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import benchlib

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "startup.json"
JOBS = ("quick", "paper")
REPEATS = 3
#: a user's shell: without the XLA device flag benchlib sets for this process
USER_ENV = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}


def process(config: str, cache: str, out: Path) -> dict:
    """One `cdjax compact` process: its wall time, the run's wall time, the porosity."""
    t0 = time.perf_counter()
    done = subprocess.run(
        ["cdjax", "compact", f"configs/{config}.toml", "--out", str(out), "--overwrite"],
        cwd=ROOT,
        env={**USER_ENV, "CDJAX_JAX_CACHE": cache},
        capture_output=True,
        text=True,
        check=True,
    )
    wall = time.perf_counter() - t0
    last = done.stdout.strip().splitlines()[-1]
    run = re.search(r"wall ([0-9.]+) s", last)
    porosity = re.search(r"porosity ([0-9.]+)", last)
    return {
        "process_s": wall,
        "run_s": float(run.group(1)) if run else None,
        "porosity": float(porosity.group(1)) if porosity else None,
    }


def main() -> int:
    work = Path(tempfile.mkdtemp(prefix="cdjax-startup-"))
    rows = {}
    try:
        for config in JOBS:
            folder = work / f"cache-{config}"
            out = work / f"{config}.h5"
            modes = {"off": process(config, "off", out), "cold": process(config, str(folder), out)}
            warm = [process(config, str(folder), out) for _ in range(REPEATS)]
            rows[config] = {
                **modes,
                "warm": warm,
                "warm_median_process_s": statistics.median(w["process_s"] for w in warm),
                "warm_median_run_s": statistics.median(w["run_s"] for w in warm),
                "cache_entries": len(list(folder.iterdir())),
                "cache_bytes": sum(p.stat().st_size for p in folder.iterdir()),
            }
            r = rows[config]
            print(
                f"{config}: process off {r['off']['process_s']:.1f} s, cold {r['cold']['process_s']:.1f} s, "
                f"warm {r['warm_median_process_s']:.1f} s (run {r['warm_median_run_s']:.1f} s); "
                f"{r['cache_entries']} entries, {r['cache_bytes'] / 1e6:.1f} MB",
                flush=True,
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    benchlib.write_json(
        OUT,
        {
            "command": "python experiments/bench_startup.py",
            "machine": benchlib.machine(),
            "jax": __import__("jax").__version__,
            "repeats": REPEATS,
            "jobs": rows,
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
