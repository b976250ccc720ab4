"""Stability where methods fail: six studies of where an integrator, a model or a gradient breaks
down, and how flexmb reports it (docs/stability.md).

(a) stiff_axial: a slewing 2 m aluminium beam (hub angle prescribed; 2 bending and 2 axial
    shapes, linear strain, 2 % modal damping) with its axial stiffness EA scaled over seven
    decades (bending stiffness kept): steps and wall time of the explicit Tsit5 and Dopri5 at
    two tolerances against the implicit Kvaerno5, the explicit step count against the estimate
    ``omega_max T / c`` (``c`` the reach of the solver's stability region along the stiffest
    mode's eigenvalue, from its Butcher tableau), and the loud failure where ``max_steps`` runs
    out.
(b) strain: the spin-up beam of ``experiments/spinup.py`` with the nonlinear strain against the
    linear one: the linear model's tip deflection diverges once the spin passes the first bending
    frequency, at the rate ``sqrt(Omega^2 - omega_1^2)``.
(c) attitude: a torque-free body spinning about its major axis, tilted so that the x-y-z middle
    angle peaks at 90 deg minus the tilt: Euler angles (``euler=True``, the paper's) against the
    default quaternion; steps, energy, angular momentum and the closed-form attitude; the
    gimbal-lock stop.
(d) loops: cut-loop drift with Baumgarte gains and projection, read from the committed
    ``experiments/results/loops.json`` (``python experiments/loops.py``; a short run of the same
    cases if that file is missing).
(e) energy_drift: the energy-balance residual of a rigid double pendulum (no damping) over
    1000 s for Tsit5, Dopri5, Dopri8, Bosh3 (adaptive, rtol = atol = 1e-8), classical RK4 with
    fixed steps, and Kvaerno5 (implicit; over 100 s, its steps cost far more).
(f) gradients: |d final angle / d initial angle| of a chaotic double pendulum by ``jax.grad``
    through ``fm.simulate`` against the horizon: the Lyapunov exponent it grows with, and the
    horizon where it overflows float64.

    python experiments/stability.py            # full run (about 11 min on 2 shared cores)
    python experiments/stability.py --quick    # smoke run: small sizes, short horizons
    python experiments/stability.py --studies a c   # some studies (the others' results are kept)
    python experiments/stability.py --replot        # redraw stability.png from stability.json
"""

from __future__ import annotations

import math
import re
import sys
import time
import warnings
from pathlib import Path

import diffrax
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

import loops as loops_experiment  # noqa: E402  (the four-bar of study d, if loops.json is missing)
import spinup  # noqa: E402  (the spin-up beam of study b)

STUDIES = {"a": "stiff_axial", "b": "strain", "c": "attitude", "d": "loops", "e": "energy_drift",
           "f": "gradients"}
FLOAT64_MAX_LOG = math.log(np.finfo(np.float64).max)  # 709.78: exp(x) overflows past it


def solver_name(solver) -> str:
    return type(solver).__name__


class RK4(diffrax.AbstractERK):
    """The classical 4th-order Runge-Kutta method, from Diffrax's public Butcher tableau (for
    fixed steps, ``adaptive=False``; its error estimate is unused)."""

    tableau = diffrax.ButcherTableau(
        c=np.array([0.5, 0.5, 1.0]), b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
        b_error=np.zeros(4),
        a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])))
    interpolation_cls = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

    def order(self, terms):
        return 4


# ---------------------------------------------------------------------------------------------
# stability regions of explicit Runge-Kutta methods
# ---------------------------------------------------------------------------------------------
def stability_function(solver, z):
    """``R(z) = 1 + z b^T (I - z A)^-1 1`` of an explicit Runge-Kutta solver (its tableau)."""
    tab = solver.tableau
    n = len(tab.c) + 1
    A = np.zeros((n, n))
    for i, row in enumerate(tab.a_lower):
        A[i + 1, :len(row)] = np.asarray(row)
    b = np.asarray(tab.b_sol)
    z = np.atleast_1d(np.asarray(z, complex))
    return np.array([1 + zz * b @ np.linalg.solve(np.eye(n) - zz * A, np.ones(n)) for zz in z])


def stability_reach(solver, zeta: float, r_max: float = 12.0, dr: float = 1e-3) -> float:
    """The largest ``r`` such that ``|R(r e^{i phi})| <= 1`` on all of ``(0, r]`` along the ray of
    a mode with damping ratio ``zeta`` (``e^{i phi} = -zeta + i sqrt(1 - zeta^2)``): the
    ``h omega`` an explicit step can take on that mode and stay stable."""
    ray = -zeta + 1j * math.sqrt(max(0.0, 1 - zeta**2))
    r = np.arange(dr, r_max, dr)
    bad = np.nonzero(np.abs(stability_function(solver, r * ray)) > 1 + 1e-9)[0]
    return float(r[bad[0] - 1]) if len(bad) and bad[0] > 0 else (0.0 if len(bad) else float(r_max))


def simulation_error(exc) -> dict:
    """A SimulationError as data: the message, and the time and step count it names."""
    msg = str(exc)
    t = re.search(r"at t = ([0-9.eE+-]+)", msg)
    n = re.search(r"after (\d+) steps", msg)
    return {"error": type(exc).__name__, "message": msg, "t_stop": float(t.group(1)) if t else None,
            "steps": int(n.group(1)) if n else None}


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    jax.block_until_ready(jax.tree.leaves(out))
    return out, time.perf_counter() - t0


# ---------------------------------------------------------------------------------------------
# (a) explicit solvers on stiff axial modes
# ---------------------------------------------------------------------------------------------
BEAM_L, BEAM_E, BEAM_RHO = 2.0, 7.0e10, 2700.0       # aluminium (scenes.ALUMINIUM)
BEAM_A, BEAM_I = 4.0e-4, 1.33e-8                     # 2 cm square bar (scenes.BAR)
BETA_L = (1.8751041, 4.6940911, 7.8547574, 10.9955407)  # clamped-free bending roots
SLEW = {"T": 1.0, "angle": 1.0}                      # 1 rad in 1 s
ZETA = 0.02


