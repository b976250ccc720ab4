"""Mass properties of merged links and the stand-in mass of massless ones (NumPy)."""

from __future__ import annotations

import numpy as np


def combine_mass_properties(parts):
    """Mass, centre of mass and inertia about it of rigidly joined parts ``(m, c, I_c)`` in one
    frame (parallel-axis theorem): ``I = sum_k I_k + m_k (|d_k|^2 1 - d_k d_k^T)``, ``d_k =
    c_k - c``. No mass: ``(0, 0, 0)``."""
    mass = sum(m for m, _, _ in parts)
    if mass <= 0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    com = sum(m * c for m, c, _ in parts) / mass
    inertia = np.zeros((3, 3))
    for m, c, I in parts:
        d = c - com
        inertia += I + m * (d @ d * np.eye(3) - np.outer(d, d))
    return mass, com, 0.5 * (inertia + inertia.T)


def subtree_scales(order, parent, props):
    """``{body: (mass, largest principal moment)}`` of each body's subtree: the sum of the
    masses and the largest of the bodies' own moments about their centres of mass. ``order``
    lists parents before children, ``parent[body]`` is a body or ``None``, ``props[body] =
    (mass, com, inertia)``."""
    out = {b: (props[b][0], float(np.linalg.eigvalsh(props[b][2])[-1])) for b in order}
    for b in reversed(order):
        p = parent[b]
        if p is not None:
            out[p] = (out[p][0] + out[b][0], max(out[p][1], out[b][1]))
    return out


def stand_in(scale, subtree):
    """Mass, centre of mass and inertia of a massless body that carries ``subtree = (mass,
    moment)``: ``scale`` times the mass, and ``scale`` times the moment as an isotropic inertia,
    so that it changes the accelerations by about ``scale`` relative."""
    m, i = subtree
    return scale * m, np.zeros(3), scale * (i if i > 0 else 1.0) * np.eye(3)
