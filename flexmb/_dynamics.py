"""Order-N forward and inverse dynamics (FORMULATION §4-5; Eqs. 21-22, 24-28).

Equations of motion in the full joint coordinates (six per body):

    M qddot + F = Q_q + C Lambda,     C^T qddot = a_c,
    M = J^T M^t J,   F = J^T y,   y = Mdot^t qtdot + M^t (J-dot qdot) - d(K - P)/dq^t,

where ``C`` selects the locked and prescribed coordinates, ``a_c`` their accelerations (zero,
or the prescribed ones) and ``Lambda`` are the joint reactions (and actuator efforts of
prescribed coordinates). With ``G_j = R_j^{-1}``, ``H_j = -R_j^{-1} R^n_j`` and
``W_j = (M^t_j)^{-1}``, Eq. 22 gives ``J^{-1} = R^{-1}(U - R^n)``: ``(J^{-1} x)_j = G_j x_j +
H_j x_p`` and ``(J^{-T} w)_j = G_j^T w_j + sum_children H_c^T w_c`` — one gather and one scatter,
no recursion. The unconstrained accelerations are ``qddot_0 = J^{-1} W (J^{-T} Q_q + Q^t - y)``.

Multipliers (Eqs. 26-28 organised by level). Write ``x = W J^{-T} C Lambda`` (the q^t-space
acceleration the multipliers cause). Eliminating the deepest level first, a body's multipliers
depend only on its parent's ``x_p``:

    Lambda_j = Dhat_j^{-1} (rhat_j - C_j^T H_j x_p),
    Dhat_j = C_j^T G_j What_j G_j^T C_j,   What_j = (M^t_j + K_j)^{-1},
    rhat_j = a_c - C_j^T qddot_0j - C_j^T G_j What_j s_j,
    K_p = sum_c H_c^T C_c Dhat_c^{-1} C_c^T H_c,   s_p = sum_c H_c^T C_c Dhat_c^{-1} rhat_c,

and then ``x_j = What_j (G_j^T C_j Lambda_j + s_j)`` root to leaf. ``K_p`` is the sibling
group's Schur complement folded into its parent (the Woodbury form of FORMULATION §5), so a
level is eliminated with per-body work only: O(N) work, O(depth) sequential steps, no fill and
no dense sibling blocks. Finally ``qddot = qddot_0 + J^{-1} x``. The factors (``What``,
``Dhat^{-1}``) do not depend on the right-hand sides, so they are computed once
(:func:`_factor`) and reused by every solve (:func:`_sweep`).

Derivatives (tree scenes): ``udot`` is the root of the inverse-dynamics residual
``tau_f(udot; theta) = 0``, so ``d udot = -M_ff^{-1} d tau_f`` and ``d Lambda = d tau_c +
M_cf d udot`` (:func:`_tree_dynamics_jvp`): a jvp of the inverse dynamics (no inverses or
elimination in it) and one more solve with the same factors. Reverse mode transposes that.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _sweeps
from ._energy import joint_generalized_forces, slot_energy_terms, spring_energy
from ._linalg import embed_block, interleave, mm, mtv, mv, spd_inverse, transpose
from ._kinematics import Kinematics, joint_coordinates, level_unroll, kinematics, point_kinematics
from ._model import NDOF, Model, SceneError, State


class Loads(eqx.Module):
    """Applied loads: joint efforts on the free coordinates (``u``-shaped), forces on named
    points ``[P, 3]`` and torques on bodies ``[N, 3]``, both in the inertial frame."""

    effort: jax.Array | None = None
    point_force: jax.Array | None = None
    body_torque: jax.Array | None = None


class Dynamics(eqx.Module):
    """Result of :func:`forward_dynamics` / :func:`inverse_dynamics`.

    Attributes:
        udot: accelerations of the free coordinates (``u``-shaped).
        qddot: per-body six joint-coordinate accelerations ``[N, 6]``.
        multipliers: ``Lambda`` per body ``[N, 6]`` (zero on free coordinates): the generalized
            constraint forces on the locked and prescribed coordinates.
        reaction_force, reaction_torque: the constraint wrench the parent (or the inertial frame)
            exerts on each body through its joint, inertial frame, torque about the joint point
            (the body frame's origin) ``[N, 3]``.
        effort: joint efforts on the free coordinates (inverse dynamics; input for forward).
        cut_force, cut_torque: wrench each cut joint's parent side exerts on its child at the
            child's frame B (inertial frame, torque about B's origin) ``[C, 3]``.
    """

    udot: jax.Array
    qddot: jax.Array
    multipliers: jax.Array
    reaction_force: jax.Array
    reaction_torque: jax.Array
    effort: jax.Array
    cut_force: jax.Array | None = None
    cut_torque: jax.Array | None = None

    def actuator_effort(self, model: Model) -> dict:
        """Efforts of prescribed coordinates: ``{(joint, coordinate): value}``."""
        s_of_body = {int(s): i for i, s in enumerate(model.topo.slot_of_body)}
        return {(j, c): self.multipliers[..., s_of_body[s], k]
                for s, k, _, j, c in model.topo.prescribed}


def _parent_index(topo):
    return np.where(topo.parent < topo.S, topo.parent, topo.S)


def apply_J_inv(topo, G, H, x):
    """``(J^{-1} x)_j = G_j x_j + H_j x_p`` (Eq. 22: diagonal and parent blocks only)."""
    xp = jnp.concatenate([x, jnp.zeros((1, x.shape[-1]), x.dtype)])[_parent_index(topo)]
    return mv(G, x) + mv(H, xp)


def apply_J_inv_T(topo, G, H, w):
    """``(J^{-T} w)_j = G_j^T w_j + sum_children H_c^T w_c``."""
    own = mtv(G, w)
    up = mtv(H, w)
    acc = jnp.zeros((topo.S + 1, w.shape[-1]), w.dtype).at[_parent_index(topo)].add(up)
    return own + acc[:-1]


def external_qt_forces(model: Model, kin: Kinematics, loads: Loads | None):
    """Generalized forces in q^t space ``[S, 6]`` of point forces and body torques."""
    topo = model.topo
    dtype = kin.T.dtype
    Qt = jnp.zeros((topo.S, topo.ndof), dtype)
    if loads is None:
        return Qt
    if loads.point_force is not None:
        f = jnp.asarray(loads.point_force, dtype)
        if f.shape != (len(topo.point_names), 3):
            raise SceneError(f"loads: field 'point_force' must have shape ({len(topo.point_names)}, 3), got {f.shape}")
        s = topo.point_slot
        fb = jnp.einsum("pji,pj->pi", kin.T[s], f)  # body-frame force
        if topo.n_modes:  # on the deformed point; modal force Phi^T f_body
            r = model.points + jnp.einsum("pin,pn->pi", model.point_modes, kin.coords.q[s, NDOF:])
            parts = [f, jnp.cross(r, fb), jnp.einsum("pin,pi->pn", model.point_modes, fb)]
        else:
            parts = [f, jnp.cross(model.points, fb)]
        Qt = Qt.at[s].add(jnp.concatenate(parts, -1))
    if loads.body_torque is not None:
        tau = jnp.asarray(loads.body_torque, dtype)
        if tau.shape != (topo.n_bodies, 3):
            raise SceneError(f"loads: field 'body_torque' must have shape ({topo.n_bodies}, 3), got {tau.shape}")
        s = topo.slot_of_body
        tb = jnp.einsum("bji,bj->bi", kin.T[s], tau)
        Qt = Qt.at[s, 3:6].add(tb)
    return Qt


def _effort_slots(model: Model, loads: Loads | None, dtype):
    topo = model.topo
    e = jnp.zeros((topo.S, topo.ndof), dtype)
    if loads is None or loads.effort is None:
        return e, jnp.zeros(topo.nv, dtype)
    eff = jnp.asarray(loads.effort, dtype)
    if eff.shape != (topo.nv,):
        raise SceneError(f"loads: field 'effort' must have shape ({topo.nv},), got {eff.shape}")
    src = topo.v_source
    if topo.nv:
        e = e.at[src[:, 0], src[:, 1]].set(eff)
    return e, eff


def _check_euler(model: Model, q, out, tol):
    """Raise (at run time, inside jit too) if an Euler-angle joint is at gimbal lock (``q``:
    the joint coordinates per slot)."""
    for s, jname in model.topo.euler_joints:
        c = jnp.abs(jnp.cos(q[s, 4]))
        out = eqx.error_if(
            out, c < tol,
            f"joint '{jname}': Euler-angle attitude is singular (middle angle at +-90 degrees, "
            "gimbal lock); use the default quaternion rotation",
        )
    return out


class _Terms(eqx.Module):
    kin: Kinematics
    Mt: jax.Array
    y: jax.Array
    G: jax.Array
    H: jax.Array
    z: jax.Array  # J^{-T} Q_q + Q^t - y


def _terms(model: Model, state: State, t, loads) -> _Terms:
    topo = model.topo
    kin = kinematics(model, state, t)
    dtype = kin.T.dtype
    Mt, y, _, _ = slot_energy_terms(model, kin.T, kin.D, kin.v, kin.a, kin.coords.q[:, NDOF:])
    G = kin.G
    H = -mm(G, kin.Rn)
    eslots, _ = _effort_slots(model, loads, dtype)
    Qq = joint_generalized_forces(model, kin.coords, eslots)
    z = apply_J_inv_T(topo, G, H, Qq) + external_qt_forces(model, kin, loads) - y
    return _Terms(kin, Mt, y, G, H, z)


class _Factors(eqx.Module):
    """Per-level factors of the elimination (they depend on ``M^t``, ``G``, ``H`` and the
    constraint mask only, not on the right-hand sides): ``What``, ``G What``, ``Dhat^{-1}``
    and ``H^T Dhat^{-1}``, each ``[L, W, n, n]``."""

    What: jax.Array
    GW: jax.Array
    Dinv: jax.Array
    HtD: jax.Array


def _levels(topo, a):
    return a.reshape((topo.L, topo.W) + a.shape[1:])


def _narrow_levels(topo):
    """Levels whose bodies are all rigid (padding lanes count as rigid): their blocks are
    ``diag(B_6, I)`` with the padded modal coordinates inert, so they are eliminated on the
    6x6 block alone (:func:`_factor`). None in a rigid scene (nothing is padded there)."""
    if topo.ndof == NDOF:
        return np.zeros(topo.L, bool)
    return ~topo.flex_slot.reshape(topo.L, topo.W).any(1)


def _block_factors(Mt_l, G_l, m_l, Kc):
    """One level's ``What = (M^t + K)^{-1}``, ``G What`` and ``Dhat^{-1}`` (module docstring)."""
    n = Mt_l.shape[-1]
    What = spd_inverse(Mt_l + Kc)
    GW = mm(G_l, What)
    mask2 = m_l[:, :, None] * m_l[:, None, :]
    Dhat = mask2 * mm(GW, transpose(G_l)) + (1.0 - m_l)[:, :, None] * jnp.eye(n, dtype=Mt_l.dtype)
    return What, GW, spd_inverse(Dhat) * mask2


