"""Three XLA:CPU settings flexmb depends on for its speed, applied at import, and one kernel
per call (:func:`single_kernel`).

* ``--xla_cpu_experimental_ynn_fusion_type=-reduce``. The per-body products
  (:mod:`flexmb._linalg`) are written as broadcast-multiply-reduce so that XLA fuses them with
  the elementwise work around them. Recent XLA:CPU hands such reductions to YNNPACK ("ynn
  fusions"), which is slow for blocks this small: warm order-N forward dynamics of the 32-link
  chain (2-core CPU, float64, one process each) took 378 us per state in a vmapped batch of
  1024 with them and 175 us without (single calls 397 vs 358 us). Only reductions are taken
  from YNNPACK; its other fusions stay on.
* ``--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000``. XLA:CPU
  runs a program as a sequence of kernels ("thunks"), and a ``while`` loop (a level scan) step by
  step, kernel by kernel, unless its body moves fewer bytes per iteration than this threshold:
  then the whole loop is emitted as one kernel. A level step of the elimination moves more than
  the default, so every step of it paid a few kernel launches. With every loop compiled whole,
  back-to-back warm calls (2-core CPU, float64, one process each, ``default`` -> ``set``, time
  per call) took 121 -> 109 us on the 32-link chain, 533 -> 265 us at 256 links and
  1903 -> 977 us at 1024; compile times were unchanged (1.3-1.7 s). Rolled and unrolled level
  scans then run equally fast, so flexmb no longer unrolls them.

* ``jax_cpu_enable_async_dispatch = False`` (a JAX option). With asynchronous dispatch a jitted
  call on the CPU is handed to a worker thread and the caller waits for it: on a 2-core
  machine a warm single call of the 32-link chain's forward dynamics took 234 us, of which
  most was that hand-off; run inline in the caller's thread it took 101-118 us, and 61-64 us
  as one kernel (:func:`single_kernel`, used by :func:`flexmb.forward_dynamics`). Python
  then waits for each computation instead of queueing the next one, which costs nothing in a
  simulator whose calls each feed the next. Skipped if the environment sets
  ``JAX_CPU_ENABLE_ASYNC_DISPATCH`` (yours wins; ``jax.config.update`` before the first
  computation also overrides it).

XLA reads ``XLA_FLAGS`` (and JAX the dispatch option) once, when JAX first creates its CPU
backend, so the settings take effect only if flexmb is imported before the first JAX
computation (``import jax`` and ``jax.config.update`` are fine; creating an array is not). If
the backend already exists a warning says so. Each flag is skipped when ``XLA_FLAGS`` already
mentions its option (yours wins; for the second, any ``xla_backend_extra_options`` of yours),
and all three when the environment variable ``FLEXMB_XLA_DEFAULTS=0`` is set (which also
turns :func:`single_kernel` off: without the loop threshold it would not be one kernel).
"""

from __future__ import annotations

import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np

#: (option that, when already in ``XLA_FLAGS``, leaves the user's setting alone; flag appended)
DEFAULTS = (
    ("xla_cpu_experimental_ynn_fusion_type", "--xla_cpu_experimental_ynn_fusion_type=-reduce"),
    ("xla_backend_extra_options",
     "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"),
)
FLAGS = tuple(flag for _, flag in DEFAULTS)


