"""Work–precision diagrams: error of physical outputs against wall time, per solver.

Three scenes, each run by every solver over a sweep of tolerances (adaptive solvers: rtol from
1e-3 to 1e-10, atol = rtol / 100; the fixed-step RK4 of game engines: a sweep of steps), and
compared with a reference run of Dopri8 at rtol = 1e-12 (atol 1e-14):

* ``chain``: a rigid 8-link pendulum (``scenes.chain(8)``) released from 0.5 rad at every
  hinge, 3 s; output: the hinge angles at 21 times.
* ``spin_up``: the spin-up beam of ``experiments/spinup.py`` (10 m, 3 bending + 3 axial shapes,
  nonlinear strain; undamped) over its first seconds; output: the tip deflection at 21 times.
* ``stiff``: the spin-up's beam (3 bending + 3 axial shapes) slewed 0 -> 30 deg by a septic
  rest-to-rest profile in 5 s and held, 8 s, with stiffness-proportional (Rayleigh) damping
  ``C = 1e-4 K`` (the structural model's usual way to damp high modes: the axial shapes are
  overdamped, the first bending one has 0.02 %); output: the tip deflection at 21 times.

The error is ``max_t |y - y_ref| / max_t |y_ref|`` over the output's samples. Wall time is a
warm call of ``fm.simulate`` as a user makes it (``outputs=False``; its compile is reported
apart). For the best two solvers of the stiff scene, the cost of ``jax.grad`` of the final tip
deflection with respect to a scale on the modal stiffness is measured at three tolerances.

    python experiments/work_precision.py            # full run
    python experiments/work_precision.py --quick    # smoke run
"""

from __future__ import annotations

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
from flexmb import scenes as fm_scenes  # noqa: E402

fm.cpu_defaults()

ADAPTIVE = ("tsit5", "dopri5", "dopri8", "bosh3", "heun", "kvaerno5", "kencarp4")
REFERENCE = {"solver": "dopri8", "rtol": 1e-12, "atol": 1e-14}
IMPLICIT_MAX_STEPS = 20_000  # a step of an implicit solver costs 5-50 explicit ones
STIFF_SLEW, STIFF_T, STIFF_T1, STIFF_BETA = np.deg2rad(30.0), 5.0, 8.0, 1e-4
SPIN_W, SPIN_T = 6.0, 15.0


def spin_angle(t):
    ramp = (SPIN_W / SPIN_T) * (t**2 / 2 + (SPIN_T / (2 * np.pi)) ** 2 * (jnp.cos(2 * np.pi * t / SPIN_T) - 1))
    return jnp.where(t <= SPIN_T, ramp, SPIN_W * (t - SPIN_T / 2))


def slew_angle(t):
    """0 -> STIFF_SLEW in STIFF_T: the septic rest-to-rest profile (velocity, acceleration and
    jerk zero at both ends)."""
    s = jnp.clip(t / STIFF_T, 0.0, 1.0)
    return STIFF_SLEW * s**4 * (35 - 84 * s + 70 * s**2 - 20 * s**3)


def scene(name):
    """``(model, state, t1, outputs(model, traj) -> [T, k], description)``."""
    if name == "chain":
        model = fm.compile_scene(fm_scenes.chain(8))
        state = model.state({f"hinge{i}": {"angle": 0.5} for i in range(8)})

        def out(model, tr):
            return np.asarray(tr.q)
        return model, state, 3.0, out, "rigid 8-link chain from 0.5 rad, 3 s; hinge angles"
    if name == "spin_up":
        beam = fm.Beam("beam", 10.0, E=7e10, rho=3000.0, A=4e-4, Iy=2e-7, Iz=2e-7, bending_y=3, axial=3,
                       points={"tip": 10.0})
        hub = fm.Revolute("hub", None, "beam", axis=(0, 0, 1), prescribed={"angle": spin_angle})
        desc = "spin-up beam (3 bending + 3 axial, nonlinear strain); tip deflection"
    else:
        beam = fm.Beam("beam", 10.0, E=7e10, rho=3000.0, A=4e-4, Iy=2e-7, Iz=2e-7, bending_y=3, axial=3,
                       rayleigh=(0.0, STIFF_BETA), points={"tip": 10.0})
        hub = fm.Revolute("hub", None, "beam", axis=(0, 0, 1), prescribed={"angle": slew_angle})
        desc = "slewed beam (3 bending + 3 axial, Rayleigh-damped); tip deflection"
    model = fm.compile_scene(fm.Scene([beam], [hub]))
    tip = model.point_index("tip")

    def out(model, tr):
        d = jax.vmap(lambda q, u, t: fm.deflections(model, fm.State(q, u), t)[0][tip, 1])(tr.q, tr.u, tr.ts)
        return np.asarray(d)[:, None]
    return model, model.state(), STIFF_T1 if name == "stiff" else None, out, desc


