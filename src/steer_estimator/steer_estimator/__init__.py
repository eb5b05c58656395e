"""steer_estimator: estimate the cybernetic steering model's parameters from data.

The thesis's estimation chain (G. Xin, TU Delft, 2016, chapter 3): a
real-coded genetic algorithm followed by Levenberg-Marquardt on the output
error of the identification structure, plus what the thesis lacked:
parameter covariance, an identifiability report (the full model's
unresolvable direction, the identifiable combinations), a persistent-excitation
check and cross-validation.  Core modules import no ROS.

Public API (see :mod:`steer_estimator.estimation`)::

    from steer_estimator import FitSettings, fit, estimate, cross_validate
    result = fit(window, FitSettings(model='simplified', output='wheel_angle'))
    result.parameters, result.std, result.vaf, result.identifiability
"""

from .estimation import (FIT_KINDS, INITIAL_STATE_CHOICES, LOWER_BOUND_FLOORS, MODEL_CHOICES,
                         OUTPUT_CHOICES,
                         CrossValidationResult, EstimateResult, FitResult, FitSettings,
                         cross_validate, default_bounds, estimate, fit, predict,
                         prepare_window, truth_for_model, validate_window)
from .excitation import ExcitationError, ExcitationReport, excitation_report, require_excitation
from .ga import GAResult, run_ga
from .initial_state import InitialStateObjective
from .identifiability import IdentifiabilityReport, Uncertainty, analyze_jacobian
from .lm import LMResult, refine_lm
from .metrics import euclidean_distance, relative_error, vaf
from .objective import PENALTY_COST_PER_OUTPUT, WindowObjective

__all__ = [
    'FIT_KINDS', 'INITIAL_STATE_CHOICES', 'LOWER_BOUND_FLOORS', 'MODEL_CHOICES', 'OUTPUT_CHOICES',
    'CrossValidationResult', 'EstimateResult', 'FitResult', 'FitSettings',
    'cross_validate', 'default_bounds', 'estimate', 'fit', 'predict', 'prepare_window',
    'truth_for_model', 'validate_window',
    'ExcitationError', 'ExcitationReport', 'excitation_report', 'require_excitation',
    'GAResult', 'run_ga', 'InitialStateObjective',
    'IdentifiabilityReport', 'Uncertainty', 'analyze_jacobian',
    'LMResult', 'refine_lm',
    'euclidean_distance', 'relative_error', 'vaf',
    'PENALTY_COST_PER_OUTPUT', 'WindowObjective',
]
