"""Kinematics by level sweeps (docs/formulation.md §2).

Transformed coordinates of body j are ``q^t_j = (D_j, psi_j)``: the position of its frame's
origin and its attitude in the local chart ``T_j = T_j0 expm2([psi_j])`` centred at the current
attitude (``psi_j = 0``; rates are body-frame angular velocities). Every ``q^t_j`` is a function
of the parent's ``q^t_p`` and the joint coordinates ``q_j`` alone (Eqs. 1-2):

    D_j = D_p + T_p (p_J + R_J A_t t_j),      T_j = T_p R_J Rel(eta_j),

so ``J = dq^t/dq = (U - R^n)^{-1} R`` (Eqs. 9, 12) with per-body blocks ``R^n_j = d phi_j /
d q^t_p`` and ``R_j = d phi_j / d q_j`` obtained by ``jax.jacfwd`` of ``phi_j``. The recursive
parts are linear sweeps over levels (:mod:`flexmb.core._tree`):

    v_j = R^n_j v_p + R_j qdot_j                          (q^t-dot = J qdot)
    a_j = R^n_j a_p + d^2/ds^2 phi_j(q^t_p + s v_p, q_j + s qdot_j)   (J-dot qdot)
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import NDOF, Model, State
from ..scene._errors import traced_call
from . import _tree
from ._linalg import embed_block, interleave, mm, mtv, mv, put
from ._rotation import (
    axis_rotation, chart_of, expm2, inverse3, quat_rate, quat_to_matrix, rotvec_to_matrix, skew,
)


class JointCoordinates(eqx.Module):
    """Per-slot full joint coordinates ``[S, 6]`` (locked ones zero), their rates, the
    prescribed accelerations, and the base quaternion of quaternion joints ``[S, 4]``."""

    q: jax.Array
    qd: jax.Array
    qdd_prescribed: jax.Array
    quat: jax.Array


def joint_coordinates(model: Model, state: State, t=0.0) -> JointCoordinates:
    """Scatter the free state into per-slot six-vectors; evaluate prescribed motions at ``t``
    (``fn(t)``, or ``fn(t, model.prescribed_args[joint])`` for a joint with parameters; rates
    and accelerations are derivatives with respect to ``t`` alone)."""
    topo = model.topo
    dtype = state.u.dtype
    qx = jnp.concatenate([state.q, jnp.zeros(1, dtype)])
    ux = jnp.concatenate([state.u, jnp.zeros(1, dtype)])
    qs = np.where(topo.state.q_slot >= 0, topo.state.q_slot, topo.state.nq)
    vs = np.where(topo.state.v_slot >= 0, topo.state.v_slot, topo.state.nv)
    qj = qx[qs]
    qdj = ux[vs]
    # quaternion joints: translation from q, rotation chart at zero, base quaternion from q
    qslot = np.where(topo.state.quat_slot >= 0, topo.state.quat_slot, 0)
    quat = state.q[qslot[:, None] + np.arange(4)] if topo.state.nq >= 4 else jnp.zeros((topo.tree.S, 4), dtype)
    quat = jnp.where(topo.state.is_quat[:, None], quat, jnp.array([1.0, 0, 0, 0], dtype))
    rot_cols = (np.arange(topo.state.ndof) >= 3) & (np.arange(topo.state.ndof) < 6)
    qj = jnp.where(topo.state.is_quat[:, None] & rot_cols, 0.0, qj)
    qddp = jnp.zeros_like(qj)
    t = jnp.asarray(t, dtype)
    if topo.state.prescribed:
        vals = []
        for s, k, fn, jname, cname in topo.state.prescribed:
            what = f"the prescribed motion of joint '{jname}' coordinate '{cname}'"
            extra = (model.prescribed_args[jname],) if jname in model.prescribed_args else ()
            val = lambda tt, fn=fn, what=what, extra=extra: jnp.asarray(  # noqa: E731
                traced_call(fn, what, tt, *extra), dtype)
            rate = lambda tt, val=val: jax.jvp(val, (tt,), (jnp.ones_like(tt),))[1]  # noqa: E731
            v, r = jax.jvp(val, (t,), (jnp.ones_like(t),))
            vals.append((v, r, jax.jvp(rate, (t,), (jnp.ones_like(t),))[1]))
        idx = (np.array([p[0] for p in topo.state.prescribed]), np.array([p[1] for p in topo.state.prescribed]))
        v, r, acc = (jnp.stack([jnp.reshape(x[i], ()) for x in vals]) for i in range(3))
        qj, qdj, qddp = put(qj, idx, v), put(qdj, idx, r), put(qddp, idx, acc)
    return JointCoordinates(qj, qdj, qddp, quat)


def select_rotation(model: Model, s, quat_value, seq_value):
    """``quat_value`` on quaternion joints, ``seq_value`` on the others. Static when the whole
    model uses one kind, so only the branch in use is traced."""
    kind = model.topo.state.rotation_kind
    if kind == "quat":
        return quat_value()
    if kind == "seq":
        return seq_value()
    return jnp.where(jnp.asarray(model.topo.state.is_quat)[s], quat_value(), seq_value())


def rotations_in_use(topo) -> tuple:
    """Which of the three sequence rotations ``Rot(b_k, eta_k)`` any non-quaternion slot can
    turn (a free or prescribed coordinate there). A rotation that none can turn has its
    coordinate locked at zero in every slot, where ``expm2(eta_k b_k)`` equals it to second
    order (value, and the first and second derivatives the dense route and the flexible
    kinematics take with respect to locked coordinates): a chain of hinges evaluates one
    sine and cosine per joint, not three."""
    moving = (np.asarray(topo.state.free) | np.asarray(topo.state.prescribed_mask))[:, 3:6]
    seq = ~np.asarray(topo.state.is_quat, bool)
    return tuple(bool(x) for x in moving[seq].any(0)) if seq.any() else (False, False, False)


def sequence_rotation(A_r, eta, used):
    """``Rot(b1, eta1) Rot(b2, eta2) Rot(b3, eta3)`` about the columns ``b_k`` of ``A_r``, the
    rotations not ``used`` (:func:`rotations_in_use`) by their second-order expansion."""
    R = None
    for k in range(3):
        Rk = axis_rotation(A_r[:, k], eta[k]) if used[k] else expm2(A_r[:, k] * eta[k])
        R = Rk if R is None else mm(R, Rk)
    return R


def relative_transform(model: Model, s, qj, quat, delta_p=None):
    """Pose of child frame F_j in its parent frame for slot ``s``: translation ``d`` and rotation.

    Rotations: quaternion joints use ``R(quat) expm2([eta])`` (local chart, eta = 0); the others
    ``Rot(b1, eta_1) Rot(b2, eta_2) Rot(b3, eta_3)`` about the columns of ``rot_axes``.
    On a flexible parent with modal coordinates ``delta_p`` the joint frame is carried by the
    parent's deflection and turned by its slope and twist at the attachment
    (docs/formulation.md §7):
    ``p_J -> p_J + Phi_a delta_p``, ``R_J -> exp([Psi_a delta_p]x) R_J``.
    """
    A_t, A_r = model.trans_axes[s], model.rot_axes[s]
    R_J = model.joint_orientation[s]
    p_J = model.joint_position[s]
    if delta_p is not None and model.topo.flex.n_modes:
        p_J = p_J + mv(model.attach_disp[s], delta_p)
        R_J = mm(rotvec_to_matrix(mv(model.attach_rot[s], delta_p)), R_J)
    d = p_J + mv(R_J, mv(A_t, qj[:3]))
    eta = qj[3:6]
    R_rel = select_rotation(
        model, s, lambda: mm(quat_to_matrix(quat), expm2(eta)),
        lambda: sequence_rotation(A_r, eta, rotations_in_use(model.topo)))
    return d, mm(R_J, R_rel)


def parent_modes(topo, qj):
    """Each slot's parent's modal coordinates ``[S, n]`` (zeros for roots)."""
    m = qj[:, NDOF:]
    return _tree.gather_parent(topo.tree, m, jnp.zeros(m.shape[-1], m.dtype))


class Kinematics(eqx.Module):
    """Everything the order-N dynamics needs from kinematics, per slot ``[S, ...]``.

    Attributes:
        T, D: body attitude (F_j -> F_I) and origin position.
        T_parent, D_parent: the same of the parent (inertial frame for roots).
        Rn, R, G: the blocks ``R^n_j``, ``R_j`` and ``G_j = R_j^{-1}`` per run of steps of
            one block width (:class:`flexmb.core._tree.Blocks`; ``.full(n, n)`` gives
            ``[S, n, n]``).
        v: ``q^t``-dot (``[Ddot, omega_body]``); a: the ``J-dot qdot`` term.
        coords: the joint coordinates used.
    """

    T: jax.Array
    D: jax.Array
    T_parent: jax.Array
    D_parent: jax.Array
    Rn: _tree.Blocks
    R: _tree.Blocks
    G: _tree.Blocks
    v: jax.Array
    a: jax.Array
    coords: JointCoordinates


def poses(model: Model, qj, quat):
    """Root-to-leaf sweep of body poses ``T_j = T_p R_j``, ``D_j = D_p + T_p d_j`` from the
    joints' relative transforms (:func:`relative_transform`)."""
    topo = model.topo
    dtype = qj.dtype

    rel = jax.vmap(lambda s, q, qu, dp: relative_transform(model, s, q, qu, dp))
    if not topo.flex.n_modes:
        d, Rrel = rel(jnp.arange(topo.tree.S), qj, quat, None)
    else:  # only a flexible parent moves and turns the joint frame (static slot lists)
        fp = np.nonzero(topo.flex.parent_flexible)[0]
        rp = np.setdiff1d(np.arange(topo.tree.S), fp)
        d_f, R_f = rel(fp, qj[fp], quat[fp], qj[topo.tree.parent[fp], 6:])  # every fp has a parent
        d_r, R_r = jax.vmap(lambda s, q, qu: relative_transform(model, s, q, qu))(rp, qj[rp], quat[rp])
        d, Rrel = interleave([d_r, d_f], [rp, fp]), interleave([R_r, R_f], [rp, fp])

    def step(yp, x):
        (Tp, Dp), (d_l, R_l) = yp, x
        T, D = mm(Tp, R_l), Dp + mv(Tp, d_l)
        return (T, D), (T, D)

    root = (jnp.eye(3, dtype=dtype), jnp.zeros(3, dtype))
    return _tree.down(topo.tree, step, (d, Rrel), root)


