"""Measurements: what a sensor saw, at its sample times, with its noise level, and the model's
prediction of it from the simulated states (docs/identification.md §2).

Each measurement is a time series ``y_k`` at times ``t_k`` with noise standard deviation
``sigma``: one number, one per sample (``[T]``), or any array that broadcasts against the data
``[T, ...]`` (e.g. one per component, ``[3]``). Its
whitened residual is ``(h(x(t_k); theta) - y_k) / sigma``, with ``h`` the sensor model:

* :func:`point`: a named point's position, velocity or acceleration (an accelerometer without
  gravity: the point's inertial acceleration), in inertial axes or in a body's axes;
* :func:`coordinate`: a joint coordinate or its rate (an encoder, a tachometer);
* :func:`angular_velocity`: a body's angular velocity in its own axes (a gyro);
* :func:`attitude`: a body's attitude (a star tracker); the residual is the small rotation
  ``vee(skew(R_data^T R))`` (rad), so ``sigma`` is an angle;
* :func:`strain`: a beam's strain at a gauge station (:func:`flexmb.beam_strain`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import runtime_checks
from .._dynamics import forward_dynamics
from .._outputs import beam_strain, kinematics, points
from ..core import position_derivative
from ..model import State
from ..scene import SceneError

STRAIN_COMPONENTS = ("axial", "curvature_y", "curvature_z", "twist", "surface")
POINT_QUANTITIES = ("position", "velocity", "acceleration")


@dataclasses.dataclass(frozen=True, eq=False)
class Measurement:
    """A sensor's time series. Build it with :func:`point`, :func:`coordinate`,
    :func:`angular_velocity`, :func:`attitude` or :func:`strain`.

    Attributes:
        kind, target: the sensor model and the point, joint or body it reads.
        options: the sensor's settings (quantity, axes, rate, station, component...).
        times: sample times ``[T]`` (strictly increasing); data: ``[T, ...]``; sigma: noise
            standard deviation, broadcast against ``data``.
        name: a label for reports (default from the kind and target).
    """

    kind: str
    target: str
    options: tuple
    times: np.ndarray
    data: np.ndarray
    sigma: np.ndarray
    name: str

    @property
    def label(self) -> str:
        return self.name

    @property
    def shape(self) -> tuple:
        """The shape of one sample."""
        return self.data.shape[1:]

    def option(self, key):
        return dict(self.options)[key]


def _series(kind, target, options, times, data, sigma, sample_shape, name):
    label = name or f"{target}.{kind}" + "".join(f"[{v}]" for k, v in options if k in ("quantity", "coordinate", "component") and v)
    where = f"identify: measurement '{label}'"
    try:
        t = np.asarray(times, float)
        y = np.asarray(data, float)
        s = np.asarray(sigma, float)
    except (TypeError, ValueError):
        raise SceneError(f"{where}: times, data and sigma must be numeric arrays") from None
    if t.ndim != 1 or t.size < 1:
        raise SceneError(f"{where}: times must be a non-empty 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise SceneError(f"{where}: times contain NaN or inf (sample {int(np.flatnonzero(~np.isfinite(t))[0])})")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise SceneError(f"{where}: times must increase strictly (sample {k + 1}: {t[k + 1]} after {t[k]})")
    if y.shape != (t.size,) + sample_shape:
        raise SceneError(f"{where}: data has shape {y.shape}, but {t.size} sample times need shape "
                         f"{(t.size,) + sample_shape} (mismatched sample times?)")
    bad = ~np.isfinite(y)
    if bad.any():
        k = int(np.argwhere(bad)[0][0])
        raise SceneError(f"{where}: data contain NaN or inf ({int(bad.sum())} values; first at sample {k}, t = {t[k]}); "
                         "drop those samples (each measurement has its own sample times)")
    if s.ndim == 1 and s.size == t.size and y.ndim > 1 and s.size > 1:   # one sigma per sample
        s = s.reshape((t.size,) + (1,) * (y.ndim - 1))
    try:
        s = np.broadcast_to(s, y.shape).copy()
    except ValueError:
        raise SceneError(f"{where}: sigma of shape {s.shape} does not broadcast against the data {y.shape}") from None
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise SceneError(f"{where}: sigma (the noise standard deviation) must be positive and finite")
    return Measurement(kind, target, tuple(options), t, y, s, label)


def point(name: str, times, data, sigma, *, quantity: str = "position", axes: str | None = None,
          label: str | None = None) -> Measurement:
    """Named point ``name``'s ``quantity`` (``"position"``, ``"velocity"`` or
    ``"acceleration"``) ``[T, 3]``, in inertial axes or (``axes``) in a body's axes."""
    if quantity not in POINT_QUANTITIES:
        raise SceneError(f"identify: point '{name}': quantity must be one of {POINT_QUANTITIES}, got {quantity!r}")
    return _series("point", name, (("quantity", quantity), ("axes", axes)), times, data, sigma, (3,), label)


