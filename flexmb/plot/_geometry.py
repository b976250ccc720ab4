"""What a picture of a scene draws, in numbers: the deformed shape of every body at a set of
times, as inertial points (NumPy; no matplotlib here).

Each body is drawn from a template in its own frame, built once per call from the model:

* a **rigid body**: segments from its joint (the frame origin) to each child's joint on it and
  to each of its named points (to its centre of mass if it has neither), and a marker at the
  centre of mass;
* a **beam** (or tether): its axis sampled at ``stations`` points ``(x, 0, 0)``, ``0 <= x <=
  length``; a **plate**: lines of a grid over its mid-plane; a **modal body** (user-supplied
  modes): its sample points. Each station ``r`` carries its translation shapes ``Phi(r)``
  (:attr:`flexmb.FlexData.shape_at`), so it is drawn at ``D + T (r + s Phi(r) delta)`` with the
  body's pose ``(D, T)``, its modal coordinates ``delta`` and ``s`` = ``scale_deflection``;
  named points and child joints on it move with their own shapes (the model's
  ``point_modes`` and ``attach_disp``).

Poses and modal coordinates come from the trajectory (``body_position``, ``body_attitude`` and
``q``, no computation), or, for a :class:`flexmb.State` or a trajectory simulated with
``outputs=False``, from :func:`flexmb.kinematics` mapped over the frames with ``jax.vmap``
(one compiled program per model structure and power-of-two batch size). An exaggerated
deflection (``scale_deflection != 1``) also moves the bodies a flexible body carries: their
poses are rebuilt root to leaf with the attachment's deflection and rotation
(``attach_disp``, ``attach_rot``) scaled, in NumPy.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from .._outputs import kinematics
from .._simulate import Trajectory
from ..model import State, body_values
from ..scene import SceneError

#: stations along a beam, and grid lines per side of a plate (each sampled at ``stations``)
STATIONS = 25
PLATE_LINES = 5


@dataclasses.dataclass(frozen=True)
class Geometry:
    """The drawn shape of a scene at ``F`` frames (inertial axes, metres).

    Attributes:
        t: time of each frame ``[F]``; index: the trajectory's saved index of each frame
            (``-1`` for a :class:`flexmb.State`).
        bodies: the drawn bodies (scene order); kind: ``{body: "rigid" | "beam" | "plate" |
            "modal"}``.
        lines: ``{body: [polyline [F, K, 3], ...]}``: a rigid body's segments, a beam's axis,
            a plate's grid lines (deformed; deflection scaled by ``scale_deflection``).
        samples: ``{body: [F, Q, 3]}`` the sample points of modal bodies (deformed).
        joints: ``{body: [F, 3]}`` each drawn body's frame origin (its joint).
        com: ``{body: [F, 3]}`` the centre of mass of each drawn rigid body.
        points: ``{point: [F, 3]}`` the named points of the drawn bodies (deformed).
        travel: ``[(child, [F, 2, 3])]``: for a child whose frame origin leaves its mount on the
            parent (a sliding or free joint), the segment from the mount to the origin.
        anchors: ``[A, 3]`` joints fixed in the inertial frame (roots that do not move).
        scale_deflection: the factor on every modal deflection.
        failed_at: the time a failed solve reached (None when it did not fail or for a State).
        reason: why it failed, in words (``""`` if it did not).
    """

    t: np.ndarray
    index: np.ndarray
    bodies: tuple
    kind: dict
    lines: dict
    samples: dict
    joints: dict
    com: dict
    points: dict
    travel: list
    anchors: np.ndarray
    scale_deflection: float
    failed_at: float | None = None
    reason: str = ""

    @property
    def n_frames(self) -> int:
        return int(self.t.shape[0])

    def all_points(self, frame=None) -> np.ndarray:
        """Every drawn point ``[F, M, 3]`` (``frame``: of that frame only, ``[M, 3]``)."""
        parts = [p for ls in self.lines.values() for p in ls] + list(self.samples.values())
        parts += [v[:, None] for d in (self.joints, self.com, self.points) for v in d.values()]
        parts += [seg for _, seg in self.travel]
        if not parts:
            return np.zeros((self.n_frames, 0, 3)) if frame is None else np.zeros((0, 3))
        allp = np.concatenate(parts, axis=1)
        return allp if frame is None else allp[frame]


def _single(traj: Trajectory):
    if np.ndim(traj.ts) != 1:
        raise SceneError(f"flexmb.plot: one trajectory at a time, got a batch of shape {np.shape(traj.ts)[:-1]} "
                         "(pick one: jax.tree.map(lambda a: a[i], traj))")


def frame_indices(traj: Trajectory, frames=None) -> np.ndarray:
    """The saved indices to draw: ``None`` every saved time up to the failure; an ``int`` that
    many, evenly spaced over them (at most one per saved time); or a sequence of indices."""
    _single(traj)
    n = int(np.shape(traj.ts)[0])
    finite = np.isfinite(np.asarray(traj.q)).all(-1) if np.size(traj.q) else np.ones(n, bool)
    good = np.nonzero(finite)[0]
    if good.size == 0:
        raise SceneError("flexmb.plot: the trajectory has no finite saved state to draw")
    last = int(good[-1])
    if frames is None:
        return np.arange(last + 1)
    if isinstance(frames, (int, np.integer)) and not isinstance(frames, bool):
        if frames < 1:
            raise SceneError(f"flexmb.plot: frames must be at least 1, got {frames}")
        k = min(int(frames), last + 1)
        return np.unique(np.round(np.linspace(0, last, k)).astype(int)) if k > 1 else np.array([last])
    idx = np.asarray(frames, int).ravel()
    if idx.size == 0 or np.any(idx < -n) or np.any(idx >= n):
        raise SceneError(f"flexmb.plot: frame indices must lie in [-{n}, {n}), got {idx.tolist()}")
    return np.where(idx < 0, idx + n, idx)


def nearest_index(traj: Trajectory, index_or_t) -> int:
    """A saved index: an ``int`` is one (negative from the end); a float is a time, and the
    nearest saved time is taken."""
    _single(traj)
    n = int(np.shape(traj.ts)[0])
    if isinstance(index_or_t, (int, np.integer)) and not isinstance(index_or_t, bool):
        i = int(index_or_t)
        if not -n <= i < n:
            raise SceneError(f"flexmb.plot: saved index {i} is out of range ({n} saved times)")
        return i % n
    t = float(index_or_t)
    return int(np.argmin(np.abs(np.asarray(traj.ts, float) - t)))


def _poses_from_kinematics(model, q, u, t):
    """``(D [F, N, 3], T [F, N, 3, 3], modal coordinates [F, S, n])`` by :func:`flexmb.kinematics`
    mapped over the frames."""
    sb = model.topo.names.slot_of_body

    def one(qi, ui, ti):
        kin = kinematics(model, State(qi, ui), ti, accelerations=False)
        return kin.D, kin.T, kin.coords.q[:, 6:]

    F = q.shape[0]
    pad = max(16, 1 << max(0, F - 1).bit_length()) - F  # a few batch sizes: a few compiles
    last = lambda x: np.concatenate([x, np.repeat(x[-1:], pad, 0)]) if pad else x  # noqa: E731
    D, T, modes = jax.vmap(one)(last(q), last(u), last(t))
    D, T, modes = (np.asarray(x, float)[:F] for x in (D, T, modes))
    return D[:, sb], T[:, sb], modes


def _source(model, source, index_or_t, frames):
    """Times, saved indices, poses ``D [F, N, 3]``, ``T [F, N, 3, 3]`` and modal coordinates
    ``{body: [F, n_b]}`` of the frames, and the failure, from a trajectory or a state."""
    flex = model.topo.flex
    names = model.body_names
    if isinstance(source, State):
        q = np.atleast_2d(np.asarray(source.q, float))
        u = np.atleast_2d(np.asarray(source.u, float))
        if q.shape[0] != 1:
            raise SceneError("flexmb.plot: one state at a time (q of shape [nq])")
        t = np.array([0.0 if index_or_t is None else float(index_or_t)])
        D, T, modes = _poses_from_kinematics(model, q, u, t)
        slot = {b: int(model.topo.names.slot_of_body[i]) for i, b in enumerate(names)}
        delta = {b: modes[:, slot[b], :flex.data[b].n_modes] for b in flex.names}
        return t, np.array([-1]), D, T, delta, None, "", (q, u)
    if not isinstance(source, Trajectory):
        raise SceneError(f"flexmb.plot: expected a flexmb.Trajectory or flexmb.State, got {type(source).__name__}")
    _single(source)
    if tuple(source.body_names) != tuple(names):
        raise SceneError("flexmb.plot: the trajectory is not of this model (its bodies are "
                         f"{list(source.body_names)}, the model's {list(names)})")
    idx = frame_indices(source, frames) if index_or_t is None else np.array([nearest_index(source, index_or_t)])
    t = np.asarray(source.ts, float)[idx]
    q = np.asarray(source.q, float)[idx]
    D = np.asarray(source.body_position, float)
    if D.ndim == 3 and D.shape[1] == len(names):
        D, T = D[idx], np.asarray(source.body_attitude, float)[idx]
        delta = {}
        for b in flex.names:
            fd = flex.data[b]
            cols = []
            for mode in fd.mode_names:
                i0, _ = source.q_index.get((b, mode), (None, 1))
                cols.append(q[:, i0] if i0 is not None else np.zeros(len(idx)))
            delta[b] = np.stack(cols, -1) if cols else np.zeros((len(idx), 0))
    u = np.asarray(source.u, float)[idx]
    if not (D.ndim == 3 and D.shape[1] == len(names)):  # simulated with outputs=False: from the state
        D, T, modes = _poses_from_kinematics(model, q, u, t)
        slot = {b: int(model.topo.names.slot_of_body[i]) for i, b in enumerate(names)}
        delta = {b: modes[:, slot[b], :flex.data[b].n_modes] for b in flex.names}
    failed = int(np.asarray(source.status)) != 0
    failed_at = float(np.asarray(source.failed_at)) if failed else None
    return t, idx, D, T, delta, failed_at, (source.failure() if failed else ""), (q, u)


def _rotvec(theta):
    """``exp([theta]x)`` ``[..., 3, 3]`` (Rodrigues; the series near zero)."""
    a2 = np.sum(theta * theta, -1)
    small = a2 < 1e-8
    a2s = np.where(small, 1.0, a2)
    a = np.sqrt(a2s)
    s1 = np.where(small, 1.0 - a2 / 6.0 + a2 * a2 / 120.0, np.sin(a) / a)
    s2 = np.where(small, 0.5 - a2 / 24.0 + a2 * a2 / 720.0, (1.0 - np.cos(a)) / a2s)
    x, y, z = theta[..., 0], theta[..., 1], theta[..., 2]
    zero = np.zeros_like(x)
    K = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)
    return np.eye(3) + s1[..., None, None] * K + s2[..., None, None] * (K @ K)


def _carried(model, D, T, delta, s):
    """The poses with every flexible body's deflection ``s`` times larger, so that the bodies
    it carries stay on it: a child's joint frame on a flexible parent moves by ``Phi_a delta``
    and turns by ``exp([Psi_a delta]x)`` (docs/formulation.md §7); here by ``s`` times that,
    the rest of each joint's relative pose (its own motion) kept, parents before children."""
    topo = model.topo
    names = model.body_names
    slot_of_body = np.asarray(topo.names.slot_of_body)
    body_of_slot = {int(sl): i for i, sl in enumerate(slot_of_body)}
    parent_slot = np.asarray(topo.tree.parent)
    disp = np.asarray(body_values(model, model.attach_disp), float)
    rot = np.asarray(body_values(model, model.attach_rot), float)
    D2, T2 = D.copy(), T.copy()
    for c in sorted(range(len(names)), key=lambda i: int(slot_of_body[i])):  # parents first
        p = body_of_slot.get(int(parent_slot[slot_of_body[c]]))
        if p is None:
            continue
        Tp_t = np.swapaxes(T[:, p], -1, -2)
        d = np.einsum("fij,fj->fi", Tp_t, D[:, c] - D[:, p])
        R = Tp_t @ T[:, c]
        dp = delta.get(names[p])
        if dp is not None and dp.shape[-1]:
            n = dp.shape[-1]
            d = d + (s - 1.0) * np.einsum("in,fn->fi", disp[c][:, :n], dp)
            psi = np.einsum("in,fn->fi", rot[c][:, :n], dp)
            R = _rotvec(s * psi) @ np.swapaxes(_rotvec(psi), -1, -2) @ R
        D2[:, c] = D2[:, p] + np.einsum("fij,fj->fi", T2[:, p], d)
        T2[:, c] = T2[:, p] @ R
    return D2, T2


