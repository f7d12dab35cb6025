"""What the step's diagnostics cost inside the real compiled chunk (issue 32, item 3).

    python experiments/bench_diagnostics.py [--batch 8] [--length 100] [--repeats 9] [--into 300]

Every step of :func:`cdjax.timestep.step` reports a solver residual (one more gather and
projection of all contacts, :func:`cdjax.solver.residual`) and the stress of Eq. (8)
(:func:`cdjax.timestep.step_stress`), though a run samples the residual only every
``output.series_every`` steps.  This times the chunk (:func:`cdjax.batch.run_chunk`, the
program a sweep runs) with either or both replaced by zeros while it is traced: four
programs compiled ahead (``lower().compile()``), then called in interleaved rounds on the
same inputs — the first ``--batch`` scenes of configs/fig5.toml's batch order (seed fastest:
the default 8 are 2 grid points × 4 seeds), ``--into`` steps into their
compaction, over one XLA CPU device per core.  The ratios to the full program are the most
that computing the diagnostics only on sampled steps could save.

Writes experiments/results/diagnostics_cost.json.  Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import benchlib  # noqa: F401 (first: one XLA CPU device per core)
import jax
import jax.numpy as jnp
import numpy as np
from benchlib import machine, scenes, write_json

from cdjax import batch, buffers, solver, sweep, timestep
from cdjax import config as cfgmod
from cdjax.model import Model, State
from cdjax.params import use_precision
from cdjax.solver import Problem, Residual

ROOT = Path(__file__).resolve().parents[1]


def no_residual(model: Model, problem: Problem, p: object, v6: jax.Array) -> Residual:
    zero = jnp.zeros((), v6.dtype)
    return Residual(max=zero, rms=zero)


def no_stress(model: Model, state: State) -> jax.Array:
    return jnp.zeros((3, 3, 3), state.position.dtype)


def compiled_variants(
    args: tuple, length: int, mesh: jax.sharding.Mesh, layout: batch.Layout
) -> dict[str, Callable]:
    """The chunk compiled four times: with the residual and the stress, without either,
    without both (the module functions swapped only while tracing)."""
    real = (solver.residual, timestep.step_stress)
    variants = {
        "full": real,
        "no_residual": (no_residual, real[1]),
        "no_stress": (real[0], no_stress),
        "neither": (no_residual, no_stress),
    }
    out = {}
    try:
        for name, (res, stress) in variants.items():
            solver.residual, timestep.step_stress = res, stress
            jax.clear_caches()  # (retrace: the swapped functions are read while tracing)
            out[name] = batch.run_chunk.lower(*args, length=length, mesh=mesh, layout=layout).compile()
    finally:
        solver.residual, timestep.step_stress = real
        jax.clear_caches()
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", default=str(ROOT / "configs" / "fig5.toml"))
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--length", type=int, default=100, help="steps per timed chunk")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--into", type=int, default=300, help="steps into the compaction before timing")
    parser.add_argument("--out", default=str(ROOT / "experiments" / "results" / "diagnostics_cost.json"))
    args = parser.parse_args(argv)

    config, _ = cfgmod.load(sweep.SweepConfig, args.config)
    use_precision(config.solver.dtype)
    pairs = scenes(config, args.batch)
    models = [m for m, _ in pairs]
    stacked_m = batch.stack(models)
    stacked_s = batch.stack(buffers.share(models, [s for _, s in pairs]))
    stacked_s, _ = batch.advance(stacked_m, stacked_s, [args.into] * args.batch, chunk=args.into)
    mesh = batch.scene_mesh()
    layout = batch.default_layout(mesh)
    inputs = batch.on_mesh((stacked_m, stacked_s, jnp.full((args.batch,), args.length, jnp.int32)), mesh)
    programs = compiled_variants(inputs, args.length, mesh, layout)
    for fn in programs.values():  # (first call: allocations)
        jax.block_until_ready(fn(*inputs)[0].position)

    times: dict[str, list[float]] = {name: [] for name in programs}
    for round_ in range(args.repeats):
        for name, fn in programs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*inputs)[0].position)
            times[name].append(time.perf_counter() - t0)
        print(f"round {round_}: " + "  ".join(f"{k} {v[-1]:.3f} s" for k, v in times.items()), flush=True)

    full = np.asarray(times["full"])
    scene_steps = args.batch * args.length
    result = {
        "machine": machine(),
        "jax_version": jax.__version__,
        "devices": f"{mesh.size} x {jax.devices()[0].platform}",
        "layout": str(layout.value),
        "dtype": config.solver.dtype,
        "iterations_K": config.solver.iterations,
        "batch": args.batch,
        "steps_per_call": args.length,
        "steps_into_compaction": args.into,
        "contact_slots": int(stacked_s.contacts.capacity),
        "repeats": args.repeats,
        "timing": "per variant: median wall time of the interleaved calls; ratio: median of the "
        "per-round ratios to the full program",
        "variants": {
            name: {
                "median_s": float(np.median(v)),
                "scene_steps_per_s": scene_steps / float(np.median(v)),
                "ratio_to_full": float(np.median(np.asarray(v) / full)),
                "ratio_spread": [float(np.min(np.asarray(v) / full)), float(np.max(np.asarray(v) / full))],
                "runs_s": [float(t) for t in v],
            }
            for name, v in times.items()
        },
    }
    for name, v in result["variants"].items():
        print(
            f"{name:12s} {v['median_s']:.3f} s  ratio {v['ratio_to_full']:.3f}  "
            f"(rounds {v['ratio_spread'][0]:.2f}–{v['ratio_spread'][1]:.2f})"
        )
    write_json(Path(args.out), result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
