"""fm.select_modes: the fewest modes that reproduce a manoeuvre's outputs.

One real search (a cantilever with a tip mass released under gravity, whose settled tip
deflection is the closed-form static one), with the answer and each one-fewer neighbour run again
outside the search (their compiled programs reused) to check that the answer meets the tolerance
and the neighbours do not; the search's logic on synthetic
outputs of known error (no simulation: the "trajectory" is the model itself), failures counted as
failing; and the input errors.
"""

import math

import diffrax
import numpy as np
import pytest

import flexmb as fm

# cantilever: 1 m aluminium bar (2 cm square), clamped to the ground, 1 kg tip mass, gravity -z
L, E, RHO, A, I, MTIP, G = 1.0, 7.0e10, 2700.0, 4.0e-4, 1.33e-8, 1.0, 9.81
T1, N_SAVE, TOL = 2.0, 41, 1e-2


def tip_mass_scene(bending_z=4, bending_y=1, axial=1, torsion=1):
    beam = fm.Beam("beam", L, E=E, rho=RHO, A=A, Iy=I, Iz=I, bending_y=bending_y, bending_z=bending_z,
                   axial=axial, torsion=torsion, strain="linear", damping_ratio=0.3, points={"tip": L})
    mass = fm.Body("mass", MTIP, inertia=np.diag([1e-4, 1e-4, 1e-4]))
    return fm.Scene([beam, mass], [fm.Fixed("root", None, "beam"),
                                   fm.Fixed("clamp", "beam", "mass", position=(L, 0.0, 0.0))],
                    fm.UniformGravity((0.0, 0.0, -G)))


def released(model):
    """From rest, 2 s (Tsit5); the states only, no run-time checks: the smallest program."""
    with fm.runtime_checks(False):
        return fm.simulate(model, model.state(), T1, n_save=N_SAVE, solver=diffrax.Tsit5(), rtol=1e-8,
                           atol=1e-10, outputs=False, audit=False, throw=False)


def tip_z(model, traj):
    """``w(L, t) = Phi_z(L) q(t)``: the beam's frame is the ground's, and the tip's shapes are the
    model's (``model.point_modes``, as :func:`flexmb.deflections` uses them)."""
    cols = [i for i, (b, _) in enumerate(model.q_names()) if b == "beam"]
    phi = np.asarray(model.point_modes)[model.point_index("tip"), 2, :len(cols)]
    return {"tip": np.asarray(traj.q)[:, cols] @ phi}


@pytest.fixture(scope="module")
def tip_mass():
    return fm.select_modes(tip_mass_scene(), released, tip_z, TOL)


def test_reference_settles_at_the_static_deflection(tip_mass):
    """Closed form: P L^3 / 3EI + w L^4 / 8EI. Four clamped-free shapes carry all but 1.3e-3 of
    the tip load's deflection (sum of 4 / (beta_k L)^4 beyond k = 4, of 1/3)."""
    static = MTIP * G * L**3 / (3 * E * I) + RHO * A * G * L**4 / (8 * E * I)
    final = tip_mass.reference.outputs["tip"][-5:]
    assert np.ptp(final) < 1e-4 * static  # settled
    assert final[-1] == pytest.approx(-static, rel=2e-3)


def test_answer_meets_the_tolerance_and_each_one_fewer_neighbour_fails(tip_mass):
    ref = tip_mass.reference.outputs["tip"]

    def error(trial):  # run again (the same compiled program) and score here
        y = tip_z(trial.model, released(trial.model))["tip"]
        return np.max(np.abs(y - ref)) / np.max(np.abs(ref))

    chosen = tip_mass.counts["beam"]
    assert chosen["bending_z"] >= 1
    e = error(tip_mass.chosen)
    assert e <= TOL
    assert e == pytest.approx(tip_mass.errors["tip"], rel=1e-6, abs=1e-12)
    assert tip_mass.neighbours, "every kept family has a neighbour"
    for (body, family), trial in tip_mass.neighbours.items():
        assert trial.counts[body][family] == chosen[family] - 1
        modal = [c for b, c in trial.model.coordinate_names() if b == "beam"]
        assert len(modal) == sum(chosen.values()) - 1
        assert error(trial) > TOL
    # the returned scene is the one that ran
    assert fm.compile_scene(tip_mass.scene).coordinate_names() == tip_mass.model.coordinate_names()


