"""ROS 2 node ``simulator``: closed-loop driving simulation on topics.

A thin adapter around :class:`steer_sim.simulation.ClosedLoopSimulation`.
All topic names are relative, so namespaces and remapping work.

Published
---------
``road/curvature``, ``vehicle/lateral_error``, ``steering/torque``, ``steering/wheel_angle``
    ``steer_msgs/ScalarStamped`` in 1/m, m, N m, rad; one message per
    simulated sample, ``header.stamp`` = simulated time of the sample.
    QoS :data:`steer_common.qos.SIGNAL_QOS` (best effort, volatile, keep last 1000).
``vehicle/speed``, ``vehicle/yaw_rate``, ``vehicle/heading_error``,
``vehicle/lateral_acceleration``
    The same, in m/s, rad/s, rad, m/s^2 (``publish_sensors``): what a car's CAN
    bus, ESC and lane camera give.  Every published signal carries seeded white
    noise (the ``*_noise`` parameters; defaults of a real car's sensors, 0:
    exact).
``driver_profile/ground_truth``
    ``steer_msgs/DriverProfile`` of the driver at the wheel (source
    ``ground_truth``, fit_kind ``none``), at start and whenever it changes
    (switch, ``driver`` or ``speed`` changed).  QoS
    :data:`steer_common.qos.PROFILE_QOS` (reliable, transient local, depth 10):
    a late subscriber gets the current truth.
``/diagnostics``
    ``diagnostic_msgs/DiagnosticArray`` about once a second (wall time).
    QoS :data:`steer_common.qos.DIAGNOSTICS_QOS`.
``/clock``
    ``rosgraph_msgs/Clock``, only with ``realtime_factor`` 0, once per sample
    before the sample's messages.  QoS :data:`steer_common.qos.CLOCK_QOS`.

Subscribed
----------
``steering/assist_torque``
    ``steer_msgs/ScalarStamped`` [N m], added to the steering-column torque,
    held for ``assist_timeout`` s of simulated time, then expired to zero.
    QoS :data:`steer_common.qos.SIGNAL_QOS` (best effort: matches best-effort
    and reliable publishers).

Time
----
Real time (``realtime_factor`` > 0): a steady-clock timer paces the steps so
that simulated time advances ``realtime_factor`` times as fast as wall time;
stamps are the node clock at start plus the simulated time.  When the
simulation falls more than 0.5 s (wall) behind, the backlog is dropped
(counted as a resync in the diagnostics), so stamps then lag the node clock.
As fast as possible (``realtime_factor`` 0): stamps are the simulated time
from 0, published on ``/clock`` so ``use_sim_time`` nodes follow; a timer
runs ``batch_size`` steps every 10 ms (wall), which bounds the throughput
(``batch_size`` * 100 samples/s) and never blocks the executor for long.

Lockstep (``lockstep``, as fast as possible only): a controller in the loop
(``steer_controller``'s ``controller``) answers every sample with an assist
torque stamped like it; the simulator steps the next sample as soon as that
answer arrives (and after ``LOCKSTEP_TIMEOUT`` s of wall time without one,
counted), so the assist always acts from the next sample on -- one sample of
latency, as in a synchronous simulator, whatever the machine's speed.  Only
the time the executor runs counts towards the timeout: a tick counts at most
``LOCKSTEP_STALL`` s, so a blocked executor (a fit holding the GIL, a loaded
machine) is not taken for a silent controller.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from typing import Dict, List, Optional

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from steer_model.profiles import DIFFERENT_DRIVER_NAME, simulator_profile_names
from steer_model.scenarios import scenario_names
from steer_msgs.msg import DriverProfile, ScalarStamped

from steer_common.parameter_ranges import float_range, int_range
from steer_common.qos import CLOCK_QOS, DIAGNOSTICS_QOS, PROFILE_QOS, SIGNAL_QOS
from steer_common.spin import run_node
from .simulation import (ClosedLoopSimulation, DEFAULT_WIND_LEVER_ARM, REALISTIC_NOISE,
                         RUNTIME_FIELDS, SensorNoise, SimulationConfig)

__all__ = ['SimulatorNode', 'SimulatorConfigError', 'main', 'SIGNAL_TOPICS', 'SENSOR_TOPICS']

#: Noise parameter -> SensorNoise field, unit.
NOISE_PARAMETERS = {f'{name}_noise': (name, unit) for name, unit in (
    ('curvature', '1/m'), ('lateral_error', 'm'), ('torque', 'N m'), ('wheel_angle', 'rad'),
    ('speed', 'm/s'), ('yaw_rate', 'rad/s'), ('heading_error', 'rad'),
    ('lateral_acceleration', 'm/s^2'))}

#: Sample field -> relative topic name of the four published signals.
SIGNAL_TOPICS = {
    'curvature': 'road/curvature',
    'lateral_error': 'vehicle/lateral_error',
    'torque': 'steering/torque',
    'wheel_angle': 'steering/wheel_angle',
}
#: The sensors' topics (``publish_sensors``).
SENSOR_TOPICS = {
    'speed': 'vehicle/speed',
    'yaw_rate': 'vehicle/yaw_rate',
    'heading_error': 'vehicle/heading_error',
    'lateral_acceleration': 'vehicle/lateral_acceleration',
}
ASSIST_TOPIC = 'steering/assist_torque'
GROUND_TRUTH_TOPIC = 'driver_profile/ground_truth'

#: Wall period of the as-fast-as-possible timer [s].
AFAP_PERIOD = 0.01
#: Shortest period of the real-time timer [s]; faster rates step several samples a tick.
MIN_REALTIME_PERIOD = 0.001
#: Longest a timer callback keeps stepping [s] (the executor is free after it).
MAX_TICK_WALL = 0.05
#: Lockstep: wall time [s] the simulator waits for the assist of a sample (while the
#: executor runs, see LOCKSTEP_STALL).
LOCKSTEP_TIMEOUT = 1.0
#: Lockstep: a timer tick counts at most this long [s] towards LOCKSTEP_TIMEOUT.  A longer
#: gap between ticks means the executor was blocked (a fit holding the GIL, a loaded
#: machine), and the answer may be waiting in a queue that was not taken yet.
LOCKSTEP_STALL = 0.1
#: Real-time backlog [s, wall] above which it is dropped (resync).
MAX_BACKLOG = 0.5
#: Diagnostics period [s, wall].
DIAGNOSTICS_PERIOD = 1.0
#: wait_for_subscribers: wall time [s] between the subscribers' match and the first sample
#: (the subscriber's side of the discovery completes a little later).
DISCOVERY_SETTLE = 0.25
#: set_hold: longest wall time [s] a hold pauses the simulation before it steps on.
HOLD_TIMEOUT = 5.0


class SimulatorConfigError(ValueError):
    """The simulator's start-up parameters are invalid (the reason is the message)."""


