"""Flexible bodies by assumed modes (docs/formulation.md §3; the paper's Sections II.C, III.A).

A flexible body deforms by ``f(r) = Phi(r) delta``: the mass element at ``r`` (body frame) moves
to ``r + Phi(r) delta``, and the ``n`` modal coordinates ``delta`` join the state. Every kind of
body here is reduced, once, in NumPy, to the same data (:class:`FlexData`):

* mass points ``(r_i, m_i, Phi_i)`` — a Gauss quadrature of the body — from which the inertia
  invariants of the kinetic energy are summed (:func:`invariants`);
* the linear stiffness ``K`` and, for beams and tethers, the quadrature of the nonlinear
  (geometric-stiffening) part of the strain energy of Eq. 18,

      U = 1/2 integral [EA eps^2 + EI_z v''^2 + EI_y w''^2 + GJ theta'^2] dx,
      eps = u' + (v'^2 + w'^2) / 2        (linear strain: eps = u'),

  so ``U = 1/2 delta^T K delta + integral EA [u' s/2 + s^2/8] dx`` with ``s = v'^2 + w'^2``;
* translation and rotation shapes at any material point, ``Phi(r)`` and ``Psi(r)`` (small
  rotation vector ``Psi delta``): a child joint on the body moves with ``Phi`` and turns with
  ``Psi`` (docs/formulation.md §7, "flexible parent"), and named points move with ``Phi``;
* the Rayleigh dissipation matrix ``C`` (``1/2 deltadot^T C deltadot``): modal damping ratios
  (``C = M V diag(2 zeta_k omega_k) V^T M`` with ``V`` the M-normalised modes of ``(K, M)``) or
  ``C = alpha M + beta K``.

Beams lie along the body ``x`` axis from the joint (``x = 0``) to ``x = length``: ``u`` axial,
``v`` bending along ``y`` (stiffness ``E I_z``), ``w`` along ``z`` (``E I_y``), ``theta`` torsion.
Their rotation shapes are ``Psi = (theta, -w', v')``. Each section is four mass points at
``(x, +-a_y, 0)`` and ``(x, 0, +-a_z)``, ``a_y^2 = 2 I_z / A``, ``a_z^2 = 2 I_y / A``, so the
rigid inertia, the section's polar inertia (torsion) and the Euler-Bernoulli kinematics (sections
translate with the axis, no rotary inertia of bending) are all exact for the quadrature.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import sys
import warnings
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from ._errors import PhysicsWarning, SceneError, body_where, finite_array, positive
from ._shapes import (
    BOUNDARY, LOADS, attachment_combination, axial_family, bending_shapes, harmonic_shapes, rigid_shapes,
    static_bending_shapes, static_harmonic_shapes,
)

Property = float | Callable[[np.ndarray], np.ndarray]


@dataclasses.dataclass(frozen=True)
class FlexData:
    """A flexible body reduced to arrays (all NumPy, body frame).

    Attributes:
        mode_names: one name per modal coordinate.
        r, m, Phi: mass points ``[Q, 3]``, masses ``[Q]``, translation shapes ``[Q, 3, n]``.
        stiffness: linear stiffness ``K`` ``[n, n]``.
        damping: Rayleigh dissipation matrix ``C`` ``[n, n]``.
        strain_weight, strain_axial, strain_slope, strain_quad: quadrature of the nonlinear
            strain (see :func:`flexmb.core.nonlinear_strain_energy`): weighted stiffness ``w_q D_q``
            ``[nq, c, c]``, linear strain shapes ``[nq, c, n]`` (``c`` strain components: ``u'``
            of a beam; ``u_x, v_y, u_y + v_x`` of a plate), slope shapes ``[nq, 2, n]``
            (``v', w'`` of a beam; ``w_x, w_y`` of a plate) and the quadratic forms ``P_c``
            ``[c, 2, 2]`` of the slopes in each strain component; ``nq = 0`` if none.
        nonlinear: whether the nonlinear strain is used.
        shape_at: ``r -> (Phi(r) [3, n], Psi(r) [3, n])`` for a material point.
        strain_shapes: ``x -> dict of [n]`` shape derivatives at station ``x`` (beams),
            ``(x, y) -> dict`` (plates), or None (user-supplied modes).
        length, width: beam length; plate sides ``a``, ``b`` (None otherwise).
        kind: ``"beam"`` (beams and tethers), ``"plate"`` or ``"modal"``.
    """

    name: str
    mode_names: tuple[str, ...]
    r: np.ndarray
    m: np.ndarray
    Phi: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    strain_weight: np.ndarray
    strain_axial: np.ndarray
    strain_slope: np.ndarray
    strain_quad: np.ndarray
    nonlinear: bool
    shape_at: Callable
    strain_shapes: Callable | None
    length: float | None = None
    width: float | None = None
    kind: str = "modal"

    @property
    def n_modes(self) -> int:
        return len(self.mode_names)

    def rigid_properties(self):
        """Mass, centre of mass and inertia about it of the undeformed body."""
        return _rigid_properties(self.r, self.m)

    def mass_matrix(self):
        """Modal mass ``M = sum_i m_i Phi_i^T Phi_i`` ``[n, n]``."""
        return np.einsum("q,qkn,qkl->nl", self.m, self.Phi, self.Phi, optimize=True)


def _rigid_properties(r, m):
    """Mass, centre of mass and inertia about it of mass points ``r`` [Q, 3], ``m`` [Q]."""
    mass = m.sum()
    com = (m[:, None] * r).sum(0) / mass
    d = r - com
    inertia = np.einsum("q,qij->ij", m, np.einsum("qk,qk->q", d, d)[:, None, None] * np.eye(3)
                        - d[:, :, None] * d[:, None, :])
    return mass, com, inertia


def invariants(fd: FlexData):
    """Inertia invariants of Eq. 16 by summing over the mass points (docs/formulation.md §3):

    ``S1 = sum m Phi`` [3, n], ``A_k = sum m r Phi_k^T`` [3, 3, n],
    ``B_kl = sum m Phi_k Phi_l^T`` [n, n, 3, 3].
    """
    S1 = np.einsum("q,qin->in", fd.m, fd.Phi)
    A = np.einsum("q,qi,qjn->ijn", fd.m, fd.r, fd.Phi, optimize=True)
    B = np.einsum("q,qik,qjl->klij", fd.m, fd.Phi, fd.Phi, optimize=True)
    return S1, A, B


BEAM_STRAIN_QUAD = np.eye(2)[None]  # eps = u' + (v'^2 + w'^2) / 2
PLATE_STRAIN_QUAD = np.array([[[1.0, 0.0], [0.0, 0.0]],   # eps_xx = u_x + w_x^2 / 2
                              [[0.0, 0.0], [0.0, 1.0]],   # eps_yy = v_y + w_y^2 / 2
                              [[0.0, 1.0], [1.0, 0.0]]])  # gamma_xy = u_y + v_x + w_x w_y


def _prop(value, x, where, field, positive=True, allow_zero=False):
    if callable(value):
        try:
            v = np.asarray(value(np.asarray(x, float)), float)
        except Exception as exc:  # noqa: BLE001 - report the user's function failing
            raise SceneError(f"{where}: field '{field}': the function raised {exc!r}") from exc
        v = np.broadcast_to(v, np.shape(x)).astype(float)
    else:
        v = np.full(np.shape(x), float(finite_array(value, (), f"{where}: field '{field}'")))
    if not np.all(np.isfinite(v)):
        raise SceneError(f"{where}: field '{field}' is not finite along the body")
    if positive and (np.any(v < 0) or (not allow_zero and np.any(v <= 0))):
        raise SceneError(f"{where}: field '{field}' must be {'non-negative' if allow_zero else 'positive'}")
    return v


#: A body with more shapes than this in one family (a beam's ``bending_y``, ``bending_z``,
#: ``axial``, ``torsion``; a plate's ``modes_x``, ``modes_y``, ``membrane_x``, ``membrane_y``)
#: draws a :class:`PhysicsWarning` from ``discretize``. The k-th bending shape's stiffness grows
#: like ``beta_k^4 ~ ((k - 1/2) pi)^4``, so its share of a static deflection falls like k^-4: the
#: 25th shape of a cantilever adds (1.875 / 24.5 pi)^4 = 3.5e-7 of the first shape's tip
#: deflection, and all shapes past the 24th together 3.1e-6, below the tolerances of typical use,
#: while its frequency is 1.7e3 times the first one's, which an explicit solver must resolve.
#: (Axial and torsion shapes converge more slowly, like k^-2: the 25th adds 4e-4 of the first's,
#: but they are far stiffer than bending already, and 24 of them put the stiffest frequency at
#: 47 times the first axial one.)
MANY_SHAPES = 24
#: ... or more modal coordinates than this on one body (every flexible body of a scene is
#: padded to the largest count, and each compiled step works on ``6 + n`` wide blocks with an
#: O(n^3) solve, which already shows at 32 modes: docs/performance.md, "Cost of flexibility").
MANY_MODES = 64

# Cost model of ``discretize`` (for the warning). The beam functions are cheap since
# _shapes caches their eigenvalues and coefficients per (boundary, n, L) (a vectorised grid
# search and bisection; before, every table repeated a Python loop over the grid and cost
# 0.06 + 0.033 n s, 6.5 s for a beam with bending_y = 64): what remains grows with the mode count
# n, the mass points Q and the Gauss points G of the rule (beam: G = quadrature, Q = 4 G; plate:
# G per side, Q = G^2), as a + b f + c n + d Q n^2 + e G^3 seconds, f the beam functions
# evaluated (beam: max(bending_y, bending_z), none for a tether; plate: those of x and y).
# The Q n^2 term is Phi and the einsums of stiffness and mass matrix, the G^3 one the eigenvalue
# solve inside np.polynomial.legendre.leggauss (done by validation and again by discretize).
# Fitted to 45 beams and plates (n = 1 to 768; within a third wherever it exceeds 1 s, a factor
# 2 below 0.1 s), measured with time.process_time (one BLAS thread, least of 3, cold cache) on a
# 2-core AMD EPYC (family 25 model 1, KVM guest; `lscpu`), Python 3.11, NumPy 2.4: a beam with
# bending_y = 8, 32, 64, 128, 200 took 0.014, 0.030, 0.065, 0.16, 0.30 s (0.97, 3.3, 6.5, 13.5,
# 19.2 s before), with 4 families of 64 shapes (256 modes) 0.39 s (6.5 s), of 128 (512) 2.9 s;
# cantilever plates of 4 x 4 and 8 x 8 functions 0.019 and 0.031 s (0.93, 1.67 s), 8 x 8 with
# 8 x 8 membrane functions 0.061 s (1.71 s), 20 x 20 with 20 x 20 (1200 modes) 3.1 s. So at the
# warning's thresholds discretising is negligible (0.03 s at 25 bending shapes, 0.03 s at 64
# plate modes); it takes seconds only past about 350 modes on a beam, 800 on a plate.
_COST_SECONDS = (2.1e-3, 7.1e-4, 2.1e-4, 7.1e-10, 1.3e-10)


def _cost_seconds(functions, modes, mass_points, gauss_points):
    """Estimated seconds of ``discretize`` by the cost model ``_COST_SECONDS``."""
    a, b, c, d, e = _COST_SECONDS
    return a + b * functions + c * modes + d * mass_points * modes ** 2 + e * gauss_points ** 3


_PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__))) + os.sep


def _user_stacklevel():
    """``stacklevel`` for a ``warnings.warn`` in the caller of this function that points at the
    first frame outside flexmb (the user's ``compile_scene`` or ``discretize`` line)."""
    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_code.co_filename.startswith(_PACKAGE_DIR):
        frame, level = frame.f_back, level + 1
    return level


# beta_1 L of the first bending shape and the asymptotic beta_k L = (k + c) pi of the others
_BETA_1 = {"clamped-free": (1.8751, -0.5), "pinned-free": (3.9266, 0.25), "clamped-clamped": (4.7300, 0.5),
           "free-free": (4.7300, 0.5)}


def _frequency_ratio(body, family, n):
    """About how many times the n-th shape of a family vibrates faster than the first."""
    if isinstance(body, Beam) and family.startswith("bending") and not body._string:
        b1, c = _BETA_1[body.boundary]
        return ((n + c) * np.pi / b1) ** 2 if n > 1 else 1.0
    if isinstance(body, Beam):  # harmonic shapes: axial, torsion, string
        fam = body.boundary if body._string else axial_family(body.boundary)
        return 2 * n - 1 if fam == "fixed-free" else n
    return None


def _warn_many_shapes(body):
    """:class:`PhysicsWarning` if ``body`` (a validated :class:`Beam` or :class:`Plate`) asks for
    more than :data:`MANY_SHAPES` shapes in a family or :data:`MANY_MODES` modes in all."""
    counts = body._shape_counts()
    total = counts.pop("modes", sum(counts.values()))
    over = {f: k for f, k in counts.items() if k > MANY_SHAPES}
    if not over and total <= MANY_MODES:
        return
    asked = ", ".join(f"{f}={k}" for f, k in counts.items())
    why = (f"more than {MANY_SHAPES} shapes in " + ", ".join(over) if over else
           f"more than {MANY_MODES} modal coordinates")
    ratios = [(r, f, k) for f, k in counts.items() if (r := _frequency_ratio(body, f, k)) is not None]
    seconds = body._discretize_seconds()
    took = ("Discretising it is quick (under a second by a cost model measured on a 2-core AMD EPYC)"
            if seconds < 1 else
            f"Discretising it takes about {seconds:.{1 if seconds < 10 else 0}f} s (a cost model measured "
            "on a 2-core AMD EPYC; it grows like the cube of the mode count)")
    stiff = ("" if not ratios else
             " (shape {2} of {1} vibrates about {0:.2g} times faster than the first)".format(*max(ratios)))
    warnings.warn(
        f"body '{body.name}': {asked} ({total} modal coordinates) is far more shapes than a simulation "
        f"needs ({why}): past the {MANY_SHAPES}th, a bending shape adds less than 4e-7 of the first "
        f"one's static deflection. {took}, but every mode adds to the compile and run time of every "
        "simulation (every flexible body of the scene is padded to the largest mode count), and the "
        f"highest shapes raise the stiffest frequency an explicit solver must resolve{stiff}. Ask for "
        "fewer shapes (convergence is usually reached with 4 to 8 per family).",
        PhysicsWarning, stacklevel=_user_stacklevel())


def _count(value, where, field):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise SceneError(f"{where}: field '{field}' must be a non-negative integer, got {value!r}")
    return int(value)


def _damping_matrix(M, K, ratio, rayleigh, names, where):
    n = M.shape[0]
    if rayleigh is not None:
        alpha, beta = (float(v) for v in finite_array(rayleigh, (2,), f"{where}: field 'rayleigh'"))
        if alpha < 0 or beta < 0:
            raise SceneError(f"{where}: field 'rayleigh' (alpha, beta) must be non-negative")
        return alpha * M + beta * K
    z = np.broadcast_to(np.asarray(ratio, float), (n,)) if np.ndim(ratio) == 0 else np.asarray(ratio, float)
    if z.shape != (n,) or not np.all(np.isfinite(z)) or np.any(z < 0):
        raise SceneError(f"{where}: field 'damping_ratio' must be one non-negative number or one per mode "
                         f"({n}: {list(names)})")
    if not np.any(z):
        return np.zeros((n, n))
    # generalized eigenproblem K v = w^2 M v by Cholesky of M
    Lc = np.linalg.cholesky(M)
    Li = np.linalg.inv(Lc)
    lam, Y = np.linalg.eigh(Li @ K @ Li.T)
    V = Li.T @ Y  # M-orthonormal
    order = np.argsort(lam)
    w = np.sqrt(np.maximum(lam[order], 0.0))
    V = V[:, order]
    return M @ V @ np.diag(2 * z * w) @ V.T @ M


#: ``attachment_shapes="auto"`` gives a family attachment shapes only where at least this many
#: of its eigenfunctions remain: with fewer, the third frequency (of the first three the basis
#: should resolve) can come out worse than with the eigenfunctions they replace (docs/formulation.md
#: §7.5).
AUTO_MIN_EIGENFUNCTIONS = 3


@dataclasses.dataclass(frozen=True)
class _FamilyBasis:
    """A beam family's shapes (docs/formulation.md §7.5): the first ``m`` base shapes,
    then the attachment shapes ``table(x, order) @ C`` for the static ``loads``
    ``((a, "force" | "moment"), ...)``, where ``table`` holds the rigid motions the joint
    supplies, the ``m`` base shapes and the static shapes of ``loads``."""

    kind: str
    boundary: str
    stretch: bool
    m: int
    length: float
    loads: tuple = ()
    C: np.ndarray | None = None

    def table(self, x, order):
        """``[len(x), r + m + len(loads)]``: rigid motions, base shapes, static shapes."""
        L, bc = self.length, self.boundary
        x = np.atleast_1d(np.asarray(x, float))
        if self.kind in ("bend_y", "bend_z"):
            cols = [rigid_shapes(bc, L, x, order), bending_shapes(bc, self.m, L, x, order),
                    static_bending_shapes(bc, self.loads, L, x, order)]
        else:
            fam = axial_family(bc)
            base = (_stretch_and_fixed_free(self.m, L, x, order) if self.kind == "axial" and self.stretch
                    else harmonic_shapes(fam, self.m, L, x, order))
            cols = [rigid_shapes(fam, L, x, order, bending=False), base,
                    static_harmonic_shapes(fam, [a for a, _ in self.loads], L, x, order)]
        return np.concatenate(cols, 1)


@functools.lru_cache(maxsize=256)
def _family_basis(kind, boundary, stretch, n, L, stations, fewest):
    """The :class:`_FamilyBasis` of a family of ``n`` shapes with loads at ``stations``: a force
    and a moment per station (bending) or a force (axial, torsion). Loads the kept base shapes
    already represent are dropped and the rest tried again with one more base shape each, until
    every load left has an attachment shape; plain (``m = n``) if fewer than ``fewest`` base
    shapes would remain."""
    loads = [(a, load) for a in stations for load in (LOADS if kind in ("bend_y", "bend_z") else LOADS[:1])]
    while loads and fewest and n - len(loads) >= fewest:
        fb = _FamilyBasis(kind, boundary, stretch, n - len(loads), L, tuple(loads))
        n_fixed = fb.table(np.array([0.0]), 0).shape[1] - len(loads)
        kept, C = attachment_combination(fb.table, n_fixed, len(loads), L, stations)
        if len(kept) == len(loads):
            C.setflags(write=False)
            return dataclasses.replace(fb, C=C)
        loads = [loads[i] for i in kept]
    return _FamilyBasis(kind, boundary, stretch, n, L)


@dataclasses.dataclass(frozen=True)
class Beam:
    """A slender beam along the body ``x`` axis, by assumed modes (Euler-Bernoulli bending in
    both planes, axial, torsion).

    Args:
        name: body name.
        length: ``L > 0``; the joint is at ``x = 0``.
        E, G, rho: Young's and shear moduli, density.
        A, Iy, Iz, J: section area, second moments about ``y`` and ``z``, torsion constant
            (``J`` defaults to ``Iy + Iz``). Each of ``E, G, rho, A, Iy, Iz, J`` may be a number
            (uniform) or a function of ``x`` (tapered or piecewise), integrated by quadrature.
        bending_y, bending_z, axial, torsion: numbers of modes of each kind; zero means that
            deformation is not modelled.
        boundary: shape-function family, ``"clamped-free"`` (default), ``"pinned-free"``,
            ``"clamped-clamped"`` or ``"free-free"`` (the joint end first).
        strain: ``"nonlinear"`` (default; geometric stiffening) or ``"linear"``. The
            stiffening acts through the axial-bending coupling, so it needs ``axial > 0``
            (axial modes are stiff; a beam without them uses the linear strain, because the
            quartic term alone would lock a beam that cannot foreshorten).
        damping_ratio: modal damping ratio (one number or one per mode), or ``rayleigh``:
            ``(alpha, beta)`` for ``C = alpha M + beta K``.
        points: named stations: a number ``x`` (on the axis) or a body-frame point ``(x, y, z)``.
        quadrature: Gauss points along the beam (default ``max(24, 4 n + 12)``); with attachment
            shapes at interior stations the rule is cut there (a Gauss rule per piece, its share
            of the points and at least 8), so the kinks of those shapes are integrated exactly.
        attachment_shapes: static correction shapes where the scene mounts joints on the beam
            (docs/formulation.md §7.5): ``"auto"`` (default), ``True``,
            ``False``, or a sequence of stations ``x`` (numbers in ``[0, L]``) to use instead of
            the scene's.

    Attachment shapes. A body mounted on the beam (by any joint whose parent is the beam, or a
    cut joint's frame on it) loads it with a force and a moment at its station ``x = a``. Every
    clamped-free eigenfunction has ``phi''(L) = phi'''(L) = 0`` and is smooth at ``a``, so the
    plain basis converges slowly where a moment acts (a tip body of rotary inertia
    ``0.02 m L^2`` leaves the second frequency 5 % off with 6 shapes). The attachment shapes
    are the beam's static deflections under a unit force and a unit moment at each station (a
    unit axial force for ``axial``, a unit torque for ``torsion``), less their components along
    the kept shapes and the rigid motions (in the mass inner product of the uniform beam),
    normalised like the others. The counts stay totals: a family of ``n`` shapes with ``k``
    loads (two per station in each bending direction, one in axial or torsion) holds the first
    ``n - k`` eigenfunctions, then the ``k`` attachment shapes (still named ``bend_y1 ...
    bend_yn``: the last ``k`` are attachment shapes). A load the kept shapes represent already
    is left out (an axial tip force with the nonlinear strain's stretch shape; a station at a
    clamped end). With ``"auto"`` a family uses them only where at least
    :data:`AUTO_MIN_EIGENFUNCTIONS` = 3 eigenfunctions remain (``n >= k + 3``: five shapes per
    bending direction for one station, seven for two) and keeps its eigenfunctions otherwise;
    ``True`` and explicit stations need only one eigenfunction to remain (and keep the
    eigenfunctions where not even that does); ``False`` keeps the eigenfunctions always. A beam that carries nothing has the plain eigenfunctions unless
    stations are given. The beam's own joint (``x = 0``) is described by ``boundary``, not by
    attachment shapes; named points are not attachments (give their stations explicitly to add
    shapes for loads there). Tethers have none (``"auto"`` or ``False`` only). Measured against
    the exact frequency equations (``python tests/test_attachment_shapes.py``): with six shapes
    per bending direction the first three frequencies of a cantilever carrying a body at the tip
    or at 0.4 L are within 0.0008 % (the eigenfunctions alone: up to 17 %), with seven for
    bodies at two stations within 0.008 % (13 %), and five axial or torsion shapes with a tip
    body within 0.04 % (4 %).

    Checks (at validation, so also in :meth:`Scene.validated`): a family of modes whose
    stiffness is zero all along the beam is a :class:`SceneError` naming the field, since its
    modes would have zero frequency: ``bending_y`` (deflection along ``y``) needs ``E Iz > 0``
    somewhere, ``bending_z`` ``E Iy``, ``torsion`` ``G J`` (and the polar inertia
    ``rho (Iy + Iz)``); ``E`` and ``A`` must be positive anyway. So ``Iy = 0`` is fine for a beam
    that bends along ``y`` only. (:class:`Tether` is exempt from bending stiffness.)

    Many shapes: :meth:`discretize` warns (:class:`PhysicsWarning`) when a family has more than
    ``MANY_SHAPES = 24`` shapes, or the body more than ``MANY_MODES = 64`` modes. The k-th
    bending shape's stiffness grows like ``k^4``, so its share of a static deflection falls like
    ``k^-4``: past the 24th a shape adds less than 4e-7 of the first one's (all of them together
    3e-6), below the tolerances of typical use, while the highest shape's frequency (about
    ``((k - 1/2) / 0.6)^2`` times the first's for a cantilever) bounds an explicit solver's step,
    every mode adds to the compile and run time of every simulation (all flexible bodies of a
    scene are padded to the largest count). Discretising itself is quick (the beam functions are
    cached): well under a second up to a few hundred modes, seconds only past about 350, as the
    warning says.
    """

    name: str
    length: float
    E: Property = 7.0e10
    G: Property = 2.6e10
    rho: Property = 2700.0
    A: Property = 1e-4
    Iy: Property = 1e-9
    Iz: Property = 1e-9
    J: Property | None = None
    bending_y: int = 2
    bending_z: int = 0
    axial: int = 0
    torsion: int = 0
    boundary: str = "clamped-free"
    strain: str = "nonlinear"
    damping_ratio: float | Sequence[float] = 0.0
    rayleigh: Sequence[float] | None = None
    points: Mapping[str, float | Sequence[float]] = dataclasses.field(default_factory=dict)
    quadrature: int | None = None
    attachment_shapes: str | bool | Sequence[float] = "auto"

    _string = False  # tethers: no bending stiffness, string shapes
    _boundaries = BOUNDARY

    def validated(self):
        where = body_where(self.name)
        L = positive(self.length, f"{where}: field 'length'")
        if self.boundary not in self._boundaries:
            raise SceneError(f"{where}: field 'boundary' must be one of {self._boundaries}, got {self.boundary!r}")
        if self._string and self.torsion:
            raise SceneError(f"{where}: a tether has no torsion modes")
        if self.strain not in ("nonlinear", "linear"):
            raise SceneError(f"{where}: field 'strain' must be 'nonlinear' or 'linear', got {self.strain!r}")
        for f in ("bending_y", "bending_z", "axial", "torsion"):
            _count(getattr(self, f), where, f)
        pts = {}
        for pname, p in dict(self.points).items():
            if not isinstance(pname, str) or not pname:
                raise SceneError(f"{where}: point names must be non-empty strings, got {pname!r}")
            p = np.asarray(p, float)
            p = np.array([float(p), 0.0, 0.0]) if p.ndim == 0 else finite_array(p, (3,), f"{where}: point '{pname}'")
            if not (-1e-12 <= p[0] <= L * (1 + 1e-12)):
                raise SceneError(f"{where}: point '{pname}' at x = {p[0]} is off the beam [0, {L}]")
            pts[pname] = p
        b = dataclasses.replace(self, length=L, points=pts,
                                attachment_shapes=self._checked_attachment_shapes(where, L))
        b._check_sections(where)
        return b

    def _checked_attachment_shapes(self, where, L):
        """``"auto"``, ``True``, ``False``, or the explicit stations as a sorted tuple of floats."""
        v = self.attachment_shapes
        field = f"{where}: field 'attachment_shapes'"
        expected = "must be 'auto', True, False or a sequence of stations x"
        if isinstance(v, (bool, np.bool_)):
            v = bool(v)
        elif isinstance(v, str):
            if v != "auto":
                raise SceneError(f"{field} {expected}, got {v!r}")
        else:
            try:
                x = np.asarray(v, float)
            except (TypeError, ValueError):
                raise SceneError(f"{field} {expected}, got {v!r}") from None
            if x.ndim != 1:
                raise SceneError(f"{field} {expected} (a flat sequence of numbers), got {v!r}")
            x = finite_array(x, None, field)
            off = x[(x < -1e-12 * L) | (x > L * (1 + 1e-12))]
            if off.size:
                raise SceneError(f"{field}: station x = {off[0]} is off the beam [0, {L}]")
            v = tuple(sorted(set(np.clip(x, 0.0, L).tolist())))
        if self._string and v not in ("auto", False):
            raise SceneError(f"{field}: a tether has no attachment shapes ('auto' or False only)")
        return v

    def _check_sections(self, where):
        """Refuse a mode family that has no stiffness anywhere along the beam (at every Gauss
        station): its modes would have zero frequency, a direction that does not resist
        deformation. Bending along ``y`` (``bending_y``) is resisted by ``E I_z``, along ``z``
        (``bending_z``) by ``E I_y``, torsion by ``G J``, axial stretch by ``E A`` (``E`` and
        ``A`` are positive, so axial modes always have it). Tethers are exempt from bending
        stiffness (their transverse stiffness is tension). Torsion modes also need the
        section's polar inertia ``rho (I_y + I_z)``, or their mass matrix is singular."""
        _, _, sec = self._sections(where)
        if self._string:
            return
        for field, count, prop, stiff, motion in (
                ("bending_y", self.bending_y, "Iz", sec["EIz"], "deflect along y"),
                ("bending_z", self.bending_z, "Iy", sec["EIy"], "deflect along z"),
                ("torsion", self.torsion, "J", sec["GJ"], "twist")):
            if count and not np.any(stiff > 0):
                what = "'J' (by default Iy + Iz)" if prop == "J" and self.J is None else f"'{prop}'"
                modulus = "G" if prop == "J" else "E"
                raise SceneError(
                    f"{where}: field {what} is zero all along the beam, but its {field} = {count} modes "
                    f"{motion} with stiffness {modulus}*{prop}: they would have no stiffness (zero "
                    f"frequency). Give {prop} > 0 where the beam deforms, or set {field}=0")
        if self.torsion and not np.any((sec["ay"] > 0) | (sec["az"] > 0)):
            raise SceneError(
                f"{where}: fields 'Iy' and 'Iz' are zero all along the beam, so the section has no polar "
                f"inertia rho*(Iy + Iz) for its torsion = {self.torsion} modes (their mass matrix would "
                "be singular). Give Iy + Iz > 0, or set torsion=0")

    def _sections(self, where, cuts=()):
        """Gauss stations ``xq``, weights ``wq`` and the section properties there (finite;
        ``E, G, rho, A`` positive; ``Iy, Iz, J`` non-negative): a dict of ``rho, A, EA, EIy,
        EIz, GJ`` and the mass points' offsets ``ay, az``. With interior ``cuts`` (the stations
        of attachment shapes) the rule is one Gauss rule per piece between them."""
        xq, wq = self._gauss_rule(cuts)
        rho, A = _prop(self.rho, xq, where, "rho"), _prop(self.A, xq, where, "A")
        E = _prop(self.E, xq, where, "E")
        if self._string:
            EA, EIy, EIz, GJ = E * A, 0 * xq, 0 * xq, 0 * xq
            ay = az = np.sqrt(A / (2 * np.pi))  # mass of a round section (no bending stiffness)
        else:
            Iy = _prop(self.Iy, xq, where, "Iy", allow_zero=True)
            Iz = _prop(self.Iz, xq, where, "Iz", allow_zero=True)
            Jt = _prop(self.J, xq, where, "J", allow_zero=True) if self.J is not None else Iy + Iz
            Gm = _prop(self.G, xq, where, "G")
            EA, EIy, EIz, GJ = E * A, E * Iy, E * Iz, Gm * Jt
            ay, az = np.sqrt(2 * Iz / A), np.sqrt(2 * Iy / A)
        return xq, wq, dict(rho=rho, A=A, EA=EA, EIy=EIy, EIz=EIz, GJ=GJ, ay=ay, az=az)

    @staticmethod
    def _mass_points(xq, wq, sec):
        """Four mass points per station, at ``(x, +-a_y, 0)`` and ``(x, 0, +-a_z)``: positions
        ``r`` [4 nq, 3], masses ``m`` [4 nq] and the offsets ``(y, z)`` of each quarter."""
        mq = sec["rho"] * sec["A"] * wq
        offs = [(sy * sec["ay"], sz * sec["az"]) for sy, sz in ((1, 0), (-1, 0), (0, 1), (0, -1))]
        r = np.concatenate([np.stack([xq, y, z], -1) for y, z in offs])
        return r, np.concatenate([mq / 4] * 4), offs

    def mass_properties(self):
        """Mass, centre of mass (body frame) and inertia about it of the undeformed beam: those
        of the mass points of :meth:`discretize`, without computing any mode."""
        b = self.validated()
        r, m, _ = b._mass_points(*b._sections(body_where(b.name)))
        return _rigid_properties(r, m)

    def _shape_counts(self):
        """Number of shapes per family, ``{"bending_y": n, ...}`` (families with shapes)."""
        fams = ("bending_y", "bending_z", "axial") + (() if self._string else ("torsion",))
        return {f: getattr(self, f) for f in fams if getattr(self, f)}

    def _discretize_seconds(self):
        """Estimated seconds of :meth:`discretize` by the measured cost model (``_COST_SECONDS``;
        a :meth:`shape_at` reuses the cached beam functions and costs milliseconds)."""
        nb = 0 if self._string else max(self.bending_y, self.bending_z)
        nq = self._quadrature_points()
        return _cost_seconds(nb, len(self._mode_layout()[0]), 4 * nq, nq)

    def _gauss_rule(self, cuts=()):
        """Stations and weights along ``[0, L]``: one Gauss rule of :meth:`_quadrature_points`
        points, or, cut at the interior ``cuts``, a rule per piece with its share of them (in
        proportion to its length, at least 8): the attachment shapes are piecewise polynomials
        whose second or third derivative jumps at their station, integrated exactly by a rule
        whose pieces end there."""
        L, nq = self.length, self._quadrature_points()
        ends = np.unique(np.concatenate([[0.0, L], [c for c in cuts if 0.0 < c < L]]))
        xs, ws = [], []
        for a, b in zip(ends[:-1], ends[1:]):
            g, wg = np.polynomial.legendre.leggauss(nq if ends.size == 2 else max(8, int(np.ceil(nq * (b - a) / L))))
            xs.append(0.5 * (b - a) * (g + 1) + a)
            ws.append(0.5 * (b - a) * wg)
        return np.concatenate(xs), np.concatenate(ws)

    def _quadrature_points(self):
        """Gauss points along the beam: ``quadrature``, by default ``max(24, 4 n + 12)``."""
        return int(self.quadrature or max(24, 4 * len(self._mode_layout()[0]) + 12))

    # -- modal data ----------------------------------------------------------------------------
    def _base_shapes(self, kind, n, x, order):
        """The first ``n`` shapes of a family without attachment shapes: bending eigenfunctions
        (string modes for tethers), axial (:meth:`_axial_shapes`) or torsion harmonics."""
        L, bc = self.length, self.boundary
        fam = axial_family(bc) if not self._string else bc
        if not n:
            return np.zeros((np.size(x), 0))
        if kind in ("bend_y", "bend_z"):
            return harmonic_shapes(fam, n, L, x, order) if self._string else bending_shapes(bc, n, L, x, order)
        return self._axial_shapes(fam, n, x, order) if kind == "axial" else harmonic_shapes(fam, n, L, x, order)

    def _fields(self, x, order, basis=None):
        """Per mode kind, shapes ``[len(x), n_kind]`` of u, v, w, theta (the others zero): the
        family's first ``m`` base shapes, then its attachment shapes (``basis``: from
        :meth:`_basis`; default the beam's own, without scene stations)."""
        basis = self._basis() if basis is None else basis
        x = np.atleast_1d(np.asarray(x, float))
        # one table serves both bending families: the first k shapes of a family of n are the
        # family of k (neither the eigenvalue search nor the normalisation depends on n); the
        # eigenvalue search itself is cached by _shapes, once per (boundary, n, L)
        nb = max(basis["bend_y"].m, basis["bend_z"].m)
        bend = self._base_shapes("bend_y", nb, x, order)
        out = {}
        for kind, n in self._families():
            fb = basis[kind]
            if not n:
                out[kind] = None
                continue
            base = bend[:, :fb.m] if kind in ("bend_y", "bend_z") else self._base_shapes(kind, fb.m, x, order)
            out[kind] = base if not fb.loads else np.concatenate([base, fb.table(x, order) @ fb.C], 1)
        return out

    def _families(self):
        return (("axial", self.axial), ("bend_y", self.bending_y), ("bend_z", self.bending_z),
                ("torsion", self.torsion))

    def _attachment_stations(self, attachments=()):
        """Stations ``x`` of the attachment shapes (sorted, distinct) and the fewest base shapes a
        family must keep to use them: ``attachments`` (body-frame points or stations where the
        scene mounts joint frames; those on the beam) for ``"auto"`` (3) and ``True`` (1), the
        explicit stations (1), none for ``False`` and tethers."""
        mode, L = self.attachment_shapes, self.length
        if self._string or mode is False:
            return (), 0
        if not isinstance(mode, (str, bool)):
            return tuple(sorted({float(a) for a in mode})), 1
        xs = [float(np.ravel(p)[0]) for p in attachments]
        on = sorted(min(max(a, 0.0), L) for a in xs if -1e-12 * L <= a <= L * (1 + 1e-12))
        distinct = [a for i, a in enumerate(on) if i == 0 or a - on[i - 1] > 1e-9 * L]
        return tuple(distinct), AUTO_MIN_EIGENFUNCTIONS if mode == "auto" else 1

    def _basis(self, attachments=()):
        """``{kind: _FamilyBasis}``: each family's base-shape count and attachment shapes for the
        scene's ``attachments`` (see :meth:`_attachment_stations`; docs/formulation.md §7.5)."""
        stations, fewest = self._attachment_stations(attachments)
        stretch = self.strain == "nonlinear" and not self._string and axial_family(self.boundary) == "fixed-free"
        return {kind: _family_basis(kind, self.boundary, stretch, n, self.length, stations, fewest)
                for kind, n in self._families()}

    def _axial_shapes(self, fam, n, x, order):
        """Axial shapes. With the nonlinear strain and a free far end the first one is the
        uniform stretch ``sqrt(3) x / L`` and the rest are eigenfunctions: the eigenfunctions all
        have ``u'(L) = 0``, but the nonlinear strain's natural condition is
        ``u' + (v'^2 + w'^2)/2 = 0`` there, and a basis that cannot foreshorten the tip locks the
        beam (a cantilever with one axial eigenfunction is twice too stiff at 1 % deflection)."""
        if self.strain != "nonlinear" or fam != "fixed-free":
            return harmonic_shapes(fam, n, self.length, x, order)
        return _stretch_and_fixed_free(n, self.length, x, order)

    def _mode_layout(self):
        names, kinds = [], []
        for kind, n in (("axial", self.axial), ("bend_y", self.bending_y), ("bend_z", self.bending_z),
                        ("torsion", self.torsion)):
            for k in range(n):
                names.append(f"{kind}{k + 1}")
                kinds.append(kind)
        return tuple(names), kinds

    def _centerline(self, x, order, basis=None):
        """``(u, v, w, theta)`` shape derivatives of every mode at stations x: ``[len(x), 4, n]``
        (``basis``: as for :meth:`_fields`)."""
        names, kinds = self._mode_layout()
        x = np.atleast_1d(np.asarray(x, float))
        out = np.zeros((x.size, 4, len(names)))
        fields = self._fields(x, order, basis)
        col = {"axial": 0, "bend_y": 1, "bend_z": 2, "torsion": 3}
        j = 0
        for kind in ("axial", "bend_y", "bend_z", "torsion"):
            f = fields[kind]
            if f is None:
                continue
            out[:, col[kind], j:j + f.shape[1]] = f
            j += f.shape[1]
        return out

    def discretize(self, attachments=()) -> FlexData:
        """The beam reduced to :class:`FlexData`. ``attachments``: the body-frame points (or
        stations ``x``) where the scene mounts joint frames on the beam
        (:meth:`flexmb.Scene.attachment_points`), which ``attachment_shapes="auto"`` or ``True``
        puts attachment shapes at."""
        b = self.validated()
        where = f"body '{b.name}'"
        names, _ = b._mode_layout()
        n = len(names)
        L = b.length
        _warn_many_shapes(b)
        basis = b._basis(attachments)
        xq, wq, sec = b._sections(where, sorted({a for fb in basis.values() for a, _ in fb.loads}))
        EA, EIy, EIz, GJ = sec["EA"], sec["EIy"], sec["EIz"], sec["GJ"]
        c0 = b._centerline(xq, 0, basis)  # [nq, 4, n]
        c1 = b._centerline(xq, 1, basis)
        c2 = b._centerline(xq, 2, basis)
        r, m, offs = b._mass_points(xq, wq, sec)
        Phi = np.concatenate([np.stack([c0[:, 0], c0[:, 1] - z[:, None] * c0[:, 3],
                                        c0[:, 2] + y[:, None] * c0[:, 3]], 1) for y, z in offs])
        # strain energy: linear stiffness and nonlinear quadrature
        K = (np.einsum("q,qn,ql->nl", wq * EA, c1[:, 0], c1[:, 0], optimize=True)
             + np.einsum("q,qn,ql->nl", wq * EIz, c2[:, 1], c2[:, 1], optimize=True)
             + np.einsum("q,qn,ql->nl", wq * EIy, c2[:, 2], c2[:, 2], optimize=True)
             + np.einsum("q,qn,ql->nl", wq * GJ, c1[:, 3], c1[:, 3], optimize=True))
        # the nonlinear strain's coupling needs axial freedom: without axial modes the quartic
        # term alone would lock the beam (it cannot foreshorten), so it is dropped there
        nonlinear = b.strain == "nonlinear" and b.axial > 0
        sw, sa, ss = (wq * EA)[:, None, None], c1[:, :1], np.stack([c1[:, 1], c1[:, 2]], 1)
        fd = FlexData(
            name=b.name, mode_names=names, r=r, m=m, Phi=Phi, stiffness=0.5 * (K + K.T),
            damping=np.zeros((n, n)), strain_weight=sw, strain_axial=sa, strain_slope=ss,
            strain_quad=BEAM_STRAIN_QUAD, nonlinear=nonlinear, shape_at=lambda r: b._shape_at(r, basis),
            strain_shapes=lambda x: b._strain_shapes(x, basis), length=L, kind="beam",
        )
        M = fd.mass_matrix()
        if n and np.linalg.eigvalsh(M)[0] <= 0:
            raise SceneError(f"{where}: modal mass matrix is singular (check the section properties)")
        C = _damping_matrix(M, fd.stiffness, b.damping_ratio, b.rayleigh, names, where) if n else np.zeros((0, 0))
        return dataclasses.replace(fd, damping=C)

    def shape_at(self, r):
        """``Phi(r)``, ``Psi(r)`` ``[3, n]`` at body-frame point ``r = (x, y, z)`` (the beam's
        shapes without scene stations; those of a compiled model are its ``FlexData.shape_at``)."""
        return self._shape_at(r, self._basis())

    def _shape_at(self, r, basis):
        x, y, z = float(r[0]), float(r[1]), float(r[2])
        c0 = self._centerline([x], 0, basis)[0]
        c1 = self._centerline([x], 1, basis)[0]
        Phi = np.stack([c0[0], c0[1] - z * c0[3], c0[2] + y * c0[3]])
        Psi = np.stack([c0[3], -c1[2], c1[1]])
        return Phi, Psi

    def strain_shapes(self, x):
        """At station x: ``u', v', w', v'', w'', theta'`` of every mode (``[n]`` each; the beam's
        shapes without scene stations, as :meth:`shape_at`)."""
        return self._strain_shapes(x, self._basis())

    def _strain_shapes(self, x, basis):
        c1 = self._centerline([x], 1, basis)[0]
        c2 = self._centerline([x], 2, basis)[0]
        return {"du": c1[0], "dv": c1[1], "dw": c1[2], "ddv": c2[1], "ddw": c2[2], "dtheta": c1[3]}


@dataclasses.dataclass(frozen=True)
class Tether(Beam):
    """A string or tether along the body ``x`` axis: axial and transverse modes, no bending or
    torsional stiffness. Transverse stiffness comes only from tension, i.e. from the nonlinear
    strain ``eps = u' + (v'^2 + w'^2)/2`` (with ``strain="linear"`` the transverse modes have
    no stiffness at all). Fields as for :class:`Beam` (``E A`` is the axial rigidity;
    ``Iy``, ``Iz``, ``J``, ``G`` and ``torsion`` are not used); ``bending_y`` / ``bending_z`` count
    transverse string modes, and ``boundary`` is ``"fixed-free"`` (default) or ``"fixed-fixed"``.
    """

    boundary: str = "fixed-free"
    bending_y: int = 2
    axial: int = 1
    _string = True
    _boundaries = ("fixed-free", "fixed-fixed")


def _stretch_and_fixed_free(n, L, x, order):
    """``sqrt(3) x / L`` then the first ``n - 1`` fixed-free harmonics (order-th derivative)."""
    x = np.atleast_1d(np.asarray(x, float))
    stretch = np.sqrt(3.0) * {0: x / L, 1: np.ones_like(x) / L}.get(order, np.zeros_like(x))
    rest = harmonic_shapes("fixed-free", n - 1, L, x, order) if n > 1 else np.zeros((x.size, 0))
    return np.concatenate([stretch[:, None], rest], 1)[:, :n]


def _free_free_with_rigid(n, L, x, order):
    """``1``, ``sqrt(3)(2x/L - 1)``, then the elastic free-free beam modes (order-th derivative)."""
    x = np.atleast_1d(np.asarray(x, float))
    cols = []
    if n >= 1:
        cols.append(np.ones_like(x) if order == 0 else np.zeros_like(x))
    if n >= 2:
        cols.append(np.sqrt(3.0) * ((2 * x / L - 1) if order == 0 else (2 / L if order == 1 else 0.0) * np.ones_like(x)))
    if n >= 3:
        cols.append(bending_shapes("free-free", n - 2, L, x, order))
    return np.column_stack(cols) if cols else np.zeros((x.size, 0))


@dataclasses.dataclass(frozen=True)
class Plate:
    """A thin rectangular Kirchhoff plate in the body ``x-y`` plane: transverse deflection ``w``
    along ``z`` and, optionally, in-plane (membrane) displacements ``u``, ``v``.

    The plate covers ``0 <= x <= a``, ``-b/2 <= y <= b/2`` (the joint at the middle of the edge
    ``x = 0``). Every mode is a product ``X_i(x) Y_j(y)`` of beam functions. Transverse: with
    ``boundary="cantilever"`` (clamped along ``x = 0``) ``X`` are clamped-free modes and ``Y``
    free-free ones including the rigid ``1`` and ``y``; with ``"free"`` both are free-free with
    rigid parts and the three rigid products (``1``, ``x``, ``y``) are left out (the joint supplies
    them). In-plane (``u`` and ``v`` alike): ``X`` the stretch ``sqrt(3) x / a`` and fixed-free
    harmonics (cantilever) or free-free functions with rigid parts (free; the in-plane rigid
    motions ``u = 1``, ``v = 1`` and ``v = x`` are left out), ``Y`` free-free with rigid parts.

    Strain energy, by Gauss quadrature (docs/formulation.md §3):

        U = D/2 integral [w_xx^2 + w_yy^2 + 2 nu w_xx w_yy + 2 (1 - nu) w_xy^2]
          + 1/2 integral eps^T A_m eps,   A_m = E h / (1 - nu^2) [[1, nu, 0], [nu, 1, 0], [0, 0, (1 - nu)/2]],

    ``D = E h^3 / 12 (1 - nu^2)``, with the von Karman membrane strains (``strain="nonlinear"``,
    the default) ``eps = (u_x + w_x^2/2, v_y + w_y^2/2, u_y + v_x + w_x w_y)`` or their linear
    parts (``strain="linear"``). As for beams, the stiffening acts through the coupling of ``w``
    with the in-plane modes, so it needs ``membrane_x, membrane_y > 0``; without in-plane modes the
    plate is the linear (small-deflection) Kirchhoff plate. Rotation shapes
    ``Psi = (w_y, -w_x, (v_x - u_y)/2)``.

    Args:
        name, a, b, h: body name, side lengths, thickness.
        E, nu, rho: Young's modulus, Poisson's ratio, density.
        modes_x, modes_y: number of transverse ``X`` and ``Y`` functions (``modes_x * modes_y``
            products, less the rigid ones of a free plate).
        membrane_x, membrane_y: number of in-plane ``X`` and ``Y`` functions (zero: no in-plane
            deformation); ``u`` and ``v`` get ``membrane_x * membrane_y`` products each (less
            the rigid ones of a free plate).
        strain: ``"nonlinear"`` (default; von Karman) or ``"linear"``.
        damping_ratio / rayleigh, points, quadrature: as for :class:`Beam` (points are
            ``(x, y)`` or ``(x, y, z)`` on the mid-plane; quadrature: Gauss points per side).

    Every mode has stiffness (``E, h > 0`` and ``-1 < nu < 1/2`` make both the bending and the
    membrane energy positive definite on the products, rigid ones left out), so no zero-stiffness
    check is needed. As for :class:`Beam`, :meth:`discretize` warns (:class:`PhysicsWarning`)
    past 24 functions in a direction or 64 modes in all (``modes_x * modes_y`` products grow fast).
    """

    name: str
    a: float
    b: float
    h: float
    E: float = 7.0e10
    nu: float = 0.3
    rho: float = 2700.0
    modes_x: int = 3
    modes_y: int = 3
    membrane_x: int = 0
    membrane_y: int = 0
    boundary: str = "cantilever"
    strain: str = "nonlinear"
    damping_ratio: float | Sequence[float] = 0.0
    rayleigh: Sequence[float] | None = None
    points: Mapping[str, Sequence[float]] = dataclasses.field(default_factory=dict)
    quadrature: int | None = None

    def validated(self):
        where = body_where(self.name)
        vals = {}
        for f in ("a", "b", "h", "E", "rho"):
            v = positive(getattr(self, f), f"{where}: field '{f}'")
            vals[f] = v
        nu = float(finite_array(self.nu, (), f"{where}: field 'nu'"))
        if not (-1.0 < nu < 0.5):
            raise SceneError(f"{where}: field 'nu' must lie in (-1, 0.5), got {nu}")
        for f in ("modes_x", "modes_y", "membrane_x", "membrane_y"):
            _count(getattr(self, f), where, f)
        if self.boundary not in ("cantilever", "free"):
            raise SceneError(f"{where}: field 'boundary' must be 'cantilever' or 'free', got {self.boundary!r}")
        if self.strain not in ("nonlinear", "linear"):
            raise SceneError(f"{where}: field 'strain' must be 'nonlinear' or 'linear', got {self.strain!r}")
        pts = {}
        for pname, p in dict(self.points).items():
            p = np.asarray(p, float)
            if p.shape == (2,):
                p = np.array([p[0], p[1], 0.0])
            p = finite_array(p, (3,), f"{where}: point '{pname}'")
            if not (0 <= p[0] <= vals["a"] and abs(p[1]) <= vals["b"] / 2 + 1e-12):
                raise SceneError(f"{where}: point '{pname}' at {p.tolist()} is off the plate")
            pts[pname] = p
        return dataclasses.replace(self, **vals, nu=nu, points=pts)

    def _products(self):
        """``(field, i, j)`` of every mode: ``w`` products, then ``u``, then ``v``."""
        free = self.boundary == "free"
        out = [("w", i, j) for i in range(self.modes_x) for j in range(self.modes_y)
               if not (free and (i, j) in ((0, 0), (1, 0), (0, 1)))]
        for f, rigid in (("u", ((0, 0),)), ("v", ((0, 0), (1, 0)))):
            out += [(f, i, j) for i in range(self.membrane_x) for j in range(self.membrane_y)
                    if not (free and (i, j) in rigid)]
        return out

    def _functions(self, field, x, y, ox, oy, cache):
        """``X`` [Q, nx] and ``Y`` [Q, ny] of a field (``"w"`` or in-plane), derivatives ``ox, oy``.

        ``cache`` (a dict, one per set of points ``(x, y)``) keeps each table of functions, so that
        every family and derivative order is evaluated once (the eigenvalue search behind a
        table of beam functions is cached by _shapes, once per boundary, count and length). The
        transverse and in-plane fields share their free-free tables (the first ``k`` functions of
        ``n`` are the family of ``k``)."""
        x, y = np.atleast_1d(np.asarray(x, float)), np.atleast_1d(np.asarray(y, float)) + self.b / 2
        nx, ny = (self.modes_x, self.modes_y) if field == "w" else (self.membrane_x, self.membrane_y)
        if self.boundary == "free":
            kx, fx = "free", lambda: _free_free_with_rigid(max(self.modes_x, self.membrane_x), self.a, x, ox)
        elif field == "w":
            kx, fx = "clamped", lambda: (bending_shapes("clamped-free", nx, self.a, x, ox) if nx
                                         else np.zeros((x.size, 0)))
        else:
            kx, fx = "stretch", lambda: _stretch_and_fixed_free(nx, self.a, x, ox)
        if ("x", kx, ox) not in cache:
            cache["x", kx, ox] = fx()
        if ("y", oy) not in cache:
            cache["y", oy] = _free_free_with_rigid(max(self.modes_y, self.membrane_y), self.b, y, oy)
        return cache["x", kx, ox][:, :nx], cache["y", oy][:, :ny]

    def _field(self, x, y, ox, oy, cache=None):
        """``d^(ox+oy)/dx^ox dy^oy`` of ``(u, v, w)`` for every mode at points ``(x, y)``:
        ``[Q, 3, n]`` (``cache``: see :meth:`_functions`)."""
        cache = {} if cache is None else cache
        funcs = {f: self._functions(f, x, y, ox, oy, cache) for f in ("u", "v", "w")}
        out = np.zeros((np.size(x), 3, len(self._products())))
        for k, (f, i, j) in enumerate(self._products()):
            X, Y = funcs[f]
            out[:, "uvw".index(f), k] = X[:, i] * Y[:, j]
        return out

    def shape_at(self, r):
        x, y, cache = float(r[0]), float(r[1]), {}
        Phi = self._field(x, y, 0, 0, cache)[0]
        dx, dy = self._field(x, y, 1, 0, cache)[0], self._field(x, y, 0, 1, cache)[0]
        Psi = np.stack([dy[2], -dx[2], 0.5 * (dx[1] - dy[0])])
        return Phi, Psi

    def strain_shapes(self, xy):
        """At mid-plane point ``(x, y)``: first derivatives ``u_x, u_y, v_x, v_y, w_x, w_y`` and
        second ``w_xx, w_yy, w_xy`` of every mode (``[n]`` each)."""
        x, y, cache = float(xy[0]), float(xy[1]), {}
        dx, dy = self._field(x, y, 1, 0, cache)[0], self._field(x, y, 0, 1, cache)[0]
        return {"u_x": dx[0], "u_y": dy[0], "v_x": dx[1], "v_y": dy[1], "w_x": dx[2], "w_y": dy[2],
                "w_xx": self._field(x, y, 2, 0, cache)[0, 2], "w_yy": self._field(x, y, 0, 2, cache)[0, 2],
                "w_xy": self._field(x, y, 1, 1, cache)[0, 2]}

    def _quadrature_points(self):
        """Gauss points per side: ``quadrature``, by default ``max(16, 2 n + 10)`` with ``n`` the
        largest function count of a direction."""
        n = max(self.modes_x, self.modes_y, self.membrane_x, self.membrane_y)
        return int(self.quadrature or max(16, 2 * n + 10))

    def _grid(self):
        """Gauss points of the mid-plane (``nq x nq``, raveled) ``x, y`` and weights ``w``."""
        g, wg = np.polynomial.legendre.leggauss(self._quadrature_points())
        xq, wx = 0.5 * self.a * (g + 1), 0.5 * self.a * wg
        yq, wy = 0.5 * self.b * g, 0.5 * self.b * wg
        X, Y = np.meshgrid(xq, yq, indexing="ij")
        return X.ravel(), Y.ravel(), np.outer(wx, wy).ravel()

    def mass_properties(self):
        """Mass, centre of mass (body frame) and inertia about it of the undeformed plate: those
        of the mass points of :meth:`discretize`, without computing any mode."""
        p = self.validated()
        x, y, w = p._grid()
        return _rigid_properties(np.stack([x, y, 0 * x], -1), p.rho * p.h * w)

    def _shape_counts(self):
        """Number of functions per direction and field, ``{"modes_x": n, ...}`` (those with
        functions), and ``"modes"``: the number of modal coordinates (products)."""
        out = {f: getattr(self, f) for f in ("modes_x", "modes_y", "membrane_x", "membrane_y") if getattr(self, f)}
        return {**out, "modes": len(self._products())}

    def _discretize_seconds(self):
        """Estimated seconds of :meth:`discretize` by the measured cost model (``_COST_SECONDS``):
        the ``x`` beam functions (clamped-free, or free-free less the two rigid ones) and the ``y``
        ones (free-free) on the ``nq x nq`` grid of :meth:`_grid`."""
        nx = max(self.modes_x, self.membrane_x) - 2 if self.boundary == "free" else self.modes_x
        ny = max(self.modes_y, self.membrane_y) - 2
        nq = self._quadrature_points()
        return _cost_seconds(max(nx, 0) + max(ny, 0), len(self._products()), nq * nq, nq)

    def discretize(self, attachments=()) -> FlexData:
        """The plate reduced to :class:`FlexData` (``attachments``: accepted as for
        :meth:`Beam.discretize` and not used: plates have no attachment shapes)."""
        p = self.validated()
        modes = p._products()
        n = len(modes)
        _warn_many_shapes(p)
        x, y, w = p._grid()
        c = {}  # one table per family and derivative order (see _functions)
        F0, Fx, Fy = p._field(x, y, 0, 0, c), p._field(x, y, 1, 0, c), p._field(x, y, 0, 1, c)
        Wxx, Wyy, Wxy = p._field(x, y, 2, 0, c)[:, 2], p._field(x, y, 0, 2, c)[:, 2], p._field(x, y, 1, 1, c)[:, 2]
        Dm = p.E * p.h**3 / (12 * (1 - p.nu**2))
        quad = lambda a_, b_: np.einsum("q,qn,ql->nl", w, a_, b_, optimize=True)  # noqa: E731
        K = Dm * (quad(Wxx, Wxx) + quad(Wyy, Wyy) + p.nu * (quad(Wxx, Wyy) + quad(Wyy, Wxx))
                  + 2 * (1 - p.nu) * quad(Wxy, Wxy))
        # membrane: linear strains (u_x, v_y, u_y + v_x), slopes (w_x, w_y), stiffness A_m
        lin = np.stack([Fx[:, 0], Fy[:, 1], Fy[:, 0] + Fx[:, 1]], 1)
        Am = p.E * p.h / (1 - p.nu**2) * np.array([[1, p.nu, 0], [p.nu, 1, 0], [0, 0, (1 - p.nu) / 2]])
        K = K + np.einsum("q,qcn,cd,qdl->nl", w, lin, Am, lin, optimize=True)
        has_membrane = any(f != "w" for f, _, _ in modes)
        names = tuple(f"{f}{i + 1}_{j + 1}" for f, i, j in modes)
        nqs = x.size if has_membrane else 0
        fd = FlexData(
            name=p.name, mode_names=names, r=np.stack([x, y, 0 * x], -1), m=p.rho * p.h * w, Phi=F0,
            stiffness=0.5 * (K + K.T), damping=np.zeros((n, n)),
            strain_weight=(w[:, None, None] * Am)[:nqs], strain_axial=lin[:nqs],
            strain_slope=np.stack([Fx[:, 2], Fy[:, 2]], 1)[:nqs], strain_quad=PLATE_STRAIN_QUAD,
            nonlinear=p.strain == "nonlinear" and has_membrane, shape_at=p.shape_at,
            strain_shapes=p.strain_shapes, length=p.a, width=p.b, kind="plate",
        )
        M = fd.mass_matrix()
        if n and np.linalg.eigvalsh(M)[0] <= 0:
            raise SceneError(f"body '{p.name}': modal mass matrix is singular")
        C = _damping_matrix(M, fd.stiffness, p.damping_ratio, p.rayleigh, names, f"body '{p.name}'") if n else np.zeros((0, 0))
        return dataclasses.replace(fd, damping=C)


@dataclasses.dataclass(frozen=True)
class ModalBody:
    """A flexible body from user-supplied modes, e.g. exported from a finite-element model.

    Args:
        name: body name.
        positions: sample points (mass points) ``[Q, 3]`` in the body frame.
        masses: their masses ``[Q]``.
        shapes: translation mode shapes at the samples ``[Q, 3, n]``.
        stiffness: modal stiffness ``[n, n]`` (symmetric positive semi-definite).
        rotation_shapes: optional rotation shapes at the samples ``[Q, 3, n]`` (needed only where
            a child joint is mounted; zero otherwise).
        mode_names: names of the modal coordinates (default ``mode1, mode2, ...``).
        damping_ratio / rayleigh: as for :class:`Beam`.
        points: named points; each must coincide with a sample point.

    Modes of zero stiffness are accepted: they may be rigid-body modes of the exported model
    (then the body's joint must not free the same motion, or the mass matrix is singular; that
    combination is not checked).
    """

    name: str
    positions: np.ndarray
    masses: np.ndarray
    shapes: np.ndarray
    stiffness: np.ndarray
    rotation_shapes: np.ndarray | None = None
    mode_names: Sequence[str] | None = None
    damping_ratio: float | Sequence[float] = 0.0
    rayleigh: Sequence[float] | None = None
    points: Mapping[str, Sequence[float]] = dataclasses.field(default_factory=dict)

    def validated(self):
        where = body_where(self.name)
        r = finite_array(self.positions, None, f"{where}: field 'positions'")
        if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] == 0:
            raise SceneError(f"{where}: field 'positions' must have shape [Q, 3], got {r.shape}")
        Q = r.shape[0]
        m = finite_array(self.masses, (Q,), f"{where}: field 'masses'")
        if np.any(m <= 0):
            raise SceneError(f"{where}: field 'masses' must be positive")
        Phi = finite_array(self.shapes, None, f"{where}: field 'shapes'")
        if Phi.ndim != 3 or Phi.shape[:2] != (Q, 3):
            raise SceneError(f"{where}: field 'shapes' must have shape [{Q}, 3, n], got {Phi.shape}")
        n = Phi.shape[2]
        K = finite_array(self.stiffness, (n, n), f"{where}: field 'stiffness'")
        if not np.allclose(K, K.T, atol=1e-10 * max(1.0, np.abs(K).max(initial=0.0))):
            raise SceneError(f"{where}: field 'stiffness' is not symmetric")
        if n and np.linalg.eigvalsh(0.5 * (K + K.T))[0] < -1e-9 * max(1.0, np.abs(K).max()):
            raise SceneError(f"{where}: field 'stiffness' is not positive semi-definite")
        Psi = (np.zeros_like(Phi) if self.rotation_shapes is None else
               finite_array(self.rotation_shapes, Phi.shape, f"{where}: field 'rotation_shapes'"))
        names = tuple(self.mode_names) if self.mode_names is not None else tuple(f"mode{k + 1}" for k in range(n))
        if len(names) != n or len(set(names)) != n or not all(isinstance(s, str) and s for s in names):
            raise SceneError(f"{where}: field 'mode_names' must be {n} distinct non-empty strings")
        pts = {}
        for pname, p in dict(self.points).items():
            p = finite_array(p, (3,), f"{where}: point '{pname}'")
            pts[pname] = p
        out = dataclasses.replace(self, positions=r, masses=m, shapes=Phi, stiffness=0.5 * (K + K.T),
                                  rotation_shapes=Psi, mode_names=names, points=pts)
        for pname, p in pts.items():
            out._sample(p, f"point '{pname}'")
        return out

    def _sample(self, p, what):
        d = np.linalg.norm(np.asarray(self.positions) - p, axis=1)
        i = int(np.argmin(d))
        scale = max(1.0, float(np.abs(self.positions).max()))
        if d[i] > 1e-9 * scale:
            raise SceneError(f"body '{self.name}': {what} at {list(p)} is not one of the sample points "
                             "(the modes are only known there)")
        return i

    def mass_properties(self):
        """Mass, centre of mass (body frame) and inertia about it of the undeformed body (its
        sample points)."""
        b = self.validated()
        return _rigid_properties(b.positions, b.masses)

    def shape_at(self, r):
        i = self._sample(np.asarray(r, float), "a joint or point")
        return self.shapes[i], self.rotation_shapes[i]

    def discretize(self, attachments=()) -> FlexData:
        """The body as :class:`FlexData`, its modes as given (``attachments``: accepted as for
        :meth:`Beam.discretize` and not used)."""
        b = self.validated()
        n = b.shapes.shape[2]
        fd = FlexData(
            name=b.name, mode_names=b.mode_names, r=b.positions, m=b.masses, Phi=b.shapes,
            stiffness=b.stiffness, damping=np.zeros((n, n)), strain_weight=np.zeros((0, 0, 0)),
            strain_axial=np.zeros((0, 0, n)), strain_slope=np.zeros((0, 2, n)),
            strain_quad=np.zeros((0, 2, 2)), nonlinear=False,
            shape_at=b.shape_at, strain_shapes=None,
        )
        M = fd.mass_matrix()
        if n and np.linalg.eigvalsh(M)[0] <= 1e-14 * max(1.0, np.abs(M).max()):
            raise SceneError(f"body '{b.name}': the modal mass matrix is singular (modes not independent)")
        C = _damping_matrix(M, b.stiffness, b.damping_ratio, b.rayleigh, b.mode_names, f"body '{b.name}'")
        return dataclasses.replace(fd, damping=C)


FLEXIBLE_TYPES = (Beam, Plate, ModalBody)  # Tether is a Beam
