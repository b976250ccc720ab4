"""Identification of a flexible appendage on a slewing hub (flexmb.identify): solvers compared,
the Jacobian's cost by forward and reverse mode, the fit against the data, recovered against
true parameters, and the bias of a model with too few modes.

Scene: ``scenes.appendage(bending=2)`` (hub of polar inertia 10 kg m^2; a 2 m aluminium strip,
clamped frequencies 0.823 and 5.158 Hz, damping ratios 0.02 and 0.01; a 0.5 kg tip mass),
slewed by ``scenes.slew_torque`` (one sine period of 2 N m over 0.3 s). Data: 3 s at 50 Hz of a
hub gyro (sigma 2e-5 rad/s), the tip position in hub axes (sigma 1 mm) and the curvature at a
root gauge (x = 0.1 m, sigma 2e-4 1/m), synthetic, Gaussian noise (seed 1). Simulation: Tsit5,
rtol = atol = 1e-6. Parameters: the two frequencies, the two damping ratios, the tip mass.

1. Convergence from a start 30 % off on all five (``x0 = truth * [1.3, 0.7, 1.3, 0.7, 1.3]``):
   Levenberg-Marquardt from x0 alone; ``fit(screen=N)`` (N candidates on a grid over the two
   frequencies, residuals only, in one vmap; LM from the best); Adam (learning rate 0.05) and
   L-BFGS from the same best candidate. Each iteration's wall time is recorded
   (``history["time"]``). Whitened RMS against iteration and wall time (compilation included,
   marked). The LM fits here are compiled with XLA's defaults (``compiler_options=None``: the
   unscreened fit's 30 iterations would run about 12 times longer with the cheap settings that
   are ``fid.fit``'s default); the reverse-mode programs (Adam, L-BFGS) with ``fid.FAST_COMPILE``
   (their default compile takes minutes here; part 5 measures both settings for LM).
2. Cost of one Jacobian against the number of parameters p (the first p of the five; with
   ``--p 7`` also the hub inertia and the root's x offset): warm calls of ``fid.jacobian`` by forward mode (p tangents)
   and reverse mode (one cotangent per residual, on a 30-sample gauge-only problem so that it
   can run), the gradient of the loss (one reverse pass) and the primal residual, all compiled
   with ``fid.FAST_COMPILE`` (for their relative costs; LM's default-compiled iteration is
   compared with the primal solve of the full problem at the end).
3. The fit against the data and the fitted parameters with 2-sigma bars.
4. Model-form error: data from ``appendage(bending=4)`` (seed 2) fitted with the 2-mode model.
5. Compile or run: LM from the best candidate compiled with XLA's default options and with
   ``fid.FAST_COMPILE`` (``--part compile`` runs this alone, into an existing JSON).
6. The notebook's fit (``notebooks/fit_modes.ipynb`` at full size: its own cells up to the fit,
   run in ``--notebook-runs`` fresh processes with the persistent cache off): the whole fit's
   seconds, compilation included (``--part notebook`` runs this alone, into an existing JSON).

    python experiments/identify.py            # full run
    python experiments/identify.py --quick    # smoke run (1 mode, 3 parameters, 1 s)
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402

common.float64()
import flexmb as fm  # noqa: E402
import flexmb.identify as fid  # noqa: E402
from flexmb import scenes  # noqa: E402

fm.cpu_defaults()

SLEW = {"torque": 2.0, "duration": 0.3}
SIGMA = {"gyro": 2e-5, "tip": 1e-3, "gauge": 2e-4}
NOISE_FLOOR = 1.05   # "at the noise floor": whitened RMS within 5 % of 1


def measurements(ts, gyro=True, tip=True, gauge=True):
    zero = np.zeros((ts.size, 3))
    out = []
    if gyro:
        out.append(fid.angular_velocity("hub", ts, zero, SIGMA["gyro"]))
    if tip:
        out.append(fid.point("tip", ts, zero, SIGMA["tip"], axes="hub"))
    if gauge:
        out.append(fid.strain("beam", 0.1, ts, zero[:, 0], SIGMA["gauge"], component="curvature_y"))
    return out


def parameters(bending, extra=False):
    ps = [fid.frequency("beam", k) for k in range(bending)] + [fid.damping_ratio("beam", k) for k in range(bending)]
    ps.append(fid.mass("tip"))
    if extra:
        ps += [fid.inertia("hub", "zz"), fid.joint_offset("root", "x")]
    return ps


def problem(model, params, ts, guesses=None, **which):
    if guesses is not None:
        params = [dataclasses.replace(p, guess=float(g)) for p, g in zip(params, guesses)]
    run = fid.Experiment(model.state(), measurements(ts, **which), args=SLEW)
    return fid.Problem(model, params, [run], controls=scenes.slew_torque, rtol=1e-6, atol=1e-6)


def first_at_floor(history):
    rms = np.asarray(history["rms"])
    hit = np.flatnonzero(rms <= NOISE_FLOOR)
    return (int(hit[0]) + 1, float(history["time"][hit[0]])) if hit.size else (None, None)


def record(fit, truth, extra=None):
    se = np.sqrt(np.diag(fit.covariance))
    it, t = first_at_floor(fit.history)
    return {"method": fit.method, "x": fit.x.tolist(), "stderr": se.tolist(), "truth": truth.tolist(),
            "error_in_stderr": ((fit.x - truth) / se).tolist(), "rms": fit.rms, "s2": fit.s2,
            "iterations": fit.iterations, "converged": fit.converged, "stop": fit.stop, "step_se": fit.step_se,
            "history": fit.history,
            "iterations_to_floor": it, "seconds_to_floor": t, "compile_s": fit.history["compile_s"],
            "run_s": fit.history["run_s"], "normalized_rms": fit.normalized_rms, "warnings": list(fit.warnings),
            **(extra or {})}


def convergence(prob, truth, x0, args, doc, save):
    start = fid.Problem(prob.model, [dataclasses.replace(p, guess=float(g)) for p, g in zip(prob.params.parameters, x0)],
                        prob.experiments, controls=scenes.slew_torque, **prob.sim)
    runs = doc["convergence"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fid.IdentifiabilityWarning)
        # every LM fit here is one start with per-iteration times: one compiled program for all
        t = time.perf_counter()
        plain = fid.fit(start, max_iter=args.lm_iter, compiler_options=None)
        runs["lm_from_x0"] = record(plain, truth, {"wall_s": time.perf_counter() - t})
        print(f"LM from x0: rms {plain.rms:.3f} after {plain.iterations} iterations", flush=True)
        t = time.perf_counter()
        screened = fid.fit(start, starts=1, screen=args.screen, max_iter=args.lm_iter, compiler_options=None)
        runs["lm_screened"] = record(screened, truth, {"wall_s": time.perf_counter() - t, "screen": args.screen})
        sc = screened.starts["screened"]
        best = sc["x"][int(np.nanargmin(sc["rms"]))]
        runs["lm_screened"].update(best_candidate=best.tolist(), best_candidate_rms=float(np.nanmin(sc["rms"])),
                                   screen_s=screened.history["screen_s"])
        print(f"screen {args.screen} + LM: rms {screened.rms:.3f}, at the noise floor after "
              f"{runs['lm_screened']['iterations_to_floor']} iterations; {runs['lm_screened']['wall_s']:.0f} s "
              f"(screening {runs['lm_screened']['screen_s']:.0f} s)", flush=True)
        save()
        for method, n in (("lbfgs", args.lbfgs_iter), ("adam", args.adam_iter)):
            if n <= 0:
                continue
            f = fid.fit(start, method=method, starts=best[None], max_iter=n,
                        compiler_options=fid.FAST_COMPILE)
            runs[f"{method}_from_best"] = record(f, truth)
            print(f"{method} from the best candidate: rms {f.rms:.4f} after {f.iterations} iterations, "
                  f"floor at {runs[f'{method}_from_best']['iterations_to_floor']}, compile {f.history['compile_s']:.0f} s, "
                  f"run {f.history['run_s']:.1f} s", flush=True)
            save()
    return screened


def jacobian_cost(model, ts, args, doc, save):
    """Warm seconds of the primal residual, the forward and reverse Jacobians and the gradient."""
    short = np.linspace(ts[-1] / 30, ts[-1], 30)
    every = parameters(args.bending, extra=True)
    for p in args.p:
        params = every[:p]
        prob = problem(model, params, short, gyro=False, tip=False)
        x = jnp.asarray(prob.guess)
        data = prob.data
        row = {"p": p, "names": list(prob.names), "m": prob.n_data}
        calls = {
            "primal": jax.jit(lambda x_: prob.residual_x(x_, data, "checkpoint")),
            "jac_forward": jax.jit(jax.jacfwd(lambda x_: prob.residual_x(x_, data, "forward"))),
            "jac_reverse": jax.jit(jax.jacrev(lambda x_: prob.residual_x(x_, data, "checkpoint"))),
            "gradient": jax.jit(jax.grad(lambda x_: 0.5 * jnp.sum(prob.residual_x(x_, data, "checkpoint") ** 2))),
        }
        out = {}
        for name, f in calls.items():
            lowered = f.lower(x)
            t = time.perf_counter()
            compiled = lowered.compile(fid.FAST_COMPILE)
            stages = {"compile_s": time.perf_counter() - t, "compiler_options": "FAST_COMPILE"}
            timing = common.time_calls(common.blocking(compiled, x), repeats=args.repeats, min_time=0.2, budget=10)
            row[name] = {**stages, **timing}
            out[name] = np.asarray(compiled(x))
        row["forward_vs_reverse_max_abs"] = float(np.max(np.abs(out["jac_forward"] - out["jac_reverse"])))
        row["forward_vs_reverse_rel"] = row["forward_vs_reverse_max_abs"] / float(np.max(np.abs(out["jac_forward"])))
        doc["jacobian_cost"].append(row)
        print(f"p={p}: primal {row['primal']['best_s'] * 1e3:.1f} ms, forward Jacobian "
              f"{row['jac_forward']['best_s'] * 1e3:.1f} ms, reverse Jacobian {row['jac_reverse']['best_s'] * 1e3:.1f} ms "
              f"(m = {prob.n_data}), gradient {row['gradient']['best_s'] * 1e3:.1f} ms; forward vs reverse "
              f"{row['forward_vs_reverse_rel']:.1e}", flush=True)
        save()


def compile_options(prob, doc, args, save):
    """LM from the best screened candidate, compiled with XLA's default and with
    ``fid.FAST_COMPILE`` options: compile and run seconds of each, in one run."""
    best = np.asarray(doc["convergence"]["lm_screened"]["best_candidate"])
    start = fid.Problem(prob.model, [dataclasses.replace(p, guess=float(g)) for p, g in zip(prob.params.parameters, best)],
                        prob.experiments, controls=scenes.slew_torque, **prob.sim)
    rows = {}
    for name, opts in (("default", None), ("fast_compile", fid.FAST_COMPILE)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", fid.IdentifiabilityWarning)
            f = fid.fit(start, max_iter=args.lm_iter, compiler_options=opts)
        rows[name] = {"compile_s": f.history["compile_s"], "run_s": f.history["run_s"], "iterations": f.iterations,
                      "rms": f.rms, "x": f.x.tolist(), "options": opts}
        print(f"LM compiled with {name}: compile {f.history['compile_s']:.0f} s, run {f.history['run_s']:.2f} s "
              f"({f.iterations} iterations)", flush=True)
    rows["same_fit_max_rel"] = float(np.max(np.abs(np.asarray(rows["default"]["x"]) / np.asarray(rows["fast_compile"]["x"]) - 1)))
    doc["compile_options"] = rows
    save()


NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "fit_modes.ipynb"
#: printed by the child after the notebook's fit cell
NOTEBOOK_TRAILER = """
import json as _json
print("NOTEBOOK_FIT " + _json.dumps({
    "whole_s": time.perf_counter() - t, "compile_s": result.history["compile_s"],
    "screen_s": result.history.get("screen_s", 0.0), "run_s": result.history["run_s"],
    "iterations": result.iterations, "stop": result.stop, "step_se": result.step_se, "rms": result.rms,
    "x": result.x.tolist(), "truth": true.tolist(),
    "error_in_stderr": ((result.x - true) / np.sqrt(np.diag(result.covariance))).tolist()}))
