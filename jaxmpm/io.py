"""HDF5 run files: written as the run goes, schema versioned, SI units on every dataset.

Schema version 1 (documented in README.md, "Output files"):

    /                     attrs: schema_version, jaxmpm_version, scenario, status
                          ("running" | "complete" | "interrupted" | "failed: ..."),
                          complete (bool), steps_total, steps_done, dt [s], dim, created
    /config               attrs: every scenario parameter (the full configuration), and
                          config_json (the same, as JSON)
    /grid                 attrs: origin [m], dx [m], cells
    /materials/*          names; youngs_modulus [Pa], poissons_ratio [1], density [kg/m^3]
    /particles/*          material [1], body [1], mass [kg] (kg/m in 2D)
    /bodies               attrs: names
    /diagnostics/*        time [s], kinetic_energy [J], strain_energy [J], momentum [kg m/s]
                          (T x dim), mass [kg], body_momentum [kg m/s] (T x B x dim); one row
                          for the initial state and one per step.  2D runs are per unit
                          thickness (J/m, kg/m, kg/s).
    /snapshots/*          time [s], step [1], x [m] (F x n x dim), v [m/s], stress [Pa]
                          (F x n x v, Voigt xx,yy,(zz,yz,zx,)xy), volume [m^3] (m^2 in 2D)
"""

from __future__ import annotations

import datetime
import json
import os
from typing import Any

import h5py
import numpy as np

from .errors import ConfigError

SCHEMA_VERSION = 1


def _units_2d(unit: str, dim: int) -> str:
    per_length = {"J": "J/m", "kg": "kg/m", "kg m/s": "kg/s", "m^3": "m^2"}
    return per_length.get(unit, unit) if dim == 2 else unit


def check_writable(path: str) -> None:
    """Refuse an output path that cannot be written, before anything runs."""
    path = os.fspath(path)
    parent = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise ConfigError(f"--out = {path!r} cannot be written: it is a directory")
    if not os.path.isdir(parent):
        raise ConfigError(f"--out = {path!r} cannot be written: directory {parent!r} does not "
                          "exist")
    if not os.access(parent, os.W_OK) or (os.path.exists(path) and not os.access(path, os.W_OK)):
        raise ConfigError(f"--out = {path!r} cannot be written: permission denied")


class RunWriter:
    """Appends diagnostics and snapshots to one HDF5 file, flushing after every chunk."""

    def __init__(self, path, setup, scenario: str, version: str):
        check_writable(path)
        self.path = os.fspath(path)
        try:
            self.f = h5py.File(self.path, "w")
        except OSError as e:
            raise ConfigError(f"--out = {self.path!r} cannot be written: {e}") from None
        f, m, s = self.f, setup.model, setup.state.particles
        dim = m.dim
        self.dim = dim
        f.attrs.update(schema_version=SCHEMA_VERSION, jaxmpm_version=version,
                       scenario=scenario, status="running",
                       complete=False, steps_total=setup.n_steps, steps_done=0, dt=m.dt,
                       dim=dim, created=datetime.datetime.now(datetime.UTC).isoformat())
        cfg = f.create_group("config")
        for k, v in setup.config.items():
            cfg.attrs[k] = v
        cfg.attrs["config_json"] = json.dumps(setup.config, sort_keys=True)
        g = f.create_group("grid")
        g.attrs.update(origin=m.grid.origin, dx=m.grid.dx, cells=m.grid.cells, units="m")
        mat = f.create_group("materials")
        mat.attrs["names"] = list(m.materials.names)
        for name, unit in (("youngs_modulus", "Pa"), ("poissons_ratio", "1"),
                           ("density", "kg/m^3")):
            self._data(mat, name, np.asarray(getattr(m.materials, name)), unit)
        part = f.create_group("particles")
        self._data(part, "material", np.asarray(s.material), "1")
        self._data(part, "body", setup.body_id, "1")
        self._data(part, "mass", np.asarray(s.mass), _units_2d("kg", dim))
        f.create_group("bodies").attrs["names"] = list(setup.bodies)
        self.diag = f.create_group("diagnostics")
        self.snap = f.create_group("snapshots")
        self.f.flush()

    def _data(self, group, name, value, unit, growable=False):
        value = np.asarray(value)
        kw = {}
        if growable:
            kw = dict(maxshape=(None,) + value.shape[1:],
                      chunks=(max(1, min(1024, 2**20 // max(1, value[0].nbytes))),)
                      + value.shape[1:])
        ds = group.create_dataset(name, data=value, **kw)
        ds.attrs["units"] = unit
        return ds

    def _append(self, group, name, value, unit):
        value = np.asarray(value)
        if name not in group:
            self._data(group, name, value, unit, growable=True)
            return
        ds = group[name]
        n = ds.shape[0]
        ds.resize(n + value.shape[0], axis=0)
        ds[n:] = value

    DIAG_UNITS = {"time": "s", "kinetic_energy": "J", "strain_energy": "J",
                  "momentum": "kg m/s", "mass": "kg", "body_momentum": "kg m/s"}

    def append_diagnostics(self, rows: dict[str, Any]) -> None:
        for k, v in rows.items():
            self._append(self.diag, k, v, _units_2d(self.DIAG_UNITS[k], self.dim))

    def append_snapshot(self, state, step: int) -> None:
        p = state.particles
        for name, value, unit in (("time", [float(state.time)], "s"), ("step", [step], "1"),
                                  ("x", p.x[None], "m"), ("v", p.v[None], "m/s"),
                                  ("stress", p.stress[None], "Pa"),
                                  ("volume", p.volume[None], _units_2d("m^3", self.dim))):
            self._append(self.snap, name, value, unit)

    def progress(self, steps_done: int) -> None:
        self.f.attrs["steps_done"] = steps_done
        self.f.flush()

    def close(self, status: str) -> None:
        if not self.f:
            return
        self.f.attrs["status"] = status
        self.f.attrs["complete"] = status == "complete"
        self.f.close()


def read(path) -> h5py.File:
    """Open a run file for reading, with a clear error if it is not one."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ConfigError(f"FILE = {path!r} is invalid: no such file")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ConfigError(f"FILE = {path!r} is invalid: not an HDF5 file ({e})") from None
    if "schema_version" not in f.attrs:
        f.close()
        raise ConfigError(f"FILE = {path!r} is invalid: not a jaxmpm run file (no schema_version)")
    if int(f.attrs["schema_version"]) > SCHEMA_VERSION:
        v = int(f.attrs["schema_version"])
        f.close()
        raise ConfigError(f"FILE = {path!r} has schema_version {v}: this jaxmpm reads <= "
                          f"{SCHEMA_VERSION}; upgrade jaxmpm")
    return f
