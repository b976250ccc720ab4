"""Parameters to identify: what each one is in the model, how it is kept physical, and how a
vector of values becomes a :class:`flexmb.Model`.

Every parameter is fitted through an unconstrained variable ``z`` mapped into its physical set
(docs/identification.md §1):

* a positive quantity with no upper bound: ``x = lower + exp(z)`` (``lower = 0`` by default,
  so ``x = exp(z)``: a log transform);
* a quantity with both bounds: ``x = lower + (upper - lower) sigmoid(z)``;
* an unbounded quantity (a joint offset): ``x = scale z``.

Modal frequencies and damping ratios are those of the body clamped at its joint, with the
linear stiffness ``K`` and dissipation ``C`` of its modal coordinates and its modal mass ``M``
(:meth:`flexmb.FlexData.mass_matrix`): ``K v = w^2 M v``, ``V^T M V = I``. A fitted frequency
``f_i`` (Hz) and ratio ``zeta_i`` change mode ``i`` alone (``i`` counts the body's modes by
increasing frequency, from 0):

    K = K0 + M V diag(w^2 - w0^2) V^T M,    C = C0 + M V diag(2 zeta w - 2 zeta0 w0) V^T M,

with ``w = 2 pi f`` and ``zeta0_i = (V^T C0 V)_ii / (2 w0_i)`` the scene's ratios: a mode whose
frequency is fitted keeps its damping *ratio* unless that is fitted too. The nonlinear
(geometric-stiffening) strain energy, set by the section's ``EA``, is not changed.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..model import body_param
from ..model import replace_body_param as _replace_body_param
from ..model._params import physical
from ..scene import SceneError

#: kinds of parameter: (what it targets, whether it is positive, units)
KINDS = {
    "frequency": ("flexible body", True, "Hz"),
    "damping_ratio": ("flexible body", True, "-"),
    "mass": ("rigid body", True, "kg"),
    "inertia": ("body", True, "kg m^2"),
    "joint_stiffness": ("joint", True, "N/m or N m/rad"),
    "joint_damping": ("joint", True, "N s/m or N m s/rad"),
    "joint_offset": ("joint", False, "m"),
}
AXES = {"x": 0, "y": 1, "z": 2}
INERTIA_AXES = {"xx": (0, 0), "yy": (1, 1), "zz": (2, 2)}


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One parameter to fit. Build it with :func:`frequency`, :func:`damping_ratio`,
    :func:`mass`, :func:`inertia`, :func:`joint_stiffness`, :func:`joint_damping` or
    :func:`joint_offset`.

    Attributes:
        kind: one of :data:`KINDS`; target: the body or joint it belongs to; index: the mode
            (``int``), inertia component (``"xx"``...), coordinate or axis it names (or None).
        guess: the initial value in physical units (None: the model's current value).
        lower, upper: bounds (positive kinds have ``lower = 0`` unless given).
        scale: the unit of ``z`` of an unbounded parameter (``x = scale z``; default
            ``|guess|``, or 1).
        scale_inertia: :func:`mass` only: scale the inertia with the mass (same shape, other
            density).
    """

    kind: str
    target: str
    index: int | str | None = None
    guess: float | None = None
    lower: float | None = None
    upper: float | None = None
    scale: float | None = None
    scale_inertia: bool = True

    @property
    def name(self) -> str:
        """``target.kind`` with the index, e.g. ``beam.frequency[0]``, ``hub.joint_stiffness[angle]``."""
        return f"{self.target}.{self.kind}" + ("" if self.index is None else f"[{self.index}]")

    @property
    def units(self) -> str:
        return KINDS[self.kind][2]

    def resolved(self, guess: float) -> "Parameter":
        """This parameter with its guess, bounds and scale checked and filled in."""
        positive = KINDS[self.kind][1]
        where = f"identify: parameter '{self.name}'"
        g = _real(guess if self.guess is None else self.guess, f"{where}: guess")
        lo = None if self.lower is None else _real(self.lower, f"{where}: lower")
        hi = None if self.upper is None else _real(self.upper, f"{where}: upper")
        if positive:
            lo = 0.0 if lo is None else lo
            if lo < 0:
                raise SceneError(f"{where}: lower bound {lo} of a positive quantity must be >= 0")
        if lo is not None and hi is not None and not lo < hi:
            raise SceneError(f"{where}: lower bound {lo} must be below upper bound {hi}")
        if (lo is not None and not g > lo) or (hi is not None and not g < hi):
            raise SceneError(f"{where}: guess {g} must lie strictly inside its bounds ({lo}, {hi})"
                             + (" (a positive quantity: give a guess > 0)" if positive and g <= 0 else ""))
        if hi is not None and lo is None:
            raise SceneError(f"{where}: an upper bound needs a lower bound too")
        scale = self.scale
        if lo is None:
            scale = _real(scale, f"{where}: scale") if scale is not None else (abs(g) or 1.0)
            if scale <= 0:
                raise SceneError(f"{where}: scale must be positive, got {scale}")
        return dataclasses.replace(self, guess=g, lower=lo, upper=hi, scale=scale)

    # -- transforms (docs/identification.md §1) -------------------------------------------
    def physical(self, z):
        """``x(z)``: the unconstrained variable mapped into the physical set."""
        if self.lower is None:
            return self.scale * z
        if self.upper is None:
            return self.lower + jnp.exp(z)
        return self.lower + (self.upper - self.lower) * jax.nn.sigmoid(z)

    def unconstrained(self, x) -> float:
        """``z(x)``, the inverse of :meth:`physical` (NumPy, for guesses)."""
        x = float(x)
        if self.lower is None:
            return x / self.scale
        if self.upper is None:
            return math.log(x - self.lower)
        p = (x - self.lower) / (self.upper - self.lower)
        return math.log(p / (1 - p))


