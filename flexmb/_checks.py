"""Run-time checks of the dynamics: which input or result went non-finite, by name.

One evaluation of the forward dynamics computes, next to its result, a **check code**: 0 when
all is well, else ``1 + i`` for the first of these flags that is set (:func:`check_table` names
each):

1. an entry of ``state.q`` or ``state.u`` is NaN or inf (joint and coordinate named);
2. a quaternion's norm is off 1 by more than :data:`flexmb.model.QUAT_NORM_TOL`;
3. the time is NaN or inf;
4. an entry of the loads (joint effort, point force, body torque) is NaN or inf;
5. a prescribed motion's value, rate or acceleration at ``t`` is NaN or inf;
6. an Euler-angle joint is at gimbal lock (``|cos(middle angle)| < gimbal_tol``);
7. the accelerations or reactions are NaN or inf although all of the above are finite (a
   non-physical parameter or a singular mass matrix: :func:`flexmb.check_model` names the
   parameter).

The code is one more output of the kernel (cheap: a few comparisons and one ``argmax``). A
call from Python reads it and raises (:func:`raise_for_code`: a :class:`SceneError` for a bad
input, a :class:`flexmb.SimulationError` for a singular result, the time in the message);
inside ``jit``/``vmap``/``grad`` it becomes ``equinox.branched_error_if`` (:func:`error_if_code`),
whose message names the input but cannot carry the time. :class:`runtime_checks` turns the
checks off (``with flexmb.runtime_checks(False): ...``).
"""

from __future__ import annotations

import functools
import inspect

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .model import QUAT_NORM_TOL, Loads, Model, State, check_model
from .perf import is_traced
from .scene import SceneError


class SimulationError(RuntimeError):
    """A run-time failure: a solve failed (the message says at what time and why), or a
    run-time check found a singular or non-finite result."""


class runtime_checks:
    """Switch flexmb's run-time checks (non-finite inputs and results, gimbal lock) on or off.

    ``flexmb.runtime_checks(False)`` turns them off until ``flexmb.runtime_checks(True)``;
    ``with flexmb.runtime_checks(False): ...`` turns them off inside the block only. The setting
    is read when a public function is called (and is part of its compiled program's cache key),
    so it applies to calls made after it. Construction-time and argument checks are always on.
    ``bool(flexmb.runtime_checks)`` is not the setting: use :func:`runtime_checks.enabled`."""

    _enabled = True

    def __init__(self, enabled: bool = True):
        self._previous = runtime_checks._enabled
        runtime_checks._enabled = bool(enabled)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        runtime_checks._enabled = self._previous
        return False

    @staticmethod
    def enabled() -> bool:
        """Whether the run-time checks are on."""
        return runtime_checks._enabled


class CheckTable(eqx.Module):
    """The messages of the check codes of one model and loads structure (``messages[0]`` is
    ``""``); ``groups[i]`` says what code ``i`` is about (``"input"``, ``"gimbal"`` or
    ``"result"``)."""

    messages: tuple = eqx.field(static=True)
    groups: tuple = eqx.field(static=True)


def _loads_key(loads: Loads | None) -> tuple:
    if loads is None:
        return (False, False, False)
    return tuple(getattr(loads, f) is not None for f in ("effort", "point_force", "body_torque"))


@functools.lru_cache(maxsize=128)
def _table(topo, loads_key) -> CheckTable:
    st, names = topo.state, topo.names
    q_names = [None] * st.nq
    for key, (i0, n) in st.q_index.items():
        q_names[i0:i0 + n] = [key] * n
    msgs, groups = [""], [""]

    def add(group, *items):
        msgs.extend(items)
        groups.extend([group] * len(items))

    add("input", *(f"state.q[{i}] (joint '{j}', coordinate '{c}') is NaN or inf" for i, (j, c) in enumerate(q_names)))
    add("input", *(f"state.u[{i}] (joint '{j}', coordinate '{c}') is NaN or inf" for i, (j, c) in enumerate(st.v_names)))
    add("input", *(f"state.q: joint '{q_names[qi[0]][0]}' coordinate '{q_names[qi[0]][1]}' is not a unit "
                   f"quaternion (norm off 1 by more than {QUAT_NORM_TOL:g}); normalise it or build the state "
                   "with model.state(...)" for qi in st.quat_q))
    add("input", "the time t is NaN or inf")
    if loads_key[0]:
        add("input", *(f"loads.effort[{i}] (joint '{j}', coordinate '{c}') is NaN or inf" for i, (j, c) in enumerate(st.v_names)))
    if loads_key[1]:
        add("input", *(f"loads.point_force at point '{p}' is NaN or inf" for p in names.point_names))
    if loads_key[2]:
        add("input", *(f"loads.body_torque on body '{b}' is NaN or inf" for b in names.body_names))
    add("input", *(f"the prescribed motion of joint '{j}' coordinate '{c}' (its value, rate or acceleration "
                   "at t) is NaN or inf" for _, _, _, j, c in st.prescribed))
    add("gimbal", *(f"joint '{j}': the Euler-angle attitude is singular (middle angle at +-90 degrees, gimbal "
                    "lock); use the default quaternion rotation" for _, j in st.euler_joints))
    add("result", *(f"the acceleration of joint '{j}' coordinate '{c}' is NaN or inf although the state, loads "
                    "and prescribed motions are finite (a non-physical parameter or a singular mass matrix; "
                    "flexmb.check_model(model) names a bad parameter)" for j, c in st.v_names))
    add("result", "the joint reactions are NaN or inf although the state, loads and prescribed motions are "
                  "finite (a non-physical parameter or a singular mass matrix; flexmb.check_model(model) names "
                  "a bad parameter)")
    return CheckTable(tuple(msgs), tuple(groups))


