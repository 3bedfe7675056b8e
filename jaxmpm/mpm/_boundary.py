"""Boundary conditions on nodal velocities (and, for the sphere, on particles).

Semantics, with ``n`` the unit normal pointing out of the obstacle into the free region:

* ``sticky``:   ``v <- 0``
* ``slip``:     ``v <- v - n (v . n)``
* ``separate``: ``v <- v - n min(v . n, 0)`` (motion into the obstacle removed, leaving allowed)

Conditions act on nodal momentum, which is nodal velocity times a positive mass, so the
same projection applies.
"""

from __future__ import annotations

import abc
import functools

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..errors import ConfigError, require
from ._grid import Grid

KINDS = ("none", "sticky", "slip", "separate")


def project(kind: str, v, n):
    """Apply a boundary ``kind`` to velocities ``v`` with outward normals ``n``."""
    vn = jnp.sum(v * n, axis=-1, keepdims=True)
    if kind == "sticky":
        return jnp.zeros_like(v)
    if kind == "slip":
        return v - n * vn
    if kind == "separate":
        return v - n * jnp.minimum(vn, 0)
    raise ConfigError(f"boundary kind = {kind!r} is invalid: must be one of {KINDS[1:]}")


class AbstractBoundary(eqx.Module):
    @abc.abstractmethod
    def apply_grid(
        self, grid: Grid, nodes: Float[Array, "nodes dim"], p: Float[Array, "nodes dim"]
    ) -> Float[Array, "nodes dim"]:
        """Constrain nodal momentum (or velocity) ``p`` at node positions ``nodes``."""

    def apply_particles(self, x, v):
        """Constrain particle velocities; most boundaries act on the grid only."""
        return v

    def absorb(self, grid: Grid, nodes, m, p, dt):
        """The updated nodal momentum ``p`` (after the step's forces and the conditions of
        :meth:`apply_grid`) with the boundary's own implicit forces, given the nodal mass
        ``m`` and the step ``dt``; none for most boundaries (the dashpots of
        :class:`~jaxmpm.mpm.Dashpots` have some)."""
        return p


class BoxWalls(AbstractBoundary):
    """Walls on the faces of the grid box.

    Attributes:
        kinds: per axis a pair ``(low, high)`` of boundary kinds (``none`` for an open face).
        layers: how many node layers at each face belong to the wall (>= 1).
    """

    kinds: tuple[tuple[str, str], ...] = eqx.field(static=True)
    layers: int = eqx.field(static=True, default=1)

    def __check_init__(self):
        for pair in self.kinds:
            for k in pair:
                require(k in KINDS, "wall kind", k, f"one of {KINDS}")
        require(self.layers >= 1, "wall layers", self.layers, "an integer >= 1")

    def apply_grid(self, grid, nodes, p):
        require(
            len(self.kinds) == grid.dim,
            "wall kinds",
            self.kinds,
            f"one (low, high) pair per axis ({grid.dim})",
        )
        return apply_walls(grid, nodes, p, self.kinds, self.layers)


def apply_walls(grid: Grid, nodes, p, kinds, layers: int):
    """Wall conditions ``kinds`` on ``layers`` node layers at each face of the box, on the
    nodal momentum (or velocity) ``p`` at node positions ``nodes``."""
    keep, separate = wall_masks(grid, nodes, kinds, layers)
    if keep is not None:  # sticky and slip: one per-component multiplier
        p = p * jnp.asarray(keep, p.dtype)
    for axis, sign, mask in separate:
        n = np.zeros(grid.dim)
        n[axis] = sign
        separated = project("separate", p, jnp.asarray(n, p.dtype)[None])
        p = jnp.where(jnp.asarray(mask)[:, None], separated, p)
    return p


def wall_masks(grid: Grid, nodes, kinds, layers):
    """The wall nodes: a (nodes, dim) 0/1 multiplier for sticky and slip faces (None if
    there are none), and (axis, sign, node mask) for separate faces.  Static on the dense
    grid; on a block-sparse one or a device's slab, from the box coordinates of this
    step's rows."""
    if not (grid.block or grid.slabs):
        return _dense_wall_masks(grid, kinds, layers)
    origin = jnp.asarray(grid.origin, nodes.dtype)
    idx = jnp.rint((nodes - origin[None]) / jnp.asarray(grid.dx, nodes.dtype)).astype(jnp.int32)
    return _masks(jnp, idx, grid, kinds, layers)


@functools.lru_cache(maxsize=32)
def _dense_wall_masks(grid: Grid, kinds, layers):
    idx = np.indices(grid.shape).reshape(grid.dim, -1).T
    return _masks(np, idx, grid, kinds, layers)


