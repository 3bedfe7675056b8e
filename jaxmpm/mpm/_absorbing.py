"""Absorbing boundaries: the viscous dashpots of Lysmer & Kuhlemeyer (1969).

A boundary surface ``Gamma`` of a truncated domain carries the traction of the medium that
would go on beyond it, for waves that leave through it at normal incidence:

    t = -rho c_p (v . n) n - rho c_s (v - (v . n) n),

which a plane P or S wave meets without reflection (the medium's impedances ``rho c_p``
and ``rho c_s``); oblique waves reflect a little (a few per cent of their energy up to
about 60 degrees).  On the grid the traction's weak form ``int_Gamma N_i t dGamma`` is
lumped at the nodes: node ``i`` carries the area ``A_i = int_Gamma N_i dGamma`` (from
quadrature points on ``Gamma``, see :func:`dashpots`), the area-weighted normal ``n_i``
and the impedances ``Z_i = int_Gamma N_i rho c dGamma``, and its momentum update becomes

    (m_i I + dt C_i) v_i^{n+1} = p_i^{n+1},   C_i = Z_p,i n_i n_i^T + Z_s,i (I - n_i n_i^T),

implicit in the dashpot (which the explicit step could not carry at nodes that material
barely fills: ``dt Z / m`` is about twice the Courant number at a half-filled boundary
node, and unbounded as the node empties); its inverse is closed-form.  The dashpots take
no static load: a boundary that must carry the resting state's weight needs it from
elsewhere (the balance field, :mod:`jaxmpm.mpm._balance`, or a support condition).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..errors import require
from ._balance import _dense, balance_at
from ._boundary import AbstractBoundary
from ._grid import Grid
from ._shape import stencil
from ._transfer import p2g


class Dashpots(AbstractBoundary):
    """Lysmer-Kuhlemeyer dashpots at the nodes of a boundary surface (see the module).

    Attributes:
        table: on the dense box's nodes, the unit normal ``n_i`` (``dim`` columns), then
            the normal and shear impedances ``Z_p,i`` and ``Z_s,i`` [kg/s] (``A_i rho
            c``; 0 away from the surface).  Build it with :func:`dashpots`.
    """

    table: Float[Array, "nodes c"]

    def apply_grid(self, grid, nodes, p):
        return p

    def absorb(self, grid, nodes, m, p, dt):
        t = balance_at(grid, self.table.astype(p.dtype), nodes)
        dim = nodes.shape[-1]
        n, zp, zs = t[:, :dim], t[:, dim], t[:, dim + 1]
        mp, ms = m + dt * zp, m + dt * zs
        # m / (m + dt Z) and dt (Z_p - Z_s) / (m + dt Z_p), 0 at empty nodes off the
        # surface (double where: finite gradients there)
        tangent = _ratio(m, ms)
        normal = _ratio(dt * (zp - zs), mp)
        pn = jnp.sum(p * n, -1)
        return tangent[:, None] * (p - (normal * pn)[:, None] * n)


def _ratio(a, b):
    ok = b > 0
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def dashpots(
    grid: Grid,
    points,
    areas,
    normals,
    density,
    p_speed,
    s_speed,
) -> Dashpots:
    """:class:`Dashpots` on the surface sampled by quadrature ``points`` (``(q, dim)``,
    positions [m] on the grid) with ``areas`` (``(q,)``: lengths [m] in 2D, areas [m^2] in
    3D, per unit depth in plane strain), unit ``normals`` (``(q, dim)``; their sign does
    not matter) and the medium beyond: ``density`` [kg/m^3], ``p_speed`` and ``s_speed``
    [m/s] (scalars or one per point).  Traceable and differentiable in all of them.

    The nodal areas are exact for the linear shape functions when the points are a
    midpoint rule of the surface at no more than half the node spacing.
    """
    points = jnp.asarray(points)
    dtype = points.dtype
    q = points.shape[0]
    areas = jnp.broadcast_to(jnp.asarray(areas, dtype), (q,))
    normals = jnp.asarray(normals, dtype)
    require(
        points.ndim == 2 and points.shape[1] == grid.dim and normals.shape == points.shape,
        "dashpot points and normals",
        (points.shape, normals.shape),
        f"two arrays of shape (q, {grid.dim})",
    )
    rho = jnp.broadcast_to(jnp.asarray(density, dtype), (q,))
    zp = rho * jnp.broadcast_to(jnp.asarray(p_speed, dtype), (q,))
    zs = rho * jnp.broadcast_to(jnp.asarray(s_speed, dtype), (q,))
    g = _dense(grid)
    s = stencil(g, points)
    w = s.N * areas[:, None]  # (q, k): each point's area share at its nodes
    channels = jnp.concatenate(
        [
            w[..., None] * normals[:, None],
            (w * zp[:, None])[..., None],
            (w * zs[:, None])[..., None],
        ],
        -1,
    )
    out = p2g(g, s, channels)
    an = out[:, : grid.dim]
    size = jnp.sqrt(jnp.sum(an * an, -1, keepdims=True))
    ok = size > 0
    n = jnp.where(ok, an / jnp.where(ok, size, 1.0), 0.0)
    return Dashpots(jnp.concatenate([n, out[:, grid.dim :]], -1))


def face_points(grid: Grid, axis: int, side: str, per_cell: int = 2):
    """Quadrature points (midpoint rule, ``per_cell`` per cell edge) on the face of the box
    at the low or high end of ``axis``, with their areas and the face's normal: the
    arguments ``points, areas, normals`` of :func:`dashpots` for a boundary on that face."""
    require(0 <= axis < grid.dim, "face axis", axis, f"in [0, {grid.dim})")
    require(side in ("low", "high"), "face side", side, "'low' or 'high'")
    require(per_cell >= 2, "points per cell", per_cell, ">= 2 (exact nodal areas)")
    h = grid.dx / per_cell
    axes = []
    for a in range(grid.dim):
        lo = grid.origin[a]
        if a == axis:
            # the high face's nodes from just inside their cells (the last cell's stencil)
            top = np.nextafter(lo + grid.cells[a] * grid.dx, -np.inf)
            axes.append(np.array([lo if side == "low" else top]))
        else:
            axes.append(lo + (np.arange(grid.cells[a] * per_cell) + 0.5) * h)
    points = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, grid.dim)
    normals = np.zeros_like(points)
    normals[:, axis] = 1.0
    return points, np.full(len(points), h ** (grid.dim - 1)), normals
