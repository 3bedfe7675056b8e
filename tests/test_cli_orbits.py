"""The ``orbits`` scenario through the command line: run, file, info, plot, bad input."""

import json

import h5py
import numpy as np
import pytest
from helpers import assert_draws_into_the_callers_axes, run_once

import jaxmpm.plot
from jaxmpm.cli import main

SETS = ["--set", "count=64", "--set", "chunk=32", "--set", "t_end=4000", "--quiet"]


@pytest.fixture(scope="module")
def orbit_file(tmp_path_factory):
    return run_once(tmp_path_factory, "orbits", SETS, "orbits.h5")


def test_orbits_file_layout(orbit_file):
    with h5py.File(orbit_file) as f:
        assert f.attrs["kind"] == "orbits" and f.attrs["status"] == "complete"
        assert int(f.attrs["particles_done"]) == 64
        cfg = json.loads(f["config"].attrs["config_json"])
        assert cfg["count"] == 64 and cfg["t_end"] == 4000.0
        out = f["outcome"]
        for key in (
            "class",
            "fate",
            "t",
            "r",
            "v",
            "a",
            "e",
            "i",
            "a_eq",
            "periapsis",
            "capture_weight",
        ):
            assert out[key].shape[0] == 64, key
        cls = out["class"][:]
        assert set(np.unique(cls)) <= {0, 1, 2}
        # captured particles satisfy the criteria they were classified by (the default
        # cloud, launched east 600 km up at about the circular speed, is mostly captured)
        cap = cls == 0
        assert cap.sum() > 0
        assert np.all(out["periapsis"][:][cap] > 3389.5e3) and np.all(out["e"][:][cap] < 1)
        # and the fragments are made of exactly the captured particles
        assert f["fragments/mass"].shape[0] >= 1
        assert int(f["fragments/count"][:].sum()) == int(cap.sum())
        missing = []
        f.visititems(
            lambda n, o: (
                missing.append(n)
                if isinstance(o, h5py.Dataset) and "units" not in o.attrs
                else None
            )
        )
        assert not missing


def test_orbits_info_prints_budget_and_moon_table(orbit_file, capsys):
    assert main(["info", str(orbit_file)]) == 0
    out = capsys.readouterr().out
    for word in ("captured:", "re-impacted:", "escaped:", "Phobos", "Deimos"):
        assert word in out


def test_orbits_plot(orbit_file, tmp_path):
    assert main(["plot", str(orbit_file), "--out", str(tmp_path)]) == 0
    for name in ("orbits.png", "elements.png"):
        assert (tmp_path / name).stat().st_size > 10_000


@pytest.mark.parametrize(
    "figure, n", [(jaxmpm.plot.orbits_figure, 2), (jaxmpm.plot.elements_figure, None)]
)
def test_orbits_plot_figures_draw_into_the_callers_axes(orbit_file, figure, n):
    assert_draws_into_the_callers_axes(orbit_file, figure, n)


@pytest.mark.parametrize(
    "item, word",
    [
        ("count=0", "count"),
        ("latitude=91", "latitude"),
        ("rtol=0.1", "rtol"),
        ("speed=-1", "speed"),
        ("position_spread=1e7", "position_spread"),
    ],
)
def test_orbits_bad_input(item, word, tmp_path, capsys):
    path = tmp_path / "x.h5"
    assert main(["run", "orbits", "--out", str(path), "--set", item, "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0]
    assert not path.exists()
