"""Small helpers to declare frozen dataclasses that are JAX pytrees.

Fields marked with :func:`static_field` are pytree *metadata*: they are part of the
tree structure (hashable, trigger recompilation when changed) instead of leaves.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import jax

T = TypeVar("T")


def static_field(**kwargs: Any) -> Any:
    """A dataclass field that is static (pytree metadata, not a leaf)."""
    return dataclasses.field(metadata={"static": True}, **kwargs)


def pytree_dataclass(cls: type[T]) -> type[T]:
    """Turn ``cls`` into a frozen dataclass registered as a JAX pytree."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    return jax.tree_util.register_dataclass(cls)


def replace(obj: T, **changes: Any) -> T:
    """Functional update of a pytree dataclass (``dataclasses.replace``)."""
    return dataclasses.replace(obj, **changes)  # type: ignore[type-var]
