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

from ..model import NDOF, Model
from . import _tree
from ._linalg import contract, embed_block, interleave, mm, mtv, mv
from ._rotation import expm2, quat_multiply, skew


def second_moment(mass, com, inertia):
    """``J2 = integral r r^T dm`` about the body-frame origin from m, c and I_c."""
    eye = jnp.eye(3, dtype=inertia.dtype)
    return 0.5 * jnp.trace(inertia) * eye - inertia + mass * jnp.outer(com, com)


def kinetic_energy(mass, com, inertia, D, T, Ddot, Tdot):
    """Eq. 16 for one rigid body, from its pose and pose rates."""
    J2 = second_moment(mass, com, inertia)
    return (0.5 * mass * jnp.sum(Ddot * Ddot) + jnp.sum(Ddot * mv(Tdot, mass * com))
            + 0.5 * jnp.sum(mm(Tdot, J2) * Tdot))


def flexible_kinetic_energy(mass, com, inertia, S1, A, B, pad, D, T, delta, Ddot, Tdot, deltadot):
    """Eq. 16 for a flexible body from the inertia invariants (docs/formulation.md §3). With
    ``rho = r + Phi delta`` the position of a mass element in the body frame,

        K = 1/2 m |Ddot|^2 + Ddot . (Tdot s + T S1 deltadot) + 1/2 tr(Tdot J Tdot^T)
            + tr(Tdot X T^T) + 1/2 deltadot^T M_dd deltadot,
        s = m c + S1 delta,   J = J0 + sum_k delta_k (A_k + A_k^T) + sum_kl delta_k delta_l B_kl,
        X = sum_l deltadot_l (A_l + sum_k delta_k B_kl),   (M_dd)_kl = tr B_kl.

    ``pad`` marks padded modal coordinates (given unit mass, and no coupling, so the padded
    coordinates are inert).
    """
    s, J = deformed_moments(mass, com, inertia, S1, A, B, delta)
    X = contract("ijl,l->ij", A, deltadot) + contract("klij,k,l->ij", B, delta, deltadot)
    Mdd = jnp.trace(B, axis1=-2, axis2=-1)
    return (0.5 * mass * jnp.sum(Ddot * Ddot) + jnp.sum(Ddot * (mv(Tdot, s) + mv(T, mv(S1, deltadot))))
            + 0.5 * jnp.sum(mm(Tdot, J) * Tdot) + jnp.sum(mm(Tdot, X) * T)
            + 0.5 * jnp.sum(deltadot * mv(Mdd, deltadot)) + 0.5 * jnp.sum(pad * deltadot ** 2))


def deformed_moments(mass, com, inertia, S1, A, B, delta):
    """First and second moments of the deformed body about its frame origin, from the
    invariants: ``s = m c + S1 delta`` and ``J = J0 + sum_k delta_k (A_k + A_k^T) +
    sum_kl delta_k delta_l B_kl``."""
    J = (second_moment(mass, com, inertia) + contract("ijk,k->ij", A + jnp.swapaxes(A, 0, 1), delta)
         + contract("klij,k,l->ij", B, delta, delta))
    return mass * com + mv(S1, delta), J


def deformed_mass_properties(mass, com, inertia, S1, A, B, delta):
    """Centre of mass and inertia about it of the deformed body, from the invariants."""
    s, J = deformed_moments(mass, com, inertia, S1, A, B, delta)
    c = s / mass
    eye = jnp.eye(3, dtype=J.dtype)
    I_origin = jnp.trace(J) * eye - J
    return c, I_origin - mass * (jnp.sum(c * c) * eye - c[:, None] * c[None, :])


def nonlinear_strain_energy(weight, linear, slope, quad, delta):
    """The part of the strain energy beyond ``1/2 delta^T K delta`` (docs/formulation.md §3).

With strain components ``eps = E delta + N/2``, ``N_c = g^T P_c g``, ``g = G delta`` the
    slopes, and ``U = 1/2 integral eps^T D eps``, the quadratic part ``E^T D E`` is in ``K`` and

        U_nl = sum_q [ 1/2 (E delta)^T (w D) N + 1/8 N^T (w D) N ]_q.

    Beams: ``eps = u' + (v'^2 + w'^2)/2`` and ``D = EA``. Plates (von Karman):
    ``eps = (u_x + w_x^2/2, v_y + w_y^2/2, u_y + v_x + w_x w_y)`` and ``D`` the membrane
    stiffness ``E h / (1 - nu^2) [[1, nu, 0], [nu, 1, 0], [0, 0, (1 - nu)/2]]``. Written as
    multiply-reduce products (:func:`contract`, no ``dot``).
    """
    e = contract("qcn,n->qc", linear, delta)
    g = contract("qin,n->qi", slope, delta)
    N = contract("cij,qi,qj->qc", quad, g, g)
    DN = contract("qcd,qd->qc", weight, N)
    return jnp.sum(0.5 * e * DN + 0.125 * N * DN)


