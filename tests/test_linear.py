"""Linearisation and modes (flexmb.linearize, equilibrium, modes) against closed forms and
independent computations: Southwell's rotating cantilever (and an independent finite-element
model of it), the tip-mass cantilever's frequency equation, a rigid double pendulum's 2x2
``M, C, K``, torque-free and heavy spinning tops (the quaternion chart), a ball joint with a
spring, and the input matrix against finite differences.

Each model is compiled once (module fixtures); new spin rates, inertias and springs are new
parameter values (``replace_prescribed_args``, ``replace_body_param``), not new programs."""

import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb import scenes
from helpers import bisect_root

# ---------------------------------------------------------------------------------------------
# rotating cantilever
# ---------------------------------------------------------------------------------------------
L, E, G, RHO, A, I = 2.0, 7e10, 2.6e10, 2700.0, 1e-4, 1e-9
BETA1 = 1.8751040687  # first root of 1 + cos bL cosh bL = 0
W0 = (BETA1 / L) ** 2 * np.sqrt(E * I / (RHO * A))


def _rayleigh_southwell():
    """Southwell's coefficient of the first flapwise mode of a uniform cantilever spinning about
    an axis through its root, ``S = int (L^2 - x^2)/2 phi'^2 dx / int phi^2 dx`` with the exact
    non-rotating mode (first-order perturbation of w^2 in Omega^2). Literature: 1.1933 (Wright,
    Smith, Thresher and Wang, J. Appl. Mech. 49 (1982) 197; zero hub radius)."""
    b = BETA1 / L
    x = np.linspace(0.0, L, 40001)
    s = (np.cosh(BETA1) + np.cos(BETA1)) / (np.sinh(BETA1) + np.sin(BETA1))
    phi = np.cosh(b * x) - np.cos(b * x) - s * (np.sinh(b * x) - np.sin(b * x))
    dphi = b * (np.sinh(b * x) + np.sin(b * x) - s * (np.cosh(b * x) - np.cos(b * x)))
    return np.trapezoid((L**2 - x**2) / 2 * dphi**2, x) / np.trapezoid(phi**2, x)


def _fe_rotating_beam(omega, n_el=40):
    """First transverse frequency of a spinning uniform cantilever by Hermite-cubic finite
    elements (independent of flexmb): ``EI w'''' - (N w')' + rho A w_tt = 0`` with the centrifugal
    tension ``N = rho A Omega^2 (L^2 - x^2)/2``; in-plane (chordwise) motion adds the softening
    ``-rho A Omega^2 v``. Returns (flapwise, chordwise) in rad/s."""
    h = L / n_el
    gx, gw = np.polynomial.legendre.leggauss(4)
    gx, gw = (gx + 1) / 2, gw / 2
    nd = 2 * (n_el + 1)
    Kb, Kg, M = np.zeros((nd, nd)), np.zeros((nd, nd)), np.zeros((nd, nd))
    for e in range(n_el):
        sl = slice(2 * e, 2 * e + 4)
        for xi, w in zip(gx, gw):
            N = np.array([1 - 3 * xi**2 + 2 * xi**3, h * (xi - 2 * xi**2 + xi**3), 3 * xi**2 - 2 * xi**3,
                          h * (-xi**2 + xi**3)])
            dN = np.array([-6 * xi + 6 * xi**2, h * (1 - 4 * xi + 3 * xi**2), 6 * xi - 6 * xi**2,
                           h * (-2 * xi + 3 * xi**2)]) / h
            d2N = np.array([-6 + 12 * xi, h * (-4 + 6 * xi), 6 - 12 * xi, h * (-2 + 6 * xi)]) / h**2
            x = (e + xi) * h
            Kb[sl, sl] += w * h * E * I * np.outer(d2N, d2N)
            Kg[sl, sl] += w * h * RHO * A * omega**2 * (L**2 - x**2) / 2 * np.outer(dN, dN)
            M[sl, sl] += w * h * RHO * A * np.outer(N, N)
    keep = slice(2, nd)  # clamped root
    Kb, Kg, M = Kb[keep, keep], Kg[keep, keep], M[keep, keep]
    first = lambda K: np.sqrt(np.min(np.linalg.eigvals(np.linalg.solve(M, K)).real))  # noqa: E731
    return first(Kb + Kg), first(Kb + Kg - omega**2 * M)


