"""The grazing impact end to end, on a reduced configuration (400 particles).

What is asserted is what the model guarantees: budgets close, hand-offs conserve mass and
momentum, runs repeat, simulate vmaps and differentiates, the CLI run resumes to the same
result, and the obliquity trend of oblique-impact experiments holds.
"""

import json
import os

import equinox as eqx
import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr
from helpers import (
    CFG,
    SMALL_SETS,
    assert_draws_into_the_callers_axes,
    assert_sidecar_matches,
    datasets_without_units,
)

import jaxmpm
import jaxmpm.errors
import jaxmpm.io
import jaxmpm.outcome._ejecta
import jaxmpm.plot
from jaxmpm.cli import main
from jaxmpm.constants import SI
from jaxmpm.gravity.capture import CAPTURED, CLASS_REIMPACTED
from jaxmpm.mpm import UniformBodyForce

# one test process builds this module's fixtures once: its tests run together under
# pytest -n (--dist loadgroup, pyproject.toml)
pytestmark = pytest.mark.xdist_group("grazing")


@pytest.fixture(scope="module")
def outcome():
    return jax.jit(lambda p, c=jaxmpm.control_run(CFG): jaxmpm.simulate(p, CFG, control=c))(
        CFG.nominal()
    )


@pytest.mark.validation
@pytest.mark.slow
def test_mass_budget_closes_every_step(outcome):
    b = outcome.budget
    total = b["mass_on_grid"] + b["mass_free"] + b["mass_landed"]
    np.testing.assert_allclose(total, total[0], rtol=1e-14)
    mass = float(jnp.sum(outcome.final.state.particles.mass))
    np.testing.assert_allclose(float(total[0]), mass, rtol=1e-14)
    e = outcome.ejecta
    classes = float(e.captured_mass + e.escaped_mass + e.reimpacted_mass + e.grid_mass)
    np.testing.assert_allclose(classes, mass, rtol=1e-12)


def test_patch_layers_and_impactor():
    p = jaxmpm.impact.patch(CFG)
    names = jaxmpm.impact.material_names(CFG)
    assert names[:3] == ("topsoil", "ice", "soil")
    R = SI["mars_radius"]
    depth = R - np.linalg.norm(p.x + [0, 0, R], axis=-1)
    for k, (lo, hi) in enumerate(((0, 10e3), (10e3, 20e3), (20e3, 40e3))):
        d = depth[p.material == k]
        assert d.min() > lo and d.max() < hi, names[k]
    # the impactor: mass and bulk density as requested, cores denser
    cfg = CFG.replace(cores=(("iron", 0.5, 0.0),))
    start = jaxmpm.impact.initial(cfg.nominal(), cfg)
    parts = start.coupled.state.particles
    imp = slice(start.n_patch, None)
    np.testing.assert_allclose(float(jnp.sum(parts.mass[imp])), cfg.nominal_mass, rtol=1e-12)
    mats = np.asarray(parts.material[imp])
    iron = jaxmpm.impact.material_names(cfg).index("iron")
    assert 0 < np.sum(mats == iron) < len(mats)
    m = np.asarray(parts.mass[imp])
    assert m[mats == iron].min() > m[mats != iron].max()


def test_handoffs_conserve_mass_and_momentum():
    """Without gravity, the sphere and the balance field (external forces all), total
    momentum is conserved to round-off while particles leave the grid for free flight."""
    cfg = CFG.replace(height=150e3, zone_radius=40e3, mpm_duration=100.0, rest="plain")
    start = jaxmpm.impact.initial(cfg.nominal(), cfg)
    model = jaxmpm.impact.model_for(cfg)
    model = eqx.tree_at(
        lambda m: (m.body_force, m.boundaries), model, (UniformBodyForce(jnp.zeros(3)), ())
    )
    run = jax.jit(
        jaxmpm.trajectory(
            lambda c: jaxmpm.impact.coupled_step(model, c),
            jaxmpm.impact.n_steps(cfg),
            jaxmpm.impact.budget,
        )
    )
    final, hist = run(start.coupled)
    p0 = start.coupled.state.particles
    mom0 = np.asarray(jnp.sum(p0.mass[:, None] * p0.v, 0))
    scale = float(jnp.sum(p0.mass)) * 1e4
    assert np.max(np.abs(np.asarray(hist["momentum"]) - mom0)) < 1e-12 * scale
    assert float(jnp.max(hist["mass_free"])) > 0  # hand-offs happened
    assert int(jnp.sum(final.phase == jaxmpm.impact.FREE)) > 0


