"""Compiled chunk programs, the next contact-buffer size compiled before it is needed.

A batch's chunk (:func:`cdjax.batch.run_chunk`) is compiled for the shapes of its
buffers, so a contact buffer that grows (:func:`cdjax.buffers.grow`) means a new
program — in a 36-scene sweep tens of seconds of compiling while nothing runs.  The size
a buffer grows to is known in advance (:func:`cdjax.buffers.next_contact_slots`), so
:class:`Programs` compiles it in a background thread once a scene's contacts fill
:data:`AHEAD_AT` of the buffer, while the current size still runs; the growth then takes
that size and the next chunk starts without compiling.  The program compiled ahead is the
one :func:`jax.jit` would compile for those shapes (the same lowering and options), so
results are bitwise those of a run without it.  With JAX's persistent compilation cache
(:mod:`cdjax.compilation_cache`) it is stored there too.

On a machine whose cores the batch keeps busy the background compile takes some of their
time; it is off with ``compile_ahead=False`` of :func:`cdjax.batch.advance`
(``output.compile_ahead`` of a config).  A process that ends while a compile ahead is under
way waits for it to finish (one compile at most).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable
from concurrent.futures import Future
from typing import Any

import jax

#: A background compile of the next contact-buffer size starts once a scene's contacts
#: reach this fraction of the buffer's slots.
AHEAD_AT = 0.85


def signature(args: tuple) -> Hashable:
    """What a compiled program is specific to: the pytree structure of ``args`` and
    every leaf's shape, dtype and sharding."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    return tree, tuple((tuple(x.shape), str(x.dtype), getattr(x, "sharding", None)) for x in leaves)


def abstract(args: tuple) -> tuple:
    """``args`` as shape/dtype/sharding structs (what :meth:`jax.jit` lowers from)."""
    return jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None)), args
    )


class Programs:
    """The compiled programs of one jitted function ``fn(*args, *static)``: run through
    :meth:`__call__` (the program for the arguments' signature: one compiled ahead by
    :meth:`prepare` if there is one, else ``fn`` itself, compiled by :func:`jax.jit` as
    usual), and compiled ahead for arguments of other shapes by :meth:`prepare`.

    Args:
      fn: a :func:`jax.jit` function.
      static: its trailing static arguments (e.g. the chunk length, mesh, layout).
    """

    def __init__(self, fn: Callable[..., Any], static: tuple) -> None:
        self.fn, self.static = fn, static
        self._ahead: dict[Hashable, Future] = {}
        #: Calls served by a program compiled ahead (for tests and reports).
        self.hits = 0

    def __call__(self, *args: Any) -> Any:
        future = self._ahead.get(signature(args))
        if future is None:
            return self.fn(*args, *self.static)
        try:
            program = future.result()
        except Exception:  # a failed compile ahead: jax.jit compiles it, and raises if it must
            del self._ahead[signature(args)]
            return self.fn(*args, *self.static)
        self.hits += 1
        return program(*args)

    @property
    def n_prepared(self) -> int:
        """Programs compiled (or compiling) ahead."""
        return len(self._ahead)

    def prepare(self, args: tuple) -> None:
        """Compile ``fn`` for the shapes of ``args`` (arrays or shape structs) in a
        background thread, unless that is done or under way."""
        key = signature(args)
        if key in self._ahead:
            return
        future: Future = Future()
        self._ahead[key] = future
        lowered_from = abstract(args)

        def compile_() -> None:
            try:
                future.set_result(self.fn.lower(*lowered_from, *self.static).compile())
            except BaseException as error:  # handed to whoever calls the program
                future.set_exception(error)

        # not a daemon: a process that ends during the compile waits for it (XLA crashes a
        # process whose interpreter shuts down under a compiling thread)
        threading.Thread(target=compile_, name="cdjax-compile-ahead").start()


_PROGRAMS: dict[Hashable, Programs] = {}


def programs(fn: Callable[..., Any], static: tuple) -> Programs:
    """The process's :class:`Programs` of ``fn`` with the static arguments ``static``
    (kept between calls, as :func:`jax.jit` keeps its cache: a run that advances chunk by
    chunk finds the program compiled ahead during an earlier call)."""
    key = (fn, static)
    if key not in _PROGRAMS:
        _PROGRAMS[key] = Programs(fn, static)
    return _PROGRAMS[key]


__all__ = ["AHEAD_AT", "Programs", "abstract", "programs", "signature"]
