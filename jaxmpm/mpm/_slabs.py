"""A grid cut into slabs along its first axis, one per device (a domain decomposition).

With the slab edges ``e_0 = 0 < e_1 < ... < e_N = cells[0]`` (:attr:`Grid.slab_edges`),
device ``r`` owns the cells ``e_r .. e_{r+1} - 1`` along the first axis and the particles
that lie in them (:func:`owner`, from the same base cell as their shape functions).  It
holds the nodes from ``e_r - 1`` on (its *box*, :attr:`Grid.box`, as wide as the widest
slab plus two layers): the stencils of its particles reach nodes ``e_r .. e_{r+1}``, and
one more layer on either side gives the box the same two-layer strip at each end of its
slab that the neighbour's box begins or ends with.  A transfer to the grid scatters into
the device's box, then :func:`exchange` adds the neighbours' partial sums on those strips
(two ``ppermute``: a collective permute to each neighbour), after which every node of
every box holds its full sum, and the grid update is local.  Gathers read the box.
Particles that cross into a neighbour's slab migrate between steps
(:mod:`jaxmpm.mpm._parallel`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import _blocks
from ._grid import Grid


def _rank(grid: Grid):
    return jax.lax.axis_index(grid.particle_axis)


def _edges(grid: Grid):
    return jnp.asarray(grid.slab_edges, jnp.int32)


def neighbours(n: int):
    """The permutations of a collective permute to the right and to the left neighbour
    among ``n`` devices in a row (the ends send to nobody and receive zeros)."""
    return [(i, i + 1) for i in range(n - 1)], [(i + 1, i) for i in range(n - 1)]


def _width(grid: Grid):
    """Cells of this device's slab (traced)."""
    r = _rank(grid)
    return _edges(grid)[r + 1] - _edges(grid)[r]


def first_node(grid: Grid):
    """The first node of this device's box along the first axis (traced)."""
    return _edges(grid)[_rank(grid)] - 1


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
    s, n, ax = _width(grid), grid.slabs, grid.particle_axis
    to_right, to_left = neighbours(n)
    if not grid.block:
        a = nodal.reshape((grid.box[0], -1) + nodal.shape[1:])
        high = jax.lax.dynamic_slice_in_dim(a, s, 2)
        from_left = jax.lax.ppermute(high, ax, to_right)
        from_right = jax.lax.ppermute(a[:2], ax, to_left)
        a = a.at[:2].add(from_left)
        high = jax.lax.dynamic_slice_in_dim(a, s, 2) + from_right
        return jax.lax.dynamic_update_slice_in_dim(a, high, s, 0).reshape(nodal.shape)
    low, high = _strip_rows(grid, layout, 0), _strip_rows(grid, layout, s)
    from_left = jax.lax.ppermute(nodal.at[high].get(mode="fill", fill_value=0), ax, to_right)
    from_right = jax.lax.ppermute(nodal.at[low].get(mode="fill", fill_value=0), ax, to_left)
    return nodal.at[low].add(from_left, mode="drop").at[high].add(from_right, mode="drop")


def _strip_rows(grid: Grid, layout, j0):
    """Rows of a block-sparse box's nodes in the layers ``j0, j0 + 1`` of its first axis
    (past the last row, so dropped, where no block holds them)."""
    b, d = grid.block, grid.dim
    c = jnp.asarray(np.indices((2,) + grid.box[1:]).reshape(d, -1).T)
    c = c.at[:, 0].add(j0)
    slot = layout.slot_of_block[_blocks.ravel(c // b, grid.blocks)]
    row = slot * b**d + _blocks.ravel(c % b, (b,) * d)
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
    return jnp.searchsorted(_edges(grid)[1:-1], base0, side="right").astype(jnp.int32)


def balanced_edges(cells: int, slabs: int, base0) -> tuple[int, ...]:
    """Slab edges that give each of ``slabs`` slabs of a first axis of ``cells`` cells about
    as many of the particles in base cells ``base0`` (NumPy), each slab at least 2 cells."""
    count = np.bincount(np.asarray(base0), minlength=cells)
    below = np.concatenate([[0], np.cumsum(count)])  # particles below each cell edge
    edges = [0]
    for r in range(1, slabs):
        want = below[-1] * r / slabs
        e = int(np.searchsorted(below, want, side="left"))  # below[e - 1] < want <= below[e]
        if e > 0 and want - below[e - 1] < below[min(e, cells)] - want:
            e -= 1  # the nearer edge
        lo, hi = edges[-1] + 2, cells - 2 * (slabs - r)  # room for this slab and the rest
        edges.append(int(np.clip(e, lo, hi)))
    return tuple(edges + [cells])