@pytest.fixture(scope="module")
def rotor():
    """A cantilever on a hub whose angle is prescribed ``rate * t`` about z (beam along x):
    ``bend_z`` is flapwise (out of the plane of rotation), ``bend_y`` chordwise (in plane)."""
    beam = fm.Beam("blade", L, E=E, G=G, rho=RHO, A=A, Iy=I, Iz=I, bending_y=5, bending_z=5, axial=4)
    hub = fm.Revolute("hub", None, "blade", axis=(0, 0, 1), prescribed={"angle": lambda t, a: a["rate"] * t},
                      prescribed_args={"rate": 0.0})
    return fm.compile_scene(fm.Scene([beam], [hub]))


def _spinning_modes(rotor, omega):
    model = fm.replace_prescribed_args(rotor, "hub", {"rate": omega})
    state = fm.equilibrium(model, model.state())  # every coordinate: the axial ones stretch
    return model, state, fm.modes(model, state)


def _first_of(md, prefix):
    """Frequency of the lowest mode whose largest coordinate is a ``prefix`` one."""
    for k in range(len(md)):
        if md.names[int(np.argmax(np.abs(md.vector(k))))][1].startswith(prefix):
            return md.omega[k]
    raise AssertionError(prefix)


def test_rotating_cantilever_southwell_coefficient(rotor):
    """Small spin (Omega = 0.1 w0): w^2 = w0^2 + S Omega^2 with S from the Rayleigh quotient
    (1.19334; literature 1.1933) for the flapwise mode; the chordwise mode takes S - 1 (the
    centrifugal softening of in-plane motion). The stretched equilibrium is found by Newton
    over all coordinates; the gyroscopic (Coriolis) coupling is kept (first-order eigenproblem)."""
    S = _rayleigh_southwell()
    assert abs(S - 1.1933) < 1e-4
    md0 = fm.modes(*(lambda m: (m, m.state()))(fm.replace_prescribed_args(rotor, "hub", {"rate": 0.0})))
    assert abs(md0.omega[0] / W0 - 1) < 1e-6 and abs(md0.omega[1] / W0 - 1) < 1e-6
    om = 0.1 * W0
    _, state, md = _spinning_modes(rotor, om)
    assert float(jnp.max(jnp.abs(state.q))) > 0  # stretched
    S_flap = (_first_of(md, "bend_z") ** 2 - W0**2) / om**2
    S_chord = (_first_of(md, "bend_y") ** 2 - W0**2) / om**2
    assert abs(S_flap / S - 1) < 5e-4, S_flap
    assert abs(S_chord - (S - 1)) < 5e-4, S_chord
    assert md.stable and np.all(np.abs(md.zeta) < 1e-9)  # undamped, gyroscopic


def test_rotating_cantilever_against_finite_elements_at_high_spin(rotor):
    """At Omega = 2 w0 Southwell's constant-S form is off (S drifts down); the exact curve is
    the rotating-beam equation, here by independent finite elements: flapwise and chordwise
    first frequencies within 0.03 % (five bending shapes a plane; with three the chordwise
    one is 0.2 % high: the Ritz basis of the non-rotating shapes converges from above)."""
    om = 2.0 * W0
    _, _, md = _spinning_modes(rotor, om)
    flap, chord = _fe_rotating_beam(om)
    assert abs(_first_of(md, "bend_z") / flap - 1) < 3e-4, (_first_of(md, "bend_z"), flap)
    assert abs(_first_of(md, "bend_y") / chord - 1) < 3e-4, (_first_of(md, "bend_y"), chord)
    assert abs(flap**2 - W0**2 - _rayleigh_southwell() * om**2) > 0.02 * flap**2  # Southwell is approximate