def run(model, state, t1, solver, rtol=None, dt=None, max_steps=60_000, warm=True):
    """``(trajectory, first call [s], warm call [s])``; ``warm=False``: the program is already
    compiled (tolerances and steps are traced values), one call, timed as warm."""
    kw = dict(n_save=21, solver=solver, outputs=False, throw=False, max_steps=max_steps)
    if dt is None:
        kw.update(rtol=rtol, atol=rtol / 100)
    else:
        kw.update(adaptive=False, dt0=dt, rtol=1e-3, atol=1e-5)
    t0 = time.perf_counter()
    tr = fm.simulate(model, state, t1, **kw)
    jax.block_until_ready(tr.q)
    first = time.perf_counter() - t0
    if not warm:
        return tr, first, first
    t0 = time.perf_counter()
    tr = fm.simulate(model, state, t1, **kw)
    jax.block_until_ready(tr.q)
    return tr, first, time.perf_counter() - t0


def error(y, ref):
    return float(np.max(np.abs(y - ref)) / np.max(np.abs(ref)))


def sweep(name, t1, tolerances, dts, solvers, rk4=True):
    """One scene: every solver over the tolerances, RK4 over the steps, the reference and what
    ``solver="auto"`` picks at rtol 1e-6."""
    model, state, t_default, out, desc = scene(name)
    t1 = t1 or t_default
    print(f"[{name}] {desc}, t1 = {t1} s", flush=True)
    ref_tr, ref_first, ref_wall = run(model, state, t1, REFERENCE["solver"], REFERENCE["rtol"], max_steps=2_000_000)
    assert int(ref_tr.status) == 0, ref_tr.failure()
    ref = out(model, ref_tr)
    auto = fm.simulate(model, state, t1, n_save=3, outputs=False, rtol=1e-6, atol=1e-8, throw=False)
    rows = []
    for solver in solvers:
        compile_s = None
        for rtol in tolerances:
            tr, first, wall = run(model, state, t1, solver, rtol, warm=compile_s is None,
                                  max_steps=IMPLICIT_MAX_STEPS if solver in ("kvaerno5", "kencarp4") else 60_000)
            compile_s = first - wall if compile_s is None else compile_s
            ok = int(tr.status) == 0
            row = {"solver": solver, "rtol": rtol, "ok": ok, "steps": int(tr.num_steps), "wall_s": wall,
                   "error": error(out(model, tr), ref) if ok else None,
                   "state_error": float(np.max(np.abs(np.asarray(tr.q) - np.asarray(ref_tr.q)))) if ok else None,
                   "failure": None if ok else tr.failure()}
            rows.append(row)
            print(f"  {solver:9s} rtol {rtol:7.0e} steps {row['steps']:7d} wall {wall:8.3f} s "
                  f"error {row['error'] if ok else 'FAILED'}", flush=True)
        rows[-1]["compile_s"] = compile_s
    if rk4:
        compile_s = None
        for dt in dts:
            tr, first, wall = run(model, state, t1, "rk4", dt=dt, warm=compile_s is None,
                                  max_steps=int(np.ceil(t1 / min(dts))) + 10)  # one program for all
            compile_s = first - wall if compile_s is None else compile_s
            ok = int(tr.status) == 0 and bool(np.all(np.isfinite(np.asarray(tr.q))))
            err = error(out(model, tr), ref) if ok else None
            rows.append({"solver": "rk4", "dt": dt, "ok": bool(ok and err is not None and np.isfinite(err)),
                         "steps": int(tr.num_steps), "wall_s": wall, "error": err, "compile_s": compile_s,
                         "failure": None if ok else tr.failure()})
            print(f"  rk4       dt {dt:9.2e} steps {int(tr.num_steps):7d} wall {wall:8.3f} s error {err}", flush=True)
    return {"scene": name, "description": desc, "t1": t1, "reference": dict(REFERENCE, wall_s=ref_wall,
            steps=int(ref_tr.num_steps)), "auto": {"solver": auto.solver, "reason": auto.solver_reason},
            "runs": rows}


