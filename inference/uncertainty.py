"""How well a fit determines its parameters: Gauss-Newton / Laplace covariance, loss slices.

At the optimum ``x*`` of ``loss = sum(r**2)`` with residuals ``r`` measured in units of
their noise ``sigma`` (``r / sigma`` ~ N(0, 1)), the Laplace approximation of the
posterior is Gaussian with covariance ``(J^T J)^-1``, ``J = d(r / sigma) / dx`` (the
Gauss-Newton Hessian; exact for linear models).  The residuals of :mod:`inference.losses`
are relative mismatches, so ``sigma`` is a relative noise level (default 5%).

The covariance is computed in (angle [rad], speed [m/s], ln mass) - the mass spans orders
of magnitude - from the SVD of the Jacobian with its columns scaled to unit norm, so that
a direction the residuals do not determine shows as an infinite variance (with a warning)
instead of an error or a spurious zero.  Correlations near +-1 flag degeneracies: a
trench's size is set mostly by the impact energy and angle (on the reduced configuration of
the tests, with the patch at rest, angle and mass correlate by -0.21).
"""

from __future__ import annotations

import functools
import hashlib
import math
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import jaxmpm
from jaxmpm.errors import ConfigError
from jaxmpm.io import per_unit, product_units

from .ensemble import base_params, sharded_map
from .fit import NAMES, check_free, residual_fn, with_values
from .losses import Weights, needs_flights, outcome_residuals
from .targets import Target


class _ByValue:
    """A pytree of arrays that hashes and compares by its values (so that a function built
    on a target can be cached)."""

    def __init__(self, tree):
        self.tree = tree
        leaves, treedef = jax.tree.flatten(tree)
        self.key = (
            str(treedef),
            tuple(
                (a.shape, a.dtype.str, hashlib.sha1(np.ascontiguousarray(a).tobytes()).hexdigest())
                for a in map(np.asarray, leaves)
            ),
        )

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, _ByValue) and self.key == other.key


#: The ``units`` attribute of each array of :class:`Laplace` in a fit file's ``/laplace``
LAPLACE_UNITS = {  # per column (ln mass is dimensionless); covariance u_i u_j
    "x": ["rad", "m/s", "kg"],
    "covariance": product_units(["rad", "m/s", "1"]),
    "std": ["rad", "m/s", "kg"],
    "correlation": "1",
}
#: The units of the Laplace coordinates (angle, speed, ln mass), by parameter name.
COORDINATE_UNITS = dict(zip(NAMES, ("rad", "m/s", "1")))


def jacobian_units(free) -> list[str]:
    """The units of the Jacobian's columns, one per free parameter (``r / sigma`` is
    dimensionless)."""
    return per_unit([COORDINATE_UNITS[k] for k in free])


class Laplace(NamedTuple):
    x: np.ndarray  # (3,) angle [rad], speed [m/s], mass [kg]
    covariance: np.ndarray  # (3, 3) in (angle, speed, ln mass); 0 for fixed parameters
    std: np.ndarray  # (3,) angle [rad], speed [m/s], mass [kg] (linearised); inf: undetermined
    correlation: np.ndarray  # (3, 3); nan where a parameter is fixed or undetermined
    jacobian: np.ndarray  # (m, k) of r / sigma w.r.t. the k free (angle, speed, ln mass)
    sigma: float
    free: tuple = NAMES  # the parameters the covariance is over (the others held fixed)

    def table(self) -> str:
        a, v, m = self.x
        sa, sv, sm = self.std
        fixed = [name not in self.free for name in NAMES]
        rows = [
            f"angle  {math.degrees(a):10.3f} +- {math.degrees(sa):.3g} deg",
            f"speed  {v:10.1f} +- {sv:.3g} m/s",
            f"mass   {m:10.4g} +- {sm:.3g} kg ({sm / m:.2%})",
        ]
        lines = [r if not f else r.split(" +-")[0] + " (held fixed)" for r, f in zip(rows, fixed)]
        lines.append("correlation (angle, speed, ln mass):")
        for name, row in zip(NAMES, self.correlation):
            lines.append(f"  {name:6s}" + "".join(f"{c:+8.3f}" for c in row))
        return "\n".join(lines)


