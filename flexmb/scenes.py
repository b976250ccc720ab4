"""Ready-made scenes: chains, balanced binary trees, stars, random trees, a four-bar loop, a
beam on a spinning hub, a flexible appendage on a slewing hub (:func:`appendage`, with
:func:`slew_torque`) and a chain with two beams, and :func:`forest` to set several scenes
side by side as one.

Used by the demo, the benchmarks and the tests; each returns a :class:`flexmb.Scene`.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .control import JointPD, Manoeuvre, SmoothStep
from .model import Loads, State, body_param
from .scene import (
    Beam, Body, CentralGravity, Cut, Fixed, Free, General, NoGravity, Prismatic, Revolute, Scene, SceneError, Spherical,
    UniformGravity, Universal,
)

JOINT_TYPES = ("revolute", "prismatic", "universal", "spherical", "general", "fixed", "free")


def _link(name, length=1.0, mass=1.0, radius=0.05):
    """A slender uniform rod along local -z from the joint (a hanging link)."""
    Ixx = mass * (3 * radius**2 + length**2) / 12
    Izz = mass * radius**2 / 2
    return Body(name, mass, com=(0.0, 0.0, -length / 2), inertia=np.diag([Ixx, Ixx, Izz]),
                points={f"{name}_tip": (0.0, 0.0, -length)})


def chain(n: int, length=1.0, mass=1.0, axis=(0.0, 1.0, 0.0), gravity=9.81, damping=0.0) -> Scene:
    """``n`` identical rods hanging from hinges about ``axis`` (a planar n-pendulum)."""
    bodies = [_link(f"link{i}", length, mass) for i in range(n)]
    joints = [Revolute(f"hinge{i}", None if i == 0 else f"link{i-1}", f"link{i}", axis,
                       position=(0.0, 0.0, 0.0 if i == 0 else -length),
                       damping=damping or None)
              for i in range(n)]
    g = UniformGravity((0.0, 0.0, -gravity)) if gravity else NoGravity()
    return Scene(bodies, joints, g)


def binary_tree(n: int, length=1.0, mass=1.0, gravity=9.81) -> Scene:
    """A balanced binary tree of ``n`` rods: body ``i``'s parent is ``(i - 1) // 2``; children
    hang from the parent's tip on hinges about alternating axes."""
    bodies = [_link(f"b{i}", length, mass) for i in range(n)]
    joints = []
    for i in range(n):
        if i == 0:
            joints.append(Revolute("j0", None, "b0", (0.0, 1.0, 0.0)))
        else:
            p = (i - 1) // 2
            side = 1.0 if i % 2 else -1.0
            joints.append(Revolute(f"j{i}", f"b{p}", f"b{i}", (0.0, 1.0, 0.0) if i % 2 else (1.0, 0.0, 0.0),
                                   position=(0.1 * side, 0.0, -length)))
    return Scene(bodies, joints, UniformGravity((0.0, 0.0, -gravity)) if gravity else NoGravity())


def star(n: int, gravity=0.0) -> Scene:
    """A free-floating hub with ``n - 1`` hinged arms around it (a wide, shallow tree)."""
    hub = Body("hub", 10.0, inertia=np.diag([5.0, 5.0, 8.0]))
    bodies, joints = [hub], [Free("base", "hub")]
    for i in range(n - 1):
        ang = 2 * np.pi * i / max(n - 1, 1)
        pos = (np.cos(ang), np.sin(ang), 0.0)
        bodies.append(_link(f"arm{i}", 1.0, 0.5))
        joints.append(Revolute(f"h{i}", "hub", f"arm{i}", (-np.sin(ang), np.cos(ang), 0.0), position=pos))
    return Scene(bodies, joints, UniformGravity((0.0, 0.0, -gravity)) if gravity else NoGravity())


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def random_body(name, rng) -> Body:
    """A body with random mass, centre of mass and a physically valid, non-diagonal inertia."""
    pts = rng.normal(size=(6, 3)) * rng.uniform(0.1, 0.6, size=3)
    w = rng.uniform(0.2, 1.0, size=6)
    m = float(w.sum())
    c = (w[:, None] * pts).sum(0) / m
    r = pts - c
    I = sum(wi * ((ri @ ri) * np.eye(3) - np.outer(ri, ri)) for wi, ri in zip(w, r))
    I = I + 0.01 * m * np.eye(3)  # finite-size points: strictly positive definite
    offset = rng.normal(size=3) * 0.3
    return Body(name, m, com=c + offset, inertia=I, points={f"{name}_p": rng.normal(size=3)})


