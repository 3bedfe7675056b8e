"""Figures of grazing impacts: the configuration over time, the trench and the ejecta budget.

``plot_*`` draw arrays (those of :func:`jaxmpm.simulate`'s result among them); ``*_figure``
read an open run file and call them.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence

import h5py
import matplotlib
import matplotlib.lines
import matplotlib.ticker
import numpy as np
from jaxtyping import ArrayLike, Float, Int

from ..constants import SI
from ..gravity import ESCAPED, FLYING, REIMPACTED
from ..impact import FREE
from ._canvas import FigureBase, Panels, panels
from ._mpm import frames

#: The MPM phase's mass budget: :func:`jaxmpm.simulate`'s ``budget``, or a run file's.
BUDGET_KEYS = ("time", "mass_on_grid", "mass_free", "mass_landed")


def plot_configuration(
    times: Float[ArrayLike, " k"],
    x: Float[ArrayLike, "k n 3"],
    phase: Int[ArrayLike, "k n"],
    material: Int[ArrayLike, " n"],
    names: Sequence[str],
    x0: Float[ArrayLike, "n 3"],
    z_top: float,
    *,
    axes: Panels | None = None,
    suptitle: str | None = None,
) -> FigureBase:
    """The impact at ``k`` times, side view (along-track against the height above the
    contact plane) above the top view, both to scale and holding every particle, coloured
    by material and with the particles in free flight circled, like Massina, Roth & Gray's
    Figs. 3-5.

    Args:
        times: ``(k,)`` times [s from first contact].
        x: ``(k, n, 3)`` positions in the site frame [m].
        phase: ``(k, n)`` phase of each particle (:mod:`jaxmpm.impact`'s ``ON_GRID``,
            ``FREE``, ``LANDED``).
        material: ``(n,)`` material index of each particle.
        names: the materials' names, by index.
        x0: ``(n, 3)`` initial positions [m]: the views hold at least their extent.
        z_top: height of the grid's top [m]: the side views reach at least that high.
        axes: ``2 k`` Axes, the ``k`` side views then the ``k`` top views (a 2 x k grid
            read row by row), or None for a new figure.
        suptitle: the figure's title.

    Returns:
        The figure of ``axes``.
    """
    times = np.asarray(times)
    k = len(times)
    fig, flat, own = panels(
        axes,
        2 * k,
        "plot_configuration (k side views, then k top views)",
        nrows=2,
        ncols=k,
        figsize=(4.2 * k, 7),
        squeeze=False,
    )
    cmap = matplotlib.colormaps["tab10"]
    x0 = np.asarray(x0)
    lo, hi = x0.min(0) / 1e3, x0.max(0) / 1e3
    centre = np.array([0.0, 0.0, -SI["mars_radius"] / 1e3])  # the planet's, site frame [km]
    mat = np.asarray(material)
    for col in range(k):
        xk = np.asarray(x[col]) / 1e3
        # drawn from the planet's centre outwards, so that the top view shows the surface
        order = np.argsort(np.linalg.norm(xk - centre, axis=1))
        xk, m, ph = xk[order], mat[order], np.asarray(phase[col])[order]
        # every particle in view (those in free flight too, which the title counts)
        low, high = np.minimum(lo, xk.min(0)), np.maximum(hi, xk.max(0))
        pad = 0.05 * (high - low) + np.array([200.0, 100.0, 100.0])  # room for the markers
        rows = ((0, 2, "height above the contact plane z [km]"), (0, 1, "across y [km]"))
        for row, (a, b, lab) in enumerate(rows):
            ax = flat[row * k + col]
            ax.scatter(xk[:, a], xk[:, b], c=[cmap(j) for j in m], s=1.5)
            free = ph == FREE
            ax.scatter(xk[free, a], xk[free, b], s=16, facecolors="none", edgecolors="k", lw=0.7)
            ax.set_xlim(low[0] - pad[0], high[0] + pad[0])
            ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(5))  # labels apart
            if row == 0:
                ax.set_ylim(low[2] - pad[2], max(z_top / 1e3, high[2] + pad[2]))
                ax.set_title(f"t = {times[col]:.4g} s, {int(np.sum(free))} in free flight")
            else:
                ax.set_ylim(low[1] - pad[1], high[1] + pad[1])
            ax.set_aspect("equal", adjustable="box")  # both views to scale
            ax.set_xlabel("along track x [km] (site frame)")
            ax.set_ylabel(lab)
    handles = [
        matplotlib.lines.Line2D([], [], marker="o", ls="", color=cmap(j), label=n)
        for j, n in enumerate(names)
    ]
    handles.append(
        matplotlib.lines.Line2D(
            [], [], marker="o", ls="", mfc="none", mec="k", label="free flight (off the grid)"
        )
    )
    # on a caller's figure the legend stays on the Axes given (the last side view)
    (fig if own else flat[k - 1]).legend(handles=handles, loc="upper right", fontsize=8)
    if suptitle is not None:
        fig.suptitle(suptitle)
    if own:
        fig.tight_layout(rect=(0, 0, 0.9, 0.95))
    return fig


def plot_trench(
    s_centres: Float[ArrayLike, " ns"],
    w_centres: Float[ArrayLike, " nw"],
    depth: Float[ArrayLike, "ns nw"],
    width: Float[ArrayLike, " ns"],
    *,
    axes: Panels | None = None,
    title: str | None = None,
) -> FigureBase:
    """The excavation-depth map of the patch (to scale) above the trench's width and its
    depth profile (the deepest point across the track) along the track.

    Args:
        s_centres: ``(ns,)`` bin centres along the track [m] (contact point at 0).
        w_centres: ``(nw,)`` bin centres across the track [m].
        depth: ``(ns, nw)`` excavation depth [m].
        width: ``(ns,)`` the trench's width [m].
        axes: two Axes (depth map, width), or None for a new figure; the colour bar takes
            its room from both.
        title: the depth map's title.

    The arguments are the fields of :func:`jaxmpm.simulate`'s ``trench`` and of a run
    file's ``outcome/trench``.

    Returns:
        The figure of ``axes``.
    """
    fig, (ax, ax2), _ = panels(
        axes,
        2,
        "plot_trench (depth map, width)",
        nrows=2,
        figsize=(11, 7.5),
        sharex=True,
        gridspec_kw={"height_ratios": [2, 1]},
    )
    s, w = np.asarray(s_centres) / 1e3, np.asarray(w_centres) / 1e3
    d = np.asarray(depth) / 1e3
    im = ax.pcolormesh(s, w, d.T, cmap="magma_r", shading="nearest")
    # room on the right for the depth profile's axis between the panels and the colour bar
    fig.colorbar(im, ax=[ax, ax2], pad=0.1, label="excavation depth [km]")
    # to scale (a round crater looks round): the across-track range widens to fill the box
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_ylabel("across track [km]")
    if title is not None:
        ax.set_title(title)
    (lw,) = ax2.step(s, np.asarray(width) / 1e3, where="mid", color="C0", label="width")
    ax2.set_xlabel("arc length along the track s [km] (contact point at 0)")
    ax2.set_ylabel("width [km]", color="C0")
    depth_ax = ax2.twinx()  # the depth profile along the track: the deepest point across it
    depth_ax.set_position(ax2.get_position())  # where the colour bar left ax2
    (ld,) = depth_ax.step(
        s, np.nanmax(d, axis=1), where="mid", color="C3", label="max depth across the track"
    )
    depth_ax.set_ylabel("max depth [km]", color="C3")
    depth_ax.invert_yaxis()  # deeper below
    ax2.legend(handles=[lw, ld], loc="best", fontsize=8)
    return fig


def plot_ejecta_budget(
    budget: Mapping[str, ArrayLike],
    fate: Int[ArrayLike, " n"],
    t: Float[ArrayLike, " n"],
    mass: Float[ArrayLike, " n"],
    captured_mass: Float[ArrayLike, ""],
    escaped_mass: Float[ArrayLike, ""],
    t_end: float,
    *,
    axes: Panels | None = None,
) -> FigureBase:
    """Mass on the grid, in free flight and landed during the MPM phase, then the
    cumulative re-impacted and escaped mass of the free flights, the mass still in flight,
    and the captured and escaped mass at the end.

    Mass is on symlog scales, linear below one particle's mass.

    Args:
        budget: the MPM phase's ``time`` [s from first contact], ``mass_on_grid``,
            ``mass_free`` and ``mass_landed`` [kg], ``(m,)`` each (:func:`jaxmpm.simulate`'s
            ``budget``, or a run file's).
        fate: ``(n,)`` each particle's flight fate (:mod:`jaxmpm.gravity`'s ``FLYING``,
            ``REIMPACTED``, ``ESCAPED``).
        t: ``(n,)`` when each flight ended [s from first contact].
        mass: ``(n,)`` particle masses [kg].
        captured_mass: the mass captured at the end [kg].
        escaped_mass: the mass escaped at the end, gone or unbound [kg].
        t_end: the free flights' end [s from first contact].
        axes: two Axes (MPM phase, long term), or None for a new figure.

    ``fate``, ``t``, ``captured_mass`` and ``escaped_mass`` are fields of
    :func:`jaxmpm.simulate`'s ``ejecta`` and of a run file's ``outcome/ejecta``.

    Returns:
        The figure of ``axes``.
    """
    fig, (ax, ax2), own = panels(
        axes, 2, "plot_ejecta_budget (MPM phase, long term)", ncols=2, figsize=(12, 4.5)
    )
    b = {k: np.asarray(budget[k]) for k in BUDGET_KEYS}
    fate, tt, mass = np.asarray(fate), np.asarray(t), np.asarray(mass)
    time = b["time"]
    lin = max(1.0, float(mass.min()))  # symlog: linear below one particle's mass
    # the net loss underneath, wide and pale: free flight + landed equals it (mass closes)
    curves = {
        "left the grid (net)": b["mass_on_grid"][0] - b["mass_on_grid"],
        "in free flight": b["mass_free"],
        "landed": b["mass_landed"],
    }
    for lab, c in curves.items():
        ax.plot(time, c, label=lab, **({"color": "0.75", "lw": 5} if "net" in lab else {}))
    ax.set_yscale("symlog", linthresh=lin)
    ax.set_ylim(0.0, 3.0 * max([lin] + [float(np.max(c)) for c in curves.values()]))
    ax.set_xlabel("time from first contact [s]")
    ax.set_ylabel("mass [kg]")
    ax.set_title("during the MPM phase: mass leaving the grid")
    ax.legend(fontsize=8)
    t0 = time[-1]
    grid_t = np.geomspace(1.0, max(2.0, t_end - t0), 200) + t0
    # events in time (re-impact, crossing the escape radius), then the classes at the end
    for k, lab in ((REIMPACTED, "re-impacted"), (ESCAPED, "reached the escape radius")):
        ax2.plot(grid_t, [mass[(fate == k) & (tt <= g)].sum() for g in grid_t], label=lab)
    # what has not come down or reached the escape radius yet (unbound debris that is still
    # on its way out counts as escaped at the end, below)
    flying = [mass[(fate == FLYING) | (tt > g)].sum() for g in grid_t]
    ax2.plot(grid_t, flying, color="0.5", label="still in flight")
    ends = [
        (float(captured_mass), "tab:green", "captured at the end"),
        (
            float(escaped_mass),
            "tab:orange",
            "escaped at the end (past the escape radius, or unbound)",
        ),
    ]
    for value, colour, lab in ends:
        ax2.axhline(value, color=colour, ls=":", lw=1.5, label=f"{lab}: {value:.3g} kg")
    top = max([lin] + [v for v, _, _ in ends] + [float(mass[fate == REIMPACTED].sum())])
    top = max(top, float(max(flying)))
    ax2.set_xscale("log")
    ax2.set_yscale("symlog", linthresh=lin)
    ax2.set_ylim(0.0, 3.0 * top)
    ax2.set_xlabel("time from first contact [s]")
    ax2.set_ylabel("mass [kg]")
    ax2.set_title("after it: the free flights to the end")
    ax2.legend(fontsize=8, loc="center right")  # below the top, where the masses are
    if not np.any(curves["left the grid (net)"] > 0):  # flat zero curves: say why
        for a, what in ((ax, "the MPM phase"), (ax2, "the run")):
            a.text(
                0.5,
                0.8,
                f"no mass left the grid during {what}",
                transform=a.transAxes,
                ha="center",
                color="0.35",
            )
    if own:
        fig.tight_layout()
    return fig


def grazing_configuration_figure(
    f: h5py.Group, axes: Panels | None = None, k: int = 4
) -> FigureBase:
    """:func:`plot_configuration` of a grazing run file at ``k`` snapshots (as many as
    ``axes`` holds side views when given), evenly spread from the first to the last.

    Args:
        f: the open run file.
        axes: ``2 k`` Axes (side views, then top views), or None for a new figure with a
            title.
        k: how many snapshots, without ``axes``.

    Returns:
        The figure of ``axes``.
    """
    s = f["snapshots"]
    if axes is not None:
        k = len(np.ravel(np.asarray(axes, dtype=object))) // 2
    idx = frames(len(s["time"]), k)
    g = f["grid"].attrs
    return plot_configuration(
        s["time"][idx],
        s["x"][idx],
        s["phase"][idx],
        f["particles/material"][:],
        [str(n) for n in f["materials"].attrs["names"]],
        f["particles/x0"][:],
        float(g["origin"][2] + g["dx"] * g["cells"][2]),
        axes=axes,
        suptitle=(
            f"{f.attrs['scenario']}: configuration, site frame (side and top views)"
            if axes is None
            else None
        ),
    )


def trench_figure(f: h5py.Group, axes: Panels | None = None) -> FigureBase:
    """:func:`plot_trench` of a grazing run file, titled with its length and depth.

    Args:
        f: the open run file (with its outcome).
        axes: two Axes (depth map, width), or None for a new figure.

    Returns:
        The figure of ``axes``.
    """
    t = f["outcome/trench"]
    return plot_trench(
        t["s_centres"][:],
        t["w_centres"][:],
        t["depth"][:],
        t["width"][:],
        axes=axes,
        title=(
            f"{f.attrs['scenario']}: trench, length {float(t['length'][()]) / 1e3:.0f} km, "
            f"max depth {float(t['max_depth'][()]) / 1e3:.1f} km"
        ),
    )


def ejecta_budget_figure(f: h5py.Group, axes: Panels | None = None) -> FigureBase:
    """:func:`plot_ejecta_budget` of a grazing run file.

    Args:
        f: the open run file (with its outcome).
        axes: two Axes (MPM phase, long term), or None for a new figure.

    Returns:
        The figure of ``axes``.
    """
    e = f["outcome/ejecta"]
    return plot_ejecta_budget(
        {k: f["budget"][k][:] for k in BUDGET_KEYS},
        e["fate"][:],
        e["t"][:],
        f["particles/mass"][:],
        e["captured_mass"][()],
        e["escaped_mass"][()],
        float(json.loads(f["config"].attrs["config_json"])["t_end"]),
        axes=axes,
    )
