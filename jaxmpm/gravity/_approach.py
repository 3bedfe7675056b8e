"""The impactor's approach: two-body motion to the collision zone, with an exact entry event.

The impactor is given by its state at first contact with the planet: impact angle ``theta``
from the local horizontal, speed ``v_c``, azimuth ``psi`` (direction of the horizontal
velocity, clockwise from north), and the contact point (latitude, longitude), plus its mass
``m`` and density ``rho`` (radius ``r_i = (3 m / (4 pi rho))^(1/3)``; never mass and radius
independently, see docs/reference.md on Massina, Roth & Gray's Table 2).
At contact the impactor's centre is at ``(R + r_i) u`` (``u`` the unit vector to the contact
point) with velocity ``v_c (cos(theta) h - sin(theta) u)``, ``h`` the horizontal unit vector
along ``psi``.

The relative motion of impactor and planet is a Kepler problem with ``mu = G (M + m)``
(planet-centred frame).  :func:`approach` integrates it with diffrax backward from contact to
the start distance, then forward from there until the impactor's sphere enters the
collision zone (a sphere of radius ``zone_radius`` about the contact point): a continuous
``diffrax.Event`` located by a root finder, so the entry time and state are exact and
differentiable.  Times are measured from first contact (``t = 0``).

Above the escape speed the orbit is hyperbolic: the impactor comes from far away, and the
approach starts at ``start_distance``.  Below it the orbit is bound (a satellite whose
orbit meets the planet): the backward solve stops at whichever comes first, the start
distance or the apoapsis (where the radial velocity ``r . v`` vanishes), so a low orbit
starts from its apoapsis.  On a two-body orbit that meets the planet every revolution
does, so there is no earlier revolution to start from: an orbit decayed into the planet
(by drag, by tides) needs those forces, which the approach does not have.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import astropy.units as u
import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from ..constants import SI, to_si
from ..errors import ConfigError, concrete, require
from ._planet import require_x64


class ImpactParams(eqx.Module):
    """The differentiable impact parameters (SI, radians): what a fit or an ensemble varies.

    Attributes:
        angle: impact angle from the local horizontal at first contact, (0, pi/2] [rad].
        speed: speed at first contact [m/s].
        mass: impactor mass [kg].
        density: impactor bulk density [kg/m^3].
        azimuth: direction of the horizontal velocity, clockwise from north [rad].
    """

    angle: Float[Array, ""]
    speed: Float[Array, ""]
    mass: Float[Array, ""]
    density: Float[Array, ""]
    azimuth: Float[Array, ""]


def impact_params(angle, speed, mass, density=3000.0, azimuth=math.radians(105.0)) -> ImpactParams:
    """Build and check :class:`ImpactParams` (SI floats or astropy Quantities), refusing
    values out of range with the parameter, the value and the valid range."""
    vals = dict(
        angle=to_si(angle, u.rad, "angle"),
        speed=to_si(speed, u.m / u.s, "speed"),
        mass=to_si(mass, u.kg, "mass"),
        density=to_si(density, u.kg / u.m**3, "density"),
        azimuth=to_si(azimuth, u.rad, "azimuth"),
    )
    require(
        0 < vals["angle"] <= math.pi / 2 + 1e-15,
        "angle",
        vals["angle"],
        "in (0, pi/2] rad, i.e. (0 deg, 90 deg]",
    )
    require(vals["speed"] > 0, "speed", vals["speed"], "> 0 [m/s]")
    require(vals["mass"] > 0, "mass", vals["mass"], "> 0 [kg]")
    require(vals["density"] > 0, "density", vals["density"], "> 0 [kg/m^3]")
    require(math.isfinite(vals["azimuth"]), "azimuth", vals["azimuth"], "finite [rad]")
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    return ImpactParams(**{k: jnp.asarray(v, dtype) for k, v in vals.items()})


#: The valid values of :class:`ImpactParams`' fields: (field, test, range); comparisons
#: only (false for NaN), for NumPy and traced arrays alike.
PARAM_RANGES = (
    ("angle", lambda a: (a > 0) & (a <= math.pi / 2 + 1e-6), "in (0, pi/2] rad"),
    ("speed", lambda a: (a > 0) & (a < np.inf), "finite and > 0 [m/s]"),
    ("mass", lambda a: (a > 0) & (a < np.inf), "finite and > 0 [kg]"),
    ("density", lambda a: (a > 0) & (a < np.inf), "finite and > 0 [kg/m^3]"),
    ("azimuth", lambda a: (a > -np.inf) & (a < np.inf), "finite [rad]"),
)


def check_params(params: ImpactParams) -> ImpactParams:
    """``params`` checked against :data:`PARAM_RANGES`: concrete values out of range raise
    :class:`ConfigError` (parameter, value, range) at once; traced ones (under ``jit``,
    ``vmap`` or a derivative) stop the run with the parameter and its range."""
    leaves = []
    for name, ok, valid in PARAM_RANGES:
        value = getattr(params, name)
        c = concrete(value)
        if c is not None:
            bad = ~ok(c)
            if np.any(bad):
                shown = c[bad].tolist()[0] if c.ndim else float(c)
                require(False, name, shown, valid)
            leaves.append(value)
        else:
            leaves.append(
                eqx.error_if(value, ~ok(value), f"jaxmpm: impact parameter {name} must be {valid}")
            )
    return eqx.tree_at(lambda p: [getattr(p, n) for n, _, _ in PARAM_RANGES], params, leaves)


class Impactor(eqx.Module):
    """The impactor at first contact: its parameters and the contact point."""

    params: ImpactParams
    latitude: Float[Array, ""]  # of the contact point [rad]
    longitude: Float[Array, ""]  # [rad]


def impactor(angle, speed, mass, density, azimuth=0.0, latitude=0.0, longitude=0.0) -> Impactor:
    """Build and check an :class:`Impactor` (angles in radians, or astropy Quantities)."""
    params = impact_params(angle, speed, mass, density, azimuth)
    lat, lon = to_si(latitude, u.rad, "latitude"), to_si(longitude, u.rad, "longitude")
    require(abs(lat) <= math.pi / 2, "latitude", lat, "in [-pi/2, pi/2] rad")
    dtype = params.angle.dtype
    return Impactor(
        params=params, latitude=jnp.asarray(lat, dtype), longitude=jnp.asarray(lon, dtype)
    )


def impactor_radius(mass, density):
    """``r_i = (3 m / (4 pi rho))^(1/3)`` [m]."""
    return (3 * mass / (4 * jnp.pi * density)) ** (1 / 3)


def local_frame(latitude, longitude):
    """Unit vectors (up, north, east) at a point of the planet (z = rotation axis)."""
    cl, sl, co, so = jnp.cos(latitude), jnp.sin(latitude), jnp.cos(longitude), jnp.sin(longitude)
    up = jnp.stack([cl * co, cl * so, sl])
    north = jnp.stack([-sl * co, -sl * so, cl])
    east = jnp.stack([-so, co, jnp.zeros_like(co)])
    return up, north, east


def contact_state(imp: Impactor, planet_radius: float = SI["mars_radius"]):
    """Impactor centre position and velocity at first contact (planet-centred) [m, m/s]."""
    up, north, east = local_frame(imp.latitude, imp.longitude)
    q = imp.params
    h = jnp.cos(q.azimuth) * north + jnp.sin(q.azimuth) * east
    r = (planet_radius + impactor_radius(q.mass, q.density)) * up
    v = q.speed * (jnp.cos(q.angle) * h - jnp.sin(q.angle) * up)
    return r, v


class Approach(NamedTuple):
    start_time: Array  # [s], negative: before first contact
    start_r: Array
    start_v: Array
    entry_time: Array  # when the impactor's sphere enters the collision zone [s]
    entry_r: Array
    entry_v: Array


def _kepler(t, y, args):
    r, v = y
    mu = args[0]
    return v, -mu * r / jnp.sum(r * r) ** 1.5


def _at_sphere(t, y, args, **kw):
    """Zero where the impactor's centre crosses ``|r - centre| = radius``: the start
    distance, the collision zone's boundary, or first contact."""
    _, centre, radius = args
    return jnp.sqrt(jnp.sum((y[0] - centre) ** 2)) - radius


