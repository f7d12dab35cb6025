"""Finite size: is the paper's 25R × 25R box large enough for its porosities?

    python experiments/finite_size.py [--only STAGE ...] [--report]

The paper's experiment per unit area (configs/paper.toml, N = 1.624·L², piston 1.6·L² ρR³,
the paper's pressure; float64, K = 20, dt = 0.2 τ, today's rest criterion) at the four
corners (μ_t, μ_n) = (0,0), (1,0), (0,1), (1,1) in boxes of L = 25, 50, 100 R with 16, 4, 2
deposit seeds (the same number of spheres per point), and at L = 200 R the corners (0,0)
and (1,1) with one seed; the depth check doubles N at L = 25 R (a deposit twice as tall)
at (0,0) and (1,1) with 4 seeds.  Each stage is one batched sweep (``runs/finite_size/
STAGE.h5``, checkpointed: an interrupted stage resumes there) and saves its numbers when
it finishes (``results/finite_size/stages/STAGE.json``; a rerun skips finished stages),
so the study can be run stage by stage over several sittings.  ``--only L100_diagonal``
runs L = 100 R at (0,0) and (1,1) alone (half the full L100 stage's cost; the full stage
replaces it in the summary once it has run).

Per stage and corner: E (Eq. 5), E₁ = E − E(0,0) seed by seed, Eq. (7)'s ΔE, σ⁺/σ⁻ (units
of p), coordination, the deposit's porosity, each mean ± SEM over seeds.  ``--report``
(also after every run) writes ``summary.json`` (every point, and per corner the
extrapolation E(L) = E∞ + a/L, weighted by the SEMs, with its standard errors), and
``finite_size.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import benchlib  # noqa: F401 (first: one XLA CPU device per core)
import jax
import numpy as np
from benchlib import machine, read_json, run_sweep, write_json

from cdjax import config as cfgmod
from cdjax import io, report, sweep
from cdjax.geometry import slab_porosity
from cdjax.params import use_precision
from cdjax.statistics import mean_sem

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "finite_size"
RUNS = ROOT / "runs" / "finite_size"
CORNERS4 = ("sweep.mu_t=[0.0, 1.0]", "sweep.mu_n=[0.0, 1.0]")
CORNERS2 = ("sweep.mu_t=[0.0, 1.0]", "sweep.mu_n=[0.0, 1.0]", 'sweep.zip=["mu_t,mu_n"]')


@dataclasses.dataclass(frozen=True)
class Stage:
    name: str
    side: float
    seeds: int
    grid: tuple[str, ...]
    extra: tuple[str, ...] = ()

    @property
    def overrides(self) -> list[str]:
        return [f"scene.box=[{self.side}, {self.side}]", f"sweep.seeds={self.seeds}", *self.grid, *self.extra]


STAGES = {
    s.name: s
    for s in (
        Stage("L25", 25.0, 16, CORNERS4),
        Stage("L50", 50.0, 4, CORNERS4),
        Stage("depth", 25.0, 4, CORNERS2, ("scene.n_particles=2030",)),
        Stage("L100", 100.0, 2, CORNERS4),
        Stage("L100_diagonal", 100.0, 2, CORNERS2),  # (0,0) and (1,1) only: half of L100's cost
        Stage("L200", 200.0, 1, CORNERS2),
    )
}


def run_stage(stage: Stage) -> dict:
    """Run (or resume) the stage's sweep to the end and return its numbers."""
    config, text = cfgmod.load(sweep.SweepConfig, ROOT / "configs" / "paper.toml", stage.overrides)
    path = RUNS / f"{stage.name}.h5"
    what = f" of N = {config.n_particles} in {stage.side:g}R x {stage.side:g}R"
    run_sweep(stage.name, config, text, path, what)
    return stage_numbers(stage, report.load(path), bulk_porosities(path, stage.side))


#: The bulk slab, as fractions of the piston's height: away from the floor's layering and
#: from the rough top surface the piston rests on.
BULK = (0.25, 0.75)


def bulk_porosities(path: Path, side: float) -> np.ndarray:
    """Every scene's porosity of the slab BULK·H (H: its piston height) of the blocked
    state in the sweep file ``path``, in the order of the sweep's fields (axes …, seeds)."""
    arrays = io.read_sweep_checkpoint(path).state.arrays
    values = [
        slab_porosity(x, (side, side), BULK[0] * h, BULK[1] * h)
        for x, h in zip(arrays["position"], np.ravel(arrays["piston_height"]), strict=True)
    ]
    return np.asarray(values)


