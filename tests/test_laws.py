"""Unit tests of the contact-law projections in :mod:`cdjax.laws`, values and derivatives."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cdjax import laws

ATOL = 1e-14


def _finite(tree: object) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(a)))) for a in jax.tree_util.tree_leaves(tree))


# --------------------------------------------------------------------------- values


def test_normal_law_values() -> None:
    trial = jnp.array([-2.0, -1e-300, -0.0, 0.0, 1e-300, 1.5])
    np.testing.assert_array_equal(laws.normal_law(trial), [0.0, 0.0, 0.0, 0.0, 1e-300, 1.5])


def test_sliding_law_inside_unchanged() -> None:
    trial = jnp.array([0.3, -0.4])  # |trial| = 0.5 < μΛ = 0.5·2 = 1
    np.testing.assert_array_equal(laws.sliding_law(trial, 2.0, 0.5), trial)


def test_sliding_law_on_threshold_unchanged() -> None:
    trial = jnp.array([0.6, 0.8])  # |trial| = 1 = μΛ exactly
    np.testing.assert_array_equal(laws.sliding_law(trial, 2.0, 0.5), trial)


def test_sliding_law_outside_projected_radially() -> None:
    trial = jnp.array([3.0, -4.0])  # |trial| = 5 > μΛ = 1
    p = laws.sliding_law(trial, 2.0, 0.5)
    np.testing.assert_allclose(p, [0.6, -0.8], rtol=0, atol=ATOL)
    np.testing.assert_allclose(jnp.linalg.norm(p), 1.0, rtol=1e-15)
    # direction preserved: parallel and same sense
    np.testing.assert_allclose(p[0] * trial[1] - p[1] * trial[0], 0.0, atol=ATOL)
    assert float(jnp.dot(p, trial)) > 0


def test_sliding_law_batched() -> None:
    trial = jnp.array([[0.3, 0.4], [3.0, 4.0], [0.0, 0.0], [-6.0, 8.0]])
    excluded = jnp.array([1.0, 1.0, 1.0, 4.0])
    mu = jnp.array([1.0, 0.5, 0.5, 0.25])
    expected = [[0.3, 0.4], [0.3, 0.4], [0.0, 0.0], [-0.6, 0.8]]
    np.testing.assert_allclose(laws.sliding_law(trial, excluded, mu), expected, rtol=0, atol=ATOL)


@pytest.mark.parametrize(("excluded", "mu"), [(0.0, 0.3), (2.0, 0.0), (0.0, 0.0)])
@pytest.mark.parametrize("trial", [(3.0, -4.0), (1e-150, 0.0), (0.0, 0.0)])
def test_sliding_law_zero_threshold_gives_zero(
    trial: tuple[float, float], excluded: float, mu: float
) -> None:
    p = laws.sliding_law(jnp.array(trial), excluded, mu)
    np.testing.assert_array_equal(p, [0.0, 0.0])


def test_torsion_law_clips_both_signs() -> None:
    # limit = μ_n Λ r_eff = 0.5 · 2 · 0.5 = 0.5
    trial = jnp.array([-0.9, -0.5, -0.2, 0.0, 0.2, 0.5, 0.9])
    np.testing.assert_array_equal(
        laws.torsion_law(trial, 2.0, 0.5, 0.5), [-0.5, -0.5, -0.2, 0.0, 0.2, 0.5, 0.5]
    )


@pytest.mark.parametrize(("excluded", "mu_n", "r_eff"), [(0.0, 0.5, 0.5), (2.0, 0.0, 0.5), (2.0, 0.5, 0.0)])
def test_torsion_law_zero_threshold_gives_zero(excluded: float, mu_n: float, r_eff: float) -> None:
    trial = jnp.array([-0.9, 0.0, 0.9])
    np.testing.assert_array_equal(np.abs(laws.torsion_law(trial, excluded, mu_n, r_eff)), [0.0, 0.0, 0.0])


def test_rolling_law_radius_is_mu_t_lambda_r_eff() -> None:
    # radius = μ_t Λ r_eff = 0.5 · 2 · 0.5 = 0.5
    inside = jnp.array([0.3, 0.1])
    np.testing.assert_array_equal(laws.rolling_law(inside, 2.0, 0.5, 0.5), inside)
    np.testing.assert_allclose(
        laws.rolling_law(jnp.array([-3.0, 4.0]), 2.0, 0.5, 0.5), [-0.3, 0.4], rtol=0, atol=ATOL
    )
    # same as sliding with μ = μ_t r_eff
    trial = jnp.array([[1.0, 2.0], [0.1, 0.0], [-5.0, 0.5]])
    np.testing.assert_allclose(
        laws.rolling_law(trial, jnp.array([1.0, 2.0, 3.0]), 0.3, 0.7),
        laws.sliding_law(trial, jnp.array([1.0, 2.0, 3.0]), 0.3 * 0.7),
        rtol=1e-15,
    )
    for zero in [(0.0, 0.5, 0.5), (2.0, 0.0, 0.5), (2.0, 0.5, 0.0)]:
        np.testing.assert_array_equal(laws.rolling_law(jnp.array([3.0, 4.0]), *zero), [0.0, 0.0])


# ------------------------------------------------------------- derivatives, each side


def test_normal_law_derivative_each_side() -> None:
    g = jax.grad(laws.normal_law)
    assert float(g(-0.5)) == 0.0
    assert float(g(0.5)) == 1.0


def test_sliding_law_jacobian_inside_is_identity() -> None:
    jac = jax.jacfwd(laws.sliding_law, argnums=(0, 1, 2))(jnp.array([0.3, -0.4]), 2.0, 0.5)
    np.testing.assert_array_equal(jac[0], np.eye(2))
    np.testing.assert_array_equal(jac[1], [0.0, 0.0])
    np.testing.assert_array_equal(jac[2], [0.0, 0.0])


def test_sliding_law_jacobian_outside() -> None:
    t = jnp.array([3.0, -4.0])
    lam, mu = 2.0, 0.5
    that = np.asarray(t) / 5.0
    for jacobian in (jax.jacfwd, jax.jacrev):
        j_t, j_lam, j_mu = jacobian(laws.sliding_law, argnums=(0, 1, 2))(t, lam, mu)
        # p = μΛ t/|t|:  dp/dt = μΛ/|t| (I − t̂t̂ᵀ),  dp/dΛ = μ t̂,  dp/dμ = Λ t̂
        np.testing.assert_allclose(j_t, mu * lam / 5.0 * (np.eye(2) - np.outer(that, that)), atol=ATOL)
        np.testing.assert_allclose(j_lam, mu * that, atol=ATOL)
        np.testing.assert_allclose(j_mu, lam * that, atol=ATOL)
    # d|p|/dμ = Λ, d|p|/dΛ = μ
    norm = lambda lam_, mu_: jnp.linalg.norm(laws.sliding_law(t, lam_, mu_))  # noqa: E731
    d_lam, d_mu = jax.grad(norm, argnums=(0, 1))(lam, mu)
    np.testing.assert_allclose([d_lam, d_mu], [mu, lam], rtol=1e-15)


def test_torsion_law_derivative_each_side() -> None:
    grad = jax.grad(laws.torsion_law, argnums=(0, 1, 2, 3))
    lam, mu_n, r_eff = 2.0, 0.5, 0.5  # limit 0.5
    np.testing.assert_array_equal(grad(0.2, lam, mu_n, r_eff), [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(grad(-0.2, lam, mu_n, r_eff), [1.0, 0.0, 0.0, 0.0])
    # outside: M = ±μ_n Λ r_eff
    np.testing.assert_allclose(grad(0.9, lam, mu_n, r_eff), [0.0, mu_n * r_eff, lam * r_eff, mu_n * lam])
    np.testing.assert_allclose(grad(-0.9, lam, mu_n, r_eff), [0.0, -mu_n * r_eff, -lam * r_eff, -mu_n * lam])


def test_rolling_law_jacobian_each_side() -> None:
    lam, mu_t, r_eff = 2.0, 0.5, 0.5  # radius 0.5
    jac = jax.jacfwd(laws.rolling_law, argnums=(0, 1, 2, 3))
    inside = jac(jnp.array([0.3, 0.1]), lam, mu_t, r_eff)
    np.testing.assert_array_equal(inside[0], np.eye(2))
    for k in (1, 2, 3):
        np.testing.assert_array_equal(inside[k], [0.0, 0.0])
    t = jnp.array([-3.0, 4.0])
    that = np.asarray(t) / 5.0
    j_t, j_lam, j_mu, j_r = jac(t, lam, mu_t, r_eff)
    np.testing.assert_allclose(j_t, mu_t * lam * r_eff / 5.0 * (np.eye(2) - np.outer(that, that)), atol=ATOL)
    np.testing.assert_allclose(j_lam, mu_t * r_eff * that, atol=ATOL)
    np.testing.assert_allclose(j_mu, lam * r_eff * that, atol=ATOL)
    np.testing.assert_allclose(j_r, mu_t * lam * that, atol=ATOL)
    norm = lambda r_: jnp.linalg.norm(laws.rolling_law(t, lam, mu_t, r_))  # noqa: E731
    np.testing.assert_allclose(jax.grad(norm)(r_eff), mu_t * lam, rtol=1e-15)


# ------------------------------------------------------------------ derivatives, kinks

# (trial, Λ, coefficient) at the kinks of the disk laws: on the threshold, zero trial,
# zero Λ, zero coefficient, and combinations.
DISK_KINKS = [
    ((0.6, 0.8), 2.0, 0.5),  # exactly on the threshold |t| = μΛ
    ((0.0, 0.0), 2.0, 0.5),  # zero trial
    ((3.0, 4.0), 0.0, 0.5),  # Λ = 0 (open contact)
    ((3.0, 4.0), 2.0, 0.0),  # coefficient 0
    ((0.0, 0.0), 0.0, 0.5),  # zero trial and Λ = 0
    ((0.0, 0.0), 0.0, 0.0),  # everything zero
    ((1e-200, 0.0), 1e-200, 1.0),  # tiny, on the threshold
]


def _batched(jacobian: Callable, law: Callable, argnums: tuple[int, ...]) -> Callable:
    """jit(vmap(jacobian(law))): all kinks in one compiled call."""
    return jax.jit(jax.vmap(jacobian(law, argnums=argnums)))


def _columns(rows: list) -> list[jnp.ndarray]:
    return [jnp.array([r[k] for r in rows], dtype=jnp.float64) for k in range(len(rows[0]))]


def test_sliding_law_derivatives_finite_at_kinks() -> None:
    args = _columns(DISK_KINKS)
    for jacobian in (jax.jacfwd, jax.jacrev):
        jac = _batched(jacobian, laws.sliding_law, (0, 1, 2))(*args)
        assert _finite(jac), jac
        # a projection onto a disk never amplifies: |∂p/∂t| ≤ 1
        assert np.all(np.linalg.norm(np.asarray(jac[0]), 2, axis=(-2, -1)) <= 1.0 + 1e-12)
    squared = lambda t_, l_, m_: jnp.sum(laws.sliding_law(t_, l_, m_) ** 2)  # noqa: E731
    assert _finite(jax.jit(jax.vmap(jax.grad(squared, argnums=(0, 1, 2))))(*args))


def test_rolling_law_derivatives_finite_at_kinks() -> None:
    trial, excluded, mu = _columns(DISK_KINKS)
    for r in (0.5, 0.0):
        r_eff = jnp.full(excluded.shape, r)
        for jacobian in (jax.jacfwd, jax.jacrev):
            jac = _batched(jacobian, laws.rolling_law, (0, 1, 2, 3))(trial, excluded, mu, r_eff)
            assert _finite(jac), (r, jac)


TORSION_KINKS = [
    (0.5, 2.0, 0.5, 0.5),  # on the threshold, +
    (-0.5, 2.0, 0.5, 0.5),  # on the threshold, −
    (0.0, 2.0, 0.5, 0.5),  # zero trial
    (0.3, 0.0, 0.5, 0.5),  # Λ = 0
    (0.0, 0.0, 0.5, 0.5),  # zero trial, Λ = 0
    (0.3, 2.0, 0.0, 0.5),  # μ_n = 0
    (-0.3, 2.0, 0.5, 0.0),  # r_eff = 0
    (0.0, 0.0, 0.0, 0.0),  # everything zero
]


def test_torsion_law_derivatives_finite_at_kinks() -> None:
    args = _columns(TORSION_KINKS)
    g = _batched(jax.jacrev, laws.torsion_law, (0, 1, 2, 3))(*args)
    assert _finite(g), g
    assert _finite(_batched(jax.jacfwd, laws.torsion_law, (0, 1, 2, 3))(*args))
    # ∂M/∂trial lies between its one-sided values 0 and 1
    assert np.all((np.asarray(g[0]) >= 0.0) & (np.asarray(g[0]) <= 1.0)), g[0]


@pytest.mark.parametrize("trial", [0.0, -0.0])
def test_normal_law_derivative_finite_at_kink(trial: float) -> None:
    g = float(jax.grad(laws.normal_law)(trial))
    h = float(jax.jacfwd(laws.normal_law)(trial))
    assert np.isfinite(g) and np.isfinite(h)
    assert 0.0 <= g <= 1.0 and 0.0 <= h <= 1.0


@pytest.mark.parametrize("case", ["normal_at_zero", "torsion_on_threshold", "torsion_zero_trial_zero_lambda"])
def test_kink_derivatives_are_one_sided(case: str) -> None:
    if case == "normal_at_zero":
        assert float(jax.grad(laws.normal_law)(0.0)) in (0.0, 1.0)
        return
    lam, mu_n, r_eff = (2.0, 0.5, 0.5) if case == "torsion_on_threshold" else (0.0, 0.5, 0.5)
    trial = mu_n * lam * r_eff
    g = jax.grad(laws.torsion_law, argnums=(0, 1))(trial, lam, mu_n, r_eff)
    pair = (float(g[0]), float(g[1]))
    # inside (sticking) value, as sliding_law gives on its threshold, or the outside value
    assert pair in ((1.0, 0.0), (0.0, mu_n * r_eff))


# --- smoothed laws (cdjax.derivatives) ---------------------------------------------


@pytest.mark.parametrize("smoothing", [0.02, 0.1, 0.5])
def test_smoothed_disk_projection_is_admissible_and_close(smoothing: float) -> None:
    rng = np.random.default_rng(0)
    trial = jnp.asarray(rng.normal(size=(2000, 2)) * 2.0)
    radius = jnp.asarray(rng.uniform(0.0, 3.0, size=2000))
    soft = np.asarray(laws.project_disk(trial, radius, smoothing))
    hard = np.asarray(laws.project_disk(trial, radius))
    norm = np.linalg.norm(soft, axis=-1)
    assert np.all(norm <= np.asarray(radius) + 1e-12)  # still inside the disk
    # same direction as the trial, and never longer than the exact projection
    assert np.all(norm <= np.linalg.norm(hard, axis=-1) + 1e-12)
    cross = soft[:, 0] * np.asarray(trial)[:, 1] - soft[:, 1] * np.asarray(trial)[:, 0]
    assert np.allclose(cross, 0.0, atol=1e-12)
    # the largest shortening is the factor 2^(-s), at |p| = r
    ratio = norm / np.maximum(np.linalg.norm(hard, axis=-1), 1e-300)
    assert np.min(ratio[np.linalg.norm(hard, axis=-1) > 0]) >= 2.0**-smoothing - 1e-12


def test_smoothed_laws_tend_to_exact_laws() -> None:
    rng = np.random.default_rng(1)
    trial = jnp.asarray(rng.normal(size=(500, 2)))
    lam = jnp.asarray(rng.uniform(0.0, 2.0, size=500))
    hard = np.asarray(laws.sliding_law(trial, lam, 0.3))
    errors = [
        np.max(np.abs(np.asarray(laws.sliding_law(trial, lam, 0.3, s)) - hard)) for s in (0.1, 0.01, 0.001)
    ]
    assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-3
    t = jnp.asarray(rng.normal(size=500))
    hard_t = np.asarray(laws.torsion_law(t, lam, 0.3, 0.5))
    assert np.max(np.abs(np.asarray(laws.torsion_law(t, lam, 0.3, 0.5, 0.001)) - hard_t)) < 1e-3
    gap = jnp.linspace(-0.05, 0.1, 301)
    switch = np.asarray(laws.cohesion_switch(gap, 0.05, 0.001))
    exact = np.asarray(laws.cohesion_switch(gap, 0.05))
    assert np.array_equal(exact, (np.asarray(gap) < 0.05).astype(float))
    far = np.abs(np.asarray(gap) - 0.05) > 0.001
    assert np.allclose(switch[far], exact[far], atol=1e-6)


def test_smoothed_law_derivatives_finite_at_kinks() -> None:
    trial, excluded, mu = _columns(DISK_KINKS)
    sliding = lambda t_, l_, m_: laws.sliding_law(t_, l_, m_, 0.1)  # noqa: E731
    torsion = lambda t_, l_, m_, r_: laws.torsion_law(t_, l_, m_, r_, 0.1)  # noqa: E731
    for jacobian in (jax.jacfwd, jax.jacrev):
        assert _finite(_batched(jacobian, sliding, (0, 1, 2))(trial, excluded, mu))
        assert _finite(_batched(jacobian, torsion, (0, 1, 2, 3))(*_columns(TORSION_KINKS)))
    # a zero threshold still has a derivative (fitting can start from μ_t = 0)
    d_radius = jax.grad(lambda r: laws.project_disk(jnp.array([0.3, 0.4]), r, 0.1)[0])(0.0)
    assert float(d_radius) == pytest.approx(0.6)  # (0.3/0.5)
    g = jax.vmap(jax.grad(laws.cohesion_switch, argnums=(0, 1)), in_axes=(0, None, None))(
        jnp.asarray([0.0, 0.05, 0.1, -0.01]), 0.05, 0.1
    )
    assert _finite(g)
