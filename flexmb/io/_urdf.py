"""Robot descriptions in URDF as a flexmb :class:`~flexmb.Scene` (docs/robots.md).

Mapping (URDF -> flexmb):

* ``<link>`` -> :class:`~flexmb.Body` named as the link: ``mass``, ``com`` = the
  ``<inertial><origin xyz>``, inertia ``R I R^T`` about the centre of mass in the link frame,
  where ``I`` is the ``<inertia>`` tensor given in the inertial frame and ``R = Rz(yaw)
  Ry(pitch) Rx(roll)`` its ``<origin rpy>``.
* ``<joint>`` -> a flexmb joint named as the URDF joint, between the bodies of its parent and
  child links. Its joint frame is the URDF ``<origin xyz rpy>`` in the parent link's frame
  (``position`` and ``orientation``, the rotation taking joint-frame vectors to parent-frame
  vectors); the child link's frame is that frame moved by the joint, as in flexmb.
  ``revolute`` and ``continuous`` -> :func:`~flexmb.Revolute` (coordinate ``"angle"``) about
  ``<axis xyz>`` (default ``(1, 0, 0)``), ``prismatic`` -> :func:`~flexmb.Prismatic`
  (``"disp"``), ``floating`` -> :func:`~flexmb.Free` (``"x", "y", "z"``, ``"rotation"``),
  ``fixed`` -> merged (below). ``<dynamics damping>`` becomes the joint's viscous damper
  ``Q = -c qdot``; Coulomb ``friction``, ``<limit>`` and ``<safety_controller>`` are not
  modelled (ignored); ``planar`` joints and ``<mimic>`` couplings are refused.
* **Fixed joints are merged** into the parent body, as Pinocchio does: masses add, the centre
  of mass is the mass-weighted mean and the inertias are summed about it by the parallel-axis
  theorem, ``I = sum_k R_k I_k R_k^T + m_k (|d_k|^2 1 - d_k d_k^T)`` with ``d_k`` the offset of
  part ``k``'s centre of mass from the combined one. The merged link's frame origin is kept as a
  named point of the body (named as the link), and the joints below it are re-expressed in the
  body's frame. Links merged into a fixed base (the inertial frame) leave no point.
* **The root link** is the inertial frame (a fixed-base robot, ``floating=None``), or with
  ``floating="free"`` a body on a :func:`~flexmb.Free` joint named ``"root_joint"`` (the name
  Pinocchio gives its free-flyer root joint), parent the inertial frame, identity joint frame.
* **Massless links** (no ``<inertial>``, or zero mass; a zero mass with a nonzero inertia is
  read as massless, its inertia dropped, with a :class:`~flexmb.PhysicsWarning` naming the
  link; a negative mass is refused): merged like any link when fixed. A
  massless link on a moving joint whose subtree has mass (a dummy link between two hinges) is a
  stand-in body, since a flexmb body needs a positive mass: ``massless`` times the mass of the
  links it carries, and ``massless`` times their largest principal moment as an isotropic
  inertia, so the accelerations change by about ``massless`` relative (default ``1e-9``).
  ``massless=None`` refuses such links; a moving joint whose whole subtree is massless is
  refused (its mass matrix is singular).
* Inertias are checked per link for numbers, symmetry of the given entries and positive
  semi-definiteness; the triangle inequality of the principal moments is checked on the merged
  body (:class:`~flexmb.Body`), since published files have dummy links that break it alone.

Errors are :class:`~flexmb.SceneError` naming the link or joint and the field.
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
import xml.etree.ElementTree as ET

import numpy as np

from ..scene import Body, Free, NoGravity, PhysicsWarning, Prismatic, Revolute, Scene, SceneError, UniformGravity
from ._mass import combine_mass_properties, stand_in, subtree_scales

#: Name of the free joint ``floating="free"`` puts on the root link (Pinocchio's name).
ROOT_JOINT = "root_joint"

_MOVING = ("revolute", "continuous", "prismatic", "floating")
_TYPES = _MOVING + ("fixed", "planar")


def rpy_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw to a rotation matrix: ``Rz(yaw) Ry(pitch) Rx(roll)`` (fixed axes x,
    y, z in that order)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


@dataclasses.dataclass
class _Link:
    name: str
    mass: float
    com: np.ndarray       # link frame
    inertia: np.ndarray   # about the centre of mass, link-frame axes


@dataclasses.dataclass
class _Joint:
    name: str
    type: str
    parent: str
    child: str
    position: np.ndarray
    orientation: np.ndarray
    axis: np.ndarray
    damping: float


def _numbers(elem, attr, n, default, where):
    """``n`` floats from the space-separated attribute ``attr`` of ``elem`` (``default`` if absent)."""
    text = elem.get(attr) if elem is not None else None
    if text is None:
        if default is None:
            raise SceneError(f"{where}: attribute '{attr}' is missing")
        return np.array(default, float)
    try:
        vals = np.array([float(v) for v in text.split()], float)
    except ValueError:
        raise SceneError(f"{where}: attribute '{attr}' must be {n} numbers, got {text!r}") from None
    if vals.shape != (n,):
        raise SceneError(f"{where}: attribute '{attr}' must be {n} numbers, got {text!r}")
    if not np.all(np.isfinite(vals)):
        raise SceneError(f"{where}: attribute '{attr}' contains NaN or inf ({text!r})")
    return vals


def _origin(elem, where, field="origin"):
    """``(xyz, R)`` of an ``<origin>`` child of ``elem`` (identity if absent)."""
    o = elem.find("origin")
    xyz = _numbers(o, "xyz", 3, (0.0, 0.0, 0.0), f"{where}: field '{field}'")
    rpy = _numbers(o, "rpy", 3, (0.0, 0.0, 0.0), f"{where}: field '{field}'")
    return xyz, rpy_matrix(rpy)


def _parse_link(elem) -> _Link:
    name = elem.get("name")
    if not name:
        raise SceneError("URDF: a <link> has no attribute 'name'")
    where = f"link '{name}'"
    inertial = elem.find("inertial")
    if inertial is None:
        return _Link(name, 0.0, np.zeros(3), np.zeros((3, 3)))
    xyz, R = _origin(inertial, where, "inertial/origin")
    m_el = inertial.find("mass")
    if m_el is None:
        raise SceneError(f"{where}: field 'inertial' has no <mass>")
    mass = float(_numbers(m_el, "value", 1, None, f"{where}: field 'inertial/mass'")[0])
    if mass < 0:
        raise SceneError(f"{where}: field 'inertial/mass' is negative ({mass})")
    i_el = inertial.find("inertia")
    if i_el is None:
        raise SceneError(f"{where}: field 'inertial' has no <inertia>")
    c = {k: float(_numbers(i_el, k, 1, None, f"{where}: field 'inertial/inertia'")[0])
         for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    J = np.array([[c["ixx"], c["ixy"], c["ixz"]], [c["ixy"], c["iyy"], c["iyz"]], [c["ixz"], c["iyz"], c["izz"]]])
    ev = np.linalg.eigvalsh(J)
    tol = 1e-9 * max(abs(ev[-1]), 1e-300)
    if ev[0] < -tol:
        raise SceneError(f"{where}: field 'inertial/inertia' is not positive semi-definite "
                         f"(principal moments {ev.tolist()})")
    if mass == 0:
        if ev[-1] > 0:  # a dummy link of exported files; Pinocchio accepts it
            warnings.warn(f"{where}: field 'inertial': zero mass with a nonzero inertia (principal moments "
                          f"{ev.tolist()}); read as massless, the inertia dropped", PhysicsWarning, stacklevel=3)
        return _Link(name, 0.0, np.zeros(3), np.zeros((3, 3)))
    return _Link(name, mass, xyz, R @ J @ R.T)


def _parse_joint(elem, mimic) -> _Joint:
    name = elem.get("name")
    if not name:
        raise SceneError("URDF: a <joint> has no attribute 'name'")
    where = f"joint '{name}'"
    jtype = elem.get("type")
    if jtype not in _TYPES:
        raise SceneError(f"{where}: field 'type' is {jtype!r}; URDF joint types are {list(_TYPES)}")
    if jtype == "planar":
        raise SceneError(f"{where}: field 'type': planar joints are not supported (build the joint by hand "
                         "with flexmb.General(translations='xy', rotations='z') in its frame)")
    if elem.find("mimic") is not None and mimic == "error":
        raise SceneError(f"{where}: field 'mimic': mimic joints (coupled coordinates) are not supported; "
                         "pass mimic='independent' to import it as an independent joint (as Pinocchio does "
                         "by default)")
    ends = []
    for field in ("parent", "child"):
        e = elem.find(field)
        if e is None or not e.get("link"):
            raise SceneError(f"{where}: field '{field}' is missing (a <{field} link='...'/> element)")
        ends.append(e.get("link"))
    xyz, R = _origin(elem, where)
    axis = _numbers(elem.find("axis"), "xyz", 3, (1.0, 0.0, 0.0), f"{where}: field 'axis'")
    if jtype in ("revolute", "continuous", "prismatic") and np.linalg.norm(axis) < 1e-12:
        raise SceneError(f"{where}: field 'axis' has zero length")
    dyn = elem.find("dynamics")
    damping = float(_numbers(dyn, "damping", 1, (0.0,), f"{where}: field 'dynamics'")[0]) if dyn is not None else 0.0
    if damping < 0:
        raise SceneError(f"{where}: field 'dynamics' attribute 'damping' is negative ({damping})")
    return _Joint(name, jtype, ends[0], ends[1], xyz, R, axis, damping)


def _read_root(source):
    if isinstance(source, (bytes, bytearray)):
        source = source.decode()
    if isinstance(source, str) and source.lstrip().startswith("<"):
        text, what = source, "the URDF string"
    else:
        path = os.fspath(source)
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except OSError as e:
            raise SceneError(f"URDF: cannot read file {path!r}: {e.strerror}") from None
        what = f"URDF file {path!r}"
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise SceneError(f"URDF: {what} is not well-formed XML ({e})") from None
    if root.tag != "robot":
        raise SceneError(f"URDF: {what}: the root element is <{root.tag}>, not <robot>")
    return root


def from_urdf(source, *, floating: str | None = None, fixed_links: str = "merge",
              gravity=(0.0, 0.0, -9.81), mimic: str = "error", massless: float | None = 1e-9) -> Scene:
    """A :class:`~flexmb.Scene` from a URDF file path or XML string (module docstring: the mapping).

    Args:
        source: a path, or the URDF text itself (a string starting with ``<``).
        floating: ``None``: the root link is the inertial frame (fixed base). ``"free"``: the
            root link is a body on a :func:`~flexmb.Free` joint ``"root_joint"``.
        fixed_links: ``"merge"`` (the only choice): fixed joints merge their child into the parent.
        gravity: the uniform gravity vector (inertial frame), or ``None`` for none.
        mimic: ``"error"`` refuses ``<mimic>`` joints; ``"independent"`` imports them as
            independent joints (the coupling is dropped).
        massless: mass and inertia of the stand-in body of a massless link on a moving joint,
            relative to the mass and the largest principal moment of the links it carries;
            ``None`` refuses such links.

    Returns:
        The validated scene. Body names are link names, joint names URDF joint names.
    """
    if floating not in (None, "free"):
        raise SceneError(f"from_urdf: argument 'floating' must be None or 'free', got {floating!r}")
    if fixed_links != "merge":
        raise SceneError(f"from_urdf: argument 'fixed_links' must be 'merge', got {fixed_links!r}")
    if mimic not in ("error", "independent"):
        raise SceneError(f"from_urdf: argument 'mimic' must be 'error' or 'independent', got {mimic!r}")
    root_el = _read_root(source)

    links = {}
    for el in root_el.findall("link"):
        ln = _parse_link(el)
        if ln.name in links:
            raise SceneError(f"link '{ln.name}': duplicate link name")
        links[ln.name] = ln
    if not links:
        raise SceneError("URDF: the robot has no <link>")
    joints, parent_joint = {}, {}
    for el in root_el.findall("joint"):
        j = _parse_joint(el, mimic)
        if j.name in joints:
            raise SceneError(f"joint '{j.name}': duplicate joint name")
        for field in ("parent", "child"):
            if getattr(j, field) not in links:
                raise SceneError(f"joint '{j.name}': field '{field}' names link '{getattr(j, field)}', "
                                 "which is not declared")
        if j.child in parent_joint:
            raise SceneError(f"joint '{j.name}': field 'child': link '{j.child}' is already the child of "
                             f"joint '{parent_joint[j.child].name}' (URDF describes a tree)")
        if j.child == j.parent:
            raise SceneError(f"joint '{j.name}': link '{j.child}' is its own parent")
        joints[j.name] = j
        parent_joint[j.child] = j
    roots = [n for n in links if n not in parent_joint]
    if len(roots) != 1:
        if not roots:
            raise SceneError("URDF: every link is a joint's child: the joints form a cycle")
        raise SceneError(f"URDF: the robot has {len(roots)} root links {roots} (links that are no joint's "
                         "child); a URDF tree has one")
    children = {n: [] for n in links}
    for j in joints.values():
        children[j.parent].append(j)
    order, reached = [roots[0]], {roots[0]}
    for name in order:
        for j in children[name]:
            reached.add(j.child)
            order.append(j.child)
    if len(reached) != len(links):
        lost = [n for n in links if n not in reached]
        raise SceneError(f"URDF: links {lost} are not connected to the root link '{roots[0]}' (a cycle of joints)")

    # owner[link] = (body name or None for the inertial frame, position and rotation of the
    # link frame in the body frame); parts[body] = [(mass, com, inertia)] in the body frame
    root = roots[0]
    base = root if floating == "free" else None
    owner = {root: (base, np.zeros(3), np.eye(3))}
    parts = {root: [(links[root].mass, links[root].com, links[root].inertia)]} if base else {}
    points = {root: {}} if base else {}
    moving = []  # (joint, body parent or None, position, orientation in the parent body frame)
    for name in order[1:]:
        j = parent_joint[name]
        b, p, R = owner[j.parent]
        pj, Rj = p + R @ j.position, R @ j.orientation
        ln = links[name]
        if j.type == "fixed":
            owner[name] = (b, pj, Rj)
            if b is not None:
                parts[b].append((ln.mass, pj + Rj @ ln.com, Rj @ ln.inertia @ Rj.T))
                points[b][name] = pj
            continue
        owner[name] = (name, np.zeros(3), np.eye(3))
        parts[name] = [(ln.mass, ln.com, ln.inertia)]
        points[name] = {}
        moving.append((j, b, pj, Rj))

    own = {b: combine_mass_properties(ps) for b, ps in parts.items()}
    parent_body = {j.child: b for j, b, _, _ in moving}
    if base is not None:
        parent_body[base] = None
    scales = subtree_scales([b for b in order if b in own], parent_body, own)

    def body(name, via):
        mass, com, inertia = own[name]
        if mass > 0:
            return Body(name, mass, com, inertia, points=points[name])
        what = f"joint '{via}'"
        if scales[name][0] <= 0:
            raise SceneError(f"{what}: link '{name}' and every link it carries are massless (field "
                             "'inertial'): the joint moves no mass, so the mass matrix is singular")
        if massless is None:
            raise SceneError(f"link '{name}' (child of {what}) is massless (field 'inertial'); give it "
                             "mass, or pass massless=1e-9 to give it a negligible one")
        return Body(name, *stand_in(float(massless), scales[name]), points=points[name])

    bodies, fm_joints = [], []
    if base is not None:
        bodies.append(body(root, ROOT_JOINT))
        fm_joints.append(Free(ROOT_JOINT, root))
    for j, b, pj, Rj in moving:
        bodies.append(body(j.child, j.name))
        kw = dict(position=pj, orientation=Rj)
        if j.type in ("revolute", "continuous"):
            fm_joints.append(Revolute(j.name, b, j.child, j.axis, damping=j.damping or None, **kw))
        elif j.type == "prismatic":
            fm_joints.append(Prismatic(j.name, b, j.child, j.axis, damping=j.damping or None, **kw))
        else:  # floating
            fm_joints.append(Free(j.name, j.child, b, **kw))
    if not bodies:
        raise SceneError(f"URDF: nothing moves: every joint is fixed and the root link '{root}' is the "
                         "inertial frame (floating=None); pass floating='free' for a free-floating robot")
    g = NoGravity() if gravity is None else UniformGravity(gravity)
    return Scene(bodies, fm_joints, g).validated()

