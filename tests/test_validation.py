"""Input validation of the scene description, the compiled model's state builders and loads.

Every test checks that a :class:`flexmb.SceneError` is raised and that its message names the
offending body, joint or field.
"""

from __future__ import annotations

import math
import re

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

import flexmb as fm  # noqa: E402
from flexmb import scenes  # noqa: E402
from flexmb.scenes import random_rotation  # noqa: E402

NAN, INF = math.nan, math.inf
NONFINITE = pytest.mark.parametrize("bad", [NAN, INF, -INF], ids=["nan", "inf", "-inf"])


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def body(name, mass=1.0, **kw):
    return fm.Body(name, mass, **kw)


def compile_(bodies, joints, gravity=None):
    return fm.compile_scene(fm.Scene(bodies, joints, gravity or fm.NoGravity()))


def single(joint, **body_kw):
    """Compile a one-body scene: body 'arm' on ``joint`` (whose child must be 'arm')."""
    return compile_([body("arm", **body_kw)], [joint])


def arm_on_free(**body_kw):
    """Compile body 'arm' (with the given fields) on a Free joint 'float'."""
    return single(fm.Free("float", "arm"), **body_kw)


@pytest.fixture(scope="module")
def model():
    """Ball joint 'shoulder' (quaternion), hinge 'elbow', slider 'wrist' (prescribed), weld
    'grip'; points 'elbow_pt', 'tip'."""
    bodies = [
        body("upper", points={"elbow_pt": (0.0, 0.0, -1.0)}),
        body("fore", points={"tip": (0.0, 0.0, -1.0)}),
        body("hand"),
        body("tool"),
    ]
    joints = [
        fm.Spherical("shoulder", None, "upper"),
        fm.Revolute("elbow", "upper", "fore", (0.0, 1.0, 0.0), position=(0.0, 0.0, -1.0)),
        fm.Prismatic("wrist", "fore", "hand", prescribed=lambda t: 0.1 * t),
        fm.Fixed("grip", "hand", "tool"),
    ]
    return compile_(bodies, joints)


# --------------------------------------------------------------------------------------------
# positive: every joint type, every gravity model
# --------------------------------------------------------------------------------------------


def every_joint_scene(gravity):
    bodies = [
        body("base", 5.0, inertia=np.diag([2.0, 2.0, 3.0]), points={"base_pt": (0.1, 0.0, 0.0)}),
        body("link_r", com=(0.0, 0.0, -0.5), inertia=np.diag([0.1, 0.1, 0.01])),
        body("link_p", inertia=0.2),
        body("link_u"),
        body("link_s"),
        body("link_se"),
        body("link_g"),
        body("link_ge"),
        body("link_f"),
        body("link_x", points={"tip": (0.0, 0.0, -1.0)}),
    ]
    R = random_rotation(np.random.default_rng(0))
    joints = [
        fm.Free("float", "base", euler=False, stiffness={"x": 1.0}, damping={"rotation": 0.1}),
        fm.Revolute("hinge", "base", "link_r", (0.0, 1.0, 0.0), position=(0.0, 0.0, -1.0),
                    orientation=R, stiffness=2.0, damping=0.1, rest=0.3),
        fm.Prismatic("slider", "link_r", "link_p", (1.0, 1.0, 0.0), prescribed=lambda t: 0.1 * t),
        fm.Universal("cardan", "link_p", "link_u", (1.0, 0.0, 0.0), (0.0, 0.0, 2.0),
                     stiffness=(1.0, 2.0), damping={"angle2": 0.5}),
        fm.Spherical("ball", "link_u", "link_s", stiffness=1.0, damping=0.2),
        fm.Spherical("ball_euler", "link_s", "link_se", euler=True, rest={"ry": 0.1}),
        fm.General("planar", "link_se", "link_g", translations="xy", rotations="z",
                   stiffness={"x": 1.0}, prescribed={"y": lambda t: 0.0 * t}),
        fm.General("gen_euler", "link_g", "link_ge", translations="z", rotations="xyz",
                   euler=True, prescribed={"rx": lambda t: t}),
        fm.Free("free_child", "link_f", "link_ge", euler=True),
        fm.Fixed("weld", "link_f", "link_x", position=(0.0, 0.0, -1.0), orientation=R),
    ]
    return fm.Scene(bodies, joints, gravity)


@pytest.mark.parametrize(
    "gravity",
    [fm.NoGravity(), fm.UniformGravity((0.0, 0.0, -9.81)), fm.CentralGravity(1.0e3, (0.0, 0.0, -10.0))],
    ids=["none", "uniform", "central"],
)
def test_valid_scene_with_every_joint_type_compiles(gravity):
    scene = every_joint_scene(gravity)
    kinds = {j.kind for j in scene.joints}
    assert {"revolute", "prismatic", "universal", "spherical", "general", "fixed", "free"} <= kinds
    m = fm.compile_scene(scene)
    assert m.n_bodies == 10
    assert set(m.joint_names) == {j.name for j in scene.joints}
    assert set(m.point_names) == {"base_pt", "tip"}
    names = set(m.coordinate_names())
    assert ("hinge", "angle") in names and ("float", "rotation") in names
    assert ("slider", "disp") not in names  # prescribed: not a state coordinate
    assert ("planar", "y") not in names and ("gen_euler", "rx") not in names
    st = m.state(q={"hinge": {"angle": 0.2}, "ball": {"rotation": np.eye(3)}},
                 u={"cardan": {"angle1": 0.5}, "float": {"rotation": [0.0, 0.1, 0.0]}})
    m.check_state(st)