def _real(v, what) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise SceneError(f"{what} must be a number, got {v!r}") from None
    if not math.isfinite(x):
        raise SceneError(f"{what} must be finite, got {x}")
    return x


def frequency(body: str, mode: int, guess: float | None = None, *, lower=None, upper=None) -> Parameter:
    """Natural frequency (Hz) of mode ``mode`` (0: the lowest) of flexible ``body`` clamped at
    its joint (module docstring)."""
    return Parameter("frequency", body, mode, guess, lower, upper)


def damping_ratio(body: str, mode: int, guess: float | None = None, *, lower=None, upper=None) -> Parameter:
    """Modal damping ratio of mode ``mode`` (0: the lowest) of flexible ``body``. The default
    guess is the scene's ratio, which must then be positive (a log transform cannot start at 0)."""
    return Parameter("damping_ratio", body, mode, guess, lower, upper)


def mass(body: str, guess: float | None = None, *, lower=None, upper=None,
         scale_inertia: bool = True) -> Parameter:
    """Mass (kg) of rigid ``body`` (e.g. a tip mass); with ``scale_inertia`` its inertia scales
    with it (the same shape at another density), else the inertia stays."""
    return Parameter("mass", body, None, guess, lower, upper, scale_inertia=scale_inertia)


def inertia(body: str, component: str, guess: float | None = None, *, lower=None, upper=None) -> Parameter:
    """A principal (diagonal) moment of inertia of rigid ``body`` about its centre of mass in
    body axes: ``component`` ``"xx"``, ``"yy"`` or ``"zz"`` (kg m^2). It is bounded by the
    triangle inequality with the other two diagonal moments (``|a - b| < I < a + b``, exact for
    a diagonal inertia) as they are in the model; fit one component per body."""
    return Parameter("inertia", body, component, guess, lower, upper)


def joint_stiffness(joint: str, coordinate: str, guess: float | None = None, *, lower=None, upper=None) -> Parameter:
    """Spring constant of ``joint``'s free ``coordinate`` (N/m or N m/rad)."""
    return Parameter("joint_stiffness", joint, coordinate, guess, lower, upper)


def joint_damping(joint: str, coordinate: str, guess: float | None = None, *, lower=None, upper=None) -> Parameter:
    """Damper constant of ``joint``'s free ``coordinate`` (N s/m or N m s/rad)."""
    return Parameter("joint_damping", joint, coordinate, guess, lower, upper)


