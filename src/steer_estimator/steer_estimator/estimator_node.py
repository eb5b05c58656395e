"""ROS 2 node ``estimator``: the driver's profile, estimated online from sliding windows.

A thin adapter over :class:`steer_estimator.online.OnlineEstimator` (the
window, the fit worker, the fit policy, the ground-truth comparison, the
counters and the status all live there, without ROS): this module declares
and validates the parameters, converts messages to plain values and back,
publishes, and runs the diagnostics timer.  All topic names are relative, so
namespaces and remapping work.

Subscribed
----------
``road/curvature`` [1/m], ``vehicle/lateral_error`` [m], ``steering/torque`` [N m],
``steering/wheel_angle`` [rad]
    ``steer_msgs/ScalarStamped``, QoS :data:`steer_common.qos.SIGNAL_QOS` (best
    effort, volatile, keep last 1000; matches best-effort and reliable
    publishers).  Aligned by ``header.stamp``, not by arrival.
``vehicle/speed`` [m/s], ``vehicle/yaw_rate`` [rad/s], ``vehicle/heading_error`` [rad],
``vehicle/lateral_acceleration`` [m/s^2] (optional)
    The same type and QoS.  Where the car publishes them: the model is
    evaluated at the measured speed (without it at the ``speed`` parameter,
    else the vehicle's default), and the observer fuses the sensors named by
    ``sensors``.
``driver_profile/ground_truth`` (optional, ``use_ground_truth``)
    ``steer_msgs/DriverProfile``, QoS :data:`steer_common.qos.PROFILE_QOS`.  Only
    used to report the estimate's errors in the log and the diagnostics; it
    never influences a fit.

Published
---------
``driver_profile``
    ``steer_msgs/DriverProfile`` (source ``estimate``).  ``accumulate`` on
    (the default): kind ``accumulated``, the pooled profile of the current
    driver at every hop that has one -- also after a refused window, which
    does not unpublish it -- and nothing from a driver change until the new
    driver's first pooled window (whose profile has ``driver_change`` true);
    nothing either before the first pooled window (a window refused only
    because it does not determine a quantity is pooled with what it does
    determine).  ``accumulate`` off:
    kind ``window``, for every window whose fit passes the excitation check,
    ``min_vaf`` and -- closed-loop method -- the engine's refusals (not
    closed-loop stable, innovations far from white, the driver not
    determined by the window).  QoS :data:`steer_common.qos.PROFILE_QOS`
    (reliable, transient local, depth 10).
``driver_profile/window``
    ``steer_msgs/DriverProfile`` of kind ``window``: every accepted window's
    own fit (with ``accumulate``, also this window's change test and
    ``driver_change``; without it, the same profiles as ``driver_profile``),
    whatever ``accumulate`` says.  Refused windows are not published (their
    reason is in ``estimator/status``).  QoS
    :data:`steer_common.qos.PROFILE_QOS`.
``estimator/status``
    ``steer_msgs/EstimatorStatus`` on every state change and with the
    diagnostics; QoS :data:`steer_common.qos.PROFILE_QOS`.  Its ``message``
    says why a window was refused and, with ``accumulate``, what the window
    did to the pool and when a driver change was detected.
``/diagnostics``
    ``diagnostic_msgs/DiagnosticArray`` about once a second (wall time), two
    statuses: ``estimator: input`` and ``estimator: fit``.  QoS
    :data:`steer_common.qos.DIAGNOSTICS_QOS`.

Fitting
-------
See :mod:`steer_estimator.online`: fits run in the core's worker thread, one
at a time, so the subscriptions are never blocked.  With ``fit_isolation``
``process`` (the default) that thread hands each fit to a child process
(:class:`~steer_estimator.fit_process.FitProcess`), so a fit does not share
the GIL with the callbacks of nodes composed into the same process.  The
first fit (and the first after a method, model or output change or a source
restart) is global (GA + LM); later ones follow ``fit_strategy`` (warm
starts, or global fits with the last estimate as one more start); a warm
start that loses VAF, or that the engine refuses, is redone globally on the
same window.
"""

