"""Planetary gravity: the force model, free flight of ejecta (diffrax), and the symplectic
kick-drift-kick step used for particles outside the MPM grid.

Frame: planet-centred, z along the planet's rotation axis unless ``axis`` says otherwise.
Everything in SI; use float64.
"""

from __future__ import annotations

from typing import NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from .constants import SI
from .errors import require


class PlanetGravity(eqx.Module):
    """Point mass plus the J2 zonal harmonic.

    ``a = -mu r / r^3 - (3/2) J2 mu R^2 / r^5 [(1 - 5 (r.k)^2 / r^2) r + 2 (r.k) k]``
    (e.g. Vallado, eq. 8-31), with ``k`` the unit rotation axis.

    Attributes:
        mu: gravitational parameter [m^3/s^2].
        j2: unnormalised J2 (0 for a point mass).
        radius: reference radius of J2 [m].
        axis: unit rotation axis (its equator is the reference plane of J2).
    """

    mu: Float[Array, ""]
    j2: Float[Array, ""]
    radius: Float[Array, ""]
    axis: Float[Array, " 3"]

    def __init__(self, mu=SI["mars_gm"], j2=SI["mars_j2"], radius=SI["mars_j2_radius"],
                 axis=(0.0, 0.0, 1.0)):
        require(float(mu) > 0, "mu", mu, "> 0 [m^3/s^2]")
        require(float(radius) > 0, "radius", radius, "> 0 [m]")
        ax = np.asarray(axis, float)
        require(ax.shape == (3,) and np.linalg.norm(ax) > 0, "axis", axis, "a non-zero 3-vector")
        self.mu = jnp.asarray(mu, jnp.float64)
        self.j2 = jnp.asarray(j2, jnp.float64)
        self.radius = jnp.asarray(radius, jnp.float64)
        self.axis = jnp.asarray(ax / np.linalg.norm(ax), jnp.float64)

    def acceleration(self, r: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
        axis = jnp.broadcast_to(self.axis, r.shape)
        r2 = jnp.sum(r * r, -1, keepdims=True)
        rn = jnp.sqrt(r2)
        z = jnp.sum(r * axis, -1, keepdims=True)
        point = -self.mu * r / (r2 * rn)
        c = -1.5 * self.j2 * self.mu * self.radius**2 / (r2 * r2 * rn)
        return point + c * ((1 - 5 * z**2 / r2) * r + 2 * z * axis)

    def potential(self, r: Float[Array, "... 3"]) -> Float[Array, "..."]:
        """``Phi = -mu/r + mu J2 R^2 (3 (r.k)^2/r^2 - 1) / (2 r^3)`` [J/kg]."""
        r2 = jnp.sum(r * r, -1)
        rn = jnp.sqrt(r2)
        z = jnp.sum(r * jnp.broadcast_to(self.axis, r.shape), -1)
        return -self.mu / rn + self.mu * self.j2 * self.radius**2 * (3 * z**2 / r2 - 1) / (
            2 * r2 * rn)

    def energy(self, r, v):
        """Specific energy ``v^2/2 + Phi`` [J/kg] (conserved by the flow)."""
        return 0.5 * jnp.sum(v * v, -1) + self.potential(r)


def kdk(gravity, r, v, dt):
    """One kick-drift-kick leapfrog step (symplectic, second order, time reversible).

    ``gravity`` is a :class:`PlanetGravity` (its ``acceleration``) or any acceleration field
    ``a(r)``, such as the MPM body force :class:`~jaxmpm.forces.PointMassGravity`.
    """
    accel = gravity.acceleration if isinstance(gravity, PlanetGravity) else gravity
    v = v + 0.5 * dt * accel(r)
    r = r + dt * v
    v = v + 0.5 * dt * accel(r)
    return r, v


# ---- free flight -------------------------------------------------------------------------
FLYING, REIMPACTED, ESCAPED = 0, 1, 2
FATES = ("flying", "re-impacted", "escaped")


class Flight(NamedTuple):
    """End of each particle's free flight (batched over particles)."""

    r: Array  # state where the flight ended (event) or at t1 [m]
    v: Array  # [m/s]
    t: Array  # time the flight ended [s]
    fate: Array  # FLYING (reached t1), REIMPACTED or ESCAPED
    steps: Array  # accepted solver steps
    failed: Array  # the solver failed for this particle (max_steps, step size collapse)


def unflown(r, v, t) -> Flight:
    """The :class:`Flight` (same structure and dtypes as :func:`fly`'s) of particles that do
    not fly: they stay at ``(r, v)`` at time ``t``, FLYING, no steps, not failed."""
    r, v = jnp.asarray(r, jnp.float64), jnp.asarray(v, jnp.float64)
    t = jnp.broadcast_to(jnp.asarray(t, jnp.float64), r.shape[:-1])
    zero = jnp.zeros(r.shape[:-1], jnp.int32)
    return Flight(r=r, v=v, t=t, fate=zero + FLYING, steps=zero,
                  failed=jnp.zeros(r.shape[:-1], bool))


def _vector_field(t, y, gravity):
    r, v = y
    return v, gravity.acceleration(r)


def fly(gravity: PlanetGravity, r0, v0, t0, t1, *, surface_radius: float,
        escape_radius: float, rtol: float = 1e-10, atol: float = 1e-6,
        solver: diffrax.AbstractSolver | None = None, max_steps: int = 100_000,
        saveat_ts=None, throw: bool = True,
        adjoint: diffrax.AbstractAdjoint | None = None, checkpoints: int = 16) -> Flight:
    """Propagate particles from ``(r0, v0)`` at ``t0`` to ``t1`` [s] (batched over leading
    axes by ``vmap``), each stopping when it re-impacts (``|r| = surface_radius``, located by
    a root finder) or escapes (unbound and ``|r| > escape_radius``).

    Adaptive Dopri8 by default (``rtol``, ``atol`` in m and m/s).  Differentiable: reverse
    mode by default (``diffrax.RecursiveCheckpointAdjoint`` with ``checkpoints`` saved
    states per flight: diffrax's default for ``max_steps = 100000`` took 9 GB for 12,000
    flights, 16 take 0.36 GB), forward mode with ``adjoint=diffrax.ForwardMode()``.
    """
    solver = diffrax.Dopri8() if solver is None else solver
    R, Resc = float(surface_radius), float(escape_radius)
    require(Resc > R, "escape_radius", escape_radius, f"> surface_radius ({R} m)")

    def stop(t, y, args, **kw):
        # one float condition, positive in flight: it crosses zero at re-impact
        # (|r| = R) or at escape (unbound and |r| = R_esc); which one is read off |r|
        r, v = y
        rn = jnp.sqrt(jnp.sum(r * r))
        out = jnp.where(gravity.energy(r, v) > 0, Resc - rn, Resc)
        return jnp.minimum(rn - R, out)

    # event times to ~1 microsecond by bisection on the dense solution: robust for grazing
    # re-impacts, where the radial velocity (the derivative Newton needs) nearly vanishes
    event = diffrax.Event(stop, root_finder=optx.Bisection(rtol=1e-12, atol=1e-6,
                                                          expand_if_necessary=True))
    controller = diffrax.PIDController(rtol=rtol, atol=atol)

    span = jnp.asarray(t1, jnp.float64) - jnp.asarray(t0, jnp.float64)
    dt0 = jnp.sign(span) * jnp.minimum(60.0, jnp.abs(span))  # t0, t1 may be traced (vmap)

    def one(r, v):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(_vector_field), solver, t0, t1, dt0, (r, v), args=gravity,
            stepsize_controller=controller, event=event, max_steps=max_steps,
            saveat=diffrax.SaveAt(t1=True) if saveat_ts is None else
            diffrax.SaveAt(ts=saveat_ts, t1=True), throw=False,
            adjoint=adjoint or diffrax.RecursiveCheckpointAdjoint(checkpoints=checkpoints))
        r1 = sol.ys[0][-1]
        low = jnp.sum(r1 * r1) < (0.5 * (R + Resc)) ** 2
        fate = jnp.where(sol.event_mask, jnp.where(low, REIMPACTED, ESCAPED), FLYING)
        failed = ~diffrax.is_okay(sol.result)
        return Flight(r=sol.ys[0][-1], v=sol.ys[1][-1], t=sol.ts[-1].astype(jnp.float64),
                      fate=fate.astype(jnp.int32),
                      steps=sol.stats["num_accepted_steps"].astype(jnp.int32), failed=failed)

    r0, v0 = jnp.asarray(r0, jnp.float64), jnp.asarray(v0, jnp.float64)
    f = one
    for _ in range(r0.ndim - 1):
        f = jax.vmap(f)
    out = f(r0, v0)
    if throw:
        # one check over the batch (diffrax's own check under vmap reports the message of
        # the first batch member, which may be a healthy one)
        r = eqx.error_if(out.r, jnp.any(out.failed), (
            f"jaxmpm: free flight failed for some particle (max_steps = {max_steps} reached "
            "or the step size collapsed); raise max_steps or loosen rtol"))
        out = out._replace(r=r)
    return out


