"""Strict TOML configuration: nested dataclasses, unknown keys and bad values rejected.

A config class is a (frozen) dataclass whose fields are parameters declared with
:meth:`cdjax.params.Param.field` (each checked by its own declaration) or nested config
dataclasses (TOML tables).  :func:`from_dict` rejects unknown keys and names the
offending key (``section.key``) in every error.
"""

from __future__ import annotations

import dataclasses
import enum
import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

from cdjax.errors import InputError

C = TypeVar("C")


def _check_value(where: str, field: dataclasses.Field, tp: Any, value: Any) -> Any:
    if "param" in field.metadata:
        return field.metadata["param"].check(where, value)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise InputError(f"{where} must be a table [{where}], got {value!r}.")
        return from_dict(tp, value, prefix=where)
    raise TypeError(f"config field {where} is neither a cdjax.params.Param nor a section")


def from_dict(cls: type[C], data: dict[str, Any], prefix: str = "") -> C:
    """Build config dataclass ``cls`` from ``data``, rejecting unknown keys."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    data = {k: v for k, v in data.items() if v is not None}  # None: unset (to_dict's output)
    for key in data:
        if key not in fields:
            where = f"{prefix}.{key}" if prefix else key
            known = ", ".join(sorted(fields))
            raise InputError(f"unknown config key '{where}' (known keys here: {known}).")
    for name, f in fields.items():
        other = f.metadata["param"].alternative if "param" in f.metadata else None
        if other is not None and name in data and other in data and name < other:
            where = f"{prefix}." if prefix else ""
            raise InputError(f"{where}{name} and {where}{other} set the same quantity: give one of them.")
    values = {}
    for name in fields:
        where = f"{prefix}.{name}" if prefix else name
        if name in data:
            values[name] = _check_value(where, fields[name], hints[name], data[name])
    instance = cls(**values)
    check = getattr(instance, "validate", None)
    if check is not None:
        check(prefix)
    return instance


def to_dict(config: Any) -> dict[str, Any]:
    """Config dataclass → plain dict (tuples as lists), for TOML/HDF5 round trips."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        if isinstance(v, enum.Enum):
            return v.value
        return v

    return conv(config)


def set_key(data: dict[str, Any], assignment: str) -> None:
    """Apply a ``section.key=value`` override (value parsed as TOML) to ``data``."""
    if "=" not in assignment:
        raise InputError(f"--set expects key=value, got {assignment!r}.")
    path, raw = assignment.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare string
    keys = path.strip().split(".")
    node = data
    for k in keys[:-1]:
        node = node.setdefault(k, {})
        if not isinstance(node, dict):
            raise InputError(f"--set {path}: '{k}' is not a table.")
    node[keys[-1]] = value


def _drop_overridden_alternatives(cls: type, data: dict[str, Any], overrides: typing.Sequence[str]) -> None:
    """An override of a key wins over its :attr:`Param.alternative` from the file:
    ``--set scene.n_particles=2030`` on a config that gives ``scene.areal_density``
    drops the density (unless it is overridden too)."""
    paths = [o.split("=", 1)[0].strip().split(".") for o in overrides if "=" in o]
    given = {tuple(p) for p in paths}
    for path in paths:
        section: Any = cls
        for key in path[:-1]:
            hints = typing.get_type_hints(section) if dataclasses.is_dataclass(section) else {}
            section = hints.get(key)
        if not dataclasses.is_dataclass(section):
            continue
        f = {f.name: f for f in dataclasses.fields(section)}.get(path[-1])
        other = f.metadata["param"].alternative if f is not None and "param" in f.metadata else None
        if other is None or (*path[:-1], other) in given:
            continue
        node = data
        for key in path[:-1]:
            node = node.get(key, {})
        node.pop(other, None)


def load(cls: type[C], path: str | Path, overrides: typing.Sequence[str] = ()) -> tuple[C, str]:
    """Read TOML ``path`` into ``cls`` with ``--set`` style overrides.

    Returns the config and the TOML text it came from (with overrides as comments).
    Raises :class:`InputError` naming ``path`` if it is missing, unreadable, not text or
    not valid TOML, and naming the key (and ``path``) if a key or value is invalid.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such config file (a TOML file, e.g. configs/paper.toml).") from None
    except IsADirectoryError:
        raise InputError(f"{path} is a folder, not a TOML config file.") from None
    except UnicodeDecodeError:
        raise InputError(
            f"{path} is not a TOML config file (it is not text; a result file? A config is "
            "TOML text such as configs/paper.toml; a run continues with --resume FILE)."
        ) from None
    except OSError as err:
        raise InputError(f"{path}: cannot read the config file ({err.strerror or err}).") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{path}: invalid TOML: {err}") from err
    for assignment in overrides:
        set_key(data, assignment)
    _drop_overridden_alternatives(cls, data, overrides)
    try:
        config = from_dict(cls, data)
    except InputError as err:
        given = " ".join(f"--set {o}" for o in overrides)
        raise InputError(f"{path}{' with ' + given if given else ''}: {err}") from None
    if overrides:
        text += "\n# overrides: " + " ".join(overrides) + "\n"
    return config, text


def dumps(config: Any) -> str:
    """A TOML rendering of a config dataclass (flat tables; enough for our schemas;
    empty lists are left out, i.e. read back as their default ``()``)."""
    lines: list[str] = []

    def fmt(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        return repr(v)

    def emit(d: dict[str, Any], prefix: str) -> None:
        # an empty list is left out: every list parameter that may be empty defaults to ()
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict) and v is not None and v != []}
        tables = {k: v for k, v in d.items() if isinstance(v, dict)}
        if scalars:
            if prefix:
                lines.append(f"[{prefix}]")
            lines.extend(f"{k} = {fmt(v)}" for k, v in scalars.items())
            lines.append("")
        for k, v in tables.items():
            emit(v, f"{prefix}.{k}" if prefix else k)

    emit(to_dict(config), "")
    return "\n".join(lines)
