"""flexmb.montecarlo: per-sample results against the oscillator's closed form, statistics
against numpy over the successful samples, reproducibility by sample id whatever the chunk size
or device count, nothing lost or repeated across a kill and a resume, a two-process
jax.distributed job, failures kept with their reasons, and named errors."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
import flexmb.identify as fid
import flexmb.montecarlo as mc

sys.path.insert(0, str(Path(__file__).parent))
import mc_job  # noqa: E402

JOB = Path(__file__).parent / "mc_job.py"
N, CHUNK = 22, 4          # the last chunk is partial
N_CHUNKS = -(-N // CHUNK)


@pytest.fixture(scope="module", autouse=True)
def _x64():
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module")
def model():
    return mc_job.build()[0]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("xla-cache")


def _job(*args, cache=None, wait=True, **kw):
    cmd = [sys.executable, str(JOB), *map(str, args)] + (["--cache", str(cache)] if cache else [])
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, **kw)
    if not wait:
        return p
    out, _ = p.communicate(timeout=900)
    assert p.returncode == 0, out[-4000:]
    return out


def _arrays(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def reference(tmp_path_factory, cache):
    """An uninterrupted single-process run in a subprocess: its folder and its arrays."""
    d = tmp_path_factory.mktemp("mc-ref")
    _job("--path", d / "run", "--n", N, "--chunk", CHUNK, "--out", d / "ref.npz", cache=cache)
    return d / "run", _arrays(d / "ref.npz")


def test_samples_follow_the_closed_form_and_statistics_match_numpy(model):
    """Each sample's final angle is the oscillator's closed form with its own drawn stiffness and
    initial state; the summary is numpy's over the samples; the amplitude (which sets the peak)
    is the strongest sensitivity and the unrelated initial angle's sign is not."""
    res = mc.run(model, mc_job.sampler(), mc_job.outputs, mc_job.T1, n=40, chunk=16, n_save=64, progress=False,
                 rtol=1e-10, atol=1e-10)
    assert res.n == 40 and res.n_failed == 0 and list(res.ids) == list(range(40))
    k = res.inputs["hinge.joint_stiffness[angle]"]
    th0, w0 = res.inputs["theta0"], res.inputs["rate0"]
    w = np.sqrt(k / mc_job.INERTIA)
    exact = th0 * np.cos(w * mc_job.T1) + w0 / w * np.sin(w * mc_job.T1)
    np.testing.assert_allclose(res.outputs["theta_end"], exact, atol=1e-8)
    # the sampled peak never exceeds the amplitude, and reaches it within the sampling of 64 points
    amp = res.inputs["amplitude"]
    assert np.all(res.outputs["peak"] <= amp * (1 + 1e-8))
    assert np.all(res.outputs["peak"] >= amp * np.cos(np.max(w) * mc_job.T1 / 63 / 2) - 1e-9)
    s = res.summary()["theta_end"]
    x = res.outputs["theta_end"]
    assert s["mean"] == pytest.approx(x.mean(), rel=1e-12) and s["std"] == pytest.approx(x.std(ddof=1), rel=1e-12)
    assert s["max_id"] == int(np.argmax(x)) and s["min_id"] == int(np.argmin(x))
    assert s["percentiles"][95.0] == pytest.approx(np.percentile(x, 95), rel=1e-12)
    assert np.shape(res.summary()["history"]["mean"]) == (64,)
    assert res.summary()["positive_end"]["mean"] == pytest.approx(np.mean(x > 0), rel=1e-12)  # a flag's fraction
    sens = res.sensitivity()["peak"]
    assert sens["amplitude"] > 0.9
    assert max(sens, key=lambda name: abs(sens[name]) if name != "bound" else -1) == "amplitude"
    # Spearman against an independent computation (scipy)
    from scipy import stats
    assert sens["rate0"] == pytest.approx(stats.spearmanr(res.inputs["rate0"], res.outputs["peak"])[0], abs=1e-12)
    assert "peak" in res.report()


