"""The paper's scene at (μ_t, μ_n) = (0,0) and (1,1), and how sensitive the result is to
the cohesion range d_coh and to the rest criterion's thresholds.

    python experiments/paper_points.py [--only NAME ...] [--runs DIR]

Each variant is a full compaction of configs/paper.toml (one seed) with --set style
overrides; run files go to ``--runs`` (default runs/paper_points, resumable: a finished
file is reused, an interrupted one resumed), the summary to
experiments/results/paper_points/{summary.json,README.md}.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax

from cdjax import compaction, io, study
from cdjax import config as cfgmod
from cdjax.params import use_precision

ROOT = Path(__file__).resolve().parents[1]
STRICT = [
    "rest.piston_drift=5e-7",
    "rest.porosity_window=0.0",  # the drift test alone, as when these were measured
    "rest.contact_drift=5e-6",
    "rest.force_balance=0.01",
    "rest.window=200.0",
]
LOOSE = [
    "rest.piston_drift=2e-4",
    "rest.contact_drift=2e-3",
    "rest.force_balance=0.1",
    "rest.window=50.0",
]
TORQUES = {"00": ["law.mu_t=0.0", "law.mu_n=0.0"], "11": ["law.mu_t=1.0", "law.mu_n=1.0"]}
VARIANTS = {}
for tag, law in TORQUES.items():
    VARIANTS[f"{tag}_default"] = law
    VARIANTS[f"{tag}_dcoh0.01"] = [*law, "law.d_coh=0.01"]
    VARIANTS[f"{tag}_dcoh0.2"] = [*law, "law.d_coh=0.2", "solver.margin=0.25"]
    VARIANTS[f"{tag}_rest_strict"] = [*law, *STRICT]
    VARIANTS[f"{tag}_rest_loose"] = [*law, *LOOSE]
    VARIANTS[f"{tag}_K20"] = [*law, "solver.iterations=20"]
    VARIANTS[f"{tag}_K200"] = [*law, "solver.iterations=200"]
    VARIANTS[f"{tag}_dt0.05"] = [*law, "solver.dt=0.05", "rest.max_time=20000.0"]
    VARIANTS[f"{tag}_seed1"] = [*law, "scene.seed=1"]
    VARIANTS[f"{tag}_seed2"] = [*law, "scene.seed=2"]
    VARIANTS[f"{tag}_plain_walls"] = [*law, "law.wall_friction=false", "law.wall_cohesion=false"]


def run_variant(name: str, overrides: list[str], runs: Path) -> dict:
    path = runs / f"{name}.h5"
    if path.exists():
        status = io.read_status(path, "compaction")
        if status in ("blocked", "not blocked"):
            return {"status": status, **io.read_run(path).results}
        run = study.resume(path, study.Kind.COMPACTION)
        print(f"[{name}] resuming at step {run.progress.scenes[0].steps}", flush=True)
    else:
        config, text = cfgmod.load(compaction.CompactionConfig, ROOT / "configs" / "paper.toml", overrides)
        use_precision(config.solver.dtype)
        run = study.new_compaction(config, text, path)
    config, initial = run.config, run.initial[0]

    def show(st, runs, rate):
        pr = runs.scenes[0]
        if (pr.steps // config.output.chunk) % 10 == 0:
            s = pr.series
            print(
                f"[{name}] t = {pr.steps * config.solver.dt:7.0f} τ  h = {s.piston_height[-1]:7.3f} R  "
                f"E = {s.porosity[-1]:.4f}  v_p = {s.piston_velocity[-1]:+.1e}  {rate:5.0f} steps/s",
                flush=True,
            )

    results = study.advance(run, on_chunk=show)
    progress = run.progress.scenes[0]
    status = "blocked" if progress.blocked else "not blocked"
    out = {
        "status": status,
        **results,
        "steps": progress.steps,
        "wall_time_s": progress.wall_time,
        "initial_porosity": compaction.deposit_porosity(initial, config.scene.box),
    }
    print(
        f"[{name}] {status}: E = {results['porosity']:.4f}, sigma_zz/p = {results['sigma_zz']:.3f} "
        f"({results['sigma_zz_plus']:+.3f}, {results['sigma_zz_minus']:+.3f}), "
        f"t = {results['sim_time']:.0f}, {progress.steps} steps, {progress.wall_time:.0f} s",
        flush=True,
    )
    return out


PAPER = {"00": (0.54, 1.0, 2.2, -1.2), "11": (0.82, 1.0, 1.1, -0.1)}


def report(runs: Path, results_dir: Path) -> None:
    """Summary (JSON + Markdown table) of every finished run file in ``runs``."""
    rows = {}
    for name in VARIANTS:
        path = runs / f"{name}.h5"
        if not path.exists():
            continue
        run = io.read_run(path)
        status = str(run.attrs["status"])
        r = dict(run.results)
        if status not in ("blocked", "not blocked"):
            status = f"cut at {r['sim_time']:.0f} τ, not blocked"
        r.update(
            status=status,
            overrides=VARIANTS[name],
            device=str(run.attrs["device"]),
            dtype=str(run.attrs["dtype"]),
            initial_porosity=compaction.deposit_porosity(run.initial, tuple(run.config["scene.box"])),
        )
        rows[name] = r
    summary = {
        "command": "python experiments/paper_points.py; python experiments/paper_points.py --report",
        "machine": f"{platform.machine()} {platform.processor() or ''}, 2 cores (runs two at a time)".strip(),
        "jax_version": jax.__version__,
        "paper": {"E_00": 0.54, "E_11": 0.82, "table1_00": [1.0, 2.2, -1.2], "table1_11": [1.0, 1.1, -0.1]},
        "variants": rows,
    }
    results_dir.mkdir(parents=True, exist_ok=True)
    (results_dir / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
    lines = [
        "| variant | overrides | status | E | σ_zz/p | σ⁺_zz/p | σ⁻_zz/p | coordination "
        "| t_block [τ] | steps | wall [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        over = ", ".join(o for o in r["overrides"] if not o.startswith(("law.mu_t", "law.mu_n"))) or "—"
        lines.append(
            f"| {name} | {over} | {r['status']} | {r['porosity']:.4f} | {r['sigma_zz']:.3f} | "
            f"{r['sigma_zz_plus']:.3f} | {r['sigma_zz_minus']:.3f} | {r['coordination']:.2f} | "
            f"{r['sim_time']:.0f} | {r['steps']} | {r['wall_time_s']:.0f} |"
        )
    for tag, (e, s, sp, sm) in PAPER.items():
        lines.append(f"| paper ({tag[0]},{tag[1]}) | | | {e:.2f} | {s} | {sp} | {sm} | | | | |")
    (results_dir / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--only", nargs="*", default=None, help=f"variants to run (default all): {list(VARIANTS)}"
    )
    parser.add_argument("--runs", default=str(ROOT / "runs" / "paper_points"))
    parser.add_argument("--results", default=str(ROOT / "experiments" / "results" / "paper_points"))
    parser.add_argument("--report", action="store_true", help="only summarise the finished run files")
    args = parser.parse_args()
    runs = Path(args.runs)
    if args.report:
        report(runs, Path(args.results))
        return 0
    runs.mkdir(parents=True, exist_ok=True)
    results_dir = Path(args.results)
    results_dir.mkdir(parents=True, exist_ok=True)
    summary_path = results_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {"variants": {}}
    for name in args.only or list(VARIANTS):
        t0 = time.perf_counter()
        result = run_variant(name, VARIANTS[name], runs)
        result["overrides"] = VARIANTS[name]
        summary["variants"][name] = result
        summary["machine"] = f"{platform.machine()}, {platform.processor() or 'cpu'}, 2 cores"
        summary["jax_version"] = jax.__version__
        summary["command"] = "python experiments/paper_points.py"
        tmp = summary_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(summary, indent=1, sort_keys=True))
        tmp.replace(summary_path)
        print(f"[{name}] done in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
