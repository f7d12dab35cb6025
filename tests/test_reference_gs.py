"""Tests of the independent dense Gauss-Seidel reference solver."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from reference_gs import gauss_seidel_step

R = 1.0
M = 4.0 * np.pi / 3.0
INERTIA = 0.4 * M
BIG_BOX = (1000.0, 1000.0)
DT = 1e-3


def _single_on_floor(f_ext: list[float], **kw: Any) -> dict[str, Any]:
    params: dict[str, Any] = {
        "floor": True,
        "piston": None,
        "mu": 0.3,
        "mu_t": 10.0,
        "mu_n": 10.0,
        "f_coh": 0.0,
        "d_coh": 0.0,
        "dt": DT,
        "beta": 0.2,
        "margin": 0.1,
    }
    params.update(kw)
    return gauss_seidel_step(
        [[0.0, 0.0, 1.0]],
        np.zeros((1, 3)),
        np.zeros((1, 3)),
        [R],
        [M],
        [INERTIA],
        [f_ext],
        np.zeros((1, 3)),
        BIG_BOX,
        **params,
    )


def _relative_velocities(
    out: dict[str, Any], x: np.ndarray, radius: np.ndarray, piston_v: float
) -> tuple[np.ndarray, np.ndarray]:
    """World-frame contact-point and angular relative velocities (j w.r.t. i)."""
    n_sph = x.shape[0]
    u = np.zeros((len(out["i"]), 3))
    om = np.zeros((len(out["i"]), 3))
    for c, (i, j) in enumerate(zip(out["i"], out["j"], strict=True)):
        n, g = out["normal"][c], out["gap"][c]
        r_i = (radius[i] + 0.5 * g) * n
        vi = out["v"][i] + np.cross(out["w"][i], r_i)
        if j < n_sph:
            r_j = -(radius[j] + 0.5 * g) * n
            vj = out["v"][j] + np.cross(out["w"][j], r_j)
            wj = out["w"][j]
        else:
            vj = np.array([0.0, 0.0, piston_v if j == n_sph + 1 else 0.0])
            wj = np.zeros(3)
        u[c] = vj - vi
        om[c] = wj - out["w"][i]
    return u, om


def test_single_sphere_rests_on_floor() -> None:
    out = _single_on_floor([0.0, 0.0, -5.0])
    assert out["converged"]
    assert list(out["i"]) == [0] and list(out["j"]) == [1]
    np.testing.assert_allclose(out["normal_force"], [5.0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(out["force"], [[0.0, 0.0, -5.0]], atol=1e-10)
    np.testing.assert_allclose(out["couple"], 0.0, atol=1e-12)
    assert abs(out["v"][0, 2]) < 1e-12
    np.testing.assert_allclose(out["w"], 0.0, atol=1e-12)


def test_single_sphere_with_cohesion() -> None:
    out = _single_on_floor([0.0, 0.0, -5.0], f_coh=1.0, d_coh=0.05)
    assert out["converged"]
    np.testing.assert_allclose(out["normal_force"], [5.0], atol=1e-10)
    lam_over_dt = out["normal_force"][0] + 1.0
    assert abs(lam_over_dt - 6.0) < 1e-10
    assert abs(out["v"][0, 2]) < 1e-12


@pytest.mark.parametrize("f", [0.3, 0.7, 0.76, 1.2, 3.0])
def test_sphere_pushed_sideways(f: float) -> None:
    load, f_coh, mu = 2.0, 0.5, 0.3
    limit = mu * (load + f_coh)  # 0.75
    out = _single_on_floor([f, 0.0, -load], mu=mu, f_coh=f_coh, d_coh=0.05)
    assert out["converged"]
    np.testing.assert_allclose(out["normal_force"], [load], atol=1e-10)
    force = out["force"][0]  # on the floor
    assert abs(force[2] + load) < 1e-10 and abs(force[1]) < 1e-12
    np.testing.assert_allclose(out["w"], 0.0, atol=1e-10)  # rolling resisted
    if f < limit:
        # GS error ~ change/(1 - rate); the per-sweep stop test is on impulses
        assert abs(force[0] - f) < 1e-9
        np.testing.assert_allclose(out["v"], 0.0, atol=1e-12)
    else:
        assert abs(force[0] - limit) < 1e-9
        assert abs(out["v"][0, 0] - DT * (f - limit) / M) < 1e-12
    # rolling couple balances the friction torque about the centre
    torque_on_sphere = np.cross([0.0, 0.0, -R], -force) - out["couple"][0]
    np.testing.assert_allclose(torque_on_sphere, 0.0, atol=1e-9)


def test_column_between_floor_and_piston() -> None:
    load = 7.0
    x = np.array([[2.0, 3.0, 1.0], [2.0, 3.0, 3.0], [2.0, 3.0, 5.0]])
    piston = {"height": 6.0, "velocity": 0.0, "mass": 1000.0, "load": load}
    out = gauss_seidel_step(
        x,
        np.zeros((3, 3)),
        np.zeros((3, 3)),
        np.full(3, R),
        np.full(3, M),
        np.full(3, INERTIA),
        np.zeros((3, 3)),
        np.zeros((3, 3)),
        (10.0, 10.0),
        floor=True,
        piston=piston,
        mu=0.5,
        mu_t=0.1,
        mu_n=0.1,
        f_coh=0.0,
        d_coh=0.0,
        dt=DT,
        beta=0.2,
        margin=0.1,
        tol=1e-16,
    )
    # The heavy piston makes GS slow (rate ~ 1 - 1.4e-3): with the default
    # tol the forces are only right to ~1e-8 relative, hence tol=1e-16 here.
    assert out["converged"]
    assert list(zip(out["i"], out["j"], strict=True)) == [(0, 1), (0, 3), (1, 2), (2, 4)]
    np.testing.assert_allclose(out["normal_force"], load, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out["v"], 0.0, atol=1e-12)
    assert abs(out["piston_velocity"]) < 1e-12


def test_momentum_conservation_free_cluster() -> None:
    rng = np.random.default_rng(3)
    base = 2.0 * np.array(
        [[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0], [0.5, np.sqrt(3) / 6, np.sqrt(2 / 3)]]
    )
    x = base + np.array([40.0, 55.0, 10.0]) + 0.01 * rng.standard_normal((4, 3))
    radius = np.full(4, R)
    mass = rng.uniform(1.0, 5.0, 4)
    inertia = rng.uniform(0.3, 2.0, 4)
    v = rng.standard_normal((4, 3))
    w = rng.standard_normal((4, 3))
    out = gauss_seidel_step(
        x,
        v,
        w,
        radius,
        mass,
        inertia,
        np.zeros((4, 3)),
        np.zeros((4, 3)),
        (100.0, 100.0),
        floor=False,
        piston=None,
        mu=0.4,
        mu_t=0.2,
        mu_n=0.1,
        f_coh=3.0,
        d_coh=0.02,
        dt=DT,
        beta=0.2,
        margin=0.05,
    )
    assert out["converged"]
    assert len(out["i"]) == 6 and np.any(out["gap"] < 0)
    assert np.max(np.abs(out["force"])) > 1.0  # impulses are not trivial

    def momenta(vv: np.ndarray, ww: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lin = (mass[:, None] * vv).sum(axis=0)
        ang = (np.cross(x, mass[:, None] * vv) + inertia[:, None] * ww).sum(axis=0)
        return lin, ang

    lin0, ang0 = momenta(v, w)
    lin1, ang1 = momenta(out["v"], out["w"])
    np.testing.assert_allclose(lin1, lin0, rtol=0, atol=1e-10)
    np.testing.assert_allclose(ang1, ang0, rtol=0, atol=1e-10 * (1 + np.abs(ang0).max()))


def test_laws_hold_on_random_pile() -> None:
    """Check every contact law in the world frame on a periodic pile with walls."""
    rng = np.random.default_rng(7)
    box = (4.0, 4.0)
    x = np.array(
        [
            [0.0, 0.0, 0.5],
            [1.0, 0.1, 0.49],
            [3.07, 0.02, 0.44],  # 2 <-> 0 across x boundary
            [0.5, 0.0, 1.35],
            [0.3, 0.9, 0.5],
        ]
    )
    radius = np.array([0.5, 0.5, 0.45, 0.5, 0.5])
    n_sph = len(x)
    mass = rng.uniform(0.5, 2.0, n_sph)
    inertia = 0.4 * mass * radius**2
    v = 0.3 * rng.standard_normal((n_sph, 3))
    w = 0.3 * rng.standard_normal((n_sph, 3))
    f_ext = rng.standard_normal((n_sph, 3)) + np.array([0.0, 0.0, -9.8]) * mass[:, None]
    t_ext = 0.1 * rng.standard_normal((n_sph, 3))
    piston = {"height": 1.84, "velocity": -0.1, "mass": 3.0, "load": 5.0}
    mu, mu_t, mu_n, f_coh, dt, beta = 0.5, 0.05, 0.08, 0.7, 0.01, 0.2
    out = gauss_seidel_step(
        x,
        v,
        w,
        radius,
        mass,
        inertia,
        f_ext,
        t_ext,
        box,
        floor=True,
        piston=piston,
        mu=mu,
        mu_t=mu_t,
        mu_n=mu_n,
        f_coh=f_coh,
        d_coh=0.03,
        dt=dt,
        beta=beta,
        margin=0.1,
    )
    assert out["converged"]
    keys = out["i"] * (n_sph + 2) + out["j"]
    assert np.all(np.diff(keys) > 0)
    assert (0, 2) in set(zip(out["i"].tolist(), out["j"].tolist(), strict=True))
    assert n_sph + 1 in out["j"] and n_sph in out["j"]

    u, om = _relative_velocities(out, x, radius, out["piston_velocity"])
    n = out["normal"]
    g = out["gap"]
    p_coh = np.where(g < 0.03, f_coh * dt, 0.0)
    lam = out["normal_force"] * dt + p_coh
    assert np.all(lam >= -1e-14) and np.any(lam > 1e-6)
    target = -(np.maximum(g, 0) + beta * np.minimum(g, 0)) / dt
    u_n = np.einsum("cd,cd->c", u, n)
    tol = 1e-8
    assert np.all(u_n - target >= -tol)
    assert np.all(np.abs(lam * (u_n - target)) < tol)

    imp = out["force"] * dt
    p_t = imp - np.einsum("cd,cd->c", imp, n)[:, None] * n
    u_t = u - u_n[:, None] * n
    cpl = out["couple"] * dt
    m_n = np.einsum("cd,cd->c", cpl, n)
    m_t = cpl - m_n[:, None] * n
    om_n = np.einsum("cd,cd->c", om, n)
    om_t = om - om_n[:, None] * n
    r_eff = np.array(
        [
            radius[i] * radius[j] / (radius[i] + radius[j]) if j < n_sph else radius[i]
            for i, j in zip(out["i"], out["j"], strict=True)
        ]
    )
    # normal component of the linear impulse is exactly Lambda - P_coh
    np.testing.assert_allclose(np.einsum("cd,cd->c", imp, n), lam - p_coh, atol=1e-14)

    def check_disk(p: np.ndarray, vel: np.ndarray, bound: np.ndarray) -> None:
        for pc, vc, bc in zip(p, vel, bound, strict=True):
            pn = np.linalg.norm(pc)
            assert pn <= bc * (1 + 1e-12) + 1e-15
            if pn < bc * (1 - 1e-9):
                assert np.linalg.norm(vc) < tol
            elif bc > 0:
                # vel anti-parallel to p: vel = -alpha p, alpha >= 0
                assert np.linalg.norm(vc - np.dot(vc, pc) / pn**2 * pc) < tol
                assert np.dot(vc, pc) <= tol * pn

    check_disk(p_t, u_t, mu * lam)
    check_disk(m_t, om_t, mu_t * lam * r_eff)
    check_disk(m_n[:, None], om_n[:, None], mu_n * lam * r_eff)
    # at least one loaded contact slides and one sticks, so the test is not vacuous
    loaded = lam > 1e-6
    ratio = np.linalg.norm(p_t, axis=1)[loaded] / (mu * lam[loaded])
    assert np.any(ratio > 1 - 1e-9) and np.any(ratio < 0.9)
    assert np.any(np.linalg.norm(u_t, axis=1)[loaded] > 1e-3)


def test_no_contacts_gives_free_velocities() -> None:
    out = gauss_seidel_step(
        [[0.0, 0.0, 5.0]],
        [[1.0, 2.0, 3.0]],
        [[0.1, 0.2, 0.3]],
        [R],
        [M],
        [INERTIA],
        [[0.0, 0.0, -M]],
        [[0.0, 0.0, INERTIA]],
        BIG_BOX,
        floor=True,
        piston=None,
        mu=0.3,
        mu_t=0.1,
        mu_n=0.1,
        f_coh=0.0,
        d_coh=0.0,
        dt=DT,
        beta=0.2,
        margin=0.1,
    )
    assert out["converged"] and out["sweeps"] == 0 and len(out["i"]) == 0
    np.testing.assert_allclose(out["v"], [[1.0, 2.0, 3.0 - DT]], atol=1e-15)
    np.testing.assert_allclose(out["w"], [[0.1, 0.2, 0.3 + DT]], atol=1e-15)


def test_zero_coefficients_give_zero_tangential_impulses() -> None:
    out = _single_on_floor([1.0, 0.5, -2.0], mu=0.0, mu_t=0.0, mu_n=0.0)
    assert out["converged"]
    np.testing.assert_allclose(out["force"], [[0.0, 0.0, -2.0]], atol=1e-12)
    np.testing.assert_allclose(out["couple"], 0.0, atol=1e-15)
    np.testing.assert_allclose(out["v"][0], [DT / M, 0.5 * DT / M, 0.0], atol=1e-15)
