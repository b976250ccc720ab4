"""Cut joints (closed loops) laid out for the model (docs/formulation.md §6): the frames on
either side as array leaves (:class:`CutData`) and the active constraint rows."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..scene import SceneError
from ._types import CutData, CutLayout

#: the constraint rows a cut joint can lock: translations along its axes, rotations (all three,
#: two about an axis, or the cross term of a universal joint)
ROW_NAMES = ("t1", "t2", "t3", "rx", "ry", "rz", "axis1", "axis2", "cross")


def compile_cuts(cuts, slot_of, flex, n_modes, S, dtype):
    """Lay out the scene's cut joints: their parameters and their :class:`CutLayout`."""
    C = len(cuts)
    z = lambda *shape: np.zeros((C,) + shape)  # noqa: E731
    pos_a, rot_a, Phi_a, Psi_a = z(3), np.tile(np.eye(3), (C, 1, 1)), z(3, n_modes), z(3, n_modes)
    pos_b, rot_b, Phi_b, Psi_b = z(3), np.tile(np.eye(3), (C, 1, 1)), z(3, n_modes), z(3, n_modes)
    taxes, raxes, gains = np.tile(np.eye(3), (C, 1, 1)), np.tile(np.eye(3), (C, 1, 1)), z(2)
    rows = np.zeros((C, len(ROW_NAMES)), bool)
    slot_a, slot_b = np.full(C, S, int), np.full(C, S, int)
    for c, cut in enumerate(cuts):
        j = cut.joint
        pos_a[c], rot_a[c] = j.position, j.orientation
        pos_b[c], rot_b[c] = cut.position, cut.orientation
        taxes[c], raxes[c] = j.trans_axes, j.rot_axes
        gains[c] = cut.baumgarte
        for side, body, r, Phi, Psi, slots in (("parent", j.parent, j.position, Phi_a, Psi_a, slot_a),
                                                ("child", j.child, cut.position, Phi_b, Psi_b, slot_b)):
            if body is None:
                continue
            slots[c] = slot_of[body]
            if body in flex:
                try:
                    P, Q = flex[body].shape_at(np.asarray(r, float))
                except SceneError as exc:
                    raise SceneError(f"cut joint '{cut.name}' ({side} frame): {exc}") from None
                Phi[c, :, :P.shape[1]], Psi[c, :, :P.shape[1]] = P, Q
        rows[c, :3] = [not f for f in j.free[:3]]
        lock = cut.rotation_lock
        rows[c, 3:6] = lock == "all"
        rows[c, 6:8] = lock == "axis"
        rows[c, 8] = lock == "cross"
    f = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    data = CutData(f(pos_a), f(rot_a), f(Phi_a), f(Psi_a), f(pos_b), f(rot_b), f(Phi_b), f(Psi_b),
                   f(taxes), f(raxes), f(gains))
    cr = np.nonzero(rows)
    layout = CutLayout(
        names=tuple(c.name for c in cuts), slot_a=slot_a, slot_b=slot_b, rows=rows,
        row_cut=cr[0], row_k=cr[1], row_names=tuple((cuts[c].name, ROW_NAMES[k]) for c, k in zip(*cr)),
        n_rows=int(rows.sum()))
    return data, layout
