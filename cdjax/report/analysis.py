"""The numbers of a sweep report (NumPy only): every grid point, Table 1, the headline
numbers of Fig. 5, additivity (Eq. 7), interactions between grid axes, the summary.

Means are over the deposit seeds; every ``_sem`` is the standard error of the mean over
seeds (sample standard deviation / √n, NaN for one seed).  Differences between grid
points (E₁ = E − E(0,0), the additivity defect ΔE) are taken seed by seed first: every
grid point uses the same deposits, so the pairing removes most of the deposit noise.
Porosities are fractions, stresses in units of each point's p.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from typing import TYPE_CHECKING, Any

import numpy as np

from cdjax.statistics import mean_sem

if TYPE_CHECKING:  # annotations only: the numbers need no file reader
    from cdjax.io import SweepData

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
    out["n_particles"] = n_particles(data)
    out["all_blocked"] = bool(np.all(data.fields["blocked"]))
    out["n_blocked"] = int(np.sum(data.fields["blocked"]))
    out["n_scenes"] = int(np.prod(shape))
    out["wall_time_s"] = float(data.attrs.get("wall_time_s", float("nan")))
    out["device"] = str(data.attrs.get("device", ""))
    out["dtype"] = str(data.attrs.get("dtype", ""))
    out["paper"] = PAPER
    return json_safe(out)


def n_particles(data: SweepData) -> int:
    """The number of spheres N of the sweep's scenes (its stored config)."""
    if "n_particles" in data.attrs:
        return int(data.attrs["n_particles"])
    return int(tomllib.loads(str(data.attrs["config"]))["scene"]["n_particles"])  # older files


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