def strain_energy(model: Model, s, delta):
    """Strain energy of Eq. 18 for slot ``s`` (docs/formulation.md §3): ``1/2 delta^T K delta`` plus the
    nonlinear-strain part (:func:`nonlinear_strain_energy`: for beams
    ``integral EA (u' s/2 + s^2/8) dx``, ``s = v'^2 + w'^2``; for plates the von Karman terms)."""
    U = 0.5 * jnp.sum(delta * mv(model.modal_stiffness[s], delta))
    if model.strain_weight.shape[1] == 0:
        return U
    U_nl = nonlinear_strain_energy(model.strain_weight[s], model.strain_axial[s], model.strain_slope[s],
                                   model.strain_quad[s], delta)
    return U + model.strain_nonlinear[s] * U_nl


def gravity_potential(gravity, mass, com, inertia, D, T):
    """Gravitational potential of one body (uniform or central field)."""
    if gravity.kind == "uniform":
        return -mass * jnp.sum(gravity.g * (D + mv(T, com)))
    if gravity.kind == "central":
        rho_v = D + mv(T, com) - gravity.center
        rho = jnp.sqrt(jnp.sum(rho_v * rho_v))
        e = rho_v / rho
        Ic = mm(mm(T, inertia), T.T)
        return -gravity.mu * mass / rho - gravity.mu / (2 * rho**3) * (jnp.trace(Ic) - 3 * jnp.sum(e * mv(Ic, e)))
    return jnp.zeros((), D.dtype)


def spring_potential(model: Model, s, qj, quat):
    """Joint-spring energy of slot ``s`` as a function of its six joint coordinates."""
    k, rest = model.stiffness[s], model.rest[s]
    scalar = jnp.where(jnp.asarray(model.topo.state.is_quat)[s] & (jnp.arange(6) >= 3), 0.0, k)
    P = 0.5 * jnp.sum(scalar * (qj - rest) ** 2)
    if model.topo.state.rotation_kind == "seq":
        return P
    # quaternion joint: q(eta) = quat * (1, eta/2) (first order in eta is all the force needs)
    h = jnp.concatenate([jnp.ones(1, qj.dtype), 0.5 * qj[3:6]])
    qcur = quat_multiply(quat, h / jnp.linalg.norm(h))
    conj = model.rest_quat[s] * jnp.array([1.0, -1.0, -1.0, -1.0], qj.dtype)
    rel = quat_multiply(conj, qcur)
    kq = jnp.where(jnp.asarray(model.topo.state.is_quat)[s], k[3], 0.0)
    return P + 2.0 * kq * jnp.sum(rel[1:] ** 2)


def body_kinetic_energy(model: Model, s, D, T, delta, Ddot, Tdot, deltadot):
    """Kinetic energy of the body in slot ``s`` (rigid, or flexible through the invariants)."""
    m, c, I = model.mass[s], model.com[s], model.inertia[s]
    if not model.topo.flex.n_modes:
        return kinetic_energy(m, c, I, D, T, Ddot, Tdot)
    return flexible_kinetic_energy(m, c, I, model.modal_S1[s], model.modal_A[s], model.modal_B[s],
                                   jnp.asarray(model.topo.flex.modal_pad)[s], D, T, delta, Ddot, Tdot, deltadot)


def body_potential_energy(model: Model, s, D, T, delta):
    """Gravity on the (deformed) body plus its strain energy."""
    m, c, I = model.mass[s], model.com[s], model.inertia[s]
    if not model.topo.flex.n_modes:
        return gravity_potential(model.gravity, m, c, I, D, T)
    c, I = deformed_mass_properties(m, c, I, model.modal_S1[s], model.modal_A[s], model.modal_B[s], delta)
    return gravity_potential(model.gravity, m, c, I, D, T) + strain_energy(model, s, delta)


