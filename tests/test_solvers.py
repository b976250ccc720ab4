"""Solvers by name, the classical RK4, the IMEX split of the modal oscillators and the rule of
``solver="auto"`` (flexmb._solvers, docs/performance.md, "Speed against accuracy")."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb import scenes
from flexmb import _solvers as solvers


@pytest.fixture(scope="module")
def pendulum():
    m = fm.compile_scene(scenes.chain(1))
    return m, m.state({"hinge0": {"angle": 1.0}})


def slewed_tube(axial=2, bending=2, damping_ratio=None, rayleigh=(0.0, 2.5e-4), E=2.1e11, hub_inertia=None):
    """A steel tube on a hub slewed by a quintic (stiff: the axial shapes reach 8e3 rad/s;
    stiffness-proportional damping overdamps them by default)."""
    r_o, r_i = 0.03, 0.027
    A, I = np.pi * (r_o**2 - r_i**2), np.pi * (r_o**4 - r_i**4) / 4
    beam = fm.Beam("beam", 4.0, E=E, rho=7850.0, A=A, Iy=I, Iz=I, bending_y=bending, axial=axial,
                   damping_ratio=damping_ratio, rayleigh=None if damping_ratio is not None else rayleigh,
                   points={"tip": 4.0})
    if hub_inertia is not None:
        disc = fm.Body("disc", 5.0, inertia=np.diag([hub_inertia / 2, hub_inertia / 2, hub_inertia]))
        return fm.Scene([disc, beam], [fm.Revolute("hub", None, "disc", (0, 0, 1)), fm.Fixed("clamp", "disc", "beam")],
                        fm.NoGravity())

    def angle(t):
        s = jnp.clip(t / 0.5, 0.0, 1.0)
        return 0.3 * s**3 * (10 - 15 * s + 6 * s**2)
    hub = fm.Revolute("hub", None, "beam", axis=(0, 0, 1), prescribed={"angle": angle})
    return fm.Scene([beam], [hub], fm.NoGravity())


@pytest.fixture(scope="module")
def tube():
    m = fm.compile_scene(slewed_tube())
    return m, m.state()


def test_names_case_insensitive_and_errors():
    assert isinstance(solvers.solver_by_name("Tsit5"), diffrax.Tsit5)
    assert isinstance(solvers.solver_by_name("kencarp4"), diffrax.KenCarp4)
    assert isinstance(solvers.solver_by_name("RK4"), solvers.RK4)
    assert solvers.solver_by_name("AUTO") == "auto"
    s = diffrax.Dopri8()
    assert solvers.solver_by_name(s) is s
    with pytest.raises(fm.SceneError, match="unknown Diffrax solver 'tsit6' \\(one of 'auto', 'bosh3'"):
        solvers.solver_by_name("tsit6")
    with pytest.raises(fm.SceneError, match="expected a Diffrax solver or its name, got 3"):
        solvers.solver_by_name(3)


def test_rk4_converges_at_fourth_order(pendulum):
    """Fixed-step RK4 on the pendulum: halving the step divides the error by 2^4 = 16."""
    m, s = pendulum
    ref = fm.simulate(m, s, 1.0, n_save=2, solver="dopri8", rtol=1e-13, atol=1e-13).q[-1, 0]
    errs = [abs(float(fm.simulate(m, s, 1.0, n_save=2, solver="rk4", adaptive=False, dt0=dt,
                                  rtol=1e-3, atol=1e-5).q[-1, 0] - ref)) for dt in (0.02, 0.01, 0.005)]
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(rates - 4.0) < 0.25) and np.all(np.diff(rates) > 0), rates  # towards 4


@pytest.mark.parametrize("cls, zeta", [(diffrax.Tsit5, 0.0), (diffrax.Tsit5, 0.05), (diffrax.Dopri5, 0.0)])
def test_stability_reach_bounds_the_linear_test_equation(cls, zeta):
    """Fixed steps of the solver on ``y' = lambda y`` with ``|lambda| h`` just inside the reach
    keep ``|y|`` from growing (no more than the exact decay allows); just outside, it grows."""
    c = solvers.stability_reach(cls, zeta)
    ray = -zeta + 1j * np.sqrt(1 - zeta**2)

    def growth(x):
        lam = x * ray  # h = 1
        term = diffrax.ODETerm(lambda t, y, a: jnp.stack([lam.real * y[0] - lam.imag * y[1],
                                                          lam.imag * y[0] + lam.real * y[1]]))
        sol = diffrax.diffeqsolve(term, cls(), 0.0, 4000.0, 1.0, jnp.array([1.0, 0.0]),
                                  stepsize_controller=diffrax.ConstantStepSize(), max_steps=4001)
        return float(jnp.linalg.norm(sol.ys[-1]))

    assert growth(0.97 * c) <= 1.0
    assert growth(1.03 * c) > 1.0


def test_imex_split_is_exact_and_takes_the_modal_oscillators(tube):
    """``f_E + f_I = f`` at a deformed, moving state; ``f_I``'s rows are the modal ones."""
    m, s = tube
    rng = np.random.default_rng(1)
    q = s.q + 1e-3 * rng.normal(size=s.q.shape)
    u = s.u + 1e-2 * rng.normal(size=s.u.shape)
    y = (q, u, jnp.zeros(()), jnp.zeros(()))
    field = fm.vector_field(m, None, True)
    terms = solvers.imex_terms(m, field, fm.State(q, u), 0.2)
    fe, fi = (t.vf(0.2, y, None) for t in terms.terms)
    full = field(0.2, y, None)
    for a, b, c in zip(fe, fi, full):
        np.testing.assert_allclose(np.asarray(a) + np.asarray(b), np.asarray(c), rtol=1e-12, atol=1e-9)
    # the modal dq/dt rows of f_I carry the modal rates; f_E has none of them
    np.testing.assert_allclose(np.asarray(fi[0]), np.asarray(u), rtol=0, atol=0)
    np.testing.assert_allclose(np.asarray(fe[0]), 0.0, atol=0)


