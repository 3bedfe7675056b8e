"""The block-sparse grid (``Grid(..., block=B, capacity=C)``, :mod:`jaxmpm.mpm._blocks`)
against the dense box it stands for.

Both sum the same particle-node contributions in the same order at every node, so the
reduced grazing impact's primal step is the same to the last bit on the CPU (asserted with
``assert_array_equal``). Elsewhere the compiled arithmetic may differ in the last place
(the walls' masks are constants of the dense program and arrays of the sparse one, which
XLA fuses differently: 1.1e-16 m in 30 steps of the walled boxes), and the derivatives'
transposed transfers may sum in another order: those are asserted to 1e-12 relative to
each field's largest entry, in float64 (measured 0 .. 2.4e-16 for the gradients). Then the
capacity: refused before the run when the particles do not fit, and the run stops with
the reason when they outgrow it.
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import FIELDS, assert_fields_close, field_primals, fields_step, random_particles

import jaxmpm
import jaxmpm.mpm as M
from jaxmpm.errors import ConfigError
from jaxmpm.mpm._blocks import count_blocks


def _steps(model, state, n, active=None):
    return eqx.filter_jit(
        lambda m, s: jax.lax.fori_loop(0, n, lambda i, t: M.step(m, t, active), s)
    )(model, state)


def _assert_same_state(a, b, rtol=1e-12):
    assert_fields_close(
        tuple(np.asarray(getattr(a.particles, f), np.float64) for f in FIELDS),
        tuple(np.asarray(getattr(b.particles, f), np.float64) for f in FIELDS),
        rtol=rtol,
    )


def _walled(dim, kinds, block):
    """Random elastic particles in a box with walls of every kind and gravity."""
    grid = M.Grid((-1.0,) * dim, 0.125, (16,) * dim)
    p = random_particles(3, grid, 400 if dim == 2 else 600, speed=0.5, stress=50.0)
    # gather them in a corner region so that most blocks stay empty
    p = eqx.tree_at(lambda q: q.x, p, -0.78 + 0.6 * (p.x + 1.0) / 2.0)
    walls = M.BoxWalls(kinds, layers=2)
    gravity = M.UniformBodyForce(jnp.asarray([0.0] * (dim - 1) + [-9.8]))
    if block:
        grid = grid.sparse(p.x, block)
    model = M.mpm_model(
        grid,
        M.LinearElastic(1e4, 0.3, 1000.0),
        p,
        courant=0.3,
        body_force=gravity,
        boundaries=(walls,),
    )
    return model, M.init_state(p)


@pytest.mark.parametrize(
    "dim, kinds",
    [
        (2, (("sticky", "slip"), ("separate", "none"))),
        (3, (("slip", "sticky"), ("none", "separate"), ("separate", "slip"))),
    ],
)
def test_walls_and_gravity_step_for_step_as_on_the_dense_grid(dim, kinds):
    dense, s0 = _walled(dim, kinds, 0)
    sparse, _ = _walled(dim, kinds, 4)
    assert sparse.grid.num_nodes < dense.grid.num_nodes
    _assert_same_state(_steps(sparse, s0, 30), _steps(dense, s0, 30))
    md, pd = M.nodal_mass_momentum(dense, s0.particles)
    ms, ps = M.nodal_mass_momentum(sparse, s0.particles)
    np.testing.assert_array_equal(np.asarray(ms), np.asarray(md))  # one scatter: exact
    np.testing.assert_array_equal(np.asarray(ps), np.asarray(pd))


def test_axisymmetric_column_as_on_the_dense_grid():
    """Rings of an elastic column under gravity on a sticky floor: the axis condition, the
    hoop terms, gravity and the walls."""
    grid = M.Grid((0.0, 0.0), 0.125, (16, 16), axisymmetric=True)
    x = M.lattice((0.0, 0.0), (0.75, 0.75), 0.0625)
    vol = M.ring_volumes(x, 0.0625)
    p = M.particles(x, np.array([0.3, -0.5]), 1000.0 * vol, vol, axisymmetric=True)
    walls = M.BoxWalls((("none", "slip"), ("sticky", "none")))
    gravity = M.UniformBodyForce(jnp.asarray([0.0, -9.8]))
    models = [
        M.mpm_model(
            g,
            M.LinearElastic(1e4, 0.3, 1000.0),
            p,
            courant=0.3,
            body_force=gravity,
            boundaries=(walls,),
        )
        for g in (grid, grid.sparse(p.x, 4))
    ]
    s0 = M.init_state(p)
    _assert_same_state(_steps(models[1], s0, 40), _steps(models[0], s0, 40))


@pytest.mark.validation
@pytest.mark.slow
def test_impact_state_forward_and_derivatives_as_on_the_dense_grid(impact):
    """The reduced grazing impact after contact (the reflecting sphere, point-mass gravity,
    plastic yield, inactive particles), float64: three steps, then JAX's reverse mode, the
    fused adjoint, and forward mode (JAX's and the fused rule) of a random functional."""
    model, state, on = impact
    sparse = dataclasses.replace(model, grid=model.grid.sparse(state.particles.x, 4, 1.5))
    x0 = field_primals(state)
    a = jax.jit(fields_step(model, state, on, 3))(x0)
    b = jax.jit(fields_step(sparse, state, on, 3))(x0)
    for u, v in zip(a, b):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    rng = np.random.default_rng(1)
    w = tuple(jnp.asarray(rng.standard_normal(u.shape)) for u in x0)
    t = tuple(jnp.asarray(rng.standard_normal(u.shape)) for u in x0)

    def loss(m):
        f = fields_step(m, state, on, 3)
        return lambda leaves: sum(jnp.sum(c * d) for c, d in zip(w, f(leaves)))

    for rule in (M.Autodiff(), M.FusedAdjoint()):
        ga = jax.jit(jax.grad(loss(dataclasses.replace(model, rule=rule))))(x0)
        gb = jax.jit(jax.grad(loss(dataclasses.replace(sparse, rule=rule))))(x0)
        assert_fields_close(gb, ga, rtol=1e-12)
    for rule in (M.Autodiff(), M.FusedForward()):
        ja = jax.jit(lambda r=rule: jax.jvp(loss(dataclasses.replace(model, rule=r)), (x0,), (t,)))
        jb = jax.jit(lambda r=rule: jax.jvp(loss(dataclasses.replace(sparse, rule=r)), (x0,), (t,)))
        np.testing.assert_allclose(float(jb()[1]), float(ja()[1]), rtol=1e-12)


def test_the_grazing_budget_counts_the_blocks_in_use(impact):
    model, state, on = impact
    sparse = dataclasses.replace(model, grid=model.grid.sparse(state.particles.x, 4))
    phase = jnp.where(on, jaxmpm.impact.ON_GRID, jaxmpm.impact.FREE).astype(jnp.int32)
    rows = jaxmpm.impact.budget(jaxmpm.impact.Coupled(state, phase), sparse)
    x = np.asarray(state.particles.x)[np.asarray(on)]
    assert int(rows["grid_blocks"]) == count_blocks(sparse.grid, x) > 0
    assert "grid_blocks" not in jaxmpm.impact.budget(jaxmpm.impact.Coupled(state, phase), model)


def _drifting(capacity=None):
    """Particles in one block moving right at a speed that takes them into the next
    blocks within the run."""
    grid = M.Grid((0.0, 0.0), 1.0, (32, 8))
    x = M.lattice((0.5, 0.5), (3.0, 3.0), 0.5)  # nodes 0 .. 3: the first block alone
    p = M.particles(x, np.array([40.0, 0.0]), np.ones(len(x)), np.full(len(x), 0.25))
    grid = M.Grid(grid.origin, 1.0, grid.cells, block=4, capacity=capacity or 1)
    assert count_blocks(grid, np.asarray(p.x)) == 1
    return M.mpm_model(grid, M.LinearElastic(1e4, 0.3, 1.0), p, courant=0.3), M.init_state(p)


def test_a_run_that_outgrows_the_capacity_stops_with_the_reason():
    model, state = _drifting()
    with pytest.raises(Exception, match="more blocks of the block-sparse grid than its capacity"):
        jax.block_until_ready(_steps(model, state, 200))
    roomy, _ = _drifting(capacity=model.grid.capacity + 4)
    after = _steps(roomy, state, 200)
    assert float(jnp.min(after.particles.x[:, 0])) > 4.0  # they did cross into new blocks


def test_bad_block_grids_are_refused_before_anything_compiles():
    with pytest.raises(ConfigError, match="grid block = 3"):
        M.Grid((0.0, 0.0), 1.0, (8, 8), block=3, capacity=4)
    with pytest.raises(ConfigError, match="grid capacity = 0"):
        M.Grid((0.0, 0.0), 1.0, (8, 8), block=4, capacity=0)
    model, _ = _drifting()
    grid = M.Grid((0.0, 0.0), 1.0, (32, 8), block=4, capacity=1)
    x = M.lattice((0.5, 0.5), (7.0, 3.0), 0.5)  # nodes 0 .. 7: two blocks
    p = M.particles(x, np.zeros(2), np.ones(len(x)), np.full(len(x), 0.25))
    with pytest.raises(ConfigError, match=r"grid capacity = 1 is invalid: must be >= 2 blocks"):
        M.mpm_model(grid, M.LinearElastic(1e4, 0.3, 1.0), p, courant=0.3)
    column = M.ColumnReference(
        jnp.asarray([0.0, 1.0]), jnp.asarray([1.0, 0.0]), jnp.asarray([1.0, 1.0])
    )
    with pytest.raises(ConfigError, match="reference"):
        dataclasses.replace(model, reference=column)


def test_particles_sorted_by_block_run_as_unsorted_and_come_back_in_order():
    """``block_order`` sorts particles by their base cell's block, then by the cell in it
    (a stable permutation); the grazing phase with ``discretisation.sort`` steps the
    reduced impact (150 s, with free flight and landing) on the particles so sorted (it
    moves 630 of the 633) and hands them back in their order: the unsorted run's positions
    and budgets to round-off (asserted 1e-12 relative; measured 2.3e-9 m on positions of
    about 1e6 m, budgets 0 .. 3.1e-15), every particle's phase the same."""
    from helpers import CFG

    from jaxmpm.impact import initial, model_for
    from jaxmpm.simulate import mpm_phase

    cfg = CFG.replace(mpm_duration=150.0)
    sort = dataclasses.replace(cfg.discretisation, sort=True)
    start = initial(cfg.nominal(), cfg)
    grid = model_for(cfg).grid
    x = start.coupled.state.particles.x
    order = np.asarray(M.block_order(grid, x))
    np.testing.assert_array_equal(np.sort(order), np.arange(len(x)))
    xi = (np.asarray(x) - np.asarray(grid.origin)) / grid.dx
    cell = np.clip(np.floor(xi).astype(int), 0, np.asarray(grid.cells) - 1)[order]
    blocks = -(-np.asarray(grid.cells) // 4)
    key = np.ravel_multi_index(tuple((cell // 4).T), blocks) * 64
    key += np.ravel_multi_index(tuple((cell % 4).T), (4, 4, 4))
    assert np.all(np.diff(key) >= 0) and np.sum(order != np.arange(len(x))) > len(x) // 2
    a, ha = jax.jit(lambda c: mpm_phase(cfg, c))(start.coupled)
    b, hb = jax.jit(lambda c: mpm_phase(dataclasses.replace(cfg, discretisation=sort), c))(
        start.coupled
    )
    np.testing.assert_array_equal(np.asarray(a.phase), np.asarray(b.phase))
    assert np.sum(np.asarray(a.phase) != jaxmpm.impact.ON_GRID) > 5  # some left the grid
    scale = float(jnp.max(jnp.abs(a.state.particles.x)))
    assert float(jnp.max(jnp.abs(a.state.particles.x - b.state.particles.x))) < 1e-12 * scale
    for k in ha:
        ref = np.asarray(ha[k])
        np.testing.assert_allclose(
            hb[k], ref, rtol=0, atol=1e-12 * max(np.max(np.abs(ref)), 1e-300)
        )