def slew_angle(t, a):
    """Rest-to-rest slew: ``angle (s - sin(2 pi s) / 2 pi)``, ``s = t / T`` (zero rate and
    acceleration at both ends)."""
    s = jnp.clip(t / a["T"], 0.0, 1.0)
    return a["angle"] * (s - jnp.sin(2 * jnp.pi * s) / (2 * jnp.pi))


def slewing_beam(n_bend, n_axial):
    beam = fm.Beam("beam", BEAM_L, E=BEAM_E, rho=BEAM_RHO, A=BEAM_A, Iy=BEAM_I, Iz=BEAM_I,
                   bending_y=n_bend, axial=n_axial, strain="linear", damping_ratio=ZETA,
                   points={"tip": BEAM_L})
    hub = fm.Revolute("hub", None, "beam", axis=(0, 0, 1), prescribed={"angle": slew_angle},
                      prescribed_args=dict(SLEW))
    return fm.compile_scene(fm.Scene([beam], [hub], fm.NoGravity()))


def with_axial_factor(model, factor):
    """``model`` with EA multiplied by ``factor`` (EI kept): the axial block of the modal
    stiffness times ``factor``, of the modal damping times ``sqrt(factor)`` (the damping ratio
    kept); the same compiled programs run it."""
    K = np.asarray(fm.body_param(model, "modal_stiffness", "beam"))
    C = np.asarray(fm.body_param(model, "modal_damping", "beam"))
    axial = np.array(["axial" in c for _, c in model.q_names()])
    sk = np.where(axial, math.sqrt(factor), 1.0)
    sc = np.where(axial, factor ** 0.25, 1.0)
    m = fm.replace_body_param(model, "modal_stiffness", "beam", K * np.outer(sk, sk))
    return fm.replace_body_param(m, "modal_damping", "beam", C * np.outer(sc, sc))


def beam_frequencies(n_bend, n_axial, factor):
    """Clamped-free beam: bending ``(beta L)^2 / L^2 sqrt(EI / rho A)``, axial
    ``(2j - 1) pi / 2L sqrt(factor E / rho)`` (rad/s)."""
    bend = [b**2 / BEAM_L**2 * math.sqrt(BEAM_E * BEAM_I / (BEAM_RHO * BEAM_A)) for b in BETA_L[:n_bend]]
    axial = [(2 * j - 1) * math.pi / (2 * BEAM_L) * math.sqrt(factor * BEAM_E / BEAM_RHO)
             for j in range(1, n_axial + 1)]
    return bend, axial


def study_stiff_axial(args) -> dict:
    quick = args.quick
    n_bend, n_axial = (1, 1) if quick else (2, 2)
    factors = [1.0, 1e3] if quick else [1e-4, 1e-2, 1e-1, 1.0, 1e1, 1e2, 1e3]
    max_steps = 5_000 if quick else 150_000
    T = SLEW["T"]
    explicit = [diffrax.Tsit5()] + ([] if quick else [diffrax.Dopri5()])
    implicit = [] if quick else [diffrax.Kvaerno5()]
    tols = [1e-8] if quick else [1e-5, 1e-8]
    base = slewing_beam(n_bend, n_axial)
    s0 = base.state()
    EA0 = BEAM_E * BEAM_A
    out = {"beam": {"L": BEAM_L, "E": BEAM_E, "rho": BEAM_RHO, "A": BEAM_A, "I": BEAM_I,
                    "EA_nominal_N": EA0, "bending": n_bend, "axial": n_axial, "strain": "linear",
                    "damping_ratio": ZETA},
           "slew": dict(SLEW), "t_end": T, "max_steps": max_steps, "factors": factors,
           "steps_count": "num_steps: accepted + rejected steps (Diffrax's count)",
           "stability_reach": {}, "cases": [], "compile_s": {}}
    for solver in explicit:
        name = solver_name(solver)
        out["stability_reach"][name] = {
            "along_stiffest_mode": stability_reach(solver, ZETA),
            "imaginary_axis_undamped": stability_reach(solver, 0.0),
            "negative_real_axis": stability_reach(solver, 1.0)}
    freq = []
    for k in factors:
        bend, axial = beam_frequencies(n_bend, n_axial, k)
        row = {"factor": k, "EA_N": k * EA0, "omega_bending": bend, "omega_axial": axial,
               "omega_max": max(bend + axial)}
        if not quick:  # the model's own eigenvalues (fm.modes), as a check of the scaling
            m = with_axial_factor(base, k)
            md = fm.modes(m, s0)
            i = int(np.argmax(md.omega))
            row.update(omega_max_model=float(md.omega[i]), zeta_max_model=float(md.zeta[i]))
        freq.append(row)
    out["frequencies"] = freq
    # (quick: the first run's model compiles, the program every factor's model then runs; a
    # smoke run compiles it once)
    first = with_axial_factor(base, factors[0]) if quick else base
    for solver in explicit + implicit:
        name = solver_name(solver)
        for tol in tols:
            kw = dict(solver=solver, rtol=tol, atol=tol, n_save=11, max_steps=max_steps, outputs=False)
            _, out["compile_s"][f"{name} rtol {tol:g}"] = timed(lambda: fm.simulate(first, s0, 1e-3, **kw))
            failed = False
            for k, fr in zip(factors, freq):
                case = {"solver": name, "rtol": tol, "atol": tol, "factor": k, "EA_N": k * EA0,
                        "omega_max": fr["omega_max"],
                        "implicit": isinstance(solver, diffrax.AbstractImplicitSolver)}
                if name in out["stability_reach"]:
                    c = out["stability_reach"][name]["along_stiffest_mode"]
                    case["steps_estimate"] = fr["omega_max"] * T / c
                if failed:
                    case["skipped"] = "a smaller EA already reached max_steps"
                    out["cases"].append(case)
                    continue
                m = with_axial_factor(base, k)
                t0 = time.perf_counter()
                try:
                    tr = fm.simulate(m, s0, T, **kw)
                    jax.block_until_ready(tr.q)
                    case.update(ok=True, num_steps=int(tr.num_steps), wall_s=time.perf_counter() - t0,
                                energy_residual=tr.audit()["energy_residual"],
                                q_final=dict(zip([c for _, c in m.q_names()], np.asarray(tr.q[-1]).tolist())))
                    if "steps_estimate" in case:
                        case["steps_over_estimate"] = case["num_steps"] / case["steps_estimate"]
                        case["h_omega_mean"] = fr["omega_max"] * T / case["num_steps"]
                except fm.SimulationError as exc:
                    failed = True
                    case.update(ok=False, wall_s=time.perf_counter() - t0, **simulation_error(exc))
                out["cases"].append(case)
                print(f"  (a) {name:8s} rtol {tol:.0e} EA x{k:g}: "
                      + (f"{case['num_steps']} steps, {case['wall_s']:.2f} s" if case.get("ok")
                         else case.get("message", case.get("skipped", ""))[:120]), flush=True)
    # the answers agree: the final first bending coordinate against Tsit5 at the tight tolerance
    ref = {c["factor"]: c["q_final"]["bend_y1"] for c in out["cases"]
           if c["solver"] == "Tsit5" and c["rtol"] == tols[-1] and c.get("ok")}
    for c in out["cases"]:
        if c.get("ok") and c["factor"] in ref:
            c["bend_y1_final_rel_diff_vs_tsit5_tight"] = abs(c["q_final"]["bend_y1"] / ref[c["factor"]] - 1)
    # the explicit solvers' steps do not depend on the tolerance where stability sets them
    by = {(c["solver"], c["rtol"], c["factor"]): c.get("num_steps") for c in out["cases"]}
    if len(tols) > 1:
        out["steps_ratio_loose_to_tight"] = {
            f"{s}@{k:g}": by[(s, tols[0], k)] / by[(s, tols[-1], k)]
            for (s, t, k) in by if t == tols[-1] and by[(s, t, k)] and by.get((s, tols[0], k))}
    return out


