"""The command line's answers to faults: a run stopped inside jit, an output that exists,
damaged and truncated files, a closed output pipe, a killed writer, a file still being
written, and impact parameters out of range under jit.  Each is one line and a status,
never a traceback."""

import os
import subprocess
import sys
import time

import equinox as eqx
import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import one_line

from jaxmpm.cli import main
from jaxmpm.errors import ConfigError, reason

QUICK = ["--quiet", "--set", "cells=8", "--set", "t_end=0.05"]
ENV = dict(os.environ, JAX_PLATFORMS="cpu")


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    path = tmp_path_factory.mktemp("faults") / "done.h5"
    assert main(["run", "disks", "--out", str(path), *QUICK]) == 0
    return path


def test_a_run_stopped_inside_jit_reports_its_reason(tmp_path, capsys):
    """The disks run past its grid's room: the in-jit check's own sentence, on stderr and
    in the file's status, not equinox's first line about the stack."""
    out = tmp_path / "f.h5"
    assert main(["run", "disks", "--out", str(out), "--quiet", "--set", "t_end=10"]) == 1
    line = one_line(capsys)
    assert "a particle left the grid" in line and "stack" not in line, line
    with h5py.File(out, "r") as f:
        assert f.attrs["status"] == (
            "failed: a particle left the grid; enlarge the grid or add walls"
        )
    # its figures are drawn, with a warning that they end where the run stopped
    assert main(["plot", str(out), "--out", str(tmp_path / "plots")]) == 0
    err = capsys.readouterr().err
    assert "is not complete (status: failed: a particle left the grid" in err, err


def test_reason_finds_the_check_after_the_stack():
    e = RuntimeError(
        'Above is the stack outside of JIT.\n  File x\n    eqx.error_if(x, b, "jaxmpm: no")\n'
        "\nequinox.EquinoxRuntimeError: jaxmpm: a particle left the grid\n\n---\nhelp"
    )
    assert reason(e) == "a particle left the grid"
    assert reason(ValueError("first\nsecond")) == "first"
    assert reason(KeyError()) == "KeyError"


def test_run_refuses_an_existing_out_unless_forced(tmp_path, capsys):
    out = tmp_path / "notes.txt"
    out.write_text("keep me")
    assert main(["run", "disks", "--out", str(out), *QUICK]) == 2
    line = one_line(capsys)
    assert "--out" in line and "exists" in line and "--force" in line and "--resume" in line
    assert out.read_text() == "keep me"
    assert main(["run", "disks", "--out", str(out), "--force", *QUICK]) == 0
    with h5py.File(out, "r") as f:
        assert f.attrs["status"] == "complete"


def test_fit_refuses_an_existing_out_and_unknown_choices(tmp_path, capsys):
    out = tmp_path / "fit.h5"
    out.write_text("")
    assert main(["fit", "valles", "--out", str(out), "--steps", "1"]) == 2
    assert "exists" in one_line(capsys)
    for flag, value in (("--mode", "sideways"), ("--optimizer", "sgd")):
        assert main(["fit", "valles", "--out", str(tmp_path / "g.h5"), flag, value]) == 2
        line = one_line(capsys)
        assert line.startswith("jaxmpm fit: error: argument " + flag) and "choose" in line