def test_physics_the_scene_never_excites_is_dropped(tip_mass):
    """Gravity along z bends the beam along z only: torsion, bending along y and (linear strain)
    axial stretch stay exactly zero, and are dropped without a trial."""
    assert tip_mass.counts["beam"]["torsion"] == 0
    assert tip_mass.counts["beam"]["bending_y"] == 0
    assert tip_mass.counts["beam"]["axial"] == 0
    assert {("beam", "torsion"), ("beam", "bending_y"), ("beam", "axial")} <= set(tip_mass.dropped)
    assert any("torsion of body 'beam' never excited" in n for n in tip_mass.notes)
    assert tip_mass.reference_converged
    assert tip_mass.convergence[("beam", "bending_z")] <= TOL
    ran = [tuple(sorted(t.counts["beam"].items())) for t in tip_mass.trials]
    assert len(ran) == len(set(ran))  # no mode set run twice
    for t in tip_mass.trials:
        assert t.compile_s >= 0 and t.run_s >= 0 and t.n_coordinates is not None and t.steps > 0
    assert "reference" in tip_mass.table() and tip_mass.to_dict()["counts"] == tip_mass.counts


# ---------------------------------------------------------------------------------------------
# the search on synthetic outputs of known error: no simulation
# ---------------------------------------------------------------------------------------------
class Fake:
    """A stand-in trajectory: the model's modal counts, and a status."""

    def __init__(self, counts, status=0, why=""):
        self.counts, self.status, self.why, self.num_steps = counts, status, why, 7

    def failure(self):
        return self.why


def modal_counts(model, body="beam"):
    names = [c for b, c in model.coordinate_names() if b == body]
    return {f: sum(n.startswith(p) for n in names) for f, p in
            (("bending_y", "bend_y"), ("bending_z", "bend_z"), ("axial", "axial"), ("torsion", "torsion"))}


def synthetic_scene(bending_y=8, axial=3, torsion=2):
    beam = fm.Beam("beam", 1.0, bending_y=bending_y, axial=axial, torsion=torsion, points={"tip": 1.0})
    hub = fm.Body("hub", 1.0)
    return fm.Scene([hub, beam], [fm.Revolute("spin", None, "hub", (0.0, 0.0, 1.0)), fm.Fixed("root", "hub", "beam")])


TS = np.linspace(0.0, 1.0, 11)


def synthetic_outputs(model, traj):
    """Two outputs, each converging with one family: e_bend(n) ~ 0.5^n - 0.5^8, e_axial(n) ~
    0.1 (0.2^n - 0.2^3); NaN with one axial shape."""
    n = traj.counts
    axial = np.cos(TS) * (1 + 0.1 * 0.2 ** n["axial"]) if n["axial"] != 1 else np.full(TS.shape, np.nan)
    return {"bend": np.sin(TS + 0.1) * (1 + 0.5 ** n["bending_y"]), "axial": axial}


class Recorder:
    """A manoeuvre-like object: ``simulate(model, **options)``, failing as told."""

    def __init__(self):
        self.calls, self.options = [], []

    def simulate(self, model, **options):
        n = modal_counts(model)
        self.calls.append(n)
        self.options.append(options)
        if n["bending_y"] <= 6:
            raise fm.SimulationError("the solver blew up")
        if n["torsion"] == 0:
            return Fake(n, status=1, why="failed at t = 0.5: the step limit (max_steps) was reached")
        return Fake(n)


def expected_error(n):
    bend = abs(0.5 ** n["bending_y"] - 0.5**8) * np.max(np.abs(np.sin(TS + 0.1))) / \
        np.max(np.abs(np.sin(TS + 0.1) * (1 + 0.5**8)))
    axial = 0.1 * abs(0.2 ** n["axial"] - 0.2**3) / (1 + 0.1 * 0.2**3)
    return {"bend": bend, "axial": axial}