# ---------------------------------------------------------------------------------------------
# (b) linear against nonlinear strain in spin-up
# ---------------------------------------------------------------------------------------------
def hub_rate(t):
    W, T = spinup.W, spinup.T
    return np.where(t <= T, (W / T) * (t - T / (2 * np.pi) * np.sin(2 * np.pi * t / T)), W)


def strain_run(n_bend, n_axial, strain, t_end, n_save, max_steps):
    model = spinup.model_for(n_bend, n_axial, strain)
    tip = model.point_index("tip")
    t0 = time.perf_counter()
    tr = fm.simulate(model, model.state(), t_end, n_save=n_save, rtol=1e-7, atol=1e-9,
                     solver=diffrax.Tsit5(), max_steps=max_steps, throw=False, outputs=False)
    defl = jax.vmap(lambda q, u, t: fm.deflections(model, fm.State(q, u), t)[0][tip, 1])(tr.q, tr.u, tr.ts)
    wall = time.perf_counter() - t0
    d = np.asarray(defl)
    ok = np.isfinite(d)
    return {"n_bend": n_bend, "n_axial": n_axial, "strain": strain, "ts": np.asarray(tr.ts).tolist(),
            "tip_deflection": np.where(ok, d, np.nan).tolist(),
            "max_abs_tip": float(np.nanmax(np.abs(d))) if ok.any() else float("nan"),
            "status": int(tr.status), "failure": tr.failure(), "num_steps": int(tr.num_steps),
            "wall_s_with_compile": wall}


def study_strain(args) -> dict:
    quick = args.quick
    t_end = 3.0 if quick else 20.0
    n_save = 31 if quick else 401
    L, E, RHO, A, I = spinup.L, spinup.E, spinup.RHO, spinup.A, spinup.I
    w1 = BETA_L[0] ** 2 * math.sqrt(E * I / (RHO * A * L**4))
    tt = np.linspace(0, spinup.T, 200001)
    t_cross = float(tt[np.argmax(hub_rate(tt) >= w1)])
    sigma = math.sqrt(spinup.W**2 - w1**2)
    runs = []
    # (--quick: the linear model alone, a smoke run of the code path)
    cases = [(1, 0, "linear")] if quick else [(2, 1, "nonlinear"), (2, 0, "linear")]
    for nb, na, strain in cases:
        r = strain_run(nb, na, strain, t_end, n_save, 20_000 if quick else 400_000)
        runs.append(r)
        print(f"  (b) {strain} bend={nb} axial={na}: max|tip| {r['max_abs_tip']:.3g} m, "
              f"{r['num_steps']} steps {r['failure']}", flush=True)
    out = {"params": {"L": L, "E": E, "rho": RHO, "A": A, "I": I, "Omega_s": spinup.W, "T_spinup": spinup.T,
                      "t_end": t_end, "rtol": 1e-7, "atol": 1e-9, "solver": "Tsit5"},
           "omega_1": w1, "t_spin_passes_omega_1": t_cross,
           "growth_rate_theory": sigma, "runs": runs}
    lin = [r for r in runs if r["strain"] == "linear"][0]
    ts, d = np.asarray(lin["ts"]), np.abs(np.asarray(lin["tip_deflection"]))
    sel = (ts >= spinup.T + 1.0) & np.isfinite(d) & (d > 0)
    if sel.sum() >= 3:
        slope, c = np.polyfit(ts[sel], np.log(d[sel]), 1)
        out["growth_rate_fit"] = float(slope)
        out["growth_fit_window"] = [float(ts[sel][0]), float(ts[sel][-1])]
    nl = [r for r in runs if r["strain"] == "nonlinear"]
    if nl:
        out["ratio_linear_to_nonlinear_max_tip"] = lin["max_abs_tip"] / nl[0]["max_abs_tip"]
    return out


