#!/usr/bin/env python3
"""Soak test of the online loop (issue 11, item 2): run by hand; a short run is tested.

The ``simulator``, the ``estimator`` and the ``controller`` (shared mode, its
profile from the estimator's ``driver_profile`` topic) run in one process on
one ``SingleThreadedExecutor``, as fast as possible, for hours of simulated
driving (default 2 h), with a driver switch every 10 min (``smooth``,
``tight``, ``relaxed``, ``stiff``, ``smooth``, ... : the simulator's
``switch_time``/``switch_driver`` re-armed at run time after each switch).
Every ``--sample-every`` simulated seconds and at the end it samples:

* the process: resident memory (``VmRSS`` and its peak ``VmHWM`` from
  ``/proc/self/status``), threads, Python's allocated blocks, CPU time, the
  load average;
* the queues: the samples published but not yet taken per subscription
  (``published - received`` at that instant: the executor's backlog, which
  must stay below the topics' ``SIGNAL_DEPTH`` of 1000 or samples are
  overwritten), also its maximum between two samples (checked at 20 Hz wall),
  the estimator's window buffer, the controller's pending stamps;
* the bookkeeping of every topic: published vs received (lost samples) for
  the four signals at the estimator and the three the controller takes, the
  assist torque at the simulator, the profiles at the controller and the
  monitor, the ground truths at the monitor;
* the fits: latency (``fit_wall_time`` of each window's own fit, on
  ``driver_profile/window``) p50/p99 over the last ``--latency-window``
  simulated seconds, fits done, rejected, failed, skipped hops, and the
  controller's counters;
* the accumulation (``--accumulate``, the estimator's default, as here): the
  accumulated profiles on ``driver_profile`` (which the controller takes),
  the driver changes detected against the switches, the block fits
  (``--block-s``) and the wall time of pooling each hop.

Output (``--out``, default ``out/soak/``): ``samples.csv`` (the time series),
``profiles.csv`` (one row per profile on ``driver_profile``), ``windows.csv``
(one per window fit on ``driver_profile/window``), ``summary.json``
(conditions, totals, per-topic table, memory slope), and the figures
``soak_memory.png`` (RSS over simulated time, the fitted slope after the
warm-up in MB per simulated hour), ``soak_latency.png`` and
``soak_drops.png`` (lost samples and the queue backlog against the depth).
``--tracemalloc`` also writes ``tracemalloc.txt``: the top differences of
two snapshots (end of the warm-up, end of the run) by source line.

Throughput.  As fast as possible the simulator steps ``--batch-size``
samples per 10 ms timer tick (at most ``batch_size * 100`` samples/s), and
rclpy's executor takes one message per ready subscription per wait: the
backlog grows whenever a tick publishes more than the executor takes in
10 ms (with ``--fit-isolation thread`` the fit thread also holds the GIL
while it runs), and above 1000 per topic samples are lost.  ``--lockstep`` runs the simulator in lockstep with the
controller instead (each sample waits for its assist, as ``steer-demo
--control`` does): no batch, no backlog, as fast as the round trip.

Usage::

    .venv/bin/python bench/soak.py                  # 2 h simulated, batch 4 (about 35 min)
    .venv/bin/python bench/soak.py --quick          # 6 min simulated, switches every 2 min
    .venv/bin/python bench/soak.py --lockstep --hours 0.5 --out out/soak-lockstep
    .venv/bin/python bench/soak.py --hours 0.5 --block-s 240 --out out/soak-blocks
"""

from __future__ import annotations

import argparse
import array
import csv
import gc
import json
import math
import os
import platform
import sys
import threading
import time
import tracemalloc
from typing import Callable, Dict, List, Optional, Sequence

#: The named, closed-loop-stable drivers, cycled through at every switch.
DRIVERS = ('smooth', 'tight', 'relaxed', 'stiff')
#: The signal topics by the estimator's names, and the three the controller takes.
SIGNALS = ('curvature', 'lateral_error', 'torque', 'wheel_angle')
CONTROLLER_SIGNALS = ('curvature', 'lateral_error', 'wheel_angle')
#: Wall period [s] of the monitor's checks (switch re-arm, backlog maxima, samples).
CHECK_PERIOD = 0.05
#: Goal of the issue: RSS slope after the warm-up [MB per simulated hour].
SLOPE_GOAL_MB_PER_H = 1.0
#: Simulated seconds per block of the RSS floor (the minimum of each block, between fits).
FLOOR_BLOCK_S = 600.0
#: Adaptive pacing: halve batch_size when a subscription has more than this many
#: messages waiting (a tenth of the depth of 1000) ...
PACE_HIGH = 100
#: ... and raise it by one (up to the maximum) when none has more than this many times
#: the batch waiting, at most once per PACE_RAISE_S of wall time.
PACE_LOW_FACTOR = 2
PACE_RAISE_S = 1.0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='soak.py',
        description='Soak of simulator + estimator + controller (shared, profile from the '
                    'estimator) in one process as fast as possible: memory, threads, queues, '
                    'lost samples and fit latency over hours of simulated driving.')
    parser.add_argument('--hours', type=float, default=None,
                        help='simulated hours (default 2; --quick: 0.1)')
    parser.add_argument('--quick', action='store_true',
                        help='a few minutes: 0.1 h simulated, a switch every 2 min, a sample '
                             'every 10 s, 1 min warm-up')
    parser.add_argument('--switch-every', type=float, default=None,
                        help='simulated seconds between driver switches (600; --quick 120)')
    parser.add_argument('--sample-every', type=float, default=None,
                        help='simulated seconds between samples (30; --quick 10)')
    parser.add_argument('--warmup', type=float, default=None,
                        help='simulated minutes of warm-up left out of the memory slope '
                             '(15; --quick 1)')
    parser.add_argument('--latency-window', type=float, default=600.0,
                        help='simulated seconds of profiles in each latency percentile (600)')
    parser.add_argument('--batch-size', type=int, default=4,
                        help='simulator batch_size: samples per 10 ms tick (4: at most 4x real '
                             'time); with --pace adaptive the largest one used')
    parser.add_argument('--pace', choices=('adaptive', 'fixed'), default='adaptive',
                        help='adaptive (default): lower batch_size at run time while the '
                             'executor falls behind, raise it again when it catches up; '
                             'fixed: always --batch-size (samples are lost when the machine '
                             'cannot keep up; see the module docstring)')
    parser.add_argument('--lockstep', action='store_true',
                        help='the simulator in lockstep with the controller (as steer-demo '
                             '--control); --batch-size is then unused')
    parser.add_argument('--authority', type=float, default=0.5,
                        help='the controller\'s authority in shared mode (0.5)')
    parser.add_argument('--remnant', type=float, default=0.2,
                        help='driver remnant std [N m] (0.2, the simulator\'s default)')
    parser.add_argument('--scenario', default='mixed-road', help='scenario (mixed-road)')
    parser.add_argument('--seed', type=int, default=1, help='scenario seed (1)')
    parser.add_argument('--window', type=float, default=60.0,
                        help='estimator window_s (60, as steer-demo --control)')
    parser.add_argument('--hop', type=float, default=10.0,
                        help='estimator hop_s (10, as steer-demo --control)')
    parser.add_argument('--accumulate', action=argparse.BooleanOptionalAction, default=True,
                        help='the estimator\'s accumulate: driver_profile (the controller\'s '
                             'input) carries the current driver\'s accumulated profile '
                             '(default, the estimator\'s default); --no-accumulate: each '
                             'window\'s own fit')
    parser.add_argument('--block-s', type=float, default=240.0,
                        help='the estimator\'s block_s: with --accumulate, contiguous pooled '
                             'windows refitted as one window of up to this many seconds (0: '
                             'off; default 240, the estimator\'s default)')
    parser.add_argument('--fit-isolation', choices=('process', 'thread'), default='process',
                        help='the estimator\'s fit_isolation: process (its default: fits in a '
                             'child process) or thread (fits share this process\'s GIL with '
                             'every node of the soak)')
    parser.add_argument('--tracemalloc', action='store_true',
                        help='trace Python allocations (slow: the loop ran at 0.2x real time '
                             'on 2 cores): snapshots at the end of the warm-up and at the end, '
                             'the top differences in tracemalloc.txt')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS domain id (default: a free one in turn (steer_common.domains), so '
                             'that other loops on this machine cannot cross-talk)')
    parser.add_argument('--timeout', type=float, default=None,
                        help='wall-time limit [s] (default: 3 h, --quick 15 min)')
    parser.add_argument('--out', default='out/soak', help='output directory (out/soak)')
    parser.add_argument('--no-plots', action='store_true', help='no PNG figures')
    parser.add_argument('--replot', metavar='DIR', default=None,
                        help='do not run: read the outputs of a run in DIR, print its report '
                             'and write its figures (to --out if given, else to DIR)')
    return parser


