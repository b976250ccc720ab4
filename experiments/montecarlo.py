"""Monte Carlo throughput (flexmb.montecarlo): rollouts/s against the batch size and the device
count, the vmapped batch against a Python loop of single rollouts, MuJoCo's multithreaded
``rollout`` on the same rigid chain at matched accuracy, and what adaptive steps cost in a batch.

Scenes:
* rigid: ``scenes.chain(32)`` (hinges about y, 1 m / 1 kg rods, gravity), 1 s from random
  states (angles and rates N(0, 0.3^2)), Tsit5 at rtol = atol = 1e-6, output the final angles;
* flexible: ``scenes.appendage(bending=2)`` slewed by ``scenes.slew_torque`` (2 N m over 4 s,
  dispersed 10 %), 8 s, with the two clamped frequencies (5 %) and the tip mass (10 %)
  dispersed; output the peak tip deflection in hub axes.

1. Batch size: ``flexmb.montecarlo.run`` as a user calls it (``n = 2 x chunk``, 8 for a chunk of
   1; the first chunk holds the compile and is left out: the rate is the median of the other
   chunks' ``samples / seconds`` from the manifest), with the default ``vectorize="auto"`` (on
   CPU: one solve at a time, in one compiled ``lax.map`` per chunk) and with the whole chunk in
   one vmapped adaptive loop (``vectorize="all"``, up to 256), beside a hand-written
   ``jax.jit(jax.vmap(simulate))`` (64 states) and a Python loop of ``fm.simulate`` calls (warm;
   a user's loop).
2. Device count: the same runs (chunk 256, both scenes) in a fresh process with
   ``fm.cpu_defaults(devices=D)`` (the chunk sharded over D host devices by ``jax.shard_map``)
   on this machine's cores.
3. MuJoCo: the same chain as an MJCF (experiments/scaling.py), RK4 at the largest step whose
   final-angle error against a reference (flexmb, Dopri8 at 1e-12) is no larger than ours at
   1e-6 on the same states; ``mujoco.rollout.rollout`` with one MjData per thread (1 and all
   cores) over the same batch and horizon.
4. Adaptive steps in a batch: the appendage with its highest frequency dispersed over a decade
   (3-30 Hz, log-uniform), 256 samples in chunks of 32, in id order and grouped by the drawn frequency
   (``group_by``), each chunk in one vmap; the waste (sum over chunks of size x slowest member's
   steps, over the sum of steps) and the wall time of each; and one solve at a time
   (``vectorize=1``, no waste).

    python experiments/montecarlo.py            # full run (about 15 min on 2 cores)
    python experiments/montecarlo.py --quick    # smoke run (3-link chain, 1-mode appendage, tiny batches)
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402

common.float64()
import flexmb as fm  # noqa: E402
import flexmb.identify as fid  # noqa: E402
import flexmb.montecarlo as mc  # noqa: E402
from flexmb import scenes  # noqa: E402

# the device-count workers split the CPU into FLEXMB_MC_DEVICES devices (part 2)
fm.cpu_defaults(devices=int(os.environ["FLEXMB_MC_DEVICES"]) if "FLEXMB_MC_DEVICES" in os.environ else None)

RTOL = 1e-6
SLEW = {"torque": 2.0, "duration": 4.0}
#: range (Hz) of the widely dispersed mode in part 4, by mode index
WIDE = {0: (0.3, 3.0), 1: (3.0, 30.0)}


# ---------------------------------------------------------------------------------------------
# scenes, samplers, outputs
# ---------------------------------------------------------------------------------------------
def chain_case(n_links: int):
    model = fm.compile_scene(scenes.chain(n_links))

    def sample(key):
        k1, k2 = jax.random.split(key)
        return mc.Sample(fm.State(0.3 * jax.random.normal(k1, (model.nq,)), 0.3 * jax.random.normal(k2, (model.nv,))))

    def outputs(traj):
        return {"q_end": traj.q[-1]}
    return model, sample, outputs, {"kinematics": False}


def tip_deflection(traj):
    """The tip point's lateral offset in hub axes ``[T]``."""
    p, R = traj.body("hub")
    rel = jnp.einsum("tji,tj->ti", R, traj.point("tip") - p)
    return rel[..., 1]


