"""Fit material constants and layer thicknesses (:class:`jaxmpm.Properties`) to a
target, by reverse mode: the many-parameter fits that reverse mode with checkpointing is for.

Each fitted entry is positive and searched as ``v = v0 exp(u)`` from its starting value
``v0``; Adam with global-norm clipping, guarded by ``optax.apply_if_finite``, as
:func:`inference.fit`.  The gradient is ``jax.grad`` through ``simulate(...,
properties=...)`` with the configuration's checkpointing ("sqrt" when none is set, so that
memory stays bounded).  Every iteration's values, loss and gradient go to HDF5 as they are
computed (``out=``; the layout of a fit file, ``kind = "fit-properties"``, one start).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import jaxmpm
from jaxmpm.errors import ConfigError
from jaxmpm.io import check_writable

from ._optimise import (
    FitWriter,
    closed_unless_finished,
    compiled,
    iterate,
    optimizer_for,
    progress_bar,
    require_finite,
)
from .fit import (
    check_target,
)
from .losses import Weights, loss, needs_flights
from .targets import Target

#: Fittable fields: where they live in Properties, and their units.  Poisson's ratio is
#: bounded on both sides and is not offered.
FIELDS = {
    "youngs_modulus": ("elastic", "Pa"),
    "density": ("elastic", "kg/m^3"),
    "cohesion": ("strength", "Pa"),
    "friction": ("strength", "1"),
    "yield_max": ("strength", "Pa"),
    "tension": ("strength", "Pa"),
    "layers": (None, "m"),
}


class PropertyFit(NamedTuple):
    properties: jaxmpm.Properties  # the best iteration's
    loss: float
    names: tuple[str, ...]  # "field:material" (or "layers:layer") of each fitted value
    values: np.ndarray  # the best iteration's fitted values, in the order of names
    history: dict  # "x" (iters, k) values, "loss", "grad" (w.r.t. the values)


def _index(cfg: jaxmpm.GrazingConfig, field: str, which: str) -> int:
    if field not in FIELDS:
        raise ConfigError(f"property field = {field!r} is invalid: must be one of {tuple(FIELDS)}")
    if field == "layers":
        names = tuple(n for n, _ in cfg.layers)
    else:
        names = jaxmpm.impact.material_names(cfg)
    if which not in names:
        raise ConfigError(f"{field} of {which!r} is invalid: must be one of {names}")
    if names.count(which) > 1:
        raise ConfigError(
            f"{field} of {which!r} is ambiguous: the configuration has "
            f"{names.count(which)} layers of it"
        )
    if FIELDS[field][0] == "strength" and cfg.physics == "elastic":
        raise ConfigError(f"{field} is invalid with strength = 'elastic' (no strength table)")
    layers = {n for n, _ in cfg.layers}
    if field == "density" and which not in layers and not cfg.cores:
        raise ConfigError(
            f"density of {which!r} is invalid: only the impactor is made of it, "
            "and the impactor's mass and density are ImpactParams (mass, "
            "density); fit those with inference.fit"
        )
    return names.index(which)


def entries(cfg: jaxmpm.GrazingConfig, free):
    """``free`` as a tuple of ``(field, name)`` pairs and their ``(field, index)`` entries in
    :class:`~jaxmpm.Properties`; refuses unknown, ambiguous or repeated entries."""
    if isinstance(free, tuple) and len(free) == 2 and all(isinstance(a, str) for a in free):
        free = [free]  # one (field, name) pair
    free = tuple(tuple(f) for f in free)
    if not free:
        raise ConfigError("free = () is invalid: name at least one (field, name) pair")
    if any(len(f) != 2 for f in free):
        raise ConfigError(
            f"free = {free!r} is invalid: must be (field, name) pairs, e.g. "
            "[('layers', 'ice'), ('cohesion', 'soil')]"
        )
    idx = tuple((field, _index(cfg, field, which)) for field, which in free)
    if len(set(idx)) != len(idx):
        raise ConfigError(f"free = {free!r} is invalid: an entry is named twice")
    return free, idx


def _getter(field):
    group = FIELDS[field][0]
    return lambda q: getattr(q if group is None else getattr(q, group), field)


def with_entries(props: jaxmpm.Properties, free, values) -> jaxmpm.Properties:
    """``props`` with the entries ``free`` (``(field, index)`` pairs) set to ``values``."""
    for (field, i), v in zip(free, values):
        get = _getter(field)
        props = eqx.tree_at(get, props, get(props).at[i].set(v.astype(get(props).dtype)))
    return props


def fit_properties(
    target: Target,
    cfg: jaxmpm.GrazingConfig,
    params: jaxmpm.ImpactParams,
    free,
    *,
    start: jaxmpm.Properties | None = None,
    steps: int = 30,
    learning_rate: float = 0.05,
    clip: float = 1.0,
    weights: Weights = Weights(),
    tol: float = 0.0,
    out: str | None = None,
    progress: bool = True,
    checkpoints="sqrt",
) -> PropertyFit:
    """Fit the entries ``free`` of the properties to ``target`` at impact ``params``.

    Args:
        free: ``(field, name)`` pairs, e.g. ``[("layers", "ice"), ("cohesion", "soil")]``:
            a field of :data:`FIELDS` and a material (or, for ``layers``, a layer) of the
            configuration.
        start: the starting properties (default the configuration's, :func:`properties`).
        learning_rate: Adam's, in the log of each value (0.05: steps of about 5 %).
        out: HDF5 path written as the fit goes.
        checkpoints: the MPM loop's checkpointing in reverse mode (:class:`jaxmpm.ReverseMode`;
            default the bounded-memory "sqrt").
    """
    if not (isinstance(steps, int) and steps >= 1):
        raise ConfigError(f"steps = {steps!r} is invalid: must be an integer >= 1")
    for name, v in (("learning_rate", learning_rate), ("clip", clip)):
        if not (np.isfinite(v) and v > 0):
            raise ConfigError(f"{name} = {v!r} is invalid: must be a finite number > 0")
    if not np.isfinite(tol):
        raise ConfigError(f"tol = {tol!r} is invalid: must be a finite number")
    free, idx = entries(cfg, free)
    check_target(target, cfg)
    if out:
        check_writable(out, "out")
    start = start if start is not None else jaxmpm.properties(cfg)
    jaxmpm.impact.check_properties(cfg, start)
    v0 = np.array([float(_getter(f)(start)[i]) for f, i in idx])
    ok = np.isfinite(v0) & (v0 > 0)
    if not np.all(ok):
        bad = int(np.argmin(ok))
        raise ConfigError(
            f"start {free[bad][0]} of {free[bad][1]!r} = {v0[bad]!r} is invalid: "
            "must be finite and > 0 (values are fitted in their logarithm)"
        )
    mode = jaxmpm.ReverseMode(checkpoints)
    names = tuple(f"{f}:{w}" for f, w in free)
    units = tuple(FIELDS[f][1] for f, _ in free)

    flights = needs_flights(target)

    def value(u):
        q = with_entries(start, idx, jnp.asarray(v0) * jnp.exp(u))
        out = jaxmpm.simulate(params, cfg, mode=mode, properties=q, flights=flights)
        return loss(out, cfg, target, weights)

    opt = optimizer_for("adam", learning_rate, clip, steps)
    vg, update = compiled(value, opt, "adam")
    writer = (
        FitWriter(
            out,
            target,
            cfg,
            {
                "optimizer": "adam",
                "mode": "reverse",
                "learning_rate": learning_rate,
                "clip": clip,
                "steps": steps,
                "free": list(names),
            },
            names,
            units,
            kind="fit-properties",
        )
        if out
        else None
    )
    with closed_unless_finished(writer):
        if writer:
            writer.start(0)
        # d loss / d v = (d loss / d u) / v
        rows, best = iterate(
            vg,
            update,
            opt,
            np.zeros(len(idx)),
            steps,
            tol,
            lambda u: v0 * np.exp(np.asarray(u)),
            lambda u, g: np.asarray(g) / (v0 * np.exp(np.asarray(u))),
            writer,
            progress_bar(progress, steps, "fit properties"),
            lambda value, x: {"loss": f"{value:.4g}"},
            "fit_properties",
        )
        require_finite(best[1], "")
    props = with_entries(start, idx, jnp.asarray(best[1]))
    if writer:
        writer.close(best[1], best[0])
    return PropertyFit(
        properties=props, loss=best[0], names=names, values=np.asarray(best[1]), history=rows
    )
