"""One XLA:CPU kernel per forward-dynamics call (``flexmb.perf.single_kernel``) vs the same
function as it is, and synchronous vs asynchronous CPU dispatch.

For each scene, two jitted forward-dynamics functions are built in one process, one of the
scene compiled with ``one_kernel=True`` and one of it compiled with ``one_kernel=False``
(flexible scenes too, which ``"auto"`` leaves off), and timed in interleaved rounds (least
per-call time of ``--rounds`` rounds): warm single calls and the per-state time of a vmapped
batch, with the time of the first single call (trace and compile). The whole measurement runs
twice, in this process (synchronous dispatch, as ``fm.cpu_defaults()`` sets it) and in a child
process with asynchronous dispatch (``fm.cpu_defaults(sync_dispatch=False)``, and
``JAX_CPU_ENABLE_ASYNC_DISPATCH=1``).

    python experiments/onekernel.py [--quick]

Writes ``experiments/results/onekernel.json`` and ``onekernel.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402

common.float64()
import flexmb as fm  # noqa: E402
from flexmb import scenes  # noqa: E402

# flexmb's XLA:CPU settings, before the first JAX computation; the child keeps async dispatch
fm.cpu_defaults(sync_dispatch="--child" not in sys.argv[1:])


def beam_chain(n_bodies, flexible, n_modes):
    bodies, joints = [], []
    for i in range(n_bodies):
        name = f"b{i}"
        if i in flexible:
            bodies.append(fm.Beam(name, 1.0, E=7e10, rho=2700, A=1e-4, Iy=1e-9, Iz=1e-9, bending_y=n_modes))
        else:
            bodies.append(fm.Body(name, 1.0, com=(0.5, 0, 0), inertia=np.diag([1e-3, 0.1, 0.1])))
        joints.append(fm.Revolute(f"j{i}", None if i == 0 else f"b{i - 1}", name, axis=(0, 0, 1),
                                  position=None if i == 0 else (1.0, 0, 0)))
    return fm.Scene(bodies, joints)


def cases(quick):
    rigid = {"chain 4": scenes.chain(4)}
    if not quick:
        rigid = {"chain 32": scenes.chain(32), "chain 128": scenes.chain(128),
                 "binary tree 31": scenes.binary_tree(31), "star 16 (free hub)": scenes.star(16),
                 "random tree 20 (every joint type)": scenes.random_tree(20, seed=0)}
    clamped = lambda n: fm.Scene([fm.Beam("beam", 1.0, E=7e10, rho=2700, A=1e-4, Iy=1e-9, Iz=1e-9,  # noqa: E731
                                          bending_y=n)], [fm.Fixed("c", None, "beam")])
    flexible = {"one clamped 2-mode beam": clamped(2)}
    if not quick:
        flexible.update({"one clamped 8-mode beam": clamped(8),
                         "chain 16 with one 2-mode beam": beam_chain(16, {8}, 2),
                         "chain 16 with one 8-mode beam": beam_chain(16, {8}, 8),
                         "chain 8 of 2-mode beams": beam_chain(8, set(range(8)), 2)})
    return rigid, flexible


def measure(quick, rounds, batch):
    rigid, flexible = cases(quick)
    out = {}
    for name, scene in {**rigid, **flexible}.items():
        models = [fm.compile_scene(scene, one_kernel=on) for on in (False, True)]
        st = scenes.random_state(models[1], 0, scale=0.05 if name in flexible else 1.0)
        sts = [scenes.random_state(models[1], i) for i in range(batch)]
        qb, ub = jnp.stack([s.q for s in sts]), jnp.stack([s.u for s in sts])
        single, batched, compile_s = [], [], []
        for model in models:  # as is, one kernel
            g = lambda q, u, model=model: fm.forward_dynamics(model, fm.State(q, u)).udot  # noqa: E731
            f, v = jax.jit(g), jax.jit(jax.vmap(g))
            t0 = time.perf_counter()
            f(st.q, st.u).block_until_ready()
            compile_s.append(time.perf_counter() - t0)
            v(qb, ub).block_until_ready()
            single.append(common.blocking(f, st.q, st.u))
            batched.append(common.blocking(v, qb, ub))
        ts = common.interleaved(single, rounds, 20)
        tb = [t / batch for t in common.interleaved(batched, rounds, 2)]
        out[name] = {"flexible": name in flexible, "single_s": {"as_is": ts[0], "one_kernel": ts[1]},
                     "batched_per_state_s": {"as_is": tb[0], "one_kernel": tb[1]},
                     "first_call_s": {"as_is": compile_s[0], "one_kernel": compile_s[1]}}
        print(f"{name:36s} single {ts[0] * 1e6:7.1f} -> {ts[1] * 1e6:7.1f} us   batched/state "
              f"{tb[0] * 1e6:6.2f} -> {tb[1] * 1e6:6.2f} us   first call {compile_s[0]:5.1f} -> "
              f"{compile_s[1]:5.1f} s", flush=True)
    return out


def main(argv=None):
    ap = common.parser(__doc__)
    ap.add_argument("--rounds", type=int, default=None)
    ap.add_argument("--batch", type=int, default=None)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    rounds = a.rounds or (2 if a.quick else 9)
    batch = a.batch or (16 if a.quick else 1024)
    dispatch = "asynchronous" if jax.config.values["jax_cpu_enable_async_dispatch"] else "synchronous"
    print(f"dispatch: {dispatch}", flush=True)
    res = {"dispatch": dispatch, "scenes": measure(a.quick, rounds, batch)}
    if a.child:
        print("RESULT " + json.dumps(res), flush=True)
        return res
    env = {**os.environ, "JAX_CPU_ENABLE_ASYNC_DISPATCH": "1"}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "--rounds", str(rounds),
           "--batch", str(batch)]
    run = subprocess.run(cmd + (["--quick"] if a.quick else []), env=env, capture_output=True, text=True)
    print(run.stdout, end="")
    line = [ln for ln in run.stdout.splitlines() if ln.startswith("RESULT ")]
    doc = {"synchronous": res["scenes"],
           "asynchronous": json.loads(line[0][7:])["scenes"] if line else {"failed": run.stderr[-2000:]},
           "rounds": rounds, "batch": batch, "quick": a.quick, "machine": common.machine_info()}
    common.write_json(a.out / "onekernel.json", doc)
    plot(doc, a.out / "onekernel.png")
    return doc


def plot(doc, path):
    names = list(doc["synchronous"])
    fig, ax = common.figure(1, 2, (12, 4.5))
    x = np.arange(len(names))
    for axis, key, title in ((ax[0], "single_s", "warm single call"), (ax[1], "batched_per_state_s",
                                                                       f"vmapped batch of {doc['batch']}, per state")):
        bars = []
        for mode in ("asynchronous", "synchronous"):
            d = doc[mode]
            if "failed" in d:
                continue
            for kind in ("as_is", "one_kernel"):
                bars.append((f"{mode[:5]}, {kind.replace('_', ' ')}", [d[n][key][kind] * 1e6 for n in names]))
        w = 0.8 / max(len(bars), 1)
        for i, (label, vals) in enumerate(bars):
            axis.bar(x + i * w, vals, w, label=label)
        axis.set_xticks(x + 0.4 - w / 2, names, rotation=30, ha="right", fontsize=7)
        axis.set_ylabel("us")
        axis.set_yscale("log")
        axis.set_title(title)
    common.save_figure(fig, path, legend_fontsize=7)


if __name__ == "__main__":
    main()