def body_energy_terms(model: Model, s, T0, D0, qtd, a, delta0=None):
    """Per-body order-N terms in the local chart ``q^t = (D, psi, delta)`` at ``(D0, 0, delta0)``:

    ``M^t_j = d^2 K_j / dqtdot^2`` and ``y_j = Mdot^t qtdot + M^t a - d(K - P)/dq^t`` (§4).
    Also returns ``K_j`` and ``P_j`` (gravity and strain).

    Rigid scenes take the closed form of :func:`rigid_energy_terms` unless compiled with
    ``rigid_terms="autodiff"``; flexible ones differentiate the energies of Eq. 16 and 18.
    """
    if not model.topo.flex.n_modes and model.topo.rigid_terms == "closed-form":
        return rigid_energy_terms(model, s, T0, D0, qtd, a)
    return autodiff_energy_terms(model, s, T0, D0, qtd, a, delta0)


def slot_energy_terms(model: Model, T, D, v, a, delta):
    """:func:`body_energy_terms` of every slot: ``M^t`` per run of steps of one block width
    (:class:`flexmb.core._tree.Blocks` ``[w, w]``), ``y`` ``[S, n]``, ``K``, ``P`` ``[S]``, from the
    poses ``T``, ``D``, rates ``v``, ``J-dot qdot`` ``a`` and modal coordinates ``delta``.

    In a flexible scene the rigid bodies take the closed form on their 6x6 block (their padded
    modal coordinates are inert: unit mass, no coupling, no force) and only the flexible bodies
    the autodiff route: bodies are gathered by kind (static slot lists), so rigid bodies carry
    no modal work."""
    topo = model.topo
    S = jnp.arange(topo.tree.S)
    terms = jax.vmap(lambda s, T, D, v, a, d: body_energy_terms(model, s, T, D, v, a, d))
    if not topo.flex.n_modes or topo.rigid_terms != "closed-form":
        Mt, y, K, P = terms(S, T, D, v, a, delta)
        return _tree.split(topo.tree, Mt, "w", "w"), y, K, P
    fs, rs = topo.flex.flexible_slots, topo.flex.rigid_slots
    nd = topo.state.ndof
    Mt_f, y_f, K_f, P_f = terms(fs, T[fs], D[fs], v[fs], a[fs], delta[fs])
    if len(rs):
        Mt6, y6, K_r, P_r = jax.vmap(lambda s, T, D, v, a: rigid_energy_terms(model, s, T, D, v, a))(
            rs, T[rs], D[rs], v[rs], a[rs])
    else:  # no rigid body: nothing to trace for them
        z = jnp.zeros((0,), T.dtype)
        Mt6, y6, K_r, P_r = jnp.zeros((0, 6, 6), T.dtype), jnp.zeros((0, 6), T.dtype), z, z
    join = lambda r, f: interleave([r, f], [rs, fs])  # noqa: E731
    # padded modal coordinates of a rigid body: unit mass, no force
    Mt = _tree.assemble(topo.tree, [(fs, Mt_f), (rs, Mt6)], "w", "w", fill=1.0)
    return Mt, join(embed_block(y6, nd), y_f), join(K_r, K_f), join(P_r, P_f)


def slot_energies(model: Model, kin):
    """Kinetic and potential energy (gravity and strain) of every slot's body ``[S]`` from the
    kinematics (``kin.a`` is not used: :func:`flexmb.core.kinematics` with
    ``accelerations=False`` will do). The same energies :func:`slot_energy_terms` returns, with
    ``Tdot = T [omega]x`` in place of the chart's derivative, and none of its derivatives."""
    topo = model.topo
    n = topo.flex.n_modes
    delta = kin.coords.q[:, NDOF:]

    def one(s, T, D, v, d):
        K = body_kinetic_energy(model, s, D, T, d, v[:3], mm(T, skew(v[3:6])), v[NDOF:NDOF + n])
        return K, body_potential_energy(model, s, D, T, d)

    return jax.vmap(one)(jnp.arange(topo.tree.S), kin.T, kin.D, kin.v, delta)


