"""The chunk compiled ahead of a contact-buffer growth (cdjax.ahead): the growth takes the
size compiled ahead, the next chunk runs that program, and the run is bitwise the run
without it."""

from __future__ import annotations

import jax
import numpy as np
from test_neighbors import N_ROW, N_STEPS, _overflow_scene, _with_contact_slots

from cdjax import ahead, batch, buffers

#: The overflow scene's contact buffer: its N_ROW floor contacts (from step 6) fill it
#: (≥ AHEAD_AT), and the pair's collision (step ~12) outgrows it by one.
SLOTS = N_ROW
CHUNK = 5


def _run(compile_ahead: bool) -> tuple[object, object, list[int]]:
    model, state = _overflow_scene()
    sizes: list[int] = []
    states, infos = batch.advance(
        batch.stack([model]),
        batch.stack([_with_contact_slots(model, state, SLOTS)]),
        [N_STEPS],
        chunk=CHUNK,
        mesh=batch.scene_mesh(jax.devices()[:1]),
        callback=lambda s, _: sizes.append(s.contacts.capacity),
        compile_ahead=compile_ahead,
    )
    return states, infos[0], sizes


def test_next_size_is_the_size_a_growth_by_one_contact_takes():
    for capacity, n in ((10, 12), (1277, 1015), (2874, 1015), (730818, 259840)):
        assert buffers.next_contact_slots(capacity, n) == buffers.contact_slots(capacity + 1, n, capacity)
    # large buffers: the same size for an overflow by up to ~20%
    assert buffers.contact_slots(1400, 1015, 1277) == buffers.next_contact_slots(1277, 1015) == 1916


def test_growth_runs_the_program_compiled_ahead_and_changes_nothing():
    plain, plain_info, plain_sizes = _run(compile_ahead=False)
    mesh = batch.scene_mesh(jax.devices()[:1])
    chunks = ahead.programs(batch.run_chunk, (CHUNK, mesh, batch.Layout.MAP))
    hits = chunks.hits
    got, info, sizes = _run(compile_ahead=True)
    grown = buffers.next_contact_slots(SLOTS, N_ROW + 2)
    assert plain_sizes == sizes and sizes[-1] == grown  # one growth, to the size compiled ahead
    assert chunks.hits - hits >= 1  # the chunks after the growth ran the program compiled ahead
    assert int(got.step[0]) == N_STEPS
    np.testing.assert_array_equal(np.asarray(got.position), np.asarray(plain.position))
    np.testing.assert_array_equal(np.asarray(info.n_contacts), np.asarray(plain_info.n_contacts))


def test_no_compile_ahead_while_the_buffer_is_roomy():
    """Contacts that fill the buffer below AHEAD_AT start no background compile."""
    model, state = _overflow_scene()
    roomy = 4 * N_ROW  # N_ROW + 1 contacts at most: 28% of it
    mesh = batch.scene_mesh(jax.devices()[:1])
    chunks = ahead.programs(batch.run_chunk, (CHUNK, mesh, batch.Layout.MAP))
    before = chunks.n_prepared
    states, _ = batch.advance(
        batch.stack([model]),
        batch.stack([_with_contact_slots(model, state, roomy)]),
        [N_STEPS],
        chunk=CHUNK,
        mesh=mesh,
    )
    assert states.contacts.capacity == roomy
    assert chunks.n_prepared == before


EXIT_WHILE_COMPILING = """
import sys
import jax, jax.numpy as jnp
from cdjax import ahead

def many_ops(x):
    for k in range(40):  # a program that takes a second or so to compile
        x = jnp.sin(x) * (k + 1.0) + jnp.roll(x, k % 7)
    return x

programs = ahead.Programs(jax.jit(many_ops), ())
programs.prepare((jax.ShapeDtypeStruct((64,), jnp.float32),))
print("prepared", programs.n_prepared, flush=True)
sys.exit(0)
"""


def test_a_process_ending_during_a_compile_ahead_exits_cleanly():
    """A run that ends while a program is compiled ahead for it waits for the compile and
    exits normally (a process shut down under a compiling thread crashes in XLA)."""
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-c", EXIT_WHILE_COMPILING], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "prepared 1" in done.stdout
