"""Calibrating (μ_t, μ_n) to a compaction curve: four methods side by side (issue 34).

    python experiments/calibration.py                  # every unfinished stage, in order
    python experiments/calibration.py --only truths grid
    python experiments/calibration.py --report         # summary.json, table.md, figures

The fit scene (configs/fit.toml: N = 300 in 13.6R × 13.6R, float64, K = 20) at four loads
F_coh/(pR²) = 1600, 400, 100, 25 (p = 6.25e-4 … 0.04 F_coh/R²; dt = 0.2, 0.2, 0.1, 0.05 τ:
0.2·(p₀/p)^½ above the paper's p₀, as the pressure study), free values (μ_t, μ_n):

* ``truths``: four hidden truths, each a compaction curve measured on 16 deposits of
  their own (seeds 500–515), every scene run to the blocked state; their means are the
  targets (one per load, tolerance 0.01 each) and fix the fits' horizon.
* ``grid``: the surrogate's grid, μ_t × μ_n ∈ {0, 0.2, 0.5, 1, 2}² × the 4 loads on the
  fits' 8 deposits (seeds 0–7), to the blocked state.
* per truth, from (μ_t, μ_n) = (0.5, 0.5) on the same 8 deposits: (i) ``gradient`` —
  ``cdjax fit`` (Gauss–Newton: the first point's pathwise Jacobian, corrected by
  Broyden along each move, with probes across the moves before a step that adds no
  direction, until the evaluated points span a secant; tangents at the first evaluation
  only); (ii)
  ``surrogate`` — :mod:`cdjax.fit.surface` on the grid, confirming batches to the blocked
  state; (iii) ``secant`` — the same Gauss–Newton from secants alone, no tangents; (iv)
  ``nelder-mead`` — scipy's, no tangents, capped at 3× (i)'s simulations, its points clipped
  into the range (scipy's bounds); ``nelder-mead-reflect``, last, the same with its points
  mirrored into the range instead (:class:`cdjax.fit.Bounds`), where the clipped simplex
  flattened onto a bound (truth 0).  Each fit's file
  (``runs/calibration/fit_*.h5``) is its checkpoint: an interrupted fit resumes without
  simulating its points again; a fit also reuses the other truths' evaluations of the same
  objective and kind (:func:`shared_steps`: every fit starts at the same point).
* every answer verified on 16 fresh deposits (seeds 1000–1015) at all 4 loads, to the
  blocked state: the largest |mean − target| over the loads.
* ``sigma``: identifiability — the secant fit of one truth again with σ⁺_zz added as a
  target at every load.

Stages are saved as they finish (``results/calibration/stages/*.json``); sweeps are
checkpointed run files in ``runs/calibration/`` (rerun to resume).  Costs: simulations
(scenes run) and wall time on the idle 2-core machine, compile time apart (the first
evaluation of each compiled objective minus the median of the others).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import benchlib  # noqa: F401 (first: one XLA CPU device per core)
import jax
import numpy as np
from benchlib import machine, read_json, run_sweep, write_json

from cdjax import config as cfgmod
from cdjax import fit, report, sweep
from cdjax.fit import surface
from cdjax.params import use_precision
from cdjax.statistics import mean_sem

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "calibration"
STAGES = OUT / "stages"
RUNS = ROOT / "runs" / "calibration"

GRID_CONFIG = ROOT / "configs" / "fit-grid.toml"
FIT_CONFIG = ROOT / "configs" / "fit.toml"
TRUTHS = ((0.1, 0.1), (0.3, 0.6), (0.6, 0.2), (1.0, 1.0))
COHESION_NUMBERS = (1600.0, 400.0, 100.0, 25.0)  # F_coh/(pR²)
PRESSURE = tuple(1.0 / c for c in COHESION_NUMBERS)  # [F_coh/R²]
DT = (0.2, 0.2, 0.1, 0.05)  # [τ]
LOADS = {"pressure": PRESSURE, "dt": DT}
GROUPS = (("mu_t",), ("mu_n",))
NAMES = ("mu_t", "mu_n")
START = np.array([0.5, 0.5])
TOLERANCE = 0.01
GRID = (0.0, 0.2, 0.5, 1.0, 2.0)
TRUTH_SEED, TRUTH_SEEDS = 500, 16
VERIFY_SEED, VERIFY_SEEDS = 1000, 16
BUDGET_FACTOR = 3  # Nelder–Mead's simulations at most this × the gradient fit's
METHODS = ("gradient", "surrogate", "secant", "nelder-mead", "nelder-mead-reflect")
#: The truths whose Nelder–Mead fit is run again with reflecting bounds (its simplex
#: flattened onto the bound μ_t = 0 with scipy's clipping ones).
REFLECT_TRUTHS = (0,)


def _list(values) -> str:
    return "[" + ", ".join(f"{float(v)!r}" for v in values) + "]"


def load_axes() -> list[str]:
    return [f"sweep.pressure={_list(PRESSURE)}", f"sweep.dt={_list(DT)}"]


def sweep_stage(name: str, overrides: list[str]) -> report.SweepData:
    """Run (or resume) the checkpointed sweep ``runs/calibration/NAME.h5`` of the fit
    scene (configs/fit-grid.toml with ``overrides``) to the end."""
    config, text = cfgmod.load(sweep.SweepConfig, GRID_CONFIG, overrides)
    path = RUNS / f"{name}.h5"
    run_sweep(name, config, text, path)
    return report.load(path)


def at_values(values: np.ndarray, first_seed: int, seeds: int) -> list[str]:
    """Overrides of one (μ_t, μ_n) point × the 4 loads on ``seeds`` deposits."""
    return [
        f"sweep.mu_t=[{float(values[0])!r}]",
        f"sweep.mu_n=[{float(values[1])!r}]",
        "sweep.zip=['pressure,dt']",
        *load_axes(),
        f"sweep.seeds={seeds}",
        f"scene.seed={first_seed}",
    ]


def curve(data: report.SweepData, field: str = "porosity") -> np.ndarray:
    """(loads, seeds) of a one-point sweep over the 4 loads."""
    return np.array(
        [data.fields[field][data.index(pressure=p, dt=d)] for p, d in zip(PRESSURE, DT, strict=True)]
    )


# --- stages ---------------------------------------------------------------------------


def stage_truths() -> dict:
    overrides = [
        f"sweep.mu_t={_list([t[0] for t in TRUTHS])}",
        f"sweep.mu_n={_list([t[1] for t in TRUTHS])}",
        "sweep.zip=['mu_t,mu_n', 'pressure,dt']",
        *load_axes(),
        f"sweep.seeds={TRUTH_SEEDS}",
        f"scene.seed={TRUTH_SEED}",
    ]
    data = sweep_stage("truths", overrides)
    out = {"seeds": [TRUTH_SEED, TRUTH_SEED + TRUTH_SEEDS - 1], "truths": []}
    for mu_t, mu_n in TRUTHS:
        rows = {}
        for field in ("porosity", "sigma_zz_plus", "coordination", "steps", "blocked"):
            rows[field] = [
                data.fields[field][data.index(mu_t=mu_t, mu_n=mu_n, pressure=p, dt=d)]
                for p, d in zip(PRESSURE, DT, strict=True)
            ]
        porosity = np.array(rows["porosity"])
        sigma = np.array(rows["sigma_zz_plus"])
        steps = np.array(rows["steps"])
        out["truths"].append(
            {
                "mu_t": mu_t,
                "mu_n": mu_n,
                "porosity": [mean_sem(r)[0] for r in porosity],
                "porosity_sem": [mean_sem(r)[1] for r in porosity],
                "sigma_zz_plus": [mean_sem(r)[0] for r in sigma],
                "sigma_zz_plus_sem": [mean_sem(r)[1] for r in sigma],
                "coordination": [float(np.mean(r)) for r in rows["coordination"]],
                "blocked_steps_median": [float(np.median(r)) for r in steps],
                "blocked_steps_max": [float(np.max(r)) for r in steps],
                "all_blocked": bool(np.all(rows["blocked"])),
            }
        )
    all_steps = np.concatenate([np.ravel(data.fields["steps"])])
    out["blocked_steps_p95"] = float(np.percentile(all_steps, 95))
    out["horizon_steps"] = int(np.ceil(out["blocked_steps_p95"] / 250.0) * 250)
    out["horizon_tau"] = out["horizon_steps"] * DT[0]
    out["fraction_blocked_by_horizon"] = float(np.mean(all_steps <= out["horizon_steps"]))
    return out


def stage_grid() -> dict:
    overrides = [
        f"sweep.mu_t={_list(GRID)}",
        f"sweep.mu_n={_list(GRID)}",
        "sweep.zip=['pressure,dt']",
        *load_axes(),
        f"sweep.seeds={fit_seeds()}",
        "scene.seed=0",
    ]
    data = sweep_stage("grid", overrides)
    # scenes that reached rest.max_time unblocked keep their frozen porosity (counted)
    table = surface.table(data, GROUPS, fit.Targets(porosity=[0.5] * 4, loads=LOADS), require_blocked=False)
    return {
        "n_not_blocked": int(np.sum(~np.asarray(data.fields["blocked"], bool))),
        "grid": list(GRID),
        "simulations": table.simulations,
        "scene_steps": float(np.sum(table.steps)) if table.steps is not None else None,
        "means": table.means.tolist(),  # (loads, mu_t, mu_n)
        "all_blocked": bool(np.all(data.fields["blocked"])),
        "wall_s": float(data.attrs.get("wall_time_s", np.nan)),
        # per deposit (loads, mu_t, mu_n, seeds): the identifiability of every observable
        "per_seed": {field: on_grid(data, field).tolist() for field in OBSERVABLES},
    }


#: The observables a calibration could target (the sweep's result fields).
OBSERVABLES = ("porosity", "sigma_zz_plus", "coordination")


def on_grid(data: report.SweepData, field: str) -> np.ndarray:
    """(loads, μ_t, μ_n, seeds) of ``field`` on the grid sweep."""
    return np.array(
        [
            [[data.fields[field][data.index(mu_t=a, mu_n=b, pressure=p, dt=d)] for b in GRID] for a in GRID]
            for p, d in zip(PRESSURE, DT, strict=True)
        ]
    )


def fit_seeds() -> int:
    """The fits' deposits (seeds 0 … fit.seeds − 1): the grid's and the confirmations' too."""
    return cfgmod.load(fit.FitConfig, FIT_CONFIG)[0].fit.seeds


