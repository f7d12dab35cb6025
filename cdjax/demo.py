"""A small demo scene of the engine: random cohesive spheres squeezed by a piston."""

from __future__ import annotations

import dataclasses

import numpy as np

from cdjax.params import InputError


@dataclasses.dataclass(frozen=True)
class DemoScene:
    n_spheres: int = 60  # number of unit spheres
    box: tuple[float, float] = (8.0, 8.0)  # periodic box Lx, Ly [R]
    height: float = 40.0  # spheres are placed at random in R < z < height − R [R]
    seed: int = 0  # random placement seed

    def validate(self, prefix: str) -> None:
        if self.n_spheres < 1:
            raise InputError(f"{prefix}.n_spheres must be >= 1, got {self.n_spheres}.")


@dataclasses.dataclass(frozen=True)
class DemoLaw:
    mu: float = 0.3  # sliding friction μ, Eq. (2) [-]
    mu_t: float = 0.3  # rolling friction μ_t, Eq. (4) [-]
    mu_n: float = 0.3  # torsion friction μ_n, Eq. (3) [-]
    f_coh: float = 1.0  # cohesion force [F_coh]
    d_coh: float = 0.05  # cohesion range [R]


@dataclasses.dataclass(frozen=True)
class DemoPiston:
    mass: float = 1000.0  # piston mass [ρR³]
    pressure: float = 0.02  # load per area F/(Lx·Ly) [F_coh/R²]


@dataclasses.dataclass(frozen=True)
class DemoSolver:
    dt: float = 0.1  # time step [τ]
    iterations: int = 50  # Jacobi iterations per step K [-]


@dataclasses.dataclass(frozen=True)
class DemoRun:
    steps: int = 3000  # time steps
    report_every: int = 250  # steps between progress lines
    dtype: str = "float32"  # "float32" or "float64"


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    scene: DemoScene = DemoScene()
    law: DemoLaw = DemoLaw()
    piston: DemoPiston = DemoPiston()
    solver: DemoSolver = DemoSolver()
    run: DemoRun = DemoRun()


def random_positions(cfg: DemoScene) -> np.ndarray:
    """Random sequential addition of non-overlapping unit spheres (gap ≥ 0.2 R)."""
    rng = np.random.default_rng(cfg.seed)
    lx, ly = cfg.box
    x = np.zeros((0, 3))
    tries = 0
    while len(x) < cfg.n_spheres:
        tries += 1
        if tries > 1000 * cfg.n_spheres:
            raise InputError("scene: cannot place that many spheres; raise scene.height.")
        c = rng.uniform([0, 0, 1.0], [lx, ly, cfg.height - 1.0])
        d = x - c
        d[:, 0] -= lx * np.round(d[:, 0] / lx)
        d[:, 1] -= ly * np.round(d[:, 1] / ly)
        if len(x) == 0 or np.min(np.sum(d * d, 1)) > 2.2**2:
            x = np.vstack([x, c])
    return x
