"""One XLA:CPU kernel per call (flexmb/perf/_one_kernel.py ``single_kernel``) and the scatter-free
array updates it relies on (``_linalg.put``, ``_tree.sum_children``).

The structural checks read XLA's optimised HLO: the entry computation of a jitted forward
dynamics call must hold one ``xla_cpu_small_call`` (XLA's marker for a loop compiled as one
kernel) and no other loop. Values and derivatives of the wrapped function must equal those of
the function evaluated as it is (the wrapper turned off at trace time).
"""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb import _dynamics, scenes
from flexmb.core import _linalg, _tree
from flexmb.perf import _cpu, single_kernel_blocker
from helpers import random_loads, rel_err


def test_sum_children_equals_scatter_add():
    """Gather (few children per parent) and scatter-add fallback (a wide star) both equal
    ``np.add.at``; children whose parent index is out of range are dropped."""
    rng = np.random.default_rng(0)
    for parent, n_par in [(rng.integers(0, 7, size=20), 6),         # some parents == 6: dropped
                          (np.zeros(40, int), 3),                    # 40 children of one parent
                          (np.zeros(200, int), 100),                 # so wide it scatters
                          (np.array([3, 3, 3]), 3)]:                 # no child has a parent
        x = rng.normal(size=(len(parent), 2, 3))
        ref = np.zeros((n_par + 1, 2, 3))
        np.add.at(ref, np.minimum(parent, n_par), x)
        got = _tree.sum_children(jnp.asarray(x), parent, n_par)
        np.testing.assert_allclose(got, ref[:n_par], rtol=1e-14, atol=1e-14)
    assert _tree.children_table(np.zeros(200, int), 100) is None  # 100 x 200 padded rows: scatter
    assert _tree.children_table(rng.integers(0, 7, size=20), 6) is not None


def test_put_equals_at_set():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(5, 4, 3))
    rows, cols = np.array([0, 2, 4]), np.array([1, 3, 0])
    v = rng.normal(size=(3, 3))
    np.testing.assert_array_equal(_linalg.put(jnp.asarray(x), (rows, cols), v),
                                  jnp.asarray(x).at[rows, cols].set(v))
    idx = np.array([[0, 1], [3, 2]])
    v2 = rng.normal(size=(2, 2, 4, 3))
    np.testing.assert_array_equal(_linalg.put(jnp.asarray(x), (idx,), v2[:, :, 0, 0, None, None] * 0 + 7.0),
                                  jnp.asarray(x).at[idx].set(7.0))


def _entry(compiled_text):
    return compiled_text[compiled_text.index("ENTRY"):]


def _prescribed_chain():
    law = lambda t: 0.3 * jnp.sin(2.0 * t)  # noqa: E731
    sc = scenes.random_tree(4, seed=2, topology="chain", root="fixed", kinds=("revolute",))
    joints = list(sc.joints)
    j = joints[1]
    joints[1] = fm.Revolute(j.name, j.parent, j.child, np.asarray(j.rot_axes)[:, 0],
                            position=j.position, orientation=j.orientation, prescribed=law)
    return fm.Scene(sc.bodies, joints, sc.gravity)


def _flexible_chain(before=4, after=4):
    """Hinges carrying a beam (bending in both planes, axial, torsion) with a rigid child on
    it, so that the joint frame moves with the beam, between rigid links (with four or more
    on each side, runs of both block widths: flexmb/model/_layout.py)."""
    link = lambda n: fm.Body(n, 1.0, com=(0.5, 0, 0), inertia=np.diag([1e-3, 0.1, 0.1]))  # noqa: E731
    beam = fm.Beam("beam", 1.0, E=7e10, rho=2700, A=1e-4, Iy=1e-9, Iz=2e-9, J=1e-9, bending_y=2,
                   bending_z=1, axial=1, torsion=1, damping_ratio=0.01, points={"tip": 1.0})
    names = [f"r{i}" for i in range(before)] + ["beam"] + [f"s{i}" for i in range(after)]
    bodies = [beam if n == "beam" else link(n) for n in names]
    joints = [fm.Revolute(f"j_{n}", None if i == 0 else names[i - 1], n, axis=(0, 0, 1),
                          position=None if i == 0 else (1.0, 0, 0)) for i, n in enumerate(names)]
    return fm.Scene(bodies, joints, fm.UniformGravity((0.0, -9.81, 0.0)))


ONE_KERNEL_SCENES = {
    "chain": lambda: scenes.chain(6),
    "flexible beam among rigid links": _flexible_chain,
    "binary tree (chunked layout)": lambda: scenes.binary_tree(15),
    "star, free hub": lambda: scenes.star(5),
    "random tree, every joint type": lambda: scenes.random_tree(7, seed=3),
    "prescribed hinge": _prescribed_chain,
}