def random_joint(kind, name, parent, child, rng, spring=True):
    pos = rng.normal(size=3) * 0.5
    R = random_rotation(rng)
    k = dict(stiffness=float(rng.uniform(0, 3)) if spring else None,
             damping=float(rng.uniform(0, 0.5)) if spring else None)
    if kind == "revolute":
        return Revolute(name, parent, child, rng.normal(size=3), position=pos, orientation=R, **k)
    if kind == "prismatic":
        return Prismatic(name, parent, child, rng.normal(size=3), position=pos, orientation=R, **k)
    if kind == "universal":
        a1 = rng.normal(size=3)
        a1 /= np.linalg.norm(a1)
        a2 = np.cross(a1, rng.normal(size=3))
        return Universal(name, parent, child, a1, a2, position=pos, orientation=R, **k)
    if kind == "spherical":
        return Spherical(name, parent, child, position=pos, orientation=R, **k)
    if kind == "general":
        tr = "".join(c for c in "xyz" if rng.uniform() < 0.4)
        ro = "".join(c for c in "xyz" if rng.uniform() < 0.5)
        return General(name, parent, child, translations=tr, rotations=ro, position=pos, orientation=R)
    if kind == "fixed":
        return Fixed(name, parent, child, position=pos, orientation=R)
    if kind == "free":
        return Free(name, child, parent, position=pos, orientation=R)
    raise ValueError(kind)


def random_tree(n: int, seed=0, topology="random", kinds=JOINT_TYPES, root="free",
                gravity=(0.0, 0.0, -9.81)) -> Scene:
    """A random tree of ``n`` random bodies; ``topology`` is "random", "chain", "binary" or
    "star"; joints drawn from ``kinds``, the root joint of type ``root``."""
    rng = np.random.default_rng(seed)
    bodies, joints = [], []
    for i in range(n):
        bodies.append(random_body(f"b{i}", rng))
        if i == 0:
            parent = None
        elif topology == "chain":
            parent = f"b{i-1}"
        elif topology == "binary":
            parent = f"b{(i - 1) // 2}"
        elif topology == "star":
            parent = "b0"
        else:
            parent = f"b{int(rng.integers(0, i))}"
        kind = root if i == 0 else kinds[int(rng.integers(0, len(kinds)))]
        joints.append(random_joint(kind, f"j{i}", parent, f"b{i}", rng))
    return Scene(bodies, joints, UniformGravity(gravity) if gravity is not None else NoGravity())


