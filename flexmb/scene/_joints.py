"""Joints and cut joints: six rigid coordinates per joint (docs/formulation.md §2, §5, §6).

Every joint connects a *child* body to a *parent* (another body, or ``None`` for the inertial
frame) at a joint frame given on the parent (``position`` and ``orientation`` in the parent's
body frame). The child's body frame coincides with the joint frame when all joint coordinates
are zero. Each joint exposes the six rigid coordinates of docs/formulation.md §2: three
translations of the child frame along ``trans_axes`` (columns, in the joint frame) and three
rotations about ``rot_axes``; the joint type says which are free (integrated), locked (held at
zero; their Lagrange multipliers are the reactions) or prescribed (given as a function of
time, and of the joint's ``prescribed_args`` if it has them; the multiplier is the actuator
effort). A :class:`Cut` closes a loop.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import numpy as np

from ._errors import SceneError, finite_array
from ._frames import complete_triad, is_rotation


# --------------------------------------------------------------------------------------------
# Joints
# --------------------------------------------------------------------------------------------

FREE, LOCKED, PRESCRIBED = "free", "locked", "prescribed"


@dataclasses.dataclass(frozen=True)
class Joint:
    """A joint in its general form (docs/formulation.md §2, §5): six rigid coordinates, each free or locked.

    Use the constructors (:func:`Revolute`, :func:`Prismatic`, ...) rather than this class.

    Args:
        name: unique joint name.
        parent: parent body name, or ``None`` for the inertial frame.
        child: child body name.
        position, orientation: the joint frame on the parent (parent body frame; orientation a
            3x3 rotation matrix taking joint-frame vectors to parent-frame vectors).
        trans_axes, rot_axes: 3x3 orthonormal matrices whose columns are the translation and
            rotation axes of coordinate slots 0-2 and 3-5, in the joint frame.
        free: six booleans, which rigid coordinates move.
        names: six coordinate names (``None`` for locked slots).
        quaternion: the three rotations are free and stored as a unit quaternion (the default
            for 3-DOF rotations: no singular attitude). If False with three free rotations they
            are Euler angles about ``rot_axes`` in sequence, singular where the middle angle is
            +-90 degrees (detected and reported).
        stiffness, damping, rest: joint springs ``P = k (q - q_rest)^2 / 2`` and dampers
            ``Q = -c qdot`` per coordinate name. For a quaternion rotation one isotropic
            ``k``: ``P = 2 k |vec(q_rest^* q)|^2`` (``= k theta^2 / 2`` for small angles).
        prescribed: coordinate name -> function of time giving its value; the coordinate is
            then not integrated and its multiplier is the actuator effort.
        prescribed_args: parameters of the prescribed motions, a pytree of real finite numbers
            or arrays (e.g. ``{"rate": 2.0}``). When given, every prescribed function of the
            joint is called as ``fn(t, args)``, else as ``fn(t)``. The compiled model holds them
            as traced arrays (``model.prescribed_args[joint]``): change them with
            :func:`flexmb.replace_prescribed_args` without recompiling, and differentiate with
            respect to them. A Python number a ``fn(t)`` closes over is instead baked into the
            compiled program (a new value is a new model and a recompile).
    """

    name: str
    parent: str | None
    child: str
    position: Sequence[float] = (0.0, 0.0, 0.0)
    orientation: Sequence[Sequence[float]] = ((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0))
    trans_axes: Sequence[Sequence[float]] = ((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0))
    rot_axes: Sequence[Sequence[float]] = ((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0))
    free: tuple[bool, ...] = (False,) * 6
    names: tuple[str | None, ...] = (None,) * 6
    quaternion: bool = True
    stiffness: Mapping[str, float] = dataclasses.field(default_factory=dict)
    damping: Mapping[str, float] = dataclasses.field(default_factory=dict)
    rest: Mapping[str, float] = dataclasses.field(default_factory=dict)
    prescribed: Mapping[str, Callable] = dataclasses.field(default_factory=dict)
    kind: str = "general"
    prescribed_args: Any = None

    @property
    def n_free_rot(self) -> int:
        return sum(self.free[3:])

    @property
    def uses_quaternion(self) -> bool:
        return self.quaternion and self.n_free_rot == 3

    def coordinates(self) -> list[str]:
        """Names of the joint's free or prescribed coordinates, in slot order."""
        out = [n for n, f in zip(self.names[:3], self.free[:3]) if f]
        if self.uses_quaternion:
            out.append("rotation")
        else:
            out += [n for n, f in zip(self.names[3:], self.free[3:]) if f]
        return out

    def validated(self) -> "Joint":
        if not isinstance(self.name, str) or not self.name:
            raise SceneError(f"joint name must be a non-empty string, got {self.name!r}")
        where = f"joint '{self.name}'"
        for field in ("parent", "child"):
            v = getattr(self, field)
            if not (isinstance(v, str) and v) and not (field == "parent" and v is None):
                raise SceneError(
                    f"{where}: field '{field}' must be a body name (string)"
                    + (" or None (inertial frame)" if field == "parent" else "") + f", got {v!r}"
                )
        if len(tuple(self.free)) != 6 or len(tuple(self.names)) != 6:
            raise SceneError(f"{where}: field 'free' and field 'names' need six entries each (3 translations, 3 rotations)")
        named = [n for n, f in zip(self.names, self.free) if f]
        if any(not isinstance(n, str) or not n for n in named):
            raise SceneError(f"{where}: field 'names': every free coordinate needs a name, got {self.names}")
        scalar_names = [n for n in named if n != "rotation"]
        if len(set(scalar_names)) != len(scalar_names):
            raise SceneError(f"{where}: field 'names' has duplicate coordinate names {self.names}")
        pos = finite_array(self.position, (3,), f"{where}: field 'position'")
        R = finite_array(self.orientation, (3, 3), f"{where}: field 'orientation'")
        if not is_rotation(R):
            raise SceneError(f"{where}: field 'orientation' is not a rotation matrix")
        for field in ("trans_axes", "rot_axes"):
            A = finite_array(getattr(self, field), (3, 3), f"{where}: field '{field}'")
            if not np.allclose(A.T @ A, np.eye(3), atol=1e-9):
                raise SceneError(f"{where}: field '{field}' is not orthonormal")
        coords = set(self.coordinates())
        for field in ("stiffness", "damping", "rest", "prescribed"):
            for key, val in dict(getattr(self, field)).items():
                if key not in coords:
                    raise SceneError(
                        f"{where}: field '{field}' names coordinate '{key}', but the joint's "
                        f"coordinates are {sorted(coords)}"
                    )
                if field == "prescribed":
                    if not callable(val):
                        raise SceneError(f"{where}: prescribed '{key}' must be a function of time")
                    if key == "rotation":
                        raise SceneError(
                            f"{where}: a quaternion rotation cannot be prescribed; use a General "
                            "joint with Euler angles or one- and two-axis joints"
                        )
                elif field == "rest" and key == "rotation":
                    r = finite_array(val, None, f"{where}: field 'rest' ['rotation']")
                    if r.shape == (4,):
                        if np.linalg.norm(r) < 1e-12:
                            raise SceneError(f"{where}: field 'rest' ['rotation'] is a zero quaternion")
                    elif r.shape == (3, 3):
                        if not is_rotation(r):
                            raise SceneError(f"{where}: field 'rest' ['rotation'] is not a rotation matrix")
                    else:
                        raise SceneError(
                            f"{where}: field 'rest' ['rotation'] must be a quaternion (4,) or a 3x3 rotation, got shape {r.shape}"
                        )
                else:
                    v = float(finite_array(val, (), f"{where}: field '{field}' ['{key}']"))
                    if field in ("stiffness", "damping") and v < 0:
                        raise SceneError(f"{where}: field '{field}' ['{key}'] is negative ({v})")
                    if field in ("stiffness", "damping") and v > 0 and key in self.prescribed:
                        raise SceneError(
                            f"{where}: field '{field}' ['{key}']: a prescribed coordinate cannot carry a "
                            "spring or damper (its motion is given)"
                        )
        args = self._validated_prescribed_args(where)
        return dataclasses.replace(self, position=pos, orientation=R, prescribed_args=args)

    def _validated_prescribed_args(self, where):
        """``prescribed_args`` with its leaves as float arrays (None if not given), after
        checking that the joint has prescribed coordinates, that every leaf is a real finite
        number or array and that each prescribed function takes ``(t, args)``."""
        args = self.prescribed_args
        if args is None:
            for key, fn in dict(self.prescribed).items():
                if _takes(fn, 1) is False and _takes(fn, 2):
                    raise SceneError(
                        f"{where}: prescribed '{key}' takes (t, args) but field 'prescribed_args' is not "
                        "given; give the joint prescribed_args=... or a function of t alone")
            return None
        if not self.prescribed:
            raise SceneError(f"{where}: field 'prescribed_args' is given, but the joint has no prescribed "
                             "coordinate (give 'prescribed' too, or drop 'prescribed_args')")
        leaves, treedef = jax.tree_util.tree_flatten_with_path(args, is_leaf=lambda x: x is None)
        out = []
        for path, leaf in leaves:
            what = f"{where}: field 'prescribed_args'{jax.tree_util.keystr(path)}"
            if isinstance(leaf, jax.core.Tracer):
                raise SceneError(f"{what} is a traced value: build the scene with numbers, then set "
                                 "traced values with flexmb.replace_prescribed_args(model, joint, args)")
            if leaf is None or isinstance(leaf, (str, bytes)):
                raise SceneError(f"{what} must be a real number or array, got {leaf!r}")
            try:
                a = np.asarray(leaf)
            except (TypeError, ValueError):
                raise SceneError(f"{what} must be a real number or array, got {leaf!r}") from None
            if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
                raise SceneError(f"{what} must be a real number or array, got {leaf!r} (dtype {a.dtype})")
            a = a.astype(float)
            if not np.all(np.isfinite(a)):
                raise SceneError(f"{what} contains NaN or inf ({a.tolist()})")
            out.append(a)
        for key, fn in dict(self.prescribed).items():
            if _takes(fn, 2) is False:
                raise SceneError(f"{where}: prescribed '{key}' must take (t, args) when field "
                                 "'prescribed_args' is given")
        return jax.tree_util.tree_unflatten(treedef, out)


