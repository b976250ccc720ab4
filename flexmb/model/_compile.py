"""``compile_scene``: a validated scene laid out in padded, level-ordered arrays
(docs/formulation.md §1), as a short pipeline of builders:

1. :func:`_slots` — tree levels, chunks of wide levels, each body's slot (:mod:`._layout`);
2. :func:`_body_arrays` — inertia and, for flexible bodies, modal invariants and strain
   quadrature (:mod:`flexmb.scene` discretises them, beams with their attachment shapes at the
   scene's :meth:`~flexmb.Scene.attachment_points`);
3. :func:`_joint_arrays` — joint frames, axes, springs, dampers and the coordinates' kinds;
4. :func:`_state_index` — how ``(q, u)`` maps onto the slots' coordinates;
5. :func:`_point_arrays`, :func:`_gravity` and :func:`compile_cuts` (:mod:`._cuts`), and the
   joints' ``prescribed_args`` as arrays (``Model.prescribed_args``);
6. the runs of steps of one block width (:func:`._layout.level_runs`) and the records of
   :class:`Topology`.

Nothing here is traced: it is NumPy, run once per scene.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..scene import CentralGravity, NoGravity, Scene, SceneError, Tether, UniformGravity
from ..scene._flexible import FLEXIBLE_TYPES, invariants
from ..scene._frames import matrix_to_quat
from ._cuts import compile_cuts
from ._layout import chunk_width, level_runs, tree_levels
from ._types import (
    NDOF, FlexLayout, Gravity, Model, Names, StateIndex, Topology, TreeLayout,
)


def _slots(scene, level_width):
    """Levels (chunked where wide), ``L``, ``W`` and each body's slot."""
    order = tuple(b.name for b in scene.bodies)
    levels = tree_levels({j.child: j.parent for j in scene.joints}, order)
    width = chunk_width([len(lv) for lv in levels], level_width)
    chunked = width < max(len(lv) for lv in levels)
    if chunked:
        levels = [lv[i:i + width] for lv in levels for i in range(0, len(lv), width)]
    L, W = len(levels), max(len(lv) for lv in levels)
    slot_of = {b: l * W + w for l, lv in enumerate(levels) for w, b in enumerate(lv)}
    return L, W, chunked, slot_of


def _body_arrays(scene, slot_of, flex, S, n):
    """Per-slot inertia (rigid properties of flexible bodies too), modal invariants, stiffness,
    damping and the nonlinear-strain quadrature (padded: zeros, unit modal padding)."""
    nq_strain = max((fd.strain_weight.shape[0] for fd in flex.values()), default=0)
    c = max((fd.strain_quad.shape[0] for fd in flex.values() if fd.strain_weight.shape[0]), default=0)
    a = dict(
        mass=np.ones(S), com=np.zeros((S, 3)), inertia=np.tile(np.eye(3), (S, 1, 1)),
        modal_S1=np.zeros((S, 3, n)), modal_A=np.zeros((S, 3, 3, n)), modal_B=np.zeros((S, n, n, 3, 3)),
        modal_stiffness=np.zeros((S, n, n)), modal_damping=np.zeros((S, n, n)),
        strain_weight=np.zeros((S, nq_strain, c, c)), strain_axial=np.zeros((S, nq_strain, c, n)),
        strain_slope=np.zeros((S, nq_strain, 2, n)), strain_quad=np.zeros((S, c, 2, 2)),
        strain_nonlinear=np.zeros(S),
    )
    modal_pad = np.ones((S, n))
    for body in scene.bodies:
        s = slot_of[body.name]
        if body.name not in flex:
            a["mass"][s], a["com"][s], a["inertia"][s] = body.mass, body.com, body.inertia
            continue
        fd = flex[body.name]
        k = fd.n_modes
        a["mass"][s], a["com"][s], a["inertia"][s] = fd.rigid_properties()
        S1, A, B = invariants(fd)
        a["modal_S1"][s, :, :k], a["modal_A"][s, :, :, :k], a["modal_B"][s, :k, :k] = S1, A, B
        a["modal_stiffness"][s, :k, :k], a["modal_damping"][s, :k, :k] = fd.stiffness, fd.damping
        nqs, cs = fd.strain_weight.shape[0], fd.strain_quad.shape[0]
        if nqs:
            a["strain_weight"][s, :nqs, :cs, :cs] = fd.strain_weight
            a["strain_axial"][s, :nqs, :cs, :k] = fd.strain_axial
            a["strain_slope"][s, :nqs, :, :k], a["strain_quad"][s, :cs] = fd.strain_slope, fd.strain_quad
        a["strain_nonlinear"][s] = float(fd.nonlinear)
        modal_pad[s, :k] = 0.0
    return a, modal_pad


