"""Robots from URDF (flexmb.io.from_urdf) and the state/effort/acceleration conventions
(flexmb.io) against Pinocchio and MuJoCo on published robot descriptions (docs/robots.md).

Robots: the Franka panda arm (fixed base, 7 revolute and 2 prismatic joints, joint damping,
fixed links merged into the hand) and the solo12 quadruped (free-floating, 12 revolute joints,
feet merged into the legs), both from the example-robot-data package. Expected values come
from Pinocchio (``aba``, ``rnea``, frame kinematics) and MuJoCo (``mj_forward``), never from
flexmb. A small MJCF model (every MuJoCo joint type, anchors off the body origin, a body
with two joints) checks flexmb.io.from_mjcf against MuJoCo. One compiled program per robot:
forward dynamics, inverse dynamics and the points, vmapped over the random states of both
libraries.
"""

import importlib.metadata
import pathlib
import subprocess
import sys
import xml.etree.ElementTree as ET

import jax
import numpy as np
import pytest

import flexmb as fm
import flexmb.io as fio

pin = pytest.importorskip("pinocchio")

try:
    ROBOTS = pathlib.Path(importlib.metadata.distribution("example-robot-data").locate_file(
        "cmeel.prefix/share/example-robot-data/robots"))
except importlib.metadata.PackageNotFoundError:
    ROBOTS = None

RTOL = 1e-10
N = 4  # random states per library and robot

SPECS = {
    "panda": ("panda_description/urdf/panda.urdf", None),
    "solo12": ("solo_description/robots/solo12.urdf", "free"),
}


def _rel(a, b):
    """Largest error relative to the largest entry of the reference, per row."""
    a, b = np.atleast_2d(np.asarray(a, float)), np.atleast_2d(np.asarray(b, float))
    return float(np.max(np.abs(a - b).max(-1) / np.abs(b).max(-1)))


def _mujoco_model(mujoco, path, floating):
    """The URDF as MuJoCo loads it: meshes and mimic tags dropped, a floating root joint named
    as flexmb's, static bodies fused, contacts, limits and friction loss off."""
    root = ET.parse(path).getroot()
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for e in link.findall(tag):
                link.remove(e)
    for j in root.findall("joint"):
        for e in j.findall("mimic"):
            j.remove(e)
    if floating:
        children = {j.find("child").get("link") for j in root.findall("joint")}
        base = next(ln.get("name") for ln in root.findall("link") if ln.get("name") not in children)
        ET.SubElement(root, "link", name="world")
        fj = ET.SubElement(root, "joint", name=fio.ROOT_JOINT, type="floating")
        ET.SubElement(fj, "parent", link="world")
        ET.SubElement(fj, "child", link=base)
    ext = ET.SubElement(root, "mujoco")
    ET.SubElement(ext, "compiler", discardvisual="true", fusestatic="true", balanceinertia="false")
    m = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    m.opt.disableflags |= (mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_LIMIT
                           | mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS)
    return m


def _random_q(rng, nq, free_slices):
    q = rng.uniform(-np.pi, np.pi, (N, nq))
    for sl in free_slices:
        q[:, sl.start:sl.start + 3] = rng.normal(size=(N, 3))
        quat = rng.normal(size=(N, 4))
        q[:, sl.start + 3:sl.stop] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    return q