# ---------------------------------------------------------------------------------------------
# (c) Euler angles through gimbal lock against quaternions
# ---------------------------------------------------------------------------------------------
BODY_INERTIA = np.diag([1.0, 3.0, 2.0])  # y the major axis: the spin about it is stable
SPIN = 2.0                               # rad/s about the body y axis


def Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def quat_matrix(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def euler_attitude(q, u):
    """flexmb's x-y-z Euler angles: ``R = Rx(a) Ry(b) Rz(c)``, body rates from angle rates."""
    a, b, c = q
    R = Rx(a) @ Ry(b) @ Rz(c)
    w = Rz(c).T @ Ry(b).T @ np.array([u[0], 0, 0]) + Rz(c).T @ np.array([0, u[1], 0]) + np.array([0, 0, u[2]])
    return R, w


def attitude_metrics(ts, Rs, ws, tilt, energy_residual):
    """Energy, angular momentum and attitude against the closed form ``Rz(tilt) Ry(W t)``."""
    H = np.einsum("tij,jk,tk->ti", Rs, BODY_INERTIA, ws)
    ok = np.all(np.isfinite(H), axis=1)
    exact = np.stack([Rz(tilt) @ Ry(SPIN * t) for t in ts])
    res = np.asarray(energy_residual)
    return {"energy_residual": float(np.nanmax(np.abs(res))) if np.isfinite(res).any() else None,
            "momentum_drift": float(np.max(np.linalg.norm(H[ok] - H[0], axis=1)) / np.linalg.norm(H[0])),
            "attitude_error": float(np.max(np.abs(Rs[ok] - exact[ok]))),
            "closest_cos_middle": float(np.min(np.sqrt(np.clip(1 - Rs[ok][:, 0, 2] ** 2, 0, None))))}


def spinning_body(euler):
    body = fm.Body("b", 1.0, inertia=BODY_INERTIA)
    return fm.compile_scene(fm.Scene([body], [fm.Spherical("ball", None, "b", euler=euler)], fm.NoGravity()))


def study_attitude(args) -> dict:
    quick = args.quick
    t_end = 2.0 if quick else 4.0
    tilts = [1e-2, 1e-8] if quick else [1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-10, 1e-12, 0.0]
    n_save = 101 if quick else 401
    kw = dict(solver=diffrax.Tsit5(), rtol=1e-8, atol=1e-8, n_save=n_save, max_steps=200_000, outputs=False)
    euler, quat = spinning_body(True), spinning_body(False)
    out = {"inertia_diag": np.diag(BODY_INERTIA).tolist(), "spin": SPIN, "t_end": t_end,
           "quarter_turn_t": math.pi / (2 * SPIN), "solver": "Tsit5", "rtol": 1e-8, "atol": 1e-8,
           "gimbal_tol_cos": 1e-6, "runs": []}
    for model, label in ((euler, "euler"), (quat, "quaternion")):
        s = model.state()
        _, out.setdefault("compile_s", {})[label] = timed(lambda: fm.simulate(model, s, 1e-3, **kw))
    for tilt in tilts:
        for label in ("euler", "quaternion"):
            if label == "euler":
                s0 = euler.state(q={"ball": {"rz": tilt}},
                                 u={"ball": {"rx": -SPIN * math.sin(tilt), "ry": SPIN * math.cos(tilt)}})
                model = euler
            else:
                s0 = quat.state(q={"ball": {"rotation": [math.cos(tilt / 2), 0.0, 0.0, math.sin(tilt / 2)]}},
                                u={"ball": {"rotation": [0.0, SPIN, 0.0]}})
                model = quat
            run = {"model": label, "tilt": tilt, "adaptive": True}
            t0 = time.perf_counter()
            try:
                tr = fm.simulate(model, s0, t_end, **kw)
                jax.block_until_ready(tr.q)
                run.update(outcome="completed", num_steps=int(tr.num_steps), wall_s=time.perf_counter() - t0)
                ts, q, u = np.asarray(tr.ts), np.asarray(tr.q), np.asarray(tr.u)
                if label == "euler":
                    Rs, ws = zip(*(euler_attitude(qq, uu) for qq, uu in zip(q, u)))
                    Rs, ws = np.stack(Rs), np.stack(ws)
                    run["max_euler_rate"] = float(np.max(np.abs(u)))
                else:
                    Rs, ws = np.stack([quat_matrix(qq) for qq in q]), u
                run.update(attitude_metrics(ts, Rs, ws, tilt, tr.energy_residual))
            except fm.SimulationError as exc:
                run.update(outcome="SimulationError", wall_s=time.perf_counter() - t0, **simulation_error(exc))
            out["runs"].append(run)
            print(f"  (c) {label:10s} tilt {tilt:.0e}: {run['outcome']}"
                  + (f", {run['num_steps']} steps, energy {run['energy_residual']:.1e}, H {run['momentum_drift']:.1e}"
                     if run["outcome"] == "completed" else f": {run['message'][:100]}"), flush=True)
    if quick:
        return out
    # the pure spin with fixed steps that land on the quarter turn: the gimbal-lock stop (Diffrax
    # spreads fixed steps evenly over [t0, t1], so t1 is a whole number of them)
    quarter = math.pi / (2 * SPIN)
    dt, t_fixed = quarter / 50, 5 * quarter
    fixed = {"model": "euler", "tilt": 0.0, "adaptive": False, "dt": dt, "t_end": t_fixed}
    try:
        tr = fm.simulate(euler, euler.state(u={"ball": {"ry": SPIN}}), t_fixed, solver=diffrax.Tsit5(), adaptive=False,
                         dt0=dt, n_save=n_save, max_steps=200_000, outputs=False)
        fixed.update(outcome="completed", num_steps=int(tr.num_steps))
    except fm.SimulationError as exc:
        fixed.update(outcome="SimulationError", **simulation_error(exc))
    out["fixed_step_through_lock"] = fixed
    print(f"  (c) euler, fixed steps landing on 90 deg: {fixed['outcome']} {fixed.get('message', '')[:100]}", flush=True)
    return out


# ---------------------------------------------------------------------------------------------
# (d) cut-loop drift (experiments/loops.py)
# ---------------------------------------------------------------------------------------------
def study_loops(args) -> dict:
    path = common.RESULTS / "loops.json"
    if path.exists():
        import json

        doc = json.loads(path.read_text())
        src = {"source": "experiments/results/loops.json", "command": "python experiments/loops.py"}
    else:  # a short run of the same cases
        model = fm.compile_scene(scenes.four_bar())
        s0 = loops_experiment.initial_state(model)
        t_end = 2.0 if args.quick else 10.0
        runs = [loops_experiment.run(model, s0, t_end, 21, g, p, 1e-6)
                for g, p in [(0.0, False), (10.0, False), (0.0, True)]]
        doc = {"t_end": t_end, "rtol": 1e-6, "runs": runs}
        src = {"source": "a short run of experiments/loops.py's cases (loops.json was missing)"}
    runs = []
    for r in doc["runs"]:
        label = "projection at saved times" if r["projection"] else f"Baumgarte {r['gains']:g} /s"
        runs.append({"label": label, "gains": r["gains"], "projection": r["projection"],
                     "max_residual": r["max_residual"], "final_residual": r["residual"][-1],
                     "energy_error": r["energy_error"], "num_steps": r["num_steps"], "wall_s": r["wall_s"],
                     "ts": r["ts"], "residual": r["residual"]})
    return {**src, "t_end": doc["t_end"], "rtol": doc["rtol"], "runs": runs}


# ---------------------------------------------------------------------------------------------
# (e) energy drift per solver
# ---------------------------------------------------------------------------------------------
def study_energy_drift(args) -> dict:
    quick = args.quick
    T = 10.0 if quick else 1000.0
    T_implicit = 5.0 if quick else 100.0
    model = fm.compile_scene(scenes.chain(2))  # no damping: conservative
    s0 = model.state(q={"hinge0": {"angle": 1.0}, "hinge1": {"angle": 0.5}})
    tol = 1e-8
    dt_rk4 = 0.01
    cases = [("Tsit5", diffrax.Tsit5(), T, {})]
    if not quick:
        cases = [("Tsit5", diffrax.Tsit5(), T, {}), ("Dopri5", diffrax.Dopri5(), T, {}),
                 ("Dopri8", diffrax.Dopri8(), T, {}), ("Bosh3", diffrax.Bosh3(), T, {}),
                 ("RK4 fixed dt=0.01", RK4(), T, dict(adaptive=False, dt0=dt_rk4)),
                 ("Kvaerno5", diffrax.Kvaerno5(), T_implicit, {})]
    out = {"scene": "scenes.chain(2), no damping", "q0": {"hinge0": 1.0, "hinge1": 0.5},
           "rtol": tol, "atol": tol, "horizon": T, "horizon_implicit": T_implicit, "runs": []}
    for label, solver, horizon, extra in cases:
        n_save = int(round(horizon)) + 1
        kw = dict(solver=solver, rtol=tol, atol=tol, n_save=n_save, outputs=False,
                  max_steps=int(1.2 * horizon / dt_rk4) + 10 if extra else 3_000_000, **extra)
        _, compile_s = timed(lambda: fm.simulate(model, s0, 1.0, **kw))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", fm.FlexmbWarning)
            tr, wall = timed(lambda: fm.simulate(model, s0, horizon, **kw))
        ts, res = np.asarray(tr.ts), np.asarray(tr.energy_residual)
        env = np.maximum.accumulate(np.abs(res))
        sel = (ts >= 10.0) & (env > 0)
        fit = common.loglog_fit(ts[sel], env[sel]) if sel.sum() >= 2 else None
        step = max(1, len(ts) // 200)
        run = {"solver": label, "horizon": horizon, "num_steps": int(tr.num_steps), "wall_s": wall,
               "compile_s": compile_s, "max_abs_residual": float(env[-1]),
               "residual_at_100s": float(np.abs(res[np.argmin(np.abs(ts - 100.0))])) if horizon >= 100 else None,
               "drift_exponent": fit[0] if fit else None,
               "warnings": [str(w.message) for w in caught],
               "ts": ts[::step].tolist(), "energy_residual": res[::step].tolist()}
        out["runs"].append(run)
        print(f"  (e) {label:18s}: {run['num_steps']} steps, {wall:.1f} s, max|residual| {run['max_abs_residual']:.2e}"
              f"{' (warned)' if caught else ''}", flush=True)
    return out


# ---------------------------------------------------------------------------------------------
# (f) gradients through long chaotic horizons
# ---------------------------------------------------------------------------------------------
def study_gradients(args) -> dict:
    quick = args.quick
    horizons = [1.0, 2.0] if quick else [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0, 512.0, 768.0]
    max_steps = 5_000 if quick else 400_000
    tol = 1e-8
    theta0 = (2.0, 2.0)
    model = fm.compile_scene(scenes.chain(2))

    def final_angle(th0, t1):
        s = fm.State(jnp.stack([th0, jnp.asarray(theta0[1])]), jnp.zeros(2))
        tr = fm.simulate(model, s, t1, n_save=2, solver=diffrax.Tsit5(), rtol=tol, atol=tol,
                         outputs=False, audit=False, max_steps=max_steps)
        return tr.q[-1, 0]

    grad = jax.jit(jax.value_and_grad(final_angle))
    forward = jax.jit(final_angle)
    th = jnp.asarray(theta0[0])
    _, compile_s = timed(lambda: grad(th, jnp.asarray(0.1)))
    _, compile_fwd = (None, None) if quick else timed(lambda: forward(th, jnp.asarray(0.1)))
    out = {"scene": "scenes.chain(2), released from rest", "theta0": theta0, "rtol": tol, "atol": tol,
           "loss": "hinge0 angle at t1", "wrt": "initial hinge0 angle", "adjoint": "checkpoint (default)",
           "max_steps": max_steps, "compile_s": compile_s, "compile_forward_s": compile_fwd, "runs": []}
    h = 1e-5
    for T in horizons:
        try:
            (v, g), wall = timed(lambda: grad(th, jnp.asarray(T)))
        except Exception as exc:  # noqa: BLE001 - e.g. the step limit inside the traced solve
            out["runs"].append({"horizon": T, "finite": False, "grad": None, "error": f"{type(exc).__name__}: {exc}"[:600]})
            print(f"  (f) T = {T:5g} s: failed: {str(exc)[:120]}", flush=True)
            break
        g = float(g)
        run = {"horizon": T, "final_angle": float(v), "grad": g, "abs_grad": abs(g),
               "finite": bool(np.isfinite(g)), "wall_s": wall}
        if T <= 8.0 and not quick:
            fp, fm_ = float(forward(th + h, jnp.asarray(T))), float(forward(th - h, jnp.asarray(T)))
            run["finite_difference"] = (fp - fm_) / (2 * h)
        out["runs"].append(run)
        print(f"  (f) T = {T:5g} s: d angle / d angle0 = {g:.3e} ({wall:.1f} s)", flush=True)
        if not np.isfinite(g):
            break
        if wall > args.grad_max_call:
            out["stopped"] = f"one gradient took {wall:.0f} s > --grad-max-call"
            break
    fin = [r for r in out["runs"] if r["finite"] and r["abs_grad"] > 0 and r["horizon"] >= 4.0]
    if len(fin) >= 2:
        Ts = np.array([r["horizon"] for r in fin])
        lam, c = np.polyfit(Ts, np.log([r["abs_grad"] for r in fin]), 1)
        out["lyapunov_fit"] = {"lambda_per_s": float(lam), "log_c": float(c),
                               "window": [float(Ts[0]), float(Ts[-1])], "points": len(fin)}
        out["predicted_overflow_horizon"] = float((FLOAT64_MAX_LOG - c) / lam)
        out["horizon_for_gain_1e3"] = float((math.log(1e3) - c) / lam)
    bad = [r for r in out["runs"] if not r["finite"]]
    out["first_nonfinite_horizon"] = bad[0]["horizon"] if bad else None
    out["first_nonfinite_value"] = repr(bad[0]["grad"]) if bad else None
    return out


# ---------------------------------------------------------------------------------------------
# figure, summary
# ---------------------------------------------------------------------------------------------
COLORS = {"Tsit5": "C0", "Dopri5": "C1", "Kvaerno5": "C3", "Dopri8": "C2", "Bosh3": "C4",
          "RK4 fixed dt=0.01": "C5"}


def draw(doc, path):
    fig, ax = common.figure(2, 4, (24, 10.5))
    ax = ax.ravel()
    st = doc["studies"]
    if "stiff_axial" in st:
        a = st["stiff_axial"]
        for name in sorted({c["solver"] for c in a["cases"]}):
            for tol, mk in zip(sorted({c["rtol"] for c in a["cases"]}), ("s", "o")):
                cs = [c for c in a["cases"] if c["solver"] == name and c["rtol"] == tol]
                ok = [c for c in cs if c.get("ok")]
                fail = [c for c in cs if c.get("ok") is False]
                lab = f"{name} rtol {tol:.0e}"
                ax[0].loglog([c["EA_N"] for c in ok], [c["num_steps"] for c in ok], mk + "-",
                             color=COLORS.get(name), mfc="none" if mk == "s" else None, label=lab)
                ax[1].loglog([c["EA_N"] for c in ok], [c["wall_s"] for c in ok], mk + "-",
                             color=COLORS.get(name), mfc="none" if mk == "s" else None, label=lab)
                if fail:
                    ax[0].loglog([c["EA_N"] for c in fail], [a["max_steps"]] * len(fail), "x", ms=12, mew=2,
                                 color=COLORS.get(name))
            est = [c for c in a["cases"] if c["solver"] == name and "steps_estimate" in c and c["rtol"] == a["cases"][0]["rtol"]]
            if est:
                c = a["stability_reach"][name]["along_stiffest_mode"]
                ax[0].loglog([e["EA_N"] for e in est], [e["steps_estimate"] for e in est], ":",
                             color=COLORS.get(name), label=f"{name} estimate omega_max T / {c:.2f}")
        ax[0].axhline(a["max_steps"], color="gray", lw=0.8, ls="--", label=f"max_steps = {a['max_steps']} (x: failed loudly)")
        ax[0].set(xlabel="axial stiffness EA [N]", ylabel="steps taken (accepted + rejected)",
                  title="(a) stiff axial modes: steps over a 1 s slew")
        ax[1].set(xlabel="axial stiffness EA [N]", ylabel="wall time of the run [s]",
                  title="(a) stiff axial modes: wall time (compiled)")
        fr = a["frequencies"]
        ea, om = np.array([f["EA_N"] for f in fr]), np.array([f["omega_max"] for f in fr])
        p = np.polyfit(np.log(ea), np.log(om), 1)
        sec = ax[0].secondary_xaxis("top", functions=(lambda x, p=p: np.exp(np.polyval(p, np.log(np.maximum(x, 1e-300)))),
                                                      lambda w, p=p: np.exp((np.log(np.maximum(w, 1e-300)) - p[1]) / p[0])))
        sec.set_xlabel("highest modal frequency omega_max [rad/s]")
    if "strain" in st:
        b = st["strain"]
        for r in b["runs"]:
            ax[2].semilogy(r["ts"], np.abs(np.asarray(r["tip_deflection"], float)) + 1e-300,
                           label=f"{r['strain']} strain (bend {r['n_bend']}, axial {r['n_axial']})")
        ax[2].axvline(b["t_spin_passes_omega_1"], color="gray", ls="--", lw=1,
                      label=f"spin passes omega_1 = {b['omega_1']:.2f} rad/s")
        if "growth_rate_fit" in b:
            lin = [r for r in b["runs"] if r["strain"] == "linear"][0]
            t0, t1 = b["growth_fit_window"]
            ts, d = np.asarray(lin["ts"]), np.abs(np.asarray(lin["tip_deflection"], float))
            d0 = d[np.argmin(np.abs(ts - t0))]
            tt = np.linspace(t0, t1, 20)
            ax[2].semilogy(tt, d0 * np.exp(b["growth_rate_theory"] * (tt - t0)), "k:",
                           label=f"exp(sqrt(W^2 - omega_1^2) t), {b['growth_rate_theory']:.2f} /s")
        ax[2].set_ylim(1e-6, None)
        ax[2].set(xlabel="t [s]", ylabel="|in-plane tip deflection| [m]", title="(b) spin-up: linear vs nonlinear strain")
    if "attitude" in st:
        c = st["attitude"]
        top = 2 * max([r["num_steps"] for r in c["runs"] if r["outcome"] == "completed"] or [1])
        for label, color in (("euler", "C3"), ("quaternion", "C0")):
            rs = [r for r in c["runs"] if r["model"] == label]
            x = [r["tilt"] if r["tilt"] > 0 else 1e-14 for r in rs]  # the exact pass drawn at 1e-14
            done = [r["outcome"] == "completed" for r in rs]
            val = lambda key, r, d: max(r[key], 1e-17) if d else np.nan  # noqa: E731  (NaN: a gap)
            ax[3].loglog(x, [r["num_steps"] if d else np.nan for r, d in zip(rs, done)], "o-", color=color,
                         label=f"{label}: completed")
            bad = [xx for xx, d in zip(x, done) if not d]
            if bad:
                ax[3].loglog(bad, [top] * len(bad), "x", ms=12, mew=2, color=color,
                             label=f"{label}: stopped (gimbal-lock SimulationError; drawn at the top)")
            ax[4].loglog(x, [val("energy_residual", r, d) for r, d in zip(rs, done)], "o-", color=color,
                         label=f"{label}: energy residual")
            ax[4].loglog(x, [val("momentum_drift", r, d) for r, d in zip(rs, done)], "s--", color=color,
                         mfc="none", label=f"{label}: |H - H0| / |H0|")
        for a_ in (ax[3], ax[4]):
            a_.invert_xaxis()
            a_.set_xlabel("closest approach to 90 deg (tilt) [rad]; 1e-14 = exact pass")
        ax[3].set(ylabel="steps taken", title=f"(c) attitude through the middle angle 90 deg ({c['t_end']:g} s, rtol 1e-8)")
        ax[4].set(ylabel="largest error over the run", title="(c) energy and angular momentum")
    if "loops" in st:
        d = st["loops"]
        for r in d["runs"]:
            ax[5].semilogy(r["ts"], np.maximum(r["residual"], 1e-17), label=r["label"])
        ax[5].set(xlabel="t [s]", ylabel="cut residual max|g| [m]",
                  title=f"(d) four-bar loop drift (rtol {d['rtol']:g}; loops.py)")
    if "energy_drift" in st:
        e = st["energy_drift"]
        for r in e["runs"]:
            ts, res = np.asarray(r["ts"]), np.abs(np.asarray(r["energy_residual"]))
            sel = ts > 0
            ax[6].loglog(ts[sel], np.maximum(res[sel], 1e-17), color=COLORS.get(r["solver"]),
                         label=f"{r['solver']} ({r['num_steps']} steps)")
        ax[6].set(xlabel="t [s]", ylabel="|energy residual| (of the energy scale)",
                  title=f"(e) double pendulum energy drift, rtol = atol = {e['rtol']:g}")
    if "gradients" in st:  # log10 on a linear axis: the values reach float64's largest
        f = st["gradients"]
        fin = [r for r in f["runs"] if r["finite"]]
        ax[7].plot([r["horizon"] for r in fin], [math.log10(r["abs_grad"]) for r in fin], "o-",
                   label="|d theta(T) / d theta0|, jax.grad")
        fd = [r for r in f["runs"] if "finite_difference" in r]
        ax[7].plot([r["horizon"] for r in fd], [math.log10(abs(r["finite_difference"])) for r in fd], "k+", ms=10,
                   label="central difference (h = 1e-5)")
        if "lyapunov_fit" in f:
            lf = f["lyapunov_fit"]
            tt = np.linspace(0.0, f["predicted_overflow_horizon"], 50)
            ax[7].plot(tt, (lf["log_c"] + lf["lambda_per_s"] * tt) / math.log(10), "k:",
                       label=f"fit exp({lf['lambda_per_s']:.2f} T): reaches float64's max at T = {f['predicted_overflow_horizon']:.0f} s")
        ax[7].axhline(FLOAT64_MAX_LOG / math.log(10), color="gray", lw=0.8, label="float64's largest value (1.8e308)")
        for r in f["runs"]:
            if not r["finite"]:
                ax[7].axvline(r["horizon"], color="C3", ls="--", label=f"T = {r['horizon']:g} s: gradient = {r['grad']}")
        ax[7].set(xlabel="horizon T [s]", ylabel="log10 |d final angle / d initial angle|",
                  title="(f) gradient through a chaotic double pendulum")
    for a_ in ax:
        a_.grid(True, which="both", alpha=0.3)
    cmd = "python experiments/stability.py" + (" --quick" if doc["config"]["quick"] else "")
    fig.suptitle(f"{cmd}   ({doc['machine']['cpu_model']}, {doc['machine']['cpu_count']} CPUs, float64)")
    common.save_figure(fig, path, dpi=90, rect=(0, 0, 1, 0.97), legend_fontsize=7)


def summary(doc) -> str:
    st, lines = doc["studies"], []
    if "stiff_axial" in st:
        a = st["stiff_axial"]
        lines.append("(a) stiff axial modes: " + ", ".join(
            f"{n} reach {v['along_stiffest_mode']:.2f}" for n, v in a["stability_reach"].items()))
        for c in a["cases"]:
            lines.append(f"    {c['solver']:8s} rtol {c['rtol']:.0e} EA {c['EA_N']:.2e} N (omega_max {c['omega_max']:.3g}): "
                         + (f"{c['num_steps']} steps" + (f" ({c['steps_over_estimate']:.2f} x estimate)" if "steps_over_estimate" in c else "")
                            + f", {c['wall_s']:.2f} s" if c.get("ok") else (c.get("message") or c.get("skipped", ""))[:110]))
    if "strain" in st:
        b = st["strain"]
        lines.append(f"(b) spin-up: omega_1 {b['omega_1']:.3f} rad/s passed at t = {b['t_spin_passes_omega_1']:.2f} s; "
                     f"linear growth {b.get('growth_rate_fit', float('nan')):.3f} /s vs theory {b['growth_rate_theory']:.3f}; "
                     f"max|tip| linear / nonlinear = {b.get('ratio_linear_to_nonlinear_max_tip', float('nan')):.3g}")
    if "attitude" in st:
        c = st["attitude"]
        for r in c["runs"]:
            lines.append(f"(c) {r['model']:10s} tilt {r['tilt']:.0e}: " + (
                f"{r['num_steps']} steps, energy {r['energy_residual']:.1e}, H {r['momentum_drift']:.1e}, attitude {r['attitude_error']:.1e}"
                if r["outcome"] == "completed" else r["message"][:110]))
        if "fixed_step_through_lock" in c:
            lines.append(f"(c) fixed steps landing on the lock: {c['fixed_step_through_lock']['outcome']}")
    if "loops" in st:
        for r in st["loops"]["runs"]:
            lines.append(f"(d) {r['label']:28s}: max|g| {r['max_residual']:.1e} m, |dE| {r['energy_error']:.1e} J, {r['num_steps']} steps")
    if "energy_drift" in st:
        for r in st["energy_drift"]["runs"]:
            lines.append(f"(e) {r['solver']:18s} over {r['horizon']:g} s: {r['num_steps']} steps, {r['wall_s']:.1f} s, "
                         f"max|residual| {r['max_abs_residual']:.2e}, drift ~ t^{(r['drift_exponent'] or float('nan')):.2f}")
    if "gradients" in st:
        f = st["gradients"]
        lf = f.get("lyapunov_fit", {})
        lines.append(f"(f) gradient: lambda {lf.get('lambda_per_s', float('nan')):.3f} /s, predicted overflow at "
                     f"T = {f.get('predicted_overflow_horizon', float('nan')):.0f} s, first non-finite at {f['first_nonfinite_horizon']}")
    return "\n".join(lines)


def main(argv=None):
    ap = common.parser(__doc__)
    ap.add_argument("--studies", nargs="+", default=list(STUDIES), choices=list(STUDIES),
                    help="which studies to run (default: all)")
    ap.add_argument("--grad-max-call", type=float, default=300.0,
                    help="(f): stop lengthening the horizon once one gradient took longer [s]")
    ap.add_argument("--replot", action="store_true",
                    help="only redraw stability.png from the stability.json in --out")
    args = ap.parse_args(argv)
    jpath, ppath = args.out / "stability.json", args.out / "stability.png"
    if args.replot:
        import json

        doc = json.loads(jpath.read_text())
        draw(doc, ppath)
        print(summary(doc))
        print(f"\nwrote {common.relative(ppath)} from {common.relative(jpath)}")
        return
    doc = {"command": "python experiments/stability.py" + (" --quick" if args.quick else ""),
           "config": common.config(args),
           "machine": common.machine_info(diffrax=diffrax.__version__, equinox=eqx.__version__),
           "studies": {}, "study_wall_s": {}}
    if jpath.exists() and set(args.studies) != set(STUDIES):  # some studies: keep the others' results
        import json

        prev = json.loads(jpath.read_text())
        if prev.get("config", {}).get("quick") == args.quick:
            rerun = {STUDIES[k] for k in args.studies}
            doc["studies"] = {k: v for k, v in prev.get("studies", {}).items() if k not in rerun}
            doc["study_wall_s"] = {k: v for k, v in prev.get("study_wall_s", {}).items() if k not in rerun}
            doc["kept_from_earlier_run"] = {"studies": sorted(doc["studies"]), "command": prev.get("command"),
                                            "git_commit": prev.get("machine", {}).get("git_commit"),
                                            "flexmb_dirty": prev.get("machine", {}).get("flexmb_dirty")}
    print(f"flexmb stability studies ({'quick' if args.quick else 'full'}): {' '.join(args.studies)}", flush=True)
    save = lambda: common.write_json(jpath, doc)  # noqa: E731
    t_start = time.perf_counter()
    runners = {"a": study_stiff_axial, "b": study_strain, "c": study_attitude, "d": study_loops,
               "e": study_energy_drift, "f": study_gradients}
    for key in args.studies:
        t0 = time.perf_counter()
        doc["studies"][STUDIES[key]] = {**runners[key](args), "git": common.git_info()}
        doc["study_wall_s"][STUDIES[key]] = time.perf_counter() - t0
        print(f"  ({key}) {STUDIES[key]} done in {doc['study_wall_s'][STUDIES[key]]:.0f} s", flush=True)
        save()  # finished studies are kept
    common.finish(doc, t_start, save, lambda: draw(doc, ppath), summary, (jpath, ppath))


if __name__ == "__main__":
    main()
