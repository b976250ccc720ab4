"""Physical parameters of a compiled model: reading and replacing them by body name, and
checking that they are physical (:func:`check_model`).

A parameter is an array leaf of :class:`Model` with the slot axis first (``mass [S]``,
``inertia [S, 3, 3]``, ``modal_stiffness [S, n, n]``, ...). :func:`replace_body_param` is the
one way to set one (identification uses it): outside traced code it refuses a non-physical
value with a :class:`SceneError` naming the body and field; inside ``jit``/``grad`` (an
optimiser's step) the same conditions are a run-time error (``equinox.error_if``). To keep an
optimiser inside the physical set, optimise an unconstrained variable and map it there, e.g.
``mass = exp(log_mass)``, ``modal_stiffness = L L^T``.

The parameters of prescribed motions (``Model.prescribed_args``, by joint name) are set with
:func:`replace_prescribed_args` the same way: no recompile, differentiable.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..scene import SceneError
from ._types import Model

#: Relative tolerance of the symmetry, definiteness and triangle-inequality checks.
PARAM_RTOL = 1e-9

#: Fields with one value per body (slot axis first) that :func:`replace_body_param` may set,
#: with what each must satisfy.
BODY_FIELDS = {
    "mass": "non-negative",
    "com": "finite",
    "inertia": "inertia",
    "joint_position": "finite",
    "joint_orientation": "rotation",
    "stiffness": "non-negative",
    "damping": "non-negative",
    "rest": "finite",
    "modal_stiffness": "psd",
    "modal_damping": "psd",
}


def _slot(model: Model, body: str) -> int:
    return int(model.topo.names.slot_of_body[model.body_index(body)])


def _violation(kind: str, v: np.ndarray) -> str | None:
    """Why the concrete value ``v`` breaks ``kind`` (None if it does not)."""
    if not v.size:
        return None
    if not np.all(np.isfinite(v)):
        return "is NaN or inf"
    if kind == "non-negative" and np.any(v < 0):
        return f"must be non-negative, got {v.tolist()}"
    if kind in ("inertia", "psd"):
        if v.ndim != 2 or v.shape[0] != v.shape[1]:
            return f"must be a square matrix, got shape {v.shape}"
        scale = max(float(np.abs(v).max()), 1e-300)
        if np.abs(v - v.T).max() > PARAM_RTOL * scale + 1e-300:
            return f"is not symmetric: {v.tolist()}"
        ev = np.linalg.eigvalsh(0.5 * (v + v.T))
        if ev.size and ev.min() < -PARAM_RTOL * scale:
            return f"is not positive semi-definite (eigenvalues {ev.tolist()})"
        if kind == "inertia" and ev.size == 3 and ev[0] + ev[1] < ev[2] - PARAM_RTOL * scale:
            return f"breaks the triangle inequality of principal moments ({ev.tolist()}): no mass distribution has it"
    if kind == "rotation":
        if v.shape != (3, 3) or np.abs(v @ v.T - np.eye(3)).max() > 1e-6 or np.linalg.det(v) < 0:
            return "is not a rotation matrix"
    return None


def physical(field: str, value):
    """Whether ``value`` meets the condition of ``field`` (:data:`BODY_FIELDS`), as a boolean
    scalar (traceable): finite, and non-negative, symmetric positive semi-definite or a
    physical inertia as the field asks."""
    return _traced_ok(BODY_FIELDS[field], value)


def _traced_ok(kind: str, v):
    """The condition of ``kind`` on a traced value, as a boolean scalar."""
    ok = jnp.all(jnp.isfinite(v))
    if kind == "non-negative":
        ok &= jnp.all(v >= 0)
    elif kind in ("inertia", "psd"):
        scale = jnp.maximum(jnp.abs(v).max(), 1e-300)
        ok &= jnp.abs(v - jnp.swapaxes(v, -1, -2)).max() <= PARAM_RTOL * scale + 1e-300
        ev = jnp.linalg.eigvalsh(0.5 * (v + jnp.swapaxes(v, -1, -2)))
        ok &= ev.min() >= -PARAM_RTOL * scale
        if kind == "inertia":
            ok &= ev[0] + ev[1] >= ev[2] - PARAM_RTOL * scale
    return ok


def replace_body_param(model: Model, field: str, body: str, value, *, traced_check: bool = True) -> Model:
    """``model`` with one body's (or its joint's) parameter replaced, e.g.
    ``replace_body_param(model, "mass", "link2", 2.0)``; differentiable in ``value``.

    ``field`` is one of :data:`BODY_FIELDS`: ``mass`` (>= 0), ``com``, ``inertia`` (symmetric,
    positive semi-definite, principal moments obeying the triangle inequality), the joint's
    ``joint_position``, ``joint_orientation`` (a rotation), ``stiffness``, ``damping`` (>= 0),
    ``rest``, and a flexible body's ``modal_stiffness`` / ``modal_damping`` (its ``k x k``
    block, symmetric positive semi-definite). A non-physical value raises a
    :class:`SceneError` naming the body and field; inside traced code it is a run-time error
    (the module docstring says how to keep an optimiser physical), unless ``traced_check=False``:
    then a caller that masks non-physical values itself (identification: a NaN residual, a
    rejected trial) tests them with :func:`physical`."""
    if field not in BODY_FIELDS:
        raise SceneError(f"replace_body_param: unknown field '{field}' (one of {sorted(BODY_FIELDS)})")
    s = _slot(model, body)
    old = getattr(model, field)
    shape = old.shape[1:]
    if field in ("modal_stiffness", "modal_damping"):
        k = model.topo.flex.data[body].n_modes if body in model.topo.flex.data else 0
        if not k:
            raise SceneError(f"replace_body_param: body '{body}' is rigid: it has no '{field}'")
        shape = (k, k)
    where = f"replace_body_param: body '{body}' field '{field}'"
    if isinstance(value, jax.core.Tracer):
        value = jnp.asarray(value, old.dtype)
    else:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise SceneError(f"{where} must be numeric, got {value!r}") from None
        if arr.shape != shape:
            raise SceneError(f"{where} must have shape {shape}, got {arr.shape}")
        why = _violation(BODY_FIELDS[field], arr)
        if why:
            raise SceneError(f"{where} {why}")
        value = jnp.asarray(value, old.dtype)
    if value.shape != shape:
        raise SceneError(f"{where} must have shape {shape}, got {value.shape}")
    if isinstance(value, jax.core.Tracer) and traced_check:
        value = eqx.error_if(value, ~_traced_ok(BODY_FIELDS[field], value),
                             f"{where}: the value is not physical ({BODY_FIELDS[field]}); optimise an "
                             "unconstrained variable mapped into the physical set (flexmb.model._params)")
    if field in ("modal_stiffness", "modal_damping"):
        new = old.at[s, :shape[0], :shape[1]].set(value)
    else:
        new = old.at[s].set(value)
    return eqx.tree_at(lambda m: getattr(m, field), model, new)


def body_param(model: Model, field: str, body: str):
    """One body's value of a parameter (the inverse of :func:`replace_body_param`)."""
    if field not in BODY_FIELDS:
        raise SceneError(f"body_param: unknown field '{field}' (one of {sorted(BODY_FIELDS)})")
    v = getattr(model, field)[_slot(model, body)]
    if field in ("modal_stiffness", "modal_damping"):
        k = model.topo.flex.data[body].n_modes if body in model.topo.flex.data else 0
        v = v[:k, :k]
    return v


