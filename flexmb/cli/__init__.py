"""The command line, ``flexmb`` (also ``python -m flexmb``):

* ``flexmb run [SCENE|FILE.toml]`` — integrate a named scene (default ``mrms``, the seed
  paper's space-station manipulator) or a scene file, with a progress bar, and write
  ``trajectory.npz``, ``summary.json``, ``scene.toml``, ``plots.png`` and ``animation.gif``
  to an output folder (:mod:`flexmb.cli._run`); exit status 1 if the solve failed (its
  partial results are written, with the reason in the summary);
* ``flexmb scenes`` — list the named scenes;
* ``flexmb check FILE.toml`` — validate a scene file and print every problem, naming the entry
  and field (exit status 1 if there are any);
* ``flexmb bench`` — the quick benchmarks (:mod:`flexmb.cli._bench`).

Every command sets float64, :func:`flexmb.cpu_defaults` and the persistent compile cache
(:func:`flexmb.compile_cache`; ``FLEXMB_COMPILE_CACHE=off`` turns it off) before JAX computes.
"""

from __future__ import annotations

import argparse
import sys

import jax

from .. import compile_cache, cpu_defaults
from ..io import check_scene_file
from ..scene import SceneError
from ._bench import bench, quick_experiments
from ._cases import CASES, DEFAULT, Case
from ._run import run

__all__ = ["main", "run", "bench", "CASES", "Case"]


def _parser():
    p = argparse.ArgumentParser(prog="flexmb", description="flexmb: differentiable order-N dynamics of flexible "
                                "multibody systems (JAX). Commands: run, scenes, check, bench.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    r = sub.add_parser("run", help="integrate a scene and write results, plots and an animation",
                       description="Integrate a named scene or a scene file (.toml) and write trajectory.npz, "
                                   "summary.json, scene.toml, plots.png and animation.gif to the output folder.")
    r.add_argument("target", nargs="?", default=DEFAULT, metavar="SCENE|FILE",
                   help=f"a named scene ({', '.join(CASES)}; default {DEFAULT}) or a scene file (.toml)")
    r.add_argument("--t1", type=float, help="horizon in s (default: the manoeuvre's)")
    r.add_argument("--n-save", type=int, help="number of saved times (default: the manoeuvre's)")
    r.add_argument("--solver", help="a Diffrax solver name (Tsit5, Dopri8, Kvaerno5...) or auto")
    r.add_argument("--rtol", type=float, help="relative tolerance")
    r.add_argument("--atol", type=float, help="absolute tolerance")
    r.add_argument("--out", help="output folder (default flexmb-out/<scene>)")
    r.add_argument("--frames", type=int, default=80, help="animation frames (default 80)")
    r.add_argument("--no-plots", action="store_true", help="do not write plots.png")
    r.add_argument("--no-animation", action="store_true", help="do not write animation.gif")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    sub.add_parser("scenes", help="list the named scenes", description="List the named scenes of 'flexmb run'.")
    c = sub.add_parser("check", help="validate a scene file",
                       description="Validate a scene file: parse, check every entry, compile the scene and bind "
                                   "the manoeuvre's controllers; print each problem with its entry and field.")
    c.add_argument("file", help="a scene file (.toml)")
    b = sub.add_parser("bench", help="the quick benchmarks",
                       description="Time the public calls on an n-link chain (beside a jitted closure, the dense "
                                   "reference and Pinocchio's ABA when installed) and write bench.json.")
    b.add_argument("--links", type=int, default=32, help="chain length (default 32)")
    b.add_argument("--rounds", type=int, default=5, help="timing rounds (default 5)")
    b.add_argument("--out", default="flexmb-out", help="folder for bench.json (default flexmb-out)")
    b.add_argument("--experiments", action="store_true",
                   help="also run every experiments/*.py --quick of a source checkout (results under OUT/experiments)")
    return p


def main(argv=None) -> int:
    """Entry point of the ``flexmb`` console script; returns the exit status."""
    p = _parser()
    a = p.parse_args(argv)
    if a.command is None:
        p.print_help()
        return 0
    if a.command == "scenes":
        for name, case in CASES.items():
            print(f"{name:10s} {case.description}" + ("  (default)" if name == DEFAULT else ""))
        return 0
    jax.config.update("jax_enable_x64", True)
    if a.command == "check":
        problems = check_scene_file(a.file)
        for line in problems:
            print(f"{a.file}: {line}")
        if not problems:
            print(f"{a.file}: ok")
        return 1 if problems else 0
    cpu_defaults()
    compile_cache()
    try:
        if a.command == "run":
            summary = run(a.target, t1=a.t1, n_save=a.n_save, solver=a.solver, rtol=a.rtol, atol=a.atol,
                          out=a.out, plots=not a.no_plots, animation=not a.no_animation, frames=a.frames,
                          progress=not a.no_progress)
            return 0 if summary["status"] == "ok" else 1  # a failed solve: its results are written
        elif a.command == "bench":
            bench(a.links, out=a.out, rounds=a.rounds)
            if a.experiments:
                return quick_experiments(a.out)
    except SceneError as e:
        msg = str(e)
        print(msg if msg.startswith("flexmb") else f"flexmb {a.command}: {msg}", file=sys.stderr)
        return 2
    return 0
