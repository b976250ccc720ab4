"""Bad input, tried as a new user would: every case gives an error of a named type whose
message names the argument, joint, body or coordinate, or a warning that does; no public
function returns NaN from finite-looking input without raising (docs/checks.md).

One hinge pendulum ``m`` (and a beam on a prescribed hub for the flexible cases); each
expected message fragment is what a user must be told, not a snapshot of our output."""

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb import scenes


@pytest.fixture(scope="module")
def m():
    return fm.compile_scene(scenes.chain(1))


@pytest.fixture(scope="module")
def s(m):
    return m.state({"hinge0": {"angle": 0.3}})


@pytest.fixture(scope="module")
def free_body():
    b = fm.Body("box", 2.0, inertia=np.diag([1.0, 2.0, 3.0]), points={"corner": (0.1, 0.2, 0.3)})
    return fm.compile_scene(fm.Scene([b], [fm.Free("float", "box")], fm.NoGravity()))


@pytest.fixture(scope="module")
def spun():
    """A hub prescribed ``angle = 0.5 t^2`` with a pendulum hinged on it."""
    hub = fm.Body("hub", 1.0, inertia=np.eye(3))
    arm = fm.Body("arm", 1.0, com=(0.5, 0, 0), inertia=np.eye(3) * 0.1)
    joints = [fm.Revolute("spin", None, "hub", (0, 0, 1), prescribed={"angle": lambda t: 0.5 * t**2}),
              fm.Revolute("pin", "hub", "arm", (0, 1, 0))]
    return fm.compile_scene(fm.Scene([hub, arm], joints))


def nan_state(m, field="q"):
    q, u = jnp.zeros(m.nq), jnp.zeros(m.nv)
    return fm.State(q.at[0].set(jnp.nan), u) if field == "q" else fm.State(q, u.at[0].set(jnp.nan))


# ---- inputs at the API boundary --------------------------------------------------------------

@pytest.mark.parametrize("field", ["q", "u"])
def test_nan_state_names_coordinate(m, field):
    with pytest.raises(fm.SceneError, match=rf"state.{field}\[0\] \(joint 'hinge0', coordinate 'angle'\)"):
        fm.forward_dynamics(m, nan_state(m, field))


def test_nan_effort_names_coordinate(m, s):
    with pytest.raises(fm.SceneError, match=r"loads.effort\[0\] \(joint 'hinge0'"):
        fm.forward_dynamics(m, s, 0.0, fm.Loads(effort=jnp.array([jnp.nan])))


def test_nan_point_force_and_body_torque_name_point_and_body(m, s):
    with pytest.raises(fm.SceneError, match="point 'link0_tip'"):
        fm.forward_dynamics(m, s, 0.0, fm.Loads(point_force=jnp.full((1, 3), jnp.nan)))
    with pytest.raises(fm.SceneError, match="body 'link0'"):
        fm.forward_dynamics(m, s, 0.0, fm.Loads(body_torque={"link0": [0.0, jnp.inf, 0.0]}))


def test_nan_time(m, s):
    with pytest.raises(fm.SceneError, match="time t is NaN"):
        fm.forward_dynamics(m, s, float("nan"))


def test_nan_prescribed_motion_names_joint():
    hub = fm.Body("hub", 1.0, inertia=np.eye(3))
    arm = fm.Body("arm", 1.0, com=(0.5, 0, 0), inertia=np.eye(3) * 0.1)
    joints = [fm.Revolute("spin", None, "hub", (0, 0, 1), prescribed={"angle": lambda t: jnp.sqrt(t - 1.0)}),
              fm.Revolute("pin", "hub", "arm", (0, 1, 0))]
    model = fm.compile_scene(fm.Scene([hub, arm], joints))
    fm.forward_dynamics(model, model.state(), 2.0)  # legal where sqrt is real
    with pytest.raises(fm.SceneError, match="prescribed motion of joint 'spin' coordinate 'angle'"):
        fm.forward_dynamics(model, model.state(), 0.5)


