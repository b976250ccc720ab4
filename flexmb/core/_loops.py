"""Closed loops through cut joints (docs/formulation.md §6; the paper's Eqs. 23 and 29): the run-time terms.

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

from ..model import NDOF, ROW_NAMES, CutData, Model
from ._rotation import expm2, rotvec_to_matrix, vee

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
    a, b = topo.cuts.slot_a, topo.cuts.slot_b

    def one(c, Ta, Da, da, Tb, Db, db):
        return residual_rows(model.cut, c, *_frames(model, c, Ta, Da, da, Tb, Db, db))

    g = jax.vmap(one)(jnp.arange(len(topo.cuts.names)), Tx[a], Dx[a], mx[a], Tx[b], Dx[b], mx[b])
    return g[topo.cuts.row_cut, topo.cuts.row_k]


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
    nd = topo.state.ndof
    Tx, Dx, mx = _poses_with_ground(kin.T, kin.D, kin.coords.q[:, NDOF:])
    vx = _ground(kin.v, jnp.zeros(nd, dtype))
    ax = _ground(kin.a, jnp.zeros(nd, dtype))
    a, b = topo.cuts.slot_a, topo.cuts.slot_b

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
        jnp.arange(len(topo.cuts.names)), Tx[a], Dx[a], mx[a], vx[a], ax[a],
        Tx[b], Dx[b], mx[b], vx[b], ax[b])
    r, k = topo.cuts.row_cut, topo.cuts.row_k
    return CutTerms(g[r, k], gdot[r, k], Ga[r, k], Gb[r, k], bias[r, k])


def row_gains(model: Model):
    """Baumgarte ``(alpha, beta)`` of every active row ``[r, 2]``."""
    return model.cut.baumgarte[model.topo.cuts.row_cut]


def unit_forces(topo, ct: CutTerms):
    """``J^{-T} C^c`` as ``[S, n, r]``: row ``i``'s unit multiplier acts on bodies a and b only."""
    r = topo.cuts.n_rows
    Z = jnp.zeros((topo.tree.S + 1, topo.state.ndof, r), ct.Ga.dtype)
    cols = np.arange(r)
    Z = Z.at[topo.cuts.slot_a[topo.cuts.row_cut], :, cols].add(ct.Ga)
    Z = Z.at[topo.cuts.slot_b[topo.cuts.row_cut], :, cols].add(ct.Gb)
    return Z[:-1]


def row_accelerations(topo, ct: CutTerms, Jqdd):
    """``G_t (J qddot)`` for each active row and each column of ``Jqdd`` ``[S, n, k]`` -> ``[r, k]``."""
    X = jnp.concatenate([Jqdd, jnp.zeros((1,) + Jqdd.shape[1:], Jqdd.dtype)], 0)
    ra = topo.cuts.slot_a[topo.cuts.row_cut]
    rb = topo.cuts.slot_b[topo.cuts.row_cut]
    return jnp.einsum("rn,rnk->rk", ct.Ga, X[ra]) + jnp.einsum("rn,rnk->rk", ct.Gb, X[rb])


def cut_wrench(model: Model, T, D, modes, lam_rows):
    """Wrench the cut joint's parent side exerts on its child at frame B (inertial frame, torque
    about B's origin) ``([C,3], [C,3])``, by virtual power: perturb B's pose by a translation
    ``dx`` and a rotation ``dtheta`` (inertial) and contract ``dg/d(dx, dtheta)`` with the
    multipliers."""
    topo = model.topo
    dtype = D.dtype
    C = len(topo.cuts.names)
    Tx, Dx, mx = _poses_with_ground(T, D, modes)
    a, b = topo.cuts.slot_a, topo.cuts.slot_b
    lam = jnp.zeros((C, len(ROW_NAMES)), dtype).at[topo.cuts.row_cut, topo.cuts.row_k].set(lam_rows)

    def one(c, Ta, Da, da, Tb, Db, db, l):
        xA, RA, xB, RB = _frames(model, c, Ta, Da, da, Tb, Db, db)
        mask = jnp.asarray(topo.cuts.rows)[c]
        h = lambda e: residual_rows(model.cut, c, xA, RA, xB + e[:3], rotvec_to_matrix(e[3:]) @ RB)  # noqa: E731
        Jb = jax.jacfwd(h)(jnp.zeros(6, dtype))
        w = Jb.T @ jnp.where(mask, l, 0.0)
        return w[:3], w[3:]

    return jax.vmap(one)(jnp.arange(C), Tx[a], Dx[a], mx[a], Tx[b], Dx[b], mx[b], lam)


# --------------------------------------------------------------------------------------------
# Consistent states: assembly and projection onto the constraint manifold
# --------------------------------------------------------------------------------------------
