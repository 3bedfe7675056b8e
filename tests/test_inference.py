"""Inference: targets, losses, gradients, fitting with uncertainty, ensembles.

Runs on the reduced grazing configuration of helpers.CFG (600 patch particles), float64.
"""

import json
import math
import os
import subprocess
import sys

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import CFG, SMALL_SETS, datasets_without_units

import inference as inf
import jaxmpm
from inference._optimise import optimizer_for
from jaxmpm import ConfigError, orbits
from jaxmpm.constants import SI
from jaxmpm.gravity.capture import capture_weight

TRUTH = np.array([math.radians(10.0), 10e3, CFG.nominal_mass])
SHORT = CFG.replace(mpm_duration=15.0)  # gradient checks


def simulate(x, cfg=CFG, control=None):
    return jaxmpm.simulate(inf.with_values(cfg.nominal(), x), cfg, control=control)


@pytest.fixture(scope="module")
def truth_outcome():
    return jax.jit(simulate)(TRUTH)


@pytest.fixture(scope="module")
def short_target():
    """The trench of ``SHORT`` at ``TRUTH`` as a target (the gradient checks' reduced run)."""
    control = jaxmpm.control_run(SHORT)
    out = jax.jit(lambda x: simulate(x, SHORT, control))(TRUTH)
    return inf.Target(trench=inf.from_profiles(inf.profiles(out.trench, SHORT)))


@pytest.fixture(scope="module")
def synthetic(truth_outcome):
    prof = inf.profiles(truth_outcome.trench, CFG)
    return inf.Target(trench=inf.from_profiles(prof), name="synthetic")


# ---------------------------------------------------------------------------- targets
def test_valles_target_narrow_ends_wide_middle():
    t = inf.valles_marineris()
    assert t.length == 4.0e6 and t.extent() == 4.0e6
    mid = t.width[(t.s > 0.35 * t.length) & (t.s < 0.65 * t.length)]
    assert mid.max() == 600e3 and t.width[0] <= 200e3 and t.width[-1] <= 200e3
    assert t.depth.max() == 11e3 and 0.4 < t.s[np.argmax(t.depth)] / t.length < 0.6
    # continuous: zero just beyond the ends, the end values at the ends
    w, d = t.at(jnp.asarray([-1e6, 0.0, 2e6, 4e6, 5e6]))
    np.testing.assert_allclose(w, [0, 100e3, np.interp(2e6, t.s, t.width), 100e3, 0])
    assert inf.named("valles", 0.1).trench.length == pytest.approx(4e5)
    with pytest.raises(ConfigError, match="target = 'mars'"):
        inf.named("mars")


# ------------------------------------------------------------------------------ losses
@pytest.mark.slow
def test_trench_loss_is_zero_on_its_own_target(truth_outcome, synthetic):
    loss = float(inf.loss(truth_outcome, CFG, synthetic))
    assert loss < 1e-28


@pytest.mark.slow
def test_trench_loss_gradients_are_finite_everywhere(truth_outcome):
    """Through the depth map: on the simulated one, an empty one, a flat one, and one with a
    net raised surface (in each row one column 0.2 thresholds deep, the others raised by 0.5:
    positive width, negative soft depth, a negative volume, which gave a NaN loss in a fit),
    against the (scaled) Valles target."""
    tgt = inf.named("valles", 0.1).trench
    tr = truth_outcome.trench

    def f(depth):
        p = inf.profiles(tr._replace(smooth_depth=depth), CFG)
        r = inf.trench_residuals(p, tgt)
        return jnp.sum(r * r)

    from jaxmpm.outcome import trench_threshold as threshold

    thr = threshold(CFG)
    raised = jnp.full_like(tr.smooth_depth, -0.5 * thr).at[:, 0].set(0.2 * thr)
    p = inf.profiles(tr._replace(smooth_depth=raised), CFG)
    assert float(jnp.sum(p.width * p.depth)) < 0 < float(jnp.sum(p.width))
    for depth in (
        tr.smooth_depth,
        jnp.zeros_like(tr.smooth_depth),
        jnp.full_like(tr.smooth_depth, 5e3),
        raised,
    ):
        v, g = jax.value_and_grad(f)(depth)
        assert np.isfinite(float(v)) and np.all(np.isfinite(np.asarray(g)))


def _moon_states(target, n_each=3):
    rs, vs = [], []
    for k, m in enumerate(target.moons):
        for j in range(n_each):
            r, v = orbits.from_classical(
                m.a, m.e, m.i, 0.3 * j, 0.7 * k, 1.1 * j + 0.2, SI["mars_gm"]
            )
            rs.append(r)
            vs.append(v)
    return jnp.stack(rs), jnp.stack(vs)


def test_orbit_loss_is_zero_on_its_own_target():
    raw = inf.phobos_deimos("raw")
    r, v = _moon_states(raw)
    n = r.shape[0]
    mass = jnp.full(n, raw.mass / n)
    res = inf.orbit_residuals(r, v, jnp.ones(n), mass, raw)
    assert float(jnp.sum(res * res)) < 1e-18  # rv -> elements round trip: 1e-10
    # equivalent elements: a_eq = a for circular orbits
    circ = inf.OrbitTarget(moons=tuple(m._replace(e=0.0) for m in raw.moons))
    r, v = _moon_states(circ)
    res = inf.orbit_residuals(r, v, jnp.ones(n), mass, circ)
    assert float(jnp.sum(res * res)) < 1e-18
    # off target, the loss is positive and grows with the mismatch
    res2 = inf.orbit_residuals(r * 1.1, v, jnp.ones(n), mass, circ)
    assert float(jnp.sum(res2 * res2)) > 1e-3


