"""Closed loops from the user's side (docs/formulation.md §6): the cut-constraint residual and
velocity, projection onto the constraint manifold, and assembly of a consistent initial state."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .core import cut_terms, joint_coordinates, kinematics, loop_residual_from_poses, poses
from .core._rotation import quat_multiply
from ._checks import checked
from .model import NDOF, Model, State, check_state
from .scene import SceneError


def _retract(model: Model, q, du):
    """``q`` moved by a ``u``-space increment: scalar coordinates add, quaternions turn by the
    body-frame rotation vector ``du`` (first-order exponential, renormalised)."""
    topo = model.topo
    for (key, (i, n)) in topo.state.q_index.items():
        j = topo.state.v_index[key][0]
        if n == 1:
            q = q.at[i].add(du[j])
        else:
            dq = quat_multiply(q[i:i + 4], jnp.concatenate([jnp.ones(1, q.dtype), 0.5 * du[j:j + 3]]))
            q = q.at[i:i + 4].set(dq / jnp.linalg.norm(dq))
    return q


@checked
def loop_residual(model: Model, state: State, t=0.0):
    """Active cut-constraint rows ``g(q, t)`` ``[n_rows]`` (named by ``topo.cuts.row_names``)."""
    c = joint_coordinates(model, state, t)
    T, D = poses(model, c.q, c.quat)
    return loop_residual_from_poses(model, T, D, c.q[:, NDOF:])


@checked
def loop_velocity(model: Model, state: State, t=0.0):
    """``gdot = G u + dg/dt`` of the active rows (the constraint velocity)."""
    return cut_terms(model, kinematics(model, state, t)).gdot


def _jacobian_u(model, state, t):
    """``G = dg/du`` (``u``-space increments of the free coordinates) ``[n_rows, nv]``."""
    return jax.jacfwd(lambda du: loop_residual(model, State(_retract(model, state.q, du), state.u), t))(
        jnp.zeros_like(state.u))


def _project_step(model, state, t, hold_mask, iters):
    """Fixed-iteration Gauss-Newton onto ``g = 0`` (minimum-norm corrections of the coordinates
    not held), then the exact velocity projection ``u -> u - G^+ gdot``."""

    def newton(_, q):
        s = State(q, state.u)
        G = _jacobian_u(model, s, t) * hold_mask
        return _retract(model, q, -jnp.linalg.pinv(G, rtol=1e-10) @ loop_residual(model, s, t))

    q = jax.lax.fori_loop(0, iters, newton, state.q)
    s = State(q, state.u)
    G = _jacobian_u(model, s, t) * hold_mask
    u = state.u - jnp.linalg.pinv(G, rtol=1e-10) @ loop_velocity(model, s, t)
    return State(q, u)


@checked
def project(model: Model, state: State, t=0.0, iters: int = 3) -> State:
    """Project ``state`` onto the constraint manifold: Gauss-Newton on ``g(q) = 0`` (``iters``
    minimum-norm steps), then ``u`` onto ``gdot = 0``. Jit- and vmap-friendly (fixed iteration
    count); :func:`assemble` is the checked version for initial states."""
    if not model.topo.cuts.n_rows:
        return state
    return _project_step(model, state, t, jnp.ones(model.nv, state.u.dtype), iters)


def _hold_mask(model, hold):
    mask = np.ones(model.nv)
    for key in hold:
        key = tuple(key)
        if key not in model.topo.state.v_index:
            raise SceneError(f"assemble: field 'hold': joint '{key[0]}' has no free coordinate '{key[1]}'")
        i0, n = model.topo.state.v_index[key]
        mask[i0:i0 + n] = 0.0
    return mask


def rank_check(model: Model, G, tol=1e-9):
    """Raise a :class:`SceneError` naming the dependent cut-constraint rows if ``G`` (rows =
    active cut rows) is rank deficient."""
    G = np.asarray(G)
    if G.shape[0] == 0:
        return
    U, sv, _ = np.linalg.svd(G)
    scale = max(sv.max(initial=0.0), 1.0)
    rank = int((sv > tol * scale).sum())
    if rank == G.shape[0]:
        return
    null = U[:, rank:]
    involved = [model.topo.cuts.row_names[i] for i in np.nonzero(np.abs(null).max(1) > 1e-6)[0]]
    rows = ", ".join(f"joint '{j}' row {r}" for j, r in involved)
    raise SceneError(
        f"cut joints: the loop constraints are redundant (rank {rank} of {G.shape[0]} rows); the "
        f"dependent rows are {rows}. Lock fewer coordinates at the cut (e.g. a planar loop closes "
        "with General(..., translations='z', rotations='xyz'), which locks only the two in-plane "
        "translations; a Revolute or Spherical cut over-constrains it)")


def assemble(model: Model, state: State, t=0.0, hold=(), tol: float = 1e-10,
             max_iter: int = 50) -> State:
    """A consistent initial state near ``state``: positions with ``g(q) = 0`` and rates with
    ``gdot = 0``, changing the coordinates not named in ``hold`` (``[(joint, coordinate)]``) by
    minimum-norm Gauss-Newton steps.

    Raises :class:`SceneError` naming the cut joint when the loop cannot close (residual above
    ``tol`` after ``max_iter`` steps) and naming the rows when the cut constraints are redundant.
    """
    check_state(model, state)
    topo = model.topo
    if not topo.cuts.n_rows:
        return state
    mask = jnp.asarray(_hold_mask(model, hold), state.u.dtype)
    res = eqx.filter_jit(loop_residual)
    step = eqx.filter_jit(lambda m, s, t: _project_step(m, s, t, mask, 1))
    s = state
    for _ in range(max_iter):
        g = np.asarray(res(model, s, t))
        if np.abs(g).max() <= tol:
            break
        s = step(model, s, t)
    g = np.asarray(res(model, s, t))
    if not np.all(np.isfinite(g)) or np.abs(g).max() > tol:
        i = int(np.nanargmax(np.abs(g)))
        jname, row = topo.cuts.row_names[i]
        raise SceneError(
            f"cut joint '{jname}': the loop cannot close (row {row} residual {g[i]:.3g} after "
            f"{max_iter} Gauss-Newton steps); check the bodies' lengths and joint positions, or "
            "start nearer an assembled configuration")
    G = np.asarray(eqx.filter_jit(_jacobian_u)(model, s, t)) * np.asarray(mask)
    rank_check(model, G)
    s = step(model, s, t)  # velocity projection (positions already closed)
    return State(s.q, s.u)