def _joint_arrays(scene, slot_of, flex, S, n):
    """Per-slot joint frames, axes, springs, dampers, rests, the parent's mode shapes at the
    joint (flexible parents) and each coordinate's kind (free / prescribed)."""
    a = dict(
        joint_position=np.zeros((S, 3)), joint_orientation=np.tile(np.eye(3), (S, 1, 1)),
        trans_axes=np.tile(np.eye(3), (S, 1, 1)), rot_axes=np.tile(np.eye(3), (S, 1, 1)),
        stiffness=np.zeros((S, 6)), damping=np.zeros((S, 6)), rest=np.zeros((S, 6)),
        rest_quat=np.tile([1.0, 0, 0, 0], (S, 1)), attach_disp=np.zeros((S, 3, n)),
        attach_rot=np.zeros((S, 3, n)),
    )
    ndof = NDOF + n
    free, presc = np.zeros((S, ndof), bool), np.zeros((S, ndof), bool)
    is_quat, parent = np.zeros(S, bool), np.full(S, S, int)  # S = "no parent" (inertial frame)
    prescribed = []  # (slot, k, fn, joint, coord)
    joint_of = {j.child: j for j in scene.joints}
    for j in (joint_of[b.name] for b in scene.bodies):  # scene body order, as the state
        s = slot_of[j.child]
        if j.parent is not None:
            parent[s] = slot_of[j.parent]
        a["joint_position"][s], a["joint_orientation"][s] = j.position, j.orientation
        if j.parent in flex:
            fdp = flex[j.parent]
            try:
                Phi_a, Psi_a = fdp.shape_at(np.asarray(j.position, float))
            except SceneError as exc:
                raise SceneError(f"joint '{j.name}': {exc}") from None
            a["attach_disp"][s, :, :fdp.n_modes], a["attach_rot"][s, :, :fdp.n_modes] = Phi_a, Psi_a
        a["trans_axes"][s], a["rot_axes"][s] = np.asarray(j.trans_axes, float), np.asarray(j.rot_axes, float)
        is_quat[s] = j.uses_quaternion
        for k in range(6):
            name = j.names[k]
            if not j.free[k]:
                continue
            if name in j.prescribed:
                presc[s, k] = True
                prescribed.append((s, k, j.prescribed[name], j.name, name))
                continue
            free[s, k] = True
            a["stiffness"][s, k] = j.stiffness.get(name, 0.0)
            a["damping"][s, k] = j.damping.get(name, 0.0)
            a["rest"][s, k] = j.rest.get(name, 0.0) if name != "rotation" else 0.0
        if is_quat[s] and "rotation" in j.rest:
            r = j.rest["rotation"]
            rq = np.asarray(r, float) if np.ndim(r) == 1 else matrix_to_quat(r)
            a["rest_quat"][s] = rq / np.linalg.norm(rq)
        if j.child in flex:
            free[s, NDOF:NDOF + flex[j.child].n_modes] = True
    return a, free, presc, is_quat, parent, tuple(prescribed)


