"""flexmb.plot: the figures build, and the drawn geometry is right by facts found without the
plotting code: hinge geometry by hand, the model's own named points (:func:`flexmb.points`,
:func:`flexmb.deflections`), the poses :func:`flexmb.simulate` saved, the frames PIL reads back.

One simulation per scene for the module (compiles dominate on a small machine)."""

import subprocess
import sys

import equinox as eqx
import jax.numpy as jnp
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import flexmb as fm  # noqa: E402
import flexmb.plot as fp  # noqa: E402
from flexmb import scenes  # noqa: E402

ATOL = 1e-10


@pytest.fixture(scope="module")
def chain_run():
    model = fm.compile_scene(scenes.chain(2))
    traj = fm.simulate(model, model.state(q={"hinge0": {"angle": 0.8}, "hinge1": {"angle": -0.4}}), 1.0,
                       n_save=16)
    return model, traj


@pytest.fixture(scope="module")
def beam_run():
    """A 2 m beam (two bending shapes, no axial ones) on a hub spun up at 1 rad/s^2."""
    model = fm.compile_scene(scenes.hub_beam(bending=2, axial=0, spin_acceleration=4.0))
    traj = fm.simulate(model, model.state(), 1.0, n_save=16)
    return model, traj


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _artist(ax, gid):
    found = [a for a in list(ax.collections) + list(ax.lines) if a.get_gid() == gid]
    assert len(found) == 1, gid
    return found[0]


# --- geometry of rigid bodies --------------------------------------------------------------

def test_chain_joints_and_segments(chain_run):
    """Drawn joints are the saved body origins; each link is drawn from its hinge to the next
    hinge (or its tip point), which for hinges about y at angles a0, a0 + a1 lie at
    (-sin a, 0, -cos a) steps of the 1 m links."""
    model, traj = chain_run
    g = fp.geometry(model, traj)
    assert g.n_frames == 16 and g.kind == {"link0": "rigid", "link1": "rigid"}
    pos = np.asarray(traj.body_position)
    for i, b in enumerate(model.body_names):
        np.testing.assert_allclose(g.joints[b], pos[:, i], atol=ATOL)
    a0 = np.asarray(traj.coordinate("hinge0", "angle"))
    a1 = a0 + np.asarray(traj.coordinate("hinge1", "angle"))
    step = lambda a: np.stack([-np.sin(a), 0 * a, -np.cos(a)], -1)  # noqa: E731
    (seg0,), (seg1,) = g.lines["link0"], g.lines["link1"]
    np.testing.assert_allclose(seg0[:, 0], 0.0, atol=ATOL)
    np.testing.assert_allclose(seg0[:, -1], step(a0), atol=1e-9)
    np.testing.assert_allclose(seg1[:, -1], step(a0) + step(a1), atol=1e-9)
    np.testing.assert_allclose(g.points["link1_tip"], traj.point("link1_tip"), atol=ATOL)
    np.testing.assert_allclose(g.com["link1"], step(a0) + 0.5 * step(a1), atol=1e-9)
    np.testing.assert_allclose(g.anchors, [[0.0, 0.0, 0.0]], atol=ATOL)  # hinge0 is grounded


def test_chain_frame_draws_the_geometry(chain_run):
    """What is on the axes (x-z projection) is those joints and segments."""
    model, traj = chain_run
    ax = fp.frame(model, traj, 7)
    assert ax.name != "3d" and ax.get_xlabel().startswith("x [m]") and ax.get_ylabel() == "z [m]"
    pos = np.asarray(traj.body_position)[7]
    np.testing.assert_allclose(np.column_stack(_artist(ax, "flexmb.joints").get_data()), pos[:, [0, 2]], atol=ATOL)
    segs = _artist(ax, "flexmb.rigid").get_segments()
    np.testing.assert_allclose(segs[0][-1], pos[1, [0, 2]], atol=1e-9)
    np.testing.assert_allclose(segs[1][-1], np.asarray(traj.point("link1_tip"))[7, [0, 2]], atol=1e-9)
    assert f"t = {float(traj.ts[7]):.3f} s" in ax.get_title()
    assert "deflection" not in ax.get_title()  # a rigid scene
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    assert x0 < pos[:, 0].min() and x1 > pos[:, 0].max() and y0 < pos[:, 2].min() and y1 > pos[:, 2].max()


