"""How many modes a scene needs: fm.select_modes on four scenes, error of the outputs against the
modes kept and what each trial cost (docs/model_size.md).

Each scene is given with more modes than it needs (the reference, the richest model); select_modes
finds the fewest per body and family (bending_y, bending_z, axial, torsion; a plate's modes_x,
modes_y) whose outputs stay within 1 % of the reference's, ``max|y - y_ref| / max|y_ref|`` over the
saved times, and reports every trial (modes, coordinates, solver steps, compile and run seconds,
error):

* ``spinup``: experiments/spinup.py's beam (L = 10 m, E = 7e10 Pa, rho = 3000 kg/m^3,
  A = 4e-4 m^2, I = 2e-7 m^4, nonlinear strain) on a hub spun up to 6 rad/s over 15 s; the first
  10 s (the stiff axial shapes set Tsit5's step: ~1.5e5 steps); output the in-plane tip deflection
  in the hub frame. Reference 3 bending_y, 1 bending_z, 6 axial, 1 torsion.
* ``tip_mass``: a 2 m aluminium strip with a 0.5 kg tip mass on a free hub, slewed 0.5 rad in 3 s by
  a PD law (fm.control.Manoeuvre); 5 s; outputs the tip deflection in the beam frame and the hub
  angle. Reference 6 bending_y, 2 bending_z, 1 axial, 1 torsion (linear strain: the slew, at most
  0.2 rad/s, stiffens nothing).
* ``plate``: a 0.5 x 0.3 m, 2 mm aluminium cantilever plate flapped by a prescribed hinge about an
  axis 20 degrees off its clamped edge (bending and twist); 1 s; outputs the two free corners'
  deflections. Reference 4 x 4 transverse functions (linear strain).
* ``chain``: two 1 m aluminium bars in series on hinges, falling from horizontal under gravity; 1 s;
  outputs each bar's tip deflection in its own frame. Reference 5 and 4 bending_z (the first bar
  carries the second at its tip), 1 bending_y, 1 torsion per bar.

    python experiments/model_size.py            # full run (all four scenes; ~20 min on 2 cores)
    python experiments/model_size.py --quick    # smoke run (the spin-up's one axial shape, 1 s)

Writes ``experiments/results/model_size.json`` and ``model_size.png``.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import diffrax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402

common.float64()
import flexmb as fm  # noqa: E402

fm.cpu_defaults()  # flexmb's XLA:CPU settings, before the first JAX computation

from spinup import A as SPIN_A, E as SPIN_E, I as SPIN_I, L as SPIN_L, RHO as SPIN_RHO, hub_angle  # noqa: E402

TOL = 0.01
FAILED = 10.0  # where a failed trial is drawn on the error axes
AL = {"E": 7.0e10, "rho": 2700.0}
COMMAND = "python experiments/model_size.py"


def local(traj, body, point):
    """A named point in a body's frame over the run: ``R^T (p - o)`` ``[T, 3]``."""
    o, R = (np.asarray(x) for x in traj.body(body))
    return np.einsum("tji,tj->ti", R, np.asarray(traj.point(point)) - o)


# ---------------------------------------------------------------------------------------------
# the scenes: (scene, manoeuvre, outputs, description)
# ---------------------------------------------------------------------------------------------
def spinup(quick):
    counts = dict(bending_y=1, axial=1) if quick else dict(bending_y=3, bending_z=1, axial=6, torsion=1)
    beam = fm.Beam("beam", SPIN_L, E=SPIN_E, rho=SPIN_RHO, A=SPIN_A, Iy=SPIN_I, Iz=SPIN_I, strain="nonlinear",
                   points={"tip": SPIN_L}, **counts)
    hub = fm.Revolute("hub", None, "beam", axis=(0, 0, 1), prescribed={"angle": hub_angle})
    t1 = 1.0 if quick else 10.0
    man = fm.control.Manoeuvre(t1=t1, n_save=101, rtol=1e-7, atol=1e-9, solver="Tsit5",
                               description="hub spun up to 6 rad/s over 15 s (prescribed)")
    out = lambda model, traj: {"tip": local(traj, "beam", "tip")[:, 1]}  # noqa: E731
    return dict(scene=fm.Scene([beam], [hub]), manoeuvre=man, outputs=out, options={"max_steps": 2_000_000, "audit": False},
                bodies={"beam": ["axial"]} if quick else None,
                description=f"spin-up beam, first {t1:g} s; output: in-plane tip deflection [m] in the hub frame",
                horizon_s=t1)


