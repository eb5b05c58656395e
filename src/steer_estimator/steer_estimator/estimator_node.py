"""ROS 2 node ``estimator``: the driver's profile, estimated online from sliding windows.

A thin adapter: samples go into :class:`steer_estimator.window.SignalWindow`
(alignment by stamp, the sliding window, every bad-input counter), windows go
to :func:`steer_estimator.estimation.fit` (the engine of ``steer-fit``), and
the results come out as messages.  All topic names are relative, so
namespaces and remapping work.

Subscribed
----------
``road/curvature`` [1/m], ``vehicle/lateral_error`` [m], ``steering/torque`` [N m],
``steering/wheel_angle`` [rad]
    ``steer_msgs/ScalarStamped``, QoS :data:`steer_common.qos.SIGNAL_QOS` (best
    effort, volatile, keep last 1000; matches best-effort and reliable
    publishers).  Aligned by ``header.stamp``, not by arrival.
``driver_profile/ground_truth`` (optional, ``use_ground_truth``)
    ``steer_msgs/DriverProfile``, QoS :data:`steer_common.qos.PROFILE_QOS`.  Only
    used to report the estimate's errors in the log and the diagnostics; it
    never influences a fit.

Published
---------
``driver_profile``
    ``steer_msgs/DriverProfile`` (source ``estimate``) for every window whose
    fit passes the excitation check, ``min_vaf`` and -- closed-loop method --
    the engine's refusals (not closed-loop stable, innovations far from
    white, the driver not determined by the window); QoS
    :data:`steer_common.qos.PROFILE_QOS` (reliable, transient local, depth 10).
``estimator/status``
    ``steer_msgs/EstimatorStatus`` on every state change and with the
    diagnostics; QoS :data:`steer_common.qos.PROFILE_QOS`.
``/diagnostics``
    ``diagnostic_msgs/DiagnosticArray`` about once a second (wall time), two
    statuses: ``estimator: input`` and ``estimator: fit``.  QoS
    :data:`steer_common.qos.DIAGNOSTICS_QOS`.

Fitting
-------
Fits run in a worker thread, one at a time, so the subscriptions are never
blocked.  The first fit (and the first after a method, model or output change or
a source restart) is global (GA + LM).  Later ones follow ``fit_strategy``:
warm-started (LM from the last accepted estimate, with its noise model for the
closed-loop method; the thesis method's default), or global with the last
estimate as one more LM start (the closed-loop method's default: its global fit
is cheap, and a warm start can stay in the previous driver's basin after a
change).  When a warm-started fit's VAF falls below ``min_vaf``, more than
``refit_vaf_drop`` points below the last accepted fit's, its unexplained
variance grows more than ``refit_residual_ratio`` times (a different driver),
or the engine refuses it, the same window is fitted again globally.  The
windows start while driving, so by default the engine fits the model's
initial state too (``initial_state`` = ``estimate``).  When a fit ends, the
newest due window is taken; the hops in between are skipped (counted).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time
import traceback
from typing import Dict, List, Optional, Tuple

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
import rclpy
import rclpy.logging
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from steer_model.io import InputDataError
from steer_msgs.msg import DriverProfile, EstimatorStatus, ScalarStamped
from steer_common.parameter_ranges import float_range, int_range
from steer_common.qos import DIAGNOSTICS_QOS, PROFILE_QOS, SIGNAL_QOS

from .estimation import (FitResult, FitSettings, METHOD_CHOICES, METHOD_DEFAULTS, MODEL_CHOICES,
                         OUTPUT_CHOICES, fit, vaf_summary)
from .excitation import ExcitationError
from .metrics import relative_error
from .window import Outcome, SIGNALS, SignalWindow, Window, WindowConfig

__all__ = ['EstimatorNode', 'EstimatorConfigError', 'FitPolicy', 'SIGNAL_TOPICS',
           'PROFILE_TOPIC', 'STATUS_TOPIC', 'GROUND_TRUTH_TOPIC', 'identifiable_quantities',
           'parse_engine_options', 'main']

#: Signal name (window column) -> relative topic name.
SIGNAL_TOPICS = {
    'curvature': 'road/curvature',
    'lateral_error': 'vehicle/lateral_error',
    'torque': 'steering/torque',
    'wheel_angle': 'steering/wheel_angle',
}
PROFILE_TOPIC = 'driver_profile'
STATUS_TOPIC = 'estimator/status'
GROUND_TRUTH_TOPIC = 'driver_profile/ground_truth'

#: Longest window accepted [s] (bounds the memory of the ring buffer).
MAX_WINDOW_S = 600.0
#: How often the worker looks for a due window when nothing woke it [s].
WORKER_POLL = 0.05
#: Ground-truth profiles kept (for the error report).
TRUTH_HISTORY = 16
#: Values of the ``fit_strategy`` parameter.
FIT_STRATEGIES = ('auto', 'warm_start', 'global')
#: Smallest unexplained variance [%] the refit ratio test divides by.
RESIDUAL_FLOOR = 0.1

#: FitSettings fields that ``engine_options`` may set (everything else has a parameter,
#: or must not change: dt comes from rate_hz, the excitation check is always on).
ENGINE_OPTION_FIELDS = tuple(
    f.name for f in dataclasses.fields(FitSettings)
    if f.name not in ('method', 'model', 'output', 'population', 'generations', 'seed', 'dt',
                      'vehicle', 'bounds', 'check_excitation', 'initial_state', 'observer'))


class EstimatorConfigError(ValueError):
    """The estimator's start-up parameters are invalid (the reason is the message)."""


