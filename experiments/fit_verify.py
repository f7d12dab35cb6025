"""Verification of `cdjax fit`: fit, re-simulate on fresh deposits with the exact laws,
compare the cost with bisection and with a derivative-free surrogate.

    python experiments/fit_verify.py [--scene representative|tiny] [--only NAME ...] [--report]
    python experiments/fit_verify.py --scene tiny --bias NAME ...   # where a verification offset comes from

Every fit of the scene (``Scene.fits``) runs :func:`cdjax.fit.fit` on the scene's fit
objective (``fit.seeds`` deposits, fixed horizon), then :func:`cdjax.fit.verify`
re-simulates the fitted value with the exact laws to the blocked state on
``Scene.verify_seeds`` fresh deposits (seeds from 1000).  Two baselines on the same
objective deposits, for one free value and a porosity target:

* bisection (:func:`cdjax.fit.bisection`, fixed horizon, no tangents) to the same
  ``fit.tolerance``;
* the surrogate (:mod:`cdjax.fit.surrogate`): the scene's grid sweep (``Scene.grid``, one
  batched ``cdjax sweep`` of the free value on the objective's deposits, run to the
  blocked state), interpolated to the target, then confirming batches on the same
  deposits; its answer is verified on the same fresh deposits as the fit's.

A verification passes when the verified mean porosity is within 0.01 of the target
(``VERIFY_TOLERANCE``; the tiny scene's record also accepted two standard errors).

Results: ``Scene.out`` (summary.json, fits.png; partial.json holds every finished stage of
every fit, so a stopped study resumes at the stage it was in).  The representative
scene needs its grid first: ``cdjax sweep configs/fit-grid.toml --out runs/fit/grid.h5``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import tomllib
from collections.abc import Callable
from pathlib import Path

import benchlib  # (first: XLA CPU devices)
import jax
import numpy as np
from figures import save_figure

from cdjax import config as cfgmod
from cdjax import fit, report
from cdjax.fit import surrogate
from cdjax.params import SAME_VALUE, use_precision
from cdjax.statistics import mean_sem

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results" / "fit"
FIRST_VERIFY_SEED = 1000
#: issue 21: a verification passes when |verified − target| ≤ 0.01
VERIFY_TOLERANCE = 0.01

#: (free groups, target porosity, target σ⁺ or None, config overrides, start); a NaN
#: target: the objective's values at REFERENCE (the two-target fit, so a solution exists)
FitSpec = tuple[list[str], float, float | None, list[str], list[float] | None]
REFERENCE = (0.2, 0.4)


def _one_target_fits(mu_t: tuple[float, ...], mu_n: tuple[float, ...], tied: tuple[float, ...]) -> dict:
    return {
        **{f"mu_t_{e}": (["mu_t"], e, None, ["law.mu_n=0.0"], [0.3]) for e in mu_t},
        **{f"mu_n_{e}": (["mu_n"], e, None, ["law.mu_t=0.0"], [0.3]) for e in mu_n},
        **{f"tied_{e}": (["mu_t,mu_n"], e, None, [], [0.3]) for e in tied},
    }


@dataclasses.dataclass(frozen=True)
class Scene:
    """A fit scene: its config and overrides, fresh deposits per verification, where
    its results go, its surrogate grid (a sweep file, or None) and its fits.
    ``more_deposits``: the same grid on the next deposits (the objective's sampling error
    with twice the deposits, in the scene check), or None."""

    config: str
    overrides: tuple[str, ...]
    verify_seeds: int
    out: Path
    grid: Path | None
    fits: dict[str, FitSpec]
    more_deposits: Path | None = None


SCENES = {
    # configs/fit.toml: N = 300 at the paper's areal density, K = 20 Nesterov, dt = 0.2 τ,
    # 8 deposits per objective.  Targets from the scene's own curves (runs/fit/grid.h5):
    # E(0, 0) = 0.655, E(μ_t, 0) rises to 0.836 at μ_t = 2, torsion alone saturates at
    # 0.740, so 0.62 (μ_t) and 0.78 (μ_n) are out of reach; the reachable targets lie
    # between grid values (μ_t ≈ 0.12 and 0.43, μ_n ≈ 0.13, μ̃ ≈ 0.15)
    "representative": Scene(
        config="configs/fit.toml",
        overrides=(),
        verify_seeds=16,
        out=RESULTS,
        grid=ROOT / "runs" / "fit" / "grid.h5",
        # cdjax sweep configs/fit-grid.toml --set scene.seed=8 --out runs/fit/grid-seeds8-15.h5
        more_deposits=ROOT / "runs" / "fit" / "grid-seeds8-15.h5",
        fits={
            **_one_target_fits(mu_t=(0.62, 0.72, 0.79), mu_n=(0.7, 0.78), tied=(0.78,)),
            "two_target": (["mu_t", "mu_n"], float("nan"), float("nan"), [], [0.5, 0.1]),
        },
    ),
    # 40 spheres in 6R × 6R, K = 20 plain Jacobi, dt = 0.1 τ (issue 6; kept in
    # results/fit/tiny/).  The horizon must reach the blocked state: at (0.2, 0.4) these
    # deposits block at 650–1100 τ.  σ⁺ of 8 tiny deposits has a standard error of ~0.2 p,
    # so the two-target fits use a σ⁺ tolerance of 0.3 p
    "tiny": Scene(
        config="configs/fit-small.toml",
        overrides=(
            "scene.n_particles=40",
            "scene.box=[6.0, 6.0]",
            "piston.mass=57.6",
            "solver.iterations=20",
            "fit.horizon=1000.0",
            "fit.seeds=8",
            "fit.tolerance=0.005",
        ),
        verify_seeds=8,
        out=RESULTS / "tiny",
        grid=None,
        fits={
            **_one_target_fits(mu_t=(0.62, 0.7, 0.76), mu_n=(0.62, 0.7, 0.76), tied=(0.76,)),
            "two_target": (
                ["mu_t", "mu_n"],
                float("nan"),
                float("nan"),
                ["fit.sigma_tolerance=0.3"],
                [0.5, 0.1],
            ),
            "mu_t_0.7_16seeds": (["mu_t"], 0.70, None, ["law.mu_n=0.0", "fit.seeds=16"], [0.3]),
            "two_target_16seeds": (
                ["mu_t", "mu_n"],
                float("nan"),
                float("nan"),
                ["fit.sigma_tolerance=0.3", "fit.seeds=16"],
                [0.5, 0.1],
            ),
        },
    ),
}


def within_tolerance(mean: float, target: float) -> bool:
    return bool(abs(mean - target) <= VERIFY_TOLERANCE)


def fit_config(scene: Scene, name: str) -> fit.FitConfig:
    config, _ = cfgmod.load(fit.FitConfig, str(ROOT / scene.config), [*scene.overrides, *scene.fits[name][3]])
    return config


def verified(config: fit.FitConfig, fitted: dict[str, float], scene: Scene, prefix: str = "verified") -> dict:
    """``fitted`` run with the exact laws to the blocked state on the scene's fresh deposits."""
    t0 = time.perf_counter()
    v = fit.verify(config, fitted, scene.verify_seeds, FIRST_VERIFY_SEED)
    mean, sem = mean_sem(v["porosity"])
    sigma, sigma_sem = mean_sem(v["sigma_zz_plus"])
    return {
        f"{prefix}_mean": mean,
        f"{prefix}_sem": sem,
        f"{prefix}_all_blocked": bool(np.all(v["blocked"])),
        f"{prefix}_sigma_zz_plus": sigma,
        f"{prefix}_sigma_zz_plus_sem": sigma_sem,
        f"{prefix}_porosity": v["porosity"].tolist(),
        f"{prefix}_wall_s": time.perf_counter() - t0,
    }


