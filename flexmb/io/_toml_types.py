"""Scene files, the format and its public types: a :class:`flexmb.Scene` and, optionally, a
:class:`flexmb.control.Manoeuvre` as TOML (docs/scene_files.md has the format by example and
every table and field).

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

The pieces: this module (the format's version and public types), :mod:`._toml_write` (documents
and the emitter), :mod:`._toml_kinds` (field kinds), :mod:`._toml_messages` (lines, entries and
messages), :mod:`._toml_read` (the reader, :func:`load_scene`, :func:`check_scene_file`).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import equinox as eqx

from ..control import Manoeuvre, Profile
from ..scene import Scene, SceneError

#: the version of the scene-file format this module writes (and the only one it reads)
FORMAT = 1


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
        values = tuple(lookup_arg(args, key) for _, key in self.refs)
        p = eqx.tree_at(lambda p: tuple(getattr(p, f) for f, _ in self.refs), self.profile, values)
        return p(t)


def lookup_arg(args, key):
    """``args["a"]["b"]`` for ``key = "a.b"`` (KeyError / TypeError if absent)."""
    for part in key.split("."):
        args = args[part]
    return args