class _Cancelled(Exception):
    """Raised from the GA progress callback when the node shuts down."""


#: name -> (default, description, extra descriptor fields, changeable at run time)
_PARAMETERS = {
    'method': ('closed-loop', 'estimation method: closed-loop (the driver alone by prediction '
                              'error: consistent with remnant and wind, the default) or thesis '
                              '(output error of the thesis\'s identification structure)',
               {'additional_constraints': 'closed-loop or thesis'}, True),
    'model': ('full', 'identified model: full (7 parameters; at constant speed only the '
                      'combinations G*K_p, G*K_c, K_t and T_I, T_L, tau_p are identifiable, '
                      'K_p, K_c, K_r are flagged unidentifiable) or simplified (5 parameters, '
                      'K_r and K_t fixed at the reference column)',
              {'additional_constraints': 'full or simplified'}, True),
    'output': ('both', 'identified output(s): torque, wheel_angle or both (the closed-loop '
                       'method identifies the torque: both and torque mean that)',
               {'additional_constraints': 'torque, wheel_angle or both'}, True),
    'initial_state': ('estimate', 'thesis method: initial state of each window\'s model: '
                                  'estimate (fitted with the parameters; the windows start '
                                  'while driving) or zero (only right for data that start at '
                                  'rest); the closed-loop method always estimates it',
                      {'additional_constraints': 'estimate or zero'}, True),
    'window_s': (30.0, 'length of the identification window [s]',
                 {'additional_constraints': 'positive, >= hop_s, >= the engine\'s min_duration '
                                            f'(5 s), <= {MAX_WINDOW_S:g} s'}, True),
    'hop_s': (5.0, 'time between the ends of consecutive windows [s]',
              {'additional_constraints': 'positive, <= window_s'}, True),
    'rate_hz': (100.0, 'model rate [Hz]: samples are aligned onto steps of 1/rate_hz',
                {'floating_point_range': float_range(1.0, 10000.0), 'read_only': True}, False),
    'population': (0, 'GA population of a global fit; 0: the method\'s default '
                      f'(closed-loop {METHOD_DEFAULTS["closed-loop"]["population"]}, thesis '
                      f'{METHOD_DEFAULTS["thesis"]["population"]})',
                   {'integer_range': int_range(0, 100000)}, True),
    'generations': (0, 'GA generations of a global fit; 0: the method\'s default '
                       f'(closed-loop {METHOD_DEFAULTS["closed-loop"]["generations"]}, thesis '
                       f'{METHOD_DEFAULTS["thesis"]["generations"]})',
                    {'integer_range': int_range(0, 100000)}, True),
    'seed': (0, 'seed of the GA of every global fit (the same window and seed give the '
                'same result as steer-fit / estimation.fit)',
             {'integer_range': int_range(0, 2 ** 31 - 1)}, True),
    'min_vaf': (50.0, 'a fit is published only if the VAF [%] of its identified output(s) '
                      '(the lower of the two for both; the closed-loop method: the torque, '
                      'whose remnant share -- 10 to 40 % for real drivers -- the model cannot '
                      'explain) reaches this',
                {'floating_point_range': float_range(0.0, 100.0)}, True),
    'fit_strategy': ('auto', 'how the fits after the first go: warm_start (Levenberg-Marquardt '
                             'from the last accepted estimate, fast), global (GA + LM with the '
                             'last estimate as one more start: cannot stay in the previous '
                             'driver\'s basin after a change), or auto (global for the '
                             'closed-loop method, whose global fit is a two-parameter search, '
                             'warm_start for the thesis\'s)',
                     {'additional_constraints': 'auto, warm_start or global'}, True),
    'refit_vaf_drop': (5.0, 'a warm-started fit whose VAF falls more than this many points '
                            'below the last accepted fit (or below min_vaf) is redone '
                            'globally on the same window (a driver change)',
                       {'floating_point_range': float_range(0.0, 100.0)}, True),
    'refit_residual_ratio': (10.0, 'also redo a warm start globally when its unexplained '
                                   'variance (100 - VAF, at least 0.1 %) is more than this many '
                                   'times the last accepted fit\'s (scale-free: detects a '
                                   'driver change on clean data); 0 = off',
                             {'floating_point_range': float_range(0.0, 1.0e6)}, True),
    'engine_options': ('', 'further FitSettings of the engine as key=value pairs separated '
                           'by commas (e.g. ga_decimation=2,lm_starts=3); validated by the '
                           'engine', {}, True),
    'tolerance_s': (0.5, 'a sample may arrive this late (older than the newest of its '
                         'signal) and still be used [s]',
                    {'floating_point_range': float_range(0.0, 60.0)}, True),
    'restart_threshold_s': (1.0, 'a stamp this much older than the newest of its signal '
                                 'means the source restarted: the buffer is reset [s]',
                            {'floating_point_range': float_range(0.001, 1.0e6)}, True),
    'max_interpolate_s': (0.05, 'missing samples up to this long are interpolated; '
                                'longer gaps stop the fits until a contiguous window exists [s]',
                          {'floating_point_range': float_range(0.0, 10.0)}, True),
    'topic_timeout_s': (5.0, 'a signal topic silent this long (wall time) is reported '
                             'missing by name [s]',
                        {'floating_point_range': float_range(0.1, 3600.0)}, True),
    'use_ground_truth': (True, 'subscribe driver_profile/ground_truth to report errors '
                               '(never used by the fit)', {'read_only': True}, False),
    'diagnostics_period_s': (1.0, 'period of /diagnostics and estimator/status [s, wall]',
                             {'floating_point_range': float_range(0.05, 60.0),
                              'read_only': True}, False),
}
_FLOAT_PARAMETERS = tuple(n for n, (d, *_rest) in _PARAMETERS.items() if isinstance(d, float))
#: Parameters that can change at run time.
RUNTIME_PARAMETERS = tuple(n for n, spec in _PARAMETERS.items() if spec[3])


