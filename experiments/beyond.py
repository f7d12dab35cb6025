"""Beyond the paper (issue 20): do the translational modes add to the torques' porosity,
and how does porosity fall with pressure?

Reads the two sweeps (each one ``cdjax sweep`` command; see ``configs/beyond-*.toml``)::

    cdjax sweep configs/beyond-sliding.toml --out runs/beyond/sliding.h5
    cdjax sweep configs/beyond-pressure.toml --out runs/beyond/pressure.h5
    python experiments/beyond.py            # -> experiments/results/beyond/

and writes, under ``experiments/results/beyond/``: ``cdjax report``'s files of each sweep
(``sliding/``, ``pressure/``), ``summary.json`` (per study: the grid, porosity means and
SEMs, the additivity ΔE tables, the fitted compaction law, wall times, commands),
``tables.md`` and the figures ``sliding.png``, ``cohesion.png``, ``compaction_law.png``.

Statistics: a scene cut at ``rest.max_time`` is no result and is left out (NaN); a
difference between grid points is taken seed by seed over the seeds blocked at every point
it involves (the same deposit at every point), mean ± SEM (σ/√n, n − 1 in σ).  An
interaction ΔE is Eq. (7)'s additivity defect with the two parameters as the two modes:
ΔE = E(a, b) − E(a, b₀) − E(a₀, b) + E(a₀, b₀).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
from figures import save_figure

from cdjax import io, report
from cdjax.statistics import mean_sem, sem_along

ROOT = Path(__file__).resolve().parent.parent
RUNS = ROOT / "runs" / "beyond"
OUT = ROOT / "experiments" / "results" / "beyond"
COMMANDS = {
    "sliding": "cdjax sweep configs/beyond-sliding.toml --out runs/beyond/sliding.h5",
    "pressure": "cdjax sweep configs/beyond-pressure.toml --out runs/beyond/pressure.h5",
    "pressure_dt": "cdjax sweep configs/beyond-pressure-dt.toml --out runs/beyond/pressure_dt.h5",
}
#: The paper's pressure p₀ = F_coh/(400 R²) [F_coh/R²].
P0 = 0.0025
#: The torque points of both studies, the reference (0, 0) first.
PAIRS = ((0.0, 0.0), (0.3, 0.0), (0.0, 0.3), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0))
#: The points the compaction law is fitted at.
LAW_POINTS = ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0))


def blocked_porosity(data: report.SweepData) -> np.ndarray:
    """Porosity with NaN where the scene was not blocked (cut at rest.max_time)."""
    return np.where(data.fields["blocked"], data.fields["porosity"], np.nan)


def msem(x: np.ndarray) -> tuple[float, float, int]:
    """Mean, SEM and count over the finite entries of the seed vector ``x``."""
    v = np.asarray(x, float)
    v = v[np.isfinite(v)]
    mean, sem = mean_sem(v)
    return mean, sem, int(v.size)


def entry(x: np.ndarray) -> dict[str, float | int]:
    """Mean, SEM, seeds used (``n``) of the ``of`` seeds."""
    m, s, n = msem(x)
    return {"mean": m, "sem": s, "n": n, "of": int(np.size(x))}


def pair_index(data: report.SweepData, pair: tuple[float, float]) -> int:
    t, n = data.values["mu_t"], data.values["mu_n"]
    (k,) = np.flatnonzero(np.isclose(t, pair[0]) & np.isclose(n, pair[1]))
    return int(k)


def axis_of(data: report.SweepData, name: str) -> int:
    return next(k for k, a in enumerate(data.axes) if name in a)


# --- the sliding mode -------------------------------------------------------------------


def sliding(data: report.SweepData) -> dict:
    """E(μ, μ_t, μ_n); what the torques add at each μ; their interaction with sliding."""
    e = blocked_porosity(data)  # (μ, pair, seed)
    assert data.axes == (("mu",), ("mu_t", "mu_n")), data.axes
    mus = data.values["mu"]
    k0 = pair_index(data, (0.0, 0.0))
    i_paper = int(np.flatnonzero(np.isclose(mus, 0.3))[0])
    points, increments, interaction, interaction_paper, eq7 = [], [], [], [], []
    for i, mu in enumerate(mus):
        for pair in PAIRS:
            k = pair_index(data, pair)
            row = {"mu": float(mu), "mu_t": pair[0], "mu_n": pair[1]}
            points.append({**row, "porosity": entry(e[i, k])})
            if pair == (0.0, 0.0):
                continue
            # what the torques add at this μ (E₁ of the paper, at sliding friction μ)
            increments.append({**row, "E1": entry(e[i, k] - e[i, k0])})
            if i > 0:
                # reference μ = 0 (all modes free): ΔE = E₁(μ) − E₁(0)
                d = (e[i, k] - e[i, k0]) - (e[0, k] - e[0, k0])
                interaction.append({**row, "dE": entry(d)})
            if i != i_paper:
                # against the paper's μ = 0.3: is E₁ independent of μ?
                d = (e[i, k] - e[i, k0]) - (e[i_paper, k] - e[i_paper, k0])
                interaction_paper.append({**row, "dE": entry(d)})
        # Eq. (7) among the torques at this μ
        k10, k01, k11 = (pair_index(data, p) for p in ((1.0, 0.0), (0.0, 1.0), (1.0, 1.0)))
        d = e[i, k11] - e[i, k10] - e[i, k01] + e[i, k0]
        eq7.append({"mu": float(mu), "mu_t": 1.0, "mu_n": 1.0, "dE": entry(d)})
    alone = [{"mu": float(mu), "E1_sliding": entry(e[i, k0] - e[0, k0])} for i, mu in enumerate(mus) if i > 0]
    # μ = 0: no tangential impulse, so the torques cannot act on the packing
    frictionless_spread = float(np.nanmax(np.abs(e[0] - e[0, k0][None, :])))
    return {
        "command": COMMANDS["sliding"],
        "grid": {"mu": mus.tolist(), "mu_t,mu_n": [list(p) for p in PAIRS], "seeds": data.n_seeds},
        "points": points,
        "torque_increments": increments,
        "sliding_alone": alone,
        "interaction_vs_frictionless": interaction,
        "interaction_vs_paper_mu": interaction_paper,
        "additivity_eq7_at_each_mu": eq7,
        "frictionless_max_abs_difference_between_pairs": frictionless_spread,
        "n_scenes": int(e.size),
        "n_blocked": int(np.sum(data.fields["blocked"])),
        "wall_time_s": float(data.attrs.get("wall_time_s", math.nan)),
    }


# --- cohesion against load and the compaction law ----------------------------------------


def _power(p: np.ndarray, e_inf: float, log_p_star: float, alpha: float) -> np.ndarray:
    """E(p) = E∞ + (p/p*)^(−α) (Brendel et al. 2005)."""
    return e_inf + np.exp(-alpha * (np.log(p) - log_p_star))


def _crossover(p: np.ndarray, e_inf: float, rise: float, log_p_star: float, alpha: float) -> np.ndarray:
    """E(p) = E∞ + ΔE / (1 + (p/p*)^α): a cohesive plateau E∞ + ΔE where the load cannot
    break the cohesive structure (p ≪ p*), the power-law approach E∞ + ΔE·(p/p*)^(−α) of
    the first form above it (p ≫ p*)."""
    return e_inf + rise / (1.0 + np.exp(alpha * (np.log(p) - log_p_star)))


def _log(p: np.ndarray, a: float, b: float) -> np.ndarray:
    """E(p) = a − b·ln(p/p₀)."""
    return a - b * np.log(p / P0)


@dataclasses.dataclass(frozen=True)
class Law:
    """A form of E(p): its function of (p, *θ), the names of θ (a name ``log_X`` is
    reported as X = exp(θ)), a start from the data (x, y) and bounds of θ."""

    form: str
    function: Callable[..., np.ndarray]
    names: tuple[str, ...]
    start: Callable[[np.ndarray, np.ndarray], tuple[float, ...]]
    bounds: tuple[tuple[float, ...], tuple[float, ...]]


LAWS = {
    "power_law": Law(
        "E(p) = E_inf + (p/p_star)^(-alpha)",
        _power,
        ("E_inf", "log_p_star", "alpha"),
        lambda x, y: (float(y.min()) - 0.05, math.log(float(x.min())) - 2.0, 0.3),
        ((0.0, -60.0, 1e-3), (1.0, 10.0, 5.0)),
    ),
    "crossover_law": Law(
        "E(p) = E_inf + dE / (1 + (p/p_star)^alpha)",
        _crossover,
        ("E_inf", "dE", "log_p_star", "alpha"),
        lambda x, y: (
            float(y.min()) - 0.02,
            float(y.max() - y.min()) + 0.04,
            math.log(float(np.median(x))),
            1.0,
        ),
        ((0.0, 0.0, -20.0, 0.05), (1.0, 1.0, 5.0, 10.0)),
    ),
    "log_law": Law(
        "E(p) = a - b ln(p/p0), p0 = F_coh/(400 R^2)",
        _log,
        ("a", "b"),
        lambda x, y: (float(np.median(y)), 0.05),
        ((-np.inf, -np.inf), (np.inf, np.inf)),
    ),
}


def fit_law(p: np.ndarray, e: np.ndarray) -> dict:
    """Fit every form of LAWS to the seed means of ``e`` (pressure, seed), weighted by
    their SEMs; the parameters' uncertainties by the jackknife over seeds (leave one seed
    out); χ²/dof says which form the data support."""
    from scipy.optimize import curve_fit

    def fit(values: np.ndarray) -> tuple[np.ndarray, list[float]]:
        mean = np.nanmean(values, axis=1)
        sem = sem_along(values, axis=1)
        sigma = np.maximum(np.nan_to_num(sem, nan=0.01), 1e-3)
        ok = np.isfinite(mean)
        x, y, s = p[ok], mean[ok], sigma[ok]
        thetas, chis = [], []
        for law in LAWS.values():
            theta, _ = curve_fit(
                law.function, x, y, p0=law.start(x, y), sigma=s, bounds=law.bounds, maxfev=20000
            )
            thetas.append(theta)
            chis.append(float(np.sum(((y - law.function(x, *theta)) / s) ** 2) / max(len(x) - len(theta), 1)))
        return np.concatenate(thetas), chis

    enough = np.sum(np.any(np.isfinite(e), axis=1))
    if enough < 5 or np.min(np.sum(np.isfinite(e), axis=1)) < 2:
        return {"skipped": f"blocked scenes at {enough} pressures, some with fewer than 2 seeds: no fit"}
    theta, chis = fit(e)
    _, err = jackknife(lambda v: fit(v)[0], e)
    out: dict = {"uncertainty": f"jackknife over {e.shape[1]} seeds (leave one seed out)"}
    k = 0
    for (name, law), chi in zip(LAWS.items(), chis, strict=True):
        row: dict = {"form": law.form, "chi2_per_dof": chi}
        for par in law.names:
            value, error = float(theta[k]), float(err[k])
            if par.startswith("log_"):  # reported as the value, its error propagated
                par, value, error = par[4:], math.exp(value), math.exp(value) * error
            row[par], row[f"{par}_err"] = value, error
            k += 1
        out[name] = row
    return out


def jackknife(
    estimate: Callable[[np.ndarray], np.ndarray], values: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``estimate`` of ``values`` (…, seed) and its jackknife standard error over the seeds."""
    n = values.shape[-1]
    full = np.asarray(estimate(values))
    loo = np.array([estimate(np.delete(values, s, axis=-1)) for s in range(n)])
    return full, np.sqrt((n - 1) / n * np.sum((loo - loo.mean(0)) ** 2, axis=0))


