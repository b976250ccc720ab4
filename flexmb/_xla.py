"""Two XLA:CPU settings flexmb depends on for its speed, applied at import.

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

XLA reads ``XLA_FLAGS`` once, when JAX first creates its CPU backend, so the settings take
effect only if flexmb is imported before the first JAX computation (``import jax`` and
``jax.config.update`` are fine; creating an array is not). If the backend already exists a
warning says so. Each is skipped when ``XLA_FLAGS`` already mentions its option (yours wins;
for the second, any ``xla_backend_extra_options`` of yours), and both when the environment
variable ``FLEXMB_XLA_DEFAULTS=0`` is set.
"""

from __future__ import annotations

import os
import warnings

#: (option that, when already in ``XLA_FLAGS``, leaves the user's setting alone; flag appended)
DEFAULTS = (
    ("xla_cpu_experimental_ynn_fusion_type", "--xla_cpu_experimental_ynn_fusion_type=-reduce"),
    ("xla_backend_extra_options",
     "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"),
)
FLAGS = tuple(flag for _, flag in DEFAULTS)


def apply_xla_defaults() -> bool:
    """Append each flag of :data:`DEFAULTS` to ``XLA_FLAGS`` unless opted out or set by the user;
    True if all are (or will be) in effect in some form."""
    if os.environ.get("FLEXMB_XLA_DEFAULTS", "1") == "0":
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    missing = [flag for option, flag in DEFAULTS if option not in flags]
    if not missing:
        return True
    try:
        from jax._src import xla_bridge

        initialised = xla_bridge.backends_are_initialized()
    except Exception:  # private API moved: assume not initialised
        initialised = False
    if initialised:
        warnings.warn(
            "flexmb was imported after JAX created its backends, so the XLA:CPU options "
            f"{' '.join(missing)} are not applied and CPU runs are up to ~2x slower; import "
            "flexmb before the first JAX computation, or set XLA_FLAGS yourself "
            "(FLEXMB_XLA_DEFAULTS=0 silences this)", stacklevel=3)
        return False
    os.environ["XLA_FLAGS"] = " ".join([flags] + missing).strip()
    return True
