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

Attachment shapes (docs/formulation.md §7.5): the static deflections of the uniform beam (or
bar) under a unit force or moment at a station, with the family's end conditions and, where
the joint end leaves rigid motions free, inertia relief (:func:`static_bending_shapes`,
:func:`static_harmonic_shapes`), orthogonalised against the rigid motions and the kept shapes
(:func:`attachment_combination`).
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


# -- attachment (static correction) shapes: docs/formulation.md §7.5 ---------
#: Candidate loads at a station: a unit force (displacement in the plane of the family) or a
#: unit moment (bending only).
LOADS = ("force", "moment")
_BAR_END_ORDERS = {"fixed": (0,), "free": (1,)}
#: The rigid motions (powers of ``x``) that each family's joint end leaves to the joint.
_RIGID_POWERS = {"pinned-free": (1,), "free-free": (0, 1)}
_BAR_RIGID_POWERS = {"free-free": (0,)}


def _power_derivative(x, p, order):
    """``d^order x^p / dx^order``."""
    x = np.asarray(x, float)
    if order > p:
        return np.zeros_like(x)
    coef = np.prod(np.arange(p, p - order, -1)) if order else 1.0
    return coef * x ** (p - order)


def _point_load(x, a, load, order, side=None, bar=False):
    """A particular solution of the unit point load at ``a`` (``order``-th derivative): the
    cantilever's deflection, clamped at ``x = 0`` (``EI w'''' = delta(x - a)`` for a force,
    ``-delta'(x - a)`` for a moment: the loads whose work is ``w(a)``, ``w'(a)``),

        force:  x^2 (3a - x) / 6 (x <= a),   a^2 (3x - a) / 6 (x > a),
        moment: x^2 / 2 (x <= a),            a x - a^2 / 2 (x > a),

    or for a bar (``-EA u'' = delta(x - a)``) the ramp ``min(x, a)``. ``side``: ``"before"`` or
    ``"after"`` takes the branch of ``x <= a`` or ``x > a`` everywhere (the boundary conditions
    are read before the load at the joint end and after it at the far end, so that a load at an
    end acts on the beam)."""
    x = np.asarray(x, float)
    below = x <= a if side is None else np.full(x.shape, side == "before")
    if bar:
        branches = ([x, np.ones_like(x)], [np.full_like(x, a), 0 * x])
        return np.where(below, *(b[order] if order < 2 else 0 * x for b in branches))
    if order > 3:
        return np.zeros_like(x)
    if load == "force":
        inside = [x**2 * (3 * a - x) / 6, x * (2 * a - x) / 2, a - x, -np.ones_like(x)]
        outside = [a**2 * (3 * x - a) / 6, np.full_like(x, a**2 / 2), 0 * x, 0 * x]
    else:
        inside = [x**2 / 2, x, np.ones_like(x), 0 * x]
        outside = [a * x - a**2 / 2, np.full_like(x, a), 0 * x, 0 * x]
    return np.where(below, inside[order], outside[order])


def _static_plan(boundary, a, load, L, bar):
    """``(alpha, powers, c)`` of one static shape (see :func:`static_bending_shapes`): the
    inertia-relief accelerations ``alpha`` of the rigid motions ``x^powers`` and the coefficients
    ``c`` of the homogeneous polynomial (cubic; linear for a bar) that meets the family's end
    conditions. Least squares: with rigid motions the conditions are dependent (and consistent,
    the load being balanced); the rigid part they leave free goes in the orthogonalisation."""
    left, right = boundary.split("-")
    powers = (_BAR_RIGID_POWERS if bar else _RIGID_POWERS).get(boundary, ())
    # balance: sum_s alpha_s integral x^(r+s) = work of the load on x^r, for every rigid x^r
    alpha = np.zeros(0)
    if powers:
        G = np.array([[L ** (r + s + 1) / (r + s + 1) for s in powers] for r in powers])
        work = np.array([a**r if load == "force" else r * a ** (r - 1) if r else 0.0 for r in powers])
        alpha = np.linalg.solve(G, work)
    deg = 1 if bar else 3
    ends = _BAR_END_ORDERS if bar else _END_ORDERS
    rows, rhs = [], []
    for x_end, side, orders in ((0.0, "before", ends[left]), (L, "after", ends[right])):
        for o in orders:
            rows.append([_power_derivative(x_end, k, o) for k in range(deg + 1)])
            rhs.append(-_point_load(np.array(x_end), a, load, o, side, bar)
                       - _relief(np.array(x_end), alpha, powers, o, bar))
    c = np.linalg.lstsq(np.array(rows, float), np.array(rhs, float), rcond=None)[0]
    return alpha, powers, c


