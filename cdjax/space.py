"""Geometry of the box: periodic in x and y, open in z (floor and piston bound z).

Also builds the jax-md neighbour list used for sphere–sphere contact candidates.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp

from cdjax._jaxmd import partition

Array = jnp.ndarray


def periodic_xy_displacement(box: tuple[float, float]) -> Callable[[Array, Array], Array]:
    """Return ``displacement(ra, rb) = ra − rb`` with the minimum image in x and y.

    ``box = (Lx, Ly)`` in units of R; z is not periodic.  Works on (..., 3) arrays.
    Extra keyword arguments (jax-md passes some) are ignored.
    """
    lengths = jnp.asarray(box)

    def displacement(ra: Array, rb: Array, **unused: object) -> Array:
        d = ra - rb
        dxy = d[..., :2]
        period = lengths.astype(d.dtype)
        dxy = dxy - period * jnp.round(dxy / period)
        return jnp.concatenate([dxy, d[..., 2:]], axis=-1)

    return displacement


def wrap_xy(position: Array, box: tuple[float, float]) -> Array:
    """Map x and y of ``position`` (N, 3) into [0, Lx) × [0, Ly); z unchanged."""
    period = jnp.asarray(box, position.dtype)
    xy = jnp.mod(position[:, :2], period)
    return jnp.concatenate([xy, position[:, 2:]], axis=1)


def neighbor_list_fn(
    box: tuple[float, float],
    z_extent: float,
    cutoff: float,
    skin: float,
    capacity_multiplier: float = 1.25,
) -> partition.NeighborListFns:
    """A jax-md ``OrderedSparse`` neighbour list (pairs i < j) for the periodic-xy box.

    Args:
      box: (Lx, Ly) in R.
      z_extent: height used to lay out the cell grid in z (spheres above it are folded
        into lower cells, which only adds candidates; the metric filters them).
      cutoff: centre distance up to which pairs must be listed (2 R_max + contact
        margin), in R.
      skin: extra distance (jax-md ``dr_threshold``); the list is rebuilt when a sphere
        has moved more than skin/2 since the last build.
      capacity_multiplier: head room of the buffers at allocation.
    """
    cell_box = jnp.asarray([box[0], box[1], max(float(z_extent), 3.5 * (cutoff + skin))])
    return partition.neighbor_list(
        periodic_xy_displacement(box),
        cell_box,
        r_cutoff=cutoff,
        dr_threshold=skin,
        capacity_multiplier=capacity_multiplier,
        format=partition.NeighborListFormat.OrderedSparse,
    )
