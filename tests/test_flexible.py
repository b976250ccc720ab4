"""Flexible bodies: expected values from beam theory, conservation laws and the dense Lagrangian."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb.core import deformed_mass_properties, flexible_kinetic_energy, gravity_potential
from flexmb.core._rotation import quat_to_matrix, skew
from flexmb.model import Gravity
from flexmb.scene._flexible import invariants
from helpers import bisect_root

L, E, G, RHO, A, I = 2.0, 7e10, 2.6e10, 2700.0, 1e-4, 1e-9
CF_BETA_L = np.array([1.8751040687, 4.6940911330, 7.8547574382])


def _linearised(model, q, u, t=0.0):
    """Eigen-frequencies of the linearised free motion about (q, u) (first-order form)."""
    def f(x):
        n = model.nv
        return jnp.concatenate([x[n:], fm.forward_dynamics(model, fm.State(x[:n], x[n:]), t).udot])
    Jx = np.asarray(jax.jacfwd(f)(jnp.concatenate([q, u])))
    lam = np.linalg.eigvals(Jx)
    return np.sort(np.abs(lam.imag[lam.imag > 1e-9]))


def _cantilever(**kw):
    beam = fm.Beam("beam", L, E=E, G=G, rho=RHO, A=A, Iy=I, Iz=I, points={"tip": L, "mid": L / 2}, **kw)
    return fm.compile_scene(fm.Scene([beam], [fm.Fixed("clamp", None, "beam")]))


def test_invariants_equal_mass_point_quadrature():
    """Eq. 16 through the invariants vs 1/2 sum m |Ddot + Tdot (r + Phi d) + T Phi ddot|^2."""
    fd = fm.Beam("b", 1.3, A=2e-4, Iy=3e-9, Iz=5e-9, bending_y=3, bending_z=2, axial=2, torsion=2).discretize()
    S1, Ainv, B = invariants(fd)
    mass, com, inertia = fd.rigid_properties()
    rng = np.random.default_rng(0)
    n = fd.n_modes
    D, Dd = rng.normal(size=3), rng.normal(size=3)
    T = np.asarray(quat_to_matrix(jnp.asarray(rng.normal(size=4))))
    Td = T @ np.asarray(skew(jnp.asarray(rng.normal(size=3)))) + 0.3 * rng.normal(size=(3, 3))
    d, dd = 0.05 * rng.normal(size=n), rng.normal(size=n)
    K = flexible_kinetic_energy(mass, com, inertia, S1, Ainv, B, np.zeros(n), D, T, d, Dd, Td, dd)
    rho = fd.r + fd.Phi @ d
    vel = Dd + rho @ Td.T + (fd.Phi @ dd) @ T.T
    K_ref = 0.5 * np.sum(fd.m * np.sum(vel**2, -1))
    assert abs(float(K) - K_ref) <= 1e-13 * K_ref
    grav = Gravity("uniform", jnp.array([0.3, -1.0, -9.8]), jnp.zeros(()), jnp.zeros(3))
    c, Ic = deformed_mass_properties(mass, com, inertia, S1, Ainv, B, d)
    P = gravity_potential(grav, mass, c, Ic, D, T)
    P_ref = -np.sum(fd.m * ((D + rho @ T.T) @ np.array([0.3, -1.0, -9.8])))
    assert abs(float(P) - P_ref) <= 1e-12 * abs(P_ref)


def test_cantilever_frequencies_bending_axial_torsion():
    """Small-amplitude frequencies vs Euler-Bernoulli (beta_n L = 1.8751, 4.6941, 7.8548),
    axial ((2n-1) pi/2L sqrt(E/rho)) and torsional ((2n-1) pi/2L sqrt(G J / rho I_p)). (The
    nonlinear-strain basis swaps the first axial eigenfunction for a uniform stretch; the linear
    one is the eigenfunctions, whose frequencies the Ritz method reproduces exactly.)"""
    model = _cantilever(bending_y=3, bending_z=2, axial=2, torsion=2, strain="linear")  # eigenfunctions
    s = model.state()
    w = _linearised(model, s.q, s.u)
    bend = (CF_BETA_L / L) ** 2 * np.sqrt(E * I / (RHO * A))
    k = (2 * np.arange(1, 3) - 1) * np.pi / (2 * L)
    expected = np.sort(np.concatenate([bend, bend[:2], k * np.sqrt(E / RHO), k * np.sqrt(G / RHO)]))
    np.testing.assert_allclose(w, expected, rtol=1e-3)


def _tip_mass_beta(M, J, m_beam):
    """Root of the exact frequency equation of a clamped beam with a tip mass M and rotary
    inertia J: EI w''(L) = w^2 J w'(L), EI w'''(L) = -w^2 M w(L)."""
    rhoA = m_beam / L

    def det(bL):
        b = bL / L
        lam = b**4 * E * I / rhoA  # omega^2
        ch, sh, c, s = np.cosh(bL), np.sinh(bL), np.cos(bL), np.sin(bL)
        # w = C1 (cosh - cos) + C2 (sinh - sin)
        w, dw = np.array([ch - c, sh - s]), b * np.array([sh + s, ch - c])
        d2, d3 = b**2 * np.array([ch + c, sh + s]), b**3 * np.array([sh - s, ch + c])
        rows = np.array([E * I * d2 - lam * J * dw, E * I * d3 + lam * M * w])
        return np.linalg.det(rows) / ch**2

    return bisect_root(det, 0.5, 1.87) / L


def test_tip_body_frequency_needs_the_slope_attachment():
    """Cantilever + rigid tip body (mass M, rotary inertia J) vs the exact frequency equation;
    without the rotation of the joint frame with the beam's slope it is visibly wrong."""
    m_beam = RHO * A * L
    M, J = 0.5 * m_beam, 0.02 * m_beam * L**2
    beam = fm.Beam("beam", L, E=E, G=G, rho=RHO, A=A, Iy=I, Iz=I, bending_y=8)
    tip = fm.Body("tip", M, inertia=np.diag([J, J, J]))
    model = fm.compile_scene(fm.Scene([beam, tip], [fm.Fixed("clamp", None, "beam"),
                                                    fm.Fixed("weld", "beam", "tip", position=(L, 0, 0))]))
    s = model.state()
    w1 = _linearised(model, s.q, s.u)[0]
    beta = _tip_mass_beta(M, J, m_beam)
    w_exact = beta**2 * np.sqrt(E * I / (RHO * A))
    assert abs(w1 / w_exact - 1) < 1e-3, (w1, w_exact)
    no_slope = eqx.tree_at(lambda m: m.attach_rot, model, jnp.zeros_like(model.attach_rot))
    w1_wrong = _linearised(no_slope, s.q, s.u)[0]
    assert abs(w1_wrong / w_exact - 1) > 2e-2


