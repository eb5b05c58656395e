"""The online estimator without ROS: samples in, driver profiles and a status out.

:class:`OnlineEstimator` is everything the ``estimator`` node does except
talking to ROS (:mod:`steer_estimator.estimator_node` is a thin adapter over
it): it takes samples ``(signal, stamp_ns, value)`` into a
:class:`~steer_estimator.window.SignalWindow`, fits the due windows with the
engine (:func:`steer_estimator.estimation.fit`) under a :class:`FitPolicy`
(global or warm-started fits, refits after a driver change, acceptance),
compares the estimates with a ground truth when one is given, counts
everything, and reports its state (:class:`StatusSnapshot`) and its
diagnostics (:class:`DiagnosticReport`, levels as ``diagnostic_msgs``).

Fits run either in a worker thread (:meth:`OnlineEstimator.start`, what the
node does: the intake never waits for a fit) or synchronously, one due
window per call of :meth:`OnlineEstimator.run_due_fit` (tests, benchmarks,
fault injection: :mod:`steer_bringup.faults`).  Each fit gives a
:class:`FitOutcome`: a published :class:`ProfileRecord` (plain values, what
the ``DriverProfile`` message carries) or a rejection with its reason.

Units: stamps in nanoseconds of the samples' clock (``header.stamp``),
durations in seconds, VAF in percent, wall time from the ``clock`` given
(seconds, :func:`time.monotonic` by default).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
import traceback
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np
from steer_model.io import InputDataError, SignalTable
from steer_model.lpv import DEFAULT_MIN_SPEED
from steer_model.observer import SENSORS, DisturbancePrior, ObserverSettings
from steer_model.parameters import identifiable_combinations
from steer_model.vehicles import VehicleFileError, load_vehicle

from .accumulate import Accumulator, AccumulatorConfig, HopUpdate
from .estimation import (FitResult, FitSettings, METHOD_CHOICES, MODEL_CHOICES, OUTPUT_CHOICES,
                         fit, pool_score, vaf_summary)
from .excitation import ExcitationError
from .metrics import relative_error
from .window import ALL_SIGNALS, OPTIONAL_SIGNALS, Outcome, SignalWindow, Window, WindowConfig

__all__ = [
    'SIGNAL_TOPICS', 'OPTIONAL_SIGNAL_TOPICS', 'ALL_SIGNAL_TOPICS', 'MAX_WINDOW_S',
    'WORKER_POLL', 'TRUTH_HISTORY', 'FIT_STRATEGIES',
    'RESIDUAL_FLOOR', 'ENGINE_OPTION_FIELDS', 'STATES', 'OK', 'WARN', 'ERROR', 'SAMPLE_PROBLEMS',
    'parse_engine_options', 'identifiable_quantities', 'FitPolicy', 'OnlineConfig',
    'GroundTruth', 'ProfileRecord', 'FitOutcome', 'StatusSnapshot', 'DiagnosticReport',
    'OnlineEstimator',
]

#: Signal name (window column) -> relative topic name (of the node; the diagnostics' keys):
#: the four every window needs.
SIGNAL_TOPICS = {
    'curvature': 'road/curvature',
    'lateral_error': 'vehicle/lateral_error',
    'torque': 'steering/torque',
    'wheel_angle': 'steering/wheel_angle',
}
#: The optional ones: speed and the vehicle sensors, where the car has them.
OPTIONAL_SIGNAL_TOPICS = {
    'speed': 'vehicle/speed',
    'yaw_rate': 'vehicle/yaw_rate',
    'heading_error': 'vehicle/heading_error',
    'lateral_acceleration': 'vehicle/lateral_acceleration',
}
ALL_SIGNAL_TOPICS = dict(SIGNAL_TOPICS, **OPTIONAL_SIGNAL_TOPICS)
#: Default of :attr:`OnlineConfig.sensors`: every sensor the observer can fuse.
DEFAULT_SENSORS = ','.join(SENSORS)
#: Longest window accepted [s] (bounds the memory of the ring buffer).
MAX_WINDOW_S = 600.0
#: How often the worker looks for a due window when nothing woke it [s].
WORKER_POLL = 0.05
#: Ground-truth profiles kept (for the error report).
TRUTH_HISTORY = 16
#: Values of :attr:`OnlineConfig.fit_strategy`.
FIT_STRATEGIES = ('auto', 'warm_start', 'global')
#: Smallest unexplained variance [%] the refit ratio test divides by.
RESIDUAL_FLOOR = 0.1
#: The estimator's states (``steer_msgs/EstimatorStatus`` ``STATE_*``).
STATES = ('waiting', 'buffering', 'fitting', 'published', 'rejected')
#: Diagnostic levels (the values of ``diagnostic_msgs/DiagnosticStatus``).
OK, WARN, ERROR = 0, 1, 2

#: FitSettings fields that ``engine_options`` may set (everything else has a parameter,
#: or must not change: dt comes from rate_hz, the excitation check is always on).
ENGINE_OPTION_FIELDS = tuple(
    f.name for f in dataclasses.fields(FitSettings)
    if f.name not in ('method', 'model', 'output', 'population', 'generations', 'seed', 'dt',
                      'vehicle', 'bounds', 'check_excitation', 'initial_state', 'observer',
                      'min_speed', 'sensors', 'disturbances', 'observer_tuning'))

#: What happened to a sample that was not kept (:class:`~steer_estimator.window.Outcome`);
#: ``{value!r}`` is the sample's value.
SAMPLE_PROBLEMS = {
    Outcome.NONFINITE: 'non-finite value {value!r} rejected',
    Outcome.DUPLICATE: 'duplicate stamp ignored',
    Outcome.BURST: 'several samples in one model step (faster than rate_hz): one kept',
    Outcome.LATE: 'sample older than the window / out-of-order tolerance dropped',
    Outcome.STALE: 'sample of the run before the restart dropped',
    Outcome.UNKNOWN: 'unknown signal ignored',
}

#: Bad-input counters reported "since the last report": key, label.
_PROBLEM_COUNTERS = (('nonfinite', 'non-finite'), ('duplicates', 'duplicate'),
                     ('bursts', 'burst'), ('out_of_order', 'out-of-order'), ('late', 'late'),
                     ('gaps', 'gap'))


def _concatenate(tables) -> SignalTable:
    """Join consecutive windows' tables (the optional signals all of them have)."""
    names = [n for n in OPTIONAL_SIGNALS if all(getattr(t, n, None) is not None for t in tables)]

    def join(name):
        return np.concatenate([np.asarray(getattr(t, name), dtype=float) for t in tables])

    return SignalTable(join('t'), join('curvature'), join('lateral_error'), join('torque'),
                       join('wheel_angle'), **{n: join(n) for n in names})


class _Cancelled(Exception):
    """Raised from the GA progress callback when the estimator stops."""


def parse_engine_options(text: str) -> Dict[str, object]:
    """Parse ``key=value,...`` into FitSettings fields.

    Parameters
    ----------
    text : str
        Comma-separated ``key=value`` pairs; keys from :data:`ENGINE_OPTION_FIELDS`.
        Values are taken as booleans (``true``/``false``), ``None``, integers,
        floats or else strings.

    Returns
    -------
    dict

    Raises
    ------
    ValueError
        With the reason (not ``key=value``, an unknown or reserved key).
    """
    options: Dict[str, object] = {}
    text = (text or '').strip()
    if not text:
        return options
    for item in text.split(','):
        item = item.strip()
        if not item:
            continue
        if '=' not in item:
            raise ValueError(f'engine_options: {item!r} is not key=value')
        key, value = (part.strip() for part in item.split('=', 1))
        if key not in ENGINE_OPTION_FIELDS:
            raise ValueError(f'engine_options: unknown or reserved setting {key!r} '
                             f'(allowed: {", ".join(ENGINE_OPTION_FIELDS)})')
        lowered = value.lower()
        if lowered in ('true', 'false'):
            options[key] = lowered == 'true'
        elif lowered in ('none', 'null'):
            options[key] = None
        else:
            try:
                options[key] = int(value)
            except ValueError:
                try:
                    options[key] = float(value)
                except ValueError:
                    options[key] = value
    return options


def identifiable_quantities(result: FitResult) -> Dict[str, Tuple[float, Optional[float], bool]]:
    """Return what a fit can tell: name -> (value, standard error or None, weak).

    Full model: the combinations ``G*K_p``, ``G*K_c``, ``K_t`` and the
    parameters not flagged unidentifiable (T_I, T_L, tau_p).  Simplified
    model: its parameters not flagged unidentifiable.  SI units of each
    quantity.
    """
    report = result.identifiability
    quantities = {}
    for combination in result.combinations:
        quantities[combination['name']] = (float(combination['value']), combination['std'],
                                           False)
    for name in result.parameter_names:
        if report.unidentifiable.get(name, False):
            continue
        if result.model == 'full' and name in ('K_p', 'K_c', 'K_r', 'K_t'):
            continue     # reported through the combinations
        quantities[name] = (float(result.parameters[name]), result.std.get(name),
                            bool(report.weak.get(name, False)))
    return quantities


def _quality(result: FitResult) -> float:
    """VAF [%] that decides: the identified output's, the lower one for ``both``.

    The closed-loop method identifies the torque (the wheel angle is its input).
    """
    if result.method == 'closed-loop':
        return result.vaf['torque']
    if result.output == 'both':
        return min(result.vaf['torque'], result.vaf['wheel_angle'])
    return result.vaf[result.output]


