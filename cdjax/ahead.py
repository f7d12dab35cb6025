"""The next contact-buffer size's chunk, compiled before the buffer grows.

A batch's chunk (:func:`cdjax.batch.run_chunk`) is compiled for the shapes of its
buffers, so a contact buffer that grows (:func:`cdjax.buffers.grow`) means a new
program — tens of seconds of compiling in a large batch, while nothing runs.  The size a
buffer grows to is known in advance (:func:`cdjax.buffers.next_contact_slots`), so
:func:`cdjax.batch.advance` has :class:`Programs` compile it in a background thread once a
scene's contacts fill :data:`AHEAD_AT` of the buffer, while the current size still runs.

The background compile is :func:`jax.jit`'s own (``fn.lower(shapes).compile()``), which
leaves the traced and compiled program in jit's caches: the chunk after the growth is an
ordinary call of the jitted function that finds its program there and compiles nothing
(tested by counting compiles).  So results are those of a run without it, and every
option jit keys on (x64, weak types, ``jax.disable_jit``) keeps its meaning; a compile
still under way when the program is needed is waited for.  With JAX's persistent
compilation cache (:mod:`cdjax.compilation_cache`) the program is stored there too.

On by default; ``CDJAX_COMPILE_AHEAD=off`` (or ``compile_ahead=False`` of
:func:`cdjax.batch.advance`) turns it off.  On a machine whose cores the batch keeps busy
the background compile takes some of their time.  A process that ends while a compile is
under way — also on Ctrl-C or SIGTERM, after the run's checkpoint — waits for it.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Hashable, Mapping
from concurrent.futures import Future
from typing import Any

import jax

#: A background compile of the next contact-buffer size starts once a scene's contacts
#: reach this fraction of the buffer's slots.
AHEAD_AT = 0.85
#: Environment variable that turns compiling ahead off (``off``).
ENV = "CDJAX_COMPILE_AHEAD"


def enabled(env: Mapping[str, str] = os.environ) -> bool:
    """Whether compiling ahead is on by default (``$CDJAX_COMPILE_AHEAD`` is not ``off``)."""
    return env.get(ENV, "").strip().lower() != "off"


def signature(args: tuple) -> Hashable:
    """The pytree structure of ``args`` and every leaf's shape, dtype, weak type and
    sharding: which compile ahead a call waits for."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    return tree, tuple(
        (tuple(x.shape), str(x.dtype), bool(getattr(x, "weak_type", False)), getattr(x, "sharding", None))
        for x in leaves
    )


def abstract(args: tuple) -> tuple:
    """``args`` as shape/dtype/sharding structs (what :meth:`jax.jit` lowers from)."""
    return jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(
            x.shape, x.dtype, sharding=getattr(x, "sharding", None), weak_type=getattr(x, "weak_type", False)
        ),
        args,
    )


class Programs:
    """Calls of one jitted function ``fn(*args, *static)``, with compiles ahead.

    :meth:`prepare` compiles ``fn`` for other shapes in a background thread;
    :meth:`__call__` waits for a compile under way for its arguments' signature, then calls
    ``fn`` (which then finds the program in jit's caches).

    Args:
      fn: a :func:`jax.jit` function.
      static: its trailing static arguments (e.g. the chunk length, mesh, layout).
    """

    def __init__(self, fn: Callable[..., Any], static: tuple) -> None:
        self.fn, self.static = fn, static
        self._compiling: dict[Hashable, Future] = {}
        #: Calls whose program was compiled ahead (for tests and reports).
        self.hits = 0
        #: Compiles started ahead.
        self.started = 0

    def __call__(self, *args: Any) -> Any:
        future = self._compiling.pop(signature(args), None)
        if future is not None:
            # wait for it; a failed compile ahead is compiled again (and raised) by the call
            self.hits += future.exception() is None
        return self.fn(*args, *self.static)

    def prepare(self, args: tuple) -> None:
        """Compile ``fn`` for the shapes of ``args`` (arrays or shape structs) in a
        background thread, unless one is under way for them."""
        key = signature(args)
        if key in self._compiling:
            return
        future: Future = Future()
        self._compiling[key] = future
        self.started += 1
        lowered_from = abstract(args)

        def compile_() -> None:
            try:
                self.fn.lower(*lowered_from, *self.static).compile()
                future.set_result(None)
            except BaseException as error:  # handed to the call that needs the program
                future.set_exception(error)

        # not a daemon: XLA crashes a process whose interpreter shuts down under a
        # compiling thread, so an ending process waits for the compile
        threading.Thread(target=compile_, name="cdjax-compile-ahead").start()


_PROGRAMS: dict[Hashable, Programs] = {}


def programs(fn: Callable[..., Any], static: tuple) -> Programs:
    """The process's :class:`Programs` of ``fn`` with the static arguments ``static`` (kept
    between calls: a run that advances chunk by chunk finds a compile started during an
    earlier call).  It holds only the compiles under way: the programs are jit's."""
    key = (fn, static)
    if key not in _PROGRAMS:
        _PROGRAMS[key] = Programs(fn, static)
    return _PROGRAMS[key]


__all__ = ["AHEAD_AT", "ENV", "Programs", "abstract", "enabled", "programs", "signature"]
