"""Scene files (flexmb.io._toml_*): Scene -> TOML -> Scene is exact (field by field, arrays bit for
bit) and compiles to the same model; bad files are refused with messages that name the line,
the entry and the field; the examples of docs/scene_files.md load; flexmb/data/mrms.toml is the
file of scenes.mrms() and scenes.mrms_manoeuvre(). No JAX compile: compile_scene and the
controller binding only build arrays."""

import dataclasses
import os
import pathlib
import re
import stat
import tomllib
from collections.abc import Mapping

import equinox as eqx
import jax
import numpy as np
import pytest

import flexmb as fm
from flexmb import io, scenes
from flexmb.control import JointPD, Manoeuvre, Sine, SmoothStep, Waypoints

ROOT = pathlib.Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------------------------
# field-by-field comparison
# --------------------------------------------------------------------------------------------


def same(a, b, path="scene"):
    """Assert ``a`` and ``b`` equal field by field (dataclasses and equinox modules by type and
    fields, mappings by keys in order, numbers and arrays exactly), naming the first difference."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), f"{path}: {type(a).__name__} != {type(b).__name__}"
        for f in dataclasses.fields(a):
            same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
        return
    if isinstance(a, Mapping) or isinstance(b, Mapping):
        assert isinstance(a, Mapping) and isinstance(b, Mapping), f"{path}: {a!r} vs {b!r}"
        assert list(a) == list(b), f"{path}: keys {list(a)} != {list(b)}"
        for k in a:
            same(a[k], b[k], f"{path}.{k}")
        return
    if a is None or b is None or isinstance(a, (str, bool)) or isinstance(b, (str, bool)):
        assert a == b and type(a) is type(b), f"{path}: {a!r} != {b!r}"
        return
    assert not callable(a) and not callable(b), f"{path}: a function ({a!r}, {b!r})"
    try:
        x, y = np.asarray(a, float), np.asarray(b, float)
    except (TypeError, ValueError):  # a sequence of names, flags, objects: entry by entry
        assert isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and len(a) == len(b), \
            f"{path}: {a!r} != {b!r}"
        for i, (x, y) in enumerate(zip(a, b)):
            same(x, y, f"{path}[{i}]")
        return
    if isinstance(a, (list, tuple)) and any(isinstance(v, bool) for v in a):  # flags: as booleans
        assert [type(v) for v in a] == [type(v) for v in b], f"{path}: {a!r} != {b!r}"
    assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True), f"{path}: {a!r} != {b!r}"


def same_model(m1, m2):
    """The compiled models agree: every array leaf exactly, and the static topology (arrays,
    names, layout; prescribed profiles by equality; other functions, e.g. a flexible body's
    shape_at, are bound methods of equal data and skipped)."""
    l1, l2 = jax.tree_util.tree_leaves(m1), jax.tree_util.tree_leaves(m2)
    assert len(l1) == len(l2)
    for x, y in zip(l1, l2):
        assert x.shape == y.shape and x.dtype == y.dtype and np.array_equal(np.asarray(x), np.asarray(y))

    def walk(a, b, path):
        if isinstance(a, eqx.Module) and callable(a):
            assert a == b, path
        elif dataclasses.is_dataclass(a) and not isinstance(a, type):
            assert type(a) is type(b), path
            for f in dataclasses.fields(a):
                walk(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
        elif isinstance(a, Mapping):
            assert list(a) == list(b), path
            for k in a:
                walk(a[k], b[k], f"{path}[{k!r}]")
        elif isinstance(a, (list, tuple)):
            assert len(a) == len(b), path
            for i, (x, y) in enumerate(zip(a, b)):
                walk(x, y, f"{path}[{i}]")
        elif isinstance(a, np.ndarray):
            assert np.array_equal(a, b), path
        elif callable(a):
            assert callable(b), path
        else:
            assert a == b, f"{path}: {a!r} != {b!r}"

    walk(m1.topo, m2.topo, "topo")


def round_trip(scene, manoeuvre=None):
    text = io.dumps_scene(scene, manoeuvre)
    f = io.loads_scene(text)
    same(scene, f.scene)
    if manoeuvre is None:
        assert f.manoeuvre is None
    else:
        same(manoeuvre, f.manoeuvre, "manoeuvre")
    assert io.dumps_scene(f.scene, f.manoeuvre) == text  # and it writes the same file again
    return f, text


# --------------------------------------------------------------------------------------------
# scenes with every kind of entry
# --------------------------------------------------------------------------------------------


def plate_scene():
    plate = fm.Plate("panel", 1.2, 0.8, 0.004, modes_x=3, modes_y=2, membrane_x=1, membrane_y=1,
                     damping_ratio=0.01, points={"corner": (1.2, 0.4)}, quadrature=10)
    hub = fm.Body("hub", 20.0, inertia=2.0)
    joints = [fm.Free("base", "hub", euler=True), fm.Fixed("mount", "hub", "panel", position=(0.3, 0.0, 0.0))]
    return fm.Scene([hub, plate], joints, fm.UniformGravity((0.0, 0.0, -1.62)))


def modal_scene():
    rng = np.random.default_rng(3)
    Q, n = 6, 2
    pos = np.column_stack([np.linspace(0.0, 1.0, Q), rng.normal(size=Q) * 0.1, rng.normal(size=Q) * 0.1])
    shapes = rng.normal(size=(Q, 3, n)) * 0.1
    K = np.diag([40.0, 300.0])
    body = fm.ModalBody("fem", pos, rng.uniform(0.5, 1.0, Q), shapes, K, rotation_shapes=rng.normal(size=(Q, 3, n)),
                        mode_names=("first", "second"), rayleigh=(0.01, 0.002), points={"end": pos[-1]})
    tip = fm.Body("tip", 0.2, com=(0.01, 0.0, 0.0), inertia=np.diag([1e-4, 2e-4, 2e-4]))
    tether = fm.Tether("line", 3.0, E=1e9, A=1e-6, bending_y=2, bending_z=1, axial=2, boundary="fixed-fixed",
                       damping_ratio=(0.01, 0.02, 0.0, 0.0, 0.03))
    joints = [fm.Revolute("pin", None, "fem", (0.0, 1.0, 0.0), rest=0.1, stiffness=2.0),
              fm.Spherical("ball", "fem", "tip", position=pos[-1], rest=[0.9, 0.1, 0.0, 0.0], stiffness=0.5),
              fm.Joint("slide", "tip", "line", free=(True, False, True, False, False, False),
                       names=("u", None, "w", None, None, None), trans_axes=scenes.random_rotation(rng),
                       kind="custom", damping={"u": 0.1})]
    return fm.Scene([body, tip, tether], joints, fm.CentralGravity(1e3, center=(0.0, 0.0, -100.0)))


def prescribed_scene():
    """A SmoothStep hub, a Waypoints slider with prescribed_args (ArgsProfile), a Sine general joint."""
    bodies = [fm.Body("hub", 2.0, inertia=np.diag([1.0, 1.2, 0.8])),
              fm.Body("carriage", 1.0, com=(0.1, 0.0, 0.0), inertia=0.01),
              fm.Body("arm", 0.5, com=(0.2, 0.0, 0.0), inertia=np.diag([0.001, 0.01, 0.01]))]
    drive = fm.Revolute("drive", None, "hub", (0.0, 0.0, 1.0), prescribed={"angle": SmoothStep(0.0, 1.5, 0.5, 2.5)})
    slide = fm.Prismatic("slide", "hub", "carriage", (1.0, 0.0, 0.0), position=(0.2, 0.0, 0.0),
                         prescribed={"disp": io.ArgsProfile(Waypoints([0.0, 1.0, 2.0], [0.0, 0.3, 0.1]),
                                                            values="stroke.values")},
                         prescribed_args={"stroke": {"values": np.array([0.0, 0.3, 0.1])}, "unused": 2.0})
    wobble = fm.General("wobble", "carriage", "arm", translations="", rotations="yz",
                        prescribed={"ry": io.ArgsProfile(Sine(0.1, 2.0, t1=3.0), amplitude="amp", frequency="f"),
                                    "rz": io.ArgsProfile(SmoothStep(0.0, 0.2, 0.0, 1.0))},
                        prescribed_args={"amp": 0.1, "f": 2.0})
    return fm.Scene(bodies, [drive, slide, wobble], fm.NoGravity())


def test_mrms_with_its_manoeuvre_round_trips_and_compiles_to_the_same_model():
    scene, man = scenes.mrms(), scenes.mrms_manoeuvre()
    f, text = round_trip(scene, man)
    assert "[[manoeuvre.laws]]" in text and 'type = "central"' in text
    m1, m2 = fm.compile_scene(scene), fm.compile_scene(f.scene)
    same_model(m1, m2)
    c = fm.control.Controller(m2, f.manoeuvre.laws)
    assert c.q_index == fm.control.Controller(m1, man.laws).q_index
    s1, s2 = man.state(m1), f.manoeuvre.state(m2)
    assert np.array_equal(s1.q, s2.q) and np.array_equal(s1.u, s2.u)


def test_random_tree_with_every_joint_type_round_trips():
    scene = scenes.random_tree(12, seed=5)
    assert {j.kind for j in scene.joints} == set(scenes.JOINT_TYPES)
    _, text = round_trip(scene)
    assert all(f'type = "{k}"' in text for k in scenes.JOINT_TYPES)
    same_model(fm.compile_scene(scene), fm.compile_scene(io.loads_scene(text).scene))
    for seed in (1, 2, 3):  # more draws of axes, frames and springs
        round_trip(scenes.random_tree(12, seed=seed, topology="binary"))


def test_four_bar_cuts_round_trip():
    for cut in ("planar", "revolute"):
        scene = scenes.four_bar(cut=cut, baumgarte=(3.0, 4.5))
        f, text = round_trip(scene)
        assert "[[cuts]]" in text and "child_position = [2.5, 0.0, 0.0]" in text
        same_model(fm.compile_scene(scene), fm.compile_scene(f.scene))


def test_flexible_scenes_round_trip():
    for scene in (scenes.appendage(), scenes.beam_chain(), plate_scene(), modal_scene()):
        f, _ = round_trip(scene)
        same_model(fm.compile_scene(scene), fm.compile_scene(f.scene))


def test_prescribed_profiles_and_prescribed_args_round_trip():
    scene = prescribed_scene()
    f, text = round_trip(scene)
    assert 'values = "stroke.values"' in text and 'amplitude = "amp"' in text
    m1, m2 = fm.compile_scene(scene), fm.compile_scene(f.scene)
    same_model(m1, m2)
    assert set(m2.prescribed_args) == {"slide", "wobble"}
    # the ArgsProfile reads its numbers from the args (here as NumPy: no JAX compile)
    fn = f.scene.joints[2].prescribed["ry"]
    assert float(fn(0.1, {"amp": 0.3, "f": 2.0})) == pytest.approx(0.3 * np.sin(2 * np.pi * 2.0 * 0.1))
    disp = f.scene.joints[1].prescribed["disp"]
    assert float(disp(1.0, {"stroke": {"values": np.array([0.0, 0.7, 0.1])}, "unused": 0.0})) == pytest.approx(0.7)
    # traced args (as the model passes them): one tiny compile, value and rate in closed form
    value, rate = jax.jit(lambda t, a: jax.jvp(lambda s: fn(s, a), (t,), (1.0,)))(0.1, {"amp": 0.3, "f": 2.0})
    w = 2 * np.pi * 2.0
    assert float(value) == pytest.approx(0.3 * np.sin(w * 0.1))
    assert float(rate) == pytest.approx(0.3 * w * np.cos(w * 0.1))


def test_manoeuvre_fields_round_trip():
    man = Manoeuvre(laws=[JointPD("pin", Sine(0.2, 0.5), 3.0, 1.0, feedforward=0.5, limit=7.0),
                          JointPD("slide", Waypoints([0, 1, 3], [0.0, 0.2, -0.1]), 1.0, 0.0, coordinate="w")],
                    q0={"pin": {"angle": 0.3}, "ball": {"rotation": [0.8, 0.0, 0.6, 0.0]}, "fem": {"first": 0.01}},
                    u0={"ball": {"rotation": np.array([0.0, 0.1, -0.2])}}, t1=2.5, n_save=11, rtol=1e-6,
                    atol=1e-9, solver="Kvaerno5", description='a "quoted" line\twith a tab')
    f, text = round_trip(modal_scene(), man)
    assert "limit = 7.0" in text and 'solver = "Kvaerno5"' in text
    m = fm.compile_scene(f.scene)
    fm.control.Controller(m, f.manoeuvre.laws)
    f.manoeuvre.state(m)


def test_odd_numbers_and_names_round_trip():
    """Numbers that need TOML's special forms and names that need quoted keys."""
    body = fm.Body("odd name", 1e-300 * 1e300, com=(-0.0, 5e-324, 0.1),
                   points={"a.b": (0.1, 0.2, 0.30000000000000004), 'quote"d': (1.0, 2.0, 3.0)})
    j = fm.Revolute("hinge \\ 1", None, "odd name", (1e-7, 0.0, 1.0))
    scene = fm.Scene([body], [j])
    man = Manoeuvre(laws=[JointPD("hinge \\ 1", Sine(1.0, 0.5, t1=np.inf), 1.0, 0.1)], t1=1.0)
    _, text = round_trip(scene, man)
    assert "t1 = inf" in text


