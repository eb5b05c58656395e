"""ROS 2 node ``controller``: a driver profile steering, automated or shared.

A thin adapter over :class:`steer_controller.core.HumanLikeController` (the
math, the modes and every safety rule live there): parameters in, samples
aligned by stamp, the assist torque and diagnostics out.  Topic names are
relative (namespaces and remapping work) except ``/diagnostics``.

Subscribed
----------
``road/curvature`` [1/m], ``vehicle/lateral_error`` [m], ``steering/wheel_angle`` [rad]
    ``steer_msgs/ScalarStamped``, :data:`steer_common.qos.SIGNAL_QOS`; a sample
    is stepped when all three of its stamp have arrived, in stamp order.
``vehicle/speed`` [m/s], ``vehicle/yaw_rate`` [rad/s], ``vehicle/heading_error`` [rad],
``vehicle/lateral_acceleration`` [m/s^2] (optional)
    The same type and QoS; each sample is stepped with the newest value of
    each received within ``input_timeout_s`` (sample-and-hold: a sample does
    not wait for them).  The model runs at the measured speed (else at the
    ``speed`` parameter, else the vehicle's default); a profile identified at
    one speed assists only within ``speed_band`` of it.
``driver_profile``
    ``steer_msgs/DriverProfile`` (the estimator's), :data:`steer_common.qos.PROFILE_QOS`;
    ignored when the parameter ``profile`` gives a fixed one.

Published
---------
``steering/assist_torque``
    ``steer_msgs/ScalarStamped`` [N m], one per stepped sample (stamped like it),
    :data:`steer_common.qos.SIGNAL_QOS`; while the inputs are silent, the
    fading assist every ``input_timeout_s``.
``/diagnostics``
    ``diagnostic_msgs/DiagnosticArray`` every ``diagnostics_period_s`` (wall):
    status ``controller`` (mode, profile, fade, limits, refusals, counters;
    ``mismatch``: why the profile kept does not suit the driver now estimated,
    when a refused profile faded the assist).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from typing import Dict, List, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from steer_common.parameter_ranges import (coerce_to_double, declare_parameter_table,
                                           double_parameters, float_range)
from steer_common.qos import DIAGNOSTICS_QOS, PROFILE_QOS, SIGNAL_QOS
from steer_common.spin import run_node
from steer_model.vehicles import VehicleFileError, load_vehicle
from steer_msgs.msg import DriverProfile, ScalarStamped

from .core import ControllerSettings, HumanLikeController, MODES
from .profile import Profile, ProfileError, load_profile, profile_from_message, \
    profile_from_text

__all__ = ['ControllerNode', 'ControllerConfigError', 'SIGNAL_TOPICS', 'ASSIST_TOPIC',
           'PROFILE_TOPIC', 'main']

#: Signal name -> relative topic.
SIGNAL_TOPICS = {'curvature': 'road/curvature', 'lateral_error': 'vehicle/lateral_error',
                 'wheel_angle': 'steering/wheel_angle'}
#: The optional signals (held: the newest value is used).
OPTIONAL_TOPICS = {'speed': 'vehicle/speed', 'yaw_rate': 'vehicle/yaw_rate',
                   'heading_error': 'vehicle/heading_error',
                   'lateral_acceleration': 'vehicle/lateral_acceleration'}
ASSIST_TOPIC = 'steering/assist_torque'
PROFILE_TOPIC = 'driver_profile'
#: Incomplete stamps kept at most (samples whose other signals never came).
MAX_PENDING = 1000


class ControllerConfigError(ValueError):
    """The controller's start-up parameters are invalid (the reason is the message)."""