def fit_config(optimizer: str, horizon: float) -> tuple[fit.FitConfig, str]:
    return cfgmod.load(
        fit.FitConfig,
        FIT_CONFIG,
        [
            f"fit.optimizer='{optimizer}'",
            f"fit.horizon={horizon!r}",
            f"fit.tolerance={TOLERANCE}",
            "fit.max_iterations=10",
        ],
    )


def targets_of(truth: dict, sigma: bool = False) -> fit.Targets:
    return fit.Targets(
        porosity=truth["porosity"],
        sigma_zz_plus=truth["sigma_zz_plus"] if sigma else None,
        loads=LOADS,
        tolerance=TOLERANCE,
    )


def record(result: fit.FitResult, method: str, t: int) -> dict:
    walls = [st.wall_s for st in result.steps]
    d = result.determination
    return {
        "truth": t,
        "method": method,
        "status": result.status,
        "message": result.message,
        "fitted": [float(v) for v in result.steps[-1].values],
        "simulations": result.simulations,
        "evaluations": len(result.steps),
        "tangents": [fit.has_pathwise(st) for st in result.steps],  # (finite pathwise derivatives)
        "wall_s_steps": walls,
        "kinds": [st.kind for st in result.steps],
        "values": [st.values.tolist() for st in result.steps],
        "means": [st.means.tolist() for st in result.steps],
        "fitted_sem": None if d is None else d.sem.tolist(),
        "worst_sem": None if d is None else d.worst,
        "worst_direction": None if d is None else d.direction.tolist(),
        "acceptable_region": region_of(result.region),
    }