def test_every_joint_scene_quaternion_count():
    m = fm.compile_scene(every_joint_scene(fm.NoGravity()))
    quats = [(j, c) for (j, c), (_, n) in m.topo.state.q_index.items() if n == 4]
    assert sorted(quats) == [("ball", "rotation"), ("float", "rotation")]
    assert m.nq - m.nv == len(quats)
    # the state layout is consistent with the dynamics (traced abstractly: no compilation)
    st = m.state(q={"ball_euler": {"ry": 0.3}, "free_child": {"x": 1.0}}, u={"planar": {"x": 0.1}})
    out = jax.eval_shape(lambda: fm.forward_dynamics(m, st, t=0.5))
    assert out.udot.shape == (m.nv,) and out.multipliers.shape == (m.n_bodies, 6)


def test_flat_disk_inertia_is_accepted():
    """I1 + I2 == I3 (a thin plate) is the boundary of the triangle inequality: allowed."""
    arm_on_free(inertia=np.diag([1.0, 1.0, 2.0]))


# --------------------------------------------------------------------------------------------
# topology
# --------------------------------------------------------------------------------------------


def test_unknown_child_body():
    with pytest.raises(fm.SceneError, match="joint 'elbow': unknown child body 'forearm'"):
        compile_([body("arm")], [fm.Free("float", "arm"), fm.Revolute("elbow", "arm", "forearm")])


def test_unknown_parent_body():
    with pytest.raises(fm.SceneError, match="joint 'elbow': unknown parent body 'torso'"):
        compile_([body("arm")], [fm.Revolute("elbow", "torso", "arm")])


def test_duplicate_body_names():
    with pytest.raises(fm.SceneError, match="duplicate body name 'arm'"):
        compile_([body("arm"), body("arm", 2.0)], [fm.Free("float", "arm")])


def test_duplicate_joint_names():
    with pytest.raises(fm.SceneError, match="duplicate joint name 'elbow'"):
        compile_([body("arm"), body("hand")],
                 [fm.Revolute("elbow", None, "arm"), fm.Revolute("elbow", "arm", "hand")])


def test_duplicate_point_names_across_bodies():
    with pytest.raises(fm.SceneError, match="duplicate point name 'tip' \\(bodies 'arm' and 'hand'\\)"):
        compile_([body("arm", points={"tip": (1.0, 0, 0)}), body("hand", points={"tip": (0, 1.0, 0)})],
                 [fm.Free("float", "arm"), fm.Revolute("wrist", "arm", "hand")])


def test_body_without_joint():
    with pytest.raises(fm.SceneError, match="body 'hand' has no joint"):
        compile_([body("arm"), body("hand")], [fm.Free("float", "arm")])


def test_body_child_of_two_joints_mentions_cut_joint():
    with pytest.raises(fm.SceneError,
                       match="body 'hand' is the child of two joints \\('left' and 'right'\\).*cut joint"):
        compile_([body("arm"), body("hand")],
                 [fm.Free("float", "arm"), fm.Revolute("left", "arm", "hand"),
                  fm.Revolute("right", None, "hand")])


def test_cycle_lists_the_cycle():
    # a's parent is c, c's parent is b, b's parent is a: every body has exactly one joint.
    bodies = [body("a"), body("b"), body("c")]
    joints = [fm.Revolute("ja", "c", "a"), fm.Revolute("jb", "a", "b"), fm.Revolute("jc", "b", "c")]
    with pytest.raises(fm.SceneError, match="cycle a -> c -> b -> a.*cut joint"):
        compile_(bodies, joints)


def test_two_body_cycle_beside_a_valid_tree():
    bodies = [body("root"), body("p"), body("q")]
    joints = [fm.Free("float", "root"), fm.Revolute("jp", "q", "p"), fm.Revolute("jq", "p", "q")]
    with pytest.raises(fm.SceneError, match="cycle p -> q -> p"):
        compile_(bodies, joints)


def test_self_parent():
    with pytest.raises(fm.SceneError, match="joint 'loop': body 'arm' cannot be its own parent"):
        compile_([body("arm")], [fm.Revolute("loop", "arm", "arm")])


def test_empty_scene():
    with pytest.raises(fm.SceneError, match="bod"):
        compile_([], [])


def test_scene_entries_of_the_wrong_type():
    with pytest.raises(fm.SceneError, match="arm"):
        compile_([fm.Revolute("elbow", None, "arm")], [body("arm")])


def test_joint_parent_given_as_body_object():
    arm = body("arm")
    with pytest.raises(fm.SceneError, match="joint 'elbow'"):
        compile_([arm, body("hand")], [fm.Free("float", "arm"), fm.Revolute("elbow", arm, "hand")])


# --------------------------------------------------------------------------------------------
# names
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["", None, 3])
def test_body_name_must_be_nonempty_string(name):
    with pytest.raises(fm.SceneError, match="body name must be a non-empty string"):
        compile_([body(name)], [fm.Free("float", name)])


