"""The report of experiments/calibration.py: ``summary.json`` (a list ``fits``), ``table.md``
and ``calibration.png`` from the finished stages (whatever has run so far)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from benchlib import read_json, write_json

#: the study's constants (experiments/calibration.py)
from calibration import BUDGET_FACTOR, COHESION_NUMBERS, METHODS, START, TOLERANCE, TRUTHS

from cdjax import fit


def _wall(entry: dict) -> tuple[float | None, float | None]:
    """(wall time without the compile, the compile estimate) of a fit's evaluations: the
    first evaluation of each compiled objective (with tangents, without) compiles it or
    reads it from the cache: it is replaced by the median of that objective's other
    evaluations, and its excess is the compile estimate; an objective evaluated once keeps
    its compile in (the gradient fit's one tangent evaluation: a read of the persistent
    compilation cache where an earlier fit compiled the tangent program, else a compile)."""
    walls = np.asarray(entry.get("wall_s_steps") or [], dtype=np.float64)
    if len(walls) == 0:
        return None, None
    flags = np.asarray(entry.get("tangents") or [False] * len(walls))
    total, compile_s = 0.0, None
    for flag in (True, False):
        group = walls[flags == flag]
        if len(group) < 2:
            total += float(np.sum(group))
            continue
        typical = float(np.median(group[1:]))
        total += typical + float(np.sum(group[1:]))
        compile_s = (compile_s or 0.0) + float(group[0] - typical)
    return total, compile_s


def idle_rate(stages: Path) -> float | None:
    """Scene-steps per second of the surrogates' confirming sweeps (run to the blocked state on
    the idle machine, as the grid's scenes): the rate that turns the grid's scene-steps into an
    idle-machine wall time (the grid itself ran beside other work, so its own wall time is not
    one). The confirmations sit near the truths, the grid's scenes all over its box: the rate
    is an estimate, good to the spread of the confirmations' own rates."""
    steps = wall = 0.0
    for t in range(len(TRUTHS)):
        entry = read_json(stages / f"fit_t{t}_surrogate.json") or {}
        for c in entry.get("confirmations", []):
            if c.get("wall_s") and c.get("scene_steps"):
                steps, wall = steps + c["scene_steps"], wall + c["wall_s"]
    return steps / wall if wall > 0 else None


def grid_idle_wall(stages: Path) -> float | None:
    """The grid's wall time on the idle machine [s], estimated at :func:`idle_rate`."""
    grid, rate = read_json(stages / "grid.json") or {}, idle_rate(stages)
    return None if rate is None or "scene_steps" not in grid else grid["scene_steps"] / rate


def fits(stages: Path, truths: dict) -> list[dict]:
    grid_wall = grid_idle_wall(stages)
    out = []
    for t in range(len(TRUTHS)):
        for method in METHODS:
            entry = read_json(stages / f"fit_t{t}_{method}.json")
            if entry is None:
                continue
            check = read_json(stages / f"verify_t{t}_{method}.json")
            if method == "surrogate":
                confirm = sum(c.get("wall_s") or 0.0 for c in entry.get("confirmations", []))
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
                    "acceptable_region": entry.get("acceptable_region"),
                    "region_holds_truth": holds_truth(entry.get("acceptable_region"), TRUTHS[t]),
                    "region_checks": entry.get("kinds", []).count("region check"),
                    "verified_max_abs_error": None if check is None else check["verified_max_abs_error"],
                    "verified_error_se": None if check is None else _error_se(check, truths["truths"][t]),
                    "verified_errors": None if check is None else check["errors"],
                    "verified_all_blocked": None if check is None else check["all_blocked"],
                    "simulations": entry["simulations"],
                    "evaluations": entry.get("evaluations"),
                    "tangent_evaluations": None if "tangents" not in entry else sum(entry["tangents"]),
                    "wall_s": wall,
                    "wall_s_grid_amortized": amortized,
                    "compile_s": compile_s,
                    "message": entry["message"],
                }
            )
    return out


def _error_se(check: dict, truth: dict) -> float:
    """The standard error of the verified error at its worst load: the fresh deposits' SEM
    and the truth's own (its curve is a mean over 16 deposits too), in quadrature — an
    answer whose true error is a little under the tolerance verifies or not by this much."""
    k = int(np.argmax(np.abs(check["errors"])))
    return float(np.hypot(check["sems"][k], truth["porosity_sem"][k]))