def rigid_energy_terms(model: Model, s, T0, D0, qtd, a):
    """``M^t``, ``y``, ``K``, ``P`` of a rigid body in closed form. With ``qtdot = (v, w)``
    (origin velocity, inertial; body angular velocity), ``a = (a_D, a_w)``, first moment
    ``h = m c`` and inertia about the origin ``I_o`` (body frame), Lagrange's equations of
    Eq. 16 in the chart ``T = T0 expm2([psi])`` at ``psi = 0`` (``psidot = w``,
    ``d/dt (dK/dpsidot) = hdot + w x h/2``, ``dK/dpsi = -w x h/2 + (w x m c) x T^T v``) reduce,
    by the Jacobi identity, to the Newton-Euler form about the moving origin:

        y_D   = m a_D + T (a_w x h + w x (w x h)) + dP/dD,
        y_psi = I_o a_w + h x (T^T a_D) + w x (I_o w) + dP/dpsi,

    with ``dP/dD = -m g``, ``dP/dpsi = -h x (T^T g)`` in a uniform field (central gravity by
    ``jax.grad`` of its potential). Equal to :func:`autodiff_energy_terms` to round-off
    (tested); its derivatives are a fraction of the cost of differentiating a jvp of a grad.
    """
    m, c, I = model.mass[s], model.com[s], model.inertia[s]
    h = m * c
    J2 = second_moment(m, c, I)
    Io = jnp.trace(J2) * jnp.eye(3, dtype=I.dtype) - J2
    v, w, aD, aw = qtd[:3], qtd[3:6], a[:3], a[3:6]
    wh = jnp.cross(w, h)
    Iw = mv(Io, w)
    yD = m * aD + mv(T0, jnp.cross(aw, h) + jnp.cross(w, wh))
    yR = mv(Io, aw) + jnp.cross(h, mtv(T0, aD)) + jnp.cross(w, Iw)
    kind = model.gravity.kind
    if kind == "uniform":
        g = model.gravity.g
        dPD, dPR = -m * g, -jnp.cross(h, mtv(T0, g))
    elif kind == "central":
        dPD, dPR = jnp.split(jax.grad(lambda qt: gravity_potential(
            model.gravity, m, c, I, qt[:3], mm(T0, expm2(qt[3:6]))))(
                jnp.concatenate([D0, jnp.zeros(3, D0.dtype)])), 2)
    else:
        dPD = dPR = jnp.zeros(3, I.dtype)
    y = jnp.concatenate([yD + dPD, yR + dPR])
    K = 0.5 * m * jnp.sum(v * v) + jnp.sum(mtv(T0, v) * wh) + 0.5 * jnp.sum(w * Iw)
    P = gravity_potential(model.gravity, m, c, I, D0, T0)
    return chart_mass_matrix(model, s, T0), y, K, P


def autodiff_energy_terms(model: Model, s, T0, D0, qtd, a, delta0=None):
    """``M^t``, ``y``, ``K``, ``P`` by automatic differentiation of the body's energies:
    ``Mdot^t qtdot + M^t a`` as one jvp of ``dK/dqtdot`` along ``(qtdot, a)`` and
    ``d(K - P)/dq^t`` by ``jax.grad`` (any body, rigid or flexible)."""

    def pose(qt):
        return qt[:3], mm(T0, expm2(qt[3:6])), qt[6:]

    def K(qt, qtd):
        (D, T, dl), (Dd, Td, dld) = jax.jvp(pose, (qt,), (qtd,))
        return body_kinetic_energy(model, s, D, T, dl, Dd, Td, dld)

    def P(qt):
        D, T, dl = pose(qt)
        return body_potential_energy(model, s, D, T, dl)

    qt0 = jnp.concatenate([D0, jnp.zeros(3, D0.dtype)]
                          + ([delta0] if model.topo.flex.n_modes else []))
    dK_dqtd = jax.grad(K, argnums=1)
    # Mdot^t qtdot + M^t a = d/dt (dK/dqtdot) along (qtdot, a): one jvp of the gradient
    ddt = jax.jvp(dK_dqtd, (qt0, qtd), (qtd, a))[1]
    dL = jax.grad(lambda qt: K(qt, qtd) - P(qt))(qt0)
    Mt = chart_mass_matrix(model, s, T0, delta0)
    return Mt, ddt - dL, K(qt0, qtd), P(qt0)


