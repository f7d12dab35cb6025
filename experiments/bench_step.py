"""Cost of the time step: ns per contact-update, per-step overhead, scene-steps per second.

    python experiments/bench_step.py [--config configs/paper.toml] [--set KEY=VALUE ...]
                                     [--steps 20] [--repeats 5] [--compaction [--compaction-at 0,0 1,1]]
                                     [--buffer-policy right_sized|old] [--buffer-model PART.h5 ...]

On the paper's scene (after 300 steps of compaction from its deposit):

* one Jacobi iteration in ns per contact slot, single-run path (B = 1, one device) and
  in the batched layout at B = 36 (``shard_map`` over one XLA CPU device per core,
  ``lax.map`` inside), the latter per slot of the whole machine;
* the per-step overhead (everything but the K iterations: neighbour list, contact
  frames, local blocks, warm start) as a share of the step at the config's K and at
  K = 50 (the issue's reference point);
* scene-steps per second at B = 36;
* with ``--compaction``: the wall time of one paper-scene compaction to blocking at the
  config's settings, alone (at (0, 0), or each ``--compaction-at`` point), and the
  36-point sweep's time estimated as 36 compactions' steps at the B = 36 throughput;
* with ``--buffer-model PART.h5 ...``: measured sweep parts re-costed with right-sized
  contact buffers (:func:`buffer_model`).

``--buffer-policy old`` runs everything with the contact buffers of before (3 slots per
sphere), for the comparison on the same machine.

Writes experiments/results/bench_step.json.  Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import tomllib
from pathlib import Path

import jax
import numpy as np
from benchlib import machine, median_time, profile_step, scenes, write_json

from cdjax import batch, buffers, compaction, io, sweep
from cdjax import config as cfgmod
from cdjax import measure as cdjax_measure
from cdjax.params import use_precision

ROOT = Path(__file__).resolve().parents[1]


def batched_rate(config: sweep.SweepConfig, size: int, steps: int, repeats: int) -> tuple[float, int]:
    """Scene-steps per second of the batched program at batch size ``size``."""
    sc = scenes(config, size)
    models = [m for m, _ in sc]
    states = buffers.share(models, [s for _, s in sc])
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


def old_slots(needed: int, n_spheres: int, current: int = 0) -> int:
    """The contact-buffer policy before right-sizing (3 slots per sphere at least, growth
    1.5×): what the measured sweep parts ran with."""
    return max(math.ceil(1.5 * needed) + 8, math.ceil(1.5 * current), 3 * n_spheres)


def buffer_model(parts: list[str], prof: dict, n_devices: int) -> dict:
    """The sweep parts' wall time re-costed with right-sized contact buffers.

    Replays each part's contact counts (its time series, every scene) through the
    batch's buffer policy: the shared buffer holds the most contacts any scene has had,
    grown when a chunk overflows it, never shrunk.  A scene-step costs the profile's
    overhead plus K iterations whose cost is proportional to the slots; the batch's
    wall time per sample is the busiest device's share (⌈active / devices⌉ scenes, as
    ``lax.map`` runs them one after another).  The ratio of the two policies' costs
    scales the part's measured wall time.  An estimate: the overhead is taken as
    independent of the slots (detection and frames are not), which understates the gain.
    """
    from cdjax.buffers import contact_slots

    per_slot = prof["jacobi_iteration_s"] / prof["contact_slots"]
    out = []
    for name in parts:
        stored = io.read_sweep_series(name, ("time", "n_contacts"))
        series = [(s.arrays["time"], s.arrays["n_contacts"]) for s in stored.scenes.values()]
        wall = float(stored.attrs["wall_time_s"])
        n_spheres = int(tomllib.loads(str(stored.attrs["config"]))["scene"]["n_particles"])
        grid = np.unique(np.concatenate([t for t, _ in series]))
        # per sample time: active scenes and the most contacts any scene has had
        active = np.array([sum(t[-1] >= tt for t, _ in series) for tt in grid])
        most = np.maximum.accumulate(
            np.array([max(int(n[min(np.searchsorted(t, tt), len(t) - 1)]) for t, n in series) for tt in grid])
        )
        cost = {}
        for label, policy in (("old", old_slots), ("right_sized", contact_slots)):
            slots = policy(int(most[0]), n_spheres)
            per_sample = []
            for m in most:
                if m > slots:
                    slots = policy(int(m), n_spheres, slots)
                per_sample.append(prof["overhead_s"] + prof["K"] * per_slot * slots)
            cost[label] = float(np.sum(np.ceil(active / n_devices) * np.asarray(per_sample)))
        ratio = cost["right_sized"] / cost["old"]
        out.append(
            {
                "part": Path(name).name,
                "wall_s_measured": wall,
                "cost_ratio": ratio,
                "wall_s_right_sized": wall * ratio,
            }
        )
    return {"parts": out, "note": " ".join(buffer_model.__doc__.split("\n\n")[1].split())}


def _point(text: str) -> tuple[float, float]:
    mu_t, mu_n = (float(x) for x in text.split(","))
    return mu_t, mu_n


def _name(path: str) -> str:
    return Path(path).name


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
    parser.add_argument(
        "--compaction-at",
        nargs="*",
        type=_point,
        default=[(0.0, 0.0)],
        metavar="MU_T,MU_N",
        help="grid points of the --compaction runs (the first gives compaction_wall_s_single)",
    )
    parser.add_argument(
        "--buffer-policy",
        choices=("right_sized", "old"),
        default="right_sized",
        help="contact-buffer sizing: cdjax's (right_sized) or the one before it (old: 3 slots per sphere)",
    )
    parser.add_argument(
        "--buffer-model",
        nargs="*",
        default=[],
        metavar="PART.h5",
        help="sweep part files whose measured wall times are re-costed with right-sized contact buffers "
        "(buffer_model), using this run's profile",
    )
    parser.add_argument("--out", default=str(ROOT / "experiments" / "results" / "bench_step.json"))
    args = parser.parse_args(argv)
    if args.sweep36_only:
        old = json.loads(Path(args.out).read_text())
        old = {k: v for k, v in old.items() if k not in SWEEP36_KEYS}
        write_json(Path(args.out), {**old, **measured_sweep36(args.sweep36_from)}, indent=2)
        return 0
    if args.buffer_policy == "old":  # both modules look the policy up at call time
        buffers.contact_slots = old_slots
    config, _ = cfgmod.load(sweep.SweepConfig, args.config, args.set)
    use_precision(config.solver.dtype)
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
        "buffer_policy": args.buffer_policy,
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
        runs = []
        for mu_t, mu_n in args.compaction_at:
            single = sweep.scene_config(config, {"mu_t": mu_t, "mu_n": mu_n}, config.scene.seed)
            model, state = compaction.build(single)
            t0 = time.perf_counter()
            state, progress = compaction.run(single, model, state, compaction.Progress())
            runs.append(
                {
                    "mu_t": mu_t,
                    "mu_n": mu_n,
                    "wall_s": time.perf_counter() - t0,
                    "steps": progress.steps,
                    "blocked": progress.blocked,
                    "porosity": float(cdjax_measure.porosity(model, state)),
                    "contact_slots_final": state.contacts.capacity,
                }
            )
            print(runs[-1], flush=True)
        result["compactions_single"] = runs
        first = runs[0]
        result["compaction_wall_s_single"] = first["wall_s"]
        result["compaction_steps_single"] = first["steps"]
        result["compaction_blocked"] = first["blocked"]
        result["sweep36_wall_s_estimate"] = 36 * first["steps"] / rate36
        result["sweep36_estimate_note"] = (
            "36 scenes x the (0,0) scene's steps to blocking / B = 36 throughput, the latter at the "
            "state 300 steps into compaction (contact_slots slots; a dense packing has ~2.4x the "
            "contacts, and the right-sized buffer grows with them): a lower bound"
        )
    result.update(measured_sweep36(args.sweep36_from))
    if args.buffer_model:
        model = buffer_model(args.buffer_model, prof, len(jax.devices()))
        result["buffer_model"] = model
        result["sweep36_wall_s_right_sized_estimate"] = float(
            np.median(
                [
                    p["wall_s_right_sized"]
                    for p in model["parts"]
                    if p["part"] in map(_name, args.sweep36_from)
                ]
            )
            if args.sweep36_from
            else np.median([p["wall_s_right_sized"] for p in model["parts"]])
        )
    write_json(Path(args.out), result, indent=2)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
