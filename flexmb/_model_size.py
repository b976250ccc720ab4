"""Model no more than a scene needs: :func:`select_modes` finds the fewest modes per flexible body
and mode family that reproduce a manoeuvre's outputs within a tolerance (docs/model_size.md).

**Reference.** The scene as given is the richest model and the reference. Its outputs are
``y_ref``; a candidate with fewer modes is run through the same manoeuvre and scored per output
``k`` by

    e_k = max |y_k - y_ref,k| / max |y_ref,k|        (max over every saved time and component)

and it *meets the tolerance* when ``e_k <= tol_k`` for every output. A candidate whose
simulation fails (an exception, a trajectory with a non-zero ``status``, an output that is NaN
or inf) fails, with the reason kept; it never stops the search.

**Search** (each trial is a compile and a run; a mode set is never run twice):

1. the reference; a family whose modal coordinates and rates stay below
   :data:`UNEXCITED` of the largest ones over the whole reference run is *never excited* and
   dropped without a trial (the remaining equations are those of the reference with those
   coordinates zero, up to that);
2. the reference's convergence: per family, the reference with one mode fewer. If that
   changes an output by more than the tolerance, the reference looks unconverged in that family
   (an :class:`~flexmb.AccuracyWarning` says which, and the result records it);
3. one family at a time, stiff families first (torsion, axial, membrane: they set an explicit
   solver's step, so later trials are cheaper), a bisection for the fewest modes that still meet
   the tolerance with the other families at their current counts (earlier trials reused);
4. the one-fewer neighbour of every kept family, at the final counts: if one meets the
   tolerance it is taken and the check repeats, so the answer is minimal one family at a time
   and every kept family's neighbour has been run and fails.

The answer has been run: its errors are measured, not estimated.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Mapping

import jax
import jax.monitoring
import numpy as np

from ._checks import SimulationError
from .model import Model, compile_scene
from .scene import AccuracyWarning, Beam, ModalBody, Plate, Scene, SceneError, Tether

#: mode families per flexible body type (the fields that count modes)
FAMILIES = {Tether: ("bending_y", "bending_z", "axial"),
            Beam: ("bending_y", "bending_z", "axial", "torsion"),
            Plate: ("modes_x", "modes_y", "membrane_x", "membrane_y"),
            ModalBody: ("modes",)}
#: search order: stiff families first (they limit an explicit solver's step)
_ORDER = ("torsion", "axial", "membrane_x", "membrane_y", "bending_z", "bending_y", "modes_y",
          "modes_x", "modes")
#: short names in :meth:`ModeSelection.table`
_SHORT = {"bending_y": "by", "bending_z": "bz", "axial": "ax", "torsion": "tor", "modes_x": "mx",
          "modes_y": "my", "membrane_x": "ux", "membrane_y": "uy", "modes": "n"}
#: a family is never excited when its modal coordinates and rates stay below this fraction of
#: the largest modal coordinate and rate of the reference run
UNEXCITED = 1e-8
_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
                   "/jax/core/compile/jaxpr_to_mlir_module_duration",
                   "/jax/core/compile/backend_compile_duration")


# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Trial:
    """One run of the manoeuvre with one mode set.

    Attributes:
        role: ``"reference"``, ``"convergence"`` (the reference with one mode fewer in one
            family), ``"search"``, ``"neighbour"`` (the answer with one mode fewer in one family)
            or ``"check"`` (the answer itself, where no other trial ran it).
        counts: ``{body: {family: count}}`` of every searched family.
        n_modes: modal coordinates of the searched bodies; n_coordinates: the model's ``nv``.
        errors: ``{output: e}``, ``e = max|y - y_ref| / max|y_ref|`` (inf: the run failed).
        passed: every output within its tolerance.
        compile_s: JAX tracing, lowering and XLA compilation during the trial (jax.monitoring);
            run_s: the rest of the manoeuvre and outputs call; scene_s: :func:`compile_scene`.
        steps: solver steps (``traj.num_steps``, None where the manoeuvre returns no trajectory).
        failure: why the run failed (None if it did not); warnings: the warnings it raised.
        outputs: the outputs, ``{name: array}`` (None where the run failed); model: the
            compiled model it ran (running it again reuses the compiled programs).
    """

    role: str
    counts: dict
    n_modes: int
    n_coordinates: int | None
    errors: dict
    passed: bool
    compile_s: float
    run_s: float
    scene_s: float
    steps: int | None
    failure: str | None
    warnings: tuple
    outputs: dict | None = dataclasses.field(default=None, repr=False, compare=False)
    model: Model | None = dataclasses.field(default=None, repr=False, compare=False)

    @property
    def error(self) -> float:
        """The largest error over the outputs."""
        return max(self.errors.values()) if self.errors else math.inf

    @property
    def wall_s(self) -> float:
        return self.scene_s + self.compile_s + self.run_s

    def to_dict(self, outputs: bool = False) -> dict:
        """JSON values (inf as None); ``outputs=True`` adds the output arrays as lists."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ("outputs", "model")}
        d["errors"] = {k: _finite_or_none(v) for k, v in self.errors.items()}
        d["error"] = _finite_or_none(self.error)
        d["warnings"] = list(self.warnings)
        if outputs:
            d["outputs"] = None if self.outputs is None else {k: np.asarray(v).tolist() for k, v in self.outputs.items()}
        return d


