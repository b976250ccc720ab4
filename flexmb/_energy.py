"""Energies written explicitly per body (Eqs. 14-18) and the generalized forces.

Kinetic energy of a rigid body B_j with mass element at ``R_dm = D + T r`` (Eq. 16):

    K_j = 1/2 m |Ddot|^2 + Ddot . (Tdot m c) + 1/2 tr(Tdot J2 Tdot^T),
    J2  = integral r r^T dm = (tr(I_c)/2) U - I_c + m c c^T,

with ``c`` the centre of mass and ``I_c`` the inertia about it. Written in terms of ``(D, T,
Ddot, Tdot)`` it serves both the order-N path (through the local chart ``T = T0 expm2([psi])``)
and the dense Lagrangian (through the whole-system coordinate map) — two different routes to
the same energy.

Gravity: uniform ``P = -m g.D - g.T(m c)``; central (Eq. 17) ``P = -mu integral dm/|R_dm|``
to second order in the body's size (MacCullagh):
``P = -mu m/rho - mu/(2 rho^3) (tr I_c - 3 e.I_c e)``, ``rho = |D + T c - center|``,
``e`` the unit vector along it and ``I_c`` in inertial axes.

Joint springs act on joint coordinates: ``P = k (q - q_rest)^2 / 2``, and for quaternion joints
``P = 2 k |vec(q_rest^* q)|^2``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._model import Model
from ._rotation import expm2, quat_multiply


def second_moment(mass, com, inertia):
    """``J2 = integral r r^T dm`` about the body-frame origin from m, c and I_c."""
    eye = jnp.eye(3, dtype=inertia.dtype)
    return 0.5 * jnp.trace(inertia) * eye - inertia + mass * jnp.outer(com, com)


def kinetic_energy(mass, com, inertia, D, T, Ddot, Tdot):
    """Eq. 16 for one rigid body, from its pose and pose rates."""
    J2 = second_moment(mass, com, inertia)
    return (0.5 * mass * Ddot @ Ddot + Ddot @ (Tdot @ (mass * com))
            + 0.5 * jnp.trace(Tdot @ J2 @ Tdot.T))


def gravity_potential(gravity, mass, com, inertia, D, T):
    """Gravitational potential of one body (uniform or central field)."""
    if gravity.kind == "uniform":
        return -mass * gravity.g @ (D + T @ com)
    if gravity.kind == "central":
        rho_v = D + T @ com - gravity.center
        rho = jnp.sqrt(rho_v @ rho_v)
        e = rho_v / rho
        Ic = T @ inertia @ T.T
        return -gravity.mu * mass / rho - gravity.mu / (2 * rho**3) * (jnp.trace(Ic) - 3 * e @ Ic @ e)
    return jnp.zeros((), D.dtype)


def spring_potential(model: Model, s, qj, quat):
    """Joint-spring energy of slot ``s`` as a function of its six joint coordinates."""
    k, rest = model.stiffness[s], model.rest[s]
    scalar = jnp.where(jnp.asarray(model.topo.is_quat)[s] & (jnp.arange(6) >= 3), 0.0, k)
    P = 0.5 * jnp.sum(scalar * (qj - rest) ** 2)
    if model.topo.rotation_kind == "seq":
        return P
    # quaternion joint: q(eta) = quat * (1, eta/2) (first order in eta is all the force needs)
    h = jnp.concatenate([jnp.ones(1, qj.dtype), 0.5 * qj[3:6]])
    qcur = quat_multiply(quat, h / jnp.linalg.norm(h))
    conj = model.rest_quat[s] * jnp.array([1.0, -1.0, -1.0, -1.0], qj.dtype)
    rel = quat_multiply(conj, qcur)
    kq = jnp.where(jnp.asarray(model.topo.is_quat)[s], k[3], 0.0)
    return P + 2.0 * kq * jnp.sum(rel[1:] ** 2)


def body_energy_terms(model: Model, s, T0, D0, qtd, a):
    """Per-body order-N terms in the local chart ``q^t = (D, psi)`` at ``(D0, 0)``:

    ``M^t_j = d^2 K_j / dqtdot^2`` and ``y_j = Mdot^t qtdot + M^t a - d(K - P)/dq^t`` (§4).
    Also returns ``K_j`` and ``P_j`` (gravity).
    """
    m, c, I = model.mass[s], model.com[s], model.inertia[s]

    def pose(qt):
        return qt[:3], T0 @ expm2(qt[3:6])

    def K(qt, qtd):
        (D, T), (Dd, Td) = jax.jvp(pose, (qt,), (qtd,))
        return kinetic_energy(m, c, I, D, T, Dd, Td)

    def P(qt):
        D, T = pose(qt)
        return gravity_potential(model.gravity, m, c, I, D, T)

    qt0 = jnp.concatenate([D0, jnp.zeros(3, D0.dtype)])
    dK_dqtd = jax.grad(K, argnums=1)
    Mt = jax.jacfwd(dK_dqtd, argnums=1)(qt0, qtd)
    Mdot_qtd = jax.jvp(lambda qt: dK_dqtd(qt, qtd), (qt0,), (qtd,))[1]
    dL = jax.grad(lambda qt: K(qt, qtd) - P(qt))(qt0)
    y = Mdot_qtd + Mt @ a - dL
    return Mt, y, K(qt0, qtd), P(qt0)


def joint_generalized_forces(model: Model, coords, effort_slots):
    """``Q_q`` on the joint coordinates, per slot ``[S, 6]``: springs, dampers and efforts."""
    from ._model import NDOF

    topo = model.topo
    idx = jnp.arange(topo.S)
    dP = jax.vmap(jax.grad(lambda s, q, qu: spring_potential(model, s, q, qu), argnums=1))(
        idx, coords.q, coords.quat)
    Q = -dP - model.damping * coords.qd + effort_slots
    return jnp.where(jnp.asarray(topo.free), Q, 0.0).reshape(topo.S, NDOF)


def spring_energy(model: Model, coords):
    topo = model.topo
    e = jax.vmap(lambda s, q, qu: spring_potential(model, s, q, qu))(
        jnp.arange(topo.S), coords.q, coords.quat)
    return jnp.sum(jnp.where(jnp.asarray(topo.mask), e, 0.0))
