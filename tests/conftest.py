import os
import resource

# The tests are bound by XLA compile time, not run time: compile with LLVM's cheaper settings
# (numerics are unchanged: no fast-math either way). About 25% off a flexible-scene derivative
# test's compile. Subprocesses (experiment smoke runs, notebooks) inherit it.
os.environ["XLA_FLAGS"] = ("--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true "
                           + os.environ.get("XLA_FLAGS", "")).strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import flexmb  # noqa: E402

flexmb.cpu_defaults()  # the XLA:CPU settings, before the first computation (as users are told to)

# XLA's compiler recurses deeply on the larger differentiated scans; give the main thread's
# stack room to grow (a segfault inside backend_compile was seen with the 8 MiB default).
_soft, _hard = resource.getrlimit(resource.RLIMIT_STACK)
_want = 1 << 30 if _hard == resource.RLIM_INFINITY else min(_hard, 1 << 30)
if _soft != resource.RLIM_INFINITY and _soft < _want:
    resource.setrlimit(resource.RLIMIT_STACK, (_want, _hard))


import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _fresh_compile_cache():
    """Drop compiled executables after each test module, so one long pytest process does not
    accumulate every module's XLA programs."""
    yield
    jax.clear_caches()