def appendage_case(bending: int, wide: bool = False):
    model = fm.compile_scene(scenes.appendage(bending=bending))
    f = fid.frequencies(model, "beam")[0]
    st0 = fm.State(jnp.zeros(model.nq), jnp.zeros(model.nv))

    def sample(key):
        k = jax.random.split(key, 4)
        params = {fid.frequency("beam", i): f[i] * (1 + 0.05 * jax.random.normal(k[i])) for i in range(min(bending, 2))}
        if wide:   # the highest mode over a decade (log-uniform)
            hi = bending - 1
            params[fid.frequency("beam", hi)] = jnp.exp(jax.random.uniform(k[hi], minval=np.log(WIDE[hi][0]),
                                                                           maxval=np.log(WIDE[hi][1])))
        params[fid.mass("tip")] = 0.5 * (1 + 0.1 * jax.random.normal(k[2]))
        return mc.Sample(st0, parameters=params,
                         args={"torque": SLEW["torque"] * (1 + 0.1 * jax.random.normal(k[3])), "duration": SLEW["duration"]})

    def outputs(traj):
        return {"peak_tip": jnp.max(jnp.abs(tip_deflection(traj)))}
    return model, sample, outputs, {"controls": scenes.slew_torque}


def _rate(manifest: list, skip_first: bool = True) -> float:
    rows = sorted(manifest, key=lambda r: r["chunk"])
    rows = rows[1:] if skip_first and len(rows) > 1 else rows
    return float(np.median([r["samples_per_s"] for r in rows]))


def run_public(case, chunk, n, t1, n_save, devices=None, vectorize="auto", **kw) -> dict:
    model, sample, outputs, opts = case
    info = []
    t0 = time.perf_counter()
    res = mc.run(model, sample, outputs, t1, n=n, chunk=chunk, n_save=n_save, progress=False, log=False,
                 devices=devices, on_chunk=info.append, rtol=RTOL, atol=RTOL, vectorize=vectorize, **opts, **kw)
    wall = time.perf_counter() - t0
    return {"chunk": chunk, "n": n, "vectorize": vectorize, "rollouts_per_s": _rate(info), "first_chunk_s": sorted(info, key=lambda r: r["chunk"])[0]["seconds"],
            "wall_s": wall, "failed": res.n_failed, "steps_mean": float(np.mean(res.num_steps)),
            "steps_max": int(np.max(res.num_steps)), "chunks": len(info)}


def sweep(case, batches, all_max, t1, n_save):
    """``run_public`` at each batch size with the default (``vectorize="auto"``: one solve at a
    time per device on CPU) and with the whole chunk in one vmap (``"all"``, up to ``all_max``)."""
    rows, rows_all = [], []
    for b in batches:
        n = 16 if b == 1 else 2 * b
        rows.append(run_public(case, b, n, t1, n_save))
        line = f"  B={b}: {rows[-1]['rollouts_per_s']:.3g} rollouts/s"
        if 1 < b <= all_max:
            rows_all.append(run_public(case, b, n, t1, n_save, vectorize="all"))
            line += f"; one vmap: {rows_all[-1]['rollouts_per_s']:.3g} (steps mean {rows_all[-1]['steps_mean']:.0f}, " \
                    f"max {rows_all[-1]['steps_max']})"
        print(line, flush=True)
    return rows, rows_all