def region_of(box: fit.Region | None) -> list[list[float]] | None:
    """[low, high] of an acceptable region (the values meeting every target within its
    tolerance), for the stage files."""
    return None if box is None else [np.asarray(box.low).tolist(), np.asarray(box.high).tolist()]


def stage_fit(t: int, method: str, truths: dict, sigma: bool = False) -> dict:
    truth = truths["truths"][t]
    targets = targets_of(truth, sigma)
    horizon = truths["horizon_tau"]
    name = f"fit_t{t}_{method}" + ("_sigma" if sigma else "")
    path = RUNS / f"{name}.h5"
    RUNS.mkdir(parents=True, exist_ok=True)
    optimizer = {"gradient": "gauss-newton", "secant": "secant"}.get(method, "secant")  # (Nelder–Mead: plain)
    config, text = fit_config(optimizer, horizon)
    known = []
    if path.exists():  # an interrupted fit of this stage: only if it is the same problem
        stored = fit.read(path)
        same = stored.targets == targets.normalized(config.fit.tolerance)
        same = same and np.array_equal(stored.start, np.clip(START, 0, config.fit.upper))
        if not (same and stored.config == config):
            sys.exit(f"{path} holds another fit (targets, start or config differ): remove it to rerun {name}")
        known = stored.steps

    def on_step(result: fit.FitResult) -> None:
        fit.save(path, config, text, result)
        st = result.steps[-1]
        print(
            f"  {name} {len(result.steps)}: {np.round(st.values, 4).tolist()} "
            f"E = {np.round(st.means, 4).tolist()} "
            f"loss {st.loss:.3g} ({st.wall_s:.0f} s, {st.kind})",
            flush=True,
        )

    shared = shared_steps(name, config, targets)
    print(
        f"{name}: truth {truth['mu_t'], truth['mu_n']}, {len(known)} known steps, "
        f"{len(shared)} of other fits to reuse",
        flush=True,
    )
    known = [*known, *shared]
    nelder_mead = method.startswith("nelder-mead")
    if nelder_mead:
        gradient = read_json(STAGES / f"fit_t{t}_gradient.json")
        if gradient is None:
            sys.exit(f"{name} needs fit_t{t}_gradient first (its budget is 3x that fit's simulations)")
        budget = BUDGET_FACTOR * gradient["simulations"]
        bounds = fit.Bounds.REFLECT if method.endswith("-reflect") else fit.Bounds.CLIP
        result = fit.minimize(
            config, GROUPS, targets, START, budget, on_step=on_step, known=known, bounds=bounds
        )
    else:
        result = fit.fit(config, GROUPS, targets, start=START, on_step=on_step, known=known)
    out = record(result, method, t)
    out["horizon_tau"] = horizon
    out["reused"] = [  # (another fit's step: its values and its stored wall time, also after a resume)
        any(np.array_equal(st.values, k.values) and st.wall_s == k.wall_s for k in shared)
        for st in result.steps
    ]
    if nelder_mead:
        out["budget"], out["bounds"] = budget, str(bounds)
    print(f"{name}: {result.status}: {result.message}", flush=True)
    return out


