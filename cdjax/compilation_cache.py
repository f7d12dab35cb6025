"""JAX's persistent compilation cache, on by default: a second process that runs the same
programs reads their executables from disk instead of compiling them again.

Where: ``$CDJAX_JAX_CACHE`` if set (``off`` turns the cache off), else
``$XDG_CACHE_HOME/cdjax/jax`` (``~/.cache/cdjax/jax``).  cdjax sets it up when its first
JAX module is imported (:mod:`cdjax.model`), unless the program has set
``jax_compilation_cache_dir`` itself — then that one is used, as it is.  A cache hit is the
same executable, so results do not change (JAX keys an entry by the program, the backend,
the flags and the JAX version).  The cache keeps at most :data:`MAX_BYTES` (JAX evicts the
least recently used entries); programs that compile in under
:data:`MIN_COMPILE_SECONDS` are not stored.

    CDJAX_JAX_CACHE=off cdjax compact configs/quick.toml     # no cache, this process
    cdjax.compilation_cache.enable("/scratch/jax-cache")     # another folder, from Python
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import jax

#: Environment variable naming the cache folder (``off``: no cache).
ENV = "CDJAX_JAX_CACHE"
#: Size limit of the cache folder, in bytes.
MAX_BYTES = 4 * 1024**3
#: Programs compiling faster than this (s) are not stored: the many tiny ones cost more
#: as files than they save.
MIN_COMPILE_SECONDS = 0.0


def default_dir(env: Mapping[str, str] = os.environ) -> Path | None:
    """The folder the cache uses by default (None: turned off by ``CDJAX_JAX_CACHE=off``)."""
    chosen = env.get(ENV, "").strip()
    if chosen.lower() == "off":
        return None
    if chosen:
        return Path(chosen).expanduser()
    base = env.get("XDG_CACHE_HOME", "").strip() or str(Path.home() / ".cache")
    return Path(base) / "cdjax" / "jax"


def enable(path: str | Path) -> Path:
    """Use the persistent cache in ``path`` (created if missing) for this process."""
    folder = Path(path).expanduser()
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    return folder


def disable() -> None:
    """No persistent cache for the rest of this process."""
    jax.config.update("jax_compilation_cache_dir", None)


def enable_default() -> Path | None:
    """Turn the cache on in :func:`default_dir` unless the program chose a folder itself
    or turned it off; returns the folder in use (None: none).  A folder that cannot be
    created leaves the cache off (compiling still works)."""
    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    folder = default_dir()
    if folder is None:
        return None
    try:
        return enable(folder)
    except OSError:
        return None


__all__ = ["ENV", "MAX_BYTES", "MIN_COMPILE_SECONDS", "default_dir", "disable", "enable", "enable_default"]
