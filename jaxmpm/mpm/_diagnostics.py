"""What the MPM runs record: energies, momentum, mass (sums in float64 when it is enabled)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array

from ._blocks import to_dense
from ._kernels import accumulate as _accumulate
from ._kernels import mass_momentum
from ._shape import stencil
from ._state import Particles, State
from ._transfer import p2g


def kinetic_energy(state: State) -> Array:
    """``sum_p 1/2 m_p |v_p|^2`` [J] (J/m in 2D)."""
    p = state.particles
    return _accumulate(0.5 * p.mass * jnp.sum(p.v * p.v, axis=-1))


def strain_energy(model, state: State) -> Array:
    """``sum_p V_p 1/2 sigma_p . S sigma_p`` [J] (J/m in 2D)."""
    p = state.particles
    return _accumulate(p.volume * model.materials.strain_energy_density(p.material, p.stress))


def internal_energy(state: State) -> Array:
    """``sum_p m_p e_p`` [J] (J/m in 2D): zero for models without an energy equation."""
    p = state.particles
    return _accumulate(p.mass * p.energy)


def total_energy(model, state: State) -> Array:
    """Kinetic + internal + strain energy [J] (J/m in 2D): conserved without body forces,
    boundaries' work or plastic dissipation that the model does not turn into heat."""
    return kinetic_energy(state) + internal_energy(state) + strain_energy(model, state)


def momentum(state: State) -> Array:
    """``sum_p m_p v_p`` [kg m/s]."""
    p = state.particles
    return _accumulate(p.mass[:, None] * p.v)


def total_mass(state: State) -> Array:
    return _accumulate(state.particles.mass)


def diagnostics(model, state: State) -> dict[str, Array]:
    """What is recorded every step: time [s], kinetic, strain and internal energy [J],
    total mass [kg] (scalars) and momentum [kg m/s] (a ``(dim,)`` vector); per metre of
    thickness in 2D; over every device's particles where they are split
    (``grid.particle_axis``)."""
    t = model.grid.total  # over the devices that share the particles, if any
    return {
        "time": state.time,
        "kinetic_energy": t(kinetic_energy(state)),
        "strain_energy": t(strain_energy(model, state)),
        "internal_energy": t(internal_energy(state)),
        "momentum": t(momentum(state)),
        "mass": t(total_mass(state)),
    }


def nodal_mass_momentum(model, particles: Particles) -> tuple[Array, Array]:
    """P2G of mass and momentum alone, on the grid's node shape (for tests and plots;
    a block-sparse grid's nodes outside its blocks hold zeros)."""
    g = model.grid
    s = stencil(g, particles.x)
    nodal = p2g(g, s, mass_momentum(s.N * particles.mass[:, None], particles.v))
    if g.block:
        nodal = to_dense(g, s.layout, nodal)
    return nodal[:, 0].reshape(g.shape), nodal[:, 1:].reshape(*g.shape, g.dim)
