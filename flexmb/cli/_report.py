"""What an engineer looks at after a run, for any scene: peak joint efforts and reactions,
flexible bodies' deflections and their settling, the energy audit; plus a scene's own
outputs (:data:`flexmb.cli.CASES`).

All from the :class:`flexmb.Trajectory` and the public functions; NumPy results, written to
``summary.json`` by ``flexmb run``.
"""

from __future__ import annotations

import numpy as np

import jax

from .. import deflections
from ..model import State

#: a signal has settled when it stays within this fraction of its largest excursion from its
#: final value (and the time after which it does is its settling time)
SETTLING_FRACTION = 0.05
#: the final value is the mean over this last fraction of the record, and a signal must stay
#: in its band at least that long to count as settled
SETTLING_TAIL = 0.1


def settling_time(ts, x, fraction=SETTLING_FRACTION, tail=SETTLING_TAIL):
    """The first saved time after which ``x`` (``[T]``, or ``[T, k]``: rows as vectors) stays
    within ``fraction`` of its largest excursion from its final value ``x_f``:
    ``|x(t) - x_f| <= fraction * max_t |x(t) - x_f|`` from then on, with ``x_f`` the mean of
    the last ``tail`` of the record. A signal that settles to an offset (a static deflection
    under a steady load) settles to that offset. ``ts[0]`` for a constant signal; NaN if it
    leaves the band within the last ``tail`` of the record (not settled within the run)."""
    ts = np.asarray(ts, float)
    a = np.asarray(x, float)
    a = a.reshape(a.shape[0], -1)
    n_tail = max(1, int(round(tail * a.shape[0])))
    dev = np.linalg.norm(a - a[-n_tail:].mean(0), axis=-1)
    band = fraction * float(dev.max(initial=0.0))
    out = np.nonzero(dev > band)[0]
    if out.size == 0:
        return float(ts[0])
    if out[-1] >= a.shape[0] - n_tail:
        return float("nan")
    return float(ts[out[-1] + 1])


def point_deflections(model, traj):
    """Deflections of every named point in its body's undeformed frame ``[T, P, 3]`` (zero on
    rigid bodies): :func:`flexmb.deflections` at each saved state."""
    n = int(np.sum(np.all(np.isfinite(np.asarray(traj.q)), -1)))
    q, u = np.asarray(traj.q)[:n], np.asarray(traj.u)[:n]
    ts = np.asarray(traj.ts)[:n]
    f = jax.jit(jax.vmap(lambda q, u, t: deflections(model, State(q, u), t)[0]))
    return ts, np.asarray(f(q, u, ts))


def summary(model, traj, flexible_points=None) -> dict:
    """The generic report of a run (NumPy numbers; see the module docstring)."""
    ts = np.asarray(traj.ts, float)
    ok = np.all(np.isfinite(np.asarray(traj.q)), -1)
    out = {"status": traj.failure() if int(np.asarray(traj.status)) else "ok",
           "t_reached": float(np.asarray(traj.failed_at)), "steps": int(np.asarray(traj.num_steps)),
           "saved_times": int(ts.size)}
    if np.asarray(traj.energy_residual).size:
        out["max_energy_residual"] = float(np.nanmax(np.abs(np.asarray(traj.energy_residual)[ok])))
    eff = np.asarray(traj.effort)[ok]
    efforts = {}
    for (j, c), (i0, n) in traj.v_index.items():
        v = np.abs(eff[:, i0:i0 + n]).max(initial=0.0)
        if v > 0:
            efforts[f"{j}.{c}"] = float(v)
    out["peak_effort"] = efforts
    rf, rt = np.asarray(traj.reaction_force)[ok], np.asarray(traj.reaction_torque)[ok]
    out["peak_reaction"] = {
        j: {"force": float(np.linalg.norm(rf[:, i], axis=-1).max(initial=0.0)),
            "torque": float(np.linalg.norm(rt[:, i], axis=-1).max(initial=0.0))}
        for i, j in enumerate(traj.joint_names)}
    pts = list(traj.point_names)
    if pts:
        tsd, d = point_deflections(model, traj)
        defl = {}
        for k, p in enumerate(pts):
            mag = np.linalg.norm(d[:, k], axis=-1)
            if mag.max(initial=0.0) == 0.0 or (flexible_points is not None and p not in flexible_points):
                continue
            i = int(np.argmax(mag))
            defl[p] = {"peak": float(mag[i]), "at": float(tsd[i]), "final": float(mag[-1]),
                       "settling_time": settling_time(tsd, d[:, k])}
        out["deflection"] = defl
    return out


def format_summary(s: dict, units: dict | None = None) -> str:
    """A few lines of text of :func:`summary` (and a scene's own outputs under ``"scene"``)."""
    lines = [f"  status: {s['status']}, {s['steps']} steps, {s['saved_times']} saved times"]
    if "max_energy_residual" in s:
        lines.append(f"  energy audit: max |energy residual| {s['max_energy_residual']:.1e} (relative)")
    for p, d in s.get("deflection", {}).items():
        st = d["settling_time"]
        lines.append(f"  deflection at '{p}': peak {d['peak'] * 1e3:.3g} mm at t = {d['at']:.3g} s, "
                     f"final {d['final'] * 1e3:.3g} mm, settled (within 5 % of its excursion) "
                     + ("not by the end" if st != st else f"at t = {st:.3g} s"))
    if s["peak_effort"]:
        top = sorted(s["peak_effort"].items(), key=lambda kv: -kv[1])[:6]
        lines.append("  peak joint efforts: " + ", ".join(f"{k} {v:.3g}" for k, v in top))
    react = sorted(s["peak_reaction"].items(), key=lambda kv: -kv[1]["torque"])[:3]
    if react:
        lines.append("  peak reactions: " + ", ".join(
            f"{j} {r['force']:.3g} N / {r['torque']:.3g} N m" for j, r in react))
    for k, v in s.get("scene", {}).items():
        lines.append(f"  {k}: {v:.4g}" if isinstance(v, float) else f"  {k}: {v}")
    return "\n".join(lines)