def _templates(model, bodies, stations, plate_lines):
    """Per body, in its own frame: polylines ``[(r [K, 3], Phi [K, 3, n])]``, sample points,
    centre of mass, named points ``{name: (r, Phi)}`` and child mounts ``{child: (r, Phi)}``."""
    topo = model.topo
    names = model.body_names
    n_pad = topo.flex.n_modes
    slot_of_body = np.asarray(topo.names.slot_of_body)
    body_of_slot = {int(s): i for i, s in enumerate(slot_of_body)}
    parent_slot = np.asarray(topo.tree.parent)
    joint_pos = np.asarray(body_values(model, model.joint_position), float)
    com = np.asarray(body_values(model, model.com), float)
    pts = np.asarray(model.points, float)
    point_modes = np.asarray(model.point_modes, float)
    attach = np.asarray(body_values(model, model.attach_disp), float) if n_pad else None
    point_body = [body_of_slot[int(s)] for s in np.asarray(topo.names.point_slot)]
    out = {}
    for i, b in enumerate(names):
        fd = topo.flex.data.get(b)
        n = fd.n_modes if fd is not None else 0
        zero = np.zeros((3, n))
        children = [j for j in range(len(names)) if int(parent_slot[slot_of_body[j]]) == int(slot_of_body[i])]
        mounts = {names[j]: (joint_pos[j], attach[j][:, :n] if n else zero) for j in children}
        named = {model.point_names[p]: (pts[p], point_modes[p][:, :n] if n else zero)
                 for p in range(len(point_body)) if point_body[p] == i}
        tpl = {"kind": "rigid", "lines": [], "samples": None, "com": None, "mounts": mounts,
               "points": named, "n": n}
        if fd is None:
            ends = [r for r, _ in mounts.values()] + [r for r, _ in named.values()]
            ends = [r for r in ends if np.linalg.norm(r) > 0] or ([com[i]] if np.linalg.norm(com[i]) > 0 else [])
            ends = [r for k, r in enumerate(ends) if not any(np.allclose(r, e, rtol=0, atol=1e-12) for e in ends[:k])]
            tpl["lines"] = [(np.stack([np.zeros(3), r]), np.zeros((2, 3, 0))) for r in ends]
            tpl["com"] = com[i]
        elif fd.kind == "beam":
            r = np.zeros((stations, 3))
            r[:, 0] = np.linspace(0.0, fd.length, stations)
            tpl.update(kind="beam", lines=[(r, np.stack([fd.shape_at(ri)[0] for ri in r]))])
        elif fd.kind == "plate":
            xs = np.linspace(0.0, fd.length, stations)
            ys = np.linspace(-fd.width / 2, fd.width / 2, stations)
            lines = []
            for y in np.linspace(-fd.width / 2, fd.width / 2, plate_lines):
                lines.append(np.stack([xs, np.full_like(xs, y), 0 * xs], -1))
            for x in np.linspace(0.0, fd.length, plate_lines):
                lines.append(np.stack([np.full_like(ys, x), ys, 0 * ys], -1))
            cache = {}

            def shape(r):
                key = (round(float(r[0]), 12), round(float(r[1]), 12))
                if key not in cache:
                    cache[key] = fd.shape_at(r)[0]
                return cache[key]

            tpl.update(kind="plate", lines=[(ln, np.stack([shape(ri) for ri in ln])) for ln in lines])
        else:  # user-supplied modes: known at the sample points only
            tpl.update(kind="modal", samples=(np.asarray(fd.r, float), np.asarray(fd.Phi, float)))
        out[b] = tpl
    return out