def python_loop(case, t1, n_save, count, outputs=None) -> dict:
    """A user's loop: ``fm.simulate`` per sample (warm: the first call compiles and is left out).
    ``outputs``: ``simulate``'s kinematic outputs (default: the case's ``kinematics``, on)."""
    model, sample, _, opts = case
    opts = dict(opts)
    sim_outputs = opts.pop("kinematics", True)
    sim_outputs = sim_outputs if outputs is None else outputs
    base = jax.random.key(0)
    draws = []
    for i in range(count + 1):
        s = sample(jax.random.fold_in(base, i))
        m = fid.ParameterSet(model, list(s.parameters)).model(jnp.stack(list(s.parameters.values()))) if s.parameters else model
        draws.append((m, s))
    times = []
    for m, s in draws:
        t0 = time.perf_counter()
        traj = fm.simulate(m, s.state, t1, n_save=n_save, rtol=RTOL, atol=RTOL, args=s.args, outputs=sim_outputs,
                           audit=False, **opts)
        jax.block_until_ready(traj.q)
        times.append(time.perf_counter() - t0)
    return {"count": count, "first_call_s": times[0], "per_rollout_s": float(np.median(times[1:])),
            "rollouts_per_s": 1.0 / float(np.median(times[1:]))}


def hand_jitted(case, batch, t1, n_save) -> dict:
    """``jax.jit(jax.vmap(simulate))`` over initial states, written by hand (rigid chain)."""
    model, sample, _, _ = case
    base = jax.random.key(0)
    states = jax.vmap(lambda i: sample(jax.random.fold_in(base, i)).state)(jnp.arange(batch, dtype=jnp.uint32))
    ts = np.linspace(0.0, t1, n_save)

    @jax.jit
    def f(q, u):
        return jax.vmap(lambda q, u: fm.simulate(model, fm.State(q, u), t1, ts=ts, rtol=RTOL, atol=RTOL, throw=False,
                                                 outputs=False, audit=False).q[-1])(q, u)
    compiled, ct = common.compile_timed(f, states.q, states.u)
    t = common.time_calls(common.blocking(compiled, states.q, states.u), repeats=2)
    return {"batch": batch, "compile_s": ct["compile_s"], "seconds": t["best_s"], "rollouts_per_s": batch / t["best_s"]}


# ---------------------------------------------------------------------------------------------
# device count (fresh processes)
# ---------------------------------------------------------------------------------------------
def devices_worker(args):
    # (fm.cpu_defaults(devices=D) ran at import, from FLEXMB_MC_DEVICES)
    if args.scene == "chain":
        row = run_public(chain_case(args.links), args.chunk, 2 * args.chunk, args.t1, 11)
    else:
        row = run_public(appendage_case(args.bending), args.chunk, 2 * args.chunk, args.t1, 81)
    row["devices"] = len(jax.local_devices())
    print("RESULT " + json.dumps(row), flush=True)