def tip_mass(quick):
    hub = fm.Body("hub", 50.0, inertia=np.diag([5.0, 5.0, 10.0]))
    beam = fm.Beam("beam", 2.0, **AL, A=2.0e-4, Iy=4.17e-8, Iz=2.67e-10, bending_y=6, bending_z=2, axial=1,
                   torsion=1, strain="linear", damping_ratio=0.01, points={"tip": 2.0})
    tip = fm.Body("tip", 0.5, inertia=np.diag([2e-5, 1e-4, 1e-4]))
    joints = [fm.Revolute("hub", None, "hub", (0.0, 0.0, 1.0)),
              fm.Fixed("root", "hub", "beam", position=(0.5, 0.0, 0.0)),
              fm.Fixed("tip_clamp", "beam", "tip", position=(2.0, 0.0, 0.0))]
    law = fm.control.JointPD("hub", fm.control.SmoothStep(0.0, 0.5, 0.0, 3.0), kp=200.0, kd=60.0)
    man = fm.control.Manoeuvre(laws=[law], t1=5.0, n_save=101, rtol=1e-8, atol=1e-9, solver="Tsit5",
                               description="hub slewed 0.5 rad in 3 s by a PD law")
    out = lambda model, traj: {"tip": local(traj, "beam", "tip")[:, 1],  # noqa: E731
                               "hub": np.asarray(traj.coordinate("hub", "angle"))}
    return dict(scene=fm.Scene([hub, beam, tip], joints), manoeuvre=man, outputs=out,
                options={"max_steps": 1_000_000, "audit": False}, bodies=None, horizon_s=5.0,
                description="2 m strip with a 0.5 kg tip mass on a slewing hub, 5 s; outputs: tip deflection "
                            "[m] in the beam frame, hub angle [rad]")


def flap(t):
    T = 0.5
    return jnp.where(t < T, 0.05 * (1 - jnp.cos(2 * jnp.pi * t / T)), 0.0)


def plate(quick):
    a, b = 0.5, 0.3
    p = fm.Plate("plate", a, b, 0.002, **AL, modes_x=4, modes_y=4, strain="linear", damping_ratio=0.02,
                 points={"c1": (a, b / 2), "c2": (a, -b / 2)})
    c, s = math.cos(math.radians(20)), math.sin(math.radians(20))
    hinge = fm.Revolute("flap", None, "plate", axis=(s, c, 0.0), prescribed={"angle": flap})
    man = fm.control.Manoeuvre(t1=1.0, n_save=101, rtol=1e-8, atol=1e-10, solver="Tsit5",
                               description="flapped 0.1 rad and back in 0.5 s about an axis 20 deg off the edge")
    out = lambda model, traj: {"c1": local(traj, "plate", "c1")[:, 2],  # noqa: E731
                               "c2": local(traj, "plate", "c2")[:, 2]}
    return dict(scene=fm.Scene([p], [hinge]), manoeuvre=man, outputs=out, options={"max_steps": 1_000_000, "audit": False},
                bodies=None, horizon_s=1.0,
                description="0.5 x 0.3 m cantilever plate flapped about a skew hinge, 1 s; outputs: corner "
                            "deflections [m]")


def chain(quick):
    bodies, joints = [], []
    for i in range(2):
        bodies.append(fm.Beam(f"bar{i}", 1.0, **AL, A=4.0e-4, Iy=1.33e-8, Iz=1.33e-8, bending_y=1, bending_z=5 - i,
                              torsion=1, strain="linear", damping_ratio=0.01, points={f"tip{i}": 1.0}))
        joints.append(fm.Revolute(f"hinge{i}", None if i == 0 else "bar0", f"bar{i}", (0.0, 1.0, 0.0),
                                  position=(0.0 if i == 0 else 1.0, 0.0, 0.0)))
    scene = fm.Scene(bodies, joints, fm.UniformGravity((0.0, 0.0, -9.81)))

    def fall(model):  # a callable manoeuvre
        return fm.simulate(model, model.state(), 1.0, n_save=101, solver=diffrax.Tsit5(), rtol=1e-8,
                           atol=1e-10, max_steps=1_000_000, audit=False, throw=False)

    out = lambda model, traj: {f"tip{i}": local(traj, f"bar{i}", f"tip{i}")[:, 2] for i in range(2)}  # noqa: E731
    return dict(scene=scene, manoeuvre=fall, outputs=out, options=None, bodies=None, horizon_s=1.0,
                description="two 1 m bars on hinges falling from horizontal, 1 s; outputs: each bar's tip "
                            "deflection [m] in its frame")


