"""Small dense linear algebra for the per-body blocks (6x6, or 6 + modes).

XLA:CPU runs every ``dot`` as its own kernel, and the blocks here are tiny, so the time of a
sweep step is the number of kernels it launches, not its arithmetic. The products below are
written as broadcast-multiply-reduce, which XLA fuses with the elementwise work around them
(and their derivatives are again multiply-reduce): fewer kernels forward and in reverse mode.
``spd_inverse`` is Gauss-Jordan elimination (unrolled for small blocks, a loop for larger ones)
with the derivative rule of the inverse. Nothing here is a LAPACK call or a large ``dot``, so
that a loop holding the dynamics (a simulation) can be one XLA:CPU kernel whatever the number
of modes (``experiments/mode_cost.py``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def transpose(a):
    """Swap the last two axes (a batch of matrix transposes)."""
    return jnp.swapaxes(a, -1, -2)


#: above this many multiply-adds :func:`mm` sums its product over pieces of :data:`MM_CHUNK`
#: columns of ``a``. ``mm`` is never a ``dot``: one of more than
#: :data:`flexmb.perf.ONE_KERNEL_MAX_DOT` (4096) multiply-adds keeps a loop holding it (a
#: :func:`flexmb.simulate` run) from being one XLA:CPU kernel, which made a body with 11 modes
#: or more on a hinge cost two to three times as much per evaluation (issue 23, item 7). But one
#: multiply-reduce of more than about 27k multiply-adds (38 x 38 x 33 is a body with 32 modes)
#: is compiled by XLA:CPU into a loop many times slower than the same product in pieces (40-80x
#: batched, 3-6x in a loop), while the pieces are about as fast as ``jnp.matmul``
#: (``experiments/mode_cost.py``, the block kernels).
MM_CHUNK_FROM = 4096
MM_CHUNK = 8


def _multiply_reduce(a, b):
    return jnp.sum(a[..., :, None, :] * transpose(b)[..., None, :, :], axis=-1)


def mm(a, b):
    """``a @ b`` for (batches of) small matrices, ``[..., i, j] x [..., j, k]``: broadcast-
    multiply-reduce, which fuses; above :data:`MM_CHUNK_FROM` multiply-adds a sum of such
    products over :data:`MM_CHUNK` columns of ``a`` at a time. Never a ``dot``."""
    k = a.shape[-1]
    if a.shape[-2] * k * b.shape[-1] <= MM_CHUNK_FROM or k <= MM_CHUNK:
        return _multiply_reduce(a, b)
    out = _multiply_reduce(a[..., :MM_CHUNK], b[..., :MM_CHUNK, :])
    for j in range(MM_CHUNK, k, MM_CHUNK):
        out = out + _multiply_reduce(a[..., j:j + MM_CHUNK], b[..., j:j + MM_CHUNK, :])
    return out


def mv(a, x):
    """``a @ x`` for (batches of) small matrices and vectors, ``[..., i, j] x [..., j]``."""
    return jnp.sum(a * x[..., None, :], axis=-1)


def mtv(a, x):
    """``a^T @ x``, ``[..., j, i] x [..., j]``."""
    return mv(transpose(a), x)


def contract(spec, *operands):
    """``jnp.einsum(spec, *operands)`` as broadcast products and sums, for small operands
    (explicit ``->`` output, no ellipsis). XLA:CPU hands matrix-matrix ``dot``\\ s to YNNPACK,
    whose kernels a loop compiled whole cannot hold (:func:`flexmb.perf.single_kernel`), and
    runs each ``dot`` as a kernel of its own; a multiply-reduce fuses with its neighbours.

    The operands are taken left to right, each multiplied into the product so far, and an index
    is summed (over the last axis, one index at a time) as soon as no later operand and not the
    output holds it: ``klij,k,l->ij`` is ``sum_l (sum_k B_klij d_k) e_l``. One reduce over
    several axes at once (``[3, 3, m, m]`` to ``[3, 3]``) is compiled by XLA:CPU into a loop
    three to four times slower for odd ``m`` than for even, which made 9 modes cost 1.5 times 8
    inside a simulation (``experiments/mode_cost.py``); the pairwise products are also smaller."""
    inputs, out = spec.replace(" ", "").split("->")
    inputs = inputs.split(",")
    if len(inputs) != len(operands):
        raise ValueError(f"contract: {spec!r} names {len(inputs)} operands, got {len(operands)}")
    terms = []
    for sub, x in zip(inputs, operands):
        x = jnp.asarray(x)
        if len(set(sub)) != len(sub):  # a repeated index (a diagonal): leave it to einsum
            x, sub = jnp.einsum(f"{sub}->{''.join(dict.fromkeys(sub))}", x), "".join(dict.fromkeys(sub))
        terms.append((x, sub))
    prod, letters = terms[0]
    for i in range(1, len(terms) + 1):
        later = set(out).union(*(sub for _, sub in terms[i + 1:]))
        prod, letters = _multiply_sum(prod, letters, *(terms[i] if i < len(terms) else (None, "")), later, out)
    return prod


def _multiply_sum(a, la, b, lb, keep, out):
    """``a`` (indices ``la``) times ``b`` (``lb``; None: none) broadcast, summed over the
    indices not in ``keep``, last axis first; returns the product and its indices (those of the
    output first, in its order)."""
    seen = list(dict.fromkeys(la + lb))
    kept = sorted((c for c in seen if c in keep), key=lambda c: (c not in out, out.find(c), seen.index(c)))
    letters = kept + [c for c in seen if c not in keep]

    def spread(x, sub):
        order = sorted(range(len(sub)), key=lambda i: letters.index(sub[i]))
        x = jnp.transpose(x, order) if order != list(range(len(sub))) else x
        shape = [1] * len(letters)
        for c, n in zip(sorted(sub, key=letters.index), x.shape):
            shape[letters.index(c)] = n
        return x.reshape(shape)

    prod = spread(a, la) if b is None else spread(a, la) * spread(b, lb)
    for _ in range(len(letters) - len(kept)):
        prod = jnp.sum(prod, -1)
    return prod, "".join(kept)


def embed_block(x, n, diag=0.0):
    """Blocks ``x`` [k, m, m] (or vectors [k, m]) placed in the leading part of [k, n, n]
    ([k, n]), ``diag`` on the rest of the diagonal (the padded coordinates of a rigid body:
    identity where they pass through, zero where they are inert)."""
    k, m = x.shape[0], x.shape[1]
    if x.ndim == 2:
        return jnp.concatenate([x, jnp.zeros((k, n - m), x.dtype)], -1)
    rest = diag * np.diag((np.arange(n) >= m).astype(float))
    return jnp.pad(x, ((0, 0), (0, n - m), (0, n - m))) + jnp.asarray(rest, x.dtype)


def put(x, index, values):
    """``x.at[index].set(values)`` as a gather, for a static ``index`` (a tuple of integer
    arrays over the leading axes of ``x``, broadcast together, no repeats): the result reads
    each entry from ``x`` or from ``values``. XLA:CPU compiles a gather into the surrounding
    kernel, a scatter never (:func:`flexmb.perf.single_kernel`)."""
    index = tuple(np.broadcast_arrays(*(np.asarray(i) for i in index)))
    k = len(index)
    lead, rest = x.shape[:k], x.shape[k:]
    n = int(np.prod(lead))
    pos = np.ravel_multi_index(index, lead).ravel()
    table = np.arange(n)
    table[pos] = n + np.arange(pos.size)
    vals = jnp.broadcast_to(jnp.asarray(values, x.dtype), index[0].shape + rest).reshape((-1,) + rest)
    return jnp.concatenate([x.reshape((n,) + rest), vals])[table].reshape(x.shape)


def interleave(parts, indices):
    """Rows of ``parts`` (arrays whose rows belong to the static slot lists ``indices``, which
    together cover ``0..S-1`` once) back in slot order ``[S, ...]``."""
    order = np.argsort(np.concatenate(indices))
    return jnp.concatenate(parts)[order]


#: rows from which :func:`spd_inverse` is the symmetric sweep in a loop (:func:`_sweep_inverse`)
#: instead of the unrolled closed form (faster below, and its compile time grows with the
#: rows; the sweep's does not). These blocks used to go to LAPACK's Cholesky: a custom call,
#: and a loop holding one (a :func:`flexmb.simulate` run) is never one XLA:CPU kernel, which
#: made a body with 9 modes or more on a hinge cost four times as much per evaluation (issue
#: 23, item 7; ``experiments/mode_cost.py``).
SWEEP_FROM = 10


@jax.custom_jvp
def spd_inverse(A):
    """Inverse of a batch of small symmetric positive definite matrices ``[..., n, n]`` in XLA
    (no pivoting is needed for SPD): below :data:`SWEEP_FROM` rows in closed form (adjugates up
    to 3x3, block Schur complements above), plain elementwise ops that XLA fuses; from
    :data:`SWEEP_FROM` rows on (flexible bodies' blocks) the symmetric sweep, ``n`` steps of a
    ``fori_loop``. No LAPACK call, scatter or ``dot``: a loop around it (a simulation's) can be
    one XLA:CPU kernel, and the cost grows smoothly with ``n``. ``A`` is taken as symmetric
    (the sweep reads its columns only). Accuracy on ill-conditioned blocks: the sweep's error is
    LAPACK's (about ``0.1 cond(A) eps``), the closed form's up to about ``2e3 cond(A) eps``
    (tests/test_linalg.py).

    Derivative by its rule, ``d(A^{-1}) = -A^{-1} dA A^{-1}`` (two products, also when
    transposed for reverse mode), not by differentiating the elimination step by step."""
    if A.shape[-1] >= SWEEP_FROM:
        return _sweep_inverse(A)
    return _block_inverse(A)


def _sweep_inverse(A):
    """Inverse of SPD blocks ``[..., n, n]`` by the symmetric sweep operator (Gauss-Jordan
    elimination in place, pivots in order; Goodnight 1979): sweeping pivot ``k`` of ``A`` with
    ``d = A_kk``, ``c = A[:, k]`` gives ``A_ij - c_i c_j / d`` off row and column ``k``,
    ``c_i / d`` on them and ``-1 / d`` on the diagonal; sweeping every pivot gives ``-A^{-1}``.
    The pivots are the diagonals of successive Schur complements, positive for SPD ``A``. One
    ``fori_loop`` of ``n`` steps, each a rank-one update of the block (``n^3`` multiply-adds in
    all), with the pivot's row and column read by dynamic index and written by ``where``: no
    scatter, and the loop body is small enough for XLA:CPU to compile the loop as one kernel."""
    n = A.shape[-1]
    io = jnp.arange(n)

    def sweep(k, A):
        e = io == k
        c = jax.lax.dynamic_index_in_dim(A, k, -1, keepdims=False)  # column k (= row k)
        d = jax.lax.dynamic_index_in_dim(c, k, -1, keepdims=True)
        g = c / d
        h = jnp.where(e, -1.0 / d, g)  # the new row and column k
        rest = A - c[..., :, None] * g[..., None, :]
        return jnp.where(e[:, None], h[..., None, :], jnp.where(e[None, :], h[..., :, None], rest))

    return -jax.lax.fori_loop(0, n, sweep, A)


def _block_inverse(A):
    """Inverse of small SPD blocks in closed form: adjugates up to 3x3, and above by the
    2x2 block (Schur complement) formula on a leading block of at most 3 rows."""
    n = A.shape[-1]
    if n == 1:
        return 1.0 / A
    if n == 2:
        a, b, c, d = A[..., 0, 0], A[..., 0, 1], A[..., 1, 0], A[..., 1, 1]
        det = a * d - b * c
        return jnp.stack([jnp.stack([d, -b], -1), jnp.stack([-c, a], -1)], -2) / det[..., None, None]
    if n == 3:
        c0, c1, c2 = A[..., :, 0], A[..., :, 1], A[..., :, 2]
        r = jnp.stack([jnp.cross(c1, c2), jnp.cross(c2, c0), jnp.cross(c0, c1)], -2)
        return r / jnp.sum(c0 * r[..., 0, :], -1)[..., None, None]
    k = min(3, n // 2)
    a, b, d = A[..., :k, :k], A[..., :k, k:], A[..., k:, k:]
    ai = _block_inverse(a)
    aib = mm(ai, b)                                  # a^{-1} b
    si = _block_inverse(d - mm(transpose(b), aib))   # (d - b^T a^{-1} b)^{-1}
    top_right = -mm(aib, si)
    top_left = ai - mm(top_right, transpose(aib))
    return jnp.concatenate([jnp.concatenate([top_left, top_right], -1),
                            jnp.concatenate([transpose(top_right), si], -1)], -2)


@spd_inverse.defjvp
def _spd_inverse_jvp(primals, tangents):
    (A,), (dA,) = primals, tangents
    X = spd_inverse(A)
    return X, -mm(mm(X, dA), X)