def increment_slope(cohesion: np.ndarray, e1: np.ndarray) -> dict:
    """E₁ against ln(F_coh/(pR²)/400): the least-squares line through the seed means of
    ``e1`` (pressure, seed), jackknife errors.  k = 0: the torques' increment does not
    depend on cohesion against load."""
    x = np.log(cohesion / 400.0)

    def line(v: np.ndarray) -> np.ndarray:
        y = np.nanmean(v, axis=-1)
        ok = np.isfinite(y)
        k, c = np.polyfit(x[ok], y[ok], 1)
        return np.array([c, k])

    if np.sum(np.any(np.isfinite(e1), axis=1)) < 3:
        return {"skipped": "fewer than 3 pressures with blocked scenes"}
    (c, k), (c_err, k_err) = jackknife(line, e1)
    return {"form": "E1 = c + k ln(F_coh/(p R^2) / 400)", "c": c, "c_err": c_err, "k": k, "k_err": k_err}


def overlaps(path: Path, data: report.SweepData) -> list[dict]:
    """Per pressure: the largest overlap [R] in any scene's series, over the run and at its end."""
    kp = axis_of(data, "pressure")
    stored = io.read_sweep_series(path, ("max_overlap",))
    shape = stored.shape  # the file's scenes (report.load may drop seeds)
    during, end = np.full(shape, np.nan), np.full(shape, np.nan)
    for b, idx in enumerate(np.ndindex(*shape)):
        g = stored.scenes[b].arrays["max_overlap"]
        if len(g):
            during[idx], end[idx] = np.max(g), g[-1]
    move = lambda a: np.moveaxis(a, kp, 0).reshape(shape[kp], -1)  # noqa: E731
    return [
        {
            "pressure": float(p),
            "max_overlap_R": float(np.nanmax(d)),
            "final_max_overlap_R": float(np.nanmax(e)),
        }
        for p, d, e in zip(data.values["pressure"], move(during), move(end), strict=True)
    ]


