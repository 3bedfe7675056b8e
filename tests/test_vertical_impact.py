"""The axisymmetric vertical impact on a strengthless half-space (``scenarios.vertical_impact``)
at small resolution: the transient crater's trend with gravity against pi-group scaling,
energy, the peak pressure's near field and decay, and bad input.  The resolved runs are
``benchmarks/bench_crater.py``'s (recorded in ``benchmarks/RESULTS.md``)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jaxmpm.mpm as M
from jaxmpm.errors import ConfigError
from jaxmpm.scenarios import vertical_impact as vi


def crater_at(pi2):
    setup = vi.vertical_impact(pi2=pi2, cells_per_radius=4, width=8.0, depth=8.0)
    states, _ = vi.run(setup)
    rho = 2700.0
    c = setup.config
    ref = vi.crater_scaling(c["radius"], c["speed"], c["gravity"], rho, rho)
    return setup, states, vi.crater(setup, states), ref


# one test process builds this module's fixtures once: its tests run together under
# pytest -n (--dist loadgroup, pyproject.toml)
pytestmark = pytest.mark.xdist_group("vertical_impact")


@pytest.fixture(scope="module")
def craters():
    return [crater_at(p) for p in (2.5e-3, 1e-2)]


def test_transient_crater_follows_gravity_scaling(craters):
    """1 km aluminium sphere at 5 km/s into (nearly) strengthless aluminium, at pi2 = g a /
    U^2 = 0.0025 and 0.01, 4 cells (8 particles) per projectile radius, C = 0.3: each
    transient crater's diameter at the pre-impact level within 15 % of Schmidt & Housen's
    water scaling (measured -0.1 % and -4.7 %), and the diameter falls with gravity as
    ``pi2^-beta`` with beta within 0.1 of the scaling's 0.22 (measured 0.25); the largest
    cavity comes at 0.6-1.2 of the scaled formation time ``0.8 sqrt(D / g)`` (measured
    0.94 and 0.80).  Depth and volume are not converged at any resolution (here +29 % /
    +32 % and -32 % / -31 %; benchmarks/RESULTS.md)."""
    for _, _, cr, ref in craters:
        assert abs(cr.diameter / ref.diameter - 1) < 0.15, (cr, ref)
        assert 0.6 < cr.time / ref.formation_time < 1.2, (cr.time, ref.formation_time)
        # the cavity grew and then shrank (a transient maximum, not the run's end)
        assert cr.peaked and cr.volumes[0] == 0.0
    beta = math.log(craters[0][2].diameter / craters[1][2].diameter) / math.log(4.0)
    assert abs(beta - 0.22) < 0.1, beta


def test_energy_is_conserved_with_gravity(craters):
    """Kinetic + internal + gravitational energy changes by less than 5 % of the impactor's
    kinetic energy over the run (measured -1.2 % and -2.7 %): the hydrodynamic step's
    energy equation, the hoop terms and the frozen high ejecta together."""
    for setup, states, _, _ in craters:
        E0, E1 = (vi.energy(setup, s) for s in (states[0], states[-1]))
        K0 = float(M.kinetic_energy(states[0]))
        assert abs(E1 - E0) < 0.05 * K0, (E0, E1, K0)


def test_lithostatic_column_integrates_the_compressed_density():
    """The initial lithostatic pressure solves ``dp/dz = rho(p) g`` (the density from the
    Tillotson EOS at zero energy): against scipy's adaptive integration of the same ODE to
    1e-6 relative over a 6 km aluminium column under 150 m/s^2 (2.5 GPa at the floor, where
    ``rho0 g z`` is 2 % low)."""
    setup = vi.vertical_impact(pi2=3e-3, cells_per_radius=2)
    mat, g = setup.model.materials, setup.config["gravity"]
    depth = np.linspace(0.0, 6000.0, 13)
    with jax.enable_x64(True):
        mat64 = M.Hydrodynamic(M.constitutive.tillotson_table(("aluminium",), dtype="float64"), 0.0)

        one = jnp.zeros(1, jnp.int32)
        density = jax.jit(lambda p: mat64.density_at(one, p, jnp.zeros(1)))

        def rho(p):
            return float(density(jnp.array([p]))[0])

        ref = solve_ivp(lambda z, p: [rho(p[0]) * g], (0, 6000), [0.0], t_eval=depth, rtol=1e-10)
    p = vi.lithostatic(mat, 1, g, depth)
    np.testing.assert_allclose(p[1:], ref.y[0][1:], rtol=1e-6)
    assert p[-1] / (2700.0 * g * 6000.0) - 1 > 0.015


def target_alone(strength, well_balanced=False):
    """The 10-cell target, 2 radii wide and 12 deep, without the projectile's particles,
    after 3.4 s (the crater's growth time): the largest displacement, in cells."""
    setup = vi.vertical_impact(
        pi2=3e-3,
        cells_per_radius=10,
        width=2.0,
        depth=12.0,
        duration=3.4,
        frames=1,
        strength=strength,
        well_balanced=well_balanced,
    )
    keep = ~setup.projectile
    p = jax.tree.map(lambda a: a[keep], setup.state.particles)
    alone = setup._replace(state=M.init_state(p), projectile=setup.projectile[keep])
    states, _ = vi.run(alone)
    shift = np.abs(np.asarray(states[-1].particles.x) - np.asarray(states[0].particles.x))
    return shift.max() / setup.config["dx"]


def test_target_at_rest_without_the_projectile():
    """The target alone, a fluid (no strength at all), stands still under gravity (2.4 GPa
    at its floor) for the crater's growth time at 10 cells per radius: no particle moves
    by more than 0.01 cell (measured 3.5e-4, float32).  Each particle fills its lattice
    cell at the density of its lithostatic pressure; with the masses of the uncompressed
    density instead (the weight 3 % short of the pressure's gradient at the floor) the
    same column moved 2 cells."""
    moved = target_alone(0.0)
    assert moved < 1e-2, moved


@pytest.mark.validation
@pytest.mark.slow
def test_peak_pressure_near_field_and_decay():
    """Without gravity at 8 cells per radius: the near-field plateau (mean over the first
    radius below the impact point) within 15 % of the codes' 40.4 GPa of Pierazzo et al.
    (2008) (measured 42.7) and below the planar impedance match's 59.9 GPa; the peak
    pressure falls monotonically (in means over each projectile radius) from 1 to 10
    radii, with a decay exponent over 4-10 radii between 1 and 2 (measured 1.69, against
    the codes' 1.2 +- 0.1: the default artificial viscosity spreads the shock over the
    stencil's width and so attenuates it, see benchmarks/RESULTS.md)."""
    setup = vi.vertical_impact(pi2=0.0, cells_per_radius=8, width=12.0, depth=12.0)
    _, peak = vi.run(setup)
    pp = vi.peak_pressure(setup, peak)
    assert abs(pp.plateau / 40.4e9 - 1) < 0.15, pp.plateau
    assert pp.plateau < setup.config["planar_pressure"]
    means = [pp.pressure[(pp.depth >= k) & (pp.depth < k + 1)].mean() for k in range(1, 10)]
    assert np.all(np.diff(means) < 0), means
    assert 1.0 < pp.exponent < 2.0, pp.exponent


def test_bad_input_is_refused():
    with pytest.raises(ConfigError, match="projectile = 'cheese' is invalid: must be one of"):
        vi.vertical_impact("cheese")
    with pytest.raises(ConfigError, match="pi2 = -1.0 is invalid: must be a finite number >= 0"):
        vi.vertical_impact(pi2=-1.0)
    with pytest.raises(ConfigError, match="cells_per_radius = 1 is invalid: must be an integer"):
        vi.vertical_impact(cells_per_radius=1)
    with pytest.raises(ConfigError, match="width = 0.5 is invalid: must be > 1"):
        vi.vertical_impact(width=0.5)