def test_zero_and_non_unit_quaternion(free_body):
    q = free_body.state().q
    i = free_body.q_slice("float", "rotation")
    for bad in (jnp.zeros(4), jnp.array([2.0, 0, 0, 0])):
        st = fm.State(q.at[i].set(bad), jnp.zeros(free_body.nv))
        with pytest.raises(fm.SceneError, match="joint 'float' coordinate 'rotation' is not a unit quaternion"):
            fm.forward_dynamics(free_body, st)
    # hand-typed values within QUAT_NORM_TOL pass
    st = fm.State(q.at[i].set(jnp.array([0.7071, 0.7071, 0, 0])), jnp.zeros(free_body.nv))
    assert np.all(np.isfinite(fm.forward_dynamics(free_body, st).udot))


def test_lists_and_integers_are_converted(m, s):
    ref = fm.forward_dynamics(m, s).udot
    for st in (fm.State([0.3], [0.0]), fm.State(np.array([0.3]), np.array([0]))):
        assert jnp.issubdtype(st.q.dtype, jnp.floating) and jnp.issubdtype(st.u.dtype, jnp.floating)
        np.testing.assert_allclose(fm.forward_dynamics(m, st).udot, ref, rtol=1e-14)
    # integer arrays were a jacfwd error
    assert np.all(np.isfinite(fm.forward_dynamics(m, fm.State(jnp.array([0]), jnp.array([0]))).udot))


def test_state_shape_and_type_errors(m):
    with pytest.raises(fm.SceneError, match="field 'q' must have trailing shape"):
        fm.forward_dynamics(m, fm.State(jnp.zeros(2), jnp.zeros(1)))
    with pytest.raises(fm.SceneError, match="expected a flexmb.State"):
        fm.forward_dynamics(m, (jnp.zeros(1), jnp.zeros(1)))
    with pytest.raises(fm.SceneError, match="field 'u' must be a real floating array"):
        fm.forward_dynamics(m, fm.State(jnp.zeros(1), jnp.zeros(1, complex)))


def test_loads_by_name_match_arrays(m, s, free_body):
    by_array = fm.forward_dynamics(m, s, 0.0, fm.Loads(effort=jnp.array([0.7]), body_torque=jnp.array([[0.0, 1.0, 0.0]])))
    by_name = fm.forward_dynamics(m, s, 0.0, fm.Loads(effort={"hinge0": 0.7}, body_torque={"link0": [0.0, 1.0, 0.0]}))
    np.testing.assert_allclose(by_name.udot, by_array.udot, rtol=1e-14)
    f = jnp.array([[1.0, -2.0, 0.5]])
    st = free_body.state()
    np.testing.assert_allclose(fm.forward_dynamics(free_body, st, 0.0, fm.Loads(point_force={"corner": f[0]})).udot,
                               fm.forward_dynamics(free_body, st, 0.0, fm.Loads(point_force=f)).udot, rtol=1e-14)


def test_loads_name_errors(m, s):
    with pytest.raises(fm.SceneError, match="unknown body 'arm'"):
        fm.forward_dynamics(m, s, 0.0, fm.Loads(body_torque={"arm": [0.0, 1.0, 0.0]}))
    with pytest.raises(fm.SceneError, match="unknown point 'tip'"):
        fm.forward_dynamics(m, s, 0.0, fm.Loads(point_force={"tip": [0.0, 1.0, 0.0]}))
    with pytest.raises(fm.SceneError, match="'body_torque' entry 'link0' needs 3 values"):
        fm.forward_dynamics(m, s, 0.0, fm.Loads(body_torque={"link0": [1.0, 2.0]}))
    with pytest.raises(fm.SceneError, match="joint 'hinge0' has no free coordinate 'rx'"):
        fm.forward_dynamics(m, s, 0.0, fm.Loads(effort={"hinge0": {"rx": 1.0}}))
    with pytest.raises(fm.SceneError, match=r"field 'effort' must have shape \(1,\)"):
        fm.forward_dynamics(m, s, 0.0, fm.Loads(effort=[1.0, 2.0]))
    with pytest.raises(fm.SceneError, match="expected a flexmb.Loads"):
        fm.forward_dynamics(m, s, 0.0, {"effort": jnp.ones(1)})