@pytest.mark.slow
def test_same_config_same_result(outcome):
    again = jax.jit(lambda p, c=jaxmpm.control_run(CFG): jaxmpm.simulate(p, CFG, control=c))(
        CFG.nominal()
    )
    for a, b in zip(jax.tree.leaves(outcome), jax.tree.leaves(again)):
        assert np.array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow
def test_without_flights_the_trench_is_the_same_and_there_are_no_ejecta(outcome):
    """``flights=False`` leaves the MPM phase and the trench as they are (bit for bit: the
    same program up to the flights), and an orbit target refuses the flightless outcome."""
    import inference as inf

    out = jax.jit(
        lambda p, c=jaxmpm.control_run(CFG): jaxmpm.simulate(p, CFG, control=c, flights=False)
    )(CFG.nominal())
    assert out.ejecta is None
    for a, b in zip(jax.tree.leaves(outcome.trench), jax.tree.leaves(out.trench)):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    trench = inf.Target(trench=inf.from_profiles(inf.profiles(out.trench, CFG)))
    assert float(inf.loss(out, CFG, trench)) == float(inf.loss(outcome, CFG, trench))
    assert not inf.losses.needs_flights(trench)
    with pytest.raises(ValueError, match="flights=True"):
        inf.loss(out, CFG, inf.Target(orbits=inf.phobos_deimos()))


@pytest.mark.slow
def test_the_control_run_is_shared_by_configurations_that_differ_in_the_flights(outcome):
    """Other tolerances, J2 or the capture margin change the flights only: none of them runs
    (and compiles) the control run again (the same cached object), while a field of the MPM
    phase does."""
    control = jaxmpm.control_run(CFG)
    for field, value in (("rtol", 1e-7), ("atol", 1.0), ("j2", False), ("margin_capture", 1e3)):
        other = CFG.replace(**{field: value})
        assert other.flight != CFG.flight
        assert jaxmpm.control_run(other) is control
    assert CFG.replace(courant=0.25).without_flight() != CFG.without_flight()


@pytest.mark.slow
def test_a_second_simulate_in_the_process_reuses_the_diffrax_traces(monkeypatch):
    """The approach's and the free flights' solves are jitted on their own: a second
    ``simulate`` traced in the same process (a fit's gradient after its loss, the next
    test) reuses their traces (seconds each) instead of tracing diffrax again."""
    import diffrax

    calls = []
    solve = diffrax.diffeqsolve
    monkeypatch.setattr(diffrax, "diffeqsolve", lambda *a, **k: calls.append(1) or solve(*a, **k))
    jax.jit(
        lambda p, c=jaxmpm.control_run(CFG): jaxmpm.simulate(p, CFG, control=c).trench.depth
    ).trace(CFG.nominal())
    first = len(calls)  # 0 if an earlier test traced the same solves
    jax.jit(
        lambda p, c=jaxmpm.control_run(CFG): jaxmpm.simulate(p, CFG, control=c).ejecta.captured_mass
    ).trace(CFG.nominal())
    assert len(calls) == first
    # and they are the solves simulate uses: a different tolerance traces the flights anew
    jax.jit(lambda p: jaxmpm.simulate(p, CFG.replace(rtol=3e-9)).ejecta.t).trace(CFG.nominal())
    assert len(calls) == first + 1