def _descriptors() -> Dict[str, tuple]:
    """Parameter name -> (default, ParameterDescriptor)."""
    profiles = ', '.join(simulator_profile_names())
    driver_text = (f'a closed-loop-stable profile ({profiles}), {DIFFERENT_DRIVER_NAME} '
                   '(two-point driver, not the cybernetic model) or explicit values '
                   'K_p=..,K_c=..,T_I=..,T_L=..,tau_p=..[,K_r=..,K_t=..]; unstable or '
                   'invalid drivers are rejected')
    return {
        'driver': ('smooth', ParameterDescriptor(
            description='driver at the wheel: ' + driver_text,
            additional_constraints='closed-loop stable at the current speed')),
        'scenario': ('mixed-road', ParameterDescriptor(
            description='driving scenario (road curvature, wind gusts); changing it at run '
                        'time takes effect from the next sample',
            additional_constraints='one of ' + ', '.join(scenario_names()))),
        'speed': (0.0, ParameterDescriptor(
            description='longitudinal speed V_x [m/s], constant; 0: the scenario\'s speed '
                        'profile (the *-speed scenarios, 10 to 30 m/s) or the vehicle\'s '
                        'default speed (25 m/s for the thesis\'s car); the drivers must stay '
                        'closed-loop stable at it',
            floating_point_range=float_range(0.0, 60.0))),
        'vehicle': ('', ParameterDescriptor(
            description='the car: a shipped vehicle (thesis-sedan, compact-hatchback) or the '
                        'path of a vehicle file (YAML/JSON, steer_model.vehicles); empty: '
                        'thesis-sedan', read_only=True)),
        'wind_lever_arm': (DEFAULT_WIND_LEVER_ARM, ParameterDescriptor(
            description='the wind gusts act this far ahead of the centre of gravity [m] (a '
                        'side wind\'s centre of pressure: a lateral force and a yaw moment); '
                        '0: at the centre of gravity', read_only=True,
            floating_point_range=float_range(-5.0, 5.0))),
        'publish_sensors': (True, ParameterDescriptor(
            description='also publish vehicle/speed, vehicle/yaw_rate, vehicle/heading_error '
                        'and vehicle/lateral_acceleration', read_only=True)),
        'remnant_std': (0.2, ParameterDescriptor(
            description='standard deviation of the driver remnant torque [N m] '
                        '(2 Hz low-passed noise); 0.2 is about 20 % of the torque variance '
                        'of the named drivers on mixed-road, like a real driver\'s',
            floating_point_range=float_range(0.0, 10.0))),
        'seed': (0, ParameterDescriptor(
            description='seed of the scenario (random road, gusts, remnant)',
            integer_range=int_range(0, 2 ** 31 - 1), read_only=True)),
        'duration': (0.0, ParameterDescriptor(
            description='simulated time to run [s]; 0 = forever. The node ends when done',
            floating_point_range=float_range(0.0, 1.0e9), read_only=True)),
        'rate_hz': (100.0, ParameterDescriptor(
            description='simulation (and publish) rate [Hz] of simulated time',
            floating_point_range=float_range(1.0, 10000.0), read_only=True)),
        'realtime_factor': (1.0, ParameterDescriptor(
            description='simulated seconds per wall second; 0 = as fast as possible with '
                        '/clock published (for use_sim_time nodes)',
            floating_point_range=float_range(0.0, 1000.0), read_only=True)),
        'batch_size': (10, ParameterDescriptor(
            description='as-fast-as-possible mode: samples simulated per 10 ms timer tick '
                        '(bounds the throughput to batch_size * 100 samples/s of wall time)',
            integer_range=int_range(1, 100000))),
        'wait_for_subscribers': (0, ParameterDescriptor(
            description='start simulating only when each of the four signal topics has at '
                        'least this many matched subscriptions (0 = start at once); useful '
                        'as fast as possible, where samples published before a subscriber '
                        'is discovered are lost',
            integer_range=int_range(0, 100), read_only=True)),
        'lockstep': (False, ParameterDescriptor(
            description='as fast as possible: step the next sample only when the assist '
                        'torque of the last one arrived (a controller in the loop; starts when '
                        'steering/assist_torque has a publisher, waits at most %g s wall per '
                        'sample)' % LOCKSTEP_TIMEOUT, read_only=True)),
        'switch_time': (0.0, ParameterDescriptor(
            description='simulated time [s] at which switch_driver takes the wheel; '
                        '0 = no switch. At run time it must lie in the future',
            floating_point_range=float_range(0.0, 1.0e9))),
        'switch_driver': ('', ParameterDescriptor(
            description="driver after the switch ('' = no switch): " + driver_text)),
        'assist_timeout': (0.2, ParameterDescriptor(
            description='an assist torque is held this long [s of simulated time] after the '
                        'last steering/assist_torque message, then it expires to zero',
            floating_point_range=float_range(0.001, 60.0))),
        **{name: (float(getattr(REALISTIC_NOISE, field)), ParameterDescriptor(
            description=f'standard deviation of the seeded white noise on the published '
                        f'{field} [{unit}]; 0: exact (the default is a real car\'s sensor)',
            floating_point_range=float_range(0.0, 100.0), read_only=True))
           for name, (field, unit) in NOISE_PARAMETERS.items()},
        'hands_off': (False, ParameterDescriptor(
            description='the human lets go of the wheel: the driver model no longer acts on '
                        'the steering column (and the torque sensor reads 0); only '
                        'steering/assist_torque steers (automated driving)')),
    }


