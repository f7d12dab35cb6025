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
from cdjax.params import Acceleration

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


@pytree_dataclass
class Components:
    """Impulses with one (C,) array per scalar component, the iteration's layout.

    ``slide``, ``twist`` and ``roll`` are the sliding (t1, t2), torsion and rolling (t1,
    t2) parts of :class:`Impulses` (``None``: row not built).  XLA on a CPU fuses the
    arithmetic of separate 1-D arrays into vectorised loops; the same work on (C, 2)
    and (C, 3) arrays stacked and sliced costs 1.1–1.6× more per iteration
    (experiments/results/speed_vs_error/README.md, "Levers").
    """

    normal: Array
    slide: tuple[Array, Array] | None
    twist: Array | None
    roll: tuple[Array, Array] | None

    @classmethod
    def of(cls, p: Impulses) -> Components:
        def pair(x: Array | None) -> tuple[Array, Array] | None:
            return None if x is None else (x[:, 0], x[:, 1])

        return cls(normal=p.normal, slide=pair(p.sliding), twist=p.torsion, roll=pair(p.rolling))

    def impulses(self) -> Impulses:
        def stacked(x: tuple[Array, Array] | None) -> Array | None:
            return None if x is None else jnp.stack(x, axis=-1)

        return Impulses(
            normal=self.normal, sliding=stacked(self.slide), torsion=self.twist, rolling=stacked(self.roll)
        )


#: A contact frame as columns: (n, t1, t2), each vector as three (C,) arrays.
Axes = tuple[tuple[Array, Array, Array], tuple[Array, Array, Array], tuple[Array, Array, Array]]


def _axes(frame: ContactFrame) -> Axes:
    def columns(v: Array) -> tuple[Array, Array, Array]:
        return v[:, 0], v[:, 1], v[:, 2]

    return columns(frame.normal), columns(frame.tangent1), columns(frame.tangent2)


@pytree_dataclass
class _Iteration:
    """What every Jacobi sweep of one step reads, computed once per step.

    ``axes``: the frame vectors n, t1, t2, each as its three world components ((C,)
    arrays); ``gain_*``: ω_r D⁻¹ per mode; ``*_limit``: the friction thresholds per unit Λ
    (μ, μ_n r_eff, μ_t r_eff, zero at frictionless walls and empty slots; sliding's per
    unit max(Λ − P_coh, 0) under ``law.sliding_threshold = "compressive"``).
    """

    axes: Axes
    gain_normal: Array
    gain_sliding: Array
    gain_rotation: Array
    slide_limit: Array
    twist_limit: Array
    roll_limit: Array


def _iteration(model: Model, problem: Problem, relax: Array) -> _Iteration:
    f, b = problem.frame, problem.blocks
    law = model.law
    thresholds = problem.valid if problem.friction is None else problem.valid * problem.friction
    return _Iteration(
        axes=_axes(f),
        gain_normal=relax * b.inv_normal,
        gain_sliding=relax * b.inv_sliding,
        gain_rotation=relax * b.inv_rotation,
        slide_limit=law.mu * thresholds,
        twist_limit=law.mu_n * f.r_eff * thresholds,
        roll_limit=law.mu_t * f.r_eff * thresholds,
    )


def _dot3(a: tuple[Array, ...], b: tuple[Array, ...]) -> Array:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _add(a: Array | None, b: Array | None) -> Array | None:
    """a + b where ``None`` is zero (a row the model does not build)."""
    return b if a is None else a if b is None else a + b


def _world(axes: Axes, local: tuple[Array | None, ...], like: Array) -> list[Array]:
    """World components of Σ_m local[m]·axes[m] (``None`` terms left out; zeros if all are)."""
    out = []
    for k in range(3):
        terms = [axis[k] * c for axis, c in zip(axes, local, strict=True) if c is not None]
        out.append(sum(terms[1:], terms[0]) if terms else jnp.zeros_like(like))
    return out