def test_bodies_subset_and_3d(chain_run):
    model, traj = chain_run
    g = fp.geometry(model, traj, 3, bodies=["link1"])
    assert g.bodies == ("link1",) and set(g.lines) == {"link1"} and list(g.points) == ["link1_tip"]
    ax = fp.frame(model, traj, 3, view="3d", bodies=["link1"])
    assert ax.name == "3d"
    ax = fp.frame(model, traj, 3, view=(20, -60))
    assert ax.name == "3d"
    with pytest.raises(fm.SceneError, match="unknown bodies"):
        fp.geometry(model, traj, bodies=["nope"])
    with pytest.raises(fm.SceneError, match="view"):
        fp.frame(model, traj, view="xx")


def test_follow_centres_a_travelling_scene(chain_run):
    """A scene carried 10 km along x (as on an orbit) is drawn relative to its centre, so it
    stays in view; with follow=None the limits hold the whole journey."""
    model, traj = chain_run
    shift = jnp.asarray(1e4 * np.asarray(traj.ts))[:, None, None] * jnp.array([1.0, 0.0, 0.0])
    far = eqx.tree_at(lambda t: (t.body_position, t.point_position), traj,
                      (traj.body_position + shift, traj.point_position + shift))
    ax = fp.frame(model, far, -1)
    assert "from" in ax.get_xlabel()
    assert max(abs(v) for v in ax.get_xlim()) < 10
    ax = fp.frame(model, far, -1, follow=None)
    assert ax.get_xlim()[1] > 9e3
    ax = fp.frame(model, far, -1, follow="link0", trail=False)
    np.testing.assert_allclose(np.column_stack(_artist(ax, "flexmb.joints").get_data())[0], 0.0, atol=1e-6)


# --- geometry of flexible bodies -----------------------------------------------------------

def _hub_angle(t, acc=4.0):
    return 0.5 * acc * t**2


def test_undeformed_beam_is_its_pose_times_length(beam_run):
    """Modes at zero: the beam is the straight segment from the hub to L (cos a, sin a, 0)."""
    model, _ = beam_run
    t = 0.6
    g = fp.geometry(model, model.state(), t)
    (axis,) = g.lines["beam"]
    a = _hub_angle(t)
    assert g.kind["beam"] == "beam" and axis.shape == (1, 25, 3)
    np.testing.assert_allclose(axis[0, 0], 0.0, atol=ATOL)
    np.testing.assert_allclose(axis[0, -1], [2.0 * np.cos(a), 2.0 * np.sin(a), 0.0], atol=1e-9)
    x = np.linspace(0.0, 2.0, 25)
    np.testing.assert_allclose(axis[0], np.stack([x * np.cos(a), x * np.sin(a), 0 * x], -1), atol=1e-9)


def test_deformed_beam_tip_is_the_models_tip_point(beam_run):
    """The drawn tip of a deformed beam is flexmb.points' "tip" at the same state; with the
    deflection exaggerated k times it is the undeformed tip plus k times flexmb.deflections."""
    model, _ = beam_run
    t = 0.6
    state = model.state(q={"beam": {"bend_y1": 0.08, "bend_y2": -0.01}})
    tip = model.point_index("tip")
    p = np.asarray(fm.points(model, state, t)[0])[tip]
    d = np.asarray(fm.deflections(model, state, t)[1])[tip]
    assert np.linalg.norm(d) > 0.05
    g = fp.geometry(model, state, t)
    np.testing.assert_allclose(g.lines["beam"][0][0, -1], p, atol=1e-9)
    np.testing.assert_allclose(g.points["tip"][0], p, atol=1e-9)
    g5 = fp.geometry(model, state, t, scale_deflection=5.0)
    np.testing.assert_allclose(g5.lines["beam"][0][0, -1], p - d + 5 * d, atol=1e-9)
    ax = fp.frame(model, state, t, scale_deflection=5.0)
    assert "deflection \u00d75" in ax.get_title()
    np.testing.assert_allclose(_artist(ax, "flexmb.flexible").get_segments()[0][-1], (p - d + 5 * d)[:2], atol=1e-9)


