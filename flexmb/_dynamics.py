"""Order-N forward and inverse dynamics (FORMULATION §4-5; Eqs. 21-22, 24-28).

Equations of motion in the full joint coordinates (six per body, and the modal ones):

    M qddot + F = Q_q + C Lambda,     C^T qddot = a_c,
    M = J^T M^t J,   F = J^T y,   y = Mdot^t qtdot + M^t (J-dot qdot) - d(K - P)/dq^t,

where ``C`` selects the locked and prescribed coordinates, ``a_c`` their accelerations (zero,
or the prescribed ones) and ``Lambda`` are the joint reactions (and actuator efforts of
prescribed coordinates). In q^t space, with ``G_j = R_j^{-1}``, ``H_j = -R_j^{-1} R^n_j``
(Eq. 22: ``(J^{-T} w)_j = G_j^T w_j + sum_children H_c^T w_c``, one scatter), they read

    M^t qtddot = z + J^{-T} C Lambda,     z = J^{-T} Q_q + Q^t - y,
    qtddot_j = R_j qddot_j + R^n_j qtddot_p.

Elimination by level, leaf to root (Eqs. 26-28 organised by level, FORMULATION §5). Write
``qddot_j = E_j u_j + a_j``: ``E_j`` selects body ``j``'s ``f_j`` free coordinates (joint and
modal), ``a_j`` the constrained ones' accelerations. Once a body's descendants are eliminated,
its row is ``Mhat_j qtddot_j - bhat_j = G_j^T C_j Lambda_j`` with

    Mhat_j = M^t_j + sum_c R^n_c^T P_c R^n_c,      bhat_j = z_j + sum_c R^n_c^T (f_c - P_c R_c a_c),
    U_j = Mhat_j R_j E_j,   D_j = E_j^T R_j^T U_j  (f_j x f_j),   P_j = Mhat_j - U_j D_j^{-1} U_j^T,
    f_j = bhat_j - U_j D_j^{-1} E_j^T R_j^T bhat_j,

because the free rows of ``R_j^T (Mhat_j qtddot_j - bhat_j)`` carry no multiplier. ``P_j`` is
the Schur complement of the body's free coordinates, folded into its parent (a sibling group's
block is never formed: no fill, O(N) work in O(depth) sequential steps). In a flexible
scene the steps whose bodies are all rigid work on their 6-wide blocks (:mod:`flexmb._runs`:
the padded modal coordinates decouple exactly). Root to leaf, with
``v_j = R_j a_j + R^n_j qtddot_p``,

    u_j = D_j^{-1} (E_j^T R_j^T bhat_j - U_j^T v_j),    qtddot_j = R_j E_j u_j + v_j,
    C_j Lambda_j = R_j^T (Mhat_j qtddot_j - bhat_j)   (one product per body, no further sweep).

This is the paper's elimination of the multipliers taken on the complementary subspace: the
per-body system is the ``f_j x f_j`` block of the free coordinates (one for a hinge) instead of
``M^t_j`` and the locked-coordinate block ``Dhat_j = C^T G (M^t + K)^{-1} G^T C``, which an
earlier version inverted (both 6x6 for a hinge; on the 32-link chain the elimination took
224 us single and 158 us per state batched with it, 106 and 24 with this form:
``experiments/profile.py``). The factors
(``Mhat``, ``U``, ``D^{-1}``, ``P``) do not depend on the right-hand sides, so they are computed
once (:func:`_factor`) and reused by every solve (:func:`_sweep`).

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

from . import _runs, _sweeps
from ._batching import chunk_size, chunked
from ._energy import joint_generalized_forces, slot_energy_terms, spring_energy
from ._linalg import mm, mtv, mv, put, spd_inverse, transpose
from ._kinematics import Kinematics, joint_coordinates, kinematics, point_kinematics
from ._model import NDOF, Model, SceneError, State
from ._xla import single_kernel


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


def _column_of_free(topo) -> np.ndarray:
    """``[S, n]``: for each column of a slot's coordinates, its index among that slot's free
    coordinates (``topo.free_columns``), or the number of those columns (a zero row) if it is
    not free; the inverse of ``free_columns``, so that scattering back is a gather."""
    idx, valid = topo.free_columns
    out = np.full((topo.S, topo.ndof), idx.shape[1], int)
    s, k = np.nonzero(valid)
    out[s, idx[s, k]] = k
    return out


def apply_J_inv_T(topo, G, Rn, w):
    """``(J^{-T} w)_j = G_j^T w_j + sum_children H_c^T w_c`` with ``H_c = -G_c R^n_c``, i.e.
    ``H_c^T w_c = -R^n_c^T (G_c^T w_c)``: two matrix-vector products per body, ``H`` never formed."""
    own = _runs.mtv(topo, G, w)
    up = -_runs.mtv(topo, Rn, own)
    return own + _sweeps.sum_children(up, topo.parent, topo.S)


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
        fb = mtv(kin.T[s], f)  # body-frame force
        if topo.n_modes:  # on the deformed point; modal force Phi^T f_body
            r = model.points + mv(model.point_modes, kin.coords.q[s, NDOF:])
            parts = [f, jnp.cross(r, fb), mtv(model.point_modes, fb)]
        else:
            parts = [f, jnp.cross(model.points, fb)]
        Qt = Qt + _sweeps.sum_children(jnp.concatenate(parts, -1), s, topo.S)
    if loads.body_torque is not None:
        tau = jnp.asarray(loads.body_torque, dtype)
        if tau.shape != (topo.n_bodies, 3):
            raise SceneError(f"loads: field 'body_torque' must have shape ({topo.n_bodies}, 3), got {tau.shape}")
        s = topo.slot_of_body
        tb = mtv(kin.T[s], tau)
        Qt = Qt + put(jnp.zeros_like(Qt), (s[:, None], np.arange(3, 6)), tb)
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
        e = put(e, (src[:, 0], src[:, 1]), eff)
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
    z: jax.Array  # J^{-T} Q_q + Q^t - y


def _terms(model: Model, state: State, t, loads) -> _Terms:
    topo = model.topo
    kin = kinematics(model, state, t)
    dtype = kin.T.dtype
    Mt, y, _, _ = slot_energy_terms(model, kin.T, kin.D, kin.v, kin.a, kin.coords.q[:, NDOF:])
    G = kin.G
    eslots, _ = _effort_slots(model, loads, dtype)
    Qq = joint_generalized_forces(model, kin.coords, eslots)
    z = apply_J_inv_T(topo, G, kin.Rn, Qq) + external_qt_forces(model, kin, loads) - y
    return _Terms(kin, Mt, y, G, z)


def free_basis(topo, R):
    """``R_j E_j`` per run ``[S_r, w, f]``: the columns of ``R_j`` of body ``j``'s free
    coordinates (``E_j`` selects them; ``f`` the most any body of the run has, zero columns pad
    the rest)."""
    idx, valid = topo.free_columns
    out = []
    for r, Rr in zip(topo.runs, R):
        sl = _runs.run_slots(topo, r)
        i, v = idx[sl, :r.f], valid[sl, :r.f]
        out.append(jnp.take_along_axis(Rr, jnp.asarray(i)[:, None, :], -1) * jnp.asarray(v, Rr.dtype)[:, None, :])
    return tuple(out)


class _Factors(eqx.Module):
    """Per-step factors of the elimination ``[l1 - l0, W, ...]`` for one run of steps (they
    depend on ``M^t``, ``R``, ``R^n`` and the free coordinates only, not on the right-hand
    sides): the articulated ``Mhat`` (w, w), ``D^{-1}`` (f, f), ``U D^{-1}`` (w, f) with
    ``U = Mhat R E``, and ``P = Mhat - U D^{-1} U^T`` (w, w)."""

    Mhat: jax.Array
    Dinv: jax.Array
    UD: jax.Array
    P: jax.Array


def _articulate(Mt_l, RE_l, used, Kc):
    """One step's ``Mhat = M^t + K``, ``D^{-1}``, ``U D^{-1}`` and ``P`` (module
    docstring); ``D = E^T R^T Mhat R E``, identity on the padded free columns (``used`` [W, f]:
    the real ones)."""
    f = RE_l.shape[-1]
    Mhat = Mt_l + Kc
    U = mm(Mhat, RE_l)
    D = mm(transpose(RE_l), U) + (1.0 - used)[:, :, None] * jnp.eye(f, dtype=Mt_l.dtype)
    Dinv = spd_inverse(D) * (used[:, :, None] * used[:, None, :])
    UD = mm(U, Dinv)
    return Mhat, Dinv, UD, Mhat - mm(UD, transpose(U))


def _back_step(RE_l, UD_l, P_l, Rn_l, Z_l, Ra_l, sc):
    """One step of the leaf-to-root sweep of the right-hand sides: ``bhat``, its free part
    ``w = E^T R^T bhat`` and the contribution ``R^n^T (f - P R a)`` to the parents'."""
    bhat = Z_l + sc
    w = mm(transpose(RE_l), bhat)
    f = bhat - mm(UD_l, w)
    return (bhat, w), mm(transpose(Rn_l), f if Ra_l is None else f - mm(P_l, Ra_l))


