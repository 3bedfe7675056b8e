"""The ``jaxmpm`` command line, in-process through ``jaxmpm.cli.main`` (and once as a
subprocess): listing, running, the HDF5 file it writes, ``info``, ``plot``, bad input."""

import json
import os
import re
import signal
import subprocess
import sys
from functools import partial

import h5py
import numpy as np
import pytest
from helpers import (
    assert_draws_into_the_callers_axes,
    assert_sidecar_matches,
    datasets_without_units,
)

import jaxmpm
import jaxmpm.driver
import jaxmpm.plot
from jaxmpm import scenarios
from jaxmpm.cli import main

RUN_SETS = {"cells": "8", "t_end": "0.5", "frames": "2"}
RUN_ARGS = [a for k, v in RUN_SETS.items() for a in ("--set", f"{k}={v}")] + ["--quiet"]


@pytest.fixture(autouse=True)
def _keep_sigterm_handler():
    """``jaxmpm run`` installs a SIGTERM handler (and does not restore it); keep pytest's."""
    old = signal.getsignal(signal.SIGTERM)
    yield
    signal.signal(signal.SIGTERM, old)


SIGTERM_HANDLERS = {}  # the SIGTERM handler before and after the run_file run


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    """One complete small ``disks`` run, shared by the tests that read its file."""
    path = tmp_path_factory.mktemp("run") / "tmp.h5"
    old = signal.getsignal(signal.SIGTERM)
    try:
        rc = main(["run", "disks", "--out", str(path), *RUN_ARGS])
        SIGTERM_HANDLERS.update(before=old, after=signal.getsignal(signal.SIGTERM))
    finally:
        signal.signal(signal.SIGTERM, old)
    assert rc == 0
    return path


def one_stderr_line(capsys):
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n"), repr(err)
    assert "Traceback" not in err
    return lines[0]


