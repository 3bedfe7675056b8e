"""``jaxmpm converge``: three resolutions of a grazing run, their run files, the study
file's metrics and summary, info, plot, resume, and its refusals."""

import h5py
import numpy as np
import pytest
from helpers import SMALL_SETS, one_line

from jaxmpm.cli import main
from jaxmpm.convergence import study
from jaxmpm.io import load

#: the reduced configuration, shorter still (compiling is most of each run)
SETS = [
    *(s for s in SMALL_SETS if not s.startswith(("mpm_duration", "t_end", "length", "width"))),
    "length=300e3",
    "width=150e3",
    "mpm_duration=8",
    "t_end=600",
]
ARGS = [a for s in SETS for a in ("--set", s)] + ["--quiet"]


@pytest.mark.parametrize(
    "argv, words",
    [
        (["disks", "--spacings", "1", "2", "3"], "SCENARIO = 'disks' is invalid for converge"),
        (["grazing-mars", "--spacings", "3e4", "2e4"], "--spacings = 30000 20000 is invalid"),
        (["grazing-mars", "--courants", "0.3", "0.3", "0.2"], "three distinct values > 0"),
        (["grazing-mars", "--courants", "0.3", "0.2", "-1"], "three distinct values > 0"),
        (["grazing-mars"], "give one"),
        (["grazing-mars", "--spacings", "3", "2", "1", "--courants", "1", "2", "3"], "give one"),
        (
            ["grazing-mars", "--spacings", "4e4", "3e4", "2e4", "--set", "spacing=1e4"],
            "--set spacing=1e4 is invalid with --spacings",
        ),
        (["grazing-mars", "--courants", "0.3", "0.6", "2"], "courant = 2.0 is invalid"),
    ],
)
def test_a_study_that_cannot_run_is_refused_in_one_line(tmp_path, capsys, argv, words):
    out = tmp_path / "s.h5"
    assert main(["converge", *argv, "--out", str(out)]) == 2
    line = one_line(capsys)
    assert words in line, line
    assert not any(tmp_path.iterdir())


@pytest.mark.validation
@pytest.mark.slow
def test_a_study_writes_its_runs_metrics_and_summary_and_resumes(tmp_path, capsys):
    """Three Courant numbers: each run file complete; the study file's metrics are the run
    files' own outcome and its summary :func:`jaxmpm.convergence.study` of them; info
    prints the table and plot writes the figure.  With the study file and the finest run
    gone, ``--resume`` reuses the two complete runs and gives the same metrics (the runs
    are deterministic)."""
    out = tmp_path / "dt.h5"
    argv = ["converge", "grazing-mars", "--courants", "0.2", "0.3", "0.45", "--out", str(out)]
    assert main([*argv, *ARGS]) == 0
    text = capsys.readouterr().out
    for name in ("trench_length", "max_depth", "volume", "melted_ice", "escaped_mass"):
        assert name in text
    runs = [tmp_path / f"dt.courant-{c}.h5" for c in ("0.45", "0.3", "0.2")]
    assert all(load(p).status == "complete" for p in runs)
    assert (tmp_path / "dt.png").stat().st_size > 10_000
    with h5py.File(out) as f:
        assert f.attrs["status"] == "complete" and int(f.attrs["resolutions_done"]) == 3
        np.testing.assert_array_equal(f["values"][:], [0.45, 0.3, 0.2])
        volume = f["metrics/volume"][:]
        first = {k: f["metrics"][k][:] for k in f["metrics"]}
        summary = dict(f["summary/max_depth"].attrs)
        depth = f["metrics/max_depth"][:]
    np.testing.assert_array_equal(
        volume, [float(load(p).outcome["trench"]["volume"]) for p in runs]
    )
    c = study(depth, [0.45, 0.3, 0.2])
    assert summary["behaviour"] == c.behaviour
    np.testing.assert_equal(summary["order"], c.order)
    assert main(["info", str(out)]) == 0
    assert "run files:" in capsys.readouterr().out
    assert main(["plot", str(out), "--out", str(tmp_path / "fig")]) == 0
    assert (tmp_path / "fig" / "convergence.png").exists()

    out.unlink()
    runs[-1].unlink()
    assert main([*argv, *ARGS, "--resume"]) == 0
    err = capsys.readouterr().err
    assert err.count("is complete, reused") == 2 and "running" in err
    with h5py.File(out) as f:
        for k, v in first.items():
            np.testing.assert_array_equal(f["metrics"][k][:], v, err_msg=k)
