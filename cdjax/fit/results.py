"""A fit's result (status, message and the trajectory of steps) and its fit file."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cdjax import io
from cdjax.errors import FileFormatError
from cdjax.fit.residuals import Determination, Region, Step
from cdjax.fit.settings import FitConfig, Targets
from cdjax.io.common import decoded


@dataclasses.dataclass
class FitResult:
    """A fit so far: the free ``groups``, the ``targets``, every evaluated step (the last
    one is where the fit stands) and, once it has ended, its status and message."""

    groups: tuple[tuple[str, ...], ...]
    targets: Targets
    steps: list[Step]
    status: str = "running"  # "converged", "undetermined", "unreachable", "not converged", "interrupted"
    message: str = ""
    #: the free values' sampling error behind a "converged" or "undetermined" verdict
    determination: Determination | None = None
    #: the free values that meet every target within its tolerance, on the linear model at
    #: the fitted point (:func:`cdjax.fit.acceptable_region`), behind the same verdicts
    region: Region | None = None
    #: the free values the fit started from (G,)
    start: np.ndarray | None = None

    @property
    def fitted(self) -> dict[str, float]:
        """The last step's free values by group name ("mu_t", "mu_t,mu_n")."""
        last = self.steps[-1].values
        return {",".join(g): float(v) for g, v in zip(self.groups, last, strict=True)}

    @property
    def simulations(self) -> int:
        """Simulations run so far: one per seed, load point and step (probes included)."""
        return sum(s.porosity.size for s in self.steps)


def save(path: str | Path, config: FitConfig, config_text: str, result: FitResult) -> None:
    """Write the fit's trajectory so far to the fit file ``path`` (atomic; layout in
    :func:`cdjax.io.write_fit`): one row per step, per load point (P) and seed (S) values,
    the gradients per unit of each free value (G columns).  Raises
    :class:`~cdjax.errors.InputError` if ``path``'s folder does not exist."""
    steps = result.steps
    g, p, s = len(result.groups), result.targets.n_points, config.fit.seeds

    def rows(get: Callable[[Step], object], *shape: int) -> np.ndarray:
        return np.array([get(st) for st in steps]) if steps else np.zeros((0, *shape))

    targets = result.targets
    attrs = {
        "message": result.message,
        "free": [",".join(group) for group in result.groups],
        "target_porosity": np.array(targets.porosity),
        "target_sigma_zz_plus": np.full(p, np.nan)
        if targets.sigma_zz_plus is None
        else targets.sigma_zz_plus,
        "target_tolerance": targets.porosity_tolerance(config.fit.tolerance),
        "load_axes": [name for name, _ in targets.loads],
        "simulations": result.simulations,
    }
    if result.determination is not None:
        attrs["fitted_sem"] = result.determination.sem
    if result.region is not None:
        attrs["acceptable_low"], attrs["acceptable_high"] = result.region.low, result.region.high
    if result.start is not None:
        attrs["start"] = np.asarray(result.start, np.float64)
    datasets = {
        "seeds": config.scene.seed + np.arange(config.fit.seeds),
        "loads": np.array([v for _, v in targets.loads]).reshape(len(targets.loads), p),
        "values": rows(lambda st: st.values, g),
        "porosity": rows(lambda st: st.porosity, p, s),
        "sigma_zz_plus": rows(lambda st: st.sigma_zz_plus, p, s),
        "gradient_porosity": rows(lambda st: st.gradient_porosity, p, g),
        "gradient_sigma_zz_plus": rows(lambda st: st.gradient_sigma, p, g),
        "step_kind": np.array([st.kind for st in steps], dtype=str),
        "porosity_mean": rows(lambda st: st.means, p),
        "porosity_sem": rows(lambda st: st.sems, p),
        "loss": rows(lambda st: st.loss),
        "wall_s": rows(lambda st: st.wall_s),
    }
    io.write_fit(path, config, config_text, result.status, attrs, datasets)


def read_steps(path: str | Path) -> list[Step]:
    """The evaluated steps stored in fit file ``path`` (each with its per-seed values and
    seed-combined derivatives): a fit's ``known`` steps to resume it from
    (:func:`cdjax.fit.fit`).  Version-1 files (one load point) are read as P = 1."""
    data = io.read_fit(path)
    n = len(data["values"])

    def per_point(name: str) -> np.ndarray:  # (n, P, ·), version 1: (n, ·)
        a = np.asarray(data[name], np.float64)
        return a[:, None] if a.ndim == 2 else a

    porosity, sigma = per_point("porosity"), per_point("sigma_zz_plus")
    dp, ds = per_point("gradient_porosity"), per_point("gradient_sigma_zz_plus")
    kinds = [decoded(k) for k in np.asarray(data["step_kind"]).tolist()]
    return [
        Step(
            values=np.asarray(data["values"][k], np.float64),
            porosity=porosity[k],
            sigma_zz_plus=sigma[k],
            gradient_porosity=dp[k],
            gradient_sigma=ds[k],
            loss=float(data["loss"][k]),
            wall_s=float(data["wall_s"][k]),
            kind=kinds[k],
        )
        for k in range(n)
    ]


@dataclasses.dataclass(frozen=True)
class StoredFit:
    """What a fit file holds to go on with the fit: its config (and TOML text), the free
    groups, the targets, the start values and the steps evaluated so far."""

    config: FitConfig
    text: str
    groups: tuple[tuple[str, ...], ...]
    targets: Targets
    start: np.ndarray
    steps: list[Step]
    status: str


def read(path: str | Path, reader: str | None = None) -> StoredFit:
    """The fit stored in fit file ``path`` (:class:`StoredFit`), to resume it with
    ``fit(s.config, s.groups, s.targets, start=s.start, known=s.steps)``.  Raises
    :class:`~cdjax.errors.FileFormatError` for a file of version 1 or without its start."""
    config, text = io.read_config(path, "fit", FitConfig, reader)
    data = io.read_fit(path)
    if "start" not in data or "load_axes" not in data:
        raise FileFormatError(
            f"{path}: a fit file of an earlier cdjax (no start values stored): it cannot be resumed; "
            "run the fit again from its config."
        )
    sigma = np.atleast_1d(np.asarray(data["target_sigma_zz_plus"], np.float64))
    targets = Targets(
        porosity=np.atleast_1d(data["target_porosity"]),
        sigma_zz_plus=None if np.all(np.isnan(sigma)) else sigma,
        loads=list(zip(list(data["load_axes"]), np.asarray(data["loads"]), strict=True)),
        tolerance=np.atleast_1d(data["target_tolerance"]),
    )
    groups = tuple(tuple(str(g).split(",")) for g in data["free"])
    return StoredFit(
        config=config,
        text=text,
        groups=groups,
        targets=targets,
        start=np.atleast_1d(np.asarray(data["start"], np.float64)),
        steps=read_steps(path),
        status=str(data["status"]),
    )


__all__ = ["FitResult", "StoredFit", "read", "read_steps", "save"]