def four_bar(a=1.0, b=3.0, c=2.5, d=3.0, crank_speed=None, gravity=9.81, mass=1.0,
             flexible_coupler=None, cut="planar", baumgarte=(10.0, 10.0)) -> Scene:
    """Planar four-bar linkage in the x-y plane (hinges about z): crank ``a`` hinged at the
    origin, coupler ``b`` on the crank's tip, rocker ``c`` hinged at ``(d, 0, 0)``, the loop
    closed by a cut joint ``"pin"`` between the coupler's tip and the rocker's tip. The defaults
    (1, 3, 2.5, 3) are a Grashof crank-rocker. Links are uniform rods along their local x.

    Args:
        crank_speed: if given, the crank angle is prescribed as ``crank_speed * t``.
        flexible_coupler: a :class:`flexmb.Beam` of length ``b`` to use as the coupler.
        cut: ``"planar"`` locks the in-plane translations only (two rows; a planar loop's other
            constraints are implied), ``"revolute"`` a full hinge (five rows: redundant here).
    """
    def rod(name, L):
        return Body(name, mass, com=(L / 2, 0.0, 0.0),
                    inertia=np.diag([1e-4 * mass, mass * L * L / 12, mass * L * L / 12]),
                    points={f"{name}_tip": (L, 0.0, 0.0)})

    coupler = flexible_coupler if flexible_coupler is not None else rod("coupler", b)
    presc = (lambda t: crank_speed * t) if crank_speed is not None else None
    joints = [Revolute("j_crank", None, "crank", (0.0, 0.0, 1.0), prescribed=presc),
              Revolute("j_coupler", "crank", coupler.name, (0.0, 0.0, 1.0), position=(a, 0.0, 0.0)),
              Revolute("j_rocker", None, "rocker", (0.0, 0.0, 1.0), position=(d, 0.0, 0.0))]
    if cut == "planar":
        cj = General("pin", coupler.name, "rocker", translations="z", rotations="xyz", position=(b, 0.0, 0.0))
    elif cut == "revolute":
        cj = Revolute("pin", coupler.name, "rocker", (0.0, 0.0, 1.0), position=(b, 0.0, 0.0))
    else:
        raise ValueError(cut)
    g = UniformGravity((0.0, -gravity, 0.0)) if gravity else NoGravity()
    return Scene([rod("crank", a), coupler, rod("rocker", c)], joints, g,
                 cuts=[Cut(cj, position=(c, 0.0, 0.0), baumgarte=baumgarte)])


#: aluminium (Young's modulus Pa, density kg/m^3) and the section of the ready-made beams
#: (a 2 cm square bar: area m^2, second moments m^4)
ALUMINIUM = {"E": 7.0e10, "rho": 2700.0}
BAR = {"A": 4.0e-4, "Iy": 1.33e-8, "Iz": 1.33e-8}
#: a 50 mm x 4 mm strip, 4 mm thick along y (a soft boom: it bends in the x-y plane)
STRIP = {"A": 2.0e-4, "Iy": 4.17e-8, "Iz": 2.67e-10}


def hub_beam(bending=3, axial=3, length=2.0, spin_acceleration=1.0, hub_inertia=None) -> Scene:
    """A ``length`` m aluminium cantilever (2 cm square bar; ``bending`` shapes bending along
    ``y``, ``axial`` axial shapes) clamped to a hub that turns about ``z``: the hub angle is
    prescribed, ``0.5 * spin_acceleration * t**2`` (a constant spin-up), unless
    ``hub_inertia`` is given, in which case the hub is a free rigid body of that polar inertia
    on a free hinge. Point ``"tip"`` at the free end. No gravity."""
    beam = Beam("beam", length, **ALUMINIUM, **BAR, bending_y=bending, bending_z=0, axial=axial,
                points={"tip": length})
    if hub_inertia is None:
        hub = Revolute("hub", None, "beam", (0.0, 0.0, 1.0),
                       prescribed={"angle": lambda t: 0.5 * spin_acceleration * t**2})
        return Scene([beam], [hub], NoGravity())
    disc = Body("disc", 10.0, inertia=np.diag([hub_inertia / 2, hub_inertia / 2, hub_inertia]))
    return Scene([disc, beam], [Revolute("hub", None, "disc", (0.0, 0.0, 1.0)), Fixed("clamp", "disc", "beam")],
                 NoGravity())


