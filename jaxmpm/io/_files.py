"""HDF5 run files: written as the run goes, schema versioned, SI units on every dataset.

Schema version 1 (documented in docs/file-format.md):

    /                     attrs: schema_version, jaxmpm_version, scenario, status
                          ("running" | "complete" | "interrupted" | "failed: ..."),
                          complete (bool), steps_total, steps_done, dt [s], dim, created
    /config               attrs: every scenario parameter (the full configuration), and
                          config_json (the same, as JSON)
    /grid                 attrs: origin [m], dx [m], cells
    /materials/*          names; the model's constants (elastic: youngs_modulus [Pa],
                          poissons_ratio [1], density [kg/m^3])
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

import json
import logging
import os
from typing import Any

import numpy as np

from ..errors import ConfigError
from ._base import FileWriter
from ._dims import PARTICLE_DIMS, SERIES_DIMS, STATE_DIMS, TRENCH_DIMS, label
from ._read import CHECKPOINT_SLOTS, latest_checkpoint
from ._xdmf import sidecar_path, write_sidecar

log = logging.getLogger(__name__)

FRAGMENT_ELEMENTS = (
    ("a", "m"),
    ("e", "1"),
    ("i", "rad"),
    ("a_eq", "m"),
    ("periapsis", "m"),
    ("apoapsis", "m"),
)


def _units_2d(unit: str, dim: int) -> str:
    per_length = {"J": "J/m", "kg": "kg/m", "kg m/s": "kg/s", "m^3": "m^2"}
    return per_length.get(unit, unit) if dim == 2 else unit


def config_units(scenario: str, config: dict) -> dict[str, str]:
    """The unit, as a string that ``astropy.units.Unit`` parses, of every number of a
    scenario's configuration (``"1"``: dimensionless; angles are the scenario's degrees)."""
    from .. import scenarios

    try:
        params = {p.name: p for p in scenarios.get(scenario).parameters}
    except ConfigError:  # not a registered scenario: no table of units
        return {}
    out = {}
    for key, value in config.items():
        p = params.get(key)
        if p is None or isinstance(value, str | bool):
            continue
        out[key] = "1" if p.unit in ("", "-") else p.unit
    return out


class _RunFile(FileWriter):
    """A run file: the scenario, the configuration and a status."""

    def __init__(self, path, kind: str, scenario: str, version: str, config: dict):
        super().__init__(
            path,
            kind,
            "--out",
            jaxmpm_version=version,
            scenario=scenario,
            status="running",
            complete=False,
        )
        cfg = self.f.create_group("config")
        for k, v in config.items():
            cfg.attrs[k] = v
        cfg.attrs["config_json"] = json.dumps(config, sort_keys=True)
        cfg.attrs["units_json"] = json.dumps(config_units(scenario, config), sort_keys=True)
        if os.path.lexists(sidecar_path(self.path)):  # the replaced run's
            os.remove(sidecar_path(self.path))

    def flush(self) -> None:
        """Everything written so far to disk, then the XDMF sidecar if the snapshots have
        changed since it was written (it never names a frame that is not on disk)."""
        super().flush()
        snap = self.f.get("snapshots/time")
        frames = None if snap is None else snap.shape[0]
        if frames is not None and frames != getattr(self, "_described", None):
            try:
                write_sidecar(self.f, self.path)
            except OSError as e:  # the run goes on: the HDF5 file holds everything
                log.warning("the XDMF sidecar of %s was not written: %s", self.path, e)
            self._described = frames

    def _label(self, group) -> None:
        """Named dimensions (HDF5 dimension scales) on ``group``'s datasets, once."""
        label(self.f, group, {**PARTICLE_DIMS, **SERIES_DIMS})

    def _fragments(self, parent, frags, linking_length: float) -> None:
        """``fragments/``: count, mass, centre-of-mass state and elements of each fragment."""
        g = parent.create_group("fragments")
        g.attrs["linking_length"] = linking_length
        g.attrs["linking_length_units"] = "m"
        cols = {
            "count": ([f.count for f in frags], "1"),
            "mass": ([f.mass for f in frags], "kg"),
            "r": (np.reshape([f.r for f in frags], (-1, 3)), "m"),
            "v": (np.reshape([f.v for f in frags], (-1, 3)), "m/s"),
        }
        for key, unit in FRAGMENT_ELEMENTS:
            cols[key] = ([f.elements[key] for f in frags], unit)
        for k, (v, unit) in cols.items():
            self._data(g, k, np.asarray(v, float if k != "count" else int), unit)

    def close(self, status: str) -> None:
        if not self.f:
            return
        self.f.attrs["status"] = status
        self.f.attrs["complete"] = status == "complete"
        super().close()