# ------------------------------------------------------------------------------- scenarios
def test_scenarios_lists_every_scenario_and_parameter(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    blocks = [b for b in out.strip().split("\n\n")]
    assert [b.splitlines()[0].split(":")[0] for b in blocks] == scenarios.names()
    assert set(scenarios.names()) >= {"disks", "balls3d", "bar"}
    for block in blocks:
        head, *rows = block.splitlines()
        s = scenarios.get(head.split(":")[0])
        assert head == f"{s.name}: {s.summary}"
        assert len(rows) == len(s.parameters)
        for p, row in zip(s.parameters, rows):
            m = re.match(rf"^\s+{re.escape(p.name)}\s+= (.*)$", row)
            assert m, (p.name, row)
            rest = m.group(1)
            unit = f" [{p.unit}]" if p.unit not in ("", "-") else ""
            assert rest.startswith(f"{p.default!r}{unit}  {p.doc}"), (p.name, row)


def test_scenarios_one_name(capsys):
    assert main(["scenarios", "bar"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("bar: ") and "disks:" not in out


def test_scenarios_unknown_name(capsys):
    assert main(["scenarios", "nope"]) == 2
    line = one_stderr_line(capsys)
    assert "scenario" in line and "'nope'" in line


# ------------------------------------------------------------------------------------ run
def test_run_file_root_attributes(run_file):
    with h5py.File(run_file, "r") as f:
        a = f.attrs
        assert a["schema_version"] == jaxmpm.io.SCHEMA_VERSIONS["mpm"] == 2
        assert a["status"] == "complete"
        assert a["complete"] == True  # noqa: E712  (a numpy bool)
        assert a["scenario"] == "disks"
        assert a["dim"] == 2
        assert a["steps_done"] == a["steps_total"] > 0
        assert a["jaxmpm_version"] == jaxmpm.__version__


def test_run_leaves_the_sigterm_handler_as_it_found_it(run_file):
    assert SIGTERM_HANDLERS["after"] == SIGTERM_HANDLERS["before"]


def test_run_from_a_worker_thread_works(tmp_path):
    import threading

    out = {}
    path = tmp_path / "thread.h5"
    t = threading.Thread(
        target=lambda: out.update(rc=main(["run", "disks", "--out", str(path), *RUN_ARGS]))
    )
    t.start()
    t.join()
    assert out["rc"] == 0 and path.exists()


def test_run_file_config_round_trips(run_file):
    expect = scenarios.get("disks").config(RUN_SETS)
    assert expect["cells"] == 8 and expect["t_end"] == 0.5 and expect["frames"] == 2
    with h5py.File(run_file, "r") as f:
        cfg = json.loads(f["config"].attrs["config_json"])
        assert cfg == expect
        assert type(cfg["cells"]) is int and type(cfg["t_end"]) is float
        for k, v in expect.items():  # the per-key attributes hold the same values
            assert f["config"].attrs[k] == v, k
    setup = scenarios.get("disks").build(cfg)  # the stored configuration rebuilds the run
    with h5py.File(run_file, "r") as f:
        assert setup.n_steps == f.attrs["steps_total"]
        assert setup.model.dt == f.attrs["dt"]
        np.testing.assert_array_equal(f["snapshots/x"][0], np.asarray(setup.state.particles.x))


EXPECTED_UNITS_2D = {
    "diagnostics/time": "s",
    "diagnostics/kinetic_energy": "J/m",
    "diagnostics/strain_energy": "J/m",
    "diagnostics/internal_energy": "J/m",
    "diagnostics/momentum": "kg/s",
    "diagnostics/mass": "kg/m",
    "diagnostics/body_momentum": "kg/s",
    "snapshots/time": "s",
    "snapshots/step": "1",
    "snapshots/x": "m",
    "snapshots/v": "m/s",
    "snapshots/stress": "Pa",
    "snapshots/volume": "m^2",
    "snapshots/energy": "J/kg",
    "snapshots/damage": "1",
    "particles/mass": "kg/m",
    "particles/material": "1",
    "particles/body": "1",
    "materials/youngs_modulus": "Pa",
    "materials/poissons_ratio": "1",
    "materials/density": "kg/m^3",
}


def test_run_file_every_dataset_has_units(run_file):
    datasets = {}
    with h5py.File(run_file, "r") as f:
        f.visititems(
            lambda name, obj: (
                datasets.__setitem__(name, dict(obj.attrs))
                if isinstance(obj, h5py.Dataset)
                else None
            )
        )
    assert set(EXPECTED_UNITS_2D) <= set(datasets)
    missing = [n for n, attrs in datasets.items() if "units" not in attrs]
    assert not missing
    for name, unit in EXPECTED_UNITS_2D.items():
        assert datasets[name]["units"] == unit, name
    # every unit parses with astropy, the configuration's (angles in degrees) too
    assert datasets_without_units(run_file) == []
    with h5py.File(run_file, "r") as f:
        units = json.loads(f["config"].attrs["units_json"])
    assert units["youngs_modulus"] == "Pa" and units["cells"] == "1" and "scheme" not in units


def test_run_file_diagnostics_and_snapshots(run_file):
    with h5py.File(run_file, "r") as f:
        n_steps, dt = int(f.attrs["steps_total"]), float(f.attrs["dt"])
        d, s = f["diagnostics"], f["snapshots"]
        T = n_steps + 1  # the initial row and one per step
        n = f["particles/mass"].shape[0]
        assert d["time"].shape == d["kinetic_energy"].shape == d["strain_energy"].shape == (T,)
        assert d["mass"].shape == (T,)
        assert d["momentum"].shape == (T, 2)
        assert d["body_momentum"].shape == (T, 2, 2)
        t = d["time"][:]
        assert t[0] == 0.0
        # time accumulates dt once per step: n additions, each rounded
        np.testing.assert_allclose(t, dt * np.arange(T), rtol=1e-12, atol=0)
        total_mass = f["particles/mass"][:].sum()
        np.testing.assert_allclose(d["mass"][:], total_mass, rtol=1e-12)
        # per-body momenta add up to the total (two sums over the same terms)
        bm = d["body_momentum"][:]
        np.testing.assert_allclose(
            bm.sum(1), d["momentum"][:], rtol=0, atol=1e-12 * np.abs(bm).sum(1).max()
        )
        frames = 1 + int(f["config"].attrs["frames"])
        assert s["x"].shape == s["v"].shape == (frames, n, 2)
        assert s["stress"].shape == (frames, n, 3) and s["volume"].shape == (frames, n)
        steps = s["step"][:]
        assert steps[0] == 0 and steps[-1] == n_steps and np.all(np.diff(steps) > 0)
        np.testing.assert_array_equal(s["time"][:], t[steps])  # the same state's time
        assert np.all(np.isfinite(s["x"][:])) and np.all(np.isfinite(s["stress"][:]))


def test_run_file_records_its_provenance(run_file, capsys):
    """Versions, commit, backend, device, float64 flag and XLA flags in every file, and
    ``info`` prints them in one line."""
    import jax

    with h5py.File(run_file, "r") as f:
        p = json.loads(f.attrs["provenance_json"])
    assert p["jaxmpm_version"] == jaxmpm.__version__ and p["jax_version"] == jax.__version__
    assert p["backend"] == jax.default_backend() and p["x64"] is True
    assert set(p) >= {"git_commit", "jaxlib_version", "device_kind", "xla_flags", "host"}
    assert main(["info", str(run_file)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("made by:"))
    assert f"jax {jax.__version__}" in line and "x64 on" in line
    with h5py.File(run_file, "r") as f:
        assert line.endswith(f" on {f.attrs['created']}")  # and when


def test_help_lists_examples(capsys):
    """The command's own help ends with examples, as each subcommand's does."""
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "examples:\n  jaxmpm scenarios grazing-mars" in out and "COMMAND --help" in out
    for command in ("run", "info", "plot", "fit", "fit-properties", "scenarios"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        assert "examples:\n  jaxmpm " in capsys.readouterr().out, command


def test_info_prints_the_summary(run_file, capsys):
    assert main(["info", str(run_file)]) == 0
    out = capsys.readouterr().out
    with h5py.File(run_file, "r") as f:
        steps, n = int(f.attrs["steps_total"]), f["particles/mass"].shape[0]
    assert f"file:        {run_file} (schema 2, jaxmpm {jaxmpm.__version__})" in out
    assert "scenario:    disks   status: complete" in out
    assert f"steps:       {steps} of {steps}, dt = " in out
    assert f"{n} particles; materials: disk" in out
    assert "cells=8" in out and "t_end=0.5" in out and "frames=2" in out
    assert f"({steps + 1} diagnostic rows, 3 snapshots)" in out
    assert "body disk_lower:" in out and "body disk_upper:" in out


def test_plot_writes_pngs(run_file, tmp_path, capsys):
    out_dir = tmp_path / "figs"
    assert main(["plot", str(run_file), "--out", str(out_dir)]) == 0
    names = {"energy.png", "velocities.png", "snapshots_material.png", "snapshots_stress.png"}
    assert {p.name for p in out_dir.iterdir()} == names
    for name in names:
        data = (out_dir / name).read_bytes()
        assert len(data) > 1000 and data[:8] == b"\x89PNG\r\n\x1a\n", name
    printed = capsys.readouterr().out.splitlines()
    assert sorted(printed) == sorted(f"wrote {out_dir / n}" for n in names)


# (figure function, number of Axes: None for ax=); the run file has 3 snapshots
MPM_FIGURES = [
    pytest.param(jaxmpm.plot.energy_figure, 2, id="energy"),
    pytest.param(jaxmpm.plot.momentum_figure, None, id="velocities"),
    pytest.param(jaxmpm.plot.snapshot_figure, 3, id="snapshots-material"),
    pytest.param(partial(jaxmpm.plot.snapshot_figure, colour="stress"), 3, id="snapshots-stress"),
]


@pytest.mark.parametrize("figure, n", MPM_FIGURES)
def test_plot_figures_draw_into_the_callers_axes(run_file, figure, n):
    assert_draws_into_the_callers_axes(run_file, figure, n)


# ------------------------------------------------------------------------------ bad input
OUT = "{out}"  # replaced by a path in the test's empty tmp_path


def run_with(scenario, *sets):
    return ["run", scenario, "--out", OUT, "--quiet", *(a for kv in sets for a in ("--set", kv))]


def run_disks(*sets):
    return run_with("disks", *sets)


BAD_RUNS = [
    pytest.param(["run", "nope", "--out", OUT], "scenario = 'nope'", id="unknown-scenario"),
    pytest.param(run_disks("colour=red"), "'colour'", id="unknown-key"),
    pytest.param(run_disks("cells=abc"), "cells = 'abc'", id="cells-abc"),
    pytest.param(run_disks("cells=1.5"), "cells = '1.5'", id="cells-1.5"),
    pytest.param(run_disks("cells=3"), "cells = 3", id="cells-below-min"),
    pytest.param(run_disks("youngs_modulus=0"), "youngs_modulus = 0.0", id="E-zero"),
    pytest.param(run_disks("youngs_modulus=-5"), "youngs_modulus = -5.0", id="E-negative"),
    pytest.param(run_disks("poissons_ratio=0.5"), "poissons_ratio = 0.5", id="nu-0.5"),
    pytest.param(run_disks("poissons_ratio=-1"), "poissons_ratio = -1.0", id="nu-minus-1"),
    pytest.param(run_disks("t_end=nan"), "t_end = 'nan'", id="t_end-nan"),
    pytest.param(run_disks("scheme=usl"), "scheme = 'usl'", id="scheme"),
    pytest.param(run_disks("cells=8", "dt=1.0"), "dt = 1.0", id="dt-above-cfl"),
    # radius 0.01 m at cells=8 holds no lattice point (spacing 0.0625 m): zero particles.
    # The message names the quantity that is invalid, not the radius (see the report).
    pytest.param(run_disks("cells=8", "radius=0.01"), "particle count = 0", id="zero-particles"),
    pytest.param(run_disks("cells"), "--set 'cells'", id="set-without-="),
    pytest.param(run_disks("=8"), "--set '=8'", id="set-without-key"),
    pytest.param(["run", "disks"], "--out", id="no-out"),
    pytest.param(["run", "disks", "--out"], "--out", id="out-without-value"),
    pytest.param(["frobnicate"], "frobnicate", id="unknown-command"),
    pytest.param(
        run_with("grazing-mars", "viscosity_linear=-1"),
        "viscosity_linear = -1.0 is invalid: must be >= 0",
        id="negative-viscosity",
    ),
    pytest.param(
        run_with("grazing-mars", "physics=hydro"),
        "physics",
        id="unknown-physics",
    ),
    pytest.param(
        run_with("grazing-mars", "grid_block=3"),
        "grid_block = 3 is invalid: must be -1, 0, 2, 4 or 8",
        id="grid-block",
    ),
    pytest.param(
        run_with("grazing-mars", "grid_headroom=0.5"),
        "grid_headroom = 0.5 is invalid: must be >= 1",
        id="grid-headroom",
    ),
]


@pytest.mark.parametrize("argv, names", BAD_RUNS)
def test_bad_run_input(argv, names, tmp_path, capsys):
    argv = [a.replace(OUT, str(tmp_path / "out.h5")) for a in argv]
    rc = main(argv)
    line = one_stderr_line(capsys)
    assert rc == 2
    # one prefix: "jaxmpm: error:", or "jaxmpm run: error:" for what argparse refuses
    assert re.match(r"jaxmpm( [a-z-]+)?: error: ", line) and line.count("error:") == 1, line
    assert names in line, line
    assert list(tmp_path.iterdir()) == []  # no output file


def test_out_in_a_missing_directory(tmp_path, capsys):
    out = tmp_path / "missing" / "x.h5"
    assert main(["run", "disks", "--out", str(out), *RUN_ARGS]) == 2
    line = one_stderr_line(capsys)
    assert "--out" in line and "does not exist" in line
    assert list(tmp_path.iterdir()) == []


def test_out_is_a_directory(tmp_path, capsys):
    out = tmp_path / "adir"
    out.mkdir()
    assert main(["run", "disks", "--out", str(out), *RUN_ARGS]) == 2
    line = one_stderr_line(capsys)
    assert "--out" in line and "directory" in line
    assert out.is_dir() and list(out.iterdir()) == []
    assert list(tmp_path.iterdir()) == [out]


@pytest.mark.parametrize("content", [None, b"not an hdf5 file"])
def test_info_bad_file(tmp_path, capsys, content):
    path = tmp_path / "x.h5"
    if content is not None:
        path.write_bytes(content)
    assert main(["info", str(path)]) == 2
    line = one_stderr_line(capsys)
    assert "FILE" in line and str(path) in line


def test_subprocess_bad_input_exit_status(tmp_path):
    out = tmp_path / "x.h5"
    env = dict(os.environ, JAX_PLATFORMS="cpu")  # no accelerator probing messages
    r = subprocess.run(
        [sys.executable, "-m", "jaxmpm", "run", "nope", "--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.splitlines()) == 1 and "scenario = 'nope'" in r.stderr, r.stderr
    assert r.stdout == ""
    assert not out.exists()


# ----------------------------------------------------------------------------- interrupt
def test_interrupted_run_keeps_the_first_chunk(tmp_path, capsys, monkeypatch, run_file):
    real = jaxmpm.driver.make_chunk
    calls = []

    def make_chunk(setup, *args):
        chunk, observe = real(setup, *args)

        def interrupting(state):
            calls.append(1)
            if len(calls) > 1:
                raise KeyboardInterrupt
            return chunk(state)

        return interrupting, observe

    monkeypatch.setattr(jaxmpm.driver, "make_chunk", make_chunk)
    out = tmp_path / "int.h5"
    rc = main(["run", "disks", "--out", str(out), *RUN_ARGS])
    assert rc == 130
    assert len(calls) == 2
    assert "interrupted" in capsys.readouterr().err
    with h5py.File(out, "r") as f, h5py.File(run_file, "r") as full:
        assert f.attrs["status"] == "interrupted"
        assert f.attrs["complete"] == False  # noqa: E712  (a numpy bool)
        every = int(full["snapshots/step"][1])  # steps per chunk
        assert 0 < every < int(full.attrs["steps_total"])
        assert f.attrs["steps_done"] == every
        assert f.attrs["steps_total"] == full.attrs["steps_total"]
        for name in (
            "time",
            "kinetic_energy",
            "strain_energy",
            "internal_energy",
            "momentum",
            "mass",
            "body_momentum",
        ):
            got = f[f"diagnostics/{name}"][:]
            assert got.shape[0] == every + 1, name
            # the same compiled chunk on the same input: bit-identical to the full run
            np.testing.assert_array_equal(got, full[f"diagnostics/{name}"][: every + 1])
        np.testing.assert_array_equal(f["snapshots/step"][:], [0, every])
        for name in ("time", "x", "v", "stress", "volume"):
            np.testing.assert_array_equal(f[f"snapshots/{name}"][:], full[f"snapshots/{name}"][:2])
    assert assert_sidecar_matches(out) == 2  # the sidecar names the frames on disk, no more