@pytest.mark.slow
def test_captured_debris_left_the_grid_above_the_surface(outcome):
    """Only debris that left the grid above the surface is classified captured.  The reduced
    impact captures nothing, so in its final state three particles are made free 300 km up
    on bound orbits whose periapsis clears the surface (captured), and three landed ones
    (100 km below the surface) and three on the grid get the same velocities: none of those
    six is captured, the landed ones count as re-impacted, the grid ones as unclassified."""
    R, mu = SI["mars_radius"], SI["mars_gm"]
    start = jaxmpm.impact.initial(CFG.nominal(), CFG)
    final = outcome.final
    axes = np.asarray(start.axes)
    up, along = axes[2], axes[0]
    x_free = np.asarray(
        jaxmpm.impact.to_site(jnp.asarray(((R + 300e3) * up)[None]), start.axes, R)
    )[0]
    x_landed = np.asarray(
        jaxmpm.impact.to_site(jnp.asarray(((R - 100e3) * up)[None]), start.axes, R)
    )[0]
    # launched horizontally at apoapsis: periapsis 190-270 km up (as in the next test)
    speeds = np.array([0.992, 0.995, 0.998]) * np.sqrt(mu / (R + 300e3))
    v_site = (speeds[:, None] * along[None]) @ axes.T
    free, landed, grid = np.arange(3), np.arange(3, 6), np.arange(6, 9)
    p = final.state.particles
    x = p.x.at[free].set(x_free).at[landed].set(x_landed)
    v = p.v.at[free].set(v_site).at[landed].set(v_site).at[grid].set(v_site)
    phase = (
        final.phase.at[free]
        .set(jaxmpm.impact.FREE)
        .at[landed]
        .set(jaxmpm.impact.LANDED)
        .at[grid]
        .set(jaxmpm.impact.ON_GRID)
    )
    p = eqx.tree_at(lambda q: (q.x, q.v), p, (x, v))
    c = jaxmpm.impact.Coupled(jaxmpm.State(p, final.state.time, final.state.step), phase)
    e = jax.jit(lambda c: jaxmpm.outcome.ejecta(CFG, start, c, jaxmpm.impact.gravity_for(CFG)))(c)
    klass = np.asarray(e.klass)
    cap = klass == CAPTURED
    np.testing.assert_array_equal(np.flatnonzero(cap), free)  # the three free ones alone
    xs = np.asarray(c.state.particles.x)
    alt = np.linalg.norm(xs + [0, 0, R], axis=-1) - R
    assert np.all(alt[cap] > 0)
    assert np.all(klass[landed] == CLASS_REIMPACTED)
    # and nothing that never left the grid is reported as captured or escaped, here and in
    # the reduced impact itself
    on = np.asarray(phase) == jaxmpm.impact.ON_GRID
    assert on.sum() > 0 and np.all(klass[on] == -1)
    on = np.asarray(final.phase) == jaxmpm.impact.ON_GRID
    assert on.sum() > 0 and np.all(np.asarray(outcome.ejecta.klass)[on] == -1)


@pytest.mark.slow
def test_obliquity_trend():
    """Gault & Wedekind (1978): a vertical impact leaves a near-circular crater, a 10 deg
    one an elongated crater.  Elongation is the depth-weighted sqrt(var_along /
    var_across) of the trench map; the crater spans 3-5 bins of 60 km at this resolution,
    so the ratio of a round crater is known to about +-20% (measured: 0.93 at 90 deg, 2.29
    at 10 deg, 1.95 at 30 deg).  With strength (Drucker-Prager); the linear-elastic model
    alone rings instead of excavating and fails this check (docs/physics.md).
    The crater volume follows the vertical velocity component: larger at 90 deg."""
    angles = np.radians([10.0, 90.0])
    base = CFG.nominal()
    ps = jax.vmap(lambda a: eqx.tree_at(lambda q: q.angle, base, a))(jnp.asarray(angles))
    tr = jax.jit(
        jax.vmap(lambda p, c=jaxmpm.control_run(CFG): jaxmpm.simulate(p, CFG, control=c).trench)
    )(ps)
    el = np.asarray(jax.vmap(jaxmpm.outcome.elongation)(tr.depth, tr.s_centres, tr.w_centres))
    assert abs(el[1] - 1.0) < 0.2, el
    assert el[0] > 1.6 and el[0] > 1.5 * el[1], el
    assert float(tr.volume[1]) > 1.5 * float(tr.volume[0])


