"""What ``flexmb.cpu_defaults()`` is worth: the same public calls in fresh processes with all of
its XLA:CPU settings, with none of them (importing flexmb and nothing else), and with each one
left out.

Each configuration runs in a child process (XLA reads its options when JAX creates its CPU
backend), which times, on chains of hinged links (``scenes.chain``), as a user calls them:

* ``fm.forward_dynamics(model, state)`` called from Python on the 32-link chain (single), and
  the same in a hand-jitted ``jax.jit(lambda q, u: ...)`` with the model closed over;
* a jitted ``jax.vmap`` of it over a batch of 1024 states (per state);
* ``fm.forward_dynamics`` on the 256-link chain (single);
* ``fm.simulate`` of the 8-link chain over 2 s (warm second call, outputs off).

Best of ``--repeats`` rounds in each of ``--passes`` fresh processes per configuration
(run in alternating order). Ratios are against the run with every setting.

    python experiments/cpu_defaults.py [--quick]

Writes ``experiments/results/cpu_defaults.json`` and ``cpu_defaults.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402

#: configuration -> (XLA_FLAGS set by hand, or None for ``cpu_defaults(sync_dispatch=...)``;
#: synchronous dispatch)
CONFIGS = {
    "cpu_defaults()": (None, True),
    "none (import only)": ("", False),
    "without the loop threshold": ("--xla_cpu_experimental_ynn_fusion_type=-reduce", True),
    "without the YNNPACK option": ("--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000", True),
    "asynchronous dispatch": (None, False),
}
QUICK = ("cpu_defaults()", "none (import only)")


def child(name: str, quick: bool, repeats: int, out: Path) -> None:
    """Measure in this (fresh) process under configuration ``name``."""
    flags, sync = CONFIGS[name]
    if flags is not None:
        os.environ["XLA_FLAGS"] = flags
        if quick:  # (the smoke run's cheap compiles in every configuration alike)
            common.quick_compile()
    common.float64()
    import flexmb as fm
    from flexmb import scenes
    import jax
    import jax.numpy as jnp

    if flags is None:
        fm.cpu_defaults(sync_dispatch=sync)
    elif flags:  # one option left out: the rest set by hand (cpu_defaults would add it back)
        jax.config.update("jax_cpu_enable_async_dispatch", not sync)
    # "none" sets nothing: what a user gets by importing flexmb
    n_small, n_big, batch, n_sim = (2, 4, 8, 2) if quick else (32, 256, 1024, 8)
    res = {}

    def timed(key, fn):
        res[key] = common.time_calls(fn, repeats, min_time=0.05 if quick else 0.3)
        print(f"  {name:28s} {key:22s} {res[key]['best_s'] * 1e6:9.1f} us", flush=True)

    model = fm.compile_scene(scenes.chain(n_small))
    state = scenes.random_state(model, 0)
    timed("single", lambda: jax.block_until_ready(fm.forward_dynamics(model, state).udot))
    jf = jax.jit(lambda q, u: fm.forward_dynamics(model, fm.State(q, u)).udot)
    timed("single_jit", common.blocking(jf, state.q, state.u))
    qs = jnp.stack([scenes.random_state(model, i).q for i in range(batch)])
    us = jnp.stack([scenes.random_state(model, i).u for i in range(batch)])
    vf = jax.jit(jax.vmap(lambda q, u: fm.forward_dynamics(model, fm.State(q, u)).udot))
    timed("batched", common.blocking(vf, qs, us))
    big = fm.compile_scene(scenes.chain(n_big))
    sb = scenes.random_state(big, 0)
    timed("single_big", lambda: jax.block_until_ready(fm.forward_dynamics(big, sb).udot))
    sim_model = fm.compile_scene(scenes.chain(n_sim))
    s0 = sim_model.state(q={f"hinge{i}": {"angle": 0.4} for i in range(n_sim)})
    sim = lambda: jax.block_until_ready(fm.simulate(sim_model, s0, 2.0, n_save=11, outputs=False).q)  # noqa: E731
    timed("simulate", sim)
    res["settings"] = dataclasses.asdict(fm.cpu_settings())
    res["sizes"] = {"single": n_small, "batch": batch, "single_big": n_big, "simulate": n_sim}
    out.write_text(json.dumps(res))


def main(argv=None):
    p = common.parser(__doc__)
    p.add_argument("--repeats", type=int, default=None, help="timing rounds (best is reported)")
    p.add_argument("--passes", type=int, default=None,
                   help="fresh processes per configuration, in alternating order (best is reported)")
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--child-out", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    repeats = args.repeats or (2 if args.quick else 7)
    if args.child:
        child(args.child, args.quick, repeats, args.child_out)
        return None
    common.float64()
    import flexmb as fm

    fm.cpu_defaults()
    t0 = time.perf_counter()
    doc = {"config": common.config(args), "machine": common.machine_info(), "results": {}}
    names = QUICK if args.quick else tuple(CONFIGS)
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_CPU_ENABLE_ASYNC_DISPATCH")}
    passes = args.passes or (1 if args.quick else 2)
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(passes):
            for name in (names if k % 2 == 0 else names[::-1]):
                path = Path(tmp) / "child.json"
                cmd = [sys.executable, __file__, "--child", name, "--child-out", str(path),
                       "--repeats", str(repeats)] + (["--quick"] if args.quick else [])
                run = subprocess.run(cmd, env=env, capture_output=True, text=True)
                print(run.stdout, end="", flush=True)
                if run.returncode:
                    raise SystemExit(f"{name}: child failed\n{run.stderr[-3000:]}")
                new = json.loads(path.read_text())
                old = doc["results"].setdefault(name, new)
                for key, r in new.items():  # the best of the passes
                    if isinstance(r, dict) and "best_s" in r and r["best_s"] < old[key]["best_s"]:
                        old[key] = r
    for r in doc["results"].values():
        r["batched"]["per_state_s"] = r["batched"]["best_s"] / r["sizes"]["batch"]
    base = doc["results"]["cpu_defaults()"]
    metric = {"single": "best_s", "single_jit": "best_s", "batched": "per_state_s", "single_big": "best_s", "simulate": "best_s"}
    doc["slowdown"] = {name: {k: r[k][m] / base[k][m] for k, m in metric.items()}
                       for name, r in doc["results"].items()}
    jpath, ppath = args.out / "cpu_defaults.json", args.out / "cpu_defaults.png"

    def draw():
        import numpy as np

        fig, ax = common.figure(1, 1, (9, 4))
        keys = list(metric)
        width = 0.8 / len(doc["slowdown"])
        for i, (name, s) in enumerate(doc["slowdown"].items()):
            ax.bar(np.arange(len(keys)) + i * width, [s[k] for k in keys], width, label=name)
        sizes = base["sizes"]
        ax.set_xticks(np.arange(len(keys)) + 0.4 - width / 2,
                      [f"single call\n{sizes['single']}-chain", f"jitted single\n{sizes['single']}-chain", f"batched, per state\n{sizes['single']}-chain",
                       f"single call\n{sizes['single_big']}-chain", f"simulate 2 s\n{sizes['simulate']}-chain"])
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_ylabel("time / time with cpu_defaults()")
        ax.set_title(f"What flexmb.cpu_defaults() is worth ({doc['machine']['cpu_model']}, "
                     f"{doc['machine']['cpu_count']} CPUs)", fontsize=9)
        common.save_figure(fig, ppath, legend_fontsize=7)

    def summary(d):
        lines = ["configuration: time relative to cpu_defaults() (single / jitted single / batched / big single / simulate)"]
        for name, s in d["slowdown"].items():
            lines.append(f"  {name:28s} " + "  ".join(f"{s[k]:5.2f}x" for k in metric))
        return "\n".join(lines)

    common.finish(doc, t0, lambda: common.write_json(jpath, doc), draw, summary, (jpath, ppath))
    return doc


if __name__ == "__main__":
    main()