def test_save_scene_and_load_scene_files(tmp_path):
    p = tmp_path / "s.toml"
    io.save_scene(p, scenes.four_bar(), None)
    f = io.load_scene(p)
    same(scenes.four_bar(), f.scene)
    assert io.check_scene_file(p) == []
    assert f.manoeuvre is None and isinstance(f, io.SceneFile)


@pytest.mark.skipif(os.name != "posix", reason="file modes and the umask are POSIX")
def test_save_scene_gives_the_file_the_mode_of_the_umask(tmp_path):
    p = tmp_path / "s.toml"
    old = os.umask(0o022)
    try:
        io.save_scene(p, scenes.four_bar(), None)
        assert stat.S_IMODE(p.stat().st_mode) == 0o644  # group and others may read it
        os.umask(0o077)
        io.save_scene(p, scenes.four_bar(), None)  # replacing it
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
    finally:
        os.umask(old)
    assert [q.name for q in tmp_path.iterdir()] == ["s.toml"]  # no temporary file left


# --------------------------------------------------------------------------------------------
# what cannot be written
# --------------------------------------------------------------------------------------------


def test_python_functions_are_refused_with_the_entry_and_field():
    scene = scenes.four_bar(crank_speed=1.0)  # a lambda as prescribed motion
    with pytest.raises(fm.SceneError, match=r"joints\[0\]\.prescribed\.angle: a Python function cannot be written"
                                            r".*SmoothStep"):
        io.dumps_scene(scene)
    beam = fm.Beam("taper", 1.0, A=lambda x: 1e-4 * (1 - 0.5 * x))
    with pytest.raises(fm.SceneError, match=r"bodies\[0\]\.A: a Python function cannot be written"):
        io.dumps_scene(fm.Scene([beam], [fm.Revolute("j", None, "taper")]))
    man = Manoeuvre(solver=fm.control.solver_by_name("Tsit5"))
    with pytest.raises(fm.SceneError, match=r"manoeuvre\.solver: a solver instance"):
        io.dumps_scene(scenes.four_bar(), man)
    args = fm.Revolute("j", None, "b", prescribed={"angle": io.ArgsProfile(SmoothStep(0, 1, 0, 1), end="e")},
                       prescribed_args={"e": [1.0, 2.0]})
    with pytest.raises(fm.SceneError, match=r"joints\[0\]\.prescribed_args\.e: a Python list"):
        io.dumps_scene(fm.Scene([fm.Body("b", 1.0)], [args]))


