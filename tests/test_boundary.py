"""Boundary conditions: ``project`` semantics, ``ReflectingSphere``, ``BoxWalls`` and
``SphericalSides``."""

import itertools

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import elastic, small_grid
from hypothesis import given
from hypothesis import strategies as st

import jaxmpm
from jaxmpm.mpm import BoxWalls, ReflectingSphere, SphericalSides
from jaxmpm.mpm._boundary import project

EPS = np.finfo(np.float64).eps
# No values near the subnormal range: XLA on the CPU flushes subnormals to zero.
COMPONENT = st.one_of(st.just(0.0), st.floats(1e-6, 1e3), st.floats(-1e3, -1e-6))
UNIT = st.one_of(st.just(0.0), st.floats(1e-3, 1.0), st.floats(-1.0, -1e-3))


@st.composite
def velocities_and_normals(draw, dim):
    n = 6
    v = np.array([[draw(COMPONENT) for _ in range(dim)] for _ in range(n)])
    raw = np.array([[draw(UNIT) for _ in range(dim)] for _ in range(n)])
    norm = np.linalg.norm(raw, axis=-1, keepdims=True)
    raw = np.where(norm > 0.1, raw, np.eye(dim)[0])  # too short to normalise: use e_x
    return v, raw / np.linalg.norm(raw, axis=-1, keepdims=True)


def _proj(kind, v, n):
    out = project(kind, jnp.asarray(v), jnp.asarray(n))
    assert out.shape == v.shape and out.dtype == jnp.float64
    return np.asarray(out)


# |v . n| after a projection is a few roundings of |v| (two dot products and a subtraction)
def _tol(v):
    return 16 * EPS * np.linalg.norm(v, axis=-1)


def _tangential(v, n):
    return v - n * np.sum(v * n, -1, keepdims=True)


@pytest.mark.parametrize("dim", [2, 3])
@given(data=st.data())
def test_project_semantics(dim, data):
    v, n = data.draw(velocities_and_normals(dim))
    vn = np.sum(v * n, -1)

    assert np.all(_proj("sticky", v, n) == 0.0)

    slip = _proj("slip", v, n)
    assert np.all(np.abs(np.sum(slip * n, -1)) <= _tol(v))
    np.testing.assert_allclose(_tangential(slip, n), _tangential(v, n), rtol=0, atol=_tol(v).max())

    sep = _proj("separate", v, n)
    # classify with a margin: XLA may round v . n differently (e.g. with an FMA) from NumPy
    leaving, entering = vn > _tol(v), vn < -_tol(v)
    np.testing.assert_array_equal(sep[leaving], v[leaving])  # motion out of the obstacle kept
    grazing = ~leaving & ~entering
    np.testing.assert_allclose(sep[grazing], v[grazing], rtol=0, atol=_tol(v).max())
    assert np.all(np.abs(np.sum(sep[entering] * n[entering], -1)) <= _tol(v[entering]))
    np.testing.assert_allclose(sep[entering], slip[entering], rtol=0, atol=_tol(v).max())


def test_project_examples():
    n = np.array([[0.0, 1.0]] * 3)
    v = np.array([[2.0, -3.0], [2.0, 3.0], [2.0, 0.0]])
    np.testing.assert_array_equal(_proj("slip", v, n), [[2, 0], [2, 0], [2, 0]])
    np.testing.assert_array_equal(_proj("separate", v, n), [[2, 0], [2, 3], [2, 0]])
    np.testing.assert_array_equal(_proj("sticky", v, n), np.zeros((3, 2)))


@pytest.mark.parametrize("kind", ["none", "bouncy", ""])
def test_project_rejects_unknown_kinds(kind):
    with pytest.raises(jaxmpm.ConfigError, match="boundary kind"):
        project(kind, jnp.zeros((1, 2)), jnp.ones((1, 2)))


# ------------------------------------------------------------------------ reflecting sphere
def sphere_points(dim, rng, centre, radius, count, lo, hi):
    """Points at distances in [lo, hi) * radius from the centre, random directions."""
    d = rng.normal(size=(count, dim))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return centre + d * radius * rng.uniform(lo, hi, (count, 1)), d


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("where", ["particles", "grid"])
def test_reflecting_sphere(dim, where):
    rng = np.random.default_rng(dim)
    centre, radius = np.array([0.3, -0.2, 0.1][:dim]), 0.7
    sphere = ReflectingSphere(jnp.asarray(centre), jnp.asarray(radius))
    x_in, r_in = sphere_points(dim, rng, centre, radius, 40, 0.05, 0.98)
    x_out, r_out = sphere_points(dim, rng, centre, radius, 40, 1.02, 2.0)
    x = np.concatenate([x_in, x_out])
    r = np.concatenate([r_in, r_out])
    v = rng.normal(size=x.shape)
    v[::2] -= (
        2
        * r[::2]
        * np.sum(v[::2] * r[::2], -1, keepdims=True)
        * (np.sum(v[::2] * r[::2], -1, keepdims=True) > 0)
    )  # make every other velocity inward
    if where == "particles":
        out = np.asarray(sphere.apply_particles(jnp.asarray(x), jnp.asarray(v)))
    else:
        grid = small_grid(dim)  # not used by the sphere beyond the node positions it is given
        out = np.asarray(sphere.apply_grid(grid, jnp.asarray(x), jnp.asarray(v)))
    inside = np.arange(len(x)) < len(x_in)
    vr = np.sum(v * r, -1)
    inward = inside & (vr < 0)
    assert inward.sum() >= 15 and (inside & (vr >= 0)).sum() >= 5  # the test covers all cases
    np.testing.assert_array_equal(out[~inside], v[~inside])  # outside: untouched, even inward
    np.testing.assert_array_equal(out[inside & ~inward], v[inside & ~inward])  # outward: kept
    # inward: the radial component is removed, the tangential one kept (a few roundings)
    tol = _tol(v[inward])
    assert np.all(np.abs(np.sum(out[inward] * r[inward], -1)) <= tol)
    np.testing.assert_allclose(
        _tangential(out[inward], r[inward]),
        _tangential(v[inward], r[inward]),
        rtol=0,
        atol=tol.max(),
    )


