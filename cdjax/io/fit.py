"""Fit files (``cdjax fit``): a fit's whole trajectory, one row per evaluation.  Layout in
:func:`write_fit`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np

from cdjax.io.common import FIT_FORMAT, atomic_h5, open_file, write_header


def write_fit(
    path: str | Path,
    config: Any,
    config_text: str,
    status: str,
    attrs: dict[str, Any],
    datasets: dict[str, np.ndarray],
) -> None:
    """A fit's whole trajectory (atomic); :func:`cdjax.fit.save` gathers ``attrs`` and
    ``datasets`` (arrays of strings are stored as HDF5 strings).  Layout (public; see the
    README):

    file attributes as for a compaction file plus ``status`` ("running", "converged",
    "undetermined", "unreachable", "not converged", "interrupted"), ``message``, ``free`` (the groups, e.g.
    "mu_t" or "mu_t,mu_n", one string each), ``target_porosity`` (P,) (one per load point),
    ``target_sigma_zz_plus`` (P,) (NaN if none), ``target_tolerance`` (P,), ``load_axes``
    (the load axis's grid parameters, empty for one point at the config's load),
    ``start`` (G,) (the free values the fit started from: what a resumed fit retraces from),
    ``simulations``, ``fitted_sem`` (G,) (the last values' sampling error, once converged
    or undetermined), ``acceptable_low``, ``acceptable_high`` (G,) (the values meeting every
    target within its tolerance, on the linear model at them: ``cdjax.fit.Region``);
    datasets: ``loads`` (A, P) (each load axis's values), ``seeds`` (S,), and one row
    per evaluation (an iteration's point, a probe, a region check): ``values`` (n, G),
    ``porosity`` and ``sigma_zz_plus`` (n, P, S) per load point and seed, ``porosity_mean``,
    ``porosity_sem`` (n, P), ``loss``, ``wall_s`` (n,), ``gradient_porosity`` and
    ``gradient_sigma_zz_plus`` (n, P, G) (seed-combined, per unit of each free value; NaN
    where the row ran without tangents: a secant fit, a Gauss–Newton fit after its first
    row, probes, region checks, :func:`cdjax.fit.minimize`),
    ``step_kind`` (n,) (the kinds of :attr:`cdjax.fit.Step.kind`: the step taken from that
    row, a probe or region check, or why the fit stopped; empty on the last).  Format
    "cdjax.fit" (version 1) had one load point: rows (n, S) and (n, G), scalar targets.
    """
    with atomic_h5(path) as f:
        write_header(f, config, config_text, status, FIT_FORMAT)
        f.attrs.update(attrs)
        for name, data in datasets.items():
            data = np.asarray(data)
            if data.dtype.kind == "U":
                f.create_dataset(name, data=data.astype(object), dtype=h5py.string_dtype())
            else:
                f.create_dataset(name, data=data)


def read_fit(path: str | Path) -> dict[str, Any]:
    """The datasets and attributes of a fit file, as NumPy arrays and Python values
    (:func:`open_file`'s errors)."""
    with open_file(path, "fit") as f:
        out: dict[str, Any] = {k: np.asarray(v) for k, v in f.items() if isinstance(v, h5py.Dataset)}
        out.update({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in f.attrs.items()})
    return out
