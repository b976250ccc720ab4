"""Runs of sweep steps of one block width (flexmb/model/_layout.py): rigid steps of a flexible scene are
solved on 6-wide blocks, exactly. Layout invariants, and order-N vs the dense Lagrangian on
scenes whose runs change width in every way (and on one with more runs than allowed)."""

import jax
import numpy as np
import pytest

import flexmb as fm
from flexmb import scenes
from flexmb.model import MAX_RUNS, _layout, level_runs

jax.config.update("jax_enable_x64", True)


def _check_layout(runs, L, wide, n):
    """Runs tile the steps in order, every step with a flexible body is n wide, and each run's
    parent width is the previous step's width."""
    assert runs[0].l0 == 0 and runs[-1].l1 == L
    assert all(a.l1 == b.l0 for a, b in zip(runs, runs[1:]))
    w = np.concatenate([[r.w] * (r.l1 - r.l0) for r in runs])
    wp = np.concatenate([[r.wp] * (r.l1 - r.l0) for r in runs])
    assert np.all(w[wide] == n)
    assert np.all(wp[1:] == w[:-1])
    for r in runs:
        assert r.l1 - r.l0 == 1 or r.w == r.wp  # a scan keeps its carry's width
    return w


def test_level_runs_layouts():
    n = 14
    L, W = 10, 2
    free = np.ones(L * W, int)
    rigid = level_runs(L, W, 6, 6, np.zeros(L * W, bool), free, False, min_narrow=1)
    assert [(r.l0, r.l1, r.w, r.wp) for r in rigid] == [(0, 10, 6, 6)]
    flex = np.zeros(L * W, bool)
    flex[2 * W + 1] = True  # one flexible body in step 2
    runs = level_runs(L, W, n, 6, flex, free, False, min_narrow=1)
    assert [(r.l0, r.l1, r.w, r.wp) for r in runs] == [(0, 2, 6, 6), (2, 3, n, 6), (3, 4, 6, n), (4, 10, 6, 6)]
    w = _check_layout(runs, L, flex.reshape(L, W).any(1), n)
    assert (w == 6).sum() == L - 1
    # a stretch of rigid steps shorter than min_narrow stays wide
    runs = level_runs(L, W, n, 6, flex, free, False, min_narrow=3)
    assert [(r.l0, r.l1, r.w, r.wp) for r in runs] == [(0, 3, n, n), (3, 4, 6, n), (4, 10, 6, 6)]
    # chunked layouts and too many runs: widened, still consistent
    assert len(level_runs(L, W, n, 6, flex, free, True)) == 1
    alt = np.zeros((30, W), bool)
    alt[::3, 0] = True
    runs = level_runs(30, W, n, 6, alt.ravel(), np.ones(30 * W, int), False, min_narrow=1)
    assert len(runs) <= MAX_RUNS
    w = _check_layout(runs, 30, alt.any(1), n)
    assert (w == 6).any()  # the longest rigid stretches stay narrow


def _chain(flexible, n_bodies):
    rng = np.random.default_rng(len(flexible) + n_bodies)
    bodies, joints = [], []
    kinds = [lambda i, p: fm.Revolute(f"j{i}", p, f"b{i}", axis=(0, 0, 1), position=(0.4, 0, 0) if p else None),
             lambda i, p: fm.Universal(f"j{i}", p, f"b{i}", (0, 0, 1), (0, 1, 0), position=(0.4, 0.05, 0)),
             lambda i, p: fm.Spherical(f"j{i}", p, f"b{i}", position=(0.4, 0, 0.05))]
    for i in range(n_bodies):
        if i in flexible:
            # soft beams (a well-conditioned mass matrix: the test compares two solves)
            bodies.append(fm.Beam(f"b{i}", 0.4, E=5e7, rho=1500, A=3e-4, Iy=4e-9, Iz=6e-9,
                                  bending_y=2, bending_z=1 + i % 2, damping_ratio=0.01))
        else:
            bodies.append(fm.Body(f"b{i}", 0.5 + rng.random(), com=(0.2, 0.01, 0),
                                  inertia=np.diag([0.01, 0.02, 0.025])))
        # no spin joint about a beam's own axis (its tiny torsional inertia: an ill-conditioned M)
        kind = 0 if i == 0 else i % 3 if i not in flexible else i % 2
        joints.append(kinds[kind](i, None if i == 0 else f"b{i - 1}"))
    return fm.compile_scene(fm.Scene(bodies, joints, fm.UniformGravity((0.0, -9.81, 0.0))))


@pytest.mark.parametrize("flexible,n_bodies,max_runs", [((4,), 10, MAX_RUNS), ((0, 5), 10, 4)],
                         ids=["one-beam", "merged"])
def test_runs_match_dense(flexible, n_bodies, max_runs, monkeypatch):
    """Order-N vs dense accelerations and multipliers on chains whose runs start, end and
    change width at flexible bodies, the second one (a beam at the root) with more runs than
    allowed (widened); the narrow runs' blocks really are 6 wide."""
    monkeypatch.setattr(_layout, "MAX_RUNS", max_runs)
    monkeypatch.setattr(_layout, "MIN_NARROW", 4)  # short chains, runs of every kind
    model = _chain(flexible, n_bodies)
    topo = model.topo
    runs = topo.tree.runs
    flexible = np.isin(np.arange(topo.tree.S), topo.flex.flexible_slots)
    _check_layout(runs, topo.tree.L, flexible.reshape(topo.tree.L, topo.tree.W).any(1), topo.state.ndof)
    assert len(runs) <= max_runs and any(r.w == 6 for r in runs)
    s = scenes.random_state(model, 1, scale=0.3)
    kin = fm.kinematics(model, s)
    for r, Rn, R in zip(runs, kin.Rn.parts, kin.R.parts):
        assert Rn.shape[1:] == (r.w, r.wp) and R.shape[1:] == (r.w, r.w)
    on, de = fm.forward_dynamics(model, s), fm.dense_forward_dynamics(model, s)
    scale = np.abs(np.asarray(de.udot)).max()
    assert np.abs(np.asarray(on.udot - de.udot)).max() <= 1e-10 * scale
    np.testing.assert_allclose(on.multipliers, de.multipliers, atol=1e-9 * np.abs(de.multipliers).max())
    # the inverse dynamics (the other sweeps over runs) needs no effort for those accelerations
    M = np.asarray(fm.dense_mass_matrix(model, s))
    sel = _free_rows(model)
    inv = fm.inverse_dynamics(model, s, on.udot)
    assert np.abs(np.asarray(inv.effort)).max() <= 1e-10 * np.abs(M[np.ix_(sel, sel)] @ np.asarray(on.udot)).max()
    # the full-width views (J, M^t) give the dense mass matrix
    J = np.asarray(fm.transformation_matrix(model, s))
    Mt = np.asarray(fm.mass_matrix_t(model, s))
    n = topo.state.ndof
    Mt_big = np.zeros_like(J)
    for i in range(model.n_bodies):
        Mt_big[n * i:n * i + n, n * i:n * i + n] = Mt[i]
    M = M[np.ix_(sel, sel)]
    np.testing.assert_allclose((J.T @ Mt_big @ J)[np.ix_(sel, sel)], M, atol=1e-10 * np.abs(M).max())


def _free_rows(model):
    """Rows of the full ``[nN]`` coordinates that are free, in ``u`` order."""
    topo = model.topo
    body_of = {int(s): i for i, s in enumerate(topo.names.slot_of_body)}
    return [body_of[int(s)] * topo.state.ndof + int(k) for s, k in topo.state.v_source]