#: A scene that is not blocked counts as *frozen* when its porosity changed by less than
#: FROZEN_CHANGE over its last FROZEN_WINDOW τ, or over the second half of its run if that
#: is shorter (the high-pressure scenes, whose small time step covers less time per chunk).
FROZEN_WINDOW, FROZEN_CHANGE = 500.0, 1e-3


def unblocked(path: Path, data: report.SweepData) -> tuple[list[dict], np.ndarray]:
    """Every scene that is not blocked: its grid point, seed, time reached, porosity and
    its change over the last FROZEN_WINDOW τ, the piston's height range over that window.
    Also the porosity array with these scenes' last porosity where they are frozen
    (blocked scenes as they are, NaN elsewhere)."""
    e = blocked_porosity(data)
    rows = []
    stored = io.read_sweep_series(path, ("time", "porosity", "piston_height"))
    for b, idx in enumerate(np.ndindex(*stored.shape)):
        if data.fields["blocked"][idx]:
            continue
        g = stored.scenes[b].arrays
        t, por, h = g["time"], g["porosity"], g["piston_height"]
        window = min(FROZEN_WINDOW, 0.5 * (t[-1] - t[0]))
        late = t >= t[-1] - window
        change = float(por[-1] - por[late][0])
        frozen = abs(change) < FROZEN_CHANGE
        point = {n: float(data.values[n][idx[k]]) for k, axis in enumerate(data.axes) for n in axis}
        rows.append(
            {
                **point,
                "seed": idx[-1],
                "time": float(t[-1]),
                "porosity": float(por[-1]),
                "porosity_change": change,
                "window": float(window),
                "piston_range_R": float(np.ptp(h[late])),
                "frozen": bool(frozen),
            }
        )
        if frozen:
            e[idx] = por[-1]
    return rows, e