@pytest.mark.parametrize("name", ["", None, 3])
def test_joint_name_must_be_nonempty_string(name):
    with pytest.raises(fm.SceneError, match="joint name must be a non-empty string"):
        single(fm.Fixed(name, None, "arm"))


@pytest.mark.parametrize("pname", ["", 7])
def test_point_name_must_be_nonempty_string(pname):
    with pytest.raises(fm.SceneError, match="body 'arm': point names must be non-empty strings"):
        arm_on_free(points={pname: (0.0, 0.0, 1.0)})


# --------------------------------------------------------------------------------------------
# body fields
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mass", [0.0, -1.0, -1e-300], ids=["zero", "negative", "tiny-negative"])
def test_non_positive_mass(mass):
    with pytest.raises(fm.SceneError, match="body 'arm': field 'mass' must be positive"):
        compile_([fm.Body("arm", mass)], [fm.Free("float", "arm")])


@NONFINITE
def test_non_finite_mass(bad):
    with pytest.raises(fm.SceneError, match="body 'arm': field 'mass': contains NaN or inf"):
        compile_([fm.Body("arm", bad)], [fm.Free("float", "arm")])


@pytest.mark.parametrize("mass, msg", [("heavy", "expected numbers"), ((1.0, 2.0), "expected shape")])
def test_mass_not_a_scalar_number(mass, msg):
    with pytest.raises(fm.SceneError, match=f"body 'arm': field 'mass': {msg}"):
        compile_([fm.Body("arm", mass)], [fm.Free("float", "arm")])


@NONFINITE
@pytest.mark.parametrize("i", [0, 1, 2])
def test_non_finite_com(bad, i):
    com = [0.0, 0.0, 0.0]
    com[i] = bad
    with pytest.raises(fm.SceneError, match="body 'arm': field 'com': contains NaN or inf"):
        arm_on_free(com=com)


@pytest.mark.parametrize("com", [(0.0, 0.0), (0.0, 0.0, 0.0, 0.0), ((0.0, 0.0, 0.0),)])
def test_com_wrong_shape(com):
    with pytest.raises(fm.SceneError, match="body 'arm': field 'com': expected shape \\(3,\\)"):
        arm_on_free(com=com)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@NONFINITE
@pytest.mark.parametrize("where", ["diagonal", "off-diagonal", "scalar"])
def test_non_finite_inertia(bad, where):
    if where == "scalar":
        J = bad
    else:
        J = np.eye(3)
        if where == "diagonal":
            J[1, 1] = bad
        else:
            J[0, 2] = J[2, 0] = bad
    with pytest.raises(fm.SceneError, match="body 'arm': field 'inertia': contains NaN or inf"):
        arm_on_free(inertia=J)


def test_inertia_wrong_shape():
    with pytest.raises(fm.SceneError, match="body 'arm': field 'inertia': expected shape \\(3, 3\\)"):
        arm_on_free(inertia=np.eye(2))


def test_inertia_not_symmetric():
    J = np.eye(3)
    J[0, 1] = 0.2
    with pytest.raises(fm.SceneError, match="body 'arm': field 'inertia' is not symmetric"):
        arm_on_free(inertia=J)


@pytest.mark.parametrize(
    "J",
    [np.diag([-1.0, 1.0, 1.0]), np.zeros((3, 3)), np.diag([0.0, 1.0, 1.0]), -1.0, 0.0,
     np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])],
    ids=["negative-moment", "zero", "rod-limit", "negative-scalar", "zero-scalar", "indefinite"],
)
def test_inertia_not_positive_definite(J):
    with pytest.raises(fm.SceneError, match="body 'arm': field 'inertia' is not positive definite"):
        arm_on_free(inertia=J)


@pytest.mark.parametrize("rotated", [False, True])
def test_inertia_violates_triangle_inequality(rotated):
    J = np.diag([1.0, 1.0, 3.0])
    if rotated:  # same principal moments, not diagonal
        R = random_rotation(np.random.default_rng(1))
        J = R @ J @ R.T
    with pytest.raises(fm.SceneError, match="body 'arm': field 'inertia' violates the triangle inequality"):
        arm_on_free(inertia=J)


def test_inertia_non_numeric_scalar():
    with pytest.raises(fm.SceneError, match="body 'arm': field 'inertia'"):
        arm_on_free(inertia="heavy")


@NONFINITE
def test_non_finite_point(bad):
    with pytest.raises(fm.SceneError, match="body 'arm': point 'tip': contains NaN or inf"):
        arm_on_free(points={"tip": (0.0, bad, 1.0)})


def test_point_wrong_shape():
    with pytest.raises(fm.SceneError, match="body 'arm': point 'tip': expected shape \\(3,\\)"):
        arm_on_free(points={"tip": (0.0, 1.0)})


# --------------------------------------------------------------------------------------------
# joint frame: position and orientation
# --------------------------------------------------------------------------------------------

JOINT_MAKERS = {
    "revolute": lambda **kw: fm.Revolute("elbow", None, "arm", **kw),
    "prismatic": lambda **kw: fm.Prismatic("elbow", None, "arm", **kw),
    "universal": lambda **kw: fm.Universal("elbow", None, "arm", **kw),
    "spherical": lambda **kw: fm.Spherical("elbow", None, "arm", **kw),
    "free": lambda **kw: fm.Free("elbow", "arm", **kw),
    "fixed": lambda **kw: fm.Fixed("elbow", None, "arm", **kw),
    "general": lambda **kw: fm.General("elbow", None, "arm", translations="x", rotations="z", **kw),
}
ALL_KINDS = pytest.mark.parametrize("kind", sorted(JOINT_MAKERS))