def _takes(fn, n):
    """Whether ``fn`` accepts ``n`` positional arguments (None: its signature is unknown)."""
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return None
    try:
        sig.bind(*([None] * n))
    except TypeError:
        return False
    return True


def _axis(a, what):
    a = finite_array(a, (3,), what)
    n = np.linalg.norm(a)
    if n < 1e-12:
        raise SceneError(f"{what} has zero length")
    return a / n


def _frame_kw(position, orientation):
    return dict(
        position=position if position is not None else (0.0, 0.0, 0.0),
        orientation=orientation if orientation is not None else np.eye(3),
    )


def Fixed(name, parent, child, *, position=None, orientation=None) -> Joint:
    """Weld: all six coordinates locked; the reaction is the full wrench."""
    return Joint(name, parent, child, kind="fixed", **_frame_kw(position, orientation))


def Revolute(name, parent, child, axis=(0.0, 0.0, 1.0), *, position=None, orientation=None,
             stiffness=None, damping=None, rest=None, prescribed=None, prescribed_args=None) -> Joint:
    """Hinge about ``axis`` (joint frame); coordinate ``"angle"``. ``prescribed``: the angle
    as ``fn(t)``, or ``fn(t, args)`` with ``prescribed_args=args`` (:class:`Joint`)."""
    A = complete_triad(_axis(axis, f"joint '{name}': field 'axis'"))
    return Joint(
        name, parent, child, rot_axes=A, free=(False,) * 3 + (True, False, False),
        names=(None,) * 3 + ("angle", None, None), kind="revolute", prescribed_args=prescribed_args,
        **_frame_kw(position, orientation), **_effects("angle", stiffness, damping, rest, prescribed, name),
    )