# --------------------------------------------------------------------------------------------
# bad files: every message names the entry and the field
# --------------------------------------------------------------------------------------------

GOOD = '''format = 1

[gravity]
type = "uniform"
g = [0.0, 0.0, -9.81]

[[bodies]]
name = "base"
mass = 2.0
inertia = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]

[[bodies]]
name = "arm"
mass = 1.0
com = [0.5, 0.0, 0.0]
inertia = [[0.01, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]]

[[bodies]]
type = "beam"
name = "boom"
length = 1.0
bending_y = 2

[[joints]]
name = "shoulder"
type = "revolute"
child = "base"
axis = [0.0, 0.0, 1.0]
stiffness = { angle = 2.0 }

[[joints]]
name = "elbow"
type = "revolute"
parent = "base"
child = "arm"
axis = [0.0, 1.0, 0.0]
position = [0.2, 0.0, 0.0]

[joints.prescribed]
angle = { profile = "SmoothStep", start = 0.0, end = 1.0, t0 = 0.0, t1 = 2.0 }

[[joints]]
name = "clamp"
type = "fixed"
parent = "arm"
child = "boom"

[[cuts]]
name = "pin"
type = "revolute"
parent = "boom"
child = "base"
axis = [0.0, 0.0, 1.0]
position = [1.0, 0.0, 0.0]
baumgarte = [10.0, 10.0]

[manoeuvre]
t1 = 2.0

[manoeuvre.q0]
shoulder = { angle = 0.1 }

[[manoeuvre.laws]]
joint = "shoulder"
target = 0.5
kp = 10.0
kd = 1.0
'''