def shared_steps(name: str, config: fit.FitConfig, targets: fit.Targets) -> list[fit.Step]:
    """The evaluations of the other truths' fits that this fit may reuse: the same objective
    (load points, deposits) and the same kind of run — the same config, whose
    ``fit.optimizer`` decides which evaluations carry tangents (the gradient fits' first;
    the secant and Nelder–Mead fits share a config and run plain).  Superseded runs
    (``fit_….name.h5``) are not the study's.  Every fit starts at ``START``, so the first evaluation
    (and the secant's probes, Nelder–Mead's first simplex) recur across truths; the
    objective is bitwise the same from one process to the next (checked on the stored
    fits), so a reused step is the step the fit would have run, and it keeps its stored
    wall time: a fit's cost is what it would cost alone.  A step's loss is recomputed
    from its outcomes for this fit's targets."""
    steps: list[fit.Step] = []
    for path in sorted(RUNS.glob("fit_t*.h5")):
        if path.stem == name or "." in path.stem:
            continue
        stored = fit.read(path)
        if stored.config == config and stored.targets.points == targets.points:
            steps += stored.steps
    return steps


def stage_surrogate(t: int, truths: dict) -> dict:
    truth = truths["truths"][t]
    targets = targets_of(truth)
    data = report.load(RUNS / "grid.h5")
    table = surface.table(data, GROUPS, targets, require_blocked=False)
    confirmed: list[dict] = []

    def confirm(theta: np.ndarray) -> np.ndarray:
        k = len(confirmed)
        d = sweep_stage(f"confirm_t{t}_{k}", at_values(theta, 0, fit_seeds()))
        stored = [float(np.unique(d.values[n])[0]) for n in NAMES]
        if not np.allclose(stored, theta, rtol=0, atol=1e-12):  # a file of an earlier, other path
            sys.exit(f"confirm_t{t}_{k}.h5 holds {stored}, not {theta.tolist()}: remove it to rerun")
        per_seed = curve(d)
        confirmed.append(
            {
                "values": theta.tolist(),
                "means": per_seed.mean(axis=1).tolist(),
                "wall_s": float(d.attrs.get("wall_time_s", np.nan)),
                "scene_steps": float(np.sum(d.fields["steps"])),
            }
        )
        return per_seed

    r = surface.fit(table, NAMES, np.array(truth["porosity"]), np.full(4, TOLERANCE), confirm)
    d = r.determination
    return {
        "truth": t,
        "method": "surrogate",
        "status": r.status,
        "message": r.message,
        "fitted": r.values.tolist(),
        "simulations": r.simulations,
        "grid_simulations": r.grid_simulations,
        "confirm_simulations": r.confirm_simulations,
        "confirmations": confirmed,
        "fitted_sem": None if d is None else d.sem.tolist(),
        "worst_sem": None if d is None else d.worst,
        "worst_direction": None if d is None else d.direction.tolist(),
        "acceptable_region": region_of(r.region),
    }


