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

    def mass_properties(self):
        """Mass, centre of mass (body frame) and inertia about it (as for the flexible bodies)."""
        b = self.validated()
        return b.mass, b.com, b.inertia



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
        """Check everything and return a normalised copy; raise :class:`SceneError` otherwise.

        Besides the fields, names and tree structure this refuses a joint whose free (neither
        locked nor prescribed) coordinates can move the bodies it carries without moving any
        mass: at the rest configuration (all joint coordinates zero) the inertia of the body and
        everything below it (masses, inertias and parallel-axis terms about the joint point;
        flexible bodies with the mass and rigid inertia of their undeformed mass points) must be
        positive definite in the joint's free directions, or the mass matrix is singular and the
        accelerations NaN. "Zero" is relative: the smallest eigenvalue of that inertia, scaled by
        the subtree's own mass and largest moment of inertia about the joint, at most 1e-12.
        A light body is no error (a massless-looking cross between two revolutes is fine as long
        as the body it carries has inertia); a body that is a line or a point to twelve digits,
        free to turn about that line or point, is."""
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
        _check_free_inertia(bodies, parent_of)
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

    def attachment_points(self) -> dict[str, tuple[np.ndarray, ...]]:
        """Where joint frames sit on each body: ``{body: (point, ...)}``, body-frame points of the
        joints it carries (their ``position``) and of the cut-joint frames on it (a cut's
        ``joint.position`` on its parent, ``position`` on its child). Beams put their attachment
        shapes there (``Beam(attachment_shapes="auto")``, docs/formulation.md §7.5); the body's own
        joint and named points are not included."""
        out = {}
        for j in self.joints:
            if j.parent is not None:
                out.setdefault(j.parent, []).append(np.asarray(j.position, float))
        for c in self.cuts:
            for body, r in ((c.joint.parent, c.joint.position), (c.joint.child, c.position)):
                if body is not None:
                    out.setdefault(body, []).append(np.asarray(r, float))
        return {b: tuple(v) for b, v in out.items()}


#: A joint's free directions need the subtree's inertia there above this fraction of its scale.
FREE_INERTIA_RTOL = 1e-12


def _check_free_inertia(bodies, parent_of):
    """Refuse a joint whose free coordinates meet no inertia (see :meth:`Scene.validated`)."""
    children = {b.name: [] for b in bodies}
    for b in bodies:
        if parent_of[b.name].parent is not None:
            children[parent_of[b.name].parent].append(b.name)
    order = [b.name for b in bodies if parent_of[b.name].parent is None]
    for name in order:  # breadth first: parents before children
        order.extend(children[name])
    by_name = {b.name: b for b in bodies}
    R, p, mass, first, second = {}, {}, {}, {}, {}
    for name in order:  # rest pose (inertial frame) and the body's own mass moments there
        j = parent_of[name]
        Rp, pp = (np.eye(3), np.zeros(3)) if j.parent is None else (R[j.parent], p[j.parent])
        R[name], p[name] = Rp @ j.orientation, pp + Rp @ j.position
        b = by_name[name]  # validated: a rigid body's fields are its mass properties
        m, c, Ic = (b.mass, b.com, b.inertia) if isinstance(b, Body) else b.mass_properties()
        c = p[name] + R[name] @ c
        Ec = 0.5 * np.trace(Ic) * np.eye(3) - Ic  # sum m d d^T about the centre of mass
        mass[name], first[name], second[name] = m, m * c, R[name] @ Ec @ R[name].T + m * np.outer(c, c)
    for name in reversed(order):  # subtree sums, children into parents
        par = parent_of[name].parent
        if par is not None:
            mass[par] += mass[name]
            first[par] = first[par] + first[name]
            second[par] = second[par] + second[name]
    for name in order:
        j = parent_of[name]
        presc = set(j.prescribed)
        axes = [np.asarray(j.trans_axes, float), np.asarray(j.rot_axes, float)]
        cols, labels, rot = [], [], []
        for k in range(6):
            if j.free[k] and j.names[k] not in presc:
                v = np.zeros(6)
                v[3 * (k // 3):3 * (k // 3) + 3] = R[name] @ axes[k // 3][:, k % 3]
                cols.append(v)
                labels.append(j.names[k])
                rot.append(k >= 3)
        if not cols:
            continue
        # spatial inertia of the subtree about the joint point: kinetic energy 1/2 V^T M6 V of
        # V = (velocity of the joint point, angular velocity), inertial-frame axes
        m, x0 = mass[name], p[name]
        h = first[name] - m * x0
        E = second[name] - np.outer(first[name], x0) - np.outer(x0, first[name]) + m * np.outer(x0, x0)
        Ip = np.trace(E) * np.eye(3) - E
        M6 = np.zeros((6, 6))
        M6[:3, :3], M6[3:, 3:] = m * np.eye(3), Ip
        M6[3:, :3] = [[0.0, -h[2], h[1]], [h[2], 0.0, -h[0]], [-h[1], h[0], 0.0]]  # [h]x
        M6[:3, 3:] = -M6[3:, :3]
        S = np.stack(cols, 1)
        i_max = np.linalg.eigvalsh(0.5 * (Ip + Ip.T))[-1]
        scale = np.sqrt(np.where(rot, i_max if i_max > 0 else 1.0, m))
        lam, vec = np.linalg.eigh((S.T @ M6 @ S) / np.outer(scale, scale))
        if lam[0] > FREE_INERTIA_RTOL:
            continue
        rate = vec[:, 0] / scale
        rate = rate / np.abs(rate).max()
        omega, vel = R[name].T @ (S[3:] @ rate), R[name].T @ (S[:3] @ rate)  # joint frame
        share = np.sum(vec[np.array(rot), 0] ** 2)
        fmt = lambda a: "[" + ", ".join(f"{v:.3g}" for v in a / np.linalg.norm(a)) + "]"  # noqa: E731
        if share > 1 - 1e-9:
            motion = f"rotation about the axis {fmt(omega)}"
        elif share < 1e-9:
            motion = f"translation along {fmt(vel)}"
        else:
            motion = f"translation along {fmt(vel)} combined with rotation about {fmt(omega)}"
        moving = [(c, r) for c, r in zip(labels, rate) if abs(r) > 1e-9]
        coords = ", ".join([f"{c}: {r:.3g}" for c, r in moving if c != "rotation"]
                           + (["rotation"] if any(c == "rotation" for c, _ in moving) else []))
        below = [name]
        for c in below:
            below.extend(children[c])
        below = below[1:]
        bodies_txt = (f"body '{name}' (which carries no other body)" if not below else
                      f"body '{name}' and the {'body' if len(below) == 1 else f'{len(below)} bodies'} it "
                      "carries (" + ", ".join(f"'{c}'" for c in below[:5]) + (", ..." if len(below) > 5 else "") + ")")
        raise SceneError(
            f"joint '{j.name}': {bodies_txt} {'have' if below else 'has'} no inertia "
            f"resisting {motion} (joint frame), a motion the joint leaves free (rates of its coordinates "
            f"{{{coords}}}): at the rest configuration the smallest eigenvalue of the inertia in the "
            f"joint's free directions is {max(lam[0], 0.0):.2g} relative to its scale, so the mass matrix is "
            "singular and the accelerations would be NaN. Give the bodies inertia in that direction (a "
            "beam's Iy and Iz, a ModalBody's mass points off the axis), or lock or prescribe the coordinate")
