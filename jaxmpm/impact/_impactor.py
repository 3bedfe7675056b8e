"""The impactor's particles: a ball of equal-volume points, with optional cores."""

from __future__ import annotations

import functools

import numpy as np

from ._library import material_names


@functools.lru_cache(maxsize=8)
def unit_ball(n: int) -> np.ndarray:
    """``n`` points filling the unit ball evenly: the ``n`` lattice points nearest the centre
    of a cubic lattice scaled so that each stands for an equal share of the volume."""
    a = (4 * np.pi / 3 / n) ** (1 / 3)  # lattice constant for volume 4/3 pi over n points
    k = int(np.ceil(1.5 / a)) + 1
    g = (np.arange(-k, k + 1) + 0.5) * a
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    d = np.linalg.norm(pts, axis=-1)
    return pts[np.argsort(d, kind="stable")[:n]]


def impactor_materials(cfg) -> np.ndarray:
    names = material_names(cfg)
    u = unit_ball(cfg.impactor_particles)
    mat = np.full(len(u), names.index(cfg.impactor_material), np.int32)
    for m, rf, off in cfg.cores:  # cores along the track axis (Massina, Roth & Gray's Fig. 6)
        inside = np.linalg.norm(u - np.array([off, 0.0, 0.0]), axis=-1) < rf
        mat[inside] = names.index(m)
    return mat
