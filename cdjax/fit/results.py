"""A fit's result (status, message and the trajectory of steps) and its fit file."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cdjax import io
from cdjax.fit.residuals import Determination, Step
from cdjax.fit.settings import FitConfig, Targets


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

    @property
    def fitted(self) -> dict[str, float]:
        """The last step's free values by group name ("mu_t", "mu_t,mu_n")."""
        last = self.steps[-1].values
        return {",".join(g): float(v) for g, v in zip(self.groups, last, strict=True)}

    @property
    def simulations(self) -> int:
        """Simulations run so far: one per seed and step (probes included)."""
        return sum(len(s.porosity) for s in self.steps)


def save(path: str | Path, config: FitConfig, config_text: str, result: FitResult) -> None:
    """Write the fit's trajectory so far to the fit file ``path`` (atomic; layout in
    :func:`cdjax.io.write_fit`): one row per step, per-seed values (S columns), the
    gradients per unit of each free value (G columns).  Raises
    :class:`~cdjax.errors.InputError` if ``path``'s folder does not exist."""
    steps = result.steps
    g = len(result.groups)
    s = config.fit.seeds

    def rows(get: Callable[[Step], object], width: int | None) -> np.ndarray:
        shape = (0,) if width is None else (0, width)
        return np.array([get(st) for st in steps]) if steps else np.zeros(shape)

    sigma = result.targets.sigma_zz_plus
    attrs = {
        "message": result.message,
        "free": [",".join(group) for group in result.groups],
        "target_porosity": result.targets.porosity,
        "target_sigma_zz_plus": np.nan if sigma is None else sigma,
        "simulations": result.simulations,
    }
    if result.determination is not None:
        attrs["fitted_sem"] = result.determination.sem
    datasets = {
        "seeds": config.scene.seed + np.arange(config.fit.seeds),
        "values": rows(lambda st: st.values, g),
        "porosity": rows(lambda st: st.porosity, s),
        "sigma_zz_plus": rows(lambda st: st.sigma_zz_plus, s),
        "gradient_porosity": rows(lambda st: st.gradient_porosity, g),
        "gradient_sigma_zz_plus": rows(lambda st: st.gradient_sigma, g),
        "step_kind": np.array([st.kind for st in steps], dtype=str),
        "porosity_mean": rows(lambda st: st.mean, None),
        "porosity_sem": rows(lambda st: st.sem, None),
        "loss": rows(lambda st: st.loss, None),
        "wall_s": rows(lambda st: st.wall_s, None),
    }
    io.write_fit(path, config, config_text, result.status, attrs, datasets)


__all__ = ["FitResult", "save"]