SCENES = {"spinup": spinup, "tip_mass": tip_mass, "plate": plate, "chain": chain}


# ---------------------------------------------------------------------------------------------
def run_scene(name, quick):
    spec = SCENES[name](quick)
    t0 = time.perf_counter()
    res = fm.select_modes(spec["scene"], spec["manoeuvre"], spec["outputs"], TOL, bodies=spec["bodies"],
                          options=spec["options"], log=lambda s: print(f"  {name}: {s}", flush=True))
    wall = time.perf_counter() - t0
    print(res.table())
    print("\n".join(f"  - {n}" for n in res.notes), flush=True)
    doc = {"description": spec["description"], "horizon_s": spec["horizon_s"], "tolerance": TOL,
           "select_wall_s": wall, "n_trials": len(res.trials), **res.to_dict(outputs=True),
           "table": res.table()}
    ts = np.linspace(0.0, spec["horizon_s"], len(next(iter(res.reference.outputs.values()))))
    doc["ts"] = ts.tolist()
    if name == "spinup":
        ref = res.reference.outputs["tip"]
        doc["tip_at_end_m"] = [{"counts": t.counts, "tip_m": None if t.outputs is None else float(t.outputs["tip"][-1]),
                                "off_at_end_m": None if t.outputs is None else float(abs(t.outputs["tip"][-1] - ref[-1])),
                                "off_max_m": None if t.outputs is None else float(np.max(np.abs(t.outputs["tip"] - ref)))}
                               for t in res.trials]
    return doc


def draw(doc, path):
    fig, ax = common.figure(2, 2, (13, 9))
    from matplotlib.ticker import FormatStrFormatter, MaxNLocator  # after common.figure set the backend
    colors = {"spinup": "C0", "tip_mass": "C1", "plate": "C2", "chain": "C3"}
    sp = doc["scenes"].get("spinup")
    a = ax[0, 0]
    if sp:
        ts = sp["ts"]
        trials = sp["trials"]
        ref = next(t for t in trials if t["role"] == "reference")
        chosen = next(t for t in trials if t["counts"] == sp["counts"])
        a.plot(ts, ref["outputs"]["tip"], "k-", lw=2.5, alpha=0.5, label=f"reference ({_counts(ref['counts'])})")
        a.plot(ts, chosen["outputs"]["tip"], "C0-", lw=1.2, label=f"chosen ({_counts(chosen['counts'])}), "
                                                                   f"error {chosen['error']:.2%}")
        for k, nb in enumerate(sp["neighbours"].values()):
            nb = next(t for t in trials if t["counts"] == nb["counts"])
            if nb["outputs"] is not None:
                a.plot(ts, nb["outputs"]["tip"], f"C{k + 3}--", lw=1,
                       label=f"one fewer ({_counts(nb['counts'], chosen['counts'])}), error {_pct(nb['error'])}")
        a.set(xlabel="t [s]", ylabel="in-plane tip deflection [m]",
              title=f"spin-up (hub to 6 rad/s over 15 s), first {sp['horizon_s']:g} s")
        a.legend(fontsize=7)
    a = ax[0, 1]
    for name, sc in doc["scenes"].items():
        trials = [t for t in sc["trials"] if t["role"] != "reference"]
        for passed, marker, what in ((True, "o", "meets 1 %"), (False, "x", "fails")):
            pts = [(t["n_modes"], FAILED if t["error"] is None else t["error"]) for t in trials if t["passed"] == passed]
            a.scatter([p[0] for p in pts], [p[1] for p in pts], color=colors[name], marker=marker,
                      label=f"{name}: {what}")
        ch = next(t for t in sc["trials"] if t["counts"] == sc["counts"])
        if ch["role"] != "reference":
            a.scatter([ch["n_modes"]], [ch["error"]], s=220, facecolor="none", edgecolor=colors[name], lw=2)
    a.axhline(TOL, color="k", ls=":", lw=1, label="tolerance 1 %")
    a.xaxis.set_major_locator(MaxNLocator(integer=True))
    a.set(yscale="log", xlabel="modal coordinates in the model", ylabel="largest relative output error",
          title=f"every trial but the reference (circled: the choice; failed runs at {FAILED:g})")
    a.legend(fontsize=6, ncol=2)
    a = ax[1, 0]
    if sp:
        by_bend = {}
        for t in sp["trials"]:
            c = t["counts"]["beam"]
            if t["role"] == "reference" or c.get("bending_z", 0) or c.get("torsion", 0):
                continue
            by_bend.setdefault(c.get("bending_y"), []).append((c["axial"], FAILED if t["error"] is None else t["error"]))
        for nb, pts in sorted(by_bend.items(), key=lambda kv: -1 if kv[0] is None else kv[0]):
            pts.sort()
            a.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=f"{nb} bending_y shapes" if nb is not None
                   else "axial shapes")
        a.axhline(TOL, color="k", ls=":", lw=1, label="tolerance 1 %")
        a.set(yscale="log", xlabel="axial shapes", ylabel="relative error of the tip deflection",
              title="spin-up: error against the axial and bending counts (every trial)")
        a.legend(fontsize=7)
    a = ax[1, 1]
    for name, sc in doc["scenes"].items():
        xs = [t["n_coordinates"] or 0 for t in sc["trials"]]
        a.scatter(xs, [t["compile_s"] for t in sc["trials"]], color=colors[name], marker="^", label=f"{name}: compile")
        a.scatter(xs, [max(t["run_s"], 1e-3) for t in sc["trials"]], color=colors[name], marker="v", label=f"{name}: run")
    a.xaxis.set_major_locator(MaxNLocator(integer=True))
    a.yaxis.set_major_formatter(FormatStrFormatter("%g"))
    a.set(yscale="log", xlabel="coordinates (model.nv)", ylabel="seconds per trial",
          title=f"cost of each trial ({doc['machine']['cpu_model']})")
    a.legend(fontsize=6, ncol=2)
    fig.suptitle(f"fm.select_modes at 1 % tolerance — {doc['command']}", fontsize=11)
    common.save_figure(fig, path, rect=(0, 0, 1, 0.97))


