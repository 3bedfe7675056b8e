"""The hydrodynamic material (equation-of-state pressure, Jaumann deviator with strength,
internal energy, artificial viscosity): its pointwise step against closed forms, the planar
Noh problem against its exact solution, and its derivatives."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmpm.mpm as M
from jaxmpm.errors import ConfigError

GAMMA = 5.0 / 3.0
ONE = jnp.zeros(1, jnp.int32)
Z = jnp.zeros(1)  # no damage


def gas(cq=1.5, cl=0.06):
    return M.Hydrodynamic(M.IdealGas(GAMMA, 1.0), 0.0, viscosity=M.ArtificialViscosity(cq, cl))


def solid(G=30e9, Y=1e8, melt=None):
    eos = M.IdealGas(2.0, 3000.0)  # any p(rho, e) will do for the deviator's tests
    strength = M.DruckerPrager(Y, 0.0, Y, 1e20)
    return M.Hydrodynamic(eos, G, strength=strength, melt_energy=melt)


def test_adiabatic_compression_follows_the_adiabat():
    """Uniform compression of an ideal gas without viscosity: ``p V^gamma`` stays
    constant.  The energy update is the trapezoid rule in the pressure, second order in
    ``dt``: 500 steps of ``dt |tr D| = 1e-3`` to 40 % compression hold the adiabat to
    1e-6 (measured 5e-8)."""
    h = gas(0.0, 0.0)
    p0 = 2.0 / 3.0
    S, V, m, e = jnp.array([[-p0, -p0, 0.0]]), jnp.ones(1), jnp.ones(1), jnp.ones(1)
    L = jnp.array([[[-1.0, 0.0], [0.0, 0.0]]])
    for _ in range(500):
        S, V, e, _ = h.step(ONE, L, 1e-3, S, V, m, e, Z, 1.0)
    p = -float(S[0, :2].mean())
    np.testing.assert_allclose(p * float(V[0]) ** GAMMA, p0, rtol=1e-6)
    np.testing.assert_allclose(p, (GAMMA - 1) * float(e[0]) / float(V[0]), rtol=1e-12)


def test_jaumann_rate_rotates_the_deviator():
    """A pure spin rotates the stress (objectivity): after a quarter turn the deviator is
    ``R s R^T``.  Forward Euler in the rate grows its norm by ``(1 + (2 w dt)^2)^(n/2)``
    (the in-plane normal components turn at ``2 w``), so the error is first order: about
    ``2 (w t)^2 / n`` of its size, 2.5e-3 at 2,000 steps, halving with twice the steps."""
    h = solid(Y=1e30)
    s0 = jnp.array([[1e6, -1e6, 0.0, 0.0, 0.0, 3e5]])  # xx, yy, zz, yz, zx, xy [Pa]
    w, t = 1.0, np.pi / 2  # [rad/s] about z, a quarter turn
    L = jnp.array([[[0.0, -w, 0.0], [w, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    R = np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])
    s = np.asarray(M.constitutive.voigt_to_tensor(s0, 3))[0]
    want = R @ s @ R.T
    errors = []
    for n in (2000, 4000):
        S, V, m, e = s0, jnp.ones(1), jnp.full(1, 3000.0), jnp.zeros(1)
        step = jax.jit(lambda S, V, e: h.step(ONE, L, t / n, S, V, m, e, Z, 1.0)[:3])
        for _ in range(n):  # the gas EOS at e = 0 gives p = 0: the stress stays deviatoric
            S, V, e = step(S, V, e)
        got = np.asarray(M.constitutive.voigt_to_tensor(S, 3))[0]
        errors.append(np.abs(got - want).max() / np.abs(s).max())
        np.testing.assert_allclose(errors[-1], 2 * (w * t) ** 2 / n, rtol=0.2)
    np.testing.assert_allclose(errors[0] / errors[1], 2.0, rtol=0.05)


def test_strength_bounds_the_deviator_and_melting_removes_it():
    """Shear past yield: the von Mises stress is returned to ``Y``; at the melt energy the
    strength is zero (Ohnaka-type softening), and it is unchanged well below it."""
    Y = 1e8
    L = jnp.array([[[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])  # simple shear
    S, V, m = jnp.zeros((1, 6)), jnp.ones(1), jnp.full(1, 3000.0)
    vm = M.constitutive.von_mises
    for melt, e, want in ((None, 0.0, Y), (1e6, 1e6, 0.0), (1e6, 1e-3, Y)):
        h = solid(Y=Y, melt=melt)
        Sn, _, _, _ = h.step(ONE, L, 1e-2, S, V, m, jnp.full(1, e), Z, 1.0)  # 2 G dt = 6e8 > Y
        np.testing.assert_allclose(float(vm(Sn)[0]), want, rtol=1e-9, atol=1e-6)
    h = solid(melt=1e6)
    np.testing.assert_array_equal(
        np.asarray(h.melted(jnp.zeros(3, jnp.int32), jnp.array([0.0, 0.999e6, 1e6]))),
        [False, False, True],
    )


def test_damage_interpolates_intact_and_damaged_strength():
    """Collins, Melosh & Ivanov's yield surface at chosen pressures against the formulas
    written out: Lundborg intact (D = 0), the damaged Drucker-Prager line capped by it
    (D = 1), their mix at D = 0.4, and the tensile branch."""
    y0, mu_i, ym, c, mu_d, T = 10e6, 1.5, 3.5e9, 1e5, 0.6, 5e6
    dmg = M.constitutive.Damage(y0, mu_i)
    dp = M.DruckerPrager(c, mu_d, ym, T)
    mat = jnp.zeros(4, jnp.int32)
    p = jnp.array([1e8, 1e9, 1e10, -2e6])
    lund = y0 + mu_i * p / (1 + mu_i * p / (ym - y0))
    lund = np.where(p >= 0, lund, y0 * (1 + p / T))
    damaged = np.minimum(np.clip(c + mu_d * np.maximum(p, -T), 0, ym), lund)
    for D, want in ((0.0, lund), (1.0, damaged), (0.4, 0.6 * lund + 0.4 * damaged)):
        got = dmg.yield_stress(dp, mat, p, jnp.full(4, D))
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-12)


def test_damage_grows_with_plastic_strain_and_on_tensile_failure():
    """One step of simple shear past the intact strength: the damage is the equivalent
    plastic strain ``(q* - Y) / (3 G)`` over the failure strain; a particle pulled into
    tension past ``T`` is fully damaged."""
    G, y0, eps_f = 30e9, 1e8, 1e-3
    eos = M.IdealGas(2.0, 3000.0)
    strength = M.DruckerPrager(y0, 0.0, y0, 1e20)
    h = M.Hydrodynamic(
        eos, G, strength=strength, damage=M.constitutive.Damage(y0, 0.0, eps_f, 0.0, 0.0)
    )
    L = jnp.array([[[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    m = jnp.full(1, 3000.0)
    dt = 1e-2  # shear strain rate 1/s: q* = sqrt(3) G dt
    _, _, _, D = h.step(ONE, L, dt, jnp.zeros((1, 6)), jnp.ones(1), m, jnp.zeros(1), Z, 1.0)
    q_star = np.sqrt(3.0) * G * dt
    np.testing.assert_allclose(float(D[0]), min(1.0, (q_star - y0) / (3 * G) / eps_f), rtol=1e-9)
    weak = M.Hydrodynamic(
        M.IdealGas(2.0, 3000.0),
        G,
        strength=M.DruckerPrager(1e6, 0.5, 1e9, 1e6),
        damage=M.constitutive.Damage(1e7, 1.0),
    )
    # in tension: the gas law at e = -1e4 J/kg gives p = (gamma - 1) rho e = -3e7 Pa,
    # beyond the tensile strength of 1e6 Pa
    e = jnp.full(1, -1e4)
    _, _, _, D = weak.step(
        ONE, jnp.zeros((1, 3, 3)), 1e-3, jnp.zeros((1, 6)), jnp.ones(1), m, e, Z, 1.0
    )
    assert float(D[0]) == 1.0


def noh(cells, t_end=0.6, courant=0.2, ppc=2, steps=None):
    """The planar Noh problem (Noh 1987), quasi-1D in 2D: cold ideal gas (gamma = 5/3,
    rho = 1, e = 0) on ``[-1, 1]`` with velocity ``-sign(x)``; the two halves meet at 0.
    Exact: a shock moving out at 1/3 behind which the gas is at rest with rho = 4,
    e = 1/2, p = 4/3."""
    dx = 1.0 / cells
    ny = 4
    grid = M.Grid((-1.5, 0.0), dx, (3 * cells, ny))
    x = M.lattice((-1.0, 0.0), (1.0, ny * dx), dx / ppc, origin=(-1.5, 0.0))
    vol = (dx / ppc) ** 2
    v = np.where(x[:, :1] < 0, 1.0, -1.0) * np.array([1.0, 0.0])
    p = M.particles(x, v, vol, vol)
    walls = M.BoxWalls((("none", "none"), ("slip", "slip")))
    # the cold gas has no sound speed: the time step from the post-shock state (c + |v|
    # <= 2 everywhere)
    model = M.mpm_model(grid, gas(), p, dt=courant * dx / 2.0, boundaries=(walls,))
    n = steps if steps is not None else int(round(t_end / model.dt))
    return model, M.init_state(p), n


@eqx.filter_jit
def run(model, state, n):
    return jax.lax.fori_loop(0, n, lambda i, s: M.step(model, s), state)


def shocked(model, state):
    q = state.particles
    x = np.abs(np.asarray(q.x[:, 0]))
    return x, np.asarray(q.density), np.asarray(q.energy), -np.asarray(q.stress[:, :2]).mean(1)


@pytest.mark.parametrize("cells", [64, pytest.param(128, marks=pytest.mark.slow)])
def test_noh_problem(cells):
    """Post-shock density, energy and pressure within 3 % of the exact 4, 1/2, 4/3 (mean
    over 0.05 < |x| < 0.15, away from the centre's wall heating, which every
    artificial-viscosity scheme shows); the shock front (the outermost bin above the mean
    of the two densities) at 1/3 t within 2 cells; total energy conserved to 1 %.  At 64
    and 128 cells per unit, 2 particles per cell and axis, Courant number 0.2 of
    ``c + |v| <= 2``: measured density 4.04 and 4.00, energy 0.499 and 0.497."""
    model, s0, n = noh(cells)
    s = run(model, s0, n)
    x, rho, e, p = shocked(model, s)
    sel = (x > 0.05) & (x < 0.15)
    assert sel.sum() > 50
    np.testing.assert_allclose(rho[sel].mean(), 4.0, rtol=0.03)
    np.testing.assert_allclose(e[sel].mean(), 0.5, rtol=0.03)
    np.testing.assert_allclose(p[sel].mean(), 4.0 / 3.0, rtol=0.03)
    dx = model.grid.dx
    bins = np.arange(0.0, 0.5, dx)
    idx = np.digitize(x, bins) - 1
    prof = np.array(
        [rho[idx == i].mean() if np.any(idx == i) else 0.0 for i in range(len(bins) - 1)]
    )
    front = bins[np.nonzero(prof > 2.5)[0].max() + 1]
    t = float(s.time)
    assert abs(front - t / 3.0) <= 2 * dx, (front, t / 3.0)
    E0, E1 = (float(M.total_energy(model, st)) for st in (s0, s))
    assert abs(E1 - E0) < 0.01 * E0, (E0, E1)


def test_bad_hydro_input_is_refused():
    with pytest.raises(ConfigError, match="gamma of material 'gas0' = 1.0 is invalid: must be > 1"):
        M.IdealGas(1.0, 1.0)
    with pytest.raises(ConfigError, match="artificial viscosity quadratic = -1.0 is invalid"):
        M.ArtificialViscosity(-1.0, 0.06)
    with pytest.raises(ConfigError, match="shear_modulus of material 'gas0' = -1.0"):
        M.Hydrodynamic(M.IdealGas(GAMMA, 1.0), -1.0)


@pytest.fixture(scope="module")
def hypervelocity():
    """A basalt block (Tillotson, shear modulus, intact and damaged strength, melting) hit by
    a basalt ball at 5 km/s, in 3D, a few steps after contact: compressed and expanded
    Tillotson states, viscosity, yield and the Jaumann rate all active.  Random tangents
    on every differentiable field."""
    eos = M.constitutive.tillotson_table(("basalt",))
    mat = M.Hydrodynamic(
        eos,
        22e9,
        strength=M.DruckerPrager(1e5, 0.6, 3.5e9, 1e7),
        melt_energy=5e6,
        damage=M.constitutive.Damage(1e7, 1.2),
    )
    dx = 0.1
    grid = M.Grid((0.0, 0.0, 0.0), dx, (6, 6, 7))
    block = M.lattice((0.1, 0.1, 0.1), (0.5, 0.5, 0.3), dx / 2, origin=(0, 0, 0))
    ball = M.ball((0.3, 0.3, 0.36), 0.06, dx / 2, origin=(0, 0, 0))
    x = np.concatenate([block, ball])
    v = np.zeros_like(x)
    v[len(block) :, 2] = -5e3
    vol = (dx / 2) ** 3
    p = M.particles(x, v, 2700.0 * vol, vol)
    model = M.mpm_model(grid, mat, p, courant=0.2)
    state = run(model, M.init_state(p), 6)
    rng = np.random.default_rng(1)
    fields = ("x", "v", "mass", "volume", "stress", "energy", "damage")
    scale = {f: float(jnp.std(getattr(state.particles, f))) + 1.0 for f in fields}
    t = tuple(
        jnp.asarray(1e-3 * scale[f] * rng.standard_normal(getattr(state.particles, f).shape))
        for f in fields
    )
    return model, state, t


def _fields(model, state, n=2):
    fields = ("x", "v", "mass", "volume", "stress", "energy", "damage")

    def f(leaves):
        p = eqx.tree_at(lambda q: tuple(getattr(q, k) for k in fields), state.particles, leaves)
        s = run(model, eqx.tree_at(lambda s: s.particles, state, p), n)
        return tuple(getattr(s.particles, k) for k in fields)

    return f, tuple(getattr(state.particles, k) for k in fields)


def _close(a, b, rtol):
    for x, y in zip(a, b):
        x, y = np.asarray(x), np.asarray(y)
        assert np.max(np.abs(x - y)) <= rtol * max(np.max(np.abs(y)), 1e-300)


@pytest.mark.slow
def test_hypervelocity_state_is_shocked(hypervelocity):
    """The fixture does what it says: pressures of GPa (compressed Tillotson), heated
    particles, and some at the yield limit."""
    model, state, _ = hypervelocity
    p = state.particles
    pressure = -np.asarray(p.stress[:, :3]).mean(1)
    assert pressure.max() > 1e9 and np.asarray(p.energy).max() > 1e3
    D = np.asarray(p.damage)
    assert D.max() == 1.0 and np.any((D > 0) & (D < 1))  # damaged, and damaging


@pytest.mark.validation
@pytest.mark.slow
def test_fused_rules_cover_the_hydrodynamic_step(hypervelocity):
    """The fused forward rule's tangents and the hand-written adjoint's cotangents through
    two hydrodynamic steps equal JAX's own to round-off (1e-10 of each field's largest)."""
    import dataclasses

    model, state, t = hypervelocity
    f, x0 = _fields(model, state)
    ff, _ = _fields(dataclasses.replace(model, rule=M.FusedForward()), state)
    fa, _ = _fields(dataclasses.replace(model, rule=M.FusedAdjoint()), state)
    _, ta = jax.jvp(f, (x0,), (t,))
    _, tf = jax.jvp(ff, (x0,), (t,))
    _close(tf, ta, 1e-10)
    y, pull = jax.vjp(f, x0)
    _, pull_fused = jax.vjp(fa, x0)
    ct = tuple(jnp.asarray(np.random.default_rng(2).standard_normal(a.shape)) for a in y)
    _close(pull_fused(ct)[0], pull(ct)[0], 1e-10)


@pytest.mark.slow
def test_hydrodynamic_gradient_matches_finite_differences(hypervelocity):
    """d/d(impact speed) and d/d(Tillotson A) of the target's kinetic plus internal energy
    after two more steps, by reverse mode, against central differences in float64
    (relative step 1e-6; agreement to 1e-5)."""
    model, state, _ = hypervelocity
    hit = np.asarray(state.particles.v[:, 2]) < -1e3

    def loss(speed, A):
        eos = eqx.tree_at(lambda e: e.A, model.materials.eos, A)
        m = eqx.tree_at(lambda m: m.materials.eos, model, eos)
        v = state.particles.v * jnp.where(jnp.asarray(hit)[:, None], speed, 1.0)
        s = run(m, eqx.tree_at(lambda s: s.particles.v, state, v), 2)
        q = s.particles
        return jnp.sum(q.mass * (0.5 * jnp.sum(q.v**2, -1) + q.energy)) / 1e6

    x = (jnp.asarray(1.0), model.materials.eos.A)
    g = jax.grad(loss, argnums=(0, 1))(*x)
    for i, h in ((0, 1e-6), (1, 1e-6 * float(x[1][0]))):
        up = [x[0], x[1]]
        dn = [x[0], x[1]]
        up[i], dn[i] = up[i] + h, dn[i] - h
        fd = (loss(*up) - loss(*dn)) / (2 * h)
        np.testing.assert_allclose(np.asarray(g[i]).sum(), float(np.asarray(fd).sum()), rtol=1e-5)


@pytest.mark.validation
@pytest.mark.slow
@pytest.mark.parametrize("path", ["compressed", "across the blend"])
def test_step_gradients_through_eos_viscosity_and_damage(path):
    """Twenty hydrodynamic steps of one basalt particle (Tillotson, viscosity, Drucker-Prager
    strength with damage) under a prescribed velocity gradient with shear: the derivatives of
    its final pressure, energy and damage with respect to the rate's scale and Tillotson's
    ``A``, by forward and reverse mode, against central differences (relative step 1e-6)
    to 1e-6, in float64.  ``compressed``: from rest, compression (eta 1 -> 1.06) with the
    viscosity on, the shear yielding and the damage growing, all in the compressed branch.
    ``across the blend``: from a hot compressed state (eta = 1.02, e 0.04 (E_cv - E_iv)
    above E_iv, inside the rounded corner of the hybrid weight) an expansion to eta = 0.96
    that crosses eta = 1 into the hybrid region while the energy falls through E_iv."""
    with jax.enable_x64(True):
        eos = M.constitutive.tillotson_table(("basalt",), dtype="float64")
        rho0, E_iv, E_cv = (float(getattr(eos, f)[0]) for f in ("rho0", "E_iv", "E_cv"))
        mat = M.Hydrodynamic(
            eos,
            22e9,
            strength=M.DruckerPrager(1e6, 0.1, 2e8, 1e6),
            damage=M.constitutive.Damage(1e6, 0.5, 0.05),
            dtype="float64",
        )
        dt, n = 1e-5, 20
        compress = path == "compressed"
        rate = (-1.0 if compress else 1.0) * 0.003 / dt
        L0 = jnp.asarray(
            [[[rate / 3, 0.5 * abs(rate), 0.0], [0.0, rate / 3, 0.0], [0, 0, rate / 3]]]
        )
        eta0, e0 = (1.0, 0.0) if compress else (1.02, E_iv + 0.04 * (E_cv - E_iv))
        m = jnp.full(1, rho0)  # a cubic metre at rho0
        one = jnp.zeros(1, jnp.int32)

        def run(scale, A):
            h = eqx.tree_at(lambda h: h.eos.A, mat, A)
            p0 = h.eos.pressure(one, jnp.full(1, eta0 * rho0), jnp.full(1, e0))
            S = jnp.concatenate([jnp.broadcast_to(-p0[:, None], (1, 3)), jnp.zeros((1, 3))], 1)
            V, E, D = jnp.full(1, 1.0 / eta0), jnp.full(1, e0), jnp.zeros(1)
            return jax.lax.fori_loop(  # a loop, not unrolled: XLA's fusion of 20 unrolled
                # steps duplicated their producers until the compiler ran out of memory
                0,
                n,
                lambda _, c: h.step(one, scale * L0, dt, c[0], c[1], m, c[2], c[3], 1.0),
                (S, V, E, D),
            )

        def out(scale, A):
            S, V, E, D = run(scale, A)
            return jnp.stack([-jnp.mean(S[0, :3]) / 1e9, E[0] / 1e6, D[0]])

        S, V, E, D = run(1.0, eos.A)
        eta1 = float(1.0 / V[0])
        if compress:
            assert eta1 > 1.05 and 0 < float(D[0]) < 1
        else:  # the path crosses eta = 1 and E_iv, and ends inside the hybrid region
            assert eta1 < 0.97 and float(E[0]) < E_iv < e0
        f = jax.jit(out)
        x = (jnp.float64(1.0), eos.A)
        fwd = jax.jit(jax.jacfwd(out, argnums=(0, 1)))(*x)
        rev = jax.jit(jax.jacrev(out, argnums=(0, 1)))(*x)
        for i, h in ((0, 1e-6), (1, 1e-6 * float(x[1][0]))):
            up, dn = list(x), list(x)
            up[i], dn[i] = up[i] + h, dn[i] - h
            fd = (np.asarray(f(*up)) - np.asarray(f(*dn))) / (2 * h)
            for g in (fwd, rev):
                got = np.asarray(g[i]).reshape(3, -1).sum(-1)
                np.testing.assert_allclose(got, fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max())