def Prismatic(name, parent, child, axis=(1.0, 0.0, 0.0), *, position=None, orientation=None,
              stiffness=None, damping=None, rest=None, prescribed=None, prescribed_args=None) -> Joint:
    """Slider along ``axis`` (joint frame); coordinate ``"disp"``. ``prescribed``: the
    displacement as ``fn(t)``, or ``fn(t, args)`` with ``prescribed_args=args`` (:class:`Joint`)."""
    A = complete_triad(_axis(axis, f"joint '{name}': field 'axis'"))
    return Joint(
        name, parent, child, trans_axes=A, free=(True, False, False) + (False,) * 3,
        names=("disp", None, None) + (None,) * 3, kind="prismatic", prescribed_args=prescribed_args,
        **_frame_kw(position, orientation), **_effects("disp", stiffness, damping, rest, prescribed, name),
    )


def Universal(name, parent, child, axis1=(1.0, 0.0, 0.0), axis2=(0.0, 1.0, 0.0), *,
              position=None, orientation=None, stiffness=None, damping=None, rest=None) -> Joint:
    """Hooke joint: ``"angle1"`` about ``axis1`` (on the parent), then ``"angle2"`` about
    ``axis2`` (carried by the first rotation). The locked cross axis sits in the middle of the
    rotation sequence, so the chart is never singular."""
    a1 = _axis(axis1, f"joint '{name}': field 'axis1'")
    a2 = _axis(axis2, f"joint '{name}': field 'axis2'")
    if abs(a1 @ a2) > 1e-9:
        raise SceneError(f"joint '{name}': fields 'axis1' and 'axis2' must be perpendicular")
    A = np.stack([a1, np.cross(a2, a1), a2], axis=1)  # right-handed: a1, a2 x a1... (det +1)
    if np.linalg.det(A) < 0:
        A[:, 1] *= -1
    return Joint(
        name, parent, child, rot_axes=A, free=(False,) * 3 + (True, False, True),
        names=(None,) * 3 + ("angle1", None, "angle2"), kind="universal",
        **_frame_kw(position, orientation),
        **_effects(("angle1", "angle2"), stiffness, damping, rest, None, name),
    )


