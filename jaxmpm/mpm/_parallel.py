"""One MPM simulation over several devices: the particles split among them with the grid
whole on each (:func:`over_devices`, a particle decomposition), or the grid cut into slabs
with each device its slab's particles (:func:`over_slabs`, a domain decomposition).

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
nothing needs migrating; the price is an all-reduce of every transfer.

The domain decomposition (:mod:`jaxmpm.mpm._slabs`) cuts the box along its first axis into
one slab per device.  Each device holds the nodes of its slab (and a layer on either side)
and the particles whose cell lies in it, in a static number of slots (its *capacity*; the
empty slots are inactive copies of a particle, so that every number in them stays finite).
A transfer exchanges only the two node layers that neighbouring boxes share (collective
permutes), and after each step the particles that crossed into a neighbour's slab move to
it (a particle moves less than a cell per step, and a slab is at least two cells, so only
to a neighbour).  Memory per device then scales with its slab, grid and particles alike.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ..errors import concrete, require
from ._blocks import count_blocks
from ._model import MPM, step
from ._shape import base_cell
from ._slabs import balanced_edges, neighbours, owner
from ._state import State

#: The mesh axis's name.
AXIS = "particles"


def over_devices(
    run: Callable[[MPM, State], State], model: MPM, state: State, devices=None
) -> State:
    """``run(model, state)`` as one simulation with the particles split over ``devices``
    (None: all devices, those of every process under ``jax.distributed``, where each
    process passes the same state): ``run`` is any function of an MPM model and a state
    that returns a state, a loop of :func:`jaxmpm.mpm.step` for instance. The result
    equals the one-device run's to round-off (the sums over devices change the order of
    additions); jit, ``grad`` and ``jvp`` apply. The particle count must be a multiple of
    the device count (checked before anything compiles). Over several processes the
    result is a global array: ``jax.experimental.multihost_utils.process_allgather``
    brings it to each."""
    devices = list(jax.devices() if devices is None else devices)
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


def over_slabs(
    model: MPM,
    state: State,
    steps: int,
    devices=None,
    capacity: int | None = None,
    balance: bool = True,
    edges=None,
) -> State:
    """``steps`` MPM steps of ``state`` as one simulation with the grid cut into one slab
    per device along its first axis (None: all devices, those of every process under
    ``jax.distributed``, where each process passes the same state), each device
    stepping the particles in its slab; the same as ``steps`` calls of
    :func:`jaxmpm.mpm.step` on one device, to round-off, with the particles in their
    original order.  jit, ``grad`` and ``jvp`` apply, with every derivative rule.

    ``edges``: the slabs' first cells and the end of the last (see :class:`Grid`);
    otherwise, with ``balance`` and positions known before the run (not traced: under
    ``jit``, close over the state, or pass ``edges`` from :func:`balanced_edges`), edges
    that give each slab about as many of the particles at the start; otherwise slabs of
    equal widths (the grid's first axis a multiple of the device count).  ``capacity`` is
    the particles one device can hold (default: twice the most that any slab holds at the
    start, at most all of them).  Refused before anything compiles: fewer than two cells
    in a slab, a capacity below the start's particles in one slab.  A step after which
    more particles are in one slab than its capacity stops with the reason, as does a
    particle that leaves the grid."""
    final, _, _ = slab_trajectory(
        model, state, steps, devices=devices, capacity=capacity, balance=balance, edges=edges
    )
    return final


def _mpm_step(model, state, extra, held):
    return step(model, state, held), extra


def _scan(body, init, length):
    return jax.lax.scan(body, init, None, length=length)


def slab_trajectory(
    model: MPM,
    state: State,
    steps: int,
    extra=None,
    advance: Callable = _mpm_step,
    observe: Callable | None = None,
    *,
    devices=None,
    capacity: int | None = None,
    balance: bool = True,
    edges=None,
    sizing=None,
    headroom: float = 2.0,
    off_grid: bool = False,
    loop: Callable = _scan,
):
    """The loop of :func:`over_slabs` for steps that do more than MPM: ``(state, extra,
    observed)`` after ``steps`` calls of ``advance(model, state, extra, held) -> (state,
    extra)`` on each device's slots (``held``: the slots that hold a particle; the default
    is one MPM step of those), with every particle moved to the device of its slab after
    each call.  ``extra`` is a pytree of arrays with one row per particle that travel with
    them (None: none); ``observe(model, state, extra, held)``, if given, is taken after
    every step, its sums over the particles written with ``model.grid.total`` (which sums
    over the devices), and comes back stacked over the steps as on one device.

    ``sizing``: positions (NumPy, ``(m, dim)``, ``m`` at most the particles) that size the
    slabs and the capacity instead of the state's (which must otherwise be concrete for
    balanced slabs and the default capacity): the default capacity is then ``headroom``
    times the most in one slab plus the ``n - m`` particles that ``sizing`` leaves out.
    ``off_grid``: particles may leave the grid (a free flight in ``advance``); the slab of
    one off the grid is that of its nearest cell.  ``loop(body, init, length)``: the scan
    of the steps (default ``lax.scan``; a checkpointed scan for reverse mode).  The other
    arguments are :func:`over_slabs`'s."""
    devices = list(jax.devices() if devices is None else devices)
    nd, n = len(devices), state.particles.count
    require(model.reference is None, "reference state over slabs", model.reference, "None")
    require(steps >= 0, "steps", steps, "an integer >= 0")
    x = concrete(state.particles.x) if sizing is None else np.asarray(sizing)
    if x is None:  # traced positions: checked in the run
        require(capacity is not None, "slab capacity", None, "a particle count under jit")
    else:
        require(len(x) <= n, "slab sizing particles", len(x), f"at most the {n} particles")
        with jax.ensure_compile_time_eval():
            cell = np.asarray(base_cell(model.grid, jnp.asarray(x))[0][:, 0])
    if edges is None and balance and x is not None:
        edges = balanced_edges(model.grid.cells[0], nd, cell)
    grid = model.grid.over(AXIS, nd, edges)  # checks the slabs' widths
    if x is not None:
        slab = np.searchsorted(np.asarray(grid.slab_edges[1:-1]), cell, side="right")
        most = int(np.bincount(slab, None, nd).max())
        if grid.block:  # each slab's box: the grid's headroom over the blocks it touches
            grid = _slab_blocks(grid, x, slab)
        if capacity is None:
            capacity = min(n, int(np.ceil(headroom * most)) + n - len(x))
        require(
            capacity >= most,
            "slab capacity",
            capacity,
            f">= {most} particles, the most that one slab holds at the start",
        )
    # each device's particles, then padding: inactive copies of particle 0
    own = owner(grid, base_cell(grid, state.particles.x)[0][:, 0])
    take = jnp.stack([jnp.nonzero(own == r, size=capacity, fill_value=0)[0] for r in range(nd)])
    held = jnp.sum(own[None] == jnp.arange(nd)[:, None], axis=1)
    slot = jnp.arange(capacity)[None] < held[:, None]
    ids = jnp.where(slot, take, n).astype(jnp.int32).reshape(-1)
    particles, extra = jax.tree.map(lambda a: a[take.reshape(-1)], (state.particles, extra))
    arrays, static = eqx.partition(eqx.tree_at(lambda m: m.grid, model, grid), eqx.is_array)

    def body(arrays, p, extra, ids, occupied, time, count, held):
        m = eqx.combine(arrays, static)
        over = m.grid.total(jnp.sum(held > capacity, dtype=jnp.int32))
        p = eqx.error_if(
            p,
            over > 0,
            f"jaxmpm: more particles in one slab than its capacity "
            f"({capacity}) at the start; raise the capacity",
        )

        def one(carry, _):
            s, extra, ids, occupied = carry
            s, extra = advance(m, s, extra, occupied)
            p, (ids, extra), occupied = migrate(
                m.grid, s.particles, (ids, extra), occupied, off_grid
            )
            s = State(particles=p, time=s.time, step=s.step)
            seen = None if observe is None else observe(m, s, extra, occupied)
            return (s, extra, ids, occupied), seen

        s0 = State(particles=p, time=time, step=count)
        (s, extra, ids, occupied), seen = loop(one, (s0, extra, ids, occupied), steps)
        return s.particles, extra, ids, occupied, s.time, s.step, seen

    split, whole = PartitionSpec(AXIS), PartitionSpec()
    f = jax.shard_map(
        body,
        mesh=Mesh(np.array(devices), (AXIS,)),
        in_specs=(jax.tree.map(lambda _: whole, arrays),) + (split,) * 4 + (whole, whole, split),
        out_specs=(split,) * 4 + (whole,) * 3,
        check_vma=False,  # as in over_devices
    )
    p, extra, ids, occupied, time, count, seen = f(
        arrays, particles, extra, ids, slot.reshape(-1), state.time, state.step, held
    )
    order = jnp.argsort(jnp.where(occupied, ids, n))[:n]  # the particles, in their order
    p, extra = jax.tree.map(lambda a: a[order], (p, extra))
    return State(particles=p, time=time, step=count), extra, seen


