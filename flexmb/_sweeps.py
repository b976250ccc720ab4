"""Tree sweeps over the level-ordered slots (FORMULATION §1): ``lax.scan`` over the steps of the
layout ``[L, W]``, ``vmap`` (array ops) within a step.

* :func:`down` (root to leaf): each step's values from its parents' values.
* :func:`up` (leaf to root): each step's contributions summed into its parents'
  accumulators, which the parents' step then reads.

Two carries, chosen at compile time by the layout (``topo.chunked``):

* one step per tree level (every parent in the previous step): the carry is one step's values
  ``[W, ...]`` and a parent is found by its lane;
* chunked levels (levels wider than the chunk width cut into several steps, so that a wide
  tree is not padded to its widest level everywhere): a parent may be several steps back, so
  the carry holds every slot ``[S + 1, ...]`` (row ``S``: the inertial frame), read and written
  by slot index. Chunking is only chosen for wide trees, whose steps are few; a chain always
  has one step per level.

:func:`down_runs` and :func:`up_runs` sweep arrays stored per run of steps of one block width
(:mod:`flexmb._runs`): one scan per run, the carry handed from run to run (it changes width at
a boundary, where it is the parents' width by construction).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

tree_map = jax.tree_util.tree_map


#: Child sums are gathers (each parent reads its children's rows, padded to the most children
#: any parent has) while that padding stays cheap, scatter-adds beyond. XLA:CPU compiles a
#: small loop, or a whole small call, as one kernel only if it holds no scatter.
MAX_GATHER_CHILDREN = 16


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


def gather_sum(x, table):
    """``out[p] = sum_k x[table[p, k]]``, entries ``len(x)`` reading a zero row."""
    return jnp.concatenate([x, jnp.zeros((1,) + x.shape[1:], x.dtype)], 0)[table].sum(1)


def _lanes(topo):
    """Each slot's parent lane in the previous step (``W``: none), and whether it has a parent."""
    W = topo.W
    has_parent = topo.parent < topo.S
    return np.where(has_parent, topo.parent % W, W).reshape(topo.L, W), has_parent.reshape(topo.L, W)


def down(topo, step, xs, root):
    """Root-to-leaf sweep. ``step(yp, x) -> (y, out)`` on one step's lanes: ``yp`` the parents'
    ``y`` (``root``, one entry, for bodies on the inertial frame), ``x`` the step's slice of
    ``xs`` (pytree of ``[L, W, ...]``). Returns the ``out`` of every step, ``[L, W, ...]``."""
    L, W, S = topo.L, topo.W, topo.S
    if not topo.chunked:
        return _down_lanes(topo, step, ((0, L),), (xs,), (root,))[0]

    pg = topo.parent.reshape(L, W)

    def body_chunked(buf, inp):
        x, pg_l, l = inp
        y, out = step(tree_map(lambda b: b[pg_l], buf), x)
        buf = tree_map(lambda b, v: jax.lax.dynamic_update_slice_in_dim(b, v, l * W, 0), buf, y)
        return buf, out

    init = tree_map(lambda r: jnp.broadcast_to(r, (S + 1,) + r.shape), root)
    return jax.lax.scan(body_chunked, init, (xs, pg, jnp.arange(L)))[1]


def up(topo, step, xs, zero):
    """Leaf-to-root sweep. ``step(acc, x) -> (contribution, out)`` on one step's lanes: ``acc``
    the sum of its children's contributions (``zero``, a pytree, where it has none), ``x`` the
    step's slice of ``xs``; a root's contribution is dropped. Returns the ``out`` of every step."""
    L, W, S = topo.L, topo.W, topo.S
    if not topo.chunked:
        return _up_lanes(topo, step, ((0, L),), (xs,), (zero,))[0]

    table = children_table(topo.parent, S)
    if table is not None:  # the carry holds every slot's contribution, read by its parent
        kids = table.reshape(L, W, -1)

        def body_gather(buf, inp):
            x, kids_l, l = inp
            acc = tree_map(lambda b, z: z + b[kids_l].sum(1), buf, zero)
            c, out = step(acc, x)
            return tree_map(lambda b, v: jax.lax.dynamic_update_slice_in_dim(b, v, l * W, 0), buf, c), out

        init = tree_map(lambda z: jnp.zeros((S + 1,) + z.shape, z.dtype), zero)
        return jax.lax.scan(body_gather, init, (xs, kids, jnp.arange(L)), reverse=True)[1]

    pg = topo.parent.reshape(L, W)

    def body_chunked(acc, inp):
        x, pg_l, l = inp
        c, out = step(tree_map(lambda a: jax.lax.dynamic_slice_in_dim(a, l * W, W, 0), acc), x)
        return tree_map(lambda a, c: a.at[pg_l].add(c), acc, c), out  # roots into row S, never read

    init = tree_map(lambda z: jnp.broadcast_to(z, (S + 1,) + z.shape), zero)
    return jax.lax.scan(body_chunked, init, (xs, pg, jnp.arange(L)), reverse=True)[1]