def linear_sweep(topo, B, x):
    """Root-to-leaf recursion ``y_j = B_j y_p + x_j``: ``B`` blocks ``[w, wp]``, ``x`` and
    ``y`` ``[S, n]``."""

    def step(yp, xs):
        y = mv(xs[0], yp) + xs[1]
        return y, y

    y = _tree.down(topo.tree, step, (B, _tree.split(topo.tree, x, "w")), lambda r: jnp.zeros(r.wp, x.dtype))
    return y.full(x.shape[-1])


def _sequence_rates(A_r, eta, etad, used=(True, True, True)):
    """Body-frame angular velocity of ``Rot(b1, eta1) Rot(b2, eta2) Rot(b3, eta3)``:
    ``omega = R3^T R2^T b1 etad1 + R3^T b2 etad2 + b3 etad3`` (``b_i`` the columns of A_r;
    rotations not ``used`` are the identity: their coordinates are locked at zero, and this
    is differentiated with respect to ``etad`` and, along ``etad``, to ``eta`` only)."""
    b1, b2, b3 = A_r[:, 0], A_r[:, 1], A_r[:, 2]
    turn = lambda k, v: mtv(axis_rotation(A_r[:, k], eta[k]), v) if used[k] else v  # noqa: E731
    return turn(2, turn(1, b1)) * etad[0] + turn(2, b2) * etad[1] + b3 * etad[2]


