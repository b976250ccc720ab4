"""flexmb: differentiable order-N dynamics of flexible multibody systems in tree topology (JAX).

The package is laid out as its pipeline (docs/architecture.md):

1. :mod:`flexmb.scene` — bodies, joints, cuts, gravity, flexible-body discretisation;
2. :mod:`flexmb.model` — :func:`compile_scene`: the scene in padded, level-ordered arrays;
3. :mod:`flexmb.core` — kinematics, energies, forces, the order-N elimination (traced);
4. dynamics, outputs, constraints and the dense reference (this namespace);
5. integration (:func:`simulate`, Diffrax);

with the performance machinery apart in :mod:`flexmb.perf` (:func:`cpu_defaults`). Importing
flexmb changes no global JAX or XLA state: call :func:`cpu_defaults` before the first JAX
computation for the XLA:CPU settings flexmb's speed is measured with.
"""

from ._constraints import assemble, loop_residual, loop_velocity, project
from ._dense import dense_bias, dense_forward_dynamics, dense_mass_matrix
from ._dynamics import Dynamics, forward_dynamics, inverse_dynamics, mass_matrix_t, transformation_matrix
from ._outputs import Energy, beam_strain, deflections, energy, modal_energies, plate_strain, points
from ._simulate import SimulationError, Trajectory, simulate, vector_field
from .core import body_velocities, kinematics, position_derivative
from .model import Loads, Model, State, body_values, compile_scene, replace_body_param
from .perf import cpu_defaults, cpu_settings
from .scene import (
    Beam, Body, CentralGravity, Cut, Fixed, FlexData, Free, General, Joint, ModalBody, NoGravity, Plate,
    Prismatic, Revolute, Scene, SceneError, Spherical, Tether, UniformGravity, Universal,
)

__all__ = [
    # 1. scene description
    "Scene", "Body", "Joint", "Fixed", "Revolute", "Prismatic", "Universal", "Spherical", "Free",
    "General", "Cut", "NoGravity", "UniformGravity", "CentralGravity", "Beam", "Tether", "Plate",
    "ModalBody", "FlexData", "SceneError",
    # 2. compiled model
    "compile_scene", "Model", "State", "Loads", "body_values", "replace_body_param",
    # 3. kinematics
    "kinematics", "body_velocities", "position_derivative",
    # 4. dynamics, outputs, constraints, dense reference
    "Dynamics", "forward_dynamics", "inverse_dynamics", "mass_matrix_t", "transformation_matrix",
    "Energy", "energy", "points", "deflections", "modal_energies", "beam_strain", "plate_strain",
    "assemble", "project", "loop_residual", "loop_velocity",
    "dense_forward_dynamics", "dense_mass_matrix", "dense_bias",
    # 5. integration
    "simulate", "vector_field", "Trajectory", "SimulationError",
    # performance settings
    "cpu_defaults", "cpu_settings",
]
__version__ = "0.1.0"