def test_reflecting_sphere_at_its_centre_is_finite_and_untouched():
    sphere = ReflectingSphere(jnp.asarray([1.0, 2.0]), jnp.asarray(0.5))
    v = jnp.asarray([[3.0, -4.0]])
    out = sphere.apply_particles(jnp.asarray([[1.0, 2.0]]), v)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(v))


def test_step_applies_the_sphere_to_particles():
    grid = jaxmpm.Grid((-1.0, -1.0), 0.25, (8, 8))
    rng = np.random.default_rng(5)
    x = rng.uniform(-0.6, 0.6, (50, 2))
    v = -0.5 * x  # everything moves toward the origin
    p = jaxmpm.particles(x, v, 1.0, 0.01, dtype=jnp.float64)
    sphere = ReflectingSphere(jnp.asarray([0.0, 0.0]), jnp.asarray(0.4))
    model = jaxmpm.mpm_model(grid, elastic(), p, boundaries=(sphere,))
    q = eqx.filter_jit(jaxmpm.step)(model, jaxmpm.init_state(p)).particles
    xq, vq = np.asarray(q.x), np.asarray(q.v)
    r = np.linalg.norm(xq, axis=-1)
    inside = r < 0.4
    assert inside.sum() >= 10 and (~inside).sum() >= 10  # both cases are checked
    vr = np.sum(vq * xq, -1) / r
    # no particle moves further into the sphere: the projection removed a radial component of
    # up to the largest speed, so what is left of it is round-off of that speed
    assert np.all(vr[inside] >= -64 * EPS * np.abs(v).max())
    assert np.all(vr[~inside] < 0)  # outside, the inward motion is still there


# ------------------------------------------------------------------------------- box walls
def expected_walls(grid, kinds, layers, v):
    """Node by node, component by component: what the walls must leave (no jaxmpm code)."""
    out = v.reshape(grid.shape + (grid.dim,)).copy()
    for idx in itertools.product(*(range(s) for s in grid.shape)):
        walls = []  # (axis, kind, side) of every wall layer this node is in
        for axis, (low, high) in enumerate(kinds):
            if idx[axis] < layers and low != "none":
                walls.append((axis, low, "low"))
            if idx[axis] >= grid.shape[axis] - layers and high != "none":
                walls.append((axis, high, "high"))
        if any(k == "sticky" for _, k, _ in walls):
            out[idx] = 0.0
            continue
        for axis, kind, side in walls:
            if kind == "slip":
                out[idx + (axis,)] = 0.0
            elif side == "low":  # separate, normal +e_axis: only motion toward -e_axis removed
                out[idx + (axis,)] = max(out[idx + (axis,)], 0.0)
            else:
                out[idx + (axis,)] = min(out[idx + (axis,)], 0.0)
    return out.reshape(v.shape)


WALL_CASES = [
    (("sticky", "none"), ("none", "none")),
    (("slip", "separate"), ("separate", "slip")),
    (("separate", "sticky"), ("slip", "none")),
    (("none", "none"), ("separate", "separate")),
    (("slip", "none"), ("none", "slip"), ("separate", "sticky")),
    (("separate", "separate"), ("sticky", "none"), ("none", "slip")),
]


@pytest.mark.parametrize("kinds", WALL_CASES, ids=lambda k: "-".join(map("/".join, k)))
@pytest.mark.parametrize("layers", [1, 2])
def test_box_walls_act_on_their_node_layers_only(kinds, layers):
    dim = len(kinds)
    grid = jaxmpm.Grid((0.0,) * dim, 0.5, (5, 6) if dim == 2 else (4, 5, 6))
    nodes = grid.node_positions(jnp.float64).reshape(-1, dim)
    rng = np.random.default_rng(layers)
    v = rng.normal(size=(grid.num_nodes, dim))
    walls = BoxWalls(kinds, layers)
    out = np.asarray(walls.apply_grid(grid, nodes, jnp.asarray(v)))
    expect = expected_walls(grid, kinds, layers, v)
    np.testing.assert_array_equal(out, expect)  # axis-aligned projections are exact
    # and the walls did something: the nodes they touch are exactly those of the layers
    changed = np.any(out != v, axis=-1).reshape(grid.shape)
    idx = np.indices(grid.shape)
    in_layer = np.zeros(grid.shape, bool)
    for axis, (low, high) in enumerate(kinds):
        if low != "none":
            in_layer |= idx[axis] < layers
        if high != "none":
            in_layer |= idx[axis] > grid.cells[axis] - layers
    assert changed.any()
    assert not np.any(changed & ~in_layer)


