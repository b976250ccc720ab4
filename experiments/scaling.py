"""Scaling benchmark: order-N forward dynamics vs the dense O(N^3) reference (and MuJoCo / Pinocchio).

What is measured (all in float64, on whatever device JAX uses by default):

* For ``scenes.chain(N)`` and ``scenes.binary_tree(N)``, N in ``--sizes``:
  - ``fm.forward_dynamics`` (order-N) and ``fm.dense_forward_dynamics`` (dense reference: mass
    matrix by autodiff of the Lagrangian, Cholesky), each as ``jax.jit(lambda q, u: ...udot)``
    with the model captured in the closure;
  - trace time (``f.trace``), lowering time and XLA compile time; ``compile_s`` is their sum,
    i.e. the wall time of ``f.lower(q, u).compile()`` from scratch;
  - warm single-call time: best (and median) over ``--repeats`` timing rounds of back-to-back
    calls ending in ``block_until_ready``;
  - vmapped per-state time (at ``--vmap-sizes``; quick mode: the largest size only):
    ``jax.jit(jax.vmap(...))`` over a batch of random states, time per call divided by the batch
    size (batch up to ``--batch``, reduced for big N so that one batched call stays near
    ``--batch-budget`` seconds; the compared chain uses ``--compare-batch``);
  - dense is skipped for larger N once one dense call exceeds ``--dense-max-call`` seconds or its
    compile exceeds ``--dense-max-compile`` seconds.
* Fitted exponent p of order-N single-call time ~ N^p (log-log least squares, N in
  ``--fit-range``, default 64..1024; the quick mode fits what it has and says so).
* Crossover N where order-N becomes faster than dense (log-log interpolation between the
  bracketing sizes), and the dense/order-N speed-up at N=512 (extrapolated from a power-law fit of
  the largest measured sizes when not measured, and flagged as such).
* A side-by-side at N=32 (chain) with Pinocchio (``pinocchio.aba``) and MuJoCo
  (``mujoco.mj_forward``; ``mujoco.rollout`` of one step per state in C), on equivalent models,
  with an agreement check of the accelerations at one random state, and the ratios ours/Pinocchio
  for a single warm call and for the per-state time in a vmapped batch of ``--compare-batch``.
  The side-by-side is repeated in a fresh process pinned to one CPU (``sched_setaffinity``
  before JAX starts; ``--no-one-core`` skips it): XLA:CPU sizes its thread pool by the CPUs a
  process may use, and on a small machine the hand-offs between its threads add to the latency
  of a single small call; Pinocchio and MuJoCo are single-threaded either way.

Timings are wall-clock; the load average before and after is recorded because other jobs on
the machine inflate them (compile times most). Results go to ``<out>/scaling.json`` (raw
numbers, fits, ratios, machine info) and
``<out>/scaling.png``; a summary table is printed. ``--quick`` runs tiny sizes in ~1-2 minutes.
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

fm.cpu_defaults()  # flexmb's XLA:CPU settings, before the first JAX computation

TOPOLOGIES = {"chain": scenes.chain, "tree": scenes.binary_tree}
METHODS = {"order_n": fm.forward_dynamics, "dense": fm.dense_forward_dynamics}
# the chain's physical parameters (scenes.chain defaults), used for the MuJoCo / Pinocchio models
LENGTH, MASS, RADIUS, GRAVITY = 1.0, 1.0, 0.05, 9.81


# ---------------------------------------------------------------------------------------------
# timing helpers
# ---------------------------------------------------------------------------------------------
def batch_states(model, batch: int, seed: int = 1):
    """``batch`` random states stacked along a leading axis (as ``scenes.random_state``)."""
    if model.nq == model.nv:  # no quaternions: plain normal draws, as random_state does
        rng = np.random.default_rng(seed)
        return (jnp.asarray(rng.normal(size=(batch, model.nq))),
                jnp.asarray(rng.normal(size=(batch, model.nv))))
    sts = [scenes.random_state(model, seed + i) for i in range(batch)]
    return jnp.stack([s.q for s in sts]), jnp.stack([s.u for s in sts])


def pick_batch(t_single: float, max_batch: int, budget: float, min_batch: int = 2) -> int:
    """Largest power of two <= max_batch with batch * t_single <= budget (at least min_batch)."""
    b = 1
    while b * 2 <= max_batch and b * 2 * t_single <= budget:
        b *= 2
    return max(min(b, max_batch), min(min_batch, max_batch))


def udot_fn(method, model):
    dyn = METHODS[method]
    return lambda q, u: dyn(model, fm.State(q, u)).udot


# ---------------------------------------------------------------------------------------------
# one (topology, N, method) measurement
# ---------------------------------------------------------------------------------------------
def measure(model, method: str, args, batch: int | None = None, do_batch: bool = True,
            udot0: dict | None = None) -> dict:
    """Compile and warm timings for one method on one model, single call and vmapped; the
    accelerations at ``random_state(model, 0)`` go to ``udot0[method]`` if given."""
    st = scenes.random_state(model, 0)
    fn = udot_fn(method, model)
    # compile stages timed on an AOT compile; the calls timed through a jax.jit, the path a user
    # calls (an AOT ``Compiled`` object's Python dispatch costs about 100 us more per call)
    _, ct = common.compile_timed(jax.jit(fn), st.q, st.u)
    jf = jax.jit(fn)
    out0 = jf(st.q, st.u).block_until_ready()  # (its own compile)
    if udot0 is not None:
        udot0[method] = np.asarray(out0)
    single = common.time_calls(common.blocking(jf, st.q, st.u), args.repeats, args.min_time)
    res = {"single": {**ct, **single}}
    if not do_batch:
        return res
    if batch is None:
        batch = pick_batch(single["best_s"], args.batch if method == "order_n" else args.dense_batch,
                           args.batch_budget)
    qb, ub = batch_states(model, batch)
    vfn = jax.vmap(fn)  # one function for both jits: the second finds the first one's compile
    _, vct = common.compile_timed(jax.jit(vfn), qb, ub)
    vcompiled = jax.jit(vfn)
    vcompiled(qb, ub).block_until_ready()
    vt = common.time_calls(common.blocking(vcompiled, qb, ub), args.repeats, args.min_time)
    res["vmap"] = {"batch": batch, **vct, **vt,
                   "per_state_best_s": vt["best_s"] / batch,
                   "per_state_median_s": vt["median_s"] / batch}
    return res


def sweep(args, save, check: dict) -> dict:
    """All topologies, sizes and methods; dense stops past the cut-offs. The chain at
    ``args.compare_n`` is vmapped with ``args.compare_batch`` (reused by the side-by-side) and its
    accelerations at the check state are kept in ``check``."""
    out = {}
    for topo, make in TOPOLOGIES.items():
        out[topo] = {}
        dense_on, dense_stop = True, None
        for n in args.sizes:
            model = fm.compile_scene(make(n))
            row = {"N": n, "nv": model.nv, "levels": list(model.levels)}
            for method in METHODS:
                if method == "dense" and not dense_on:
                    row[method] = {"skipped": dense_stop}
                    continue
                t0 = time.perf_counter()
                is_cmp = topo == "chain" and n == args.compare_n
                batch = args.compare_batch if is_cmp and method == "order_n" else None
                try:
                    row[method] = measure(model, method, args, batch=batch,
                                          do_batch=is_cmp or n in args.vmap_sizes,
                                          udot0=check if is_cmp else None)
                except Exception as e:  # noqa: BLE001 - record and carry on (e.g. out of memory)
                    row[method] = {"error": f"{type(e).__name__}: {e}"[:500]}
                    if method == "dense":
                        dense_on, dense_stop = False, f"error at N={n}"
                    print(f"  {topo} N={n} {method}: FAILED {row[method]['error'][:200]}", flush=True)
                    continue
                r = row[method]
                vm = r.get("vmap")
                vtxt = (f"vmap/state {vm['per_state_best_s']:.3e} s (B={vm['batch']})" if vm
                        else "vmap/state    -")
                print(f"  {topo:5s} N={n:5d} {method:7s} single {r['single']['best_s']:.3e} s  "
                      f"{vtxt}  compile {r['single']['compile_s']:.1f} s  "
                      f"[{time.perf_counter() - t0:.0f} s]", flush=True)
                if method == "dense":
                    if r["single"]["best_s"] > args.dense_max_call:
                        dense_on, dense_stop = False, (
                            f"dense call {r['single']['best_s']:.2f} s > {args.dense_max_call} s at N={n}")
                    elif r["single"]["compile_s"] > args.dense_max_compile:
                        dense_on, dense_stop = False, (
                            f"dense compile {r['single']['compile_s']:.1f} s > "
                            f"{args.dense_max_compile} s at N={n}")
            out[topo][str(n)] = row
            save(out)
    return out


# ---------------------------------------------------------------------------------------------
# analysis: exponents, crossover, speed-up
# ---------------------------------------------------------------------------------------------
def series(rows: dict, method: str, key: str) -> tuple[np.ndarray, np.ndarray]:
    """(N, time) pairs of a method; key "single" or "vmap" (per-state)."""
    ns, ts = [], []
    for r in rows.values():
        m = r.get(method, {})
        if key == "single" and "single" in m:
            ns.append(r["N"]), ts.append(m["single"]["best_s"])
        elif key == "vmap" and "vmap" in m:
            ns.append(r["N"]), ts.append(m["vmap"]["per_state_best_s"])
    return np.array(ns, float), np.array(ts, float)


def power_fit(ns, ts) -> dict | None:
    """Least squares ``log t = log c + p log N``."""
    f = common.loglog_fit(ns, ts)
    return None if f is None else {"exponent": f[0], "coef": f[1], "N": [int(n) for n in ns]}


def fit_in_range(ns, ts, lo, hi) -> dict | None:
    sel = (ns >= lo) & (ns <= hi)
    if sel.sum() >= 2:
        f = power_fit(ns[sel], ts[sel])
        f["range"], f["full_range"] = [lo, hi], True
        return f
    f = power_fit(ns, ts)  # not enough sizes in range (quick mode): fit everything, say so
    if f:
        f["range"], f["full_range"] = [int(ns.min()), int(ns.max())], False
    return f


def crossover(rows: dict, key: str) -> dict:
    """Smallest N from which order-N is faster than dense at every larger measured N."""
    n1, t1 = series(rows, "order_n", key)
    n2, t2 = series(rows, "dense", key)
    common = sorted(set(n1) & set(n2))
    if not common:
        return {"N": None, "note": "no common sizes"}
    r = np.array([t1[list(n1).index(n)] / t2[list(n2).index(n)] for n in common])  # <1: we win
    ns = np.array(common)
    win = r < 1
    if win.all():
        return {"N": float(ns[0]), "note": f"order-N already faster at the smallest N={int(ns[0])}",
                "upper_bound": True, "ratio_on_over_dense": r.tolist(), "sizes": ns.tolist()}
    if not win[-1]:
        return {"N": None, "note": f"dense still faster at the largest common N={int(ns[-1])}",
                "ratio_on_over_dense": r.tolist(), "sizes": ns.tolist()}
    k = int(np.nonzero(~win)[0][-1])  # last size where dense wins; crossover between k and k+1
    x0, x1, y0, y1 = np.log(ns[k]), np.log(ns[k + 1]), np.log(r[k]), np.log(r[k + 1])
    nc = float(np.exp(x0 + (0 - y0) * (x1 - x0) / (y1 - y0)))
    return {"N": nc, "bracket": [int(ns[k]), int(ns[k + 1])], "upper_bound": False,
            "note": "log-log interpolation", "ratio_on_over_dense": r.tolist(),
            "sizes": ns.tolist()}


def speedup_at(rows: dict, key: str, n_target: int, on_fit: dict | None) -> dict:
    """dense / order-N time at ``n_target``, extrapolating (power law) whichever is missing."""
    n1, t1 = series(rows, "order_n", key)
    n2, t2 = series(rows, "dense", key)
    res = {"N": n_target}
    if n_target in n1:
        t_on, res["order_n_extrapolated"] = float(t1[list(n1).index(n_target)]), False
    elif on_fit:
        t_on, res["order_n_extrapolated"] = on_fit["coef"] * n_target ** on_fit["exponent"], True
    else:
        return {**res, "speedup": None, "note": "no order-N data"}
    if n_target in n2:
        t_d, res["dense_extrapolated"] = float(t2[list(n2).index(n_target)]), False
    else:
        tail = np.argsort(n2)[-3:]  # largest three measured dense sizes
        f = power_fit(n2[tail], t2[tail])
        if f is None:
            return {**res, "speedup": None, "note": "too few dense sizes to extrapolate"}
        t_d, res["dense_extrapolated"] = f["coef"] * n_target ** f["exponent"], True
        res["dense_fit"] = f
    res.update(order_n_s=t_on, dense_s=t_d, speedup=t_d / t_on)
    return res


def analyse(results: dict, args) -> dict:
    ana = {}
    lo, hi = args.fit_range
    for topo, rows in results.items():
        a = {"fits": {}, "crossover": {}, "speedup_512": {}}
        for key in ("single", "vmap"):
            for method in METHODS:
                ns, ts = series(rows, method, key)
                a["fits"][f"{method}_{key}"] = (fit_in_range(ns, ts, lo, hi) if method == "order_n"
                                                else power_fit(ns, ts))
            a["crossover"][key] = crossover(rows, key)
            a["speedup_512"][key] = speedup_at(rows, key, 512, a["fits"][f"order_n_{key}"])
        ana[topo] = a
    return ana


# ---------------------------------------------------------------------------------------------
# MuJoCo / Pinocchio side-by-side (N-link chain)
# ---------------------------------------------------------------------------------------------
def rod_inertia():
    ixx = MASS * (3 * RADIUS**2 + LENGTH**2) / 12
    return ixx, ixx, MASS * RADIUS**2 / 2


def mujoco_chain_xml(n: int) -> str:
    ixx, iyy, izz = rod_inertia()
    body = ""
    for i in reversed(range(n)):
        pos = "0 0 0" if i == 0 else f"0 0 {-LENGTH}"
        body = (f'<body name="link{i}" pos="{pos}"><joint name="hinge{i}" type="hinge" '
                f'axis="0 1 0"/><inertial pos="0 0 {-LENGTH / 2}" mass="{MASS}" '
                f'diaginertia="{ixx!r} {iyy!r} {izz!r}"/>{body}</body>')
    return (f'<mujoco model="chain{n}"><option gravity="0 0 {-GRAVITY}" timestep="0.001"/>'
            f"<worldbody>{body}</worldbody></mujoco>")


def pinocchio_chain(pin, n: int):
    ixx, iyy, izz = rod_inertia()
    model = pin.Model()
    model.gravity = pin.Motion(np.array([0.0, 0.0, -GRAVITY, 0.0, 0.0, 0.0]))
    inertia = pin.Inertia(MASS, np.array([0.0, 0.0, -LENGTH / 2]), np.diag([ixx, iyy, izz]))
    parent = 0
    for i in range(n):
        placement = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.0 if i == 0 else -LENGTH]))
        jid = model.addJoint(parent, pin.JointModelRY(), placement, f"hinge{i}")
        model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
        parent = jid
    return model


def rel_diff(a, b) -> dict:
    a, b = np.asarray(a, float), np.asarray(b, float)
    err = np.abs(a - b)
    return {"max_abs": float(err.max()), "max_rel_normwise": float(err.max() / np.abs(b).max()),
            "max_rel_elementwise": float((err / np.maximum(np.abs(b), 1e-8 * np.abs(b).max())).max())}


def compare_libraries(args, sweep_rows: dict, check: dict) -> dict:
    """Ours vs Pinocchio vs MuJoCo on the ``args.compare_n``-link chain (``check``: our
    accelerations at ``random_state(model, 0)`` from the sweep, computed here if missing)."""
    n, batch = args.compare_n, args.compare_batch
    model = fm.compile_scene(scenes.chain(n))
    st = scenes.random_state(model, 0)
    q0, u0 = np.asarray(st.q), np.asarray(st.u)
    res = {"N": n, "batch": batch}

    # ours (order-N and dense) at the check state, and timings (reused from the sweep if present)
    for method in METHODS:
        if method not in check:
            check[method] = np.asarray(jax.jit(udot_fn(method, model))(st.q, st.u))
    ours_udot = check["order_n"]
    res["agreement"] = {"order_n_vs_dense": rel_diff(ours_udot, check["dense"])}
    row = sweep_rows.get(str(n), {}).get("order_n", {})
    if "vmap" in row and row["vmap"]["batch"] == batch:
        ours = row
    else:
        ours = measure(model, "order_n", args, batch=batch)
    res["ours"] = {"single_s": ours["single"]["best_s"],
                   "vmap_per_state_s": ours["vmap"]["per_state_best_s"],
                   "vmap_batch": ours["vmap"]["batch"]}
    # the public call as a user makes it, beside the jitted closures, in interleaved rounds
    jit_udot = jax.jit(udot_fn("order_n", model))
    jit_full = jax.jit(lambda q, u: fm.forward_dynamics(model, fm.State(q, u)))
    calls = [lambda: fm.forward_dynamics(model, st).udot.block_until_ready(),
             common.blocking(jit_udot, st.q, st.u), common.blocking(jit_full, st.q, st.u)]
    for c in calls:
        c()
    public, closure_udot, closure_full = common.interleaved(calls, rounds=max(3, args.repeats), number=200)
    res["public_call"] = {"public_s": public, "jitted_udot_s": closure_udot, "jitted_full_s": closure_full,
                          "public_over_jitted_udot": public / closure_udot,
                          "public_over_jitted_full": public / closure_full}
    rng = np.random.default_rng(2)
    qb, ub = rng.normal(size=(batch, n)), rng.normal(size=(batch, n))

    # Pinocchio
    try:
        import pinocchio as pin
    except ImportError as e:
        res["pinocchio"] = {"skipped": f"pinocchio not importable: {e}"}
    else:
        pm = pinocchio_chain(pin, n)
        pd = pm.createData()
        tau = np.zeros(n)
        a_pin = np.array(pin.aba(pm, pd, q0, u0, tau))
        res["agreement"]["order_n_vs_pinocchio"] = rel_diff(ours_udot, a_pin)
        single = common.time_calls(lambda: pin.aba(pm, pd, q0, u0, tau), args.repeats, args.min_time)

        def loop():
            for i in range(batch):
                pin.aba(pm, pd, qb[i], ub[i], tau)
        bt = common.time_calls(loop, args.repeats, args.min_time)
        res["pinocchio"] = {"version": pin.__version__, "single_s": single["best_s"],
                            "loop_per_state_s": bt["best_s"] / batch}
        res["ratio_ours_over_pinocchio"] = {
            "single": res["ours"]["single_s"] / single["best_s"],
            "per_state_vmap_vs_loop": res["ours"]["vmap_per_state_s"] / (bt["best_s"] / batch)}

    # MuJoCo
    try:
        import mujoco
    except ImportError as e:
        res["mujoco"] = {"skipped": f"mujoco not importable: {e}"}
    else:
        mm = mujoco.MjModel.from_xml_string(mujoco_chain_xml(n))
        md = mujoco.MjData(mm)
        md.qpos[:], md.qvel[:] = q0, u0
        mujoco.mj_forward(mm, md)
        res["agreement"]["order_n_vs_mujoco"] = rel_diff(ours_udot, md.qacc.copy())
        single = common.time_calls(lambda: mujoco.mj_forward(mm, md), args.repeats, args.min_time)

        def loop():
            for i in range(batch):
                md.qpos[:], md.qvel[:] = qb[i], ub[i]
                mujoco.mj_forward(mm, md)
        bt = common.time_calls(loop, args.repeats, args.min_time)
        mj = {"version": mujoco.__version__, "single_s": single["best_s"],
              "loop_per_state_s": bt["best_s"] / batch}
        try:  # one mj_step per state in C (forward + Euler), single thread
            from mujoco import rollout
            spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
            init = np.zeros((batch, mujoco.mj_stateSize(mm, spec)))
            for i in range(batch):
                md.qpos[:], md.qvel[:] = qb[i], ub[i]
                mujoco.mj_getState(mm, md, init[i], spec)
            rollout.rollout(mm, md, init, nstep=1)
            rt = common.time_calls(lambda: rollout.rollout(mm, md, init, nstep=1), args.repeats,
                            args.min_time)
            mj["rollout_step_per_state_s"] = rt["best_s"] / batch
        except Exception as e:  # noqa: BLE001
            mj["rollout_error"] = f"{type(e).__name__}: {e}"[:300]
        res["mujoco"] = mj
        res["ratio_ours_over_mujoco"] = {
            "single": res["ours"]["single_s"] / mj["single_s"],
            "per_state_vmap_vs_loop": res["ours"]["vmap_per_state_s"] / mj["loop_per_state_s"]}
    return res


# ---------------------------------------------------------------------------------------------
# output
# ---------------------------------------------------------------------------------------------
def plot(results: dict, ana: dict, path: Path):
    fig, ax = common.figure(2, 2, (12, 9))
    colors = {"chain": "C0", "tree": "C1"}
    for topo, rows in results.items():
        c = colors[topo]
        for key, a in (("single", ax[0, 0]), ("vmap", ax[0, 1])):
            for method, ls, mk in (("order_n", "-", "o"), ("dense", "--", "s")):
                ns, ts = series(rows, method, key)
                if len(ns):
                    a.loglog(ns, ts, ls, marker=mk, color=c, label=f"{topo} {method}")
            f = ana[topo]["fits"][f"order_n_{key}"]
            if f:
                x = np.array(f["range"], float)
                a.loglog(x, f["coef"] * x ** f["exponent"], ":", color=c, alpha=0.6,
                         label=f"{topo} fit N^{f['exponent']:.2f}")
        for method, ls, mk in (("order_n", "-", "o"), ("dense", "--", "s")):
            ns = [r["N"] for r in rows.values() if "single" in r.get(method, {})]
            cs = [r[method]["single"]["compile_s"] for r in rows.values()
                  if "single" in r.get(method, {})]
            tr = [r[method]["single"]["trace_s"] for r in rows.values()
                  if "single" in r.get(method, {})]
            if ns:
                ax[1, 0].loglog(ns, cs, ls, marker=mk, color=c, label=f"{topo} {method} total")
                ax[1, 0].loglog(ns, tr, ls, marker=mk, color=c, alpha=0.35, mfc="none",
                                label=f"{topo} {method} trace")
        for key, ls, mk in (("single", "-", "o"), ("vmap", "--", "s")):
            x = ana[topo]["crossover"][key]
            if x.get("sizes"):
                ax[1, 1].loglog(x["sizes"], 1 / np.array(x["ratio_on_over_dense"]), ls, marker=mk,
                                color=c, label=f"{topo} {key}")
    ax[1, 1].axhline(1, color="k", lw=0.8)
    titles = ["warm single call [s]", "vmapped, per state [s]", "compile time (trace+lower+XLA) [s]",
              "speed-up dense / order-N"]
    for a, t in zip(ax.flat, titles):
        a.set_title(t)
        a.set_xlabel("N bodies")
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(f"flexmb scaling ({jax.default_backend()}, float64)")
    common.save_figure(fig, path, dpi=120)


def fmt(t):
    return "   -    " if t is None or not np.isfinite(t) else f"{t:.2e}"


def summary(doc: dict) -> str:
    lines = []
    for topo, rows in doc["results"].items():
        lines.append(f"\n{topo}: time per forward-dynamics call [s] (best of repeats)")
        lines.append(f"{'N':>6} {'ON single':>10} {'dense':>10} {'speedup':>8} "
                     f"{'ON vmap/st':>11} {'dns vmap/st':>11} {'ON comp':>8} {'dns comp':>8}")
        for r in rows.values():
            on, de = r.get("order_n", {}), r.get("dense", {})
            g = lambda m, k, f: m.get(k, {}).get(f)  # noqa: E731
            s_on, s_de = g(on, "single", "best_s"), g(de, "single", "best_s")
            sp = f"{s_de / s_on:8.2f}" if s_on and s_de else "      - "
            c_on, c_de = g(on, "single", "compile_s"), g(de, "single", "compile_s")
            lines.append(f"{r['N']:>6} {fmt(s_on):>10} {fmt(s_de):>10} {sp} "
                         f"{fmt(g(on, 'vmap', 'per_state_best_s')):>11} "
                         f"{fmt(g(de, 'vmap', 'per_state_best_s')):>11} "
                         f"{'-' if c_on is None else round(c_on, 1):>8} "
                         f"{'-' if c_de is None else round(c_de, 1):>8}")
        a = doc["analysis"][topo]
        for key in ("single", "vmap"):
            f = a["fits"][f"order_n_{key}"]
            if f:
                lines.append(f"  order-N {key}: time ~ N^{f['exponent']:.3f} over N={f['range']}"
                             + ("" if f["full_range"] else " (requested range not covered)"))
            x = a["crossover"][key]
            lines.append(f"  crossover ({key}): "
                         + (f"N ~ {x['N']:.1f} ({x['note']})" if x["N"] else x["note"]))
            s = a["speedup_512"][key]
            if s.get("speedup"):
                ex = [w for w in ("order_n", "dense") if s.get(f"{w}_extrapolated")]
                lines.append(f"  speed-up at N=512 ({key}): {s['speedup']:.1f}x"
                             + (f" (EXTRAPOLATED: {', '.join(ex)})" if ex else " (measured)"))
    for c, where in ((doc.get("compare"), ""), (doc.get("compare_one_core"), ", one CPU")):
        if not c:
            continue
        if "skipped" in c:
            lines.append(f"\nside by side{where} SKIPPED: {c['skipped']}")
            continue
        lines.append(f"\nside by side{where}, {c['N']}-link chain (per call / per state) [s]:")
        lines.append(f"  ours      single {fmt(c['ours']['single_s'])}  vmap/state "
                     f"{fmt(c['ours']['vmap_per_state_s'])} (B={c['ours']['vmap_batch']})")
        pc = c.get("public_call")
        if pc:
            lines.append(f"  public fm.forward_dynamics(model, state) {fmt(pc['public_s'])}: "
                         f"{pc['public_over_jitted_udot']:.2f}x the jitted udot closure, "
                         f"{pc['public_over_jitted_full']:.2f}x the jitted closure returning all of Dynamics")
        for lib in ("pinocchio", "mujoco"):
            d = c.get(lib, {})
            if "skipped" in d:
                lines.append(f"  {lib:9s} SKIPPED: {d['skipped']}")
                continue
            extra = (f"  rollout-step/state {fmt(d['rollout_step_per_state_s'])}"
                     if "rollout_step_per_state_s" in d else "")
            lines.append(f"  {lib:9s} single {fmt(d['single_s'])}  loop/state "
                         f"{fmt(d['loop_per_state_s'])}{extra}")
            r = c.get(f"ratio_ours_over_{lib}")
            if r:
                lines.append(f"    ours/{lib}: single {r['single']:.1f}x, per-state (vmap vs "
                             f"loop) {r['per_state_vmap_vs_loop']:.2f}x")
        for k, v in c["agreement"].items():
            lines.append(f"  agreement {k}: max rel diff {v['max_rel_normwise']:.2e} "
                         f"(elementwise {v['max_rel_elementwise']:.2e})")
    return "\n".join(lines)


def plot_compare(c: dict, path) -> None:
    """Bars of the side-by-side: the public call, the jitted closures, the batched state and the
    libraries' single calls (microseconds)."""
    bars = []
    pc = c.get("public_call", {})
    for label, key in (("fm.forward_dynamics\n(public call)", "public_s"),
                       ("jitted closure\n(all of Dynamics)", "jitted_full_s"),
                       ("jitted closure\n(udot)", "jitted_udot_s")):
        if key in pc:
            bars.append((label, pc[key]))
    if "vmap_per_state_s" in c.get("ours", {}):
        bars.append(("vmapped batch,\nper state", c["ours"]["vmap_per_state_s"]))
    for lib in ("pinocchio", "mujoco"):
        if "single_s" in c.get(lib, {}):
            bars.append((f"{lib}\nsingle", c[lib]["single_s"]))
    fig, ax = common.figure(1, 1, (8, 3.6))
    ax.bar(range(len(bars)), [b[1] * 1e6 for b in bars], color=["C0"] * 3 + ["C1"] + ["C2"] * 2)
    ax.set_xticks(range(len(bars)), [b[0] for b in bars], fontsize=7)
    ax.set_ylabel("µs per call")
    ax.set_title(f"{c['N']}-link chain: one forward-dynamics call", fontsize=9)
    common.save_figure(fig, path)