def _joint_blocks(model: Model, s, Tp0, qj, qd, quat, vp):
    """Closed-form ``R^n_j``, ``R_j`` and the second-order term of ``phi_j`` for slot ``s``.

    With ``d = p_J + R_J A_t t`` (joint origin in the parent frame), ``C = R_J Rel(eta)`` (child
    attitude in the parent frame), ``omega_p`` the parent's chart rate and ``J_r`` the
    body-frame rate Jacobian of the joint rotation (identity for the quaternion chart):

        R^n = [[U, -T_p [d]x], [0, C^T]],      R = [[T_p R_J A_t, 0], [0, J_r]],
        second-order term = (T_p (w x (w x d) + 2 w x ddot),  C^T w x J_r etad + Jdot_r etad),

    obtained by differentiating ``phi_j`` twice at the chart centres (``expm2`` is exact there).
    """
    dtype = qj.dtype
    A_t, A_r = model.trans_axes[s], model.rot_axes[s]
    R_J = model.joint_orientation[s]
    d, Rrel = relative_transform(model, s, qj, quat)
    C = Rrel  # includes R_J
    eta, etad = qj[3:6], qd[3:6]
    used = rotations_in_use(model.topo)
    Jr = select_rotation(model, s, lambda: jnp.eye(3, dtype=dtype),
                         lambda: jax.jacfwd(lambda ed: _sequence_rates(A_r, eta, ed, used))(etad))
    Jdot = select_rotation(model, s, lambda: jnp.zeros(3, dtype),
                           lambda: jax.jvp(lambda e: _sequence_rates(A_r, e, etad, used), (eta,), (etad,))[1])
    P = mm(mm(Tp0, R_J), A_t)
    Z = jnp.zeros((3, 3), dtype)
    Rn = jnp.block([[jnp.eye(3, dtype=dtype), -mm(Tp0, skew(d))], [Z, C.T]])
    R = jnp.block([[P, Z], [Z, Jr]])
    G = jnp.block([[P.T, Z], [Z, inverse3(Jr)]])
    w = vp[3:6]
    ddot = mv(R_J, mv(A_t, qd[:3]))
    bD = mv(Tp0, jnp.cross(w, jnp.cross(w, d)) + 2.0 * jnp.cross(w, ddot))
    bpsi = jnp.cross(mtv(C, w), mv(Jr, etad)) + Jdot
    return Rn, R, G, jnp.concatenate([bD, bpsi])