def parse_engine_options(text: str) -> Dict[str, object]:
    """Parse ``key=value,...`` into FitSettings fields (``ValueError`` with the reason)."""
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
    model: its parameters not flagged unidentifiable.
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
        points below the last accepted fit's (or below ``min_vaf``).
    refit_residual_ratio : float
        ... or when its unexplained variance ``100 - VAF`` (floored at
        :data:`RESIDUAL_FLOOR` %) exceeds this multiple of the last accepted
        fit's; 0 switches the test off.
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


def _time_msg(nanoseconds: int) -> Time:
    sec, nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _nan_if_none(value) -> float:
    return math.nan if value is None else float(value)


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


class EstimatorNode(Node):
    """The ``estimator`` node (see the module docstring).

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``,
        ``parameter_overrides``, ``namespace``, ``cli_args``, ...).

    Raises
    ------
    EstimatorConfigError
        When the start-up parameters are invalid.
    """

    def __init__(self, **kwargs):
        super().__init__('estimator', **kwargs)
        # command-line overrides (-p window_s:=20) arrive as integers: make them doubles
        for name in _FLOAT_PARAMETERS:
            override = self._parameter_overrides.get(name)
            if override is not None:
                self._parameter_overrides[name] = self._coerce(override)
        try:
            for name, (default, text, extra, runtime) in _PARAMETERS.items():
                descriptor = ParameterDescriptor(name=name, description=text, **extra)
                if not runtime:
                    descriptor.read_only = True
                self.declare_parameter(name, default, descriptor)
            values = {name: self.get_parameter(name).value for name in _PARAMETERS}
            window_config, settings, policy_args = self._build(values)
        except (ValueError, TypeError, ParameterException) as exc:
            self.destroy_node()
            raise EstimatorConfigError(str(exc)) from None
        self._values = values
        self._lock = threading.RLock()          # window, policy, settings, counters
        self._status_lock = threading.Lock()
        self._window = SignalWindow(window_config)
        self._settings = settings
        self._policy = FitPolicy(*policy_args)
        self._topic_timeout = float(values['topic_timeout_s'])

        # counters and the last fit
        self._fits_done = 0
        self._fits_rejected = 0
        self._fit_errors = 0
        self._global_fits = 0
        self._warm_fits = 0
        self._refits = 0
        self._published = 0
        self._last_error = ''
        self._last = _FitRecord()
        self._state = EstimatorStatus.STATE_WAITING
        self._state_message = ''
        self._fitting = False
        self._restarts_seen = 0
        self._epoch_seen = 0
        self._truths: List[DriverProfile] = []
        self._diag_wall = time.monotonic()
        self._diag_received = {name: 0 for name in SIGNALS}
        self._rates = {name: 0.0 for name in SIGNALS}
        self._diag_counts: Dict[str, int] = {}

        self._profile_pub = self.create_publisher(DriverProfile, PROFILE_TOPIC, PROFILE_QOS)
        self._status_pub = self.create_publisher(EstimatorStatus, STATUS_TOPIC, PROFILE_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self._subs = [
            self.create_subscription(ScalarStamped, topic,
                                     lambda msg, signal=signal: self._on_signal(signal, msg),
                                     SIGNAL_QOS)
            for signal, topic in SIGNAL_TOPICS.items()]
        if values['use_ground_truth']:
            self._truth_sub = self.create_subscription(DriverProfile, GROUND_TRUTH_TOPIC,
                                                       self._on_truth, PROFILE_QOS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._window.note_start(time.monotonic())
        self._diag_timer = self.create_timer(float(values['diagnostics_period_s']),
                                             self._on_diagnostics_timer, clock=self._steady)
        # Registered after the declarations (declare_parameter runs on-set callbacks too).
        self.add_pre_set_parameters_callback(self._on_pre_set_parameters)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._stop = threading.Event()
        self._wake = threading.Event()
        self._idle = threading.Event()
        self._idle.set()
        self._worker = threading.Thread(target=self._work, name='estimator-fit', daemon=True)
        self._worker.start()
        self.get_logger().info(
            f'method {settings.method}, {settings.model} model, output {settings.output}, '
            f'initial state {settings.initial_state}, window '
            f'{window_config.window_s:g} s hop {window_config.hop_s:g} s at '
            f'{window_config.rate_hz:g} Hz, GA '
            f'{settings.ga_population} x {settings.ga_generations} seed {settings.seed}, '
            f'min_vaf {policy_args[0]:g} %')

    # ------------------------------------------------------------------ configuration
    @staticmethod
    def _coerce(param: Parameter) -> Parameter:
        """Make an integer value for a double parameter a double (``ros2 param set ... 20``)."""
        if param.name in _FLOAT_PARAMETERS and param.type_ == Parameter.Type.INTEGER:
            return Parameter(param.name, Parameter.Type.DOUBLE, float(param.value))
        return param

    @staticmethod
    def _build(values: dict):
        """Validate a complete parameter set; return (WindowConfig, FitSettings, policy args)."""
        window_s = float(values['window_s'])
        hop_s = float(values['hop_s'])
        if not (math.isfinite(window_s) and window_s > 0):
            raise ValueError(f'window_s must be positive, got {window_s:g}')
        if not (math.isfinite(hop_s) and hop_s > 0):
            raise ValueError(f'hop_s must be positive, got {hop_s:g}')
        if hop_s > window_s:
            raise ValueError(f'hop_s {hop_s:g} s must not exceed window_s {window_s:g} s')
        if window_s > MAX_WINDOW_S:
            raise ValueError(f'window_s {window_s:g} s exceeds the maximum {MAX_WINDOW_S:g} s '
                             '(bounded memory)')
        if values['fit_strategy'] not in FIT_STRATEGIES:
            raise ValueError(f'unknown fit_strategy {values["fit_strategy"]!r}: expected one of '
                             f'{", ".join(FIT_STRATEGIES)}')
        if values['method'] not in METHOD_CHOICES:
            raise ValueError(f'unknown method {values["method"]!r}: expected '
                             f'{" or ".join(METHOD_CHOICES)}')
        if values['model'] not in MODEL_CHOICES:
            raise ValueError(f'unknown model {values["model"]!r}: expected '
                             f'{" or ".join(MODEL_CHOICES)}')
        if values['initial_state'] not in ('estimate', 'zero'):
            raise ValueError(f'unknown initial_state {values["initial_state"]!r}: expected '
                             'estimate or zero')
        if values['output'] not in OUTPUT_CHOICES:
            raise ValueError(f'unknown output {values["output"]!r}: expected one of '
                             f'{", ".join(OUTPUT_CHOICES)}')
        options = parse_engine_options(values['engine_options'])
        rate = float(values['rate_hz'])
        try:
            settings = FitSettings(method=values['method'], model=values['model'],
                                   output=values['output'],
                                   population=int(values['population']) or None,
                                   generations=int(values['generations']) or None,
                                   seed=int(values['seed']), dt=1.0 / rate,
                                   initial_state=values['initial_state'], **options)
        except TypeError as exc:
            raise ValueError(f'engine_options: {exc}') from None
        if window_s < settings.min_duration:
            raise ValueError(f'window_s {window_s:g} s is shorter than the engine\'s '
                             f'min_duration {settings.min_duration:g} s')
        window = WindowConfig(rate_hz=rate, window_s=window_s, hop_s=hop_s,
                              tolerance_s=float(values['tolerance_s']),
                              restart_threshold_s=float(values['restart_threshold_s']),
                              max_interpolate_s=float(values['max_interpolate_s']))
        min_vaf = float(values['min_vaf'])
        drop = float(values['refit_vaf_drop'])
        ratio = float(values['refit_residual_ratio'])
        if not 0.0 <= min_vaf <= 100.0:
            raise ValueError(f'min_vaf must be in [0, 100] %, got {min_vaf:g}')
        if not drop >= 0.0:
            raise ValueError(f'refit_vaf_drop must not be negative, got {drop:g}')
        if not ratio >= 0.0:
            raise ValueError(f'refit_residual_ratio must not be negative, got {ratio:g}')
        strategy = values['fit_strategy']
        if strategy == 'auto':
            strategy = 'global' if settings.method == 'closed-loop' else 'warm_start'
        return window, settings, (min_vaf, drop, ratio, strategy == 'warm_start')

    def _on_pre_set_parameters(self, parameters: List[Parameter]) -> List[Parameter]:
        return [self._coerce(p) for p in parameters]

    def _on_set_parameters(self, parameters: List[Parameter]) -> SetParametersResult:
        # Descriptors (type, range, read-only) were checked by rclpy already.  The
        # whole request is validated before anything is applied.
        values = dict(self._values)
        for param in parameters:
            if param.name in values:
                values[param.name] = param.value
        try:
            window_config, settings, (min_vaf, drop, ratio, warm) = self._build(values)
        except ValueError as exc:
            self.get_logger().warn(f'parameter change rejected: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        changed = [p.name for p in parameters if p.name in self._values
                   and self._values[p.name] != values[p.name]]
        with self._lock:
            old = self._settings
            if window_config != self._window.config:
                self._window.reconfigure(window_config)
            self._settings = settings
            self._policy.min_vaf = min_vaf
            self._policy.refit_vaf_drop = drop
            self._policy.refit_residual_ratio = ratio
            self._policy.warm_start = warm
            structure = (settings.method, settings.model, settings.output,
                         settings.initial_state)
            if structure != (old.method, old.model, old.output, old.initial_state):
                self._policy.reset('method/model/output/initial_state changed to '
                                   + '/'.join(structure))
            self._topic_timeout = float(values['topic_timeout_s'])
            self._values = values
        if changed:
            self.get_logger().info('changed ' + ', '.join(
                f'{name}={values[name]!r}' for name in changed))
        self._wake.set()
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ intake
    def _on_signal(self, signal: str, msg: ScalarStamped) -> None:
        stamp = _stamp_ns(msg.header.stamp)
        with self._lock:
            outcome = self._window.add(signal, stamp, msg.value, arrival=time.monotonic())
        if outcome in Outcome.KEPT:
            if outcome == Outcome.RESTART:
                self.get_logger().warn(
                    f'{SIGNAL_TOPICS[signal]}: time went backwards to {stamp * 1e-9:.3f} s '
                    '(source restarted?): buffer reset, the next fit is global')
            self._wake.set()
            return
        logger = self.get_logger()
        reasons = {
            Outcome.NONFINITE: f'non-finite value {msg.value!r} rejected',
            Outcome.DUPLICATE: 'duplicate stamp ignored',
            Outcome.BURST: 'several samples in one model step (faster than rate_hz): one kept',
            Outcome.LATE: 'sample older than the window / out-of-order tolerance dropped',
            Outcome.STALE: 'sample of the run before the restart dropped',
        }
        logger.warn(f'{SIGNAL_TOPICS[signal]} at {stamp * 1e-9:.3f} s: '
                    f'{reasons.get(outcome, outcome)}', throttle_duration_sec=5.0)

    def _on_truth(self, msg: DriverProfile) -> None:
        with self._lock:
            self._truths.append(msg)
            self._truths.sort(key=lambda m: _stamp_ns(m.window_start))
            del self._truths[:-TRUTH_HISTORY]

    # ------------------------------------------------------------------ fitting
    def _work(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(WORKER_POLL)
            self._wake.clear()
            if self._stop.is_set():
                break
            with self._lock:
                window = self._window.next_window()
                settings = self._settings
                if window is not None:
                    self._idle.clear()
                    if window.epoch != self._epoch_seen:
                        self._epoch_seen = window.epoch
                        self._policy.reset('the source restarted')
            if window is None:
                continue
            try:
                self._fit_window(window, settings)
            finally:
                self._idle.set()
                self._wake.set()    # look for the next due window at once

    def _progress(self, generation, generations, best_cost) -> None:
        if self._stop.is_set():
            raise _Cancelled()

    def _fit_window(self, window: Window, settings: FitSettings) -> None:
        self._set_state(EstimatorStatus.STATE_FITTING,
                        f'window {window.start_ns * 1e-9:.2f} .. {window.end_ns * 1e-9:.2f} s')
        with self._lock:
            kind, initial, hint = self._policy.plan()
            global_reason = self._policy.reason_global
        result = None
        wall = time.perf_counter()
        try:
            result = fit(window.table, settings, initial=initial, progress=self._progress,
                         hint=hint)
            self._count_fit(result.kind)
            with self._lock:
                refit = self._policy.refit_reason(result)
            if refit is not None:
                self._refits += 1
                self.get_logger().info(f'{refit}: global refit of the same window '
                                       '(driver change?)')
                global_reason = refit
                result = fit(window.table, settings, progress=self._progress)
                self._count_fit(result.kind)
            with self._lock:
                reason = self._policy.judge(result)
                if reason is None:
                    self._policy.accepted(result)
                else:
                    self._policy.rejected(result)
            if reason is None:
                self._publish_profile(window, result, time.perf_counter() - wall,
                                      global_reason if result.kind == 'global' else '')
            else:
                self._reject(window, result, reason, time.perf_counter() - wall)
        except _Cancelled:
            return
        except ExcitationError as exc:
            self._reject(window, result, f'insufficient excitation: {exc}',
                         time.perf_counter() - wall)
        except InputDataError as exc:
            self._reject(window, result, f'window refused by the engine: {exc}',
                         time.perf_counter() - wall)
        except Exception as exc:  # noqa: B902 -- any failure of a fit must not stop the node
            with self._lock:
                self._fit_errors += 1
                self._fits_done += 1
                self._fits_rejected += 1
                self._last_error = f'{type(exc).__name__}: {exc}'
                self._last = _FitRecord(kind=kind, accepted=False,
                                        message=f'fit failed: {self._last_error}',
                                        wall_time=time.perf_counter() - wall,
                                        window_start_ns=window.start_ns,
                                        window_end_ns=window.end_ns)
            self.get_logger().error(f'fit of window ending {window.end_ns * 1e-9:.2f} s failed: '
                                    f'{self._last_error}\n{traceback.format_exc()}')
            self._set_state(EstimatorStatus.STATE_REJECTED, f'fit failed: {self._last_error}')

    def _count_fit(self, kind: str) -> None:
        with self._lock:
            if kind == 'global':
                self._global_fits += 1
            else:
                self._warm_fits += 1

    def _truth_for(self, window: Window):
        """Return the truth in force at the window's end and whether it changed inside it."""
        truth = None
        changed = False
        with self._lock:
            for msg in self._truths:
                since = _stamp_ns(msg.window_start)
                if since <= window.end_ns:
                    truth = msg
                    changed = since > window.start_ns
        return truth, changed

    def _errors(self, result: FitResult, window: Window):
        truth, changed = self._truth_for(window)
        if truth is None or not truth.parameter_names:
            return {}, changed
        known = dict(zip(truth.parameter_names, truth.values))
        known.update(zip(truth.combination_names, truth.combination_values))
        estimate = {name: value for name, (value, _, _) in identifiable_quantities(result).items()
                    if name in known}
        if result.model == 'simplified' and truth.model != 'simplified':
            estimate = {k: v for k, v in estimate.items() if k in ('T_I', 'T_L', 'tau_p')}
        errors = relative_error(estimate, {k: known[k] for k in estimate})
        return {k: float(v) for k, v in errors.items()}, changed

    def _publish_profile(self, window: Window, result: FitResult, wall: float,
                         global_reason: str) -> None:
        report = result.identifiability
        msg = DriverProfile()
        msg.header.stamp = _time_msg(window.end_ns)
        msg.source = DriverProfile.SOURCE_ESTIMATE
        msg.model = result.model
        msg.parameter_names = list(result.parameter_names)
        msg.values = [float(result.parameters[n]) for n in result.parameter_names]
        msg.standard_errors = [_nan_if_none(result.std.get(n)) for n in result.parameter_names]
        msg.unidentifiable = [bool(report.unidentifiable.get(n, False))
                              for n in result.parameter_names]
        msg.combination_names = [c['name'] for c in result.combinations]
        msg.combination_values = [float(c['value']) for c in result.combinations]
        msg.combination_standard_errors = [_nan_if_none(c['std']) for c in result.combinations]
        identified = 'torque' if result.method == 'closed-loop' else result.output
        fitted = {'torque': ('torque',), 'wheel_angle': ('wheel_angle',),
                  'both': ('torque', 'wheel_angle')}[identified]
        msg.vaf_torque = float(result.vaf['torque']) if 'torque' in fitted else math.nan
        msg.vaf_wheel_angle = (float(result.vaf['wheel_angle']) if 'wheel_angle' in fitted
                               else math.nan)
        closed_loop = result.vaf_closed_loop or {}
        msg.vaf_closed_loop_torque = _nan_if_none(closed_loop.get('torque'))
        msg.vaf_closed_loop_wheel_angle = _nan_if_none(closed_loop.get('wheel_angle'))
        msg.vaf_closed_loop_lateral_error = _nan_if_none(closed_loop.get('lateral_error'))
        msg.method = result.method
        msg.std_inflation = float(result.std_inflation)
        msg.window_start = _time_msg(window.start_ns)
        msg.window_end = _time_msg(window.end_ns)
        msg.sample_count = int(window.sample_count)
        msg.excitation_ok = True
        msg.fit_wall_time = float(result.wall_time)
        msg.fit_kind = (DriverProfile.FIT_GLOBAL if result.kind == 'global'
                        else DriverProfile.FIT_WARM_START)
        msg.identified_output = identified
        self._profile_pub.publish(msg)
        errors, changed = self._errors(result, window)
        with self._lock:
            self._fits_done += 1
            self._published += 1
            self._last_error = ''
            self._last = _FitRecord(result.kind, True, 'published', wall,
                                    float(result.vaf['torque']),
                                    _nan_if_none(result.vaf['wheel_angle']), window.start_ns,
                                    window.end_ns, errors, changed)
        quantities = ', '.join(
            f'{name}={value:.4g}' + (f' ({errors[name] * 100:+.1f} %)' if name in errors else '')
            for name, (value, _, _) in identifiable_quantities(result).items())
        why = f' [{global_reason}]' if global_reason else ''
        if errors and changed:
            quantities += ' (the driver changed inside the window: errors against the new one)'
        self.get_logger().info(
            f'profile {window.start_ns * 1e-9:.2f}..{window.end_ns * 1e-9:.2f} s: '
            f'{result.kind}{why} in {wall:.2f} s, {vaf_summary(result)}: {quantities}')
        self._set_state(EstimatorStatus.STATE_PUBLISHED,
                        f'{result.kind} fit of {window.start_ns * 1e-9:.2f}..'
                        f'{window.end_ns * 1e-9:.2f} s published')

    def _reject(self, window: Window, result: Optional[FitResult], reason: str,
                wall: float) -> None:
        with self._lock:
            self._fits_done += 1
            self._fits_rejected += 1
            self._last = _FitRecord(
                result.kind if result is not None else self._policy.plan()[0], False, reason,
                wall, float(result.vaf['torque']) if result is not None else math.nan,
                _nan_if_none(result.vaf['wheel_angle']) if result is not None else math.nan,
                window.start_ns, window.end_ns)
        self.get_logger().warn(f'window {window.start_ns * 1e-9:.2f}..'
                               f'{window.end_ns * 1e-9:.2f} s rejected: {reason}')
        self._set_state(EstimatorStatus.STATE_REJECTED, reason)

    # ------------------------------------------------------------------ status, diagnostics
    def _set_state(self, state: str, message: str) -> None:
        with self._lock:
            self._state = state
            self._state_message = message
        self._publish_status()

    def _publish_status(self) -> None:
        with self._lock:
            msg = EstimatorStatus()
            msg.header.stamp = self.get_clock().now().to_msg()
            state = self._state
            if state == EstimatorStatus.STATE_WAITING and any(
                    self._window.stats.received.values()):
                state = EstimatorStatus.STATE_BUFFERING
            msg.state = state
            msg.message = self._state_message
            msg.buffered_samples = int(self._window.buffered_steps())
            msg.window_fill = float(self._window.fill())
            msg.fits_done = int(self._fits_done)
            msg.fits_rejected = int(self._fits_rejected)
        with self._status_lock:
            self._status_pub.publish(msg)

    def _on_diagnostics_timer(self) -> None:
        self._publish_diagnostics()
        self._publish_status()

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        with self._lock:
            stats = self._window.stats
            config = self._window.config
            elapsed = max(now - self._diag_wall, 1e-9)
            for name in SIGNALS:
                self._rates[name] = (stats.received[name] - self._diag_received[name]) / elapsed
                self._diag_received[name] = stats.received[name]
            self._diag_wall = now
            missing = self._window.missing_signals(now, self._topic_timeout)
            input_values = {}
            for name in SIGNALS:
                topic = SIGNAL_TOPICS[name]
                input_values[f'{topic} rate_hz'] = f'{self._rates[name]:.1f}'
                input_values[f'{topic} received'] = str(stats.received[name])
                input_values[f'{topic} nonfinite'] = str(stats.nonfinite[name])
            input_values.update({
                'missing_topics': ', '.join(f'{SIGNAL_TOPICS[n]} ({why})'
                                            for n, why in missing.items()) or 'none',
                'buffered_samples': str(self._window.buffered_steps()),
                'window_fill': f'{self._window.fill():.3f}',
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
                'rate_hz': f'{config.rate_hz:g}',
            })
            input_status = DiagnosticStatus()
            input_status.name = f'{self.get_name()}: input'
            input_status.hardware_id = self.get_fully_qualified_name()
            never = [SIGNAL_TOPICS[n] for n, why in missing.items() if why == 'never received']
            if never:
                input_status.level = DiagnosticStatus.ERROR
                input_status.message = 'never received: ' + ', '.join(never)
            elif missing:
                input_status.level = DiagnosticStatus.WARN
                input_status.message = 'stopped: ' + ', '.join(
                    SIGNAL_TOPICS[n] for n in missing)
            elif not any(stats.received.values()):
                input_status.level = DiagnosticStatus.OK
                input_status.message = 'waiting for samples'
            else:
                problems = []
                if stats.restarts > self._restarts_seen:
                    problems.append(f'time went backwards: buffer reset '
                                    f'({stats.restarts} restart(s))')
                    self._restarts_seen = stats.restarts
                for key, label in (('nonfinite', 'non-finite'), ('duplicates', 'duplicate'),
                                   ('bursts', 'burst'), ('out_of_order', 'out-of-order'),
                                   ('late', 'late'), ('gaps', 'gap')):
                    value = stats.nonfinite if key == 'nonfinite' else getattr(stats, key)
                    count = sum(value.values()) if isinstance(value, dict) else value
                    previous = self._diag_counts.get(key, 0)
                    if count > previous:
                        problems.append(f'{count - previous} {label}')
                self._diag_counts = {
                    'nonfinite': sum(stats.nonfinite.values()), 'duplicates': stats.duplicates,
                    'bursts': stats.bursts, 'out_of_order': stats.out_of_order,
                    'late': stats.late, 'gaps': stats.gaps}
                input_status.level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
                input_status.message = ('since the last report: ' + ', '.join(problems)
                                        if problems else 'receiving all signals')
            input_status.values = [KeyValue(key=k, value=v) for k, v in input_values.items()]

            last = self._last
            fit_values = {
                'state': self._state,
                'method': self._settings.method,
                'model': self._settings.model,
                'output': self._settings.output,
                'window_s': f'{config.window_s:g}',
                'hop_s': f'{config.hop_s:g}',
                'fits_done': str(self._fits_done),
                'fits_rejected': str(self._fits_rejected),
                'fit_errors': str(self._fit_errors),
                'profiles_published': str(self._published),
                'global_fits': str(self._global_fits),
                'warm_start_fits': str(self._warm_fits),
                'global_refits_triggered': str(self._refits),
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
            }
            for name, error in last.errors.items():
                fit_values[f'error_vs_truth {name} %'] = f'{error * 100:+.2f}'
            if last.errors:
                fit_values['truth_changed_in_window'] = str(last.truth_changed_in_window)
            fit_status = DiagnosticStatus()
            fit_status.name = f'{self.get_name()}: fit'
            fit_status.hardware_id = self.get_fully_qualified_name()
            if self._last_error:
                fit_status.level = DiagnosticStatus.ERROR
                fit_status.message = f'fit failed: {self._last_error}'
            elif last.kind and not last.accepted:
                fit_status.level = DiagnosticStatus.WARN
                fit_status.message = f'last window rejected: {last.message}'
            elif last.kind:
                fit_status.level = DiagnosticStatus.OK
                fit_status.message = (f'{last.kind} fit published '
                                      f'({last.wall_time:.2f} s)')
            else:
                fit_status.level = DiagnosticStatus.OK
                fit_status.message = (f'buffering: window {self._window.fill() * 100:.0f} % '
                                      'full')
            fit_status.values = [KeyValue(key=k, value=v) for k, v in fit_values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [input_status, fit_status]
        self._diag_pub.publish(msg)

    # ------------------------------------------------------------------ for tests and the demo
    def counters(self) -> dict:
        """Return a snapshot of the window statistics and the fit counters.

        Also the buffer: ``buffered_samples`` (complete rows held) of
        ``buffer_capacity`` steps, and ``fitting`` (a fit is running).
        """
        with self._lock:
            result = self._window.stats.as_dict()
            result.update(buffered_samples=int(self._window.buffered_steps()),
                          buffer_capacity=int(self._window.config.capacity),
                          fitting=not self._idle.is_set())
            result.update(fits_done=self._fits_done, fits_rejected=self._fits_rejected,
                          fit_errors=self._fit_errors, published=self._published,
                          global_fits=self._global_fits, warm_start_fits=self._warm_fits,
                          global_refits=self._refits, state=self._state,
                          last_message=self._last.message)
            return result

    def idle(self) -> bool:
        """Whether no fit is running and no window is due right now."""
        return self._idle.is_set() and not self._wake.is_set()

    def fitting(self) -> bool:
        """Whether a fit is running now (in the worker thread)."""
        return not self._idle.is_set()

    def wait_idle(self, timeout: float) -> bool:
        """Wait until a fit in progress ends and nothing is due (``True`` if so)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self._idle.wait(max(0.0, end - time.monotonic())):
                time.sleep(2 * WORKER_POLL)
                if self._idle.is_set():
                    with self._lock:
                        due = self._window.window_due()
                    if not due:
                        return True
        return False

    def destroy_node(self):
        """Stop the fit worker (a running GA is cancelled), then destroy the node."""
        stop = getattr(self, '_stop', None)
        if stop is not None:
            stop.set()
            self._wake.set()
            if self._worker.is_alive() and self._worker is not threading.current_thread():
                self._worker.join(timeout=30.0)
        return super().destroy_node()


def main(args: Optional[list] = None) -> int:
    """Run the estimator until Ctrl-C; return the exit code."""
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = EstimatorNode()
        except EstimatorConfigError as exc:
            rclpy.logging.get_logger('estimator').error(f'invalid configuration: {exc}')
            return 1
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
