"""The well-balanced force assembly against a hydrostatic reference state
(:mod:`jaxmpm.mpm._reference`): the nodes' support volumes exactly, a column at rest
that the plain assembly lets sink, and both fused derivative rules equal to autodiff with
the reference's scatter in the step."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_fields_close, field_primals, fields_step

import jaxmpm
from jaxmpm import mpm as M
from jaxmpm.mpm._reference import filled, node_volumes


@pytest.mark.parametrize("axisymmetric", [False, True])
def test_node_volumes_integrate_the_grid(axisymmetric):
    """``int N_i dV`` summed over the nodes is the grid's volume (the shape functions are a
    partition of unity): ``3 x 4`` cells of 0.5 m, or the cylinder of radius 1.5 m and
    height 2 m, to round-off."""
    g = M.Grid((0.0, -1.0), 0.5, (3, 4), axisymmetric=axisymmetric)
    vol = node_volumes(g)
    want = np.pi * 1.5**2 * 2.0 if axisymmetric else 3.0
    assert vol.shape == (g.num_nodes,) and np.all(vol > 0)
    np.testing.assert_allclose(vol.sum(), want, rtol=1e-13)


def test_the_weight_ramps_between_free_surface_and_full():
    phi = jnp.asarray([0.5, 0.9, 0.95, 1.0, 1.2])
    np.testing.assert_allclose(np.asarray(filled(phi)), [0.0, 0.0, 0.5, 1.0, 1.0], atol=1e-7)


def test_references_interpolate_their_tables_and_vanish_above_the_surface():
    col = M.ColumnReference([-2.0, 0.0], [2e6, 0.0], [3000.0, 2000.0], axis=1)
    x = jnp.asarray([[0.0, -3.0], [5.0, -1.0], [1.0, 0.5]])
    np.testing.assert_allclose(np.asarray(col.pressure(x)), [2e6, 1e6, 0.0])
    np.testing.assert_allclose(np.asarray(col.density(x)), [3000.0, 2500.0, 0.0])
    rad = M.RadialReference([0.0, 0.0, 0.0], [1.0, 2.0], [5.0, 0.0], [4.0, 2.0])
    x = jnp.asarray([[0.0, 1.5, 0.0], [3.0, 0.0, 0.0]])
    np.testing.assert_allclose(np.asarray(rad.pressure(x)), [2.5, 0.0])
    with pytest.raises(jaxmpm.ConfigError, match="reference levels"):
        M.ColumnReference([0.0, -1.0], [0.0, 1.0], [1.0, 1.0])


@pytest.mark.validation
@pytest.mark.slow
def test_a_fluid_target_stays_at_rest_with_the_well_balanced_assembly():
    """The vertical impact's target alone, with no strength at all (a fluid, 2.4 GPa at its
    floor), for the crater's growth time at 10 cells per radius, the forces assembled
    against its lithostatic reference: no particle moves by more than 0.01 cell (measured
    1.2e-4, float32; the plain assembly 3.5e-4)."""
    from test_vertical_impact import target_alone

    assert target_alone(0.0, well_balanced=True) < 1e-2


@pytest.fixture(scope="module")
def balanced(impact):
    """The reduced grazing impact's model with a radial reference about the planet's
    centre (a smooth profile from the patch's floor to its surface, not the particles'
    own state, so that the reference's terms are large and the fullness ramp in use)."""
    model, state, on = impact
    g = model.body_force
    r = np.asarray(jnp.linalg.norm(state.particles.x - g.centre[None], axis=-1))
    top, bottom = float(r.max()), float(r.min()) - model.grid.dx
    radius = np.linspace(bottom, top, 64)
    gm = float(g.gm)
    rho = 3000.0 + 0.01 * (top - radius)
    p = gm / top**2 * rho * (top - radius)
    ref = M.RadialReference(np.asarray(g.centre), radius, p, rho, dtype=jnp.float64)
    return dataclasses.replace(model, reference=ref), state, on


@pytest.mark.validation
@pytest.mark.slow
def test_fused_rules_equal_autodiff_with_a_reference(balanced, monkeypatch):
    """The fused adjoint and the fused forward rule differentiate the reference's scatter
    and its fullness weights as JAX does (to 1e-10 of each field's largest entry, as for
    the plain step), over 2 steps; and the reference changes the step.  The reduced
    patch is too thin for any node to be deep in it, so the weights' ramp is moved to
    ``phi`` in (-0.5, 0.5): every node then takes part, with a weight that depends on
    ``phi``."""
    from jaxmpm.mpm import _reference

    monkeypatch.setattr(_reference, "FILLED", (-0.5, 0.5))
    model, state, on = balanced
    x0 = field_primals(state)
    rng = np.random.default_rng(3)
    w = tuple(jnp.asarray(rng.standard_normal(a.shape) / (float(jnp.std(a)) + 1.0)) for a in x0)

    def loss(m):
        f = fields_step(m, state, on, 2)
        return lambda leaves: sum(jnp.sum(a * b) for a, b in zip(w, f(leaves)))

    adjoint = dataclasses.replace(model, rule=M.FusedAdjoint())
    forward = dataclasses.replace(model, rule=M.FusedForward())
    assert_fields_close(jax.jit(jax.grad(loss(adjoint)))(x0), jax.jit(jax.grad(loss(model)))(x0))
    t = tuple(
        1e-3 * (float(jnp.std(a)) + 1.0) * jnp.asarray(rng.standard_normal(a.shape)) for a in x0
    )
    pa, ta = jax.jit(lambda t: jax.jvp(fields_step(model, state, on, 2), (x0,), (t,)))(t)
    pf, tf = jax.jit(lambda t: jax.jvp(fields_step(forward, state, on, 2), (x0,), (t,)))(t)
    assert_fields_close(pf, pa, 1e-12)
    assert_fields_close(tf, ta)
    plain = fields_step(dataclasses.replace(model, reference=None), state, on, 2)(x0)
    assert np.max(np.abs(np.asarray(plain[1]) - np.asarray(pa[1]))) > 1e-6
