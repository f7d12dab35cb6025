"""Batches of scenes: one compiled program, frozen scenes, shared buffers, sharding."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest
from multidevice import run_on_cpu_devices
from test_vmap import scene

import cdjax
from cdjax import batch, buffers
from cdjax._pytree import replace

PARAMS = [(0.0, 0.0, 0), (0.3, 0.1, 1), (1.0, 1.0, 2)]


def test_default_layout_and_buckets():
    """lax.map on CPU devices; a vmap chunk's size is devices · 2^k, capped at the batch."""
    assert batch.default_layout() is batch.Layout.MAP  # the test machine is a CPU
    assert [batch.bucket(a, 2, 36) for a in (0, 1, 2, 3, 5, 17, 33, 36)] == [2, 2, 2, 4, 8, 32, 36, 36]
    assert batch.bucket(3, 1, 3) == 3


def same_size_scenes():
    """Scenes of equal N (a batch needs equal shapes), different laws and deposits."""
    return [scene(mu_t, mu_n, n=10, tree_seed=20 + seed) for mu_t, mu_n, seed in PARAMS]


# the CPU's own layout in the default run, the accelerators' with the long checks
@pytest.mark.parametrize(
    "layout",
    [pytest.param(x, marks=pytest.mark.slow) if x is batch.Layout.VMAP else x for x in batch.Layout],
    ids=lambda x: x.value,
)
def test_batch_equals_separate_runs_with_per_scene_budgets(layout: batch.Layout):
    """Scenes differing in law and deposit, with different step budgets (one frozen),
    advanced as one batch, equal the same scenes advanced one by one — in both layouts
    (the GPU's vmap, tested here on the CPU: it runs only the scenes with steps left,
    in buckets of 2, then 1)."""
    scenes = same_size_scenes()
    models = [m for m, _ in scenes]
    states = buffers.share(models, [s for _, s in scenes])
    budgets = [60, 0, 35]
    out, infos = batch.advance(batch.stack(models), batch.stack(states), budgets, chunk=25, layout=layout)
    for k, ((m, _), s0) in enumerate(zip(scenes, states, strict=True)):
        single, single_info = cdjax.advance(m, s0, budgets[k], chunk=25)
        got = batch.take(out, k)
        np.testing.assert_allclose(np.asarray(got.position), np.asarray(single.position), atol=1e-12)
        np.testing.assert_allclose(
            np.asarray(got.angular_velocity), np.asarray(single.angular_velocity), atol=1e-10
        )
        assert int(got.step) == budgets[k]
        assert len(infos[k].piston_height) == budgets[k]
        np.testing.assert_allclose(infos[k].piston_height, np.asarray(single_info.piston_height), atol=1e-12)
    # the frozen scene did not change at all
    frozen = batch.take(out, 1)
    np.testing.assert_array_equal(np.asarray(frozen.position), np.asarray(states[1].position))


# with the long checks (CI runs them); tests/test_neighbors.py recovers a single run's overflow
@pytest.mark.slow
@pytest.mark.parametrize("tiny_neighbors", [True, False], ids=["contacts_and_pairs", "contacts_only"])
def test_batch_overflow_is_recovered_without_losing_contacts(
    tiny_neighbors: bool, monkeypatch: pytest.MonkeyPatch
):
    """Shared buffers that are far too small (4 contact slots, and 4 pair slots or the
    ample neighbour lists) overflow in every scene; the batch grows them and redoes the
    steps: the result equals a batch with ample buffers.  When only the contacts
    overflow, the neighbour lists are kept as they are."""
    scenes = same_size_scenes()
    models = [m for m, _ in scenes]
    ample = buffers.share(models, [s for _, s in scenes])
    tiny = []
    for m, s in zip(models, ample, strict=True):
        spec = s.neighbors.spec
        nb = cdjax.buffers.allocate_neighbors(
            m,
            s.position,
            s.piston_height,
            capacity=4,
            z_extent=spec.z_extent,
            cell_capacity=spec.cell_capacity,
        )
        tiny.append(
            replace(
                s,
                neighbors=nb if tiny_neighbors else s.neighbors,
                contacts=cdjax.model.empty_contact_set(4, m.rows, s.position.dtype, m.n_spheres),
            )
        )
    stacked_models = batch.stack(models)
    ref, _ = batch.advance(stacked_models, batch.stack(ample), [40, 40, 40], chunk=20)
    if not tiny_neighbors:  # the lists must not be re-allocated

        def no_reallocation(*args, **kwargs):
            raise AssertionError("neighbour lists re-allocated for a contact-buffer overflow")

        monkeypatch.setattr(buffers, "share", no_reallocation)
    got, infos = batch.advance(stacked_models, batch.stack(tiny), [40, 40, 40], chunk=20)
    assert got.contacts.capacity > 4 and got.neighbors.spec.capacity > 4
    np.testing.assert_allclose(np.asarray(got.position), np.asarray(ref.position), atol=1e-12)
    assert all(not np.any(i.overflow) for i in infos)  # only applied steps are reported