def _rotating_beam(omega, n_bend=3, n_axial=4, strain="nonlinear"):
    beam = fm.Beam("blade", L, E=E, G=G, rho=RHO, A=A, Iy=I, Iz=I, bending_y=n_bend, bending_z=n_bend,
                   axial=n_axial, strain=strain)
    hub = fm.Revolute("hub", None, "blade", axis=(0, 0, 1), prescribed={"angle": lambda t: omega * t})
    return fm.compile_scene(fm.Scene([beam], [hub]))


@eqx.filter_jit
def _axial_residual_and_jacobian(model, q, ax):
    acc = lambda qa: fm.forward_dynamics(model, fm.State(q.at[ax].set(qa), jnp.zeros(model.nv))).udot[ax]  # noqa: E731
    return acc(q[ax]), jax.jacfwd(acc)(q[ax])


@eqx.filter_jit
def _state_jacobian(model, x):
    def f(x):
        n = model.nv
        return jnp.concatenate([x[n:], fm.forward_dynamics(model, fm.State(x[:n], x[n:])).udot])
    return jax.jacfwd(f)(x)


def _stretched_state(model, stretch=("axial",)):
    """Steady state of a spinning body: the ``stretch`` coordinates in equilibrium (Newton)."""
    names = model.coordinate_names()
    ax = jnp.asarray([i for i, (_, c) in enumerate(names) if c.startswith(stretch)])
    q = jnp.zeros(model.nq)
    for _ in range(8):
        r, Jr = _axial_residual_and_jacobian(model, q, ax)
        q = q.at[ax].add(-jnp.linalg.solve(Jr, r))
    return q