def test_failures_are_kept_with_reasons_and_left_out_of_the_statistics(model):
    """Invalid draws (a negative damping constant), failed solves (the step limit, reached by the
    stiffest draws) and NaN outputs are each kept, named, and excluded."""
    def sample(key):
        k1, k2, k3 = jax.random.split(key, 3)
        return mc.Sample(fm.State(jnp.array([0.3]), jnp.zeros(1)),
                         parameters={fid.joint_stiffness("hinge", "angle"): 4.0 * jnp.exp(2.5 * jax.random.normal(k1)),
                                     fid.joint_damping("hinge", "angle", guess=0.05): 0.05 + 0.1 * jax.random.normal(k2)},
                         record={"u": jax.random.uniform(k3)})

    def outputs(traj):
        th = traj.coordinate("hinge", "angle")
        return {"theta_end": th[-1], "root": jnp.sqrt(th[-1] + 0.2)}

    res = mc.run(model, sample, outputs, mc_job.T1, n=48, chunk=48, n_save=8, max_steps=60, progress=False)
    st = res.status
    for code in (mc.OK, mc.INVALID_DRAW, mc.SOLVE_FAILED, mc.NONFINITE_OUTPUT):
        assert np.any(st == code), (mc.STATUS[code], st)
    c = res.inputs["hinge.joint_damping[angle]"]
    np.testing.assert_array_equal(st == mc.INVALID_DRAW, c <= 0)
    fails = {f["id"]: f for f in res.failures()}
    assert len(fails) == res.n_failed == int(np.sum(st != mc.OK))
    i_bad = int(np.flatnonzero(st == mc.INVALID_DRAW)[0])
    assert "joint_damping" in fails[i_bad]["reason"]
    i_steps = int(np.flatnonzero(st == mc.SOLVE_FAILED)[0])
    assert "max_steps" in fails[i_steps]["reason"] and fails[i_steps]["failed_at"] < mc_job.T1
    assert res.inputs["hinge.joint_stiffness[angle]"][i_steps] > 4.0  # the stiff ones run out of steps
    i_nan = int(np.flatnonzero(st == mc.NONFINITE_OUTPUT)[0])
    assert "'root'" in fails[i_nan]["reason"]
    ok = st == mc.OK
    s = res.summary()["theta_end"]
    assert s["n"] == int(ok.sum()) and s["n_failed"] == res.n_failed
    assert s["mean"] == pytest.approx(res.outputs["theta_end"][ok].mean(), rel=1e-12)
    assert np.isfinite(s["std"])


def test_grouping_by_an_estimate_keeps_each_sample_result(model, tmp_path):
    """Running the samples in the order of a cost estimate (their stiffness) puts similar ones
    in a chunk and changes no sample's draw or result."""
    sample = mc_job.sampler(spread=0.6)
    kw = dict(n=16, chunk=4, n_save=16, progress=False, rtol=1e-9, atol=1e-9)
    plain = mc.run(model, sample, mc_job.outputs, mc_job.T1, **kw)
    est = lambda s: next(iter(s.parameters.values()))  # noqa: E731
    grouped = mc.run(model, sample, mc_job.outputs, mc_job.T1, path=tmp_path / "g", group_by=est, **kw)
    for name in plain.inputs:
        np.testing.assert_array_equal(plain.inputs[name], grouped.inputs[name])
    np.testing.assert_allclose(grouped.outputs["theta_end"], plain.outputs["theta_end"], rtol=1e-12, atol=1e-14)
    k = plain.inputs["hinge.joint_stiffness[angle]"]
    order = np.load(tmp_path / "g" / "order.npy")
    np.testing.assert_array_equal(order, np.argsort(k, kind="stable"))
    lines = [json.loads(x) for x in (tmp_path / "g" / "manifest.jsonl").read_text().splitlines()]
    steps = [ln["steps_mean"] for ln in sorted(lines, key=lambda ln: ln["chunk"])]
    assert steps == sorted(steps)   # stiffer chunks take more steps


