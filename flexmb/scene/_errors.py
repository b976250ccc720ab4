"""Errors of scene construction and validation: every message names the body, joint or field."""

from __future__ import annotations

import jax
import numpy as np

#: What JAX raises when a user function treats a traced value as a concrete one.
_TRACER_ERRORS = (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError,
                  jax.errors.TracerBoolConversionError, jax.errors.TracerIntegerConversionError)


class SceneError(ValueError):
    """Raised for an invalid scene or input; the message names the body, joint, field or
    argument."""


class FlexmbWarning(UserWarning):
    """Base class of flexmb's warnings (filter them all with ``warnings.simplefilter``)."""


class PhysicsWarning(FlexmbWarning):
    """The scene asks for physics the model cannot hold (a tether in compression, far more modes
    than the run needs); the message names the body."""


class AccuracyWarning(FlexmbWarning):
    """A result may not be accurate: loose or unreachable tolerances, float32, or an
    accuracy audit (energy balance, error estimate) above its threshold."""


def finite_array(value, shape, what):
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SceneError(f"{what}: expected numbers of shape {shape}, got {value!r}") from exc
    if shape is not None and a.shape != shape:
        raise SceneError(f"{what}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise SceneError(f"{what}: contains NaN or inf ({a.tolist()})")
    return a




def body_where(name) -> str:
    """``"body 'name'"`` for messages, after checking the name is a non-empty string."""
    if not isinstance(name, str) or not name:
        raise SceneError(f"body name must be a non-empty string, got {name!r}")
    return f"body '{name}'"


def positive(value, what) -> float:
    """A finite positive number, or a :class:`SceneError` naming ``what``."""
    v = float(finite_array(value, (), what))
    if v <= 0:
        raise SceneError(f"{what} must be positive, got {v}")
    return v


def traced_call(fn, what, *args):
    """``fn(*args)`` for a user function that JAX traces (controls, prescribed motions), with a
    :class:`SceneError` naming ``what`` when it uses NumPy or Python control flow on a traced
    value."""
    try:
        return fn(*args)
    except _TRACER_ERRORS as exc:
        raise SceneError(
            f"{what} is traced by JAX: use jax.numpy (jnp.sin, jnp.where), not NumPy, math or Python "
            f"if/float() on its arguments ({type(exc).__name__})") from exc
