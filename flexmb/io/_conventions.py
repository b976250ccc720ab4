"""States, efforts and accelerations between flexmb, Pinocchio and MuJoCo (docs/robots.md).

Joints are matched by name (:func:`flexmb.io.from_urdf` keeps URDF joint names, and so do
Pinocchio and MuJoCo). Every flexmb joint with free coordinates must have a counterpart of the
same kind and vice versa; a :class:`~flexmb.SceneError` names the joint otherwise.

**flexmb** (:class:`~flexmb.State`): a free joint's ``q`` is ``(x, y, z)``, the child frame's
origin in the joint frame (fixed on the parent), then the unit quaternion ``(w, x, y, z)`` of
the child frame relative to the joint frame, ``R``. Its ``u`` is ``(xdot, ydot, zdot)`` (the
origin's velocity in the joint frame, the plain time derivative of the translations) and the
child's angular velocity relative to the parent in child-frame axes, ``omega``. Efforts are
dual to ``u`` (power ``effort . u``): the force on the child origin in joint-frame axes and the
torque in child-frame axes; accelerations are ``du/dt``. Revolute and prismatic joints: the
angle or displacement, its rate, the effort, the acceleration.

**Pinocchio** free flyer: ``q = (x, y, z, qx, qy, qz, qw)`` (same position, quaternion scalar
last), ``v = (R^T xdot, omega)`` (both in the child's *local* frame), ``tau = (R^T f, torque)``,
``a = dv/dt``, so that ``a_lin = R^T xddot - omega x v_lin``. Spherical: ``q`` the quaternion
scalar last, ``v`` = ``omega``. Unbounded revolute joints (``continuous`` in URDF;
``JointModelRUB*``, ``nq = 2``): ``q = (cos angle, sin angle)``.

**MuJoCo** free joint (a child of the world only): ``qpos = (position, quaternion w x y z)`` of
the body frame in the *world*, ``qvel = (world linear velocity of the body origin, omega in
body axes)``, ``qfrc`` likewise (world force, body torque), ``qacc = d qvel/dt``. For a flexmb
free joint at the root with joint frame ``(p_J, R_J)``: position ``p_J + R_J x``, orientation
``R_J R``, linear velocity, force and acceleration ``R_J`` times flexmb's (the identity for
the URDF import). Hinge and slide joints: ``qpos - qpos0`` (``qpos0`` the joint's ``ref``) is
flexmb's coordinate. Ball: quaternion ``w x y z`` and body angular velocity, as flexmb.

All functions use ``jax.numpy`` (they work under ``jit`` and ``vmap``, and take leading batch
axes); pass ``np.asarray(...)`` of the result to Pinocchio or MuJoCo.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..core import quat_multiply, quat_to_matrix
from ..model import Model, State
from ..scene import SceneError

REVOLUTE, PRISMATIC, UNBOUNDED, FREE, BALL = "revolute", "prismatic", "unbounded revolute", "free", "spherical"

_PIN_KINDS = {
    **{f"JointModel{k}": REVOLUTE for k in ("RX", "RY", "RZ", "RevoluteUnaligned")},
    **{f"JointModel{k}": PRISMATIC for k in ("PX", "PY", "PZ", "PrismaticUnaligned")},
    **{f"JointModel{k}": UNBOUNDED for k in ("RUBX", "RUBY", "RUBZ", "RevoluteUnboundedUnaligned")},
    "JointModelFreeFlyer": FREE, "JointModelSpherical": BALL,
}
#: flexmb's one-coordinate joints by coordinate name (Revolute, Prismatic, one-axis General)
_SCALAR_COORDS = {"angle": REVOLUTE, "rx": REVOLUTE, "ry": REVOLUTE, "rz": REVOLUTE,
                  "disp": PRISMATIC, "x": PRISMATIC, "y": PRISMATIC, "z": PRISMATIC}


# ---- quaternion helpers (w, x, y, z; flexmb.core's quat_to_matrix and quat_multiply) ----------

def _matrix_quat(R):
    """``(w, x, y, z)`` of a concrete rotation matrix (NumPy; for constant joint frames)."""
    R = np.asarray(R, float)
    w = np.sqrt(max(0.0, 1 + np.trace(R))) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def _mv(R, v):
    return jnp.einsum("...ij,...j->...i", R, v)


def _mtv(R, v):
    return jnp.einsum("...ji,...j->...i", R, v)


# ---- the joint map --------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class _Entry:
    name: str
    kind: str
    fq: np.ndarray      # flexmb q entries (free: x, y, z, then w, x, y, z)
    fu: np.ndarray      # flexmb u entries (free: 3 translations, 3 rotation rates)
    oq: np.ndarray      # the other library's q entries
    ov: np.ndarray      # its v entries
    p_J: object = None  # MuJoCo free joints: the flexmb joint frame
    R_J: object = None
    q_J: object = None
    q0: object = None   # MuJoCo hinge/slide: qpos0


def _flexmb_joints(model: Model):
    """``{joint: (kind, q entries, u entries)}`` of every joint with free coordinates."""
    st = model.topo.state
    coords = {}
    for (j, c) in st.v_index:
        coords.setdefault(j, []).append(c)
    out = {}
    for j, cs in coords.items():
        if j not in model.joint_names:
            raise SceneError(f"conversion: flexible body '{j}' has modal coordinates, which Pinocchio and "
                             "MuJoCo do not have")
        fq = np.concatenate([np.arange(*_span(st.q_index[(j, c)])) for c in cs])
        fu = np.concatenate([np.arange(*_span(st.v_index[(j, c)])) for c in cs])
        if cs == ["x", "y", "z", "rotation"]:
            kind = FREE
        elif cs == ["rotation"]:
            kind = BALL
        elif len(cs) == 1 and cs[0] in _SCALAR_COORDS:
            kind = _SCALAR_COORDS[cs[0]]
        else:
            raise SceneError(f"conversion: joint '{j}' has coordinates {cs}; only revolute, prismatic, "
                             "spherical (quaternion) and free (quaternion) joints have a counterpart")
        out[j] = (kind, fq, fu)
    return out


def _span(index):
    i0, n = index
    return i0, i0 + n


def _match(model, other, what):
    ours = _flexmb_joints(model)
    entries = []
    for name, (kind, oq, ov, extra) in other.items():
        if name not in ours:
            raise SceneError(f"conversion: {what} joint '{name}' has no flexmb joint of that name with free "
                             f"coordinates (flexmb joints: {sorted(ours)})")
        fkind, fq, fu = ours[name]
        if not (fkind == kind or (fkind == REVOLUTE and kind == UNBOUNDED)):
            raise SceneError(f"conversion: joint '{name}' is a {fkind} joint in flexmb but a {kind} joint in {what}")
        entries.append(_Entry(name, kind, fq, fu, oq, ov, **extra))
    missing = sorted(set(ours) - set(other))
    if missing:
        raise SceneError(f"conversion: flexmb joints {missing} have no {what} joint of that name")
    return entries


def _pin_map(model, pin_model):
    other = {}
    for i in range(1, pin_model.njoints):
        jm = pin_model.joints[i]
        name, short = pin_model.names[i], jm.shortname()
        kind = _PIN_KINDS.get(short)
        if kind is None:
            raise SceneError(f"conversion: Pinocchio joint '{name}' is a {short}, which has no flexmb counterpart")
        other[name] = (kind, np.arange(jm.idx_q, jm.idx_q + jm.nq), np.arange(jm.idx_v, jm.idx_v + jm.nv), {})
    return _match(model, other, "Pinocchio")


def _mj_map(model, mj_model):
    other = {}
    root = model.topo.tree.S
    for i in range(mj_model.njnt):
        name = mj_model.joint(i).name
        jtype, qa, da = int(mj_model.jnt_type[i]), int(mj_model.jnt_qposadr[i]), int(mj_model.jnt_dofadr[i])
        extra = {}
        if jtype == 0:  # mjJNT_FREE
            kind, nq, nv = FREE, 7, 6
            if name in model.joint_names:
                slot = int(model.topo.names.slot_of_body[model.joint_index(name)])
                if int(model.topo.tree.parent[slot]) != root:
                    raise SceneError(f"conversion: joint '{name}' is a free joint below another body in flexmb; "
                                     "MuJoCo's free joints connect a body to the world")
                R_J = model.joint_orientation[slot]
                extra = dict(p_J=model.joint_position[slot], R_J=R_J, q_J=jnp.asarray(_matrix_quat(R_J)))
        elif jtype == 1:  # mjJNT_BALL
            kind, nq, nv = BALL, 4, 3
        else:  # slide, hinge
            kind, nq, nv = (PRISMATIC if jtype == 2 else REVOLUTE), 1, 1
            extra = dict(q0=float(mj_model.qpos0[qa]))
        if not name:
            raise SceneError(f"conversion: MuJoCo joint {i} has no name (joints are matched by name)")
        other[name] = (kind, np.arange(qa, qa + nq), np.arange(da, da + nv), extra)
    return _match(model, other, "MuJoCo")


def _assemble(pieces, n, what):
    """One vector ``[..., n]`` from ``(indices, values)`` pieces that cover ``0..n-1`` once."""
    idx = np.concatenate([np.asarray(i) for i, _ in pieces]) if pieces else np.zeros(0, int)
    if sorted(idx.tolist()) != list(range(n)):
        raise SceneError(f"conversion: the matched joints do not cover the {n} entries of {what}")
    vals = jnp.concatenate([v for _, v in pieces], -1)
    return vals[..., np.argsort(idx)]


def _arr(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def _translation_quat(x, e):
    return x[..., e.fq[:3]], x[..., e.fq[3:]]


# ---- Pinocchio ----------------------------------------------------------------------------

def to_pinocchio(model: Model, pin_model, state: State):
    """``(q, v)`` of Pinocchio's ``pin_model`` from a flexmb state (module docstring)."""
    q, u = _arr(state.q), _arr(state.u)
    qp, vp = [], []
    for e in _pin_map(model, pin_model):
        if e.kind == FREE:
            t, quat = _translation_quat(q, e)
            R = quat_to_matrix(quat)
            qp.append((e.oq, jnp.concatenate([t, quat[..., 1:], quat[..., :1]], -1)))
            vp.append((e.ov, jnp.concatenate([_mtv(R, u[..., e.fu[:3]]), u[..., e.fu[3:]]], -1)))
        elif e.kind == BALL:
            quat = q[..., e.fq]
            qp.append((e.oq, jnp.concatenate([quat[..., 1:], quat[..., :1]], -1)))
            vp.append((e.ov, u[..., e.fu]))
        elif e.kind == UNBOUNDED:
            a = q[..., e.fq]
            qp.append((e.oq, jnp.concatenate([jnp.cos(a), jnp.sin(a)], -1)))
            vp.append((e.ov, u[..., e.fu]))
        else:
            qp.append((e.oq, q[..., e.fq]))
            vp.append((e.ov, u[..., e.fu]))
    return _assemble(qp, pin_model.nq, "Pinocchio's q"), _assemble(vp, pin_model.nv, "Pinocchio's v")


