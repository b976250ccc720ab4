"""Closed-loop drift: Baumgarte gains and projection on a swinging four-bar (issue 5).

A Grashof crank-rocker (links 1, 3, 2.5, ground 3; unit masses) swings freely under gravity
from an assembled state with the crank turning at 3 rad/s. The cut joint's position residual
``|g|`` is recorded over the run for Baumgarte gains ``alpha = beta`` in {0, 1, 10, 100} and for
projection at every saved time (gains off), at a loose solver tolerance (rtol = atol = 1e-6)
so that drift is visible. For each: the largest residual, the energy error, the steps taken and
the wall time (speed against accuracy).

    python experiments/loops.py            # 60 s of motion
    python experiments/loops.py --quick    # smoke run
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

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


def initial_state(model):
    s = model.state(q={"j_coupler": {"angle": 1.07}, "j_rocker": {"angle": 1.60}},
                    u={"j_crank": {"angle": 3.0}})
    return fm.assemble(model, s, hold=[("j_crank", "angle")])


def run(model, s0, t_end, n_save, gains, projection, rtol):
    m = eqx.tree_at(lambda m: m.cut.baumgarte, model, jnp.full_like(model.cut.baumgarte, gains))
    kw = dict(n_save=n_save, rtol=rtol, atol=rtol, outputs=False, max_steps=1_000_000,
              projection=projection)
    fm.simulate(m, s0, min(t_end, 0.5), **kw)  # compile
    t0 = time.perf_counter()
    tr = fm.simulate(m, s0, t_end, **kw)
    jax.block_until_ready(tr.q)
    wall = time.perf_counter() - t0
    g = jax.vmap(lambda q, u: fm.loop_residual(m, fm.State(q, u)))(tr.q, tr.u)
    e = jax.vmap(lambda q, u: fm.energy(m, fm.State(q, u)))(tr.q, tr.u)
    res = np.abs(np.asarray(g)).max(-1)
    E = np.asarray(e.total)
    return {"gains": gains, "projection": projection, "ts": np.asarray(tr.ts).tolist(),
            "residual": res.tolist(), "max_residual": float(res.max()),
            "energy_error": float(np.abs(E - E[0]).max()), "num_steps": int(tr.num_steps),
            "wall_s": wall}


def main():
    ap = common.parser(__doc__)
    ap.add_argument("--t-end", type=float, default=None)
    ap.add_argument("--rtol", type=float, default=1e-6)
    args = ap.parse_args()
    t_end = args.t_end or (2.0 if args.quick else 60.0)
    n_save = 21 if args.quick else 301
    model = fm.compile_scene(scenes.four_bar())
    s0 = initial_state(model)
    cases = [(0.0, False), (1.0, False), (10.0, False), (100.0, False), (0.0, True)]
    if args.quick:  # one compiled program (the gains are array leaves)
        cases = [(0.0, False), (10.0, False)]
    machine = common.machine_info()
    runs = []
    for gains, proj in cases:
        r = run(model, s0, t_end, n_save, gains, proj, args.rtol)
        label = "projection" if proj else f"alpha=beta={gains:g}"
        print(f"{label:>18}: max|g| = {r['max_residual']:.2e}, |dE| = {r['energy_error']:.2e} J, "
              f"{r['num_steps']} steps, {r['wall_s']:.2f} s", flush=True)
        runs.append(r)
        common.write_json(args.out / "loops.json",  # finished runs are kept
                          {"t_end": t_end, "rtol": args.rtol, "machine": machine,
                           "cpus": machine["cpus"], "runs": runs})
    fig, ax = common.figure(1, 2, (11, 4))
    for r in runs:
        label = "projection at saved times" if r["projection"] else f"Baumgarte {r['gains']:g}"
        ax[0].semilogy(r["ts"], np.maximum(r["residual"], 1e-17), label=label)
        ax[1].loglog([r["wall_s"]], [r["max_residual"] + 1e-17], "o", label=label)
    ax[0].set(xlabel="t [s]", ylabel="cut residual max|g| [m]",
              title=f"four-bar drift (rtol {args.rtol:g})")
    ax[1].set(xlabel="wall time [s]", ylabel="largest residual [m]", title="accuracy against cost")
    common.save_figure(fig, args.out / "loops.png", legend_fontsize=7)


if __name__ == "__main__":
    main()