"""


def notebook_fit(doc, args, save):
    """The notebook's own code cells up to its fit (full size), each run in a fresh process
    with the persistent compilation cache off: what a user waits for the first time."""
    cells = ["".join(c["source"]) for c in json.loads(NOTEBOOK.read_text())["cells"] if c["cell_type"] == "code"]
    k = next(i for i, c in enumerate(cells) if "fid.fit(" in c)
    code = "import matplotlib\nmatplotlib.use('Agg')\n" + "\n".join(cells[:k + 1]) + NOTEBOOK_TRAILER
    env = {**os.environ, "FLEXMB_COMPILE_CACHE": "off"}
    env.pop("FLEXMB_NOTEBOOK_SMALL", None)
    runs = []
    for _ in range(args.notebook_runs):
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=1800)
        line = [ln for ln in out.stdout.splitlines() if ln.startswith("NOTEBOOK_FIT ")]
        if out.returncode or not line:
            raise RuntimeError(f"the notebook's fit failed:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}")
        runs.append(json.loads(line[-1][len("NOTEBOOK_FIT "):]))
        r = runs[-1]
        print(f"notebook fit: {r['whole_s']:.1f} s (compile {r['compile_s']:.1f}, screening {r['screen_s']:.1f}, "
              f"iterations {r['run_s']:.1f}; {r['iterations']} iterations, {r['stop']}, "
              f"step {r['step_se']:.2f} standard errors)", flush=True)
    doc["notebook_fit"] = {"runs": runs, "best_whole_s": min(r["whole_s"] for r in runs),
                           "machine": common.machine_info()}
    save()


def main():
    p = common.parser(__doc__)
    p.add_argument("--part", choices=("all", "compile", "notebook"), default="all",
                   help="compile / notebook: only that part, added to an existing identify.json")
    p.add_argument("--notebook-runs", type=int, default=2, help="fresh processes of the notebook's fit (quick: 0)")
    p.add_argument("--screen", type=int, default=None, help="screened candidates (default 256; quick 16)")
    p.add_argument("--lm-iter", type=int, default=30)
    p.add_argument("--adam-iter", type=int, default=None, help="Adam iterations (default 200; quick 0)")
    p.add_argument("--lbfgs-iter", type=int, default=None, help="L-BFGS iterations (default 25; quick 0)")
    p.add_argument("--p", type=int, nargs="*", default=None,
                   help="parameter counts of the Jacobian costs (default 1 5; quick 1; none: skip)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--no-model-form", action="store_true")
    args = p.parse_args()
    q = args.quick
    args.bending = 1 if q else 2
    args.screen = args.screen or (8 if q else 256)
    args.adam_iter = (0 if q else 200) if args.adam_iter is None else args.adam_iter
    args.lbfgs_iter = (0 if q else 25) if args.lbfgs_iter is None else args.lbfgs_iter
    args.p = ([1] if q else [1, 5]) if args.p is None else args.p
    if q:
        args.lm_iter, args.repeats, args.no_model_form = 8, 1, True
    t1, n = (1.0, 50) if q else (3.0, 150)
    ts = np.linspace(t1 / n, t1, n)
    t_start = time.perf_counter()
    model = fm.compile_scene(scenes.appendage(bending=args.bending))
    params = parameters(args.bending)
    base = problem(model, params, ts)
    truth = base.guess
    off = np.concatenate([np.where(np.arange(args.bending) % 2 == 0, 1.3, 0.7),
                          np.where(np.arange(args.bending) % 2 == 0, 1.3, 0.7), [1.3]])
    x0 = truth * off
    doc = {"config": common.config(args), "machine": common.machine_info(),
           "scene": f"scenes.appendage(bending={args.bending}); slew {SLEW}; {n} samples over {t1} s; sigma {SIGMA}",
           "parameters": list(base.names), "truth": truth.tolist(), "x0": x0.tolist(), "noise_floor": NOISE_FLOOR,
           "convergence": {}, "jacobian_cost": [], "fit": {}, "model_form": {}}
    save = lambda: common.write_json(args.out / "identify.json", doc)  # noqa: E731
    if args.part in ("compile", "notebook"):
        old = json.loads((args.out / "identify.json").read_text())
        doc = {**old, f"{args.part}_config": common.config(args), f"{args.part}_machine": common.machine_info()}
        save = lambda: common.write_json(args.out / "identify.json", doc)  # noqa: E731
        if args.part == "compile":
            prob = base.with_data(base.synthetic_data(truth, seed=1))
            compile_options(prob, doc, args, save)
            draw(doc, args.out)
        else:
            notebook_fit(doc, args, save)
        return
    t = time.perf_counter()
    data = base.synthetic_data(truth, seed=1)
    doc["data_s"] = time.perf_counter() - t
    prob = base.with_data(data)
    screened = convergence(prob, truth, x0, args, doc, save)
    pred = prob.predict(screened.x)[0]
    clean = prob.predict(truth)[0]
    doc["fit"] = {"ts": ts.tolist(), "gyro_data": np.asarray(data[0][0][0][:, 2]).tolist(),
                  "gyro_fit": pred["hub.angular_velocity"][:, 2].tolist(),
                  "gauge_data": np.asarray(data[0][2][0]).tolist(),
                  "gauge_fit": pred["beam.strain[curvature_y@0.1]"].tolist(),
                  "gauge_truth": clean["beam.strain[curvature_y@0.1]"].tolist()}
    save()
    if not args.no_model_form:
        rich = fm.compile_scene(scenes.appendage(bending=4))
        rp = problem(rich, parameters(2), ts)
        with warnings.catch_warnings(record=True):
            warnings.simplefilter("always", fid.IdentifiabilityWarning)
            mf = fid.fit(prob.with_data(rp.synthetic_data(truth, seed=2)), max_iter=args.lm_iter)
        doc["model_form"] = record(mf, truth, {"relative_bias": (mf.x / truth - 1).tolist()})
        print("model form (4-mode data, 2-mode fit): s^2 = %.3f, bias %s %%, in standard errors %s" % (
            mf.s2, np.round(100 * (mf.x / truth - 1), 2).tolist(),
            np.round(doc["model_form"]["error_in_stderr"], 1).tolist()), flush=True)
        save()
    jacobian_cost(model, ts, args, doc, save)
    # one LM iteration against one primal residual (simulation + sensors) of the same problem
    # (the target: <= p + 2 of them)
    primal = jax.jit(lambda x_: prob.residual_x(x_, prob.data, "checkpoint"))
    compiled, _ = common.compile_timed(primal, jnp.asarray(truth))
    doc["primal"] = common.time_calls(common.blocking(compiled, jnp.asarray(truth)), repeats=args.repeats,
                                      min_time=0.2, budget=10)
    lm = doc["convergence"].get("lm_screened")
    if lm:
        doc["lm_iteration_s"] = lm["run_s"] / lm["iterations"]
        doc["lm_iteration_in_primal_solves"] = doc["lm_iteration_s"] / doc["primal"]["best_s"]
        print(f"one LM iteration {doc['lm_iteration_s'] * 1e3:.0f} ms = {doc['lm_iteration_in_primal_solves']:.2f} "
              f"primal residuals ({doc['primal']['best_s'] * 1e3:.1f} ms; p = {len(truth)})", flush=True)
    if not q:
        compile_options(prob, doc, args, save)
    if args.notebook_runs and not q:
        notebook_fit(doc, args, save)
    common.finish(doc, t_start, save, lambda: draw(doc, args.out), summary,
                  [args.out / "identify.json", args.out / "identify.png"])


def summary(doc):
    lines = ["method                 iterations  to floor  seconds to floor (compile incl.)  final rms"]
    for k, r in doc["convergence"].items():
        lines.append(f"{k:<22} {r['iterations']:10d}  {str(r['iterations_to_floor']):>8}  "
                     f"{str(None if r['seconds_to_floor'] is None else round(r['seconds_to_floor'], 1)):>32}  {r['rms']:.4f}")
    for r in doc.get("notebook_fit", {}).get("runs", []):
        lines.append(f"notebook fit: {r['whole_s']:.1f} s (compile {r['compile_s']:.1f} s, screening "
                     f"{r['screen_s']:.1f} s, iterations {r['run_s']:.1f} s; {r['iterations']} iterations)")
    for r in doc["jacobian_cost"]:
        lines.append(f"p={r['p']}: forward {r['jac_forward']['best_s'] * 1e3:.1f} ms, reverse "
                     f"{r['jac_reverse']['best_s'] * 1e3:.1f} ms, gradient {r['gradient']['best_s'] * 1e3:.1f} ms, "
                     f"primal {r['primal']['best_s'] * 1e3:.1f} ms")
    return "\n".join(lines)


def draw(doc, out):
    fig, ax = common.figure(2, 3, (16, 8.5))
    styles = {"lm_from_x0": ("LM from x0 (30 % off)", "C3", ":"),
              "lm_screened": ("LM from the best screened candidate", "C0", "-"),
              "lbfgs_from_best": ("L-BFGS (reverse, FAST_COMPILE), same start", "C2", "-"),
              "adam_from_best": ("Adam (reverse, FAST_COMPILE), same start", "C1", "-")}
    for k, r in doc["convergence"].items():
        label, c, ls = styles.get(k, (k, "k", "-"))
        rms = np.asarray(r["history"]["rms"])
        ax[0, 0].semilogy(np.arange(1, rms.size + 1), rms, ls, color=c, label=label)
        ax[0, 1].semilogy(r["history"]["time"], rms, ls, color=c, label=label)
        ax[0, 1].axvline(r["compile_s"], color=c, lw=0.6, alpha=0.5)
    for a in ax[0, :2]:
        a.axhline(1.0, color="k", lw=0.8)
        a.set_ylabel("whitened residual RMS (1 = noise)")
    ax[0, 0].set_xlabel("iteration")
    ax[0, 1].set_xlabel("wall time since the fit's start, s (vertical lines: compile done)")
    ax[0, 1].set_xscale("log")
    ax[0, 0].set_title("convergence from 30 % off")
    rows = doc["jacobian_cost"]
    if rows:
        ps = [r["p"] for r in rows]
        for key, label in (("jac_forward", "Jacobian, forward (p tangents)"),
                           ("jac_reverse", f"Jacobian, reverse (m = {rows[0]['m']} cotangents)"),
                           ("gradient", "gradient of the loss (reverse)"), ("primal", "residual (primal)")):
            ax[0, 2].plot(ps, [r[key]["best_s"] * 1e3 for r in rows], "o-", label=label)
        ax[0, 2].set_xlabel("parameters p")
        ax[0, 2].set_ylabel("warm call, ms")
        ax[0, 2].set_yscale("log")
        top = max(r[k]["best_s"] for r in rows for k in ("jac_forward", "jac_reverse", "gradient", "primal")) * 1e3
        ax[0, 2].set_ylim(top=top * 30)
        ax[0, 2].set_title("cost of derivatives (gauge-only problem, FAST_COMPILE)")
    f = doc["fit"]
    if f:
        ax[1, 0].plot(f["ts"], f["gyro_data"], ".", ms=3, color="0.5", label="gyro data")
        ax[1, 0].plot(f["ts"], f["gyro_fit"], "C0", label="fitted model")
        ax[1, 0].set_xlabel("t, s")
        ax[1, 0].set_ylabel("hub rate, rad/s")
        ax[1, 1].plot(f["ts"], f["gauge_data"], ".", ms=3, color="0.5", label="gauge data")
        ax[1, 1].plot(f["ts"], f["gauge_fit"], "C0", label="fitted model")
        ax[1, 1].set_xlabel("t, s")
        ax[1, 1].set_ylabel("root curvature, 1/m")
        ax[1, 0].set_title("the fit against the data")
    names = doc["parameters"]
    for k, (key, label, c) in enumerate((("lm_screened", "fit (2-mode data)", "C0"),)):
        r = doc["convergence"].get(key)
        if r:
            truth = np.asarray(r["truth"])
            ax[1, 2].errorbar(np.arange(len(names)) - 0.1, np.asarray(r["x"]) / truth - 1,
                              yerr=2 * np.asarray(r["stderr"]) / truth, fmt="o", color=c, capsize=3, label=label)
    mf = doc.get("model_form")
    if mf:
        truth = np.asarray(mf["truth"])
        ax[1, 2].errorbar(np.arange(len(names)) + 0.1, np.asarray(mf["x"]) / truth - 1,
                          yerr=2 * np.asarray(mf["stderr"]) / truth, fmt="s", color="C3", capsize=3,
                          label=f"4-mode data, 2-mode fit (s^2 = {mf['s2']:.2f})")
    ax[1, 2].axhline(0, color="k", lw=0.8)
    ax[1, 2].set_xticks(range(len(names)), [n.replace("beam.", "").replace("damping_ratio", "zeta") for n in names],
                        rotation=20, fontsize=8)
    ax[1, 2].set_ylabel("fitted / true - 1 (bars: 2 sigma)")
    ax[1, 2].set_title("recovered against true")
    fig.suptitle(f"flexmb.identify: {doc['scene']}\n{doc['machine'].get('cpu_model', '')}", fontsize=9)
    common.save_figure(fig, out / "identify.png", legend_fontsize=7, rect=(0, 0, 1, 0.95))


if __name__ == "__main__":
    main()