def test_mode_shape_is_a_state_to_draw(rotor):
    """``Modes.shape`` is the equilibrium moved along the mode (the largest coordinate by the
    amplitude), drawable with flexmb.plot.frame on the deformed bodies."""
    model, state, md = _spinning_modes(rotor, 0.5 * W0)
    k = next(k for k in range(len(md)) if md.names[int(np.argmax(np.abs(md.vector(k))))][1] == "bend_z1")
    s = md.shape(k, amplitude=0.05)
    dq = np.asarray(s.q - state.q)
    i = md.names.index(("blade", "bend_z1"))
    assert abs(dq[i] - 0.05) < 1e-12 and np.max(np.abs(dq)) <= 0.05 + 1e-12
    quarter = md.shape(k, amplitude=0.05, phase=np.pi / 2)  # rates now, coordinates at rest
    assert np.max(np.abs(np.asarray(quarter.q - state.q))) < 1e-9
    assert abs(abs(float(quarter.u[i])) - 0.05 * md.omega[k]) < 1e-9 * md.omega[k]
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    ax = fm.plot.frame(model, s, 0.3)
    assert ax is not None
    matplotlib.pyplot.close("all")


def test_equilibrium_errors(rotor):
    model = fm.replace_prescribed_args(rotor, "hub", {"rate": W0})
    with pytest.raises(fm.SceneError, match=r"unknown coordinate \('blade', 'axial9'\).*axial1"):
        fm.equilibrium(model, model.state(), free=[("blade", "axial9")])
    with pytest.raises(fm.SceneError, match="no joint or flexible body 'wing'"):
        fm.equilibrium(model, model.state(), free=["wing"])
    axial = [("blade", f"axial{k}") for k in range(1, 5)]
    s = fm.equilibrium(model, model.state(), free=axial)
    np.testing.assert_allclose(np.asarray(s.q), np.asarray(fm.equilibrium(model, model.state()).q),
                               atol=1e-15)
    with pytest.raises(fm.SceneError, match="cut joints"):
        loop = fm.compile_scene(scenes.four_bar())
        fm.linearize(loop, loop.state())


# ---------------------------------------------------------------------------------------------
# tip mass
# ---------------------------------------------------------------------------------------------
def test_tip_mass_cantilever_frequency_equation():
    """Cantilever with a tip point mass M: first root of 1 + cos bL cosh bL + (M bL / m_beam)
    (cos bL sinh bL - sin bL cosh bL) = 0, w = b^2 sqrt(EI / rho A); within 0.1 % with eight
    bending shapes (the tip body's rotary inertia 1e-9 m L^2: negligible)."""
    m_beam = RHO * A * L
    ratio = 1.0
    tip = fm.Body("tip", ratio * m_beam, inertia=np.eye(3) * 1e-9 * m_beam * L**2)
    beam = fm.Beam("beam", L, E=E, G=G, rho=RHO, A=A, Iy=I, Iz=I, bending_y=8)
    model = fm.compile_scene(fm.Scene([beam, tip], [fm.Fixed("clamp", None, "beam"),
                                                    fm.Fixed("weld", "beam", "tip", position=(L, 0, 0))]))
    f = lambda x: 1 + np.cos(x) * np.cosh(x) + ratio * x * (np.cos(x) * np.sinh(x) - np.sin(x) * np.cosh(x))  # noqa: E731
    bL = bisect_root(f, 0.5, BETA1)
    w_exact = (bL / L) ** 2 * np.sqrt(E * I / (RHO * A))
    md = fm.modes(model, model.state())
    assert abs(md.omega[0] / w_exact - 1) < 1e-3, (md.omega[0], w_exact)
    assert md.names[int(np.argmax(np.abs(md.vector(0))))] == ("beam", "bend_y1")
    assert len(md.rigid_eigenvalues) == 0 and len(md.real_eigenvalues) == 0


