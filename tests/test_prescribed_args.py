"""Prescribed motions with parameters (``prescribed_args``): ``fn(t, args)`` with the args a
traced leaf of the model, so a new value neither rebuilds the model nor recompiles, and
derivatives with respect to it work. Expected values: closed forms, the closure form of the
same law, central finite differences."""

import contextlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb.core import joint_coordinates

RATE = 2.0


def spin_up(t, a):
    return 0.5 * a["rate"] * t**2


def _scene(prescribed, prescribed_args=None):
    """A prescribed hub driving one rigid link on a pin across the hub axis (under gravity)."""
    hub = fm.Body("hub", 2.0, inertia=np.diag([1.0, 1.2, 0.8]))
    arm = fm.Body("arm", 1.0, com=(0.5, 0.0, 0.1), inertia=np.diag([0.01, 0.1, 0.1]))
    joints = [fm.Revolute("drive", None, "hub", (0, 0, 1), prescribed=prescribed,
                          prescribed_args=prescribed_args),
              fm.Revolute("pin", "hub", "arm", (0, 1, 0), position=(0.3, 0.0, 0.0), stiffness=5.0)]
    return fm.Scene([hub, arm], joints, fm.UniformGravity((0.0, 0.0, -9.81)))


@pytest.fixture(scope="module")
def model():
    return fm.compile_scene(_scene({"angle": spin_up}, {"rate": RATE}))


@pytest.fixture(scope="module")
def state(model):
    return model.state(q={"pin": {"angle": 0.4}}, u={"pin": {"angle": -0.3}})


@contextlib.contextmanager
def count_compiles():
    """Counts JAX's tracing and compilation events (``jax.monitoring``) while active."""
    events = []

    def listener(name, duration, **kwargs):
        if name.startswith("/jax/core/compile/"):
            events.append(name)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield events
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def test_joint_coordinates_follow_the_closed_form(model, state):
    """Value, rate and acceleration of ``0.5 r t^2`` are ``0.5 r t^2``, ``r t`` and ``r``, with
    the compiled rate and with one set by ``replace_prescribed_args``; a Prismatic slider and a
    General joint take their args the same way."""
    s = int(model.topo.names.slot_of_body[model.body_index("hub")])
    for r, m in ((RATE, model), (-0.7, fm.replace_prescribed_args(model, "drive", {"rate": -0.7}))):
        assert float(m.prescribed_args["drive"]["rate"]) == r
        for t in (0.0, 0.3, 1.7):
            c = joint_coordinates(m, state, t)
            assert abs(float(c.q[s, 3]) - 0.5 * r * t**2) < 1e-14
            assert abs(float(c.qd[s, 3]) - r * t) < 1e-14
            assert abs(float(c.qdd_prescribed[s, 3]) - r) < 1e-14
    # an amplitude and frequency on a slider; one args pytree shared by two General coordinates
    osc = lambda t, a: a["amp"] * jnp.sin(a["w"] * t)  # noqa: E731
    body = fm.Body("cart", 1.0)
    for joint in (fm.Prismatic("rail", None, "cart", (1, 0, 0), prescribed=osc,
                               prescribed_args={"amp": 0.2, "w": 3.0}),
                  fm.General("plane", None, "cart", translations="xy",
                             prescribed={"x": osc, "y": lambda t, a: a["amp"] * t},
                             prescribed_args={"amp": 0.2, "w": 3.0})):
        m = fm.compile_scene(fm.Scene([body], [joint], fm.NoGravity()))
        c = joint_coordinates(m, m.state(), 0.4)  # slot 0: the slider's "disp", the plane's "x"
        np.testing.assert_allclose([float(c.q[0, 0]), float(c.qd[0, 0]), float(c.qdd_prescribed[0, 0])],
                                   [0.2 * np.sin(1.2), 0.6 * np.cos(1.2), -1.8 * np.sin(1.2)], rtol=1e-14)
        if joint.kind == "general":
            np.testing.assert_allclose([float(c.q[0, 1]), float(c.qd[0, 1]), float(c.qdd_prescribed[0, 1])],
                                       [0.08, 0.2, 0.0], rtol=1e-14, atol=1e-15)


def test_same_physics_as_the_closure_form(model, state):
    closure = fm.compile_scene(_scene({"angle": lambda t: 0.5 * RATE * t**2}))
    for t in (0.0, 0.6):
        a = fm.forward_dynamics(model, state, t)
        b = fm.forward_dynamics(closure, state, t)
        np.testing.assert_allclose(a.udot, b.udot, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.multipliers, b.multipliers, rtol=0, atol=1e-12)
        assert abs(float(a.actuator_effort(model)[("drive", "angle")])) > 1e-3


