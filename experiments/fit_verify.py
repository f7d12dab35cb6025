"""Verification of `cdjax fit`: fit, re-simulate on fresh seeds with the exact laws,
compare with bisection.

    python experiments/fit_verify.py [--scene tiny] [--only NAME ...] [--report]
    python experiments/fit_verify.py --bias NAME ...   # where a verification offset comes from

Every fit (FITS) runs :func:`cdjax.fit.fit` on the scene's fit objective (``fit.seeds``
deposits, fixed horizon, smoothed laws), then :func:`cdjax.fit.verify` re-simulates the
fitted value with the exact laws to the blocked state on 8 fresh deposits (seeds
1000–1007), and :func:`cdjax.fit.bisection` counts the simulations that bisection on
the same objective needs for the same tolerance.  A fit is within tolerance when the
verified mean porosity is within ``fit.tolerance`` of the target, or within two
standard errors of the mean when the seed spread is larger.

Results: experiments/results/fit/ (summary.json with the keys of issue 6, README.md,
fits.png).  Each fit's stages (fit, verification, bisection) are saved to experiments/results/fit/partial.json
as they finish: a stopped study resumes at the stage it was in.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import benchlib  # (first: XLA CPU devices)
import jax
import numpy as np

from cdjax import config as cfgmod
from cdjax import fit
from cdjax.report import mean_sem as report_mean_sem

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "fit"
PARTIAL = OUT / "partial.json"  # finished fits, committed: a later session resumes
BIAS = OUT / "bias_check.json"  # bias_check of finished fits

SCENES = {
    # as experiments/gradient_quality.py: 40 spheres in 6R × 6R, K = 20.  The horizon must
    # reach the blocked state: at (μ_t, μ_n) = (0.2, 0.4) these deposits block at
    # 650–1100 τ (rest window included), and at 400 τ (the first run's horizon,
    # results/fit/first_run_horizon400.json) their porosity is still 0.008 above its blocked
    # value.  The seed spread of this scene is large (0.015–0.036 per deposit), so the
    # objective averages 8 deposits and the fit stops within 0.005 of the target
    "tiny": [
        "scene.n_particles=40",
        "scene.box=[6.0, 6.0]",
        "piston.mass=57.6",
        "solver.iterations=20",
        "fit.horizon=1000.0",
        "fit.seeds=8",
        "fit.tolerance=0.005",
    ],
}
VERIFY_SEEDS, FIRST_VERIFY_SEED = 8, 1000
#: issue 6: the verified mean within 1% (absolute) of the target, or within two standard
#: errors where the seed spread is larger
VERIFY_TOLERANCE = 0.01


def within_tolerance(mean: float, sem: float, target: float) -> bool:
    return bool(abs(mean - target) <= max(VERIFY_TOLERANCE, 2 * sem))


#: name → (free groups, target porosity, target σ⁺ or None, config overrides, start)
FITS: dict[str, tuple[list[str], float, float | None, list[str], list[float] | None]] = {
    **{f"mu_t_{e}": (["mu_t"], e, None, ["law.mu_n=0.0"], [0.3]) for e in (0.62, 0.70, 0.76)},
    **{f"mu_n_{e}": (["mu_n"], e, None, ["law.mu_t=0.0"], [0.3]) for e in (0.62, 0.70, 0.76)},
    "tied_0.76": (["mu_t,mu_n"], 0.76, None, [], [0.3]),
    # (μ_t, μ_n) to a porosity and a σ⁺_zz together: the targets are the objective's
    # values at REFERENCE (so a solution exists); the fit starts elsewhere
    # σ⁺_zz of 8 tiny deposits has a standard error of ~0.2 p and jumps by ±0.5 p between
    # neighbouring parameter values (first run, tolerance 0.1 p: not converged in 12
    # iterations): the σ⁺ tolerance is set to the objective's resolution, 0.3 p
    "two_target": (["mu_t", "mu_n"], float("nan"), float("nan"), ["fit.sigma_tolerance=0.3"], [0.5, 0.1]),
    # the two fits whose verification missed or passed only by the two-sem rule, again
    # with an objective of 16 deposits (half its seed variance): is the miss the
    # objective's seed noise?
    "mu_t_0.7_16seeds": (["mu_t"], 0.70, None, ["law.mu_n=0.0", "fit.seeds=16"], [0.3]),
    "two_target_16seeds": (
        ["mu_t", "mu_n"],
        float("nan"),
        float("nan"),
        ["fit.sigma_tolerance=0.3", "fit.seeds=16"],
        [0.5, 0.1],
    ),
}
REFERENCE = (0.2, 0.4)


def fit_config(name: str, scene: str) -> fit.FitConfig:
    """``configs/fit-small.toml`` with the scene's and the fit's overrides."""
    config, _ = cfgmod.load(
        fit.FitConfig, str(ROOT / "configs" / "fit-small.toml"), [*SCENES[scene], *FITS[name][3]]
    )
    return config


def bias_check(name: str, scene: str, entry: dict, fresh: int = 32) -> dict:
    """Where does a fit's verification offset come from?  The fitted value run to the
    blocked state on the objective's own deposits (against the objective at the fixed
    horizon: the horizon's bias) and on ``fresh`` fresh deposits from seed 1000 (the
    verification's 8 among them: their sampling error)."""
    config = fit_config(name, scene)
    t0 = time.perf_counter()
    own = fit.verify(config, entry["fitted"], config.fit.seeds, config.scene.seed)
    new = fit.verify(config, entry["fitted"], fresh, FIRST_VERIFY_SEED)
    (own_mean, own_sem), (new_mean, new_sem) = (
        report_mean_sem(own["porosity"]),
        report_mean_sem(new["porosity"]),
    )
    return {
        "objective_at_fitted": entry["trajectory"][-1]["porosity_mean"],
        "own_deposits_blocked_mean": own_mean,
        "own_deposits_blocked_sem": own_sem,
        "own_deposits_blocked_all": bool(np.all(own["blocked"])),
        "n_fresh": fresh,
        "fresh_blocked_mean": new_mean,
        "fresh_blocked_sem": new_sem,
        "fresh_blocked_all": bool(np.all(new["blocked"])),
        "fresh_porosity": new["porosity"].tolist(),
        **(_reference_fresh(config, fresh) if name.startswith("two_target") else {}),
        "wall_s": time.perf_counter() - t0,
    }


