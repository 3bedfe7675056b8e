"""Material constants and layer thicknesses as inputs of ``simulate`` (``properties=``): the
many-parameter derivatives that reverse mode is offered for.

Reduced grazing configuration of helpers.CFG, float64, 15 s of MPM (22 steps).
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import CFG

import inference as inf
import jaxmpm
from jaxmpm import ConfigError
from jaxmpm.constants import SI

SHORT = CFG.replace(mpm_duration=15.0)
TRUTH = np.array([math.radians(10.0), 10e3, CFG.nominal_mass])
P0 = inf.with_values(SHORT.nominal(), TRUTH * np.array([1.15, 1.05, 1.2]))  # loss > 0 here
BASE = jaxmpm.properties(SHORT)
NAMES = (
    "E topsoil",
    "rho ice",
    "topsoil thickness",
    "ice thickness",
    "cohesion soil",
    "friction topsoil",
)
# The loss is piecewise smooth: plastic yield and cells that empty or fill switch at
# events, and in discrete time an event moves a whole step when a parameter crosses it,
# so the loss jumps there (the pathwise gradient is exact between events).  One such event
# lies 1e-7 to 1e-6 (relative) above the configuration's topsoil thickness, so the
# differences are taken about a point 1e-3 away from it; the test checks that the
# interval is free of events (two step sizes agree).
F0 = jnp.asarray([1.0, 1.0, 0.999, 1.0005, 1.0, 1.0])


def props(f):
    """``BASE`` with six of its entries scaled by ``f``."""
    el, st = BASE.elastic, BASE.strength
    return eqx.tree_at(
        lambda q: (
            q.elastic.youngs_modulus,
            q.elastic.density,
            q.layers,
            q.strength.cohesion,
            q.strength.friction,
        ),
        BASE,
        (
            el.youngs_modulus.at[0].mul(f[0]),
            el.density.at[1].mul(f[1]),
            BASE.layers.at[0].mul(f[2]).at[1].mul(f[3]),
            st.cohesion.at[2].mul(f[4]),
            st.friction.at[0].mul(f[5]),
        ),
    )


# one test process builds this module's fixtures once: its tests run together under
# pytest -n (--dist loadgroup, pyproject.toml)
pytestmark = pytest.mark.xdist_group("properties")


@pytest.fixture(scope="module")
def target():
    out = jax.jit(
        lambda p, c=jaxmpm.control_run(SHORT): jaxmpm.simulate(p, SHORT, control=c, flights=False)
    )(inf.with_values(SHORT.nominal(), TRUTH))
    return inf.Target(trench=inf.from_profiles(inf.profiles(out.trench, SHORT)))


def _loss(target, checkpoints=None, forward_mode=False):
    cfg = SHORT

    def f(x):
        out = jaxmpm.simulate(
            P0,
            cfg,
            mode=jaxmpm.ForwardMode() if forward_mode else jaxmpm.ReverseMode(checkpoints),
            properties=props(x),
            flights=inf.losses.needs_flights(target),
        )
        return inf.loss(out, cfg, target)

    return f


@pytest.mark.validation
@pytest.mark.slow
def test_the_configurations_own_properties_reproduce_it():
    """With ``properties(cfg)`` the run (and its control run, now traced inside) is the
    configuration's own, to round-off."""
    a = jax.jit(
        lambda p, c=jaxmpm.control_run(SHORT): jaxmpm.simulate(p, SHORT, control=c, flights=False)
    )(P0)
    b = jax.jit(lambda p, q: jaxmpm.simulate(p, SHORT, properties=q, flights=False))(P0, BASE)
    for k in ("depth", "smooth_depth"):
        np.testing.assert_allclose(
            getattr(b.trench, k),
            getattr(a.trench, k),
            rtol=0,
            atol=1e-9 * float(np.max(np.abs(a.trench.depth))),
        )
    np.testing.assert_allclose(
        b.final.state.particles.x, a.final.state.particles.x, rtol=0, atol=1e-9
    )


