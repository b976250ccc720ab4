"""Fitting: Levenberg-Marquardt on the residual vector (forward-mode Jacobian), or optax's Adam
and L-BFGS on the loss (reverse mode); several starts in one ``vmap``; then the Gauss-Newton
covariance and an identifiability verdict (docs/identification.md §4-5).

At the fit ``x``, with ``J = dr/dx`` the whitened residual's Jacobian (``m`` residuals, ``p``
parameters) and ``s^2 = sum r^2 / (m - p)`` the residual variance,

    Cov(x) = s^2 (J^T J)^{-1},    stderr_i = sqrt(Cov_ii),    corr_ij = Cov_ij / (stderr_i stderr_j).

Scaling by ``s^2`` makes the intervals honest when the stated noise level is off by a factor,
but not when the model is wrong: ``s^2`` well above 1 (a chi-square test,
:func:`model_form_threshold`) says so, with an :class:`IdentifiabilityWarning`.
Identifiability: the singular values ``s_k`` of ``J`` with its columns scaled to unit norm; a
direction with ``s_k / s_1 < rank_rtol`` is not determined by the data. The parameters with a
large share in it are reported (:class:`IdentifiabilityWarning`), and their standard errors are
``inf``: the fit returns *a* point of a valley, not an estimate.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import time
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..perf import vmap_or_call
from ..scene import FlexmbWarning, SceneError
from ._problem import Problem

#: relative singular value of the column-scaled Jacobian below which a direction is not identifiable
RANK_RTOL = 1e-6
#: a direction's component above which a parameter is named as part of it
NULL_SHARE = 0.1
#: why a fit stopped: ``Fit.stop``
STOPS = ("iteration limit", "solver's convergence test", "stalled: the RMS stopped falling")

#: XLA options that compile a fit's program faster and run it slower (LLVM's cheaper settings;
#: the numerics are the same): the default of ``fit(..., compiler_options="fast")``. A fit's
#: programs run for seconds and, with LLVM's full optimisation of a solve carrying ``p``
#: tangents, compile for minutes (docs/identification.md §7)
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def _compiler_options(options):
    """``"fast"`` -> :data:`FAST_COMPILE`; ``None`` (XLA's defaults) or a dict as given."""
    if isinstance(options, str):
        if options != "fast":
            raise SceneError(f"identify: compiler_options must be 'fast', None or a dict of XLA options, got {options!r}")
        return dict(FAST_COMPILE)
    if options is not None and not isinstance(options, dict):
        raise SceneError(f"identify: compiler_options must be 'fast', None or a dict of XLA options, got {options!r}")
    return options

#: a fit also stops when its RMS improved by less than STALL_RTOL (relative) in STALL_ITERATIONS
#: iterations in a row (the noise floor: further steps only wander along flat directions)
STALL_RTOL = 1e-6
STALL_ITERATIONS = 5
#: ... the optax methods' patience (their only stopping test): Adam's loss does not fall at every
#: step, and five steps without a new best stopped it early (docs/identification.md §7)
OPTAX_PATIENCE = 25
#: ... or in STALL_TRIALS iterations in a row, rejected LM trials included: each rejection raises
#: the damping (doubling factors), so this many in a row find no better point along ever shorter
#: steps; at the noise floor of the solve's own error the trials are rejected this way
STALL_TRIALS = 10
#: LM has converged when the Gauss-Newton step to the minimum of the linearised residual is
#: shorter than this many standard errors (in the covariance's metric, module docstring): there
#: ``|J dz|^2 <= SE_TOL^2 s^2``, and what is left to gain is far below the data's resolution
SE_TOL = 0.01
#: ... and it stops when a trial is rejected at a point whose Gauss-Newton step is under this
#: many standard errors: there the gain left (a few hundredths of the cost) is below the solve's
#: own error, which jumps as the adaptive step sequence changes with the parameters, so no
#: trial can show it (the notebook's fit: a 0.23-standard-error step predicted a fall of 0.024
#: in ``|r|^2 / 2``, and ten trials along it all rose by 0.07 to 0.11); ``Fit.step_se`` reports it
SE_FLOOR = 0.25
#: a fit that stops with its Gauss-Newton step longer than this many standard errors warns
#: (:class:`ConvergenceWarning`)
STEP_WARN = 1.0
#: the model-form test: with the right model and sigma, ``(m - p) s^2`` is chi-square with
#: ``m - p`` degrees of freedom; a residual variance above its upper ``3e-5`` quantile (the normal
#: quantile MODEL_FORM_Z through the Wilson-Hilferty approximation: a false alarm about once in
#: 30 000 fits) says the model does not fit the data to the stated noise
MODEL_FORM_Z = 4.0


def model_form_threshold(dof: int) -> float:
    """``s^2`` above which :func:`fit` warns: the chi-square quantile over ``dof``
    (Wilson-Hilferty: ``(1 - 2/(9 dof) + z sqrt(2/(9 dof)))^3``, ``z`` = :data:`MODEL_FORM_Z`)."""
    a = 2.0 / (9.0 * dof)
    return float((1 - a + MODEL_FORM_Z * np.sqrt(a)) ** 3)


class IdentifiabilityWarning(FlexmbWarning):
    """The measurements do not determine some parameters (a rank-deficient Jacobian) or the
    model does not fit the data to the stated noise; the message names the parameters."""


class ConvergenceWarning(FlexmbWarning):
    """A fit stopped more than :data:`STEP_WARN` standard errors from the minimum of its
    linearised residual (``Fit.step_se``): it is not an optimum to the precision of its own
    error bars."""


@dataclasses.dataclass(frozen=True, eq=False)
class Fit:
    """The result of :func:`fit`.

    Attributes:
        names: parameter names; x: fitted values (physical units); values, stderr: by name.
        covariance, correlation: ``[p, p]`` (module docstring); stderr ``inf`` for parameters
            in a non-identifiable direction.
        rms: whitened residual RMS (1 at the noise floor); s2: residual variance
            ``sum r^2 / (m - p)``; n_data, dof: ``m`` and ``m - p``.
        residual_rms: ``{label: RMS of model - data}`` in the data's units (for repeated labels
            across experiments, ``label@i``); normalized_rms: the same over sigma.
        history: ``{"rms": [...], "time": [...]}`` per iteration of the best start (whitened RMS
            and wall seconds since the start of the fit, compilation included), and
            ``"rms_all"`` ``[iterations, starts]``.
        iterations, converged, stop, method: iterations this start ran; whether it stopped by the
            solver's test or by a stalled RMS (not by the iteration limit); why (:data:`STOPS`).
        step_se: how far the minimum of the linearised residual lies from ``x``, in standard
            errors (:func:`step_in_se`): near 0 at a converged fit; a fit that stalled at a few
            tenths stopped on the solve's own error (tighten the problem's ``rtol`` to go on).
        starts: ``{"x": [S, p], "rms": [S]}`` every start's result (the best is returned).
        singular_values: of the column-scaled Jacobian (relative to the largest).
        identifiable: no rank deficiency; not_identifiable: the parameters named in a null
            direction; null_directions: ``[(relative singular value, {name: component})]``.
        jacobian: ``dr/dx [m, p]`` at the fit; model: the fitted :class:`flexmb.Model`.
        warnings: the warnings issued (also raised, as :class:`IdentifiabilityWarning` or
            :class:`ConvergenceWarning`).
    """

    names: tuple
    x: np.ndarray
    covariance: np.ndarray
    correlation: np.ndarray
    rms: float
    s2: float
    n_data: int
    dof: int
    residual_rms: dict
    normalized_rms: dict
    history: dict
    iterations: int
    converged: bool
    stop: str
    step_se: float
    method: str
    starts: dict
    singular_values: np.ndarray
    not_identifiable: tuple
    null_directions: list
    jacobian: np.ndarray
    model: object
    warnings: tuple
    guess: np.ndarray
    units: tuple

    @property
    def values(self) -> dict:
        return dict(zip(self.names, self.x.tolist()))

    @property
    def stderr(self) -> dict:
        return dict(zip(self.names, np.sqrt(np.diag(self.covariance)).tolist()))

    @property
    def identifiable(self) -> bool:
        return not self.not_identifiable

    def interval(self, k: float = 2.0) -> dict:
        """``{name: (x - k stderr, x + k stderr)}``."""
        se = np.sqrt(np.diag(self.covariance))
        return {n: (float(v - k * s), float(v + k * s)) for n, v, s in zip(self.names, self.x, se)}

    def report(self) -> str:
        """A table of the fitted values, standard errors and residuals."""
        se = np.sqrt(np.diag(self.covariance))
        w = max(len(n) for n in self.names)
        lines = [f"{self.method}: {self.iterations} iterations ({self.stop}; the linearised minimum "
                 f"{self.step_se:.2g} standard errors away), "
                 f"whitened RMS {self.rms:.4g} (s^2 = {self.s2:.4g}, {self.n_data} data, {self.dof} dof)",
                 f"{'parameter':<{w}}  {'guess':>12}  {'fit':>12}  {'stderr':>10}  {'rel':>8}  units"]
        for n, g, v, s, u in zip(self.names, self.guess, self.x, se, self.units):
            lines.append(f"{n:<{w}}  {g:12.6g}  {v:12.6g}  {s:10.3g}  {s / abs(v) if v else np.inf:8.2%}  {u}")
        lines.append("residual RMS (data units, and over sigma):")
        for k, v in self.residual_rms.items():
            lines.append(f"  {k}: {v:.4g}  ({self.normalized_rms[k]:.3g} sigma)")
        lines += [f"warning: {m}" for m in self.warnings]
        return "\n".join(lines)

    def __repr__(self):
        return self.report()


# ---------------------------------------------------------------------------------------------
# the Jacobian: forward mode, materialised once per evaluation
# ---------------------------------------------------------------------------------------------
def jacobian(problem: Problem, x, data=None, mode: str = "forward"):
    """``(r, dr/dx)`` at physical ``x``: ``mode`` ``"forward"`` (``jax.jacfwd``, Diffrax
    ``ForwardMode``: one solve with ``p`` tangents) or ``"reverse"`` (``jax.jacrev``, recursive
    checkpointing: ``m`` cotangents), compiled."""
    if mode not in ("forward", "reverse"):
        raise SceneError(f"identify: jacobian mode must be 'forward' or 'reverse', got {mode!r}")
    data = problem.data if data is None else problem.checked_data(data)
    key = ("jacobian", mode)
    if key not in problem._programs:   # compiled once per problem (and its with_data copies)
        adjoint = "forward" if mode == "forward" else "checkpoint"
        jac = jax.jacfwd if mode == "forward" else jax.jacrev
        problem._programs[key] = jax.jit(jac(lambda x_, d: (problem.residual_x(x_, d, adjoint),) * 2, has_aux=True))
    J, r = problem._programs[key](jnp.asarray(x, problem.dtype), data)
    return np.asarray(r), np.asarray(J)


# ---------------------------------------------------------------------------------------------
# solvers
# ---------------------------------------------------------------------------------------------
def _rms(r):
    r = jnp.where(jnp.isfinite(r), r, jnp.inf)
    return jnp.sqrt(jnp.mean(r * r, axis=-1))


class _Progress:
    """A tqdm bar over a fit's iterations with the best RMS so far (nothing when off or
    without tqdm)."""

    def __init__(self, on: bool, total: int, done: int = 0):
        self.bar = None
        if on:
            try:
                from tqdm.auto import tqdm
                self.bar = tqdm(total=total, desc="fit", leave=False, initial=done)
            except ImportError:  # pragma: no cover
                pass

    def update(self, best):
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(rms=f"{float(np.nanmin(best)):.4g}")

    def close(self):
        if self.bar is not None:
            self.bar.close()


class _Programs(eqx.Module):
    """A fit's three compiled programs, every start at once (``vmap`` over the starts and, in
    :func:`fit_many`, the datasets): ``init(Z0, data) -> S0``, one iteration
    ``step(Z, data, S, active) -> (Z, S, rms, done, accepted, Z_rms)`` (a start that is no longer
    ``active`` keeps its values) and ``final(Z, data, S) -> (r, dr/dz)``. ``S`` holds the optimiser
    state's arrays; any other leaf is the same at every step and is closed over. ``Z_rms`` is the point whose RMS ``rms`` is
    (the point the step started from, where it evaluated the loss)."""

    init: object
    step: object
    final: object


def _over_starts(fn, in_axes, n_starts):
    """``vmap`` over the starts (and, in :func:`fit_many`, the datasets); a lone start's
    program is not batched (:func:`flexmb.perf.vmap_or_call`: half the trace)."""
    return vmap_or_call(fn, in_axes, 2 if in_axes[1] is not None else n_starts)


def _programs(init, step, final, Z0, data, data_axis, compiler_options):
    """Lower and compile the :class:`_Programs` of ``init(z, d)``, ``step(z, d, s) -> (z, s,
    rms, done, accepted)`` and ``final(z, d, s) -> (r, dr/dz)`` for these shapes. The iterations
    run from the host (:func:`_iterate`), one compiled step per call, not as one ``while_loop``
    program: a call costs a few milliseconds against the step's solves, the programs hold no
    host callback (so JAX's persistent cache keeps them), and the stall test and the progress
    bar are plain Python."""
    z1 = jax.ShapeDtypeStruct(Z0.shape[1:], Z0.dtype)
    d1 = data if data_axis is None else jax.tree.map(lambda a: a[0], data)
    shapes = eqx.filter_eval_shape(init, z1, d1)
    is_arr = lambda x: eqx.is_array(x) or isinstance(x, jax.ShapeDtypeStruct)  # noqa: E731
    _, static = eqx.partition(shapes, is_arr)

    def init_one(z, d):
        return eqx.partition(init(z, d), eqx.is_array)[0]

    def step_one(z, d, s, active):
        z_new, s_new, rms, done, accepted = step(z, d, eqx.combine(s, static))
        s_new = eqx.partition(s_new, eqx.is_array)[0]
        keep = lambda new, old: jnp.where(active, new, old)  # noqa: E731
        return keep(z_new, z), jax.tree.map(keep, s_new, s), rms, done, accepted, z

    def final_one(z, d, s):
        return final(z, d, eqx.combine(s, static))

    def compiled(fn, in_axes, *args):
        lowered = jax.jit(_over_starts(fn, in_axes, Z0.shape[0])).lower(*args)
        return lowered.compile(compiler_options) if compiler_options else lowered.compile()

    init_c = compiled(init_one, (0, data_axis), Z0, data)
    S0 = jax.eval_shape(_over_starts(init_one, (0, data_axis), Z0.shape[0]), Z0, data)
    active = jax.ShapeDtypeStruct(Z0.shape[:1], bool)
    return _Programs(init_c, compiled(step_one, (0, data_axis, 0, 0), Z0, data, S0, active),
                     compiled(final_one, (0, data_axis, 0), Z0, data, S0))


def _iterate(programs: _Programs, Z0, data, max_iter, progress, patience):
    """Run the iterations from the host: every start at once, until each has converged (the
    solver's test), stalled (:data:`STALL_RTOL`: no new best RMS in ``patience`` accepted steps,
    or in :data:`STALL_TRIALS` iterations, rejected LM trials included) or ``max_iter`` is
    reached. Returns the best point of each start (the lowest RMS it reached; LM's accepted
    point is its best), its RMS per iteration ``[max_iter, S]`` (NaN after it stopped), why it
    stopped (:data:`STOPS`), the residual and ``dr/dz`` there, and each iteration's end time."""
    n = Z0.shape[0]
    S = programs.init(Z0, data)
    Z = Z0
    best_z = np.asarray(Z0).copy()
    hist = np.full((max_iter, n), np.nan)
    best = np.full(n, np.inf)
    stall = np.zeros(n, int)
    idle = np.zeros(n, int)
    stop = np.zeros(n, int)
    active = np.ones(n, bool)
    times = []
    bar = _Progress(progress, max_iter)
    try:
        for it in range(max_iter):
            if not active.any():
                break
            Z, S, rms, done, accepted, Z_rms = programs.step(Z, data, S, jnp.asarray(active))
            rms, done, accepted = np.asarray(rms), np.asarray(done), np.asarray(accepted)
            times.append(time.perf_counter())
            hist[it, active] = rms[active]
            better = active & (rms < best * (1 - STALL_RTOL))
            best_z[better] = np.asarray(Z_rms)[better]
            best = np.where(better, rms, best)
            stall = np.where(better, 0, np.where(active & accepted, stall + 1, stall))
            idle = np.where(better, 0, np.where(active, idle + 1, idle))
            stalled = (stall >= patience) | (idle >= max(patience, STALL_TRIALS))
            stop = np.where(active & done, 1, np.where(active & stalled, 2, stop))
            active &= ~(done | stalled)
            bar.update(best)
    finally:
        bar.close()
    Z = jnp.asarray(best_z, Z0.dtype)
    R, J = programs.final(Z, data, S)
    return np.asarray(Z), hist, stop, np.asarray(R), np.asarray(J), np.asarray(times)


def _r_and_J(problem, z, d):
    """The whitened residual and ``dr/dz`` at ``z`` by forward mode (traceable)."""
    J, r = jax.jacfwd(lambda z_: (problem.residual(z_, d, "forward"),) * 2, has_aux=True)(z)
    return r, J


def _residual_and_jacobian(problem, Z0, data, data_axis, compiler_options):
    """``(Z, data) -> (r, dr/dz)`` of every start at once, compiled: ``jax.jacfwd`` of the
    whitened residual (Diffrax ``ForwardMode``: one solve carries the ``p`` tangents), vmapped
    over the starts (and, in :func:`fit_many`, the datasets)."""
    lowered = jax.jit(_over_starts(lambda z, d: _r_and_J(problem, z, d), (0, data_axis), Z0.shape[0])).lower(Z0, data)
    return lowered.compile(compiler_options) if compiler_options else lowered.compile()


def step_in_se(r, J) -> float:
    """The length of the Gauss-Newton step ``dz = argmin |r + J dz|`` in standard errors, in the
    metric of ``Cov = s^2 (J^T J)^-1``: ``|J dz| / s`` with ``s^2 = |r|^2 / (m - p)`` (``inf``
    where the residual or the Jacobian is not finite or ``m <= p``). How far the minimum of the
    linearised residual lies from this point, against the estimate's own uncertainty."""
    r, J = np.asarray(r, float), np.asarray(J, float)
    m, p = J.shape
    if m <= p or not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
        return float("inf")
    s2 = float(r @ r) / (m - p)
    gain = float(np.sum((J @ np.linalg.lstsq(J, -r, rcond=None)[0]) ** 2))
    return float(np.sqrt(gain / s2)) if s2 > 0 else (0.0 if gain == 0 else float("inf"))


def _cauchy(rtol, atol, y, dy, f, df):
    """Optimistix's Cauchy test (max norm): the step and the residual's change are both small."""
    return (np.max(np.abs(dy) / (atol + rtol * np.abs(y))) < 1) and (np.max(np.abs(df) / (atol + rtol * np.abs(f))) < 1)


def _iterate_lm(program, Z0, data, max_iter, rtol, atol, progress, patience, se_tol=SE_TOL):
    """Levenberg-Marquardt from the host, every start at once: each iteration is one call of
    the compiled residual-and-Jacobian ``program`` at every start's trial point (one solve with
    ``p`` tangents each); the ``p x p`` algebra is NumPy's.

    The step is Optimistix's ``LevenbergMarquardt`` (a damped Newton descent in a classical
    trust region), done in NumPy: ``(J^T J + I / s) dz = -J^T r`` with the step size ``s``
    starting at 1; a trial is accepted when the decrease of ``|r|^2 / 2`` is at least 0.01 of
    the decrease the linearised residual predicts (the first evaluation always is), ``s`` grows
    3.5-fold after a trial above 0.99 of it and shrinks four-fold after a rejection. It
    converges by Optimistix's Cauchy test on the accepted step (``rtol``, ``atol``, max norm),
    or at a point whose Gauss-Newton step ``dz_GN = argmin |r + J dz|`` is shorter than
    ``se_tol`` standard errors (``|J dz_GN|^2 <= se_tol^2 s^2``, ``s^2 = |r|^2 / (m - p)``:
    the step's length in the metric of ``Cov = s^2 (J^T J)^-1``; it also needs no trial
    solve), and stops on a stall like the other methods (:func:`_iterate`).

    Why from the host rather than Optimistix's ``LevenbergMarquardt`` compiled as one
    ``while_loop`` program: the solver's own work is a ``p x p`` solve, XLA compiles a loop whose
    every step linearises the whole solve more slowly than the residual and Jacobian alone, a
    call from the host costs milliseconds against a step's solves, and a program without host
    callbacks is kept by JAX's persistent cache."""
    n, p = Z0.shape
    Z = np.asarray(Z0, float).copy()
    R, J = (np.array(a, float) for a in program(jnp.asarray(Z0), data))
    times = [time.perf_counter()]
    hist = np.full((max_iter, n), np.nan)

    def rms_of(r):
        return np.sqrt(np.mean(np.where(np.isfinite(r), r, np.inf) ** 2, axis=-1))

    def short_step(r, jac, tol=se_tol):
        """The Gauss-Newton step from here is under ``tol`` standard errors."""
        return step_in_se(r, jac) <= tol

    rms = rms_of(R)
    hist[0] = rms
    size = np.ones(n)   # the trust region's step size (the damping is its inverse)
    best = rms.copy()
    stall = np.zeros(n, int)
    idle = np.zeros(n, int)
    stop = np.where(np.isfinite(rms), 0, 2)   # a start whose first solve failed stops there
    active = np.isfinite(rms)
    for s in np.flatnonzero(active):
        if short_step(R[s], J[s]):
            stop[s], active[s] = 1, False
    bar = _Progress(progress, max_iter, done=1)
    try:
        for it in range(1, max_iter):
            if not active.any():
                break
            step = np.zeros_like(Z)
            for s in np.flatnonzero(active):
                lam = 1.0 / size[s] if size[s] > np.finfo(float).eps else np.finfo(float).max
                # the damped least-squares problem [J; sqrt(lam) I] dz = [-r; 0], as Optimistix's QR solve
                A = np.vstack([J[s], np.sqrt(lam) * np.eye(p)])
                step[s] = np.linalg.lstsq(A, np.concatenate([-R[s], np.zeros(p)]), rcond=None)[0]
            trial = np.where(active[:, None], Z + step, Z)
            Rt, Jt = (np.asarray(a, float) for a in program(jnp.asarray(trial, Z0.dtype), data))
            times.append(time.perf_counter())
            for s in np.flatnonzero(active):
                old = 0.5 * float(R[s] @ R[s])
                new = 0.5 * float(Rt[s] @ Rt[s]) if np.all(np.isfinite(Rt[s])) else np.inf
                lin = R[s] + J[s] @ step[s]
                predicted = 0.5 * float(lin @ lin) - old   # negative: the model's decrease
                accepted = np.isfinite(new) and new - old <= 0.01 * predicted
                good = accepted and predicted < 0 and new - old < 0.99 * predicted
                converged = accepted and _cauchy(rtol, atol, trial[s], step[s], Rt[s], Rt[s] - R[s])
                if accepted:
                    Z[s], R[s], J[s] = trial[s], Rt[s], Jt[s]
                    converged = converged or short_step(R[s], J[s])
                size[s] *= 3.5 if good else (1.0 if accepted else 0.25)
                r_now = float(rms_of(R[s]))
                hist[it, s] = r_now
                better = r_now < best[s] * (1 - STALL_RTOL)
                best[s] = min(best[s], r_now)
                stall[s] = 0 if better else stall[s] + int(accepted)
                idle[s] = 0 if better else idle[s] + 1
                if converged:
                    stop[s], active[s] = 1, False
                elif (stall[s] >= patience or idle[s] >= STALL_TRIALS
                      or (not accepted and short_step(R[s], J[s], SE_FLOOR))):
                    stop[s], active[s] = 2, False
            bar.update(best)
    finally:
        bar.close()
    return Z, hist, stop, R, J, np.asarray(times)


def _optax(problem, method, learning_rate):
    """Adam or L-BFGS (optax) on ``mean(r^2) / 2`` with reverse-mode gradients (recursive
    checkpointing through the solve): ``(init, step, final)``. No convergence test of their own:
    they stop when the loss stalls (:func:`_iterate`) or after ``max_iter`` steps, and return
    the best iterate (Adam's loss does not fall at every step)."""
    loss = lambda z, d: 0.5 * jnp.mean(problem.residual(z, d, "checkpoint") ** 2)  # noqa: E731
    opt = optax.adam(learning_rate) if method == "adam" else optax.lbfgs()

    def init(z, d):
        return opt.init(z)

    def step(z, d, s):
        f = lambda z_: loss(z_, d)  # noqa: E731
        if method == "adam":
            v, g = jax.value_and_grad(f)(z)
            upd, s = opt.update(g, s, z)
        else:
            v, g = optax.value_and_grad_from_state(f)(z, state=s)
            upd, s = opt.update(g, s, z, value=v, grad=g, value_fn=f)
        # a line search that makes no progress for a step is not convergence
        rms = jnp.where(jnp.isfinite(v), jnp.sqrt(2 * v), jnp.inf)
        return optax.apply_updates(z, upd), s, rms, jnp.asarray(False), jnp.asarray(True)

    def final(z, d, s):
        return _r_and_J(problem, z, d)

    return init, step, final


# ---------------------------------------------------------------------------------------------
# the public entry points
# ---------------------------------------------------------------------------------------------
def _starts(problem, starts, spread, seed):
    ps = problem.params
    if isinstance(starts, (int, np.integer)) and not isinstance(starts, bool):
        if starts < 1:
            raise SceneError(f"identify: starts must be >= 1, got {starts}")
        rng = np.random.default_rng(seed)
        X = [problem.guess] + [_random_start(ps, rng, spread) for _ in range(int(starts) - 1)]
        X = np.stack(X)
    else:
        X = np.atleast_2d(np.asarray(starts, float))
        if X.ndim != 2 or X.shape[1:] != (len(ps.names),):
            raise SceneError(f"identify: starts must be [S, {len(ps.names)}] physical values ({list(ps.names)}), "
                             f"got shape {X.shape}")
    return X, np.stack([ps.unconstrained(x) for x in X])


def _random_start(ps, rng, spread):
    x = []
    for p in ps.parameters:
        if p.lower is not None and p.upper is not None:
            x.append(p.lower + (p.upper - p.lower) * rng.uniform(0.01, 0.99))
        elif p.lower is not None:
            x.append(p.lower + (p.guess - p.lower) * np.exp(rng.uniform(-1, 1) * np.log1p(spread)))
        else:
            x.append(p.guess + rng.uniform(-1, 1) * spread * p.scale)
    return np.array(x)


def screen_candidates(problem: Problem, n: int, spread: float = 0.5, seed: int = 0) -> np.ndarray:
    """Starting points for :func:`fit`'s screening, ``[1 + k^f, p]`` (at most ``n``, at least
    ``1 + 2^f``): the guess, then a grid over the ``f`` frequency parameters (``k`` log-spaced
    values within a factor ``1 + spread`` of each guess, ``k = floor((n - 1)^(1/f))``; the
    other parameters at their guesses), since the loss is
    multimodal in frequencies (a phase error of a cycle is a local minimum); without
    frequency parameters, random points as :func:`fit`'s random starts."""
    ps = problem.params
    freq = [i for i, p in enumerate(ps.parameters) if p.kind == "frequency"]
    rng = np.random.default_rng(seed)
    if not freq:
        return np.stack([problem.guess] + [_random_start(ps, rng, spread) for _ in range(n - 1)])
    k = max(2, int(np.floor((n - 1) ** (1.0 / len(freq)) + 1e-9)))
    axes = []
    for i in freq:
        p = ps.parameters[i]
        lo = max(p.guess / (1 + spread), p.lower if p.lower is not None else 0.0)
        hi = p.guess * (1 + spread) if p.upper is None else min(p.guess * (1 + spread), p.upper)
        axes.append(np.geomspace(lo * 1.0001 if lo > 0 else hi * 1e-3, hi * 0.9999, k))
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(freq))
    X = np.tile(problem.guess, (grid.shape[0] + 1, 1))
    X[1:, freq] = grid
    return X