def _scan(body, carry, xs, n, reverse=False):
    """``lax.scan`` over ``n`` steps; a one-step segment (a run whose carry may change width:
    its parents' width differs from its own) is the step itself."""
    if n > 1:
        return jax.lax.scan(body, carry, xs, reverse=reverse)
    carry, out = body(carry, tree_map(lambda x: x[0], xs))
    return carry, tree_map(lambda o: o[None], out)


def _down_lanes(topo, step, segments, xs, roots):
    """Root-to-leaf over consecutive segments ``(l0, l1)`` of the steps (one carry of a step's
    lanes, handed from segment to segment), ``xs`` and ``roots`` one entry per segment."""
    pw, _ = _lanes(topo)
    outs, carry = [], None
    for (l0, l1), x, root in zip(segments, xs, roots):
        def body(carry, inp, root=root):
            x, pw_l = inp
            yp = tree_map(lambda c, rt: jnp.concatenate([c, rt[None]], 0)[pw_l], carry, root)
            return step(yp, x)

        if carry is None:
            carry = tree_map(lambda rt: jnp.broadcast_to(rt, (topo.W,) + rt.shape), root)
        carry, out = _scan(body, carry, (x, pw[l0:l1]), l1 - l0)
        outs.append(out)
    return tuple(outs)


def _up_lanes(topo, step, segments, xs, zeros):
    """Leaf-to-root over consecutive segments (:func:`_down_lanes`), last segment first."""
    pw, hp = _lanes(topo)
    W = topo.W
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
        def to_parents(c, hp_l, pw_l):
            c = jnp.where(hp_l.reshape((W,) + (1,) * (c.ndim - 1)), c, 0.0)
            return jnp.zeros((W + 1,) + c.shape[1:], c.dtype).at[pw_l].add(c)[:W]

        def body(acc, inp):
            x, (pw_l, hp_l) = inp
            c, out = step(acc, x)
            return tree_map(lambda c: to_parents(c, hp_l, pw_l), c), out

        per_step = (pw, hp)

    outs, carry = [None] * len(segments), None
    for i in reversed(range(len(segments))):
        l0, l1 = segments[i]
        if carry is None:
            carry = tree_map(lambda z: jnp.broadcast_to(z, (W,) + z.shape), zeros[i])
        steps = tree_map(lambda a: a[l0:l1], per_step)
        carry, outs[i] = _scan(body, carry, (xs[i], steps), l1 - l0, reverse=True)
    return tuple(outs)


def down_runs(topo, step, xs, roots):
    """:func:`down` over per-run inputs: ``xs`` and ``roots`` one entry per run of
    ``topo.runs`` (``roots``: the value of a missing parent at that run's parent width).
    Returns the ``out`` of every run's steps, per run."""
    if topo.chunked:
        return (down(topo, step, xs[0], roots[0]),)
    return _down_lanes(topo, step, tuple((r.l0, r.l1) for r in topo.runs), xs, roots)


def up_runs(topo, step, xs, zeros):
    """:func:`up` over per-run inputs: ``xs`` and ``zeros`` (a childless body's accumulator at
    that run's width) one entry per run of ``topo.runs``. Returns the ``out`` of every run's
    steps, per run."""
    if topo.chunked:
        return (up(topo, step, xs[0], zeros[0]),)
    return _up_lanes(topo, step, tuple((r.l0, r.l1) for r in topo.runs), xs, zeros)