def _spinning_frequencies(model, kinds=None, stretch=("axial",), linear=False):
    """First frequency of each group of modes ``kinds`` (``{label: prefix}``; default flapwise
    ``bend_z`` and chordwise ``bend_y``) about the steady stretched state of a spinning body.
    ``linear`` switches the strain model off through its leaf (same compiled programs)."""
    kinds = kinds or {"bend_y": "bend_y", "bend_z": "bend_z"}
    if linear:
        model = eqx.tree_at(lambda m: m.strain_nonlinear, model, jnp.zeros_like(model.strain_nonlinear))
    names = model.coordinate_names()
    q = _stretched_state(model, stretch)
    Jx = np.asarray(_state_jacobian(model, jnp.concatenate([q, jnp.zeros(model.nv)])))
    out = {}
    for kind, prefix in kinds.items():
        idx = np.array([i for i, (_, c) in enumerate(names) if c.startswith(prefix)])
        n = model.nv
        sel = np.concatenate([idx, idx + n])
        lam = np.linalg.eigvals(Jx[np.ix_(sel, sel)])
        out[kind] = np.sort(np.abs(lam.imag[lam.imag > 1e-9]))[0]
    return out


def test_rotating_cantilever_southwell_stiffening():
    """First flapwise frequency of a spinning cantilever: w^2 = w0^2 + S Omega^2, S ~ 1.193
    (Southwell coefficient of the uniform cantilever, zero hub radius); the chordwise one rises
    less (w^2 ~ w0^2 + (S - 1) Omega^2: the centrifugal softening of in-plane motion)."""
    w0 = (CF_BETA_L[0] / L) ** 2 * np.sqrt(E * I / (RHO * A))
    Om = 0.5 * w0  # Southwell's relation is the small-spin limit (S drifts down at higher spin)
    model = _rotating_beam(Om)
    f = _spinning_frequencies(model)
    S_flap = (f["bend_z"] ** 2 - w0**2) / Om**2
    S_chord = (f["bend_y"] ** 2 - w0**2) / Om**2
    assert abs(S_flap - 1.193) < 0.01, S_flap
    assert abs(S_chord - 0.193) < 0.01, S_chord
    # the linear strain has no stiffening: the flapwise frequency stays put
    f_lin = _spinning_frequencies(model, linear=True)
    assert abs(f_lin["bend_z"] / w0 - 1) < 1e-2


def test_user_supplied_modes_reproduce_the_beam():
    """A ModalBody built from sampled shapes (as from an FE model) gives the same frequencies."""
    fd = fm.Beam("b", L, E=E, rho=RHO, A=A, Iy=I, Iz=I, bending_y=3).discretize()
    mb = fm.ModalBody("b", fd.r, fd.m, fd.Phi, fd.stiffness)
    model = fm.compile_scene(fm.Scene([mb], [fm.Fixed("clamp", None, "b")]))
    s = model.state()
    w = _linearised(model, s.q, s.u)
    np.testing.assert_allclose(w, (CF_BETA_L / L) ** 2 * np.sqrt(E * I / (RHO * A)), rtol=1e-3)
    with pytest.raises(fm.SceneError, match="body 'b'.*point 'p'.*not one of the sample points"):
        fm.ModalBody("b", fd.r, fd.m, fd.Phi, fd.stiffness, points={"p": (0.123, 0.4, 0)}).validated()


