"""JAX's persistent compilation cache, on by default: a second process that runs the same
programs reads their executables from disk instead of compiling them again.

Where: ``$CDJAX_JAX_CACHE`` if set (``off`` turns the cache off), else
``$XDG_CACHE_HOME/cdjax/jax`` (``~/.cache/cdjax/jax``).  cdjax sets it up when its first
JAX module is imported (:mod:`cdjax.model`), unless the program has set
``jax_compilation_cache_dir`` itself — then that one is used, as it is.  A cache hit is the
same executable, so results do not change (JAX keys an entry by the program, the backend,
the flags and the JAX version).  The cache keeps at most :data:`MAX_BYTES`: when a process
turns it on, :func:`prune` removes the oldest entries beyond that, once (JAX's own size
limit would rescan the whole folder at every write — with the thousands of small entries
a sweep's build writes, minutes per sweep), and stores every program, the small ones too
(a compaction runs ~290 of them: 7.8 s of compiling per process).  A size limit or minimum compile time
the program set itself is kept.  The setting is process-wide: a program's own JIT
functions are cached there too.  A folder cdjax cannot write to leaves the cache off.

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
#: Programs compiling faster than this (s) are not stored: 0, all of them (reading a small
#: entry is faster than compiling it again).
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


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".cdjax-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError:
        return False
    return True


def enable(path: str | Path) -> Path:
    """Use the persistent cache in ``path`` (created if missing) for this process, from
    the next compilation on.  Raises :class:`OSError` if the folder cannot be written."""
    folder = Path(path).expanduser()
    if not _writable(folder):
        raise OSError(f"compilation cache folder {folder} is not writable: choose another with {ENV}=DIR")
    jax.config.update("jax_compilation_cache_dir", str(folder))
    # JAX's default (stores programs compiling ≥ 1 s): a program's own choice is kept
    if jax.config.jax_persistent_cache_min_compile_time_secs == 1.0:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    if jax.config.jax_compilation_cache_max_size == -1:  # (no limit of the program's own)
        prune(folder, MAX_BYTES)
    _restart()
    return folder


#: Suffix of JAX's cache entries and of the access-time files its size limit keeps.
_ENTRY, _ATIME = "-cache", "-atime"


def prune(folder: str | Path, max_bytes: int) -> int:
    """Remove the oldest entries (by the time they were written) of the cache ``folder``
    until its entries take at most ``max_bytes``; returns how many were removed.  One scan
    of the folder (entries other processes remove meanwhile are skipped)."""
    entries = []
    with os.scandir(folder) as it:
        for e in it:
            if e.name.endswith(_ENTRY):
                try:
                    st = e.stat()
                except FileNotFoundError:
                    continue
                entries.append((st.st_mtime_ns, st.st_size, Path(e.path)))
    total = sum(size for _, size, _ in entries)
    removed = 0
    for _, size, path in sorted(entries):
        if total <= max_bytes:
            break
        for p in (path, path.with_name(path.name.removesuffix(_ENTRY) + _ATIME)):
            p.unlink(missing_ok=True)
        total -= size
        removed += 1
    return removed


def disable() -> None:
    """No persistent cache for the rest of this process."""
    jax.config.update("jax_compilation_cache_dir", None)
    _restart()


def _restart() -> None:
    # JAX opens its cache at the first compilation and keeps it: make it read the
    # settings again at the next one
    from jax.experimental.compilation_cache import compilation_cache as jax_cache

    jax_cache.reset_cache()


def enable_default() -> Path | None:
    """Turn the cache on in :func:`default_dir` unless the program chose a folder itself
    or turned it off; returns the folder in use (None: none).  A folder that cannot be
    written leaves the cache off (compiling still works)."""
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


__all__ = [
    "ENV",
    "MAX_BYTES",
    "MIN_COMPILE_SECONDS",
    "default_dir",
    "disable",
    "enable",
    "enable_default",
    "prune",
]
