"""``flexmb bench``: the quick benchmarks, timing the public functions as a user calls them.

On an ``n``-link chain written as URDF and read by :func:`flexmb.io.from_urdf` (so that
Pinocchio, when installed, reads the very same robot):

* ``fm.forward_dynamics(model, state)`` called from Python (the public call), beside a
  hand-jitted closure and, with Pinocchio, ``pinocchio.aba`` on the same robot (after checking
  that the accelerations agree);
* ``fm.dense_forward_dynamics`` (the dense reference) and ``fm.simulate`` of 1 s;
* compile (first-call) seconds of each.

Best-of-rounds wall times; ratios are measured in one run on one machine (the CPU model is
printed and written with them). Timings are noisy: compare ratios, not absolute numbers.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import (State, compile_scene, dense_forward_dynamics, forward_dynamics, simulate)
from ..io import from_urdf, to_pinocchio, to_pinocchio_acceleration
from ..perf import cpu_model


def chain_urdf(n: int, length=1.0, mass=1.0, radius=0.05) -> str:
    """A URDF of ``n`` uniform rods (``length``, ``mass``) hanging from hinges about ``y``."""
    Ixx = mass * (3 * radius**2 + length**2) / 12
    Izz = mass * radius**2 / 2
    links, joints = [], []
    for i in range(n):
        links.append(f'<link name="link{i}"><inertial><origin xyz="0 0 {-length / 2}"/><mass value="{mass}"/>'
                     f'<inertia ixx="{Ixx}" iyy="{Ixx}" izz="{Izz}" ixy="0" ixz="0" iyz="0"/></inertial></link>')
        parent = "world" if i == 0 else f"link{i - 1}"
        z = 0.0 if i == 0 else -length
        joints.append(f'<joint name="hinge{i}" type="continuous"><parent link="{parent}"/><child link="link{i}"/>'
                      f'<origin xyz="0 0 {z}"/><axis xyz="0 1 0"/></joint>')
    return f'<robot name="chain{n}"><link name="world"/>{"".join(links)}{"".join(joints)}</robot>'


def _time(fn, rounds=5, min_time=0.2):
    """Best time per call over ``rounds`` rounds of at least ``min_time`` seconds each."""
    fn()
    best = np.inf
    for _ in range(rounds):
        k, t0 = 0, time.perf_counter()
        while True:
            fn()
            k += 1
            dt = time.perf_counter() - t0
            if dt >= min_time:
                break
        best = min(best, dt / k)
    return best


def _first(fn):
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - t0


def bench(n=32, out=None, rounds=5, echo=print) -> dict:
    """Run the quick benchmarks on an ``n``-link chain; write ``bench.json`` in ``out``."""
    urdf = chain_urdf(n)
    model = compile_scene(from_urdf(urdf))
    rng = np.random.default_rng(0)
    state = State(jnp.asarray(rng.normal(size=model.nq) * 0.3), jnp.asarray(rng.normal(size=model.nv) * 0.3))
    res = {"robot": f"{n}-link chain (URDF)", "cpu_model": cpu_model(), "cpu_count": os.cpu_count(),
           "jax": jax.__version__, "backend": jax.default_backend(), "seconds": {}, "compile_s": {}}
    sec, comp = res["seconds"], res["compile_s"]
    comp["forward_dynamics (public call)"] = _first(lambda: forward_dynamics(model, state).udot)
    sec["forward_dynamics (public call)"] = _time(lambda: forward_dynamics(model, state).udot.block_until_ready(), rounds)
    fd = jax.jit(lambda q, u: forward_dynamics(model, State(q, u)).udot)
    comp["forward_dynamics (jitted closure)"] = _first(lambda: fd(state.q, state.u))
    sec["forward_dynamics (jitted closure)"] = _time(lambda: fd(state.q, state.u).block_until_ready(), rounds)
    dense = jax.jit(lambda q, u: dense_forward_dynamics(model, State(q, u)).udot)
    comp["dense_forward_dynamics (jitted)"] = _first(lambda: dense(state.q, state.u))
    sec["dense_forward_dynamics (jitted)"] = _time(lambda: dense(state.q, state.u).block_until_ready(), rounds)
    res["order_n_vs_dense"] = float(jnp.abs(fd(state.q, state.u) - dense(state.q, state.u)).max()
                                    / jnp.abs(dense(state.q, state.u)).max())
    comp["simulate 1 s (public call)"] = _first(lambda: simulate(model, state, 1.0, n_save=11).q)
    sec["simulate 1 s (public call)"] = _time(lambda: simulate(model, state, 1.0, n_save=11).q.block_until_ready(),
                                              max(1, rounds // 2), 0.0)
    try:
        import pinocchio as pin
    except ImportError:
        res["pinocchio"] = "not installed (pip install pin)"
    else:
        pm = pin.buildModelFromXML(urdf)
        pd = pm.createData()
        q, v = (np.asarray(x) for x in to_pinocchio(model, pm, state))
        tau = np.zeros(pm.nv)
        a_pin = np.array(pin.aba(pm, pd, q, v, tau))
        a_ours = np.asarray(to_pinocchio_acceleration(model, pm, state, fd(state.q, state.u)))
        res["order_n_vs_pinocchio"] = float(np.abs(a_ours - a_pin).max() / np.abs(a_pin).max())
        sec["pinocchio.aba"] = _time(lambda: pin.aba(pm, pd, q, v, tau), rounds)
        res["pinocchio"] = pin.__version__
        res["ratio_public_over_pinocchio"] = sec["forward_dynamics (public call)"] / sec["pinocchio.aba"]
        res["ratio_jitted_over_pinocchio"] = sec["forward_dynamics (jitted closure)"] / sec["pinocchio.aba"]
    res["ratio_public_over_jitted"] = sec["forward_dynamics (public call)"] / sec["forward_dynamics (jitted closure)"]
    res["ratio_dense_over_order_n"] = sec["dense_forward_dynamics (jitted)"] / sec["forward_dynamics (jitted closure)"]
    echo(f"flexmb bench: {res['robot']}, {res['cpu_model']} ({res['cpu_count']} CPUs), JAX {res['jax']} "
         f"on {res['backend']}")
    for k, v in sec.items():
        echo(f"  {k:38s} {v * 1e6:12.1f} us" + (f"   (first call {comp[k]:.1f} s)" if k in comp else ""))
    echo(f"  order N vs dense: max rel. difference {res['order_n_vs_dense']:.1e}")
    if "order_n_vs_pinocchio" in res:
        echo(f"  order N vs Pinocchio ABA: max rel. difference {res['order_n_vs_pinocchio']:.1e}; "
             f"public call {res['ratio_public_over_pinocchio']:.1f}x, jitted {res['ratio_jitted_over_pinocchio']:.1f}x "
             "Pinocchio's time")
    echo(f"  public call / jitted closure {res['ratio_public_over_jitted']:.2f}x; "
         f"dense / order N {res['ratio_dense_over_order_n']:.2f}x")
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "bench.json", "w") as fh:
            json.dump(res, fh, indent=1)
        echo(f"  wrote {out / 'bench.json'}")
    return res


def quick_experiments(out, echo=print) -> int:
    """Run every ``experiments/*.py --quick`` of the source checkout this package sits in
    (each writes its JSON and PNG under ``out/experiments``); returns the number that failed."""
    root = Path(__file__).resolve().parents[2] / "experiments"
    scripts = sorted(p for p in root.glob("*.py") if not p.name.startswith("_")) if root.is_dir() else []
    if not scripts:
        echo("flexmb bench --experiments: no experiments/ folder next to the package (a source checkout has one)")
        return 1
    dest = Path(out) / "experiments"
    dest.mkdir(parents=True, exist_ok=True)
    failed = 0
    for script in scripts:
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, str(script), "--quick", "--out", str(dest)], capture_output=True, text=True)
        ok = r.returncode == 0
        failed += not ok
        echo(f"  {script.name:22s} {'ok' if ok else 'FAILED'} in {time.perf_counter() - t0:.0f} s")
        if not ok:
            echo("    " + "\n    ".join((r.stderr or r.stdout).strip().splitlines()[-5:]))
    return 1 if failed else 0
