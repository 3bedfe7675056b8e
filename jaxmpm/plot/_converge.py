"""The figure of a convergence study (``jaxmpm converge``): each outcome metric against
the refined parameter, with the Richardson estimate where the metric has an order."""

from __future__ import annotations

import math

import h5py
from matplotlib.figure import FigureBase

from ._canvas import Panels, panels

#: The metrics drawn, in panel order (the study file holds more).
SHOWN = (
    "trench_length",
    "max_depth",
    "smooth_max_depth",
    "volume",
    "mean_width",
    "melted_ice",
    "escaped_mass",
    "captured_mass",
)

#: Units drawn in another unit: the factor and the label.
DISPLAY = {"m": (1e-3, "km"), "m^3": (1e-9, "km³")}


def convergence_figure(f: h5py.Group, axes: Panels | None = None) -> FigureBase:
    """The metrics of an open study file ``f`` (``jaxmpm converge``) against its spacing
    (or Courant number), one panel each, and the width profiles (``axes``: 9 Axes, or None
    for a new 3 x 3 figure)."""
    h = f["values"][:]
    varied, unit = str(f.attrs["varied"]), str(f.attrs["varied_unit"])
    done = int(f.attrs["resolutions_done"])
    data = {k: f["metrics"][k][:] for k in SHOWN}
    units = {k: str(f["metrics"][k].attrs["units"]) for k in SHOWN}
    what = {k: str(f["metrics"][k].attrs["description"]) for k in SHOWN}
    summary = {k: dict(f["summary"][k].attrs) for k in SHOWN} if "summary" in f else {}
    profiles = [
        (f["width_profile"][str(i)]["s_centres"][:], f["width_profile"][str(i)]["width"][:])
        for i in range(done)
    ]
    fig, axs, own = panels(
        axes, len(SHOWN) + 1, "convergence_figure", nrows=3, ncols=3, figsize=(13, 10)
    )
    scale = 1e-3 if unit == "m" else 1.0
    label = f"{varied} [{'km' if unit == 'm' else unit}]" if unit else varied
    for ax, k in zip(axs, SHOWN):
        u, y = DISPLAY.get(units[k], (1.0, units[k]))
        ax.plot(h[:done] * scale, data[k] * u, "o-", color="C0")
        s = summary.get(k, {})
        extra = s.get("extrapolated", math.nan)
        if math.isfinite(extra):
            ax.axhline(
                extra * u, color="C3", ls="--", lw=1, label=f"Richardson (p = {s['order']:.2f})"
            )
            ax.legend(fontsize=7, loc="best")
        elif s:
            ax.text(0.02, 0.04, s.get("behaviour", ""), transform=ax.transAxes, fontsize=8)
        ax.set_title(what[k], fontsize=9)
        ax.set_xlabel(label, fontsize=8)
        ax.set_ylabel(y, fontsize=8)
        ax.invert_xaxis()  # finer to the right
    ax = axs[len(SHOWN)]
    for (s, w), v in zip(profiles, h):
        ax.plot(s * 1e-3, w * 1e-3, label=f"{v * scale:g}")
    ax.set_title("trench width along the track", fontsize=9)
    ax.set_xlabel("s [km]", fontsize=8)
    ax.set_ylabel("width [km]", fontsize=8)
    if profiles:
        ax.legend(title=label, fontsize=7, title_fontsize=7)
    if own:
        fig.suptitle(f"convergence in {varied} ({done} of 3 resolutions)")
        fig.set_layout_engine("constrained")
    return fig