from __future__ import annotations

import sys
import threading
from typing import Dict, List, Optional

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from steer_msgs.msg import DriverProfile, EstimatorStatus, ScalarStamped
from steer_common.parameter_ranges import (coerce_to_double, declare_parameter_table,
                                           double_parameters, float_range, int_range)
from steer_common.qos import DIAGNOSTICS_QOS, PROFILE_QOS, SIGNAL_QOS
from steer_common.spin import run_node

from .estimation import METHOD_DEFAULTS, fit
from .fit_process import FIT_ISOLATIONS, FitProcess, FitProcessError
from .online import (DiagnosticReport, FitPolicy, GroundTruth, identifiable_quantities,
                     MAX_WINDOW_S, OnlineConfig, OnlineEstimator, parse_engine_options,
                     ProfileRecord, SAMPLE_PROBLEMS, SIGNAL_TOPICS, ALL_SIGNAL_TOPICS,
                     StatusSnapshot)

__all__ = ['EstimatorNode', 'EstimatorConfigError', 'FitPolicy', 'SIGNAL_TOPICS',
           'PROFILE_TOPIC', 'WINDOW_PROFILE_TOPIC', 'STATUS_TOPIC', 'GROUND_TRUTH_TOPIC',
           'identifiable_quantities', 'parse_engine_options', 'profile_message', 'main']

PROFILE_TOPIC = 'driver_profile'
WINDOW_PROFILE_TOPIC = 'driver_profile/window'
STATUS_TOPIC = 'estimator/status'
GROUND_TRUTH_TOPIC = 'driver_profile/ground_truth'

#: The core's defaults (one source for the parameters' defaults).
_D = OnlineConfig()


class EstimatorConfigError(ValueError):
    """The estimator's start-up parameters are invalid (the reason is the message)."""


