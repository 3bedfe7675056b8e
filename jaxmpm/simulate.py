"""The grazing impact end to end as one pure function: approach -> MPM (with free flight off
the grid) -> orbits.

Regimes (Massina, Roth & Gray, section II):

1. the approach (:mod:`jaxmpm.gravity`) hands the impactor to MPM at the exact time its
   sphere enters the collision zone;
2. MPM on a grid that covers the layered patch and extends well above the surface, with
   gravity toward the planet centre on every node and a reflecting sphere (the rest of the
   planet) under the patch.  Each step a particle is on the grid (MPM) or off it (free
   flight by the symplectic kick-drift-kick step under the same gravity); one that comes
   back is MPM's again; one that falls below the surface off the grid has landed
   (:mod:`jaxmpm.impact`);
3. after the MPM phase every free particle is propagated with diffrax (point mass + J2) to
   the end time, then classified (escaped / re-impacted / captured) (:mod:`jaxmpm.outcome`).

``simulate(params, cfg)`` is all of it: ``params`` holds the differentiable leaves (impact
angle, speed, impactor mass, density, azimuth), ``cfg`` the static choices.  It compiles
once per configuration, vmaps over params, and differentiates in the mode it is given.
Its stages (:func:`initial`, :func:`mpm_phase`, :func:`outcome`) are what the resumable
driver runs chunk by chunk.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
from jaxtyping import Array

from .errors import require
from .gravity import ImpactParams
from .impact import (
    Coupled,
    GrazingConfig,
    Properties,
    Start,
    coupled_phase,
    gravity_for,
    initial,
    model_for,
    n_steps,
)
from .loops import Checkpoints
from .mpm import AbstractRule, FusedAdjoint, FusedForward
from .outcome import (
    Control,
    Ejecta,
    Trench,
    control_final,
    control_run,
    control_surfaces,
    ejecta,
    trench,
)


class AbstractMode(eqx.Module):
    """How :func:`simulate` is differentiated: the MPM step's rule, the diffrax adjoint of
    the approach and the flights, and the MPM loop's checkpointing."""

    rule: eqx.AbstractVar[AbstractRule]
    checkpoints: eqx.AbstractVar[Checkpoints]

    def adjoint(self):
        """The diffrax adjoint of the approach and the flights (None: diffrax's default)."""
        return None


class ForwardMode(AbstractMode):
    """Forward mode (``jax.jvp``, ``jacfwd``): the fused forward rule and diffrax's forward
    mode; the cheapest for a few parameters, with memory constant in the number of steps."""

    rule: AbstractRule = FusedForward()
    checkpoints: Checkpoints = eqx.field(static=True, default=None)

    def __check_init__(self):
        require(
            self.checkpoints is None,
            "ForwardMode checkpoints",
            self.checkpoints,
            "None (forward mode needs no checkpointing)",
        )

    def adjoint(self):
        import diffrax

        return diffrax.ForwardMode()


class ReverseMode(AbstractMode):
    """Reverse mode (``jax.grad``): the hand-written adjoint of the MPM step and diffrax's
    checkpointed adjoint; ``checkpoints`` bounds the MPM loop's memory (None, an int >= 1,
    "sqrt" or "all": :mod:`jaxmpm.loops`)."""

    checkpoints: Checkpoints = eqx.field(static=True)
    rule: AbstractRule

    def __init__(self, checkpoints: Checkpoints = None, rule: AbstractRule = FusedAdjoint()):
        self.checkpoints = checkpoints
        self.rule = rule

    def __check_init__(self):
        c = self.checkpoints
        require(
            c is None or c in ("sqrt", "all") or (isinstance(c, int) and c >= 1),
            "checkpoints",
            c,
            "None, an int >= 1, 'sqrt' or 'all'",
        )


class Outcome(NamedTuple):
    trench: Trench
    ejecta: Ejecta | None  # None when simulate ran with flights=False
    budget: dict  # per MPM step: time, mass on grid / free / landed, momentum, peak
    # pressure on the grid, melted mass per material
    final: Coupled  # state at the end of the MPM phase (site frame)
    entry_time: Array


