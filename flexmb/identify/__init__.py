"""Identification: fit a model's physical parameters (modal frequencies and damping ratios,
masses and inertias, joint springs, dampers and offsets) to measured motion, with standard
errors, correlations and an identifiability verdict (docs/identification.md).

    import flexmb.identify as fid
    params = [fid.frequency("beam", 0), fid.damping_ratio("beam", 0, 0.02), fid.mass("tip")]
    run = fid.Experiment(state0, [fid.angular_velocity("hub", ts, gyro, 1e-3),
                                  fid.point("tip", ts, acc, 0.05, quantity="acceleration", axes="hub")],
                         args=torque_profile)
    problem = fid.Problem(model, params, [run], controls=slew_torque)
    result = fid.fit(problem)          # Levenberg-Marquardt, forward-mode Jacobian
    print(result.report())             # values, standard errors, residuals, warnings

Layout: :mod:`._parameters` (what a parameter is, its transform, ``x -> Model``),
:mod:`._measurements` (sensor models), :mod:`._problem` (experiments -> one residual vector),
:mod:`._fit` (solvers, covariance, identifiability).
"""

from ._parameters import (Parameter, KINDS, frequency, damping_ratio, mass, inertia, joint_stiffness, joint_damping,
                          joint_offset, frequencies, ParameterSet)
from ._measurements import Measurement, point, coordinate, angular_velocity, attitude, strain
from ._problem import Experiment, Problem
from ._fit import (FAST_COMPILE, SE_FLOOR, SE_TOL, STEP_WARN, STOPS, ConvergenceWarning, Fit,
                   IdentifiabilityWarning, fit, fit_many, jacobian, model_form_threshold, screen_candidates,
                   step_in_se)

__all__ = [
    "Parameter", "KINDS", "frequency", "damping_ratio", "mass", "inertia", "joint_stiffness", "joint_damping",
    "joint_offset", "frequencies", "ParameterSet",
    "Measurement", "point", "coordinate", "angular_velocity", "attitude", "strain",
    "Experiment", "Problem",
    "FAST_COMPILE", "SE_FLOOR", "SE_TOL", "STEP_WARN", "STOPS", "ConvergenceWarning", "Fit",
    "IdentifiabilityWarning", "fit", "fit_many", "jacobian", "model_form_threshold", "screen_candidates", "step_in_se",
]