def _reference_fresh(config: fit.FitConfig, fresh: int) -> dict:
    """The two-target fit's targets are the objective at REFERENCE: that point on the
    same fresh deposits, to set its verification beside."""
    ref = fit.verify(config, dict(zip(("mu_t", "mu_n"), REFERENCE, strict=True)), fresh, FIRST_VERIFY_SEED)
    mean, sem = report_mean_sem(ref["porosity"])
    sigma, sigma_sem = report_mean_sem(ref["sigma_zz_plus"])
    return {
        "reference_fresh_blocked_mean": mean,
        "reference_fresh_blocked_sem": sem,
        "reference_fresh_sigma_zz_plus_mean": sigma,
        "reference_fresh_sigma_zz_plus_sem": sigma_sem,
    }


def one(name: str, scene: str, entry: dict, save: Callable[[dict], None]) -> dict:
    """Fit ``name``, verify it, run its bisection baseline: three stages, each saved
    (``save(entry)``) when done, so that a stopped study resumes at the stage it was in.
    A complete entry has the key ``bisection_simulations``."""
    free, target, sigma, _, start = FITS[name]
    config = fit_config(name, scene)
    groups = fit.parse_free(free)
    if "status" not in entry:
        entry.update(_fit_stage(name, config, groups, target, sigma, start))
        save(entry)
    target, sigma = entry["target_porosity"], entry["target_sigma_zz_plus"]
    if entry["status"] == "converged" and "verified_mean" not in entry:
        t0 = time.perf_counter()
        v = fit.verify(config, entry["fitted"], VERIFY_SEEDS, FIRST_VERIFY_SEED)
        mean, sem = report_mean_sem(v["porosity"])
        entry.update(
            verified_mean=mean,
            verified_sem=sem,
            verified_all_blocked=bool(np.all(v["blocked"])),
            verified_sigma_zz_plus=float(np.mean(v["sigma_zz_plus"])),
            within_tolerance=within_tolerance(mean, sem, target),
            verify_wall_s=time.perf_counter() - t0,
        )
        save(entry)
    elif entry["status"] != "converged":
        entry.update(verified_mean=None, verified_sem=None, within_tolerance=False)
    if len(groups) == 1 and sigma is None:
        t0 = time.perf_counter()
        value, sims, history = fit.bisection(config, groups[0], fit.Targets(porosity=target))
        entry.update(
            bisection_simulations=sims,
            bisection_value=None if np.isnan(value) else value,
            bisection_history=history,
            bisection_wall_s=time.perf_counter() - t0,
        )
    else:
        entry.update(bisection_simulations=None)
    save(entry)
    return entry


