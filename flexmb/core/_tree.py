"""Tree sweeps over the level-ordered slots (docs/formulation.md §1; docs/architecture.md,
"Sweeps"): the one module that knows steps, lanes, chunks and runs.

The layout (:class:`flexmb.model.TreeLayout`) puts the bodies in ``S = L * W`` slots, ``L``
steps of ``W`` lanes; every parent lies in an earlier step. A sweep is a ``lax.scan`` over the
steps, array operations (``vmap``) within a step:

* :func:`down` (root to leaf): each step's values from its parents' values;
* :func:`up` (leaf to root): each step's contributions summed into its parents' accumulators,
  which the parents' step then reads.

Callers hand whole per-slot arrays ``[S, ...]`` and per-run blocks (:class:`Blocks`) and never
see steps or lanes. Per-body blocks are stored per *run* of steps of one block width
(:mod:`flexmb.model._layout`: 6 in steps of rigid bodies of a flexible scene, ``6 + n_modes``
elsewhere): :func:`split` cuts a whole array into them, :meth:`Blocks.full` pads them back and
:func:`assemble` builds them from per-kind results. Trailing block sizes are named by the run:
``"w"`` (the run's own width), ``"wp"`` (its parents' width) and ``"f"`` (its most free
coordinates). A sweep over blocks is one scan per run, its carry handed from run to run (it
changes width at a boundary, where it is the parents' width by construction); a sweep over
whole arrays alone is one scan over all steps.

Two carries, chosen by the layout (``tree.chunked``):

* one step per tree level (every parent in the previous step): the carry is one step's values
  ``[W, ...]`` and a parent is found by its lane;
* chunked levels (wide levels cut into several steps, so that a wide tree is not padded to its
  widest level everywhere): a parent may be several steps back, so the carry holds every slot
  ``[S + 1, ...]`` (row ``S``: the inertial frame), read and written by slot index. Chunking is
  only chosen for wide trees, whose steps are few; such a layout is one run.

Child sums are gathers (each parent reads its children's rows, padded to the most children any
parent has) while that padding stays cheap, scatter-adds beyond: XLA:CPU compiles a loop, or a
whole small call, as one kernel only if it holds no scatter (:mod:`flexmb.perf`).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import Run
from . import _linalg

tree_map = jax.tree_util.tree_map

#: child sums are gathers up to this many children of one parent (then scatters, if the
#: padding would cost more than 8x the rows)
MAX_GATHER_CHILDREN = 16


# ---------------------------------------------------------------------------------------------
# per-run blocks
# ---------------------------------------------------------------------------------------------
def _run_slots(r: Run, W: int) -> slice:
    return slice(r.l0 * W, r.l1 * W)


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


class Blocks(eqx.Module):
    """Per-body values stored per run of steps (:mod:`flexmb.model._layout`): ``parts[i]`` is a
    pytree of arrays ``[S_r, ...]`` for run ``i``'s slots ``[l0 W, l1 W)``, its trailing block
    sizes those of the run (``R^n_j`` is ``[S_r, w, wp]``, ``M^t_j`` ``[S_r, w, w]``).

    :meth:`full` pads them back to whole per-slot arrays, :meth:`mv` / :meth:`mtv` apply them
    to whole arrays, :meth:`map` maps a function over the runs (with other blocks alongside).
    """

    parts: tuple
    runs: tuple = eqx.field(static=True)
    W: int = eqx.field(static=True)

    @property
    def dtype(self):
        return jax.tree.leaves(self.parts)[0].dtype

    def map(self, fn: Callable, *others: "Blocks") -> "Blocks":
        """``fn(part, *other_parts)`` run by run."""
        return Blocks(tuple(fn(*ps) for ps in zip(self.parts, *(o.parts for o in others))), self.runs, self.W)

    def full(self, *sizes, fill=0.0):
        """The whole ``[S, ...]`` array, every run's blocks padded to trailing ``sizes``
        (``None``: keep); ``fill`` on the padded diagonal (identity for inert coordinates)."""
        if len(self.parts) == 1:
            return resize(self.parts[0], sizes, fill)
        return jnp.concatenate([resize(p, sizes, fill) for p in self.parts], 0)

    def _apply(self, x, transposed):
        rest = (None,) * (x.ndim - 2)
        out = []
        for r, a in zip(self.runs, self.parts):
            xr = resize(x[_run_slots(r, self.W)], (a.shape[-2] if transposed else a.shape[-1],) + rest)
            at = _linalg.transpose(a) if transposed else a
            out.append(_linalg.mv(at, xr) if x.ndim == 2 else _linalg.mm(at, xr))
        return Blocks(tuple(out), self.runs, self.W).full(x.shape[1], *rest)

    def mv(self, x):
        """``A_j x_j`` for whole ``x`` [S, n] (or [S, n, k]): a whole, zero-padded result."""
        return self._apply(x, False)

    def mtv(self, x):
        """``A_j^T x_j`` (:meth:`mv`)."""
        return self._apply(x, True)


def split(tree, x, *spec) -> Blocks:
    """Whole per-slot ``x`` [S, ...] cut into per-run blocks: ``spec`` names the trailing sizes
    (``"w"``, ``"wp"``, ``"f"`` or ``None`` to keep), e.g. ``split(tree, Rn, "w", "wp")``."""
    return Blocks(tuple(resize(x[_run_slots(r, tree.W)], _dims(r, spec)) for r in tree.runs),
                  tree.runs, tree.W)


def assemble(tree, groups, *spec, fill=0.0) -> Blocks:
    """Per-run blocks from per-kind results: ``groups`` is ``[(slots, blocks), ...]``, static
    slot lists covering every slot once with their blocks ``[len(slots), ...]``; each block is
    cut or padded to its run's ``spec`` sizes (:func:`split`), ``fill`` on a padded diagonal."""
    out = []
    for r in tree.runs:
        a, b = r.l0 * tree.W, r.l1 * tree.W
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
    return Blocks(tuple(out), tree.runs, tree.W)


