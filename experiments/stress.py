"""Stresses you can quote: σ⁺/σ⁻ and coordination of a blocked state from a converged
solve of that state, against a reference run converged all the way (issue 33).

    python experiments/stress.py --stage runs      # the 16-seed default and reference runs
    python experiments/stress.py --stage polish    # polish settings on both, summary.json
    python experiments/stress.py --stage report    # sigma_plus.png from the saved stages

Scene "small16" of experiments/speed_vs_error.py (N = 300, 12R × 12R, (0, 0), 16 deposit
seeds as one batch).  The default run is configs/fig5.toml's solver (K = 20 Nesterov,
dt = 0.2 τ, float64); the reference is dt = 0.05 τ, K = 100 — both to their blocked
states with the config's rest criterion.  Their run files are shared with
speed_vs_error.py (runs/speed_vs_error/small16_*.h5; a finished run is not run again).
The bias of a measurement is the seed mean of the paired differences (same deposits)
against the reference, relative to the reference's seed mean, with its SEM.
Results: experiments/results/stress/ (summary.json, polish.json, figure).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import benchlib
import numpy as np
import speed_vs_error as sve
from figures import save_figure

from cdjax import polish, study
from cdjax.params import use_precision
from cdjax.statistics import mean_sem

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "stress"
SCENE = "small16"
DEFAULT = "K20_dt0.2_float64_nesterov"
REFERENCE = "reference"


def runs() -> dict[str, dict]:
    """The default and the reference run (run, resumed or reused), per-seed results."""
    variants = sve.variants(SCENE)
    return {
        name: sve.run_variant(SCENE, name, variants[name], sve.SCENES[SCENE]["seeds"])
        for name in (DEFAULT, REFERENCE)
    }


#: Polish settings tried (name → cdjax.polish.PolishConfig fields): K at the run's dt,
#: and the polish time step at K = 100 over 5 τ and over 20 τ.
POLISHES = {
    "K200_dt-run_5tau": {"steps": 25, "iterations": 200},
    "K1000_dt-run_5tau": {"steps": 25, "iterations": 1000},
    **{
        f"K100_dt{dt}_{tau}tau": {"steps": round(tau / dt), "iterations": 100, "dt": dt}
        for tau in (5, 20)
        for dt in (0.2, 0.1, 0.05, 0.025, 0.0125)
    },
    # from zero impulses: do the positions alone determine the forces?
    "K1000_dt-run_5tau_cold": {"steps": 25, "iterations": 1000, "warm_start": False},
    "K100_dt0.05_20tau_cold": {"steps": 400, "iterations": 100, "dt": 0.05, "warm_start": False},
}
FIELDS = ("sigma_zz", "sigma_zz_plus", "sigma_zz_minus", "coordination")


def polished(name: str, done: dict) -> dict[str, dict]:
    """Every polish of POLISHES (not in ``done``) applied to run ``name``'s 16 blocked
    states: per seed σ, σ⁺, σ⁻ (units of p), coordination, the largest displacement and
    the last step's residual."""
    run = study.resume(sve.RUNS / f"{SCENE}_{name}.h5", study.Kind.SWEEP)
    if not run.finished:
        raise SystemExit(f"{name} has not finished: run --stage runs first")
    p = float(run.config.piston.pressure)
    out = dict(done)
    for label, fields in POLISHES.items():
        if label in out:
            continue
        t0 = time.perf_counter()
        _, res = polish.polish(run.models, run.states, polish.PolishConfig(**fields))
        zz = np.asarray(res.stress)[:, :, 2, 2] / p
        out[label] = {
            "settings": fields,
            "sigma_zz": zz[:, 0].tolist(),
            "sigma_zz_plus": zz[:, 1].tolist(),
            "sigma_zz_minus": zz[:, 2].tolist(),
            "coordination": np.asarray(res.coordination).tolist(),
            "max_displacement": np.asarray(res.displacement).tolist(),
            "residual": np.asarray(res.residual).tolist(),
            "wall_s": time.perf_counter() - t0,
        }
        print(f"{name} {label}: sigma+ {zz[:, 1].mean():.3f} p, {time.perf_counter() - t0:.0f} s", flush=True)
    return out