def pressure(data: report.SweepData, path: Path, e: np.ndarray | None = None) -> dict:
    """E(p, μ_t, μ_n); the torques' increments against F_coh/(pR²); the compaction law.

    ``e``: the porosities to use (default: the blocked scenes', NaN elsewhere)."""
    e = blocked_porosity(data) if e is None else e
    kp, kt = axis_of(data, "pressure"), axis_of(data, "mu_t")
    e = np.moveaxis(e, (kt, kp), (0, 1))  # (pair, pressure, seed)
    p = data.values["pressure"]
    dt = data.values["dt"]
    k0 = pair_index(data, (0.0, 0.0))
    j0 = int(np.flatnonzero(np.isclose(p, P0))[0])
    cohesion = 1.0 / p  # F_coh/(p R²) with F_coh = R = 1
    points, increments, interaction = [], [], []
    for pair in PAIRS:
        k = pair_index(data, pair)
        for j in range(len(p)):
            row = {
                "mu_t": pair[0],
                "mu_n": pair[1],
                "pressure": float(p[j]),
                "dt": float(dt[j]),
                "cohesion_number": float(cohesion[j]),
            }
            points.append({**row, "porosity": entry(e[k, j])})
            if pair == (0.0, 0.0):
                continue
            e1 = e[k, j] - e[k0, j]
            increments.append({**row, "E1": entry(e1), "E1_over_paper_p": entry(e1 - (e[k, j0] - e[k0, j0]))})
            if j != j0:
                interaction.append({**row, "dE": entry(e1 - (e[k, j0] - e[k0, j0]))})
    eq7 = []
    k10, k01, k11 = (pair_index(data, q) for q in ((1.0, 0.0), (0.0, 1.0), (1.0, 1.0)))
    for j in range(len(p)):
        d = e[k11, j] - e[k10, j] - e[k01, j] + e[k0, j]
        eq7.append({"pressure": float(p[j]), "cohesion_number": float(cohesion[j]), "dE": entry(d)})
    laws = {f"{t:g},{n:g}": fit_law(p, e[pair_index(data, (t, n))]) for t, n in LAW_POINTS}
    slopes = {
        f"{t:g},{n:g}": increment_slope(cohesion, e[pair_index(data, (t, n))] - e[k0]) for t, n in PAIRS[1:]
    }
    return {
        "command": COMMANDS["pressure"],
        "grid": {
            "mu_t,mu_n": [list(q) for q in PAIRS],
            "pressure": p.tolist(),
            "dt": dt.tolist(),
            "cohesion_number": cohesion.tolist(),
            "seeds": data.n_seeds,
        },
        "points": points,
        "torque_increments": increments,
        "interaction_vs_paper_pressure": interaction,
        "additivity_eq7_at_each_pressure": eq7,
        "compaction_law": laws,
        "increment_against_cohesion": slopes,
        "overlaps": overlaps(path, data),
        "n_scenes": int(e.size),
        "n_blocked": int(np.sum(data.fields["blocked"])),
        "wall_time_s": float(data.attrs.get("wall_time_s", math.nan)),
    }


