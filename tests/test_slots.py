"""Slot classes: a step on a prefix of the contact buffer is the step on the whole buffer."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from test_vmap import scene

import cdjax
from cdjax import batch, buffers, slots
from cdjax._pytree import replace

#: A small scene's buffer made large, so that it has classes to choose from.
CAPACITY = 64
CLASSES = (9, 24, CAPACITY)


def big_buffer_scene(steps: int = 20):
    """The 10-sphere tree, ``steps`` into its compaction, in a buffer of CAPACITY slots."""
    model, state = scene(0.3, 0.1, n=10, tree_seed=21)
    state, _ = cdjax.advance(model, state, steps, chunk=steps)
    return model, replace(state, contacts=buffers.resize_contacts(state.contacts, CAPACITY))


def test_ladder():
    """Geometric from max(N, MIN_SLOTS), none within half a step of the capacity, which
    is always the last class; a bad ratio is refused."""
    assert slots.ladder(2874, 1015) == (1015, 1269, 1586, 1983, 2479, 2874)
    assert slots.ladder(1277, 1015) == (1015, 1277)  # 1269 would save 0.6%
    assert slots.ladder(300, 300) == (300,)
    assert slots.ladder(400, 10) == (400,)  # below MIN_SLOTS: one class
    assert slots.ladder(100, 10, ratio=2.0)[-1] == 100
    with pytest.raises(ValueError, match="ratio must be > 1"):
        slots.ladder(100, 10, ratio=1.0)


def test_off_unless_the_environment_turns_them_on():
    assert not slots.enabled({}) and not slots.enabled({"CDJAX_SLOT_CLASSES": "off"})
    assert slots.enabled({"CDJAX_SLOT_CLASSES": " On "})


def test_choose_leaves_the_margin():
    pick = jax.jit(lambda n: slots.choose(CLASSES, n))
    # room for n + max(8, 5%): 1 -> 9 slots, 2 -> 24, 16 -> 24, 17 -> the buffer, beyond it too
    assert [int(pick(np.int32(n))) for n in (0, 1, 2, 16, 17, 100)] == [0, 0, 1, 1, 2, 2]


def assert_same_step(a, b) -> None:
    """The same state and info, the contacts compared in their used slots (what an empty
    slot holds besides its key is never read: a step's own empty slots carry its frame's
    default normal, a padded one zeros)."""
    (sa, ia), (sb, ib) = a, b
    assert sa.contacts.capacity == sb.contacts.capacity
    np.testing.assert_array_equal(np.asarray(sa.contacts.key), np.asarray(sb.contacts.key))
    used = np.asarray(sa.contacts.valid)
    assert used.any()

    def close(x, y) -> None:
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-13)

    for x, y in zip(
        jax.tree_util.tree_leaves(sa.contacts), jax.tree_util.tree_leaves(sb.contacts), strict=True
    ):
        close(np.asarray(x)[used], np.asarray(y)[used])
    rest_a, rest_b = replace(sa, contacts=None), replace(sb, contacts=None)
    for x, y in zip(
        jax.tree_util.tree_leaves((rest_a, ia)), jax.tree_util.tree_leaves((rest_b, ib)), strict=True
    ):
        close(x, y)


@pytest.mark.slow  # (slot classes are off by default; CI's slow set runs these)
def test_a_step_in_a_class_is_the_step_on_the_buffer():
    """The sized step takes the 24-slot class for the scene's contacts (its prefix holds
    them all) and gives the step on all 64 slots: same contacts, impulses, velocities."""
    model, state = big_buffer_scene()
    n = int(np.sum(np.asarray(state.contacts.valid)))
    assert 2 <= n <= 16, n  # (the class this test means to run: the middle one)
    assert int(slots.choose(CLASSES, np.int32(n))) == 1
    sized = jax.jit(lambda m, s: slots.sized_step(m, s, CLASSES))(model, state)
    assert_same_step(sized, jax.jit(cdjax.step)(model, state))
    assert not bool(sized[1].overflow)


@pytest.mark.slow  # (slot classes are off by default; CI's slow set runs these)
def test_a_step_that_outgrows_its_class_is_redone_on_the_buffer():
    """With its contact record emptied the scene picks the smallest class (9 slots), but
    its step finds more contacts: it is redone on the whole buffer — no overflow, no
    contact lost, the same as the step on the buffer."""
    model, state = big_buffer_scene()
    empty = cdjax.model.empty_contact_set(CAPACITY, model.rows, state.position.dtype, model.n_spheres)
    state = replace(state, contacts=empty)
    whole = jax.jit(cdjax.step)(model, state)
    assert int(whole[1].n_contacts) > CLASSES[0]
    sized = jax.jit(lambda m, s: slots.sized_step(m, s, CLASSES))(model, state)
    assert_same_step(sized, whole)
    assert not bool(sized[1].contact_overflow)


@pytest.mark.slow  # (slot classes are off by default; CI's slow set runs these)
def test_a_buffer_that_overflows_overflows_as_before():
    """Contacts beyond the whole buffer: the sized step reports the overflow of the step
    on the buffer (what batch.advance grows the buffer for)."""
    model, state = big_buffer_scene()
    tiny = buffers.resize_contacts(
        cdjax.model.empty_contact_set(4, model.rows, state.position.dtype, model.n_spheres), 6
    )
    state = replace(state, contacts=tiny)
    _, info = jax.jit(lambda m, s: slots.sized_step(m, s, (4, 6)))(model, state)
    assert bool(info.contact_overflow) and int(info.n_contacts) > 6


@pytest.mark.slow  # (slot classes are off by default; CI's slow set runs these)
def test_batch_runs_classes_and_equals_the_whole_buffer(monkeypatch: pytest.MonkeyPatch):
    """A batch whose buffer has classes (MIN_SLOTS lowered for the small scenes) and whose
    scenes' contacts fit a smaller one advances, in the CPU's layout, to the state of the
    same batch run on the whole buffer, to round-off."""
    laws = [(0.0, 0.0), (1.0, 1.0)]
    scenes = [scene(mu_t, mu_n, n=10, tree_seed=20 + k) for k, (mu_t, mu_n) in enumerate(laws)]
    models = [m for m, _ in scenes]
    states = [replace(s, contacts=buffers.resize_contacts(s.contacts, CAPACITY)) for _, s in scenes]
    stacked_m, stacked_s = batch.stack(models), batch.stack(buffers.share(models, states))
    monkeypatch.setattr(slots, "MIN_SLOTS", 8)
    classes = slots.ladder(CAPACITY, 10)
    assert len(classes) > 2
    run = dict(chunk=30, layout=batch.Layout.MAP)
    whole, _ = batch.advance(stacked_m, stacked_s, [30, 30], slot_classes=False, **run)
    sized, _ = batch.advance(stacked_m, stacked_s, [30, 30], slot_classes=True, **run)
    held = np.asarray(np.sum(np.asarray(sized.contacts.valid), axis=1), np.int32)
    assert all(int(slots.choose(classes, n)) < len(classes) - 1 for n in held)  # (classes were used)
    np.testing.assert_allclose(np.asarray(sized.position), np.asarray(whole.position), atol=1e-11)
    np.testing.assert_array_equal(np.asarray(sized.contacts.key), np.asarray(whole.contacts.key))