# ---- parameters ---------------------------------------------------------------------------

@pytest.mark.parametrize("field,value,why", [
    ("mass", -1.0, "must be non-negative"),
    ("mass", float("nan"), "NaN or inf"),
    ("inertia", np.diag([1.0, -1.0, 1.0]), "not positive semi-definite"),
    ("inertia", np.array([[1.0, 0.5, 0], [0, 1.0, 0], [0, 0, 1.0]]), "not symmetric"),
    ("inertia", np.diag([1.0, 1.0, 3.0]), "triangle inequality"),
    ("damping", -np.ones(6), "must be non-negative"),
    ("joint_orientation", 2 * np.eye(3), "not a rotation"),
])
def test_replace_body_param_refuses_non_physical(m, field, value, why):
    with pytest.raises(fm.SceneError, match=rf"body 'link0' field '{field}' .*{why}"):
        fm.replace_body_param(m, field, "link0", value)


def test_replace_body_param_inside_jit_is_checked(m, s):
    f = eqx.filter_jit(lambda mass: fm.forward_dynamics(fm.replace_body_param(m, "mass", "link0", mass), s).udot)
    assert np.all(np.isfinite(f(jnp.asarray(2.0))))
    with pytest.raises(Exception, match="body 'link0' field 'mass'"):
        jax.block_until_ready(f(jnp.asarray(-2.0)))
    with pytest.raises(fm.SceneError, match="unknown field 'masss'"):
        fm.replace_body_param(m, "masss", "link0", 1.0)
    with pytest.raises(fm.SceneError, match="must have shape"):
        fm.replace_body_param(m, "inertia", "link0", np.eye(2))


def test_nan_parameter_set_behind_our_back_is_named(m, s):
    bad = eqx.tree_at(lambda mm: mm.inertia, m, m.inertia.at[int(m.topo.names.slot_of_body[0])].set(jnp.nan))
    with pytest.raises(fm.SceneError, match="body 'link0' field 'inertia' is NaN or inf"):
        fm.forward_dynamics(bad, s)
    with pytest.raises(fm.SceneError, match="body 'link0' field 'inertia'"):
        fm.check_model(bad)
    fm.check_model(m)  # a compiled model passes


# ---- inside traced code -------------------------------------------------------------------

def test_traced_checks_name_the_input(m):
    f = eqx.filter_jit(lambda st: fm.forward_dynamics(m, st).udot)
    with pytest.raises(Exception, match=r"state.q\[0\] \(joint 'hinge0', coordinate 'angle'\) is NaN"):
        jax.block_until_ready(f(nan_state(m)))
    batch = fm.State(jnp.array([[0.1], [jnp.nan]]), jnp.zeros((2, 1)))
    with pytest.raises(Exception, match=r"state.q\[0\]"):
        jax.block_until_ready(eqx.filter_jit(jax.vmap(lambda st: fm.forward_dynamics(m, st).udot))(batch))


def test_runtime_checks_switch(m):
    with fm.runtime_checks(False):
        assert not fm.runtime_checks.enabled()
        assert np.isnan(fm.forward_dynamics(m, nan_state(m)).udot).all()
    assert fm.runtime_checks.enabled()
    with pytest.raises(fm.SceneError):
        fm.forward_dynamics(m, nan_state(m))


