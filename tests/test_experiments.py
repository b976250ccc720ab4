"""Smoke runs of the benchmark scripts at tiny sizes: they run and write their JSON and PNG, and
the JSON names no absolute path of the machine. The scripts use flexmb's public API only, and
the committed results hold no absolute paths.

``gradients.py`` is not run here: its smallest configuration (``--quick --steps 10 --links 2
--repeats 1``) still compiles five executables, two of them reverse-mode programs through a
whole simulation: minutes on a 2-core machine; it is run by hand.
"""

import glob
import json
import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXPERIMENTS = os.path.join(ROOT, "experiments")
SCRIPTS = sorted(glob.glob(os.path.join(EXPERIMENTS, "*.py")))


@pytest.mark.parametrize("script,args", [
    ("scaling.py", ["--quick", "--sizes", "3", "--vmap-sizes", "3", "--no-compare", "--repeats", "1"]),
    ("profile.py", ["--quick", "--n", "4", "--batch", "8"]),
    ("loops.py", ["--quick", "--t-end", "1.0"]),
    ("flexcost.py", ["--quick"]),
    ("spinup.py", ["--quick", "--t-end", "0.5"]),
    ("onekernel.py", ["--quick"]),
    ("cpu_defaults.py", ["--quick"]),
    ("runtime_checks.py", ["--quick"]),
    ("compile_time.py", ["--quick"]),
    ("mode_cost.py", ["--quick", "--modes", "1", "2", "--rounds", "1"]),
    ("identify.py", ["--quick", "--p"]),
    ("work_precision.py", ["--quick"]),
    ("stability.py", ["--quick"]),
    ("model_size.py", ["--quick"]),
    ("montecarlo.py", ["--quick"]),
    ("campbell.py", ["--quick"]),
    ("pictures.py", ["--quick"]),
])
def test_experiment_smoke(tmp_path, script, args):
    name = script[:-3]
    proc = subprocess.run([sys.executable, os.path.join(EXPERIMENTS, script), *args,
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = (tmp_path / f"{name}.json").read_text()
    data = json.loads(text)
    assert data
    assert data["machine"]["cpu_count"] >= 1
    for path in (str(tmp_path), ROOT, os.path.expanduser("~")):
        assert len(path) < 2 or path not in text, path
    assert (tmp_path / f"{name}.png").stat().st_size > 1000


@pytest.mark.parametrize("path", SCRIPTS, ids=os.path.basename)
def test_experiments_use_public_api(path):
    """No private flexmb module or attribute (a renamed internal must not break a script)."""
    with open(path) as fh:
        src = fh.read()
    private = re.findall(r"\b(?:flexmb|fm|core|perf)\._(?!_)\w+|from flexmb(?:\.\w+)* import _\w+|"
                         r"\.topo\b", src)
    assert not private, private


def test_committed_results_hold_no_absolute_paths():
    files = glob.glob(os.path.join(EXPERIMENTS, "results", "*.json"))
    assert files
    for f in files:
        with open(f) as fh:
            text = fh.read()
        found = re.findall(r"\"(?:/(?:work|home|root|tmp|usr|opt|Users)\b[^\"]*)\"", text)
        assert not found, (os.path.basename(f), found[:3])
        assert ROOT not in text