class RunWriter(_RunFile):
    """Appends MPM diagnostics and snapshots, flushing after every chunk."""

    def __init__(self, path, setup, scenario: str, version: str):
        super().__init__(path, "mpm", scenario, version, setup.config)
        f, m, s = self.f, setup.model, setup.state.particles
        dim = m.dim
        self.dim = dim
        f.attrs.update(steps_total=setup.n_steps, steps_done=0, dt=m.dt, dim=dim)
        frames = setup.config.get("frames")
        self.expected = {"/diagnostics": setup.n_steps + 1}
        if frames:
            self.expected["/snapshots"] = int(frames) + 1
        g = f.create_group("grid")
        g.attrs.update(origin=m.grid.origin, dx=m.grid.dx, cells=m.grid.cells, units="m")
        mat = f.create_group("materials")
        mat.attrs["names"] = list(m.materials.names)
        for name, (value, unit) in m.materials.constants().items():
            self._data(mat, name, np.asarray(value), unit)
        part = f.create_group("particles")
        self._data(part, "material", np.asarray(s.material), "1")
        self._data(part, "body", setup.body_id, "1")
        self._data(part, "mass", np.asarray(s.mass), _units_2d("kg", dim))
        f.create_group("bodies").attrs["names"] = list(setup.bodies)
        self._label(part)
        self.diag = f.create_group("diagnostics")
        self.snap = f.create_group("snapshots")
        self.flush()

    DIAG_UNITS = {
        "time": "s",
        "kinetic_energy": "J",
        "strain_energy": "J",
        "internal_energy": "J",
        "momentum": "kg m/s",
        "mass": "kg",
        "body_momentum": "kg m/s",
    }

    def append_diagnostics(self, rows: dict[str, Any]) -> None:
        for k, v in rows.items():
            self._append(self.diag, k, v, _units_2d(self.DIAG_UNITS[k], self.dim))
        self._label(self.diag)

    def append_snapshot(self, state, step: int) -> None:
        p = state.particles
        for name, value, unit in (
            ("time", [float(state.time)], "s"),
            ("step", [step], "1"),
            ("x", p.x[None], "m"),
            ("v", p.v[None], "m/s"),
            ("stress", p.stress[None], "Pa"),
            ("volume", p.volume[None], _units_2d("m^3", self.dim)),
            ("energy", p.energy[None], "J/kg"),
            ("damage", p.damage[None], "1"),
        ):
            self._append(self.snap, name, value, unit)
        self._label(self.snap)

    def progress(self, steps_done: int) -> None:
        self.f.attrs["steps_done"] = steps_done
        self.flush()


class OrbitWriter(_RunFile):
    """Writes the outcome of a test-particle propagation chunk by chunk."""

    OUTCOME_UNITS = {
        "fate": "1",
        "class": "1",
        "t": "s",
        "r": "m",
        "v": "m/s",
        "capture_weight": "1",
        "a": "m",
        "e": "1",
        "i": "rad",
        "raan": "rad",
        "argp": "rad",
        "true_anomaly": "rad",
        "mean_anomaly": "rad",
        "periapsis": "m",
        "apoapsis": "m",
        "a_eq": "m",
        "energy": "J/kg",
        "steps": "1",
    }

    def __init__(self, path, setup, scenario: str, version: str, fates, classes):
        super().__init__(path, "orbits", scenario, version, setup.config)
        f = self.f
        f.attrs.update(particles_total=len(setup.mass), particles_done=0)
        self.expected = {"/outcome": len(setup.mass)}
        ini = f.create_group("initial")
        self._data(ini, "r", setup.r0, "m")
        self._data(ini, "v", setup.v0, "m/s")
        self._data(ini, "mass", setup.mass, "kg")
        self.out = f.create_group("outcome")
        self.out.attrs["fates"] = list(fates)
        self.out.attrs["classes"] = list(classes)
        f.flush()

    def append(self, rows: dict) -> None:
        for k, v in rows.items():
            self._append(self.out, k, v, self.OUTCOME_UNITS[k])
        self.f.attrs["particles_done"] = self.out["class"].shape[0]
        self.flush()

    def write_fragments(self, frags, linking_length: float) -> None:
        self._fragments(self.f, frags, linking_length)
        self.flush()


