"""MuJoCo models (MJCF, or anything ``mujoco`` compiles) as a flexmb :class:`~flexmb.Scene`
(docs/robots.md). Needs the optional ``mujoco`` package.

The scene is read from the *compiled* ``mujoco.MjModel`` (MuJoCo resolves defaults, includes,
``fromto`` and inertias from geoms), at its reference configuration ``qpos0``:

* each MuJoCo body is a :class:`~flexmb.Body` of its name (``body_mass``, centre of mass
  ``body_ipos``, inertia ``R diag(body_inertia) R^T`` with ``R`` from ``body_iquat``); a body
  without joints is welded to its parent and merged into it (its origin and the sites on it
  kept as named points), into the inertial frame if the parent is the world;
* joints keep their names: ``hinge`` -> :func:`~flexmb.Revolute`, ``slide`` ->
  :func:`~flexmb.Prismatic`, ``ball`` -> :func:`~flexmb.Spherical`, ``free`` ->
  :func:`~flexmb.Free` (identity joint frame, so its translation is the world position). The
  flexmb joint frame sits at the joint's anchor ``jnt_pos`` with the body's orientation, so the
  flexmb body frame is the MuJoCo body frame moved to the anchor (centre of mass and points
  shifted by ``-jnt_pos``). Coordinates are measured from ``qpos0`` (a hinge's ``ref``);
* a body with several joints becomes a chain: each joint but the last carries a stand-in body
  named ``"<body>/<joint>"`` (the joints compose in the body's moving frame, as in MuJoCo) of
  ``massless`` times the mass and the largest moment of what it carries, as for massless URDF
  links (:func:`flexmb.io.from_urdf`): the accelerations change by about ``massless`` relative;
* ``dof_damping`` -> the joint damper, ``jnt_stiffness`` -> the joint spring with rest
  ``qpos_spring - qpos0`` (hinge and slide only); gravity from ``opt.gravity``.

Not read: contacts, joint limits, ``frictionloss``, actuators, tendons; refused: equality
constraints, armature (``dof_armature``; ``armature="ignore"`` drops it), springs or dampers
on ball and free joints, unnamed moving joints.

``mujoco`` is imported by :func:`from_mjcf` when called, not with the package.
"""

from __future__ import annotations

import os

import numpy as np

from ..scene import (Body, Free, NoGravity, Prismatic, Revolute, Scene, SceneError, Spherical,
                     UniformGravity)
from ._mass import combine_mass_properties, stand_in, subtree_scales

_FREE, _BALL, _SLIDE, _HINGE = 0, 1, 2, 3


def _quat(q):
    """The rotation matrix of MuJoCo's ``(w, x, y, z)``, in NumPy float64: the map of
    :func:`flexmb.core.quat_to_matrix` (agreeing to 1e-15), which is jax.numpy and so float32
    without ``jax_enable_x64``; scene data are float64 always (as in :mod:`flexmb.scene`)."""
    w, x, y, z = (float(v) for v in q / np.linalg.norm(q))
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _mujoco():
    """The optional ``mujoco`` module, imported when first needed (so that ``import flexmb``
    does not load MuJoCo and its GL modules)."""
    try:
        import mujoco
    except ImportError:  # pragma: no cover - exercised only without mujoco
        raise ImportError("flexmb.io.from_mjcf needs the mujoco package (pip install mujoco)") from None
    return mujoco


def _load(mujoco, source):
    if isinstance(source, mujoco.MjModel):
        return source
    try:
        if isinstance(source, str) and source.lstrip().startswith("<"):
            return mujoco.MjModel.from_xml_string(source)
        return mujoco.MjModel.from_xml_path(os.fspath(source))
    except ValueError as e:
        raise SceneError(f"MJCF: MuJoCo cannot compile the model: {e}") from None


