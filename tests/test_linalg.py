"""The small-block linear algebra (flexmb/core/_linalg.py) against NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb import _dynamics, scenes
from flexmb.core import _linalg
from flexmb.perf import single_kernel_blocker


def _spd(rng, *batch, n=6):
    a = rng.normal(size=batch + (n, n))
    return a @ np.swapaxes(a, -1, -2) + n * np.eye(n)


def test_products_match_numpy():
    rng = np.random.default_rng(0)
    a, b, x = rng.normal(size=(4, 3, 6, 5)), rng.normal(size=(4, 3, 5, 2)), rng.normal(size=(4, 3, 5))
    np.testing.assert_allclose(_linalg.mm(a, b), a @ b, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(_linalg.mv(a, x), np.einsum("...ij,...j->...i", a, x), rtol=1e-13, atol=1e-13)
    y = rng.normal(size=(4, 3, 6))
    np.testing.assert_allclose(_linalg.mtv(a, y), np.einsum("...ji,...j->...i", a, y), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("spec, shapes", [
    ("ij,jk->ik", [(3, 4), (4, 5)]), ("klij,k,l->ij", [(4, 4, 3, 3), (4,), (4,)]),
    ("k,klij->ijl", [(4,), (4, 5, 3, 3)]), ("cij,qi,qj->qc", [(3, 2, 2), (7, 2), (7, 2)]),
    ("qcn,n->qc", [(7, 3, 5), (5,)]), ("ii,i->i", [(3, 3), (3,)]), ("klij,k,l->ji", [(9, 9, 3, 3), (9,), (9,)]),
    ("ab,bc,cd->da", [(2, 3), (3, 4), (4, 5)]), ("ij,k->i", [(3, 4), (5,)]), ("ij->ji", [(3, 4)]),
    ("i,i->", [(5,), (5,)])])
def test_contract_equals_einsum_and_holds_no_dot(spec, shapes):
    """Values and (forward and reverse) derivatives equal einsum's; one index summed at a time
    (no reduce over several axes at once), no ``dot``."""
    rng = np.random.default_rng(3)
    ops = [rng.normal(size=s) for s in shapes]
    np.testing.assert_allclose(_linalg.contract(spec, *ops), np.einsum(spec, *ops), rtol=1e-13, atol=1e-13)
    jaxpr = jax.make_jaxpr(lambda *o: _linalg.contract(spec, *o))(*ops)
    assert "dot_general" not in str(jaxpr)
    assert all(len(e.params["axes"]) == 1 for e in jaxpr.jaxpr.eqns if e.primitive.name == "reduce_sum")
    tangents = [rng.normal(size=s) for s in shapes]
    _, t = jax.jvp(lambda *o: _linalg.contract(spec, *o), ops, tangents)
    ref = sum(np.einsum(spec, *(tangents[i] if i == j else o for i, o in enumerate(ops))) for j in range(len(ops)))
    np.testing.assert_allclose(t, ref, rtol=1e-12, atol=1e-12)
    w = rng.normal(size=np.shape(ref))
    g = jax.grad(lambda *o: jnp.sum(w * _linalg.contract(spec, *o)), argnums=tuple(range(len(ops))))(*ops)
    np.testing.assert_allclose(sum(np.sum(gi * ti) for gi, ti in zip(g, tangents)), np.sum(w * ref), rtol=1e-11)


@pytest.mark.parametrize("n", [6, 14])  # closed form, sweep
def test_spd_inverse_value_and_derivative_rule(n):
    rng = np.random.default_rng(1)
    A = jnp.asarray(_spd(rng, 3, n=n))
    np.testing.assert_allclose(_linalg.spd_inverse(A), np.linalg.inv(A), rtol=1e-12, atol=1e-14)
    dA = jnp.asarray(rng.normal(size=A.shape))
    dA = dA + jnp.swapaxes(dA, -1, -2)
    # forward mode vs a central difference of the inverse itself
    _, tangent = jax.jvp(_linalg.spd_inverse, (A,), (dA,))
    h = 1e-6
    fd = (np.linalg.inv(A + h * dA) - np.linalg.inv(A - h * dA)) / (2 * h)
    np.testing.assert_allclose(tangent, fd, rtol=1e-7, atol=1e-9)
    # reverse mode (the transposed rule) agrees with forward mode: <W, dX> = <dX/dA^T W, dA>
    W = jnp.asarray(rng.normal(size=A.shape))
    g = jax.grad(lambda A: jnp.sum(W * _linalg.spd_inverse(A)))(A)
    np.testing.assert_allclose(jnp.sum(g * dA), jnp.sum(W * tangent), rtol=1e-12)


def _ill_conditioned(rng, n, cond):
    """A random SPD matrix with eigenvalues spread log-evenly over ``[1/cond, 1]``."""
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    lam = np.logspace(0, -np.log10(cond), n) if n > 1 else np.ones(1)
    a = (q * lam) @ q.T
    return 0.5 * (a + a.T)


def test_spd_inverse_accuracy_sizes_1_to_40():
    """Every size up to 40 rows, closed form (below ``SWEEP_FROM``) and sweep, a batch of
    well-conditioned matrices and one of ill-conditioned ones (cond 1e8) against
    ``numpy.linalg.inv``: relative error (2-norm) within a multiple of ``cond * eps`` (the
    sweep is as accurate as LAPACK, ~0.1 cond eps here; the closed form's adjugates and Schur
    complements lose up to ~1.6e3 cond eps on these matrices)."""
    rng = np.random.default_rng(7)
    eps = np.finfo(np.float64).eps
    inv = jax.jit(_linalg.spd_inverse)
    for n in range(1, 41):
        A = _spd(rng, 4, n=n)
        B = np.stack([_ill_conditioned(rng, n, 1e8) for _ in range(6)])
        X = np.asarray(inv(jnp.asarray(np.concatenate([A, B]))))
        np.testing.assert_allclose(X[:4], np.linalg.inv(A), rtol=1e-12, atol=1e-14)
        X, ref = X[4:], np.linalg.inv(B)
        factor = 10.0 if n >= _linalg.SWEEP_FROM else 1e4
        for x, r, b in zip(X, ref, B):
            err = np.linalg.norm(x - r, 2) / np.linalg.norm(r, 2)
            assert err <= factor * np.linalg.cond(b) * eps, (n, err, np.linalg.cond(b))


@pytest.mark.parametrize("n", [3, 9, 10, 17, 33])
def test_spd_inverse_jvp_against_finite_differences_and_rule(n):
    """Forward mode equals the rule ``-X dA X`` and a central difference, and reverse mode its
    transpose, on both sides of ``SWEEP_FROM`` and at the largest blocks (32 modes + a hinge)."""
    rng = np.random.default_rng(n)
    A = jnp.asarray(_spd(rng, 2, n=n))
    dA = rng.normal(size=A.shape)
    dA = jnp.asarray(dA + np.swapaxes(dA, -1, -2))
    X, tangent = jax.jvp(_linalg.spd_inverse, (A,), (dA,))
    Xn = np.linalg.inv(np.asarray(A))
    np.testing.assert_allclose(tangent, -Xn @ np.asarray(dA) @ Xn, rtol=1e-11, atol=1e-14)
    h = 1e-6
    fd = (_linalg.spd_inverse(A + h * dA) - _linalg.spd_inverse(A - h * dA)) / (2 * h)
    np.testing.assert_allclose(tangent, fd, rtol=1e-6, atol=1e-9)
    W = jnp.asarray(rng.normal(size=A.shape))
    g = jax.grad(lambda A: jnp.sum(W * _linalg.spd_inverse(A)))(A)
    np.testing.assert_allclose(jnp.sum(g * dA), jnp.sum(W * tangent), rtol=1e-11)


@pytest.mark.parametrize("n", [5, 12, 33])
def test_spd_inverse_under_vmap_and_jit(n):
    """A vmapped (and nested vmapped, jitted) inverse, and its vmapped jvp, equal the batched
    call and NumPy."""
    rng = np.random.default_rng(2 * n)
    A = jnp.asarray(_spd(rng, 3, 2, n=n))
    ref = np.linalg.inv(np.asarray(A))
    np.testing.assert_allclose(jax.vmap(_linalg.spd_inverse)(A), ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(jax.jit(jax.vmap(jax.vmap(_linalg.spd_inverse)))(A[:, :, None])[:, :, 0],
                               ref, rtol=1e-12, atol=1e-14)
    dA = jnp.asarray(rng.normal(size=A.shape))
    dA = dA + jnp.swapaxes(dA, -1, -2)
    _, t = jax.vmap(lambda a, da: jax.jvp(_linalg.spd_inverse, (a,), (da,)))(A, dA)
    np.testing.assert_allclose(t, -ref @ np.asarray(dA) @ ref, rtol=1e-11, atol=1e-14)


@pytest.mark.parametrize("n", [2, 9, 10, 24, 40])
def test_spd_inverse_and_large_products_stay_in_one_kernel(n):
    """No LAPACK call, scatter or large ``dot`` in the inverse (and its derivatives) or in a
    product of large blocks (which ``mm`` takes in pieces), so a loop around them can be one
    XLA:CPU kernel; the pieces sum to the product."""
    rng = np.random.default_rng(n)
    A = jnp.asarray(_spd(rng, 1, n=n))
    assert single_kernel_blocker(_linalg.spd_inverse, A) is None
    assert single_kernel_blocker(lambda A: jax.jvp(_linalg.spd_inverse, (A,), (A,)), A) is None
    assert single_kernel_blocker(jax.grad(lambda A: jnp.sum(_linalg.spd_inverse(A))), A) is None
    a, b = rng.normal(size=(2, n + 6, n + 6)), rng.normal(size=(2, n + 6, n + 1))
    np.testing.assert_allclose(_linalg.mm(a, b), a @ b, rtol=1e-13, atol=1e-12)
    assert "dot_general" not in str(jax.make_jaxpr(_linalg.mm)(a, b))


def test_hub_beam_with_12_modes_is_one_kernel_compatible():
    """The forward dynamics of a beam with 12 modes on a hinge (a 13-row free block, 18-row body
    blocks) holds nothing that keeps it from being one XLA:CPU kernel (before: LAPACK's Cholesky
    and a ``dot``), so a simulation's loop is compiled whole (``experiments/mode_cost.py``)."""
    beam = fm.Beam("beam", 2.0, E=7e10, rho=2700, A=4e-4, Iy=1.33e-8, Iz=1.33e-8, bending_y=12,
                   bending_z=0, axial=0, points={"tip": 2.0})
    model = fm.compile_scene(fm.Scene([beam], [fm.Revolute("hub", None, "beam", (0, 0, 1))]), one_kernel=True)
    state = scenes.random_state(model, 0, scale=0.05)
    assert single_kernel_blocker(_dynamics._forward_dynamics, model, state, 0.0, None, 1e-6) is None
