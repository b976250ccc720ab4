"""Dense reference: the O(N^3) route of the paper's introduction, as a first-class function.

The whole-system Lagrangian ``L(x, xdot) = sum_j K_j - P`` is written in the full joint
coordinates ``x`` (six per body) through the coordinate map ``x -> (D_j, T_j)`` alone — no
transformed coordinates, no ``J``, no charts of ``q^t``, no elimination. Autodiff gives

    M = d^2 L / dxdot^2,     F = (d^2 L / dxdot dx) xdot - dL/dx,

and the constrained system ``M xddot + F = Q + C Lambda``, ``C^T xddot = a_c`` is solved either
in the free coordinates by Cholesky (``method="cholesky"``) or as the full KKT system
(``method="kkt"``). This validates the order-N path and is the baseline it must beat.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from ._dynamics import Dynamics
from .core import (
    body_kinetic_energy, body_potential_energy, cut_wrench, effort_slots, joint_coordinates,
    loop_residual_from_poses, poses, row_gains, spring_potential,
)
from .core._rotation import vee
from ._checks import checked
from .model import NDOF, Loads, Model, State, check_state
from .scene import SceneError


def _system(model: Model, state: State, t, loads):
    topo = model.topo
    c = joint_coordinates(model, state, t)
    sb = topo.names.slot_of_body
    N = topo.names.n_bodies
    x0 = c.q[sb].reshape(-1)
    xd0 = c.qd[sb].reshape(-1)
    nd = topo.state.ndof
    sbj = jnp.asarray(sb)

    def pose_fn(x):
        T, D = poses(model, c.q.at[sb].set(x.reshape(N, nd)), c.quat)
        return T[sb], D[sb], x.reshape(N, nd)[:, NDOF:]

    def lagrangian(x, xd):
        (T, D, dl), (Td, Dd, dld) = jax.jvp(pose_fn, (x,), (xd,))
        K = jnp.sum(jax.vmap(lambda *a: body_kinetic_energy(model, *a))(sbj, D, T, dl, Dd, Td, dld))
        P = jnp.sum(jax.vmap(lambda *a: body_potential_energy(model, *a))(sbj, D, T, dl))
        Ps = jnp.sum(jax.vmap(lambda s, q, qu: spring_potential(model, s, q, qu))(
            sbj, x.reshape(N, nd)[:, :NDOF], c.quat[sb]))
        return K - P - Ps

    def twists(x, xd):
        """Body origin velocities and inertial angular velocities, stacked [N*6]."""
        (T, D, _), (Td, Dd, _) = jax.jvp(pose_fn, (x,), (xd,))
        omega = vee(Td @ jnp.swapaxes(T, -1, -2))
        return jnp.concatenate([Dd, omega], -1).reshape(-1), (T, D)

    def point_positions(x):
        T, D, dl = pose_fn(x)
        b = np.array([list(sb).index(s) for s in topo.names.point_slot], int)
        r = model.points
        if topo.flex.n_modes:
            r = r + jnp.einsum("pin,pn->pi", model.point_modes, dl[b])
        return D[b] + jnp.einsum("pij,pj->pi", T[b], r)

    dL_dxd = jax.grad(lagrangian, argnums=1)
    M = jax.jacfwd(dL_dxd, argnums=1)(x0, xd0)
    F = jax.jvp(lambda x: dL_dxd(x, xd0), (x0,), (xd0,))[1] - jax.grad(lagrangian)(x0, xd0)

    # generalized forces: dampers, efforts, external loads (by virtual power)
    free = topo.state.free[sb].reshape(-1)
    eslots, eff = effort_slots(model, loads, x0.dtype)
    damp = jnp.concatenate([model.damping[sb], jnp.zeros((N, nd - NDOF), x0.dtype)], -1).reshape(-1)
    Q = -damp * xd0
    if topo.flex.n_modes:  # Rayleigh dissipation
        xd_modes = xd0.reshape(N, nd)[:, NDOF:]
        Qm = -jnp.einsum("bij,bj->bi", model.modal_damping[sb], xd_modes)
        Q = Q + jnp.concatenate([jnp.zeros((N, NDOF), x0.dtype), Qm], -1).reshape(-1)
    Q = jnp.where(free, Q + eslots[sb].reshape(-1), 0.0)
    V = jax.jacfwd(lambda xd: twists(x0, xd)[0])(xd0)  # d(twists)/dxdot, [6N, nN]
    T, D, _ = pose_fn(x0)
    if loads is not None and loads.point_force is not None:
        f = jnp.asarray(loads.point_force, x0.dtype)
        Jp = jax.jacfwd(point_positions)(x0)  # [P, 3, nN]
        Q = Q + jnp.einsum("pik,pi->k", Jp, f)
    if loads is not None and loads.body_torque is not None:
        w = jnp.zeros((N, 6), x0.dtype).at[:, 3:].add(jnp.asarray(loads.body_torque, x0.dtype))
        Q = Q + V.T @ w.reshape(-1)
    cons = topo.state.constrained[sb].reshape(-1)
    a_c = c.qdd_prescribed[sb].reshape(-1)
    cut = None
    if topo.cuts.n_rows:  # loop constraints g(x) = 0 through the same coordinate map
        def g_of(x):
            return loop_residual_from_poses(model, *_slot_order(topo, *pose_fn(x)))

        g = g_of(x0)
        Gx = jax.jacfwd(g_of)(x0)
        first = lambda e: jax.jvp(g_of, (x0 + e * xd0,), (xd0,))[1]  # noqa: E731
        gdot, quad = jax.jvp(first, (jnp.zeros((), x0.dtype),), (jnp.ones((), x0.dtype),))
        # explicit time dependence of g through prescribed coordinates: x(t) moves along xd0,
        # whose prescribed entries are the prescribed rates, so quad already holds it
        cut = (g, gdot, Gx, quad)
    return M, F, Q, V, cons, a_c, eff, (T, D, x0.reshape(N, nd)[:, NDOF:]), cut


@checked
def dense_mass_matrix(model: Model, state: State, t=0.0):
    """``M`` (full joint coordinates, six per body, scene body order) from the dense Lagrangian."""
    return _system(model, state, t, None)[0]


@checked
def dense_bias(model: Model, state: State, t=0.0):
    """``F`` of ``M xddot + F = Q`` from the dense Lagrangian."""
    return _system(model, state, t, None)[1]


def _solve(M, F, Q, a_c, cons, Gx, gamma, method):
    """The constrained system with the tree selectors ``C`` (the constrained coordinates
    ``cons``) and ``r`` cut rows ``Gx`` (``r`` may be 0):

        M xdd - C lam - Gx^T lam_c = Q - F,     C^T xdd = a_c,     Gx xdd = gamma,

    in minimal coordinates (``"cholesky"``: Cholesky of ``M_ff``, then the Schur complement of
    the cut rows) or as the full KKT system (``"kkt"``). Returns ``xdd``, ``lam`` (on the
    constrained coordinates) and ``lam_c``."""
    n, r = M.shape[0], Gx.shape[0]
    ci, fi = np.nonzero(cons)[0], np.nonzero(~cons)[0]
    if method == "cholesky":
        xdd_c = jnp.zeros(n, M.dtype).at[ci].set(a_c[ci])
        chol = jsl.cho_factor(M[np.ix_(fi, fi)])
        x_f = jsl.cho_solve(chol, (Q - F - M @ xdd_c)[fi])
        lam_c = jnp.zeros(0, M.dtype)
        if r:
            Gf = Gx[:, fi]
            XG = jsl.cho_solve(chol, Gf.T)
            lam_c = jnp.linalg.solve(Gf @ XG, gamma - Gx @ xdd_c - Gf @ x_f)
            x_f = x_f + XG @ lam_c
        xdd = xdd_c.at[fi].set(x_f)
    else:
        C = np.zeros((n, len(ci)))
        C[ci, np.arange(len(ci))] = 1.0
        Bc = jnp.concatenate([jnp.asarray(C, M.dtype), Gx.T], 1)
        K = jnp.block([[M, -Bc], [Bc.T, jnp.zeros((len(ci) + r, len(ci) + r), M.dtype)]])
        sol = jnp.linalg.solve(K, jnp.concatenate([Q - F, a_c[ci], gamma]))
        xdd, lam_c = sol[:n], sol[n + len(ci):]
    lam = jnp.zeros(n, M.dtype).at[ci].set((M @ xdd + F - Q - Gx.T @ lam_c)[ci])
    return xdd, lam, lam_c


@checked
def dense_forward_dynamics(model: Model, state: State, t=0.0, loads: Loads | None = None,
                           method: str = "cholesky") -> Dynamics:
    """Reference forward dynamics by assembling ``M`` and ``F`` and solving densely."""
    check_state(model, state)
    topo = model.topo
    M, F, Q, V, cons, a_c, eff, poses_b, cut = _system(model, state, t, loads)
    if method not in ("cholesky", "kkt"):
        raise SceneError(f"dense_forward_dynamics: unknown method '{method}' (cholesky or kkt)")
    cut_f = cut_t = jnp.zeros((0, 3), M.dtype)
    if cut is None:
        Gx, gamma = jnp.zeros((0, M.shape[0]), M.dtype), jnp.zeros(0, M.dtype)
    else:  # cut rows: Gx xdd = -quad - 2 alpha gdot - beta^2 g
        g, gdot, Gx, quad = cut
        gains = row_gains(model)
        gamma = -quad - 2.0 * gains[:, 0] * gdot - gains[:, 1] ** 2 * g
    xdd, lam, lam_c = _solve(M, F, Q, a_c, cons, Gx, gamma, method)
    if cut is not None:
        cut_f, cut_t = cut_wrench(model, *_slot_order(topo, *poses_b), lam_c)
    N = topo.names.n_bodies
    # wrench on each body from its joint: Lambda_j = V_jj^T w_j (virtual power, parent held)
    nd = topo.state.ndof
    Vjj = jnp.stack([V[6 * j:6 * j + 6, nd * j:nd * j + 6] for j in range(N)])
    lam_b = lam.reshape(N, nd)
    # Lambda_j = V_jj^T w_j (virtual power with the parent held): the constraint wrench
    w = jnp.linalg.solve(jnp.swapaxes(Vjj, -1, -2), lam_b[:, :NDOF, None])[..., 0]
    src = topo.state.v_source
    sb_index = {int(s): i for i, s in enumerate(topo.names.slot_of_body)}
    rows = np.array([sb_index[int(s)] * nd + int(k) for s, k in src], int)
    udot = xdd[rows] if topo.state.nv else jnp.zeros(0, M.dtype)
    return Dynamics(udot, xdd.reshape(N, nd), lam_b, w[:, :3], w[:, 3:], eff, cut_f, cut_t)


def _slot_order(topo, T, D, modes):
    """Scene-order poses and modal coordinates ``[N, ...]`` scattered into slots ``[S, ...]``."""
    sb = topo.names.slot_of_body
    put = lambda a: jnp.zeros((topo.tree.S,) + a.shape[1:], a.dtype).at[sb].set(a)  # noqa: E731
    return put(T), put(D), put(modes)