@pytest.mark.slow
def test_orbit_loss_gradients_finite_and_match_finite_differences():
    tgt = inf.phobos_deimos()
    r, v = _moon_states(tgt)
    # add an unbound, a parabolic, a grid particle (weight 0) and a surface-grazing one
    mu, R = SI["mars_gm"], SI["mars_radius"]
    extra_r = jnp.asarray([[2 * R, 0, 0], [2 * R, 0, 0], [0, R, 0], [R, 0, 0]])
    extra_v = jnp.asarray(
        [[0, 1e4, 0], [0, math.sqrt(2 * mu / (2 * R)), 0], [0, 0, 0], [0, 3.0e3, 100.0]]
    )
    r, v = jnp.concatenate([r * 1.05, extra_r]), jnp.concatenate([v, extra_v])
    mass = jnp.full(r.shape[0], 1e15)
    weight = jax.vmap(capture_weight)(r, v)

    def f(v):
        w = jax.vmap(capture_weight)(r, v)
        res = inf.orbit_residuals(r, v, w, mass, tgt)
        return jnp.sum(res * res)

    g = jax.grad(f)(v)
    assert np.all(np.isfinite(np.asarray(g)))
    assert float(jnp.sum(weight[:6])) > 5  # the moon-like states count
    h = 1e-3  # m/s
    for k in (0, 4):
        e = jnp.zeros_like(v).at[k, 1].set(h)
        fd = (float(f(v + e)) - float(f(v - e))) / (2 * h)
        np.testing.assert_allclose(float(g[k, 1]), fd, rtol=1e-5)
    # nothing captured: only the mass term, gradient zero and finite
    g0 = jax.grad(
        lambda v: jnp.sum(inf.orbit_residuals(r, v, jnp.zeros(r.shape[0]), mass, tgt) ** 2)
    )(v)
    assert np.all(np.asarray(g0) == 0)


# --------------------------------------------------------------------------- gradients
@pytest.mark.validation
@pytest.mark.slow
def test_forward_reverse_and_finite_differences_agree(short_target):
    """d loss / d(angle, speed, mass) through simulate, float64, a reduced config: forward
    mode (jacfwd), reverse mode (grad) and central differences."""
    cfg, tgt = SHORT, short_target
    x0 = TRUTH * np.array([1.15, 1.05, 1.2])
    tf = inf.Transform(mass_scale=cfg.nominal_mass)
    u0 = jnp.asarray(tf.unbounded(x0))
    fwd = jax.jit(jax.grad(inf.objective(tgt, cfg, cfg.nominal(), tf, mode="forward")))
    rev = jax.jit(jax.grad(inf.objective(tgt, cfg, cfg.nominal(), tf, mode="reverse")))
    value = jax.jit(inf.objective(tgt, cfg, cfg.nominal(), tf))
    gf, gr = np.asarray(fwd(u0)), np.asarray(rev(u0))
    assert np.all(np.isfinite(gf)) and np.all(np.abs(gf) > 0)
    np.testing.assert_allclose(gr, gf, rtol=1e-8)
    for k, h in enumerate((1e-4, 1e-4, 1e-4)):
        e = jnp.zeros(3).at[k].set(h)
        fd = (float(value(u0 + e)) - float(value(u0 - e))) / (2 * h)
        np.testing.assert_allclose(gf[k], fd, rtol=2e-4)  # truncation O(h^2); measured 1e-6


# ----------------------------------------------------------------------------- fitting
def test_bounds_transform_round_trip_and_refusals():
    tf = inf.Transform(mass_scale=1e18)
    for x in ([0.1, 6e3, 3e17], [1.5, 2e4, 1e19]):
        np.testing.assert_allclose(np.asarray(tf.physical(tf.unbounded(x))), x, rtol=1e-10)
    for bad, match in (
        ([0.0, 6e3, 1e18], "angle = 0.0"),
        ([0.1, 4e3, 1e18], "speed = 4000.0"),
        ([0.1, 6e3, -1.0], "mass = -1.0"),
    ):
        with pytest.raises(ConfigError, match=match):
            tf.unbounded(bad)


@pytest.mark.validation
@pytest.mark.slow
def test_fit_recovers_synthetic_parameters(synthetic, tmp_path):
    """From (14 deg, 11.5 km/s, 1.6 x mass): the angle comes back within 0.5 deg and the
    kinetic energy within 6% (measured: 0.29 deg, 5.5%, loss 2.2 -> 3.5e-4 in 60 Adam
    steps, 0.21 deg and 3.5% in 150: with the patch at rest the trench pins the energy
    less sharply than when the patch sank under its own weight, 0.4% then); mass and
    speed singly are degenerate in a trench (they trade at fixed energy).  With the speed
    known, the mass comes back within 5%."""
    start = np.array([math.radians(14.0), 11.5e3, 1.6 * CFG.nominal_mass])
    out = tmp_path / "fit.h5"
    res = inf.fit(
        synthetic, CFG, [start], steps=60, learning_rate=0.1, out=str(out), progress=False
    )
    x = inf.as_vector(res.params)
    assert abs(math.degrees(x[0] - TRUTH[0])) < 0.5
    energy = lambda x: 0.5 * x[2] * x[1] ** 2  # noqa: E731
    assert abs(energy(x) / energy(TRUTH) - 1) < 0.06
    assert res.loss < 1e-2 * res.history[0]["loss"][0]
    with h5py.File(out) as f:
        assert f.attrs["kind"] == "fit" and f["starts/0/loss"].shape == (60,)
        assert f["starts/0/x"].shape == (60, 3) and np.all(np.isfinite(f["starts/0/grad"][...]))
        np.testing.assert_allclose(f["best/x"][...], x)
    # speed known: angle and mass
    start2 = np.array([math.radians(14.0), TRUTH[1], 1.6 * CFG.nominal_mass])
    res2 = inf.fit(
        synthetic,
        CFG,
        [start2],
        steps=30,
        learning_rate=0.1,
        free=("angle", "mass"),
        progress=False,
    )
    x2 = inf.as_vector(res2.params)
    assert x2[1] == TRUTH[1]
    assert abs(math.degrees(x2[0] - TRUTH[0])) < 0.5
    assert abs(x2[2] / TRUTH[2] - 1) < 0.05


