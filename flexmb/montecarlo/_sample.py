"""One dispersed sample: what a sampler returns, and how it becomes a model, a state and the
controls' ``args`` (docs/montecarlo.md §1).

A sampler is a function ``sample(key) -> Sample`` of a JAX PRNG key. :func:`flexmb.montecarlo.run`
calls it with ``key = fold_in(key(seed), i)`` for sample ``i``, so a sample's draw depends on
its id and the seed alone, never on the chunk it runs in or the device that runs it.

Dispersed model parameters are given by the same names as in identification
(:func:`flexmb.identify.frequency`, :func:`~flexmb.identify.mass`,
:func:`~flexmb.identify.joint_stiffness`...), in physical units, and set with
:class:`flexmb.identify.ParameterSet`: e.g. a modal frequency moves one clamped mode and keeps
its damping ratio. A draw outside a parameter's physical set (a negative mass, a damping ratio
out of its bounds) is not simulated: the sample is kept with status ``INVALID_DRAW``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..identify import Parameter, ParameterSet
from ..model import State
from ..scene import SceneError


@dataclasses.dataclass(frozen=True, eq=False)
class Sample:
    """What a sampler returns for one key.

    Args:
        state: the initial :class:`flexmb.State` of this sample.
        parameters: ``{Parameter: value}`` dispersed model parameters in physical units, keyed
            by :mod:`flexmb.identify`'s constructors (``frequency("beam", 0)``, ``mass("tip")``...);
            the others keep the model's values.
        args: the ``args`` of ``controls(t, state, args)`` (control gains, torque amplitudes...).
        record: ``{name: array}`` other draws to keep with the results (e.g. an initial-angle
            error); scalar ones enter the sensitivities.

    The recorded inputs of a sample are its parameters (by :attr:`Parameter.name`), the scalar
    leaves of ``args`` (as ``args.<path>``) and ``record``.
    """

    state: State
    parameters: dict | None = None
    args: Any = None
    record: dict | None = None


def _args_inputs(args) -> dict:
    """The scalar leaves of ``args`` as ``{"args.<path>": value}``."""
    if args is None:
        return {}
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(args)[0]:
        if jnp.ndim(leaf) == 0:
            name = "args" + "".join(_key_name(k) for k in path)
            out[name] = jnp.asarray(leaf)
    return out


def _key_name(k) -> str:
    if isinstance(k, jax.tree_util.DictKey):
        return f".{k.key}"
    if isinstance(k, jax.tree_util.GetAttrKey):
        return f".{k.name}"
    if isinstance(k, jax.tree_util.SequenceKey):
        return f"[{k.idx}]"
    return f".{k}"


class Sampler:
    """A user's ``sample(key) -> Sample`` checked against the model, and applied: the model,
    state, args and recorded inputs of one key, and whether its draw is valid (traceable)."""

    def __init__(self, model, sample):
        if not callable(sample):
            raise SceneError(f"montecarlo: 'sample' must be a function key -> Sample, got {sample!r}")
        self.model, self.fn = model, sample
        self._sets = {}
        #: ``((name, lower, upper), ...)`` of the dispersed parameters, set by each call (at trace time)
        self.bounds = ()

    def _parameter_set(self, params: tuple) -> ParameterSet:
        key = tuple(p.name for p in params)
        if key not in self._sets:
            with jax.ensure_compile_time_eval():  # the modes of the concrete model, also when traced
                self._sets[key] = ParameterSet(self.model, params)
        return self._sets[key]

    def __call__(self, key):
        """``(model, state, args, inputs, valid, bad)``: ``bad [P]`` flags each dispersed
        parameter outside its physical set (``valid = not any(bad)``)."""
        s = self.fn(key)
        if not isinstance(s, Sample):
            raise SceneError(f"montecarlo: the sampler must return a flexmb.montecarlo.Sample, got {type(s).__name__}")
        if not isinstance(s.state, State):
            raise SceneError(f"montecarlo: Sample.state must be a flexmb.State, got {type(s.state).__name__}")
        params = dict(s.parameters or {})
        for p in params:
            if not isinstance(p, Parameter):
                raise SceneError(f"montecarlo: Sample.parameters keys must be flexmb.identify parameters "
                                 f"(frequency('beam', 0), mass('tip'), ...), got {p!r}")
        inputs = {}
        self.bounds = ()
        model, bad = self.model, jnp.zeros((0,), bool)
        if params:
            pset = self._parameter_set(tuple(params))
            self.bounds = tuple((p.name, p.lower, p.upper) for p in pset.parameters)
            x = []
            for p, v in zip(pset.parameters, params.values()):
                v = jnp.asarray(v, s.state.u.dtype)
                if v.shape != ():
                    raise SceneError(f"montecarlo: parameter '{p.name}' must be drawn as a scalar, got shape {v.shape}")
                x.append(v)
                inputs[p.name] = v
            x = jnp.stack(x)
            lo = jnp.array([-np.inf if p.lower is None else p.lower for p in pset.parameters], x.dtype)
            hi = jnp.array([np.inf if p.upper is None else p.upper for p in pset.parameters], x.dtype)
            bad = ~(jnp.isfinite(x) & (x > lo) & (x < hi))
            # an invalid draw is replaced by the model's value (so the solve stays finite) and flagged
            x = jnp.where(bad, jnp.asarray(pset.guess, x.dtype), x)
            model = pset.model(x)
        for name, v in _args_inputs(s.args).items():
            inputs[name] = v
        for name, v in (s.record or {}).items():
            if not isinstance(name, str) or name in inputs or name == "bound":
                raise SceneError(f"montecarlo: Sample.record name {name!r} must be a new string "
                                 f"(taken: {sorted(inputs) + ['bound']})")
            inputs[name] = jnp.asarray(v)
        return model, s.state, s.args, inputs, bad