#: name -> (default, description, extra descriptor fields, changeable at run time)
_PARAMETERS = {
    'mode': ('shared', 'automated (the controller steers alone: hands off) or shared (haptic '
                       'shared control: assist = authority x the controller\'s torque)',
             {'additional_constraints': 'automated or shared'}, True),
    'authority': (0.5, 'shared mode: share of the controller\'s torque applied',
                  {'floating_point_range': float_range(0.0, 1.0)}, True),
    'min_damping': (0.04, 'smallest damping ratio of the loop (the profile alone; shared: the '
                          'driver plus the assist at every authority up to authority); a '
                          'profile or an authority below it is refused',
                    {'floating_point_range': float_range(0.0, 1.0)}, True),
    'blend_s': (2.0, 'a new profile is crossfaded in over this long [s]',
                {'floating_point_range': float_range(0.0, 60.0)}, True),
    'max_torque': (5.0, 'largest assist torque [N m]',
                   {'floating_point_range': float_range(0.001, 100.0)}, True),
    'max_torque_rate': (50.0, 'largest rate of change of the assist [N m/s]',
                        {'floating_point_range': float_range(0.001, 10000.0)}, True),
    'profile_timeout_s': (60.0, 'a profile older than this (its stamp against the sample '
                                'time) fades the assist to zero [s]; 0 = never stale',
                          {'floating_point_range': float_range(0.0, 1.0e6)}, True),
    'input_timeout_s': (0.2, 'a silence of the inputs this long fades the assist to zero and '
                             'restarts the controller [s]',
                        {'floating_point_range': float_range(0.001, 60.0)}, True),
    'fade_s': (0.5, 'time of a fade of the assist to zero or back [s]',
               {'floating_point_range': float_range(0.0, 60.0)}, True),
    'profile': ('', 'a fixed profile instead of the driver_profile topic: a steer-fit JSON, '
                    'a DriverProfile YAML/JSON file, a driver name or K_p=..,K_c=..,...; '
                    '\'\' = from the topic', {}, True),
    'rate_hz': (100.0, 'sample rate of the inputs [Hz]',
                {'floating_point_range': float_range(1.0, 10000.0), 'read_only': True}, False),
    'vehicle': ('', 'the car: a shipped vehicle (thesis-sedan, compact-hatchback) or the path '
                    'of a vehicle file; empty: thesis-sedan', {'read_only': True}, False),
    'speed': (0.0, 'vehicle speed V_x [m/s] when vehicle/speed is not published; 0: the '
                   'vehicle\'s default speed',
              {'floating_point_range': float_range(0.0, 60.0), 'read_only': True}, False),
    'speed_band': (0.15, 'a profile identified at one speed assists only within this relative '
                         'band around that speed (when the speed is measured)',
                   {'floating_point_range': float_range(0.0, 1.0)}, True),
    'diagnostics_period_s': (1.0, 'period of /diagnostics [s, wall]',
                             {'floating_point_range': float_range(0.05, 60.0),
                              'read_only': True}, False),
}
_FLOAT_PARAMETERS = double_parameters(_PARAMETERS)


