"""Compensated (two-float) positions: a coordinate held as ``hi + lo``.

In float32 a coordinate of 10 R has a spacing (ulp) of 9.5·10⁻⁷ R, so a body that moves
by less than that in a step does not move at all, and one that moves slowly moves in
steps of an ulp.  For a heavy body this is not a small error: a gap that is wrong by
one ulp asks the solver for a velocity ulp/dt, that is an impulse M·ulp/dt, and a piston
of 10⁵ sphere masses then carries 4 F instead of F (tests/test_stability.py).  Holding
each coordinate as the float32 pair ``hi + lo`` with the rounding remainder in ``lo``
(Knuth's two-sum) keeps the sum of the increments to ~4·10⁻¹⁴ relative per addition
(a pair of float32 holds ~48 bits); the gaps of the contact frame are then formed from
differences of ``hi`` (exact for nearby bodies) plus the difference of ``lo``.  What
remains is the rounding of a centre distance, ~2⁻²⁴·2R: the limit that
:func:`cdjax.params.check_float32_piston` enforces.  float64 needs none of it (its ulp
at 10⁵ R is 10⁻¹¹ R): its states hold no ``lo`` (``None``) and take the plain code path,
bit for bit.

The error-free transformations rely on IEEE round-to-nearest arithmetic evaluated as
written (XLA does not reassociate floating-point sums).
"""

from __future__ import annotations

import jax.numpy as jnp

Array = jnp.ndarray


def two_sum(a: Array, b: Array) -> tuple[Array, Array]:
    """``s = fl(a + b)`` and its rounding error ``e``, with ``a + b = s + e`` exactly."""
    s = a + b
    a_part = s - b
    b_part = s - a_part
    return s, (a - a_part) + (b - b_part)


def add(hi: Array, lo: Array, increment: Array) -> tuple[Array, Array]:
    """The pair ``(hi, lo) + increment``, renormalised (``|lo| ≤ ulp(hi)/2``)."""
    s, e = two_sum(hi, increment)
    total = s + (e + lo)
    return total, (e + lo) - (total - s)


def wrap_xy(hi: Array, lo: Array, box: tuple[float, float]) -> tuple[Array, Array]:
    """(N, 3) pairs with x and y mapped into [0, Lx) × [0, Ly) (z unchanged): the shift
    by a whole number of periods is added as an increment, so ``hi + lo`` is kept."""
    period = jnp.asarray(box, hi.dtype)
    shift = -period * jnp.floor(hi[:, :2] / period)
    xy_hi, xy_lo = add(hi[:, :2], lo[:, :2], shift)
    return (
        jnp.concatenate([xy_hi, hi[:, 2:]], axis=1),
        jnp.concatenate([xy_lo, lo[:, 2:]], axis=1),
    )


__all__ = ["add", "two_sum", "wrap_xy"]
