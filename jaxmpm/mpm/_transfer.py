"""The particle-grid transfers: the only scatters and gathers of the MPM step.

All channels of one transfer go in one scatter: on the CPU the scatter is the cost, and its
price is per index, not per channel.  The ``*_last`` variants carry a trailing tangent axis
(the fused forward rule); :func:`pack` and :func:`unpack` put a primal and its tangents in
one transfer.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._grid import Grid
from ._shape import Stencil
from ._slabs import exchange


def p2g(grid: Grid, s: Stencil, values: Float[Array, "n k c"]) -> Float[Array, "nodes c"]:
    """Scatter-add per particle-node contributions onto the flat node array.

    All channels of one transfer go in one scatter: on the CPU the scatter is the cost,
    and its price is per index, not per channel.
    """
    c = values.shape[-1]
    out = jnp.zeros((grid.num_nodes, c), values.dtype)
    out = out.at[s.index.reshape(-1)].add(values.reshape(-1, c), mode="promise_in_bounds")
    if grid.slabs:  # the neighbours' sums on the nodes this device shares with them
        return exchange(grid, out, s.layout)
    return grid.total(out)  # over the devices that share the particles, if any


def g2p(s: Stencil, nodal: Float[Array, "nodes c"]) -> Float[Array, "n k c"]:
    """Gather nodal values at each particle's stencil nodes."""
    return nodal.at[s.index].get(mode="promise_in_bounds")


def p2g_last(grid: Grid, s: Stencil, values) -> Array:
    """:func:`p2g` of ``(n, k, c, K)`` values with a trailing tangent axis -> ``(nodes, c, K)``."""
    return p2g(grid, s, values.reshape(values.shape[:2] + (-1,))).reshape((-1,) + values.shape[2:])


def g2p_last(s: Stencil, nodal) -> Array:
    """:func:`g2p` of ``(nodes, c, K)`` nodal values -> ``(n, k, c, K)``."""
    return g2p(s, nodal.reshape(nodal.shape[0], -1)).reshape(s.index.shape + nodal.shape[1:])


def pack(primal, tangent):
    """``(..., c)`` and ``(..., c, K)`` -> ``(..., c (1 + K))``: one transfer for both."""
    both = jnp.concatenate([primal[..., None], tangent], -1)
    return both.reshape(both.shape[:-2] + (-1,))


def unpack(a, c: int):
    """The inverse of :func:`pack`."""
    a = a.reshape(a.shape[:-1] + (c, -1))
    return a[..., 0], a[..., 1:]