#: name -> (default, description, extra descriptor fields, changeable at run time)
_PARAMETERS = {
    'method': (_D.method,
               'estimation method: closed-loop (the driver alone by prediction '
               'error: consistent with remnant and wind, the default) or thesis '
               '(output error of the thesis\'s identification structure)',
               {'additional_constraints': 'closed-loop or thesis'}, True),
    'model': (_D.model,
              'identified model: full (7 parameters; at constant speed only the '
              'combinations G*K_p, G*K_c, K_t and T_I, T_L, tau_p are identifiable, '
              'K_p, K_c, K_r are flagged unidentifiable) or simplified (5 parameters, '
              'K_r and K_t fixed at the reference column)',
              {'additional_constraints': 'full or simplified'}, True),
    'output': (_D.output,
               'identified output(s): torque, wheel_angle or both (the closed-loop '
               'method identifies the torque: both and torque mean that)',
               {'additional_constraints': 'torque, wheel_angle or both'}, True),
    'initial_state': (_D.initial_state,
                      'thesis method: initial state of each window\'s model: '
                      'estimate (fitted with the parameters; the windows start '
                      'while driving) or zero (only right for data that start at '
                      'rest); the closed-loop method always estimates it',
                      {'additional_constraints': 'estimate or zero'}, True),
    'window_s': (_D.window_s,
                 'length of the identification window [s]',
                 {'additional_constraints': 'positive, >= hop_s, >= the engine\'s min_duration '
                                            f'(5 s), <= {MAX_WINDOW_S:g} s'}, True),
    'hop_s': (_D.hop_s,
              'time between the ends of consecutive windows [s]',
              {'additional_constraints': 'positive, <= window_s'}, True),
    'rate_hz': (_D.rate_hz,
                'model rate [Hz]: samples are aligned onto steps of 1/rate_hz',
                {'floating_point_range': float_range(1.0, 10000.0), 'read_only': True}, False),
    'population': (_D.population,
                   'GA population of a global fit; 0: the method\'s default '
                   f'(closed-loop {METHOD_DEFAULTS["closed-loop"]["population"]}, thesis '
                   f'{METHOD_DEFAULTS["thesis"]["population"]})',
                   {'integer_range': int_range(0, 100000)}, True),
    'generations': (_D.generations,
                    'GA generations of a global fit; 0: the method\'s default '
                    f'(closed-loop {METHOD_DEFAULTS["closed-loop"]["generations"]}, thesis '
                    f'{METHOD_DEFAULTS["thesis"]["generations"]})',
                    {'integer_range': int_range(0, 100000)}, True),
    'seed': (_D.seed,
             'seed of the GA of every global fit (the same window and seed give the '
             'same result as steer-fit / estimation.fit)',
             {'integer_range': int_range(0, 2 ** 31 - 1)}, True),
    'min_vaf': (_D.min_vaf,
                'a fit is published only if the VAF [%] of its identified output(s) '
                '(the lower of the two for both; the closed-loop method: the torque, '
                'whose remnant share -- 10 to 40 % for real drivers -- the model cannot '
                'explain) reaches this',
                {'floating_point_range': float_range(0.0, 100.0)}, True),
    'fit_strategy': (_D.fit_strategy,
                     'how the fits after the first go: warm_start (Levenberg-Marquardt '
                     'from the last accepted estimate, fast), global (GA + LM with the '
                     'last estimate as one more start: cannot stay in the previous '
                     'driver\'s basin after a change), or auto (global for the '
                     'closed-loop method, whose global fit is a two-parameter search, '
                     'warm_start for the thesis\'s)',
                     {'additional_constraints': 'auto, warm_start or global'}, True),
    'refit_vaf_drop': (_D.refit_vaf_drop,
                       'a warm-started fit whose VAF falls more than this many points '
                       'below the last accepted fit (or below min_vaf) is redone '
                       'globally on the same window (a driver change)',
                       {'floating_point_range': float_range(0.0, 100.0)}, True),
    'refit_residual_ratio': (_D.refit_residual_ratio,
                             'also redo a warm start globally when its unexplained '
                             'variance (100 - VAF, at least 0.1 %) is more than this many '
                             'times the last accepted fit\'s (scale-free: detects a '
                             'driver change on clean data); 0 = off',
                             {'floating_point_range': float_range(0.0, 1.0e6)}, True),
    'accumulate': (_D.accumulate,
                   'publish on driver_profile the accumulated profile of the current driver '
                   '(the non-overlapping windows since the driver took the wheel pooled by '
                   'their information, steer_estimator.accumulate; also after a refused '
                   'window; the default) instead of each window\'s own fit (false; on '
                   'driver_profile/window either way); a driver change restarts it',
                   {}, True),
    'forgetting_s': (_D.forgetting_s,
                     'forgetting time constant of the accumulated profile [s]: information '
                     'of age a weighs exp(-a / forgetting_s); 0 = none',
                     {'floating_point_range': float_range(0.0, 1.0e6)}, True),
    'change_alpha': (_D.change_alpha,
                     'false-alarm probability of one driver-change test (chi-square of a '
                     'window against the accumulated profile)',
                     {'floating_point_range': float_range(1.0e-12, 0.5)}, True),
    'block_s': (_D.block_s,
                'with accumulate: contiguous pooled windows are refitted as one window of up '
                'to this many seconds and the pool counts that fit (less bias than pooling '
                'short windows; one more fit per pooled window) [s]; 0 = off; default 240',
                {'floating_point_range': float_range(0.0, 600.0)}, True),
    'change_consecutive': (_D.change_consecutive,
                           'consecutive windows inconsistent with the accumulated profile '
                           'that announce a driver change',
                           {'integer_range': int_range(1, 100)}, True),
    'change_test': (_D.change_test,
                    'what a driver-change test tests against the accumulated profile: '
                    'window (each window\'s fit, change_alpha, change_consecutive) or score '
                    '(the newest 20 s of data at the pooled profile, no fit, score_alpha; '
                    'the window test while the pool holds less than score_min_pool_s)',
                    {'additional_constraints': 'window or score'}, True),
    'score_alpha': (_D.score_alpha,
                    'with change_test score: false-alarm probability of one score test '
                    '(calibrated so that it bounds the rate per test on simulated drives of '
                    'one driver)',
                    {'floating_point_range': float_range(1.0e-12, 0.5)}, True),
    'score_min_pool_s': (_D.score_min_pool_s,
                         'with change_test score: seconds of pooled data the current driver '
                         'needs before the score test decides; until then each window\'s fit '
                         'is tested (change_alpha, change_consecutive) [s]',
                         {'floating_point_range': float_range(0.0, 1.0e6)}, True),
    'engine_options': (_D.engine_options,
                       'further FitSettings of the engine as key=value pairs separated '
                       'by commas (e.g. ga_decimation=2,lm_starts=3); validated by the '
                       'engine', {}, True),
    'tolerance_s': (_D.tolerance_s,
                    'a sample may arrive this late (older than the newest of its '
                    'signal) and still be used [s]',
                    {'floating_point_range': float_range(0.0, 60.0)}, True),
    'restart_threshold_s': (_D.restart_threshold_s,
                            'a stamp this much older than the newest of its signal '
                            'means the source restarted: the buffer is reset [s]',
                            {'floating_point_range': float_range(0.001, 1.0e6)}, True),
    'max_interpolate_s': (_D.max_interpolate_s,
                          'missing samples up to this long are interpolated; '
                          'longer gaps stop the fits until a contiguous window exists [s]',
                          {'floating_point_range': float_range(0.0, 10.0)}, True),
    'vehicle': (_D.vehicle,
                'the car: a shipped vehicle (thesis-sedan, compact-hatchback) or the path '
                'of a vehicle file (YAML/JSON, steer_model.vehicles); empty: thesis-sedan',
                {'read_only': True}, False),
    'speed': (_D.speed,
              'constant speed [m/s] of windows without a vehicle/speed signal; 0: the '
              'vehicle\'s default speed',
              {'floating_point_range': float_range(0.0, 100.0)}, True),
    'min_speed': (_D.min_speed,
                  'samples slower than this are left out of the fits (the single-track '
                  'model fails near standstill) [m/s]',
                  {'floating_point_range': float_range(0.1, 50.0)}, True),
    'sensors': (_D.sensors,
                'vehicle sensors the observer fuses when the car publishes them, '
                'comma-separated (yaw_rate, heading_error, lateral_acceleration), or none',
                {}, True),
    'lateral_error_std': (_D.lateral_error_std, 'noise of the lateral error [m, 1 sigma]',
                          {'floating_point_range': float_range(1e-6, 10.0)}, True),
    'yaw_rate_std': (_D.yaw_rate_std, 'noise of the yaw-rate sensor [rad/s, 1 sigma]',
                     {'floating_point_range': float_range(1e-7, 10.0)}, True),
    'heading_error_std': (_D.heading_error_std,
                          'noise of the heading-error measurement [rad, 1 sigma]',
                          {'floating_point_range': float_range(1e-7, 10.0)}, True),
    'lateral_acceleration_std': (_D.lateral_acceleration_std,
                                 'noise of the lateral accelerometer [m/s^2, 1 sigma]',
                                 {'floating_point_range': float_range(1e-6, 100.0)}, True),
    'yaw_moment_std': (_D.yaw_moment_std,
                       'yaw moments the car may meet [N m, one sigma]: what the observer '
                       'cannot see of them (no yaw-rate or heading sensor) goes into the '
                       'standard errors; 0: every disturbance acts at the centre of gravity',
                       {'floating_point_range': float_range(0.0, 1.0e5)}, True),
    'observer_tuning': (_D.observer_tuning,
                        'how the observer\'s side-force prior is chosen per window: '
                        'likelihood (its innovation likelihood, the lateral error\'s noise '
                        'from its measured floor) or none (as configured)',
                        {'additional_constraints': 'none or likelihood'}, True),
    'topic_timeout_s': (_D.topic_timeout_s,
                        'a signal topic silent this long (wall time) is reported '
                        'missing by name [s]',
                        {'floating_point_range': float_range(0.1, 3600.0)}, True),
    'fit_isolation': ('process',
                      'where the fits run: process (a child process started with the node: '
                      'a fit keeps its speed beside busy Python code in the same process, '
                      'e.g. nodes composed into one process) or thread (in the node\'s '
                      'process, sharing its GIL)',
                      {'additional_constraints': 'process or thread', 'read_only': True}, False),
    'use_ground_truth': (True, 'subscribe driver_profile/ground_truth to report errors '
                               '(never used by the fit)', {'read_only': True}, False),
    'diagnostics_period_s': (1.0, 'period of /diagnostics and estimator/status [s, wall]',
                             {'floating_point_range': float_range(0.05, 60.0),
                              'read_only': True}, False),
}
_FLOAT_PARAMETERS = double_parameters(_PARAMETERS)
#: Parameters that can change at run time.
RUNTIME_PARAMETERS = tuple(n for n, spec in _PARAMETERS.items() if spec[3])