def _screen_program(problem, X, data, compiler_options, pool):
    """The compiled screening program ``(X [n, p], data) -> whitened RMS [n]`` (primal solves
    only, one vmapped program), cached on the problem: a callable returning it. Traced here;
    XLA's compile runs on ``pool`` (a thread) when given, so that the fit's own program can be
    traced and compiled beside it (XLA releases the GIL while it compiles)."""
    key = ("screen", X.shape, tuple(np.shape(a) for a in jax.tree.leaves(data)),
           tuple(sorted((compiler_options or {}).items())))
    if key in problem._programs:
        return lambda: problem._programs[key]
    lowered = jax.jit(jax.vmap(lambda x, d: _rms(problem.residual_x(x, d, "checkpoint")),
                               in_axes=(0, None))).lower(jnp.asarray(X, problem.dtype), data)

    def compiled():
        problem._programs[key] = lowered.compile(compiler_options) if compiler_options else lowered.compile()
        return problem._programs[key]

    if pool is None:
        return compiled
    return pool.submit(compiled).result


def fit(problem: Problem, *, method: str = "lm", starts=1, screen: int = 0, spread: float = 0.5, seed: int = 0,
        max_iter: int | None = None, rtol: float = 1e-6, atol: float = 1e-8, learning_rate: float = 0.05,
        data=None, progress: bool = False, compiler_options: dict | str | None = "fast",
        patience: int | None = None, rank_rtol: float = RANK_RTOL, se_tol: float = SE_TOL) -> Fit:
    """Fit the problem's parameters to its data.

    Args:
        method: ``"lm"`` (Levenberg-Marquardt by Optimistix's rule, forward-mode Jacobian: the usual
            few-parameter case), ``"adam"`` or ``"lbfgs"`` (optax, reverse-mode gradients:
            many parameters).
        starts: the number of starts (the guess, then random ones: within the bounds, else
            within a factor ``1 + spread`` of the guess for positive quantities, ``+-spread
            scale`` for the others; ``seed``), or an ``[S, p]`` array of physical starting
            values. They run together in one ``vmap``; the lowest residual wins. Use several
            where the loss is multimodal (frequencies: a wrong guess can lock onto an alias).
        screen: first evaluate the residual (no Jacobian) at ``screen`` candidates
            (:func:`screen_candidates`: a grid over the frequency parameters within a factor
            ``1 + spread`` of the guess), in one ``vmap``, and start from the best ``starts`` of
            them (an integer ``starts``). A primal solve costs about ``1 / (p + 1)`` of an LM
            iteration, so a few hundred candidates cost a few iterations.
        max_iter: iterations (default 50 for LM, 500 for the optax methods).
        rtol, atol: LM's convergence test (Cauchy, on the parameters and the residual).
        se_tol: LM also converges where the Gauss-Newton step is under ``se_tol`` standard
            errors (:data:`SE_TOL`: a hundredth). Any
            fit also stops when its RMS fell by less than :data:`STALL_RTOL` over ``patience``
            accepted steps (the optax methods' only test) or over :data:`STALL_TRIALS`
            iterations, rejected LM trials included.
        learning_rate: Adam's step.
        data: another dataset of :attr:`Problem.data`'s layout (default the problem's).
        progress: a tqdm progress bar over iterations. Each iteration's wall time is in
            ``history["time"]``; the iterations run from Python, one compiled step each, so
            every program can be kept in JAX's persistent cache (:func:`flexmb.compile_cache`).
        compiler_options: XLA options for compiling the fit's programs
            (``jax.stages.Lowered.compile``): ``"fast"`` (the default, :data:`FAST_COMPILE`),
            ``None`` for XLA's defaults (programs that compile for minutes and then run several
            times faster: worth it for long fits, :func:`fit_many` over many datasets, or once the
            persistent cache holds them; docs/identification.md §7), or a dict.
        patience: accepted steps without a new best RMS before a fit stops (default
            :data:`STALL_ITERATIONS` for LM, :data:`OPTAX_PATIENCE` for Adam and L-BFGS, which
            return their best iterate).
        rank_rtol: the identifiability threshold (module docstring).
    """
    data = problem.data if data is None else problem.checked_data(data)
    compiler_options = _compiler_options(compiler_options)
    t0 = time.perf_counter()
    if not screen:
        return _fit(problem, method, starts, spread, seed, max_iter, rtol, atol, learning_rate, data, None,
                    progress, compiler_options, patience, rank_rtol, se_tol=se_tol)[0]
    if not isinstance(starts, (int, np.integer)) or isinstance(starts, bool):
        raise SceneError("identify: screen needs an integer number of starts (the best candidates)")
    _check_method(method, patience)
    X = screen_candidates(problem, int(screen), spread, seed)
    if int(starts) > X.shape[0]:
        raise SceneError(f"identify: starts = {starts} exceeds the {X.shape[0]} screened candidates")
    data_j = jax.tree.map(lambda a: jnp.asarray(a, problem.dtype), data)
    # both programs are needed: XLA compiles the screening's on a thread while the fit's own
    # program is traced and compiled here (two cores: about the shorter of the two is saved)
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        screen_program = _screen_program(problem, X, data_j, compiler_options, pool)
        _program(problem, method, learning_rate, jax.ShapeDtypeStruct((int(starts), X.shape[1]), problem.dtype),
                 data_j, None, compiler_options)
        screen_program = screen_program()
    t_compiled = time.perf_counter()
    rms = np.asarray(screen_program(jnp.asarray(X, problem.dtype), data_j))
    order = np.argsort(np.where(np.isfinite(rms), rms, np.inf))
    t_screened = time.perf_counter()
    out = _fit(problem, method, X[order[:int(starts)]], spread, seed, max_iter, rtol, atol, learning_rate, data,
               None, progress, compiler_options, patience, rank_rtol, t_start=t0, se_tol=se_tol)[0]
    out.starts["screened"] = {"x": X, "rms": rms, "seconds": t_screened - t_compiled}
    out.history["compile_s"] = t_compiled - t0
    out.history["screen_s"] = t_screened - t_compiled
    return out


