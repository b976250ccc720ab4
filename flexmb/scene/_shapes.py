"""Assumed-mode shape functions of slender bodies (docs/formulation.md §3), evaluated in NumPy once at
compile time.

Bending (Euler-Bernoulli) modes are the eigenfunctions of the uniform beam,
``phi'''' = beta^4 phi`` on ``[0, L]``, with the boundary conditions of the family:

    clamped: phi = phi' = 0,   pinned: phi = phi'' = 0,   free: phi'' = phi''' = 0.

They are written in the basis ``{e^{-beta x}, e^{-beta (L - x)}, cos beta x, sin beta x}``, whose
entries stay O(1) for any ``beta L`` (the textbook ``cosh - cos - sigma (sinh - sin)`` form loses
all digits by the tenth mode). The eigenvalues are the roots of the 4x4 boundary determinant in
that basis (bracketed on a grid of 0.01 in ``beta L`` and refined by 80 bisections, both
vectorised over the roots), the shapes its null vectors. Rigid-body modes (``beta = 0`` of the
pinned-free and free-free families) are not included: the body's joint supplies them. The
eigenvalues, null vectors and normalisations are computed once per ``(boundary, n, L)`` and
cached (read-only), so that the tables of several derivative orders and every ``shape_at`` of a
body reuse them; a table then costs the evaluation of the basis at its stations only.

Axial, torsional and string modes solve ``phi'' = -k^2 phi``: ``sin((2n-1) pi x / 2L)``
(fixed-free), ``sin(n pi x / L)`` (fixed-fixed) and ``cos(n pi x / L)`` (free-free, elastic).

Every shape is normalised to ``integral_0^L phi^2 dx = L`` and signed so that its value at the
far end (or its largest value) is positive.
"""

from __future__ import annotations

import functools

import numpy as np

BOUNDARY = ("clamped-free", "pinned-free", "clamped-clamped", "free-free")
_END_ORDERS = {"clamped": (0, 1), "pinned": (0, 2), "free": (2, 3)}
_AXIAL_FAMILY = {"clamped-free": "fixed-free", "pinned-free": "fixed-free",
                 "clamped-clamped": "fixed-fixed", "free-free": "free-free"}


def _basis(beta, L, x, k):
    """k-th derivative of the scaled basis divided by ``beta^k``, shape ``[*broadcast(beta, x), 4]``."""
    x = np.asarray(x, float)
    return np.stack([(-1.0) ** k * np.exp(-beta * x), np.exp(-beta * (L - x)),
                     np.cos(beta * x + k * np.pi / 2), np.sin(beta * x + k * np.pi / 2)], -1)


def _boundary_matrix(beta, L, boundary):
    """The 4x4 boundary matrix at ``beta`` (a number, or an array of them: ``[..., 4, 4]``)."""
    left, right = boundary.split("-")
    beta = np.asarray(beta, float)
    rows = [_basis(beta, L, 0.0, k) for k in _END_ORDERS[left]]
    rows += [_basis(beta, L, L, k) for k in _END_ORDERS[right]]
    return np.stack(rows, -2)


def _read_only(a):
    a = np.asarray(a)
    a.setflags(write=False)
    return a


@functools.lru_cache(maxsize=64)
def _eigenvalues(boundary, n, L):
    """First ``n`` roots ``beta`` (read-only ``[<= n]``): the sign changes of the determinant on a
    grid of 0.01 in ``beta L`` (or its exact zeros there), each refined by 80 bisections."""
    det = lambda b: np.linalg.det(_boundary_matrix(b / L, L, boundary))  # noqa: E731
    grid = np.arange(0.3, (n + 3) * np.pi, 0.01)
    vals = det(grid)
    hit = (vals[:-1] == 0.0) | (vals[:-1] * vals[1:] < 0)
    a, b, fa = grid[:-1][hit][:n], grid[1:][hit][:n], vals[:-1][hit][:n]
    exact = fa == 0.0  # a grid point is the root: a stays (fa * fm <= 0 always moves b)
    for _ in range(80):
        m = 0.5 * (a + b)
        fm = det(m)
        left = fa * fm <= 0
        b = np.where(left, m, b)
        a, fa = np.where(left, a, m), np.where(left, fa, fm)
    return _read_only(np.where(exact, a, 0.5 * (a + b)) / L)


