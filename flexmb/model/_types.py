"""Declared types of a compiled model: the static :class:`Topology` records, the array
leaves of :class:`Model`, and the inputs :class:`State` and :class:`Loads`.

Topology (indices, masks, names) is static; physical parameters (masses, centres of mass,
inertias, joint frames, spring and damper constants, point positions, gravity) are array leaves,
so ``jax.grad`` with respect to them works and changing their values does not recompile.

Per-slot coordinates are the six rigid joint coordinates of docs/formulation.md §2, ``q_j =
(t_1, t_2, t_3, eta_1, eta_2, eta_3)``: translations along ``trans_axes`` and rotations about
``rot_axes`` (or the local quaternion chart). Modal coordinates extend this vector (flexible
bodies) without changing the sweeps.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..scene import SceneError
from ..scene._frames import is_rotation, matrix_to_quat


NDOF = 6  # rigid joint coordinates per body; a body's modal coordinates follow them

#: How far a quaternion's norm may be from 1 in a :class:`State` given to the dynamics (wider
#: than round-off, so hand-typed values such as ``(0.7071, 0.7071, 0, 0)`` pass).
QUAT_NORM_TOL = 1e-3


def _record(cls):
    """A frozen record compared and hashed by identity: one per compiled scene, so that a
    model's static structure is a cheap, exact cache key for ``jit``."""
    return dataclasses.dataclass(frozen=True, eq=False)(cls)


@_record
class TreeLayout:
    """Where the bodies sit in the padded slot arrays (:mod:`flexmb.model._layout`); the one
    record the sweeps (:mod:`flexmb.core._tree`) read.

    Attributes:
        L, W, S: steps, lanes per step, slots ``S = L * W`` (slot ``s = l * W + w``).
        parent: ``[S]`` each slot's parent slot (``S``: the inertial frame).
        mask: ``[S]`` the slot holds a body (False: padding).
        chunked: wide levels are cut into several steps, so a parent may lie several steps
            back (the sweeps then carry every slot).
        runs: the runs of steps of one block width (:class:`flexmb.model.Run`).
    """

    L: int
    W: int
    S: int
    parent: np.ndarray
    mask: np.ndarray
    chunked: bool
    runs: tuple


@_record
class Names:
    """Names and slots of the scene's bodies, joints and points (scene order).

    Attributes:
        body_names, joint_names, point_names: in scene order (joint ``i`` is body ``i``'s).
        slot_of_body: ``[N]`` each body's slot; point_slot: ``[P]`` each point's body's slot.
    """

    body_names: tuple
    joint_names: tuple
    point_names: tuple
    slot_of_body: np.ndarray
    point_slot: np.ndarray

    @property
    def n_bodies(self) -> int:
        return len(self.body_names)


@_record
class StateIndex:
    """How the free state ``(q, u)`` maps onto the per-slot coordinates (docs/formulation.md
    §2, §5): ``ndof = 6 + n_modes`` coordinates per slot, each free, locked or prescribed.

    Attributes:
        nq, nv, ndof: entries of ``q`` and ``u``; coordinates per slot.
        q_index, v_index: ``{(joint, coordinate): (offset, size)}`` into ``q`` and ``u`` (a
            quaternion takes 4 entries of ``q`` and 3 of ``u``; modal coordinates are named
            ``(body, mode)``).
        v_names: ``(joint, coordinate)`` of each entry of ``u``; q_default: ``q`` at rest.
        q_slot, v_slot: ``[S, ndof]`` the ``q`` / ``u`` entry of each slot coordinate (-1: none);
            quat_slot: ``[S]`` offset of the slot's quaternion in ``q`` (-1: none).
        v_source: ``[nv, 2]`` the (slot, coordinate) of each ``u`` entry.
        is_quat: ``[S]`` the joint's rotation is a quaternion; rotation_kind: ``"quat"``,
            ``"seq"`` (every joint a sequence of axis rotations) or ``"mixed"``.
        free, prescribed_mask, constrained: ``[S, ndof]`` masks (constrained = locked or
            prescribed, the coordinates that carry multipliers).
        free_columns: ``([S, f], [S, f])`` each slot's free coordinates as columns, padded, and
            which are real (the elimination's free basis).
        prescribed: ``(slot, k, fn, joint, coordinate)`` of each prescribed coordinate.
        euler_joints: ``(slot, joint)`` of each 3-angle (Euler) rotation, checked for gimbal lock.
        quat_q, quat_u: ``[n_quat, 4]`` / ``[n_quat, 3]`` the ``q`` and ``u`` entries of each
            quaternion rotation; scalar_q, scalar_u: ``[k]`` the ``q`` and ``u`` entries of
            every other coordinate (``dq/dt = u`` there).
    """

    nq: int
    nv: int
    ndof: int
    q_index: dict
    v_index: dict
    v_names: tuple
    q_default: np.ndarray
    q_slot: np.ndarray
    v_slot: np.ndarray
    quat_slot: np.ndarray
    v_source: np.ndarray
    is_quat: np.ndarray
    rotation_kind: str
    free: np.ndarray
    prescribed_mask: np.ndarray
    constrained: np.ndarray
    free_columns: tuple
    prescribed: tuple
    euler_joints: tuple
    quat_q: np.ndarray
    quat_u: np.ndarray
    scalar_q: np.ndarray
    scalar_u: np.ndarray