def _state_index(scene, slot_of, flex, free, presc, is_quat, prescribed, mask, ndof) -> StateIndex:
    """The free state's layout: ``q`` and ``u`` entries in scene body order, each joint's
    coordinates then its body's modes (named ``(body, mode)``)."""
    S = len(mask)
    q_slot, v_slot = np.full((S, ndof), -1, int), np.full((S, ndof), -1, int)
    quat_slot = np.full(S, -1, int)
    q_default, v_names, q_index, v_index, v_source = [], [], {}, {}, []

    def add(key, s, k, nq=1, nv=1):
        q_index[key], v_index[key] = (len(q_default), nq), (len(v_source), nv)
        if nq == 1:
            q_slot[s, k] = len(q_default)
            q_default.append(0.0)
        else:
            quat_slot[s] = len(q_default)
            q_default.extend([1.0, 0.0, 0.0, 0.0])
        for kk in range(k, k + nv):
            v_slot[s, kk] = len(v_source)
            v_names.append(key)
            v_source.append((s, kk))

    joint_of = {j.child: j for j in scene.joints}
    for b in (b.name for b in scene.bodies):
        j, s = joint_of[b], slot_of[b]
        for k in range(6):
            if free[s, k] and not (is_quat[s] and k >= 3):
                add((j.name, j.names[k]), s, k)
        if is_quat[s]:
            add((j.name, "rotation"), s, 3, nq=4, nv=3)
        if b in flex:
            for k, mname in enumerate(flex[b].mode_names):
                if (b, mname) in q_index:
                    raise SceneError(f"body '{b}': mode '{mname}' clashes with a coordinate of joint '{b}'")
                add((b, mname), s, NDOF + k)
    constrained = mask[:, None] & ~free  # locked or prescribed coordinates carry multipliers
    constrained[:, NDOF:] = False  # padded modes are neither free nor constrained: inert
    # each slot's free coordinates as columns (the elimination's free basis, padded to the most)
    n_free = max(1, int(free.sum(1).max(initial=0)))
    free_idx, free_valid = np.zeros((S, n_free), int), np.zeros((S, n_free), bool)
    for s in range(S):
        cols = np.nonzero(free[s])[0]
        free_idx[s, :len(cols)], free_valid[s, :len(cols)] = cols, True
    euler = tuple(sorted((slot_of[j.child], j.name) for j in scene.joints
                         if not j.uses_quaternion and j.n_free_rot == 3))
    used = is_quat[mask]
    quats = [(i0, v_index[key][0]) for key, (i0, n) in q_index.items() if n == 4]
    scalars = [(i0, v_index[key][0]) for key, (i0, n) in q_index.items() if n == 1]
    return StateIndex(
        nq=len(q_default), nv=len(v_source), ndof=ndof, q_index=q_index, v_index=v_index,
        v_names=tuple(v_names), q_default=np.array(q_default), q_slot=q_slot, v_slot=v_slot,
        quat_slot=quat_slot, v_source=np.array(v_source, int).reshape(-1, 2), is_quat=is_quat,
        rotation_kind="quat" if used.all() else "seq" if not used.any() else "mixed",
        free=free, prescribed_mask=presc, constrained=constrained, free_columns=(free_idx, free_valid),
        prescribed=prescribed, euler_joints=euler,
        quat_q=np.array([q for q, _ in quats], int).reshape(-1, 1) + np.arange(4),
        quat_u=np.array([u for _, u in quats], int).reshape(-1, 1) + np.arange(3),
        scalar_q=np.array([q for q, _ in scalars], int), scalar_u=np.array([u for _, u in scalars], int))


def _point_arrays(scene, slot_of, flex, n):
    """Named points: body-frame positions, slots and (flexible bodies) mode shapes there."""
    names, slots, pos, modes = [], [], [], []
    for body in scene.bodies:
        for pname, p in body.points.items():  # scene already validated
            names.append(pname)
            slots.append(slot_of[body.name])
            pos.append(p)
            pm = np.zeros((3, n))
            if body.name in flex:
                pm[:, :flex[body.name].n_modes] = flex[body.name].shape_at(np.asarray(p, float))[0]
            modes.append(pm)
    return (tuple(names), np.array(slots, int), np.array(pos).reshape(-1, 3),
            np.array(modes) if modes else np.zeros((0, 3, n)))


def _gravity(g, dtype) -> Gravity:
    zero3, zero = jnp.zeros(3, dtype), jnp.asarray(0.0, dtype)
    if isinstance(g, UniformGravity):
        return Gravity("uniform", jnp.asarray(g.g, dtype), zero, zero3)
    if isinstance(g, CentralGravity):
        return Gravity("central", zero3, jnp.asarray(g.mu, dtype), jnp.asarray(g.center, dtype))
    assert isinstance(g, NoGravity)
    return Gravity("none", zero3, zero, zero3)


