"""What every cdjax file shares: its kinds and formats, opening one for reading
(:func:`open_file`, with errors that name the file), atomic writing (:func:`atomic_h5`),
the header a run writes and the stored config (TOML text ↔ config dataclass).

Imports only :mod:`cdjax.config` and :mod:`cdjax.errors` (JAX lazily, to name the device
in a header being written: reading needs no JAX).
"""

from __future__ import annotations

import contextlib
import os
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

import h5py
import numpy as np

from cdjax import __version__
from cdjax import config as cfgmod
from cdjax.errors import FileFormatError, InputError

C = TypeVar("C")

#: The kinds of cdjax file: their ``format`` attribute and the command that writes them.
KINDS: dict[str, tuple[str, str]] = {
    "compaction": ("cdjax.compaction", "cdjax compact"),
    "sweep": ("cdjax.sweep/2", "cdjax sweep"),
    "fit": ("cdjax.fit/2", "cdjax fit"),
    "batch": ("cdjax.batch", "a study script (cdjax.io.write_batch)"),
}
FORMAT = KINDS["compaction"][0]
SWEEP_FORMAT = KINDS["sweep"][0]
FIT_FORMAT = KINDS["fit"][0]
BATCH_FORMAT = KINDS["batch"][0]

#: Earlier formats of a kind that this cdjax still reads.  "cdjax.sweep" (version 1):
#: the (μ_t, μ_n) grid only, no ``axes`` attribute (its axes are ``mu_t``, ``mu_n``).
#: "cdjax.fit" (version 1): one load point, per-seed rows (n, S) and (n, G).
OLDER_FORMATS: dict[str, tuple[str, ...]] = {"sweep": ("cdjax.sweep",), "fit": ("cdjax.fit",)}


# --- opening, checking, writing -------------------------------------------------------


def _wanted(kind: str, reader: str | None) -> str:
    writer = KINDS[kind][1]
    if reader:
        return f"{reader} reads {kind} files (written by `{writer}`)"
    return f"expected a cdjax {kind} file (written by `{writer}`)"


def decoded(value: Any) -> Any:
    """An HDF5 string attribute as ``str`` (files of older h5py hold some as bytes)."""
    return value.decode(errors="replace") if isinstance(value, bytes) else value


def plain(value: Any) -> Any:
    """An HDF5 attribute as a Python value: scalars as Python numbers, arrays as lists
    (e.g. a merged sweep file's ``parts``), strings as they are."""
    if isinstance(value, np.ndarray):
        return value.tolist() if value.ndim else value.item()
    return value.item() if isinstance(value, np.generic) else value


def plain_attrs(obj: h5py.File | h5py.Group) -> dict[str, Any]:
    """The attributes of an HDF5 file or group, as :func:`plain` values."""
    return {k: plain(v) for k, v in obj.attrs.items()}


@contextlib.contextmanager
def open_file(path: str | Path, kind: str, reader: str | None = None) -> Iterator[h5py.File]:
    """Open the cdjax file ``path`` of kind ``kind`` (a key of :data:`KINDS`) for reading.

    ``reader``: who reads it, for the messages (e.g. "`cdjax report`").  Raises
    :class:`~cdjax.errors.FileFormatError` naming ``path``, what it is and what was
    expected if it is missing, a folder, unreadable, not HDF5, or not a cdjax ``kind``
    file (another kind, or a ``format`` this cdjax does not know).
    """
    fmt = KINDS[kind][0]
    wanted = _wanted(kind, reader)
    p = Path(path)
    if not p.exists():
        raise FileFormatError(f"{path} does not exist: {wanted}.")
    if p.is_dir():
        raise FileFormatError(f"{path} is a folder, not a file: {wanted}.")
    try:
        f = h5py.File(p, "r")
    except OSError as err:
        if not os.access(p, os.R_OK):
            raise FileFormatError(f"{path} cannot be read (permission denied).") from None
        if not h5py.is_hdf5(p):
            raise FileFormatError(f"{path} is not an HDF5 file: {wanted}.") from None
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise FileFormatError(
            f"{path} cannot be opened ({reason}): is another process writing it, or was it cut short?"
        ) from None
    with f:
        found = decoded(f.attrs.get("format"))
        if found != fmt and found not in OLDER_FORMATS.get(kind, ()):
            other = [k for k, (form, _) in KINDS.items() if found in (form, *OLDER_FORMATS.get(k, ()))]
            if other:
                what = f"is a cdjax {other[0]} file, not a {kind} file"
            elif found is None:
                what = "is an HDF5 file but not a cdjax file (no 'format' attribute)"
            else:
                what = f"has format {found!r}, which cdjax {__version__} does not read"
            raise FileFormatError(f"{path} {what}: {wanted}.")
        yield f


