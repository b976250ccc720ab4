"""Comparisons and builders the test files share."""

import contextlib

import jax
import jax.monitoring
import jax.numpy as jnp
import numpy as np

import flexmb as fm


def rel_err(a, b):
    """Largest absolute difference relative to the largest entry of the reference ``b``."""
    a, b = np.asarray(a), np.asarray(b)
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


def random_loads(model, seed):
    """Random joint efforts, point forces and body torques for a compiled model."""
    rng = np.random.default_rng(seed + 100)
    return fm.Loads(
        effort=jnp.asarray(rng.normal(size=model.nv)),
        point_force=jnp.asarray(rng.normal(size=(len(model.point_names), 3))),
        body_torque=jnp.asarray(rng.normal(size=(model.n_bodies, 3))),
    )


BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"  # one event per XLA compile
CACHE_HIT = "/jax/compilation_cache/cache_hits"   # a program loaded from the persistent cache instead


class _Compiles:
    n = 0
    active = False


def _listener(event, duration, **kwargs):
    if event == BACKEND_COMPILE and _Compiles.active:
        _Compiles.n += 1


def _hit_listener(event, **kwargs):
    if event == CACHE_HIT and _Compiles.active:   # the test run's shared cache (conftest): a build all the same
        _Compiles.n += 1


jax.monitoring.register_event_duration_secs_listener(_listener)
jax.monitoring.register_event_listener(_hit_listener)


@contextlib.contextmanager
def count_compiles():
    """Counts XLA compiles inside the block (``box[0]`` afterwards), a program loaded from the
    persistent compilation cache included (it was built, not reused from memory)."""
    box = [0]
    _Compiles.n, _Compiles.active = 0, True
    try:
        yield box
    finally:
        _Compiles.active = False
        box[0] = _Compiles.n


def bisect_root(f, a, b, n=200):
    """A root of ``f`` in ``[a, b]`` (a sign change there) by ``n`` bisections."""
    fa = f(a)
    for _ in range(n):
        m = 0.5 * (a + b)
        if fa * f(m) <= 0:
            b = m
        else:
            a, fa = m, f(m)
    return 0.5 * (a + b)
