"""Simulation and gradients through whole simulations (float64)."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb import scenes


@pytest.fixture(scope="module")
def pendulum():
    body = fm.Body("bob", 1.5, com=[0, 0, -0.8], inertia=np.diag([0.02, 0.02, 0.01]))
    joint = fm.Revolute("pivot", None, "bob", [0, 1, 0], damping=0.05, stiffness=0.3)
    return fm.compile_scene(fm.Scene([body], [joint], fm.UniformGravity([0, 0, -9.81])))


@pytest.fixture(scope="module")
def chain3():
    return fm.compile_scene(scenes.chain(3, damping=0.02))


def test_damped_energy_loss_equals_dissipated_work(chain3):
    s = chain3.state(q={"hinge0": {"angle": 0.8}, "hinge2": {"angle": -0.4}})
    tr = fm.simulate(chain3, s, 3.0, rtol=1e-11, atol=1e-11, n_save=7)
    assert tr.dissipated[-1] > 1e-3
    balance = tr.total + tr.dissipated
    assert np.abs(balance - balance[0]).max() < 1e-8 * abs(float(tr.total[0]))


def test_energy_drift_shrinks_with_tolerance():
    model = fm.compile_scene(scenes.chain(3))
    s = model.state(q={"hinge0": {"angle": 1.0}}, u={"hinge1": {"angle": 2.0}})
    drifts = []
    for tol in (1e-5, 1e-8):
        tr = fm.simulate(model, s, 3.0, rtol=tol, atol=tol, n_save=31)
        drifts.append(float(np.abs(tr.total - tr.total[0]).max()))
    # a 5th-order method: 1000x tighter tolerance gives at least ~100x less drift
    assert drifts[1] < drifts[0] / 100


def test_fixed_step_convergence_order(pendulum):
    """Global error of fixed-step Heun (2), Bosh3 (3) and RK4-class Tsit5 (5) on a damped
    pendulum shrinks with the solver's order. Reference: fixed-step Dopri8 at T/640, whose
    error (~dt^8) is far below Tsit5's at T/160; an adaptive Dopri8 at rtol 1e-13 was only good
    to ~3e-11 at the save times, the size of Tsit5's error at T/80, which made the observed
    order depend on round-off."""
    s = pendulum.state(q={"pivot": {"angle": 1.2}})
    T = 1.0
    ts = jnp.linspace(0.0, T, 11)
    ref = fm.simulate(pendulum, s, T, ts=ts, solver=diffrax.Dopri8(), adaptive=False, dt0=T / 640,
                      outputs=False)
    for solver, order in ((diffrax.Heun(), 2), (diffrax.Bosh3(), 3), (diffrax.Tsit5(), 5)):
        errs = []
        for n in (80, 160):
            tr = fm.simulate(pendulum, s, T, ts=ts, solver=solver, adaptive=False, dt0=T / n,
                             outputs=False)
            errs.append(float(jnp.abs(tr.q - ref.q).max() + jnp.abs(tr.u - ref.u).max()))
        observed = np.log2(errs[0] / errs[1])
        assert abs(observed - order) < 0.35, (type(solver).__name__, observed)


def test_feedback_control_holds_target(pendulum):
    """PD feedback plus gravity compensation: the equilibrium is exactly the target."""
    target = 0.6
    i = pendulum.coordinate_names().index(("pivot", "angle"))
    mga = 1.5 * 9.81 * 0.8

    def controls(t, s, args):
        th, w = s.q[i], s.u[i]
        tau = -args["kp"] * (th - target) - args["kd"] * w + mga * jnp.sin(th) + 0.3 * th
        return fm.Loads(effort=jnp.zeros(pendulum.nv).at[i].set(tau))

    tr = fm.simulate(pendulum, pendulum.state(), 12.0, controls=controls,
                     args={"kp": 20.0, "kd": 6.0}, n_save=3)
    assert abs(float(tr.coordinate("pivot", "angle")[-1]) - target) < 1e-6
    # the effort output is what the controller applied
    assert abs(float(tr.effort[-1, i]) - mga * np.sin(target) - 0.3 * target) < 1e-4


def test_prescribed_hub_follows_law():
    law = lambda t: 0.5 * jnp.sin(t)  # noqa: E731
    bodies = [fm.Body("hub", 2.0, inertia=np.eye(3)), fm.Body("arm", 1.0, com=[0.5, 0, 0])]
    joints = [fm.Revolute("drive", None, "hub", [0, 0, 1], prescribed=law),
              fm.Revolute("elbow", "hub", "arm", [0, 0, 1], position=[0.3, 0, 0], stiffness=5.0)]
    model = fm.compile_scene(fm.Scene(bodies, joints))
    tr = fm.simulate(model, model.state(), 2.0, n_save=5)
    hub_R = tr.body("hub")[1]
    ang = np.arctan2(np.asarray(hub_R[:, 1, 0]), np.asarray(hub_R[:, 0, 0]))
    np.testing.assert_allclose(ang, 0.5 * np.sin(np.asarray(tr.ts)), atol=1e-12)
    assert np.abs(np.asarray(tr.coordinate("elbow", "angle"))).max() > 1e-3


def test_failure_modes_are_loud(pendulum):
    # calls share compiled programs: same save grid, dtmin given as an array throughout
    s = pendulum.state(q={"pivot": {"angle": 1.0}})
    kw = dict(n_save=11, dtmin=1e-8)
    with pytest.raises(fm.SimulationError, match=r"failed at t = .* step limit"):
        fm.simulate(pendulum, s, 5.0, max_steps=4, **kw)
    tr = fm.simulate(pendulum, s, 5.0, max_steps=4, throw=False, **kw)
    assert int(tr.status) != 0 and 0.0 < float(tr.failed_at) < 5.0
    assert np.isfinite(np.asarray(tr.q[0])).all() and np.isnan(np.asarray(tr.q[-1])).all()
    # a control law that blows up: the state becomes non-finite at t = 0.5
    blow = lambda t, s, a: fm.Loads(effort=jnp.where(t > 0.5, jnp.inf, 0.0) * jnp.ones(1))  # noqa: E731
    with pytest.raises(fm.SimulationError, match=r"failed at t = 0\.5.*(NaN|non-finite|collapsed|step)"):
        fm.simulate(pendulum, s, 1.0, controls=blow, **kw)
    # step-size collapse below dtmin (the control law is inactive before t = 0.5)
    with pytest.raises(fm.SimulationError, match="step size collapsed"):
        fm.simulate(pendulum, s, 0.4, controls=blow, rtol=1e-14, atol=1e-14, n_save=11, dtmin=0.05)


def test_vmap_equals_loop(pendulum):
    angles = jnp.array([0.2, 0.9, 1.7])
    states = jax.vmap(lambda a: fm.State(jnp.array([a]), jnp.zeros(1)))(angles)
    batched = jax.vmap(lambda s: fm.simulate(pendulum, s, 1.0, n_save=4, throw=False).q)(states)
    for k, a in enumerate(angles):
        single = fm.simulate(pendulum, fm.State(jnp.array([a]), jnp.zeros(1)), 1.0, n_save=4).q
        np.testing.assert_allclose(batched[k], single, rtol=1e-12, atol=1e-14)


def _loss_fn(model, state, adaptive, adjoint):
    def loss(params, q0):
        m = eqx.tree_at(lambda m: (m.mass, m.stiffness, m.damping, m.joint_position),
                        model, params)
        tr = fm.simulate(m, fm.State(q0, state.u), 1.0, ts=jnp.array([0.5, 1.0]),
                         adaptive=adaptive, dt0=None if adaptive else 0.01, rtol=1e-12,
                         atol=1e-12, adjoint=adjoint, outputs=False)
        return jnp.sum(tr.q**2) + jnp.sum(tr.u) ** 2
    return loss


@pytest.mark.parametrize("adaptive,adjoint", [(True, "checkpoint"), (True, "forward")])  # fixed steps: flexible test
def test_gradients_match_finite_differences(adaptive, adjoint):
    """d loss / d (mass, stiffness, damping, joint position, initial state), reverse and
    forward mode, against central differences."""
    sc = scenes.random_tree(3, seed=1, topology="chain", root="revolute", kinds=("revolute", "prismatic"),
                            gravity=(0.0, 0.0, -9.81))
    model = fm.compile_scene(sc)
    state = scenes.random_state(model, 1, scale=0.3)
    loss = _loss_fn(model, state, adaptive, adjoint)
    params = (model.mass, model.stiffness, model.damping, model.joint_position)
    if adjoint == "forward":
        s1 = int(model.topo.names.slot_of_body[1])
        direction = jax.tree_util.tree_map(jnp.zeros_like, params)
        direction = (direction[0].at[s1].set(1.0), direction[1].at[s1, 3].set(0.7),
                     direction[2].at[s1].set(0.2), direction[3].at[s1, 0].set(-0.5))
        dq = jnp.linspace(-1, 1, state.q.shape[0])
        val, deriv = jax.jvp(loss, (params, state.q), (direction, dq))
        tangents = [(direction, dq, float(deriv))]
    else:
        g_params, g_q = jax.grad(loss, argnums=(0, 1))(params, state.q)
        s1 = int(model.topo.names.slot_of_body[1])
        tangents = []
        for which in range(4):
            direction = jax.tree_util.tree_map(jnp.zeros_like, params)
            leaf = direction[which]
            idx = (s1,) + (0,) * (leaf.ndim - 1)
            if which in (1, 2):
                free_k = int(np.nonzero(model.topo.state.free[s1])[0][0])
                idx = (s1, free_k)
            direction = tuple(d.at[idx].set(1.0) if k == which else d for k, d in enumerate(direction))
            tangents.append((direction, jnp.zeros_like(state.q), float(g_params[which][idx])))
        e0 = jnp.zeros_like(state.q).at[0].set(1.0)
        tangents.append((jax.tree_util.tree_map(jnp.zeros_like, params), e0, float(g_q[0])))
    h = 1e-5
    for direction, dq, analytic in tangents:
        plus = loss(jax.tree_util.tree_map(lambda p, d: p + h * d, params, direction), state.q + h * dq)
        minus = loss(jax.tree_util.tree_map(lambda p, d: p - h * d, params, direction), state.q - h * dq)
        fd = float(plus - minus) / (2 * h)
        assert abs(analytic - fd) <= 1e-6 * max(abs(fd), 1e-3), (analytic, fd)


def test_flexible_gradients_match_finite_differences():
    """Reverse mode (fixed steps) through a flexible pendulum: d loss / d (modal stiffness,
    modal damping, joint position of the tip body, initial modal coordinate) vs central
    differences; the modal coordinate history is read by name."""
    beam = fm.Beam("beam", 1.0, E=5e8, rho=1200, A=4e-4, Iy=2e-8, Iz=2e-8, bending_y=1,
                   damping_ratio=0.02, points={"tip": 1.0})
    model = fm.compile_scene(fm.Scene(
        [beam, fm.Body("bob", 0.3, inertia=1e-3)],
        [fm.Revolute("pivot", None, "beam", axis=(0, 0, 1)),
         fm.Fixed("weld", "beam", "bob", position=(1.0, 0, 0))], fm.UniformGravity((0.0, -9.81, 0.0))))
    state = model.state(q={"pivot": {"angle": 0.6}, "beam": {"bend_y1": 0.01}})

    def loss(params, q0):
        m = eqx.tree_at(lambda m: (m.modal_stiffness, m.modal_damping, m.joint_position), model, params)
        tr = fm.simulate(m, fm.State(q0, state.u), 0.3, ts=jnp.array([0.15, 0.3]), adaptive=False,
                         dt0=0.002, adjoint="checkpoint", outputs=False)
        return jnp.sum(tr.coordinate("beam", "bend_y1") ** 2) * 1e4 + jnp.sum(tr.coordinate("pivot", "angle"))

    params = (model.modal_stiffness, model.modal_damping, model.joint_position)
    g_params, g_q = jax.jit(jax.grad(loss, argnums=(0, 1)))(params, state.q)
    sb = int(model.topo.names.slot_of_body[0])
    sw = int(model.topo.names.slot_of_body[1])
    picks = [(0, (sb, 0, 0)), (1, (sb, 0, 0)), (2, (sw, 0))]
    f = jax.jit(loss)
    h = 1e-3  # relative step, Richardson-extrapolated central differences
    for which, idx in picks:
        scale = float(jnp.abs(params[which][idx])) or 1.0
        d = [jnp.zeros_like(p) for p in params]
        d[which] = d[which].at[idx].set(scale)
        def central(hh):
            return float(f(tuple(p + hh * dd for p, dd in zip(params, d)), state.q)
                         - f(tuple(p - hh * dd for p, dd in zip(params, d)), state.q)) / (2 * hh)
        fd = (4 * central(h / 2) - central(h)) / 3  # Richardson: O(h^4)
        an = float(g_params[which][idx]) * scale
        assert abs(an - fd) <= 1e-6 * max(abs(fd), 1e-3), (which, an, fd)
    k = model.topo.state.q_index[("beam", "bend_y1")][0]
    e = jnp.zeros_like(state.q).at[k].set(1.0)
    fd = float(f(params, state.q + 1e-5 * e) - f(params, state.q - 1e-5 * e)) / 2e-5
    assert abs(float(g_q[k]) - fd) <= 1e-6 * max(abs(fd), 1e-3), (float(g_q[k]), fd)
