"""Simulation on Diffrax: the first-order system of the free coordinates and rates, with an
accuracy audit of every run.

The ODE state is ``y = (q, u, w, W)``: free coordinates (quaternions as four entries), their
rates, the work ``w`` dissipated by joint dampers and structural damping and the work ``W``
done on the system by joint efforts, applied loads and prescribed motions. Its vector field is

    dq/dt = position_derivative(q, u)      (rates; quat * (0, omega) / 2 for quaternions)
    du/dt = forward_dynamics(q, u, t, loads = controls(t, state, args)).udot   (order-N)
    dw/dt = sum c qdot^2 + deltadot^T C deltadot
    dW/dt = effort . u + sum_points F . v + sum_bodies tau . omega + Lambda_p . qdot_p

(``Lambda_p`` the multipliers, i.e. the actuator efforts, of the prescribed coordinates).

Accuracy audit (docs/checks.md): with ``E = K + P`` the energy, the balance ``B = E + w - W``
is constant along the exact solution, so ``energy_residual = (B - B(ts[0])) / scale`` (``scale``: the range of the energies and works over the run) measures the integration
error of every run at no extra cost; ``error_estimate=True`` also runs the solve at tolerances
100 times tighter (the same compiled program) and keeps the differences ``q_error``,
``u_error``. :func:`simulate` warns (:class:`flexmb.AccuracyWarning`) when either says the
answer cannot be trusted, when tolerances are loose (above 1e-3) or below what the dtype
reaches, and (once) when it runs in float32.

Solvers are data: any ``diffrax.AbstractSolver``, or its name (:func:`flexmb.solver_by_name`:
``"tsit5"``, ``"dopri8"``, ``"kvaerno5"``, ``"kencarp4"``, ``"rk4"``...). The IMEX solvers
(KenCarp) integrate each flexible body's linear modal oscillator implicitly and the rest of the
dynamics explicitly (:mod:`flexmb._solvers`); the fully implicit ones (Kvaerno) take the
Jacobian of the whole vector field by forward-mode autodiff, once per step. ``solver="auto"``
takes Tsit5 unless a stiffness estimate (highest modal frequency x the step the tolerance
needs, over the explicit solver's stability reach) says stability would cut its step more than
tenfold, the stiff modes are damped and the tolerance is loose (rtol >= 1e-4), and then KenCarp4; the choice and its reason are
``Trajectory.solver`` and ``Trajectory.solver_reason`` (the work-precision evidence:
docs/performance.md, "Speed against accuracy"). Steps are adaptive (PID controller) unless
``dt0`` is given with ``adaptive=False``.

Failure is loud: a failed solve raises :class:`SimulationError` saying when and why (the step
limit, a step-size collapse, or which input went NaN or inf: the state, a control effort, a
prescribed motion; :mod:`flexmb._checks`). ``throw=False`` returns the partial trajectory with
a per-sample ``status`` and ``reason`` instead (for batched use; ``Trajectory.failure()``
says it in words). Inside ``jit``/``vmap`` an error is raised through ``equinox.error_if``
(the message then cannot carry the time: use ``throw=False`` and read ``failed_at``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import warnings
from collections.abc import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._checks import SimulationError, check_table, first_code, input_flags, runtime_checks
from ._constraints import project
from ._dynamics import forward_dynamics, forward_dynamics_unchecked
from ._outputs import beam_strain, energy, energy_from_kinematics
from ._solvers import choose_solver, imex_terms, is_imex, solver_by_name, solver_name
from .core import (
    body_velocities, joint_coordinates, kinematics, loop_residual_from_poses, point_kinematics,
    position_derivative, rayleigh_power,
)
from .model import Loads, Model, State, check_state, resolve_loads
from .perf import is_traced
from .scene import AccuracyWarning, PhysicsWarning, SceneError
from .scene._errors import traced_call

#: Diffrax's result codes in words (the others: Diffrax's own message).
_REASONS = {
    "max_steps_reached": "the step limit (max_steps) was reached",
    "dt_min_reached": "the step size collapsed below dtmin",
    "nonfinite": "the state became NaN or inf",
    "singular": "the dynamics became singular",
}
_N_DIFFRAX = len(diffrax.RESULTS._index_to_message)
_NONFINITE = _N_DIFFRAX  # status of a solve whose saved state went NaN without a Diffrax code

#: Thresholds of the accuracy warnings (docs/checks.md).
LOOSE_TOLERANCE = 1e-3
ENERGY_RESIDUAL_WARN = 1e-3
ERROR_ESTIMATE_WARN = 1e-2  # relative to the coordinate's largest value over the run
TETHER_COMPRESSION_TOL = 1e-9
#: the fewest saved times :func:`simulate` compiles for (:func:`save_bucket`)
MIN_SAVE_BUCKET = 16
GIMBAL_TOL = 1e-6  # |cos(middle angle)| of an Euler joint below which simulate stops
PROBE_STEP = 1e-9  # relative to the time span: where a failed solve's rejected steps are probed
_warned_float32 = []


def _diffrax_reason(code: int) -> str:
    names = {int(item._value): key for key, item in diffrax.RESULTS._name_to_item.items()}
    key = names.get(code, "")
    return _REASONS.get(key, diffrax.RESULTS._index_to_message[code].split("\n")[0])


def _reason_table(model: Model, loads_key: Loads | None) -> tuple:
    """Reason ``i`` of a trajectory in words: Diffrax's codes, the non-finite state, then the
    check messages of :func:`flexmb._checks.check_table` (an input found NaN or inf)."""
    base = tuple(_diffrax_reason(i) if i else "" for i in range(_N_DIFFRAX))
    checks = check_table(model, loads_key).messages[1:]
    return base + (_REASONS["nonfinite"],) + tuple(f"{m} (where the solver stopped)" for m in checks)


class Trajectory(eqx.Module):
    """A simulation's result over the saved times ``ts`` (leading axis ``T`` on every array).

    Attributes:
        ts: saved times ``[T]``; q, u: free coordinates and rates ``[T, nq]``, ``[T, nv]``.
        dissipated: work dissipated by joint dampers and structural damping since ``t0`` ``[T]``.
        work: work done on the system by joint efforts, applied loads and prescribed motions
            since ``t0`` ``[T]`` (``audit=True``).
        energy_residual: the energy balance ``(E + dissipated - work)`` minus its value at
            ``ts[0]``, over ``scale`` ``[T]`` (zero for the exact solution; ``audit=True``).
        q_error, u_error: ``q``, ``u`` minus a solve at 100 times tighter tolerances ``[T, nq]``,
            ``[T, nv]`` (``error_estimate=True``; else ``[T, 0]``).
        kinetic, potential: energies ``[T]`` (``total`` = their sum).
        body_position, body_attitude: body-frame origins ``[T, N, 3]`` and attitudes
            ``[T, N, 3, 3]``; point_position, point_velocity: named points ``[T, P, 3]``.
        udot: accelerations ``[T, nv]``; reaction_force, reaction_torque: joint constraint
            wrenches ``[T, N, 3]`` (inertial frame); effort: applied joint efforts ``[T, nv]``.
        cut_force, cut_torque: cut-joint wrenches on each cut's child at its frame B ``[T, C, 3]``;
        loop_residual: the cut-constraint rows ``g`` ``[T, r]`` (position drift of closed loops).
        status: 0 on success, else a Diffrax result code (``len(diffrax.RESULTS)``: the saved
            state went NaN or inf); reason: index into ``reasons`` of why it failed (0: it did
            not; :meth:`failure` in words); failed_at: time reached.
        solver, solver_reason: the solver's name and why it was used (``solver="auto"``: the
            stiffness estimate, :func:`flexmb._solvers.choose_solver`).
        body_names, joint_names, point_names, cut_names: the model's names (scene order);
        q_index, v_index: ``{(joint, coordinate): (offset, size)}`` into ``q`` and ``u``.
    """

    ts: jax.Array
    q: jax.Array
    u: jax.Array
    dissipated: jax.Array
    kinetic: jax.Array
    potential: jax.Array
    body_position: jax.Array
    body_attitude: jax.Array
    point_position: jax.Array
    point_velocity: jax.Array
    udot: jax.Array
    reaction_force: jax.Array
    reaction_torque: jax.Array
    effort: jax.Array
    status: jax.Array
    failed_at: jax.Array
    num_steps: jax.Array
    cut_force: jax.Array
    cut_torque: jax.Array
    loop_residual: jax.Array
    work: jax.Array
    energy_residual: jax.Array
    q_error: jax.Array
    u_error: jax.Array
    reason: jax.Array
    body_names: tuple = eqx.field(static=True)
    joint_names: tuple = eqx.field(static=True)
    point_names: tuple = eqx.field(static=True)
    cut_names: tuple = eqx.field(static=True)
    q_index: dict = eqx.field(static=True)
    v_index: dict = eqx.field(static=True)
    reasons: tuple = eqx.field(static=True, default=())
    solver: str = eqx.field(static=True, default="")
    solver_reason: str = eqx.field(static=True, default="")

    @property
    def total(self):
        return self.kinetic + self.potential

    @property
    def ok(self):
        return self.status == 0

    def state(self, i) -> State:
        return State(self.q[..., i, :], self.u[..., i, :])

    def coordinate(self, joint: str, coordinate: str, rate: bool = False):
        """History of one joint coordinate (or its rate) ``[T]`` (``[T, 4]`` for a quaternion)."""
        q_index, v_index = self.q_index, self.v_index
        index = v_index if rate else q_index
        if (joint, coordinate) not in index:
            raise SceneError(f"trajectory: joint '{joint}' has no free coordinate '{coordinate}'")
        i0, n = index[(joint, coordinate)]
        arr = self.u if rate else self.q
        return arr[..., i0] if n == 1 else arr[..., i0:i0 + n]

    def point(self, name: str, velocity: bool = False):
        """History of a named point's inertial position (or velocity) ``[T, 3]``."""
        names = self.point_names
        if name not in names:
            raise SceneError(f"trajectory: unknown point '{name}' (points: {list(names)})")
        arr = self.point_velocity if velocity else self.point_position
        return arr[..., names.index(name), :]

    def body(self, name: str):
        """``(position [T, 3], attitude [T, 3, 3])`` of a body's frame."""
        names = self.body_names
        if name not in names:
            raise SceneError(f"trajectory: unknown body '{name}' (bodies: {list(names)})")
        i = names.index(name)
        return self.body_position[..., i, :], self.body_attitude[..., i, :, :]

    def reaction(self, joint: str):
        """``(force [T, 3], torque [T, 3])`` the joint exerts on its child body (for a cut
        joint: at the child's frame B)."""
        names, cuts = self.joint_names, self.cut_names
        if joint in cuts:
            i = cuts.index(joint)
            return self.cut_force[..., i, :], self.cut_torque[..., i, :]
        if joint not in names:
            raise SceneError(f"trajectory: unknown joint '{joint}' (joints: {list(names) + list(cuts)})")
        i = names.index(joint)
        return self.reaction_force[..., i, :], self.reaction_torque[..., i, :]


    def failure(self):
        """Why the solve failed, in words, with the time (``""`` on success); an array of
        strings for a batch of trajectories."""
        reason, t = np.asarray(self.reason), np.asarray(self.failed_at)
        words = [f"failed at t = {tt:.6g}: {self.reasons[int(r)]}" if r else ""
                 for r, tt in zip(reason.ravel(), t.ravel())]
        return words[0] if reason.ndim == 0 else np.array(words, dtype=object).reshape(reason.shape)

    def audit(self) -> dict:
        """The accuracy audit in numbers: the largest ``|energy_residual|`` and, if estimated,
        the largest ``|q_error|`` and ``|u_error|`` (NaN when not computed)."""
        def peak(x):
            x = np.asarray(x)
            return float(np.nanmax(np.abs(x))) if x.size and np.isfinite(x).any() else float("nan")
        return {"energy_residual": peak(self.energy_residual), "q_error": peak(self.q_error),
                "u_error": peak(self.u_error)}