def test_outputs_tip_deflection_and_strain_of_a_static_cantilever():
    """Static tip load P on a cantilever: tip deflection P L^3 / 3EI and root curvature P L / EI
    (converged with the mode count), read through deflections() and beam_strain()."""
    model = _cantilever(bending_y=6)
    P = 0.02
    f = jnp.zeros((2, 3)).at[model.point_index("tip"), 1].set(P)
    loads = fm.Loads(point_force=f)
    u = jnp.zeros(model.nv)
    acc = lambda q: fm.forward_dynamics(model, fm.State(q, u), loads=loads).udot  # noqa: E731
    q = jnp.zeros(model.nq)
    for _ in range(3):
        q = q - jnp.linalg.solve(jax.jacfwd(acc)(q), acc(q))
    s = fm.State(q, u)
    local, _ = fm.deflections(model, s)
    assert abs(float(local[model.point_index("tip"), 1]) / (P * L**3 / (3 * E * I)) - 1) < 2e-3
    st = fm.beam_strain(model, s, "beam", 0.0, fibre=(0.01, 0.0))
    assert abs(float(st["curvature_y"]) / (P * L / (E * I)) - 1) < 3e-2
    kin, strain = fm.modal_energies(model, s)["beam"]
    assert float(kin) == 0.0 and abs(float(strain) / (P**2 * L**3 / (6 * E * I)) - 1) < 3e-3


def test_flexible_validation_names_the_field():
    with pytest.raises(fm.SceneError, match="body 'b': field 'length' must be positive"):
        fm.Beam("b", -1.0).validated()
    with pytest.raises(fm.SceneError, match="body 'b': field 'boundary'"):
        fm.Beam("b", 1.0, boundary="simply").validated()
    with pytest.raises(fm.SceneError, match="body 'b': field 'bending_y' must be a non-negative integer"):
        fm.Beam("b", 1.0, bending_y=-1).validated()
    with pytest.raises(fm.SceneError, match="body 'b': point 'p' at x = 2.0 is off the beam"):
        fm.Beam("b", 1.0, points={"p": 2.0}).validated()
    with pytest.raises(fm.SceneError, match="body 'b': field 'E' must be positive"):
        fm.Beam("b", 1.0, E=lambda x: 0 * x).discretize()
    with pytest.raises(fm.SceneError, match="body 'b': field 'damping_ratio'"):
        fm.Beam("b", 1.0, bending_y=2, damping_ratio=[0.1]).discretize()


def test_cantilever_plate_frequencies():
    """Square cantilever plate, nu = 0.3: frequency parameters w a^2 sqrt(rho h / D) vs Leissa's
    (NASA SP-160) 3.492, 8.525, 21.43, 27.33, 31.11 (the beam-function Ritz basis converges from
    above). With nu = 0 the products X_k(x) * 1 are exact plate modes, so the beam values
    (1.8751^2, 4.6941^2) must appear exactly."""
    a, h, E, rho = 1.0, 0.01, 7e10, 2700.0
    plate = fm.Plate("plate", a, a, h, E=E, nu=0.3, rho=rho, modes_x=4, modes_y=4, points={"corner": (a, a / 2)})
    model = fm.compile_scene(fm.Scene([plate], [fm.Fixed("clamp", None, "plate")]))
    s = model.state()
    w = _linearised(model, s.q, s.u)
    D = E * h**3 / (12 * (1 - 0.3**2))
    lam = w[:5] * a**2 * np.sqrt(rho * h / D)
    np.testing.assert_allclose(lam, [3.492, 8.525, 21.43, 27.33, 31.11], rtol=5e-3)
    assert np.all(lam >= np.array([3.492, 8.525, 21.43, 27.33, 31.11]) * (1 - 1e-3))
    fd = fm.Plate("p0", a, a, h, E=E, nu=0.0, rho=rho, modes_x=3, modes_y=2).discretize()
    ev = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(fd.mass_matrix(), fd.stiffness)).real))
    lam0 = ev * a**2 * np.sqrt(rho * h / (E * h**3 / 12))
    for beam_value in CF_BETA_L[:2] ** 2:
        assert np.min(np.abs(lam0 / beam_value - 1)) < 1e-8
    # in-plane: with nu = 0 the rod modes u = sin((2k - 1) pi x / 2a) are exact plate modes
    fm_ = fm.Plate("pm", a, 0.2 * a, h, E=E, nu=0.0, rho=rho, modes_x=1, modes_y=1, membrane_x=3, membrane_y=2)
    fd = fm_.discretize()
    ev = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(fd.mass_matrix(), fd.stiffness)).real))
    for k in (1, 2):
        w_rod = (2 * k - 1) * np.pi / (2 * a) * np.sqrt(E / rho)
        assert np.min(np.abs(ev / w_rod - 1)) < 1e-8
    with pytest.raises(fm.SceneError, match="body 'p': field 'strain' must be 'nonlinear' or 'linear'"):
        fm.Plate("p", 1.0, 1.0, 0.01, strain="quadratic").validated()