def _factor_level(Mt_l, G_l, H_l, m_l, Kc):
    """One level's factors: those of :func:`_block_factors`, ``H^T Dhat^{-1}`` and the
    contribution ``H^T Dhat^{-1} H`` to the parents' ``K``."""
    What, GW, Dinv = _block_factors(Mt_l, G_l, m_l, Kc)
    HtD = mm(transpose(H_l), Dinv)
    return What, GW, Dinv, HtD, mm(HtD, H_l)


def _factor_rigid_level(Mt_l, G_l, H_l, m_l, Kc):
    """:func:`_factor_level` for a level of rigid bodies: the same factors from the 6x6 blocks
    (``Mt``, ``G`` are ``diag(B_6, I)``, ``Kc`` and the rows of ``H`` vanish off the rigid
    coordinates; the parent's columns of ``H`` are kept, for a flexible parent)."""
    n, k = Mt_l.shape[-1], NDOF
    What6, GW6, Dinv6 = _block_factors(Mt_l[:, :k, :k], G_l[:, :k, :k], m_l[:, :k], Kc[:, :k, :k])
    H6 = H_l[:, :k, :]
    HtD = mm(transpose(H6), Dinv6)  # [W, n, 6]
    pad = jnp.zeros(HtD.shape[:-1] + (n - k,), HtD.dtype)
    return (embed_block(What6, n, 1.0), embed_block(GW6, n, 1.0), embed_block(Dinv6, n),
            jnp.concatenate([HtD, pad], -1), mm(HtD, H6))