def problems(text):
    with pytest.raises(io.SceneFileError) as e:
        io.loads_scene(text)
    assert str(e.value) == "\n".join(e.value.problems)
    return e.value.problems


def line_of(text, pattern, after=None):
    lines = text.splitlines()
    start = 0 if after is None else next(i for i, s in enumerate(lines) if after in s)
    return next(i for i in range(start, len(lines)) if re.search(pattern, lines[i])) + 1


def edit(old, new, text=GOOD):
    assert old in text
    return text.replace(old, new, 1)


def test_the_good_file_loads_and_checks(tmp_path):
    f = io.loads_scene(GOOD)
    assert [b.name for b in f.scene.bodies] == ["base", "arm", "boom"] and f.scene.cuts[0].name == "pin"
    p = tmp_path / "good.toml"
    p.write_text(GOOD)
    assert io.check_scene_file(p) == []


def test_toml_syntax_error_gives_the_line():
    (msg,) = problems(edit('mass = 1.0', 'mass = 1.0 kg'))
    assert msg.startswith("TOML syntax error") and f"line {line_of(GOOD, 'mass = 1.0')}" in msg


def test_unknown_field_lists_the_fields():
    text = edit('mass = 2.0', 'masss = 2.0')
    msgs = problems(text)
    assert msgs[0] == (f"line {line_of(text, 'masss')}: bodies[0].masss (body 'base'): unknown field; fields of a "
                       "rigid body are type, name, mass, com, inertia, points")
    assert any("bodies[0].mass (body 'base'): missing" in m for m in msgs)