# ---------------------------------------------------------------------------- process
def proc_status(pid='self') -> Dict[str, float]:
    """Return ``rss_mb``, ``hwm_mb`` and ``threads`` of a process (Linux ``/proc``).

    ``pid``: ``'self'`` (this process), or another's id; NaN values when it
    is gone (this process without ``/proc``: the peak and the thread count
    from :mod:`resource` and :mod:`threading`).
    """
    values = {'rss_mb': math.nan, 'hwm_mb': math.nan, 'threads': math.nan}
    try:
        with open(f'/proc/{pid}/status') as status:
            for line in status:
                key, _, rest = line.partition(':')
                if key == 'VmRSS':
                    values['rss_mb'] = int(rest.split()[0]) / 1024.0
                elif key == 'VmHWM':
                    values['hwm_mb'] = int(rest.split()[0]) / 1024.0
                elif key == 'Threads':
                    values['threads'] = int(rest)
    except OSError:
        if pid == 'self':
            import resource
            values['hwm_mb'] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
            values['threads'] = threading.active_count()
    return values


class Series:
    """A time series of numeric columns in ``array('d')`` (a few bytes per value).

    The soak's own bookkeeping must not look like a leak: 60 columns of 240
    samples are about 120 kB.
    """

    def __init__(self):
        self.columns: Dict[str, array.array] = {}
        self.rows = 0

    def append(self, row: Dict[str, float]) -> None:
        """Append one row; a column missing from it (or new) holds NaN there."""
        for name in row:
            if name not in self.columns:
                self.columns[name] = array.array('d', [math.nan] * self.rows)
        for name, column in self.columns.items():
            column.append(float(row.get(name, math.nan)))
        self.rows += 1

    def __getitem__(self, name: str) -> List[float]:
        """Return column ``name`` as a list."""
        return list(self.columns[name])

    def last(self) -> Dict[str, float]:
        """Return the last row."""
        return {name: column[-1] for name, column in self.columns.items()}

    def write_csv(self, path: str) -> None:
        """Write the series as CSV (one row per sample)."""
        names = list(self.columns)
        with open(path, 'w', newline='') as handle:
            writer = csv.writer(handle)
            writer.writerow(names)
            for i in range(self.rows):
                writer.writerow([_csv_value(self.columns[n][i]) for n in names])


def _csv_value(value: float):
    if math.isnan(value):
        return ''
    # repr: the shortest text that reads back to the same float (the CSV is reread by --replot)
    return int(value) if value.is_integer() and abs(value) < 2 ** 53 else repr(value)


def percentile(values: Sequence[float], q: float) -> float:
    """Return the ``q``-th percentile of ``values``, ``q`` in 0..100 (linear; NaN if empty)."""
    data = sorted(v for v in values if math.isfinite(v))
    if not data:
        return math.nan
    position = (len(data) - 1) * q / 100.0
    low = int(math.floor(position))
    high = min(low + 1, len(data) - 1)
    return data[low] + (data[high] - data[low]) * (position - low)


def fit_slope(x: Sequence[float], y: Sequence[float]) -> float:
    """Return the least-squares slope of ``y`` over ``x`` (NaN with fewer than 3 points)."""
    pairs = [(a, b) for a, b in zip(x, y) if math.isfinite(a) and math.isfinite(b)]
    if len(pairs) < 3:
        return math.nan
    n = len(pairs)
    mx = sum(a for a, _ in pairs) / n
    my = sum(b for _, b in pairs) / n
    sxx = sum((a - mx) ** 2 for a, _ in pairs)
    if sxx == 0:
        return math.nan
    return sum((a - mx) * (b - my) for a, b in pairs) / sxx


# ---------------------------------------------------------------------------- the run
class SoakResult:
    """What a soak produced.

    Attributes
    ----------
    series : Series
        One row per sample (see :func:`run_soak` for the columns).
    profiles : Series
        One row per profile the monitor received on ``driver_profile``: ``t``
        (window end, simulated s), ``fit_wall_time`` [s] (an accumulated
        profile: of the window fit it was published with, or the last
        accepted one after a refused window), ``global`` (1/0),
        ``vaf_torque`` [%], ``wall`` (arrival, s since the start),
        ``accumulated`` (1: kind ``accumulated``), ``since_s`` (seconds of
        the driver's data), ``windows_pooled``, ``change`` (1: the first
        profile after a detected driver change), ``stamp`` (``header.stamp``:
        the end of the hop's window; an accumulated profile's ``t`` is the
        newest pooled window's end, older after refused windows).
    windows : Series
        One row per window fit on ``driver_profile/window``: ``t``,
        ``fit_wall_time``, ``global``, ``vaf_torque``, ``wall``, ``change``
        (1: a driver change was detected at this window), ``statistic`` and
        ``threshold`` (its change test; NaN when not tested).
    topics : list of dict
        Per topic and subscriber: ``topic``, ``subscriber``, ``published``,
        ``received``, ``lost`` (at the end, after the queues drained).
    estimator, controller, simulator : dict
        The nodes' final counters.
    switches : list of (float, str)
        Simulated time and driver of every switch done.
    changes : list of float
        Simulated time at which the monitor saw the estimator's
        ``driver_changes`` grow (checked every :data:`CHECK_PERIOD` of wall
        time: the change's window end plus its fit, at most a check later).
    conditions : dict
        Parameters, machine, load average at the start and the end.
    wall_time, sim_wall_time : float
        Wall time of the whole run and of the drive [s].
    timed_out : bool
    tracemalloc_top : list of str
        With ``trace_malloc``: the top differences between the snapshots.
    """

    def __init__(self):
        self.series = Series()
        self.profiles = Series()
        self.windows = Series()
        self.topics: List[dict] = []
        self.estimator: dict = {}
        self.controller: dict = {}
        self.simulator: dict = {}
        self.switches: List[tuple] = []
        self.changes: List[float] = []
        self.conditions: dict = {}
        self.wall_time = 0.0
        self.sim_wall_time = 0.0
        self.timed_out = False
        self.tracemalloc_top: List[str] = []

    @property
    def lost(self) -> int:
        """Samples and messages lost over every topic and subscriber."""
        return int(sum(row['lost'] for row in self.topics))