def bending_eigenvalues(boundary: str, n: int, L: float = 1.0) -> np.ndarray:
    """First ``n`` elastic ``beta_k`` (so ``beta_k L`` = 1.8751, 4.6941, ... for clamped-free)."""
    if boundary not in BOUNDARY:
        raise ValueError(f"unknown boundary '{boundary}' (one of {BOUNDARY})")
    return _eigenvalues(boundary, int(n), float(L)).copy()


_GAUSS_200 = tuple(_read_only(a) for a in np.polynomial.legendre.leggauss(200))


def _normalise(values_fn, L):
    xq, wq = _GAUSS_200
    xq, wq = 0.5 * L * (xq + 1), 0.5 * L * wq
    v = values_fn(xq)
    scale = np.sqrt(L / np.sum(wq * v ** 2))
    tip = values_fn(np.array([L]))[0]
    ref = tip if abs(tip) > 1e-8 * np.abs(v).max() else v[np.argmax(np.abs(v))]
    return scale * np.sign(ref)


@functools.lru_cache(maxsize=64)
def _modes(boundary, n, L):
    """``(beta [n], c [n, 4], scale [n])`` (read-only): mode k is ``scale_k * basis(beta_k) @ c_k``."""
    betas = _eigenvalues(boundary, n, L)
    coef, scale = np.zeros((betas.size, 4)), np.zeros(betas.size)
    for k, beta in enumerate(betas):
        _, _, vt = np.linalg.svd(_boundary_matrix(beta, L, boundary))
        c = vt[-1]
        f = lambda xx, d=0: beta ** d * _basis(beta, L, xx, d) @ c  # noqa: E731
        coef[k], scale[k] = c, _normalise(f, L)
    return betas, _read_only(coef), _read_only(scale)


def bending_shapes(boundary: str, n: int, L: float, x, order: int = 0) -> np.ndarray:
    """``d^order phi_k / dx^order`` at stations ``x``: array ``[len(x), n]``."""
    if boundary not in BOUNDARY:
        raise ValueError(f"unknown boundary '{boundary}' (one of {BOUNDARY})")
    x = np.atleast_1d(np.asarray(x, float))
    out = np.zeros((x.size, n))
    for k, (beta, c, s) in enumerate(zip(*_modes(boundary, int(n), float(L)))):
        out[:, k] = s * (beta ** order * _basis(beta, L, x, order) @ c)
    return out


def harmonic_wavenumbers(family: str, n: int, L: float) -> np.ndarray:
    k = np.arange(1, n + 1)
    if family == "fixed-free":
        return (2 * k - 1) * np.pi / (2 * L)
    if family in ("fixed-fixed", "free-free"):
        return k * np.pi / L
    raise ValueError(f"unknown family '{family}'")


def harmonic_shapes(family: str, n: int, L: float, x, order: int = 0) -> np.ndarray:
    """Axial / torsional / string shapes (``sin`` or ``cos`` of ``k x``) and their derivatives."""
    x = np.atleast_1d(np.asarray(x, float))
    kk = harmonic_wavenumbers(family, n, L)
    phase = 0.0 if family != "free-free" else np.pi / 2  # cos(kx) = sin(kx + pi/2)
    out = np.sqrt(2.0) * kk ** order * np.sin(kk * x[:, None] + phase + order * np.pi / 2)
    if family == "free-free":  # signed positive at x = L
        out *= np.sign(np.cos(kk * L))
    return out


def axial_family(boundary: str) -> str:
    """The axial/torsional family that goes with a beam boundary condition."""
    return _AXIAL_FAMILY[boundary]