def paired_bias(values: list[float], reference: list[float]) -> dict[str, float]:
    """Seed mean of the paired differences relative to the reference's seed mean, and
    its SEM (σ of the differences / √n, over the same mean)."""
    diff = np.asarray(values) - np.asarray(reference)
    scale = abs(float(np.mean(reference)))
    return {"rel_bias": float(np.mean(diff)) / scale, "rel_sem": float(mean_sem(diff)[1]) / scale}


def _is_dt_cut(name: str, which: str) -> bool:
    """Whether a summary row is a warm polish of run ``which`` at K = 100 (the dt cut)."""
    return name.startswith(which + " + K100") and not name.endswith("_cold")


def summary(run_rows: dict, polishes: dict) -> dict:
    """summary.json: every variant (the unpolished default, each polish of the default
    and of the reference) against the reference run's own blocked-state values."""
    ref = run_rows[REFERENCE]
    rows = [{"name": "default, unpolished (rest-window mean)", **{f: run_rows[DEFAULT][f] for f in FIELDS}}]
    for run_name in (DEFAULT, REFERENCE):
        for label, r in polishes[run_name].items():
            rows.append({"name": f"{'default' if run_name == DEFAULT else 'reference'} + {label}", **r})
    table = []
    for r in rows:
        row = {"name": r["name"]}
        for f in FIELDS:
            m, e = mean_sem(np.asarray(r[f]))
            row[f] = [float(m), float(e)]
        for f in ("sigma_zz_plus", "sigma_zz_minus", "coordination"):
            row[f"{f}_vs_reference"] = paired_bias(r[f], ref[f])
        table.append(row)
    chosen = next(t for t in table if t["name"] == f"default + {CHOSEN}")
    return {
        "scene": "small16: N = 300, 12R x 12R, (0, 0), 16 deposit seeds (experiments/speed_vs_error.py)",
        "default": "K = 20 Nesterov, dt = 0.2 tau, float64 (configs/fig5.toml)",
        "reference": "K = 100 Nesterov, dt = 0.05 tau, float64, to its own blocked state",
        "n_seeds": len(ref["sigma_zz_plus"]),
        "reference_values": {f: list(mean_sem(np.asarray(ref[f]))) for f in FIELDS},
        "polish": CHOSEN,
        "sigma_plus_rel_bias": chosen["sigma_zz_plus_vs_reference"]["rel_bias"],
        "sigma_plus_rel_bias_sem": chosen["sigma_zz_plus_vs_reference"]["rel_sem"],
        "sigma_minus_rel_bias": chosen["sigma_zz_minus_vs_reference"]["rel_bias"],
        "sigma_minus_rel_bias_sem": chosen["sigma_zz_minus_vs_reference"]["rel_sem"],
        "sigma_plus_range_over_polish_dt": {
            which: [
                min(t["sigma_zz_plus"][0] for t in table if _is_dt_cut(t["name"], which)),
                max(t["sigma_zz_plus"][0] for t in table if _is_dt_cut(t["name"], which)),
            ]
            for which in ("default", "reference")
        },
        "verdict": verdict(table),
        "variants": table,
    }


#: The polish the summary's headline numbers are for, chosen before the study: the
#: reference's own solver over 20 τ.  Every other warm polish gives σ⁺ within ±3% of it
#: (the variants' table).
CHOSEN = "K100_dt0.05_20tau"