@dataclasses.dataclass(frozen=True)
class ModeSelection:
    """What :func:`select_modes` found.

    Attributes:
        counts: the chosen ``{body: {family: count}}``; reference_counts: the scene's.
        scene: the scene with the chosen counts (ready for :func:`flexmb.compile_scene`);
            model: it compiled (the model the chosen trial ran).
        errors: ``{output: e}`` of the chosen model against the reference; tolerance:
            ``{output: tol}``.
        trials: every trial in the order run (:class:`Trial`); reference / chosen: the
            reference's and the answer's trial.
        neighbours: ``{(body, family): trial}``: the answer with one mode fewer in that family
            (each kept family; all fail the tolerance).
        convergence: ``{(body, family): e}``: the largest error of the reference with one mode
            fewer in that family (the unexcited families: 0, not run).
        reference_converged: no such neighbour exceeds the tolerance.
        dropped: ``(body, family)`` of the families the scene has and the answer does not.
        notes: what the scene needs and does not, in words (one line per family).
    """

    counts: dict
    reference_counts: dict
    scene: Scene
    model: Model
    errors: dict
    tolerance: dict
    trials: tuple
    reference: Trial
    chosen: Trial
    neighbours: dict
    convergence: dict
    reference_converged: bool
    dropped: tuple
    notes: tuple

    @property
    def error(self) -> float:
        return max(self.errors.values())

    def table(self) -> str:
        """Every trial as a text table: role, counts, modes, coordinates, steps, seconds, errors."""
        outs = list(self.tolerance)
        w = max([len(counts_text(t.counts)) for t in self.trials] + [6]) + 2
        head = (f"{'role':<12}{'counts':<{w}}{'modes':>6}{'coords':>7}{'steps':>9}{'compile_s':>10}"
                f"{'run_s':>8}" + "".join(f"{'e(' + o + ')':>12}" for o in outs) + "  pass")
        lines = [head]
        for t in self.trials:
            errs = "".join(f"{_fmt(t.errors.get(o, math.inf)):>12}" for o in outs)
            lines.append(f"{t.role:<12}{counts_text(t.counts):<{w}}{t.n_modes:>6}{_opt(t.n_coordinates):>7}"
                         f"{_opt(t.steps):>9}{t.compile_s:>10.1f}{t.run_s:>8.1f}{errs}  "
                         f"{'yes' if t.passed else 'no'}" + (f"  ({t.failure[:60]})" if t.failure else ""))
        return "\n".join(lines)

    def to_dict(self, outputs: bool = False) -> dict:
        """JSON values: counts, errors, notes, the trial table (``outputs=True``: with the output
        arrays of every trial)."""
        key = lambda bf: f"{bf[0]}.{bf[1]}"  # noqa: E731
        return {
            "counts": self.counts, "reference_counts": self.reference_counts,
            "errors": {k: _finite_or_none(v) for k, v in self.errors.items()},
            "error": _finite_or_none(self.error), "tolerance": self.tolerance,
            "reference_converged": self.reference_converged,
            "convergence": {key(k): _finite_or_none(v) for k, v in self.convergence.items()},
            "neighbours": {key(k): t.to_dict() for k, t in self.neighbours.items()},
            "dropped": [key(k) for k in self.dropped], "notes": list(self.notes),
            "trials": [t.to_dict(outputs) for t in self.trials],
        }


