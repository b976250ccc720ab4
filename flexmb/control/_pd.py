"""Joint controllers as data: proportional-derivative laws on named joint coordinates.

A :class:`JointPD` law drives one free coordinate ``q`` of a joint towards a target profile
``r(t)`` (:mod:`flexmb.control._profiles`) with the effort

    tau = kp (r(t) - q) + kd (r'(t) - qdot) + feedforward,     clipped to |tau| <= limit,

applied as a joint effort (a torque on a revolute, a force on a prismatic coordinate): the
reaction acts on the parent, so the momentum the actuator gives the child is taken from the
parent body (a spacecraft platform, a mobile base). :class:`Controller` binds a list of laws
to a compiled model and is the ``controls(t, state, args) -> Loads`` function
:func:`flexmb.simulate` takes. Its gains and targets are array leaves: a new gain or target
value does not recompile, and ``jax.grad`` with respect to them works (a controller is an
``equinox.Module``; pass it to ``simulate`` as data).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import Loads, Model
from ..scene import SceneError
from ._profiles import Hold, Profile, finite_number, traced


class JointPD(eqx.Module):
    """``tau = kp (r(t) - q) + kd (r'(t) - qdot) + feedforward`` on coordinate ``coordinate``
    of joint ``joint`` (default: the joint's one free coordinate), ``|tau| <= limit``.

    Args:
        joint: joint name; coordinate: its scalar free coordinate (``"angle"``, ``"disp"``,
            ``"angle1"``...; a quaternion rotation has no scalar error and is refused).
        target: a :class:`Profile` or a number (held).
        kp, kd: stiffness (N m/rad or N/m) and damping (N m s/rad or N s/m) gains, ``>= 0``.
        feedforward: a constant effort added to the law.
        limit: actuator saturation ``> 0`` (default none).
    """

    joint: str = eqx.field(static=True)
    target: Profile
    kp: float
    kd: float
    coordinate: str | None = eqx.field(default=None, static=True)
    feedforward: float = 0.0
    limit: float = math.inf

    def __init__(self, joint, target, kp, kd, coordinate=None, feedforward=0.0, limit=math.inf):
        if not isinstance(joint, str) or not joint:
            raise SceneError(f"JointPD: field 'joint' must be a joint name, got {joint!r}")
        where = f"JointPD on joint '{joint}'"
        self.joint, self.coordinate = joint, coordinate
        self.target = target if isinstance(target, Profile) else Hold(finite_number(target, f"{where}: field 'target'"))
        self.kp = finite_number(kp, f"{where}: field 'kp'")
        self.kd = finite_number(kd, f"{where}: field 'kd'")
        self.feedforward = finite_number(feedforward, f"{where}: field 'feedforward'")
        self.limit = limit if traced(limit) else float(limit)
        for f in ("kp", "kd"):
            if not traced(getattr(self, f)) and getattr(self, f) < 0:
                raise SceneError(f"{where}: gains must be >= 0, got {f} = {getattr(self, f)}")
        if not traced(self.limit) and not self.limit > 0:  # (NaN is refused too)
            raise SceneError(f"{where}: field 'limit' must be > 0, got {self.limit}")

    def effort(self, t, q, qdot):
        """The law's effort at time ``t`` for coordinate value ``q`` and rate ``qdot``."""
        t = jnp.asarray(t, jnp.result_type(q))
        r, rdot = jax.jvp(self.target, (t,), (jnp.ones_like(t),))
        tau = self.kp * (r - q) + self.kd * (rdot - qdot) + self.feedforward
        return jnp.clip(tau, -self.limit, self.limit)


def _as_arrays(tree):
    """Numbers as float arrays (so ``eqx.filter_jit`` traces them instead of baking them in)."""
    return jax.tree.map(lambda x: np.asarray(x, float) if isinstance(x, (int, float)) else x, tree)


class Controller(eqx.Module):
    """Laws bound to a model: ``controller(t, state, args) -> Loads`` (joint efforts).

    Several laws on one coordinate add. ``args`` is not read (it is there for the
    ``controls`` signature); to change a gain without recompiling, build a new controller
    (its numbers are arrays) or :func:`equinox.tree_at` one.
    """

    laws: tuple[JointPD, ...]
    q_index: tuple[int, ...] = eqx.field(static=True)
    u_index: tuple[int, ...] = eqx.field(static=True)
    nv: int = eqx.field(static=True)

    def __init__(self, model: Model, laws: Sequence[JointPD]):
        laws = tuple(laws)
        qi, ui = [], []
        for k, law in enumerate(laws):
            if not isinstance(law, JointPD):
                raise SceneError(f"Controller: law {k} must be a flexmb.control.JointPD, got {type(law).__name__}")
            qi_k, ui_k = _coordinate_index(model, law, k)
            qi.append(qi_k)
            ui.append(ui_k)
        self.laws = _as_arrays(laws)
        self.q_index, self.u_index, self.nv = tuple(qi), tuple(ui), int(model.nv)

    def efforts(self, t, state):
        """The joint effort vector (``u``-shaped)."""
        e = jnp.zeros(state.u.shape[:-1] + (self.nv,), state.u.dtype)
        for law, i, j in zip(self.laws, self.q_index, self.u_index):
            e = e.at[..., j].add(law.effort(t, state.q[..., i], state.u[..., j]))
        return e

    def __call__(self, t, state, args=None):
        return Loads(effort=self.efforts(t, state))


def _coordinate_index(model, law, k):
    where = f"Controller: law {k} (JointPD on joint '{law.joint}')"
    if law.joint not in model.joint_names:
        raise SceneError(f"{where}: unknown joint (joints: {list(model.joint_names)})")
    coords = list(dict.fromkeys(c for (j, c) in model.coordinate_names() if j == law.joint))
    coord = law.coordinate
    if coord is None:
        if len(coords) != 1:
            raise SceneError(f"{where}: give field 'coordinate': the joint has coordinates {coords}")
        coord = coords[0]
    if coord not in coords:
        raise SceneError(f"{where}: coordinate '{coord}' is not a free coordinate of the joint "
                         f"(free: {coords}; locked and prescribed ones cannot be controlled)")
    qs, us = model.q_slice(law.joint, coord), model.u_slice(law.joint, coord)
    if qs.stop - qs.start != 1:
        raise SceneError(f"{where}: coordinate '{coord}' is a quaternion rotation; a PD law needs a scalar "
                         "coordinate (use Revolute/Universal joints or Euler angles)")
    return qs.start, us.start
