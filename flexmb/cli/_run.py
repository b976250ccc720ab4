"""``flexmb run``: integrate a named scene or a scene file and leave its results in a folder.

The folder (``--out``, default ``flexmb-out/<scene>``) gets:

* ``trajectory.npz`` — every array of the :class:`flexmb.Trajectory` (``ts, q, u, ...``) and
  the coordinate names (``q_names``, ``u_names``: ``joint.coordinate`` per entry);
* ``summary.json`` — the run (scene, manoeuvre, solver, steps, compile and run seconds, CPU)
  and the report of :mod:`flexmb.cli._report` (peak efforts and reactions, deflections and
  settling, energy audit, the scene's own outputs);
* ``scene.toml`` — the scene and manoeuvre as a scene file (when they can be written: a
  Python function as a prescribed motion cannot);
* ``plots.png`` and ``animation.gif`` (:mod:`flexmb.plot`; ``--no-plots``, ``--no-animation``).
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import importlib.util
import json
import os
import time
from pathlib import Path

import jax
import numpy as np

from .. import compile_scene, plot
from ..control import Manoeuvre
from ..io import load_scene, save_scene
from ..perf import cpu_model
from ..scene import SceneError
from . import _report
from ._cases import CASES, Case


#: the files a run writes (an earlier run's are removed first)
OUTPUTS = ("trajectory.npz", "summary.json", "scene.toml", "plots.png", "animation.gif")


def _atomic(path, write, binary=False):
    """Write ``path`` whole or not at all: into a temporary file beside it, then renamed."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb" if binary else "w") as fh:
        write(fh)
    os.replace(tmp, path)


def flexmb_version() -> str:
    try:
        return importlib.metadata.version("flexmb")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def resolve(target: str):
    """``(name, Case)`` of a scene name or a scene file path."""
    if target in CASES:
        return target, CASES[target]
    path = Path(target)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise SceneError(f"flexmb run: no scene file '{target}'")
        f = load_scene(path)
        man = f.manoeuvre if f.manoeuvre is not None else Manoeuvre()
        return path.stem, Case(f"scene file {path}", lambda: f.scene, lambda: man)
    raise SceneError(f"flexmb run: '{target}' is neither a scene ({', '.join(CASES)}) nor a scene file (.toml)")


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def run(target="mrms", *, t1=None, n_save=None, solver=None, rtol=None, atol=None, out=None,
        plots=True, animation=True, frames=80, progress=True, echo=print) -> dict:
    """Integrate ``target`` (a name of :data:`CASES` or a scene file) and write the results
    folder; returns the summary (also ``summary.json``). Options override the manoeuvre's."""
    name, case = resolve(target)
    man = case.manoeuvre()
    changes = {k: v for k, v in dict(t1=t1, n_save=n_save, solver=solver, rtol=rtol, atol=atol).items()
               if v is not None}
    man = dataclasses.replace(man, **changes)
    scene = case.scene()
    out = Path(out) if out is not None else Path("flexmb-out") / name
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    model = compile_scene(scene)
    n_modes = sum(1 for j, c in model.q_names() if j not in model.joint_names)
    echo(f"flexmb {flexmb_version()}: '{name}': {case.description}")
    echo(f"  {len(model.body_names)} bodies, {model.nq} coordinates ({n_modes} modal), {model.nv} rates; "
         f"manoeuvre: {man.description or 'free motion'}; t1 = {man.t1:g} s")
    echo("  compiling (the first run of a scene takes a while; later ones reuse the compile cache)...")
    traj = man.simulate(model, progress=progress, throw=False)
    jax.block_until_ready(traj.q)
    t_first = time.perf_counter() - t_start
    t0 = time.perf_counter()
    summary = _report.summary(model, traj)
    if case.outputs is not None and not int(np.asarray(traj.status)):
        summary["scene"] = case.outputs(model, traj, man)
    info = {"scene": name, "description": case.description, "manoeuvre": man.description,
            "t1": man.t1, "n_save": man.n_save, "solver": str(man.solver), "rtol": man.rtol, "atol": man.atol,
            "bodies": len(model.body_names), "nq": model.nq, "nv": model.nv,
            "first_result_s": t_first, "flexmb": flexmb_version(), "jax": jax.__version__, "cpu_model": cpu_model(),
            "cpu_count": os.cpu_count()}
    summary = {"run": info, **summary}
    # the results first (the trajectory, then the summary, each written whole), then the
    # pictures; files of an earlier run in the folder are removed, so nothing stale is left
    for fname in OUTPUTS:
        (out / fname).unlink(missing_ok=True)
    arrays = {f.name: np.asarray(getattr(traj, f.name)) for f in dataclasses.fields(traj)
              if isinstance(getattr(traj, f.name), (jax.Array, np.ndarray))}
    _atomic(out / "trajectory.npz", lambda fh: np.savez_compressed(
        fh, **arrays, q_names=np.array([f"{j}.{c}" for j, c in model.q_names()]),
        u_names=np.array([f"{j}.{c}" for j, c in model.coordinate_names()]),
        body_names=np.array(model.body_names), point_names=np.array(model.point_names),
        joint_names=np.array(model.joint_names)), binary=True)
    _atomic(out / "summary.json", lambda fh: json.dump(_jsonable(summary), fh, indent=1))
    written = ["trajectory.npz", "summary.json"]
    try:
        save_scene(out / "scene.toml", scene, man)
        written.append("scene.toml")
    except SceneError as e:
        echo(f"  (scene.toml not written: {e})")
    pictures = plots or animation
    if pictures and importlib.util.find_spec("matplotlib") is None:
        echo("  (plots and animation skipped: matplotlib is not installed; pip install 'flexmb[plot]')")
        pictures = False
    if pictures and plots:
        import matplotlib.pyplot as plt

        fig = plot.trajectory(traj, **case.plot)
        fig.savefig(out / "plots.png", dpi=90)
        plt.close(fig)
        written.append("plots.png")
    if pictures and animation:
        plot.animate(model, traj, out / "animation.gif", frames=frames, **case.view)
        written.append("animation.gif")
    info["outputs_s"] = time.perf_counter() - t0
    _atomic(out / "summary.json", lambda fh: json.dump(_jsonable(summary), fh, indent=1))
    echo(f"  first result in {t_first:.1f} s (compile + run), outputs in {info['outputs_s']:.1f} s")
    echo(_report.format_summary(summary))
    echo(f"  wrote {out}/: {', '.join(written)}")
    return summary