def _place(D, T, r, Phi, delta, s):
    """Inertial points ``[F, K, 3]`` of body-frame points ``r [K, 3]`` with shapes ``Phi [K, 3, n]``."""
    local = np.broadcast_to(r, (D.shape[0],) + r.shape)
    if Phi.shape[-1] and delta is not None and delta.shape[-1]:
        local = local + s * np.einsum("kin,fn->fki", Phi, delta)
    return D[:, None, :] + np.einsum("fij,fkj->fki", T, local)


def _auto_scale(model, templates, delta, bodies):
    """A round factor (1, 2, 5 x 10^k, at least 1) that makes the largest modal deflection
    about a tenth of its body's size."""
    best = None
    for b in bodies:
        tpl = templates[b]
        if tpl["kind"] == "rigid" or b not in delta:
            continue
        shapes = [Phi for _, Phi in tpl["lines"]] + ([tpl["samples"][1]] if tpl["samples"] else [])
        base = [r for r, _ in tpl["lines"]] + ([tpl["samples"][0]] if tpl["samples"] else [])
        size = max(np.ptp(np.concatenate(base), axis=0).max(), 1e-12)
        peak = max(float(np.abs(np.einsum("kin,fn->fki", Phi, delta[b])).max(initial=0.0)) for Phi in shapes)
        if peak > 0:
            ratio = 0.1 * size / peak
            best = ratio if best is None else min(best, ratio)
    if best is None or best <= 1:
        return 1.0
    k = math.floor(math.log10(best))
    mant = best / 10**k
    return float((5 if mant >= 5 else 2 if mant >= 2 else 1) * 10**k)


