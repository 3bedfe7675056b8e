"""``jaxmpm plot`` of the inference files: a fit's paths, trench and slice, an ensemble's
summaries, a property fit's paths."""

from __future__ import annotations

import os

import h5py
import numpy as np


def plot(path, out_dir) -> list[str]:
    from matplotlib.ticker import MaxNLocator

    from jaxmpm.plot import subplots

    written = []
    with h5py.File(path, "r") as f:
        starts = [f["starts"][k] for k in sorted(f["starts"], key=int)]
        fig, axs = subplots(1, 4, figsize=(16, 3.8), constrained_layout=True)
        for k, g in enumerate(starts):
            it = np.arange(g["loss"].shape[0])
            x = g["x"][...]
            axs[0].semilogy(it, g["loss"][...], label=f"start {k + 1}")
            axs[1].plot(it, np.degrees(x[:, 0]))
            axs[2].plot(it, x[:, 1] / 1e3)
            axs[3].semilogy(it, x[:, 2])
        for ax, lab in zip(axs, ("loss", "angle [deg]", "speed [km/s]", "mass [kg]")):
            ax.set(xlabel="iteration", ylabel=lab)
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # whole iterations
        marks = [("best/x", "best", dict(color="0.4", ls=":"))]
        marks.append(("target", "truth (the target run's)", dict(color="C2", ls="--")))
        for key, name, style in marks:  # where the fit ended, and where it should
            x = f[key].attrs.get("truth") if key == "target" and key in f else None
            x = f[key][...] if key == "best/x" and key in f else x
            if x is not None:
                for ax, v in zip(axs[1:], (np.degrees(x[0]), x[1] / 1e3, x[2])):
                    ax.axhline(v, lw=1, label=name, **style)
        axs[0].legend()
        axs[1].legend(fontsize=8)
        fig.suptitle(f"fit to {f.attrs['target']}: loss and parameter paths")
        written.append(os.path.join(out_dir, "fit_paths.png"))
        fig.savefig(written[-1], dpi=110)
        if "slice" in f:
            from inference.uncertainty import Slice, plot_slice

            g = f["slice"]
            axes = tuple(("angle", "speed", "mass").index(n) for n in g.attrs["axes"])
            sl = Slice(axes, (g["values0"][...], g["values1"][...]), g["loss"][...], g["x"][...])
            truth = f["target"].attrs.get("truth") if "target" in f else None
            written.append(plot_slice(sl, os.path.join(out_dir, "fit_slice.png"), truth))
        if "best/trench" in f:
            from jaxmpm.plot import fit_trench_figure

            written.append(os.path.join(out_dir, "fit_trench.png"))
            fit_trench_figure(f).savefig(written[-1], dpi=110)
    return written


def plot_ensemble_file(path, out_dir) -> list[str]:
    from inference.ensemble import plot as plot_ens
    from inference.ensemble import read as read_ens

    xs, res = read_ens(path)
    return plot_ens(xs, res, out_dir)


def plot_properties(path, out_dir) -> list[str]:
    """Loss and each fitted value (relative to its start) against the iteration."""
    from matplotlib.ticker import MaxNLocator

    from jaxmpm.plot import subplots

    with h5py.File(path, "r") as f:
        g = f["starts/0"]
        loss, x = g["loss"][...], g["x"][...]
        names = list(f.attrs["parameter_names"])
        target = f.attrs["target"]
    it = np.arange(len(loss))
    fig, axs = subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    axs[0].semilogy(it, loss)
    axs[0].set(xlabel="iteration", ylabel="loss")
    for ax in axs:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # whole iterations
    for k, name in enumerate(names):
        if len(x):
            axs[1].plot(it, x[:, k] / x[0, k], label=name)
    axs[1].set(xlabel="iteration", ylabel="value / start")
    axs[1].legend()
    fig.suptitle(f"fit of properties to {target}: loss and paths")
    out = os.path.join(out_dir, "fit_properties_paths.png")
    fig.savefig(out, dpi=110)
    return [out]