@_record
class FlexLayout:
    """The flexible bodies (docs/formulation.md §3, §7).

    Attributes:
        n_modes: the most modal coordinates of any body (0: a rigid scene).
        data: ``{body: FlexData}`` their discretisations; names: their names.
        flexible_slots, rigid_slots: the slots with and without a flexible body (padding in the
            latter); parent_flexible: ``[S]`` the slot's parent is flexible;
            modal_path: either (the slot's coordinate map involves modal coordinates).
        modal_pad: ``[S, n_modes]`` 1 on padded (inert) modal coordinates.
        tethers: the :class:`flexmb.Tether` bodies (they cannot carry compression: the
            simulation checks their axial strain).
    """

    n_modes: int
    data: dict
    names: tuple
    flexible_slots: np.ndarray
    rigid_slots: np.ndarray
    parent_flexible: np.ndarray
    modal_path: np.ndarray
    modal_pad: np.ndarray
    tethers: tuple


@_record
class CutLayout:
    """The cut joints that close loops (docs/formulation.md §6).

    Attributes:
        names: cut joints; slot_a, slot_b: ``[C]`` slots of each cut's parent / child
            (``S``: the inertial frame).
        rows: ``[C, 9]`` which constraint rows (``flexmb.model._cuts.ROW_NAMES``) each cut
            locks; row_cut, row_k: ``[r]`` the cut and row of each active row; row_names:
            ``(cut, row)`` of each; n_rows: ``r``.
    """

    names: tuple
    slot_a: np.ndarray
    slot_b: np.ndarray
    rows: np.ndarray
    row_cut: np.ndarray
    row_k: np.ndarray
    row_names: tuple
    n_rows: int


class CutData(eqx.Module):
    """Cut-joint parameters (array leaves, ``C`` cuts, ``n`` modes): frame A on the parent
    (``pos_a``, ``rot_a``; ``Phi_a``, ``Psi_a`` its mode shapes at the frame point), frame B on
    the child (likewise), the joint's ``trans_axes`` / ``rot_axes`` and the Baumgarte gains
    ``[C, 2]``."""

    pos_a: jax.Array
    rot_a: jax.Array
    Phi_a: jax.Array
    Psi_a: jax.Array
    pos_b: jax.Array
    rot_b: jax.Array
    Phi_b: jax.Array
    Psi_b: jax.Array
    trans_axes: jax.Array
    rot_axes: jax.Array
    baumgarte: jax.Array


@_record
class Topology:
    """Static structure of a compiled model, as declared records (one per compiled scene).

    Attributes:
        tree: :class:`TreeLayout`; names: :class:`Names`; state: :class:`StateIndex`;
        flex: :class:`FlexLayout`; cuts: :class:`CutLayout`.
        rigid_terms: ``"closed-form"`` or ``"autodiff"`` (``compile_scene``).
        one_kernel: a single forward-dynamics call runs as one XLA:CPU kernel
            (``compile_scene(one_kernel=...)``; :func:`flexmb.perf.single_kernel`).
    """

    tree: TreeLayout
    names: Names
    state: StateIndex
    flex: FlexLayout
    cuts: CutLayout
    rigid_terms: str
    one_kernel: bool