def _body_velocities(problem: Problem, axes: Axes, p: Components) -> Array:
    """(B, 6) v_free + M⁻¹ Hᵀ p.

    In the local frame the impulse on j is L = (Λ − P_coh, P_t1, P_t2) and its moment
    about j's centre −l_j n × L = l_j (P_t2 t1 − P_t1 t2) (as n × t1 = t2, n × t2 = −t1);
    i receives −L and −l_i n × L; the couples M are ±(M_n, M_t1, M_t2).
    """
    f = problem.frame
    normal = p.normal if problem.cohesion is None else p.normal - problem.cohesion
    n, t1, t2 = axes
    twist = p.twist
    if p.slide is None:
        force = [n[k] * normal for k in range(3)]
        arm_j = arm_i = (None, None)
    else:
        s1, s2 = p.slide
        force = [n[k] * normal + t1[k] * s1 + t2[k] * s2 for k in range(3)]
        arm_j = (f.lever_j * s2, -f.lever_j * s1)
        arm_i = (f.lever_i * s2, -f.lever_i * s1)
    roll = (None, None) if p.roll is None else p.roll
    neg = (None, None) if p.roll is None else (-roll[0], -roll[1])
    # couple components (n, t1, t2) on j and on i: the moment of the force plus ±M
    on_j_local = (twist, _add(arm_j[0], roll[0]), _add(arm_j[1], roll[1]))
    on_i_local = (None if twist is None else -twist, _add(arm_i[0], neg[0]), _add(arm_i[1], neg[1]))
    on_j = [*force, *_world(axes, on_j_local, normal)]
    on_i = [*(-x for x in force), *_world(axes, on_i_local, normal)]
    total = jax.ops.segment_sum(
        jnp.concatenate([jnp.stack(on_j, -1), jnp.stack(on_i, -1)]),
        jnp.concatenate([f.j, f.i]),
        problem.velocity6.shape[0],
    )
    return problem.velocity6 + problem.inv_mass6 * total


def _sweep(model: Model, problem: Problem, it: _Iteration, p: Components, v6: Array) -> Components:
    """p ← proj_law(p − ω_r D⁻¹ (H v − target)) for every contact (Eqs. 1–4)."""
    f = problem.frame
    keep = problem.valid
    vi, vj = v6[f.i], v6[f.j]
    dv = tuple(vj[:, k] - vi[:, k] for k in range(3))
    n, t1, t2 = it.axes
    lam = keep * laws.normal_law(p.normal - it.gain_normal * (_dot3(n, dv) - problem.target))
    slide = twist = roll = None
    if p.slide is not None or p.roll is not None or p.twist is not None:
        # j's contact point relative to i's: Δv − s × n with s = l_j ω_j + l_i ω_i
        s = tuple(f.lever_j * vj[:, 3 + k] + f.lever_i * vi[:, 3 + k] for k in range(3))
        dw = tuple(vj[:, 3 + k] - vi[:, 3 + k] for k in range(3))
    if p.slide is not None:
        a = p.slide[0] - it.gain_sliding * (_dot3(t1, dv) - _dot3(t2, s))
        b = p.slide[1] - it.gain_sliding * (_dot3(t2, dv) + _dot3(t1, s))
        load = laws.coulomb_load(lam, problem.cohesion, model.law.sliding_threshold)
        scale = keep * laws.disk_scale(a * a + b * b, it.slide_limit * load, model.solver.smoothing)
        slide = (a * scale, b * scale)
    if p.twist is not None:
        trial = p.twist - it.gain_rotation * _dot3(n, dw)
        twist = keep * laws.torsion_law(trial, lam, it.twist_limit, 1.0, model.solver.smoothing)
    if p.roll is not None:
        a = p.roll[0] - it.gain_rotation * _dot3(t1, dw)
        b = p.roll[1] - it.gain_rotation * _dot3(t2, dw)
        scale = keep * laws.disk_scale(a * a + b * b, it.roll_limit * lam, model.solver.smoothing)
        roll = (a * scale, b * scale)
    return Components(normal=lam, slide=slide, twist=twist, roll=roll)