def require(f: h5py.File, name: str, kind: str) -> Any:
    """``f[name]`` of the cdjax ``kind`` file ``f``, or
    :class:`~cdjax.errors.FileFormatError` naming the file if it lacks it."""
    if name not in f:
        raise FileFormatError(
            f"{f.filename} has no '{name}': not a complete cdjax {kind} file (cut short, or "
            "written by another cdjax)."
        )
    return f[name]


def stored_text(f: h5py.File, name: str, kind: str) -> str:
    """The string attribute ``name`` of the open cdjax ``kind`` file ``f``, or
    :class:`~cdjax.errors.FileFormatError` naming the file if it lacks it."""
    if name not in f.attrs:
        raise FileFormatError(
            f"{f.filename} has no '{name}' attribute: not a complete cdjax {kind} file (cut short, or "
            "written by another program)."
        )
    return str(decoded(f.attrs[name]))


def stored_config(f: h5py.File, kind: str) -> str:
    """The effective config (TOML text) a cdjax file holds in attribute ``config``."""
    return stored_text(f, "config", kind)


def check_writable(path: str | Path) -> None:
    """Raise :class:`~cdjax.errors.InputError` unless a file can be written at ``path``:
    its folder exists and is writable, and ``path`` is not a folder.  (Cheap: call it
    before a run starts, not after.)"""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{path} is a folder: give a file name for the output, e.g. {p / 'out.h5'}.")
    parent = p.parent
    if not parent.is_dir():
        raise InputError(f"{path}: the folder {parent} does not exist (create it, or write elsewhere).")
    if not os.access(parent, os.W_OK):
        raise InputError(f"{path}: the folder {parent} is not writable.")


#: The ``status`` of a cdjax file whose run has not ended (it can be resumed).
UNFINISHED = ("running", "interrupted")


class Existing(NamedTuple):
    """What a file about to be written over holds: its cdjax ``kind`` (a key of
    :data:`KINDS`, or "" for a file that is not cdjax's) and ``status``."""

    kind: str
    status: str

    @property
    def unfinished(self) -> bool:
        """Whether it is a run that has not ended (it can be resumed)."""
        return self.status in UNFINISHED

    def __str__(self) -> str:
        if not self.kind:
            return "a file that is not a cdjax result"
        state = "an unfinished" if self.unfinished else "a finished"
        return f"{state} {self.kind} ({self.status})"


def existing(path: str | Path) -> Existing | None:
    """What is at ``path`` before a run writes it: ``None`` if nothing, else its kind and
    status (a file that cdjax cannot read as one of its own is reported as foreign, not
    an error: the caller only decides whether to keep it)."""
    p = Path(path)
    if not p.exists():
        return None
    try:
        with h5py.File(p, "r") as f:
            fmt, status = decoded(f.attrs.get("format")), decoded(f.attrs.get("status", ""))
    except OSError:
        return Existing("", "")
    for kind, (form, _) in KINDS.items():
        if fmt in (form, *OLDER_FORMATS.get(kind, ())):
            return Existing(kind, str(status))
    return Existing("", "")


