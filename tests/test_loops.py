"""Closed loops through cut joints (issue: cut joints; docs/formulation.md §6, Eqs. 23 and 29).

Expected values come from the closed-form loop closure of a four-bar, from the dense KKT
system with the same constraints, and from conservation laws.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb import scenes

A, B, C, D = 1.0, 3.0, 2.5, 3.0  # Grashof crank-rocker
OMEGA = 2 * np.pi


def closed_form(theta2):
    """Coupler and rocker absolute angles of the four-bar (open branch, rocker below the
    crank-pivot line of sight), by the law of cosines."""
    Ax, Ay = A * np.cos(theta2), A * np.sin(theta2)
    ex, ey = Ax - D, Ay
    f = np.hypot(ex, ey)
    theta4 = np.arctan2(ey, ex) - np.arccos((C * C + f * f - B * B) / (2 * C * f))
    Bx, By = D + C * np.cos(theta4), C * np.sin(theta4)
    theta3 = np.arctan2(By - Ay, Bx - Ax)
    return theta3, theta4


def wrap(x):
    return np.angle(np.exp(1j * np.asarray(x)))


def guess(model, theta2=0.0, err=0.1):
    th3, th4 = closed_form(theta2)
    q = {"j_coupler": {"angle": th3 - theta2 + err}, "j_rocker": {"angle": th4 - err}}
    if ("j_crank", "angle") in model.topo.state.q_index:
        q["j_crank"] = {"angle": theta2}
    return model.state(q=q)


@pytest.fixture(scope="module")
def driven():
    model = fm.compile_scene(scenes.four_bar(A, B, C, D, crank_speed=OMEGA))
    s0 = fm.assemble(model, guess(model))
    return model, s0, fm.simulate(model, s0, 2.0, n_save=401, rtol=1e-10, atol=1e-10)


@pytest.fixture(scope="module")
def free():
    model = fm.compile_scene(scenes.four_bar(A, B, C, D))
    s = guess(model)
    s = fm.State(s.q, s.u.at[model.topo.state.v_index[("j_crank", "angle")][0]].set(3.0))
    return model, fm.assemble(model, s, hold=[("j_crank", "angle")])


def test_four_bar_driven_matches_closed_form(driven):
    model, s0, tr = driven
    th2 = OMEGA * np.asarray(tr.ts)
    th3, th4 = closed_form(th2)
    coupler = np.asarray(tr.coordinate("j_coupler", "angle")) + th2  # absolute coupler angle
    rocker = np.asarray(tr.coordinate("j_rocker", "angle"))
    assert np.abs(wrap(coupler - th3)).max() < 1e-8
    assert np.abs(wrap(rocker - th4)).max() < 1e-8
    # the rocker swings (a crank-rocker), the crank turns twice
    assert np.ptp(rocker) > 0.5
    assert np.abs(tr.loop_residual).max() < 1e-9


def test_four_bar_actuator_power_balances_energy(driven):
    """The cut and tree reactions do no work: the crank's actuator torque times its speed is
    the rate of change of the mechanism's energy."""
    model, s0, tr = driven
    tau = np.asarray(tr.reaction("j_crank")[1][:, 2])  # torque about the hinge axis
    E = np.asarray(tr.total)
    t = np.asarray(tr.ts)
    h = t[1] - t[0]
    dE = (E[:-4] - 8 * E[1:-3] + 8 * E[3:-1] - E[4:]) / (12 * h)  # fourth order: O(h^4) ~ 1e-5 here
    power = tau[2:-2] * OMEGA
    assert np.abs(power).max() > 10.0  # the actuator works hard against gravity and inertia
    assert np.abs(dE - power).max() < 1e-4 * np.abs(power).max()


def test_cut_reactions_close_the_rockers_free_body_diagram(free):
    """Newton-Euler for the rocker of a swinging four-bar: hinge reaction + cut wrench + weight
    equal its mass times the centre-of-mass acceleration, and the moments about its fixed hinge
    equal ``I_O alpha`` (``I_O = m c^2 / 3`` of a uniform rod)."""
    model, s0 = free
    dyn = fm.forward_dynamics(model, s0)
    _assert_dynamics_agree(dyn, fm.dense_forward_dynamics(model, s0, method="cholesky"))
    i = model.topo.state.v_index[("j_rocker", "angle")][0]
    th4 = float(s0.q[model.topo.state.q_index[("j_rocker", "angle")][0]])
    w4, a4 = float(s0.u[i]), float(dyn.udot[i])
    assert abs(w4) > 0.1 and abs(a4) > 0.1
    e, ez = np.array([np.cos(th4), np.sin(th4), 0.0]), np.array([0.0, 0.0, 1.0])
    m, rc = 1.0, 0.5 * C * e
    weight = m * np.array([0.0, -9.81, 0.0])
    b = model.body_index("rocker")
    f_hinge, t_hinge = np.asarray(dyn.reaction_force[b]), np.asarray(dyn.reaction_torque[b])
    f_cut, t_cut = np.asarray(dyn.cut_force[0]), np.asarray(dyn.cut_torque[0])
    a_c = a4 * np.cross(ez, rc) - w4**2 * rc
    np.testing.assert_allclose(f_hinge + f_cut + weight, m * a_c, atol=1e-9)
    moment = t_hinge + np.cross(C * e, f_cut) + t_cut + np.cross(rc, weight)
    np.testing.assert_allclose(moment, m * C**2 / 3 * a4 * ez, atol=1e-9)
    assert np.linalg.norm(f_cut) > 1.0  # the coupler really carries load


