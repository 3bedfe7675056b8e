"""The hand-written adjoint of the MPM step (``MPM(rule=jaxmpm.mpm.FusedAdjoint())``,
jaxmpm.mpm.rules) gives the same gradient as JAX's own reverse mode through the same step.

The state is the reduced grazing impact a few steps after contact (impactor in the patch,
plastic yield, the reflecting sphere, point-mass gravity, inactive particles), in
float64, with a random linear functional of every differentiable field as the loss.  Both
rules differentiate the same arithmetic, so they agree to round-off: asserted to 1e-10
relative to each field's largest cotangent (measured 6e-17 .. 2e-15 over 1 and 5 steps;
dropping the shape functions' second-derivative term, for instance, gives a relative
error of 1.1 in the position gradient: ``test_the_check_can_fail``).
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import FIELDS, active_only, assert_fields_close, field_primals, fields_step

import jaxmpm
from jaxmpm import mpm as M
from jaxmpm.mpm._shape import hessian_pairs

pytestmark = pytest.mark.slow  # every test here runs on the impact state (conftest.impact)


@pytest.fixture(scope="module")
def case(impact):
    model, state, on = impact
    p = state.particles
    fused = dataclasses.replace(model, rule=jaxmpm.mpm.FusedAdjoint())
    rng = np.random.default_rng(1)
    weights = tuple(
        jnp.asarray(
            rng.standard_normal(getattr(p, f).shape) / (float(jnp.std(getattr(p, f))) + 1.0)
        )
        for f in FIELDS
    )
    return model, fused, state, on, weights


def _loss(model, state, active, weights, n):
    f = fields_step(model, state, active, n)
    return lambda leaves: sum(jnp.sum(w * a) for w, a in zip(weights, f(leaves)))


@pytest.mark.validation
@pytest.mark.parametrize("steps", [1, 5])
def test_fused_vjp_equals_autodiff(case, steps):
    model, fused, state, on, w = case
    x0 = field_primals(state)
    va, ga = jax.jit(jax.value_and_grad(_loss(model, state, on, w, steps)))(x0)
    vf, gf = jax.jit(jax.value_and_grad(_loss(fused, state, on, w, steps)))(x0)
    np.testing.assert_allclose(float(vf), float(va), rtol=1e-12)
    assert_fields_close(gf, ga)


def test_fused_vjp_without_active_mask(case):
    model, fused, state, on, w = case
    idx, sub = active_only(state, on)
    ws = tuple(a[idx] for a in w)
    x0 = field_primals(sub)
    assert_fields_close(
        jax.jit(jax.grad(_loss(fused, sub, None, ws, 1)))(x0),
        jax.jit(jax.grad(_loss(model, sub, None, ws, 1)))(x0),
    )


@pytest.mark.validation
def test_fused_vjp_gives_model_parameter_gradients(case):
    """Reverse mode is what many-parameter fits use: material constants, the strength
    table, gravity and the sphere get their cotangents from the same rule."""
    model, fused, state, on, w = case
    x0 = field_primals(state)
    arrays, static = eqx.partition(model, eqx.is_inexact_array)

    def loss(ar, rule):
        m = dataclasses.replace(eqx.combine(ar, static), rule=rule)
        return _loss(m, state, on, w, 2)(x0)

    ga = jax.jit(jax.grad(lambda a: loss(a, jaxmpm.mpm.Autodiff())))(arrays)
    gf = jax.jit(jax.grad(lambda a: loss(a, jaxmpm.mpm.FusedAdjoint())))(arrays)
    leaves = jax.tree_util.tree_leaves_with_path(ga)
    assert len(leaves) >= 8
    for (path, a), b in zip(leaves, jax.tree.leaves(gf)):
        a, b = np.asarray(a), np.asarray(b)
        scale = np.max(np.abs(a))
        if scale == 0.0:  # e.g. the sphere's radius with no particle at the sphere
            assert np.max(np.abs(b)) == 0.0, jax.tree_util.keystr(path)
            continue
        err = np.max(np.abs(a - b)) / scale
        assert err < 1e-10, f"{jax.tree_util.keystr(path)}: relative error {err:.2e}"


def test_vmapped_fused_vjp_equals_a_loop(case):
    """An ensemble of gradients: the custom_vjp batches."""
    model, fused, state, on, w = case
    x0 = field_primals(state)
    shifts = jnp.asarray([1.0, -2.0])

    def one(m, shift):
        return jax.grad(
            lambda xs: _loss(m, state, on, w, 1)(
                (xs[0], xs[1] * (1 + 1e-3 * shift)) + tuple(xs[2:])
            )
        )(x0)

    batched = jax.jit(jax.vmap(lambda s: one(fused, s)))(shifts)
    loop = jax.jit(lambda sh: one(model, sh))
    for i, sh in enumerate(shifts):
        assert_fields_close(tuple(a[i] for a in batched), loop(sh))


def test_fused_vjp_primal_is_the_step(case):
    model, fused, state, on, _ = case
    a = jax.jit(lambda s: M.step(model, s, active=on))(state)
    b = jax.jit(lambda s: M.step(fused, s, active=on))(state)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_the_check_can_fail(case, monkeypatch):
    """Without the shape functions' second derivatives the gradient is wrong, and the
    comparison above sees it."""
    import jaxmpm.mpm.rules._adjoint as A

    model, fused, state, on, w = case
    x0 = field_primals(state)
    monkeypatch.setattr(
        A,
        "stencil_hessian_pairs",
        lambda g, x: jnp.zeros(x.shape[:1] + (2**g.dim, len(hessian_pairs(g.dim))), x.dtype),
    )
    ga = jax.jit(jax.grad(_loss(model, state, on, w, 1)))(x0)
    gf = jax.jit(jax.grad(_loss(fused, state, on, w, 1)))(x0)
    with pytest.raises(AssertionError, match="relative error"):
        assert_fields_close(gf, ga)


def test_fused_vjp_is_musl_and_reverse_only(case):
    model, fused, state, on, _ = case
    with pytest.raises(ValueError, match="FusedAdjoint"):
        dataclasses.replace(model, rule=jaxmpm.mpm.FusedAdjoint(), scheme="usf")
    # refused by MPM's own check, or first by the annotation check the test run turns on
    with pytest.raises((ValueError, TypeError), match="rule"):
        dataclasses.replace(model, rule="fused")
    x0 = field_primals(state)
    with pytest.raises(TypeError, match="custom_vjp"):
        jax.jvp(fields_step(fused, state, on), (x0,), (x0,))