Controls = Callable[[jax.Array, State, object], Loads]


def _controls_loads(model: Model, controls, t, s, args, dtype):
    """``controls(t, state, args)`` as array loads (names resolved), or None."""
    if controls is None:
        return None
    loads = traced_call(controls, "controls(t, state, args)", t, s, args)
    if not isinstance(loads, Loads):
        raise SceneError(f"controls must return a flexmb.Loads, got {type(loads).__name__} "
                         "(e.g. return flexmb.Loads(effort=...))")
    return resolve_loads(model, loads, dtype)


def _input_power(model: Model, s: State, t, loads, coords, d):
    """Power of the joint efforts, applied loads and prescribed motions: ``effort . u + sum F .
    v_point + sum tau . omega + Lambda_p . qdot_p``."""
    topo = model.topo
    p = jnp.sum(d.multipliers * coords.qd[topo.names.slot_of_body])  # qdot = 0 on locked coordinates
    if loads is None:
        return p
    if loads.effort is not None:
        p = p + jnp.dot(loads.effort, s.u)
    if loads.point_force is not None or loads.body_torque is not None:
        kin = kinematics(model, s, t, accelerations=False)
        if loads.point_force is not None:
            p = p + jnp.sum(loads.point_force * point_kinematics(model, kin)[1])
        if loads.body_torque is not None:
            p = p + jnp.sum(loads.body_torque * body_velocities(model, kin)[1])
    return p


