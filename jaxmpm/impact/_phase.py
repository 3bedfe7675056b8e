"""The MPM phase's loop of coupled steps, on one device or over several.

With ``discretisation.slabs = N`` the grid is cut along its first axis (the track) into
``N`` slabs, one per device, at edges that share the patch's particles out about evenly
(:func:`jaxmpm.mpm.slab_trajectory`, sized by the patch at rest): each device steps the
particles of its slab, on the grid or in free flight (a particle off the grid belongs to
the slab of its nearest cell), and the particles that cross a slab's edge move to the
neighbour after each step.  The edges and each device's particle slots (``slab_headroom``
times the most patch particles in one slab, plus the impactor's) depend on the
configuration only, so one compiled chunk serves every start, and the resumable driver's
chunks are the same.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ..errors import require
from ..loops import Checkpoints, scan, trajectory
from ..mpm import MPM, State, block_order, slab_trajectory
from ._coupled import Coupled, budget, coupled_step
from ._target import grid_for, patch


def check_slabs(cfg) -> None:
    """Refuse a configuration whose slabs this process cannot run: fewer devices than
    slabs, or a grid too short for two cells per slab."""
    n = cfg.discretisation.slabs
    if not n:
        return
    have = jax.local_device_count()
    require(
        n <= have,
        "slabs",
        n,
        f"at most the number of devices of this process ({have}; on a CPU, set "
        f"XLA_FLAGS=--xla_force_host_platform_device_count={n} before JAX starts)",
    )
    cells = grid_for(cfg).cells[0]
    require(
        cells >= 2 * n,
        "slabs",
        n,
        f"at most {cells // 2}: two cells per slab of the grid's {cells} along the track",
    )


def _permuted(c: Coupled, order) -> Coupled:
    p = jax.tree.map(lambda a: a[order], c.state.particles)
    return Coupled(State(p, c.state.time, c.state.step), c.phase[order])


def coupled_phase(
    cfg,
    model: MPM,
    c: Coupled,
    steps: int,
    observe: bool = True,
    checkpoints: Checkpoints = None,
):
    """``steps`` coupled steps of ``c`` with ``model``: the final state and (``observe``)
    the budget after each step (:func:`budget`; None without), over
    ``discretisation.slabs`` devices where that is set.  With ``discretisation.sort`` the
    steps take the particles sorted by grid block (:func:`jaxmpm.mpm.block_order`), and
    the final state has them back in their order."""
    if cfg.discretisation.sort:
        order = block_order(model.grid, c.state.particles.x)
        unsorted = dataclasses.replace(
            cfg, discretisation=dataclasses.replace(cfg.discretisation, sort=False)
        )
        final, rows = coupled_phase(
            unsorted, model, _permuted(c, order), steps, observe, checkpoints
        )
        back = jnp.zeros_like(order).at[order].set(jnp.arange(order.shape[0], dtype=order.dtype))
        return _permuted(final, back), rows
    if not cfg.discretisation.slabs:
        run = trajectory(
            lambda c: coupled_step(model, c),
            steps,
            (lambda c: budget(c, model)) if observe else (lambda c: None),
            checkpoints=checkpoints,
            light_step=True,
        )
        return run(c)
    check_slabs(cfg)

    def advance(m, state, phase, held):
        out = coupled_step(m, Coupled(state, phase), held)
        return out.state, out.phase

    def seen(m, state, phase, held):
        return budget(Coupled(state, phase), m, held)

    state, phase, rows = slab_trajectory(
        model,
        c.state,
        steps,
        c.phase,
        advance,
        seen if observe else None,
        devices=jax.local_devices()[: cfg.discretisation.slabs],
        sizing=patch(cfg).x,
        headroom=cfg.discretisation.slab_headroom,
        off_grid=True,
        loop=lambda body, init, n: scan(body, init, n, checkpoints, True),
    )
    return Coupled(state, phase), rows
