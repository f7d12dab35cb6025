"""The Markdown tables of a sweep report (``table1.md``, ``additivity.md``,
``points.md``, ``interactions.md``): :mod:`cdjax.report.analysis`'s numbers as text,
mean ± SEM over the seeds.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from cdjax.report.analysis import TORQUES, additivity, interactions, points, table1

if TYPE_CHECKING:  # annotations only: the tables need no file reader
    from cdjax.io import SweepData


def _pm(mean: float | None, sem: float | None, digits: int = 3) -> str:
    if mean is None:
        return "—"
    if sem is None or not math.isfinite(sem):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {sem:.{digits}f}"


def table1_markdown(data: SweepData) -> str:
    n = data.n_seeds
    lines = [
        f"# Table 1: stresses in the blocked state, units of p (ours: mean ± SEM over {n} seeds)",
        "",
        "| μ_t | μ_n | σ_zz | σ⁺_zz | σ⁻_zz | paper σ_zz | paper σ⁺_zz | paper σ⁻_zz | E (ours) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table1(data):
        p = r["paper"]
        lines.append(
            f"| {r['mu_t']} | {r['mu_n']} | {_pm(r['sigma_zz'], r['sigma_zz_sem'], 2)} | "
            f"{_pm(r['sigma_zz_plus'], r['sigma_zz_plus_sem'], 2)} | "
            f"{_pm(r['sigma_zz_minus'], r['sigma_zz_minus_sem'], 2)} | {p['sigma_zz']} | "
            f"{p['sigma_zz_plus']} | {p['sigma_zz_minus']} | {_pm(r['porosity'], r['porosity_sem'])} |"
        )
    return "\n".join(lines) + "\n"


def additivity_markdown(data: SweepData) -> str:
    rows = additivity(data)
    n = data.n_seeds
    others = [k for k in data.parameters if k not in TORQUES]
    lines = [
        "# Additivity, Eq. (7): E₁(μ_t, μ_n) against E₁(μ_t, 0) + E₁(0, μ_n)",
        "",
        "Porosity fractions; ΔE = E₁(μ_t, μ_n) − [E₁(μ_t, 0) + E₁(0, μ_n)], seed by seed, "
        f"mean ± SEM over {n} seeds.",
        "",
        "| " + "".join(f"{k} | " for k in others) + "μ_t | μ_n | E₁(μ_t, μ_n) | E₁(μ_t,0) + E₁(0,μ_n) | ΔE |",
        "|" + "---|" * (len(others) + 5),
    ]
    for r in rows:
        lines.append(
            "| " + "".join(f"{r[k]:g} | " for k in others) + f"{r['mu_t']} | {r['mu_n']} | {r['E1']:.4f} | "
            f"{r['E1_sum']:.4f} | {_pm(r['dE'], r['dE_sem'], 4)} |"
        )
    if rows:
        d = np.array([r["dE"] for r in rows])
        lines += [
            "",
            f"{len(d)} points: mean ΔE = {np.mean(d):+.4f}, max |ΔE| = {np.max(np.abs(d)):.4f}, "
            f"{int(np.sum(d > 0))} positive / {int(np.sum(d < 0))} negative; "
            f"quantiles (10, 50, 90%) = {', '.join(f'{q:+.4f}' for q in np.quantile(d, [0.1, 0.5, 0.9]))}.",
            "The paper: |ΔE| < about 3% (0.03) without systematic sign.",
        ]
    return "\n".join(lines) + "\n"


def points_markdown(data: SweepData) -> str:
    """Every grid point's porosity and stresses (units of its p), mean ± SEM."""
    names = data.parameters
    lines = [
        f"# Porosity and stresses at every grid point (mean ± SEM over {data.n_seeds} seeds; "
        "σ in units of the point's p)",
        "",
        "| " + " | ".join(names) + " | E | σ⁺_zz | σ⁻_zz | σ_zz | blocked | t [τ] |",
        "|" + "---|" * (len(names) + 6),
    ]
    for r in points(data):
        cells = [f"{r[k]:g}" for k in names] + [_pm(r["porosity"], r["porosity_sem"])]
        cells += [_pm(r[k], r[f"{k}_sem"], 2) for k in ("sigma_zz_plus", "sigma_zz_minus", "sigma_zz")]
        cells += [f"{r['n_blocked']}/{data.n_seeds}", f"{r.get('sim_time', math.nan):.0f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def interactions_markdown(data: SweepData) -> str:
    """:func:`interactions` as tables, one per pair of axes."""
    lines = [
        "# Interactions between grid axes (Eq. 7's additivity with the axes as modes)",
        "",
        "Per seed E₁_A = E(a, b₀) − E(a₀, b₀), E₁_B = E(a₀, b) − E(a₀, b₀), "
        "ΔE = E(a, b) − E(a, b₀) − E(a₀, b) + E(a₀, b₀); mean ± SEM over "
        f"{data.n_seeds} seeds.  ΔE = 0: the two add independently.",
    ]
    for pair in interactions(data):
        names = data.parameters
        ref = ", ".join(f"{k} = {v:g}" for k, v in pair["reference"].items())
        lines += [
            "",
            f"## A = {pair['a']}, B = {pair['b']} (references {ref})",
            "",
            "| " + " | ".join(names) + " | E₁_A | E₁_B | E₁_AB | ΔE |",
            "|" + "---|" * (len(names) + 4),
        ]
        for r in pair["rows"]:
            lines.append(
                "| "
                + " | ".join(f"{r[k]:g}" for k in names)
                + "".join(f" | {_pm(r[k], r[k + '_sem'], 4)}" for k in ("E1_a", "E1_b", "E1_ab", "dE"))
                + " |"
            )
    return "\n".join(lines) + "\n"
