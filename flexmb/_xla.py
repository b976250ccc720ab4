"""One XLA:CPU setting flexmb depends on for its batched speed, applied at import.

The per-body products (:mod:`flexmb._linalg`) are written as broadcast-multiply-reduce so that
XLA fuses them with the elementwise work around them. Recent XLA:CPU hands such reductions to
YNNPACK ("ynn fusions"), which is slow for blocks this small: warm order-N forward dynamics
of the 32-link chain (2-core CPU, float64, one process each) took 378 us per state in a vmapped
batch of 1024 with them and 175 us without (single calls 397 vs 358 us). So on
import flexmb appends ``--xla_cpu_experimental_ynn_fusion_type=-reduce`` to ``XLA_FLAGS``
(only reductions are taken from YNNPACK; its other fusions stay on).

XLA reads ``XLA_FLAGS`` once, when JAX first creates its CPU backend, so the setting takes
effect only if flexmb is imported before the first JAX computation (``import jax`` and
``jax.config.update`` are fine; creating an array is not). If the backend already exists a
warning says so. It is skipped when ``XLA_FLAGS`` already mentions the option (yours wins) or
when the environment variable ``FLEXMB_XLA_DEFAULTS=0`` is set.
"""

from __future__ import annotations

import os
import warnings

OPTION = "xla_cpu_experimental_ynn_fusion_type"
FLAG = f"--{OPTION}=-reduce"


def apply_xla_defaults() -> bool:
    """Append :data:`FLAG` to ``XLA_FLAGS`` unless opted out; True if it is (or will be) in effect."""
    if os.environ.get("FLEXMB_XLA_DEFAULTS", "1") == "0":
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    if OPTION in flags:
        return True
    try:
        from jax._src import xla_bridge

        initialised = xla_bridge.backends_are_initialized()
    except Exception:  # private API moved: assume not initialised
        initialised = False
    if initialised:
        warnings.warn(
            "flexmb was imported after JAX created its backends, so the XLA:CPU option "
            f"{FLAG} is not applied and batched CPU runs are up to ~2x slower; import flexmb "
            "before the first JAX computation, or set XLA_FLAGS yourself "
            "(FLEXMB_XLA_DEFAULTS=0 silences this)", stacklevel=3)
        return False
    os.environ["XLA_FLAGS"] = (flags + " " + FLAG).strip()
    return True