def _cut_tree():
    """A random 3D tree (free root, mixed joints, springs and dampers) with a flexible beam,
    closed by a revolute cut from the beam's tip to another body and a spherical cut to the
    inertial frame."""
    sc = scenes.random_tree(4, seed=2, kinds=("revolute", "spherical", "universal", "prismatic"))
    beam = fm.Beam("beam", 1.2, E=7e10, rho=2700.0, A=1e-4, Iy=2e-9, Iz=3e-9, bending_y=1,
                   bending_z=1, torsion=1)
    rng = np.random.default_rng(1)
    cuts = [fm.Cut(fm.Revolute("c_rev", "beam", "b3", rng.normal(size=3), position=(1.2, 0.0, 0.0)),
                   position=rng.normal(size=3), orientation=scenes.random_rotation(rng)),
            fm.Cut(fm.Spherical("c_sph", None, "b2", position=rng.normal(size=3)),
                   position=rng.normal(size=3), baumgarte=(3.0, 5.0))]
    joints = list(sc.joints) + [fm.Universal("j_beam", "b1", "beam", position=(0.1, 0.2, 0.0))]
    return fm.Scene(list(sc.bodies) + [beam], joints, sc.gravity, cuts=cuts)


def test_order_n_cut_multipliers_match_dense():
    """Order-N tree elimination + cut multipliers (Eq. 29) vs the dense KKT system, at a random
    state off the constraint manifold (the Baumgarte terms then matter), with a flexible beam
    inside a loop. (The dense Cholesky route is checked on the four-bar.)"""
    model = fm.compile_scene(_cut_tree())
    assert model.topo.cuts.n_rows == 8 and model.topo.flex.n_modes == 3
    s = scenes.random_state(model, seed=0, scale=0.3)
    loads = fm.Loads(effort=jnp.asarray(np.random.default_rng(0).normal(size=model.nv)))
    on = fm.forward_dynamics(model, s, loads=loads)
    de = fm.dense_forward_dynamics(model, s, loads=loads, method="kkt")
    _assert_dynamics_agree(on, de)
    assert np.abs(on.cut_force).max() > 1e-3


def _assert_dynamics_agree(on, de):
    assert np.abs(on.udot - de.udot).max() < 1e-10 * np.abs(de.udot).max()
    for a, b in ((on.multipliers, de.multipliers), (on.cut_force, de.cut_force),
                 (on.cut_torque, de.cut_torque), (on.reaction_force, de.reaction_force)):
        assert np.abs(a - b).max() < 1e-10 * max(np.abs(b).max(), 1.0)


def _residual(model, tr):
    return np.abs(np.asarray(jax.vmap(lambda q, u: fm.loop_residual(model, fm.State(q, u)))(tr.q, tr.u))).max(-1)


def _energy(model, tr):
    e = jax.vmap(lambda q, u: fm.energy(model, fm.State(q, u)))(tr.q, tr.u)
    return np.asarray(e.kinetic), np.asarray(e.total)


def test_drift_bounded_with_baumgarte_grows_without(free):
    """A free four-bar swinging under gravity for 20 s at a loose tolerance: the cut-constraint
    residual stays below 1e-6 with the default Baumgarte gains (and below 1e-12 at the saved
    times with projection); with the gains off it grows."""
    model, s0 = free
    kw = dict(n_save=41, rtol=1e-6, atol=1e-6, outputs=False)
    g_on = _residual(model, fm.simulate(model, s0, 20.0, **kw))
    off_model = eqx.tree_at(lambda m: m.cut.baumgarte, model, jnp.zeros_like(model.cut.baumgarte))
    g_off = _residual(model, fm.simulate(off_model, s0, 20.0, **kw))
    assert g_on.max() < 1e-6
    assert g_off[-10:].max() > 10 * g_on.max()
    assert g_off[-10:].max() > 5 * g_off[:10].max()  # it grows with time
    proj = fm.simulate(off_model, s0, 5.0, projection=True, n_save=11, rtol=1e-6, atol=1e-6,
                       outputs=False)
    assert _residual(model, proj).max() < 1e-12


