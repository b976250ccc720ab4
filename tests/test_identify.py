"""Identification (flexmb.identify): fitted parameters, their error bars and the verdicts, on
synthetic data whose truth is known (float64).

Expected values come from the data's generating model and from statistics: a fit to data with
Gaussian noise of the stated sigma is unbiased to first order, its Gauss-Newton intervals cover
the truth at their nominal rate, its whitened residual RMS is 1; a model that cannot produce
the data (too few modes) leaves a residual above the noise; parameters that enter only as a
ratio cannot be separated.
"""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexmb as fm
import flexmb.identify as fid
from flexmb import scenes

# the slewing appendage: 3 s, 50 Hz samples of a hub gyro, the tip position in hub axes and the
# root curvature (a strain gauge); a short torque pulse excites both bending modes
T1, N = 3.0, 150
TS = np.linspace(T1 / N, T1, N)
SLEW = {"torque": 2.0, "duration": 0.3}
SIGMA = {"gyro": 2e-5, "tip": 1e-3, "gauge": 2e-4}


def _measurements(ts=TS):
    zero = np.zeros((ts.size, 3))
    return [fid.angular_velocity("hub", ts, zero, SIGMA["gyro"]),
            fid.point("tip", ts, zero, SIGMA["tip"], axes="hub"),
            fid.strain("beam", 0.1, ts, zero[:, 0], SIGMA["gauge"], component="curvature_y")]


PARAMS = [fid.frequency("beam", 0), fid.frequency("beam", 1), fid.damping_ratio("beam", 0),
          fid.damping_ratio("beam", 1), fid.mass("tip")]


def _appendage_problem(model, guesses=None):
    params = PARAMS if guesses is None else [dataclasses.replace(p, guess=g) for p, g in zip(PARAMS, guesses)]
    return fid.Problem(model, params, [fid.Experiment(model.state(), _measurements(), args=SLEW)],
                       controls=scenes.slew_torque, rtol=1e-6, atol=1e-6)


@pytest.fixture(scope="module")
def appendage():
    """The 2-mode appendage, its true parameters (the scene's) and a problem started 1 % off in
    the frequencies (within a phase error of a fraction of a cycle over the 3 s: the loss is
    multimodal in them) and 20 % off in the damping ratios and the tip mass."""
    model = fm.compile_scene(scenes.appendage(bending=2))
    truth = _appendage_problem(model).guess
    start = truth * np.array([1.01, 0.99, 1.2, 0.8, 1.2])
    problem = _appendage_problem(model, start)
    return model, truth, problem