def Spherical(name, parent, child, *, position=None, orientation=None, euler=False,
              stiffness=None, damping=None, rest=None) -> Joint:
    """Ball joint. Default: unit quaternion (coordinate ``"rotation"``, rates = body-frame
    angular velocity). ``euler=True``: x-y-z Euler angles ``"rx", "ry", "rz"`` (the paper's
    choice; singular at ry = +-90 degrees, detected and reported)."""
    names = ("rx", "ry", "rz") if euler else ("rotation",) * 3
    coords = ("rx", "ry", "rz") if euler else "rotation"
    return Joint(
        name, parent, child, free=(False,) * 3 + (True,) * 3, names=(None,) * 3 + names,
        quaternion=not euler, kind="spherical", **_frame_kw(position, orientation),
        **_effects(coords, stiffness, damping, rest, None, name),
    )


def Free(name, child, parent=None, *, position=None, orientation=None, euler=False,
         stiffness=None, damping=None, rest=None) -> Joint:
    """Six-DOF joint (floating base): translations ``"x", "y", "z"`` in the joint frame and a
    rotation as in :func:`Spherical`."""
    names = ("rx", "ry", "rz") if euler else ("rotation",) * 3
    return Joint(
        name, parent, child, free=(True,) * 6, names=("x", "y", "z") + names,
        quaternion=not euler, kind="free", **_frame_kw(position, orientation),
        **_effects(("x", "y", "z") + (("rx", "ry", "rz") if euler else ("rotation",)),
                   stiffness, damping, rest, None, name),
    )


