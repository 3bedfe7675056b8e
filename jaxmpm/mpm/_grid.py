"""The background grid: a uniform Cartesian box of nodes (static discretisation).

Nodes sit at ``origin + dx * index``; cell ``c`` spans nodes ``c`` and ``c + 1`` along
every axis.  A 2D grid is plane strain, or, with ``axisymmetric=True``, the meridian
half-plane ``(r, z)`` of a body of revolution about the axis ``r = 0`` (its first axis).

A grid with ``block > 0`` is *block-sparse*: its nodes live in blocks of ``block`` nodes
along every axis, and only the blocks that particles touch hold nodal values, in at most
``capacity`` slots (:mod:`jaxmpm.mpm._blocks`).  Positions, cells and shape functions are
those of the same box; only the layout of the nodal arrays differs.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..errors import require


class Grid(eqx.Module):
    """A uniform Cartesian grid: static discretisation, no array leaves.

    Attributes:
        origin: position of node 0 [m], one entry per axis.
        dx: node spacing [m] (equal along every axis).
        cells: number of cells per axis; there are ``cells + 1`` nodes per axis.
        axisymmetric: 2D only: axes ``(r, z)``, the symmetry axis at ``r = 0`` on the
            first row of nodes (``origin[0] == 0``).  Particles stand for rings: their
            masses and volumes are those of the ring (``2 pi r`` times the cross-section),
            their stress carries the hoop component (all six Voigt components, ``zz``
            the hoop ``theta theta``), and the step adds the hoop strain rate ``v_r / r``
            and the hoop force; nodes on the axis have ``v_r = 0``.
        block: nodes per block edge of a block-sparse grid; 0 for the dense box.
        capacity: the blocks a block-sparse grid can hold (its nodal arrays have
            ``(capacity + 1) block**dim`` rows, the last block a sink for the particles
            off the grid); see :meth:`sparse`.
        particle_axis: the name of a mesh axis over which the particles are split, for one
            simulation run inside ``jax.shard_map`` over several devices (each device its
            share of the particles and the whole grid: every transfer to the grid, the
            block layout and the step's checks sum over the axis); None on one device.
            See :meth:`over`.
        slabs: with ``particle_axis``, the number of slabs (one per device) into which the
            box is cut along its first axis, for a domain decomposition: each device holds
            the nodes of its slab and one more layer on either side, and the particles
            whose cell lies in its slab (:mod:`jaxmpm.mpm._slabs`); 0 for the particle
            decomposition with the grid whole on each device.
        slab_edges: the first cell of every slab and the end of the last (``slabs + 1``
            increasing cell indices from 0 to ``cells[0]``, each slab at least 2 cells);
            by default slabs of equal widths (``cells[0]`` must then be a multiple of
            ``slabs``).
    """

    origin: tuple[float, ...] = eqx.field(static=True)
    dx: float = eqx.field(static=True)
    cells: tuple[int, ...] = eqx.field(static=True)
    axisymmetric: bool = eqx.field(static=True)
    block: int = eqx.field(static=True)
    capacity: int = eqx.field(static=True)
    particle_axis: str | None = eqx.field(static=True)
    slabs: int = eqx.field(static=True)
    slab_edges: tuple[int, ...] = eqx.field(static=True)

    def __init__(
        self,
        origin,
        dx,
        cells,
        axisymmetric: bool = False,
        block=0,
        capacity=0,
        particle_axis=None,
        slabs=0,
        slab_edges=None,
    ):
        self.origin = tuple(float(o) for o in origin)
        self.dx = float(dx)
        self.cells = tuple(int(c) for c in cells)
        self.axisymmetric = bool(axisymmetric)
        self.block = int(block)
        self.capacity = int(capacity)
        self.particle_axis = particle_axis
        self.slabs = int(slabs)
        if slab_edges is None and self.slabs and self.cells[0] % self.slabs == 0:
            slab_edges = range(0, self.cells[0] + 1, self.cells[0] // self.slabs)
        self.slab_edges = () if slab_edges is None else tuple(int(e) for e in slab_edges)

    def __check_init__(self):
        require(len(self.origin) in (2, 3), "grid dimension", len(self.origin), "2 or 3")
        require(
            len(self.cells) == len(self.origin),
            "grid cells",
            self.cells,
            f"one count per axis ({len(self.origin)})",
        )
        require(all(c >= 1 for c in self.cells), "grid cells", self.cells, "all >= 1")
        require(self.dx > 0 and np.isfinite(self.dx), "grid dx", self.dx, "a finite number > 0 [m]")
        if self.axisymmetric:
            require(len(self.cells) == 2, "axisymmetric grid dimension", len(self.cells), "2")
            require(
                self.origin[0] == 0.0,
                "axisymmetric grid origin[0]",
                self.origin[0],
                "0 (the axis r = 0 on the first row of nodes)",
            )
        require(self.block in (0, 2, 4, 8), "grid block", self.block, "0 (dense), 2, 4 or 8 nodes")
        if self.block:
            require(self.capacity >= 1, "grid capacity", self.capacity, "an integer >= 1 [blocks]")
        if self.slabs:
            require(
                len(self.slab_edges) > 0,
                "grid cells[0]",
                self.cells[0],
                f"a multiple of the slab (device) count {self.slabs} for slabs of equal "
                "widths (or give slab_edges)",
            )
            e = np.asarray(self.slab_edges)
            require(
                len(e) == self.slabs + 1 and e[0] == 0 and e[-1] == self.cells[0],
                "grid slab_edges",
                self.slab_edges,
                f"{self.slabs + 1} cell indices from 0 to cells[0] = {self.cells[0]}",
            )
            require(
                bool(np.all(np.diff(e) >= 2)),
                "grid slab widths",
                tuple(np.diff(e).tolist()),
                "at least 2 cells per slab (one slab's stencils reach one node into each "
                "neighbour)",
            )
            require(self.particle_axis is not None, "grid particle_axis", None, "a mesh axis")

    @property
    def dim(self) -> int:
        return len(self.cells)

    @property
    def stress_components(self) -> int:
        """Voigt components of the particles' stress: 3 in plane strain, 6 in 3D and in
        axisymmetry (the hoop stress is the ``zz`` component)."""
        return 3 if self.dim == 2 and not self.axisymmetric else 6

    @property
    def shape(self) -> tuple[int, ...]:
        """Number of nodes per axis."""
        return tuple(c + 1 for c in self.cells)

    @property
    def blocks(self) -> tuple[int, ...]:
        """Blocks per axis of a block-sparse grid (the nodes of its box, or of one slab's
        box, rounded up)."""
        return tuple(-(-n // self.block) for n in self.box)

    @property
    def box(self) -> tuple[int, ...]:
        """Nodes per axis of the dense nodal box that one device holds: the grid's, or
        one slab's with a layer of nodes on either side (``slabs``)."""
        if self.slabs:
            widest = max(b - a for a, b in zip(self.slab_edges, self.slab_edges[1:]))
            return (widest + 2,) + self.shape[1:]
        return self.shape

    @property
    def num_nodes(self) -> int:
        """Rows of the nodal arrays: the box's nodes (one slab's), or a block-sparse
        grid's slots."""
        if self.block:
            return (self.capacity + 1) * self.block**self.dim
        return int(np.prod(self.box))

    @property
    def num_dense(self) -> int:
        """Nodes of the box."""
        return int(np.prod(self.shape))

    def sparse(self, x, block: int = 4, headroom: float = 2.0) -> Grid:
        """This box as a block-sparse grid for particles at ``x``: room for ``headroom``
        times the blocks they touch now (at least one more), so that the material can
        spread before the run stops on a full grid (checked in the run)."""
        from ._blocks import count_blocks

        require(headroom >= 1, "grid headroom", headroom, ">= 1")
        used = count_blocks(dataclasses.replace(self, block=block, capacity=1), np.asarray(x))
        capacity = max(int(np.ceil(headroom * used)), used + 1)
        return dataclasses.replace(self, block=block, capacity=capacity)

    def dense(self) -> Grid:
        """The same box with every node stored."""
        return dataclasses.replace(self, block=0, capacity=0)

    def over(self, particle_axis: str | None, slabs: int = 0, edges=None) -> Grid:
        """This grid for particles split over the mesh axis ``particle_axis`` (None: one
        device), with the grid whole on every device or, with ``slabs``, cut into that many
        slabs along its first axis (at the cells ``edges``; None: equal widths)."""
        return dataclasses.replace(self, particle_axis=particle_axis, slabs=slabs, slab_edges=edges)

    def total(self, x, op: str = "sum"):
        """``x`` summed (``op="sum"``) or maximised (``"max"``) over the devices that share
        the particles; ``x`` itself on one device."""
        if self.particle_axis is None:
            return x
        if op == "sum":
            return jax.lax.psum(x, self.particle_axis)
        # the largest of every device's (pmax has no derivative rule; an all-gather has)
        return jnp.max(jax.lax.all_gather(x, self.particle_axis), axis=0)

    @property
    def upper(self) -> tuple[float, ...]:
        """Position of the last node along every axis [m]."""
        return tuple(o + c * self.dx for o, c in zip(self.origin, self.cells))

    def node_positions(self, dtype=jnp.float32) -> Float[Array, "*nodes dim"]:
        axes = [o + self.dx * jnp.arange(n, dtype=dtype) for o, n in zip(self.origin, self.shape)]
        return jnp.stack(jnp.meshgrid(*axes, indexing="ij"), axis=-1)

    def contains(self, x: Float[Array | np.ndarray, "n dim"]) -> Array:
        """True where a particle lies inside the grid (its whole stencil exists)."""
        lo = jnp.asarray(self.origin, x.dtype)
        hi = jnp.asarray(self.upper, x.dtype)
        return jnp.all(
            (x >= jnp.broadcast_to(lo, x.shape)) & (x < jnp.broadcast_to(hi, x.shape)), axis=-1
        )
