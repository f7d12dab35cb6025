"""Projected Jacobi solver for the contact impulses of one Moreau–Jean step.

The unknowns per contact are, in the local frame (n, t1, t2):

* ``normal``: the excluded-volume impulse Λ = λ·dt ≥ 0 (Eq. 1); the total normal
  impulse on body j is (Λ − P_coh)·n with the cohesion impulse P_coh = F_coh·dt;
* ``sliding``: (P_t1, P_t2), the tangential impulse (Eq. 2);
* ``torsion``: M_n, couple about n (Eq. 3);
* ``rolling``: (M_t1, M_t2), couple in the tangent plane (Eq. 4).

Rows the model does not build (:class:`cdjax.params.Rows`) are ``None``.

Scheme (all contacts at once, K fixed iterations, warm started):

1. scatter the impulses to the bodies (``segment_sum``) and form the body velocities
   v = v_free + M⁻¹ Hᵀ p;
2. gather the relative velocities of every contact in its local frame;
3. update every contact with its own local block and project onto the laws:
   p ← proj_law(p − ω_r D⁻¹ (H v − target)).

Stabilisation — *mass splitting*: the local block D of a contact is the diagonal of
H_c M̃⁻¹ H_cᵀ in which every body's inverse mass and inertia are multiplied by its number
of contacts s_b (the body is split into s_b sub-bodies, one per contact).  By
Cauchy–Schwarz, D ≥ W (the Delassus matrix) for each body's contribution, so the linear
Jacobi map is a contraction for any relaxation ω_r in (0, 2), however many contacts a
body has and however different the masses (the piston is ~240 sphere masses, and tests
use 10⁵).  Plain Jacobi (s_b = 1) diverges on dense packings.  The off-diagonal
sliding–rolling coupling of a wall contact (and of unequal spheres) is left to the
iteration; the fixed point is unchanged since D only scales the step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from cdjax import laws
from cdjax._pytree import pytree_dataclass
from cdjax.contacts import ContactFrame
from cdjax.model import Model

Array = jnp.ndarray


@pytree_dataclass
class Impulses:
    """Contact impulses in the local frames (see module docstring); units F_coh·τ."""

    normal: Array
    sliding: Array | None
    torsion: Array | None
    rolling: Array | None


@pytree_dataclass
class LocalBlocks:
    """Diagonal local blocks (split inverse masses), one scalar per mode and contact.

    ``rotation`` serves torsion and rolling (both are s_i/I_i + s_j/I_j).  The ``inv_*``
    fields hold the reciprocals, computed once per step so that the Jacobi loop multiplies
    instead of dividing.
    """

    normal: Array
    sliding: Array
    rotation: Array
    inv_normal: Array
    inv_sliding: Array
    inv_rotation: Array


@pytree_dataclass
class Problem:
    """Everything the iteration needs that is fixed during one step.

    Attributes:
      frame: contact geometry.
      inv_mass6: (B, 6) per body inverse mass (3, linear) and inverse inertia (3).
      velocity6: (B, 6) free body velocities (linear, angular) before contact impulses.
      target: (C,) smallest admissible end-of-step normal velocity u_n, in R/τ.
      cohesion: (C,) fixed cohesion impulse F_coh·dt per contact (or ``None``).
      blocks: local blocks.
      valid: (C,) 1.0 for contact slots in use, 0.0 for empty ones.
      friction: (C,) 1.0 where the friction laws act, 0.0 at frictionless walls (or
        ``None``: everywhere).
    """

    frame: ContactFrame
    inv_mass6: Array
    velocity6: Array
    target: Array
    cohesion: Array | None
    blocks: LocalBlocks
    valid: Array
    friction: Array | None = None


@pytree_dataclass
class Residual:
    """How far the end-of-step velocities are from admissible, in R/τ.

    Per contact, the fixed-point residual D·(p − proj(p − D⁻¹(Hv − target))) of each
    mode: for a sticking mode this is its slip velocity, for a closed contact its normal
    velocity error; rotational modes are multiplied by r_eff (velocity at the edge of
    the contact).  ``max`` is the largest per-contact norm, ``rms`` the root mean square
    over contacts in use.
    """

    max: Array
    rms: Array


def contact_counts(frame: ContactFrame, n_bodies: int) -> Array:
    """Number of contacts of each body (B,), int32."""
    w = frame.valid.astype(jnp.int32)
    return jax.ops.segment_sum(w, frame.i, n_bodies) + jax.ops.segment_sum(w, frame.j, n_bodies)


def split_counts(frame: ContactFrame, n_bodies: int, enabled: bool = True) -> Array:
    """Number of contacts of each body (at least 1): the mass-splitting factor.

    With ``enabled=False`` every factor is 1 (plain Jacobi).
    """
    if not enabled:
        return jnp.ones((n_bodies,), jnp.int32)
    return jnp.maximum(contact_counts(frame, n_bodies), 1)


def local_blocks(frame: ContactFrame, inv_mass6: Array, split: Array) -> LocalBlocks:
    """Diagonal local blocks with mass splitting (see module docstring)."""
    f = frame
    inv_i = inv_mass6[f.i] * split[f.i, None].astype(inv_mass6.dtype)
    inv_j = inv_mass6[f.j] * split[f.j, None].astype(inv_mass6.dtype)
    n, t1, t2 = f.normal, f.tangent1, f.tangent2

    def lin(inv: Array, e: Array) -> Array:
        return jnp.sum(e * e * inv[:, :3], axis=-1)

    normal = lin(inv_i, n) + lin(inv_j, n)
    tangential = 0.5 * (lin(inv_i, t1) + lin(inv_i, t2) + lin(inv_j, t1) + lin(inv_j, t2))
    sliding = tangential + f.lever_i**2 * inv_i[:, 3] + f.lever_j**2 * inv_j[:, 3]
    rotation = inv_i[:, 3] + inv_j[:, 3]
    one = jnp.ones_like(normal)
    keep = f.valid
    normal = jnp.where(keep & (normal > 0), normal, one)
    sliding = jnp.where(keep & (sliding > 0), sliding, one)
    rotation = jnp.where(keep & (rotation > 0), rotation, one)
    return LocalBlocks(
        normal=normal,
        sliding=sliding,
        rotation=rotation,
        inv_normal=1.0 / normal,
        inv_sliding=1.0 / sliding,
        inv_rotation=1.0 / rotation,
    )


def world_impulses(problem: Problem, p: Impulses) -> tuple[Array, Array]:
    """Linear impulse P and couple M on body j of every contact, world frame (C, 3)."""
    f = problem.frame
    normal = p.normal if problem.cohesion is None else p.normal - problem.cohesion
    linear = normal[:, None] * f.normal
    couple = jnp.zeros_like(linear)
    if p.sliding is not None:
        linear = linear + p.sliding[:, 0:1] * f.tangent1 + p.sliding[:, 1:2] * f.tangent2
    if p.torsion is not None:
        couple = couple + p.torsion[:, None] * f.normal
    if p.rolling is not None:
        couple = couple + p.rolling[:, 0:1] * f.tangent1 + p.rolling[:, 1:2] * f.tangent2
    return linear, couple


def body_velocities(problem: Problem, p: Impulses) -> Array:
    """(B, 6) end-of-step body velocities for impulses ``p``: v_free + M⁻¹ Hᵀ p."""
    f = problem.frame
    linear, couple = world_impulses(problem, p)
    moment = jnp.cross(f.normal, linear)
    on_i = jnp.concatenate([-linear, -f.lever_i[:, None] * moment - couple], axis=1)
    on_j = jnp.concatenate([linear, -f.lever_j[:, None] * moment + couple], axis=1)
    total = jax.ops.segment_sum(
        jnp.concatenate([on_i, on_j]),
        jnp.concatenate([f.i, f.j]),
        problem.velocity6.shape[0],
    )
    return problem.velocity6 + problem.inv_mass6 * total


def relative_motion(frame: ContactFrame, v6: Array) -> tuple[Array, Array]:
    """Relative velocity of j w.r.t. i per contact, world frame: (u, ω), each (C, 3).

    u is the velocity of j's contact point relative to i's (R/τ), ω the relative
    angular velocity (1/τ); the contact point is the midpoint of the gap.
    """
    f = frame
    vi, vj = v6[f.i], v6[f.j]
    spin = f.lever_j[:, None] * vj[:, 3:] + f.lever_i[:, None] * vi[:, 3:]
    return vj[:, :3] - vi[:, :3] - jnp.cross(spin, f.normal), vj[:, 3:] - vi[:, 3:]


def relative_velocities(problem: Problem, v6: Array) -> tuple[Array, Array, Array, Array]:
    """Relative velocity of j w.r.t. i per contact, local frame.

    Returns (u_n, u_t (C,2), ω_n, ω_t (C,2)): normal and tangential velocity of the
    contact points, and normal and tangential relative angular velocity.
    """
    f = problem.frame
    u, omega = relative_motion(f, v6)

    def local(x: Array) -> tuple[Array, Array]:
        return jnp.sum(x * f.normal, -1), jnp.stack(
            [jnp.sum(x * f.tangent1, -1), jnp.sum(x * f.tangent2, -1)], axis=-1
        )

    u_n, u_t = local(u)
    w_n, w_t = local(omega)
    return u_n, u_t, w_n, w_t


def project(model: Model, problem: Problem, p: Impulses, v6: Array, relax: Array) -> Impulses:
    """One local update of every contact: p ← proj_law(p − ω_r D⁻¹ (H v − target))."""
    law = model.law
    b = problem.blocks
    keep = problem.valid
    r_eff = problem.frame.r_eff
    u_n, u_t, w_n, w_t = relative_velocities(problem, v6)
    lam = keep * laws.normal_law(p.normal - relax * (u_n - problem.target) * b.inv_normal)
    lam_f = lam if problem.friction is None else lam * problem.friction  # friction thresholds
    sliding = torsion = rolling = None
    if p.sliding is not None:
        trial = p.sliding - relax * u_t * b.inv_sliding[:, None]
        sliding = keep[:, None] * laws.sliding_law(trial, lam_f, law.mu, model.smoothing)
    if p.torsion is not None:
        trial = p.torsion - relax * w_n * b.inv_rotation
        torsion = keep * laws.torsion_law(trial, lam_f, law.mu_n, r_eff, model.smoothing)
    if p.rolling is not None:
        trial = p.rolling - relax * w_t * b.inv_rotation[:, None]
        rolling = keep[:, None] * laws.rolling_law(trial, lam_f, law.mu_t, r_eff, model.smoothing)
    return Impulses(normal=lam, sliding=sliding, torsion=torsion, rolling=rolling)


def residual(model: Model, problem: Problem, p: Impulses, v6: Array) -> Residual:
    """Fixed-point residual of ``p`` with end-of-step velocities ``v6`` (see Residual)."""
    nxt = project(model, problem, p, v6, jnp.asarray(1.0, v6.dtype))
    b = problem.blocks
    r_eff = problem.frame.r_eff
    sq = (b.normal * (p.normal - nxt.normal)) ** 2
    if p.sliding is not None:
        sq = sq + jnp.sum((b.sliding[:, None] * (p.sliding - nxt.sliding)) ** 2, -1)
    if p.torsion is not None:
        sq = sq + (r_eff * b.rotation * (p.torsion - nxt.torsion)) ** 2
    if p.rolling is not None:
        sq = sq + jnp.sum(((r_eff * b.rotation)[:, None] * (p.rolling - nxt.rolling)) ** 2, -1)
    sq = sq * problem.valid
    count = jnp.maximum(jnp.sum(problem.valid), 1.0)
    return Residual(max=jnp.sqrt(jnp.max(sq)), rms=jnp.sqrt(jnp.sum(sq) / count))


#: The solver variants (``Model.acceleration``).
ACCELERATIONS = ("none", "nesterov")


def _metric_dot(problem: Problem, a: Impulses, b: Impulses) -> Array:
    """Σ D·a·b over contacts and modes (the local blocks as metric; units of energy)."""
    blocks = problem.blocks
    total = jnp.sum(blocks.normal * a.normal * b.normal)
    if a.sliding is not None:
        total = total + jnp.sum(blocks.sliding[:, None] * a.sliding * b.sliding)
    if a.torsion is not None:
        total = total + jnp.sum(blocks.rotation * a.torsion * b.torsion)
    if a.rolling is not None:
        total = total + jnp.sum(blocks.rotation[:, None] * a.rolling * b.rolling)
    return total


def solve(model: Model, problem: Problem, warm: Impulses) -> tuple[Impulses, Array, Residual]:
    """K = ``model.iterations`` projected Jacobi iterations from the warm start.

    ``model.acceleration``:

    * ``"none"``: p ← proj(p − ω_r D⁻¹(H v(p) − target)), every contact at once;
    * ``"nesterov"``: the same sweep taken at an extrapolated point,
      p_{k+1} = sweep(y_k), y_{k+1} = p_{k+1} + β_k (p_{k+1} − p_k) with Nesterov's
      β_k = (θ_k − 1)/θ_{k+1}, θ_{k+1} = (1 + √(1 + 4θ_k²))/2, and the gradient restart of
      O'Donoghue & Candès (2015) — θ ← 1 (no momentum) whenever
      ⟨p_{k+1} − y_k, p_{k+1} − p_k⟩_D < 0, the step turned against the momentum — and
      a residual restart: also when the sweep's correction ‖p_{k+1} − y_k‖_D grew (the
      tangential modes' Jacobi map rotates, which momentum alone amplifies: measured on a
      chain with a heavy middle sphere, stuck at a 17% error without it).
      Same cost per iteration plus one reduction; the returned impulses are always a
      projected (admissible) iterate.  The contact law stays non-associated, so this
      is a heuristic acceleration of the fixed-point map, not a convex solver: its
      benefit is measured, not assumed (experiments/speed_vs_error.py).

    Returns the impulses, the end-of-step body velocities (B, 6) and the residual.
    """

    def sweep(p: Impulses) -> Impulses:
        return project(model, problem, p, body_velocities(problem, p), model.relaxation)

    if model.acceleration == "none":
        p = jax.lax.fori_loop(0, model.iterations, lambda _, q: sweep(q), warm)
    elif model.acceleration == "nesterov":
        tree_map = jax.tree_util.tree_map

        Carry = tuple[Impulses, Impulses, Array, Array]

        def accelerated(_: int, carry: Carry) -> Carry:
            p, y, theta, last = carry
            new = sweep(y)
            step_ = tree_map(jnp.subtract, new, p)
            moved = tree_map(jnp.subtract, new, y)  # the sweep's correction at y
            size = _metric_dot(problem, moved, moved)
            restart = (_metric_dot(problem, moved, step_) < 0) | (size > last)
            theta_next = 0.5 * (1.0 + jnp.sqrt(1.0 + 4.0 * theta**2))
            beta = jnp.where(restart, 0.0, (theta - 1.0) / theta_next)
            theta_next = jnp.where(restart, 1.0, theta_next)
            y_next = tree_map(lambda a, d: a + beta * d, new, step_)
            return new, y_next, theta_next, size

        one = jnp.ones((), problem.valid.dtype)
        start = (warm, warm, one, jnp.asarray(jnp.inf, one.dtype))
        p, _, _, _ = jax.lax.fori_loop(0, model.iterations, accelerated, start)
    else:
        raise ValueError(f"unknown acceleration {model.acceleration!r}; choose from {ACCELERATIONS}")
    v6 = body_velocities(problem, p)
    return p, v6, residual(model, problem, p, v6)