class FitPolicy:
    """When to fit globally, when to warm-start, what to accept (no ROS, no math).

    Parameters
    ----------
    min_vaf : float
        Accept only fits whose VAF (see :func:`_quality`) reaches this [%].
    refit_vaf_drop : float
        Redo a warm-started fit globally when its VAF is more than this many
        points below the last accepted fit's (or below ``min_vaf``) [%].
    refit_residual_ratio : float
        ... or when its unexplained variance ``100 - VAF`` (floored at
        :data:`RESIDUAL_FLOOR` %) exceeds this multiple of the last accepted
        fit's; 0 switches the test off.
    warm_start : bool
        Fits after the first start Levenberg-Marquardt from the last accepted
        estimate; ``False``: global fits with it as one more start.
    """

    def __init__(self, min_vaf: float = 50.0, refit_vaf_drop: float = 5.0,
                 refit_residual_ratio: float = 10.0, warm_start: bool = True):
        self.min_vaf = float(min_vaf)
        self.warm_start = bool(warm_start)
        self.refit_vaf_drop = float(refit_vaf_drop)
        self.refit_residual_ratio = float(refit_residual_ratio)
        self.last: Optional[FitResult] = None
        self.force_global = True
        self.reason_global = 'first fit'

    def reset(self, reason: str) -> None:
        """Forget the last estimate: the next fit is global."""
        self.last = None
        self.force_global = True
        self.reason_global = reason

    def plan(self):
        """Return ``(kind, initial, hint)`` of the next fit.

        ``('global', None, None)``; ``('warm_start', last, None)`` with the last
        accepted FitResult (its parameters, and for the closed-loop method its
        noise model, start Levenberg-Marquardt); or, without warm starts
        (:attr:`warm_start` false), ``('global', None, last)``: a global fit
        with the last estimate as one more start.
        """
        if self.force_global or self.last is None:
            return 'global', None, None
        if not self.warm_start:
            return 'global', None, self.last
        return 'warm_start', self.last, None

    def refit_reason(self, result: FitResult) -> Optional[str]:
        """Why a warm-started result calls for a global refit (``None``: it does not)."""
        if result.kind != 'warm_start':
            return None
        if getattr(result, 'refusal', None):
            # a warm start can stay in the previous driver's basin: try from scratch
            return f'warm start refused ({result.refusal})'
        quality = _quality(result)
        if quality < self.min_vaf:
            return f'warm-start VAF {quality:.2f} % below min_vaf {self.min_vaf:g} %'
        if self.last is not None:
            previous = _quality(self.last)
            if quality < previous - self.refit_vaf_drop:
                return (f'warm-start VAF {quality:.2f} % dropped {previous - quality:.2f} '
                        f'points below the last accepted {previous:.2f} % '
                        f'(> refit_vaf_drop {self.refit_vaf_drop:g})')
            ratio = (100.0 - quality) / max(100.0 - previous, RESIDUAL_FLOOR)
            if self.refit_residual_ratio > 0 and ratio > self.refit_residual_ratio:
                return (f'warm-start unexplained variance {100.0 - quality:.3g} % is '
                        f'{ratio:.1f} times the last accepted fit\'s (VAF {previous:.2f} %; '
                        f'> refit_residual_ratio {self.refit_residual_ratio:g})')
        return None

    def judge(self, result: FitResult) -> Optional[str]:
        """Why a result is rejected (``None``: accepted)."""
        quality = _quality(result)
        if not math.isfinite(quality) or quality < self.min_vaf:
            return f'VAF {quality:.2f} % below min_vaf {self.min_vaf:g} %'
        if result.refusal:
            return result.refusal
        if not result.stable:
            return (f'fitted model unstable (largest real eigenvalue part '
                    f'{result.max_real_eigenvalue:.3g} 1/s)')
        return None

    def accepted(self, result: FitResult) -> None:
        """Record an accepted result (warm starts begin from it)."""
        self.last = result
        self.force_global = False
        self.reason_global = ''

    def rejected(self, result: Optional[FitResult]) -> None:
        """Record a rejected result: a rejected global refit makes the next fit global."""
        if result is not None and result.kind == 'global' and self.last is not None:
            self.force_global = True
            self.reason_global = 'the last global fit was rejected'


