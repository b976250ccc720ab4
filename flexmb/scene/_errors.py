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


