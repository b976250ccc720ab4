"""Scene files, field kinds: the validators of a field's TOML value (``k_number``, ``k_array``...:
the converted value, or :class:`BadValue` saying what was expected) and the tables of fields
and their kinds per entry (bodies, joints, laws, the manoeuvre)."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..scene import Beam, Body, ModalBody, Plate, Tether
from ._toml_messages import describe


class BadValue(Exception):
    """A value of the wrong kind (message says what was expected)."""


def is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def k_number(v):
    if not is_num(v):
        raise BadValue(f"expected a number, got {describe(v)}")
    return v


def k_int(v):
    if not isinstance(v, int) or isinstance(v, bool):
        raise BadValue(f"expected an integer, got {describe(v)}")
    return v


def k_str(v):
    if not isinstance(v, str):
        raise BadValue(f"expected a string, got {describe(v)}")
    return v


def k_name(v):
    if not isinstance(v, str) or not v:
        raise BadValue(f"expected a name (a non-empty string), got {describe(v)}")
    return v


def k_bool(v):
    if not isinstance(v, bool):
        raise BadValue(f"expected true or false, got {describe(v)}")
    return v


def _numeric_tree(v, what):
    if is_num(v):
        return
    if not isinstance(v, list):
        raise BadValue(f"expected {what}, got {describe(v)}")
    for x in v:
        _numeric_tree(x, what)


def k_array(v):
    """A (nested) array of numbers -> float ndarray (shape checked by the scene's validation)."""
    if not isinstance(v, list):
        raise BadValue(f"expected an array of numbers, got {describe(v)}")
    _numeric_tree(v, "an array of numbers")
    try:
        return np.array(v, dtype=float)
    except ValueError:
        raise BadValue("expected a rectangular array of numbers (rows of equal length)") from None


def k_number_or_array(v):
    return v if is_num(v) else k_array(v)


def k_numbers(v):
    """A number or a flat array of numbers (damping ratios) -> number or tuple."""
    if is_num(v):
        return v
    if not isinstance(v, list) or not all(is_num(x) for x in v):
        raise BadValue(f"expected a number or an array of numbers, got {describe(v)}")
    return tuple(v)


def k_pair(v):
    if not isinstance(v, list) or not all(is_num(x) for x in v):
        raise BadValue(f"expected an array of numbers, got {describe(v)}")
    return tuple(v)


def k_strings(v):
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise BadValue(f"expected an array of strings, got {describe(v)}")
    return tuple(v)


def k_bools6(v):
    if not isinstance(v, list) or not all(isinstance(x, bool) for x in v):
        raise BadValue(f"expected an array of six booleans, got {describe(v)}")
    return tuple(v)


def k_names6(v):
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise BadValue(f'expected an array of six names ("" for a locked slot), got {describe(v)}')
    return tuple(x or None for x in v)


def _table_of(kind):
    def check(v):
        if not isinstance(v, dict):
            raise BadValue(f"expected a table {{name = value}}, got {describe(v)}")
        out = {}
        for k, x in v.items():
            try:
                out[k] = kind(x)
            except BadValue as e:
                raise BadValue(f"entry '{k}': {e}") from None
        return out
    return check


def k_attachment_shapes(v):
    """A beam's ``attachment_shapes``: ``"auto"``, ``true``, ``false`` or an array of stations."""
    if isinstance(v, (str, bool)):
        return v
    if isinstance(v, list) and all(is_num(x) for x in v):
        return tuple(v)
    raise BadValue(f'expected "auto", true, false or an array of stations x, got {describe(v)}')


k_points = _table_of(k_number_or_array)
k_coord_numbers = _table_of(k_number)
k_coord_values = _table_of(k_number_or_array)


BODY_KINDS = {
    "name": k_name, "mass": k_number, "com": k_array, "inertia": k_number_or_array, "points": k_points,
    "length": k_number, "E": k_number, "G": k_number, "rho": k_number, "A": k_number, "Iy": k_number,
    "Iz": k_number, "J": k_number, "bending_y": k_int, "bending_z": k_int, "axial": k_int, "torsion": k_int,
    "boundary": k_str, "strain": k_str, "damping_ratio": k_numbers, "rayleigh": k_pair, "quadrature": k_int,
    "attachment_shapes": k_attachment_shapes,
    "a": k_number, "b": k_number, "h": k_number, "nu": k_number, "modes_x": k_int, "modes_y": k_int,
    "membrane_x": k_int, "membrane_y": k_int, "positions": k_array, "masses": k_array, "shapes": k_array,
    "stiffness": k_array, "rotation_shapes": k_array, "mode_names": k_strings,
}
BODY_TYPES = {"body": Body, "beam": Beam, "tether": Tether, "plate": Plate, "modal": ModalBody}

FRAME_FIELDS = ("position", "orientation", "trans_axes", "rot_axes")
EFFECT_FIELDS = ("stiffness", "damping", "rest", "prescribed", "prescribed_args")
JOINT_FIELDS = {
    "fixed": (), "revolute": ("axis",), "prismatic": ("axis",), "universal": ("axis1", "axis2"),
    "spherical": ("euler",), "free": ("euler",), "general": ("translations", "rotations", "euler"),
    "joint": ("free", "names", "quaternion", "kind"),
}
JOINT_KINDS = {
    "name": k_name, "type": k_str, "parent": k_name, "child": k_name, "position": k_array,
    "orientation": k_array, "trans_axes": k_array, "rot_axes": k_array, "axis": k_array, "axis1": k_array,
    "axis2": k_array, "euler": k_bool, "translations": k_str, "rotations": k_str, "free": k_bools6,
    "names": k_names6, "quaternion": k_bool, "kind": k_str, "stiffness": k_coord_numbers,
    "damping": k_coord_numbers, "rest": k_coord_values, "child_position": k_array,
    "child_orientation": k_array, "baumgarte": k_pair,
}
LAW_KINDS = {"joint": k_name, "coordinate": k_name, "kp": k_number, "kd": k_number, "feedforward": k_number,
             "limit": k_number}
MANOEUVRE_KINDS = {"description": k_str, "t1": k_number, "n_save": k_int, "rtol": k_number, "atol": k_number,
                   "solver": k_str}


TUPLE_FIELDS = ("times", "values")  # the array fields of the profiles (Waypoints)


def fields_of(cls):
    return [f.name for f in dataclasses.fields(cls)]