def counts_text(counts: dict) -> str:
    """``{body: {family: n}}`` in short form, e.g. ``beam: by3 ax5 tor0``."""
    return "; ".join(f"{b}: " + " ".join(f"{_SHORT.get(f, f)}{n}" for f, n in fam.items())
                     for b, fam in counts.items())


def _fmt(e):
    return "failed" if not math.isfinite(e) else f"{e:.2e}"


def _opt(v):
    return "-" if v is None else str(v)


def _finite_or_none(v):
    return float(v) if math.isfinite(v) else None


# ---------------------------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------------------------
def _families_of(body):
    for cls, fams in FAMILIES.items():
        if isinstance(body, cls):
            return fams
    return None


def _count(body, family):
    if family == "modes":
        return int(np.asarray(body.shapes).shape[2])
    return int(getattr(body, family))


def _searched(scene: Scene, bodies) -> list[tuple[int, str, str, int]]:
    """``(body index, body, family, reference count)`` of every family to search."""
    by_name = {b.name: i for i, b in enumerate(scene.bodies)}
    if bodies is None:
        wanted = {b.name: None for b in scene.bodies if _families_of(b) is not None}
        implicit = True
    elif isinstance(bodies, Mapping):
        wanted, implicit = dict(bodies), False
    elif isinstance(bodies, str):
        wanted, implicit = {bodies: None}, False
    else:
        wanted, implicit = {b: None for b in bodies}, False
    out = []
    for name, fams in wanted.items():
        if name not in by_name:
            flex = [b.name for b in scene.bodies if _families_of(b) is not None]
            raise SceneError(f"select_modes: no body {name!r} in the scene (its flexible bodies: {flex})")
        i = by_name[name]
        body = scene.bodies[i]
        all_fams = _families_of(body)
        if all_fams is None:
            raise SceneError(f"select_modes: body '{name}' is a rigid {type(body).__name__}: it has no modes to select")
        counts = {f: _count(body, f) for f in all_fams}
        if fams is None:
            fams = [f for f in all_fams if counts[f] > 0]
            if not fams and not implicit:
                zero = ", ".join(f"{f} = 0" for f in all_fams)
                raise SceneError(f"select_modes: body '{name}' has no modes ({zero}): nothing to select")
        else:
            fams = [fams] if isinstance(fams, str) else list(fams)
            for f in fams:
                if f not in all_fams:
                    raise SceneError(f"select_modes: body '{name}' ({type(body).__name__}) has no mode family "
                                     f"{f!r} (its families: {', '.join(all_fams)})")
                if counts[f] == 0:
                    raise SceneError(f"select_modes: body '{name}': family '{f}' has no modes in the scene "
                                     f"({f} = 0): nothing to select")
        out += [(i, name, f, counts[f]) for f in fams]
    if not out:
        raise SceneError("select_modes: the scene has no flexible body with modes (Beam, Tether, Plate, ModalBody)")
    rank = {f: k for k, f in enumerate(_ORDER)}
    return sorted(out, key=lambda x: (rank[x[2]], x[0]))


def _tolerance(tolerance):
    def one(v, what):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or \
                not math.isfinite(float(v)) or float(v) <= 0:
            raise SceneError(f"select_modes: {what} must be a positive number, got {v!r}")
        return float(v)

    if isinstance(tolerance, Mapping):
        if not tolerance:
            raise SceneError("select_modes: argument 'tolerance' is an empty mapping")
        return {str(k): one(v, f"tolerance of output {k!r}") for k, v in tolerance.items()}
    return one(tolerance, "argument 'tolerance'")


