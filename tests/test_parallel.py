"""One MPM simulation over several devices: the particles split over 2, 4 and 8 forced CPU
devices (``jaxmpm.mpm.over_devices``), and the grid cut into 2, 4 and 8 slabs along x with
each device its slab's particles (``jaxmpm.mpm.over_slabs``), against the one-device run
(``--xla_force_host_platform_device_count=8`` in ``XLA_FLAGS``, in a subprocess: the flag
must be set before JAX starts).

Only the order of the additions changes (each transfer is summed over the devices, or over
the nodes that neighbouring slabs share), so the forward run agrees to round-off: asserted
to 1e-12 m after 30 steps of a 3D elastic box with walls of every kind and gravity, in
float64 (measured 0 .. 4.4e-16 m), on the dense grid over 2, 4 and 8 devices and on the
block-sparse one over 8, and over 2 dense slabs and 8 block-sparse ones; over 8 slabs of
2 cells, 52 of the 640 particles change slab, so they migrate. The derivatives over 4
devices or slabs (JAX's reverse mode; the fused adjoint, on block-sparse slabs; the fused
forward rule over 4 devices and 8 slabs), with respect to the particles' velocities and
to every parameter of the model (E, nu, rho, gravity), against JAX's own on one device: to
1e-10 relative (measured 0 .. 1.0e-15). The checks can fail: with the fused
adjoint's division of the nodes' share of the parameters' cotangents by the device count
taken out, its gravity cotangent comes out 4 times too large, and with the nodes that two
slabs share counted on both, twice (asserted).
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

def rel(a, b):  # the largest relative difference over the leaves (0 where both are 0)
    return max(float(jnp.max(jnp.abs(x - y)) / jnp.maximum(jnp.max(jnp.abs(y)), 1e-300))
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
nodal = _adjoint._nodal
# the check can fail: without the division
_adjoint._nodal = lambda grid, layout, pull, ct: pull(ct)
bad = grad(M.FusedAdjoint(), on(4))[0].body_force.value[2]
out["undivided_gravity_ratio"] = float(bad / ref[0].body_force.value[2])
_adjoint._nodal = nodal
one = jvp(M.Autodiff(), run)
out["jvp"]["FusedForward"] = abs(jvp(M.FusedForward(), on(4)) - one) / abs(one)

# the domain decomposition: slabs along x balanced by particle count (over 4: widths of
# 3, 2, 2 and 9 cells; over 8, every slab 2 cells), particles migrating
def slabs(ndev):
    return lambda m, s: M.over_slabs(m, s, 30, jax.devices()[:ndev])

def parts(rule, block=0):
    model, state = build(block, rule)
    return eqx.partition(model, eqx.is_inexact_array) + (state,)

model, state = build(0)
x = jax.jit(run)(model, state).particles.x
base = lambda x: np.floor((np.asarray(x[:, 0]) + 1.0) / 0.125) // 2
out["crossed"] = int(np.sum(base(x) != base(state.particles.x)))
out["slab_x"] = {{}}
for block, ndev in ((0, 2), (4, 8)):
    model, state = build(block)
    y = jax.jit(lambda m: slabs(ndev)(m, state))(model).particles.x
    out["slab_x"][f"{{block}}/{{ndev}}"] = float(jnp.max(jnp.abs(y - x)))
for rule, block in ((M.Autodiff(), 0), (M.FusedAdjoint(), 4)):
    ar, st, state = parts(rule, block)
    g = jax.grad(lambda a, v: loss(slabs(4), a, st, state, v), argnums=(0, 1))
    d = jax.jit(g)(ar, state.particles.v)
    out["grad"][f"slabs/{{block}}/" + type(rule).__name__] = rel(d, ref)
ar, st, state = parts(M.FusedForward())
t = (jax.tree.map(jnp.ones_like, ar), jnp.ones_like(state.particles.v))
go = lambda: jax.jvp(lambda a, v: loss(slabs(8), a, st, state, v), (ar, state.particles.v), t)
out["jvp"]["slabs/FusedForward"] = abs(float(jax.jit(go)()[1]) - one) / abs(one)
# the check can fail: the shared nodes counted on both devices
_adjoint.owned = lambda grid, dtype, layout: jnp.ones(grid.num_nodes, dtype)
ar, st, state = parts(M.FusedAdjoint())
g = jax.grad(lambda a: loss(slabs(8), a, st, state, state.particles.v))
bad = jax.jit(g)(ar).body_force.value[2]
out["slab_doubled_gravity_ratio"] = float(bad / ref[0].body_force.value[2])

# a slab that fills up stops the run with the reason: a block, half in each of two slabs
# that hold 16 particles each, moving across x
grid = M.Grid((0.0, 0.0), 1.0, (8, 4))
p = M.particles(M.lattice((2.25, 1.25), (5.9, 2.9), 0.5), jnp.asarray([20.0, 0.0]), 1.0, 0.25)
model = M.mpm_model(grid, M.LinearElastic(1e4, 0.3, 1.0), p, courant=0.5)
try:
    end = M.over_slabs(model, M.init_state(p), 10, jax.devices()[:2], capacity=16)
    jax.block_until_ready(end)
    out["overflow"] = "ran"
except Exception as e:
    out["overflow"] = str(e)
print(json.dumps(out))
"""


