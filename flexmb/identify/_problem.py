"""An identification problem: a model, the parameters to fit, and experiments (initial state,
inputs and measurements), turned into one whitened residual vector ``r(z)``
(docs/identification.md §3).

For each experiment the model at the parameters ``x(z)`` is simulated (:func:`flexmb.simulate`,
saving at the union of its measurements' sample times) and every measurement's prediction is
compared with its data: ``r = concat_k (h_k - y_k) / sigma_k``, so that with the right model and
Gaussian noise of the stated ``sigma``, ``r`` is standard normal and ``sum r^2`` is chi-square
with ``m - p`` degrees of freedom at the fit.

Experiments with the same structure (the same measurements at the same sample indices, the
same input pytree shapes) are simulated together in one ``jax.vmap``; each group is one
compiled program whatever its size.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._simulate import simulate
from ..model import State, replace_prescribed_args
from ..perf import vmap_or_call
from ..scene import SceneError
from ._measurements import Measurement, check_against, predict, whitened
from ._parameters import ParameterSet


@dataclasses.dataclass(frozen=True, eq=False)
class Experiment:
    """One test run: the initial ``state`` at ``t0``, the inputs, and what was measured.

    Args:
        state: the initial :class:`flexmb.State` (the model's; fitting it is not supported).
        measurements: :class:`Measurement` s (:func:`point`, :func:`coordinate`, ...), each
            with its own sample times, all at or after ``t0``.
        t0: start time; the simulation runs to the last sample time.
        args: the ``args`` of the problem's ``controls(t, state, args)`` in this run (e.g. a
            torque profile's amplitude); experiments may differ in them.
        prescribed_args: ``{joint: pytree}`` prescribed-motion parameters of this run
            (:func:`flexmb.replace_prescribed_args`), e.g. a slew rate.
        name: a label for reports.
    """

    state: State
    measurements: Sequence[Measurement]
    t0: float = 0.0
    args: Any = None
    prescribed_args: dict | None = None
    name: str | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class _Group:
    """Experiments simulated in one vmap: their indices, stacked inputs and static layout."""

    members: tuple          # experiment indices
    measurements: tuple     # the first member's (layouts are equal)
    index: tuple            # per measurement: [T_m] indices into ts
    ts: np.ndarray          # [G, T]
    t0: np.ndarray          # [G]
    q0: np.ndarray
    u0: np.ndarray
    args: Any
    prescribed: Any


def _shapes(tree):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, tuple(np.shape(x) for x in leaves)


class Problem:
    """A model, the parameters to fit and the experiments (module docstring).

    Args:
        model: the compiled :class:`flexmb.Model` (its current values are the fixed ones and
            the default guesses).
        parameters: :class:`Parameter` s (:func:`frequency`, :func:`mass`, ...).
        experiments: :class:`Experiment` s (one or several).
        controls: ``controls(t, state, args) -> Loads`` shared by the experiments (each gives its
            own ``args``).
        solver, rtol, atol, dt0, max_steps: passed to :func:`flexmb.simulate` (the same for every
            residual; tolerances well below the noise, so that the solver's error does not bias
            the fit).

    Attributes:
        names: parameter names; guess: initial values (physical units); n_data: residuals.
        data: the measurements' data as a pytree (:meth:`fit` takes another of the same shape).
    """

    def __init__(self, model, parameters, experiments, *, controls: Callable | None = None,
                 solver="auto", rtol: float = 1e-8, atol: float = 1e-8, dt0=None, max_steps: int = 100_000):
        self.params = ParameterSet(model, parameters)
        self.model = model
        if isinstance(experiments, Experiment):
            experiments = [experiments]
        self.experiments = tuple(experiments)
        if not self.experiments:
            raise SceneError("identify: give at least one Experiment")
        if controls is not None and not callable(controls):
            raise SceneError(f"identify: controls must be a function (t, state, args) -> Loads, got {controls!r}")
        self.controls = controls
        self.sim = dict(solver=solver, rtol=rtol, atol=atol, dt0=dt0, max_steps=max_steps)
        self._programs = {}   # compiled fits (flexmb.identify._fit), shared with with_data copies
        self.dtype = model.mass.dtype
        self.groups = self._group([self._check(i, e) for i, e in enumerate(self.experiments)])
        self.data = tuple(tuple(np.stack([self.experiments[i].measurements[k].data for i in g.members])
                                for k in range(len(g.measurements))) for g in self.groups)
        self.sigma = tuple(tuple(np.stack([self.experiments[i].measurements[k].sigma for i in g.members])
                                 for k in range(len(g.measurements))) for g in self.groups)
        self.n_data = int(sum(d.size if m.kind != "attitude" else d.size // 3
                              for g, ds in zip(self.groups, self.data) for m, d in zip(g.measurements, ds)))
        if self.n_data <= len(self.names):
            raise SceneError(f"identify: {self.n_data} data for {len(self.names)} parameters: need more data "
                             "than parameters")

    # -- setup --------------------------------------------------------------------------
    @property
    def names(self) -> tuple:
        return self.params.names

    @property
    def guess(self) -> np.ndarray:
        return self.params.guess

    def _check(self, i, e):
        if not isinstance(e, Experiment):
            raise SceneError(f"identify: experiment {i}: expected an Experiment, got {e!r}")
        where = f"identify: experiment {i}" + (f" '{e.name}'" if e.name else "")
        try:
            t0 = float(e.t0)
        except (TypeError, ValueError):
            raise SceneError(f"{where}: t0 must be a number, got {e.t0!r}") from None
        if not np.isfinite(t0):
            raise SceneError(f"{where}: t0 must be finite, got {t0}")
        for path, leaf in jax.tree_util.tree_flatten_with_path((e.args, e.prescribed_args))[0]:
            try:
                ok = np.all(np.isfinite(np.asarray(leaf, float)))
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise SceneError(f"{where}: args / prescribed_args{jax.tree_util.keystr(path)} must be finite "
                                 f"numbers, got {leaf!r}")
        if not isinstance(e.state, State):
            raise SceneError(f"{where}: state must be a flexmb.State")
        self.model.check_state(e.state)
        ms = tuple(e.measurements)
        if not ms:
            raise SceneError(f"{where}: no measurements")
        for m in ms:
            if not isinstance(m, Measurement):
                raise SceneError(f"{where}: measurements must be made by flexmb.identify.point, coordinate, ..."
                                 f" got {m!r}")
        labels = [m.label for m in ms]
        if len(set(labels)) != len(labels):
            raise SceneError(f"{where}: measurement labels repeat: {sorted({x for x in labels if labels.count(x) > 1})}")
        for m in ms:
            check_against(self.model, m)
            if m.times[0] < t0:
                raise SceneError(f"{where}: measurement '{m.label}' starts at t = {m.times[0]}, before t0 = {e.t0}")
        if e.args is not None and self.controls is None:
            raise SceneError(f"{where}: args given but the problem has no controls")
        for joint, a in (e.prescribed_args or {}).items():
            replace_prescribed_args(self.model, joint, a)   # names the joint if it has none
        ts = np.unique(np.concatenate([m.times for m in ms]))
        index = tuple(np.searchsorted(ts, m.times) for m in ms)
        key = (tuple((m.kind, m.target, m.options, m.data.shape) for m in ms),
               tuple(ix.tobytes() for ix in index), ts.size, _shapes(e.args), _shapes(e.prescribed_args))
        return key, ms, index, ts, e

    def _group(self, checked):
        groups, keys = [], []
        for i, (key, ms, index, ts, e) in enumerate(checked):
            if key in keys:
                groups[keys.index(key)][1].append(i)
            else:
                keys.append(key)
                groups.append(((ms, index), [i]))
        out = []
        for (ms, index), members in groups:
            es = [checked[i][4] for i in members]
            stack = lambda trees: (None if trees[0] is None else  # noqa: E731
                                   jax.tree.map(lambda *xs: np.stack([np.asarray(x, float) for x in xs]), *trees))
            out.append(_Group(tuple(members), ms, index, np.stack([checked[i][3] for i in members]),
                              np.array([float(e.t0) for e in es]),
                              np.stack([np.asarray(e.state.q) for e in es]), np.stack([np.asarray(e.state.u) for e in es]),
                              stack([e.args for e in es]), stack([e.prescribed_args for e in es])))
        return out

    # -- the residual ---------------------------------------------------------------------
    def model_at(self, x):
        """The model with the fitted parameters set to ``x`` (physical units)."""
        return self.params.model(jnp.asarray(x, self.dtype))

    def _run(self, model, g: _Group, adjoint, q0, u0, t0, ts, args, prescribed):
        for joint, a in (prescribed or {}).items():
            model = replace_prescribed_args(model, joint, a)
        traj = simulate(model, State(q0, u0), ts[-1], t0=t0, ts=ts, controls=self.controls, args=args,
                        adjoint=adjoint, outputs=False, audit=False, throw=False, **self.sim)
        preds = tuple(predict(model, m, traj.q[ix], traj.u[ix], ts[ix], self.controls, args)
                      for m, ix in zip(g.measurements, g.index))
        return preds, traj.ok

    def _outputs(self, x, adjoint):
        # no run-time check of the values set: a non-physical trial point (an optimiser's long
        # step) is masked as failed like a failed solve, not raised from inside the fit
        model, physical = self.params.model_and_ok(jnp.asarray(x, self.dtype))
        out = []
        for g in self.groups:
            run = lambda *a, g=g: self._run(model, g, adjoint, *a)  # noqa: E731
            # (a group of one experiment is not batched: flexmb.perf.vmap_or_call)
            out.append(vmap_or_call(run, (0,) * 6, len(g.members))(
                *(jnp.asarray(v, self.dtype) if v is not None else None for v in (g.q0, g.u0, g.t0, g.ts)),
                jax.tree.map(lambda v: jnp.asarray(v, self.dtype), g.args),
                jax.tree.map(lambda v: jnp.asarray(v, self.dtype), g.prescribed)))
        return [(preds, ok & physical) for preds, ok in out]

    def residual_x(self, x, data=None, adjoint="forward"):
        """The whitened residual ``r [n_data]`` at physical values ``x`` (traceable)."""
        data = self.data if data is None else data
        parts = []
        for g, (preds, ok), ds, ss in zip(self.groups, self._outputs(x, adjoint), data, self.sigma):
            for m, p, d, s in zip(g.measurements, preds, ds, ss):
                r = jax.vmap(lambda p_, d_, s_, m=m: whitened(m, p_, d_, s_))(p, jnp.asarray(d, self.dtype),
                                                                             jnp.asarray(s, self.dtype))
                parts.append(jnp.where(ok.reshape((-1,) + (1,) * (r.ndim - 1)), r, jnp.nan).reshape(-1))
        return jnp.concatenate(parts)

    def residual(self, z, data=None, adjoint="forward"):
        """The whitened residual at the unconstrained variables ``z`` (:mod:`._parameters`)."""
        return self.residual_x(self.params.physical(z), data, adjoint)

    def blocks(self):
        """``(label, experiment index, slice into r)`` of each measurement's residuals."""
        out, start = [], 0
        for g, ds in zip(self.groups, self.data):
            for k, (m, d) in enumerate(zip(g.measurements, ds)):
                n = d[0].size if m.kind != "attitude" else d[0].size // 3
                for j, i in enumerate(g.members):
                    out.append((self.experiments[i].measurements[k].label, i, slice(start + j * n, start + (j + 1) * n)))
                start += n * len(g.members)
        return out

    # -- predictions and synthetic data -------------------------------------------------
    def predict(self, x=None) -> list:
        """The model's predictions of every measurement at ``x`` (default: the guess): one
        ``{label: array}`` per experiment, in the data's layout (attitudes: rotation matrices)."""
        x = self.guess if x is None else np.asarray(x, float)
        if "predict" not in self._programs:   # compiled once per problem
            self._programs["predict"] = jax.jit(lambda x_: self._outputs(x_, "checkpoint"))
        outs = self._programs["predict"](jnp.asarray(x, self.dtype))
        res = [dict() for _ in self.experiments]
        for g, (preds, ok) in zip(self.groups, outs):
            for j, i in enumerate(g.members):
                if not bool(ok[j]):
                    raise SceneError(f"identify: the simulation of experiment {i} failed at these parameter values "
                                     "(or they are not physical)")
                for k, p in enumerate(preds):
                    res[i][self.experiments[i].measurements[k].label] = np.asarray(p[j])
        return res

    def synthetic_data(self, x, seed: int | None = None, noise_scale: float = 1.0):
        """Data as :attr:`data`, predicted at ``x`` with Gaussian noise of each measurement's
        ``sigma`` (times ``noise_scale``) drawn from ``seed`` (None: no noise). Attitudes get a
        small random rotation of standard deviation ``sigma`` per axis."""
        preds = self.predict(x)
        rng = np.random.default_rng(seed)
        data = []
        for g, ss in zip(self.groups, self.sigma):
            gd = []
            for k, (m, s) in enumerate(zip(g.measurements, ss)):
                clean = np.stack([preds[i][self.experiments[i].measurements[k].label] for i in g.members])
                if seed is None:
                    gd.append(clean)
                elif m.kind == "attitude":
                    gd.append(np.einsum("gtij,gtjk->gtik", clean, _rotations(rng.normal(size=s.shape) * s * noise_scale)))
                else:
                    gd.append(clean + rng.normal(size=clean.shape) * s * noise_scale)
            data.append(tuple(gd))
        return tuple(data)

    def checked_data(self, data):
        """``data`` if it has :attr:`data`'s layout and shapes and holds finite numbers, else a
        :class:`SceneError` naming the measurement and experiment."""
        try:
            same = jax.tree_util.tree_structure(data) == jax.tree_util.tree_structure(self.data) and all(
                np.shape(a) == np.shape(b) for a, b in zip(jax.tree.leaves(data), jax.tree.leaves(self.data)))
        except TypeError:
            same = False
        if not same:
            raise SceneError("identify: the data must have the layout and shapes of problem.data "
                             "(one tuple per group of experiments, one [members, T, ...] array per measurement)")
        for g, ds in zip(self.groups, data):
            for k, d in enumerate(ds):
                d = np.asarray(d, float)
                for j, i in enumerate(g.members):
                    if not np.all(np.isfinite(d[j])):
                        raise SceneError(f"identify: measurement '{self.experiments[i].measurements[k].label}' of "
                                         f"experiment {i}: data contain NaN or inf")
        return data

    def with_data(self, data) -> "Problem":
        """This problem with the measurements' data replaced by ``data`` (:attr:`data`'s layout),
        checked again (NaN, shapes)."""
        self.checked_data(data)
        exps = [list(e.measurements) for e in self.experiments]
        for g, ds in zip(self.groups, data):
            for k, d in enumerate(ds):
                for j, i in enumerate(g.members):
                    m = exps[i][k]
                    exps[i][k] = dataclasses.replace(m, data=np.asarray(d[j], float))
        experiments = [dataclasses.replace(e, measurements=tuple(ms)) for e, ms in zip(self.experiments, exps)]
        new = Problem(self.model, self.params.parameters, experiments, controls=self.controls, **self.sim)
        new._programs = self._programs   # the same model and layout: the same programs
        return new


def _rotations(v):
    """Rotation matrices ``exp(skew(v))`` of rotation vectors ``v [..., 3]`` (Rodrigues)."""
    th = np.linalg.norm(v, axis=-1)[..., None, None]
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    safe = np.where(th > 0, th, 1.0)
    return np.eye(3) + np.sin(safe) / safe * K + (1 - np.cos(safe)) / safe**2 * (K @ K)
