"""The layout of a block-sparse grid: which blocks of nodes hold nodal values, and where.

The box's nodes are grouped in blocks of ``B`` nodes along every axis.  Each step, the
blocks that the active particles' stencils touch get slots ``0 .. count - 1`` in the order
of the blocks' flat index (a prefix sum over a table of the box's blocks, ``B**dim`` times
smaller than its nodes: no sort); a node's row in the nodal arrays is ``slot * B**dim`` plus
its place in its block.  Inactive particles go to the last slot, ``capacity``, which
nothing reads back (their weights are zero).  The nodal arrays therefore have
``(capacity + 1) B**dim`` rows whatever the box, and every transfer stays one scatter or
one gather, as on the dense grid, with the same summation order at each node (the same
numbers to the last bit on the CPU).

A step whose particles touch more blocks than the capacity stops with the reason
(``equinox.error_if``); :meth:`Grid.sparse` sizes the capacity from the particles at the
start, and :func:`jaxmpm.mpm.mpm_model` refuses a grid that cannot hold them.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Int

from ._grid import Grid


class Layout(NamedTuple):
    """Where the touched blocks of one step live."""

    block_of_slot: Int[Array, " slots"]  # flat block index of each slot (sink: block 0)
    count: Int[Array, ""]  # blocks in use
    slot_of_block: Int[Array, " blocks"]  # slot of each block of the box (capacity: none)


def ravel(coords, shape):
    """Flat C-order index of integer ``coords`` (``(..., dim)``) in a box of ``shape``."""
    strides = np.cumprod((1,) + tuple(shape)[:0:-1])[::-1].astype(np.int32)
    return jnp.sum(coords * strides.reshape((1,) * (coords.ndim - 1) + (-1,)), -1, jnp.int32)


def _unravel(flat, shape):
    """The inverse of :func:`ravel`: ``(..., dim)`` integer coordinates."""
    return jnp.stack(jnp.unravel_index(flat, tuple(shape)), axis=-1).astype(jnp.int32)


def assign(grid: Grid, node, active) -> tuple[Int[Array, "n k"], Layout]:
    """Rows of the stencil nodes ``node`` (``(n, k, dim)`` box coordinates) in the nodal
    arrays, and the layout; ``active`` (or None: all) says which particles allocate."""
    b, nb = grid.block, grid.blocks
    blk, local = node // b, node % b
    flat = ravel(blk, nb)  # (n, k)
    total = int(np.prod(nb))
    if active is not None:
        flat_alloc = jnp.where(active[:, None], flat, total)  # dropped
    else:
        flat_alloc = flat
    used = jnp.zeros(total, bool).at[flat_alloc.reshape(-1)].set(True, mode="drop")
    if grid.particle_axis is not None and not grid.slabs:  # one layout for all devices
        used = grid.total(used.astype(jnp.int32)) > 0
    count = jnp.sum(used, dtype=jnp.int32)
    slot = jnp.where(used, jnp.cumsum(used, dtype=jnp.int32) - 1, grid.capacity)
    slot = jnp.minimum(slot, grid.capacity)  # past the capacity: the sink (and the check)
    # computed once, here: fused into the gather below, the prefix sum would be recomputed
    # for every particle-node (3.4 -> 1.5 ms at 100,000 particles; the other branch, never
    # taken, is a fusion boundary the compiler cannot remove, as in _kernels.materialise)
    slot = jax.lax.cond(count >= 0, lambda: slot, lambda: jnp.full_like(slot, grid.capacity))
    (block_of_slot,) = jnp.nonzero(used, size=grid.capacity + 1, fill_value=0)
    block_of_slot = block_of_slot.astype(jnp.int32).at[grid.capacity].set(0)
    row = slot[flat]
    if active is not None:
        row = jnp.where(active[:, None], row, grid.capacity)
    index = row * b**grid.dim + ravel(local, (b,) * grid.dim)
    index = eqx.error_if(
        index,
        count > grid.capacity,
        f"jaxmpm: the particles touch more blocks of the block-sparse grid than its capacity "
        f"({grid.capacity}); raise the grid capacity (or its headroom)",
    )
    return index, Layout(block_of_slot=block_of_slot, count=count, slot_of_block=slot)


def coordinates(grid: Grid, layout: Layout) -> Int[Array, "nodes dim"]:
    """Box coordinates of every row of the nodal arrays (padding past the box's last node
    included: those rows receive nothing)."""
    b, d = grid.block, grid.dim
    corner = _unravel(layout.block_of_slot, grid.blocks) * b  # (slots, dim)
    within = jnp.asarray(np.indices((b,) * d).reshape(d, -1).T, jnp.int32)  # (b**d, dim)
    return (corner[:, None, :] + within[None]).reshape(-1, d)


def positions(grid: Grid, layout: Layout, dtype, first=0) -> Array:
    """Positions [m] of every row of the nodal arrays, as :meth:`Grid.node_positions`
    computes them (the same arithmetic, so the same numbers); ``first``: the grid node of
    the box's first along the first axis (a slab's box)."""
    c = coordinates(grid, layout)
    c = c.at[:, 0].add(first).astype(dtype)
    return jnp.stack([o + grid.dx * c[:, i] for i, o in enumerate(grid.origin)], axis=-1)


def to_dense(grid: Grid, layout: Layout, nodal) -> Array:
    """Nodal values on the box's nodes (flat C order), zero where no block is held."""
    c = coordinates(grid, layout)
    inside = jnp.all(c < jnp.asarray(grid.shape, jnp.int32)[None], axis=-1)
    flat = jnp.where(inside, ravel(c, grid.shape), grid.num_dense)
    out = jnp.zeros((grid.num_dense,) + nodal.shape[1:], nodal.dtype)
    live = jnp.arange(nodal.shape[0], dtype=jnp.int32) < layout.count * grid.block**grid.dim
    return out.at[jnp.where(live, flat, grid.num_dense)].add(nodal, mode="drop")


def count_blocks(grid: Grid, x: np.ndarray) -> int:
    """How many blocks the stencils of particles at ``x`` touch (NumPy; before a run)."""
    x = np.asarray(x)
    xi = (x - np.asarray(grid.origin, x.dtype)) * x.dtype.type(1.0 / grid.dx)
    base = np.clip(np.floor(xi).astype(np.int64), 0, np.asarray(grid.cells) - 1)
    strides = np.cumprod((1,) + grid.blocks[:0:-1])[::-1]
    touched = [
        ((base + np.asarray(offset)) // grid.block) @ strides
        for offset in np.ndindex(*(2,) * grid.dim)
    ]
    return int(np.unique(np.concatenate(touched)).size)
