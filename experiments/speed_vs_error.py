"""Speed against error: iterations K, time step dt, dtype and solver variant.

    python experiments/speed_vs_error.py --scene small [--seeds 4] [--only NAME ...]
    python experiments/speed_vs_error.py --scene paper00 --seeds 1
    python experiments/speed_vs_error.py --report
    python experiments/speed_vs_error.py --scene paper00 --cut reference --only reference

Every variant is a compaction to the blocked state of the same deposits (``--seeds``
seeds, run as one batch through :mod:`cdjax.sweep`), timed; its error is measured
against the scene's reference variant (float64, dt = 0.05, K = 200,
Nesterov) in the final porosity, σ_zz⁺, σ_zz⁻ (seed by seed, then averaged: the deposits
are the same, so the pairing removes the deposit noise; what remains is the chaotic
sensitivity of a compaction to any perturbation, which is reported beside it), the
largest overlap and the mean residual.

Scenes: ``small`` (N = 300, 12R × 12R, piston 230.4 ρR³ so that F/M is the paper's,
4 seeds), ``paper00`` and ``paper11`` (the paper's
scene at (μ_t, μ_n) = (0, 0) and (1, 1), one seed).  Results go to
experiments/results/speed_vs_error/ (runs.json, table.csv, pareto.png); run files to
runs/speed_vs_error/ (a finished variant is not run again, an interrupted one resumes).
The wall times stored with the runs are those of the run (which may have shared the
machine); the Pareto plot's time axis must come from timings on an idle machine.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
import time
from pathlib import Path

import benchlib
import jax
import numpy as np
from figures import save_figure

import cdjax
from cdjax import batch, compaction, io, study, sweep
from cdjax import config as cfgmod
from cdjax.params import use_precision
from cdjax.statistics import mean_sem

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "speed_vs_error"
RUNS = ROOT / "runs" / "speed_vs_error"

SCENES = {
    "small": {
        "config": "configs/fig5.toml",
        # the piston's mass scaled with the area (1000·144/625 ρR³): the same load per
        # mass, hence the same piston dynamics, as in the paper's scene
        "set": ["scene.n_particles=300", "scene.box=[12.0, 12.0]", "piston.mass=230.4"],
        "mu": (0.0, 0.0),
        "seeds": 4,
    },
    # the same scene with 16 deposits: enough to resolve a seed-mean bias of 0.005 (the
    # paired scatter of one deposit's porosity is ≈ 0.01)
    "small16": {
        "config": "configs/fig5.toml",
        "set": ["scene.n_particles=300", "scene.box=[12.0, 12.0]", "piston.mass=230.4"],
        "mu": (0.0, 0.0),
        "seeds": 16,
    },
    "paper00": {"config": "configs/fig5.toml", "set": [], "mu": (0.0, 0.0), "seeds": 1},
    "paper11": {"config": "configs/fig5.toml", "set": [], "mu": (1.0, 1.0), "seeds": 1},
}

#: The reference: float64, dt = 0.05, K = 200, Nesterov (checked against K = 100 at the
#: same dt: their difference is the reference's own error plus the chaotic floor).
REFERENCE = {"dt": 0.05, "K": 200, "dtype": "float64", "acceleration": "nesterov"}


def variants(scene: str) -> dict[str, dict]:
    """name → solver settings: every K and both solvers at dt = 0.1 (float64), and cuts
    through dt and dtype at K = 50 (and K = 20 at the large dt).  The paper's scene gets a
    smaller cut."""
    out = {"reference": dict(REFERENCE)}
    accs = ("none", "nesterov")
    if scene == "small16":
        # the Pareto that sets the defaults: K and dt around the old default, both
        # solvers and both precisions; the reference at K = 100 (its K = 200 twin on the
        # 4-seed scene differed by −0.0011 ± 0.0052 in E, within the chaotic floor)
        out = {"reference": dict(REFERENCE, K=100)}
        grid = [(k, dt, "float64", "nesterov") for k in (10, 20, 40) for dt in (0.1, 0.2)]
        grid += [(20, dt, "float32", "nesterov") for dt in (0.1, 0.2)]
        grid += [(k, dt, "float64", "none") for k, dt in ((20, 0.1), (40, 0.1), (40, 0.2))]
        grid += [(10, 0.2, "float32", "nesterov")]
        for k, dt, dtype, acc in grid:
            out[f"K{k}_dt{dt}_{dtype}_{acc}"] = {"dt": dt, "K": k, "dtype": dtype, "acceleration": acc}
        return out
    if scene == "small":
        grid = [(k, 0.1, "float64", a) for k in (5, 10, 20, 50, 100, 200) for a in accs]
        grid += [(50, dt, "float64", a) for dt in (0.05, 0.2) for a in accs]
        grid += [(20, 0.2, "float64", a) for a in accs]
        grid += [(50, 0.1, "float32", a) for a in accs]
    else:
        grid = [(k, 0.1, "float64", a) for k in (10, 20, 50, 100) for a in accs]
        grid += [(20, 0.2, "float64", "nesterov"), (50, 0.1, "float32", "nesterov")]
    for k, dt, dtype, acc in grid:
        out[f"K{k}_dt{dt}_{dtype}_{acc}"] = {"dt": dt, "K": k, "dtype": dtype, "acceleration": acc}
    out["reference_K100"] = dict(REFERENCE, K=100)  # is the reference converged in K?
    # the rest criterion decides when a run ends (its cost), not the porosity (the piston
    # stops abruptly): the same solvers with a looser one
    for k, acc in ((50, "none"), (20, "nesterov"), (50, "nesterov")):
        out[f"K{k}_dt0.1_float64_{acc}_rest_loose"] = {
            "dt": 0.1,
            "K": k,
            "dtype": "float64",
            "acceleration": acc,
            "rest": "loose",
        }
    return out


#: Rest criteria besides the config's (rest.* keys).
REST = {
    "loose": {"window": 50.0, "piston_drift": 2e-4, "contact_drift": 2e-3, "force_balance": 0.1},
}


def overrides(scene: str, v: dict, seeds: int) -> list[str]:
    s = SCENES[scene]
    mu_t, mu_n = s["mu"]
    return [
        *s["set"],
        f"sweep.mu_t=[{mu_t}]",
        f"sweep.mu_n=[{mu_n}]",
        f"sweep.seeds={seeds}",
        f"solver.dt={v['dt']}",
        f"solver.iterations={v['K']}",
        f'solver.dtype="{v["dtype"]}"',
        f'solver.acceleration="{v["acceleration"]}"',
        # the rest window and max time are in τ: the same physical criterion at every dt
        "rest.max_time=8000.0",
        *(f"rest.{k}={val}" for k, val in REST.get(v.get("rest", ""), {}).items()),
    ]


def run_variant(scene: str, name: str, v: dict, seeds: int) -> dict:
    """Run (or reuse) one variant; return its per-seed results."""
    RUNS.mkdir(parents=True, exist_ok=True)
    path = RUNS / f"{scene}_{name}.h5"
    if path.exists():
        done = io.read_status(path, "sweep") == "finished"
    else:
        done = False
    if not done:
        if path.exists():
            run = study.resume(path, study.Kind.SWEEP)
        else:
            config, text = cfgmod.load(
                sweep.SweepConfig, ROOT / SCENES[scene]["config"], overrides(scene, v, seeds)
            )
            run = study.new_sweep(config, text, path)
        t0 = time.perf_counter()
        study.advance(run)
        print(f"{scene} {name}: {time.perf_counter() - t0:.0f} s", flush=True)
    stored = io.read_sweep_results(path, sweep.GRID_FIELDS)
    res = {k: v.ravel().tolist() for k, v in stored.arrays.items()}
    res["wall_time_s"] = stored.wall_time
    series = io.read_sweep_series(path, ("max_overlap", "residual_max")).scenes.values()
    res["max_overlap"] = [float(np.max(g.arrays["max_overlap"])) for g in series]
    res["mean_residual"] = [float(np.mean(g.arrays["residual_max"])) for g in series]
    return {"scene": scene, "name": name, **v, **res}


def cut_variant(scene: str, name: str) -> None:
    """End an interrupted run where its checkpoint is: its unfinished scenes are reported
    as cut (``blocked`` false), as at ``rest.max_time``.  For a run whose piston has long
    been at rest but whose rest criterion cannot fire (the μ_n = 0 twist mode, README),
    when waiting for its cut at ``rest.max_time`` is not affordable."""
    path = RUNS / f"{scene}_{name}.h5"
    run = study.resume(path, study.Kind.SWEEP)
    if run.finished:
        raise SystemExit(f"{path} is finished already")
    for p in run.progress.scenes:
        p.finished = True
    t = float(np.max(np.asarray(run.states.time)))
    run.text += f"\n# cut by hand at t = {t:g} τ (experiments/speed_vs_error.py --cut)\n"
    run.save()
    print(f"{path}: cut at t = {t:g} τ")


def step_seconds(scene: str, v: dict, seeds: int, steps: int = 50, repeats: int = 3) -> float:
    """Seconds per scene-step of the variant's batched program (all seeds, every device),
    timed on the deposits after a warm-up: run it on an idle machine.  The cost of a
    step is set by the contact *slots*, not by the contacts in use, and the buffer grows
    with the contacts during a compaction (:func:`cdjax.buffers.contact_slots`): this ×
    the steps to blocking is a lower bound of the run's machine time (up to ~2× low for
    a compaction to a dense packing)."""
    config, _ = cfgmod.load(sweep.SweepConfig, ROOT / SCENES[scene]["config"], overrides(scene, v, seeds))
    models, states, _ = sweep.build_sweep(config)
    budget = np.full(seeds, steps)
    states, _ = batch.advance(models, states, budget, chunk=steps)  # compile and warm up

    def run() -> None:
        out, _ = batch.advance(models, states, budget, chunk=steps)
        jax.block_until_ready(out.position)

    return benchlib.median_time(run, repeats) / (steps * seeds)


def gs_check(scene: str, ks: tuple[int, ...] = (20, 50, 200, 1000), mid_steps: int = 400) -> dict:
    """One step solved by the independent dense Gauss–Seidel reference
    (tests/reference_gs.py, from zero impulses) and by cdjax at several K (warm-started
    from the previous step, as in a run; plain and Nesterov), at two states of the
    reference run's first seed: during the compaction (``mid_steps`` steps from the
    deposit, the piston descending) and the final blocked state.  Reported: the largest
    contact force/couple difference relative to the largest contact force, and the
    largest difference in end-of-step sphere velocity.  In a hyperstatic frictional
    packing the impulses of a step need not be unique (the velocities are): a difference
    in impulses with equal velocities is indeterminacy, not error."""
    sys.path.insert(0, str(ROOT / "tests"))
    from gs_compare import jacobi_errors, reference_of

    reference = study.resume(RUNS / f"{scene}_reference.h5", study.Kind.SWEEP)
    config, initial = reference.config, reference.initial
    final_model, final = study.scene(reference)
    single = sweep.scene_configs(config)[0]
    model, state = compaction.build(single, initial[0], rows=sweep.rows_of(config))
    mid, _ = cdjax.advance(model, state, mid_steps)
    out: dict = {"scene": scene, "K": list(ks), "gs_max_sweeps": 3000, "states": []}
    for label, m0, st in (
        (f"compaction, {mid_steps * single.solver.dt:g} τ from the deposit", model, mid),
        ("final blocked state", final_model, final),
    ):
        t0 = time.perf_counter()
        ref = reference_of(m0, st, tol=1e-10, max_sweeps=3000)
        row = {
            "state": label,
            "contacts": len(ref["i"]),
            "gs_sweeps": int(ref["sweeps"]),
            "gs_converged": bool(ref["converged"]),
            "gs_wall_s": time.perf_counter() - t0,
            "velocity_scale": float(np.max(np.abs(ref["v"]))),  # largest reference |v| [R/τ]
        }
        for acc in ("none", "nesterov"):
            m = dataclasses.replace(m0, acceleration=acc)
            ends: list[np.ndarray] = []
            row[f"relative_error_{acc}"] = jacobi_errors(m, st, ref, ks, ends).tolist()
            row[f"velocity_difference_{acc}"] = [float(np.max(np.abs(v - ref["v"]))) for v in ends]  # [R/τ]
        print(row, flush=True)
        out["states"].append(row)
    return out


def errors(rows: list[dict]) -> list[dict]:
    """Per variant: mean over seeds of |x − x_ref| (paired by seed)."""
    out = []
    by_scene: dict[str, dict[str, dict]] = {}
    for r in rows:
        by_scene.setdefault(r["scene"], {})[r["name"]] = r
    for scene, runs in by_scene.items():
        ref = runs.get("reference")
        if ref is None:
            continue
        for name, r in runs.items():
            row = {
                "scene": scene,
                "name": name,
                "K": r["K"],
                "dt": r["dt"],
                "dtype": r["dtype"],
                "acceleration": r["acceleration"],
                "rest": r.get("rest", "default"),
                "wall_time_s": r["wall_time_s"],
                # machine time per scene to blocking, from idle timings (--time), if measured
                "scene_time_s": r.get("scene_step_s", float("nan")) * float(np.mean(r["steps"])),
                "all_blocked": bool(all(r["blocked"])),
                "mean_steps": float(np.mean(r["steps"])),
            }
            for key in ("porosity", "sigma_zz_plus", "sigma_zz_minus"):
                d = np.asarray(r[key]) - np.asarray(ref[key])
                row[f"err_{key}"] = float(np.mean(np.abs(d)))
                # the seed-mean bias (paired: the same deposits) and its standard error
                row[f"bias_{key}"], row[f"bias_{key}_sem"] = mean_sem(d)
            row["n_seeds"] = len(r["porosity"])
            row["porosity"] = float(np.mean(r["porosity"]))
            row["max_overlap"] = float(np.max(r["max_overlap"]))
            row["mean_residual"] = float(np.mean(r["mean_residual"]))
            out.append(row)
    return out


#: Pareto panels: (table column, axis label, reference line or None).
PANELS = (
    ("err_porosity", "|E − E_ref| (mean over seeds)", 0.01),
    ("err_sigma_zz_plus", "|σ⁺_zz − σ⁺_ref| / p (mean over seeds)", None),
    ("max_overlap", "largest overlap [R]", None),
)


def pareto(rows: list[dict], path: Path) -> None:
    """Error against time, one column per scene, one row per error measure.  The dotted
    line is the difference between the reference and its K = 100 twin (the reference's
    own error plus the chaotic floor: any perturbation of a compaction moves E by this)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # (a scene with its reference only, e.g. the paper scenes so far, has nothing to plot)
    scenes = sorted({r["scene"] for r in rows if r["name"] != "reference"})
    idle = all(np.isfinite(r["scene_time_s"]) for r in rows)  # idle timings for every variant?
    when = (lambda r: r["scene_time_s"]) if idle else (lambda r: r["wall_time_s"])
    fig, axes = plt.subplots(
        len(PANELS), len(scenes), figsize=(5.5 * len(scenes), 3.6 * len(PANELS)), squeeze=False
    )
    for col, scene in enumerate(scenes):
        mine = [r for r in rows if r["scene"] == scene and r["name"] != "reference"]
        twin = next((r for r in mine if r["name"] == "reference_K100"), None)
        for (key, label, line), ax in zip(PANELS, axes[:, col], strict=True):
            for acc, marker, color in (("none", "o", "C0"), ("nesterov", "s", "C1")):
                for dtype, fill in (("float64", "full"), ("float32", "none")):
                    pts = [r for r in mine if r["acceleration"] == acc and r["dtype"] == dtype]
                    if not pts:
                        continue
                    ys = [max(r[key], 1e-5) for r in pts]
                    ax.scatter(
                        [when(r) for r in pts],
                        ys,
                        marker=marker,
                        edgecolors=color,
                        facecolors="none" if fill == "none" else color,  # float32 hollow
                        label=f"{acc}, {dtype}",
                    )
                    for r, y in zip(pts, ys, strict=True):
                        name = f"K{r['K']},dt{r['dt']}" + ("" if r["rest"] == "default" else f",{r['rest']}")
                        ax.annotate(name, (when(r), y), fontsize=5)
            if line is not None:
                ax.axhline(line, color="k", lw=0.8, ls="--", label="1% porosity")
            if twin is not None and key != "max_overlap":
                ax.axhline(max(twin[key], 1e-5), color="gray", lw=0.8, ls=":", label="reference vs K = 100")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_ylabel(label)
            ax.set_title(scene)
        axes[-1, col].set_xlabel(
            "machine time per scene to blocked [s] (idle step timing × steps)"
            if idle
            else "wall time of the batch to blocked [s] (shared machine)"
        )
        axes[0, col].legend(fontsize=7)
    save_figure(fig, path, dpi=120)