def _pct(e):
    return "failed" if e is None else f"{e:.2%}"


def _counts(counts, like=None):
    """Short counts, e.g. ``a4 by1``: the non-zero families (and those non-zero in ``like``)."""
    like = like or counts
    return "; ".join(" ".join(f"{k.replace('bending_', 'b').replace('torsion', 't').replace('axial', 'a')}{v}"
                              for k, v in fam.items() if v or like[b].get(k)) or "none"
                     for b, fam in counts.items())


def main():
    ap = common.parser(__doc__)
    ap.add_argument("--scenes", nargs="+", choices=list(SCENES), default=None)
    args = ap.parse_args()
    names = args.scenes or (["spinup"] if args.quick else ["tip_mass", "plate", "chain", "spinup"])
    t0 = time.perf_counter()
    command = COMMAND + (" --quick" if args.quick else "") + (f" --scenes {' '.join(args.scenes)}" if args.scenes else "")
    doc = {"command": command, "config": common.config(args), "tolerance": TOL,
           "error": "max over saved times and components of |y - y_ref| / max |y_ref|, per output",
           "machine": common.machine_info(), "scenes": {}}
    out_json, out_png = args.out / "model_size.json", args.out / "model_size.png"
    for name in names:
        print(f"{name}:", flush=True)
        doc["scenes"][name] = run_scene(name, args.quick)
        common.write_json(out_json, doc)  # finished scenes are never lost

    def summary(d):
        lines = []
        for name, sc in d["scenes"].items():
            nb = ", ".join(f"{k} -> {_pct(v['error'])}" for k, v in sc["neighbours"].items())
            lines.append(f"{name}: {sc['counts']} error {sc['error']:.2%} ({sc['n_trials']} trials, "
                         f"{sc['select_wall_s']:.0f} s); one fewer: {nb}")
        return "\n".join(lines)

    common.finish(doc, t0, lambda: common.write_json(out_json, doc), lambda: draw(doc, out_png), summary,
                  [out_json, out_png])


if __name__ == "__main__":
    main()
