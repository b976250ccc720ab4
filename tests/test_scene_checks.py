"""Construction-time checks of physics that cannot hold (issue 18, item 4): zero stiffness in a
direction that has modes, far more modes than a run needs, and free coordinates that meet no
inertia. No JAX compiles: everything here is scene validation and NumPy discretisation."""

import warnings

import numpy as np
import pytest

import flexmb as fm
from flexmb import scenes


# --------------------------------------------------------------------------------------------
# 1. zero stiffness in a direction that has modes
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kw, match", [
    (dict(Iy=0, Iz=0, bending_y=2), r"body 'b': field 'Iz' is zero all along the beam, but its bending_y = 2 modes "
                                    r"deflect along y with stiffness E\*Iz"),
    (dict(Iy=1e-9, Iz=0, bending_y=2), r"body 'b': field 'Iz' .* bending_y = 2"),
    (dict(Iy=0, Iz=1e-9, bending_y=1, bending_z=1), r"body 'b': field 'Iy' .* bending_z = 1 modes deflect along z "
                                                    r"with stiffness E\*Iy"),
    (dict(Iz=lambda x: 0 * x, bending_y=1), r"body 'b': field 'Iz' is zero all along the beam"),
    (dict(J=0, torsion=1), r"body 'b': field 'J' is zero .* torsion = 1 modes twist with stiffness G\*J"),
    (dict(Iy=0, Iz=0, bending_y=0, torsion=2), r"body 'b': field 'J' \(by default Iy \+ Iz\) is zero .* torsion = 2"),
    (dict(Iy=0, Iz=0, J=1e-9, bending_y=0, torsion=1), r"body 'b': fields 'Iy' and 'Iz' are zero .* no polar inertia"),
])
def test_zero_stiffness_family_is_refused(kw, match):
    beam = fm.Beam("b", 1.0, **kw)
    with pytest.raises(fm.SceneError, match=match):
        beam.validated()
    with pytest.raises(fm.SceneError, match=match):  # at scene validation, before any discretisation
        fm.Scene([beam], [fm.Fixed("clamp", None, "b")]).validated()


def test_stiffness_where_the_modes_are_is_enough():
    # bending along y needs E Iz only: Iy = 0 is fine without bending_z
    fd = fm.Beam("b", 1.0, Iy=0, Iz=1e-9, bending_y=2).discretize()
    assert np.all(np.linalg.eigvalsh(fd.stiffness) > 0)
    # a property zero on part of the beam only
    fm.Beam("b", 1.0, Iz=lambda x: np.where(x < 0.3, 1e-9, 0.0), bending_y=1).validated()
    # a line (Iy = Iz = 0) with axial modes only
    fm.Beam("b", 1.0, Iy=0, Iz=0, bending_y=0, axial=2).discretize()
    # torsion with the default J = Iy + Iz > 0 although Iy = 0
    fm.Beam("b", 1.0, Iy=0, Iz=1e-9, bending_y=0, torsion=1).discretize()


def test_tether_needs_no_bending_stiffness():
    fd = fm.Tether("rope", 1.0, E=1e8, rho=1000, A=1e-5, Iy=0, Iz=0, bending_y=2, bending_z=1, axial=1).discretize()
    assert fd.n_modes == 4
    with pytest.raises(fm.SceneError, match="body 'rope': field 'E' must be positive"):  # E A > 0 for axial
        fm.Tether("rope", 1.0, E=lambda x: 0 * x, axial=1).validated()


# --------------------------------------------------------------------------------------------
# 2. far more modes than a run needs
# --------------------------------------------------------------------------------------------

