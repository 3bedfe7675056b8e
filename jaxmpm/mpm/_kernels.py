"""Pointwise pieces of the MPM step, shared by the MUSL sequence and the derivative rules.

Each is a function of per-particle, per-particle-node or per-node arrays, with no transfer
inside: the fused derivative rules differentiate them with ``jax.jvp`` / ``jax.vjp`` and
carry the transfers themselves.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._balance import balance_at
from ._boundary import apply_walls
from ._forces import velocity_part
from ._reference import deepest, filled, isotropic, node_volumes
from .constitutive import voigt_to_tensor

#: The axis condition of an axisymmetric grid, as wall kinds: slip at r = 0.
AXIS = (("slip", "none"), ("none", "none"))


def divide(p, m, cutoff):
    """``p / m`` where ``m > cutoff``, else 0, with finite gradients (double where).

    Written as ``p * (1/m)``: the JVP of a quotient forms ``p dm`` before dividing by
    ``m^2``, which overflows float32 for planetary masses (1e21 kg m/s x 1e17 kg); the
    reciprocal's tangent ``-dm / m^2`` stays in range.
    """
    active = m > cutoff
    inv = jnp.where(active, 1.0 / jnp.where(active, m, 1.0), 0.0)
    return p * inv[:, None]


def keep(active, new, old):
    """``new`` for the active particles, ``old`` (or a scalar) for the others."""
    return jnp.where(active.reshape((-1,) + (1,) * (jnp.ndim(new) - 1)), new, old)


def materialise(step, *a):
    """Compute ``a`` once, here, before the transfers read it.

    Without this XLA fuses the producer of a gathered nodal array (the grid update: body
    force, divisions, the sphere's normals) into the gather, recomputing it for every
    particle-node read and channel: at 12,000 particles the primal G2P cost 1.7 ms of a
    6 ms step (``benchmarks/RESULTS.md``), and the fused forward rule's transfers 2x.
    A conditional is a fusion boundary on every backend (``optimization_barrier`` is
    dropped before fusion on the CPU); its predicate (``step >= 0``) always holds, but the
    compiler cannot know it, and the other branch would give NaN, which the step's checks
    stop."""
    out = jax.lax.cond(step >= 0, lambda: a, lambda: tuple(jnp.full_like(x, jnp.nan) for x in a))
    return out[0] if len(a) == 1 else out


def accumulate(x):
    """Sum over the first axis, in float64 when it is enabled (energy sums of float32 runs)."""
    wide = jnp.float64 if jax.config.jax_enable_x64 else x.dtype
    return jnp.sum(x.astype(wide), axis=0)


# The per-particle contractions below (3x3 by 3x8) are written as broadcast-multiply-sum,
# not einsum: XLA fuses them into the surrounding loops, while a batched dot_general of
# such tiny matrices costs, on the CPU, a quarter of the primal step and most of a
# vmapped forward-mode step (measured at 12,000 particles).
def nodal_mass(N: Float[Array, "n k"], m: Float[Array, " n"]) -> Float[Array, "n k"]:
    """``N_ip m_p``: each particle's mass share at its stencil nodes."""
    return N * m[:, None]


def stress_gradient(stress, G) -> Float[Array, "n k dim"]:
    """``sigma_p . grad N_ip`` (the internal force is ``-V_p`` times it)."""
    sigma = voigt_to_tensor(stress, G.shape[-1])  # (n, dim, dim)
    return jnp.sum(sigma[:, None, :, :] * G[:, :, None, :], -1)


def stress_gradient_axisymmetric(stress, G, N, r) -> Float[Array, "n k 2"]:
    """:func:`stress_gradient` of a ring at radius ``r``: ``(sigma_rr dN/dr + sigma_rz
    dN/dz + sigma_thth N / r, sigma_rz dN/dr + sigma_zz dN/dz)``, the hoop stress's share
    of the weak form ``sigma : grad w`` for ``w = N e_r``."""
    rr, zz, hoop, rz = (stress[:, i, None] for i in (0, 1, 2, 5))
    Gr, Gz = G[..., 0], G[..., 1]
    return jnp.stack([rr * Gr + rz * Gz + (hoop / r[:, None]) * N, rz * Gr + zz * Gz], -1)


def reference_share(model, N, G, V, x) -> Float[Array, "n k c"]:
    """Channels of the hydrostatic reference's scatter (:mod:`jaxmpm.mpm._reference`):
    ``N_ip V_p`` (the nodes' material volume), then ``V_p (sigma_ref(x_p) . grad N_ip -
    N_ip rho_ref(x_p) b(x_p))``, particle p's share of the reference's discrete residual."""
    ref, g = model.reference, model.grid
    s = isotropic(ref.pressure(x), g.stress_components)
    if g.axisymmetric:
        sG = stress_gradient_axisymmetric(s, G, N, x[:, 0])
    else:
        sG = stress_gradient(s, G)
    w = ref.density(x)[:, None] * model.body_force.acceleration(x)
    residual = V[:, None, None] * (sG - N[..., None] * w[:, None, :])
    return jnp.concatenate([(N * V[:, None])[..., None], residual], -1)


def mass_momentum(Nm, v) -> Float[Array, "n k c"]:
    """Channels ``N m`` and ``N m v`` of the first scatter."""
    return jnp.concatenate([Nm[..., None], Nm[..., None] * v[:, None]], -1)


def internal_force(V, sG) -> Float[Array, "n k dim"]:
    """``f_ip = -V_p sigma_p . grad N_ip``."""
    return -V[:, None, None] * sG


def first_scatter(Nm, v, V, sG) -> Float[Array, "n k c"]:
    """Channels of MUSL's first scatter: mass, momentum and internal force."""
    return jnp.concatenate([mass_momentum(Nm, v), internal_force(V, sG)], -1)


def momentum(Nm, v) -> Float[Array, "n k dim"]:
    """``N_ip m_p v_p``: the remap's channels."""
    return Nm[..., None] * v[:, None]


def gather_sum(N, gathered) -> Float[Array, "n c"]:
    """``sum_i N_ip g_i`` of values gathered at the stencil nodes."""
    return jnp.sum(N[..., None] * gathered, axis=1)


def velocity_gradient(gv, G) -> Float[Array, "n dim dim"]:
    """``L_pab = sum_i v_ia dN_ip/dx_b``."""
    return jnp.sum(gv[..., :, None] * G[..., None, :], axis=1)


def velocity_gradient_axisymmetric(gv, G, N, r) -> Float[Array, "n 3 3"]:
    """:func:`velocity_gradient` of a ring at radius ``r``: the meridian block and the hoop
    rate ``L_thth = v_r / r = sum_i N_ip v_ir / r_p`` (axes ``r, z, theta``)."""
    L = velocity_gradient(gv, G)
    hoop = jnp.sum(N * gv[..., 0], axis=1) / r
    zero = jnp.zeros_like(hoop)
    rows = ((L[:, 0, 0], L[:, 0, 1], zero), (L[:, 1, 0], L[:, 1, 1], zero), (zero, zero, hoop))
    return jnp.stack([jnp.stack(row, -1) for row in rows], -2)


def material_step(model, material, L, stress, volume, mass, energy, damage):
    """Stress, volume, specific internal energy and damage after a step with velocity
    gradient ``L`` (the constitutive model's :meth:`step`)."""
    g = model.grid
    return model.materials.step(
        material, L, model.dt, stress, volume, mass, energy, damage, g.dx, g.axisymmetric
    )


def constrain(model, nodes, p):
    """The boundary conditions on nodal momentum (or velocity); on an axisymmetric grid
    first the axis condition ``v_r = 0`` at ``r = 0``."""
    if model.grid.axisymmetric:  # the axis is a slip wall on the first row of nodes
        p = apply_walls(model.grid, nodes, p, AXIS, 1)
    for b in model.boundaries:
        p = b.apply_grid(model.grid, nodes, p)
    return p


def constrain_particles(model, x, v):
    """The boundary conditions that act on particle velocities (the reflecting sphere)."""
    for b in model.boundaries:
        v = b.apply_particles(x, v)
    return v


def grid_update(model, nodes, m, mom, f, ref=None):
    """Nodal acceleration and updated velocity from nodal mass, momentum and force:
    ``f += m b(x_i)`` (and the body force's velocity part ``c(p)``, the Coriolis force of
    a rotating frame, explicit in the momentum; plus ``m a_i`` of the model's balance
    field, if any; and, with a hydrostatic reference, the reference's residual at the
    nodes that material fills, from the scatter of :func:`reference_share`),
    ``p^{n+1} = p + dt f`` under the boundary conditions (and with the boundaries' implicit
    forces), ``v^{n+1} = p^{n+1} / m``,
    ``a = (v^{n+1} - p / m) / dt``."""
    f = f + m[:, None] * model.body_force.acceleration(nodes)
    coriolis = velocity_part(model.body_force, mom, f, model.dt)  # m c(v) = c(m v)
    if coriolis is not None:
        f = f + coriolis
    if model.balance is not None:  # a resting state's discrete balance (see _balance)
        f = f + m[:, None] * balance_at(model.grid, model.balance, nodes)
    if ref is not None:
        phi = ref[:, 0] / jnp.asarray(node_volumes(model.grid), ref.dtype)
        full = filled(deepest(phi, model.grid.shape))
        f = f + full[:, None] * ref[:, 1:]
    v_old = divide(mom, m, model.mass_cutoff)
    p_new = constrain(model, nodes, mom + model.dt * f)
    for b in model.boundaries:  # implicit boundary forces (absorbing dashpots)
        p_new = b.absorb(model.grid, nodes, m, p_new, model.dt)
    v_new = divide(p_new, m, model.mass_cutoff)
    return (v_new - v_old) / model.dt, v_new


def nodal_velocity(model, nodes, mom, m):
    """Constrained nodal velocity from nodal momentum and mass (the remap's division)."""
    return divide(constrain(model, nodes, mom), m, model.mass_cutoff)