def _engine_fit(*args, **kwargs):
    """Call :func:`steer_estimator.estimation.fit`, looked up at each call (tests replace it)."""
    return fit(*args, **kwargs)


def _time_msg(nanoseconds: int) -> Time:
    sec, nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def profile_message(record: ProfileRecord) -> DriverProfile:
    """Return the ``steer_msgs/DriverProfile`` of a :class:`ProfileRecord` (no math).

    ``header.stamp`` is :attr:`ProfileRecord.stamp` (the end of the hop's
    window); the accumulation's fields (``kind``, ``accumulated_s``,
    ``accumulated_windows``, ``stint_start``, ``change_statistic``,
    ``change_threshold``, ``change_dof``, ``driver_change``) are the record's
    ``kind``, ``since_s``, ``windows_pooled``, ``stint_start_ns``,
    ``statistic``, ``statistic_threshold``, ``statistic_dof`` and ``change``.
    """
    msg = DriverProfile()
    msg.header.stamp = _time_msg(record.stamp)
    msg.source = DriverProfile.SOURCE_ESTIMATE
    for field in ('model', 'method', 'vaf_torque', 'vaf_wheel_angle',
                  'vaf_closed_loop_torque', 'vaf_closed_loop_wheel_angle',
                  'vaf_closed_loop_lateral_error', 'std_inflation', 'sample_count',
                  'excitation_ok', 'fit_wall_time', 'identified_output'):
        setattr(msg, field, getattr(record, field))
    for field in ('parameter_names', 'values', 'standard_errors', 'unidentifiable',
                  'combination_names', 'combination_values',
                  'combination_standard_errors'):
        setattr(msg, field, list(getattr(record, field)))
    msg.window_start = _time_msg(record.window_start_ns)
    msg.window_end = _time_msg(record.window_end_ns)
    msg.fit_kind = (DriverProfile.FIT_GLOBAL if record.fit_kind == 'global'
                    else DriverProfile.FIT_WARM_START)
    for field in ('vehicle', 'reference_speed', 'speed_min', 'speed_max',
                  'excluded_samples'):
        setattr(msg, field, getattr(record, field))
    msg.determined = list(record.determined)
    msg.sensors = list(record.sensors)
    msg.kind = (DriverProfile.KIND_ACCUMULATED if record.kind == 'accumulated'
                else DriverProfile.KIND_WINDOW)
    msg.accumulated_s = float(record.since_s)
    msg.accumulated_windows = int(record.windows_pooled)
    msg.stint_start = _time_msg(record.stint_start_ns)
    msg.change_statistic = float(record.statistic)
    msg.change_threshold = float(record.statistic_threshold)
    msg.change_dof = int(record.statistic_dof)
    msg.driver_change = bool(record.change)
    return msg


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
        try:
            values = declare_parameter_table(self, _PARAMETERS)
            config = OnlineConfig.from_values(values)
        except (ValueError, TypeError, ParameterException) as exc:
            self.destroy_node()
            raise EstimatorConfigError(str(exc)) from None
        if values['fit_isolation'] not in FIT_ISOLATIONS:
            self.destroy_node()
            raise EstimatorConfigError(f"fit_isolation must be process or thread, got "
                                       f"{values['fit_isolation']!r}")
        self._values = values
        self._fit_process = FitProcess() if values['fit_isolation'] == 'process' else None
        if self._fit_process is not None:
            try:
                self._fit_process.launch()     # imports the engine while the window fills
            except FitProcessError as exc:
                self.get_logger().error(f'{exc}: the fits will try again')
        self._status_lock = threading.Lock()
        self._profile_pub = self.create_publisher(DriverProfile, PROFILE_TOPIC, PROFILE_QOS)
        self._window_profile_pub = self.create_publisher(DriverProfile, WINDOW_PROFILE_TOPIC,
                                                         PROFILE_QOS)
        self._status_pub = self.create_publisher(EstimatorStatus, STATUS_TOPIC, PROFILE_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self._core = OnlineEstimator(config, fit_function=self._fit_process or _engine_fit,
                                     logger=self.get_logger(),
                                     on_state=self._publish_status,
                                     on_profile=self._publish_profile,
                                     on_window_profile=self._publish_window_profile)
        self._subs = [
            self.create_subscription(ScalarStamped, topic,
                                     lambda msg, signal=signal: self._on_signal(signal, msg),
                                     SIGNAL_QOS)
            for signal, topic in ALL_SIGNAL_TOPICS.items()]
        if values['use_ground_truth']:
            self._truth_sub = self.create_subscription(DriverProfile, GROUND_TRUTH_TOPIC,
                                                       self._on_truth, PROFILE_QOS)
        self._diag_timer = self.create_timer(float(values['diagnostics_period_s']),
                                             self._on_diagnostics_timer,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        # Registered after the declarations (declare_parameter runs on-set callbacks too).
        self.add_pre_set_parameters_callback(self._on_pre_set_parameters)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._core.start()
        settings, window = config.fit_settings, config.window_config
        self.get_logger().info(
            f'method {settings.method}, {settings.model} model, output {settings.output}, '
            f'initial state {settings.initial_state}, window {window.window_s:g} s hop '
            f'{window.hop_s:g} s at {window.rate_hz:g} Hz, GA {settings.ga_population} x '
            f'{settings.ga_generations} seed {settings.seed}, min_vaf {config.min_vaf:g} %, '
            f'fits in a {values["fit_isolation"]}; vehicle {settings.vehicle.label}, speed '
            f'from vehicle/speed (else {settings.vehicle.V_x:g} m/s), sensors '
            f'{", ".join(settings.sensors) or "none"} where published')

    # the core's parts, for tests and tools
    @property
    def _window(self):
        return self._core.window

    @property
    def _settings(self):
        return self._core.settings

    @property
    def _policy(self):
        return self._core.policy

    # ------------------------------------------------------------------ configuration
    @staticmethod
    def _coerce(param: Parameter) -> Parameter:
        """Make an integer value for a double parameter a double (``ros2 param set ... 20``)."""
        return coerce_to_double(param, _FLOAT_PARAMETERS)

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
            config = OnlineConfig.from_values(values)
        except ValueError as exc:
            self.get_logger().warn(f'parameter change rejected: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        changed = [p.name for p in parameters if p.name in self._values
                   and self._values[p.name] != values[p.name]]
        self._core.reconfigure(config)
        self._values = values
        if changed:
            self.get_logger().info('changed ' + ', '.join(
                f'{name}={values[name]!r}' for name in changed))
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ messages in
    def _on_signal(self, signal: str, msg: ScalarStamped) -> None:
        stamp = _stamp_ns(msg.header.stamp)
        problem = SAMPLE_PROBLEMS.get(self._core.add_sample(signal, stamp, msg.value))
        if problem is not None:
            self.get_logger().warn(f'{ALL_SIGNAL_TOPICS[signal]} at {stamp * 1e-9:.3f} s: '
                                   f'{problem.format(value=msg.value)}',
                                   throttle_duration_sec=5.0)

    def _on_truth(self, msg: DriverProfile) -> None:
        self._core.add_truth(GroundTruth(
            _stamp_ns(msg.window_start), msg.model, dict(zip(msg.parameter_names, msg.values)),
            dict(zip(msg.combination_names, msg.combination_values))))

    # ------------------------------------------------------------------ messages out
    def _publish_profile(self, record: ProfileRecord) -> None:
        self._profile_pub.publish(profile_message(record))

    def _publish_window_profile(self, record: ProfileRecord) -> None:
        self._window_profile_pub.publish(profile_message(record))

    def _publish_status(self, _snapshot: Optional[StatusSnapshot] = None) -> None:
        # a fresh snapshot under the lock: the last status published is the newest state
        with self._status_lock:
            snapshot = self._core.status()
            msg = EstimatorStatus()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.state = snapshot.state
            msg.message = snapshot.message
            msg.buffered_samples = snapshot.buffered_samples
            msg.window_fill = snapshot.window_fill
            msg.fits_done = snapshot.fits_done
            msg.fits_rejected = snapshot.fits_rejected
            self._status_pub.publish(msg)

    def _diagnostic_status(self, report: DiagnosticReport) -> DiagnosticStatus:
        return DiagnosticStatus(
            level=bytes([report.level]), name=f'{self.get_name()}: {report.name}',
            message=report.message, hardware_id=self.get_fully_qualified_name(),
            values=[KeyValue(key=k, value=v) for k, v in report.values.items()])

    def _on_diagnostics_timer(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [self._diagnostic_status(report) for report in self._core.diagnostics()]
        self._diag_pub.publish(msg)
        self._publish_status()

    # ------------------------------------------------------------------ for tests and the demo
    def counters(self) -> dict:
        """Return a snapshot of the window statistics and the fit counters.

        :meth:`OnlineEstimator.counters`, including the buffer
        (``buffered_samples``, ``buffer_capacity``, ``fitting``), and the fit
        process: ``fit_process_pid`` (0 when none runs, or fits are in a thread)
        and ``fit_process_starts`` (more than one: it died or a fit was
        cancelled, and it was started again).
        """
        counts = self._core.counters()
        fit_process = self._fit_process
        counts['fit_process_pid'] = (fit_process.pid or 0) if fit_process is not None else 0
        counts['fit_process_starts'] = fit_process.starts if fit_process is not None else 0
        return counts

    def received_samples(self) -> Dict[str, int]:
        """Return the samples received per core signal (cheap; for pacing a loop)."""
        return self._core.received_samples()

    def idle(self) -> bool:
        """Whether no fit is running and no window is due right now."""
        return self._core.idle()

    def fitting(self) -> bool:
        """Whether a fit is running now (in the worker thread)."""
        return self._core.fitting()

    def wait_idle(self, timeout: float) -> bool:
        """Wait until a fit in progress ends and nothing is due (``True`` if so) [s]."""
        return self._core.wait_idle(timeout)

    def destroy_node(self):
        """Stop the fit worker (a running GA is cancelled) and the fit process, then destroy."""
        core = getattr(self, '_core', None)
        if core is not None:
            core.stop(timeout=30.0)
        fit_process = getattr(self, '_fit_process', None)
        if fit_process is not None:
            fit_process.close()
        return super().destroy_node()


def main(args: Optional[list] = None) -> int:
    """Run the estimator until Ctrl-C; return the exit code."""
    return run_node(EstimatorNode, (EstimatorConfigError,), 'estimator', args)


if __name__ == '__main__':
    sys.exit(main())