def _factor(topo, Mt, RE, Rn, Z=None, Ra=None):
    """Leaf-to-root factorisation (module docstring): ``Mhat_j``, ``D_j^{-1}``, ``P_j`` step by
    step, each body's ``R^n^T P R^n`` folded into its parent's ``K``; every run of steps works
    on its own block width (:mod:`flexmb._runs`: 6 for steps of rigid bodies). Given
    right-hand sides ``Z``, ``Ra`` [S,n,k] (:func:`_sweep`) the same sweep also accumulates
    their ``bhat`` and ``w``: returns per-run ``(factors, (bhat, w))``, else per-run factors."""
    rhs = Z is not None

    def step(acc, x):
        Kc, sc = acc
        Mt_l, RE_l, used_l, Rn_l, Z_l, Ra_l = x
        Mhat, Dinv, UD, P = _articulate(Mt_l, RE_l, used_l, Kc)
        fac = _Factors(Mhat, Dinv, UD, P)
        Kup = mm(transpose(Rn_l), mm(P, Rn_l))
        if not rhs:
            return (Kup, sc), fac
        bw, up = _back_step(RE_l, UD, P, Rn_l, Z_l, Ra_l, sc)
        return (Kup, up), (fac, bw)

    lv = lambda a: _runs.levels(topo, a)  # noqa: E731
    dtype = Mt[0].dtype
    used = _runs.split(topo, jnp.asarray(topo.free_columns[1], dtype), "f")
    k = Z.shape[-1] if rhs else 0
    zeros = tuple((jnp.zeros((r.w, r.w), dtype), jnp.zeros((r.w, k), dtype)) for r in topo.runs)
    rhs_runs = lambda X: _runs.split_levels(topo, X, "w", None)  # noqa: E731
    xs = tuple(zip(lv(Mt), lv(RE), lv(used), lv(Rn), rhs_runs(Z), rhs_runs(Ra)))
    return _sweeps.up_runs(topo, step, xs, zeros)