def test_gimbal_lock_is_a_simulation_error():
    b = fm.Body("b", 1.0, inertia=np.diag([1.0, 2.0, 3.0]))
    model = fm.compile_scene(fm.Scene([b], [fm.Spherical("ball", None, "b", euler=True)], fm.NoGravity()))
    st = model.state({"ball": {"ry": np.pi / 2}})  # the middle angle
    with pytest.raises(fm.SimulationError, match="joint 'ball': the Euler-angle attitude is singular"):
        fm.forward_dynamics(model, st)
    # a simulation through it: the same error, without JAX's stack in the message
    # (fixed steps that land on the singular attitude at t = pi / 4)
    sat = fm.compile_scene(fm.Scene([b], [fm.Free("float", "b", euler=True)]))
    spin = sat.state(u={"float": {"ry": 2.0}})
    with pytest.raises(fm.SimulationError, match="^simulate: joint 'float': the Euler-angle attitude is singular"):
        fm.simulate(sat, spin, np.pi / 2, ts=jnp.array([0.0, np.pi / 2]), adaptive=False, dt0=np.pi / 200,
                    outputs=False)
    # adaptive steps that jump over the narrow window around 90 degrees: the sign change of the
    # middle angle's cosine stops the solve at its root, the quarter turn t = pi / 4 (2 rad/s)
    ball = model.state(u={"ball": {"ry": 2.0}})
    with pytest.raises(fm.SimulationError, match=r"joint 'ball': the Euler-angle attitude is singular.*t = 0\.785398"):
        fm.simulate(model, ball, 2.0, n_save=5, outputs=False)
    # with throw=False: the partial trajectory, its status and reason, no exception
    tr = fm.simulate(model, ball, 2.0, n_save=5, outputs=False, throw=False)
    assert int(tr.status) != 0 and "gimbal lock" in tr.reasons[int(tr.reason)]
    assert abs(float(tr.failed_at) - np.pi / 4) < 1e-9
    np.testing.assert_allclose(np.asarray(tr.q)[:2, 1], [0.0, 1.0], atol=1e-9)   # saved before the lock
    assert np.all(np.isnan(np.asarray(tr.q)[2:]))


# ---- simulate -------------------------------------------------------------------------------

@pytest.mark.parametrize("kw,match", [
    (dict(t1=float("nan")), "argument 't1' must be finite"),
    (dict(t1=1.0, t0=float("inf")), "argument 't0' must be finite"),
    (dict(t1=1.0, rtol=-1e-6), "argument 'rtol' must be positive"),
    (dict(t1=1.0, atol=-1e-6), "argument 'atol' must be non-negative"),
    (dict(t1=1.0, n_save=0), "argument 'n_save' must be at least 2"),
    (dict(t1=1.0, n_save=2.5), "argument 'n_save' must be an integer"),
    (dict(t1=1.0, max_steps=0), "argument 'max_steps' must be at least 1"),
    (dict(t1=1.0, ts=[0.0, 2.0]), "argument 'ts' has times outside"),
    (dict(t1=1.0, ts=[0.5, 0.2]), "argument 'ts' must run from t0"),
    (dict(t1=1.0, dt0=-0.1), "argument 'dt0' must be non-zero with the sign"),
    (dict(t1=1.0, solver="rk5"), "argument 'solver': unknown Diffrax solver 'rk5'"),
    (dict(t1=1.0, controls=3.0), "argument 'controls' must be a function"),
])
def test_simulate_argument_errors(m, s, kw, match):
    with pytest.raises(fm.SceneError, match=match):
        fm.simulate(m, s, **kw)


def test_simulate_nan_initial_state(m):
    with pytest.raises(fm.SceneError, match=r"state: field 'q' entry 0 \(joint 'hinge0', coordinate 'angle'\)"):
        fm.simulate(m, nan_state(m), 1.0)


def _nan_after_half(t, state, args):
    return fm.Loads(effort=jnp.where(t > 0.5, jnp.nan, 0.0) * jnp.ones(1))


def test_simulate_names_the_true_reason(m, s):
    with pytest.raises(fm.SimulationError, match=r"at t = 0.5 .*loads.effort\[0\] \(joint 'hinge0'"):
        fm.simulate(m, s, 1.0, controls=_nan_after_half, max_steps=400)
    tr = fm.simulate(m, s, 1.0, controls=_nan_after_half, max_steps=400, throw=False, outputs=False)
    assert int(tr.status) != 0 and "loads.effort[0]" in tr.failure() and "0.5" in tr.failure()
    np.testing.assert_allclose(float(tr.failed_at), 0.5, atol=1e-9)
    # the states saved before the failure are kept, the later ones are NaN
    assert np.all(np.isfinite(tr.q[:50])) and np.all(np.isnan(tr.q[51:]))