def stage_numbers(stage: Stage, data: report.SweepData, bulk: np.ndarray) -> dict:
    """Mean ± SEM over seeds of every corner's numbers (E₁ and ΔE paired by seed);
    ``bulk``: every scene's slab porosity (:func:`bulk_porosities`)."""
    fields = dict(data.fields)
    fields["bulk_porosity"] = bulk.reshape(fields["porosity"].shape)
    data = dataclasses.replace(data, fields=fields)
    e00 = data.at("porosity", mu_t=0.0, mu_n=0.0)
    b00 = data.at("bulk_porosity", mu_t=0.0, mu_n=0.0)
    corners = []
    for _, vals in data.grid():
        where = {"mu_t": vals["mu_t"], "mu_n": vals["mu_n"]}
        row: dict = dict(where)
        for key, field in (
            ("porosity", "porosity"),
            ("bulk_porosity", "bulk_porosity"),
            ("sigma_plus", "sigma_zz_plus"),
            ("sigma_minus", "sigma_zz_minus"),
            ("coordination", "coordination"),
            ("deposit_porosity", "initial_porosity"),
            ("steps", "steps"),
        ):
            row[key], row[f"{key}_sem"] = mean_sem(np.asarray(data.at(field, **where), float))
        row["E1"], row["E1_sem"] = mean_sem(data.at("porosity", **where) - e00)
        row["E1_bulk"], row["E1_bulk_sem"] = mean_sem(data.at("bulk_porosity", **where) - b00)
        row["all_blocked"] = bool(np.all(data.at("blocked", **where)))
        corners.append(row)
    add = report.additivity(data)
    return {
        "stage": stage.name,
        "L": stage.side,
        "n": int(data.attrs["n_particles"]),
        "n_seeds": data.n_seeds,
        "overrides": stage.overrides,
        "corners": corners,
        "dE": add[0]["dE"] if add else None,
        "dE_sem": add[0]["dE_sem"] if add else None,
        "wall_s": float(data.attrs.get("wall_time_s", float("nan"))),
        "machine": machine(),
        "jax": jax.__version__,
    }


def single_run_stage(name: str, side: float, path: Path) -> dict | None:
    """A one-seed (0, 0) stage from a compaction file of the same experiment (the scale
    bench's ``runs/scale/L200.h5``: configs/paper.toml at ``side``, seed 0), or None."""
    if not path.exists():
        return None
    from cdjax.geometry import deposit_porosity

    run = io.read_run(path)
    if not run.results.get("blocked"):
        return None
    r = run.results
    corner = {"mu_t": 0.0, "mu_n": 0.0, "E1": 0.0, "E1_sem": None, "all_blocked": True}
    for key, field in (
        ("porosity", "porosity"),
        ("sigma_plus", "sigma_zz_plus"),
        ("sigma_minus", "sigma_zz_minus"),
        ("coordination", "coordination"),
        ("steps", "steps"),
    ):
        corner[key], corner[f"{key}_sem"] = float(r[field]), None
    corner["deposit_porosity"] = deposit_porosity(run.initial, (side, side))
    h = float(run.final_attrs["piston_height"])
    corner["bulk_porosity"] = slab_porosity(run.final, (side, side), BULK[0] * h, BULK[1] * h)
    corner["bulk_porosity_sem"], corner["E1_bulk"], corner["E1_bulk_sem"] = None, 0.0, None
    corner["deposit_porosity_sem"] = None
    return {
        "stage": name,
        "L": side,
        "n": len(run.initial),
        "n_seeds": 1,
        "overrides": [f"scene.box=[{side}, {side}]"],
        "source": str(path.relative_to(ROOT)),
        "corners": [corner],
        "dE": None,
        "dE_sem": None,
        "wall_s": float(r.get("wall_time_s", float("nan"))),
        "machine": machine(),
        "jax": jax.__version__,
    }


def extrapolate(side: np.ndarray, value: np.ndarray, sem: np.ndarray) -> dict | None:
    """Weighted least squares of value = E∞ + a/L; E∞, a and their standard errors (from
    the SEMs; with a χ²/dof above 1 the errors are scaled by its root)."""
    good = np.isfinite(value) & np.isfinite(sem) & (sem > 0)
    if good.sum() < 2:
        return None
    x, y, s = 1.0 / side[good], value[good], sem[good]
    a = np.stack([np.ones_like(x), x], axis=1) / s[:, None]
    coef, *_ = np.linalg.lstsq(a, y / s, rcond=None)
    cov = np.linalg.inv(a.T @ a)
    dof = int(good.sum()) - 2
    chi2 = float(np.sum(((y - (coef[0] + coef[1] * x)) / s) ** 2))
    scale = max(1.0, chi2 / dof) if dof > 0 else 1.0
    err = np.sqrt(np.diag(cov) * scale)
    return {
        "value": float(coef[0]),
        "error": float(err[0]),
        "slope": float(coef[1]),
        "slope_error": float(err[1]),
        "chi2": chi2,
        "dof": dof,
        "sides": side[good].tolist(),
    }