def _runner(manoeuvre, options):
    """``model -> trajectory`` from a manoeuvre (anything with ``simulate(model, **options)``,
    e.g. :class:`flexmb.control.Manoeuvre`, run with ``throw=False``) or a callable."""
    simulate = getattr(manoeuvre, "simulate", None)
    if callable(simulate):
        kw = {"throw": False, **dict(options or {})}
        return lambda model: simulate(model, **kw)
    if callable(manoeuvre):
        if options:
            raise SceneError("select_modes: argument 'options' applies to a Manoeuvre only; a callable "
                             "manoeuvre sets its own simulate options")
        return manoeuvre
    raise SceneError(f"select_modes: argument 'manoeuvre' must be a flexmb.control.Manoeuvre or a callable "
                     f"model -> Trajectory, got {type(manoeuvre).__name__}")


def _as_outputs(y, where) -> dict:
    """``outputs(model, traj)`` as ``{name: float64 array}``."""
    if isinstance(y, Mapping):
        if not y:
            raise SceneError(f"select_modes: outputs(model, traj) returned an empty mapping ({where})")
        items = list(y.items())
    else:
        items = [("output", y)]
    out = {}
    for k, v in items:
        if not isinstance(k, str):
            raise SceneError(f"select_modes: output names must be strings, got {k!r} ({where})")
        try:
            a = np.asarray(jax.device_get(v), dtype=float)
        except (TypeError, ValueError) as exc:
            raise SceneError(f"select_modes: output '{k}' is not an array of numbers ({where}): {exc}") from None
        out[k] = a
    return out


# ---------------------------------------------------------------------------------------------
# scenes with other counts
# ---------------------------------------------------------------------------------------------
def _mode_names(body) -> tuple:
    return tuple(body.discretize().mode_names)


def _with_counts(body, counts: dict):
    """``body`` with the mode counts ``{family: n}`` (per-mode damping ratios kept by mode name;
    a :class:`ModalBody` keeps its first ``n`` modes)."""
    ratio = body.damping_ratio
    per_mode = np.ndim(ratio) > 0
    if isinstance(body, ModalBody):
        n = counts["modes"]
        rot = None if body.rotation_shapes is None else np.asarray(body.rotation_shapes)[:, :, :n]
        names = None if body.mode_names is None else tuple(body.mode_names)[:n]
        K = np.asarray(body.stiffness)[:n, :n]
        return dataclasses.replace(body, shapes=np.asarray(body.shapes)[:, :, :n], stiffness=K,
                                   rotation_shapes=rot, mode_names=names,
                                   damping_ratio=tuple(ratio)[:n] if per_mode else ratio)
    new = dataclasses.replace(body, **counts)
    if per_mode:
        by_name = dict(zip(_mode_names(body), tuple(ratio)))
        names = _mode_names(dataclasses.replace(new, damping_ratio=0.0))
        new = dataclasses.replace(new, damping_ratio=tuple(by_name[n] for n in names))
    return new


# ---------------------------------------------------------------------------------------------
# the search
# ---------------------------------------------------------------------------------------------
class _Compiles:
    """Seconds JAX spends tracing, lowering and compiling while active (jax.monitoring)."""

    def __init__(self):
        self.seconds = 0.0

    def __call__(self, event, duration, **kwargs):
        if event in _COMPILE_EVENTS:
            self.seconds += duration


