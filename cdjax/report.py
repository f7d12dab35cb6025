"""Report of a sweep file: every grid point, the paper's Fig. 5 and Table 1, additivity
(Eq. 7), interactions between grid axes, summary.json (:func:`report`).

Host-side analysis and plotting only (matplotlib, imported lazily); no physics.  Means
are over the deposit seeds; every ``_sem`` is the standard error of the mean over seeds
(sample standard deviation / √n, NaN for one seed).  Differences between grid points
(E₁ = E − E(0,0), the additivity defect ΔE) are taken seed by seed first: every grid
point uses the same deposits, so the pairing removes most of the deposit noise.
"""

from __future__ import annotations

import itertools
import json
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cdjax import io
from cdjax.io import SweepData
from cdjax.statistics import mean_sem

#: The paper's Table 1: (μ_t, μ_n) → (σ_zz, σ⁺_zz, σ⁻_zz) in units of p.
PAPER_TABLE1: dict[tuple[float, float], tuple[float, float, float]] = {
    (0.0, 0.0): (1.0, 2.2, -1.2),
    (0.1, 0.1): (1.0, 1.4, -0.4),
    (0.3, 0.3): (1.0, 1.1, -0.1),
    (1.0, 1.0): (1.0, 1.1, -0.1),
    (0.0, 0.3): (1.0, 2.2, -1.2),
    (0.0, 1.0): (1.0, 1.9, -0.9),
    (0.3, 0.0): (1.0, 1.2, -0.2),
    (1.0, 0.0): (1.0, 1.4, -0.4),
}

#: The paper's headline numbers (fractions), for the figure and the comparison.
PAPER = {"E_00": 0.54, "E_11": 0.82, "E1_10": 0.18, "E1_01": 0.08, "ratio_rolling_torsion": 2.0}


#: The contact-torque parameters: Eq. (7)'s additivity is over these two.
TORQUES = ("mu_t", "mu_n")


def load(*paths: str | Path) -> SweepData:
    """The seeds of a sweep that are held at every grid point, of one sweep file or of
    several part files of one sweep (:func:`cdjax.io.read_sweep`, its errors naming
    `cdjax report`)."""
    return io.read_sweep(*paths, reader="`cdjax report`")


def _diff(data: SweepData, a: tuple[float, float], b: tuple[float, float]) -> np.ndarray | None:
    """Per-seed E(μ_t, μ_n = a) − E(b), where the grid determines both points."""
    ea = data.at("porosity", mu_t=a[0], mu_n=a[1])
    eb = data.at("porosity", mu_t=b[0], mu_n=b[1])
    return None if ea is None or eb is None else ea - eb


def additivity(data: SweepData) -> list[dict[str, float]]:
    """ΔE = E₁(μ_t, μ_n) − [E₁(μ_t, 0) + E₁(0, μ_n)] (Eq. 7) at every grid point with
    μ_t, μ_n > 0 whose three partners (μ_t, 0), (0, μ_n), (0, 0) the grid holds at the
    same values of the other gridded parameters (each row names them).

    Per seed, ΔE = E(t,n) − E(t,0) − E(0,n) + E(0,0); the rows hold means and SEMs.
    """
    if not set(TORQUES) <= set(data.parameters):
        return []
    rows = []
    for _, vals in data.grid():
        t, n = vals["mu_t"], vals["mu_n"]
        if t == 0 or n == 0:
            continue
        others = {k: v for k, v in vals.items() if k not in TORQUES}
        corners = ((t, n), (t, 0.0), (0.0, n), (0.0, 0.0))
        e = {k: data.at("porosity", mu_t=k[0], mu_n=k[1], **others) for k in corners}
        if any(v is None for v in e.values()):
            continue
        e1 = e[(t, n)] - e[(0.0, 0.0)]
        parts = (e[(t, 0.0)] - e[(0.0, 0.0)]) + (e[(0.0, n)] - e[(0.0, 0.0)])
        d_mean, d_sem = mean_sem(e1 - parts)
        rows.append(
            {
                **others,
                "mu_t": t,
                "mu_n": n,
                "E1": mean_sem(e1)[0],
                "E1_sum": mean_sem(parts)[0],
                "dE": d_mean,
                "dE_sem": d_sem,
            }
        )
    return rows