def body_velocities(problem: Problem, p: Impulses) -> Array:
    """(B, 6) end-of-step body velocities for impulses ``p``: v_free + M⁻¹ Hᵀ p."""
    return _body_velocities(problem, _axes(problem.frame), Components.of(p))


def relative_motion(frame: ContactFrame, v6: Array) -> tuple[Array, Array]:
    """Relative velocity of j w.r.t. i per contact, world frame: (u, ω), each (C, 3).

    u is the velocity of j's contact point relative to i's (R/τ), ω the relative
    angular velocity (1/τ); the contact point is the midpoint of the gap.
    """
    f = frame
    vi, vj = v6[f.i], v6[f.j]
    spin = f.lever_j[:, None] * vj[:, 3:] + f.lever_i[:, None] * vi[:, 3:]
    return vj[:, :3] - vi[:, :3] - jnp.cross(spin, f.normal), vj[:, 3:] - vi[:, 3:]


def project(model: Model, problem: Problem, p: Impulses, v6: Array, relax: Array) -> Impulses:
    """One local update of every contact: p ← proj_law(p − ω_r D⁻¹ (H v − target))."""
    it = _iteration(model, problem, relax)
    return _sweep(model, problem, it, Components.of(p), v6).impulses()


def _per_contact(problem: Problem, a: Components, b: Components) -> Array:
    """(C,) Σ over modes of D·a·b per contact (the local blocks as metric; energy units)."""
    blocks = problem.blocks
    total = blocks.normal * a.normal * b.normal
    if a.slide is not None:
        total = total + blocks.sliding * (a.slide[0] * b.slide[0] + a.slide[1] * b.slide[1])
    if a.twist is not None:
        total = total + blocks.rotation * a.twist * b.twist
    if a.roll is not None:
        total = total + blocks.rotation * (a.roll[0] * b.roll[0] + a.roll[1] * b.roll[1])
    return total


def residual(model: Model, problem: Problem, p: Impulses, v6: Array) -> Residual:
    """Fixed-point residual of ``p`` with end-of-step velocities ``v6`` (see Residual)."""
    c = Components.of(p)
    it = _iteration(model, problem, jnp.asarray(1.0, v6.dtype))
    change = jax.tree_util.tree_map(jnp.subtract, c, _sweep(model, problem, it, c, v6))
    blocks = problem.blocks
    r_eff = problem.frame.r_eff
    # D·change per mode, rotational modes at the contact's edge (× r_eff)
    weighted = Components(
        normal=blocks.normal * change.normal,
        slide=None if c.slide is None else tuple(blocks.sliding * x for x in change.slide),
        twist=None if c.twist is None else r_eff * blocks.rotation * change.twist,
        roll=None if c.roll is None else tuple(r_eff * blocks.rotation * x for x in change.roll),
    )
    sq = problem.valid * sum(x * x for x in jax.tree_util.tree_leaves(weighted))
    count = jnp.maximum(jnp.sum(problem.valid), 1.0)
    return Residual(max=jnp.sqrt(jnp.max(sq)), rms=jnp.sqrt(jnp.sum(sq) / count))