def dt_control(control: report.SweepData, study: report.SweepData) -> dict:
    """The time-step error of the pressure study at its ends: per point of the control
    sweep (half the study's dt), E(dt/2) − E(dt) seed by seed against the study's scene of
    the same deposit, pressure and (μ_t, μ_n)."""
    ec, es = blocked_porosity(control), blocked_porosity(study)
    rows = []
    for idx, vals in control.grid():
        where = {k: v for k, v in vals.items() if k != "dt"}
        ref = study.index(**where)
        if ref is None:
            continue
        d = ec[idx] - es[ref]
        rows.append(
            {**vals, "study_dt": float(study.values["dt"][ref[axis_of(study, "dt")]]), "dE": entry(d)}
        )
    return {
        "command": COMMANDS["pressure_dt"],
        "rows": rows,
        "n_blocked": int(np.sum(control.fields["blocked"])),
        "n_scenes": int(control.fields["blocked"].size),
        "wall_time_s": float(control.attrs.get("wall_time_s", math.nan)),
    }


# --- tables and figures -----------------------------------------------------------------


def _pm(x: dict, digits: int = 3) -> str:
    if not math.isfinite(x["mean"]):
        return "—"
    sem = "" if not math.isfinite(x["sem"]) else f" ± {x['sem']:.{digits}f}"
    cut = "" if x["n"] == x.get("of", x["n"]) else f" ({x['n']})"
    return f"{x['mean']:.{digits}f}{sem}{cut}"