@pytest.fixture(scope="module", params=sorted(SPECS))
def robot(request):
    if ROBOTS is None or not ROBOTS.is_dir():
        pytest.skip("example-robot-data is not installed")
    rel, floating = SPECS[request.param]
    path = str(ROBOTS / rel)
    model = fm.compile_scene(fio.from_urdf(path, floating=floating, mimic="independent"))
    pm = pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer()) if floating else pin.buildModelFromUrdf(path)
    pdata = pm.createData()
    rng = np.random.default_rng(7)
    free_pin = [slice(0, 7)] if floating else []

    # Pinocchio's random states, efforts and accelerations, and flexmb's versions of them
    Q = _random_q(rng, pm.nq, free_pin)
    V, TAU, A = (rng.normal(size=(N, pm.nv)) * s for s in (1.0, 5.0, 3.0))
    states = [fio.from_pinocchio(model, pm, Q, V)]
    efforts = [fio.from_pinocchio_effort(model, pm, Q, TAU)]
    accels = [fio.from_pinocchio_acceleration(model, pm, Q, V, A)]
    out = dict(name=request.param, model=model, pm=pm, Q=Q, V=V, TAU=TAU, A=A, mj=None)

    try:
        import mujoco
    except ImportError:
        mujoco = None
    if mujoco is not None:
        mm = _mujoco_model(mujoco, path, floating)
        QP = _random_q(rng, mm.nq, [slice(0, 7)] if floating else [])
        QV, QF = rng.normal(size=(N, mm.nv)), 5.0 * rng.normal(size=(N, mm.nv))
        md = mujoco.MjData(mm)
        qacc = []
        for i in range(N):
            md.qpos[:], md.qvel[:], md.qfrc_applied[:] = QP[i], QV[i], QF[i]
            mujoco.mj_forward(mm, md)
            qacc.append(md.qacc.copy())
        states.append(fio.from_mujoco(model, mm, QP, QV))
        efforts.append(fio.from_mujoco_effort(model, mm, QF))
        accels.append(accels[0])
        out["mj"] = dict(m=mm, QP=QP, QV=QV, QF=QF, qacc=np.array(qacc))

    state = jax.tree.map(lambda *x: np.concatenate(x), *states)
    effort, udot_in = np.concatenate(efforts), np.concatenate(accels)

    @jax.jit
    @jax.vmap
    def run(st, e, a):
        d = fm.forward_dynamics(model, st, loads=fm.Loads(effort=e))
        tau = fm.inverse_dynamics(model, st, a).effort
        return d.udot, tau, fm.points(model, st)

    udot, tau, (pts, vel) = run(state, effort, udot_in)
    out.update(state=state, udot=np.asarray(udot), tau=np.asarray(tau), points=np.asarray(pts),
               point_vel=np.asarray(vel))

    # Pinocchio's references: aba with the URDF dampers (flexmb applies Q = -c qdot; aba does not)
    out["aba"] = np.array([pin.aba(pm, pdata, Q[i], V[i], TAU[i] - pm.damping * V[i]) for i in range(N)])
    out["rnea"] = np.array([pin.rnea(pm, pdata, Q[i], V[i], A[i]) + pm.damping * V[i] for i in range(N)])
    frames = {}
    for i in range(N):
        pin.forwardKinematics(pm, pdata, Q[i], V[i])
        pin.updateFramePlacements(pm, pdata)
        for name in model.point_names:
            fid = pm.getFrameId(name)
            v = pin.getFrameVelocity(pm, pdata, fid, pin.LOCAL_WORLD_ALIGNED).linear
            frames.setdefault(name, []).append((pdata.oMf[fid].translation.copy(), v.copy()))
    out["frames"] = frames
    return out


def test_forward_dynamics_matches_pinocchio_aba(robot):
    model, pm, n = robot["model"], robot["pm"], N
    st = fm.State(robot["state"].q[:n], robot["state"].u[:n])
    a = fio.to_pinocchio_acceleration(model, pm, st, robot["udot"][:n])
    err = _rel(a, robot["aba"])
    print(f"{robot['name']}: max relative difference to pin.aba {err:.2e}")
    assert err < RTOL


def test_inverse_dynamics_matches_pinocchio_rnea(robot):
    model, pm = robot["model"], robot["pm"]
    st = fm.State(robot["state"].q[:N], robot["state"].u[:N])
    tau = fio.to_pinocchio_effort(model, pm, st, robot["tau"][:N])
    err = _rel(tau, robot["rnea"])
    print(f"{robot['name']}: max relative difference to pin.rnea {err:.2e}")
    assert err < RTOL


def test_merged_link_points_match_pinocchio_frames(robot):
    """Positions and inertial velocities of the merged links' origins (feet, hand) against
    Pinocchio's frames: checks the merge and the velocity conventions of the free joint."""
    model = robot["model"]
    assert model.point_names, "the robot has merged links"
    for k, name in enumerate(model.point_names):
        x, v = map(np.array, zip(*robot["frames"][name]))
        assert _rel(robot["points"][:N, k], x) < RTOL, name
        assert _rel(robot["point_vel"][:N, k], v) < RTOL, name


def test_forward_dynamics_matches_mujoco(robot):
    mj = robot["mj"]
    if mj is None:
        pytest.skip("mujoco is not installed")
    qacc = fio.to_mujoco_acceleration(robot["model"], mj["m"], robot["udot"][N:])
    err = _rel(qacc, mj["qacc"])
    print(f"{robot['name']}: max relative difference to MuJoCo qacc {err:.2e}")
    assert err < RTOL


