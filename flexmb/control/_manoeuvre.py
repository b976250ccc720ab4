"""A manoeuvre: what to do with a scene (initial state, controllers, horizon), as data.

A :class:`Manoeuvre` is the part of a run that is not the scene: the joint controllers
(:class:`flexmb.control.JointPD`), the initial coordinates and rates by name, the horizon and
the saved times. Scene files (:mod:`flexmb.io`) and the command line (``flexmb run``) read and
write it with the scene; :meth:`Manoeuvre.simulate` runs it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence


from ..model import Model, State
from ..scene import SceneError
from .._simulate import Trajectory, simulate
from .._solvers import solver_by_name as _solver_by_name
from ._pd import Controller, JointPD
from ._profiles import finite_number


@dataclasses.dataclass(frozen=True)
class Manoeuvre:
    """Initial state, controllers and horizon of a run.

    Args:
        laws: joint controllers (:class:`JointPD`); their efforts add.
        q0, u0: initial coordinates and rates, ``{joint: {coordinate: value}}`` as
            :meth:`flexmb.Model.state` takes them (unnamed ones zero, quaternions identity).
        t1: horizon (s, from ``t = 0``); n_save: saved times (evenly spaced).
        rtol, atol: integration tolerances; solver: a Diffrax solver name (``"Tsit5"``...) or
            ``"auto"``.
        description: one line saying what the manoeuvre does (shown by the command line).
    """

    laws: Sequence[JointPD] = ()
    q0: Mapping = dataclasses.field(default_factory=dict)
    u0: Mapping = dataclasses.field(default_factory=dict)
    t1: float = 1.0
    n_save: int = 101
    rtol: float = 1e-8
    atol: float = 1e-8
    solver: str = "auto"
    description: str = ""

    def __post_init__(self):
        t1 = finite_number(self.t1, "manoeuvre: field 't1'")
        if t1 <= 0:
            raise SceneError(f"manoeuvre: field 't1' must be > 0, got {t1}")
        if not isinstance(self.n_save, int) or self.n_save < 2:
            raise SceneError(f"manoeuvre: field 'n_save' must be an integer >= 2, got {self.n_save!r}")
        for f in ("rtol", "atol"):
            v = finite_number(getattr(self, f), f"manoeuvre: field '{f}'")
            if v < 0 or (f == "rtol" and v == 0):
                raise SceneError(f"manoeuvre: field '{f}' must be positive, got {v}")
        for k, law in enumerate(self.laws):
            if not isinstance(law, JointPD):
                raise SceneError(f"manoeuvre: laws[{k}] must be a flexmb.control.JointPD, got {type(law).__name__}")
        object.__setattr__(self, "laws", tuple(self.laws))
        object.__setattr__(self, "t1", t1)

    def state(self, model: Model, dtype=None) -> State:
        """The initial :class:`flexmb.State` on ``model``."""
        return model.state(q=dict(self.q0), u=dict(self.u0), dtype=dtype)

    def controls(self, model: Model) -> Controller | None:
        """The laws bound to ``model`` (None without laws)."""
        return Controller(model, self.laws) if self.laws else None

    def simulate(self, model: Model, **options) -> Trajectory:
        """:func:`flexmb.simulate` of this manoeuvre on ``model`` (keyword ``options`` override
        the manoeuvre's settings or add others, e.g. ``progress=True``)."""
        kw = dict(n_save=self.n_save, rtol=self.rtol, atol=self.atol, solver=solver_by_name(self.solver),
                  controls=self.controls(model))
        kw.update(options)
        return simulate(model, self.state(model), self.t1, **kw)


def solver_by_name(name):
    """A solver from its name (Diffrax's class names in any case, ``"rk4"``:
    :func:`flexmb._solvers.solver_by_name`) or ``"auto"``; a solver instance passes through."""
    try:
        return _solver_by_name(name)
    except SceneError as exc:
        raise SceneError(f"manoeuvre: field 'solver': {exc}") from None
