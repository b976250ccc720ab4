"""Simulation on Diffrax: the first-order system of the free coordinates and rates.

The ODE state is ``y = (q, u, w)``: free coordinates (quaternions as four entries), their
rates, and the work ``w`` dissipated by joint dampers and structural damping
(``dw/dt = sum c qdot^2 + deltadot^T C deltadot``). Its vector field is

    dq/dt = position_derivative(q, u)      (rates; quat * (0, omega) / 2 for quaternions)
    du/dt = forward_dynamics(q, u, t, loads = controls(t, state, args)).udot   (order-N)

Solvers are data (any ``diffrax.AbstractSolver``). The rule of ``solver="auto"``: ``Tsit5``
(explicit, 5th order) for every scene, rigid or flexible. Stiff axial modes do limit an explicit
solver's step, but on the spin-up benchmark (``experiments/spinup.py``, docs/performance.md) an
implicit solver with autodiff Jacobians cost more than it saved. Pass an implicit solver
explicitly for scenes that are stiffer still. Steps are adaptive (PID controller) unless
``dt0`` is given with ``adaptive=False``.

Failure is loud: a failed solve (step limit, step-size collapse, non-finite state) raises
:class:`SimulationError` saying when and why; ``throw=False`` returns the partial trajectory
with a ``status`` instead (for batched use). Inside ``jit``/``vmap`` an error is raised through
``equinox.error_if`` (the message then cannot carry the time: use ``throw=False`` and read
``failed_at``).
"""

from __future__ import annotations

from collections.abc import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from ._constraints import project
from ._dynamics import forward_dynamics
from ._outputs import energy
from .core import (
    joint_coordinates, kinematics, loop_residual_from_poses, point_kinematics, position_derivative,
    rayleigh_power,
)
from .model import Loads, Model, State
from .perf import is_traced
from .scene import SceneError


class SimulationError(RuntimeError):
    """A solve failed; the message says at what time and why."""


_REASONS = {
    "max_steps_reached": "the step limit (max_steps) was reached",
    "dt_min_reached": "the step size collapsed below dtmin",
    "nonfinite": "the state became NaN or inf",
    "singular": "the dynamics became singular",
}


