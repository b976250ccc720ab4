"""The XLA:CPU settings (flexmb/perf/_cpu.py): applied only by ``flexmb.cpu_defaults()``, before
JAX creates its backend, never over the user's own settings, with a warning when too late."""

import json
import os
import subprocess
import sys
import warnings

import jax
import pytest

from flexmb import perf
from flexmb.perf import _cpu


@pytest.fixture
def env(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    monkeypatch.delenv("JAX_CPU_ENABLE_ASYNC_DISPATCH", raising=False)
    before = jax.config.values["jax_cpu_enable_async_dispatch"]
    yield monkeypatch
    jax.config.update("jax_cpu_enable_async_dispatch", before)


def test_importing_flexmb_changes_no_global_state():
    """A fresh process: ``import flexmb`` leaves ``XLA_FLAGS`` and JAX's dispatch option as they
    were; ``cpu_defaults()`` then sets both."""
    code = ("import os, json, jax; before = (os.environ.get('XLA_FLAGS', ''), "
            "jax.config.values['jax_cpu_enable_async_dispatch']); import flexmb; "
            "after = (os.environ.get('XLA_FLAGS', ''), jax.config.values['jax_cpu_enable_async_dispatch']); "
            "s = flexmb.cpu_defaults(); print(json.dumps([before, after, os.environ['XLA_FLAGS'], "
            "s.loop_threshold, s.sync_dispatch]))")
    envv = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_CPU_ENABLE_ASYNC_DISPATCH")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=envv, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    before, after, flags, loop, sync = json.loads(out.stdout.strip().splitlines()[-1])
    assert before == after
    assert all(flag in flags for flag in perf.FLAGS) and loop and sync


def test_flags_appended_before_backend_start(env):
    env.setattr(_cpu, "_backend_started", lambda: False)
    settings = perf.cpu_defaults()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_enable_fast_math=false " + " ".join(perf.FLAGS)
    assert settings.loop_threshold and settings.ynn_reduce_off and settings.sync_dispatch
    assert perf.cpu_defaults() == settings  # idempotent
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_enable_fast_math=false " + " ".join(perf.FLAGS)


def test_user_settings_win(env):
    env.setattr(_cpu, "_backend_started", lambda: False)
    env.setenv("XLA_FLAGS", "--xla_cpu_experimental_ynn_fusion_type=dot")
    perf.cpu_defaults()  # the user's ynn setting stays; the other one is added
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_experimental_ynn_fusion_type=dot " + perf.FLAGS[1]
    both = "--xla_cpu_experimental_ynn_fusion_type=dot --xla_backend_extra_options=a=1"
    env.setenv("XLA_FLAGS", both)
    settings = perf.cpu_defaults()
    assert os.environ["XLA_FLAGS"] == both
    assert not settings.loop_threshold  # the user's extra options hold no loop threshold


def test_too_late_warns_and_changes_nothing(env):
    env.setattr(_cpu, "_backend_started", lambda: True)
    with pytest.warns(UserWarning, match="came after JAX created its CPU backend"):
        settings = perf.cpu_defaults()
    assert not any(flag in os.environ["XLA_FLAGS"] for flag in perf.FLAGS)
    assert not settings.loop_threshold
    assert "loop threshold is not in effect" in perf.single_kernel_blocker(lambda x: x + 1, jax.numpy.ones(2))
    env.setenv("XLA_FLAGS", " ".join(perf.FLAGS))  # set by the user in time: nothing to warn about
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert perf.cpu_defaults().loop_threshold


def test_dispatch_option_unless_the_environment_or_the_caller_keeps_it(env):
    env.setattr(_cpu, "_backend_started", lambda: False)
    jax.config.update("jax_cpu_enable_async_dispatch", True)
    env.setenv("JAX_CPU_ENABLE_ASYNC_DISPATCH", "1")
    assert not perf.cpu_defaults().sync_dispatch  # the environment's setting
    env.delenv("JAX_CPU_ENABLE_ASYNC_DISPATCH")
    assert not perf.cpu_defaults(sync_dispatch=False).sync_dispatch  # the caller's
    assert perf.cpu_defaults().sync_dispatch
    assert jax.config.values["jax_cpu_enable_async_dispatch"] is False
