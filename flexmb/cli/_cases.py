"""The named scenes of ``flexmb run``: a scene, its manoeuvre, its own outputs and how to
draw it. A scene file (``flexmb run FILE.toml``, :mod:`flexmb.io`) gives the first two."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from .. import scenes
from ..control import JointPD, Manoeuvre, SmoothStep


@dataclasses.dataclass(frozen=True)
class Case:
    """A named run: ``scene()`` and ``manoeuvre()`` build it; ``outputs(model, traj,
    manoeuvre) -> dict``
    adds the scene's own numbers to the summary; ``view`` are keyword arguments of
    :func:`flexmb.plot.animate` and ``plot`` of :func:`flexmb.plot.trajectory`."""

    description: str
    scene: Callable
    manoeuvre: Callable
    outputs: Callable | None = None
    view: dict = dataclasses.field(default_factory=dict)
    plot: dict = dataclasses.field(default_factory=dict)


def _chain_manoeuvre(t1=2.0):
    return Manoeuvre(q0={f"hinge{i}": {"angle": 0.4} for i in range(6)}, t1=t1, n_save=101,
                     description="released from 0.4 rad at every hinge, under gravity")


def _appendage_manoeuvre(t1=10.0):
    return Manoeuvre(laws=[JointPD("hub", SmoothStep(0.0, 1.0, 0.0, 4.0), kp=40.0, kd=40.0)], t1=t1, n_save=201,
                     description="slew the hub 1 rad in 4 s (PD on the hub angle), then hold")


def _spin_up_manoeuvre(t1=2.0):
    return Manoeuvre(t1=t1, n_save=101, description="the hub's angle prescribed 0.5 t^2 (constant spin-up)")


def _four_bar_manoeuvre(t1=3.0, a=1.0, b=3.0, c=2.5, d=3.0, crank=1.0):
    # a closed configuration: the coupler's tip B where the circles about the crank's tip
    # (radius b) and the rocker's pivot (radius c) meet
    A, O4 = a * np.array([np.cos(crank), np.sin(crank)]), np.array([d, 0.0])
    e = O4 - A
    L = np.linalg.norm(e)
    x = (b * b - c * c + L * L) / (2 * L)
    B = A + x * e / L + np.sqrt(b * b - x * x) * np.array([-e[1], e[0]]) / L
    th3, th4 = np.arctan2(*(B - A)[::-1]), np.arctan2(*(B - O4)[::-1])
    return Manoeuvre(q0={"j_crank": {"angle": crank}, "j_coupler": {"angle": th3 - crank},
                         "j_rocker": {"angle": th4}}, t1=t1, n_save=151,
                     description="released at rest from a closed configuration, falling under gravity")


CASES = {
    "mrms": Case("the space-station mobile remote manipulator (seed paper, Section IV): a 420 t platform in "
                 "orbit, a mobile base, a two-boom flexible arm, an end effector with two small robots",
                 scenes.mrms, scenes.mrms_manoeuvre, scenes.mrms_outputs,
                 # the arm's plane is the platform's x-y plane: inertial y-z in the local-vertical frame
                 view={"bodies": ["base", "boom1", "boom2", "effector", "left1", "left2", "right1", "right2"],
                       "follow": "base", "scale_deflection": 100.0, "view": "yz"},
                 # the orbit's coordinates and energy would swamp the arm's
                 plot={"joints": ["rail", "shoulder", "elbow", "left_shoulder", "right_shoulder", "left_elbow",
                                  "right_elbow", "boom1", "boom2"], "points": [], "energy": False}),
    "chain": Case("a 6-link pendulum under gravity", lambda: scenes.chain(6), _chain_manoeuvre),
    "appendage": Case("a 2 m flexible strip with a tip mass on a slewing hub", scenes.appendage,
                      _appendage_manoeuvre, view={"scale_deflection": 5.0}),
    "spin_up": Case("a 2 m aluminium beam (3 bending + 3 axial shapes) on a hub spun up at 1 rad/s^2 "
                    "(geometric stiffening)", lambda: scenes.hub_beam(3, 3), _spin_up_manoeuvre,
                    view={"scale_deflection": 20.0}),
    "four_bar": Case("a planar four-bar linkage (a closed loop) falling under gravity",
                     lambda: scenes.four_bar(), _four_bar_manoeuvre),
}

DEFAULT = "mrms"
