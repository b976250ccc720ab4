"""Scene files, writing (format: :mod:`._toml_types`): Python objects -> a document (dicts of
TOML-ready data, ``_Table`` for what is written as its own ``[table]``), then a small TOML
emitter that writes every number with ``repr`` (so that the file reads back bit for bit);
:func:`dumps_scene` and :func:`save_scene`."""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tempfile
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..control import PROFILES, Hold, Manoeuvre, Profile
from ..scene import (
    Beam, Body, CentralGravity, Cut, Fixed, Free, General, Joint, ModalBody, NoGravity, Plate, Prismatic, Revolute,
    Scene, SceneError, Spherical, Tether, UniformGravity, Universal,
)
from ._toml_types import FORMAT, ArgsProfile

_FUNCTION_HINT = "a Python function cannot be written to a scene file"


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


def _umask() -> int:
    """The process's umask (read by setting it, then setting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def save_scene(path, scene: Scene, manoeuvre: Manoeuvre | None = None) -> None:
    """Write ``scene`` (and ``manoeuvre``) to the scene file ``path`` (UTF-8 TOML,
    :func:`dumps_scene`); the file is replaced whole (written beside it, then renamed), with the
    mode of a newly created file (``0o666`` less the umask)."""
    text = dumps_scene(scene, manoeuvre)
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".scene-", suffix=".toml", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates the file 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise

