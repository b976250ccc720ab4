"""Campbell diagram of a cantilever on a spinning hub: natural frequencies vs spin rate.

A uniform aluminium beam (L = 2 m, A = 1e-4 m^2, I = 1e-9 m^4; five bending shapes in each
plane, four axial) is clamped to a hub whose angle is prescribed ``theta = W t`` about z (the
rate is a parameter of the prescribed motion: one compiled program for every rate). At each
rate the stretched steady state is found by Newton (``flexmb.equilibrium``) and the modes of
the linearisation about it (``flexmb.modes``: the first-order eigenproblem, Coriolis coupling
included). Modes are labelled by the coordinates that dominate them: out-of-plane (flapwise,
``bend_z``), in-plane (chordwise, ``bend_y``) and axial.

Southwell's closed form is drawn for comparison: flapwise w^2 = w_n^2 + S_n W^2, chordwise
w^2 = w_n^2 + (S_n - 1) W^2, axial w^2 = w_a^2 - W^2 (the rod alone: the Coriolis coupling with
in-plane bending, which flexmb keeps, pushes the axial mode up instead), with S_n the Rayleigh quotient
int (L^2 - x^2)/2 phi_n'^2 dx / int phi_n^2 dx of the exact non-rotating mode (S_1 = 1.1933,
Wright et al., J. Appl. Mech. 49 (1982) 197, zero hub radius). Southwell's form is the small-spin
limit; the computed curves bend away from it at high spin (S drifts down).

    python experiments/campbell.py            # 31 rates, 0 .. 3 w_1
    python experiments/campbell.py --quick    # 4 rates (smoke run)
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402

common.float64()
import flexmb as fm  # noqa: E402

fm.cpu_defaults()  # flexmb's XLA:CPU settings, before the first JAX computation

L, E, G, RHO, A, I = 2.0, 7e10, 2.6e10, 2700.0, 1e-4, 1e-9
N_BEND, N_AXIAL = 5, 4
BETA_L = (1.8751040687, 4.6940911330)  # clamped-free: roots of 1 + cos bL cosh bL = 0
W1 = (BETA_L[0] / L) ** 2 * np.sqrt(E * I / (RHO * A))  # first bending frequency, rad/s
WA = np.pi / (2 * L) * np.sqrt(E / RHO)  # first axial frequency, rad/s
GROUPS = {"out_of_plane": "bend_z", "in_plane": "bend_y", "axial": "axial"}


def southwell_coefficient(beta_l):
    """Rayleigh quotient of the centrifugal tension with the exact clamped-free mode."""
    b = beta_l / L
    x = np.linspace(0.0, L, 40001)
    s = (np.cosh(beta_l) + np.cos(beta_l)) / (np.sinh(beta_l) + np.sin(beta_l))
    phi = np.cosh(b * x) - np.cos(b * x) - s * (np.sinh(b * x) - np.sin(b * x))
    dphi = b * (np.sinh(b * x) + np.sin(b * x) - s * (np.cosh(b * x) - np.cos(b * x)))
    return float(np.trapezoid((L**2 - x**2) / 2 * dphi**2, x) / np.trapezoid(phi**2, x))


def rotor():
    beam = fm.Beam("blade", L, E=E, G=G, rho=RHO, A=A, Iy=I, Iz=I, bending_y=N_BEND, bending_z=N_BEND,
                   axial=N_AXIAL, points={"tip": L})
    hub = fm.Revolute("hub", None, "blade", axis=(0, 0, 1), prescribed={"angle": lambda t, a: a["rate"] * t},
                      prescribed_args={"rate": 0.0})
    return fm.compile_scene(fm.Scene([beam], [hub]))


def classify(md):
    """``{group: [frequencies]}``: each oscillatory mode in the group holding most of its
    coordinate amplitude (squared)."""
    out = {g: [] for g in GROUPS}
    for k in range(len(md)):
        v = np.abs(md.vector(k)) ** 2
        share = {g: sum(v[i] for i, (_, c) in enumerate(md.names) if c.startswith(p)) for g, p in GROUPS.items()}
        out[max(share, key=share.get)].append(float(md.omega[k]))
    return out


def main():
    ap = common.parser(__doc__)
    ap.add_argument("--rates", type=int, default=None, help="number of spin rates")
    ap.add_argument("--max-ratio", type=float, default=3.0, help="largest spin rate / w_1")
    args = ap.parse_args()
    n = args.rates or (4 if args.quick else 31)
    ratios = np.linspace(0.0, args.max_ratio, n)
    t0 = time.perf_counter()
    machine = common.machine_info()
    model = rotor()
    S = [southwell_coefficient(b) for b in BETA_L]
    w_n = [(b / L) ** 2 * np.sqrt(E * I / (RHO * A)) for b in BETA_L]
    rows, first_s = [], None
    for r in ratios:
        W = float(r * W1)
        ts = time.perf_counter()
        m = fm.replace_prescribed_args(model, "hub", {"rate": W})
        state = fm.equilibrium(m, m.state())
        md = fm.modes(m, state)
        groups = classify(md)
        dt = time.perf_counter() - ts
        first_s = dt if first_s is None else first_s
        tip_stretch = float(np.asarray(fm.deflections(m, state)[0])[m.point_index("tip"), 0])
        rows.append({"rate": W, "ratio": float(r), "frequencies": groups, "stable": md.stable,
                     "tip_stretch_m": tip_stretch, "seconds": dt})
        print(f"W = {r:4.2f} w1: out-of-plane {np.round(np.array(groups['out_of_plane'][:2]) / W1, 4)}, "
              f"in-plane {np.round(np.array(groups['in_plane'][:2]) / W1, 4)}, "
              f"axial {groups['axial'][0] / WA:.6f} w_a ({dt:.1f} s)", flush=True)
    # Southwell's closed form at each rate, and the effective coefficient of the computed curves
    for row in rows:
        W = row["rate"]
        row["southwell"] = {
            "out_of_plane": [float(np.sqrt(w_n[i] ** 2 + S[i] * W**2)) for i in range(2)],
            "in_plane": [float(np.sqrt(max(w_n[i] ** 2 + (S[i] - 1) * W**2, 0.0))) for i in range(2)],
            "axial": [float(np.sqrt(WA**2 - W**2))]}
        if W > 0:
            f = row["frequencies"]
            row["southwell_effective"] = {"out_of_plane": (f["out_of_plane"][0] ** 2 - w_n[0] ** 2) / W**2,
                                          "in_plane": (f["in_plane"][0] ** 2 - w_n[0] ** 2) / W**2 + 1.0}
    small = next((r for r in rows if r["rate"] > 0), None)
    doc = {"params": {"L": L, "E": E, "G": G, "rho": RHO, "A": A, "I": I, "bending_per_plane": N_BEND,
                      "axial": N_AXIAL, "w1_rad_s": W1, "wa_rad_s": WA, "southwell_S": S,
                      "southwell_source": "Rayleigh quotient of the exact mode (S1 = 1.1933: Wright, Smith, "
                                          "Thresher and Wang, J. Appl. Mech. 49 (1982) 197)"},
           "rows": rows, "first_rate_s": first_s,
           "later_rate_s": float(np.median([r["seconds"] for r in rows[1:]])) if len(rows) > 1 else None,
           "config": common.config(args), "machine": machine}

    def summary(d):
        last = d["rows"][-1]
        f = last["frequencies"]
        lines = [f"w1 = {W1:.4f} rad/s, w_a = {WA:.1f} rad/s; Southwell S1 = {S[0]:.4f}, S2 = {S[1]:.4f}",
                 f"at W = {last['ratio']:.2f} w1: out-of-plane w/w1 = {f['out_of_plane'][0] / W1:.4f} "
                 f"(Southwell {last['southwell']['out_of_plane'][0] / W1:.4f}), in-plane "
                 f"{f['in_plane'][0] / W1:.4f} (Southwell {last['southwell']['in_plane'][0] / W1:.4f})",
                 f"first rate (compile) {d['first_rate_s']:.1f} s, later rates {d['later_rate_s'] or 0:.2f} s each"]
        if small is not None:
            e = small["southwell_effective"]
            lines.insert(1, f"at W = {small['ratio']:.2f} w1: effective S out-of-plane {e['out_of_plane']:.4f}, "
                            f"in-plane {e['in_plane']:.4f} (Southwell {S[0]:.4f})")
        return "\n".join(lines)

    def draw():
        fig, ax = common.figure(1, 2, (12, 4.6))
        x = np.array([r["ratio"] for r in rows])
        xf = np.linspace(0, ratios[-1], 200)
        colours = {"out_of_plane": "C0", "in_plane": "C1"}
        for g, lab in (("out_of_plane", "out of plane (flapwise)"), ("in_plane", "in plane (chordwise)")):
            for i in range(2):
                y = [r["frequencies"][g][i] / W1 if len(r["frequencies"][g]) > i else np.nan for r in rows]
                ax[0].plot(x, y, "o", ms=3.5, color=colours[g], label=f"flexmb, {lab}" if i == 0 else None)
                sc = S[i] if g == "out_of_plane" else S[i] - 1
                ax[0].plot(xf, np.sqrt(np.maximum(w_n[i] ** 2 + sc * (xf * W1) ** 2, 0)) / W1, "-", lw=0.9,
                           color=colours[g], label=f"Southwell, {lab}" if i == 0 else None)
        for k in (1, 2, 3):
            ax[0].plot(xf, k * xf, ":", color="grey", lw=0.8, label="engine orders 1, 2, 3 P" if k == 1 else None)
        ax[0].set(xlabel="spin rate W / w1", ylabel="natural frequency w / w1",
                  title=f"bending modes (w1 = {W1:.2f} rad/s)", ylim=(0, None))
        ya = [r["frequencies"]["axial"][0] / WA for r in rows]
        ax[1].plot(x, ya, "o", ms=3.5, color="C2", label="flexmb, first axial")
        ax[1].plot(xf, np.sqrt(1 - (xf * W1 / WA) ** 2), "-", color="C2", lw=0.9, label="w_a^2 - W^2 (no Coriolis coupling)")
        ax[1].set(xlabel="spin rate W / w1", ylabel="w / w_a", title=f"axial mode (w_a = {WA:.0f} rad/s)")
        ax[1].ticklabel_format(useOffset=False)
        common.save_figure(fig, args.out / "campbell.png", legend_fontsize=7)

    common.finish(doc, t0, lambda: common.write_json(args.out / "campbell.json", doc), draw, summary,
                  [args.out / "campbell.json", args.out / "campbell.png"])


if __name__ == "__main__":
    main()
