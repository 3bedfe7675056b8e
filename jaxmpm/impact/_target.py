"""The target: a layered curved patch of the planet's surface at rest under its own weight,
and the grid that covers it and the impactor."""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..constants import SI
from ..mpm import Grid
from ._frames import radial, surface_point
from ._library import MATERIALS, material_names


class Patch(NamedTuple):
    x: np.ndarray  # (n, 3) site frame
    volume: np.ndarray
    material: np.ndarray  # index into the config's material list
    bin: np.ndarray  # (s, w) surface bin of each particle's column
    bins: tuple[int, int]
    s_edges: np.ndarray
    w_edges: np.ndarray
    top_sub: float  # sub-spacing of the top layer [m]
    row: np.ndarray  # particle row (index into :func:`patch_rows`) of each particle


def patch_rows(cfg) -> tuple[tuple[int, int, int], ...]:
    """``(layer, j, k)`` of every particle row, top down: row ``j`` of the ``k`` rows that
    cut layer ``layer`` (``k = max(1, round(thickness / spacing))``, so that every layer
    exists)."""
    return tuple(
        (i, j, max(1, round(t / cfg.discretisation.spacing)))
        for i, (_, t) in enumerate(cfg.layers)
        for j in range(max(1, round(t / cfg.discretisation.spacing)))
    )


def row_depths(cfg, thickness, xp=np):
    """Depth of the centre of every particle row and the rows' thicknesses [m] for layer
    thicknesses ``thickness`` (NumPy, or ``xp=jnp``: traced and differentiable)."""
    tops, top = [], 0.0
    for i in range(len(cfg.layers)):
        tops.append(top)
        top = top + thickness[i]
    rows = patch_rows(cfg)
    return (
        xp.stack([tops[i] + (j + 0.5) * thickness[i] / k for i, j, k in rows]),
        xp.stack([thickness[i] / k for i, _, k in rows]),
    )


@functools.lru_cache(maxsize=8)
def patch(cfg) -> Patch:
    """The layered curved slab: columns on a (s, w) lattice of ``spacing``, each layer cut
    into particle rows (:func:`patch_rows`)."""
    R, h = SI["mars_radius"], cfg.discretisation.spacing
    ns, nw = max(1, round(cfg.length / h)), max(1, round(cfg.width / h))
    s_edges = -cfg.upstream * cfg.length + h * np.arange(ns + 1)
    w_edges = -0.5 * nw * h + h * np.arange(nw + 1)
    sc, wc = 0.5 * (s_edges[1:] + s_edges[:-1]), 0.5 * (w_edges[1:] + w_edges[:-1])
    S, W = np.meshgrid(sc, wc, indexing="ij")
    names = material_names(cfg)
    depth, dr = row_depths(cfg, np.array(cfg.layer_thicknesses))
    xs, vols, mats, bins, row_ids = [], [], [], [], []
    for r, (i, _, _) in enumerate(patch_rows(cfg)):
        d = depth[r]
        xs.append(surface_point(S, W, np.full(S.shape, R - d), R).reshape(-1, 3))
        vols.append(np.full(S.size, h * h * dr[r] * ((R - d) / R) ** 2))
        mats.append(np.full(S.size, names.index(cfg.layers[i][0])))
        bins.append(np.arange(S.size))
        row_ids.append(np.full(S.size, r))
    return Patch(
        np.concatenate(xs),
        np.concatenate(vols),
        np.concatenate(mats).astype(np.int32),
        np.concatenate(bins).astype(np.int32),
        (ns, nw),
        s_edges,
        w_edges,
        float(dr[0]),
        np.concatenate(row_ids).astype(np.int32),
    )


def footprint(cfg) -> tuple[float, float]:
    """The particle count and the grid's node count of a configuration, from its sizes
    alone (no array is built): what a run's memory grows with, to refuse before anything is
    allocated one that cannot fit.  Floats, so that absurd spacings do not overflow."""
    R, h, dx = SI["mars_radius"], cfg.discretisation.spacing, cfg.discretisation.dx
    ns, nw = (max(1.0, float(round(n))) for n in (cfg.length / h, cfg.width / h))
    rows = sum(max(1.0, float(round(t / h))) for _, t in cfg.layers)
    particles = ns * nw * rows + cfg.impactor_particles
    r_i = (3 * cfg.nominal_mass / (4 * math.pi * cfg.nominal_density)) ** (1 / 3)
    entry = cfg.site.zone_radius + 2 * r_i
    s_lo, s_hi = -cfg.upstream * cfg.length, (1 - cfg.upstream) * cfg.length
    sag = max(s_lo**2, s_hi**2, (cfg.width / 2) ** 2) / (2 * R)  # the curved patch's drop
    pad = 2 * (cfg.discretisation.margin + 0.5) * dx
    extent = (
        max(s_hi, r_i) - min(s_lo, -entry - r_i) + pad,
        max(cfg.width, 2 * r_i) + pad,
        max(cfg.discretisation.height, entry + 2 * r_i) + sum(cfg.layer_thicknesses) + sag + pad,
    )
    b = cfg.discretisation.block
    if not b:
        return particles, math.prod(float(math.ceil(e / dx) + 1) for e in extent)
    # a block-sparse grid: the capacity of grid_for, from a shell of the layers' thickness
    # that crosses up to two more block layers than it fills, and the impactor
    span = b * dx
    shell = (
        (cfg.length / span + 2) * (cfg.width / span + 2) * (sum(cfg.layer_thicknesses) / span + 3)
    )
    edge = (2 * r_i / dx + 3) / b + 2  # grid_for's count, bounded in floats (inf, not
    impactor = edge * edge * edge  # an OverflowError, for absurd spacings)
    return particles, (cfg.discretisation.headroom * shell + impactor + 1) * b * b * b