@pytest.mark.validation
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
    assert r["crossed"] > 20  # particles do migrate between the 8 devices' slabs
    assert max(r["slab_x"].values()) < 1e-12, r["slab_x"]
    # every node counted once: with 2-cell slabs every node lies in two devices' boxes, so
    # counted on both, the gravity cotangent comes out twice too large
    np.testing.assert_allclose(r["slab_doubled_gravity_ratio"], 2.0, rtol=1e-6)
    assert "more particles in one slab than its capacity (16)" in r["overflow"], r["overflow"]


CHILD_2D = r"""
import json
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
import jaxmpm.mpm as M

def case(axisymmetric, scheme):
    grid = M.Grid((0.0, 0.0), 0.25, (16, 8), axisymmetric=axisymmetric)
    x = M.lattice((0.1, 0.6), (3.0, 1.6), 0.125)
    vol = M.ring_volumes(x, 0.125) if axisymmetric else np.full(len(x), 0.125**2)
    v = np.random.default_rng(0).normal(0.0, 0.3, x.shape)
    p = M.particles(x, v, 1000.0 * vol, vol, axisymmetric=axisymmetric)
    walls = M.BoxWalls((("slip", "slip"), ("sticky", "none")), 1)
    gravity = M.UniformBodyForce(jnp.asarray([0.0, -9.8]))
    model = M.mpm_model(grid, M.LinearElastic(1e4, 0.3, 1000.0), p, courant=0.4,
                        scheme=scheme, boundaries=(walls,), body_force=gravity)
    s = M.init_state(p)
    ref = jax.jit(lambda m, s: jax.lax.fori_loop(0, 40, lambda i, s: M.step(m, s), s))(model, s)
    out = M.over_slabs(model, s, 40, jax.devices()[:4])
    return [float(jnp.max(jnp.abs(out.particles.x - ref.particles.x))),
            float(jnp.max(jnp.abs(ref.particles.x - s.particles.x)))]

print(json.dumps({f"{a}/{s}": case(a, s) for a, s in ((False, "usf"), (True, "musl"))}))
"""


