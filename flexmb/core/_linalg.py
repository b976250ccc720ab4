"""Small dense linear algebra for the per-body blocks (6x6, or 6 + modes).

XLA:CPU runs every ``dot`` as its own kernel, and the blocks here are tiny, so the time of a
sweep step is the number of kernels it launches, not its arithmetic. The products below are
written as broadcast-multiply-reduce, which XLA fuses with the elementwise work around them
(and their derivatives are again multiply-reduce): fewer kernels forward and in reverse mode.
``spd_inverse`` is unrolled Gauss-Jordan elimination with the derivative rule of the inverse.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..perf import ONE_KERNEL_MAX_DOT


def transpose(a):
    """Swap the last two axes (a batch of matrix transposes)."""
    return jnp.swapaxes(a, -1, -2)


#: above this many multiply-adds per product :func:`mm` is a ``dot``: a multiply-reduce of
#: large blocks (a body with tens of modes) is many times slower than ``jnp.matmul``, while
#: small ones are as fast and fuse. The same bound above which a ``dot`` keeps a call from
#: being one kernel (such blocks take LAPACK's Cholesky anyway).
MM_DOT_FROM = ONE_KERNEL_MAX_DOT


def mm(a, b):
    """``a @ b`` for (batches of) small matrices, ``[..., i, j] x [..., j, k]``: broadcast-
    multiply-reduce, which fuses, up to :data:`MM_DOT_FROM` multiply-adds, a ``dot`` above."""
    if a.shape[-2] * a.shape[-1] * b.shape[-1] > MM_DOT_FROM:
        return jnp.matmul(a, b)
    return jnp.sum(a[..., :, None, :] * transpose(b)[..., None, :, :], axis=-1)


def mv(a, x):
    """``a @ x`` for (batches of) small matrices and vectors, ``[..., i, j] x [..., j]``."""
    return jnp.sum(a * x[..., None, :], axis=-1)


def mtv(a, x):
    """``a^T @ x``, ``[..., j, i] x [..., j]``."""
    return mv(transpose(a), x)


def contract(spec, *operands):
    """``jnp.einsum(spec, *operands)`` as one broadcast product and a sum, for small operands
    (explicit ``->`` output, no ellipsis). XLA:CPU hands matrix-matrix ``dot``\\ s to YNNPACK,
    whose kernels a loop compiled whole cannot hold (:func:`flexmb.perf.single_kernel`), and
    runs each ``dot`` as a kernel of its own; a multiply-reduce fuses with its neighbours."""
    inputs, out = spec.replace(" ", "").split("->")
    inputs = inputs.split(",")
    if len(inputs) != len(operands):
        raise ValueError(f"contract: {spec!r} names {len(inputs)} operands, got {len(operands)}")
    letters = sorted(set("".join(inputs)), key=lambda c: (c not in out, out.find(c), c))
    prod = None
    for sub, x in zip(inputs, operands):
        x = jnp.asarray(x)
        if len(set(sub)) != len(sub):  # a repeated index (a diagonal): leave it to einsum
            x, sub = jnp.einsum(f"{sub}->{''.join(dict.fromkeys(sub))}", x), "".join(dict.fromkeys(sub))
        order = sorted(range(len(sub)), key=lambda i: letters.index(sub[i]))
        x = jnp.transpose(x, order) if order != list(range(len(sub))) else x
        shape = [1] * len(letters)
        for c, n in zip(sorted(sub, key=letters.index), x.shape):
            shape[letters.index(c)] = n
        x = x.reshape(shape)
        prod = x if prod is None else prod * x
    summed = tuple(range(len(out), len(letters)))
    return jnp.sum(prod, axis=summed) if summed else prod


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


CHOLESKY_FROM = 10


@jax.custom_jvp
def spd_inverse(A):
    """Inverse of a batch of small symmetric positive definite matrices in closed form
    (adjugates up to 3x3, block Schur complements above: no pivoting is needed for SPD).
    Plain elementwise ops that XLA fuses, instead of a LAPACK call per scan step. From
    ``CHOLESKY_FROM`` rows on (flexible bodies' blocks) LAPACK's Cholesky is faster than the
    unrolled elimination and is used instead.

    Derivative by its rule, ``d(A^{-1}) = -A^{-1} dA A^{-1}`` (two products, also when
    transposed for reverse mode), not by differentiating the elimination step by step."""
    n = A.shape[-1]
    eye = jnp.eye(n, dtype=A.dtype)
    if n >= CHOLESKY_FROM:
        return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(A), jnp.broadcast_to(eye, A.shape))
    return _block_inverse(A)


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