def joint_offset(joint: str, axis: str, guess: float | None = None, *, lower=None, upper=None,
                 scale=None) -> Parameter:
    """Component ``axis`` (``"x"``, ``"y"``, ``"z"``) of ``joint``'s position in its parent's
    frame (m): e.g. where an appendage is mounted on a hub."""
    return Parameter("joint_offset", joint, axis, guess, lower, upper, scale)


# ---------------------------------------------------------------------------------------------
# the parameters of a model
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _Modes:
    """A flexible body's modes clamped at its joint (NumPy): ``M``, ``V`` (M-orthonormal,
    by increasing frequency), ``w0`` (rad/s), ``zeta0``."""

    M: np.ndarray
    V: np.ndarray
    w0: np.ndarray
    zeta0: np.ndarray


def body_modes(model, body: str) -> _Modes:
    """The modes of flexible ``body`` of ``model`` (module docstring)."""
    fd = model.topo.flex.data[body]
    M = fd.mass_matrix()
    K = np.asarray(body_param(model, "modal_stiffness", body), float)
    C = np.asarray(body_param(model, "modal_damping", body), float)
    Li = np.linalg.inv(np.linalg.cholesky(M))
    lam, Y = np.linalg.eigh(Li @ (0.5 * (K + K.T)) @ Li.T)
    order = np.argsort(lam)
    V = (Li.T @ Y)[:, order]
    w0 = np.sqrt(np.maximum(lam[order], 0.0))
    c = np.diag(V.T @ C @ V)
    zeta0 = np.where(w0 > 0, c / np.where(w0 > 0, 2 * w0, 1.0), 0.0)
    return _Modes(M, V, w0, zeta0)


def frequencies(model, body: str):
    """Natural frequencies (Hz) and damping ratios of flexible ``body`` clamped at its joint,
    lowest first: ``(f [n], zeta [n])`` (the values :func:`frequency` and
    :func:`damping_ratio` fit)."""
    if body not in model.topo.flex.data:
        raise SceneError(f"identify: body '{body}' is not flexible (flexible: {list(model.topo.flex.names)})")
    m = body_modes(model, body)
    return m.w0 / (2 * np.pi), m.zeta0


def _joint_child(model, joint: str, where: str) -> str:
    if joint not in model.joint_names:
        raise SceneError(f"{where}: unknown joint '{joint}' (joints: {list(model.joint_names)})")
    return model.body_names[model.joint_index(joint)]


def _joint_column(model, joint: str, coordinate, where: str) -> int:
    st = model.topo.state
    if (joint, coordinate) not in st.v_index:
        free = [c for (j, c) in st.v_index if j == joint]
        raise SceneError(f"{where}: joint '{joint}' has no free coordinate '{coordinate}' (free: {free})")
    i0, n = st.v_index[(joint, coordinate)]
    if n != 1:
        raise SceneError(f"{where}: coordinate '{coordinate}' of joint '{joint}' is a quaternion rotation; "
                         "fit a scalar coordinate")
    return int(st.v_source[i0][1])


