"""The tree layout: bodies in padded, level-ordered slots, and runs of steps of one block width
(docs/formulation.md §1; docs/architecture.md, "Slot layout").

Every per-body array has leading axes ``[L, W]`` (L steps, W lanes), flattened to one slot axis
``S = L * W`` (slot ``s = l * W + w``), so that non-recursive work is one ``vmap`` over slots and
the recursive sweeps are a ``lax.scan`` over steps (:mod:`flexmb.core._tree`). A step is a tree
level, or, for a wide tree, a chunk of a level (:func:`chunk_width`): every parent lies in an
earlier step.

Runs (flexible scenes). Every slot of a scene with flexible bodies has ``n = 6 + n_modes``
coordinates, the modal ones padded (inert) on rigid bodies. The per-body blocks (``R^n_j``,
``R_j``, ``G_j``, ``M^t_j`` and the elimination's factors) are ``n x n``, and a sweep step
costs ``O(W n^3)`` whatever its bodies are. But the padded coordinates of a rigid body decouple
exactly: ``R_j``, ``G_j`` and ``M^t_j`` are ``diag(B_6, I)``, and ``R^n_j`` has no modal rows
and modal columns only where the parent is flexible. A step whose bodies are all rigid is
therefore solved on 6-wide blocks, exactly. The steps are cut into runs of consecutive steps
with the same block width ``w`` (6 when every body of the step is rigid, ``n`` otherwise) and
the same parent width ``wp`` (the previous step's ``w``); each run is one scan per sweep. A
rigid chain carrying one flexible body is at most four runs: the rigid bodies above it, the
flexible body, its rigid child (6 rows, ``n`` parent columns) and the rest. Steps mixing rigid
and flexible bodies stay ``n`` wide. A run boundary costs kernels, so stretches of fewer than
:data:`MIN_NARROW` all-rigid steps stay wide, and at most :data:`MAX_RUNS` runs are made: past
that the shortest all-rigid stretches are widened (docs/architecture.md, "Block widths (runs)").

Nothing here is traced: this is NumPy, run once by :func:`flexmb.compile_scene`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..scene import SceneError

def chunk_width(widths, level_width=None) -> int:
    """The step width of the layout: tree levels wider than it are cut into several steps.

    ``level_width=None`` chooses by a cost model of a sweep, ``steps * (width + 1)`` (a step
    costs about one slot's work on top of its lanes, measured on chains): the best power of two
    from 8 up, if it saves more than a quarter against one step per level; otherwise no
    chunking (the widest level). A number forces that width."""
    wmax = max(widths)
    if level_width is not None:
        if isinstance(level_width, bool) or not isinstance(level_width, (int, np.integer)) or level_width < 1:
            raise SceneError(f"compile_scene: field 'level_width' must be a positive integer or None, "
                             f"got {level_width!r}")
        return min(int(level_width), wmax)
    cost = lambda c: sum(-(-w // c) for w in widths) * (c + 1)  # noqa: E731
    best = min((c for c in (2 ** k for k in range(3, 20)) if c < wmax), key=cost, default=wmax)
    return best if cost(best) < 0.75 * cost(wmax) else wmax


#: most runs per sweep (each run is one scan in every sweep of the dynamics)
MAX_RUNS = 8
#: stretches of fewer all-rigid steps than this stay wide: a run boundary costs kernels (about
#: ten times what one narrow step saves), which a short stretch does not win back
MIN_NARROW = 8


class Run(NamedTuple):
    """Steps ``[l0, l1)`` whose bodies have ``w`` coordinates, their parents ``wp``, and at
    most ``f`` free ones."""

    l0: int
    l1: int
    w: int
    wp: int
    f: int


def level_runs(L, W, ndof, rigid_width, flex_slot, n_free, chunked, max_runs=None, min_narrow=None):
    """The runs of a layout: ``flex_slot`` [S] (the slot's body is flexible), ``n_free`` [S]
    (its free coordinates). One run of width ``ndof`` in a rigid scene and in chunked layouts
    (their carry holds every slot, one width)."""
    def f_of(l0, l1):
        return max(1, int(n_free[l0 * W:l1 * W].max(initial=0)))

    if ndof == rigid_width or chunked:
        return (Run(0, L, ndof, ndof, f_of(0, L)),)
    wide = flex_slot.reshape(L, W).any(1)

    def cut(wide):
        w = np.where(wide, ndof, rigid_width)
        wp = np.concatenate([w[:1], w[:-1]])
        starts = [0] + [l for l in range(1, L) if (w[l], wp[l]) != (w[l - 1], wp[l - 1])]
        ends = starts[1:] + [L]
        return tuple(Run(a, b, int(w[a]), int(wp[a]), f_of(a, b)) for a, b in zip(starts, ends))

    def stretches(wide):  # (length, first, end) of every stretch of all-rigid steps
        out, l = [], 0
        while l < L:
            if not wide[l]:
                e = l
                while e < L and not wide[e]:
                    e += 1
                out.append((e - l, l, e))
                l = e
            else:
                l += 1
        return out

    max_runs = MAX_RUNS if max_runs is None else max_runs
    min_narrow = MIN_NARROW if min_narrow is None else min_narrow
    wide = wide.copy()
    for k, a, b in stretches(wide):
        if k < min_narrow:
            wide[a:b] = True
    runs = cut(wide)
    while len(runs) > max_runs:  # widen the shortest stretch of all-rigid steps
        _, a, b = min(stretches(wide))
        wide[a:b] = True
        runs = cut(wide)
    return runs


def tree_levels(parent_of: dict, order) -> list:
    """Bodies by tree level, roots first, siblings in scene ``order``: ``parent_of[b]`` is the
    parent's name or None."""
    children = {name: [] for name in order}
    roots = []
    for b in order:
        p = parent_of[b]
        (roots if p is None else children[p]).append(b)
    levels = [roots]
    while True:
        nxt = [c for b in levels[-1] for c in children[b]]
        if not nxt:
            return levels
        levels.append(nxt)


def width_weight(runs, W) -> float:
    """``sum_slots (w / 6)^2``: a layout's per-state work in 6-wide slot units."""
    return float(sum((r.l1 - r.l0) * W * (r.w / 6.0) ** 2 for r in runs))