def test_box_walls_layer_index_sets():
    """The low wall holds node layers 0..layers-1, the high wall cells-layers+1..cells."""
    grid = jaxmpm.Grid((0.0, 0.0), 1.0, (6, 3))
    nodes = grid.node_positions(jnp.float64).reshape(-1, 2)
    ones = jnp.ones((grid.num_nodes, 2))
    for layers in (1, 2, 3):
        for kinds, rows in (
            (("sticky", "none"), range(layers)),
            (("none", "sticky"), range(7 - layers, 7)),
        ):
            out = np.asarray(
                BoxWalls((kinds, ("none", "none")), layers).apply_grid(grid, nodes, ones)
            ).reshape(7, 4, 2)
            zero_rows = [i for i in range(7) if np.all(out[i] == 0)]
            assert zero_rows == list(rows), (layers, kinds, zero_rows)
            assert all(np.all(out[i] == 1) for i in range(7) if i not in rows)


def test_box_walls_validation():
    with pytest.raises(jaxmpm.ConfigError, match="wall kind"):
        BoxWalls((("sticky", "bouncy"), ("none", "none")))
    with pytest.raises(jaxmpm.ConfigError, match="wall layers"):
        BoxWalls((("sticky", "none"), ("none", "none")), layers=0)
    grid = small_grid(3)
    with pytest.raises(jaxmpm.ConfigError, match="wall kinds"):
        BoxWalls((("sticky", "none"), ("none", "none"))).apply_grid(
            grid, grid.node_positions(jnp.float64).reshape(-1, 3), jnp.zeros((grid.num_nodes, 3))
        )


def _angles(r):
    """The track and cross angles of points ``r`` about the centre (the patch's frame)."""
    return np.arctan2(r[:, 0], r[:, 2]), np.arctan2(r[:, 1], np.hypot(r[:, 0], r[:, 2]))


def test_spherical_sides_hold_the_normal_of_the_side_beyond_it_and_nothing_inside():
    """Nodes below ``top`` beyond a side lose the component along that side's normal (the
    gradient of its angle, here by central differences of the angles, independent of the
    closed forms) and keep the rest; nodes inside the patch or above ``top`` keep all."""
    R = 3.0e6
    centre = np.array([0.0, 0.0, -R])
    sides = SphericalSides(centre, R + 5e4, (-0.3, 0.5), (-0.1, 0.1))
    rng = np.random.default_rng(4)
    # points on shells below and above top, spread over angles inside and beyond the sides
    phi, lam = rng.uniform(-0.6, 0.8, 400), rng.uniform(-0.25, 0.25, 400)
    r = rng.uniform(R - 2e5, R + 2e5, 400)
    u = np.stack([np.sin(phi) * np.cos(lam), np.sin(lam), np.cos(phi) * np.cos(lam)], -1)
    nodes = centre + r[:, None] * u
    v = rng.normal(size=(400, 3))
    out = np.asarray(sides.apply_grid(None, jnp.asarray(nodes), jnp.asarray(v)))
    h = 1.0
    grads = []
    for f in (0, 1):  # d(angle)/dx by central differences, normalised
        g = np.stack(
            [
                (_angles(nodes + h * e - centre)[f] - _angles(nodes - h * e - centre)[f]) / (2 * h)
                for e in np.eye(3)
            ],
            -1,
        )
        grads.append(g / np.linalg.norm(g, axis=-1, keepdims=True))
    below = r < R + 5e4
    beyond = (below & ((phi < -0.3) | (phi > 0.5)), below & ((lam < -0.1) | (lam > 0.1)))
    expect = v.copy()
    for n, b in zip(grads, beyond):
        expect[b] -= n[b] * np.sum(expect[b] * n[b], -1, keepdims=True)
    np.testing.assert_allclose(out, expect, atol=1e-7)  # the differences' error, ~h^2 / R^2
    untouched = ~(beyond[0] | beyond[1])
    assert untouched.sum() > 50 and beyond[0].sum() > 50 and beyond[1].sum() > 50
    assert (beyond[0] & beyond[1]).sum() > 3  # corners: both normals held
    np.testing.assert_array_equal(out[untouched], v[untouched])
    for n, b in zip(grads, beyond):
        assert np.abs(np.sum(out[b] * n[b], -1)).max() < 1e-7


def test_spherical_sides_refuse_empty_angle_ranges():
    with pytest.raises(jaxmpm.ConfigError, match="side angles"):
        SphericalSides([0.0, 0.0, -1.0], 1.0, (0.2, 0.1), (-0.1, 0.1))
