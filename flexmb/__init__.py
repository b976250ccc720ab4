"""flexmb: differentiable order-N dynamics of multibody systems in tree topology (JAX).

Pipeline (one module per idea): scene description (:mod:`._scene`) -> compiled level-ordered
tree (:mod:`._model`; flexible bodies reduced by :mod:`._flexible` and :mod:`._shapes`) -> kinematics (:mod:`._kinematics`) -> energies (:mod:`._energy`) ->
order-N dynamics (:mod:`._dynamics`; sweeps by level, :mod:`._sweeps`, over runs of steps of one
block width, :mod:`._runs`; vmapped batches in cache-sized chunks, :mod:`._batching`)
with the dense reference (:mod:`._dense`) -> integration
(:mod:`._simulate`); closed loops through cut joints in :mod:`._loops`; flexible-body outputs
in :mod:`._deformation`.
"""

from ._xla import apply_xla_defaults as _apply_xla_defaults

_apply_xla_defaults()

from ._deformation import beam_strain, deflections, modal_energies, plate_strain
from ._flexible import Beam, FlexData, ModalBody, Plate, Tether
from ._dense import dense_bias, dense_forward_dynamics, dense_mass_matrix
from ._dynamics import (
    Dynamics, Energy, Loads, energy, forward_dynamics, inverse_dynamics, mass_matrix_t, points,
    transformation_matrix,
)
from ._loops import assemble, loop_residual, loop_velocity, project
from ._kinematics import body_velocities, kinematics, position_derivative
from ._model import Model, State, body_values, compile_scene, replace_body_param
from ._simulate import SimulationError, Trajectory, simulate, vector_field
from ._scene import (
    Body, CentralGravity, Cut, Fixed, Free, General, Joint, NoGravity, Prismatic, Revolute, Scene,
    SceneError, Spherical, UniformGravity, Universal,
)

__all__ = [
    "Beam", "FlexData", "ModalBody", "Plate", "Tether", "beam_strain", "deflections", "modal_energies", "plate_strain",
    "Cut", "assemble", "loop_residual", "loop_velocity", "project",
    "Body", "CentralGravity", "SimulationError", "Trajectory", "simulate", "vector_field", "Dynamics", "Energy", "Fixed", "Free", "General", "Joint", "Loads",
    "Model", "NoGravity", "Prismatic", "Revolute", "Scene", "SceneError", "Spherical", "State",
    "UniformGravity", "Universal", "body_values", "body_velocities", "compile_scene",
    "dense_bias", "dense_forward_dynamics", "dense_mass_matrix", "energy", "forward_dynamics",
    "inverse_dynamics", "kinematics", "mass_matrix_t", "transformation_matrix", "points", "position_derivative", "replace_body_param",
]
__version__ = "0.1.0"
