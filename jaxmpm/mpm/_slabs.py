"""A grid cut into slabs along its first axis, one per device (a domain decomposition).

With ``S = cells[0] / slabs`` cells per slab, device ``r`` owns the cells ``r S .. r S +
S - 1`` along the first axis and the particles that lie in them (:func:`owner`, from the
same base cell as their shape functions).  It holds the nodes ``r S - 1 .. r S + S`` (its
*box*, :attr:`Grid.box`): the stencils of its particles reach nodes ``r S .. r S + S``, and
one more layer on either side gives the box the same two-layer strip at each end that the
neighbour's box begins or ends with.  A transfer to the grid scatters into the device's
box, then :func:`exchange` adds the neighbours' partial sums on those strips (two
``ppermute``: a collective permute to each neighbour), after which every node of every box
holds its full sum, and the grid update is local.  Gathers read the box.  Particles that
cross into a neighbour's slab migrate between steps (:mod:`jaxmpm.mpm._parallel`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import _blocks
from ._grid import Grid


def _rank(grid: Grid):
    return jax.lax.axis_index(grid.particle_axis)


def _cells(grid: Grid) -> int:
    return grid.cells[0] // grid.slabs


def first_node(grid: Grid):
    """The first node of this device's box along the first axis (traced)."""
    return _rank(grid) * _cells(grid) - 1


def local(grid: Grid, node):
    """Box coordinates of nodes given by grid coordinates ``node`` (``(..., dim)``):
    clipped into the box, which changes only those of particles this device does not own
    (their weights are zero)."""
    first = jnp.clip(node[..., 0] - first_node(grid), 0, grid.box[0] - 1)
    return node.at[..., 0].set(first)


def positions(grid: Grid, dtype):
    """Positions [m] of the nodes of this device's box (flat C order), as
    :meth:`Grid.node_positions` computes them for the same nodes."""
    i0 = first_node(grid) + jnp.arange(grid.box[0], dtype=jnp.int32)
    axes = [grid.origin[0] + grid.dx * i0.astype(dtype)] + [
        o + grid.dx * jnp.arange(n, dtype=dtype) for o, n in zip(grid.origin[1:], grid.box[1:])
    ]
    return jnp.stack(jnp.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, grid.dim)


def exchange(grid: Grid, nodal, layout=None):
    """Partial nodal sums of this device's particles -> full sums on every node of its box:
    each two-layer strip at an end of the box gets the neighbour's partial sums on the same
    nodes (on a block-sparse grid, ``layout``'s: the strips' nodes that a block of either
    box holds).  Linear, and its own transpose (the adjoint's scatters use it unchanged)."""
    s, n, ax = _cells(grid), grid.slabs, grid.particle_axis
    to_right, to_left = [(i, i + 1) for i in range(n - 1)], [(i + 1, i) for i in range(n - 1)]
    if not grid.block:
        a = nodal.reshape((grid.box[0], -1) + nodal.shape[1:])
        from_left = jax.lax.ppermute(a[s:], ax, to_right)
        from_right = jax.lax.ppermute(a[:2], ax, to_left)
        return a.at[:2].add(from_left).at[s:].add(from_right).reshape(nodal.shape)
    low, high = _strip_rows(grid, layout, 0), _strip_rows(grid, layout, s)
    from_left = jax.lax.ppermute(nodal.at[high].get(mode="fill", fill_value=0), ax, to_right)
    from_right = jax.lax.ppermute(nodal.at[low].get(mode="fill", fill_value=0), ax, to_left)
    return nodal.at[low].add(from_left, mode="drop").at[high].add(from_right, mode="drop")


def _strip_rows(grid: Grid, layout, j0: int):
    """Rows of a block-sparse box's nodes in the layers ``j0, j0 + 1`` of its first axis
    (past the last row, so dropped, where no block holds them)."""
    b, d = grid.block, grid.dim
    c = np.indices((2,) + grid.box[1:]).reshape(d, -1).T
    c[:, 0] += j0
    slot = layout.slot_of_block[_blocks.ravel(jnp.asarray(c // b), grid.blocks)]
    row = slot * b**d + _blocks.ravel(jnp.asarray(c % b), (b,) * d)
    return jnp.where(slot < grid.capacity, row, grid.num_nodes)


def owned(grid: Grid, dtype, layout=None):
    """Each row's share of its node, one over the number of boxes that hold the node (two
    on the layers that neighbouring boxes share, where both hold it): over all devices,
    every node of the grid counts once (for sums over nodes, such as the cotangents of the
    model's parameters).  Zero on the rows of a block-sparse grid that no block uses."""
    held = jnp.ones((grid.num_nodes, 1), dtype)
    if grid.block:
        used = jnp.arange(grid.num_nodes) < layout.count * grid.block**grid.dim
        held = held * used[:, None]
    copies = exchange(grid, held, layout)
    return jnp.where(held > 0, 1.0 / jnp.maximum(copies, 1.0), 0.0)[:, 0]


def owner(grid: Grid, base0):
    """The slab of particles in base cell ``base0`` along the first axis."""
    return base0 // _cells(grid)