def test_round_trips(robot):
    model, pm = robot["model"], robot["pm"]
    Q, V, TAU, A = robot["Q"], robot["V"], robot["TAU"], robot["A"]
    st = fio.from_pinocchio(model, pm, Q, V)
    q, v = fio.to_pinocchio(model, pm, st)
    np.testing.assert_allclose(q, Q, atol=1e-13)
    np.testing.assert_allclose(v, V, atol=1e-13)
    np.testing.assert_allclose(fio.to_pinocchio_effort(model, pm, st, fio.from_pinocchio_effort(model, pm, Q, TAU)),
                               TAU, atol=1e-12)
    np.testing.assert_allclose(
        fio.to_pinocchio_acceleration(model, pm, st, fio.from_pinocchio_acceleration(model, pm, Q, V, A)),
        A, atol=1e-12)
    back = fio.from_pinocchio(model, pm, *fio.to_pinocchio(model, pm, st))
    np.testing.assert_allclose(back.q, st.q, atol=1e-13)
    np.testing.assert_allclose(back.u, st.u, atol=1e-13)
    mj = robot["mj"]
    if mj is not None:
        s2 = fio.from_mujoco(model, mj["m"], mj["QP"], mj["QV"])
        qp, qv = fio.to_mujoco(model, mj["m"], s2)
        np.testing.assert_allclose(qp, mj["QP"], atol=1e-13)
        np.testing.assert_allclose(qv, mj["QV"], atol=1e-13)
        frc = fio.to_mujoco_effort(model, mj["m"], fio.from_mujoco_effort(model, mj["m"], mj["QF"]))
        np.testing.assert_allclose(frc, mj["QF"], atol=1e-13)


# ---- small hand-written URDFs: merging, massless links, bad input (no compiles) ----------------

def _urdf(links, joints):
    return f"<robot name='r'>{links}{joints}</robot>"


def _link(name, mass=1.0, xyz="0 0 0", rpy="0 0 0", inertia=(0.2, 0.01, 0.02, 0.25, 0.03, 0.3)):
    if mass is None:
        return f"<link name='{name}'/>"
    ixx, ixy, ixz, iyy, iyz, izz = inertia
    return (f"<link name='{name}'><inertial><origin xyz='{xyz}' rpy='{rpy}'/><mass value='{mass}'/>"
            f"<inertia ixx='{ixx}' ixy='{ixy}' ixz='{ixz}' iyy='{iyy}' iyz='{iyz}' izz='{izz}'/></inertial></link>")


def _joint(name, jtype, parent, child, xyz="0 0 0", rpy="0 0 0", axis="0 0 1", extra=""):
    return (f"<joint name='{name}' type='{jtype}'><parent link='{parent}'/><child link='{child}'/>"
            f"<origin xyz='{xyz}' rpy='{rpy}'/><axis xyz='{axis}'/>"
            f"<limit lower='-3' upper='3' effort='10' velocity='10'/>{extra}</joint>")


def test_fixed_links_merge_like_pinocchio():
    """Mass, centre of mass and inertia of a body with two links welded to it (rotated inertial
    frames, offsets) equal Pinocchio's merged body inertia."""
    xml = _urdf(_link("base") + _link("a", 2.0, "0.1 0.2 0.3", "0.3 -0.2 0.5")
                + _link("b", 0.5, "-0.1 0 0.05", "1.0 0.4 -0.7") + _link("c", None) + _link("d", 0.7),
                _joint("j1", "revolute", "base", "a", "0 0 0.5", "0.1 0.2 0.3", "0 1 0")
                + _joint("weld", "fixed", "a", "b", "0.3 0.1 -0.2", "0.5 -1.0 0.2")
                + _joint("tip", "fixed", "b", "c", "0 0 0.1")
                + _joint("j2", "continuous", "c", "d", "0.2 0 0", "0 0.3 0", "1 0 0"))
    scene = fio.from_urdf(xml)
    pm = pin.buildModelFromXML(xml)
    body = {b.name: b for b in scene.bodies}["a"]
    ref = pm.inertias[pm.getJointId("j1")]
    np.testing.assert_allclose(body.mass, ref.mass, rtol=1e-14)
    np.testing.assert_allclose(body.com, ref.lever, atol=1e-14)
    np.testing.assert_allclose(body.inertia, ref.inertia, atol=1e-14)
    assert set(body.points) == {"b", "c"}
    j2 = {j.name: j for j in scene.joints}["j2"]
    M = pm.jointPlacements[pm.getJointId("j2")]
    np.testing.assert_allclose(j2.position, M.translation, atol=1e-14)
    np.testing.assert_allclose(j2.orientation, M.rotation, atol=1e-14)
    assert [j.name for j in scene.joints] == ["j1", "j2"] and scene.joints[0].parent is None