@ALL_KINDS
@NONFINITE
def test_non_finite_joint_position(kind, bad):
    with pytest.raises(fm.SceneError, match="joint 'elbow': field 'position': contains NaN or inf"):
        single(JOINT_MAKERS[kind](position=(0.0, bad, 0.0)))


@ALL_KINDS
def test_joint_position_wrong_shape(kind):
    with pytest.raises(fm.SceneError, match="joint 'elbow': field 'position': expected shape \\(3,\\)"):
        single(JOINT_MAKERS[kind](position=(0.0, 1.0)))


@ALL_KINDS
@NONFINITE
def test_non_finite_joint_orientation(kind, bad):
    R = np.eye(3)
    R[2, 1] = bad
    with pytest.raises(fm.SceneError, match="joint 'elbow': field 'orientation': contains NaN or inf"):
        single(JOINT_MAKERS[kind](orientation=R))


@ALL_KINDS
@pytest.mark.parametrize(
    "R",
    [2.0 * np.eye(3), np.diag([1.0, 1.0, -1.0]), -np.eye(3),
     np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), np.zeros((3, 3))],
    ids=["scaled", "reflection", "inversion", "shear", "zero"],
)
def test_orientation_not_a_rotation(kind, R):
    with pytest.raises(fm.SceneError, match="joint 'elbow': field 'orientation' is not a rotation matrix"):
        single(JOINT_MAKERS[kind](orientation=R))


def test_orientation_wrong_shape():
    with pytest.raises(fm.SceneError, match="joint 'elbow': field 'orientation': expected shape \\(3, 3\\)"):
        single(fm.Revolute("elbow", None, "arm", orientation=np.eye(2)))


@pytest.mark.parametrize("field", ["trans_axes", "rot_axes"])
def test_general_joint_axes_not_orthonormal(field):
    j = fm.Joint("elbow", None, "arm", free=(False,) * 3 + (True, False, False),
                 names=(None,) * 3 + ("rx", None, None), **{field: 2.0 * np.eye(3)})
    with pytest.raises(fm.SceneError, match=f"joint 'elbow': field '{field}' is not orthonormal"):
        single(j)


@pytest.mark.parametrize("field", ["trans_axes", "rot_axes"])
def test_general_joint_axes_non_finite(field):
    A = np.eye(3)
    A[0, 0] = NAN
    with pytest.raises(fm.SceneError, match=f"joint 'elbow': field '{field}': contains NaN or inf"):
        single(fm.Joint("elbow", None, "arm", **{field: A}))


def test_general_joint_free_wrong_length():
    with pytest.raises(fm.SceneError, match="joint 'elbow': field 'free'"):
        single(fm.Joint("elbow", None, "arm", free=(True,) * 5, names=("x",) * 5))


def test_general_joint_free_slot_without_name():
    with pytest.raises(fm.SceneError, match="joint 'elbow': field 'names'"):
        single(fm.Joint("elbow", None, "arm", free=(True,) + (False,) * 5))


# --------------------------------------------------------------------------------------------
# joint axes (checked when the joint is constructed)
# --------------------------------------------------------------------------------------------

AXIS_MAKERS = {
    "revolute-axis": ("axis", lambda a: fm.Revolute("elbow", None, "arm", a)),
    "prismatic-axis": ("axis", lambda a: fm.Prismatic("elbow", None, "arm", a)),
    "universal-axis1": ("axis1", lambda a: fm.Universal("elbow", None, "arm", axis1=a, axis2=(0.0, 1.0, 0.0))),
    "universal-axis2": ("axis2", lambda a: fm.Universal("elbow", None, "arm", axis1=(1.0, 0.0, 0.0), axis2=a)),
}
AXES = pytest.mark.parametrize("which", sorted(AXIS_MAKERS))


@AXES
@pytest.mark.parametrize("axis", [(0.0, 0.0, 0.0), (1e-14, 0.0, 0.0)], ids=["zero", "tiny"])
def test_zero_length_axis(which, axis):
    field, make = AXIS_MAKERS[which]
    with pytest.raises(fm.SceneError, match=f"joint 'elbow': field '{field}' has zero length"):
        make(axis)


@AXES
@NONFINITE
def test_non_finite_axis(which, bad):
    field, make = AXIS_MAKERS[which]
    with pytest.raises(fm.SceneError, match=f"joint 'elbow': field '{field}': contains NaN or inf"):
        make((bad, 0.0, 1.0))


@AXES
def test_axis_wrong_shape(which):
    field, make = AXIS_MAKERS[which]
    with pytest.raises(fm.SceneError, match=f"joint 'elbow': field '{field}': expected shape \\(3,\\)"):
        make((1.0, 0.0))