@pytest.mark.validation
@pytest.mark.slow
def test_soft_captured_mass_through_the_flight_stage_matches_finite_differences(outcome):
    """simulate's ejecta stage (diffrax free flight to t_end with re-impact and escape
    events, capture weight, mass sum) on the reduced run's final state, with three of its
    particles made free on orbits launched 300 km up (bound, periapsis above the surface:
    captured): d soft_captured_mass / d(launch speed) by jvp (forward mode), grad (reverse)
    and central differences.  (Nothing is captured by the reduced impact itself.)"""
    import diffrax

    R, mu = SI["mars_radius"], SI["mars_gm"]
    cfg = CFG.replace(t_end=4000.0)
    start = jaxmpm.impact.initial(cfg.nominal(), cfg)
    final = outcome.final
    idx = jnp.asarray([0, 1, 2])
    axes = np.asarray(start.axes)
    up, along = axes[2], axes[0]
    r_pc = (R + 300e3) * up  # planet frame: 300 km above the contact point
    x_site = np.asarray(jaxmpm.impact.to_site(jnp.asarray(r_pc[None]), start.axes, R))[0]

    def soft(speeds, adjoint=None):
        v_pc = speeds[:, None] * jnp.asarray(along)[None]  # horizontal launches
        v_site = v_pc @ start.axes.T
        p = final.state.particles
        p = eqx.tree_at(lambda q: (q.x, q.v), p, (p.x.at[idx].set(x_site), p.v.at[idx].set(v_site)))
        c = jaxmpm.impact.Coupled(
            jaxmpm.State(p, final.state.time, final.state.step),
            final.phase.at[idx].set(jaxmpm.impact.FREE),
        )
        e = jaxmpm.outcome.ejecta(cfg, start, c, jaxmpm.impact.gravity_for(cfg), adjoint=adjoint)
        return e.soft_captured_mass / 1e15, e

    circ = np.sqrt(mu / (R + 300e3))
    v0 = jnp.asarray([0.992, 0.995, 0.998]) * circ  # launched at apoapsis: periapsis 190-270 km up
    val, e = jax.jit(soft)(v0)
    assert np.all(np.asarray(e.klass)[:3] == CAPTURED)
    assert float(val) > 0
    t = jnp.asarray([1.0, 0.0, 0.0])
    jv = float(
        jax.jit(lambda v: jax.jvp(lambda w: soft(w, diffrax.ForwardMode())[0], (v,), (t,))[1])(v0)
    )
    g = np.asarray(jax.jit(jax.grad(lambda v: soft(v)[0]))(v0))
    h = 0.1  # m/s: truncation 1e-3 at 2 m/s, 8e-5 at 0.5 m/s, 3e-6 here
    fd = (float(jax.jit(soft)(v0 + h * t)[0]) - float(jax.jit(soft)(v0 - h * t)[0])) / (2 * h)
    assert abs(fd) > 1e-3 * float(val)  # the periapsis, hence the weight, moves with the speed
    np.testing.assert_allclose(jv, fd, rtol=1e-4)  # measured 3e-6
    np.testing.assert_allclose(g[0], jv, rtol=1e-6)  # measured 1e-15


