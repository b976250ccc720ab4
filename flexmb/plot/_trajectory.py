"""Figures of a :class:`flexmb.Trajectory` over time: joint coordinates and rates by kind (with
units), named points, energies and the energy-balance residual; a joint's reaction wrench.
matplotlib is imported inside the functions (an optional dependency).

Units follow the coordinate's name: angles (``angle``, ``angle1``, ``angle2``, ``rx``, ``ry``,
``rz``) in rad, translations (``x``, ``y``, ``z``, ``disp``) in m, quaternion rotations
(``rotation``) as their four components with the body angular velocity (rad/s) as rate; modal
coordinates of beams and plates (``axial1``, ``bend_y1``, ``w1_1``, ...) in m (torsion modes in
rad: the shapes are dimensionless), those of user-supplied modes (``mode1``, ...) in the model's
units.
"""

from __future__ import annotations

import re

import numpy as np

from .._simulate import Trajectory
from ..scene import SceneError

ANGLES = ("angle", "angle1", "angle2", "rx", "ry", "rz")
TRANSLATIONS = ("x", "y", "z", "disp")
#: the panels of coordinates: key -> (title, unit of q, unit of u)
GROUPS = {
    "angle": ("joint angles", "rad", "rad/s"),
    "translation": ("joint translations", "m", "m/s"),
    "rotation": ("joint rotations (quaternion w, x, y, z)", "\u2013", "rad/s"),
    "modal": ("modal coordinates", None, None),
}
_MODAL_LENGTH = re.compile(r"^(axial|bend_y|bend_z)\d+$|^[uvw]\d+_\d+$")
_MODAL_ANGLE = re.compile(r"^torsion\d+$")
LINESTYLES = ("-", "--", ":", "-.")


def _kind(coordinate: str):
    """``(group, unit of q, unit of u)`` of a coordinate by its name."""
    if coordinate in ANGLES:
        return "angle", "rad", "rad/s"
    if coordinate in TRANSLATIONS:
        return "translation", "m", "m/s"
    if coordinate == "rotation":
        return "rotation", "\u2013", "rad/s"
    if _MODAL_LENGTH.match(coordinate):
        return "modal", "m", "m/s"
    if _MODAL_ANGLE.match(coordinate):
        return "modal", "rad", "rad/s"
    return "modal", "model units", "model units/s"


def _single(traj):
    if not isinstance(traj, Trajectory):
        raise SceneError(f"flexmb.plot: expected a flexmb.Trajectory, got {type(traj).__name__}")
    if np.ndim(traj.ts) != 1:
        raise SceneError(f"flexmb.plot: one trajectory at a time, got a batch of shape {np.shape(traj.ts)[:-1]} "
                         "(pick one: jax.tree.map(lambda a: a[i], traj))")


def _select(traj: Trajectory, joints):
    """The ``(joint, coordinate)`` keys to plot, in state order."""
    keys = sorted(traj.q_index, key=lambda k: traj.q_index[k][0])
    if joints is None:
        return keys
    if isinstance(joints, str):
        joints = [joints]
    out = []
    for j in joints:
        if isinstance(j, tuple):
            if j not in traj.q_index:
                raise SceneError(f"flexmb.plot.trajectory: no free coordinate {j} (coordinates: {keys})")
            out.append(j)
        else:
            found = [k for k in keys if k[0] == j]
            if not found:
                raise SceneError(f"flexmb.plot.trajectory: '{j}' has no free coordinates (joints and flexible "
                                 f"bodies with coordinates: {sorted({k[0] for k in keys})})")
            out += found
    return [k for k in keys if k in out]


def _mark_failure(ax, traj):
    if int(np.asarray(traj.status)) != 0:
        t = float(np.asarray(traj.failed_at))
        ax.axvline(t, color="#d62728", lw=1.0, ls=":")
        ax.axvspan(t, float(np.nanmax(np.asarray(traj.ts))), color="#d62728", alpha=0.07, lw=0)


def _legend(ax, n):
    if n:
        ax.legend(fontsize=7, ncol=1 if n <= 5 else 2, loc="best", framealpha=0.8, handlelength=1.8)


