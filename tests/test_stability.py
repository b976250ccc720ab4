"""Where integration methods and models fail, and that they fail loudly (docs/stability.md;
``experiments/stability.py`` measures the same things at full size).

Expected values come from physics: the clamped-free beam's first bending frequency
``1.8751^2 sqrt(EI / (rho A L^4))`` and first axial frequency ``pi/(2L) sqrt(E / rho)``, the
linear-strain beam at constant spin ``Omega`` (``q'' = (Omega^2 - omega_1^2) q``: ``cosh`` growth
above ``omega_1``, ``cos`` below), the stability interval of an explicit Runge-Kutta step (at
most its number of stages, in units of ``h omega``), and a torque-free body spinning about a
principal axis (a quarter turn at ``t = pi / (2 W)``; energy, angular momentum and the closed-form
attitude ``R0 Ry(W t)``).
"""

import re

import diffrax
import numpy as np
import pytest

import flexmb as fm

# the spin-up beam (experiments/spinup.py): 10 m, aluminium-like, one in-plane bending shape
L, E, RHO, A, I = 10.0, 7e10, 3000.0, 4e-4, 2e-7
W1 = 1.8751041**2 * np.sqrt(E * I / (RHO * A * L**4))   # first bending frequency, 3.80 rad/s
W_AXIAL = np.pi / (2 * L) * np.sqrt(E / RHO)             # first axial frequency, 759 rad/s
Q0 = 0.01                                                # initial bending coordinate
T = 0.6                                                  # s


def spinning_beam(strain, axial):
    """The beam on a hub turning at the constant rate ``prescribed_args["rate"]`` (rad/s)."""
    beam = fm.Beam("beam", L, E=E, rho=RHO, A=A, Iy=I, Iz=I, bending_y=1, axial=axial,
                   strain=strain, points={"tip": L})
    hub = fm.Revolute("hub", None, "beam", axis=(0, 0, 1),
                      prescribed={"angle": lambda t, a: a["rate"] * t},
                      prescribed_args={"rate": 2 * W1})
    return fm.compile_scene(fm.Scene([beam], [hub], fm.NoGravity()))


def bending(model, traj):
    return np.asarray(traj.coordinate("beam", "bend_y1"))


@pytest.fixture(scope="module")
def nonlinear():
    return spinning_beam("nonlinear", 1)


# the nonlinear beam's runs share one compiled solve (same solver, max_steps and saved times)
RUN = dict(solver=diffrax.Tsit5(), n_save=13, rtol=1e-6, atol=1e-6, max_steps=2000, outputs=False, audit=False)


def test_linear_strain_diverges_past_the_first_bending_frequency(nonlinear):
    """Linear strain has centrifugal softening without stiffening: at constant spin the bending
    coordinate obeys ``q'' = (Omega^2 - omega_1^2) q`` exactly, so it grows as ``cosh`` above the
    first bending frequency and oscillates below it; the nonlinear strain stays bounded."""
    linear = spinning_beam("linear", 0)
    s0 = linear.state(q={"beam": {"bend_y1": Q0}})
    fast = fm.simulate(linear, s0, T, **RUN)
    ts = np.asarray(fast.ts)
    np.testing.assert_allclose(bending(linear, fast) / Q0, np.cosh(np.sqrt(3.0) * W1 * ts), rtol=1e-4)
    slow = fm.simulate(fm.replace_prescribed_args(linear, "hub", {"rate": 0.5 * W1}), s0, T, **RUN)
    np.testing.assert_allclose(bending(linear, slow) / Q0, np.cos(np.sqrt(0.75) * W1 * ts), atol=1e-4)
    stiff = fm.simulate(nonlinear, nonlinear.state(q={"beam": {"bend_y1": Q0}}), T, **RUN)
    q_nl = np.abs(bending(nonlinear, stiff))
    assert np.all(np.isfinite(q_nl))
    assert q_nl.max() < 1.5 * Q0                     # bounded (geometric stiffening) ...
    assert bending(linear, fast)[-1] > 15 * q_nl.max()  # ... where the linear model has grown 26x


