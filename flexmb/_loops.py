"""Closed loops through cut joints (FORMULATION §6; the paper's Eqs. 23 and 29).

A loop is opened by cutting one joint; the tree keeps its order-N dynamics and the cut joint
becomes a set of holonomic constraints ``g(q) = 0`` on the pose of frame B (on the cut joint's
child) relative to frame A (on its parent), see :class:`flexmb.Cut`. Because every frame pose is
a function of its own body's transformed coordinates only,

    g = g(q^t_a, q^t_b),       C^c = J^T (dg/dq^t)^T,       J^{-T} C^c = (dg/dq^t)^T,

so a unit cut multiplier is a generalized force on two bodies only, in ``q^t`` space. Its
acceleration form differentiates ``g`` twice along the motion:

    gddot = G_t (J qddot + Jdot qdot) + d^2/ds^2 g(q^t + s qdot^t) = -2 alpha gdot - beta^2 g,

where the last term is the ``C^c-dot qdot`` term the paper omits and the right-hand side is
Baumgarte's stabilisation. The tree is solved (with its own multipliers, Eqs. 26-28) for the
applied loads and for each cut row's unit force, all in one level-ordered elimination with
several right-hand sides; the small dense system ``A Lambda^c = b``, ``A = G_t (J qddot_k)``
(Eq. 29) then gives the cut multipliers, and the tree solution is their linear combination.

Frames on flexible bodies move with the deflection and turn with the slope at the frame point:
``x = D + T (r + Phi delta)``, ``R = T exp([Psi delta]x) R_f``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._model import NDOF, Model, SceneError, State
from ._rotation import expm2, quat_multiply, rotvec_to_matrix, vee

ROW_NAMES = ("t1", "t2", "t3", "rx", "ry", "rz", "axis1", "axis2", "cross")


class CutData(eqx.Module):
    """Cut-joint parameters (array leaves, ``C`` cuts, ``n`` modes): frame A on the parent
    (``pos_a``, ``rot_a``; ``Phi_a``, ``Psi_a`` its mode shapes at the frame point), frame B on
    the child (likewise), the joint's ``trans_axes`` / ``rot_axes`` and the Baumgarte gains
    ``[C, 2]``."""

    pos_a: jax.Array
    rot_a: jax.Array
    Phi_a: jax.Array
    Psi_a: jax.Array
    pos_b: jax.Array
    rot_b: jax.Array
    Phi_b: jax.Array
    Psi_b: jax.Array
    trans_axes: jax.Array
    rot_axes: jax.Array
    baumgarte: jax.Array


def compile_cuts(cuts, slot_of, flex, n_modes, S, dtype):
    """Lay out the scene's cut joints: ``(CutData, static dict)`` for the model and topology."""
    C = len(cuts)
    z = lambda *shape: np.zeros((C,) + shape)  # noqa: E731
    pos_a, rot_a, Phi_a, Psi_a = z(3), np.tile(np.eye(3), (C, 1, 1)), z(3, n_modes), z(3, n_modes)
    pos_b, rot_b, Phi_b, Psi_b = z(3), np.tile(np.eye(3), (C, 1, 1)), z(3, n_modes), z(3, n_modes)
    taxes, raxes, gains = np.tile(np.eye(3), (C, 1, 1)), np.tile(np.eye(3), (C, 1, 1)), z(2)
    rows = np.zeros((C, len(ROW_NAMES)), bool)
    slot_a, slot_b = np.full(C, S, int), np.full(C, S, int)
    for c, cut in enumerate(cuts):
        j = cut.joint
        pos_a[c], rot_a[c] = j.position, j.orientation
        pos_b[c], rot_b[c] = cut.position, cut.orientation
        taxes[c], raxes[c] = j.trans_axes, j.rot_axes
        gains[c] = cut.baumgarte
        for side, body, r, Phi, Psi, slots in (("parent", j.parent, j.position, Phi_a, Psi_a, slot_a),
                                                ("child", j.child, cut.position, Phi_b, Psi_b, slot_b)):
            if body is None:
                continue
            slots[c] = slot_of[body]
            if body in flex:
                try:
                    P, Q = flex[body].shape_at(np.asarray(r, float))
                except SceneError as exc:
                    raise SceneError(f"cut joint '{cut.name}' ({side} frame): {exc}") from None
                Phi[c, :, :P.shape[1]], Psi[c, :, :P.shape[1]] = P, Q
        rows[c, :3] = [not f for f in j.free[:3]]
        lock = cut.rotation_lock
        rows[c, 3:6] = lock == "all"
        rows[c, 6:8] = lock == "axis"
        rows[c, 8] = lock == "cross"
    f = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    data = CutData(f(pos_a), f(rot_a), f(Phi_a), f(Psi_a), f(pos_b), f(rot_b), f(Phi_b), f(Psi_b),
                   f(taxes), f(raxes), f(gains))
    cr = np.nonzero(rows)
    static = dict(
        cut_names=tuple(c.name for c in cuts), cut_slot_a=slot_a, cut_slot_b=slot_b,
        cut_rows=rows, cut_row_cut=cr[0], cut_row_k=cr[1], n_cut_rows=int(rows.sum()),
        cut_row_names=tuple((cuts[c].name, ROW_NAMES[k]) for c, k in zip(*cr)),
    )
    return data, static