def gauss_newton(jac: np.ndarray, sigma: float = 1.0, rcond: float = 1e-10) -> np.ndarray:
    """``sigma^2 (J^T J)^-1`` for the residual Jacobian ``J`` (rows: residuals).

    From the SVD of ``J`` with its columns scaled to unit norm, so that the parameters'
    units do not decide what counts as determined (speed in m/s against an angle in rad
    puts ``J^T J``'s condition number past 1e12 by the units alone).  A direction whose
    scaled singular value is at most ``rcond`` times the largest is not determined by the
    residuals: the parameters it involves get an infinite variance (and NaN covariances),
    never a zero one."""
    J = np.asarray(jac, float) / sigma
    if not np.all(np.isfinite(J)):
        raise FloatingPointError(
            "the residual Jacobian is not finite (the simulation's derivative fails at this point)"
        )
    norm = np.linalg.norm(J, axis=0)
    d = np.where(norm > 0, norm, 1.0)
    # J = Q R: R (k x k at most) has J's singular values, without an m x m factor
    _, s, vt = np.linalg.svd(np.linalg.qr(J / d, mode="r"))  # vt: (k, k) even for m < k
    s = np.concatenate([s, np.zeros(vt.shape[0] - s.shape[0])])
    ok = s > rcond * s.max() if s.max() > 0 else np.zeros(s.shape, bool)
    inv = np.where(ok, 1.0 / np.where(ok, s, 1.0) ** 2, 0.0)
    cov = (vt.T * inv) @ vt / np.outer(d, d)
    involved = np.any(np.abs(vt[~ok]) > 1e-8, axis=0)
    cov[involved, :] = np.nan
    cov[:, involved] = np.nan
    cov[involved, involved] = np.inf
    return cov