def vector_field(model: Model, controls: Controls | None = None, audit: bool = True,
                 gimbal: bool = False, lock_stop: bool = False):
    """The ODE right-hand side ``f(t, (q, u, w, W), args)`` used by :func:`simulate` (``W``, the
    input work, only with ``audit``). The run-time checks are :func:`simulate`'s own, except
    gimbal lock of Euler-angle joints (a modelling error, not a failed sample), raised here
    with ``gimbal`` (an ``equinox.error_if``). ``lock_stop`` (what :func:`simulate` uses)
    instead returns zero accelerations within :data:`GIMBAL_TOL` of gimbal lock, where the
    accelerations are singular, so that the step ends finite and :func:`_gimbal_event` stops
    the solve and names the joint."""

    def f(t, y, args):
        q, u = y[0], y[1]
        s = State(q, u)
        loads = _controls_loads(model, controls, t, s, args, u.dtype)
        d = forward_dynamics_unchecked(model, s, t, loads)
        coords = joint_coordinates(model, s, t)
        udot = d.udot
        if lock_stop and model.topo.state.euler_joints:  # (the event of _gimbal_event stops the solve there)
            slots = np.array([sl for sl, _ in model.topo.state.euler_joints], int)
            udot = jnp.where(jnp.any(jnp.abs(jnp.cos(coords.q[slots, 4])) < GIMBAL_TOL), 0.0, udot)
        for slot, joint in model.topo.state.euler_joints if gimbal else ():
            udot = eqx.error_if(udot, jnp.abs(jnp.cos(coords.q[slot, 4])) < GIMBAL_TOL,
                                f"simulate: joint '{joint}': the Euler-angle attitude is singular (middle "
                                "angle at +-90 degrees, gimbal lock); use the default quaternion rotation")
        out = (position_derivative(model, s), udot, rayleigh_power(model, coords))
        return out + ((_input_power(model, s, t, loads, coords, d),) if audit else ())

    return f


def _normalise_quaternions(model: Model, q):
    idx = model.topo.state.quat_q
    if not len(idx):
        return q
    qq = q[..., idx]
    return q.at[..., idx].set(qq / jnp.linalg.norm(qq, axis=-1, keepdims=True))


def _outputs(model: Model, ts, q, u, controls, args):
    """The outputs at the saved times, one time after another (``lax.map``, not ``vmap``: the
    batching rule of the chunked dynamics, :func:`flexmb.perf.chunked`, would trace the whole
    dynamics again in Python, seconds of a first result, for a few dozen evaluations that cost
    microseconds each)."""
    topo = model.topo

    def one(t, q, u):
        s = State(q, u)
        loads = _controls_loads(model, controls, t, s, args, u.dtype)
        d = forward_dynamics_unchecked(model, s, t, loads)
        kin = kinematics(model, s, t, accelerations=False)
        e = energy_from_kinematics(model, kin)
        pp, pv = point_kinematics(model, kin)
        sb = topo.names.slot_of_body
        g = loop_residual_from_poses(model, kin.T, kin.D, kin.coords.q[:, 6:]) if topo.cuts.n_rows \
            else jnp.zeros(0, q.dtype)
        return e.kinetic, e.potential, kin.D[sb], kin.T[sb], pp, pv, d.udot, d.reaction_force, \
            d.reaction_torque, d.effort, d.cut_force, d.cut_torque, g

    return jax.lax.map(lambda a: one(*a), (ts, q, u))