def frame_pose(T, D, delta, r, R_f, Phi, Psi):
    """Inertial position and attitude of a frame at body point ``r`` (orientation ``R_f``)."""
    x = D + T @ (r + Phi @ delta)
    R = T @ rotvec_to_matrix(Psi @ delta) @ R_f
    return x, R


def residual_rows(cd: CutData, c, xA, RA, xB, RB):
    """All nine candidate constraint rows of cut ``c`` (the static row mask picks the active
    ones): translations ``t_k . R_A^T (x_B - x_A)``, then the full-lock rows
    ``vee(R - R^T)/2``, the revolute rows ``a_2 . R a_1``, ``a_3 . R a_1`` and the universal row
    ``a_1 . R a_3`` of ``R = R_A^T R_B`` (A's rotation axes ``a_k``)."""
    p = RA.T @ (xB - xA)
    R = RA.T @ RB
    A = cd.rot_axes[c]
    a1, a2, a3 = A[:, 0], A[:, 1], A[:, 2]
    t = cd.trans_axes[c].T @ p
    full = A.T @ (0.5 * vee(R - R.T))
    axis = jnp.stack([a2 @ R @ a1, a3 @ R @ a1])
    cross = (a1 @ R @ a3)[None]
    return jnp.concatenate([t, full, axis, cross])


def _frames(model: Model, c, Ta, Da, da, Tb, Db, db):
    cd = model.cut
    xA, RA = frame_pose(Ta, Da, da, cd.pos_a[c], cd.rot_a[c], cd.Phi_a[c], cd.Psi_a[c])
    xB, RB = frame_pose(Tb, Db, db, cd.pos_b[c], cd.rot_b[c], cd.Phi_b[c], cd.Psi_b[c])
    return xA, RA, xB, RB


def _ground(x, identity):
    return jnp.concatenate([x, identity[None]], 0)


def _poses_with_ground(T, D, modes):
    """Per-slot poses and modal coordinates with one extra slot ``S`` for the inertial frame
    (identity attitude, zero position, no modes), which a cut's missing parent points at."""
    dtype = D.dtype
    return (_ground(T, jnp.eye(3, dtype=dtype)), _ground(D, jnp.zeros(3, dtype)),
            _ground(modes, jnp.zeros(modes.shape[-1], dtype)))


def loop_residual_from_poses(model: Model, T, D, modes):
    """Active constraint rows ``g`` ``[n_rows]`` from per-slot poses ``T [S,3,3]``, ``D [S,3]``
    and modal coordinates ``[S, n]`` (the inertial frame stands in for a missing parent)."""
    topo = model.topo
    Tx, Dx, mx = _poses_with_ground(T, D, modes)
    a, b = topo.cut_slot_a, topo.cut_slot_b

    def one(c, Ta, Da, da, Tb, Db, db):
        return residual_rows(model.cut, c, *_frames(model, c, Ta, Da, da, Tb, Db, db))

    g = jax.vmap(one)(jnp.arange(len(topo.cut_names)), Tx[a], Dx[a], mx[a], Tx[b], Dx[b], mx[b])
    return g[topo.cut_row_cut, topo.cut_row_k]


