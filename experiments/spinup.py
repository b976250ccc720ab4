"""Spin-up of a flexible beam: the classic test of geometric stiffening (issue 4).

Hub angle (prescribed): theta(t) = (W/T)[t^2/2 + (T/2 pi)^2 (cos(2 pi t/T) - 1)] for t <= T,
then W (t - T/2); beam L = 10 m, E = 7e10 Pa, rho = 3000 kg/m^3, A = 4e-4 m^2, I = 2e-7 m^4,
W = 6 rad/s, T = 15 s. With the nonlinear strain (axial-bending coupling) the in-plane tip
deflection stays bounded and settles after T; with the linear strain it grows without bound once
the spin exceeds the first bending frequency (3.8 rad/s). The stiffening needs axial modes as well
as bending ones, so the script reports how the tip history converges with both counts.

    python experiments/spinup.py            # full run (t = 0..30 s)
    python experiments/spinup.py --quick    # smoke run
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402

common.float64()
import flexmb as fm  # noqa: E402

fm.cpu_defaults()  # flexmb's XLA:CPU settings, before the first JAX computation

L, E, RHO, A, I = 10.0, 7e10, 3000.0, 4e-4, 2e-7
W, T = 6.0, 15.0


def hub_angle(t):
    ramp = (W / T) * (t**2 / 2 + (T / (2 * np.pi)) ** 2 * (jnp.cos(2 * np.pi * t / T) - 1))
    return jnp.where(t <= T, ramp, W * (t - T / 2))


def model_for(n_bend, n_axial, strain):
    beam = fm.Beam("beam", L, E=E, rho=RHO, A=A, Iy=I, Iz=I, bending_y=n_bend, axial=n_axial,
                   strain=strain, points={"tip": L})
    hub = fm.Revolute("hub", None, "beam", axis=(0, 0, 1), prescribed={"angle": hub_angle})
    return fm.compile_scene(fm.Scene([beam], [hub]))


def run(n_bend, n_axial, strain, t_end, n_save, solver="tsit5", max_steps=2_000_000):
    model = model_for(n_bend, n_axial, strain)
    t0 = time.perf_counter()
    slv = diffrax.Kvaerno5() if solver == "kvaerno5" else diffrax.Tsit5()
    tr = fm.simulate(model, model.state(), t_end, n_save=n_save, rtol=1e-7, atol=1e-9, solver=slv,
                     max_steps=max_steps, throw=False)
    tip = model.point_index("tip")
    defl = jax.vmap(lambda q, u, t: fm.deflections(model, fm.State(q, u), t)[0][tip, 1])(tr.q, tr.u, tr.ts)
    wall = time.perf_counter() - t0
    d = np.asarray(defl)
    ok = np.isfinite(d)
    return {"n_bend": n_bend, "n_axial": n_axial, "strain": strain, "solver": solver, "ts": np.asarray(tr.ts).tolist(),
            "tip_deflection": np.where(ok, d, np.nan).tolist(),
            "max_abs_tip": float(np.nanmax(np.abs(d))) if ok.any() else float("nan"),
            "final_tip": float(d[ok][-1]) if ok.any() else float("nan"),
            "status": int(tr.status), "num_steps": int(tr.num_steps), "wall_s": wall}


def save(out, t_end, runs, machine):
    common.write_json(out / "spinup.json", {
        "params": {"L": L, "E": E, "rho": RHO, "A": A, "I": I, "Omega_s": W, "T": T,
                   "t_end": t_end}, "runs": runs, "machine": machine})


def main():
    ap = common.parser(__doc__)
    ap.add_argument("--t-end", type=float, default=None)
    ap.add_argument("--bend", type=int, nargs="+", default=None)
    ap.add_argument("--axial", type=int, nargs="+", default=None)
    ap.add_argument("--pairs", nargs="+", default=None, help="bend,axial pairs (instead of the product)")
    ap.add_argument("--solver", default="tsit5", choices=["tsit5", "kvaerno5"])
    args = ap.parse_args()
    t_end = args.t_end or (2.0 if args.quick else 30.0)
    bends = args.bend or ([1] if args.quick else [1, 2, 3])
    axials = args.axial or ([1] if args.quick else [1, 2, 4])
    n_save = 41 if args.quick else 301
    pairs = ([tuple(int(v) for v in p.split(",")) for p in args.pairs] if args.pairs
             else [(nb, na) for nb in bends for na in axials])
    bends = [nb for nb, _ in pairs]
    machine = common.machine_info()
    runs = []
    for nb, na in pairs:
        r = run(nb, na, "nonlinear", t_end, n_save, args.solver)
        print(f"nonlinear bend={nb} axial={na}: max|tip| = {r['max_abs_tip']:.4f} m, "
              f"final {r['final_tip']:.4f} m, {r['num_steps']} steps, {r['wall_s']:.1f} s", flush=True)
        runs.append(r)
        save(args.out, t_end, runs, machine)  # finished runs are never lost
    # the linear model diverges: once the deflection is astronomically large the solver's steps
    # collapse, so its step budget is capped (the run then ends early with a non-zero status)
    r = run(max(bends), 0, "linear", t_end, n_save, args.solver, max_steps=100_000)
    print(f"linear bend={max(bends)}: max|tip| = {r['max_abs_tip']:.4f} m (status {r['status']})", flush=True)
    runs.append(r)
    save(args.out, t_end, runs, machine)
    fig, ax = common.figure(1, 2, (11, 4))
    for r in runs:
        lab = f"{r['strain']} b={r['n_bend']} a={r['n_axial']}"
        (ax[1] if r["strain"] == "linear" else ax[0]).plot(r["ts"], r["tip_deflection"], label=lab)
    ax[0].set_title("nonlinear strain (geometric stiffening)")
    ax[1].set_title("linear strain")
    for a in ax:
        a.set(xlabel="t [s]", ylabel="in-plane tip deflection [m]")
    common.save_figure(fig, args.out / "spinup.png", legend_fontsize=7)


if __name__ == "__main__":
    main()
