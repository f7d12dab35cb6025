"""Summary of the model-variant study (``experiments/variants.py --report``).

Reads ``stages/*.json`` and writes ``summary.json`` (one row per variant), ``table.md``
and ``variants.png``.  Means over the deposit seeds with their standard errors
(σ/√n, n − 1 in σ); the torque increments E₁(1,0) = E(1,0) − E(0,0), E₁(0,1) and
E₁(1,1) are taken seed by seed within a variant (the same deposit at every point), and a
variant's shift from the baseline, ΔE(0,0), seed by seed against the baseline's run of the
same deposit (where the deposit is not the variable).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from figures import save_figure

from cdjax.report import PAPER, PAPER_TABLE1
from cdjax.statistics import mean_sem

#: The paper's E at the four points (Fig. 5: E₀ and E₀ + E₁), σ_zz± (Table 1, units of p).
PAPER_POROSITY = {
    (0.0, 0.0): PAPER["E_00"],
    (1.0, 0.0): PAPER["E_00"] + PAPER["E1_10"],
    (0.0, 1.0): PAPER["E_00"] + PAPER["E1_01"],
    (1.0, 1.0): PAPER["E_11"],
}
PAPER_SIGMA = {mu: PAPER_TABLE1[mu][1:] for mu in PAPER_POROSITY}
PAPER_INCREMENTS = {"E1_10": PAPER["E1_10"], "E1_01": PAPER["E1_01"], "E1_11": PAPER["E_11"] - PAPER["E_00"]}
FIELDS = ("porosity", "sigma_zz_plus", "sigma_zz_minus")


def _by_seed(rows: list[dict], point: tuple[float, float], field: str) -> dict[int, float]:
    return {r["seed"]: r[field] for r in rows if (r["mu_t"], r["mu_n"]) == point}


def summarise(stages: list[dict]) -> list[dict]:
    """One row per variant: per point mean ± SEM, the increments and the shift from the baseline."""
    variants, rows_of, cut = [], {}, {}
    for stage in stages:
        for v in stage["variants"]:
            if v["name"] in rows_of:
                raise ValueError(f"variant {v['name']!r} appears in two stages")
            variants.append((stage["stage"], v))
            # a scene cut at rest.max_time is not a result: only blocked ones are averaged
            rows_of[v["name"]] = [r for r in stage["scenes"] if r["variant"] == v["name"] and r["blocked"]]
            cut[v["name"]] = sum(r["variant"] == v["name"] and not r["blocked"] for r in stage["scenes"])
    base = rows_of.get("baseline", [])
    out = []
    for stage_name, v in variants:
        rows = rows_of[v["name"]]
        points = []
        for point in map(tuple, v["points"]):
            at = [r for r in rows if (r["mu_t"], r["mu_n"]) == point]
            entry = {"mu_t": point[0], "mu_n": point[1], "n_seeds": len(at)}
            for f in FIELDS:
                entry[f], entry[f + "_sem"] = mean_sem([r[f] for r in at])
            entry["all_blocked"] = cut[v["name"]] == 0
            entry["max_overlap"] = max((r.get("max_overlap", math.nan) for r in at), default=math.nan)
            entry["sim_time"] = float(np.median([r["sim_time"] for r in at]))
            points.append(entry)
        row = {"name": v["name"], "stage": stage_name, "what": v["what"], "overrides": v["overrides"]}
        row["points"] = points
        e00 = _by_seed(rows, (0.0, 0.0), "porosity")
        for key, point in (("E1_10", (1.0, 0.0)), ("E1_01", (0.0, 1.0)), ("E1_11", (1.0, 1.0))):
            e = _by_seed(rows, point, "porosity")
            row[key], row[key + "_sem"] = mean_sem([e[s] - e00[s] for s in e if s in e00])
        ends = [_by_seed(rows, p, "porosity") for p in ((1.0, 1.0), (1.0, 0.0), (0.0, 1.0))]
        seeds = [s for s in e00 if all(s in e for e in ends)]
        row["additivity_dE"], row["additivity_dE_sem"] = mean_sem(
            [ends[0][s] - ends[1][s] - ends[2][s] + e00[s] for s in seeds]
        )
        same_deposit = not any(o.startswith(("deposit.", "scene.")) for o in v["overrides"])
        for key, point in (("dE_00", (0.0, 0.0)), ("dE_11", (1.0, 1.0))):
            mine, ref = _by_seed(rows, point, "porosity"), _by_seed(base, point, "porosity")
            diffs = [mine[s] - ref[s] for s in mine if s in ref]
            if same_deposit:
                row[key], row[key + "_sem"] = mean_sem(diffs)
            else:  # another deposit: unpaired difference of the means
                a, sa = mean_sem(list(mine.values()))
                b, sb = mean_sem(list(ref.values()))
                row[key], row[key + "_sem"] = a - b, math.hypot(sa, sb)
        row["paired_with_baseline"] = same_deposit
        row["n_cut"] = cut[v["name"]]
        row["wall_s_stage"] = next(s["wall_s"] for s in stages if s["stage"] == stage_name)
        out.append(row)
    return out


def _fmt(x: float, sem: float, digits: int = 3) -> str:
    if not np.isfinite(x):
        return "—"
    return f"{x:.{digits}f} ± {sem:.{digits}f}" if np.isfinite(sem) else f"{x:.{digits}f}"


def table(rows: list[dict]) -> str:
    head = (
        "| variant | E(0,0) | ΔE(0,0) vs baseline | E₁(1,0) | E₁(0,1) | E(1,1) | E₁(1,1) | "
        "σ⁺(0,0) [p] | σ⁻(0,0) [p] | σ⁺(1,1) [p] | σ⁻(1,1) [p] | all blocked |\n" + "|---" * 12 + "|\n"
    )
    paper = [
        PAPER_POROSITY[(0.0, 0.0)],
        PAPER_INCREMENTS["E1_10"],
        PAPER_INCREMENTS["E1_01"],
        PAPER_POROSITY[(1.0, 1.0)],
        PAPER_INCREMENTS["E1_11"],
        *PAPER_SIGMA[(0.0, 0.0)],
        *PAPER_SIGMA[(1.0, 1.0)],
    ]
    cells = [f"{x:g}" for x in paper]
    lines = ["| **paper** | " + " | ".join([cells[0], "—", *cells[1:]]) + " | — |"]
    for r in rows:
        pts = {(p["mu_t"], p["mu_n"]): p for p in r["points"]}
        p00, p11 = pts.get((0.0, 0.0)), pts.get((1.0, 1.0))

        def at(p: dict | None, f: str, digits: int = 3) -> str:
            return "—" if p is None else _fmt(p[f], p[f + "_sem"], digits)

        cells = [
            r["name"],
            at(p00, "porosity"),
            _fmt(r["dE_00"], r["dE_00_sem"]) + ("" if r["paired_with_baseline"] else " (unpaired)"),
            _fmt(r["E1_10"], r["E1_10_sem"]),
            _fmt(r["E1_01"], r["E1_01_sem"]),
            at(p11, "porosity"),
            _fmt(r["E1_11"], r["E1_11_sem"]),
            at(p00, "sigma_zz_plus", 2),
            at(p00, "sigma_zz_minus", 2),
            at(p11, "sigma_zz_plus", 2),
            at(p11, "sigma_zz_minus", 2),
            "yes" if all(p["all_blocked"] for p in r["points"]) else f"NO ({r['n_cut']} cut)",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 5, figsize=(18, 0.32 * len(rows) + 1.8), sharey=True)
    y = np.arange(len(rows))[::-1]
    names = [r["name"] for r in rows]

    panels = [
        ("E(0,0)", [_point(r, (0.0, 0.0)) for r in rows], PAPER_POROSITY[(0.0, 0.0)]),
        ("E(1,1)", [_point(r, (1.0, 1.0)) for r in rows], PAPER_POROSITY[(1.0, 1.0)]),
        ("E₁(1,0) = E(1,0) − E(0,0)", [(r["E1_10"], r["E1_10_sem"]) for r in rows], 0.18),
        ("E₁(0,1) = E(0,1) − E(0,0)", [(r["E1_01"], r["E1_01_sem"]) for r in rows], 0.08),
        ("σ⁺_zz(0,0) [p]", [_point(r, (0.0, 0.0), "sigma_zz_plus") for r in rows], 2.2),
    ]
    for ax, (title, values, paper) in zip(axes, panels, strict=True):
        m = np.array([v[0] for v in values])
        s = np.nan_to_num(np.array([v[1] for v in values]))
        ax.errorbar(m, y, xerr=s, fmt="o", color="k", ms=4, capsize=2)
        ax.axvline(paper, color="tab:red", lw=1.5, label="paper")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    for ax, mu in ((axes[0], (0.0, 0.0)), (axes[1], (1.0, 1.0))):
        ax.axvspan(
            PAPER_POROSITY[mu] - 0.03,
            PAPER_POROSITY[mu] + 0.03,
            color="tab:red",
            alpha=0.1,
            label="paper ± 0.03",
        )
    axes[0].legend(fontsize=8, loc="lower right")
    axes[0].set_yticks(y, names, fontsize=8)
    fig.suptitle("Model variants on the paper's scene (N = 1015, 4 seeds, mean ± SEM)", fontsize=11)
    save_figure(fig, path, dpi=120)


def _point(r: dict, mu: tuple[float, float], f: str = "porosity") -> tuple[float, float]:
    for p in r["points"]:
        if (p["mu_t"], p["mu_n"]) == mu:
            return p[f], p[f + "_sem"]
    return math.nan, math.nan


def _d_coh(r: dict) -> float:
    for o in r["overrides"]:
        if o.startswith("law.d_coh="):
            return float(o.split("=")[1])
    return 0.05


def _dt(r: dict) -> float:
    for o in r["overrides"]:
        if o.startswith("solver.dt="):
            return float(o.split("=")[1])
    return 0.2


def _law(r: dict) -> str | None:
    """ "range"/"bond" for a variant that changes only the cohesion law, range and dt."""
    keys = {o.split("=")[0] for o in r["overrides"]} - {
        "law.d_coh",
        "solver.dt",
        "solver.margin",
        "law.cohesion",
    }
    if keys:
        return None
    return "bond" if 'law.cohesion="bond"' in r["overrides"] else "range"


def _errorbar(ax: object, x: np.ndarray, values: np.ndarray, fmt: str, colour: str, label: str) -> None:
    """Means ``values[:, 0]`` ± SEM ``values[:, 1]`` against ``x``."""
    ax.errorbar(x, values[:, 0], yerr=values[:, 1], fmt=fmt, color=colour, ms=4, capsize=2, label=label)


def _margin_changed(r: dict) -> bool:
    return any(o.startswith("solver.margin=") for o in r["overrides"])


def cohesion_figure(rows: list[dict], path: Path) -> None:
    """E at the four points and σ±(0,0) against d_coh (dt = 0.2), range and bond law;
    E(0,0) and E(1,1) against dt at the small d."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    colours = {(0.0, 0.0): "k", (1.0, 0.0): "tab:blue", (0.0, 1.0): "tab:green", (1.0, 1.0): "tab:purple"}
    for law, style in (("range", "-o"), ("bond", "--s")):
        mine = sorted(
            (r for r in rows if _law(r) == law and _dt(r) == 0.2 and not _margin_changed(r)), key=_d_coh
        )
        if not mine:
            continue
        d = np.array([_d_coh(r) for r in mine])
        for mu, colour in colours.items():
            e = np.array([_point(r, mu) for r in mine])
            _errorbar(axes[0], d, e, style, colour, f"{law} ({mu[0]:g},{mu[1]:g})")
        for f, colour in (("sigma_zz_plus", "tab:red"), ("sigma_zz_minus", "tab:orange")):
            sg = np.array([_point(r, (0.0, 0.0), f) for r in mine])
            _errorbar(axes[1], d, sg, style, colour, f"{law} σ{'⁺' if f.endswith('plus') else '⁻'}(0,0)")
        for d_value, colour in ((1e-3, "tab:blue"), (1e-4, "tab:red")):
            at = sorted((r for r in rows if _law(r) == law and _d_coh(r) == d_value), key=_dt)
            if len(at) < 2:
                continue
            dts = np.array([_dt(r) for r in at])
            for mu, marker in (((0.0, 0.0), "o"), ((1.0, 1.0), "^")):
                e = np.array([_point(r, mu) for r in at])
                ok = np.isfinite(e[:, 0])
                axes[2].errorbar(
                    dts[ok],
                    e[ok, 0],
                    yerr=e[ok, 1],
                    fmt=style[:-1] + marker,
                    color=colour,
                    ms=4,
                    capsize=2,
                    label=f"{law} d={d_value:g} ({mu[0]:g},{mu[1]:g})",
                )
    for mu, value in PAPER_POROSITY.items():
        axes[0].axhline(value, color=colours[mu], lw=0.8, alpha=0.5)
    axes[1].axhline(2.2, color="tab:red", lw=0.8, alpha=0.5)
    axes[1].axhline(-1.2, color="tab:orange", lw=0.8, alpha=0.5)
    axes[0].set(
        xscale="log",
        xlabel="d_coh [R] (dt = 0.2 τ)",
        ylabel="porosity E",
        title="E against the cohesion range (thin lines: paper)",
    )
    axes[1].set(xscale="log", xlabel="d_coh [R]", ylabel="σ_zz± at (0,0) [p]", title="stress split at (0,0)")
    axes[2].set(xscale="log", xlabel="dt [τ]", ylabel="porosity E", title="time step at small d")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6.5)
    save_figure(fig, path, dpi=120)


