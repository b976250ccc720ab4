"""Outputs: energies, named points and, for flexible bodies, deflections of named points, modal
energies and beam and plate strains.

With ``delta`` a body's modal coordinates and ``Phi(r)`` its shapes (docs/formulation.md §3):

* deflection of a named point relative to the undeformed body frame: ``Phi(r) delta`` (body
  axes), and in inertial axes ``T Phi(r) delta``;
* modal energies: the deformation kinetic energy ``1/2 deltadot^T M deltadot`` and the strain
  energy ``U(delta)`` of Eq. 18 per flexible body;
* beam strain at station ``x``: axial strain ``eps = u' + (v'^2 + w'^2)/2`` (or ``u'`` with the
  linear model), curvatures ``v''`` and ``w''``, twist rate ``theta'``, and the largest surface
  bending strain ``|v''| c_y + |w''| c_z`` for given fibre distances;
* plate strain at a mid-plane point ``(x, y)``: von Karman membrane strains
  ``eps_m = (u_x + w_x^2/2, v_y + w_y^2/2, u_y + v_x + w_x w_y)`` (linear parts with the linear
  model), curvatures ``kappa = (w_xx, w_yy, 2 w_xy)`` and the strain ``eps_m - z kappa`` of the
  fibre at height ``z`` (Kirchhoff).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .core import Kinematics, joint_coordinates, kinematics as _kinematics, point_kinematics, poses, slot_energies, spring_energy, strain_energy
from ._checks import checked
from .model import NDOF, Model, State, check_state
from .scene import SceneError


class Energy(eqx.Module):
    """Kinetic and potential energy (gravity, joint springs and strain); ``total`` their sum."""

    kinetic: jax.Array
    potential: jax.Array

    @property
    def total(self):
        return self.kinetic + self.potential


@checked
def kinematics(model: Model, state: State, t=0.0, accelerations: bool = True) -> Kinematics:
    """Poses, joint blocks, velocities and (with ``accelerations``) the ``Jdot qdot`` terms of
    every slot (:func:`flexmb.core.kinematics`, Eqs. 6-12), compiled: a call from Python runs
    one program, not the sweep operation by operation."""
    check_state(model, state)
    return _kinematics(model, state, t, accelerations)


@checked
def energy(model: Model, state: State, t=0.0) -> Energy:
    """Kinetic and potential (gravity + joint springs) energy of the system."""
    check_state(model, state)
    return energy_from_kinematics(model, _kinematics(model, state, t, accelerations=False))


def energy_from_kinematics(model: Model, kin) -> Energy:
    """:func:`energy` from the kinematics (``kin.a`` unused)."""
    topo = model.topo
    K, P = slot_energies(model, kin)
    mask = jnp.asarray(topo.tree.mask)
    return Energy(jnp.sum(jnp.where(mask, K, 0.0)),
                  jnp.sum(jnp.where(mask, P, 0.0)) + spring_energy(model, kin.coords))


@checked
def points(model: Model, state: State, t=0.0):
    """Inertial positions and velocities of the named points, ``([P,3], [P,3])``."""
    check_state(model, state)
    return point_kinematics(model, _kinematics(model, state, t, accelerations=False))


@checked
def deflections(model: Model, state: State, t=0.0):
    """Deflection ``Phi(r) delta`` of every named point in its body's (undeformed) frame, and the
    same in inertial axes: ``([P, 3], [P, 3])``. Zero on rigid bodies."""
    check_state(model, state)
    topo = model.topo
    if not topo.flex.n_modes:
        z = jnp.zeros((len(topo.names.point_names), 3), state.q.dtype)
        return z, z
    c = joint_coordinates(model, state, t)
    T, _ = poses(model, c.q, c.quat)
    s = topo.names.point_slot
    local = jnp.einsum("pin,pn->pi", model.point_modes, c.q[s, NDOF:])
    return local, jnp.einsum("pij,pj->pi", T[s], local)


@checked
def modal_energies(model: Model, state: State, t=0.0) -> dict:
    """``{body: (kinetic, strain)}`` of every flexible body: ``1/2 deltadot^T M deltadot``
    (the deformation rate alone) and the strain energy."""
    check_state(model, state)
    topo = model.topo
    c = joint_coordinates(model, state, t)
    out = {}
    for b in topo.flex.names:
        s = int(topo.names.slot_of_body[model.body_index(b)])
        M = jnp.trace(model.modal_B[s], axis1=-2, axis2=-1)
        dd = c.qd[s, NDOF:]
        out[b] = (0.5 * dd @ (M @ dd), strain_energy(model, s, c.q[s, NDOF:]))
    return out


def beam_strain(model: Model, state: State, body: str, x: float, fibre=(0.0, 0.0), t=0.0) -> dict:
    """Strains of beam (or tether) ``body`` at station ``x``: ``axial``, ``curvature_y`` (``v''``),
    ``curvature_z`` (``w''``), ``twist`` (``theta'``) and ``surface`` = ``|axial| + |v''| c_y +
    |w''| c_z`` for fibre distances ``fibre = (c_y, c_z)``."""
    topo = model.topo
    if body not in topo.flex.data:
        raise SceneError(f"beam_strain: body '{body}' is not flexible (flexible: {list(topo.flex.names)})")
    fd = topo.flex.data[body]
    if fd.kind != "beam":
        raise SceneError(f"beam_strain: body '{body}' is a {fd.kind} body, not a beam or tether"
                         + (" (use plate_strain)" if fd.kind == "plate" else ""))
    if not (0.0 <= float(x) <= fd.length):
        raise SceneError(f"beam_strain: station x = {x} is off body '{body}' [0, {fd.length}]")
    check_state(model, state)
    sh = {k: jnp.asarray(v, state.q.dtype) for k, v in fd.strain_shapes(float(x)).items()}
    s = int(topo.names.slot_of_body[model.body_index(body)])
    n = fd.n_modes
    d = joint_coordinates(model, state, t).q[s, NDOF:NDOF + n]
    eps = sh["du"] @ d
    if fd.nonlinear:
        eps = eps + 0.5 * ((sh["dv"] @ d) ** 2 + (sh["dw"] @ d) ** 2)
    ky, kz, tw = sh["ddv"] @ d, sh["ddw"] @ d, sh["dtheta"] @ d
    cy, cz = (float(v) for v in np.asarray(fibre, float))
    return {"axial": eps, "curvature_y": ky, "curvature_z": kz, "twist": tw,
            "surface": jnp.abs(eps) + jnp.abs(ky) * cy + jnp.abs(kz) * cz}


def plate_strain(model: Model, state: State, body: str, point, z: float = 0.0, t=0.0) -> dict:
    """Strains of plate ``body`` at mid-plane point ``point = (x, y)``: ``membrane``
    ``(eps_xx, eps_yy, gamma_xy)`` (von Karman, or the linear parts with ``strain="linear"``),
    ``curvature`` ``(w_xx, w_yy, 2 w_xy)`` and ``fibre`` = ``membrane - z curvature``, the
    strain at height ``z`` above the mid-plane (``z = +-h/2``: the surfaces)."""
    topo = model.topo
    if body not in topo.flex.data or topo.flex.data[body].kind != "plate":
        raise SceneError(f"plate_strain: body '{body}' is not a plate")
    fd = topo.flex.data[body]
    xy = np.asarray(point, float)
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        raise SceneError(f"plate_strain: point must be (x, y), got {point!r}")
    if not (0.0 <= xy[0] <= fd.length and abs(xy[1]) <= fd.width / 2):
        raise SceneError(f"plate_strain: point {xy.tolist()} is off plate '{body}'")
    check_state(model, state)
    sh = {k: jnp.asarray(v, state.q.dtype) for k, v in fd.strain_shapes(xy).items()}
    s = int(topo.names.slot_of_body[model.body_index(body)])
    d = joint_coordinates(model, state, t).q[s, NDOF:NDOF + fd.n_modes]
    g = {k: v @ d for k, v in sh.items()}
    eps = jnp.stack([g["u_x"], g["v_y"], g["u_y"] + g["v_x"]])
    if fd.nonlinear:  # + N/2, N_c = s^T P_c s with the slopes s = (w_x, w_y)
        slopes = jnp.stack([g["w_x"], g["w_y"]])
        eps = eps + 0.5 * jnp.einsum("cij,i,j->c", jnp.asarray(fd.strain_quad, eps.dtype), slopes, slopes)
    kappa = jnp.stack([g["w_xx"], g["w_yy"], 2 * g["w_xy"]])
    return {"membrane": eps, "curvature": kappa, "fibre": eps - float(z) * kappa}