def kinematics(model: Model, state: State, t=0.0, accelerations: bool = True) -> Kinematics:
    """Poses, ``R^n``, ``R``, ``q^t``-dot ``= J qdot`` and ``J-dot qdot`` for every slot.
    ``accelerations=False`` leaves out ``J-dot qdot`` (``a`` is zero): what energies and point
    velocities need, at a fraction of the traced program (for a flexible body it is a second
    derivative of the coordinate map)."""
    topo = model.topo
    c = joint_coordinates(model, state, t)
    T, D = poses(model, c.q, c.quat)
    dtype = T.dtype
    Tp = _tree.gather_parent(topo.tree, T, jnp.eye(3, dtype=dtype))
    Dp = _tree.gather_parent(topo.tree, D, jnp.zeros(3, dtype))
    if topo.flex.n_modes:
        return _flexible_kinematics(model, c, T, D, Tp, Dp, accelerations)
    zero6 = jnp.zeros(6, dtype)
    S = jnp.arange(topo.tree.S)
    root = jnp.asarray(topo.tree.parent >= topo.tree.S)
    blocks = jax.vmap(lambda s, Tp0, qj, qd, qu: _joint_blocks(model, s, Tp0, qj, qd, qu, zero6))
    Rn, R, G, _ = blocks(S, Tp, c.q, c.qd, c.quat)
    Rn = _tree.split(topo.tree, jnp.where(root[:, None, None], 0.0, Rn), "w", "wp")
    v = linear_sweep(topo, Rn, mv(R, c.qd))
    if not accelerations:
        return Kinematics(T, D, Tp, Dp, Rn, _tree.split(topo.tree, R, "w", "w"), _tree.split(topo.tree, G, "w", "w"),
                          v, jnp.zeros_like(v), c)
    vp = _tree.gather_parent(topo.tree, v, zero6)
    _, _, G, b = jax.vmap(lambda s, Tp0, qj, qd, qu, vp: _joint_blocks(model, s, Tp0, qj, qd, qu, vp))(
        S, Tp, c.q, c.qd, c.quat, vp)
    a = linear_sweep(topo, Rn, b)
    return Kinematics(T, D, Tp, Dp, Rn, _tree.split(topo.tree, R, "w", "w"), _tree.split(topo.tree, G, "w", "w"),
                      v, a, c)


