"""The control run: the patch alone, with no impactor, over the same grid and steps.

With the patch held in the grid's balance (``rest = "balanced"``, the default:
:func:`jaxmpm.mpm.rest_balance`) the patch alone stays where it started, to round-off;
with ``rest = "plain"`` it settles and creeps by kilometres at coarse resolution, and
measuring the trench against the control removes that numerical settling from the
excavation depth.  The control run is an explicit step of the pipeline:
:func:`control_run` computes it (eagerly, cached by the configuration less its flight
group, on which it does not depend) and ``simulate`` takes its result.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import equinox as eqx
import jax
import numpy as np
from jaxtyping import Array

from ..impact import LANDED, Coupled, Properties, coupled_phase, initial, model_for, n_steps
from ..loops import Checkpoints
from ..mpm import AbstractRule, Autodiff
from ._surface import smooth_surface, surface


class Control(NamedTuple):
    """The control run's surfaces: hard and smooth top altitude per trench bin [m]."""

    surface: Array
    smooth_surface: Array


def control_final(
    cfg,
    props: Properties | None = None,
    rule: AbstractRule = Autodiff(),
    checkpoints: Checkpoints = None,
) -> tuple[Coupled, int]:
    """The control run's final state and the number of patch particles, traced (the
    impactor's particles held as landed; with ``props``, the run of those properties)."""
    start = initial(cfg.nominal(), cfg, props=props)
    n_patch = start.n_patch
    c = start.coupled
    c = eqx.tree_at(lambda q: q.phase, c, c.phase.at[n_patch:].set(LANDED))
    model = model_for(cfg, rule, props, start.axes)
    return coupled_phase(cfg, model, c, n_steps(cfg), False, checkpoints)[0], n_patch


def control_surfaces(cfg, final: Coupled, n_patch: int) -> Control:
    """The :class:`Control` of a control run's final state."""
    return Control(
        surface=surface(cfg, final, n_patch)[0],
        smooth_surface=smooth_surface(cfg, final.state.particles.x, final.phase, n_patch),
    )


def control_run(cfg) -> Control:
    """The control run of ``cfg`` (its own materials and layers), computed now and cached.

    Configurations that differ in their flight group only share one control run.  Call it
    outside ``jit`` (its result is concrete: pass it to ``simulate(control=...)`` of a jitted
    or vmapped function)."""
    try:
        return _control_run(cfg.without_flight())
    except jax.errors.TracerArrayConversionError:
        raise ValueError(
            "control_run is invalid under jit, vmap or a derivative: call it "
            "outside and pass its result to simulate(control=...)"
        ) from None


@functools.lru_cache(maxsize=8)
def _control_run(cfg) -> Control:
    out = jax.jit(lambda: control_surfaces(cfg, *control_final(cfg)))()
    return Control(*(np.asarray(a) for a in out))