def test_spinning_plate_von_karman_stiffening():
    """A cantilever plate strip (nu = 0) spinning about its normal at Omega: the first bending
    frequency obeys Southwell's w^2 = w0^2 + S Omega^2 with the beam's S ~ 1.193, because the
    width-integrated membrane force is ``rho h b Omega^2 (a^2 - x^2)/2`` by equilibrium alone and
    ``w = X_1(x)`` is an exact plate mode at nu = 0. The stiffening comes from the von Karman
    coupling ``u_x w_x^2/2``: with the linear strain the frequency stays at the beam value."""
    a, b, h, E, rho = 1.0, 0.2, 0.01, 7e10, 2700.0
    w0 = (CF_BETA_L[0] / a) ** 2 * np.sqrt(E * h**2 / (12 * rho))
    Om = 0.5 * w0
    plate = fm.Plate("plate", a, b, h, E=E, nu=0.0, rho=rho, modes_x=2, modes_y=1, membrane_x=3, membrane_y=2)
    hub = fm.Revolute("hub", None, "plate", axis=(0, 0, 1), prescribed={"angle": lambda t: Om * t})
    model = fm.compile_scene(fm.Scene([plate], [hub]))
    f = _spinning_frequencies(model, {"w": "w"}, stretch=("u", "v"))
    S = (f["w"] ** 2 - w0**2) / Om**2
    assert abs(S - 1.193) < 0.01, S
    f_lin = _spinning_frequencies(model, {"w": "w"}, stretch=("u", "v"), linear=True)
    assert abs(f_lin["w"] / w0 - 1) < 1e-6
    # the stretched state's membrane strain at mid-span: sigma_xx / E = rho Omega^2 (a^2 - x^2) / 2E
    state = fm.State(_stretched_state(model, ("u", "v")), jnp.zeros(model.nv))
    st = fm.plate_strain(model, state, "plate", (a / 2, 0.0), z=h / 2)
    assert abs(float(st["membrane"][0]) / (rho * Om**2 * 0.75 * a**2 / (2 * E)) - 1) < 2e-2
    np.testing.assert_allclose(np.asarray(st["fibre"]), np.asarray(st["membrane"]), atol=1e-18)  # no bending
    with pytest.raises(fm.SceneError, match="beam_strain: body 'plate' is a plate body.*plate_strain"):
        fm.beam_strain(model, state, "plate", 0.5)
    with pytest.raises(fm.SceneError, match="plate_strain: point .* is off plate 'plate'"):
        fm.plate_strain(model, state, "plate", (a / 2, b))