def _relief(x, alpha, powers, order, bar):
    """Particular solution of the inertia-relief load ``-sum_s alpha_s x^s`` (unit stiffness and
    mass per length): ``-alpha x^(s+4) s! / (s+4)!`` (beam), ``alpha x^(s+2) s! / (s+2)!`` (bar)."""
    k = 2 if bar else 4
    sign = 1.0 if bar else -1.0
    out = np.zeros(np.shape(x))
    for al, s in zip(alpha, powers):
        out = out + sign * al * float(np.prod(np.arange(s + 1, s + k + 1))) ** -1 * _power_derivative(x, s + k, order)
    return out


def _static_shapes(boundary, loads, L, x, order, bar):
    x = np.atleast_1d(np.asarray(x, float))
    out = np.zeros((x.size, len(loads)))
    for j, (a, load) in enumerate(loads):
        alpha, powers, c = _static_plan(boundary, float(a), load, L, bar)
        out[:, j] = (_point_load(x, float(a), load, order, bar=bar) + _relief(x, alpha, powers, order, bar)
                     + sum(ck * _power_derivative(x, k, order) for k, ck in enumerate(c)))
    return out


def static_bending_shapes(boundary: str, loads, L: float, x, order: int = 0) -> np.ndarray:
    """Static deflections of a uniform beam (unit ``EI`` and ``rho A``) under each unit load
    ``(a, "force" | "moment")`` of ``loads``: ``[len(x), len(loads)]``, ``order``-th derivative.
    ``w`` solves ``w'''' = q`` with the family's end conditions (clamped ``w = w' = 0``, pinned
    ``w = w'' = 0``, free ``w'' = w''' = 0``), ``q`` the point load less, where the joint end
    leaves rigid motions free (pinned: the rotation ``x``; free: ``1`` and ``x``), the inertia load
    of the rigid accelerations that balance it (inertia relief: ``q`` does no work on a rigid
    motion). Piecewise polynomials (cubic; quintic with inertia relief) whose ``w'''`` (force) or
    ``w''`` (moment) jumps at the station; their rigid part is removed by
    :func:`attachment_combination`."""
    if boundary not in BOUNDARY:
        raise ValueError(f"unknown boundary '{boundary}' (one of {BOUNDARY})")
    return _static_shapes(boundary, loads, float(L), x, order, bar=False)


def static_harmonic_shapes(family: str, stations, L: float, x, order: int = 0) -> np.ndarray:
    """Static displacements (or twists) of a uniform bar (unit ``EA`` or ``GJ`` and mass) under a
    unit force (torque) at each station ``a``: ``-u'' = q`` with fixed (``u = 0``) or free
    (``u' = 0``) ends, inertia relief for ``"free-free"``; ``min(x, a)`` for ``"fixed-free"``,
    less ``a x / L`` for ``"fixed-fixed"``. ``[len(x), len(stations)]``, ``order``-th derivative."""
    return _static_shapes(family, [(a, "force") for a in stations], float(L), x, order, bar=True)


def rigid_shapes(family: str, L: float, x, order: int = 0, bending: bool = True) -> np.ndarray:
    """The rigid motions a family's joint supplies (left out of its shapes): ``x / L`` (a pinned
    joint end) and also ``1`` (a free-free beam); ``1`` (a free-free bar: ``bending=False``);
    ``[len(x), r]``, ``order``-th derivative."""
    x = np.atleast_1d(np.asarray(x, float))
    powers = (_RIGID_POWERS if bending else _BAR_RIGID_POWERS).get(family, ())
    cols = [_power_derivative(x, p, order) / L**p for p in powers]
    return np.stack(cols, -1) if cols else np.zeros((x.size, 0))


