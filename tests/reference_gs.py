"""Independent dense NumPy reference solver for one Moreau-Jean contact step.

This module is deliberately self-contained (plain NumPy, float64) and shares
no code with the ``cdjax`` engine.  It builds the contact problem explicitly:

* a diagonal generalized inverse-mass matrix over the free degrees of freedom
  (6 per sphere: linear then angular velocity; 1 for the piston, z only),
* a dense contact Jacobian ``H`` with 6 rows per contact, expressed in a local
  frame ``(n, t1, t2)``: normal, two sliding rows, torsion row, two rolling rows,
* the Delassus matrix ``W = H M^-1 H^T`` and the free relative velocity ``b``,

and then solves the (non-associated) frictional, torsional and rolling contact
laws with a projected nonlinear Gauss-Seidel iteration, sequential over the
contacts in key order ``i * (N + 2) + j``.

Conventions (body ``j`` is always the one with the larger index; ``j == N`` is
the fixed floor ``z = 0`` and ``j == N + 1`` the piston):

* ``n`` points from ``i`` towards ``j``; the contact point is ``l_i n`` from
  ``i``'s centre and ``-l_j n`` from ``j``'s centre, ``l = R + g / 2``.
* The impulse on ``j`` is ``P = (Lambda - P_coh) n + P_t`` (linear) and
  ``r_j x P + M`` (angular), ``M = M_n n + M_t``; body ``i`` gets the opposite
  linear impulse and ``r_i x (-P) - M``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def _tangent_frame(n: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Return two unit vectors ``t1, t2`` with ``(n, t1, t2)`` right-handed orthonormal."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = a - np.dot(a, n) * n
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    return t1, t2


def _project_disk(p: FloatArray, radius: float) -> FloatArray:
    """Radial projection of a 2-vector onto the disk of the given radius (>= 0)."""
    if radius <= 0.0:
        return np.zeros(2)
    norm = math.hypot(p[0], p[1])
    if norm <= radius:
        return p
    return p * (radius / norm)


def detect_contacts(
    x: FloatArray,
    radius: FloatArray,
    box: tuple[float, float],
    floor: bool,
    piston_height: float | None,
    margin: float,
) -> list[tuple[int, int, FloatArray, float]]:
    """Brute-force contact detection.

    Returns a list of ``(i, j, n, g)`` ordered by key ``i * (N + 2) + j``.
    Pairs use the minimum-image displacement in x and y.
    """
    n_spheres = x.shape[0]
    lx, ly = float(box[0]), float(box[1])
    contacts: list[tuple[int, int, FloatArray, float]] = []
    for i in range(n_spheres):
        for j in range(i + 1, n_spheres):
            d = x[j] - x[i]
            d[0] -= lx * np.round(d[0] / lx)
            d[1] -= ly * np.round(d[1] / ly)
            dist = float(np.linalg.norm(d))
            g = dist - radius[i] - radius[j]
            if g < margin:
                contacts.append((i, j, d / dist, g))
        if floor:
            g = float(x[i, 2] - radius[i])
            if g < margin:
                contacts.append((i, n_spheres, np.array([0.0, 0.0, -1.0]), g))
        if piston_height is not None:
            g = float(piston_height - x[i, 2] - radius[i])
            if g < margin:
                contacts.append((i, n_spheres + 1, np.array([0.0, 0.0, 1.0]), g))
    return contacts


def gauss_seidel_step(
    x: ArrayLike,
    v: ArrayLike,
    w: ArrayLike,
    radius: ArrayLike,
    mass: ArrayLike,
    inertia: ArrayLike,
    f_ext: ArrayLike,
    t_ext: ArrayLike,
    box: tuple[float, float],
    *,
    floor: bool,
    piston: dict[str, float] | None,
    mu: float,
    mu_t: float,
    mu_n: float,
    f_coh: float,
    d_coh: float,
    dt: float,
    beta: float,
    margin: float,
    tol: float = 1e-13,
    max_sweeps: int = 200000,
) -> dict[str, Any]:
    """Solve one Moreau-Jean step's contact problem by projected Gauss-Seidel.

    Args:
        x, v, w: sphere positions, velocities, angular velocities, shape (N, 3).
        radius, mass, inertia: per-sphere radius, mass, scalar moment of inertia
            (shape (N,) or scalars).
        f_ext, t_ext: external force and torque on each sphere, shape (N, 3).
        box: periodic lengths ``(Lx, Ly)``; z is open.
        floor: whether the fixed plane ``z = 0`` is present.
        piston: ``None`` or ``{"height", "velocity", "mass", "load"}``; the
            piston is pushed down by the force ``-load * z``.
        mu, mu_t, mu_n: sliding, rolling and torsion friction coefficients.
        f_coh, d_coh: cohesive force and range (active when ``g < d_coh``).
        dt: time step.
        beta: penetration correction factor for negative gaps.
        margin: detection distance; contacts with ``g < margin`` are kept.
        tol: convergence tolerance on the largest impulse change in a sweep,
            relative to ``1 + max|p|``.
        max_sweeps: iteration cap.

    Returns:
        Dict with ``i``, ``j`` (C,), ``force`` (C, 3) on body ``j``,
        ``normal_force`` (C,), ``couple`` (C, 3), ``normal`` (C, 3), ``gap``
        (C,), end-of-step ``v`` and ``w`` (N, 3), ``piston_velocity`` (if a
        piston is present), ``sweeps`` and ``converged``.
    """
    x = np.array(x, dtype=np.float64).reshape(-1, 3)
    n_spheres = x.shape[0]
    v = np.array(v, dtype=np.float64).reshape(n_spheres, 3)
    w = np.array(w, dtype=np.float64).reshape(n_spheres, 3)
    radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n_spheres,)).copy()
    mass = np.broadcast_to(np.asarray(mass, dtype=np.float64), (n_spheres,)).copy()
    inertia = np.broadcast_to(np.asarray(inertia, dtype=np.float64), (n_spheres,)).copy()
    f_ext = np.array(f_ext, dtype=np.float64).reshape(n_spheres, 3)
    t_ext = np.array(t_ext, dtype=np.float64).reshape(n_spheres, 3)

    # ---- generalized free velocities and inverse mass (diagonal) ----------
    n_dof = 6 * n_spheres + (1 if piston is not None else 0)
    minv = np.zeros(n_dof)
    q_free = np.zeros(n_dof)
    for k in range(n_spheres):
        minv[6 * k : 6 * k + 3] = 1.0 / mass[k]
        minv[6 * k + 3 : 6 * k + 6] = 1.0 / inertia[k]
        q_free[6 * k : 6 * k + 3] = v[k] + dt * f_ext[k] / mass[k]
        q_free[6 * k + 3 : 6 * k + 6] = w[k] + dt * t_ext[k] / inertia[k]
    piston_dof = 6 * n_spheres
    if piston is not None:
        minv[piston_dof] = 1.0 / float(piston["mass"])
        q_free[piston_dof] = float(piston["velocity"]) - dt * float(piston["load"]) / float(piston["mass"])

    contacts = detect_contacts(
        x,
        radius,
        box,
        floor,
        None if piston is None else float(piston["height"]),
        margin,
    )
    n_c = len(contacts)

    # ---- Jacobian (6 rows per contact) -----------------------------------
    h = np.zeros((6 * n_c, n_dof))
    frames = np.zeros((n_c, 3, 3))  # rows: n, t1, t2
    gaps = np.zeros(n_c)
    r_eff = np.zeros(n_c)
    p_coh = np.zeros(n_c)
    u_target = np.zeros(n_c)
    for c, (i, j, n, g) in enumerate(contacts):
        t1, t2 = _tangent_frame(n)
        frames[c] = np.stack([n, t1, t2])
        gaps[c] = g
        r_i = (radius[i] + 0.5 * g) * n
        is_sphere_j = j < n_spheres
        if is_sphere_j:
            r_j = -(radius[j] + 0.5 * g) * n
            r_eff[c] = radius[i] * radius[j] / (radius[i] + radius[j])
        else:
            r_j = np.zeros(3)
            r_eff[c] = radius[i]
        if f_coh > 0.0 and g < d_coh:
            p_coh[c] = f_coh * dt
        u_target[c] = -(max(g, 0.0) + beta * min(g, 0.0)) / dt
        for a, e in enumerate((n, t1, t2)):
            row = 6 * c + a
            # linear rows: u.e = e.v_j + (r_j x e).w_j - e.v_i - (r_i x e).w_i
            h[row, 6 * i : 6 * i + 3] = -e
            h[row, 6 * i + 3 : 6 * i + 6] = -np.cross(r_i, e)
            if is_sphere_j:
                h[row, 6 * j : 6 * j + 3] = e
                h[row, 6 * j + 3 : 6 * j + 6] = np.cross(r_j, e)
            elif j == n_spheres + 1:
                h[row, piston_dof] = e[2]
            # angular rows: omega.e = e.w_j - e.w_i
            row = 6 * c + 3 + a
            h[row, 6 * i + 3 : 6 * i + 6] = -e
            if is_sphere_j:
                h[row, 6 * j + 3 : 6 * j + 6] = e

    delassus = (h * minv) @ h.T
    # cohesion enters as a fixed negative normal impulse
    p_fixed = np.zeros(6 * n_c)
    p_fixed[0::6] = -p_coh
    b = h @ q_free + delassus @ p_fixed

    # ---- projected Gauss-Seidel ------------------------------------------
    p = np.zeros(6 * n_c)
    rows = [np.ascontiguousarray(delassus[6 * c : 6 * c + 6]) for c in range(n_c)]
    diag = np.diagonal(delassus).reshape(n_c, 6) if n_c else np.zeros((0, 6))
    inv_n = 1.0 / diag[:, 0]
    inv_t = 2.0 / (diag[:, 1] + diag[:, 2])  # mean of the two sliding entries
    inv_tor = 1.0 / diag[:, 3]
    inv_r = 2.0 / (diag[:, 4] + diag[:, 5])  # mean of the two rolling entries
    sweeps = 0
    converged = n_c == 0
    while not converged and sweeps < max_sweeps:
        p_old = p.copy()
        for c in range(n_c):
            k = 6 * c
            wc = rows[c]
            # normal: Lambda >= 0, u_n >= target, complementarity
            u_n = b[k] + wc[0] @ p
            lam = max(0.0, p[k] - (u_n - u_target[c]) * inv_n[c])
            p[k] = lam
            # sliding: disk of radius mu * Lambda (new Lambda), radial projection
            u_t = b[k + 1 : k + 3] + wc[1:3] @ p
            p[k + 1 : k + 3] = _project_disk(p[k + 1 : k + 3] - u_t * inv_t[c], mu * lam)
            # torsion: interval of half-width mu_n * Lambda * r_eff
            om_n = b[k + 3] + wc[3] @ p
            bound = mu_n * lam * r_eff[c]
            p[k + 3] = min(bound, max(-bound, p[k + 3] - om_n * inv_tor[c]))
            # rolling: disk of radius mu_t * Lambda * r_eff
            om_t = b[k + 4 : k + 6] + wc[4:6] @ p
            p[k + 4 : k + 6] = _project_disk(p[k + 4 : k + 6] - om_t * inv_r[c], mu_t * lam * r_eff[c])
        sweeps += 1
        change = float(np.max(np.abs(p - p_old)))
        converged = change < tol * (1.0 + float(np.max(np.abs(p))))

    # ---- outputs ------------------------------------------------------------
    p_total = p + p_fixed
    q_end = q_free + minv * (h.T @ p_total)
    pl = p_total.reshape(n_c, 6)
    force = np.einsum("ca,cad->cd", pl[:, 0:3], frames) / dt
    couple = np.einsum("ca,cad->cd", pl[:, 3:6], frames) / dt
    q_sph = q_end[: 6 * n_spheres].reshape(n_spheres, 6)
    out: dict[str, Any] = {
        "i": np.array([c[0] for c in contacts], dtype=np.int64),
        "j": np.array([c[1] for c in contacts], dtype=np.int64),
        "force": force,
        "normal_force": pl[:, 0] / dt,
        "couple": couple,
        "normal": frames[:, 0, :].copy(),
        "gap": gaps,
        "v": q_sph[:, 0:3].copy(),
        "w": q_sph[:, 3:6].copy(),
        "sweeps": sweeps,
        "converged": bool(converged),
    }
    if piston is not None:
        out["piston_velocity"] = float(q_end[piston_dof])
    return out
