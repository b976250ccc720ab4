import glob
import json
import os
import resource
import shutil
import tempfile

# The tests are bound by XLA compile time, not run time: compile with LLVM's cheaper settings
# (numerics are unchanged: no fast-math either way). About 25% off a flexible-scene derivative
# test's compile. Subprocesses (experiment smoke runs, notebooks) inherit it.
os.environ["XLA_FLAGS"] = ("--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true "
                           + os.environ.get("XLA_FLAGS", "")).strip()

# One persistent compilation cache for the whole run, shared by the xdist workers and the
# subprocesses (experiment smoke runs, notebooks, the command line): a program built in two
# processes (the same scene's simulate in a test and a notebook) is compiled once. A fresh
# folder per run (made by the first process, which removes it at the end), so a run never
# depends on an earlier one and nothing is written to the user's cache folder.
_CACHE_ENV = "FLEXMB_TEST_COMPILE_CACHE"
_OWN_CACHE = _CACHE_ENV not in os.environ
if _OWN_CACHE:
    os.environ[_CACHE_ENV] = tempfile.mkdtemp(prefix="flexmb-test-xla-")
os.environ["JAX_COMPILATION_CACHE_DIR"] = os.environ[_CACHE_ENV]
os.environ["FLEXMB_COMPILE_CACHE"] = os.environ[_CACHE_ENV]   # fm.compile_cache() of the CLI and notebooks

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", os.environ[_CACHE_ENV])   # (if a plugin imported JAX first)

import flexmb  # noqa: E402

flexmb.cpu_defaults()  # the XLA:CPU settings, before the first computation (as users are told to)

# XLA's compiler recurses deeply on the larger differentiated scans; give the main thread's
# stack room to grow (a segfault inside backend_compile was seen with the 8 MiB default).
_soft, _hard = resource.getrlimit(resource.RLIMIT_STACK)
_want = 1 << 30 if _hard == resource.RLIM_INFINITY else min(_hard, 1 << 30)
if _soft != resource.RLIM_INFINITY and _soft < _want:
    resource.setrlimit(resource.RLIMIT_STACK, (_want, _hard))


import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _fresh_compile_cache():
    """Drop compiled executables after each test module, so one long pytest process does not
    accumulate every module's XLA programs."""
    yield
    jax.clear_caches()


# ---------------------------------------------------------------------------------------------
# scheduling over the xdist workers
# ---------------------------------------------------------------------------------------------
#: files whose tests each start their own process (no module fixtures to share): spread test by
#: test over the workers; every other file runs whole on one worker (its fixtures built once)
SPREAD = {"test_experiments.py", "test_notebooks.py", "test_notebooks_applications.py"}
#: the longest files (worker-seconds on a 2-core machine), started first so that no long file is
#: left running alone at the end; only the order depends on it
LONG_FIRST = ("test_identify.py", "test_bad_input.py", "test_flexible.py", "test_dynamics.py", "test_loops.py",
              "test_experiments.py", "test_notebooks_applications.py", "test_simulate.py", "test_cli.py",
              "test_perf_one_kernel.py", "test_notebooks.py", "test_flexible_dense.py", "test_control.py",
              "test_linear.py", "test_layout.py", "test_solvers.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))   # stable: a file's order stays
    for item in items:
        if item.path.name not in SPREAD:
            item.add_marker(pytest.mark.xdist_group(item.path.name))


# ---------------------------------------------------------------------------------------------
# the run's compile cache: hits per process, a summary line, the folder removed at the end
# ---------------------------------------------------------------------------------------------
_HITS = {"hits": 0, "misses": 0}


def _cache_event(event, **kwargs):
    if event == "/jax/compilation_cache/cache_hits":
        _HITS["hits"] += 1
    elif event == "/jax/compilation_cache/cache_misses":
        _HITS["misses"] += 1


jax.monitoring.register_event_listener(_cache_event)


def pytest_unconfigure(config):
    folder = os.environ.get(_CACHE_ENV)
    if not folder or not os.path.isdir(folder):
        return
    with open(os.path.join(folder, f"hits-{os.getpid()}.json"), "w") as fh:
        json.dump(_HITS, fh)
    if _OWN_CACHE:
        shutil.rmtree(folder, ignore_errors=True)


def pytest_terminal_summary(terminalreporter):
    folder = os.environ.get(_CACHE_ENV)
    if not _OWN_CACHE or not folder or not os.path.isdir(folder):
        return
    counts = [json.load(open(f)) for f in glob.glob(os.path.join(folder, "hits-*.json"))] + [_HITS]
    programs = len([f for f in os.listdir(folder) if not f.startswith("hits-")])
    terminalreporter.write_line(
        f"compile cache of this run: {sum(c['hits'] for c in counts)} hits, "
        f"{sum(c['misses'] for c in counts)} misses in the test processes, {programs} entries")