def one(name: str, scene: Scene, entry: dict, save: Callable[[dict], None], bisection: bool = True) -> dict:
    """Fit ``name``, run its baselines, verify every answer on the scene's fresh deposits:
    each stage runs once and is saved (``save(entry)``) as it finishes, so that a stopped
    study resumes at the stage it was in; without ``bisection`` that stage is left for a
    later run."""
    free, target, sigma, _, start = scene.fits[name]
    config = fit_config(scene, name)
    groups = fit.parse_free(free)
    if "status" not in entry:
        entry.update(_fit_stage(name, config, groups, target, sigma, start))
        save(entry)
    target = entry["target_porosity"]
    one_value = len(groups) == 1 and entry["target_sigma_zz_plus"] is None
    if one_value and "bisection_simulations" not in entry and bisection:
        t0 = time.perf_counter()
        value, sims, history = fit.bisection(config, groups[0], fit.Targets(porosity=target))
        entry.update(
            bisection_simulations=sims,
            bisection_value=None if np.isnan(value) else value,
            bisection_history=history,
            bisection_wall_s=time.perf_counter() - t0,
        )
        save(entry)
    if one_value and scene.grid is not None and "surrogate_status" not in entry:
        entry.update(_surrogate_stage(config, groups[0], target, scene))
        save(entry)
    group = ",".join(groups[0])
    answers = {  # key prefix → the answer to verify (None: nothing to verify)
        "": entry["fitted"] if entry["status"] in ("converged", "undetermined") else None,
        "bisection_": None if entry.get("bisection_value") is None else {group: entry["bisection_value"]},
        "surrogate_": {group: entry["surrogate_value"]}
        if entry.get("surrogate_status") == "converged"
        else None,
    }
    for prefix, answer in answers.items():
        if answer is not None and f"{prefix}verified_mean" not in entry:
            entry.update(verified(config, answer, scene, f"{prefix}verified"))
            entry[f"{prefix}within_tolerance"] = within_tolerance(entry[f"{prefix}verified_mean"], target)
            save(entry)
    return entry


