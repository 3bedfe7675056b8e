"""Shape functions that tie particles to the nodes of their cell.

Shape functions are Massina, Roth & Gray's Table 1 (trilinear, 8 nodes per particle in 3D)
and their bilinear counterpart in 2D: with the normalised coordinates
``xi = (x_p - x_c) / dx`` of a particle inside its cell,

    N_a(xi) = prod_d [ (1 - xi_d) if a_d == 0 else xi_d ],   a in {0, 1}^dim,

    dN_a / dx_k = (1/dx) * (+1 if a_k == 1 else -1) * prod_{d != k} [ ... ].

They form a partition of unity, reproduce linear fields exactly, and their gradients sum
to zero (Chen & Brannon 2002, SAND2002-0482, section 2).
"""

from __future__ import annotations

import itertools
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from . import _blocks, _slabs
from ._grid import Grid


def stencil_offsets(dim: int) -> np.ndarray:
    """Node offsets ``a`` of the 2**dim nodes of a cell, in the order of Massina, Roth &
    Gray's Table 1 generalised to ``itertools.product`` order (x slowest)."""
    return np.array(list(itertools.product((0, 1), repeat=dim)), dtype=np.int32)


class Stencil(NamedTuple):
    """Shape-function values of every particle at the nodes of its cell.

    Computed once per step and shared by every transfer of that step.
    """

    index: Int[Array, "n k"]  # row of the node in the nodal arrays
    N: Float[Array, "n k"]  # N_ip
    dN: Float[Array, "n k dim"]  # grad N_ip [1/m]
    #: where the blocks of a block-sparse grid live this step (:mod:`._blocks`); None on
    #: the dense grid, whose rows are the nodes' flat index
    layout: Any = None


def base_cell(grid: Grid, x):
    """The cell of every particle (``(n, dim)`` integer coordinates), clamped to the grid,
    and its normalised position ``(x - origin) / dx``."""
    xi = (x - jnp.asarray(grid.origin, x.dtype)[None]) * jnp.asarray(1.0 / grid.dx, x.dtype)
    base = jnp.clip(
        jnp.floor(xi).astype(jnp.int32), 0, jnp.asarray(grid.cells, jnp.int32)[None] - 1
    )
    return base, xi


