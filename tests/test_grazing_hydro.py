"""The grazing impact with the hydrodynamic material (the default physics): Tillotson
pressure, strength with melting, internal energy and artificial viscosity, end to end and
differentiated.  The reduced configuration of the other pipeline tests, 30 km spacing."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SMALL

import jaxmpm
from jaxmpm.mpm import Hydrodynamic

CFG = jaxmpm.GrazingConfig().replace(**{**SMALL, "physics": "hydrodynamic"})
P0 = CFG.nominal()

# one test process builds this module's fixtures once: its tests run together under
# pytest -n (--dist loadgroup, pyproject.toml)
pytestmark = pytest.mark.xdist_group("grazing_hydro")


def test_hydrodynamic_is_the_default_physics():
    assert jaxmpm.GrazingConfig().physics == "hydrodynamic"
    assert isinstance(jaxmpm.impact.model_for(CFG).materials, Hydrodynamic)


def test_initial_state_is_in_equation_of_state_equilibrium():
    """The particles start where the equation of state gives the initial stress: the
    patch's lithostatic pressure (0 at the surface to MPa at depth), zero in the impactor
    (float64: to 1e-9 of the largest pressure)."""
    start = jaxmpm.impact.initial(P0, CFG)
    model = jaxmpm.impact.model_for(CFG)
    p = start.coupled.state.particles
    want = -jnp.mean(p.stress[:, :3], axis=-1)
    got = model.materials.eos.pressure(p.material, p.density, p.energy)
    assert float(want.max()) > 1e8
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), atol=1e-9 * float(want.max()))


@pytest.fixture(scope="module")
def outcome():
    return jaxmpm.simulate(P0, CFG, control=jaxmpm.control_run(CFG))


@pytest.mark.slow
def test_hydrodynamic_impact_runs_end_to_end(outcome):
    """The run finishes with a finite outcome; the shocked material heats: the impactor's
    particles carry specific energies of MJ/kg (a 10 km/s impact deposits of order
    ``v^2 / 8`` = 12 MJ/kg in each body)."""
    final = outcome.final.state.particles
    assert np.all(np.isfinite(np.asarray(final.energy)))
    assert float(jnp.max(final.energy)) > 1e6
    for k in ("length", "max_depth", "volume"):
        assert np.isfinite(float(getattr(outcome.trench, k)))


@pytest.mark.slow
def test_budget_records_shock_pressure_and_melting(outcome):
    """The budget's peak pressure reaches tens of GPa or more (planar impedance match of
    basalt on basalt at 10 km/s: about 150 GPa; measured 390 GPa here, viscosity included),
    and part of the basalt impactor melts (a planar 10 km/s shock leaves of order
    ``v^2 / 8`` = 12 MJ/kg, far above its 1.6 MJ/kg melt energy; measured: 4 of its 33
    particles at this resolution, where the impactor is smaller than a cell and its shock is
    not resolved), and so do ice (melt energy 0.45 MJ/kg) and topsoil."""
    b = outcome.budget
    names = jaxmpm.impact.material_names(CFG)
    melted = np.asarray(b["melted_mass"])
    assert melted.shape == (len(b["time"]), len(names)) and np.all(melted >= 0)
    assert float(np.max(b["peak_pressure"])) > 3e10
    for name in ("basalt", "ice", "topsoil"):
        assert melted[-1, names.index(name)] > 0, name


@pytest.mark.slow
def test_hydrodynamic_forward_and_reverse_gradients_agree():
    """The gradient of the trench's smooth volume with respect to the impact parameters by
    forward mode (the fused forward rule) and by reverse mode (the hand-written adjoint with
    checkpoints) agree to 1e-6 (float64; both differentiate the same program)."""

    def loss(mode):
        c = jaxmpm.control_run(CFG)

        def f(x):
            params = jaxmpm.ImpactParams(x[0], x[1], x[2], P0.density, P0.azimuth)
            out = jaxmpm.simulate(params, CFG, mode=mode, control=c, flights=False)
            return out.trench.soft_volume / 1e15

        return f

    x = jnp.asarray([P0.angle, P0.speed, P0.mass])
    gf = jax.jit(jax.jacfwd(loss(jaxmpm.ForwardMode())))(x)
    gr = jax.jit(jax.grad(loss(jaxmpm.ReverseMode("sqrt"))))(x)
    assert np.all(np.isfinite(np.asarray(gf))) and np.any(np.asarray(gf) != 0)
    np.testing.assert_allclose(np.asarray(gr), np.asarray(gf), rtol=1e-6)