# ---------------------------------------------------------------------------------------------
# rigid double pendulum
# ---------------------------------------------------------------------------------------------
GRAV, M1, M2, L1, C1, C2, J1, J2, D1, D2 = 9.81, 1.0, 0.7, 1.0, 0.5, 0.4, 0.08, 0.05, 0.3, 0.1


@pytest.fixture(scope="module")
def pendulum():
    """Two links hinged about y, hanging along -z (centres of mass c1, c2 below the hinges,
    hinge 2 at l1), relative angles, joint dampers d1, d2."""
    b1 = fm.Body("l1", M1, com=(0, 0, -C1), inertia=np.eye(3) * J1)
    b2 = fm.Body("l2", M2, com=(0, 0, -C2), inertia=np.eye(3) * J2)
    return fm.compile_scene(fm.Scene(
        [b1, b2], [fm.Revolute("j1", None, "l1", axis=(0, 1, 0), damping=D1),
                   fm.Revolute("j2", "l1", "l2", axis=(0, 1, 0), position=(0, 0, -L1), damping=D2)],
        fm.UniformGravity((0, 0, -GRAV))))


def _pendulum_mck():
    """Lagrangian of the double pendulum in (theta1, theta2 relative), linearised by hand."""
    m11 = J1 + M1 * C1**2 + J2 + M2 * (L1**2 + C2**2 + 2 * L1 * C2)
    m12 = J2 + M2 * (C2**2 + L1 * C2)
    M = np.array([[m11, m12], [m12, J2 + M2 * C2**2]])
    K = GRAV * np.array([[M1 * C1 + M2 * (L1 + C2), M2 * C2], [M2 * C2, M2 * C2]])
    return M, np.diag([D1, D2]), K


def test_double_pendulum_frequencies_and_damping(pendulum):
    """Equilibrium from a displaced state (Newton back to hanging), M, C, K equal the hand
    Lagrangian's, and the two frequencies and damping ratios equal the quadratic eigenproblem
    of that 2x2 M, C, K (solved here as its companion matrix)."""
    s0 = pendulum.state(q={"j1": {"angle": 0.4}, "j2": {"angle": -0.3}})
    eq = fm.equilibrium(pendulum, s0)
    assert np.max(np.abs(np.asarray(eq.q))) < 1e-12
    with pytest.raises(fm.SceneError, match=r"did not converge in 2 iterations.*\('j[12]', 'angle'\)"):
        fm.equilibrium(pendulum, s0, max_iter=2)
    lin = fm.linearize(pendulum, eq)
    M, C, K = _pendulum_mck()
    for got, want in ((lin.M, M), (lin.C, C), (lin.K, K)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert lin.names == (("j1", "angle"), ("j2", "angle"))
    companion = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    lam = np.linalg.eigvals(companion)
    lam = np.sort_complex(lam[lam.imag > 0])
    md = fm.modes(lin)
    np.testing.assert_allclose(md.omega, np.sort(np.abs(lam)), rtol=1e-10)
    np.testing.assert_allclose(md.zeta, -lam[np.argsort(np.abs(lam))].real / np.sort(np.abs(lam)), rtol=1e-9)
    # undamped: the classical sqrt(eig(M^-1 K))
    free = fm.replace_body_param(fm.replace_body_param(pendulum, "damping", "l1", np.zeros(6)),
                                 "damping", "l2", np.zeros(6))
    w = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(M, K)).real))
    np.testing.assert_allclose(fm.modes(free, eq).omega, w, rtol=1e-10)