@pytest.mark.slow
def test_fit_refuses_bad_input_before_compiling(synthetic):
    for kw, match in (
        (dict(optimizer="sgd"), "optimizer = 'sgd'"),
        (dict(steps=0), "steps = 0"),
        (dict(learning_rate=-1.0), "learning_rate = -1.0"),
        (dict(clip=float("nan")), "clip = nan"),
        (dict(optimizer="lbfgs", learning_rate=0.1), "learning_rate = 0.1 .*left"),
        (dict(optimizer="lbfgs", clip=1.0), "clip = 1.0 .*left"),
        (dict(free=("depth",)), "free = "),
        (dict(mode="central"), "mode = "),
    ):
        with pytest.raises(ConfigError, match=match):
            inf.fit(synthetic, CFG, [TRUTH], progress=False, **kw)
    with pytest.raises(ConfigError, match="does not fit the patch"):
        inf.fit(inf.named("valles"), CFG, [TRUTH], progress=False)
    for target, kw, match in (
        (inf.Target(), {}, "target = "),
        (inf.named("valles", 1e-9), {}, "shorter than two"),
        (synthetic, {"starts": [(0.2, 1e4)]}, "start 0 = "),
        (synthetic, {"out": "/nonexistent/fit.h5"}, "out = "),
    ):
        with pytest.raises(ConfigError, match=match):
            inf.fit(target, CFG, kw.pop("starts", [TRUTH]), progress=False, **kw)
    for scale, match in ((float("inf"), "scale = inf"), (0.0, "scale = 0")):
        with pytest.raises(ConfigError, match=match):
            inf.named("valles", scale)
    with pytest.raises(ConfigError, match="Valles trench only"):
        inf.named("phobos-deimos", 0.5)


@pytest.mark.validation
@pytest.mark.slow
def test_lbfgs_and_nonfinite_guard(short_target, tmp_path):
    cfg, tgt = SHORT, short_target
    start = TRUTH * np.array([1.3, 1.0, 1.0])
    res = inf.fit(
        tgt,
        cfg,
        [start],
        steps=3,
        optimizer="lbfgs",
        free=("angle",),
        progress=False,
        out=str(tmp_path / "lbfgs.h5"),
    )
    with h5py.File(tmp_path / "lbfgs.h5") as f:  # no Adam settings recorded for L-BFGS
        assert f.attrs["optimizer"] == "lbfgs" and "learning_rate" not in f.attrs
        assert "clip" not in f.attrs and f["starts/0/loss"].shape == (3,)
    loss = res.history[0]["loss"]
    assert np.all(np.diff(loss) < 0), loss  # the Armijo line search only accepts decreases
    assert loss[-1] < 0.5 * loss[0], loss
    # apply_if_finite: a NaN gradient leaves the parameters where they are
    opt = optimizer_for("adam", 0.1, 1.0, 10)
    u = jnp.ones(3)
    with jax.numpy_dtype_promotion("standard"):  # optax's counters (see inference.fit)
        state = opt.init(u)
        upd, state = opt.update(jnp.asarray([jnp.nan, 1.0, 1.0]), state, u)
    np.testing.assert_array_equal(np.asarray(upd), 0.0)


def test_a_step_into_a_failing_region_is_halved_back_then_the_start_stops():
    """The simulation is deterministic, so a skipped step at a non-finite point would meet
    it again: the step is halved back towards the last finite point, and after
    fit.HALVINGS halvings in a row the start stops with a warning, its best iteration
    standing.  Here the loss (u - 3)^2 is NaN from u = 1.5 on, and Adam (step ~1) walks
    into it."""
    from inference._optimise import HALVINGS, compiled, iterate

    f = lambda u: jnp.where(u[0] < 1.5, (u[0] - 3.0) ** 2, jnp.nan)  # noqa: E731
    opt = optimizer_for("adam", 1.0, 10.0, 20)
    vg, update = compiled(f, opt, "adam")
    with pytest.warns(RuntimeWarning, match=f"not finite at iteration .* halved {HALVINGS} times"):
        rows, best = iterate(
            vg,
            update,
            opt,
            np.zeros(1),
            20,
            0.0,
            np.asarray,
            lambda u, g: np.asarray(g),
            None,
            None,
            lambda v, x: {"loss": f"{v:.3g}"},
        )
    x, loss = rows["x"][:, 0], rows["loss"]
    assert np.isnan(loss[-1]) and len(loss) < 20
    finite = np.isfinite(loss)
    # every point after a non-finite one is halfway back to the last finite point
    for k in np.flatnonzero(~finite[:-1]):
        last = x[:k][finite[:k]][-1]
        assert x[k + 1] == last + 0.5 * (x[k] - last), k
    assert np.all(np.isnan(loss[-1 - HALVINGS :]))  # stopped after HALVINGS halvings
    assert best[0] == loss[finite].min() and best[1][0] == x[finite][np.argmin(loss[finite])]
    # NaN at the start: nothing to go back to
    with pytest.warns(RuntimeWarning, match="iteration 1"):
        rows, best = iterate(
            vg,
            update,
            opt,
            np.full(1, 2.0),
            20,
            0.0,
            np.asarray,
            lambda u, g: np.asarray(g),
            None,
            None,
            lambda v, x: {},
        )
    assert len(rows["loss"]) == 1 and best[1] is None