def _time_msg(nanoseconds: int) -> Time:
    sec, nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


class SimulatorNode(Node):
    """The ``simulator`` node (see the module docstring).

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``,
        ``parameter_overrides``, ``namespace``, ``cli_args``, ...).

    Raises
    ------
    SimulatorConfigError
        When the start-up parameters are invalid or the driver is unstable.
    """

    def __init__(self, **kwargs):
        super().__init__('simulator', **kwargs)
        try:
            for name, (default, descriptor) in _descriptors().items():
                descriptor.name = name
                self.declare_parameter(name, default, descriptor)
            p = {name: self.get_parameter(name).value for name in _descriptors()}
            self._dt = 1.0 / p['rate_hz']
            noise = SensorNoise(**{field: float(p[name])
                                   for name, (field, _) in NOISE_PARAMETERS.items()})
            self._sim = ClosedLoopSimulation(SimulationConfig(
                driver=p['driver'], scenario=p['scenario'], speed=p['speed'],
                remnant_std=p['remnant_std'], seed=p['seed'], dt=self._dt,
                duration=p['duration'], switch_time=p['switch_time'],
                switch_driver=p['switch_driver'], assist_timeout=p['assist_timeout'],
                hands_off=p['hands_off'], vehicle=p['vehicle'],
                wind_lever_arm=p['wind_lever_arm'], noise=noise))
        except (ValueError, ParameterException) as exc:
            self.destroy_node()
            raise SimulatorConfigError(str(exc)) from None
        self._realtime_factor = float(p['realtime_factor'])
        self._batch_size = int(p['batch_size'])
        self._wait_for = int(p['wait_for_subscribers'])
        self._started = self._wait_for == 0 and not p['lockstep']
        if p['lockstep'] and self._realtime_factor > 0.0:
            self.destroy_node()
            raise SimulatorConfigError('lockstep needs realtime_factor 0 (as fast as possible)')
        self._lockstep = bool(p['lockstep'])
        self._awaiting_ns: Optional[int] = None   # lockstep: the sample whose assist is due
        self._awaiting_since = 0.0
        self._awaited = 0.0                       # lockstep: running time waited [s]
        self._last_tick = 0.0
        self._lockstep_timeouts = 0
        self._lock = threading.RLock()
        #: Set when ``duration`` has been simulated.
        self.finished = threading.Event()
        self._hold = None                 # in-process pacing (set_hold)
        self._held_since = None
        self._matched_since = None        # wall time the subscribers were first matched

        self._signal_pubs = {field: self.create_publisher(ScalarStamped, topic, SIGNAL_QOS)
                             for field, topic in SIGNAL_TOPICS.items()}
        self._sensor_pubs = ({field: self.create_publisher(ScalarStamped, topic, SIGNAL_QOS)
                              for field, topic in SENSOR_TOPICS.items()}
                             if p['publish_sensors'] else {})
        self._truth_pub = self.create_publisher(DriverProfile, GROUND_TRUTH_TOPIC, PROFILE_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self._clock_pub = (self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
                           if self._realtime_factor == 0.0 else None)
        self._assist_sub = self.create_subscription(ScalarStamped, ASSIST_TOPIC,
                                                    self._on_assist, SIGNAL_QOS)

        # Counters for the diagnostics.
        self._overruns = 0
        self._resyncs = 0
        self._assist_rejected = 0
        self._assist_messages = 0
        self._truths_published = 0
        self._last_stamp_ns = 0
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._wall_start = time.monotonic()
        self._diag_wall = self._wall_start
        self._diag_index = 0

        # Stamp origin: node clock at start (real time) or simulated time 0.
        self._stamp_origin_ns = (self.get_clock().now().nanoseconds
                                 if self._realtime_factor > 0.0 else 0)
        self._pace_origin = None    # wall time of sample _pace_index (set at the first tick)
        self._pace_index = 0
        self._truth_version = -1
        self._publish_ground_truth()

        if self._realtime_factor > 0.0:
            self._sample_wall = self._dt / self._realtime_factor
            period = max(self._sample_wall, MIN_REALTIME_PERIOD)
            self._timer = self.create_timer(period, self._on_realtime_tick, clock=self._steady)
        else:
            self._timer = self.create_timer(AFAP_PERIOD, self._on_afap_tick, clock=self._steady)
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics,
                                             clock=self._steady)
        # Registered after the declarations (declare_parameter runs these callbacks too).
        self.add_on_set_parameters_callback(self._on_set_parameters)

        mode = ('as fast as possible (publishing /clock)' if self._realtime_factor == 0.0
                else f'{self._realtime_factor:g}x real time')
        switch = (f', switch to {self._sim.config.switch_driver!r} at '
                  f'{self._sim.config.switch_time:g} s' if self._sim.switch_pending else '')
        duration = (f'{p["duration"]:g} s' if p['duration'] > 0 else 'forever')
        speed = ('its speed profile' if self._sim.varying_speed
                 else f'{self._sim.vehicle.V_x:g} m/s')
        noise = ('realistic sensor noise' if noise == REALISTIC_NOISE else
                 'sensor noise' if noise.any else 'no sensor noise')
        self.get_logger().info(
            f'driver {p["driver"]!r} on {p["scenario"]!r} at {speed}, vehicle '
            f'{self._sim.vehicle.label}, wind {p["wind_lever_arm"]:g} m ahead of the centre of '
            f'gravity, {noise}, {p["rate_hz"]:g} Hz, {mode}, {duration}{switch}')

    # ------------------------------------------------------------------ helpers
    @property
    def simulation(self) -> ClosedLoopSimulation:
        """The simulation core (for tests; hold no reference across steps)."""
        return self._sim

    def stamp_ns(self, t: float) -> int:
        """Header stamp [ns] of simulated time ``t``."""
        return self._stamp_origin_ns + int(round(t * 1e9))

    def _finish(self) -> None:
        if self.finished.is_set():
            return
        wall = time.monotonic() - self._wall_start
        self.get_logger().info(
            f'finished: {self._sim.t:g} s simulated ({self._sim.index} samples) in '
            f'{wall:.2f} s wall')
        self._timer.cancel()
        self.finished.set()
        self._publish_diagnostics()

    def _step_batch(self, count: int, deadline: float) -> int:
        """Simulate and publish up to ``count`` samples; return how many."""
        done = 0
        pubs = list(self._signal_pubs.items()) + list(self._sensor_pubs.items())
        with self._lock:
            sim = self._sim
            while done < count and not sim.done:
                sample = sim.step()
                stamp = _time_msg(self.stamp_ns(sample.t))
                if self._clock_pub is not None:
                    self._clock_pub.publish(ClockMsg(clock=stamp))
                for field, pub in pubs:
                    msg = ScalarStamped()
                    msg.header.stamp = stamp
                    msg.value = getattr(sample, field)
                    pub.publish(msg)
                done += 1
                if sim.truth_version != self._truth_version:
                    self._publish_ground_truth()
                if time.monotonic() > deadline:
                    break
            if done:
                self._last_stamp_ns = self.stamp_ns(sim.t - sim.dt)
            finished = sim.done
        if finished:
            self._finish()
        return done

    def _ready(self) -> bool:
        """Whether the simulation runs (``wait_for_subscribers`` satisfied)."""
        if self._started:
            return True
        matched = min(pub.get_subscription_count() for pub in self._signal_pubs.values())
        if matched < self._wait_for:
            self.get_logger().info(
                f'waiting for {self._wait_for} subscriber(s) on each signal topic '
                f'({matched} matched)', throttle_duration_sec=5.0)
            self._matched_since = None
            return False
        if self._wait_for:
            # Matched here is not yet matched there: the subscriber's side of the
            # discovery (and its subscriptions to the sensor topics) may lag by a few
            # milliseconds, and samples published before are lost. Settle first.
            now = time.monotonic()
            if self._matched_since is None:
                self._matched_since = now
            if now - self._matched_since < DISCOVERY_SETTLE:
                return False
        if self._lockstep and self.count_publishers(ASSIST_TOPIC) == 0:
            self.get_logger().info(f'lockstep: waiting for a publisher of {ASSIST_TOPIC}',
                                   throttle_duration_sec=5.0)
            return False
        self._started = True
        self.get_logger().info(f'{matched} subscriber(s) matched: starting')
        if self._realtime_factor > 0.0:
            # real-time stamps start at the node clock when the simulation starts
            self._stamp_origin_ns = self.get_clock().now().nanoseconds
            self._publish_ground_truth()
        return True

    def _first_tick(self) -> None:
        """Start the wall-clock bookkeeping at the first simulated sample."""
        now = time.monotonic()
        self._wall_start = now
        self._diag_wall = now
        self._pace_origin = now

    def set_hold(self, hold) -> None:
        """Pace an in-process loop: ``hold()`` true pauses stepping (as fast as possible).

        A loop that runs the simulator and its consumer in one executor
        (``steer_bringup``'s demo, tests) passes a callable that says the
        consumer is behind -- for example more than half a history depth of
        samples published but not yet received -- so that a slow machine
        slows the simulation instead of losing samples.  ``None`` removes it.
        """
        self._hold = hold

    @property
    def published_samples(self) -> int:
        """Samples simulated and published so far."""
        return self._sim.index

    def _on_afap_tick(self) -> None:
        if not self._ready():
            return
        if self._hold is not None and self._hold():
            now = time.monotonic()
            if self._held_since is None:
                self._held_since = now
            if now - self._held_since < HOLD_TIMEOUT:
                return
            self.get_logger().warn(f'held for more than {HOLD_TIMEOUT:g} s: stepping on',
                                   throttle_duration_sec=5.0)
        else:
            self._held_since = None
        if self._pace_origin is None:
            self._first_tick()
        if self._lockstep:
            now = time.monotonic()
            with self._lock:
                awaiting = self._awaiting_ns
                if awaiting is not None:
                    # a tick after a stall counts LOCKSTEP_STALL at most: the answer may
                    # be in a queue that the blocked executor has not taken yet
                    waited = now - max(self._awaiting_since, self._last_tick)
                    self._awaited += min(max(waited, 0.0), LOCKSTEP_STALL)
                awaited = self._awaited
            self._last_tick = now
            if awaiting is not None:
                if awaited < LOCKSTEP_TIMEOUT:
                    return
                self._lockstep_timeouts += 1
                self.get_logger().warn(
                    f'lockstep: no assist torque for the sample of {awaiting * 1e-9:.2f} s in '
                    f'{LOCKSTEP_TIMEOUT:g} s: stepping on', throttle_duration_sec=5.0)
            self._lockstep_step()
            return
        self._step_batch(self._batch_size, time.monotonic() + MAX_TICK_WALL)

    def _lockstep_step(self) -> None:
        """Lockstep: step one sample and wait for its assist."""
        if self._step_batch(1, math.inf):
            with self._lock:
                self._awaiting_ns = None if self._sim.done else self._last_stamp_ns
                self._awaiting_since = time.monotonic()
                self._awaited = 0.0

    def _on_realtime_tick(self) -> None:
        if not self._ready():
            return
        if self._pace_origin is None:
            self._first_tick()
        now = time.monotonic()
        due = int((now - self._pace_origin) / self._sample_wall) + 1 - self._pace_index
        if due <= 0:
            return
        backlog = (due - 1) * self._sample_wall
        if backlog > MAX_BACKLOG:
            self._resyncs += 1
            self.get_logger().warn(
                f'{backlog:.2f} s behind real time: dropping the backlog '
                f'(the simulation cannot keep {self._realtime_factor:g}x real time)',
                throttle_duration_sec=5.0)
            self._pace_origin = now
            self._pace_index = 0
            due = 1
        elif backlog > 2.0 * max(self._sample_wall, MIN_REALTIME_PERIOD):
            self._overruns += 1
        self._pace_index += self._step_batch(due, now + MAX_TICK_WALL)

    # ------------------------------------------------------------------ callbacks
    def _on_assist(self, msg: ScalarStamped) -> None:
        self._assist_messages += 1
        answered = False
        try:
            with self._lock:
                self._sim.set_assist(msg.value)
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                answered = self._awaiting_ns is not None and stamp >= self._awaiting_ns
                if answered:
                    self._awaiting_ns = None
        except ValueError as exc:
            self._assist_rejected += 1
            self.get_logger().warn(f'ignoring assist torque: {exc}', throttle_duration_sec=5.0)
        if answered and self._lockstep and not self.finished.is_set():
            self._lockstep_step()

    def _on_set_parameters(self, parameters: List[Parameter]) -> SetParametersResult:
        # Descriptors (type, range, read_only) were checked by rclpy already.
        # This is the only on-set callback and the last one called, so applying
        # the change here is atomic: rclpy stores the values right after it.
        changes = {}
        batch_size = None
        for param in parameters:
            if param.name in RUNTIME_FIELDS:
                changes[param.name] = param.value
            elif param.name == 'batch_size':
                batch_size = int(param.value)
        try:
            with self._lock:
                self._sim.reconfigure(**changes)
                if batch_size is not None:
                    self._batch_size = batch_size
                if self._sim.truth_version != self._truth_version:
                    self._publish_ground_truth()
        except ValueError as exc:
            self.get_logger().warn(f'parameter change rejected: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        if changes:
            self.get_logger().info('changed ' + ', '.join(
                f'{k}={v!r}' for k, v in changes.items()))
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ publishing
    def _publish_ground_truth(self) -> None:
        with self._lock:
            truth = self._sim.ground_truth()
            self._truth_version = self._sim.truth_version
        msg = DriverProfile()
        # stamp = window_start = window_end: the truth from this simulated time on
        msg.header.stamp = _time_msg(self.stamp_ns(truth.since))
        msg.source = DriverProfile.SOURCE_GROUND_TRUTH
        msg.model = truth.model
        msg.parameter_names = list(truth.parameter_names)
        msg.values = list(truth.values)
        msg.standard_errors = [0.0] * len(truth.values)
        msg.unidentifiable = [False] * len(truth.values)
        msg.combination_names = list(truth.combination_names)
        msg.combination_values = list(truth.combination_values)
        msg.combination_standard_errors = [0.0] * len(truth.combination_values)
        msg.vaf_torque = math.nan
        msg.vaf_wheel_angle = math.nan
        msg.window_start = msg.header.stamp
        msg.window_end = msg.header.stamp
        msg.sample_count = 0
        msg.excitation_ok = False
        msg.fit_wall_time = 0.0
        msg.fit_kind = DriverProfile.FIT_NONE
        msg.identified_output = ''
        msg.method = ''
        msg.vaf_closed_loop_torque = math.nan
        msg.vaf_closed_loop_wheel_angle = math.nan
        msg.vaf_closed_loop_lateral_error = math.nan
        msg.std_inflation = 1.0
        msg.vehicle = truth.vehicle
        msg.reference_speed = float(truth.speed)
        msg.speed_min = 10.0 if truth.varying_speed else float(truth.speed)
        msg.speed_max = 30.0 if truth.varying_speed else float(truth.speed)
        # not an estimate: no kind, no data, no change test; the stint from since on
        msg.kind = ''
        msg.accumulated_s = 0.0
        msg.accumulated_windows = 0
        msg.stint_start = msg.header.stamp
        msg.change_statistic = math.nan
        msg.change_threshold = math.nan
        msg.change_dof = 0
        msg.driver_change = False
        self._truth_pub.publish(msg)
        self._truths_published += 1
        pairs = zip(truth.combination_names, truth.combination_values)
        combinations = ''.join(f', {n}={v:.4g}' for n, v in pairs)
        self.get_logger().info(f'ground truth: driver {truth.driver!r} ({truth.model}) '
                               f'since {truth.since:g} s{combinations}')

    def counters(self) -> dict:
        """Return a snapshot of the counters, for the tests, the demo and the soak.

        ``samples`` is the number of simulated samples (each one message on
        every signal topic and, as fast as possible, on ``/clock``);
        ``truths_published`` the ground-truth messages (start, switches,
        changes); the rest as in the diagnostics.
        """
        with self._lock:
            sim = self._sim
            return {'samples': sim.index, 'sim_time_s': sim.t, 'driver': sim.driver_text,
                    'switch_pending': sim.switch_pending,
                    'truths_published': self._truths_published,
                    'assist_messages': self._assist_messages,
                    'assist_rejected': self._assist_rejected,
                    'assist_expirations': sim.assist_expirations,
                    'lockstep_timeouts': self._lockstep_timeouts,
                    'overruns': self._overruns, 'resyncs': self._resyncs,
                    'finished': self.finished.is_set()}

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        with self._lock:
            sim = self._sim
            index = sim.index
            t = sim.t
            driver = sim.driver_text
            model = sim.ground_truth().model
            assist_active = sim.assist_active()
            assist = sim.assist_torque
            expired = sim.assist_expired
            expirations = sim.assist_expirations
            switch = ('pending at %g s' % sim.config.switch_time if sim.switch_pending
                      else 'done at %g s' % sim.switched_at if sim.switched else 'none')
            config = sim.config
        wall = max(now - self._diag_wall, 1e-9)
        steps = index - self._diag_index
        self._diag_wall = now
        self._diag_index = index
        step_rate = steps / wall
        achieved = steps * self._dt / wall
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: closed-loop simulation'
        status.hardware_id = self.get_fully_qualified_name()
        target = self._realtime_factor
        if self.finished.is_set():
            status.level = DiagnosticStatus.OK
            status.message = f'finished after {t:g} s simulated'
        elif not self._started:
            status.level = DiagnosticStatus.OK
            status.message = f'waiting for {self._wait_for} subscriber(s) per signal topic'
        elif target > 0.0 and achieved < 0.9 * target:
            status.level = DiagnosticStatus.WARN
            status.message = (f'slower than real time: x{achieved:.2f} of x{target:g} '
                              f'({step_rate:.1f} steps/s)')
        else:
            status.level = DiagnosticStatus.OK
            status.message = (f'running {driver}: {step_rate:.1f} steps/s, '
                              f'x{achieved:.2f} real time')
        values = {
            'sim_time_s': f'{t:.3f}',
            'samples': str(index),
            'step_rate_hz': f'{step_rate:.1f}',
            'configured_rate_hz': f'{1.0 / self._dt:g}',
            'realtime_factor_achieved': f'{achieved:.3f}',
            'realtime_factor_target': ('as fast as possible' if target == 0.0
                                       else f'{target:g}'),
            'driver': driver,
            'driver_model': model,
            'scenario': config.scenario,
            'vehicle': sim.vehicle.label,
            'speed_mps': ('the scenario\'s profile' if sim.varying_speed
                          else f'{sim.vehicle.V_x:g}'),
            'switch': switch,
            'assist_active': str(assist_active),
            'assist_torque_nm': f'{assist:g}',
            'assist_expired': str(expired),
            'assist_expirations': str(expirations),
            'assist_messages': str(self._assist_messages),
            'assist_rejected': str(self._assist_rejected),
            'overruns': str(self._overruns),
            'resyncs': str(self._resyncs),
            'lockstep': str(self._lockstep),
            'lockstep_timeouts': str(self._lockstep_timeouts),
            'finished': str(self.finished.is_set()),
        }
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = _time_msg(self._last_stamp_ns if index else self.stamp_ns(0.0))
        msg.status = [status]
        self._diag_pub.publish(msg)


def main(args: Optional[list] = None) -> int:
    """Run the simulator until ``duration`` is simulated or Ctrl-C; return the exit code."""
    return run_node(SimulatorNode, (SimulatorConfigError,), 'simulator', args, until_finished=True)


if __name__ == '__main__':
    sys.exit(main())