def fit_many(problem: Problem, datasets, *, method: str = "lm", max_iter: int | None = None, rtol: float = 1e-6,
             atol: float = 1e-8, learning_rate: float = 0.05, progress: bool = False,
             compiler_options: dict | str | None = "fast", patience: int | None = None,
             rank_rtol: float = RANK_RTOL, se_tol: float = SE_TOL) -> list:
    """Fit each of ``datasets`` (a list of :attr:`Problem.data`-shaped pytrees, e.g. noise draws
    from :meth:`Problem.synthetic_data`) from the guess, all in one ``vmap``: the estimator's
    own Monte Carlo (bias, spread, interval coverage). Returns one :class:`Fit` each."""
    datasets = list(datasets)
    if not datasets:
        raise SceneError("identify: fit_many needs at least one dataset")
    stacked = jax.tree.map(lambda *xs: np.stack(xs), *[problem.checked_data(d) for d in datasets])
    return _fit(problem, method, np.tile(problem.guess, (len(datasets), 1)), 0.0, 0, max_iter, rtol, atol,
                learning_rate, stacked, 0, progress, compiler_options, patience, rank_rtol, se_tol=se_tol)


def _check_method(method, patience):
    methods = ("lm", "adam", "lbfgs")
    if method not in methods:
        raise SceneError(f"identify: unknown method '{method}' (one of {methods})")
    if patience is not None and (isinstance(patience, bool) or not isinstance(patience, (int, np.integer))
                                 or patience < 1):
        raise SceneError(f"identify: patience must be an integer >= 1, got {patience!r}")