class Trajectory(eqx.Module):
    """A simulation's result over the saved times ``ts`` (leading axis ``T`` on every array).

    Attributes:
        ts: saved times ``[T]``; q, u: free coordinates and rates ``[T, nq]``, ``[T, nv]``.
        dissipated: work dissipated by joint dampers since ``t0`` ``[T]``.
        kinetic, potential: energies ``[T]`` (``total`` = their sum).
        body_position, body_attitude: body-frame origins ``[T, N, 3]`` and attitudes
            ``[T, N, 3, 3]``; point_position, point_velocity: named points ``[T, P, 3]``.
        udot: accelerations ``[T, nv]``; reaction_force, reaction_torque: joint constraint
            wrenches ``[T, N, 3]`` (inertial frame); effort: applied joint efforts ``[T, nv]``.
        cut_force, cut_torque: cut-joint wrenches on each cut's child at its frame B ``[T, C, 3]``;
        loop_residual: the cut-constraint rows ``g`` ``[T, r]`` (position drift of closed loops).
        status: 0 on success, else a Diffrax result code; failed_at: time reached.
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
    body_names: tuple = eqx.field(static=True)
    joint_names: tuple = eqx.field(static=True)
    point_names: tuple = eqx.field(static=True)
    cut_names: tuple = eqx.field(static=True)
    q_index: dict = eqx.field(static=True)
    v_index: dict = eqx.field(static=True)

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


Controls = Callable[[jax.Array, State, object], Loads]


def vector_field(model: Model, controls: Controls | None = None):
    """The ODE right-hand side ``f(t, (q, u, w), args)`` used by :func:`simulate`."""

    def f(t, y, args):
        q, u, _ = y
        s = State(q, u)
        loads = controls(t, s, args) if controls is not None else None
        d = forward_dynamics(model, s, t, loads)
        power = _damping_power(model, s, t)
        return position_derivative(model, s), d.udot, power

    return f


def _damping_power(model: Model, s: State, t):
    return rayleigh_power(model, joint_coordinates(model, s, t))


def _normalise_quaternions(model: Model, q):
    idx = model.topo.state.quat_q
    if not len(idx):
        return q
    qq = q[..., idx]
    return q.at[..., idx].set(qq / jnp.linalg.norm(qq, axis=-1, keepdims=True))


def _outputs(model: Model, ts, q, u, controls, args):
    topo = model.topo

    def one(t, q, u):
        s = State(q, u)
        loads = controls(t, s, args) if controls is not None else None
        d = forward_dynamics(model, s, t, loads)
        e = energy(model, s, t)
        kin = kinematics(model, s, t)
        pp, pv = point_kinematics(model, kin)
        sb = topo.names.slot_of_body
        g = loop_residual_from_poses(model, kin.T, kin.D, kin.coords.q[:, 6:]) if topo.cuts.n_rows \
            else jnp.zeros(0, q.dtype)
        return e.kinetic, e.potential, kin.D[sb], kin.T[sb], pp, pv, d.udot, d.reaction_force, \
            d.reaction_torque, d.effort, d.cut_force, d.cut_torque, g

    return jax.vmap(one)(ts, q, u)


def simulate(model: Model, state: State, t1: float, *, t0: float = 0.0, ts=None,
             n_save: int = 101, solver: diffrax.AbstractSolver | str = "auto", dt0=None,
             adaptive: bool = True, rtol: float = 1e-8, atol: float = 1e-8, dtmin=None,
             max_steps: int = 100_000, controls: Controls | None = None, args=None,
             adjoint: diffrax.AbstractAdjoint | str = "checkpoint", progress: bool = False,
             throw: bool = True, outputs: bool = True, projection: bool = False) -> Trajectory:
    """Integrate the scene from ``state`` at ``t0`` to ``t1``.

    Args:
        ts: times to save (default ``n_save`` evenly spaced from ``t0`` to ``t1``).
        solver: a Diffrax solver, or ``"auto"`` (see module docstring).
        dt0, adaptive: initial step; ``adaptive=False`` uses the fixed step ``dt0``.
        rtol, atol, dtmin: PID controller tolerances and the smallest step before failure.
        controls: ``controls(t, state, args) -> Loads``: joint efforts and external loads as
            functions of time and state (feedback laws included).
        adjoint: ``"checkpoint"`` (reverse mode with recursive checkpointing, the default),
            ``"forward"`` (``jax.jvp``/``jax.jacfwd``: best for least squares), ``"direct"``,
            ``"backsolve"`` (initial-state gradients only: the vector field closes over the model),
            or any ``diffrax.AbstractAdjoint``.
        progress: show a tqdm progress bar (only outside jit/vmap).
        throw: raise :class:`SimulationError` on failure; ``False`` returns the partial
            trajectory with ``status`` and ``failed_at``.
        outputs: also compute energies, poses, points and reactions at the saved times.
        projection: closed loops only: project the state onto the constraint manifold
            (:func:`flexmb.project`) at ``t0`` and at every saved time, restarting the solver
            there (in addition to the cut joints' Baumgarte terms). Needs ``ts[0] == t0``.
    """
    model.check_state(state)
    dtype = state.u.dtype
    if solver == "auto":
        solver = diffrax.Tsit5()
    elif isinstance(solver, str):
        raise SceneError(f"simulate: unknown solver '{solver}' (give a diffrax solver or 'auto')")
    adjoints = {"checkpoint": diffrax.RecursiveCheckpointAdjoint, "forward": diffrax.ForwardMode,
                "direct": diffrax.DirectAdjoint, "backsolve": diffrax.BacksolveAdjoint}
    if isinstance(adjoint, str):
        if adjoint not in adjoints:
            raise SceneError(f"simulate: unknown adjoint '{adjoint}' (one of {sorted(adjoints)})")
        adjoint = adjoints[adjoint]()
    # times and tolerances as arrays: new values never recompile (filter_jit keeps Python
    # floats static)
    t0, t1 = jnp.asarray(t0, dtype), jnp.asarray(t1, dtype)
    dt0 = None if dt0 is None else jnp.asarray(dt0, dtype)
    rtol, atol = jnp.asarray(rtol, dtype), jnp.asarray(atol, dtype)
    dtmin = None if dtmin is None else jnp.asarray(dtmin, dtype)
    if ts is None:
        ts = jnp.linspace(t0, t1, n_save, dtype=dtype)
    ts = jnp.asarray(ts, dtype)
    if not adaptive and dt0 is None:
        raise SceneError("simulate: a fixed-step run (adaptive=False) needs dt0")
    if adaptive:
        controller = diffrax.PIDController(rtol=rtol, atol=atol, dtmin=dtmin,
                                           force_dtmin=False if dtmin is not None else True)
    else:
        controller = diffrax.ConstantStepSize()
    if projection and not model.topo.cuts.n_rows:
        raise SceneError("simulate: projection=True needs cut joints (the scene has no closed loop)")
    if projection and not is_traced(ts, t0) and float(ts[0]) != float(t0):
        raise SceneError("simulate: projection=True needs ts[0] == t0 (the segments start at saved times)")
    traced = is_traced(state, model, ts, t0, t1, args)
    meter = diffrax.TqdmProgressMeter() if (progress and not traced) else diffrax.NoProgressMeter()
    traj = _solve(model, state, ts, t0, t1, solver, dt0, controller, max_steps, controls, args,
                  adjoint, meter, throw and traced, outputs, projection)
    if throw and not traced:
        _raise_if_failed(int(traj.status), float(traj.failed_at), int(traj.num_steps), max_steps)
    return traj


@eqx.filter_jit
def _solve(model, state, ts, t0, t1, solver, dt0, controller, max_steps, controls, args, adjoint,
           meter, throw_traced, outputs, projection=False):
    dtype = state.u.dtype
    y0 = (state.q, state.u, jnp.zeros((), dtype))
    term = diffrax.ODETerm(vector_field(model, controls))
    if projection:
        sol_ts, (q, u, w), t_reached, result_code, num_steps = _solve_projected(
            model, term, solver, y0, ts, dt0, controller, max_steps, adjoint, args)
    else:
        sol = diffrax.diffeqsolve(
            term, solver, t0, t1, dt0, y0, args=args,
            saveat=diffrax.SaveAt(ts=ts, t1=True), stepsize_controller=controller,
            max_steps=max_steps, adjoint=adjoint, throw=False, progress_meter=meter,
        )
        t_reached = sol.ts[-1]  # the t1 save holds where the solver stopped
        q, u, w = (y[:-1] for y in sol.ys)
        sol_ts = sol.ts[:-1]
        result_code = jnp.asarray(sol.result._value, jnp.int32)
        num_steps = sol.stats["num_steps"]
    finite = jnp.all(jnp.isfinite(q), -1) & jnp.all(jnp.isfinite(u), -1)
    nonfinite = ~jnp.all(finite | ~jnp.isfinite(sol_ts))  # a saved state went NaN
    status = jnp.where(nonfinite & (result_code == 0), 99, result_code)
    last_finite = jnp.where(jnp.isfinite(sol_ts) & finite, sol_ts, -jnp.inf).max()
    reached = jnp.where(jnp.isfinite(t_reached), t_reached, last_finite)
    failed_at = jnp.where(status == 0, jnp.asarray(t1, dtype), reached)
    q = _normalise_quaternions(model, jnp.where(finite[:, None], q, jnp.nan))
    u = jnp.where(finite[:, None], u, jnp.nan)
    if throw_traced:
        q = eqx.error_if(q, status != 0, "simulate: the solve failed (step limit, step-size "
                         "collapse or non-finite state); pass throw=False to get the partial "
                         "trajectory and its status")
    if outputs:
        safe_q = jnp.where(finite[:, None], q, jnp.asarray(state.q))
        safe_u = jnp.where(finite[:, None], u, 0.0)
        outs = _outputs(model, ts, safe_q, safe_u, controls, args)
        bad = ~finite
        nan = lambda a: jnp.where(bad.reshape((-1,) + (1,) * (a.ndim - 1)), jnp.nan, a)  # noqa: E731
        K, P, Dpos, T, pp, pv, udot, rf, rt, eff, cf, ct, g = map(nan, outs)
    else:
        e0 = jnp.zeros((ts.shape[0], 0), dtype)
        K = P = jnp.zeros(ts.shape, dtype)
        Dpos = T = pp = pv = udot = rf = rt = eff = cf = ct = g = e0
    topo = model.topo
    names = (topo.names.body_names, topo.names.joint_names, topo.names.point_names, topo.cuts.names,
             topo.state.q_index, topo.state.v_index)
    return Trajectory(ts, q, u, w, K, P, Dpos, T, pp, pv, udot, rf, rt, eff, status, failed_at,
                      num_steps, cf, ct, g, *names)


def _solve_projected(model, term, solver, y0, ts, dt0, controller, max_steps, adjoint, args):
    """Integrate saved time to saved time, projecting onto the loop constraints at each one."""
    dtype = y0[1].dtype

    def proj(q, u, t):
        s = project(model, State(q, u), t)
        return s.q, s.u

    q0, u0 = proj(y0[0], y0[1], ts[0])

    def segment(carry, tt):
        y, ok, t_reached, steps = carry  # y: the last good state
        ta, tb = tt
        sol = diffrax.diffeqsolve(
            term, solver, ta, tb, dt0, y, args=args, saveat=diffrax.SaveAt(t1=True),
            stepsize_controller=controller, max_steps=max_steps, adjoint=adjoint, throw=False)
        code = jnp.asarray(sol.result._value, jnp.int32)
        q1, u1, w1 = (a[-1] for a in sol.ys)
        q1, u1 = proj(q1, u1, tb)
        finite = jnp.all(jnp.isfinite(q1)) & jnp.all(jnp.isfinite(u1))
        code = jnp.where((code == 0) & ~finite, 99, code)
        failed = (ok != 0) | (code != 0)
        out = tuple(jnp.where(failed, jnp.asarray(jnp.nan, dtype), a) for a in (q1, u1, w1))
        y = tuple(jnp.where(failed, a, b) for a, b in zip(y, (q1, u1, w1)))
        ok = jnp.where(ok != 0, ok, code)
        t_reached = jnp.where(failed, t_reached, tb)
        return (y, ok, t_reached, steps + sol.stats["num_steps"]), out

    init = ((q0, u0, y0[2]), jnp.asarray(0, jnp.int32), ts[0], jnp.asarray(0, jnp.int32))
    (_, code, t_reached, steps), ys = jax.lax.scan(segment, init, (ts[:-1], ts[1:]))
    ys = tuple(jnp.concatenate([a[None], b]) for a, b in zip((q0, u0, y0[2]), ys))
    return ts, ys, t_reached, code, steps


def _raise_if_failed(status, t_fail, steps, max_steps):
    if status == 0:
        return
    if status == 99:
        why = _REASONS["nonfinite"]
    else:
        names = {int(item._value): key for key, item in diffrax.RESULTS._name_to_item.items()}
        key = names.get(status, "")
        why = _REASONS.get(key, diffrax.RESULTS._index_to_message[status].split("\n")[0]
                           if 0 <= status < len(diffrax.RESULTS._index_to_message) else f"code {status}")
    raise SimulationError(
        f"simulate failed at t = {t_fail:.6g} after {steps} steps: {why} (max_steps={max_steps}); "
        "pass throw=False to get the partial trajectory"
    )