@dataclasses.dataclass(frozen=True)
class OnlineConfig:
    """Configuration of an :class:`OnlineEstimator` (the ``estimator`` node's parameters).

    Validated on construction (``ValueError`` with the reason, the same
    messages as the node's parameter changes).  Times in seconds, VAF in %.

    Attributes
    ----------
    method : {'closed-loop', 'thesis'}
    model : {'full', 'simplified'}
    output : {'torque', 'wheel_angle', 'both'}
    initial_state : {'estimate', 'zero'}
        Thesis method: the initial state of each window's model.
    window_s, hop_s : float
        Window length and time between window ends [s].
    rate_hz : float
        Model rate [Hz].
    population, generations : int
        GA of a global fit; 0: the method's default.
    seed : int
        GA seed.
    min_vaf, refit_vaf_drop, refit_residual_ratio : float
        See :class:`FitPolicy`.
    accumulate : bool
        Pool the windows of the current driver (:mod:`steer_estimator.accumulate`):
        the published profile is the accumulated one (also after a refused
        window), each window's own fit is still in :attr:`FitOutcome.profile`
        (the ``estimator`` node's ``driver_profile/window``).  On by default
        (the node, ``defaults.yaml``, ``steer-demo``, ``steer-track`` and
        ``bench/soak.py`` all pool); ``False``: the published profile is each
        window's own fit.
    forgetting_s : float
        Forgetting time constant of the pool [s]; 0: none.
    change_alpha : float
        False-alarm probability of one change test.
    change_consecutive : int
        Consecutive exceedances that announce a driver change.
    block_s : float
        With :attr:`accumulate`: the pooled windows that follow each other
        form blocks of up to this many seconds, each refitted as one window
        whenever a window joins it (one more fit of at most ``block_s`` of
        samples per pooled window); the pool counts a block with that fit
        (:attr:`~steer_estimator.accumulate.AccumulatorConfig.block_s`).
        Default 240 s (measured on simulated drives of random drivers: mean
        error after 3-4 minutes 8.6 % against 13 %, 2-sigma coverage 98 %
        against 89 %; bench/README.md); 0: off.
    change_test : {'window', 'score'}
        With :attr:`accumulate`: how a new window is tested against the
        pool (:attr:`~steer_estimator.accumulate.AccumulatorConfig.change_test`):
        ``'score'`` (the default) the score of its newest
        :attr:`score_tail_s` of data at the windows' pool, no fit
        (:func:`steer_estimator.estimation.pool_score`: two observer runs and
        one Jacobian per hop, about 16 ms), at :attr:`score_alpha` and
        :attr:`score_consecutive`, its own covariance inflated by
        :attr:`score_inflation`, once the pool holds :attr:`score_min_pool_s`
        (the window test before); ``'window'`` its fit.  Measured on
        simulated switches (no seam): 19 of 20 announced within 20 s against
        7 of 20 by the window test, no false change over 80 minutes of one
        driver and 50 minutes of switch drives' first halves online; a
        transient the pool cannot explain counts as a change (bench/README.md,
        "The score test calibrated").
    score_tail_s : float
        Seconds of the newest data the score test reads (0: the whole window).
    score_alpha : float
        False-alarm probability of one score test.
    score_consecutive : int
        Consecutive score exceedances that announce a driver change.
    score_inflation : float
        Factor [-] on the new data's own covariance in the score test
        (:attr:`~steer_estimator.accumulate.AccumulatorConfig.score_inflation`:
        1.5 calibrates one driver's statistics to chi-square).
    score_min_pool_s : float
        Seconds of pooled data [s] the stint needs before the score test
        speaks; until then windows are tested by their fit (``change_alpha``,
        ``change_consecutive``;
        :attr:`~steer_estimator.accumulate.AccumulatorConfig.score_min_pool_s`).
    fit_strategy : {'auto', 'warm_start', 'global'}
        Fits after the first: warm-started, global with the last estimate as
        one more start, or auto (global for the closed-loop method).
    engine_options : str
        Further FitSettings, ``key=value,...`` (:func:`parse_engine_options`).
    tolerance_s, restart_threshold_s, max_interpolate_s : float
        See :class:`~steer_estimator.window.WindowConfig` [s].
    topic_timeout_s : float
        A signal silent this long (wall) is reported missing [s].
    vehicle : str
        A shipped vehicle's name or a vehicle file (:mod:`steer_model.vehicles`);
        empty: the thesis's car.
    speed : float
        Constant speed [m/s] of windows without a ``vehicle/speed`` signal; 0:
        the vehicle's default speed.
    min_speed : float
        Samples slower than this are left out of the fits [m/s].
    sensors : str
        Comma-separated vehicle sensors the observer fuses when a window has
        them (``yaw_rate``, ``heading_error``, ``lateral_acceleration``), or
        ``none``.
    lateral_error_std, yaw_rate_std, heading_error_std, lateral_acceleration_std : float
        The sensors' noise (one sigma; m, rad/s, rad, m/s^2) for the observer.
    yaw_moment_std : float
        Yaw moments the car may meet [N m] (:class:`steer_model.observer.DisturbancePrior`);
        0: every disturbance acts at the centre of gravity.
    observer_tuning : str
        :attr:`FitSettings.observer_tuning`: ``likelihood`` (the observer's
        side-force prior chosen per window by its innovation likelihood) or
        ``none``.
    """

    method: str = 'closed-loop'
    model: str = 'full'
    output: str = 'both'
    initial_state: str = 'estimate'
    window_s: float = 30.0
    hop_s: float = 5.0
    rate_hz: float = 100.0
    population: int = 0
    generations: int = 0
    seed: int = 0
    min_vaf: float = 50.0
    fit_strategy: str = 'auto'
    refit_vaf_drop: float = 5.0
    refit_residual_ratio: float = 10.0
    accumulate: bool = True
    forgetting_s: float = 0.0
    change_alpha: float = 1e-3
    change_consecutive: int = 2
    block_s: float = 240.0
    change_test: str = 'score'
    score_tail_s: float = 20.0
    score_alpha: float = 1e-4
    score_consecutive: int = 1
    score_inflation: float = 1.5
    score_min_pool_s: float = 60.0
    engine_options: str = ''
    tolerance_s: float = 0.5
    restart_threshold_s: float = 1.0
    max_interpolate_s: float = 0.05
    topic_timeout_s: float = 5.0
    vehicle: str = ''
    speed: float = 0.0
    min_speed: float = DEFAULT_MIN_SPEED
    sensors: str = DEFAULT_SENSORS
    lateral_error_std: float = ObserverSettings.lateral_error_std
    yaw_rate_std: float = ObserverSettings.yaw_rate_std
    heading_error_std: float = ObserverSettings.heading_error_std
    lateral_acceleration_std: float = ObserverSettings.lateral_acceleration_std
    yaw_moment_std: float = DisturbancePrior.moment_std
    observer_tuning: str = FitSettings.observer_tuning
    _built: tuple = dataclasses.field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, '_built', self._build())

    @classmethod
    def from_values(cls, values: dict) -> 'OnlineConfig':
        """Make a configuration from a dict of parameter values (other keys ignored)."""
        names = {f.name for f in dataclasses.fields(cls) if f.init}
        return cls(**{k: v for k, v in values.items() if k in names})

    def replace(self, **changes) -> 'OnlineConfig':
        """Return a validated copy with some settings changed."""
        return dataclasses.replace(self, **changes)

    @property
    def window_config(self) -> WindowConfig:
        """The window's sizes and tolerances."""
        return self._built[0]

    @property
    def fit_settings(self) -> FitSettings:
        """The engine's settings of every fit."""
        return self._built[1]

    @property
    def warm_start(self) -> bool:
        """Whether fits after the first are warm starts (``fit_strategy`` resolved)."""
        return self._built[2]

    @property
    def accumulator_config(self) -> AccumulatorConfig:
        """The pool's settings (used when :attr:`accumulate` is on)."""
        return self._built[3]

    def _build(self):
        window_s = float(self.window_s)
        hop_s = float(self.hop_s)
        if not (math.isfinite(window_s) and window_s > 0):
            raise ValueError(f'window_s must be positive, got {window_s:g}')
        if not (math.isfinite(hop_s) and hop_s > 0):
            raise ValueError(f'hop_s must be positive, got {hop_s:g}')
        if hop_s > window_s:
            raise ValueError(f'hop_s {hop_s:g} s must not exceed window_s {window_s:g} s')
        if window_s > MAX_WINDOW_S:
            raise ValueError(f'window_s {window_s:g} s exceeds the maximum {MAX_WINDOW_S:g} s '
                             '(bounded memory)')
        block_s = float(self.block_s)
        if not (math.isfinite(block_s) and 0.0 <= block_s <= MAX_WINDOW_S):
            raise ValueError(f'block_s must be 0 (off) or at most {MAX_WINDOW_S:g} s (bounded '
                             f'memory), got {block_s:g}')
        if self.fit_strategy not in FIT_STRATEGIES:
            raise ValueError(f'unknown fit_strategy {self.fit_strategy!r}: expected one of '
                             f'{", ".join(FIT_STRATEGIES)}')
        if self.method not in METHOD_CHOICES:
            raise ValueError(f'unknown method {self.method!r}: expected '
                             f'{" or ".join(METHOD_CHOICES)}')
        if self.model not in MODEL_CHOICES:
            raise ValueError(f'unknown model {self.model!r}: expected '
                             f'{" or ".join(MODEL_CHOICES)}')
        if self.initial_state not in ('estimate', 'zero'):
            raise ValueError(f'unknown initial_state {self.initial_state!r}: expected '
                             'estimate or zero')
        if self.output not in OUTPUT_CHOICES:
            raise ValueError(f'unknown output {self.output!r}: expected one of '
                             f'{", ".join(OUTPUT_CHOICES)}')
        options = parse_engine_options(self.engine_options)
        rate = float(self.rate_hz)
        try:
            vehicle = load_vehicle(str(self.vehicle).strip() or None).parameters
        except VehicleFileError as exc:
            raise ValueError(f'vehicle: {exc}') from None
        speed = float(self.speed)
        if not (math.isfinite(speed) and speed >= 0.0):
            raise ValueError(f'speed must be a positive speed in m/s, or 0 for the vehicle\'s '
                             f'default ({vehicle.V_x:g} m/s), got {speed:g}')
        if speed > 0.0:
            vehicle = vehicle.replace(V_x=speed)
        text = str(self.sensors).strip()
        sensors = () if text.lower() in ('', 'none') else tuple(
            n.strip() for n in text.split(',') if n.strip())
        unknown = [n for n in sensors if n not in SENSORS]
        if unknown:
            raise ValueError(f'sensors: unknown sensor(s) {", ".join(unknown)} (known: '
                             f'{", ".join(SENSORS)}, or none)')
        try:
            observer = ObserverSettings(
                lateral_error_std=float(self.lateral_error_std),
                yaw_rate_std=float(self.yaw_rate_std),
                heading_error_std=float(self.heading_error_std),
                lateral_acceleration_std=float(self.lateral_acceleration_std))
            settings = FitSettings(method=self.method, model=self.model, output=self.output,
                                   population=int(self.population) or None,
                                   generations=int(self.generations) or None,
                                   seed=int(self.seed), dt=1.0 / rate,
                                   initial_state=self.initial_state, vehicle=vehicle,
                                   min_speed=float(self.min_speed), sensors=sensors,
                                   observer=observer,
                                   disturbances=DisturbancePrior(
                                       moment_std=float(self.yaw_moment_std)),
                                   observer_tuning=str(self.observer_tuning), **options)
        except TypeError as exc:
            raise ValueError(f'engine_options: {exc}') from None
        if window_s < settings.min_duration:
            raise ValueError(f'window_s {window_s:g} s is shorter than the engine\'s '
                             f'min_duration {settings.min_duration:g} s')
        window = WindowConfig(rate_hz=rate, window_s=window_s, hop_s=hop_s,
                              tolerance_s=float(self.tolerance_s),
                              restart_threshold_s=float(self.restart_threshold_s),
                              max_interpolate_s=float(self.max_interpolate_s))
        min_vaf = float(self.min_vaf)
        drop = float(self.refit_vaf_drop)
        ratio = float(self.refit_residual_ratio)
        if not 0.0 <= min_vaf <= 100.0:
            raise ValueError(f'min_vaf must be in [0, 100] %, got {min_vaf:g}')
        if not drop >= 0.0:
            raise ValueError(f'refit_vaf_drop must not be negative, got {drop:g}')
        if not ratio >= 0.0:
            raise ValueError(f'refit_residual_ratio must not be negative, got {ratio:g}')
        timeout = float(self.topic_timeout_s)
        if not (math.isfinite(timeout) and timeout > 0):
            raise ValueError(f'topic_timeout_s must be positive, got {timeout:g}')
        strategy = self.fit_strategy
        if strategy == 'auto':
            strategy = 'global' if settings.method == 'closed-loop' else 'warm_start'
        try:
            accumulator = AccumulatorConfig(forgetting_s=float(self.forgetting_s),
                                            alpha=float(self.change_alpha),
                                            consecutive=int(self.change_consecutive),
                                            block_s=float(self.block_s),
                                            max_relative_std=float(settings.max_relative_std),
                                            change_test=str(self.change_test),
                                            score_tail_s=float(self.score_tail_s),
                                            score_alpha=float(self.score_alpha),
                                            score_consecutive=int(self.score_consecutive),
                                            score_inflation=float(self.score_inflation),
                                            score_min_pool_s=float(self.score_min_pool_s))
        except ValueError as exc:
            raise ValueError(f'accumulation: {exc}') from None
        return window, settings, strategy == 'warm_start', accumulator

    def policy(self) -> FitPolicy:
        """Return a new :class:`FitPolicy` with these settings."""
        return FitPolicy(self.min_vaf, self.refit_vaf_drop, self.refit_residual_ratio,
                         self.warm_start)

    def structure(self) -> Tuple[str, str, str, str, str]:
        """Return ``(method, model, output, initial_state, vehicle)`` (a change: a global fit)."""
        s = self.fit_settings
        return s.method, s.model, s.output, s.initial_state, s.vehicle.label