def _factor(topo, Mt, G, H, m) -> _Factors:
    """Leaf-to-root factorisation of the elimination (see module docstring): ``What_j``,
    ``Dhat_j^{-1}`` level by level, with ``K_p`` of each sibling group folded into its parent.
    Levels of rigid bodies in a flexible scene take the 6x6 route (``lax.cond`` on a static
    per-level flag: one branch runs)."""
    n = Mt.shape[-1]
    narrow = _narrow_levels(topo)

    def step(Kc, x):
        Mt_l, G_l, H_l, m_l, nar_l = x
        args = (Mt_l, G_l, H_l, m_l, Kc)
        if narrow.all():
            out = _factor_rigid_level(*args)
        elif narrow.any():
            out = jax.lax.cond(nar_l, _factor_rigid_level, _factor_level, *args)
        else:
            out = _factor_level(*args)
        What, GW, Dinv, HtD, Kup = out
        return Kup, _Factors(What, GW, Dinv, HtD)

    lv = lambda a: _levels(topo, a)  # noqa: E731
    return _sweeps.up(topo, step, (lv(Mt), lv(G), lv(H), lv(m), narrow), jnp.zeros((n, n), Mt.dtype),
                      unroll=level_unroll(topo))


def block_inverse(topo, Mt):
    """``(M^t_j)^{-1}`` per slot: the 6x6 block alone for rigid bodies of a flexible scene
    (their blocks are ``diag(M_6, I)``), the full block for flexible ones."""
    if topo.ndof == NDOF or topo.flex_slot.all():
        return spd_inverse(Mt)
    fs, rs = np.nonzero(topo.flex_slot)[0], np.nonzero(~topo.flex_slot)[0]
    return interleave([spd_inverse(Mt[fs]), embed_block(spd_inverse(Mt[rs, :NDOF, :NDOF]), topo.ndof, 1.0)],
                      [fs, rs])


