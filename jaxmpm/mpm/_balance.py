"""A resting state held in the discrete balance: the nodal acceleration that cancels the
grid's force on it.

A state at rest in the continuum (a target in lithostatic stress under its weight) is not
at rest on the grid: its nodal forces ``f_i = -sum_p V_p sigma_p . grad N_ip + m_i b(x_i)``
balance only to the quadrature error of the particles' stresses against the shape
functions' gradients, which does not fall with the spacing while a layer is a cell or two
thick (at the grazing patch's default resolution the mass-weighted mean of ``|f_i| / (m_i
g)`` is 0.6, at 36 km and at 18 km spacing alike).  A material with little strength
against that error flows: the grazing patch alone sinks by kilometres, and the trench is
then the difference of two sinking surfaces.

:func:`rest_balance` returns ``a_i = -f_i / m_i`` of such a state, on the dense box's
nodes, and a model with ``balance = a`` adds ``m_i a_i`` to every node's force
(:func:`balance_at`): the state then stays at rest exactly (to round-off), and a state
near it feels only its departure from it.  It is the well-balanced idea of
:mod:`jaxmpm.mpm._reference` in Eulerian form: a fixed field, the grid's own error at the
resting state, and not a force of the physics.  Material that moves away from where the
resting state had mass leaves the field (its nodes' mass goes, and with it their share);
material that comes to nodes the resting state filled feels the field there with its own
mass, which is the approximation this makes.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._grid import Grid
from ._shape import stencil
from ._transfer import p2g


def _dense(grid: Grid) -> Grid:
    return grid.dense().over(None) if (grid.block or grid.slabs) else grid


def rest_balance(model, particles) -> Float[Array, "nodes dim"]:
    """The nodal acceleration ``-f_i / m_i`` that holds ``particles`` (at rest: velocities
    are not read) in balance on ``model``'s grid, on its dense box's nodes (0 at nodes
    whose mass is at or below ``model.mass_cutoff``).  Traceable and differentiable in the
    particles' fields and the model's body force."""
    from . import _kernels as k  # which reads balance_at from here

    g = _dense(model.grid)
    p = particles
    s = stencil(g, p.x)
    if g.axisymmetric:
        sG = k.stress_gradient_axisymmetric(p.stress, s.dN, s.N, p.x[:, 0])
    else:
        sG = k.stress_gradient(p.stress, s.dN)
    channels = jnp.concatenate(
        [k.nodal_mass(s.N, p.mass)[..., None], k.internal_force(p.volume, sG)], -1
    )
    out = p2g(g, s, channels)
    m, f = out[:, 0], out[:, 1:]
    nodes = g.node_positions(p.x.dtype).reshape(-1, g.dim)
    f = f + m[:, None] * model.body_force.acceleration(nodes)
    return -k.divide(f, m, model.mass_cutoff)


def balance_at(grid: Grid, balance, nodes) -> Float[Array, "nodes dim"]:
    """The balance field (on the dense box's nodes) at the rows ``nodes`` of a step's
    nodal arrays: the field itself on a dense grid, else gathered by each row's node
    index (block-sparse grids and slabs: rows whose position rounds outside the box get
    nothing)."""
    if not (grid.block or grid.slabs):
        return balance.astype(nodes.dtype)
    g = _dense(grid)
    origin = jnp.asarray(g.origin, nodes.dtype)
    idx = jnp.rint((nodes - origin[None]) / jnp.asarray(g.dx, nodes.dtype)).astype(jnp.int32)
    shape = jnp.asarray(g.shape, jnp.int32)
    inside = jnp.all((idx >= 0) & (idx < shape[None]), axis=-1)
    flat = jnp.zeros(idx.shape[:1], jnp.int32)
    for axis in range(g.dim):
        flat = flat * shape[axis] + jnp.clip(idx[:, axis], 0, shape[axis] - 1)
    return jnp.where(inside[:, None], balance[flat].astype(nodes.dtype), 0.0)
