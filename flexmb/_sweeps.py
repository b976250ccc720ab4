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
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

tree_map = jax.tree_util.tree_map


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
        pw, _ = _lanes(topo)

        def body(carry, inp):
            x, pw_l = inp
            yp = tree_map(lambda c, r: jnp.concatenate([c, r[None]], 0)[pw_l], carry, root)
            return step(yp, x)

        init = tree_map(lambda r: jnp.broadcast_to(r, (W,) + r.shape), root)
        return jax.lax.scan(body, init, (xs, pw))[1]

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
        pw, hp = _lanes(topo)

        def to_parents(c, hp_l, pw_l):
            c = jnp.where(hp_l.reshape((W,) + (1,) * (c.ndim - 1)), c, 0.0)
            return jnp.zeros((W + 1,) + c.shape[1:], c.dtype).at[pw_l].add(c)[:W]

        def body(acc, inp):
            x, pw_l, hp_l = inp
            c, out = step(acc, x)
            return tree_map(lambda c: to_parents(c, hp_l, pw_l), c), out

        init = tree_map(lambda z: jnp.broadcast_to(z, (W,) + z.shape), zero)
        return jax.lax.scan(body, init, (xs, pw, hp), reverse=True)[1]

    pg = topo.parent.reshape(L, W)

    def body_chunked(acc, inp):
        x, pg_l, l = inp
        c, out = step(tree_map(lambda a: jax.lax.dynamic_slice_in_dim(a, l * W, W, 0), acc), x)
        return tree_map(lambda a, c: a.at[pg_l].add(c), acc, c), out  # roots into row S, never read

    init = tree_map(lambda z: jnp.broadcast_to(z, (S + 1,) + z.shape), zero)
    return jax.lax.scan(body_chunked, init, (xs, pg, jnp.arange(L)), reverse=True)[1]
