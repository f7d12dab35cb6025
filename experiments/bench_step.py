"""Cost of the time step: ns per contact-update, per-step overhead, scene-steps per second.

    python experiments/bench_step.py [--config configs/paper.toml] [--set KEY=VALUE ...]
                                     [--steps 20] [--repeats 5] [--compaction]

On the paper's scene (after 300 steps of compaction from its deposit):

* one Jacobi iteration in ns per contact slot, single-run path (B = 1, one device) and
  in the batched layout at B = 36 (``shard_map`` over one XLA CPU device per core,
  ``lax.map`` inside), the latter per slot of the whole machine;
* the per-step overhead (everything but the K iterations: neighbour list, contact
  frames, local blocks, warm start) as a share of the step at the config's K and at
  K = 50 (the issue's reference point);
* scene-steps per second at B = 36;
* with ``--compaction``: the wall time of one paper-scene compaction to blocking at the
  config's settings, alone, and the 36-point sweep's time estimated as 36 compactions'
  steps at the B = 36 throughput.

Writes experiments/results/bench_step.json.  Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np
from benchlib import machine, median_time, profile_step, scenes, write_json

from cdjax import batch, compaction, sweep
from cdjax import config as cfgmod

ROOT = Path(__file__).resolve().parents[1]


def batched_rate(config: sweep.SweepConfig, size: int, steps: int, repeats: int) -> tuple[float, int]:
    """Scene-steps per second of the batched program at batch size ``size``."""
    sc = scenes(config, size)
    models = [m for m, _ in sc]
    states = batch.share_buffers(models, [s for _, s in sc])
    stacked_m, stacked_s = batch.stack(models), batch.stack(states)
    stacked_s, _ = batch.advance(stacked_m, stacked_s, [300] * size, chunk=300)  # into compaction

    def call() -> None:
        out, _ = batch.advance(stacked_m, stacked_s, [steps] * size, chunk=steps)
        jax.block_until_ready(out.position)

    call()  # compile
    return size * steps / median_time(call, repeats), states[0].contacts.capacity


#: the fields :func:`measured_sweep36` writes (``--sweep36-only`` replaces exactly these)
SWEEP36_KEYS = ("sweep36_wall_s", "sweep36_wall_s_runs", "sweep36_scene_steps_runs", "sweep36_note")


def measured_sweep36(parts: list[str]) -> dict:
    """The :data:`SWEEP36_KEYS` from sweep part files (none: empty)."""
    if not parts:
        return {}
    from cdjax import report

    loaded = [report.load(name) for name in parts]  # (each part's own seeds only)
    walls = [float(d.attrs["wall_time_s"]) for d in loaded]
    steps = [int(np.sum(d.fields["steps"])) for d in loaded]
    return {
        "sweep36_wall_s": float(np.median(walls)),
        "sweep36_wall_s_runs": walls,
        "sweep36_scene_steps_runs": steps,
        "sweep36_note": (
            "measured: the 36-point grid of configs/fig5.toml, one deposit seed per run "
            "(sweep parts run on this machine), to blocking or the 6000 τ cut; median over the runs given"
        ),
    }


def main(argv: list[str] | None = None) -> int:
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    parser.add_argument("--config", default=str(ROOT / "configs" / "fig5.toml"))
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--compaction", action="store_true", help="also time one compaction to blocking")
    parser.add_argument(
        "--sweep36-from",
        nargs="*",
        default=[],
        metavar="PART.h5",
        help="part files of configs/fig5.toml run one seed each (--num-processes 4): their measured "
        "wall times give sweep36_wall_s",
    )
    parser.add_argument(
        "--sweep36-only",
        action="store_true",
        help="only replace the sweep36 fields of an existing --out file (parts finished after the timing)",
    )
    parser.add_argument("--out", default=str(ROOT / "experiments" / "results" / "bench_step.json"))
    args = parser.parse_args(argv)
    if args.sweep36_only:
        old = json.loads(Path(args.out).read_text())
        old = {k: v for k, v in old.items() if k not in SWEEP36_KEYS}
        write_json(Path(args.out), {**old, **measured_sweep36(args.sweep36_from)}, indent=2)
        return 0
    config, _ = cfgmod.load(sweep.SweepConfig, args.config, args.set)
    compaction.dtype_of(config)
    K = config.solver.iterations
    prof = profile_step(config, args.repeats)
    if K == 50:
        prof50 = prof
    else:
        config50, _ = cfgmod.load(sweep.SweepConfig, args.config, [*args.set, "solver.iterations=50"])
        prof50 = profile_step(config50, args.repeats)
    rate36, slots = batched_rate(config, 36, args.steps, args.repeats)
    result = {
        "machine": machine(),
        "jax_version": jax.__version__,
        "devices": f"{len(jax.devices())} x {jax.devices()[0].device_kind}",
        "dtype": config.solver.dtype,
        "iterations_K": K,
        "dt": config.solver.dt,
        "acceleration": config.solver.acceleration,
        "contact_slots": slots,
        "timing": f"median of {args.repeats} calls",
        "ns_per_contact_update_B1": prof["ns_per_contact_update_single"],
        # per slot of the whole machine: the iterations' share of a batched step, per slot
        "ns_per_contact_update_B36": 1e9 * prof["jacobi_share"] / (rate36 * slots * K),
        f"overhead_share_K{K}": prof["overhead_share"],
        "overhead_share_K50": prof50["overhead_share"],
        "scene_steps_per_s_B36": rate36,
        "profile": prof,
        "profile_K50": prof50,
    }
    if args.compaction:
        single = sweep.scene_config(config, 0.0, 0.0, config.scene.seed)
        model, state = compaction.build(single)
        t0 = time.perf_counter()
        state, progress = compaction.run(single, model, state, compaction.Progress())
        result["compaction_wall_s_single"] = time.perf_counter() - t0
        result["compaction_steps_single"] = progress.steps
        result["compaction_blocked"] = progress.blocked
        result["sweep36_wall_s_estimate"] = 36 * progress.steps / rate36
        result["sweep36_estimate_note"] = (
            "36 scenes x the (0,0) scene's steps to blocking / B = 36 throughput"
        )
    result.update(measured_sweep36(args.sweep36_from))
    write_json(Path(args.out), result, indent=2)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
