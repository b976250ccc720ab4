"""Run-time checks of the dynamics: which input or result went non-finite, by name.

One evaluation of the forward dynamics computes, next to its result, whether anything is NaN,
inf or singular (:func:`any_bad`: one sum, a few comparisons), and only then the **check
code**: ``1 + i`` for the first of these flags that is set (:func:`check_code`;
:func:`check_table` names each):

1. an entry of ``state.q`` or ``state.u`` is NaN or inf (joint and coordinate named);
2. a quaternion's norm is off 1 by more than :data:`flexmb.model.QUAT_NORM_TOL`;
3. the time is NaN or inf;
4. an entry of the loads (joint effort, point force, body torque) is NaN or inf;
5. a prescribed motion's value, rate or acceleration at ``t`` is NaN or inf;
6. an Euler-angle joint is at gimbal lock (``|cos(middle angle)| < gimbal_tol``);
7. the accelerations or reactions are NaN or inf although all of the above are finite (a
   non-physical parameter or a singular mass matrix: :func:`flexmb.check_model` names the
   parameter).

A call from Python reads the flag and, if set, computes the code and raises
(:func:`raise_for_code`: a :class:`SceneError` for a bad input, a
:class:`flexmb.SimulationError` for a singular result, the time in the message); inside
``jit``/``vmap``/``grad`` it becomes ``equinox.branched_error_if`` (:func:`error_if_bad`),
whose message names the input but cannot carry the time. :class:`runtime_checks` turns the
checks off (``with flexmb.runtime_checks(False): ...``).
"""

from __future__ import annotations

import functools
import inspect
import logging

import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import numpy as np

from .core import joint_coordinates
from .model import QUAT_NORM_TOL, Loads, Model, State, check_model, check_state, resolve_loads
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


class _OurErrors(logging.Filter):
    """Drops JAX's log record of a callback that raised one of flexmb's check errors (the
    caller turns the error into a clean :class:`SceneError`/:class:`SimulationError`)."""

    def filter(self, record):
        exc = record.exc_info[1] if record.exc_info else None
        return not (exc is not None and any(w in str(exc) for w in ("forward_dynamics: ", "simulate: joint")))


# installed once: it only drops records of flexmb's own check errors (docs/checks.md)
logging.getLogger("jax._src.callback").addFilter(_OurErrors())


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
    """The result flags: each acceleration, then the reactions (multipliers) as one (``None``:
    not checked, see :func:`any_bad`)."""
    lam = jnp.zeros(1, bool) if multipliers is None else jnp.reshape(_not_finite_rows(jnp.ravel(multipliers)), (1,))
    return jnp.concatenate([~jnp.isfinite(udot), lam])


def first_code(*flags):
    """``1 +`` the index of the first set flag over the concatenated ``flags`` (0: none)."""
    f = jnp.concatenate(flags)
    return jnp.where(jnp.any(f), jnp.argmax(f) + 1, 0).astype(jnp.int32)


def result_multipliers(model: Model, multipliers):
    """The multipliers the result check reads: only where no coordinate is free (a singular
    mass matrix shows in ``udot``, and a batch that uses only ``udot`` then never computes
    the multipliers for the check)."""
    return None if model.topo.state.nv else multipliers


def any_bad(model: Model, state: State, t, loads: Loads | None, coords, udot, multipliers, gimbal_tol):
    """Whether any check of :func:`check_table` fails, cheaply: NaN and inf propagate through
    one sum of every input and result (the flags and their order are only worked out when
    this is set, :func:`check_code`); ``multipliers``: :func:`result_multipliers`."""
    st = model.topo.state
    parts = [state.q, state.u, jnp.asarray(t), udot] + ([] if multipliers is None else [multipliers])
    if loads is not None:
        parts += [x for x in (loads.effort, loads.point_force, loads.body_torque) if x is not None]
    if st.prescribed:
        parts += [coords.q, coords.qd, coords.qdd_prescribed]
    total = sum(jnp.sum(x) for x in parts)
    bad = ~jnp.isfinite(total)
    if len(st.quat_q):
        bad |= ~jnp.all(jnp.abs(jnp.linalg.norm(state.q[st.quat_q], axis=-1) - 1) <= QUAT_NORM_TOL)
    if st.euler_joints:
        bad |= jnp.any(jnp.abs(jnp.cos(coords.q[np.array([p[0] for p in st.euler_joints]), 4])) < gimbal_tol)
    return bad


def check_code(model: Model, state: State, t, loads: Loads | None, udot, multipliers, gimbal_tol):
    """The check code (:func:`check_table`): 0, or ``1 +`` the first failing check."""
    coords = joint_coordinates(model, state, t)
    return first_code(input_flags(model, state, t, loads, coords, gimbal_tol), result_flags(udot, multipliers))


def error_if_bad(x, bad, operands, table: CheckTable, where: str):
    """``x``, raising at run time (``equinox.branched_error_if``) with the message of the
    check code of ``operands`` (the arguments of :func:`check_code`) if ``bad`` is set. The
    code is only computed when some ``bad`` of a batch is set, and the error is threaded
    through one scalar added to ``x``'s leaves (not through ``x``: a batch's outputs would be
    copied through the conditional)."""
    code = jax.lax.cond(eqxi.unvmap_any(bad), lambda ops: check_code(*ops),
                        lambda ops: jnp.zeros(jnp.shape(bad), jnp.int32), operands)
    msgs = tuple(f"{where}: {m}" for m in table.messages)
    token = eqx.branched_error_if(jnp.zeros((), jnp.int32), code != 0, code, msgs)
    return jax.tree.map(lambda a: a + token.astype(a.dtype) if eqx.is_inexact_array(a) else a, x)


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


#: arguments of a :func:`checked` function that are traced (arrays or pytrees of arrays);
#: the others are static (hashable Python values: iteration counts, names)
TRACED_ARGS = frozenset(("model", "state", "t", "loads", "udot"))


def checked(fn):
    """``fn(model, state, ...)`` compiled with ``jax.jit`` (the arguments in
    :data:`TRACED_ARGS` traced, the others static) and called as a user calls it: before the
    trace the state is checked (:func:`flexmb.model.check_state`: its values too when
    concrete), the loads resolved and a Python-number time made an array (a new time never
    recompiles); after a call from Python a NaN or inf result raises (after
    :func:`flexmb.check_model`, which names a non-physical parameter) while the run-time
    checks are on. ``jax.jit`` rather than ``equinox.filter_jit``: a model's leaves are all
    arrays, and partitioning it on every call costs more than a small call."""
    signature = inspect.signature(fn)
    static = tuple(i for i, name in enumerate(signature.parameters) if name not in TRACED_ARGS)
    jitted = jax.jit(fn, static_argnums=static)

    @functools.wraps(fn)
    def call(*args, **kwargs):
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        a = bound.arguments
        model, state = a["model"], a["state"]
        check_state(model, state)
        dtype = state.u.dtype
        if isinstance(a.get("t"), (int, float)):
            a["t"] = np.asarray(a["t"], dtype)  # an array, so a new value never recompiles
        if "loads" in a:
            a["loads"] = resolve_loads(model, a["loads"], dtype)
        out = jitted(*bound.args)
        if runtime_checks.enabled() and not is_traced(out):
            leaves = [x for x in jax.tree.leaves(out) if eqx.is_inexact_array(x)]
            if not all(np.isfinite(np.asarray(x)).all() for x in leaves):
                check_model(model)
                raise SimulationError(
                    f"{fn.__name__}: the result is NaN or inf from a finite state (a prescribed "
                    "motion or load at t, or a singular configuration)")
        return out

    return call