@pytest.mark.validation
@pytest.mark.slow
def test_float32_runs_take_properties_of_either_precision():
    """A float32 run (the default dtype) under strict promotion: its own properties, or
    float64 ones, give the configuration's start and model, to float32 round-off."""
    cfg = SHORT.replace(dtype="float32")
    p = cfg.nominal()
    ref = jaxmpm.impact.initial(p, cfg).coupled.state.particles
    for q in (jaxmpm.properties(cfg), jaxmpm.properties(cfg, jnp.float64)):
        got = jax.jit(lambda q: jaxmpm.impact.initial(p, cfg, props=q).coupled.state.particles)(q)
        for f in ("x", "v", "mass", "volume", "stress"):
            a, b = np.asarray(getattr(got, f)), np.asarray(getattr(ref, f))
            assert a.dtype == np.float32, f
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6 * np.abs(b).max(), err_msg=f)
        m = jaxmpm.impact.model_for(cfg, props=q)
        assert m.materials.elastic.youngs_modulus.dtype == jnp.float32
        state = jaxmpm.impact.initial(p, cfg, props=q).coupled
        jax.block_until_ready(jax.jit(lambda c: jaxmpm.impact.coupled_step(m, c))(state))


def test_the_sphere_follows_the_patch_bottom():
    q = eqx.tree_at(lambda q: q.layers, BASE, BASE.layers * jnp.asarray([1.2, 0.9, 1.1]))
    r = float(jaxmpm.impact.model_for(SHORT, props=q).boundaries[0].radius)
    np.testing.assert_allclose(r, SI["mars_radius"] - float(jnp.sum(q.layers)), rtol=1e-15)
    assert (
        float(jaxmpm.impact.model_for(SHORT).boundaries[0].radius)
        == SI["mars_radius"] - SHORT.thickness
    )


def test_lithostatic_stress_and_masses_follow_the_layers():
    """Thicker ice: the rows below sink by the change, the ice rows' masses grow with it,
    and the vertical stress at the soil's top row is the weight of the layers above."""
    cfg = SHORT
    t = np.array([t for _, t in cfg.layers])
    dt_ice = 0.3 * t[1]
    q = eqx.tree_at(lambda q: q.layers, BASE, BASE.layers.at[1].add(dt_ice))
    p0, p1 = (jaxmpm.impact.initial(P0, cfg, props=x).coupled.state.particles for x in (BASE, q))
    patch = jaxmpm.impact.patch(cfg)
    n = len(patch.x)

    def depth(x):
        return SI["mars_radius"] - np.linalg.norm(
            np.asarray(x[:n]) + [0, 0, SI["mars_radius"]], axis=-1
        )

    rows = jaxmpm.impact.patch_rows(cfg)
    soil_top = [r for r, (i, j, _) in enumerate(rows) if i == 2 and j == 0][0]
    sel = patch.row == soil_top
    assert sel.sum() > 0
    np.testing.assert_allclose(depth(p1.x)[sel] - depth(p0.x)[sel], dt_ice, rtol=1e-9)
    ice = patch.material == jaxmpm.impact.material_names(cfg).index("ice")
    assert ice.sum() > 0
    np.testing.assert_allclose(
        np.asarray(p1.mass)[:n][ice] / np.asarray(p0.mass)[:n][ice],
        1.3
        * ((SI["mars_radius"] - depth(p1.x)[ice]) / (SI["mars_radius"] - depth(p0.x)[ice])) ** 2,
        rtol=1e-12,
    )
    # sigma_v = -g (rho_top t_top + rho_ice t_ice + rho_soil (d - t_top - t_ice)), along r
    g = SI["mars_gm"] / SI["mars_radius"] ** 2
    rho = {m: jaxmpm.impact.MATERIALS[m][2] for m in ("topsoil", "ice", "soil")}
    d = depth(p1.x)[sel]
    sv = -g * (
        rho["topsoil"] * t[0]
        + rho["ice"] * (t[1] + dt_ice)
        + rho["soil"] * (d - t[0] - t[1] - dt_ice)
    )
    r = np.asarray(p1.x[:n])[sel] + [0, 0, SI["mars_radius"]]
    nhat = r / np.linalg.norm(r, axis=-1, keepdims=True)
    s = np.asarray(p1.stress[:n])[sel]
    sig = np.stack(
        [
            np.stack([s[:, 0], s[:, 5], s[:, 4]], -1),
            np.stack([s[:, 5], s[:, 1], s[:, 3]], -1),
            np.stack([s[:, 4], s[:, 3], s[:, 2]], -1),
        ],
        -2,
    )
    np.testing.assert_allclose(np.einsum("pi,pij,pj->p", nhat, sig, nhat), sv, rtol=1e-9)


