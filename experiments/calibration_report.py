"""The report of experiments/calibration.py: ``summary.json`` (a list ``fits``), ``table.md``
and ``calibration.png`` from the finished stages (whatever has run so far)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from benchlib import read_json, write_json

#: the study's constants (experiments/calibration.py)
from calibration import COHESION_NUMBERS, METHODS, START, TOLERANCE, TRUTHS


def _wall(entry: dict) -> tuple[float | None, float | None]:
    """(wall time without the compile, the compile estimate) of a fit's evaluations: the
    first evaluation of a fit compiles its objective (or reads it from the cache): it is
    replaced by the median of the others, and its excess is the compile estimate."""
    walls = entry.get("wall_s_steps") or []
    if len(walls) < 2:
        return (float(sum(walls)) if walls else None), None
    typical = float(np.median(walls[1:]))
    return float(typical + sum(walls[1:])), float(walls[0] - typical)


def fits(stages: Path) -> list[dict]:
    grid = read_json(stages / "grid.json") or {}
    out = []
    for t in range(len(TRUTHS)):
        for method in METHODS:
            entry = read_json(stages / f"fit_t{t}_{method}.json")
            if entry is None:
                continue
            check = read_json(stages / f"verify_t{t}_{method}.json")
            if method == "surrogate":
                confirm = sum(c.get("wall_s") or 0.0 for c in entry.get("confirmations", []))
                grid_wall = grid.get("wall_s")
                wall, compile_s = (None if grid_wall is None else grid_wall + confirm), None
                amortized = None if grid_wall is None else grid_wall / len(TRUTHS) + confirm
            else:
                wall, compile_s = _wall(entry)
                amortized = wall
            out.append(
                {
                    "truth": list(TRUTHS[t]),
                    "truth_index": t,
                    "method": method,
                    "status": entry["status"],
                    "fitted": entry["fitted"],
                    "fitted_sem": entry.get("fitted_sem"),
                    "worst_sem": entry.get("worst_sem"),
                    "verified_max_abs_error": None if check is None else check["verified_max_abs_error"],
                    "verified_errors": None if check is None else check["errors"],
                    "verified_all_blocked": None if check is None else check["all_blocked"],
                    "simulations": entry["simulations"],
                    "evaluations": entry.get("evaluations"),
                    "wall_s": wall,
                    "wall_s_grid_amortized": amortized,
                    "compile_s": compile_s,
                    "message": entry["message"],
                }
            )
    return out


def table(rows: list[dict]) -> str:
    lines = [
        "| truth (μ_t, μ_n) | method | status | fitted (μ_t, μ_n) | ± | verified max error "
        "| simulations | wall [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        fitted = ", ".join(f"{v:.3f}" for v in r["fitted"])
        sem = "" if not r["fitted_sem"] else ", ".join(f"{v:.2g}" for v in r["fitted_sem"])
        err = "—" if r["verified_max_abs_error"] is None else f"{r['verified_max_abs_error']:.4f}"
        wall = "—" if r["wall_s"] is None else f"{r['wall_s']:.0f}"
        lines.append(
            f"| {tuple(r['truth'])} | {r['method']} | {r['status']} | ({fitted}) | {sem} | {err} | "
            f"{r['simulations']} | {wall} |"
        )
    return "\n".join(lines) + "\n"


def figure(out: Path, stages: Path, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from figures import save_figure

    truths = read_json(stages / "truths.json")
    if truths is None:
        return
    fig, axes = plt.subplots(1, len(TRUTHS) + 1, figsize=(4 * (len(TRUTHS) + 1), 3.6))
    x = np.array(COHESION_NUMBERS)
    for t, ax in enumerate(axes[:-1]):
        truth = truths["truths"][t]
        ax.errorbar(x, truth["porosity"], truth["porosity_sem"], fmt="ko-", label="target (16 deposits)")
        ax.fill_between(
            x, np.array(truth["porosity"]) - TOLERANCE, np.array(truth["porosity"]) + TOLERANCE, color="0.9"
        )
        for method in METHODS:
            check = read_json(stages / f"verify_t{t}_{method}.json")
            if check is not None:
                ax.errorbar(
                    x, check["means"], check["sems"], fmt=".--", capsize=2, label=f"{method} (verified)"
                )
        ax.set(
            xscale="log", xlabel="F_coh/(pR²)", ylabel="porosity E", title=f"truth (μ_t, μ_n) = {TRUTHS[t]}"
        )
        ax.legend(fontsize=7)
    ax = axes[-1]
    for k, method in enumerate(METHODS):
        sims = [r["simulations"] for r in rows if r["method"] == method]
        ts = [r["truth_index"] for r in rows if r["method"] == method]
        ax.bar(np.array(ts) + 0.2 * (k - 1.5), sims, width=0.2, label=method)
    ax.set(
        xlabel="truth (μ_t, μ_n)",
        ylabel="simulations",
        title=f"cost from (μ_t, μ_n) = {tuple(float(v) for v in START)}",
        xticks=range(len(TRUTHS)),
        xticklabels=[str(t) for t in TRUTHS],
    )
    ax.legend(fontsize=7)
    save_figure(fig, out / "calibration.png")


def identifiability(stages: Path) -> list[dict] | None:
    """At each truth, how well the 8-deposit objective of each set of observables (at the
    4 loads) determines (μ_t, μ_n): the grid's per-deposit scatter at the nearest node
    through the multilinear interpolant's Jacobian (:func:`cdjax.fit.surface.jacobian`, as the
    surrogate fit's verdict; :func:`cdjax.fit.sampling_error`) — from the grid alone,
    no simulation more."""
    from cdjax.fit import sampling_error, surface

    grid = read_json(stages / "grid.json")
    if grid is None or "per_seed" not in grid:
        return None
    axes = (np.array(grid["grid"]), np.array(grid["grid"]))
    sets = {
        "porosity": ("porosity",),
        "porosity + sigma+": ("porosity", "sigma_zz_plus"),
        "porosity + coordination": ("porosity", "coordination"),
        "porosity + sigma+ + coordination": ("porosity", "sigma_zz_plus", "coordination"),
    }
    out = []
    for truth in TRUTHS:
        theta = np.array(truth, float)
        node = tuple(int(np.argmin(np.abs(a - v))) for a, v in zip(axes, theta, strict=True))
        row: dict = {"truth": list(truth), "node": [float(axes[g][i]) for g, i in enumerate(node)]}
        for label, fields in sets.items():
            values = np.concatenate([np.asarray(grid["per_seed"][f]) for f in fields])  # (T, n, n, S)
            f = surface.interpolant(surface.Table(axes, values))
            d = sampling_error(values[(slice(None), *node)], surface.jacobian(f, axes, theta))
            row[label] = {
                "sem": d.sem.tolist(),
                "worst": d.worst,
                "direction": d.direction.tolist(),
                "reason": d.reason,
                "determined": bool(d.reason == "" and d.worst <= 0.1),
            }
        out.append(row)
    return out


def write(out: Path, stages: Path) -> None:
    rows = fits(stages)
    truths = read_json(stages / "truths.json")
    summary = {
        "command": "python experiments/calibration.py",
        "fits": rows,
        "truths": None if truths is None else truths["truths"],
        "horizon_tau": None if truths is None else truths["horizon_tau"],
        "tolerance": TOLERANCE,
        "cohesion_numbers": list(COHESION_NUMBERS),
        "grid": {k: v for k, v in (read_json(stages / "grid.json") or {}).items() if k != "per_seed"},
        "identifiability": identifiability(stages),
    }
    write_json(out / "summary.json", summary)
    (out / "table.md").write_text(table(rows))
    figure(out, stages, rows)
    print(table(rows))