def _energies(model: Model, ts, q, u):
    return jax.lax.map(lambda a: (lambda e: (e.kinetic, e.potential))(energy(model, State(a[1], a[2]), a[0])),
                       (ts, q, u))


def _number(value, name, *, positive=False, nonnegative=False, integer=False, minimum=None):
    """A concrete scalar argument of :func:`simulate`, checked (a :class:`SceneError` naming it)."""
    if integer:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise SceneError(f"simulate: argument '{name}' must be an integer, got {value!r}")
        if minimum is not None and value < minimum:
            raise SceneError(f"simulate: argument '{name}' must be at least {minimum}, got {value}")
        return int(value)
    if is_traced(value):
        return value
    try:
        v = float(np.asarray(value).reshape(()))
    except (TypeError, ValueError):
        raise SceneError(f"simulate: argument '{name}' must be a number, got {value!r}") from None
    if not np.isfinite(v):
        raise SceneError(f"simulate: argument '{name}' must be finite, got {v}")
    if positive and v <= 0:
        raise SceneError(f"simulate: argument '{name}' must be positive, got {v}")
    if nonnegative and v < 0:
        raise SceneError(f"simulate: argument '{name}' must be non-negative, got {v}")
    return value


def _check_tolerances(rtol, atol, dtype, adaptive):
    """Warn when the tolerances are loose or below what ``dtype`` can reach, and once for float32."""
    if dtype == jnp.float32 and not _warned_float32:
        _warned_float32.append(True)
        warnings.warn("simulate: running in float32 (jax_enable_x64 is off): about 7 significant "
                      "digits; enable float64 with jax.config.update('jax_enable_x64', True)",
                      AccuracyWarning, stacklevel=3)
    if not adaptive or is_traced(rtol, atol):
        return
    r, a = float(rtol), float(atol)
    if max(r, a) > LOOSE_TOLERANCE:
        warnings.warn(f"simulate: loose tolerances (rtol={r:g}, atol={a:g} > {LOOSE_TOLERANCE:g}): an "
                      "explicit solver can then be stable and still far off (check energy_residual, or "
                      "pass error_estimate=True)", AccuracyWarning, stacklevel=3)
    eps = float(jnp.finfo(dtype).eps)
    if r < 10 * eps:
        warnings.warn(f"simulate: rtol={r:g} is below what {jnp.dtype(dtype).name} can reach "
                      f"(machine epsilon {eps:.1e}): the solver will take tiny steps or fail",
                      AccuracyWarning, stacklevel=3)