def test_hanging_tether_tension_from_the_nonlinear_strain():
    """A tether hanging under gravity: its transverse stiffness comes only from the tension the
    nonlinear strain supplies (axial stretch under its own weight). Exact (hanging chain):
    w_n = (j_{0,n} / 2) sqrt(g / L), j_{0,1} = 2.404826; the string basis converges from above."""
    Lt, g = 2.0, 9.81
    rope = fm.Tether("rope", Lt, E=2e8, rho=1000, A=1e-5, bending_y=6, axial=4)
    model = fm.compile_scene(fm.Scene([rope], [fm.Fixed("top", None, "rope")], fm.UniformGravity((g, 0, 0))))
    names = model.coordinate_names()
    ax = np.array([i for i, (_, c) in enumerate(names) if c.startswith("axial")])
    tr = np.array([i for i, (_, c) in enumerate(names) if c.startswith("bend")])
    u = jnp.zeros(model.nv)
    acc = jax.jit(lambda q: fm.forward_dynamics(model, fm.State(q, u)).udot)
    q = jnp.zeros(model.nq)
    for _ in range(6):  # static stretch under its own weight
        Jq = jax.jacfwd(acc)(q)
        q = q.at[ax].add(-jnp.linalg.solve(Jq[np.ix_(ax, ax)], acc(q)[ax]))
    Kt = np.asarray(jax.jacfwd(acc)(q))[np.ix_(tr, tr)]
    w1 = np.sort(np.sqrt(-np.linalg.eigvals(Kt).real))[0] / np.sqrt(g / Lt)
    assert 0.0 <= w1 / (2.404826 / 2) - 1 < 1e-2, w1


def test_spin_up_bounded_with_the_nonlinear_strain_unbounded_with_the_linear():
    """The spin-up manoeuvre of the issue (Kane, Ryan & Banerjee's beam: L = 10 m, E = 7e10,
    rho = 3000, A = 4e-4, I = 2e-7; hub angle (W/T)[t^2/2 + (T/2 pi)^2 (cos(2 pi t/T) - 1)],
    then W (t - T/2), W = 6 rad/s, T = 15 s; first bending frequency 3.8 rad/s, passed at
    t ~ 8.5 s). With the nonlinear strain (one bending, one axial shape) the in-plane tip
    deflection stays bounded, well under 1 m, and settles after T; with the linear strain it
    grows without bound once the spin passes the first frequency. (Converged histories with
    more shapes: experiments/spinup.py.)"""
    Lb, W, Ts = 10.0, 6.0, 15.0

    def angle(t):
        ramp = (W / Ts) * (t**2 / 2 + (Ts / (2 * np.pi)) ** 2 * (jnp.cos(2 * np.pi * t / Ts) - 1))
        return jnp.where(t <= Ts, ramp, W * (t - Ts / 2))

    def tip_history(strain, axial):
        beam = fm.Beam("beam", Lb, E=7e10, rho=3000, A=4e-4, Iy=2e-7, Iz=2e-7, bending_y=1, axial=axial,
                       strain=strain, points={"tip": Lb})
        model = fm.compile_scene(fm.Scene([beam], [fm.Revolute("hub", None, "beam", axis=(0, 0, 1),
                                                               prescribed={"angle": angle})]))
        tr = fm.simulate(model, model.state(), 18.0, n_save=37, rtol=1e-7, atol=1e-9, max_steps=200_000, throw=False)
        tip = model.point_index("tip")
        d = jax.vmap(lambda q, u, t: fm.deflections(model, fm.State(q, u), t)[0][tip, 1])(tr.q, tr.u, tr.ts)
        return np.asarray(tr.ts), np.asarray(d)

    ts, d = tip_history("nonlinear", 1)
    peak = np.abs(d).max()
    assert np.all(np.isfinite(d)) and 0.05 < peak < 1.0, peak
    assert np.abs(d[ts >= 16.0]).max() < 0.1 * peak  # settled after T
    ts, d = tip_history("linear", 0)
    assert np.abs(d[ts <= 6.0]).max() < 1.0  # below the first frequency: small
    assert not np.all(np.isfinite(d)) or np.abs(d[ts >= 12.0]).max() > 1e3  # then without bound