@pytest.mark.slow
def test_slabs_in_plane_strain_with_usf_and_in_axisymmetry():
    """Over 4 balanced slabs along the first axis (r in axisymmetry, the axis condition on
    slab 0), 40 steps of a 2D elastic body that moves about 1.4 m on 0.25 m cells, so its
    particles cross slabs: the one-device positions to round-off (asserted 1e-12 m; measured
    5.3e-16 with USF, 6.7e-16 axisymmetric)."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    p = subprocess.run(
        [sys.executable, "-c", CHILD_2D], capture_output=True, text=True, env=env, timeout=600
    )
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout.strip().splitlines()[-1])
    for diff, moved in r.values():
        assert diff < 1e-12 and moved > 1.0, r


def test_a_particle_count_that_the_devices_do_not_divide_is_refused():
    import jax

    grid = M.Grid((0.0, 0.0), 1.0, (8, 8))
    x = M.lattice((0.5, 0.5), (3.0, 2.5), 0.5)  # 5 x 4 particles
    p = M.particles(x, np.zeros(2), np.ones(len(x)), np.full(len(x), 0.25))
    model = M.mpm_model(grid, M.LinearElastic(1e4, 0.3, 1.0), p, courant=0.3)
    devices = [jax.devices()[0]] * 3
    with pytest.raises(ConfigError, match="particle count = 20 is invalid: must be a multiple"):
        M.over_devices(lambda m, s: s, model, M.init_state(p), devices)


def test_slabs_that_the_grid_or_the_capacity_cannot_hold_are_refused():
    import jax

    grid = M.Grid((0.0, 0.0), 1.0, (8, 8))
    x = M.lattice((0.5, 0.5), (3.0, 2.5), 0.5)  # 5 x 4 particles in cells 0 .. 2
    p = M.particles(x, np.zeros(2), np.ones(len(x)), np.full(len(x), 0.25))
    model, state = M.mpm_model(grid, M.LinearElastic(1e4, 0.3, 1.0), p), M.init_state(p)
    cpu = jax.devices()[0]
    for devices, balance, match in (
        (3, False, r"grid cells\[0\] = 8 is invalid: must be a multiple of the slab \(device\)"),
        (8, False, r"grid slab widths = \(1, 1, 1, 1, 1, 1, 1, 1\) is invalid: must be at least 2"),
        (8, True, r"grid slab widths = .* is invalid: must be at least 2 cells per slab"),
    ):
        with pytest.raises(ConfigError, match=match):
            M.over_slabs(model, state, 1, [cpu] * devices, balance=balance)
    # balanced: the 20 particles in cells 0, 1 and 2 (4, 8, 8) cut at cell 2 -> 12 and 8
    with pytest.raises(ConfigError, match="slab capacity = 9 is invalid: must be >= 12 particles"):
        M.over_slabs(model, state, 1, [cpu] * 2, capacity=9)


CHILD_GRAZING = r"""
import dataclasses, json, sys
sys.path.insert(0, {tests!r})
import h5py, jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
from helpers import CFG, SMALL_SETS
import jaxmpm.io as io
from jaxmpm.cli import main
from jaxmpm.impact import FREE, LANDED, initial, model_for
from jaxmpm.mpm import balanced_edges

out = {{}}
sets = [a for s in SMALL_SETS + ["mpm_duration=150"] for a in ("--set", s)]
assert main(["run", "grazing-mars", "--out", "one.h5", *sets, "--quiet"]) == 0
original, calls = io.GrazingWriter.append_chunk, {{"n": 0}}

def flaky(self, *a, **k):
    original(self, *a, **k)
    calls["n"] += 1
    if calls["n"] == 2:  # the initial row, then one chunk
        raise KeyboardInterrupt

io.GrazingWriter.append_chunk = flaky
run = ["run", "grazing-mars", "--out", "slabs.h5", "--quiet"]
out["interrupted"] = main([*run, *sets, "--set", "slabs=4"])
io.GrazingWriter.append_chunk = original
out["resumed"] = main([*run, "--resume", "--set", "slabs=2"])

diff = {{}}
with h5py.File("one.h5") as a, h5py.File("slabs.h5") as b:
    out["slabs"] = int(b["config"].attrs["slabs"])
    out["same_classes"] = all(
        np.array_equal(a["outcome/ejecta/" + k][()], b["outcome/ejecta/" + k][()])
        for k in ("class", "fate")
    )
    def walk(g, h, path):
        for k in g:
            if isinstance(g[k], h5py.Group):
                walk(g[k], h[k], path + "/" + k)
            elif g[k].dtype.kind == "f" and g[k].size:
                x, y = g[k][()], h[k][()]
                scale = max(float(np.nanmax(np.abs(x))), 1e-300)
                diff[path + "/" + k] = float(np.nanmax(np.abs(x - y))) / scale
    walk(a["outcome"], b["outcome"], "outcome")
    walk(a["budget"], b["budget"], "budget")
out["outcome"] = diff

# the final state: particles in free flight and landed, and particles that changed slab
cfg = CFG.replace(mpm_duration=150.0)
start = initial(cfg.nominal(), cfg)
with h5py.File("one.h5") as f:
    g = io.latest_checkpoint(f)
    x_end, phase = g["x"][()], g["phase"][()]
