"""Small scenes shared by the tests (plain NumPy builders, no cdjax internals)."""

from __future__ import annotations

import numpy as np

MASS = 4.0 * np.pi / 3.0  # sphere of R = 1, ρ = 1
INERTIA = 0.4 * MASS


def random_tree(n: int, seed: int, centre: tuple[float, float, float], spread: float = 0.0) -> np.ndarray:
    """Centres of ``n`` unit spheres forming a random tree: each new sphere touches one
    earlier sphere (gap ``spread``·U(0,1)) and overlaps none.  Like a ballistic
    aggregate: n − 1 contacts, so the contact impulses of a step are unique."""
    rng = np.random.default_rng(seed)
    x = [np.asarray(centre, float)]
    while len(x) < n:
        parent = x[rng.integers(len(x))]
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        cand = parent + (2.0 + spread * rng.uniform()) * d
        if all(np.linalg.norm(cand - y) > 2.0 + 1e-9 for y in x if y is not parent):
            if all(np.linalg.norm(cand - y) > 2.3 for y in x if y is not parent):
                x.append(cand)
    return np.array(x)


def column(n: int, x: float = 5.0, y: float = 5.0) -> np.ndarray:
    """``n`` unit spheres stacked on the floor, touching: z = 1, 3, 5, …"""
    return np.array([[x, y, 1.0 + 2.0 * k] for k in range(n)])


def twist_arm(w: float) -> dict:
    """``make_scene`` arguments (all but the law — μ_n = 0, the rest resisted, see
    :data:`TWIST_ARM_LAW` — and the time step :data:`TWIST_ARM_DT`) of an arm turning in
    the dissipation-free twist mode: a sphere pressed on the floor (external force 1)
    spins at ``w`` about the floor's normal and carries a second one, stuck to it at 45°,
    round on a circle of radius √2 R."""
    s = np.sqrt(2.0)
    return {
        "positions": [[5.0, 5.0, 1.0], [5.0 + s, 5.0, 1.0 + s]],
        "box": (10.0, 10.0),
        "velocities": [[0.0, 0.0, 0.0], [0.0, w * s, 0.0]],
        "angular_velocities": [[0.0, 0.0, w], [0.0, 0.0, w]],
        "external_force": [[0.0, 0.0, -1.0], [0.0, 0.0, 0.0]],
    }


#: Time step of :func:`twist_arm` [τ].
TWIST_ARM_DT = 0.05


#: ``ContactLaw`` arguments of :func:`twist_arm`.
TWIST_ARM_LAW = {"mu": 1.0, "mu_t": 1.0, "mu_n": 0.0, "f_coh": 1.0}


#: A 24-sphere compaction (TOML without [sweep]) that blocks in a few hundred τ: the
#: scene of the sweep and grid tests.
TINY_COMPACTION = """
[scene]
n_particles = 24
box = [7.0, 7.0]
seed = 3
[piston]
mass = 10.0
[solver]
iterations = 20
dtype = "float64"
[rest]
window = 20.0
max_time = 300.0
[output]
chunk = 100
series_every = 10
"""


#: configs/fit-small.toml cut to 40 spheres in 6R × 6R, K = 20, 2 deposits, a 100 τ horizon
#: (the piston's descent, before the collapse: there the outcome is smooth in μ_t, see
#: experiments/gradient_quality.py) — the fit tests' scene (``--set`` overrides).
SMALL_FIT = [
    "scene.n_particles=40",
    "scene.box=[6.0, 6.0]",
    "piston.mass=57.6",
    "solver.iterations=20",
    "fit.seeds=2",
    "fit.horizon=100.0",
    "fit.max_iterations=8",
]