def simulate(model: Model, state: State, t1: float, *, t0: float = 0.0, ts=None,
             n_save: int = 101, solver: diffrax.AbstractSolver | str = "auto", dt0=None,
             adaptive: bool = True, rtol: float = 1e-8, atol: float = 1e-8, dtmin=None,
             max_steps: int = 100_000, controls: Controls | None = None, args=None,
             adjoint: diffrax.AbstractAdjoint | str = "checkpoint", progress: bool = False,
             throw: bool = True, outputs: bool = True, projection: bool = False,
             audit: bool = True, error_estimate: bool = False) -> Trajectory:
    """Integrate the scene from ``state`` at ``t0`` to ``t1``.

    Args:
        t1, t0: end and start time (``t1 < t0`` integrates backwards; ``t1 == t0`` returns
            the initial state).
        ts: times to save (default ``n_save >= 2`` evenly spaced from ``t0`` to ``t1``); they
            must run from ``t0`` towards ``t1`` without leaving ``[t0, t1]``.
        solver: a Diffrax solver, its name (``"tsit5"``, ``"kencarp4"``, ``"rk4"``...), or
            ``"auto"`` (see module docstring; the choice is ``Trajectory.solver_reason``).
        dt0, adaptive: initial step; ``adaptive=False`` uses the fixed step ``dt0``.
        rtol, atol, dtmin: PID controller tolerances and the smallest step before failure.
        max_steps: the step limit (at least 1).
        controls: ``controls(t, state, args) -> Loads``: joint efforts and external loads as
            functions of time and state (feedback laws included).
        adjoint: ``"checkpoint"`` (reverse mode with recursive checkpointing, the default),
            ``"forward"`` (``jax.jvp``/``jax.jacfwd``: best for least squares), ``"direct"``,
            ``"backsolve"`` (initial-state gradients only: the vector field closes over the model),
            or any ``diffrax.AbstractAdjoint``.
        progress: show a tqdm progress bar (only outside jit/vmap).
        throw: raise :class:`SimulationError` on failure; ``False`` returns the partial
            trajectory with ``status``, ``reason`` and ``failed_at``.
        outputs: also compute poses, points, accelerations and reactions at the saved times.
        projection: closed loops only: project the state onto the constraint manifold
            (:func:`flexmb.project`) at ``t0`` and at every saved time, restarting the solver
            there (in addition to the cut joints' Baumgarte terms). Needs ``ts[0] == t0``.
        audit: integrate the input work and compute the energies and ``energy_residual`` at the
            saved times (warns if ``|energy_residual|`` exceeds :data:`ENERGY_RESIDUAL_WARN`).
        error_estimate: also solve at 100 times tighter tolerances (no recompile) and return
            the differences as ``q_error``, ``u_error`` (warns if a coordinate's ``|q_error|``
            exceeds :data:`ERROR_ESTIMATE_WARN` of its largest value).
    """
    check_state(model, state)
    dtype = state.u.dtype
    try:
        solver = solver_by_name(solver)
    except SceneError as exc:
        raise SceneError(f"simulate: argument 'solver': {exc}") from None
    adjoints = {"checkpoint": diffrax.RecursiveCheckpointAdjoint, "forward": diffrax.ForwardMode,
                "direct": diffrax.DirectAdjoint, "backsolve": diffrax.BacksolveAdjoint}
    if isinstance(adjoint, str):
        if adjoint not in adjoints:
            raise SceneError(f"simulate: unknown adjoint '{adjoint}' (one of {sorted(adjoints)})")
        adjoint = adjoints[adjoint]()
    if controls is not None and not callable(controls):
        raise SceneError(f"simulate: argument 'controls' must be a function (t, state, args) -> Loads, got {controls!r}")
    for name, v in (("t0", t0), ("t1", t1)):
        _number(v, name)
    _number(rtol, "rtol", positive=True)
    _number(atol, "atol", nonnegative=True)
    max_steps = _number(max_steps, "max_steps", integer=True, minimum=1)
    if dt0 is not None:
        _number(dt0, "dt0")
    if dtmin is not None:
        _number(dtmin, "dtmin", nonnegative=True)
    concrete_span = not is_traced(t0, t1)
    backwards = concrete_span and float(t1) < float(t0)
    if dt0 is not None and concrete_span and not is_traced(dt0):
        if float(dt0) == 0 or (float(dt0) < 0) != backwards:
            raise SceneError(f"simulate: argument 'dt0' must be non-zero with the sign of t1 - t0, got {float(dt0)}")
    _check_tolerances(rtol, atol, dtype, adaptive)
    if isinstance(solver, str):  # "auto"
        solver, solver_reason = choose_solver(model, rtol)
    else:
        solver_reason = "given"
    # times and tolerances as arrays: new values never recompile (filter_jit keeps Python
    # floats static)
    span = (float(t0), float(t1)) if concrete_span else None
    t0, t1 = jnp.asarray(t0, dtype), jnp.asarray(t1, dtype)
    dt0 = None if dt0 is None else jnp.asarray(dt0, dtype)
    rtol, atol = jnp.asarray(rtol, dtype), jnp.asarray(atol, dtype)
    dtmin = None if dtmin is None else jnp.asarray(dtmin, dtype)
    if ts is None:
        n_save = _number(n_save, "n_save", integer=True, minimum=2)
        ts = (np.linspace(*span, n_save) if concrete_span
              else jnp.linspace(t0, t1, n_save, dtype=dtype))
    ts = np.asarray(ts, dtype) if not is_traced(ts) else jnp.asarray(ts, dtype)
    if ts.ndim != 1 or ts.shape[0] < 1:
        raise SceneError(f"simulate: argument 'ts' must be a non-empty 1-D array of times, got shape {ts.shape}")
    if concrete_span and not is_traced(ts):
        (a, b), tsn = span, np.asarray(ts)
        step = np.diff(tsn) * (-1 if backwards else 1)
        lo, hi = min(a, b), max(a, b)
        if not np.all(np.isfinite(tsn)):
            raise SceneError("simulate: argument 'ts' contains NaN or inf")
        if np.any(step < 0):
            raise SceneError(f"simulate: argument 'ts' must run from t0 = {a:g} towards t1 = {b:g} "
                             f"(monotonic), got {tsn.tolist()[:6]}...")
        slack = max(abs(b - a), abs(a), abs(b), 1.0) * 1e-12
        if tsn.min() < lo - slack or tsn.max() > hi + slack:
            raise SceneError(f"simulate: argument 'ts' has times outside [{lo:g}, {hi:g}]")
    if not adaptive and dt0 is None:
        raise SceneError("simulate: a fixed-step run (adaptive=False) needs dt0")
    if projection and not model.topo.cuts.n_rows:
        raise SceneError("simulate: projection=True needs cut joints (the scene has no closed loop)")
    if projection and concrete_span and not is_traced(ts) and float(ts[0]) != span[0]:
        raise SceneError("simulate: projection=True needs ts[0] == t0 (the segments start at saved times)")
    traced = is_traced(state, model, ts, t0, t1, args, controls)
    n_keep = ts.shape[0]
    if not traced and not projection:  # saved times padded to a bucket: a new count in it never recompiles
        ts = np.concatenate([ts, np.full(save_bucket(n_keep) - n_keep, ts[-1], ts.dtype)])
    meter = diffrax.TqdmProgressMeter() if (progress and not traced) else diffrax.NoProgressMeter()

    def run(rtol, atol):
        if adaptive:
            controller = diffrax.PIDController(rtol=rtol, atol=atol, dtmin=dtmin,
                                               force_dtmin=False if dtmin is not None else True)
        else:
            controller = diffrax.ConstantStepSize()
        return _solve(model, state, ts, t0, t1, solver, dt0, controller, max_steps, controls, args,
                      adjoint, meter, throw and traced, outputs, projection, audit,
                      runtime_checks.enabled(), not traced)

    def checked_run(rtol, atol):
        if traced:
            return run(rtol, atol)
        try:
            return run(rtol, atol)
        except eqx.EquinoxRuntimeError as exc:  # gimbal lock: the message without JAX's stack
            msg = next((ln for ln in str(exc).splitlines() if "simulate: joint" in ln), str(exc))
            raise SimulationError(msg[msg.find("simulate: joint"):].strip()) from None

    traj, last = checked_run(rtol, atol)
    traj = dataclasses.replace(_first_samples(traj, n_keep), solver=solver_name(solver),
                               solver_reason=solver_reason)
    if error_estimate:
        ref = _first_samples(checked_run(rtol / 100, atol / 100)[0], n_keep)
        traj = eqx.tree_at(lambda tr: (tr.q_error, tr.u_error), traj, (traj.q - ref.q, traj.u - ref.u))
    if not traced and not is_traced(traj.status):
        if throw:
            _raise_if_failed(model, traj, last, controls, args, max_steps)
        if bool(np.all(np.asarray(traj.status) == 0)):
            _warn_accuracy(model, traj, atol, audit, error_estimate)
    return traj


