"""Ballistic deposition: determinism, geometry of the capture rule, porosity."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from cdjax.compaction import deposit_porosity
from cdjax.deposit import ballistic_deposit


def min_image_distances(x: np.ndarray, box: tuple[float, float]) -> np.ndarray:
    d = x[:, None, :] - x[None, :, :]
    d[..., :2] -= np.asarray(box) * np.round(d[..., :2] / np.asarray(box))
    r = np.sqrt(np.sum(d * d, -1))
    np.fill_diagonal(r, np.inf)
    return r


def reference_deposit(drops: np.ndarray, box: tuple[float, float], rc: float) -> np.ndarray:
    """Plain-loop NumPy version of the documented rule: fall from high above, first
    capture (centre distance rc to a sphere, or centre height rc − R above the floor),
    then move along the line of centres into contact."""
    box_a = np.asarray(box)
    placed: list[np.ndarray] = []
    for xy in drops:
        best_z, best = rc - 1.0, None
        for p in placed:
            d = xy - p[:2]
            d -= box_a * np.round(d / box_a)
            rho2 = float(d @ d)
            if rho2 < rc * rc:
                z = p[2] + np.sqrt(rc * rc - rho2)
                if z > best_z:
                    best_z, best = z, (p, d)
        if best is None:
            new = np.array([xy[0], xy[1], 1.0])
        else:
            p, d = best
            offset = np.array([d[0], d[1], best_z - p[2]])
            new = p + 2.0 * offset / rc
            new[:2] = np.mod(new[:2], box_a)
        placed.append(new)
    return np.array(placed)


def test_deposit_matches_plain_reference_of_the_rule():
    key = jax.random.PRNGKey(7)
    box = (10.0, 10.0)
    x = np.asarray(ballistic_deposit(key, 80, box, 3.0))
    drops = np.asarray(jax.random.uniform(key, (80, 2), dtype=x.dtype)) * np.asarray(box)
    np.testing.assert_allclose(x, reference_deposit(drops, box, 3.0), atol=1e-9)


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
