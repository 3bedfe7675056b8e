"""The notebooks run top to bottom at small resolution (JAXMPM_NOTEBOOK_SMALL=1), and are
stored with their outputs stripped and in sync with notebooks/build.py."""

import os
import subprocess
import sys

import nbformat
import pytest
from nbclient import NotebookClient

HERE = os.path.join(os.path.dirname(__file__), "..", "notebooks")
NOTEBOOKS = ["01_explore.ipynb", "02_ensemble.ipynb", "03_fit.ipynb"]


@pytest.mark.validation
@pytest.mark.slow
@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs_top_to_bottom(name, tmp_path, monkeypatch):
    nb = nbformat.read(os.path.join(HERE, name), as_version=4)
    assert all(
        c.get("outputs", []) == [] and c.get("execution_count") is None
        for c in nb.cells
        if c.cell_type == "code"
    ), "outputs must be stripped"
    monkeypatch.setenv("JAXMPM_NOTEBOOK_SMALL", "1")
    # the kernel's own inline backend (not Agg): every figure becomes a PNG output, checked
    monkeypatch.delenv("MPLBACKEND", raising=False)
    client = NotebookClient(
        nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    errors = [
        o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"
    ]
    assert not errors
    for c in nb.cells:  # every cell that shows a figure has one among its outputs
        if c.cell_type == "code" and ("plt.show()" in c.source or "display(Image" in c.source):
            images = [o for o in c.outputs if "image/png" in o.get("data", {})]
            assert images, f"no figure from the cell starting {c.source[:60]!r}"
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    if name == "01_explore.ipynb":  # the debris panel shows debris
        drawn = int(text.split("debris drawn:")[1].split()[0])
        assert drawn > 0, text


def test_notebooks_match_their_source(tmp_path):
    """build.py writes exactly the committed notebooks."""
    subprocess.run([sys.executable, os.path.join(HERE, "build.py"), str(tmp_path)], check=True)
    for n in NOTEBOOKS:
        assert open(os.path.join(HERE, n)).read() == open(tmp_path / n).read(), (
            f"{n} is out of date: run python notebooks/build.py"
        )