def _sweep(topo, fac: _Factors, G, H, r, m):
    """Multipliers and their q^t accelerations for right-hand sides ``r`` [S,n,k] (zero off
    the constrained mask ``m`` [S,n]) given the factors: ``s_p`` leaf to root, then
    ``Lambda_j`` and ``x_j`` root to leaf. Linear in ``r``. Returns ``Lambda``, ``x`` [S,n,k]."""
    n, k = r.shape[-2], r.shape[-1]
    dtype = r.dtype
    lv = lambda a: _levels(topo, a)  # noqa: E731

    def back(sc, x):
        GW_l, HtD_l, r_l, m_l = x
        rhat = m_l[..., None] * (r_l - mm(GW_l, sc))
        return mm(HtD_l, rhat), (rhat, sc)

    rhat, sc = _sweeps.up(topo, back, (fac.GW, fac.HtD, lv(r), lv(m)), jnp.zeros((n, k), dtype),
                          unroll=level_unroll(topo))

    def fwd(xp, x):
        What_l, Dinv_l, rhat_l, sc_l, G_l, H_l, m_l = x
        lam = mm(Dinv_l, rhat_l - m_l[..., None] * mm(H_l, xp))
        x = mm(What_l, mm(transpose(G_l), lam) + sc_l)
        return x, (lam, x)

    lam, x = _sweeps.down(topo, fwd, (fac.What, fac.Dinv, rhat, sc, lv(G), lv(H), lv(m)),
                          jnp.zeros((n, k), dtype), unroll=level_unroll(topo))
    return lam.reshape(topo.S, n, k), x.reshape(topo.S, n, k)