def test_input_matrix_and_jacobian_against_finite_differences(pendulum):
    """Away from equilibrium (a state of a trajectory, with rates and an effort): B and A's
    acceleration rows equal central differences of forward_dynamics."""
    s = pendulum.state(q={"j1": {"angle": 0.7}, "j2": {"angle": 0.5}}, u={"j1": {"angle": 1.2}, "j2": {"angle": -0.4}})
    e0 = jnp.array([0.3, -0.2])
    lin = fm.linearize(pendulum, s, 0.0, loads=fm.Loads(effort=e0))
    acc = lambda q, u, e: np.asarray(fm.forward_dynamics(pendulum, fm.State(q, u), 0.0, fm.Loads(effort=e)).udot)  # noqa: E731
    np.testing.assert_allclose(lin.udot, acc(s.q, s.u, e0), rtol=1e-12)
    h = 1e-6
    for i in range(2):
        d = jnp.zeros(2).at[i].set(h)
        fd_e = (acc(s.q, s.u, e0 + d) - acc(s.q, s.u, e0 - d)) / (2 * h)
        fd_q = (acc(s.q + d, s.u, e0) - acc(s.q - d, s.u, e0)) / (2 * h)
        fd_u = (acc(s.q, s.u + d, e0) - acc(s.q, s.u - d, e0)) / (2 * h)
        np.testing.assert_allclose(lin.B[2:, i], fd_e, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(lin.A[2:, i], fd_q, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(lin.A[2:, 2 + i], fd_u, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(lin.B[:2], 0.0)
    np.testing.assert_allclose(lin.A[:2], np.hstack([np.zeros((2, 2)), np.eye(2)]))
    np.testing.assert_allclose(lin.B[2:] @ lin.M, np.eye(2), atol=1e-12)
    # a state-feedback law is linearised in closed loop: A_cl = A - B Kgain
    gain = jnp.array([[5.0, 1.0, 0.5, 0.2], [0.0, 3.0, 0.1, 0.4]])
    law = lambda t, st, a: fm.Loads(effort=-a @ jnp.concatenate([st.q, st.u]))  # noqa: E731
    eq = pendulum.state()
    closed = fm.linearize(pendulum, eq, controls=law, args=gain)
    open_ = fm.linearize(pendulum, eq)
    np.testing.assert_allclose(closed.A, open_.A - open_.B @ np.asarray(gain), rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------------------------------------
# the quaternion chart: a rigid body on a ball joint
# ---------------------------------------------------------------------------------------------
def _rot(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


R_REST = _rot((1, 2, 3), 0.8)
Q_REST = np.array([np.cos(0.4), *(np.sin(0.4) * np.array([1, 2, 3]) / np.sqrt(14))])
K_BALL = 3.0


@pytest.fixture(scope="module")
def top():
    """A rigid body on a ball joint (quaternion) with a rotational spring about a rest attitude
    ``R_REST``, in gravity -z; inertia, centre of mass and spring are changed as parameters."""
    body = fm.Body("top", 1.0, inertia=np.diag([1.0, 1.5, 2.0]))
    ball = fm.Spherical("ball", None, "top", stiffness=K_BALL, rest=Q_REST)
    return fm.compile_scene(fm.Scene([body], [ball], fm.UniformGravity((0, 0, -GRAV))))


def _no_spring(model):
    return fm.replace_body_param(model, "stiffness", "top", np.zeros(6))


def test_ball_joint_spring_frequencies_in_the_chart(top):
    """At the spring's rest attitude (not the identity) with the centre of mass at the joint:
    the spring P = 2k |vec(q_rest* q)|^2 is k |dtheta|^2 / 2 in the chart, so w^2 = eig(k I^-1)
    for any (here non-diagonal) inertia; three modes, no rigid ones."""
    R = _rot((0.3, -1.0, 0.5), 0.6)
    J = R @ np.diag([0.6, 0.9, 1.3]) @ R.T
    model = fm.replace_body_param(top, "inertia", "top", J)
    s = model.state(q={"ball": {"rotation": R_REST}})
    lin = fm.linearize(model, s)
    assert np.max(np.abs(lin.udot)) < 1e-12  # an equilibrium
    np.testing.assert_allclose(lin.K, K_BALL * np.eye(3), atol=1e-12)
    md = fm.modes(lin)
    np.testing.assert_allclose(md.omega, np.sqrt(np.sort(np.linalg.eigvalsh(K_BALL * np.linalg.inv(J)))), rtol=1e-10)
    assert lin.names == (("ball", "rotation.x"), ("ball", "rotation.y"), ("ball", "rotation.z"))
    # the chart: a mode shape's state is the rest attitude turned by exp(dtheta) in the body frame
    s1 = md.shape(0, amplitude=0.2)
    dth = 0.2 * np.real(md.vectors[:3, 0])
    got = np.asarray(fm.core.quat_to_matrix(s1.q))
    np.testing.assert_allclose(got, R_REST @ _rot(dth, np.linalg.norm(dth)), atol=1e-12)


def test_torque_free_spin_wobble_and_intermediate_axis(top):
    """Torque-free body (no spring, centre of mass at the joint) spinning at W about a principal
    axis: in the body-frame chart the wobble is at W sqrt((I3-I1)(I3-I2)/(I1 I2)) and the
    kinematic modes at W (a fixed attitude error seen from the spinning body), plus zero modes;
    about the intermediate axis the spin diverges at W sqrt((I2-I1)(I3-I2)/(I1 I3))."""
    model = _no_spring(top)
    I1, I2, I3 = 1.0, 1.5, 2.0
    W = 2.0
    s = model.state(u={"ball": {"rotation": [0.0, 0.0, W]}})
    md = fm.modes(model, s)
    wobble = W * np.sqrt((I3 - I1) * (I3 - I2) / (I1 * I2))
    np.testing.assert_allclose(md.omega, np.sort([W, wobble]), rtol=1e-10)
    assert len(md.rigid_eigenvalues) == 2 and md.stable
    # spin about the intermediate axis, y
    md = fm.modes(model, model.state(u={"ball": {"rotation": [0.0, W, 0.0]}}))
    rate = W * np.sqrt((I2 - I1) * (I3 - I2) / (I1 * I3))
    np.testing.assert_allclose(np.sort(md.real_eigenvalues), [-rate, rate], rtol=1e-10)
    assert not md.stable


def test_sleeping_top_nutation_and_precession(top):
    """A heavy symmetric top spinning upright at W (centre of mass l above the pivot, inertia
    I1 about the pivot, I3 about the axis): inertially, I1 s^2 - I3 W s + m g l = 0 gives the
    nutation and precession rates s; the body-frame chart sees them less the spin, |s - W|. This
    checks the chart's kinematic block -[omega0]x (a wrong sign or none gives other values)."""
    m, l, It, I3, W = 1.0, 0.1, 0.011, 0.02, 30.0
    model = fm.replace_body_param(fm.replace_body_param(_no_spring(top), "com", "top", [0.0, 0.0, l]),
                                  "inertia", "top", np.diag([It, It, I3]))
    s = model.state(u={"ball": {"rotation": [0.0, 0.0, W]}})
    lin = fm.linearize(model, s)
    assert np.max(np.abs(lin.udot)) < 1e-12
    I1 = It + m * l**2
    rates = np.roots([I1, -I3 * W, m * GRAV * l]).real
    md = fm.modes(lin)
    np.testing.assert_allclose(md.omega, np.sort(np.abs(rates - W)), rtol=1e-9)
    assert md.stable and len(md.rigid_eigenvalues) == 2


def test_no_equilibrium_names_the_coordinate(top):
    """A body torque about the free spin axis that nothing resists: no move of the attitude
    reduces it."""
    model = _no_spring(top)
    with pytest.raises(fm.SceneError, match=r"no equilibrium.*\('ball', 'rotation.z'\)"):
        fm.equilibrium(model, model.state(), loads=fm.Loads(body_torque=jnp.array([[0.0, 0.0, 1.0]])))
    with pytest.raises(fm.SceneError, match="expected a flexmb.Linearization or flexmb.Model"):
        fm.modes("model")