def appendage(bending=2, length=2.0, tip_mass=0.5, hub_inertia=10.0, radius=0.5,
              damping_ratio=(0.02, 0.01), section=None) -> Scene:
    """A flexible appendage on a slewing spacecraft hub (no gravity): rigid ``"hub"`` (polar
    inertia ``hub_inertia``) on the free hinge ``"hub"`` about ``z``; a ``length`` m aluminium
    cantilever ``"beam"`` (default :data:`STRIP`, a 50 x 4 mm strip whose clamped frequencies
    are 0.82 and 5.1 Hz at 2 m; ``bending`` shapes bending along ``y``,
    in the slew plane; modal ``damping_ratio``) clamped at ``radius`` on the hub (joint
    ``"root"``); a rigid ``"tip"`` body of ``tip_mass`` kg clamped at its free end (joint
    ``"tip_clamp"``). Points ``"tip"`` and ``"mid"`` on the beam. Slew it with
    :func:`slew_torque` as ``controls``."""
    sec = dict(STRIP if section is None else section)
    z = np.broadcast_to(np.asarray(damping_ratio, float), (bending,)) if np.ndim(damping_ratio) == 0 else \
        np.asarray(damping_ratio, float)[:bending]
    if z.size < bending:
        z = np.concatenate([z, np.full(bending - z.size, z[-1] if z.size else 0.0)])
    hub = Body("hub", 50.0, inertia=np.diag([hub_inertia / 2, hub_inertia / 2, hub_inertia]))
    beam = Beam("beam", length, **ALUMINIUM, **sec, bending_y=bending, bending_z=0, axial=0,
                damping_ratio=tuple(z.tolist()), points={"tip": length, "mid": length / 2})
    r = 0.02
    tip = Body("tip", tip_mass, inertia=np.diag([0.4, 0.2, 0.2]) * tip_mass * r**2)
    joints = [Revolute("hub", None, "hub", (0.0, 0.0, 1.0)),
              Fixed("root", "hub", "beam", position=(radius, 0.0, 0.0)),
              Fixed("tip_clamp", "beam", "tip", position=(length, 0.0, 0.0))]
    return Scene([hub, beam, tip], joints, NoGravity())


def slew_torque(t, state, args):
    """Hub torque of :func:`appendage`: one sine period ``args["torque"] sin(2 pi t / T)`` for
    ``t < T = args["duration"]`` (accelerate, then brake), zero after; a ``controls`` function."""
    T = args["duration"]
    tau = jnp.where(t < T, args["torque"] * jnp.sin(2 * jnp.pi * t / T), 0.0)
    return Loads(effort={"hub": tau})


def beam_chain(bending=2, axial=1, length=1.0, gravity=9.81) -> Scene:
    """A chain of four links along ``x`` on hinges about ``y``, alternately rigid rods and
    aluminium beams (``bending`` shapes along ``z``, in the swing plane, and ``axial``
    shapes): rod, beam, rod, beam, each ``length`` m, starting horizontal and falling under
    gravity ``-z``. Point ``"tip"`` at the last beam's end."""
    bodies, joints = [], []
    for i in range(4):
        name = f"link{i}"
        if i % 2 == 0:
            bodies.append(Body(name, 1.0, com=(length / 2, 0.0, 0.0),
                               inertia=np.diag([1e-4, length**2 / 12, length**2 / 12])))
        else:
            bodies.append(Beam(name, length, **ALUMINIUM, **BAR, bending_y=0, bending_z=bending, axial=axial,
                               points={"tip": length} if i == 3 else {}))
        joints.append(Revolute(f"hinge{i}", None if i == 0 else f"link{i-1}", name, (0.0, 1.0, 0.0),
                               position=(0.0 if i == 0 else length, 0.0, 0.0)))
    return Scene(bodies, joints, UniformGravity((0.0, 0.0, -gravity)) if gravity else NoGravity())