def from_pinocchio(model: Model, pin_model, q, v) -> State:
    """The flexmb state of Pinocchio's ``(q, v)`` (quaternions normalised)."""
    q, v = _arr(q), _arr(v)
    fq, fu = [], []
    for e in _pin_map(model, pin_model):
        if e.kind in (FREE, BALL):
            qq = q[..., e.oq]
            xyzw = qq[..., -4:]
            quat = jnp.concatenate([xyzw[..., 3:], xyzw[..., :3]], -1)
            quat = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
            if e.kind == FREE:
                R = quat_to_matrix(quat)
                fq.append((e.fq, jnp.concatenate([qq[..., :3], quat], -1)))
                fu.append((e.fu, jnp.concatenate([_mv(R, v[..., e.ov[:3]]), v[..., e.ov[3:]]], -1)))
            else:
                fq.append((e.fq, quat))
                fu.append((e.fu, v[..., e.ov]))
        elif e.kind == UNBOUNDED:
            cs = q[..., e.oq]
            fq.append((e.fq, jnp.arctan2(cs[..., 1:], cs[..., :1])))
            fu.append((e.fu, v[..., e.ov]))
        else:
            fq.append((e.fq, q[..., e.oq]))
            fu.append((e.fu, v[..., e.ov]))
    return State(_assemble(fq, model.nq, "flexmb's q"), _assemble(fu, model.nv, "flexmb's u"))


