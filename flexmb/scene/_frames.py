"""Rotation helpers for scene data and compilation (NumPy, never traced)."""

from __future__ import annotations

import numpy as np


def matrix_to_quat(R):
    """Quaternion ``(w, x, y, z)`` of a rotation matrix."""
    R = np.asarray(R, dtype=float)
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def complete_triad(a, b=None):
    """Orthonormal right-handed triad whose first column is ``a`` (and second ``b`` if given)."""
    a = np.asarray(a, float)
    a = a / np.linalg.norm(a)
    if b is None:
        trial = np.eye(3)[int(np.argmin(np.abs(a)))]
        b = trial - a * (trial @ a)
    b = np.asarray(b, float)
    b = b - a * (a @ b)
    b = b / np.linalg.norm(b)
    return np.stack([a, b, np.cross(a, b)], axis=1)


def is_rotation(R, tol=1e-9) -> bool:
    """Whether ``R`` is a finite proper rotation matrix (orthonormal, determinant +1)."""
    R = np.asarray(R, float)
    return bool(R.shape == (3, 3) and np.all(np.isfinite(R)) and np.allclose(R.T @ R, np.eye(3), atol=tol)
                and np.linalg.det(R) > 0)
