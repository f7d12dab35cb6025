"""Report of a sweep file: every grid point, the paper's Fig. 5 and Table 1, additivity
(Eq. 7), interactions between grid axes, summary.json (:func:`report`).

Host-side analysis and plotting only; no physics, no JAX.  In pieces of one idea each:
:mod:`cdjax.report.analysis` (the numbers, NumPy only), :mod:`cdjax.report.tables` (the
Markdown tables), :mod:`cdjax.report.figures` (the figures: the only module that uses
matplotlib, imported lazily); the file is read by :func:`cdjax.io.read_sweep`
(:class:`~cdjax.io.SweepData`).  This module writes the report's files and re-exports
the pieces' names.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from cdjax import io
from cdjax.io import SweepData
from cdjax.report.analysis import (
    PAPER,
    PAPER_TABLE1,
    TORQUES,
    additivity,
    interactions,
    json_safe,
    points,
    summary,
    table1,
)
from cdjax.report.figures import figure, grid_figure
from cdjax.report.tables import additivity_markdown, interactions_markdown, points_markdown, table1_markdown

__all__ = [
    "PAPER",
    "PAPER_TABLE1",
    "TORQUES",
    "SweepData",
    "additivity",
    "additivity_markdown",
    "figure",
    "grid_figure",
    "interactions",
    "interactions_markdown",
    "json_safe",
    "load",
    "points",
    "points_markdown",
    "report",
    "report_data",
    "summary",
    "table1",
    "table1_markdown",
]


def load(*paths: str | Path) -> SweepData:
    """The seeds of a sweep that are held at every grid point, of one sweep file or of
    several part files of one sweep (:func:`cdjax.io.read_sweep`, its errors naming
    `cdjax report`)."""
    return io.read_sweep(*paths, reader="`cdjax report`")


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