#: The fixed parameters of each free group's curve in the grid sweep.
FIXED = {("mu_t",): {"mu_n": 0.0}, ("mu_n",): {"mu_t": 0.0}, ("mu_t", "mu_n"): {}}


def grid_data(scene: Scene, config: fit.FitConfig) -> report.SweepData:
    """The scene's grid sweep; it must hold the objective's deposits (same scene, first
    seed and number of seeds)."""
    data = report.load(scene.grid)
    stored = tomllib.loads(str(data.attrs["config"]))
    same = data.n_seeds == config.fit.seeds and all(
        stored["scene"][k] == getattr(config.scene, k)
        if k != "box"
        else list(config.scene.box) == stored["scene"][k]
        for k in ("n_particles", "box", "seed")
    )
    if not same:
        raise SystemExit(
            f"{scene.grid} is not a grid on the fit objective's deposits ({data.n_seeds} seeds of "
            f"{stored['scene']}; the objective: {config.fit.seeds} seeds of {config.scene}): rerun "
            "cdjax sweep configs/fit-grid.toml with the fit's scene and sweep.seeds = fit.seeds"
        )
    return data


def grid_share_wall(data: report.SweepData, curve: surrogate.Curve) -> float:
    """The wall time [s] of ``curve`` (one free value's scenes of the grid sweep ``data``):
    the sweep's wall time in proportion of their steps (every scene of the batch ran in one
    program)."""
    return float(np.sum(curve.steps) / np.sum(data.fields["steps"])) * float(data.attrs["wall_time_s"])


def refresh_grid_costs(scene: Scene, data: dict) -> None:
    """Set the surrogate's grid costs in ``data`` (``partial.json``) from the scene's grid
    file as it is now (a rerun of the grid on an idle machine updates them): the grid's
    wall time in ``meta``, each fit's share and total.  Without the grid file the recorded
    costs stay, and a warning says so."""
    if scene.grid is None:
        return
    if not scene.grid.exists():
        print(f"warning: {scene.grid} not found: surrogate costs as recorded in partial.json", flush=True)
        return
    fits = [n for n in scene.fits if "surrogate_confirm_wall_s" in data.get(n, {})]
    if not fits:
        return
    grid = grid_data(scene, fit_config(scene, fits[0]))
    data["meta"]["grid"] = {
        "file": str(scene.grid.relative_to(ROOT)),
        "wall_s": float(grid.attrs["wall_time_s"]),
    }
    for n in fits:
        group = tuple(data[n]["free"][0].split(","))
        share = grid_share_wall(grid, surrogate.curve(grid, group, FIXED[group]))
        data[n]["surrogate_grid_wall_s"] = share
        data[n]["surrogate_wall_s"] = share + data[n]["surrogate_confirm_wall_s"]


