"""Pictures of flexmb results (matplotlib, an optional dependency, imported when a function is
called: ``import flexmb`` does not need it). See docs/plotting.md.

* :func:`trajectory`: a figure of a :class:`flexmb.Trajectory` over time: joint coordinates and
  rates (by kind, with units), named points, energies and the energy-balance residual, the
  failure of a failed solve marked; :func:`reactions`: a joint's constraint force and torque.
* :func:`frame`: the scene drawn at one time (a trajectory's saved time or a
  :class:`flexmb.State`): rigid bodies as segments from their joint to their children's joints
  and named points, centres of mass, beams and plates deformed (``scale_deflection``
  exaggerates the deflection); 3-D or a 2-D projection, equally scaled.
* :func:`animate`: the same as a GIF (matplotlib ``FuncAnimation`` + ``PillowWriter``) or an
  animation object.
* :func:`geometry`: the drawn shapes in numbers (:class:`Geometry`, NumPy), for checks and
  other plotting tools.
"""

from ._geometry import Geometry, geometry
from ._scene import animate, frame
from ._trajectory import reactions, trajectory

__all__ = ["trajectory", "reactions", "frame", "animate", "geometry", "Geometry"]
