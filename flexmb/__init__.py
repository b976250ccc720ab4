"""flexmb: differentiable order-N dynamics of flexible multibody systems in tree topology (JAX).

The package is laid out as its pipeline (docs/architecture.md):

1. :mod:`flexmb.scene` — bodies, joints, cuts, gravity, flexible-body discretisation;
2. :mod:`flexmb.model` — :func:`compile_scene`: the scene in padded, level-ordered arrays;
3. :mod:`flexmb.core` — kinematics, energies, forces, the order-N elimination (traced);
4. dynamics, outputs, constraints and the dense reference (this namespace);
5. integration (:func:`simulate`, Diffrax);
6. applications: :mod:`flexmb.control` (motion profiles, joint PD laws, manoeuvres),
   :mod:`flexmb.identify` (fitting parameters to measured motion) and
   :mod:`flexmb.montecarlo` (batched dispersed rollouts and their statistics);
7. front doors: :mod:`flexmb.plot` (figures and animations), :mod:`flexmb.io` (scene files,
   robot import from URDF/MJCF, Pinocchio and MuJoCo conventions) and :mod:`flexmb.cli` (the
   ``flexmb`` command line);

with the performance machinery apart in :mod:`flexmb.perf` (:func:`cpu_defaults`). Importing
flexmb changes no global JAX or XLA state: call :func:`cpu_defaults` before the first JAX
computation for the XLA:CPU settings flexmb's speed is measured with, and
:func:`compile_cache` to keep compiled programs on disk for the next process.
"""

# 1. scene description
from .scene import (
    Scene, Body, Joint, Fixed, Revolute, Prismatic, Universal, Spherical, Free, General, Cut,
    NoGravity, UniformGravity, CentralGravity, Beam, Tether, Plate, ModalBody, FlexData, SceneError,
    FlexmbWarning, PhysicsWarning, AccuracyWarning,
)
# 2. compiled model
from .model import (compile_scene, Model, State, Loads, body_values, replace_body_param, body_param,
                    replace_prescribed_args, check_model)
# 3. kinematics
from .core import body_velocities, position_derivative
from ._outputs import kinematics  # (the core sweep, compiled for a call from Python)
# 4. run-time checks, dynamics, outputs, constraints, dense reference
from ._checks import SimulationError, runtime_checks
from ._dynamics import Dynamics, forward_dynamics, inverse_dynamics, mass_matrix_t, transformation_matrix
from ._outputs import Energy, energy, points, deflections, modal_energies, beam_strain, plate_strain
from ._constraints import assemble, project, loop_residual, loop_velocity
from ._dense import dense_forward_dynamics, dense_mass_matrix, dense_bias
from ._linear import Linearization, Modes, linearize, equilibrium, modes
# 5. integration
from ._simulate import simulate, vector_field, Trajectory
from ._solvers import RK4, Stiffness, solver_by_name, stiffness_estimate
from ._model_size import select_modes, ModeSelection  # how many modes a scene needs
# performance settings
from .perf import cpu_defaults, cpu_settings, compile_cache
# 6. applications (on the public API above)
from . import control
from . import identify
from . import montecarlo
# 7. front doors (pictures, files and robots; the command line is flexmb.cli)
from . import plot
from . import io

__all__ = [
    # 1. scene description
    "Scene", "Body", "Joint", "Fixed", "Revolute", "Prismatic", "Universal", "Spherical", "Free",
    "General", "Cut", "NoGravity", "UniformGravity", "CentralGravity", "Beam", "Tether", "Plate",
    "ModalBody", "FlexData", "SceneError", "FlexmbWarning", "PhysicsWarning", "AccuracyWarning",
    # 2. compiled model
    "compile_scene", "Model", "State", "Loads", "body_values", "replace_body_param",
    "body_param", "replace_prescribed_args", "check_model",
    # 3. kinematics
    "kinematics", "body_velocities", "position_derivative",
    # 4. run-time checks, dynamics, outputs, constraints, dense reference
    "SimulationError", "runtime_checks", "Dynamics", "forward_dynamics", "inverse_dynamics", "mass_matrix_t", "transformation_matrix",
    "Energy", "energy", "points", "deflections", "modal_energies", "beam_strain", "plate_strain",
    "assemble", "project", "loop_residual", "loop_velocity",
    "dense_forward_dynamics", "dense_mass_matrix", "dense_bias",
    "Linearization", "Modes", "linearize", "equilibrium", "modes",
    # 5. integration
    "simulate", "vector_field", "Trajectory", "select_modes", "ModeSelection",
    "RK4", "Stiffness", "solver_by_name", "stiffness_estimate",
    # performance settings
    "cpu_defaults", "cpu_settings", "compile_cache",
    # applications
    "control", "identify", "montecarlo",
    # front doors
    "plot", "io",
]
__version__ = "0.1.0"
