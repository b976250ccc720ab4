"""The order-N elimination by level (docs/formulation.md §5; Eqs. 24-28), and the cut-joint
multipliers on top of it (§6; Eq. 29).

Write ``qddot_j = E_j u_j + a_j``: ``E_j`` selects body ``j``'s ``f_j`` free coordinates (joint
and modal), ``a_j`` the constrained ones' accelerations. Once a body's descendants are
eliminated, its row is ``Mhat_j qtddot_j - bhat_j = G_j^T C_j Lambda_j`` with

    Mhat_j = M^t_j + sum_c R^n_c^T P_c R^n_c,      bhat_j = z_j + sum_c R^n_c^T (f_c - P_c R_c a_c),
    U_j = Mhat_j R_j E_j,   D_j = E_j^T R_j^T U_j  (f_j x f_j),   P_j = Mhat_j - U_j D_j^{-1} U_j^T,
    f_j = bhat_j - U_j D_j^{-1} E_j^T R_j^T bhat_j,

because the free rows of ``R_j^T (Mhat_j qtddot_j - bhat_j)`` carry no multiplier. ``P_j`` is
the Schur complement of the body's free coordinates, folded into its parent (a sibling group's
block is never formed: no fill, O(N) work in O(depth) sequential steps). Root to leaf, with
``v_j = R_j a_j + R^n_j qtddot_p``,

    u_j = D_j^{-1} (E_j^T R_j^T bhat_j - U_j^T v_j),    qtddot_j = R_j E_j u_j + v_j,
    C_j Lambda_j = R_j^T (Mhat_j qtddot_j - bhat_j)   (one product per body, no further sweep).

This is the paper's elimination of the multipliers taken on the complementary subspace: the
per-body system is the ``f_j x f_j`` block of the free coordinates (one for a hinge). The
factors (``Mhat``, ``U``, ``D^{-1}``, ``P``) do not depend on the right-hand sides, so they are
computed once (:func:`factor`) and reused by every solve (:func:`sweep`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _loops, _tree
from ._forces import Terms
from ._linalg import mm, spd_inverse, transpose


def _column_of_free(topo) -> np.ndarray:
    """``[S, ndof]``: for each column of a slot's coordinates, its index among that slot's free
    coordinates (``free_columns``), or the number of those columns (a zero row) if it is not
    free; the inverse of ``free_columns``, so that scattering back is a gather."""
    idx, valid = topo.state.free_columns
    out = np.full((topo.tree.S, topo.state.ndof), idx.shape[1], int)
    s, k = np.nonzero(valid)
    out[s, idx[s, k]] = k
    return out


def _free_columns(topo, dtype):
    """Blocks ``[f]`` of each slot's free coordinates (column indices) and which are real."""
    idx, valid = topo.state.free_columns
    return _tree.split(topo.tree, jnp.asarray(idx), "f"), _tree.split(topo.tree, jnp.asarray(valid, dtype), "f")


def free_basis(topo, R: _tree.Blocks) -> _tree.Blocks:
    """``R_j E_j`` ``[w, f]``: the columns of ``R_j`` of body ``j``'s free coordinates (``f``
    the most any body of the run has, zero columns pad the rest)."""
    cols, used = _free_columns(topo, R.dtype)
    return R.map(lambda Rr, i, v: jnp.take_along_axis(Rr, i[:, None, :], -1) * v[:, None, :], cols, used)


class Factors(eqx.Module):
    """Per-body factors of the elimination (they depend on ``M^t``, ``R``, ``R^n`` and the free
    coordinates only, not on the right-hand sides): the articulated ``Mhat`` (w, w),
    ``D^{-1}`` (f, f), ``U D^{-1}`` (w, f) with ``U = Mhat R E``, and ``P = Mhat - U D^{-1} U^T``."""

    Mhat: jax.Array
    Dinv: jax.Array
    UD: jax.Array
    P: jax.Array


