"""Derivatives through the MPM step against central finite differences, in float64.

The loss is shape-sensitive (the spread of one disk about its centroid), not the centre
of mass, whose derivative with respect to the stiffness vanishes (internal forces cancel).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmpm
import jaxmpm.scenarios as S

STEPS = 40  # through contact: the disks touch from the start below


@pytest.fixture(scope="module")
def setup():
    # disks placed touching, so that 40 steps of contact load the stiffness
    return S.get("disks").build(
        cells=12, velocity=0.3, youngs_modulus=1000.0, radius=0.2, courant=0.3
    )


def _loss_fn(setup, checkpoints=None):
    model0, state0 = setup.model, setup.state
    lower = jnp.asarray(setup.body_id == 0)

    def loss(params):
        E, vscale = params
        model = eqx.tree_at(lambda m: m.materials.youngs_modulus, model0, E[None])
        # move the disks together so they collide within STEPS
        x = state0.particles.x + jnp.where(lower[:, None], 0.14, -0.14)
        v = state0.particles.v * vscale
        state = eqx.tree_at(lambda s: (s.particles.x, s.particles.v), state0, (x, v))
        fin = jaxmpm.repeated(lambda s: jaxmpm.step(model, s), STEPS, checkpoints)(state)
        xa = jnp.where(lower[:, None], fin.particles.x, 0.0)
        n = float(np.sum(setup.body_id == 0))
        c = jnp.sum(xa, 0) / n
        spread = jnp.sum(jnp.where(lower[:, None], (fin.particles.x - c[None]) ** 2, 0.0)) / n
        return spread + jnp.sum(fin.particles.stress[:, 0] ** 2) * 1e-8

    return loss


def _fd(loss, p, eps):
    g = []
    for i in range(p.shape[0]):
        e = jnp.zeros_like(p).at[i].set(eps[i])
        g.append((loss(p + e) - loss(p - e)) / (2 * eps[i]))
    return np.asarray(g)


P0 = jnp.asarray([1000.0, 1.0], jnp.float64)
EPS = np.array([1e-3, 1e-6])  # relative steps ~1e-6: truncation ~1e-12, round-off ~1e-10


@pytest.mark.validation
@pytest.mark.parametrize(
    "checkpoints",
    [
        None,
        pytest.param(5, marks=pytest.mark.slow),
        pytest.param("all", marks=pytest.mark.slow),
        "sqrt",
    ],
)
def test_grad_matches_central_differences(setup, checkpoints):
    loss = _loss_fn(setup, checkpoints)
    g = np.asarray(jax.jit(jax.grad(loss))(P0))
    fd = _fd(jax.jit(_loss_fn(setup)), P0, EPS)
    assert np.all(np.abs(g) > 0), g  # a loss whose gradient vanishes would test nothing
    np.testing.assert_allclose(g, fd, rtol=1e-5)


def test_jvp_matches_central_differences(setup):
    loss = jax.jit(_loss_fn(setup))
    for i in range(2):
        t = jnp.zeros(2, jnp.float64).at[i].set(1.0)
        _, jv = jax.jit(lambda p, t: jax.jvp(_loss_fn(setup), (p,), (t,)))(P0, t)
        e = jnp.zeros(2).at[i].set(EPS[i])
        fd = (loss(P0 + e) - loss(P0 - e)) / (2 * EPS[i])
        np.testing.assert_allclose(float(jv), float(fd), rtol=1e-5)


@pytest.mark.slow
def test_forward_and_reverse_agree(setup):
    rev = jax.jit(jax.grad(_loss_fn(setup, 5)))(P0)
    fwd = jax.jit(jax.jacfwd(_loss_fn(setup)))(P0)
    np.testing.assert_allclose(np.asarray(rev), np.asarray(fwd), rtol=1e-9)