def _sweep(topo, facs, RE, Rn, Z, Ra, bw=None):
    """The two sweeps of the elimination for right-hand sides ``Z`` (q^t-space forces) and
    ``Ra = R a`` (the constrained coordinates' accelerations in q^t space; ``None``: zero),
    both [S,n,k]: ``bhat`` and ``w = E^T R^T bhat`` leaf to root (unless given as ``bw``, per
    run: :func:`_factor` with the right-hand sides), then ``u`` and ``q^t``-ddot root to leaf.
    Linear in ``(Z, Ra)``. Returns per run ``u`` [S_r,f,k], ``q^t``-ddot and ``bhat`` [S_r,w,k]."""
    k = Z.shape[-1]
    dtype = Z.dtype
    lv = lambda a: _runs.levels(topo, a)  # noqa: E731
    Zs, Ras = _runs.split_levels(topo, Z, "w", None), _runs.split_levels(topo, Ra, "w", None)

    def back(sc, x):
        bw, up = _back_step(*x, sc)
        return up, bw

    if bw is None:
        xs = tuple((RE_r, f.UD, f.P, Rn_r, Z_r, Ra_r)
                   for RE_r, f, Rn_r, Z_r, Ra_r in zip(lv(RE), facs, lv(Rn), Zs, Ras))
        bw = _sweeps.up_runs(topo, back, xs, tuple(jnp.zeros((r.w, k), dtype) for r in topo.runs))

    def fwd(ap, x):
        RE_l, UD_l, Dinv_l, Rn_l, Ra_l, w_l = x
        v = mm(Rn_l, ap) if Ra_l is None else Ra_l + mm(Rn_l, ap)
        u = mm(Dinv_l, w_l) - mm(transpose(UD_l), v)  # D^{-1} U^T = (U D^{-1})^T
        a = mm(RE_l, u) + v
        return a, (u, a)

    xs = tuple((RE_r, f.UD, f.Dinv, Rn_r, Ra_r, b[1])
               for RE_r, f, Rn_r, Ra_r, b in zip(lv(RE), facs, lv(Rn), Ras, bw))
    ua = _sweeps.down_runs(topo, fwd, xs, tuple(jnp.zeros((r.wp, k), dtype) for r in topo.runs))
    return (_runs.flat(u for u, _ in ua), _runs.flat(a for _, a in ua), _runs.flat(b[0] for b in bw))


