"""The compiled model's public structure (flexmb/model): the declared Topology records, the
state layout offered to users (names, offsets, State <-> dict) and the named Trajectory."""

import dataclasses
import pathlib
import re

import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb import model as fmodel
from flexmb import scenes

PACKAGE = pathlib.Path(fm.__file__).parent


def _mixed_scene():
    """A free base (quaternion), a hinge, a universal joint and a beam with two modes."""
    base = fm.Body("base", 2.0, inertia=np.diag([0.1, 0.2, 0.3]), points={"nose": (0.3, 0, 0)})
    arm = fm.Body("arm", 1.0, com=(0.5, 0, 0), inertia=np.diag([1e-3, 0.1, 0.1]))
    beam = fm.Beam("beam", 1.0, E=7e10, rho=2700, A=1e-4, Iy=1e-9, Iz=2e-9, bending_y=2, points={"tip": 1.0})
    joints = [fm.Free("fly", "base"), fm.Revolute("hinge", "base", "arm", axis=(0, 0, 1)),
              fm.Universal("wrist", "arm", "beam", (0, 0, 1), (0, 1, 0), position=(1, 0, 0))]
    return fm.Scene([base, arm, beam], joints, fm.NoGravity())


@pytest.fixture(scope="module")
def model():
    return fm.compile_scene(_mixed_scene())


def test_every_declared_topology_field_is_read():
    """Each field of the records is read somewhere in the package (``.field``: a declaration
    is ``field: type``)."""
    sources = "\n".join(p.read_text() for p in PACKAGE.rglob("*.py"))
    records = (fmodel.TreeLayout, fmodel.Names, fmodel.StateIndex, fmodel.FlexLayout, fmodel.CutLayout,
               fmodel.Topology)
    unread = [f"{r.__name__}.{f.name}" for r in records for f in dataclasses.fields(r)
              if not re.search(rf"\.{f.name}\b", sources)]
    assert not unread, unread


def test_topology_is_static_and_hashed_by_identity(model):
    other = fm.compile_scene(_mixed_scene())
    assert model.topo != other.topo and hash(model.topo) == hash(model.topo)
    assert model.topo.tree.S == model.topo.tree.L * model.topo.tree.W


def test_names_offsets_and_indices(model):
    """q and u offsets agree with the per-entry names; indices name what they index."""
    q_names, u_names = model.q_names(), model.coordinate_names()
    assert len(q_names) == model.nq and len(u_names) == model.nv
    assert q_names[model.q_slice("fly", "rotation")] == (("fly", "rotation"),) * 4
    assert u_names[model.u_slice("fly", "rotation")] == (("fly", "rotation"),) * 3
    for key in set(u_names):
        assert all(u_names[i] == key for i in range(model.nv)[model.u_slice(*key)])
    assert ("beam", "bend_y1") in set(q_names)
    assert model.joint_names[model.joint_index("wrist")] == "wrist"
    assert model.body_names[model.body_index("arm")] == "arm"
    assert model.point_names[model.point_index("tip")] == "tip"
    for bad in (lambda: model.q_slice("hinge", "nope"), lambda: model.joint_index("nope")):
        with pytest.raises(fm.SceneError, match="nope"):
            bad()


def test_state_dict_round_trip(model):
    state = scenes.random_state(model, 3)
    d = model.state_dict(state)
    assert set(d["q"]) == {"fly", "hinge", "wrist", "beam"}
    back = model.state(**d)
    np.testing.assert_allclose(back.q, state.q, rtol=0, atol=1e-15)
    np.testing.assert_allclose(back.u, state.u, rtol=0, atol=0)
    np.testing.assert_allclose(d["q"]["hinge"]["angle"], state.q[model.q_slice("hinge", "angle")][0])


def test_trajectory_named_fields(model):
    state = model.state(u={"hinge": {"angle": 1.0}})
    traj = fm.simulate(model, state, 0.05, n_save=3)
    assert traj.body_names == model.body_names and traj.cut_names == ()
    np.testing.assert_allclose(traj.coordinate("hinge", "angle", rate=True),
                               traj.u[:, model.u_slice("hinge", "angle")][:, 0])
    pos, att = traj.body("arm")
    assert pos.shape == (3, 3) and att.shape == (3, 3, 3)
    assert traj.point("tip").shape == (3, 3)
    with pytest.raises(fm.SceneError, match="unknown point"):
        traj.point("nope")
    np.testing.assert_allclose(jnp.linalg.norm(traj.q[:, model.q_slice("fly", "rotation")], axis=-1), 1.0,
                               atol=1e-12)
