"""Where the wait for a first result goes: trace, lower and XLA-compile seconds and the size of
each traced program, for the calls users make, on the scenes of ``flexmb.scenes``.

Part 1, **programs** (one process): for each scene and call, the call is jitted as a user would
(the model passed as an argument, as the public functions do) and staged by hand, timing each
stage (``jax.jit(...).trace``, ``.lower``, ``.compile``) and counting the jaxpr equations (sub-
jaxprs included) and the instructions of the optimised HLO. Calls:

* ``forward_dynamics``: ``fm.forward_dynamics(model, state)``;
* ``simulate``: ``fm.simulate(model, state, 1.0, n_save=11)`` (outputs and audit on, the default);
* ``simulate_no_outputs``: the same with ``outputs=False``;
* ``gradient``: ``jax.grad`` of a scalar of the final state of ``simulate(..., outputs=False)``
  with respect to a scale on a parameter (``modal_stiffness`` of the first flexible body, else
  a mass), reverse mode (checkpointed adjoint);
* ``dense_forward_dynamics``: the dense reference.

Scenes: ``chain(32)``, ``random_tree(32, seed=0)``, ``hub_beam(3, 3)`` (3 bending + 3 axial
shapes on a hub spun up as 0.5 t^2), ``beam_chain()`` (rod, beam, rod, beam) and ``four_bar()``.

Part 2, **first result** (fresh processes, ``--first``): the wall time from the call to its result
(compile and run) in a new process, as a user meets it, for the three cases of issue 23 (a
random 32-body tree simulated 1 s with 11 saved times; the hub beam simulated 1 s; the gradient
of the hub beam's final tip deflection w.r.t. a modal-stiffness scale), each run twice against
one fresh persistent compilation cache (``fm.compile_cache``): the first process fills it, the
second reads it.

Part 3, **XLA options** (``--options``): run time and compile time of ``simulate`` for the scenes,
each in a fresh process with XLA's default LLVM settings and with the cheaper ones
(``--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true``).

    python experiments/compile_time.py [--quick] [--first] [--options]

Writes ``experiments/results/compile_time.json`` and ``compile_time.png``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402

SCENES = ("chain32", "tree32", "hub_beam", "beam_chain", "four_bar")
QUICK_SCENES = ("chain4",)
CALLS = ("forward_dynamics", "simulate", "simulate_no_outputs", "gradient", "dense_forward_dynamics")
QUICK_CALLS = ("forward_dynamics", "simulate_no_outputs")
CHEAP_LLVM = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
XLA_DEFAULT_LLVM = "--xla_backend_optimization_level=3 --xla_llvm_disable_expensive_passes=false"
FIRST_CASES = ("tree32_simulate", "hub_beam_simulate", "hub_beam_gradient")


def scene(name):
    from flexmb import scenes

    return {"chain32": lambda: scenes.chain(32), "chain4": lambda: scenes.chain(4),
            "tree32": lambda: scenes.random_tree(32, seed=0),
            "hub_beam": lambda: scenes.hub_beam(3, 3), "hub_beam_1": lambda: scenes.hub_beam(1, 1),
            "beam_chain": lambda: scenes.beam_chain(), "four_bar": lambda: scenes.four_bar()}[name]()


def flexible_bodies(sc) -> list:
    import flexmb as fm

    return [b.name for b in sc.bodies if isinstance(b, (fm.Beam, fm.Plate, fm.ModalBody, fm.Tether))]


def initial_state(model, sc):
    """A state away from the equilibrium: random joint angles and rates (scale 0.05) for a rigid
    scene, the undeformed state for a flexible one, and an assembled one for a closed loop."""
    import flexmb as fm
    from flexmb import scenes

    if sc.cuts:  # the four-bar of scenes.four_bar(), near its assembly at crank angle 0
        return fm.assemble(model, model.state(q={"j_coupler": {"angle": 0.95}, "j_rocker": {"angle": 1.7}}))
    if flexible_bodies(sc):
        return model.state()
    return scenes.random_state(model, 0, scale=0.05)


def loss_parts(model, sc):
    """(field, body) of the parameter scaled by the gradient, and the scalar of the final state."""
    import jax.numpy as jnp
    import flexmb as fm

    flex = flexible_bodies(sc)
    if flex:
        field, body = "modal_stiffness", flex[0]
        tip = model.point_index("tip") if "tip" in model.point_names else None

        def scalar(m, q, u, t):
            if tip is None:
                return jnp.sum(q**2)
            return fm.deflections(m, fm.State(q, u), t)[0][tip, 1]
    else:
        field, body = "mass", model.body_names[-1]

        def scalar(m, q, u, t):
            return jnp.sum(q**2)
    return field, body, scalar


def call_fn(name, model, sc, t1=1.0, n_save=11):
    """A function of (model, q, u) for call ``name``, and its arguments."""
    import jax
    import flexmb as fm

    st = initial_state(model, sc)
    if name == "forward_dynamics":
        fn = lambda m, q, u: fm.forward_dynamics(m, fm.State(q, u))  # noqa: E731
    elif name == "dense_forward_dynamics":
        fn = lambda m, q, u: fm.dense_forward_dynamics(m, fm.State(q, u))  # noqa: E731
    elif name in ("simulate", "simulate_no_outputs"):
        outputs = name == "simulate"
        fn = lambda m, q, u: fm.simulate(m, fm.State(q, u), t1, n_save=n_save, outputs=outputs)  # noqa: E731
    elif name == "gradient":
        field, body, scalar = loss_parts(model, sc)
        base = fm.body_param(model, field, body)

        def loss(scale, m, q, u):
            m2 = fm.replace_body_param(m, field, body, base * scale)
            tr = fm.simulate(m2, fm.State(q, u), t1, n_save=2, outputs=False, audit=False)
            return scalar(m2, tr.q[-1], tr.u[-1], tr.ts[-1])

        g = jax.grad(loss)
        fn = lambda m, q, u: g(jax.numpy.asarray(1.0), m, q, u)  # noqa: E731
    else:
        raise ValueError(name)
    return fn, (model, st.q, st.u)


def count_eqns(jaxpr) -> int:
    """Equations of a jaxpr, those of its sub-jaxprs (loops, conditionals, calls) included."""
    n = 0
    for eqn in jaxpr.eqns:
        n += 1
        for p in eqn.params.values():
            for sub in p if isinstance(p, (tuple, list)) else (p,):
                if hasattr(sub, "eqns"):
                    n += count_eqns(sub)
                elif hasattr(sub, "jaxpr") and hasattr(sub.jaxpr, "eqns"):
                    n += count_eqns(sub.jaxpr)
    return n


def hlo_instructions(text: str) -> int:
    return sum(1 for line in text.splitlines() if " = " in line and not line.lstrip().startswith(("HloModule", "//")))


def measure_program(scene_name, call, repeats_run=True):
    import jax

    import flexmb as fm

    sc = scene(scene_name)
    model = fm.compile_scene(sc)
    fn, args = call_fn(call, model, sc)
    jf = jax.jit(fn)
    t0 = time.perf_counter()
    traced = jf.trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    rec = {"scene": scene_name, "call": call, "nq": model.nq,
           "trace_s": t1 - t0, "lower_s": t2 - t1, "xla_s": t3 - t2, "compile_s": t3 - t0,
           "jaxpr_eqns": count_eqns(traced.jaxpr.jaxpr),
           "stablehlo_ops": hlo_instructions(lowered.as_text()),
           "hlo_instructions": hlo_instructions(compiled.as_text())}
    if repeats_run:
        t4 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        rec["run_s"] = time.perf_counter() - t4
    return rec


# ---- part 2: first result in fresh processes --------------------------------------------------
def first_result(case: str) -> dict:
    """In this (fresh) process: seconds from the call to its result, as a user makes it."""
    import jax
    import jax.numpy as jnp

    import flexmb as fm

    t_import = time.perf_counter()
    if case == "tree32_simulate":
        sc = scene("tree32")
        model = fm.compile_scene(sc)
        st = initial_state(model, sc)
        t0 = time.perf_counter()
        tr = fm.simulate(model, st, 1.0, n_save=11)
        jax.block_until_ready(tr.q)
    elif case.startswith("hub_beam"):
        model = fm.compile_scene(scene("hub_beam"))
        st = model.state()
        t0 = time.perf_counter()
        if case == "hub_beam_simulate":
            tr = fm.simulate(model, st, 1.0, n_save=11)
            jax.block_until_ready(tr.q)
        else:
            tip = model.point_index("tip")
            K = fm.body_param(model, "modal_stiffness", "beam")

            def loss(scale):
                m = fm.replace_body_param(model, "modal_stiffness", "beam", K * scale)
                tr = fm.simulate(m, st, 1.0, n_save=2, outputs=False, audit=False)
                return fm.deflections(m, fm.State(tr.q[-1], tr.u[-1]), tr.ts[-1])[0][tip, 1]

            jax.block_until_ready(jax.grad(loss)(jnp.asarray(1.0)))
    else:
        raise ValueError(case)
    return {"case": case, "first_result_s": time.perf_counter() - t0, "setup_s": t0 - t_import}


def run_first(case: str, cache: str | None, env_extra=None) -> dict:
    env = dict(os.environ, **(env_extra or {}))
    env.pop("FLEXMB_COMPILE_CACHE", None)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child-first", case]
    if cache:
        cmd += ["--child-cache", cache]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=3600)
    wall = time.perf_counter() - t0
    if out.returncode:
        return {"case": case, "error": out.stderr[-800:], "process_s": wall}
    rec = json.loads(out.stdout.strip().splitlines()[-1])
    rec["process_s"] = wall
    return rec


# ---- part 3: XLA options ---------------------------------------------------------------------
def options_child(scene_name: str) -> dict:
    import jax

    import flexmb as fm

    sc = scene(scene_name)
    model = fm.compile_scene(sc)
    st = initial_state(model, sc)
    t0 = time.perf_counter()
    jax.block_until_ready(fm.simulate(model, st, 1.0, n_save=11, outputs=False).q)
    first = time.perf_counter() - t0
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        jax.block_until_ready(fm.simulate(model, st, 1.0, n_save=11, outputs=False).q)
        runs.append(time.perf_counter() - t0)
    return {"scene": scene_name, "first_s": first, "run_s": min(runs), "runs_s": runs}


def run_options(scene_name: str, cheap: bool) -> dict:
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "")
    for f in CHEAP_LLVM.split() + XLA_DEFAULT_LLVM.split():  # (the test suite's conftest sets them)
        flags = flags.replace(f, "")
    # both spelled out: flexmb.cpu_defaults leaves an option already in XLA_FLAGS alone
    env["XLA_FLAGS"] = (flags + " " + (CHEAP_LLVM if cheap else XLA_DEFAULT_LLVM)).strip()
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child-options", scene_name],
                         capture_output=True, text=True, env=env, timeout=3600)
    if out.returncode:
        return {"scene": scene_name, "cheap": cheap, "error": out.stderr[-800:]}
    rec = json.loads(out.stdout.strip().splitlines()[-1])
    rec["cheap"] = cheap
    return rec


def main() -> None:
    p = common.parser(__doc__)
    p.add_argument("--scenes", nargs="*", default=None)
    p.add_argument("--calls", nargs="*", default=None)
    p.add_argument("--first", action="store_true", help="part 2: first result in fresh processes")
    p.add_argument("--options", action="store_true", help="part 3: XLA's LLVM options")
    p.add_argument("--skip-programs", action="store_true", help="leave out part 1")
    p.add_argument("--child-first", default=None, help=argparse_hidden())
    p.add_argument("--child-cache", default=None, help=argparse_hidden())
    p.add_argument("--child-options", default=None, help=argparse_hidden())
    args = p.parse_args()
    common.float64()
    import flexmb as fm

    if args.child_first:
        if args.child_cache:
            fm.compile_cache(args.child_cache)
        fm.cpu_defaults()
        print(json.dumps(first_result(args.child_first)))
        return
    if args.child_options:
        fm.cpu_defaults()
        print(json.dumps(options_child(args.child_options)))
        return

    fm.cpu_defaults()
    t_start = time.perf_counter()
    scenes_ = args.scenes or (QUICK_SCENES if args.quick else SCENES)
    calls = args.calls or (QUICK_CALLS if args.quick else CALLS)
    doc = {"config": common.config(args), "machine": common.machine_info(), "programs": []}
    path = args.out / "compile_time.json"
    save = lambda: common.write_json(path, doc)  # noqa: E731
    for sc in () if args.skip_programs else scenes_:
        for call in calls:
            try:
                rec = measure_program(sc, call)
            except Exception as e:  # noqa: BLE001 - record and go on
                rec = {"scene": sc, "call": call, "error": f"{type(e).__name__}: {e}"[:500]}
            doc["programs"].append(rec)
            print(json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in rec.items()}), flush=True)
            save()
            import jax

            jax.clear_caches()
    if args.first or args.quick:
        cases = ("tree32_simulate",) if args.quick else FIRST_CASES
        doc["first_result"] = []
        for case in cases:
            if args.quick:
                doc["first_result"].append({"case": case, "skipped": "quick run"})
                continue
            with tempfile.TemporaryDirectory() as cache:
                for run in ("cold", "cached"):
                    rec = run_first(case, cache)
                    rec["run"] = run
                    doc["first_result"].append(rec)
                    print(json.dumps(rec), flush=True)
                    save()
            rec = run_first(case, None)
            rec["run"] = "no cache"
            doc["first_result"].append(rec)
            print(json.dumps(rec), flush=True)
            save()
    if args.options:
        doc["options"] = []
        for sc in ("tree32", "hub_beam", "beam_chain", "four_bar", "chain32"):
            for cheap in (False, True):
                rec = run_options(sc, cheap)
                doc["options"].append(rec)
                print(json.dumps(rec), flush=True)
                save()

    common.finish(doc, t_start, save, lambda: draw(doc, args.out / "compile_time.png"), summary,
                  [path, args.out / "compile_time.png"])


def argparse_hidden():
    import argparse

    return argparse.SUPPRESS


def summary(doc) -> str:
    lines = ["scene        call                    trace   lower     xla  eqns    hlo"]
    for r in doc["programs"]:
        if "error" in r:
            lines.append(f"{r['scene']:12s} {r['call']:22s} error: {r['error'][:80]}")
            continue
        lines.append(f"{r['scene']:12s} {r['call']:22s} {r['trace_s']:6.1f}s {r['lower_s']:6.1f}s "
                     f"{r['xla_s']:6.1f}s {r['jaxpr_eqns']:6d} {r['hlo_instructions']:6d}")
    for r in doc.get("first_result", []):
        if "first_result_s" in r:
            lines.append(f"first result {r['case']} ({r['run']}): {r['first_result_s']:.1f} s")
    for r in doc.get("options", []):
        if "run_s" in r:
            lines.append(f"options {r['scene']} cheap={r['cheap']}: first {r['first_s']:.1f} s, run {r['run_s'] * 1e3:.1f} ms")
    return "\n".join(lines)


def draw(doc, path):
    import numpy as np

    fig, ax = common.figure(1, 1, (9, 4.5))
    progs = [r for r in doc["programs"] if "error" not in r]
    labels = [f"{r['scene']}\n{r['call'].replace('_', ' ')}" for r in progs]
    x = np.arange(len(progs))
    bottom = np.zeros(len(progs))
    for key, color in (("trace_s", "C0"), ("lower_s", "C1"), ("xla_s", "C2")):
        v = np.array([r[key] for r in progs])
        ax.bar(x, v, bottom=bottom, color=color, label=key.replace("_s", ""))
        bottom += v
    ax.set_xticks(x, labels, rotation=90, fontsize=6)
    ax.set_ylabel("seconds")
    ax.set_title(f"compile time by stage ({doc['machine'].get('cpu_model', '?')})", fontsize=9)
    common.save_figure(fig, path, legend_fontsize=8)


if __name__ == "__main__":
    main()