def test_perturbed_starts_move_only_the_free_parameters():
    starts = inf.perturbed_starts(TRUTH, 4, free=("angle",))
    assert len(starts) == 4 and np.all(starts[0] == TRUTH)
    for s in starts[1:]:
        assert s[0] != TRUTH[0] and s[1] == TRUTH[1] and s[2] == TRUTH[2]
    assert all(np.all(s != TRUTH) for s in inf.perturbed_starts(TRUTH, 3)[1:])
    assert inf.perturbed_starts(TRUTH, 2, free="mass")[1][0] == TRUTH[0]
    with pytest.raises(ConfigError, match="free = "):
        inf.perturbed_starts(TRUTH, 2, free=())


# ------------------------------------------------------------------------- uncertainty
def test_gauss_newton_with_fewer_residuals_than_parameters_and_a_nan():
    cov = inf.gauss_newton(np.array([[1.0, 2.0, 3.0]]))  # one residual: nothing determined
    assert np.all(np.isinf(np.diag(cov)))
    with pytest.raises(FloatingPointError, match="not finite"):
        inf.gauss_newton(np.array([[1.0, np.nan], [0.0, 1.0]]))


def test_gauss_newton_is_exact_for_a_linear_model():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(50, 3))
    sigma = 0.3
    np.testing.assert_allclose(
        inf.gauss_newton(X, sigma), sigma**2 * np.linalg.inv(X.T @ X), rtol=1e-10
    )