def test_simulate_nan_prescribed_motion_reason():
    hub = fm.Body("hub", 1.0, inertia=np.eye(3))
    arm = fm.Body("arm", 1.0, com=(0.5, 0, 0), inertia=np.eye(3) * 0.1)
    joints = [fm.Revolute("spin", None, "hub", (0, 0, 1),
                          prescribed={"angle": lambda t: jnp.where(t > 0.3, jnp.nan, t)}),
              fm.Revolute("pin", "hub", "arm", (0, 1, 0))]
    model = fm.compile_scene(fm.Scene([hub, arm], joints))
    with pytest.raises(fm.SimulationError, match="prescribed motion of joint 'spin'"):
        fm.simulate(model, model.state(), 1.0, max_steps=300, outputs=False)


def test_batch_keeps_per_sample_status_and_reason(m):
    gains = jnp.array([0.0, 1.0])

    def controls(t, state, gain):
        return fm.Loads(effort=jnp.where((gain > 0) & (t > 0.5), jnp.nan, 0.0) * jnp.ones(1))

    def one(gain):
        return fm.simulate(m, m.state({"hinge0": {"angle": 0.3}}), 1.0, controls=controls, args=gain,
                           throw=False, outputs=False, max_steps=400, n_save=11)

    tr = jax.vmap(one)(gains)
    assert list(np.asarray(tr.status) != 0) == [False, True]
    words = tr.failure()
    assert words[0] == "" and "loads.effort[0]" in words[1]


def test_controls_mistakes(m, s):
    with pytest.raises(fm.SceneError, match="controls must return a flexmb.Loads"):
        fm.simulate(m, s, 1.0, controls=lambda t, st, a: jnp.zeros(1))
    with pytest.raises(fm.SceneError, match="use jax.numpy"):
        fm.simulate(m, s, 1.0, controls=lambda t, st, a: fm.Loads(effort=np.sin(st.q)))
    with pytest.raises(fm.SceneError, match="use jax.numpy"):
        fm.simulate(m, s, 1.0, controls=lambda t, st, a: fm.Loads(effort=jnp.ones(1) * (1.0 if st.q[0] > 0 else 0.0)))
    with pytest.raises(fm.SceneError, match="unknown body 'arm'"):
        fm.simulate(m, s, 1.0, controls=lambda t, st, a: fm.Loads(body_torque={"arm": jnp.ones(3)}))


def test_prescribed_numpy_mistake_is_explained():
    hub = fm.Body("hub", 1.0, inertia=np.eye(3))
    arm = fm.Body("arm", 1.0, com=(0.5, 0, 0), inertia=np.eye(3) * 0.1)
    joints = [fm.Revolute("spin", None, "hub", (0, 0, 1), prescribed={"angle": lambda t: np.sin(t)}),
              fm.Revolute("pin", "hub", "arm", (0, 1, 0))]
    with pytest.raises(fm.SceneError, match="joint 'spin'.*use jax.numpy"):
        model = fm.compile_scene(fm.Scene([hub, arm], joints))
        fm.simulate(model, model.state(), 0.1)


def test_zero_span_and_backwards_are_legal(m, s):
    tr = fm.simulate(m, s, 0.0)  # t1 == t0: the initial state at every saved time
    np.testing.assert_allclose(tr.q, np.broadcast_to(s.q, tr.q.shape))
    fwd = fm.simulate(m, s, 1.0, n_save=5)
    back = fm.simulate(m, fwd.state(-1), 0.0, t0=1.0, n_save=5)  # integrates backwards in time
    assert np.all(np.diff(back.ts) < 0)
    np.testing.assert_allclose(back.q[-1], s.q, atol=1e-6)
    np.testing.assert_allclose(back.q[::-1], fwd.q, atol=1e-6)


# ---- the accuracy audit -------------------------------------------------------------------