@dataclasses.dataclass(frozen=True)
class GroundTruth:
    """A ground-truth profile in force from ``since_ns`` on (only for the error report).

    Attributes
    ----------
    since_ns : int
        Stamp [ns] from which this driver drives (``DriverProfile.window_start``).
    model : str
    parameters : dict
        Parameter name -> value (SI); empty: nothing to compare with.
    combinations : dict
        Combination name (``G*K_p``, ...) -> value (SI).
    """

    since_ns: int
    model: str
    parameters: Dict[str, float]
    combinations: Dict[str, float] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class ProfileRecord:
    """A published profile: the fields of ``steer_msgs/DriverProfile`` as plain values.

    Attributes
    ----------
    model, method : str
    parameter_names : tuple of str
    values, standard_errors : tuple of float
        SI units of each parameter; standard errors one sigma, NaN where
        unidentifiable.
    unidentifiable : tuple of bool
    combination_names : tuple of str
    combination_values, combination_standard_errors : tuple of float
    vaf_torque, vaf_wheel_angle : float
        VAF [%] of the identified output(s); NaN for an output not identified.
    vaf_closed_loop_torque, vaf_closed_loop_wheel_angle, vaf_closed_loop_lateral_error : float
        Closed-loop method: VAF [%] of the fitted driver in closed loop (NaN otherwise).
    std_inflation : float
    window_start_ns, window_end_ns : int
        Stamps [ns] of the window's first and last sample.
    sample_count : int
    excitation_ok : bool
    fit_wall_time : float
        The engine's wall time of the fit [s].
    fit_kind : {'global', 'warm_start'}
    identified_output : {'torque', 'wheel_angle', 'both'}
    quantities : dict
        :func:`identifiable_quantities` of the fit.
    errors : dict
        Relative errors against the ground truth by quantity (empty without one).
    truth_changed_in_window : bool
    global_reason : str
        Why a global fit was global ('' for a warm start).
    vehicle : str
        The vehicle's name.
    reference_speed, speed_min, speed_max : float
        Speed of the combinations, slowest and fastest speed of the window [m/s].
    determined : tuple of bool
        Per parameter: the window determines it (:meth:`FitResult.determined`).
    sensors : tuple of str
        What the observer measured.
    excluded_samples : int
        Samples slower than the minimum speed, left out.
    kind : {'window', 'accumulated'}
        One window's own fit, or the pool of the current driver's windows
        (:mod:`steer_estimator.accumulate`; then ``window_start_ns`` is the
        stint's start and ``window_end_ns`` the newest pooled window's end).
    since_s : float
        Seconds of the current driver's data behind the profile (a window's
        length for ``window``).
    stint_start_ns : int
        Where the current driver's stint began [ns] (``accumulated``; a
        window's own start for ``window``).
    change : bool
        A driver change was announced: ``window``: at this window;
        ``accumulated``: since the previous accumulated record (the first
        record of the new driver's stint; at the hop of the change itself the
        pool is empty and there is no accumulated record).
    statistic, statistic_threshold : float
        The change test's chi-square of this hop's window against the pool
        and its threshold (NaN when not tested).
    statistic_dof : int
        Its degrees of freedom (0 when not tested).
    windows_pooled : int
        Windows in the pool (``accumulated``; else 1).
    stamp_ns : int
        The profile's time [ns] (``DriverProfile.header.stamp``): the end of
        the window of the hop that made the record (``window``: equals
        ``window_end_ns``; ``accumulated``: at or after it); 0: ``window_end_ns``.
    """

    model: str
    method: str
    parameter_names: Tuple[str, ...]
    values: Tuple[float, ...]
    standard_errors: Tuple[float, ...]
    unidentifiable: Tuple[bool, ...]
    combination_names: Tuple[str, ...]
    combination_values: Tuple[float, ...]
    combination_standard_errors: Tuple[float, ...]
    vaf_torque: float
    vaf_wheel_angle: float
    vaf_closed_loop_torque: float
    vaf_closed_loop_wheel_angle: float
    vaf_closed_loop_lateral_error: float
    std_inflation: float
    window_start_ns: int
    window_end_ns: int
    sample_count: int
    excitation_ok: bool
    fit_wall_time: float
    fit_kind: str
    identified_output: str
    quantities: Dict[str, Tuple[float, Optional[float], bool]]
    errors: Dict[str, float]
    truth_changed_in_window: bool
    global_reason: str
    vehicle: str = ''
    reference_speed: float = 0.0
    speed_min: float = 0.0
    speed_max: float = 0.0
    determined: Tuple[bool, ...] = ()
    sensors: Tuple[str, ...] = ()
    excluded_samples: int = 0
    kind: str = 'window'
    since_s: float = math.nan
    stint_start_ns: int = 0
    change: bool = False
    statistic: float = math.nan
    statistic_threshold: float = math.nan
    statistic_dof: int = 0
    windows_pooled: int = 1
    stamp_ns: int = 0

    @property
    def stamp(self) -> int:
        """The profile's time [ns]: :attr:`stamp_ns`, else :attr:`window_end_ns`."""
        return int(self.stamp_ns) if self.stamp_ns else int(self.window_end_ns)

    @classmethod
    def from_result(cls, result: FitResult, window: Window, global_reason: str = '',
                    errors: Optional[Dict[str, float]] = None,
                    truth_changed: bool = False) -> 'ProfileRecord':
        """Make the record of an accepted fit of ``window``."""
        report = result.identifiability
        identified = 'torque' if result.method == 'closed-loop' else result.output
        fitted = {'torque': ('torque',), 'wheel_angle': ('wheel_angle',),
                  'both': ('torque', 'wheel_angle')}[identified]
        closed_loop = result.vaf_closed_loop or {}
        names = tuple(result.parameter_names)
        determined = result.determined()
        return cls(
            model=result.model, method=result.method, parameter_names=names,
            values=tuple(float(result.parameters[n]) for n in names),
            standard_errors=tuple(_nan_if_none(result.std.get(n)) for n in names),
            unidentifiable=tuple(bool(report.unidentifiable.get(n, False)) for n in names),
            combination_names=tuple(c['name'] for c in result.combinations),
            combination_values=tuple(float(c['value']) for c in result.combinations),
            combination_standard_errors=tuple(_nan_if_none(c['std'])
                                              for c in result.combinations),
            vaf_torque=float(result.vaf['torque']) if 'torque' in fitted else math.nan,
            vaf_wheel_angle=(float(result.vaf['wheel_angle']) if 'wheel_angle' in fitted
                             else math.nan),
            vaf_closed_loop_torque=_nan_if_none(closed_loop.get('torque')),
            vaf_closed_loop_wheel_angle=_nan_if_none(closed_loop.get('wheel_angle')),
            vaf_closed_loop_lateral_error=_nan_if_none(closed_loop.get('lateral_error')),
            std_inflation=float(result.std_inflation),
            window_start_ns=int(window.start_ns), window_end_ns=int(window.end_ns),
            sample_count=int(window.sample_count), excitation_ok=True,
            fit_wall_time=float(result.wall_time), fit_kind=result.kind,
            identified_output=identified, quantities=identifiable_quantities(result),
            errors=dict(errors or {}), truth_changed_in_window=bool(truth_changed),
            global_reason=global_reason if result.kind == 'global' else '',
            vehicle=str(result.vehicle),
            reference_speed=float(result.reference_speed or 0.0),
            speed_min=float((result.speed_range or (result.reference_speed or 0.0,) * 2)[0]),
            speed_max=float((result.speed_range or (result.reference_speed or 0.0,) * 2)[1]),
            determined=tuple(bool(determined[n]) for n in names),
            sensors=tuple(result.sensors), excluded_samples=int(result.excluded_samples),
            since_s=float(window.sample_count * result.dt),
            stint_start_ns=int(window.start_ns), stamp_ns=int(window.end_ns))

    def tested(self, hop: Optional[HopUpdate]) -> 'ProfileRecord':
        """Return this window record with the change test of ``hop`` (unchanged for ``None``)."""
        if hop is None:
            return self
        return dataclasses.replace(
            self, change=bool(hop.change), statistic=float(hop.statistic),
            statistic_threshold=float(hop.threshold), statistic_dof=int(hop.dof))

    def accumulated(self, hop: HopUpdate, errors: Optional[Dict[str, float]] = None,
                    rate_hz: float = 100.0) -> 'ProfileRecord':
        """Return this record with the pooled profile of ``hop`` in place of the window's.

        Full model: the combinations, K_t, T_I, T_L and tau_p are the pool's;
        K_r is this window's (it is not identifiable, only a reference) and
        K_p, K_c follow from the pooled combinations with ``G = K_r V + K_t``
        so that the parameters reproduce them.  Simplified model: every
        parameter is the pool's.

        A quantity no pooled window informs (the pool's value is ``nan``:
        e.g. a delay near the engine's floor in every window so far) keeps
        this record's value and standard error and is flagged not
        determined: a consumer gets a profile it can steer with, not a
        ``nan`` that makes it keep the previous driver's (soak run 10).
        """
        pool = hop.profile
        values = dict(zip(self.parameter_names, self.values))
        stds = dict(zip(self.parameter_names, self.standard_errors))
        determined = dict(zip(self.parameter_names, self.determined))
        for name in pool.names:
            if name not in values:
                continue
            if math.isnan(pool.values[name]):
                determined[name] = False
            else:
                values[name] = pool.values[name]
                stds[name] = pool.std[name]
        combination_values = list(self.combination_values)
        combination_stds = list(self.combination_standard_errors)
        for i, name in enumerate(self.combination_names):
            if not math.isnan(pool.values.get(name, math.nan)):
                combination_values[i] = pool.values[name]
                combination_stds[i] = pool.std.get(name, math.nan)
        if self.model == 'full' and 'K_r' in values and self.reference_speed:
            gain = values['K_r'] * self.reference_speed + values['K_t']
            for name, combination in (('K_p', 'G*K_p'), ('K_c', 'G*K_c')):
                if math.isnan(pool.values.get(combination, math.nan)):
                    determined[name] = False
                else:
                    values[name] = pool.values[combination] / gain
        quantities = {name: (pool.values[name], None if math.isnan(pool.std[name])
                             else pool.std[name], False)
                      for name in pool.names if not math.isnan(pool.values[name])}
        stint = int(round(pool.stint_start_s * 1e9))
        return dataclasses.replace(
            self, values=tuple(values[n] for n in self.parameter_names),
            standard_errors=tuple(stds[n] for n in self.parameter_names),
            determined=tuple(bool(determined[n]) for n in self.parameter_names),
            combination_values=tuple(combination_values),
            combination_standard_errors=tuple(combination_stds),
            quantities=quantities, errors=dict(errors or {}),
            window_start_ns=stint, window_end_ns=int(round(pool.end_s * 1e9)),
            sample_count=int(round(pool.data_s * rate_hz)) + pool.windows,
            kind='accumulated', since_s=float(pool.data_s), stint_start_ns=stint,
            change=bool(hop.change), statistic=float(hop.statistic),
            statistic_threshold=float(hop.threshold), statistic_dof=int(hop.dof),
            windows_pooled=int(pool.windows), truth_changed_in_window=False)