class CutTerms(eqx.Module):
    """Cut-constraint terms at the current state (active rows ``r``): ``g``, ``gdot``, the
    Jacobians ``G_a``, ``G_b`` ``[r, n]`` with respect to the two bodies' ``q^t`` (local chart),
    and ``bias = G_t (Jdot qdot) + d^2/ds^2 g(q^t + s qdot^t)``."""

    g: jax.Array
    gdot: jax.Array
    Ga: jax.Array
    Gb: jax.Array
    bias: jax.Array


def cut_terms(model: Model, kin) -> CutTerms:
    """Evaluate :class:`CutTerms` from the tree kinematics (chart ``T = T_0 expm2(psi)``)."""
    topo = model.topo
    dtype = kin.D.dtype
    nd = topo.ndof
    Tx, Dx, mx = _poses_with_ground(kin.T, kin.D, kin.coords.q[:, NDOF:])
    vx = _ground(kin.v, jnp.zeros(nd, dtype))
    ax = _ground(kin.a, jnp.zeros(nd, dtype))
    a, b = topo.cut_slot_a, topo.cut_slot_b

    def one(c, T0a, Da, da, va, aa, T0b, Db, db, vb, ab):
        def g_of(qa, qb):
            Ta = T0a @ expm2(qa[3:6])
            Tb = T0b @ expm2(qb[3:6])
            return residual_rows(model.cut, c, *_frames(model, c, Ta, qa[:3], qa[6:], Tb, qb[:3], qb[6:]))

        qa = jnp.concatenate([Da, jnp.zeros(3, dtype), da])
        qb = jnp.concatenate([Db, jnp.zeros(3, dtype), db])
        g = g_of(qa, qb)
        Ga, Gb = jax.jacfwd(g_of, argnums=(0, 1))(qa, qb)
        first = lambda e: jax.jvp(g_of, (qa + e * va, qb + e * vb), (va, vb))[1]  # noqa: E731
        gdot, quad = jax.jvp(first, (jnp.zeros((), dtype),), (jnp.ones((), dtype),))
        return g, gdot, Ga, Gb, quad + Ga @ aa + Gb @ ab

    g, gdot, Ga, Gb, bias = jax.vmap(one)(
        jnp.arange(len(topo.cut_names)), Tx[a], Dx[a], mx[a], vx[a], ax[a],
        Tx[b], Dx[b], mx[b], vx[b], ax[b])
    r, k = topo.cut_row_cut, topo.cut_row_k
    return CutTerms(g[r, k], gdot[r, k], Ga[r, k], Gb[r, k], bias[r, k])


def row_gains(model: Model):
    """Baumgarte ``(alpha, beta)`` of every active row ``[r, 2]``."""
    return model.cut.baumgarte[model.topo.cut_row_cut]


def unit_forces(topo, ct: CutTerms):
    """``J^{-T} C^c`` as ``[S, n, r]``: row ``i``'s unit multiplier acts on bodies a and b only."""
    r = topo.n_cut_rows
    Z = jnp.zeros((topo.S + 1, topo.ndof, r), ct.Ga.dtype)
    cols = np.arange(r)
    Z = Z.at[topo.cut_slot_a[topo.cut_row_cut], :, cols].add(ct.Ga)
    Z = Z.at[topo.cut_slot_b[topo.cut_row_cut], :, cols].add(ct.Gb)
    return Z[:-1]


def row_accelerations(topo, ct: CutTerms, Jqdd):
    """``G_t (J qddot)`` for each active row and each column of ``Jqdd`` ``[S, n, k]`` -> ``[r, k]``."""
    X = jnp.concatenate([Jqdd, jnp.zeros((1,) + Jqdd.shape[1:], Jqdd.dtype)], 0)
    ra = topo.cut_slot_a[topo.cut_row_cut]
    rb = topo.cut_slot_b[topo.cut_row_cut]
    return jnp.einsum("rn,rnk->rk", ct.Ga, X[ra]) + jnp.einsum("rn,rnk->rk", ct.Gb, X[rb])