def block_order(grid: Grid, x, block: int = 4) -> Int[Array, " n"]:
    """The order that sorts particles at ``x`` by the block of their base cell (blocks of
    the grid's block size, or of ``block`` cells on a dense grid), then by the cell in the
    block: neighbours in memory then scatter to neighbouring nodes.  Stable; traceable."""
    b = grid.block or block
    cell = base_cell(grid, x)[0]
    blocks = tuple(-(-c // b) for c in grid.cells)
    key = _blocks.ravel(cell // b, blocks) * b**grid.dim + _blocks.ravel(cell % b, (b,) * grid.dim)
    return jnp.argsort(key, stable=True).astype(jnp.int32)


def _factors(grid: Grid, x):
    """Base cell, one-dimensional factors ``w_d(a_d)`` and their derivatives ``dw_d/dx_d``
    of every particle at every node of its cell: ``(n, dim)``, ``(n, k, dim)`` twice."""
    dim = grid.dim
    offsets = stencil_offsets(dim)  # (k, dim)
    inv_dx = 1.0 / grid.dx
    base, xi = base_cell(grid, x)
    frac = xi - base.astype(x.dtype)  # in [0, 1) inside the grid
    w1 = jnp.stack([1.0 - frac, frac], axis=-1)  # (n, dim, 2)
    d1 = jnp.broadcast_to(jnp.asarray([-inv_dx, inv_dx], x.dtype), w1.shape)
    axes = np.arange(dim)
    return base, w1[:, axes[None, :], offsets], d1[:, axes[None, :], offsets]


def _others(dim, *skip):
    return [d for d in range(dim) if d not in skip]


def stencil(grid: Grid, x: Float[Array, "n dim"], active=None) -> Stencil:
    """Bilinear (2D) / trilinear (3D) shape functions of particles at ``x``.

    Particles outside the grid are clamped to its boundary cells; callers check
    :meth:`Grid.contains` and stop the run where that matters.  On a block-sparse grid the
    blocks are those that the ``active`` particles touch (all of them if None).
    """
    dim = grid.dim
    base, fac, dfac = _factors(grid, x)
    N = jnp.prod(fac, axis=-1)
    # dN/dx_k = dfac_k * prod_{d != k} fac_d  (no division, so it is exact at fac = 0)
    dN = jnp.stack(
        [dfac[..., k] * jnp.prod(fac[..., _others(dim, k)], axis=-1) for k in range(dim)], axis=-1
    )
    node = base[:, None, :] + stencil_offsets(dim)[None]
    if grid.slabs:  # this device's box of nodes
        node = _slabs.local(grid, node)
    if grid.block:
        index, layout = _blocks.assign(grid, node, active)
        return Stencil(index=index, N=N, dN=dN, layout=layout)
    strides = np.cumprod((1,) + grid.box[:0:-1])[::-1].astype(np.int32)  # C order
    index = jnp.sum(node * strides[None, None], axis=-1, dtype=jnp.int32)
    return Stencil(index=index, N=N, dN=dN)


def node_positions(grid: Grid, s: Stencil, dtype) -> Float[Array, "nodes dim"]:
    """Positions [m] of the rows of the nodal arrays of a step on stencil ``s``."""
    if grid.block:
        first = _slabs.first_node(grid) if grid.slabs else 0
        return _blocks.positions(grid, s.layout, dtype, first)
    if grid.slabs:
        return _slabs.positions(grid, dtype)
    return grid.node_positions(dtype).reshape(-1, grid.dim)


def hessian_pairs(dim: int) -> list[tuple[int, int]]:
    """The axis pairs ``a < b`` of the shape functions' second derivatives that can be
    non-zero (within a cell ``H_aa = 0`` and ``H_ab = H_ba``)."""
    return list(itertools.combinations(range(dim), 2))


def stencil_hessian_pairs(grid: Grid, x: Float[Array, "n dim"]) -> Float[Array, "n k pairs"]:
    """The independent second derivatives of the shape functions, ``H_ab = dfac_a dfac_b
    prod_{d != a, b} fac_d`` for the pairs of :func:`hessian_pairs`: 3 numbers per
    particle-node in 3D instead of 9 (the adjoint's arrays that read them are memory-bound)."""
    _, fac, dfac = _factors(grid, x)
    return jnp.stack(
        [
            dfac[..., a] * dfac[..., b] * jnp.prod(fac[..., _others(grid.dim, a, b)], axis=-1)
            for a, b in hessian_pairs(grid.dim)
        ],
        -1,
    )


def stencil_hessian(grid: Grid, x: Float[Array, "n dim"]) -> Float[Array, "n k dim dim"]:
    """Second derivatives ``d^2 N_ip / dx_a dx_b`` of the shape functions, the full matrix
    of :func:`stencil_hessian_pairs` (zero on the diagonal within a cell, symmetric).  The
    tangent of the gradients for a displacement ``dx`` is ``H . dx`` (forward mode,
    :mod:`.forward`)."""
    dim = grid.dim
    Hp = stencil_hessian_pairs(grid, x)
    zero = jnp.zeros_like(Hp[..., 0])
    H = [[zero] * dim for _ in range(dim)]
    for i, (a, b) in enumerate(hessian_pairs(dim)):
        H[a][b] = H[b][a] = Hp[..., i]
    return jnp.stack([jnp.stack(row, -1) for row in H], -2)


def hessian_apply(Hp, u, dim: int):
    """``sum_b H_ab u_b`` for every axis ``a`` from the pair entries ``Hp[..., pair]`` and
    ``u[..., b]`` (broadcast against each other): shape ``(..., dim)``."""
    out = [[] for _ in range(dim)]
    for i, (a, b) in enumerate(hessian_pairs(dim)):
        out[a].append(Hp[..., i] * u[..., b])
        out[b].append(Hp[..., i] * u[..., a])
    return jnp.stack([sum(terms[1:], terms[0]) for terms in out], -1)