@pytest.mark.parametrize(
    "a1, a2",
    [((1.0, 0.0, 0.0), (1.0, 1.0, 0.0)), ((1.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
     ((0.0, 0.0, 1.0), (0.0, 0.0, -3.0)), ((1.0, 0.0, 0.0), (1e-6, 1.0, 0.0))],
    ids=["oblique", "parallel", "antiparallel", "nearly-perpendicular"],
)
def test_universal_axes_not_perpendicular(a1, a2):
    with pytest.raises(fm.SceneError, match="joint 'elbow': fields 'axis1' and 'axis2' must be perpendicular"):
        fm.Universal("elbow", None, "arm", a1, a2)


@pytest.mark.parametrize(
    "field, letters",
    [("translations", "xw"), ("translations", "xx"), ("translations", "X"), ("rotations", "abc"),
     ("rotations", "zz"), ("rotations", "x y")],
)
def test_general_joint_bad_letters(field, letters):
    with pytest.raises(fm.SceneError,
                       match=f"joint 'elbow': field '{field}' must be a subset of 'xyz', got '{letters}'"):
        fm.General("elbow", None, "arm", **{field: letters})


# --------------------------------------------------------------------------------------------
# springs, dampers, rest values, prescribed motion
# --------------------------------------------------------------------------------------------

SPRING_MAKERS = {  # kind -> (constructor taking the effect keywords, one of its coordinates)
    "revolute": (lambda **kw: fm.Revolute("elbow", None, "arm", **kw), "angle"),
    "prismatic": (lambda **kw: fm.Prismatic("elbow", None, "arm", **kw), "disp"),
    "universal": (lambda **kw: fm.Universal("elbow", None, "arm", **kw), "angle2"),
    "spherical": (lambda **kw: fm.Spherical("elbow", None, "arm", **kw), "rotation"),
    "spherical-euler": (lambda **kw: fm.Spherical("elbow", None, "arm", euler=True, **kw), "ry"),
    "free": (lambda **kw: fm.Free("elbow", "arm", **kw), "z"),
    "general": (lambda **kw: fm.General("elbow", None, "arm", translations="y", rotations="xz", **kw), "rz"),
}
SPRING_KINDS = pytest.mark.parametrize("kind", sorted(SPRING_MAKERS))


@SPRING_KINDS
@pytest.mark.parametrize("field", ["stiffness", "damping"])
def test_negative_stiffness_or_damping(kind, field):
    make, coord = SPRING_MAKERS[kind]
    with pytest.raises(fm.SceneError, match=f"joint 'elbow': field '{field}' \\['{coord}'\\] is negative"):
        single(make(**{field: {coord: -0.5}}))


@SPRING_KINDS
@pytest.mark.parametrize("field", ["stiffness", "damping"])
@NONFINITE
def test_non_finite_stiffness_or_damping(kind, field, bad):
    make, coord = SPRING_MAKERS[kind]
    with pytest.raises(fm.SceneError,
                       match=f"joint 'elbow': field '{field}' \\['{coord}'\\]: contains NaN or inf"):
        single(make(**{field: {coord: bad}}))


@pytest.mark.parametrize("kind", ["revolute", "prismatic", "universal", "spherical-euler", "general"])
@NONFINITE
def test_non_finite_rest(kind, bad):
    make, coord = SPRING_MAKERS[kind]
    with pytest.raises(fm.SceneError, match=f"joint 'elbow': field 'rest' \\['{coord}'\\]: contains NaN or inf"):
        single(make(rest={coord: bad}))


@pytest.mark.parametrize("field", ["stiffness", "damping", "rest"])
def test_non_numeric_spring_value(field):
    with pytest.raises(fm.SceneError, match=f"joint 'elbow': field '{field}' \\['angle'\\]: expected numbers"):
        single(fm.Revolute("elbow", None, "arm", **{field: "stiff"}))


@SPRING_KINDS
@pytest.mark.parametrize("field", ["stiffness", "damping", "rest"])
def test_effect_names_unknown_coordinate(kind, field):
    make, _ = SPRING_MAKERS[kind]
    with pytest.raises(fm.SceneError,
                       match=f"joint 'elbow': field '{field}' names coordinate 'bogus', but the joint's coordinates are"):
        single(make(**{field: {"bogus": 1.0}}))


@pytest.mark.parametrize(
    "joint, coord, coords",
    [(lambda **kw: fm.Revolute("elbow", None, "arm", **kw), "disp", "['angle']"),
     (lambda **kw: fm.Prismatic("elbow", None, "arm", **kw), "angle", "['disp']"),
     (lambda **kw: fm.General("elbow", None, "arm", translations="x", rotations="y", **kw), "rz", "['ry', 'x']")],
    ids=["revolute", "prismatic", "general"],
)
def test_prescribed_names_unknown_coordinate(joint, coord, coords):
    with pytest.raises(fm.SceneError, match=(f"joint 'elbow': field 'prescribed' names coordinate '{coord}', "
                                             f"but the joint's coordinates are {re.escape(coords)}")):
        single(joint(prescribed={coord: lambda t: t}))


def test_spring_on_a_locked_coordinate_of_a_spherical_quaternion():
    """A quaternion ball joint has one coordinate 'rotation'; 'rx' is not one of them."""
    with pytest.raises(fm.SceneError, match="joint 'elbow': field 'stiffness' names coordinate 'rx'.*\\['rotation'\\]"):
        single(fm.Spherical("elbow", None, "arm", stiffness={"rx": 1.0}))


@pytest.mark.parametrize(
    "joint, coord",
    [(lambda p: fm.Revolute("elbow", None, "arm", prescribed=p), "angle"),
     (lambda p: fm.Prismatic("elbow", None, "arm", prescribed={"disp": p}), "disp"),
     (lambda p: fm.General("elbow", None, "arm", translations="x", prescribed={"x": p}), "x")],
    ids=["revolute-scalar", "prismatic", "general"],
)
@pytest.mark.parametrize("value", [1.0, "sin", [0.0, 1.0]], ids=["number", "string", "list"])
def test_prescribed_not_callable(joint, coord, value):
    if isinstance(value, list) and coord == "angle":
        value = {"angle": value}  # a bare list would be split across coordinates
    with pytest.raises(fm.SceneError, match=f"joint 'elbow': prescribed '{coord}' must be a function of time"):
        single(joint(value))


def test_quaternion_rotation_cannot_be_prescribed():
    with pytest.raises(fm.SceneError, match="joint 'elbow': a quaternion rotation cannot be prescribed"):
        single(fm.General("elbow", None, "arm", rotations="xyz", prescribed={"rotation": lambda t: t}))


@pytest.mark.parametrize(
    "make",
    [lambda: fm.Universal("elbow", None, "arm", stiffness=[1.0, 2.0, 3.0]),
     lambda: fm.Revolute("elbow", None, "arm", damping=[1.0, 2.0]),
     lambda: fm.Spherical("elbow", None, "arm", euler=True, rest=[0.0, 0.1])],
    ids=["universal-stiffness", "revolute-damping", "spherical-rest"],
)
def test_wrong_number_of_spring_values_names_the_joint(make):
    with pytest.raises(fm.SceneError, match="joint 'elbow'.*field '(stiffness|damping|rest)'"):
        make()


@pytest.mark.parametrize(
    "make",
    [lambda: fm.Free("elbow", "arm", stiffness=1.0),
     lambda: fm.Free("elbow", "arm", damping=0.1),
     lambda: fm.General("elbow", None, "arm", translations="x", stiffness=1.0),
     lambda: fm.General("elbow", None, "arm", translations="x", prescribed=lambda t: t)],
    ids=["free-stiffness", "free-damping", "general-stiffness", "general-prescribed"],
)
def test_scalar_effects_on_free_and_general(make):
    try:
        single(make())
    except fm.SceneError as exc:
        assert "joint 'elbow'" in str(exc)


@pytest.mark.parametrize(
    "make",
    [lambda: fm.Spherical("elbow", None, "arm", rest={"rotation": [1.0, 0.0, 0.0, 0.0]}),
     lambda: fm.Spherical("elbow", None, "arm", rest={"rotation": np.eye(3)}),
     lambda: fm.Free("elbow", "arm", rest={"rotation": [0.0, 1.0, 0.0, 0.0]}),
     lambda: fm.Spherical("elbow", None, "arm", rest=np.eye(3))],
    ids=["spherical-quat", "spherical-matrix", "free-quat", "spherical-bare-matrix"],
)
def test_quaternion_rest_is_accepted(make):
    single(make())


# --------------------------------------------------------------------------------------------
# gravity
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mu", [0.0, -1.0])
def test_central_gravity_mu_not_positive(mu):
    with pytest.raises(fm.SceneError, match="gravity: field 'mu' must be positive"):
        compile_([body("arm")], [fm.Free("float", "arm")], fm.CentralGravity(mu))


@NONFINITE
def test_central_gravity_mu_non_finite(bad):
    with pytest.raises(fm.SceneError, match="gravity: field 'mu': contains NaN or inf"):
        compile_([body("arm")], [fm.Free("float", "arm")], fm.CentralGravity(bad))


@NONFINITE
def test_central_gravity_center_non_finite(bad):
    with pytest.raises(fm.SceneError, match="gravity: field 'center': contains NaN or inf"):
        compile_([body("arm")], [fm.Free("float", "arm")], fm.CentralGravity(1.0, (0.0, bad, 0.0)))


@NONFINITE
def test_uniform_gravity_non_finite(bad):
    with pytest.raises(fm.SceneError, match="gravity: field 'g': contains NaN or inf"):
        compile_([body("arm")], [fm.Free("float", "arm")], fm.UniformGravity((0.0, 0.0, bad)))


def test_uniform_gravity_wrong_shape():
    with pytest.raises(fm.SceneError, match="gravity: field 'g': expected shape \\(3,\\)"):
        compile_([body("arm")], [fm.Free("float", "arm")], fm.UniformGravity(-9.81))


@pytest.mark.parametrize("g", [(0.0, 0.0, -9.81), "earth", fm.UniformGravity], ids=["tuple", "string", "class"])
def test_unknown_gravity_model(g):
    with pytest.raises(fm.SceneError, match="gravity: unknown model"):
        compile_([body("arm")], [fm.Free("float", "arm")], g)


# --------------------------------------------------------------------------------------------
# model.state
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("field", ["q", "u"])
def test_state_unknown_joint(model, field):
    with pytest.raises(fm.SceneError, match="state: unknown joint 'knee'"):
        model.state(**{field: {"knee": {"angle": 0.1}}})


@pytest.mark.parametrize("field", ["q", "u"])
@pytest.mark.parametrize(
    "joint, coord",
    [("elbow", "disp"), ("shoulder", "rx"), ("wrist", "disp"), ("grip", "x")],
    ids=["wrong-name", "quaternion-component", "prescribed", "locked"],
)
def test_state_unknown_coordinate(model, field, joint, coord):
    with pytest.raises(fm.SceneError, match=f"state: joint '{joint}' has no free coordinate '{coord}'"):
        model.state(**{field: {joint: {coord: 0.1}}})


def test_state_coordinates_not_a_mapping(model):
    with pytest.raises(fm.SceneError, match="state: joint 'elbow': give \\{coordinate: value\\}"):
        model.state(q={"elbow": 0.3})


@pytest.mark.parametrize(
    "field, joint, coord, value, n",
    [("q", "elbow", "angle", [0.1, 0.2], 1), ("u", "elbow", "angle", [], 1),
     ("q", "shoulder", "rotation", [1.0, 0.0, 0.0], 4), ("u", "shoulder", "rotation", [1.0, 0.0, 0.0, 0.0], 3),
     ("u", "shoulder", "rotation", np.eye(3), 3)],
    ids=["q-scalar-2", "u-scalar-0", "q-quat-3", "u-omega-4", "u-omega-matrix"],
)
def test_state_wrong_number_of_values(model, field, joint, coord, value, n):
    with pytest.raises(fm.SceneError,
                       match=f"state: joint '{joint}' coordinate '{coord}' \\({field}\\) needs {n} values"):
        model.state(**{field: {joint: {coord: value}}})


@pytest.mark.parametrize("field", ["q", "u"])
@pytest.mark.parametrize("joint, coord, size", [("elbow", "angle", 1), ("shoulder", "rotation", None)])
@NONFINITE
def test_state_non_finite_values(model, field, joint, coord, size, bad):
    size = size or (4 if field == "q" else 3)
    val = np.full(size, 0.5)
    val[-1] = bad
    with pytest.raises(fm.SceneError, match=f"state: joint '{joint}' coordinate '{coord}' is not finite"):
        model.state(**{field: {joint: {coord: val if size > 1 else val[0]}}})


@pytest.mark.parametrize("field", ["q", "u"])
@pytest.mark.parametrize("delta", [-1, 1])
def test_state_flat_array_wrong_shape(model, field, delta):
    n = model.nq if field == "q" else model.nv
    with pytest.raises(fm.SceneError, match=f"state: field '{field}' must have shape \\({n},\\)"):
        model.state(**{field: np.zeros(n + delta)})


@pytest.mark.parametrize("field", ["q", "u"])
def test_state_flat_array_non_finite(model, field):
    n = model.nq if field == "q" else model.nv
    with pytest.raises(fm.SceneError, match=f"state: field '{field}'.*(NaN|finite)"):
        model.state(**{field: np.full(n, NAN)})


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_state_zero_quaternion(model):
    with pytest.raises(fm.SceneError, match="state: joint 'shoulder' coordinate 'rotation'"):
        model.state(q={"shoulder": {"rotation": [0.0, 0.0, 0.0, 0.0]}})


@pytest.mark.parametrize("R", [2.0 * np.eye(3), np.diag([1.0, 1.0, -1.0])], ids=["scaled", "reflection"])
def test_state_rotation_matrix_not_a_rotation(model, R):
    with pytest.raises(fm.SceneError, match="state: joint 'shoulder' coordinate 'rotation'"):
        model.state(q={"shoulder": {"rotation": R}})


def test_state_non_numeric_value(model):
    with pytest.raises(fm.SceneError, match="state: joint 'elbow' coordinate 'angle'"):
        model.state(q={"elbow": {"angle": "up"}})


# --------------------------------------------------------------------------------------------
# check_state (forward_dynamics, inverse_dynamics, energy, points)
# --------------------------------------------------------------------------------------------

STATE_CONSUMERS = {
    "forward_dynamics": lambda m, s: fm.forward_dynamics(m, s),
    "inverse_dynamics": lambda m, s: fm.inverse_dynamics(m, s, np.zeros(m.nv)),
    "energy": lambda m, s: fm.energy(m, s),
    "points": lambda m, s: fm.points(m, s),
    "check_state": lambda m, s: m.check_state(s),
}
CONSUMERS = pytest.mark.parametrize("consumer", sorted(STATE_CONSUMERS))


@CONSUMERS
@pytest.mark.parametrize("delta", [-1, 1])
def test_wrong_q_length(model, consumer, delta):
    good = model.state()
    bad = fm.State(np.zeros(model.nq + delta), good.u)
    with pytest.raises(fm.SceneError, match=f"state: field 'q' must have trailing shape \\({model.nq},\\)"):
        STATE_CONSUMERS[consumer](model, bad)


@CONSUMERS
@pytest.mark.parametrize("delta", [-1, 1])
def test_wrong_u_length(model, consumer, delta):
    good = model.state()
    bad = fm.State(good.q, np.zeros(model.nv + delta))
    with pytest.raises(fm.SceneError, match=f"state: field 'u' must have trailing shape \\({model.nv},\\)"):
        STATE_CONSUMERS[consumer](model, bad)


def test_q_and_u_swapped(model):
    good = model.state()
    with pytest.raises(fm.SceneError, match="state: field 'q'"):
        fm.forward_dynamics(model, fm.State(good.u, good.q))


@CONSUMERS
def test_not_a_state(model, consumer):
    good = model.state()
    with pytest.raises(fm.SceneError, match="expected a flexmb.State, got tuple"):
        STATE_CONSUMERS[consumer](model, (good.q, good.u))


def test_state_batch_shapes_differ(model):
    with pytest.raises(fm.SceneError, match="state: fields 'q' and 'u' have different batch shapes"):
        model.check_state(fm.State(np.zeros((2, model.nq)), np.zeros((3, model.nv))))


@pytest.mark.parametrize("shape", [(5,), (3, 1)], ids=["long", "2d"])
def test_inverse_dynamics_udot_wrong_shape(model, shape):
    with pytest.raises(fm.SceneError, match="inverse_dynamics: 'udot' must have shape"):
        fm.inverse_dynamics(model, model.state(), np.zeros(shape))


# --------------------------------------------------------------------------------------------
# loads and model.effort
# --------------------------------------------------------------------------------------------


LOAD_CASES = [  # (field, bad value for the fixture model, expected message)
    ("effort", lambda m: np.zeros(m.nv + 1), "loads: field 'effort' must have shape \\(4,\\)"),
    ("effort", lambda m: np.zeros((m.nv, 1)), "loads: field 'effort' must have shape \\(4,\\)"),
    ("point_force", lambda m: np.zeros((3, 3)), "loads: field 'point_force' must have shape \\(2, 3\\)"),
    ("point_force", lambda m: np.zeros(6), "loads: field 'point_force' must have shape \\(2, 3\\)"),
    ("body_torque", lambda m: np.zeros((3, 3)), "loads: field 'body_torque' must have shape \\(4, 3\\)"),
    ("body_torque", lambda m: np.zeros((4, 2)), "loads: field 'body_torque' must have shape \\(4, 3\\)"),
]
LOAD_IDS = ["effort-long", "effort-2d", "force-rows", "force-flat", "torque-rows", "torque-cols"]


def _check_loads(model, field, value, expected, dyn):
    assert model.nv == 4 and len(model.point_names) == 2 and model.n_bodies == 4
    loads = fm.Loads(**{field: value(model)})
    state = model.state()
    if dyn == "forward":
        run = lambda: fm.forward_dynamics(model, state, loads=loads)  # noqa: E731
    else:
        run = lambda: fm.inverse_dynamics(model, state, np.zeros(model.nv), loads=loads)  # noqa: E731
    # The load shapes are checked while tracing: eval_shape traces abstractly (as under jit)
    # without running the dynamics op by op, which keeps this fast.
    with pytest.raises(fm.SceneError, match=expected):
        jax.eval_shape(run)


@pytest.mark.parametrize("field, value, expected", LOAD_CASES, ids=LOAD_IDS)
def test_loads_wrong_shape_forward(model, field, value, expected):
    _check_loads(model, field, value, expected, "forward")


@pytest.mark.parametrize("field, value, expected", LOAD_CASES[::2], ids=LOAD_IDS[::2])
def test_loads_wrong_shape_inverse(model, field, value, expected):
    _check_loads(model, field, value, expected, "inverse")


@pytest.mark.parametrize(
    "joint, coord",
    [("knee", "angle"), ("elbow", "disp"), ("wrist", "disp"), ("grip", "x")],
    ids=["unknown-joint", "wrong-name", "prescribed", "locked"],
)
def test_effort_unknown_joint_or_coordinate(model, joint, coord):
    with pytest.raises(fm.SceneError, match=f"effort: joint '{joint}' has no free coordinate '{coord}'"):
        model.effort({joint: {coord: 1.0}})


@pytest.mark.parametrize("joint, coord, value", [("elbow", "angle", [1.0, 2.0]), ("shoulder", "rotation", [1.0])])
def test_effort_wrong_number_of_values(model, joint, coord, value):
    with pytest.raises(fm.SceneError, match=f"effort: joint '{joint}' coordinate '{coord}'"):
        model.effort({joint: {coord: value}})


def test_effort_non_finite(model):
    with pytest.raises(fm.SceneError, match="effort: joint 'elbow' coordinate 'angle'"):
        model.effort({"elbow": {"angle": NAN}})


# --------------------------------------------------------------------------------------------
# name look-ups on the model
# --------------------------------------------------------------------------------------------


def test_unknown_point(model):
    with pytest.raises(fm.SceneError, match="unknown point 'heel' \\(points: \\['elbow_pt', 'tip'\\]\\)"):
        model.point_index("heel")


def test_unknown_body(model):
    with pytest.raises(fm.SceneError, match="unknown body 'leg'"):
        model.body_index("leg")


def test_replace_body_param_unknown_body(model):
    with pytest.raises(fm.SceneError, match="unknown body 'leg'"):
        fm.replace_body_param(model, "mass", "leg", 2.0)


def test_forest_prefixes_names_and_rejects_mixed_gravity():
    a = scenes.chain(2)
    f = scenes.forest({"a": a, "b": scenes.chain(3)})
    names = [b.name for b in f.bodies]
    assert names == ["a/link0", "a/link1", "b/link0", "b/link1", "b/link2"]
    assert f.joints[1].parent == "a/link0" and f.joints[0].parent is None
    assert "a/link1_tip" in f.bodies[1].points
    with pytest.raises(fm.SceneError, match="forest: the parts .* have different gravity"):
        scenes.forest({"a": a, "b": scenes.chain(2, gravity=1.0)})