def test_energy_audit_is_small_for_a_good_run_and_counts_input_work(spun):
    """A hub spun up by a prescribed motion does work on the arm: the balance must include it."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tr = fm.simulate(spun, spun.state(), 2.0, n_save=21)
    assert float(np.abs(tr.work).max()) > 1.0  # the motor's work is not small
    assert tr.audit()["energy_residual"] < 1e-6


def test_energy_audit_counts_efforts_and_loads(m, s):
    def controls(t, st, a):
        return fm.Loads(effort={"hinge0": 0.3 * jnp.sin(3 * t)}, point_force={"link0_tip": jnp.array([0.2, 0.0, 0.0])})

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tr = fm.simulate(m, s, 3.0, controls=controls, n_save=31)
    assert float(np.abs(tr.work).max()) > 0.1
    assert tr.audit()["energy_residual"] < 1e-6


def test_loose_tolerance_warns_and_audit_flags_it(m, s):
    with pytest.warns(fm.AccuracyWarning) as rec:
        fm.simulate(m, s, 5.0, rtol=1e-2, atol=1e-2)
    text = " ".join(str(w.message) for w in rec)
    assert "loose tolerances" in text and "energy balance is off" in text


def test_energy_audit_from_a_later_first_saved_time(m, s):
    """Saved times that start after t0: the balance is compared with its value at ts[0]."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tr = fm.simulate(m, s, 2.0, ts=jnp.array([0.5, 1.0, 2.0]), controls=lambda t, st, a: fm.Loads(effort={"hinge0": 0.5}))
    assert float(np.abs(tr.work).max()) > 0.1 and tr.audit()["energy_residual"] < 1e-6


def test_error_estimate(m, s):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tr = fm.simulate(m, s, 2.0, n_save=11, error_estimate=True)
    assert tr.q_error.shape == tr.q.shape and float(np.abs(tr.q_error).max()) < 1e-6
    assert fm.simulate(m, s, 2.0, n_save=11).q_error.shape == (11, 0)


def test_steel_beam_warns_when_loose_not_when_tight():
    """A stiff steel beam on a hub spun up as 3 t^2: loose tolerances return a garbage tip
    deflection with status 0; the audit must say so, and stay quiet at 1e-6."""
    beam = fm.Beam("beam", 2.0, E=2e11, rho=7850, A=4e-4, Iy=2e-7, Iz=2e-7, bending_y=2, axial=2, points={"tip": 2.0})
    hub = fm.Revolute("hub", None, "beam", axis=(0, 0, 1), prescribed={"angle": lambda t: 3 * t**2})
    model = fm.compile_scene(fm.Scene([beam], [hub]))

    def run(tol):  # one compiled program for every tolerance (they are traced values)
        return fm.simulate(model, model.state(), 1.0, rtol=tol, atol=tol, n_save=11, outputs=False,
                           max_steps=30_000, throw=False)

    with pytest.warns(fm.AccuracyWarning, match="loose tolerances"):
        run(1e-2)  # (it also runs out of steps)
    with pytest.warns(fm.AccuracyWarning, match="energy balance is off"):
        tr = run(1e-3)
    assert int(tr.status) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tr = run(1e-6)
    assert int(tr.status) == 0 and tr.audit()["energy_residual"] < 1e-6


def test_float32_warns_once(m):
    from flexmb import _simulate

    s32 = fm.State(jnp.array([0.3], jnp.float32), jnp.zeros(1, jnp.float32))
    m32 = jax.tree.map(lambda x: x.astype(jnp.float32) if eqx.is_inexact_array(x) else x, m)
    _simulate._warned_float32.clear()
    with pytest.warns(fm.AccuracyWarning, match="float32"):
        fm.simulate(m32, s32, 0.5, rtol=1e-5, atol=1e-5, n_save=3, outputs=False)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        fm.simulate(m32, s32, 0.5, rtol=1e-5, atol=1e-5, n_save=3, outputs=False)
    assert not any("float32" in str(w.message) for w in rec)
    with pytest.warns(fm.AccuracyWarning, match="below what float32 can reach"):
        fm.simulate(m32, s32, 0.5, rtol=1e-8, atol=1e-8, n_save=3, outputs=False, throw=False)