def run_soak(*, hours: float = 2.0, switch_every_s: float = 600.0,
             sample_every_s: float = 30.0, latency_window_s: float = 600.0,
             warmup_s: float = 900.0, drivers: Sequence[str] = DRIVERS,
             batch_size: int = 4, pace: str = 'adaptive', lockstep: bool = False,
             authority: float = 0.5,
             remnant: float = 0.2, scenario: str = 'mixed-road', seed: int = 1,
             estimator_parameters: Optional[Dict[str, object]] = None,
             trace_malloc: bool = False, context=None,
             on_sample: Optional[Callable[[Dict[str, float], 'SoakResult'], None]] = None,
             log_level=None, timeout: float = 3 * 3600.0) -> SoakResult:
    """Run the soak (see the module docstring) and return its :class:`SoakResult`.

    Parameters
    ----------
    hours : float
        Simulated time [h].
    switch_every_s : float
        Simulated seconds between driver switches (0: none).
    sample_every_s : float
        Simulated seconds between samples; one more is taken at the end.
    latency_window_s : float
        Profiles of the last this many simulated seconds in each latency
        percentile of the series.
    warmup_s : float
        Simulated seconds after which the tracemalloc snapshot is taken.
    drivers : sequence of str
        Drivers in turn, the first at the start.
    batch_size : int
        The simulator's ``batch_size`` (samples per 10 ms tick); with
        ``pace`` ``'adaptive'`` the largest one used.
    pace : str
        ``'adaptive'``: halve ``batch_size`` at run time when a subscription
        has more than :data:`PACE_HIGH` messages waiting, raise it by one when
        the backlog is back under :data:`PACE_LOW_FACTOR` batches (at most
        once per :data:`PACE_RAISE_S` of wall time); ``'fixed'``: never change it.
    lockstep : bool
        The simulator in lockstep with the controller (``batch_size`` unused).
    authority : float
        The controller's authority in shared mode.
    remnant, scenario, seed : float, str, int
        The simulator's ``remnant_std`` [N m], ``scenario`` and ``seed``.
    trace_malloc : bool
        Trace Python allocations: snapshots at ``warmup_s`` and at the end,
        the top differences in :attr:`SoakResult.tracemalloc_top`.
    estimator_parameters : dict, optional
        Overrides of the estimator's parameters.
    context : rclpy.context.Context, optional
        An initialised context (tests use a private one on a free domain);
        ``None``: the default context, initialised and shut down here.
    on_sample : callable, optional
        Called with each row and the result as it is taken.
    log_level : rclpy.logging.LoggingSeverity, optional
        Level of the nodes' loggers.
    timeout : float
        Wall-time limit [s].

    Returns
    -------
    SoakResult
        ``series`` columns: ``t_sim`` [s], ``t_sim_h``, ``wall`` [s], ``rss_mb``,
        ``hwm_mb``, ``threads``, ``py_blocks``, ``gc_objects``, ``cpu_s``, ``load1``,
        ``samples`` (simulated), ``driver`` (index into ``drivers``),
        ``backlog_est_<signal>``, ``backlog_ctl_<signal>``, ``backlog_assist`` (now)
        and ``backlog_max`` (largest since the last row), ``lost_est``,
        ``lost_ctl``, ``lost_assist`` (published - received, including in flight),
        ``fit_rss_mb`` and ``fit_process_starts`` (the estimator's fit process;
        NaN and 0 when it fits in a thread), ``est_buffered``, ``ctl_pending``,
        ``ctl_pending_max``, the estimator's
        ``fits_done``, ``fits_rejected``, ``fit_errors``, ``published``,
        ``skipped_windows``, ``late``, ``evicted``, ``gaps``, the controller's
        ``ctl_samples``, ``ctl_late``, ``ctl_dropped_pending``,
        ``ctl_profiles_accepted``, ``ctl_profiles_refused``, ``ctl_limited``,
        ``lockstep_timeouts``, ``profiles_received``, ``windows_received``
        (window fits on ``driver_profile/window``), ``fit_p50``, ``fit_p99``,
        ``fit_max`` [s] (over ``latency_window_s``, of the window fits), and
        with ``accumulate`` ``driver_changes``, ``block_fits``,
        ``pool_wall_s`` (the estimator's total wall time of pooling, block
        fits included).
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from steer_common.qos import PROFILE_QOS, SIGNAL_DEPTH
    from steer_controller.controller_node import ControllerNode
    from steer_estimator.estimator_node import (EstimatorNode, GROUND_TRUTH_TOPIC,
                                                PROFILE_TOPIC, SIGNAL_TOPICS,
                                                WINDOW_PROFILE_TOPIC)
    from steer_msgs.msg import DriverProfile
    from steer_sim.simulator_node import SimulatorNode

    if not hours > 0:
        raise ValueError(f'hours must be positive, got {hours!r}')
    if not sample_every_s > 0:
        raise ValueError(f'sample_every_s must be positive, got {sample_every_s!r}')
    if not drivers:
        raise ValueError('at least one driver is needed')
    if pace not in ('adaptive', 'fixed'):
        raise ValueError(f'pace must be adaptive or fixed, got {pace!r}')
    if int(batch_size) < 1:
        raise ValueError(f'batch_size must be at least 1, got {batch_size!r}')
    duration = float(hours) * 3600.0
    own_context = context is None
    if own_context:
        rclpy.init()
        context = rclpy.get_default_context()
    result = SoakResult()
    result.conditions = {
        'hours': hours, 'duration_s': duration, 'switch_every_s': switch_every_s,
        'sample_every_s': sample_every_s, 'latency_window_s': latency_window_s,
        'warmup_s': warmup_s, 'drivers': list(drivers), 'batch_size': batch_size,
        'pace': 'lockstep' if lockstep else pace, 'lockstep': lockstep,
        'authority': authority, 'remnant': remnant,
        'scenario': scenario, 'seed': seed, 'signal_depth': SIGNAL_DEPTH,
        'estimator_parameters': dict(estimator_parameters or {}),
        'tracemalloc': trace_malloc, 'cpus': os.cpu_count(),
        'python': platform.python_version(), 'machine': platform.machine(),
        'load_start': list(os.getloadavg()), 'domain_id': context.get_domain_id(),
    }
    nodes = []
    executor = None
    snapshots = []
    if trace_malloc:
        tracemalloc.start(8)
    try:
        estimator = EstimatorNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in (estimator_parameters or {}).items()])
        nodes.append(estimator)
        controller = ControllerNode(context=context, parameter_overrides=[
            Parameter('mode', value='shared'), Parameter('authority', value=float(authority))])
        nodes.append(controller)
        sim_parameters = {
            'driver': drivers[0], 'scenario': scenario, 'remnant_std': float(remnant),
            'seed': int(seed), 'duration': duration, 'realtime_factor': 0.0,
            'batch_size': int(batch_size), 'lockstep': bool(lockstep),
            'wait_for_subscribers': 1}
        if switch_every_s > 0 and len(drivers) > 1 and switch_every_s < duration:
            sim_parameters.update(switch_time=float(switch_every_s),
                                  switch_driver=drivers[1 % len(drivers)])
        simulator = SimulatorNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in sim_parameters.items()])
        nodes.append(simulator)
        if log_level is not None:
            for node in nodes:
                node.get_logger().set_level(log_level)
        # no parameter services: fewer entities in every wait of the executor
        monitor = Node('soak_monitor', context=context, start_parameter_services=False)
        nodes.append(monitor)
        counts = {'profiles': 0, 'truths': 0, 'windows': 0}
        profiles = result.profiles
        windows = result.windows
        start = time.monotonic()

        def fit_row(msg):
            return {'t': msg.window_end.sec + msg.window_end.nanosec * 1e-9,
                    'fit_wall_time': msg.fit_wall_time,
                    'global': 1.0 if msg.fit_kind == DriverProfile.FIT_GLOBAL else 0.0,
                    'vaf_torque': msg.vaf_torque, 'wall': time.monotonic() - start,
                    'change': 1.0 if msg.driver_change else 0.0}

        def profile_cb(msg):
            counts['profiles'] += 1
            row = fit_row(msg)
            row.update(accumulated=1.0 if msg.kind == DriverProfile.KIND_ACCUMULATED else 0.0,
                       since_s=msg.accumulated_s, windows_pooled=msg.accumulated_windows,
                       stamp=msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
            profiles.append(row)

        def window_cb(msg):
            counts['windows'] += 1
            row = fit_row(msg)
            tested = msg.change_dof > 0
            row.update(statistic=msg.change_statistic if tested else math.nan,
                       threshold=msg.change_threshold if tested else math.nan)
            windows.append(row)

        def truth_cb(msg):
            counts['truths'] += 1

        monitor.create_subscription(DriverProfile, PROFILE_TOPIC, profile_cb, PROFILE_QOS)
        monitor.create_subscription(DriverProfile, WINDOW_PROFILE_TOPIC, window_cb, PROFILE_QOS)
        monitor.create_subscription(DriverProfile, GROUND_TRUTH_TOPIC, truth_cb, PROFILE_QOS)

        state = {'next_sample': 0.0, 'switch_index': 1, 'backlog_max': 0.0,
                 'pending_max': 0.0, 'next_switch': sim_parameters.get('switch_time'),
                 'batch': int(batch_size), 'batch_min': int(batch_size), 'pace_changes': 0,
                 'raised': 0.0}
        adaptive = pace == 'adaptive' and not lockstep

        def set_batch(value):
            outcome = simulator.set_parameters([Parameter('batch_size', value=int(value))])
            if not all(r.successful for r in outcome):
                raise RuntimeError('the simulator refused batch_size: ' +
                                   '; '.join(r.reason for r in outcome))
            state['batch'] = int(value)
            state['batch_min'] = min(state['batch_min'], int(value))
            state['pace_changes'] += 1

        def snapshot_counts():
            sim = simulator.counters()
            est = estimator.counters()
            ctl = controller.counters()
            return sim, est, ctl

        def backlogs(sim, est, ctl):
            n = sim['samples']
            values = {f'backlog_est_{s}': n - est['received'][s] for s in SIGNALS}
            values.update({f'backlog_ctl_{s}': n - ctl[f'received_{s}']
                           for s in CONTROLLER_SIGNALS})
            values['backlog_assist'] = ctl['published'] - sim['assist_messages']
            return values

        def topic_rows(sim, est, ctl):
            # (topic, subscriber, published, received) of every topic the soak counts
            n = sim['samples']
            rows = [(SIGNAL_TOPICS[s], 'estimator', n, est['received'][s]) for s in SIGNALS]
            rows += [(SIGNAL_TOPICS[s], 'controller', n, ctl[f'received_{s}'])
                     for s in CONTROLLER_SIGNALS]
            rows += [('steering/assist_torque', 'simulator', ctl['published'],
                      sim['assist_messages']),
                     (PROFILE_TOPIC, 'controller', est['published'], ctl['profiles_received']),
                     (PROFILE_TOPIC, 'soak_monitor', est['published'], counts['profiles']),
                     # every accepted window's own fit (fits done, less the rejected ones)
                     (WINDOW_PROFILE_TOPIC, 'soak_monitor',
                      est['fits_done'] - est['fits_rejected'], counts['windows']),
                     (GROUND_TRUTH_TOPIC, 'soak_monitor', sim['truths_published'],
                      counts['truths'])]
            return rows

        def take_sample(sim, est, ctl):
            status = proc_status()
            times = os.times()
            now = time.monotonic() - start
            t = sim['sim_time_s']
            recent = [w for tp, w in zip(windows.columns.get('t', ()),
                                         windows.columns.get('fit_wall_time', ()))
                      if tp > t - latency_window_s]
            row = {'t_sim': t, 't_sim_h': t / 3600.0, 'wall': now,
                   'rss_mb': status['rss_mb'], 'hwm_mb': status['hwm_mb'],
                   'threads': status['threads'], 'py_blocks': sys.getallocatedblocks(),
                   'gc_objects': len(gc.get_objects()),
                   'cpu_s': times.user + times.system, 'load1': os.getloadavg()[0],
                   'samples': sim['samples'],
                   'driver': float(drivers.index(sim['driver']))
                   if sim['driver'] in drivers else math.nan}
            current = backlogs(sim, est, ctl)
            row.update(current)
            row['backlog_max'] = max([state['backlog_max']] + list(current.values()))
            row['lost_est'] = sum(current[f'backlog_est_{s}'] for s in SIGNALS)
            row['lost_ctl'] = sum(current[f'backlog_ctl_{s}'] for s in CONTROLLER_SIGNALS)
            row['lost_assist'] = current['backlog_assist']
            # the estimator's fit process (its default): its memory is not in this one's
            child = proc_status(est['fit_process_pid']) if est.get('fit_process_pid') else {}
            row['fit_rss_mb'] = child.get('rss_mb', math.nan)
            row['fit_process_starts'] = est.get('fit_process_starts', 0)
            row['est_buffered'] = est['buffered_samples']
            row['fitting'] = 1.0 if est['fitting'] else 0.0
            row['est_interpolated'] = est['interpolated']
            row['est_gap_steps'] = est['gap_steps']
            row['ctl_pending'] = ctl['pending']
            row['ctl_pending_max'] = max(state['pending_max'], ctl['pending'])
            for key in ('fits_done', 'fits_rejected', 'fit_errors', 'published',
                        'skipped_windows', 'late', 'evicted', 'gaps', 'windows',
                        'global_fits', 'warm_start_fits', 'global_refits', 'restarts'):
                row[key] = est[key]
            for key in ('samples', 'late', 'dropped_pending', 'profiles_accepted',
                        'profiles_refused', 'limited', 'gaps', 'time_jumps', 'published'):
                row[f'ctl_{key}'] = ctl[key]
            row['lockstep_timeouts'] = sim['lockstep_timeouts']
            row['batch_size'] = math.nan if lockstep else state['batch']
            row['batch_min'] = math.nan if lockstep else state['batch_min']
            row['pace_changes'] = state['pace_changes']
            row['ctl_idle_steps'] = ctl['idle_steps']
            row['profiles_received'] = counts['profiles']
            row['windows_received'] = counts['windows']
            row['driver_changes'] = est.get('driver_changes', 0)
            row['block_fits'] = est.get('block_fits', 0)
            row['pool_wall_s'] = est.get('pool_wall_s', math.nan)
            row['fit_p50'] = percentile(recent, 50)
            row['fit_p99'] = percentile(recent, 99)
            row['fit_max'] = max(recent) if recent else math.nan
            result.series.append(row)
            state['backlog_max'] = 0.0
            state['pending_max'] = 0.0
            state['batch_min'] = state['batch']
            if on_sample is not None:
                on_sample(row, result)

        def check():
            sim, est, ctl = snapshot_counts()
            for _ in range(est.get('driver_changes', 0) - len(result.changes)):
                result.changes.append(sim['sim_time_s'])
            waiting = max(backlogs(sim, est, ctl).values())
            state['backlog_max'] = max(state['backlog_max'], waiting)
            state['pending_max'] = max(state['pending_max'], ctl['pending'])
            if adaptive and not sim['finished']:
                now = time.monotonic()
                if waiting > PACE_HIGH and state['batch'] > 1:
                    set_batch(max(1, state['batch'] // 2))
                elif waiting <= PACE_LOW_FACTOR * state['batch'] and \
                        state['batch'] < batch_size and now - state['raised'] > PACE_RAISE_S:
                    set_batch(state['batch'] + 1)
                    state['raised'] = now
            t = sim['sim_time_s']
            switch_time = state['next_switch']
            if switch_time is not None and t >= switch_time and not sim['switch_pending']:
                # the switch happened: arm the next one
                result.switches.append((switch_time, sim['driver']))
                state['switch_index'] += 1
                following = switch_time + switch_every_s
                if following < duration:
                    driver = drivers[state['switch_index'] % len(drivers)]
                    outcome = simulator.set_parameters([
                        Parameter('switch_time', value=float(following)),
                        Parameter('switch_driver', value=driver)])
                    if not all(r.successful for r in outcome):
                        raise RuntimeError('the simulator refused the next switch: ' +
                                           '; '.join(r.reason for r in outcome))
                    state['next_switch'] = following
                else:
                    state['next_switch'] = None
            if trace_malloc and not snapshots and t >= warmup_s:
                snapshots.append(tracemalloc.take_snapshot())
            if t >= state['next_sample'] and not sim['finished']:
                take_sample(sim, est, ctl)
                state['next_sample'] += sample_every_s

        monitor.create_timer(CHECK_PERIOD, check)
        executor = SingleThreadedExecutor(context=context)
        for node in (estimator, controller, monitor):
            executor.add_node(node)
        # discovery first: both subscribers of every signal matched, then the drive starts
        # (the simulator itself waits for one subscriber per topic, the torque has one)
        expected = {topic: 2 if name in CONTROLLER_SIGNALS else 1
                    for name, topic in SIGNAL_TOPICS.items()}
        setup_start = time.monotonic()
        ready_by = setup_start + 30.0
        while time.monotonic() < ready_by and not all(
                simulator.count_subscribers(topic) >= n for topic, n in expected.items()):
            executor.spin_once(timeout_sec=0.05)
        for _ in range(20):
            executor.spin_once(timeout_sec=0.01)
        executor.add_node(simulator)
        start = time.monotonic()
        result.conditions['discovery_wall_s'] = start - setup_start
        deadline = start + timeout
        while context.ok() and not simulator.finished.is_set():
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                result.timed_out = True
                break
        result.sim_wall_time = time.monotonic() - start
        # drain: every message in flight taken, the last due window fitted
        settle = time.monotonic() + 30.0
        while time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.05)
            sim, est, ctl = snapshot_counts()
            # every topic's count of every subscriber, the profiles and truths included
            # (one profile still in flight to the controller was once counted lost)
            if not any(p - r for _, _, p, r in topic_rows(sim, est, ctl)) and \
                    ctl['published'] >= ctl['samples'] and estimator.idle():
                break
        # the controller's idle timer publishes an assist every input_timeout_s once the
        # drive has ended: stop it, then let what is in flight arrive, so that published
        # and received count the same messages (one idle assist in flight was counted lost)
        executor.remove_node(controller)
        for _ in range(10):
            executor.spin_once(timeout_sec=0.01)
        result.conditions['drain_wall_s'] = time.monotonic() - start - result.sim_wall_time
        if trace_malloc:
            if not snapshots:
                snapshots.append(tracemalloc.take_snapshot())
            snapshots.append(tracemalloc.take_snapshot())
        sim, est, ctl = snapshot_counts()
        take_sample(sim, est, ctl)
        result.wall_time = time.monotonic() - start
        result.simulator, result.estimator, result.controller = sim, est, ctl
        rows = topic_rows(sim, est, ctl)
        result.topics = [{'topic': topic, 'subscriber': who, 'published': int(p),
                          'received': int(r), 'lost': int(p - r)} for topic, who, p, r in rows]
        result.conditions['load_end'] = list(os.getloadavg())
        # publishers seen per topic: one each, or other processes on the domain cross-talk
        result.conditions['publishers'] = {
            topic: monitor.count_publishers(topic)
            for topic in list(SIGNAL_TOPICS.values()) + ['steering/assist_torque',
                                                         PROFILE_TOPIC, GROUND_TRUTH_TOPIC]}
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        for node in reversed(nodes):
            node.destroy_node()
        if own_context:
            rclpy.try_shutdown()
        if trace_malloc:
            if len(snapshots) == 2:
                diff = snapshots[1].compare_to(snapshots[0], 'lineno')
                result.tracemalloc_top = [str(stat) for stat in diff[:25]]
            tracemalloc.stop()
    return result


# ---------------------------------------------------------------------------- analysis
def summarize(result: SoakResult, warmup_s: float) -> dict:
    """Return the numbers of the run (memory slope, queue maxima, latency, topics)."""
    series = result.series
    t_h = series['t_sim_h']
    rss = series['rss_mb']
    after = [i for i, t in enumerate(t_h) if t * 3600.0 >= warmup_s]
    slope = fit_slope([t_h[i] for i in after], [rss[i] for i in after])
    half = [i for i in after if t_h[i] >= t_h[-1] / 2]
    slope_half = fit_slope([t_h[i] for i in half], [rss[i] for i in half])
    # the floor: RSS swings by 10 MB with each fit; the minimum of every FLOOR_BLOCK_S of
    # simulated time is the memory held between fits, and its slope the growth
    floors: Dict[int, tuple] = {}
    for i in after:
        block = int((t_h[i] * 3600.0 - warmup_s) // FLOOR_BLOCK_S)
        if block not in floors or rss[i] < floors[block][1]:
            floors[block] = (t_h[i], rss[i])
    floor_slope = fit_slope([v[0] for v in floors.values()], [v[1] for v in floors.values()])
    blocks = series['py_blocks']
    block_slope = fit_slope([t_h[i] for i in after], [blocks[i] for i in after])
    # the window fits' latency (an older run without windows.csv: its profiles', which were
    # the window fits before accumulate was the estimator's default)
    fits_series = result.windows if result.windows.rows else result.profiles
    latencies = fits_series['fit_wall_time'] if fits_series.rows else []

    def at(i, name):
        return series[name][i]

    warm_index = after[0] if after else len(t_h) - 1
    backlog_columns = [n for n in series.columns if n.startswith('backlog_')]
    summary = {
        'wall_time_s': result.wall_time,
        'drive_wall_time_s': result.sim_wall_time,
        'simulated_s': result.simulator.get('sim_time_s', math.nan),
        'realtime_factor': (result.simulator.get('sim_time_s', 0.0) /
                            max(result.sim_wall_time, 1e-9)),
        'timed_out': result.timed_out,
        'rss_mb': {'start': rss[0], 'after_warmup': rss[warm_index], 'end': rss[-1],
                   'max': max(rss), 'peak_hwm': max(series['hwm_mb'])},
        'rss_slope_mb_per_sim_hour': slope,
        'rss_slope_second_half_mb_per_sim_hour': slope_half,
        'rss_floor_slope_mb_per_sim_hour': floor_slope,
        'rss_floor_mb': [v[1] for _, v in sorted(floors.items())],
        'py_blocks': {'start': blocks[0], 'after_warmup': blocks[warm_index],
                      'end': blocks[-1]},
        'py_blocks_slope_per_sim_hour': block_slope,
        'gc_objects': {'start': at(0, 'gc_objects'), 'end': at(-1, 'gc_objects')},
        'fit_process_rss_mb': _fit_process_rss(series),
        'threads': {'min': min(series['threads']), 'max': max(series['threads']),
                    'end': at(-1, 'threads')},
        'backlog_max': {name: max(series[name]) for name in backlog_columns},
        'estimator_buffered_max': max(series['est_buffered']),
        'controller_pending_max': max(series['ctl_pending_max']),
        'fit_latency_s': {'count': len(latencies), 'p50': percentile(latencies, 50),
                          'p99': percentile(latencies, 99),
                          'max': max(latencies) if latencies else math.nan},
        'fits': {key: result.estimator.get(key) for key in (
            'windows', 'fits_done', 'published', 'fits_rejected', 'fit_errors',
            'global_fits', 'warm_start_fits', 'global_refits', 'skipped_windows',
            'gap_windows')},
        'estimator_input': {key: result.estimator.get(key) for key in (
            'late', 'duplicates', 'bursts', 'out_of_order', 'gaps', 'restarts', 'stale')},
        'controller': {key: result.controller.get(key) for key in (
            'samples', 'published', 'late', 'dropped_pending', 'profiles_received',
            'profiles_accepted', 'profiles_refused', 'limited', 'gaps', 'time_jumps',
            'idle_steps')},
        'simulator': {key: result.simulator.get(key) for key in (
            'samples', 'assist_messages', 'assist_expirations', 'lockstep_timeouts',
            'truths_published')},
        'switches': len(result.switches),
        'accumulation': accumulation_summary(result),
        'topics': result.topics,
        'lost_total': result.lost,
        'load_average': {'start': result.conditions.get('load_start'),
                         'end': result.conditions.get('load_end'),
                         'during_min': min(series['load1']),
                         'during_max': max(series['load1']),
                         'during_mean': sum(series['load1']) / series.rows},
        'cpu_s': at(-1, 'cpu_s') - at(0, 'cpu_s'),
    }
    return summary


#: A change detected up to this long after a switch [simulated s] is that switch's.
DETECTION_HORIZON_S = 120.0


def accumulation_summary(result: SoakResult) -> dict:
    """Return what the accumulation did: profiles, detected changes against the switches, cost.

    Returns
    -------
    dict
        ``accumulate`` (the estimator's parameter), ``block_s``,
        ``accumulated_profiles`` (kind ``accumulated`` on ``driver_profile``),
        ``window_profiles`` (on ``driver_profile/window``), ``driver_changes``
        (the estimator's count), ``changes_at`` (:attr:`SoakResult.changes`:
        when each was announced, simulated s), ``detected`` (per switch: its
        time, driver and the delay [s] of the first change within
        :data:`DETECTION_HORIZON_S` after it and before the next switch, or
        None), ``false_changes`` (every other change: not within that horizon
        after the latest switch before it, or not the first after it),
        ``block_fits``, ``pool_wall_s`` (total) with ``pool_wall_per_hop_ms``
        (over the fitted windows) and ``pool_wall_max_s``.
    """
    est = result.estimator
    parameters = result.conditions.get('estimator_parameters', {})
    accumulate = bool(parameters.get('accumulate', True))
    profiles, windows = result.profiles, result.windows
    kinds = profiles.columns.get('accumulated', ())
    changes = list(result.changes)
    switch_times = [time_s for time_s, _ in result.switches]
    # a switch's detection: the first change after it, if within the horizon and before the
    # next switch; every other change is a false one (also a second within the horizon)
    owner = {}
    for t in changes:
        before = [s for s in switch_times if s <= t]
        if before and t - before[-1] < DETECTION_HORIZON_S:
            owner.setdefault(before[-1], []).append(t)
    claimed = {found[0] for found in owner.values()}
    detected = [{'switch_s': time_s, 'driver': driver,
                 'delay_s': owner[time_s][0] - time_s if time_s in owner else None}
                for time_s, driver in result.switches]
    hops = est.get('windows') or 0
    pool = est.get('pool_wall_s')
    from steer_estimator.online import OnlineConfig
    return {'accumulate': accumulate,
            'block_s': float(parameters.get('block_s', OnlineConfig.block_s)),
            'accumulated_profiles': int(sum(1 for k in kinds if k == 1.0)),
            'window_profiles': windows.rows, 'driver_changes': est.get('driver_changes'),
            'changes_at': changes, 'detected': detected,
            'false_changes': [t for t in changes if t not in claimed],
            'block_fits': est.get('block_fits'), 'pool_wall_s': pool,
            'pool_wall_per_hop_ms': 1e3 * pool / hops if pool is not None and hops else None,
            'pool_wall_max_s': est.get('pool_wall_max_s')}


def _fit_process_rss(series: Series) -> dict:
    """Return the fit process's RSS [MB] after its first fit (min, max, end) and its starts."""
    rows = [(rss, starts) for rss, done, starts in zip(
        series.columns.get('fit_rss_mb', ()), series['fits_done'],
        series.columns.get('fit_process_starts', ())) if done >= 1 and math.isfinite(rss)]
    values = [rss for rss, _ in rows]
    return {'min': min(values) if values else math.nan,
            'max': max(values) if values else math.nan,
            'end': values[-1] if values else math.nan,
            'starts': max((s for _, s in rows), default=0)}


def _mode(result: SoakResult) -> str:
    """Describe how the simulator was paced (lockstep, or the batch sizes used)."""
    c = result.conditions
    if c['lockstep']:
        return 'lockstep'
    if c.get('pace') != 'adaptive':
        return f'batch_size {c["batch_size"]} fixed'
    used = [b for b in result.series.columns.get('batch_min', ()) if math.isfinite(b)]
    low = int(min(used)) if used else c['batch_size']
    return f'batch_size {low}-{c["batch_size"]} adaptive'


def report_lines(result: SoakResult, summary: dict) -> List[str]:
    """Return the human-readable report of a run."""
    c = result.conditions
    mode = _mode(result)
    rss = summary['rss_mb']
    lat = summary['fit_latency_s']
    fits = summary['fits']
    load = summary['load_average']
    child = summary.get('fit_process_rss_mb') or {'starts': 0}
    lines = [
        f'soak: {c["hours"]:g} h simulated ({summary["simulated_s"]:.0f} s) in '
        f'{summary["drive_wall_time_s"]:.0f} s wall ({summary["realtime_factor"]:.2f}x real '
        f'time, {mode}), {summary["switches"]} driver switches'
        + (' -- TIMED OUT' if result.timed_out else ''),
        f'  load average: {load["start"][0]:.2f} at the start, {load["end"][0]:.2f} at the '
        f'end, {load["during_min"]:.2f} .. {load["during_max"]:.2f} during (mean '
        f'{load["during_mean"]:.2f}) on {c["cpus"]} CPUs',
        f'  RSS: {rss["start"]:.1f} MB at the start, {rss["after_warmup"]:.1f} MB after the '
        f'warm-up ({c["warmup_s"] / 60:g} min), {rss["end"]:.1f} MB at the end (max '
        f'{rss["max"]:.1f}, peak {rss["peak_hwm"]:.1f}); slope after the warm-up '
        f'{summary["rss_slope_mb_per_sim_hour"]:+.3f} MB per simulated hour (second half '
        f'{summary["rss_slope_second_half_mb_per_sim_hour"]:+.3f}; of the '
        f'{FLOOR_BLOCK_S / 60:g}-min minima {summary["rss_floor_slope_mb_per_sim_hour"]:+.3f}; '
        f'goal < {SLOPE_GOAL_MB_PER_H:g})',
        f'  Python blocks: {summary["py_blocks"]["start"]:.0f} -> '
        f'{summary["py_blocks"]["after_warmup"]:.0f} -> {summary["py_blocks"]["end"]:.0f} '
        f'({summary["py_blocks_slope_per_sim_hour"]:+.0f} per simulated hour after the '
        f'warm-up); gc objects {summary["gc_objects"]["start"]:.0f} -> '
        f'{summary["gc_objects"]["end"]:.0f}',
        f'  threads: {summary["threads"]["min"]:.0f} .. {summary["threads"]["max"]:.0f}',
        f'  fit process RSS after its first fit: {child["min"]:.1f} .. {child["max"]:.1f} MB '
        f'(end {child["end"]:.1f}), started {child["starts"]:.0f} time(s)'
        if child['starts'] else '  fits in the estimator\'s thread (no fit process)',
        '  queues (max): backlog ' + ', '.join(
            f'{k[len("backlog_"):]} {v:.0f}' for k, v in summary['backlog_max'].items()
            if k != 'backlog_max') + f' (depth {c["signal_depth"]}); estimator buffer '
        f'{summary["estimator_buffered_max"]:.0f} rows (capacity '
        f'{result.estimator.get("buffer_capacity")}); controller pending '
        f'{summary["controller_pending_max"]:.0f}',
        f'  fits: {fits["fits_done"]} done of {fits["windows"]} windows '
        f'({fits["skipped_windows"]} hops skipped while fitting, {fits["gap_windows"]} not '
        f'whole), {fits["published"]} '
        f'published, {fits["fits_rejected"]} rejected, {fits["fit_errors"]} failed; '
        f'{fits["global_fits"]} global, {fits["warm_start_fits"]} warm starts',
        f'  fit latency: p50 {lat["p50"]:.3f} s, p99 {lat["p99"]:.3f} s, max '
        f'{lat["max"]:.3f} s ({lat["count"]} window fits)',
    ] + _accumulation_lines(summary.get('accumulation')) + [
        f'  controller: {summary["controller"]["samples"]} samples, '
        f'{summary["controller"]["profiles_accepted"]} profiles accepted, '
        f'{summary["controller"]["profiles_refused"]} refused, '
        f'{summary["controller"]["limited"]} limited, {summary["controller"]["late"]} late, '
        f'{summary["controller"]["dropped_pending"]} dropped pending',
        '  topic                         subscriber      published   received   lost',
    ]
    for row in result.topics:
        lines.append(f'  {row["topic"]:29s} {row["subscriber"]:13s} {row["published"]:11d} '
                     f'{row["received"]:10d} {row["lost"]:6d}')
    lines.append(f'  lost in total: {result.lost}')
    return lines


def _accumulation_lines(acc: Optional[dict]) -> List[str]:
    """Return the report's lines about the accumulation (none when it was off)."""
    if not acc or not acc['accumulate']:
        return ['  accumulate off: driver_profile carried the window fits']
    found = [d for d in acc['detected'] if d['delay_s'] is not None]
    delays = ', '.join(f'{d["delay_s"]:.0f} s' if d['delay_s'] is not None else 'missed'
                       for d in acc['detected'])
    per_hop = acc['pool_wall_per_hop_ms']
    cost = (f'pooling {per_hop:.1f} ms per fitted window on average, the longest hop '
            f'{acc["pool_wall_max_s"] * 1e3:.1f} ms' if per_hop is not None else
            'pooling cost not reported')
    return [
        f'  accumulate on (block_s {acc["block_s"]:g} s): {acc["accumulated_profiles"]} '
        f'accumulated profiles on driver_profile, {acc["window_profiles"]} window fits on '
        f'driver_profile/window; {cost}; {acc["block_fits"]} block fits',
        f'  driver changes: {acc["driver_changes"]} detected; {len(found)} of '
        f'{len(acc["detected"])} switches within {DETECTION_HORIZON_S:g} s (announced '
        f'{delays or "none"}); {len(acc["false_changes"])} false'
        + (f' (at {", ".join(f"{t:.0f}" for t in acc["false_changes"])} s)'
           if acc['false_changes'] else ''),
    ]


def write_outputs(result: SoakResult, summary: dict, out: str, plots: bool = True) -> List[str]:
    """Write the CSVs, ``summary.json``, the figures (and ``tracemalloc.txt``); return paths."""
    os.makedirs(out, exist_ok=True)
    paths = []
    path = os.path.join(out, 'samples.csv')
    result.series.write_csv(path)
    paths.append(path)
    path = os.path.join(out, 'profiles.csv')
    result.profiles.write_csv(path)
    paths.append(path)
    path = os.path.join(out, 'windows.csv')
    result.windows.write_csv(path)
    paths.append(path)
    path = os.path.join(out, 'summary.json')
    with open(path, 'w') as handle:
        json.dump({'conditions': result.conditions, 'summary': summary,
                   'switches': result.switches, 'changes': result.changes,
                   'estimator': result.estimator,
                   'controller': result.controller, 'simulator': result.simulator},
                  handle, indent=1, default=str)
    paths.append(path)
    if result.tracemalloc_top:
        path = os.path.join(out, 'tracemalloc.txt')
        with open(path, 'w') as handle:
            handle.write('top differences, end of the run against the end of the warm-up\n')
            handle.write('\n'.join(result.tracemalloc_top) + '\n')
        paths.append(path)
    if plots:
        paths += plot(result, summary, out)
    return paths


def plot(result: SoakResult, summary: dict, out: str) -> List[str]:
    """Write ``soak_memory.png``, ``soak_latency.png``, ``soak_drops.png``; return paths."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    c = result.conditions
    series = result.series
    t_h = series['t_sim_h']
    mode = _mode(result)
    load = summary['load_average']
    subtitle = (f'{c["hours"]:g} h simulated in {summary["drive_wall_time_s"] / 60:.0f} min '
                f'wall ({mode}); load average {load["during_min"]:.1f}-'
                f'{load["during_max"]:.1f} on {c["cpus"]} CPUs')
    switches = [t / 3600.0 for t, _ in result.switches]
    paths = []

    def finish(fig, name):
        fig.tight_layout()
        path = os.path.join(out, name)
        fig.savefig(path, dpi=80)
        plt.close(fig)
        paths.append(path)

    def mark_switches(ax):
        for s in switches:
            ax.axvline(s, color='tab:gray', lw=0.6, ls=':')

    # memory and threads
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True,
                                  gridspec_kw={'height_ratios': [3, 1]})
    rss = series['rss_mb']
    ax.plot(t_h, rss, '.-', ms=3, lw=0.8, color='tab:blue', label='RSS (VmRSS)')
    warm = c['warmup_s'] / 3600.0
    after = [i for i, t in enumerate(t_h) if t >= warm]
    slope = summary['rss_slope_mb_per_sim_hour']
    if after and math.isfinite(slope):
        xs = [t_h[i] for i in after]
        mx = sum(xs) / len(xs)
        my = sum(rss[i] for i in after) / len(after)
        ax.plot([xs[0], xs[-1]], [my + slope * (xs[0] - mx), my + slope * (xs[-1] - mx)],
                color='tab:red', lw=1.5,
                label=f'fit after the warm-up: {slope:+.2f} MB per simulated hour')
    child = series.columns.get('fit_rss_mb')
    if child is not None and any(math.isfinite(v) for v in child):
        ax.plot(t_h, list(child), '.-', ms=3, lw=0.8, color='tab:purple',
                label='RSS of the fit process')
    ax.axvspan(0, warm, color='tab:orange', alpha=0.1, label='warm-up')
    mark_switches(ax)
    ax.set_ylabel('RSS [MB]')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='lower right')
    ax.set_title('soak: resident memory\n' + subtitle, fontsize=9)
    ax2.plot(t_h, series['threads'], '.-', ms=3, lw=0.8, color='tab:green')
    ax2.set_ylabel('threads')
    ax2.set_xlabel('simulated time [h] (dotted: driver switches)')
    ax2.grid(alpha=0.3)
    finish(fig, 'soak_memory.png')

    # fit latency
    fig, ax = plt.subplots(figsize=(8, 3.8))
    fits_series = result.windows if result.windows.rows else result.profiles
    if fits_series.rows:
        pt = [t / 3600.0 for t in fits_series['t']]
        ax.plot(pt, fits_series['fit_wall_time'], '.', ms=2, color='tab:gray', alpha=0.5,
                label='each window fit')
    ax.plot(t_h, series['fit_p50'], '-', color='tab:blue',
            label=f'p50 over {c["latency_window_s"] / 60:g} min')
    ax.plot(t_h, series['fit_p99'], '-', color='tab:red',
            label=f'p99 over {c["latency_window_s"] / 60:g} min')
    mark_switches(ax)
    ax.set_ylabel('fit_wall_time [s]')
    ax.set_xlabel('simulated time [h] (dotted: driver switches)')
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='upper right')
    lat = summary['fit_latency_s']
    ax.set_title(f'soak: fit latency (p50 {lat["p50"]:.2f} s, p99 {lat["p99"]:.2f} s, max '
                 f'{lat["max"]:.2f} s)\n' + subtitle, fontsize=9)
    finish(fig, 'soak_latency.png')

    # drops and queues
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ax.plot(t_h, series['backlog_max'], '.-', ms=3, lw=0.8, color='tab:purple',
            label='largest backlog of any subscription since the last sample')
    ax.axhline(c['signal_depth'], color='tab:red', ls='--', lw=1,
               label=f'history depth {c["signal_depth"]}: beyond it samples are lost')
    ax.plot(t_h, series['ctl_pending_max'], '.-', ms=3, lw=0.8, color='tab:olive',
            label='controller: pending stamps (max)')
    ax.set_yscale('symlog', linthresh=10)
    ax.set_ylabel('messages')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc='center right')
    ax.set_title(f'soak: queues and lost samples ({result.lost} lost in total)\n' + subtitle,
                 fontsize=9)
    # what the subscribers saw missing, cumulative: a lost sample leaves a hole in the
    # estimator's window (interpolated in every window it lies in, or a gap) and a stamp
    # without all its signals at the controller
    for name, label in (('est_interpolated', 'estimator: values interpolated'),
                        ('est_gap_steps', 'estimator: gap steps'),
                        ('ctl_dropped_pending', 'controller: incomplete stamps dropped'),
                        ('ctl_late', 'controller: late samples'),
                        ('lockstep_timeouts', 'simulator: lockstep timeouts')):
        if name in series.columns:
            ax2.plot(t_h, series[name], '.-', ms=3, lw=0.8, label=label)
    ax2.set_ylabel('missing (cumulative)')
    ax2.set_xlabel('simulated time [h] (dotted: driver switches)')
    ax2.grid(alpha=0.3)
    lost = ', '.join(f'{row["subscriber"]} {row["topic"]} {row["lost"]}'
                     for row in result.topics if row['lost'])
    ax2.legend(fontsize=7, loc='upper left', title_fontsize=7,
               title='published - received at the end, every topic: '
                     + (lost or '0 lost'))
    mark_switches(ax)
    mark_switches(ax2)
    finish(fig, 'soak_drops.png')
    return paths


def read_csv(path: str) -> Series:
    """Read a CSV written by :meth:`Series.write_csv` back."""
    series = Series()
    with open(path, newline='') as handle:
        reader = csv.reader(handle)
        names = next(reader, [])
        for values in reader:
            series.append({n: float(v) if v != '' else math.nan for n, v in zip(names, values)})
    return series


def load_result(out: str) -> SoakResult:
    """Read the outputs of a run (``samples.csv``, ``profiles.csv``, ``summary.json``) back."""
    result = SoakResult()
    result.series = read_csv(os.path.join(out, 'samples.csv'))
    result.profiles = read_csv(os.path.join(out, 'profiles.csv'))
    if os.path.exists(os.path.join(out, 'windows.csv')):    # runs before 2026-12-21 had none
        result.windows = read_csv(os.path.join(out, 'windows.csv'))
    with open(os.path.join(out, 'summary.json')) as handle:
        saved = json.load(handle)
    result.conditions = saved['conditions']
    result.switches = [tuple(item) for item in saved['switches']]
    result.changes = list(saved.get('changes', ()))
    result.estimator = saved['estimator']
    result.controller = saved['controller']
    result.simulator = saved['simulator']
    summary = saved['summary']
    result.topics = summary['topics']
    result.wall_time = summary['wall_time_s']
    result.sim_wall_time = summary['drive_wall_time_s']
    result.timed_out = summary['timed_out']
    return result


# ---------------------------------------------------------------------------- CLI
def _replot(args, default_out: str) -> int:
    """``--replot DIR``: the report and the figures of a finished run."""
    os.environ.setdefault('MPLBACKEND', 'Agg')
    try:
        result = load_result(args.replot)
    except (OSError, KeyError, ValueError) as exc:
        print(f'soak.py: cannot read the run in {args.replot}: {exc}', file=sys.stderr)
        return 2
    warmup = (args.warmup * 60.0 if args.warmup is not None
              else float(result.conditions['warmup_s']))
    result.conditions['warmup_s'] = warmup
    summary = summarize(result, warmup)
    for line in report_lines(result, summary):
        print(line)
    out = args.out if args.out != default_out else args.replot
    if not args.no_plots:
        os.makedirs(out, exist_ok=True)
        for path in plot(result, summary, out):
            print(f'wrote {path}')
    return 0


def main(argv: Optional[list] = None) -> int:
    """Run the soak from the command line; return the exit code (1: samples lost)."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.replot:
        return _replot(args, parser.get_default('out'))
    quick = args.quick
    hours = args.hours if args.hours is not None else (0.1 if quick else 2.0)
    switch_every = args.switch_every if args.switch_every is not None else (
        120.0 if quick else 600.0)
    sample_every = args.sample_every if args.sample_every is not None else (
        10.0 if quick else 30.0)
    warmup = (args.warmup if args.warmup is not None else (1.0 if quick else 15.0)) * 60.0
    timeout = args.timeout if args.timeout is not None else (900.0 if quick else 3 * 3600.0)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('MPLBACKEND', 'Agg')
    import rclpy
    from rclpy.context import Context
    from rclpy.logging import LoggingSeverity

    mode = 'lockstep' if args.lockstep else f'batch_size {args.batch_size} ({args.pace})'
    print(f'soak.py: {hours:g} h simulated, a switch every {switch_every:g} s through '
          f'{", ".join(DRIVERS)}, {mode}, remnant {args.remnant:g} N m, estimator window '
          f'{args.window:g} s hop {args.hop:g} s, '
          + (f'accumulating (block_s {args.block_s:g} s)' if args.accumulate else
             'window fits only (--no-accumulate)')
          + f', fits in a {args.fit_isolation}, controller '
          f'shared (authority {args.authority:g}); samples every {sample_every:g} s to '
          f'{args.out}/; load average {os.getloadavg()[0]:.2f}', flush=True)

    def on_sample(row, result):
        print(f'  {row["t_sim"] / 60:7.1f} min  wall {row["wall"]:7.1f} s  RSS '
              f'{row["rss_mb"]:7.1f} MB  threads {row["threads"]:.0f}  backlog max '
              f'{row["backlog_max"]:4.0f}  fits {row["fits_done"]:.0f} (rejected '
              f'{row["fits_rejected"]:.0f})  p50/p99 {row["fit_p50"]:.2f}/'
              f'{row["fit_p99"]:.2f} s  batch {row["batch_size"]:.0f}  load '
              f'{row["load1"]:.2f}', flush=True)

    def run(domain_id):
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain_id)
        try:
            return run_soak(hours=hours, switch_every_s=switch_every,
                            sample_every_s=sample_every, latency_window_s=args.latency_window,
                            warmup_s=warmup, batch_size=args.batch_size, pace=args.pace,
                            lockstep=args.lockstep, authority=args.authority,
                            remnant=args.remnant, scenario=args.scenario, seed=args.seed,
                            estimator_parameters={'window_s': args.window, 'hop_s': args.hop,
                                                  'accumulate': bool(args.accumulate),
                                                  'block_s': float(args.block_s),
                                                  'fit_isolation': args.fit_isolation},
                            trace_malloc=args.tracemalloc, context=ctx, on_sample=on_sample,
                            log_level=LoggingSeverity.WARN, timeout=timeout)
        finally:
            ctx.try_shutdown()

    try:
        if args.domain_id is not None:
            result = run(args.domain_id)
        else:
            from steer_common import domains
            with domains.domain_id() as domain_id:
                result = run(domain_id)
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    except ValueError as exc:
        print(f'soak.py: {exc}', file=sys.stderr)
        return 2
    summary = summarize(result, warmup)
    for line in report_lines(result, summary):
        print(line)
    for path in write_outputs(result, summary, args.out, plots=not args.no_plots):
        print(f'wrote {path}')
    if result.tracemalloc_top:
        print('tracemalloc, top differences (end - end of the warm-up):')
        for line in result.tracemalloc_top[:10]:
            print('  ' + line)
    return 1 if result.lost or result.timed_out else 0


if __name__ == '__main__':
    sys.exit(main())
