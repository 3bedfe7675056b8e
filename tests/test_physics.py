"""Validation against physics: Sulsky's disks, Hertz contact of 3D balls, a vibrating bar.

Numbers in the tolerances were measured with jaxmpm at the stated resolution (see the
notes in docs/physics.md, "Validation"); each bound sits just above the measurement with the
margin said, and each case also checks that the error falls as the resolution rises.
"""

import numpy as np
import pytest

import jaxmpm.scenarios as S
from jaxmpm.analysis import exchange_width, period
from jaxmpm.driver import run


def _run(name, **kw):
    setup = S.get(name).build(**kw)
    state, d = run(setup, progress=False)
    return setup, state, d


def _body_velocity(setup, d, b):
    m = np.asarray(setup.state.particles.mass)[setup.body_id == b].sum()
    return d["body_momentum"][:, b] / m


def _energy(d):
    return d["kinetic_energy"] + d["strain_energy"]


@pytest.fixture(scope="module", params=["musl", "usf"])
def disks(request):
    return _run("disks", scheme=request.param)


def test_disks_energy_exchange_as_sulsky(disks):
    setup, _, d = disks
    e = _energy(d)
    ke0 = d["kinetic_energy"][0]
    # Sulsky et al. (1994) Fig. 5: kinetic energy falls to near zero at maximum compression
    # while strain energy takes nearly all of it, then the exchange reverses.
    assert d["kinetic_energy"].min() < 0.1 * ke0
    assert d["strain_energy"].max() > 0.8 * ke0
    assert d["strain_energy"][0] == 0 and d["strain_energy"][-1] < 0.1 * ke0
    # total energy: 7.0% dip during contact at 20 cells (grid contact), back to 0.37%
    # (MUSL, which dissipates slightly) or 1.04% (USF, which gains slightly; Bardenhagen
    # 2002) after separation; bounds 7.5% and 0.5% / 1.5%.
    assert np.max(np.abs(e - e[0])) / e[0] < 0.075
    final = {"musl": 0.005, "usf": 0.015}[setup.model.scheme]
    assert abs(e[-1] - e[0]) / e[0] < final


def test_disks_momentum_conserved_to_roundoff(disks):
    setup, _, d = disks
    p = d["momentum"]
    scale = d["mass"][0] * 0.1  # total mass times one velocity component
    assert np.max(np.abs(p - p[0])) < 1e-12 * scale
    assert np.max(np.abs(d["mass"] - d["mass"][0])) == 0


def test_disks_separate_with_velocities_reversed(disks):
    setup, state, d = disks
    for b, sign in ((0, 1.0), (1, -1.0)):
        v = _body_velocity(setup, d, b)
        np.testing.assert_allclose(v[0], sign * np.array([0.1, 0.1]))
        # measured -0.0938 (musl) / -0.0943 (usf) per component: 6% of the kinetic
        # energy stays in vibration; require reversal with at least 85% of the speed.
        assert np.all(-sign * v[-1] > 0.085) and np.all(-sign * v[-1] < 0.1)
    x = np.asarray(state.particles.x)
    gap = np.linalg.norm(x[setup.body_id == 0].mean(0) - x[setup.body_id == 1].mean(0))
    assert gap > 0.4 + 0.05  # centres further apart than touching disks plus a cell


@pytest.mark.slow
def test_disks_energy_dip_falls_with_resolution():
    dips = []
    for cells in (20, 40):
        _, _, d = _run("disks", cells=cells)
        e = _energy(d)
        dips.append(np.max(np.abs(e - e[0])) / e[0])
    assert dips[1] < dips[0]  # measured 7.0% -> 5.7%


@pytest.mark.validation
@pytest.mark.slow
def test_balls3d_energy_momentum_and_hertz_convergence():
    R, E, nu, rho, u = 0.1, 1e7, 0.3, 1000.0, 2.0
    h = S.hertz_contact(R, E, nu, rho, 2 * u)
    th, dh = S.hertz_velocity_history(h)
    hertz = exchange_width(th, dh / 2)  # ball velocity = relative velocity / 2
    errors = []
    for res in (4, 6, 8):
        setup, _, d = _run("balls3d", cells_per_radius=res, t_end=0.02)
        e = _energy(d)
        # measured 1.7% / 2.0% / 2.5% peak drift through contact and rebound
        assert np.max(np.abs(e - e[0])) / e[0] < 0.03, res
        scale = d["mass"][0] * u
        assert np.max(np.abs(d["momentum"] - d["momentum"][0])) < 1e-12 * scale
        v = _body_velocity(setup, d, 0)[:, 0]
        assert v.min() < -0.9 * u  # rebound: the velocity reverses to 90%+ of the speed
        errors.append(exchange_width(d["time"], v) / hertz - 1)
    errors = np.abs(errors)
    # measured 33% / 22% / 14%: first order in dx (grid contact starts a cell early)
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 0.18


@pytest.mark.slow
def test_bar_period_converges_to_analytic():
    Ta = S.bar_period(1.0, 1e6, 0.0, 1000.0)
    errs = []
    for cells in (10, 20, 40):
        _, _, d = _run("bar", cells_per_length=cells)
        errs.append(abs(period(d["time"], d["momentum"][:, 0]) / Ta - 1))
    # measured 0.37%, 0.086%, 0.021%: second order
    assert errs[2] < 0.02 and errs[0] > errs[1] > errs[2]
    assert errs[0] / errs[2] > 8


@pytest.mark.slow
def test_float32_runs_and_agrees_with_float64():
    _, s32, d32 = _run("disks", dtype="float32", t_end=2.0)
    _, s64, d64 = _run("disks", dtype="float64", t_end=2.0)
    assert s32.particles.x.dtype == np.float32
    np.testing.assert_allclose(
        np.asarray(s32.particles.x), np.asarray(s64.particles.x), atol=1e-4
    )  # 1e-4 m = 0.2% of a cell after 260 steps
    np.testing.assert_allclose(d32["kinetic_energy"], d64["kinetic_energy"], rtol=1e-3)