def _pin_dual(model, pin_model, quat_of, x, to_pin, accel=None):
    """Efforts (``accel=None``) or accelerations between flexmb and Pinocchio; ``quat_of(e)``
    the free joint's flexmb quaternion, ``accel(e) = (omega, v_lin)`` in Pinocchio's frame."""
    x = _arr(x)
    out = []
    for e in _pin_map(model, pin_model):
        src, dst = (e.fu, e.ov) if to_pin else (e.ov, e.fu)
        if e.kind != FREE:
            out.append((dst, x[..., src]))
            continue
        R = quat_to_matrix(quat_of(e))
        lin, ang = x[..., src[:3]], x[..., src[3:]]
        if to_pin:
            lin = _mtv(R, lin)
            if accel is not None:
                omega, v_lin = accel(e)
                lin = lin - jnp.cross(omega, v_lin)
        else:
            if accel is not None:
                omega, v_lin = accel(e)
                lin = lin + jnp.cross(omega, v_lin)
            lin = _mv(R, lin)
        out.append((dst, jnp.concatenate([lin, ang], -1)))
    return _assemble(out, pin_model.nv if to_pin else model.nv, "the efforts or accelerations")


def _pin_quat(q, e):
    xyzw = _arr(q)[..., e.oq[3:]]
    return jnp.concatenate([xyzw[..., 3:], xyzw[..., :3]], -1)


