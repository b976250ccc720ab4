"""Smoke runs of the benchmark scripts at tiny sizes: they run and write their JSON and PNG.
(``gradients.py --quick`` takes about four minutes of compiles and is run by hand.)"""

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize("script,args", [
    ("scaling.py", ["--quick", "--sizes", "3", "--vmap-sizes", "3", "--no-compare", "--repeats", "1"]),
    ("profile.py", ["--quick", "--n", "4", "--batch", "8"]),
    ("loops.py", ["--quick", "--t-end", "1.0"]),
    ("flexcost.py", ["--quick"]),
    ("spinup.py", ["--quick", "--t-end", "0.5"]),
    ("onekernel.py", ["--quick"]),
])
def test_experiment_smoke(tmp_path, script, args):
    name = script[:-3]
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", script), *args,
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(tmp_path / f"{name}.json") as fh:
        data = json.load(fh)
    assert data
    assert (tmp_path / f"{name}.png").stat().st_size > 1000
