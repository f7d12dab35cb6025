"""Adapter between a cdjax scene and the independent Gauss–Seidel reference
(:mod:`reference_gs`): solve the same step both ways and compare the impulses.

Used by tests/test_solver.py and experiments/speed_vs_error.py (``--gs-check``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from reference_gs import gauss_seidel_step

import cdjax
from cdjax.model import with_solver


def reference_of(
    model: cdjax.Model, state: cdjax.State, tol: float = 1e-15, max_sweeps: int = 200_000
) -> dict[str, Any]:
    """One step of the scene solved by the NumPy reference (from zero impulses), with the
    model's law, walls and piston."""
    law = model.law
    piston = None
    if model.piston:
        piston = {
            "height": float(state.piston_height),
            "velocity": float(state.piston_velocity),
            "mass": 1.0 / float(model.piston_inv_mass),
            "load": float(model.piston_load),
        }
    return gauss_seidel_step(
        np.asarray(state.position),
        np.asarray(state.velocity),
        np.asarray(state.angular_velocity),
        np.asarray(model.radius),
        1.0 / np.asarray(model.inv_mass),
        1.0 / np.asarray(model.inv_inertia),
        np.asarray(model.external_force),
        np.asarray(model.external_torque),
        model.box,
        floor=model.floor,
        piston=piston,
        mu=float(law.mu),
        mu_t=float(law.mu_t),
        mu_n=float(law.mu_n),
        f_coh=float(law.f_coh),
        d_coh=float(law.d_coh),
        dt=float(model.solver.dt),
        beta=float(model.solver.overlap_correction),
        margin=model.solver.margin,
        tol=tol,
        max_sweeps=max_sweeps,
    )


def jacobi_errors(
    model: cdjax.Model,
    state: cdjax.State,
    ref: dict[str, Any],
    ks: tuple[int, ...],
    velocities: list[np.ndarray] | None = None,
) -> np.ndarray:
    """Largest contact force/couple error of one cdjax step at each K (warm-started from
    the state's impulses, as in a run), relative to the reference's largest force.
    ``velocities``, if given, receives each K's end-of-step sphere velocities."""
    scale = np.max(np.abs(ref["force"]))
    out = []
    for k in ks:
        new, _ = cdjax.advance(with_solver(model, iterations=k), state, 1)
        f = cdjax.contact_forces(model, new)
        if velocities is not None:
            velocities.append(np.asarray(new.velocity))
        valid = np.asarray(f.valid)
        keys = np.asarray(f.i)[valid] * (model.n_spheres + 2) + np.asarray(f.j)[valid]
        ref_keys = ref["i"] * (model.n_spheres + 2) + ref["j"]
        np.testing.assert_array_equal(keys, ref_keys)  # same contacts, same order
        err_f = np.max(np.abs(np.asarray(f.force)[valid] - ref["force"]))
        twist = np.asarray(f.torsion)[valid, None] * np.asarray(f.normal)[valid]
        couple = np.asarray(f.rolling)[valid] + twist
        err_m = np.max(np.abs(couple - ref["couple"]))
        out.append(max(err_f, err_m) / scale)
    return np.array(out)