def _eliminate(topo, Mt, G, H, r, m):
    """Level-ordered elimination of the multipliers (see module docstring).

    ``r`` [S,n,k] right-hand sides ``a_c - C^T qddot_0`` (zero off ``m``; ``k`` of them, all
    eliminated with one factorisation), ``m`` [S,n] the constrained-coordinate mask. Returns
    ``Lambda`` [S,n,k] and ``x`` [S,n,k].
    """
    return _sweep(topo, _factor(topo, Mt, G, H, m), G, H, r, m)


def _reactions(model, T, G, lam):
    """Constraint wrench on each body from its joint: ``G_j^T C_j Lambda_j`` in q^t space."""
    w = mtv(G, lam)
    s = model.topo.slot_of_body
    return w[s, :3], jnp.einsum("bij,bj->bi", T[s], w[s, 3:6])


def _tree_solve(topo, tm, W, Z, a_c, fac: _Factors | None = None):
    """Tree forward dynamics for ``k`` right-hand sides at once: q^t-space forces ``Z``
    [S,n,k] and constrained-coordinate accelerations ``a_c`` [S,n,k] (``fac``: the
    elimination's factors, computed here if not given). Returns ``qddot``, ``J qddot`` and the
    tree multipliers, each [S,n,k]."""
    WZ = mm(W, Z)
    qdd0 = jax.vmap(lambda x: apply_J_inv(topo, tm.G, tm.H, x), -1, -1)(WZ)
    m = jnp.asarray(topo.constrained, Z.dtype)
    if fac is None:
        fac = _factor(topo, tm.Mt, tm.G, tm.H, m)
    lam, x = _sweep(topo, fac, tm.G, tm.H, m[..., None] * (a_c - qdd0), m)
    qdd = qdd0 + jax.vmap(lambda y: apply_J_inv(topo, tm.G, tm.H, y), -1, -1)(x)
    return qdd, WZ + x, lam


def _cut_solve(model, tm, W, qdd_p):
    """Tree + cut-joint multipliers (Eq. 29, see :mod:`flexmb._loops`): solve the tree for the
    applied loads and for each cut row's unit force, then ``A Lambda^c = b`` with
    ``A = G_t (J qddot_k)`` and ``b = -bias - 2 alpha gdot - beta^2 g - G_t (J qddot_0)``."""
    from . import _loops

    topo = model.topo
    ct = _loops.cut_terms(model, tm.kin)
    Zc = _loops.unit_forces(topo, ct)
    r = topo.n_cut_rows
    Z = jnp.concatenate([tm.z[..., None], Zc], -1)
    a_c = jnp.concatenate([qdd_p[..., None], jnp.zeros(qdd_p.shape + (r,), qdd_p.dtype)], -1)
    qdd, Jqdd, lam = _tree_solve(topo, tm, W, Z, a_c)
    Gq = _loops.row_accelerations(topo, ct, Jqdd)
    gains = _loops.row_gains(model)
    b = -ct.bias - 2.0 * gains[:, 0] * ct.gdot - gains[:, 1] ** 2 * ct.g - Gq[:, 0]
    A = Gq[:, 1:]
    ev = jnp.linalg.eigvalsh(jax.lax.stop_gradient(0.5 * (A + A.T)))
    A = eqx.error_if(
        A, ev[0] <= 1e-11 * jnp.maximum(ev[-1], 1e-300),
        "cut joints " + ", ".join(repr(c) for c in topo.cut_names) + ": the loop constraints are "
        "redundant or the loop is at a singular configuration (rank-deficient cut Jacobian); "
        "flexmb.assemble names the dependent rows")
    lam_c = jnp.linalg.solve(A, b)
    coef = jnp.concatenate([jnp.ones(1, b.dtype), lam_c])
    return qdd @ coef, lam @ coef, lam_c