def _program(problem, method, learning_rate, Z0, data, data_axis, compiler_options):
    """The compiled program(s) of a fit by ``method`` from starts shaped like ``Z0`` (an array
    or a ``ShapeDtypeStruct``), cached on the problem: LM's residual and Jacobian, or the optax
    methods' :class:`_Programs`."""
    key = (method, learning_rate if method == "adam" else None, data_axis, tuple(Z0.shape),
           tuple(np.shape(a) for a in jax.tree.leaves(data)), tuple(sorted((compiler_options or {}).items())))
    programs = problem._programs
    if key not in programs:
        programs[key] = (_residual_and_jacobian(problem, Z0, data, data_axis, compiler_options) if method == "lm"
                         else _programs(*_optax(problem, method, learning_rate), Z0, data, data_axis,
                                        compiler_options))
    return programs[key]


def _fit(problem, method, starts, spread, seed, max_iter, rtol, atol, learning_rate, data, data_axis,
         progress, compiler_options, patience, rank_rtol, t_start=None, se_tol=SE_TOL):
    if not isinstance(problem, Problem):
        raise SceneError(f"identify: expected a Problem, got {problem!r}")
    _check_method(method, patience)
    compiler_options = _compiler_options(compiler_options)
    if isinstance(se_tol, bool) or not isinstance(se_tol, (int, float, np.floating)) or not se_tol >= 0:
        raise SceneError(f"identify: se_tol must be a number >= 0 (standard errors), got {se_tol!r}")
    patience = int(patience or (STALL_ITERATIONS if method == "lm" else OPTAX_PATIENCE))
    X0, Z0 = _starts(problem, starts, spread, seed)
    data = jax.tree.map(lambda a: jnp.asarray(a, problem.dtype), data)
    max_iter = max_iter or (50 if method == "lm" else 500)
    Z0 = jnp.asarray(Z0, problem.dtype)
    t_start = time.perf_counter() if t_start is None else t_start
    # compile ahead (or load from JAX's caches), then run: the compile time is reported apart
    t_begin = time.perf_counter()
    program = _program(problem, method, learning_rate, Z0, data, data_axis, compiler_options)
    t_compiled = time.perf_counter()
    if method == "lm":
        Z, hist, done, R, Jz, ends = _iterate_lm(program, Z0, data, max_iter, rtol, atol, progress, patience, se_tol)
    else:
        Z, hist, done, R, Jz, ends = _iterate(program, Z0, data, max_iter, progress, patience)
    t_run = time.perf_counter() - t_compiled
    n_it = int(np.sum(np.any(~np.isnan(hist), axis=1)))
    hist = hist[:n_it]
    # best so far, per start (a rejected LM trial does not count)
    rms_hist = np.fmin.accumulate(np.where(np.isfinite(hist), hist, np.nan), axis=0)
    times = ends[:n_it] - t_start
    X = np.asarray(jax.vmap(problem.params.physical)(jnp.asarray(Z)))
    dxdz = np.asarray(jax.vmap(lambda z: jnp.diag(jax.jacfwd(problem.params.physical)(z)))(jnp.asarray(Z)))
    J = Jz / dxdz[:, None, :]   # dr/dx
    rms_all = np.sqrt(np.mean(np.where(np.isfinite(R), R, np.inf) ** 2, axis=1))
    if data_axis is None:
        b = int(np.argmin(rms_all))
        return [_summary(problem, method, X[b], R[b], J[b], rms_hist[:, b], times, rms_hist, _count(hist[:, b]), int(done[b]),
                         {"x": X, "rms": rms_all}, rank_rtol, problem.guess, t_compiled - t_begin, t_run)]
    return [_summary(problem, method, X[i], R[i], J[i], rms_hist[:, i], times, rms_hist[:, i:i + 1], _count(hist[:, i]), int(done[i]),
                     {"x": X[i:i + 1], "rms": rms_all[i:i + 1]}, rank_rtol, problem.guess, t_compiled - t_begin, t_run)
            for i in range(X.shape[0])]