def test_new_rate_does_not_recompile(model, state):
    """The public ``forward_dynamics`` (jitted, the model a traced argument) runs a new rate
    without tracing or compiling; a rebuilt model with a new closure does both (the counter
    sees compiles)."""
    t = 0.6
    before = fm.forward_dynamics(model, state, t)  # compiles (or reuses this module's program)
    faster = fm.replace_prescribed_args(model, "drive", {"rate": 3.5})
    with count_compiles() as events:
        after = fm.forward_dynamics(faster, state, t)
    assert events == []
    assert np.abs(np.asarray(after.udot) - np.asarray(before.udot)).max() > 1e-3
    # the same numbers as a model built for that rate (a new closure: it traces and compiles)
    rebuilt = fm.compile_scene(_scene({"angle": lambda tt: 0.5 * 3.5 * tt**2}))
    with count_compiles() as events:
        ref = fm.forward_dynamics(rebuilt, state, t)
    np.testing.assert_allclose(after.udot, ref.udot, rtol=0, atol=1e-12)
    assert events, "the compile counter saw no compile of a new model structure"


def test_gradient_with_respect_to_the_rate(model, state):
    """d(final link angle)/d(rate) through ``simulate`` equals a central finite difference."""
    i = model.q_slice("pin", "angle").start

    def final_angle(rate):
        m = fm.replace_prescribed_args(model, "drive", {"rate": rate})
        return fm.simulate(m, state, 0.2, n_save=3, outputs=False, audit=False).q[-1, i]

    g = float(jax.grad(final_angle)(RATE))
    h = 1e-4
    fd = (float(final_angle(RATE + h)) - float(final_angle(RATE - h))) / (2 * h)
    assert abs(fd) > 1e-4  # the spin-up tilts the link (about 1.8e-4 rad per unit rate by t = 0.2)
    np.testing.assert_allclose(g, fd, rtol=1e-5)


def test_bad_prescribed_args_name_the_joint(model):
    # args on a joint with no prescribed coordinate
    hub, arm = fm.Body("hub", 1.0, inertia=np.eye(3)), fm.Body("arm", 1.0, com=(0.5, 0, 0))
    joints = [fm.Revolute("drive", None, "hub", (0, 0, 1), prescribed=lambda t: t),
              fm.Revolute("pin", "hub", "arm", (0, 1, 0), prescribed_args={"rate": 1.0})]
    with pytest.raises(fm.SceneError, match="joint 'pin': field 'prescribed_args'.*no prescribed coordinate"):
        fm.compile_scene(fm.Scene([hub, arm], joints))
    # leaves that are not real finite numbers
    for bad, why in (({"rate": np.nan}, "NaN or inf"), ({"rate": "fast"}, "real number"),
                     ({"rate": None}, "real number"), ({"rate": [1.0, np.inf]}, "NaN or inf")):
        with pytest.raises(fm.SceneError, match=rf"joint 'drive': field 'prescribed_args'\['rate'\].*{why}"):
            fm.compile_scene(_scene({"angle": spin_up}, bad))
    # a function of t alone given args, and a function of (t, args) given none
    with pytest.raises(fm.SceneError, match="joint 'drive': prescribed 'angle' must take \\(t, args\\)"):
        fm.compile_scene(_scene({"angle": lambda t: t}, {"rate": 1.0}))
    with pytest.raises(fm.SceneError, match="joint 'drive': prescribed 'angle' takes \\(t, args\\)"):
        fm.compile_scene(_scene({"angle": spin_up}))
    # replacing: wrong keys, wrong shape, NaN, a joint without args, an unknown joint
    with pytest.raises(fm.SceneError, match=r"joint 'drive': args must have the compiled keys \['rate'\]"):
        fm.replace_prescribed_args(model, "drive", {"speed": 1.0})
    with pytest.raises(fm.SceneError, match=r"joint 'drive' args\['rate'\] must have shape \(\)"):
        fm.replace_prescribed_args(model, "drive", {"rate": np.array([1.0, 2.0])})
    with pytest.raises(fm.SceneError, match=r"joint 'drive': args must have the compiled keys \['rate'\], structure"):
        fm.replace_prescribed_args(model, "drive", {"rate": [1.0, 2.0]})  # a list is a pytree node
    with pytest.raises(fm.SceneError, match=r"joint 'drive' args\['rate'\] is NaN or inf"):
        fm.replace_prescribed_args(model, "drive", {"rate": np.nan})
    with pytest.raises(fm.SceneError, match="joint 'pin' has no prescribed_args"):
        fm.replace_prescribed_args(model, "pin", {"rate": 1.0})
    with pytest.raises(fm.SceneError, match="unknown joint 'crank'"):
        fm.replace_prescribed_args(model, "crank", {"rate": 1.0})
    # a value set around the API is caught by check_model
    bad = eqx.tree_at(lambda m: m.prescribed_args["drive"]["rate"], model, jnp.asarray(np.nan))
    with pytest.raises(fm.SceneError, match=r"joint 'drive' field 'prescribed_args'\['rate'\] is NaN or inf"):
        fm.check_model(bad)
    fm.check_model(model)
    # a model without args has an empty dict
    assert fm.compile_scene(_scene({"angle": lambda t: t})).prescribed_args == {}
