"""Ballistic deposition: determinism, geometry of the capture rule, porosity."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cdjax import scene as scene_module
from cdjax.compaction import deposit_porosity
from cdjax.deposit import _deposit, ballistic_deposit


def min_image_distances(x: np.ndarray, box: tuple[float, float]) -> np.ndarray:
    d = x[:, None, :] - x[None, :, :]
    d[..., :2] -= np.asarray(box) * np.round(d[..., :2] / np.asarray(box))
    r = np.sqrt(np.sum(d * d, -1))
    np.fill_diagonal(r, np.inf)
    return r


def reference_deposit(drops: np.ndarray, box: tuple[float, float], rc: float) -> np.ndarray:
    """NumPy version of the documented rule, every placed sphere tested (no cell grid):
    fall from high above, first capture (centre distance rc to a sphere, or centre
    height rc − R above the floor), then move along the line of centres into contact."""
    box_a = np.asarray(box)
    placed = np.zeros((len(drops), 3))
    for k, xy in enumerate(drops):
        d = xy - placed[:k, :2]
        d -= box_a * np.round(d / box_a)
        rho2 = np.sum(d * d, -1)
        z = np.where(rho2 < rc * rc, placed[:k, 2] + np.sqrt(np.maximum(rc * rc - rho2, 0.0)), -np.inf)
        j = int(np.argmax(z)) if k else -1
        if k == 0 or z[j] <= rc - 1.0:
            new = np.array([xy[0], xy[1], 1.0])
        else:
            offset = np.array([d[j, 0], d[j, 1], z[j] - placed[j, 2]])
            new = placed[j] + 2.0 * offset / rc
            new[:2] = np.mod(new[:2], box_a)
        placed[k] = new
    return placed


@pytest.mark.parametrize(
    ("n", "box", "rc"),
    [(80, (10.0, 10.0), 3.0), (1015, (25.0, 25.0), 3.0), (300, (12.0, 7.0), 2.0), (100, (6.0, 6.0), 3.0)],
)
def test_deposit_matches_all_pairs_reference_of_the_rule(n, box, rc):
    """The cell-grid search finds the sphere the all-pairs search finds (also with fewer
    than three cells across, where the 3 × 3 columns wrap onto each other)."""
    key = jax.random.PRNGKey(7)
    x = np.asarray(ballistic_deposit(key, n, box, rc))
    drops = np.asarray(jax.random.uniform(key, (n, 2), dtype=x.dtype)) * np.asarray(box)
    np.testing.assert_allclose(x, reference_deposit(drops, box, rc), atol=1e-9)


def test_a_full_column_is_detected_and_the_deposit_redone():
    """A capacity too small for a column is reported (the deposit would miss spheres);
    the public function retries with more and returns the complete deposit."""
    box = jnp.asarray((25.0, 25.0))
    _, overflow = _deposit(jax.random.PRNGKey(0), 1015, (8, 8), 4, box, 3.0, 1.0)
    full, enough = _deposit(jax.random.PRNGKey(0), 1015, (8, 8), 128, box, 3.0, 1.0)
    assert bool(overflow) and not bool(enough)
    assert np.array_equal(
        np.asarray(full), np.asarray(ballistic_deposit(jax.random.PRNGKey(0), 1015, (25.0, 25.0)))
    )


def test_large_deposit_has_the_papers_density_and_no_overlap():
    """A 64 960-sphere deposit at the paper's areal density in a 200R × 200R box (seconds,
    O(N)): no overlaps, and in its bulk (10R < z < 50R) as dense as the paper's 25R × 25R
    deposits.  Its porosity from the highest sphere (Eq. 5) is *larger*: the top of 6 400
    columns reaches higher than that of 100 — a finite-size effect of the definition."""

    def bulk_solid_fraction(x: np.ndarray, side: float) -> float:
        inside = np.sum((x[:, 2] >= 10.0) & (x[:, 2] < 50.0))
        return float(inside * 4.0 / 3.0 * np.pi / (side * side * 40.0))

    box = (200.0, 200.0)
    x = np.asarray(ballistic_deposit(jax.random.PRNGKey(0), 64960, box, 3.0), float)
    gap, _, _ = scene_module._closest_pair(x, np.ones(len(x)), box, cutoff=2.0)
    assert gap > -1e-9
    assert np.all((x[:, :2] >= 0) & (x[:, :2] < 200.0)) and np.min(x[:, 2]) == pytest.approx(1.0)
    small = [
        np.asarray(ballistic_deposit(jax.random.PRNGKey(s), 1015, (25.0, 25.0)), float) for s in range(8)
    ]
    phi = [bulk_solid_fraction(y, 25.0) for y in small]
    assert abs(bulk_solid_fraction(x, 200.0) - np.mean(phi)) < 4 * np.std(phi) / np.sqrt(8)
    assert deposit_porosity(x, box) > max(deposit_porosity(y, (25.0, 25.0)) for y in small)


@pytest.mark.parametrize("rc", [2.0, 3.0])
def test_deposit_geometry(rc):
    """No overlaps; every sphere touches the sphere that captured it or the floor, so
    the deposit is a forest of trees rooted on the floor (N contacts in all)."""
    box = (12.0, 12.0)
    x = np.asarray(ballistic_deposit(jax.random.PRNGKey(1), 300, box, rc))
    r = min_image_distances(x, box)
    assert r.min() > 2.0 - 1e-9
    touching = r < 2.0 + 1e-9
    on_floor = np.abs(x[:, 2] - 1.0) < 1e-9
    assert np.all(touching.any(axis=1) | on_floor)
    assert touching.sum() // 2 + on_floor.sum() == len(x)  # a tree: one contact per sphere
    assert np.all((x[:, :2] >= 0) & (x[:, :2] < np.asarray(box)))


def test_deposit_is_deterministic_in_the_key():
    box = (25.0, 25.0)
    a = np.asarray(ballistic_deposit(jax.random.PRNGKey(3), 1015, box, 3.0))
    b = np.asarray(ballistic_deposit(jax.random.PRNGKey(3), 1015, box, 3.0))
    c = np.asarray(ballistic_deposit(jax.random.PRNGKey(4), 1015, box, 3.0))
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_paper_deposit_is_looser_than_every_compacted_state():
    """The paper's deposit (1015 spheres, 25R x 25R, r_capt = 3R) must be looser than the
    loosest blocked state of the paper (E(1,1) ≈ 82%).  A larger capture radius gives a
    looser deposit."""
    box = (25.0, 25.0)
    e3 = [
        deposit_porosity(np.asarray(ballistic_deposit(jax.random.PRNGKey(s), 1015, box, 3.0)), box)
        for s in range(4)
    ]
    e2 = [
        deposit_porosity(np.asarray(ballistic_deposit(jax.random.PRNGKey(s), 1015, box, 2.0)), box)
        for s in range(4)
    ]
    assert min(e3) > 0.86
    assert np.mean(e3) > np.mean(e2)
