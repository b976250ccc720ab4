"""The compiled model: a scene laid out in padded, level-ordered arrays (FORMULATION §1).

Every per-body array has leading axes ``[L, W]`` (L steps, W lanes), flattened here to one
slot axis ``S = L * W`` (slot ``s = l * W + w``) so that non-recursive work is one ``vmap``
over slots and the recursive sweeps are a ``lax.scan`` over ``reshape(L, W, ...)``
(:mod:`flexmb._sweeps`). A step is a tree level, or, for a wide tree, a chunk of a level
(:func:`chunk_width`): every parent lies in an earlier step. A slot knows its body (or is
padding), its parent's slot and its joint.

Topology (indices, masks, names) is static; physical parameters (masses, centres of mass,
inertias, joint frames, spring and damper constants, point positions, gravity) are array leaves,
so ``jax.grad`` with respect to them works and changing their values does not recompile.

Per-slot coordinates are the six rigid joint coordinates of FORMULATION §2, ``q_j =
(t_1, t_2, t_3, eta_1, eta_2, eta_3)``: translations along ``trans_axes`` and rotations about
``rot_axes`` (or the local quaternion chart). Modal coordinates extend this vector (flexible
bodies) without changing the sweeps.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from typing import TYPE_CHECKING

from ._rotation import matrix_to_quat
from ._scene import CentralGravity, NoGravity, Scene, SceneError, UniformGravity

if TYPE_CHECKING:
    from ._loops import CutData

NDOF = 6  # rigid joint coordinates per body; a body's modal coordinates follow them


class Topology:
    """Static structure of a compiled model (hashed by identity: one per compiled scene)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)

    def __hash__(self):
        return id(self)

    def __eq__(self, other):
        return self is other


class Gravity(eqx.Module):
    """Gravity model as data: ``kind`` is ``"none"``, ``"uniform"`` or ``"central"``."""

    kind: str = eqx.field(static=True)
    g: jax.Array
    mu: jax.Array
    center: jax.Array


class State(eqx.Module):
    """The free coordinates ``q`` (quaternions take four entries) and their rates ``u``
    (a quaternion rotation's rate is the body-frame angular velocity, three entries)."""

    q: jax.Array
    u: jax.Array


