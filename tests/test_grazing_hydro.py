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


@pytest.mark.validation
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


@pytest.mark.validation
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


def _alone(cfg):
    """The patch's particles at the start and at the end of the control run of ``cfg``."""
    final, n = jax.jit(lambda: jaxmpm.outcome.control_final(cfg))()
    return jaxmpm.impact.patch(cfg).x, np.asarray(final.state.particles.x[:n])


@pytest.mark.parametrize("spacing, dtype", [(30e3, "float64"), (20e3, "float32")])
def test_the_patch_alone_stays_at_rest_within_a_hundredth_of_its_top_layer(spacing, dtype):
    """The control run for 200 s (hundreds of steps): with the patch held in the grid's
    balance (``rest = balanced``, the default) no particle moves by 1 % of the top layer's
    thickness (100 m; measured: round-off, below a metre in float32), at two spacings and
    both precisions; with the grid's force as it is (``plain``) the same patch sinks by
    kilometres, so the check can fail."""
    cfg = CFG.replace(spacing=spacing, dtype=dtype, mpm_duration=200.0)
    x0, x1 = _alone(cfg)
    moved = np.linalg.norm(x1 - x0, axis=-1).max()
    assert moved < 0.01 * cfg.layer_thicknesses[0], moved
    if spacing == 30e3:
        x0, x1 = _alone(cfg.replace(rest="plain"))
        assert np.linalg.norm(x1 - x0, axis=-1).max() > 1e3


def test_roller_sides_keep_the_patch_alone_inside_its_sides_where_free_sides_spread():
    """The patch alone (the control run) for 200 s, with the grid's force as it is (``rest
    = plain``, where the sides matter): under its own lithostatic stress a free edge pushes
    out, and particles cross the sides by several km (8-11 km, measured); with the roller
    sides (the default) no particle reaches them (the edge columns start half a particle
    spacing, 15 km, inside), and the patch sinks less (median 5.3 against 13 km)."""
    R = jaxmpm.constants.SI["mars_radius"]
    beyond, sank = {}, {}
    for sides in ("roller", "free"):
        cfg = CFG.replace(sides=sides, mpm_duration=200.0, rest="plain")
        p = jaxmpm.impact.patch(cfg)
        final, n = jax.jit(lambda cfg=cfg: jaxmpm.outcome.control_final(cfg))()
        rc = np.asarray(final.state.particles.x[:n]) + [0.0, 0.0, R]
        phi = np.arctan2(rc[:, 0], rc[:, 2]) * R
        lam = np.arctan2(rc[:, 1], np.hypot(rc[:, 0], rc[:, 2])) * R
        beyond[sides] = max(
            np.max(phi - p.s_edges[-1]),
            np.max(p.s_edges[0] - phi),
            np.max(lam - p.w_edges[-1]),
            np.max(p.w_edges[0] - lam),
        )
        r0 = np.linalg.norm(p.x + [0.0, 0.0, R], axis=-1)
        sank[sides] = np.median(r0 - np.linalg.norm(rc, axis=-1))
    assert beyond["free"] > 5e3, beyond
    assert beyond["roller"] < 0.0, beyond
    assert sank["roller"] < 0.6 * sank["free"], sank
