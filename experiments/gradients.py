"""Gradient benchmark: reverse-mode (and forward-mode) derivatives of a long fixed-step simulation.

What is measured (all in float64, on whatever device JAX uses by default):

* Scene ``scenes.chain(4, damping=0.05)`` started from ``hinge0.angle = 0.5`` at rest, simulated
  with ``fm.simulate(..., adaptive=False, dt0=t1/n_steps, solver=diffrax.Tsit5(),
  outputs=False, ts=[t1], max_steps=n_steps+10)`` for n_steps in ``--steps`` (full: 1e2, 1e3,
  1e4; quick: 50, 200) over a fixed horizon ``--t1`` (the step shrinks as n_steps grows).
* The loss ``L(mass) = sum(q(t1)**2)``, with the model's body masses replaced through
  ``eqx.tree_at(lambda m: m.mass, model, mass)``. Each of these is ``jax.jit``-ed, lowered and
  compiled ahead of time (``.lower(...).compile()``), then timed warm:
  - ``forward``: the loss alone (the plain simulation; default ``"checkpoint"`` adjoint, which
    without differentiation is an ordinary while loop);
  - ``grad/<adjoint>``: ``jax.grad(L)`` for the reverse adjoints ``"checkpoint"`` (diffrax
    ``RecursiveCheckpointAdjoint``, default: O(sqrt(max_steps)) checkpoints), ``"direct"``
    (``DirectAdjoint``) and ``"backsolve"`` (``BacksolveAdjoint``);
  - ``jvp/forward``: ``jax.jvp(L, (mass,), (v,))`` with the ``"forward"`` adjoint (ForwardMode),
    v a fixed random unit direction.
  The step ``dt`` is a run-time argument, so the forward and jvp executables -- plain while
  loops whose code and memory do not depend on ``max_steps`` -- are compiled once (with
  ``max_steps = max(steps) + 10``) and reused for every n_steps (``--per-n-compile`` compiles
  them per n_steps instead). The reverse-mode executables depend on ``max_steps`` (number of
  checkpoints, loop nesting) and are compiled for each n_steps.
* Times: trace, lowering and XLA compile time of each executable; warm wall time per call, best
  (and median) of up to ``--repeats`` timing rounds, fewer when a call is long (each
  measurement is capped near ``--budget`` seconds; at least one timed round after a warm-up
  call). Ratios ``grad/forward`` and ``jvp/forward`` at each n_steps; the issue's target is
  ``grad/forward <= 5`` at n_steps = 1e4 (``checkpoint``).
* Peak memory: the compiled executable's ``memory_analysis()`` (XLA's static buffer assignment,
  all fields recorded; XLA CPU's own ``peak_memory_in_bytes`` is kept too, but it is far below
  ``temp`` here -- apparently it does not count the while-loop buffers); ``peak = argument + output + temp - alias`` bytes. The
  exponent p of ``peak ~ n_steps^p`` is fitted by log-log least squares per adjoint, plus the
  local exponent between the two largest n_steps and the bytes per extra step / checkpoint.
  The n-independent workspace (one step's VJP) dominates at these sizes and dilutes that
  exponent, so with >= 3 n_steps the growing part is also fitted, ``peak = a + b n^p``
  (``excess_fit``). Expected: checkpoint p ~ 0.5 (diffrax stores ~sqrt(2 max_steps)
  checkpoints), direct ~ log (nested ``lax.scan`` of length 16, checkpointed above the lowest
  level, over ``16**ceil(log16(max_steps))`` padded steps), backsolve and forward mode ~ 0.
  An executable whose peak exceeds ``--max-mem`` GB is compiled and analysed but not run.
* A consistency check at each n_steps: the directional derivative ``grad . v`` of every reverse
  adjoint vs the jvp and a central finite difference of the forward executable.
* An adjoint that raises (e.g. ``backsolve``, whose custom VJP cannot see parameters closed over
  in the vector field) has its error recorded and is skipped for the larger n_steps; so is one
  whose single call exceeded ``--max-call`` seconds.

Timings are wall-clock; the load average is recorded per measurement because other jobs on the
machine inflate them (compile times most). Results go to ``<out>/gradients.json`` (raw numbers,
fits, ratios, machine info) and ``<out>/gradients.png``; a summary table is printed. ``--quick``
runs n_steps 50 and 200 in about 4 minutes (compile-bound).
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402

common.float64()
import flexmb as fm  # noqa: E402
from flexmb import scenes  # noqa: E402

fm.cpu_defaults()  # flexmb's XLA:CPU settings, before the first JAX computation

REVERSE = ("checkpoint", "direct", "backsolve")
KINDS = ("forward",) + tuple(f"grad/{a}" for a in REVERSE) + ("jvp/forward",)
MEM_FIELDS = ("generated_code_size_in_bytes", "argument_size_in_bytes", "output_size_in_bytes",
              "alias_size_in_bytes", "temp_size_in_bytes", "host_generated_code_size_in_bytes",
              "host_argument_size_in_bytes", "host_output_size_in_bytes",
              "host_alias_size_in_bytes", "host_temp_size_in_bytes")


# ---------------------------------------------------------------------------------------------
# problem
# ---------------------------------------------------------------------------------------------
def make_problem(args):
    model = fm.compile_scene(scenes.chain(args.links, damping=0.05))
    state = model.state(q={"hinge0": {"angle": 0.5}})
    return model, state


def make_loss(model, state, t1: float, adjoint: str, max_steps: int):
    """``loss(mass, dt) -> (sum(q(t1)**2), num_steps)`` for a fixed-step Tsit5 run."""
    ts = jnp.array([t1])

    def loss(mass, dt):
        m = eqx.tree_at(lambda m: m.mass, model, mass)
        tr = fm.simulate(m, state, t1, ts=ts, adaptive=False, dt0=dt, solver=diffrax.Tsit5(),
                         adjoint=adjoint, outputs=False, max_steps=max_steps)
        return jnp.sum(tr.q[-1] ** 2), tr.num_steps

    return loss


def build(kind: str, model, state, t1: float, max_steps: int):
    """The function to jit for one kind of measurement, and a label of its outputs."""
    if kind == "forward":
        return make_loss(model, state, t1, "checkpoint", max_steps)
    if kind.startswith("grad/"):
        loss = make_loss(model, state, t1, kind.split("/", 1)[1], max_steps)
        return jax.grad(loss, argnums=0, has_aux=True)  # -> (dL/dmass, num_steps)
    if kind == "jvp/forward":
        loss = make_loss(model, state, t1, "forward", max_steps)

        def jvp(mass, dt, v):
            return jax.jvp(lambda m: loss(m, dt)[0], (mass,), (v,))  # -> (L, dL/dmass . v)

        return jvp
    raise ValueError(kind)


# ---------------------------------------------------------------------------------------------
# compile / time / memory helpers
# ---------------------------------------------------------------------------------------------
def memory(compiled) -> dict:
    """All fields of ``compiled.memory_analysis()`` and the derived peak (bytes)."""
    try:
        ma = compiled.memory_analysis()
    except Exception as e:  # noqa: BLE001 - not every backend implements it
        return {"error": f"{type(e).__name__}: {e}"[:300]}
    if ma is None:
        return {"error": "memory_analysis() returned None"}
    out = {f: int(getattr(ma, f)) for f in MEM_FIELDS if hasattr(ma, f)}
    extra = [a for a in dir(ma) if a.endswith("_in_bytes") and a not in out]
    out.update({a: int(getattr(ma, a)) for a in extra})
    out["peak_bytes"] = (out.get("argument_size_in_bytes", 0) + out.get("output_size_in_bytes", 0)
                         + out.get("temp_size_in_bytes", 0) - out.get("alias_size_in_bytes", 0))
    return out


def n_checkpoints(max_steps: int) -> int:
    """The default of ``equinox.internal.checkpointed_while_loop`` (what diffrax's
    ``RecursiveCheckpointAdjoint(checkpoints=None)`` uses)."""
    if max_steps == 1:
        return 1
    return math.floor(-1.5 + math.sqrt(2 * max_steps + 0.25)) + 1


def power_fit(ns, ys) -> dict | None:
    """Least-squares fit of log y = log c + p log n (positive pairs only)."""
    ns, ys = np.asarray(ns, float), np.asarray(ys, float)
    ok = (ns > 0) & (ys > 0)
    f = common.loglog_fit(ns[ok], ys[ok])
    return None if f is None else {"exponent": f[0], "coef": f[1], "points": int(ok.sum()),
                                   "range": [float(ns[ok].min()), float(ns[ok].max())]}


# ---------------------------------------------------------------------------------------------
# sweep
# ---------------------------------------------------------------------------------------------
def run_one(kind, compiled, call_args, args) -> dict:
    out = compiled(*call_args)
    jax.block_until_ready(out)
    t = common.time_calls(common.blocking(compiled, *call_args), args.repeats, args.min_time,
                          args.budget)
    return {"time": t, "value": out}


def sweep(args, save) -> dict:
    model, state = make_problem(args)
    mass0 = jnp.asarray(model.mass)
    rng = np.random.default_rng(0)
    v = rng.normal(size=mass0.shape)
    v = jnp.asarray(v / np.linalg.norm(v))
    steps = sorted(args.steps)
    shared_max = max(steps) + 10
    results = {"rows": {}, "shared": {}, "errors": {}}
    skip: dict[str, str] = {}
    shared_exec: dict[str, tuple] = {}

    def get_compiled(kind, n, max_steps):
        """Compile (or reuse the shared) executable for ``kind`` at ``n`` steps."""
        fargs = (mass0, jnp.asarray(args.t1 / n)) + ((v,) if kind == "jvp/forward" else ())
        shareable = kind in ("forward", "jvp/forward") and not args.per_n_compile
        if shareable and kind in shared_exec:
            return shared_exec[kind][0], fargs, {"shared": True}
        ms = shared_max if shareable else max_steps
        load = os.getloadavg()[0]
        compiled, ct = common.compile_timed(build(kind, model, state, args.t1, ms), *fargs)
        info = {**ct, "max_steps": ms, "loadavg_1min": load, "memory": memory(compiled)}
        if shareable:
            shared_exec[kind] = (compiled, info)
            results["shared"][kind] = info
            return compiled, fargs, {"shared": True, "compiled_here": True}
        return compiled, fargs, info

    for n in steps:
        max_steps = n + 10
        row = {"n_steps": n, "dt": args.t1 / n, "max_steps": max_steps,
               "checkpoints_default": n_checkpoints(max_steps),
               "direct_padded_steps": 16 ** int(math.ceil(math.log(max_steps, 16))),
               "direct_nesting_depth": int(math.ceil(math.log(max_steps, 16)))}
        results["rows"][str(n)] = row
        for kind in KINDS:
            if kind in skip:
                row[kind] = {"skipped": skip[kind]}
                continue
            t0 = time.perf_counter()
            try:
                compiled, fargs, info = get_compiled(kind, n, max_steps)
                peak = info.get("memory", {}).get("peak_bytes", 0) if not info.get("shared") else 0
                if peak > args.max_mem * 1e9:
                    row[kind] = {**info, "skipped_run": f"peak {peak / 1e9:.2f} GB > --max-mem"}
                    skip[kind] = f"peak memory > --max-mem at n_steps={n}"
                    print(f"  n={n:6d} {kind:16s} not run: peak {peak / 1e9:.2f} GB", flush=True)
                    save(results)
                    continue
                res = run_one(kind, compiled, fargs, args)
            except Exception as e:  # noqa: BLE001 - record and carry on
                msg = f"{type(e).__name__}: {e}"
                row[kind] = {"error": msg[:2000], "elapsed_s": time.perf_counter() - t0}
                results["errors"].setdefault(kind, msg[:2000])
                skip[kind] = f"error at n_steps={n} (see errors)"
                print(f"  n={n:6d} {kind:16s} FAILED: {msg.splitlines()[0][:160]}", flush=True)
                save(results)
                continue
            if info.get("shared"):
                info = {**results["shared"][kind], "shared": True,
                        "compiled_here": info.get("compiled_here", False)}
            val = res.pop("value")
            r = {**info, "time": res["time"], "loadavg_1min_after": os.getloadavg()[0]}
            if kind == "forward":
                r["loss"], r["num_steps"] = float(val[0]), int(val[1])
            elif kind.startswith("grad/"):
                r["grad"] = np.asarray(val[0]).tolist()
                r["num_steps"] = int(val[1])
                r["dir_deriv"] = float(jnp.dot(val[0], v))
            else:
                r["loss"], r["dir_deriv"] = float(val[0]), float(val[1])
            row[kind] = r
            fresh = not r.get("shared") or r.get("compiled_here")
            ctxt = f"compile {r['compile_s']:5.1f} s" if fresh else "compile shared"
            mem = r.get("memory", {}).get("peak_bytes")
            print(f"  n={n:6d} {kind:16s} {r['time']['best_s']:.3e} s/call  {ctxt}  "
                  f"peak {mem / 1e6 if mem else float('nan'):8.3f} MB  "
                  f"[{time.perf_counter() - t0:.0f} s, load {os.getloadavg()[0]:.1f}]",
                  flush=True)
            if r["time"]["best_s"] > args.max_call:
                skip[kind] = f"call {r['time']['best_s']:.1f} s > --max-call at n_steps={n}"
            save(results)
        # consistency: directional derivative of each adjoint vs jvp and finite differences
        chk = {}
        fwd = row.get("forward", {})
        if "time" in fwd and not args.no_check:
            fcomp, _, _ = get_compiled("forward", n, max_steps)
            h, dt = args.fd_step, jnp.asarray(args.t1 / n)
            lp = float(fcomp(mass0 + h * v, dt)[0])
            lm = float(fcomp(mass0 - h * v, dt)[0])
            chk["finite_difference"] = (lp - lm) / (2 * h)
        dd = {k: row[k]["dir_deriv"] for k in KINDS if "dir_deriv" in row.get(k, {})}
        chk.update(dd)
        ref = chk.get("jvp/forward", chk.get("finite_difference"))
        if ref is not None:
            chk["rel_diff_vs_jvp_or_fd"] = {k: abs(val - ref) / max(abs(ref), 1e-300)
                                           for k, val in chk.items()
                                           if isinstance(val, float) and k != "jvp/forward"}
        row["check"] = chk
        save(results)
    return results


# ---------------------------------------------------------------------------------------------
# analysis, plot, summary
# ---------------------------------------------------------------------------------------------
def series(rows: dict, kind: str, key: str) -> tuple[np.ndarray, np.ndarray]:
    """(n_steps, value) of one kind, by n_steps: key "time" (best s per call), "peak" or "temp"
    (bytes, memory_analysis)."""
    field = {"time": ("time", "best_s"), "peak": ("memory", "peak_bytes"),
             "temp": ("memory", "temp_size_in_bytes")}[key]
    pts = [(r["n_steps"], r.get(kind, {}).get(field[0], {}).get(field[1])) for r in rows.values()]
    pts = sorted((p for p in pts if p[1] is not None), key=lambda p: p[0])
    return np.asarray([p[0] for p in pts], float), np.asarray([p[1] for p in pts], float)


def excess_fit(ns, ys) -> dict | None:
    """Fit ``y = a + b n^p`` (a >= 0, b > 0): relative least squares, linear in (a, b) for each p
    on a grid. Needs >= 3 distinct n; with exactly 3 it interpolates."""
    ns, ys = np.asarray(ns, float), np.asarray(ys, float)
    if len(np.unique(ns)) < 3 or np.ptp(ys) <= 0:
        return None
    best = None
    for p in np.linspace(0.01, 2.0, 800):
        A = np.stack([np.ones_like(ns), ns ** p], 1) / ys[:, None]
        (a, b), *_ = np.linalg.lstsq(A, np.ones_like(ys), rcond=None)
        if a < 0 or b <= 0:
            continue
        err = float(np.sum((A @ np.array([a, b]) - 1.0) ** 2))
        if best is None or err < best["rel_sq_err"]:
            best = {"exponent": float(p), "a_bytes": float(a), "b_bytes": float(b),
                    "rel_sq_err": err}
    return best


def analyse(results: dict, args) -> dict:
    rows = results["rows"]
    ana = {"ratio_to_forward": {}, "memory_fit": {}, "time_fit": {}}
    for kind in KINDS[1:]:
        rat = {}
        for key, r in rows.items():
            if "time" in r.get(kind, {}) and "time" in r.get("forward", {}):
                rat[key] = r[kind]["time"]["best_s"] / r["forward"]["time"]["best_s"]
        ana["ratio_to_forward"][kind] = rat
    for kind in KINDS:
        ns, peak = series(rows, kind, "peak")
        _, temp = series(rows, kind, "temp")
        fit = {"peak": power_fit(ns, peak), "temp": power_fit(ns, temp),
               "excess_fit": excess_fit(ns, peak)}
        if len(ns) >= 2:
            fit["local_exponent_largest_two"] = float(
                math.log(peak[-1] / peak[-2]) / math.log(ns[-1] / ns[-2]))
            fit["bytes_per_extra_step"] = float((peak[-1] - peak[-2]) / (ns[-1] - ns[-2]))
            if kind == "grad/checkpoint":
                c = [n_checkpoints(int(n) + 10) for n in ns[-2:]]
                fit["checkpoints_default"] = c
                fit["bytes_per_extra_checkpoint"] = float((peak[-1] - peak[-2]) / (c[1] - c[0]))
        if kind in ("forward", "jvp/forward") and not args.per_n_compile:
            fit["note"] = "one shared executable for all n_steps: memory independent of n by construction"
        ana["memory_fit"][kind] = fit
        ns_t, ts = series(rows, kind, "time")
        ana["time_fit"][kind] = power_fit(ns_t, ts)
    target_n = 10_000
    r = ana["ratio_to_forward"]["grad/checkpoint"].get(str(target_n))
    ana["target"] = {"n_steps": target_n, "max_ratio": 5.0, "adjoint": "checkpoint",
                     "ratio": r, "met": (r <= 5.0) if r is not None else None,
                     "note": None if r is not None else f"n_steps={target_n} not run"}
    if args.quick:
        ana["note"] = "quick mode: two n_steps per adjoint, the exponents are two-point slopes"
    return ana


def plot(results: dict, ana: dict, path: Path):
    rows = results["rows"]
    colors = {"forward": "k", "grad/checkpoint": "C0", "grad/direct": "C1",
              "grad/backsolve": "C2", "jvp/forward": "C3"}
    fig, ax = common.figure(1, 3, (17, 5))
    for kind in KINDS:
        ns, ts = series(rows, kind, "time")
        if len(ns):
            ax[0].loglog(ns, ts, "-o", color=colors[kind], label=kind)
    ax[0].set(xlabel="n_steps", ylabel="warm time per call [s]", title="time")
    for kind in KINDS[1:]:
        rat = ana["ratio_to_forward"][kind]
        if rat:
            ns = np.array(sorted(int(k) for k in rat))
            ax[1].loglog(ns, [rat[str(n)] for n in ns], "-o", color=colors[kind], label=kind)
    ax[1].axhline(5.0, ls="--", color="gray", lw=1, label="target 5x (n=1e4)")
    ax[1].set(xlabel="n_steps", ylabel="time / forward time", title="derivative cost / forward")
    for kind in KINDS:
        ns, peak = series(rows, kind, "peak")
        if not len(ns):
            continue
        f = ana["memory_fit"][kind]["peak"]
        lab = kind + (f"  (n^{f['exponent']:.2f})" if f else "")
        ax[2].loglog(ns, peak / 1e6, "-o", color=colors[kind], label=lab)
    ax[2].set(xlabel="n_steps", ylabel="peak bytes (memory_analysis) [MB]",
              title="compiled peak memory")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    errs = results.get("errors", {})
    if errs:
        fig.text(0.01, 0.01, "failed: " + "; ".join(
            f"{k}: {m.splitlines()[0][:90]}" for k, m in errs.items()), fontsize=7)
    fig.suptitle("flexmb chain(4) fixed-step Tsit5: gradient cost and memory vs n_steps")
    common.save_figure(fig, path, rect=(0, 0.03, 1, 1))


def _time_cell(m, rat) -> str:
    if "time" not in m:
        return "error" if "error" in m else "skipped"
    return f"{m['time']['best_s']:.3e}" + (f" ({rat:5.2f}x)" if rat is not None else "         ")


def _peak_cell(m) -> str:
    p = m.get("memory", {}).get("peak_bytes")
    return f"{p / 1e6:.4f}" if p is not None else "-"


def _compile_cell(m) -> str:
    if m.get("shared"):
        return f"{m['compile_s']:.1f} (shared)" if m.get("compiled_here") else "shared"
    if "compile_s" in m:
        return f"{m['compile_s']:.1f}"
    return "error" if "error" in m else "-"


def _exponent_cell(f) -> str:
    e = f["peak"]["exponent"] if f.get("peak") else None
    le = f.get("local_exponent_largest_two")
    return f"{e:.2f} (local {le:.2f})" if e is not None else "-"


def _excess_cell(f) -> str:
    f = f.get("excess_fit")
    return f"{f['exponent']:.2f} (+{f['a_bytes'] / 1e6:.3f} MB)" if f else "-"


def summary(doc: dict) -> str:
    res, ana = doc["results"], doc["analysis"]
    rows = res["rows"]
    ns = sorted(int(k) for k in rows)
    hdr = f"{'n_steps':>8s}" + "".join(f"{k:>24s}" for k in KINDS)
    line = lambda label, cells: label + "".join(f"{c:>24s}" for c in cells)  # noqa: E731
    rat = lambda k, n: ana["ratio_to_forward"].get(k, {}).get(str(n))  # noqa: E731
    lines = ["", "warm time per call [s] (ratio to forward)", hdr]
    lines += [line(f"{n:8d}", [_time_cell(rows[str(n)].get(k, {}), rat(k, n)) for k in KINDS])
              for n in ns]
    lines += ["", "peak memory [MB] (memory_analysis: argument + output + temp - alias)",
              hdr + f"{'':4s}"]
    lines += [line(f"{n:8d}", [_peak_cell(rows[str(n)].get(k, {})) for k in KINDS]) for n in ns]
    lines.append(line(f"{'exponent':>8s}", [_exponent_cell(ana["memory_fit"][k]) for k in KINDS]))
    lines.append(line(f"{'a+b*n^p':>8s}", [_excess_cell(ana["memory_fit"][k]) for k in KINDS]))
    lines += ["", "compile time [s] (trace + lower + XLA compile)", hdr]
    lines += [line(f"{n:8d}", [_compile_cell(rows[str(n)].get(k, {})) for k in KINDS])
              for n in ns]
    lines += ["", "directional derivative check (rel. diff vs jvp/forward, or FD)"]
    for n in ns:
        rd = rows[str(n)].get("check", {}).get("rel_diff_vs_jvp_or_fd", {})
        lines.append(f"{n:8d}  " + "  ".join(f"{k}: {v:.1e}" for k, v in rd.items()))
    t = ana["target"]
    lines.append("")
    if t["ratio"] is not None:
        lines.append(f"target: grad/checkpoint <= 5x forward at n_steps=1e4: ratio "
                     f"{t['ratio']:.2f} -> {'MET' if t['met'] else 'NOT MET'}")
    else:
        lines.append(f"target (n_steps=1e4, <= 5x): {t['note']}")
    for k, m in res.get("errors", {}).items():
        lines.append(f"{k} failed: {m.splitlines()[0][:300]}")
    return "\n".join(lines)


def parse_args(argv=None):
    p = common.parser(__doc__, description=__doc__.split("\n\n")[0], raw=False,
                      quick_help="n_steps 50 and 200 only (~4 min)")
    p.add_argument("--steps", type=int, nargs="+", default=None,
                   help="n_steps values (default 100 1000 10000; quick 50 200)")
    p.add_argument("--t1", type=float, default=2.0, help="simulated horizon [s]")
    p.add_argument("--links", type=int, default=4, help="links of the chain")
    p.add_argument("--repeats", type=int, default=3, help="timing rounds (best is reported)")
    p.add_argument("--min-time", type=float, default=0.2, help="target seconds per round")
    p.add_argument("--budget", type=float, default=60.0,
                   help="seconds per timing measurement before fewer rounds are used")
    p.add_argument("--max-call", type=float, default=120.0,
                   help="skip an adjoint at larger n_steps once one call took longer")
    p.add_argument("--max-mem", type=float, default=6.0,
                   help="do not run an executable whose compiled peak exceeds this many GB")
    p.add_argument("--fd-step", type=float, default=1e-6, help="finite-difference step on mass")
    p.add_argument("--no-check", action="store_true", help="skip the finite-difference check")
    p.add_argument("--per-n-compile", action="store_true",
                   help="compile forward / jvp for every n_steps instead of sharing one")
    args = p.parse_args(argv)
    if args.steps is None:
        args.steps = [50, 200] if args.quick else [100, 1_000, 10_000]
    return args


def main(argv=None):
    args = parse_args(argv)
    jpath, ppath = args.out / "gradients.json", args.out / "gradients.png"
    doc = {"config": common.config(args),
           "machine": common.machine_info(diffrax=diffrax.__version__, equinox=eqx.__version__),
           "results": {}}
    print(f"flexmb gradient benchmark ({'quick' if args.quick else 'full'}), "
          f"{doc['machine']['jax_backend']}, {doc['machine']['cpu_count']} CPUs, "
          f"jax {jax.__version__}, diffrax {diffrax.__version__}; n_steps {args.steps}",
          flush=True)

    def save(results):
        doc["results"] = results
        common.write_json(jpath, doc)

    t0 = time.perf_counter()
    results = sweep(args, save)
    doc["analysis"] = analyse(results, args)
    common.finish(doc, t0, lambda: save(results), lambda: plot(results, doc["analysis"], ppath),
                  summary, (jpath, ppath))
    return doc


if __name__ == "__main__":
    main()
