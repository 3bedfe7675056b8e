"""The fused forward-mode rule of the MPM step (``MPM(rule=jaxmpm.mpm.FusedForward())``,
jaxmpm.mpm.rules) gives the same derivative as JAX's own forward mode through the same step.

The state is the reduced grazing impact a few steps after contact (impactor in the patch,
plastic yield, the reflecting sphere, point-mass gravity, inactive particles), in
float64, with random tangents on every differentiable field.  Both rules linearise the
same arithmetic, so they agree to round-off: asserted to 1e-10 relative to each field's
largest tangent (measured 1e-16 .. 2e-15 for one step; dropping the shape functions'
second-derivative term, for instance, gives 1e-4 .. 0.8).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import CFG, FIELDS, active_only, assert_fields_close, field_primals, fields_step

import jaxmpm
from jaxmpm import mpm as M
from jaxmpm.loops import repeated


@pytest.fixture(scope="module")
def case(impact):
    model, state, on = impact
    p = state.particles
    fused = dataclasses.replace(model, rule=jaxmpm.mpm.FusedForward())
    rng = np.random.default_rng(0)
    scale = {f: float(jnp.std(getattr(p, f))) + 1.0 for f in FIELDS}
    tangents = [
        tuple(
            jnp.asarray(1e-3 * scale[f] * rng.standard_normal(getattr(p, f).shape)) for f in FIELDS
        )
        for _ in range(3)
    ]
    return model, fused, state, on, tangents


@pytest.mark.slow
@pytest.mark.parametrize("steps", [1, 5])
def test_fused_jvp_equals_autodiff(case, steps):
    model, fused, state, on, tangents = case
    x0 = field_primals(state)
    fa, ff = fields_step(model, state, on, steps), fields_step(fused, state, on, steps)
    pa, ta = jax.jit(lambda t: jax.jvp(fa, (x0,), (t,)))(tangents[0])
    pf, tf = jax.jit(lambda t: jax.jvp(ff, (x0,), (t,)))(tangents[0])
    assert_fields_close(pf, pa, 1e-12)  # the primal
    assert_fields_close(tf, ta)


@pytest.mark.slow
def test_fused_jvp_without_active_mask(case):
    model, fused, state, on, tangents = case
    idx, sub = active_only(state, on)
    t = tuple(a[idx] for a in tangents[1])
    x0 = field_primals(sub)
    _, ta = jax.jvp(fields_step(model, sub, None), (x0,), (t,))
    _, tf = jax.jvp(fields_step(fused, sub, None), (x0,), (t,))
    assert_fields_close(tf, ta)


@pytest.mark.slow
def test_vmapped_fused_jvp_equals_a_loop(case):
    """jacfwd's vmap over tangents goes through the custom_vmap rule (tangent axis last)."""
    model, fused, state, on, tangents = case
    x0 = field_primals(state)
    stacked = tuple(jnp.stack(ts) for ts in zip(*tangents))
    f = fields_step(fused, state, on, 3)
    p, tb = jax.jit(jax.vmap(lambda t: jax.jvp(f, (x0,), (t,)), out_axes=(None, 0)))(stacked)
    for i, t in enumerate(tangents):
        _, ta = jax.jvp(fields_step(model, state, on, 3), (x0,), (t,))
        assert_fields_close(tuple(a[i] for a in tb), ta)


@pytest.mark.slow
def test_fused_jvp_batched_over_states(case):
    """An ensemble of derivatives (primal batched too) takes the rule's fallback."""
    model, fused, state, on, tangents = case
    x0 = field_primals(state)
    shifts = jnp.asarray([0.0, 1.0, -2.0])

    def one(model, shift, t):
        xs = (x0[0], x0[1] * (1 + 1e-3 * shift)) + x0[2:]
        return jax.jvp(fields_step(model, state, on, 2), (xs,), (t,))[1]

    t = tangents[2]
    batched = jax.jit(jax.vmap(lambda s: one(fused, s, t)))(shifts)
    for i, sh in enumerate(shifts):
        assert_fields_close(tuple(a[i] for a in batched), one(model, sh, t))


@pytest.mark.slow
def test_fused_primal_is_the_step(case):
    model, fused, state, on, _ = case
    a = jax.jit(lambda s: M.step(model, s, active=on))(state)
    b = jax.jit(lambda s: M.step(fused, s, active=on))(state)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_fused_rule_is_musl_only():
    model = jaxmpm.impact.model_for(CFG)
    with pytest.raises(ValueError, match="FusedForward"):
        dataclasses.replace(model, rule=jaxmpm.mpm.FusedForward(), scheme="usf")
    # refused by MPM's own check, or first by the annotation check the test run turns on
    with pytest.raises((ValueError, TypeError), match="rule"):
        dataclasses.replace(model, rule="reverse")


@pytest.mark.validation
@pytest.mark.slow
def test_fused_rule_hands_model_parameter_tangents_to_autodiff(case):
    """Tangents of material constants (what simulate's properties= differentiates) go to
    JAX's own rule: the same derivative as the autodiff step, alone and mixed with state
    tangents, under jvp and jacfwd; not a silently dropped tangent."""
    import equinox as eqx

    model, fused, state, on, _ = case
    E = model.materials.elastic.youngs_modulus

    def f(m0):
        def g(E, v):
            m = eqx.tree_at(lambda q: q.materials.elastic.youngs_modulus, m0, E)
            s = eqx.tree_at(lambda q: q.particles.v, state, v)
            # two steps: E enters the stress at once and the positions a step later
            s = repeated(lambda s: M.step(m, s, active=on), 2)(s)
            return jnp.concatenate([s.particles.x.ravel(), s.particles.stress.ravel() / 1e9])

        return g

    v = state.particles.v
    tangents = (E * 1e-2, jnp.zeros_like(v)), (E * 1e-2, v * 1e-3)
    for t in tangents:
        want = jax.jvp(f(model), (E, v), t)[1]
        got = jax.jit(lambda E, v, t: jax.jvp(f(fused), (E, v), t)[1])(E, v, t)
        assert float(jnp.max(jnp.abs(want))) > 0
        np.testing.assert_allclose(
            got, want, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(want)))
        )
    jf = jax.jit(jax.jacfwd(lambda E: f(fused)(E, v)))(E)
    np.testing.assert_allclose(
        jf,
        jax.jacfwd(lambda E: f(model)(E, v))(E),
        rtol=1e-12,
        atol=1e-12 * float(jnp.max(jnp.abs(jf))),
    )