def test_implicit_oscillators_have_the_coupled_frequencies():
    """On a beam clamped to a free hub, the implicit term's linear system (the modal block of
    ``M^-1`` at rest, the Schur complement) has the natural frequencies of the coupled system,
    as :func:`flexmb.modes` finds them from the linearised order-N dynamics (the hub's rigid
    rotation is the zero frequency)."""
    m = fm.compile_scene(slewed_tube(hub_inertia=0.2, rayleigh=(0.0, 0.0)))
    s = m.state()
    osc = solvers.modal_oscillators(m)
    Minv = np.asarray(solvers.modal_mass_inverse(m, osc, s, 0.0))
    K = np.asarray(osc.stiffness[0])
    own = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.inv(np.asarray(osc.mass_inverse[0])) @ K).real))
    coupled = np.sqrt(np.sort(np.linalg.eigvals(Minv @ K).real))
    modes = fm.modes(m, s)
    found = np.asarray(modes.omega)[np.asarray(modes.omega) > 1e-6]
    for w in coupled:
        assert np.min(np.abs(found / w - 1)) < 1e-8, (w, found)
    assert abs(own[0] / coupled[0] - 1) > 0.05  # the light hub matters: the body's own mass is wrong


def test_imex_takes_far_fewer_steps_and_agrees(tube):
    """KenCarp4 with the modal split against Tsit5 on the stiff tube (overdamped axial shapes):
    the same tip history to the tolerance's accuracy, in a fraction of the steps (Tsit5's step
    is held at its stability reach over the highest modal eigenvalue, at least
    ``omega_max T / reach`` steps; the IMEX one follows the bending)."""
    m, s = tube
    tip = m.point_index("tip")
    kw = dict(n_save=11, outputs=False)
    ref = fm.simulate(m, s, 0.6, solver="tsit5", rtol=1e-9, atol=1e-11, **kw)
    explicit = fm.simulate(m, s, 0.6, solver="tsit5", rtol=1e-4, atol=1e-6, **kw)
    imex = fm.simulate(m, s, 0.6, solver="kencarp4", rtol=1e-4, atol=1e-6, **kw)

    def tip_y(tr):
        return np.asarray(jax.vmap(lambda q, u, t: fm.deflections(m, fm.State(q, u), t)[0][tip, 1])(tr.q, tr.u, tr.ts))
    d_ref, d = tip_y(ref), tip_y(imex)
    assert np.max(np.abs(d - d_ref)) < 1e-2 * np.max(np.abs(d_ref))
    est = solvers.stiffness_estimate(m, 1e-4)
    assert int(explicit.num_steps) > 0.7 * est.omega_max * 0.6 / est.reach
    assert int(imex.num_steps) < int(explicit.num_steps) / 5
    assert imex.solver == "kencarp4" and imex.solver_reason == "given"