def trajectory(traj: Trajectory, *, joints=None, points=None, energy: bool = True, rates: bool = True,
               max_lines: int = 10, title: str | None = None, figsize=None):
    """A figure of a trajectory over time (returns the matplotlib ``Figure``).

    One row per kind of coordinate (joint angles, translations, quaternion rotations, modal
    coordinates), the coordinates on the left and their rates on the right; then the named
    points (components over time, and their paths in the plane of their two largest
    extents); then the energies (kinetic, potential, their sum, the work dissipated and the
    work done on the system, and the balance ``E + dissipated - work``) and the audit's
    energy residual. A failed solve is marked from the time it reached on (red) and its reason
    given in the title.

    Args:
        joints: what to plot: ``None`` every free coordinate; names of joints (and of flexible
            bodies, for their modal coordinates) or ``(joint, coordinate)`` pairs; ``[]`` none.
        points: named points to plot (``None``: all, at most ``max_lines``; ``[]``: none).
        energy: the energy and residual row.
        rates: the rates column.
        max_lines: the most lines in one panel (the first ones; the panel says how many are
            left out).
        title: the figure's title (default: the run's time span and saved times).
    """
    import matplotlib.pyplot as plt

    _single(traj)
    ts = np.asarray(traj.ts, float)
    q, u = np.asarray(traj.q, float), np.asarray(traj.u, float)
    keys = _select(traj, joints)
    groups = {}
    for k in keys:
        groups.setdefault(_kind(k[1])[0], []).append(k)
    pnames = list(traj.point_names) if points is None else ([points] if isinstance(points, str) else list(points))
    for p in pnames:
        if p not in traj.point_names:
            raise SceneError(f"flexmb.plot.trajectory: unknown point '{p}' (points: {list(traj.point_names)})")
    pos = np.asarray(traj.point_position, float)
    if pos.ndim != 3 or pos.shape[1] != len(traj.point_names):
        pnames = []  # simulated with outputs=False
    if points is None:
        pnames = pnames[:max_lines]
    rows = [g for g in GROUPS if g in groups] + (["points"] if pnames else []) + (["energy"] if energy else [])
    if not rows:
        raise SceneError("flexmb.plot.trajectory: nothing to plot (no coordinates, points or energy)")
    ncol = 2
    fig = plt.figure(figsize=figsize or (10.5, 2.55 * len(rows) + 0.9))
    gs = fig.add_gridspec(len(rows), ncol, hspace=0.55, wspace=0.28)
    time_axes = []
    first = None

    def time_ax(r, c):
        nonlocal first
        ax = fig.add_subplot(gs[r, c], sharex=first)
        first = first or ax
        time_axes.append(ax)
        ax.grid(True, lw=0.4, alpha=0.5)
        ax.tick_params(labelsize=8)
        return ax

    for r, g in enumerate(rows):
        if g in GROUPS:
            ks = groups[g]
            name, _, _ = GROUPS[g]
            qunits = sorted({_kind(k[1])[1] for k in ks})
            uunits = sorted({_kind(k[1])[2] for k in ks})
            lines = []  # (label, q column, u column or None)
            for k in ks:
                i0, n = traj.q_index[k]
                v0, nv = traj.v_index.get(k, (None, 0))
                if n == 1:
                    lines.append((f"{k[0]}.{k[1]}", q[:, i0], u[:, v0] if v0 is not None else None))
                else:  # quaternion: four components; rate: body angular velocity
                    for c, lab in enumerate("wxyz"):
                        lines.append((f"{k[0]}.{lab}", q[:, i0 + c], None))
                    for c, lab in enumerate("xyz"):
                        lines.append((f"{k[0]}.\u03c9{lab}", None, u[:, v0 + c] if v0 is not None else None))
            shown = lines[:max_lines] if g != "rotation" else lines[:2 * max_lines]
            left = len(lines) - len(shown)
            axq = time_ax(r, 0)
            nq_lines = 0
            for c, (lab, qc, _) in enumerate(shown):
                if qc is not None:
                    axq.plot(ts, qc, lw=1.2, label=lab)
                    nq_lines += 1
            axq.set_title(name + (f" (first {len(shown)} of {len(lines)})" if left else ""), fontsize=9)
            axq.set_ylabel(f"[{', '.join(qunits)}]" if g != "rotation" else "[\u2013]", fontsize=8)
            _legend(axq, nq_lines)
            if rates:
                axu = time_ax(r, 1)
                nu_lines = 0
                for lab, qc, uc in shown:
                    if uc is not None:
                        axu.plot(ts, uc, lw=1.2, label=lab if qc is None else None)
                        nu_lines += qc is None
                axu.set_title(("rates" if g != "rotation" else "angular velocity (body axes)") + f" of the {name.split(' (')[0]}",
                              fontsize=9)
                axu.set_ylabel(f"[{', '.join(uunits)}]", fontsize=8)
                _legend(axu, nu_lines)
        elif g == "points":
            axp = time_ax(r, 0)
            for c, p in enumerate(pnames):
                x = pos[:, traj.point_names.index(p)]
                color = f"C{c % 10}"
                for k, ls in zip(range(3), LINESTYLES):
                    axp.plot(ts, x[:, k], color=color, ls=ls, lw=1.2, label=f"{p}.{'xyz'[k]}")
            axp.set_title("named points: inertial position (x solid, y dashed, z dotted)", fontsize=9)
            axp.set_ylabel("[m]", fontsize=8)
            _legend(axp, 3 * len(pnames) if len(pnames) <= 3 else 0)
            axpath = fig.add_subplot(gs[r, 1])
            sel = pos[:, [traj.point_names.index(p) for p in pnames]]
            ext = np.nan_to_num(np.nanmax(sel, (0, 1)) - np.nanmin(sel, (0, 1)))
            h, v = sorted(np.argsort(ext)[-2:])
            for c, p in enumerate(pnames):
                x = pos[:, traj.point_names.index(p)]
                axpath.plot(x[:, h], x[:, v], color=f"C{c % 10}", lw=1.2, label=p)
                ok = np.nonzero(np.isfinite(x).all(-1))[0]
                if ok.size:
                    axpath.plot(*x[ok[0], [h, v]], "o", color=f"C{c % 10}", ms=4)
                    axpath.plot(*x[ok[-1], [h, v]], "s", color=f"C{c % 10}", ms=4)
            axpath.set_aspect("equal", adjustable="datalim")
            axpath.set_xlabel(f"{'xyz'[h]} [m]", fontsize=8)
            axpath.set_ylabel(f"{'xyz'[v]} [m]", fontsize=8)
            axpath.set_title("paths of the named points (\u25cb start, \u25a1 end)", fontsize=9)
            axpath.grid(True, lw=0.4, alpha=0.5)
            axpath.tick_params(labelsize=8)
            _legend(axpath, len(pnames))
        else:  # energy
            axe = time_ax(r, 0)
            K, P = np.asarray(traj.kinetic, float), np.asarray(traj.potential, float)
            w, W = np.asarray(traj.dissipated, float), np.asarray(traj.work, float)
            axe.plot(ts, K, lw=1.2, label="kinetic K")
            axe.plot(ts, P, lw=1.2, label="potential P")
            axe.plot(ts, K + P, lw=1.6, color="k", label="E = K + P")
            if np.any(np.nan_to_num(w)):
                axe.plot(ts, w, lw=1.2, label="dissipated")
            audited = np.isfinite(W).any()
            if audited and np.any(np.nan_to_num(W)):
                axe.plot(ts, W, lw=1.2, label="work done on it")
            if audited:
                axe.plot(ts, K + P + w - W, lw=1.2, ls="--", color="0.4", label="E + dissipated \u2212 work")
            axe.set_title("energy", fontsize=9)
            axe.set_ylabel("[J]", fontsize=8)
            _legend(axe, 6)
            axr = time_ax(r, 1)
            res = np.asarray(traj.energy_residual, float)
            if np.isfinite(res).any():
                axr.plot(ts, res, lw=1.2, color="C3")
                peak = float(np.nanmax(np.abs(res)))
                axr.set_title(f"energy residual (balance change / energy scale), max |.| = {peak:.2g}", fontsize=9)
                axr.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
                axr.yaxis.get_offset_text().set_fontsize(7)
            else:
                axr.text(0.5, 0.5, "not audited (simulate(..., audit=False))", ha="center", va="center",
                         transform=axr.transAxes, fontsize=8, color="0.4")
                axr.set_title("energy residual", fontsize=9)
            axr.set_ylabel("[\u2013]", fontsize=8)
    for ax in time_axes:
        _mark_failure(ax, traj)
    bottom = {}
    for ax in time_axes:  # the time label on the lowest time axis of each column
        col = ax.get_subplotspec().colspan.start
        if col not in bottom or ax.get_subplotspec().rowspan.start > bottom[col].get_subplotspec().rowspan.start:
            bottom[col] = ax
    for ax in bottom.values():
        ax.set_xlabel("t [s]", fontsize=9)
    finite = np.isfinite(ts)
    head = title or (f"trajectory: t = {ts[finite][0]:.4g} to {ts[finite][-1]:.4g} s, {len(ts)} saved times"
                     if finite.any() else "trajectory")
    failed = int(np.asarray(traj.status)) != 0
    fig.suptitle(head, fontsize=11, y=0.995)
    if failed:
        fig.text(0.5, 0.965 - 0.2 / max(len(rows), 1), traj.failure(), ha="center", va="top", color="#d62728",
                 fontsize=9)
    fig.subplots_adjust(left=0.07, right=0.98, top=1 - 0.55 / fig.get_figheight(), bottom=0.45 / fig.get_figheight() + 0.02)
    return fig


