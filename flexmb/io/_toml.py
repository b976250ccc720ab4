"""Scene files: a :class:`flexmb.Scene` and, optionally, a :class:`flexmb.control.Manoeuvre` as
TOML (docs/scene_files.md has the format by example and every table and field).

Format (version 1). Top-level ``format = 1``, then the tables

* ``[gravity]`` — ``type = "none" | "uniform" | "central"``; ``g = [x, y, z]`` (uniform);
  ``mu``, ``center`` (central). Absent: no gravity.
* ``[[bodies]]`` — one per body, in order. ``type = "body"`` (rigid, the default: ``name, mass,
  com, inertia, points``), ``"beam"``, ``"tether"``, ``"plate"`` or ``"modal"`` with the fields of
  :class:`flexmb.Beam`, :class:`flexmb.Tether`, :class:`flexmb.Plate`, :class:`flexmb.ModalBody`
  under their Python names (ModalBody arrays as nested arrays). ``points = { name = [x, y, z] }``
  (a beam's point may be a number, its station ``x``).
* ``[[joints]]`` — one per tree joint: ``name``, ``type``, ``parent`` (omitted: the inertial
  frame), ``child``, ``position``, ``orientation`` (3x3, rows), and by type: ``fixed``;
  ``revolute``, ``prismatic`` (``axis``); ``universal`` (``axis1``, ``axis2``); ``spherical``,
  ``free`` (``euler``); ``general`` (``translations``, ``rotations``, ``euler``) — the helpers
  :func:`flexmb.Revolute` ... called with those arguments — or ``joint``, the general
  :class:`flexmb.Joint` (``free``, ``names`` with ``""`` for a locked slot, ``quaternion``,
  ``kind``, ``trans_axes``, ``rot_axes``). ``trans_axes`` / ``rot_axes`` given with a helper
  type replace the helper's (``save_scene`` writes them when the helper would not rebuild the
  axes to the last bit). Every type takes ``stiffness``, ``damping``, ``rest`` (``{coordinate =
  value}``; a quaternion rest as ``[w, x, y, z]`` or 3x3), ``prescribed`` (``{coordinate =
  { profile = "SmoothStep", start = ..., ... }}``: a :mod:`flexmb.control` profile by name and
  its fields) and ``prescribed_args`` (a table of numbers, arrays and tables). With
  ``prescribed_args``, a profile field may be a string naming an entry of it (``"rate"``,
  ``"drive.rate"`` for a nested table): the motion is then an :class:`ArgsProfile`, its number
  read from the model's traced ``prescribed_args``.
* ``[[cuts]]`` — loop-closing joints: the joint fields (frame A on ``parent``), plus
  ``child_position``, ``child_orientation`` (frame B on ``child``) and ``baumgarte = [alpha,
  beta]``.
* ``[manoeuvre]`` — ``description``, ``t1``, ``n_save``, ``rtol``, ``atol``, ``solver``;
  ``[manoeuvre.q0]`` / ``[manoeuvre.u0]`` with ``joint = { coordinate = value }`` (a quaternion as
  ``[w, x, y, z]`` or 3x3, its rate a 3-vector; flexible bodies' modes by body name); and
  ``[[manoeuvre.laws]]`` (:class:`flexmb.control.JointPD`: ``joint``, ``coordinate``,
  ``target`` (a number or a profile table), ``kp``, ``kd``, ``feedforward``, ``limit``).

Numbers are written with Python's ``repr`` (shortest round-trip form), so a scene read back is
equal to the one written, array for array, bit for bit. What TOML cannot hold is refused with a
:class:`flexmb.SceneError` naming the entry and field: a Python function (a prescribed motion
that is not a profile, a beam property given as a function of ``x``), a solver instance.

Reading checks everything and reports *every* problem it finds, each naming the entry and
field in the file's terms and the line where the file has one: ``line 12: bodies[1].inertia
(body 'arm'): not positive definite (principal moments [...])``. :func:`load_scene` raises
:class:`SceneFileError` (a :class:`flexmb.SceneError` whose ``problems`` lists them);
:func:`check_scene_file` returns the list (also compiling the scene and binding the manoeuvre's
controllers, so that errors found only there are reported too).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import os
import re
import tempfile
import tomllib
from collections.abc import Mapping
from typing import Any, NamedTuple

import equinox as eqx
import numpy as np

from ..control import PROFILES, Controller, Hold, JointPD, Manoeuvre, Profile, solver_by_name
from ..model import compile_scene
from ..scene import (
    Beam, Body, CentralGravity, Cut, Fixed, Free, General, Joint, ModalBody, NoGravity, Plate, Prismatic, Revolute,
    Scene, SceneError, Spherical, Tether, UniformGravity, Universal,
)

#: the version of the scene-file format this module writes (and the only one it reads)
FORMAT = 1

_FUNCTION_HINT = "a Python function cannot be written to a scene file"


# --------------------------------------------------------------------------------------------
# Public types
# --------------------------------------------------------------------------------------------


class SceneFile(NamedTuple):
    """What a scene file holds: the scene and the manoeuvre (None when the file has none)."""

    scene: Scene
    manoeuvre: Manoeuvre | None = None


class SceneFileError(SceneError):
    """A scene file with problems: ``problems`` lists them (``"line 12: bodies[1].inertia (body
    'arm'): ..."``), ``path`` is the file (None for text); the message is one problem a line."""

    def __init__(self, problems, path=None):
        self.problems = list(problems)
        self.path = None if path is None else str(path)
        head = f"{self.path}: " if self.path else ""
        super().__init__("\n".join(head + p for p in self.problems))


class ArgsProfile(eqx.Module):
    """A profile whose named fields are read from the joint's ``prescribed_args``: called as
    ``fn(t, args)``, the prescribed-motion form with parameters (:class:`flexmb.Joint`).

    ``ArgsProfile(SmoothStep(0.0, 1.0, 0.0, 2.0), end="stroke")`` is the move of ``SmoothStep``
    with ``end = args["stroke"]`` (a nested entry: ``"drive.stroke"``); the profile's own value
    of a field that is read from ``args`` only has to be valid (scene files fill in the
    ``prescribed_args`` value). A field of :class:`flexmb.control.Waypoints` (``times``,
    ``values``) reads a 1-D array. In a scene file it is the profile table with strings in place
    of those numbers."""

    profile: Profile
    refs: tuple[tuple[str, str], ...] = eqx.field(static=True)

    def __init__(self, profile: Profile, **refs: str):
        if not isinstance(profile, Profile):
            raise SceneError(f"ArgsProfile: field 'profile' must be a flexmb.control profile, got "
                             f"{type(profile).__name__}")
        fields = [f.name for f in dataclasses.fields(profile)]
        for field, key in refs.items():
            if field not in fields:
                raise SceneError(f"ArgsProfile: {type(profile).__name__} has no field '{field}' "
                                 f"(fields: {', '.join(fields)})")
            if not isinstance(key, str) or not key or any(not p for p in key.split(".")):
                raise SceneError(f"ArgsProfile: field '{field}' must name an entry of prescribed_args "
                                 f"('rate', 'drive.rate'), got {key!r}")
        self.profile = profile
        self.refs = tuple(refs.items())

    def __call__(self, t, args):
        if not self.refs:
            return self.profile(t)
        values = tuple(_lookup(args, key) for _, key in self.refs)
        p = eqx.tree_at(lambda p: tuple(getattr(p, f) for f, _ in self.refs), self.profile, values)
        return p(t)


