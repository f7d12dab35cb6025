"""The four contact laws of Bartels et al. (2005), as projections of trial impulses.

Each law is a pure function mapping a trial impulse (what the contact would need to
stick, or to keep its gap) onto the admissible set of the law.  All work at the level of
impulses (force × dt); thresholds scale with the excluded-volume impulse
Λ = (F_n + F_coh)·dt ≥ 0 (Eq. 1), so a contact that opens (Λ = 0) carries no friction.

The laws are *non-associated*: sliding, rolling and twisting never push a contact open
(the threshold depends on Λ but the projection does not change Λ).  The projections
have finite derivatives everywhere, kinks included: exactly at a kink the derivative is
the one-sided value of the sticking (inside) branch for the friction laws and of the
open branch (zero) for the normal law; no NaN at zero trial or zero threshold.
"""

from __future__ import annotations

import jax.numpy as jnp

Array = jnp.ndarray


def project_disk(trial: Array, radius: Array) -> Array:
    """Project 2-vectors ``trial`` (..., 2) radially onto the disk |p| ≤ radius.

    ``radius`` (...) ≥ 0 has the shape of ``trial`` without its last axis.
    """
    norm2 = jnp.sum(trial * trial, axis=-1)
    outside = norm2 > radius * radius
    safe_norm = jnp.sqrt(jnp.where(outside, norm2, 1.0))
    scale = jnp.where(outside, radius / safe_norm, 1.0)
    return trial * scale[..., None]


def normal_law(trial: Array) -> Array:
    """Eq. (1): the excluded-volume impulse Λ = F_exc·dt is non-negative.

    ``trial`` is the Λ that would make the end-of-step gap exactly zero; a negative value
    means the contact separates (Λ = 0; with cohesion the total normal force is then
    −F_coh while the gap is below d_coh).
    """
    return jnp.where(trial > 0.0, trial, 0.0)


def sliding_law(trial: Array, excluded: Array, mu: Array) -> Array:
    """Eq. (2), Coulomb friction with cohesion: |P_t| ≤ μ Λ.

    ``trial`` (..., 2) is the tangential impulse that would stop sliding (``excluded``
    has shape (...)); if it exceeds the threshold the contact slides and the impulse
    sits on the threshold, opposite to the sliding velocity (radial projection, exact
    for an isotropic local block).
    """
    return project_disk(trial, mu * excluded)


def torsion_law(trial: Array, excluded: Array, mu_n: Array, r_eff: Array) -> Array:
    """Eq. (3), torsion friction: |M_n| ≤ μ_n Λ r_eff (couple about the normal)."""
    limit = mu_n * excluded * r_eff
    return jnp.where(trial > limit, limit, jnp.where(trial < -limit, -limit, trial))


def rolling_law(trial: Array, excluded: Array, mu_t: Array, r_eff: Array) -> Array:
    """Eq. (4), rolling friction: |M_t| ≤ μ_t Λ r_eff (couple in the tangent plane)."""
    return project_disk(trial, mu_t * excluded * r_eff)
