"""Errors of scene construction and validation: every message names the body, joint or field."""

from __future__ import annotations

import numpy as np


class SceneError(ValueError):
    """Raised for an invalid scene; the message names the body, joint or field."""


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
