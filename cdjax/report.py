"""Report of a sweep file: the paper's Fig. 5, Table 1, additivity (Eq. 7), summary.json.

Host-side analysis and plotting only (matplotlib, imported lazily); no physics.  Means
are over the deposit seeds; every ``_sem`` is the standard error of the mean over seeds
(sample standard deviation / √n, NaN for one seed).  Differences between grid points
(E₁ = E − E(0,0), the additivity defect ΔE) are taken seed by seed first: every grid
point uses the same deposits, so the pairing removes most of the deposit noise.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from cdjax import io
from cdjax.errors import FileFormatError, InputError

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


@dataclasses.dataclass(frozen=True)
class SweepData:
    """The arrays of a sweep file; fields of shape (n_t, n_n, n_seeds)."""

    mu_t: np.ndarray
    mu_n: np.ndarray
    fields: dict[str, np.ndarray]
    attrs: dict[str, Any]

    def index(self, mu_t: float, mu_n: float) -> tuple[int, int] | None:
        """Grid indices of (μ_t, μ_n), or None if the grid lacks it."""
        i = np.flatnonzero(np.isclose(self.mu_t, mu_t))
        j = np.flatnonzero(np.isclose(self.mu_n, mu_n))
        return (int(i[0]), int(j[0])) if len(i) and len(j) else None

    def at(self, name: str, mu_t: float, mu_n: float) -> np.ndarray | None:
        """Per-seed values of field ``name`` at (μ_t, μ_n)."""
        ij = self.index(mu_t, mu_n)
        return None if ij is None else self.fields[name][ij]


def _load_one(path: str | Path) -> SweepData:
    with io.open_file(path, "sweep", "`cdjax report`") as f:
        names = [k for k in f if isinstance(f[k], h5py.Dataset) and f[k].ndim == 3]
        return SweepData(
            mu_t=np.asarray(io.require(f, "mu_t", "sweep")),
            mu_n=np.asarray(io.require(f, "mu_n", "sweep")),
            fields={k: np.asarray(f[k]) for k in names},
            attrs={k: _plain(v) for k, v in f.attrs.items()},
        )


def _plain(value: Any) -> Any:
    """An HDF5 attribute as a Python value (scalars, lists for arrays, e.g. a merged
    file's ``parts``)."""
    if isinstance(value, np.ndarray):
        return value.tolist() if value.ndim else value.item()
    return value.item() if isinstance(value, np.generic) else value


def load(*paths: str | Path) -> SweepData:
    """The seeds of a sweep that are held at every grid point.

    One file (a whole sweep, or one part of a split sweep: its seeds), or several part
    files of one sweep (same config; e.g. the parts finished so far): each seed is taken
    from the file that holds it at every grid point.  ``wall_time_s`` is then the sum of
    the files' and attribute ``files`` names them.

    Raises :class:`~cdjax.errors.FileFormatError` if a path is not a sweep file
    (:func:`cdjax.io.open_file`), :class:`~cdjax.errors.InputError` if the files are not
    parts of one sweep, hold a seed twice, or no seed at every grid point.
    """
    if not paths:
        raise InputError("load needs at least one sweep file.")
    parts = [_load_one(p) for p in paths]
    first = parts[0]
    if len(parts) > 1:
        # the stored effective configs, compared as values (the TOML the files were given
        # with, comments included, may differ)
        config = tomllib.loads(str(first.attrs["config"]))
        for path, d in zip(paths[1:], parts[1:], strict=True):
            if tomllib.loads(str(d.attrs["config"])) != config:
                raise InputError(f"{path} holds another config than {paths[0]}: not parts of one sweep.")
    for path, d in zip(paths, parts, strict=True):
        if "steps" not in d.fields:
            raise FileFormatError(f"{path} has no 'steps': not a complete cdjax sweep file.")
    # a part of a split sweep holds only some seeds (the others: steps −1)
    held = [np.all(d.fields["steps"] >= 0, axis=(0, 1)) for d in parts]
    if any(np.any(a & b) for k, a in enumerate(held) for b in held[k + 1 :]):
        raise InputError(f"the files {[str(p) for p in paths]} hold the same seed twice.")
    owner = np.full(held[0].shape, -1)
    for k, h in enumerate(held):
        owner[h] = k
    keep = np.flatnonzero(owner >= 0)
    if not len(keep):
        names = ", ".join(map(str, paths))
        raise InputError(f"{names}: no seed is held at every grid point: nothing to report.")
    fields = {
        name: np.stack([parts[owner[s]].fields[name][..., s] for s in keep], axis=-1) for name in first.fields
    }
    attrs = dict(first.attrs)
    if len(parts) > 1:
        attrs["wall_time_s"] = float(sum(float(d.attrs.get("wall_time_s", np.nan)) for d in parts))
        attrs["files"] = [Path(p).name for p in paths]
    return SweepData(mu_t=first.mu_t, mu_n=first.mu_n, fields=fields, attrs=attrs)


def mean_sem(values: np.ndarray | None) -> tuple[float | None, float | None]:
    """Mean and standard error over the last axis (seeds)."""
    if values is None:
        return None, None
    v = np.asarray(values, float)
    n = v.shape[-1]
    sem = float(np.std(v, ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
    return float(np.mean(v)), sem


def _diff(data: SweepData, a: tuple[float, float], b: tuple[float, float]) -> np.ndarray | None:
    """Per-seed E(a) − E(b)."""
    ea, eb = data.at("porosity", *a), data.at("porosity", *b)
    return None if ea is None or eb is None else ea - eb


def additivity(data: SweepData) -> list[dict[str, float]]:
    """ΔE = E₁(μ_t, μ_n) − [E₁(μ_t, 0) + E₁(0, μ_n)] at every grid point with both > 0.

    Per seed, ΔE = E(t,n) − E(t,0) − E(0,n) + E(0,0); the rows hold means and SEMs.
    """
    rows = []
    for t in data.mu_t:
        for n in data.mu_n:
            if t == 0 or n == 0:
                continue
            e = {k: data.at("porosity", *k) for k in ((t, n), (t, 0.0), (0.0, n), (0.0, 0.0))}
            if any(v is None for v in e.values()):
                continue
            e1 = e[(t, n)] - e[(0.0, 0.0)]
            parts = (e[(t, 0.0)] - e[(0.0, 0.0)]) + (e[(0.0, n)] - e[(0.0, 0.0)])
            d_mean, d_sem = mean_sem(e1 - parts)
            rows.append(
                {
                    "mu_t": float(t),
                    "mu_n": float(n),
                    "E1": mean_sem(e1)[0],
                    "E1_sum": mean_sem(parts)[0],
                    "dE": d_mean,
                    "dE_sem": d_sem,
                }
            )
    return rows


def _with_sem(out: dict[str, Any], key: str, values: np.ndarray | None) -> None:
    out[key], out[f"{key}_sem"] = mean_sem(values)


def summary(data: SweepData) -> dict[str, Any]:
    """The headline numbers (keys as in the sweep issue; fractions; None if the grid
    lacks a point)."""
    out: dict[str, Any] = {}
    _with_sem(out, "E_00", data.at("porosity", 0.0, 0.0))
    _with_sem(out, "E_11", data.at("porosity", 1.0, 1.0))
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
    shape = data.fields["porosity"].shape
    out["n_seeds"] = int(shape[2])
    out["n_particles"] = _n_particles(data)
    out["all_blocked"] = bool(np.all(data.fields["blocked"]))
    out["n_blocked"] = int(np.sum(data.fields["blocked"]))
    out["n_scenes"] = int(np.prod(shape))
    out["wall_time_s"] = float(data.attrs.get("wall_time_s", float("nan")))
    out["device"] = str(data.attrs.get("device", ""))
    out["dtype"] = str(data.attrs.get("dtype", ""))
    out["paper"] = PAPER
    return _finite(out)


def _n_particles(data: SweepData) -> int:
    import tomllib

    return int(tomllib.loads(str(data.attrs["config"]))["scene"]["n_particles"])


def _finite(x: Any) -> Any:
    """NaN → None, recursively (JSON has no NaN)."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def table1(data: SweepData) -> list[dict[str, Any]]:
    """Table 1's rows that the grid holds: ours (mean, SEM) beside the paper's."""
    rows = []
    for (t, n), paper in PAPER_TABLE1.items():
        if data.index(t, n) is None:
            continue
        row: dict[str, Any] = {"mu_t": t, "mu_n": n}
        for name in ("sigma_zz", "sigma_zz_plus", "sigma_zz_minus"):
            _with_sem(row, name, data.at(name, t, n))
        _with_sem(row, "porosity", data.at("porosity", t, n))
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
    n = data.fields["porosity"].shape[2]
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
    n = data.fields["porosity"].shape[2]
    lines = [
        "# Additivity, Eq. (7): E₁(μ_t, μ_n) against E₁(μ_t, 0) + E₁(0, μ_n)",
        "",
        "Porosity fractions; ΔE = E₁(μ_t, μ_n) − [E₁(μ_t, 0) + E₁(0, μ_n)], seed by seed, "
        f"mean ± SEM over {n} seeds.",
        "",
        "| μ_t | μ_n | E₁(μ_t, μ_n) | E₁(μ_t,0) + E₁(0,μ_n) | ΔE |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['mu_t']} | {r['mu_n']} | {r['E1']:.4f} | {r['E1_sum']:.4f} | "
            f"{_pm(r['dE'], r['dE_sem'], 4)} |"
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
    n_seeds = e.shape[2]
    sem = e.std(axis=2, ddof=1) / math.sqrt(n_seeds) if n_seeds > 1 else np.zeros_like(mean)
    fig, (ax_map, ax_cut) = plt.subplots(1, 2, figsize=(11, 4.6))
    im = ax_map.imshow(mean.T, origin="lower", cmap="viridis", aspect="auto")
    for i in range(mean.shape[0]):
        for j in range(mean.shape[1]):
            ax_map.text(i, j, f"{mean[i, j]:.3f}", ha="center", va="center", fontsize=7, color="w")
            if not np.all(data.fields["blocked"][i, j]):
                ax_map.plot(i, j, "rx", ms=14)
    ax_map.set_xticks(range(len(data.mu_t)), [f"{v:g}" for v in data.mu_t])
    ax_map.set_yticks(range(len(data.mu_n)), [f"{v:g}" for v in data.mu_n])
    ax_map.set_xlabel("rolling friction μ_t")
    ax_map.set_ylabel("torsion friction μ_n")
    ax_map.set_title(f"porosity E (mean of {n_seeds} seeds; x: not all blocked)", fontsize=10)
    fig.colorbar(im, ax=ax_map, label="E")
    j_zero = np.flatnonzero(np.isclose(data.mu_n, 0.0))
    i_zero = np.flatnonzero(np.isclose(data.mu_t, 0.0))
    if len(j_zero):
        ax_cut.errorbar(
            data.mu_t,
            mean[:, j_zero[0]],
            yerr=sem[:, j_zero[0]],
            fmt="o-",
            capsize=3,
            label="E(μ_t, 0): rolling only",
        )
    if len(i_zero):
        ax_cut.errorbar(
            data.mu_n,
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


def report(paths: str | Path | Sequence[str | Path], out_dir: str | Path) -> list[Path]:
    """Write fig5.png, table1.md, additivity.md and summary.json for a sweep file, or for
    several part files of one sweep (see :func:`load`)."""
    data = load(*([paths] if isinstance(paths, str | Path) else paths))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "fig5.png", out / "table1.md", out / "additivity.md", out / "summary.json"]
    figure(data, paths[0])
    paths[1].write_text(table1_markdown(data))
    paths[2].write_text(additivity_markdown(data))
    paths[3].write_text(json.dumps(summary(data), indent=2) + "\n")
    return paths