# ---- physics that cannot hold -------------------------------------------------------------

def test_tether_in_compression_warns():
    """A tether standing upright on a base under gravity sags into compression."""
    rope = fm.Tether("rope", 1.0, E=1e9, rho=1000, A=1e-5, bending_y=1, axial=2)
    base = fm.Revolute("base", None, "rope", axis=(0, 1, 0), orientation=((0, 0, -1), (0, 1, 0), (1, 0, 0)),
                       prescribed={"angle": lambda t: 0.0 * t})
    model = fm.compile_scene(fm.Scene([rope], [base], fm.UniformGravity((0, 0, -9.81))))
    with pytest.warns(fm.PhysicsWarning, match="tether 'rope' is in compression"):
        fm.simulate(model, model.state(), 0.2, n_save=5)


def test_tether_in_tension_does_not_warn():
    """A tether hanging a 10 kg weight, started near its static stretch ``M g / E A``."""
    rope = fm.Tether("rope", 1.0, E=1e9, rho=1000, A=1e-5, bending_y=1, axial=2)
    weight = fm.Body("weight", 10.0, inertia=np.eye(3) * 0.01)
    joints = [fm.Revolute("base", None, "rope", axis=(0, 1, 0), orientation=((0, 0, 1), (0, 1, 0), (-1, 0, 0)),
                          prescribed={"angle": lambda t: 0.0 * t}),
              fm.Fixed("hook", "rope", "weight", position=(1.0, 0.0, 0.0))]
    model = fm.compile_scene(fm.Scene([rope, weight], joints, fm.UniformGravity((0, 0, -9.81))))
    st = model.state()
    stretch = 10.0 * 9.81 / (1e9 * 1e-5) / np.sqrt(3.0)  # the first axial shape is sqrt(3) x / L
    st = fm.State(st.q.at[model.q_slice("rope", "axial1")].set(stretch), st.u)
    with warnings.catch_warnings():
        warnings.simplefilter("error", fm.PhysicsWarning)
        tr = fm.simulate(model, st, 0.2, n_save=5)
    eps = fm.beam_strain(model, tr.state(-1), "rope", 0.5, t=0.2)["axial"]
    assert 0.5 * 9.81e-3 < float(eps) < 2 * 9.81e-3  # held in tension by the weight


def test_progress_bar_runs(m, s):
    tr = fm.simulate(m, s, 0.5, n_save=3, progress=True)
    assert int(tr.status) == 0


def test_outputs_and_inverse_dynamics_check_their_inputs(m, s):
    for f in (fm.energy, fm.points, fm.mass_matrix_t):
        with pytest.raises(fm.SceneError, match=r"field 'q' entry 0 \(joint 'hinge0', coordinate 'angle'\)"):
            f(m, nan_state(m))
    with pytest.raises(fm.SceneError, match=r"field 'u' entry 0"):
        fm.inverse_dynamics(m, nan_state(m, "u"), jnp.zeros(1))
    bad = eqx.tree_at(lambda mm: mm.mass, m, m.mass.at[int(m.topo.names.slot_of_body[0])].set(jnp.inf))
    with pytest.raises(fm.SceneError, match="body 'link0' field 'mass' is NaN or inf"):
        fm.energy(bad, s)


def test_python_float_times_do_not_recompile(m, s):
    """A new time value (a Python float) must not trace or compile the program again."""
    import logging

    fm.energy(m, s, 0.1)
    fm.forward_dynamics(m, s, 0.1)
    messages = []

    class Record(logging.Handler):
        def emit(self, record):
            messages.append(record.getMessage())

    handler = Record()
    logging.getLogger("jax").addHandler(handler)
    try:
        with jax.log_compiles(True):
            for t in (0.2, 0.3, 0.4):
                fm.energy(m, s, t)
                fm.forward_dynamics(m, s, t)
    finally:
        logging.getLogger("jax").removeHandler(handler)
    assert not [x for x in messages if x.startswith(("Compiling", "Finished tracing"))], messages