def _at_sphere_or_apoapsis(t, y, args, **kw):
    """Zero at the first of the sphere's crossing and an apoapsis, going backward from
    contact, where both functions are negative: the radial velocity ``r . v / |r|``
    (continuous through an apoapsis, also on a radial orbit; only its sign and its zero
    matter here) vanishes at an apoapsis of a bound orbit."""
    radial = jnp.sum(y[0] * y[1]) / jnp.sqrt(jnp.sum(y[0] * y[0]))
    return jnp.maximum(_at_sphere(t, y, args), radial)


_SOLVER = diffrax.Dopri8()
# robust at grazing crossings
_ROOT = optx.Bisection(rtol=1e-12, atol=1e-7, expand_if_necessary=True)
_CENTRE = np.zeros(3)


@eqx.filter_jit
def _solve(y0, t0, t1, mu, centre, radius, rtol, adjoint=None, apoapsis=False):
    """The two-body orbit from ``y0`` at ``t0`` towards ``t1`` until it crosses the sphere
    ``|r - centre| = radius`` (or, with ``apoapsis``, an apoapsis, if that comes first).
    Jitted on its own so that its trace (the diffrax solve) is cached: every ``simulate``
    traced in one process traces it once per signature."""
    cond = _at_sphere_or_apoapsis if apoapsis else _at_sphere
    return diffrax.diffeqsolve(
        diffrax.ODETerm(_kepler),
        _SOLVER,
        t0,
        t1,
        (t1 - t0) / 1000,
        y0,
        args=(mu, centre, radius),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=rtol * 1e-3),
        event=diffrax.Event(cond, root_finder=_ROOT),
        saveat=diffrax.SaveAt(t1=True),
        max_steps=100_000,
        adjoint=adjoint or diffrax.RecursiveCheckpointAdjoint(),
    )