def test_explicit_solver_on_a_stiff_axial_beam_fails_loudly(nonlinear):
    """The same beam with its axial stiffness raised 1e6-fold (axial frequency 7.6e5 rad/s):
    an explicit step is stable only for ``h omega`` below its stability interval (at most its 7
    stages), so ``max_steps`` steps cannot get past ``max_steps * 7 / omega``. The solve must stop
    with a SimulationError naming the step limit, not return NaN or a silent partial answer."""
    K = np.asarray(fm.body_param(nonlinear, "modal_stiffness", "beam"))
    axial = np.array(["axial" in c for _, c in nonlinear.q_names()])
    scale = np.where(axial, 1e3, 1.0)
    stiff = fm.replace_body_param(nonlinear, "modal_stiffness", "beam", K * np.outer(scale, scale))
    w_axial = 1e3 * W_AXIAL
    assert RUN["max_steps"] * 7 / w_axial < T / 10
    with pytest.raises(fm.SimulationError,
                       match=r"after 2000 steps: the step limit \(max_steps\) was reached") as err:
        fm.simulate(stiff, stiff.state(q={"beam": {"bend_y1": Q0}}), T, **RUN)
    t_fail = float(re.search(r"failed at t = ([0-9.e+-]+)", str(err.value)).group(1))
    assert 0 < t_fail < RUN["max_steps"] * 7 / w_axial


# ---- attitude: Euler angles through gimbal lock, quaternions through the same motion ----------

INERTIA = np.diag([1.0, 3.0, 2.0])  # y the major axis: a stable steady spin
W = 2.0                             # rad/s about the body y axis
TILT = 1e-8                         # about z: the middle angle peaks at 90 deg - TILT


def rigid_body(euler):
    body = fm.Body("b", 1.0, inertia=INERTIA)
    return fm.compile_scene(fm.Scene([body], [fm.Spherical("ball", None, "b", euler=euler)], fm.NoGravity()))


def rotation(q):
    """The rotation matrix (body to inertial) of a unit quaternion ``(w, x, y, z)``."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def Rz(a):
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def Ry(a):
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1.0, 0], [-np.sin(a), 0, np.cos(a)]])


def test_euler_angles_stop_at_gimbal_lock_quaternions_conserve_through_it():
    """Torque-free spin at W about the body's major axis, the axis tilted by 1e-8 rad: after a
    quarter turn (t = pi / 2W) the x-y-z middle angle is 90 deg - 1e-8, where the Euler-angle
    rates are singular. The Euler model stops there with the gimbal-lock error; the quaternion
    model integrates through it and keeps energy, angular momentum and the closed-form attitude
    ``R(t) = Rz(tilt) Ry(W t)`` to its tolerance."""
    euler = rigid_body(True)
    s_e = euler.state(q={"ball": {"rz": TILT}}, u={"ball": {"rx": -W * np.sin(TILT), "ry": W * np.cos(TILT)}})
    with pytest.raises(fm.SimulationError, match=r"joint 'ball': the Euler-angle attitude is singular") as err:
        fm.simulate(euler, s_e, 2.0, n_save=21, solver=diffrax.Tsit5(), outputs=False)
    t_lock = float(re.search(r"at t = ([0-9.e+-]+)", str(err.value)).group(1))
    assert t_lock == pytest.approx(np.pi / (2 * W), abs=1e-4)

    quat = rigid_body(False)
    h = TILT / 2
    s_q = quat.state(q={"ball": {"rotation": [np.cos(h), 0.0, 0.0, np.sin(h)]}}, u={"ball": {"rotation": [0.0, W, 0.0]}})
    tr = fm.simulate(quat, s_q, 2.0, n_save=21, solver=diffrax.Tsit5(), outputs=False)  # past 0.785 s
    assert tr.audit()["energy_residual"] < 1e-7
    ts = np.asarray(tr.ts)
    R = np.stack([rotation(q) for q in np.asarray(tr.q)])
    exact = np.stack([Rz(TILT) @ Ry(W * t) for t in ts])
    np.testing.assert_allclose(R, exact, atol=1e-6)
    H = np.einsum("tij,jk,tk->ti", R, INERTIA, np.asarray(tr.u))  # R J omega_body
    np.testing.assert_allclose(H, np.broadcast_to(H[0], H.shape), atol=1e-7 * np.linalg.norm(H[0]))
    np.testing.assert_allclose(np.asarray(tr.kinetic), 0.5 * 3.0 * W**2, rtol=1e-7)
