"""Linearisation and modal analysis (docs/formulation.md §10).

About a reference ``(q0, u0)`` at time ``t`` — a static equilibrium, a steady spin, or any state
of a trajectory — the motion is written in **minimal coordinates** ``x = [dq; du]``, ``nv``
entries each:

* a scalar coordinate (joint angle or displacement, Euler angle, modal coordinate) is perturbed
  additively, ``q = q0 + dq``;
* a quaternion rotation (four entries of ``q``, three of ``u``) is perturbed in a local chart
  in the body frame, ``q = q0 * exp(dtheta / 2)`` (Hamilton product, ``exp`` of the pure
  quaternion ``(0, dtheta / 2)``): three rotation-vector entries ``dtheta``, consistent with
  ``u`` being the body angular velocity (``qdot = q * (0, omega) / 2``);
* prescribed coordinates follow their motion (they are functions of ``t``, not perturbed);
  locked ones are not coordinates.

``dq`` is measured from the reference motion (``q0`` moving with ``u0``), so that

    d/dt [dq; du] = A [dq; du] + B effort + [0; udot0],
    A = [[Kq, U], [d udot/d dq, d udot/d u]],   B = [[O], [d udot/d effort]] = [[O], [M^-1]],

with ``Kq = 0`` on scalar coordinates and ``Kq = -[omega0]x`` on a quaternion's three entries
(a body-frame chart seen from a body turning at ``omega0``); ``udot0`` is the acceleration at
the reference (zero at an equilibrium). The derivatives are ``jax.jacfwd`` of the public
:func:`flexmb.forward_dynamics` (its derivative rule: the implicit function theorem), jitted once
per model structure and shared with the Newton iteration of :func:`equilibrium`.

The second-order form in the same coordinates, ``M ddq + C dq' + K dq = effort``, follows from
``du = dq' - Kq dq``: ``M = (d udot/d effort)^-1``, ``C = -M (Kq + A_uu)``, ``K = -M (A_uq -
A_uu Kq)``. Gyroscopic (skew) terms of a spinning system are in ``C``; centrifugal softening and
geometric stiffening in ``K``.

:func:`modes` solves the first-order eigenproblem ``A v = lambda v`` (NumPy ``eig``, valid for
damped and gyroscopic systems alike): oscillatory modes are the pairs ``lambda = -zeta omega +-
i omega sqrt(1 - zeta^2)``, sorted by ``omega = |lambda|``; zero (rigid-body) eigenvalues and
real ones (overdamped, or divergent where positive) are reported apart.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .core import quat_multiply
from .model import Loads, Model, State, check_state, resolve_loads
from .scene import SceneError
from ._dynamics import forward_dynamics

_AXES = ("x", "y", "z")


# ---------------------------------------------------------------------------------------------
# the chart
# ---------------------------------------------------------------------------------------------
def _exp_half(v):
    """The unit quaternion ``exp((0, v) / 2) = (cos(|v|/2), sin(|v|/2) v/|v|)``, smooth at
    ``v = 0`` (series there), traced."""
    a2 = jnp.sum(v * v, -1, keepdims=True)
    small = a2 < 1e-12
    a = jnp.sqrt(jnp.where(small, 1.0, a2))
    w = jnp.where(small, 1.0 - a2 / 8.0, jnp.cos(a / 2))
    s = jnp.where(small, 0.5 - a2 / 48.0, jnp.sin(a / 2) / a)
    return jnp.concatenate([w, s * v], -1)


def _retract(model: Model, q0, dq):
    """``q0`` moved by the chart coordinates ``dq`` (``u``-shaped): ``q0 + dq`` on scalar
    coordinates, ``q0 * exp(dtheta / 2)`` on quaternions."""
    st = model.topo.state
    q = q0
    if len(st.scalar_q):
        q = q.at[st.scalar_q].add(dq[st.scalar_u])
    if len(st.quat_q):
        q = q.at[st.quat_q].set(quat_multiply(q0[st.quat_q], _exp_half(dq[st.quat_u])))
    return q


def _chart_names(model: Model) -> tuple:
    """``(joint, coordinate)`` of each chart entry (``u``'s order); a quaternion's three are
    ``(joint, "rotation.x")`` ... (body-frame axes of the chart)."""
    names = list(model.coordinate_names())
    for qu in model.topo.state.quat_u:
        for k, i in enumerate(qu):
            j, c = names[i]
            names[i] = (j, f"{c}.{_AXES[k]}")
    return tuple(names)


def _kinematic_block(model: Model, u0) -> np.ndarray:
    """``Kq``: ``d dq/dt = Kq dq + du``; ``-[omega0]x`` on each quaternion, zero elsewhere."""
    nv = model.nv
    Kq = np.zeros((nv, nv))
    u0 = np.asarray(u0, float)
    for qu in model.topo.state.quat_u:
        w = u0[qu]
        Kq[np.ix_(qu, qu)] = -np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    return Kq


def _apply(model: Model, state: State, dq, du=None) -> State:
    """``state`` moved by chart coordinates ``dq`` and rates ``du`` (NumPy in, State out)."""
    q = _retract(model, jnp.asarray(state.q), jnp.asarray(np.asarray(dq, float), state.q.dtype))
    u = state.u if du is None else state.u + jnp.asarray(np.asarray(du, float), state.u.dtype)
    return State(q, u)


# ---------------------------------------------------------------------------------------------
# the traced program: accelerations and their Jacobians, one compile per model structure
# ---------------------------------------------------------------------------------------------
def _add_loads(a: Loads | None, b: Loads | None) -> Loads | None:
    if a is None or b is None:
        return b if a is None else a
    add = lambda x, y: y if x is None else (x if y is None else x + y)  # noqa: E731
    return Loads(add(a.effort, b.effort), add(a.point_force, b.point_force), add(a.body_torque, b.body_torque))


def _jacobians(model: Model, q0, u0, t, loads, args, controls):
    """``udot`` at the reference and its derivatives with respect to the chart coordinates, the
    rates and an added joint effort (``jax.jacfwd`` through :func:`forward_dynamics`)."""
    zero = jnp.zeros(model.nv, u0.dtype)

    def udot(dq, du, e):
        s = State(_retract(model, q0, dq), u0 + du)
        ld = loads
        if controls is not None:
            out = controls(t, s, args)
            if not isinstance(out, Loads):
                raise SceneError(f"linearize: controls must return a flexmb.Loads, got {type(out).__name__}")
            ld = _add_loads(ld, resolve_loads(model, out, u0.dtype))
        ld = _add_loads(ld, Loads(effort=e))
        return forward_dynamics(model, s, t, ld).udot

    a0 = udot(zero, zero, zero)
    Aq, Au, Bu = jax.jacfwd(udot, argnums=(0, 1, 2))(zero, zero, zero)
    return a0, Aq, Au, Bu


_jacobians_jit = jax.jit(_jacobians, static_argnums=(6,))


def _prepare(model: Model, state: State, t, loads, controls, what: str):
    if not isinstance(model, Model):
        raise SceneError(f"{what}: expected a flexmb.Model, got {type(model).__name__}")
    if model.cut_names:
        raise SceneError(f"{what}: scenes with cut joints (closed loops: {list(model.cut_names)}) are not "
                         "supported: their tree coordinates are not independent (linearise a tree, or "
                         "eliminate the loop's dependent coordinates by hand)")
    check_state(model, state)
    if state.q.ndim != 1:
        raise SceneError(f"{what}: expected one state, got a batch of shape {state.q.shape[:-1]}")
    if controls is not None and not callable(controls):
        raise SceneError(f"{what}: argument 'controls' must be a function (t, state, args) -> Loads, got {controls!r}")
    dtype = state.u.dtype
    return resolve_loads(model, loads, dtype), jnp.asarray(t, dtype)


def _evaluate(model, state, t, loads, args, controls):
    a0, Aq, Au, Bu = _jacobians_jit(model, state.q, state.u, t, loads, args, controls)
    return tuple(np.asarray(x, float) for x in (a0, Aq, Au, Bu))


# ---------------------------------------------------------------------------------------------
# linearisation
# ---------------------------------------------------------------------------------------------
class Linearization(eqx.Module):
    """The linearised motion about a reference state (:func:`linearize`); NumPy arrays.

    ``d/dt [dq; du] = A [dq; du] + B effort + [0; udot]`` in the chart coordinates ``dq``
    (module docstring), and the same as ``M ddq + C dq' + K dq = effort (- M udot)``.

    Attributes:
        A: ``[2 nv, 2 nv]`` first-order system matrix (rows and columns ``[dq; du]``).
        B: ``[2 nv, nv]`` input matrix of joint efforts on the free coordinates (``u``'s order).
        M, C, K: ``[nv, nv]`` mass, damping + gyroscopic and stiffness matrices of the
            second-order form (efforts enter it with the identity).
        udot: ``[nv]`` accelerations at the reference (zero at an equilibrium: otherwise ``A``
            is the frozen-time Jacobian of a moving state).
        names: ``(joint, coordinate)`` of each chart entry (a quaternion's three entries are
            ``(joint, "rotation.x")``, ``.y``, ``.z``: body-frame axes); the rows of ``A`` are
            these coordinates, then their rates.
        state, t: the reference; model: the model.
    """

    A: np.ndarray
    B: np.ndarray
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    udot: np.ndarray
    names: tuple = eqx.field(static=True)
    state: State
    t: float = eqx.field(static=True)
    model: Model

    @property
    def n(self) -> int:
        """Number of first-order states, ``2 nv``."""
        return self.A.shape[0]

    def perturbed(self, x, scale: float = 1.0) -> State:
        """The reference state moved by a first-order vector ``x = [dq; du]`` (``scale * x``;
        quaternions through ``q0 * exp(dtheta / 2)``)."""
        x = scale * np.asarray(x, float)
        nv = self.model.nv
        if x.shape != (2 * nv,):
            raise SceneError(f"Linearization.perturbed: x must have shape ({2 * nv},), got {x.shape}")
        return _apply(self.model, self.state, x[:nv], x[nv:])


def linearize(model: Model, state: State, t=0.0, *, loads: Loads | None = None, controls=None,
              args=None) -> Linearization:
    """Linearise the motion about ``state`` at time ``t`` in minimal coordinates.

    Args:
        model, state, t: the reference (any state: an equilibrium from :func:`equilibrium`, a
            steady spin, a state of a trajectory).
        loads: constant applied loads at the reference (e.g. the efforts that hold it).
        controls: ``controls(t, state, args) -> Loads`` as in :func:`flexmb.simulate`: the
            closed loop is linearised (its loads are added to ``loads``).
        args: the control law's arguments.

    Returns:
        :class:`Linearization`: ``A``, ``B`` (efforts), ``M, C, K``, the reference's ``udot``
        and the coordinate names. One compiled program per model structure (and control law);
        new states, times, loads and parameter values reuse it. Scenes with cut joints are
        refused (:class:`flexmb.SceneError`).
    """
    loads, tt = _prepare(model, state, t, loads, controls, "linearize")
    a0, Aq, Au, Bu = _evaluate(model, state, tt, loads, args, controls)
    nv = model.nv
    Kq = _kinematic_block(model, state.u)
    A = np.block([[Kq, np.eye(nv)], [Aq, Au]])
    B = np.vstack([np.zeros((nv, nv)), Bu])
    M = np.linalg.inv(Bu)
    M = 0.5 * (M + M.T)
    C = -M @ (Kq + Au)
    K = -M @ (Aq - Au @ Kq)
    return Linearization(A, B, M, C, K, a0, _chart_names(model), state, float(t), model)


# ---------------------------------------------------------------------------------------------
# equilibrium
# ---------------------------------------------------------------------------------------------
def _select(model: Model, free, what: str) -> np.ndarray:
    """Chart indices of ``free``: None (all), or names: ``(joint, coordinate)`` (a quaternion's
    ``"rotation"`` or one of ``"rotation.x"`` ...), a joint's or flexible body's name (all its
    coordinates)."""
    base, chart = model.coordinate_names(), _chart_names(model)
    if free is None:
        return np.arange(model.nv)
    if isinstance(free, (str, tuple)) and not (isinstance(free, tuple) and free and isinstance(free[0], tuple)):
        free = [free]
    idx = []
    for item in free:
        if isinstance(item, str):
            hit = [i for i, (j, _) in enumerate(base) if j == item]
            if not hit:
                raise SceneError(f"{what}: argument 'free': no joint or flexible body '{item}' has free "
                                 f"coordinates (joints: {sorted({j for j, _ in base})})")
        elif isinstance(item, tuple) and len(item) == 2:
            hit = [i for i in range(len(base)) if base[i] == item or chart[i] == item]
            if not hit:
                avail = sorted({c for j, c in base if j == item[0]} | {c for j, c in chart if j == item[0]})
                raise SceneError(f"{what}: argument 'free': unknown coordinate {item} (joint '{item[0]}' "
                                 f"has {avail})")
        else:
            raise SceneError(f"{what}: argument 'free': give names, (joint, coordinate) or a joint's "
                             f"name, got {item!r}")
        idx.extend(hit)
    return np.unique(np.asarray(idx, int))


def _with_spin(model: Model, state: State, spin) -> State:
    if spin is None:
        return state
    if not isinstance(spin, dict):
        raise SceneError("equilibrium: argument 'spin' must be {joint: {coordinate: rate}} or {joint: rate}")
    u = np.array(state.u, float)
    names = model.coordinate_names()
    for j, val in spin.items():
        coords = val if isinstance(val, dict) else None
        if coords is None:
            avail = sorted({c for jj, c in names if jj == j})
            if len(avail) != 1:
                raise SceneError(f"equilibrium: argument 'spin': joint '{j}' has free coordinates {avail}; "
                                 "give {coordinate: rate}")
            coords = {avail[0]: val}
        for c, r in coords.items():
            sl = model.u_slice(j, c)
            u[sl] = np.reshape(np.asarray(r, float), -1)
    return State(state.q, jnp.asarray(u, state.u.dtype))


def equilibrium(model: Model, state: State, t=0.0, *, free=None, spin=None, loads: Loads | None = None,
                controls=None, args=None, tol: float = 1e-12, max_iter: int = 50) -> State:
    """A steady state: the ``free`` coordinates moved until their accelerations vanish, with the
    rates ``u`` held fixed.

    Solves ``udot_f(q, u, t) = 0`` for the chart coordinates ``q_f`` of the ``free`` coordinates
    (rows and unknowns the same set; the other coordinates stay where ``state`` puts them and
    their accelerations are not solved: :func:`linearize`'s ``udot`` shows them) by Newton's
    method with the Jacobian of :func:`linearize` (the same compiled program) and minimum-norm
    steps (least squares), so neutral directions (a free hub angle, a floating body's position)
    are left where they are. With ``u = 0`` this is a static equilibrium; with the rates held
    (``spin``) a steady motion: e.g. a beam on a hub whose angle is prescribed ``theta = W t``
    is steady in the rotating frame, and its axial coordinates find their centrifugally
    stretched equilibrium; a free hub held at ``spin={"hub": W}`` likewise.

    Args:
        free: coordinates to solve for: None (all), or a list of ``(joint, coordinate)`` names
            (flexible bodies' modes by body: ``("blade", "axial_1")``; a quaternion's
            ``"rotation"``, or ``"rotation.x"`` for one axis) and joint or body names (all
            their coordinates).
        spin: rates to set before solving, ``{joint: {coordinate: rate}}`` or ``{joint: rate}``.
        loads, controls, args: as in :func:`linearize` (loads held constant).
        tol: converged when the Newton step is at most ``tol * max(1, |q_f|)`` (infinity norms)
            and the residual has fallen to ``sqrt(tol)`` of the first one (or of
            ``|J| max(|q_f|, tol)``, whichever is larger: the round-off floor).
        max_iter: Newton iterations at most.

    Returns:
        the :class:`flexmb.State` at equilibrium (``u`` as held).

    Raises:
        SceneError: unknown coordinate; no convergence in ``max_iter`` iterations, or no move of
            the free coordinates that reduces the residual (e.g. a floating body in gravity) —
            naming the coordinate with the largest residual.
    """
    loads, tt = _prepare(model, state, t, loads, controls, "equilibrium")
    idx = _select(model, free, "equilibrium")
    state = _with_spin(model, state, spin)
    names = _chart_names(model)
    nv = model.nv
    dq_total = np.zeros(nv)
    r0n = None
    s = state
    for it in range(int(max_iter) + 1):
        a0, Aq, _, _ = _evaluate(model, s, tt, loads, args, controls)
        r = a0[idx]
        J = Aq[np.ix_(idx, idx)]
        rn = float(np.max(np.abs(r))) if len(r) else 0.0
        if not np.isfinite(rn):
            raise SceneError(f"equilibrium: the accelerations are not finite after {it} Newton steps")
        r0n = rn if r0n is None else r0n
        qn = float(np.max(np.abs(dq_total[idx]))) if len(idx) else 0.0
        floor = max(r0n, float(np.max(np.abs(J))) * max(qn, tol) if J.size else 0.0)
        step = np.linalg.lstsq(J, -r, rcond=1e-13)[0] if len(idx) else np.zeros(0)
        sn = float(np.max(np.abs(step))) if len(step) else 0.0
        small_step = sn <= tol * max(1.0, qn)
        small_res = rn <= math.sqrt(tol) * floor
        if small_step and small_res:
            if sn:
                d = np.zeros(nv)
                d[idx] = step
                s = _apply(model, s, d)
            return s
        k = int(idx[np.argmax(np.abs(r))])
        where = f"largest residual udot = {float(a0[k]):.3e} at coordinate {names[k]}"
        if small_step:
            raise SceneError(f"equilibrium: no equilibrium reachable by moving the free coordinates "
                             f"(the residual is not reduced by any move of them; {where})")
        if it == max_iter:
            raise SceneError(f"equilibrium: Newton did not converge in {max_iter} iterations (last step "
                             f"{sn:.3e}, tol {tol:g}); {where}")
        d = np.zeros(nv)
        d[idx] = step
        dq_total += d
        s = _apply(model, s, d)
    raise AssertionError("unreachable")


# ---------------------------------------------------------------------------------------------
# modes
# ---------------------------------------------------------------------------------------------
class Modes(eqx.Module):
    """Eigen-solution of a :class:`Linearization` (:func:`modes`); NumPy arrays.

    Oscillatory modes (one of each complex pair ``lambda, conj(lambda)``, ``Im lambda > 0``),
    sorted by natural frequency:

    Attributes:
        omega: natural frequencies ``|lambda|`` [rad/s]; hz: the same in Hz.
        zeta: damping ratios ``-Re lambda / |lambda|`` (negative: a growing oscillation).
        omega_d: damped frequencies ``Im lambda`` [rad/s]; eigenvalues: ``lambda``.
        vectors: ``[2 nv, k]`` eigenvectors ``[dq; du]``, scaled so that the largest ``|dq|``
            entry is 1 and real.
        real_eigenvalues, real_vectors: real non-zero eigenvalues (negative: overdamped decay
            rates; positive: divergence, e.g. buckling or an inverted pendulum), by ``|lambda|``.
        rigid_eigenvalues, rigid_vectors: eigenvalues with ``|lambda| <= zero_tol``
            (rigid-body and neutral motions).
        zero_tol: the threshold used; names: the chart coordinates (:class:`Linearization`).
        linearization: what was solved.
    """

    omega: np.ndarray
    hz: np.ndarray
    zeta: np.ndarray
    omega_d: np.ndarray
    eigenvalues: np.ndarray
    vectors: np.ndarray
    real_eigenvalues: np.ndarray
    real_vectors: np.ndarray
    rigid_eigenvalues: np.ndarray
    rigid_vectors: np.ndarray
    zero_tol: float = eqx.field(static=True)
    names: tuple = eqx.field(static=True)
    linearization: Linearization

    def __len__(self) -> int:
        return len(self.omega)

    @property
    def stable(self) -> bool:
        """No eigenvalue with ``Re lambda > zero_tol`` (no growing motion, to first order)."""
        lam = np.concatenate([self.eigenvalues, self.real_eigenvalues])
        return bool(np.all(lam.real <= self.zero_tol))

    def _vectors(self, kind):
        table = {"oscillatory": self.vectors, "real": self.real_vectors, "rigid": self.rigid_vectors}
        if kind not in table:
            raise SceneError(f"Modes: kind must be one of {list(table)}, got {kind!r}")
        return table[kind]

    def vector(self, k: int, kind: str = "oscillatory") -> np.ndarray:
        """The complex chart displacement ``dq`` of mode ``k`` (``[nv]``, largest entry 1)."""
        V = self._vectors(kind)
        if not -V.shape[1] <= k < V.shape[1]:
            raise SceneError(f"Modes: there are {V.shape[1]} {kind} modes, asked for mode {k}")
        return V[: len(self.names), k]

    def shape(self, k: int, amplitude: float = 0.1, phase: float = 0.0, kind: str = "oscillatory") -> State:
        """The reference state displaced along mode ``k``: ``amplitude * Re(v e^{i phase})``
        (coordinates and rates; the largest coordinate entry of the mode is ``amplitude`` at
        ``phase = 0``). Draw it on the deformed bodies with ``flexmb.plot.frame(model,
        modes.shape(k), t)``."""
        self.vector(k, kind)  # checks k
        v = self._vectors(kind)[:, k]
        return self.linearization.perturbed(np.real(v * np.exp(1j * phase)), amplitude)


def _normalised(V, nv):
    """Columns scaled so that the largest-modulus coordinate entry is real and 1."""
    V = np.array(V, complex)
    for k in range(V.shape[1]):
        p = V[:nv, k] if np.any(V[:nv, k]) else V[:, k]
        i = int(np.argmax(np.abs(p)))
        V[:, k] /= p[i]
    return V


def modes(lin_or_model, state: State | None = None, t=0.0, *, zero_tol: float | None = None,
          **kwargs) -> Modes:
    """Natural frequencies, damping ratios and mode shapes.

    Args:
        lin_or_model: a :class:`Linearization`, or a :class:`flexmb.Model` (then ``state``, ``t``
            and ``kwargs`` — ``loads``, ``controls``, ``args`` — go to :func:`linearize`).
        zero_tol: eigenvalues with ``|lambda|`` at most this are rigid-body (zero) modes;
            default ``1e-6 * max(1, max |lambda|)`` (round-off splits a rigid body's double zero
            eigenvalue into ``~ sqrt(eps |A|)``).

    The first-order eigenproblem ``A v = lambda v`` is solved with NumPy's ``eig`` (LAPACK
    ``geev``), so damping and gyroscopic coupling (a spinning system) need no special form.
    Complex pairs with ``|Im lambda| <= 1e-7 |lambda|`` count as real (critically damped).
    """
    if isinstance(lin_or_model, Linearization):
        if state is not None or kwargs:
            raise SceneError("modes: a Linearization was given; 'state' and the linearize arguments are not used")
        lin = lin_or_model
    elif isinstance(lin_or_model, Model):
        if state is None:
            raise SceneError("modes: give the state to linearise about (modes(model, state, t))")
        lin = linearize(lin_or_model, state, t, **kwargs)
    else:
        raise SceneError(f"modes: expected a flexmb.Linearization or flexmb.Model, got {type(lin_or_model).__name__}")
    nv = lin.model.nv
    lam, V = np.linalg.eig(lin.A)
    mag = np.abs(lam)
    ztol = float(zero_tol) if zero_tol is not None else 1e-6 * max(1.0, float(mag.max(initial=0.0)))
    rigid = mag <= ztol
    real = ~rigid & (np.abs(lam.imag) <= 1e-7 * mag)
    osc = ~rigid & ~real & (lam.imag > 0)
    io = np.nonzero(osc)[0]
    io = io[np.argsort(mag[io], kind="stable")]
    ir = np.nonzero(real)[0]
    ir = ir[np.argsort(mag[ir], kind="stable")]
    iz = np.nonzero(rigid)[0]
    lo = lam[io]
    om = np.abs(lo)
    return Modes(om, om / (2 * np.pi), -lo.real / om, lo.imag, lo, _normalised(V[:, io], nv),
                 lam[ir].real, np.real(_normalised(V[:, ir], nv)), lam[iz], _normalised(V[:, iz], nv),
                 ztol, lin.names, lin)
