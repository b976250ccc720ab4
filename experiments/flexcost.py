"""Cost of flexibility (issue 4 targets): forward dynamics per call vs the number of modes of a
body, the padding cost of a scene that mixes rigid and flexible bodies (whole scenes, and the
marginal cost of a rigid body in a rigid vs a flexible scene), and the order-N scaling of a
flexible chain.

    python experiments/flexcost.py            # full run
    python experiments/flexcost.py --quick    # smoke run

Times are medians of repeated jitted calls (float64, CPU) measured in one run; the marginal
cost of a rigid body takes the least of interleaved rounds (the six chains visited in turn),
which this VM's load swings disturb least. The ratios are what to read, the absolute values
depend on the machine's load. Run it pinned to one CPU (``taskset -c 0``) for single-call
latency (README, "Performance"). Every scene is compiled with ``one_kernel=False`` (the
default for flexible scenes), rigid ones too, unless ``--one-kernel`` (then ``True`` for all).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402

common.float64()
import flexmb as fm  # noqa: E402
from flexmb import scenes  # noqa: E402

fm.cpu_defaults()  # flexmb's XLA:CPU settings, before the first JAX computation

ONE_KERNEL = False  # every scene alike (``--one-kernel``): like is compared with like
#: ``--quick``: a chain asked for again is the same model, and its call the same compiled
#: program (a smoke run compiles each distinct chain once; its compile times then mean nothing)
REUSE = False
_CHAINS: dict = {}
_CALLS: dict = {}


def compiled(scene):
    return fm.compile_scene(scene, one_kernel=ONE_KERNEL)


def timed_call(model):
    """The model's forward dynamics as a zero-argument call (jitted, not yet compiled)."""
    if REUSE and id(model) in _CALLS:
        return _CALLS[id(model)]
    s = scenes.random_state(model, 0, scale=0.05)
    call = common.blocking(jax.jit(lambda s: fm.forward_dynamics(model, s).udot), s)
    if REUSE:
        _CALLS[id(model)] = call
    return call


def timed(model, repeats):
    """Median seconds per call of 10-call rounds, and the first call's (compile) time."""
    t = common.time_calls(timed_call(model), repeats, number=10)
    return t["median_s"], t["first_call_s"]


def beam(name, n, L=1.0):
    return fm.Beam(name, L, E=7e10, rho=2700, A=1e-4, Iy=1e-9, Iz=1e-9, bending_y=n)


def chain(n_bodies, flexible, n_modes=2):
    key = (n_bodies, tuple(sorted(flexible)), n_modes)
    if REUSE and key in _CHAINS:
        return _CHAINS[key]
    bodies, joints = [], []
    for i in range(n_bodies):
        name = f"b{i}"
        if i in flexible:
            bodies.append(beam(name, n_modes))
        else:
            bodies.append(fm.Body(name, 1.0, com=(0.5, 0, 0), inertia=np.diag([1e-3, 0.1, 0.1])))
        joints.append(fm.Revolute(f"j{i}", None if i == 0 else f"b{i - 1}", name, axis=(0, 0, 1),
                                  position=None if i == 0 else (1.0, 0, 0)))
    model = compiled(fm.Scene(bodies, joints))
    if REUSE:
        _CHAINS[key] = model
    return model


def fit(xs, ts):
    return common.loglog_fit(xs, ts)[0]


