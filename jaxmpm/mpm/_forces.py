"""Body-force fields: acceleration as a function of position.

One interface for every gravity field of the code: the MPM step evaluates it at the grid
nodes (the nodal external force is ``m_i b(x_i)``), the kick-drift-kick step of free
particles at their positions, and :class:`jaxmpm.gravity.PlanetGravity` (point mass + J2)
implements it for the free flights.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float


class AbstractBodyForce(eqx.Module):
    """A body-force field ``b(x)`` [m/s^2]."""

    @abc.abstractmethod
    def acceleration(self, x: Float[Array, "... dim"]) -> Float[Array, "... dim"]:
        """The acceleration [m/s^2] at positions ``x`` [m]."""


class UniformBodyForce(AbstractBodyForce):
    """The same acceleration everywhere (uniform gravity; zero for the validation cases)."""

    value: Float[Array, " dim"]  # the acceleration [m/s^2]

    def __init__(self, acceleration, dtype=None):
        self.value = jnp.asarray(acceleration, dtype)

    def acceleration(self, x):
        return jnp.broadcast_to(self.value.astype(x.dtype), x.shape)


class PointMassGravity(AbstractBodyForce):
    """Newtonian gravity of a point mass: ``b = -GM (x - c) / |x - c|^3``."""

    centre: Float[Array, " dim"]
    gm: Float[Array, ""]  # [m^3/s^2]

    def __init__(self, centre, gm, dtype=None):
        self.centre = jnp.asarray(centre, dtype)
        self.gm = jnp.asarray(gm, dtype)

    def acceleration(self, x):
        r = x - jnp.broadcast_to(self.centre.astype(x.dtype), x.shape)
        r2 = jnp.sum(r * r, axis=-1, keepdims=True)
        safe = jnp.where(r2 > 0, r2, 1.0)
        # GM |r|^-3 from rsqrt: the JVP of r / |r|^3 squares |r|^3 (1e41 for Mars's radius),
        # which overflows float32 and gave NaN tangents to free particles
        inv = jax.lax.rsqrt(safe)
        return jnp.where(r2 > 0, -(self.gm.astype(x.dtype) * inv * inv * inv) * r, 0.0)


def kdk(field: AbstractBodyForce, r, v, dt):
    """One kick-drift-kick leapfrog step in ``field`` (symplectic, second order, time
    reversible)."""
    v = v + 0.5 * dt * field.acceleration(r)
    r = r + dt * v
    v = v + 0.5 * dt * field.acceleration(r)
    return r, v