# ---------------------------------------------------------------------------------------------
# parents and children
# ---------------------------------------------------------------------------------------------
def gather_parent(tree, x, identity):
    """Each slot's parent's value (``identity`` for roots); ``x`` is ``[S, ...]``."""
    return jnp.concatenate([x, identity[None]], 0)[tree.parent]


def children_table(parent, n_parents: int) -> np.ndarray | None:
    """``[n_parents, C]`` indices of each parent's children (``parent[c] == p``; an entry
    ``>= n_parents`` in ``parent`` means none), padded with ``len(parent)``; None where the
    padding would not pay (:data:`MAX_GATHER_CHILDREN`)."""
    parent = np.asarray(parent)
    n = len(parent)
    has = parent < n_parents
    counts = np.bincount(parent[has], minlength=n_parents)
    C = int(counts.max()) if counts.size else 0
    if C > MAX_GATHER_CHILDREN and n_parents * C > 8 * n:
        return None
    table = np.full((n_parents, max(C, 1)), n, int)
    fill = np.zeros(n_parents, int)
    for c in np.flatnonzero(has):
        p = parent[c]
        table[p, fill[p]] = c
        fill[p] += 1
    return table


def gather_sum(x, table):
    """``out[p] = sum_k x[table[p, k]]``, entries ``len(x)`` reading a zero row."""
    return jnp.concatenate([x, jnp.zeros((1,) + x.shape[1:], x.dtype)], 0)[table].sum(1)


def sum_children(x, parent, n_parents: int, table=None):
    """``acc[p] = sum_{c: parent[c] = p} x[c]`` for ``x`` ``[n, ...]``, ``[n_parents, ...]``;
    children whose ``parent`` is ``>= n_parents`` are dropped. A gather over
    :func:`children_table` where it pays (``table``: a precomputed one), else a scatter-add."""
    if table is None:
        table = children_table(parent, n_parents)
    if table is None:
        idx = np.minimum(np.asarray(parent), n_parents)
        return jnp.zeros((n_parents + 1,) + x.shape[1:], x.dtype).at[idx].add(x)[:n_parents]
    return gather_sum(x, table)


def to_parents(tree, x):
    """``sum_{children c of j} x_c`` for every slot ``j`` (``x`` [S, ...]; roots' rows dropped)."""
    return sum_children(x, tree.parent, tree.S)


