"""Run-time numerics (stage 3), traced by JAX: the stage functions of one evaluation of the
dynamics, for the dynamics, the dense reference and the outputs (and for profiling them):

kinematics (:func:`joint_coordinates`, :func:`poses`, :func:`kinematics`) -> energies
(:func:`slot_energy_terms`) -> forces and the ``J`` operators (:func:`dynamics_terms`) -> the
order-N elimination (:func:`tree_solve`), with the cut-joint terms (:func:`cut_terms`). Every
recursion over the tree goes through :mod:`._tree`, the one module that knows the layout's
steps, lanes and runs (:class:`Blocks`)."""

from ._elimination import Factors, cut_solve, factor, free_basis, sweep, tree_solve
from ._energy import (
    autodiff_energy_terms, body_kinetic_energy, body_potential_energy, chart_mass_matrix,
    deformed_mass_properties, flexible_kinetic_energy, gravity_potential, joint_generalized_forces,
    nonlinear_strain_energy, rayleigh_power, rigid_energy_terms, slot_energies, slot_energy_terms, spring_energy,
    spring_potential, strain_energy,
)
from ._forces import (
    Terms, apply_J_inv_T, apply_J_T, dynamics_terms, effort_slots, external_qt_forces, free_part,
    reactions, with_free,
)
from ._kinematics import (
    JointCoordinates, Kinematics, body_velocities, joint_coordinates, kinematics, linear_sweep,
    point_kinematics, poses, position_derivative,
)
from ._loops import CutTerms, cut_terms, cut_wrench, loop_residual_from_poses, row_accelerations, row_gains, unit_forces
from ._rotation import quat_multiply, quat_to_matrix
from ._tree import Blocks

__all__ = [
    "JointCoordinates", "Kinematics", "joint_coordinates", "poses", "kinematics", "linear_sweep",
    "point_kinematics", "body_velocities", "position_derivative",
    "slot_energy_terms", "slot_energies", "rigid_energy_terms", "autodiff_energy_terms", "chart_mass_matrix",
    "body_kinetic_energy", "body_potential_energy", "flexible_kinetic_energy", "gravity_potential",
    "deformed_mass_properties", "strain_energy", "nonlinear_strain_energy", "spring_potential",
    "spring_energy", "joint_generalized_forces", "rayleigh_power",
    "Terms", "dynamics_terms", "apply_J_inv_T", "apply_J_T", "external_qt_forces", "effort_slots",
    "free_part", "with_free", "reactions",
    "Factors", "factor", "sweep", "tree_solve", "free_basis", "cut_solve",
    "CutTerms", "cut_terms", "cut_wrench", "loop_residual_from_poses", "row_accelerations",
    "row_gains", "unit_forces",
    "quat_to_matrix", "quat_multiply",
    "Blocks",
]