class _Search:
    def __init__(self, scene, families, run, outputs, tolerance, log, compiles):
        self.scene, self.fams, self.run, self.outputs_fn = scene, families, run, outputs
        self.tol_arg, self.log, self.compiles = tolerance, log, compiles
        self.cache, self.trials = {}, []
        self.ref_counts = tuple(n for *_, n in families)
        self.ref_out = self.tol = None
        self.excitation_known = False

    # -- counts ----------------------------------------------------------------------------------
    def canonical(self, key):
        """Counts with no-op differences removed: a plate with no ``X`` (or no ``Y``) functions of
        a field has none of that field, so both its counts are 0."""
        key = list(key)
        pos = {(bi, f): k for k, (bi, _, f, _) in enumerate(self.fams)}
        for bi in {bi for bi, *_ in self.fams}:
            body = self.scene.bodies[bi]
            if not isinstance(body, Plate):
                continue
            for pair in (("modes_x", "modes_y"), ("membrane_x", "membrane_y")):
                idx = [pos.get((bi, f)) for f in pair]
                n = [key[i] if i is not None else _count(body, f) for i, f in zip(idx, pair)]
                if 0 in n:
                    for i in idx:
                        if i is not None:
                            key[i] = 0
        return tuple(key)

    def counts_dict(self, key) -> dict:
        out = {}
        for (_, name, f, _), n in zip(self.fams, key):
            out.setdefault(name, {})[f] = int(n)
        return out

    def scene_for(self, key) -> Scene:
        per_body = {}
        for (bi, _, f, _), n in zip(self.fams, key):
            per_body.setdefault(bi, {})[f] = int(n)
        bodies = list(self.scene.bodies)
        for bi, counts in per_body.items():
            ref = {f: _count(bodies[bi], f) for f in counts}
            if counts != ref:
                bodies[bi] = _with_counts(bodies[bi], counts)
        return dataclasses.replace(self.scene, bodies=bodies)

    # -- one trial -------------------------------------------------------------------------------
    def trial(self, key, role) -> Trial:
        key = self.canonical(key)
        if key in self.cache:
            return self.cache[key]
        reference = role == "reference"
        counts = self.counts_dict(key)
        where = "the reference" if reference else counts_text(counts)
        failure, y, model, steps, status_fail = None, None, None, None, None
        caught = []
        t0 = time.perf_counter()
        try:
            scene = self.scene_for(key)
            model = compile_scene(scene)
        except Exception as exc:  # noqa: BLE001 - a candidate that cannot be built fails
            if reference:
                raise
            failure = f"compile_scene: {type(exc).__name__}: {exc}"
        scene_s = time.perf_counter() - t0
        c0 = self.compiles.seconds
        t1 = time.perf_counter()
        if model is not None:
            with warnings.catch_warnings(record=True) as rec:
                warnings.simplefilter("always")
                try:
                    traj = self.run(model)
                    status = getattr(traj, "status", None)
                    if status is not None and np.any(np.asarray(status) != 0):
                        why = traj.failure() if callable(getattr(traj, "failure", None)) else ""
                        why = why if isinstance(why, str) else "; ".join(sorted({str(w) for w in np.ravel(why) if w}))
                        status_fail = f"the simulation failed: {why or 'status ' + str(np.asarray(status).tolist())}"
                    if getattr(traj, "num_steps", None) is not None:
                        steps = int(np.max(np.asarray(traj.num_steps)))
                    if status_fail is None:
                        y = _as_outputs(self.outputs_fn(model, traj), where)
                except SceneError as exc:
                    if reference or str(exc).startswith("select_modes:"):
                        raise
                    failure = f"{type(exc).__name__}: {exc}"
                except Exception as exc:  # noqa: BLE001 - a failed candidate fails, never stops the search
                    if reference:
                        raise
                    failure = f"{type(exc).__name__}: {exc}"
            caught = tuple(dict.fromkeys(f"{w.category.__name__}: {str(w.message)[:300]}" for w in rec))
        run_total = time.perf_counter() - t1
        compile_s = self.compiles.seconds - c0
        failure = failure or status_fail
        if reference:
            if failure:
                raise SimulationError(f"select_modes: the reference (the scene as given) failed: {failure}")
            for w in rec:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
            self.set_reference(y)
        errors = self.score(y, where) if failure is None else {k: math.inf for k in self.tol}
        if failure is None and not all(math.isfinite(e) for e in errors.values()):
            bad = [k for k, e in errors.items() if not math.isfinite(e)]
            failure = f"output {', '.join(repr(k) for k in bad)} is NaN or inf"
        passed = failure is None and all(errors[k] <= self.tol[k] for k in self.tol)
        searched = {name for _, name, *_ in self.fams}
        n_modes = (sum(b in searched for b, _ in model.coordinate_names()) if model is not None
                   else sum(key))  # (a candidate that could not be built: its counts)
        t = Trial(role=role, counts=counts, n_modes=int(n_modes),
                  n_coordinates=None if model is None else int(model.nv), errors=errors, passed=bool(passed),
                  compile_s=float(compile_s), run_s=float(max(run_total - compile_s, 0.0)), scene_s=float(scene_s),
                  steps=steps, failure=failure, warnings=tuple(caught), outputs=y, model=model)
        self.cache[key] = t
        self.trials.append(t)
        if self.log is not None:
            self.log(f"select_modes {role:<11} {counts_text(counts):<34} error {_fmt(t.error):>9}  "
                     f"{'pass' if passed else 'FAIL'}  ({t.wall_s:.1f} s{', ' + failure[:80] if failure else ''})")
        return t

    def set_reference(self, y):
        for k, a in y.items():
            if not np.all(np.isfinite(a)):
                raise SceneError(f"select_modes: output '{k}' of the reference is NaN or inf")
            if not np.any(a != 0):
                raise SceneError(f"select_modes: output '{k}' is zero all through the reference run, so an "
                                 "error relative to its magnitude is undefined; leave it out or offset it")
        if isinstance(self.tol_arg, dict):
            missing = [k for k in y if k not in self.tol_arg]
            extra = [k for k in self.tol_arg if k not in y]
            if missing or extra:
                raise SceneError(f"select_modes: argument 'tolerance' names outputs {sorted(self.tol_arg)}, "
                                 f"but outputs(model, traj) returns {sorted(y)}")
            self.tol = dict(self.tol_arg)
        else:
            self.tol = {k: self.tol_arg for k in y}
        self.ref_out = y

    def score(self, y, where) -> dict:
        if set(y) != set(self.ref_out):
            raise SceneError(f"select_modes: outputs(model, traj) returned {sorted(y)} for {where}, but "
                             f"{sorted(self.ref_out)} for the reference: the outputs must not change with the modes")
        errors = {}
        for k, r in self.ref_out.items():
            a = y[k]
            if a.shape != r.shape:
                raise SceneError(f"select_modes: output '{k}' has shape {a.shape} for {where}, but {r.shape} for "
                                 "the reference: every mode set must give outputs of one shape (e.g. at the "
                                 "manoeuvre's saved times)")
            with np.errstate(invalid="ignore", over="ignore"):
                e = float(np.max(np.abs(a - r)) / np.max(np.abs(r)))
            errors[k] = e if math.isfinite(e) else math.inf
        return errors

    # -- physics the reference never excites ---------------------------------------------------------
    def unexcited(self, traj_model):
        """Families whose modal coordinates and rates stay below :data:`UNEXCITED` of the largest."""
        traj, model = traj_model
        self.excitation_known = False
        q, u = getattr(traj, "q", None), getattr(traj, "u", None)
        if q is None or u is None:
            return {}
        try:
            q, u = np.asarray(q), np.asarray(u)
            qn, vn = model.q_names(), model.coordinate_names()
        except Exception:  # noqa: BLE001 - not a flexmb trajectory: no shortcut
            return {}
        if q.shape[-1] != len(qn) or u.shape[-1] != len(vn):
            return {}
        flex = {name for _, name, *_ in self.fams}
        qcol = {}
        for arr, names, tag in ((q, qn, "q"), (u, vn, "u")):
            for j, nm in enumerate(names):
                if nm[0] in flex:
                    qcol.setdefault(nm, {})[tag] = float(np.max(np.abs(arr[..., j]))) if arr.size else 0.0
        if not qcol:
            return {}
        self.excitation_known = True
        qmax = max(v.get("q", 0.0) for v in qcol.values())
        umax = max(v.get("u", 0.0) for v in qcol.values())
        out = {}
        for k, (bi, name, f, n) in enumerate(self.fams):
            body = self.scene.bodies[bi]
            try:
                ref = set(_mode_names(body))
                without = set(_mode_names(_with_counts(body, {f: 0})))
            except Exception:  # noqa: BLE001 - a body without this family cannot be built: no shortcut
                continue
            own = ref - without
            if not own or any((name, m) not in qcol for m in own):
                continue
            pq = max(qcol[(name, m)].get("q", 0.0) for m in own)
            pu = max(qcol[(name, m)].get("u", 0.0) for m in own)
            if pq <= UNEXCITED * qmax and pu <= UNEXCITED * umax:
                out[k] = (pq, len(own))
        return out