def _phi(model, s, T0, Tp0, qtp, qj, quat):
    """The coordinate map ``q^t_j = phi_j(q^t_p, q_j)`` in the local charts, with modal
    coordinates: ``q^t = (D, psi, delta)``; ``delta_j`` passes through, ``delta_p`` moves and
    turns the joint frame (:func:`relative_transform`)."""
    d, Rrel = relative_transform(model, s, qj, quat, qtp[6:])
    Tp = mm(Tp0, expm2(qtp[3:6]))
    D = qtp[:3] + mv(Tp, d)
    psi = chart_of(T0, mm(Tp, Rrel))
    return jnp.concatenate([D, psi, qj[6:]])


def _flexible_kinematics(model: Model, c: JointCoordinates, T, D, Tp, Dp, accelerations=True) -> Kinematics:
    """Kinematics of a model with flexible bodies: ``R^n``, ``R`` by ``jax.jacfwd`` of ``phi_j``
    and ``J-dot qdot`` by its second directional derivative (docs/formulation.md §2), for the slots
    whose map involves modal coordinates (a flexible body or a flexible parent); the others
    take the rigid closed form (:func:`_joint_blocks`) on their 6x6 part."""
    topo = model.topo
    dtype = T.dtype
    nd = topo.state.ndof
    dp = parent_modes(topo, c.q)

    def qtp_of(Dp0, dp0):
        return jnp.concatenate([Dp0, jnp.zeros(3, dtype), dp0])

    def blocks(s, T0, Tp0, Dp0, dp0, qj, quat):
        f = lambda qtp, q: _phi(model, s, T0, Tp0, qtp, q, quat)  # noqa: E731
        return jax.jacfwd(f, argnums=(0, 1))(qtp_of(Dp0, dp0), qj)

    # slots whose map involves no modal coordinates (rigid body, rigid parent) take the
    # closed-form joint blocks on their 6x6 part; the blocks are stored per run of steps of one
    # width: 6 wide where a step's bodies are all rigid, n elsewhere
    fs, rs = np.nonzero(topo.flex.modal_path)[0], np.nonzero(~topo.flex.modal_path)[0]
    rigid_blocks = jax.vmap(lambda s, Tp0, qj, qd, qu, vp: _joint_blocks(model, s, Tp0, qj, qd, qu, vp))
    root = np.asarray(topo.tree.parent >= topo.tree.S)

    if not len(rs):  # every slot on the modal path: nothing to trace for the rigid ones
        z = jnp.zeros((0, 6, 6), dtype)
        rigid_blocks = lambda s, *a: (z, z, z, jnp.zeros((0, 6), dtype))  # noqa: E731
    Rn_f, R_f = jax.vmap(blocks)(fs, T[fs], Tp[fs], Dp[fs], dp[fs], c.q[fs], c.quat[fs])
    Rn6, R6, G6, _ = rigid_blocks(rs, Tp[rs], c.q[rs], c.qd[rs], c.quat[rs], jnp.zeros((len(rs), 6), dtype))
    Rn_f = jnp.where(root[fs, None, None], 0.0, Rn_f)
    Rn6 = jnp.where(root[rs, None, None], 0.0, Rn6)
    # R = blockdiag(P, J_r, U) with P orthogonal: its inverse block by block
    z3 = jnp.zeros_like(R_f[:, :3, :3])
    G_f = jnp.concatenate([
        jnp.concatenate([jnp.swapaxes(R_f[:, :3, :3], -1, -2), z3], -1),
        jnp.concatenate([z3, jax.vmap(inverse3)(R_f[:, 3:6, 3:6])], -1)], -2)
    G_f = embed_block(G_f, nd, 1.0)
    Rn = _tree.assemble(topo.tree, [(fs, Rn_f), (rs, Rn6)], "w", "wp")
    R = _tree.assemble(topo.tree, [(fs, R_f), (rs, R6)], "w", "w", fill=1.0)
    G = _tree.assemble(topo.tree, [(fs, G_f), (rs, G6)], "w", "w", fill=1.0)
    v = linear_sweep(topo, Rn, R.mv(c.qd))
    if not accelerations:
        return Kinematics(T, D, Tp, Dp, Rn, R, G, v, jnp.zeros_like(v), c)
    vp = _tree.gather_parent(topo.tree, v, jnp.zeros(nd, dtype))

    def second(s, T0, Tp0, Dp0, dp0, qj, quat, vp, qd):
        f = lambda qtp, q: _phi(model, s, T0, Tp0, qtp, q, quat)  # noqa: E731
        q0 = qtp_of(Dp0, dp0)
        g = lambda e: jax.jvp(f, (q0 + e * vp, qj + e * qd), (vp, qd))[1]  # noqa: E731
        return jax.jvp(g, (jnp.zeros((), dtype),), (jnp.ones((), dtype),))[1]

    b_f = jax.vmap(second)(fs, T[fs], Tp[fs], Dp[fs], dp[fs], c.q[fs], c.quat[fs], vp[fs], c.qd[fs])
    b6 = rigid_blocks(rs, Tp[rs], c.q[rs], c.qd[rs], c.quat[rs], vp[rs, :6])[3]
    b = interleave([embed_block(b6, nd), b_f], [rs, fs])
    a = linear_sweep(topo, Rn, b)
    return Kinematics(T, D, Tp, Dp, Rn, R, G, v, a, c)