def cut_wrench(model: Model, T, D, modes, lam_rows):
    """Wrench the cut joint's parent side exerts on its child at frame B (inertial frame, torque
    about B's origin) ``([C,3], [C,3])``, by virtual power: perturb B's pose by a translation
    ``dx`` and a rotation ``dtheta`` (inertial) and contract ``dg/d(dx, dtheta)`` with the
    multipliers."""
    topo = model.topo
    dtype = D.dtype
    C = len(topo.cut_names)
    Tx, Dx, mx = _poses_with_ground(T, D, modes)
    a, b = topo.cut_slot_a, topo.cut_slot_b
    lam = jnp.zeros((C, len(ROW_NAMES)), dtype).at[topo.cut_row_cut, topo.cut_row_k].set(lam_rows)

    def one(c, Ta, Da, da, Tb, Db, db, l):
        xA, RA, xB, RB = _frames(model, c, Ta, Da, da, Tb, Db, db)
        mask = jnp.asarray(topo.cut_rows)[c]
        h = lambda e: residual_rows(model.cut, c, xA, RA, xB + e[:3], rotvec_to_matrix(e[3:]) @ RB)  # noqa: E731
        Jb = jax.jacfwd(h)(jnp.zeros(6, dtype))
        w = Jb.T @ jnp.where(mask, l, 0.0)
        return w[:3], w[3:]

    return jax.vmap(one)(jnp.arange(C), Tx[a], Dx[a], mx[a], Tx[b], Dx[b], mx[b], lam)


# --------------------------------------------------------------------------------------------
# Consistent states: assembly and projection onto the constraint manifold
# --------------------------------------------------------------------------------------------


def _retract(model: Model, q, du):
    """``q`` moved by a ``u``-space increment: scalar coordinates add, quaternions turn by the
    body-frame rotation vector ``du`` (first-order exponential, renormalised)."""
    topo = model.topo
    for (key, (i, n)) in topo.q_index.items():
        j = topo.v_index[key][0]
        if n == 1:
            q = q.at[i].add(du[j])
        else:
            dq = quat_multiply(q[i:i + 4], jnp.concatenate([jnp.ones(1, q.dtype), 0.5 * du[j:j + 3]]))
            q = q.at[i:i + 4].set(dq / jnp.linalg.norm(dq))
    return q


def loop_residual(model: Model, state: State, t=0.0):
    """Active cut-constraint rows ``g(q, t)`` ``[n_rows]`` (named by ``topo.cut_row_names``)."""
    from ._kinematics import joint_coordinates, poses

    c = joint_coordinates(model, state, t)
    T, D = poses(model, c.q, c.quat)
    return loop_residual_from_poses(model, T, D, c.q[:, NDOF:])


def loop_velocity(model: Model, state: State, t=0.0):
    """``gdot = G u + dg/dt`` of the active rows (the constraint velocity)."""
    from ._kinematics import kinematics

    return cut_terms(model, kinematics(model, state, t)).gdot


def _jacobian_u(model, state, t):
    """``G = dg/du`` (``u``-space increments of the free coordinates) ``[n_rows, nv]``."""
    return jax.jacfwd(lambda du: loop_residual(model, State(_retract(model, state.q, du), state.u), t))(
        jnp.zeros_like(state.u))


def _project_step(model, state, t, hold_mask, iters):
    """Fixed-iteration Gauss-Newton onto ``g = 0`` (minimum-norm corrections of the coordinates
    not held), then the exact velocity projection ``u -> u - G^+ gdot``."""

    def newton(_, q):
        s = State(q, state.u)
        G = _jacobian_u(model, s, t) * hold_mask
        return _retract(model, q, -jnp.linalg.pinv(G, rtol=1e-10) @ loop_residual(model, s, t))

    q = jax.lax.fori_loop(0, iters, newton, state.q)
    s = State(q, state.u)
    G = _jacobian_u(model, s, t) * hold_mask
    u = state.u - jnp.linalg.pinv(G, rtol=1e-10) @ loop_velocity(model, s, t)
    return State(q, u)