def _surrogate_stage(config: fit.FitConfig, group: tuple[str, ...], target: float, scene: Scene) -> dict:
    """The grid's curve of ``group``, interpolated and confirmed on the objective's deposits.

    The grid's cost is its share of the sweep (:func:`grid_share_wall`)."""
    data = grid_data(scene, config)
    grid = surrogate.curve(data, group, FIXED[group])
    grid_wall = grid_share_wall(data, grid)
    name = ",".join(group)
    walls: list[float] = []
    blocked: list[bool] = []

    def confirm(x: float) -> np.ndarray:
        t0 = time.perf_counter()
        v = fit.verify(config, {name: x}, config.fit.seeds, config.scene.seed)
        walls.append(time.perf_counter() - t0)
        blocked.append(bool(np.all(v["blocked"])))
        print(f"  surrogate {name} = {x:.4f}: {np.mean(v['porosity']):.4f}", flush=True)
        return v["porosity"]

    r = surrogate.fit(grid, group, target, config.fit.tolerance, confirm)
    return {
        "surrogate_status": r.status,
        "surrogate_message": r.message,
        "surrogate_value": None if np.isnan(r.value) else r.value,
        "surrogate_simulations": r.simulations,
        "surrogate_grid_simulations": r.grid_simulations,
        "surrogate_grid_wall_s": grid_wall,
        "surrogate_confirm_wall_s": float(sum(walls)),
        "surrogate_wall_s": grid_wall + float(sum(walls)),
        "surrogate_table": r.table,
        "surrogate_confirm_all_blocked": all(blocked),
    }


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
            f"  {name} step {len(r.steps)}: {st.values.tolist()} E = {st.mean:.4f} ± {st.sem:.4f} "
            f"sigma+ = {np.mean(st.sigma_zz_plus):.3f} dE = {st.gradient_porosity.tolist()} {st.kind} "
            f"{st.wall_s:.0f} s",
            flush=True,
        )

    result = fit.fit(config, groups, targets, start=None if start is None else np.array(start), on_step=show)
    d = result.determination
    return {
        "free": [",".join(g) for g in groups],
        "target_porosity": target,
        "target_sigma_zz_plus": sigma,
        "status": result.status,
        "message": result.message,
        "fitted": result.fitted,
        "fitted_sem": None if d is None else d.sem.tolist(),
        "simulations_used": result.simulations,
        "fit_wall_s": time.perf_counter() - t0,
        "trajectory": [_step_record(st) for st in result.steps],
    }


def _step_record(st: fit.Step) -> dict:
    """One fit iteration (at one load point) as saved in ``partial.json``."""
    sigma_mean, sigma_sem = mean_sem(st.sigma_zz_plus[0])
    return {
        "values": st.values.tolist(),
        "porosity_mean": st.mean,
        "porosity_sem": st.sem,
        "sigma_zz_plus_mean": sigma_mean,
        "sigma_zz_plus_sem": sigma_sem,
        "porosity": st.porosity[0].tolist(),
        "sigma_zz_plus": st.sigma_zz_plus[0].tolist(),
        "gradient_porosity": st.gradient_porosity[0].tolist(),
        "gradient_sigma_zz_plus": st.gradient_sigma[0].tolist(),
        "kind": st.kind,
        "wall_s": st.wall_s,
    }


#: summary.json's keys of each fit (issue 6's, and issue 21's cost fields).
SUMMARY_KEYS = (
    "free",
    "target_porosity",
    "target_sigma_zz_plus",
    "status",
    "message",
    "fitted",
    "fitted_sem",
    "verified_mean",
    "verified_sem",
    "n_verify_seeds",
    "within_tolerance",
    "simulations_used",
    "wall_s",
    "bisection_simulations",
    "bisection_value",
    "bisection_wall_s",
    "bisection_verified_mean",
    "bisection_verified_sem",
    "bisection_within_tolerance",
    "surrogate_status",
    "surrogate_value",
    "surrogate_simulations",
    "surrogate_grid_simulations",
    "surrogate_grid_wall_s",
    "surrogate_confirm_wall_s",
    "surrogate_wall_s",
    "surrogate_verified_mean",
    "surrogate_verified_sem",
    "surrogate_within_tolerance",
)


def _pattern(n: int) -> np.ndarray:
    """n numbers of mean 0 and standard deviation 1 (ddof = 1)."""
    z = np.linspace(-1.0, 1.0, n)
    return z / np.std(z, ddof=1)


