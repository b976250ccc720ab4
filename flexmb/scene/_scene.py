"""Scene description: bodies, joints, cuts and gravity, referred to by name, and their validation.

A scene is plain Python data. Nothing here is traced by JAX; :func:`flexmb.compile_scene`
turns a validated scene into the padded level-ordered :class:`flexmb.Model`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from ._errors import SceneError, body_where, finite_array, positive
from ._flexible import FLEXIBLE_TYPES
from ._joints import Cut, Joint

# --------------------------------------------------------------------------------------------
# Bodies
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Body:
    """A rigid body.

    Args:
        name: unique name.
        mass: mass ``m > 0``.
        com: centre of mass in the body frame (the body frame's origin is the joint).
        inertia: 3x3 inertia tensor about the centre of mass, in body-frame axes; symmetric,
            positive definite and satisfying the triangle inequality ``I_a + I_b >= I_c`` of its
            principal moments.
        points: named points (e.g. ``{"tip": [1, 0, 0]}``) in the body frame.
    """

    name: str
    mass: float
    com: Sequence[float] = (0.0, 0.0, 0.0)
    inertia: Sequence[Sequence[float]] | float = ((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0))
    points: Mapping[str, Sequence[float]] = dataclasses.field(default_factory=dict)

    def validated(self) -> "Body":
        where = body_where(self.name)
        m = positive(self.mass, f"{where}: field 'mass'")
        com = finite_array(self.com, (3,), f"{where}: field 'com'")
        inertia = self.inertia
        if np.ndim(inertia) == 0:
            inertia = float(finite_array(inertia, (), f"{where}: field 'inertia'")) * np.eye(3)
        J = finite_array(inertia, (3, 3), f"{where}: field 'inertia'")
        if not np.allclose(J, J.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(J).max())):
            raise SceneError(f"{where}: field 'inertia' is not symmetric: {J.tolist()}")
        ev = np.linalg.eigvalsh(0.5 * (J + J.T))
        if ev[0] <= 0:
            raise SceneError(
                f"{where}: field 'inertia' is not positive definite (principal moments {ev.tolist()})"
            )
        tol = 1e-9 * ev[-1]
        if ev[0] + ev[1] < ev[2] - tol:
            raise SceneError(
                f"{where}: field 'inertia' violates the triangle inequality: principal moments "
                f"{ev.tolist()} have I1 + I2 < I3, which no mass distribution gives"
            )
        pts = {}
        for pname, p in dict(self.points).items():
            if not isinstance(pname, str) or not pname:
                raise SceneError(f"{where}: point names must be non-empty strings, got {pname!r}")
            pts[pname] = finite_array(p, (3,), f"{where}: point '{pname}'")
        return dataclasses.replace(self, mass=m, com=com, inertia=0.5 * (J + J.T), points=pts)



# --------------------------------------------------------------------------------------------
# Gravity
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class NoGravity:
    """No gravity (free space)."""


@dataclasses.dataclass(frozen=True)
class UniformGravity:
    """Uniform field ``g`` (acceleration vector, inertial frame): ``P = -g . integral R dm``."""

    g: Sequence[float] = (0.0, 0.0, -9.81)


@dataclasses.dataclass(frozen=True)
class CentralGravity:
    """Central field (Eq. 17) of gravitational parameter ``mu`` about ``center``:
    ``P = -mu integral dm / |R_dm - center|``, evaluated for a rigid body by its exact
    second-order (MacCullagh) expansion, which includes the gravity-gradient torque."""

    mu: float = 3.986004418e14
    center: Sequence[float] = (0.0, 0.0, 0.0)


# --------------------------------------------------------------------------------------------
# Scene
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Scene:
    """Bodies, the joints that make them a tree (or forest), gravity, and the cut joints
    (:class:`Cut`) that close loops."""

    bodies: Sequence[Body]
    joints: Sequence[Joint]
    gravity: NoGravity | UniformGravity | CentralGravity = dataclasses.field(default_factory=NoGravity)
    cuts: Sequence[Cut] = ()

    def validated(self) -> "Scene":
        """Check everything and return a normalised copy; raise :class:`SceneError` otherwise."""
        for field, items, cls, what in (("joints", self.joints, Joint, "Joint"),
                                        ("bodies", self.bodies, (Body,) + FLEXIBLE_TYPES,
                                         "Body (or a flexible Beam, Tether or ModalBody)")):
            for i, x in enumerate(items):
                if not isinstance(x, cls):
                    raise SceneError(
                        f"scene: field '{field}' entry {i} ({getattr(x, 'name', x)!r}) is a "
                        f"{type(x).__name__}, not a {what}"
                    )
        if not self.bodies:
            raise SceneError("scene: field 'bodies' is empty; a scene needs at least one body")
        bodies = [b.validated() for b in self.bodies]
        joints = [j.validated() for j in self.joints]
        seen = {}
        for b in bodies:
            if b.name in seen:
                raise SceneError(f"duplicate body name '{b.name}'")
            seen[b.name] = b
        jseen = set()
        for j in joints:
            if j.name in jseen:
                raise SceneError(f"duplicate joint name '{j.name}'")
            jseen.add(j.name)
        cuts = []
        for i, c in enumerate(self.cuts):
            if not isinstance(c, Cut):
                raise SceneError(f"scene: field 'cuts' entry {i} ({getattr(c, 'name', c)!r}) is a "
                                 f"{type(c).__name__}, not a Cut (wrap the joint: Cut(Revolute(...)))")
            c = c.validated()
            if c.name in jseen:
                raise SceneError(f"duplicate joint name '{c.name}' (a cut joint and another joint)")
            jseen.add(c.name)
            for field in ("parent", "child"):
                b = getattr(c.joint, field)
                if b is not None and b not in seen:
                    raise SceneError(f"cut joint '{c.name}': unknown {field} body '{b}'")
            if c.joint.parent == c.joint.child:
                raise SceneError(f"cut joint '{c.name}': parent and child are the same body '{c.joint.child}'")
            cuts.append(c)
        parent_of = {}
        for j in joints:
            if j.child not in seen:
                raise SceneError(f"joint '{j.name}': unknown child body '{j.child}'")
            if j.parent is not None and j.parent not in seen:
                raise SceneError(f"joint '{j.name}': unknown parent body '{j.parent}'")
            if j.parent == j.child:
                raise SceneError(f"joint '{j.name}': body '{j.child}' cannot be its own parent")
            if j.child in parent_of:
                raise SceneError(
                    f"body '{j.child}' is the child of two joints ('{parent_of[j.child].name}' and "
                    f"'{j.name}'): a closed loop must be declared as a cut joint"
                )
            parent_of[j.child] = j
        for b in bodies:
            if b.name not in parent_of:
                raise SceneError(
                    f"body '{b.name}' has no joint: attach it to a parent or to the inertial frame "
                    "(parent=None), e.g. with a Free joint"
                )
        for b in bodies:  # cycle check: walk to the inertial frame
            path, cur = [b.name], b.name
            while parent_of[cur].parent is not None:
                cur = parent_of[cur].parent
                if cur in path:
                    cyc = path[path.index(cur):] + [cur]
                    raise SceneError(
                        "the joints form a cycle " + " -> ".join(cyc)
                        + "; cut one joint and declare it as a cut joint (closed loops)"
                    )
                path.append(cur)
        pnames = {}
        for b in bodies:
            for p in b.points:
                if p in pnames:
                    raise SceneError(
                        f"duplicate point name '{p}' (bodies '{pnames[p]}' and '{b.name}')"
                    )
                pnames[p] = b.name
        g = self.gravity
        if isinstance(g, UniformGravity):
            g = UniformGravity(finite_array(g.g, (3,), "gravity: field 'g'"))
        elif isinstance(g, CentralGravity):
            mu = float(finite_array(g.mu, (), "gravity: field 'mu'"))
            if mu <= 0:
                raise SceneError(f"gravity: field 'mu' must be positive, got {mu}")
            g = CentralGravity(mu, finite_array(g.center, (3,), "gravity: field 'center'"))
        elif not isinstance(g, NoGravity):
            raise SceneError(f"gravity: unknown model {g!r}")
        return Scene(bodies, joints, g, tuple(cuts))