def apply_xla_defaults() -> bool:
    """Append each flag of :data:`DEFAULTS` to ``XLA_FLAGS`` and turn asynchronous CPU dispatch
    off, unless opted out or set by the user; True if all are (or will be) in effect in some
    form. Also decides whether :func:`single_kernel` is on (the loop threshold is in effect)."""
    global _ONE_KERNEL
    if os.environ.get("FLEXMB_XLA_DEFAULTS", "1") == "0":
        _ONE_KERNEL = False
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    missing = [flag for option, flag in DEFAULTS if option not in flags]
    sync = "JAX_CPU_ENABLE_ASYNC_DISPATCH" not in os.environ
    _ONE_KERNEL = _THRESHOLD in flags or any(_THRESHOLD in flag for flag in missing)
    if not missing and not sync:
        return True
    try:
        from jax._src import xla_bridge

        initialised = xla_bridge.backends_are_initialized()
    except Exception:  # private API moved: assume not initialised
        initialised = False
    if initialised:
        if not missing:  # only the dispatch mode, which JAX has fixed by now
            return True
        _ONE_KERNEL = _THRESHOLD in flags
        warnings.warn(
            "flexmb was imported after JAX created its backends, so the XLA:CPU options "
            f"{' '.join(missing)} are not applied and CPU runs are up to ~2x slower; import "
            "flexmb before the first JAX computation, or set XLA_FLAGS yourself "
            "(FLEXMB_XLA_DEFAULTS=0 silences this)", stacklevel=3)
        return False
    if missing:
        os.environ["XLA_FLAGS"] = " ".join([flags] + missing).strip()
    if sync:
        jax.config.update("jax_cpu_enable_async_dispatch", False)
    return True


_THRESHOLD = "xla_cpu_small_while_loop_byte_threshold"

#: whether :func:`single_kernel` compiles functions as one kernel (set by
#: :func:`apply_xla_defaults`: the while-loop threshold is in effect)
_ONE_KERNEL = False


# ---------------------------------------------------------------------------------------------
# one kernel per call
# ---------------------------------------------------------------------------------------------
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


def _where(eqn) -> str:
    try:
        from jax._src import source_info_util

        return source_info_util.summarize(eqn.source_info)
    except Exception:  # private API moved
        return "source unknown"


def _blocker(jaxpr) -> str | None:
    """The first primitive of ``jaxpr`` (sub-jaxprs included) that keeps it from being one
    XLA:CPU kernel, or None."""
    from jax.extend import core as jcore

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
    import equinox as eqx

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
    if not _ONE_KERNEL:
        return "the flexmb XLA defaults are off (FLEXMB_XLA_DEFAULTS=0)"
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
    :func:`apply_xla_defaults`) and holds no runtime call or scatter is instead compiled whole,
    as one kernel. So ``fun`` runs as the body of a one-trip ``while`` loop whose trip count
    XLA cannot see (the counter starts behind an optimisation barrier):

    * traced inputs go through the loop carry, packed into one flat buffer per dtype;
    * concrete arrays (a model closed over by the caller's ``jit``) stay constants of the body;
    * inside the body, inputs and constants pass an optimisation barrier together with the loop
      counter, so that XLA sees nothing as loop-invariant and hoists nothing out of the loop
      (each hoisted piece would be a kernel of its own);
    * the outputs come back in the carry, one flat buffer per dtype.

    The entry computation is then one packing fusion, one broadcast, the loop and the output
    slices used. Where one kernel is not possible (the XLA defaults are off, or ``fun`` holds a
    primitive of :data:`NOT_IN_ONE_KERNEL`, checked on its jaxpr; :func:`single_kernel_blocker`
    says which), ``fun`` is evaluated as it is.

    ``when(*args) -> bool`` (static: it may read shapes and static fields only) limits the
    loop to the calls it accepts; the others evaluate ``fun`` as it is.

    The loop is for a single unbatched primal only. Under ``vmap`` (a ``custom_vmap`` rule)
    ``fun`` itself is vmapped: one kernel for a whole batch runs on one thread and measured
    twice as slow per state (32-link chain, batches of 1024) as XLA's kernels. ``jax.jvp``,
    ``jax.grad`` and higher derivatives see ``fun`` itself (a ``custom_jvp`` whose rule is
    ``fun``'s jvp), so reverse mode works.
    """
    import equinox as eqx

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
        if not _ONE_KERNEL or (when is not None and not when(*args)):
            return fun(*args)
        flat, treedef = jax.tree.flatten(args)
        const = {i: x for i, x in enumerate(flat)
                 if eqx.is_array(x) and not isinstance(x, jax.core.Tracer)}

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
