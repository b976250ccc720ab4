"""File and robot I/O (the scene's front doors): scene files (TOML: :func:`save_scene`,
:func:`load_scene`, :func:`check_scene_file`; docs/scene_files.md), robot descriptions read into a
:class:`flexmb.Scene` (:func:`from_urdf`, :func:`from_mjcf`), and the conversion of states, efforts and
accelerations between flexmb's conventions and Pinocchio's and MuJoCo's (docs/robots.md)."""

from ._conventions import (
    from_mujoco, from_mujoco_acceleration, from_mujoco_effort, from_pinocchio, from_pinocchio_acceleration,
    from_pinocchio_effort, to_mujoco, to_mujoco_acceleration, to_mujoco_effort, to_pinocchio,
    to_pinocchio_acceleration, to_pinocchio_effort,
)
from ._mjcf import from_mjcf
from ._urdf import ROOT_JOINT, from_urdf, rpy_matrix
from ._toml_read import check_scene_file, load_scene, loads_scene
from ._toml_types import FORMAT, ArgsProfile, SceneFile, SceneFileError
from ._toml_write import dumps_scene, save_scene

__all__ = [
    "from_urdf", "from_mjcf", "ROOT_JOINT", "rpy_matrix",
    "to_pinocchio", "from_pinocchio", "to_pinocchio_effort", "from_pinocchio_effort",
    "to_pinocchio_acceleration", "from_pinocchio_acceleration",
    "to_mujoco", "from_mujoco", "to_mujoco_effort", "from_mujoco_effort",
    "to_mujoco_acceleration", "from_mujoco_acceleration",
    "save_scene", "dumps_scene", "load_scene", "loads_scene", "check_scene_file", "SceneFile", "SceneFileError",
    "ArgsProfile", "FORMAT",
]