def test_wrong_types_name_the_field():
    msgs = problems(edit('bending_y = 2', 'bending_y = 2.5', edit('mass = 1.0', 'mass = "1 kg"')))
    assert msgs[0].endswith("bodies[1].mass (body 'arm'): expected a number, got the string '1 kg'")
    assert msgs[1].endswith("bodies[2].bending_y (body 'boom'): expected an integer, got float 2.5")


def test_inertia_not_positive_definite_names_the_body_entry():
    text = edit('[[0.01, 0.0, 0.0], [0.0, 0.1, 0.0]', '[[-0.01, 0.0, 0.0], [0.0, 0.1, 0.0]')
    (msg,) = problems(text)
    line = line_of(text, "inertia", after='name = "arm"')
    assert msg.startswith(f"line {line}: bodies[1].inertia (body 'arm'): not positive definite (principal moments [")


def test_unknown_parent_lists_the_bodies():
    text = edit('parent = "base"', 'parent = "bse"')
    (msg,) = problems(text)
    assert msg == (f"line {line_of(text, 'bse')}: joints[1].parent (joint 'elbow'): unknown body 'bse' "
                   "(bodies: base, arm, boom)")


def test_unknown_joint_type_and_body_type():
    msgs = problems(edit('type = "fixed"', 'type = "weld"', edit('type = "beam"', 'type = "bem"')))
    assert "bodies[2].type (body 'boom'): unknown body type 'bem' (types: body, beam, tether, plate, modal)" in msgs[0]
    assert "joints[2].type (joint 'clamp'): unknown joint type 'weld' (types: fixed, revolute" in msgs[1]


