"""What flexmb's run-time checks and accuracy audit cost (docs/checks.md).

The same calls, as a user makes them, with the run-time checks on (the default) and off
(``fm.runtime_checks(False)``), timed in interleaved rounds in one process (load drift hits
both alike), on the 32-link chain (``scenes.chain``):

* ``fm.forward_dynamics(model, state)`` called from Python (single);
* a hand-jitted ``jax.jit(lambda q, u: fm.forward_dynamics(model, fm.State(q, u)).udot)``;
* a jitted ``jax.vmap`` of it over a batch of ``--batch`` states (per state);

and ``fm.simulate`` of the 8-link chain over 2 s (outputs off) with the accuracy audit
(``audit=True``: the input-work integral and the energies at the saved times) and without.

    python experiments/runtime_checks.py [--quick]

Writes ``experiments/results/runtime_checks.json`` and ``runtime_checks.png``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402


def main() -> None:
    p = common.parser(__doc__)
    p.add_argument("--links", type=int, default=32)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--rounds", type=int, default=15)
    args = p.parse_args()
    if args.quick:
        args.links, args.batch, args.rounds = 4, 16, 2
    common.float64()
    import flexmb as fm
    import jax
    import jax.numpy as jnp
    import numpy as np
    from flexmb import scenes

    fm.cpu_defaults()
    t_start = time.perf_counter()
    model = fm.compile_scene(scenes.chain(args.links))
    state = scenes.random_state(model, seed=0)
    rng = np.random.default_rng(1)
    qs = jnp.asarray(rng.normal(size=(args.batch, model.nq)))
    us = jnp.asarray(rng.normal(size=(args.batch, model.nv)))

    def variants(on: bool):
        """The callables, traced under the setting ``on`` (it is read at trace time)."""
        with fm.runtime_checks(on):
            jf = jax.jit(lambda q, u: fm.forward_dynamics(model, fm.State(q, u)).udot)
            vf = jax.jit(jax.vmap(lambda q, u: fm.forward_dynamics(model, fm.State(q, u)).udot))
            jax.block_until_ready((jf(state.q, state.u), vf(qs, us)))

        def public():
            with fm.runtime_checks(on):
                return jax.block_until_ready(fm.forward_dynamics(model, state).udot)

        public()
        return {"public_single": public, "jit_single": common.blocking(jf, state.q, state.u),
                "batched": common.blocking(vf, qs, us)}

    on, off = variants(True), variants(False)
    names = list(on)
    number = {"public_single": 200, "jit_single": 200, "batched": 5}
    if args.quick:
        number = {k: 2 for k in number}
    best = {}
    for n in names:  # interleave on/off of one call
        b = common.interleaved([on[n], off[n]], args.rounds, number[n])
        best[n] = {"checks_on_s": b[0], "checks_off_s": b[1], "overhead": b[0] / b[1] - 1}
    for n in ("batched",):
        best[n]["checks_on_per_state_s"] = best[n]["checks_on_s"] / args.batch
        best[n]["checks_off_per_state_s"] = best[n]["checks_off_s"] / args.batch

    sim_model = fm.compile_scene(scenes.chain(2 if args.quick else 8))
    s0 = scenes.random_state(sim_model, seed=0, scale=0.3)
    t1 = 0.2 if args.quick else 2.0
    sims = [lambda a=a: jax.block_until_ready(fm.simulate(sim_model, s0, t1, outputs=False, audit=a).q)
            for a in (True, False)]
    for f in sims:
        f()
    b = common.interleaved(sims, args.rounds, 3)
    best["simulate"] = {"audit_on_s": b[0], "audit_off_s": b[1], "overhead": b[0] / b[1] - 1}

    doc = {"config": common.config(args), "machine": common.machine_info(), "results": best}
    jpath, ppath = args.out / "runtime_checks.json", args.out / "runtime_checks.png"

    def draw():
        fig, ax = common.figure(1, 1, (7, 3.2))
        keys = list(best)
        vals = [100 * best[k]["overhead"] for k in keys]
        ax.bar(range(len(keys)), vals, color=["C0", "C0", "C0", "C1"])
        ax.axhline(5, color="k", lw=0.8, ls="--", label="5 % budget")
        ax.set_xticks(range(len(keys)), ["public call", "jitted call", f"batch of {args.batch}",
                                         "simulate (audit)"][:len(keys)])
        ax.set_ylabel("extra time (%)")
        ax.set_title(f"run-time checks / audit on vs off ({args.links}-link chain; "
                     f"{doc['machine']['cpu_model']})", fontsize=8)
        common.save_figure(fig, ppath, legend_fontsize=7)

    def summary(d):
        lines = [f"{'call':<16} {'on (us)':>10} {'off (us)':>10} {'extra':>8}"]
        for k, r in d["results"].items():
            a, o = (r["checks_on_s"], r["checks_off_s"]) if "checks_on_s" in r else (r["audit_on_s"], r["audit_off_s"])
            lines.append(f"{k:<16} {a * 1e6:10.1f} {o * 1e6:10.1f} {100 * r['overhead']:7.1f}%")
        return "\n".join(lines)

    common.finish(doc, t_start, lambda: common.write_json(jpath, doc), draw, summary, (jpath, ppath))


if __name__ == "__main__":
    main()