def test_auto_chooses_by_the_stiffness_estimate(tube, pendulum):
    m, s = tube
    tr = fm.simulate(m, s, 0.05, n_save=3, outputs=False, rtol=1e-4, atol=1e-6)
    assert tr.solver == "kencarp4"
    assert tr.solver_reason.startswith("auto: kencarp4 (stiff: highest modal frequency")
    assert "body 'beam'" in tr.solver_reason
    # the same tube with light modal damping: stiff, but an implicit solver would resolve the
    # excited axial vibration as well
    light = fm.compile_scene(slewed_tube(damping_ratio=0.005))
    est = solvers.stiffness_estimate(light, 1e-4)
    assert est.stiff and not est.implicit_pays
    solver, why = solvers.choose_solver(light, 1e-4)
    assert isinstance(solver, diffrax.Tsit5) and "damping ratio 0.005 is below" in why
    # the damped tube at a tight tolerance: Tsit5's stability-limited steps are cheaper
    solver, why = solvers.choose_solver(m, 1e-6)
    assert isinstance(solver, diffrax.Tsit5) and "rtol 1e-06 is tighter than 0.0001" in why
    # no axial shapes: the highest bending frequency does not hold the explicit step
    soft = fm.compile_scene(slewed_tube(axial=0))
    assert not solvers.stiffness_estimate(soft, 1e-4).stiff
    assert solvers.choose_solver(soft, 1e-4)[1].startswith("auto: tsit5 (not stiff")
    mp, sp = pendulum
    tr = fm.simulate(mp, sp, 0.05, n_save=3, outputs=False)
    assert (tr.solver, tr.solver_reason) == ("tsit5", "auto: tsit5 (rigid scene: no modal stiffness)")


def test_stiffness_estimate_matches_the_beam_frequencies():
    """omega_min: the first bending frequency 1.8751^2 sqrt(EI / rho A L^4); omega_max: the
    higher Ritz frequency of the axial basis (the uniform stretch and sin(pi x / 2L), with the
    nonlinear strain), integrated here by hand (undamped)."""
    m = fm.compile_scene(slewed_tube(rayleigh=(0.0, 0.0)))
    est = solvers.stiffness_estimate(m, 1e-6)
    E, rho, L = 2.1e11, 7850.0, 4.0
    r_o, r_i = 0.03, 0.027
    A, I = np.pi * (r_o**2 - r_i**2), np.pi * (r_o**4 - r_i**4) / 4
    w1 = 1.8751**2 * np.sqrt(E * I / (rho * A * L**4))
    assert abs(est.omega_min / w1 - 1) < 1e-3
    x, wq = np.polynomial.legendre.leggauss(40)
    x, wq = L * (x + 1) / 2, wq * L / 2
    phi = np.stack([x / L, np.sin(np.pi * x / (2 * L))])
    dphi = np.stack([np.full_like(x, 1 / L), np.pi / (2 * L) * np.cos(np.pi * x / (2 * L))])
    M = rho * A * np.einsum("q,iq,jq->ij", wq, phi, phi)
    K = E * A * np.einsum("q,iq,jq->ij", wq, dphi, dphi)
    ritz = np.sqrt(np.linalg.eigvals(np.linalg.solve(M, K)).real.max())
    assert abs(est.omega_max / ritz - 1) < 1e-6
    assert est.stiff and not est.implicit_pays and est.body_max == "beam" and est.damping_ratio < 1e-9