# ---------------------------------------------------------------------------------------------
# sweeps
# ---------------------------------------------------------------------------------------------
def _inputs(tree, xs):
    """The sweep's segments ``(l0, l1)`` and each segment's inputs ``[l1 - l0, W, ...]``: one
    segment per run if any input is :class:`Blocks`, else one over all steps."""
    per_run = any(isinstance(x, Blocks) for x in xs)
    segments = tuple((r.l0, r.l1) for r in tree.runs) if per_run else ((0, tree.L),)
    W = tree.W

    def level(x, l0, l1):
        return tree_map(lambda a: a.reshape((l1 - l0, W) + a.shape[1:]), x)

    out = []
    for i, (l0, l1) in enumerate(segments):
        seg = []
        for x in xs:
            if x is None:
                seg.append(None)
            elif isinstance(x, Blocks):
                seg.append(level(x.parts[i], l0, l1))
            else:
                seg.append(level(tree_map(lambda a: a[l0 * W:l1 * W], x), l0, l1))
        out.append(tuple(seg))
    return per_run, segments, out


def _result(tree, per_run, outs):
    flat = tuple(tree_map(lambda o: o.reshape((-1,) + o.shape[2:]), o) for o in outs)
    if per_run:
        return Blocks(flat, tree.runs, tree.W)
    return flat[0]


def _initial(value, tree, i, per_run):
    """A sweep's root value or childless accumulator: ``value(run)`` if callable (per-run
    sweeps, or a layout of one run)."""
    if not callable(value):
        return value
    if not per_run and len(tree.runs) > 1:
        raise ValueError("a sweep over whole arrays of a layout of several runs takes a root or "
                         "zero value, not a function of the run")
    return value(tree.runs[i])


def down(tree, step, xs: tuple, root):
    """Root-to-leaf sweep. ``step(yp, x) -> (y, out)`` on one step's lanes: ``yp`` the parents'
    ``y`` (``root`` for bodies on the inertial frame), ``x`` the step's slice of each input of
    ``xs`` (whole ``[S, ...]`` pytrees, :class:`Blocks` or None). ``root`` is a pytree, or
    ``root(run)`` giving it at a run's parent width. Returns every step's ``out``: whole
    ``[S, ...]`` arrays, or :class:`Blocks` if any input is."""
    per_run, segments, ins = _inputs(tree, xs)
    if tree.chunked:
        return _result(tree, per_run, (_down_chunked(tree, step, ins[0], _initial(root, tree, 0, per_run)),))
    roots = [_initial(root, tree, i, per_run) for i in range(len(segments))]
    return _result(tree, per_run, _down_lanes(tree, step, segments, ins, roots))


def up(tree, step, xs: tuple, zero):
    """Leaf-to-root sweep. ``step(acc, x) -> (contribution, out)`` on one step's lanes:
    ``acc`` the sum of its children's contributions (``zero`` where it has none: a pytree, or
    ``zero(run)`` at a run's width), ``x`` the step's slice of each input (:func:`down`); a
    root's contribution is dropped. Returns every step's ``out`` (:func:`down`)."""
    per_run, segments, ins = _inputs(tree, xs)
    if tree.chunked:
        return _result(tree, per_run, (_up_chunked(tree, step, ins[0], _initial(zero, tree, 0, per_run)),))
    zeros = [_initial(zero, tree, i, per_run) for i in range(len(segments))]
    return _result(tree, per_run, _up_lanes(tree, step, segments, ins, zeros))


def _down_chunked(tree, step, xs, root):
    L, W, S = tree.L, tree.W, tree.S
    pg = tree.parent.reshape(L, W)

    def body(buf, inp):
        x, pg_l, l = inp
        y, out = step(tree_map(lambda b: b[pg_l], buf), x)
        buf = tree_map(lambda b, v: jax.lax.dynamic_update_slice_in_dim(b, v, l * W, 0), buf, y)
        return buf, out

    init = tree_map(lambda r: jnp.broadcast_to(r, (S + 1,) + r.shape), root)
    return jax.lax.scan(body, init, (xs, pg, jnp.arange(L)))[1]