def random_state(model, seed=0, scale=1.0):
    """Random coordinates and rates (quaternions random unit) for a compiled model."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=model.nq) * scale
    for qi in model.topo.state.quat_q:
        v = rng.normal(size=4)
        q[qi] = v / np.linalg.norm(v)
    u = rng.normal(size=model.nv) * scale
    return State(jnp.asarray(q), jnp.asarray(u))


def forest(parts: dict) -> Scene:
    """Several independent scenes as one (a forest: one root per part and no coupling), e.g. to
    compile and check many small systems at once. Every body, joint and point name of part
    ``key`` is prefixed with ``"key/"``. The parts must share their gravity and have no cut
    joints."""
    if not parts:
        raise SceneError("forest: no parts")
    gravity = {repr(sc.gravity) for sc in parts.values()}
    if len(gravity) != 1:
        raise SceneError(f"forest: the parts {list(parts)} have different gravity: {sorted(gravity)}")
    bodies, joints = [], []
    for key, sc in parts.items():
        if sc.cuts:
            raise SceneError(f"forest: part '{key}' has cut joints")
        pre = lambda name: None if name is None else f"{key}/{name}"  # noqa: E731
        for b in sc.bodies:
            bodies.append(dataclasses.replace(b, name=pre(b.name),
                                              points={pre(k): v for k, v in dict(b.points).items()}))
        for j in sc.joints:
            joints.append(dataclasses.replace(j, name=pre(j.name), parent=pre(j.parent), child=pre(j.child)))
    return Scene(bodies, joints, next(iter(parts.values())).gravity)


# --------------------------------------------------------------------------------------------
# The seed paper's example (Section IV, Fig. 3): the space-station-based mobile remote
# manipulator system
# --------------------------------------------------------------------------------------------

#: gravitational parameter of the Earth (m^3/s^2) and the orbit radius of :func:`mrms`
#: (6371 km mean Earth radius + 400 km, the space station's typical altitude)
MU_EARTH = 3.986004418e14
MRMS_ORBIT_RADIUS = 6_771_000.0
#: SSRMS boom: carbon-fibre tube, 0.35 m outer diameter, 4.5 mm wall (thin-wall section)
SSRMS_BOOM = {"E": 1.0e11, "A": float(np.pi * 0.35 * 0.0045), "Iy": float(np.pi / 8 * 0.35**3 * 0.0045),
              "Iz": float(np.pi / 8 * 0.35**3 * 0.0045)}


def mrms(bending=2, boom_length=7.0) -> Scene:
    """The mobile remote manipulator system on a space station in orbit (the seed paper's
    Section IV and Fig. 3): a platform ``B1`` in a circular orbit (central gravity, gravity
    gradient included), a mobile base translating along it, a two-link manipulator with
    flexible links ``B2, B3`` and, at its end, a dexterous end effector carrying two small
    two-link robots ``(B4, B6)`` and ``(B5, B7)``.

    Tree (joint: parent -> child; the paper's constrained translations: only the platform and
    the base translate, every other joint turns):

    * ``orbit`` (free, quaternion): inertial frame -> ``platform``;
    * ``rail`` (prismatic along the platform's ``x``): ``platform`` -> ``base``;
    * ``shoulder`` (revolute about ``z``): ``base`` -> ``boom1`` (flexible, ``bending`` shapes
      in the slew plane);
    * ``elbow`` (revolute about ``z``): ``boom1`` -> ``boom2`` (flexible);
    * ``wrist`` (fixed): ``boom2`` -> ``effector`` (the end effector's body);
    * ``left_shoulder``, ``right_shoulder`` (revolute about ``z``): ``boom2`` -> ``left1``,
      ``right1``; ``left_elbow``, ``right_elbow``: ``left1`` -> ``left2``, ``right1`` ->
      ``right2``.

    The paper's joint 2 (translation on ``B1`` and slew) is split into the rail and the
    shoulder, so that the mobile base's mass does not turn with the arm; the two small robots
    hang on ``B3`` as in Fig. 3, with the end effector's body welded to it.

    Numbers (public figures of the space station's Mobile Servicing System; the derived ones
    say how):

    * platform: 420 000 kg, 109 m x 73 m (NASA, *International Space Station facts and
      figures*); inertia of a uniform 109 m x 73 m plate of that mass (derived:
      ``I_x = m 73^2 / 12``, ``I_y = m 109^2 / 12``, ``I_z = I_x + I_y``); orbit 400 km
      altitude, circular (:data:`MRMS_ORBIT_RADIUS`), platform in the local-vertical frame
      (``x`` along the velocity, ``z`` to the Earth) and turning with it;
    * mobile base: 1 450 kg, 5.7 m x 4.5 m x 2.9 m (CSA, *Mobile Base System*); it rides the
      truss rail on the Mobile Transporter, whose top speed is 2.5 cm/s (NASA);
    * manipulator: Canadarm2 (SSRMS), 17.6 m long, 1 800 kg, 0.35 m booms (CSA,
      *Canadarm2*): two ``boom_length`` = 7 m carbon-fibre booms (:data:`SSRMS_BOOM`,
      E = 100 GPa) of 300 kg each (density smeared over the tube, wiring and joint housings
      included); the remaining 1 200 kg in the joints: 600 kg of shoulder joints in the base,
      600 kg of wrist joints in the end effector's body;
    * end effector: Dextre (SPDM), 1 662 kg, two 3.35 m seven-joint arms (CSA, *Dextre*):
      a 1 062 kg body (plus the 600 kg wrist, above) and two planar two-link arms of
      1.675 m, 150 kg links (uniform rods), 0.6 m either side of the boom's axis.

    Points: ``"tip"`` (boom2's free end), ``"elbow_point"`` (boom1's free end) and
    ``"left_hand"``, ``"right_hand"`` (the small robots' ends). No joint springs; drive the
    joints with :func:`mrms_manoeuvre`'s controllers; the orbit is the initial state's
    (:func:`mrms_orbit_state`).
    """
    L = float(boom_length)
    rod = 1.675
    m_plat = 420_000.0
    platform = Body("platform", m_plat, inertia=np.diag([m_plat * 73.0**2 / 12, m_plat * 109.0**2 / 12,
                                                         m_plat * (73.0**2 + 109.0**2) / 12]))
    m_base = 1450.0 + 600.0
    base = Body("base", m_base, com=(0.0, 0.0, -1.45),
                inertia=np.diag([m_base * (4.5**2 + 2.9**2) / 12, m_base * (5.7**2 + 2.9**2) / 12,
                                 m_base * (5.7**2 + 4.5**2) / 12]))
    rho = 300.0 / (L * SSRMS_BOOM["A"])
    boom1 = Beam("boom1", L, rho=rho, **SSRMS_BOOM, bending_y=bending, bending_z=0, axial=0,
                 damping_ratio=0.005, points={"elbow_point": L})
    boom2 = Beam("boom2", L, rho=rho, **SSRMS_BOOM, bending_y=bending, bending_z=0, axial=0,
                 damping_ratio=0.005, points={"tip": L})
    m_eff = 1062.0 + 600.0
    effector = Body("effector", m_eff, com=(1.0, 0.0, 0.0),
                    inertia=np.diag([m_eff * 1.2**2 / 6, m_eff * (2.0**2 + 1.2**2) / 12,
                                     m_eff * (2.0**2 + 1.2**2) / 12]))

    def link(name, hand=None):
        I = 150.0 * rod**2 / 12
        return Body(name, 150.0, com=(rod / 2, 0.0, 0.0), inertia=np.diag([0.5, I, I]),
                    points={hand: (rod, 0.0, 0.0)} if hand else {})

    z = (0.0, 0.0, 1.0)
    bodies = [platform, base, boom1, boom2, effector, link("left1"), link("right1"),
              link("left2", "left_hand"), link("right2", "right_hand")]
    joints = [
        Free("orbit", "platform"),
        Prismatic("rail", "platform", "base", (1.0, 0.0, 0.0), position=(0.0, 0.0, -3.0)),
        Revolute("shoulder", "base", "boom1", z, position=(0.0, 0.0, -2.9)),
        Revolute("elbow", "boom1", "boom2", z, position=(L, 0.0, 0.0)),
        Fixed("wrist", "boom2", "effector", position=(L, 0.0, 0.0)),
        Revolute("left_shoulder", "boom2", "left1", z, position=(L, 0.6, 0.0)),
        Revolute("right_shoulder", "boom2", "right1", z, position=(L, -0.6, 0.0)),
        Revolute("left_elbow", "left1", "left2", z, position=(rod, 0.0, 0.0)),
        Revolute("right_elbow", "right1", "right2", z, position=(rod, 0.0, 0.0)),
    ]
    return Scene(bodies, joints, CentralGravity(MU_EARTH))


def mrms_orbit_state(orbit_radius=MRMS_ORBIT_RADIUS):
    """The ``orbit`` joint's initial coordinates and rates for :func:`mrms`: at
    ``(r, 0, 0)`` with the circular velocity ``sqrt(mu / r)`` along ``+y``, attitude in the
    local-vertical frame (body ``x`` along the velocity, ``z`` to the Earth, ``y`` opposite to
    the orbit normal ``+z``) and turning with it at the orbital rate ``n = sqrt(mu / r^3)``
    (body angular velocity ``(0, -n, 0)``). Returns ``(q0, u0)`` entries for the joint."""
    r = float(orbit_radius)
    v, n = np.sqrt(MU_EARTH / r), np.sqrt(MU_EARTH / r**3)
    R = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: body x, y, z
    q = {"x": r, "y": 0.0, "z": 0.0, "rotation": R}
    u = {"x": 0.0, "y": v, "z": 0.0, "rotation": [0.0, -n, 0.0]}
    return q, u


def lvlh_attitude(t, orbit_radius=MRMS_ORBIT_RADIUS):
    """The local-vertical frame of :func:`mrms_orbit_state` at time ``t`` (``[..., 3, 3]``,
    columns its axes in inertial coordinates): the initial one turned by ``n t`` about ``+z``."""
    n = np.sqrt(MU_EARTH / float(orbit_radius) ** 3)
    a = n * np.asarray(t, float)
    c, s = np.cos(a), np.sin(a)
    Rz = np.zeros(np.shape(a) + (3, 3))
    Rz[..., 0, 0], Rz[..., 0, 1], Rz[..., 1, 0], Rz[..., 1, 1], Rz[..., 2, 2] = c, -s, s, c, 1.0
    R0 = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    return Rz @ R0


def mrms_manoeuvre(t1=60.0, n_save=301, orbit_radius=MRMS_ORBIT_RADIUS):
    """The default manoeuvre of :func:`mrms` (a :class:`flexmb.control.Manoeuvre`): in orbit,
    the arm starts with the elbow bent 90 degrees; over ``5 s .. 35 s`` the shoulder slews
    0 -> 30 degrees and the elbow 90 -> 45 degrees, the base moves 0.5 m along the rail over
    ``0 .. 40 s`` (the commanded move peaks at 2.3 cm/s, the Mobile Transporter's top speed being
    2.5 cm/s; the arm's reaction on the base makes the base's own peak faster), and the small
    robots swing their shoulders +-30 degrees over ``10 .. 30 s``; then everything holds and
    the structure settles until ``t1``. Each joint has a PD law ``kp = J w^2``,
    ``kd = 2 J w`` (critically damped) for the rigid arm's inertia ``J`` about the joint in
    the initial configuration and ``w = 0.3 rad/s`` (rail: 3 700 kg; shoulder:
    1.9e5 kg m^2; elbow: 8.6e4 kg m^2), ``w = 1 rad/s`` on the small robots (600 and
    140 kg m^2), with actuator limits (rail 500 N, arm joints 2 000 N m, small robots
    200 N m). With the booms' modes free, the shoulder and elbow dampers also act on the
    little inertia at each boom's root: a fast, strongly damped mode that sets an explicit
    solver's step (the run is stiff; an implicit solver, e.g. ``solver="Kvaerno5"``, takes far
    fewer steps but compiles much longer)."""
    q0_orbit, u0_orbit = mrms_orbit_state(orbit_radius)
    deg = np.pi / 180
    # PD gains for the loop frequency w (rad/s) and damping ratio zeta on the inertia J the
    # joint drives (kg m^2 or kg): kp = J w^2, kd = 2 zeta J w. A high kd on a joint that
    # carries a flexible link adds a fast, strongly damped mode (the damper against the
    # link's root, where little inertia sits): kd / J_root sets an explicit solver's step.
    def gains(J, w, zeta=1.0):
        return dict(kp=J * w**2, kd=2 * zeta * J * w)

    laws = [
        JointPD("rail", SmoothStep(0.0, 0.5, 0.0, 40.0), **gains(3.7e3, 0.3), limit=500.0),
        JointPD("shoulder", SmoothStep(0.0, 30 * deg, 5.0, 35.0), **gains(1.9e5, 0.3), limit=2000.0),
        JointPD("elbow", SmoothStep(90 * deg, 45 * deg, 5.0, 35.0), **gains(8.6e4, 0.3), limit=2000.0),
        JointPD("left_shoulder", SmoothStep(0.0, 30 * deg, 10.0, 30.0), **gains(600.0, 1.0), limit=200.0),
        JointPD("right_shoulder", SmoothStep(0.0, -30 * deg, 10.0, 30.0), **gains(600.0, 1.0), limit=200.0),
        JointPD("left_elbow", 0.0, **gains(140.0, 1.0), limit=200.0),
        JointPD("right_elbow", 0.0, **gains(140.0, 1.0), limit=200.0),
    ]
    return Manoeuvre(laws=laws, q0={"orbit": q0_orbit, "elbow": {"angle": 90 * deg}},
                     u0={"orbit": u0_orbit}, t1=t1, n_save=n_save,
                     description="slew the arm (shoulder 0->30 deg, elbow 90->45 deg), move the base 0.5 m, "
                                 "swing the small robots; settle")


def mrms_outputs(model, traj, manoeuvre=None, orbit_radius=MRMS_ORBIT_RADIUS) -> dict:
    """What :func:`mrms_manoeuvre` is judged by, from a :class:`flexmb.Trajectory` on
    :func:`mrms` (NumPy floats):

    * ``platform_attitude_error_deg``: the largest angle between the platform's attitude and
      the local-vertical frame (:func:`lvlh_attitude`) it started in, i.e. the attitude
      disturbance the arm's motion causes (no attitude control on the platform);
    * ``platform_rate_error``: the largest deviation (rad/s) of the platform's body angular
      velocity from the orbital rate;
    * ``momentum_exchange``: the largest change (N m s) of the platform's own angular momentum
      ``R I omega`` about its centre of mass: what the arm and base took from it or gave it;
    * ``final_tracking_error``: the largest joint coordinate's distance from its law's target
      at the end (rad or m), for the laws of ``manoeuvre`` (default :func:`mrms_manoeuvre`).

    A failed run (``traj.status != 0``) is refused: its numbers would stop at the failure.
    """
    if int(np.asarray(traj.status)):
        raise SceneError(f"mrms_outputs: the run failed ({traj.failure()}); its outputs would stop there")
    ts = np.asarray(traj.ts, float)
    ok = np.all(np.isfinite(np.asarray(traj.q)), -1)
    ts = ts[ok]
    i = list(traj.body_names).index("platform")
    R = np.asarray(traj.body_attitude)[ok, i]
    dR = np.linalg.norm(R - lvlh_attitude(ts, orbit_radius), axis=(-2, -1))
    angle = 2 * np.arcsin(np.clip(dR / (2 * np.sqrt(2)), 0.0, 1.0))  # |R - R'|_F = 2 sqrt(2) sin(angle / 2)
    o0, nrot = traj.v_index[("orbit", "rotation")]
    w = np.asarray(traj.u)[ok, o0:o0 + nrot]
    n = np.sqrt(MU_EARTH / float(orbit_radius) ** 3)
    I = np.asarray(body_param(model, "inertia", "platform"))
    h = np.einsum("tij,jk,tk->ti", R, I, w)
    out = {"platform_attitude_error_deg": float(np.degrees(angle.max())),
           "platform_rate_error": float(np.abs(w - np.array([0.0, -n, 0.0])).max()),
           "momentum_exchange": float(np.linalg.norm(h - h[0], axis=-1).max())}
    man = mrms_manoeuvre() if manoeuvre is None else manoeuvre
    errs = []
    for law in man.laws:
        (k, _), = [v for key, v in traj.q_index.items() if key[0] == law.joint]
        errs.append(abs(float(law.target(ts[-1])) - float(np.asarray(traj.q)[ok][-1, k])))
    out["final_tracking_error"] = float(max(errs))
    return out