def coordinate(joint: str, coordinate: str, times, data, sigma, *, rate: bool = False,
               label: str | None = None) -> Measurement:
    """Joint ``joint``'s free scalar coordinate (or, ``rate``, its rate) ``[T]``."""
    return _series("coordinate", joint, (("coordinate", coordinate), ("rate", bool(rate))), times, data, sigma,
                   (), label or f"{joint}.{coordinate}" + ("_rate" if rate else ""))


def angular_velocity(body: str, times, data, sigma, *, label: str | None = None) -> Measurement:
    """Body ``body``'s angular velocity in its own axes (a gyro) ``[T, 3]`` (rad/s)."""
    return _series("angular_velocity", body, (), times, data, sigma, (3,), label or f"{body}.angular_velocity")


def attitude(body: str, times, data, sigma, *, label: str | None = None) -> Measurement:
    """Body ``body``'s attitude, rotation matrices (body to inertial) ``[T, 3, 3]``; ``sigma`` in
    rad (one number or one per axis), the residual the small rotation between data and model."""
    m = _series("attitude", body, (), times, data, np.ones(3), (3, 3), label or f"{body}.attitude")
    R = m.data
    if np.abs(np.einsum("tji,tjk->tik", R, R) - np.eye(3)).max() > 1e-6 or np.any(np.linalg.det(R) <= 0):
        raise SceneError(f"identify: measurement '{m.label}': data must be rotation matrices (orthonormal, det +1)")
    s = np.asarray(sigma, float)
    if s.ndim == 1 and s.size == R.shape[0] and s.size != 3:   # one sigma per sample
        s = s[:, None]
    try:
        s = np.broadcast_to(s, (R.shape[0], 3)).copy()
    except ValueError:
        raise SceneError(f"identify: measurement '{m.label}': sigma must be one angle or one per axis") from None
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise SceneError(f"identify: measurement '{m.label}': sigma must be positive and finite")
    return dataclasses.replace(m, sigma=s)


def strain(body: str, x: float, times, data, sigma, *, component: str = "axial", fibre=(0.0, 0.0),
           label: str | None = None) -> Measurement:
    """Beam ``body``'s strain ``component`` (one of :data:`STRAIN_COMPONENTS`, as
    :func:`flexmb.beam_strain`) at station ``x`` ``[T]`` (a strain gauge)."""
    if component not in STRAIN_COMPONENTS:
        raise SceneError(f"identify: strain of '{body}': component must be one of {STRAIN_COMPONENTS}, got {component!r}")
    return _series("strain", body, (("x", float(x)), ("component", component), ("fibre", tuple(map(float, fibre)))),
                   times, data, sigma, (), label or f"{body}.strain[{component}@{float(x):g}]")