def test_joint_field_errors_name_the_coordinate():
    text = edit("stiffness = { angle = 2.0 }", "stiffness = { angle = -2.0 }")
    (msg,) = problems(text)
    assert f"line {line_of(text, 'stiffness')}: joints[0].stiffness.angle (joint 'shoulder'): negative (-2.0)" in msg
    (msg,) = problems(edit("stiffness = { angle = 2.0 }", "damping = { angel = 2.0 }"))
    assert "joints[0].damping (joint 'shoulder'): names coordinate 'angel', but the joint's coordinates are ['angle']" \
        in msg
    (msg,) = problems(edit("axis = [0.0, 1.0, 0.0]", "axis = [0.0, 0.0, 0.0]"))
    assert "joints[1].axis (joint 'elbow'): has zero length" in msg


def test_profile_errors_name_the_profile_field():
    text = edit("t0 = 0.0, t1 = 2.0 }", "t0 = 3.0, t1 = 2.0 }")
    (msg,) = problems(text)
    assert msg.startswith(f"line {line_of(text, 'profile =')}: joints[1].prescribed.angle.t1 (joint 'elbow'): "
                          "(2.0) must be after field 't0' (3.0)")
    (msg,) = problems(edit('profile = "SmoothStep"', 'profile = "Smooth"'))
    assert "joints[1].prescribed.angle.profile (joint 'elbow'): unknown profile 'Smooth' (profiles: Hold, " in msg
    (msg,) = problems(edit("end = 1.0", 'end = "stroke"'))
    assert "joints[1].prescribed.angle.end (joint 'elbow'): the string 'stroke' names a prescribed_args entry, " \
           "but there is no prescribed_args" in msg
    (msg,) = problems(edit("end = 1.0", 'end = "strok"', edit("[joints.prescribed]",
                                                              "[joints.prescribed_args]\nstroke = 1.0\n\n"
                                                              "[joints.prescribed]")))
    assert "joints[1].prescribed.angle.end (joint 'elbow'): names 'strok', which prescribed_args does not have " \
           "(entries: stroke)" in msg


def test_beam_field_errors():
    (msg,) = problems(edit("bending_y = 2", 'bending_y = 2\nboundary = "clamped"'))
    assert "bodies[2].boundary (body 'boom'): must be one of" in msg
    (msg,) = problems(edit("length = 1.0", "length = -1.0"))
    assert "bodies[2].length (body 'boom'): must be positive, got -1.0" in msg


