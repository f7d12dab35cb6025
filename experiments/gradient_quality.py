"""How good are pathwise derivatives of the porosity?  Autodiff against finite differences
and against the slope of the seed-averaged curve, over the horizon and the smoothing.

    python experiments/gradient_quality.py [--scene tiny] [--seeds 4] [--report]

For each point μ_t ∈ POINTS (μ_n = 0) and each smoothing temperature s ∈ SMOOTHING, one
batched forward-mode run over the seeds gives E(T) and dE/dμ_t(T) at every horizon T
(every ``EVERY`` steps; :func:`cdjax.derivatives.derivatives` with ``every``).  Beside
them, with the same seeds (common random numbers): central finite differences
(E(μ_t + h) − E(μ_t − h))/2h at several h, and the slope of the seed-averaged curve
E(μ_t) on a grid (the quantity a fit needs: a quadratic fit through the grid points
around μ_t).  The exact laws (s = 0) give the bias reference for the smoothed ones:
E_s − E_0 at every point.

Results: experiments/results/gradients/ (gradient_quality.json, derivative_vs_horizon.png,
derivative_vs_smoothing.png).  Partial results are kept in experiments/results/gradients/partial.json:
an interrupted study resumes where it stopped.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import benchlib  # (first: XLA CPU devices)
import jax
import numpy as np
from figures import save_figure

from cdjax import batch, derivatives, fit
from cdjax import config as cfgmod
from cdjax.statistics import mean_sem, sem_along

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "gradients"
PARTIAL = OUT / "partial.json"  # raw per-seed data, committed: a later session resumes

SCENES = {
    # 40 spheres in 6R × 6R (0.68× the paper's areal density), its pressure and load per piston mass;
    # K = 20.  It blocks by ~350 τ at μ_t = 0.
    "tiny": ["scene.n_particles=40", "scene.box=[6.0, 6.0]", "piston.mass=57.6", "solver.iterations=20"],
}
POINTS = (0.1, 0.3, 0.5)
SMOOTHING = (0.0, 0.1, 0.3)
STEPS_FD = (0.02, 0.05, 0.1)
CURVE = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0)
HORIZON_STEPS = 4000  # 400 τ at dt = 0.1
EVERY = 250


def run(scene: str, seeds: int) -> dict:
    config, _ = cfgmod.load(
        fit.FitConfig,
        str(ROOT / "configs" / "fit-small.toml"),
        [*SCENES[scene], f"fit.seeds={seeds}", "fit.smoothing=0.0"],
    )
    exact, states = fit.build_batch(config)  # the exact laws; smoothed copies below
    mesh = batch.scene_mesh()
    data = benchlib.read_json(PARTIAL, {})
    data.setdefault(
        "meta",
        {
            "scene": scene,
            "overrides": SCENES[scene],
            "seeds": seeds,
            "machine": benchlib.machine(),
            "jax_version": jax.__version__,
            "dtype": config.solver.dtype,
        },
    )
    compiled: dict[tuple[str, float], object] = {}

    def program(kind: str, s: float):  # one compiled program per kind and smoothing
        if (kind, s) not in compiled:
            models = derivatives.smoothed(exact, s)
            if kind == "ad":
                f = derivatives.jacobian_function(["mu_t"], HORIZON_STEPS, "forward", every=EVERY)
            else:
                f = derivatives.outcome_function(["mu_t"], HORIZON_STEPS, every=EVERY)
            run = jax.jit(batch.map_scenes(lambda v, m, st: f(m, v, st), mesh, batch.default_layout(mesh), 1))
            compiled[kind, s] = lambda v, st: batch.map_padded(run, (v,), (models, st), mesh)
        return compiled[kind, s]

    def ad(mu_t: float, s: float) -> None:
        key = f"ad_{mu_t}_{s}"
        if key in data:
            return
        t0 = time.perf_counter()
        out, d, overflow = program("ad", s)(np.array([mu_t]), states)
        assert not np.any(np.asarray(overflow)), "buffer overflow: raise fit.neighbor_factor"
        data[key] = {
            "porosity": np.asarray(out.porosity).tolist(),  # (seeds, horizons)
            "d_porosity": np.asarray(d.porosity)[..., 0].tolist(),
            "wall_s": time.perf_counter() - t0,
        }
        benchlib.write_json(PARTIAL, data)
        print(
            f"{key}: E(T_end) = {np.mean(out.porosity[:, -1]):.4f}, {time.perf_counter() - t0:.0f} s",
            flush=True,
        )

    def forward(mu_t: float, s: float) -> None:
        key = f"E_{mu_t:.4f}_{s}"
        if key not in data:
            out, overflow = program("E", s)(np.array([mu_t]), states)
            assert not np.any(np.asarray(overflow)), "buffer overflow: raise fit.neighbor_factor"
            data[key] = np.asarray(out.porosity).tolist()
            benchlib.write_json(PARTIAL, data)

    for s in SMOOTHING:
        for mu_t in POINTS:
            ad(mu_t, s)
    for s in (0.0, 0.1):
        for mu_t in POINTS:
            for h in STEPS_FD:
                forward(mu_t - h, s)
                forward(mu_t + h, s)
        for mu_t in CURVE:
            forward(mu_t, s)
        print(f"finite differences and curve done for s = {s}", flush=True)
    data["horizons_tau"] = (np.arange(1, HORIZON_STEPS // EVERY + 1) * EVERY * config.solver.dt).tolist()
    benchlib.write_json(PARTIAL, data)
    return data


def curve_slope(data: dict, s: float, mu_t: float) -> tuple[np.ndarray, np.ndarray]:
    """Slope of the seed-averaged curve at mu_t (quadratic through the 3 nearest grid
    points, every horizon) and its standard error from the seed spread of the fit."""
    grid = np.array(CURVE)
    near = np.argsort(np.abs(grid - mu_t))[:3]
    x = grid[near]
    curves = np.array([data[f"E_{m:.4f}_{s}"] for m in x])  # (3, seeds, horizons)
    slopes = []
    for seed_curve in np.moveaxis(curves, 1, 0):  # per seed
        c = np.polyfit(x, seed_curve, 2)  # (3, horizons)
        slopes.append(2 * c[0] * mu_t + c[1])
    slopes = np.array(slopes)
    return slopes.mean(0), sem_along(slopes, axis=0)


def report(data: dict) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    horizons = np.array(data["horizons_tau"])
    OUT.mkdir(parents=True, exist_ok=True)
    table = []
    fig, axes = plt.subplots(1, len(POINTS), figsize=(4.2 * len(POINTS), 3.6), sharey=True)
    for ax, mu_t in zip(axes, POINTS, strict=True):
        for s in SMOOTHING:
            d = np.array(data[f"ad_{mu_t}_{s}"]["d_porosity"])  # (seeds, horizons)
            ax.plot(horizons, np.abs(d.mean(0)), label=f"autodiff, s = {s}")
        for h in STEPS_FD:
            up = np.array(data[f"E_{mu_t + h:.4f}_0.0"])
            down = np.array(data[f"E_{mu_t - h:.4f}_0.0"])
            fd = (up - down) / (2 * h)
            ax.plot(horizons, np.abs(fd.mean(0)), "--", label=f"central FD, h = {h}")
        slope, sem = curve_slope(data, 0.0, mu_t)
        ax.plot(horizons, np.abs(slope), "k-", lw=2, label="slope of seed-mean curve")
        ax.set_yscale("log")
        ax.set_xlabel("horizon T [τ]")
        ax.set_title(f"μ_t = {mu_t}, μ_n = 0")
        for k, t in enumerate(horizons):
            row = {
                "mu_t": mu_t,
                "horizon_tau": float(t),
                "curve_slope": float(slope[k]),
                "curve_slope_sem": float(sem[k]),
            }
            for s in SMOOTHING:
                d = np.array(data[f"ad_{mu_t}_{s}"]["d_porosity"])[:, k]
                e = np.array(data[f"ad_{mu_t}_{s}"]["porosity"])[:, k]
                row[f"autodiff_s{s}_mean"], row[f"autodiff_s{s}_sem"] = mean_sem(d)
                row[f"porosity_s{s}"] = float(e.mean())
            for h in STEPS_FD:
                fd = (
                    np.array(data[f"E_{mu_t + h:.4f}_0.0"])[:, k]
                    - np.array(data[f"E_{mu_t - h:.4f}_0.0"])[:, k]
                ) / (2 * h)
                row[f"fd_h{h}_mean"], row[f"fd_h{h}_sem"] = mean_sem(fd)
            table.append(row)
    axes[0].set_ylabel("|dE/dμ_t| (mean over seeds)")
    axes[-1].legend(fontsize=7)
    save_figure(fig, OUT / "derivative_vs_horizon.png", dpi=120)

    # at the last horizon: derivative and porosity bias against the smoothing
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.6))
    for mu_t in POINTS:
        d = [np.mean(np.array(data[f"ad_{mu_t}_{s}"]["d_porosity"])[:, -1]) for s in SMOOTHING]
        e = [np.mean(np.array(data[f"ad_{mu_t}_{s}"]["porosity"])[:, -1]) for s in SMOOTHING]
        a1.plot(SMOOTHING, np.abs(d), "o-", label=f"μ_t = {mu_t}")
        a2.plot(SMOOTHING, np.array(e) - e[0], "o-", label=f"μ_t = {mu_t}")
        slope, _ = curve_slope(data, 0.0, mu_t)
        a1.axhline(abs(slope[-1]), ls=":", color=a1.lines[-1].get_color())
    a1.set_yscale("log")
    a1.set_xlabel("smoothing s")
    a1.set_ylabel(f"|dE/dμ_t| at T = {horizons[-1]:.0f} τ (dotted: curve slope)")
    a2.set_xlabel("smoothing s")
    a2.set_ylabel("bias E_s − E_0 (seed mean)")
    a1.legend(fontsize=7)
    save_figure(fig, OUT / "derivative_vs_smoothing.png", dpi=120)
    summary = {"meta": data["meta"], "points": list(POINTS), "smoothing": list(SMOOTHING), "table": table}
    benchlib.write_json(OUT / "gradient_quality.json", summary)
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="tiny", choices=sorted(SCENES))
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--report", action="store_true", help="only make the report from the partial results")
    args = ap.parse_args()
    data = benchlib.read_json(PARTIAL, {}) if args.report else run(args.scene, args.seeds)
    report(data)
    print(f"report written to {OUT}")


if __name__ == "__main__":
    main()
