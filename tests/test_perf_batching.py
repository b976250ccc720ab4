"""Batches evaluated in chunks (flexmb/perf/_batching.py): the same values as state-by-state calls."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb import scenes
from flexmb.model import Run
from flexmb.perf import _batching


def test_chunked_equals_vmap_with_padding_unbatched_and_nested():
    def fun(a):
        x, y, tag = a
        assert tag == "static"
        return {"o": jnp.sin(x) * y, "s": jnp.sum(x) * y}

    g = _batching.chunked(fun, 8)
    x = jnp.asarray(np.random.default_rng(0).normal(size=(37, 3)))  # 5 chunks, the last padded
    ys = jnp.linspace(0.5, 2.0, 37)
    want = {"o": jnp.sin(x) * ys[:, None], "s": jnp.sum(x, -1) * ys}
    got = jax.jit(jax.vmap(lambda x, y: g((x, y, "static"))))(x, ys)
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(a, b), got, want)
    # one argument unbatched, and a second vmap outside
    got = jax.vmap(lambda x: g((x, jnp.asarray(2.0), "static")))(x)
    np.testing.assert_array_equal(got["o"], jnp.sin(x) * 2.0)
    got = jax.vmap(jax.vmap(lambda x, y: g((x, y, "static")), in_axes=(0, None)), in_axes=(None, 0))(x, ys[:3])
    np.testing.assert_array_equal(got["o"], jnp.sin(x)[None] * ys[:3, None, None])
    # the chunks really are mapped: a scan of 5 chunks in the batched program
    jaxpr = str(jax.make_jaxpr(jax.vmap(lambda x, y: g((x, y, "static"))))(x, ys))
    assert "length=5" in jaxpr


def _fake(S, n, runs):
    """A stand-in model with ``S`` one-lane slots in ``runs`` and ``n`` modes."""
    tree = SimpleNamespace(S=S, W=1, runs=runs)
    return SimpleNamespace(topo=SimpleNamespace(tree=tree, flex=SimpleNamespace(n_modes=n)))


def test_chunk_size_follows_the_model():
    """The chunks measured best (module docstring): rigid scenes in small chunks (64 states of
    8 slots, 16 of 32, 4 of 128), flexible ones in large chunks, their flexible slots weighing
    by their width squared."""
    def topo(S, n=0):
        return _fake(S, n, (Run(0, S, 6 + n, 6 + n, 1),))

    assert _batching.chunk_size(fm.compile_scene(scenes.chain(32))) == 16
    assert _batching.chunk_size(topo(8)) == 64
    assert _batching.chunk_size(topo(128)) == 4
    assert _batching.chunk_size(topo(144)) == _batching.MIN_CHUNK
    assert _batching.chunk_size(topo(32, 6)) == 64
    assert _batching.chunk_size(topo(4096, 6)) == _batching.MIN_CHUNK
    assert _batching.chunk_size(topo(1, 1)) == _batching.MAX_CHUNK
    # only the runs of steps with flexible bodies are wide: a rigid chain with one beam
    mixed = _fake(32, 6, (Run(0, 1, 12, 12, 1), Run(1, 2, 6, 12, 1), Run(2, 32, 6, 6, 1)))
    assert _batching.chunk_size(mixed) == 128


def test_batched_dynamics_in_chunks_match_single_calls(monkeypatch):
    """A vmapped batch of forward dynamics over states and a model parameter, evaluated in
    chunks of MIN_CHUNK (ten chunks of 4, the last padded), equals the state-by-state calls;
    and its derivative under vmap (which is not chunked) still works."""
    monkeypatch.setattr(_batching, "RIGID_SLOT_STATES", 1)  # every model: chunks of MIN_CHUNK
    model = fm.compile_scene(scenes.random_tree(5, seed=3, topology="random"))
    B = 37
    states = [scenes.random_state(model, s) for s in range(B)]
    S = jax.tree.map(lambda *a: jnp.stack(a), *states)
    masses = jnp.linspace(0.5, 1.5, B)

    def acc(st, m):
        return fm.forward_dynamics(fm.replace_body_param(model, "mass", "b1", m), st)

    batched = jax.jit(jax.vmap(acc))
    jaxpr = str(jax.make_jaxpr(jax.vmap(acc))(S, masses))
    assert f"length={-(-B // _batching.MIN_CHUNK)}" in jaxpr
    d = batched(S, masses)
    for i in (0, 17, B - 1):
        one = acc(states[i], masses[i])
        for f in ("udot", "reaction_force", "reaction_torque"):
            np.testing.assert_allclose(getattr(d, f)[i], getattr(one, f), rtol=1e-12, atol=1e-12)
    g = jax.vmap(jax.grad(lambda m, st: jnp.sum(acc(st, m).udot ** 2)))(masses[:3], jax.tree.map(lambda a: a[:3], S))
    g0 = jax.grad(lambda m: jnp.sum(acc(states[0], m).udot ** 2))(masses[0])
    np.testing.assert_allclose(g[0], g0, rtol=1e-12)


def test_vmap_or_call_is_vmap_for_a_batch_of_one():
    """A batch of one runs the function unbatched and gives ``vmap``'s numbers and shapes (a
    solve-like ``while_loop`` and a broadcast argument); larger batches are ``vmap``."""
    def f(x, c):
        return jax.lax.while_loop(lambda s: s[1] < 5, lambda s: (s[0] * c + jnp.sin(s[0]), s[1] + 1), (x, 0))[0], c

    x = jnp.array([[0.3, -0.2]])
    c = jnp.float64(1.1) if jax.config.jax_enable_x64 else jnp.float32(1.1)
    for size, xs in ((1, x), (3, jnp.concatenate([x, 2 * x, 3 * x]))):
        got = _batching.vmap_or_call(f, (0, None), size)(xs, c)
        want = jax.vmap(f, in_axes=(0, None))(xs, c)
        assert jax.tree.structure(got) == jax.tree.structure(want)
        for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            assert g.shape == w.shape
            np.testing.assert_allclose(g, w, rtol=1e-6)
    # the batch of one has no batching in its program: the while loop's operands are unbatched
    jaxpr = jax.make_jaxpr(_batching.vmap_or_call(f, (0, None), 1))(x, c)
    loop = next(e for e in jaxpr.jaxpr.eqns if e.primitive.name == "while")
    assert loop.invars[-2].aval.shape == (2,)
    with pytest.raises(ValueError, match="in_axes must be 0 or None"):
        _batching.vmap_or_call(f, (1, None), 1)