def _fit_stage(
    name: str,
    config: fit.FitConfig,
    groups: tuple[tuple[str, ...], ...],
    target: float,
    sigma: float | None,
    start: list[float] | None,
) -> dict:
    if np.isnan(target):  # the two-target fit: targets from the reference point
        evaluate, states = fit.prepared(config, groups)
        e, s, _, _ = evaluate(np.array(REFERENCE), states)
        target, sigma = float(np.mean(e)), float(np.mean(s))
        print(
            f"  {name}: targets E = {target:.4f}, sigma+ = {sigma:.3f} (objective at {REFERENCE})", flush=True
        )
    targets = fit.Targets(porosity=target, sigma_zz_plus=sigma)
    t0 = time.perf_counter()

    def show(r: fit.FitResult) -> None:
        st = r.steps[-1]
        print(
            f"  {name} step {len(r.steps)}: {st.values.tolist()} E = {st.mean:.4f} "
            f"dE = {st.gradient_porosity.tolist()} {st.kind}",
            flush=True,
        )

    result = fit.fit(config, groups, targets, start=None if start is None else np.array(start), on_step=show)
    return {
        "free": [",".join(g) for g in groups],
        "target_porosity": target,
        "target_sigma_zz_plus": sigma,
        "status": result.status,
        "message": result.message,
        "fitted": result.fitted,
        "simulations_used": result.simulations,
        "fit_wall_s": time.perf_counter() - t0,
        "trajectory": [_step_record(st) for st in result.steps],
        "n_verify_seeds": VERIFY_SEEDS,
    }


def _step_record(st: fit.Step) -> dict:
    """One fit iteration as saved in ``partial.json``."""
    sigma_mean, sigma_sem = report_mean_sem(st.sigma_zz_plus)
    return {
        "values": st.values.tolist(),
        "porosity_mean": st.mean,
        "porosity_sem": st.sem,
        "sigma_zz_plus_mean": sigma_mean,
        "sigma_zz_plus_sem": sigma_sem,
        "gradient_porosity": st.gradient_porosity.tolist(),
        "kind": st.kind,
    }


def report(data: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    OUT.mkdir(parents=True, exist_ok=True)
    fits = [data[k] for k in FITS if k in data]
    for f in fits:  # (recomputed: files from runs with another criterion)
        if f.get("verified_mean") is not None:
            ok = within_tolerance(f["verified_mean"], f["verified_sem"], f["target_porosity"])
            f["within_tolerance"] = ok
    keys = (
        "free",
        "target_porosity",
        "target_sigma_zz_plus",
        "fitted",
        "verified_mean",
        "verified_sem",
        "n_verify_seeds",
        "within_tolerance",
        "simulations_used",
        "bisection_simulations",
        "status",
        "message",
    )
    names = [k for k in FITS if k in data]
    scene = data.get("meta", {}).get("scene", "tiny")
    summary = {
        "meta": data.get("meta", {}),
        "fits": [
            {"name": n, "objective_deposits": fit_config(n, scene).fit.seeds, **{k: f.get(k) for k in keys}}
            for n, f in zip(names, fits, strict=True)
        ],
    }
    benchlib.write_json(OUT / "summary.json", summary)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name in FITS:
        if name in data:
            traj = data[name]["trajectory"]
            ax.plot(range(1, len(traj) + 1), [t["porosity_mean"] for t in traj], "o-", label=name)
            ax.axhline(data[name]["target_porosity"], ls=":", lw=0.8, color=ax.lines[-1].get_color())
    ax.set_xlabel("fit iteration")
    ax.set_ylabel("mean porosity of the fit objective")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(OUT / "fits.png", dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="tiny", choices=sorted(SCENES))
    ap.add_argument("--only", nargs="*", help="run only these fits")
    ap.add_argument("--report", action="store_true", help="only write the report from the finished fits")
    ap.add_argument(
        "--bias", nargs="*", metavar="NAME", help="bias check of these finished fits (bias_check)"
    )
    args = ap.parse_args()
    data = benchlib.read_json(PARTIAL, {})
    data.setdefault(
        "meta",
        {
            "scene": args.scene,
            "overrides": SCENES[args.scene],
            "machine": benchlib.machine(),
            "jax_version": jax.__version__,
            "verify_seeds": f"{FIRST_VERIFY_SEED}..",
        },
    )
    if args.bias is not None:  # (its own file: a fit may be writing partial.json meanwhile)
        checks = benchlib.read_json(BIAS, {})
        for name in args.bias:
            if name not in checks:
                checks[name] = bias_check(name, args.scene, data[name])
                benchlib.write_json(BIAS, checks)
            print(name, {k: v for k, v in checks[name].items() if k != "fresh_porosity"}, flush=True)
        return
    if not args.report:
        for name in args.only or list(FITS):
            if "bisection_simulations" in data.get(name, {}):
                continue  # complete

            def save(entry: dict, name: str = name) -> None:
                data[name] = entry
                benchlib.write_json(PARTIAL, data)

            one(name, args.scene, data.get(name, {}), save)
            print(
                f"{name}: {data[name]['status']} fitted {data[name]['fitted']} "
                f"verified {data[name].get('verified_mean')}",
                flush=True,
            )
    report(data)


if __name__ == "__main__":
    main()