@pytest.fixture(scope="module")
def appendage_fit(appendage):
    model, truth, problem = appendage
    data = problem.synthetic_data(truth, seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", fid.IdentifiabilityWarning)
        return problem, problem.with_data(data), fid.fit(problem.with_data(data))


def test_recovers_two_modes_two_damping_ratios_and_a_tip_mass(appendage, appendage_fit):
    _, truth, _ = appendage
    _, _, result = appendage_fit
    se = np.sqrt(np.diag(result.covariance))
    assert result.identifiable and result.converged
    assert np.all(np.abs(result.x - truth) < 3 * se), (result.x, truth, se)
    # at the noise floor: the whitened RMS is 1 (its spread for ~1000 residuals is ~0.02)
    assert abs(result.rms - 1) < 0.05
    for label, v in result.normalized_rms.items():
        assert 0.9 < v < 1.1, label
    # the fit is informative: every parameter to better than 30 % (damping of mode 2 the worst)
    assert np.all(se / truth < 0.3)
    # at the noise floor (RMS within 5 % of 1) within 15 iterations
    assert np.flatnonzero(np.asarray(result.history["rms"]) <= 1.05)[0] < 15


def test_model_at_sets_clamped_frequencies_and_ratios(appendage):
    """``K = K0 + M V diag(w^2 - w0^2) V^T M``: the body's generalized eigenproblem then gives
    back the fitted frequencies, the ratios stay, and the tip's inertia scales with its mass."""
    model, truth, problem = appendage
    x = truth * np.array([1.2, 0.8, 1.5, 2.0, 1.4])
    m = problem.model_at(x)
    f, zeta = fid.frequencies(m, "beam")
    np.testing.assert_allclose(f, x[:2], rtol=1e-10)
    np.testing.assert_allclose(zeta, x[2:4], rtol=1e-10)
    np.testing.assert_allclose(fm.body_param(m, "mass", "tip"), x[4], rtol=1e-14)
    np.testing.assert_allclose(fm.body_param(m, "inertia", "tip"), 1.4 * fm.body_param(model, "inertia", "tip"),
                               rtol=1e-14)
    # a frequency alone keeps the mode's damping ratio
    only = fid.Problem(model, [fid.frequency("beam", 1, 7.0)], problem.experiments, controls=scenes.slew_torque)
    f, zeta = fid.frequencies(only.model_at([7.0]), "beam")
    np.testing.assert_allclose(f, [truth[0], 7.0], rtol=1e-10)
    np.testing.assert_allclose(zeta, truth[2:4], rtol=1e-10)


def test_model_form_error_shows_in_the_residual_and_biases_the_fit(appendage, appendage_fit):
    """Data from a 4-mode appendage fitted with 2 modes (docs/identification.md, "Model-form
    error"): part of the missing modes' response stays in the residual (s^2 above 1 by a
    chi-square test, flagged), and the rest is absorbed by biased parameters: the fitted
    frequencies fall below the 4-mode beam's own (the same shapes, so the same clamped
    frequencies), since the fit lowers them to make up for the flexibility of the missing
    modes, by far more than their error bars claim. The documented case: mode 2 about 1.5 %
    low, some 50 standard errors."""
    model, truth, problem = appendage
    rich = fm.compile_scene(scenes.appendage(bending=4))
    f4, _ = fid.frequencies(rich, "beam")
    np.testing.assert_allclose(f4[:2], truth[:2], rtol=1e-6)   # beam functions are exact modes
    data = _appendage_problem(rich).synthetic_data(_appendage_problem(rich).guess, seed=2)
    with pytest.warns(fid.IdentifiabilityWarning, match="well above 1"):
        result = fid.fit(problem.with_data(data))
    assert result.s2 > fid.model_form_threshold(result.dof)
    assert result.normalized_rms["beam.strain[curvature_y@0.1]"] > 1.15   # the gauge sees modes 3, 4 most
    se = np.sqrt(np.diag(result.covariance))
    relative = result.x[:2] / truth[:2] - 1
    assert np.all(relative < 0), relative
    assert -0.03 < relative[1] < -0.005, relative        # documented: -1.5 %
    assert np.all(np.abs(result.x[:2] - truth[:2]) > 3 * se[:2])


# ---------------------------------------------------------------------------------------------
# a torsion pendulum: a disc on a hinge with a spring and a damper
# ---------------------------------------------------------------------------------------------
TORSION = {"inertia": 0.2, "k": 8.0, "c": 0.1, "theta0": 0.3}
TT = np.linspace(0.1, 4.0, 40)


def _torsion(damping=TORSION["c"]):
    disc = fm.Body("disc", 1.0, inertia=np.diag([0.15, 0.15, TORSION["inertia"]]))
    hinge = fm.Revolute("spring", None, "disc", (0.0, 0.0, 1.0), stiffness={"angle": TORSION["k"]},
                        damping={"angle": damping})
    model = fm.compile_scene(fm.Scene([disc], [hinge], fm.NoGravity()))
    state = model.state(q=[TORSION["theta0"]])
    return model, state


@pytest.fixture(scope="module")
def torsion():
    return _torsion()


def _torsion_problem(model, state, params, sigma=2e-3):
    run = fid.Experiment(state, [fid.coordinate("spring", "angle", TT, np.zeros(TT.size), sigma)])
    return fid.Problem(model, params, [run], rtol=1e-7, atol=1e-7)


def test_intervals_cover_the_truth_at_their_nominal_rate(torsion):
    """20 noise draws, each fitted (one vmap): the +-2 sigma intervals of stiffness and damping
    contain the truth in 85-100 % of the 40 cases (nominal 95.4 %), and the estimates scatter as
    their standard errors say."""
    model, state = torsion
    params = [fid.joint_stiffness("spring", "angle", 9.0), fid.joint_damping("spring", "angle", 0.12)]
    problem = _torsion_problem(model, state, params)
    truth = np.array([TORSION["k"], TORSION["c"]])
    draws = [problem.synthetic_data(truth, seed=s) for s in range(20)]
    fits = fid.fit_many(problem, draws)
    x = np.stack([f.x for f in fits])
    se = np.stack([np.sqrt(np.diag(f.covariance)) for f in fits])
    covered = np.abs(x - truth) <= 2 * se
    assert 0.85 <= covered.mean() <= 1.0, covered.mean()
    # the spread of the estimates matches the stated standard errors (chi-square, 19 dof: the
    # ratio lies in [0.6, 1.4] with probability 0.99)
    ratio = x.std(0, ddof=1) / se.mean(0)
    assert np.all((ratio > 0.6) & (ratio < 1.4)), ratio
    assert all(f.identifiable for f in fits)


def test_parameters_entering_as_a_ratio_are_reported_not_fitted():
    """An undamped free oscillation depends on the spring and the inertia only through k / I:
    fitting k and I together is rank-deficient; the verdict names both, and neither gets a
    finite error bar."""
    model, state = _torsion(damping=0.0)
    params = [fid.joint_stiffness("spring", "angle", 9.0), fid.inertia("disc", "zz", 0.21)]
    problem = _torsion_problem(model, state, params)
    data = problem.synthetic_data([TORSION["k"], TORSION["inertia"]], seed=0)
    with pytest.warns(fid.IdentifiabilityWarning, match="not identifiable"):
        result = fid.fit(problem.with_data(data))
    assert not result.identifiable
    assert set(result.not_identifiable) == {"spring.joint_stiffness[angle]", "disc.inertia[zz]"}
    assert np.all(np.isinf(np.sqrt(np.diag(result.covariance))))
    # ... while the ratio the data do determine is right
    k, inertia = result.x
    assert abs(k / inertia - TORSION["k"] / TORSION["inertia"]) < 0.01 * TORSION["k"] / TORSION["inertia"]


def test_lbfgs_with_reverse_mode_reaches_the_least_squares_fit(torsion):
    """optax's L-BFGS on the loss with reverse-mode gradients lands where Levenberg-Marquardt
    does (within a tenth of a standard error)."""
    model, state = torsion
    params = [fid.joint_stiffness("spring", "angle", 9.0), fid.joint_damping("spring", "angle", 0.12)]
    problem = _torsion_problem(model, state, params)
    problem = problem.with_data(problem.synthetic_data([TORSION["k"], TORSION["c"]], seed=5))
    lm = fid.fit(problem)
    # LM stopped by its test, a hundredth of a standard error from the linearised minimum
    assert lm.stop == fid.STOPS[1] and lm.step_se <= fid.SE_TOL, (lm.stop, lm.step_se)
    lb = fid.fit(problem, method="lbfgs", max_iter=200)
    se = np.sqrt(np.diag(lm.covariance))
    assert np.all(np.abs(lb.x - lm.x) < 0.1 * se), (lb.x, lm.x, se)
    assert abs(lb.rms - lm.rms) < 1e-4


def test_attitude_sensor_follows_the_damped_oscillator_and_ignores_the_mount_offset(torsion):
    """An attitude sensor on the torsion disc predicts ``Rz(theta(t))`` with ``theta`` the
    damped oscillator's closed form; the hinge's mount offset moves the disc but does not turn
    it, so the attitude residual's column for ``joint_offset`` is exactly zero (the data cannot
    determine it), while the spring's is not."""
    model, state = torsion
    I, k, c, th0 = TORSION["inertia"], TORSION["k"], TORSION["c"], TORSION["theta0"]
    w0, a = np.sqrt(k / I), c / (2 * I)
    wd = np.sqrt(w0 ** 2 - a ** 2)
    theta = th0 * np.exp(-a * TT) * (np.cos(wd * TT) + a / wd * np.sin(wd * TT))
    cz, sz = np.cos(theta), np.sin(theta)
    Rz = np.zeros((TT.size, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = cz, -sz, sz, cz, 1.0
    params = [fid.joint_stiffness("spring", "angle", k), fid.joint_offset("spring", "x", 0.0)]
    problem = fid.Problem(model, params, [fid.Experiment(state, [fid.attitude("disc", TT, Rz, 1e-3)])],
                          rtol=1e-10, atol=1e-10)
    pred = problem.predict([k, 0.0])[0]["disc.attitude"]
    np.testing.assert_allclose(pred, Rz, atol=1e-7)
    r, J = fid.jacobian(problem, [k, 0.25])
    assert np.abs(r).max() < 1e-3   # (1e-7 rad over sigma 1e-3)
    assert np.all(J[:, 1] == 0.0) and np.abs(J[:, 0]).max() > 1.0


def test_experiments_of_one_layout_run_in_one_vmap(torsion):
    """Two runs from different initial angles with the same sensors form one vmapped group; a
    third with other sample times its own. The residual is the concatenation of the three
    problems' own residuals (each simulated alone)."""
    model, state = torsion
    params = [fid.joint_stiffness("spring", "angle", 9.0)]
    other = np.linspace(0.2, 3.0, 15)

    def run(theta0, ts):
        return fid.Experiment(model.state(q=[theta0]), [fid.coordinate("spring", "angle", ts, np.zeros(ts.size), 1e-3)])

    runs = [run(0.3, TT), run(-0.5, TT), run(0.1, other)]
    together = fid.Problem(model, params, runs, rtol=1e-9, atol=1e-9)
    assert [g.members for g in together.groups] == [(0, 1), (2,)]
    x = np.array([7.5])
    alone = np.concatenate([np.asarray(fid.Problem(model, params, [r], rtol=1e-9, atol=1e-9).residual_x(x))
                            for r in runs])
    np.testing.assert_allclose(np.asarray(together.residual_x(x)), alone, rtol=1e-12, atol=1e-12)
    labels = [(label, i) for label, i, _ in together.blocks()]
    assert labels == [("spring.angle", 0), ("spring.angle", 1), ("spring.angle", 2)]


# ---------------------------------------------------------------------------------------------
# bad input: named errors, before anything is compiled
# ---------------------------------------------------------------------------------------------
def test_bad_input_gets_named_errors(torsion):
    model, state = torsion
    ok = [fid.coordinate("spring", "angle", TT, np.zeros(TT.size), 1e-3)]
    run = fid.Experiment(state, ok)
    k = fid.joint_stiffness("spring", "angle")

    def problem(params=(k,), measurements=ok, **kw):
        return fid.Problem(model, list(params), [fid.Experiment(state, measurements, **kw)])

    with pytest.raises(fm.SceneError, match="unknown joint 'sprung'"):
        problem([fid.joint_stiffness("sprung", "angle")])
    with pytest.raises(fm.SceneError, match="unknown body 'beam'"):
        problem([fid.frequency("beam", 0)])
    with pytest.raises(fm.SceneError, match="body 'disc' is rigid"):
        problem([fid.frequency("disc", 0)])
    with pytest.raises(fm.SceneError, match="no free coordinate 'twist'"):
        problem([fid.joint_damping("spring", "twist")])
    with pytest.raises(fm.SceneError, match="component must be one of"):
        problem([fid.inertia("disc", "xy")])
    with pytest.raises(fm.SceneError, match="given twice"):
        problem([k, k])
    with pytest.raises(fm.SceneError, match="guess -1.0 must lie strictly inside"):
        problem([fid.joint_stiffness("spring", "angle", -1.0)])
    with pytest.raises(fm.SceneError, match="unknown point 'tip'"):
        problem(measurements=[fid.point("tip", TT, np.zeros((TT.size, 3)), 1e-3)])
    with pytest.raises(fm.SceneError, match="unknown body 'hub'"):
        problem(measurements=[fid.angular_velocity("hub", TT, np.zeros((TT.size, 3)), 1e-3)])
    with pytest.raises(fm.SceneError, match=r"mismatched sample times"):
        fid.coordinate("spring", "angle", TT, np.zeros(TT.size - 1), 1e-3)
    with pytest.raises(fm.SceneError, match="times must increase strictly"):
        fid.coordinate("spring", "angle", TT[::-1], np.zeros(TT.size), 1e-3)
    bad = np.zeros(TT.size)
    bad[7] = np.nan
    with pytest.raises(fm.SceneError, match=r"'spring.angle'.*NaN.*sample 7"):
        fid.coordinate("spring", "angle", TT, bad, 1e-3)
    with pytest.raises(fm.SceneError, match="sigma"):
        fid.coordinate("spring", "angle", TT, np.zeros(TT.size), 0.0)
    with pytest.raises(fm.SceneError, match="before t0"):
        problem(t0=1.0)
    with pytest.raises(fm.SceneError, match="not a beam"):
        problem(measurements=[fid.strain("disc", 0.1, TT, np.zeros(TT.size), 1e-3)])
    p = fid.Problem(model, [k], [run])
    with pytest.raises(fm.SceneError, match="unknown method 'newton'"):
        fid.fit(p, method="newton")
    with pytest.raises(fm.SceneError, match="patience must be an integer >= 1"):
        fid.fit(p, patience=0)
    with pytest.raises(fm.SceneError, match="se_tol must be a number >= 0"):
        fid.fit(p, se_tol=-1.0)
    with pytest.raises(fm.SceneError, match="compiler_options must be 'fast', None or a dict"):
        fid.fit(p, compiler_options="fastest")
    nan_data = jax_tree_with_nan(p.data)
    with pytest.raises(fm.SceneError, match="'spring.angle'.*NaN"):
        p.with_data(nan_data)


def test_a_failed_solve_is_a_nan_residual_not_an_error(appendage):
    """A trial point whose simulation fails (here: too few steps allowed) gives NaN residuals,
    which a fit rejects as a worse point: the accelerometer's dynamics at the failed solve's NaN
    states must not raise a run-time check (it did: the whole fit stopped with an error)."""
    import jax
    model, truth, _ = appendage
    ts = TS[:10]
    acc = fid.point("tip", ts, np.zeros((ts.size, 3)), 1e-2, quantity="acceleration", axes="hub")
    p = fid.Problem(model, PARAMS[:1], [fid.Experiment(model.state(), [acc], args=SLEW)],
                    controls=scenes.slew_torque, max_steps=4)
    r = np.asarray(jax.jit(lambda x: p.residual_x(x))(truth[:1]))
    assert r.shape == (3 * ts.size,) and np.isnan(r).all()


def jax_tree_with_nan(data):
    out = [[np.array(a, float) for a in group] for group in data]
    out[0][0][0, 3] = np.nan
    return tuple(tuple(g) for g in out)


def test_model_form_threshold_is_the_chi_square_quantile():
    """The warning's threshold is the upper 3.2e-5 quantile (normal z = 4) of chi-square over
    its degrees of freedom, to 1 % from 30 to 10^5 dof."""
    from scipy import stats
    for dof in (30, 38, 100, 1045, 10**5):
        exact = stats.chi2.isf(stats.norm.sf(4.0), dof) / dof
        assert abs(fid.model_form_threshold(dof) / exact - 1) < 0.01, dof


def test_screen_candidates_grid_the_frequencies(appendage):
    _, truth, problem = appendage
    X = fid.screen_candidates(problem, 50, spread=0.3)
    assert X.shape == (50, 5)          # the guess and a 7 x 7 grid over the two frequencies
    np.testing.assert_array_equal(X[0], problem.guess)
    np.testing.assert_array_equal(X[1:, 2:], np.tile(problem.guess[2:], (49, 1)))
    for i in range(2):
        assert X[1:, i].min() >= problem.guess[i] / 1.3 and X[1:, i].max() <= problem.guess[i] * 1.3
        assert np.unique(X[1:, i]).size == 7


def test_step_in_se_is_the_gauss_newton_step_in_standard_errors():
    """For a linear residual ``r = A x - y`` the Gauss-Newton step from ``x`` reaches the least-
    squares solution ``x*`` exactly, so its length in standard errors is ``|A (x - x*)| / s``
    with ``s^2 = |r(x)|^2 / (m - p)``; at ``x*`` it is 0, and one standard error off along a
    parameter (the covariance ``s^2 (A^T A)^-1`` at ``x*``) it is close to 1."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(200, 3))
    y = A @ np.array([1.0, -2.0, 0.5]) + rng.normal(size=200)
    xs = np.linalg.lstsq(A, y, rcond=None)[0]
    assert fid.step_in_se(A @ xs - y, A) < 1e-10
    x = xs + np.array([0.3, -0.1, 0.2])
    r = A @ x - y
    s = np.sqrt(r @ r / (200 - 3))
    assert np.isclose(fid.step_in_se(r, A), np.linalg.norm(A @ (x - xs)) / s, rtol=1e-12)
    s_star = np.sqrt(np.sum((A @ xs - y) ** 2) / 197)
    se0 = s_star * np.sqrt(np.linalg.inv(A.T @ A)[0, 0])
    x1 = xs + np.array([se0, 0.0, 0.0])
    # one standard error along e0: se0 |A e0| / s(x1) = sqrt((A^T A)_00 [(A^T A)^-1]_00) s*/s(x1),
    # at least 1 (equality for a column orthogonal to the others; these nearly are), and
    # s(x1) ~ s* (a one-sigma step raises |r|^2 by about 1 of about 200)
    expected = se0 * np.linalg.norm(A[:, 0]) / np.sqrt(np.sum((A @ x1 - y) ** 2) / 197)
    assert np.isclose(fid.step_in_se(A @ x1 - y, A), expected, rtol=1e-12)
    assert 0.99 < fid.step_in_se(A @ x1 - y, A) < 1.1
    assert fid.step_in_se(np.full(200, np.nan), A) == np.inf
    assert fid.step_in_se(r[:3], A[:3]) == np.inf   # m <= p: no residual variance


def _base_drive(t, a):
    """A base slewed from rest: ``amp (1 - cos(w t))``."""
    return a["amp"] * (1.0 - jnp.cos(a["w"] * t))


def test_experiments_with_their_own_prescribed_motion_fit_together():
    """Two experiments differ only in the prescribed slew of the base that carries the torsion
    disc (``Experiment(prescribed_args=...)``). The disc's relative angle obeys
    ``I (phi'' + theta_b'') = -k phi - c phi'``, a forced damped oscillator, so each
    experiment's prediction must follow its own slew (against SciPy's solution of that scalar
    equation); they run in one vmap, and a fit of ``k`` and ``c`` to both recovers them."""
    from scipy.integrate import solve_ivp

    base = fm.Body("base", 1.0, inertia=np.diag([0.3, 0.3, 0.3]))
    disc = fm.Body("disc", 1.0, inertia=np.diag([0.15, 0.15, TORSION["inertia"]]))
    joints = [fm.Revolute("drive", None, "base", (0.0, 0.0, 1.0), prescribed={"angle": _base_drive},
                          prescribed_args={"amp": 0.1, "w": 3.0}),
              fm.Revolute("spring", "base", "disc", (0.0, 0.0, 1.0), stiffness={"angle": TORSION["k"]},
                          damping={"angle": TORSION["c"]})]
    model = fm.compile_scene(fm.Scene([base, disc], joints, fm.NoGravity()))
    slews = [{"amp": 0.1, "w": 3.0}, {"amp": 0.25, "w": 5.0}]
    runs = [fid.Experiment(model.state(), [fid.coordinate("spring", "angle", TT, np.zeros(TT.size), 1e-3)],
                           prescribed_args={"drive": a}) for a in slews]
    params = [fid.joint_stiffness("spring", "angle", 9.0), fid.joint_damping("spring", "angle", 0.12)]
    problem = fid.Problem(model, params, runs, rtol=1e-8, atol=1e-9)
    assert len(problem.groups) == 1   # one layout: one vmap over both experiments
    truth = np.array([TORSION["k"], TORSION["c"]])
    pred = problem.predict(truth)
    inertia = TORSION["inertia"]
    for a, p in zip(slews, pred):
        def rhs(t, y, a=a):
            forcing = -a["amp"] * a["w"] ** 2 * np.cos(a["w"] * t)   # -theta_b''
            return [y[1], forcing - (TORSION["k"] * y[0] + TORSION["c"] * y[1]) / inertia]

        ref = solve_ivp(rhs, (0.0, TT[-1]), [0.0, 0.0], t_eval=TT, rtol=1e-11, atol=1e-13).y[0]
        np.testing.assert_allclose(p["spring.angle"], ref, atol=1e-6)
    assert np.max(np.abs(pred[1]["spring.angle"])) > 2 * np.max(np.abs(pred[0]["spring.angle"]))
    result = fid.fit(problem.with_data(problem.synthetic_data(truth, seed=4)))
    se = np.sqrt(np.diag(result.covariance))
    assert result.identifiable and np.all(np.abs(result.x - truth) < 3 * se), (result.x, truth, se)


@pytest.mark.filterwarnings("ignore::flexmb.identify.IdentifiabilityWarning")   # s^2 is large too
def test_a_fit_stopped_far_from_its_minimum_warns(torsion):
    """One LM step from 25 % off leaves the fit many standard errors from its minimum: the
    result says so (``step_se``) and warns, naming what to change."""
    model, state = torsion
    params = [fid.joint_stiffness("spring", "angle", 6.0), fid.joint_damping("spring", "angle", 0.15)]
    problem = _torsion_problem(model, state, params)
    problem = problem.with_data(problem.synthetic_data([TORSION["k"], TORSION["c"]], seed=5))
    with pytest.warns(fid.ConvergenceWarning, match="standard errors from the minimum"):
        result = fid.fit(problem, max_iter=2)
    assert result.stop == fid.STOPS[0] and result.step_se > fid.STEP_WARN, (result.stop, result.step_se)
    assert any("standard errors from the minimum" in w for w in result.warnings)


def test_a_non_physical_trial_point_is_a_nan_residual_not_an_error(torsion):
    """An optimiser's long step can leave the physical set (here a moment of inertia that breaks
    the triangle inequality, 0.5 > 0.15 + 0.15). Inside a fit that trial's residual is NaN (a
    rejected step), not a run-time error that ends the fit (L-BFGS met one: an overflowing
    frequency made the modal stiffness non-finite)."""
    model, state = torsion
    problem = _torsion_problem(model, state, [fid.inertia("disc", "zz", 0.2)])
    residual = jax.jit(problem.residual_x)
    assert np.all(np.isfinite(np.asarray(residual(jnp.array([0.2])))))
    assert np.all(np.isnan(np.asarray(residual(jnp.array([0.5])))))
    assert np.all(np.isnan(np.asarray(residual(jnp.array([np.inf])))))
    with pytest.raises(fm.SceneError, match="inertia"):   # outside a fit, the value is refused by name
        problem.model_at([0.5])
