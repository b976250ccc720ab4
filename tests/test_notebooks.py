"""Every notebook runs, in its own kernel (nbclient), at its small size; notebooks are kept
without outputs and use public names only. The applications' notebooks (the long ones) run
in tests/test_notebooks_applications.py, so that the two files go to different workers."""

import glob
import json
import os
import re

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOTEBOOKS = sorted(glob.glob(os.path.join(ROOT, "notebooks", "*.ipynb")))
#: run by tests/test_notebooks_applications.py
APPLICATIONS = ("fit_modes.ipynb", "monte_carlo.ipynb")


def run_notebook(path, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    # the notebooks turn on the persistent compile cache: in the tests it is the run's own folder
    # (FLEXMB_COMPILE_CACHE, set by conftest); they run at their small size (shorter records,
    # fewer samples)
    monkeypatch.setenv("FLEXMB_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError, with the cell and its traceback, if a cell fails


@pytest.mark.parametrize("path", [p for p in NOTEBOOKS if os.path.basename(p) not in APPLICATIONS],
                         ids=os.path.basename)
def test_notebook_runs(path, tmp_path, monkeypatch):
    run_notebook(path, tmp_path, monkeypatch)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=os.path.basename)
def test_notebook_is_clean(path):
    """Outputs cleared in the repository, and no private names (``model.topo``, ``fm._x``)."""
    with open(path) as fh:
        nb = json.load(fh)
    for k, cell in enumerate(nb["cells"]):
        if cell["cell_type"] != "code":
            continue
        assert not cell.get("outputs") and cell.get("execution_count") is None, f"cell {k} has outputs"
        src = "".join(cell["source"])
        private = re.findall(r"\.(topo|_[a-z]\w*)\b", src)
        assert not private, f"cell {k} uses private names {private}"
