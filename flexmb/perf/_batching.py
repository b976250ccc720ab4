"""Batches processed a cache-sized chunk at a time (design note: flexmb/perf/README.md).

Under ``jax.vmap`` every array of the order-N dynamics gains a batch axis, and a level sweep
carries the whole batch through each step: a batch of 1024 states of the 32-link chain moves
~9 MB per stacked ``[L, B, 6, 6]`` array, several times the per-core L2 cache, and past a batch
of a few hundred the per-state time grows. :func:`chunked` gives a function a batching rule
(``jax.custom_batching.custom_vmap``) that maps over the batch in chunks of :func:`chunk_size`
states (``lax.map`` over chunks, ``vmap`` within one); the result is the same as plain
``vmap``'s, state by state. The rigid path (no scatters, closed-form inverses) runs best in
small chunks, flexible scenes in large ones (:data:`RIGID_SLOT_STATES`, :data:`SLOT_STATES`).

Only the primal is chunked: derivatives go through their own rules (forward-mode tangents of a
batch are vmapped whole), and ``custom_vmap`` itself is never differentiated in reverse mode.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import width_weight

#: slot-states per chunk (a 6-wide slot of one state counts 1, an n-wide one (n/6)^2,
#: :func:`flexmb.model.width_weight`) in scenes with flexible bodies
SLOT_STATES = 8192
#: the same for rigid scenes
RIGID_SLOT_STATES = 512
MIN_CHUNK, MAX_CHUNK = 4, 1024


def chunk_size(model) -> int:
    """States per chunk for a model whose slots have block widths ``w`` (6, or ``6 + n_modes``
    in runs of steps with flexible bodies, :mod:`flexmb.model._layout`): the power of two
    nearest below ``SLOT_STATES / sum_slots (w/6)^2`` (``RIGID_SLOT_STATES`` for rigid scenes),
    within ``[MIN_CHUNK, MAX_CHUNK]``."""
    tree = model.topo.tree
    weight = width_weight(tree.runs, tree.W)
    budget = SLOT_STATES if model.topo.flex.n_modes else RIGID_SLOT_STATES
    c = 2 ** int(np.floor(np.log2(max(budget / weight, 1.0))))
    return int(min(max(c, MIN_CHUNK), MAX_CHUNK))


def chunked(fun, size: int):
    """``fun(args)`` (one pytree argument, arrays and static leaves) that, under ``vmap``,
    evaluates ``vmap(fun)`` on at most ``size`` states at a time. A batch that does not fill
    its last chunk is padded with copies of its last state, whose results are dropped."""
    def call(args):
        dyn, static = eqx.partition(args, eqx.is_array)
        treedef = jax.tree.structure(dyn)

        @jax.custom_batching.custom_vmap
        def f(dyn):
            return fun(eqx.combine(dyn, static))

        @f.def_vmap
        def rule(axis_size, in_batched, dyn):
            leaves = treedef.flatten_up_to(dyn)
            idx = [i for i, b in enumerate(treedef.flatten_up_to(in_batched[0])) if b]

            def at(xs):  # one state: the batched leaves replaced by their slices
                ls = list(leaves)
                for i, x in zip(idx, xs):
                    ls[i] = x
                return fun(eqx.combine(jax.tree.unflatten(treedef, ls), static))

            xs = [leaves[i] for i in idx]
            if axis_size <= size:
                out = jax.vmap(at)(xs)
            else:
                n = -(-axis_size // size)
                pad = n * size - axis_size
                if pad:
                    xs = [jnp.concatenate([x, jnp.repeat(x[-1:], pad, 0)], 0) for x in xs]
                out = jax.lax.map(jax.vmap(at), [x.reshape((n, size) + x.shape[1:]) for x in xs])
                out = jax.tree.map(lambda x: x.reshape((n * size,) + x.shape[2:])[:axis_size], out)
            return out, jax.tree.map(lambda _: True, out)

        return f(dyn)
    return call


def vmap_or_call(fun, in_axes, size: int):
    """``jax.vmap(fun, in_axes)`` over a batch of ``size`` (``in_axes`` a tuple of 0 or None per
    argument); for ``size == 1``, ``fun`` itself on the lone element, the batch axis put back on
    its results. The numbers are the same and the trace is smaller: JAX batches a
    ``while_loop`` (a solve) by batching its body again until the batched part of its carry
    stops changing, so a batch of one around a ``jax.jacfwd`` (itself a ``vmap``) of a solve
    nearly doubled the trace (an identification program: 31 s against 17 s)."""
    if size != 1:
        return jax.vmap(fun, in_axes=in_axes)
    if any(ax not in (0, None) for ax in in_axes):
        raise ValueError(f"vmap_or_call: in_axes must be 0 or None, got {in_axes}")

    def one(*args):
        args = [a if ax is None else jax.tree.map(lambda x: x[0], a) for a, ax in zip(args, in_axes)]
        return jax.tree.map(lambda x: x[None], fun(*args))

    return one
