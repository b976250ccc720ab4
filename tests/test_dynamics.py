"""Order-N dynamics against independent references: the dense Lagrangian, closed forms and
conservation laws (float64)."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb import scenes
from helpers import random_loads, rel_err

TOPOLOGIES = ["chain", "binary", "star", "random"]


def _forest(parts):
    """One model of several independent random trees (one compile), and per part the indices of
    its generalized speeds and of its bodies."""
    model = fm.compile_scene(scenes.forest(parts))
    names = model.coordinate_names()
    idx = {k: (np.array([i for i, (j, _) in enumerate(names) if j.startswith(k + "/")]),
               np.array([i for i, b in enumerate(model.body_names) if b.startswith(k + "/")]))
           for k in parts}
    return model, idx


def _check_parts(idx, d, ref, fields, tol):
    """Each part's outputs agree with the reference, normwise relative to that part's size
    (``udot``, ``effort``: by speed index; per-body fields ``[..., N, k]``: by body)."""
    for k, (iu, ib) in idx.items():
        for f in fields:
            a, b = np.asarray(getattr(d, f)), np.asarray(getattr(ref, f))
            a, b = (a[..., iu], b[..., iu]) if f in ("udot", "effort") else (a[..., ib, :], b[..., ib, :])
            assert rel_err(a, b) < tol, (k, f, rel_err(a, b))


def test_order_n_matches_dense():
    """Accelerations, multipliers and reaction wrenches agree with the dense Cholesky solve,
    at three random states and load sets of a forest of random trees (a chain, a balanced
    binary tree, a star and a random tree; free roots; vmapped), each part to 1e-10."""
    model, idx = _forest({t: scenes.random_tree(7, seed=i, topology=t) for i, t in enumerate(TOPOLOGIES)})
    states = [scenes.random_state(model, s) for s in range(3)]
    loads = [random_loads(model, s) for s in range(3)]
    stack = lambda xs: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    S, Ld = stack(states), stack(loads)
    d = jax.vmap(lambda s, l: fm.forward_dynamics(model, s, loads=l))(S, Ld)
    ref = jax.vmap(lambda s, l: fm.dense_forward_dynamics(model, s, loads=l))(S, Ld)
    _check_parts(idx, d, ref, ("udot", "reaction_force", "reaction_torque", "multipliers"), 1e-10)
    # chunked levels: steps of width 2, so a parent can be several steps back
    chunked = fm.compile_scene(scenes.forest({t: scenes.random_tree(7, seed=i, topology=t)
                                              for i, t in enumerate(TOPOLOGIES)}), level_width=2)
    assert chunked.topo.tree.chunked and chunked.levels[1] == 2
    d2 = jax.vmap(lambda s, l: fm.forward_dynamics(chunked, s, loads=l))(S, Ld)
    _check_parts(idx, d2, ref, ("udot", "reaction_force", "reaction_torque", "multipliers"), 1e-10)
    with pytest.raises(fm.SceneError, match="field 'level_width' must be a positive integer"):
        fm.compile_scene(scenes.chain(2), level_width=0)


def test_mixed_joint_tree_with_kkt():
    """Every joint type in one tree, with free, fixed, revolute and spherical roots (a forest of
    four trees); the dense KKT route agrees too."""
    model, idx = _forest({r: scenes.random_tree(9, seed=11, topology="random", root=r)
                          for r in ("free", "fixed", "revolute", "spherical")})
    state = scenes.random_state(model, 3)
    loads = random_loads(model, 3)
    d = fm.forward_dynamics(model, state, loads=loads)
    kkt = fm.dense_forward_dynamics(model, state, loads=loads, method="kkt")
    _check_parts(idx, d, kkt, ("udot", "multipliers"), 1e-10)


def test_locked_coordinates_stay_locked():
    model = fm.compile_scene(scenes.random_tree(8, seed=5))
    state = scenes.random_state(model, 5)
    d = fm.forward_dynamics(model, state)
    locked = model.topo.state.constrained[model.topo.names.slot_of_body]
    assert np.abs(np.asarray(d.qddot)[locked]).max() < 1e-9 * np.abs(d.udot).max()


def test_prescribed_motion_and_actuator_effort():
    """A prescribed hinge follows its law exactly; its multiplier is the effort that inverse
    dynamics of the unprescribed model needs for the same motion."""
    law = lambda t: 0.3 * jnp.sin(2.0 * t) + 0.1 * t**2  # noqa: E731
    def build(prescribed):
        sc = scenes.random_tree(5, seed=2, topology="chain", root="fixed", kinds=("revolute",))
        joints = list(sc.joints)
        j = joints[2]
        joints[2] = fm.Revolute(j.name, j.parent, j.child, np.asarray(j.rot_axes)[:, 0],
                                position=j.position, orientation=j.orientation,
                                prescribed=law if prescribed else None)
        return fm.compile_scene(fm.Scene(sc.bodies, joints, sc.gravity))
    mp, mf = build(True), build(False)
    t = 0.7
    rng = np.random.default_rng(0)
    sp = fm.State(jnp.asarray(rng.normal(size=mp.nq)), jnp.asarray(rng.normal(size=mp.nv)))
    dp = fm.forward_dynamics(mp, sp, t=t)
    ref = fm.dense_forward_dynamics(mp, sp, t=t)
    assert rel_err(dp.udot, ref.udot) < 1e-10
    # the same instant in the free model: insert the prescribed coordinate's value and rate
    val, rate = jax.jvp(law, (jnp.asarray(t),), (jnp.asarray(1.0),))
    acc = jax.jvp(lambda s: jax.jvp(law, (s,), (1.0,))[1], (jnp.asarray(t),), (jnp.asarray(1.0),))[1]
    i = mf.topo.state.v_index[("j2", "angle")][0]
    q = jnp.insert(sp.q, i, val)
    u = jnp.insert(sp.u, i, rate)
    udot = jnp.insert(dp.udot, i, acc)
    inv = fm.inverse_dynamics(mf, fm.State(q, u), udot, t=t)
    effort = dp.actuator_effort(mp)[("j2", "angle")]
    assert abs(float(inv.effort[i]) - float(effort)) < 1e-9 * max(1.0, abs(float(effort)))
    others = np.delete(np.asarray(inv.effort), i)
    assert np.abs(others).max() < 1e-9


def test_inverse_dynamics_inverts_forward():
    """Inverse dynamics of the forward accelerations returns the applied efforts and the same
    reactions (a chain and a random tree side by side)."""
    model, idx = _forest({t: scenes.random_tree(7, seed=4, topology=t) for t in ("chain", "random")})
    state = scenes.random_state(model, 4)
    loads = random_loads(model, 4)
    d = fm.forward_dynamics(model, state, loads=loads)
    inv = fm.inverse_dynamics(model, state, d.udot, loads=loads)
    _check_parts(idx, inv, d, ("reaction_force", "reaction_torque"), 1e-9)
    for iu, _ in idx.values():
        assert rel_err(np.asarray(inv.effort)[iu], np.asarray(loads.effort)[iu]) < 1e-9


def test_mass_matrix_is_hessian_of_kinetic_energy():
    """J^T M^t J (order-N blocks) equals d^2 K / dqdot^2 of the dense Lagrangian (a chain, a
    binary tree and a random tree side by side: block diagonal, each block checked)."""
    model, idx = _forest({t: scenes.random_tree(6, seed=7, topology=t) for t in ("chain", "binary", "random")})
    state = scenes.random_state(model, 7)
    J = fm.transformation_matrix(model, state)
    Mt = fm.mass_matrix_t(model, state)
    N = model.n_bodies
    Mt_big = jax.scipy.linalg.block_diag(*[Mt[i] for i in range(N)])
    M = np.asarray(J.T @ Mt_big @ J)
    M_dense = np.asarray(fm.dense_mass_matrix(model, state))
    for iu, _ in idx.values():
        assert rel_err(M[np.ix_(iu, iu)], M_dense[np.ix_(iu, iu)]) < 1e-11
    assert rel_err(M, M_dense) < 1e-11
    assert rel_err(M, M.T) < 1e-12


def _compound_pendulum(n_links):
    """Hinged rods about +y under gravity -z; returns scene and (m, a, l, Iyy) per link."""
    m, a, l, Iy = [1.3, 0.7], [0.45, 0.6], [1.1, 1.4], [0.09, 0.12]
    bodies = [fm.Body(f"l{i}", m[i], com=[0, 0, -a[i]], inertia=np.diag([Iy[i], Iy[i], 0.01]))
              for i in range(n_links)]
    joints = [fm.Revolute(f"j{i}", None if i == 0 else f"l{i-1}", f"l{i}", [0, 1, 0],
                          position=[0, 0, 0 if i == 0 else -l[i - 1]]) for i in range(n_links)]
    return fm.Scene(bodies, joints, fm.UniformGravity([0, 0, -9.81])), (m, a, l, Iy)


def test_simple_pendulum_closed_form():
    scene, (m, a, _, Iy) = _compound_pendulum(1)
    model = fm.compile_scene(scene)
    for th, w in [(0.3, 0.0), (2.5, -1.0), (-1.2, 3.0)]:
        d = fm.forward_dynamics(model, model.state(q={"j0": {"angle": th}}, u={"j0": {"angle": w}}))
        expected = -m[0] * 9.81 * a[0] * np.sin(th) / (Iy[0] + m[0] * a[0] ** 2)
        assert abs(float(d.udot[0]) - expected) < 1e-12 * max(1, abs(expected))


def test_double_pendulum_closed_form():
    """Textbook equations of the compound double pendulum in relative angles."""
    scene, (m, a, l, Iy) = _compound_pendulum(2)
    model = fm.compile_scene(scene)
    g = 9.81
    rng = np.random.default_rng(1)
    for _ in range(4):
        t1, t2, w1, w2 = rng.normal(size=4) * 1.5
        c2, s2 = np.cos(t2), np.sin(t2)
        M11 = Iy[0] + m[0] * a[0] ** 2 + Iy[1] + m[1] * (l[0] ** 2 + a[1] ** 2 + 2 * l[0] * a[1] * c2)
        M12 = Iy[1] + m[1] * (a[1] ** 2 + l[0] * a[1] * c2)
        M22 = Iy[1] + m[1] * a[1] ** 2
        h = m[1] * l[0] * a[1] * s2
        C = np.array([-h * (2 * w1 * w2 + w2**2), h * w1**2])
        G = np.array([(m[0] * a[0] + m[1] * l[0]) * g * np.sin(t1) + m[1] * a[1] * g * np.sin(t1 + t2),
                      m[1] * a[1] * g * np.sin(t1 + t2)])
        expected = np.linalg.solve([[M11, M12], [M12, M22]], -C - G)
        st = model.state(q={"j0": {"angle": t1}, "j1": {"angle": t2}}, u={"j0": {"angle": w1}, "j1": {"angle": w2}})
        d = fm.forward_dynamics(model, st)
        assert rel_err(d.udot, expected) < 1e-12


def _integrate(model, state, t1, rtol=1e-11, atol=1e-11, n_save=6):
    tr = fm.simulate(model, state, t1, n_save=n_save, solver=diffrax.Dopri8(), rtol=rtol, atol=atol,
                     outputs=False)
    return tr.q, tr.u


def test_energy_conserved_along_trajectory():
    """A conservative tree (springs, gravity, free root, every joint type) keeps K + P."""
    sc = scenes.random_tree(6, seed=3, topology="random")
    joints = [fm.Joint(**{**j.__dict__, "damping": {}}) for j in sc.joints]  # no dampers
    model = fm.compile_scene(fm.Scene(sc.bodies, joints, sc.gravity))
    state = scenes.random_state(model, 3, scale=0.5)
    qs, us = _integrate(model, state, 2.0)
    E = np.array([float(fm.energy(model, fm.State(q, u)).total) for q, u in zip(qs, us)])
    K0 = float(fm.energy(model, state).kinetic)
    assert np.abs(E - E[0]).max() < 1e-7 * max(abs(E[0]), K0)
    # and something moved
    assert np.abs(np.asarray(qs[-1]) - np.asarray(qs[0])).max() > 0.1


def test_free_floating_tree_conserves_momentum():
    """Zero gravity, internal springs and dampers: linear and angular momentum are constant."""
    sc = scenes.random_tree(6, seed=8, topology="random", gravity=None)
    model = fm.compile_scene(sc)
    state = scenes.random_state(model, 8, scale=0.7)
    bodies = sc.validated().bodies
    m = np.array([b.mass for b in bodies])
    c = np.array([b.com for b in bodies])
    Ic = np.array([b.inertia for b in bodies])

    def momentum(q, u):
        s = fm.State(q, u)
        kin = fm.kinematics(model, s)
        sb = model.topo.names.slot_of_body
        T, D = np.asarray(kin.T[sb]), np.asarray(kin.D[sb])
        v, w = (np.asarray(x) for x in fm.body_velocities(model, kin))
        rc = D + np.einsum("bij,bj->bi", T, c)
        vc = v + np.cross(w, np.einsum("bij,bj->bi", T, c))
        p = (m[:, None] * vc).sum(0)
        h = (np.cross(rc, m[:, None] * vc) + np.einsum("bij,bjk,bk->bi", T @ Ic, np.swapaxes(T, 1, 2), w)).sum(0)
        return p, h

    qs, us = _integrate(model, state, 1.5)
    p0, h0 = momentum(qs[0], us[0])
    for q, u in zip(qs[1:], us[1:]):
        p, h = momentum(q, u)
        assert np.abs(p - p0).max() < 1e-8 * max(1, np.abs(p0).max())
        assert np.abs(h - h0).max() < 1e-8 * max(1, np.abs(h0).max())


def test_static_reactions_of_supported_arm():
    """A horizontal arm on vertical hinges rests under gravity; each joint's reaction equals the
    weight of everything outboard and the moment of that weight (statics by hand)."""
    rng = np.random.default_rng(4)
    n, g = 4, 9.81
    bodies, joints = [], []
    for i in range(n):
        I = np.diag(rng.uniform(0.05, 0.2, 3))
        bodies.append(fm.Body(f"a{i}", rng.uniform(0.5, 2), com=[rng.uniform(0.2, 0.6), rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1)], inertia=I))
        joints.append(fm.Revolute(f"h{i}", None if i == 0 else f"a{i-1}", f"a{i}", [0, 0, 1],
                                  position=[0, 0, 0] if i == 0 else [0.8, 0.1, 0.05]))
    joints[0] = fm.Revolute("h0", None, "a0", [0, 0, 1], position=[0, 0, 1.0])
    model = fm.compile_scene(fm.Scene(bodies, joints, fm.UniformGravity([0, 0, -g])))
    state = model.state(q={f"h{i}": {"angle": a} for i, a in enumerate([0.3, -0.7, 1.1, 0.4])})
    d = fm.forward_dynamics(model, state)
    assert np.abs(d.udot).max() < 1e-12
    kin = fm.kinematics(model, state)
    sb = model.topo.names.slot_of_body
    T, D = np.asarray(kin.T[sb]), np.asarray(kin.D[sb])
    coms = np.array([D[i] + T[i] @ np.asarray(bodies[i].com) for i in range(n)])
    masses = np.array([b.mass for b in bodies])
    for k in range(n):
        out = range(k, n)
        W = np.array([0, 0, -g]) * masses[list(out)].sum()
        F_expected = -W
        tau_expected = -sum(np.cross(coms[i] - D[k], masses[i] * np.array([0, 0, -g])) for i in out)
        np.testing.assert_allclose(d.reaction_force[k], F_expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(d.reaction_torque[k], tau_expected, rtol=1e-11, atol=1e-11)


def test_fixed_joint_carries_full_wrench():
    """A body welded to a hinged arm: the weld's reaction balances the welded body's weight."""
    bodies = [fm.Body("arm", 1.0, com=[0.5, 0, 0]), fm.Body("box", 3.0, com=[0.2, 0.1, 0.0])]
    joints = [fm.Revolute("h", None, "arm", [0, 0, 1]), fm.Fixed("weld", "arm", "box", position=[1.0, 0, 0])]
    model = fm.compile_scene(fm.Scene(bodies, joints, fm.UniformGravity([0, 0, -9.81])))
    d = fm.forward_dynamics(model, model.state())
    np.testing.assert_allclose(d.reaction_force[1], [0, 0, 3 * 9.81], atol=1e-12)
    np.testing.assert_allclose(d.reaction_torque[1], -np.cross([0.2, 0.1, 0.0], [0, 0, -3 * 9.81]), atol=1e-12)


def test_gimbal_lock_reported_by_euler_option_only():
    """A body spinning about the inertial y axis at rate W has pitch W t: it passes the x-y-z
    Euler singularity at t = pi / (2 W). The Euler option reports it (naming the joint); the
    default quaternion passes through and matches the closed form R = Ry(W t)."""
    W = 2.0
    body = fm.Body("sat", 2.0, inertia=np.diag([1.0, 2.0, 3.0]))
    tq = np.pi / (2 * W)
    m_e = fm.compile_scene(fm.Scene([body], [fm.Free("float", "sat", euler=True)]))
    at_lock = m_e.state(q={"float": {"ry": np.pi / 2}}, u={"float": {"ry": W}})
    with pytest.raises(Exception, match="joint 'float'.*gimbal lock"):
        jax.block_until_ready(fm.forward_dynamics(m_e, at_lock).udot)
    ok = m_e.state(q={"float": {"ry": 0.3}}, u={"float": {"ry": W}})
    assert np.all(np.isfinite(fm.forward_dynamics(m_e, ok).udot))
    # a fixed-step integration that steps through the singular attitude raises as well
    def run(model, state):
        return fm.simulate(model, state, 2 * tq, ts=jnp.array([0.0, 2 * tq]), adaptive=False,
                           dt0=tq / 50, outputs=False).q
    with pytest.raises(Exception, match="gimbal lock"):
        jax.block_until_ready(run(m_e, m_e.state(u={"float": {"ry": W}})))
    m_q = fm.compile_scene(fm.Scene([body], [fm.Free("float", "sat")]))
    s0 = m_q.state(u={"float": {"rotation": [0.0, W, 0.0]}})
    qs = run(m_q, s0)
    R = np.asarray(fm.kinematics(m_q, fm.State(qs[-1], s0.u)).T[0])
    ang = W * 2 * tq
    Ry = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]])
    np.testing.assert_allclose(R, Ry, atol=1e-9)


def test_circular_orbit_in_central_gravity():
    """A small body on a circular orbit keeps its radius; its speed stays sqrt(mu / r)."""
    mu, r = 3.986e14, 7.0e6
    body = fm.Body("sat", 100.0, inertia=np.diag([10.0, 12.0, 14.0]))
    model = fm.compile_scene(fm.Scene([body], [fm.Free("orbit", "sat")], fm.CentralGravity(mu, [0, 0, 0])))
    v = np.sqrt(mu / r)
    state = model.state(q={"orbit": {"x": r}}, u={"orbit": {"y": v}})
    period = 2 * np.pi * np.sqrt(r**3 / mu)
    qs, us = _integrate(model, state, period / 4, rtol=1e-12, atol=1e-6)
    radii = np.linalg.norm(np.asarray(qs)[:, :3], axis=1)
    assert np.abs(radii / r - 1).max() < 1e-9
    np.testing.assert_allclose(np.asarray(qs)[-1, :3], [0.0, r, 0.0], atol=1e-3 * r * 1e-3)


def test_gravity_gradient_torque():
    """Central field torque on a rigid body: 3 mu / r^3 e x (I e) (MacCullagh)."""
    mu, r = 3.986e14, 7.0e6
    I = np.array([[10.0, 1.0, 0.5], [1.0, 12.0, 0.2], [0.5, 0.2, 14.0]])
    body = fm.Body("sat", 100.0, inertia=I)
    model = fm.compile_scene(fm.Scene([body], [fm.Free("orbit", "sat")], fm.CentralGravity(mu, [0, 0, 0])))
    R = scenes.random_rotation(np.random.default_rng(0))
    state = model.state(q={"orbit": {"x": r, "rotation": R}})
    d = fm.forward_dynamics(model, state)
    e = np.array([1.0, 0, 0])
    Iw = R @ I @ R.T
    tau = 3 * mu / r**3 * np.cross(e, Iw @ e)
    alpha_body = np.linalg.solve(I, R.T @ tau)  # omega = 0: Euler's equations
    np.testing.assert_allclose(d.udot[3:], alpha_body, rtol=1e-8, atol=1e-18)


def test_gradient_with_respect_to_parameters():
    """jax.grad through forward dynamics w.r.t. masses matches central differences (a random
    tree laid out in steps of one body: the chunked sweeps and their transposes)."""
    model = fm.compile_scene(scenes.random_tree(5, seed=10, topology="random", root="revolute"), level_width=1)
    assert model.topo.tree.chunked
    state = scenes.random_state(model, 9)

    def f(mass):
        import equinox as eqx
        return jnp.sum(fm.forward_dynamics(eqx.tree_at(lambda m: m.mass, model, mass), state).udot ** 2)

    g = jax.grad(f)(model.mass)
    s = int(model.topo.names.slot_of_body[2])
    h = 1e-6
    e = jnp.zeros_like(model.mass).at[s].set(h)
    fd = (f(model.mass + e) - f(model.mass - e)) / (2 * h)
    assert abs(float(g[s]) - float(fd)) < 1e-6 * abs(float(fd))


@pytest.mark.parametrize("gravity", ["none", "uniform", "central"])
def test_rigid_terms_closed_form_match_autodiff(gravity):
    """The Newton-Euler closed form of ``y_j`` (and ``M^t_j``, ``K_j``, ``P_j``) equals the
    derivatives of Eq. 16 by autodiff (jvp of dK/dqtdot, grad of K - P), at random charts,
    rates and accelerations of bodies with off-diagonal inertia and offset centres of mass."""
    from flexmb.core import autodiff_energy_terms, rigid_energy_terms
    from flexmb.core._rotation import quat_to_matrix

    rng = np.random.default_rng(["none", "uniform", "central"].index(gravity))
    field = {"none": fm.NoGravity(), "uniform": fm.UniformGravity([0.3, -1.0, -9.81]),
             "central": fm.CentralGravity(3.986e14, [1e3, -2e3, -7e6])}[gravity]
    Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    bodies = [fm.Body("b0", 2.5, com=rng.normal(size=3), inertia=Q @ np.diag([1.0, 1.5, 2.2]) @ Q.T),
              fm.Body("b1", 0.7, com=rng.normal(size=3), inertia=np.diag([0.3, 0.4, 0.5]))]
    joints = [fm.Free("j0", "b0"), fm.Spherical("j1", "b0", "b1", position=[0.1, 0.2, 0.3])]
    model = fm.compile_scene(fm.Scene(bodies, joints, field))
    for s in model.topo.names.slot_of_body:
        T0 = quat_to_matrix(jnp.asarray(rng.normal(size=4)))
        D0 = jnp.asarray(rng.normal(size=3))
        qtd, a = jnp.asarray(rng.normal(size=6)), jnp.asarray(rng.normal(size=6))
        closed = rigid_energy_terms(model, int(s), T0, D0, qtd, a)
        ref = autodiff_energy_terms(model, int(s), T0, D0, qtd, a)
        for x, r in zip(closed, ref):
            assert rel_err(x, r) < 1e-13


def _jacobians_vs_dense(model, state, loads, t, names, mode):
    """Jacobians of (udot, multipliers, reaction forces and torques) w.r.t. masses,
    inertias, q, u, efforts and t: order-N by ``jax.jacrev`` or ``jax.jacfwd`` (``mode``),
    dense by jacfwd."""
    import equinox as eqx

    def outputs(fn):
        def f(mass, inertia, q, u, effort, t):
            m = eqx.tree_at(lambda m: (m.mass, m.inertia), model, (mass, inertia))
            ld = eqx.tree_at(lambda l: l.effort, loads, effort)
            d = fn(m, fm.State(q, u), t, ld)
            return d.udot, d.multipliers, d.reaction_force, d.reaction_torque
        return f

    args = (model.mass, model.inertia, state.q, state.u, loads.effort, jnp.asarray(t))
    argnums = tuple(range(6))
    jac = {"reverse": jax.jacrev, "forward": jax.jacfwd}[mode]
    got = jac(outputs(fm.forward_dynamics), argnums)(*args)
    ref = jax.jacfwd(outputs(fm.dense_forward_dynamics), argnums)(*args)
    for out_name, r, d in zip(["udot", "multipliers", "reaction_force", "reaction_torque"], got, ref):
        for arg_name, ra, da in zip(names, r, d):
            if arg_name == "inertia":  # only symmetric perturbations are meaningful
                ra, da = (0.5 * (x + jnp.swapaxes(x, -1, -2)) for x in (ra, da))
            scale = max(float(np.abs(np.asarray(da)).max()), 1e-300)
            assert np.abs(np.asarray(ra - da)).max() <= 1e-9 * scale, (out_name, arg_name, mode)


def test_derivatives_of_forward_dynamics_match_dense():
    """Forward dynamics is differentiated by the implicit function theorem (a jvp of the
    inverse dynamics and a solve with the primal's factors); its Jacobians in reverse mode
    (the transposed rule) equal autodiff through the dense Cholesky solve -- an independent
    route. Forward mode is checked by the next test."""
    model = fm.compile_scene(scenes.random_tree(5, seed=4, topology="random"))
    state = scenes.random_state(model, 2)
    _jacobians_vs_dense(model, state, random_loads(model, 2), 0.0,
                        ["mass", "inertia", "q", "u", "effort", "t"], "reverse")


def test_time_derivative_with_prescribed_motion_matches_dense():
    """With a prescribed hinge the dynamics depend on time; d/dt and the other Jacobians of
    the implicit derivative rule in forward mode equal the dense route's."""
    law = lambda t: 0.3 * jnp.sin(2.0 * t) + 0.1 * t**2  # noqa: E731
    sc = scenes.random_tree(4, seed=2, topology="chain", root="fixed", kinds=("revolute", "universal"))
    joints = list(sc.joints)
    j = joints[1]
    joints[1] = fm.Revolute(j.name, j.parent, j.child, np.asarray(j.rot_axes)[:, 0],
                            position=j.position, orientation=j.orientation, prescribed=law)
    model = fm.compile_scene(fm.Scene(sc.bodies, joints, sc.gravity))
    state = scenes.random_state(model, 1)
    loads = fm.Loads(effort=jnp.asarray(np.random.default_rng(1).normal(size=model.nv)))
    _jacobians_vs_dense(model, state, loads, 0.7, ["mass", "inertia", "q", "u", "effort", "t"], "forward")


def test_rigid_terms_options_agree():
    """``compile_scene(..., rigid_terms="autodiff")`` (jvp of jax.grad of Eq. 16) and the
    closed-form default give the same dynamics; an unknown option is named in the error."""
    scene = scenes.random_tree(6, seed=8, topology="random")
    closed, auto = (fm.compile_scene(scene, rigid_terms=k) for k in ("closed-form", "autodiff"))
    state = scenes.random_state(closed, 8)
    loads = random_loads(closed, 8)
    a, b = fm.forward_dynamics(closed, state, loads=loads), fm.forward_dynamics(auto, state, loads=loads)
    assert rel_err(a.udot, b.udot) < 1e-12
    assert rel_err(a.multipliers, b.multipliers) < 1e-12
    with pytest.raises(fm.SceneError, match="rigid_terms"):
        fm.compile_scene(scene, rigid_terms="numeric")
    with pytest.raises(fm.SceneError, match="field 'one_kernel' must be True, False or 'auto'"):
        fm.compile_scene(scene, one_kernel="yes")