def fitted_error(entry: dict, config: fit.FitConfig) -> list[float] | None:
    """The fitted values' sampling error from a saved trajectory, as the fit computes it
    now (:func:`cdjax.fit.determination` with the secant Jacobian of the trajectory).
    Each step from its per-deposit values where recorded, else rebuilt from its mean and
    SEM (the first runs saved no per-deposit values; for two targets the targets'
    correlation is then left out)."""
    if entry.get("status") not in ("converged", "undetermined"):
        return None
    n = config.fit.seeds
    targets = fit.Targets(porosity=entry["target_porosity"], sigma_zz_plus=entry["target_sigma_zz_plus"])
    steps = []
    for t in entry["trajectory"]:
        sem_s = t["sigma_zz_plus_sem"] if t["sigma_zz_plus_sem"] is not None else 0.0
        porosity = t["porosity_mean"] + t["porosity_sem"] * np.sqrt(n) * _pattern(n)
        sigma = t["sigma_zz_plus_mean"] + sem_s * np.sqrt(n) * _pattern(n)[::-1]
        steps.append(
            fit.Step(
                values=np.array(t["values"]),
                porosity=np.array(t["porosity"]) if "porosity" in t else porosity,
                sigma_zz_plus=np.array(t["sigma_zz_plus"]) if "sigma_zz_plus" in t else sigma,
                gradient_porosity=np.array(t["gradient_porosity"]),
                gradient_sigma=np.array(t.get("gradient_sigma_zz_plus", [np.nan] * len(t["values"]))),
                loss=0.0,
                wall_s=0.0,
            )
        )
    secant = fit.secant_jacobian(steps, targets, config.fit)
    return fit.determination(steps[-1], targets, secant).sem.tolist()


def report_files(scene_name: str, data: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scene = SCENES[scene_name]
    scene.out.mkdir(parents=True, exist_ok=True)
    names = [k for k in scene.fits if k in data]
    meta = data.get("meta", {})
    fits = []
    for n in names:
        f = data[n]
        config = fit_config(scene, n)
        row = {"name": n, "scene": scene_name, "n_objective_seeds": config.fit.seeds}
        row |= {k: f.get(k) for k in SUMMARY_KEYS}
        row["wall_s"] = f.get("fit_wall_s")
        row["fitted_sem"] = fitted_error(f, config)  # (recomputed with the secant Jacobian)
        row["n_verify_seeds"] = scene.verify_seeds if f.get("verified_mean") is not None else None
        if f.get("verified_mean") is not None:
            row["within_tolerance"] = within_tolerance(f["verified_mean"], f["target_porosity"])
        fits.append(row)
    benchlib.write_json(scene.out / "summary.json", report.json_safe({"meta": meta, "fits": fits}))
    fig, ax = plt.subplots(figsize=(6, 4))
    for name in names:
        traj = data[name]["trajectory"]
        ax.plot(range(1, len(traj) + 1), [t["porosity_mean"] for t in traj], "o-", label=name)
        ax.axhline(data[name]["target_porosity"], ls=":", lw=0.8, color=ax.lines[-1].get_color())
    _save(fig, ax, scene.out / "fits.png", "fit iteration", "mean porosity of the fit objective")
    # the three methods' wall times side by side, per fit (a method that did not run: no bar)
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    x = np.arange(len(fits))
    for k, (key, label) in enumerate(
        (("wall_s", "gradient fit"), ("bisection_wall_s", "bisection"), ("surrogate_wall_s", "surrogate"))
    ):
        walls = [np.nan if row.get(key) is None else row[key] for row in fits]
        ax.bar(x + (k - 1) * 0.27, walls, 0.27, label=label)
    ax.set_xticks(x, [row["name"] for row in fits], rotation=30, ha="right", fontsize=8)
    ax.set_title(f"{meta.get('machine', '')}, {meta.get('devices', '?')} XLA devices", fontsize=8)
    _save(fig, ax, scene.out / "costs.png", "", "wall time [s]")


def _save(fig: object, ax: object, path: Path, xlabel: str, ylabel: str) -> None:
    """Label one panel, add its legend, write the figure to ``path`` and close it."""

    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7)
    save_figure(fig, path, dpi=120)


#: The paper scene's Fig. 5 grid (N = 1015, 4 deposits, dt = 0.1 τ): results-only part files.
FIG5_PARTS = sorted((ROOT / "experiments" / "results" / "fig5" / "parts").glob("fig5.part*of4.h5"))


