"""The patch's boundaries: the rest of the planet below it (a reflecting sphere or
absorbing dashpots), and its four sides (rollers, free, or absorbing dashpots).

The absorbing surfaces are Lysmer & Kuhlemeyer's (:mod:`jaxmpm.mpm._absorbing`): the base
sphere of the patch and its four side surfaces, sampled by a midpoint rule at a quarter of
the node spacing, each point with the impedances of the layer it lies in (the elastic
constants' ``rho c_p`` and ``rho c_s``).  They carry no static load: the patch's weight
is then held by the balance field alone (``rest="balanced"``, required).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..constants import SI
from ..mpm import Dashpots, ReflectingSphere, SphericalSides, dashpots
from ..mpm.constitutive import lame
from ._target import grid_for, patch

#: Points per node spacing along each direction of an absorbing surface.
POINTS_PER_CELL = 4


def side_angles(cfg):
    """The patch's ``(low, high)`` track and cross angles [rad] about the planet centre."""
    R, p = SI["mars_radius"], patch(cfg)
    return (p.s_edges[0] / R, p.s_edges[-1] / R), (p.w_edges[0] / R, p.w_edges[-1] / R)


def _angles(lo, hi, step):
    n = max(1, int(np.ceil((hi - lo) / step)))
    return lo + (np.arange(n) + 0.5) * (hi - lo) / n, (hi - lo) / n


def _surfaces(cfg, bottom, base: bool, sides: bool):
    """Midpoint-rule points of the base sphere (radius ``bottom``, traced or not) with
    ``base``, and of the four side surfaces from ``bottom`` to the surface with ``sides``:
    unit-radius directions and normals (NumPy), the points' radii and areas (functions of
    ``bottom``)."""
    R, dx = SI["mars_radius"], cfg.discretisation.dx
    (phi_lo, phi_hi), (lam_lo, lam_hi) = side_angles(cfg)
    h = dx / POINTS_PER_CELL
    phi, dphi = _angles(phi_lo, phi_hi, h / R)
    lam, dlam = _angles(lam_lo, lam_hi, h / R)
    nr = max(1, int(np.ceil(cfg.thickness / h)))
    frac = (np.arange(nr) + 0.5) / nr  # fraction of the way from the base to the surface
    parts = []

    def unit(ph, la):
        return np.stack([np.sin(ph) * np.cos(la), np.sin(la), np.cos(ph) * np.cos(la)], -1)

    if base:  # r^2 cos(lam) dphi dlam, radial normal
        P, L = (a.ravel() for a in np.meshgrid(phi, lam, indexing="ij"))
        u = unit(P, L)
        parts.append((u, u, np.zeros_like(P), np.cos(L) * dphi * dlam, 2))
    if sides:
        # phi = const (planes): r dr dlam; lam = const (cones): r cos(lam) dr dphi
        for ph in (phi_lo, phi_hi):
            F, L = (a.ravel() for a in np.meshgrid(frac, lam, indexing="ij"))
            n = np.broadcast_to([np.cos(ph), 0.0, -np.sin(ph)], (F.size, 3))
            parts.append((unit(np.full_like(F, ph), L), n, F, np.full_like(F, dlam), 1))
        for la in (lam_lo, lam_hi):
            F, P = (a.ravel() for a in np.meshgrid(frac, phi, indexing="ij"))
            n = np.stack(
                [-np.sin(la) * np.sin(P), np.full_like(P, np.cos(la)), -np.sin(la) * np.cos(P)], -1
            )
            parts.append(
                (unit(P, np.full_like(P, la)), n, F, np.full_like(F, np.cos(la) * dphi), 1)
            )
    u = np.concatenate([a[0] for a in parts])
    normals = np.concatenate([a[1] for a in parts])
    frac = np.concatenate([a[2] for a in parts])
    weight = np.concatenate([a[3] for a in parts])
    power = np.concatenate([np.full(len(a[0]), a[4]) for a in parts])
    r = bottom + frac * (R - bottom)  # radius of each point
    dr = (R - bottom) / nr
    # base: r^2 w; sides: r dr w
    area = jnp.where(power == 2, r * r * weight, r * dr * weight)
    return u, normals, r, area


def absorbing(cfg, elastic, bottom, dtype, thicknesses=None) -> Dashpots:
    """The patch's absorbing base and sides (those of ``cfg.base`` and ``cfg.sides`` that
    are ``"absorbing"``) with the
    impedances of ``elastic`` (the run's :class:`~jaxmpm.mpm.LinearElastic` table, traced
    with properties) for the layers of ``thicknesses`` (``cfg``'s by default)."""
    R = SI["mars_radius"]
    u, normals, r, area = _surfaces(cfg, bottom, cfg.base == "absorbing", cfg.sides == "absorbing")
    x = u * r[:, None] - jnp.asarray([[0.0, 0.0, R]])
    t = jnp.asarray(cfg.layer_thicknesses if thicknesses is None else thicknesses, dtype)
    # the layer of each point by depth (the base's in the bottom layer)
    tops = jnp.cumsum(t)[:-1]
    layer = jnp.sum((R - r)[:, None] >= tops[None, :], -1)
    layer = jnp.minimum(layer, len(cfg.layers) - 1)
    names = elastic.names
    index = jnp.asarray([names.index(name) for name, _ in cfg.layers])[layer]
    lam, mu = lame(elastic.youngs_modulus, elastic.poissons_ratio)
    rho = elastic.density
    cp, cs = jnp.sqrt((lam + 2 * mu) / rho), jnp.sqrt(mu / rho)
    return dashpots(
        grid_for(cfg),
        x.astype(dtype),
        area.astype(dtype),
        jnp.asarray(normals, dtype),
        rho[index],
        cp[index],
        cs[index],
    )


def boundaries_for(cfg, centre, bottom, dtype, elastic=None, thicknesses=None) -> tuple:
    """The patch's boundaries (see the module): the base, then the sides."""
    R = SI["mars_radius"]
    out = ()
    if cfg.base == "reflecting":
        out += (ReflectingSphere(centre, bottom, dtype),)
    if cfg.sides == "roller":
        out += (SphericalSides(centre, R, *side_angles(cfg), dtype),)
    if cfg.base == "absorbing" or cfg.sides == "absorbing":
        out += (absorbing(cfg, elastic, bottom, dtype, thicknesses),)
    return out