def select_modes(scene: Scene, manoeuvre, outputs: Callable, tolerance, *, bodies=None,
                 options: Mapping | None = None, skip_unexcited: bool = True,
                 log: Callable[[str], None] | None = None) -> ModeSelection:
    """The fewest modes per flexible body and family whose outputs meet ``tolerance`` for
    ``manoeuvre``, with the evidence (module docstring; docs/model_size.md).

    Args:
        scene: the richest model, the reference (a :class:`flexmb.Scene`).
        manoeuvre: a :class:`flexmb.control.Manoeuvre` (anything with ``simulate(model,
            **options)``; run with ``throw=False`` unless ``options`` says otherwise) or a
            callable ``model -> Trajectory``.
        outputs: ``outputs(model, traj)`` -> an array or ``{name: array}`` of the same shapes for
            every mode set (e.g. the tip deflection at the saved times).
        tolerance: the largest relative error ``max|y - y_ref| / max|y_ref|`` accepted, one
            number or ``{output: number}`` (each > 0).
        bodies: which families to search: None (every family with modes of every flexible body),
            body names, or ``{body: [families]}``. Families: ``bending_y``, ``bending_z``,
            ``axial``, ``torsion`` (:class:`~flexmb.Beam`; a :class:`~flexmb.Tether` has no
            torsion), ``modes_x``, ``modes_y``, ``membrane_x``, ``membrane_y``
            (:class:`~flexmb.Plate`), ``modes`` (:class:`~flexmb.ModalBody`, its first n).
        options: keyword options of ``manoeuvre.simulate`` (e.g. ``max_steps``).
        skip_unexcited: drop families the reference never excites without running them (the
            answer is run either way; if it failed, the search is repeated without this).
        log: called with one line per trial (e.g. ``print``).

    Returns:
        :class:`ModeSelection`: the counts, the reduced scene and its model, the errors, every
        trial with its cost, the neighbours, the reference's convergence and the notes.

    Raises:
        SceneError: bad input (naming the body, family or output): an unknown body, a rigid body
            or one without modes, an unknown family, a tolerance <= 0, outputs that change
            shape or names between mode sets, a reference output that is zero or not finite.
        SimulationError: the reference itself failed.
    """
    if not isinstance(scene, Scene):
        raise SceneError(f"select_modes: argument 'scene' must be a flexmb.Scene, got {type(scene).__name__}")
    scene = dataclasses.replace(scene, bodies=list(scene.bodies), joints=list(scene.joints))
    scene.validated()
    families = _searched(scene, bodies)
    tol = _tolerance(tolerance)
    run = _runner(manoeuvre, options)
    if not callable(outputs):
        raise SceneError(f"select_modes: argument 'outputs' must be a callable (model, traj) -> array or "
                         f"dict of arrays, got {type(outputs).__name__}")
    compiles = _Compiles()
    jax.monitoring.register_event_duration_secs_listener(compiles)
    try:
        return _select(scene, families, run, outputs, tol, skip_unexcited, log, compiles)
    finally:
        jax.monitoring.unregister_event_duration_listener(compiles)