@pytest.mark.validation
@pytest.mark.slow
def test_gradient_over_properties_matches_central_differences(target):
    """d loss / d (E, rho, two thicknesses, cohesion, friction) in reverse mode with "sqrt"
    checkpointing against central differences, float64."""
    g = np.asarray(jax.jit(jax.grad(_loss(target, "sqrt")))(F0))
    value = jax.jit(_loss(target))
    assert np.all(np.abs(g) > 0), g  # each parameter reaches the loss

    def fd(h):
        return np.array(
            [
                (float(value(F0.at[k].add(h[k]))) - float(value(F0.at[k].add(-h[k])))) / (2 * h[k])
                for k in range(F0.shape[0])
            ]
        )

    # larger steps for the two small derivatives (E, cohesion: 1e-5 of the loss), whose
    # round-off (1e-15 of the loss over 2h) would dominate at 2e-5
    h = np.array([4e-4, 2e-5, 2e-5, 2e-5, 4e-4, 1e-4])
    fd1, fd2 = fd(h), fd(h / 2)
    # no event inside: a jump J would add J / 2h, twice as much at the smaller steps (the
    # one above the configuration's thickness changed them by 10-100 %)
    np.testing.assert_allclose(fd2, fd1, rtol=1e-4, err_msg=str(NAMES))
    # truncation O(h^2) and round-off: measured 1.4e-5 at most (cohesion), 1e-8 for the
    # thicknesses and the density
    np.testing.assert_allclose(g, fd2, rtol=5e-5, err_msg=str(NAMES))


@pytest.mark.validation
@pytest.mark.slow
def test_forward_and_reverse_agree_over_properties(target):
    """jacfwd (forward_mode: the fused forward rule hands the model's tangents to JAX's own
    rule) equals grad, with and without checkpointing."""
    rev = np.asarray(jax.jit(jax.grad(_loss(target, "sqrt")))(F0))
    plain = np.asarray(jax.jit(jax.grad(_loss(target)))(F0))
    fwd = np.asarray(jax.jit(jax.jacfwd(_loss(target, forward_mode=True)))(F0))
    np.testing.assert_allclose(plain, rev, rtol=1e-12)
    np.testing.assert_allclose(fwd, rev, rtol=1e-10)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda q: eqx.tree_at(lambda q: q.layers, q, q.layers[:2]), "properties.layers shape"),
        (lambda q: eqx.tree_at(lambda q: q.layers, q, q.layers.at[1].set(-5.0)), "ice thickness"),
        (
            lambda q: eqx.tree_at(lambda q: q.layers, q, q.layers.at[0].set(jnp.nan)),
            "topsoil thickness",
        ),
        (
            lambda q: eqx.tree_at(
                lambda q: q.elastic.density, q, q.elastic.density.at[1].set(-1.0)
            ),
            r"properties.elastic.density\[ice\] = -1.0 is invalid: must be > 0",
        ),
        (lambda q: eqx.tree_at(lambda q: q.layers, q, q.layers.at[2].mul(10.0)), "total thickness"),
        (
            lambda q: eqx.tree_at(
                lambda q: q.elastic.youngs_modulus, q, q.elastic.youngs_modulus.at[3].mul(1000.0)
            ),
            "p-wave speed of basalt",
        ),
        (
            lambda q: eqx.tree_at(
                lambda q: q.elastic.poissons_ratio, q, q.elastic.poissons_ratio.at[0].set(0.7)
            ),
            r"poissons_ratio\[topsoil\] = 0.7 is invalid: must be in \(-1, 0.5\)",
        ),
        (
            lambda q: eqx.tree_at(
                lambda q: q.strength.cohesion, q, q.strength.cohesion.at[0].set(-1.0)
            ),
            r"properties.strength.cohesion\[topsoil\]",
        ),
        (
            lambda q: jaxmpm.Properties(
                elastic=jaxmpm.impact.materials(
                    SHORT.replace(impactor_material="iron"), jnp.float64
                ),
                strength=q.strength,
                layers=q.layers,
            ),
            "names",
        ),
        (
            lambda q: eqx.tree_at(lambda q: q.strength, q, None, is_leaf=lambda x: x is None),
            "properties.strength",
        ),
    ],
)
def test_bad_properties_are_refused_before_compiling(change, match):
    """Concrete properties (closed over, as a fit's fixed ones are) are checked while the
    function is traced, before XLA compiles anything."""
    bad = change(BASE)
    with pytest.raises(ConfigError, match=match):
        jax.jit(lambda p: jaxmpm.simulate(p, SHORT, properties=bad)).lower(P0)
    with pytest.raises(ConfigError, match="properties.strength"):
        jaxmpm.simulate(P0, SHORT.replace(physics="elastic"), properties=BASE)


