"""One MPM simulation over several devices: the particles split among them, the grid whole
on each (a particle decomposition with a replicated grid).

Inside ``jax.shard_map`` over a one-dimensional mesh, each device holds its share of the
particles and the whole grid (dense or block-sparse). Each transfer to the grid is summed
over the devices (``psum``: an all-reduce of the nodal arrays), so every device holds the
same nodal values and runs the grid update alike; the gathers, the constitutive update and
the particles' moves are local. A block-sparse grid's layout is the union of the devices'
blocks, and the step's checks (NaN, the CFL condition, particles off the grid) stop every
device alike. JAX's derivatives, the fused forward rule and the fused adjoint work through
it: the adjoint divides the cotangents of the model's parameters that it computes on the
(replicated) nodes by the device count, which the sum over devices would count once per
device.

What this buys is memory per device for the particles (most of a run's memory), not for
the grid: a block-sparse grid keeps that small. Particles never move between devices, so
nothing needs migrating; the price is an all-reduce of every transfer, where a domain
decomposition would exchange only the slabs' halos.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ..errors import require
from ._model import MPM
from ._state import State

#: The mesh axis's name.
AXIS = "particles"


def over_devices(
    run: Callable[[MPM, State], State], model: MPM, state: State, devices=None
) -> State:
    """``run(model, state)`` as one simulation with the particles split over ``devices``
    (all of this process's devices if None): ``run`` is any function of an MPM model and a
    state that returns a state, a loop of :func:`jaxmpm.mpm.step` for instance. The result
    equals the one-device run's to round-off (the sums over devices change the order of
    additions); jit, ``grad`` and ``jvp`` apply. The particle count must be a multiple of
    the device count (checked before anything compiles)."""
    devices = list(jax.local_devices() if devices is None else devices)
    n = state.particles.x.shape[0]
    require(
        n % len(devices) == 0,
        "particle count",
        n,
        f"a multiple of the device count ({len(devices)}): pad with particles of zero "
        "mass, or use fewer devices",
    )
    mesh = Mesh(np.array(devices), (AXIS,))
    split = eqx.tree_at(lambda m: m.grid, model, model.grid.over(AXIS))
    arrays, static = eqx.partition(split, eqx.is_array)

    def spec(a):
        return PartitionSpec(AXIS) if np.ndim(a) and a.shape[0] == n else PartitionSpec()

    state_spec = jax.tree.map(spec, state)
    # check_vma=False: equinox's in-jit checks are conditionals whose branches JAX's
    # replication types cannot match; the sums over devices are written out instead
    f = jax.shard_map(
        lambda ar, s: run(eqx.combine(ar, static), s),
        mesh=mesh,
        in_specs=(jax.tree.map(lambda _: PartitionSpec(), arrays), state_spec),
        out_specs=state_spec,
        check_vma=False,
    )
    return f(arrays, state)