def _count(h):
    """Iterations a start ran (its history is NaN after it stopped)."""
    ran = np.flatnonzero(~np.isnan(h))
    return int(ran[-1]) + 1 if ran.size else 0


def _summary(problem, method, x, r, J, rms_hist, times, rms_all, iterations, stop, starts, rank_rtol, guess,
             compile_s, run_s):
    names = problem.names
    m, p = r.size, len(names)
    dof = m - p
    failed = not (np.all(np.isfinite(r)) and np.all(np.isfinite(J)))
    if failed:   # kept, not raised: in fit_many the other datasets' fits stand
        r = np.where(np.isfinite(r), r, np.nan)
        J = np.zeros_like(J)
    s2 = float(r @ r / dof)
    # identifiability: SVD of the column-scaled Jacobian
    norms = np.linalg.norm(J, axis=0)
    scaled = J / np.where(norms > 0, norms, 1.0)
    U, sv, Vt = np.linalg.svd(scaled, full_matrices=False)
    rel = sv / sv[0] if sv[0] > 0 else np.zeros_like(sv)
    null, named = [], set()
    for k in range(p):
        if rel[k] < rank_rtol and not failed:   # (a parameter the data ignore: a zero column, rel 0)
            comp = {n: float(c) for n, c in zip(names, Vt[k]) if abs(c) > NULL_SHARE}
            null.append((float(rel[k]), comp))
            named |= set(comp)
    # covariance in physical units, from the identifiable directions only
    keep = rel >= rank_rtol
    inv = (Vt[keep].T / sv[keep] ** 2) @ Vt[keep]
    Dinv = 1.0 / np.where(norms > 0, norms, 1.0)
    cov = s2 * inv * Dinv[:, None] * Dinv[None, :]
    for i, n in enumerate(names):
        if n in named:
            cov[i, :] = cov[:, i] = np.nan
            cov[i, i] = np.inf
    se = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    msgs = ["the simulation failed at the fitted parameters (the residual is not finite): no estimate"] if failed else []
    if failed:
        cov[:] = np.nan
    not_ident = tuple(n for n in names if n in named)
    for relk, comp in null:
        combo = " ".join(f"{c:+.2f} {n}" for n, c in comp.items())
        msgs.append(f"parameters {sorted(comp)} are not identifiable from these measurements: the data do "
                    f"not determine the direction {combo} (relative singular value {relk:.1e}); only other "
                    "combinations are fitted, their values are one point of a valley")
    if not failed and s2 > model_form_threshold(dof):
        msgs.append(f"the residual variance s^2 = {s2:.3g} is well above 1 (chi-square test, {dof} dof: "
                    f"s^2 > {model_form_threshold(dof):.3g}): the model does not fit the data to the stated "
                    "noise (model-form error, e.g. too few modes, or a wrong sigma); the standard errors, scaled by "
                    "s^2, do not include the bias of a wrong model")
    for msg in msgs:
        warnings.warn(msg, IdentifiabilityWarning, stacklevel=4)
    step_se = step_in_se(r, J) if not failed else float("inf")
    if not failed and not null and step_se > STEP_WARN:
        msg = (f"the fit stopped ({STOPS[stop]}) {step_se:.2g} standard errors from the minimum of its "
               "linearised residual: more iterations (max_iter) or, when the solve's own error hides the gain "
               "left (the residual jumps as the adaptive steps change), a tighter rtol / atol of the Problem")
        msgs.append(msg)
        warnings.warn(msg, ConvergenceWarning, stacklevel=4)
    # residual RMS per measurement (data units)
    rr, nr, count = {}, {}, {}
    for label, i, sl in problem.blocks():
        count[label] = count.get(label, 0) + 1
    sig_flat = _flat_sigma(problem)
    for label, i, sl in problem.blocks():
        key = label if count[label] == 1 else f"{label}@{i}"
        w = r[sl]
        rr[key] = float(np.sqrt(np.mean((w * sig_flat[sl]) ** 2)))  # (NaN after a failed solve)
        nr[key] = float(np.sqrt(np.mean(w ** 2)))
    return Fit(names=tuple(names), x=np.asarray(x, float), covariance=cov, correlation=corr,
               rms=float(np.sqrt(np.mean(r ** 2))), s2=s2, n_data=m, dof=dof, residual_rms=rr, normalized_rms=nr,
               history={"rms": rms_hist.tolist(), "time": times.tolist(), "rms_all": rms_all.tolist(),
                        "compile_s": compile_s, "run_s": run_s},
               iterations=int(iterations), converged=bool(stop > 0 and not failed), stop=STOPS[stop],
               step_se=step_se, method=method,
               starts=starts,
               singular_values=rel, not_identifiable=not_ident, null_directions=null, jacobian=J,
               model=problem.model_at(x), warnings=tuple(msgs), guess=np.asarray(guess, float),
               units=tuple(p_.units for p_ in problem.params.parameters))


def _flat_sigma(problem):
    """Each residual's sigma, in the residual's order (attitudes: per axis)."""
    out = []
    for g, ss in zip(problem.groups, problem.sigma):
        for s in ss:
            out.append(np.asarray(s).reshape(-1))
    return np.concatenate(out)
