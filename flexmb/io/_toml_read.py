"""Scene files, reading: the document -> scene and manoeuvre (:class:`_Reader`: every field
checked by its kind, every object validated, every problem collected with its line, entry and
field), :func:`loads_scene`, :func:`load_scene` and :func:`check_scene_file`."""

from __future__ import annotations

import dataclasses
import inspect
import re
import tomllib

import numpy as np

from ..control import PROFILES, Controller, JointPD, Manoeuvre, solver_by_name
from ..model import compile_scene
from ..scene import (
    Body, CentralGravity, Cut, Fixed, Free, General, Joint, NoGravity, Prismatic, Revolute, Scene, SceneError,
    Spherical, UniformGravity, Universal,
)
from ._toml_kinds import (
    BODY_KINDS, BODY_TYPES, EFFECT_FIELDS, FRAME_FIELDS, JOINT_FIELDS, JOINT_KINDS, LAW_KINDS, MANOEUVRE_KINDS,
    TUPLE_FIELDS, BadValue, fields_of, is_num, k_array, k_coord_values, k_number, k_pair, k_str,
)
from ._toml_messages import Problems, describe, path_str, scene_message
from ._toml_types import FORMAT, ArgsProfile, SceneFile, SceneFileError, lookup_arg


class _Reader:
    def __init__(self, doc, problems: Problems):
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
                except BadValue as e:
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
            self.p.add(entry, f"expected an array of tables ([[{path_str(entry)}]]), got {describe(v)}")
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
        names = fields_of(cls)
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
            self.p.add(entry, f"expected a profile table {{profile = \"SmoothStep\", ...}}, got {describe(t)}", label)
            return None
        name = t.get("profile")
        if name not in PROFILES:
            self.p.add(entry + ("profile",), f"{'unknown profile ' + repr(name) if name is not None else 'missing'}"
                       f" (profiles: {', '.join(PROFILES)})", label)
            return None
        cls = PROFILES[name]
        fields = fields_of(cls)
        vals, refs, ok = {}, {}, True
        for k, v in t.items():
            if k == "profile":
                continue
            if k not in fields:
                self.p.add(entry + (k,), f"unknown field; fields of {name} are {', '.join(fields)}", label)
                ok = False
            elif isinstance(v, str) and args is not None:
                try:
                    a = np.asarray(lookup_arg(args, v), float)
                except (KeyError, TypeError, ValueError):
                    self.p.add(entry + (k,), f"names '{v}', which prescribed_args does not have "
                               f"(entries: {', '.join(_arg_keys(args))})", label)
                    ok = False
                    continue
                if a.ndim > 1 or (a.ndim == 1) != (k in TUPLE_FIELDS):
                    self.p.add(entry + (k,), f"names '{v}', of shape {a.shape}; this field takes "
                               + ("a 1-D array" if k in TUPLE_FIELDS else "a number"), label)
                    ok = False
                    continue
                refs[k], vals[k] = v, (a.tolist() if a.ndim else float(a))
            elif isinstance(v, str):
                self.p.add(entry + (k,), f"the string {v!r} names a prescribed_args entry, but there is no "
                           "prescribed_args (here only numbers)", label)
                ok = False
            elif k in TUPLE_FIELDS:
                try:
                    vals[k] = k_pair(v)
                except BadValue as e:
                    self.p.add(entry + (k,), str(e), label)
                    ok = False
            else:
                try:
                    vals[k] = k_number(v)
                except BadValue as e:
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
        allowed = (["name", "type", "parent", "child"] + list(FRAME_FIELDS) + list(JOINT_FIELDS[kind])
                   + list(EFFECT_FIELDS))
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
            self.p.add(entry + ("prescribed",), f"expected a table {{coordinate = profile}}, got {describe(pv)}",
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
        if is_num(v):
            return v
        if isinstance(v, list):
            try:
                return k_array(v)
            except BadValue as e:
                self.p.add(entry, str(e), label)
                return None
        if not isinstance(v, dict):
            self.p.add(entry, f"expected numbers, arrays or tables of them, got {describe(v)}", label)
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
            self.p.add(("gravity",), f"expected a table [gravity], got {describe(g)}")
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
                self.p.add(entry + ("name",), f"duplicate joint name '{j.name}' (also {path_str(seen[j.name])})")
            seen.setdefault(j.name, entry)
            for f in ("parent", "child"):
                b = getattr(j, f)
                if b is not None and b not in first:
                    self.p.add(entry + (f,), f"unknown body '{b}' (bodies: {listed})", label)
            if what == "joint" and j.child in first:
                if j.child in child_of:
                    self.p.add(entry + ("child",), f"body '{j.child}' is already the child of "
                               f"{path_str(child_of[j.child])}: close a loop with a [[cuts]] entry", label)
                child_of.setdefault(j.child, entry)
        for i, n in enumerate(bnames):
            if n not in child_of and first[n] == i:
                self.p.add(("bodies", i), "no joint has this body as its child: attach it with a [[joints]] entry "
                           "(no parent: the inertial frame)", f"body '{n}'")
        return len(self.p.items) == before

    def scene_message(self, msg):
        """A scene-level validation message, pointed at the entry it names first."""
        return scene_message(msg, self.doc, self.p)

    def manoeuvre(self, scene):
        m = self.doc["manoeuvre"]
        if not isinstance(m, dict):
            self.p.add(("manoeuvre",), f"expected a table [manoeuvre], got {describe(m)}")
            return None
        allowed = ["description", "t1", "n_save", "rtol", "atol", "solver", "q0", "u0", "laws"]
        vals, ok = self.typed(("manoeuvre",), m, MANOEUVRE_KINDS, allowed, [], None, "the manoeuvre")
        if "solver" in vals:
            try:
                solver_by_name(vals["solver"])
            except SceneError as e:  # "manoeuvre: field 'solver': unknown Diffrax solver ..."
                self.p.add_error(("manoeuvre",), e)
                ok = False
        joints = {j.name: j for j in scene.joints}
        flexible = {b.name for b in scene.bodies if not isinstance(b, Body)}
        for f in ("q0", "u0"):
            v = vals.get(f, {})
            if not isinstance(v, dict):
                self.p.add(("manoeuvre", f), f"expected a table {{joint = {{coordinate = value}}}}, got {describe(v)}")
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
                except BadValue as e:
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
            if not is_num(target):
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



def _parse(text, problems: Problems):
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        problems.items.append(f"TOML syntax error: {e}")
        return None


def _load(text, path=None) -> SceneFile:
    problems = Problems(text)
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
    :class:`flexmb.control.Controller`; its initial state, :meth:`flexmb.Model.state`), which
    runs no JAX computation (the solver name is checked on reading). Warnings (:class:`flexmb.PhysicsWarning`...)
    are issued as usual, not listed."""
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except (OSError, UnicodeDecodeError) as e:
        return [f"cannot read the file: {e}"]
    problems = Problems(text)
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
        return [scene_message(str(e), doc, problems)]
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
            out.append(f"{f'line {line}: ' if line else ''}{path_str(entry)}: {km.group(2) if km else e}")
    for field in ("q0", "u0"):
        try:
            model.state(**{field[0]: dict(getattr(m, field))})
        except SceneError as e:
            km = re.match(r"state: joint '([^']*)'(?: coordinate '([^']*)')?", str(e))
            entry = ("manoeuvre", field) + ((km.group(1),) if km else ())
            line = problems.locator.line(entry)
            out.append(f"{f'line {line}: ' if line else ''}{path_str(entry)}: {e}")
    return out
