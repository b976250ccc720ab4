"""Flexible bodies against independent computations: the order-N path vs the dense Lagrangian
(values, reactions, forward-mode derivatives), the closed-form ``M^t`` vs autodiff, and the
conservation laws (energy, Rayleigh power). Beam theory's analytic values are in test_flexible.py."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb import scenes


def _mixed_tree():
    beam1 = fm.Beam("arm", 1.2, E=2e9, rho=1500, A=3e-4, Iy=4e-9, Iz=6e-9, bending_y=2, bending_z=2,
                    axial=1, torsion=1, points={"arm_tip": 1.2})
    beam2 = fm.Beam("fore", 0.8, E=3e9, rho=1800, A=2e-4, Iy=2e-9, Iz=3e-9, bending_y=1, bending_z=2,
                    boundary="pinned-free", strain="linear", damping_ratio=0.02, points={"fore_tip": 0.8})
    tether = fm.Tether("rope", 1.0, E=1e8, rho=1000, A=1e-5, bending_y=2, axial=1, rayleigh=(0.1, 1e-4))
    hub = fm.Body("hub", 3.0, com=(0.1, 0, 0.05), inertia=np.diag([0.2, 0.3, 0.25]))
    tip = fm.Body("tip", 0.4, com=(0.05, 0.01, 0), inertia=np.diag([1e-3, 2e-3, 1.5e-3]), points={"tool": (0.1, 0, 0)})
    joints = [
        fm.Free("float", "hub"),
        fm.Revolute("shoulder", "hub", "arm", axis=(0, 0, 1), position=(0.3, 0, 0), stiffness={"angle": 2.0}),
        fm.Universal("elbow", "arm", "fore", axis1=(0, 0, 1), axis2=(0, 1, 0), position=(1.2, 0.0, 0.0)),
        fm.Fixed("wrist", "fore", "tip", position=(0.8, 0, 0)),
        fm.Spherical("hook", "arm", "rope", position=(0.6, 0, 0)),
    ]
    return fm.compile_scene(fm.Scene([hub, beam1, beam2, tip, tether], joints,
                                     fm.UniformGravity((0.0, 0.0, -9.81))))


@pytest.fixture(scope="module")
def mixed():
    return _mixed_tree()


def test_order_n_matches_dense_on_mixed_rigid_flexible_tree(mixed):
    model = mixed
    rng = np.random.default_rng(3)
    s = scenes.random_state(model, 4, scale=0.3)
    loads = fm.Loads(point_force=jnp.asarray(rng.normal(size=(len(model.point_names), 3))),
                     body_torque=jnp.asarray(rng.normal(size=(model.n_bodies, 3))))
    on = fm.forward_dynamics(model, s, loads=loads)
    de = fm.dense_forward_dynamics(model, s, loads=loads)
    scale = np.abs(np.asarray(de.udot)).max()
    assert np.abs(np.asarray(on.udot - de.udot)).max() <= 1e-10 * scale
    np.testing.assert_allclose(on.reaction_force, de.reaction_force, atol=1e-9 * np.abs(de.reaction_force).max())
    # inverse dynamics of those accelerations needs no joint effort, and gives the same reactions
    inv = fm.inverse_dynamics(model, s, on.udot, loads=loads)
    assert np.abs(np.asarray(inv.effort)).max() < 1e-8 * scale
    np.testing.assert_allclose(inv.reaction_force, on.reaction_force, atol=1e-8 * np.abs(de.reaction_force).max())


def test_rigid_bodies_of_a_flexible_scene_and_derivatives_match_dense():
    """Rigid bodies with rigid parents in a flexible scene take the closed-form kinematics and
    energy terms on their 6x6 block (no modal work): a chain rigid-rigid-beam-rigid-rigid with
    several joint types agrees with the dense Lagrangian. And the implicit derivative rule:
    the directional derivatives (forward mode) of the accelerations and reactions w.r.t.
    coordinates, rates, modal stiffness and damping, along random directions, equal those by
    forward-mode autodiff through the dense solve (1e-9 normwise). (Central differences are too noisy
    here: the stiff modes' accelerations dwarf the rate terms. Reverse mode, the transpose of
    the same rule, is checked on a flexible scene through whole simulations in test_simulate,
    and against the dense route on rigid trees in test_dynamics; its compile is twice this.)"""
    rng = np.random.default_rng(7)
    rigid = lambda name: fm.Body(name, 0.5 + rng.random(), com=rng.normal(size=3) * 0.2,  # noqa: E731
                                 inertia=np.diag([0.02, 0.03, 0.04]))
    beam = fm.Beam("beam", 1.0, E=2e9, rho=1500, A=3e-4, Iy=4e-9, Iz=6e-9, bending_y=2, bending_z=1,
                   axial=1, torsion=1, damping_ratio=0.02)
    joints = [fm.Revolute("j0", None, "b0", axis=(0, 1, 0)),
              fm.Universal("j1", "b0", "b1", (0, 0, 1), (1, 0, 0), position=(0.3, 0, 0)),
              fm.Revolute("j2", "b1", "beam", axis=(0, 0, 1), position=(0.2, 0.1, 0)),
              fm.Spherical("j3", "beam", "b3", position=(1.0, 0, 0)),
              fm.Prismatic("j4", "b3", "b4", axis=(1, 0, 0), position=(0.1, 0, 0))]
    model = fm.compile_scene(fm.Scene([rigid("b0"), rigid("b1"), beam, rigid("b3"), rigid("b4")], joints,
                                      fm.UniformGravity((0.0, 0.0, -9.81))))
    assert model.topo.flex.modal_path.sum() == 2  # the beam and its child
    s = scenes.random_state(model, 2, scale=0.3)
    on, de = fm.forward_dynamics(model, s), fm.dense_forward_dynamics(model, s)
    scale = np.abs(np.asarray(de.udot)).max()
    assert np.abs(np.asarray(on.udot - de.udot)).max() <= 1e-10 * scale
    np.testing.assert_allclose(on.multipliers, de.multipliers, atol=1e-9 * np.abs(de.multipliers).max())

    def outputs(fn):
        def f(q, u, k, c):
            m = eqx.tree_at(lambda m: (m.modal_stiffness, m.modal_damping), model, (k, c))
            d = fn(m, fm.State(q, u))
            return jnp.concatenate([d.udot, d.reaction_force.ravel()])
        return f

    args = (s.q, s.u, model.modal_stiffness, model.modal_damping)
    on_f, de_f = outputs(fm.forward_dynamics), outputs(fm.dense_forward_dynamics)
    for i, a in enumerate(args):  # one argument at a time: each its own scale (one compile each)
        v = [jnp.zeros_like(b) for b in args]
        v[i] = jnp.asarray(rng.normal(size=a.shape))
        d_on = np.asarray(jax.jvp(on_f, args, tuple(v))[1])
        d_de = np.asarray(jax.jvp(de_f, args, tuple(v))[1])
        assert np.abs(d_on - d_de).max() <= 1e-9 * np.abs(d_de).max(), i


def test_flexible_energy_conservation_and_rayleigh_power():
    """Undamped: total energy is conserved. Damped (modal ratio, Rayleigh): the energy lost
    equals the integrated Rayleigh power delta-dot^T C delta-dot."""
    def pendulum(**kw):
        beam = fm.Beam("beam", 1.0, E=5e8, rho=1200, A=4e-4, Iy=2e-8, Iz=2e-8, bending_y=2, axial=1,
                       points={"tip": 1.0}, **kw)
        tip = fm.Body("bob", 0.3, inertia=1e-3)
        return fm.compile_scene(fm.Scene(
            [beam, tip], [fm.Revolute("pivot", None, "beam", axis=(0, 0, 1)),
                          fm.Fixed("weld", "beam", "bob", position=(1.0, 0, 0))],
            fm.UniformGravity((0.0, -9.81, 0.0))))
    damped = pendulum(damping_ratio=0.05)
    undamped = eqx.tree_at(lambda m: m.modal_damping, damped, jnp.zeros_like(damped.modal_damping))
    for model, conserve in ((undamped, True), (damped, False)):  # one compiled program
        s = model.state(q={"pivot": {"angle": 0.6}, "beam": {"bend_y1": 0.01}})
        tr = fm.simulate(model, s, 1.0, n_save=6, rtol=1e-10, atol=1e-10)
        total = np.asarray(tr.total)
        if conserve:
            assert np.abs(total - total[0]).max() < 1e-7 * np.abs(total).max()
        else:
            lost = total[0] - total
            assert lost[-1] > 1e-4
            np.testing.assert_allclose(lost, np.asarray(tr.dissipated), atol=1e-7 * np.abs(total).max())


def test_closed_form_mass_matrix_equals_autodiff_hessian(mixed):
    """M^t in closed form (chart_mass_matrix) vs d^2 K / dqtdot^2 by autodiff, every body."""
    from flexmb.core import body_kinetic_energy, chart_mass_matrix
    from flexmb.core._rotation import expm2

    model = mixed
    s = scenes.random_state(model, 5, scale=0.3)
    kin = fm.kinematics(model, s)

    def both(slot, T0, D0, qtd, d0):
        def K(qt, qtd):
            pose = lambda qt: (qt[:3], T0 @ expm2(qt[3:6]), qt[6:])  # noqa: E731
            (D, T, dl), (Dd, Td, dld) = jax.jvp(pose, (qt,), (qtd,))
            return body_kinetic_energy(model, slot, D, T, dl, Dd, Td, dld)
        qt0 = jnp.concatenate([D0, jnp.zeros(3), d0])
        return jax.jacfwd(jax.grad(K, argnums=1), argnums=1)(qt0, qtd), chart_mass_matrix(model, slot, T0, d0)

    M_ad, M_cf = jax.jit(jax.vmap(both))(jnp.arange(model.topo.tree.S), kin.T, kin.D, kin.v, kin.coords.q[:, 6:])
    real = np.asarray(model.topo.tree.mask)
    np.testing.assert_allclose(np.asarray(M_cf)[real], np.asarray(M_ad)[real], atol=1e-13 * float(jnp.abs(M_ad).max()))
