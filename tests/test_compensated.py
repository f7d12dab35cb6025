"""Compensated (two-float) coordinates: sums of float32 increments as exact as float64's."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cdjax import compensated


def test_two_sum_is_error_free():
    rng = np.random.default_rng(0)
    a = rng.uniform(-100, 100, 1000).astype(np.float32)
    b = (rng.uniform(-1, 1, 1000) * 10.0 ** rng.uniform(-9, 1, 1000)).astype(np.float32)
    s, e = jax.jit(compensated.two_sum)(jnp.asarray(a), jnp.asarray(b))
    exact = a.astype(np.float64) + b.astype(np.float64)
    np.testing.assert_array_equal(np.asarray(s, np.float64) + np.asarray(e, np.float64), exact)


def test_many_small_steps_add_up_where_plain_float32_stands_still():
    """10⁴ steps of 3·10⁻⁸ R at a height of 10 R (below half an ulp, 4.8·10⁻⁷): plain
    float32 does not move (3·10⁻⁴ R short); the pair moves by the sum, to 10⁻⁹ R (a pair of
    float32 holds ~48 bits: 4·10⁻¹⁴ relative per addition)."""
    step = np.float32(3e-8)

    def run(carry, _):
        hi, lo, plain = carry
        hi, lo = compensated.add(hi, lo, step)
        return (hi, lo, plain + step), None

    start = jnp.float32(10.0)
    (hi, lo, plain), _ = jax.lax.scan(run, (start, jnp.float32(0.0), start), None, length=10_000)
    assert float(plain) == 10.0
    exact = 10.0 + 10_000 * float(step)
    assert abs(float(hi) + float(lo) - exact) < 1e-9
    assert abs(float(hi) - exact) <= 0.5 * float(np.spacing(np.float32(10.0)))


def test_wrapping_keeps_the_sum():
    """x, y shifted by whole periods (both ways), z untouched, hi + lo kept exactly."""
    hi = jnp.asarray([[-0.25, 12.5, 3.0], [11.999999, -24.5, 7.0]], jnp.float32)
    lo = jnp.asarray([[1e-9, -2e-9, 3e-9], [4e-9, 5e-9, -6e-9]], jnp.float32)
    whi, wlo = compensated.wrap_xy(hi, lo, (12.0, 12.0))
    total = np.asarray(whi, np.float64) + np.asarray(wlo, np.float64)
    before = np.asarray(hi, np.float64) + np.asarray(lo, np.float64)
    shift = before - total
    np.testing.assert_allclose(shift[:, :2] / 12.0, np.round(shift[:, :2] / 12.0), atol=1e-12)
    np.testing.assert_allclose(total[:, :2] % 12.0, before[:, :2] % 12.0, atol=1e-12)
    np.testing.assert_array_equal(total[:, 2], before[:, 2])
    assert np.all((np.asarray(whi)[:, :2] >= 0) & (np.asarray(whi)[:, :2] <= 12.0))
