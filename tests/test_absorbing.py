"""Absorbing boundaries (Lysmer & Kuhlemeyer's dashpots): a plane wave leaves through them,
the implicit update solves its linear system, the nodal areas and normals of a face and of
the grazing patch's surfaces, derivatives, and the patch alone at rest with them."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SMALL

import jaxmpm
import jaxmpm.mpm as M
from jaxmpm.errors import ConfigError

E, NU, RHO = 1.0e9, 0.25, 2000.0
LAM, MU = E * NU / ((1 + NU) * (1 - 2 * NU)), E / (2 * (1 + NU))
CP, CS = np.sqrt((LAM + 2 * MU) / RHO), np.sqrt(MU / RHO)


def plane_wave(base, cells=100, width=6.0, density=RHO, block=0):
    """A compressional pulse ``v_y = -exp(-((y - y0) / width)^2)`` m/s (``width`` in
    cells, ``y0`` at 0.6 of the column) travelling down a column of ``cells`` unit cells,
    2 wide between slip walls (uniaxial strain: a plane P wave), 2 x 2 particles per
    cell, Courant 0.3; its stress ``sigma_yy = rho c_p v_y`` (and ``sigma_xx = lam
    eps_yy``) makes it a wave going one way.  The base at ``y = 0`` is ``base``:
    ``absorbing`` (dashpots of the column's own impedance, or of ``density``), ``sticky``
    or ``free``.  Run until the pulse's tail (4 widths behind its centre) has passed the
    base."""
    grid = M.Grid((0.0, 0.0), 1.0, (2, cells + 4))
    x = M.lattice((0, 0), (2.0, float(cells)), 0.5)
    vol = np.full(len(x), 0.25)
    y, y0 = x[:, 1], 0.6 * cells
    v = -np.exp(-(((y - y0) / width) ** 2))
    syy = RHO * CP * v
    stress = np.stack([LAM * syy / (LAM + 2 * MU), syy, 0 * y], -1)
    p = M.particles(x, np.stack([0 * y, v], -1), RHO * vol, vol, stress=stress)
    walls = M.BoxWalls((("slip", "slip"), ("sticky" if base == "sticky" else "none", "none")))
    bounds = (walls,)
    if base == "absorbing":
        bounds += (M.dashpots(grid, *M.face_points(grid, 1, "low"), density, CP, CS),)
    if block:
        grid = grid.sparse(p.x, block, 2.0)
    model = M.mpm_model(grid, M.LinearElastic(E, NU, RHO), p, courant=0.3, boundaries=bounds)
    n = int(np.ceil((y0 + 4 * width) / CP / model.dt))
    return model, M.init_state(p), n


@eqx.filter_jit
def run(model, state, n):
    return jax.lax.fori_loop(0, n, lambda i, s: M.step(model, s), state)


def reflected(base, **kw):
    model, state, n = plane_wave(base, **kw)
    e0 = M.total_energy(model, state)
    return float(M.total_energy(model, run(model, state, n)) / e0)


@pytest.mark.parametrize("cells, width", [(100, 6.0), (200, 12.0)])
def test_a_plane_wave_leaves_through_the_absorbing_base(cells, width):
    """The energy left in the column once the pulse has met the base: under 5 % with the
    dashpots (measured 0.13 % at 6 cells per pulse width and 0.03 % at 12: the remainder
    is the grid's dispersion, which falls with the resolution), all of it with a sticky or
    a free base (a reflection either way: within 0.2 %)."""
    r = reflected("absorbing", cells=cells, width=width)
    assert r < 0.05, r
    if cells == 100:
        assert r < 2e-3, r
        for base in ("sticky", "free"):
            assert abs(reflected(base, cells=cells, width=width) - 1.0) < 2e-3, base
    else:
        assert r < 0.5 * reflected("absorbing"), r


def test_a_mismatched_impedance_reflects_as_the_interface_formula_says():
    """Dashpots of ``Z' = rho' c_p`` on a medium of impedance ``Z``: a rigid-to-free family
    whose normal-incidence energy reflection is ``((Z - Z') / (Z + Z'))^2`` (1/9 for
    ``Z' = 2 Z`` or ``Z / 2``): within 0.01 of it."""
    for factor in (2.0, 0.5):
        want = ((1 - factor) / (1 + factor)) ** 2
        assert abs(reflected("absorbing", density=factor * RHO) - want) < 0.01, factor


def test_the_block_sparse_grid_absorbs_as_the_dense_one():
    model, state, n = plane_wave("absorbing")
    dense = run(model, state, n).particles
    model, state, n = plane_wave("absorbing", block=4)
    sparse = run(model, state, n).particles
    np.testing.assert_allclose(np.asarray(sparse.v), np.asarray(dense.v), atol=1e-12)


def test_the_implicit_update_solves_its_linear_system():
    """``absorb`` returns ``m v`` with ``(m I + dt C) v = p``, ``C = Z_p n n^T + Z_s (I -
    n n^T)``, against a dense solve; empty nodes off the surface keep zero."""
    rng = np.random.default_rng(0)
    k, dim, dt = 50, 3, 0.7
    n = rng.normal(size=(k, dim))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    zp, zs = rng.uniform(0, 5, k), rng.uniform(0, 5, k)
    m, p = rng.uniform(0.1, 2, k), rng.normal(size=(k, dim))
    m[0], p[0], zp[0], zs[0] = 0.0, 0.0, 0.0, 0.0
    grid = M.Grid((0.0, 0.0, 0.0), 1.0, (1, 1, 1))  # dense: the table is read as it is
    table = jnp.asarray(np.concatenate([n, zp[:, None], zs[:, None]], -1))
    got = np.asarray(M.Dashpots(table).absorb(grid, jnp.zeros((k, dim)), m, p, dt))
    for i in range(1, k):
        C = zp[i] * np.outer(n[i], n[i]) + zs[i] * (np.eye(dim) - np.outer(n[i], n[i]))
        v = np.linalg.solve(m[i] * np.eye(dim) + dt * C, p[i])
        np.testing.assert_allclose(got[i], m[i] * v, rtol=1e-12, atol=1e-14)
    assert np.all(got[0] == 0.0)


def test_a_face_gives_each_node_its_share_of_the_area():
    """The midpoint rule on a face of a 3D box: nodal areas ``dx^2`` inside, half on the
    face's edges, a quarter at its corners (exact for the linear shape functions), the
    face's normal, and no impedance off the face."""
    grid = M.Grid((0.0, 0.0, 0.0), 0.5, (3, 4, 2))
    pts, a, n = M.face_points(grid, 2, "high")
    t = np.asarray(M.dashpots(grid, pts, a, n, 1.0, 3.0, 1.0).table).reshape(4, 5, 3, 5)
    face = t[:, :, -1]
    want = np.full((4, 5), 0.25)
    want[[0, -1], :] /= 2
    want[:, [0, -1]] /= 2
    np.testing.assert_allclose(face[..., 3], 3.0 * want, rtol=1e-12)
    np.testing.assert_allclose(face[..., 4], want, rtol=1e-12)
    np.testing.assert_allclose(face[..., :3], np.broadcast_to([0, 0, 1.0], (4, 5, 3)), atol=1e-12)
    assert np.abs(t[:, :, :-1, 3:]).max() < 1e-12  # the high face's points sit just inside


def test_the_energy_left_differentiates_in_the_dashpots_impedance():
    """d(energy left)/d(dashpot density) at a mismatch (``1.5 rho``) by forward and
    reverse mode, against central differences (float64, step 1e-4 of the value)."""

    def left(rho):
        model, state, n = plane_wave("absorbing", cells=40, width=3.0, density=rho)
        return M.total_energy(model, run(model, state, n))

    rho = 1.5 * RHO
    h = 1e-4 * rho
    fd = (left(rho + h) - left(rho - h)) / (2 * h)
    fwd = jax.jvp(left, (jnp.asarray(rho),), (jnp.asarray(1.0),))[1]
    rev = jax.grad(left)(jnp.asarray(rho))
    assert float(fd) > 0
    np.testing.assert_allclose(float(fwd), float(fd), rtol=1e-5)
    np.testing.assert_allclose(float(rev), float(fwd), rtol=1e-10)


CFG = jaxmpm.GrazingConfig().replace(**SMALL)


def test_the_patch_surfaces_carry_their_area_and_point_out_of_the_patch():
    """The grazing patch's absorbing base and sides (one layer, so one impedance): the
    nodes' shear impedances sum to ``rho c_s`` times the surfaces' area (the base ``R_b^2
    dphi (sin lam_hi - sin lam_lo)``, each phi side ``(R^2 - R_b^2) / 2 dlam``, each lam
    side ``(R^2 - R_b^2) / 2 cos(lam) dphi``) to the midpoint rule's 1e-4, and the base's
    normals are radial (to 1e-3: the radial direction turns by ``dx / R_b`` over a
    node's support)."""
    R = jaxmpm.constants.SI["mars_radius"]
    cfg = CFG.replace(layers=(("soil", CFG.thickness),))
    p = jaxmpm.impact.patch(cfg)
    (f0, f1), (l0, l1) = p.s_edges[[0, -1]] / R, p.w_edges[[0, -1]] / R
    Rb = R - cfg.thickness
    base = Rb**2 * (f1 - f0) * (np.sin(l1) - np.sin(l0))
    sides = (R**2 - Rb**2) / 2 * (2 * (l1 - l0) + (f1 - f0) * (np.cos(l0) + np.cos(l1)))
    E, nu, rho = jaxmpm.impact.MATERIALS["soil"]
    cs = np.sqrt(E / (2 * (1 + nu)) / rho)
    for b, s, area in (
        ("absorbing", "absorbing", base + sides),
        ("absorbing", "roller", base),
        ("reflecting", "absorbing", sides),
    ):
        model = jaxmpm.impact.model_for(cfg.replace(base=b, sides=s))
        (d,) = [x for x in model.boundaries if isinstance(x, M.Dashpots)]
        t = np.asarray(d.table)
        np.testing.assert_allclose(t[:, 4].sum() / (rho * cs), area, rtol=1e-4)
        if s == "roller":
            nodes = np.asarray(model.grid.node_positions(jnp.float64)).reshape(-1, 3)
            on = t[:, 4] > 0
            radial = nodes[on] + [0.0, 0.0, R]
            radial /= np.linalg.norm(radial, axis=-1, keepdims=True)
            assert np.abs(np.sum(radial * t[on, :3], -1)).min() > 1 - 1e-3


def test_the_patch_alone_stays_at_rest_between_absorbing_surfaces():
    """The control run for 200 s (float64, 30 km spacing) with the absorbing base and
    sides: the balance field holds the patch's weight, the dashpots take none, and no
    particle moves by 1 % of the top layer's thickness (measured: 0.14 m at the default
    36 km spacing over the whole MPM phase, as with the reflecting base and rollers)."""
    cfg = CFG.replace(base="absorbing", sides="absorbing", mpm_duration=200.0)
    final, n = jax.jit(lambda: jaxmpm.outcome.control_final(cfg))()
    moved = np.linalg.norm(
        np.asarray(final.state.particles.x[:n]) - jaxmpm.impact.patch(cfg).x, axis=-1
    )
    assert moved.max() < 0.01 * cfg.layer_thicknesses[0], moved.max()


def test_absorbing_surfaces_need_the_balanced_rest():
    for name in ("base", "sides"):
        with pytest.raises(ConfigError, match=f"{name} = 'absorbing' is invalid"):
            CFG.replace(**{name: "absorbing", "rest": "plain"})


def test_the_fused_rules_carry_the_dashpots():
    """The hand-written adjoint and forward rules differentiate the absorbing step as JAX
    does (the energy left against the dashpots' density, at a mismatch): to 1e-12."""

    def left(rho, rule):
        model, state, n = plane_wave("absorbing", cells=40, width=3.0, density=rho)
        model = eqx.tree_at(lambda m: m.rule, model, rule)
        return M.total_energy(model, run(model, state, n))

    rho, one = jnp.asarray(1.5 * RHO), jnp.asarray(1.0)
    want = jax.grad(lambda r: left(r, M.Autodiff()))(rho)
    adjoint = jax.grad(lambda r: left(r, M.FusedAdjoint()))(rho)
    forward = jax.jvp(lambda r: left(r, M.FusedForward()), (rho,), (one,))[1]
    np.testing.assert_allclose(float(adjoint), float(want), rtol=1e-12)
    np.testing.assert_allclose(float(forward), float(want), rtol=1e-12)
