"""JAX's persistent compilation cache, turned on by one call (:func:`compile_cache`).

XLA's compile is most of the wait for a first result (docs/performance.md, "Compile time"), and
every new process pays it again. JAX can keep compiled programs on disk, keyed by the program
itself (its HLO, the XLA options and the backend), so a second process that builds the same
program loads it instead of compiling: :func:`compile_cache` points JAX at a folder and caches
every program, however quick its compile. Tracing and lowering are still done in each process.

A program holding a host callback (``jax.debug.print``, ``jax.pure_callback``, an
``equinox.error_if``) is never cached; flexmb's public calls keep them out of their programs
(:func:`flexmb.simulate` checks its inputs in Python, the run-time checks of
:func:`flexmb.forward_dynamics` read a flag back), so they are cached. The same can be had
without flexmb: ``JAX_COMPILATION_CACHE_DIR=<folder>`` in the environment (JAX then caches
programs whose compile took at least a second, ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS``).
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

#: environment variable naming the cache folder for :func:`compile_cache` (``off`` turns off the
#: call of the command line and the notebooks)
CACHE_ENV = "FLEXMB_COMPILE_CACHE"


def default_cache_dir() -> Path:
    """``$FLEXMB_COMPILE_CACHE`` if set, else ``$XDG_CACHE_HOME/flexmb/xla`` (``~/.cache/flexmb/xla``)."""
    env = os.environ.get(CACHE_ENV, "")
    if env and env.lower() not in ("off", "0", "false", "no"):
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "flexmb" / "xla"


def cache_disabled() -> bool:
    """Whether ``$FLEXMB_COMPILE_CACHE`` is ``off`` (or ``0``, ``false``, ``no``)."""
    return os.environ.get(CACHE_ENV, "").lower() in ("off", "0", "false", "no")


def compile_cache(path: str | os.PathLike | None = None, *, min_compile_time: float = 0.0) -> Path | None:
    """Turn on JAX's persistent compilation cache in ``path`` (default
    :func:`default_cache_dir`) for programs compiled from now on, and return the folder (None,
    changing nothing, when ``path`` is None and ``$FLEXMB_COMPILE_CACHE`` is ``off``).

    ``min_compile_time``: programs that compile faster than this many seconds are not written
    (default 0: all of them; a first result is many small programs as well as a large one).
    The folder grows with every new program (tens of kB to a few MB each); delete it to
    empty the cache. Safe across flexmb and JAX versions: the key is the compiled program
    and the compiler's version, never a name."""
    if path is None:
        if cache_disabled():
            return None
        path = default_cache_dir()
    path = Path(path).expanduser()
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    try:  # a cache JAX already set up (or found unset) at an earlier compile is rebuilt
        from jax._src import compilation_cache as _cc  # private: JAX has no public reset

        _cc.reset_cache()
    except Exception:  # noqa: BLE001 - API moved: the setting applies from JAX's next set-up
        pass
    return path
