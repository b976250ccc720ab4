"""Where the time of one order-N forward-dynamics call goes.

Times cumulative prefixes of the pipeline, jitted and warm, for a hinge chain of N bodies:
``coordinates`` (state -> per-slot joint coordinates), ``poses`` (+ root-to-leaf pose sweep),
``kinematics`` (+ closed-form joint blocks, ``J qdot`` and ``J-dot qdot`` sweeps), ``terms``
(+ per-body energies by autodiff: ``M^t``, ``y``; joint forces; ``J^{-T}`` scatter) and
``forward`` (+ the level-ordered elimination: factors and right-hand sides leaf to root in
one scan, accelerations and multipliers root to leaf). Each stage's
own cost is the difference to the previous prefix. Both a single call and the per-state time
of a vmapped batch are reported (each prefix evaluated as ``forward_dynamics`` is: a single
call as one kernel, ``flexmb.perf.single_kernel``, a batch in chunks, ``flexmb.perf.chunked``), with the dispatch floor (an empty jitted call) and the
number of kernels XLA launches per call (outside the level scans, the scans compiled whole
into one kernel each, and per step of any scan run step by step).

    python experiments/profile.py [--quick] [--n 32] [--batch 1024]

Writes ``experiments/results/profile.json`` and ``profile.png``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402

common.float64()
import flexmb as fm  # noqa: E402
from flexmb import core, perf, scenes  # noqa: E402  (public: stage functions, one kernel, chunks)

fm.cpu_defaults()  # flexmb's XLA:CPU settings, before the first JAX computation


def stages(model):
    def coords(q, u):
        return core.joint_coordinates(model, fm.State(q, u), 0.0).q

    def pose(q, u):
        c = core.joint_coordinates(model, fm.State(q, u), 0.0)
        return core.poses(model, c.q, c.quat)

    def kin(q, u):
        k = core.kinematics(model, fm.State(q, u), 0.0)
        return k.v, k.a, k.G

    def terms(q, u):
        return core.dynamics_terms(model, fm.State(q, u), 0.0, None).z

    def forward(q, u):
        return fm.forward_dynamics(model, fm.State(q, u)).udot

    return {"coordinates": coords, "poses": pose, "kinematics": kin, "terms": terms, "forward": forward}


def kernel_counts(f, args):
    """Kernels XLA launches for one call of jitted ``f``, from the optimised HLO of its entry
    computation: fused ops (and copies, dots, custom calls), loops compiled whole into one
    kernel (``call``s tagged ``xla_cpu_small_call``: every level scan, with the XLA option
    flexmb sets), and the per-step kernels of any loop still run step by step (``while``)."""
    import re

    txt = jax.jit(f).lower(*args).compile().as_text()
    comps, cur, entry = {}, None, None
    for line in txt.split("\n"):
        m = re.match(r"^(ENTRY )?%?([\w.\-]+) .*\{$", line)
        if m:
            cur = m.group(2)
            comps[cur] = []
            entry = cur if m.group(1) else entry
        elif cur and line.startswith("  "):
            comps[cur].append(line)
    # an op's result type: a shape, or a tuple of shapes (which may hold "/*index=5*/")
    op = lambda l, names: re.search(r"= (?:\([^()]*\)|\S+) (%s)\(" % names, l)  # noqa: E731
    kernels = "fusion|copy|dot|custom-call|scatter|gather"
    lines = comps[entry]
    whole = [l for l in lines if op(l, "call") and "xla_cpu_small_call" in l]
    stepwise = [re.search(r"body=%([\w.\-]+)", l).group(1) for l in lines if op(l, "while")]
    return {"entry": sum(1 for l in lines if op(l, kernels)), "whole_loops": len(whole),
            "stepwise_loop_bodies": [sum(1 for l in comps[b] if op(l, kernels)) for b in stepwise]}


def best_time(f, args, repeats, min_time):
    """Least seconds per call of ``f(*args)`` (warm) over ``repeats`` rounds of ``min_time`` s."""
    jax.block_until_ready(f(*args))
    return common.time_calls(common.blocking(f, *args), repeats, min_time)["best_s"]


def main(argv=None):
    p = common.parser(__doc__)
    p.add_argument("--n", type=int, default=None)
    p.add_argument("--batch", type=int, default=None)
    a = p.parse_args(argv)
    n = a.n or (8 if a.quick else 32)
    B = a.batch or (32 if a.quick else 1024)
    repeats, min_time = (2, 0.05) if a.quick else (5, 0.3)
    model = fm.compile_scene(scenes.chain(n))
    st = scenes.random_state(model, 0)
    qb, ub = jnp.tile(st.q, (B, 1)), jnp.tile(st.u, (B, 1))
    single, batched = {}, {}
    size = perf.chunk_size(model)
    for name, f in stages(model).items():
        # every prefix runs as forward_dynamics does: one kernel per single call, a batch in
        # cache-sized chunks, so that the differences between prefixes are stage costs
        one = f if name == "forward" else perf.single_kernel(f)
        single[name] = best_time(jax.jit(one), (st.q, st.u), repeats, min_time)
        many = f if name == "forward" else (lambda q, u, f=f: perf.chunked(lambda a: f(*a), size)((q, u)))
        batched[name] = best_time(jax.jit(jax.vmap(many)), (qb, ub), repeats, min_time) / B
        print(f"{name:12s} single {single[name]*1e6:9.1f} us   batched {batched[name]*1e6:8.2f} us/state", flush=True)
    floor = best_time(jax.jit(lambda q, u: u + 1.0), (st.q, st.u), repeats, min_time)
    kernels = kernel_counts(stages(model)["forward"], (st.q, st.u))
    print(f"dispatch floor (empty jitted call) {floor * 1e6:.1f} us; kernels per call: {kernels}", flush=True)
    names = list(single)
    own = lambda d: {k: d[k] - (d[names[i - 1]] if i else 0.0) for i, k in enumerate(names)}  # noqa: E731
    res = dict(n=n, batch=B, quick=a.quick, single_cumulative_s=single, batched_cumulative_s=batched,
               single_stage_s=own(single), batched_stage_s=own(batched),
               dispatch_floor_s=floor, kernels=kernels, machine=common.machine_info())
    common.write_json(a.out / "profile.json", res, indent=2)
    fig, ax = common.figure(1, 2, (10, 4))
    for axis, d, title in ((ax[0], res["single_stage_s"], "single call"), (ax[1], res["batched_stage_s"], f"vmapped batch {B}, per state")):
        axis.bar(list(d), [max(v, 0) * 1e6 for v in d.values()])
        axis.set_ylabel("us")
        axis.set_title(f"{title} (chain N={n})")
        axis.tick_params(axis="x", rotation=30)
    common.save_figure(fig, a.out / "profile.png")
    return res


if __name__ == "__main__":
    main()