def _warning_of(body):
    """The PhysicsWarning of ``body.discretize()``, raised as an error so that the (slow)
    discretisation stops there."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", fm.PhysicsWarning)
        with pytest.raises(fm.PhysicsWarning) as info:
            body.discretize()
    return str(info.value)


def test_many_beam_shapes_warn_with_counts_time_and_costs():
    msg = _warning_of(fm.Beam("blade", 1.0, bending_y=200, axial=2))
    assert msg.startswith("body 'blade': bending_y=200, axial=2 (202 modal coordinates)")
    assert "more than 24 shapes in bending_y" in msg
    # the beam functions are cached: 200 shapes discretise in about 0.3 s, not worth a number
    assert "Discretising it is quick (under a second" in msg and "takes about" not in msg
    assert "compile and run time of every simulation" in msg
    assert "stiffest frequency an explicit solver must resolve" in msg
    assert "shape 200 of bending_y vibrates about 1.1e+05 times faster than the first" in msg


def test_many_plate_functions_or_products_warn():
    msg = _warning_of(fm.Plate("panel", 1.0, 1.0, 0.01, modes_x=30, modes_y=3))
    assert msg.startswith("body 'panel': modes_x=30, modes_y=3 (90 modal coordinates)")
    assert "more than 24 shapes in modes_x" in msg
    # every direction within the limit, but more than 64 products
    msg = _warning_of(fm.Plate("panel2", 1.0, 1.0, 0.01, modes_x=9, modes_y=8))
    assert "(72 modal coordinates)" in msg and "more than 64 modal coordinates" in msg
    # only past several hundred modes does discretising take seconds (1200 modes: about 3 s)
    msg = _warning_of(fm.Plate("panel3", 1.0, 1.0, 0.01, modes_x=20, modes_y=20, membrane_x=20, membrane_y=20))
    assert msg.startswith("body 'panel3': modes_x=20, modes_y=20, membrane_x=20, membrane_y=20 (1200 modal coordinates)")
    seconds = float(msg.split("Discretising it takes about ")[1].split(" s")[0])
    assert 1 < seconds < 10
    assert "compile and run time of every simulation" in msg


def test_many_shapes_warning_points_at_the_callers_line():
    rope = fm.Tether("rope", 1.0, E=1e8, rho=1000, A=1e-5, bending_y=30, axial=1)  # string shapes: cheap
    with pytest.warns(fm.PhysicsWarning, match="body 'rope': bending_y=30, axial=1") as rec:
        fd = rope.discretize()
    assert fd.n_modes == 31 and rec[0].filename == __file__
    scene = fm.Scene([rope], [fm.Fixed("top", None, "rope")])
    with pytest.warns(fm.PhysicsWarning, match="body 'rope'") as rec:
        fm.compile_scene(scene)
    assert [w.filename for w in rec if issubclass(w.category, fm.PhysicsWarning)] == [__file__]


def test_normal_bodies_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fm.Beam("b", 1.0, bending_y=3, axial=3).discretize()
        fm.Tether("rope", 1.0, E=1e8, rho=1000, A=1e-5, bending_y=24, axial=2).discretize()  # at the limit
        fm.Plate("p", 1.0, 1.0, 0.01, modes_x=3, modes_y=3).discretize()


# --------------------------------------------------------------------------------------------
# 3. free coordinates that meet no inertia
# --------------------------------------------------------------------------------------------

def _rod(name="rod"):
    """A beam that is a line (mass points on its axis): no inertia about x."""
    return fm.Beam(name, 1.0, Iy=0, Iz=0, bending_y=0, axial=1)


def _point(name="pt", at=(1.0, 0.0, 0.0)):
    """A point mass with one (axial) mode."""
    return fm.ModalBody(name, [at], [2.0], np.array([[[1.0], [0.0], [0.0]]]), [[1.0]])


@pytest.mark.parametrize("joint, match", [
    (fm.Revolute("hinge", None, "rod", axis=(1, 0, 0)),
     r"joint 'hinge': body 'rod' \(which carries no other body\) has no inertia resisting rotation about the "
     r"axis \[1, 0, 0\] \(joint frame\), a motion the joint leaves free \(rates of its coordinates \{angle: 1\}\)"),
    (fm.Spherical("ball", None, "rod"), r"joint 'ball': body 'rod' .* rotation about the axis \[1, 0, 0\]"),
    (fm.Free("float", "rod"), r"joint 'float': body 'rod' .* rotation about the axis \[1, 0, 0\]"),
    (fm.Universal("cardan", None, "rod", axis1=(0, 0, 1), axis2=(1, 0, 0)),
     r"joint 'cardan': body 'rod' .* rotation about the axis \[1, 0, 0\] .*\{angle2: 1\}"),
    (fm.General("g", None, "rod", rotations="xy", euler=True), r"joint 'g': body 'rod' .* rotation about"),
])
def test_line_body_free_to_turn_about_its_line_is_refused(joint, match):
    with pytest.raises(fm.SceneError, match=match):
        fm.Scene([_rod()], [joint]).validated()


def test_point_mass_free_to_turn_about_itself_is_refused():
    with pytest.raises(fm.SceneError, match=r"joint 'slide': body 'pt' .* translation along \[0, -?1, 0\] combined "
                                            r"with rotation about \[0, 0, -?1\] .*\{y: -?1, rz: -?1\}"):
        fm.Scene([_point()], [fm.General("slide", None, "pt", translations="y", rotations="z")]).validated()
    with pytest.raises(fm.SceneError, match=r"joint 'f': body 'pt' .* rotation about .*\{rotation\}"):
        fm.Scene([_point(at=(0.0, 0.0, 0.0))], [fm.Free("f", "pt")]).validated()


def test_subtree_without_inertia_names_the_joint_and_the_bodies():
    # a line welded to a point on its axis is still a line: the hinge about it carries no inertia
    bodies = [_rod("rod"), _point("pt", at=(0.5, 0.0, 0.0))]
    joints = [fm.Revolute("hinge", None, "rod", axis=(1, 0, 0)), fm.Fixed("weld", "rod", "pt", position=(1, 0, 0))]
    with pytest.raises(fm.SceneError, match=r"joint 'hinge': body 'rod' and the body it carries \('pt'\) have no "
                                            r"inertia resisting rotation about the axis \[1, 0, 0\]"):
        fm.Scene(bodies, joints).validated()


def test_inertia_in_the_subtree_or_locked_and_prescribed_motions_are_fine():
    rod = _rod()
    # the line turning about another axis, or about its own with the angle prescribed
    for joint in (fm.Revolute("hinge", None, "rod", axis=(0, 0, 1)),
                  fm.Revolute("hinge", None, "rod", axis=(1, 0, 0), prescribed={"angle": lambda t: t}),
                  fm.Prismatic("slide", None, "rod", axis=(1, 0, 0)),
                  fm.Fixed("weld", None, "rod")):
        fm.Scene([rod], [joint]).validated()
    # the line carrying a body with inertia about its axis
    tip = fm.Body("tip", 0.1, inertia=np.diag([1e-4, 1e-4, 1e-4]))
    fm.Scene([rod, tip], [fm.Spherical("ball", None, "rod"),
                          fm.Fixed("weld", "rod", "tip", position=(1, 0, 0))]).validated()
    # a point mass turning about an axis away from it (parallel-axis term)
    fm.Scene([_point()], [fm.Revolute("hinge", None, "pt", axis=(0, 0, 1))]).validated()


def test_light_cross_between_two_revolutes_with_a_heavy_child():
    cross = fm.Body("cross", 1e-9, inertia=1e-15)
    arm = fm.Body("arm", 5.0, com=(0, 0, -1), inertia=np.diag([0.4, 0.4, 0.01]))
    sc = fm.Scene([cross, arm], [fm.Revolute("j1", None, "cross", axis=(1, 0, 0)),
                                 fm.Revolute("j2", "cross", "arm", axis=(0, 1, 0))])
    sc.validated()
    # ... and the same with a line as the child, along the first axis: still inertia about both
    sc = fm.Scene([cross, _rod("arm")], [fm.Revolute("j1", None, "cross", axis=(0, 0, 1)),
                                         fm.Revolute("j2", "cross", "arm", axis=(0, 1, 0))])
    sc.validated()


def test_light_body_in_a_heavy_scene_is_no_error():
    """The tolerance is relative to the subtree's own inertia: a small sensor on a large base is
    not singular (its blocks are solved on their own scale)."""
    base = fm.Body("base", 1e4, inertia=1e4)
    sensor = fm.Body("sensor", 1e-3, inertia=np.diag([1e-9, 2e-9, 2.5e-9]))
    fm.Scene([base, sensor], [fm.Free("float", "base"), fm.Spherical("ball", "base", "sensor", position=(1, 0, 0))]
             ).validated()


def test_mass_properties_are_those_of_the_discretised_body():
    """The inertia check sees what the model gets, without computing any mode."""
    beam = fm.Beam("b", 1.2, A=lambda x: 1e-4 * (1 + x), Iy=1e-9, Iz=3e-9, bending_y=1, axial=1)
    for body in (beam, fm.Tether("rope", 2.0, A=1e-5, bending_y=2, axial=1),
                 fm.Plate("p", 1.0, 0.5, 0.01, modes_x=2, modes_y=1), _point()):
        for got, want in zip(body.mass_properties(), body.discretize().rigid_properties()):
            np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-14 * np.abs(want).max())


def test_example_scenes_pass():
    for sc in (scenes.chain(5), scenes.binary_tree(7), scenes.star(4), scenes.four_bar(),
               scenes.random_tree(12, seed=3), scenes.random_tree(12, seed=4, topology="chain")):
        sc.validated()