def _table(title: str, lead: list[str], pairs: tuple, body: list[list[str]], extra: str = "") -> list[str]:
    """A markdown table: ``lead`` columns, one column per (μ_t, μ_n) pair, an ``extra`` one."""
    head = [*lead, *(f"({t:g}, {n:g})" for t, n in pairs), *([extra] if extra else [])]
    return [f"## {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + [
        "| " + " | ".join(row) + " |" for row in body
    ]


def tables(summary: dict) -> str:
    lines = [
        "# Beyond the paper: tables (mean ± SEM over seeds, (n): seeds blocked if not all; fractions)",
        "",
    ]
    eq7 = "ΔE Eq. (7) at (1, 1)"
    if "sliding" in summary:
        s = summary["sliding"]
        mus = s["grid"]["mu"]

        def at(rows: list[dict], mu: float, key: str) -> list[str]:
            return [_pm(r[key]) for r in rows if r["mu"] == mu]

        d7 = {r["mu"]: _pm(r["dE"], 4) for r in s["additivity_eq7_at_each_mu"]}
        lines += _table(
            "Sliding mode: E(μ; μ_t, μ_n)",
            ["μ"],
            PAIRS,
            [[f"{m:g}", *at(s["points"], m, "porosity")] for m in mus],
        )
        lines += [
            "",
            *_table(
                "Sliding mode: what the torques add, E₁ = E(μ; μ_t, μ_n) − E(μ; 0, 0)",
                ["μ"],
                PAIRS[1:],
                [[f"{m:g}", *at(s["torque_increments"], m, "E1"), d7[m]] for m in mus],
                eq7,
            ),
        ]
        alone = ", ".join(f"μ = {r['mu']:g}: {_pm(r['E1_sliding'])}" for r in s["sliding_alone"])
        lines += ["", f"What sliding friction adds alone, E(μ; 0, 0) − E(0; 0, 0): {alone}.", ""]
    if "pressure" in summary:
        s = summary["pressure"]
        grid = list(zip(s["grid"]["pressure"], s["grid"]["dt"], strict=True))

        def at_p(rows: list[dict], p: float, key: str) -> list[str]:
            return [_pm(r[key]) for r in rows if r["pressure"] == p]

        d7 = {r["pressure"]: _pm(r["dE"], 4) for r in s["additivity_eq7_at_each_pressure"]}
        lines += _table(
            "Cohesion against load: E(p; μ_t, μ_n)",
            ["p [F_coh/R²]", "F_coh/(pR²)", "dt [τ]"],
            PAIRS,
            [[f"{p:g}", f"{1 / p:g}", f"{dt:g}", *at_p(s["points"], p, "porosity")] for p, dt in grid],
        )
        lines += [
            "",
            *_table(
                "What the torques add at each load, E₁ = E(p; μ_t, μ_n) − E(p; 0, 0)",
                ["F_coh/(pR²)"],
                PAIRS[1:],
                [[f"{1 / p:g}", *at_p(s["torque_increments"], p, "E1"), d7[p]] for p, _ in grid],
                eq7,
            ),
        ]
        lines += ["", "## E₁ against cohesion: E₁ = c + k ln(F_coh/(pR²)/400), jackknife errors", ""]
        lines += ["| (μ_t, μ_n) | c | k |", "|---|---|---|"]
        for point, fit in s["increment_against_cohesion"].items():
            if "skipped" in fit:
                lines.append(f"| ({point}) | {fit['skipped']} | |")
            else:
                c, k = f"{fit['c']:.3f} ± {fit['c_err']:.3f}", f"{fit['k']:+.4f} ± {fit['k_err']:.4f}"
                lines.append(f"| ({point}) | {c} | {k} |")
        if "dt_control" in s:
            lines += ["", "## Time-step control: E(dt/2) − E(dt), paired by deposit", ""]
            lines += ["| (μ_t, μ_n) | p [F_coh/R²] | dt → dt/2 [τ] | ΔE |", "|---|---|---|---|"]
            for r in s["dt_control"]["rows"]:
                point = f"({r['mu_t']:g}, {r['mu_n']:g})"
                lines.append(
                    f"| {point} | {r['pressure']:g} | {r['study_dt']:g} → {r['dt']:g} | {_pm(r['dE'], 4)} |"
                )
        lines += ["", "## Compaction law fits (blocked scenes)", "", *_law_table(s["compaction_law"])]
        if "unblocked" in s:
            lines += ["", "## Scenes not blocked when the sweep ended", ""]
            lines += [
                "| (μ_t, μ_n) | p [F_coh/R²] | seed | t [τ] | E "
                "| E change over the last W | W [τ] | piston range over W [R] | frozen |",
                "|---|---|---|---|---|---|---|---|---|",
            ]
            for r in s["unblocked"]:
                lines.append(
                    f"| ({r['mu_t']:g}, {r['mu_n']:g}) | {r['pressure']:g} | {r['seed']} | {r['time']:.0f} "
                    f"| {r['porosity']:.4f} | {r['porosity_change']:+.1e} | {r['window']:.0f} "
                    f"| {r['piston_range_R']:.3f} "
                    f"| {'yes' if r['frozen'] else 'no'} |"
                )
            lines += [
                "",
                f"## Compaction law fits with the frozen scenes (|ΔE| < {FROZEN_CHANGE:g} over the last W)",
                "",
                *_law_table(s["with_frozen"]["compaction_law"]),
            ]
    return "\n".join(lines) + "\n"