def _lookup(args, key):
    """``args["a"]["b"]`` for ``key = "a.b"`` (KeyError / TypeError if absent)."""
    for part in key.split("."):
        args = args[part]
    return args


# --------------------------------------------------------------------------------------------
# Writing: Python objects -> a document (dicts), then a small TOML emitter
# --------------------------------------------------------------------------------------------


class _Table(dict):
    """A dict written as its own ``[table]`` (plain dicts are written as inline tables)."""


def _plain(x, where):
    """``x`` as TOML-ready Python data: numbers, strings, booleans, (nested) lists, dicts."""
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x)
    if isinstance(x, str):
        return x
    if isinstance(x, Mapping):
        return {str(k): _plain(v, f"{where}.{k}") for k, v in x.items()}
    if callable(x):
        raise SceneError(f"{where}: {_FUNCTION_HINT}")
    if isinstance(x, (list, tuple)) and any(isinstance(v, (str, Mapping)) or v is None for v in x):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(x)]
    if isinstance(x, (list, tuple)) or hasattr(x, "__array__"):
        a = np.asarray(x)
        if a.dtype == object:
            return [_plain(v, f"{where}[{i}]") for i, v in enumerate(x)]
        if a.dtype == bool:
            return a.tolist()
        if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
            raise SceneError(f"{where}: cannot be written (an array of {a.dtype})")
        return a.tolist()
    raise SceneError(f"{where}: a {type(x).__name__} cannot be written to a scene file")


_BARE = re.compile(r"[A-Za-z0-9_-]+")
_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def _string(s: str) -> str:
    out = []
    for ch in s:
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else _string(k)


def _float(v: float) -> str:
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)  # shortest string that reads back to the same double; valid TOML


def _value(v, indent="") -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return _float(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }" if v else "{}"
    if isinstance(v, list):
        items = [_value(x, indent + "  ") for x in v]
        line = "[" + ", ".join(items) + "]"
        if len(line) <= 100 or not any(isinstance(x, list) for x in v):
            return line
        return "[\n" + "".join(f"{indent}  {s},\n" for s in items) + indent + "]"
    raise TypeError(f"cannot emit {type(v).__name__}")  # _plain made everything else


def _emit(lines, path, table):
    simple = [(k, v) for k, v in table.items() if not isinstance(v, _Table) and not _is_table_list(v)]
    for k, v in simple:
        lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in table.items():  # tables and arrays of tables in their order
        if isinstance(v, _Table):
            lines.append("")
            lines.append(f"[{'.'.join(_key(p) for p in path + [k])}]")
            _emit(lines, path + [k], v)
        elif _is_table_list(v):
            for item in v:
                lines.append("")
                lines.append(f"[[{'.'.join(_key(p) for p in path + [k])}]]")
                _emit(lines, path + [k], item)


def _is_table_list(v):
    return isinstance(v, list) and bool(v) and all(isinstance(x, _Table) for x in v)


def _fields(obj):
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def _profile_doc(p, where, refs=()):
    """A profile as ``{profile = name, field = value}`` (``refs``: field -> prescribed_args key)."""
    name = type(p).__name__
    if not isinstance(p, Profile) or PROFILES.get(name) is not type(p):
        raise SceneError(f"{where}: a {name} cannot be written to a scene file; use a flexmb.control profile "
                         f"({', '.join(PROFILES)})")
    refs = dict(refs)
    out = {"profile": name}
    for f, v in _fields(p).items():
        out[f] = refs[f] if f in refs else _plain(v, f"{where}.{f}")
    return out


def _prescribed_doc(fn, where):
    if isinstance(fn, ArgsProfile):
        return _profile_doc(fn.profile, where, fn.refs)
    if isinstance(fn, Profile):
        return _profile_doc(fn, where)
    if callable(fn):
        raise SceneError(f"{where}: {_FUNCTION_HINT}; use a flexmb.control profile ({', '.join(PROFILES)}), "
                         "or flexmb.io.ArgsProfile for one with prescribed_args")
    raise SceneError(f"{where}: a {type(fn).__name__} cannot be written to a scene file")


def _args_doc(args, where):
    """``prescribed_args`` (a pytree of dicts and numbers / arrays) as TOML data."""
    if isinstance(args, Mapping):
        return {str(k): _args_doc(v, f"{where}.{k}") for k, v in args.items()}
    if isinstance(args, (list, tuple)):
        raise SceneError(f"{where}: a Python {type(args).__name__} in prescribed_args cannot be written (a TOML "
                         "array reads back as one NumPy array leaf, not a list of leaves): use a NumPy array or "
                         "a dict")
    v = _plain(args, where)
    if isinstance(v, (str, bool, dict)):
        raise SceneError(f"{where}: prescribed_args leaves must be numbers or arrays, got {args!r}")
    return v


def _same(a, b) -> bool:
    try:
        return np.array_equal(np.asarray(a, float), np.asarray(b, float))
    except (TypeError, ValueError):
        return False


_IDENTITY = np.eye(3)


def _helper_kind(j: Joint):
    """``(type, helper arguments, rebuilt joint)`` of a joint that a helper rebuilds (its axes
    perhaps to the last bit only), else None."""
    kind = j.kind
    ra, ta = np.asarray(j.rot_axes, float), np.asarray(j.trans_axes, float)
    frame = dict(position=j.position, orientation=j.orientation)
    try:
        if kind == "fixed":
            args, built = {}, Fixed(j.name, j.parent, j.child, **frame)
        elif kind == "revolute":
            args = {"axis": ra[:, 0]}
            built = Revolute(j.name, j.parent, j.child, ra[:, 0], **frame)
        elif kind == "prismatic":
            args = {"axis": ta[:, 0]}
            built = Prismatic(j.name, j.parent, j.child, ta[:, 0], **frame)
        elif kind == "universal":
            args = {"axis1": ra[:, 0], "axis2": ra[:, 2]}
            built = Universal(j.name, j.parent, j.child, ra[:, 0], ra[:, 2], **frame)
        elif kind in ("spherical", "free"):
            euler = not j.quaternion
            args = {"euler": True} if euler else {}
            built = (Spherical(j.name, j.parent, j.child, euler=euler, **frame) if kind == "spherical" else
                     Free(j.name, j.child, j.parent, euler=euler, **frame))
        elif kind == "general":
            if ra.shape != (3, 3) or not np.array_equal(np.abs(ra), np.abs(ra).round()):
                return None
            tr = "".join(c for c, f in zip("xyz", j.free[:3]) if f)
            ro = "".join(sorted("xyz"[int(np.argmax(np.abs(ra[:, k])))] for k in range(3) if j.free[3 + k]))
            euler = len(ro) == 3 and not j.quaternion
            args = {"translations": tr, "rotations": ro} | ({"euler": True} if euler else {})
            built = General(j.name, j.parent, j.child, translations=tr, rotations=ro, euler=euler, **frame)
        else:
            return None
    except SceneError:
        return None
    if (tuple(bool(f) for f in built.free) != tuple(bool(f) for f in j.free) or tuple(built.names) != tuple(j.names)
            or bool(built.quaternion) != bool(j.quaternion)):
        return None
    return kind, args, built