class Gravity(eqx.Module):
    """Gravity model as data: ``kind`` is ``"none"``, ``"uniform"`` or ``"central"``."""

    kind: str = eqx.field(static=True)
    g: jax.Array
    mu: jax.Array
    center: jax.Array


def _as_float(x):
    """Lists, tuples and integer or boolean arrays as floating arrays (the default float
    dtype); floating arrays, tracers of them and anything else (``None``, ``vmap`` axis specs)
    as they are."""
    if isinstance(x, (list, tuple)):
        return jnp.asarray(x, jnp.result_type(float))
    dtype = getattr(x, "dtype", None)
    if dtype is not None and not jnp.issubdtype(dtype, jnp.inexact):
        return jnp.asarray(x, jnp.result_type(float))
    return x


class State(eqx.Module):
    """The free coordinates ``q`` (quaternions take four entries) and their rates ``u``
    (a quaternion rotation's rate is the body-frame angular velocity, three entries).

    Lists and integer arrays are converted to floating arrays; :meth:`Model.state` builds one
    from names."""

    q: jax.Array = eqx.field(converter=_as_float)
    u: jax.Array = eqx.field(converter=_as_float)


def _as_float_or_named(x):
    return x if isinstance(x, dict) else _as_float(x)


class Loads(eqx.Module):
    """Applied loads: joint efforts on the free coordinates (``u``-shaped), forces on named
    points ``[P, 3]`` and torques on bodies ``[N, 3]``, both in the inertial frame.

    Each may also be given by name: ``effort={joint: {coordinate: value}}`` (or ``{joint:
    value}`` for a joint with one free coordinate), ``point_force={point: [fx, fy, fz]}``,
    ``body_torque={body: [tx, ty, tz]}``; unnamed entries are zero. :meth:`Model.loads` turns
    them into arrays (the dynamics do so on entry)."""

    effort: jax.Array | dict | None = eqx.field(default=None, converter=_as_float_or_named)
    point_force: jax.Array | dict | None = eqx.field(default=None, converter=_as_float_or_named)
    body_torque: jax.Array | dict | None = eqx.field(default=None, converter=_as_float_or_named)