def _tree_primal(model: Model, state: State, t, loads):
    """Tree forward dynamics (no cut joints): ``udot``, ``Lambda`` [S,n], the body blocks
    ``G`` and attitudes ``T`` (for the reactions), and what the derivative rule reuses."""
    topo = model.topo
    tm = _terms(model, state, t, loads)
    W = block_inverse(topo, tm.Mt)
    m = jnp.asarray(topo.constrained, W.dtype)
    fac = _factor(topo, tm.Mt, tm.G, tm.H, m)
    qdd, _, lam = _tree_solve(topo, tm, W, tm.z[..., None], tm.kin.coords.qdd_prescribed[..., None], fac)
    out = (_free_part(topo, qdd[..., 0]), lam[..., 0], tm.G, tm.kin.T)
    return out, (tm, W, fac)


def _free_part(topo, x):
    """The free coordinates' entries of a per-slot array ``[S, n]`` (``u``-shaped)."""
    src = topo.v_source
    return x[src[:, 0], src[:, 1]] if topo.nv else jnp.zeros(0, x.dtype)


def _with_free(topo, x, free):
    """``x`` [S, n] with the free coordinates' entries set to ``free`` (inverse of :func:`_free_part`)."""
    src = topo.v_source
    return x.at[src[:, 0], src[:, 1]].set(free) if topo.nv else x


@eqx.filter_custom_jvp
def _tree_dynamics(model: Model, state: State, t, loads):
    """:func:`_tree_primal`'s outputs, differentiated implicitly (see :func:`_tree_dynamics_jvp`)."""
    return _tree_primal(model, state, t, loads)[0]


@_tree_dynamics.def_jvp
def _tree_dynamics_jvp(primals, tangents):
    """Derivatives of the forward dynamics by the implicit function theorem instead of through
    the solve. ``udot`` is the root of the inverse-dynamics residual ``tau_f(udot; theta) = 0``
    (``tau = M qddot + F - Q``, Eq. 21, on the free coordinates; ``theta`` = model, state, time
    and loads) and the multipliers are ``Lambda = tau_c``. With ``dtau = (d tau/d theta) dtheta``
    at fixed ``udot`` (one jvp of the order-N inverse dynamics) and ``M_ff = d tau_f/d udot``:

        d udot = -M_ff^{-1} dtau_f,        d Lambda = dtau_c + M_cf d udot,

    and ``M_ff^{-1}`` applied with the primal's own factors: the tree solve with force
    ``-dtau_f`` on the free coordinates and ``a_c = 0`` returns ``d udot`` and ``M_cf d udot``
    as its multipliers. Reverse mode transposes this linear map (a solve with the same factors)
    and takes the VJP of the inverse dynamics, which has no inverses or elimination in it."""
    model, state, t, loads = primals
    topo = model.topo
    out, (tm, W, fac) = _tree_primal(model, state, t, loads)
    udot = out[0]

    def residual(model, state, t, loads):
        tau, kin = _inverse_tau(model, state, udot, t, loads)
        return tau, kin.G, kin.T

    _, d = eqx.filter_jvp(residual, primals, tangents)
    dtau, dG, dT = [jnp.zeros(shape, W.dtype) if dx is None else dx
                    for shape, dx in zip([(topo.S, topo.ndof), out[2].shape, out[3].shape], d)]
    free = jnp.asarray(topo.free, W.dtype)
    Z = apply_J_inv_T(topo, tm.G, tm.H, -free * dtau)
    dqdd, _, dlam = _tree_solve(topo, tm, W, Z[..., None], jnp.zeros_like(Z)[..., None], fac)
    m = jnp.asarray(topo.constrained, W.dtype)
    return out, (_free_part(topo, dqdd[..., 0]), m * dtau + dlam[..., 0], dG, dT)