def merged(path, new):
    """The scenes of ``path`` with the runs of ``new`` in place of theirs (same scene and
    solver), the rest kept."""
    import json
    old = {sc["scene"]: sc for sc in json.loads(Path(path).read_text())["scenes"]}
    for sc in new:
        base = old.get(sc["scene"])
        if base is None:
            old[sc["scene"]] = sc
            continue
        replaced = {r["solver"] for r in sc["runs"]}
        base["runs"] = [r for r in base["runs"] if r["solver"] not in replaced] + sc["runs"]
        base["auto"] = sc["auto"]
    return [old[k] for k in ("chain", "spin_up", "stiff") if k in old]


def time_to(rows, solver, target):
    """The least wall time of a run of ``solver`` whose error is at most ``target``."""
    t = [r["wall_s"] for r in rows if r["solver"] == solver and r["ok"] and r["error"] is not None
         and r["error"] <= target]
    return min(t) if t else None


def gradient_cost(solvers, tolerances, t1):
    """``jax.grad`` of the stiff scene's final tip deflection w.r.t. a scale on the beam's modal
    stiffness, per solver at each tolerance (one compile per solver: the tolerance is traced),
    against the forward solve; both through the public ``fm.simulate``."""
    model, state, t_default, out, _ = scene("stiff")
    t1 = t1 or t_default
    tip = model.point_index("tip")
    K = fm.body_param(model, "modal_stiffness", "beam")
    rows = []
    for solver in solvers:
        def loss(scale, rtol, solver=solver):
            m = fm.replace_body_param(model, "modal_stiffness", "beam", K * scale)
            tr = fm.simulate(m, state, t1, n_save=2, solver=solver, rtol=rtol, atol=rtol / 100, outputs=False,
                             max_steps=40_000, throw=False)
            return fm.deflections(m, tr.state(-1), tr.ts[-1])[0][tip, 1]
        g, f = jax.jit(jax.grad(loss)), jax.jit(loss)
        for i, rtol in enumerate(tolerances):
            r = jnp.asarray(rtol)
            t0 = time.perf_counter(); jax.block_until_ready(g(1.0, r)); first = time.perf_counter() - t0
            t0 = time.perf_counter(); val = float(g(1.0, r)); wall = time.perf_counter() - t0
            jax.block_until_ready(f(1.0, r))
            t0 = time.perf_counter(); jax.block_until_ready(f(1.0, r)); fwd = time.perf_counter() - t0
            rows.append({"solver": solver, "rtol": rtol, "gradient": val, "gradient_s": wall, "forward_s": fwd,
                         "ratio": wall / fwd, "compile_s": first - wall if i == 0 else None})
            print(f"  grad {solver:9s} rtol {rtol:7.0e} grad {val:.6e} {wall:.3f} s (forward {fwd:.3f} s, "
                  f"x{wall / fwd:.1f})", flush=True)
    return rows