def _reactions(model, T, G, lam):
    """Constraint wrench on each body from its joint: ``G_j^T C_j Lambda_j`` in q^t space."""
    w = _runs.mtv(model.topo, G, lam)
    s = model.topo.slot_of_body
    return w[s, :3], mv(T[s], w[s, 3:6])


def _tree_solve(topo, tm, Z, a_c, fac=None):
    """Tree forward dynamics for ``k`` right-hand sides at once: q^t-space forces ``Z``
    [S,n,k] and constrained-coordinate accelerations ``a_c`` [S,n,k] (zero off the constrained
    coordinates, ``None`` for zero; ``fac``: the elimination's per-run factors, computed here
    if not given). Returns ``qddot``, ``J qddot`` and the tree multipliers ``Lambda = C^T R^T
    (Mhat qtddot - bhat)``, each [S,n,k], and the factors (for further solves)."""
    R, Rn = tm.kin.R, tm.kin.Rn
    n = Z.shape[1]
    RE = free_basis(topo, R)
    m = jnp.asarray(topo.constrained, Z.dtype)[..., None]
    if a_c is not None:
        a_c = m * a_c
    Ra = None if a_c is None else _runs.mv(topo, R, a_c)
    bw = None
    if fac is None:  # factorise and sweep the right-hand sides up in one pass
        fac, bw = zip(*_factor(topo, tm.Mt, RE, Rn, Z, Ra))
    u, qtdd, bhat = _sweep(topo, fac, RE, Rn, Z, Ra, bw)
    res = tuple(mm(transpose(Rr), mm(f.Mhat.reshape(a.shape[:1] + f.Mhat.shape[2:]), a) - b)
                for Rr, f, a, b in zip(R, fac, qtdd, bhat))
    idx, valid = topo.free_columns
    u = _runs.join(topo, u, idx.shape[1], None)
    qdd = jnp.take_along_axis(jnp.concatenate([u, jnp.zeros_like(u[:, :1])], 1),
                              jnp.asarray(_column_of_free(topo))[..., None], 1)
    if a_c is not None:
        qdd = qdd + a_c
    return qdd, _runs.join(topo, qtdd, n, None), m * _runs.join(topo, res, n, None), fac


def _cut_solve(model, tm, qdd_p):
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
    qdd, Jqdd, lam, _ = _tree_solve(topo, tm, Z, a_c)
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


def _tree_from_terms(topo, tm: _Terms):
    """Tree forward dynamics (no cut joints) from the terms: ``udot``, ``Lambda`` [S,n], the
    body blocks ``G`` and attitudes ``T`` (for the reactions), and the factors."""
    a_c = tm.kin.coords.qdd_prescribed[..., None] if topo.prescribed else None
    qdd, _, lam, fac = _tree_solve(topo, tm, tm.z[..., None], a_c)
    return (_free_part(topo, qdd[..., 0]), lam[..., 0], tm.G, tm.kin.T), fac


def _tau_from_terms(topo, tm: _Terms, udot):
    """The inverse-dynamics residual ``tau = J^T (M^t J qddot - z)`` per slot coordinate
    (``= J^T (M^t J qddot + y - Q^t) - Q_q``, since ``z = J^{-T} Q_q + Q^t - y``)."""
    from ._kinematics import linear_sweep

    qdd = _with_free(topo, tm.kin.coords.qdd_prescribed, udot)
    Jqdd = linear_sweep(topo, tm.kin.Rn, _runs.mv(topo, tm.kin.R, qdd))
    return apply_J_T(topo, tm.kin.Rn, tm.kin.R, _runs.mv(topo, tm.Mt, Jqdd) - tm.z)