def test_conservative_loop_conserves_energy(free):
    model, s0 = free
    K, E = _energy(model, fm.simulate(model, s0, 4.0, n_save=41, rtol=1e-10, atol=1e-10, outputs=False))
    assert np.ptp(K) > 1.0  # it really swings
    assert np.abs(E - E[0]).max() < 1e-7 * np.abs(K).max()


@pytest.fixture(scope="module")
def flexible_loop():
    beam = fm.Beam("coupler", B, E=7e10, rho=2700.0, A=1e-4, Iy=1e-8, Iz=1e-8, bending_y=1,
                   points={"coupler_tip": B})
    model = fm.compile_scene(scenes.four_bar(A, B, C, D, flexible_coupler=beam))
    s0 = fm.assemble(model, guess(model), hold=[("j_crank", "angle")])
    return model, s0


def test_flexible_loop_conserves_energy(flexible_loop):
    model, s0 = flexible_loop
    tr = fm.simulate(model, s0, 1.0, n_save=21, rtol=1e-10, atol=1e-10, outputs=False)
    K, E = _energy(model, tr)
    defl = np.asarray(tr.q[:, model.topo.state.q_index[("coupler", "bend_y1")][0]])
    assert np.abs(defl).max() > 1e-5  # the coupler bends under the loop's loads
    assert np.abs(E - E[0]).max() < 1e-7 * np.abs(K).max()
    assert _residual(model, tr).max() < 1e-8


# ---- validation ------------------------------------------------------------------------------


def test_redundant_cut_is_reported_with_rows():
    model = fm.compile_scene(scenes.four_bar(A, B, C, D, cut="revolute"))
    with pytest.raises(fm.SceneError, match=r"redundant.*joint 'pin' row (t3|rx|ry)"):
        fm.assemble(model, guess(model), hold=[("j_crank", "angle")])
    with pytest.raises(Exception, match="redundant"):
        fm.forward_dynamics(model, guess(model, err=0.0)).udot.block_until_ready()


def test_loop_that_cannot_close_is_reported():
    model = fm.compile_scene(scenes.four_bar(A, 0.5, 0.5, D))  # 0.5 + 0.5 < reach of 2..4
    with pytest.raises(fm.SceneError, match="cut joint 'pin': the loop cannot close"):
        fm.assemble(model, model.state(), hold=[("j_crank", "angle")], max_iter=20)


def test_cut_declaration_errors():
    sc = scenes.four_bar()
    cut = sc.cuts[0]
    bad = [
        (fm.Cut(fm.Revolute("pin", "coupler", "nowhere")), "cut joint 'pin': unknown child body 'nowhere'"),
        (fm.Cut(fm.Revolute("j_crank", "coupler", "rocker")), "duplicate joint name 'j_crank'"),
        (fm.Cut(fm.Revolute("pin", "rocker", "rocker")), "parent and child are the same body"),
        (fm.Cut(fm.Revolute("pin", "coupler", "rocker", stiffness=2.0)), "cut joint 'pin': springs"),
        (fm.Cut(fm.Free("pin", "rocker", "coupler")), "cut joint 'pin': the joint locks nothing"),
        (fm.Cut(cut.joint, position=(0, np.nan, 0)), "cut joint 'pin': field 'position'"),
        (fm.Cut(cut.joint, orientation=2 * np.eye(3)), "cut joint 'pin': field 'orientation'"),
        (fm.Cut(cut.joint, baumgarte=(-1.0, 1.0)), "cut joint 'pin': field 'baumgarte'"),
        (cut.joint, "field 'cuts' entry 0 .* not a Cut"),
    ]
    for c, msg in bad:
        with pytest.raises(fm.SceneError, match=msg):
            fm.compile_scene(fm.Scene(sc.bodies, sc.joints, sc.gravity, cuts=[c]))
    model = fm.compile_scene(sc)
    with pytest.raises(fm.SceneError, match="inverse_dynamics: scenes with cut joints"):
        fm.inverse_dynamics(model, model.state(), jnp.zeros(model.nv))
    with pytest.raises(fm.SceneError, match="field 'hold': joint 'j_crank' has no free coordinate 'x'"):
        fm.assemble(model, model.state(), hold=[("j_crank", "x")])
    rigid = fm.compile_scene(scenes.chain(2))
    with pytest.raises(fm.SceneError, match="projection=True needs cut joints"):
        fm.simulate(rigid, rigid.state(), 1.0, projection=True)
