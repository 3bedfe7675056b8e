"""jit equals eager, vmap equals a loop, errors fire under jit and vmap, runs repeat."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmpm
import jaxmpm.scenarios as S


@pytest.fixture(scope="module")
def setup():
    return S.get("disks").build(cells=8, t_end=0.5)


def _run(model, state, n=15):
    return jaxmpm.repeated(lambda s: jaxmpm.step(model, s), n)(state)


@pytest.mark.validation
@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["musl", "usf"])
def test_jit_equals_eager(scheme):
    setup = S.get("disks").build(cells=8, scheme=scheme)
    model = setup.model
    # from the disks in contact (step 80: stresses of 0.2-0.5 E), so that every compared
    # field is physical; before contact the stress is round-off (1e-14 Pa) and its digits
    # depend on the summation order
    state = jax.jit(lambda s: _run(model, s, 80))(setup.state)
    eager = state
    with jax.disable_jit():
        for _ in range(5):
            eager = jaxmpm.step(model, eager)
    jitted = jax.jit(lambda s: _run(model, s, 5))(state)
    for a, b in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-15)


def test_vmap_over_materials_equals_loop():
    setup = S.get("bar").build(cells_per_length=8)  # loaded from the first step
    Es = jnp.asarray([0.5e6, 1.0e6, 2.0e6])

    def one(E):
        m = eqx.tree_at(lambda q: q.materials.youngs_modulus, setup.model, E[None])
        return _run(m, setup.state).particles

    batched = jax.jit(jax.vmap(one))(Es)
    for i, E in enumerate(Es):
        single = jax.jit(one)(E)
        for a, b in zip(jax.tree.leaves(single), jax.tree.leaves(batched)):
            np.testing.assert_allclose(np.asarray(b)[i], np.asarray(a), rtol=1e-12, atol=1e-15)
    # the batch members really differ
    assert not np.allclose(np.asarray(batched.stress[0]), np.asarray(batched.stress[2]))


def test_vmap_over_states_equals_loop(setup):
    scales = jnp.asarray([0.5, 1.0, 1.5])

    def one(k):
        s = eqx.tree_at(lambda q: q.particles.v, setup.state, setup.state.particles.v * k)
        return _run(setup.model, s).particles.x

    batched = jax.jit(jax.vmap(one))(scales)
    for i, k in enumerate(scales):
        np.testing.assert_allclose(np.asarray(batched[i]), np.asarray(jax.jit(one)(k)), rtol=1e-12)


def test_same_config_same_result():
    a = S.get("disks").build(cells=8)
    b = S.get("disks").build(cells=8)
    xa = jax.jit(lambda s: _run(a.model, s, 30))(a.state).particles.x
    xb = jax.jit(lambda s: _run(b.model, s, 30))(b.state).particles.x
    assert np.array_equal(np.asarray(xa), np.asarray(xb))


def test_float32_and_float64_dtypes_are_kept():
    for dtype in ("float32", "float64"):
        s = S.get("disks").build(cells=8, dtype=dtype)
        out = jax.jit(lambda st: _run(s.model, st, 3))(s.state)
        for leaf in jax.tree.leaves(out.particles):
            if jnp.issubdtype(leaf.dtype, jnp.floating):
                assert leaf.dtype == jnp.dtype(dtype)


def _blow_up(setup):
    # a velocity far above the CFL limit for this dt
    return eqx.tree_at(lambda q: q.particles.v, setup.state, setup.state.particles.v * 1e3)


def test_cfl_violation_stops_the_run_under_jit(setup):
    with pytest.raises(Exception, match="CFL condition violated"):
        jax.block_until_ready(jax.jit(lambda s: _run(setup.model, s, 3))(_blow_up(setup)))


def test_nan_stops_the_run_under_jit_and_vmap(setup):
    bad = eqx.tree_at(
        lambda q: q.particles.stress,
        setup.state,
        setup.state.particles.stress.at[0, 0].set(jnp.nan),
    )
    with pytest.raises(Exception, match="NaN or inf"):
        jax.block_until_ready(jax.jit(lambda s: _run(setup.model, s, 3))(bad))
    stacked = jax.tree.map(lambda a, b: jnp.stack([a, b]), setup.state, bad)
    with pytest.raises(Exception, match="NaN or inf"):
        jax.block_until_ready(jax.jit(jax.vmap(lambda s: _run(setup.model, s, 3)))(stacked))


def test_particle_leaving_the_grid_stops_the_run():
    s = S.get("bar").build(cells_per_length=4)
    x = s.state.particles.x.at[0, 1].set(s.model.grid.upper[1] - 1e-9)
    v = s.state.particles.v.at[0, 1].set(1.0)
    st = eqx.tree_at(lambda q: (q.particles.x, q.particles.v), s.state, (x, v))
    with pytest.raises(Exception, match="left the grid"):
        jax.block_until_ready(jax.jit(lambda q: _run(s.model, q, 2))(st))


def test_dt_above_cfl_limit_is_refused_before_compiling(setup):
    with pytest.raises(jaxmpm.ConfigError, match="CFL limit"):
        jaxmpm.mpm_model(setup.model.grid, setup.model.materials, setup.state.particles, dt=1.0)