def scene_check(scene: Scene) -> dict:
    """Does the fit scene represent the paper's?  Its grid's curves E(μ_t, 0), E(0, μ_n)
    and E(μ̃, μ̃) beside the paper scene's (the committed Fig. 5 grid) at the values both
    hold: differences, their combined SEM and the per-deposit spread of each scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ours, paper = report.load(scene.grid), report.load(*FIG5_PARTS)
    more = None
    if scene.more_deposits is not None and scene.more_deposits.exists():
        more = report.load(scene.more_deposits)
        a, b = (tomllib.loads(str(d.attrs["config"])) for d in (ours, more))
        follows = b["scene"].pop("seed") == a["scene"].pop("seed") + ours.n_seeds
        if not follows or a != b:
            raise SystemExit(
                f"{scene.more_deposits} is not {scene.grid}'s grid on the next {ours.n_seeds} deposits: "
                f"rerun cdjax sweep configs/fit-grid.toml --set scene.seed={ours.n_seeds} "
                f"--out {scene.more_deposits}"
            )
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    out: dict = {
        "fit_scene": {"grid": str(scene.grid.relative_to(ROOT)), "deposits": ours.n_seeds},
        "paper_scene": {"grid": "experiments/results/fig5/parts", "deposits": paper.n_seeds},
        "curves": {},
    }
    for group, label in ((("mu_t",), "E(μ_t, 0)"), (("mu_n",), "E(0, μ_n)"), (("mu_t", "mu_n"), "E(μ̃, μ̃)")):
        # (three of the paper scene's Fig. 5 scenes were cut at rest.max_time, at rest: kept)
        a = surrogate.curve(ours, group, FIXED[group])
        b = surrogate.curve(paper, group, FIXED[group], require_blocked=False)
        both = (
            None
            if more is None
            else np.hstack([a.porosity, surrogate.curve(more, group, FIXED[group]).porosity])
        )
        rows = []
        for i, (x, m, e) in enumerate(zip(a.values, a.mean, a.sem, strict=True)):
            hit = np.flatnonzero(np.isclose(b.values, x, **SAME_VALUE))
            row = {
                "value": float(x),
                "fit_scene": float(m),
                "fit_scene_sem": float(e),
                "fit_scene_std": float(np.std(a.porosity[i], ddof=1)),
            }
            if both is not None:  # twice the deposits: the objective's SEM at 16
                m16, e16 = mean_sem(both[i])
                row |= {"fit_scene_16": m16, "fit_scene_16_sem": e16}
            if len(hit):
                k = int(hit[0])
                diff, sem = float(m - b.mean[k]), float(np.hypot(e, b.sem[k]))
                row |= {
                    "paper_scene": float(b.mean[k]),
                    "paper_scene_sem": float(b.sem[k]),
                    "paper_scene_std": float(np.std(b.porosity[k], ddof=1)),
                    "difference": diff,
                    "difference_sem": sem,
                    "z": diff / sem,
                }
            rows.append(row)
        out["curves"][",".join(group)] = rows
        line = ax.errorbar(
            a.values, a.mean, a.sem, fmt="o-", ms=4, capsize=2, label=f"{label}, N = 300 (fit scene)"
        )
        ax.errorbar(
            b.values,
            b.mean,
            b.sem,
            fmt="s--",
            ms=4,
            capsize=2,
            color=line[0].get_color(),
            mfc="none",
            label=f"{label}, N = 1015 (paper scene)",
        )
    # the paper scene at the fit scene's time step (dt = 0.2 τ): the sliding study's μ = 0.3
    # points (issue 20, experiments/results/beyond/summary.json)
    beyond = benchlib.read_json(ROOT / "experiments" / "results" / "beyond" / "summary.json", {})
    same_dt = []
    for r in beyond.get("sliding", {}).get("points", []):
        if r["mu"] == 0.3:
            here = ours.at("porosity", mu_t=r["mu_t"], mu_n=r["mu_n"])
            if here is None:
                continue
            m, e = mean_sem(here)
            diff, sem = m - r["porosity"]["mean"], float(np.hypot(e, r["porosity"]["sem"]))
            same_dt.append(
                {
                    "mu_t": r["mu_t"],
                    "mu_n": r["mu_n"],
                    "fit_scene": m,
                    "paper_scene_dt_0.2": r["porosity"]["mean"],
                    "paper_scene_sem": r["porosity"]["sem"],
                    "difference": diff,
                    "difference_sem": sem,
                    "z": diff / sem,
                }
            )
    out["paper_scene_at_dt_0.2"] = same_dt
    # (the point (0, 0) starts all three curves: counted once)
    compared = [
        r
        for c in out["curves"].values()
        for r in c
        if "z" in r and (r["value"] > 0 or c is out["curves"]["mu_t"])
    ]
    out["largest_abs_difference"] = max(abs(r["difference"]) for r in compared)
    out["mean_difference"] = float(np.mean([r["difference"] for r in compared]))
    out["largest_abs_z"] = max(abs(r["z"]) for r in compared)
    out["n_compared"] = len(compared)
    every = [r for c in out["curves"].values() for r in c]
    out["largest_sem"] = max(r["fit_scene_sem"] for r in every)
    if more is not None:
        out["more_deposits"] = {"grid": str(scene.more_deposits.relative_to(ROOT)), "deposits": more.n_seeds}
        out["largest_sem_16"] = max(r["fit_scene_16_sem"] for r in every)
    ax.set_xscale("symlog", linthresh=0.1)
    _save(
        fig,
        ax,
        scene.out / "scene_check.png",
        "friction threshold (μ_t, μ_n or μ̃)",
        "porosity E (mean ± SEM over deposits)",
    )
    benchlib.write_json(scene.out / "scene_check.json", out)
    return out


def bias_check(scene: Scene, name: str, entry: dict, fresh: int = 32) -> dict:
    """Where does a fit's verification offset come from?  The fitted value run to the
    blocked state on the objective's own deposits (against the objective at the fixed
    horizon: the horizon's bias) and on ``fresh`` fresh deposits from seed 1000."""
    config = fit_config(scene, name)
    t0 = time.perf_counter()
    own = fit.verify(config, entry["fitted"], config.fit.seeds, config.scene.seed)
    new = fit.verify(config, entry["fitted"], fresh, FIRST_VERIFY_SEED)
    (own_mean, own_sem), (new_mean, new_sem) = mean_sem(own["porosity"]), mean_sem(new["porosity"])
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
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="representative", choices=sorted(SCENES))
    ap.add_argument("--only", nargs="*", help="run only these fits")
    ap.add_argument("--report", action="store_true", help="only write the report from the finished fits")
    ap.add_argument("--bias", nargs="*", metavar="NAME", help="bias check of these finished fits")
    ap.add_argument(
        "--scene-check", action="store_true", help="the fit scene's curves beside the paper scene's"
    )
    ap.add_argument(
        "--no-bisection", action="store_true", help="leave the bisection baselines for a later run"
    )
    args = ap.parse_args()
    scene = SCENES[args.scene]
    use_precision(fit_config(scene, next(iter(scene.fits))).solver.dtype)
    if args.scene_check:
        check = scene_check(scene)
        print({k: v for k, v in check.items() if k != "curves"})
        return
    partial = scene.out / "partial.json"
    data = benchlib.read_json(partial, {})
    data.setdefault(
        "meta",
        {
            "scene": args.scene,
            "config": scene.config,
            "overrides": list(scene.overrides),
            "machine": benchlib.machine(),
            "jax_version": jax.__version__,
            "devices": len(jax.devices()),
            "verify_seeds": f"{FIRST_VERIFY_SEED}..{FIRST_VERIFY_SEED + scene.verify_seeds - 1}",
        },
    )
    if args.bias is not None:  # (its own file: a fit may be writing partial.json meanwhile)
        path = scene.out / "bias_check.json"
        checks = benchlib.read_json(path, {})
        for name in args.bias:
            if name not in checks:
                checks[name] = bias_check(scene, name, data[name])
                benchlib.write_json(path, checks)
            print(name, {k: v for k, v in checks[name].items() if k != "fresh_porosity"}, flush=True)
        return
    if not args.report:
        for name in args.only or list(scene.fits):  # (every stage runs once: resumes)

            def save(entry: dict, name: str = name) -> None:
                data[name] = entry
                benchlib.write_json(partial, report.json_safe(data))

            one(name, scene, data.get(name, {}), save, bisection=not args.no_bisection)
            e = data[name]
            print(
                f"{name}: {e['status']} fitted {e['fitted']} verified {e.get('verified_mean')}; "
                f"surrogate {e.get('surrogate_status')} {e.get('surrogate_value')}",
                flush=True,
            )
    for entry in data.values():
        entry.pop("complete", None)  # (a flag of earlier runs: every stage now says itself)
    refresh_grid_costs(scene, data)
    benchlib.write_json(partial, report.json_safe(data))
    report_files(args.scene, data)


if __name__ == "__main__":
    main()