def test_cut_errors_use_the_file_field_names():
    text = edit("baumgarte = [10.0, 10.0]", "baumgarte = [10.0, -1.0]")
    (msg,) = problems(text)
    assert msg.startswith(f"line {line_of(text, 'baumgarte')}: cuts[0].baumgarte (cut joint 'pin'): must be "
                          "non-negative")
    (msg,) = problems(edit("baumgarte = [10.0, 10.0]", "child_orientation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], "
                                                       "[0.0, 0.0, 2.0]]"))
    assert "cuts[0].child_orientation (cut joint 'pin'): not a rotation matrix" in msg
    (msg,) = problems(edit('parent = "boom"\nchild = "base"', 'parent = "boom"\nchild = "bas"'))
    assert "cuts[0].child (cut joint 'pin'): unknown body 'bas'" in msg


def test_tree_errors_name_the_entries():
    msgs = problems(edit('name = "arm"', 'name = "base"'))
    assert msgs[0].endswith("bodies[1].name: duplicate body name 'base' (also bodies[0])")
    text = edit('child = "boom"\n', 'child = "arm"\n')
    msgs = problems(text)
    line = line_of(text, 'child = "arm"', after='name = "clamp"')
    assert msgs[0] == (f"line {line}: joints[2].child (joint "
                       "'clamp'): body 'arm' is already the child of joints[1]: close a loop with a [[cuts]] entry")
    assert msgs[1] == (f"line {line_of(text, 'type = .beam.') - 1}: bodies[2] (body 'boom'): no joint has this body as "
                       "its child: attach it with a [[joints]] entry (no parent: the inertial frame)")


def test_scene_validation_messages_point_at_the_entry():
    """A check only the scene's own validation makes (a free rotation that meets no inertia)."""
    text = """[[bodies]]
name = "dot"
mass = 1.0
inertia = [[1e-30, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]

[[joints]]
name = "ball"
type = "spherical"
child = "dot"
"""
    (msg,) = problems(text)
    assert msg.startswith("line 6: joints[0] (joint 'ball'): body 'dot' (which carries no other body) has no inertia "
                          "resisting")


def test_manoeuvre_errors():
    (msg,) = problems(edit('joint = "shoulder"\ntarget', 'joint = "shouldr"\ntarget'))
    assert msg.endswith("manoeuvre.laws[0].joint: unknown joint 'shouldr' (joints: shoulder, elbow, clamp)")
    (msg,) = problems(edit('joint = "shoulder"\ntarget', 'joint = "elbow"\ntarget'))
    assert "manoeuvre.laws[0].coordinate: missing; joint 'elbow' has the free coordinates []" in msg
    (msg,) = problems(edit("shoulder = { angle = 0.1 }", "shoulder = { angl = 0.1 }"))
    assert "manoeuvre.q0.shoulder.angl: not a free coordinate of the joint (free: angle)" in msg
    (msg,) = problems(edit("t1 = 2.0\n", "t1 = -2.0\n"))
    assert "manoeuvre.t1: must be > 0, got -2.0" in msg
    (msg,) = problems(edit("kp = 10.0", "kp = -10.0"))
    assert "manoeuvre.laws[0]: gains must be >= 0" in msg


def test_unknown_solver_is_refused_on_reading_with_its_line():
    text = edit("t1 = 2.0\n", 't1 = 2.0\nsolver = "Tsit6"\n')
    (msg,) = problems(text)
    assert msg.startswith(f"line {line_of(text, 'Tsit6')}: manoeuvre.solver: unknown Diffrax solver 'Tsit6'")
    assert io.loads_scene(edit("t1 = 2.0\n", 't1 = 2.0\nsolver = "Dopri8"\n')).manoeuvre.solver == "Dopri8"
    assert io.loads_scene(edit("t1 = 2.0\n", 't1 = 2.0\nsolver = "auto"\n')).manoeuvre.solver == "auto"