def propagate(gravity: PlanetGravity, r0, v0, ts, *, rtol: float = 1e-12, atol: float = 1e-6,
              max_steps: int = 1_000_000):
    """States at times ``ts`` [s] (``ts[0]`` is the start), no events; batched by vmap over
    leading axes of ``r0``, ``v0``.  Returns ``(r, v)`` of shape ``(..., len(ts), 3)``."""
    ts = jnp.asarray(ts, jnp.float64)
    controller = diffrax.PIDController(rtol=rtol, atol=atol)

    def one(r, v):
        sol = diffrax.diffeqsolve(diffrax.ODETerm(_vector_field), diffrax.Dopri8(), ts[0], ts[-1],
                                  60.0, (r, v), args=gravity, stepsize_controller=controller,
                                  saveat=diffrax.SaveAt(ts=ts), max_steps=max_steps)
        return sol.ys

    f = one
    r0, v0 = jnp.asarray(r0, jnp.float64), jnp.asarray(v0, jnp.float64)
    for _ in range(r0.ndim - 1):
        f = jax.vmap(f)
    return f(r0, v0)


def j2_secular_rates(a, e, i, mu, j2, radius):
    """Secular J2 rates of the node and of periapsis [rad/s] (e.g. Vallado eqs. 9-41, 9-42):

    ``dOmega/dt = -3/2 n J2 (R/p)^2 cos i``, ``domega/dt = 3/4 n J2 (R/p)^2 (5 cos^2 i - 1)``.
    """
    n = np.sqrt(mu / a**3)
    p = a * (1 - e**2)
    k = n * j2 * (radius / p) ** 2
    return -1.5 * k * np.cos(i), 0.75 * k * (5 * np.cos(i) ** 2 - 1)
