"""XLA:CPU settings flexmb's speed depends on, applied by one explicit call, :func:`cpu_defaults`.

Importing flexmb changes no global JAX or XLA state. :func:`cpu_defaults` (called by the command
line, the experiments and the notebooks, and by users before their first computation) sets:

* ``--xla_cpu_experimental_ynn_fusion_type=-reduce`` in ``XLA_FLAGS``: the per-body products
  (:mod:`flexmb.core._linalg`) are broadcast-multiply-reduce, which recent XLA:CPU hands to
  YNNPACK ("ynn fusions"), slow for blocks this small; only reductions are taken from it.
* ``--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000`` in
  ``XLA_FLAGS``: XLA:CPU runs a ``while`` loop (a level scan) kernel by kernel unless its body
  moves fewer bytes per iteration than this threshold; then the whole loop is one kernel. It is
  also what makes one kernel per call possible (:func:`flexmb.perf.single_kernel`).
* ``jax_cpu_enable_async_dispatch = False``: a CPU call runs in the caller's thread instead of
  being handed to a worker thread and waited for; a simulator's calls each feed the next, so
  queueing gains nothing.

What each setting is worth is measured in docs/performance.md ("XLA:CPU settings"). XLA reads
``XLA_FLAGS`` (and JAX the dispatch option) once, when JAX creates its CPU backend: call
:func:`cpu_defaults` before the first JAX computation (``import jax`` and ``jax.config.update``
are fine; creating an array is not). Called too late it changes nothing and warns. A flag whose
option is already in ``XLA_FLAGS`` is left as the user set it, and so is the dispatch mode if
the environment sets ``JAX_CPU_ENABLE_ASYNC_DISPATCH``.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import warnings

import jax

#: (option that, when already in ``XLA_FLAGS``, leaves the user's setting alone; flag appended)
DEFAULTS = (
    ("xla_cpu_experimental_ynn_fusion_type", "--xla_cpu_experimental_ynn_fusion_type=-reduce"),
    ("xla_backend_extra_options",
     "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"),
)
FLAGS = tuple(flag for _, flag in DEFAULTS)
LOOP_THRESHOLD = "xla_cpu_small_while_loop_byte_threshold"
HOST_DEVICES = "xla_force_host_platform_device_count"


@dataclasses.dataclass(frozen=True)
class CpuSettings:
    """What is in effect: each flexmb option's presence in ``XLA_FLAGS``, the dispatch mode, and
    whether one kernel per call is possible (the loop threshold is set)."""

    ynn_reduce_off: bool
    loop_threshold: bool
    sync_dispatch: bool


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge  # private: JAX offers no public query

        return xla_bridge.backends_are_initialized()
    except Exception:  # API moved: assume not started
        return False


def loop_threshold_in_effect() -> bool:
    """Whether small ``while`` loops are compiled whole (:data:`LOOP_THRESHOLD` in ``XLA_FLAGS``)."""
    return LOOP_THRESHOLD in os.environ.get("XLA_FLAGS", "")


def cpu_settings() -> CpuSettings:
    """The XLA:CPU settings as they stand (``XLA_FLAGS`` and JAX's dispatch option)."""
    flags = os.environ.get("XLA_FLAGS", "")
    return CpuSettings(ynn_reduce_off=FLAGS[0] in flags, loop_threshold=loop_threshold_in_effect(),
                       sync_dispatch=not jax.config.values.get("jax_cpu_enable_async_dispatch", True))


def cpu_defaults(*, sync_dispatch: bool = True, devices: int | None = None) -> CpuSettings:
    """Apply flexmb's XLA:CPU settings (module docstring) before JAX creates its CPU backend and
    return what is then in effect. ``sync_dispatch=False`` keeps JAX's asynchronous dispatch.
    ``devices``: split the CPU into this many XLA devices
    (``--xla_force_host_platform_device_count``), e.g. one per core: :func:`flexmb.montecarlo.run`
    shards its chunks over them, one solve per core at a time (docs/montecarlo.md §5); other
    computations run on the first. Idempotent; called after the backend exists it changes
    nothing and warns."""
    flags = os.environ.get("XLA_FLAGS", "")
    missing = [flag for option, flag in DEFAULTS if option not in flags]
    if devices is not None:
        if isinstance(devices, bool) or not isinstance(devices, int) or devices < 1:
            raise ValueError(f"cpu_defaults: argument 'devices' must be an integer >= 1, got {devices!r}")
        if HOST_DEVICES not in flags:
            missing.append(f"--{HOST_DEVICES}={devices}")
    set_dispatch = sync_dispatch and "JAX_CPU_ENABLE_ASYNC_DISPATCH" not in os.environ
    if _backend_started():
        if missing:
            warnings.warn(
                "flexmb.cpu_defaults() came after JAX created its CPU backend, so the XLA:CPU "
                f"options {' '.join(missing)} are not in effect and CPU runs are slower "
                "(docs/performance.md); call it before the first JAX computation", stacklevel=2)
        return cpu_settings()
    if missing:
        os.environ["XLA_FLAGS"] = " ".join([flags] + missing).strip()
    if set_dispatch:
        jax.config.update("jax_cpu_enable_async_dispatch", False)
    return cpu_settings()


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, else ``platform.processor()``): what every
    timing is quoted with."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