def interactions(data: SweepData) -> list[dict[str, Any]]:
    """The interaction of every pair of grid axes: Eq. (7)'s additivity test with the
    two axes as the two modes and each axis's first point as its reference.

    For axes A, B and every point (a, b) with a, b past the references a₀, b₀ (at every
    value of the other axes), per seed: E₁_A = E(a, b₀) − E(a₀, b₀) (what A adds alone),
    E₁_B = E(a₀, b) − E(a₀, b₀), E₁_AB = E(a, b) − E(a₀, b₀) and ΔE = E₁_AB − E₁_A − E₁_B;
    means and SEMs over the seeds.  ΔE = 0 within its SEM: A and B add independently.
    The pair (μ_t, μ_n) on two axes is :func:`additivity`'s and left out here.
    """
    e = data.fields["porosity"]
    out = []
    for ia, ib in itertools.combinations(range(len(data.axes)), 2):
        if set(data.axes[ia]) | set(data.axes[ib]) == set(TORQUES):
            continue
        rows = []
        for idx, vals in data.grid():
            if idx[ia] == 0 or idx[ib] == 0:
                continue

            def corner(i: int, j: int, idx: tuple[int, ...] = idx, ia: int = ia, ib: int = ib) -> np.ndarray:
                k = list(idx)
                k[ia], k[ib] = i, j
                return e[tuple(k)]

            base = corner(0, 0)
            e1_a, e1_b = corner(idx[ia], 0) - base, corner(0, idx[ib]) - base
            e1_ab = corner(idx[ia], idx[ib]) - base
            row: dict[str, Any] = dict(vals)
            for key, v in (("E1_a", e1_a), ("E1_b", e1_b), ("E1_ab", e1_ab), ("dE", e1_ab - e1_a - e1_b)):
                _with_sem(row, key, v)
            rows.append(row)
        reference = {n: float(data.values[n][0]) for n in (*data.axes[ia], *data.axes[ib])}
        out.append(
            {"a": ",".join(data.axes[ia]), "b": ",".join(data.axes[ib]), "reference": reference, "rows": rows}
        )
    return out


def points(data: SweepData) -> list[dict[str, Any]]:
    """Every grid point: its parameter values, porosity and stresses (mean, SEM over the
    seeds; stresses in units of the point's p), mean sim_time [τ] and the seeds blocked."""
    rows = []
    for idx, vals in data.grid():
        row: dict[str, Any] = dict(vals)
        for name in ("porosity", "sigma_zz", "sigma_zz_plus", "sigma_zz_minus", "coordination"):
            if name in data.fields:
                _with_sem(row, name, data.fields[name][idx])
        if "sim_time" in data.fields:
            row["sim_time"] = float(np.mean(data.fields["sim_time"][idx]))
        row["n_blocked"] = int(np.sum(data.fields["blocked"][idx]))
        rows.append(row)
    return rows


def _with_sem(out: dict[str, Any], key: str, values: np.ndarray | None) -> None:
    out[key], out[f"{key}_sem"] = mean_sem(values)


def summary(data: SweepData) -> dict[str, Any]:
    """The grid, every point, the additivity and interaction tables and the Fig. 5
    headline numbers (keys as in the sweep issue; fractions; None where the grid does
    not determine the point, e.g. E(0, 0) on a grid that also varies μ)."""
    out: dict[str, Any] = {}
    _with_sem(out, "E_00", data.at("porosity", mu_t=0.0, mu_n=0.0))
    _with_sem(out, "E_11", data.at("porosity", mu_t=1.0, mu_n=1.0))
    e1_10, e1_01 = _diff(data, (1.0, 0.0), (0.0, 0.0)), _diff(data, (0.0, 1.0), (0.0, 0.0))
    _with_sem(out, "E1_10", e1_10)
    _with_sem(out, "E1_01", e1_01)
    if e1_10 is not None and e1_01 is not None:
        a, sa = mean_sem(e1_10)
        b, sb = mean_sem(e1_01)
        assert a is not None and b is not None and sa is not None and sb is not None
        out["ratio_rolling_torsion"] = a / b if b else None
        out["ratio_rolling_torsion_sem"] = abs(a / b) * math.hypot(sa / a, sb / b) if a and b else None
    else:
        out["ratio_rolling_torsion"] = out["ratio_rolling_torsion_sem"] = None
    _with_sem(out, "saturation_rolling", _diff(data, (1.0, 0.0), (0.5, 0.0)))
    _with_sem(out, "saturation_torsion", _diff(data, (0.0, 1.0), (0.0, 0.5)))
    rows = additivity(data)
    if rows:
        d = np.array([r["dE"] for r in rows])
        k = int(np.argmax(np.abs(d)))
        out["additivity_max_abs_dE"] = float(abs(d[k]))
        out["additivity_max_abs_dE_sem"] = rows[k]["dE_sem"]
        out["additivity_mean_dE"] = float(np.mean(d))
        out["additivity_mean_dE_sem"] = float(np.std(d, ddof=1) / math.sqrt(len(d))) if len(d) > 1 else None
    else:
        for key in ("additivity_max_abs_dE", "additivity_mean_dE"):
            out[key] = out[f"{key}_sem"] = None
    out["table1"] = table1(data)
    out["axes"] = [",".join(a) for a in data.axes]
    out["grid"] = {n: data.values[n].tolist() for n in data.parameters}
    out["points"] = points(data)
    out["additivity"] = rows
    out["interactions"] = interactions(data)
    shape = data.fields["porosity"].shape
    out["n_seeds"] = data.n_seeds
    out["n_particles"] = _n_particles(data)
    out["all_blocked"] = bool(np.all(data.fields["blocked"]))
    out["n_blocked"] = int(np.sum(data.fields["blocked"]))
    out["n_scenes"] = int(np.prod(shape))
    out["wall_time_s"] = float(data.attrs.get("wall_time_s", float("nan")))
    out["device"] = str(data.attrs.get("device", ""))
    out["dtype"] = str(data.attrs.get("dtype", ""))
    out["paper"] = PAPER
    return json_safe(out)