@dataclasses.dataclass(frozen=True)
class FitOutcome:
    """What became of one window.

    Attributes
    ----------
    accepted : bool
        A profile was published.
    kind : str
        Kind of the last fit of the window (``'global'``, ``'warm_start'``).
    window_start_ns, window_end_ns : int
        Stamps [ns] of the window.
    wall_time : float
        Wall time of the window's fit(s) [s].
    message : str
        The status message: what was published, or why the window was
        rejected (``'fit failed: ...'`` when the fit raised).
    profile : ProfileRecord or None
        The window's own profile when it was accepted (what is published
        without accumulation).
    error : str
        ``'Type: message'`` of an exception raised by the fit ('' otherwise).
    accumulated : ProfileRecord or None
        With :attr:`OnlineConfig.accumulate`: the pooled profile published at
        this hop (``None`` while nothing is pooled for the current driver).
    hop : HopUpdate or None
        With accumulation: what the window did to the pool (the change test).
    result : FitResult or None
        The window's (last) fit, accepted or not.
    """

    accepted: bool
    kind: str
    window_start_ns: int
    window_end_ns: int
    wall_time: float
    message: str
    profile: Optional[ProfileRecord] = None
    error: str = ''
    accumulated: Optional[ProfileRecord] = None
    hop: Optional[HopUpdate] = dataclasses.field(default=None, repr=False)
    result: Optional[FitResult] = dataclasses.field(default=None, repr=False)


@dataclasses.dataclass(frozen=True)
class StatusSnapshot:
    """The estimator's state (``steer_msgs/EstimatorStatus``).

    Attributes
    ----------
    state : str
        One of :data:`STATES`.
    message : str
    buffered_samples : int
        Complete rows in the buffer.
    window_fill : float
        0 .. 1.
    fits_done, fits_rejected : int
    """

    state: str
    message: str
    buffered_samples: int
    window_fill: float
    fits_done: int
    fits_rejected: int


@dataclasses.dataclass(frozen=True)
class DiagnosticReport:
    """One diagnostic status: ``name`` ('input' or 'fit'), level, message, key/values.

    Attributes
    ----------
    name : str
    level : int
        :data:`OK`, :data:`WARN` or :data:`ERROR`.
    message : str
    values : dict
        Key -> value, both strings (the ``KeyValue`` pairs).
    """

    name: str
    level: int
    message: str
    values: Dict[str, str]


@dataclasses.dataclass
class _FitRecord:
    """The last fit, for the diagnostics."""

    kind: str = ''
    accepted: bool = False
    message: str = ''
    wall_time: float = 0.0
    vaf_torque: float = math.nan
    vaf_wheel_angle: float = math.nan
    window_start_ns: int = 0
    window_end_ns: int = 0
    errors: Dict[str, float] = dataclasses.field(default_factory=dict)
    truth_changed_in_window: bool = False
    sensors: Tuple[str, ...] = ()
    speed: str = ''
    excluded_samples: int = 0
    input_noise: str = ''


def _input_noise_text(result: Optional[FitResult]) -> str:
    """Say the sensor noise a fit found and smoothed (``last_fit_input_noise``)."""
    found = {n: s for n, s in ((result.input_noise or {}) if result is not None else {}).items()
             if s > 0.0}
    units = {'curvature': '1/m', 'wheel_angle': 'rad', 'speed': 'm/s'}
    return ', '.join(f'{n} {s:.2g} {units.get(n, "")}'.rstrip() for n, s in found.items()) \
        or 'none measured'


def _speed_text(result: FitResult) -> str:
    """Say the speed of a fit in a few words (the diagnostics' ``last_fit_speed``)."""
    low, high = result.speed_range or ((result.reference_speed,) * 2)
    if low is None:
        return 'unknown'
    return f'{low:.3g} m/s' if low == high else f'{low:.3g} to {high:.3g} m/s'


def _nan_if_none(value) -> float:
    return math.nan if value is None else float(value)


def _seconds(nanoseconds: int) -> str:
    return f'{nanoseconds * 1e-9:.2f}'


