"""Body-force fields: acceleration as a function of position (and, in a rotating frame,
of velocity).

One interface for every gravity field of the code: the MPM step evaluates it at the grid
nodes (the nodal external force is ``m_i b(x_i)``, plus ``m_i c(v_i)`` for a field with a
velocity part), the kick-drift-kick step of free particles at their positions, and
:class:`jaxmpm.gravity.PlanetGravity` (point mass + J2) implements it for the free flights.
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

    def coriolis(self, v: Float[Array, "... dim"]) -> Float[Array, "... dim"] | None:
        """The velocity part of the acceleration, linear in ``v`` [m/s] (so that it applies
        to momenta too); None for the fields that have none."""
        return None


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


class RotatingFrame(AbstractBodyForce):
    """``base`` seen from a frame turning at angular velocity ``omega`` [rad/s] about an
    axis through ``centre``: the centrifugal ``-omega x (omega x (x - c))`` added to the
    field, and the Coriolis ``-2 omega x v`` as its velocity part."""

    base: AbstractBodyForce
    omega: Float[Array, " 3"]
    centre: Float[Array, " 3"]

    def __init__(self, base, omega, centre, dtype=None):
        self.base = base
        self.omega = jnp.asarray(omega, dtype)
        self.centre = jnp.asarray(centre, dtype)

    def acceleration(self, x):
        w = jnp.broadcast_to(self.omega.astype(x.dtype), x.shape)
        r = x - jnp.broadcast_to(self.centre.astype(x.dtype), x.shape)
        return self.base.acceleration(x) - jnp.cross(w, jnp.cross(w, r))

    def coriolis(self, v):
        return -2.0 * jnp.cross(jnp.broadcast_to(self.omega.astype(v.dtype), v.shape), v)


def velocity_part(field: AbstractBodyForce, v, a, h):
    """The field's velocity part over a kick of ``h`` [s] from ``v`` under the other
    acceleration ``a``: ``c(v_mid)`` at Heun's midpoint ``v_mid = v + h/2 (a + c(v))``,
    second order in the frame's turn per step (None for a field without one).  Linear in
    ``(v, a)`` jointly, so it applies to momenta and forces too (the MPM step's nodes)."""
    c = field.coriolis(v)
    return None if c is None else field.coriolis(v + 0.5 * h * (a + c))


def kick(field: AbstractBodyForce, r, v, h):
    """``v`` after a kick of ``h`` [s] at fixed ``r``: ``v + h (b(r) + c)`` with the
    velocity part ``c`` of :func:`velocity_part`."""
    a = field.acceleration(r)
    c = velocity_part(field, v, a, h)
    return v + h * (a if c is None else a + c)


def kdk(field: AbstractBodyForce, r, v, dt):
    """One kick-drift-kick leapfrog step in ``field`` (symplectic, second order, time
    reversible; with a velocity part, second order, not symplectic: :func:`kick`)."""

    v = kick(field, r, v, 0.5 * dt)
    r = r + dt * v
    return r, kick(field, r, v, 0.5 * dt)