def composite_gauss(L: float, cuts, n: int):
    """Gauss-Legendre rule of ``n`` points on each piece of ``[0, L]`` cut at ``cuts``: ``(x, w)``
    (exact for piecewise polynomials of degree ``2n - 1`` with their kinks at the cuts)."""
    ends = np.unique(np.concatenate([[0.0, L], [c for c in cuts if 0.0 < c < L]]))
    g, wg = np.polynomial.legendre.leggauss(n)
    x = np.concatenate([0.5 * (b - a) * (g + 1) + a for a, b in zip(ends[:-1], ends[1:])])
    w = np.concatenate([0.5 * (b - a) * wg for a, b in zip(ends[:-1], ends[1:])])
    return x, w


#: An attachment shape whose part outside the kept shapes (and rigid motions) has a norm below
#: this fraction of its own is left out: the shapes already represent that load (the stretch
#: ``x / L`` of a nonlinear-strain beam is the static shape of an axial tip force; a station at a
#: clamped end deflects nothing).
NEGLIGIBLE_RESIDUAL = 1e-6


def attachment_combination(table, n_fixed: int, n_static: int, L: float, cuts):
    """Orthogonalise static shapes against fixed ones (docs/formulation.md §3, "Attachment
    shapes"). ``table(x, order)`` gives ``[len(x), n_fixed + n_static]``: the fixed columns (rigid
    motions, then the kept eigenfunctions), then the static shapes. Each static shape, in order,
    loses its components along the fixed columns and the static shapes kept before it in the
    inner product ``(f, g) = integral_0^L f g dx`` (the mass inner product in which the uniform
    beam's eigenfunctions are orthogonal): Gram-Schmidt, twice, on coefficient vectors and, with
    them, on the shapes' values at 200-point Gauss rules on the pieces between the ``cuts``, where
    the inner products are taken (a static shape can be 99.99 % eigenfunctions: its residual is
    formed from values, to round-off of the shape, not of its square). It is left out if what
    remains is below :data:`NEGLIGIBLE_RESIDUAL` of its norm, otherwise normalised to
    ``integral phi^2 = L`` and signed positive at ``x = L`` (or at its largest value).

    Returns ``(kept, C)``: the indices of the static shapes kept and ``C``
    ``[n_fixed + n_static, len(kept)]``, so that the shapes are ``table(x, order) @ C``."""
    xq, wq = composite_gauss(L, cuts, 200)
    T = table(xq, 0)
    Y = T * np.sqrt(wq)[:, None]  # (f, g) = (Y a) . (Y b) for coefficient vectors a, b
    n = n_fixed + n_static
    basis, kept, cols = [], [], []
    for j in range(n):
        v, y = np.eye(n)[j], Y[:, j].copy()
        norm0 = y @ y
        for _ in range(2):
            for b, yb in basis:
                c = yb @ y
                v, y = v - c * b, y - c * yb
        norm = y @ y
        if norm0 <= 0 or norm <= NEGLIGIBLE_RESIDUAL**2 * norm0:
            continue  # in the span already (a fixed column too: a zero or duplicate shape)
        v, y = v / np.sqrt(norm), y / np.sqrt(norm)
        basis.append((v, y))
        if j >= n_fixed:
            kept.append(j - n_fixed)
            cols.append(v * np.sqrt(L))
    C = np.stack(cols, -1) if cols else np.zeros((n, 0))
    if cols:  # sign: positive at the far end, else at the largest value
        vals, tip = T @ C, table(np.array([L]), 0)[0] @ C
        big = vals[np.argmax(np.abs(vals), 0), np.arange(C.shape[1])]
        C = C * np.sign(np.where(np.abs(tip) > 1e-8 * np.abs(vals).max(0), tip, big))
    return tuple(kept), C