class Model(eqx.Module):
    """A compiled scene. Build one with :func:`compile_scene`.

    Array leaves (slot axis ``S = L * W`` first; padding slots hold harmless values):
        mass [S], com [S,3], inertia [S,3,3] (about the centre of mass), joint_position [S,3],
        joint_orientation [S,3,3], trans_axes [S,3,3], rot_axes [S,3,3], stiffness [S,6],
        damping [S,6], rest [S,6], rest_quat [S,4], points [P,3], gravity.

    Flexible bodies (``n = topo.flex.n_modes``, the most modes of any body; 0 for a rigid scene):
        modal_S1 [S,3,n], modal_A [S,3,3,n], modal_B [S,n,n,3,3] (inertia invariants of
        :func:`flexmb.scene._flexible.invariants`), modal_stiffness, modal_damping [S,n,n],
        strain_weight [S,nq,c,c], strain_axial [S,nq,c,n], strain_slope [S,nq,2,n],
        strain_quad [S,c,2,2] (nonlinear strain quadrature, ``c`` strain components:
        :func:`flexmb.core.nonlinear_strain_energy`), strain_nonlinear [S] (1 or 0),
        attach_disp / attach_rot [S,3,n] (the parent's translation / rotation shapes at this
        slot's joint), point_modes [P,3,n].
        Padded modes (rigid bodies, or bodies with fewer modes) carry zeros.

    Cut joints (closed loops): ``cut`` (:class:`CutData`, one entry per cut).

    Parameters of prescribed motions: ``prescribed_args``, ``{joint: pytree}`` for each joint
    given ``prescribed_args`` (:class:`flexmb.Joint`), the pytree's leaves as arrays of the
    model's dtype (an empty dict when no joint has them). Each prescribed function of such a
    joint is called as ``fn(t, model.prescribed_args[joint])``. They are traced leaves like the
    physical parameters: a new value (:func:`flexmb.replace_prescribed_args`) does not
    recompile, and ``jax.grad`` with respect to them works.
    """

    mass: jax.Array
    com: jax.Array
    inertia: jax.Array
    joint_position: jax.Array
    joint_orientation: jax.Array
    trans_axes: jax.Array
    rot_axes: jax.Array
    stiffness: jax.Array
    damping: jax.Array
    rest: jax.Array
    rest_quat: jax.Array
    points: jax.Array
    gravity: Gravity
    modal_S1: jax.Array
    modal_A: jax.Array
    modal_B: jax.Array
    modal_stiffness: jax.Array
    modal_damping: jax.Array
    strain_weight: jax.Array
    strain_axial: jax.Array
    strain_slope: jax.Array
    strain_quad: jax.Array
    strain_nonlinear: jax.Array
    attach_disp: jax.Array
    attach_rot: jax.Array
    point_modes: jax.Array
    cut: CutData
    prescribed_args: dict
    topo: Topology = eqx.field(static=True)

    # ---- sizes and names -------------------------------------------------------------------
    @property
    def n_bodies(self) -> int:
        return self.topo.names.n_bodies

    @property
    def body_names(self) -> tuple[str, ...]:
        return self.topo.names.body_names

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.topo.names.joint_names

    @property
    def point_names(self) -> tuple[str, ...]:
        return self.topo.names.point_names

    @property
    def nq(self) -> int:
        return self.topo.state.nq

    @property
    def nv(self) -> int:
        return self.topo.state.nv

    @property
    def levels(self) -> tuple[int, int]:
        """``(L, W)``: number of sweep steps (tree levels, or chunks of wide levels) and lanes."""
        return self.topo.tree.L, self.topo.tree.W

    # ---- states ----------------------------------------------------------------------------
    def coordinate_names(self) -> tuple[tuple[str, str], ...]:
        """``(joint, coordinate)`` of each entry of ``state.u``."""
        return self.topo.state.v_names

    @property
    def cut_names(self) -> tuple[str, ...]:
        return self.topo.cuts.names

    @property
    def cut_row_names(self) -> tuple[tuple[str, str], ...]:
        """``(cut joint, row)`` of each row of :func:`flexmb.loop_residual`."""
        return self.topo.cuts.row_names

    def q_names(self) -> tuple[tuple[str, str], ...]:
        """``(joint, coordinate)`` of each entry of ``state.q`` (a quaternion's four entries,
        and a flexible body's modes as ``(body, mode)``)."""
        out = [None] * self.nq
        for key, (i0, n) in self.topo.state.q_index.items():
            out[i0:i0 + n] = [key] * n
        return tuple(out)

    def _index(self, joint, coordinate, rate):
        index = self.topo.state.v_index if rate else self.topo.state.q_index
        if (joint, coordinate) not in index:
            avail = [c for (j, c) in index if j == joint]
            raise SceneError(f"joint '{joint}' has no free coordinate '{coordinate}' (has {avail})")
        i0, n = index[(joint, coordinate)]
        return slice(i0, i0 + n)

    def q_slice(self, joint: str, coordinate: str) -> slice:
        """Where a coordinate sits in ``state.q`` (four entries for a quaternion)."""
        return self._index(joint, coordinate, False)

    def u_slice(self, joint: str, coordinate: str) -> slice:
        """Where a coordinate's rate sits in ``state.u`` (and in efforts and accelerations)."""
        return self._index(joint, coordinate, True)

    def state_dict(self, state: State) -> dict:
        """``{"q": {joint: {coordinate: value}}, "u": {...}}`` of a state (NumPy values; a
        quaternion as ``(w, x, y, z)``), the inverse of ``model.state(**d)``."""
        check_state(self, state)
        out = {}
        for field, index in (("q", self.topo.state.q_index), ("u", self.topo.state.v_index)):
            x = np.asarray(getattr(state, field))
            d = out[field] = {}
            for (j, c), (i0, n) in index.items():
                d.setdefault(j, {})[c] = x[..., i0] if n == 1 else x[..., i0:i0 + n]
        return out

    def state(self, q=None, u=None, dtype=None) -> State:
        """Build a :class:`State` from ``{joint: {coordinate: value}}`` mappings (or flat arrays).

        Unnamed coordinates are zero (quaternions: identity). A quaternion coordinate takes
        ``(w, x, y, z)`` or a 3x3 rotation matrix; its rate is the body-frame angular velocity.
        """
        dtype = dtype or jnp.result_type(float)
        topo = self.topo
        qv = np.array(topo.state.q_default, dtype=float)
        uv = np.zeros(topo.state.nv)
        for vals, target, index, size in ((q, qv, topo.state.q_index, "q"), (u, uv, topo.state.v_index, "u")):
            if vals is None:
                continue
            if not isinstance(vals, dict):
                arr = np.asarray(vals, float)
                if arr.shape != target.shape:
                    raise SceneError(f"state: field '{size}' must have shape {target.shape}, got {arr.shape}")
                if not np.all(np.isfinite(arr)):
                    raise SceneError(f"state: field '{size}' contains NaN or inf")
                target[:] = arr
                if size == "q":
                    for qi in topo.state.quat_q:
                        nq = np.linalg.norm(target[qi])
                        if nq < 1e-12:
                            jn, cn = self.q_names()[qi[0]]
                            raise SceneError(f"state: joint '{jn}' coordinate '{cn}' is a zero quaternion")
                        target[qi] /= nq
                continue
            for jname, coords in vals.items():
                if jname not in topo.names.joint_names and jname not in topo.flex.names:
                    raise SceneError(f"state: unknown joint '{jname}' (and no flexible body has that name)")
                if not isinstance(coords, dict):
                    raise SceneError(f"state: joint '{jname}': give {{coordinate: value}}")
                for cname, val in coords.items():
                    key = (jname, cname)
                    if key not in index:
                        avail = [c for (j, c) in index if j == jname]
                        raise SceneError(
                            f"state: joint '{jname}' has no free coordinate '{cname}' (has {avail})"
                        )
                    i0, n = index[key]
                    try:
                        val = np.asarray(val, float)
                    except (TypeError, ValueError):
                        raise SceneError(
                            f"state: joint '{jname}' coordinate '{cname}' ({size}) must be numeric, got {val!r}"
                        ) from None
                    if size == "q" and n == 4 and val.shape == (3, 3):
                        if not is_rotation(val):
                            raise SceneError(
                                f"state: joint '{jname}' coordinate '{cname}': the 3x3 matrix is not a rotation"
                            )
                        val = matrix_to_quat(val)
                    val = val.reshape(-1)
                    if val.shape != (n,):
                        raise SceneError(
                            f"state: joint '{jname}' coordinate '{cname}' ({size}) needs {n} values, got {val.shape[0]}"
                        )
                    if not np.all(np.isfinite(val)):
                        raise SceneError(f"state: joint '{jname}' coordinate '{cname}' is not finite")
                    if size == "q" and n == 4:
                        if np.linalg.norm(val) < 1e-12:
                            raise SceneError(f"state: joint '{jname}' coordinate '{cname}' is a zero quaternion")
                        val = val / np.linalg.norm(val)
                    target[i0:i0 + n] = val
        return State(jnp.asarray(qv, dtype), jnp.asarray(uv, dtype))

    def check_state(self, state: State, values: bool = True) -> State:
        return check_state(self, state, values)

    def _check_state(self, state: State, values: bool = True) -> State:
        """``state`` if it fits the model, else a :class:`SceneError` naming the field (shape,
        dtype) and, with ``values`` and concrete arrays, the joint and coordinate of a NaN or
        inf entry or of a quaternion whose norm is not 1 (within :data:`QUAT_NORM_TOL`)."""
        if not isinstance(state, State):
            raise SceneError(f"expected a flexmb.State, got {type(state).__name__} "
                             "(build one with model.state(...) or flexmb.State(q, u))")
        for field, n in (("q", self.nq), ("u", self.nv)):
            x = getattr(state, field)
            if not hasattr(x, "dtype") or not hasattr(x, "shape"):
                raise SceneError(f"state: field '{field}' must be an array, got {type(x).__name__}")
            if not jnp.issubdtype(x.dtype, jnp.floating):
                raise SceneError(f"state: field '{field}' must be a real floating array, got dtype {x.dtype}")
            if x.shape[-1:] != (n,):
                raise SceneError(f"state: field '{field}' must have trailing shape ({n},), got {x.shape}")
        if state.q.shape[:-1] != state.u.shape[:-1]:
            raise SceneError(
                f"state: fields 'q' and 'u' have different batch shapes {state.q.shape} / {state.u.shape}"
            )
        if state.q.dtype != state.u.dtype:
            raise SceneError(f"state: fields 'q' and 'u' have different dtypes {state.q.dtype} / {state.u.dtype}")
        if values and not isinstance(state.q, jax.core.Tracer) and not isinstance(state.u, jax.core.Tracer):
            Model._check_state_values(self, np.asarray(state.q), np.asarray(state.u))
        return state

    def _check_state_values(self, q, u):
        for field, x, names in (("q", q, None), ("u", u, self.topo.state.v_names)):
            bad = ~np.isfinite(x)
            if bad.any():
                i = int(np.nonzero(bad.reshape(-1, x.shape[-1]).any(0))[0][0])
                j, c = (names or self.q_names())[i]
                raise SceneError(f"state: field '{field}' entry {i} (joint '{j}', coordinate '{c}') is NaN or inf")
        for qi in self.topo.state.quat_q:
            norm = np.linalg.norm(q[..., qi], axis=-1)
            if np.any(np.abs(norm - 1) > QUAT_NORM_TOL):
                j, c = self.q_names()[qi[0]]
                raise SceneError(f"state: joint '{j}' coordinate '{c}' is not a unit quaternion (norm "
                                 f"{float(np.ravel(norm)[np.argmax(np.abs(np.ravel(norm) - 1))]):.6g}); "
                                 "normalise it, or build the state with model.state(...)")

    def loads(self, loads: Loads | None, dtype=None) -> Loads | None:
        return resolve_loads(self, loads, dtype)

    def _loads(self, loads: Loads | None, dtype=None) -> Loads | None:
        """``loads`` with every field an array of the model's shapes (``effort [nv]``,
        ``point_force [P, 3]``, ``body_torque [N, 3]``): names resolved, lists converted,
        shapes checked (a :class:`SceneError` naming the field, joint, point or body)."""
        if loads is None:
            return None
        if not isinstance(loads, Loads):
            raise SceneError(f"loads: expected a flexmb.Loads, got {type(loads).__name__} "
                             "(e.g. flexmb.Loads(effort=...); controls must return one)")
        dtype = dtype or jnp.result_type(float)
        topo = self.topo
        out = {}
        for field, names, shape in (("effort", None, (topo.state.nv,)),
                                    ("point_force", topo.names.point_names, (len(topo.names.point_names), 3)),
                                    ("body_torque", topo.names.body_names, (topo.names.n_bodies, 3))):
            x = getattr(loads, field)
            if x is None:
                out[field] = None
                continue
            if isinstance(x, (int, float)):
                x = jnp.asarray(x, dtype)
            if isinstance(x, dict):
                x = self._named_effort(x, dtype) if field == "effort" else self._named_rows(field, x, names, dtype)
            elif not hasattr(x, "shape"):
                raise SceneError(f"loads: field '{field}' must be an array or a dict of names, got {type(x).__name__}")
            if tuple(x.shape) != shape:
                what = "point" if field == "point_force" else "body"
                hint = "" if field == "effort" else f" (one row per {what}: {list(names)})"
                raise SceneError(f"loads: field '{field}' must have shape {shape}, got {tuple(x.shape)}{hint}")
            if not jnp.issubdtype(x.dtype, jnp.floating):
                x = jnp.asarray(x, dtype)
            out[field] = x
        return Loads(**out)

    def _named_rows(self, field, values, names, dtype):
        rows = jnp.zeros((len(names), 3), dtype)
        for name, v in values.items():
            if name not in names:
                what = "point" if field == "point_force" else "body"
                plural = "points" if what == "point" else "bodies"
                raise SceneError(f"loads: field '{field}': unknown {what} '{name}' ({plural}: {list(names)})")
            v = jnp.asarray(v, dtype)
            if v.shape != (3,):
                raise SceneError(f"loads: field '{field}' entry '{name}' needs 3 values, got shape {v.shape}")
            rows = rows.at[names.index(name)].set(v)
        return rows

    def _named_effort(self, values, dtype):
        e = jnp.zeros(self.nv, dtype)
        for jname, coords in values.items():
            if not isinstance(coords, dict):
                avail = [c for (j, c) in self.topo.state.v_index if j == jname]
                if len(avail) != 1:
                    raise SceneError(f"loads: field 'effort': joint '{jname}' has free coordinates {avail}; "
                                     "give {coordinate: value}")
                coords = {avail[0]: coords}
            for cname, v in coords.items():
                sl = self._index(jname, cname, True)
                v = jnp.reshape(jnp.asarray(v, dtype), (-1,))
                if v.shape != (sl.stop - sl.start,):
                    raise SceneError(f"loads: field 'effort': joint '{jname}' coordinate '{cname}' needs "
                                     f"{sl.stop - sl.start} values, got {v.shape[0]}")
                e = e.at[sl].set(v)
        return e

    def named(self, u_like) -> dict:
        """Split a ``u``-shaped vector (rates, efforts, accelerations) by joint and coordinate."""
        out = {}
        for (j, c), (i0, n) in self.topo.state.v_index.items():
            out.setdefault(j, {})[c] = u_like[..., i0] if n == 1 else u_like[..., i0:i0 + n]
        return out

    def effort(self, values: dict, dtype=None):
        """A ``u``-shaped joint effort vector from ``{joint: {coordinate: value}}``."""
        e = np.zeros(self.nv)
        for jname, coords in values.items():
            for cname, val in coords.items():
                key = (jname, cname)
                if key not in self.topo.state.v_index:
                    raise SceneError(f"effort: joint '{jname}' has no free coordinate '{cname}'")
                i0, n = self.topo.state.v_index[key]
                try:
                    v = np.asarray(val, float).reshape(-1)
                except (TypeError, ValueError):
                    raise SceneError(f"effort: joint '{jname}' coordinate '{cname}' must be numeric") from None
                if v.shape != (n,):
                    raise SceneError(
                        f"effort: joint '{jname}' coordinate '{cname}' needs {n} values, got {v.shape[0]}"
                    )
                if not np.all(np.isfinite(v)):
                    raise SceneError(f"effort: joint '{jname}' coordinate '{cname}' is not finite")
                e[i0:i0 + n] = v
        return jnp.asarray(e, dtype or jnp.result_type(float))

    def point_index(self, name: str) -> int:
        try:
            return self.topo.names.point_names.index(name)
        except ValueError:
            raise SceneError(f"unknown point '{name}' (points: {list(self.topo.names.point_names)})") from None

    def joint_index(self, name: str) -> int:
        try:
            return self.topo.names.joint_names.index(name)
        except ValueError:
            raise SceneError(f"unknown joint '{name}' (joints: {list(self.topo.names.joint_names)})") from None

    def body_index(self, name: str) -> int:
        try:
            return self.topo.names.body_names.index(name)
        except ValueError:
            raise SceneError(f"unknown body '{name}' (bodies: {list(self.topo.names.body_names)})") from None


# Module-level forms of the checks the public functions run on every call: a bound method of an
# equinox Module costs tens of microseconds to look up (it is a pytree of the model).
def check_state(model: Model, state: State, values: bool = True) -> State:
    """:meth:`Model.check_state` as a function."""
    return Model._check_state(model, state, values)


def resolve_loads(model: Model, loads: Loads | None, dtype=None) -> Loads | None:
    """:meth:`Model.loads` as a function."""
    if loads is None:
        return None
    return Model._loads(model, loads, dtype)
