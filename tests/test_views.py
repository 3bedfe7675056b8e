"""A run file in the field's tools: its XDMF sidecar read by VTK's XDMF reader (the one
ParaView uses), and its named dimensions read by xarray through h5netcdf."""

import os

import h5py
import numpy as np
import pytest
import xarray as xr
from helpers import assert_sidecar_matches, run_once

from jaxmpm.cli import main
from jaxmpm.io._xdmf import sidecar_path

SETS = ["--set", "cells=8", "--set", "t_end=0.5", "--set", "frames=2", "--quiet"]


@pytest.fixture(scope="module")
def disks(tmp_path_factory):
    return run_once(tmp_path_factory, "disks", SETS, "disks.h5")


def test_the_sidecar_opens_in_vtk_with_every_snapshot(disks):
    assert sidecar_path(disks) == str(disks.with_suffix(".xdmf"))
    assert assert_sidecar_matches(disks) == 3


def test_a_replaced_run_takes_its_sidecar_with_it(tmp_path, monkeypatch):
    """``--force`` over a run removes the old sidecar when the new run starts, before it
    has a snapshot of its own to describe: a stale one would name datasets of the old file.
    The new run is interrupted before its first snapshot, so only the removal can clear it."""
    import jaxmpm.driver

    out = tmp_path / "r.h5"
    assert main(["run", "disks", "--out", str(out), *SETS]) == 0
    side = sidecar_path(out)
    assert os.path.exists(side)

    def interrupted(setup, steps):
        raise KeyboardInterrupt

    monkeypatch.setattr(jaxmpm.driver, "make_chunk", interrupted)
    assert main(["run", "disks", "--out", str(out), "--force", *SETS]) == 130
    assert not os.path.exists(side)


def test_xarray_sees_named_dimensions_and_a_time_coordinate(disks):
    tree = xr.open_datatree(disks, engine="h5netcdf", phony_dims="access")
    snap = tree["snapshots"]
    assert snap["x"].dims == ("time", "particle", "axis")
    assert snap["stress"].dims == ("time", "particle", "voigt")
    assert snap["energy"].dims == ("time", "particle")
    assert list(snap["axis"].values) == ["x", "y"]
    assert list(snap["voigt"].values) == ["xx", "yy", "xy"]
    diag = tree["diagnostics"]
    assert diag["body_momentum"].dims == ("time", "body_name", "axis")
    assert list(diag["body_name"].values) == ["disk_lower", "disk_upper"]
    assert tree["particles"]["mass"].dims == ("particle",)
    with h5py.File(disks, "r") as f:
        np.testing.assert_array_equal(snap["time"].values, f["snapshots/time"][()])
        np.testing.assert_array_equal(diag["time"].values, f["diagnostics/time"][()])
        np.testing.assert_array_equal(snap["x"].values, f["snapshots/x"][()])
        assert snap["x"].attrs["units"] == "m"
    one = xr.open_dataset(disks, engine="h5netcdf", group="snapshots", phony_dims="access")
    assert one["v"].dims == ("time", "particle", "axis") and one.sizes["time"] == 3
