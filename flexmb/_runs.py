"""Runs of sweep steps that share a block width: how rigid bodies in a flexible scene are kept
free of modal work (issue 4, item 7).

Every slot of a scene with flexible bodies has ``n = 6 + n_modes`` coordinates, the modal ones
padded (inert) on rigid bodies. The per-body blocks (``R^n_j``, ``R_j``, ``G_j``, ``M^t_j`` and
the elimination's factors) are ``n x n``, and a sweep step costs ``O(W n^3)`` whatever its
bodies are. But the padded coordinates of a rigid body decouple exactly: ``R_j``, ``G_j`` and
``M^t_j`` are ``diag(B_6, I)``, and ``R^n_j`` has no modal rows (``delta_j`` is the body's own
coordinate) and modal columns only where the parent is flexible. A step whose bodies are all
rigid is therefore solved on 6-wide blocks, exactly.

The steps ``0 .. L-1`` are cut into runs of consecutive steps with the same block width ``w``
(6 when every body of the step is rigid, ``n`` otherwise) and the same parent width ``wp``
(the previous step's ``w``). Each run is one ``lax.scan`` (:mod:`flexmb._sweeps`) over its
own arrays ``[S_r, w, wp]``; a sweep's carry changes width at a run boundary, where it is the
parents' width by construction. A rigid chain carrying one flexible body is (at most) four runs: the
rigid bodies above it, the flexible body, its rigid child (6 rows, ``n`` parent columns) and the
rest. Steps mixing rigid and flexible bodies stay ``n`` wide. A run boundary costs kernels,
so stretches of fewer than :data:`MIN_NARROW` all-rigid steps stay wide, and each run is a
scan per sweep (compiled separately), so at most :data:`MAX_RUNS` are made: past that the
shortest all-rigid stretches are widened.

Per-run arrays are tuples with one entry per run (``topo.runs``), the run's slots
``[l0 W, l1 W)`` in slot order; :func:`split` cuts full ``[S, n, ...]`` arrays into them,
:func:`join` pads them back and :func:`assemble` builds them from per-kind results.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import _linalg

#: most runs per sweep (each run is one scan in every sweep of the dynamics)
MAX_RUNS = 8
#: stretches of fewer all-rigid steps than this stay wide: a run boundary costs kernels a
#: short stretch does not save. Forward dynamics of hinge chains holding 8-mode beams (2-core
#: CPU, least of 15 interleaved rounds, ``4 / 8 / all wide``): 16 links with one beam
#: 307 / 297 / 298 us, with two 363 / 316 / 318 us, 32 links with one 313 / 315 / 343 us,
#: 64 links with one 335 / 335 / 446 us. A boundary costs ~10-20 us and a narrow step saves
#: ~2 us, so stretches of 8 or more are made narrow.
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


def run_slots(topo, r: Run):
    return slice(r.l0 * topo.W, r.l1 * topo.W)


def _dims(r: Run, spec):
    return tuple({"w": r.w, "wp": r.wp, "f": r.f}.get(d, d) for d in spec)


def resize(x, sizes, fill=0.0):
    """``x`` [..., a, b] (or [..., a]) cut or zero-padded to trailing ``sizes`` (``None``:
    keep); ``fill`` on the padded part of the diagonal of square trailing blocks."""
    sizes = tuple(x.shape[x.ndim - len(sizes) + i] if s is None else s for i, s in enumerate(sizes))
    lead = x.shape[:x.ndim - len(sizes)]
    old = x.shape[x.ndim - len(sizes):]
    if old == sizes:
        return x
    x = x[(...,) + tuple(slice(0, min(o, s)) for o, s in zip(old, sizes))]
    keep = x.shape[x.ndim - len(sizes):]
    if keep == sizes:
        return x
    out = jnp.pad(x, [(0, 0)] * len(lead) + [(0, s - k) for k, s in zip(keep, sizes)])
    if fill and len(sizes) == 2 and sizes[0] == sizes[1] and keep[0] == keep[1]:
        out = out + jnp.asarray(fill * np.diag((np.arange(sizes[0]) >= keep[0]).astype(float)), x.dtype)
    return out


def split(topo, x, *spec):
    """Full per-slot ``x`` [S, ...] cut into per-run arrays: ``spec`` names the trailing sizes
    (``"w"``, ``"wp"``, ``"f"`` or ``None`` to keep), e.g. ``split(topo, Rn, "w", "wp")``."""
    return tuple(resize(x[run_slots(topo, r)], _dims(r, spec)) for r in topo.runs)


def join(topo, parts, *sizes, fill=0.0):
    """Per-run arrays padded to the trailing ``sizes`` (``None``: keep) and concatenated back
    to ``[S, ...]``; ``fill`` on the padded diagonal (identity for inert coordinates)."""
    if len(parts) == 1:
        return resize(parts[0], sizes, fill)
    return jnp.concatenate([resize(p, sizes, fill) for p in parts], 0)


def levels(topo, parts):
    """Per-run ``[S_r, ...]`` arrays as ``[l1 - l0, W, ...]`` (a sweep's inputs)."""
    return tuple(None if p is None else p.reshape((r.l1 - r.l0, topo.W) + p.shape[1:])
                 for r, p in zip(topo.runs, parts))


def split_levels(topo, x, *spec):
    """:func:`split` then :func:`levels`; ``None`` for every run if ``x`` is ``None``."""
    return (None,) * len(topo.runs) if x is None else levels(topo, split(topo, x, *spec))


def flat(parts):
    """Per-run ``[l1 - l0, W, ...]`` sweep outputs back as ``[S_r, ...]`` (inverse of :func:`levels`)."""
    return tuple(p.reshape((-1,) + p.shape[2:]) for p in parts)


def assemble(topo, groups, *spec, fill=0.0):
    """Per-run arrays from per-kind results: ``groups`` is ``[(slots, blocks), ...]``, static
    slot lists covering every slot once with their blocks ``[len(slots), ...]``; each block is
    cut or padded to its run's ``spec`` sizes (:func:`split`), ``fill`` on a padded diagonal."""
    out = []
    for r in topo.runs:
        a, b = r.l0 * topo.W, r.l1 * topo.W
        dims = _dims(r, spec)
        pieces, order = [], []
        for slots, blocks in groups:
            slots = np.asarray(slots)
            sel = np.nonzero((slots >= a) & (slots < b))[0]
            if len(sel) == 0:
                continue
            whole = len(sel) == blocks.shape[0] and np.array_equal(sel, np.arange(len(sel)))
            pieces.append(resize(blocks if whole else blocks[sel], dims, fill))
            order.append(slots[sel] - a)
        if len(pieces) == 1 and np.array_equal(order[0], np.arange(b - a)):
            out.append(pieces[0])
        else:
            out.append(jnp.concatenate(pieces, 0)[np.argsort(np.concatenate(order))])
    return tuple(out)


def _apply(topo, A, x, transposed):
    rest = (None,) * (x.ndim - 2)
    out = []
    for r, a in zip(topo.runs, A):
        xr = resize(x[run_slots(topo, r)], (a.shape[-2] if transposed else a.shape[-1],) + rest)
        at = _linalg.transpose(a) if transposed else a
        out.append(_linalg.mv(at, xr) if x.ndim == 2 else _linalg.mm(at, xr))
    return join(topo, tuple(out), x.shape[1], *rest)


def mv(topo, A, x):
    """``A_j x_j`` for per-run blocks ``A`` and full ``x`` [S, n] (or [S, n, k]), full
    (zero-padded) result."""
    return _apply(topo, A, x, False)


def mtv(topo, A, x):
    """``A_j^T x_j`` (:func:`mv`)."""
    return _apply(topo, A, x, True)


def width_weight(topo) -> float:
    """``sum_slots (w / 6)^2``: a layout's per-state work in 6-wide slot units."""
    return float(sum((r.l1 - r.l0) * topo.W * (r.w / 6.0) ** 2 for r in topo.runs))