def test_draws_and_results_do_not_depend_on_chunk_size_or_device_count(tmp_path, reference, cache):
    """Four forced host devices, chunks of 8, against one device with chunks of 4: the same
    draws bit for bit, the same results to rounding (the devices' batch widths differ)."""
    _, ref = reference
    _job("--path", tmp_path / "run", "--n", N, "--chunk", 8, "--devices", 4, "--out", tmp_path / "d4.npz", cache=cache)
    d4 = _arrays(tmp_path / "d4.npz")
    for k in ref:
        if k.startswith("in.") or k in ("ids", "status"):
            np.testing.assert_array_equal(d4[k], ref[k], err_msg=k)
        else:
            np.testing.assert_allclose(d4[k], ref[k], rtol=1e-12, atol=1e-14, err_msg=k)
    lines = [json.loads(x) for x in (tmp_path / "run" / "manifest.jsonl").read_text().splitlines()]
    assert {ln["devices"] for ln in lines} == {4}


def test_a_killed_run_resumes_without_losing_or_repeating_a_chunk(tmp_path, reference, cache):
    """SIGKILL after two chunks are on disk, then a rerun with the same path: every chunk is
    computed exactly once over the two runs, and the results equal the uninterrupted run's bit
    for bit."""
    ref_path, ref = reference
    path = tmp_path / "run"
    p = _job("--path", path, "--n", N, "--chunk", CHUNK, "--sleep", 1.0, cache=cache, wait=False)
    deadline = time.time() + 600
    while time.time() < deadline and p.poll() is None:
        if (path / "chunks").is_dir() and len(list((path / "chunks").glob("*.npz"))) >= 2:
            break
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    before = {int(f.stem) for f in (path / "chunks").glob("*.npz")}
    assert 2 <= len(before) < N_CHUNKS, before
    _job("--path", path, "--n", N, "--chunk", CHUNK, "--out", tmp_path / "resumed.npz", cache=cache)
    res = _arrays(tmp_path / "resumed.npz")
    assert set(res) == set(ref)
    for k in ref:
        np.testing.assert_array_equal(res[k], ref[k], err_msg=k)
    chunks = [json.loads(x)["chunk"] for x in (path / "manifest.jsonl").read_text().splitlines()]
    assert sorted(chunks) == list(range(N_CHUNKS)), chunks   # each chunk once: none lost, none repeated
    assert "resuming" in (path / "log.txt").read_text()
    assert mc.load(path).missing == () and (path / "summary.json").exists()


def test_two_processes_of_a_distributed_job_share_the_chunks(tmp_path, reference, cache):
    """Two processes on the loopback address (jax.distributed), one folder: each runs its share
    of the chunks, and the combined results equal the single-process run's."""
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    _, ref = reference
    path = tmp_path / "run"
    procs = [_job("--path", path, "--n", N, "--chunk", CHUNK, "--process", i, "--processes", 2, "--port", port,
                  "--out", tmp_path / f"p{i}.npz", cache=cache, wait=False) for i in range(2)]
    outs = [p.communicate(timeout=900)[0] for p in procs]
    for p, out in zip(procs, outs):
        assert p.returncode == 0, out[-4000:]
    for i in range(2):
        res = _arrays(tmp_path / f"p{i}.npz")
        for k in ref:
            np.testing.assert_array_equal(res[k], ref[k], err_msg=f"process {i}: {k}")
    m0 = [json.loads(x) for x in (path / "manifest.jsonl").read_text().splitlines()]
    m1 = [json.loads(x) for x in (path / "manifest.p1.jsonl").read_text().splitlines()]
    assert {ln["chunk"] for ln in m0} == {0, 2, 4} and {ln["chunk"] for ln in m1} == {1, 3, 5}
    assert (path / "summary.json").exists() and (path / "log.p1.txt").exists()