def summarize(stages: dict[str, dict]) -> dict:
    if "L100" in stages:  # the diagonal is a subset of the full stage
        stages = {k: v for k, v in stages.items() if k != "L100_diagonal"}
    sizes = [s for name, s in stages.items() if name != "depth"]
    points = [
        {
            "L": s["L"],
            "n": s["n"],
            "mu_t": c["mu_t"],
            "mu_n": c["mu_n"],
            "porosity": c["porosity"],
            "porosity_sem": c["porosity_sem"],
            "bulk_porosity": c.get("bulk_porosity"),
            "bulk_porosity_sem": c.get("bulk_porosity_sem"),
            "E1_bulk": c.get("E1_bulk"),
            "E1_bulk_sem": c.get("E1_bulk_sem"),
            "E1": c["E1"],
            "E1_sem": c["E1_sem"],
            "sigma_plus": c["sigma_plus"],
            "sigma_minus": c["sigma_minus"],
            "coordination": c["coordination"],
            "deposit_porosity": c["deposit_porosity"],
            "n_seeds": s["n_seeds"],
            "all_blocked": c["all_blocked"],
        }
        for s in sizes
        for c in s["corners"]
    ]
    # a one-seed point's SEM, estimated from L = 25's seed scatter, self-averaging as 1/L
    # (the standard deviation of a mean over N ∝ L² spheres)
    reference = {(p["mu_t"], p["mu_n"]): p for p in points if p["L"] == 25.0 and p["n_seeds"] > 1}
    for p in points:
        ref = reference.get((p["mu_t"], p["mu_n"]))
        if p["n_seeds"] == 1 and ref is not None:
            for key in ("porosity", "bulk_porosity", "E1", "E1_bulk"):
                if ref.get(f"{key}_sem") is not None and p.get(key) is not None:
                    p[f"{key}_sem"] = ref[f"{key}_sem"] * np.sqrt(ref["n_seeds"]) * 25.0 / p["L"]
            p["sem_estimated"] = True
    extrapolated = {}
    for corner in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)):
        at = [p for p in points if (p["mu_t"], p["mu_n"]) == corner]
        side = np.array([p["L"] for p in at], float)
        for key in ("porosity", "E1", "bulk_porosity", "E1_bulk"):
            value = np.array([np.nan if p[key] is None else p[key] for p in at], float)
            fit = extrapolate(side, value, np.array([p[f"{key}_sem"] or np.nan for p in at], float))
            if fit is None:
                continue
            paper = next((p for p in at if p["L"] == 25.0), None)
            if paper is not None and paper[f"{key}_sem"]:
                diff = paper[key] - fit["value"]
                fit["paper_size_minus_limit"] = diff
                fit["in_errors"] = diff / float(np.hypot(paper[f"{key}_sem"], fit["error"]))
            extrapolated[f"{key}_{corner[0]:g}_{corner[1]:g}"] = fit
    return {
        "points": points,
        "extrapolated": extrapolated,
        "depth": stages.get("depth"),
        "additivity": {name: {"dE": s["dE"], "dE_sem": s["dE_sem"]} for name, s in stages.items()},
        "stages": sorted(stages),
        "command": "python experiments/finite_size.py",
    }


