"""The chunk compiled ahead of a contact-buffer growth (cdjax.ahead): the growth takes the
size compiled ahead, the next chunk runs that program, and the run is bitwise the run
without it."""

from __future__ import annotations

import logging

import jax
import numpy as np
from test_neighbors import N_ROW, N_STEPS, _overflow_scene, _with_contact_slots

from cdjax import ahead, batch, buffers
from cdjax import slots as slot_classes

#: The overflow scene's contact buffer: its N_ROW floor contacts (from step 6) fill it
#: (≥ AHEAD_AT), and the pair's collision (step ~12) outgrows it by one.
SLOTS = N_ROW
#: Steps per chunk: a length no other test compiles, so this file's chunk programs are its own
#: (no jax.clear_caches, which would make every later test in the process compile again).
CHUNK = 4


class ChunkCompiles(logging.Handler):
    """The threads that compiled (or read from the persistent cache) a chunk program."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.threads: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.getMessage().startswith("Compiling jit(run_chunk)"):
            self.threads.append(record.threadName)


def _run(compile_ahead: bool, slots: int = SLOTS) -> dict:
    """The overflow scene with ``slots`` contact slots: its final state, infos, buffer
    sizes, which threads compiled its chunks, and the compiles started ahead and used."""
    ahead._PROGRAMS.clear()
    model, state = _overflow_scene()
    mesh = batch.scene_mesh(jax.devices()[:1])
    sizes: list[int] = []
    compiles = ChunkCompiles()
    logger = logging.getLogger("jax")
    logger.addHandler(compiles)
    logged = jax.config.jax_log_compiles
    jax.config.update("jax_log_compiles", True)  # (not the context manager: it is per thread)
    try:
        states, infos = batch.advance(
            batch.stack([model]),
            batch.stack([_with_contact_slots(model, state, slots)]),
            [N_STEPS],
            chunk=CHUNK,
            mesh=mesh,
            callback=lambda s, _: sizes.append(s.contacts.capacity),
            compile_ahead=compile_ahead,
        )
    finally:
        jax.config.update("jax_log_compiles", logged)
        logger.removeHandler(compiles)
    programs = ahead.programs(batch.run_chunk, (CHUNK, mesh, batch.Layout.MAP, slot_classes.enabled()))
    return {
        "states": states,
        "info": infos[0],
        "sizes": sizes,
        "threads": compiles.threads,
        "hits": programs.hits,
        "started": programs.started,
    }


def test_next_size_is_what_an_overflow_by_up_to_a_fifth_grows_to():
    assert buffers.next_contact_slots(1277, 1015) == 1916  # the paper scene's first growth
    for needed in (1278, 1400, 1526):  # a buffer of 1277 outgrown by one contact … by 19%
        assert buffers.contact_slots(needed, 1015, 1277) == 1916
    assert buffers.next_contact_slots(SLOTS, N_ROW + 2) == buffers.contact_slots(SLOTS + 1, N_ROW + 2, SLOTS)


def test_the_growth_compiles_nothing_on_the_main_thread_and_changes_nothing():
    """With compiling ahead, the grown size's chunk is compiled in the background and the
    chunk after the growth compiles nothing; a run without it then finds both programs in
    jit's cache (the program compiled ahead is the one jit uses) and gives the same run."""
    got = _run(compile_ahead=True)
    plain = _run(compile_ahead=False)
    grown = buffers.next_contact_slots(SLOTS, N_ROW + 2)
    assert plain["sizes"] == got["sizes"] and got["sizes"][-1] == grown  # one growth, to that size
    assert got["threads"] == ["MainThread", "cdjax-compile-ahead"] and got["hits"] == got["started"] == 1
    assert plain["threads"] == [] and plain["hits"] == plain["started"] == 0
    assert int(got["states"].step[0]) == N_STEPS
    jax.tree_util.tree_map(np.testing.assert_array_equal, got["states"], plain["states"])
    jax.tree_util.tree_map(np.testing.assert_array_equal, got["info"], plain["info"])


def test_no_compile_ahead_while_the_buffer_is_roomy():
    """Contacts that fill the buffer below AHEAD_AT start no background compile."""
    roomy = 4 * N_ROW  # N_ROW + 1 contacts at most: 28% of it
    got = _run(compile_ahead=True, slots=roomy)
    assert set(got["sizes"]) == {roomy}
    assert got["started"] == 0 and "cdjax-compile-ahead" not in got["threads"]


def test_the_environment_turns_it_off():
    assert ahead.enabled({}) and ahead.enabled({ahead.ENV: "on"})
    assert not ahead.enabled({ahead.ENV: "off"}) and not ahead.enabled({ahead.ENV: " OFF "})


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
print("started", programs.started, flush=True)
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
    assert "started 1" in done.stdout
