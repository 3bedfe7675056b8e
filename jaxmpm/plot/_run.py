"""The standard figures of a run file, written as PNGs."""

from __future__ import annotations

import os
from collections.abc import Callable

import h5py

from ..io import read
from ._canvas import FigureBase
from ._converge import convergence_figure
from ._grazing import ejecta_budget_figure, grazing_configuration_figure, trench_figure
from ._mpm import energy_figure, momentum_figure, snapshot_figure
from ._orbits import elements_figure, grazing_orbits_figure, orbits_figure


def _figures(f: h5py.Group) -> list[tuple[str, Callable[[h5py.Group], FigureBase], int]]:
    """``(file name, figure function of f, dpi)`` of the figures a run file has."""
    kind = f.attrs.get("kind", "mpm")
    if kind == "convergence":
        return [("convergence.png", convergence_figure, 110)]
    if kind == "grazing":
        figs = [("configuration.png", grazing_configuration_figure, 110)]
        if "outcome" in f:
            figs += [
                ("trench.png", trench_figure, 110),
                ("ejecta_budget.png", ejecta_budget_figure, 110),
                ("captured_orbits.png", grazing_orbits_figure, 110),
            ]
        return figs
    if kind == "orbits":
        if "class" not in f["outcome"]:  # before the first chunk has finished
            return []
        return [("orbits.png", orbits_figure, 110), ("elements.png", elements_figure, 120)]
    return [
        ("energy.png", energy_figure, 120),
        ("velocities.png", momentum_figure, 120),
        ("snapshots_material.png", snapshot_figure, 110),
        ("snapshots_stress.png", lambda f: snapshot_figure(f, colour="stress"), 110),
    ]


def plot_run(path, out_dir) -> list[str]:
    """Write the standard figures of a run file into ``out_dir`` (created if missing).

    Args:
        path: the run file (``mpm``, ``orbits`` or ``grazing`` kind) or a convergence
            study's file.
        out_dir: the directory the PNGs are written into.

    Returns:
        The paths written.
    """
    os.makedirs(out_dir, exist_ok=True)
    written = []
    with read(path) as f:
        for name, figure, dpi in _figures(f):
            p = os.path.join(out_dir, name)
            figure(f).savefig(p, dpi=dpi)
            written.append(p)
    return written