def _up_chunked(tree, step, xs, zero):
    L, W, S = tree.L, tree.W, tree.S
    table = children_table(tree.parent, S)
    if table is not None:  # the carry holds every slot's contribution, read by its parent
        kids = table.reshape(L, W, -1)

        def body_gather(buf, inp):
            x, kids_l, l = inp
            acc = tree_map(lambda b, z: z + b[kids_l].sum(1), buf, zero)
            c, out = step(acc, x)
            return tree_map(lambda b, v: jax.lax.dynamic_update_slice_in_dim(b, v, l * W, 0), buf, c), out

        init = tree_map(lambda z: jnp.zeros((S + 1,) + z.shape, z.dtype), zero)
        return jax.lax.scan(body_gather, init, (xs, kids, jnp.arange(L)), reverse=True)[1]

    pg = tree.parent.reshape(L, W)

    def body_scatter(acc, inp):
        x, pg_l, l = inp
        c, out = step(tree_map(lambda a: jax.lax.dynamic_slice_in_dim(a, l * W, W, 0), acc), x)
        return tree_map(lambda a, c: a.at[pg_l].add(c), acc, c), out  # roots into row S, never read

    init = tree_map(lambda z: jnp.broadcast_to(z, (S + 1,) + z.shape), zero)
    return jax.lax.scan(body_scatter, init, (xs, pg, jnp.arange(L)), reverse=True)[1]


def _lanes(tree):
    """Each slot's parent lane in the previous step (``W``: none), and whether it has a parent."""
    W = tree.W
    has_parent = tree.parent < tree.S
    return np.where(has_parent, tree.parent % W, W).reshape(tree.L, W), has_parent.reshape(tree.L, W)


def _scan(body, carry, xs, n, reverse=False):
    """``lax.scan`` over ``n`` steps; a one-step segment (a run whose carry may change width:
    its parents' width differs from its own) is the step itself."""
    if n > 1:
        return jax.lax.scan(body, carry, xs, reverse=reverse)
    carry, out = body(carry, tree_map(lambda x: x[0], xs))
    return carry, tree_map(lambda o: o[None], out)


def _down_lanes(tree, step, segments, xs, roots):
    """Root-to-leaf over consecutive segments ``(l0, l1)`` of the steps (one carry of a step's
    lanes, handed from segment to segment), ``xs`` and ``roots`` one entry per segment."""
    pw, _ = _lanes(tree)
    outs, carry = [], None
    for (l0, l1), x, root in zip(segments, xs, roots):
        def body(carry, inp, root=root):
            x, pw_l = inp
            yp = tree_map(lambda c, rt: jnp.concatenate([c, rt[None]], 0)[pw_l], carry, root)
            return step(yp, x)

        if carry is None:
            carry = tree_map(lambda rt: jnp.broadcast_to(rt, (tree.W,) + rt.shape), root)
        carry, out = _scan(body, carry, (x, pw[l0:l1]), l1 - l0)
        outs.append(out)
    return tuple(outs)


def _up_lanes(tree, step, segments, xs, zeros):
    """Leaf-to-root over consecutive segments (:func:`_down_lanes`), last segment first."""
    pw, hp = _lanes(tree)
    W = tree.W
    # each step's children lanes per parent lane of the step before (W: none), or None
    tables = [children_table(np.where(h, p, W), W) for p, h in zip(pw, hp)]
    if all(t is not None for t in tables):
        C = max(t.shape[1] for t in tables)
        kids = np.stack([np.pad(t, ((0, 0), (0, C - t.shape[1])), constant_values=W) for t in tables])

        def body(acc, inp):
            x, kids_l = inp
            c, out = step(acc, x)
            return tree_map(lambda c: gather_sum(c, kids_l), c), out

        per_step = kids
    else:
        def scatter(c, hp_l, pw_l):
            c = jnp.where(hp_l.reshape((W,) + (1,) * (c.ndim - 1)), c, 0.0)
            return jnp.zeros((W + 1,) + c.shape[1:], c.dtype).at[pw_l].add(c)[:W]

        def body(acc, inp):
            x, (pw_l, hp_l) = inp
            c, out = step(acc, x)
            return tree_map(lambda c: scatter(c, hp_l, pw_l), c), out

        per_step = (pw, hp)

    outs, carry = [None] * len(segments), None
    for i in reversed(range(len(segments))):
        l0, l1 = segments[i]
        if carry is None:
            carry = tree_map(lambda z: jnp.broadcast_to(z, (W,) + z.shape), zeros[i])
        steps = tree_map(lambda a: a[l0:l1], per_step)
        carry, outs[i] = _scan(body, carry, (xs[i], steps), l1 - l0, reverse=True)
    return tuple(outs)