def General(name, parent, child, *, translations: str = "", rotations: str = "",
            position=None, orientation=None, euler=False, stiffness=None, damping=None,
            rest=None, prescribed=None, prescribed_args=None) -> Joint:
    """The seed paper's general joint: any subset of translations along and rotations about the
    joint-frame axes, e.g. ``translations="xy", rotations="z"`` (planar joint). Coordinates are
    named ``"x", "y", "z"`` and ``"rx", "ry", "rz"``. With all three rotations free the default is
    a quaternion (``"rotation"``); ``euler=True`` gives x-y-z Euler angles. With two free
    rotations the locked axis is placed in the middle of the sequence, so the chart is regular.
    ``prescribed``: coordinate name -> ``fn(t)``, or ``fn(t, args)`` with
    ``prescribed_args=args`` (:class:`Joint`)."""
    for s, what in ((translations, "translations"), (rotations, "rotations")):
        if set(s) - set("xyz") or len(set(s)) != len(s):
            raise SceneError(f"joint '{name}': field '{what}' must be a subset of 'xyz', got {s!r}")
    ft = tuple(c in translations for c in "xyz")
    fr = [c in rotations for c in "xyz"]
    order = [i for i in range(3) if fr[i]]
    locked = [i for i in range(3) if not fr[i]]
    if len(order) == 2:
        seq = [order[0], locked[0], order[1]]
    else:
        seq = order + locked
    rot_axes = np.eye(3)[:, seq]
    if np.linalg.det(rot_axes) < 0:
        # keep the triad right-handed by flipping a locked axis (locked axes have no meaning)
        lock_pos = [k for k, i in enumerate(seq) if not fr[i]]
        rot_axes[:, lock_pos[0] if lock_pos else 2] *= -1
    three = len(order) == 3
    quat = three and not euler
    rnames = tuple(("rotation" if quat else "r" + "xyz"[i]) if fr[i] else None for i in seq)
    tnames = tuple(c if f else None for c, f in zip("xyz", ft))
    return Joint(
        name, parent, child, rot_axes=rot_axes, free=ft + tuple(fr[i] for i in seq),
        names=tnames + rnames, quaternion=quat, kind="general", prescribed_args=prescribed_args,
        **_frame_kw(position, orientation),
        **_effects(tuple(n for n in tnames + rnames if n is not None and n != "rotation")
                   + (("rotation",) if quat else ()), stiffness, damping, rest, prescribed, name),
    )


def _effects(coords, stiffness, damping, rest, prescribed, joint="?"):
    """Normalise scalar-or-mapping spring/damper/rest/prescribed arguments to mappings."""
    coords = (coords,) if isinstance(coords, str) else tuple(coords)

    def norm(v, field):
        if v is None:
            return {}
        if isinstance(v, Mapping):
            return dict(v)
        if coords == ("rotation",) and field == "rest":
            return {"rotation": v}
        if callable(v) or np.ndim(v) == 0:
            return {c: v for c in coords}
        v = list(v)
        if len(v) != len(coords):
            raise SceneError(
                f"joint '{joint}': field '{field}' needs {len(coords)} values for coordinates "
                f"{coords}, got {len(v)}"
            )
        return dict(zip(coords, v))

    return dict(stiffness=norm(stiffness, "stiffness"), damping=norm(damping, "damping"),
                rest=norm(rest, "rest"), prescribed=norm(prescribed, "prescribed"))


# --------------------------------------------------------------------------------------------
# Cut joints (closed loops)
# --------------------------------------------------------------------------------------------