def test_traced_thicknesses_are_checked_in_the_run():
    """Traced values cannot be checked before compiling: a non-positive thickness stops the
    run with a clear error instead."""
    f = jax.jit(lambda q: jaxmpm.impact.initial(P0, SHORT, props=q).coupled.state.particles.x)
    f(BASE)
    with pytest.raises(Exception, match="layer thickness"):
        jax.block_until_ready(f(eqx.tree_at(lambda q: q.layers, BASE, BASE.layers.at[0].set(0.0))))


@pytest.mark.validation
@pytest.mark.slow
def test_fit_properties_recovers_a_layer_thickness(tmp_path, capsys):
    """A synthetic trench made with the topsoil 30 % thicker: the fit, from the
    configuration's thickness, recovers it within 1 % (measured: 0.3 %, best of 24 Adam
    iterations at the 16th, loss 2.6e-2 -> 1.3e-5; Adam's last iterates settle in a
    shallower local minimum near 1.27x, so the best iteration is what is returned), writing
    every iteration to HDF5, which ``jaxmpm info`` and ``plot`` read."""
    import h5py

    p = inf.with_values(SHORT.nominal(), TRUTH)
    truth = eqx.tree_at(lambda q: q.layers, BASE, BASE.layers.at[0].mul(1.3))
    out = jax.jit(lambda p, q: jaxmpm.simulate(p, SHORT, properties=q))(p, truth)
    tgt = inf.Target(trench=inf.from_profiles(inf.profiles(out.trench, SHORT)))
    path = tmp_path / "fit.h5"
    r = inf.fit_properties(
        tgt,
        SHORT,
        p,
        ("layers", "topsoil"),
        steps=24,  # one pair
        learning_rate=0.05,
        out=str(path),
        progress=False,
    )
    assert r.names == ("layers:topsoil",)
    h = r.history
    assert h["loss"][0] > 1e-2 and r.loss < 1e-3 * h["loss"][0]
    np.testing.assert_allclose(float(r.properties.layers[0]), float(truth.layers[0]), rtol=0.01)
    np.testing.assert_array_equal(r.properties.layers[1:], BASE.layers[1:])
    with h5py.File(path) as f:
        assert f.attrs["kind"] == "fit-properties"
        assert list(f.attrs["parameter_names"]) == ["layers:topsoil"]
        np.testing.assert_allclose(f["starts/0/x"][:, 0], h["x"][:, 0])
        np.testing.assert_allclose(f["starts/0/loss"][:], h["loss"])
        assert f["best"].attrs["loss"] == r.loss
    from jaxmpm.cli import main

    assert main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "fit of properties" in text and "layers:topsoil" in text and "best:" in text
    assert main(["plot", str(path), "--out", str(tmp_path / "plots")]) == 0
    assert (tmp_path / "plots" / "fit_properties_paths.png").stat().st_size > 1000


@pytest.mark.parametrize(
    ("free", "kw", "match"),
    [
        ([("layers", "mantle")], {}, "layers of 'mantle'"),
        ([("color", "ice")], {}, "property field"),
        ([("poissons_ratio", "ice")], {}, "property field"),
        ([("density", "ice"), ("density", "ice")], {}, "named twice"),
        ([], {}, "at least one"),
        ([("density", "ice")], {"steps": 0}, "steps"),
        ([("density", "ice")], {"learning_rate": -1.0}, "learning_rate"),
        ([("density", "ice")], {"learning_rate": float("inf")}, "learning_rate"),
        ([("density", "basalt")], {}, "ImpactParams"),
        ([("layers", "ice", "soil")], {}, "pairs"),
        (
            [("yield_max", "ice")],
            {
                "start": eqx.tree_at(
                    lambda q: q.strength.yield_max, BASE, BASE.strength.yield_max.at[1].set(jnp.inf)
                )
            },
            "finite",
        ),
    ],
)
def test_fit_properties_refuses_bad_input_before_compiling(free, kw, match):
    with pytest.raises(ConfigError, match=match):
        inf.fit_properties(inf.named("phobos-deimos"), SHORT, P0, free, progress=False, **kw)
    with pytest.raises(ConfigError, match="strength = 'elastic'"):
        inf.fit_properties(
            inf.named("phobos-deimos"),
            SHORT.replace(physics="elastic"),
            P0,
            [("cohesion", "soil")],
            progress=False,
        )
    with pytest.raises(ConfigError, match="does not fit the patch"):
        inf.fit_properties(inf.named("valles"), SHORT, P0, [("density", "ice")], progress=False)