class ParameterSet:
    """Parameters checked against a model: the unconstrained ``z <-> x`` physical values, and
    ``x -> Model``: ``ParameterSet(model, [frequency("beam", 0), mass("tip")]).model(x)`` is the
    model with those values set (traceable). Used by :class:`Problem` and by
    :mod:`flexmb.montecarlo` for dispersed parameters."""

    def __init__(self, model, parameters):
        parameters = list(parameters)
        if not parameters:
            raise SceneError("identify: give at least one parameter to fit")
        names = [p.name if isinstance(p, Parameter) else None for p in parameters]
        for p, n in zip(parameters, names):
            if n is None:
                raise SceneError(f"identify: parameters must be made by flexmb.identify.frequency, mass, ... "
                                 f"got {p!r}")
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise SceneError(f"identify: parameters given twice: {dup}")
        self.base = model
        self.modes = {}
        self.parameters = tuple(self._check(model, p) for p in parameters)
        self.names = tuple(p.name for p in self.parameters)
        inertial = [p.target for p in self.parameters if p.kind == "inertia"]
        for p in self.parameters:
            if p.kind == "mass" and p.scale_inertia and p.target in inertial:
                raise SceneError(f"identify: parameter '{p.name}' scales the inertia that '{p.target}.inertia' also "
                                 "fits: give mass(..., scale_inertia=False)")
            if p.kind == "inertia" and inertial.count(p.target) > 1:
                raise SceneError(f"identify: body '{p.target}': fit one inertia component per body (each one's "
                                 "bounds come from the other two)")

    def _check(self, model, p: Parameter) -> Parameter:
        where = f"identify: parameter '{p.name}'"
        if p.kind not in KINDS:
            raise SceneError(f"{where}: unknown kind '{p.kind}' (one of {sorted(KINDS)})")
        if p.kind in ("frequency", "damping_ratio"):
            if p.target not in model.body_names:
                raise SceneError(f"{where}: unknown body '{p.target}' (bodies: {list(model.body_names)})")
            if p.target not in model.topo.flex.data:
                raise SceneError(f"{where}: body '{p.target}' is rigid; its modes need a flexible body "
                                 f"(flexible: {list(model.topo.flex.names)})")
            n = model.topo.flex.data[p.target].n_modes
            if isinstance(p.index, bool) or not isinstance(p.index, (int, np.integer)) or not 0 <= p.index < n:
                raise SceneError(f"{where}: mode must be an integer in [0, {n}) (body '{p.target}' has {n} modes)")
            m = self.modes.setdefault(p.target, body_modes(model, p.target))
            now = m.w0[p.index] / (2 * np.pi) if p.kind == "frequency" else m.zeta0[p.index]
            return p.resolved(now)
        if p.kind in ("mass", "inertia"):
            if p.target not in model.body_names:
                raise SceneError(f"{where}: unknown body '{p.target}' (bodies: {list(model.body_names)})")
            if p.target in model.topo.flex.data:
                raise SceneError(f"{where}: body '{p.target}' is flexible: its mass and inertia are in its "
                                 "modal invariants (fit a rigid body's, e.g. a tip mass)")
            if p.kind == "mass":
                if p.index is not None:
                    raise SceneError(f"{where}: a mass has no index")
                m0 = float(body_param(model, "mass", p.target))
                if p.scale_inertia and not m0 > 0:
                    raise SceneError(f"{where}: body '{p.target}' has mass {m0} in the model: its inertia cannot "
                                     "scale with a new mass (give it a positive mass, or scale_inertia=False)")
                return p.resolved(m0)
            if p.index not in INERTIA_AXES:
                raise SceneError(f"{where}: component must be one of {sorted(INERTIA_AXES)}, got {p.index!r}")
            i, j = INERTIA_AXES[p.index]
            inertia = np.asarray(body_param(model, "inertia", p.target), float)
            if np.abs(inertia - np.diag(np.diag(inertia))).max() > 1e-9 * np.abs(inertia).max():
                raise SceneError(f"{where}: body '{p.target}' has a non-diagonal inertia; its diagonal moments "
                                 "are not principal ones (fit a body whose inertia is diagonal in its axes)")
            # the triangle inequality with the other two moments bounds this one (no mass
            # distribution has a principal moment above the sum of the other two)
            a, b = (inertia[k, k] for k in range(3) if k != i)
            lo, hi = abs(a - b), a + b
            if p.lower is not None:
                lo = max(lo, float(p.lower))
            hi = hi if p.upper is None else min(hi, float(p.upper))
            guess = inertia[i, j] if p.guess is None else p.guess
            if not lo < guess < hi:
                raise SceneError(f"{where}: guess {guess} must lie strictly inside ({lo:g}, {hi:g}): the triangle "
                                 f"inequality with the body's other two moments {a:g}, {b:g} (and the given bounds)")
            return dataclasses.replace(p, lower=lo, upper=hi).resolved(float(inertia[i, j]))
        child = _joint_child(model, p.target, where)
        if p.kind == "joint_offset":
            if p.index not in AXES:
                raise SceneError(f"{where}: axis must be one of {sorted(AXES)}, got {p.index!r}")
            return p.resolved(float(body_param(model, "joint_position", child)[AXES[p.index]]))
        k = _joint_column(model, p.target, p.index, where)
        field = "stiffness" if p.kind == "joint_stiffness" else "damping"
        return p.resolved(float(body_param(model, field, child)[k]))

    # -- vectors ------------------------------------------------------------------------
    @property
    def guess(self) -> np.ndarray:
        return np.array([p.guess for p in self.parameters])

    def unconstrained(self, x) -> np.ndarray:
        x = np.asarray(x, float)
        if x.shape != (len(self.parameters),):
            raise SceneError(f"identify: expected {len(self.parameters)} values ({list(self.names)}), got shape {x.shape}")
        for p, v in zip(self.parameters, x):
            if not np.isfinite(v) or (p.lower is not None and not v > p.lower) or (p.upper is not None and not v < p.upper):
                raise SceneError(f"identify: value {v} of parameter '{p.name}' is outside ({p.lower}, {p.upper})")
        return np.array([p.unconstrained(v) for p, v in zip(self.parameters, x)])

    def physical(self, z):
        return jnp.stack([p.physical(z[i]) for i, p in enumerate(self.parameters)])

    def model(self, x):
        """The base model with the parameters set to ``x`` (physical units; traceable: a
        non-physical value is then a run-time error)."""
        return self._model(x, True)[0]

    def model_and_ok(self, x):
        """``(model, ok)``: the model at ``x`` without run-time checks, and whether every value
        set is physical (a boolean scalar): a fit masks a trial at a non-physical point (an
        optimiser's long step can overflow a frequency) instead of raising from inside it."""
        return self._model(x, False)

    def _model(self, x, checked):
        oks = []

        def replace_body_param(model, field, body, value):
            if not checked:
                oks.append(physical(field, value))
            return _replace_body_param(model, field, body, value, traced_check=checked)

        model = self._fill(x, replace_body_param)
        return model, (jnp.all(jnp.stack(oks)) if oks else jnp.asarray(True))

    def _fill(self, x, replace_body_param):
        model = self.base
        x = jnp.asarray(x)
        flex = {}
        for i, p in enumerate(self.parameters):
            if p.kind in ("frequency", "damping_ratio"):
                flex.setdefault(p.target, []).append((p.kind, p.index, x[i]))
        for body, entries in flex.items():
            model = self._set_modes(model, body, entries, x.dtype, replace_body_param)
        for i, p in enumerate(self.parameters):   # masses first: an inertia given too wins
            if p.kind == "mass":
                m0 = body_param(model, "mass", p.target)
                if p.scale_inertia:
                    I0 = body_param(model, "inertia", p.target)
                    model = replace_body_param(model, "inertia", p.target, I0 * (x[i] / m0))
                model = replace_body_param(model, "mass", p.target, x[i])
        for i, p in enumerate(self.parameters):
            if p.kind == "inertia":
                a, b = INERTIA_AXES[p.index]
                model = replace_body_param(model, "inertia", p.target,
                                           body_param(model, "inertia", p.target).at[a, b].set(x[i]))
            elif p.kind.startswith("joint_"):
                child = self.base.body_names[self.base.joint_index(p.target)]
                if p.kind == "joint_offset":
                    field, k = "joint_position", AXES[p.index]
                else:
                    field = "stiffness" if p.kind == "joint_stiffness" else "damping"
                    k = _joint_column(self.base, p.target, p.index, "identify")
                model = replace_body_param(model, field, child, body_param(model, field, child).at[k].set(x[i]))
        return model

    def _set_modes(self, model, body, entries, dtype, replace_body_param):
        m = self.modes[body]
        w = jnp.asarray(m.w0, dtype)
        zeta = jnp.asarray(m.zeta0, dtype)
        for kind, k, v in entries:
            if kind == "frequency":
                w = w.at[k].set(2 * jnp.pi * v)
            else:
                zeta = zeta.at[k].set(v)
        MV = jnp.asarray(m.M @ m.V, dtype)
        w0 = jnp.asarray(m.w0, dtype)
        dK = (MV * (w**2 - w0**2)) @ MV.T
        dC = (MV * (2 * zeta * w - 2 * jnp.asarray(m.zeta0, dtype) * w0)) @ MV.T
        K = body_param(model, "modal_stiffness", body) + 0.5 * (dK + dK.T)
        C = body_param(model, "modal_damping", body) + 0.5 * (dC + dC.T)
        model = replace_body_param(model, "modal_stiffness", body, K)
        return replace_body_param(model, "modal_damping", body, C)
