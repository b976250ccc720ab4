"""Motion profiles: functions of time as data.

A profile is an :class:`equinox.Module` whose fields are numbers, called as ``profile(t)``.
It can be a joint's prescribed motion (``Revolute(..., prescribed={"angle": profile})``: its
numbers are then part of the compiled model's structure) or a controller's target
(:class:`flexmb.control.JointPD`: its numbers are traced, so a new target never recompiles).
Rates and accelerations are the profile's derivatives by ``jax.jvp``; every profile here is
at least twice continuously differentiable where it is used as a rest-to-rest move.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..scene import SceneError


def smoothstep(s):
    """The quintic rest-to-rest blend ``h(s) = 10 s^3 - 15 s^4 + 6 s^5`` on ``s`` clipped to
    ``[0, 1]``: ``h(0) = 0``, ``h(1) = 1``, and ``h'``, ``h''`` vanish at both ends (minimum
    jerk), so a move built from it starts and stops without a jump in acceleration."""
    s = jnp.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def traced(*values) -> bool:
    """Whether any of ``values`` is a JAX tracer (a profile or law built inside ``jit``,
    ``vmap`` or a derivative: its checks are skipped for those values)."""
    return any(isinstance(v, jax.core.Tracer) for v in jax.tree.leaves(values))


def finite_number(value, what):
    """``float(value)``, or a :class:`flexmb.SceneError` saying ``what`` must be a finite
    number (a traced value passes through unchecked)."""
    if isinstance(value, jax.core.Tracer):
        return value
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise SceneError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise SceneError(f"{what} must be finite, got {v}")
    return v


class Profile(eqx.Module):
    """A function of time ``t -> value`` (abstract)."""

    def __call__(self, t):
        raise NotImplementedError

    def rate(self, t):
        """``d value / dt`` (forward-mode derivative)."""
        t = jnp.asarray(t, float)
        return jax.jvp(self.__call__, (t,), (jnp.ones_like(t),))[1]

    def acceleration(self, t):
        """``d^2 value / dt^2``."""
        t = jnp.asarray(t, float)
        return jax.jvp(self.rate, (t,), (jnp.ones_like(t),))[1]


class Hold(Profile):
    """A constant ``value``."""

    value: float = 0.0

    def __check_init__(self):
        finite_number(self.value, "Hold: field 'value'")

    def __call__(self, t):
        return jnp.zeros_like(jnp.asarray(t, float)) + self.value


class SmoothStep(Profile):
    """A rest-to-rest move from ``start`` (for ``t <= t0``) to ``end`` (for ``t >= t1``):
    ``start + (end - start) h((t - t0) / (t1 - t0))`` with the quintic blend :func:`smoothstep`.
    Peak rate ``15/8 (end - start) / (t1 - t0)``, peak acceleration ``10 / sqrt(3) (end -
    start) / (t1 - t0)^2``."""

    start: float
    end: float
    t0: float
    t1: float

    def __check_init__(self):
        for f in ("start", "end", "t0", "t1"):
            finite_number(getattr(self, f), f"SmoothStep: field '{f}'")
        if not traced(self.t0, self.t1) and not float(self.t1) > float(self.t0):
            raise SceneError(f"SmoothStep: field 't1' ({self.t1}) must be after field 't0' ({self.t0})")

    def __call__(self, t):
        t = jnp.asarray(t, float)
        return self.start + (self.end - self.start) * smoothstep((t - self.t0) / (self.t1 - self.t0))


class Waypoints(Profile):
    """Rest-to-rest moves through ``values[k]`` at ``times[k]`` (strictly increasing): between
    two waypoints the value follows :class:`SmoothStep`; before the first and after the last
    it holds. ``sum_k (v_{k+1} - v_k) h((t - t_k) / (t_{k+1} - t_k))`` over the segments."""

    times: tuple[float, ...]
    values: tuple[float, ...]

    def __check_init__(self):
        if traced(self.times, self.values):
            return
        if len(self.times) != len(self.values) or len(self.times) < 2:
            raise SceneError(f"Waypoints: fields 'times' and 'values' need the same length >= 2, got "
                             f"{len(self.times)} and {len(self.values)}")
        ts = [finite_number(x, f"Waypoints: field 'times'[{i}]") for i, x in enumerate(self.times)]
        for i, x in enumerate(self.values):
            finite_number(x, f"Waypoints: field 'values'[{i}]")
        if any(b <= a for a, b in zip(ts, ts[1:])):
            raise SceneError(f"Waypoints: field 'times' must be strictly increasing, got {ts}")

    def __init__(self, times, values):
        if traced(times, values):  # built inside jit/vmap/grad: keep the traced entries
            self.times = tuple(jnp.reshape(jnp.asarray(times, float), (-1,)))
            self.values = tuple(jnp.reshape(jnp.asarray(values, float), (-1,)))
        else:
            self.times = tuple(np.asarray(times, float).reshape(-1).tolist())
            self.values = tuple(np.asarray(values, float).reshape(-1).tolist())

    def __call__(self, t):
        t = jnp.asarray(t, float)
        ts, vs = jnp.asarray(self.times, float), jnp.asarray(self.values, float)
        s = (t[..., None] - ts[:-1]) / (ts[1:] - ts[:-1])
        return vs[0] + jnp.sum((vs[1:] - vs[:-1]) * smoothstep(s), -1)


class Sine(Profile):
    """``offset + amplitude sin(2 pi frequency (t - t0) + phase)`` for ``t0 <= t <= t1``, and
    its end values outside (``t1 = inf``: forever)."""

    amplitude: float
    frequency: float
    phase: float = 0.0
    offset: float = 0.0
    t0: float = 0.0
    t1: float = math.inf

    def __check_init__(self):
        for f in ("amplitude", "frequency", "phase", "offset", "t0"):
            finite_number(getattr(self, f), f"Sine: field '{f}'")
        if not traced(self.t0, self.t1):
            if math.isnan(float(self.t1)) or not float(self.t1) > float(self.t0):
                raise SceneError(f"Sine: field 't1' ({self.t1}) must be after field 't0' ({self.t0}) (inf: forever)")

    def __call__(self, t):
        t = jnp.clip(jnp.asarray(t, float), self.t0, self.t1)
        return self.offset + self.amplitude * jnp.sin(2 * jnp.pi * self.frequency * (t - self.t0) + self.phase)


#: the profile types by name (scene files refer to them so)
PROFILES = {cls.__name__: cls for cls in (Hold, SmoothStep, Waypoints, Sine)}