def laplace(
    target: Target,
    cfg: jaxmpm.GrazingConfig,
    x,
    *,
    base: jaxmpm.ImpactParams | None = None,
    weights: Weights = Weights(),
    sigma: float = 0.05,
    free=NAMES,
) -> Laplace:
    """Laplace covariance at ``x`` = (angle [rad], speed [m/s], mass [kg]) (the optimum of a
    fit) from the forward-mode Jacobian of the residuals, over the parameters ``free`` (the
    others held fixed at ``x``: zero variance, as in a fit that did not move them).
    Parameters the residuals do not determine get an infinite variance and a warning."""
    if not (np.isfinite(sigma) and sigma > 0):
        raise ConfigError(f"sigma = {sigma!r} is invalid: must be a finite number > 0")
    free = check_free(free)
    x = np.asarray(x, float)
    if x.shape != (3,) or not (0 < x[0] <= math.pi / 2 and x[1] > 0 and x[2] > 0):
        raise ConfigError(
            f"x = {x.tolist()} is invalid: must be (angle in (0, pi/2] rad, speed "
            "> 0 m/s, mass > 0 kg)"
        )
    base = base if base is not None else cfg.nominal()
    jac = _jacobian_fn(cfg, _ByValue(base), Weights(*weights), _ByValue(target))
    y = jnp.asarray([x[0], x[1], math.log(x[2])])
    cols = [NAMES.index(n) for n in NAMES if n in free]
    J = np.asarray(jac(y))[:, cols] / sigma
    cov = np.zeros((3, 3))
    cov[np.ix_(cols, cols)] = gauss_newton(J)
    var = np.diag(cov)
    undetermined = [NAMES[k] for k in cols if not np.isfinite(var[k])]
    if undetermined:
        warnings.warn(
            f"laplace: the residuals do not determine {', '.join(undetermined)} at "
            f"x = {x.tolist()} (a zero or degenerate Jacobian): infinite variance",
            RuntimeWarning,
            stacklevel=2,
        )
    d = np.sqrt(np.maximum(var, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(d, d)  # 0 / 0 for a fixed parameter
    corr[~np.isfinite(corr)] = np.nan
    std = np.asarray([d[0], d[1], x[2] * d[2]])
    return Laplace(
        x=x,
        covariance=cov,
        std=std,
        correlation=corr,
        jacobian=J,
        sigma=sigma,
        free=tuple(NAMES[k] for k in cols),
    )


@functools.lru_cache(maxsize=8)
def _jacobian_fn(cfg: jaxmpm.GrazingConfig, base: _ByValue, weights: Weights, target: _ByValue):
    """The jitted forward-mode Jacobian of the residuals in (angle, speed, ln mass), one per
    configuration, impact and target (a second covariance there does not compile again)."""
    res = residual_fn(target.tree, cfg, base.tree, weights, "forward")
    # x = (a, v, exp(l))
    return jax.jit(jax.jacfwd(lambda y: res(jnp.stack([y[0], y[1], jnp.exp(y[2])]))))


class Slice(NamedTuple):
    axes: tuple[int, int]  # which parameters vary (indices into NAMES)
    values: tuple[np.ndarray, np.ndarray]  # their values on the grid
    loss: np.ndarray  # (n0, n1)
    x: np.ndarray  # the centre


@functools.lru_cache(maxsize=8)
def _slice_member(
    cfg: jaxmpm.GrazingConfig, density: float, azimuth: float, weights: Weights, target: _ByValue
):
    """``x -> loss`` for one configuration and target (one function object for each, so
    that a second slice with the same batch shape does not compile again)."""
    base = base_params(cfg, density, azimuth)
    control = jaxmpm.control_run(cfg)  # once, before the slice is traced

    flights = needs_flights(target.tree)

    def f(p):
        out = jaxmpm.simulate(with_values(base, p), cfg, control=control, flights=flights)
        r = outcome_residuals(out, cfg, target.tree, weights)
        return jnp.sum(r * r)

    return f


def slice_axes(free=NAMES) -> tuple[int, int]:
    """The two parameters a loss slice is taken in for a fit of ``free``: speed and mass
    when all three are fitted, the two fitted ones, or the one fitted and speed (mass for
    a fit of the speed alone)."""
    idx = [NAMES.index(n) for n in NAMES if n in free]
    if len(idx) == 3:
        return (1, 2)
    return tuple(sorted(idx if len(idx) == 2 else [idx[0], 1 if idx[0] != 1 else 2]))


def landscape(
    target: Target,
    cfg: jaxmpm.GrazingConfig,
    x,
    *,
    axes=(1, 2),
    spans=(0.2, 0.5),
    n: int = 5,
    base: jaxmpm.ImpactParams | None = None,
    weights: Weights = Weights(),
    devices=None,
) -> Slice:
    """The loss on an ``n x n`` grid about ``x`` in two parameters (relative ``spans``;
    the angle span is relative too, and angles are clipped to (0, 90] deg), run as one
    sharded ensemble."""
    if (
        len(axes) != 2
        or axes[0] == axes[1]
        or not all(isinstance(k, (int, np.integer)) and 0 <= k < 3 for k in axes)
    ):
        raise ConfigError(
            f"axes = {axes!r} is invalid: must be two different indices into {NAMES} (0, 1 or 2)"
        )
    if len(spans) != 2 or not all(np.isfinite(s) and 0 < s < 1 for s in spans):
        raise ConfigError(f"spans = {spans!r} is invalid: must be two relative spans in (0, 1)")
    if not (isinstance(n, (int, np.integer)) and n >= 2):
        raise ConfigError(f"n = {n!r} is invalid: must be an integer >= 2")
    base = base if base is not None else cfg.nominal()
    x = np.asarray(x, float)
    vals = [x[k] * (1 + np.linspace(-s, s, n)) for k, s in zip(axes, spans)]
    vals = [np.clip(v, 1e-3, math.pi / 2) if k == 0 else v for k, v in zip(axes, vals)]
    pts = np.repeat(x[None], n * n, 0)
    g0, g1 = np.meshgrid(*vals, indexing="ij")
    pts[:, axes[0]], pts[:, axes[1]] = g0.ravel(), g1.ravel()
    pts[:, 0] = np.clip(pts[:, 0], 1e-3, math.pi / 2)

    f = _slice_member(
        cfg, float(base.density), float(base.azimuth), Weights(*weights), _ByValue(target)
    )
    loss = sharded_map(f, pts, devices).reshape(n, n)
    return Slice(tuple(axes), tuple(vals), loss, x)


def plot_slice(sl: Slice, path: str, truth=None):

    from jaxmpm.plot import subplots

    scale = {0: (math.degrees(1), "angle [deg]"), 1: (1e-3, "speed [km/s]"), 2: (1.0, "mass [kg]")}
    (s0, l0), (s1, l1) = scale[sl.axes[0]], scale[sl.axes[1]]
    fig, ax = subplots(figsize=(6, 5), constrained_layout=True)
    cs = ax.contourf(
        sl.values[0] * s0, sl.values[1] * s1, np.log10(sl.loss.T + 1e-30), 20, cmap="viridis"
    )
    fig.colorbar(cs, ax=ax, label="log10 loss")
    ax.plot(sl.x[sl.axes[0]] * s0, sl.x[sl.axes[1]] * s1, "w*", ms=12, label="fit")
    if truth is not None:
        held = [k for k in range(3) if k not in sl.axes][0]
        on_plane = np.isclose(truth[held], sl.x[held], rtol=1e-9)
        ax.plot(
            truth[sl.axes[0]] * s0,
            truth[sl.axes[1]] * s1,
            "r+",
            ms=12,
            label="truth" if on_plane else f"truth (projected: its {NAMES[held]} differs)",
        )
    ax.set(xlabel=l0, ylabel=l1, title="loss landscape slice")
    if sl.axes[1] == 2:
        ax.set_yscale("log")
    ax.legend()
    fig.savefig(path, dpi=110)
    return path