def _joint_doc(j, where, cut=None):
    if not isinstance(j, Joint):
        raise SceneError(f"{where}: a {type(j).__name__} is not a flexmb.Joint")
    d = _Table(name=_plain(j.name, f"{where}.name"))
    helper = _helper_kind(j)
    d["type"] = helper[0] if helper else "joint"
    if j.parent is not None:
        d["parent"] = _plain(j.parent, f"{where}.parent")
    d["child"] = _plain(j.child, f"{where}.child")
    if helper:
        d.update({k: _plain(v, f"{where}.{k}") for k, v in helper[1].items()})
    if not _same(j.position, np.zeros(3)):
        d["position"] = _plain(j.position, f"{where}.position")
    if not _same(j.orientation, _IDENTITY):
        d["orientation"] = _plain(j.orientation, f"{where}.orientation")
    if helper:
        built = helper[2]
        for f in ("trans_axes", "rot_axes"):
            if not _same(getattr(built, f), getattr(j, f)):
                d[f] = _plain(getattr(j, f), f"{where}.{f}")
    else:
        d["free"] = [bool(f) for f in j.free]
        d["names"] = ["" if n is None else _plain(n, f"{where}.names") for n in j.names]
        d["quaternion"] = bool(j.quaternion)
        if j.kind != "general":
            d["kind"] = _plain(j.kind, f"{where}.kind")
        for f in ("trans_axes", "rot_axes"):
            if not _same(getattr(j, f), _IDENTITY):
                d[f] = _plain(getattr(j, f), f"{where}.{f}")
    for f in ("stiffness", "damping", "rest"):
        if getattr(j, f):
            d[f] = {str(k): _plain(v, f"{where}.{f}.{k}") for k, v in dict(getattr(j, f)).items()}
    if j.prescribed:
        d["prescribed"] = _Table({str(k): _prescribed_doc(fn, f"{where}.prescribed.{k}")
                                  for k, fn in dict(j.prescribed).items()})
    if j.prescribed_args is not None:
        args = _args_doc(j.prescribed_args, f"{where}.prescribed_args")
        d["prescribed_args"] = _Table(args) if isinstance(args, dict) else args
    if cut is not None:
        if not _same(cut.position, np.zeros(3)):
            d["child_position"] = _plain(cut.position, f"{where}.child_position")
        if not _same(cut.orientation, _IDENTITY):
            d["child_orientation"] = _plain(cut.orientation, f"{where}.child_orientation")
        d["baumgarte"] = _plain(cut.baumgarte, f"{where}.baumgarte")
    return d


def _body_doc(b, where):
    if type(b) is Body:
        d = _Table(name=_plain(b.name, f"{where}.name"), mass=_plain(b.mass, f"{where}.mass"),
                   com=_plain(b.com, f"{where}.com"), inertia=_plain(b.inertia, f"{where}.inertia"))
        if b.points:
            d["points"] = _plain(dict(b.points), f"{where}.points")
        return d
    kind = {Beam: "beam", Tether: "tether", Plate: "plate", ModalBody: "modal"}.get(type(b))
    if kind is None:
        raise SceneError(f"{where}: a {type(b).__name__} cannot be written to a scene file (bodies are Body, Beam, "
                         "Tether, Plate or ModalBody)")
    d = _Table(type=kind)
    for f, v in _fields(b).items():
        if v is None or (f == "points" and not v):
            continue
        if callable(v):
            raise SceneError(f"{where}.{f}: {_FUNCTION_HINT}; give a number (a uniform section), or split the "
                             "body into uniform pieces")
        d[f] = _plain(v, f"{where}.{f}")
    return d


def _gravity_doc(g):
    if isinstance(g, NoGravity):
        return _Table(type="none")
    if isinstance(g, UniformGravity):
        return _Table(type="uniform", g=_plain(g.g, "gravity.g"))
    if isinstance(g, CentralGravity):
        return _Table(type="central", mu=_plain(g.mu, "gravity.mu"), center=_plain(g.center, "gravity.center"))
    raise SceneError(f"gravity: a {type(g).__name__} cannot be written to a scene file")


def _number(x, where):
    v = _plain(np.asarray(x).item() if hasattr(x, "__array__") else x, where)
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        raise SceneError(f"{where}: must be a number, got {x!r}")
    return v


def _manoeuvre_doc(m: Manoeuvre):
    if not isinstance(m, Manoeuvre):
        raise SceneError(f"manoeuvre: a {type(m).__name__} is not a flexmb.control.Manoeuvre")
    if not isinstance(m.solver, str):
        raise SceneError(f"manoeuvre.solver: a solver instance ({type(m.solver).__name__}) cannot be written to a "
                         "scene file; give its name (e.g. 'Tsit5')")
    d = _Table()
    if m.description:
        d["description"] = m.description
    d.update(t1=_number(m.t1, "manoeuvre.t1"), n_save=_number(m.n_save, "manoeuvre.n_save"),
             rtol=_number(m.rtol, "manoeuvre.rtol"), atol=_number(m.atol, "manoeuvre.atol"), solver=m.solver)
    for f in ("q0", "u0"):
        vals = getattr(m, f)
        if vals:
            d[f] = _Table({str(j): _plain(dict(c), f"manoeuvre.{f}.{j}") for j, c in dict(vals).items()})
    laws = []
    for k, law in enumerate(m.laws):
        where = f"manoeuvre.laws[{k}]"
        e = _Table(joint=law.joint)
        if law.coordinate is not None:
            e["coordinate"] = law.coordinate
        t = law.target
        e["target"] = (_number(t.value, f"{where}.target") if type(t) is Hold else _profile_doc(t, f"{where}.target"))
        e["kp"], e["kd"] = _number(law.kp, f"{where}.kp"), _number(law.kd, f"{where}.kd")
        if _number(law.feedforward, f"{where}.feedforward") != 0.0:
            e["feedforward"] = _number(law.feedforward, f"{where}.feedforward")
        if _number(law.limit, f"{where}.limit") != math.inf:
            e["limit"] = _number(law.limit, f"{where}.limit")
        laws.append(e)
    if laws:
        d["laws"] = laws
    return d


