"""Rotation helpers: skew matrices, elementary rotations, quaternions and the local chart.

Conventions
-----------
* Quaternions are scalar-first unit quaternions ``(w, x, y, z)``; ``quat_to_matrix(q)`` maps
  body-frame vectors to the reference frame.
* The *local chart* of docs/formulation.md §7: a 3-DOF rotation is stored as a unit quaternion ``q0``
  and evaluated as ``R(psi) = R(q0) expm2([psi]x)`` with ``psi = 0`` at the current attitude,
  where ``expm2(S) = I + S + S^2/2`` is the matrix exponential truncated after second order.
  The formulation only ever evaluates the chart at ``psi = 0`` and differentiates it at most
  twice there, so the truncation is exact for everything used: value, first and second
  derivatives. ``psi``-rates are then body-frame angular velocities and the second-order
  kinematic term of the chart vanishes.
* ``chart_of(R0, R)`` is the inverse chart ``vee(skew(R0^T R))``; it agrees with the matrix
  logarithm to second order at ``R = R0`` (the difference is O(|psi|^3)), which again is all
  that is differentiated.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._linalg import mm, transpose


#: the Levi-Civita symbol ``eps[i, j, k]``: ``[v]x = -eps . v`` and ``vee(S)_k = -eps_ijk S_ij / 2``
LEVI_CIVITA = np.zeros((3, 3, 3))
LEVI_CIVITA[0, 1, 2] = LEVI_CIVITA[1, 2, 0] = LEVI_CIVITA[2, 0, 1] = 1.0
LEVI_CIVITA[0, 2, 1] = LEVI_CIVITA[2, 1, 0] = LEVI_CIVITA[1, 0, 2] = -1.0


def skew(v):
    """Cross-product matrix ``[v]x`` with ``[v]x w = v x w``: ``[v]x_ij = -eps_ijk v_k``, one
    multiply-reduce with the constant symbol (a few traced operations, also differentiated,
    instead of nine scalars stacked: the kinematics of flexible bodies differentiates it twice)."""
    return -jnp.sum(jnp.asarray(LEVI_CIVITA, v.dtype) * v[..., None, None, :], -1)


def vee(S):
    """Inverse of :func:`skew` applied to the skew-symmetric part of ``S``:
    ``vee(S)_k = -eps_ijk S_ij / 2`` (one multiply-reduce)."""
    return -0.5 * jnp.sum(jnp.asarray(LEVI_CIVITA, S.dtype) * S[..., :, :, None], (-3, -2))


def expm2(psi):
    """Second-order exponential ``I + [psi] + [psi]^2 / 2`` (exact to 2nd order at psi = 0)."""
    S = skew(psi)
    return jnp.eye(3, dtype=psi.dtype) + S + 0.5 * mm(S, S)


def chart_of(R0, R):
    """Local rotation-vector coordinates of ``R`` about ``R0`` (to second order)."""
    return vee(mm(transpose(R0), R))


def axis_rotation(axis, angle):
    """Rodrigues rotation about a unit ``axis`` by ``angle`` (smooth in the angle)."""
    K = skew(axis)
    return jnp.eye(3, dtype=K.dtype) + jnp.sin(angle) * K + (1.0 - jnp.cos(angle)) * mm(K, K)


def quat_to_matrix(q):
    """Rotation matrix of a quaternion (normalised first, so drift never skews the matrix)."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def quat_multiply(p, q):
    """Hamilton product ``p * q``."""
    pw, pv = p[..., :1], p[..., 1:]
    qw, qv = q[..., :1], q[..., 1:]
    w = pw * qw - jnp.sum(pv * qv, -1, keepdims=True)
    v = pw * qv + qw * pv + jnp.cross(pv, qv)
    return jnp.concatenate([w, v], -1)


def quat_rate(q, omega_body):
    """``dq/dt = q * (0, omega) / 2`` for a body-frame angular velocity ``omega``."""
    zero = jnp.zeros_like(omega_body[..., :1])
    return 0.5 * quat_multiply(q, jnp.concatenate([zero, omega_body], -1))


def inverse3(A):
    """Closed-form inverse of a 3x3 matrix (adjugate over determinant)."""
    c0, c1, c2 = A[..., :, 0], A[..., :, 1], A[..., :, 2]
    r = jnp.stack([jnp.cross(c1, c2), jnp.cross(c2, c0), jnp.cross(c0, c1)], -2)
    det = jnp.sum(c0 * r[..., 0, :], -1)
    return r / det[..., None, None]


def rotvec_to_matrix(theta):
    """Exact rotation ``exp([theta]x)`` (Rodrigues), smooth to any order at ``theta = 0``:
    ``sin(a)/a`` and ``(1 - cos a)/a^2`` are evaluated from ``a^2`` with their series near 0."""
    a2 = jnp.sum(theta * theta, -1)
    small = a2 < 1e-8
    a2s = jnp.where(small, 1.0, a2)
    a = jnp.sqrt(a2s)
    s1 = jnp.where(small, 1.0 - a2 / 6.0 + a2 * a2 / 120.0, jnp.sin(a) / a)
    s2 = jnp.where(small, 0.5 - a2 / 24.0 + a2 * a2 / 720.0, (1.0 - jnp.cos(a)) / a2s)
    K = skew(theta)
    return jnp.eye(3, dtype=theta.dtype) + s1[..., None, None] * K + s2[..., None, None] * mm(K, K)