def to_pinocchio_effort(model: Model, pin_model, state: State, effort):
    """Pinocchio's ``tau`` of a flexmb effort (``u``-shaped) at ``state``: a free joint's force
    turned into the child frame, ``R^T f``."""
    return _pin_dual(model, pin_model, lambda e: _arr(state.q)[..., e.fq[3:]], effort, True)


def from_pinocchio_effort(model: Model, pin_model, q, tau):
    """The flexmb effort of Pinocchio's ``tau`` at Pinocchio's ``q``: ``f = R tau_lin``."""
    return _pin_dual(model, pin_model, lambda e: _pin_quat(q, e), tau, False)


def to_pinocchio_acceleration(model: Model, pin_model, state: State, udot):
    """Pinocchio's ``a = dv/dt`` of flexmb's ``udot`` at ``state``: for a free joint
    ``a_lin = R^T xddot - omega x (R^T xdot)``, ``a_ang = d omega/dt``."""
    q, u = _arr(state.q), _arr(state.u)

    def accel(e):
        R = quat_to_matrix(q[..., e.fq[3:]])
        return u[..., e.fu[3:]], _mtv(R, u[..., e.fu[:3]])

    return _pin_dual(model, pin_model, lambda e: q[..., e.fq[3:]], udot, True, accel)


def from_pinocchio_acceleration(model: Model, pin_model, q, v, a):
    """flexmb's ``udot`` of Pinocchio's ``a`` at ``(q, v)``: ``xddot = R (a_lin + omega x v_lin)``."""
    v = _arr(v)
    return _pin_dual(model, pin_model, lambda e: _pin_quat(q, e), a, False,
                     lambda e: (v[..., e.ov[3:]], v[..., e.ov[:3]]))


# ---- MuJoCo -------------------------------------------------------------------------------

