"""Slot classes (cdjax.slots) against the whole buffer: speed side by side, and the bias.

    python experiments/bench_slot_classes.py [--seeds 16] [--repeats 5] [--stage step chunk sweep report]

0. ``step``: one scene's step — the (1, 1) scene of seed 0, 2 500 steps into its
   compaction, its buffer padded to the 2 874 slots the (0, 0) scene needs then — on the
   whole buffer, on its class alone (:func:`cdjax.slots.in_class`) and by
   :func:`cdjax.slots.sized_step` (class chosen and dispatched), jitted apart and called in
   interleaved rounds on one device.
1. ``chunk``: the chunk a sweep runs (:func:`cdjax.batch.run_chunk`, the 36 grid points
   of configs/fig5.toml for deposit seed 0 sharing one buffer, one XLA CPU device per core) compiled
   twice — steps on slot classes (``sized``) and on the whole buffer — and called in
   interleaved rounds, at two points of the compaction: 300 steps in (loose) and 2 500
   steps in (dense; the buffer grown on the way).
2. ``sweep``: the whole job, ``cdjax sweep configs/fig5.toml`` on the grid points (0, 0)
   and (1, 0) with ``--seeds`` deposits each, once with ``CDJAX_SLOT_CLASSES=off`` and once
   with the default, one after the other (result files under runs/slot_classes/).  Wall
   time of the run and of the process.
3. ``report`` (also after ``sweep``): the seed-paired differences (classes − whole buffer)
   of porosity, σ⁺_zz (F_coh/R², as the sweep file stores it) and steps to blocking at
   each point, mean ± SEM over the deposits — a step on a class sums over arrays of
   another length, so a trajectory departs at the level of rounding and, the packing
   being chaotic, ends elsewhere: the question is whether the *mean* moves.

Writes experiments/results/slot_classes.json (each stage's part of it; the committed file
holds the ``step`` and ``chunk`` stages: with slot classes off by default the ``sweep`` and
``report`` stages, for a decision to turn them on, have not been run).  Run it on an
otherwise idle machine.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import benchlib  # noqa: F401 (first: one XLA CPU device per core)
import jax
import jax.numpy as jnp
import numpy as np
from benchlib import machine, read_json, scenes, write_json

from cdjax import batch, buffers, report, simulate, slots, sweep
from cdjax import config as cfgmod
from cdjax._pytree import replace
from cdjax.params import use_precision
from cdjax.timestep import step

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "slot_classes.json"
RUNS = ROOT / "runs" / "slot_classes"
POINTS = ["sweep.mu_t=[0.0, 1.0]", "sweep.mu_n=[0.0]"]


def one_seed_grid(config_path: str) -> sweep.SweepConfig:
    """The config's grid with one deposit seed (``scenes`` then gives its points in order)."""
    config, _ = cfgmod.load(sweep.SweepConfig, config_path, ["sweep.seeds=1"])
    use_precision(config.solver.dtype)
    return config


def step_stage(config_path: str, repeats: int = 25) -> dict:
    config = one_seed_grid(config_path)
    points = sweep.points(config)
    k = next(i for i, p in enumerate(points) if p.values["mu_t"] == 1.0 and p.values["mu_n"] == 1.0)
    model, state = scenes(config, len(points))[k]  # (1, 1), seed 0
    state, _ = simulate.advance(model, state, 2500)
    capacity = 2874
    state = replace(
        state, contacts=buffers.resize_contacts(state.contacts, max(capacity, state.contacts.capacity))
    )
    classes = slots.ladder(state.contacts.capacity, model.n_spheres)
    contacts = int(np.sum(np.asarray(state.contacts.valid)))
    chosen = classes[int(slots.choose(classes, jnp.int32(contacts)))]
    variants = {
        "whole_buffer": step,
        "its_class_alone": lambda m, s: slots.in_class(m, s, chosen),
        "sized_step": slots.sized_step,
    }
    jitted = {k: jax.jit(lambda m, s, f=f: f(m, s)[0].position) for k, f in variants.items()}
    for fn in jitted.values():
        jax.block_until_ready(fn(model, state))
    times: dict[str, list[float]] = {k: [] for k in jitted}
    for _ in range(repeats):
        for k, fn in jitted.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(model, state))
            times[k].append(time.perf_counter() - t0)
    whole = np.asarray(times["whole_buffer"])
    out = {
        "scene": "(1, 1), seed 0, 2500 steps in",
        "contacts": contacts,
        "contact_slots": int(state.contacts.capacity),
        "classes": list(classes),
        "class_chosen": chosen,
        "repeats": repeats,
        "variants": {
            k: {"median_ms": 1e3 * float(np.median(v)), "ratio": float(np.median(np.asarray(v) / whole))}
            for k, v in times.items()
        },
    }
    print(out, flush=True)
    return out