@eqx.filter_jit
def forward_dynamics(model: Model, state: State, t=0.0, loads: Loads | None = None,
                     gimbal_tol: float = 1e-6) -> Dynamics:
    """Order-N forward dynamics: accelerations of the free coordinates and joint reactions
    (cut joints included: their multipliers by Eq. 29, see :mod:`flexmb._loops`).

    Differentiable in every input; without cut joints its derivatives come from the implicit
    function theorem (:func:`_tree_dynamics_jvp`), forward and reverse mode."""
    model.check_state(state)
    topo = model.topo
    coords = joint_coordinates(model, state, t)
    dtype = coords.q.dtype
    cut_f = cut_t = jnp.zeros((0, 3), dtype)
    if topo.n_cut_rows:
        from ._loops import cut_wrench

        tm = _terms(model, state, t, loads)
        W = block_inverse(topo, tm.Mt)
        qdd, lam, lam_c = _cut_solve(model, tm, W, tm.kin.coords.qdd_prescribed)
        cut_f, cut_t = cut_wrench(model, tm.kin.T, tm.kin.D, tm.kin.coords.q[:, NDOF:], lam_c)
        udot, G, T = _free_part(topo, qdd), tm.G, tm.kin.T
    else:
        udot, lam, G, T = _tree_dynamics(model, state, t, loads)
        qdd = _with_free(topo, coords.qdd_prescribed, udot)
    udot = _check_euler(model, coords.q, udot, gimbal_tol)
    f, tau = _reactions(model, T, G, lam)
    _, eff = _effort_slots(model, loads, dtype)
    sb = topo.slot_of_body
    return Dynamics(udot, qdd[sb], lam[sb], f, tau, eff, cut_f, cut_t)


def apply_J_T(topo, Rn, R, w):
    """``J^T w = R^T (U - R^n)^{-T} w``: leaf-to-root recursion ``z_j = w_j + sum_c R^n_c^T z_c``."""
    n = w.shape[-1]
    lv = lambda a: _levels(topo, a)  # noqa: E731

    def back(acc, x):
        z = x[1] + acc
        return mtv(x[0], z), z

    z = _sweeps.up(topo, back, (lv(Rn), lv(w)), jnp.zeros(n, w.dtype), unroll=level_unroll(topo))
    return mtv(R, z.reshape(topo.S, n))


def _inverse_tau(model: Model, state: State, udot, t, loads):
    """``tau = J^T (M^t J qddot + y - Q^t) - Q_q`` per slot coordinate ``[S, n]`` (Eq. 21 as
    products): on free coordinates the effort still to apply, on constrained ones the
    multiplier. Also returns the kinematics."""
    from ._kinematics import linear_sweep

    topo = model.topo
    tm = _terms(model, state, t, loads)
    qdd = _with_free(topo, tm.kin.coords.qdd_prescribed, udot)
    Jqdd = linear_sweep(topo, tm.kin.Rn, mv(tm.kin.R, qdd))
    eslots, _ = _effort_slots(model, loads, qdd.dtype)
    Qq = joint_generalized_forces(model, tm.kin.coords, eslots)
    ext = external_qt_forces(model, tm.kin, loads)
    return apply_J_T(topo, tm.kin.Rn, tm.kin.R, mv(tm.Mt, Jqdd) + tm.y - ext) - Qq, tm.kin