class Model(eqx.Module):
    """A compiled scene. Build one with :func:`compile_scene`.

    Array leaves (slot axis ``S = L * W`` first; padding slots hold harmless values):
        mass [S], com [S,3], inertia [S,3,3] (about the centre of mass), joint_position [S,3],
        joint_orientation [S,3,3], trans_axes [S,3,3], rot_axes [S,3,3], stiffness [S,6],
        damping [S,6], rest [S,6], rest_quat [S,4], points [P,3], gravity.

    Flexible bodies (``n = topo.n_modes``, the most modes of any body; 0 for a rigid scene):
        modal_S1 [S,3,n], modal_A [S,3,3,n], modal_B [S,n,n,3,3] (inertia invariants of
        :func:`flexmb._flexible.invariants`), modal_stiffness, modal_damping [S,n,n],
        strain_weight [S,nq,c,c], strain_axial [S,nq,c,n], strain_slope [S,nq,2,n],
        strain_quad [S,c,2,2] (nonlinear strain quadrature, ``c`` strain components:
        :func:`flexmb._flexible.nonlinear_strain_energy`), strain_nonlinear [S] (1 or 0),
        attach_disp / attach_rot [S,3,n] (the parent's translation / rotation shapes at this
        slot's joint), point_modes [P,3,n].
        Padded modes (rigid bodies, or bodies with fewer modes) carry zeros.

    Cut joints (closed loops): ``cut`` (:class:`flexmb._loops.CutData`, one entry per cut).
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
    cut: "CutData"
    topo: Topology = eqx.field(static=True)

    # ---- sizes and names -------------------------------------------------------------------
    @property
    def n_bodies(self) -> int:
        return self.topo.n_bodies

    @property
    def body_names(self) -> tuple[str, ...]:
        return self.topo.body_names

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.topo.joint_names

    @property
    def point_names(self) -> tuple[str, ...]:
        return self.topo.point_names

    @property
    def nq(self) -> int:
        return self.topo.nq

    @property
    def nv(self) -> int:
        return self.topo.nv

    @property
    def levels(self) -> tuple[int, int]:
        """``(L, W)``: number of sweep steps (tree levels, or chunks of wide levels) and lanes."""
        return self.topo.L, self.topo.W

    # ---- states ----------------------------------------------------------------------------
    def coordinate_names(self) -> tuple[tuple[str, str], ...]:
        """``(joint, coordinate)`` of each entry of ``state.u``."""
        return self.topo.v_names

    def state(self, q=None, u=None, dtype=None) -> State:
        """Build a :class:`State` from ``{joint: {coordinate: value}}`` mappings (or flat arrays).

        Unnamed coordinates are zero (quaternions: identity). A quaternion coordinate takes
        ``(w, x, y, z)`` or a 3x3 rotation matrix; its rate is the body-frame angular velocity.
        """
        dtype = dtype or jnp.result_type(float)
        topo = self.topo
        qv = np.array(topo.q_default, dtype=float)
        uv = np.zeros(topo.nv)
        for vals, target, index, size in ((q, qv, topo.q_index, "q"), (u, uv, topo.v_index, "u")):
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
                    for (jn, cn), (i0, n) in index.items():
                        if n == 4:
                            nq = np.linalg.norm(target[i0:i0 + 4])
                            if nq < 1e-12:
                                raise SceneError(f"state: joint '{jn}' coordinate '{cn}' is a zero quaternion")
                            target[i0:i0 + 4] /= nq
                continue
            for jname, coords in vals.items():
                if jname not in topo.joint_names and jname not in topo.flex_names:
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
                        if (not np.all(np.isfinite(val)) or not np.allclose(val.T @ val, np.eye(3), atol=1e-9)
                                or np.linalg.det(val) < 0):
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

    def check_state(self, state: State) -> None:
        """Raise a :class:`SceneError` naming the field if ``state`` has the wrong shape."""
        if not isinstance(state, State):
            raise SceneError(f"expected a flexmb.State, got {type(state).__name__}")
        for field, n in (("q", self.nq), ("u", self.nv)):
            shape = jnp.shape(getattr(state, field))
            if shape[-1:] != (n,):
                raise SceneError(f"state: field '{field}' must have trailing shape ({n},), got {shape}")
        if jnp.shape(state.q)[:-1] != jnp.shape(state.u)[:-1]:
            raise SceneError(
                f"state: fields 'q' and 'u' have different batch shapes {jnp.shape(state.q)} / {jnp.shape(state.u)}"
            )

    def named(self, u_like) -> dict:
        """Split a ``u``-shaped vector (rates, efforts, accelerations) by joint and coordinate."""
        out = {}
        for (j, c), (i0, n) in self.topo.v_index.items():
            out.setdefault(j, {})[c] = u_like[..., i0] if n == 1 else u_like[..., i0:i0 + n]
        return out

    def effort(self, values: dict, dtype=None):
        """A ``u``-shaped joint effort vector from ``{joint: {coordinate: value}}``."""
        e = np.zeros(self.nv)
        for jname, coords in values.items():
            for cname, val in coords.items():
                key = (jname, cname)
                if key not in self.topo.v_index:
                    raise SceneError(f"effort: joint '{jname}' has no free coordinate '{cname}'")
                i0, n = self.topo.v_index[key]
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
            return self.topo.point_names.index(name)
        except ValueError:
            raise SceneError(f"unknown point '{name}' (points: {list(self.topo.point_names)})") from None

    def body_index(self, name: str) -> int:
        try:
            return self.topo.body_names.index(name)
        except ValueError:
            raise SceneError(f"unknown body '{name}' (bodies: {list(self.topo.body_names)})") from None


def chunk_width(widths, level_width=None) -> int:
    """The step width of the layout: tree levels wider than it are cut into several steps.

    ``level_width=None`` chooses by a cost model of a sweep, ``steps * (width + 1)`` (a step
    costs about one slot's work on top of its lanes, measured on chains): the best power of two
    from 8 up, if it saves more than a quarter against one step per level; otherwise no
    chunking (the widest level). A number forces that width."""
    wmax = max(widths)
    if level_width is not None:
        if isinstance(level_width, bool) or not isinstance(level_width, (int, np.integer)) or level_width < 1:
            raise SceneError(f"compile_scene: field 'level_width' must be a positive integer or None, "
                             f"got {level_width!r}")
        return min(int(level_width), wmax)
    cost = lambda c: sum(-(-w // c) for w in widths) * (c + 1)  # noqa: E731
    best = min((c for c in (2 ** k for k in range(3, 20)) if c < wmax), key=cost, default=wmax)
    return best if cost(best) < 0.75 * cost(wmax) else wmax


def compile_scene(scene: Scene, dtype=None, rigid_terms: str = "closed-form", level_width=None,
                  one_kernel="auto") -> Model:
    """Validate ``scene`` and lay it out in level-ordered padded arrays (FORMULATION §1).

    ``rigid_terms``: how a rigid scene's ``y_j = Mdot^t qtdot + M^t a - d(K - P)/dq^t`` is
    evaluated: ``"closed-form"`` (the Newton-Euler form derived from Eq. 16, default; fewer
    operations forward and in reverse mode) or ``"autodiff"`` (a jvp of
    ``jax.grad`` of the body's kinetic energy and ``jax.grad`` of its potential, the route
    flexible bodies always take). Both give the same numbers to round-off.

    ``level_width``: the width of a sweep step (:func:`chunk_width`; default automatic). Tree
    levels wider than it are cut into several steps, so a wide tree (a balanced binary tree, a
    star) is not padded to its widest level at every depth; the sweeps then carry every slot
    (:mod:`flexmb._sweeps`).

    ``one_kernel``: whether a single call of :func:`flexmb.forward_dynamics` on the CPU runs as
    one XLA kernel (:func:`flexmb._xla.single_kernel`): ``True``, ``False``, or ``"auto"``
    (default: rigid scenes only). A flexible scene runs ~1.4x faster per call as one kernel but
    compiles 1.3-3x longer (a 16-link chain holding one 8-mode beam: 378 -> 267 us per call,
    first call 6.2 -> 15.9 s; ``experiments/onekernel.py``); inside
    :func:`flexmb.simulate` the solver's own loop is compiled whole either way, so only
    calls made one by one from Python gain."""
    from ._flexible import FLEXIBLE_TYPES, invariants
    from ._loops import compile_cuts

    scene = scene.validated()
    if rigid_terms not in ("closed-form", "autodiff"):
        raise SceneError(f"compile_scene: field 'rigid_terms' must be 'closed-form' or 'autodiff', got {rigid_terms!r}")
    if one_kernel not in (True, False, "auto"):
        raise SceneError(f"compile_scene: field 'one_kernel' must be True, False or 'auto', got {one_kernel!r}")
    dtype = dtype or jnp.result_type(float)
    bodies = {b.name: b for b in scene.bodies}
    flex = {b.name: b.discretize() for b in scene.bodies if isinstance(b, FLEXIBLE_TYPES)}
    n_modes = max((fd.n_modes for fd in flex.values()), default=0)
    ndof = NDOF + n_modes
    nq_strain = max((fd.strain_weight.shape[0] for fd in flex.values()), default=0)
    n_strain = max((fd.strain_quad.shape[0] for fd in flex.values() if fd.strain_weight.shape[0]), default=0)
    body_names = tuple(b.name for b in scene.bodies)
    joint_of = {j.child: j for j in scene.joints}
    children = {name: [] for name in body_names}
    roots = []
    for b in body_names:  # keep scene order among siblings
        p = joint_of[b].parent
        (roots if p is None else children[p]).append(b)
    levels = [roots]
    while True:
        nxt = [c for b in levels[-1] for c in children[b]]
        if not nxt:
            break
        levels.append(nxt)
    width = chunk_width([len(lv) for lv in levels], level_width)
    chunked = width < max(len(lv) for lv in levels)
    if chunked:
        levels = [lv[i:i + width] for lv in levels for i in range(0, len(lv), width)]
    L, W = len(levels), max(len(lv) for lv in levels)
    S = L * W
    slot_of = {}
    for l, lv in enumerate(levels):
        for w, b in enumerate(lv):
            slot_of[b] = l * W + w

    mask = np.zeros(S, bool)
    parent = np.full(S, S, int)  # S = "no parent" (inertial frame)
    body_of_slot = np.full(S, -1, int)
    mass = np.ones(S)
    com = np.zeros((S, 3))
    inertia = np.tile(np.eye(3), (S, 1, 1))
    jpos = np.zeros((S, 3))
    jrot = np.tile(np.eye(3), (S, 1, 1))
    taxes = np.tile(np.eye(3), (S, 1, 1))
    raxes = np.tile(np.eye(3), (S, 1, 1))
    stiff = np.zeros((S, 6))
    damp = np.zeros((S, 6))
    rest = np.zeros((S, 6))
    rest_quat = np.tile([1.0, 0, 0, 0], (S, 1))
    free = np.zeros((S, ndof), bool)
    presc = np.zeros((S, ndof), bool)
    is_quat = np.zeros(S, bool)
    is_euler3 = np.zeros(S, bool)
    q_slot = np.full((S, ndof), -1, int)
    v_slot = np.full((S, ndof), -1, int)
    n = n_modes
    mS1, mA, mB = np.zeros((S, 3, n)), np.zeros((S, 3, 3, n)), np.zeros((S, n, n, 3, 3))
    mK, mC = np.zeros((S, n, n)), np.zeros((S, n, n))
    c = n_strain
    sw, sa = np.zeros((S, nq_strain, c, c)), np.zeros((S, nq_strain, c, n))
    ss, sP = np.zeros((S, nq_strain, 2, n)), np.zeros((S, c, 2, 2))
    snl = np.zeros(S)
    modal_pad = np.ones((S, n))
    att_d, att_r = np.zeros((S, 3, n)), np.zeros((S, 3, n))
    quat_slot = np.full(S, -1, int)
    q_default, v_names, q_index, v_index = [], [], {}, {}
    v_source = []  # for each u entry: (slot, k)
    prescribed = []  # (slot, k, fn, joint, coord)
    joint_names = []
    slot_of_joint = []

    for b in body_names:  # state layout follows the scene's body order
        j = joint_of[b]
        s = slot_of[b]
        joint_names.append(j.name)
        slot_of_joint.append(s)
        body = bodies[b]
        mask[s] = True
        body_of_slot[s] = body_names.index(b)
        if j.parent is not None:
            parent[s] = slot_of[j.parent]
        if b in flex:
            fd = flex[b]
            k = fd.n_modes
            mass[s], com[s], inertia[s] = fd.rigid_properties()
            S1, A, B = invariants(fd)
            mS1[s, :, :k], mA[s, :, :, :k], mB[s, :k, :k] = S1, A, B
            mK[s, :k, :k], mC[s, :k, :k] = fd.stiffness, fd.damping
            nqs, cs = fd.strain_weight.shape[0], fd.strain_quad.shape[0]
            if nqs:
                sw[s, :nqs, :cs, :cs], sa[s, :nqs, :cs, :k] = fd.strain_weight, fd.strain_axial
                ss[s, :nqs, :, :k], sP[s, :cs] = fd.strain_slope, fd.strain_quad
            snl[s] = float(fd.nonlinear)
            modal_pad[s, :k] = 0.0
        else:
            mass[s], com[s], inertia[s] = body.mass, body.com, body.inertia
        jpos[s], jrot[s] = j.position, j.orientation
        if j.parent in flex:
            fdp = flex[j.parent]
            try:
                Phi_a, Psi_a = fdp.shape_at(np.asarray(j.position, float))
            except SceneError as exc:
                raise SceneError(f"joint '{j.name}': {exc}") from None
            att_d[s, :, :fdp.n_modes], att_r[s, :, :fdp.n_modes] = Phi_a, Psi_a
        taxes[s], raxes[s] = np.asarray(j.trans_axes, float), np.asarray(j.rot_axes, float)
        is_quat[s] = j.uses_quaternion
        is_euler3[s] = (not j.uses_quaternion) and j.n_free_rot == 3
        for k in range(6):
            name = j.names[k]
            if not j.free[k]:
                continue
            if name in j.prescribed:
                presc[s, k] = True
                prescribed.append((s, k, j.prescribed[name], j.name, name))
                continue
            free[s, k] = True
            stiff[s, k] = j.stiffness.get(name, 0.0)
            damp[s, k] = j.damping.get(name, 0.0)
            rest[s, k] = j.rest.get(name, 0.0) if name != "rotation" else 0.0
        # state entries
        for k in range(6):
            if not free[s, k] or (is_quat[s] and k >= 3):
                continue
            q_index[(j.name, j.names[k])] = (len(q_default), 1)
            q_slot[s, k] = len(q_default)
            q_default.append(0.0)
            v_index[(j.name, j.names[k])] = (len(v_source), 1)
            v_slot[s, k] = len(v_source)
            v_names.append((j.name, j.names[k]))
            v_source.append((s, k))
        if is_quat[s]:
            q_index[(j.name, "rotation")] = (len(q_default), 4)
            quat_slot[s] = len(q_default)
            q_default += [1.0, 0.0, 0.0, 0.0]
            v_index[(j.name, "rotation")] = (len(v_source), 3)
            for k in range(3, 6):
                v_slot[s, k] = len(v_source)
                v_names.append((j.name, "rotation"))
                v_source.append((s, k))
            if "rotation" in j.rest:
                rest_quat[s] = np.asarray(j.rest["rotation"], float) if np.ndim(j.rest["rotation"]) == 1 \
                    else matrix_to_quat(j.rest["rotation"])
                rest_quat[s] /= np.linalg.norm(rest_quat[s])
        if b in flex:  # the body's modal coordinates follow its joint's, named (body, mode)
            for k, mname in enumerate(flex[b].mode_names):
                if (b, mname) in q_index:
                    raise SceneError(f"body '{b}': mode '{mname}' clashes with a coordinate of joint '{b}'")
                free[s, NDOF + k] = True
                q_index[(b, mname)] = (len(q_default), 1)
                q_slot[s, NDOF + k] = len(q_default)
                q_default.append(0.0)
                v_index[(b, mname)] = (len(v_source), 1)
                v_slot[s, NDOF + k] = len(v_source)
                v_names.append((b, mname))
                v_source.append((s, NDOF + k))

    point_names, point_slot, point_pos, point_modes = [], [], [], []
    for b in body_names:
        for pname, p in bodies[b].points.items():  # scene already validated
            point_names.append(pname)
            point_slot.append(slot_of[b])
            point_pos.append(p)
            pm = np.zeros((3, n))
            if b in flex:
                pm[:, :flex[b].n_modes] = flex[b].shape_at(np.asarray(p, float))[0]
            point_modes.append(pm)

    g = scene.gravity
    if isinstance(g, UniformGravity):
        grav = Gravity("uniform", jnp.asarray(g.g, dtype), jnp.asarray(0.0, dtype), jnp.zeros(3, dtype))
    elif isinstance(g, CentralGravity):
        grav = Gravity("central", jnp.zeros(3, dtype), jnp.asarray(g.mu, dtype), jnp.asarray(g.center, dtype))
    else:
        assert isinstance(g, NoGravity)
        grav = Gravity("none", jnp.zeros(3, dtype), jnp.asarray(0.0, dtype), jnp.zeros(3, dtype))

    cut_data, cut_static = compile_cuts(scene.cuts, slot_of, flex, n_modes, S, dtype)
    flex_slot = np.zeros(S, bool)  # the slot's body is flexible
    flex_slot[[slot_of[b] for b in flex]] = True
    # the slot's coordinate map involves modal coordinates (its body's or its parent's)
    parent_flexible = np.where(parent < S, flex_slot[np.minimum(parent, S - 1)], False)
    modal_path = flex_slot | parent_flexible
    constrained = mask[:, None] & ~free  # locked or prescribed coordinates carry multipliers
    constrained[:, NDOF:] = False  # padded modes are neither free nor constrained: inert
    # each slot's free coordinates as columns (the elimination's free basis, padded to the most)
    n_free = max(1, int(free.sum(1).max(initial=0)))
    free_idx = np.zeros((S, n_free), int)
    free_valid = np.zeros((S, n_free), bool)
    for s in range(S):
        cols = np.nonzero(free[s])[0]
        free_idx[s, :len(cols)], free_valid[s, :len(cols)] = cols, True
    from ._runs import level_runs

    runs = level_runs(L, W, ndof, NDOF, flex_slot, free.sum(1), chunked)
    topo = Topology(
        runs=runs, L=L, W=W, S=S, n_bodies=len(body_names), nq=len(q_default), nv=len(v_source),
        ndof=ndof, n_modes=n_modes, modal_pad=modal_pad, flex=flex, flex_names=tuple(flex),
        flex_parent=np.array([j.parent in flex for j in (joint_of[b] for b in body_names)]).any(),
        body_names=body_names, joint_names=tuple(joint_names), point_names=tuple(point_names),
        mask=mask, parent=parent, body_of_slot=body_of_slot,
        slot_of_body=np.array([slot_of[b] for b in body_names], int),
        free=free, prescribed_mask=presc, constrained=constrained, free_columns=(free_idx, free_valid),
        is_quat=is_quat, is_euler3=is_euler3, q_slot=q_slot, v_slot=v_slot, quat_slot=quat_slot,
        q_default=np.array(q_default), q_index=q_index, v_index=v_index, v_names=tuple(v_names),
        v_source=np.array(v_source, int).reshape(-1, 2), prescribed=tuple(prescribed),
        point_slot=np.array(point_slot, int), joint_slot=np.array(slot_of_joint, int),
        rotation_kind=("quat" if is_quat[mask].all() else "seq" if not is_quat[mask].any() else "mixed"),
        euler_joints=tuple((s, joint_names[body_of_slot[s]]) for s in np.nonzero(is_euler3)[0]),
        rigid_terms=rigid_terms, one_kernel=(n_modes == 0) if one_kernel == "auto" else bool(one_kernel),
        flex_slot=flex_slot, parent_flexible=parent_flexible,
        modal_path=modal_path, chunked=chunked,
        **cut_static,
    )
    f = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    return Model(
        mass=f(mass), com=f(com), inertia=f(inertia), joint_position=f(jpos),
        joint_orientation=f(jrot), trans_axes=f(taxes), rot_axes=f(raxes), stiffness=f(stiff),
        damping=f(damp), rest=f(rest), rest_quat=f(rest_quat),
        points=f(np.array(point_pos).reshape(-1, 3)), gravity=grav,
        modal_S1=f(mS1), modal_A=f(mA), modal_B=f(mB), modal_stiffness=f(mK), modal_damping=f(mC),
        strain_weight=f(sw), strain_axial=f(sa), strain_slope=f(ss), strain_quad=f(sP), strain_nonlinear=f(snl),
        attach_disp=f(att_d), attach_rot=f(att_r),
        point_modes=f(np.array(point_modes) if point_modes else np.zeros((0, 3, n))), cut=cut_data,
        topo=topo,
    )


def body_values(model: Model, slot_values):
    """Gather a slot-major array ``[S, ...]`` into scene body order ``[N, ...]``."""
    return slot_values[model.topo.slot_of_body]


def replace_body_param(model: Model, field: str, body: str, value) -> Model:
    """Return ``model`` with one body's (or its joint's) parameter replaced, e.g.
    ``replace_body_param(model, "mass", "link2", 2.0)``; differentiable in ``value``."""
    s = int(model.topo.slot_of_body[model.body_index(body)])
    return eqx.tree_at(lambda m: getattr(m, field), model, getattr(model, field).at[s].set(value))