def test_massless_links():
    links = _link("base") + _link("dummy", None) + _link("arm")
    joints = _joint("j1", "revolute", "base", "dummy") + _joint("j2", "revolute", "dummy", "arm", axis="1 0 0")
    scene = fio.from_urdf(_urdf(links, joints))
    dummy = {b.name: b for b in scene.bodies}["dummy"]
    assert 0 < dummy.mass <= 1e-9
    with pytest.raises(fm.SceneError, match="link 'dummy'.*massless"):
        fio.from_urdf(_urdf(links, joints), massless=None)
    with pytest.raises(fm.SceneError, match="joint 'j2'.*massless"):
        fio.from_urdf(_urdf(_link("base") + _link("dummy") + _link("arm", None),
                            _joint("j1", "revolute", "base", "dummy") + _joint("j2", "revolute", "dummy", "arm")))


def test_zero_mass_with_an_inertia_is_a_massless_link():
    """Exported URDFs have dummy links of zero mass and a nonzero inertia (Pinocchio accepts
    them): read as massless (the inertia dropped, a PhysicsWarning naming the link), on a moving
    joint (a stand-in body) and on a fixed one (merged, adding nothing); a negative mass is refused."""
    dummy = _link("dummy", 0.0, "0.1 0 0", inertia=(1e-3, 0, 0, 2e-3, 0, 3e-3))
    joints = _joint("j1", "revolute", "base", "dummy") + _joint("j2", "revolute", "dummy", "arm", axis="1 0 0")
    with pytest.warns(fm.PhysicsWarning, match="link 'dummy': field 'inertial': zero mass with a nonzero "
                                               "inertia .*read as massless"):
        scene = fio.from_urdf(_urdf(_link("base") + dummy + _link("arm"), joints))
    ref = fio.from_urdf(_urdf(_link("base") + _link("dummy", None) + _link("arm"), joints))
    for b, r in zip(scene.bodies, ref.bodies):
        assert b.name == r.name and b.mass == r.mass
        np.testing.assert_array_equal(b.com, r.com)
        np.testing.assert_array_equal(b.inertia, r.inertia)
    with pytest.warns(fm.PhysicsWarning, match="link 'dummy'"):
        welded = fio.from_urdf(_urdf(_link("base") + _link("arm") + dummy,
                                     _joint("j1", "revolute", "base", "arm") + _joint("w", "fixed", "arm", "dummy")))
    plain = fio.from_urdf(_urdf(_link("base") + _link("arm"), _joint("j1", "revolute", "base", "arm")))
    assert welded.bodies[0].mass == plain.bodies[0].mass
    np.testing.assert_array_equal(welded.bodies[0].inertia, plain.bodies[0].inertia)
    with pytest.raises(fm.SceneError, match="link 'dummy': field 'inertial/mass' is negative"):
        fio.from_urdf(_urdf(_link("base") + _link("dummy", -1e-3) + _link("arm"), joints))


def test_floating_root_and_damping():
    xml = _urdf(_link("base") + _link("arm"),
                _joint("j1", "revolute", "base", "arm", extra="<dynamics damping='0.25' friction='1'/>"))
    scene = fio.from_urdf(xml, floating="free", gravity=None)
    assert [j.name for j in scene.joints] == [fio.ROOT_JOINT, "j1"]
    assert scene.joints[0].kind == "free" and dict(scene.joints[1].damping) == {"angle": 0.25}
    assert isinstance(scene.gravity, fm.NoGravity)


