"""The planar-shock (flyer-plate) validation of the hydrodynamic material with the Tillotson
EOS: basalt on basalt, iron on basalt and basalt on water ice at 5, 10 and 20 km/s, the
shocked states against the Rankine-Hugoniot solution of the same Tillotson materials
(:func:`jaxmpm.mpm.constitutive.impedance_match`), the total energy, the trend with
resolution, and refused inputs."""

import functools

import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpm.errors import ConfigError
from jaxmpm.scenarios import planar_shock as ps

CASES = [("basalt", "basalt"), ("iron", "basalt"), ("basalt", "water_ice")]
SPEEDS = [5e3, 10e3, 20e3]
QUANTITIES = ("pressure", "compression", "particle_speed", "energy", "shock_speed")


@functools.cache
def build(flyer, target, speed, cells=40, courant=0.2):
    return ps.flyer_plate(flyer, target, speed, cells=cells, courant=courant)


@functools.cache
def solve(flyer, target, speed, cells=40, courant=0.2):
    """Build, run and measure one flyer plate (cached: the tests share runs)."""
    setup = build(flyer, target, speed, cells, courant)
    return ps.measure(setup, ps.run(setup)), ps.exact_states(setup)


def errors(result, exact):
    return {side: getattr(result, side).errors(ex) for side, ex in zip(("target", "flyer"), exact)}


@pytest.mark.validation
@pytest.mark.parametrize(
    "flyer, target, speed",
    [
        pytest.param(f, t, v, marks=() if v == 10e3 else pytest.mark.slow, id=f"{f}-{t}-{v:.0f}")
        for f, t in CASES
        for v in SPEEDS
    ],
)
def test_shocked_state_matches_rankine_hugoniot(flyer, target, speed):
    """At 40 cells across the flyer (2 x 2 particles per cell, Courant number 0.2 of
    ``c_s + v``, default viscosity), the plateau pressure, compression, particle speed and
    specific internal energy behind both shocks, and both shock speeds (relative to the
    unshocked material), within 5 % of the impedance-match solution; the total energy
    conserved to 1 %.

    Measured over the nine cases: errors up to 2.7 % (iron on basalt at 5 km/s: target
    energy -2.7 %, pressure -2.4 %), most under 1.5 %; energy changes -0.71 % to +0.01 %.
    Where the error comes from, and so what the 5 % must hold: the particle pressures in
    the plateau scatter by 5-11 % (one standard deviation; grid-crossing noise of the
    linear shape functions in material that moves across the grid under pressure, cf.
    Steffen, Kirby & Berzins 2008), about 1-2 % in the mean over the 31-55 particle
    columns of the window; and the shocked material's energy deficit (next test), 0.5-3 %
    of its energy at this resolution, which lowers its pressure and energy alike."""
    result, exact = solve(flyer, target, speed)
    for side, err in errors(result, exact).items():
        for q in QUANTITIES:
            assert abs(err[q]) < 0.05, (side, q, err)
    assert abs(result.energy_error) < 0.01, result.energy_error


def test_error_falls_with_resolution():
    """Basalt on basalt at 10 km/s, refined at a fixed ``C N`` (Courant number times cells
    across the flyer, = 8: dt shrinks as dx^2): the largest of the compression and
    shock-speed errors of target and flyer falls from 20 to 40 cells (measured 3.2 % to
    0.97 %; 0.66 % at 80 and 0.54 % at 160 cells); the total energy changes by about the
    same -0.5 to -0.6 % at every level.

    Why at fixed ``C N`` and not at a fixed Courant number: the total energy's loss is
    first order in ``dt`` with a coefficient that grows as ``1 / dx^2``, and the shocked
    plateau's pressure and energy fall with it.  At C = 0.2 the energy changes by -0.22,
    -0.58, -1.18 and -2.23 % at 20, 40, 80 and 160 cells, and the flyer's plateau
    pressure is off by -0.6, -1.6, -3.3 and -7.0 %; at ``C N = 8`` by -0.49 to -0.61 % and
    -1.6 to -3.1 %.  At 40 cells the loss is -0.15, -0.29, -0.58 and -1.15 % at C = 0.05,
    0.1, 0.2 and 0.4 (linear in C), and -2.4, -0.58, -0.11 and +0.07 % with 1, 2, 3 and 4
    particles per cell and axis; it accumulates as the square of the time (with the
    shocked mass, not at the fronts).  The pattern fits MUSL's step, whose strain rate
    comes from the velocities after the update: to leading order that removes energy of
    order ``dt^2 a^T M a`` a step, and grid-scale noise of order ``P / (rho dx)`` in the
    nodal accelerations ``a`` makes it ``dt / dx^2`` per unit time (USF, with the strain
    rate from the velocities before the update, gains energy instead: +1.3 % at 40
    cells, C = 0.2)."""
    coarse = errors(*solve("basalt", "basalt", 10e3, cells=20, courant=0.4))
    fine = errors(*solve("basalt", "basalt", 10e3, cells=40, courant=0.2))

    def worst(err):
        return max(abs(e[q]) for e in err.values() for q in ("compression", "shock_speed"))

    assert worst(fine) < worst(coarse), (worst(coarse), worst(fine))
    assert worst(fine) < 0.015, fine