def geometry(model, source, index_or_t=None, *, frames=None, bodies=None, scale_deflection=1.0,
             stations: int = STATIONS, plate_lines: int = PLATE_LINES) -> Geometry:
    """The drawn shape of ``model`` (:class:`Geometry`) at the frames of ``source``.

    Args:
        model: the compiled model the trajectory or state belongs to.
        source: a :class:`flexmb.Trajectory` or a :class:`flexmb.State`.
        index_or_t: one frame: a saved index (``int``) or a time (``float``, the nearest saved
            time) of a trajectory; the time of a state (for prescribed motions; default 0).
            ``None`` (trajectory): the frames chosen by ``frames``.
        frames: ``None`` every saved time (up to a failure), an ``int`` that many evenly spaced,
            or a sequence of saved indices.
        bodies: names of the bodies to draw (default all).
        scale_deflection: factor on every modal deflection (1: true scale); ``"auto"``: a round
            factor that makes the largest deflection about a tenth of its body's size.
        stations: points along each beam (and along each plate grid line).
        plate_lines: grid lines per side of a plate.
    """
    names = model.body_names
    chosen = tuple(names) if bodies is None else tuple(bodies)
    unknown = [b for b in chosen if b not in names]
    if unknown:
        raise SceneError(f"flexmb.plot: unknown bodies {unknown} (bodies: {list(names)})")
    chosen = tuple(b for b in names if b in chosen)
    if int(stations) < 2:
        raise SceneError(f"flexmb.plot: stations must be at least 2, got {stations}")
    t, idx, D, T, delta, failed_at, reason, (q, u) = _source(model, source, index_or_t, frames)
    templates = _templates(model, chosen, int(stations), max(2, int(plate_lines)))
    if isinstance(scale_deflection, str):
        if scale_deflection != "auto":
            raise SceneError(f"flexmb.plot: scale_deflection must be a number or 'auto', got {scale_deflection!r}")
        s = _auto_scale(model, templates, delta, chosen)
    else:
        s = float(scale_deflection)
        if not np.isfinite(s):
            raise SceneError(f"flexmb.plot: scale_deflection must be finite, got {scale_deflection!r}")
    if s != 1.0 and any(templates[b]["mounts"] for b in model.topo.flex.names):
        D, T = _carried(model, D, T, delta, s)
    parent_slot = np.asarray(model.topo.tree.parent)
    slot_of_body = np.asarray(model.topo.names.slot_of_body)
    body_of_slot = {int(sl): i for i, sl in enumerate(slot_of_body)}
    moving = np.asarray(model.topo.state.free) | np.asarray(model.topo.state.prescribed_mask)
    lines, samples, joints, com, points, travel = {}, {}, {}, {}, {}, []
    anchors = []
    for i, b in enumerate(names):
        tpl = templates[b]
        Di, Ti, di = D[:, i], T[:, i], delta.get(b)
        if b in chosen:
            joints[b] = Di
            lines[b] = [_place(Di, Ti, r, Phi, di, s) for r, Phi in tpl["lines"]]
            if tpl["samples"] is not None:
                samples[b] = _place(Di, Ti, *tpl["samples"], di, s)
            if tpl["com"] is not None:
                com[b] = _place(Di, Ti, tpl["com"][None], np.zeros((1, 3, 0)), None, s)[:, 0]
            for p, (r, Phi) in tpl["points"].items():
                points[p] = _place(Di, Ti, r[None], Phi[None], di, s)[:, 0]
        for child, (r, Phi) in tpl["mounts"].items():
            if child not in chosen:
                continue
            mount = _place(Di, Ti, r[None], Phi[None], di, s)[:, 0]
            origin = D[:, names.index(child)]
            if np.nanmax(np.linalg.norm(origin - mount, axis=-1), initial=0.0) > 1e-9 * max(1.0, np.nanmax(np.abs(mount), initial=0.0)):
                travel.append((child, np.stack([mount, origin], 1)))
        p = int(parent_slot[slot_of_body[i]])
        sl = int(slot_of_body[i])
        if b in chosen and p not in body_of_slot and not (moving[sl, :3].any()):
            anchors.append(Di[0])  # a root joint that cannot translate: fixed in the inertial frame
    return Geometry(t=t, index=idx, bodies=chosen, kind={b: templates[b]["kind"] for b in chosen},
                    lines=lines, samples=samples, joints=joints, com=com, points=points, travel=travel,
                    anchors=np.array(anchors).reshape(-1, 3), scale_deflection=s,
                    failed_at=failed_at, reason=reason)
