"""Pictures of a flexible scene with flexmb.plot (issue 21): the appendage of
``flexmb.scenes.appendage`` (a 2 m aluminium strip with a 0.5 kg tip mass on a hub of 10 kg m^2)
slewed by one sine period of hub torque (``scenes.slew_torque``: 2 N m over 2 s), then
coasting while the strip rings. Writes the trajectory figure (``pictures.png``), one frame at the
largest tip deflection with the deflection exaggerated (``pictures_frame.png``; with
``--docs`` also ``docs/images/appendage_slew.png``), a GIF of the run (timed and counted, kept
only with ``--gif PATH``) and ``pictures.json``: what was drawn, the command, and how long each picture took.

    python experiments/pictures.py --docs     # full run (t = 0..6 s, 121 saved times, 100-frame GIF)
    python experiments/pictures.py --quick    # smoke run
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as common  # noqa: E402

common.float64()
import flexmb as fm  # noqa: E402
import flexmb.plot as fp  # noqa: E402
from flexmb import scenes  # noqa: E402

fm.cpu_defaults()  # flexmb's XLA:CPU settings, before the first JAX computation

TORQUE, DURATION = 2.0, 2.0  # N m, s
SCALE = 5.0  # deflection exaggeration of the frame


def main():
    ap = common.parser(__doc__)
    ap.add_argument("--docs", action="store_true", help="also write docs/images/appendage_slew.png")
    ap.add_argument("--gif", type=Path, default=None, help="keep the GIF there (default: timed, then deleted)")
    args = ap.parse_args()
    t1, n_save, n_frames = (3.0, 31, 20) if args.quick else (6.0, 121, 100)
    t_start = time.perf_counter()
    machine = common.machine_info()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model = fm.compile_scene(scenes.appendage())
    t0 = time.perf_counter()
    traj = fm.simulate(model, model.state(), t1, n_save=n_save, controls=scenes.slew_torque,
                       args={"torque": TORQUE, "duration": DURATION})
    sim_s = time.perf_counter() - t0
    defl = np.asarray(fm.plot.geometry(model, traj).points["tip"])  # (the drawn tip, true scale)
    tip_defl = np.abs(np.asarray(traj.q)[:, model.q_slice("beam", "bend_y1")]).ravel()
    i = int(np.argmax(tip_defl))
    args.out.mkdir(parents=True, exist_ok=True)

    t0 = time.perf_counter()
    fig = fp.trajectory(traj, title=f"appendage slew: {TORQUE:g} N m sine torque over {DURATION:g} s, then coasting")
    fig.savefig(args.out / "pictures.png", dpi=80)
    plt.close(fig)
    traj_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    ax = fp.frame(model, traj, i, scale_deflection=SCALE,
                  title=f"appendage slewed by {TORQUE:g} N m (hub 10 kg m$^2$, 2 m strip, 0.5 kg tip)")
    frame_path = args.out / "pictures_frame.png"
    ax.figure.savefig(frame_path, dpi=90)
    plt.close(ax.figure)
    frame_s = time.perf_counter() - t0
    docs_path = None
    if args.docs:
        docs_path = common.ROOT / "docs" / "images" / "appendage_slew.png"
        docs_path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(frame_path, docs_path)

    from PIL import Image

    with tempfile.TemporaryDirectory() as tmp:
        gif = args.gif or Path(tmp) / "pictures.gif"
        t0 = time.perf_counter()
        fp.animate(model, traj, gif, frames=n_frames, fps=20, scale_deflection=SCALE)
        gif_s = time.perf_counter() - t0
        with Image.open(gif) as im:
            gif_frames = im.n_frames
        gif_kb = gif.stat().st_size / 1e3

    doc = {
        "what": "flexmb.plot pictures of scenes.appendage slewed by scenes.slew_torque",
        "command": "python experiments/pictures.py" + (" --quick" if args.quick else "") + (" --docs" if args.docs else ""),
        "config": common.config(args),
        "scene": {"name": "appendage", "torque_Nm": TORQUE, "duration_s": DURATION, "t1_s": t1, "n_save": n_save},
        "pictures": {
            "trajectory": {"file": args.out / "pictures.png", "call": "flexmb.plot.trajectory(traj)", "seconds": traj_s},
            "frame": {"file": frame_path, "docs_file": docs_path, "saved_index": i, "t_s": float(traj.ts[i]),
                      "scale_deflection": SCALE, "call": f"flexmb.plot.frame(model, traj, {i}, scale_deflection={SCALE:g})",
                      "seconds": frame_s,
                      "bend_y1_m": float(tip_defl[i]),
                      "tip_position_m": defl[i].tolist()},
            "gif": {"file": args.gif, "kB": gif_kb, "frames": gif_frames, "requested_frames": n_frames, "fps": 20, "seconds": gif_s,
                    "call": f"flexmb.plot.animate(model, traj, path, frames={n_frames}, scale_deflection={SCALE:g})"},
        },
        "simulate_s": sim_s,
        "energy_residual": traj.audit()["energy_residual"],
        "machine": machine,
    }
    common.finish(doc, t_start, lambda: common.write_json(args.out / "pictures.json", doc), lambda: None,
                  lambda d: (f"frame at t = {d['pictures']['frame']['t_s']:.3f} s (bend_y1 = "
                             f"{d['pictures']['frame']['bend_y1_m']:.3f} m, x{SCALE:g}); trajectory figure "
                             f"{traj_s:.2f} s, frame {frame_s:.2f} s, {gif_frames}-frame GIF {gif_s:.2f} s"),
                  [args.out / "pictures.json", args.out / "pictures.png", frame_path] + ([docs_path] if docs_path else []))


if __name__ == "__main__":
    main()
