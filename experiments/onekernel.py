"""One XLA:CPU kernel per forward-dynamics call (``flexmb._xla.single_kernel``) vs the same
function as it is, and synchronous vs asynchronous CPU dispatch.

For each scene, two jitted forward-dynamics functions are built in one process, one with the
wrapper on and one with it off (``flexmb._xla._ONE_KERNEL`` at trace time; flexible scenes
are compiled with ``one_kernel=True``, which ``"auto"`` leaves off for them), and timed in
interleaved rounds (least per-call time of ``--rounds`` rounds): warm single calls and the
per-state time of a vmapped batch, with the time of the first single call (trace and
compile). The whole measurement runs twice, in this process (synchronous dispatch, as
flexmb sets it) and in a child process with ``JAX_CPU_ENABLE_ASYNC_DISPATCH=1``.

    python experiments/onekernel.py [--quick]

Writes ``experiments/results/onekernel.json`` and ``onekernel.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

import flexmb as fm  # before JAX's first computation: flexmb sets the XLA options

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from flexmb import _xla, scenes  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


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
    rigid = {"chain 8": scenes.chain(8)}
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


def timed(fs, args, rounds, calls):
    best = [float("inf")] * len(fs)
    for _ in range(rounds):
        for i, f in enumerate(fs):
            t0 = time.perf_counter()
            for _ in range(calls):
                f(*args).block_until_ready()
            best[i] = min(best[i], (time.perf_counter() - t0) / calls)
    return best


def measure(quick, rounds, batch):
    rigid, flexible = cases(quick)
    out = {}
    for name, scene in {**rigid, **flexible}.items():
        model = fm.compile_scene(scene, one_kernel=True)
        st = scenes.random_state(model, 0, scale=0.05 if name in flexible else 1.0)
        sts = [scenes.random_state(model, i) for i in range(batch)]
        qb, ub = jnp.stack([s.q for s in sts]), jnp.stack([s.u for s in sts])
        single, batched, compile_s = [], [], []
        for on in (False, True):
            _xla._ONE_KERNEL = on
            g = lambda q, u: fm.forward_dynamics(model, fm.State(q, u)).udot  # noqa: E731
            f, v = jax.jit(g), jax.jit(jax.vmap(g))
            t0 = time.perf_counter()
            f(st.q, st.u).block_until_ready()
            compile_s.append(time.perf_counter() - t0)
            v(qb, ub).block_until_ready()
            single.append(f)
            batched.append(v)
        _xla._ONE_KERNEL = True
        ts = timed(single, (st.q, st.u), rounds, 20)
        tb = [t / batch for t in timed(batched, (qb, ub), rounds, 2)]
        out[name] = {"flexible": name in flexible, "single_s": {"as_is": ts[0], "one_kernel": ts[1]},
                     "batched_per_state_s": {"as_is": tb[0], "one_kernel": tb[1]},
                     "first_call_s": {"as_is": compile_s[0], "one_kernel": compile_s[1]}}
        print(f"{name:36s} single {ts[0] * 1e6:7.1f} -> {ts[1] * 1e6:7.1f} us   batched/state "
              f"{tb[0] * 1e6:6.2f} -> {tb[1] * 1e6:6.2f} us   first call {compile_s[0]:5.1f} -> "
              f"{compile_s[1]:5.1f} s", flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--rounds", type=int, default=None)
    ap.add_argument("--batch", type=int, default=None)
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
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
    cmd = [sys.executable, os.path.abspath(__file__), "--child", "--rounds", str(rounds), "--batch", str(batch)]
    run = subprocess.run(cmd + (["--quick"] if a.quick else []), env=env, capture_output=True, text=True)
    print(run.stdout, end="")
    line = [ln for ln in run.stdout.splitlines() if ln.startswith("RESULT ")]
    doc = {"synchronous": res["scenes"],
           "asynchronous": json.loads(line[0][7:])["scenes"] if line else {"failed": run.stderr[-2000:]},
           "rounds": rounds, "batch": batch, "quick": a.quick,
           "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "jax": jax.__version__,
                       "load": os.getloadavg()}}
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "onekernel.json"), "w") as fh:
        json.dump(doc, fh, indent=1)
    plot(doc, os.path.join(a.out, "onekernel.png"))
    return doc


def plot(doc, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(doc["synchronous"])
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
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
        axis.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