def solve(model: Model, problem: Problem, warm: Impulses) -> tuple[Impulses, Array, Residual]:
    """K = ``model.solver.iterations`` projected Jacobi iterations from the warm start.

    ``model.solver.acceleration`` (:class:`cdjax.params.Acceleration`):

    * ``NONE``: p ← proj(p − ω_r D⁻¹(H v(p) − target)), every contact at once;
    * ``NESTEROV``: the same sweep taken at an extrapolated point,
      p_{k+1} = sweep(y_k), y_{k+1} = p_{k+1} + β_k (p_{k+1} − p_k) with Nesterov's
      β_k = (θ_k − 1)/θ_{k+1}, θ_{k+1} = (1 + √(1 + 4θ_k²))/2, and the gradient restart of
      O'Donoghue & Candès (2015) — θ ← 1 (no momentum) whenever
      ⟨p_{k+1} − y_k, p_{k+1} − p_k⟩_D < 0, the step turned against the momentum — and
      a residual restart: also when the sweep's correction ‖p_{k+1} − y_k‖_D grew (the
      tangential modes' Jacobi map rotates, which momentum alone amplifies: measured on a
      chain with a heavy middle sphere, stuck at a 17% error without it) by more than its
      rounding, eps·‖p_{k+1} − y_k‖_D·‖y_k‖_D/4 (in float32 the correction of a slow solve
      is a difference of impulses 10³× larger: without this margin rounding restarted 22% of
      the iterations at μ = μ_t = μ_n = 100, leaving plain Jacobi's convergence).
      Same cost per iteration plus one reduction; the returned impulses are always a
      projected (admissible) iterate.  The contact law stays non-associated, so this
      is a heuristic acceleration of the fixed-point map, not a convex solver: its
      benefit is measured, not assumed (experiments/speed_vs_error.py).

    Returns the impulses, the end-of-step body velocities (B, 6) and the residual.
    """

    it = _iteration(model, problem, model.solver.relaxation)

    def sweep(p: Components) -> Components:
        return _sweep(model, problem, it, p, _body_velocities(problem, it.axes, p))

    tree_map = jax.tree_util.tree_map
    start = Components.of(warm)
    if model.solver.acceleration == Acceleration.NONE:
        p = jax.lax.fori_loop(0, model.solver.iterations, lambda _, q: sweep(q), start)
    elif model.solver.acceleration == Acceleration.NESTEROV:
        Carry = tuple[Components, Components, Array, Array]

        def accelerated(_: int, carry: Carry) -> Carry:
            p, y, theta, last = carry
            new = sweep(y)
            step_ = tree_map(jnp.subtract, new, p)
            moved = tree_map(jnp.subtract, new, y)  # the sweep's correction at y
            # the metric products in one reduction (a reduction is a pass of its own)
            size, along, scale = jnp.sum(
                jnp.stack(
                    [
                        _per_contact(problem, moved, moved),
                        _per_contact(problem, moved, step_),
                        _per_contact(problem, y, y),
                    ]
                ),
                axis=1,
            )
            # the correction is a small difference of impulses, rounded to ~eps·|y|: a growth
            # of ‖moved‖² within eps·‖moved‖·‖y‖/4 is taken for rounding, not a rotating
            # map.  The factor is measured, not a bound: 4 let a float32 pile at rest jitter
            # (per-sphere KE 1.5e-5 against 1e-6; test_stability), 1/4 does not and still
            # keeps μ = 100's momentum
            noise = 0.25 * jnp.finfo(size.dtype).eps * jnp.sqrt(size) * jnp.sqrt(scale)
            restart = (along < 0) | (size - last > noise)
            theta_next = 0.5 * (1.0 + jnp.sqrt(1.0 + 4.0 * theta**2))
            beta = jnp.where(restart, 0.0, (theta - 1.0) / theta_next)
            theta_next = jnp.where(restart, 1.0, theta_next)
            y_next = tree_map(lambda a, d: a + beta * d, new, step_)
            return new, y_next, theta_next, size

        one = jnp.ones((), problem.valid.dtype)
        p, _, _, _ = jax.lax.fori_loop(
            0, model.solver.iterations, accelerated, (start, start, one, jnp.asarray(jnp.inf, one.dtype))
        )
    else:
        raise ValueError(
            f"unknown acceleration {model.solver.acceleration!r}: build models with make_scene, which "
            "checks it (cdjax.params.Acceleration)"
        )
    v6 = _body_velocities(problem, it.axes, p)
    impulses = p.impulses()
    return impulses, v6, residual(model, problem, impulses, v6)
