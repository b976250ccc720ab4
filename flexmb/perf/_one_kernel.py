"""One XLA:CPU kernel per call (:func:`single_kernel`), and what keeps a function from being one
(:func:`single_kernel_blocker`). Design note: flexmb/perf/README.md."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore

from . import _cpu

#: Primitives XLA:CPU runs through its runtime (LAPACK and other custom calls, callbacks, sort,
#: FFT, random bits, collectives), and (by name prefix and suffix) scatters and callbacks: a
#: loop holding one is never compiled as one kernel (XLA's ``SmallWhileLoopHoistingPass``
#: refuses it), so :func:`single_kernel` leaves such functions as they are.
NOT_IN_ONE_KERNEL = frozenset((
    "sort", "fft", "cholesky", "lu", "lu_pivots_to_permutation", "triangular_solve", "eig",
    "eigh", "qr", "geqrf", "geqp3", "householder_product", "svd", "schur", "hessenberg",
    "tridiagonal", "tridiagonal_solve", "ffi_call", "custom_call", "top_k", "approx_top_k",
    "rng_bit_generator", "rng_uniform", "infeed", "outfeed", "all_gather", "all_to_all", "psum",
    "ppermute", "axis_index"))

#: A ``dot_general`` with more multiply-adds than this may be handed to Eigen, which also
#: keeps a loop from being one kernel.
ONE_KERNEL_MAX_DOT = 4096


def is_traced(*trees) -> bool:
    """Whether any leaf of ``trees`` is a JAX tracer (the call is inside a ``jit``, ``vmap`` or
    derivative)."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(trees))


def is_staged(*trees) -> bool:
    """Whether any leaf of ``trees`` is being staged into a program (a ``jit``, ``scan`` or
    solver loop is tracing it), as opposed to a transformation applied eagerly from Python
    (``jax.jvp(f, ...)`` outside any ``jit``), whose tracers hold concrete values. Looks
    through forward-mode and batching tracers to the value they carry (the attributes
    ``primal`` and ``val``); where those are missing (a JAX version that renamed them) it
    says False, which costs speed, never correctness."""
    for x in jax.tree.leaves(trees):
        while isinstance(x, jax.core.Tracer):
            if type(x).__name__ == "DynamicJaxprTracer":
                return True
            x = getattr(x, "primal", getattr(x, "val", None))
    return False


def _where(eqn) -> str:
    try:
        from jax._src import source_info_util

        return source_info_util.summarize(eqn.source_info)
    except Exception:  # private API moved
        return "source unknown"


def _blocker(jaxpr) -> str | None:
    """The first primitive of ``jaxpr`` (sub-jaxprs included) that keeps it from being one
    XLA:CPU kernel, or None."""
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name in NOT_IN_ONE_KERNEL or name.startswith("scatter") or name.endswith("callback"):
            return f"{name} ({_where(eqn)})"
        if name == "dot_general":
            (lc, _), _ = eqn.params["dimension_numbers"]
            a, b = (v.aval.shape for v in eqn.invars)
            out = eqn.outvars[0].aval.shape
            if int(np.prod(out)) * int(np.prod([a[i] for i in lc])) > ONE_KERNEL_MAX_DOT:
                return f"dot_general of {a} x {b} ({_where(eqn)})"
        for p in eqn.params.values():
            subs = p if isinstance(p, (tuple, list)) else (p,)
            for sub in subs:
                inner = getattr(sub, "jaxpr", sub)
                if isinstance(inner, jcore.Jaxpr):
                    found = _blocker(inner)
                    if found:
                        return found
    return None


def _trace(fun, args):
    """``fun(*args)`` as a closed jaxpr of the array leaves of ``args``, with the leaves, the
    output treedef and a function rebuilding the output from flat values."""
    dyn, static = eqx.partition(args, eqx.is_array)
    leaves, treedef = jax.tree.flatten(dyn)
    out_tree = []

    def flat(*ls):
        o, t = jax.tree.flatten(fun(*eqx.combine(jax.tree.unflatten(treedef, ls), static)))
        out_tree.append(t)
        return o

    closed = jax.make_jaxpr(flat)(*leaves)
    return closed, leaves, lambda outs: jax.tree.unflatten(out_tree[0], outs)


def single_kernel_blocker(fun, *args) -> str | None:
    """Why ``single_kernel(fun)(*args)`` would not be one kernel (a primitive's name, or that
    the XLA defaults are off), or None if it is."""
    if not _cpu.loop_threshold_in_effect():
        return "the XLA:CPU loop threshold is not in effect (flexmb.cpu_defaults() was not called first)"
    when = getattr(fun, "when", None)
    if when is not None and not when(*args):
        return "declined by the function's own condition (single_kernel(when=...))"
    return _blocker(_trace(getattr(fun, "__wrapped__", fun), args)[0].jaxpr)


def _dtypes(avals):
    return sorted({a.dtype for a in avals}, key=str)


def _pack(arrays, avals) -> list:
    """``arrays`` (of ``avals``) raveled into one flat buffer per dtype (dtypes sorted)."""
    return [jnp.concatenate([jnp.ravel(x) for x, a in zip(arrays, avals) if a.dtype == d])
            for d in _dtypes(avals)]