def chart_mass_matrix(model: Model, s, T0, delta=None):
    """``M^t_j`` of Eq. 16 in closed form at the chart centre (docs/formulation.md §3). With the mass
    element's velocity ``Ddot + T0 (psidot x rho + Phi deltadot)``, ``rho = r + Phi delta``:

        M^t = [[m U,         -T0 [s]x,   T0 S1 ],
               [ .,           I_o,       Y     ],
               [ .,           .,         M_dd  ]],

    ``s = m c + S1 delta``, ``I_o = tr(J) U - J`` (inertia about the body origin of the deformed
    body), ``Y_l = integral rho x Phi_l dm`` from ``A_l + sum_k delta_k B_kl``, ``M_dd = tr B``.
    It equals ``d^2 K / dqtdot^2`` (checked against autodiff in the tests) at a fraction of its
    cost: ``O(n^2)`` for ``n`` modes instead of ``n`` Hessian-vector products. Without
    ``delta`` it is the rigid body's 6x6 block.
    """
    m, c, I = model.mass[s], model.com[s], model.inertia[s]
    dtype = I.dtype
    eye = jnp.eye(3, dtype=dtype)
    flexible = delta is not None and model.topo.flex.n_modes
    if flexible:
        S1, A, B = model.modal_S1[s], model.modal_A[s], model.modal_B[s]
        sv, J = deformed_moments(m, c, I, S1, A, B, delta)
    else:
        sv, J = m * c, second_moment(m, c, I)
    Io = jnp.trace(J) * eye - J
    TS = -mm(T0, skew(sv))
    top = jnp.concatenate([m * eye, TS], 1)
    mid = jnp.concatenate([TS.T, Io], 1)
    if not flexible:
        return jnp.concatenate([top, mid], 0)
    Y = A + contract("k,klij->ijl", delta, B)  # integral rho Phi_l^T dm  [3, 3, n]
    Ycross = jnp.stack([Y[1, 2] - Y[2, 1], Y[2, 0] - Y[0, 2], Y[0, 1] - Y[1, 0]], 0)  # [3, n]
    TS1 = mm(T0, S1)
    Mdd = jnp.trace(B, axis1=-2, axis2=-1) + jnp.diag(jnp.asarray(model.topo.flex.modal_pad)[s])
    top = jnp.concatenate([top, TS1], 1)
    mid = jnp.concatenate([mid, Ycross], 1)
    bot = jnp.concatenate([TS1.T, Ycross.T, Mdd], 1)
    return jnp.concatenate([top, mid, bot], 0)


def joint_generalized_forces(model: Model, coords, effort_slots):
    """``Q_q`` per slot ``[S, ndof]``: springs, dampers (joint and Rayleigh) and efforts."""
    topo = model.topo
    idx = jnp.arange(topo.tree.S)
    dP = jax.vmap(jax.grad(lambda s, q, qu: spring_potential(model, s, q, qu), argnums=1))(
        idx, coords.q[:, :NDOF], coords.quat)
    Q = -dP - model.damping * coords.qd[:, :NDOF]
    if topo.flex.n_modes:  # Rayleigh dissipation 1/2 deltadot^T C deltadot (flexible bodies only)
        fs, rs = topo.flex.flexible_slots, topo.flex.rigid_slots
        Qd = -mv(model.modal_damping[fs], coords.qd[fs, NDOF:])
        Qd = interleave([jnp.zeros((len(rs), topo.flex.n_modes), Q.dtype), Qd], [rs, fs])
        Q = jnp.concatenate([Q, Qd], -1)
    Q = Q + effort_slots
    return jnp.where(jnp.asarray(topo.state.free), Q, 0.0)


def rayleigh_power(model: Model, coords):
    """Power dissipated by joint dampers and structural (Rayleigh) damping, ``>= 0``."""
    topo = model.topo
    qd = coords.qd
    p = jnp.sum(jnp.where(jnp.asarray(topo.state.free[:, :NDOF]), model.damping * qd[:, :NDOF] ** 2, 0.0))
    if topo.flex.n_modes:
        dd = jnp.where(jnp.asarray(topo.state.free[:, NDOF:]), qd[:, NDOF:], 0.0)
        p = p + jnp.sum(dd * mv(model.modal_damping, dd))
    return p


def spring_energy(model: Model, coords):
    topo = model.topo
    e = jax.vmap(lambda s, q, qu: spring_potential(model, s, q, qu))(
        jnp.arange(topo.tree.S), coords.q[:, :6], coords.quat)
    return jnp.sum(jnp.where(jnp.asarray(topo.tree.mask), e, 0.0))