@functools.lru_cache(maxsize=8)
def grid_for(cfg) -> Grid:
    """A grid covering the patch, the impactor at zone entry (nominal parameters) and
    ``height`` above the surface, with ``margin`` free cells; block-sparse with
    ``discretisation.block`` (its capacity ``headroom`` times the patch's blocks, plus the
    most an impactor of the nominal size can touch)."""
    p = patch(cfg)
    dx = cfg.discretisation.dx
    r_i = (3 * cfg.nominal_mass / (4 * math.pi * cfg.nominal_density)) ** (1 / 3)
    entry = cfg.site.zone_radius + 2 * r_i
    lo = np.minimum(p.x.min(0), [-entry - r_i, -r_i, 0.0])
    hi = np.maximum(p.x.max(0), [r_i, r_i, cfg.discretisation.height])
    hi[2] = max(hi[2], entry + 2 * r_i)
    lo = lo - (cfg.discretisation.margin + 0.5) * dx
    hi = hi + (cfg.discretisation.margin + 0.5) * dx
    cells = np.ceil((hi - lo) / dx).astype(int)
    grid = Grid(tuple(lo), dx, tuple(int(c) for c in cells))
    b = cfg.discretisation.block
    if not b:
        return grid
    patch_grid = grid.sparse(p.x, b, cfg.discretisation.headroom)
    impactor = (-(-(math.ceil(2 * r_i / dx) + 2) // b) + 1) ** 3
    return Grid(grid.origin, dx, grid.cells, block=b, capacity=patch_grid.capacity + impactor)


def lithostatic(depth, n, rho, thickness, nu, xp=np):
    """Voigt stress from the weight of the layers above (densities ``rho``, thicknesses
    ``thickness``, top down) at ``depth``: vertical ``sigma_v`` along the local radial unit
    ``n``, horizontal ``K0 sigma_v`` with ``K0 = nu / (1 - nu)``."""
    g = SI["mars_gm"] / SI["mars_radius"] ** 2
    sv = xp.zeros(depth.shape, depth.dtype)
    top = 0.0
    for i in range(len(thickness)):
        sv = sv - rho[i] * g * xp.clip(depth - top, 0.0, thickness[i])
        top = top + thickness[i]
    sh = nu / (1 - nu) * sv
    sig = (
        sh[:, None, None] * (xp.eye(3, dtype=n.dtype)[None] - n[:, :, None] * n[:, None, :])
        + sv[:, None, None] * n[:, :, None] * n[:, None, :]
    )
    return xp.stack(
        [sig[:, 0, 0], sig[:, 1, 1], sig[:, 2, 2], sig[:, 1, 2], sig[:, 2, 0], sig[:, 0, 1]], -1
    )


def isotropic(cfg) -> bool:
    """Whether the patch starts in isotropic lithostatic stress (horizontal = vertical): for
    the models with strength, whose materials hold no deviator for long (Heim's rule; so do
    impact codes such as iSALE, whose targets start in lithostatic pressure), and whose
    weakest layers could not hold the elastic ``nu / (1 - nu)``; the elastic model keeps
    that ratio."""
    return cfg.physics != "elastic"


def geostatic(cfg, x, material, dtype):
    """Lithostatic initial stress of the table's materials (see :func:`lithostatic`;
    isotropic where :func:`isotropic` says so: ``nu = 1/2`` gives a ratio of 1)."""
    names = material_names(cfg)
    depth, n = radial(x)
    rho = [MATERIALS[name][2] for name, _ in cfg.layers]
    nu = np.array([MATERIALS[m][1] for m in names])[material]
    if isotropic(cfg):
        nu = np.full_like(nu, 0.5)
    return jnp.asarray(lithostatic(depth, n, rho, cfg.layer_thicknesses, nu), dtype)
