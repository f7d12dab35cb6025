"""Cost against N: the paper's experiment per unit area in boxes of 25R … 400R.

    python experiments/scale.py [--sides 25 50 100 200] [--repeats 5]   # compactions
    python experiments/scale.py --timing --repeats 15 [--sides ...]      # iteration costs again
    python experiments/scale.py --report                                  # merge only

Each side L runs in its own process (its peak RSS is its own), on configs/paper.toml with
``scene.box = [L, L]`` (N = 1.624·L², piston 1.6·L² ρR³, the paper's pressure; float64,
K = 20, dt = 0.2 τ), and measures:

* the deposit's and the scene's build time;
* one Jacobi iteration in ns per contact slot (``(t_60 − t_20)/40`` of a jitted step,
  medians of ``--repeats``) at the deposit, at the blocked (0, 0) packing, and with the
  (1, 1) law on that packing (rolling and torsion rows built);
* the (0, 0) compaction from the deposit to its blocked state (a checkpointed run,
  ``runs/scale/L{L}.h5``: an interrupted side resumes): wall time, steps, every chunk's
  time and contact slots (kept across sittings in ``runs/scale/L{L}.chunks.json``) — so
  the compile time (first chunk minus a steady one) and each buffer growth's cost;
* peak RSS of the process and the bytes of the live XLA arrays at the blocked packing;
  the time and size of a checkpoint (the run file).

``--timing`` times the iterations again, each side in a process of its own with nothing
else to do (from the run files), and replaces the first pass's iteration costs.

Each side's numbers are saved as it finishes (``results/scale/parts/L{L}.json``; a rerun
skips finished sides), then merged into ``results/scale/bench.json`` and ``bench.png``.
Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import benchlib  # noqa: F401 (first: XLA's CPU devices)
import jax
import numpy as np
from benchlib import iteration_cost, machine, read_json, write_json

from cdjax import compaction, simulate, study
from cdjax import config as cfgmod
from cdjax.params import use_precision
from cdjax.timestep import prepare

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "scale"
RUNS = ROOT / "runs" / "scale"
#: One iteration's cost from steps at K = 20 and K = 60: (t_60 − t_20)/40 (K = 1 against
#: K = 20 scattered by 2× at N = 1015 between two passes).
ITERATIONS = (20, 60)


def side_config(side: float, *overrides: str) -> tuple[compaction.CompactionConfig, str]:
    return cfgmod.load(
        compaction.CompactionConfig,
        ROOT / "configs" / "paper.toml",
        [f"scene.box=[{side}, {side}]", *overrides],
    )


def packing_cost(config: compaction.CompactionConfig, positions: np.ndarray, repeats: int) -> dict:
    """Iteration cost of ``config``'s law on a scene built from ``positions`` (warmed up
    by 25 steps so that the contact set and warm start are those of the packing)."""
    model, state = compaction.build(config, positions, overlap_tolerance=0.05)
    state, _ = simulate.advance(model, state, 25)
    cost = iteration_cost(model, state, repeats, low=ITERATIONS[0], high=ITERATIONS[1])
    cost["contacts_in_use"] = int(np.sum(np.asarray(state.contacts.valid)))
    return cost


def spatial_order(x: np.ndarray, cell: float = 2.0) -> np.ndarray:
    """A permutation of the spheres along a Morton (Z-order) curve through cells of
    ``cell`` R: spheres close in space get close indices (the lever measured by
    ``--timing``: a contact's two bodies then sit near each other in memory)."""
    c = np.floor((x - x.min(axis=0)) / cell).astype(np.int64)

    def spread(v: np.ndarray) -> np.ndarray:  # bits b → 3b
        out = np.zeros_like(v)
        for b in range(21):
            out |= ((v >> b) & 1) << (3 * b)
        return out

    return np.argsort(spread(c[:, 0]) | (spread(c[:, 1]) << 1) | (spread(c[:, 2]) << 2), kind="stable")


def working_set(model, state) -> dict:
    """Bytes the Jacobi iterations stream through: the per-slot arrays of the contact
    problem (frames, local blocks, impulses; against a 32 MB L3 cache) and per-body ones."""
    slots = state.contacts.capacity
    prep = jax.jit(prepare)(model, state)
    leaves = jax.tree_util.tree_leaves((prep.problem, prep.warm))
    per_slot = sum(a.nbytes for a in leaves if a.ndim and a.shape[0] == slots)
    per_body = sum(a.nbytes for a in leaves if a.ndim and a.shape[0] != slots)
    return {
        "problem_bytes_per_slot": per_slot / slots,
        "problem_slot_mb": per_slot / 1e6,
        "problem_body_mb": per_body / 1e6,
    }


def measure_timing(side: float, repeats: int) -> dict:
    """The iteration costs alone, on a quiet process (child): at the deposit, at the blocked
    (0, 0) state restored from its run file, and with the (1, 1) law on that packing."""
    use_precision("float64")
    config, _ = side_config(side)
    run = study.resume(RUNS / f"L{side:g}.h5", study.Kind.COMPACTION)
    model, state = study.scene(run)
    out = {"L": side, "n": config.n_particles, "repeats": repeats}
    out["deposit_state"] = packing_cost(config, run.initial[0], repeats)
    dense = iteration_cost(model, state, repeats, low=ITERATIONS[0], high=ITERATIONS[1])
    dense["contacts_in_use"] = int(np.sum(np.asarray(state.contacts.valid)))
    dense.update(working_set(model, state))
    out["dense_00"] = dense
    config11, _ = side_config(side, "law.mu_t=1.0", "law.mu_n=1.0")
    final = np.asarray(state.position, float)
    out["dense_11_law_on_00_packing"] = packing_cost(config11, final, repeats)
    # the sphere order, side by side: the packing rebuilt as it is and in Morton order
    out["dense_00_rebuilt"] = packing_cost(config, final, repeats)
    out["dense_00_rebuilt_morton"] = packing_cost(config, final[spatial_order(final)], repeats)
    print(
        f"L = {side:g}: "
        + ", ".join(
            f"{k} {v['ns_per_slot_iteration']:.1f} ns" for k, v in out.items() if isinstance(v, dict)
        ),
        flush=True,
    )
    return out


def measure_side(side: float, repeats: int) -> dict:
    """Every number of one side (runs in a child process)."""
    use_precision("float64")
    config, text = side_config(side)
    out: dict = {"L": side, "n": config.n_particles, "piston_mass": config.piston_mass}
    t0 = time.perf_counter()
    compaction.deposit(config)
    out["deposit_first_s"] = time.perf_counter() - t0  # with its compile
    t0 = time.perf_counter()
    initial = compaction.deposit(config)
    out["deposit_s"] = time.perf_counter() - t0
    for key in ("build_first_s", "build_s"):  # (the first with its compiles)
        t0 = time.perf_counter()
        compaction.build(config, initial)
        out[key] = time.perf_counter() - t0
    out["deposit_state"] = packing_cost(config, initial, repeats)
    print(f"L = {side:g}: deposit {out['deposit_s']:.2f} s, {out['deposit_state']}", flush=True)

    RUNS.mkdir(parents=True, exist_ok=True)
    path = RUNS / f"L{side:g}.h5"
    found = path.exists() and study.resume(path, study.Kind.COMPACTION)
    run = found if found else study.new_compaction(config, text, path, overwrite=True)
    start_steps = run.progress.scenes[0].steps
    record = path.with_suffix(".chunks.json")
    chunks = earlier_chunks(record, start_steps) if found else []

    def on_chunk(states, progress, steps_per_second: float) -> None:
        p = progress.scenes[0]
        seconds = (p.steps - (chunks[-1]["steps"] if chunks else start_steps)) / steps_per_second
        chunks.append({"seconds": seconds, "steps": p.steps, "slots": int(states.contacts.capacity)})
        write_json(record, chunks)
        print(f"  L = {side:g}: {p.steps} steps, {seconds:.2f} s, {chunks[-1]['slots']} slots", flush=True)

    study.advance(run, on_chunk=on_chunk)
    progress = run.progress.scenes[0]
    model, state = study.scene(run)
    out["compaction"] = {
        "blocked": progress.blocked,
        "steps": progress.steps,
        "time_tau": progress.steps * float(model.solver.dt),
        "wall_s": progress.wall_time,
        "resumed": bool(found),
        "porosity": float(np.asarray(compaction.porosity(model, state))),
        "chunks": chunks,
    }
    t0 = time.perf_counter()
    run.save()  # what every checkpoint costs (the finished run's file: state, series, results)
    out["checkpoint_s"] = time.perf_counter() - t0
    out["file_mb"] = path.stat().st_size / 1e6
    live = sum(a.nbytes for a in jax.live_arrays())
    out["live_xla_gb"] = live / 1e9
    final = np.asarray(state.position, float)
    out["dense_00"] = packing_cost(config, final, repeats)
    config11, _ = side_config(side, "law.mu_t=1.0", "law.mu_n=1.0")
    out["dense_11_law_on_00_packing"] = packing_cost(config11, final, repeats)
    out["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # (kB on Linux)
    return out


def earlier_chunks(record: Path, resumed_at: int) -> list[dict]:
    """The chunks a resumed run took in its earlier sittings (``runs/scale/L{L}.chunks.json``,
    written after every chunk), up to the checkpoint it resumes from: chunks past it were
    lost with their sitting and are run again."""
    if not record.exists():
        return []
    return [c for c in read_json(record) if c["steps"] <= resumed_at]


def chunk_costs(chunks: list[dict]) -> dict:
    """Compile and buffer-growth costs from the chunks' times: a chunk that compiled (the
    first, and each after the slots grew) minus the median of the other chunks at the same
    slot count (the step's cost grows with the slots).  With a warm compilation cache (a
    side run before) the compiles are file reads."""
    if not chunks:
        return {"compile_s": None, "growths": 0, "growth_s": [], "slots": []}
    seconds = np.array([c["seconds"] for c in chunks])
    slots = np.array([c["slots"] for c in chunks])
    compiled = [0] + [k for k in range(1, len(chunks)) if slots[k] != slots[k - 1]]

    def extra(k: int) -> float:
        same = [i for i in range(len(chunks)) if slots[i] == slots[k] and i not in compiled]
        return float(seconds[k] - np.median(seconds[same])) if same else float("nan")

    return {
        "compile_s": extra(0),
        "growths": len(compiled) - 1,
        "growth_s": [extra(k) for k in compiled[1:]],
        "slots": sorted({int(x) for x in slots}),
    }


def run_ns_per_slot_iteration(part: dict) -> float:
    """The whole compaction's wall time per slot and iteration, Σ chunk seconds over
    Σ steps·slots·K: every overhead included (detection, the rest test, series, compiles),
    averaged over thousands of steps — steadier than one step's timing."""
    chunks, previous, work, seconds = part["compaction"]["chunks"], 0, 0.0, 0.0
    for c in chunks:
        work += (c["steps"] - previous) * c["slots"] * part["dense_00"]["K"]
        previous, seconds = c["steps"], seconds + c["seconds"]
    return seconds / work * 1e9 if work else float("nan")


def merge(parts: list[dict], timings: list[dict | None]) -> dict:
    """The bench document; a side's separate timing pass (``--timing``) replaces the
    iteration costs measured in its compaction process."""
    parts = [{**p, **(t or {})} for p, t in zip(parts, timings, strict=True)]
    parts = sorted(parts, key=lambda p: p["n"])
    base = parts[0]["dense_00"]["ns_per_slot_iteration"]
    return {
        "machine": machine(),
        "jax": jax.__version__,
        "dtype": "float64",
        "batch_size": 1,
        "repeats": [p.get("repeats", 5) for p in parts],
        "command": "python experiments/scale.py --sides " + " ".join(f"{p['L']:g}" for p in parts),
        "config": "configs/paper.toml with scene.box = [L, L] (N = 1.624 L², M = 1.6 L² ρR³)",
        "L": [p["L"] for p in parts],
        "n": [p["n"] for p in parts],
        "ns_per_slot_iteration": [p["dense_00"]["ns_per_slot_iteration"] for p in parts],
        "ns_per_slot_iteration_ratio_to_smallest": [
            p["dense_00"]["ns_per_slot_iteration"] / base for p in parts
        ],
        "run_ns_per_slot_iteration": [run_ns_per_slot_iteration(p) for p in parts],
        "run_ns_per_slot_iteration_ratio_to_smallest": [
            run_ns_per_slot_iteration(p) / run_ns_per_slot_iteration(parts[0]) for p in parts
        ],
        "ns_per_slot_iteration_deposit": [p["deposit_state"]["ns_per_slot_iteration"] for p in parts],
        "problem_slot_mb": [p["dense_00"].get("problem_slot_mb") for p in parts],
        "problem_bytes_per_slot": [p["dense_00"].get("problem_bytes_per_slot") for p in parts],
        "ns_per_slot_iteration_11": [p["dense_11_law_on_00_packing"]["ns_per_slot_iteration"] for p in parts],
        "morton_order_speedup": [
            p["dense_00_rebuilt"]["scene_step_s"] / p["dense_00_rebuilt_morton"]["scene_step_s"]
            if "dense_00_rebuilt_morton" in p
            else None
            for p in parts
        ],
        "steps_per_s_dense_00": [1.0 / p["dense_00"]["scene_step_s"] for p in parts],
        "contact_slots_dense_00": [p["dense_00"]["contact_slots"] for p in parts],
        "compaction_wall_s": [
            p["compaction"]["wall_s"] if p["compaction"]["blocked"] else None for p in parts
        ],
        "compaction_steps": [p["compaction"]["steps"] for p in parts],
        "compaction_porosity": [p["compaction"]["porosity"] for p in parts],
        "peak_rss_gb": [p["peak_rss_gb"] for p in parts],
        "live_xla_gb": [p["live_xla_gb"] for p in parts],
        "deposit_s": [p["deposit_s"] for p in parts],
        "checkpoint_s": [p.get("checkpoint_s") for p in parts],
        "file_mb": [p.get("file_mb") for p in parts],
        "build_s": [p["build_s"] for p in parts],
        "build_first_s": [p.get("build_first_s") for p in parts],
        "chunk_costs": [chunk_costs(p["compaction"]["chunks"]) for p in parts],
        "parts": parts,
    }


def figure(bench: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from figures import save_figure

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.6))
    n = np.array(bench["n"])
    a.semilogx(n, bench["run_ns_per_slot_iteration"], "k*-", label="whole compaction (all overheads)")
    a.semilogx(n, bench["ns_per_slot_iteration"], "o-", label="dense (0,0)")
    a.semilogx(n, bench["ns_per_slot_iteration_11"], "s-", label="(1,1) law, same packing")
    a.semilogx(n, bench["ns_per_slot_iteration_deposit"], "^-", label="deposit")
    a.axhline(1.1 * bench["ns_per_slot_iteration"][0], ls=":", c="gray", label="1.1 × N = 1015")
    a.set(xlabel="N", ylabel="ns per slot and Jacobi iteration", ylim=(0, None))
    a.legend(fontsize=8)
    wall = [w if w is not None else np.nan for w in bench["compaction_wall_s"]]
    b.loglog(n, wall, "o-", label="(0,0) compaction to blocked")
    b.loglog(n, wall[0] * n / n[0], ":", c="gray", label="∝ N")
    b.axhline(900, ls="--", c="r", lw=0.8, label="15 min")
    b.set(xlabel="N", ylabel="wall time [s]")
    b.legend(fontsize=8)
    fig.suptitle(
        f"cdjax cost against N ({bench['machine'].split(',')[0]}, float64, jax {bench['jax']})", fontsize=9
    )
    save_figure(fig, OUT / "bench.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sides", type=float, nargs="+", default=[25.0, 50.0, 100.0, 200.0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--child", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--timing-child", type=float, help=argparse.SUPPRESS)
    ap.add_argument(
        "--timing",
        action="store_true",
        help="(after the compactions) time the iterations again, each side alone",
    )
    ap.add_argument("--report", action="store_true", help="merge the saved parts only")
    args = ap.parse_args()
    parts_dir = OUT / "parts"
    if args.child is not None:
        write_json(parts_dir / f"L{args.child:g}.json", measure_side(args.child, args.repeats))
        return
    if args.timing_child is not None:
        side = args.timing_child
        write_json(parts_dir / f"L{side:g}_timing.json", measure_timing(side, args.repeats))
        return
    if args.timing:
        for side in args.sides:
            cmd = [sys.executable, __file__, "--timing-child", str(side), "--repeats", str(args.repeats)]
            subprocess.run(cmd, check=True)
    elif not args.report:
        for side in args.sides:
            if (parts_dir / f"L{side:g}.json").exists():
                print(f"L = {side:g}: done before ({parts_dir / f'L{side:g}.json'})")
                continue
            cmd = [sys.executable, __file__, "--child", str(side), "--repeats", str(args.repeats)]
            subprocess.run(cmd, check=True)
    done = [s for s in args.sides if (parts_dir / f"L{s:g}.json").exists()]
    bench = merge(
        [read_json(parts_dir / f"L{s:g}.json") for s in done],
        [read_json(parts_dir / f"L{s:g}_timing.json") for s in done],
    )
    write_json(OUT / "bench.json", bench)
    figure(bench)
    print(
        json.dumps({k: bench[k] for k in ("n", "ns_per_slot_iteration", "compaction_wall_s", "peak_rss_gb")})
    )


if __name__ == "__main__":
    main()