def mpm_phase(
    cfg: GrazingConfig,
    start: Start | Coupled,
    mode: AbstractMode = ReverseMode(),
    properties: Properties | None = None,
    steps: int | None = None,
    axes=None,
):
    """``steps`` (default all) coupled steps of the MPM phase from ``start``: the final
    state and the budget per step (over ``cfg.discretisation.slabs`` devices where that
    is set: :func:`jaxmpm.impact.coupled_phase`).  ``axes``: the site axes of a rotating
    run that starts from a :class:`Coupled` state (a :class:`Start` carries its own)."""
    return coupled_phase(
        cfg,
        model_for(cfg, mode.rule, properties, start.axes if isinstance(start, Start) else axes),
        start.coupled if isinstance(start, Start) else start,
        n_steps(cfg) if steps is None else steps,
        checkpoints=mode.checkpoints,
    )


def outcome(
    cfg: GrazingConfig,
    start: Start,
    final: Coupled,
    control: Control,
    mode: AbstractMode = ReverseMode(),
    flights: bool = True,
) -> tuple[Trench, Ejecta | None]:
    """The trench (against ``control``) and the ejecta's flights from the end of the MPM
    phase (None with ``flights=False``)."""
    tr = trench(cfg, final, start.n_patch, control)
    if not flights:
        return tr, None
    return tr, ejecta(cfg, start, final, gravity_for(cfg), adjoint=mode.adjoint())


def simulate(
    params: ImpactParams,
    cfg: GrazingConfig,
    *,
    mode: AbstractMode = ReverseMode(),
    properties: Properties | None = None,
    control: Control | None = None,
    flights: bool = True,
) -> Outcome:
    """The whole grazing impact as one pure function of ``params`` (see the module doc).

    ``mode``: :class:`ReverseMode` (default; ``jax.grad``) or :class:`ForwardMode`
    (``jax.jvp``, ``jacfwd``), the same results either way.

    ``control``: the control run the trench is measured against (:func:`control_run`,
    computed once per configuration, outside ``jit``).  When omitted, it is
    :func:`control_run`'s cached result if ``params`` are concrete, and otherwise (under
    ``jit``, ``vmap`` or a derivative) run inside the traced program, about one more MPM
    phase of the patch: pass it to avoid that.

    ``properties`` (:class:`~jaxmpm.impact.Properties`, from
    :func:`~jaxmpm.impact.properties`) makes the materials' constants and the layer
    thicknesses inputs too, for fits of many parameters (reverse mode; forward mode works
    but costs one tangent per parameter).  The control run then runs with them, inside this
    function (about one more MPM phase of the patch), since the patch's own settling
    depends on them; ``control`` must then be omitted.

    ``flights=False`` skips the debris' free flights after the MPM phase (``ejecta`` is
    then None): for what depends on the trench alone, such as a trench fit, whose
    derivative then traces several times faster (the flights' diffrax solves are most of a
    derivative's tracing; ``benchmarks/RESULTS.md``, compile times).
    """
    if properties is not None and control is not None:
        raise ValueError(
            "control is invalid with properties: the control run of traced "
            "properties runs inside simulate"
        )
    start = initial(params, cfg, mode.adjoint(), properties)
    final, hist = mpm_phase(cfg, start, mode, properties)
    if properties is not None:
        control = control_surfaces(
            cfg, *control_final(cfg, properties, mode.rule, mode.checkpoints)
        )
    elif control is None and not any(
        isinstance(a, jax.core.Tracer) for a in jax.tree.leaves(params)
    ):
        control = control_run(cfg)
    elif control is None:
        control = control_surfaces(cfg, *control_final(cfg, None, mode.rule, mode.checkpoints))
    tr, ej = outcome(cfg, start, final, control, mode, flights)
    return Outcome(trench=tr, ejecta=ej, budget=hist, final=final, entry_time=start.entry_time)


__all__ = [
    "AbstractMode",
    "ForwardMode",
    "Outcome",
    "ReverseMode",
    "mpm_phase",
    "outcome",
    "simulate",
]
