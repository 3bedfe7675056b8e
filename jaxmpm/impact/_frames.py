"""Frames of the grazing impact.

The *site frame* has its origin at the contact point on the surface, ``z`` up, ``x`` along
the track (the horizontal direction of the impactor's velocity), ``y = z x x`` across it;
the planet centre is at ``(0, 0, -R)``.  MPM runs in this frame (local coordinates keep
float32 resolution); free flight after the MPM phase runs in the planet-centred frame
(``z`` the rotation axis), where J2 is defined.

With the planet's rotation (``Site.rotating``) the site frame turns with the surface: it is
the inertial site frame at ``t = 0`` (first contact of the nominal approach), turned about
the planet's axis by ``Omega t``.  :func:`from_inertial` and :func:`to_inertial` move
planet-centred states between the inertial frame and the turning one.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..constants import SI
from ..gravity import local_frame


def site_axes(latitude, longitude, azimuth):
    """Unit vectors of the site frame's x (along track), y (across), z (up), in the
    planet-centred frame, as the rows of a 3 x 3 matrix."""
    up, north, east = local_frame(latitude, longitude)
    along = jnp.cos(azimuth) * north + jnp.sin(azimuth) * east
    return jnp.stack([along, jnp.cross(up, along), up])


def to_planet(x, axes, R):
    """Site-frame positions -> planet-centred."""
    centre = jnp.broadcast_to(jnp.asarray([0.0, 0.0, R], x.dtype), x.shape)
    return (x + centre) @ axes.astype(x.dtype)


def to_site(r, axes, R):
    x = r @ axes.T.astype(r.dtype)
    return x - jnp.broadcast_to(jnp.asarray([0.0, 0.0, R], r.dtype), x.shape)


def surface_point(s, w, r, R):
    """Site-frame point at arc ``s`` along and ``w`` across the track, radius ``r``."""
    phi, lam = s / R, w / R
    u = np.stack([np.sin(phi) * np.cos(lam), np.sin(lam), np.cos(phi) * np.cos(lam)], -1)
    return u * r[..., None] - np.array([0.0, 0.0, R])


def radial(x):
    """Depth below the surface and the outward radial unit vector of site-frame points."""
    R = SI["mars_radius"]
    rc = x + np.array([0.0, 0.0, R])
    r = np.linalg.norm(rc, axis=-1)
    return R - r, rc / r[:, None]


def rotation_rate() -> float:
    """Mars's sidereal rotation rate ``Omega`` [rad/s]."""
    return 2.0 * np.pi / SI["mars_rotation_period"]


def site_omega(axes):
    """Mars's angular velocity [rad/s] in the site frame of ``axes`` (the planet's axis,
    ``z`` of the planet-centred frame, in site coordinates)."""
    return rotation_rate() * jnp.asarray(axes)[:, 2]


def axes_for(cfg, azimuth):
    """The site axes of ``cfg``'s site for an impact heading ``azimuth`` [rad]."""
    site = cfg.site
    return site_axes(jnp.asarray(site.latitude), jnp.asarray(site.longitude), azimuth)


def _about_z(angle, r):
    c, s = jnp.cos(angle), jnp.sin(angle)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    return jnp.stack([c * x - s * y, s * x + c * y, z], -1)


def _spin(r):
    """``Omega z x r`` (the velocity of a point at rest on the turning planet)."""
    w = rotation_rate()
    zero = jnp.zeros_like(r[..., 0])
    return jnp.stack([-w * r[..., 1], w * r[..., 0], zero], -1)


def from_inertial(r, v, t):
    """Planet-centred position and velocity at time ``t`` [s], inertial -> turning."""
    r_rot = _about_z(-rotation_rate() * t, r)
    return r_rot, _about_z(-rotation_rate() * t, v) - _spin(r_rot)


def to_inertial(r, v, t):
    """Planet-centred position and velocity at time ``t`` [s], turning -> inertial."""
    angle = rotation_rate() * t
    return _about_z(angle, r), _about_z(angle, v + _spin(r))