@pytest.mark.parametrize("links, joints, match", [
    (_link("a") + _link("b"), _joint("j", "screw", "a", "b"), "joint 'j': field 'type'"),
    (_link("a") + _link("b"), _joint("j", "planar", "a", "b"), "joint 'j': field 'type': planar"),
    (_link("a") + _link("b"), _joint("j", "revolute", "a", "b", extra="<mimic joint='k'/>"),
     "joint 'j': field 'mimic'"),
    (_link("a") + _link("b", inertia=(0.1, 0, 0, -0.2, 0, 0.3)), _joint("j", "revolute", "a", "b"),
     "link 'b': field 'inertial/inertia' is not positive semi-definite"),
    (_link("a") + _link("b", inertia=(0.1, 0, 0, "x", 0, 0.3)), _joint("j", "revolute", "a", "b"),
     "link 'b': field 'inertial/inertia': attribute 'iyy'"),
    (_link("a") + _link("b", mass=-1), _joint("j", "revolute", "a", "b"), "link 'b': field 'inertial/mass'"),
    (_link("a") + _link("b"), _joint("j", "revolute", "nowhere", "b"),
     "joint 'j': field 'parent' names link 'nowhere'"),
    (_link("a") + _link("b"), "<joint name='j' type='revolute'><child link='b'/></joint>",
     "joint 'j': field 'parent' is missing"),
    (_link("a") + _link("b"), _joint("j", "revolute", "a", "b", axis="0 0 0"), "joint 'j': field 'axis'"),
    (_link("a") + _link("b"), _joint("j", "revolute", "a", "b", xyz="0 0"), "joint 'j': field 'origin'"),
    (_link("a") + _link("b") + _link("c"), _joint("j", "revolute", "a", "b") + _joint("k", "revolute", "c", "b"),
     "joint 'k': field 'child': link 'b' is already the child of joint 'j'"),
    (_link("a") + _link("b") + _link("a"), _joint("j", "revolute", "a", "b"), "link 'a': duplicate"),
])
def test_bad_urdf(links, joints, match):
    with pytest.raises(fm.SceneError, match=match):
        fio.from_urdf(_urdf(links, joints))


def test_bad_source():
    with pytest.raises(fm.SceneError, match="not well-formed"):
        fio.from_urdf("<robot><link name='a'></robot>")
    with pytest.raises(fm.SceneError, match="cannot read file"):
        fio.from_urdf("/nonexistent/robot.urdf")
    with pytest.raises(fm.SceneError, match="argument 'floating'"):
        fio.from_urdf(_urdf(_link("a"), ""), floating="fixed")


# ---- MJCF (flexmb.io.from_mjcf) against MuJoCo's own dynamics --------------------------------

MJCF = """<mujoco><compiler angle="radian"/><option gravity="0.3 -0.2 -9.81"/>
<worldbody>
 <body name="base" pos="0.1 -0.2 0.5" quat="0.9 0.1 -0.3 0.2"><freejoint name="root"/>
  <geom type="box" size="0.2 0.1 0.05" mass="3"/>
  <body name="arm" pos="0.2 0 0" euler="0.2 0.4 -0.1">
   <joint name="hinge" type="hinge" axis="0 1 1" pos="0.05 0 0.02" ref="0.4" damping="0.3"
          stiffness="2" springref="0.7"/>
   <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="0.8"/>
   <site name="arm_tip" pos="0.3 0 0"/>
   <body name="hand" pos="0.3 0 0" euler="0.3 0 0.2">
    <geom type="sphere" size="0.04" pos="0.02 0.01 0" mass="0.2"/>
   </body>
   <body name="wrist" pos="0.3 0 0.05">
    <joint name="wx" type="hinge" axis="1 0 0" pos="0.01 0 0"/>
    <joint name="wy" type="hinge" axis="0 1 0" pos="0 0.02 0"/>
    <geom type="box" size="0.05 0.03 0.02" pos="0.04 0 0" mass="0.3"/>
   </body>
  </body>
  <body name="slider" pos="-0.2 0 0">
   <joint name="slide" type="slide" axis="1 0.5 0" damping="0.1"/>
   <geom type="box" size="0.05 0.05 0.05" mass="0.5"/>
   <body name="ball_body" pos="0 0 -0.1">
    <joint name="ball" type="ball" pos="0 0 0.03"/>
    <geom type="ellipsoid" size="0.05 0.03 0.08" pos="0 0.01 -0.05" mass="0.4"/>
   </body>
  </body>
 </body>
</worldbody></mujoco>"""


