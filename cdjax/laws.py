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

Smoothed friction laws (for derivatives, :mod:`cdjax.derivatives`): with a temperature
``smoothing`` s > 0 the radial projection p ↦ p·min(1, r/|p|) becomes
p ↦ p·r/(r^q + |p|^q)^(1/q), q = 1/s: a smooth saturation that is still admissible
(|p| ≤ r) and dissipative, differs from the exact law only near the threshold
(|p| ≈ r, where it slips by at most a factor 2^(−s)), and tends to it as s → 0.
s = 0 (the default) is the exact law of the paper, computed by the exact formula.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from cdjax.params import SlidingThreshold

Array = jnp.ndarray


def soft_saturation(norm2: Array, limit: Array, smoothing: float) -> Array:
    """The factor c = r/(r^q + |p|^q)^(1/q), q = 1/s, by which a trial of squared size
    ``norm2`` = |p|² is scaled onto the threshold ``limit`` = r ≥ 0 (smoothed law).

    Evaluated through the ratio x = min(|p|, r)/max(|p|, r) ∈ [0, 1] (no overflow for
    any q): c = 1/(1 + x^q)^(1/q) inside, x/(1 + x^q)^(1/q) outside the disk.  c = 1 at
    p = 0 and c = 0 at r = 0, as for the exact law, with finite derivatives everywhere
    (∂c/∂r = 1/|p| at r = 0, so a threshold that starts at zero can still be fitted).
    Needs s ≤ 1/2 (q ≥ 2) for a finite derivative at x = 0.
    """
    q = 1.0 / smoothing
    outside = norm2 >= limit * limit
    # each branch only sees safe values (a masked branch's derivative must stay finite)
    out_ok = outside & (norm2 > 0)
    in_ok = ~outside & (norm2 > 0)  # then limit > |p| > 0
    x_out = jnp.where(out_ok, limit / jnp.sqrt(jnp.where(out_ok, norm2, 1.0)), 0.0)
    x_in = jnp.where(in_ok, jnp.sqrt(jnp.where(in_ok, norm2, 1.0)) / jnp.where(in_ok, limit, 1.0), 0.0)
    x = jnp.where(outside, x_out, x_in)
    root = jnp.exp(smoothing * jnp.log1p(x**q))
    return jnp.where(outside, x, 1.0) / root


def project_disk(trial: Array, radius: Array, smoothing: float = 0.0) -> Array:
    """Project 2-vectors ``trial`` (..., 2) radially onto the disk |p| ≤ radius.

    ``radius`` (...) ≥ 0 has the shape of ``trial`` without its last axis.  With
    ``smoothing`` > 0 the smoothed projection (module docstring).
    """
    return trial * disk_scale(jnp.sum(trial * trial, axis=-1), radius, smoothing)[..., None]


def disk_scale(norm2: Array, radius: Array, smoothing: float = 0.0) -> Array:
    """The factor by which :func:`project_disk` scales a trial of squared size ``norm2``
    onto the disk of ``radius`` (1 inside; radius/|p| outside, or the smoothed factor).

    The solver applies it to the two components of a trial held as separate arrays.
    """
    if smoothing > 0:
        return soft_saturation(norm2, radius, smoothing)
    outside = norm2 > radius * radius
    safe_norm = jnp.sqrt(jnp.where(outside, norm2, 1.0))
    return jnp.where(outside, radius / safe_norm, 1.0)


def normal_law(trial: Array) -> Array:
    """Eq. (1): the excluded-volume impulse Λ = F_exc·dt is non-negative.

    ``trial`` is the Λ that would make the end-of-step gap exactly zero; a negative value
    means the contact separates (Λ = 0; with cohesion the total normal force is then
    −F_coh while the gap is below d_coh).
    """
    return jnp.where(trial > 0.0, trial, 0.0)


def sliding_law(trial: Array, excluded: Array, mu: Array, smoothing: float = 0.0) -> Array:
    """Eq. (2), Coulomb friction with cohesion: |P_t| ≤ μ Λ.

    ``trial`` (..., 2) is the tangential impulse that would stop sliding (``excluded``
    has shape (...)); if it exceeds the threshold the contact slides and the impulse
    sits on the threshold, opposite to the sliding velocity (radial projection, exact
    for an isotropic local block).
    """
    return project_disk(trial, mu * excluded, smoothing)


def torsion_law(trial: Array, excluded: Array, mu_n: Array, r_eff: Array, smoothing: float = 0.0) -> Array:
    """Eq. (3), torsion friction: |M_n| ≤ μ_n Λ r_eff (couple about the normal)."""
    limit = mu_n * excluded * r_eff
    if smoothing > 0:
        return trial * soft_saturation(trial * trial, limit, smoothing)
    return jnp.where(trial > limit, limit, jnp.where(trial < -limit, -limit, trial))


def rolling_law(trial: Array, excluded: Array, mu_t: Array, r_eff: Array, smoothing: float = 0.0) -> Array:
    """Eq. (4), rolling friction: |M_t| ≤ μ_t Λ r_eff (couple in the tangent plane)."""
    return project_disk(trial, mu_t * excluded * r_eff, smoothing)


def coulomb_load(excluded: Array, cohesion: Array | None, threshold: SlidingThreshold) -> Array:
    """The impulse that Eq. (2)'s limit multiplies by μ: Λ = (F_n + F_coh)·dt for
    :attr:`~cdjax.params.SlidingThreshold.COHESIVE` (the paper), max(Λ − P_coh, 0) =
    max(F_n, 0)·dt for :attr:`~cdjax.params.SlidingThreshold.COMPRESSIVE` (``cohesion``:
    the contact's cohesion impulse P_coh, ``None`` without cohesion)."""
    if threshold == SlidingThreshold.COHESIVE or cohesion is None:
        return excluded
    return jnp.maximum(excluded - cohesion, 0.0)


def carried_cohesion(cohesion: Array, f_coh: Array, dt: Array, smoothing: float = 0.0) -> Array:
    """Whether contacts whose recorded cohesion impulse is ``cohesion`` attracted in that
    step (bool; NumPy or JAX arrays): the exact law's impulse is 0 or F_coh·dt, so "> 0"
    (whatever dt was then); the smoothed switch's is never 0, so its midpoint, at least
    half of F_coh·dt.  The bond law's memory (:func:`cdjax.timestep.bonded`) and the rest
    criterion's "closed" (:mod:`cdjax.rest`) ask this one question."""
    if smoothing > 0:
        return cohesion >= 0.5 * f_coh * dt
    return cohesion > 0


def cohesion_switch(gap: Array, d_coh: Array, smoothing: float = 0.0) -> Array:
    """Eq. (1)'s cohesion: 1 while the gap is below d_coh, else 0 (dimensionless).

    With ``smoothing`` s > 0 a logistic step of width s·d_coh, 1/(1 + exp((g − d_coh)/(s·d_coh))),
    so that the outcome has a derivative with respect to d_coh (the exact step has none).
    """
    if smoothing > 0:
        return jax.nn.sigmoid((d_coh - gap) / (smoothing * d_coh))
    return jnp.where(gap < d_coh, 1.0, 0.0).astype(gap.dtype)