def to_mujoco(model: Model, mj_model, state: State):
    """``(qpos, qvel)`` of ``mj_model`` (a ``mujoco.MjModel``) from a flexmb state."""
    q, u = _arr(state.q), _arr(state.u)
    qp, vp = [], []
    for e in _mj_map(model, mj_model):
        if e.kind == FREE:
            t, quat = _translation_quat(q, e)
            pos = e.p_J + _mv(e.R_J, t)
            quat = quat_multiply(jnp.broadcast_to(e.q_J, quat.shape), quat)
            qp.append((e.oq, jnp.concatenate([pos, quat], -1)))
            vp.append((e.ov, jnp.concatenate([_mv(e.R_J, u[..., e.fu[:3]]), u[..., e.fu[3:]]], -1)))
        elif e.kind == BALL:
            qp.append((e.oq, q[..., e.fq]))
            vp.append((e.ov, u[..., e.fu]))
        else:
            qp.append((e.oq, q[..., e.fq] + e.q0))
            vp.append((e.ov, u[..., e.fu]))
    return _assemble(qp, mj_model.nq, "MuJoCo's qpos"), _assemble(vp, mj_model.nv, "MuJoCo's qvel")


def from_mujoco(model: Model, mj_model, qpos, qvel) -> State:
    """The flexmb state of MuJoCo's ``(qpos, qvel)`` (quaternions normalised)."""
    qpos, qvel = _arr(qpos), _arr(qvel)
    fq, fu = [], []
    for e in _mj_map(model, mj_model):
        if e.kind in (FREE, BALL):
            quat = qpos[..., e.oq[-4:]]
            quat = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
            if e.kind == FREE:
                t = _mtv(e.R_J, qpos[..., e.oq[:3]] - e.p_J)
                conj = e.q_J * jnp.array([1.0, -1.0, -1.0, -1.0])
                quat = quat_multiply(jnp.broadcast_to(conj, quat.shape), quat)
                fq.append((e.fq, jnp.concatenate([t, quat], -1)))
                fu.append((e.fu, jnp.concatenate([_mtv(e.R_J, qvel[..., e.ov[:3]]), qvel[..., e.ov[3:]]], -1)))
            else:
                fq.append((e.fq, quat))
                fu.append((e.fu, qvel[..., e.ov]))
        else:
            fq.append((e.fq, qpos[..., e.oq] - e.q0))
            fu.append((e.fu, qvel[..., e.ov]))
    return State(_assemble(fq, model.nq, "flexmb's q"), _assemble(fu, model.nv, "flexmb's u"))


def _mj_dual(model, mj_model, x, to_mj):
    x = _arr(x)
    out = []
    for e in _mj_map(model, mj_model):
        src, dst = (e.fu, e.ov) if to_mj else (e.ov, e.fu)
        if e.kind == FREE:
            lin = (_mv if to_mj else _mtv)(e.R_J, x[..., src[:3]])
            out.append((dst, jnp.concatenate([lin, x[..., src[3:]]], -1)))
        else:
            out.append((dst, x[..., src]))
    return _assemble(out, mj_model.nv if to_mj else model.nv, "the efforts or accelerations")


def to_mujoco_effort(model: Model, mj_model, effort):
    """MuJoCo's generalised force (``qfrc_applied``-shaped) of a flexmb effort: a root free
    joint's force in world axes (``R_J f``), its torque in body axes."""
    return _mj_dual(model, mj_model, effort, True)


def from_mujoco_effort(model: Model, mj_model, qfrc):
    """The flexmb effort of a MuJoCo generalised force (``qfrc_applied``, ``qfrc_actuator``...)."""
    return _mj_dual(model, mj_model, qfrc, False)


def to_mujoco_acceleration(model: Model, mj_model, udot):
    """MuJoCo's ``qacc`` of flexmb's ``udot`` (``R_J`` on a root free joint's translation)."""
    return _mj_dual(model, mj_model, udot, True)


def from_mujoco_acceleration(model: Model, mj_model, qacc):
    """flexmb's ``udot`` of MuJoCo's ``qacc``."""
    return _mj_dual(model, mj_model, qacc, False)
