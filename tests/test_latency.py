"""Latency: no hidden recompiles at the public entry points, and JAX's persistent compilation
cache (``fm.compile_cache``) is hit by a second process (docs/performance.md, "Compile time")."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.monitoring
import numpy as np
import pytest

import flexmb as fm
from flexmb import scenes
from helpers import count_compiles



@pytest.fixture(scope="module")
def chain():
    return fm.compile_scene(scenes.chain(3, damping=0.1))


def test_compile_counter_counts(chain):
    """The counter itself: a new jitted function compiles once, and again for a new shape."""
    f = jax.jit(lambda x: x * 2.0 + 1.0)
    with count_compiles() as n:
        f(np.ones(3))
        f(np.ones(3) * 2)
        f(np.ones(4))
    assert n[0] == 2


def test_forward_dynamics_new_values_do_not_recompile(chain):
    st = chain.state(q={"hinge0": {"angle": 0.3}})
    d0 = fm.forward_dynamics(chain, st, 0.1)  # warm
    fm.energy(chain, st, 0.1)
    heavier = fm.replace_body_param(chain, "mass", "link1", 2.5)
    with count_compiles() as n:
        d1 = fm.forward_dynamics(chain, st, 0.2)          # a new Python-float time
        d2 = fm.forward_dynamics(heavier, st, 0.3)        # a new parameter value
        d3 = fm.forward_dynamics(chain, chain.state(q={"hinge1": {"angle": -0.2}}), 0.4)  # a new state
        fm.energy(heavier, st, 0.5)
    assert n[0] == 0
    assert not np.allclose(d2.udot, d1.udot) and not np.allclose(d3.udot, d0.udot)


def test_simulate_new_values_do_not_recompile(chain):
    st = chain.state(q={"hinge0": {"angle": 0.3}})
    fm.simulate(chain, st, 0.5, n_save=11, rtol=1e-7, atol=1e-9)  # warm
    heavier = fm.replace_body_param(chain, "mass", "link1", 2.5)
    with count_compiles() as n:
        a = fm.simulate(heavier, st, 0.4, n_save=11, rtol=1e-7, atol=1e-9)        # parameter, t1
        b = fm.simulate(chain, st, 0.5, t0=0.1, n_save=11, rtol=1e-6, atol=1e-8)  # t0, tolerances
        c = fm.simulate(chain, st, 0.5, n_save=14, rtol=1e-7, atol=1e-9)          # n_save in its bucket
    assert n[0] == 0
    assert a.q.shape == (11, 3) and c.q.shape == (14, 3) and c.ts[-1] == 0.5 and b.ts[0] == 0.1
    # a count beyond the bucket compiles again (the bucket is the next power of two)
    assert fm._simulate.save_bucket(14) == fm._simulate.save_bucket(11) == 16
    assert fm._simulate.save_bucket(17) == 32


def test_simulate_bucket_gives_the_same_trajectory(chain):
    """The padded saved times change nothing: 11 and 14 saved times of one run agree where
    they coincide (t = 0 and the end), and a count of exactly the bucket size matches too."""
    st = chain.state(q={"hinge0": {"angle": 0.3}})
    a = fm.simulate(chain, st, 0.5, n_save=11, rtol=1e-10, atol=1e-12)
    b = fm.simulate(chain, st, 0.5, n_save=16, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(a.q[-1], b.q[-1], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(a.q[0], b.q[0])
    assert np.all(np.isfinite(a.energy_residual)) and a.energy_residual.shape == (11,)


CHILD = textwrap.dedent("""
    import json, sys, time
    import jax
    jax.config.update("jax_enable_x64", True)
    import flexmb as fm
    fm.compile_cache(sys.argv[1])
    fm.cpu_defaults()
    from flexmb import scenes
    events = {}
    jax.monitoring.register_event_listener(lambda name, **kw: events.__setitem__(name, events.get(name, 0) + 1))
    model = fm.compile_scene(scenes.chain(2))
    t0 = time.perf_counter()
    tr = fm.simulate(model, model.state(q={"hinge0": {"angle": 0.3}}), 0.2, n_save=3)
    fm.forward_dynamics(model, model.state())
    print(json.dumps({"hits": events.get("/jax/compilation_cache/cache_hits", 0),
                      "misses": events.get("/jax/compilation_cache/cache_misses", 0),
                      "seconds": time.perf_counter() - t0, "q": [float(x) for x in tr.q[-1]]}))
""")


def test_second_process_hits_the_compile_cache(tmp_path):
    """A second process loads every program of ``simulate`` and ``forward_dynamics`` from the
    persistent cache the first one wrote (none holds a host callback), with the same result."""
    env = dict(os.environ)
    runs = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", CHILD, str(tmp_path / "cache")], capture_output=True,
                             text=True, env=env, timeout=900)
        assert out.returncode == 0, out.stderr[-2000:]
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    first, second = runs
    assert first["misses"] > 0 and first["hits"] == 0
    assert second["misses"] == 0 and second["hits"] == first["misses"]
    assert second["q"] == first["q"]


def _sub_jaxprs(jaxpr):
    """Every (equation, sub-jaxpr) pair below ``jaxpr``, nested ones included."""
    for eqn in jaxpr.eqns:
        for v in eqn.params.values():
            for sub in v if isinstance(v, (tuple, list)) else (v,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    yield eqn, inner
                    yield from _sub_jaxprs(inner)


def test_simulate_traces_the_dynamics_once(chain):
    """Diffrax evaluates the vector field in several places (its first stage, the step, a shape
    check) and the outputs use the dynamics at the saved times: every use is a call of one
    traced program, not a fresh trace of the order-N sweep (tracing is seconds of a first
    result, docs/performance.md, "Compile time"); the outputs are a ``lax.map``, whose body
    holds the same program."""
    st = chain.state()
    jaxpr = jax.make_jaxpr(lambda m, s: fm.simulate(m, s, 0.1, n_save=3).udot)(chain, st).jaxpr
    uses = [inner for eqn, inner in _sub_jaxprs(jaxpr)
            if eqn.primitive.name in ("jit", "pjit") and eqn.params.get("name") == "_unchecked_jit"]
    assert len(uses) >= 2  # the solver's step and the outputs at least
    assert len({id(j) for j in uses}) == 1, "the dynamics was traced more than once"
