"""Fit impact angle, speed and mass to a target with optax.

Bounded parameters are searched through smooth transforms of unbounded ``u``:

* angle ``= (pi / 2) sigmoid(u)`` in (0, 90 deg];
* speed ``= v_min + s0 softplus(u)`` above ``min_speed`` (``s0 = 1 km/s``; by default Mars's
  escape speed, hyperbolic approaches only; 0 lets the search reach bound orbits too,
  approached from their apoapsis);
* mass ``= m0 exp(u)`` positive (``m0`` the configuration's nominal mass).

Gradients: forward mode by default (``jax.jacfwd`` over the 3 parameters: memory does not
grow with the number of steps); ``mode="reverse"`` uses ``jax.grad`` with the
configuration's checkpointing (for many parameters).  Either way the objective is wrapped
in a ``jax.custom_vjp`` whose backward pass returns the gradient computed in the chosen
mode, so optax's line searches (which call ``jax.value_and_grad``) work with both.

Optimisers: Adam with gradient clipping (``optax.apply_if_finite`` skips a non-finite
update), or L-BFGS (``optax.lbfgs`` with a backtracking Armijo line search).  A step that
lands where the loss or its gradient is not finite (the simulation fails there) is halved
back towards the last finite point, up to 3 times; then that start stops with a warning,
keeping its best iteration.  Several starts; every iteration's
parameters, loss and gradient go to HDF5 as they are computed (``out=``), so that an
interrupted fit keeps every finished iteration.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxmpm
from jaxmpm.constants import SI
from jaxmpm.errors import ConfigError

from ._optimise import (
    ADAM_CLIP,
    ADAM_LEARNING_RATE,
    NAMES,
    FitWriter,
    closed_unless_finished,
    compiled,
    iterate,
    optimizer_for,
    progress_bar,
    require_finite,
)
from .losses import Weights, needs_flights, outcome_residuals, profiles
from .targets import Target

SPEED_SCALE = 1e3
OPTIMIZERS = ("adam", "lbfgs")
MODES = ("forward", "reverse")


class Transform(NamedTuple):
    """Unbounded ``u`` <-> physical (angle [rad], speed [m/s], mass [kg])."""

    mass_scale: float
    v_min: float = SI["mars_escape_speed"]

    def physical(self, u):
        u = jnp.asarray(u)
        return jnp.stack(
            [
                0.5 * jnp.pi * jax.nn.sigmoid(u[0]),
                self.v_min + SPEED_SCALE * jax.nn.softplus(u[1]),
                self.mass_scale * jnp.exp(u[2]),
            ]
        )

    def unbounded(self, x) -> np.ndarray:
        a, v, m = (float(t) for t in x)
        if not 0 < a <= math.pi / 2:
            raise ConfigError(f"angle = {math.degrees(a)!r} deg is invalid: must be in (0, 90]")
        if not v > self.v_min:
            raise ConfigError(
                f"speed = {v!r} m/s is invalid: must be above min_speed = {self.v_min:.1f} m/s "
                f"(Mars's escape speed is {SI['mars_escape_speed']:.1f})"
            )
        if not m > 0:
            raise ConfigError(f"mass = {m!r} kg is invalid: must be > 0")
        a = min(a, 0.5 * math.pi * (1 - 1e-6))  # 90 deg itself is the sigmoid's limit
        p = a / (0.5 * math.pi)
        y = (v - self.v_min) / SPEED_SCALE
        return np.asarray(
            [math.log(p / (1 - p)), y + math.log(-math.expm1(-y)), math.log(m / self.mass_scale)]
        )


def with_values(base: jaxmpm.ImpactParams, x) -> jaxmpm.ImpactParams:
    """``base`` with angle, speed and mass replaced by ``x``."""
    x = jnp.asarray(x)
    return eqx.tree_at(
        lambda q: (q.angle, q.speed, q.mass),
        base,
        (
            x[0].astype(base.angle.dtype),
            x[1].astype(base.speed.dtype),
            x[2].astype(base.mass.dtype),
        ),
    )


def as_vector(p: jaxmpm.ImpactParams) -> np.ndarray:
    return np.asarray([float(p.angle), float(p.speed), float(p.mass)])


def as_mode(mode) -> jaxmpm.AbstractMode:
    """A derivative mode of :func:`jaxmpm.simulate`: a mode object as given, or by name:
    "forward" (:class:`jaxmpm.ForwardMode`) or "reverse" (:class:`jaxmpm.ReverseMode` with
    the "sqrt" two-level checkpointing, so that memory does not grow with the steps)."""
    if isinstance(mode, jaxmpm.AbstractMode):
        return mode
    if mode not in MODES:
        raise ConfigError(
            f"mode = {mode!r} is invalid: must be one of {MODES} or a "
            "jaxmpm.ForwardMode() / jaxmpm.ReverseMode(...)"
        )
    return jaxmpm.ForwardMode() if mode == "forward" else jaxmpm.ReverseMode("sqrt")


def _mode_name(mode: jaxmpm.AbstractMode) -> str:
    return "forward" if isinstance(mode, jaxmpm.ForwardMode) else "reverse"


def residual_fn(
    target: Target,
    cfg: jaxmpm.GrazingConfig,
    base: jaxmpm.ImpactParams,
    weights: Weights = Weights(),
    mode="forward",
):
    """``x -> residuals`` of ``simulate`` at physical parameters ``x`` (angle, speed, mass),
    differentiated in ``mode`` (see :func:`as_mode`).  The control run is computed here,
    once, before anything is traced."""
    mode = as_mode(mode)
    control = jaxmpm.control_run(cfg)
    flights = needs_flights(target)

    def f(x):
        out = jaxmpm.simulate(
            with_values(base, x), cfg, mode=mode, control=control, flights=flights
        )
        return outcome_residuals(out, cfg, target, weights)

    return f


def objective(
    target,
    cfg,
    base,
    transform: Transform,
    weights: Weights = Weights(),
    mode="forward",
    free=(True, True, True),
):
    """``u -> loss`` with a ``custom_vjp`` that returns the gradient computed in ``mode``
    (see the module doc); jit it once.  ``free`` masks the parameters that are fitted: the
    others get a zero gradient, so that neither Adam nor L-BFGS moves them."""
    mode = as_mode(mode)
    res = residual_fn(target, cfg, base, weights, mode)
    mask = jnp.asarray(free, bool)

    def value(u):
        r = res(transform.physical(jnp.where(mask, u, jax.lax.stop_gradient(u))))
        return jnp.sum(r * r)

    def value_and_grad(u):
        if isinstance(mode, jaxmpm.ForwardMode):
            # one jvp per parameter, vmapped, sharing one primal (what jacfwd does; a
            # jacfwd returning the value as aux would trace the simulation twice, and XLA
            # does not merge the two loops: 2x the time, measured)
            basis = jnp.eye(u.shape[-1], dtype=u.dtype)
            return jax.vmap(lambda e: jax.jvp(value, (u,), (e,)), out_axes=(None, 0))(basis)
        return jax.value_and_grad(value)(u)

    @jax.custom_vjp
    def f(u):
        return value(u)

    def fwd(u):
        v, g = value_and_grad(u)
        return v, g

    def bwd(g, ct):
        return (ct * g,)

    f.defvjp(fwd, bwd)
    return f


class FitResult(NamedTuple):
    params: jaxmpm.ImpactParams  # best over the starts
    loss: float
    history: list[dict]  # one per start: "x" (iters, 3), "loss", "grad" (w.r.t. x)
    best_start: int


#: Adam's defaults: the learning rate (in the unbounded coordinates) and the global-norm clip
def check_target(target: Target, cfg: jaxmpm.GrazingConfig) -> None:
    """Refuse an empty target, and a trench target longer than the patch or shorter than two
    of its trench bins (it could never be matched, or not be resolved)."""
    if not isinstance(target, Target) or (target.trench is None and target.orbits is None):
        raise ConfigError(
            f"target = {target!r} is invalid: must be an inference.Target with a "
            "trench, orbits or both (inference.named, or from_profiles)"
        )
    if target.trench is None:
        return
    if target.trench.extent() > cfg.length:
        raise ConfigError(
            f"target {target.trench.name}: length {target.trench.extent() / 1e3:.0f} km does "
            f"not fit the patch (length = {cfg.length / 1e3:.0f} km): raise length, or scale "
            "the target (inference.scaled)"
        )
    edges, _ = jaxmpm.outcome.trench_bins(cfg)
    bin_size = float(edges[1] - edges[0])
    if not target.trench.extent() >= 2 * bin_size:
        raise ConfigError(
            f"target {target.trench.name}: length {target.trench.extent():.3g} m is shorter "
            f"than two of the patch's trench bins ({bin_size:.3g} m each): raise its scale, or "
            "refine the spacing"
        )


def check_free(free) -> tuple[str, ...]:
    """``free`` (a name or names of :data:`NAMES`) as a tuple; refuses an empty or unknown one."""
    free = (free,) if isinstance(free, str) else tuple(free)
    if not free or any(n not in NAMES for n in free):
        raise ConfigError(f"free = {free!r} is invalid: must be a non-empty subset of {NAMES}")
    return free


def perturbed_starts(
    x0,
    n: int,
    spread: float = 0.3,
    seed: int = 0,
    free=NAMES,
    min_speed: float = SI["mars_escape_speed"],
) -> list[np.ndarray]:
    """``n`` starts: ``x0`` and ``n - 1`` perturbations of it (the angle by a normal relative
    ``spread``, clipped to its bounds; the speed above ``min_speed`` log-normally by
    ``spread``, the mass by ``3 * spread``); only the parameters in ``free`` are perturbed
    (the others are held fixed by the fit)."""
    free = check_free(free)
    rng = np.random.default_rng(seed)
    out = [np.asarray(x0, float)]
    for _ in range(n - 1):
        a, v, m = out[0]
        da, dv, dm = rng.normal(size=3)
        if "angle" in free:
            a = float(np.clip(a * (1 + spread * da), 1e-3, math.pi / 2))
        if "speed" in free:
            v = min_speed + (v - min_speed) * float(np.exp(spread * dv))
        if "mass" in free:
            m = m * float(np.exp(spread * 3 * dm))
        out.append(np.asarray([a, v, m]))
    return out


def fit(
    target: Target,
    cfg: jaxmpm.GrazingConfig,
    starts,
    *,
    base: jaxmpm.ImpactParams | None = None,
    steps: int = 30,
    optimizer: str = "adam",
    learning_rate: float | None = None,
    clip: float | None = None,
    mode="forward",
    weights: Weights = Weights(),
    tol: float = 0.0,
    free=NAMES,
    min_speed: float = SI["mars_escape_speed"],
    out: str | None = None,
    progress: bool = True,
) -> FitResult:
    """Fit angle, speed and mass to ``target``.

    Args:
        starts: physical starting points (angle [rad], speed [m/s], mass [kg]), a list of
            3-vectors or ImpactParams (see :func:`perturbed_starts`).
        base: the other impact parameters (density, azimuth); default the config's nominal.
        steps: iterations per start; ``tol`` stops a start early when the loss falls below.
        optimizer: "adam" (``learning_rate`` in the unbounded coordinates, default 0.1,
            and global-norm ``clip``, default 1) or "lbfgs" (its line search sets the
            step: ``learning_rate`` and ``clip`` must be left out).
        mode: "forward" (jacfwd), "reverse" (grad with the "sqrt" two-level checkpointing:
            bounded memory), or a :class:`jaxmpm.ForwardMode` / :class:`jaxmpm.ReverseMode`.
        free: the parameters fitted (a subset of ``("angle", "speed", "mass")``); the
            others keep each start's values.
        min_speed: the lowest speed searched [m/s]: Mars's escape speed by default
            (hyperbolic approaches); below it the approach is a bound orbit from its
            apoapsis (0: every speed).
        out: HDF5 path written as the fit goes (see docs/file-format.md).
    """
    if optimizer not in OPTIMIZERS:
        raise ConfigError(f"optimizer = {optimizer!r} is invalid: must be one of {OPTIMIZERS}")
    if not (isinstance(steps, int) and steps >= 1):
        raise ConfigError(f"steps = {steps!r} is invalid: must be an integer >= 1")
    for name, v in (("learning_rate", learning_rate), ("clip", clip)):
        if optimizer == "lbfgs" and v is not None:
            raise ConfigError(
                f"{name} = {v!r} is invalid with optimizer = 'lbfgs': must be "
                "left out (None); the line search sets the step"
            )
        if v is not None and not (v > 0 and math.isfinite(v)):
            raise ConfigError(f"{name} = {v!r} is invalid: must be a finite number > 0")
    adam = (
        {
            "learning_rate": ADAM_LEARNING_RATE if learning_rate is None else learning_rate,
            "clip": ADAM_CLIP if clip is None else clip,
        }
        if optimizer == "adam"
        else {}
    )
    check_target(target, cfg)
    if out:
        from jaxmpm.io import check_writable

        check_writable(out, "out")
    if isinstance(starts, jaxmpm.ImpactParams) or all(
        np.ndim(v) == 0 and not isinstance(v, jaxmpm.ImpactParams) for v in starts
    ):
        starts = [starts]  # one start: ImpactParams or (angle, speed, mass)
    starts = [
        as_vector(s) if isinstance(s, jaxmpm.ImpactParams) else np.asarray(s, float) for s in starts
    ]
    for k, s in enumerate(starts):
        if s.shape != (3,):
            raise ConfigError(
                f"start {k} = {s.tolist()} is invalid: must be (angle [rad], "
                "speed [m/s], mass [kg]) or ImpactParams"
            )
    free = check_free(free)
    mask = tuple(n in free for n in NAMES)
    base = base if base is not None else cfg.nominal()
    if not (math.isfinite(min_speed) and min_speed >= 0):
        raise ConfigError(f"min_speed = {min_speed!r} is invalid: must be a finite number >= 0")
    tf = Transform(mass_scale=float(cfg.nominal_mass), v_min=float(min_speed))
    us = [tf.unbounded(s) for s in starts]  # checks the bounds before compiling
    mode = as_mode(mode)
    f = objective(target, cfg, base, tf, weights, mode, mask)
    vg, update = compiled(f, opt := optimizer_for(optimizer, steps=steps, **adam), optimizer)
    phys_jac = jax.jit(jax.jacfwd(tf.physical))

    writer = (
        FitWriter(
            out,
            target,
            cfg,
            {
                "optimizer": optimizer,
                "mode": _mode_name(mode),
                **adam,
                "steps": steps,
                "free": list(free),
                "min_speed": float(min_speed),
            },
        )
        if out
        else None
    )
    history, best = [], (np.inf, None, -1)

    def postfix(value, x):
        return {
            "loss": f"{value:.4g}",
            "angle": f"{math.degrees(x[0]):.2f}",
            "speed": f"{x[1]:.0f}",
            "mass": f"{x[2]:.3g}",
        }

    with closed_unless_finished(writer):
        for k, u0 in enumerate(us):
            if writer:
                writer.start(k)
            # gradient w.r.t. the physical parameters: g_u = J^T g_x, J diagonal
            rows, (value, x) = iterate(
                vg,
                update,
                opt,
                u0,
                steps,
                tol,
                lambda u: np.asarray(tf.physical(u)),
                lambda u, g: np.asarray(g) / np.diag(np.asarray(phys_jac(u))),
                writer,
                progress_bar(progress, steps, f"fit start {k + 1}/{len(us)}"),
                postfix,
                f"fit start {k + 1}",
            )
            if value < best[0]:
                best = (value, x, k)
            history.append(rows)
        require_finite(best[1], " of every start")
    result = FitResult(
        params=with_values(base, best[1]), loss=best[0], history=history, best_start=best[2]
    )
    if writer:
        trench = best_trench(target, cfg, base, best[1]) if target.trench is not None else None
        writer.close(as_vector(result.params), result.loss, result.best_start, trench)
    return result


def best_trench(target: Target, cfg, base, x) -> dict[str, np.ndarray]:
    """The model's trench at ``x`` (angle, speed, mass) as the trench loss sees it: its
    soft profiles ``s``, ``width``, ``depth`` and its smooth depth map (``smooth_depth``
    on ``s_centres`` x ``w_centres``), moved along the track as the residuals align them
    with the target (area centroids together), in the target's frame [m]."""

    control = jaxmpm.control_run(cfg)
    trench = jax.jit(
        lambda x: jaxmpm.simulate(with_values(base, x), cfg, control=control, flights=False).trench
    )(jnp.asarray(x))
    p = profiles(trench, cfg)
    s, w = np.asarray(p.s, np.float64), np.asarray(p.width, np.float64)
    centre = float(np.sum(s * w) / np.sum(w)) if np.sum(w) > 0 else 0.0
    shift = target.trench.centroid() - centre
    return {
        "s": s + shift,
        "width": w,
        "depth": np.asarray(p.depth, np.float64),
        "s_centres": np.asarray(trench.s_centres, np.float64) + shift,
        "w_centres": np.asarray(trench.w_centres, np.float64),
        "smooth_depth": np.asarray(trench.smooth_depth, np.float64),
    }