@pytest.mark.slow
def test_error_keeps_falling_at_80_cells():
    """The same refinement on to 80 cells (``C = 0.1``): the largest compression and
    shock-speed error falls again (measured 0.97 % to 0.66 %), the energy change stays
    under 1 % (-0.61 %)."""
    mid = errors(*solve("basalt", "basalt", 10e3, cells=40, courant=0.2))
    result, exact = solve("basalt", "basalt", 10e3, cells=80, courant=0.1)
    fine = errors(result, exact)

    def worst(err):
        return max(abs(e[q]) for e in err.values() for q in ("compression", "shock_speed"))

    assert worst(fine) < worst(mid), (worst(mid), worst(fine))
    assert abs(result.energy_error) < 0.01, result.energy_error


@pytest.mark.slow
def test_float32_run_agrees_with_float64():
    """Iron on basalt at 10 km/s in float32: each measured quantity within 1e-4 of the
    float64 run's (measured: 1.3e-6), the energy change within 1e-5 of it (4e-7)."""
    setup = ps.flyer_plate("iron", "basalt", 10e3, dtype="float32")
    assert setup.state.particles.x.dtype == np.float32
    single = ps.measure(setup, ps.run(setup))
    double, _ = solve("iron", "basalt", 10e3)
    for side in ("target", "flyer"):
        for q in QUANTITIES:
            a, b = getattr(getattr(single, side), q), getattr(getattr(double, side), q)
            assert abs(a / b - 1) < 1e-4, (side, q, a, b)
    assert abs(single.energy_error - double.energy_error) < 1e-5


def test_time_step_comes_from_the_shocked_sound_speed():
    """``dt = C dx / (c_s + v)`` with ``c_s`` the shocked state's sound speed (basalt at
    10 km/s: 10.7 km/s, against 3.1 km/s at rest); the target leaves ``FRONT_MARGIN``
    cells ahead of its shock at the end, and the run ends before the flyer's shock reaches
    its rear face."""
    s = build("basalt", "basalt", 10e3)
    eos = s.model.materials.eos
    rho, e = s.exact.target.density, s.exact.target.energy
    c = float(eos.sound_speed(jnp.zeros(1, jnp.int32), jnp.array([rho]), jnp.array([e]))[0])
    np.testing.assert_allclose(c, 10696.0, rtol=1e-3)
    cfg = s.config
    np.testing.assert_allclose(cfg["dt"], 0.2 * cfg["dx"] / (c + 10e3), rtol=1e-12)
    ahead = cfg["target_thickness"] - s.exact.target.shock_speed * cfg["t_end"]
    assert ps.FRONT_MARGIN * cfg["dx"] <= ahead < (ps.FRONT_MARGIN + 1) * cfg["dx"]
    assert cfg["t_end"] <= cfg["flyer_thickness"] / s.exact.flyer.shock_speed


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(flyer="granit"), r"flyer = 'granit' is invalid: must be one of \['basalt'"),
        (dict(target="ice"), "target = 'ice' is invalid"),
        (dict(speed=0.0), r"speed = 0.0 is invalid: must be a finite number > 0 \[m/s\]"),
        (dict(speed=float("nan")), "speed = nan is invalid"),
        (dict(cells=4), "cells = 4 is invalid: must be an integer >= 8"),
        (dict(courant=1.5), r"courant = 1.5 is invalid: must be in \(0, 1.0\]"),
        (dict(duration=1.2), r"duration = 1.2 is invalid: must be in \(0, 1\]"),
        (dict(frames=2), "frames = 2 is invalid: must be an integer >= 4"),
        (dict(particles_per_cell=0), "particles_per_cell = 0 is invalid"),
        (dict(flyer_thickness=-1.0), "flyer_thickness = -1.0 is invalid"),
        (dict(target_thickness=0.5), r"target_thickness = 0.5 is invalid: must be >= 0.9"),
        (dict(shear_modulus=[1e9, 2e9, 3e9]), r"shear_modulus shape = \(3,\) is invalid"),
        (dict(shear_modulus=-1e9), "shear_modulus of material 'basalt' = -1000000000.0"),
        (dict(dtype="float16"), "dtype = 'float16' is invalid"),
        (dict(scheme="usl"), "scheme = 'usl' is invalid"),
    ],
)
def test_bad_input_is_refused(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        ps.flyer_plate(**kwargs)