def test_search_on_known_errors_counts_failures_as_failing():
    rec = Recorder()
    res = fm.select_modes(synthetic_scene(), rec, synthetic_outputs, {"bend": 0.01, "axial": 0.01},
                          options={"max_steps": 5})
    # e_bend(7) = 3.9e-3, e_bend(6) = 1.2e-2 (and 6 raises anyway); e_axial(2) = 3.2e-3,
    # e_axial(1) NaN; torsion 0 fails its simulation: the answer is 7, 2, 1
    assert res.counts == {"beam": {"torsion": 1, "axial": 2, "bending_y": 7}}
    assert res.errors == pytest.approx(expected_error(res.counts["beam"]), rel=1e-9)
    assert all(o == {"throw": False, "max_steps": 5} for o in rec.options)
    assert len(rec.calls) == len(res.trials)  # each mode set run once
    assert len({tuple(sorted(c.items())) for c in rec.calls}) == len(rec.calls)
    nb = res.neighbours
    assert set(nb) == {("beam", "torsion"), ("beam", "axial"), ("beam", "bending_y")}
    assert "step limit" in nb[("beam", "torsion")].failure and math.isinf(nb[("beam", "torsion")].error)
    assert "NaN or inf" in nb[("beam", "axial")].failure
    assert "blew up" in nb[("beam", "bending_y")].failure
    assert not any(t.passed for t in nb.values())
    for t in res.trials:  # a failed trial is failing, never a NaN
        assert t.passed == (t.failure is None and all(t.errors[k] <= 0.01 for k in t.errors))
        assert not any(math.isnan(v) for v in t.errors.values())
        if t.failure is None:
            assert t.errors == pytest.approx(expected_error(t.counts["beam"]), rel=1e-9, abs=1e-15)
    assert res.reference_converged
    assert res.scene.bodies[1].bending_y == 7 and res.scene.bodies[1].axial == 2
    assert res.scene.bodies[1].torsion == 1 and res.scene.bodies[0] == synthetic_scene().bodies[0]


def test_unconverged_reference_is_said():
    """With 4 bending shapes as the reference, 3 differ by 5.8e-2 > 1e-2: the reference
    itself is not converged at that tolerance."""
    sc = synthetic_scene(bending_y=4, axial=3, torsion=1)
    with pytest.warns(fm.AccuracyWarning, match="bending_y of body 'beam'"):
        res = fm.select_modes(sc, lambda m: Fake(modal_counts(m)), synthetic_outputs, 0.01, bodies={"beam": ["bending_y"]})
    assert not res.reference_converged
    assert res.counts == {"beam": {"bending_y": 4}}
    assert res.convergence[("beam", "bending_y")] > 0.01
    assert any("unconverged" in n for n in res.notes)


def test_plate_families_and_per_mode_damping():
    """A plate's four families; a per-mode damping ratio follows its modes by name."""
    plate = fm.Plate("plate", 1.0, 0.5, 0.01, modes_x=3, modes_y=2, membrane_x=2, membrane_y=2,
                     damping_ratio=tuple(0.01 * (k + 1) for k in range(6 + 4 + 4)))
    sc = fm.Scene([plate], [fm.Fixed("root", None, "plate")])

    def outputs(model, traj):
        names = [c for b, c in model.coordinate_names() if b == "plate"]
        nx = len({n.split("_")[0] for n in names if n.startswith("w")})
        return np.array([1.0 + 0.1 ** nx, 2.0])

    res = fm.select_modes(sc, lambda m: m, outputs, 0.01)
    # the error falls with the X functions only: e(2) = 9.0e-3, e(1) = 9.9e-2. The membrane
    # functions go (no membrane_x, no in-plane modes at all, so membrane_y goes with it), and one Y
    # function stays (no Y functions would leave no transverse modes)
    assert res.counts == {"plate": {"membrane_x": 0, "membrane_y": 0, "modes_y": 1, "modes_x": 2}}
    assert res.reference_converged
    ratios = dict(zip(plate.discretize().mode_names, plate.damping_ratio))
    kept = res.scene.bodies[0]
    assert tuple(kept.damping_ratio) == tuple(ratios[n] for n in kept.discretize().mode_names)


def test_modal_body_keeps_its_first_modes():
    rng = np.random.default_rng(0)
    Q, n = 8, 6
    body = fm.ModalBody("fe", positions=rng.normal(size=(Q, 3)), masses=np.ones(Q),
                        shapes=rng.normal(size=(Q, 3, n)), stiffness=np.diag(np.arange(1.0, n + 1) ** 2),
                        damping_ratio=(0.01, 0.02, 0.03, 0.04, 0.05, 0.06))
    sc = fm.Scene([body], [fm.Fixed("root", None, "fe")])
    res = fm.select_modes(sc, lambda m: m, lambda m, t: np.array([1.0 + 0.5 ** m.nv]), 0.05)
    assert res.counts == {"fe": {"modes": 4}}  # e(4) = 4.6e-2, e(3) = 1.1e-1
    kept = res.scene.bodies[0]
    assert kept.stiffness.shape == (4, 4) and kept.shapes.shape == (Q, 3, 4)
    assert tuple(kept.damping_ratio) == (0.01, 0.02, 0.03, 0.04)


