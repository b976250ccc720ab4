"""The applications' notebooks (mode fitting, Monte Carlo) run at their small size, each in its
own kernel: a file of their own, so that xdist runs them beside the other notebooks."""

import os

import pytest

from test_notebooks import APPLICATIONS, NOTEBOOKS, run_notebook


@pytest.mark.parametrize("path", [p for p in NOTEBOOKS if os.path.basename(p) in APPLICATIONS],
                         ids=os.path.basename)
def test_application_notebook_runs(path, tmp_path, monkeypatch):
    run_notebook(path, tmp_path, monkeypatch)


def test_application_notebooks_exist():
    assert sorted(os.path.basename(p) for p in NOTEBOOKS if os.path.basename(p) in APPLICATIONS) == sorted(APPLICATIONS)