def _structure_mismatch(old, new, new_def) -> str:
    """How ``new`` differs from the compiled pytree ``old``: dict keys, else tree structures."""
    keys = lambda tree: sorted(tree, key=str)  # noqa: E731
    if isinstance(old, dict) and isinstance(new, dict) and keys(old) != keys(new):
        return f"args must have the compiled keys {keys(old)}, got keys {keys(new)}"
    expected = f"keys {keys(old)}, structure " if isinstance(old, dict) else ""
    return (f"args must have the compiled {expected}{jax.tree_util.tree_structure(old)} "
            f"(an array leaf for each number), got {new_def}")


def replace_prescribed_args(model: Model, joint: str, args) -> Model:
    """``model`` with joint ``joint``'s prescribed-motion parameters replaced, e.g.
    ``replace_prescribed_args(model, "hub", {"rate": 3.0})``; differentiable in ``args``.

    The joint must have been given ``prescribed_args`` (:class:`flexmb.Joint`); ``args`` must
    have the same pytree structure (the same dict keys) and leaf shapes as the compiled ones
    (``model.prescribed_args[joint]``), else a :class:`SceneError` naming the joint. Its leaves
    become arrays of the model's dtype, traced leaves of the model: the public functions, which
    take the model as a traced argument, run the new values without recompiling. Concrete
    leaves must be real and finite; traced ones (inside ``jit``/``grad``) are not checked here
    (the run-time checks report a NaN or inf prescribed motion)."""
    current = model.prescribed_args
    if joint not in current:
        if joint not in model.topo.names.joint_names:
            raise SceneError(f"replace_prescribed_args: unknown joint '{joint}' "
                             f"(joints with prescribed_args: {sorted(current)})")
        raise SceneError(f"replace_prescribed_args: joint '{joint}' has no prescribed_args (give the "
                         "joint prescribed_args=... in the scene; joints with them: "
                         f"{sorted(current)})")
    where = f"replace_prescribed_args: joint '{joint}'"
    old = current[joint]
    old_leaves, old_def = jax.tree_util.tree_flatten(old)
    try:
        new_paths, new_def = jax.tree_util.tree_flatten_with_path(args, is_leaf=lambda x: x is None)
    except (TypeError, ValueError) as exc:
        raise SceneError(f"{where}: args is not a pytree ({exc})") from None
    if new_def != old_def:
        raise SceneError(f"{where}: {_structure_mismatch(old, args, new_def)}")
    leaves = []
    for (path, leaf), ref in zip(new_paths, old_leaves):
        what = f"{where} args{jax.tree_util.keystr(path)}"
        if isinstance(leaf, jax.core.Tracer):
            value = jnp.asarray(leaf, ref.dtype)
        else:
            try:
                arr = np.asarray(leaf)
            except (TypeError, ValueError):
                raise SceneError(f"{what} must be numeric, got {leaf!r}") from None
            if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer)
                                         or np.issubdtype(arr.dtype, np.floating)):
                raise SceneError(f"{what} must be a real number or array, got {leaf!r}")
            if not np.all(np.isfinite(arr)):
                raise SceneError(f"{what} is NaN or inf ({arr.tolist()})")
            value = jnp.asarray(leaf, ref.dtype)
        if value.shape != ref.shape:
            raise SceneError(f"{what} must have shape {ref.shape} (as compiled), got {value.shape}")
        leaves.append(value)
    new = dict(current)
    new[joint] = jax.tree_util.tree_unflatten(old_def, leaves)
    return eqx.tree_at(lambda m: m.prescribed_args, model, new)


