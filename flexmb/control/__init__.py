"""Manoeuvres and joint controllers as data (applications stage, on the public API).

* profiles — functions of time: :class:`Hold`, :class:`SmoothStep` (quintic rest-to-rest),
  :class:`Waypoints`, :class:`Sine`; usable as prescribed motions and as controller targets;
* :class:`JointPD` — a proportional-derivative law on a named joint coordinate, and
  :class:`Controller`, the laws bound to a model as the ``controls(t, state, args)`` function
  of :func:`flexmb.simulate`;
* :class:`Manoeuvre` — initial state, laws and horizon of a run (what scene files and the
  command line carry besides the scene).
"""

from ._manoeuvre import Manoeuvre, solver_by_name
from ._pd import Controller, JointPD
from ._profiles import PROFILES, Hold, Profile, Sine, SmoothStep, Waypoints, smoothstep

__all__ = ["Profile", "Hold", "SmoothStep", "Waypoints", "Sine", "smoothstep", "PROFILES",
           "JointPD", "Controller", "Manoeuvre", "solver_by_name"]
