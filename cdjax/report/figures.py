"""The figures of a sweep report: ``fig5.png`` (the Fig. 5 grid) and ``grid.png`` (any
other grid).  The only module of the report that uses matplotlib, imported inside the
functions (with the Agg backend: files, no display), so that importing the report does
not import it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cdjax.report.analysis import PAPER, TORQUES, n_particles

if TYPE_CHECKING:  # annotations only: the figures need no file reader
    from cdjax.io import SweepData


def _pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt: Any, fig: Any, path: Path) -> None:
    """Write ``fig`` to ``path`` (PNG, 120 dpi, laid out tight) and close it."""
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def figure(data: SweepData, path: Path) -> None:
    """fig5.png: the porosity map over (μ_t, μ_n) and the curves E(μ̃, 0), E(0, μ̃)."""
    plt = _pyplot()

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
    ax_cut.set_title(f"N = {n_particles(data)}, error bars: SEM over seeds", fontsize=10)
    ax_cut.legend(fontsize=8)
    ax_cut.grid(alpha=0.3)
    _save(plt, fig, path)


def _x_axis(data: SweepData) -> int:
    """The axis a grid figure puts on x: the first one that is not the torque pairs."""
    for k, axis in enumerate(data.axes):
        if not set(axis) <= set(TORQUES):
            return k
    return 0


def grid_figure(data: SweepData, path: Path) -> None:
    """grid.png: porosity (mean ± SEM) against one axis (:func:`_x_axis`, log scale when
    it spans more than a decade), one line per point of the other axes."""
    plt = _pyplot()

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
    ax.set_title(f"N = {n_particles(data)}; error bars: SEM over {data.n_seeds} seeds", fontsize=10)
    ax.grid(alpha=0.3)
    if others:
        ax.legend(fontsize=7)
    _save(plt, fig, path)