def _slab_blocks(grid, x, slab):
    """``grid`` with a capacity for the blocks of one slab's box: the grid's ratio of
    capacity to the blocks that the particles at ``x`` touch, times the most that the
    particles of one slab (``slab``: each particle's) touch in its box (an estimate: the run
    checks it)."""
    e = grid.slab_edges
    whole = dataclasses.replace(grid, slabs=0, particle_axis=None, slab_edges=None)
    most = 1
    for r in range(grid.slabs):
        box = dataclasses.replace(
            whole,
            origin=(grid.origin[0] + (e[r] - 1) * grid.dx,) + grid.origin[1:],
            cells=(e[r + 1] - e[r] + 1,) + grid.cells[1:],
        )
        most = max(most, count_blocks(box, x[slab == r]))
    ratio = grid.capacity / count_blocks(whole, x)
    return dataclasses.replace(grid, capacity=min(grid.capacity, int(np.ceil(ratio * most)) + 1))


def migrate(grid, p, carried, occupied, off_grid: bool = False):
    """The particles that a step moved into a neighbour's slab, moved to it with what they
    carry (a pytree of per-particle arrays): packed into a buffer each way, sent by a
    collective permute, and put into the receiver's empty slots.  Stops the run where a
    slab has no room, where a particle crossed more than one slab, or (unless
    ``off_grid``, where a particle off the grid belongs to its nearest cell's slab) where
    one left the grid."""
    r, nd, cap = jax.lax.axis_index(AXIS), grid.slabs, occupied.shape[0]
    own = owner(grid, base_cell(grid, p.x)[0][:, 0])
    far = grid.total(jnp.sum(occupied & (jnp.abs(own - r) > 1), dtype=jnp.int32))
    lost = grid.total(jnp.sum(occupied & ~grid.contains(p.x), dtype=jnp.int32))
    left, right = occupied & (own < r), occupied & (own > r)
    record = (p, carried)

    def pack(mask):
        (i,) = jnp.nonzero(mask, size=cap, fill_value=0)
        return jax.tree.map(lambda a: a[i], record), jnp.arange(cap) < jnp.sum(mask)

    to_right, to_left = neighbours(nd)
    from_left = jax.lax.ppermute(pack(right), AXIS, to_right)
    from_right = jax.lax.ppermute(pack(left), AXIS, to_left)
    stay = occupied & ~left & ~right
    arriving = jnp.concatenate([from_left[1], from_right[1]])
    incoming = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), from_left[0], from_right[0])
    (free,) = jnp.nonzero(~stay, size=2 * cap, fill_value=cap)
    target = jnp.where(arriving, free[jnp.cumsum(arriving) - 1], cap)  # cap: dropped
    full = grid.total(
        (jnp.sum(arriving, dtype=jnp.int32) > jnp.sum(~stay, dtype=jnp.int32)).astype(jnp.int32)
    )
    p, carried = jax.tree.map(lambda a, b: a.at[target].set(b, mode="drop"), record, incoming)
    occupied = stay.at[target].set(True, mode="drop")
    occupied = eqx.error_if(
        occupied,
        full > 0,
        f"jaxmpm: more particles in one slab than its capacity ({cap}); raise the capacity",
    )
    occupied = eqx.error_if(
        occupied,
        far > 0,
        "jaxmpm: a particle crossed more than one slab in a step; use wider slabs",
    )
    if not off_grid:
        occupied = eqx.error_if(
            occupied, lost > 0, "jaxmpm: a particle left the grid; enlarge the grid or add walls"
        )
    return p, carried, occupied