def _law_table(laws: dict) -> list[str]:
    """The compaction-law fits of each (μ_t, μ_n) point as markdown table rows: every
    form of LAWS, its parameters ± jackknife errors and χ²/dof."""
    lines = ["| (μ_t, μ_n) | form | parameters | χ²/dof |", "|---|---|---|---|"]
    for point, law in laws.items():
        if "skipped" in law:
            lines.append(f"| ({point}) | {law['skipped']} | | |")
            continue
        for name, form in LAWS.items():
            row = law[name]
            names = [n[4:] if n.startswith("log_") else n for n in form.names]
            cells = ", ".join(f"{n} = {row[n]:.4g} ± {row[n + '_err']:.2g}" for n in names)
            lines.append(f"| ({point}) | {form.form} | {cells} | {row['chi2_per_dof']:.2f} |")
    return lines


def _series(rows: list[dict], key: str, where: dict) -> tuple[np.ndarray, np.ndarray]:
    chosen = [r for r in rows if all(r[k] == v for k, v in where.items())]
    return np.array([r[key]["mean"] for r in chosen]), np.array([r[key]["sem"] for r in chosen])


def _finish(ax: object, xlabel: str, ylabel: str, title: str = "", log: bool = False) -> None:
    """Labels, legend and grid of one panel (log x axis if ``log``)."""
    if log:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")


def _save(fig: object, path: Path, written: list[Path]) -> None:
    save_figure(fig, path, dpi=120)
    written.append(path)


