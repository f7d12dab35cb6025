"""Throughput of the batched sweep program against running the same scenes one by one.

    python experiments/bench_sweep.py [--batches 1 6 36 144] [--steps 20] [--repeats 3]

Scenes: the paper's scene (configs/fig5.toml: N = 1015, float64, K = 50) at the first B
points of the Fig. 5 batch order (grid points × seeds), from their deposits.  For each B:

* batched: ``cdjax.batch.advance`` of all B scenes by ``--steps`` steps, sharded over one
  XLA CPU device per core (the ``cdjax sweep`` layout); compile time measured on the first
  call, then the median of ``--repeats`` timed calls;
* sequential: the same B scenes one after another through the single-run path
  (``cdjax.advance``, one device), median of ``--repeats``.

A profile of one paper-scene step (single-run path, one core) splits the step into the
neighbour-list update, contact detection and frames, local blocks, and the K Jacobi
iterations (scatter of impulses to bodies vs. gather + projection).

Writes experiments/results/bench_sweep.json.  Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import jax
from benchlib import machine, median_time, profile_step, scenes, write_json

from cdjax import batch, buffers, simulate, sweep
from cdjax import config as cfgmod
from cdjax.params import use_precision

ROOT = Path(__file__).resolve().parents[1]


def bench_batch(config, size: int, steps: int, repeats: int) -> dict:
    sc = scenes(config, size)
    models = [m for m, _ in sc]
    states = buffers.share(models, [s for _, s in sc])
    stacked_m, stacked_s = batch.stack(models), batch.stack(states)
    budget = [steps] * size
    mesh = batch.scene_mesh()

    def batched() -> None:
        out, _ = batch.advance(stacked_m, stacked_s, budget, chunk=steps, mesh=mesh)
        jax.block_until_ready(out.position)

    t0 = time.perf_counter()
    batched()
    compile_s = time.perf_counter() - t0
    t_batch = median_time(batched, repeats)

    def sequential() -> None:
        for m, s in zip(models, states, strict=True):
            out, _ = simulate.advance(m, s, steps, chunk=steps)
            jax.block_until_ready(out.position)

    sequential_first = time.perf_counter()
    for m, s in zip(models[:1], states[:1], strict=True):  # compile the single-run chunk
        jax.block_until_ready(simulate.advance(m, s, steps, chunk=steps)[0].position)
    sequential_compile = time.perf_counter() - sequential_first
    t_seq = median_time(sequential, max(1, repeats if size <= 36 else 1))
    slots = states[0].contacts.capacity
    batched_rate = size * steps / t_batch
    sequential_rate = size * steps / t_seq
    return {
        "B": size,
        "contact_slots": slots,
        "compile_s_batched": compile_s - t_batch,
        "compile_s_sequential": sequential_compile,
        "batched_scene_steps_per_s": batched_rate,
        "sequential_scene_steps_per_s": sequential_rate,
        "speedup": batched_rate / sequential_rate,
        "batched_ns_per_contact_update": 1e9 / (batched_rate * slots * config.solver.iterations),
        "sequential_ns_per_contact_update": 1e9 / (sequential_rate * slots * config.solver.iterations),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 6, 36, 144])
    parser.add_argument("--steps", type=int, default=20, help="time steps per timed call")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--config", default=str(ROOT / "configs" / "fig5.toml"))
    parser.add_argument("--out", default=str(ROOT / "experiments" / "results" / "bench_sweep.json"))
    parser.add_argument("--profile-only", action="store_true", help="only the step profile (printed)")
    args = parser.parse_args(argv)
    config, _ = cfgmod.load(sweep.SweepConfig, args.config)
    use_precision(config.solver.dtype)
    result = {
        "machine": machine(),
        "jax_version": jax.__version__,
        "devices": f"{len(jax.devices())} x {jax.devices()[0].device_kind}",
        "dtype": config.solver.dtype,
        "n_particles": config.n_particles,
        "iterations_K": config.solver.iterations,
        "steps_per_call": args.steps,
        "repeats": args.repeats,
        "timing": "median wall time of the repeats",
        "batches": [],
    }
    if args.profile_only:
        print(json.dumps(profile_step(config, args.repeats), indent=2))
        return 0
    for size in args.batches:
        row = bench_batch(config, size, args.steps, args.repeats)
        print(json.dumps(row), flush=True)
        result["batches"].append(row)
    by_b = {r["B"]: r for r in result["batches"]}
    result["compile_s"] = max(r["compile_s_batched"] for r in result["batches"])
    if 36 in by_b:
        result["speedup_B36"] = by_b[36]["speedup"]
    result["profile"] = profile_step(config, args.repeats)
    print(json.dumps(result["profile"]), flush=True)
    result["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    write_json(Path(args.out), result, indent=2)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