def verdict(table: list[dict]) -> str:
    """The study's answer in words, from the summary's table."""
    row = {t["name"]: t for t in table}

    def bias(name: str) -> str:
        b = row[name]["sigma_zz_plus_vs_reference"]
        return f"{100 * b['rel_bias']:+.1f} ± {100 * b['rel_sem']:.1f}%"

    def spread(which: str) -> str:
        values = [t["sigma_zz_plus"][0] for t in table if _is_dt_cut(t["name"], which)]
        return f"{min(values):.2f}-{max(values):.2f} p"

    return (
        "A polish does not remove the default's sigma+ bias: unpolished "
        f"{bias('default, unpolished (rest-window mean)')}, "
        f"polished ({CHOSEN}) {bias('default + ' + CHOSEN)}. "
        "Warm polishes (impulses rescaled to the polish dt) at K = 100-1000 and dt = 0.0125-0.2 tau leave "
        f"each run's sigma+ where it was: default {spread('default')}, reference {spread('reference')}. "
        "From zero impulses the same positions carry less: default + K1000 cold "
        f"{bias('default + K1000_dt-run_5tau_cold')}, reference + K1000 cold "
        f"{bias('reference + K1000_dt-run_5tau_cold')}, with sigma and the coordination unchanged. "
        "The contact forces of the hyperstatic cohesive packing are not fixed by its positions (a "
        "self-stress, selected by the forces the solver starts from: the history), and the default's and "
        "the reference's compactions end in different force networks: sigma+/sigma- are a property of "
        "the whole trajectory's dt, not an end-of-run convergence error."
    )


def figure(polishes: dict, runs_: dict, path: Path) -> None:
    """σ⁺ (seed mean ± SEM) against the polish's time step, for 5 τ and 20 τ of polish,
    of the default's and of the reference's blocked states, and from zero impulses; the
    runs' own values as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 5.4))
    for run_name, colour, run_dt in ((DEFAULT, "C0", 0.2), (REFERENCE, "C3", 0.05)):
        label = "default" if run_name == DEFAULT else "reference"
        for tau, style in ((5, "o--"), (20, "s-")):
            chosen = [
                v for k, v in polishes[run_name].items() if k.endswith(f"_{tau}tau") and "dt" in v["settings"]
            ]
            rows = sorted(((v["settings"]["dt"], v) for v in chosen), key=lambda r: r[0])
            dts = [dt for dt, _ in rows]
            stats = [mean_sem(np.asarray(v["sigma_zz_plus"])) for _, v in rows]
            ax.errorbar(
                dts,
                [m for m, _ in stats],
                [e for _, e in stats],
                fmt=style,
                color=colour,
                capsize=2,
                label=f"{label}'s blocked states, polished {tau} τ (K = 100)",
            )
        cold = {k: v for k, v in polishes[run_name].items() if k.endswith("_cold")}
        for v in cold.values():
            dt = v["settings"].get("dt", run_dt)
            m, e = mean_sem(np.asarray(v["sigma_zz_plus"]))
            ax.errorbar([dt], [m], [e], fmt="D", mfc="none", color=colour, capsize=2)
        m, e = mean_sem(np.asarray(runs_[run_name]["sigma_zz_plus"]))
        ax.axhspan(m - e, m + e, color=colour, alpha=0.15)
        ax.axhline(m, color=colour, lw=0.8, label=f"{label} run, rest-window mean")
    ax.plot([], [], "D", mfc="none", color="grey", label="polished from zero impulses (K = 100, 1000)")
    ax.set_xscale("log")
    dts = [0.0125, 0.025, 0.05, 0.1, 0.2]
    ax.set_xticks(dts, [str(d) for d in dts])
    ax.minorticks_off()
    ax.set_xlabel("polish time step dt [τ]")
    ax.set_ylabel("σ⁺_zz / p (16 seeds, mean ± SEM)")
    ax.set_title("σ⁺ of a blocked state: kept by a warm re-solve, not by its positions", fontsize=10)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    save_figure(fig, path, dpi=130)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--stage", choices=("runs", "polish", "report"), required=True)
    args = parser.parse_args(argv)
    use_precision("float64")
    if args.stage == "runs":
        out = runs()
        benchlib.write_json(OUT / "runs.json", out)
    if args.stage == "polish":
        done = benchlib.read_json(OUT / "polish.json", {})
        for name in (DEFAULT, REFERENCE):
            done[name] = polished(name, done.get(name, {}))
            benchlib.write_json(OUT / "polish.json", done)  # each finished run's polishes
        benchlib.write_json(OUT / "summary.json", summary(benchlib.read_json(OUT / "runs.json"), done))
    if args.stage in ("polish", "report"):
        figure(
            benchlib.read_json(OUT / "polish.json"),
            benchlib.read_json(OUT / "runs.json"),
            OUT / "sigma_plus.png",
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