@pytest.mark.slow
def test_surface_launches_under_the_central_force_are_never_captured(outcome):
    """docs/reference.md: under a central force any orbit through radius r has periapsis <= r,
    so debris launched from the surface cannot be captured.  simulate's flight stage with
    J2 off (a central force), 60 particles made free *at the surface* with random upward
    velocities of 1-5 km/s: none is classified captured (each re-impacts or escapes), while
    the same stage captures debris launched 300 km up (the test above)."""
    R = SI["mars_radius"]
    cfg = CFG.replace(j2=False, t_end=20000.0)
    start = jaxmpm.impact.initial(cfg.nominal(), cfg)
    final = outcome.final
    n = 60
    rng = np.random.default_rng(1)
    idx = jnp.arange(n)
    s = rng.uniform(-100e3, 300e3, n)  # along the track, on the patch
    x = np.stack([s, rng.uniform(-100e3, 100e3, n), np.zeros(n)], -1)
    x[:, 2] = np.sqrt(R**2 - x[:, 0] ** 2 - x[:, 1] ** 2) - R + 1.0  # 1 m above the sphere
    d = rng.normal(size=(n, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.1
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    v = d * rng.uniform(1e3, 5e3, n)[:, None]
    p = final.state.particles
    p = eqx.tree_at(lambda q: (q.x, q.v), p, (p.x.at[idx].set(x), p.v.at[idx].set(v)))
    c = jaxmpm.impact.Coupled(
        jaxmpm.State(p, final.state.time, final.state.step),
        final.phase.at[idx].set(jaxmpm.impact.FREE),
    )
    e = jax.jit(lambda c: jaxmpm.outcome.ejecta(cfg, start, c, jaxmpm.impact.gravity_for(cfg)))(c)
    klass = np.asarray(e.klass)[:n]
    assert np.all(klass != CAPTURED), klass
    assert np.all(np.isin(klass, [1, 2])) and np.sum(klass == 1) > n // 2


@pytest.mark.validation
@pytest.mark.slow
def test_free_flights_do_not_depend_on_the_chunking(outcome, monkeypatch):
    """ejecta solves the free particles a chunk at a time, sorted first, skipping chunks
    with none: 12 free particles scattered over the array, in chunks of 5 (three chunks
    solved, the rest skipped) and all in one, give the same flights, bit for bit; and so
    does a vmapped pair of configurations with different numbers of free particles."""
    cfg = CFG.replace(t_end=3000.0)
    start = jaxmpm.impact.initial(cfg.nominal(), cfg)
    final = outcome.final
    p = final.state.particles
    n = p.x.shape[0]
    idx = jnp.asarray(np.linspace(3, n - 2, 12).astype(int))
    rng = np.random.default_rng(2)
    x = np.stack(
        [rng.uniform(-100e3, 300e3, 12), rng.uniform(-100e3, 100e3, 12), np.full(12, 200e3)], -1
    )
    v = rng.normal(size=(12, 3)) * 2e3
    p = eqx.tree_at(lambda q: (q.x, q.v), p, (p.x.at[idx].set(x), p.v.at[idx].set(v)))
    c = jaxmpm.impact.Coupled(
        jaxmpm.State(p, final.state.time, final.state.step),
        final.phase.at[idx].set(jaxmpm.impact.FREE),
    )
    runs = []
    for chunk in (5, n):
        monkeypatch.setattr(jaxmpm.outcome._ejecta, "flight_chunk", lambda chunk=chunk: chunk)
        runs.append(
            jax.jit(lambda c: jaxmpm.outcome.ejecta(cfg, start, c, jaxmpm.impact.gravity_for(cfg)))(
                c
            )
        )
    a, b = runs
    assert np.sum(np.asarray(a.fate) >= 0) == 12
    assert len(set(np.asarray(a.fate)[np.asarray(idx)].tolist())) >= 2  # some land, some fly
    for name in ("fate", "klass", "t", "r", "v", "capture_weight"):
        np.testing.assert_array_equal(
            np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), err_msg=name
        )
    # an ensemble: a member with 2 free particles (one chunk) vmapped with the one above
    # (three chunks): the chunks solved for the other member leave its particles as they are
    monkeypatch.setattr(jaxmpm.outcome._ejecta, "flight_chunk", lambda: 5)
    few = jaxmpm.impact.Coupled(c.state, final.phase.at[idx[:2]].set(jaxmpm.impact.FREE))
    alone = jax.jit(lambda c: jaxmpm.outcome.ejecta(cfg, start, c, jaxmpm.impact.gravity_for(cfg)))(
        few
    )
    assert np.sum(np.asarray(alone.fate) >= 0) == 2
    both = jax.jit(
        jax.vmap(lambda c: jaxmpm.outcome.ejecta(cfg, start, c, jaxmpm.impact.gravity_for(cfg)))
    )(jax.tree.map(lambda *x: jnp.stack(x), c, few))
    for name in ("fate", "klass", "t", "r", "v", "capture_weight"):
        for i, one in enumerate((a, alone)):
            np.testing.assert_array_equal(
                np.asarray(getattr(both, name)[i]), np.asarray(getattr(one, name)), err_msg=name
            )


@pytest.mark.validation
@pytest.mark.slow
def test_vmap_equals_loop():
    """On the block-sparse grid, whose layout then differs between the batch's members
    (the ensembles in test_inference run on the dense one)."""
    cfg = CFG.replace(mpm_duration=15.0, block=4)
    base = cfg.nominal()
    speeds = jnp.asarray([9e3, 11e3])

    control = jaxmpm.control_run(cfg)

    def one(v):
        return jaxmpm.simulate(
            eqx.tree_at(lambda q: q.speed, base, v), cfg, control=control
        ).trench.soft_volume

    batched = jax.jit(jax.vmap(one))(speeds)
    single = [float(jax.jit(one)(v)) for v in speeds]
    # batching reorders float64 reductions (1e-16 each), amplified by the dynamics: 3e-10
    # measured after the 15 s run
    np.testing.assert_allclose(np.asarray(batched), single, rtol=1e-8)


@pytest.mark.validation
@pytest.mark.slow
def test_jvp_and_grad_of_soft_measures_match_finite_differences():
    """On the block-sparse grid (the inference tests' derivatives run on the dense one)."""
    cfg = CFG.replace(mpm_duration=15.0, block=4)
    base = cfg.nominal()

    control = jaxmpm.control_run(cfg)

    def f(x, forward_mode=False):
        p = eqx.tree_at(lambda q: (q.angle, q.speed, q.mass), base, (x[0], x[1], x[2]))
        out = jaxmpm.simulate(
            p,
            cfg,
            mode=jaxmpm.ForwardMode() if forward_mode else jaxmpm.ReverseMode(),
            control=control,
            flights=False,  # the flights' derivatives: the soft captured mass's test
        )
        return out.trench.soft_volume / 1e12

    x0 = jnp.asarray([float(base.angle), float(base.speed), float(base.mass)])
    fj = jax.jit(f)
    jvp = jax.jit(lambda x, t: jax.jvp(lambda y: f(y, True), (x,), (t,))[1])
    g = np.asarray(jax.jit(jax.grad(f))(x0))
    assert np.all(np.isfinite(g))
    # steps: small enough for the truncation error, large enough not to resolve the
    # round-off (soft_volume is piecewise smooth: particles change bins)
    for k, h in ((0, 1e-5), (1, 1.0)):
        t = jnp.zeros(3).at[k].set(1.0)
        jv = float(jvp(x0, t))
        fd = (float(fj(x0.at[k].add(h))) - float(fj(x0.at[k].add(-h)))) / (2 * h)
        assert abs(fd) > 0
        np.testing.assert_allclose(jv, fd, rtol=1e-4)  # measured 1e-6 (angle), 1e-5 (speed)
        np.testing.assert_allclose(g[k], jv, rtol=1e-8)


@pytest.mark.validation
@pytest.mark.slow
def test_cli_run_info_plot_and_resume_to_the_same_result(tmp_path, monkeypatch, capsys):
    """A run, and the same run interrupted and resumed on the block-sparse grid: the same
    numbers to the last bit (the two grids sum the same contributions in the same order)."""
    sets = [a for s in SMALL_SETS for a in ("--set", s)]
    full = tmp_path / "full.h5"
    assert main(["run", "grazing-mars", "--out", str(full), *sets, "--quiet"]) == 0
    # interrupt after the first chunk, then resume
    part = tmp_path / "part.h5"
    sets += ["--set", "grid_block=4"]
    import jaxmpm.io as io

    original = io.GrazingWriter.append_chunk
    calls = {"n": 0}

    def flaky(self, *a, **k):
        original(self, *a, **k)
        calls["n"] += 1
        if calls["n"] == 2:  # the initial row, then one chunk
            raise KeyboardInterrupt

    monkeypatch.setattr(io.GrazingWriter, "append_chunk", flaky)
    assert main(["run", "grazing-mars", "--out", str(part), *sets, "--quiet"]) == 130
    monkeypatch.setattr(io.GrazingWriter, "append_chunk", original)
    with h5py.File(part) as f:
        assert f.attrs["status"] == "interrupted" and "outcome" not in f
        assert 0 < int(f.attrs["steps_done"]) < int(f.attrs["steps_total"])
    with h5py.File(part) as f:
        capacity = int(f["grid"].attrs["capacity"])
    # resumed with room for more blocks (what a run that filled its grid does)
    resume = ["run", "grazing-mars", "--out", str(part), "--resume", "--quiet"]
    assert main([*resume, "--set", "grid_headroom=3"]) == 0
    with h5py.File(full) as a, h5py.File(part) as b:
        assert b.attrs["status"] == "complete"
        assert a["grid"].attrs["block"] == 0 and b["grid"].attrs["block"] == 4
        assert b["grid"].attrs["capacity"] > capacity
        assert json.loads(b["config"].attrs["config_json"])["grid_headroom"] == 3.0
        assert 0 < np.max(b["budget/grid_blocks"][()]) <= b["grid"].attrs["capacity"]
        for key in (
            "outcome/trench/depth",
            "outcome/ejecta/r",
            "outcome/ejecta/class",
            "outcome/shock/melted_mass",
            "budget/mass_free",
        ):
            assert np.array_equal(a[key][()], b[key][()]), key
        ca, cb = jaxmpm.io.latest_checkpoint(a), jaxmpm.io.latest_checkpoint(b)
        for key in ("x", "stress", "energy", "phase"):
            assert np.array_equal(ca[key][()], cb[key][()]), key
    capsys.readouterr()
    assert main(["info", str(part)]) == 0
    assert "grid:        block-sparse, blocks of 4^3 nodes: at most" in capsys.readouterr().out
    # the sidecars: every snapshot of each file (the resumed one's rewound and rewritten)
    assert assert_sidecar_matches(full) == assert_sidecar_matches(part) > 2
    tree = xr.open_datatree(part, engine="h5netcdf", phony_dims="access")
    assert tree["budget"]["melted_mass"].dims == ("time", "material_name")
    assert tree["snapshots"]["phase"].dims == ("time", "particle")
    assert tree["particles"]["x0"].dims == ("particle", "axis")
    trench = tree["outcome/trench"]
    assert trench["depth"].dims == ("s_centres", "w_centres") and "s_centres" in trench.coords
    assert tree["outcome/ejecta"]["r"].dims == ("particle", "axis")
    run = jaxmpm.io.load(full)  # the typed result: the outcome, and the exact checkpoint
    assert run.kind == "grazing" and "trench" in run.outcome and run.units["angle"] == "deg"
    assert run.checkpoint()["x"].shape == run.snapshots["x"].shape[1:]
    with pytest.raises(jaxmpm.errors.ConfigError, match="checkpoint"):
        run.state_at(0)
    assert datasets_without_units(full) == []  # each parses with astropy; angles in deg
    with h5py.File(full) as f:
        assert json.loads(f["config"].attrs["units_json"])["angle"] == "deg"
    capsys.readouterr()
    assert main(["info", str(full)]) == 0
    out = capsys.readouterr().out
    for word in ("trench:", "width:", "ejecta:", "melted:", "Phobos", "Deimos", "budget:"):
        assert word in out
    assert main(["plot", str(full), "--out", str(tmp_path / "png")]) == 0
    for name in ("configuration.png", "trench.png", "ejecta_budget.png", "captured_orbits.png"):
        assert (tmp_path / "png" / name).stat().st_size > 10_000
    # the figure functions draw into a caller's Axes (here, on this run's file: no second run)
    for figure, n in (
        (jaxmpm.plot.grazing_configuration_figure, 4),  # two snapshots: side, then top views
        (jaxmpm.plot.trench_figure, 2),
        (jaxmpm.plot.ejecta_budget_figure, 2),
        (jaxmpm.plot.grazing_orbits_figure, None),
    ):
        assert_draws_into_the_callers_axes(full, figure, n)
    # a resume of a complete run is refused with one line
    assert main(["run", "grazing-mars", "--out", str(full), "--resume"]) == 2


def test_presets_and_the_literal_table2_warning(capsys, tmp_path):
    import jaxmpm.scenarios as S

    s = S.get("grazing-mars").build()
    r = float(jaxmpm.gravity.impactor_radius(s.params.mass, s.params.density))
    np.testing.assert_allclose(r, 4.7 * 11.08e3, rtol=1e-12)
    big = S.get("grazing-mars").build(preset="rocky-0.011-mars")
    r = float(jaxmpm.gravity.impactor_radius(big.params.mass, big.params.density))
    np.testing.assert_allclose(r, 825e3, rtol=2e-3)
    with pytest.warns(UserWarning, match="1.19e\\+07 kg/m\\^3"):
        S.get("grazing-mars").build(preset="table2-literal")
    assert main(["run", "grazing-mars", "--out", str(tmp_path / "x.h5"), "--set", "angle=0"]) == 2
    assert "angle" in capsys.readouterr().err


@pytest.mark.validation
@pytest.mark.slow
def test_float32_forward_mode_is_finite_and_agrees_with_float64():
    """Planetary masses overflow float32 in a quotient's JVP unless the step divides by the
    reciprocal; this guards it."""
    vals = {}
    for dtype in ("float32", "float64"):
        cfg = CFG.replace(mpm_duration=15.0, dtype=dtype)
        base = cfg.nominal()
        dp = jax.tree.map(jnp.zeros_like, base)
        dp = eqx.tree_at(lambda q: q.angle, dp, jnp.asarray(1.0))
        _, t = jax.jit(
            lambda p, d: jax.jvp(
                lambda q: jaxmpm.simulate(q, cfg, mode=jaxmpm.ForwardMode()).trench.soft_volume,
                (p,),
                (d,),
            )
        )(base, dp)
        vals[dtype] = float(t)
    assert np.isfinite(vals["float32"])
    # float32 round-off through 15 s of contact: measured 3e-7 relative
    np.testing.assert_allclose(vals["float32"], vals["float64"], rtol=1e-4)


def test_plot_refuses_an_unwritable_directory_in_one_line(tmp_path, capsys):
    run = tmp_path / "o.h5"
    assert (
        main(
            [
                "run",
                "orbits",
                "--out",
                str(run),
                "--set",
                "count=8",
                "--set",
                "t_end=100",
                "--quiet",
            ]
        )
        == 0
    )
    capsys.readouterr()
    not_a_dir = tmp_path / "file.txt"
    not_a_dir.write_text("x")
    for out in (str(not_a_dir), "/proc/jaxmpm-plots"):
        assert main(["plot", str(run), "--out", out]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--out" in err[0]
    assert main(["plot", str(tmp_path / "missing.h5"), "--out", str(tmp_path / "p")]) == 2
    assert not (tmp_path / "p").exists()


@pytest.mark.validation
@pytest.mark.slow
def test_sigkill_at_random_points_then_resume_matches_an_uninterrupted_run(tmp_path, capsys):
    """The run killed with SIGKILL at random moments (seeded) while it writes chunks and
    checkpoints, then ``--resume``: every resumed run ends bit for bit like one never
    interrupted (the checkpoint alternates between two slots, each named only once
    complete, and a resume drops rows written after it)."""
    import random
    import subprocess
    import sys
    import time

    sets = [a for s in [*SMALL_SETS, "frames=12"] for a in ("--set", s)]
    full = tmp_path / "full.h5"
    assert main(["run", "grazing-mars", "--out", str(full), *sets, "--quiet"]) == 0
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    killed = 0
    for trial in range(4):
        part = tmp_path / f"part{trial}.h5"
        proc = subprocess.Popen(
            [sys.executable, "-m", "jaxmpm", "run", "grazing-mars", "--out", str(part)]
            + [*sets, "--quiet"],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        while not part.exists() and proc.poll() is None:
            time.sleep(0.01)
        time.sleep(random.Random(trial).uniform(0.0, 6.0))
        proc.kill()
        if proc.wait() == 0:  # it finished first: nothing to resume
            continue
        try:
            with h5py.File(part, "r") as f:
                if jaxmpm.io.latest_checkpoint(f) is None:  # killed before the first chunk
                    continue
        except OSError:  # killed while HDF5 was creating the file: nothing to resume
            continue
        killed += 1
        assert main(["run", "grazing-mars", "--out", str(part), "--resume", "--quiet"]) == 0
        with h5py.File(full) as a, h5py.File(part) as b:
            assert b.attrs["status"] == "complete"
            for key in ("outcome/trench/depth", "outcome/ejecta/r", "budget/mass_free"):
                assert np.array_equal(a[key][()], b[key][()]), (trial, key)
            assert np.array_equal(a["snapshots/x"][()], b["snapshots/x"][()]), trial
    assert killed >= 2, killed
    # stopped between a chunk's rows and its checkpoint: the resume drops those rows
    part = tmp_path / "between.h5"
    original, calls = jaxmpm.io.GrazingWriter.checkpoint, {"n": 0}

    def stops_before_the_third(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        original(self, *a, **k)

    jaxmpm.io.GrazingWriter.checkpoint = stops_before_the_third
    try:
        assert main(["run", "grazing-mars", "--out", str(part), *sets, "--quiet"]) == 130
    finally:
        jaxmpm.io.GrazingWriter.checkpoint = original
    with h5py.File(part, "r") as f:
        ahead = f["snapshots/x"].shape[0] - jaxmpm.io.latest_checkpoint(f).attrs["snapshots"]
        assert ahead == 1, ahead
    # plot on the unfinished file draws what it has and says that the outcome is missing
    capsys.readouterr()
    assert main(["plot", str(part), "--out", str(tmp_path / "png")]) == 0
    out, err = capsys.readouterr()
    assert "configuration.png" in out and "trench.png" not in out
    assert "is not complete (status: interrupted)" in err and "none of its outcome" in err
    assert main(["run", "grazing-mars", "--out", str(part), "--resume", "--quiet"]) == 0
    with h5py.File(full) as a, h5py.File(part) as b:
        for key in ("snapshots/x", "budget/mass_free", "outcome/trench/depth"):
            assert np.array_equal(a[key][()], b[key][()]), key


def test_the_smooth_surface_stays_finite_with_material_far_above_the_ground():
    """Patch particles still on the grid far above the ground (the jets of a heavy
    impactor: 10,000 km here) take no part in the smooth surface, which stays finite with
    finite gradients (their exponent ``exp(alt / T)`` would overflow, and ``0 * inf`` is
    NaN), and equals the map without them."""
    from jaxmpm.outcome._surface import smooth_surface

    p = jaxmpm.impact.patch(CFG)
    n = len(p.x)
    x = jnp.asarray(p.x)
    phase = jnp.zeros(n, jnp.int32)
    top = smooth_surface(CFG, x, phase, n)
    lifted = x.at[0, 2].add(1e7)
    got = smooth_surface(CFG, lifted, phase, n)
    assert bool(jnp.all(jnp.isfinite(got)))
    g = jax.grad(lambda y: smooth_surface(CFG, y, phase, n).sum())(lifted)
    assert bool(jnp.all(jnp.isfinite(g)))
    without = smooth_surface(CFG, x.at[0, 2].add(1e5), phase, n)  # above 3 spacings
    np.testing.assert_allclose(np.asarray(got), np.asarray(without), rtol=1e-12)
    assert not np.allclose(np.asarray(got), np.asarray(top))  # that particle counted before