def approach(
    imp: Impactor,
    *,
    start_distance: float,
    zone_radius: float,
    planet_radius: float = SI["mars_radius"],
    planet_mass: float = SI["mars_mass"],
    rtol: float = 1e-12,
    max_time: float = 30 * 86400.0,
    adjoint: diffrax.AbstractAdjoint | None = None,
) -> Approach:
    """The approach from ``start_distance`` (from the planet centre) [m], or from the
    apoapsis of a bound orbit that lies nearer, to zone entry.

    ``zone_radius`` [m] is the radius of the collision zone about the contact point.
    Refused before anything compiles if the start distance would lie inside the zone; a
    bound orbit whose apoapsis lies in it stops the run with the reason.
    Differentiable with respect to every field of ``imp``: reverse mode by default, forward
    mode (``jax.jvp``, ``jacfwd``) with ``adjoint=diffrax.ForwardMode()``.
    """
    require_x64("approach")
    _check(start_distance, zone_radius, planet_radius, imp)
    mu = SI["G"] * (planet_mass + imp.params.mass)
    r_c, v_c = contact_state(imp, planet_radius)
    site = planet_radius * r_c / jnp.linalg.norm(r_c)
    r_i = impactor_radius(imp.params.mass, imp.params.density)

    back = _solve(
        (r_c, v_c), 0.0, -max_time, mu, _CENTRE, start_distance, rtol, adjoint, apoapsis=True
    )
    t_s = back.ts[-1]
    y_s = (back.ys[0][-1], back.ys[1][-1])

    fwd = _solve(y_s, t_s, 0.0, mu, site, zone_radius + r_i, rtol, adjoint)
    r_s, v_s = eqx.error_if(
        y_s,
        ~back.event_mask,
        "jaxmpm: the orbit reaches neither start_distance nor an apoapsis before max_time",
    )
    r_s = eqx.error_if(
        r_s,
        ~fwd.event_mask,
        "jaxmpm: the approach starts inside the collision zone (a bound orbit whose "
        "apoapsis lies in it); lower zone_radius",
    )
    return Approach(
        start_time=t_s,
        start_r=r_s,
        start_v=v_s,
        entry_time=fwd.ts[-1],
        entry_r=fwd.ys[0][-1],
        entry_v=fwd.ys[1][-1],
    )


def _check(start_distance, zone_radius, planet_radius, imp):
    """Checks on concrete inputs, before tracing; skipped for traced impactors (under jit the
    impactor radius is not known, but the static distances were checked by the caller)."""
    require(zone_radius > 0, "zone_radius", zone_radius, "> 0 [m]")
    r = concrete(impactor_radius(imp.params.mass, imp.params.density))
    r_i = 0.0 if r is None else float(r)
    if start_distance <= planet_radius + 2 * r_i + 2 * zone_radius:
        raise ConfigError(
            f"start_distance = {start_distance!r} m is invalid: the start point must lie outside "
            f"the collision zone, i.e. start_distance > planet radius + zone diameter + impactor "
            f"diameter = {planet_radius + 2 * r_i + 2 * zone_radius:.6g} m"
        )


def contact_from_start(
    imp: Impactor,
    start: Approach,
    planet_radius: float = SI["mars_radius"],
    planet_mass: float = SI["mars_mass"],
    rtol: float = 1e-12,
):
    """Integrate forward from the start point to first contact (``|r| = R + r_i``): the
    check that the approach meets the requested contact state."""
    mu = SI["G"] * (planet_mass + imp.params.mass)
    r_i = impactor_radius(imp.params.mass, imp.params.density)

    sol = _solve(
        (start.start_r, start.start_v),
        start.start_time,
        30 * 86400.0,
        mu,
        _CENTRE,
        planet_radius + r_i,
        rtol,
    )
    return sol.ts[-1], sol.ys[0][-1], sol.ys[1][-1]