def save_bucket(n: int) -> int:
    """The number of saved times :func:`simulate` compiles for ``n`` requested ones: the next
    power of two, at least :data:`MIN_SAVE_BUCKET` (the extra entries repeat the last time and
    are dropped), so ``n_save`` (or ``len(ts)``) can change within a bucket without a new
    compile."""
    return max(MIN_SAVE_BUCKET, 1 << max(0, int(n) - 1).bit_length())


def _first_samples(traj: Trajectory, n: int) -> Trajectory:
    """``traj`` with its first ``n`` samples (copied on the host: slicing on the device would
    compile a program per count)."""
    if traj.ts.shape[0] == n or is_traced(traj.ts):
        return traj
    return jax.tree.map(lambda a: jax.device_put(np.asarray(a)[:n]) if getattr(a, "ndim", 0) >= 1 else a, traj)


def _tether_compression(model: Model, traj: Trajectory):
    """``(body, time, strain)`` of the most compressed tether station, if any is compressed."""
    worst = None
    for body in model.topo.flex.tethers:
        L = model.topo.flex.data[body].length
        for x in np.linspace(0.0, L, 9)[:-1]:
            eps = np.asarray(jax.vmap(lambda q, u, t: beam_strain(model, State(q, u), body, float(x), t=t)["axial"])(
                traj.q, traj.u, traj.ts))
            i = int(np.argmin(eps))
            if eps[i] < -TETHER_COMPRESSION_TOL and (worst is None or eps[i] < worst[2]):
                worst = (body, float(traj.ts[i]), float(eps[i]), float(x))
    return worst


def _warn_accuracy(model, traj, atol, audit, error_estimate):
    a = traj.audit()
    if audit and a["energy_residual"] > ENERGY_RESIDUAL_WARN:
        warnings.warn(
            f"simulate: the energy balance is off by {a['energy_residual']:.2g} of the energy scale "
            f"(threshold {ENERGY_RESIDUAL_WARN:g}): the answer cannot be trusted; tighten rtol/atol "
            "(or pass error_estimate=True)", AccuracyWarning, stacklevel=3)
    if error_estimate:
        x, err = np.abs(np.asarray(traj.q)), np.abs(np.asarray(traj.q_error))
        if err.size:
            rel = err.max(0) / (x.max(0) + float(atol))
            i = int(np.argmax(rel))
            if rel[i] > ERROR_ESTIMATE_WARN:
                j, c = model.q_names()[i]
                warnings.warn(
                    f"simulate: the error estimate of joint '{j}' coordinate '{c}' is {rel[i]:.2g} of its "
                    f"largest value (|q_error| up to {err[:, i].max():.3g}): the answer cannot be trusted "
                    "there; tighten rtol/atol", AccuracyWarning, stacklevel=3)
    if model.topo.flex.tethers:
        worst = _tether_compression(model, traj)
        if worst:
            body, t, eps, x = worst
            warnings.warn(
                f"simulate: tether '{body}' is in compression (axial strain {eps:.3g} at x = {x:.3g}, "
                f"t = {t:.6g}); a tether cannot carry compression, so this motion is not physical",
                PhysicsWarning, stacklevel=3)