def dumps_scene(scene: Scene, manoeuvre: Manoeuvre | None = None) -> str:
    """The scene file of ``scene`` (and ``manoeuvre``) as a string (format: the module's
    docstring and docs/scene_files.md). Raises :class:`flexmb.SceneError` naming the entry and
    field of anything a file cannot hold (a Python function, a solver instance)."""
    if not isinstance(scene, Scene):
        raise SceneError(f"dumps_scene: expected a flexmb.Scene, got {type(scene).__name__}")
    doc: dict[str, Any] = {"format": FORMAT, "gravity": _gravity_doc(scene.gravity)}
    doc["bodies"] = [_body_doc(b, f"bodies[{i}]") for i, b in enumerate(scene.bodies)]
    doc["joints"] = [_joint_doc(j, f"joints[{i}]") for i, j in enumerate(scene.joints)]
    cuts = []
    for i, c in enumerate(scene.cuts):
        if not isinstance(c, Cut):
            raise SceneError(f"cuts[{i}]: a {type(c).__name__} is not a flexmb.Cut")
        cuts.append(_joint_doc(c.joint, f"cuts[{i}]", cut=c))
    if cuts:
        doc["cuts"] = cuts
    if manoeuvre is not None:
        doc["manoeuvre"] = _manoeuvre_doc(manoeuvre)
    lines = [f"# flexmb scene file (format {FORMAT}; docs/scene_files.md)"]
    _emit(lines, [], doc)
    return "\n".join(lines) + "\n"


def save_scene(path, scene: Scene, manoeuvre: Manoeuvre | None = None) -> None:
    """Write ``scene`` (and ``manoeuvre``) to the scene file ``path`` (UTF-8 TOML,
    :func:`dumps_scene`); the file is replaced whole (written beside it, then renamed)."""
    text = dumps_scene(scene, manoeuvre)
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".scene-", suffix=".toml", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


# --------------------------------------------------------------------------------------------
# Reading: locations of entries in the text, messages in the file's terms
# --------------------------------------------------------------------------------------------


def _path_str(path) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


_KEY_PART = r'(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*"|\'[^\']*\')'
_HEADER = re.compile(r"^\s*(\[\[?)\s*(" + _KEY_PART + r"(?:\s*\.\s*" + _KEY_PART + r")*)\s*\]\]?\s*(#.*)?$")


def _split_key(s):
    """Parts of a dotted TOML key (bare or quoted parts)."""
    return [m.group(1) if m.group(1) is not None else (m.group(2) if m.group(2) is not None else m.group(3))
            for m in re.finditer(r'\s*(?:"((?:[^"\\]|\\.)*)"|\'([^\']*)\'|([A-Za-z0-9_-]+))\s*(?:\.|$)', s)]


class _Locator:
    """Line numbers of tables and keys in the text (for messages); None where not found."""

    def __init__(self, text):
        self.lines = text.splitlines()
        self.sections = [((), 0)]  # (resolved path, line index of the header)
        counts: dict[tuple, int] = {}
        for n, line in enumerate(self.lines):
            m = _HEADER.match(line)
            if not m:
                continue
            parts = _split_key(m.group(2))
            resolved = []
            for i, p in enumerate(parts):
                resolved.append(p)
                key = tuple(parts[:i + 1])
                is_last = i == len(parts) - 1
                if m.group(1) == "[[" and is_last:
                    counts[key] = counts.get(key, -1) + 1
                    resolved.append(counts[key])
                elif key in counts:
                    resolved.append(counts[key])
            self.sections.append((tuple(resolved), n))

    def line(self, path):
        path = tuple(path)
        best, at = None, None
        for k, (sec, n) in enumerate(self.sections):
            if len(sec) <= len(path) and path[:len(sec)] == sec and (best is None or len(sec) >= len(best)):
                best, at = sec, k
        if best is None:
            return None
        start = self.sections[at][1]
        end = self.sections[at + 1][1] if at + 1 < len(self.sections) else len(self.lines)
        rest = path[len(best):]
        if rest and isinstance(rest[0], str):
            pat = re.compile(r"^\s*(?:" + re.escape(rest[0]) + r'|"' + re.escape(rest[0]) + r'")\s*[=.]')
            for n in range(start + (1 if best else 0), end):
                if pat.match(self.lines[n]):
                    return n + 1
        return start + 1 if best else None


_OWNER = re.compile(r"^(?:cut joint|joint|body|JointPD on joint) '[^']*': |^(?:gravity|manoeuvre|Controller|state|"
                    + "|".join(PROFILES) + r"): ")
_FIELD = re.compile(r"^fields? '([A-Za-z_0-9]+)'((?:\s?\[[^\]]*\])*)(?::\s*|\s+)(.*)$", re.S)
_NAMED = re.compile(r"^(point|prescribed) '([^']*)'(?::\s*|\s+)(.*)$", re.S)


def _split_message(msg):
    """``(field path, rest)`` of a validation message (field path () when it names no field):
    ``"body 'arm': field 'inertia' is not ..."`` -> ``(("inertia",), "not ...")``."""
    body = _OWNER.sub("", msg, count=1)
    m = _FIELD.match(body)
    if m and not body.startswith("fields "):
        sub = [s.strip().strip("[]").strip("'\"") for s in re.findall(r"\[[^\]]*\]", m.group(2))]
        path = (m.group(1),) + tuple(int(s) if s.isdigit() else s for s in sub)
        rest = m.group(3)
    else:
        m = _NAMED.match(body)
        if not m:
            return (), body
        path, rest = ("points" if m.group(1) == "point" else "prescribed", m.group(2)), m.group(3)
    if rest.startswith("is "):
        rest = rest[3:]
    return path, rest


class _Problems:
    def __init__(self, text):
        self.items: list[str] = []
        self.locator = _Locator(text) if text is not None else None

    def add(self, path, msg, label=None):
        path = tuple(path)
        line = self.locator.line(path) if self.locator is not None else None
        head = f"line {line}: " if line else ""
        self.items.append(f"{head}{_path_str(path)}{f' ({label})' if label else ''}: {msg}")

    def add_error(self, entry, err, label=None, rename=None):
        """A :class:`SceneError` from validating the object of ``entry`` (its fields renamed
        by ``rename``)."""
        path, rest = _split_message(str(err))
        if path and rename and path[0] in rename:
            path = (rename[path[0]],) + path[1:]
        self.add(tuple(entry) + path, rest, label)


# --------------------------------------------------------------------------------------------
# Reading: field kinds
# --------------------------------------------------------------------------------------------


class _Bad(Exception):
    """A value of the wrong kind (message says what was expected)."""


def _describe(v):
    if isinstance(v, str):
        return f"the string {v!r}"
    if isinstance(v, bool):
        return f"the boolean {str(v).lower()}"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return "an array"
    return f"{type(v).__name__} {v!r}"


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def k_number(v):
    if not _is_num(v):
        raise _Bad(f"expected a number, got {_describe(v)}")
    return v


def k_int(v):
    if not isinstance(v, int) or isinstance(v, bool):
        raise _Bad(f"expected an integer, got {_describe(v)}")
    return v


def k_str(v):
    if not isinstance(v, str):
        raise _Bad(f"expected a string, got {_describe(v)}")
    return v