def _free_part(topo, x):
    """The free coordinates' entries of a per-slot array ``[S, n]`` (``u``-shaped)."""
    src = topo.v_source
    return x[src[:, 0], src[:, 1]] if topo.nv else jnp.zeros(0, x.dtype)


def _with_free(topo, x, free):
    """``x`` [S, n] with the free coordinates' entries set to ``free`` (inverse of :func:`_free_part`)."""
    src = topo.v_source
    return put(x, (src[:, 0], src[:, 1]), free) if topo.nv else x


def _tree_primal(args):
    model, state, t, loads = args
    return _tree_from_terms(model.topo, _terms(model, state, t, loads))[0]


@eqx.filter_custom_jvp
def _tree_dynamics(model: Model, state: State, t, loads):
    """:func:`_tree_from_terms`'s outputs, differentiated implicitly (see
    :func:`_tree_dynamics_jvp`); a vmapped batch is evaluated in cache-sized chunks
    (:func:`flexmb._batching.chunked`)."""
    return chunked(_tree_primal, chunk_size(model.topo))((model, state, t, loads))


@_tree_dynamics.def_jvp
def _tree_dynamics_jvp(primals, tangents):
    """Derivatives of the forward dynamics by the implicit function theorem instead of through
    the solve. ``udot`` is the root of the inverse-dynamics residual ``tau_f(udot; theta) = 0``
    (``tau = M qddot + F - Q``, Eq. 21, on the free coordinates; ``theta`` = model, state, time
    and loads) and the multipliers are ``Lambda = tau_c``. With ``dtau = (d tau/d theta) dtheta``
    at fixed ``udot`` and ``M_ff = d tau_f/d udot``:

        d udot = -M_ff^{-1} dtau_f,        d Lambda = dtau_c + M_cf d udot,

    and ``M_ff^{-1}`` applied with the primal's own factors: the tree solve with force
    ``-dtau_f`` on the free coordinates and ``a_c = 0`` returns ``d udot`` and ``M_cf d udot``
    as its multipliers. ``dtau`` is one jvp of the terms (kinematics, energies, forces: their
    primal values are the ones the solve uses, evaluated once) followed by the jvp of
    ``tau = J^T (M^t J qddot - z)`` from them (:func:`_tau_from_terms`: two linear sweeps).
    Reverse mode transposes this linear map (a solve with the same factors) and takes the VJP
    of the inverse dynamics, which has no inverses or elimination in it."""
    model, state, t, loads = primals
    topo = model.topo
    tm, dtm = eqx.filter_jvp(_terms, primals, tangents)
    out, fac = _tree_from_terms(topo, tm)
    udot = out[0]
    _, dtau = eqx.filter_jvp(lambda tm: _tau_from_terms(topo, tm, udot), (tm,), (dtm,))
    zeros = lambda x, dx: jnp.zeros_like(x) if dx is None else dx  # noqa: E731
    dtau = zeros(tm.z, dtau)
    dG = jax.tree_util.tree_map(jnp.zeros_like, tm.G) if dtm.G is None else dtm.G
    dT = zeros(tm.kin.T, dtm.kin.T)
    free = jnp.asarray(topo.free, tm.z.dtype)
    Z = apply_J_inv_T(topo, tm.G, tm.kin.Rn, -free * dtau)
    dqdd, _, dlam, _ = _tree_solve(topo, tm, Z[..., None], None, fac)
    m = jnp.asarray(topo.constrained, tm.z.dtype)
    return out, (_free_part(topo, dqdd[..., 0]), m * dtau + dlam[..., 0], dG, dT)


def forward_dynamics(model: Model, state: State, t=0.0, loads: Loads | None = None,
                     gimbal_tol: float = 1e-6) -> Dynamics:
    """Order-N forward dynamics: accelerations of the free coordinates and joint reactions
    (cut joints included: their multipliers by Eq. 29, see :mod:`flexmb._loops`).

    Differentiable in every input; without cut joints its derivatives come from the implicit
    function theorem (:func:`_tree_dynamics_jvp`), forward and reverse mode. On the CPU a call
    is one XLA kernel where the scene allows it (:func:`flexmb._xla.single_kernel`)."""
    model.check_state(state)
    if _traced(state, t, loads):  # inside the caller's trace: a model it closes over stays constant
        return _forward_dynamics(model, state, t, loads, gimbal_tol)
    return _forward_dynamics_jit(model, state, t, loads, gimbal_tol)