# ---------------------------------------------------------------------------------------------
# input errors
# ---------------------------------------------------------------------------------------------
def _quiet(model):
    return Fake(modal_counts(model))


@pytest.mark.parametrize("kwargs,match", [
    ({"bodies": ["blade"]}, "no body 'blade' in the scene"),
    ({"bodies": ["hub"]}, "body 'hub' is a rigid Body"),
    ({"bodies": {"beam": ["bending"]}}, "body 'beam' \\(Beam\\) has no mode family 'bending'"),
    ({"bodies": {"beam": ["bending_z"]}}, "body 'beam': family 'bending_z' has no modes"),
    ({"tolerance": 0.0}, "tolerance' must be a positive number, got 0.0"),
    ({"tolerance": -1e-3}, "must be a positive number"),
    ({"tolerance": float("nan")}, "must be a positive number"),
    ({"tolerance": {"bend": 0.01, "axial": 0.0}}, "tolerance of output 'axial' must be a positive number"),
])
def test_bad_input_is_named(kwargs, match):
    kw = {"tolerance": 0.01, **kwargs}
    tol = kw.pop("tolerance")
    with pytest.raises(fm.SceneError, match=match):
        fm.select_modes(synthetic_scene(), _quiet, synthetic_outputs, tol, **kw)


def test_a_body_with_no_modes_is_named():
    beam = fm.Beam("beam", 1.0, bending_y=0)
    sc = fm.Scene([beam], [fm.Fixed("root", None, "beam")])
    with pytest.raises(fm.SceneError, match=r"body 'beam' has no modes \(bending_y = 0, bending_z = 0"):
        fm.select_modes(sc, _quiet, synthetic_outputs, 0.01, bodies=["beam"])
    with pytest.raises(fm.SceneError, match="no flexible body with modes"):
        fm.select_modes(sc, _quiet, synthetic_outputs, 0.01)


def test_outputs_that_change_shape_or_name_are_named():
    def growing(model, traj):
        return {"tip": np.zeros(traj.counts["bending_y"]) + 1.0}

    with pytest.raises(fm.SceneError, match=r"output 'tip' has shape \(\d,\) for beam: .* but \(8,\) for the reference"):
        fm.select_modes(synthetic_scene(), _quiet, growing, 0.01)

    def renamed(model, traj):
        return {"tip" if traj.counts["bending_y"] == 8 else "end": np.ones(3)}

    with pytest.raises(fm.SceneError, match=r"returned \['end'\] .* but \['tip'\] for the reference"):
        fm.select_modes(synthetic_scene(), _quiet, renamed, 0.01)
    with pytest.raises(fm.SceneError, match="output 'tip' is zero all through the reference run"):
        fm.select_modes(synthetic_scene(), _quiet, lambda m, t: {"tip": np.zeros(3)}, 0.01)
    with pytest.raises(fm.SceneError, match=r"names outputs \['tip'\], but outputs\(model, traj\) returns \['axial', 'bend'\]"):
        fm.select_modes(synthetic_scene(), _quiet, synthetic_outputs, {"tip": 0.01})
    with pytest.raises(fm.SceneError, match="'manoeuvre' must be a flexmb.control.Manoeuvre or a callable"):
        fm.select_modes(synthetic_scene(), 3.0, synthetic_outputs, 0.01)
    with pytest.raises(fm.SceneError, match="'outputs' must be a callable"):
        fm.select_modes(synthetic_scene(), _quiet, None, 0.01)


def test_a_failing_reference_is_an_error():
    def broken(model):
        return Fake(modal_counts(model), status=1, why="failed at t = 0: the state became NaN or inf")

    with pytest.raises(fm.SimulationError, match="the reference .* failed: the simulation failed: failed at t = 0"):
        fm.select_modes(synthetic_scene(), broken, synthetic_outputs, 0.01)