def test_bad_input_is_named(model, tmp_path, reference):
    ref_path, _ = reference
    sample, out, T1 = mc_job.sampler(), mc_job.outputs, mc_job.T1
    with pytest.raises(fm.SceneError, match="unknown simulate options.*'throw'"):
        mc.run(model, sample, out, T1, n=4, throw=True)
    with pytest.raises(fm.SceneError, match="'n' must be an integer"):
        mc.run(model, sample, out, T1, n=0)
    with pytest.raises(fm.SceneError, match="must return a flexmb.montecarlo.Sample"):
        mc.run(model, lambda key: fm.State(jnp.zeros(1), jnp.zeros(1)), out, T1, n=4)
    with pytest.raises(fm.SceneError, match="keys must be flexmb.identify parameters"):
        mc.run(model, lambda key: mc.Sample(fm.State(jnp.zeros(1), jnp.zeros(1)), parameters={"k": 1.0}), out, T1, n=4)
    with pytest.raises(fm.SceneError, match="unknown joint 'nope'"):
        mc.run(model, lambda key: mc.Sample(fm.State(jnp.zeros(1), jnp.zeros(1)),
                                            parameters={fid.joint_stiffness("nope", "angle"): 1.0}), out, T1, n=4)
    with pytest.raises(fm.SceneError, match="output function must return a non-empty dict"):
        mc.run(model, sample, lambda traj: traj.q, T1, n=4)
    # resuming a folder with other settings, or another sampler, is refused
    with pytest.raises(fm.SceneError, match="its chunk is 4, this one's 8"):
        mc.run(model, sample, out, T1, n=N, chunk=8, path=ref_path, n_save=16, rtol=1e-9, atol=1e-9, progress=False)
    with pytest.raises(fm.SceneError, match="another sampler"):
        mc.run(model, mc_job.sampler(spread=0.3), out, T1, n=N, chunk=CHUNK, path=ref_path, n_save=16, rtol=1e-9,
               atol=1e-9, progress=False)
    with pytest.raises(fm.SceneError, match="not a run folder"):
        mc.load(tmp_path)
    # chunk files left without their run.json are not taken for this run's
    stray = tmp_path / "stray"
    (stray / "chunks").mkdir(parents=True)
    shutil.copy(ref_path / "chunks" / "000000.npz", stray / "chunks" / "000000.npz")
    with pytest.raises(fm.SceneError, match="holds chunk files but no run.json"):
        mc.run(model, sample, out, T1, n=N, chunk=CHUNK, path=stray, n_save=16, rtol=1e-9, atol=1e-9, progress=False)


def test_a_damaged_chunk_file_is_set_aside_and_run_again(model, tmp_path, reference):
    ref_path, ref = reference
    path = tmp_path / "run"
    shutil.copytree(ref_path, path)
    (path / "chunks" / "000002.npz").write_bytes(b"not a zip file")
    with pytest.warns(RuntimeWarning, match="set aside as .bad"):
        res = mc.run(model, mc_job.sampler(), mc_job.outputs, mc_job.T1, n=N, chunk=CHUNK, path=path, n_save=16,
                     rtol=1e-9, atol=1e-9, progress=False)
    assert (path / "chunks" / "000002.bad").exists() and res.missing == ()
    for name in ("theta_end", "peak"):
        np.testing.assert_allclose(res.outputs[name], ref[f"out.{name}"], rtol=1e-12, atol=1e-14)


def test_plot_helper(reference):
    import matplotlib
    matplotlib.use("Agg")
    res = mc.load(reference[0])
    ax = res.plot("peak")
    assert ax.get_xlabel() == "peak" and len(ax.patches) > 0
    with pytest.raises(fm.SceneError, match="scalar output"):
        res.plot("history")