def figures(summary: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    if "sliding" in summary:
        s = summary["sliding"]
        mus = np.array(s["grid"]["mu"])
        fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.4))
        for t, n in PAIRS:
            m, e = _series(s["points"], "porosity", {"mu_t": t, "mu_n": n})
            a.errorbar(mus, m, yerr=e, fmt="o-", ms=4, capsize=2, label=f"(μ_t, μ_n) = ({t:g}, {n:g})")
            if (t, n) != (0.0, 0.0):
                m, e = _series(s["torque_increments"], "E1", {"mu_t": t, "mu_n": n})
                b.errorbar(mus, m, yerr=e, fmt="o-", ms=4, capsize=2, label=f"({t:g}, {n:g})")
        _finish(a, "sliding friction μ", "porosity E")
        b.axhline(0, color="k", lw=0.6)
        _finish(
            b, "sliding friction μ", "E₁ = E(μ; μ_t, μ_n) − E(μ; 0, 0)", "what the torques add, at each μ"
        )
        fig.suptitle(f"sliding mode: N = 1015, {s['grid']['seeds']} seeds, SEM error bars", fontsize=10)
        _save(fig, out / "sliding.png", written)
    if "pressure" in summary:
        s = summary["pressure"]
        p = np.array(s["grid"]["pressure"])
        fig, ax = plt.subplots(figsize=(6.5, 4.4))
        for t, n in PAIRS[1:]:
            m, e = _series(s["torque_increments"], "E1", {"mu_t": t, "mu_n": n})
            ax.errorbar(1 / p, m, yerr=e, fmt="o-", ms=4, capsize=2, label=f"({t:g}, {n:g})")
        ax.axvline(400, color="grey", ls=":", label="the paper: F_coh/(pR²) = 400")
        title = "what the torques add, against cohesion (μ = 0.3)"
        _finish(ax, "cohesion against load F_coh/(p R²)", "E₁ = E(μ_t, μ_n) − E(0, 0)", title, log=True)
        _save(fig, out / "cohesion.png", written)
        fig, ax = plt.subplots(figsize=(6.5, 4.6))
        fine = np.geomspace(p.min(), p.max(), 200)
        for (t, n), color in zip(LAW_POINTS, ("C0", "C1", "C2", "C3"), strict=True):
            m, e = _series(s["points"], "porosity", {"mu_t": t, "mu_n": n})
            ax.errorbar(p, m, yerr=e, fmt="o", ms=4, capsize=2, color=color, label=f"({t:g}, {n:g})")
            if "skipped" in s["compaction_law"][f"{t:g},{n:g}"]:
                continue
            law = s["compaction_law"][f"{t:g},{n:g}"]
            c, w = law["crossover_law"], law["power_law"]
            fit = _crossover(fine, c["E_inf"], c["dE"], math.log(c["p_star"]), c["alpha"])
            label = f"E∞ = {c['E_inf']:.3f}, p* = {c['p_star']:.2g}, α = {c['alpha']:.2f}"
            ax.plot(fine, fit, "-", color=color, lw=1, label=label)
            power = _power(fine, w["E_inf"], math.log(w["p_star"]), w["alpha"])
            ax.plot(fine, power, ":", color=color, lw=0.8)
        ax.axvline(P0, color="grey", ls=":", label="the paper's p")
        title = "E = E∞ + ΔE/(1 + (p/p*)^α) (lines), E∞ + (p/p*)^(−α) (dotted); μ = 0.3"
        _finish(ax, "pressure p [F_coh/R²]", "porosity E", title, log=True)
        _save(fig, out / "compaction_law.png", written)
    return written


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=RUNS, help="folder of the sweep files")
    ap.add_argument("--out", type=Path, default=OUT, help="results folder")
    ap.add_argument("--only", choices=("sliding", "pressure"), help="one study only")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    previous = args.out / "summary.json"
    # one study only: keep the other's results
    summary: dict = json.loads(previous.read_text()) if args.only and previous.exists() else {}
    for name in ("sliding", "pressure") if args.only is None else (args.only,):
        path = args.runs / f"{name}.h5"
        if not path.exists():
            print(f"{path}: not there, skipped ({COMMANDS[name]})")
            continue
        report.report(path, args.out / name)
        data = report.load(path)
        summary[name] = sliding(data) if name == "sliding" else pressure(data, path)
        if name == "pressure" and not np.all(data.fields["blocked"]):
            rows, with_frozen = unblocked(path, data)
            summary[name]["unblocked"] = rows
            frozen = pressure(data, path, with_frozen)
            summary[name]["with_frozen"] = {
                k: frozen[k]
                for k in ("points", "torque_increments", "additivity_eq7_at_each_pressure", "compaction_law")
            }
        control = args.runs / "pressure_dt.h5"
        if name == "pressure" and control.exists():
            summary["pressure"]["dt_control"] = dt_control(report.load(control), data)
        print(f"{name}: {summary[name]['n_blocked']}/{summary[name]['n_scenes']} blocked")
    (args.out / "summary.json").write_text(json.dumps(report.json_safe(summary), indent=2) + "\n")
    (args.out / "tables.md").write_text(tables(summary))
    for path in figures(summary, args.out):
        print("wrote", path)


if __name__ == "__main__":
    main()
