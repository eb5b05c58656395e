"""``steer-demo``: the simulator and the estimator in one loop, the estimate beside the truth.

Runs the ``simulator`` and the ``estimator`` nodes together in one process
(two nodes on one executor, as a launch file would run two processes) on a
scenario with a driver switch, as fast as possible by default
(``--realtime`` for real time).  Prints one line per published profile (the
window's end in simulated time, the fit kind, the VAF and every identifiable
quantity with its error against the ground truth), finishes by itself when
the drive is over and the last window is fitted, and writes a PNG of the
estimates over time with the truth as step lines and the switch marked.

``--accumulate`` (the default): the estimator pools the information of the
current driver's windows (its ``accumulate`` parameter,
:mod:`steer_estimator.accumulate`): ``driver_profile`` carries the
accumulated profile, ``driver_profile/window`` each window's own fit.  The
table has both (``pool`` and ``global``/``warm`` rows), the summary says how
close each is to the truth before and after the switch, and the plot shows
the accumulated profile (line, 2-sigma band) over the window fits (markers).

Only topics connect the nodes: the estimator sees exactly what it would see
from a separate simulator process.

``--control``: the simulator, the estimator and the ``controller`` of
``steer_controller`` in one loop (:func:`run_control_loop`).  The human
drives alone until the first profile is published (with ``--accumulate``,
the default, the accumulated profile of the first pooled window); the
controller takes that profile (and each later one) at once, in shared mode (assist =
``authority`` x its torque, the human keeps steering); ``--shared`` seconds
later the human lets go of the wheel (the simulator's ``hands_off``) and the
controller steers alone (``mode`` automated, the last profile pinned, since a
hands-off human gives no torque to estimate from).  The simulator runs in
lockstep with the controller (one sample of latency).  The plot shows the
wheel angle, the torques and the lateral error of the loop over the human's
own noise-free drive of the same road (same seed: the same bends and gusts);
in the human phase the loop differs from it by the remnant alone, the
yardstick for the shared and automated phases.

Executor.  The estimator fits in its own worker thread, so the callbacks
(simulator timer, signal subscriptions) need no second executor thread.  A
``SingleThreadedExecutor`` is used: measured here (2 cores, 20 s simulated at
``batch_size`` 3), rclpy's ``MultiThreadedExecutor`` took 29 s instead of
6.7 s and its subscriptions lost 25 % of the samples (1448 of 2000 arrived),
the single-threaded one none.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from typing import Callable, Dict, List, Optional

from steer_common.spin import quiet_stop, stop_requested

__all__ = ['main', 'run_loop', 'run_control_loop', 'LoopResult', 'ControlResult']

#: Identifiable quantities of the full model, in display order.
QUANTITIES = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L', 'tau_p')


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='steer-demo',
        description='Closed-loop simulator + online estimator in one process: prints the '
                    'estimate beside the ground truth as it converges and plots it.')
    parser.add_argument('--realtime', action='store_true',
                        help='run the simulator in real time (default: as fast as possible)')
    parser.add_argument('--duration', type=float, default=150.0,
                        help='simulated time [s] (default 150)')
    parser.add_argument('--scenario', default='mixed-road',
                        help='scenario (default mixed-road: random bends and wind gusts)')
    parser.add_argument('--driver', default='smooth', help='driver at the start (smooth)')
    parser.add_argument('--switch-driver', default='tight',
                        help='driver after the switch (tight)')
    parser.add_argument('--switch-time', type=float, default=60.0,
                        help='simulated time of the switch [s] (60; 0 = no switch)')
    parser.add_argument('--remnant', type=float, default=0.2,
                        help='driver remnant std [N m] (default 0.2, the simulator\'s: about '
                             '20 %% of the torque variance, like a real driver)')
    parser.add_argument('--seed', type=int, default=1, help='scenario seed (1)')
    parser.add_argument('--window', type=float, default=None,
                        help='window_s [s] (30; with --control 60)')
    parser.add_argument('--hop', type=float, default=None,
                        help='hop_s [s] (5; with --control 10)')
    parser.add_argument('--output', default='both', choices=('torque', 'wheel_angle', 'both'),
                        help='identified output (both)')
    parser.add_argument('--method', default='closed-loop', choices=('closed-loop', 'thesis'),
                        help='estimation method (closed-loop)')
    parser.add_argument('--population', type=int, default=0,
                        help='GA population (0: the method\'s default)')
    parser.add_argument('--generations', type=int, default=0,
                        help='GA generations (0: the method\'s default)')
    parser.add_argument('--fit-seed', type=int, default=0, help='GA seed (0)')
    parser.add_argument('--min-vaf', type=float, default=50.0, help='min_vaf [%%] (50)')
    parser.add_argument('--accumulate', action=argparse.BooleanOptionalAction, default=True,
                        help='the estimator pools the current driver\'s windows (its accumulate '
                             'parameter) and detects the switch; --no-accumulate: each '
                             'window\'s own fit only (default: --accumulate)')
    parser.add_argument('--fit-isolation', default='process', choices=('process', 'thread'),
                        help='the estimator\'s fit_isolation: process (its default: fits in a '
                             'child process, not sharing this process\'s GIL with the '
                             'simulator) or thread')
    parser.add_argument('--batch-size', type=int, default=3,
                        help='as fast as possible: samples per 10 ms tick (3: about 3x real '
                             'time, so that most hops get a fit on two cores)')
    parser.add_argument('--control', action='store_true',
                        help='the controller in the loop too: shared control from the first '
                             'profile on, then automated (hands off); no driver switch')
    parser.add_argument('--authority', type=float, default=0.5,
                        help='--control: the controller\'s authority in shared mode (0.5)')
    parser.add_argument('--shared', type=float, default=40.0,
                        help='--control: simulated seconds of shared control before the '
                             'human lets go (40)')
    parser.add_argument('--plot', default=None,
                        help='PNG to write (default out/demo_profile.png, with --control '
                             'out/demo_control.png; "" = none)')
    parser.add_argument('--verbose', action='store_true',
                        help='also the nodes\' info logs (default: warnings and errors only)')
    return parser


class LoopResult:
    """What a loop run produced (the monitor's records)."""

    def __init__(self):
        self.profiles: List[dict] = []     # one per profile on driver_profile (accumulate,
        #                                    the estimator's default: the accumulated ones)
        self.windows: List[dict] = []      # accumulate: window fits (driver_profile/window)
        self.truths: List[dict] = []       # ground-truth changes
        self.counters: dict = {}
        self.wall_time = 0.0
        self.sim_wall_time = 0.0
        self.timed_out = False

    @property
    def origin(self) -> float:
        """Stamp [s] of simulated time 0 (the first truth; 0 as fast as possible)."""
        return self.truths[0]['since'] if self.truths else 0.0


def _stamp(t) -> float:
    return t.sec + t.nanosec * 1e-9


def _profile_record(msg) -> dict:
    values = dict(zip(msg.parameter_names, msg.values))
    stds = dict(zip(msg.parameter_names, msg.standard_errors))
    unidentifiable = dict(zip(msg.parameter_names, msg.unidentifiable))
    quantities = {}
    for name, value, std in zip(msg.combination_names, msg.combination_values,
                                msg.combination_standard_errors):
        quantities[name] = (value, std)
    for name in msg.parameter_names:
        if unidentifiable[name] or (msg.model == 'full' and name in ('K_p', 'K_c', 'K_r', 'K_t')):
            continue
        quantities[name] = (values[name], stds[name])
    # an accumulated profile: window_start is the driver's stint start, window_end the newest
    # pooled window's end
    return {'t': _stamp(msg.window_end), 'start': _stamp(msg.window_start), 'kind': msg.fit_kind,
            'vaf_torque': msg.vaf_torque, 'vaf_wheel_angle': msg.vaf_wheel_angle,
            'quantities': quantities, 'fit_wall_time': msg.fit_wall_time,
            'model': msg.model, 'output': msg.identified_output,
            'profile_kind': msg.kind or 'window', 'accumulated_s': msg.accumulated_s,
            'windows_pooled': msg.accumulated_windows, 'driver_change': msg.driver_change}


def _truth_record(msg) -> dict:
    quantities = dict(zip(msg.parameter_names, msg.values))
    quantities.update(zip(msg.combination_names, msg.combination_values))
    return {'since': _stamp(msg.window_start), 'model': msg.model, 'quantities': quantities}


def truth_at(truths: List[dict], t: float) -> Optional[dict]:
    """Return the ground truth in force at simulated time ``t``."""
    current = None
    for truth in truths:
        if truth['since'] <= t + 1e-9:
            current = truth
    return current


#: An accumulated profile's ``start`` after a driver change is the stamp of the last sample
#: before the new driver's stint (the end of the last window that passed the change test);
#: its data begin one sample (10 ms at the simulator's 100 Hz) later.
STINT_SLACK_S = 0.015


def _data_start(profile: dict) -> float:
    """Return the first stamp [s] a profile's data may hold (see :data:`STINT_SLACK_S`)."""
    slack = STINT_SLACK_S if profile.get('profile_kind') == 'accumulated' else 0.0
    return profile['start'] + slack


def format_row(profile: dict, truths: List[dict], origin: float = 0.0) -> str:
    """Format a table line: time, kind, VAF, each quantity and its error against the truth."""
    truth = truth_at(truths, profile['t'])
    changed = truth is not None and truth['since'] > _data_start(profile) + 1e-9
    vaf = [v for v in (profile['vaf_torque'], profile['vaf_wheel_angle']) if math.isfinite(v)]
    cells = []
    for name, (value, std) in profile['quantities'].items():
        cell = f'{name} {value:.4g}'
        if math.isfinite(std):
            cell += f'±{std:.2g}'
        if truth is not None and name in truth['quantities'] and not changed:
            reference = truth['quantities'][name]
            cell += f' ({(value - reference) / reference * 100:+.1f}%'
            if math.isfinite(std) and std > 0:
                cell += f', {(value - reference) / std:+.1f}σ'
            cell += ')'
        elif changed:
            cell += ' (switch in window)'
        cells.append(cell)
    kind = {'global': 'global', 'warm_start': 'warm'}.get(profile['kind'], profile['kind'])
    if profile.get('profile_kind') == 'accumulated':
        kind = 'pool'
        tail = (f'  [{profile["windows_pooled"]} windows, {profile["accumulated_s"]:.0f} s of '
                f'this driver' + ('; driver change detected' if profile['driver_change'] else '')
                + ']')
    else:
        tail = f'  [{profile["fit_wall_time"]:.2f} s]'
    vaf_text = '/'.join(f'{v:.2f}' for v in vaf)
    # a pool has no VAF of its own (its message carries the newest window's)
    vaf_cell = (' ' * 19 if profile.get('profile_kind') == 'accumulated'
                else f'VAF {vaf_text:>11s} %')
    return (f'{profile["t"] - origin:7.1f} s  {kind:6s}  {vaf_cell}  '
            + '  '.join(cells) + tail)


def format_truth(truth: dict, origin: float = 0.0) -> str:
    """Format the line announcing a ground truth."""
    cells = '  '.join(f'{name} {truth["quantities"][name]:.4g}' for name in QUANTITIES
                      if name in truth['quantities'])
    return f'  truth from {truth["since"] - origin:.1f} s ({truth["model"]}): {cells}'


def run_loop(*, duration: float = 150.0, scenario: str = 'mixed-road', driver: str = 'smooth',
             switch_driver: str = 'tight', switch_time: float = 60.0, remnant: float = 0.2,
             seed: int = 1, realtime: bool = False, batch_size: int = 3,
             estimator_parameters: Optional[Dict[str, object]] = None,
             context=None, on_profile=None, on_truth=None, on_window=None, log_level=None,
             timeout: float = 600.0) -> LoopResult:
    """Run simulator + estimator in one executor until the drive is over and fitted.

    Parameters
    ----------
    estimator_parameters : dict, optional
        Parameter overrides of the estimator (``window_s``, ``population``, ...).
    context : rclpy.context.Context, optional
        An initialised context (tests use a private one); ``None``: the
        default context, initialised and shut down here.
    on_profile, on_truth, on_window : callable, optional
        Called with each record (see :class:`LoopResult`) as it arrives
        (``on_window``: a window's own fit on ``driver_profile/window``, with
        the estimator's ``accumulate`` on).
    timeout : float
        Wall-time limit [s]; the loop stops (and says so) when it is reached.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from steer_msgs.msg import DriverProfile
    from steer_common.qos import PROFILE_QOS, SIGNAL_DEPTH
    from steer_sim.simulator_node import SimulatorNode

    from steer_estimator.estimator_node import EstimatorNode, GROUND_TRUTH_TOPIC, PROFILE_TOPIC, \
        WINDOW_PROFILE_TOPIC

    own_context = context is None
    if own_context:
        rclpy.init()
        context = rclpy.get_default_context()
        if stop_requested():    # SIGINT/SIGTERM before rclpy's handlers were installed
            context.try_shutdown()
    result = LoopResult()
    lock = threading.Lock()
    nodes = []
    executor = None
    try:
        overrides = dict(estimator_parameters or {})
        estimator = EstimatorNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()])
        nodes.append(estimator)
        sim_parameters = {
            'driver': driver, 'scenario': scenario, 'remnant_std': float(remnant),
            'seed': int(seed), 'duration': float(duration),
            'realtime_factor': 1.0 if realtime else 0.0, 'batch_size': int(batch_size),
            'wait_for_subscribers': 1,
        }
        if switch_time > 0 and switch_driver:
            sim_parameters.update(switch_time=float(switch_time), switch_driver=switch_driver)
        simulator = SimulatorNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in sim_parameters.items()])
        nodes.append(simulator)
        # One executor runs both: on a loaded machine the estimator's callbacks fall
        # behind the simulator's timer, and beyond the topics' history depth samples
        # would be lost. The simulator waits while half a depth is unread.
        simulator.set_hold(lambda: simulator.published_samples - min(
            estimator.received_samples().values()) > SIGNAL_DEPTH // 2)
        if log_level is not None:
            for node in nodes:
                node.get_logger().set_level(log_level)
        monitor = Node('demo_monitor', context=context)
        nodes.append(monitor)

        def keep_profiles(records, callback):
            def profile_cb(msg):
                record = _profile_record(msg)
                with lock:
                    records.append(record)
                if callback is not None:
                    callback(record, result)
            return profile_cb

        def truth_cb(msg):
            record = _truth_record(msg)
            with lock:
                if any(t['since'] == record['since'] for t in result.truths):
                    return
                last = result.truths[-1] if result.truths else None
                if last is not None and last['quantities'] == record['quantities'] \
                        and last['model'] == record['model'] and record['since'] > last['since']:
                    # the same driver, restamped (real time: when the simulation starts)
                    result.truths[-1] = record
                    return
                result.truths.append(record)
                result.truths.sort(key=lambda t: t['since'])
            if on_truth is not None:
                on_truth(record, result)

        monitor.create_subscription(DriverProfile, PROFILE_TOPIC,
                                    keep_profiles(result.profiles, on_profile), PROFILE_QOS)
        monitor.create_subscription(DriverProfile, GROUND_TRUTH_TOPIC, truth_cb, PROFILE_QOS)
        if estimator.get_parameter('accumulate').value:     # its default
            monitor.create_subscription(DriverProfile, WINDOW_PROFILE_TOPIC,
                                        keep_profiles(result.windows, on_window), PROFILE_QOS)
        executor = SingleThreadedExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
        start = time.monotonic()
        deadline = start + timeout
        while context.ok() and not simulator.finished.is_set():
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                break
        result.sim_wall_time = time.monotonic() - start
        # let the estimator take the last samples and fit the last due window
        settle = time.monotonic() + 1.0
        while context.ok() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > settle and estimator.idle() and \
                    estimator.wait_idle(0.2):
                # a last spin so that the monitor gets the last profile
                end = time.monotonic() + 0.3
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.05)
                if estimator.idle():
                    break
        result.wall_time = time.monotonic() - start
        result.counters = estimator.counters()
        result.timed_out = time.monotonic() > deadline
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        for node in reversed(nodes):
            node.destroy_node()
        if own_context:
            rclpy.try_shutdown()
    return result


class ControlResult(LoopResult):
    """What a ``--control`` run produced: the loop's signals beside the human's own drive.

    Attributes
    ----------
    signals : dict of numpy.ndarray
        The loop as the topics carried it, one entry per simulated sample:
        ``t`` [s], ``curvature`` [1/m], ``lateral_error`` [m], ``torque``
        (the human's) [N m], ``wheel_angle`` [rad], ``assist_torque`` [N m]
        (the controller's, applied from the next sample on).
    reference : dict of numpy.ndarray
        The human's own drive of the same road alone (same seed: the same bends
        and gusts) without remnant -- what the human means to steer: ``t``,
        ``lateral_error``, ``torque``, ``wheel_angle``.  In the human phase the
        loop differs from it by the remnant alone: that phase's VAF is the
        yardstick of the others.
    alone : dict of numpy.ndarray
        The same with the loop's remnant: the human driving alone, the
        baseline of the human's torque (equal to the loop before the
        controller takes over).
    shared_from, automated_from : float or None
        Simulated time [s] the controller took over in shared mode (its first
        profile) and in automated mode (hands off).
    pinned : str
        The profile the automated phase drove with (``K_p=..,...``).
    """

    def __init__(self):
        super().__init__()
        self.signals: Dict[str, object] = {}
        self.reference: Dict[str, object] = {}
        self.alone: Dict[str, object] = {}
        self.shared_from: Optional[float] = None
        self.automated_from: Optional[float] = None
        self.pinned = ''
        self.controller_counters: dict = {}
        self.simulator_lockstep_timeouts = 0

    def phase(self, name: str):
        """Boolean mask of the samples of phase ``human``, ``shared`` or ``automated``."""
        t = self.signals['t']
        inf = float('inf')
        shared = self.shared_from if self.shared_from is not None else inf
        automated = self.automated_from if self.automated_from is not None else inf
        if name == 'human':
            return t < shared
        if name == 'shared':
            return (t >= shared) & (t < automated)
        if name == 'automated':
            return t >= automated
        raise ValueError(f'unknown phase {name!r}')


def _profile_text(names, values) -> str:
    return ','.join(f'{n}={v:.6g}' for n, v in zip(names, values))


def run_control_loop(*, duration: float = 150.0, scenario: str = 'mixed-road',
                     driver: str = 'smooth', remnant: float = 0.2, seed: int = 1,
                     authority: float = 0.5, shared_s: float = 40.0,
                     estimator_parameters: Optional[Dict[str, object]] = None,
                     controller_parameters: Optional[Dict[str, object]] = None,
                     pause_for_first_fit: bool = True, context=None, on_profile=None,
                     on_phase=None, log_level=None, timeout: float = 900.0) -> ControlResult:
    """Run simulator + estimator + controller until the drive is over (see ``--control``).

    Parameters
    ----------
    authority : float
        The controller's authority in shared mode, 0 .. 1.
    shared_s : float
        Simulated seconds of shared control before the human lets go.
    estimator_parameters, controller_parameters : dict, optional
        Parameter overrides of the two nodes.
    pause_for_first_fit : bool
        The drive waits (the simulator is not spun) while the first window
        is fitted, so that the controller takes over at the end of the first
        window on any machine; later fits run while the car drives, as they
        would in a real car.
    on_phase : callable, optional
        Called with ``(phase, t, result)`` when the controller takes over
        (``'shared'``) and when the human lets go (``'automated'``).
    timeout : float
        Wall-time limit [s].
    """
    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from steer_common.qos import PROFILE_QOS, SIGNAL_QOS
    from steer_controller.controller_node import ASSIST_TOPIC, ControllerNode
    from steer_msgs.msg import DriverProfile, ScalarStamped
    from steer_sim.simulation import ClosedLoopSimulation, SimulationConfig
    from steer_sim.simulator_node import SIGNAL_TOPICS, SimulatorNode

    from steer_estimator.estimator_node import EstimatorNode, PROFILE_TOPIC

    if not 0.0 <= authority <= 1.0:
        raise ValueError(f'authority must be in [0, 1], got {authority!r}')
    if not shared_s > 0:
        raise ValueError(f'the shared phase must be positive, got {shared_s!r} s')
    own_context = context is None
    if own_context:
        rclpy.init()
        context = rclpy.get_default_context()
        if stop_requested():    # SIGINT/SIGTERM before rclpy's handlers were installed
            context.try_shutdown()
    result = ControlResult()
    records = {name: {} for name in list(SIGNAL_TOPICS) + ['assist_torque']}
    last_estimate = {}
    nodes = []
    executor = None
    try:
        estimator = EstimatorNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in (estimator_parameters or {}).items()])
        nodes.append(estimator)
        controller = ControllerNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in dict(
                {'mode': 'shared', 'authority': float(authority)},
                **(controller_parameters or {})).items()])
        nodes.append(controller)
        sim_parameters = {'driver': driver, 'scenario': scenario, 'remnant_std': float(remnant),
                          'seed': int(seed), 'duration': float(duration),
                          'realtime_factor': 0.0, 'lockstep': True,
                          'wait_for_subscribers': 2}
        simulator = SimulatorNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in sim_parameters.items()])
        nodes.append(simulator)
        if log_level is not None:
            for node in nodes:
                node.get_logger().set_level(log_level)
        monitor = Node('demo_monitor', context=context)
        nodes.append(monitor)

        def keep(name):
            def callback(msg):
                records[name][msg.header.stamp.sec * 1_000_000_000 +
                              msg.header.stamp.nanosec] = msg.value
            return callback

        for name, topic in list(SIGNAL_TOPICS.items()) + [('assist_torque', ASSIST_TOPIC)]:
            monitor.create_subscription(ScalarStamped, topic, keep(name), SIGNAL_QOS)

        def profile_cb(msg):
            record = _profile_record(msg)
            result.profiles.append(record)
            last_estimate.update(names=list(msg.parameter_names), values=list(msg.values))
            if on_profile is not None:
                on_profile(record, result)

        monitor.create_subscription(DriverProfile, PROFILE_TOPIC, profile_cb, PROFILE_QOS)
        executor = SingleThreadedExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
        start = time.monotonic()
        deadline = start + timeout
        paused = False
        while context.ok() and not simulator.finished.is_set():
            executor.spin_once(timeout_sec=0.05)
            t = simulator.simulation.t
            if pause_for_first_fit and result.shared_from is None and not paused and \
                    not result.profiles and estimator.fitting():
                executor.remove_node(simulator)
                paused, paused_at = True, time.monotonic()
            elif paused and not estimator.fitting():
                # the fit is over: resume once the controller has had its say on the
                # profile (or there is none: the window was rejected)
                seen = controller.counters()
                if seen['profiles_accepted'] or seen['profiles_refused'] or \
                        estimator.counters().get('fits_rejected', 0) or \
                        time.monotonic() - paused_at > 30.0:
                    executor.add_node(simulator)
                    paused = False
            if result.shared_from is None and controller.counters()['profiles_accepted']:
                result.shared_from = t
                if on_phase is not None:
                    on_phase('shared', t, result)
            if result.shared_from is not None and result.automated_from is None and \
                    t >= result.shared_from + shared_s and last_estimate:
                # the human lets go: a hands-off human gives no torque to estimate from,
                # so the controller keeps the last profile (pinned, never stale)
                result.pinned = _profile_text(last_estimate['names'], last_estimate['values'])
                outcome = controller.set_parameters([
                    Parameter('profile', value=result.pinned),
                    Parameter('mode', value='automated')])
                if not all(r.successful for r in outcome):
                    raise RuntimeError('the controller refused automated mode: ' +
                                       '; '.join(r.reason for r in outcome))
                simulator.set_parameters([Parameter('hands_off', value=True)])
                result.automated_from = t
                if on_phase is not None:
                    on_phase('automated', t, result)
            if time.monotonic() > deadline:
                break
        result.sim_wall_time = time.monotonic() - start
        # the last samples' messages
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        result.wall_time = time.monotonic() - start
        result.counters = estimator.counters()
        result.controller_counters = controller.counters()
        result.timed_out = time.monotonic() > deadline
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        for node in reversed(nodes):
            node.destroy_node()
        if own_context:
            rclpy.try_shutdown()
    stamps = sorted(set(records['wheel_angle']).intersection(*(
        records[n] for n in SIGNAL_TOPICS)))
    result.signals = {'t': np.array(stamps, dtype=float) * 1e-9}
    for name in list(SIGNAL_TOPICS) + ['assist_torque']:
        result.signals[name] = np.array([records[name].get(k, 0.0) for k in stamps])
    # the human's own drives of the road: without remnant (what the human means to steer)
    # and with the loop's remnant (the human's effort alone)
    from steer_sim.simulation import DEFAULT_WIND_LEVER_ARM, REALISTIC_NOISE
    for key, std in (('reference', 0.0), ('alone', float(remnant))):
        # as the simulator node drives (a real car's sensors, the wind ahead of the CG)
        sim = ClosedLoopSimulation(SimulationConfig(driver=driver, scenario=scenario,
                                                    remnant_std=std, seed=int(seed),
                                                    duration=float(duration), speed=0.0,
                                                    noise=REALISTIC_NOISE,
                                                    wind_lever_arm=DEFAULT_WIND_LEVER_ARM))
        rows = []
        while not sim.done:
            sample = sim.step()
            rows.append((sample.t, sample.lateral_error, sample.torque, sample.wheel_angle))
        rows = np.array(rows)
        setattr(result, key, {'t': rows[:, 0], 'lateral_error': rows[:, 1],
                              'torque': rows[:, 2], 'wheel_angle': rows[:, 3]})
    return result


def control_summary(result: ControlResult, authority: float) -> List[str]:
    """Summarize each phase of a ``--control`` run against the human's noise-free drive."""
    import numpy as np
    from steer_estimator.metrics import vaf

    lines = []
    sig, ref = result.signals, result.reference
    n = min(sig['t'].size, ref['t'].size)
    for phase in ('human', 'shared', 'automated'):
        mask = result.phase(phase)[:n]
        if mask.sum() < 100:
            lines.append(f'  {phase}: not reached')
            continue
        span = f'{sig["t"][:n][mask][0]:.1f}-{sig["t"][:n][mask][-1]:.1f} s'
        wheel = vaf(ref['wheel_angle'][:n][mask], sig['wheel_angle'][:n][mask])
        lateral = vaf(ref['lateral_error'][:n][mask], sig['lateral_error'][:n][mask])
        human = float(np.sqrt(np.mean(sig['torque'][:n][mask] ** 2)))
        alone = float(np.sqrt(np.mean(result.alone['torque'][:n][mask] ** 2)))
        assist = float(np.sqrt(np.mean(sig['assist_torque'][:n][mask] ** 2)))
        text = (f'  {phase:9s} {span:>13s}: wheel-angle VAF {wheel:6.2f} %, lateral-error '
                f'VAF {lateral:6.2f} % against the human\'s noise-free drive; max |lateral error| '
                f'{np.max(np.abs(sig["lateral_error"][:n][mask])):.3f} m; human torque rms '
                f'{human:.3f} N m (alone {alone:.3f}), assist rms {assist:.3f} N m')
        if phase == 'shared' and alone > 0:
            # noise-free the help takes authority/(1+authority) of the human's torque
            # (tests/test_control.py); the remnant is the human's own and is not taken
            text += (f'; the help took {100 * (1 - human / alone):.0f} % of the human\'s '
                     f'torque (noise-free {100 * authority / (1 + authority):.0f} %; the '
                     f'remnant stays the human\'s)')
        lines.append(text)
    return lines


def plot_control(result: ControlResult, path: str, title: str = '') -> None:
    """Write the wheel angle, torques and lateral error of a ``--control`` run to ``path``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    sig, ref = result.signals, result.reference
    fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True)
    panels = ((axes[0], 'wheel_angle', 180.0 / np.pi, 'wheel angle [deg]'),
              (axes[2], 'lateral_error', 1.0, 'lateral error [m]'))
    for ax, name, scale, label in panels:
        ax.plot(ref['t'], ref[name] * scale, color='k', lw=1.0,
                label='the human alone, noise-free')
        ax.plot(sig['t'], sig[name] * scale, color='tab:red', lw=0.9, alpha=0.85,
                label='the loop (human, then shared, then the controller)')
        ax.set_ylabel(label)
    ax = axes[1]
    ax.plot(ref['t'], ref['torque'], color='k', lw=0.8, label='human torque, alone, noise-free')
    ax.plot(sig['t'], sig['torque'], color='tab:blue', lw=0.8, alpha=0.8,
            label='human torque, in the loop')
    ax.plot(sig['t'], sig['assist_torque'], color='tab:orange', lw=0.9,
            label='controller torque (assist)')
    ax.set_ylabel('torque [N m]')
    end = float(sig['t'][-1]) if sig['t'].size else 1.0
    spans = (('human', 0.0, result.shared_from, 'white'),
             ('shared', result.shared_from, result.automated_from, 'tab:green'),
             ('automated', result.automated_from, end, 'tab:purple'))
    for ax in axes:
        for label, lo, hi, color in spans:
            if lo is None or color == 'white':
                continue
            ax.axvspan(lo, hi if hi is not None else end, color=color, alpha=0.08)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc='upper left')
    for label, lo, hi, _ in spans:
        if lo is not None:
            axes[0].text(lo + 1.0, 1.0, label, transform=axes[0].get_xaxis_transform(),
                         va='bottom', fontsize=8)
    axes[-1].set_xlabel('simulated time [s]')
    fig.suptitle(title or 'the controller individualized online: human, shared, automated')
    fig.tight_layout()
    directory = os.path.dirname(path)
    if directory:
        os.makedirs(directory, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_profiles(result: LoopResult, path: str, switch_time: float = 0.0,
                  title: str = '') -> None:
    """Write the estimates over time (truth as step lines, the switch marked) to ``path``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    pooled = [p for p in result.profiles if p.get('profile_kind') == 'accumulated']
    fits = result.windows if pooled else result.profiles
    everything = list(fits) + pooled
    names = [n for n in QUANTITIES if any(n in p['quantities'] for p in everything)]
    names += sorted({n for p in everything for n in p['quantities']} - set(names))
    panels = len(names) + 1
    columns = 2
    rows = -(-panels // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(11, 2.3 * rows), sharex=True,
                             squeeze=False)
    flat = axes.ravel()
    origin = result.origin
    end = max([p['t'] - origin for p in everything] + [switch_time + 1.0, 1.0])
    for ax, name in zip(flat, names):
        for kind, marker, label in (('global', 's', 'global fit'),
                                    ('warm_start', 'o', 'warm start')):
            points = [p for p in fits if p['kind'] == kind and name in p['quantities']]
            if not points:
                continue
            t = [p['t'] - origin for p in points]
            v = [p['quantities'][name][0] for p in points]
            e = [p['quantities'][name][1] for p in points]
            e = [x if math.isfinite(x) else 0.0 for x in e]
            ax.errorbar(t, v, yerr=e, fmt=marker, ms=4, capsize=2, label=label,
                        color='tab:red' if kind == 'global' else 'tab:blue')
        _plot_pool(ax, [p for p in pooled if name in p['quantities']], name, origin)
        steps_t, steps_v = [], []
        for i, truth in enumerate(result.truths):
            if name not in truth['quantities']:
                continue
            until = (result.truths[i + 1]['since'] - origin if i + 1 < len(result.truths)
                     else end)
            steps_t += [truth['since'] - origin, until]
            steps_v += [truth['quantities'][name]] * 2
        if steps_t:
            ax.plot(steps_t, steps_v, 'k-', lw=1.5, label='truth')
        if switch_time > 0:
            ax.axvline(switch_time, color='tab:gray', ls='--', lw=1)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    ax = flat[len(names)]
    for key, label, color in (('vaf_torque', 'VAF torque', 'tab:green'),
                              ('vaf_wheel_angle', 'VAF wheel angle', 'tab:purple')):
        points = [(p['t'] - origin, p[key]) for p in fits if math.isfinite(p[key])]
        if points:
            ax.plot(*zip(*points), '.-', label=label, color=color)
    if switch_time > 0:
        ax.axvline(switch_time, color='tab:gray', ls='--', lw=1, label='driver switch')
    ax.set_ylabel('VAF [%]')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc='lower left')
    for extra in flat[len(names) + 1:]:
        extra.set_visible(False)
    for ax in flat[max(0, len(names) + 1 - columns):len(names) + 1]:
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.set_xlabel('end of window, simulated time [s]')
    flat[0].legend(fontsize=7, loc='best')
    fig.suptitle(title or ('window fits (markers, 1-sigma bars)'
                           + (', accumulated profile (line, 2-sigma band)' if pooled else '')
                           + ' vs ground truth (black)'))
    fig.tight_layout()
    directory = os.path.dirname(path)
    if directory:
        os.makedirs(directory, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_pool(ax, pooled: List[dict], name: str, origin: float) -> None:
    """Draw the accumulated profile of ``name``: a line per stint, its 2-sigma band."""
    stints: List[List[dict]] = []
    for profile in pooled:
        if not stints or profile['start'] != stints[-1][-1]['start']:
            stints.append([])
        stints[-1].append(profile)
    for number, stint in enumerate(stints):
        t = [p['t'] - origin for p in stint]
        v = [p['quantities'][name][0] for p in stint]
        e = [2.0 * p['quantities'][name][1] if math.isfinite(p['quantities'][name][1])
             else 0.0 for p in stint]
        ax.fill_between(t, [a - b for a, b in zip(v, e)], [a + b for a, b in zip(v, e)],
                        color='tab:orange', alpha=0.25, step='post', lw=0)
        ax.step(t, v, where='post', color='tab:orange', lw=1.8,
                label='accumulated' if number == 0 else None)


def _summary(result: LoopResult, switch_time: float, profiles: Optional[List[dict]] = None,
             what: str = '') -> List[str]:
    """Summarize the accuracy of the last profile before and after the switch."""
    lines = []
    origin = result.origin
    profiles = result.profiles if profiles is None else profiles
    if switch_time > 0:
        phases = [('before the switch', lambda p: p['t'] - origin <= switch_time),
                  ('after the switch', lambda p: _data_start(p) - origin >= switch_time)]
    else:
        phases = [('last profile', lambda p: True)]
    for label, keep in phases:
        candidates = [p for p in profiles if keep(p)]
        label = f'{what} {label}' if what else label
        if not candidates:
            lines.append(f'  {label}: no profile published')
            continue
        last = candidates[-1]
        truth = truth_at(result.truths, last['t'])
        if truth is None:
            continue
        errors = {n: (v - truth['quantities'][n]) / truth['quantities'][n] * 100
                  for n, (v, _) in last['quantities'].items() if n in truth['quantities']}
        z = {n: (v - truth['quantities'][n]) / s for n, (v, s) in last['quantities'].items()
             if n in truth['quantities'] and math.isfinite(s) and s > 0}
        worst = max(errors, key=lambda n: abs(errors[n])) if errors else None
        cells = ', '.join(f'{n} {e:+.1f}%' for n, e in errors.items())
        span = (f'{last["windows_pooled"]} windows, {last["accumulated_s"]:.0f} s of data, to '
                f'{last["t"] - origin:.0f} s' if last.get('profile_kind') == 'accumulated'
                else f'window ending {last["t"] - origin:.0f} s')
        lines.append(f'  {label} ({span}): {cells}'
                     + (f'; worst {worst} {errors[worst]:+.1f}%' if worst else '')
                     + (f'; largest |error| / sigma {max(abs(v) for v in z.values()):.1f}'
                        if z else ''))
    return lines


def _stopped() -> int:
    """Say that a stop signal ended the run (the nodes are destroyed); return exit code 0."""
    print('steer-demo: stopped (SIGINT or SIGTERM)', file=sys.stderr, flush=True)
    return 0


def _run_until_stopped(run: Callable[[], object]):
    """Run a loop; return ``(result, None)``, or ``(None, exit code)`` after a stop or bad input.

    A stop signal (SIGINT, SIGTERM) ends the loop with exit code 0, whatever the
    loop raised while it was shut down; a ``ValueError`` (bad usage) is one line
    and exit code 2; anything else propagates.
    """
    try:
        result = run()
    except KeyboardInterrupt:
        return None, _stopped()
    except ValueError as exc:
        if stop_requested():
            return None, _stopped()
        print(f'steer-demo: {exc}', file=sys.stderr)
        return None, 2
    except Exception:
        if stop_requested():    # the loop, ended by the stop, raised (a shut-down context)
            return None, _stopped()
        raise
    if stop_requested():
        return None, _stopped()
    return result, None


def _main_control(args) -> int:
    """``steer-demo --control``."""
    from rclpy.logging import LoggingSeverity
    window = args.window if args.window is not None else 60.0
    hop = args.hop if args.hop is not None else 10.0
    plot = args.plot if args.plot is not None else 'out/demo_control.png'
    print(f'steer-demo --control: {args.driver} on {args.scenario}, remnant {args.remnant:g} '
          f'N m, {args.duration:g} s as fast as possible (simulator in lockstep with the '
          f'controller); estimator: window {window:g} s, hop {hop:g} s, method {args.method}; '
          f'controller: shared (authority {args.authority:g}) from the first profile, '
          f'automated {args.shared:g} s later', flush=True)

    def on_profile(record, result):
        print(format_row(record, result.truths, result.origin), flush=True)

    def on_phase(phase, t, result):
        if phase == 'shared':
            print(f'{t:7.1f} s  the controller takes the first profile: shared control, '
                  f'authority {args.authority:g}', flush=True)
        else:
            print(f'{t:7.1f} s  the human lets go: automated, with {result.pinned}',
                  flush=True)

    parameters = {'window_s': window, 'hop_s': hop, 'output': args.output,
                  'method': args.method, 'population': args.population,
                  'generations': args.generations, 'seed': args.fit_seed,
                  'min_vaf': args.min_vaf, 'fit_isolation': args.fit_isolation,
                  'accumulate': bool(args.accumulate)}
    result, code = _run_until_stopped(lambda: run_control_loop(
        duration=args.duration, scenario=args.scenario, driver=args.driver,
        remnant=args.remnant, seed=args.seed, authority=args.authority, shared_s=args.shared,
        estimator_parameters=parameters, on_profile=on_profile, on_phase=on_phase,
        log_level=None if args.verbose else LoggingSeverity.WARN))
    if code is not None:
        return code
    print(f'done in {result.wall_time:.1f} s wall: {len(result.profiles)} profiles, '
          f'controller {result.controller_counters.get("samples", 0)} samples, '
          f'{result.controller_counters.get("limited", 0)} limited, '
          f'{result.controller_counters.get("profiles_refused", 0)} profiles refused')
    for line in control_summary(result, args.authority):
        print(line)
    if plot:
        plot_control(result, plot, f'{args.driver} on {args.scenario}, remnant '
                                   f'{args.remnant:g} N m: human, shared (authority '
                                   f'{args.authority:g}), automated')
        print(f'wrote {plot}')
    return 0 if result.automated_from is not None else 1


@quiet_stop
def main(argv: Optional[list] = None) -> int:
    """Run the demo loop; return the exit code (0 also when stopped by SIGINT or SIGTERM)."""
    args = _parser().parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if args.control:
        return _main_control(args)
    from rclpy.logging import LoggingSeverity
    args.window = args.window if args.window is not None else 30.0
    args.hop = args.hop if args.hop is not None else 5.0
    args.plot = args.plot if args.plot is not None else 'out/demo_profile.png'
    switch_time = args.switch_time if args.switch_driver else 0.0
    print(f'steer-demo: {args.driver} -> {args.switch_driver} at {switch_time:g} s on '
          f'{args.scenario}, remnant {args.remnant:g} N m, {args.duration:g} s '
          f'{"in real time" if args.realtime else "as fast as possible"}; estimator: window '
          f'{args.window:g} s, hop {args.hop:g} s, method {args.method}, GA '
          f'{args.population or "default"} x {args.generations or "default"}'
          + (', accumulating each driver\'s windows (pool rows)' if args.accumulate else ''),
          flush=True)

    def on_truth(record, result):
        if record in result.truths:        # not a restamped repeat of the same driver
            print(format_truth(record, result.origin), flush=True)

    printed_pool = []

    def on_profile(record, result):
        if record.get('profile_kind') == 'accumulated':
            # the pool is republished at every hop: a row when it changed
            key = (record['start'], record['t'], record['windows_pooled'])
            if printed_pool and printed_pool[-1] == key:
                return
            printed_pool.append(key)
        print(format_row(record, result.truths, result.origin), flush=True)

    parameters = {'window_s': args.window, 'hop_s': args.hop, 'output': args.output,
                  'method': args.method, 'population': args.population,
                  'generations': args.generations, 'seed': args.fit_seed,
                  'min_vaf': args.min_vaf, 'fit_isolation': args.fit_isolation,
                  'accumulate': bool(args.accumulate)}
    result, code = _run_until_stopped(lambda: run_loop(
        duration=args.duration, scenario=args.scenario, driver=args.driver,
        switch_driver=args.switch_driver, switch_time=switch_time, remnant=args.remnant,
        seed=args.seed, realtime=args.realtime, batch_size=args.batch_size,
        estimator_parameters=parameters, on_profile=on_profile, on_truth=on_truth,
        on_window=on_profile, log_level=None if args.verbose else LoggingSeverity.WARN))
    if code is not None:
        return code
    counters = result.counters
    fits = result.windows if args.accumulate else result.profiles
    fit_times = sorted(p['fit_wall_time'] for p in fits)
    pooled = (f'{len(result.profiles)} accumulated profiles, '
              f'{counters.get("driver_changes", 0)} driver change(s) detected; '
              if args.accumulate else '')
    print(f'done: {pooled}{len(fits)} window profiles published '
          f'({counters.get("global_fits", 0)} '
          f'global, {counters.get("warm_start_fits", 0)} warm-start fits; '
          f'{counters.get("global_refits", 0)} global refit(s) triggered by a VAF drop, '
          f'{counters.get("fits_rejected", 0)} rejected, {counters.get("skipped_windows", 0)} '
          f'stale hops skipped) in {result.wall_time:.1f} s wall')
    if fit_times:
        print(f'  fit wall time: median {fit_times[len(fit_times) // 2]:.2f} s, '
              f'max {fit_times[-1]:.2f} s')
    if args.accumulate:
        lines = (_summary(result, switch_time, result.profiles, 'accumulated:')
                 + _summary(result, switch_time, result.windows, 'one window:'))
    else:
        lines = _summary(result, switch_time)
    for line in lines:
        print(line)
    if args.plot:
        plot_profiles(result, args.plot, switch_time,
                      f'{args.driver} -> {args.switch_driver} at {switch_time:g} s, '
                      f'{args.scenario}, remnant {args.remnant:g} N m')
        print(f'wrote {args.plot}')
    return 0 if fits else 1


if __name__ == '__main__':
    sys.exit(main())