def _n_particles(data: SweepData) -> int:

    return int(tomllib.loads(str(data.attrs["config"]))["scene"]["n_particles"])


def json_safe(x: Any) -> Any:
    """NaN → None, recursively (JSON has no NaN)."""
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list):
        return [json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def table1(data: SweepData) -> list[dict[str, Any]]:
    """Table 1's rows that the grid holds: ours (mean, SEM) beside the paper's."""
    rows = []
    for (t, n), paper in PAPER_TABLE1.items():
        if data.index(mu_t=t, mu_n=n) is None:
            continue
        row: dict[str, Any] = {"mu_t": t, "mu_n": n}
        for name in ("sigma_zz", "sigma_zz_plus", "sigma_zz_minus", "porosity"):
            _with_sem(row, name, data.at(name, mu_t=t, mu_n=n))
        row["paper"] = dict(zip(("sigma_zz", "sigma_zz_plus", "sigma_zz_minus"), paper, strict=True))
        rows.append(row)
    return rows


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


def figure(data: SweepData, path: Path) -> None:
    """fig5.png: the porosity map over (μ_t, μ_n) and the curves E(μ̃, 0), E(0, μ̃)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = data.fields["porosity"]
    mean = e.mean(axis=2)
    n_seeds = data.n_seeds
    sem = e.std(axis=2, ddof=1) / math.sqrt(n_seeds) if n_seeds > 1 else np.zeros_like(mean)
    mu_t, mu_n = data.values["mu_t"], data.values["mu_n"]
    fig, (ax_map, ax_cut) = plt.subplots(1, 2, figsize=(11, 4.6))
    im = ax_map.imshow(mean.T, origin="lower", cmap="viridis", aspect="auto")
    for i in range(mean.shape[0]):
        for j in range(mean.shape[1]):
            ax_map.text(i, j, f"{mean[i, j]:.3f}", ha="center", va="center", fontsize=7, color="w")
            if not np.all(data.fields["blocked"][i, j]):
                ax_map.plot(i, j, "rx", ms=14)
    ax_map.set_xticks(range(len(mu_t)), [f"{v:g}" for v in mu_t])
    ax_map.set_yticks(range(len(mu_n)), [f"{v:g}" for v in mu_n])
    ax_map.set_xlabel("rolling friction μ_t")
    ax_map.set_ylabel("torsion friction μ_n")
    ax_map.set_title(f"porosity E (mean of {n_seeds} seeds; x: not all blocked)", fontsize=10)
    fig.colorbar(im, ax=ax_map, label="E")
    j_zero = np.flatnonzero(np.isclose(mu_n, 0.0))
    i_zero = np.flatnonzero(np.isclose(mu_t, 0.0))
    if len(j_zero):
        ax_cut.errorbar(
            mu_t,
            mean[:, j_zero[0]],
            yerr=sem[:, j_zero[0]],
            fmt="o-",
            capsize=3,
            label="E(μ_t, 0): rolling only",
        )
    if len(i_zero):
        ax_cut.errorbar(
            mu_n,
            mean[i_zero[0], :],
            yerr=sem[i_zero[0], :],
            fmt="s-",
            capsize=3,
            label="E(0, μ_n): torsion only",
        )
    ax_cut.plot(
        [0, 1, 1],
        [PAPER["E_00"], PAPER["E_00"] + PAPER["E1_10"], PAPER["E_00"] + PAPER["E1_01"]],
        "k*",
        ms=10,
        label="paper: E(0,0), E(1,0), E(0,1)",
    )
    ax_cut.set_xlabel("μ̃")
    ax_cut.set_ylabel("porosity E")
    ax_cut.set_title(f"N = {_n_particles(data)}, error bars: SEM over seeds", fontsize=10)
    ax_cut.legend(fontsize=8)
    ax_cut.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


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


def _x_axis(data: SweepData) -> int:
    """The axis a grid figure puts on x: the first one that is not the torque pairs."""
    for k, axis in enumerate(data.axes):
        if not set(axis) <= set(TORQUES):
            return k
    return 0


def grid_figure(data: SweepData, path: Path) -> None:
    """grid.png: porosity (mean ± SEM) against one axis (:func:`_x_axis`, log scale when
    it spans more than a decade), one line per point of the other axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = data.fields["porosity"]
    mean = e.mean(axis=-1)
    sem = e.std(axis=-1, ddof=1) / math.sqrt(data.n_seeds) if data.n_seeds > 1 else np.zeros_like(mean)
    kx = _x_axis(data)
    names = data.axes[kx]
    zipped = len(names) > 1  # the axis's points in order, labelled by their values
    x = np.arange(len(data.values[names[0]])) if zipped else data.values[names[0]]
    fig, ax = plt.subplots(figsize=(7, 4.6))
    others = [k for k in range(len(data.axes)) if k != kx]
    for rest in np.ndindex(*(mean.shape[k] for k in others)):
        idx: list[Any] = [slice(None)] * len(data.axes)
        label = []
        for k, i in zip(others, rest, strict=True):
            idx[k] = i
            label.append(", ".join(f"{n} {data.values[n][i]:g}" for n in data.axes[k]))
        ax.errorbar(
            x, mean[tuple(idx)], yerr=sem[tuple(idx)], fmt="o-", ms=4, capsize=2, label="; ".join(label)
        )
    if zipped:
        labels = [", ".join(f"{data.values[n][i]:g}" for n in names) for i in range(len(x))]
        ax.set_xticks(x, labels, fontsize=8)
    elif np.all(x > 0) and x.max() / x.min() > 10:
        ax.set_xscale("log")
    ax.set_xlabel(f"({', '.join(names)})" if zipped else names[0])
    ax.set_ylabel("porosity E")
    ax.set_title(f"N = {_n_particles(data)}; error bars: SEM over {data.n_seeds} seeds", fontsize=10)
    ax.grid(alpha=0.3)
    if others:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def report(paths: str | Path | Sequence[str | Path], out_dir: str | Path) -> list[Path]:
    """Write the report of a sweep file, or of several part files of one sweep (see
    :func:`load`): ``points.md`` (every grid point), ``summary.json``, and where the grid
    holds them ``additivity.md`` (Eq. 7), ``interactions.md`` (pairs of axes),
    ``table1.md`` (Table 1's points) and a figure: ``fig5.png`` for the Fig. 5 grid
    (axes μ_t, μ_n), ``grid.png`` otherwise.  Returns the paths written."""
    return report_data(load(*([paths] if isinstance(paths, str | Path) else paths)), out_dir)


def report_data(data: SweepData, out_dir: str | Path) -> list[Path]:
    """:func:`report` of loaded sweep data."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    head = summary(data)  # its tables decide which files the grid has
    written = {"points.md": points_markdown(data), "summary.json": json.dumps(head, indent=2) + "\n"}
    if head["additivity"]:
        written["additivity.md"] = additivity_markdown(data)
    if any(pair["rows"] for pair in head["interactions"]):
        written["interactions.md"] = interactions_markdown(data)
    if head["table1"]:
        written["table1.md"] = table1_markdown(data)
    for name, text in written.items():
        (out / name).write_text(text)
    if not data.axes:  # seed replicates of one point: nothing to plot against
        return [out / n for n in written]
    figure_path = out / ("fig5.png" if data.axes == (("mu_t",), ("mu_n",)) else "grid.png")
    (figure if figure_path.name == "fig5.png" else grid_figure)(data, figure_path)
    return [out / n for n in written] + [figure_path]
