"""The small-block linear algebra (flexmb/core/_linalg.py) against NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexmb.core import _linalg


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
    ("qcn,n->qc", [(7, 3, 5), (5,)]), ("ii,i->i", [(3, 3), (3,)])])
def test_contract_equals_einsum_and_holds_no_dot(spec, shapes):
    rng = np.random.default_rng(3)
    ops = [rng.normal(size=s) for s in shapes]
    np.testing.assert_allclose(_linalg.contract(spec, *ops), np.einsum(spec, *ops), rtol=1e-13, atol=1e-13)
    jaxpr = jax.make_jaxpr(lambda *o: _linalg.contract(spec, *o))(*ops)
    assert "dot_general" not in str(jaxpr)


@pytest.mark.parametrize("n", [6, 14])  # unrolled elimination, Cholesky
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