def _unpack(buffers, avals) -> list:
    """Inverse of :func:`_pack`."""
    dtypes = _dtypes(avals)
    offset, out = {d: 0 for d in dtypes}, []
    for a in avals:
        n, o = int(np.prod(a.shape)), offset[a.dtype]
        out.append(buffers[dtypes.index(a.dtype)][o:o + n].reshape(a.shape))
        offset[a.dtype] = o + n
    return out


def single_kernel(fun=None, *, when=None):
    """``fun`` (pytrees of arrays and static values in, arrays out) evaluated as one XLA:CPU
    kernel where it can be.

    XLA:CPU runs a program as a graph of kernels ("thunks"); a call of the order-N dynamics of
    a 32-link chain is ~90 of them, and on more than one core its executor hands ready kernels
    to pool threads, so a warm call costs thread hand-offs more than arithmetic. A ``while``
    loop whose body is small (``xla_cpu_small_while_loop_byte_threshold``, set by
    :func:`flexmb.cpu_defaults`) and holds no runtime call or scatter is instead compiled whole,
    as one kernel. So ``fun`` runs as the body of a one-trip ``while`` loop whose trip count
    XLA cannot see (the counter starts behind an optimisation barrier):

    * traced inputs go through the loop carry, packed into one flat buffer per dtype;
    * concrete arrays (a model closed over by the caller's ``jit``) stay constants of the body;
    * inside the body, inputs and constants pass an optimisation barrier together with the loop
      counter, so that XLA sees nothing as loop-invariant and hoists nothing out of the loop
      (each hoisted piece would be a kernel of its own);
    * the outputs come back in the carry, one flat buffer per dtype.

    The entry computation is then one packing fusion, one broadcast, the loop and the output
    slices used. Where one kernel is not possible (the loop threshold is not set, or ``fun`` holds a
    primitive of :data:`NOT_IN_ONE_KERNEL`, checked on its jaxpr; :func:`single_kernel_blocker`
    says which), ``fun`` is evaluated as it is.

    ``when(*args) -> bool`` (static: it may read shapes and static fields only) limits the
    loop to the calls it accepts; the others evaluate ``fun`` as it is.

    The loop is for a single unbatched primal only. Under ``vmap`` (a ``custom_vmap`` rule)
    ``fun`` itself is vmapped: one kernel for a whole batch runs on one thread, slower per
    state than XLA's threaded kernels (docs/performance.md). ``jax.jvp``,
    ``jax.grad`` and higher derivatives see ``fun`` itself (a ``custom_jvp`` whose rule is
    ``fun``'s jvp), so reverse mode works.
    """
    if fun is None:
        return lambda f: single_kernel(f, when=when)

    def looped(f, args):
        closed, leaves, rebuild = _trace(f, args)
        if _blocker(closed.jaxpr) is not None:
            return rebuild(jax.core.eval_jaxpr(closed.jaxpr, closed.consts, *leaves))
        in_avals = closed.in_avals
        out_avals = [v.aval for v in closed.jaxpr.outvars]

        def body(carry):
            i, packed, _ = carry
            # behind a barrier with the counter, inputs and constants are loop-variant to XLA
            _, xs, cs = jax.lax.optimization_barrier((i, _unpack(packed, in_avals), list(closed.consts)))
            return i + 1, packed, _pack(jax.core.eval_jaxpr(closed.jaxpr, cs, *xs), out_avals)

        i0 = jax.lax.optimization_barrier(jnp.int32(0))
        zeros = [jnp.zeros(v.shape, v.dtype) for v in out_avals]
        carry = (i0, _pack(leaves, in_avals), _pack(zeros, out_avals))
        return rebuild(_unpack(jax.lax.while_loop(lambda c: c[0] < 1, body, carry)[2], out_avals))

    def wrapper(*args):
        if not _cpu.loop_threshold_in_effect() or (when is not None and not when(*args)):
            return fun(*args)
        flat, treedef = jax.tree.flatten(args)
        const = {i: x for i, x in enumerate(flat)
                 if eqx.is_array(x) and not is_traced(x)}

        def with_consts(*dyn):
            it = iter(dyn)
            return fun(*jax.tree.unflatten(treedef, [const[i] if i in const else next(it)
                                                     for i in range(len(flat))]))

        @eqx.filter_custom_jvp
        def call(*dyn):
            arrays, static = eqx.partition(dyn, eqx.is_array)

            @jax.custom_batching.custom_vmap
            def primal(arrays):
                return looped(with_consts, eqx.combine(arrays, static))

            @primal.def_vmap
            def _batched(axis_size, in_batched, arrays):
                # a batch is not one kernel: vmap of ``fun`` itself keeps XLA's threaded kernels
                axes = jax.tree.map(lambda b: 0 if b else None, in_batched[0])
                out = jax.vmap(lambda a: with_consts(*eqx.combine(a, static)), in_axes=(axes,))(arrays)
                return out, jax.tree.map(lambda _: True, out)

            return primal(arrays)

        @call.def_jvp
        def _jvp(primals, tangents):
            return eqx.filter_jvp(with_consts, primals, tangents)

        return call(*(x for i, x in enumerate(flat) if i not in const))

    wrapper.__wrapped__, wrapper.when = fun, when
    return wrapper
