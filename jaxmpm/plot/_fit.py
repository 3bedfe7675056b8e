"""The trench a fit reached against its target: the model's depth map with both outlines,
and the width and depth profiles, target beside model."""

from __future__ import annotations

import numpy as np
from jaxtyping import ArrayLike, Float
from matplotlib.figure import FigureBase

from ._canvas import Panels, panels


def plot_trench_fit(
    target: tuple[ArrayLike, ArrayLike, ArrayLike],
    model: tuple[ArrayLike, ArrayLike, ArrayLike],
    s_centres: Float[ArrayLike, " ns"],
    w_centres: Float[ArrayLike, " nw"],
    depth_map: Float[ArrayLike, "ns nw"],
    *,
    axes: Panels | None = None,
    title: str | None = None,
) -> FigureBase:
    """The model's trench against the target's, as the trench loss compares them.

    Args:
        target: ``(s, width, depth)`` of the target's profiles along the track [m].
        model: ``(s, width, depth)`` of the model's soft profiles [m], ``s`` moved along the
            track as the loss aligns them (area centroids together).
        s_centres, w_centres: the model's depth-map bin centres [m], ``s`` moved the same.
        depth_map: ``(ns, nw)`` the model's smooth excavation depth [m].
        axes: three Axes (the map, the widths, the depths), or None for a new figure.
        title: the figure's title (a new figure only).

    Returns:
        The figure of ``axes``.
    """
    fig, (ax, aw, ad), own = panels(
        axes,
        3,
        "plot_trench_fit (depth map, width, depth)",
        nrows=3,
        figsize=(11, 9),
        sharex=True,
        constrained_layout=True,
        gridspec_kw={"height_ratios": [2, 1, 1]},
    )
    km = 1e-3
    (st, wt, dt), (sm, wm, dm) = (
        [np.asarray(a, np.float64) * km for a in p] for p in (target, model)
    )
    im = ax.pcolormesh(
        np.asarray(s_centres) * km,
        np.asarray(w_centres) * km,
        np.asarray(depth_map).T * km,
        cmap="magma_r",
        shading="nearest",
    )
    fig.colorbar(im, ax=ax, label="model's excavation depth [km]")
    for s, w, style, name in ((st, wt, "--", "target"), (sm, wm, "-", "model")):
        ax.plot(s, w / 2, "k" + style, lw=1, label=f"{name}'s width")
        ax.plot(s, -w / 2, "k" + style, lw=1)
    ax.set_aspect("equal", adjustable="datalim")  # to scale
    ax.set_ylabel("across track [km]")
    ax.legend(loc="upper right", fontsize=8)
    for a, (yt, ym), label in ((aw, (wt, wm), "width [km]"), (ad, (dt, dm), "depth [km]")):
        a.plot(st, yt, "k--", label="target")
        a.plot(sm, ym, "C3-", label="model (best)")
        a.set_ylabel(label)
        a.legend(fontsize=8)
    ad.invert_yaxis()  # deeper below
    ad.set_xlabel("arc length along the track [km] (the target's frame)")
    if own and title is not None:
        fig.suptitle(title)
    return fig


def fit_trench_figure(f) -> FigureBase:
    """:func:`plot_trench_fit` of an open fit file (``/target/trench`` and
    ``/best/trench``)."""
    t, m = f["target/trench"], f["best/trench"]
    return plot_trench_fit(
        (t["s"][()], t["width"][()], t["depth"][()]),
        (m["s"][()], m["width"][()], m["depth"][()]),
        m["s_centres"][()],
        m["w_centres"][()],
        m["smooth_depth"][()],
        title=f"fit to {f.attrs['target']}: the best trench against the target",
    )