class OnlineEstimator:
    """The online estimator of the module docstring (thread-safe).

    Parameters
    ----------
    config : OnlineConfig, optional
    fit_function : callable, optional
        The engine, ``fit(table, settings, initial=, progress=, hint=)``
        (default :func:`steer_estimator.estimation.fit`); replaceable for tests
        and fault injection.
    clock : callable, optional
        Wall clock [s] of the arrival times and the diagnostics (topic
        timeouts, rates); default :func:`time.monotonic`.
    logger : object, optional
        With ``info``, ``warning`` and ``error`` methods (a :mod:`logging`
        logger, an rclpy logger); default ``logging.getLogger(__name__)``.
    on_state : callable, optional
        Called with a :class:`StatusSnapshot` on every state change.
    on_profile : callable, optional
        Called with every published :class:`ProfileRecord` (before the state
        change to ``published``): each accepted window's own record without
        :attr:`OnlineConfig.accumulate`; with it, the accumulated record of
        every hop that has one (also after a refused window), never a window's.
    on_window_profile : callable, optional
        Called with the own record (kind ``window``, with this hop's change
        test) of every accepted window, whatever :attr:`OnlineConfig.accumulate`
        says (the node's ``driver_profile/window``); refused windows have none.

    Notes
    -----
    The callbacks run in the thread that fits (the worker thread after
    :meth:`start`); an exception in one is logged, never propagated.
    """

    def __init__(self, config: Optional[OnlineConfig] = None, *,
                 fit_function: Optional[Callable] = None,
                 clock: Callable[[], float] = time.monotonic, logger=None,
                 on_state: Optional[Callable[[StatusSnapshot], None]] = None,
                 on_profile: Optional[Callable[[ProfileRecord], None]] = None,
                 on_window_profile: Optional[Callable[[ProfileRecord], None]] = None):
        self._config = config if config is not None else OnlineConfig()
        self._fit = fit_function if fit_function is not None else fit
        self._clock = clock
        self._log = logger if logger is not None else logging.getLogger(__name__)
        self._on_state = on_state
        self._on_profile = on_profile
        self._on_window_profile = on_window_profile
        self._lock = threading.RLock()        # window, policy, settings, counters, pool
        self.accumulator: Optional[Accumulator] = (
            Accumulator(self._config.accumulator_config) if self._config.accumulate else None)
        self._last_accumulated: Optional[ProfileRecord] = None
        self._block_tables: List = []            # the current block's windows (tables)
        self._score_reference = None              # the last pooled window's table (score test)
        # (reference, pool point, settings) -> the pool's noise model: the same until a
        # window is pooled, so the hops in between do not refit it
        self._score_noise: Optional[tuple] = None
        self._block_result: Optional[FitResult] = None    # the current block's last fit
        # a driver change announced, not yet carried by an accumulated record
        self._change_pending = False
        self.window = SignalWindow(self._config.window_config)
        self.settings = self._config.fit_settings
        self.policy = self._config.policy()
        self._counts = {name: 0 for name in ('fits_done', 'fits_rejected', 'fit_errors',
                                             'published', 'global_fits', 'warm_start_fits',
                                             'global_refits', 'callback_errors',
                                             'basin_replaced', 'profile_widened',
                                             'block_fits')}
        # wall time [s] of giving the windows to the pool (block fits included): total, max
        self._pool_wall = [0.0, 0.0]
        self._last_error = ''
        self._last = _FitRecord()
        self._state = 'waiting'
        self._state_message = ''
        self._epoch_seen = 0
        self._truths: List[GroundTruth] = []
        self._diag_wall = clock()
        self._diag_received = {name: 0 for name in ALL_SIGNALS}
        self._diag_counts: Dict[str, int] = {}
        self._restarts_seen = 0
        self._jumps_seen = 0
        self.window.note_start(self._diag_wall)
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._idle = threading.Event()
        self._idle.set()
        self._worker: Optional[threading.Thread] = None

    # ------------------------------------------------------------------ configuration
    @property
    def config(self) -> OnlineConfig:
        """The configuration in force."""
        return self._config

    def reconfigure(self, config: OnlineConfig) -> None:
        """Apply a (validated) configuration from the next fit on.

        The buffered samples are kept (:meth:`SignalWindow.reconfigure`); a
        change of method, model, output or initial state makes the next fit
        global.
        """
        with self._lock:
            old = self._config
            if config.window_config != self.window.config:
                self.window.reconfigure(config.window_config)
            self.settings = config.fit_settings
            self.policy.min_vaf = float(config.min_vaf)
            self.policy.refit_vaf_drop = float(config.refit_vaf_drop)
            self.policy.refit_residual_ratio = float(config.refit_residual_ratio)
            self.policy.warm_start = config.warm_start
            if config.structure() != old.structure():
                self.policy.reset('method/model/output/initial_state/vehicle changed to '
                                  + '/'.join(config.structure()))
            if not config.accumulate:
                self.accumulator = None
                self._change_pending = False
            elif (self.accumulator is None or config.structure() != old.structure()
                  or config.accumulator_config != old.accumulator_config):
                self.accumulator = Accumulator(config.accumulator_config)
                self._last_accumulated = None
                self._change_pending = False
            self._config = config
        self._wake.set()

    # ------------------------------------------------------------------ intake
    def add_sample(self, signal: str, stamp_ns: int, value: float) -> str:
        """Take one sample; return its :class:`~steer_estimator.window.Outcome`.

        Parameters
        ----------
        signal : str
            One of :data:`~steer_estimator.window.SIGNALS`.
        stamp_ns : int
            Sample time [ns] (``header.stamp``).
        value : float
            SI value of the signal.
        """
        with self._lock:
            outcome = self.window.add(signal, stamp_ns, value, arrival=self._clock())
        if outcome == Outcome.RESTART:
            self._log.warning(f'{ALL_SIGNAL_TOPICS.get(signal, signal)}: time went backwards '
                              f'to '
                              f'{int(stamp_ns) * 1e-9:.3f} s (source restarted?): buffer '
                              'reset, the next fit is global')
        elif outcome == Outcome.JUMP:
            self._log.warning(f'{ALL_SIGNAL_TOPICS.get(signal, signal)}: time jumped forward to '
                              f'{int(stamp_ns) * 1e-9:.3f} s, beyond the buffer (clock '
                              'switched? source paused?): buffer reset, the next fit is global')
        if outcome in Outcome.KEPT:
            self._wake.set()
        return outcome

    def add_truth(self, truth: GroundTruth) -> None:
        """Take a ground-truth profile (the last :data:`TRUTH_HISTORY` are kept)."""
        with self._lock:
            self._truths.append(truth)
            self._truths.sort(key=lambda t: t.since_ns)
            del self._truths[:-TRUTH_HISTORY]

    # ------------------------------------------------------------------ fitting
    def start(self) -> None:
        """Start the worker thread that fits every due window (one at a time)."""
        if self._worker is None:
            self._stop.clear()
            self._worker = threading.Thread(target=self._work, name='estimator-fit',
                                            daemon=True)
            self._worker.start()

    def stop(self, timeout: float = 30.0) -> None:
        """Stop the worker; a running GA is cancelled at its next generation [timeout s]."""
        self._stop.set()
        self._wake.set()
        worker = self._worker
        if worker is not None and worker.is_alive() and worker is not threading.current_thread():
            worker.join(timeout=timeout)

    def wake(self) -> None:
        """Make the worker look for a due window now."""
        self._wake.set()

    def _work(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(WORKER_POLL)
            self._wake.clear()
            if self._stop.is_set():
                break
            try:
                if self.run_due_fit() is not None:
                    self._wake.set()    # look for the next due window at once
            except Exception as exc:  # noqa: B902 -- the worker must survive anything
                self._log.error(f'estimator worker: {type(exc).__name__}: {exc}\n'
                                f'{traceback.format_exc()}')

    def run_due_fit(self) -> Optional[FitOutcome]:
        """Fit the newest due window now (in the calling thread).

        Returns
        -------
        FitOutcome or None
            ``None`` when no window is due (or the estimator is stopping).
            Never raises for a failing fit: the failure is the outcome.
        """
        with self._lock:
            window = self.window.next_window()
            settings = self.settings
            if window is None:
                return None
            self._idle.clear()
            if window.epoch != self._epoch_seen:
                self._epoch_seen = window.epoch
                self.policy.reset('the source restarted (its time went back or jumped)')
                if self.accumulator is not None:
                    self.accumulator.reset()
                    self._last_accumulated = None
                    self._score_reference = None
        try:
            return self._fit_window(window, settings)
        finally:
            self._idle.set()

    def _progress(self, generation, generations, best_cost) -> None:
        if self._stop.is_set():
            raise _Cancelled()

    def _fit_window(self, window: Window, settings: FitSettings) -> Optional[FitOutcome]:
        self._set_state('fitting', f'window {window.start_ns * 1e-9:.2f} .. '
                                   f'{window.end_ns * 1e-9:.2f} s')
        with self._lock:
            kind, initial, hint = self.policy.plan()
            global_reason = self.policy.reason_global
        result = None
        wall = time.perf_counter()
        try:
            result = self._fit(window.table, settings, initial=initial, progress=self._progress,
                               hint=hint)
            self._count_fit(result)
            with self._lock:
                refit = self.policy.refit_reason(result)
            if refit is not None:
                with self._lock:
                    self._counts['global_refits'] += 1
                self._log.info(f'{refit}: global refit of the same window (driver change?)')
                global_reason = refit
                result = self._fit(window.table, settings, progress=self._progress)
                self._count_fit(result)
            with self._lock:
                reason = self.policy.judge(result)
                if reason is None:
                    self.policy.accepted(result)
                else:
                    self.policy.rejected(result)
            if reason is None:
                return self._publish(window, result, time.perf_counter() - wall, global_reason)
            return self._reject(window, result, reason, time.perf_counter() - wall)
        except _Cancelled:
            return None
        except ExcitationError as exc:
            return self._reject(window, result, f'insufficient excitation: {exc}',
                                time.perf_counter() - wall)
        except InputDataError as exc:
            return self._reject(window, result, f'window refused by the engine: {exc}',
                                time.perf_counter() - wall)
        except Exception as exc:  # noqa: B902 -- any failure of a fit must not stop the node
            return self._failed(window, kind, exc, time.perf_counter() - wall)

    def _count_fit(self, result: FitResult) -> None:
        with self._lock:
            self._counts['global_fits' if result.kind == 'global' else 'warm_start_fits'] += 1
            basin = getattr(result, 'basin_check', None)
            if basin is not None and basin['replaced']:
                self._counts['basin_replaced'] += 1
            if basin is not None and basin.get('profile') and basin['profile']['widened']:
                self._counts['profile_widened'] += 1

    def _truth_for(self, window: Window) -> Tuple[Optional[GroundTruth], bool]:
        """Return the truth in force at the window's end and whether it changed inside it."""
        truth = None
        changed = False
        with self._lock:
            for candidate in self._truths:
                if candidate.since_ns <= window.end_ns:
                    truth = candidate
                    changed = candidate.since_ns > window.start_ns
        return truth, changed

    def _errors(self, result: FitResult, window: Window,
                quantities: Optional[dict] = None) -> Tuple[Dict[str, float], bool]:
        truth, changed = self._truth_for(window)
        if truth is None or not truth.parameters:
            return {}, changed
        known = dict(truth.parameters)
        known.update(truth.combinations)
        if truth.model == 'full' and result.reference_speed and \
                all(n in truth.parameters for n in ('K_p', 'K_c', 'K_r', 'K_t')):
            # the truth's combinations at the speed of the estimate's (the window's mean
            # when the speed changes)
            known.update(identifiable_combinations(truth.parameters, result.reference_speed))
        if quantities is None:
            quantities = identifiable_quantities(result)
        estimate = {name: value for name, (value, _, _) in quantities.items()
                    if name in known}
        if result.model == 'simplified' and truth.model != 'simplified':
            estimate = {k: v for k, v in estimate.items() if k in ('T_I', 'T_L', 'tau_p')}
        errors = relative_error(estimate, {k: known[k] for k in estimate})
        return {k: float(v) for k, v in errors.items()}, changed

    def _publish(self, window: Window, result: FitResult, wall: float,
                 global_reason: str) -> FitOutcome:
        errors, changed = self._errors(result, window)
        record = ProfileRecord.from_result(result, window, global_reason, errors, changed)
        hop, pooled = self._accumulate(window, result, None, record)
        record = record.tested(hop)
        message = (f'{result.kind} fit of {window.start_ns * 1e-9:.2f}..'
                   f'{window.end_ns * 1e-9:.2f} s published')
        if hop is not None:
            message = f'{message}; {self._pool_text(hop, pooled, window)}'
        with self._lock:
            self._counts['fits_done'] += 1
            if hop is None or pooled is not None:     # a profile on on_profile
                self._counts['published'] += 1
            self._last_error = ''
            self._last = _FitRecord(result.kind, True, 'published', wall,
                                    float(result.vaf['torque']),
                                    _nan_if_none(result.vaf['wheel_angle']), window.start_ns,
                                    window.end_ns, errors, changed, tuple(result.sensors),
                                    _speed_text(result), int(result.excluded_samples),
                                    _input_noise_text(result))
        if hop is None:                 # no accumulation: the window's own profile
            self._call(self._on_profile, record)
        elif pooled is not None:
            self._call(self._on_profile, pooled)
        self._call(self._on_window_profile, record)
        quantities = ', '.join(
            f'{name}={value:.4g}' + (f' ({errors[name] * 100:+.1f} %)' if name in errors else '')
            for name, (value, _, _) in record.quantities.items())
        why = f' [{record.global_reason}]' if record.global_reason else ''
        if errors and changed:
            quantities += ' (the driver changed inside the window: errors against the new one)'
        self._log.info(f'profile {_seconds(window.start_ns)}..{_seconds(window.end_ns)} s: '
                       f'{result.kind}{why} in {wall:.2f} s, {vaf_summary(result)}: '
                       f'{quantities}')
        self._set_state('published', message)
        return FitOutcome(True, result.kind, window.start_ns, window.end_ns, wall, message,
                          record, accumulated=pooled, hop=hop, result=result)

    def _accumulate(self, window: Window, result: Optional[FitResult], reason: Optional[str],
                    record: Optional[ProfileRecord] = None
                    ) -> Tuple[Optional[HopUpdate], Optional[ProfileRecord]]:
        """Give the window to the pool; return the hop and the accumulated record to publish.

        ``record``: the window's own record (made from ``result`` when
        ``None``; without a result, the last accumulated record is the base).
        """
        if self.accumulator is None:
            return None, None
        started = time.perf_counter()
        try:
            return self._pool(window, result, reason, record)
        finally:
            wall = time.perf_counter() - started
            with self._lock:
                self._pool_wall[0] += wall
                self._pool_wall[1] = max(self._pool_wall[1], wall)

    def _pool(self, window: Window, result: Optional[FitResult], reason: Optional[str],
              record: Optional[ProfileRecord]
              ) -> Tuple[HopUpdate, Optional[ProfileRecord]]:
        """Do :meth:`_accumulate`'s work (the accumulator is on)."""
        score = self._pool_score(window)
        with self._lock:
            hop = self.accumulator.add(result, window.start_ns * 1e-9, window.end_ns * 1e-9,
                                       reason, score=score)
            if hop.pooled:
                self._score_reference = window.table
            elif hop.profile is None:
                self._score_reference = None
        hop = self._refit_block(window, hop)
        if hop.change:
            with self._lock:
                self._change_pending = True
            self._log.warning(self._change_text(hop, window, reason))
        if hop.profile is None:
            with self._lock:
                self._last_accumulated = None
            return hop, None
        base = record
        if base is None and result is not None:
            base = ProfileRecord.from_result(result, window)
        if base is None:
            base = self._last_accumulated
        if base is None:
            return hop, None
        pooled = base.accumulated(hop, rate_hz=self._config.rate_hz)
        if result is not None:
            errors, _ = self._errors(result, window, pooled.quantities)
            pooled = dataclasses.replace(pooled, errors=errors)
        with self._lock:
            # the first record after a change says so (at the change the pool is empty)
            pooled = dataclasses.replace(pooled, stamp_ns=int(window.end_ns),
                                         change=pooled.change or self._change_pending)
            self._change_pending = False
            self._last_accumulated = pooled
        return hop, pooled

    def _pool_score(self, window: Window):
        """Return the score of the window's newest data at the pool (``change_test='score'``).

        At :meth:`~steer_estimator.accumulate.Accumulator.score_point`, the
        residual whitened by the pool's noise model (the AR polynomial of the
        last pooled window's residual there; one more evaluation of that
        window's samples, which are kept).  ``None`` when the score test is
        off, the pool has no point yet, the method is not closed-loop, or the
        model is not finite there (the window is then not tested).
        """
        accumulator = self.accumulator
        if accumulator.config.change_test != 'score':
            return None
        with self._lock:
            point = accumulator.score_point() if accumulator.score_speaks else None
            settings = self.settings
            reference = self._score_reference
        if point is None or reference is None or settings.method != 'closed-loop':
            return None
        tail = float(accumulator.config.score_tail_s)
        try:
            # the pool's noise model: the AR polynomial of the last pooled window's residual
            # at the pool's point; the new data are whitened by it, not by their own
            cached = self._score_noise
            if (cached is not None and cached[0] is reference and cached[1] == point[0]
                    and cached[2] is settings):
                noise = cached[3]
            else:
                noise = pool_score(reference, settings, point[0], (None,))[0].noise
                self._score_noise = (reference, dict(point[0]), settings, noise)
            return pool_score(window.table, settings, point[0], (tail or None,), noise=noise)[0]
        except Exception as exc:  # noqa: B902 -- a failed score leaves the window untested
            self._log.warning(f'score test of {_seconds(window.start_ns)}..'
                              f'{_seconds(window.end_ns)} s failed ({type(exc).__name__}: '
                              f'{exc}); the window is not tested')
            return None

    def _refit_block(self, window: Window, hop: HopUpdate) -> HopUpdate:
        """Keep the current block's samples; fit them as one window when the pool asks.

        With :attr:`OnlineConfig.block_s` the pooled windows of a block are
        kept (their tables, at most ``block_s`` of samples) and, once the
        block holds two or more, fitted together (global, the block's last
        fit as one more start); the pool lets that fit stand for the block's
        windows (:meth:`~steer_estimator.accumulate.Accumulator.add_block`).
        Returns the hop with the pool's profile after it.
        """
        accumulator = self.accumulator
        if not accumulator.config.blocks:
            return hop
        with self._lock:
            if hop.pooled:
                span_start = accumulator.block_start_s
                if self._block_tables and abs(window.start_ns * 1e-9 - span_start) > 1e-6:
                    self._block_tables.append(window.table)
                else:                       # the window began a new block
                    self._block_tables = [window.table]
                    self._block_result = None
            elif accumulator.profile is None:
                self._block_tables, self._block_result = [], None
            span = accumulator.block_due()
            tables = list(self._block_tables)
            settings = self.settings
            hint = self._block_result
        if span is None or len(tables) < 2:
            return hop
        table = _concatenate(tables)
        try:
            result = self._fit(table, settings, progress=self._progress, hint=hint)
        except _Cancelled:
            raise
        except Exception as exc:  # noqa: B902 -- a failed block fit keeps the windows' pool
            self._log.warning(f'block fit {span[0]:.2f}..{span[1]:.2f} s failed '
                              f'({type(exc).__name__}: {exc}); the block keeps its windows')
            return hop
        with self._lock:
            self._counts['block_fits'] += 1
            reason = self.policy.judge(result)
            used = accumulator.add_block(result, float(table.t[0]), float(table.t[-1]), reason)
            if used:
                self._block_result = result
            profile = accumulator.profile
        if not used:
            self._log.info(f'block fit {span[0]:.2f}..{span[1]:.2f} s not used '
                           f'({reason or "not the current block"})')
        return dataclasses.replace(hop, profile=profile)

    def _change_text(self, hop: HopUpdate, window: Window, reason: Optional[str]) -> str:
        """Say that a driver change was detected at ``window`` and why."""
        exceeded = bool(hop.dof) and hop.statistic > hop.threshold
        by_score = hop.test == 'score'
        alpha = self._config.score_alpha if by_score else self._config.change_alpha
        what = 'score chi2' if by_score else 'chi2'
        why = (f'{what} {hop.statistic:.1f} > {hop.threshold:.1f}, {hop.dof} dof, alpha '
               f'{alpha:g}' if exceeded
               else f'the pooled driver does not explain it: {reason}')
        strong = self._config.accumulator_config.strong
        if exceeded and hop.p_value < strong:
            rule = f'p = {hop.p_value:.1g} < {strong:g}: at once'
        else:
            count = (self._config.score_consecutive if by_score
                     else self._config.change_consecutive)
            rule = f'{count} in a row'
        return (f'driver change detected at {_seconds(window.end_ns)} s: window '
                f'{_seconds(window.start_ns)}..{_seconds(window.end_ns)} s is inconsistent '
                f'with the accumulated profile ({why}; {rule}): {hop.note}')

    @staticmethod
    def _pool_text(hop: HopUpdate, pooled: Optional[ProfileRecord],
                   window: Optional[Window] = None) -> str:
        """Say what the window did to the pool (``pooled``: the record published, if any)."""
        if hop.change:
            when = f' at {_seconds(window.end_ns)} s' if window is not None else ''
            return (f'driver change detected{when}: {hop.note}; no accumulated profile of '
                    f'the new driver yet')
        if pooled is None:
            return f'no accumulated profile yet ({hop.note or "nothing pooled"})'
        test = ('not explained by the pooled driver'
                if hop.exceeded and not hop.statistic > hop.threshold
                else f'chi2 {hop.statistic:.1f}/{hop.threshold:.1f}' if hop.dof
                else 'not tested')
        what = 'pooled' if hop.pooled else hop.note or 'not pooled'
        first = '; the first of a new driver' if pooled.change else ''
        return (f'accumulated profile of {pooled.since_s:.0f} s ({pooled.windows_pooled} '
                f'windows; {test}; this window {what}{first})')

    def _reject(self, window: Window, result: Optional[FitResult], reason: str,
                wall: float) -> FitOutcome:
        with self._lock:
            kind = result.kind if result is not None else self.policy.plan()[0]
            self._counts['fits_done'] += 1
            self._counts['fits_rejected'] += 1
            self._last = _FitRecord(
                kind, False, reason, wall,
                float(result.vaf['torque']) if result is not None else math.nan,
                _nan_if_none(result.vaf['wheel_angle']) if result is not None else math.nan,
                window.start_ns, window.end_ns,
                sensors=tuple(result.sensors) if result is not None else (),
                speed=_speed_text(result) if result is not None else '',
                excluded_samples=int(result.excluded_samples) if result is not None else 0,
                input_noise=_input_noise_text(result))
        self._log.warning(f'window {_seconds(window.start_ns)}..{_seconds(window.end_ns)} s '
                          f'rejected: {reason}')
        hop, pooled = self._accumulate(window, result, reason)
        if pooled is not None:
            # a refused window does not unpublish the accumulated profile
            with self._lock:
                self._counts['published'] += 1
            self._call(self._on_profile, pooled)
            self._set_state('rejected', f'window rejected: {reason}; '
                                        f'{self._pool_text(hop, pooled, window)} published')
        elif hop is not None:
            self._set_state('rejected', f'window rejected: {reason}; '
                                        f'{self._pool_text(hop, pooled, window)}')
        else:
            self._set_state('rejected', reason)
        return FitOutcome(False, kind, window.start_ns, window.end_ns, wall, reason,
                          accumulated=pooled, hop=hop, result=result)

    def _failed(self, window: Window, kind: str, exc: BaseException,
                wall: float) -> FitOutcome:
        error = f'{type(exc).__name__}: {exc}'
        message = f'fit failed: {error}'
        with self._lock:
            self._counts['fit_errors'] += 1
            self._counts['fits_done'] += 1
            self._counts['fits_rejected'] += 1
            self._last_error = error
            self._last = _FitRecord(kind=kind, accepted=False, message=message, wall_time=wall,
                                    window_start_ns=window.start_ns,
                                    window_end_ns=window.end_ns)
        self._log.error(f'fit of window ending {_seconds(window.end_ns)} s failed: '
                        f'{error}\n{traceback.format_exc()}')
        self._set_state('rejected', message)
        return FitOutcome(False, kind, window.start_ns, window.end_ns, wall, message,
                          error=error)

    def _call(self, callback, argument) -> None:
        """Run a listener; its failure is logged and counted, never raised."""
        if callback is None:
            return
        try:
            callback(argument)
        except Exception as exc:  # noqa: B902 -- a listener must not stop the fits
            with self._lock:
                self._counts['callback_errors'] += 1
            self._log.error(f'estimator listener {getattr(callback, "__name__", callback)} '
                            f'failed: {type(exc).__name__}: {exc}')

    # ------------------------------------------------------------------ status, diagnostics
    def _set_state(self, state: str, message: str) -> None:
        with self._lock:
            self._state = state
            self._state_message = message
            snapshot = self.status()
        self._call(self._on_state, snapshot)

    def status(self) -> StatusSnapshot:
        """Return the state now (``waiting`` becomes ``buffering`` once samples arrived)."""
        with self._lock:
            state = self._state
            if state == 'waiting' and any(self.window.stats.received.values()):
                state = 'buffering'
            return StatusSnapshot(state, self._state_message, int(self.window.buffered_steps()),
                                  float(self.window.fill()), int(self._counts['fits_done']),
                                  int(self._counts['fits_rejected']))

    def diagnostics(self, now: Optional[float] = None) -> Tuple[DiagnosticReport, ...]:
        """Return the ``input`` and ``fit`` reports; rates and problems since the last call.

        Parameters
        ----------
        now : float, optional
            Wall time [s] on the estimator's clock (default: the clock now).
        """
        now = self._clock() if now is None else now
        with self._lock:
            return self._input_report(now), self._fit_report()

    def _input_report(self, now: float) -> DiagnosticReport:
        stats = self.window.stats
        config = self.window.config
        elapsed = max(now - self._diag_wall, 1e-9)
        rates = {}
        for name in ALL_SIGNALS:
            rates[name] = (stats.received[name] - self._diag_received[name]) / elapsed
            self._diag_received[name] = stats.received[name]
        self._diag_wall = now
        missing = self.window.missing_signals(now, float(self._config.topic_timeout_s))
        values = {}
        for name in ALL_SIGNALS:
            if name in OPTIONAL_SIGNALS and not stats.received[name]:
                continue            # an optional signal this car does not publish
            values[f'{ALL_SIGNAL_TOPICS[name]} rate_hz'] = f'{rates[name]:.1f}'
            values[f'{ALL_SIGNAL_TOPICS[name]} received'] = str(stats.received[name])
            values[f'{ALL_SIGNAL_TOPICS[name]} nonfinite'] = str(stats.nonfinite[name])
        values['optional_signals'] = ', '.join(
            ALL_SIGNAL_TOPICS[n] for n in OPTIONAL_SIGNALS if stats.received[n]) or 'none'
        values.update({
            'missing_topics': ', '.join(f'{SIGNAL_TOPICS[n]} ({why})'
                                        for n, why in missing.items()) or 'none',
            'buffered_samples': str(self.window.buffered_steps()),
            'window_fill': f'{self.window.fill():.3f}',
            'rejected_nonfinite': str(sum(stats.nonfinite.values())),
            'duplicates': str(stats.duplicates),
            'bursts': str(stats.bursts),
            'out_of_order': str(stats.out_of_order),
            'dropped_late': str(stats.late),
            'dropped_stale': str(stats.stale),
            'evicted_steps': str(stats.evicted),
            'gaps': str(stats.gaps),
            'gap_steps': str(stats.gap_steps),
            'interpolated_values': str(stats.interpolated),
            'restart_resets': str(stats.restarts),
            'forward_jump_resets': str(stats.forward_jumps),
            'rate_hz': f'{config.rate_hz:g}',
        })
        never = [SIGNAL_TOPICS[n] for n, why in missing.items() if why == 'never received']
        if never:
            level, message = ERROR, 'never received: ' + ', '.join(never)
        elif missing:
            level, message = WARN, 'stopped: ' + ', '.join(SIGNAL_TOPICS[n] for n in missing)
        elif not any(stats.received.values()):
            level, message = OK, 'waiting for samples'
        else:
            problems = []
            if stats.restarts > self._restarts_seen:
                problems.append(f'time went backwards: buffer reset '
                                f'({stats.restarts} restart(s))')
                self._restarts_seen = stats.restarts
            if stats.forward_jumps > self._jumps_seen:
                problems.append(f'time jumped forward: buffer reset '
                                f'({stats.forward_jumps} jump(s))')
                self._jumps_seen = stats.forward_jumps
            counts = self._problem_counts()
            for key, label in _PROBLEM_COUNTERS:
                previous = self._diag_counts.get(key, 0)
                if counts[key] > previous:
                    problems.append(f'{counts[key] - previous} {label}')
            self._diag_counts = counts
            level = WARN if problems else OK
            message = ('since the last report: ' + ', '.join(problems) if problems
                       else 'receiving all signals')
        return DiagnosticReport('input', level, message, values)

    def _problem_counts(self) -> Dict[str, int]:
        stats = self.window.stats
        return {'nonfinite': sum(stats.nonfinite.values()), 'duplicates': stats.duplicates,
                'bursts': stats.bursts, 'out_of_order': stats.out_of_order,
                'late': stats.late, 'gaps': stats.gaps}

    def _fit_report(self) -> DiagnosticReport:
        stats = self.window.stats
        config = self.window.config
        counts = self._counts
        last = self._last
        values = {
            'state': self._state,
            'method': self.settings.method,
            'model': self.settings.model,
            'output': self.settings.output,
            'window_s': f'{config.window_s:g}',
            'hop_s': f'{config.hop_s:g}',
            'fits_done': str(counts['fits_done']),
            'fits_rejected': str(counts['fits_rejected']),
            'fit_errors': str(counts['fit_errors']),
            'profiles_published': str(counts['published']),
            'global_fits': str(counts['global_fits']),
            'warm_start_fits': str(counts['warm_start_fits']),
            'global_refits_triggered': str(counts['global_refits']),
            'basin_check_replaced': str(counts['basin_replaced']),
            'profile_widened': str(counts['profile_widened']),
            'windows_fitted': str(stats.windows),
            'skipped_windows': str(stats.skipped_windows),
            'gap_windows': str(stats.gap_windows),
            'last_fit_kind': last.kind or 'none',
            'last_fit_accepted': str(last.accepted),
            'last_fit_message': last.message,
            'last_fit_wall_time_s': f'{last.wall_time:.3f}',
            'last_vaf_torque': f'{last.vaf_torque:.2f}',
            'last_vaf_wheel_angle': f'{last.vaf_wheel_angle:.2f}',
            'last_window_start_s': f'{last.window_start_ns * 1e-9:.3f}',
            'last_window_end_s': f'{last.window_end_ns * 1e-9:.3f}',
            'last_error': self._last_error or 'none',
            'vehicle': self.settings.vehicle.label,
            'last_fit_sensors': ', '.join(last.sensors) or 'none',
            'last_fit_speed': last.speed or 'none',
            'last_fit_excluded_samples': str(last.excluded_samples),
            'last_fit_input_noise': last.input_noise or 'none',
        }
        for name, error in last.errors.items():
            values[f'error_vs_truth {name} %'] = f'{error * 100:+.2f}'
        if last.errors:
            values['truth_changed_in_window'] = str(last.truth_changed_in_window)
        pooled = self._last_accumulated
        if self.accumulator is not None:
            values['driver_changes'] = str(self.accumulator.changes)
            values['accumulated_windows'] = str(pooled.windows_pooled if pooled else 0)
            values['accumulated_since_s'] = f'{pooled.since_s:.1f}' if pooled else '0.0'
            values['stint_start_s'] = (f'{pooled.stint_start_ns * 1e-9:.3f}' if pooled
                                       else 'none')
            values['change_statistic'] = (
                f'{pooled.statistic:.2f} / {pooled.statistic_threshold:.2f} '
                f'({pooled.statistic_dof} dof)' if pooled and pooled.statistic_dof else 'none')
        if self._last_error:
            level, message = ERROR, f'fit failed: {self._last_error}'
        elif last.kind and not last.accepted:
            level, message = WARN, f'last window rejected: {last.message}'
        elif last.kind:
            level, message = OK, f'{last.kind} fit published ({last.wall_time:.2f} s)'
        else:
            level, message = OK, f'buffering: window {self.window.fill() * 100:.0f} % full'
        return DiagnosticReport('fit', level, message, values)

    # ------------------------------------------------------------------ queries
    def counters(self) -> dict:
        """Return a snapshot of the window statistics and the fit counters.

        Also the buffer: ``buffered_samples`` (complete rows held) of
        ``buffer_capacity`` steps, and ``fitting`` (a fit is running); with
        ``accumulate``, ``driver_changes`` (changes announced), ``block_fits``
        and the wall time of giving the windows to the pool, block fits
        included: ``pool_wall_s`` (total) and ``pool_wall_max_s`` (the
        longest hop) [s].
        """
        with self._lock:
            result = self.window.stats.as_dict()
            result.update(buffered_samples=int(self.window.buffered_steps()),
                          buffer_capacity=int(self.window.config.capacity),
                          fitting=not self._idle.is_set())
            counts = self._counts
            result.update(fits_done=counts['fits_done'], fits_rejected=counts['fits_rejected'],
                          fit_errors=counts['fit_errors'], published=counts['published'],
                          global_fits=counts['global_fits'],
                          warm_start_fits=counts['warm_start_fits'],
                          global_refits=counts['global_refits'],
                          basin_replaced=counts['basin_replaced'],
                          profile_widened=counts['profile_widened'],
                          callback_errors=counts['callback_errors'], state=self._state,
                          last_message=self._last.message)
            if self.accumulator is not None:
                result.update(driver_changes=int(self.accumulator.changes),
                              block_fits=counts['block_fits'],
                              pool_wall_s=float(self._pool_wall[0]),
                              pool_wall_max_s=float(self._pool_wall[1]))
            return result

    def received_samples(self) -> Dict[str, int]:
        """Return the samples received per core signal since the start, without the lock.

        A cheap, possibly a sample stale, snapshot for pacing an in-process
        loop (:meth:`steer_sim.simulator_node.SimulatorNode.set_hold`).
        """
        received = self.window.stats.received
        return {name: received[name] for name in SIGNAL_TOPICS}

    def idle(self) -> bool:
        """Whether no fit is running and no window is due right now.

        Under the lock that the worker holds while it takes a window and
        marks itself busy, so there is no moment in between that looks idle
        (the worker has cleared its wake-up flag but not taken the due window
        yet; ``bench/soak.py`` once stopped waiting there, before the last fit).
        """
        with self._lock:
            return (self._idle.is_set() and not self._wake.is_set()
                    and not self.window.window_due())

    def fitting(self) -> bool:
        """Whether a fit is running now."""
        return not self._idle.is_set()

    def window_due(self) -> bool:
        """Whether a window is due (no side effects)."""
        with self._lock:
            return self.window.window_due()

    def wait_idle(self, timeout: float) -> bool:
        """Wait up to ``timeout`` [s] until no fit runs and nothing is due (``True`` if so)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self._idle.wait(max(0.0, end - time.monotonic())):
                time.sleep(2 * WORKER_POLL)
                if self._idle.is_set() and not self.window_due():
                    return True
        return False