def check_model(model: Model) -> None:
    """Raise a :class:`SceneError` naming the body and field if a parameter of ``model`` is
    non-finite or non-physical (a model built by :func:`compile_scene` passes; this catches
    values set later, e.g. with ``eqx.tree_at``). Needs concrete values (not inside ``jit``)."""
    topo = model.topo
    names = {int(s): b for s, b in zip(topo.names.slot_of_body, topo.names.body_names)}
    for field, kind in BODY_FIELDS.items():
        arr = np.asarray(getattr(model, field))
        for s, body in names.items():
            v = arr[s]
            if field in ("modal_stiffness", "modal_damping"):
                k = topo.flex.data[body].n_modes if body in topo.flex.data else 0
                v = v[:k, :k]
            why = _violation(kind, v)
            if why:
                raise SceneError(f"model: body '{body}' field '{field}' {why}")
    for joint, args in model.prescribed_args.items():
        for path, leaf in jax.tree_util.tree_leaves_with_path(args):
            try:
                finite = np.all(np.isfinite(np.asarray(leaf, dtype=float)))
            except (TypeError, ValueError):
                raise SceneError(f"model: joint '{joint}' field 'prescribed_args'{jax.tree_util.keystr(path)} "
                                 f"must be numeric, got {leaf!r}") from None
            if not finite:
                raise SceneError(f"model: joint '{joint}' field 'prescribed_args'{jax.tree_util.keystr(path)} "
                                 "is NaN or inf")
    for path, leaf in jax.tree_util.tree_leaves_with_path(model):
        if not eqx.is_array(leaf) or np.all(np.isfinite(np.asarray(leaf))):
            continue
        field = jax.tree_util.keystr(path).lstrip(".")
        arr = np.asarray(leaf)
        if field in ("points", "point_modes"):
            bad = [p for i, p in enumerate(topo.names.point_names) if not np.all(np.isfinite(arr[i]))]
            raise SceneError(f"model: field '{field}' is NaN or inf at point '{bad[0]}'")
        if arr.ndim and arr.shape[0] == topo.tree.S:
            bad = [b for s, b in names.items() if not np.all(np.isfinite(arr[s]))]
            raise SceneError(f"model: field '{field}' is NaN or inf for body '{bad[0] if bad else '?'}'")
        raise SceneError(f"model: field '{field}' is NaN or inf")