class GrazingWriter(_RunFile):
    """A grazing-impact run: MPM budgets and snapshots chunk by chunk, a resumable
    checkpoint of the coupled state after every chunk, then the outcome."""

    BUDGET_UNITS = {
        "time": "s",
        "mass_on_grid": "kg",
        "mass_free": "kg",
        "mass_landed": "kg",
        "momentum": "kg m/s",
        "peak_pressure": "Pa",
        "melted_mass": "kg",
        "grid_blocks": "1",
    }
    CHECKPOINT = ("x", "v", "mass", "volume", "stress", "material", "energy", "damage")
    CHECKPOINT_UNITS = {
        "x": "m",
        "v": "m/s",
        "mass": "kg",
        "volume": "m^3",
        "stress": "Pa",
        "material": "1",
        "energy": "J/kg",
        "damage": "1",
    }

    def resized(self, grid, config: dict) -> None:
        """On a resume with a new grid capacity: ``/grid``'s ``capacity`` and the stored
        configuration say what the rest of the run uses."""
        self.f["grid"].attrs["capacity"] = grid.capacity
        for k, v in config.items():
            self.f["config"].attrs[k] = v
        self.f["config"].attrs["config_json"] = json.dumps(config, sort_keys=True)

    def __init__(self, path, setup, scenario: str, version: str, model, start, steps_total):
        super().__init__(path, "grazing", scenario, version, setup.config)
        f = self.f
        f.attrs.update(
            steps_total=steps_total,
            steps_done=0,
            dt=model.dt,
            dim=3,
            stage="mpm",
            entry_time=float(start.entry_time),
        )
        self.expected = {"/budget": steps_total + 1, "/snapshots": int(setup.frames) + 1}
        g = f.create_group("grid")
        g.attrs.update(
            origin=model.grid.origin,
            dx=model.grid.dx,
            cells=model.grid.cells,
            block=model.grid.block,
            capacity=model.grid.capacity,
            units="m",
        )
        mat = f.create_group("materials")
        mat.attrs["names"] = list(model.materials.names)
        for name, (value, unit) in model.materials.constants().items():
            self._data(mat, name, np.asarray(value), unit)
        p = start.coupled.state.particles
        part = f.create_group("particles")
        self._data(part, "material", np.asarray(p.material), "1")
        body = np.zeros(p.mass.shape[0], np.int32)
        body[start.n_patch :] = 1
        self._data(part, "body", body, "1")
        self._data(part, "mass", np.asarray(p.mass), "kg")
        self._data(part, "x0", np.asarray(p.x), "m")
        f.create_group("bodies").attrs["names"] = ["patch", "impactor"]
        self._label(part)
        self._data(f, "site_axes", np.asarray(start.axes), "1")
        f.create_group("budget")
        f.create_group("snapshots")
        f.flush()

    def append_chunk(self, rows, coupled, steps_done: int) -> None:
        for k, v in rows.items():
            self._append(self.f["budget"], k, v, self.BUDGET_UNITS[k])
        self._label(self.f["budget"])
        self.snapshot(coupled)
        self.checkpoint(coupled, steps_done)

    def snapshot(self, c) -> None:
        p = c.state.particles
        snap = self.f["snapshots"]
        for name, value, unit in (
            ("time", [float(c.state.time)], "s"),
            ("x", p.x[None], "m"),
            ("v", p.v[None], "m/s"),
            ("phase", c.phase[None], "1"),
            ("stress", p.stress[None], "Pa"),
            ("energy", p.energy[None], "J/kg"),
            ("damage", p.damage[None], "1"),
        ):
            self._append(snap, name, np.asarray(value), unit)
        self._label(snap)

    def checkpoint(self, c, steps_done: int) -> None:
        """Write the resumable state (the whole coupled state, exactly) crash-safely: into
        the slot that does not hold the latest checkpoint (its datasets allocated once and
        written in place), marked complete once written and flushed, and only then named
        by the root attribute ``checkpoint`` (the slot's index, changed in place).  A kill
        at any point leaves the previous checkpoint whole and named.  The slot records how
        many budget rows and snapshots the file had, so that a resume drops any written
        after it."""
        latest = latest_checkpoint(self.f)
        first = latest is not None and latest.name == "/" + CHECKPOINT_SLOTS[0]
        slot = CHECKPOINT_SLOTS[1] if first else CHECKPOINT_SLOTS[0]
        g = self.f.require_group(slot)
        self.set(g, complete=False)
        p = c.state.particles
        for name in self.CHECKPOINT:
            self._rewrite(g, name, np.asarray(getattr(p, name)), self.CHECKPOINT_UNITS[name])
        self._rewrite(g, "phase", np.asarray(c.phase), "1")
        self._rewrite(g, "time", np.asarray(c.state.time), "s")
        self._rewrite(g, "step", np.asarray(c.state.step), "1")
        counts = dict(
            steps_done=steps_done,
            budget_rows=self.f["budget/time"].shape[0],
            snapshots=self.f["snapshots/time"].shape[0],
        )
        self.set(g, **counts, complete=True)
        self.flush()
        self.set(checkpoint=CHECKPOINT_SLOTS.index(slot), steps_done=steps_done)
        self.flush()

    def rewind(self) -> None:
        """Drop the budget rows and snapshots written after the latest checkpoint (a run
        killed between them and the checkpoint), before a resume appends again."""
        g = latest_checkpoint(self.f)
        for group, key in (("budget", "budget_rows"), ("snapshots", "snapshots")):
            if key in g.attrs:
                n = int(g.attrs[key])
                for ds in self.f[group].values():
                    if ds.shape[0] > n:
                        ds.resize(n, axis=0)

    def write_outcome(self, trench, ejecta, fragments, linking_length, melted=None) -> None:
        """The outcome group; ``melted``: the melted mass [kg] per material at the end of
        the MPM phase (``outcome/shock``, with the run's peak pressure on the grid)."""
        if "outcome" in self.f:
            del self.f["outcome"]
        out = self.f.create_group("outcome")
        t = out.create_group("trench")
        units = {
            "depth": "m",
            "top_material": "1",
            "s_centres": "m",
            "w_centres": "m",
            "width": "m",
            "length": "m",
            "max_depth": "m",
            "volume": "m^3",
            "ice_exposed_area": "m^2",
            "soft_volume": "m^3",
            "smooth_depth": "m",
        }
        for k, unit in units.items():
            self._data(t, k, np.asarray(getattr(trench, k)), unit)
        e = out.create_group("ejecta")
        units = {
            "fate": "1",
            "klass": "1",
            "t": "s",
            "r": "m",
            "v": "m/s",
            "capture_weight": "1",
            "captured_mass": "kg",
            "escaped_mass": "kg",
            "reimpacted_mass": "kg",
            "grid_mass": "kg",
            "soft_captured_mass": "kg",
        }
        for k, unit in units.items():
            self._data(e, "class" if k == "klass" else k, np.asarray(getattr(ejecta, k)), unit)
        e.attrs["classes"] = ["captured", "re-impacted", "escaped"]
        e.attrs["class_minus_one"] = "on the grid at the end of the MPM phase"
        label(self.f, t, TRENCH_DIMS)
        label(self.f, e, STATE_DIMS)
        self._fragments(out, fragments, linking_length)
        if melted is not None:
            sh = out.create_group("shock")
            self._data(sh, "melted_mass", np.asarray(melted, np.float64), "kg")
            sh.attrs["materials"] = list(self.f["materials"].attrs["names"])
            peak = self.f["budget/peak_pressure"][:] if "peak_pressure" in self.f["budget"] else []
            self._data(sh, "peak_pressure", np.float64(np.max(peak) if len(peak) else 0.0), "Pa")
        self.f.attrs["stage"] = "done"
        self.flush()


def read_fragments(g) -> list:
    """The fragments stored by a writer's ``fragments/`` group."""
    from ..gravity.capture import Fragment

    return [
        Fragment(
            int(g["count"][k]),
            float(g["mass"][k]),
            g["r"][k],
            g["v"][k],
            {key: float(g[key][k]) for key, _ in FRAGMENT_ELEMENTS},
        )
        for k in range(g["mass"].shape[0])
    ]