def test_mjcf_matches_mujoco():
    """Free, hinge (anchor off the body origin, ref, spring, damper), slide, ball, a body with
    two hinges (a stand-in body of 1e-13 relative mass between them), a welded body and a site:
    accelerations at random states against ``mj_forward``, and the site and the welded body's
    origin against MuJoCo's positions."""
    mujoco = pytest.importorskip("mujoco")
    m = mujoco.MjModel.from_xml_string(MJCF)
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    model = fm.compile_scene(fio.from_mjcf(m, massless=1e-13))
    rng, d = np.random.default_rng(3), mujoco.MjData(m)
    QP, QV, QF, qacc, site, hand = [], [], [], [], [], []
    for _ in range(N):
        qpos = m.qpos0 + 0.7 * rng.normal(size=m.nq)
        for j in ("root", "ball"):
            a = m.jnt_qposadr[m.joint(j).id] + (3 if j == "root" else 0)
            qpos[a:a + 4] /= np.linalg.norm(qpos[a:a + 4])
        qvel, qfrc = rng.normal(size=m.nv), rng.normal(size=m.nv)
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = qpos, qvel, qfrc
        mujoco.mj_forward(m, d)
        QP.append(qpos), QV.append(qvel), QF.append(qfrc), qacc.append(d.qacc.copy())
        site.append(d.site_xpos[m.site("arm_tip").id].copy()), hand.append(d.xpos[m.body("hand").id].copy())
    state = fio.from_mujoco(model, m, np.array(QP), np.array(QV))
    effort = fio.from_mujoco_effort(model, m, np.array(QF))

    @jax.jit
    @jax.vmap
    def run(st, e):
        return fm.forward_dynamics(model, st, loads=fm.Loads(effort=e)).udot, fm.points(model, st)[0]

    udot, pts = run(state, effort)
    err = _rel(fio.to_mujoco_acceleration(model, m, udot), np.array(qacc))
    print(f"mjcf: max relative difference to MuJoCo qacc {err:.2e}")
    assert err < RTOL
    names = model.point_names
    assert _rel(pts[:, names.index("arm_tip")], np.array(site)) < RTOL
    assert _rel(pts[:, names.index("hand")], np.array(hand)) < RTOL
    qp, qv = fio.to_mujoco(model, m, state)
    np.testing.assert_allclose(qp, np.array(QP), atol=1e-13)
    np.testing.assert_allclose(qv, np.array(QV), atol=1e-13)


def test_bad_mjcf():
    pytest.importorskip("mujoco")
    body = "<body name='b'><joint name='h' type='hinge' {}/><geom size='0.1' mass='1'/></body>"
    cases = [
        (body.format("armature='0.1'"), "", "joint 'h': field 'armature'"),
        (body.format(""), "<equality><connect body1='b' anchor='0 0 0'/></equality>", "equality constraints"),
        ("<body name='b'><joint type='hinge'/><geom size='0.1' mass='1'/></body>", "", "body 'b': joint 0 has no name"),
    ]
    for world, extra, match in cases:
        xml = f"<mujoco><worldbody>{world}</worldbody>{extra}</mujoco>"
        with pytest.raises(fm.SceneError, match=match):
            fio.from_mjcf(xml)
    with pytest.raises(fm.SceneError, match="MuJoCo cannot compile"):
        fio.from_mjcf("<mujoco><worldbody><body><joint type='nonsense'/></body></worldbody></mujoco>")


def test_import_flexmb_does_not_load_mujoco():
    """``mujoco`` (and its GL modules) is imported by from_mjcf when called, not by ``import flexmb``."""
    code = "import flexmb, sys; assert 'mujoco' not in sys.modules, 'import flexmb loaded mujoco'"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_conversion_refuses_mismatched_models():
    links = _link("base") + _link("a") + _link("b")
    model = fm.compile_scene(fio.from_urdf(_urdf(links, _joint("j1", "revolute", "base", "a")
                                                 + _joint("j2", "revolute", "a", "b"))))
    state = model.state()
    other = pin.buildModelFromXML(_urdf(links, _joint("j1", "prismatic", "base", "a")
                                        + _joint("j2", "revolute", "a", "b")))
    with pytest.raises(fm.SceneError, match="joint 'j1' is a revolute joint in flexmb but a prismatic"):
        fio.to_pinocchio(model, other, state)
    renamed = pin.buildModelFromXML(_urdf(links, _joint("j1", "revolute", "base", "a")
                                          + _joint("k2", "revolute", "a", "b")))
    with pytest.raises(fm.SceneError, match="Pinocchio joint 'k2' has no flexmb joint"):
        fio.from_pinocchio(model, renamed, np.zeros(2), np.zeros(2))