def device_sweep(args, counts, scene="chain") -> list:
    rows = []
    t1 = args.t1 if scene == "chain" else args.flex_t1
    for d in counts:
        env = dict(os.environ, JAX_PLATFORMS="cpu", FLEXMB_MC_DEVICES=str(d))
        cmd = [sys.executable, __file__, "--part", "devices-worker", "--links", str(args.links), "--chunk", str(args.device_chunk),
               "--t1", str(t1), "--scene", scene, "--bending", str(args.flex_bending)]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1800)
        line = next((ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")), None)
        if line is None:
            raise RuntimeError(f"device worker ({d}) failed:\n{out.stdout[-2000:]}\n{out.stderr[-3000:]}")
        rows.append(json.loads(line[7:]))
        print(f"  {scene}, {d} devices: {rows[-1]['rollouts_per_s']:.1f} rollouts/s", flush=True)
    return rows


# ---------------------------------------------------------------------------------------------
# MuJoCo at matched accuracy
# ---------------------------------------------------------------------------------------------
def mujoco_compare(args, case, batch) -> dict:
    try:
        import mujoco
        import mujoco.rollout as mj_rollout
    except ImportError as e:
        return {"skipped": f"mujoco not importable: {e}"}
    import scaling  # the same chain as an MJCF (experiments/scaling.py)

    model, sample, _, _ = case
    base = jax.random.key(0)
    n_check = min(8, batch)
    states = jax.vmap(lambda i: sample(jax.random.fold_in(base, i)).state)(jnp.arange(batch, dtype=jnp.uint32))
    q0, u0 = np.asarray(states.q), np.asarray(states.u)

    def ours(i, rtol, solver="auto"):
        return np.asarray(fm.simulate(model, fm.State(jnp.asarray(q0[i]), jnp.asarray(u0[i])), args.t1, n_save=2, rtol=rtol,
                                      atol=rtol, solver=solver, outputs=False, audit=False, max_steps=200_000).q[-1])
    import diffrax
    ref = np.stack([ours(i, 1e-12, diffrax.Dopri8()) for i in range(n_check)])
    err_ours = float(np.max(np.abs(np.stack([ours(i, RTOL) for i in range(n_check)]) - ref)))

    mm = mujoco.MjModel.from_xml_string(scaling.mujoco_chain_xml(model.nq))
    mm.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(mm, spec)

    def initial(nb):
        d = mujoco.MjData(mm)
        out = np.empty((nb, nstate))
        for i in range(nb):
            mujoco.mj_resetData(mm, d)
            d.qpos[:], d.qvel[:] = q0[i], u0[i]
            mujoco.mj_getState(mm, d, out[i], spec)
        return out

    qadr = 1  # full-physics state: time, qpos, qvel, ...
    sweep = []
    chosen = None
    for dt in (4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5):
        mm.opt.timestep = dt
        nstep = int(round(args.t1 / dt))
        st, _ = mj_rollout.rollout(mm, [mujoco.MjData(mm)], initial(n_check), nstep=nstep)
        err = float(np.max(np.abs(st[:, -1, qadr:qadr + model.nq] - ref)))
        sweep.append({"dt": dt, "nstep": nstep, "error": err})
        if chosen is None and err <= err_ours:
            chosen = dt
            break
    chosen = chosen or sweep[-1]["dt"]
    mm.opt.timestep = chosen
    nstep = int(round(args.t1 / chosen))
    init = initial(batch)
    timing = {}
    for threads in sorted({1, os.cpu_count() or 1}):
        datas = [mujoco.MjData(mm) for _ in range(threads)]
        mj_rollout.rollout(mm, datas, init[:threads], nstep=nstep)   # warm-up
        t0 = time.perf_counter()
        mj_rollout.rollout(mm, datas, init, nstep=nstep)
        sec = time.perf_counter() - t0
        timing[str(threads)] = {"seconds": sec, "rollouts_per_s": batch / sec}
    # the step that would match our error exactly, from the last two sweep points (error ~ dt^p),
    # and MuJoCo's rate there (its cost is proportional to the step count)
    interp = None
    if len(sweep) >= 2 and sweep[-1]["error"] > 0 and sweep[-2]["error"] > 0:
        (d1, e1), (d2, e2) = [(r["dt"], r["error"]) for r in sweep[-2:]]
        order = np.log(e1 / e2) / np.log(d1 / d2)
        dt_star = d2 * (err_ours / e2) ** (1 / order)
        interp = {"order": float(order), "dt": float(dt_star), "nstep": float(args.t1 / dt_star),
                  "rollouts_per_s": {k: v["rollouts_per_s"] * nstep / (args.t1 / dt_star) for k, v in timing.items()}}
    return {"error_ours": err_ours, "reference": "flexmb Dopri8 at rtol = atol = 1e-12", "sweep": sweep, "dt": chosen,
            "nstep": nstep, "integrator": "RK4", "batch": batch, "threads": timing, "matched_interpolated": interp,
            "mujoco": mujoco.__version__}


# ---------------------------------------------------------------------------------------------
# adaptive steps in a batch
# ---------------------------------------------------------------------------------------------
def waste(manifest, steps_by_id, chunk) -> float:
    total = sum(r["samples"] * r["steps_max"] for r in manifest)
    return float(total / np.sum(steps_by_id))


def adaptive_batches(args, case=None) -> dict:
    """``case``: the wide appendage case (default: a new one; the quick run passes part 1's, whose
    one-at-a-time chunk program it then reuses)."""
    case = case or appendage_case(args.flex_bending, wide=True)
    model, sample, outputs, opts = case
    n, chunk = args.adaptive_n, args.adaptive_chunk
    # warm-ups: mc.run reuses a compiled chunk program for the same model, functions and options,
    # so the timed runs below do not compile
    for vec in () if args.quick else ("all", 1):
        mc.run(model, sample, outputs, args.flex_t1, n=chunk, chunk=chunk, n_save=81, progress=False, log=False,
               rtol=RTOL, atol=RTOL, vectorize=vec, **opts)
    hi = args.flex_bending - 1
    out = {"n": n, "chunk": chunk, "mode": hi, "range_hz": list(WIDE[hi])}
    f2_name = f"beam.frequency[{hi}]"
    by_f = lambda s: s.parameters[fid.frequency("beam", hi)]  # noqa: E731
    for label, group_by, vec in (("id order", None, "all"), ("grouped by f2", by_f, "all"), ("one at a time", None, 1)):
        info = []
        t0 = time.perf_counter()
        res = mc.run(model, sample, outputs, args.flex_t1, n=n, chunk=chunk, n_save=81, progress=False, log=False,
                     group_by=group_by, on_chunk=info.append, rtol=RTOL, atol=RTOL, vectorize=vec, **opts)
        wall = time.perf_counter() - t0
        # one solve at a time: each sample's loop takes its own steps (no waste by construction)
        out[label] = {"wall_s": wall, "chunk_s": [r["seconds"] for r in info],
                      "waste": waste(info, res.num_steps, chunk) if vec == "all" else 1.0,
                      "steps_mean": float(np.mean(res.num_steps)), "steps_min": int(res.num_steps.min()),
                      "steps_max": int(res.num_steps.max()), "failed": res.n_failed,
                      "chunk_steps_max": [r["steps_max"] for r in info]}
        if label == "id order":
            out["steps"] = res.num_steps.tolist()
            out["f2"] = np.asarray(res.inputs[f2_name]).tolist()
            peak = res.outputs["peak_tip"]
        else:
            out[label]["same_results"] = bool(np.allclose(res.outputs["peak_tip"], peak, rtol=1e-10, atol=1e-14))
    out["speedup"] = out["id order"]["wall_s"] / out["grouped by f2"]["wall_s"]
    out["speedup_one_at_a_time"] = out["id order"]["wall_s"] / out["one at a time"]["wall_s"]
    return out


# ---------------------------------------------------------------------------------------------
def draw(doc, path):
    fig, ax = common.figure(2, 2, (11, 9))
    a = ax[0, 0]
    for name, color in (("chain", "tab:blue"), ("appendage", "tab:green")):
        rows = doc["batch"][name]["public"]
        a.loglog([r["chunk"] for r in rows], [r["rollouts_per_s"] for r in rows], "o-", color=color,
                 label=f"{doc['batch'][name]['label']}: montecarlo.run (default)")
        rows_all = doc["batch"][name].get("public_vmap_all", [])
        if rows_all:
            a.loglog([r["chunk"] for r in rows_all], [r["rollouts_per_s"] for r in rows_all], "o--", color=color, mfc="none",
                     label=f"{name}: montecarlo.run, whole chunk in one vmap")
        loop = doc["batch"][name]["python_loop"]["rollouts_per_s"]
        a.axhline(loop, color=color, ls=":", label=f"{name}: Python loop of simulate")
    hj = doc["batch"]["chain"].get("hand_jitted")
    if hj:
        a.loglog([hj["batch"]], [hj["rollouts_per_s"]], "s", color="tab:blue", ms=7, label="chain: jit(vmap(simulate)) by hand")
    mj = doc.get("mujoco", {})
    if "threads" in mj:
        for th, r in mj["threads"].items():
            a.loglog([mj["batch"]], [r["rollouts_per_s"]], "^" if th == "1" else "v", color="tab:red",
                     label=f"MuJoCo rollout, {th} thread(s), RK4 dt {mj['dt']:g}")
    a.set_xlabel("batch (samples per chunk)")
    a.set_ylabel("rollouts / s")
    a.set_title(f"throughput ({doc['machine']['cpu_model']})", fontsize=9)
    a.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=2)
    a = ax[0, 1]
    for key, label, color in (("devices", doc["batch"]["chain"]["label"], "tab:blue"),
                              ("devices_appendage", doc["batch"]["appendage"]["label"], "tab:green")):
        rows = doc.get(key, [])
        if rows:
            a.plot([r["devices"] for r in rows], [r["rollouts_per_s"] for r in rows], "o-", color=color, label=label)
            a.set_xticks([r["devices"] for r in rows])
    a.legend(fontsize=7)
    a.set_xlabel("forced host devices (shard_map over the chunk)")
    a.set_ylabel("rollouts / s")
    a.set_title(f"device count: chunk {doc['config']['device_chunk']}, {doc['machine']['cpu_count']} cores", fontsize=9)
    ad = doc.get("adaptive")
    a = ax[1, 0]
    if ad:
        f2, steps = np.asarray(ad["f2"]), np.asarray(ad["steps"])
        a.scatter(f2, steps, s=6, label="each sample")
        a.set_xscale("log")
        a.set_xlabel(f"clamped frequency of mode {ad['mode']} (Hz), drawn log-uniform")
        a.set_ylabel("Tsit5 steps")
        a.set_title("steps per sample: the batch runs to its slowest member", fontsize=9)
        a = ax[1, 1]
        labels = ["id order", "grouped by f2", "one at a time"]
        a.bar(["one vmap,\nid order", "one vmap,\ngrouped by f", "vectorize=1"], [ad[k]["wall_s"] for k in labels],
              color=["tab:gray", "tab:green", "tab:blue"])
        for i, k in enumerate(labels):
            a.annotate(f"waste {ad[k]['waste']:.2f}x", (i, ad[k]["wall_s"]), ha="center", va="bottom", fontsize=8)
        a.set_ylabel("wall time (s)")
        a.set_title(f"{ad['n']} samples in chunks of {ad['chunk']}", fontsize=9)
    common.save_figure(fig, path)


def summary(doc) -> str:
    lines = []
    for name, b in doc["batch"].items():
        rows = b["public"]
        best = max(rows, key=lambda r: r["rollouts_per_s"])
        lines.append(f"{b['label']}: " + ", ".join(f"B={r['chunk']} {r['rollouts_per_s']:.3g}/s" for r in rows)
                     + f"; Python loop {b['python_loop']['rollouts_per_s']:.3g}/s; batch/loop at B={best['chunk']}: "
                     f"{best['rollouts_per_s'] / b['python_loop']['rollouts_per_s']:.0f}x")
        if "hand_jitted" in b:
            lines.append(f"  hand-jitted vmap at B={b['hand_jitted']['batch']}: {b['hand_jitted']['rollouts_per_s']:.3g}/s")
    for key in ("devices", "devices_appendage"):
        for r in doc.get(key, []):
            lines.append(f"{key}: {r['devices']} devices: {r['rollouts_per_s']:.3g} rollouts/s")
    mj = doc.get("mujoco", {})
    if "threads" in mj:
        best = max(doc.get("devices", []) + doc["batch"]["chain"]["public"], key=lambda r: r["rollouts_per_s"])
        mj_best = mj["threads"][max(mj["threads"], key=int)]["rollouts_per_s"]
        lines.append(f"MuJoCo RK4 dt {mj['dt']:g} (error {mj['sweep'][-1]['error']:.2g} vs ours {mj['error_ours']:.2g}): "
                     + ", ".join(f"{k} threads {v['rollouts_per_s']:.3g}/s" for k, v in mj["threads"].items())
                     + f"; ours (best: {best.get('devices', 1)} devices, chunk {best['chunk']}) {best['rollouts_per_s']:.3g}/s"
                     f" = {best['rollouts_per_s'] / mj_best:.2f}x MuJoCo on all threads")
        if mj.get("matched_interpolated"):
            it = mj["matched_interpolated"]
            mj_i = it["rollouts_per_s"][max(it["rollouts_per_s"], key=int)]
            lines.append(f"  at the interpolated matching step dt {it['dt']:.3g} (error ~ dt^{it['order']:.1f}): MuJoCo "
                         f"{mj_i:.3g}/s on all threads; ours / MuJoCo = {best['rollouts_per_s'] / mj_i:.2f}")
    ad = doc.get("adaptive")
    if ad:
        lines.append(f"adaptive: one vmap in id order {ad['id order']['wall_s']:.1f} s (waste {ad['id order']['waste']:.2f}), "
                     f"grouped {ad['grouped by f2']['wall_s']:.1f} s (waste {ad['grouped by f2']['waste']:.2f}), "
                     f"one at a time {ad['one at a time']['wall_s']:.1f} s")
    return "\n".join(lines)


def main():
    p = common.parser(__doc__)
    p.add_argument("--part", choices=("all", "devices-worker"), default="all")
    p.add_argument("--links", type=int, default=None)
    p.add_argument("--chunk", type=int, default=64)
    p.add_argument("--t1", type=float, default=1.0)
    p.add_argument("--devices", type=int, nargs="*", default=None, help="forced host device counts (default 1 2 4)")
    p.add_argument("--no-mujoco", action="store_true")
    p.add_argument("--scene", choices=("chain", "appendage"), default="chain", help="(device-count workers)")
    p.add_argument("--bending", type=int, default=2, help="(device-count workers)")
    args = p.parse_args()
    q = args.quick
    args.links = args.links or (3 if q else 32)
    if args.part == "devices-worker":
        return devices_worker(args)
    args.chain_batches = (4,) if q else (1, 16, 64, 256, 1024)
    # (quick: part 1's appendage is part 4's wide case, at part 4's chunk, so that part 4's
    # one-at-a-time run reuses part 1's compiled chunk program)
    args.flex_batches = (4,) if q else (1, 16, 64, 256)
    args.flex_t1 = 0.5 if q else 8.0
    args.flex_bending = 1 if q else 2
    args.device_chunk = 4 if q else 256
    args.all_max = 0 if q else 256   # (quick: the whole-chunk vmap runs in part 4 only)
    args.hand_batch = 4 if q else 64
    args.devices = args.devices if args.devices is not None else ([2] if q else [1, 2, 4])
    args.adaptive_n, args.adaptive_chunk = (8, 4) if q else (256, 32)
    t_start = time.perf_counter()
    doc = {"config": common.config(args), "machine": common.machine_info(), "batch": {}}
    save = lambda: common.write_json(args.out / "montecarlo.json", doc)  # noqa: E731

    print(f"1. batch size: chain({args.links})", flush=True)
    chain = chain_case(args.links)
    rows, rows_all = sweep(chain, args.chain_batches, args.all_max, args.t1, 11)
    doc["batch"]["chain"] = {"label": f"chain({args.links}), {args.t1:g} s", "public": rows, "public_vmap_all": rows_all,
                             "python_loop": python_loop(chain, args.t1, 11, 4 if q else 10),
                             "hand_jitted": hand_jitted(chain, args.hand_batch, args.t1, 11)}
    save()
    print(f"   appendage(bending={args.flex_bending})", flush=True)
    flex = appendage_case(args.flex_bending, wide=q)
    rows, rows_all = sweep(flex, args.flex_batches, args.all_max, args.flex_t1, 81)
    doc["batch"]["appendage"] = {"label": f"appendage(bending={args.flex_bending}), {args.flex_t1:g} s", "public": rows,
                                 "public_vmap_all": rows_all,
                                 # (quick: without simulate's kinematic outputs, a smaller compile)
                                 "python_loop": python_loop(flex, args.flex_t1, 81, 2 if q else 6,
                                                            outputs=False if q else None)}
    save()
    print("2. device count", flush=True)
    doc["devices"] = device_sweep(args, args.devices)
    if not q:
        doc["devices_appendage"] = device_sweep(args, args.devices, "appendage")
    save()
    if not args.no_mujoco:
        print("3. MuJoCo", flush=True)
        doc["mujoco"] = mujoco_compare(args, chain, args.chain_batches[-1])
        save()
    print("4. adaptive steps in a batch", flush=True)
    doc["adaptive"] = adaptive_batches(args, flex if q else None)
    common.finish(doc, t_start, save, lambda: draw(doc, args.out / "montecarlo.png"), summary,
                  [args.out / "montecarlo.json", args.out / "montecarlo.png"])


if __name__ == "__main__":
    main()
