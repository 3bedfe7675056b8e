"""The approach: contact reproduced, exact zone entry, gradients, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmpm
from jaxmpm import gravity as A
from jaxmpm.constants import SI

R = SI["mars_radius"]
ZONE = 300e3
START = 8 * R


def _imp(angle_deg=15.0, speed=10e3, mass=1.78e18):
    return A.impactor(
        np.radians(angle_deg),
        speed,
        mass,
        3000.0,
        azimuth=np.radians(100.0),
        latitude=np.radians(-13.9),
        longitude=np.radians(-59.2),
    )


@pytest.fixture(scope="module")
def run():
    f = jax.jit(lambda i: A.approach(i, start_distance=START, zone_radius=ZONE))
    return f


@pytest.mark.parametrize("angle", [5.0, 45.0, 90.0])
def test_approach_meets_the_contact_point_with_the_requested_angle_and_speed(run, angle):
    imp = _imp(angle)
    ap = run(imp)
    t_c, r_c, v_c = A.contact_from_start(imp, ap)
    r0, v0 = A.contact_state(imp)
    assert abs(float(t_c)) < 1e-6  # contact at t = 0 to a microsecond
    assert np.linalg.norm(np.asarray(r_c - r0)) / np.linalg.norm(r0) < 1e-6
    assert np.linalg.norm(np.asarray(v_c - v0)) / np.linalg.norm(v0) < 1e-6
    up = np.asarray(r_c) / np.linalg.norm(r_c)
    got = np.degrees(np.arcsin(-np.dot(np.asarray(v_c), up) / np.linalg.norm(v_c)))
    assert abs(got / angle - 1) < 1e-6
    assert abs(np.linalg.norm(v_c) / 10e3 - 1) < 1e-6
    np.testing.assert_allclose(np.linalg.norm(ap.start_r), START, rtol=1e-9)


def test_zone_entry_is_exact(run):
    imp = _imp()
    ap = run(imp)
    site = R * np.asarray(A.local_frame(imp.latitude, imp.longitude)[0])
    d = np.linalg.norm(np.asarray(ap.entry_r) - site)
    r_i = float(A.impactor_radius(imp.params.mass, imp.params.density))
    np.testing.assert_allclose(d, ZONE + r_i, rtol=1e-10)
    assert float(ap.start_time) < float(ap.entry_time) < 0.0


@pytest.mark.validation
@pytest.mark.slow
@pytest.mark.parametrize("speed", [10e3, 3.4e3])
def test_entry_state_gradients_match_central_differences(speed):
    """Hyperbolic (10 km/s) and bound (3.4 km/s, from the apoapsis: the start event is the
    radial velocity's zero) approaches alike: jacfwd against central differences to 1e-5 of
    each row's scale; jacrev against jacfwd to 1e-8 relative on the hyperbolic orbit
    (measured 1.7e-11) and 1e-7 on the bound one, where the entry time's derivative with
    respect to the angle differs between the modes by 1.8e-8 (2.3e-8 with the root finder's
    tolerance 100 times looser, so not that tolerance; not traced further)."""
    base = jnp.asarray([np.radians(15.0), speed, 1.78e18])

    def entry(p, adjoint=None):
        imp = A.Impactor(
            params=A.ImpactParams(
                angle=p[0],
                speed=p[1],
                mass=p[2],
                density=jnp.asarray(3000.0),
                azimuth=jnp.asarray(np.radians(100.0)),
            ),
            latitude=jnp.asarray(-0.24),
            longitude=jnp.asarray(-1.03),
        )
        ap = A.approach(imp, start_distance=START, zone_radius=ZONE, adjoint=adjoint)
        return jnp.concatenate([ap.entry_r / 1e6, ap.entry_v / 1e3, ap.entry_time[None] / 1e3])

    import diffrax

    J = np.asarray(jax.jit(jax.jacfwd(lambda p: entry(p, diffrax.ForwardMode())))(base))
    Jr = np.asarray(jax.jit(jax.jacrev(entry))(base))
    f = jax.jit(entry)
    # steps large enough that the solver's error (rtol 1e-12 of 3e6 m, over h) stays below
    # 1e-7 of each derivative, small enough that the truncation error (h^2) is below 1e-5
    h = np.array([1e-4, 1.0, 1e16])
    fd = np.stack(
        [(f(base.at[k].add(h[k])) - f(base.at[k].add(-h[k]))) / (2 * h[k]) for k in range(3)], -1
    )
    scale = np.abs(J).max(axis=1, keepdims=True)
    assert np.all(np.abs(J - fd) <= 1e-5 * scale + 1e-12), (J, fd)
    rtol = 1e-8 if speed > SI["mars_escape_speed"] else 1e-7
    np.testing.assert_allclose(Jr, J, rtol=rtol, atol=1e-12 * np.abs(J).max())
    assert np.all(np.abs(J[:, 0]) > 0)  # the angle moves the entry state


@pytest.mark.parametrize("speed", [3.4e3, 4.5e3])
def test_a_bound_orbit_starts_at_its_apoapsis_as_kepler_says(run, speed):
    """Below the escape speed (5027 m/s) the approach is a bound orbit: it starts at its
    apoapsis, where Kepler's elements of the contact state put it (radius ``a (1 + e)``,
    zero radial velocity, ``(M_c + pi) / n`` before contact, ``M_c`` the mean anomaly at
    contact; asserted 1e-9 relative, 1e-9 of the speed, 1e-6 s; measured 3.0e-11, 2.6e-12
    and 8.0e-8 s at 3.4 km/s), and it meets the requested contact state as the hyperbolic
    one does, with an exact zone entry.  At 3.4 km/s (e = 0.19) the apoapsis is 425 km up,
    20 minutes before contact; at 4.5 km/s (e = 0.64) it is at 4.47 planet radii, 3.6 hours
    before, both below the start distance (8 radii)."""
    from jaxmpm.gravity import orbits

    imp = _imp(10.0, speed)
    ap = run(imp)
    r0, v0 = A.contact_state(imp)
    mu = SI["G"] * (SI["mars_mass"] + float(imp.params.mass))
    el = orbits.elements(np.asarray(r0), np.asarray(v0), mu)
    assert float(el.e) < 1 and float(el.apoapsis) < START
    r_s, v_s = np.asarray(ap.start_r), np.asarray(ap.start_v)
    np.testing.assert_allclose(np.linalg.norm(r_s), float(el.apoapsis), rtol=1e-9)
    assert abs(np.dot(r_s, v_s)) / np.linalg.norm(r_s) < 1e-9 * speed
    n = np.sqrt(mu / float(el.a) ** 3)
    np.testing.assert_allclose(
        float(ap.start_time), -(float(el.mean_anomaly) + np.pi) / n, atol=1e-6
    )
    t_c, r_c, v_c = A.contact_from_start(imp, ap)
    assert abs(float(t_c)) < 1e-6
    assert np.linalg.norm(np.asarray(r_c - r0)) / np.linalg.norm(r0) < 1e-6
    assert np.linalg.norm(np.asarray(v_c - v0)) / np.linalg.norm(v0) < 1e-6
    site = R * np.asarray(A.local_frame(imp.latitude, imp.longitude)[0])
    r_i = float(A.impactor_radius(imp.params.mass, imp.params.density))
    d = np.linalg.norm(np.asarray(ap.entry_r) - site)
    np.testing.assert_allclose(d, ZONE + r_i, rtol=1e-10)
    assert float(ap.start_time) < float(ap.entry_time) < 0.0


def test_a_bound_orbit_whose_apoapsis_lies_in_the_zone_stops_with_the_reason():
    """A vertical impact below the escape speed rises and falls along one line: its
    apoapsis, 100 km up at 0.85 km/s, lies inside a 300 km zone."""
    imp = _imp(90.0, 850.0)
    with pytest.raises(Exception, match="starts inside the collision zone"):
        jax.block_until_ready(A.approach(imp, start_distance=START, zone_radius=ZONE))


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(angle=0.0), "angle"),
        (dict(angle=np.radians(91.0)), "angle"),
        (dict(speed=0.0), "speed"),
        (dict(mass=-1.0), "mass"),
        (dict(density=0.0), "density"),
    ],
)
def test_bad_impactor_is_refused(kw, name):
    args = dict(angle=0.3, speed=1e4, mass=1e18, density=3000.0) | kw
    with pytest.raises(jaxmpm.ConfigError, match=name):
        A.impactor(**args)


def test_start_inside_the_zone_is_refused():
    with pytest.raises(jaxmpm.ConfigError, match="start_distance"):
        A.approach(_imp(), start_distance=R + 200e3, zone_radius=ZONE)


def test_quantities_are_accepted():
    import astropy.units as u

    imp = A.impactor(15 * u.deg, 10 * u.km / u.s, 1.78e18 * u.kg, 3 * u.g / u.cm**3)
    np.testing.assert_allclose(float(imp.params.angle), np.radians(15.0))
    np.testing.assert_allclose(float(imp.params.density), 3000.0)
    # the radius from mass and density: a 52 km rocky body for 1.78e18 kg at 3000 kg/m^3
    np.testing.assert_allclose(
        float(A.impactor_radius(imp.params.mass, imp.params.density)), 52.1e3, rtol=2e-3
    )
    with pytest.raises(jaxmpm.ConfigError, match="speed"):
        A.impactor(15 * u.deg, 10 * u.kg, 1e18, 3000.0)
