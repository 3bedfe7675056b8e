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


def exchange(grid: Grid, nodal):
    """Partial nodal sums of this device's particles -> full sums on every node of its box:
    each two-layer strip at an end of the box gets the neighbour's partial sums on the same
    nodes.  Linear, and its own transpose (the adjoint's scatters use it unchanged)."""
    s, n = _cells(grid), grid.slabs
    a = nodal.reshape((grid.box[0], -1) + nodal.shape[1:])
    ax = grid.particle_axis
    from_left = jax.lax.ppermute(a[s:], ax, [(i, i + 1) for i in range(n - 1)])
    from_right = jax.lax.ppermute(a[:2], ax, [(i + 1, i) for i in range(n - 1)])
    return a.at[:2].add(from_left).at[s:].add(from_right).reshape(nodal.shape)


def owned(grid: Grid, dtype):
    """1 on the nodes of this device's box that it owns, 0 on the copies of its
    neighbours' nodes: over all devices, every node of the grid counts once (for sums over
    nodes, such as the cotangents of the model's parameters)."""
    r, j = _rank(grid), jnp.arange(grid.box[0])
    own = ((j >= 1) & (j <= _cells(grid))) | ((j == 0) & (r == 0))
    own |= (j == grid.box[0] - 1) & (r == grid.slabs - 1)
    return jnp.repeat(own.astype(dtype), int(np.prod(grid.box[1:])))


def owner(grid: Grid, base0):
    """The slab of particles in base cell ``base0`` along the first axis."""
    return base0 // _cells(grid)
