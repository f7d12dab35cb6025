"""Time and memory of derivatives through a compaction: forward against reverse mode,
over the horizon, on the paper's scene.

    python experiments/derivative_cost.py [--steps 500 2000] [--params mu_t mu_n]

Each measurement runs in its own process (so that its peak resident memory is its own):
the paper's scene (configs/paper.toml: N = 1015, K = 50, dt = 0.1 τ, float64) from its
deposit, the porosity and σ_zz± after ``steps`` steps and their derivatives with respect
to ``params`` (:func:`cdjax.derivatives.derivatives`; reverse mode with the default
√n checkpoint segments), and for scale the same rollout without derivatives.  Wall time
includes compilation (reported separately as the time of a 10-step call).
Writes experiments/results/gradients/derivative_cost.json.  Run on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "gradients" / "derivative_cost.json"


def measure(mode: str, steps: int, params: list[str]) -> dict:
    """One measurement in this process: mode "forward", "reverse" or "none"."""
    import jax

    from cdjax import Rows, buffers, compaction, derivatives
    from cdjax import config as cfgmod

    config, _ = cfgmod.load(compaction.CompactionConfig, str(ROOT / "configs" / "paper.toml"), [])
    model, state = compaction.build(config, rows=Rows())
    state = buffers.sized_for_compaction([model], [state])[0]
    values = {name: float(getattr(config.law, name)) for name in params}

    def run(n: int) -> float:
        t0 = time.perf_counter()
        if mode == "none":
            f = derivatives.outcome_function(params, n)
            out, _ = jax.jit(f)(model, jax.numpy.asarray(list(values.values())), state)
            jax.block_until_ready(out.porosity)
        else:
            derivatives.derivatives(model, state, values, n, mode=mode)
        return time.perf_counter() - t0

    short = run(10)
    wall = run(steps)
    return {
        "mode": mode,
        "steps": steps,
        "params": params,
        "wall_s": wall,
        "wall_10_steps_s": short,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "n_particles": config.n_particles,
        "iterations_K": config.solver.iterations,
        "jax_version": jax.__version__,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, nargs="+", default=[500, 2000])
    ap.add_argument("--params", nargs="+", default=["mu_t", "mu_n"])
    ap.add_argument("--one", nargs=2, metavar=("MODE", "STEPS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(measure(args.one[0], int(args.one[1]), args.params)))
        return 0
    import benchlib

    rows = []
    for steps in args.steps:
        for mode in ("none", "forward", "reverse"):
            cmd = [sys.executable, __file__, "--one", mode, str(steps), "--params", *args.params]
            done = subprocess.run(cmd, capture_output=True, text=True, check=True)
            rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
            print(rows[-1], flush=True)
    benchlib.write_json(OUT, {"machine": benchlib.machine(), "dtype": "float64", "runs": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