def _traced(*args) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(args))


def _one_kernel(model, *args) -> bool:
    """The model's choice (``compile_scene(one_kernel=...)``; by default rigid scenes only).
    ``experiments/onekernel.py`` (2-core CPU, warm single calls as they are -> one kernel, and
    the first call): 32-link chain 123 -> 65 us (1.2 -> 2.3 s); one clamped 2-mode beam
    174 -> 121 us (3.7 -> 4.8 s); a 16-link chain holding one 8-mode beam 378 -> 267 us
    (6.2 -> 15.9 s)."""
    return model.topo.one_kernel


@single_kernel(when=_one_kernel)
def _forward_dynamics(model: Model, state: State, t, loads, gimbal_tol) -> Dynamics:
    topo = model.topo
    coords = joint_coordinates(model, state, t)
    dtype = coords.q.dtype
    cut_f = cut_t = jnp.zeros((0, 3), dtype)
    if topo.n_cut_rows:
        from ._loops import cut_wrench

        tm = _terms(model, state, t, loads)
        qdd, lam, lam_c = _cut_solve(model, tm, tm.kin.coords.qdd_prescribed)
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


_forward_dynamics_jit = eqx.filter_jit(_forward_dynamics)


def apply_J_T(topo, Rn, R, w):
    """``J^T w = R^T (U - R^n)^{-T} w``: leaf-to-root recursion ``z_j = w_j + sum_c R^n_c^T z_c``
    (``Rn``, ``R`` per run, ``w`` [S, n])."""
    n = w.shape[-1]

    def back(acc, x):
        z = x[1] + acc
        return mtv(x[0], z), z

    xs = tuple(zip(_runs.levels(topo, Rn), _runs.split_levels(topo, w, "w")))
    z = _sweeps.up_runs(topo, back, xs, tuple(jnp.zeros(r.w, w.dtype) for r in topo.runs))
    return _runs.mtv(topo, R, _runs.join(topo, _runs.flat(z), n))


def _inverse_tau(model: Model, state: State, udot, t, loads):
    """``tau = J^T (M^t J qddot + y - Q^t) - Q_q`` per slot coordinate ``[S, n]`` (Eq. 21 as
    products, :func:`_tau_from_terms`): on free coordinates the effort still to apply, on
    constrained ones the multiplier. Also returns the kinematics."""
    tm = _terms(model, state, t, loads)
    return _tau_from_terms(model.topo, tm, udot), tm.kin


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
    n = model.topo.ndof
    return _runs.join(model.topo, tm.Mt, n, n, fill=1.0)[model.topo.slot_of_body]


@eqx.filter_jit
def transformation_matrix(model: Model, state: State, t=0.0):
    """``J = dq^t/dq = (U - R^n)^{-1} R`` assembled densely ``[nN, nN]`` (``n = topo.ndof``) (scene body order) from
    the per-body blocks, for inspection and tests — the dynamics never forms it."""
    model.check_state(state)
    topo = model.topo
    kin = kinematics(model, state, t)
    n = topo.ndof
    Rn_full, R_full = _runs.join(topo, kin.Rn, n, n), _runs.join(topo, kin.R, n, n, fill=1.0)
    N = topo.n_bodies
    sb = topo.slot_of_body
    body_of = {int(s): i for i, s in enumerate(sb)}
    U_minus_Rn = jnp.eye(n * N, dtype=kin.T.dtype)
    Rbig = jnp.zeros((n * N, n * N), kin.T.dtype)
    for i, s in enumerate(sb):
        Rbig = Rbig.at[n * i:n * i + n, n * i:n * i + n].set(R_full[s])
        p = int(topo.parent[s])
        if p < topo.S:
            k = body_of[p]
            U_minus_Rn = U_minus_Rn.at[n * i:n * i + n, n * k:n * k + n].set(-Rn_full[s])
    return jnp.linalg.solve(U_minus_Rn, Rbig)
