"""Smooth, differentiable losses of a simulated outcome against a :class:`Target`.

Every loss is a sum of squared *residuals* (``loss = sum(r**2)``), so that the same
residuals give the Gauss-Newton / Laplace covariance (:mod:`inference.uncertainty`).

Trench (:func:`trench_residuals`).  From ``simulate``'s smooth excavation-depth map
(``trench.smooth_depth``: smooth in the particle positions, where the hard map is
piecewise constant as particles change bins):

* a soft width profile along the track, ``w(s) = sum_w h(depth / (2 thr)) dw`` with the
  cubic smooth step ``h(t) = 3t^2 - 2t^3`` on [0, 1] (exactly 0 on untouched ground, 1
  beyond twice the trench threshold, 1/2 at the threshold: the hard width's count);
* a soft depth profile, ``d(s) = sum_w depth softmax(depth / thr)`` (the row maximum when
  one column dominates, exact on flat rows, 0 on untouched rows);
* aligned along the track: the target is placed so that its area centroid sits on the
  simulated trench's (where the trench lies relative to the contact point is not a target
  property);
* scale-aware: profile residuals are divided by the target's largest width and depth and
  by ``sqrt(bins)`` (a mean square), and two global terms compare the trench area
  ``integral w ds`` and volume ``integral w d ds`` as logarithms,
  ``log((max(X, 0) + eps X_t) / ((1 + eps) X_t))`` with ``eps = 1e-3`` (finite for an
  empty trench, and for a negative volume: rows where the soft depth is negative, raised
  rims and deposits outweighing the excavation, can make ``X`` negative).

Orbits (:func:`orbit_residuals`).  Each particle off the grid at the end of the free
flight, weighted by ``capture_weight * mass`` (smooth), is compared with the *nearest*
target orbit in (a_eq, e, i) or raw (a, e, i): ``(a - a_k) / a_k``, ``(e - e_k) / scale_e``,
``(i - i_k) / scale_i``; residuals are scaled by ``sqrt(w m / sum w m)`` (a weighted mean
square); one more term compares the soft captured mass ``sum w m`` with the target mass
as a logarithm (as above).  With nothing captured only the mass term remains (its gradient
is then zero: nothing to pull on).

Combined (:func:`outcome_residuals`, :func:`loss`): ``sqrt(weights.trench) r_trench`` and
``sqrt(weights.orbit) r_orbit`` concatenated.  Default weights 1 and 1: each part is
dimensionless and O(1) for an O(1) relative mismatch (but with nothing captured the
captured-mass term is ``log(1e-3)^2 = 47.7``, which dominates the sum).

Each loss is exactly zero on its own target (tests) and has finite gradients wherever the
simulation is defined.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import jaxmpm
from jaxmpm import orbits
from jaxmpm.constants import SI
from jaxmpm.outcome import trench_threshold

from .targets import OrbitTarget, Target, TrenchTarget

EPS = 1e-3
#: The least captured mass, as a fraction of the target's, that :func:`orbit_residuals`
#: divides by.
TINY_MASS = 1e-30


class Weights(NamedTuple):
    trench: float = 1.0
    orbit: float = 1.0


class Profiles(NamedTuple):
    """Soft width and depth profiles of a trench map along the track."""

    s: jax.Array  # (ns,) bin centres along the track [m]
    width: jax.Array  # (ns,) [m]
    depth: jax.Array  # (ns,) [m]
    bin: float  # bin size [m]


def _smoothstep(t):
    t = jnp.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def profiles(trench, cfg: jaxmpm.GrazingConfig) -> Profiles:
    """Soft width and depth profiles of ``simulate(...).trench`` (see the module doc)."""
    thr = trench_threshold(cfg)
    s_edges, _ = jaxmpm.outcome.trench_bins(cfg)
    bin_size = float(s_edges[1] - s_edges[0])
    d = trench.smooth_depth
    width = jnp.sum(_smoothstep(d / (2 * thr)), axis=-1) * bin_size
    depth = jnp.sum(d * jax.nn.softmax(d / thr, axis=-1), axis=-1)
    return Profiles(trench.s_centres, width, depth, bin_size)


def _safe_divide(a, b):
    ok = b > 0
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def _log_ratio(x, target):
    # x < 0 (a volume where the raised rims and deposits across the track outweigh the
    # excavation) counts as empty: the log of a negative number would be NaN
    return jnp.log((jnp.maximum(x, 0.0) + EPS * target) / ((1 + EPS) * target))


def from_profiles(p: Profiles, name: str = "synthetic") -> TrenchTarget:
    """A trench target from simulated profiles (a synthetic target: its loss on the same
    simulation is exactly zero)."""
    s, w, d = (np.asarray(a, np.float64) for a in (p.s, p.width, p.depth))
    centre = float(np.sum(s * w) / np.sum(w)) if np.sum(w) > 0 else 0.0
    return TrenchTarget(s=s, width=w, depth=d, name=name, centre=centre, bin=p.bin)


def trench_residuals(p: Profiles, target: TrenchTarget) -> jax.Array:
    """Residuals of profiles ``p`` against ``target`` (see the module doc)."""
    dtype = p.width.dtype
    centre = _safe_divide(jnp.sum(p.s * p.width), jnp.sum(p.width))
    wt, dt = target.at(p.s - centre + target.centroid())
    wt, dt = wt.astype(dtype), dt.astype(dtype)
    n = p.s.shape[0]
    W, D = float(np.max(target.width)), float(np.max(target.depth))
    area, area_t = jnp.sum(p.width) * p.bin, jnp.sum(wt) * p.bin
    vol, vol_t = jnp.sum(p.width * p.depth) * p.bin, jnp.sum(wt * dt) * p.bin
    # the target's own area and volume over the window (they move with the alignment)
    area_t = jnp.maximum(area_t, EPS * target.area())
    vol_t = jnp.maximum(vol_t, EPS * target.volume())
    return jnp.concatenate(
        [
            (p.width - wt) / (W * np.sqrt(n)),
            (p.depth - dt) / (D * np.sqrt(n)),
            jnp.stack([_log_ratio(area, area_t), _log_ratio(vol, vol_t)]),
        ]
    )


def _elements(r, v, kind):
    el = orbits.elements(r, v, SI["mars_gm"])
    a = el.a_eq if kind == "equivalent" else el.a
    return a, el.e, el.i


def orbit_residuals(r, v, weight, mass, target: OrbitTarget) -> jax.Array:
    """Residuals of debris states ``r, v`` (planet-centred, SI) with smooth capture weights
    ``weight`` and masses ``mass`` against ``target`` (see the module doc)."""
    r, v = jnp.asarray(r, jnp.float64), jnp.asarray(v, jnp.float64)
    wm = jnp.asarray(weight, jnp.float64) * jnp.asarray(mass, jnp.float64)
    total = jnp.sum(wm)
    # states that carry no weight (on the grid) or are not bound (a capture weight's smooth
    # tail on a hyperbolic orbit) are replaced by a harmless orbit before their elements are
    # differentiated: their elements or the elements' derivatives may be infinite (e > 1),
    # and 0 * inf would poison the gradient
    moon = target.moons[0]
    safe_r = jnp.asarray([moon.a, 0.0, 0.0])
    safe_v = jnp.asarray([0.0, np.sqrt(SI["mars_gm"] / moon.a), 0.0])
    use = wm > 0
    a0, e0, _ = _elements(
        jax.lax.stop_gradient(jnp.where(use[:, None], r, safe_r)),
        jax.lax.stop_gradient(jnp.where(use[:, None], v, safe_v)),
        target.elements,
    )
    ok = use & jnp.isfinite(a0) & (a0 > 0) & (e0 < 1)
    r = jnp.where(ok[:, None], r, safe_r)
    v = jnp.where(ok[:, None], v, safe_v)
    a, e, i = _elements(r, v, target.elements)
    wm = jnp.where(ok, wm, 0.0)
    dev = jnp.stack(
        [
            jnp.stack([(a - m.a) / m.a, (e - m.e) / target.scale_e, (i - m.i) / target.scale_i], -1)
            for m in target.moons
        ],
        1,
    )
    nearest = jnp.argmin(jax.lax.stop_gradient(jnp.sum(dev * dev, -1)), axis=1)
    dev = jnp.take_along_axis(dev, nearest[:, None, None], axis=1)[:, 0]
    # each state's share of the weighted mass, over no less than TINY_MASS of the target's
    # mass: a capture weight's far tail (1e-174 on an escaping debris cloud) gave a total
    # of 1e-158 kg, whose 1 / total^2 in the share's derivative overflowed to inf
    frac = wm / jnp.maximum(total, TINY_MASS * target.mass)
    scale = jnp.where(frac > 0, jnp.sqrt(jnp.where(frac > 0, frac, 1.0)), 0.0)
    return jnp.concatenate(
        [(scale[:, None] * dev).reshape(-1), _log_ratio(total, target.mass)[None]]
    )


def needs_flights(target: Target) -> bool:
    """Whether the residuals against ``target`` read the debris' flights (its orbits do;
    a trench alone does not, and ``simulate(..., flights=False)`` then traces several times
    faster under a derivative)."""
    return target.orbits is not None


def outcome_residuals(
    outcome, cfg: jaxmpm.GrazingConfig, target: Target, weights: Weights = Weights()
) -> jax.Array:
    """All residuals of ``simulate(params, cfg)`` against ``target``."""
    parts = []
    if target.trench is not None:
        parts.append(
            np.sqrt(weights.trench)
            * trench_residuals(profiles(outcome.trench, cfg), target.trench).astype(jnp.float64)
        )
    if needs_flights(target):
        e = outcome.ejecta
        if e is None:
            raise ValueError(
                "target has orbits but the outcome has no ejecta: run simulate with "
                "flights=True (the default)"
            )
        parts.append(
            np.sqrt(weights.orbit)
            * orbit_residuals(
                e.r, e.v, e.capture_weight, outcome.final.state.particles.mass, target.orbits
            )
        )
    if not parts:
        raise ValueError("target has neither a trench nor orbits")
    return jnp.concatenate(parts)


def loss(outcome, cfg: jaxmpm.GrazingConfig, target: Target, weights: Weights = Weights()):
    """``sum(r**2)`` of :func:`outcome_residuals`."""
    r = outcome_residuals(outcome, cfg, target, weights)
    return jnp.sum(r * r)