def compile_scene(scene: Scene, dtype=None, rigid_terms: str = "closed-form", level_width=None,
                  one_kernel="auto") -> Model:
    """Validate ``scene`` and lay it out in level-ordered padded arrays (docs/formulation.md §1).

    ``rigid_terms``: how a rigid scene's ``y_j = Mdot^t qtdot + M^t a - d(K - P)/dq^t`` is
    evaluated: ``"closed-form"`` (the Newton-Euler form derived from Eq. 16, default; fewer
    operations forward and in reverse mode) or ``"autodiff"`` (a jvp of
    ``jax.grad`` of the body's kinetic energy and ``jax.grad`` of its potential, the route
    flexible bodies always take). Both give the same numbers to round-off.

    ``level_width``: the width of a sweep step (:func:`flexmb.model.chunk_width`; default
    automatic). Tree levels wider than it are cut into several steps, so a wide tree (a
    balanced binary tree, a star) is not padded to its widest level at every depth.

    ``one_kernel``: whether a single call of :func:`flexmb.forward_dynamics` on the CPU runs as
    one XLA kernel (:func:`flexmb.perf.single_kernel`; only with :func:`flexmb.cpu_defaults`'
    loop threshold in effect): ``True``, ``False``, or ``"auto"``
    (default: rigid scenes only). A flexible scene runs faster per call as one kernel but
    compiles longer (docs/performance.md, "One kernel per call"); inside
    :func:`flexmb.simulate` the solver's own loop is compiled whole either way, so only
    calls made one by one from Python gain."""
    scene = scene.validated()
    if rigid_terms not in ("closed-form", "autodiff"):
        raise SceneError(f"compile_scene: field 'rigid_terms' must be 'closed-form' or 'autodiff', got {rigid_terms!r}")
    if one_kernel not in (True, False, "auto"):
        raise SceneError(f"compile_scene: field 'one_kernel' must be True, False or 'auto', got {one_kernel!r}")
    dtype = dtype or jnp.result_type(float)
    attached = scene.attachment_points()  # beams' attachment shapes go there (§7.5)
    flex = {b.name: b.discretize(attachments=attached.get(b.name, ()))
            for b in scene.bodies if isinstance(b, FLEXIBLE_TYPES)}
    n = max((fd.n_modes for fd in flex.values()), default=0)
    L, W, chunked, slot_of = _slots(scene, level_width)
    S = L * W
    bodies, modal_pad = _body_arrays(scene, slot_of, flex, S, n)
    joints, free, presc, is_quat, parent, prescribed = _joint_arrays(scene, slot_of, flex, S, n)
    mask = np.zeros(S, bool)
    mask[list(slot_of.values())] = True
    state = _state_index(scene, slot_of, flex, free, presc, is_quat, prescribed, mask, NDOF + n)
    point_names, point_slot, point_pos, point_modes = _point_arrays(scene, slot_of, flex, n)
    cut_data, cuts = compile_cuts(scene.cuts, slot_of, flex, n, S, dtype)

    flexible = np.zeros(S, bool)  # the slot's body is flexible
    flexible[[slot_of[b] for b in flex]] = True
    # the slot's coordinate map involves modal coordinates (its body's or its parent's)
    parent_flexible = np.where(parent < S, flexible[np.minimum(parent, S - 1)], False)
    runs = level_runs(L, W, NDOF + n, NDOF, flexible, free.sum(1), chunked)
    body_names = tuple(b.name for b in scene.bodies)
    joint_of = {j.child: j.name for j in scene.joints}
    topo = Topology(
        tree=TreeLayout(L=L, W=W, S=S, parent=parent, mask=mask, chunked=chunked, runs=runs),
        names=Names(body_names=body_names, joint_names=tuple(joint_of[b] for b in body_names),
                    point_names=point_names, slot_of_body=np.array([slot_of[b] for b in body_names], int),
                    point_slot=point_slot),
        state=state,
        flex=FlexLayout(n_modes=n, data=flex, names=tuple(flex),
                        flexible_slots=np.nonzero(flexible)[0], rigid_slots=np.nonzero(~flexible)[0],
                        parent_flexible=parent_flexible, modal_path=flexible | parent_flexible,
                        modal_pad=modal_pad,
                        tethers=tuple(b.name for b in scene.bodies if isinstance(b, Tether))),
        cuts=cuts,
        rigid_terms=rigid_terms,
        one_kernel=(n == 0) if one_kernel == "auto" else bool(one_kernel),
    )
    f = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    arrays = {k: f(v) for k, v in {**bodies, **joints}.items()}
    prescribed_args = {j.name: jax.tree.map(f, j.prescribed_args) for j in scene.joints
                       if j.prescribed_args is not None}
    return Model(**arrays, points=f(point_pos), point_modes=f(point_modes), gravity=_gravity(scene.gravity, dtype),
                 cut=cut_data, prescribed_args=prescribed_args, topo=topo)


def body_values(model: Model, slot_values):
    """Gather a slot-major array ``[S, ...]`` into scene body order ``[N, ...]``."""
    return slot_values[model.topo.names.slot_of_body]