def _masks(xp, idx, grid: Grid, kinds, layers):
    keep = xp.ones(idx.shape, np.float32 if xp is jnp else np.float64)
    separate = []
    for axis, (low, high) in enumerate(kinds):
        for kind, sign, mask in (
            (low, 1.0, idx[:, axis] < layers),
            (high, -1.0, idx[:, axis] > grid.cells[axis] - layers),
        ):
            if kind == "sticky":
                keep = xp.where(mask[:, None], 0.0, keep)
            elif kind == "slip":
                keep = _zero_at(xp, keep, mask, axis)
            elif kind == "separate" and (xp is jnp or mask.any()):
                separate.append((axis, sign, mask))
    if all(kind in ("none", "separate") for pair in kinds for kind in pair):
        keep = None
    elif xp is np and keep.all():
        keep = None
    return keep, tuple(separate)


def _zero_at(xp, keep, mask, axis):
    column = xp.arange(keep.shape[1]) == axis
    return xp.where(mask[:, None] & column[None], 0.0, keep)


class ReflectingSphere(AbstractBoundary):
    """A rigid sphere (the rest of the planet): nodes and particles inside it lose the
    velocity component that points into it (``separate`` semantics).

    Attributes:
        centre: sphere centre [m] in grid coordinates.
        radius: sphere radius [m].
    """

    centre: Float[Array, " dim"]
    radius: Float[Array, ""]

    def __init__(self, centre, radius, dtype=None):
        self.centre = jnp.asarray(centre, dtype)
        self.radius = jnp.asarray(radius, dtype)

    def _constrain(self, x, v):
        r = x - jnp.broadcast_to(self.centre.astype(x.dtype), x.shape)
        d2 = jnp.sum(r * r, axis=-1, keepdims=True)
        inside = d2 < self.radius.astype(x.dtype) ** 2
        safe = jnp.where(d2 > 0, d2, 1.0)  # double where: finite gradients at the centre
        n = jnp.where(d2 > 0, r / jnp.sqrt(safe), 0.0)
        return jnp.where(inside, project("separate", v, n), v)

    def apply_grid(self, grid, nodes, p):
        return self._constrain(nodes.astype(p.dtype), p)

    def apply_particles(self, x, v):
        return self._constrain(x, v)


class SphericalSides(AbstractBoundary):
    """Rollers on the four sides of a patch of a sphere's outer shell: the side surfaces of
    constant track angle ``phi = atan2(r_x, r_z)`` and cross angle
    ``lam = atan2(r_y, hypot(r_x, r_z))`` about ``centre`` (``r = x - centre``, the patch
    about the ``+z`` pole).  Nodes closer to the centre than ``top`` whose ``phi`` or ``lam``
    lies beyond the patch's range lose the velocity component normal to that side (``slip``
    semantics); the patch's edges are held as if the shell went on beyond them.

    Attributes:
        centre: sphere centre [m] in grid coordinates.
        top: radius [m] below which the sides hold.
        phi, lam: the patch's ``(low, high)`` angles [rad].
    """

    centre: Float[Array, " dim"]
    top: Float[Array, ""]
    phi: Float[Array, " 2"]
    lam: Float[Array, " 2"]

    def __init__(self, centre, top, phi, lam, dtype=None):
        require(phi[0] < phi[1] and lam[0] < lam[1], "side angles", (phi, lam), "low < high")
        self.centre = jnp.asarray(centre, dtype)
        self.top = jnp.asarray(top, dtype)
        self.phi = jnp.asarray(phi, dtype)
        self.lam = jnp.asarray(lam, dtype)

    def apply_grid(self, grid, nodes, p):
        r = nodes.astype(p.dtype) - jnp.broadcast_to(self.centre.astype(p.dtype), nodes.shape)
        rho = jnp.hypot(r[:, 0], r[:, 2])
        phi, lam = jnp.arctan2(r[:, 0], r[:, 2]), jnp.arctan2(r[:, 1], rho)
        below = jnp.sum(r * r, -1) < self.top.astype(p.dtype) ** 2
        zero = jnp.zeros_like(phi)
        sides = (
            (phi, self.phi, jnp.stack([jnp.cos(phi), zero, -jnp.sin(phi)], -1)),
            (
                lam,
                self.lam,
                jnp.stack(
                    [-jnp.sin(lam) * jnp.sin(phi), jnp.cos(lam), -jnp.sin(lam) * jnp.cos(phi)], -1
                ),
            ),
        )
        for angle, (lo, hi), n in sides:
            beyond = below & ((angle < lo.astype(p.dtype)) | (angle > hi.astype(p.dtype)))
            p = jnp.where(beyond[:, None], project("slip", p, n), p)
        return p