def from_mjcf(source, *, armature: str = "error", massless: float = 1e-9) -> Scene:
    """A :class:`~flexmb.Scene` from an MJCF path, XML string or ``mujoco.MjModel`` (module
    docstring: the mapping). Body, joint and site names are MuJoCo's."""
    if armature not in ("error", "ignore"):
        raise SceneError(f"from_mjcf: argument 'armature' must be 'error' or 'ignore', got {armature!r}")
    mujoco = _mujoco()
    m = _load(mujoco, source)
    if m.neq:
        raise SceneError(f"MJCF: equality constraints {[m.equality(i).name for i in range(m.neq)]} are not "
                         "supported (flexmb's loops are cut joints: build them with flexmb.Cut)")
    bname = [m.body(b).name or f"body{b}" for b in range(m.nbody)]
    sites = {}
    for s in range(m.nsite):
        sites.setdefault(int(m.site_bodyid[s]), []).append((m.site(s).name, np.array(m.site_pos[s], float)))

    owner = {0: (None, np.zeros(3), np.eye(3))}  # MuJoCo body -> (flexmb body, pose of its frame there)
    parts, points, joints, order = {}, {}, [], []
    for b in range(1, m.nbody):
        ob, p, R = owner[int(m.body_parentid[b])]
        P, Rm = p + R @ m.body_pos[b], R @ _quat(m.body_quat[b])
        name = bname[b]
        nj, j0 = int(m.body_jntnum[b]), int(m.body_jntadr[b])
        for k in range(nj):
            j = j0 + k
            jname, jtype = m.joint(j).name, int(m.jnt_type[j])
            where = f"joint '{jname}'" if jname else f"body '{name}': joint {k}"
            if not jname:
                raise SceneError(f"{where} has no name (name it in the MJCF: joints are matched by name)")
            child = name if k == nj - 1 else f"{name}/{jname}"
            qa, da = int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
            nv = {_FREE: 6, _BALL: 3}.get(jtype, 1)
            if armature == "error" and np.any(m.dof_armature[da:da + nv] != 0):
                raise SceneError(f"{where}: field 'armature' is {m.dof_armature[da:da + nv].tolist()}; flexmb has "
                                 "no rotor inertia term (pass armature='ignore' to drop it)")
            c, kk = m.dof_damping[da:da + nv], float(m.jnt_stiffness[j])
            anchor = np.array(m.jnt_pos[j], float)
            if jtype == _FREE:
                if ob is not None:
                    raise SceneError(f"{where}: a free joint below body '{ob}' (flexmb's conversions to MuJoCo "
                                     "need free joints on children of the world)")
                joints.append(Free(jname, child))
                anchor = np.zeros(3)
                P, Rm = np.zeros(3), np.eye(3)
            else:
                kw = dict(position=P + Rm @ anchor, orientation=Rm)
                axis = np.array(m.jnt_axis[j], float)
                if jtype in (_HINGE, _SLIDE):
                    kw.update(damping=float(c[0]) or None, stiffness=kk or None,
                              rest=(float(m.qpos_spring[qa] - m.qpos0[qa]) if kk else None))
                    ctor = Revolute if jtype == _HINGE else Prismatic
                    joints.append(ctor(jname, ob, child, axis, **kw))
                else:
                    joints.append(Spherical(jname, ob, child, **kw))
            if jtype in (_FREE, _BALL) and (np.any(c != 0) or kk != 0):
                raise SceneError(f"{where}: fields 'damping'/'stiffness' on a {('free', 'ball')[jtype]} joint are "
                                 "not supported")
            parts[child], points[child] = [], {}
            order.append(child)
            ob, P, Rm = child, -anchor, np.eye(3)
        owner[b] = (ob, P, Rm)
        if ob is None:
            continue
        Ri = Rm @ _quat(m.body_iquat[b])
        parts[ob].append((float(m.body_mass[b]), P + Rm @ m.body_ipos[b], Ri @ np.diag(m.body_inertia[b]) @ Ri.T))
        if nj == 0:
            points[ob][name] = P
        for sname, spos in sites.get(b, []):
            if sname and sname not in points[ob]:
                points[ob][sname] = P + Rm @ spos
    if not joints:
        raise SceneError("MJCF: nothing moves: no body has a joint")

    own = {b: combine_mass_properties(parts[b]) for b in order}
    scales = subtree_scales(order, {j.child: j.parent for j in joints}, own)
    bodies = []
    for name in order:
        mass, com, inertia = own[name]
        if mass <= 0:
            if scales[name][0] <= 0:
                raise SceneError(f"body '{name}' and every body it carries are massless: its joint moves no mass")
            mass, com, inertia = stand_in(float(massless), scales[name])
        bodies.append(Body(name, mass, com, inertia, points=points[name]))
    g = np.array(m.opt.gravity, float)
    gravity = NoGravity() if (m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_GRAVITY)) or not g.any() \
        else UniformGravity(g)
    return Scene(bodies, joints, gravity).validated()
