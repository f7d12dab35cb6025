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

#: Fig. 5 / Table 1 of the paper (E and σ_zz± in units of p).
PAPER_POROSITY = {(0.0, 0.0): 0.54, (1.0, 0.0): 0.72, (0.0, 1.0): 0.62, (1.0, 1.0): 0.82}
PAPER_SIGMA = {
    (0.0, 0.0): (2.2, -1.2),
    (1.0, 0.0): (1.4, -0.4),
    (0.0, 1.0): (1.9, -0.9),
    (1.0, 1.0): (1.1, -0.1),
}
PAPER_INCREMENTS = {"E1_10": 0.18, "E1_01": 0.08, "E1_11": 0.28}
FIELDS = ("porosity", "sigma_zz_plus", "sigma_zz_minus")


def mean_sem(values: list[float] | np.ndarray) -> tuple[float, float]:
    v = np.asarray(values, float)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else math.nan


def _by_seed(rows: list[dict], point: tuple[float, float], field: str) -> dict[int, float]:
    return {r["seed"]: r[field] for r in rows if (r["mu_t"], r["mu_n"]) == point}


def summarise(stages: list[dict]) -> list[dict]:
    """One row per variant: per point mean ± SEM, the increments and the shift from the baseline."""
    variants, rows_of = [], {}
    for stage in stages:
        for v in stage["variants"]:
            variants.append((stage["stage"], v))
            rows_of[v["name"]] = [r for r in stage["scenes"] if r["variant"] == v["name"]]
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
            entry["all_blocked"] = all(r["blocked"] for r in at)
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
        same_deposit = not any(o.startswith("deposit.") for o in v["overrides"])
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
        "σ⁺(0,0) [p] | σ⁻(0,0) [p] | σ⁺(1,1) [p] | σ⁻(1,1) [p] | all blocked |\n"
        + "|---" * 12
        + "|\n"
    )
    lines = [
        "| **paper** | 0.54 | — | 0.18 | 0.08 | 0.82 | 0.28 | 2.2 | −1.2 | 1.1 | −0.1 | — |",
    ]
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
            "yes" if all(p["all_blocked"] for p in r["points"]) else "NO",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(15, 0.32 * len(rows) + 1.8), sharey=True)
    y = np.arange(len(rows))[::-1]
    names = [r["name"] for r in rows]

    def point(r: dict, mu: tuple[float, float], f: str) -> tuple[float, float]:
        for p in r["points"]:
            if (p["mu_t"], p["mu_n"]) == mu:
                return p[f], p[f + "_sem"]
        return math.nan, math.nan

    panels = [
        ("E(0,0)", [point(r, (0.0, 0.0), "porosity") for r in rows], 0.54),
        ("E₁(1,0) = E(1,0) − E(0,0)", [(r["E1_10"], r["E1_10_sem"]) for r in rows], 0.18),
        ("E₁(0,1) = E(0,1) − E(0,0)", [(r["E1_01"], r["E1_01_sem"]) for r in rows], 0.08),
        ("σ⁺_zz(0,0) [p]", [point(r, (0.0, 0.0), "sigma_zz_plus") for r in rows], 2.2),
    ]
    for ax, (title, values, paper) in zip(axes, panels, strict=True):
        m = np.array([v[0] for v in values])
        s = np.nan_to_num(np.array([v[1] for v in values]))
        ax.errorbar(m, y, xerr=s, fmt="o", color="k", ms=4, capsize=2)
        ax.axvline(paper, color="tab:red", lw=1.5, label="paper")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].axvspan(0.51, 0.57, color="tab:red", alpha=0.1, label="paper ± 0.03")
    axes[0].legend(fontsize=8, loc="lower right")
    axes[0].set_yticks(y, names, fontsize=8)
    fig.suptitle("Model variants on the paper's scene (N = 1015, 4 seeds, mean ± SEM)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(out: Path) -> None:
    stages = [json.loads(p.read_text()) for p in sorted((out / "stages").glob("*.json"))]
    order = ["range", "bond", "dt_range", "dt_bond", "compressive", "load", "protocol", "soft_K10", "soft_K5"]
    stages.sort(key=lambda s: order.index(s["stage"]) if s["stage"] in order else len(order))
    rows = summarise(stages)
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
    print(table(rows))