def parse_args(argv=None):
    p = common.parser(__doc__, raw=False, quick_help="tiny sizes, few repeats, small batches")
    p.add_argument("--sizes", type=int, nargs="+", help="N values (default by mode)")
    p.add_argument("--repeats", type=int, help="timing rounds (best is reported)")
    p.add_argument("--min-time", type=float, help="seconds per timing round")
    p.add_argument("--vmap-sizes", type=int, nargs="+",
                   help="sizes that also get the vmapped measurement (default: all; quick: largest)")
    p.add_argument("--batch", type=int, help="max vmapped batch, order-N")
    p.add_argument("--dense-batch", type=int, help="max vmapped batch, dense")
    p.add_argument("--batch-budget", type=float,
                   help="target seconds of one vmapped call (batch reduced for big N)")
    p.add_argument("--dense-max-call", type=float, default=2.0,
                   help="stop dense after a single call exceeds this [s]")
    p.add_argument("--dense-max-compile", type=float, default=60.0,
                   help="stop dense after its compile exceeds this [s]")
    p.add_argument("--fit-range", type=int, nargs=2, default=(64, 1024), metavar=("LO", "HI"))
    p.add_argument("--compare-n", type=int, default=32, help="chain size of the side-by-side")
    p.add_argument("--compare-batch", type=int, help="batch of the side-by-side")
    p.add_argument("--no-compare", action="store_true", help="skip MuJoCo/Pinocchio")
    p.add_argument("--no-one-core", action="store_true",
                   help="skip the side-by-side repeated in a process pinned to one CPU")
    p.add_argument("--compare-only", action="store_true",
                   help="only the side-by-side (writes scaling_compare.json and .png)")
    p.add_argument("--one-core", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    defaults = (dict(sizes=[8, 16, 32], repeats=3, min_time=0.05, batch=128, dense_batch=32,
                     batch_budget=0.2, compare_batch=1024) if a.quick else
                dict(sizes=[8, 16, 32, 64, 128, 256, 512, 1024], repeats=7, min_time=0.2,
                     batch=1024, dense_batch=1024, batch_budget=2.0, compare_batch=1024))
    for k, v in defaults.items():
        if getattr(a, k) is None:
            setattr(a, k, v)
    if a.vmap_sizes is None:  # quick mode: one vmapped size keeps the number of compiles down
        a.vmap_sizes = [max(a.sizes)] if a.quick else list(a.sizes)
    return a


def one_core_compare(args) -> dict:
    """The side-by-side again, in a fresh process pinned to one CPU before JAX starts (so XLA's
    thread pool has one thread and a call runs without cross-core hand-offs, as Pinocchio and
    MuJoCo, which are single-threaded, run in any case)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--compare-only", "--one-core",
               "--out", tmp, "--repeats", str(args.repeats), "--min-time", str(args.min_time),
               "--compare-n", str(args.compare_n), "--compare-batch", str(args.compare_batch)]
        run = subprocess.run(cmd, capture_output=True, text=True)
        if run.returncode:
            return {"skipped": f"one-core run failed: {run.stderr[-500:]}"}
        doc = json.loads((Path(tmp) / "scaling.json").read_text())
    return {**doc["compare"], "cpu_affinity": doc["machine"].get("cpu_affinity")}


def main(argv=None):
    args = parse_args(argv)
    if args.one_core and hasattr(os, "sched_setaffinity"):  # before JAX creates its CPU client
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    # the side-by-side alone (by hand: ``--compare-only``) has its own files; the one-CPU
    # child of a full run writes scaling.json into a temporary folder
    name = "scaling_compare" if args.compare_only and not args.one_core else "scaling"
    jpath, ppath = args.out / f"{name}.json", args.out / f"{name}.png"
    doc = {"config": common.config(args), "machine": common.machine_info(), "results": {}}
    print(f"flexmb scaling benchmark ({'quick' if args.quick else 'full'}), "
          f"{doc['machine']['jax_backend']}, {doc['machine']['cpu_count']} CPUs, "
          f"jax {jax.__version__}", flush=True)

    def save(results):
        doc["results"] = results
        common.write_json(jpath, doc)

    t0 = time.perf_counter()
    check = {}
    if args.compare_only:
        doc["compare"] = compare_libraries(args, {}, check)
        save({})
        if not args.one_core:
            common.finish(doc, t0, lambda: save({}), lambda: plot_compare(doc["compare"], ppath),
                          summary, (jpath, ppath))
        return doc
    results = sweep(args, save, check)
    doc["analysis"] = analyse(results, args)
    save(results)
    if not args.no_compare:
        print("side-by-side with Pinocchio / MuJoCo ...", flush=True)
        doc["compare"] = compare_libraries(args, results["chain"], check)
        if not args.no_one_core:
            print("side-by-side on one CPU ...", flush=True)
            doc["compare_one_core"] = one_core_compare(args)
    common.finish(doc, t0, lambda: save(results), lambda: plot(results, doc["analysis"], ppath),
                  summary, (jpath, ppath))
    return doc


if __name__ == "__main__":
    main()
