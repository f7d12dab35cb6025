"""Point by point: a Fig. 5 sweep against an earlier one (issue 32, item 4).

    python experiments/fig5_compare.py --before OLD_PART.h5 ... --after NEW_PART.h5 ...
        [--out experiments/results/fig5/comparison]

For every grid point: the mean porosity and σ⁺_zz/p of each sweep (± SEM over its
seeds), their difference and the difference in units of its standard error
(√(SEM₁² + SEM₂²): the two sweeps ran on the same deposits but are not paired scene by
scene — other dt, other stop), and the seeds blocked.  Then the headline numbers of both
summaries side by side.  Host-side only.  Writes ``OUT.json`` and ``OUT.md``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from cdjax import report

ROOT = Path(__file__).resolve().parents[1]
HEADLINES = (
    "E_00",
    "E_11",
    "E1_10",
    "E1_01",
    "ratio_rolling_torsion",
    "additivity_max_abs_dE",
    "additivity_mean_dE",
)


def compare(before: report.SweepData, after: report.SweepData) -> list[dict]:
    old = {(r["mu_t"], r["mu_n"]): r for r in report.points(before)}
    rows = []
    for new in report.points(after):
        key = (new["mu_t"], new["mu_n"])
        if key not in old:
            continue
        row: dict[str, object] = {"mu_t": key[0], "mu_n": key[1]}
        for field in ("porosity", "sigma_zz_plus"):
            a, b = old[key], new
            diff = b[field] - a[field]
            err = math.hypot(a[f"{field}_sem"], b[f"{field}_sem"])
            row[field] = {
                "before": a[field],
                "before_sem": a[f"{field}_sem"],
                "after": b[field],
                "after_sem": b[f"{field}_sem"],
                "difference": diff,
                "in_errors": diff / err if err > 0 else float("nan"),
            }
        row["blocked_before"], row["blocked_after"] = old[key]["n_blocked"], new["n_blocked"]
        rows.append(row)
    return rows


def markdown(rows: list[dict], heads: dict, meta: dict) -> str:
    lines = [
        "# Fig. 5 regenerated: point by point against the sweep committed before",
        "",
        f"before: {meta['before']}  ",
        f"after: {meta['after']}",
        "",
        "Mean ± SEM over the seeds; Δ = after − before, and Δ in units of √(SEM₁² + SEM₂²).",
        "",
        "| μ_t | μ_n | E before | E after | ΔE | ΔE/err | σ⁺/p before | σ⁺/p after | Δσ⁺/err | blocked |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        e, s = r["porosity"], r["sigma_zz_plus"]
        lines.append(
            f"| {r['mu_t']:g} | {r['mu_n']:g} | {e['before']:.4f} ± {e['before_sem']:.4f} | "
            f"{e['after']:.4f} ± {e['after_sem']:.4f} | {e['difference']:+.4f} | {e['in_errors']:+.1f} | "
            f"{s['before']:.2f} ± {s['before_sem']:.2f} | {s['after']:.2f} ± {s['after_sem']:.2f} | "
            f"{s['in_errors']:+.1f} | {r['blocked_before']} → {r['blocked_after']} |"
        )
    lines += ["", "| headline | before | after |", "|---|---|---|"]
    for k, (a, b) in heads.items():
        lines.append(f"| {k} | {a[0]:.4f} ± {a[1]:.4f} | {b[0]:.4f} ± {b[1]:.4f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--before", nargs="+", required=True)
    parser.add_argument("--after", nargs="+", required=True)
    parser.add_argument("--before-label", help="what the before files are (default: their names and folder)")
    parser.add_argument("--after-label", help="what the after files are")
    parser.add_argument("--out", default=str(ROOT / "experiments" / "results" / "fig5" / "comparison"))
    args = parser.parse_args(argv)
    before, after = report.load(*args.before), report.load(*args.after)
    rows = compare(before, after)
    sb, sa = report.summary(before), report.summary(after)
    heads = {k: ((sb[k], sb[f"{k}_sem"]), (sa[k], sa[f"{k}_sem"])) for k in HEADLINES}
    e = [abs(r["porosity"]["in_errors"]) for r in rows if math.isfinite(r["porosity"]["in_errors"])]

    def named(paths: list[str], data: report.SweepData) -> str:
        folders = sorted({str(Path(p).resolve().parent) for p in paths})
        return f"{', '.join(Path(p).name for p in paths)} in {', '.join(folders)} ({data.n_seeds} seeds)"

    meta = {
        "before": args.before_label or named(args.before, before),
        "after": args.after_label or named(args.after, after),
        "points": len(rows),
        "porosity_abs_in_errors_max": max(e),
        "porosity_points_beyond_2_errors": int(sum(x > 2 for x in e)),
        "porosity_mean_difference": sum(r["porosity"]["difference"] for r in rows) / len(rows),
    }
    out = Path(args.out)
    out.with_suffix(".json").write_text(
        json.dumps(report.json_safe({"meta": meta, "points": rows, "headlines": heads}), indent=1) + "\n"
    )
    text = markdown(rows, heads, meta)
    out.with_suffix(".md").write_text(text)
    print(text)
    print(json.dumps(meta, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