# rotation patterns a cut joint can lock, by the free rotation slots of its Joint
_CUT_ROTATIONS = {(False, False, False): "all", (True, False, False): "axis",
                  (True, False, True): "cross", (True, True, True): "none"}


@dataclasses.dataclass(frozen=True)
class Cut:
    """A loop-closing (cut) joint (docs/formulation.md §6; Eqs. 23, 29).

    ``joint`` is any joint of this module (:func:`Revolute`, :func:`Spherical`, :func:`General`,
    ...): its ``parent`` (a body, or ``None`` for the inertial frame) carries the joint frame A
    at ``joint.position`` / ``joint.orientation``; its ``child`` carries frame B at
    ``position`` / ``orientation`` (child body frame). Instead of adding coordinates, the cut
    joint constrains the pose of B relative to A: the coordinates the joint type locks must be
    zero, i.e. with ``p = R_A^T (x_B - x_A)`` and ``R = R_A^T R_B`` (A's axes ``a_k``, the
    columns of ``rot_axes``; ``t_k`` those of ``trans_axes``)

        translations:  t_k . p = 0 for each locked translation k;
        rotations:     all locked: vee(R - R^T)/2 = 0 (3 rows); one free axis a_1 (revolute):
                       a_2 . R a_1 = a_3 . R a_1 = 0; two free a_1, a_3 (universal):
                       a_1 . R a_3 = 0; three free: none.

    ``baumgarte = (alpha, beta)``: the acceleration constraint is enforced as
    ``gddot + 2 alpha gdot + beta^2 g = 0`` (Baumgarte stabilisation of position drift). The
    default ``(10, 10)`` is critically damped with a 0.1 s time constant; ``(0, 0)`` switches it
    off (drift then grows). Springs, dampers and prescribed motion are not allowed on a cut joint.
    """

    joint: Joint
    position: Sequence[float] = (0.0, 0.0, 0.0)
    orientation: Sequence[Sequence[float]] = ((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0))
    baumgarte: tuple[float, float] = (10.0, 10.0)

    @property
    def name(self) -> str:
        return self.joint.name

    @property
    def rotation_lock(self) -> str:
        return _CUT_ROTATIONS[tuple(bool(f) for f in self.joint.free[3:])]

    def validated(self) -> "Cut":
        if not isinstance(self.joint, Joint):
            raise SceneError(f"cut joint: field 'joint' must be a Joint, got {type(self.joint).__name__}")
        j = self.joint.validated()
        where = f"cut joint '{j.name}'"
        if j.stiffness or j.damping or j.prescribed or j.rest:
            raise SceneError(f"{where}: springs, dampers, rest values and prescribed motion are not "
                             "supported on a cut joint; put them on a tree joint of the loop")
        if tuple(bool(f) for f in j.free[3:]) not in _CUT_ROTATIONS:
            raise SceneError(f"{where}: field 'free': rotation pattern {j.free[3:]} is not one a cut "
                             "joint can lock (use Revolute, Universal, Spherical, Fixed or General)")
        pos = finite_array(self.position, (3,), f"{where}: field 'position'")
        R = finite_array(self.orientation, (3, 3), f"{where}: field 'orientation'")
        if not is_rotation(R):
            raise SceneError(f"{where}: field 'orientation' is not a rotation matrix")
        gains = finite_array(self.baumgarte, (2,), f"{where}: field 'baumgarte'")
        if np.any(gains < 0):
            raise SceneError(f"{where}: field 'baumgarte' must be non-negative, got {gains.tolist()}")
        c = dataclasses.replace(self, joint=j, position=pos, orientation=R, baumgarte=tuple(gains))
        if c.n_constraints == 0:
            raise SceneError(f"{where}: the joint locks nothing (a free joint cannot close a loop)")
        return c

    @property
    def n_constraints(self) -> int:
        rot = {"all": 3, "axis": 2, "cross": 1, "none": 0}[self.rotation_lock]
        return 3 - sum(bool(f) for f in self.joint.free[:3]) + rot