def point_kinematics(model: Model, kin: Kinematics):
    """Inertial position and velocity of every named point, ``[P, 3]`` each."""
    topo = model.topo
    s = topo.names.point_slot
    T, D, v = kin.T[s], kin.D[s], kin.v[s]
    r = model.points
    rdot = jnp.zeros_like(r)
    if topo.flex.n_modes:  # deformed position r + Phi delta and deformation rate Phi deltadot
        r = r + mv(model.point_modes, kin.coords.q[s, 6:])
        rdot = mv(model.point_modes, v[:, 6:])
    pos = D + mv(T, r)
    vel = v[:, :3] + mv(T, jnp.cross(v[:, 3:6], r) + rdot)
    return pos, vel


def body_velocities(model: Model, kin: Kinematics):
    """Per body (scene order): origin velocity and angular velocity, both in the inertial frame."""
    s = model.topo.names.slot_of_body
    return kin.v[s, :3], mv(kin.T[s], kin.v[s, 3:6])


def position_derivative(model: Model, state: State):
    """``dq/dt`` of the free coordinates: rates, and ``quat * (0, omega) / 2`` for quaternions."""
    st = model.topo.state
    qdot = jnp.zeros_like(state.q)
    if len(st.scalar_q):
        qdot = put(qdot, (st.scalar_q,), state.u[st.scalar_u])
    if len(st.quat_q):
        qdot = put(qdot, (st.quat_q,), quat_rate(state.q[st.quat_q], state.u[st.quat_u]))
    return qdot
