"""Performance machinery, kept apart from the physics (design note: flexmb/perf/README.md):
XLA:CPU settings applied by one explicit call (:func:`cpu_defaults`), one kernel per call
(:func:`single_kernel`), batches in cache-sized chunks (:func:`chunked`) and JAX's persistent
compilation cache (:func:`compile_cache`). The dynamics apply
them in one place, :mod:`flexmb._dynamics`."""

from ._cache import CACHE_ENV, compile_cache, default_cache_dir
from ._batching import MAX_CHUNK, MIN_CHUNK, RIGID_SLOT_STATES, SLOT_STATES, chunk_size, chunked, vmap_or_call
from ._cpu import FLAGS, CpuSettings, cpu_defaults, cpu_model, cpu_settings, loop_threshold_in_effect
from ._one_kernel import NOT_IN_ONE_KERNEL, ONE_KERNEL_MAX_DOT, is_staged, is_traced, single_kernel, single_kernel_blocker

__all__ = [
    "cpu_defaults", "cpu_settings", "cpu_model", "compile_cache", "default_cache_dir", "CACHE_ENV", "CpuSettings", "FLAGS", "loop_threshold_in_effect",
    "single_kernel", "single_kernel_blocker", "is_traced", "is_staged", "NOT_IN_ONE_KERNEL", "ONE_KERNEL_MAX_DOT",
    "chunked", "chunk_size", "vmap_or_call", "SLOT_STATES", "RIGID_SLOT_STATES", "MIN_CHUNK", "MAX_CHUNK",
]