def _select(scene, families, run, outputs, tol, skip_unexcited, log, compiles):
    keep = {}

    def run_keep(model):  # the reference's trajectory is kept for the excitation check
        traj = run(model)
        keep["ref"] = (traj, model)
        return traj

    s = _Search(scene, families, run_keep, outputs, tol, log, compiles)
    ref_key = s.ref_counts
    reference = s.trial(ref_key, "reference")
    s.run = run
    unexcited = s.unexcited(keep.pop("ref")) if skip_unexcited else {}
    excitation_known = s.excitation_known
    for attempt in ("shortcut", "plain"):
        base = list(ref_key)
        for k in unexcited:
            base[k] = 0
        base = s.canonical(base)
        # the reference's convergence: one mode fewer per family
        convergence, unconverged = {}, []
        for k, (_, name, f, _) in enumerate(families):
            if base[k] == 0:
                convergence[(name, f)] = 0.0 if k in unexcited else math.nan
                continue
            t = s.trial(_with(base, k, base[k] - 1, s), "convergence")
            convergence[(name, f)] = t.error
            if not t.passed:
                unconverged.append((k, t))
        # one family at a time: the fewest modes that still meet the tolerance
        current = list(base)
        for k in range(len(families)):
            current = list(s.canonical(current))
            if current[k] == 0:
                continue
            lo, hi = -1, current[k]
            for c in range(current[k]):
                t = s.cache.get(s.canonical(_with(current, k, c, s)))
                if t is not None and t.passed:
                    hi = min(hi, c)
            for c in range(hi):
                t = s.cache.get(s.canonical(_with(current, k, c, s)))
                if t is not None and not t.passed:
                    lo = max(lo, c)
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if s.trial(_with(current, k, mid, s), "search").passed:
                    hi = mid
                else:
                    lo = mid
            current[k] = hi
        # every kept family's one-fewer neighbour at the final counts must fail
        changed = True
        while changed:
            changed = False
            for k in range(len(families)):
                current = list(s.canonical(current))
                if current[k] > 0 and s.trial(_with(current, k, current[k] - 1, s), "neighbour").passed:
                    current[k] -= 1
                    changed = True
        key = s.canonical(current)
        chosen = s.trial(key, "check")
        if chosen.passed or not unexcited:
            break
        unexcited = {}  # the shortcut's answer failed (a family excited between saved times): search again
    if not chosen.passed:  # the reference itself (all counts) always passes
        raise SimulationError("select_modes: no mode set met the tolerance, not even the reference")  # pragma: no cover
    neighbours = {}
    for k, (_, name, f, _) in enumerate(families):
        if key[k] > 0:
            neighbours[(name, f)] = s.cache[s.canonical(_with(key, k, key[k] - 1, s))]
    converged = not unconverged
    if unconverged:
        what = "; ".join(f"{families[k][2]} of body '{families[k][1]}' (one mode fewer: error {_fmt(t.error)})"
                         for k, t in unconverged)
        warnings.warn(f"select_modes: the reference (the scene as given) looks unconverged at this tolerance in "
                      f"{what}: add modes there and select again", AccuracyWarning, stacklevel=3)
    notes, dropped = [], []
    for k, (bi, name, f, n) in enumerate(families):
        body = scene.bodies[bi]
        c = key[k]
        label = f"{f} of body '{name}'"
        if c == 0:
            dropped.append((name, f))
            if k in unexcited:
                notes.append(f"{label} never excited (its {unexcited[k][1]} modal coordinates stay below "
                             f"{UNEXCITED:.0e} of the largest): dropped")
            else:
                moves = "excited, but " if excitation_known else ""
                notes.append(f"{label}: {moves}not needed (the outputs meet the tolerance without it): all {n} dropped")
            continue
        nb = neighbours[(name, f)]
        fewer = f"{c - 1} give error {_fmt(nb.error)}" + (f" ({nb.failure[:80]})" if nb.failure else "")
        stiff = ((f == "axial" and isinstance(body, Beam) and body.strain == "nonlinear")
                 or (f.startswith("membrane") and isinstance(body, Plate) and body.strain == "nonlinear"))
        if stiff:
            zero = s.cache.get(s.canonical(_with(key, k, 0, s)))
            line = (f"{label}: {c} of {n} kept, needed for geometric stiffening (the nonlinear strain couples "
                    f"them to the bending; without them the {type(body).__name__.lower()} has the linear strain"
                    + (f", error {_fmt(zero.error)}" if zero is not None and c > 1 else "") + f"); {fewer}")
        else:
            line = f"{label}: {c} of {n} kept; {fewer}"
        if c == n and any(families[j][1:3] == (name, f) for j, _ in unconverged):
            line += " -- the reference may be unconverged here: add modes and select again"
        notes.append(line)
    chosen_key = key
    return ModeSelection(
        counts=s.counts_dict(chosen_key), reference_counts=s.counts_dict(ref_key),
        scene=s.scene_for(chosen_key), model=chosen.model, errors=dict(chosen.errors),
        tolerance=dict(s.tol), trials=tuple(s.trials), reference=reference, chosen=chosen,
        neighbours=neighbours, convergence=convergence, reference_converged=converged,
        dropped=tuple(dropped), notes=tuple(notes))


def _with(key, k, value, s):
    key = list(key)
    key[k] = value
    return s.canonical(key)