def stage_verify(t: int, method: str, truths: dict, fitted: list[float]) -> dict:
    data = sweep_stage(f"verify_t{t}_{method}", at_values(np.array(fitted), VERIFY_SEED, VERIFY_SEEDS))
    porosity = curve(data)
    target = np.array(truths["truths"][t]["porosity"])
    means = porosity.mean(axis=1)
    return {
        "truth": t,
        "method": method,
        "fitted": fitted,
        "means": means.tolist(),
        "sems": [mean_sem(r)[1] for r in porosity],
        "errors": (means - target).tolist(),
        "verified_max_abs_error": float(np.max(np.abs(means - target))),
        "all_blocked": bool(np.all(data.fields["blocked"])),
        "within_0_01": bool(np.max(np.abs(means - target)) <= 0.01),
    }


# --- driver ---------------------------------------------------------------------------


def engine_commit() -> str:
    """The commit of the cdjax that runs this study, with "+changes(files)" naming the files
    of its tree that differ from it."""
    import subprocess

    import cdjax

    where = Path(cdjax.__file__).resolve().parents[1]

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=where, capture_output=True, text=True, check=True).stdout

    try:
        head, dirty = git("rev-parse", "HEAD"), git("status", "--porcelain", "cdjax")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    changed = sorted(line[3:] for line in dirty.splitlines() if line.strip())
    return head.strip() + (f"+changes({', '.join(changed)})" if changed else "")


def save_stage(name: str, data: dict) -> dict:
    write_json(
        STAGES / f"{name}.json",
        {**data, "machine": machine(), "jax": jax.__version__, "engine_commit": engine_commit()},
    )
    return data


def stage(name: str, make) -> dict:
    done = read_json(STAGES / f"{name}.json")
    if done is not None:
        return done
    t0 = time.perf_counter()
    data = make()
    data["stage_wall_s"] = time.perf_counter() - t0
    return save_stage(name, data)


def plan() -> list[str]:
    """The stages in the order they run: the surrogate fits first (the grid's simulations
    serve all four truths), then per truth the secant and gradient fits, each verified,
    then the σ⁺ fit, and last the Nelder–Mead fits (each after the gradient fit whose
    simulations cap it; at up to 3× its simulations they are the study's largest cost, so
    the comparison of the derivative methods and the identifiability answer come first),
    then the Nelder–Mead fits with reflecting bounds."""
    names = ["truths", "grid"]
    for t in range(len(TRUTHS)):
        names += [f"fit_t{t}_surrogate", f"verify_t{t}_surrogate"]
    for t in range(len(TRUTHS)):
        for m in ("secant", "gradient"):
            names += [f"fit_t{t}_{m}", f"verify_t{t}_{m}"]
    names.append(f"fit_t{min(1, len(TRUTHS) - 1)}_secant_sigma")
    for t in range(len(TRUTHS)):
        names += [f"fit_t{t}_nelder-mead", f"verify_t{t}_nelder-mead"]
    for t in REFLECT_TRUTHS:
        names += [f"fit_t{t}_nelder-mead-reflect", f"verify_t{t}_nelder-mead-reflect"]
    return names


def run(name: str) -> dict | None:
    truths = read_json(STAGES / "truths.json")
    if name == "truths":
        return stage(name, stage_truths)
    if name == "grid":
        return stage(name, stage_grid)
    if truths is None:
        sys.exit(f"{name} needs the truths stage first")
    parts = name.split("_")
    t = int(parts[1][1:])
    if name.startswith("verify_"):
        method = parts[2]
        answer = read_json(STAGES / f"fit_t{t}_{method}.json")
        if answer is None:
            sys.exit(f"{name} needs fit_t{t}_{method} first")
        if answer["status"] not in ("converged", "undetermined"):
            return None  # nothing to verify: the fit gave no answer
        return stage(name, lambda: stage_verify(t, method, truths, answer["fitted"]))
    if name.endswith("_surrogate"):
        if read_json(STAGES / "grid.json") is None:
            sys.exit(f"{name} needs the grid stage first")
        return stage(name, lambda: stage_surrogate(t, truths))
    method = parts[2]
    return stage(name, lambda: stage_fit(t, method, truths, sigma=name.endswith("_sigma")))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", help="run these stages only (names: see --list)")
    ap.add_argument("--list", action="store_true", help="list the stages and whether each is done")
    ap.add_argument("--report", action="store_true", help="summarize the finished stages only")
    args = ap.parse_args()
    if args.list:
        for name in plan():
            print(f"{name:32s} {'done' if (STAGES / f'{name}.json').exists() else '-'}")
        return
    if not args.report:
        use_precision("float64")
        for name in args.only or plan():
            run(name)
    import calibration_report

    calibration_report.write(OUT, STAGES)


if __name__ == "__main__":
    main()