def reactions(traj: Trajectory, joint: str, *, title: str | None = None, figsize=(10.5, 3.2)):
    """A figure of the constraint force and torque ``joint`` exerts on its child body
    (inertial axes; for a cut joint at the child's frame B) over time, with their magnitudes."""
    import matplotlib.pyplot as plt

    _single(traj)
    force, torque = (np.asarray(x, float) for x in traj.reaction(joint))
    if force.ndim != 2:
        raise SceneError("flexmb.plot.reactions: the trajectory has no reactions (simulated with outputs=False)")
    ts = np.asarray(traj.ts, float)
    fig, axes = plt.subplots(1, 2, figsize=figsize, sharex=True)
    for ax, x, name, unit in ((axes[0], force, "force", "N"), (axes[1], torque, "torque", "N m")):
        for k in range(3):
            ax.plot(ts, x[:, k], lw=1.2, label="xyz"[k])
        ax.plot(ts, np.linalg.norm(x, axis=-1), lw=1.4, color="k", ls="--", label="|.|")
        ax.set_title(f"reaction {name} of joint '{joint}' on its child (inertial axes)", fontsize=9)
        ax.set_ylabel(f"[{unit}]", fontsize=8)
        ax.set_xlabel("t [s]", fontsize=9)
        ax.grid(True, lw=0.4, alpha=0.5)
        ax.tick_params(labelsize=8)
        ax.legend(fontsize=7, ncol=4)
        _mark_failure(ax, traj)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return fig
