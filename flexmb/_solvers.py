"""Solvers by name, the IMEX split of a scene's modal oscillators, and the rule of
``simulate(solver="auto")`` (docs/performance.md, "Speed against accuracy").

**Names.** :func:`solver_by_name` accepts Diffrax's class names in any case (``"tsit5"``,
``"Dopri8"``, ``"kvaerno5"``, ``"kencarp4"``...) and ``"rk4"``, the classical fixed-step
Runge–Kutta method of game and robotics engines (:class:`RK4`).

**IMEX split** (the KenCarp solvers, ``MultiTerm(explicit, implicit)``). A flexible body's
modal coordinates ``delta`` obey ``M_dd delta'' + C delta' + K delta = (coupling)``; the
stiff part of a flexible scene is these oscillators, whose highest frequencies (axial and high
bending shapes) reach 1e3–1e5 rad/s. The implicit term is each body's own linear oscillator
with its whole strain energy ``U`` (with the nonlinear strain, the axial–bending coupling is as
stiff as the axial modes) and the modal masses as the coupled system sees them, the modal block
``M^-1_dd`` of the inverse mass matrix at the initial state (:func:`modal_mass_inverse`):

    f_I(q, u) = (d delta/dt = delta_dot,  d delta_dot/dt = -M^-1_dd (dU/d delta + C delta_dot))

on the free modal coordinates (zero elsewhere), and the explicit term is the rest, ``f - f_I``:
the order-N dynamics are evaluated once per stage, exactly as for an explicit solver, and the
implicit stages solve a system of the modal coordinates alone. The split is exact
(``f_E + f_I = f``); what stays explicit is the change of ``M^-1`` with the configuration and
the velocity terms, slow for a structure that bends but does not fold.

**Rule of ``"auto"``.** An explicit solver on lightly damped modes of frequency ``omega`` is
stable only for ``omega h <= c``, ``c`` the reach of its stability region along the ray of the
mode's eigenvalue (``c ~ 0.5`` for Tsit5 on undamped modes: :func:`stability_reach`), so over
``T`` it takes at least ``omega_max T / c`` steps. The tolerance alone needs steps of about
``h_tol = rtol^(1/5) 2 pi / omega_1`` to follow the slowest flexible mode ``omega_1`` (a
5th-order method's steps per period). When stability, not accuracy, sets the step by more than
:data:`STIFF_RATIO` (``omega_max h_tol / c``), the stiff mode is damped (damping ratio at least
:data:`STIFF_DAMPING`, e.g. stiffness-proportional damping) and the tolerance is loose (``rtol``
at least :data:`IMEX_TIGHTEST_RTOL`), ``"auto"`` takes the IMEX solver :data:`AUTO_IMPLICIT`;
otherwise Tsit5. The work-precision runs (docs/performance.md, "Speed against accuracy") say
why: a lightly damped stiff mode that the manoeuvre excites above the tolerance must be
resolved by any solver, and at tight tolerances the implicit solvers' error estimates (order
reduction on the stiff components) hold them to more steps than Tsit5's stability limit, which
is itself then far more accurate than asked. Rigid scenes are never stiff by this measure (joint springs are not
estimated). The choice and its reason are on the trajectory
(``Trajectory.solver``, ``Trajectory.solver_reason``).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import ClassVar

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from .core import strain_energy
from ._dynamics import forward_dynamics_unchecked
from .model import Loads, Model, State
from .perf import is_traced
from .scene import SceneError

#: the explicit solver of ``"auto"`` and the implicit (IMEX) one it takes for stiff scenes
AUTO_EXPLICIT = "tsit5"
AUTO_IMPLICIT = "kencarp4"
#: ``"auto"`` goes implicit when stability would cut the explicit step below what the tolerance
#: needs by more than this factor (docs/performance.md, "Speed against accuracy")
STIFF_RATIO = 10.0
#: ... and the stiff modes are damped at least this much: lightly damped stiff modes that a
#: manoeuvre excites above the tolerance must be resolved by an implicit solver too, whose
#: error estimate then holds it to smaller steps than the explicit one
STIFF_DAMPING = 0.3
#: ... and the tolerance is no tighter than this: below it the IMEX solver's error estimate
#: (order reduction on the stiff components) takes more steps than the explicit stability limit
IMEX_TIGHTEST_RTOL = 1e-4

_RK4_TABLEAU = diffrax.ButcherTableau(
    a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
    b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
    # embedded: the midpoint method (its second stage is RK4's), an order-2 error estimate
    b_error=np.array([1 / 6, 1 / 3 - 1.0, 1 / 3, 1 / 6]),
    c=np.array([0.5, 0.5, 1.0]),
)


class RK4(diffrax.AbstractERK):
    """The classical 4th-order Runge–Kutta method (4 stages), the fixed-step integrator of
    game and robotics engines; use it with ``adaptive=False`` and ``dt0``. Its embedded
    midpoint rule gives an order-2 error estimate should it be run adaptively. Saved times
    between steps are interpolated by a cubic Hermite polynomial."""

    tableau: ClassVar[diffrax.ButcherTableau] = _RK4_TABLEAU
    interpolation_cls: ClassVar = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

    def order(self, terms):
        del terms
        return 4


_IMEX = (diffrax.KenCarp3, diffrax.KenCarp4, diffrax.KenCarp5, diffrax.Sil3)


def _registry() -> dict:
    out = {}
    for name in dir(diffrax):
        cls = getattr(diffrax, name)
        if (isinstance(cls, type) and issubclass(cls, diffrax.AbstractSolver)
                and not name.startswith("Abstract") and _ode_solver(cls)):
            out[name.lower()] = cls
    out["rk4"] = RK4
    return out


def _ode_solver(cls) -> bool:
    """Diffrax solvers of ordinary differential equations (not the SDE-only ones)."""
    return issubclass(cls, (diffrax.AbstractRungeKutta, diffrax.Euler, diffrax.AbstractImplicitSolver))


SOLVERS = _registry()


def solver_by_name(name) -> diffrax.AbstractSolver | str:
    """A solver from its name (Diffrax's class names in any case, ``"rk4"``) or ``"auto"``
    (returned as is); a solver instance passes through."""
    if isinstance(name, diffrax.AbstractSolver):
        return name
    if not isinstance(name, str):
        raise SceneError(f"expected a Diffrax solver or its name, got {name!r}")
    if name.lower() == "auto":
        return "auto"
    cls = SOLVERS.get(name.lower())
    if cls is None:
        raise SceneError(f"unknown Diffrax solver {name!r} (one of 'auto', "
                         f"{', '.join(repr(k) for k in sorted(SOLVERS))})")
    return cls()


def solver_name(solver) -> str:
    """The name :func:`solver_by_name` reads back."""
    return type(solver).__name__.lower()


def is_imex(solver) -> bool:
    """Whether the solver takes an ``(explicit, implicit)`` pair of terms."""
    return isinstance(solver, _IMEX)


# -- the modal oscillators ---------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ModalOscillators:
    """The free modal coordinates' oscillators (module docstring), one block per flexible body.

    Attributes:
        blocks: ``(body, slot, columns, q_index, u_index)`` per body: its slot, which of the
            slot's modal coordinates are free, and their entries of ``q`` and ``u``;
        mass_inverse, stiffness, damping: per body ``M0^-1``, ``K`` and ``C`` on those
            coordinates (traced with the model's parameters).
    """

    blocks: tuple
    mass_inverse: tuple
    stiffness: tuple
    damping: tuple


def modal_oscillators(model: Model) -> ModalOscillators:
    """The oscillators of every flexible body's free modal coordinates (module docstring)."""
    topo = model.topo
    st, ndof0 = topo.state, topo.state.ndof - topo.flex.n_modes
    blocks, minv, stiff, damp = [], [], [], []
    for s, name in zip(topo.flex.flexible_slots, topo.flex.names):
        s = int(s)
        n = topo.flex.data[name].n_modes
        c = np.asarray([k for k in range(n) if st.v_slot[s, ndof0 + k] >= 0], int)
        if not c.size:
            continue
        M0 = jnp.einsum("klii->kl", model.modal_B[s])[np.ix_(c, c)]
        blocks.append((name, s, c, st.q_slot[s, ndof0 + c].astype(int), st.v_slot[s, ndof0 + c].astype(int)))
        minv.append(jnp.linalg.inv(M0))
        stiff.append(model.modal_stiffness[s][np.ix_(c, c)])
        damp.append(model.modal_damping[s][np.ix_(c, c)])
    return ModalOscillators(tuple(blocks), tuple(minv), tuple(stiff), tuple(damp))


def modal_mass_inverse(model: Model, osc: ModalOscillators, state: State, t) -> jax.Array:
    """The modal–modal block of ``M^-1`` at ``state`` ``[m, m]`` (all free modal coordinates,
    in the order of ``osc.blocks``): the inverse of the Schur complement
    ``M_dd - M_dr M_rr^-1 M_rd``, i.e. each body's modal mass as the coupled system sees it
    (a tip body, a carried beam, a free hub included). Forward dynamics are linear in the
    joint efforts, so it is their derivative with respect to the modal efforts (``m``
    forward-mode products of the order-N dynamics, once per solve)."""
    ui = np.concatenate([b[4] for b in osc.blocks])
    zero = jnp.zeros(model.topo.state.nv, state.u.dtype)

    def udot(e):
        return forward_dynamics_unchecked(model, state, t, Loads(effort=zero.at[ui].set(e))).udot[ui]

    return jax.jacfwd(udot)(jnp.zeros(ui.size, state.u.dtype))


def implicit_term(model: Model, osc: ModalOscillators, mass_inverse: jax.Array):
    """``f_I(t, y, args)`` of the IMEX split on the ODE state ``y = (q, u, w[, W])``:
    ``d delta/dt = delta_dot``, ``d delta_dot/dt = -M^-1_dd (dU/d delta + C delta_dot)`` over
    all free modal coordinates, with ``U`` each body's whole strain energy
    (:func:`flexmb.core.strain_energy`: with the nonlinear strain the axial–bending coupling
    ``EA u' v'`` is as stiff as the axial modes and is kept implicit) and ``M^-1_dd``
    :func:`modal_mass_inverse` at the initial state."""
    n_modes = model.topo.flex.n_modes
    qi = np.concatenate([b[3] for b in osc.blocks])
    ui = np.concatenate([b[4] for b in osc.blocks])

    def f(t, y, args):
        q, u = y[0], y[1]
        forces = []
        for (name, s, c, bq, bu), C in zip(osc.blocks, osc.damping):
            full = lambda x: jnp.zeros(n_modes, q.dtype).at[c].set(x)  # noqa: E731
            forces.append(jax.grad(lambda x: strain_energy(model, s, full(x)))(q[bq]) + C @ u[bu])
        dq = jnp.zeros_like(q).at[qi].set(u[ui])
        du = jnp.zeros_like(u).at[ui].set(-(mass_inverse @ jnp.concatenate(forces)))
        return (dq, du) + tuple(jnp.zeros_like(x) for x in y[2:])

    return f


def imex_terms(model: Model, field, state: State, t0) -> diffrax.MultiTerm:
    """``MultiTerm(ODETerm(f - f_I), ODETerm(f_I))`` for the KenCarp solvers (a scene with no
    free modal coordinate has ``f_I = 0``: the solver is then its explicit method)."""
    osc = modal_oscillators(model)
    if not osc.blocks:
        fi = lambda t, y, args: jax.tree.map(jnp.zeros_like, y)  # noqa: E731
    else:
        fi = implicit_term(model, osc, modal_mass_inverse(model, osc, state, t0))

    def fe(t, y, args):
        full, imp = field(t, y, args), fi(t, y, args)
        return tuple(a - b for a, b in zip(full, imp))

    return diffrax.MultiTerm(diffrax.ODETerm(fe), diffrax.ODETerm(fi))


# -- the stiffness estimate --------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def stability_reach(solver_cls: type, damping_ratio: float = 0.0) -> float:
    """How far the stability region of an explicit Runge–Kutta method reaches along the ray
    ``z = omega h (-zeta + i sqrt(1 - zeta^2))`` of a mode with damping ratio ``zeta``: the
    largest ``omega h`` below which ``|R(z)| <= 1`` (``R`` the stability function,
    ``1 + z b^T (I - z A)^-1 1``). Tsit5: 0.48 undamped, 1.9 at 1 % damping."""
    tab = solver_cls.tableau
    s = len(tab.c) + 1
    A = np.zeros((s, s))
    for i, row in enumerate(tab.a_lower):
        A[i + 1, :len(row)] = row
    ray = -damping_ratio + 1j * np.sqrt(max(0.0, 1.0 - damping_ratio ** 2))
    for x in np.linspace(1e-3, 10.0, 10_000):
        z = x * ray
        if abs(1 + z * tab.b_sol @ np.linalg.solve(np.eye(s) - z * A, np.ones(s))) > 1 + 1e-12:
            return float(x)
    return 10.0


@dataclasses.dataclass(frozen=True)
class Stiffness:
    """The estimate behind ``solver="auto"`` (module docstring).

    Attributes:
        omega_max, omega_min: highest and lowest modal frequency [rad/s] of any flexible
            body's own oscillator (``M0 x'' + K x = 0``); body_max: the body with the highest;
            damping_ratio: that mode's damping ratio;
        reach: the explicit solver's stability reach ``c`` on that mode;
        step_tolerance: ``h_tol`` [s]; ratio: ``omega_max h_tol / c``; stiff: ``ratio > STIFF_RATIO``;
        implicit_pays: stiff, the stiff mode damped at least :data:`STIFF_DAMPING` and ``rtol``
            no tighter than :data:`IMEX_TIGHTEST_RTOL`.
    """

    omega_max: float
    omega_min: float
    body_max: str
    damping_ratio: float
    reach: float
    step_tolerance: float
    ratio: float
    stiff: bool
    implicit_pays: bool


def stiffness_estimate(model: Model, rtol: float, explicit=diffrax.Tsit5) -> Stiffness | None:
    """The stiffness estimate of a scene's modal oscillators at tolerance ``rtol`` (module
    docstring); None for a rigid scene or traced parameters."""
    if is_traced(model.modal_B, model.modal_stiffness, model.modal_damping, rtol):
        return None
    osc = modal_oscillators(model)
    if not osc.blocks:
        return None
    hi, lo, body, zeta = 0.0, np.inf, "", 0.0
    for (name, *_), Mi, K, C in zip(osc.blocks, osc.mass_inverse, osc.stiffness, osc.damping):
        n = K.shape[0]
        Mi, K, C = np.asarray(Mi), np.asarray(K), np.asarray(C)
        lam = np.linalg.eigvals(np.block([[np.zeros((n, n)), np.eye(n)], [-Mi @ K, -Mi @ C]]))
        w = np.abs(lam)
        pos = w > 1e-9 * max(1.0, w.max(initial=0.0))
        if not pos.any():
            continue
        k = int(np.argmax(np.where(pos, w, -1.0)))
        if w[k] > hi:
            hi, body, zeta = float(w[k]), name, float(min(1.0, -lam[k].real / w[k]))
        lo = min(lo, float(w[pos].min()))
    if not hi:
        return None
    reach = stability_reach(explicit, round(max(zeta, 0.0), 4))
    h_tol = float(rtol) ** 0.2 * 2 * np.pi / lo
    ratio = hi * h_tol / reach
    stiff = ratio > STIFF_RATIO
    pays = stiff and zeta >= STIFF_DAMPING and float(rtol) >= IMEX_TIGHTEST_RTOL
    return Stiffness(hi, lo, body, zeta, reach, h_tol, ratio, stiff, pays)


def choose_solver(model: Model, rtol) -> tuple[diffrax.AbstractSolver, str]:
    """``(solver, reason)`` of ``solver="auto"`` (module docstring)."""
    est = stiffness_estimate(model, rtol)
    explicit = SOLVERS[AUTO_EXPLICIT]()
    if est is None:
        why = ("traced parameters or tolerance: no stiffness estimate" if model.topo.flex.n_modes
               else "rigid scene: no modal stiffness")
        return explicit, f"auto: {AUTO_EXPLICIT} ({why})"
    detail = (f"highest modal frequency {est.omega_max:.3g} rad/s (body '{est.body_max}', damping "
              f"ratio {est.damping_ratio:.2g}) x step the tolerance needs {est.step_tolerance:.3g} s "
              f"/ {AUTO_EXPLICIT}'s stability reach {est.reach:.2g} = {est.ratio:.3g}")
    if est.implicit_pays:
        return SOLVERS[AUTO_IMPLICIT](), (f"auto: {AUTO_IMPLICIT} (stiff: {detail} > {STIFF_RATIO:g}; "
                                          "the modal oscillators are integrated implicitly)")
    if est.stiff and est.damping_ratio < STIFF_DAMPING:
        return explicit, (f"auto: {AUTO_EXPLICIT} (stiff: {detail} > {STIFF_RATIO:g}, but the stiff mode's "
                          f"damping ratio {est.damping_ratio:.2g} is below {STIFF_DAMPING:g}: an implicit solver "
                          "would have to resolve it as well)")
    if est.stiff:
        return explicit, (f"auto: {AUTO_EXPLICIT} (stiff: {detail} > {STIFF_RATIO:g}, but rtol {float(rtol):g} is "
                          f"tighter than {IMEX_TIGHTEST_RTOL:g}, where the IMEX solver takes more steps than "
                          f"{AUTO_EXPLICIT}'s stability limit)")
    return explicit, f"auto: {AUTO_EXPLICIT} (not stiff: {detail} <= {STIFF_RATIO:g})"
