"""The command line: help everywhere, `check` on good and bad files, `run` writing a results
folder whose numbers agree with independent computations, `bench` on a tiny chain."""

import dataclasses
import json

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
from flexmb import cli
from flexmb import scenes
from flexmb.cli import CASES
from flexmb.cli._report import settling_time
from flexmb.io import load_scene


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["check", "--help"], ["bench", "--help"],
                                  ["scenes", "--help"]])
def test_help_everywhere(argv, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 0
    assert "usage: flexmb" in capsys.readouterr().out


def test_scenes_lists_the_default(capsys):
    assert cli.main(["scenes"]) == 0
    out = capsys.readouterr().out
    assert "mrms" in out and "(default)" in out and all(name in out for name in CASES)


def test_check_reports_entry_and_field(tmp_path, capsys):
    good = tmp_path / "good.toml"
    fm.io.save_scene(good, CASES["chain"].scene(), CASES["chain"].manoeuvre())
    assert cli.main(["check", str(good)]) == 0
    assert capsys.readouterr().out.strip().endswith("ok")
    bad = tmp_path / "bad.toml"
    bad.write_text(good.read_text().replace('parent = "link0"', 'parent = "link9"', 1))
    assert cli.main(["check", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "joints[1].parent" in out and "link9" in out


@pytest.fixture(scope="module")
def appendage_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    summary = cli.run("appendage", t1=1.0, n_save=21, frames=5, out=out, progress=False, echo=lambda *a: None)
    return out, summary


def test_run_writes_the_results_folder(appendage_run):
    out, summary = appendage_run
    for name in ("trajectory.npz", "summary.json", "scene.toml", "plots.png", "animation.gif"):
        assert (out / name).stat().st_size > 0, name
    with open(out / "summary.json") as fh:
        assert json.load(fh)["run"]["scene"] == "appendage"
    PIL = pytest.importorskip("PIL.Image")
    with PIL.open(out / "animation.gif") as gif:
        assert gif.n_frames == 5
    # the scene file holds the case's scene and the manoeuvre run (t1 and n_save overridden)
    f = load_scene(out / "scene.toml")
    man = dataclasses.replace(CASES["appendage"].manoeuvre(), t1=1.0, n_save=21)
    assert fm.io.dumps_scene(f.scene, f.manoeuvre) == fm.io.dumps_scene(CASES["appendage"].scene(), man)


def test_run_numbers_agree_with_independent_computations(appendage_run):
    out, summary = appendage_run
    data = np.load(out / "trajectory.npz")
    case = CASES["appendage"]
    model = fm.compile_scene(case.scene())
    man = case.manoeuvre()
    traj = fm.simulate(model, man.state(model), 1.0, n_save=21, controls=man.controls(model))
    assert np.abs(data["q"] - np.asarray(traj.q)).max() < 1e-12
    # the tip's deflection: its inertial position minus where the undeformed beam puts it
    b = list(data["body_names"]).index("beam")
    p = list(data["point_names"]).index("tip")
    rigid = data["body_position"][:, b] + np.einsum("tij,j->ti", data["body_attitude"][:, b], [2.0, 0.0, 0.0])
    mag = np.linalg.norm(data["point_position"][:, p] - rigid, axis=-1)
    assert summary["deflection"]["tip"]["peak"] == pytest.approx(mag.max(), rel=1e-9)
    # the hub's peak effort is the PD law's at the saved states
    law = man.laws[0]
    i = model.u_slice("hub", "angle").start
    tau = [float(law.effort(t, q[i], u[i])) for t, q, u in zip(data["ts"], data["q"], data["u"])]
    assert summary["peak_effort"]["hub.angle"] == pytest.approx(np.abs(tau).max(), rel=1e-9)


def test_run_refuses_unknown_scenes():
    with pytest.raises(fm.SceneError, match="neither a scene"):
        cli.run("no_such_scene", echo=lambda *a: None)


def test_bench_on_a_tiny_chain(tmp_path):
    pytest.importorskip("pinocchio")
    res = cli.bench(3, out=tmp_path, rounds=1, echo=lambda *a: None)
    assert res["order_n_vs_pinocchio"] < 1e-10 and res["order_n_vs_dense"] < 1e-10
    assert (tmp_path / "bench.json").exists() and res["cpu_model"]


def test_settling_time_closed_forms():
    """``|x - x_final| <= 5 % of its largest excursion`` from then on."""
    ts = np.linspace(0.0, 20.0, 20001)
    # an offset plus a decaying exponential: e^{-t} = 0.05 (1 - e^{-20}) at t = ln 20 (to 1e-8)
    x = 1.0 + np.exp(-ts)
    assert settling_time(ts, x) == pytest.approx(np.log(20.0), abs=1.5e-3)
    # a vector signal settles as its norm; a constant signal at once; an undamped one never
    v = np.stack([np.exp(-2 * ts) * np.cos(ts), np.exp(-2 * ts) * np.sin(ts)], -1)
    assert settling_time(ts, v) == pytest.approx(np.log(20.0) / 2, abs=1.5e-3)
    assert settling_time(ts, np.full_like(ts, 3.0)) == 0.0
    assert np.isnan(settling_time(ts, np.sin(3 * ts)))


def test_mrms_runs_from_the_command_line(tmp_path):
    """The default case end to end at a tiny size: its own outputs are in the summary."""
    summary = cli.run("mrms", t1=0.5, n_save=3, frames=2, out=tmp_path, progress=False, echo=lambda *a: None)
    assert summary["status"] == "ok" and summary["run"]["scene"] == "mrms"
    s = summary["scene"]
    assert set(s) == {"platform_attitude_error_deg", "platform_rate_error", "momentum_exchange",
                      "final_tracking_error"}
    assert all(np.isfinite(v) for v in s.values())
    assert (tmp_path / "animation.gif").exists() and (tmp_path / "scene.toml").exists()
    # the same run from Python (the compiled solve is reused), then marked failed: refused
    model = fm.compile_scene(scenes.mrms())
    man = dataclasses.replace(scenes.mrms_manoeuvre(), t1=0.5, n_save=3)
    traj = man.simulate(model, throw=False, progress=False)
    assert scenes.mrms_outputs(model, traj, man) == pytest.approx(s, rel=1e-12)
    with pytest.raises(fm.SceneError, match="the run failed"):
        scenes.mrms_outputs(model, eqx.tree_at(lambda t: t.reason, eqx.tree_at(
            lambda t: t.status, traj, jnp.asarray(1, jnp.int32)), jnp.asarray(1, jnp.int32)), man)
