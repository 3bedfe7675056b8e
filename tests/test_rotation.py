"""The planet's rotation: the rotating frame's forces (in the kick-drift-kick step and in the
MPM step) against the inertial motion seen from the turning frame, the frames' round trip
and the surface's speed, the patch at rest in the turning frame, and a launch flown in the
turning frame against the same launch flown inertially."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SMALL

import jaxmpm
import jaxmpm.mpm as M
from jaxmpm.constants import SI
from jaxmpm.impact import from_inertial, rotation_rate, to_inertial

OMEGA = 1e-2  # [rad/s] a fast frame, so that its forces matter over the test's span


def seen_turning(x0, v0, t, omega=OMEGA):
    """A free particle's inertial motion ``x0 + v0 t`` seen from a frame turning at
    ``omega`` about ``z`` through the origin (the frames agree at t = 0)."""
    x = x0 + v0 * t
    c, s = np.cos(-omega * t), np.sin(-omega * t)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    xr = rot @ x
    return xr, rot @ v0 - np.cross([0.0, 0.0, omega], xr)


def test_kick_drift_kick_in_a_turning_frame_follows_the_inertial_straight_line():
    """No gravity, a frame turning at 0.01 rad/s: the free particle's inertial straight
    line, seen from the frame, a spiral under the Coriolis and centrifugal forces.  Over
    one radian of turn the step's error is second order (measured ratio 4.0 when the step
    halves; 1.5e-7 of the distance flown at 1e-3 rad per step)."""
    frame = M.RotatingFrame(M.UniformBodyForce([0.0, 0.0, 0.0]), [0.0, 0.0, OMEGA], [0.0] * 3)
    x0, v0 = np.array([100.0, 0.0, 5.0]), np.array([3.0, 7.0, 1.0])
    t = 1.0 / OMEGA
    x_want, v_want = seen_turning(x0, v0, t)
    flown = np.linalg.norm(v0) * t
    errors = []
    for n in (1000, 2000):
        dt = t / n
        step = jax.jit(lambda r, v, dt=dt: M.kdk(frame, r, v, dt))
        r, v = (jnp.asarray(a) for a in seen_turning(x0, v0, 0.0))  # v - omega x r
        r, v = jax.lax.fori_loop(0, n, lambda i, s: step(*s), (r, v))
        errors.append(np.linalg.norm(np.asarray(r) - x_want))
        np.testing.assert_allclose(np.asarray(v), v_want, atol=1e-5 * np.linalg.norm(v0))
    assert errors[0] < 1e-6 * flown, errors
    assert 3.5 < errors[0] / errors[1] < 4.5, errors


def test_the_mpm_step_turns_a_free_body_as_the_frame_says():
    """A soft block (no gravity) on the grid of a frame turning at 0.01 rad/s: its centre
    of mass follows the inertial straight line seen from the frame (the Coriolis force at
    the nodes, the centrifugal in the body force) to 5e-4 of the distance flown over 0.2
    rad at 2e-4 rad per step (measured 2.0e-4: the first-order error of MPM's position
    update ``x += dt v^{n+1}``, ``dt |a| t / 2``); without the frame's forces it goes
    straight, 10 % of that distance off."""
    grid = M.Grid((-30.0, -30.0, -6.0), 2.0, (30, 30, 6))
    x = M.box((-2.0, -2.0, -2.0), (2.0, 2.0, 2.0), 1.0)
    vol = np.ones(len(x))
    v0 = np.array([1.0, 0.5, 0.0])
    p = M.particles(x, v0, vol * 1000.0, vol)
    t, n = 0.2 / OMEGA, 1000
    frame = M.RotatingFrame(M.UniformBodyForce([0.0, 0.0, 0.0]), [0.0, 0.0, OMEGA], [0.0] * 3)
    model = M.mpm_model(grid, M.LinearElastic(1e6, 0.3, 1000.0), p, dt=t / n, body_force=frame)

    @eqx.filter_jit
    def run(model, state):
        return jax.lax.fori_loop(0, n, lambda i, s: M.step(model, s), state)

    q = run(model, M.init_state(p)).particles
    com = np.asarray(jnp.sum(q.mass[:, None] * q.x, 0) / jnp.sum(q.mass))
    want, _ = seen_turning(np.zeros(3), v0, t)
    flown = np.linalg.norm(v0) * t
    assert np.linalg.norm(com - want) < 5e-4 * flown, (com, want)
    assert np.linalg.norm(v0 * t - want) > 0.09 * flown


def test_the_frames_round_trip_and_the_surface_moves_at_233_m_per_s():
    """``to_inertial`` undoes ``from_inertial`` (to round-off), and a point at rest on the
    turning surface at the default site (13.9 deg S) moves at ``Omega R cos(lat)`` = 233
    m/s in the inertial frame, eastward."""
    rng = np.random.default_rng(1)
    r, v, t = rng.normal(size=(5, 3)) * 3e6, rng.normal(size=(5, 3)) * 3e3, 1234.5
    r2, v2 = to_inertial(*from_inertial(jnp.asarray(r), jnp.asarray(v), t), t)
    np.testing.assert_allclose(np.asarray(r2), r, rtol=1e-14, atol=1e-7)
    np.testing.assert_allclose(np.asarray(v2), v, rtol=1e-13, atol=1e-10)
    site = jaxmpm.impact.Site()
    R = SI["mars_radius"]
    up, _, east = jaxmpm.gravity.local_frame(site.latitude, site.longitude)
    _, v_in = to_inertial(jnp.asarray(R * up), jnp.zeros(3), 0.0)
    speed = R * rotation_rate() * np.cos(site.latitude)
    assert abs(speed - 233.0) < 0.5, speed
    np.testing.assert_allclose(np.asarray(v_in), speed * np.asarray(east), atol=1e-9)


CFG = jaxmpm.GrazingConfig().replace(**SMALL).replace(rotating=True)


def test_the_patch_alone_stays_at_rest_in_the_turning_frame():
    """The control run for 200 s (30 km spacing, float64) in the turning frame: the
    centrifugal force (0.46 % of g) is part of the resting balance, and no particle moves
    by 1 % of the top layer."""
    cfg = CFG.replace(mpm_duration=200.0)
    final, n = jax.jit(lambda: jaxmpm.outcome.control_final(cfg))()
    moved = np.linalg.norm(
        np.asarray(final.state.particles.x[:n]) - jaxmpm.impact.patch(cfg).x, axis=-1
    )
    assert moved.max() < 0.01 * cfg.layer_thicknesses[0], moved.max()


def test_a_launch_flown_in_the_turning_frame_lands_where_the_inertial_flight_does():
    """A fragment launched from the site at 3 km/s, flown for 600 s by the MPM phase's
    free-particle step in the turning site frame (point mass, Coriolis, centrifugal; the
    run's step), then taken to the inertial frame, against the same launch taken to the
    inertial frame first and flown there with a step a hundred times finer: the same
    state to 20 m and 2 cm/s (the coarse step's error).  The frame's forces matter: the
    turning flight handed over without them is kilometres off."""
    R = SI["mars_radius"]
    model = jaxmpm.impact.model_for(CFG)
    axes = np.asarray(jaxmpm.impact._frames.axes_for(CFG, CFG.nominal().azimuth))
    x0, v0 = np.array([0.0, 0.0, 10e3]), np.array([2000.0, 500.0, 2200.0])
    t0, dt, n = 50.0, float(model.dt), 600

    def flown(body, r, v, dt, n):
        step = jax.jit(lambda r, v: M.kdk(body, r, v, dt))
        for _ in range(n):
            r, v = step(r, v)
        return r, v

    def inertial(x, v, t):
        r_pc = jaxmpm.impact.to_planet(jnp.asarray(x), jnp.asarray(axes), R)
        return to_inertial(r_pc, jnp.asarray(v) @ jnp.asarray(axes), t)

    r1, v1 = inertial(
        *flown(model.body_force, jnp.asarray(x0), jnp.asarray(v0), dt, n), t0 + n * dt
    )
    point = M.PointMassGravity(np.zeros(3), SI["mars_gm"])
    r_in, v_in = inertial(x0, v0, t0)
    r2, v2 = flown(point, r_in, v_in, dt / 100, 100 * n)
    assert np.linalg.norm(np.asarray(r1 - r2)) < 20.0
    assert np.linalg.norm(np.asarray(v1 - v2)) < 0.02
    r3, v3 = inertial(
        *flown(model.body_force.base, jnp.asarray(x0), jnp.asarray(v0), dt, n), t0 + n * dt
    )
    assert np.linalg.norm(np.asarray(r3 - r2)) > 1e3


@pytest.mark.validation
@pytest.mark.slow
def test_a_rotating_impact_meets_the_moving_ground():
    """``simulate`` with the rotation on (the reduced configuration).  The impactor enters
    the turning frame with its inertial velocity less the ground's where each particle
    is (each back in the inertial frame has the non-rotating run's velocity, to 1e-10);
    heading 105 deg, nearly east, it meets ground that moves away from it at about 230
    m/s, 2 % of its speed.  The shock is as strong within 5 % (the peak pressure
    measured 2.7 % lower here, 3.4 % higher at the default resolution: at a cell per
    impactor radius the peak is a single particle's, noisier than the speed's change),
    and every outcome is finite."""
    p = CFG.nominal()
    R = SI["mars_radius"]
    start = jaxmpm.impact.initial(p, CFG)
    start0 = jaxmpm.impact.initial(p, CFG.replace(rotating=False))
    n = start.n_patch
    axes = start.axes
    x_in = jaxmpm.impact.to_planet(start0.coupled.state.particles.x[n:], axes, R)
    v_in = start0.coupled.state.particles.v[n:] @ axes
    t = start.entry_time
    _, v_rot = from_inertial(x_in, v_in, t)
    # every particle, taken back to the inertial frame from its own place in the turning
    # one, moves as in the run without rotation: one velocity, no spin (to round-off)
    x1 = jaxmpm.impact.to_planet(start.coupled.state.particles.x[n:], axes, R)
    _, back = to_inertial(x1, start.coupled.state.particles.v[n:] @ axes, t)
    np.testing.assert_allclose(np.asarray(back), np.asarray(v_in), rtol=1e-10)
    ratio = float(jnp.linalg.norm(v_rot[0]) / jnp.linalg.norm(v_in[0]))
    assert 0.97 < ratio < 0.99, ratio
    out = jaxmpm.simulate(p, CFG)
    ref = jaxmpm.simulate(p, CFG.replace(rotating=False))
    for leaf in jax.tree.leaves((out.trench, out.ejecta)):
        assert bool(jnp.all(jnp.isfinite(leaf))) or leaf.dtype.kind in "iub"
    peak = float(jnp.max(out.budget["peak_pressure"]))
    peak0 = float(jnp.max(ref.budget["peak_pressure"]))
    assert abs(peak / peak0 - 1) < 0.05, (peak, peak0, ratio)