@eqx.filter_jit
def _solve(model, state, ts, t0, t1, solver, dt0, controller, max_steps, controls, args, adjoint,
           meter, throw_traced, outputs, projection=False, audit=True, gimbal=False,
           inputs_checked=False):
    dtype = state.u.dtype
    zero = jnp.zeros((), dtype)
    y0 = (state.q, state.u, zero) + ((zero,) if audit else ())
    field = vector_field(model, controls, audit, lock_stop=gimbal)
    term = imex_terms(model, field, state, t0) if is_imex(solver) else diffrax.ODETerm(field)
    event = _gimbal_event(model) if gimbal else None
    if projection:
        sol_ts, ys, t_reached, result_code, num_steps, y_last = _solve_projected(
            model, term, solver, y0, ts, dt0, controller, max_steps, adjoint, args)
    else:
        with _diffrax_input_errors_off(inputs_checked):
            sol = diffrax.diffeqsolve(
                term, solver, t0, t1, dt0, y0, args=args,
                saveat=diffrax.SaveAt(ts=ts, t1=True), stepsize_controller=controller,
                max_steps=max_steps, adjoint=adjoint, throw=False, progress_meter=meter, event=event,
            )
        # the t1 save lands in the first unused entry: on failure that is not the last one
        k = jnp.max(jnp.where(jnp.isfinite(sol.ts), jnp.arange(sol.ts.shape[0]), 0))
        t_reached = sol.ts[k]
        y_last = tuple(y[k] for y in sol.ys)
        saved = sol.ts[:-1] == ts  # entries holding the requested saved time
        ys = tuple(jnp.where(saved.reshape((-1,) + (1,) * (y.ndim - 1)), y[:-1], jnp.nan) for y in sol.ys)
        sol_ts = jnp.where(saved, ts, jnp.inf)
        result_code = jnp.asarray(sol.result._value, jnp.int32)
        num_steps = sol.stats["num_steps"]
    q, u, w = ys[:3]
    finite = jnp.all(jnp.isfinite(q), -1) & jnp.all(jnp.isfinite(u), -1)
    nonfinite = ~jnp.all(finite | ~jnp.isfinite(sol_ts))  # a saved state went NaN
    status = jnp.where(nonfinite & (result_code == 0), _NONFINITE, result_code)
    last_finite = jnp.where(jnp.isfinite(sol_ts) & finite, sol_ts, -jnp.inf).max()
    reached = jnp.where(jnp.isfinite(t_reached), t_reached, last_finite)
    reached = jnp.where(jnp.isfinite(reached), reached, t0)
    failed_at = jnp.where(status == 0, jnp.asarray(t1, dtype), reached)
    # why: which input is NaN or inf at the last state reached (the check codes of the dynamics)
    # (at the time reached and just beyond it, where the rejected steps went)
    beyond = reached + jnp.sign(t1 - t0) * PROBE_STEP * jnp.maximum(jnp.abs(t1 - t0), 1.0)
    probe = jnp.max(jax.vmap(lambda tp: _probe(model, controls, args, tp, y_last[0], y_last[1], state))(
        jnp.stack([beyond, reached])))
    reason = jnp.where(status == 0, 0, jnp.where(probe > 0, _NONFINITE + probe, status)).astype(jnp.int32)
    q = _normalise_quaternions(model, jnp.where(finite[:, None], q, jnp.nan))
    u = jnp.where(finite[:, None], u, jnp.nan)
    if throw_traced:
        q = eqx.error_if(q, status != 0, "simulate: the solve failed (step limit, step-size "
                         "collapse or non-finite state or input); pass throw=False to get the partial "
                         "trajectory, its status and reason")
    safe_q = jnp.where(finite[:, None], q, jnp.asarray(state.q))
    safe_u = jnp.where(finite[:, None], u, 0.0)
    bad = ~finite
    nan = lambda a: jnp.where(bad.reshape((-1,) + (1,) * (a.ndim - 1)), jnp.nan, a)  # noqa: E731
    e0 = jnp.zeros((ts.shape[0], 0), dtype)
    if outputs:
        outs = _outputs(model, ts, safe_q, safe_u, controls, args)
        K, P, Dpos, T, pp, pv, udot, rf, rt, eff, cf, ct, g = map(nan, outs)
    else:
        K, P = map(nan, _energies(model, ts, safe_q, safe_u)) if audit else (jnp.zeros(ts.shape, dtype),) * 2
        Dpos = T = pp = pv = udot = rf = rt = eff = cf = ct = g = e0
    if audit:
        W = ys[3]
        balance = K + P + w - W  # constant along the exact solution (from t0 on, so from ts[0] on)
        fin = lambda x: jnp.where(finite, x, 0.0)  # noqa: E731
        scale = (jnp.max(fin(K)) + jnp.max(fin(P)) - jnp.min(fin(P)) + jnp.max(jnp.abs(fin(W)))
                 + jnp.max(fin(w)))
        residual = (balance - jnp.where(finite[0], balance[0], jnp.nan)) / jnp.maximum(scale, jnp.finfo(dtype).tiny)
    else:
        W = residual = jnp.full(ts.shape, jnp.nan, dtype)
    topo = model.topo
    names = (topo.names.body_names, topo.names.joint_names, topo.names.point_names, topo.cuts.names,
             topo.state.q_index, topo.state.v_index)
    loads_key = _loads_structure(model, controls, args, state, t0)
    traj = Trajectory(ts, q, u, w, K, P, Dpos, T, pp, pv, udot, rf, rt, eff, status, failed_at,
                      num_steps, cf, ct, g, W, residual, jnp.zeros((ts.shape[0], 0), dtype),
                      jnp.zeros((ts.shape[0], 0), dtype), reason, *names,
                      reasons=_reason_table(model, loads_key))
    return traj, (reached, y_last[0], y_last[1])


def _loads_structure(model, controls, args, state, t0):
    """Loads of the structure ``controls`` returns (for the check table), or None."""
    if controls is None:
        return None
    out = jax.eval_shape(lambda: _controls_loads(model, controls, t0, state, args, state.u.dtype))
    return out


@contextlib.contextmanager
def _diffrax_input_errors_off(off: bool):
    """Within the block (while ``off``), ``equinox`` run-time errors are traced as no-ops.
    For the one call to ``diffrax.diffeqsolve`` whose inputs :func:`simulate` has already
    checked in Python (``ts`` monotonic and within ``[t0, t1]``, ``dt0``'s sign): Diffrax
    checks them again at run time through host callbacks, and a program holding a host
    callback is never written to JAX's persistent compilation cache
    (:func:`flexmb.compile_cache`). Equinox reads the mode from a module global
    (``EQX_ON_ERROR``, private); if that moves, the block changes nothing (the checks stay,
    the solve is just not cached). Never used for traced inputs."""
    try:
        from equinox import _errors
    except ImportError:  # pragma: no cover - equinox moved its module
        _errors = None
    if not off or _errors is None or not hasattr(_errors, "EQX_ON_ERROR"):
        yield
        return
    previous, _errors.EQX_ON_ERROR = _errors.EQX_ON_ERROR, "off"
    try:
        yield
    finally:
        _errors.EQX_ON_ERROR = previous