def plot(data, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    scenes = data["scenes"]
    fig, axes = plt.subplots(1, len(scenes), figsize=(5.2 * len(scenes), 4.6), squeeze=False)
    styles = {"tsit5": "o-", "dopri5": "s-", "dopri8": "D-", "bosh3": "^-", "heun": "v-",
              "kvaerno5": "P--", "kencarp4": "X--", "rk4": "k*:"}
    for ax, sc in zip(axes[0], scenes):
        for solver in dict.fromkeys(r["solver"] for r in sc["runs"]):
            # in the order of the sweep (tolerance or step): wall times are noisy, errors are not
            pts = [(r["wall_s"], r["error"]) for r in sorted(
                (r for r in sc["runs"] if r["solver"] == solver), key=lambda r: -r.get("rtol", r.get("dt", 0)))
                if r["ok"] and r["error"] is not None and r["error"] > 0]
            if pts:
                x, y = zip(*pts)
                ax.loglog(x, y, styles.get(solver, "o-"), label=solver, ms=5)
        ax.set_xlabel("wall time of fm.simulate [s]")
        ax.set_ylabel("relative error of the output")
        ax.set_title(f"{sc['scene']}: {sc['description']}", fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    ref = data["reference"]
    fig.suptitle(f"Work-precision (reference: {ref['solver']} at rtol {ref['rtol']:g}; lines in tolerance order; "
                 f"runs over the step cap left out); "
                 f"{data['machine']['cpu_model']}\npython experiments/work_precision.py{' --quick' if data['quick'] else ''}",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    ap = common.parser(__doc__)
    ap.add_argument("--spin-t1", type=float, default=3.0, help="horizon of the spin-up scene [s]")
    ap.add_argument("--scenes", nargs="+", default=None, help="run only these scenes")
    ap.add_argument("--solvers", nargs="+", default=None, help="run only these solvers ('rk4' included)")
    ap.add_argument("--replot", action="store_true", help="redraw the figure from the JSON")
    ap.add_argument("--gradient", action="store_true", help="with --scenes: measure the gradient too")
    ap.add_argument("--merge", action="store_true",
                    help="replace the runs of the given scenes and solvers in the existing JSON, keep the rest")
    args = ap.parse_args()
    if args.replot:
        import json
        plot(json.loads((Path(args.out) / "work_precision.json").read_text()), Path(args.out) / "work_precision.png")
        return
    if args.quick:  # the rigid chain, Tsit5 and RK4 only; reference Tsit5; no gradient
        REFERENCE.update(solver="tsit5", rtol=1e-10, atol=1e-12)
        tolerances, dts = (1e-4, 1e-6), (1e-2,)
        plan = [("chain", 0.5, ("tsit5",))]
    else:
        tolerances = tuple(10.0 ** -k for k in range(3, 11))
        dts = (2e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4, 6.25e-5)
        plan = [("chain", None, ADAPTIVE), ("spin_up", args.spin_t1, ADAPTIVE), ("stiff", None, ADAPTIVE)]
    if args.scenes:
        plan = [p for p in plan if p[0] in args.scenes]
    if args.solvers:
        plan = [(n, t, tuple(s for s in solvers if s in args.solvers)) for n, t, solvers in plan]
    rk4 = not args.solvers or "rk4" in args.solvers
    out = Path(args.out)
    kept_gradient = []
    if args.merge:
        import json
        kept_gradient = json.loads((out / "work_precision.json").read_text()).get("gradient", [])
    scenes = []
    for name, t1, solvers in plan:
        scenes.append(sweep(name, t1, tolerances, dts, solvers, rk4))
        so_far = merged(out / "work_precision.json", scenes) if args.merge else scenes
        common.write_json(out / "work_precision.json", {"quick": args.quick, "partial": True,
                          "reference": REFERENCE, "scenes": so_far, "gradient": kept_gradient,
                          "machine": common.machine_info()})
    if args.merge:
        scenes = merged(out / "work_precision.json", scenes)
    targets = {}
    for sc in scenes:
        implicit = [s for s in ("kencarp4", "kvaerno5") if any(r["solver"] == s for r in sc["runs"])]
        t_exp = time_to(sc["runs"], "tsit5", 1e-6)
        best = min(((time_to(sc["runs"], s, 1e-6), s) for s in implicit if time_to(sc["runs"], s, 1e-6)),
                   default=(None, None))
        targets[sc["scene"]] = {"tsit5_s": t_exp, "best_implicit": best[1], "best_implicit_s": best[0],
                                "speedup": t_exp / best[0] if t_exp and best[0] else None}
        print(f"[{sc['scene']}] to 1e-6: tsit5 {t_exp} s, {best[1]} {best[0]} s", flush=True)
    grads = []
    if not args.quick and (not args.scenes or args.gradient):
        st = targets.get("stiff", {})
        best_two = list(dict.fromkeys([st.get("best_implicit") or "kencarp4", "tsit5"]))
        grads = gradient_cost(best_two, (1e-3, 1e-4, 1e-5), None)
    elif args.merge:
        grads = kept_gradient
    data = {"quick": args.quick, "reference": REFERENCE, "scenes": scenes, "targets_1e-6": targets,
            "gradient": grads, "machine": common.machine_info()}
    common.write_json(out / "work_precision.json", data)
    plot(data, out / "work_precision.png")


if __name__ == "__main__":
    main()