def markdown(summary: dict) -> str:
    """The points and the extrapolations as Markdown tables (``points.md``)."""

    def pm(v: float | None, e: float | None, digits: int = 4) -> str:
        if v is None:
            return "—"
        return f"{v:.{digits}f}" + (f" ± {e:.{digits}f}" if e is not None else "")

    lines = [
        "| L [R] | N | seeds | (μ_t, μ_n) | E (Eq. 5) | E bulk (0.25–0.75 H) | E₁ | E₁ bulk | σ⁺/p | σ⁻/p "
        "| coordination | deposit E | blocked |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in sorted(summary["points"], key=lambda p: (p["L"], p["mu_t"], p["mu_n"])):
        lines.append(
            f"| {p['L']:g} | {p['n']} | {p['n_seeds']} | ({p['mu_t']:g}, {p['mu_n']:g}) "
            f"| {pm(p['porosity'], p['porosity_sem'])} | {pm(p['bulk_porosity'], p['bulk_porosity_sem'])} "
            f"| {pm(p['E1'], p['E1_sem'])} | {pm(p['E1_bulk'], p['E1_bulk_sem'])} "
            f"| {pm(p['sigma_plus'], None, 2)} | {pm(p['sigma_minus'], None, 2)} "
            f"| {pm(p['coordination'], None, 3)} "
            f"| {pm(p['deposit_porosity'], None)} | {'yes' if p['all_blocked'] else 'NO'} |"
        )
    lines += ["", "| quantity (corner) | L → ∞ (E∞ + a/L) | a [R] | paper size − limit | in errors | sides |"]
    lines.append("|---|---|---|---|---|---|")
    for key, fit in summary["extrapolated"].items():
        diff = fit.get("paper_size_minus_limit")
        lines.append(
            f"| {key} | {pm(fit['value'], fit['error'])} | {pm(fit['slope'], fit['slope_error'], 2)} "
            f"| {pm(diff, None)} | {fit.get('in_errors', float('nan')):.1f} "
            f"| {', '.join(f'{x:g}' for x in fit['sides'])} |"
        )
    add = summary["additivity"]
    lines += ["", "| stage | ΔE (Eq. 7) |", "|---|---|"]
    lines += [f"| {k} | {pm(v['dE'], v['dE_sem'])} |" for k, v in add.items() if v["dE"] is not None]
    return "\n".join(lines) + "\n"


def figure(summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from figures import save_figure

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.8))
    for corner, marker in (((0.0, 0.0), "o"), ((1.0, 0.0), "s"), ((0.0, 1.0), "^"), ((1.0, 1.0), "D")):
        at = sorted((p for p in summary["points"] if (p["mu_t"], p["mu_n"]) == corner), key=lambda p: p["L"])
        if not at:
            continue
        x = [1.0 / p["L"] for p in at]
        label = f"({corner[0]:g},{corner[1]:g})"
        a.errorbar(
            x,
            [p["porosity"] for p in at],
            [p["porosity_sem"] or 0 for p in at],
            fmt=marker,
            label=label,
            capsize=2,
        )
        if corner != (0.0, 0.0):
            b.errorbar(
                x, [p["E1"] for p in at], [p["E1_sem"] or 0 for p in at], fmt=marker, label=label, capsize=2
            )
        for key, ax in (("porosity", a), ("E1", b)):
            fit = summary["extrapolated"].get(f"{key}_{corner[0]:g}_{corner[1]:g}")
            if fit is not None and (key == "porosity" or corner != (0.0, 0.0)):
                xs = np.linspace(0.0, max(x), 20)
                ax.plot(xs, fit["value"] + fit["slope"] * xs, ":", c="gray", lw=0.8)
                ax.errorbar([0.0], [fit["value"]], [fit["error"]], fmt="x", c="k", capsize=2)
    a.set(xlabel="1/L [1/R]", ylabel="porosity E", title="E against 1/L (x: extrapolated to L → ∞)")
    b.set(xlabel="1/L [1/R]", ylabel="E₁ = E − E(0,0)", title="what the torques add")
    a.legend(fontsize=8)
    b.legend(fontsize=8)
    save_figure(fig, OUT / "finite_size.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", choices=list(STAGES), help="run these stages only")
    ap.add_argument("--report", action="store_true", help="summarize the finished stages only")
    ap.add_argument(
        "--recompute", action="store_true", help="recompute the finished stages' numbers from their run files"
    )
    args = ap.parse_args()
    use_precision("float64")
    stage_dir = OUT / "stages"
    if args.recompute:
        for name, stage in STAGES.items():
            path = RUNS / f"{name}.h5"
            if (stage_dir / f"{name}.json").exists() and path.exists():
                numbers = stage_numbers(stage, report.load(path), bulk_porosities(path, stage.side))
                numbers["wall_s"] = read_json(stage_dir / f"{name}.json")["wall_s"]
                write_json(stage_dir / f"{name}.json", report.json_safe(numbers))
    elif not args.report:
        for name in args.only or [n for n in STAGES if n != "L100_diagonal"]:
            if (stage_dir / f"{name}.json").exists():
                print(f"{name}: done before ({stage_dir / f'{name}.json'})")
                continue
            write_json(stage_dir / f"{name}.json", report.json_safe(run_stage(STAGES[name])))
    stages = {n: read_json(stage_dir / f"{n}.json") for n in STAGES if (stage_dir / f"{n}.json").exists()}
    for side, full in ((100.0, "L100"), (200.0, "L200")):  # until a stage has run: the scale bench's seed 0
        name = f"L{side:g}_scale_seed0"
        if full not in stages:
            single = single_run_stage(name, side, ROOT / "runs" / "scale" / f"L{side:g}.h5")
            if single is not None:
                write_json(stage_dir / f"{name}.json", report.json_safe(single))
            if (stage_dir / f"{name}.json").exists():
                stages[name] = read_json(stage_dir / f"{name}.json")
    if not stages:
        sys.exit("no finished stage yet")
    summary = summarize(stages)
    write_json(OUT / "summary.json", report.json_safe(summary))
    (OUT / "points.md").write_text(markdown(report.json_safe(summary)))
    figure(summary)
    print(json.dumps(summary["extrapolated"], indent=1))


if __name__ == "__main__":
    main()