def holds_truth(box: list[list[float]] | None, truth: tuple[float, ...]) -> bool | None:
    """Whether an acceptable region [low, high] holds the truth (None: no region)."""
    if not box:
        return None
    low, high = (np.array(b) for b in box)
    return bool(np.all((low <= truth) & (truth <= high)))


def region_text(low: list[float], high: list[float]) -> str:
    """An acceptable region as "lo…hi × lo…hi" (μ_t × μ_n)."""
    return " × ".join(f"{lo:.2f}…{hi:.2f}" for lo, hi in zip(low, high, strict=True))


def table(rows: list[dict]) -> str:
    lines = [
        "| truth (μ_t, μ_n) | method | status | fitted (μ_t, μ_n) | ± | within tolerance "
        "| holds truth | verified max error | simulations | wall [s] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        fitted = ", ".join(f"{v:.3f}" for v in r["fitted"])
        sem = "" if not r["fitted_sem"] else ", ".join(f"{v:.2g}" for v in r["fitted_sem"])
        err = "—"
        if r["verified_max_abs_error"] is not None:
            err = f"{r['verified_max_abs_error']:.4f} ± {r['verified_error_se']:.4f}"
        wall = "—" if r["wall_s"] is None else f"{r['wall_s']:.0f}"
        box = r.get("acceptable_region")
        region = "" if not box else region_text(*box)
        holds = {None: "", True: "✓", False: "✗"}[r["region_holds_truth"]]
        lines.append(
            f"| {tuple(r['truth'])} | {r['method']} | {r['status']} | ({fitted}) | {sem} | {region} "
            f"| {holds} | {err} | {r['simulations']} | {wall} |"
        )
    return "\n".join(lines) + "\n"


def figure(out: Path, stages: Path, rows: list[dict], truths: dict) -> None:
    """calibration.png: per truth, (top) each verified answer's curve minus the target with
    the ±tolerance band, (bottom) the (μ_t, μ_n) plane — the region whose interpolated
    porosity curve meets the truth's within the tolerance (grey), the truth (star), each
    method's evaluated points, its answer and (dashed) a local fit's acceptable region, its
    linear model's; right: simulations per fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from figures import save_figure

    from cdjax.fit import surface

    grid = read_json(stages / "grid.json")
    n = len(TRUTHS)
    fig, axes = plt.subplots(2, n + 1, figsize=(4 * (n + 1), 7.2))
    x = np.array(COHESION_NUMBERS)
    colors = dict(zip(METHODS, ("C0", "C1", "C2", "C3", "C4"), strict=True))
    if grid is not None and "per_seed" in grid:
        nodes = np.array(grid["grid"])
        f = surface.interpolant(surface.Table((nodes, nodes), np.asarray(grid["per_seed"]["porosity"])))
        mt, mn = np.meshgrid(np.linspace(nodes[0], nodes[-1], 201), np.linspace(nodes[0], nodes[-1], 201))
        plane = f(np.stack([mt, mn], -1))  # (201, 201, 4)
    for t in range(n):
        top, bottom = axes[0, t], axes[1, t]
        top.axhspan(-TOLERANCE, TOLERANCE, color="0.9")
        top.axhline(0.0, color="k", lw=0.8)
        for method in METHODS:
            check = read_json(stages / f"verify_t{t}_{method}.json")
            if check is not None:
                top.errorbar(
                    x,
                    check["errors"],
                    check["sems"],
                    fmt="o--",
                    capsize=2,
                    color=colors[method],
                    label=f"{method}",
                )
        top.set(
            xscale="log",
            xlabel="F_coh/(pR²)",
            ylabel="verified E − target (16 fresh deposits)",
            title=f"truth (μ_t, μ_n) = {TRUTHS[t]}",
            ylim=(-0.03, 0.03),
            xlim=(15, 2500),
        )
        top.legend(fontsize=7)
        if grid is not None and "per_seed" in grid:
            target = f(np.array(TRUTHS[t], float)[None])[0]
            inside = np.all(np.abs(plane - target) <= TOLERANCE, axis=-1)
            bottom.contourf(mt, mn, inside.astype(float), levels=[0.5, 1.5], colors=["0.85"])
        for r in rows:
            if r["truth_index"] != t:
                continue
            entry = read_json(stages / f"fit_t{t}_{r['method']}.json") or {}
            path = np.array(entry.get("values") or [c["values"] for c in entry.get("confirmations", [])])
            if len(path):
                bottom.plot(path[:, 0], path[:, 1], ".-", color=colors[r["method"]], lw=0.8, ms=3, alpha=0.7)
            bottom.plot(*r["fitted"], "o", color=colors[r["method"]], label=f"{r['method']}: {r['status']}")
            box = r.get("acceptable_region")
            if box and r["method"] != "surrogate":  # (a local fit's region: its linear model's)
                (x0, y0), (x1, y1) = box
                bottom.add_patch(
                    matplotlib.patches.Rectangle(
                        (x0, y0), x1 - x0, y1 - y0, fill=False, ls="--", lw=0.9, color=colors[r["method"]]
                    )
                )
        bottom.plot(*TRUTHS[t], "k*", ms=12, label="truth")
        bottom.set(
            xlabel="μ_t",
            ylabel="μ_n",
            xlim=(0, 2),
            ylim=(0, 2),
            title="within 0.01: grid (grey), local fit (dashed)",
        )
        bottom.legend(fontsize=7)
    ax = axes[0, -1]
    width = 0.8 / len(METHODS)
    for k, method in enumerate(METHODS):
        mine = [r for r in rows if r["method"] == method]
        if not mine:  # (an empty bar set's legend entry would take the first colour)
            continue
        ax.bar(
            np.array([r["truth_index"] for r in mine]) + width * (k - (len(METHODS) - 1) / 2),
            [r["simulations"] for r in mine],
            width=width,
            label=method,
            color=colors[method],
        )
    ax.set(
        xlabel="truth (μ_t, μ_n)",
        ylabel="simulations",
        title=f"cost from (μ_t, μ_n) = {tuple(float(v) for v in START)}",
        xticks=range(n),
        xticklabels=[str(t) for t in TRUTHS],
    )
    ax.legend(fontsize=7)
    axes[1, -1].axis("off")
    save_figure(fig, out / "calibration.png")


#: What counts as meeting a target of each observable, for the acceptable regions: the
#: study's porosity tolerance, fit.sigma_tolerance for σ⁺_zz [p], and 0.1 for the mean
#: coordination number (an assumption: a measured one is hardly known better).
OBSERVABLE_TOLERANCE = {"porosity": TOLERANCE, "sigma_zz_plus": 0.1, "coordination": 0.1}


#: The observable sets of the identifiability analysis: (label, observables at the 4 loads,
#: the porosity tolerance, the value known beforehand: None, or its index in (μ_t, μ_n)).
OBSERVABLE_SETS = (
    ("porosity", ("porosity",), TOLERANCE, None),
    ("porosity, tolerance 0.005", ("porosity",), 0.005, None),
    ("porosity + sigma+", ("porosity", "sigma_zz_plus"), TOLERANCE, None),
    ("porosity + coordination", ("porosity", "coordination"), TOLERANCE, None),
    ("porosity + sigma+ + coordination", ("porosity", "sigma_zz_plus", "coordination"), TOLERANCE, None),
    ("porosity, mu_t known", ("porosity",), TOLERANCE, 0),
    ("porosity, mu_n known", ("porosity",), TOLERANCE, 1),
)


def identifiability(stages: Path) -> list[dict] | None:
    """At each truth, how well each set of observables (at the 4 loads; or the porosity
    curve with one of the two values known) determines (μ_t, μ_n), from the grid alone
    (no simulation more): (i) locally, the 8-deposit objective's scatter at the nearest
    node through the multilinear interpolant's Jacobian (:func:`cdjax.fit.surface.jacobian`,
    :func:`cdjax.fit.sampling_error`); (ii) over the grid's box, the acceptable region —
    the values whose interpolated observables meet the truth's within their tolerances
    (:data:`OBSERVABLE_TOLERANCE`; :func:`cdjax.fit.surface.region`, as the surrogate
    fit's verdict).  Determined: both within ± 0.1.  The grid's means scatter by their
    SEM, 0.002–0.006 in porosity, which bounds how small a tolerance means anything here."""
    from cdjax.fit import sampling_error, surface

    grid = read_json(stages / "grid.json")
    if grid is None or "per_seed" not in grid:
        return None
    axes = (np.array(grid["grid"]), np.array(grid["grid"]))
    out = []
    for truth in TRUTHS:
        theta = np.array(truth, float)
        node = tuple(int(np.argmin(np.abs(a - v))) for a, v in zip(axes, theta, strict=True))
        row: dict = {"truth": list(truth), "node": [float(axes[g][i]) for g, i in enumerate(node)]}
        for label, fields, porosity_tolerance, known in OBSERVABLE_SETS:
            values = np.concatenate([np.asarray(grid["per_seed"][f]) for f in fields])  # (T, n, n, S)
            f = surface.interpolant(surface.Table(axes, values))
            jac = surface.jacobian(f, axes, theta)
            lattice = None  # (the surrogate's, over the box)
            if known is not None:  # the other value alone is free: a line through the truth
                jac = np.delete(jac, known, axis=1)
                free = axes[1 - known]
                lattice = np.tile(theta, (surface.LATTICE[1], 1))
                lattice[:, 1 - known] = np.linspace(free[0], free[-1], surface.LATTICE[1])
            d = sampling_error(values[(slice(None), *node)], jac)
            tolerance = np.repeat(
                [porosity_tolerance if k == "porosity" else OBSERVABLE_TOLERANCE[k] for k in fields],
                len(COHESION_NUMBERS),
            )
            box = surface.region(f, axes, f(theta[None])[0], tolerance, lattice=lattice)
            row[label] = {
                "sem": d.sem.tolist(),
                "worst": d.worst,
                "direction": d.direction.tolist(),
                "reason": d.reason,
                "acceptable_region": [box.low.tolist(), box.high.tolist()],
                "determined": bool(d.reason == "" and d.worst <= 0.1 and np.all(box.half_width <= 0.1)),
            }
        out.append(row)
    return out


def identifiability_table(rows: list[dict]) -> str:
    """The acceptable regions of :func:`identifiability`, one row per truth."""
    labels = [label for label, *_ in OBSERVABLE_SETS]
    lines = [
        "| truth (μ_t, μ_n) | " + " | ".join(labels) + " |",
        "|---|" + "---|" * len(labels),
    ]
    for r in rows:
        cells = [
            region_text(*r[label]["acceptable_region"]) + (" ✓" if r[label]["determined"] else "")
            for label in labels
        ]
        lines.append(f"| {tuple(r['truth'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def sigma_fit(stages: Path) -> dict | None:
    """The secant fit of one truth with σ⁺_zz targets added (``fit_t*_secant_sigma``): does an
    added observable make a local fit determine (μ_t, μ_n)?  Its verdict, fitted values, the
    linear model's region, and whether that region holds the truth."""
    found = sorted(stages.glob("fit_t*_secant_sigma.json"))
    if not found:
        return None
    entry = read_json(found[0])
    keys = ("truth", "status", "message", "fitted", "fitted_sem", "acceptable_region", "simulations")
    return {k: entry[k] for k in keys} | {
        "region_holds_truth": holds_truth(entry["acceptable_region"], TRUTHS[entry["truth"]]),
        "region_checks": entry.get("kinds", []).count("region check"),
    }


def bounds_on_interpolant(stages: Path) -> list[dict] | None:
    """Nelder–Mead with scipy's clipping bounds against reflecting ones
    (:class:`cdjax.fit.Bounds`) on the grid's porosity interpolant instead of the
    simulation (no simulation): the study's search (:func:`cdjax.fit.baselines.search`
    with the study's fit settings), loss, start and budget in evaluations (3× the gradient
    fit's), stopped where every target is met on the interpolant.  Does the clipped
    simplex's collapse onto a bound come from the bounds or from the objective?"""
    from calibration import fit_config

    from cdjax.fit import surface

    grid, truths = read_json(stages / "grid.json"), read_json(stages / "truths.json")
    if grid is None or "per_seed" not in grid or truths is None:
        return None
    settings = fit_config("secant", truths["horizon_tau"])[0].fit
    nodes = np.array(grid["grid"])
    f = surface.interpolant(surface.Table((nodes, nodes), np.asarray(grid["per_seed"]["porosity"])))
    rows = []
    for t, truth in enumerate(truths["truths"]):
        gradient = read_json(stages / f"fit_t{t}_gradient.json")
        if gradient is None:
            continue
        budget = BUDGET_FACTOR * gradient["evaluations"]
        target = np.array(truth["porosity"])
        row: dict = {"truth": list(TRUTHS[t]), "budget_evaluations": budget}
        for bounds in fit.Bounds:
            row[str(bounds)] = _nelder_mead_on(f, target, bounds, budget, settings)
        rows.append(row)
    return rows


class _StopSearchError(Exception):
    pass


def _nelder_mead_on(
    f: Callable, target: np.ndarray, bounds: fit.Bounds, budget: int, settings: fit.FitSettings
) -> dict:
    """:func:`cdjax.fit.baselines.search` on the fit's loss and stopping rule
    (:func:`cdjax.fit.residuals.loss`, :func:`~cdjax.fit.residuals.met`) with the interpolant ``f`` for the
    seed-mean porosities: how it ends, after how many evaluations, where."""
    points: list[np.ndarray] = []
    targets = fit.Targets(porosity=target)

    def loss(x: np.ndarray) -> float:
        if len(points) >= budget:
            raise _StopSearchError("budget")
        points.append(x)
        mean = f(x[None])[0][:, None]  # (P, 1): the interpolant as one deposit
        no_slope = np.zeros((len(mean), len(x)))
        step = fit.Step(x, mean, np.zeros_like(mean), no_slope, no_slope, loss=0.0, wall_s=0.0)
        if fit.residuals.met(step, targets, settings):
            raise _StopSearchError("met")
        return fit.residuals.loss(step, targets, settings)[0]

    try:
        fit.baselines.search(loss, START, settings, bounds=bounds)
        why = "stopped on its own"
    except _StopSearchError as stop:
        why = str(stop)
    last = np.array(points[-3:])
    on_face = (last == 0.0) | (last == settings.upper)
    return {
        "end": why,
        "evaluations": len(points),
        "last": points[-1].tolist(),
        "last_3_on_a_bound": bool(np.any(np.all(on_face, axis=0))),
    }


def write(out: Path, stages: Path) -> None:
    truths = read_json(stages / "truths.json")
    if truths is None:
        sys.exit(f"{stages / 'truths.json'} is missing: run the truths stage first")
    rows = fits(stages, truths)
    grid = read_json(stages / "grid.json") or {}
    summary = {
        "command": "python experiments/calibration.py",
        "fits": rows,
        "truths": truths["truths"],
        "horizon_tau": truths["horizon_tau"],
        "tolerance": TOLERANCE,
        "cohesion_numbers": list(COHESION_NUMBERS),
        "grid": {k: v for k, v in grid.items() if k != "per_seed"},
        "grid_idle_wall_s_estimate": {
            "value": grid_idle_wall(stages),
            "scene_steps_per_s": idle_rate(stages),
            "how": "the grid's scene-steps at the surrogates' confirming sweeps' idle rate; a surrogate "
            "fit's wall_s is this plus its confirmations, wall_s_grid_amortized a quarter of it plus them",
        },
        "identifiability": identifiability(stages),
        "sigma_fit": sigma_fit(stages),
        "nelder_mead_bounds_on_interpolant": bounds_on_interpolant(stages),
    }
    write_json(out / "summary.json", summary)
    ident = summary["identifiability"]
    text = table(rows) + (
        "\nWithin tolerance: the region where every target is met (a local fit's: its linear model's, "
        "checked beyond its faces where it said converged; the surrogate's: the grid's interpolant); "
        "holds truth: whether it holds the truth.\n"
        "\nVerified max error: the largest |E − target| over the 4 loads on 16 fresh deposits, ± its "
        "standard error (the fresh deposits' and the truth's 16-deposit SEM in quadrature).\n"
    )
    if ident:
        text += (
            "\nAcceptable regions μ_t × μ_n (every observable within its tolerance at the 4 loads, "
            "on the grid's interpolant; ✓: determined to ± 0.1; with one value known, the other's range):\n\n"
            + identifiability_table(ident)
        )
    sig = summary["sigma_fit"]
    if sig:
        region = region_text(*sig["acceptable_region"])
        text += (
            f"\nWith σ⁺_zz targets added (secant fit of {tuple(TRUTHS[sig['truth']])}): {sig['status']} at "
            f"({', '.join(f'{v:.3f}' for v in sig['fitted'])}), region {region} (the linear model's, "
            f"checked by simulation at {sig['region_checks']} points beyond it), "
            f"{'holds' if sig['region_holds_truth'] else 'does not hold'} the truth; "
            f"{sig['simulations']} simulations.\n"
        )
    nm = summary["nelder_mead_bounds_on_interpolant"]
    if nm:
        text += "\nNelder–Mead on the grid's interpolant (no simulation), clipping vs reflecting bounds:\n\n"
        text += "| truth (μ_t, μ_n) | budget | clip | reflect |\n|---|---|---|---|\n"
        for r in nm:
            cells = [
                f"{c['end']} after {c['evaluations']} at ({', '.join(f'{v:.3f}' for v in c['last'])})"
                + (", on a bound" if c["last_3_on_a_bound"] else "")
                for c in (r["clip"], r["reflect"])
            ]
            text += f"| {tuple(r['truth'])} | {r['budget_evaluations']} | " + " | ".join(cells) + " |\n"
    (out / "table.md").write_text(text)
    figure(out, stages, rows, truths)
    print(table(rows))
