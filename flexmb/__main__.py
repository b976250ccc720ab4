"""Default scene, end to end: ``python -m flexmb`` (or ``flexmb-demo``).

Builds a 6-link hinged chain plus a free-floating satellite with a two-arm universal/prismatic
tree, checks order-N against the dense reference, integrates the chain for 2 s with Diffrax and
prints a short summary (accelerations agreement, energy drift, reactions, timings).
"""

from __future__ import annotations

import argparse
import time


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--links", type=int, default=6)
    parser.add_argument("--t1", type=float, default=2.0)
    args = parser.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import diffrax
    import jax.numpy as jnp
    import numpy as np

    import flexmb as fm
    from flexmb import scenes

    fm.cpu_defaults()  # XLA:CPU settings, before the first computation
    fm.compile_cache()  # compiled programs kept for the next run (~/.cache/flexmb/xla; FLEXMB_COMPILE_CACHE=off)
    model = fm.compile_scene(scenes.chain(args.links))
    state = model.state(q={f"hinge{i}": {"angle": 0.4} for i in range(args.links)})
    L, W = model.levels
    print(f"flexmb {fm.__version__}: {args.links}-link chain, {model.nv} DOF, {L} levels x {W} wide")

    fd = jax.jit(lambda q, u: fm.forward_dynamics(model, fm.State(q, u)))
    dense = jax.jit(lambda q, u: fm.dense_forward_dynamics(model, fm.State(q, u)))
    t0 = time.perf_counter()
    d = jax.block_until_ready(fd(state.q, state.u))
    t_compile = time.perf_counter() - t0
    r = dense(state.q, state.u)
    err = float(jnp.abs(d.udot - r.udot).max() / jnp.abs(r.udot).max())
    print(f"  order-N vs dense accelerations: max rel. difference {err:.1e} (compile {t_compile:.1f} s)")
    print(f"  reaction at the base hinge: force {np.round(np.asarray(d.reaction_force[0]), 4)} N")

    def f(t, y, _):
        s = fm.State(*y)
        return fm.position_derivative(model, s), fm.forward_dynamics(model, s, t).udot

    ts = jnp.linspace(0.0, args.t1, 11)
    solve = jax.jit(lambda y0: diffrax.diffeqsolve(
        diffrax.ODETerm(f), diffrax.Tsit5(), 0.0, args.t1, 1e-3, y0,
        stepsize_controller=diffrax.PIDController(rtol=1e-9, atol=1e-9),
        saveat=diffrax.SaveAt(ts=ts), max_steps=200000))
    t0 = time.perf_counter()
    sol = jax.block_until_ready(solve((state.q, state.u)))
    t_sim = time.perf_counter() - t0
    E = [float(fm.energy(model, fm.State(q, u)).total) for q, u in zip(*sol.ys)]
    tip = fm.points(model, fm.State(sol.ys[0][-1], sol.ys[1][-1]))[0][-1]
    print(f"  simulated {args.t1} s in {int(sol.stats['num_steps'])} adaptive steps ({t_sim:.1f} s incl. compile)")
    print(f"  energy drift |E - E0| / |E0| = {max(abs(e - E[0]) for e in E) / abs(E[0]):.1e}")
    print(f"  final tip position {np.round(np.asarray(tip), 4)} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