def test_beam_trajectory_tip_follows_the_saved_tip(beam_run):
    """Over a simulated spin-up the drawn tip is the tip point simulate saved (which it
    computes through the model's point shapes, not the station shapes drawn here)."""
    model, traj = beam_run
    g = fp.geometry(model, traj)
    np.testing.assert_allclose(g.lines["beam"][0][:, -1], np.asarray(traj.point("tip")), atol=1e-9)
    assert np.abs(np.asarray(traj.q)).max() > 1e-5  # it did bend (modal coordinates only: the hub is prescribed)
    auto = fp.geometry(model, traj, scale_deflection="auto")
    assert auto.scale_deflection > 1 and auto.scale_deflection == round(auto.scale_deflection)


def test_carried_body_moves_with_the_exaggerated_deflection():
    """A body clamped to a beam's end stays on the drawn (exaggerated) end, which is where
    flexmb puts the beam's tip point and the tip body in the state with k times the modal
    coordinates (the deflection is linear in them)."""
    model = fm.compile_scene(scenes.appendage())
    modes = {"bend_y1": 0.05, "bend_y2": 0.01}
    state = model.state(q={"hub": {"angle": 0.4}, "beam": modes})
    for k in (1.0, 4.0):
        g = fp.geometry(model, state, 0.0, scale_deflection=k)
        np.testing.assert_allclose(g.joints["tip"], g.lines["beam"][0][:, -1], atol=1e-9)
        np.testing.assert_allclose(g.joints["beam"][0], 0.5 * np.array([np.cos(0.4), np.sin(0.4), 0.0]), atol=1e-9)
        bigger = model.state(q={"hub": {"angle": 0.4}, "beam": {m: k * v for m, v in modes.items()}})
        tip = np.asarray(fm.points(model, bigger, 0.0)[0])[model.point_index("tip")]
        np.testing.assert_allclose(g.joints["tip"][0], tip, atol=1e-9)
        np.testing.assert_allclose(g.com["tip"][0], tip, atol=1e-9)  # the tip mass sits at its frame


def test_plate_grid_corners():
    """A plate's drawn grid: undeformed corners at the pose times (a, +-b/2, 0); deformed, the
    corner equals flexmb.points' named corner."""
    plate = fm.Plate("plate", 1.0, 0.5, 0.01, modes_x=2, modes_y=2, points={"corner": (1.0, 0.25)})
    model = fm.compile_scene(fm.Scene([plate], [fm.Revolute("hinge", None, "plate", (0.0, 0.0, 1.0))]))
    rest = model.state(q={"hinge": {"angle": 0.3}})
    g = fp.geometry(model, rest, 0.0, plate_lines=3)
    assert g.kind["plate"] == "plate" and len(g.lines["plate"]) == 6
    R = np.array([[np.cos(0.3), -np.sin(0.3), 0], [np.sin(0.3), np.cos(0.3), 0], [0, 0, 1]])
    corners = {tuple(np.round(ln[0, k], 9)) for ln in g.lines["plate"] for k in (0, -1)}
    want = {tuple(np.round(R @ np.array([x, y, 0.0]), 9)) for x in (0.0, 1.0) for y in (-0.25, 0.25)}
    assert want <= corners
    bent = model.state(q={"hinge": {"angle": 0.3}, "plate": {"w1_1": 0.02, "w2_1": -0.01, "w1_2": 0.005}})
    p = np.asarray(fm.points(model, bent, 0.0)[0])[0]
    g = fp.geometry(model, bent, 0.0, plate_lines=3)
    assert abs(p[2]) > 1e-3
    np.testing.assert_allclose(g.lines["plate"][2][0, -1], p, atol=1e-9)  # the line y = b/2 ends there


