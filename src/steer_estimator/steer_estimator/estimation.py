"""Estimation of the steering model's parameters from one window of data.

This is the stable public API of the estimation engine (used by
``steer-fit``, the experiments runner and the ROS node):

* :class:`FitSettings` -- every setting of a fit, thesis defaults.
* :func:`fit` -- one fit: genetic algorithm + Levenberg-Marquardt from
  scratch (``kind='global'``), or Levenberg-Marquardt only from a given start
  (``kind='warm_start'``).  Returns a :class:`FitResult`.
* :func:`estimate` -- repeated global fits (the thesis's 10 repetitions);
  returns an :class:`EstimateResult` with the best one and all of them.
* :func:`cross_validate` -- thesis section 4-1: fit on the first 2/3, VAF of
  the last 1/3.
* :func:`predict` -- the model's outputs for a window's inputs.
* :func:`validate_window`, :func:`prepare_window` -- data checks and
  resampling onto the model step.

Units are SI throughout (see :mod:`steer_model.parameters` for the
parameters' units): time [s], curvature [1/m], lateral error [m], torque
[N m], steering-wheel angle [rad].

Two methods (``FitSettings.method``):

* ``'closed-loop'`` (default): prediction-error identification of the
  driver alone from the measured wheel angle, with the vehicle's states from
  an observer and an AR noise model for the remnant
  (:mod:`steer_estimator.closed_loop`).  Consistent on closed-loop drives
  with remnant and wind, which is what real drives are.
* ``'thesis'``: the thesis's output error of the identification structure,
  described below; exact on the thesis's noise-free identification-structure
  data (``report/``, the ``thesis_*`` bags), biased on closed-loop data with
  remnant.

What a thesis-method fit does (thesis chapter 3, plus what the data can tell):

1. Check the window (finite values, increasing uniform time at the model
   step, at least ``min_duration`` seconds) and the persistent excitation of
   its inputs (:mod:`steer_estimator.excitation`); refuse with
   :class:`~steer_model.io.InputDataError` or
   :class:`~steer_estimator.excitation.ExcitationError` (both ``ValueError``).
2. Genetic algorithm (:mod:`steer_estimator.ga`) on the normalized output
   error (:mod:`steer_estimator.objective`), within the bounds (default
   thesis Table 3-1, see :func:`default_bounds`), in ``ga_islands``
   independent islands, on a decimated copy of the window
   (``ga_decimation``; exact zero-order hold at the coarser step).
3. Levenberg-Marquardt (:mod:`steer_estimator.lm`) in log-parameters: short
   screening runs from ``lm_starts`` stable, mutually distant GA members
   (the islands' bests first), then the best of them refined at the full
   rate.
4. Central-difference Jacobian at the optimum: identifiability report,
   covariance, standard errors, correlation and identifiable combinations
   (:mod:`steer_estimator.identifiability`); VAF of both outputs (Eq. 3-4);
   with a ground truth the Euclidean distance (Eq. 3-5) and relative errors.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, Dict, List, Mapping, Optional, Tuple, Union

import numpy as np
from steer_model.blas import single_threaded as single_threaded_blas
from steer_model.io import OPTIONAL_COLUMNS, InputDataError, SignalTable, resample_uniform
from steer_model.lpv import DEFAULT_MIN_SPEED, is_constant_speed
from steer_model.observer import SENSORS, DisturbancePrior, ObserverSettings
from steer_model.simulate import lsim
from steer_model.parameters import (COMBINATION_NAMES, FULL_PARAMETER_NAMES,
                                    VehicleParameters, identifiable_combinations,
                                    parameter_names, thesis_tables)
from steer_model.statespace import IDENT_STATES, OUTPUTS, to_full_parameters

from .excitation import (DEFAULT_EXCITATION_ORDER, DEFAULT_EXCITATION_RTOL, ExcitationError,
                         ExcitationReport, excitation_report)
from .ga import FITNESS_TRANSFORMS, SPACES, run_ga
from .identifiability import (DEFAULT_LOADING_THRESHOLD, DEFAULT_UNIDENTIFIABLE_RTOL,
                              DEFAULT_WEAK_RTOL, IdentifiabilityReport, Uncertainty,
                              add_log_covariance, analyze_jacobian)
from .closed_loop import (DriverWindow, NoiseModel, closed_loop_vaf, fit_closed_loop,
                          innovation_whiteness, score_at, tuned_observer_settings)
from .lm import LMResult, refine_lm
from .metrics import euclidean_distance, relative_error, vaf
from .initial_state import InitialStateObjective
from .input_noise import smooth_inputs
from .objective import OUTPUT_CHOICES, WindowObjective

__all__ = [
    'METHOD_CHOICES',
    'METHOD_DEFAULTS',
    'MODEL_CHOICES',
    'INITIAL_STATE_CHOICES',
    'OUTPUT_CHOICES',
    'FIT_KINDS',
    'vaf_summary',
    'LOWER_BOUND_FLOORS',
    'default_bounds',
    'FitSettings',
    'FitResult',
    'EstimateResult',
    'CrossValidationResult',
    'validate_window',
    'usable_stretch',
    'steady_speed',
    'prepare_window',
    'MAX_UPSAMPLING',
    'MAX_WINDOW_SAMPLES',
    'truth_for_model',
    'fit',
    'pool_score',
    'estimate',
    'cross_validate',
    'predict',
]

#: :func:`prepare_window` refuses a time base whose median step is more than
#: this many times the model step (a time in milliseconds; data too coarse to
#: interpolate), or whose resampling would make more than this many times the
#: samples it has (plus 1,000): a gap of hours.
MAX_UPSAMPLING = 10.0
#: Most samples one fit takes (:func:`validate_window`): an hour at 100 Hz.  A
#: fit's memory grows with its window (measured: 560 MB for an hour, thesis
#: method), so a longer input is refused rather than exhausting memory; fit it
#: in windows (``steer-fleet --window-s``).
MAX_WINDOW_SAMPLES = 360_000

#: ``FitSettings.method``: the closed-loop prediction-error method (default) or the thesis's.
METHOD_CHOICES = ('closed-loop', 'thesis')
#: ``FitSettings.observer_tuning``: how the observer's disturbance prior is chosen per window.
OBSERVER_TUNING_CHOICES = ('none', 'likelihood')
#: Per method, the defaults of the settings left at ``None``: the thesis's GA
#: searches all parameters (population 200, 100 generations); the closed-loop
#: method's GA searches (T_I, tau_p) only, the rest is linear (see
#: :mod:`steer_estimator.closed_loop`).
METHOD_DEFAULTS = {
    'thesis': {'population': 200, 'generations': 100, 'mutation_probability': 0.01,
               'ga_decimation': 2},
    'closed-loop': {'population': 80, 'generations': 10, 'mutation_probability': 0.1,
                    'ga_decimation': 4},
}
MODEL_CHOICES = ('full', 'simplified')
#: ``FitSettings.initial_state``: start from rest, or fit the initial state.
INITIAL_STATE_CHOICES = ('zero', 'estimate')
#: ``FitResult.kind``: from scratch (GA + LM) or LM from a given start.
FIT_KINDS = ('global', 'warm_start')

#: Positive floors replacing the zero lower bounds of Table 3-1.  A zero
#: time constant is not a valid model (T_I, T_L and tau_p divide the state
#: matrix) and the log-parameterization of Levenberg-Marquardt needs positive
#: gains; the floors are far below any value reported in the thesis except
#: its own degenerate tau_p estimates (1e-10 s, meaning "no delay").
LOWER_BOUND_FLOORS = {'K_p': 1e-3, 'K_c': 1e-3, 'T_I': 1e-2, 'T_L': 1e-2, 'tau_p': 1e-4,
                      'K_r': 1e-3, 'K_t': 1e-3}

_OUTPUT_NAMES = {'torque': ('torque',), 'wheel_angle': ('wheel_angle',),
                 'both': ('torque', 'wheel_angle')}


def default_bounds(model: str = 'full') -> Dict[str, Dict[str, float]]:
    """Genetic-algorithm bounds: thesis Table 3-1 with positive lower floors.

    Returns
    -------
    dict
        ``{'lower': {name: value}, 'upper': {name: value}}`` for the
        parameters of ``model``; lower bounds are ``max(Table 3-1,
        LOWER_BOUND_FLOORS)``.
    """
    table = thesis_tables()['table_3_1_bounds']
    names = parameter_names(model)
    return {'lower': {n: max(float(table['lower'][n]), LOWER_BOUND_FLOORS[n]) for n in names},
            'upper': {n: float(table['upper'][n]) for n in names}}


@dataclasses.dataclass(frozen=True)
class FitSettings:
    """Settings of a fit; the defaults are the thesis's (sections 3-1, 3-2).

    Attributes
    ----------
    method : {'closed-loop', 'thesis'}
        ``'closed-loop'`` (default): the driver alone by prediction error
        (:mod:`steer_estimator.closed_loop`); ``'thesis'``: the output error
        of the identification structure (thesis chapter 3).
    model : {'full', 'simplified'}
        Full cybernetic driver (7 parameters) or the simplified one (5; K_r
        and K_t fixed at :data:`steer_model.statespace.SIMPLIFIED_NMS_REFERENCE`).
    output : {'torque', 'wheel_angle', 'both'}
        Thesis method: identified output(s); ``'both'`` minimizes the sum of
        the two outputs' normalized SSE (thesis recommendation 5-2 C); the
        VAF of both outputs is reported whichever is identified.
        Closed-loop method: the driver's torque is identified, the measured
        wheel angle is its input; ``'both'`` and ``'torque'`` mean that,
        ``'wheel_angle'`` is refused (a window without a torque signal needs
        ``method='thesis'``).
    population : int or None
        GA population size; ``None``: the method's default
        (:data:`METHOD_DEFAULTS`: thesis 200, closed-loop 80).
    generations : int or None
        GA generations; ``None``: thesis 100, closed-loop 10.
    crossover_probability : float
        Probability that a pair of parents is crossed (scattered), thesis 0.7.
    mutation_probability : float or None
        Per-gene probability of a uniform mutation within the bounds;
        ``None``: thesis 0.01, closed-loop 0.1 (two genes: with 0.01 the
        search would hardly leave the initial population's values).
    elite_count : int or None
        Best members copied unchanged into the next generation (elitism).
        ``None`` (default): 5 % of the population rounded up, MATLAB ``ga``'s
        default -- 10 for the thesis's 200.
    fitness_transform : {'rank', 'inverse'}
        Cost-to-fitness transform for the fitness-proportionate selection
        (see :mod:`steer_estimator.ga`).
    ga_space : {'mixed', 'linear', 'log'}
        Distribution of the initial population and of mutations: uniform
        within the bounds (``'linear'``, the thesis), log-uniform, or each
        gene from either with probability 1/2 (``'mixed'``, default).  The
        thesis's sets span three decades inside the Table 3-1 box (K_p 0.09
        to 1.1 in [0, 30], tau_p 1 to 10 ms in [0, 0.1]); a uniform draw
        almost never lands near small values, a log-uniform one rarely near
        large ones (Table 3-3 set 4, T_I = 11.8 s).
    ga_decimation : int or None
        The GA simulates every ``ga_decimation``-th sample (exact ZOH at
        ``ga_decimation * dt``); the final Levenberg-Marquardt run and every
        reported number use the full rate.  ``None``: the method's default,
        thesis 2 (keeps a default fit of a 60 s window within 3 s, see
        ``bench/README.md``), closed-loop 4 (its GA only has to find the
        basin of (T_I, tau_p); its LM screening runs at that rate too).
    ga_islands : int
        The population is split into this many independent islands (no
        migration; see :func:`steer_estimator.ga.run_ga`), each evaluated in
        the same batched call.  With one population the thesis's GA collapses
        onto one lineage within 10 to 20 generations (see
        :mod:`steer_estimator.ga`); with 4 islands the LM gets starts in
        different basins.  1 is the thesis's GA.  Fewer islands are
        used when the population would give islands of fewer than 10
        members (:attr:`islands`).
    lm_lambda : float
        The thesis's Levenberg-Marquardt damping 0.01.  Recorded only:
        scipy's MINPACK ``lm`` computes the damping from its trust region at
        every iteration and has no argument for it (see :mod:`steer_estimator.lm`).
    tolerance : float
        The thesis's stopping tolerance epsilon = 1e-6 on the gradient
        (Eq. 3-3), passed as MINPACK's scale-free gradient test ``gtol``.
    lm_ftol, lm_xtol : float
        MINPACK's relative cost-reduction and step tolerances.
    lm_max_nfev : int or None
        Maximum residual evaluations of the final Levenberg-Marquardt run
        (scipy default ``100 n`` when ``None``).
    lm_starts : int
        Levenberg-Marquardt starts taken from the GA: the islands' best
        members, then the best evaluated members at least
        ``lm_start_distance`` apart (Euclidean distance of the log-parameter
        vectors).  Each is screened by a short LM run of ``lm_screen_nfev``
        residual evaluations at the GA's rate; the best is refined at the
        full rate.  1: the thesis's single start from the GA's best.
    lm_start_distance : float
        See ``lm_starts``.
    lm_screen_nfev : int
        See ``lm_starts``.
    lm_bounded : bool
        Keep LM within the GA bounds by a logistic map of the log-parameters
        (see :func:`steer_estimator.lm.refine_lm`).  Default ``False``, as the
        thesis: the bounded map slows LM near the bounds and stopped it on
        the box's faces for the full model, while unbounded LM reaches the
        global minimum from more starts (parameters beyond
        :data:`~steer_estimator.objective.SANE_PARAMETER_RANGE` are
        penalized, which stops a run-away along a flat direction).
    bounds : mapping or None
        ``{'lower': {...}, 'upper': {...}}`` by parameter name; ``None`` for
        :func:`default_bounds`.  Lower bounds must be positive.
    seed : int or None
        Seed of the GA's ``numpy.random.Generator``; repetition ``i`` of
        :func:`estimate` uses ``seed + i``.  ``None``: fresh entropy.
    dt : float or None
        Model sample time [s]; the window must be uniformly sampled at it
        (:func:`prepare_window` resamples).  ``None``: the window's own step.
    vehicle : VehicleParameters
        Vehicle of the model (thesis Table 2-1).
    min_duration : float
        Shortest window accepted [s].
    check_excitation : bool
        Refuse windows whose inputs are not persistently exciting.
    initial_state : {'zero', 'estimate'}
        ``'zero'``: the model starts from rest (the thesis; right for data
        that start from rest).  ``'estimate'``: the initial state is a
        nuisance parameter, fitted by variable projection
        (:mod:`steer_estimator.initial_state`) -- for windows that start
        while driving, e.g. the online estimator's sliding windows.
    initial_state_burn_in : float
        With ``initial_state='estimate'``: seconds at the window start left
        out of the GA's cost (the GA starts from the steady state of the
        first input sample) [s].
    excitation_order : int
        Required order of persistent excitation (8 = model states).
    excitation_rtol : float
        Relative singular-value tolerance of the Hankel rank.
    unidentifiable_rtol, weak_rtol, loading_threshold : float
        Identifiability thresholds (see :mod:`steer_estimator.identifiability`).
    jacobian_step : float
        Forward-difference step in log-parameters of the LM Jacobian.
    covariance_step : float
        Central-difference step in log-parameters of the final Jacobian.
    noise_order : int
        Closed-loop method: order of the AR noise model of the remnant (0:
        white; see :class:`steer_estimator.closed_loop.NoiseModel`).  16
        whitens a remnant low-passed at 0.5-5 Hz at 100 Hz to a standard
        error inflation of 1.02.  Measured by Monte Carlo
        (``bench/accuracy_settings.py``; 30 drives per row, named and random
        drivers, 5-35 % remnant, with and without gusts, no widening by
        ``profile_confidence``): against AR(32) the gains' mean errors at 20 % remnant drop
        from 10-14 % to 6-8 % (2 Hz remnant), 10-14 % to 8-11 % (0.5 Hz) and
        7-10 % to 5-7 % (5 Hz), with 2-sigma coverage up from 83-88 % to
        88-98 %; at 1 Hz about equal.  Each AR coefficient is estimated from
        the same closed-loop signals as the gains; 32 of them cost
        accuracy that a smoother noise model does not.
    basin_check : bool
        Closed-loop method, global fits: after the fit, judge a grid of
        (T_I, tau_p) over the bounds, each member with the noise model of its
        own residual, refine the best jointly and keep the lowest joint
        criterion (``closed_loop._basin_check``: with a slow remnant the fit
        otherwise ends in a basin at tau_p -> 0 with the gains far too low).
    profile_confidence : float
        Closed-loop method, global fits with the basin check: the standard
        errors are widened to reach every (T_I, tau_p) of the basin check's
        grid that the profile likelihood keeps at this confidence (a
        likelihood-ratio test, one degree of freedom: twice the
        log-likelihood below its best by less than ``chi2.ppf(level, 1)``,
        3.84 at 0.95).  When the likelihood has two basins (a delay and
        high gains, or no delay and lower gains) the curvature at the best
        one says nothing about the other; the interval must span both
        (Venzon & Moolgavkar 1988; Raue et al. 2009).  0 turns it off.
        Measured (Monte Carlo as for ``noise_order``, AR(16) with and
        without it): 2-sigma coverage of the gains 69-87 % -> 88-100 % with
        a 1 Hz remnant, 84-97 % -> 96-100 % at 0.5 Hz, 89-98 % -> 91-100 % at
        2 Hz; the widest ones are refused (of 180 drives 78 -> 104 at 1 Hz,
        55 -> 81 at 0.5 Hz, 39 -> 44 at 2 Hz).
    noise_floor : float
        Closed-loop method: standard deviation of a white floor under the
        remnant, relative to the measured torque's standard deviation (a
        torque sensor's noise; see
        :meth:`steer_estimator.closed_loop.NoiseModel.fit`).  It keeps the
        whitening filter bounded on noise-free data.
    burn_in : float
        Closed-loop method: seconds at the window start left out of the
        criterion (the fast free responses of the driver's initial state
        decay within it) [s].
    observer : ObserverSettings or None
        Closed-loop method: noise model of the vehicle-state observer
        (:class:`steer_model.observer.ObserverSettings`; ``None``: its
        defaults).
    observer_tuning : {'none', 'likelihood'}
        Closed-loop method: ``'likelihood'`` chooses the observer's
        ``lateral_force_rate_std`` per window by the Kalman filter's own
        innovation likelihood of the measurements (empirical Bayes over
        30 N/sqrt(s) to 10 kN/sqrt(s), :func:`steer_estimator.closed_loop.tune_observer`);
        ``'none'`` keeps ``observer``'s.  Issue 18 (``bench/README.md``,
        "bias_decomposition.py"): the default prior of 10 kN/sqrt(s) lets the
        smoother explain a noisy lateral error as a fast-changing side force,
        the near-point angle then carries that noise, independent of the
        driver's torque, and the fit attenuates the gains (errors in
        variables, mostly through T_I and tau_p); on the thesis car at 15 m/s
        with 1 cm of lateral-error noise the likelihood picks about 300 and
        the gains' bias falls from -14..-20 % to -4..-6 %.  Measured widely
        (``bench/README.md``, "Observer tuning, measured widely"): noise-free
        drives are fitted as before (within 0.1 %), drives with realistic
        sensor noise and gusts at the centre of gravity have half the gain
        bias and 2-sigma coverage of 85-98 % instead of 72-92 %, with a yaw
        rate or heading sensor it is neutral.  With the lateral error alone a
        yaw moment it cannot see (gusts ahead of the centre of gravity) made
        the tuned fits worse (K_t's error +0.2 bounds, fewer published), so
        without a yaw sensor the tuning is also a model selection
        (:func:`steer_estimator.closed_loop.tuned_observer_settings`): where a
        yaw-moment state raises the likelihood by more than
        :data:`steer_estimator.closed_loop.MOMENT_EVIDENCE` the untuned
        observer is kept (``bench/README.md``, "Observer tuning with a yaw
        moment it cannot see": every such compact-car drive kept it, fitted as
        with ``'none'``; the thesis car with gusts at the centre of gravity
        kept the tuned rate on all 40).  The default.  About 20 ms per
        60 s window at a constant speed (the selection adds as much).
    min_speed : float
        Slowest speed [m/s] the model is used at (the single-track model
        fails near standstill): of a window with a ``speed`` signal, the
        longest stretch at or above it is fitted and the other samples are
        excluded (:attr:`FitResult.excluded_samples`); a window with too
        little of it is refused.
    sensors : tuple of str
        Closed-loop method: the vehicle sensors the observer fuses when the
        window has them (:data:`steer_model.observer.SENSORS`: ``yaw_rate``,
        ``heading_error``, ``lateral_acceleration``); their noise is in
        ``observer``.  An empty tuple uses the thesis's signals only.
    observer_draws : int
        Closed-loop method: the near-point angle comes from the observer, not
        a sensor, and its error is part of the parameters' error.  This many
        draws of that error (:meth:`steer_model.observer.VehicleObserver.error_draws`,
        a world with the disturbances of ``disturbances``, the window's
        sensors and noise) are propagated through the fit and their
        covariance added to the standard errors (engine step 8); 0 leaves
        the observer out of them.  With the lateral error alone a yaw moment
        (a side wind ahead of the centre of gravity) is not observable, and
        this is what says so: what the missing sensor costs.
    disturbances : DisturbancePrior
        The lateral force and yaw moment the error draws' world has.
    smooth_inputs : bool
        Closed-loop method: the white measurement noise on the curvature,
        the wheel angle and the speed is measured from their spectra and
        smoothed away (:mod:`steer_estimator.input_noise`: regression
        calibration against the errors-in-variables bias); what was found is
        :attr:`FitResult.input_noise`.  Noise-free inputs are left as they are.
    speed_tolerance : float
        A measured speed whose range (slowest to fastest) is within this
        fraction of its mean counts as constant at the mean (sensor noise on
        a steady speed carries no information on K_r, and the LTI model at the
        mean is within this fraction of the frozen-speed one).
    max_std_inflation : float
        Closed-loop method: the standard errors are multiplied by the
        innovations' ``std_inflation`` (square root of their integrated
        autocorrelation time, 1 for white innovations) when it exceeds 1;
        above this value the innovations are *far from white* and
        :attr:`FitResult.refusal` says so (the estimator node does not
        publish such a window), unless the model explains 99 % of the torque
        (noise-free data: the last interpolation error is coloured by nature).
    relative_std_floor : float
        Closed-loop method: smallest relative standard error reported (added
        in quadrature).  On noise-free data the residual is the model's own
        approximation error (first-order hold of continuous signals, the
        observer), deterministic and not noise; it limits what such data
        determine to about 1e-4 relative (measured), so a standard error
        below 0.1 % would claim more than the method knows.
    max_relative_std : float
        Closed-loop method: a fit whose identifiable quantities (full model:
        G*K_p, G*K_c, K_t; simplified: K_p, K_c; and T_I, T_L) are not all
        known to this relative standard error (one sigma) does not determine
        the driver; :attr:`FitResult.refusal` says so.
    """

    method: str = 'closed-loop'
    model: str = 'full'
    output: str = 'both'
    population: Optional[int] = None
    generations: Optional[int] = None
    crossover_probability: float = 0.7
    mutation_probability: Optional[float] = None
    elite_count: Optional[int] = None
    fitness_transform: str = 'rank'
    ga_space: str = 'mixed'
    ga_decimation: Optional[int] = None
    ga_islands: int = 4
    lm_lambda: float = 0.01
    tolerance: float = 1e-6
    lm_ftol: float = 1e-10
    lm_xtol: float = 1e-10
    lm_max_nfev: Optional[int] = None
    lm_starts: int = 4
    lm_screen_nfev: int = 20
    lm_start_distance: float = 0.5
    lm_bounded: bool = False
    bounds: Optional[Mapping] = None
    seed: Optional[int] = 0
    dt: Optional[float] = 0.01
    vehicle: VehicleParameters = dataclasses.field(default_factory=VehicleParameters)
    min_duration: float = 5.0
    check_excitation: bool = True
    initial_state: str = 'zero'
    initial_state_burn_in: float = 5.0
    excitation_order: int = DEFAULT_EXCITATION_ORDER
    excitation_rtol: float = DEFAULT_EXCITATION_RTOL
    unidentifiable_rtol: float = DEFAULT_UNIDENTIFIABLE_RTOL
    weak_rtol: float = DEFAULT_WEAK_RTOL
    loading_threshold: float = DEFAULT_LOADING_THRESHOLD
    jacobian_step: float = 1e-6
    covariance_step: float = 1e-4
    noise_order: int = 16
    basin_check: bool = True
    profile_confidence: float = 0.95
    noise_floor: float = 1e-3
    relative_std_floor: float = 1e-3
    max_relative_std: float = 0.3
    burn_in: float = 1.0
    observer: Optional[ObserverSettings] = None
    observer_tuning: str = 'likelihood'
    max_std_inflation: float = 2.0
    min_speed: float = DEFAULT_MIN_SPEED
    sensors: Tuple[str, ...] = SENSORS
    observer_draws: int = 24
    disturbances: DisturbancePrior = DisturbancePrior()
    smooth_inputs: bool = True
    speed_tolerance: float = 0.02

    def __post_init__(self):
        if self.method not in METHOD_CHOICES:
            raise ValueError(f'unknown method {self.method!r}: expected one of '
                             f'{", ".join(METHOD_CHOICES)}')
        if self.model not in MODEL_CHOICES:
            raise ValueError(f"unknown model {self.model!r}: expected 'full' or 'simplified'")
        if self.output not in OUTPUT_CHOICES:
            raise ValueError(f'unknown output {self.output!r}: expected one of '
                             f'{", ".join(OUTPUT_CHOICES)}')
        if self.method == 'closed-loop' and self.output == 'wheel_angle':
            raise ValueError("the closed-loop method identifies the driver's torque (the "
                             "measured wheel angle is its input); output must be 'torque' or "
                             "'both', or use method 'thesis' to fit the wheel angle")
        for name in ('population', 'generations', 'elite_count', 'ga_decimation',
                     'excitation_order', 'lm_starts', 'ga_islands', 'lm_screen_nfev',
                     'noise_order', 'observer_draws'):
            value = getattr(self, name)
            if name in ('elite_count', 'population', 'generations',
                        'ga_decimation') and value is None:
                continue
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
                raise ValueError(f'{name} must be an integer, got {value!r}')
        if self.ga_population < 2:
            raise ValueError(f'population must be at least 2, got {self.ga_population}')
        if self.ga_generations < 0:
            raise ValueError(f'generations must not be negative, got {self.ga_generations}')
        if self.observer_tuning not in OBSERVER_TUNING_CHOICES:
            raise ValueError(f'unknown observer_tuning {self.observer_tuning!r}: expected one '
                             f'of {", ".join(OBSERVER_TUNING_CHOICES)}')
        if self.noise_order < 0:
            raise ValueError(f'noise_order must not be negative, got {self.noise_order}')
        if not (np.isfinite(self.speed_tolerance) and 0.0 <= self.speed_tolerance < 1.0):
            raise ValueError(f'speed_tolerance must be in [0, 1), got {self.speed_tolerance!r}')
        if self.observer_draws < 0:
            raise ValueError(f'observer_draws must not be negative, got {self.observer_draws}')
        if not isinstance(self.disturbances, DisturbancePrior):
            raise ValueError('disturbances must be a steer_model.observer.DisturbancePrior')
        if not (np.isfinite(self.profile_confidence) and 0.0 <= self.profile_confidence < 1.0):
            raise ValueError(f'profile_confidence must be in [0, 1), got '
                             f'{self.profile_confidence!r}')
        if not (np.isfinite(self.max_relative_std) and self.max_relative_std > 0.0):
            raise ValueError(f'max_relative_std must be positive, got {self.max_relative_std!r}')
        if not (np.isfinite(self.relative_std_floor) and self.relative_std_floor >= 0.0):
            raise ValueError(f'relative_std_floor must not be negative, got '
                             f'{self.relative_std_floor!r}')
        if not (np.isfinite(self.noise_floor) and self.noise_floor >= 0.0):
            raise ValueError(f'noise_floor must not be negative, got {self.noise_floor!r}')
        if not (np.isfinite(self.burn_in) and self.burn_in >= 0.0):
            raise ValueError(f'burn_in must not be negative, got {self.burn_in!r}')
        if not (np.isfinite(self.max_std_inflation) and self.max_std_inflation >= 1.0):
            raise ValueError(f'max_std_inflation must be at least 1, got '
                             f'{self.max_std_inflation!r}')
        if self.observer is not None and not isinstance(self.observer, ObserverSettings):
            raise ValueError('observer must be a steer_model.observer.ObserverSettings')
        if not (np.isfinite(self.min_speed) and self.min_speed > 0.0):
            raise ValueError(f'min_speed must be positive, got {self.min_speed!r}')
        sensors = tuple(self.sensors)
        unknown = [n for n in sensors if n not in SENSORS]
        if unknown:
            raise ValueError(f'unknown sensor(s) {", ".join(map(str, unknown))}; known: '
                             f'{", ".join(SENSORS)}')
        object.__setattr__(self, 'sensors', sensors)
        if self.elite_count is not None and not 0 <= self.elite_count < self.ga_population:
            raise ValueError(f'elite_count must be in [0, population), got {self.elite_count}')
        if self.lm_starts < 1:
            raise ValueError(f'lm_starts must be at least 1, got {self.lm_starts}')
        if self.ga_step < 1:
            raise ValueError(f'ga_decimation must be at least 1, got {self.ga_decimation}')
        for name in ('crossover_probability', 'mutation_probability'):
            value = getattr(self, name)
            if value is None:
                continue
            if not 0.0 <= value <= 1.0:
                raise ValueError(f'{name} must be in [0, 1], got {value!r}')
        if self.fitness_transform not in FITNESS_TRANSFORMS:
            raise ValueError(f'unknown fitness_transform {self.fitness_transform!r}')
        if self.ga_space not in SPACES:
            raise ValueError(f'ga_space must be one of {", ".join(SPACES)}, got '
                             f'{self.ga_space!r}')
        for name in ('tolerance', 'lm_ftol', 'lm_xtol', 'min_duration', 'jacobian_step',
                     'covariance_step', 'excitation_rtol'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be positive, got {value!r}')
        if self.initial_state not in INITIAL_STATE_CHOICES:
            raise ValueError(f'initial_state must be one of {", ".join(INITIAL_STATE_CHOICES)}, '
                             f'got {self.initial_state!r}')
        if not (np.isfinite(self.initial_state_burn_in) and self.initial_state_burn_in >= 0):
            raise ValueError('initial_state_burn_in must not be negative, got '
                             f'{self.initial_state_burn_in!r}')
        if self.dt is not None and not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f'dt must be positive, got {self.dt!r}')
        self.bounds_arrays()  # validates the bounds

    def _method_default(self, name: str):
        value = getattr(self, name)
        return METHOD_DEFAULTS[self.method][name] if value is None else value

    @property
    def ga_population(self) -> int:
        """Resolved GA population (``population`` or the method's default)."""
        return int(self._method_default('population'))

    @property
    def ga_generations(self) -> int:
        """Resolved GA generations (``generations`` or the method's default)."""
        return int(self._method_default('generations'))

    @property
    def ga_step(self) -> int:
        """Resolved GA decimation (``ga_decimation`` or the method's default)."""
        return int(self._method_default('ga_decimation'))

    @property
    def ga_mutation_probability(self) -> float:
        """Resolved per-gene mutation probability."""
        return float(self._method_default('mutation_probability'))

    @property
    def elites(self) -> int:
        """Resolved number of elite members (``elite_count`` or 5 % of the population)."""
        if self.elite_count is not None:
            return int(self.elite_count)
        return min(math.ceil(0.05 * self.ga_population), self.ga_population - 1)

    @property
    def islands(self) -> int:
        """Resolved number of GA islands: ``ga_islands``, but at least 10 members each."""
        return max(1, min(self.ga_islands, self.ga_population // 10))

    @property
    def parameter_names(self) -> tuple:
        """Names of the estimated parameters, in vector order."""
        return parameter_names(self.model)

    def replace(self, **changes) -> 'FitSettings':
        """Return a copy with some settings changed."""
        return dataclasses.replace(self, **changes)

    def bounds_arrays(self) -> Tuple[np.ndarray, np.ndarray]:
        """Lower and upper GA bounds as vectors in :attr:`parameter_names` order."""
        bounds = self.bounds if self.bounds is not None else default_bounds(self.model)
        try:
            lower = np.array([float(bounds['lower'][n]) for n in self.parameter_names])
            upper = np.array([float(bounds['upper'][n]) for n in self.parameter_names])
        except (KeyError, TypeError) as error:
            raise ValueError(f"bounds must be {{'lower': {{name: value}}, 'upper': {{...}}}} "
                             f'with every parameter of the {self.model} model '
                             f'({", ".join(self.parameter_names)}); missing {error}') from None
        if not np.all(np.isfinite(lower) & np.isfinite(upper)):
            raise ValueError('bounds must be finite')
        if np.any(lower <= 0):
            raise ValueError('lower bounds must be positive (the model has positive gains and '
                             'time constants; see LOWER_BOUND_FLOORS)')
        if np.any(upper <= lower):
            raise ValueError('every upper bound must exceed its lower bound')
        return lower, upper

    def to_json_dict(self) -> dict:
        """Plain-``dict`` form for JSON (the vehicle as a dict, the bounds resolved)."""
        result = dataclasses.asdict(self)
        result['vehicle'] = self.vehicle.as_dict()
        result['population'] = self.ga_population
        result['generations'] = self.ga_generations
        result['mutation_probability'] = self.ga_mutation_probability
        result['ga_decimation'] = self.ga_step
        result['observer'] = dataclasses.asdict(self.observer or ObserverSettings())
        result['disturbances'] = dataclasses.asdict(self.disturbances)
        result['elite_count'] = self.elites
        result['islands'] = self.islands
        lower, upper = self.bounds_arrays()
        result['bounds'] = {'lower': dict(zip(self.parameter_names, lower.tolist())),
                            'upper': dict(zip(self.parameter_names, upper.tolist()))}
        return result


@dataclasses.dataclass
class FitResult:
    """Outcome of one fit (see :func:`fit`).

    Attributes
    ----------
    model : str
    output : str
        Identified output(s).
    kind : {'global', 'warm_start'}
    parameter_names : tuple of str
    parameters : dict
        Estimated values by name (model units).
    std : dict
        One-sigma standard errors by name; ``None`` where unidentifiable.
    covariance : ndarray, shape (n, n)
        Parameter covariance (``nan`` rows/columns where unidentifiable).
    correlation : ndarray, shape (n, n)
    vaf : dict
        VAF [%] of ``'torque'`` and ``'wheel_angle'`` over the window (Eq. 3-4).
    cost : float
        Normalized SSE of the identified output(s) (sum of ``1 - VAF/100``).
    identifiability : IdentifiabilityReport
    uncertainty : Uncertainty
    excitation : ExcitationReport or None
        ``None`` when the check was switched off.
    stable : bool
        Whether the fitted identification structure is asymptotically stable.
    max_real_eigenvalue : float
        Its slowest pole's real part [1/s].
    truth : dict or None
        Ground truth compared with (model's parameter names).
    euclidean_distance : float or None
        Eq. 3-5 to the truth, over the model's parameters (raw values).
    relative_error : dict or None
        ``(estimate - truth) / truth`` by parameter name.
    combination_relative_error : dict or None
        Full model: relative error of ``G*K_p``, ``G*K_c``, ``K_t``.
    wall_time : float
        Wall-clock time of the fit [s].
    seed : int or None
        Seed of the GA (``None`` for a warm start or fresh entropy).
    ga_history : list of float or None
        Best GA cost after each generation (at the GA's decimated rate).
    ga_evaluations : int
        Simulations run by the GA.
    ga_cost : float or None
        GA's best cost (decimated rate).
    lm : LMResult
        The final Levenberg-Marquardt run (full rate).
    n_samples : int
    dt : float
        Sample time [s].
    screening : list of dict or None
        The short LM runs from each GA start (GA rate), when there were
        several starts.
    basin_check : dict or None
        Closed-loop method, global fits: what the basin check did
        (``members`` judged, the ``refined`` starts ``[T_I, tau_p]`` and their
        joint costs, ``replaced``: whether one beat the fit, ``fit_cost``,
        and ``profile``: the profile-likelihood set of its grid and the
        standard errors it widened, see :attr:`FitSettings.profile_confidence`);
        ``None`` when it did not run.
    initial_state : dict or None
        Thesis method: fitted initial state by state name
        (``initial_state='estimate'``; units of
        :data:`steer_model.statespace.IDENT_STATES`), else ``None`` (the
        model started from rest).  Closed-loop method: the coefficients of
        the nuisance regressors [N m] (the free response ``mode_T_I`` of
        the driver's initial state and the torque ``offset``; the faster
        free responses decay within ``burn_in``, which the closed-loop
        criterion leaves out).
    method : {'closed-loop', 'thesis'}
    vaf_closed_loop : dict or None
        Closed-loop method: VAF [%] of ``torque``, ``wheel_angle`` and
        ``lateral_error`` when the fitted driver drives the window's road in
        closed loop from the curvature alone (no wind, no remnant) -- how
        human-like the profile is; ``None`` for the thesis method or when
        the fitted driver does not keep the lane stably.
    noise_model : dict or None
        Closed-loop method: the AR noise model of the remnant
        (:meth:`~steer_estimator.closed_loop.NoiseModel.to_json_dict`).
    whiteness : dict or None
        Closed-loop method: :func:`~steer_estimator.closed_loop.innovation_whiteness`
        of the innovations (Ljung-Box test, autocorrelation time).
    std_inflation : float
        Factor the standard errors were multiplied by (closed-loop method:
        the innovations' ``std_inflation`` where above 1; else 1).
    refusal : str or None
        Why this fit should not be used as a profile (closed-loop method:
        the fitted driver not closed-loop stable, innovations far from
        white, identifiable quantities not determined to
        ``max_relative_std``); ``None`` when nothing is wrong.
    reference_speed : float or None
        Speed [m/s] of ``G = K_r V + K_t`` in the combinations: the window's
        mean speed, or the constant one (``None`` for the thesis method,
        which uses ``settings.vehicle.V_x``).
    speed_range : tuple of float or None
        Slowest and fastest speed of the fitted samples [m/s].
    excluded_samples : int
        Samples of the window slower than ``settings.min_speed`` that were
        left out (the longest stretch above it was fitted).
    sensors : tuple of str
        The measurements the observer used (``lateral_error`` and any of
        :data:`steer_model.observer.SENSORS`); empty for the thesis method.
    vehicle : str
        The vehicle's name (:attr:`steer_model.parameters.VehicleParameters.label`).
    observer_growth : dict or None
        Closed-loop method: by parameter and combination, the factor by which
        the observer's error grew the standard error (engine step 8,
        :attr:`FitSettings.observer_draws`); ``None`` when it was left out.
    input_noise : dict or None
        Closed-loop method: the white noise measured on the curvature [1/m],
        the wheel angle [rad] and the speed [m/s] (0: none measurable) and
        smoothed away (:attr:`FitSettings.smooth_inputs`); ``None`` when not
        looked for.
    observer_tuning : dict or None
        Closed-loop method with :attr:`FitSettings.observer_tuning`
        ``'likelihood'``: the observer's side-force rate it chose,
        ``lateral_force_rate_std`` [N/sqrt(s)], the lateral error's noise it
        assumed, ``lateral_error_std`` [m] (and each fused sensor's,
        ``yaw_rate_std`` ...), and the candidates' ``grid`` and
        ``log_likelihood`` (:func:`steer_estimator.closed_loop.tune_observer`);
        without a yaw sensor also the model selection's
        ``yaw_moment_evidence`` [log-units], ``moment_log_likelihood`` and
        ``selected`` (``'tuned'``, or ``'prior'``: the untuned observer kept,
        the tuned candidate's as ``tuned_lateral_force_rate_std``,
        ``tuned_lateral_error_std``;
        :func:`steer_estimator.closed_loop.tuned_observer_settings`); a warm
        refit's is its start's, with ``reused: True``;
        ``None`` when the observer's settings were used as given.
    observer_covariance : ndarray or None
        Closed-loop method: the observer's part of the model log-parameters'
        covariance (engine step 8; not in the JSON).  A warm start from this
        result reuses it (scaled by the window lengths) instead of drawing
        again: the same car, sensors and drive, a window later.
    """

    model: str
    output: str
    kind: str
    parameter_names: tuple
    parameters: Dict[str, float]
    std: Dict[str, Optional[float]]
    covariance: np.ndarray
    correlation: np.ndarray
    vaf: Dict[str, float]
    cost: float
    identifiability: IdentifiabilityReport
    uncertainty: Uncertainty
    excitation: Optional[ExcitationReport]
    stable: bool
    max_real_eigenvalue: float
    truth: Optional[Dict[str, float]]
    euclidean_distance: Optional[float]
    relative_error: Optional[Dict[str, float]]
    combination_relative_error: Optional[Dict[str, float]]
    wall_time: float
    seed: Optional[int]
    ga_history: Optional[List[float]]
    ga_evaluations: int
    ga_cost: Optional[float]
    lm: LMResult
    n_samples: int
    dt: float
    screening: Optional[List[dict]] = None
    initial_state: Optional[Dict[str, float]] = None
    basin_check: Optional[dict] = None
    method: str = 'thesis'
    vaf_closed_loop: Optional[Dict[str, float]] = None
    noise_model: Optional[dict] = None
    whiteness: Optional[dict] = None
    std_inflation: float = 1.0
    refusal: Optional[str] = None
    reference_speed: Optional[float] = None
    speed_range: Optional[Tuple[float, float]] = None
    excluded_samples: int = 0
    sensors: Tuple[str, ...] = ()
    vehicle: str = 'thesis-sedan'
    observer_growth: Optional[Dict[str, Optional[float]]] = None
    input_noise: Optional[Dict[str, float]] = None
    observer_covariance: Optional[np.ndarray] = dataclasses.field(default=None, repr=False)
    observer_tuning: Optional[dict] = None

    @property
    def vector(self) -> np.ndarray:
        """Parameters as a vector in :attr:`parameter_names` order."""
        return np.array([self.parameters[n] for n in self.parameter_names])

    @property
    def combinations(self) -> List[dict]:
        """Identifiable combinations with standard errors (full model; else empty)."""
        return self.identifiability.combinations

    def determined(self, max_relative_std: float = 0.3) -> Dict[str, bool]:
        """Whether the window determines each parameter and combination.

        Determined: identifiable (a standard error) and known to
        ``max_relative_std`` (one sigma, relative).  At a constant speed K_p,
        K_c and K_r are not (only their combinations are); a speed that changes
        enough separates them -- this says, per window, whether it did.
        """
        result = {}
        for name in self.parameter_names:
            std = self.std.get(name)
            value = self.parameters[name]
            result[name] = bool(std is not None and value != 0
                                and std / abs(value) <= max_relative_std)
        for combination in self.combinations:
            std, value = combination['std'], combination['value']
            result[combination['name']] = bool(std is not None and value
                                               and std / abs(value) <= max_relative_std)
        return result

    @property
    def duration(self) -> float:
        """Window length ``n_samples * dt`` [s]."""
        return self.n_samples * self.dt

    def to_json_dict(self) -> dict:
        """JSON-ready ``dict`` (``nan`` becomes ``None``); see ``README.md`` for the schema."""
        return _json_safe({
            'method': self.method,
            'model': self.model,
            'output': self.output,
            'fit_kind': self.kind,
            'parameter_names': list(self.parameter_names),
            'parameters': self.parameters,
            'std': self.std,
            'unidentifiable': self.identifiability.unidentifiable_names,
            'weak': self.identifiability.weak_names,
            'combinations': self.identifiability.combinations,
            'covariance': self.covariance.tolist(),
            'correlation': self.correlation.tolist(),
            'vaf': self.vaf,
            'vaf_closed_loop': self.vaf_closed_loop,
            'cost': self.cost,
            'stable': self.stable,
            'max_real_eigenvalue': self.max_real_eigenvalue,
            'noise_model': self.noise_model,
            'whiteness': self.whiteness,
            'std_inflation': self.std_inflation,
            'refusal': self.refusal,
            'determined': self.determined(),
            'vehicle': self.vehicle,
            'reference_speed': self.reference_speed,
            'speed_range': None if self.speed_range is None else list(self.speed_range),
            'excluded_samples': self.excluded_samples,
            'sensors': list(self.sensors),
            'observer_growth': self.observer_growth,
            'input_noise': self.input_noise,
            'observer_tuning': self.observer_tuning,
            'identifiability': self.identifiability.to_json_dict(),
            'residual_variance': self.uncertainty.residual_variance,
            'residual_whiteness': self.uncertainty.residual_whiteness,
            'excitation': None if self.excitation is None else self.excitation.to_json_dict(),
            'truth': self.truth,
            'euclidean_distance': self.euclidean_distance,
            'relative_error': self.relative_error,
            'combination_relative_error': self.combination_relative_error,
            'wall_time': self.wall_time,
            'seed': self.seed,
            'ga': None if self.ga_history is None else {
                'best_cost_per_generation': self.ga_history,
                'evaluations': self.ga_evaluations, 'best_cost': self.ga_cost},
            'lm': self.lm.to_json_dict(),
            'lm_screening': self.screening,
            'basin_check': self.basin_check,
            'initial_state': self.initial_state,
            'n_samples': self.n_samples,
            'dt': self.dt,
            'duration': self.duration,
        })


@dataclasses.dataclass
class EstimateResult:
    """Outcome of :func:`estimate`: repeated global fits of one window.

    Attributes
    ----------
    best : FitResult
        The repetition with the lowest cost.
    repetitions : list of FitResult
    best_index : int
        Index of ``best`` in ``repetitions``.
    wall_time : float
        Total wall-clock time [s].
    settings : FitSettings
    """

    best: FitResult
    repetitions: List[FitResult]
    best_index: int
    wall_time: float
    settings: FitSettings

    def parameter_table(self) -> np.ndarray:
        """Parameters of every repetition, shape (repetitions, n)."""
        return np.array([r.vector for r in self.repetitions])

    def to_json_dict(self) -> dict:
        """JSON-ready ``dict``: the best fit's keys plus ``repetitions``, ``settings``."""
        result = self.best.to_json_dict()
        result['wall_time_fit'] = result.pop('wall_time')
        result['wall_time'] = self.wall_time
        result['best_repetition'] = self.best_index
        result['repetitions'] = _json_safe([
            {'index': i, 'seed': r.seed, 'parameters': r.parameters, 'std': r.std,
             'vaf': r.vaf, 'cost': r.cost, 'combinations': r.combinations,
             'euclidean_distance': r.euclidean_distance, 'wall_time': r.wall_time}
            for i, r in enumerate(self.repetitions)])
        result['settings'] = _json_safe(self.settings.to_json_dict())
        return result


@dataclasses.dataclass
class CrossValidationResult:
    """Outcome of :func:`cross_validate` (thesis section 4-1).

    Attributes
    ----------
    fit : FitResult
        Fit on the estimation part (first ``fraction`` of the samples).
    split_index : int
        First sample of the validation part.
    split_time : float
        Its time stamp [s].
    vaf_estimation : dict
        VAF [%] of both outputs over the estimation part.
    vaf_validation : dict
        VAF [%] of both outputs over the validation part (the whole window is
        simulated with the fitted parameters; the VAF is taken over the last
        part).
    predicted : SignalTable
        Model outputs over the whole window.
    """

    fit: FitResult
    split_index: int
    split_time: float
    vaf_estimation: Dict[str, float]
    vaf_validation: Dict[str, float]
    predicted: SignalTable

    def to_json_dict(self) -> dict:
        """JSON-ready ``dict``."""
        return _json_safe({'split_index': self.split_index, 'split_time': self.split_time,
                           'vaf_estimation': self.vaf_estimation,
                           'vaf_validation': self.vaf_validation,
                           'fit': self.fit.to_json_dict()})


def _json_safe(value):
    """Recursively convert numpy scalars/arrays and non-finite floats for JSON."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


def validate_window(data: SignalTable, settings: Optional[FitSettings] = None) -> float:
    """Check that a window can be fitted; return its sample time [s].

    Raises
    ------
    steer_model.io.InputDataError
        Missing output columns, arrays of different lengths, NaN or infinite
        values, time that does not increase, a non-uniform time base or one
        at another step than ``settings.dt`` (resample with
        :func:`prepare_window`), fewer than ``settings.min_duration`` seconds,
        more than :data:`MAX_WINDOW_SAMPLES` samples, or an identified output
        that is identically zero.
    """
    settings = settings or FitSettings()
    columns = {}
    for name in ('t', 'curvature', 'lateral_error', 'torque', 'wheel_angle'):
        values = getattr(data, name, None)
        if values is None:
            raise InputDataError(f'the window has no {name} signal')
        values = np.asarray(values, dtype=float)
        if values.ndim != 1:
            raise InputDataError(f'{name} must be one-dimensional, got shape {values.shape}')
        columns[name] = values
    for name in OPTIONAL_COLUMNS:
        values = getattr(data, name, None)
        if values is None:
            continue
        values = np.asarray(values, dtype=float)
        if values.ndim != 1:
            raise InputDataError(f'{name} must be one-dimensional, got shape {values.shape}')
        columns[name] = values
    n = columns['t'].size
    for name, values in columns.items():
        if values.size != n:
            raise InputDataError(f'{name} has {values.size} samples, t has {n}')
        bad = ~np.isfinite(values)
        if np.any(bad):
            first = int(np.argmax(bad))
            raise InputDataError(f'{name} is {values[first]} at sample {first} '
                                 f'(t = {columns["t"][first]:g} s); NaN or infinite values '
                                 'are not allowed')
    if 'speed' in columns and np.any(columns['speed'] < 0):
        first = int(np.argmax(columns['speed'] < 0))
        raise InputDataError(f'speed is {columns["speed"][first]:g} m/s at sample {first} '
                             f'(t = {columns["t"][first]:g} s): negative speeds (reversing) are '
                             'not modelled')
    if n < 2:
        raise InputDataError(f'the window has {n} sample(s)')
    if n > MAX_WINDOW_SAMPLES:
        span = columns['t'][-1] - columns['t'][0]
        raise InputDataError(f'the window has {n} samples ({span:.6g} s); one fit takes at '
                             f'most {MAX_WINDOW_SAMPLES} (memory grows with the window): fit '
                             'it in windows (steer-fleet --window-s)')
    steps = np.diff(columns['t'])
    if np.any(steps <= 0):
        first = int(np.argmax(steps <= 0))
        raise InputDataError(f'time does not increase at sample {first + 1} '
                             f'(t = {columns["t"][first]:g} then {columns["t"][first + 1]:g} s)')
    dt = float(np.median(steps)) if settings.dt is None else float(settings.dt)
    if np.any(np.abs(steps - dt) > 1e-3 * dt):
        raise InputDataError(f'the time base is not uniform at the model step {dt:g} s '
                             f'(steps from {steps.min():g} to {steps.max():g} s); '
                             'resample it (steer_estimator.prepare_window)')
    duration = n * dt
    if duration < settings.min_duration:
        raise InputDataError(f'the window is {duration:.3g} s long ({n} samples); at least '
                             f'{settings.min_duration:g} s are needed for a fit')
    for name in _OUTPUT_NAMES[settings.output]:
        if not np.any(columns[name] != 0):
            raise InputDataError(f'the measured {name} is identically zero; it cannot be '
                                 'identified')
    return dt


def usable_stretch(data: SignalTable, settings: Optional[FitSettings] = None
                   ) -> Tuple[SignalTable, int]:
    """Return the longest stretch of a window at or above ``settings.min_speed``.

    The single-track model divides by the speed and fails near standstill, so
    a window's slow samples (a stop, a crawl in a queue) are excluded: the
    longest run of consecutive samples at or above the minimum speed is kept.
    A window without a ``speed`` signal is returned as it is.

    Returns
    -------
    (SignalTable, int)
        The stretch, and the number of samples excluded.

    Raises
    ------
    steer_model.io.InputDataError
        No sample at or above the minimum speed.
    """
    settings = settings or FitSettings()
    speed = getattr(data, 'speed', None)
    if speed is None:
        return data, 0
    fast = np.asarray(speed, dtype=float) >= settings.min_speed
    if np.all(fast):
        return data, 0
    if not np.any(fast):
        raise InputDataError(f'the car is slower than the minimum speed {settings.min_speed:g} '
                             f'm/s throughout the window (at most {np.max(speed):.3g} m/s): the '
                             'single-track model does not hold near standstill')
    edges = np.diff(np.concatenate([[0], fast.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    longest = int(np.argmax(stops - starts))
    start, stop = int(starts[longest]), int(stops[longest])
    return data.slice(start, stop), len(data) - (stop - start)


def steady_speed(data: SignalTable, settings: Optional[FitSettings] = None) -> SignalTable:
    """Return the window at its mean speed if steady within ``settings.speed_tolerance``.

    Returns
    -------
    SignalTable
        ``data`` with a constant ``speed`` (the mean) when its range is within
        :attr:`FitSettings.speed_tolerance` of the mean; else ``data``.
    """
    settings = settings or FitSettings()
    speed = getattr(data, 'speed', None)
    if speed is None or is_constant_speed(speed):
        return data
    speed = np.asarray(speed, dtype=float)
    mean = float(np.mean(speed))
    if np.ptp(speed) <= settings.speed_tolerance * mean:
        return data.replace(speed=np.full(speed.shape, mean))
    return data


def prepare_window(data: SignalTable, settings: Optional[FitSettings] = None
                   ) -> Tuple[SignalTable, Optional[str]]:
    """Resample a window onto a uniform time base at the model step if needed.

    Linear interpolation (:func:`steer_model.io.resample_uniform`) onto
    ``t[0] + k * settings.dt``.

    Returns
    -------
    (SignalTable, str or None)
        The window to fit and a note saying what was resampled (``None``
        when nothing was done).
    """
    settings = settings or FitSettings()
    t = np.asarray(data.t, dtype=float)
    if t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        return data, None   # validate_window reports the problem
    steps = np.diff(t)
    if settings.dt is not None:
        typical = float(np.median(steps))
        if typical > MAX_UPSAMPLING * settings.dt:
            raise InputDataError(
                f'the samples are {typical:.6g} s apart (median), more than '
                f'{MAX_UPSAMPLING:g} times the model step {settings.dt:g} s: too coarse to '
                'resample (is t in seconds? a time in milliseconds looks like this)')
        # a gap (or a wrong unit) must not blow the window up: at most this many samples
        limit = int(MAX_UPSAMPLING * t.size) + 1000
    else:
        limit = None
    table, resampled = resample_uniform(data, settings.dt, max_samples=limit)
    if not resampled:
        return table, None
    note = (f'resampled {len(data)} samples (steps {steps.min():g} to {steps.max():g} s) '
            f'onto a uniform {table.dt if settings.dt is None else settings.dt:g} s time base '
            f'({len(table)} samples, linear interpolation)')
    return table, note


def truth_for_model(truth: Mapping, model: str) -> Dict[str, float]:
    """Express a ground-truth parameter set in the parameters of ``model``.

    A simplified-model set (five parameters) compared with the full model
    gets K_r and K_t of :data:`steer_model.statespace.SIMPLIFIED_NMS_REFERENCE`
    (the simplified model *is* the full model with those); a full set
    compared with the simplified model keeps its five shared parameters.

    Raises
    ------
    ValueError
        Unknown names, or parameters missing for ``model``.
    """
    values = {str(k): float(v) for k, v in truth.items()}
    unknown = [k for k in values if k not in FULL_PARAMETER_NAMES]
    if unknown:
        raise ValueError(f'unknown parameter(s) {", ".join(unknown)} in the truth '
                         f'(expected {", ".join(FULL_PARAMETER_NAMES)})')
    names = parameter_names(model)
    simplified = parameter_names('simplified')
    if model == 'full' and all(n in values for n in simplified) \
            and 'K_r' not in values and 'K_t' not in values:
        full = to_full_parameters({n: values[n] for n in simplified}, 'simplified')
        values = dict(zip(FULL_PARAMETER_NAMES, full.tolist()))
    missing = [n for n in names if n not in values]
    if missing:
        raise ValueError(f'the truth lacks {", ".join(missing)} of the {model} model')
    return {n: values[n] for n in names}


def predict(parameters, data: SignalTable, settings: Optional[FitSettings] = None,
            initial_state=None) -> SignalTable:
    """Return the model's outputs for a window (what the method fitted).

    Thesis method: the identification structure driven by the window's
    curvature and lateral error.  Closed-loop method: the driver model's
    torque from the window's measured inputs (curvature, wheel angle, the
    observer's near-point angle; ``initial_state`` = its nuisance
    coefficients), and the wheel angle and lateral error of the fitted
    driver driving the road in closed loop from the curvature alone
    (:func:`steer_estimator.closed_loop.closed_loop_response`; ``nan`` when
    it is not closed-loop stable).  The closed-loop method's torque is ``nan``
    over the ``burn_in``, which its criterion leaves out.

    Parameters
    ----------
    parameters : mapping or array_like
        Parameters of ``settings.model`` (by name, or a vector).
    data : SignalTable
        Window with ``t``, ``curvature`` and ``lateral_error``, uniformly
        sampled at ``settings.dt`` (or its own step when ``None``).
    settings : FitSettings, optional
        Model, step and vehicle.
    initial_state : mapping or array_like, optional
        State at the first sample (by name of
        :data:`steer_model.statespace.IDENT_STATES`, or a vector); default
        zero.  ``FitResult.initial_state`` fits here.

    Returns
    -------
    SignalTable
        The window's time and inputs with the model's ``torque`` [N m] and
        ``wheel_angle`` [rad] (``nan`` if the model diverges).
    """
    settings = settings or FitSettings()
    names = settings.parameter_names
    if isinstance(parameters, Mapping):
        theta = np.array([float(parameters[n]) for n in names])
    else:
        theta = np.asarray(parameters, dtype=float).ravel()
    dt = settings.dt if settings.dt is not None else data.dt
    if settings.method == 'closed-loop':
        return _predict_closed_loop(dict(zip(names, theta.tolist())), data, settings, dt,
                                    initial_state)
    u = np.column_stack([data.curvature, data.lateral_error])
    objective = WindowObjective(u, np.ones_like(u), dt, settings.model, 'both',
                                settings.vehicle)
    if initial_state is None:
        y = objective.simulate(theta[None, :])[0]
    else:
        if isinstance(initial_state, Mapping):
            initial_state = [float(initial_state[n]) for n in IDENT_STATES]
        x0 = np.asarray(initial_state, dtype=float).reshape(1, len(IDENT_STATES))
        with np.errstate(all='ignore'):
            y = lsim(objective.discrete_system(theta[None, :]), u, x0)[0]
    y = np.where(np.isfinite(y), y, np.nan)
    return SignalTable(np.asarray(data.t, float).copy(), np.asarray(data.curvature).copy(),
                       np.asarray(data.lateral_error).copy(), y[:, 0].copy(), y[:, 1].copy())


def _predict_closed_loop(parameters: dict, data: SignalTable, settings: FitSettings,
                         dt: float, nuisance) -> SignalTable:
    """:func:`predict` of the closed-loop method."""
    from steer_model.observer import VehicleObserver

    from .closed_loop import DriverWindow, closed_loop_response

    signals = {n: np.asarray(getattr(data, n), dtype=float)
               for n in ('curvature', 'lateral_error', 'wheel_angle', 'torque')}
    speed = None if data.speed is None else np.asarray(data.speed, dtype=float)
    sensors = {n: np.asarray(getattr(data, n), dtype=float) for n in settings.sensors
               if getattr(data, n, None) is not None}
    # the fit's observer: the same window gives the same rate
    observer, _ = tuned_observer_settings(settings, dt, signals['wheel_angle'],
                                          signals['curvature'], signals['lateral_error'],
                                          speed, sensors)
    states = VehicleObserver(settings.vehicle, dt, observer).smooth(
        signals['wheel_angle'], signals['curvature'], signals['lateral_error'], speed,
        **sensors)
    window = DriverWindow(signals['curvature'], states.near_angle, signals['wheel_angle'],
                          signals['torque'], dt, settings.model, settings.vehicle,
                          burn_in=settings.burn_in, speed=speed)
    names = window.nuisance_names
    coefficients = np.zeros(len(names))
    if nuisance:
        coefficients = np.array([float(nuisance.get(n, 0.0)) for n in names])
    torque = window.simulate_torque(window.search_vector(parameters), coefficients)
    torque[:window.skip] = np.nan      # the burn-in: outside the criterion
    closed, _ = closed_loop_response(parameters, signals['curvature'], signals['wheel_angle'],
                                     signals['torque'], states, dt, settings.model,
                                     settings.vehicle, speed)
    if closed is None:
        closed = np.full((len(torque), 3), np.nan)
    return SignalTable(np.asarray(data.t, float).copy(), signals['curvature'].copy(),
                       closed[:, 2].copy(), torque, closed[:, 1].copy())


def _start_vector(initial, settings: FitSettings) -> np.ndarray:
    names = settings.parameter_names
    if isinstance(initial, FitResult):
        initial = initial.parameters
    if isinstance(initial, Mapping):
        values = truth_for_model(initial, settings.model)
        theta = np.array([values[n] for n in names])
    else:
        theta = np.asarray(initial, dtype=float).ravel()
        if theta.size != len(names):
            raise ValueError(f'initial has {theta.size} values; the {settings.model} model has '
                             f'{len(names)} ({", ".join(names)})')
    if not np.all(np.isfinite(theta)):
        raise ValueError('initial parameters must be finite')
    floors = np.array([LOWER_BOUND_FLOORS[n] for n in names])
    return np.maximum(theta, floors * 1e-3)


def _stable_starts(objective: WindowObjective, ga, count: int, distance: float) -> list:
    """Up to ``count`` stable, mutually distant starts: islands' bests, then good members."""
    candidates = np.concatenate([ga.island_best, ga.distinct_starts(4 * count, distance)])
    candidates = candidates[objective.max_real_eigenvalue(candidates) < 0]
    if candidates.shape[0] == 0:
        raise ValueError('the genetic algorithm found no stable candidate; check the data '
                         'and the bounds')
    chosen = []
    for candidate in candidates:
        if all(np.linalg.norm(np.log(candidate) - np.log(c)) >= distance for c in chosen):
            chosen.append(candidate)
        if len(chosen) == count:
            break
    return chosen


def _objective(settings: FitSettings, inputs, targets, dt: float, decimation: int,
               speed=None):
    """Make the window's objective: from rest, or with a fitted initial state."""
    if settings.initial_state == 'estimate':
        return InitialStateObjective(inputs, targets, dt, settings.model, settings.output,
                                     settings.vehicle, decimation, speed,
                                     burn_in=settings.initial_state_burn_in)
    return WindowObjective(inputs, targets, dt, settings.model, settings.output,
                           settings.vehicle, decimation, speed)


def _excitation_inputs(data: SignalTable, settings: FitSettings):
    """Return the signals whose excitation a fit needs, and their names."""
    if settings.method == 'closed-loop':
        return (np.column_stack([data.curvature, data.lateral_error, data.wheel_angle]),
                ('curvature', 'lateral_error', 'wheel_angle'))
    return np.column_stack([data.curvature, data.lateral_error]), ('curvature', 'lateral_error')


def _check_excitation(data: SignalTable, settings: FitSettings) -> Optional[ExcitationReport]:
    if not settings.check_excitation:
        return None
    inputs, names = _excitation_inputs(data, settings)
    report = excitation_report(np.asarray(inputs, dtype=float), names,
                               settings.excitation_order, settings.excitation_rtol)
    if not report.ok:
        raise ExcitationError(report.message)
    return report


def fit(data: SignalTable, settings: Optional[FitSettings] = None, initial=None,
        truth: Optional[Mapping] = None,
        progress: Optional[Callable[[int, int, float], None]] = None,
        hint=None) -> FitResult:
    """Estimate the model's parameters from one window.

    Parameters
    ----------
    data : SignalTable
        Window with ``t`` [s], ``curvature`` [1/m], ``lateral_error`` [m],
        ``torque`` [N m] and ``wheel_angle`` [rad], uniformly sampled at
        ``settings.dt`` (see :func:`prepare_window`).
    settings : FitSettings, optional
        Defaults: thesis settings, full model, both outputs.
    initial : mapping, array_like or FitResult, optional
        ``None``: global fit (GA + LM, ``kind='global'``).  Otherwise
        Levenberg-Marquardt only, started from these parameters (e.g. the
        previous window's estimate; ``kind='warm_start'``).
    truth : mapping, optional
        Ground-truth parameters (see :func:`truth_for_model`): adds the
        Euclidean distance and relative errors.
    progress : callable, optional
        ``progress(generation, generations, best_cost)`` after every GA
        generation.
    hint : mapping, array_like or FitResult, optional
        A global fit only: one more Levenberg-Marquardt start besides the
        GA's (e.g. the previous window's estimate).  Unlike a warm start, it
        cannot keep the fit in the previous driver's basin after a change.

    Returns
    -------
    FitResult

    Raises
    ------
    steer_model.io.InputDataError
        The window fails :func:`validate_window`.
    ExcitationError
        The inputs are not persistently exciting (``settings.check_excitation``).
    ValueError
        Invalid ``initial`` or ``truth``.
    """
    start_time = time.perf_counter()
    settings = settings or FitSettings()
    validate_window(data, settings.replace(min_duration=1e-9))
    data, excluded = usable_stretch(data, settings)
    if excluded:
        try:
            validate_window(data, settings)
        except InputDataError as error:
            raise InputDataError(f'{excluded} samples are slower than the minimum speed '
                                 f'{settings.min_speed:g} m/s and were left out; the longest '
                                 f'stretch above it: {error}') from None
    dt = validate_window(data, settings)
    truth_values = None if truth is None else truth_for_model(truth, settings.model)
    if settings.method == 'closed-loop':
        input_noise = None
        if settings.smooth_inputs:
            data, input_noise = smooth_inputs(data, dt)
        data = steady_speed(data, settings)
        # small matrices: OpenBLAS's threads cost more than they bring (steer_model.blas)
        with single_threaded_blas():
            excitation = _check_excitation(data, settings)
            result = _fit_closed_loop(data, settings, dt, initial, truth_values, excitation,
                                      progress, start_time, hint)
        result.excluded_samples = excluded
        result.input_noise = None if input_noise is None else input_noise.to_json_dict()
        return result
    data = steady_speed(data, settings)
    speed = None
    if data.speed is not None and not is_constant_speed(data.speed):
        # the identification structure at each interval's speed (a speed grid for the
        # population); the combinations at the window's mean speed
        speed = np.asarray(data.speed, dtype=float)
        settings = settings.replace(vehicle=settings.vehicle.replace(V_x=float(np.mean(speed))))
    elif data.speed is not None and float(data.speed[0]) != settings.vehicle.V_x:
        settings = settings.replace(vehicle=settings.vehicle.replace(V_x=float(data.speed[0])))
    excitation = _check_excitation(data, settings)
    u = np.column_stack([data.curvature, data.lateral_error]).astype(float)
    y = np.column_stack([data.torque, data.wheel_angle]).astype(float)
    objective = _objective(settings, u, y, dt, 1, speed)
    names = settings.parameter_names
    ga_history, ga_cost, ga_evaluations, seed = None, None, 0, None
    ga_objective = objective
    if initial is None:
        kind = 'global'
        seed = settings.seed
        rng = np.random.default_rng(seed)
        lower, upper = settings.bounds_arrays()
        ga_objective = objective if settings.ga_step == 1 else _objective(
            settings, u, y, dt, settings.ga_step, speed)
        ga = run_ga(ga_objective.costs, lower, upper, rng, settings.ga_population,
                    settings.ga_generations, settings.crossover_probability,
                    settings.ga_mutation_probability, settings.elites,
                    settings.fitness_transform, settings.ga_space, progress,
                    settings.islands)
        ga_history, ga_cost, ga_evaluations = ga.history.tolist(), ga.best_cost, ga.evaluations
        starts = _stable_starts(objective, ga, settings.lm_starts, settings.lm_start_distance)
        if hint is not None:
            starts.append(_start_vector(hint, settings))
    else:
        kind = 'warm_start'
        starts = [_start_vector(initial, settings)]
    bounds = settings.bounds_arrays() if settings.lm_bounded else None
    lm_options = dict(gtol=settings.tolerance, ftol=settings.lm_ftol, xtol=settings.lm_xtol,
                      step=settings.jacobian_step, bounds=bounds)
    screening = None
    start = starts[0]
    if len(starts) > 1:
        # Screen every start with a short LM run at the GA's rate; refine the best.
        screened = [refine_lm(ga_objective, s, max_nfev=settings.lm_screen_nfev, **lm_options)
                    for s in starts]
        screening = [r.to_json_dict() for r in screened]
        start = min(screened, key=lambda r: (not r.valid, r.cost)).parameters
    lm = refine_lm(objective, start, max_nfev=settings.lm_max_nfev, **lm_options)
    theta = lm.parameters
    jacobian, residuals, _ = objective.log_jacobian(theta, settings.covariance_step,
                                                    central=True)
    report, uncertainty = analyze_jacobian(
        jacobian, residuals, names, theta, _OUTPUT_NAMES[settings.output], settings.model,
        settings.vehicle.V_x, settings.unidentifiable_rtol, settings.weak_rtol,
        settings.loading_threshold)
    initial_state = None
    if settings.initial_state == 'estimate':
        initial_state = dict(zip(IDENT_STATES, objective.initial_state(theta).tolist()))
    predicted = objective.simulate(theta[None, :])[0]
    vafs = {name: vaf(y[:, i], predicted[:, i]) for i, name in enumerate(OUTPUTS)}
    cost = float(residuals @ residuals)
    worst = float(objective.max_real_eigenvalue(theta[None, :])[0])
    parameters = dict(zip(names, theta.tolist()))
    distance, errors, combo_errors = _truth_errors(parameters, truth_values, settings)
    return FitResult(settings.model, settings.output, kind, names, parameters, uncertainty.std,
                     uncertainty.covariance, uncertainty.correlation, vafs, cost, report,
                     uncertainty, excitation, worst < 0, worst, truth_values, distance, errors,
                     combo_errors, time.perf_counter() - start_time, seed, ga_history,
                     ga_evaluations, ga_cost, lm, objective.n_samples, dt, screening,
                     initial_state, method='thesis', reference_speed=settings.vehicle.V_x,
                     speed_range=None if speed is None else (float(speed.min()),
                                                             float(speed.max())),
                     vehicle=settings.vehicle.label)


def vaf_summary(result: FitResult) -> str:
    """One line with a fit's VAFs, e.g. ``VAF torque 81.20 %, closed loop: wheel 97.1 %``."""
    parts = [f'VAF torque {result.vaf["torque"]:.2f} %']
    if result.vaf.get('wheel_angle') is not None:
        parts.append(f'wheel {result.vaf["wheel_angle"]:.2f} %')
    if result.vaf_closed_loop:
        parts.append('closed loop: ' + ', '.join(
            f'{short} {result.vaf_closed_loop[name]:.1f} %' for name, short in
            (('torque', 'torque'), ('wheel_angle', 'wheel'), ('lateral_error', 'lateral'))))
    return ', '.join(parts)


def _truth_errors(parameters: dict, truth_values: Optional[dict], settings: FitSettings,
                  speed: Optional[float] = None):
    """Euclidean distance (Eq. 3-5), relative errors, and those of the combinations.

    The combinations at ``speed`` [m/s] (default the vehicle's ``V_x``).
    """
    if truth_values is None:
        return None, None, None
    V = settings.vehicle.V_x if speed is None else float(speed)
    names = settings.parameter_names
    distance = euclidean_distance(parameters, truth_values, names)
    errors = relative_error(parameters, truth_values)
    combo_errors = None
    if settings.model == 'full':
        combo_errors = relative_error(
            identifiable_combinations(parameters, V),
            identifiable_combinations(truth_values, V))
        combo_errors = {n: combo_errors[n] for n in COMBINATION_NAMES}
    return distance, errors, combo_errors


def _inflate(report: IdentifiabilityReport, uncertainty: Uncertainty, factor: float,
             parameters: Mapping, floor: float = 0.0) -> None:
    """Multiply every standard error by ``factor`` and floor it at ``floor`` relative, in place.

    The covariance is scaled by ``factor**2`` and gets ``(floor * value)**2``
    on its diagonal (the floor as independent model error).
    """
    uncertainty.covariance *= factor ** 2
    uncertainty.log_covariance *= factor ** 2
    names = list(uncertainty.names)
    for i, name in enumerate(names):
        value = uncertainty.std[name]
        if value is None:
            continue
        extra = (floor * abs(parameters[name])) ** 2
        uncertainty.covariance[i, i] += extra
        uncertainty.std[name] = float(np.sqrt((value * factor) ** 2 + extra))
    for combination in report.combinations:
        if combination['std'] is not None:
            combination['std'] = float(np.hypot(combination['std'] * factor,
                                                floor * abs(combination['value'])))


def _profile_widening(report: IdentifiabilityReport, uncertainty: Uncertainty,
                      profile: Optional[dict], inflation: float, parameters: Mapping,
                      confidence: float) -> Optional[dict]:
    """Widen the standard errors to the profile likelihood's plausible grid, in place.

    ``profile`` is the basin check's grid (:attr:`ClosedLoopOutcome.profile`):
    each member's concentrated joint cost ``C_k`` over ``samples``
    innovations.  Twice the log-likelihood ratio of a member against the
    grid's best is ``samples log(C_k / C_min)``, divided by ``inflation**2``
    (coloured innovations carry less information than their count).  The
    members below ``chi2.ppf(confidence, 1)`` are in the profile-likelihood
    confidence set; every quantity's standard error becomes at least the
    distance from the estimate to the farthest of their values over
    ``sqrt(chi2.ppf(confidence, 1))`` (1.96 at 0.95), so the stated interval
    at that confidence reaches them.  Covariance diagonals follow (the
    correlations stay the local curvature's).

    Returns
    -------
    dict or None
        ``confidence``, ``threshold``, ``plausible`` (members in the set) of
        ``members``, ``ranges`` (by name: ``[low, high]`` of the estimate and
        the set's values) and ``widened`` (by name: the factor on the
        standard error, where above 1); ``None`` when there is no grid.
    """
    if profile is None or not confidence:
        return None
    import scipy.stats

    threshold = float(scipy.stats.chi2.ppf(confidence, 1))
    costs = np.asarray(profile['costs'], dtype=float)
    values = {name: np.asarray(v, dtype=float) for name, v in profile['values'].items()}
    usable = np.isfinite(costs) & (costs > 0) & np.all(
        [np.isfinite(v) for v in values.values()], axis=0)
    if not usable.any():
        return None
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = profile['samples'] * np.log(costs / costs[usable].min()) / inflation ** 2
    plausible = usable & (ratio < threshold)
    ranges, widened = {}, {}
    reach_scale = math.sqrt(threshold)

    estimates = {c['name']: c['value'] for c in report.combinations if c['name'] in values}
    estimates.update({name: parameters[name] for name in values if name in parameters})
    for name, estimate in estimates.items():
        members = values[name][plausible]
        ranges[name] = [float(min(estimate, members.min())), float(max(estimate, members.max()))]

    def widen(name, std):
        needed = max(ranges[name][1] - estimates[name], estimates[name] - ranges[name][0])
        needed /= reach_scale
        if needed > std:
            widened[name] = needed / std if std > 0 else None     # (JSON has no inf)
            return needed
        return std

    for combination in report.combinations:
        if combination['name'] in ranges and combination['std'] is not None:
            combination['std'] = widen(combination['name'], combination['std'])
    for i, name in enumerate(uncertainty.names):
        if name in ranges and uncertainty.std[name] is not None:
            std = widen(name, uncertainty.std[name])
            uncertainty.std[name] = float(std)
            uncertainty.covariance[i, i] = std ** 2
            uncertainty.log_covariance[i, i] = (std / abs(parameters[name])) ** 2
    return {'confidence': float(confidence), 'threshold': threshold,
            'plausible': int(plausible.sum()), 'members': int(len(costs)),
            'ranges': ranges, 'widened': widened}


#: Identifiable quantities whose relative standard error :attr:`FitSettings.max_relative_std`
#: bounds (the full model's combinations, or the simplified model's parameters, and the
#: time constants).
_DETERMINED = ('T_I', 'T_L')


def _closed_loop_refusal(settings: FitSettings, worst: float, inflation: float,
                         whiteness: dict, torque_vaf: float, report, uncertainty,
                         parameters: dict, profile: Optional[dict] = None,
                         observer_growth: Optional[dict] = None,
                         sensors: Tuple[str, ...] = ()) -> Optional[str]:
    """Why a closed-loop fit should not be used as a profile (``None``: nothing).

    ``profile``: :func:`_profile_widening`'s summary (says in the message
    when the worst standard error was widened to another basin);
    ``observer_growth``: the observer's part of the standard errors (says so
    when it is what the window lacks, with what would help).
    """
    if not worst < 0:
        return (f'the fitted driver does not keep the lane stably (closed-loop eigenvalue '
                f'real part {worst:+.3f} 1/s)')
    # Coloured innovations matter when they carry variance: on noise-free data
    # the model's last 0.01 % (interpolation error) is coloured by nature.
    if inflation > settings.max_std_inflation and torque_vaf < 99.0:
        return (f'the innovations are far from white (standard errors inflated '
                f'{inflation:.2f} times, more than {settings.max_std_inflation:g}; Ljung-Box '
                f'p = {whiteness["p_value"]:.2g}): the model does not explain this window')
    relative = {}
    if settings.model == 'full':
        for combination in report.combinations:
            if combination['std'] is not None and combination['value']:
                relative[combination['name']] = combination['std'] / abs(combination['value'])
    else:
        for name in ('K_p', 'K_c'):
            if uncertainty.std[name] is not None:
                relative[name] = uncertainty.std[name] / abs(parameters[name])
    for name in _DETERMINED:
        if uncertainty.std[name] is not None:
            relative[name] = uncertainty.std[name] / abs(parameters[name])
    worst_name = max(relative, key=relative.get) if relative else None
    if worst_name is not None and relative[worst_name] > settings.max_relative_std:
        basins = ''
        if profile and worst_name in profile['widened'] and 'tau_p' in profile['ranges']:
            low, high = profile['ranges']['tau_p']
            basins = (f'; the likelihood allows delays tau_p from {1e3 * low:.0f} to '
                      f'{1e3 * high:.0f} ms')
        growth = (observer_growth or {}).get(worst_name) or 1.0
        if growth > 2.0:
            missing = not ({'yaw_rate', 'heading_error'} & set(sensors))
            advice = ('with the lateral error alone the observer cannot tell a yaw moment '
                      '(a side wind ahead of the centre of gravity, ruts) from the driver: a '
                      'yaw-rate or heading-error sensor would (or, where every disturbance '
                      'acts at the centre of gravity, disturbances moment_std 0)'
                      if missing else 'the observer does not resolve the disturbances in '
                      'this window')
            return (f'the window does not determine the driver: {worst_name} is known only to '
                    f'{100 * relative[worst_name]:.0f} % (one sigma; more than '
                    f'{100 * settings.max_relative_std:.0f} %), {growth:.1f} times what the '
                    f'torque alone allows: {advice}')
        return (f'the window does not determine the driver: {worst_name} is known only to '
                f'{100 * relative[worst_name]:.0f} % (one sigma; more than '
                f'{100 * settings.max_relative_std:.0f} %{basins}): too little excitation '
                f'beyond the road for this remnant (a longer window helps)')
    return None


def _fit_closed_loop(data: SignalTable, settings: FitSettings, dt: float, initial,
                     truth_values, excitation, progress, start_time, hint=None) -> FitResult:
    """:func:`fit` with ``method='closed-loop'`` (see :mod:`steer_estimator.closed_loop`)."""
    names = settings.parameter_names
    curvature, lateral_error, wheel_angle, torque = (
        np.asarray(getattr(data, n), dtype=float)
        for n in ('curvature', 'lateral_error', 'wheel_angle', 'torque'))
    initial_parameters = initial_noise = None
    kind = 'global'
    if initial is not None:
        kind = 'warm_start'
        if isinstance(initial, FitResult) and initial.method == 'closed-loop' \
                and initial.noise_model:
            initial_noise = NoiseModel(tuple(initial.noise_model['coefficients']),
                                       initial.noise_model['innovation_variance'])
        initial_parameters = dict(zip(names, _start_vector(initial, settings).tolist()))
    hint_parameters = None
    if hint is not None and initial is None:
        hint_parameters = dict(zip(names, _start_vector(hint, settings).tolist()))
    speed = None if data.speed is None else np.asarray(data.speed, dtype=float)
    sensors = {n: np.asarray(getattr(data, n), dtype=float) for n in settings.sensors
               if getattr(data, n, None) is not None}
    previous_observer = None
    if isinstance(initial, FitResult) and initial.observer_covariance is not None:
        previous_observer = (initial.observer_covariance, initial.n_samples,
                             tuple(initial.sensors))
    outcome = fit_closed_loop(curvature, lateral_error, wheel_angle, torque, dt, settings,
                              initial_parameters, initial_noise,
                              progress if initial is None else None, hint=hint_parameters,
                              speed=speed, sensors=sensors, previous_observer=previous_observer,
                              previous_tuning=(initial.observer_tuning
                                               if isinstance(initial, FitResult) else None))
    reference_speed = float(outcome.reference_speed)
    parameters = {n: float(outcome.parameters[n]) for n in names}
    theta = np.array([parameters[n] for n in names])
    report, uncertainty = analyze_jacobian(
        outcome.jacobian, outcome.innovations, names, theta, ('torque',), settings.model,
        reference_speed, settings.unidentifiable_rtol, settings.weak_rtol,
        settings.loading_threshold)
    whiteness = innovation_whiteness(outcome.innovations, fitted=outcome.noise.order)
    inflation = max(1.0, float(whiteness['std_inflation']))
    _inflate(report, uncertainty, inflation, parameters, settings.relative_std_floor)
    observer_growth = None
    if outcome.observer_log_covariance is not None:
        observer_growth = add_log_covariance(report, uncertainty,
                                             outcome.observer_log_covariance, parameters,
                                             reference_speed)
    basin = outcome.basin
    profile = _profile_widening(report, uncertainty, outcome.profile, inflation, parameters,
                                settings.profile_confidence)
    if profile is not None:
        basin = dict(basin, profile=profile)
    uncertainty.residual_whiteness = {'torque': {
        k: whiteness[k] for k in ('correlation_samples', 'effective_samples', 'std_inflation')}}
    skip = outcome.skip
    vafs = {'torque': vaf(torque[skip:], outcome.torque_model[skip:]), 'wheel_angle': None}
    closed_vaf, worst = closed_loop_vaf(parameters, curvature, lateral_error, wheel_angle,
                                        torque, outcome.states, dt, settings.model,
                                        settings.vehicle, skip, speed)
    refusal = _closed_loop_refusal(settings, worst, inflation, whiteness, vafs['torque'],
                                   report, uncertainty, parameters, profile, observer_growth,
                                   tuple(outcome.states.measurements))
    lm_info = outcome.lm
    lm = LMResult(theta, lm_info['cost'], lm_info['start_cost'],
                  lm_info['function_evaluations'], lm_info['jacobian_evaluations'],
                  lm_info['status'], lm_info['message'], lm_info['valid'])
    ga = outcome.ga
    distance, errors, combo_errors = _truth_errors(parameters, truth_values, settings,
                                                   reference_speed)
    nuisance = dict(zip(outcome.nuisance_names,
                        np.asarray(outcome.nuisance, dtype=float).tolist()))
    return FitResult(
        settings.model, settings.output, kind, names, parameters, uncertainty.std,
        uncertainty.covariance, uncertainty.correlation, vafs, lm_info['cost'], report,
        uncertainty, excitation, worst < 0, worst, truth_values, distance, errors, combo_errors,
        time.perf_counter() - start_time, settings.seed if initial is None else None,
        None if ga is None else ga.history.tolist(), 0 if ga is None else ga.evaluations,
        None if ga is None else ga.best_cost, lm, len(torque), dt, outcome.screening, nuisance,
        method='closed-loop', vaf_closed_loop=closed_vaf, noise_model=outcome.noise.to_json_dict(),
        whiteness=whiteness, std_inflation=inflation, refusal=refusal,
        basin_check=basin, reference_speed=reference_speed,
        speed_range=None if speed is None else (float(speed.min()), float(speed.max())),
        sensors=tuple(outcome.states.measurements), vehicle=settings.vehicle.label,
        observer_growth=observer_growth, observer_covariance=outcome.observer_log_covariance,
        observer_tuning=outcome.observer_tuning)


def pool_score(data: SignalTable, settings: FitSettings, quantities: Mapping,
               tails: Tuple[Optional[float], ...] = (None,), noise=None) -> list:
    """Score of a window's data at given quantities, prepared as :func:`fit` prepares it.

    The closed-loop method's change test without a fit
    (:func:`steer_estimator.closed_loop.score_at`): the window is checked,
    cut to its usable stretch, its inputs smoothed and its speed made steady
    as for a fit, the observer run once over all of it, and the score taken
    over the last ``tail`` seconds of each of ``tails`` (``None``: the whole
    window).

    Parameters
    ----------
    data : SignalTable
    settings : FitSettings
        ``method='closed-loop'``, ``model='full'`` or ``'simplified'``.
    quantities : mapping
        The search quantities (``G*K_p``, ``G*K_c``, ``K_t``, ``T_I``, ``T_L``,
        ``tau_p``; simplified ``K_p``, ``K_c``, ``T_I``, ``T_L``, ``tau_p``) [SI].
    tails : tuple of float or None
    noise : NoiseModel, optional
        A fixed noise model (:func:`~steer_estimator.closed_loop.score_at`).

    Returns
    -------
    list of PoolScore or None
        One per tail (``None`` where the model is not finite there).
    """
    from steer_model.observer import VehicleObserver
    if settings.method != 'closed-loop':
        raise ValueError('the pool score is the closed-loop method\'s')
    validate_window(data, settings.replace(min_duration=1e-9))
    data, _ = usable_stretch(data, settings)
    dt = validate_window(data, settings)
    if settings.smooth_inputs:
        data, _ = smooth_inputs(data, dt)
    data = steady_speed(data, settings)
    columns = [np.asarray(getattr(data, n), dtype=float)
               for n in ('curvature', 'lateral_error', 'wheel_angle', 'torque')]
    curvature, lateral_error, wheel_angle, torque = columns
    speed = None if data.speed is None else np.asarray(data.speed, dtype=float)
    sensors = {n: np.asarray(getattr(data, n), dtype=float) for n in settings.sensors
               if getattr(data, n, None) is not None}
    floor_variance = (settings.noise_floor * float(np.std(torque))) ** 2
    out = []
    with single_threaded_blas():
        # the observer the pool's fits used: tuned on this window as fit_closed_loop does
        observer_settings, _ = tuned_observer_settings(settings, dt, wheel_angle, curvature,
                                                       lateral_error, speed, sensors)
        observer = VehicleObserver(settings.vehicle, dt, observer_settings)
        states = observer.smooth(wheel_angle, curvature, lateral_error, speed, **sensors)
        for tail in tails:
            first = 0 if tail is None else max(0, len(torque) - int(round(tail / dt)))
            window = DriverWindow(curvature[first:], states.near_angle[first:],
                                  wheel_angle[first:], torque[first:], dt, settings.model,
                                  settings.vehicle, burn_in=settings.burn_in,
                                  speed=None if speed is None else speed[first:])
            out.append(score_at(window, quantities, settings.noise_order, floor_variance,
                                step=settings.covariance_step, noise=noise))
    return out


def _progress_bars(repetitions: int, generations: int):
    """Make tqdm bars on stderr: repetitions (outer), generations (inner)."""
    from tqdm import tqdm
    outer = tqdm(total=repetitions, desc='repetitions', unit='fit', position=0, leave=True)
    inner = tqdm(total=generations, desc='GA generations', unit='gen', position=1,
                 leave=False)

    def on_generation(generation, total, best_cost):
        if generation == 1:
            inner.reset(total=total)
        inner.update(1)
        inner.set_postfix_str(f'best cost {best_cost:.3e}', refresh=False)

    return outer, inner, on_generation


def estimate(data: SignalTable, settings: Optional[FitSettings] = None,
             repetitions: int = 10, truth: Optional[Mapping] = None,
             progress: Union[bool, Callable[[int, int, int, float], None]] = True
             ) -> EstimateResult:
    """Repeat the global fit (GA + LM) with seeds ``seed, seed + 1, ...``.

    Parameters
    ----------
    data : SignalTable
        Window (see :func:`fit`).
    settings : FitSettings, optional
    repetitions : int
        Number of global fits (thesis 10).
    truth : mapping, optional
        Ground truth (see :func:`fit`).
    progress : bool or callable
        ``True``: tqdm progress bars on stderr over repetitions and GA
        generations; ``False``: silent; a callable is called as
        ``progress(repetition, generation, generations, best_cost)``.

    Returns
    -------
    EstimateResult
        The best repetition is the one with the lowest cost.
    """
    settings = settings or FitSettings()
    if not isinstance(repetitions, (int, np.integer)) or repetitions < 1:
        raise ValueError(f'repetitions must be a positive integer, got {repetitions!r}')
    start_time = time.perf_counter()
    # Refuse bad windows before starting any progress bar.
    validate_window(data, settings)
    _check_excitation(data, settings)
    results = []
    bars = None
    if progress is True:
        bars = _progress_bars(repetitions, settings.ga_generations)
    try:
        for index in range(repetitions):
            seed = None if settings.seed is None else int(settings.seed) + index
            if bars is not None:
                callback = bars[2]
            elif callable(progress):
                def callback(generation, total, best_cost, _index=index):
                    progress(_index, generation, total, best_cost)
            else:
                callback = None
            results.append(fit(data, settings.replace(seed=seed), truth=truth,
                               progress=callback))
            if bars is not None:
                bars[0].update(1)
                bars[0].set_postfix_str(vaf_summary(results[-1]))
    finally:
        if bars is not None:
            bars[1].close()
            bars[0].close()
    best_index = int(np.argmin([r.cost for r in results]))
    return EstimateResult(results[best_index], results, best_index,
                          time.perf_counter() - start_time, settings)


def cross_validate(data: SignalTable, settings: Optional[FitSettings] = None,
                   fraction: float = 2.0 / 3.0, initial=None, truth: Optional[Mapping] = None,
                   progress: Optional[Callable[[int, int, float], None]] = None
                   ) -> CrossValidationResult:
    """Cross-validation of thesis section 4-1.

    Fits on the first ``fraction`` of the samples, simulates the whole window
    with the fitted parameters and takes the VAF over the remaining samples.

    Parameters
    ----------
    data : SignalTable
        Whole window.
    settings : FitSettings, optional
    fraction : float
        Share of the samples used for estimation, in (0, 1); thesis 2/3.
    initial, truth, progress
        As for :func:`fit`.

    Returns
    -------
    CrossValidationResult
    """
    settings = settings or FitSettings()
    if not 0.0 < fraction < 1.0:
        raise ValueError(f'fraction must be in (0, 1), got {fraction!r}')
    validate_window(data, settings.replace(min_duration=min(settings.min_duration, 1e-9)))
    split = int(round(fraction * len(data)))
    if split < 1 or split >= len(data):
        raise InputDataError(f'the window of {len(data)} samples cannot be split at '
                             f'fraction {fraction:g}')
    result = fit(data.slice(0, split), settings, initial=initial, truth=truth,
                 progress=progress)
    predicted = predict(result.parameters, data, settings, result.initial_state)
    measured = {'torque': np.asarray(data.torque), 'wheel_angle': np.asarray(data.wheel_angle)}
    model = {'torque': predicted.torque, 'wheel_angle': predicted.wheel_angle}
    vaf_estimation = {n: vaf(measured[n][:split], model[n][:split]) for n in OUTPUTS}
    vaf_validation = {n: vaf(measured[n][split:], model[n][split:]) for n in OUTPUTS}
    return CrossValidationResult(result, split, float(data.t[split]), vaf_estimation,
                                 vaf_validation, predicted)
