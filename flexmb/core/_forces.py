"""Generalized forces and the operators ``J^T``, ``J^{-T}`` as products (docs/formulation.md §4;
Eq. 22), and the per-call terms of the dynamics (:func:`dynamics_terms`).

With ``J = (U - R^n)^{-1} R`` (Eqs. 9, 12), ``G_j = R_j^{-1}`` and ``H_j = -G_j R^n_j``:

    (J^{-T} w)_j = G_j^T w_j + sum_children H_c^T w_c          (one child sum, H never formed)
    J^T w = R^T (U - R^n)^{-T} w:   z_j = w_j + sum_c R^n_c^T z_c   (one leaf-to-root sweep)

The right-hand side of the order-N system in ``q^t`` space is ``z = J^{-T} Q_q + Q^t - y``:
joint forces ``Q_q`` (springs, dampers, efforts), applied point forces and body torques ``Q^t``
and the energy terms ``y`` (:mod:`._energy`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import NDOF, Loads, Model, State
from ..scene import SceneError
from . import _tree
from ._energy import joint_generalized_forces, slot_energy_terms
from ._kinematics import Kinematics, kinematics
from ._linalg import mtv, mv, put


def apply_J_inv_T(topo, G, Rn, w):
    """``(J^{-T} w)_j = G_j^T w_j + sum_children H_c^T w_c`` with ``H_c = -G_c R^n_c``, i.e.
    ``H_c^T w_c = -R^n_c^T (G_c^T w_c)``: two matrix-vector products per body."""
    own = G.mtv(w)
    return own + _tree.to_parents(topo.tree, -Rn.mtv(own))


def apply_J_T(topo, Rn, R, w):
    """``J^T w = R^T (U - R^n)^{-T} w``: leaf-to-root recursion ``z_j = w_j + sum_c R^n_c^T z_c``
    (``Rn``, ``R`` blocks, ``w`` [S, n])."""

    def back(acc, x):
        z = x[1] + acc
        return mtv(x[0], z), z

    z = _tree.up(topo.tree, back, (Rn, _tree.split(topo.tree, w, "w")), lambda r: jnp.zeros(r.w, w.dtype))
    return R.mtv(z.full(w.shape[-1]))


def external_qt_forces(model: Model, kin: Kinematics, loads: Loads | None):
    """Generalized forces in q^t space ``[S, ndof]`` of point forces and body torques."""
    topo = model.topo
    dtype = kin.T.dtype
    Qt = jnp.zeros((topo.tree.S, topo.state.ndof), dtype)
    if loads is None:
        return Qt
    if loads.point_force is not None:
        f = jnp.asarray(loads.point_force, dtype)
        n_points = len(topo.names.point_names)
        if f.shape != (n_points, 3):
            raise SceneError(f"loads: field 'point_force' must have shape ({n_points}, 3), got {f.shape}")
        s = topo.names.point_slot
        fb = mtv(kin.T[s], f)  # body-frame force
        if topo.flex.n_modes:  # on the deformed point; modal force Phi^T f_body
            r = model.points + mv(model.point_modes, kin.coords.q[s, NDOF:])
            parts = [f, jnp.cross(r, fb), mtv(model.point_modes, fb)]
        else:
            parts = [f, jnp.cross(model.points, fb)]
        Qt = Qt + _tree.sum_children(jnp.concatenate(parts, -1), s, topo.tree.S)
    if loads.body_torque is not None:
        tau = jnp.asarray(loads.body_torque, dtype)
        if tau.shape != (topo.names.n_bodies, 3):
            raise SceneError(f"loads: field 'body_torque' must have shape ({topo.names.n_bodies}, 3), got {tau.shape}")
        s = topo.names.slot_of_body
        tb = mtv(kin.T[s], tau)
        Qt = Qt + put(jnp.zeros_like(Qt), (s[:, None], np.arange(3, 6)), tb)
    return Qt


def effort_slots(model: Model, loads: Loads | None, dtype):
    """The joint efforts of ``loads`` per slot coordinate ``[S, ndof]``, and as given ``[nv]``."""
    topo = model.topo
    e = jnp.zeros((topo.tree.S, topo.state.ndof), dtype)
    if loads is None or loads.effort is None:
        return e, jnp.zeros(topo.state.nv, dtype)
    eff = jnp.asarray(loads.effort, dtype)
    if eff.shape != (topo.state.nv,):
        raise SceneError(f"loads: field 'effort' must have shape ({topo.state.nv},), got {eff.shape}")
    return with_free(topo, e, eff), eff


def free_part(topo, x):
    """The free coordinates' entries of a per-slot array ``[S, ndof]`` (``u``-shaped)."""
    src = topo.state.v_source
    return x[src[:, 0], src[:, 1]] if topo.state.nv else jnp.zeros(0, x.dtype)


def with_free(topo, x, free):
    """``x`` [S, ndof] with the free coordinates' entries set to ``free`` (inverse of
    :func:`free_part`)."""
    src = topo.state.v_source
    return put(x, (src[:, 0], src[:, 1]), free) if topo.state.nv else x


def reactions(model: Model, T, G, lam):
    """Constraint wrench on each body from its joint, ``G_j^T C_j Lambda_j`` in q^t space:
    force and torque (inertial frame, about the joint point), scene body order ``[N, 3]``."""
    w = G.mtv(lam)
    s = model.topo.names.slot_of_body
    return w[s, :3], mv(T[s], w[s, 3:6])


class Terms(eqx.Module):
    """What one evaluation of the dynamics needs besides the elimination: the kinematics, the
    per-body ``M^t`` (blocks), ``y``, ``G`` and the right-hand side ``z = J^{-T} Q_q + Q^t - y``."""

    kin: Kinematics
    Mt: _tree.Blocks
    y: jax.Array
    G: _tree.Blocks
    z: jax.Array


def dynamics_terms(model: Model, state: State, t, loads) -> Terms:
    """Kinematics, energy terms and forces of one state (:class:`Terms`)."""
    topo = model.topo
    kin = kinematics(model, state, t)
    dtype = kin.T.dtype
    Mt, y, _, _ = slot_energy_terms(model, kin.T, kin.D, kin.v, kin.a, kin.coords.q[:, NDOF:])
    eslots, _ = effort_slots(model, loads, dtype)
    Qq = joint_generalized_forces(model, kin.coords, eslots)
    z = apply_J_inv_T(topo, kin.G, kin.Rn, Qq) + external_qt_forces(model, kin, loads) - y
    return Terms(kin, Mt, y, kin.G, z)
