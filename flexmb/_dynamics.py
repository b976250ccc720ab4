"""Public forward and inverse dynamics (docs/formulation.md §4-5; Eqs. 21-22, 24-28), their
derivatives by the implicit function theorem, and the one place the performance wrappers
(:mod:`flexmb.perf`: one kernel per call, batches in chunks) are applied.

Equations of motion in the full joint coordinates (six per body, and the modal ones):

    M qddot + F = Q_q + C Lambda,     C^T qddot = a_c,
    M = J^T M^t J,   F = J^T y,   y = Mdot^t qtdot + M^t (J-dot qdot) - d(K - P)/dq^t,

where ``C`` selects the locked and prescribed coordinates, ``a_c`` their accelerations (zero,
or the prescribed ones) and ``Lambda`` are the joint reactions (and actuator efforts of
prescribed coordinates). In q^t space (:mod:`flexmb.core._forces`)

    M^t qtddot = z + J^{-T} C Lambda,     z = J^{-T} Q_q + Q^t - y,
    qtddot_j = R_j qddot_j + R^n_j qtddot_p,

solved by the level-ordered elimination of :mod:`flexmb.core._elimination` (cut joints:
Eq. 29 on top of it).

Derivatives (tree scenes): ``udot`` is the root of the inverse-dynamics residual
``tau_f(udot; theta) = 0``, so ``d udot = -M_ff^{-1} d tau_f`` and ``d Lambda = d tau_c +
M_cf d udot`` (:func:`_tree_dynamics_jvp`): a jvp of the inverse dynamics (no inverses or
elimination in it) and one more solve with the same factors. Reverse mode transposes that.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .core import (
    Terms, apply_J_inv_T, apply_J_T, cut_solve, cut_wrench, dynamics_terms, effort_slots,
    free_part, joint_coordinates, kinematics, linear_sweep, reactions, tree_solve, with_free,
)
from .model import NDOF, Loads, Model, State, check_state, resolve_loads
from ._checks import (
    any_bad, check_code, check_table, checked, error_if_bad, raise_for_code, result_multipliers,
    runtime_checks,
)
from .perf import chunk_size, chunked, is_staged, is_traced, single_kernel
from .scene import SceneError


class Dynamics(eqx.Module):
    """Result of :func:`forward_dynamics` / :func:`inverse_dynamics`.

    Attributes:
        udot: accelerations of the free coordinates (``u``-shaped).
        qddot: per-body six joint-coordinate accelerations ``[N, 6]``.
        multipliers: ``Lambda`` per body ``[N, 6]`` (zero on free coordinates): the generalized
            constraint forces on the locked and prescribed coordinates.
        reaction_force, reaction_torque: the constraint wrench the parent (or the inertial frame)
            exerts on each body through its joint, inertial frame, torque about the joint point
            (the body frame's origin) ``[N, 3]``.
        effort: joint efforts on the free coordinates (inverse dynamics; input for forward).
        cut_force, cut_torque: wrench each cut joint's parent side exerts on its child at the
            child's frame B (inertial frame, torque about B's origin) ``[C, 3]``.
    """

    udot: jax.Array
    qddot: jax.Array
    multipliers: jax.Array
    reaction_force: jax.Array
    reaction_torque: jax.Array
    effort: jax.Array
    cut_force: jax.Array | None = None
    cut_torque: jax.Array | None = None

    def actuator_effort(self, model: Model) -> dict:
        """Efforts of prescribed coordinates: ``{(joint, coordinate): value}``."""
        s_of_body = {int(s): i for i, s in enumerate(model.topo.names.slot_of_body)}
        return {(j, c): self.multipliers[..., s_of_body[s], k]
                for s, k, _, j, c in model.topo.state.prescribed}


def _tree_from_terms(topo, tm: Terms):
    """Tree forward dynamics (no cut joints) from the terms: ``udot``, ``Lambda`` [S,n], the
    body blocks ``G`` and attitudes ``T`` (for the reactions), and the factors."""
    a_c = tm.kin.coords.qdd_prescribed[..., None] if topo.state.prescribed else None
    qdd, _, lam, fac = tree_solve(topo, tm, tm.z[..., None], a_c)
    return (free_part(topo, qdd[..., 0]), lam[..., 0], tm.G, tm.kin.T), fac


def _tau_from_terms(topo, tm: Terms, udot):
    """The inverse-dynamics residual ``tau = J^T (M^t J qddot - z)`` per slot coordinate
    (``= J^T (M^t J qddot + y - Q^t) - Q_q``, since ``z = J^{-T} Q_q + Q^t - y``)."""
    qdd = with_free(topo, tm.kin.coords.qdd_prescribed, udot)
    Jqdd = linear_sweep(topo, tm.kin.Rn, tm.kin.R.mv(qdd))
    return apply_J_T(topo, tm.kin.Rn, tm.kin.R, tm.Mt.mv(Jqdd) - tm.z)


def _tree_primal(args):
    model, state, t, loads = args
    return _tree_from_terms(model.topo, _terms(model, state, t, loads))[0]


#: :func:`dynamics_terms` traced once per argument signature: the derivative rule below is
#: traced once per pattern of non-zero tangents (a gradient through ``simulate`` has several),
#: and each then differentiates this one jaxpr instead of tracing the kinematics and energies
#: in Python again.
_terms = jax.jit(dynamics_terms)


@eqx.filter_custom_jvp
def _tree_dynamics(model: Model, state: State, t, loads):
    """:func:`_tree_from_terms`'s outputs, differentiated implicitly (see
    :func:`_tree_dynamics_jvp`); a vmapped batch is evaluated in cache-sized chunks
    (:func:`flexmb.perf.chunked`)."""
    return chunked(_tree_primal, chunk_size(model))((model, state, t, loads))


@_tree_dynamics.def_jvp
def _tree_dynamics_jvp(primals, tangents):
    """Derivatives of the forward dynamics by the implicit function theorem instead of through
    the solve. ``udot`` is the root of the inverse-dynamics residual ``tau_f(udot; theta) = 0``
    (``tau = M qddot + F - Q``, Eq. 21, on the free coordinates; ``theta`` = model, state, time
    and loads) and the multipliers are ``Lambda = tau_c``. With ``dtau = (d tau/d theta) dtheta``
    at fixed ``udot`` and ``M_ff = d tau_f/d udot``:

        d udot = -M_ff^{-1} dtau_f,        d Lambda = dtau_c + M_cf d udot,

    and ``M_ff^{-1}`` applied with the primal's own factors: the tree solve with force
    ``-dtau_f`` on the free coordinates and ``a_c = 0`` returns ``d udot`` and ``M_cf d udot``
    as its multipliers. ``dtau`` is one jvp of the terms (kinematics, energies, forces: their
    primal values are the ones the solve uses, evaluated once) followed by the jvp of
    ``tau = J^T (M^t J qddot - z)`` from them (:func:`_tau_from_terms`: two linear sweeps).
    Reverse mode transposes this linear map (a solve with the same factors) and takes the VJP
    of the inverse dynamics, which has no inverses or elimination in it."""
    model, state, t, loads = primals
    topo = model.topo
    tm, dtm = eqx.filter_jvp(_terms, primals, tangents)
    out, fac = _tree_from_terms(topo, tm)
    udot = out[0]
    _, dtau = eqx.filter_jvp(lambda tm: _tau_from_terms(topo, tm, udot), (tm,), (dtm,))
    zeros = lambda x, dx: jnp.zeros_like(x) if dx is None else dx  # noqa: E731
    dtau = zeros(tm.z, dtau)
    dG = jax.tree_util.tree_map(jnp.zeros_like, tm.G) if dtm.G is None else dtm.G
    dT = zeros(tm.kin.T, dtm.kin.T)
    free = jnp.asarray(topo.state.free, tm.z.dtype)
    Z = apply_J_inv_T(topo, tm.G, tm.kin.Rn, -free * dtau)
    dqdd, _, dlam, _ = tree_solve(topo, tm, Z[..., None], None, fac)
    m = jnp.asarray(topo.state.constrained, tm.z.dtype)
    return out, (free_part(topo, dqdd[..., 0]), m * dtau + dlam[..., 0], dG, dT)


def forward_dynamics(model: Model, state: State, t=0.0, loads: Loads | None = None,
                     gimbal_tol: float = 1e-6) -> Dynamics:
    """Order-N forward dynamics: accelerations of the free coordinates and joint reactions
    (cut joints included: their multipliers by Eq. 29, :mod:`flexmb.core._loops`).

    Differentiable in every input; without cut joints its derivatives come from the implicit
    function theorem (:func:`_tree_dynamics_jvp`), forward and reverse mode. On the CPU a call
    is one XLA kernel where the scene allows it (:func:`flexmb.perf.single_kernel`).

    Run-time checks (:mod:`flexmb._checks`; off with :class:`flexmb.runtime_checks`): a NaN or
    inf state, time, load or prescribed motion, a non-unit quaternion, gimbal lock of an Euler
    joint and a non-finite result raise an error that names the input (from Python: a
    :class:`SceneError` or :class:`flexmb.SimulationError` with the time; inside ``jit``: an
    ``equinox`` run-time error)."""
    check_state(model, state, values=False)
    loads = resolve_loads(model, loads, state.u.dtype)
    checks = runtime_checks.enabled()
    if is_traced(state, t, loads):  # inside the caller's jit, grad, vmap...
        return _checked_dynamics(model, state, t, loads, gimbal_tol, checks)
    t = np.asarray(t, state.u.dtype)  # arrays, so a new value never recompiles
    tol = np.asarray(gimbal_tol, state.u.dtype)
    d, bad = _dynamics_jit(model, state, t, loads, tol, checks)
    if not checks:
        return d
    if isinstance(bad, jax.core.Tracer):  # a traced model (e.g. a parameter being differentiated)
        ops = (model, state, t, loads, d.udot, result_multipliers(model, d.multipliers), tol)
        return error_if_bad(d, bad, ops, check_table(model, loads), "forward_dynamics")
    if np.asarray(bad):  # (a host read of the flag: cheaper than a check in the program)
        code = int(_check_code_jit(model, state, t, loads, d.udot, result_multipliers(model, d.multipliers), tol))
        raise_for_code(code, check_table(model, loads), "forward_dynamics", model, t)
    return d


def _checked_dynamics(model, state, t, loads, gimbal_tol, checks):
    """The forward dynamics inside a caller's transformation, with the run-time checks as
    ``equinox`` errors (none with ``checks`` off).

    Staged into the caller's program (its ``jit``, a solver loop) with a model it closes over,
    the dynamics is traced in place: the model's arrays are then constants of the program
    that XLA folds (through the nested ``jit`` below they would be parameters: the 32-link
    chain's jitted call cost 1.3 times as much). Otherwise (a traced model, or a
    transformation applied eagerly, ``jax.jacfwd(f)(x)`` of a function calling
    :func:`forward_dynamics` from Python, a linearisation) through the public call's
    ``jax.jit``, so the transformed dynamics runs as one compiled program instead of operation
    by operation (a flexible cantilever's linearisation took twice as long that way)."""
    dtype = state.u.dtype
    t, gimbal_tol = jnp.asarray(t, dtype), jnp.asarray(gimbal_tol, dtype)
    if is_staged(state, t, loads) and not is_traced(model):
        d, bad = _forward_dynamics(model, state, t, loads, gimbal_tol, checks)
    else:
        d, bad = _dynamics_jit(model, state, t, loads, gimbal_tol, checks)
    if not checks:
        return d
    ops = (model, state, t, loads, d.udot, result_multipliers(model, d.multipliers), gimbal_tol)
    return error_if_bad(d, bad, ops, check_table(model, loads), "forward_dynamics")


def _dynamics_and_flag(model, state, t, loads, gimbal_tol, checks):
    return _forward_dynamics(model, state, t, loads, gimbal_tol, checks)


#: ``jax.jit``, not ``equinox.filter_jit``: a model's leaves are all arrays (its structure is
#: static pytree metadata), and partitioning it on every call would cost more than the call
#: (docs/performance.md, "Per-call overhead").
_dynamics_jit = jax.jit(_dynamics_and_flag, static_argnums=(5,))
_check_code_jit = jax.jit(check_code)


def forward_dynamics_unchecked(model: Model, state: State, t, loads: Loads | None) -> Dynamics:
    """:func:`forward_dynamics` inside traced code with the run-time checks off (for
    :func:`flexmb.simulate`, which reports failures itself); ``loads`` as arrays
    (:meth:`Model.loads`).

    A ``jax.jit`` of its own (:func:`_unchecked_jit`), so that the dynamics is traced once per
    program however often the caller's program uses it: Diffrax evaluates the vector field
    in several places (the first stage, the step, the outputs at the saved times) and each
    would otherwise trace the whole order-N sweep again in Python; the nested ``jit`` is one
    equation that XLA inlines, so the compiled program is the same. Not wrapped as one kernel
    (:func:`flexmb.perf.single_kernel`): the solver's loop is compiled whole anyway, and the
    one-trip loop inside it cost a rigid 32-link chain's 1 s simulation about a quarter of its
    run time and a sixth of its XLA compile (docs/performance.md, "Compile time")."""
    return _unchecked_jit(model, state, jnp.asarray(t, state.u.dtype), loads)


@jax.jit
def _unchecked_jit(model, state, t, loads):
    """:func:`_forward_dynamics` without checks, traced once per argument signature."""
    return _forward_dynamics.__wrapped__(model, state, t, loads, 1e-6, False)[0]


def _one_kernel(model, *args) -> bool:
    """The model's choice (``compile_scene(one_kernel=...)``; by default rigid scenes only)."""
    return model.topo.one_kernel


@single_kernel(when=_one_kernel)
def _forward_dynamics(model: Model, state: State, t, loads, gimbal_tol, checks=True):
    """The forward dynamics and whether a run-time check fails (:func:`flexmb._checks.any_bad`;
    False with ``checks`` off)."""
    topo = model.topo
    coords = joint_coordinates(model, state, t)
    dtype = coords.q.dtype
    cut_f = cut_t = jnp.zeros((0, 3), dtype)
    if topo.cuts.n_rows:
        tm = dynamics_terms(model, state, t, loads)
        qdd, lam, lam_c = cut_solve(model, tm, tm.kin.coords.qdd_prescribed)
        cut_f, cut_t = cut_wrench(model, tm.kin.T, tm.kin.D, tm.kin.coords.q[:, NDOF:], lam_c)
        udot, G, T = free_part(topo, qdd), tm.G, tm.kin.T
    else:
        udot, lam, G, T = _tree_dynamics(model, state, t, loads)
        qdd = with_free(topo, coords.qdd_prescribed, udot)
    f, tau = reactions(model, T, G, lam)
    _, eff = effort_slots(model, loads, dtype)
    sb = topo.names.slot_of_body
    d = Dynamics(udot, qdd[sb], lam[sb], f, tau, eff, cut_f, cut_t)
    if not checks:
        return d, jnp.zeros((), bool)
    return d, any_bad(model, state, t, loads, coords, udot, result_multipliers(model, lam), gimbal_tol)




def _inverse_tau(model: Model, state: State, udot, t, loads):
    """``tau = J^T (M^t J qddot + y - Q^t) - Q_q`` per slot coordinate ``[S, n]`` (Eq. 21 as
    products, :func:`_tau_from_terms`): on free coordinates the effort still to apply, on
    constrained ones the multiplier. Also returns the kinematics."""
    tm = dynamics_terms(model, state, t, loads)
    return _tau_from_terms(model.topo, tm, udot), tm.kin


@checked
def inverse_dynamics(model: Model, state: State, udot, t=0.0, loads: Loads | None = None) -> Dynamics:
    """Order-N inverse dynamics: joint efforts on the free coordinates for given accelerations,
    and the reactions. ``tau = J^T (M^t J qddot + y - Q^t) - Q_q`` per coordinate; on free
    coordinates it is the effort to apply, on constrained ones the multiplier."""
    check_state(model, state)
    topo = model.topo
    if topo.cuts.n_rows:
        raise SceneError("inverse_dynamics: scenes with cut joints (closed loops) are not supported: "
                         "the efforts of an over-actuated loop are not unique")
    udot = jnp.asarray(udot, state.u.dtype)
    if udot.shape != (topo.state.nv,):
        raise SceneError(f"inverse_dynamics: 'udot' must have shape ({topo.state.nv},), got {udot.shape}")
    tau, kin = _inverse_tau(model, state, udot, t, loads)
    qdd = with_free(topo, kin.coords.qdd_prescribed, udot)
    _, eff_in = effort_slots(model, loads, qdd.dtype)
    m = jnp.asarray(topo.state.constrained, tau.dtype)
    lam = m * tau
    effort = free_part(topo, tau) + eff_in
    f, torque = reactions(model, kin.T, kin.G, lam)
    sb = topo.names.slot_of_body
    return Dynamics(udot, qdd[sb], lam[sb], f, torque, effort)


@checked
def mass_matrix_t(model: Model, state: State, t=0.0):
    """Per-body ``M^t_j`` (Eq. 16) in the local chart, scene body order ``[N, n, n]``."""
    check_state(model, state)
    tm = dynamics_terms(model, state, t, None)
    n = model.topo.state.ndof
    return tm.Mt.full(n, n, fill=1.0)[model.topo.names.slot_of_body]


@checked
def transformation_matrix(model: Model, state: State, t=0.0):
    """``J = dq^t/dq = (U - R^n)^{-1} R`` assembled densely ``[nN, nN]`` (``n = topo.state.ndof``) (scene body order) from
    the per-body blocks, for inspection and tests — the dynamics never forms it."""
    check_state(model, state)
    topo = model.topo
    kin = kinematics(model, state, t)
    n = topo.state.ndof
    Rn_full, R_full = kin.Rn.full(n, n), kin.R.full(n, n, fill=1.0)
    N = topo.names.n_bodies
    sb = topo.names.slot_of_body
    body_of = {int(s): i for i, s in enumerate(sb)}
    U_minus_Rn = jnp.eye(n * N, dtype=kin.T.dtype)
    Rbig = jnp.zeros((n * N, n * N), kin.T.dtype)
    for i, s in enumerate(sb):
        Rbig = Rbig.at[n * i:n * i + n, n * i:n * i + n].set(R_full[s])
        p = int(topo.tree.parent[s])
        if p < topo.tree.S:
            k = body_of[p]
            U_minus_Rn = U_minus_Rn.at[n * i:n * i + n, n * k:n * k + n].set(-Rn_full[s])
    return jnp.linalg.solve(U_minus_Rn, Rbig)