def _gimbal_event(model: Model):
    """A Diffrax event that stops the solve at gimbal lock of an Euler-angle joint, so that the
    failure probe names the joint: where ``|cos(middle angle)|`` is within :data:`GIMBAL_TOL`
    of zero at the end of a step, or where it changed sign during one (an adaptive step can
    jump over the narrow window; the root of the cosine on the step's dense output is then
    found, and the solve ends there). An event, not an ``equinox.error_if`` in the vector
    field: a host callback would keep the compiled solve out of JAX's persistent cache. None
    for a scene without Euler joints."""
    slots = np.array([s for s, _ in model.topo.state.euler_joints], int)
    if not slots.size:
        return None

    def cosines(t, y):
        return jnp.cos(joint_coordinates(model, State(y[0], y[1]), t).q[slots, 4])

    def locked(t, y, args, **kwargs):
        return jnp.any(jnp.abs(cosines(t, y)) < GIMBAL_TOL)

    def crossing(k):
        return lambda t, y, args, **kwargs: cosines(t, y)[k]

    root = optx.Newton(rtol=GIMBAL_TOL * 1e-3, atol=GIMBAL_TOL * 1e-3)
    return diffrax.Event((locked,) + tuple(crossing(k) for k in range(slots.size)), root_finder=root)


def _probe(model: Model, controls, args, t, q, u, state0):
    """The input check code (:mod:`flexmb._checks`) at the last state reached: the state, the
    time, the control loads and the prescribed motions (no dynamics: they are what failed)."""
    q = jnp.where(jnp.all(jnp.isfinite(q)) | ~jnp.all(jnp.isfinite(state0.q)), q, state0.q)
    s = State(q, u)
    loads = _controls_loads(model, controls, t, s, args, u.dtype)
    coords = joint_coordinates(model, s, t)
    return jax.lax.stop_gradient(first_code(input_flags(model, s, t, loads, coords, 1e-6)))


def _solve_projected(model, term, solver, y0, ts, dt0, controller, max_steps, adjoint, args):
    """Integrate saved time to saved time, projecting onto the loop constraints at each one."""
    dtype = y0[1].dtype

    def proj(q, u, t):
        s = project(model, State(q, u), t)
        return s.q, s.u

    q0, u0 = proj(y0[0], y0[1], ts[0])
    start = (q0, u0) + tuple(y0[2:])

    def segment(carry, tt):
        y, ok, t_reached, steps = carry  # y: the last good state
        ta, tb = tt
        sol = diffrax.diffeqsolve(
            term, solver, ta, tb, dt0, y, args=args, saveat=diffrax.SaveAt(t1=True),
            stepsize_controller=controller, max_steps=max_steps, adjoint=adjoint, throw=False)
        code = jnp.asarray(sol.result._value, jnp.int32)
        y1 = [a[-1] for a in sol.ys]
        y1[0], y1[1] = proj(y1[0], y1[1], tb)
        finite = jnp.all(jnp.isfinite(y1[0])) & jnp.all(jnp.isfinite(y1[1]))
        code = jnp.where((code == 0) & ~finite, _NONFINITE, code)
        failed = (ok != 0) | (code != 0)
        out = tuple(jnp.where(failed, jnp.asarray(jnp.nan, dtype), a) for a in y1)
        y = tuple(jnp.where(failed, a, b) for a, b in zip(y, y1))
        ok = jnp.where(ok != 0, ok, code)
        t_reached = jnp.where(failed, t_reached, tb)
        return (y, ok, t_reached, steps + sol.stats["num_steps"]), out

    init = (start, jnp.asarray(0, jnp.int32), ts[0], jnp.asarray(0, jnp.int32))
    (y_last, code, t_reached, steps), ys = jax.lax.scan(segment, init, (ts[:-1], ts[1:]))
    ys = tuple(jnp.concatenate([a[None], b]) for a, b in zip(start, ys))
    return ts, ys, t_reached, code, steps, y_last




def _raise_if_failed(model, traj, last, controls, args, max_steps):
    status = int(traj.status)
    if status == 0:
        return
    t_fail, steps, reason = float(traj.failed_at), int(traj.num_steps), int(traj.reason)
    why = traj.reasons[reason]
    if reason <= _NONFINITE:  # no input at fault: ask the dynamics there
        t, q, u = (np.asarray(x) for x in last)
        if np.all(np.isfinite(q)) and np.all(np.isfinite(u)):
            s = State(jnp.asarray(q), jnp.asarray(u))
            try:
                loads = controls(jnp.asarray(t), s, args) if controls is not None else None
                forward_dynamics(model, State(_normalise_quaternions(model, s.q), s.u), jnp.asarray(t), loads)
            except (SceneError, SimulationError) as exc:
                why += f"; there: {exc}"
    if "gimbal lock" in why:  # a modelling error, not a failed solve
        raise SimulationError(f"simulate: {why.replace(' (where the solver stopped)', '')} "
                              f"(at t = {t_fail:.6g})")
    raise SimulationError(
        f"simulate failed at t = {t_fail:.6g} after {steps} steps: {why} (max_steps={max_steps}); "
        "pass throw=False to get the partial trajectory"
    )