def k_name(v):
    if not isinstance(v, str) or not v:
        raise _Bad(f"expected a name (a non-empty string), got {_describe(v)}")
    return v


def k_bool(v):
    if not isinstance(v, bool):
        raise _Bad(f"expected true or false, got {_describe(v)}")
    return v


def _numeric_tree(v, what):
    if _is_num(v):
        return
    if not isinstance(v, list):
        raise _Bad(f"expected {what}, got {_describe(v)}")
    for x in v:
        _numeric_tree(x, what)


def k_array(v):
    """A (nested) array of numbers -> float ndarray (shape checked by the scene's validation)."""
    if not isinstance(v, list):
        raise _Bad(f"expected an array of numbers, got {_describe(v)}")
    _numeric_tree(v, "an array of numbers")
    try:
        return np.array(v, dtype=float)
    except ValueError:
        raise _Bad("expected a rectangular array of numbers (rows of equal length)") from None


def k_number_or_array(v):
    return v if _is_num(v) else k_array(v)


def k_numbers(v):
    """A number or a flat array of numbers (damping ratios) -> number or tuple."""
    if _is_num(v):
        return v
    if not isinstance(v, list) or not all(_is_num(x) for x in v):
        raise _Bad(f"expected a number or an array of numbers, got {_describe(v)}")
    return tuple(v)


def k_pair(v):
    if not isinstance(v, list) or not all(_is_num(x) for x in v):
        raise _Bad(f"expected an array of numbers, got {_describe(v)}")
    return tuple(v)


def k_strings(v):
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise _Bad(f"expected an array of strings, got {_describe(v)}")
    return tuple(v)


def k_bools6(v):
    if not isinstance(v, list) or not all(isinstance(x, bool) for x in v):
        raise _Bad(f"expected an array of six booleans, got {_describe(v)}")
    return tuple(v)


def k_names6(v):
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise _Bad(f'expected an array of six names ("" for a locked slot), got {_describe(v)}')
    return tuple(x or None for x in v)


def _table_of(kind):
    def check(v):
        if not isinstance(v, dict):
            raise _Bad(f"expected a table {{name = value}}, got {_describe(v)}")
        out = {}
        for k, x in v.items():
            try:
                out[k] = kind(x)
            except _Bad as e:
                raise _Bad(f"entry '{k}': {e}") from None
        return out
    return check


k_points = _table_of(k_number_or_array)
k_coord_numbers = _table_of(k_number)
k_coord_values = _table_of(k_number_or_array)


BODY_KINDS = {
    "name": k_name, "mass": k_number, "com": k_array, "inertia": k_number_or_array, "points": k_points,
    "length": k_number, "E": k_number, "G": k_number, "rho": k_number, "A": k_number, "Iy": k_number,
    "Iz": k_number, "J": k_number, "bending_y": k_int, "bending_z": k_int, "axial": k_int, "torsion": k_int,
    "boundary": k_str, "strain": k_str, "damping_ratio": k_numbers, "rayleigh": k_pair, "quadrature": k_int,
    "a": k_number, "b": k_number, "h": k_number, "nu": k_number, "modes_x": k_int, "modes_y": k_int,
    "membrane_x": k_int, "membrane_y": k_int, "positions": k_array, "masses": k_array, "shapes": k_array,
    "stiffness": k_array, "rotation_shapes": k_array, "mode_names": k_strings,
}
BODY_TYPES = {"body": Body, "beam": Beam, "tether": Tether, "plate": Plate, "modal": ModalBody}

_FRAME = ("position", "orientation", "trans_axes", "rot_axes")
_EFFECTS = ("stiffness", "damping", "rest", "prescribed", "prescribed_args")
JOINT_FIELDS = {
    "fixed": (), "revolute": ("axis",), "prismatic": ("axis",), "universal": ("axis1", "axis2"),
    "spherical": ("euler",), "free": ("euler",), "general": ("translations", "rotations", "euler"),
    "joint": ("free", "names", "quaternion", "kind"),
}
JOINT_KINDS = {
    "name": k_name, "type": k_str, "parent": k_name, "child": k_name, "position": k_array,
    "orientation": k_array, "trans_axes": k_array, "rot_axes": k_array, "axis": k_array, "axis1": k_array,
    "axis2": k_array, "euler": k_bool, "translations": k_str, "rotations": k_str, "free": k_bools6,
    "names": k_names6, "quaternion": k_bool, "kind": k_str, "stiffness": k_coord_numbers,
    "damping": k_coord_numbers, "rest": k_coord_values, "child_position": k_array,
    "child_orientation": k_array, "baumgarte": k_pair,
}
LAW_KINDS = {"joint": k_name, "coordinate": k_name, "kp": k_number, "kd": k_number, "feedforward": k_number,
             "limit": k_number}
MANOEUVRE_KINDS = {"description": k_str, "t1": k_number, "n_save": k_int, "rtol": k_number, "atol": k_number,
                   "solver": k_str}


_TUPLE_FIELDS = ("times", "values")  # the array fields of the profiles (Waypoints)


def _fields_of(cls):
    return [f.name for f in dataclasses.fields(cls)]


# --------------------------------------------------------------------------------------------
# Reading: the document -> scene and manoeuvre
# --------------------------------------------------------------------------------------------