@contextlib.contextmanager
def atomic_h5(path: str | Path) -> Iterator[h5py.File]:
    """Open ``path.tmp`` for writing; on success rename it over ``path``.

    A failure (an exception in the ``with`` body, a crash) leaves ``path`` as it was and
    no ``path.tmp``.  Raises :class:`~cdjax.errors.InputError` if ``path``'s folder does
    not exist or ``path`` is a folder (:func:`check_writable`); ``OSError`` if the file
    cannot be written otherwise.
    """
    path = Path(path)
    check_writable(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with h5py.File(tmp, "w") as f:
            yield f
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _flat_config(config: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}

    def walk(d: dict[str, Any], prefix: str) -> None:
        for k, v in d.items():
            key = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                walk(v, key)
            elif v is not None:  # an unset alternative (e.g. piston.mass_per_area)
                strings = isinstance(v, str) or (isinstance(v, list) and v and isinstance(v[0], str))
                out[key] = v if strings else np.asarray(v)

    walk(cfgmod.to_dict(config), "")
    for key, derived in (("scene.n_particles", "n_particles"), ("piston.mass", "piston_mass")):
        if hasattr(config, derived):  # the values a per-area config implies
            out[key] = np.asarray(getattr(config, derived))
    return out


def write_header(f: h5py.File, config: Any, text: str, status: str, fmt: str = FORMAT) -> None:
    import jax  # (lazily: reading files needs no JAX)

    f.attrs["format"] = fmt
    f.attrs["cdjax_version"] = __version__
    f.attrs["jax_version"] = jax.__version__
    f.attrs["config"] = cfgmod.dumps(config)  # the effective config, overrides applied
    f.attrs["config_source"] = text  # the file as given, with the overrides noted
    if hasattr(config, "n_particles"):
        f.attrs["n_particles"] = config.n_particles
    f.attrs["status"] = status
    f.attrs["blocked"] = status == "blocked"
    devices = jax.devices()
    kind = str(devices[0].device_kind)
    f.attrs["device"] = kind if len(devices) == 1 else f"{len(devices)} x {kind}"
    f.attrs["dtype"] = str(config.solver.dtype)
    g = f.create_group("config")
    for k, v in _flat_config(config).items():
        g.attrs[k] = v


# --- configs --------------------------------------------------------------------------


def config_from_text(text: str, cls: type[C], source: str | Path) -> C:
    """The config dataclass ``cls`` of the TOML ``text`` stored in file ``source``.

    Raises :class:`~cdjax.errors.FileFormatError` naming ``source`` if the stored config
    is not one of ``cls`` (e.g. written by a cdjax with other config keys)."""
    try:
        return cfgmod.from_dict(cls, tomllib.loads(text))
    except (InputError, tomllib.TOMLDecodeError) as err:
        what = f"its stored config does not fit cdjax {__version__}"
        raise FileFormatError(f"{source}: {what}: {err}") from None


def read_status(path: str | Path, kind: str, reader: str | None = None) -> str:
    """The ``status`` attribute of the cdjax ``kind`` file ``path`` (e.g. "finished" for a
    sweep, "blocked" for a compaction; :func:`open_file`'s errors)."""
    with open_file(path, kind, reader) as f:
        return stored_text(f, "status", kind)


def read_config_text(path: str | Path, kind: str, reader: str | None = None) -> str:
    """The effective config (TOML text, attribute ``config``) of the cdjax ``kind`` file
    ``path`` (:func:`open_file`'s errors)."""
    with open_file(path, kind, reader) as f:
        return stored_config(f, kind)


def read_config(path: str | Path, kind: str, cls: type[C], reader: str | None = None) -> tuple[C, str]:
    """The config stored in the cdjax ``kind`` file ``path``, as ``cls`` (e.g.
    ``read_config(path, "sweep", SweepConfig)``), and its TOML text."""
    text = read_config_text(path, kind, reader)
    return config_from_text(text, cls, path), text