@pytest.mark.parametrize("name", list(ONE_KERNEL_SCENES))
def test_forward_dynamics_call_is_one_kernel(name):
    """With loads of every kind the call compiles to one kernel: no scatter, runtime call or
    stray loop is left in the entry computation."""
    model = fm.compile_scene(ONE_KERNEL_SCENES[name](), one_kernel=True)
    state = scenes.random_state(model, 0)
    loads = random_loads(model, 2)
    assert single_kernel_blocker(_dynamics._forward_dynamics, model, state, 0.3, loads, 1e-6) is None
    f = jax.jit(lambda q, u, e, pf, bt: fm.forward_dynamics(
        model, fm.State(q, u), 0.3, fm.Loads(e, pf, bt)).udot)
    entry = _entry(f.lower(state.q, state.u, loads.effort, loads.point_force, loads.body_torque)
                   .compile().as_text())
    assert entry.count("xla_cpu_small_call") == 1, entry
    assert not re.search(r"\bwhile\(", entry.split("xla_cpu_small_call")[1]), entry
    if model.topo.flex.n_modes:  # flexible scenes are one kernel only when asked (compile time)
        default = fm.compile_scene(ONE_KERNEL_SCENES[name]())
        assert "declined" in single_kernel_blocker(_dynamics._forward_dynamics, default, state, 0.3, loads, 1e-6)


def test_cut_joints_are_not_one_kernel_and_say_why():
    """A closed loop's cut-joint terms (scatter-adds, a LAPACK solve) keep it from being one
    kernel: the wrapper leaves it as it is and ``single_kernel_blocker`` names the primitive and
    where it comes from."""
    model = fm.compile_scene(scenes.four_bar())
    state = scenes.random_state(model, 0)
    why = single_kernel_blocker(_dynamics._forward_dynamics, model, state, 0.0, None, 1e-6)
    assert why is not None and re.match(r"\w[\w-]* \(.*flexmb/(\w+/)?_\w+\.py:\d+", why), why
    assert np.all(np.isfinite(fm.forward_dynamics(model, state).udot))


def _off(monkeypatch):
    monkeypatch.setattr(_cpu, "loop_threshold_in_effect", lambda: False)


@pytest.mark.parametrize("scene", ["mixed tree", "flexible"])
def test_single_kernel_values_derivatives_and_batches_equal_plain(monkeypatch, scene):
    """Forward dynamics of a mixed tree: values, forward- and reverse-mode derivatives (w.r.t.
    coordinates and masses) and a vmapped batch equal those with the wrapper off. Hinges
    carrying a beam: values and the reverse-mode mass gradient (the derivative rules do not
    depend on the scene; flexible compiles are the slow ones)."""
    flexible = scene == "flexible"
    model = fm.compile_scene(scenes.random_tree(6, seed=4) if scene == "mixed tree" else _flexible_chain(1, 1),
                             one_kernel=True)
    state = scenes.random_state(model, 1)

    mass = model.mass
    qs = jnp.stack([scenes.random_state(model, i).q for i in range(3)])
    us = jnp.stack([scenes.random_state(model, i).u for i in range(3)])

    def evaluate():
        f = jax.jit(lambda q, u: fm.forward_dynamics(model, fm.State(q, u)))
        d = f(state.q, state.u)
        out = jnp.concatenate([d.udot, d.multipliers.ravel(), d.reaction_force.ravel()])
        gm = jax.jit(jax.grad(lambda m: jnp.sum(fm.forward_dynamics(
            _set_mass(model, m), state).udot ** 2)))(mass)
        if flexible:
            return out, gm
        jf = jax.jit(jax.jacfwd(lambda q: fm.forward_dynamics(model, fm.State(q, state.u)).udot))(state.q)
        vb = jax.jit(jax.vmap(lambda q, u: fm.forward_dynamics(model, fm.State(q, u)).udot))(qs, us)
        return out, gm, jf, vb

    on = evaluate()
    entry = _entry(jax.jit(lambda q, u: fm.forward_dynamics(model, fm.State(q, u)).udot)
                   .lower(state.q, state.u).compile().as_text())
    assert entry.count("xla_cpu_small_call") == 1
    _off(monkeypatch)
    off = evaluate()
    for a, b in zip(on, off):
        assert rel_err(a, b) < 1e-13


def _set_mass(model, mass):
    import equinox as eqx
    return eqx.tree_at(lambda m: m.mass, model, mass)