out["free"], out["landed"] = int(np.sum(phase == FREE)), int(np.sum(phase == LANDED))
grid = model_for(cfg).grid
cell = lambda x: np.clip(((np.asarray(x)[:, 0] - grid.origin[0]) // grid.dx).astype(int),
                         0, grid.cells[0] - 1)
edges = balanced_edges(grid.cells[0], 4, cell(start.coupled.state.particles.x[:-33]))
slab = lambda x: np.searchsorted(edges[1:-1], cell(x), side="right")
out["crossed"] = int(np.sum(slab(start.coupled.state.particles.x) != slab(x_end)))
print(json.dumps(out))
"""


@pytest.mark.validation
@pytest.mark.slow
def test_the_grazing_impact_over_slabs_resumed_on_fewer_equals_the_one_device_run(tmp_path):
    """The grazing impact of the reduced configuration (150 s of MPM, so that particles
    leave the grid into free flight and change slab) through the command line over
    4 slabs, interrupted after its first chunk and resumed over 2 (``--set slabs=2``):
    every number of its budget and outcome is the one-device run's to round-off (asserted
    1e-10 relative; measured 0 .. 1.3e-14 over 28 datasets, with 35 particles in free flight
    and more than 10 that changed slab), and every particle's class and fate the same.  (No
    particle lands within these 150 s now that the patch stands: the ones that did were the
    sinking patch's edges spilling off the grid.)
    (The derivatives over slabs are checked on the MPM step above; through this phase, the
    forward-mode derivative of the final mean altitude was measured to 1.6e-14 of the
    one-device one, too costly for the suite.)"""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    code = CHILD_GRAZING.format(tests=os.path.dirname(__file__))
    p = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        timeout=900,
        cwd=tmp_path,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert r["interrupted"] == 130 and r["resumed"] == 0 and r["slabs"] == 2, r
    assert r["same_classes"], r
    assert len(r["outcome"]) > 10 and max(r["outcome"].values()) < 1e-10, r["outcome"]
    assert r["free"] > 10 and r["crossed"] > 10, r


CHILD_PROCESSES = r"""
import json, sys
jax_process, port = int(sys.argv[1]), sys.argv[2]
import jax
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_cpu_collectives_implementation", "gloo")
jax.distributed.initialize(f"localhost:{{port}}", 2, jax_process)
import numpy as np
from jax.experimental import multihost_utils
sys.path.insert(0, {tests!r})
from test_parallel import walled_box, forty_steps
import jaxmpm.mpm as M

model, state = walled_box()
slabs = M.over_slabs(model, state, 40)  # every process's device: one slab each
split = M.over_devices(lambda m, s: forty_steps(m, s), model, state)
gather = lambda s: np.asarray(multihost_utils.process_allgather(s.particles.x, tiled=True))
print(json.dumps({{"devices": jax.device_count(), "local": jax.local_device_count(),
                  "slabs": gather(slabs).tolist(), "split": gather(split).tolist()}}))
"""


def walled_box():
    """A 2D elastic body in a box with walls and gravity, moving ~1 m on 0.25 m cells."""
    import jax.numpy as jnp

    grid = M.Grid((0.0, 0.0), 0.25, (16, 8))
    x = M.lattice((0.1, 0.6), (3.0, 1.6), 0.125)
    vol = np.full(len(x), 0.125**2)
    v = np.random.default_rng(0).normal(0.0, 0.3, x.shape)
    p = M.particles(x, v, 1000.0 * vol, vol)
    walls = M.BoxWalls((("slip", "slip"), ("sticky", "none")), 1)
    gravity = M.UniformBodyForce(jnp.asarray([0.0, -9.8]))
    model = M.mpm_model(grid, M.LinearElastic(1e4, 0.3, 1000.0), p, courant=0.4,
                        boundaries=(walls,), body_force=gravity)  # fmt: skip
    return model, M.init_state(p)


def forty_steps(model, state):
    import jax

    return jax.lax.fori_loop(0, 40, lambda i, s: M.step(model, s), state)


@pytest.mark.validation
@pytest.mark.slow
def test_one_run_over_two_processes_equals_the_one_device_run():
    """``jax.distributed`` with two local processes of one CPU device each (gloo
    collectives), as on two hosts: ``over_slabs`` and ``over_devices`` with their default
    devices, every process's, give the one-device run's positions after 40 steps (the
    body moves 1.3 m) to round-off (asserted 1e-12 m; measured 8.9e-16 and 1.3e-15 m), in
    every process."""
    import socket

    import jax

    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    code = CHILD_PROCESSES.format(tests=os.path.dirname(__file__))
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code, str(k), str(port)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for k in range(2)
    ]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    model, state = walled_box()
    ref = np.asarray(jax.jit(forty_steps)(model, state).particles.x)
    assert np.max(np.abs(ref - np.asarray(state.particles.x))) > 0.5  # it moves
    for out, _ in outs:
        r = json.loads(out.strip().splitlines()[-1])
        assert r["devices"] == 2 and r["local"] == 1, r
        for key in ("slabs", "split"):
            assert np.max(np.abs(np.asarray(r[key]) - ref)) < 1e-12, key
