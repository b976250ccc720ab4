"""What the experiment scripts share: the command line (``--quick``, ``--out``), float64,
machine info, JSON and figure output, and timing of warm jitted calls.

Each script puts its own folder on ``sys.path`` and imports this module, then imports
``flexmb`` and calls ``fm.cpu_defaults()`` before its first JAX computation. Only flexmb's
public API is used here (``flexmb.__version__``, ``flexmb.perf.cpu_settings``).

Nothing written to a JSON file names the machine it ran on: no host name, and no absolute path
(``write_json`` makes paths relative to the repository root, and strips the machine's
prefixes from any other string that holds one, e.g. an error message).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"


# ---------------------------------------------------------------------------------------------
# setup and command line
# ---------------------------------------------------------------------------------------------
#: XLA options of a ``--quick`` run (a smoke run: its timings mean nothing, its compiles dominate
#: its wall time): the unoptimised LLVM back end, as ``flexmb.identify.FAST_COMPILE``; several
#: times faster compiles of the same programs, slower code
QUICK_XLA_FLAGS = ("--xla_backend_optimization_level=0", "--xla_llvm_disable_expensive_passes=true")


def quick_compile() -> None:
    """Add :data:`QUICK_XLA_FLAGS` to ``XLA_FLAGS`` (each unless its option is there already);
    before JAX creates its CPU backend. Done on import of this module when the command line holds
    ``--quick`` (the full runs are untouched; a script's worker processes inherit it)."""
    flags = os.environ.get("XLA_FLAGS", "")
    missing = [f for f in QUICK_XLA_FLAGS if f.split("=")[0] not in flags]
    if missing:
        os.environ["XLA_FLAGS"] = " ".join([flags] + missing).strip()


if "--quick" in sys.argv[1:]:
    quick_compile()


def float64() -> None:
    """Turn on float64 (every experiment runs in it); before the first JAX computation."""
    jax.config.update("jax_enable_x64", True)


def parser(doc: str, description: str | None = None, quick_help: str = "small sizes (smoke run)",
           raw: bool = True) -> argparse.ArgumentParser:
    """An argument parser with the options every script has: ``--quick`` and ``--out DIR``
    (default ``experiments/results``; a :class:`~pathlib.Path`). ``raw``: the script's whole
    docstring as the description, laid out as written; otherwise ``description`` (default: the
    docstring's first line) with the defaults in the help."""
    if raw:
        p = argparse.ArgumentParser(description=description or doc,
                                    formatter_class=argparse.RawDescriptionHelpFormatter)
    else:
        p = argparse.ArgumentParser(description=description or doc.split("\n")[0],
                                    formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--quick", action="store_true", help=quick_help)
    p.add_argument("--out", type=Path, default=RESULTS, help="output directory")
    return p


# ---------------------------------------------------------------------------------------------
# machine info
# ---------------------------------------------------------------------------------------------
def cpu_model() -> str:
    """The CPU's model name (:func:`flexmb.perf.cpu_model`)."""
    from flexmb.perf import cpu_model as model

    return model()


#: the CPU features XLA:CPU's code generation depends on (vector width, fused multiply-add)
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512bw", "avx512vl",
              "avx512_bf16", "avx512_vnni", "amx_tile")


def cpu_details() -> dict:
    """The CPU's SIMD features (of :data:`SIMD_FLAGS`), cache sizes and clock, from
    ``/proc/cpuinfo`` and ``lscpu`` where available (empty where not)."""
    out = {}
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                key = key.strip().lower()
                if key == "flags" and "simd_flags" not in out:
                    flags = set(value.split())
                    out["simd_flags"] = [f for f in SIMD_FLAGS if f in flags]
                elif key in ("cpu mhz", "cache size") and key.replace(" ", "_") not in out:
                    out[key.replace(" ", "_")] = value.strip()
    except OSError:
        pass
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in text.splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("L1d cache", "L2 cache", "L3 cache", "Vendor ID", "Hypervisor vendor"):
                out[key.strip().lower().replace(" ", "_")] = value.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def _version(module: str) -> str | None:
    try:
        from importlib.metadata import version

        return version(module)
    except Exception:  # noqa: BLE001 - not installed, or no metadata
        mod = sys.modules.get(module)
        return getattr(mod, "__version__", None)


def _record(obj):
    """A JSON-able form of a settings record (dataclass, named tuple, mapping or object)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = dataclasses.asdict(obj)
    elif hasattr(obj, "_asdict"):
        obj = obj._asdict()
    elif not isinstance(obj, (dict, list, tuple, str, int, float, bool, type(None))):
        obj = vars(obj) if hasattr(obj, "__dict__") else str(obj)
    return json.loads(json.dumps(obj, default=str))


def git_info() -> dict:
    """The commit checked out and whether ``flexmb/`` has uncommitted changes."""
    try:
        run = lambda *a: subprocess.run(["git", *a], cwd=ROOT, capture_output=True,  # noqa: E731
                                        text=True, timeout=30).stdout.strip()
        return {"git_commit": run("rev-parse", "HEAD"),
                "flexmb_dirty": bool(run("status", "--porcelain", "flexmb"))}
    except (OSError, subprocess.SubprocessError):
        return {}


def machine_info(**extra) -> dict:
    """What the timings depend on: CPU model, SIMD features, caches and count, the CPUs this
    process may use, Python,
    JAX / jaxlib / NumPy (and ``extra``) versions, backend, float64, XLA flags and flexmb's
    CPU settings in effect, the git commit, and the load average (other jobs on the machine
    skew timings). ``cpus`` and ``load`` are the names the smaller scripts always used for
    ``cpu_count`` and ``loadavg_start``."""
    import flexmb as fm

    load = list(os.getloadavg())
    info = {"platform": platform.platform(), "processor": platform.processor(),
            "machine": platform.machine(), "cpu_model": cpu_model(), "cpu": cpu_details(),
            "python": sys.version.split()[0], "cpu_count": os.cpu_count(), "cpus": os.cpu_count(),
            "jax": jax.__version__, "jaxlib": _version("jaxlib"), "numpy": np.__version__,
            **{k: v for k, v in extra.items()},
            "jax_backend": jax.default_backend(), "jax_devices": [str(d) for d in jax.devices()],
            "float64": bool(jax.config.values.get("jax_enable_x64")),
            "async_dispatch": bool(jax.config.values.get("jax_cpu_enable_async_dispatch")),
            "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
            "flexmb": getattr(fm, "__version__", None),
            "loadavg_start": load, "load": load}
    if hasattr(os, "sched_getaffinity"):
        info["cpu_affinity"] = len(os.sched_getaffinity(0))
    try:
        import flexmb.perf

        info["flexmb_cpu_settings"] = _record(flexmb.perf.cpu_settings())
    except Exception as e:  # noqa: BLE001 - record why, never fail a run for it
        info["flexmb_cpu_settings"] = {"error": f"{type(e).__name__}: {e}"[:300]}
    info.update(git_info())
    return info


# ---------------------------------------------------------------------------------------------
# JSON output, without the machine's absolute paths
# ---------------------------------------------------------------------------------------------
def _prefixes() -> list[tuple[str, str]]:
    """(absolute prefix, replacement), longest first: the repository, the Python installation
    (``site-packages`` and the standard library), the home folder and the temporary folder."""
    import sysconfig
    import tempfile

    pre = [(str(ROOT) + os.sep, ""), (str(ROOT), ".")]
    for key in ("purelib", "platlib", "stdlib", "platstdlib"):
        p = sysconfig.get_paths().get(key)
        if p:
            pre.append((p + os.sep, f"<{key}>/"))
    for p, name in ((sys.prefix, "<python>"), (tempfile.gettempdir(), "<tmp>"),
                    (os.path.expanduser("~"), "~")):
        if p and p != os.sep:
            pre.append((p, name))
    return sorted(pre, key=lambda pr: -len(pr[0]))


_ABS = re.compile(r"(?<![\w.~<>-])/(?:[\w.+-]+/)+[\w.+-]*")


def relative(path) -> str:
    """``path`` relative to the repository root (``experiments/results``), or, outside the
    repository, just its last component: never an absolute path."""
    p = Path(path).resolve()
    try:
        return p.relative_to(ROOT).as_posix() or "."
    except ValueError:
        return p.name


def scrub(obj, prefixes=None):
    """``obj`` with every :class:`~pathlib.Path` made :func:`relative` and the machine's
    absolute prefixes stripped from every string (any other absolute path keeps its last
    component)."""
    prefixes = _prefixes() if prefixes is None else prefixes
    if isinstance(obj, Path):
        return relative(obj)
    if isinstance(obj, str):
        if "/" not in obj:
            return obj
        for p, r in prefixes:  # only where a path starts, not inside a longer one
            end = "" if p.endswith(os.sep) else r"(?![\w.+-])"
            obj = re.sub(r"(?<![\w.~/-])" + re.escape(p) + end, lambda m, r=r: r, obj)
        return _ABS.sub(lambda m: "<abs>/" + m.group(0).rstrip("/").rsplit("/", 1)[-1], obj)
    if isinstance(obj, dict):
        return {k: scrub(v, prefixes) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [scrub(v, prefixes) for v in obj]
    return obj


def config(args) -> dict:
    """The parsed options as JSON values (paths relative to the repository root)."""
    return scrub(dict(vars(args)))


def write_json(path, doc, indent: int = 1) -> Path:
    """Write ``doc`` to ``path`` (its folder made if missing) with :func:`scrub` applied."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(scrub(doc), indent=indent))
    return path


# ---------------------------------------------------------------------------------------------
# timing of warm jitted calls
# ---------------------------------------------------------------------------------------------
def blocking(f, *args):
    """A zero-argument callable: ``f(*args)``, waiting for its result."""
    return lambda: jax.block_until_ready(f(*args))


def time_calls(fn, repeats: int, min_time: float = 0.0, budget: float | None = None,
               number: int | None = None) -> dict:
    """Time a zero-argument callable that waits for its result (:func:`blocking`): one first
    call (warm-up, or the compile of a fresh jit) and one warm call, then ``repeats`` rounds of ``number``
    back-to-back calls (default: as many as make a round last about ``min_time`` s), fewer
    rounds where they would exceed ``budget`` s (at least one). Best and median seconds per
    call over the rounds, and the first call's time."""
    t0 = time.perf_counter()
    fn()
    first = max(time.perf_counter() - t0, 1e-9)
    t0 = time.perf_counter()
    fn()  # a warm call sizes the rounds (the first may hold a compile)
    warm = max(time.perf_counter() - t0, 1e-9)
    number = number or max(1, int(math.ceil(min_time / warm)))
    rounds = repeats if budget is None else max(1, min(repeats, int(budget // (number * warm))))
    per_call = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        per_call.append((time.perf_counter() - t0) / number)
    return {"best_s": float(min(per_call)), "median_s": float(np.median(per_call)),
            "first_call_s": float(first), "number": number, "repeats": rounds}


def interleaved(calls, rounds: int, number: int) -> list[float]:
    """For each zero-argument callable (waiting for its result, :func:`blocking`), the least
    per-call time of ``number`` back-to-back calls over ``rounds`` rounds that visit every
    callable in turn (load drift hits all of them alike; the least is a call's own cost)."""
    best = [float("inf")] * len(calls)
    for _ in range(rounds):
        for i, c in enumerate(calls):
            t0 = time.perf_counter()
            for _ in range(number):
                c()
            best[i] = min(best[i], (time.perf_counter() - t0) / number)
    return best


def compile_timed(f, *args) -> tuple:
    """Trace, lower and compile ``f`` (jitted here unless it is a ``jax.jit`` already) for
    ``args``; the compiled executable and the seconds of each stage (``compile_s``: all)."""
    jf = f if hasattr(f, "lower") else jax.jit(f)
    t0 = time.perf_counter()
    if hasattr(jf, "trace"):
        traced = jf.trace(*args)
        t1 = time.perf_counter()
        lowered = traced.lower()
    else:  # older JAX: lowering includes tracing
        lowered = jf.lower(*args)
        t1 = time.perf_counter()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    return compiled, {"trace_s": t1 - t0, "lower_s": t2 - t1, "xla_compile_s": t3 - t2,
                      "compile_s": t3 - t0}


def loglog_fit(xs, ys) -> tuple[float, float] | None:
    """Least squares ``log y = log c + p log x`` over the positive pairs: ``(p, c)``, or None
    with fewer than two."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    ok = (xs > 0) & (ys > 0)
    if ok.sum() < 2:
        return None
    p, logc = np.polyfit(np.log(xs[ok]), np.log(ys[ok]), 1)
    return float(p), float(np.exp(logc))


# ---------------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------------
def figure(nrows: int, ncols: int, figsize):
    """A figure and its axes, drawn off screen (matplotlib's Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(nrows, ncols, figsize=figsize)


def save_figure(fig, path, dpi: int = 110, rect=None, legend_fontsize=None) -> Path:
    """Lay out, write (folder made if missing) and close ``fig``; with ``legend_fontsize``,
    first put a legend of that size on every axes that has labelled artists."""
    import matplotlib.pyplot as plt

    if legend_fontsize is not None:
        for a in fig.axes:
            if a.get_legend_handles_labels()[0]:
                a.legend(fontsize=legend_fontsize)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout(**({} if rect is None else {"rect": rect}))
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def finish(doc: dict, t0: float, save, draw, summary, paths) -> None:
    """End of a run: record its wall time (since ``t0``) and the load average now in ``doc``,
    ``save()`` it, ``draw()`` the figure, print ``summary(doc)``, the load average at start and
    end, and the files written (``paths``)."""
    doc["wall_s"] = time.perf_counter() - t0
    m = doc["machine"]
    m["loadavg_end"] = list(os.getloadavg())
    save()
    draw()
    print(summary(doc))
    print(f"load average start/end: {m['loadavg_start'][0]:.1f} / {m['loadavg_end'][0]:.1f} "
          f"on {m['cpu_count']} CPUs")
    print(f"\nwrote {' and '.join(relative(p) for p in paths)} ({doc['wall_s']:.0f} s)")