def check_table(model: Model, loads: Loads | None = None) -> CheckTable:
    """The messages of the check codes for ``model`` and loads of this structure."""
    return _table(model.topo, _loads_key(loads))


def _not_finite_rows(x, axis=-1):
    return ~jnp.all(jnp.isfinite(x), axis=axis)


def input_flags(model: Model, state: State, t, loads: Loads | None, coords, gimbal_tol):
    """The input flags in :func:`check_table`'s order (``coords``: the joint coordinates of
    ``state`` at ``t``, :func:`flexmb.core.joint_coordinates`)."""
    st = model.topo.state
    flags = [~jnp.isfinite(state.q), ~jnp.isfinite(state.u)]
    if len(st.quat_q):
        norm = jnp.linalg.norm(state.q[st.quat_q], axis=-1)
        flags.append(~(jnp.abs(norm - 1) <= QUAT_NORM_TOL))
    flags.append(~jnp.isfinite(jnp.reshape(jnp.asarray(t), (1,))))
    if loads is not None:
        if loads.effort is not None:
            flags.append(~jnp.isfinite(loads.effort))
        if loads.point_force is not None:
            flags.append(_not_finite_rows(loads.point_force))
        if loads.body_torque is not None:
            flags.append(_not_finite_rows(loads.body_torque))
    if st.prescribed:
        s = np.array([p[0] for p in st.prescribed])
        k = np.array([p[1] for p in st.prescribed])
        flags.append(~(jnp.isfinite(coords.q[s, k]) & jnp.isfinite(coords.qd[s, k])
                       & jnp.isfinite(coords.qdd_prescribed[s, k])))
    if st.euler_joints:
        s = np.array([p[0] for p in st.euler_joints])
        flags.append(jnp.abs(jnp.cos(coords.q[s, 4])) < gimbal_tol)
    return jnp.concatenate([jnp.ravel(f) for f in flags])


def result_flags(udot, multipliers):
    """The result flags: each acceleration, then the reactions (multipliers) as one."""
    return jnp.concatenate([~jnp.isfinite(udot), jnp.reshape(_not_finite_rows(jnp.ravel(multipliers)), (1,))])


def first_code(*flags):
    """``1 +`` the index of the first set flag over the concatenated ``flags`` (0: none)."""
    f = jnp.concatenate(flags)
    return jnp.where(jnp.any(f), jnp.argmax(f) + 1, 0).astype(jnp.int32)


def error_if_code(x, code, table: CheckTable, where: str):
    """``x``, raising at run time (``equinox.branched_error_if``) if ``code`` is not 0."""
    msgs = tuple(f"{where}: {m}" for m in table.messages)
    return eqx.branched_error_if(x, code != 0, code, msgs)


def raise_for_code(code: int, table: CheckTable, where: str, model: Model, t) -> None:
    """Raise the error of a (concrete) check code: a :class:`SceneError` for an input, a
    :class:`SimulationError` for gimbal lock or a singular result (after
    :func:`flexmb.check_model`, which names a non-physical parameter if there is one)."""
    if not code:
        return
    at = f" at t = {float(np.ravel(np.asarray(t))[0]):.6g}" if np.size(t) == 1 else ""
    msg, group = table.messages[code], table.groups[code]
    if group == "input":
        raise SceneError(f"{where}{at}: {msg}")
    if group == "result":
        check_model(model)
    raise SimulationError(f"{where}{at}: {msg}")


def checked(fn):
    """``fn(model, state, ...)`` compiled with ``equinox.filter_jit`` and called as a user calls
    it: before the trace the state is checked (:meth:`Model.check_state`: its values too when
    concrete), the loads resolved (:meth:`Model.loads`) and a Python-number time made an array
    (a new time never recompiles); after a call from Python a NaN or inf result raises (after
    :func:`flexmb.check_model`, which names a non-physical parameter) while the run-time
    checks are on."""
    jitted = eqx.filter_jit(fn)
    signature = inspect.signature(fn)

    @functools.wraps(fn)
    def call(*args, **kwargs):
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        a = bound.arguments
        model, state = a["model"], a["state"]
        model.check_state(state)
        dtype = state.u.dtype
        if isinstance(a.get("t"), (int, float)):
            a["t"] = jnp.asarray(a["t"], dtype)
        if "loads" in a:
            a["loads"] = model.loads(a["loads"], dtype)
        out = jitted(*bound.args, **bound.kwargs)
        if runtime_checks.enabled() and not is_traced(out):
            leaves = [x for x in jax.tree.leaves(out) if eqx.is_inexact_array(x)]
            if not all(bool(np.all(np.isfinite(np.asarray(x)))) for x in leaves):
                check_model(model)
                raise SimulationError(
                    f"{fn.__name__}: the result is NaN or inf from a finite state (a prescribed "
                    "motion or load at t, or a singular configuration)")
        return out

    return call