def _damage(path, how):
    data = bytearray(path.read_bytes())
    if how == "truncated":
        return bytes(data[: len(data) // 2])
    if how == "corrupted":  # bytes overwritten where HDF5 keeps object headers and heaps
        junk = bytes(range(256)) * 32
        for start in (2048, len(data) // 3):
            data[start : start + 4096] = junk[: len(data[start : start + 4096])]
        return bytes(data)
    return {"empty": b"", "text": b"a text file\n"}[how]


@pytest.mark.parametrize("how", ["truncated", "corrupted", "empty", "text"])
@pytest.mark.parametrize("command", ["info", "plot"])
def test_damaged_files_are_one_line(done, tmp_path, capsys, how, command):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(_damage(done, how))
    extra = ["--out", str(tmp_path / "png")] if command == "plot" else []
    assert main([command, str(bad), *extra]) == 2
    line = one_line(capsys)
    assert line.startswith("jaxmpm: error: FILE = ") and str(bad) in line, line


def test_info_into_a_closed_pipe(done):
    """``jaxmpm info run.h5 | head -1``: no BrokenPipeError traceback."""
    r = subprocess.run(
        f"{sys.executable} -m jaxmpm info {done} | head -1",
        shell=True,
        capture_output=True,
        text=True,
        env=ENV,
        timeout=120,
    )
    assert r.stdout.startswith("file:") and len(r.stdout.splitlines()) == 1
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr


def _begun(path) -> bool:
    """Whether the writer has written the file's root attributes (a file that HDF5 has only
    just created has no complete header yet)."""
    try:
        with h5py.File(path, "r", locking=False) as f:
            return "heartbeat" in f.attrs
    except OSError:
        return False


def test_info_reads_a_file_being_written_and_names_a_killed_writer(tmp_path, capsys):
    """A run killed with SIGKILL while it writes: ``info`` reads the file (no lock
    refusal) and says that its writer no longer runs."""
    out = tmp_path / "k.h5"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "jaxmpm",
            "run",
            "disks",
            "--out",
            str(out),
            "--quiet",
            "--set",
            "t_end=5",
        ],
        env=ENV,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not _begun(out):
        time.sleep(0.05)
    assert _begun(out)
    # the file exists and is open for writing: info reads it while the run goes on
    assert main(["info", str(out)]) == 0
    assert "status:      " not in capsys.readouterr().err
    p.kill()
    p.wait()
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    status = next(line for line in text.splitlines() if "status:" in line)
    if "running" in status:  # killed before its end: it says so
        assert f"pid {p.pid}" in status and "no longer runs" in status, status


def test_info_names_the_killed_writer_of_an_ensemble(tmp_path, capsys):
    """An ensemble file left ``running`` by a writer that is gone: ``info`` says so."""
    from inference.ensemble import _EnsembleFile

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    path = tmp_path / "ens.h5"
    w, _ = _EnsembleFile.open(str(path), np.array([[0.2, 1e4, 1e18]] * 2), "{}", False)
    w.set(writer_pid=gone.pid)
    w.f.close()  # killed: no status written
    assert main(["info", str(path)]) == 0
    status = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("status:"))
    assert f"running (its writer (pid {gone.pid}" in status and "0 of 2 members" in status


def test_info_reads_a_file_another_process_holds_open(done, tmp_path, capsys):
    held = tmp_path / "held.h5"
    held.write_bytes(done.read_bytes())
    holder = subprocess.Popen(  # a writer holds the file, and HDF5's lock on it
        [
            sys.executable,
            "-c",
            f"import h5py, time; f = h5py.File({str(held)!r}, 'a'); "
            "print('open', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "open"
        assert main(["info", str(held)]) == 0
        assert "file:" in capsys.readouterr().out
    finally:
        holder.kill()
        holder.wait()


def test_impact_parameters_are_checked_under_jit():
    """A negative angle: refused at once when concrete (parameter, value, range), and a
    stopped run naming the parameter and its range under jit (no silent trench)."""
    from jaxmpm import scenarios
    from jaxmpm.gravity import check_params

    s = scenarios.get("grazing-mars")
    setup = s.builder(s.config({}))
    bad = eqx.tree_at(lambda q: q.angle, setup.params, jnp.asarray(-0.3))
    with pytest.raises(ConfigError, match=r"angle = -0.3 is invalid: must be in \(0, pi/2\]"):
        check_params(bad)
    nan = eqx.tree_at(lambda q: q.mass, setup.params, jnp.asarray(jnp.nan))
    for params, name in ((bad, "angle"), (nan, "mass")):
        with pytest.raises(Exception) as e:
            jax.block_until_ready(eqx.filter_jit(check_params)(params))
        assert reason(e.value).startswith(f"impact parameter {name} must be"), reason(e.value)


@pytest.mark.parametrize(
    "name, value, words",
    [
        ("spacing", "100", "more than 32-bit indices reach"),
        ("spacing", "1e-300", "more than 32-bit indices reach"),
        ("spacing", "10e3", "GiB, and this machine has 1 GiB"),
        ("impactor_particles", "10000000000", "lower impactor_particles"),
        ("impactor_particles", "30000000", "GiB, and this machine has 1 GiB"),
    ],
)
def test_a_run_that_cannot_fit_is_refused_before_it_starts(
    tmp_path, capsys, monkeypatch, name, value, words
):
    """Spacings or impactor particle counts whose particles or grid cannot be indexed, or
    need more memory than the machine has (here made 1 GiB), are refused in one line with
    the estimate, naming the parameter responsible, before any array is built."""
    import jaxmpm.scenarios.grazing as grazing

    monkeypatch.setattr(grazing, "memory_limit", lambda: float(2**30))
    out = tmp_path / "x.h5"
    assert main(["run", "grazing-mars", "--out", str(out), "--set", f"{name}={value}"]) == 2
    line = one_line(capsys)
    assert line.startswith(f"jaxmpm: error: {name} = ") and words in line, line
    assert not out.exists()


def test_an_interrupt_before_the_first_chunk_is_the_files_status(tmp_path, capsys, monkeypatch):
    """Ctrl-C (or SIGTERM) while the first chunk compiles: the file's status says
    interrupted (not running), and the message does not claim it keeps finished chunks."""
    import jaxmpm.driver

    def interrupted(setup, steps):
        raise KeyboardInterrupt

    monkeypatch.setattr(jaxmpm.driver, "make_chunk", interrupted)
    out = tmp_path / "x.h5"
    assert main(["run", "disks", "--out", str(out), *QUICK]) == 130
    line = one_line(capsys)
    assert line.startswith(f"jaxmpm: interrupted; {out} has no finished chunk"), line
    with h5py.File(out, "r") as f:
        assert f.attrs["status"] == "interrupted" and f.attrs["steps_done"] == 0


@pytest.mark.parametrize(
    "value, words",
    [
        ("1", "must be 0 or an integer from 2 to the devices of this process"),
        ("2", "must be at most the number of devices of this process"),
    ],
)
def test_slabs_that_this_process_cannot_run_are_refused_before_it_starts(
    tmp_path, capsys, value, words
):
    """The MPM phase over more devices than the process has (one here), or over one slab:
    one line naming ``slabs`` and what is valid, and no file."""
    out = tmp_path / "x.h5"
    assert main(["run", "grazing-mars", "--out", str(out), "--set", f"slabs={value}"]) == 2
    line = one_line(capsys)
    assert line.startswith(f"jaxmpm: error: slabs = {value} is invalid") and words in line, line
    assert value == "1" or "xla_force_host_platform_device_count=2 before JAX starts" in line
    assert not out.exists()


def test_a_speed_that_no_approach_has_is_refused_by_run_as_by_fit(tmp_path, capsys):
    """Run refuses a speed of 0 (any positive speed has an approach: bound below Mars's
    escape speed); fit refuses a start below its ``--min-speed`` (by default the escape
    speed), and a negative ``--min-speed``, each in one line before anything compiles."""
    out = tmp_path / "x.h5"
    assert main(["run", "grazing-mars", "--out", str(out), "--set", "speed=0"]) == 2
    assert "speed = 0.0 is invalid: must be > 0" in one_line(capsys)
    fit = ["fit", "valles", "--out", str(out), "--set", "speed=3000"]
    assert main(fit) == 2
    line = one_line(capsys)
    assert "speed = 3000.0 m/s is invalid: must be above min_speed" in line, line
    assert main([*fit, "--min-speed", "-1"]) == 2
    assert "--min-speed = -1.0 is invalid" in one_line(capsys)
    assert not out.exists()


def test_the_library_logs_and_the_command_sets_the_level(capsys):
    """Library messages go through ``logging`` ("jaxmpm" loggers); the command shows
    informational ones as ``jaxmpm: ...`` lines on stderr, debug ones with ``-v``, and
    none below a warning with ``--quiet``."""
    import logging

    log = logging.getLogger("jaxmpm.driver")
    assert main(["scenarios", "disks"]) == 0
    log.info("an informational line")
    log.debug("a debug line")
    err = capsys.readouterr().err
    assert "jaxmpm: an informational line" in err and "debug" not in err
    assert main(["-v", "scenarios", "disks"]) == 0
    log.debug("a debug line")
    assert "jaxmpm: a debug line" in capsys.readouterr().err
    assert main(["run", "nope", "--out", "x.h5", "--quiet"]) == 2
    log.info("hidden")
    assert "hidden" not in capsys.readouterr().err
    logging.getLogger("jaxmpm").setLevel(logging.WARNING)


def test_case_files_round_trip_and_layer_under_set(tmp_path, capsys):
    """``scenarios NAME --toml`` prints a complete case file (units as comments) that
    ``run --config`` reads; ``--set`` overrides it; ``--from`` reruns a stored
    configuration."""
    import json
    import tomllib

    assert main(["scenarios", "disks", "--toml"]) == 0
    text = capsys.readouterr().out
    case = tomllib.loads(text)
    assert case["youngs_modulus"] == 1000.0 and "# [Pa] Young's modulus" in text
    path = tmp_path / "case.toml"
    path.write_text(text.replace("cells = 20", "cells = 8").replace("t_end = 3.5", "t_end = 0.05"))

    def stored(out, *argv):  # run disks with argv, then its stored configuration
        assert main(["run", "disks", *argv, "--out", str(out), "--quiet"]) == 0
        with h5py.File(out, "r") as f:
            return json.loads(f["config"].attrs["config_json"])

    out = tmp_path / "a.h5"
    cfg = stored(out, "--config", str(path), "--set", "frames=2")
    assert cfg["cells"] == 8 and cfg["t_end"] == 0.05 and cfg["frames"] == 2
    cfg2 = stored(tmp_path / "b.h5", "--from", str(out), "--set", "frames=3")
    assert cfg2 == {**cfg, "frames": 3}


@pytest.mark.parametrize(
    "content, words",
    [
        ('colour = "red"\n', "unknown parameter 'colour'"),
        ('cells = "abc"\n', "cells = 'abc' is invalid: must be of type int"),
        ('radius = "0.2 m"\n', "radius = '0.2 m' is invalid: must be of type float"),
        ("cells = [8]\n", "must be a number, a boolean or a string"),
        ("[disks]\ncells = 8\n", "must be a number, a boolean or a string"),
        ("cells = = 8\n", "is invalid: not TOML"),
    ],
)
def test_bad_case_files_are_one_line(tmp_path, capsys, content, words):
    path = tmp_path / "case.toml"
    path.write_text(content)
    out = tmp_path / "x.h5"
    assert main(["run", "disks", "--config", str(path), "--out", str(out)]) == 2
    assert words in one_line(capsys)
    assert not out.exists()


def test_from_refuses_another_scenario_and_resume_refuses_case_files(done, tmp_path, capsys):
    out = tmp_path / "x.h5"
    assert main(["run", "grazing-mars", "--from", str(done), "--out", str(out)]) == 2
    assert "holds a 'disks' run" in one_line(capsys)
    assert main(["run", "grazing-mars", "--resume", "--config", "c.toml", "--out", str(done)]) == 2
    assert "invalid with --resume" in one_line(capsys)
    resume = ["run", "grazing-mars", "--resume", "--out", str(done), "--set", "angle=5"]
    assert main(resume) == 2
    line = one_line(capsys)
    assert "--set angle is invalid with --resume" in line and "grid_headroom" in line


def test_load_gives_a_typed_run_whose_snapshots_run_on(done):
    """``jaxmpm.io.load``: the configuration with its units, provenance, diagnostics and
    snapshots; ``state_at(k)`` stepped by the scenario's model to the next snapshot's step
    gives that snapshot (float64; to 1e-12 relative: the same step, compiled separately)."""
    import numpy as np

    import jaxmpm.io as io
    import jaxmpm.mpm as M
    from jaxmpm import scenarios

    run = io.load(done)
    assert run.kind == "mpm" and run.scenario == "disks" and run.status == "complete"
    assert run.config["cells"] == 8 and run.units["t_end"] == "s"
    assert run.provenance["jax_version"] == jax.__version__
    assert run.frames == run.snapshots["x"].shape[0] >= 3
    assert run.diagnostics["kinetic_energy"].shape[0] > run.frames - 1
    model = scenarios.get("disks").builder(run.config).model
    state = run.state_at(1)
    steps = int(run.snapshots["step"][2] - run.snapshots["step"][1])
    step = jax.jit(lambda s: M.step(model, s))
    for _ in range(steps):
        state = step(state)
    for name in ("x", "v", "stress", "volume"):
        np.testing.assert_allclose(
            np.asarray(getattr(state.particles, name)),
            run.snapshots[name][2],
            rtol=1e-12,
            atol=1e-15,
        )
    with pytest.raises(ConfigError, match="k = 99 is invalid"):
        run.state_at(99)


def test_load_refuses_what_it_cannot_give(tmp_path):
    import jaxmpm.io as io

    with pytest.raises(ConfigError, match="not an HDF5 file"):
        bad = tmp_path / "x.h5"
        bad.write_text("text")
        io.load(bad)


TRIALS = int(os.environ.get("JAXMPM_KILL_TRIALS", 6))
WRITER = """
import sys
import numpy as np
from jaxmpm.io._base import FileWriter

w = FileWriter(sys.argv[1], "ensemble", "out", status="running")
rows, done, k = w.f.create_group("rows"), 0, 0
while True:  # appends of uneven length, then a slot rewritten, then the count of rows
    n = (1, 7, 12)[k % 3]
    w._append(rows, "a", np.arange(done, done + n, dtype=np.float64)[:, None] * [1, 2, 3], "1")
    done, k = done + n, k + 1
    w._rewrite(w.f.require_group(f"slot_{k % 2}"), "x", np.full(20000, float(k)), "1")
    w.flush()
    w.set(rows=done)
    w.flush()
"""


def test_rows_flushed_before_a_kill_stay_readable(tmp_path):
    """A writer appending rows of uneven length between rewrites of two checkpoint-like
    slots, as the grazing writer does, killed with SIGKILL at seeded random moments: every
    row the file counted as flushed reads back exactly.  (Compressed chunks filled over
    several appends, and slots deleted and made again, once left files whose flushed rows
    or root group could not be read.)"""
    import random

    import numpy as np

    checked = 0
    for trial in range(TRIALS):
        path = tmp_path / f"w{trial}.h5"
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], env=ENV)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                with h5py.File(path, "r", locking=False) as f:
                    if f.attrs.get("rows", 0) > 0:
                        break
            except (OSError, KeyError):
                pass
            time.sleep(0.02)
        time.sleep(random.Random(trial).uniform(0.0, 0.5))
        proc.kill()
        proc.wait()
        with h5py.File(path, "r") as f:
            n = int(f.attrs["rows"])
            a = f["rows/a"][:n]
        np.testing.assert_array_equal(a, np.arange(n)[:, None] * [1.0, 2.0, 3.0])
        checked += n > 0
    assert checked == TRIALS
