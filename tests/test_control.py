"""Motion profiles, PD laws and manoeuvres (flexmb.control) against closed-form solutions."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb import control as fc
from flexmb import scenes
from helpers import count_compiles

I_AXIS = 2.0  # the turntable's moment of inertia about its hinge


@pytest.fixture(scope="module")
def turntable():
    """A rigid body on a hinge about z, no gravity: J thetaddot = tau."""
    scene = fm.Scene([fm.Body("table", 1.0, inertia=np.diag([1.0, 1.0, I_AXIS]))],
                     [fm.Revolute("hinge", None, "table", (0.0, 0.0, 1.0))])
    return fm.compile_scene(scene)


def test_smoothstep_rest_to_rest_and_its_peaks():
    """Quintic blend: values at the ends, zero rate and acceleration there, and the peaks
    15/8 D/T and 10/sqrt(3) D/T^2 (D the move, T its duration)."""
    p = fc.SmoothStep(start=0.5, end=2.0, t0=1.0, t1=3.0)
    D, T = 1.5, 2.0
    assert float(p(0.0)) == 0.5 and float(p(1.0)) == 0.5 and float(p(3.0)) == 2.0 and float(p(9.0)) == 2.0
    for t in (1.0, 3.0):
        assert abs(float(p.rate(t))) < 1e-12 and abs(float(p.acceleration(t))) < 1e-12
    ts = jnp.linspace(1.0, 3.0, 20001)
    rate = jax.vmap(p.rate)(ts)
    acc = jax.vmap(p.acceleration)(ts)
    assert float(rate.max()) == pytest.approx(15 / 8 * D / T, rel=1e-9)
    assert float(jnp.abs(acc).max()) == pytest.approx(10 / np.sqrt(3) * D / T**2, rel=1e-6)
    # the mean rate is the move over the time (the integral of the rate)
    assert float(jnp.trapezoid(rate, ts)) == pytest.approx(D, rel=1e-8)


def test_waypoints_are_consecutive_smooth_steps():
    w = fc.Waypoints([0.0, 1.0, 3.0], [0.0, 2.0, -1.0])
    a, b = fc.SmoothStep(0.0, 2.0, 0.0, 1.0), fc.SmoothStep(0.0, -3.0, 1.0, 3.0)
    for t in np.linspace(-1, 4, 41):
        assert float(w(t)) == pytest.approx(float(a(t)) + float(b(t)), abs=1e-14)
    s = fc.Sine(amplitude=0.3, frequency=2.0, phase=0.1, offset=1.0)
    assert float(s.rate(0.7)) == pytest.approx(0.3 * 2 * np.pi * 2.0 * np.cos(2 * np.pi * 2.0 * 0.7 + 0.1), rel=1e-12)


def test_pd_on_an_inertia_is_the_damped_oscillator(turntable):
    """J e'' + kd e' + kp e = 0 for the error e = theta - target: the closed-form underdamped
    step response."""
    kp, kd = 8.0, 1.6
    man = fc.Manoeuvre(laws=[fc.JointPD("hinge", 1.0, kp=kp, kd=kd)], t1=3.0, n_save=31, rtol=1e-10, atol=1e-10)
    traj = man.simulate(turntable)
    w = np.sqrt(kp / I_AXIS)
    z = kd / (2 * np.sqrt(kp * I_AXIS))
    wd = w * np.sqrt(1 - z * z)
    ts = np.asarray(traj.ts)
    theta = 1 - np.exp(-z * w * ts) * (np.cos(wd * ts) + z * w / wd * np.sin(wd * ts))
    assert np.abs(np.asarray(traj.q[:, 0]) - theta).max() < 1e-8
    # the effort is the law's: kp (1 - theta) - kd theta'
    tau = kp * (1 - np.asarray(traj.q[:, 0])) - kd * np.asarray(traj.u[:, 0])
    assert np.abs(np.asarray(traj.effort[:, 0]) - tau).max() < 1e-9


def test_saturated_law_is_a_constant_torque_and_new_gains_do_not_recompile(turntable):
    """With the target far away the actuator sits at its limit: theta = limit t^2 / (2 J).
    A second controller of the same structure with other numbers reuses the compiled solve."""
    law = fc.JointPD("hinge", 100.0, kp=1e3, kd=0.0, limit=0.5)
    man = fc.Manoeuvre(laws=[law], t1=2.0, n_save=11)
    traj = man.simulate(turntable)
    ts = np.asarray(traj.ts)
    assert np.abs(np.asarray(traj.q[:, 0]) - 0.5 * ts**2 / (2 * I_AXIS)).max() < 1e-9
    other = dataclasses.replace(man, laws=[fc.JointPD("hinge", 50.0, kp=2e3, kd=1.0, limit=0.25)])
    with count_compiles() as n:
        traj2 = other.simulate(turntable)
    assert n[0] == 0
    assert np.abs(np.asarray(traj2.q[:, 0]) - 0.25 * ts**2 / (2 * I_AXIS)).max() < 1e-9
    # and the gains are differentiable: d theta(t1) / d limit = t1^2 / (2 J)
    ctl = man.controls(turntable)
    state = man.state(turntable)

    def final_angle(limit):
        c = eqx.tree_at(lambda c: c.laws[0].limit, ctl, limit)
        return fm.simulate(turntable, state, 2.0, n_save=2, controls=c, adjoint="forward").q[-1, 0]

    assert float(jax.jacfwd(final_angle)(jnp.asarray(0.5))) == pytest.approx(4.0 / (2 * I_AXIS), rel=1e-7)


def test_controller_and_manoeuvre_errors_name_the_law_and_field(turntable):
    chain = fm.compile_scene(fm.Scene(
        [fm.Body("a", 1.0), fm.Body("b", 1.0)],
        [fm.Universal("u", None, "a"), fm.Spherical("s", "a", "b", position=(1.0, 0, 0))]))
    bad = [
        (lambda: fc.Controller(turntable, [fc.JointPD("hinj", 0.0, kp=1.0, kd=1.0)]), "unknown joint"),
        (lambda: fc.Controller(turntable, [fc.JointPD("hinge", 0.0, kp=1.0, kd=1.0, coordinate="disp")]),
         "coordinate 'disp'"),
        (lambda: fc.Controller(chain, [fc.JointPD("u", 0.0, kp=1.0, kd=1.0)]), "give field 'coordinate'"),
        (lambda: fc.Controller(chain, [fc.JointPD("s", 0.0, kp=1.0, kd=1.0, coordinate="rotation")]), "quaternion"),
        (lambda: fc.JointPD("hinge", 0.0, kp=-1.0, kd=1.0), "gains must be >= 0"),
        (lambda: fc.JointPD("hinge", float("nan"), kp=1.0, kd=1.0), "field 'target'"),
        (lambda: fc.JointPD("hinge", 0.0, kp=1.0, kd=1.0, limit=0.0), "field 'limit'"),
        (lambda: fc.SmoothStep(0.0, 1.0, 2.0, 1.0), "field 't1'"),
        (lambda: fc.Waypoints([0.0, 1.0, 1.0], [0.0, 1.0, 2.0]), "strictly increasing"),
        (lambda: fc.Manoeuvre(t1=-1.0), "field 't1'"),
        (lambda: fc.Manoeuvre(laws=["hinge"]), "laws[0]"),
        (lambda: fc.Manoeuvre(solver="Tsit6").simulate(turntable), "unknown Diffrax solver"),
    ]
    for fn, words in bad:
        with pytest.raises(fm.SceneError, match=words.replace("(", r"\(").replace("[", r"\[")):
            fn()
    # a two-coordinate joint works with the coordinate named
    ctl = fc.Controller(chain, [fc.JointPD("u", 0.3, kp=2.0, kd=0.0, coordinate="angle2")])
    e = ctl(0.0, chain.state(), None).effort
    assert float(e[chain.u_slice("u", "angle2")][0]) == pytest.approx(0.6)
    assert float(jnp.abs(e).sum()) == pytest.approx(0.6)


def test_mrms_manoeuvre_binds_to_the_scene():
    """The flagship scene's laws name real joints, its orbit state is a circular orbit
    (speed sqrt(mu / r)) turning at the orbital rate, and its attitude is the LVLH frame."""
    model = fm.compile_scene(scenes.mrms())
    man = scenes.mrms_manoeuvre()
    ctl = man.controls(model)
    state = man.state(model)
    assert len(ctl.laws) == 7
    d = model.state_dict(state)
    r = np.array([d["q"]["orbit"][c] for c in "xyz"])
    v = np.array([d["u"]["orbit"][c] for c in "xyz"])
    assert np.linalg.norm(v) == pytest.approx(np.sqrt(scenes.MU_EARTH / np.linalg.norm(r)), rel=1e-12)
    assert abs(r @ v) < 1e-6
    n = np.sqrt(scenes.MU_EARTH / np.linalg.norm(r) ** 3)
    # body angular velocity: the orbital rate about the orbit normal r x v, in body axes
    R0 = scenes.lvlh_attitude(0.0)
    h = np.cross(r, v)
    assert np.allclose(np.asarray(d["u"]["orbit"]["rotation"]), n * R0.T @ (h / np.linalg.norm(h)), atol=1e-15)
    # the platform's attitude in the state is the local-vertical frame
    w, x, y, z = np.asarray(d["q"]["orbit"]["rotation"])
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    assert np.allclose(R, R0, atol=1e-14)
    assert np.allclose(R0[:, 2], -r / np.linalg.norm(r))  # body z to the Earth
    assert np.allclose(R0[:, 0], v / np.linalg.norm(v))  # body x along the velocity


def test_profiles_and_laws_built_under_transformations():
    """Built inside jit, vmap or grad: checks skipped for traced numbers, values exact."""
    # d/d end of SmoothStep(0, end, 0, 1) at t = 1/2 is h(1/2) = 1/2
    assert float(jax.grad(lambda e: fc.SmoothStep(0.0, e, 0.0, 1.0)(0.5))(2.0)) == pytest.approx(0.5, abs=1e-15)
    # moving the start time t0 by dt shifts the value by -rate dt
    p = fc.SmoothStep(0.0, 1.0, 0.0, 2.0)
    g = jax.grad(lambda t0: fc.SmoothStep(0.0, 1.0, t0, 2.0)(0.7))(0.0)
    assert float(g) == pytest.approx(-float(p.rate(0.7)) * (2.0 - 0.7) / 2.0, rel=1e-12)
    w = jax.jit(lambda v: fc.Waypoints([0.0, 1.0, 2.0], v)(1.5))(jnp.array([0.0, 1.0, 3.0]))
    assert float(w) == pytest.approx(1.0 + 2.0 * float(fc.smoothstep(0.5)), abs=1e-14)
    kds = jnp.array([0.5, 1.0, 2.0])
    taus = jax.vmap(lambda kd: fc.JointPD("hinge", 1.0, kp=2.0, kd=kd).effort(0.0, 0.5, 1.0))(kds)
    assert np.allclose(np.asarray(taus), 2.0 * 0.5 - np.asarray(kds) * 1.0, atol=1e-15)
    with pytest.raises(fm.SceneError, match="field 't1'"):
        fc.Sine(1.0, 1.0, t1=float("nan"))
    with pytest.raises(fm.SceneError, match="field 't1'"):
        fc.Sine(1.0, 1.0, t0=2.0, t1=1.0)


def test_mrms_joint_torques_exchange_momentum_but_conserve_it():
    """The manipulator's actuators are internal: in free space (the scene without gravity,
    platform at rest at the origin) the total linear and angular momentum stay zero while
    the arm slews, the base moves and the booms vibrate. Momentum from the Lagrangian: the
    rates of the root's free joint are a rigid motion of the whole tree, so their conjugate
    momenta ``dK/du`` are the total linear momentum (inertial axes) and the total angular
    momentum about the platform's origin (platform axes)."""
    scene = dataclasses.replace(scenes.mrms(), gravity=fm.NoGravity())
    model = fm.compile_scene(scene)
    man = dataclasses.replace(scenes.mrms_manoeuvre(t1=12.0, n_save=7), q0={"elbow": {"angle": np.pi / 2}},
                              u0={}, rtol=1e-10, atol=1e-10)
    traj = man.simulate(model)
    lin, rot = model.u_slice("orbit", "x"), model.u_slice("orbit", "rotation")
    lin = slice(lin.start, lin.start + 3)

    @jax.jit
    @jax.vmap
    def momenta(q, u):
        p = jax.grad(lambda u: fm.energy(model, fm.State(q, u)).kinetic)(u)
        return p[lin], p[rot]

    P, Hb = (np.asarray(x) for x in momenta(traj.q, traj.u))
    Rp = np.asarray(traj.body_attitude[:, model.body_names.index("platform")])
    x = np.asarray(traj.q[:, lin])  # the platform origin (the free joint's translation)
    H = np.einsum("tij,tj->ti", Rp, Hb) + np.cross(x, P)  # about the inertial origin, inertial axes
    # the scale of what is exchanged: the platform's own angular momentum R I omega
    I = np.asarray(fm.body_param(model, "inertia", "platform"))
    w = np.asarray(traj.u[:, rot])
    h_platform = np.einsum("tij,jk,tk->ti", Rp, I, w)
    exchanged = np.linalg.norm(h_platform, axis=-1).max()
    assert exchanged > 100.0  # N m s: the arm does turn the platform
    assert np.abs(H).max() < 1e-7 * exchanged
    assert np.abs(P).max() < 1e-7 * np.abs(np.asarray(traj.effort)).max()