def test_gauss_newton_is_exact_for_badly_scaled_columns_and_flags_undetermined_ones():
    """Columns in different units (a speed in m/s next to an angle in rad) with a near
    degeneracy: J^T J's condition number 1.5e14, past a pseudo-inverse's cut-off, which gave
    the weak direction a variance 1e-22 of the true one; from the column-scaled SVD the
    covariance is the exact inverse (3.4e-10 measured).  A direction the residuals do not
    see at all gets an infinite variance, never a zero one."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=(50, 3))
    X[:, 2] = X[:, 1] + 1e-3 * rng.normal(size=50)
    J = X * np.array([1.0, 1e-4, 1.0])
    exact = np.linalg.inv(J.T @ J)
    assert np.linalg.cond(J.T @ J) > 1e14
    np.testing.assert_allclose(inf.gauss_newton(J), exact, rtol=1e-8)
    J[:, 2] = 0.0  # the third parameter changes nothing
    cov = inf.gauss_newton(J)
    assert cov[2, 2] == np.inf and np.isnan(cov[0, 2])
    np.testing.assert_allclose(cov[:2, :2], np.linalg.inv(J[:, :2].T @ J[:, :2]), rtol=1e-8)
    assert np.all(np.isinf(np.diag(inf.gauss_newton(np.zeros((4, 3))))))


@pytest.mark.validation
@pytest.mark.slow
def test_laplace_jacobian_matches_finite_differences_and_shows_a_degeneracy(synthetic):
    """The Laplace covariance is ``(J^T J)^-1`` (exact for linear models, above) of the
    forward-mode residual Jacobian J, here checked column by column against central
    differences of the residuals in (angle, speed, ln mass).  (A Hessian check is not
    possible: plastic yield makes the outcome piecewise smooth, so gradients jump.  The
    point is off the exact truth by 0.1%: there the aligned bins sit on the synthetic
    target's knots, where its piecewise-linear profile has a kink.)  The correlations are
    the covariance's; at this resolution, with the patch at rest, angle and mass correlate
    by -0.21 (measured; -0.96 while the patch sank under its own weight and the trench
    mixed that sinking in)."""
    x = TRUTH * np.array([1.001, 0.999, 1.002])
    lap = inf.laplace(synthetic, CFG, x, sigma=0.05)
    assert np.all(np.isfinite(lap.covariance)) and np.all(lap.std > 0)
    res = jax.jit(inf.residual_fn(synthetic, CFG, CFG.nominal(), mode="reverse"))
    y0 = np.array([x[0], x[1], math.log(x[2])])
    phys = lambda y: np.array([y[0], y[1], math.exp(y[2])])  # noqa: E731
    hs = 1e-6 * np.array([x[0], x[1], 1.0])
    for k, (h, e) in enumerate(zip(hs, np.eye(3))):
        fd = (np.asarray(res(phys(y0 + h * e))) - np.asarray(res(phys(y0 - h * e)))) / (
            2 * h * lap.sigma
        )
        col = lap.jacobian[:, k]
        assert np.linalg.norm(fd - col) < 1e-3 * np.linalg.norm(col), k  # measured 1e-4
    c = lap.correlation
    d = np.sqrt(np.diag(lap.covariance))  # in (angle, speed, ln mass), as the covariance
    np.testing.assert_allclose(c, lap.covariance / np.outer(d, d), rtol=1e-12, atol=1e-15)
    assert np.all(np.abs(c[np.triu_indices(3, 1)]) < 1)
    assert "correlation" in lap.table()
    # with the speed held fixed (a fit with free=("angle", "mass")): the covariance of the
    # other two alone, from the same Jacobian's columns (compiled once: cached)
    from inference.uncertainty import _jacobian_fn

    hits = _jacobian_fn.cache_info().hits
    held = inf.laplace(synthetic, CFG, x, sigma=0.05, free=("angle", "mass"))
    assert _jacobian_fn.cache_info().hits == hits + 1
    np.testing.assert_allclose(held.jacobian, lap.jacobian[:, [0, 2]], rtol=1e-12)
    np.testing.assert_allclose(
        held.covariance[np.ix_([0, 2], [0, 2])],
        inf.gauss_newton(lap.jacobian[:, [0, 2]]),
        rtol=1e-12,
    )
    assert held.std[1] == 0 and np.all(held.covariance[1] == 0)
    assert np.all(np.isnan(held.correlation[1])) and np.all(np.isnan(held.correlation[:, 1]))
    lines = held.table().splitlines()
    assert held.free == ("angle", "mass") and lines[1].endswith("(held fixed)")
    assert "held fixed" not in lines[0] + lines[2]
    for kw, match in (
        ({"sigma": 0.0}, "sigma"),
        ({"free": ("depth",)}, "free"),
        ({"x": TRUTH[:2]}, "x = "),
        ({"x": TRUTH * [1, 1, 0]}, "x = "),
    ):
        with pytest.raises(ConfigError, match=match):
            inf.laplace(synthetic, CFG, kw.pop("x", x), **kw)


@pytest.mark.validation
@pytest.mark.slow
def test_landscape_slice_is_the_loss_and_compiles_once(truth_outcome, synthetic, tmp_path):
    """A 3 x 3 slice in (angle, mass) about the truth: zero at the centre (the loss on its
    own target) and each point the loss of its own run, to round-off: the batched program is
    another compilation of the same float64 run, and the plastic MPM phase amplifies the
    different rounding to 1e-9 in the residuals (measured: a loss of 1.1e-18 at the centre,
    where the run that made the target gives 0, and 1.1e-8 relative at a corner, so the
    tolerance is 1e-7); a second slice about another point reuses the compiled ensemble."""
    from inference.ensemble import _compiled

    sl = inf.landscape(synthetic, CFG, TRUTH, axes=(0, 2), spans=(0.1, 0.2), n=3)
    assert sl.loss.shape == (3, 3) and sl.axes == (0, 2)
    np.testing.assert_allclose(sl.values[0], TRUTH[0] * np.array([0.9, 1.0, 1.1]))
    assert sl.loss[1, 1] < 1e-15 and np.all(np.delete(sl.loss.ravel(), 4) > 1e-6)
    x = TRUTH * np.array([0.9, 1.0, 0.8])
    one = float(inf.loss(jax.jit(simulate)(x), CFG, synthetic))
    np.testing.assert_allclose(sl.loss[0, 0], one, rtol=1e-7)
    misses = _compiled.cache_info().misses
    sl2 = inf.landscape(synthetic, CFG, x, axes=(0, 2), spans=(0.1, 0.2), n=3)
    assert _compiled.cache_info().misses == misses
    np.testing.assert_allclose(sl2.loss[1, 1], one, rtol=1e-7)
    assert os.path.getsize(inf.plot_slice(sl, str(tmp_path / "slice.png"), truth=TRUTH)) > 1000
    from inference.uncertainty import slice_axes

    assert [
        slice_axes(f)
        for f in (("angle", "speed", "mass"), ("angle",), ("mass",), ("angle", "mass"))
    ] == [(1, 2), (0, 1), (1, 2), (0, 2)]
    for kw, match in (
        ({"axes": (1, 1)}, "axes"),
        ({"axes": (0, 3)}, "axes"),
        ({"spans": (0.1, 1.0)}, "spans"),
        ({"n": 1}, "n = 1"),
    ):
        with pytest.raises(ConfigError, match=match):
            inf.landscape(synthetic, CFG, TRUTH, **kw)


# --------------------------------------------------------------------------- ensembles
def test_isotropic_angles_follow_sin_squared():
    n = 20000
    a = np.sort(np.asarray(inf.isotropic_angles(jax.random.key(0), n)))
    cdf = np.arange(1, n + 1) / n
    ks = np.max(np.abs(cdf - np.sin(a) ** 2))
    assert ks < 1.63 / math.sqrt(n)  # Kolmogorov-Smirnov at the 1% level
    assert abs(np.median(np.degrees(a)) - 45.0) < 1.0  # P(theta < 45 deg) = 1/2


def test_ensemble_refuses_bad_rows():
    with pytest.raises(ConfigError, match="chunk = 0"):
        inf.ensemble([TRUTH], CFG, chunk=0)
    with pytest.raises(ConfigError, match="batch row 1"):
        inf.ensemble([TRUTH, [2.0, 1e4, 1e18]], CFG)
    with pytest.raises(ConfigError, match="batch shape"):
        inf.ensemble(np.zeros((2, 2)), CFG)
    with pytest.raises(ConfigError, match="out = "):  # before anything runs
        inf.ensemble([TRUTH], CFG, out="/nonexistent/ens.h5")
    key = jax.random.key(0)
    for call, match in (
        (lambda: inf.isotropic_angles(key, -1), "n = -1"),
        (lambda: inf.random(key, 0), "n = 0"),
        (lambda: inf.random(key, 4, speed=(15e3, 6e3)), "speed = "),
        (lambda: inf.random(key, 4, mass=(-1.0, 1e19)), "mass = "),
    ):
        with pytest.raises(ConfigError, match=match):
            call()


SHARDED = r"""
import json, sys, math, dataclasses
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
sys.path.insert(0, {tests!r})
import inference as inf
from helpers import CFG
import jaxmpm
cfg = CFG.replace(mpm_duration=15.0)
xs = np.array([[math.radians(a), v, CFG.nominal_mass]
               for a, v in ((10, 9e3), (30, 1e4), (60, 11e3))])
res = inf.ensemble(xs, cfg, out={out!r})  # one member after another on each device
vm = inf.ensemble(xs, cfg, chunk=None)  # each device's share vmapped
control = jaxmpm.control_run(cfg)
run = jax.jit(lambda x: jaxmpm.simulate(inf.with_values(cfg.nominal(), x), cfg, control=control)
              .trench.volume)
one = [float(run(x)) for x in xs]  # one program, run member by member
print(json.dumps({{"devices": jax.device_count(), "batched": res.trench_volume.tolist(),
                  "vmapped": vm.trench_volume.tolist(), "loop": one}}))
"""


@pytest.mark.validation
@pytest.mark.slow
def test_ensemble_sharded_over_two_cpu_devices_equals_a_loop(tmp_path):
    out = tmp_path / "ens.h5"
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_ENABLE_X64="1")
    code = SHARDED.format(tests=os.path.dirname(__file__), out=str(out))
    p = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600
    )
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert r["devices"] == 2
    # batching reorders float64 reductions: 1e-10 measured (test_grazing: vmap == loop)
    np.testing.assert_allclose(r["batched"], r["loop"], rtol=1e-8)
    np.testing.assert_allclose(r["vmapped"], r["loop"], rtol=1e-8)
    xs, summ = inf.ensemble_read(str(out))
    assert xs.shape == (3, 3) and summ.trench_volume.shape == (3,)
    files = inf.ensemble_plot(xs, summ, tmp_path / "plots")
    assert [os.path.basename(f) for f in files] == ["ensemble_trench.png", "ensemble_capture.png"]
    assert all(os.path.getsize(f) > 1000 for f in files)


# -------------------------------------------------------------------------------- CLI
@pytest.mark.validation
@pytest.mark.slow
def test_cli_fit_to_a_run_file_then_info_and_plot(tmp_path, capsys):
    """A synthetic recovery from the command line: run, fit its trench from 13 deg,
    info, plot; fit-properties of the same trench; and bad input exits 2 with one line."""
    from jaxmpm.cli import main

    sets = [a for s in SMALL_SETS if not s.startswith("mpm_duration") for a in ("--set", s)]
    sets += ["--set", "mpm_duration=15"]
    run, fit = str(tmp_path / "run.h5"), str(tmp_path / "fit.h5")
    assert main(["run", "grazing-mars", "--out", run, "--quiet", *sets]) == 0
    # the run's configuration is the fit's (from its file): only the start is set
    assert (
        main(
            [
                "fit",
                run,
                "--out",
                fit,
                "--steps",
                "3",
                "--quiet",
                "--set",
                "angle=13",
                "--slice",
                "3",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["info", fit]) == 0
    text = capsys.readouterr().out
    assert "start 1:     3 iterations" in text and "laplace:" in text and "best:" in text
    assert main(["plot", fit, "--out", str(tmp_path / "plots")]) == 0
    assert os.path.getsize(tmp_path / "plots" / "fit_paths.png") > 1000
    with h5py.File(fit) as f:
        loss = f["starts/0/loss"][...]
        assert loss.shape == (3,) and loss[-1] < loss[0]
        assert f["laplace/covariance"].shape == (3, 3)
        assert list(f.attrs["free"]) == ["angle", "speed", "mass"]
        assert f.attrs["learning_rate"] == 0.1 and f["slice/loss"].shape == (3, 3)
        assert list(f["best/x"].attrs["units"]) == ["rad", "m/s", "kg"]
        assert list(f["laplace/std"].attrs["units"]) == ["rad", "m/s", "kg"]
        assert list(f["starts/0/grad"].attrs["units"]) == ["1 / rad", "s / m", "1 / kg"]
        assert f["slice/values0"].attrs["units"] == "m/s"  # the slice in speed and mass
        assert f["slice/values1"].attrs["units"] == "kg" and f["slice/loss"].attrs["units"] == "1"
    assert datasets_without_units(fit) == []
    # the best trench against the target's, and the target run's own impact as the truth
    assert os.path.getsize(tmp_path / "plots" / "fit_trench.png") > 1000
    with h5py.File(fit) as f:
        truth = f["target"].attrs["truth"]
        np.testing.assert_allclose(truth[:2], [math.radians(10.0), 10e3])  # the run's
        assert list(f["target"].attrs["truth_units"]) == ["rad", "m/s", "kg"]
        best, target = f["best/trench"], f["target/trench"]
        assert best["width"].shape == target["width"].shape == best["s"].shape
        assert best["smooth_depth"].shape == (len(best["s_centres"]), len(best["w_centres"]))
        assert np.max(best["depth"][()]) > 0 and np.max(target["depth"][()]) > 0
        # aligned as the loss aligns them: the area centroids together
        w, s = best["width"][()], best["s"][()]
        np.testing.assert_allclose(
            np.sum(s * w) / np.sum(w),
            inf.losses.from_profiles(
                inf.losses.Profiles(target["s"][()], target["width"][()], target["depth"][()], 1.0)
            ).centroid(),
            rtol=1e-6,
        )
        fig = jaxmpm.plot.fit_trench_figure(f)
    ax, aw, ad = fig.axes[:3]
    assert ax.get_aspect() == 1.0  # the map to scale
    assert ax.get_ylabel() == "across track [km]" and "[km]" in ad.get_xlabel()
    assert (aw.get_ylabel(), ad.get_ylabel()) == ("width [km]", "depth [km]")
    assert ad.yaxis_inverted()  # deeper below
    assert [t.get_text() for t in aw.get_legend().get_texts()] == ["target", "model (best)"]
    # the material side: the topsoil's thickness fitted to the same trench from 13 deg
    props = str(tmp_path / "props.h5")
    assert (
        main(
            [
                "fit-properties",
                run,
                "--free",
                "layers:topsoil",
                "--out",
                props,
                "--steps",
                "2",
                "--quiet",
                "--set",
                "angle=13",
            ]
        )
        == 0
    )
    assert "best: loss" in capsys.readouterr().out
    with h5py.File(props) as f:
        assert f.attrs["kind"] == "fit-properties"
        assert list(f.attrs["parameter_names"]) == ["layers:topsoil"]
        assert list(f.attrs["free"]) == ["layers:topsoil"] and f.attrs["target_scale"] == 1.0
        loss, grad = f["starts/0/loss"][...], f["starts/0/grad"][...]
        assert loss.shape == (2,) and loss[1] < loss[0] and np.all(np.isfinite(grad))
    assert datasets_without_units(props) == []
    for argv, match in (
        (["fit", "mars", "--out", fit], "TARGET = 'mars'"),
        (["fit-properties", run, "--out", props, "--free", "layers"], "--free"),
        (["fit-properties", run, "--out", props, "--free", "layers:mantle"], "'mantle'"),
        (["fit-properties", run, "--out", props, "--free", "density:basalt"], "ImpactParams"),
        (["fit", "valles", "--out", fit, "--optimizer", "sgd"], "--optimizer"),
        (["fit", "valles", "--out", fit, "--set", "angle=95"], "angle"),
        (["fit", run, "--out", fit, "--target-scale", "2"], "run file"),
        (["fit", "phobos-deimos", "--out", fit, "--target-scale", "2"], "--target-scale = 2.0"),
        (["fit", run, "--out", run], "TARGET run file"),
        (["fit", "valles", "--out", fit, "--target-scale", "inf"], "--target-scale = inf"),
        (["fit", "valles", "--out", fit, "--slice", "4"], "odd"),
        (["fit", "valles", "--out", fit, "--optimizer", "lbfgs", "--lr", "1"], "--lr"),
        (["fit", run, "--out", fit, "--set", "spacing=50e3"], "bins"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert match in err and len(err.strip().splitlines()) == 1, err


def test_long_cli_jobs_end_in_one_line_when_interrupted_or_failing(capsys, tmp_path, monkeypatch):
    """Ctrl-C (or SIGTERM) during a fit or run: status 130; a failure: status 1; one line
    saying what the file keeps (or that none was written), never a traceback; bad input
    still reaches main (status 2)."""
    from jaxmpm.cli._common import guarded

    assert guarded(_raise(KeyboardInterrupt), str(tmp_path / "none.h5"), "all") == 130
    assert capsys.readouterr().err == (
        f"jaxmpm: interrupted; nothing was written to {tmp_path / 'none.h5'}\n"
    )
    monkeypatch.chdir(tmp_path)
    open("fit.h5", "w").close()  # not yet a readable file: it keeps nothing
    assert guarded(_raise(KeyboardInterrupt), "fit.h5", "every finished iteration") == 130
    assert capsys.readouterr().err == "jaxmpm: interrupted; fit.h5 has no finished iteration\n"
    with h5py.File("fit.h5", "w") as f:  # one iteration written
        f.create_dataset("starts/0/loss", data=[1.0])

    def interrupted():
        raise KeyboardInterrupt

    def failing():
        raise FloatingPointError("every iteration gave a non-finite loss\nmore detail")

    def bad():
        raise ConfigError("x = 1 is invalid")

    assert guarded(interrupted, "fit.h5", "every finished iteration") == 130
    assert capsys.readouterr().err == (
        "jaxmpm: interrupted; fit.h5 keeps every finished iteration\n"
    )
    assert guarded(failing, "fit.h5", "every finished iteration") == 1
    err = capsys.readouterr().err
    assert err.startswith("jaxmpm: failed: every iteration") and len(err.splitlines()) == 1
    with pytest.raises(ConfigError):
        guarded(bad, "fit.h5", "")
    assert guarded(lambda: 0, "fit.h5", "") == 0

    def warns():
        import warnings

        warnings.warn("fit start 1: the loss is not finite", RuntimeWarning)
        return 0

    capsys.readouterr()
    assert guarded(warns, "fit.h5", "") == 0
    assert capsys.readouterr().err == "jaxmpm: warning: fit start 1: the loss is not finite\n"


def _raise(kind):
    def call():
        raise kind

    return call


@pytest.mark.validation
@pytest.mark.slow
def test_multihost_example_runs_in_two_processes(tmp_path):
    """The jax.distributed example (docs/inference.md): two local processes, one CPU
    device each, gloo collectives; process 0 writes the gathered ensemble."""
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    out = tmp_path / "mh.h5"
    root = os.path.join(os.path.dirname(__file__), "..")
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "inference.multihost",
            "--launch",
            "2",
            "--small",
            "--members",
            "2",
            "--coordinator",
            f"localhost:{port}",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=root,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert "2 members on 2 devices in 2 processes" in p.stdout
    xs, summ = inf.ensemble_read(str(out))
    assert xs.shape == (2, 3) and np.all(summ.trench_volume > 0)
    with h5py.File(out, "r") as f:  # written block by block by process 0, as on one machine
        assert f.attrs["status"] == "complete" and f.attrs["members_done"] == 2
    # the same members in this one process: the same summaries (one device per process
    # there, so each member runs alone on a CPU device, as here)
    from inference.multihost import small_config

    one = inf.ensemble(xs, small_config())
    np.testing.assert_allclose(summ.trench_volume, one.trench_volume, rtol=1e-8)
    np.testing.assert_allclose(summ.escaped_mass, one.escaped_mass, rtol=1e-8)


@pytest.mark.validation
@pytest.mark.slow
def test_orbit_residuals_ignore_unbound_tails():
    """A capture weight's smooth tail on a hyperbolic orbit (weight 1e-200) neither enters
    the residuals nor poisons their derivatives: forward and reverse mode stay finite, and
    the residuals equal those without it."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import inference as inf
    from inference import losses as L
    from jaxmpm.constants import SI

    target = inf.named("valles+phobos-deimos").orbits
    a = target.moons[0].a
    vc = np.sqrt(SI["mars_gm"] / a)
    r = jnp.asarray([[a, 0.0, 0.0], [a, 0.0, 0.0]])
    v0 = jnp.asarray([[0.0, 1.01 * vc, 0.0], [0.0, 1.6 * vc, 0.3 * vc]])  # bound, unbound
    mass = jnp.asarray([1e15, 1e15])

    def res(v, w):
        return L.orbit_residuals(r, v, w, mass, target)

    w = jnp.asarray([1.0, 1e-200])
    jf = jax.jacfwd(res)(v0, w)
    jr = jax.jacrev(res)(v0, w)
    assert np.all(np.isfinite(np.asarray(jf))) and np.all(np.isfinite(np.asarray(jr)))
    np.testing.assert_allclose(np.asarray(jf), np.asarray(jr), rtol=1e-10, atol=1e-14)
    alone = res(v0, jnp.asarray([1.0, 0.0]))
    np.testing.assert_allclose(np.asarray(res(v0, w)), np.asarray(alone), rtol=1e-12)


def test_orbit_residuals_of_a_vanishing_capture_stay_differentiable():
    """Debris that is all but escaping (capture weights 1e-174 and 1e-196: a total of
    1e-158 kg, as an escaping cloud gave at 60 km spacing) keeps the orbit residuals'
    gradient finite: the captured share divides by no less than 1e-30 of the target's
    mass, where 1 / total^2 overflowed before."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import inference as inf
    from inference import losses as L
    from jaxmpm.constants import SI

    with jax.enable_x64(True):
        target = inf.named("valles+phobos-deimos").orbits
        a = target.moons[0].a
        vc = np.sqrt(SI["mars_gm"] / a)
        r = jnp.asarray([[a, 0.0, 0.0], [a, 0.0, 0.0]])
        v = jnp.asarray([[0.0, 1.01 * vc, 0.0], [0.0, 0.99 * vc, 0.01 * vc]])
        mass = jnp.asarray([1e15, 1e15])
        w = jnp.asarray([2.9e-174, 2.5e-196])

        def loss(v, w):
            return jnp.sum(L.orbit_residuals(r, v, w, mass, target) ** 2)

        gv, gw = jax.grad(loss, argnums=(0, 1))(v, w)
        assert np.all(np.isfinite(np.asarray(gv))) and np.all(np.isfinite(np.asarray(gw)))


@pytest.mark.validation
@pytest.mark.slow
def test_an_interrupted_ensemble_keeps_its_finished_members_and_resumes(tmp_path, monkeypatch):
    """Three members one block at a time, interrupted during the second: the file keeps
    the first (``members_done`` = 1, status interrupted); ``resume=True`` runs the other
    two and the summaries equal an uninterrupted ensemble's; without ``resume`` the
    existing file is refused."""
    import importlib

    ens = importlib.import_module("inference.ensemble")  # the module, not the function

    cfg = CFG.replace(mpm_duration=15.0)
    xs = np.array([[math.radians(a), 1e4, CFG.nominal_mass] for a in (20, 35, 50)])
    whole = inf.ensemble(xs, cfg)
    out = tmp_path / "ens.h5"
    real, calls = ens.sharded_map, {"n": 0}

    def preempted(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(ens, "sharded_map", preempted)
    with pytest.raises(KeyboardInterrupt):
        inf.ensemble(xs, cfg, out=str(out), block=1)
    monkeypatch.setattr(ens, "sharded_map", real)
    with h5py.File(out, "r") as f:
        assert f.attrs["members_done"] == 1 and f.attrs["status"] == "interrupted"
    kept, part = inf.ensemble_read(str(out))
    assert kept.shape == (1, 3)
    np.testing.assert_allclose(part.trench_volume, whole.trench_volume[:1], rtol=1e-10)
    with pytest.raises(ConfigError, match="exists"):
        inf.ensemble(xs, cfg, out=str(out), block=1)
    with pytest.raises(ConfigError, match="not an ensemble of these rows"):
        inf.ensemble(xs[:2], cfg, out=str(out), block=1, resume=True)
    res = inf.ensemble(xs, cfg, out=str(out), block=1, resume=True)
    for name in ("trench_volume", "trench_length", "escaped_mass"):
        np.testing.assert_allclose(getattr(res, name), getattr(whole, name), rtol=1e-10)
    with h5py.File(out, "r") as f:
        assert f.attrs["members_done"] == 3 and f.attrs["status"] == "complete"


@pytest.mark.parametrize(
    "argv, passed",
    [
        ([], {}),  # Slurm, Open MPI...: JAX detects all three
        (["--num-processes", "4"], {"num_processes": 4}),
        (
            ["--coordinator", "h0:1234", "--num-processes", "2", "--process-id", "1"],
            {"coordinator_address": "h0:1234", "num_processes": 2, "process_id": 1},
        ),
    ],
)
def test_multihost_passes_only_what_the_user_gave(monkeypatch, argv, passed):
    """``jax.distributed.initialize`` gets only the values given on the command line, so
    that JAX's cluster detection fills in the rest (not localhost, 1 process, rank 0)."""
    import importlib

    mh = importlib.import_module("inference.multihost")
    seen = {}

    class Stop(Exception):
        pass

    def initialize(**kw):
        seen.update(kw)
        raise Stop

    monkeypatch.setattr(jax.distributed, "initialize", initialize)
    monkeypatch.setattr(jax.config, "update", lambda *a: None)
    with pytest.raises(Stop):
        mh.main(argv)
    assert seen == passed
