"""The compiled model (stage 2): :func:`compile_scene` lays a validated scene out in padded,
level-ordered arrays; :class:`Model` holds them (array leaves) with its static
:class:`Topology` (declared records: tree layout, names, state index, flexible and cut
layout); :class:`State` and :class:`Loads` are the inputs of the dynamics."""

from ._compile import body_values, compile_scene
from ._cuts import ROW_NAMES
from ._params import BODY_FIELDS, body_param, check_model, replace_body_param, replace_prescribed_args
from ._layout import MAX_RUNS, MIN_NARROW, Run, chunk_width, level_runs, width_weight
from ._types import (
    NDOF, QUAT_NORM_TOL, check_state, resolve_loads, CutData, CutLayout, FlexLayout, Gravity, Loads, Model, Names, State, StateIndex,
    Topology, TreeLayout,
)

__all__ = [
    "compile_scene", "Model", "State", "Loads", "body_values", "replace_body_param",
    "body_param", "replace_prescribed_args", "check_model", "BODY_FIELDS",
    "Topology", "TreeLayout", "Names", "StateIndex", "FlexLayout", "CutLayout", "CutData", "Gravity",
    "check_state", "resolve_loads", "NDOF", "QUAT_NORM_TOL", "ROW_NAMES", "Run", "chunk_width", "level_runs", "width_weight", "MAX_RUNS", "MIN_NARROW",
]
