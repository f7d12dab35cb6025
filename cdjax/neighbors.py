"""Sphere-pair candidates from a jax-md neighbour list, wrapped so compiled code is reused.

jax-md's ``NeighborList`` carries closures (cell-list and update functions) as static
pytree metadata; every allocation creates new ones, which would make every new scene
and every re-allocation recompile the time step.  :class:`Neighbors` keeps only the
arrays plus a hashable :class:`NeighborSpec`; the jax-md list is re-assembled from a
registry of templates keyed by that spec, so equal specs share one compiled step.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import warnings
from collections.abc import Iterator

import jax
import jax.numpy as jnp
import numpy as np

from cdjax._jaxmd import dataclasses as jmd_dataclasses
from cdjax._jaxmd import partition
from cdjax._pytree import pytree_dataclass, static_field
from cdjax.space import neighbor_list_fn


@contextlib.contextmanager
def _quiet_jaxmd_scatter() -> Iterator[None]:
    """jax-md 0.2.29's pruning scatters int64 indices into an int32 array (a FutureWarning
    of JAX, raised while tracing); the values are neighbour indices < N, exact in int32."""
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message="scatter inputs have incompatible types", category=FutureWarning
        )
        yield


Array = jax.Array

#: Buffer head room multiplier at allocation.
CAPACITY_MULTIPLIER = 1.5
#: Extra cell-list slots per cell and pair slots per sphere at allocation (jax-md's
#: ``extra_capacity``), so that compaction rarely re-allocates.
EXTRA_CAPACITY = 4


@dataclasses.dataclass(frozen=True)
class NeighborSpec:
    """Everything static about a neighbour list (hashable; part of the jit cache key).

    Attributes:
      box: (Lx, Ly) in R.
      z_extent: height of the cell grid, in R.
      cutoff: listed centre distance, in R (2 R_max + contact margin).
      skin: rebuild distance (jax-md ``dr_threshold``), in R.
      capacity: pair slots.
      cell_capacity: slots per cell of the cell list (``None``: no cell list).
    """

    box: tuple[float, float]
    z_extent: float
    cutoff: float
    skin: float
    capacity: int
    cell_capacity: int | None


_TEMPLATES: dict[NeighborSpec, partition.NeighborList] = {}


@functools.lru_cache(maxsize=64)
def _neighbor_fn(
    box: tuple[float, float], z_extent: float, cutoff: float, skin: float
) -> partition.NeighborListFns:
    return neighbor_list_fn(box, z_extent, cutoff, skin, CAPACITY_MULTIPLIER)


@pytree_dataclass
class Neighbors:
    """Sphere pairs i < j within ``spec.cutoff + spec.skin`` at the last rebuild.

    Attributes:
      idx: (2, capacity) pair indices (``idx[0] < idx[1]``); empty slots hold N.
      reference_position: (N, 3) positions at the last rebuild.
      error: jax-md error code (nonzero: a buffer overflowed).
      spec: static description.
    """

    idx: Array
    reference_position: Array
    error: Array
    spec: NeighborSpec = static_field()

    def _as_jaxmd(self) -> partition.NeighborList:
        return jmd_dataclasses.replace(
            _TEMPLATES[self.spec],
            idx=self.idx,
            reference_position=self.reference_position,
            error=partition.PartitionError(self.error),
        )

    def update(self, position: Array) -> Neighbors:
        """Rebuild if a sphere moved more than skin/2 since the last build (jit-able)."""
        with _quiet_jaxmd_scatter():
            nl = self._as_jaxmd().update(position)
        return Neighbors(nl.idx, nl.reference_position, nl.error.code, self.spec)

    @property
    def did_buffer_overflow(self) -> Array:
        """True if the last update overflowed a buffer (pairs or cells)."""
        return self._as_jaxmd().did_buffer_overflow != 0


def allocate(
    position: Array,
    box: tuple[float, float],
    z_extent: float,
    cutoff: float,
    skin: float,
    min_capacity: int = 0,
    capacity: int | None = None,
    cell_capacity: int | None = None,
) -> Neighbors:
    """Build a neighbour list for ``position`` (host side, not jit-able).

    The pair capacity is jax-md's estimate with head room, at least ``min_capacity``, or
    exactly ``capacity`` if given (e.g. a capacity shared by a batch; a list too small
    for the pairs present is flagged as overflowed on its next rebuild).  The z extent of
    the cell grid is rounded up to a multiple of 8 R so that scenes of similar height
    share compiled code.  ``cell_capacity`` raises the slots per cell of the cell list
    to at least that value (a batch shares one, see :mod:`cdjax.batch`).
    """
    z_extent = 8.0 * math.ceil(max(z_extent, 1.0) / 8.0)
    fn = _neighbor_fn(box, z_extent, cutoff, skin)
    with _quiet_jaxmd_scatter():
        nl = fn.allocate(position, extra_capacity=EXTRA_CAPACITY)
    if capacity is None:
        capacity = max(nl.idx.shape[1], min_capacity)
    if capacity != nl.idx.shape[1]:
        n = position.shape[0]
        idx = nl.idx[:, :capacity]
        pad = jnp.full((2, capacity - idx.shape[1]), n, nl.idx.dtype)
        listed = int(jnp.sum(nl.idx[0] < n))
        error = nl.error.update(partition.PartitionErrorCode.NEIGHBOR_LIST_OVERFLOW, listed > capacity)
        nl = jmd_dataclasses.replace(
            nl, idx=jnp.concatenate([idx, pad], axis=1), max_occupancy=capacity, error=error
        )
    if cell_capacity is not None and nl.cell_list_capacity is not None:
        nl = jmd_dataclasses.replace(nl, cell_list_capacity=max(cell_capacity, nl.cell_list_capacity))
    spec = NeighborSpec(box, z_extent, cutoff, skin, capacity, nl.cell_list_capacity)
    _TEMPLATES.setdefault(spec, nl)
    return Neighbors(nl.idx, nl.reference_position, nl.error.code, spec)


def with_spec(nbrs: Neighbors, spec: NeighborSpec) -> Neighbors:
    """``nbrs`` under ``spec`` — at least its capacity, cell slots and grid height, the same
    box, cutoff and skin — without rebuilding it: the pairs listed stay (new slots empty)
    and ``spec``'s cell grid serves the next rebuild.  The pair set does not depend on the
    grid (the metric filters every candidate), so this is the list :func:`allocate` would
    build with ``spec``, up to the order of its pairs.  ``spec``'s template must exist (a
    list was built or resized to it) unless only its capacity and cell slots differ.
    """
    own = nbrs.spec
    if spec == own:
        return nbrs
    same = (own.box, own.cutoff, own.skin) == (spec.box, spec.cutoff, spec.skin)
    if not same or spec.capacity < own.capacity or spec.z_extent < own.z_extent:
        raise ValueError(f"cannot give a neighbour list of {own} the spec {spec}")
    n = nbrs.reference_position.shape[0]
    idx = jnp.concatenate([nbrs.idx, jnp.full((2, spec.capacity - own.capacity), n, nbrs.idx.dtype)], axis=1)
    if spec not in _TEMPLATES:
        if spec.z_extent != own.z_extent:
            raise ValueError(f"no neighbour list of the grid {spec} was built yet")
        cells = spec.cell_capacity
        template = jmd_dataclasses.replace(
            _TEMPLATES[own], idx=idx, max_occupancy=spec.capacity, cell_list_capacity=cells
        )
        _TEMPLATES[spec] = template
    return Neighbors(idx, nbrs.reference_position, nbrs.error, spec)


def shared_spec(specs: list[NeighborSpec], min_capacity: int = 0) -> NeighborSpec:
    """The smallest spec that holds every one of ``specs`` (the lists of a batch): the
    largest capacity (at least ``min_capacity``), cell slots and grid height."""
    cells = [s.cell_capacity for s in specs if s.cell_capacity is not None]
    return dataclasses.replace(
        max(specs, key=lambda s: s.z_extent),
        capacity=max(min_capacity, *(s.capacity for s in specs)),
        cell_capacity=max(cells) if cells else None,
    )


def z_extent_of(position: np.ndarray, radius: float, piston_height: float | None) -> float:
    """Height the cell grid must cover: top of the spheres or the piston."""
    top = float(np.max(position[:, 2])) + radius
    return top if piston_height is None else max(top, float(piston_height))