def pareto_bias(rows: list[dict], scene: str, path: Path) -> None:
    """The seed-mean porosity bias (± SEM) and σ⁺ bias against the machine time per
    scene to blocking (idle step timing × steps, ``--time``; without it the wall time of
    the batch), one point per variant; the band is the ±0.005 that the defaults must meet."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mine = [r for r in rows if r["scene"] == scene and r["name"] != "reference"]
    idle = all(np.isfinite(r["scene_time_s"]) for r in mine)  # idle step timings (--time)?
    key_t = "scene_time_s" if idle else "wall_time_s"
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, key, label in (
        (axes[0], "porosity", "E − E_ref (seed mean ± SEM)"),
        (axes[1], "sigma_zz_plus", "(σ⁺_zz − σ⁺_ref)/p (seed mean ± SEM)"),
    ):
        for r in mine:
            color = "C1" if r["acceleration"] == "nesterov" else "C0"
            face = color if r["dtype"] == "float64" else "none"
            marker = "s" if r["dt"] >= 0.2 else "o"
            ax.errorbar(
                r[key_t],
                r[f"bias_{key}"],
                yerr=r[f"bias_{key}_sem"],
                fmt=marker,
                mec=color,
                mfc=face,
                ecolor=color,
                capsize=2,
            )
            ax.annotate(
                f"K{r['K']},dt{r['dt']}" + ("" if r["dtype"] == "float64" else ",f32"),
                (r[key_t], r[f"bias_{key}"]),
                fontsize=6,
            )
        if key == "porosity":
            ax.axhspan(-0.005, 0.005, color="0.9", zorder=0, label="|bias| ≤ 0.005")
            ax.legend(fontsize=7, loc="best")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xscale("log")
        ax.set_xlabel(
            "machine time per scene to blocked [s] (idle step timing × steps)"
            if idle
            else f"wall time of the {mine[0]['n_seeds']}-seed batch to blocked [s] (2 cores, idle)"
        )
        ax.set_ylabel(label)
    axes[0].set_title(f"{scene}: orange Nesterov, blue plain; squares dt = 0.2; hollow float32", fontsize=8)
    save_figure(fig, path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scene", choices=sorted(SCENES))
    parser.add_argument("--seeds", type=int)
    parser.add_argument("--only", nargs="*", help="variant names")
    parser.add_argument("--report", action="store_true", help="tables and plot from the finished runs")
    parser.add_argument(
        "--time", action="store_true", help="time every finished variant's step (run on an idle machine)"
    )
    parser.add_argument("--gs-check", metavar="SCENE", help="check the reference step against Gauss–Seidel")
    parser.add_argument(
        "--cut", nargs="*", metavar="NAME", help="end these interrupted runs of --scene (cut_variant)"
    )
    args = parser.parse_args(argv)
    use_precision("float64")  # the reference and most variants; a float32 variant says so itself
    for name in args.cut or []:
        cut_variant(args.scene, name)
    OUT.mkdir(parents=True, exist_ok=True)
    runs_json = OUT / "runs.json"
    rows = benchlib.read_json(runs_json, [])
    if args.scene:
        seeds = args.seeds or SCENES[args.scene]["seeds"]
        for name, v in variants(args.scene).items():
            if args.only and name not in args.only:
                continue
            row = run_variant(args.scene, name, v, seeds)
            rows = [r for r in rows if (r["scene"], r["name"]) != (args.scene, name)] + [row]
            benchlib.write_json(runs_json, rows)
    if args.time:
        for r in rows:
            if (args.only and r["name"] not in args.only) or (args.scene and r["scene"] != args.scene):
                continue
            seeds = len(r["porosity"])
            r["scene_step_s"] = step_seconds(
                r["scene"], {k: r[k] for k in ("dt", "K", "dtype", "acceleration")}, seeds
            )
            print(f"{r['scene']} {r['name']}: {1e3 * r['scene_step_s']:.2f} ms per scene-step", flush=True)
            benchlib.write_json(runs_json, rows)
    if args.gs_check:
        benchlib.write_json(OUT / f"gs_check_{args.gs_check}.json", gs_check(args.gs_check))
    if args.report:
        table = errors(rows)
        if not table:
            print("no scene has its reference run yet: nothing to report")
            return 1
        with open(OUT / "table.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(table[0]))
            w.writeheader()
            w.writerows(table)
        old = [r for r in table if r["scene"] != "small16"]
        if old:
            pareto(old, OUT / "pareto_small4.png")
        if any(r["scene"] == "small16" for r in table):
            pareto_bias(table, "small16", OUT / "pareto.png")
        print(f"wrote {OUT / 'table.csv'} and the Pareto plots")
    return 0


if __name__ == "__main__":
    sys.exit(main())