def _articulate(Mt_l, RE_l, used, Kc) -> Factors:
    """One step's factors (module docstring); ``D = E^T R^T Mhat R E``, identity on the padded
    free columns (``used`` [W, f]: the real ones)."""
    f = RE_l.shape[-1]
    Mhat = Mt_l + Kc
    U = mm(Mhat, RE_l)
    D = mm(transpose(RE_l), U) + (1.0 - used)[:, :, None] * jnp.eye(f, dtype=Mt_l.dtype)
    Dinv = spd_inverse(D) * (used[:, :, None] * used[:, None, :])
    UD = mm(U, Dinv)
    return Factors(Mhat, Dinv, UD, Mhat - mm(UD, transpose(U)))


def _back_step(RE_l, fac: Factors, Rn_l, Z_l, Ra_l, sc):
    """One step of the leaf-to-root sweep of the right-hand sides: ``bhat``, its free part
    ``w = E^T R^T bhat`` and the contribution ``R^n^T (f - P R a)`` to the parents'."""
    bhat = Z_l + sc
    w = mm(transpose(RE_l), bhat)
    f = bhat - mm(fac.UD, w)
    return (bhat, w), mm(transpose(Rn_l), f if Ra_l is None else f - mm(fac.P, Ra_l))


def factor(topo, Mt, RE, Rn, Z=None, Ra=None) -> _tree.Blocks:
    """Leaf-to-root factorisation (module docstring): ``Mhat_j``, ``D_j^{-1}``, ``P_j`` body by
    body, each body's ``R^n^T P R^n`` folded into its parent's. Given right-hand sides ``Z``,
    ``Ra`` [S, ndof, k] (:func:`sweep`) the same sweep also accumulates their ``bhat`` and
    ``w``: returns blocks of ``(factors, (bhat, w))``, else of factors."""
    rhs = Z is not None

    def step(acc, x):
        Kc, sc = acc
        Mt_l, RE_l, used_l, Rn_l, Z_l, Ra_l = x
        fac = _articulate(Mt_l, RE_l, used_l, Kc)
        Kup = mm(transpose(Rn_l), mm(fac.P, Rn_l))
        if not rhs:
            return (Kup, sc), fac
        bw, up = _back_step(RE_l, fac, Rn_l, Z_l, Ra_l, sc)
        return (Kup, up), (fac, bw)

    dtype = Mt.dtype
    tree = topo.tree
    used = _free_columns(topo, dtype)[1]
    k = Z.shape[-1] if rhs else 0
    zero = lambda r: (jnp.zeros((r.w, r.w), dtype), jnp.zeros((r.w, k), dtype))  # noqa: E731
    rhs_blocks = lambda X: None if X is None else _tree.split(tree, X, "w", None)  # noqa: E731
    return _tree.up(tree, step, (Mt, RE, used, Rn, rhs_blocks(Z), rhs_blocks(Ra)), zero)


def sweep(topo, fac: _tree.Blocks, RE, Rn, Z, Ra, bw=None):
    """The two sweeps of the elimination for right-hand sides ``Z`` (q^t-space forces) and
    ``Ra = R a`` (the constrained coordinates' accelerations in q^t space; ``None``: zero),
    both [S, ndof, k]: ``bhat`` and ``w = E^T R^T bhat`` leaf to root (unless given as ``bw``:
    :func:`factor` with the right-hand sides), then ``u`` and ``q^t``-ddot root to leaf.
    Linear in ``(Z, Ra)``. Returns blocks of ``u`` [f, k], ``q^t``-ddot and ``bhat`` [w, k]."""
    tree = topo.tree
    k, dtype = Z.shape[-1], Z.dtype
    Ras = None if Ra is None else _tree.split(tree, Ra, "w", None)

    def back(sc, x):
        bw, up = _back_step(*x, sc)
        return up, bw

    if bw is None:
        bw = _tree.up(tree, back, (RE, fac, Rn, _tree.split(tree, Z, "w", None), Ras),
                      lambda r: jnp.zeros((r.w, k), dtype))

    def fwd(ap, x):
        RE_l, fac_l, Rn_l, Ra_l, (_, w_l) = x
        v = mm(Rn_l, ap) if Ra_l is None else Ra_l + mm(Rn_l, ap)
        u = mm(fac_l.Dinv, w_l) - mm(transpose(fac_l.UD), v)  # D^{-1} U^T = (U D^{-1})^T
        a = mm(RE_l, u) + v
        return a, (u, a)

    ua = _tree.down(tree, fwd, (RE, fac, Rn, Ras, bw), lambda r: jnp.zeros((r.wp, k), dtype))
    return ua.map(lambda x: x[0]), ua.map(lambda x: x[1]), bw.map(lambda x: x[0])