def test_balance_deals_active_scenes_evenly():
    active = np.array([True, True, True, False, False, False, True, False])
    order = batch.balance(active, 2)
    assert sorted(order.tolist()) == list(range(8))
    assert active[order[:4]].sum() == 2 and active[order[4:]].sum() == 2


def test_stack_names_the_difference():
    (m0, _), (m1, _) = scene(0.0, 0.0), scene(0.3, 0.0)
    m1 = replace(m1, rows=cdjax.Rows(rolling=False))
    with pytest.raises(ValueError, match="same rows"):
        batch.stack([m0, m1])


SHARDED = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, {tests!r})
    import numpy as np
    from test_batch import same_size_scenes
    from cdjax import batch, buffers
    scenes = same_size_scenes()
    models = [m for m, _ in scenes]
    states = batch.stack(buffers.share(models, [s for _, s in scenes]))
    models = batch.stack(models)
    budgets = [50, 20, 50]
    two, _ = batch.advance(models, states, budgets, chunk=25, mesh=batch.scene_mesh())
    one, _ = batch.advance(models, states, budgets, chunk=25, mesh=batch.scene_mesh(jax.devices()[:1]))
    print(json.dumps({{
        "devices": len(jax.devices()),
        "max_diff": float(np.max(np.abs(np.asarray(two.position) - np.asarray(one.position)))),
        "moved": float(np.max(np.abs(np.asarray(two.position) - np.asarray(states.position)))),
        "steps": np.asarray(two.step).tolist(),
    }}))
    """
)


@pytest.mark.slow
def test_sharded_over_two_cpu_devices_equals_one_device():
    """The batch axis sharded over 2 host devices (XLA_FLAGS) gives the one-device result."""
    result = run_on_cpu_devices(SHARDED.format(tests=str(Path(__file__).parent)))
    assert result["devices"] == 2
    assert result["steps"] == [50, 20, 50]
    assert result["moved"] > 1e-3  # the scenes did move
    assert result["max_diff"] < 1e-12


def test_jit_cache_is_shared_by_equal_batches():
    """A second batch with the same structure reuses the compiled chunk, and so do the
    later chunks of a run (their inputs are the first chunk's mesh-sharded outputs)."""
    scenes = same_size_scenes()
    models = [m for m, _ in scenes]
    states = batch.stack(buffers.share(models, [s for _, s in scenes]))
    models = batch.stack(models)
    batch.advance(models, states, [5, 5, 5], chunk=5)
    before = batch.run_chunk._cache_size()
    batch.advance(models, states, [15, 3, 0], chunk=5)  # three chunks
    assert batch.run_chunk._cache_size() == before


def test_shared_buffers_build_each_list_once_and_change_nothing(monkeypatch: pytest.MonkeyPatch):
    """Deposits of different heights (cell grids 64 R and 88 R tall) get one shared
    neighbour-list spec from the lists they were built with — no list is built again —
    and the batch runs bitwise as with lists built afresh with that spec."""
    from cdjax import compaction, neighbors
    from cdjax import config as cfgmod

    configs = [
        cfgmod.load(
            compaction.CompactionConfig,
            "configs/quick.toml",
            [f"scene.seed={seed}", "solver.dtype='float64'"],
        )[0]
        for seed in (4, 2)
    ]
    positions = [compaction.deposit(c) for c in configs]
    built = [compaction.build(c, x) for c, x in zip(configs, positions, strict=True)]
    assert [s.neighbors.spec.z_extent for _, s in built] == [64.0, 88.0]
    calls = {"n": 0}
    allocate = neighbors.allocate

    def counted(*args: object, **kwargs: object) -> neighbors.Neighbors:
        calls["n"] += 1
        return allocate(*args, **kwargs)

    monkeypatch.setattr(neighbors, "allocate", counted)
    models = [m for m, _ in built]
    shared = buffers.share(models, [s for _, s in built])
    assert calls["n"] == 0
    spec = shared[0].neighbors.spec
    assert spec == shared[1].neighbors.spec and spec.z_extent == 88.0
    monkeypatch.setattr(neighbors, "allocate", allocate)
    fresh = [
        replace(
            s,
            neighbors=buffers.allocate_neighbors(
                m,
                s.position,
                s.piston_height,
                capacity=spec.capacity,
                z_extent=spec.z_extent,
                cell_capacity=spec.cell_capacity,
            ),
        )
        for m, s in zip(models, shared, strict=True)
    ]
    assert fresh[0].neighbors.spec == spec
    stacked = batch.stack(models)
    a, _ = batch.advance(stacked, batch.stack(shared), [600, 600], chunk=300)
    b, _ = batch.advance(stacked, batch.stack(fresh), [600, 600], chunk=300)
    np.testing.assert_array_equal(np.asarray(a.position), np.asarray(b.position))