def check_against(model, m: Measurement) -> None:
    """Refuse a measurement the model cannot predict (unknown point, joint, body, coordinate)."""
    where = f"identify: measurement '{m.label}'"
    if m.kind == "point":
        if m.target not in model.point_names:
            raise SceneError(f"{where}: unknown point '{m.target}' (points: {list(model.point_names)})")
        axes = m.option("axes")
        if axes is not None and axes not in model.body_names:
            raise SceneError(f"{where}: axes: unknown body '{axes}' (bodies: {list(model.body_names)})")
    elif m.kind == "coordinate":
        if m.target not in model.joint_names:
            raise SceneError(f"{where}: unknown joint '{m.target}' (joints: {list(model.joint_names)})")
        c = m.option("coordinate")
        index = model.topo.state.v_index if m.option("rate") else model.topo.state.q_index
        if (m.target, c) not in index:
            free = [k for (j, k) in index if j == m.target]
            raise SceneError(f"{where}: joint '{m.target}' has no free coordinate '{c}' (free: {free})")
        if index[(m.target, c)][1] != 1:
            raise SceneError(f"{where}: coordinate '{c}' of joint '{m.target}' is a quaternion; measure "
                             "the body's attitude instead")
    elif m.kind in ("angular_velocity", "attitude"):
        if m.target not in model.body_names:
            raise SceneError(f"{where}: unknown body '{m.target}' (bodies: {list(model.body_names)})")
    elif m.kind == "strain":
        if m.target not in model.body_names:
            raise SceneError(f"{where}: unknown body '{m.target}' (bodies: {list(model.body_names)})")
        fd = model.topo.flex.data.get(m.target)
        if fd is None or fd.kind != "beam":
            raise SceneError(f"{where}: body '{m.target}' is not a beam (beams: "
                             f"{[b for b, d in model.topo.flex.data.items() if d.kind == 'beam']})")
        x = m.option("x")
        if not 0.0 <= x <= fd.length:
            raise SceneError(f"{where}: station x = {x} is off beam '{m.target}' [0, {fd.length}]")
    else:
        raise SceneError(f"{where}: unknown kind '{m.kind}'")


def _slot(model, body):
    return int(model.topo.names.slot_of_body[model.body_index(body)])


def predict(model, m: Measurement, q, u, ts, controls, args):
    """The model's prediction of ``m`` from the states ``q [T, nq]``, ``u [T, nv]`` at its
    sample times ``ts [T]`` (traceable); attitude: the rotation matrices."""
    if m.kind == "coordinate":
        c = m.option("coordinate")
        if m.option("rate"):
            i0, _ = model.topo.state.v_index[(m.target, c)]
            return u[:, i0]
        i0, _ = model.topo.state.q_index[(m.target, c)]
        return q[:, i0]

    def each(f):
        return jax.lax.map(lambda a: f(State(a[0], a[1]), a[2]), (q, u, ts))

    if m.kind == "point":
        p = model.point_index(m.target)
        quantity, axes = m.option("quantity"), m.option("axes")

        def value(state, t):
            if quantity == "acceleration":
                loads = None if controls is None else controls(t, state, args)
                # no run-time check: after a failed solve (a trial point of a fit) the states are
                # NaN, and the residual is masked as failed (Problem.residual_x), not raised on
                with runtime_checks(False):
                    udot = forward_dynamics(model, state, t, loads).udot
                qdot = position_derivative(model, state)
                fn = lambda q_, u_, t_: points(model, State(q_, u_), t_)[1][p]  # noqa: E731
                v = jax.jvp(fn, (state.q, state.u, t), (qdot, udot, jnp.ones_like(t)))[1]
            else:
                v = points(model, state, t)[0 if quantity == "position" else 1][p]
            if axes is not None:
                T = kinematics(model, state, t, accelerations=False).T[_slot(model, axes)]
                v = T.T @ v
            return v

        return each(value)
    if m.kind == "angular_velocity":
        s = _slot(model, m.target)
        return each(lambda state, t: kinematics(model, state, t, accelerations=False).v[s, 3:6])
    if m.kind == "attitude":
        s = _slot(model, m.target)
        return each(lambda state, t: kinematics(model, state, t, accelerations=False).T[s])
    if m.kind == "strain":
        x, comp, fibre = m.option("x"), m.option("component"), m.option("fibre")
        return each(lambda state, t: beam_strain(model, state, m.target, x, fibre, t)[comp])
    raise SceneError(f"identify: unknown measurement kind '{m.kind}'")


def whitened(m: Measurement, prediction, data, sigma):
    """``(h - y) / sigma`` (attitude: the small rotation between data and model over sigma)."""
    if m.kind == "attitude":
        A = jnp.einsum("tji,tjk->tik", data, prediction)
        r = 0.5 * jnp.stack([A[:, 2, 1] - A[:, 1, 2], A[:, 0, 2] - A[:, 2, 0], A[:, 1, 0] - A[:, 0, 1]], -1)
        return r / sigma
    return (prediction - data) / sigma