@eqx.filter_jit
def project(model: Model, state: State, t=0.0, iters: int = 3) -> State:
    """Project ``state`` onto the constraint manifold: Gauss-Newton on ``g(q) = 0`` (``iters``
    minimum-norm steps), then ``u`` onto ``gdot = 0``. Jit- and vmap-friendly (fixed iteration
    count); :func:`assemble` is the checked version for initial states."""
    if not model.topo.n_cut_rows:
        return state
    return _project_step(model, state, t, jnp.ones(model.nv, state.u.dtype), iters)


def _hold_mask(model, hold):
    mask = np.ones(model.nv)
    for key in hold:
        key = tuple(key)
        if key not in model.topo.v_index:
            raise SceneError(f"assemble: field 'hold': joint '{key[0]}' has no free coordinate '{key[1]}'")
        i0, n = model.topo.v_index[key]
        mask[i0:i0 + n] = 0.0
    return mask


def rank_check(model: Model, G, tol=1e-9):
    """Raise a :class:`SceneError` naming the dependent cut-constraint rows if ``G`` (rows =
    active cut rows) is rank deficient."""
    G = np.asarray(G)
    if G.shape[0] == 0:
        return
    U, sv, _ = np.linalg.svd(G)
    scale = max(sv.max(initial=0.0), 1.0)
    rank = int((sv > tol * scale).sum())
    if rank == G.shape[0]:
        return
    null = U[:, rank:]
    involved = [model.topo.cut_row_names[i] for i in np.nonzero(np.abs(null).max(1) > 1e-6)[0]]
    rows = ", ".join(f"joint '{j}' row {r}" for j, r in involved)
    raise SceneError(
        f"cut joints: the loop constraints are redundant (rank {rank} of {G.shape[0]} rows); the "
        f"dependent rows are {rows}. Lock fewer coordinates at the cut (e.g. a planar loop closes "
        "with General(..., translations='z', rotations='xyz'), which locks only the two in-plane "
        "translations; a Revolute or Spherical cut over-constrains it)")


def assemble(model: Model, state: State, t=0.0, hold=(), tol: float = 1e-10,
             max_iter: int = 50) -> State:
    """A consistent initial state near ``state``: positions with ``g(q) = 0`` and rates with
    ``gdot = 0``, changing the coordinates not named in ``hold`` (``[(joint, coordinate)]``) by
    minimum-norm Gauss-Newton steps.

    Raises :class:`SceneError` naming the cut joint when the loop cannot close (residual above
    ``tol`` after ``max_iter`` steps) and naming the rows when the cut constraints are redundant.
    """
    model.check_state(state)
    topo = model.topo
    if not topo.n_cut_rows:
        return state
    mask = jnp.asarray(_hold_mask(model, hold), state.u.dtype)
    res = eqx.filter_jit(loop_residual)
    step = eqx.filter_jit(lambda m, s, t: _project_step(m, s, t, mask, 1))
    s = state
    for _ in range(max_iter):
        g = np.asarray(res(model, s, t))
        if np.abs(g).max() <= tol:
            break
        s = step(model, s, t)
    g = np.asarray(res(model, s, t))
    if not np.all(np.isfinite(g)) or np.abs(g).max() > tol:
        i = int(np.nanargmax(np.abs(g)))
        jname, row = topo.cut_row_names[i]
        raise SceneError(
            f"cut joint '{jname}': the loop cannot close (row {row} residual {g[i]:.3g} after "
            f"{max_iter} Gauss-Newton steps); check the bodies' lengths and joint positions, or "
            "start nearer an assembled configuration")
    G = np.asarray(eqx.filter_jit(_jacobian_u)(model, s, t)) * np.asarray(mask)
    rank_check(model, G)
    s = step(model, s, t)  # velocity projection (positions already closed)
    return State(s.q, s.u)