class _Reader:
    def __init__(self, doc, problems: _Problems):
        self.doc, self.p = doc, problems

    # -- helpers --------------------------------------------------------------------------
    def typed(self, entry, table, kinds, allowed, required, label=None, what="the entry"):
        """The entry's values converted by ``kinds``; problems for unknown, missing and
        wrongly typed fields. Returns (values, ok)."""
        ok, out = True, {}
        for k, v in table.items():
            if k not in allowed:
                self.p.add(entry + (k,), f"unknown field; fields of {what} are {', '.join(allowed)}", label)
                ok = False
                continue
            if k in kinds:
                try:
                    out[k] = kinds[k](v)
                except _Bad as e:
                    self.p.add(entry + (k,), str(e), label)
                    ok = False
            else:
                out[k] = v
        for k in required:
            if k not in table:
                self.p.add(entry + (k,), f"missing; {what} needs {', '.join(required)}", label)
                ok = False
        return out, ok

    def entries(self, key, parent=None):
        """The list of tables under ``key`` (``[[key]]``)."""
        src = self.doc if parent is None else parent[1]
        entry = (key,) if parent is None else parent[0] + (key,)
        v = src.get(key, [])
        if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
            self.p.add(entry, f"expected an array of tables ([[{_path_str(entry)}]]), got {_describe(v)}")
            return []
        return v

    # -- bodies ---------------------------------------------------------------------------
    def body(self, i, t):
        entry = ("bodies", i)
        name = t.get("name") if isinstance(t.get("name"), str) else None
        label = f"body '{name}'" if name else None
        kind = t.get("type", "body")
        if kind not in BODY_TYPES:
            self.p.add(entry + ("type",), f"unknown body type {kind!r} (types: {', '.join(BODY_TYPES)})", label)
            return None
        cls = BODY_TYPES[kind]
        names = _fields_of(cls)
        required = [f.name for f in dataclasses.fields(cls)
                    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        what = "a rigid body" if kind == "body" else f"a {kind} body"
        vals, ok = self.typed(entry, {k: v for k, v in t.items() if k != "type"}, BODY_KINDS, ["type"] + names,
                              required, label, what)
        if not ok:
            return None
        try:
            b = cls(**vals)
            b.validated()
        except SceneError as e:
            self.p.add_error(entry, e, label)
            return None
        return b

    # -- joints ---------------------------------------------------------------------------
    def profile(self, entry, t, label, args=None):
        """A profile from its table (strings name ``args`` entries: an :class:`ArgsProfile`)."""
        if not isinstance(t, dict):
            self.p.add(entry, f"expected a profile table {{profile = \"SmoothStep\", ...}}, got {_describe(t)}", label)
            return None
        name = t.get("profile")
        if name not in PROFILES:
            self.p.add(entry + ("profile",), f"{'unknown profile ' + repr(name) if name is not None else 'missing'}"
                       f" (profiles: {', '.join(PROFILES)})", label)
            return None
        cls = PROFILES[name]
        fields = _fields_of(cls)
        vals, refs, ok = {}, {}, True
        for k, v in t.items():
            if k == "profile":
                continue
            if k not in fields:
                self.p.add(entry + (k,), f"unknown field; fields of {name} are {', '.join(fields)}", label)
                ok = False
            elif isinstance(v, str) and args is not None:
                try:
                    a = np.asarray(_lookup(args, v), float)
                except (KeyError, TypeError, ValueError):
                    self.p.add(entry + (k,), f"names '{v}', which prescribed_args does not have "
                               f"(entries: {', '.join(_arg_keys(args))})", label)
                    ok = False
                    continue
                if a.ndim > 1 or (a.ndim == 1) != (k in _TUPLE_FIELDS):
                    self.p.add(entry + (k,), f"names '{v}', of shape {a.shape}; this field takes "
                               + ("a 1-D array" if k in _TUPLE_FIELDS else "a number"), label)
                    ok = False
                    continue
                refs[k], vals[k] = v, (a.tolist() if a.ndim else float(a))
            elif isinstance(v, str):
                self.p.add(entry + (k,), f"the string {v!r} names a prescribed_args entry, but there is no "
                           "prescribed_args (here only numbers)", label)
                ok = False
            elif k in _TUPLE_FIELDS:
                try:
                    vals[k] = k_pair(v)
                except _Bad as e:
                    self.p.add(entry + (k,), str(e), label)
                    ok = False
            else:
                try:
                    vals[k] = k_number(v)
                except _Bad as e:
                    self.p.add(entry + (k,), str(e), label)
                    ok = False
        if not ok:
            return None
        try:
            inspect.signature(cls).bind(**vals)
        except TypeError:
            missing = [f.name for f in dataclasses.fields(cls) if f.name not in vals
                       and f.default is dataclasses.MISSING]
            self.p.add(entry, f"{name} needs fields {', '.join(missing)}", label)
            return None
        try:
            prof = cls(**vals)
        except SceneError as e:
            self.p.add_error(entry, e, label)
            return None
        return prof if args is None else ArgsProfile(prof, **refs)

    def joint(self, entry, t, cut=False):
        name = t.get("name") if isinstance(t.get("name"), str) else None
        label = f"{'cut joint' if cut else 'joint'} '{name}'" if name else None
        kind = t.get("type")
        if kind not in JOINT_FIELDS:
            self.p.add(entry + ("type",), ("missing" if kind is None else f"unknown joint type {kind!r}")
                       + f" (types: {', '.join(JOINT_FIELDS)})", label)
            return None
        allowed = ["name", "type", "parent", "child"] + list(_FRAME) + list(JOINT_FIELDS[kind]) + list(_EFFECTS)
        if cut:
            allowed += ["child_position", "child_orientation", "baumgarte"]
        vals, ok = self.typed(entry, t, JOINT_KINDS, allowed, ["name", "type", "child"], label,
                              f"a {kind} {'cut ' if cut else ''}joint")
        if not ok:
            return None
        args = vals.get("prescribed_args")
        if args is not None:
            args = self.args(entry + ("prescribed_args",), args, label)
            if args is None:
                return None
        presc = {}
        pv = vals.get("prescribed", {})
        if not isinstance(pv, dict):
            self.p.add(entry + ("prescribed",), f"expected a table {{coordinate = profile}}, got {_describe(pv)}",
                       label)
            return None
        for c, pt in pv.items():
            prof = self.profile(entry + ("prescribed", c), pt, label, args)
            if prof is None:
                ok = False
            presc[c] = prof
        if not ok:
            return None
        frame = {k: vals[k] for k in ("position", "orientation") if k in vals}
        n, par, ch = vals["name"], vals.get("parent"), vals["child"]
        try:
            if kind == "fixed":
                j = Fixed(n, par, ch, **frame)
            elif kind == "revolute":
                j = Revolute(n, par, ch, *([vals["axis"]] if "axis" in vals else []), **frame)
            elif kind == "prismatic":
                j = Prismatic(n, par, ch, *([vals["axis"]] if "axis" in vals else []), **frame)
            elif kind == "universal":
                j = Universal(n, par, ch, **{k: vals[k] for k in ("axis1", "axis2") if k in vals}, **frame)
            elif kind == "spherical":
                j = Spherical(n, par, ch, euler=vals.get("euler", False), **frame)
            elif kind == "free":
                j = Free(n, ch, par, euler=vals.get("euler", False), **frame)
            elif kind == "general":
                j = General(n, par, ch, translations=vals.get("translations", ""),
                            rotations=vals.get("rotations", ""), euler=vals.get("euler", False), **frame)
            else:
                j = Joint(n, par, ch, **frame, **{k: vals[k] for k in ("free", "names", "quaternion", "kind")
                                                  if k in vals})
            j = dataclasses.replace(j, **{k: vals[k] for k in ("trans_axes", "rot_axes") if k in vals},
                                    stiffness=vals.get("stiffness", {}), damping=vals.get("damping", {}),
                                    rest=vals.get("rest", {}), prescribed=presc, prescribed_args=args)
            if cut:
                c = Cut(j, **{a: vals[b] for a, b in (("position", "child_position"),
                                                      ("orientation", "child_orientation"),
                                                      ("baumgarte", "baumgarte")) if b in vals})
                c.validated()
                return c
            j.validated()
        except SceneError as e:
            msg = str(e)
            rename = ({"position": "child_position", "orientation": "child_orientation"}
                      if cut and msg.startswith("cut joint") else None)
            self.p.add_error(entry, e, label, rename)
            return None
        return j

    def args(self, entry, v, label):
        """``prescribed_args``: a table (nested tables) of numbers and arrays (-> float ndarrays)."""
        if _is_num(v):
            return v
        if isinstance(v, list):
            try:
                return k_array(v)
            except _Bad as e:
                self.p.add(entry, str(e), label)
                return None
        if not isinstance(v, dict):
            self.p.add(entry, f"expected numbers, arrays or tables of them, got {_describe(v)}", label)
            return None
        out = {}
        for k, x in v.items():
            r = self.args(entry + (k,), x, label)
            if r is None:
                return None
            out[k] = r
        return out

    # -- the rest -------------------------------------------------------------------------
    def gravity(self):
        g = self.doc.get("gravity")
        if g is None:
            return NoGravity()
        if not isinstance(g, dict):
            self.p.add(("gravity",), f"expected a table [gravity], got {_describe(g)}")
            return None
        kind = g.get("type", "none")
        fields = {"none": [], "uniform": ["g"], "central": ["mu", "center"]}
        if kind not in fields:
            self.p.add(("gravity", "type"), f"unknown gravity {kind!r} (types: none, uniform, central)")
            return None
        vals, ok = self.typed(("gravity",), g, {"type": k_str, "g": k_array, "mu": k_number, "center": k_array},
                              ["type"] + fields[kind], [], None, f"{kind} gravity")
        if not ok:
            return None
        vals.pop("type", None)
        return {"none": NoGravity, "uniform": UniformGravity, "central": CentralGravity}[kind](**vals)

    def read(self):
        doc = self.doc
        top = ["format", "gravity", "bodies", "joints", "cuts", "manoeuvre"]
        for k in doc:
            if k not in top:
                self.p.add((k,), f"unknown table; a scene file has {', '.join(top)}")
        fmt = doc.get("format", FORMAT)
        if fmt != FORMAT:
            self.p.add(("format",), f"this flexmb reads format {FORMAT}, the file says {fmt!r}")
            return None
        gravity = self.gravity()
        bodies = [self.body(i, t) for i, t in enumerate(self.entries("bodies"))]
        joints = [self.joint(("joints", i), t) for i, t in enumerate(self.entries("joints"))]
        cuts = [self.joint(("cuts", i), t, cut=True) for i, t in enumerate(self.entries("cuts"))]
        if not bodies and "bodies" not in doc:
            self.p.add(("bodies",), "missing; a scene needs at least one body ([[bodies]])")
        if self.p.items:
            return None
        scene = Scene(bodies, joints, gravity, tuple(cuts))
        if not self.structure(scene):
            return None
        try:
            scene.validated()
        except SceneError as e:
            self.p.items.append(self.scene_message(str(e)))
            return None
        man = self.manoeuvre(scene) if "manoeuvre" in doc else None
        if self.p.items:
            return None
        return SceneFile(scene, man)

    def structure(self, scene):
        """Names and the tree, in the file's terms (before the scene's own validation)."""
        before = len(self.p.items)
        bnames = [b.name for b in scene.bodies]
        listed = ", ".join(bnames[:12]) + (", ..." if len(bnames) > 12 else "")
        first = {}
        for i, n in enumerate(bnames):
            if n in first:
                self.p.add(("bodies", i, "name"), f"duplicate body name '{n}' (also bodies[{first[n]}])")
            first.setdefault(n, i)
        seen, child_of = {}, {}
        entries = [(("joints", i), j, "joint") for i, j in enumerate(scene.joints)] + \
                  [(("cuts", i), c.joint, "cut joint") for i, c in enumerate(scene.cuts)]
        for entry, j, what in entries:
            label = f"{what} '{j.name}'"
            if j.name in seen:
                self.p.add(entry + ("name",), f"duplicate joint name '{j.name}' (also {_path_str(seen[j.name])})")
            seen.setdefault(j.name, entry)
            for f in ("parent", "child"):
                b = getattr(j, f)
                if b is not None and b not in first:
                    self.p.add(entry + (f,), f"unknown body '{b}' (bodies: {listed})", label)
            if what == "joint" and j.child in first:
                if j.child in child_of:
                    self.p.add(entry + ("child",), f"body '{j.child}' is already the child of "
                               f"{_path_str(child_of[j.child])}: close a loop with a [[cuts]] entry", label)
                child_of.setdefault(j.child, entry)
        for i, n in enumerate(bnames):
            if n not in child_of and first[n] == i:
                self.p.add(("bodies", i), "no joint has this body as its child: attach it with a [[joints]] entry "
                           "(no parent: the inertial frame)", f"body '{n}'")
        return len(self.p.items) == before

    def scene_message(self, msg):
        """A scene-level validation message, pointed at the entry it names first."""
        return _scene_message(msg, self.doc, self.p)

    def manoeuvre(self, scene):
        m = self.doc["manoeuvre"]
        if not isinstance(m, dict):
            self.p.add(("manoeuvre",), f"expected a table [manoeuvre], got {_describe(m)}")
            return None
        allowed = ["description", "t1", "n_save", "rtol", "atol", "solver", "q0", "u0", "laws"]
        vals, ok = self.typed(("manoeuvre",), m, MANOEUVRE_KINDS, allowed, [], None, "the manoeuvre")
        joints = {j.name: j for j in scene.joints}
        flexible = {b.name for b in scene.bodies if not isinstance(b, Body)}
        for f in ("q0", "u0"):
            v = vals.get(f, {})
            if not isinstance(v, dict):
                self.p.add(("manoeuvre", f), f"expected a table {{joint = {{coordinate = value}}}}, got {_describe(v)}")
                ok = False
                continue
            out = {}
            for jn, cv in v.items():
                entry = ("manoeuvre", f, jn)
                if jn not in joints and jn not in flexible:
                    self.p.add(entry, f"unknown joint (joints: {', '.join(joints)}"
                               + (f"; flexible bodies: {', '.join(sorted(flexible))}" if flexible else "") + ")")
                    ok = False
                    continue
                try:
                    out[jn] = k_coord_values(cv)
                except _Bad as e:
                    self.p.add(entry, str(e))
                    ok = False
                    continue
                if jn in joints:
                    j = joints[jn]
                    coords = [c for c in j.coordinates() if c not in j.prescribed]
                    for c in cv:
                        if c not in coords:
                            self.p.add(entry + (c,), f"not a free coordinate of the joint (free: {', '.join(coords)}"
                                       + ("; prescribed ones are not in the state" if j.prescribed else "") + ")")
                            ok = False
            vals[f] = out
        laws = []
        for k, t in enumerate(self.entries("laws", (("manoeuvre",), m))):
            entry = ("manoeuvre", "laws", k)
            lv, lok = self.typed(entry, t, LAW_KINDS, list(LAW_KINDS)[:2] + ["target"] + list(LAW_KINDS)[2:],
                                 ["joint", "target", "kp", "kd"], None, "a law (flexmb.control.JointPD)")
            if not lok:
                ok = False
                continue
            jn = lv["joint"]
            if jn not in joints:
                self.p.add(entry + ("joint",), f"unknown joint '{jn}' (joints: {', '.join(joints)})")
                ok = False
                continue
            j = joints[jn]
            coords = [c for c in j.coordinates() if c not in j.prescribed]
            c = lv.get("coordinate")
            if c is None and len(coords) != 1:
                self.p.add(entry + ("coordinate",), f"missing; joint '{jn}' has the free coordinates {coords}")
                ok = False
                continue
            if c is not None and c not in coords:
                self.p.add(entry + ("coordinate",), f"not a free coordinate of joint '{jn}' (free: {coords})")
                ok = False
                continue
            if (c or coords[0]) == "rotation":
                self.p.add(entry + ("coordinate",), f"joint '{jn}': a quaternion rotation has no scalar error for "
                           "a PD law (use Revolute/Universal joints or Euler angles)")
                ok = False
                continue
            target = t["target"]
            if not _is_num(target):
                target = self.profile(entry + ("target",), target, None)
                if target is None:
                    ok = False
                    continue
            try:
                laws.append(JointPD(jn, target, lv["kp"], lv["kd"], coordinate=c,
                                    **{f: lv[f] for f in ("feedforward", "limit") if f in lv}))
            except SceneError as e:
                self.p.add_error(entry, e)
                ok = False
        if not ok:
            return None
        try:
            return Manoeuvre(laws=laws, **{f: vals[f] for f in allowed[:8] if f in vals})
        except SceneError as e:
            msg = str(e)
            km = re.match(r"manoeuvre: laws\[(\d+)\]", msg)
            self.p.add_error(("manoeuvre", "laws", int(km.group(1))) if km else ("manoeuvre",), e)
            return None


def _arg_keys(args, prefix=""):
    if not isinstance(args, dict):
        return [prefix] if prefix else []
    out = []
    for k, v in args.items():
        out += _arg_keys(v, f"{prefix}{k}.") if isinstance(v, dict) else [f"{prefix}{k}"]
    return out


def _entry_maps(doc):
    """``{(kind, name): entry path}`` of the document's bodies, joints and cuts."""
    out = {}
    for key, kind in (("bodies", "body"), ("joints", "joint"), ("cuts", "cut joint")):
        for i, t in enumerate(doc.get(key, []) if isinstance(doc.get(key), list) else []):
            if isinstance(t, dict) and isinstance(t.get("name"), str):
                out.setdefault((kind, t["name"]), (key, i))
                if kind == "cut joint":
                    out.setdefault(("joint", t["name"]), (key, i))
    return out


def _scene_message(msg, doc, problems: _Problems):
    """A message of the scene's validation or compilation in the file's terms: the first body,
    joint or cut it names becomes the entry (and its field, where the message has one)."""
    maps = _entry_maps(doc)
    if msg.startswith(("gravity: ", "manoeuvre: ")):
        path, rest = _split_message(msg)
        entry = (msg.split(":", 1)[0],) + path
        line = problems.locator.line(entry) if problems.locator else None
        return f"{f'line {line}: ' if line else ''}{_path_str(entry)}: {rest}"
    m = re.match(r"^(cut joint|joint|body) '([^']*)'", msg)
    if m and (m.group(1), m.group(2)) in maps:
        entry = maps[(m.group(1), m.group(2))]
        path, rest = _split_message(msg) if msg[m.end():].startswith(": ") else ((), msg)
        if m.group(1) == "cut joint" and path and path[0] in ("position", "orientation"):
            path = ("child_" + path[0],) + path[1:]
        label = f"{m.group(1)} '{m.group(2)}'"
        line = problems.locator.line(entry + path) if problems.locator else None
        return f"{f'line {line}: ' if line else ''}{_path_str(entry + path)} ({label}): {rest}"
    for kind, name in re.findall(r"(cut joint|joint|body) '([^']*)'", msg):
        if (kind, name) in maps:
            entry = maps[(kind, name)]
            line = problems.locator.line(entry) if problems.locator else None
            return f"{f'line {line}: ' if line else ''}{_path_str(entry)} ({kind} '{name}'): {msg}"
    return msg


def _parse(text, problems: _Problems):
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        problems.items.append(f"TOML syntax error: {e}")
        return None


def _load(text, path=None) -> SceneFile:
    problems = _Problems(text)
    doc = _parse(text, problems)
    out = _Reader(doc, problems).read() if doc is not None else None
    if problems.items:
        raise SceneFileError(problems.items, path)
    return out


def loads_scene(text: str) -> SceneFile:
    """Read a scene file from a string: a :class:`SceneFile` ``(scene, manoeuvre)``, both
    validated. Raises :class:`SceneFileError` listing every problem, each naming the line, entry
    and field (``line 12: bodies[1].inertia (body 'arm'): not positive definite ...``)."""
    if not isinstance(text, str):
        raise SceneError(f"loads_scene: expected the file's text (a string), got {type(text).__name__}")
    return _load(text)


def load_scene(path) -> SceneFile:
    """Read the scene file ``path`` (:func:`loads_scene`; messages start with the path)."""
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    return _load(text, path)


def check_scene_file(path) -> list[str]:
    """Every problem of the scene file ``path`` as a list of messages (empty: none), each
    naming the line, entry and field; never raises for a bad file. Besides reading it
    (:func:`load_scene`) this compiles the scene (:func:`flexmb.compile_scene`: flexible-body
    discretisation, layout) and binds the manoeuvre to the model (its controllers,
    :class:`flexmb.control.Controller`; its initial state, :meth:`flexmb.Model.state`; its
    solver name), which runs no JAX computation. Warnings (:class:`flexmb.PhysicsWarning`...)
    are issued as usual, not listed."""
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except (OSError, UnicodeDecodeError) as e:
        return [f"cannot read the file: {e}"]
    problems = _Problems(text)
    doc = _parse(text, problems)
    if doc is None:
        return problems.items
    try:
        f = _load(text)
    except SceneFileError as e:
        return e.problems
    try:
        model = compile_scene(f.scene)
    except SceneError as e:
        return [_scene_message(str(e), doc, problems)]
    m = f.manoeuvre
    if m is None:
        return []
    out = []
    if m.laws:
        try:
            Controller(model, m.laws)
        except SceneError as e:
            km = re.match(r"Controller: law (\d+) \([^)]*\): (.*)$", str(e), re.S)
            entry = ("manoeuvre", "laws", int(km.group(1))) if km else ("manoeuvre", "laws")
            line = problems.locator.line(entry)
            out.append(f"{f'line {line}: ' if line else ''}{_path_str(entry)}: {km.group(2) if km else e}")
    for field in ("q0", "u0"):
        try:
            model.state(**{field[0]: dict(getattr(m, field))})
        except SceneError as e:
            km = re.match(r"state: joint '([^']*)'(?: coordinate '([^']*)')?", str(e))
            entry = ("manoeuvre", field) + ((km.group(1),) if km else ())
            line = problems.locator.line(entry)
            out.append(f"{f'line {line}: ' if line else ''}{_path_str(entry)}: {e}")
    try:
        solver_by_name(m.solver)
    except SceneError as e:
        line = problems.locator.line(("manoeuvre", "solver"))
        out.append(f"{f'line {line}: ' if line else ''}manoeuvre.solver: {_split_message(str(e))[1]}")
    return out
