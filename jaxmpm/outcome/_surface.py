"""The ground's surface per trench bin, hard and smooth in the particle positions."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..constants import SI
from ..impact import ON_GRID, Coupled, patch


def trench_threshold(cfg) -> float:
    """The depth [m] counted as trench: ``cfg.trench_threshold``, or half the top layer's
    particle-row spacing (from ``cfg.layers``, also when properties move the layers)."""
    return float(cfg.trench_threshold or 0.5 * patch(cfg).top_sub)


def temperature(cfg) -> float:
    """The smoothing temperature [m] of the smooth surfaces: half the trench threshold."""
    return 0.5 * trench_threshold(cfg)


def trench_bins(cfg):
    """Edges (along, across) of the trench-map bins: two particle spacings, so that every
    bin holds several columns and a small sideways shift empties none."""
    p = patch(cfg)
    return p.s_edges[::2], p.w_edges[::2]


def _surface_coordinates(x, n_patch):
    """Arc along (s) and across (w) the track and altitude of the patch particles [m], in
    float64 when it is enabled."""
    R = SI["mars_radius"]
    xp = x[:n_patch].astype(jnp.float64) if jax.config.jax_enable_x64 else x[:n_patch]
    r = xp + jnp.asarray([0.0, 0.0, R], xp.dtype)[None]
    rn = jnp.linalg.norm(r, axis=-1)
    s = R * jnp.arctan2(r[:, 0], r[:, 2])
    w = R * jnp.arcsin(jnp.clip(r[:, 1] / rn, -1, 1))
    return s, w, rn - R


def _columns(cfg, x, alive, n_patch):
    """Top altitude of the patch in every surface bin (bins by current position)."""
    s_edges, w_edges = trench_bins(cfg)
    ns, nw = len(s_edges) - 1, len(w_edges) - 1
    bin_size = float(s_edges[1] - s_edges[0])
    s, w, alt = _surface_coordinates(x, n_patch)
    i = jnp.floor((s - s_edges[0]) / bin_size).astype(jnp.int32)
    j = jnp.floor((w - w_edges[0]) / bin_size).astype(jnp.int32)
    ok = alive & (i >= 0) & (i < ns) & (j >= 0) & (j < nw)
    b = jnp.where(ok, i * nw + j, ns * nw)
    top = jax.ops.segment_max(jnp.where(ok, alt, -jnp.inf), b, ns * nw + 1)[:-1]
    return top.reshape(ns, nw), b, alt


def surface(cfg, c: Coupled, n_patch: int):
    """Top altitude per bin of what rests on the ground: patch particles on the grid, not
    airborne; an empty column counts as dug to the bottom of the patch."""
    x = c.state.particles.x
    _, _, alt_now = _columns(cfg, x, jnp.ones(n_patch, bool), n_patch)
    resting = (c.phase[:n_patch] == ON_GRID) & (alt_now < 2 * cfg.discretisation.spacing)
    top, b, alt = _columns(cfg, x, resting, n_patch)
    return jnp.where(jnp.isfinite(top), top, -cfg.thickness), b, alt, resting


def _bspline(t):
    """Quadratic B-spline of ``t`` in bin units (support (-1.5, 1.5), partition of unity)."""
    a = jnp.abs(t)
    return jnp.where(a < 0.5, 0.75 - a * a, jnp.where(a < 1.5, 0.5 * (1.5 - a) ** 2, 0.0))


def smooth_surface(cfg, x, phase, n_patch: int):
    """A surface altitude per trench bin that is a smooth function of the particle
    positions (for losses and gradients; :func:`trench`'s map is piecewise constant in
    them, as particles change bins).

    Each patch particle on the grid and near the ground (weight 1 below one spacing of
    altitude, 0 above three, smooth between) spreads over the 3 x 3 bins about it with
    quadratic B-spline weights ``K``; a bin's top is the weighted log-sum-exp
    ``T log(sum_p K_p exp(alt_p / T) + exp(-thickness / T))`` at temperature ``T`` = half
    the trench threshold (the last term: an empty bin is dug to the bottom of the patch).
    """
    s_edges, w_edges = trench_bins(cfg)
    ns, nw = len(s_edges) - 1, len(w_edges) - 1
    b = float(s_edges[1] - s_edges[0])
    s, w, alt = _surface_coordinates(x, n_patch)
    ts, tw = (s - s_edges[0]) / b - 0.5, (w - w_edges[0]) / b - 0.5  # in bin-centre units
    i0 = jax.lax.stop_gradient(jnp.floor(ts + 0.5)).astype(jnp.int32)
    j0 = jax.lax.stop_gradient(jnp.floor(tw + 0.5)).astype(jnp.int32)
    sp = cfg.discretisation.spacing
    u = jnp.clip((3 * sp - alt) / (2 * sp), 0.0, 1.0)
    near = jnp.where(phase[:n_patch] == ON_GRID, u * u * (3 - 2 * u), 0.0)
    T = temperature(cfg)
    ref = jax.lax.stop_gradient(jnp.max(jnp.where(near > 0, alt, -cfg.thickness)))
    # alt <= ref where near > 0; particles far above (near = 0) would overflow exp, and
    # 0 * inf is NaN: their exponent is 0 (a double where: finite gradients, and the
    # particle at the maximum keeps its whole derivative, which a minimum would halve)
    lift = jnp.where(near > 0, alt - ref, 0.0)
    e = jnp.where(near > 0, near * jnp.exp(lift / T), 0.0)
    acc = jnp.zeros(ns * nw + 1, alt.dtype)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            i, j = i0 + di, j0 + dj
            k = _bspline(ts - i.astype(ts.dtype)) * _bspline(tw - j.astype(tw.dtype))
            ok = (i >= 0) & (i < ns) & (j >= 0) & (j < nw)
            acc = acc.at[jnp.where(ok, i * nw + j, ns * nw)].add(jnp.where(ok, k * e, 0.0))
    floor = jnp.exp((-cfg.thickness - ref) / T)
    return (ref + T * jnp.log(acc[:-1] + floor)).reshape(ns, nw)