def _stamp_s(stamp) -> float:
    return int(stamp.sec) + 1e-9 * int(stamp.nanosec)


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class ControllerNode(Node):
    """The ``controller`` node (see the module docstring).

    Raises
    ------
    ControllerConfigError
        When the start-up parameters are invalid.
    """

    def __init__(self, **kwargs):
        super().__init__('controller', **kwargs)
        try:
            values = declare_parameter_table(self, _PARAMETERS)
            settings = self._settings(values)
            fixed = self._fixed_profile(values['profile'])
            self._core = HumanLikeController(settings)
            if fixed is not None:
                reason = self._core.set_profile(fixed)
                if reason is not None:
                    raise ValueError(f'profile {values["profile"]!r} refused: {reason}')
        except (ValueError, TypeError, ParameterException) as exc:
            self.destroy_node()
            raise ControllerConfigError(str(exc)) from None
        self._values = values
        self._fixed = fixed is not None
        self._lock = threading.Lock()
        self._pending: Dict[int, Dict[str, float]] = {}
        self._last_stamp_ns: Optional[int] = None
        self._last_wall = time.monotonic()
        self._counts = {'received': 0, 'late': 0, 'dropped_pending': 0, 'published': 0,
                        'profiles_received': 0, 'idle_steps': 0}
        self._received = {signal: 0 for signal in SIGNAL_TOPICS}
        self._last_output = None
        self._assist_pub = self.create_publisher(ScalarStamped, ASSIST_TOPIC, SIGNAL_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self._subs = [self.create_subscription(
            ScalarStamped, topic, lambda msg, signal=signal: self._on_signal(signal, msg),
            SIGNAL_QOS) for signal, topic in SIGNAL_TOPICS.items()]
        self._held: Dict[str, tuple] = {}      # optional signal -> (stamp ns, value)
        self._subs += [self.create_subscription(
            ScalarStamped, topic, lambda msg, signal=signal: self._on_optional(signal, msg),
            SIGNAL_QOS) for signal, topic in OPTIONAL_TOPICS.items()]
        self._profile_sub = self.create_subscription(DriverProfile, PROFILE_TOPIC,
                                                     self._on_profile, PROFILE_QOS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_timer = self.create_timer(float(values['diagnostics_period_s']),
                                             self._publish_diagnostics, clock=steady)
        self._idle_timer = self.create_timer(float(values['input_timeout_s']), self._on_idle,
                                             clock=steady)
        self.add_pre_set_parameters_callback(lambda ps: [self._coerce(p) for p in ps])
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f'mode {settings.mode} (authority {settings.authority:g}), profile '
            f'{values["profile"] or "from " + PROFILE_TOPIC}, limits {settings.max_torque:g} N m, '
            f'{settings.max_torque_rate:g} N m/s, blend {settings.blend_s:g} s')

    # ------------------------------------------------------------------ configuration
    @staticmethod
    def _coerce(param: Parameter) -> Parameter:
        return coerce_to_double(param, _FLOAT_PARAMETERS)

    @staticmethod
    def _settings(values: dict) -> ControllerSettings:
        if values['mode'] not in MODES:
            raise ValueError(f'unknown mode {values["mode"]!r}: expected automated or shared')
        return ControllerSettings(
            mode=values['mode'], authority=float(values['authority']),
            blend_s=float(values['blend_s']), max_torque=float(values['max_torque']),
            max_torque_rate=float(values['max_torque_rate']),
            profile_timeout_s=float(values['profile_timeout_s']),
            input_timeout_s=float(values['input_timeout_s']), fade_s=float(values['fade_s']),
            min_damping=float(values['min_damping']),
            dt=1.0 / float(values['rate_hz']), vehicle=ControllerNode._vehicle(values),
            speed_band=float(values['speed_band']))

    @staticmethod
    def _vehicle(values: dict):
        try:
            vehicle = load_vehicle(str(values['vehicle']).strip() or None).parameters
        except VehicleFileError as error:
            raise ValueError(f'vehicle: {error}') from None
        speed = float(values['speed'])
        if speed < 0:
            raise ValueError(f'speed must not be negative, got {speed:g}')
        return vehicle.replace(V_x=speed) if speed > 0 else vehicle

    @staticmethod
    def _fixed_profile(text: str) -> Optional[Profile]:
        text = (text or '').strip()
        if not text:
            return None
        try:
            if text.endswith(('.json', '.jsonl', '.yaml', '.yml')):
                return load_profile(text)
            return profile_from_text(text)
        except ProfileError as error:
            raise ValueError(f'profile: {error}') from None

    def _on_set_parameters(self, parameters: List[Parameter]) -> SetParametersResult:
        values = dict(self._values)
        for param in parameters:
            if param.name in values:
                values[param.name] = param.value
        try:
            settings = self._settings(values)
            fixed = self._fixed_profile(values['profile']) \
                if values['profile'] != self._values['profile'] else None
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        with self._lock:
            # the profile that will steer is checked under the new settings: a mode or
            # authority at which it and the driver together are unstable is refused
            reason = self._core.reconfigure(settings, fixed)
            if reason is not None:
                what = 'profile' if fixed is not None else 'settings'
                return SetParametersResult(successful=False, reason=f'{what} refused: {reason}')
            self._fixed = bool(values['profile'].strip())
            self._values = values
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ intake
    def _on_profile(self, msg: DriverProfile) -> None:
        self._counts['profiles_received'] += 1
        if self._fixed or msg.source != DriverProfile.SOURCE_ESTIMATE:
            return
        try:
            profile = profile_from_message(msg)
        except ProfileError as error:
            with self._lock:
                self._core.counters['profiles_refused'] += 1
                self._core.last_refusal = str(error)
            self.get_logger().warn(f'profile refused: {error}', throttle_duration_sec=5.0)
            return
        with self._lock:
            was_mismatched = bool(self._core.mismatch)
            reason = self._core.set_profile(profile)
            mismatch = self._core.mismatch
        if reason is not None:
            self.get_logger().warn(f'profile of {_stamp_s(msg.header.stamp):.2f} s refused, '
                                   f'keeping the last good one: {reason}')
        if mismatch and not was_mismatched:
            self.get_logger().warn(f'assist fading: {mismatch}')
        elif was_mismatched and not mismatch:
            self.get_logger().info('the profile kept suits the driver estimated again: '
                                   'assist fading in')

    def _on_signal(self, signal: str, msg: ScalarStamped) -> None:
        stamp = _stamp_ns(msg.header.stamp)
        ready = []
        with self._lock:
            self._counts['received'] += 1
            self._received[signal] += 1
            if self._last_stamp_ns is not None and stamp <= self._last_stamp_ns and \
                    self._last_stamp_ns - stamp < 1_000_000_000:
                self._counts['late'] += 1          # older than the last stepped sample
                return
            entry = self._pending.setdefault(stamp, {})
            entry[signal] = float(msg.value)
            if len(entry) == len(SIGNAL_TOPICS):
                # step every complete stamp up to this one, in order
                for key in sorted(k for k in self._pending if k <= stamp):
                    values = self._pending.pop(key)
                    if len(values) == len(SIGNAL_TOPICS):
                        ready.append((key, values))
                    else:
                        self._counts['dropped_pending'] += 1
            while len(self._pending) > MAX_PENDING:
                self._pending.pop(min(self._pending))
                self._counts['dropped_pending'] += 1
            outputs = []
            for key, values in ready:
                held = self._held_values(key)
                output = self._core.step(key * 1e-9, values['curvature'],
                                         values['lateral_error'], values['wheel_angle'],
                                         held.pop('speed', None), **held)
                self._last_stamp_ns = key
                self._last_output = output
                outputs.append((key, output))
            if ready:
                self._last_wall = time.monotonic()
        for key, output in outputs:
            self._publish(key, output.assist_torque)

    def _on_optional(self, signal: str, msg: ScalarStamped) -> None:
        with self._lock:
            self._received[signal] = self._received.get(signal, 0) + 1
            self._held[signal] = (_stamp_ns(msg.header.stamp), float(msg.value))

    def _held_values(self, stamp_ns: int) -> Dict[str, float]:
        """Return the newest value of each optional signal received within input_timeout_s."""
        timeout = int(self._core.settings.input_timeout_s * 1e9)
        return {signal: value for signal, (stamp, value) in self._held.items()
                if abs(stamp_ns - stamp) <= timeout}

    def _on_idle(self) -> None:
        """Fade the assist while the inputs are silent (published every input_timeout_s)."""
        with self._lock:
            timeout = self._core.settings.input_timeout_s
            if self._last_stamp_ns is None or time.monotonic() - self._last_wall < timeout:
                return
            output = self._core.idle()
            self._counts['idle_steps'] += 1
            self._last_output = output
            stamp = self._last_stamp_ns
        self._publish(stamp, output.assist_torque)

    def _publish(self, stamp_ns: int, value: float) -> None:
        msg = ScalarStamped()
        msg.header.stamp.sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        msg.header.stamp.nanosec = nanosec
        msg.value = float(value)
        self._assist_pub.publish(msg)
        self._counts['published'] += 1

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        with self._lock:
            core = self._core
            settings = core.settings
            output = self._last_output
            profile = core.profile
            values = {
                'mode': settings.mode, 'authority': f'{settings.authority:g}',
                'profile': (profile.source if profile is not None else 'none'),
                'profile_fixed': str(self._fixed),
                'shared_authority_limit': f'{core.authority_limit:.3g}',
                'gain': f'{output.gain:.3f}' if output else '0',
                'assist_torque_nm': f'{output.assist_torque:.4g}' if output else '0',
                'driver_torque_nm': (f'{output.driver_torque:.4g}' if output and
                                     math.isfinite(output.driver_torque) else 'nan'),
                'blending': str(output.blending) if output else 'False',
                'last_refusal': core.last_refusal or 'none',
                'mismatch': core.mismatch or 'none',
                'vehicle': settings.vehicle.label,
                'profile_speed': ('any (K_p, K_c, K_r determined)' if profile is not None
                                  and profile.speed_independent else
                                  f'{(profile.reference_speed or settings.vehicle.V_x):.3g} '
                                  f'm/s +- {100 * settings.speed_band:.0f} %'
                                  if profile is not None else 'none'),
                'speed_fade': core.speed_reason or 'none',
                'measured': ', '.join(sorted(self._held)) or 'none',
            }
            values.update({k: str(v) for k, v in core.counters.items()})
            values.update({k: str(v) for k, v in self._counts.items()})
            reason = output.reason if output else 'no input yet'
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: assist'
        status.hardware_id = self.get_fully_qualified_name()
        if profile is None:
            status.level = DiagnosticStatus.WARN
            status.message = 'no profile: assist zero'
        elif reason:
            status.level = DiagnosticStatus.WARN
            status.message = f'assist faded: {reason}'
        else:
            status.level = DiagnosticStatus.OK
            status.message = f'{settings.mode} with {profile.source}'
        if values['last_refusal'] != 'none' and status.level == DiagnosticStatus.OK:
            status.message += f' (a profile was refused: {values["last_refusal"]})'
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        self._diag_pub.publish(msg)

    def counters(self) -> dict:
        """Return a snapshot of the counters, for the tests, the demo and the soak.

        Besides the core's and the node's counters: ``received_<signal>`` per
        input topic and ``pending``, the stamps waiting for their other
        signals (at most :data:`MAX_PENDING`).
        """
        with self._lock:
            result = dict(self._core.counters)
            result.update(self._counts)
            result.update({f'received_{signal}': n for signal, n in self._received.items()})
            result['pending'] = len(self._pending)
            result['last_refusal'] = self._core.last_refusal
            return result


def main(args: Optional[list] = None) -> int:
    """Run the controller until Ctrl-C; return the exit code."""
    return run_node(ControllerNode, (ControllerConfigError,), 'controller', args)


if __name__ == '__main__':
    sys.exit(main())