def tree_solve(topo, tm: Terms, Z, a_c, fac=None):
    """Tree forward dynamics for ``k`` right-hand sides at once: q^t-space forces ``Z``
    [S, ndof, k] and constrained-coordinate accelerations ``a_c`` [S, ndof, k] (zero off the
    constrained coordinates, ``None`` for zero; ``fac``: the elimination's factors, computed
    here if not given). Returns ``qddot``, ``J qddot`` and the tree multipliers ``Lambda = C^T
    R^T (Mhat qtddot - bhat)``, each [S, ndof, k], and the factors (for further solves)."""
    R, Rn = tm.kin.R, tm.kin.Rn
    n = Z.shape[1]
    RE = free_basis(topo, R)
    m = jnp.asarray(topo.state.constrained, Z.dtype)[..., None]
    if a_c is not None:
        a_c = m * a_c
    Ra = None if a_c is None else R.mv(a_c)
    bw = None
    if fac is None:  # factorise and sweep the right-hand sides up in one pass
        out = factor(topo, tm.Mt, RE, Rn, Z, Ra)
        fac, bw = out.map(lambda o: o[0]), out.map(lambda o: o[1])
    u, qtdd, bhat = sweep(topo, fac, RE, Rn, Z, Ra, bw)
    res = R.map(lambda Rr, f, a, b: mm(transpose(Rr), mm(f.Mhat, a) - b), fac, qtdd, bhat)
    u = u.full(topo.state.free_columns[0].shape[1], None)
    qdd = jnp.take_along_axis(jnp.concatenate([u, jnp.zeros_like(u[:, :1])], 1),
                              jnp.asarray(_column_of_free(topo))[..., None], 1)
    if a_c is not None:
        qdd = qdd + a_c
    return qdd, qtdd.full(n, None), m * res.full(n, None), fac


def cut_solve(model, tm: Terms, qdd_p):
    """Tree + cut-joint multipliers (Eq. 29, :mod:`._loops`): solve the tree for the applied
    loads and for each cut row's unit force, then ``A Lambda^c = b`` with ``A = G_t (J qddot_k)``
    and ``b = -bias - 2 alpha gdot - beta^2 g - G_t (J qddot_0)``. Returns ``qddot``,
    ``Lambda`` [S, ndof] and the cut multipliers ``[r]``."""
    topo = model.topo
    ct = _loops.cut_terms(model, tm.kin)
    Zc = _loops.unit_forces(topo, ct)
    r = topo.cuts.n_rows
    Z = jnp.concatenate([tm.z[..., None], Zc], -1)
    a_c = jnp.concatenate([qdd_p[..., None], jnp.zeros(qdd_p.shape + (r,), qdd_p.dtype)], -1)
    qdd, Jqdd, lam, _ = tree_solve(topo, tm, Z, a_c)
    Gq = _loops.row_accelerations(topo, ct, Jqdd)
    gains = _loops.row_gains(model)
    b = -ct.bias - 2.0 * gains[:, 0] * ct.gdot - gains[:, 1] ** 2 * ct.g - Gq[:, 0]
    A = Gq[:, 1:]
    ev = jnp.linalg.eigvalsh(jax.lax.stop_gradient(0.5 * (A + A.T)))
    A = eqx.error_if(
        A, ev[0] <= 1e-11 * jnp.maximum(ev[-1], 1e-300),
        "cut joints " + ", ".join(repr(c) for c in topo.cuts.names) + ": the loop constraints are "
        "redundant or the loop is at a singular configuration (rank-deficient cut Jacobian); "
        "flexmb.assemble names the dependent rows")
    lam_c = jnp.linalg.solve(A, b)
    coef = jnp.concatenate([jnp.ones(1, b.dtype), lam_c])
    return qdd @ coef, lam @ coef, lam_c
