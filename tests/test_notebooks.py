"""Execute every code cell of the notebooks in order (a notebook that does not run fails)."""

import glob
import json
import os

import matplotlib
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(ROOT, "notebooks", "*.ipynb"))))
def test_notebook_runs(path, monkeypatch):
    matplotlib.use("Agg")
    # the notebooks turn on the persistent compile cache: not in the test process (it would
    # change JAX's settings for the tests after this one and write to the user's cache folder)
    monkeypatch.setenv("FLEXMB_COMPILE_CACHE", "off")
    # and run at their small size (shorter records, fewer candidates)
    monkeypatch.setenv("FLEXMB_NOTEBOOK_SMALL", "1")
    with open(path) as fh:
        nb = json.load(fh)
    scope = {"__name__": "__notebook__"}
    for cell in nb["cells"]:
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), path, "exec"), scope)  # noqa: S102
