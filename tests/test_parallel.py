"""One MPM simulation over several devices (``jaxmpm.mpm.over_devices``): the particles
split over 2, 4 and 8 forced CPU devices (``--xla_force_host_platform_device_count=8`` in
``XLA_FLAGS``, in a subprocess: the flag must be set before JAX starts) against the
one-device run.

Only the order of the additions changes (each transfer is summed over the devices), so the
forward run agrees to round-off: asserted to 1e-12 m after 30 steps of a 3D elastic box
with walls of every kind and gravity, in float64 (measured 2.2e-16 .. 4.4e-16 m), on the
dense grid over 2, 4 and 8 devices and on the block-sparse one over 8. The derivatives
over 4 devices (JAX's reverse mode, the fused adjoint and the fused forward rule), with
respect to the particles' velocities and to every parameter of the model (E, nu, rho,
gravity), against JAX's own on one device: to 1e-10 relative (measured 8e-16). The check
can fail: with the fused adjoint's division of the nodes' share of the parameters'
cotangents by the device count taken out, its gravity cotangent comes out 4 times too
large (asserted).
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import jaxmpm.mpm as M
from jaxmpm.errors import ConfigError

CHILD = r"""
import dataclasses, json, sys
import jax, jax.numpy as jnp, numpy as np, equinox as eqx
jax.config.update("jax_enable_x64", True)
sys.path.insert(0, {tests!r})
from helpers import random_particles
import jaxmpm.mpm as M
from jaxmpm.mpm.rules import _adjoint

def build(block, rule=M.Autodiff()):
    grid = M.Grid((-1.0,) * 3, 0.125, (16,) * 3)
    p = random_particles(3, grid, 640, speed=0.5, stress=50.0)
    p = eqx.tree_at(lambda q: q.x, p, -0.78 + 0.6 * (p.x + 1.0) / 2.0)
    walls = M.BoxWalls((("slip", "sticky"), ("none", "separate"), ("separate", "slip")), 2)
    gravity = M.UniformBodyForce(jnp.asarray([0.0, 0.0, -9.8]))
    if block:
        grid = grid.sparse(p.x, block)
    model = M.mpm_model(grid, M.LinearElastic(1e4, 0.3, 1000.0), p, courant=0.3,
                        body_force=gravity, boundaries=(walls,), rule=rule)
    return model, M.init_state(p)

def run(model, state):
    return jax.lax.fori_loop(0, 30, lambda i, s: M.step(model, s), state)

def on(ndev):
    return lambda m, s: M.over_devices(run, m, s, jax.devices()[:ndev])

out = {{"devices": jax.device_count(), "x": {{}}, "grad": {{}}, "jvp": {{}}}}
for block, counts in ((0, (2, 4, 8)), (4, (8,))):
    model, state = build(block)
    ref = jax.jit(run)(model, state).particles.x
    for ndev in counts:
        x = jax.jit(on(ndev))(model, state).particles.x
        out["x"][f"{{block}}/{{ndev}}"] = float(jnp.max(jnp.abs(x - ref)))

def loss(f, arrays, static, state, v):
    s = eqx.tree_at(lambda q: q.particles.v, state, v)
    return jnp.sum(f(eqx.combine(arrays, static), s).particles.x ** 2)

def rel(a, b):
    return max(float(jnp.max(jnp.abs(x - y)) / jnp.max(jnp.abs(y)))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

def grad(rule, f):
    model, state = build(4, rule)
    ar, st = eqx.partition(model, eqx.is_inexact_array)
    g = jax.grad(lambda a, v: loss(f, a, st, state, v), argnums=(0, 1))
    return jax.jit(g)(ar, state.particles.v)

def jvp(rule, f):
    model, state = build(4, rule)
    ar, st = eqx.partition(model, eqx.is_inexact_array)
    t = (jax.tree.map(jnp.ones_like, ar), jnp.ones_like(state.particles.v))
    go = lambda: jax.jvp(lambda a, v: loss(f, a, st, state, v), (ar, state.particles.v), t)
    return float(jax.jit(go)()[1])

# each rule over 4 devices against JAX's own derivative on one (the same derivative)
ref = grad(M.Autodiff(), run)
for rule in (M.Autodiff(), M.FusedAdjoint()):
    out["grad"][type(rule).__name__] = rel(grad(rule, on(4)), ref)
_adjoint._shared = lambda grid, ct: ct  # the check can fail: without the division
bad = grad(M.FusedAdjoint(), on(4))[0].body_force.value[2]
out["undivided_gravity_ratio"] = float(bad / ref[0].body_force.value[2])
one = jvp(M.Autodiff(), run)
out["jvp"]["FusedForward"] = abs(jvp(M.FusedForward(), on(4)) - one) / abs(one)
print(json.dumps(out))
"""


@pytest.mark.slow
def test_one_run_over_2_4_and_8_devices_equals_the_one_device_run():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=8")
    code = CHILD.format(tests=os.path.dirname(__file__))
    p = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600
    )
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert r["devices"] == 8
    assert len(r["x"]) == 4 and max(r["x"].values()) < 1e-12, r["x"]
    assert max(r["grad"].values()) < 1e-10, r["grad"]
    assert max(r["jvp"].values()) < 1e-10, r["jvp"]
    np.testing.assert_allclose(r["undivided_gravity_ratio"], 4.0, rtol=1e-6)


def test_a_particle_count_that_the_devices_do_not_divide_is_refused():
    import jax

    grid = M.Grid((0.0, 0.0), 1.0, (8, 8))
    x = M.lattice((0.5, 0.5), (3.0, 2.5), 0.5)  # 5 x 4 particles
    p = M.particles(x, np.zeros(2), np.ones(len(x)), np.full(len(x), 0.25))
    model = M.mpm_model(grid, M.LinearElastic(1e4, 0.3, 1.0), p, courant=0.3)
    devices = [jax.devices()[0]] * 3
    with pytest.raises(ConfigError, match="particle count = 20 is invalid: must be a multiple"):
        M.over_devices(lambda m, s: s, model, M.init_state(p), devices)