def main():
    ap = common.parser(__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--one-kernel", action="store_true",
                    help="compile every scene with one_kernel=True (default: False for all, rigid "
                         "ones included, so that rigid and flexible scenes run the same way)")
    args = ap.parse_args()
    reps = 2 if args.quick else args.repeats
    global ONE_KERNEL, REUSE
    ONE_KERNEL = args.one_kernel
    REUSE = args.quick
    res = {"machine": common.machine_info(), "one_kernel": ONE_KERNEL}

    # A: one clamped beam with n bending modes
    ns = [2, 4] if args.quick else [2, 4, 8, 16, 32]
    modes = []
    for n in ns:
        m = compiled(fm.Scene([beam("beam", n)], [fm.Fixed("c", None, "beam")]))
        t, c = timed(m, reps)
        modes.append({"modes": n, "call_s": t, "compile_s": c})
        print(f"modes {n}: {t * 1e6:.0f} us/call (compile {c:.1f} s)", flush=True)
    res["modes"] = {"rows": modes, "exponent": fit([r["modes"] for r in modes], [r["call_s"] for r in modes])}

    # B: padding — a 16-body chain, rigid / 2 flexible (8 modes) / all flexible (8 modes)
    # (quick: 3 bodies; B' and C below reuse the rigid and all-flexible chains)
    nb = 3 if args.quick else 16
    nm = 2 if args.quick else 8
    pad = {}
    for label, flex in (("rigid", ()), ("mixed", (1, nb - 1)), ("all_flexible", tuple(range(nb)))):
        t, c = timed(chain(nb, flex, nm), reps)
        pad[label] = {"call_s": t, "compile_s": c, "flexible_bodies": len(flex)}
        print(f"{label} chain of {nb} ({len(flex)} flexible, {nm} modes): {t * 1e6:.0f} us/call", flush=True)
    pad["mixed_over_rigid"] = pad["mixed"]["call_s"] / pad["rigid"]["call_s"]
    pad["mixed_over_all_flexible"] = pad["mixed"]["call_s"] / pad["all_flexible"]["call_s"]
    res["padding"] = {"bodies": nb, "modes": nm, **pad}

    # B': marginal cost of a rigid body, in a rigid chain and in a chain with one flexible body
    # (body 1, nm modes): the slope of the call time in N separates the padding the rigid bodies
    # carry from the flexible body's own (fixed) cost
    msizes = [3, 4] if args.quick else [16, 32, 64]
    marg = {"N": msizes, "rigid_s": [], "one_flexible_s": [],
            "timing": "min over interleaved rounds of 10-call means (compiled first)"}
    models = [(kind, n, chain(n, ()) if kind == "rigid_s" else chain(n, (1,), nm))
              for n in msizes for kind in ("rigid_s", "one_flexible_s")]
    calls = [timed_call(m) for _, _, m in models]
    for c in calls:  # compile and warm
        c()
    best = common.interleaved(calls, reps * 3, 10)
    for (kind, n, _), t in zip(models, best):
        marg[kind].append(t)
    for i, n in enumerate(msizes):
        print(f"chain of {n}: rigid {marg['rigid_s'][i] * 1e6:.0f} us, one flexible "
              f"{marg['one_flexible_s'][i] * 1e6:.0f} us", flush=True)
    dn = msizes[-1] - msizes[0]
    marg["per_rigid_body_rigid_scene_s"] = (marg["rigid_s"][-1] - marg["rigid_s"][0]) / dn
    marg["per_rigid_body_flexible_scene_s"] = (marg["one_flexible_s"][-1] - marg["one_flexible_s"][0]) / dn
    marg["padding_ratio"] = marg["per_rigid_body_flexible_scene_s"] / marg["per_rigid_body_rigid_scene_s"]
    marg["flexible_body_fixed_cost_s"] = marg["one_flexible_s"][0] - marg["rigid_s"][0]
    res["marginal"] = marg
    print(f"per rigid body: {marg['per_rigid_body_rigid_scene_s'] * 1e6:.1f} us (rigid scene), "
          f"{marg['per_rigid_body_flexible_scene_s'] * 1e6:.1f} us (flexible scene): "
          f"padding x{marg['padding_ratio']:.2f}", flush=True)

    # C: flexible chain (every body a 2-mode beam), order-N scaling
    sizes = [2, 3] if args.quick else [4, 8, 16, 32, 64]
    rows = []
    for n in sizes:
        t, c = timed(chain(n, tuple(range(n))), reps)
        rows.append({"N": n, "call_s": t, "compile_s": c})
        print(f"flexible chain N={n}: {t * 1e3:.2f} ms/call (compile {c:.1f} s)", flush=True)
    sel = [r for r in rows if r["N"] >= (16 if not args.quick else 0)]
    res["flexible_chain"] = {"rows": rows, "exponent": fit([r["N"] for r in sel], [r["call_s"] for r in sel]),
                             "fit_N": [r["N"] for r in sel]}
    print(json.dumps({k: res[k]["exponent"] for k in ("modes", "flexible_chain")}), flush=True)

    common.write_json(args.out / "flexcost.json", res)
    fig, ax = common.figure(1, 4, (17, 3.8))
    x = [r["modes"] for r in modes]
    y = [r["call_s"] * 1e6 for r in modes]
    ax[0].loglog(x, y, "o-", label=f"measured (slope {res['modes']['exponent']:.2f})")
    ax[0].loglog(x, y[0] * (np.array(x) / x[0]) ** 2, "--", label="n^2")
    ax[0].set_xlabel("modes of the body")
    ax[0].set_ylabel("us / forward dynamics")
    ax[0].legend()
    labels = ["rigid", "mixed", "all_flexible"]
    ax[1].bar(labels, [pad[k]["call_s"] * 1e6 for k in labels])
    ax[1].set_title(f"{nb}-body chain, {nm}-mode beams")
    ax[1].set_ylabel("us / call")
    ax[2].plot(marg["N"], np.array(marg["rigid_s"]) * 1e6, "o-", label="rigid chain")
    ax[2].plot(marg["N"], np.array(marg["one_flexible_s"]) * 1e6, "s-",
               label=f"one {nm}-mode beam (padding x{marg['padding_ratio']:.2f} per rigid body)")
    ax[2].set_xlabel("bodies N")
    ax[2].set_ylabel("us / call")
    ax[2].legend(fontsize=8)
    x = [r["N"] for r in rows]
    y = [r["call_s"] * 1e3 for r in rows]
    ax[3].loglog(x, y, "o-", label=f"flexible chain (slope {res['flexible_chain']['exponent']:.2f})")
    ax[3].set_xlabel("bodies N")
    ax[3].set_ylabel("ms / call")
    ax[3].legend()
    common.save_figure(fig, args.out / "flexcost.png")


if __name__ == "__main__":
    main()