# --- animation -----------------------------------------------------------------------------

def test_gif_has_the_requested_frames(chain_run, beam_run, tmp_path):
    from PIL import Image

    model, traj = chain_run
    path = fp.animate(model, traj, tmp_path / "chain.gif", frames=12, fps=10)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 12
        assert im.info["duration"] == 100
    model, traj = beam_run
    path = fp.animate(model, traj, tmp_path / "beam.gif", frames=[0, 5, 10, 15], view="3d", scale_deflection=10)
    with Image.open(path) as im:
        assert im.n_frames == 4
    anim = fp.animate(model, traj, frames=3)
    assert anim.__class__.__name__ == "FuncAnimation"


def test_failed_trajectory_is_marked(chain_run, tmp_path):
    """Frames stop at the failure; the figures name it."""
    from PIL import Image

    model, traj = chain_run
    bad = np.arange(16) > 9
    q = jnp.where(bad[:, None], jnp.nan, traj.q)
    failed = eqx.tree_at(lambda t: (t.q, t.status, t.failed_at, t.reason), traj,
                         (q, jnp.asarray(1), traj.ts[9], jnp.asarray(1)))
    assert fp.geometry(model, failed).n_frames == 10
    ax = fp.frame(model, failed)
    assert "failed" in ax.get_title()
    with Image.open(fp.animate(model, failed, tmp_path / "f.gif")) as im:
        assert im.n_frames == 10
    fig = fp.trajectory(failed)
    assert any("failed at t =" in t.get_text() for t in fig.texts)
    red = [ln for ax in fig.axes for ln in ax.lines if ln.get_linestyle() == ":" and ln.get_color() == "#d62728"]
    assert red and all(np.allclose(ln.get_xdata(), float(traj.ts[9])) for ln in red)


# --- time histories ------------------------------------------------------------------------

def test_trajectory_figure(chain_run, beam_run):
    model, traj = chain_run
    fig = fp.trajectory(traj)
    titles = [ax.get_title() for ax in fig.axes]
    assert titles[0] == "joint angles" and "rates" in titles[1]
    assert any(t.startswith("energy residual") for t in titles) and "energy" in titles
    assert fig.axes[0].get_ylabel() == "[rad]" and fig.axes[1].get_ylabel() == "[rad/s]"
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["hinge0.angle", "hinge1.angle"]
    np.testing.assert_allclose(fig.axes[0].lines[1].get_ydata(), traj.coordinate("hinge1", "angle"))
    assert fig.axes[-1].get_xlabel() == "t [s]"
    small = fp.trajectory(traj, joints=["hinge1"], points=[], energy=False, rates=False)
    assert len(small.axes) == 1 and len(small.axes[0].lines) == 1
    with pytest.raises(fm.SceneError, match="no free coordinates"):
        fp.trajectory(traj, joints=["nope"])
    _, btraj = beam_run
    fig = fp.trajectory(btraj)
    modal = [ax for ax in fig.axes if ax.get_title() == "modal coordinates"]
    assert modal and modal[0].get_ylabel() == "[m]"
    assert [t.get_text() for t in modal[0].get_legend().get_texts()] == ["beam.bend_y1", "beam.bend_y2"]


def test_reactions_figure(chain_run):
    model, traj = chain_run
    fig = fp.reactions(traj, "hinge0")
    assert [ax.get_ylabel() for ax in fig.axes] == ["[N]", "[N m]"]
    np.testing.assert_allclose(fig.axes[0].lines[3].get_ydata(),
                               np.linalg.norm(np.asarray(traj.reaction("hinge0")[0]), axis=-1))


def test_flexmb_imports_without_matplotlib():
    code = ("import sys; sys.modules['matplotlib'] = None; import flexmb, flexmb.plot; "
            "print(flexmb.plot.trajectory.__name__)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
