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


def transpose(a):
    """Swap the last two axes (a batch of matrix transposes)."""
    return jnp.swapaxes(a, -1, -2)


def mm(a, b):
    """``a @ b`` for (batches of) small matrices, ``[..., i, j] x [..., j, k]``."""
    return jnp.sum(a[..., :, None, :] * transpose(b)[..., None, :, :], axis=-1)


def mv(a, x):
    """``a @ x`` for (batches of) small matrices and vectors, ``[..., i, j] x [..., j]``."""
    return jnp.sum(a * x[..., None, :], axis=-1)


def mtv(a, x):
    """``a^T @ x``, ``[..., j, i] x [..., j]``."""
    return mv(transpose(a), x)


def embed_block(x, n, diag=0.0):
    """Blocks ``x`` [k, m, m] (or vectors [k, m]) placed in the leading part of [k, n, n]
    ([k, n]), ``diag`` on the rest of the diagonal (the padded coordinates of a rigid body:
    identity where they pass through, zero where they are inert)."""
    k, m = x.shape[0], x.shape[1]
    if x.ndim == 2:
        return jnp.concatenate([x, jnp.zeros((k, n - m), x.dtype)], -1)
    rest = diag * jnp.eye(n, dtype=x.dtype).at[:m, :m].set(0.0)
    return jnp.zeros((k, n, n), x.dtype).at[:, :m, :m].set(x) + rest


def interleave(parts, indices):
    """Rows of ``parts`` (arrays whose rows belong to the static slot lists ``indices``, which
    together cover ``0..S-1`` once) back in slot order ``[S, ...]``."""
    order = np.argsort(np.concatenate(indices))
    return jnp.concatenate(parts)[order]


CHOLESKY_FROM = 10


@jax.custom_jvp
def spd_inverse(A):
    """Inverse of a batch of small symmetric positive definite matrices by unrolled
    Gauss-Jordan elimination (no pivoting is needed for SPD). Plain elementwise ops that XLA
    fuses, instead of a LAPACK call per scan step. From ``CHOLESKY_FROM`` rows on (flexible
    bodies' blocks) LAPACK's Cholesky measured faster than the unrolled elimination and is
    used instead (a 16-body chain with two 8-mode beams, 14x14 blocks: 1.43 -> 0.98 ms).

    Derivative by its rule, ``d(A^{-1}) = -A^{-1} dA A^{-1}`` (two products, also when
    transposed for reverse mode), not by differentiating the elimination step by step."""
    n = A.shape[-1]
    eye = jnp.eye(n, dtype=A.dtype)
    if n >= CHOLESKY_FROM:
        return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(A), jnp.broadcast_to(eye, A.shape))
    M = jnp.concatenate([A, jnp.broadcast_to(eye, A.shape)], -1)
    rows = jnp.arange(n)[:, None]
    for k in range(n):
        piv = M[..., k:k + 1, :] / M[..., k:k + 1, k:k + 1]
        M = jnp.where(rows == k, piv, M - M[..., :, k:k + 1] * piv)
    return M[..., n:]


@spd_inverse.defjvp
def _spd_inverse_jvp(primals, tangents):
    (A,), (dA,) = primals, tangents
    X = spd_inverse(A)
    return X, -mm(mm(X, dA), X)