@eqx.filter_jit
def inverse_dynamics(model: Model, state: State, udot, t=0.0, loads: Loads | None = None) -> Dynamics:
    """Order-N inverse dynamics: joint efforts on the free coordinates for given accelerations,
    and the reactions. ``tau = J^T (M^t J qddot + y - Q^t) - Q_q`` per coordinate; on free
    coordinates it is the effort to apply, on constrained ones the multiplier."""
    model.check_state(state)
    topo = model.topo
    if topo.n_cut_rows:
        raise SceneError("inverse_dynamics: scenes with cut joints (closed loops) are not supported: "
                         "the efforts of an over-actuated loop are not unique")
    udot = jnp.asarray(udot, state.u.dtype)
    if udot.shape != (topo.nv,):
        raise SceneError(f"inverse_dynamics: 'udot' must have shape ({topo.nv},), got {udot.shape}")
    tau, kin = _inverse_tau(model, state, udot, t, loads)
    qdd = _with_free(topo, kin.coords.qdd_prescribed, udot)
    _, eff_in = _effort_slots(model, loads, qdd.dtype)
    m = jnp.asarray(topo.constrained, tau.dtype)
    lam = m * tau
    effort = _free_part(topo, tau) + eff_in
    f, torque = _reactions(model, kin.T, kin.G, lam)
    sb = topo.slot_of_body
    return Dynamics(udot, qdd[sb], lam[sb], f, torque, effort)


class Energy(eqx.Module):
    kinetic: jax.Array
    potential: jax.Array

    @property
    def total(self):
        return self.kinetic + self.potential


@eqx.filter_jit
def energy(model: Model, state: State, t=0.0) -> Energy:
    """Kinetic and potential (gravity + joint springs) energy of the system."""
    model.check_state(state)
    topo = model.topo
    kin = kinematics(model, state, t)
    _, _, K, P = slot_energy_terms(model, kin.T, kin.D, kin.v, kin.a, kin.coords.q[:, NDOF:])
    mask = jnp.asarray(topo.mask)
    return Energy(jnp.sum(jnp.where(mask, K, 0.0)),
                  jnp.sum(jnp.where(mask, P, 0.0)) + spring_energy(model, kin.coords))


@eqx.filter_jit
def points(model: Model, state: State, t=0.0):
    """Inertial positions and velocities of the named points, ``([P,3], [P,3])``."""
    model.check_state(state)
    return point_kinematics(model, kinematics(model, state, t))


@eqx.filter_jit
def mass_matrix_t(model: Model, state: State, t=0.0):
    """Per-body ``M^t_j`` (Eq. 16) in the local chart, scene body order ``[N, n, n]``."""
    model.check_state(state)
    tm = _terms(model, state, t, None)
    return tm.Mt[model.topo.slot_of_body]


@eqx.filter_jit
def transformation_matrix(model: Model, state: State, t=0.0):
    """``J = dq^t/dq = (U - R^n)^{-1} R`` assembled densely ``[nN, nN]`` (``n = topo.ndof``) (scene body order) from
    the per-body blocks, for inspection and tests — the dynamics never forms it."""
    model.check_state(state)
    topo = model.topo
    kin = kinematics(model, state, t)
    N = topo.n_bodies
    sb = topo.slot_of_body
    body_of = {int(s): i for i, s in enumerate(sb)}
    n = topo.ndof
    U_minus_Rn = jnp.eye(n * N, dtype=kin.T.dtype)
    Rbig = jnp.zeros((n * N, n * N), kin.T.dtype)
    for i, s in enumerate(sb):
        Rbig = Rbig.at[n * i:n * i + n, n * i:n * i + n].set(kin.R[s])
        p = int(topo.parent[s])
        if p < topo.S:
            k = body_of[p]
            U_minus_Rn = U_minus_Rn.at[n * i:n * i + n, n * k:n * k + n].set(-kin.Rn[s])
    return jnp.linalg.solve(U_minus_Rn, Rbig)