def test_gravity_and_format_errors():
    (msg,) = problems(edit('type = "uniform"', 'type = "lunar"'))
    assert "gravity.type: unknown gravity 'lunar' (types: none, uniform, central)" in msg
    (msg,) = problems(edit("g = [0.0, 0.0, -9.81]", "g = [0.0, -9.81]"))
    assert "gravity.g: expected shape (3,), got (2,)" in msg
    (msg,) = problems(edit("format = 1", "format = 2"))
    assert "format: this flexmb reads format 1, the file says 2" in msg
    (msg,) = problems(edit("format = 1", "format = 1\nunits = \"SI\""))
    assert msg == "line 2: units: unknown table; a scene file has format, gravity, bodies, joints, cuts, manoeuvre"


def test_every_problem_is_reported_at_once():
    text = edit('mass = 2.0', 'mass = -2.0', edit('mass = 1.0', 'mass = "1"', edit('type = "fixed"', 'type = "x"')))
    msgs = problems(text)
    assert len(msgs) == 3
    assert msgs[0].startswith(f"line {line_of(text, 'mass = -2.0')}: bodies[0].mass (body 'base'): must be positive")


def test_check_scene_file_reports_compile_and_controller_errors(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(edit("bending_y = 2", "bending_y = 2\ndamping_ratio = [0.1, 0.2, 0.3]"))
    (msg,) = io.check_scene_file(p)
    assert msg.startswith(f"line {line_of(p.read_text(), 'damping_ratio')}: bodies[2].damping_ratio (body 'boom'): "
                          "must be one non-negative number or one per mode")
    p.write_text(edit("shoulder = { angle = 0.1 }", "boom = { bend_y9 = 0.1 }"))
    (msg,) = io.check_scene_file(p)
    assert msg.startswith(f"line {line_of(p.read_text(), 'bend_y9')}: manoeuvre.q0.boom: ")
    assert "bend_y9" in msg
    p.write_text(edit("t1 = 2.0\n", 't1 = 2.0\nsolver = "Tsit6"\n'))
    (msg,) = io.check_scene_file(p)
    assert msg.startswith(f"line {line_of(p.read_text(), 'Tsit6')}: manoeuvre.solver: unknown Diffrax solver 'Tsit6'")
    p.write_text("[[bodies]\n")
    (msg,) = io.check_scene_file(p)
    assert msg.startswith("TOML syntax error") and "line 1" in msg
    assert io.check_scene_file(tmp_path / "missing.toml")[0].startswith("cannot read the file")


def test_load_scene_messages_start_with_the_path(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(edit('mass = 2.0', 'masss = 2.0'))
    with pytest.raises(fm.SceneError, match=re.escape(f"{p}: line ")):
        io.load_scene(p)


# --------------------------------------------------------------------------------------------
# the docs' examples and the shipped MRMS file
# --------------------------------------------------------------------------------------------


def test_the_examples_in_docs_scene_files_load():
    doc = (ROOT / "docs" / "scene_files.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", doc, re.S)
    assert len(blocks) >= 2
    loaded = 0
    for block in blocks:
        try:
            doc_ = tomllib.loads(block)
        except tomllib.TOMLDecodeError as e:
            raise AssertionError(f"docs/scene_files.md example does not parse: {e}\n{block}") from None
        if "bodies" not in doc_:
            continue  # a fragment (one table shown alone)
        f = io.loads_scene(block)
        model = fm.compile_scene(f.scene)
        if f.manoeuvre is not None:
            f.manoeuvre.state(model)
            if f.manoeuvre.laws:
                fm.control.Controller(model, f.manoeuvre.laws)
        loaded += 1
    assert loaded >= 2


def test_shipped_mrms_file_is_the_python_scene():
    path = ROOT / "flexmb" / "data" / "mrms.toml"
    f = io.load_scene(path)
    same(scenes.mrms(), f.scene)
    same(scenes.mrms_manoeuvre(), f.manoeuvre, "manoeuvre")
    assert path.read_text() == io.dumps_scene(scenes.mrms(), scenes.mrms_manoeuvre()), \
        "flexmb/data/mrms.toml is stale: rewrite it with io.save_scene(path, scenes.mrms(), scenes.mrms_manoeuvre())"