def main(out: Path) -> None:
    stages = [json.loads(p.read_text()) for p in sorted((out / "stages").glob("*.json"))]
    order = [
        "range",
        "range_fine",
        "bond",
        "dt_range",
        "dt_bond",
        "compressive",
        "load",
        "protocol",
        "soft_K10",
        "soft_K5",
        "combined",
    ]
    stages.sort(key=lambda s: order.index(s["stage"]) if s["stage"] in order else len(order))
    rows = summarise(stages)
    # the range law's d values in order, though they ran in two stages
    ranged = sorted((r for r in rows if r["stage"] in ("range", "range_fine")), key=lambda r: -_d_coh(r))
    rest = [r for r in rows if r["stage"] not in ("range", "range_fine")]
    rows = ranged + rest
    summary = {
        "scene": "configs/paper.toml (N = 1015, 25R x 25R), solver K = 20 Nesterov, dt = 0.2, float64",
        "seeds": stages[0]["seeds"] if stages else [],
        "machine": stages[0]["machine"] if stages else "",
        "paper": {
            "porosity": {f"{k[0]:g},{k[1]:g}": v for k, v in PAPER_POROSITY.items()},
            "sigma_zz_plus_minus": {f"{k[0]:g},{k[1]:g}": v for k, v in PAPER_SIGMA.items()},
            **PAPER_INCREMENTS,
        },
        "stages_wall_s": {s["stage"]: s["wall_s"] for s in stages},
        "variants": rows,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    (out / "table.md").write_text(table(rows))
    if rows:
        figure(rows, out / "variants.png")
        cohesion_figure(rows, out / "cohesion.png")
    print(table(rows))