def chunk_stage(config_path: str, repeats: int, length: int = 50) -> dict:
    config = one_seed_grid(config_path)
    pairs = scenes(config, 36)  # the 36 grid points of seed 0
    models = [m for m, _ in pairs]
    stacked_m = batch.stack(models)
    states = batch.stack(buffers.share(models, [s for _, s in pairs]))
    mesh = batch.scene_mesh()
    layout = batch.default_layout(mesh)
    out, done = {}, 0
    for into in (300, 2500):
        states, _ = batch.advance(stacked_m, states, [into - done] * 36, chunk=125)
        done = into
        args = batch.on_mesh((stacked_m, states, jnp.full((36,), length, jnp.int32)), mesh)
        programs = {
            sized: batch.run_chunk.lower(
                *args, length=length, mesh=mesh, layout=layout, sized=sized
            ).compile()
            for sized in (False, True)
        }
        for fn in programs.values():
            jax.block_until_ready(fn(*args)[0].position)
        times: dict[bool, list[float]] = {False: [], True: []}
        for _ in range(repeats):
            for sized, fn in programs.items():
                t0 = time.perf_counter()
                jax.block_until_ready(fn(*args)[0].position)
                times[sized].append(time.perf_counter() - t0)
        whole, sized = np.asarray(times[False]), np.asarray(times[True])
        contacts = np.asarray(jnp.sum(states.contacts.valid, axis=1))
        out[f"step_{into}"] = {
            "contact_slots": int(states.contacts.capacity),
            "contacts_min_median_max": [int(contacts.min()), int(np.median(contacts)), int(contacts.max())],
            "whole_buffer_s": float(np.median(whole)),
            "slot_classes_s": float(np.median(sized)),
            "ratio": float(np.median(sized / whole)),
            "ratio_spread": [float(np.min(sized / whole)), float(np.max(sized / whole))],
            "scene_steps_per_s": {
                "whole_buffer": 36 * length / float(np.median(whole)),
                "slot_classes": 36 * length / float(np.median(sized)),
            },
        }
        print(f"{into} steps in: {out[f'step_{into}']}", flush=True)
    return {
        "batch": 36,
        "steps_per_call": length,
        "repeats": repeats,
        "timing": "median of interleaved calls; ratio = median of per-round ratios",
        "stages": out,
    }


def sweep_stage(config_path: str, seeds: int) -> dict:
    RUNS.mkdir(parents=True, exist_ok=True)
    out = {}
    for variant, env_value in (("whole_buffer", "off"), ("slot_classes", "on")):
        path = RUNS / f"{variant}.h5"
        env = {**os.environ, "CDJAX_SLOT_CLASSES": env_value}
        sets = [f"--set={s}" for s in [*POINTS, f"sweep.seeds={seeds}"]]
        cmd = ["cdjax", "sweep", config_path, *sets, "--out", str(path), "--overwrite"]
        print(" ".join(cmd), f"(CDJAX_SLOT_CLASSES={env_value})", flush=True)
        t0 = time.perf_counter()
        subprocess.run(cmd, env=env, check=True)
        process = time.perf_counter() - t0
        data = report.load(path)
        out[variant] = {
            "process_wall_s": process,
            "run_wall_s": float(data.attrs["wall_time_s"]),
            "scene_steps": int(np.sum(data.fields["steps"])),
            "all_blocked": bool(np.all(data.fields["blocked"])),
        }
        print(variant, out[variant], flush=True)
    return {"seeds": seeds, "points": POINTS, "runs": out}


def paired(a: np.ndarray, b: np.ndarray) -> dict:
    d = np.asarray(b, float) - np.asarray(a, float)
    return {"mean": float(d.mean()), "sem": float(d.std(ddof=1) / np.sqrt(len(d))), "n": len(d)}


def report_stage() -> dict:
    whole, sized = report.load(RUNS / "whole_buffer.h5"), report.load(RUNS / "slot_classes.h5")
    out = {}
    for idx, values in whole.grid():
        name = f"({values['mu_t']:g}, {values['mu_n']:g})"
        row = {}
        for field in ("porosity", "sigma_zz_plus", "steps"):
            a, b = whole.fields[field][idx], sized.fields[field][idx]
            row[field] = {
                "whole_buffer_mean": float(np.mean(a)),
                "slot_classes_mean": float(np.mean(b)),
                "difference": paired(a, b),
            }
        row["bitwise_equal_seeds"] = int(
            np.sum(whole.fields["porosity"][idx] == sized.fields["porosity"][idx])
        )
        out[name] = row
        d = row["porosity"]["difference"]
        print(f"{name}: porosity difference {d['mean']:+.4f} ± {d['sem']:.4f} (n = {d['n']})", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", default=str(ROOT / "configs" / "fig5.toml"))
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--stage",
        nargs="*",
        choices=("step", "chunk", "sweep", "report"),
        default=["step", "chunk", "sweep", "report"],
    )
    args = parser.parse_args(argv)
    result = read_json(OUT, {}) or {}
    result.update(
        {"machine": machine(), "jax_version": jax.__version__, "devices": f"{jax.device_count()} x cpu"}
    )
    if "step" in args.stage:
        result["step"] = step_stage(args.config)
        write_json(OUT, result)
    if "chunk" in args.stage:
        result["chunk"] = chunk_stage(args.config, args.repeats)
        write_json(OUT, result)
    if "sweep" in args.stage:
        result["sweep"] = sweep_stage(args.config, args.seeds)
        write_json(OUT, result)
    if "report" in args.stage or "sweep" in args.stage:
        result["bias"] = report_stage()
        write_json(OUT, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
