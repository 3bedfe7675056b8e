"""``jaxmpm.plot``'s drawing functions on arrays: they take JAX arrays (``simulate``'s results)
as well as NumPy's, make their own figure without Axes, and refuse wrong Axes.

That every figure function of a run file draws into a caller's Axes is checked next to the
small runs' files: in test_cli.py, test_cli_orbits.py and test_grazing.py."""

from io import BytesIO

import jax.numpy as jnp
import numpy as np
import pytest
from matplotlib.figure import Figure

import jaxmpm.plot as P


def test_plot_drawing_functions_take_jax_arrays():
    """The trench and the budget as ``simulate`` returns them, into the caller's Axes."""
    s, w = jnp.linspace(-1e5, 1e5, 5), jnp.linspace(-5e4, 5e4, 3)
    depth = jnp.outer(jnp.exp(-((s / 5e4) ** 2)), jnp.ones(3)) * 2e3
    fig, grid = P.subplots(2, 2)
    assert P.plot_trench(s, w, depth, jnp.full(5, 4e4), axes=grid[:, 0]) is fig
    t = jnp.linspace(0.0, 40.0, 9)
    budget = {
        "time": t,
        "mass_on_grid": 1e12 - 1e9 * t,
        "mass_free": 6e8 * t,
        "mass_landed": 4e8 * t,
    }
    fate = jnp.asarray([0, 1, 2, 1], dtype=jnp.int32)
    ends = jnp.asarray([50.0, 90.0, 200.0, 3e3])
    mass, captured, escaped = jnp.full(4, 1e9), jnp.asarray(1e9), jnp.asarray(1e9)
    out = P.plot_ejecta_budget(budget, fate, ends, mass, captured, escaped, 3000.0, axes=grid[:, 1])
    assert out is fig and all(ax.has_data() for ax in grid.ravel())
    # plain titles and a y label on both panels; the mass still in flight is drawn
    for ax in grid[:, 1]:
        assert ax.get_ylabel() == "mass [kg]" and "regime" not in ax.get_title()
    flying = next(ln for ln in grid[1, 1].lines if ln.get_label() == "still in flight")
    # all four in flight after the MPM phase; at the end the one still flying
    assert flying.get_ydata()[0] == 4e9 and flying.get_ydata()[-1] == 1e9
    np.testing.assert_allclose(grid[0, 0].collections[0].get_array().max(), 2.0)  # [km]
    # the map to scale (equal aspect), and the depth profile beside the width
    assert grid[0, 0].get_aspect() == 1.0
    assert grid[0, 0].get_ylabel() == "across track [km]" and grid[1, 0].get_ylabel() == (
        "width [km]"
    )
    twin = [a for a in fig.axes if a.get_ylabel() == "max depth [km]"]
    assert len(twin) == 1 and twin[0].yaxis_inverted()
    np.testing.assert_allclose(np.nanmax(twin[0].lines[0].get_ydata()), 2.0)
    fig.savefig(BytesIO(), format="png")


def test_an_ejecta_budget_with_no_ejecta_says_so():
    """Zero curves alone read as a broken figure: both panels say that nothing left."""
    t = np.linspace(0.0, 40.0, 9)
    budget = {"time": t, "mass_on_grid": np.full(9, 1e12), "mass_free": np.zeros(9)}
    budget["mass_landed"] = np.zeros(9)
    fate = -np.ones(4, np.int32)
    fig = P.plot_ejecta_budget(budget, fate, np.zeros(4), np.full(4, 1e9), 0.0, 0.0, 3000.0)
    said = [[x.get_text() for x in ax.texts] for ax in fig.axes]
    assert said == [
        ["no mass left the grid during the MPM phase"],
        ["no mass left the grid during the run"],
    ]
    full = {**budget, "mass_on_grid": 1e12 - 1e9 * t, "mass_free": 1e9 * t}
    fig = P.plot_ejecta_budget(full, fate, np.zeros(4), np.full(4, 1e9), 0.0, 0.0, 3000.0)
    assert all(not ax.texts for ax in fig.axes)


def test_plot_drawing_functions_make_their_own_figure_without_axes():
    t = np.linspace(0.0, 1.0, 5)
    fig = P.plot_energy(t, np.ones(5), np.zeros(5), title="energies")
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    assert fig.axes[0].get_title() == "energies"
    fig = P.plot_elements(np.array([9.4e6, 2.0e7]), np.array([0.1, 0.2]))
    assert isinstance(fig, Figure) and len(fig.axes) == 1


def test_plot_drawing_functions_refuse_wrong_axes():
    t = np.linspace(0.0, 1.0, 5)
    energies = (t, np.ones(5), np.zeros(5))
    fig, grid = P.subplots(1, 3)
    _, other = P.subplots(1, 2)
    with pytest.raises(ValueError, match="2 Axes; axes holds 1"):
        P.plot_energy(*energies, axes=grid[:1])
    with pytest.raises(ValueError, match="on one figure"):
        P.plot_energy(*energies, axes=[grid[0], other[0]])
    with pytest.raises(ValueError, match="Axes only"):
        P.plot_energy(*energies, axes=np.array([grid[0], fig], dtype=object))
    x = np.zeros((2, 4, 2))
    with pytest.raises(ValueError, match="2 Axes; axes holds 3"):
        P.plot_snapshots(t[:2], x, 0.1, material=np.zeros(4, np.int32), axes=grid)
    with pytest.raises(ValueError, match="give one"):
        P.plot_snapshots(t[:2], x, 0.1, axes=grid[:2])


def test_captured_orbits_view_holds_every_ellipse_and_says_when_there_is_none():
    """The view widens past Deimos's orbit for an orbit reaching 80,000 km (a_eq =
    40,000 km, e = 0.5: apoapsis a_eq (1 + e) / (1 - e^2)), and an empty plane says that
    nothing was captured."""
    el = dict(
        a_eq=np.array([4e7, 1.2e7]),
        e=np.array([0.5, 0.1]),
        i=np.zeros(2),
        raan=np.zeros(2),
        argp=np.array([0.3, 1.0]),
    )
    ax = P.plot_captured_orbits(el).axes[0]
    assert ax.get_xlim()[1] >= 80_000 and ax.get_ylim()[1] >= 80_000
    empty = P.plot_captured_orbits(None).axes[0]
    assert [t.get_text() for t in empty.texts] == ["no captured debris"]
    assert empty.get_xlim()[1] < 30_000  # Deimos's orbit sets the view


def test_configuration_views_are_to_scale_and_hold_the_free_flights():
    """A particle in free flight 5,000 km down the track and 800 km up stays in both views
    (the title counts it), both views have equal aspect, and the side view's height is
    above the contact plane."""
    x0 = np.array([[0.0, 0.0, -1e4], [1e6, 2e5, -5e4], [-1e5, -2e5, -1e4]])
    x = np.stack([x0, x0 + np.array([[5e6, 0.0, 8e5], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])])
    phase = np.array([[0, 0, 0], [1, 0, 0]], dtype=np.int32)
    fig = P.plot_configuration(
        np.array([0.0, 100.0]), x, phase, np.zeros(3, np.int32), ["rock"], x0, 2e5
    )
    side, top = fig.axes[1], fig.axes[3]
    assert side.get_xlim()[1] > 5000 and side.get_ylim()[1] > 800 and top.get_xlim()[1] > 5000
    assert side.get_title().endswith("1 in free flight")
    assert side.get_ylabel() == "height above the contact plane z [km]"
    assert all(ax.get_aspect() == 1.0 for ax in fig.axes[:4])
