r"""``steer-record``: write steering data as a rosbag2 (MCAP) bag, without ROS.

Three sources::

    # a signal CSV (t, curvature, lateral_error[, torque, wheel_angle])
    steer-record out/run1 --csv run1.csv

    # closed-loop lane keeping with a driver (optionally switching drivers)
    steer-record out/drive --driver smooth --scenario mixed-road --duration 120 \
        --seed 1 --remnant 0.2 --switch-at 60 --switch-driver tight

    # the thesis's step-1 data: the identification structure with a parameter
    # set, driven by the road's curvature and the lateral error of a
    # closed-loop reference driver on the same road
    steer-record out/step1 --ident --driver table-2-2 --scenario curvy-road

The bag has the four signal topics (``steer_msgs/ScalarStamped``) and, for
simulated data, the ground-truth ``steer_msgs/DriverProfile`` at the start
(and at a switch).  See :mod:`steer_common.bags` for the format.  Bad input:
one line on stderr, exit code 2, nothing written.
"""

from __future__ import annotations

import argparse
import decimal
import math
import os
import sys
from typing import List, Optional, Tuple

import numpy as np
from steer_model.datasets import thesis_step1_data
from steer_model.io import InputDataError, read_signal_csv, SignalTable
from steer_model.profiles import DIFFERENT_DRIVER_NAME, driver_names, parse_driver, \
    simulator_profile_names
from steer_model.scenarios import make_scenario, SCENARIOS, scenario_names

from steer_common.bags import BagError, BagTopics, DEFAULT_START_TIME_NS, parse_topic_overrides, \
    write_bag

__all__ = ['main', 'build_parser', 'simulate_closed_loop', 'identification_data']

PROG = 'steer-record'


def simulate_closed_loop(driver: str, scenario: str = 'curvy-road',
                         duration: Optional[float] = None, dt: float = 0.01, seed: int = 0,
                         remnant_std: float = 0.0, switch_time: float = 0.0,
                         switch_driver: str = '', speed: Optional[float] = None
                         ) -> Tuple[SignalTable, List[tuple]]:
    """Closed-loop drive with :class:`steer_sim.simulation.ClosedLoopSimulation`.

    Returns the four signals and the ground truth as ``(time, GroundTruth)``
    pairs: the driver at the start and, with a switch, the switch driver
    from the first sample at or after ``switch_time`` (the vehicle state is
    kept across the switch).  ``ValueError`` for invalid or unstable input.
    """
    from .simulation import ClosedLoopSimulation, SimulationConfig
    spec = make_scenario(scenario)
    duration = spec.default_duration if duration is None else float(duration)
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f'duration must be positive, got {duration!r}')
    config = SimulationConfig(driver=driver, scenario=scenario,
                              speed=spec.speed if speed is None else float(speed),
                              remnant_std=float(remnant_std), seed=int(seed), dt=float(dt),
                              duration=duration, switch_time=float(switch_time),
                              switch_driver=switch_driver)
    sim = ClosedLoopSimulation(config)
    n = sim.total_samples
    data = np.empty((n, 5))
    truth = [(0.0, sim.ground_truth())]
    version = sim.truth_version
    for k in range(n):
        s = sim.step()
        if sim.truth_version != version:
            version = sim.truth_version
            truth.append((s.t, sim.ground_truth()))
        data[k] = (s.t, s.curvature, s.lateral_error, s.torque, s.wheel_angle)
    if not np.all(np.isfinite(data)):
        raise ValueError('the simulation diverged')
    table = SignalTable(*(data[:, i].copy() for i in range(5)))
    return table, truth


def identification_data(driver: str, scenario: str = 'curvy-road',
                        reference_driver: str = 'smooth', duration: Optional[float] = None,
                        dt: float = 0.01, seed: int = 0) -> Tuple[SignalTable, list]:
    """Thesis step-1 data (:func:`steer_model.datasets.thesis_step1_data`) and its truth.

    ``driver`` is a full or simplified parameter set (name or explicit
    values); the lateral error is the closed-loop ``reference_driver``'s
    (without remnant) on ``scenario``.
    """
    spec = parse_driver(driver)
    if spec.model == DIFFERENT_DRIVER_NAME:
        raise ValueError(f'the {DIFFERENT_DRIVER_NAME} driver is a closed-loop model; '
                         'drop --ident')
    duration = make_scenario(scenario).default_duration if duration is None else duration
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f'duration must be positive, got {duration!r}')
    table = thesis_step1_data(spec.values, spec.model, scenario, reference_driver,
                              duration, dt, seed)
    if not (np.all(np.isfinite(table.torque)) and np.all(np.isfinite(table.wheel_angle))):
        raise ValueError('the identification structure diverged with these parameters')
    return table, [(0.0, spec)]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2)."""

    def error(self, message):
        self.exit(2, f'{self.prog}: error: {message} (see --help)\n')


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of ``steer-record``."""
    topics = BagTopics()
    epilog = (
        'drivers (--driver; also explicit K_p=..,K_c=..,T_I=..,T_L=..,tau_p=..[,K_r=..,K_t=..]):\n'
        f'  closed loop: {", ".join(simulator_profile_names())}, {DIFFERENT_DRIVER_NAME}\n'
        '  --ident: ' + ', '.join(n for n in driver_names() if n.startswith('table-'))
        + ' (or any cybernetic driver)\n\nscenarios (--scenario):\n'
        + '\n'.join(f'  {n:16s} {SCENARIOS[n].description}' for n in scenario_names())
        + '\n\ntopics (steer_msgs/msg/ScalarStamped, SI units; rename with --topic NAME=TOPIC):\n'
        + '\n'.join(f'  {name:14s} {topic}' for name, topic in topics.signals().items())
        + f'\n  ground_truth   {topics.ground_truth} (steer_msgs/msg/DriverProfile)\n\n'
        'header stamps = --start-time + t; receive times = stamps.  Bad input: one line on\n'
        'stderr and exit code 2; nothing is written.')
    parser = _Parser(prog=PROG, description='Write steering data (CSV, closed-loop simulation '
                     'or the thesis identification structure) as a rosbag2 MCAP bag that '
                     '`ros2 bag play` plays.', epilog=epilog,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('bag', metavar='OUT_BAG', help='bag directory to create')
    source = parser.add_argument_group('source (one of --csv, --driver, --ident --driver)')
    source.add_argument('--csv', metavar='IN.csv',
                        help='signal CSV: t, curvature, lateral_error[, torque, wheel_angle]')
    source.add_argument('--driver', help='driver name or explicit values (simulated data)')
    source.add_argument('--ident', action='store_true',
                        help='identification structure (thesis step 1) instead of closed loop')
    sim = parser.add_argument_group('simulation')
    sim.add_argument('--scenario', default=None, help='scenario (default curvy-road)')
    sim.add_argument('--duration', type=float, default=None, metavar='S',
                     help='seconds (default: the scenario length)')
    sim.add_argument('--dt', type=float, default=0.01, help='sample time [s] (default 0.01)')
    sim.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    sim.add_argument('--remnant', type=float, default=0.0, metavar='STD',
                     help='closed loop: driver remnant torque std [N m] (default 0)')
    sim.add_argument('--switch-at', type=float, default=0.0, metavar='T',
                     help='closed loop: time [s] at which --switch-driver takes the wheel')
    sim.add_argument('--switch-driver', default='', metavar='NAME',
                     help='closed loop: the driver after the switch')
    sim.add_argument('--reference-driver', default='smooth', metavar='NAME',
                     help='--ident: closed-loop driver whose lateral error drives the '
                     'identification structure (default smooth)')
    out = parser.add_argument_group('bag')
    out.add_argument('--start-time', default=str(DEFAULT_START_TIME_NS // 10**9),
                     metavar='SEC', help='header stamp of t = 0, seconds since the epoch '
                     '(default %(default)s = 2016-01-01T00:00:00Z)')
    out.add_argument('--topic', action='append', default=[], metavar='NAME=TOPIC',
                     help='rename a topic (NAME: curvature, lateral_error, torque, '
                     'wheel_angle, ground_truth); repeatable')
    out.add_argument('--no-ground-truth', action='store_true',
                     help='do not write the ground-truth driver profiles')
    out.add_argument('--no-compression', action='store_true',
                     help='do not zstd-compress the MCAP chunks')
    out.add_argument('--description', default='', help='stored in metadata.yaml custom_data')
    out.add_argument('--force', action='store_true', help='replace OUT_BAG if it exists')
    return parser


def _check_args(args) -> None:
    if args.csv and (args.driver or args.ident):
        raise ValueError('--csv cannot be combined with --driver or --ident')
    if not args.csv and not args.driver:
        raise ValueError('give a source: --csv IN.csv, or --driver NAME (closed loop; '
                         'with --ident the identification structure)')
    if args.csv:
        used = [flag for flag, value in (('--scenario', args.scenario),
                                         ('--duration', args.duration),
                                         ('--remnant', args.remnant or None),
                                         ('--switch-at', args.switch_at or None),
                                         ('--switch-driver', args.switch_driver or None))
                if value is not None]
        if used:
            raise ValueError(f'{", ".join(used)}: only for simulated data, not with --csv')
    if args.ident and (args.remnant or args.switch_at or args.switch_driver):
        raise ValueError('--remnant, --switch-at and --switch-driver are for the closed loop, '
                         'not --ident')
    if bool(args.switch_at) != bool(args.switch_driver):
        raise ValueError('--switch-at and --switch-driver go together')
    for flag, value, positive in (('--dt', args.dt, True), ('--duration', args.duration, True),
                                  ('--remnant', args.remnant, False),
                                  ('--switch-at', args.switch_at, False)):
        if value is None:
            continue
        if not math.isfinite(value) or value < 0 or (positive and value == 0):
            raise ValueError(f'{flag} must be {"positive" if positive else "non-negative"}, '
                             f'got {value:g}')
    try:
        args.start_time_ns = int(decimal.Decimal(args.start_time) * 10**9)
    except (decimal.InvalidOperation, ValueError, OverflowError):
        raise ValueError(f'--start-time must be seconds since the epoch, got '
                         f'{args.start_time!r}') from None
    if not 0 <= args.start_time_ns < 2**63:
        raise ValueError(f'--start-time out of range: {args.start_time}')
    if args.seed < 0:
        raise ValueError(f'--seed must be non-negative, got {args.seed}')


def _run(args):
    _check_args(args)
    topics = BagTopics.coerce(parse_topic_overrides(args.topic))
    if not args.force and os.path.lexists(args.bag):
        raise ValueError(f'{args.bag} exists already (use --force to replace it)')
    scenario = args.scenario or 'curvy-road'
    custom = {}
    if args.csv:
        table = read_signal_csv(args.csv, required=('t', 'curvature', 'lateral_error'))
        truth = []
        custom.update({'steer.source': 'csv', 'steer.csv': os.path.basename(args.csv)})
    elif args.ident:
        table, truth = identification_data(args.driver, scenario, args.reference_driver,
                                           args.duration, args.dt, args.seed)
        custom.update({'steer.source': 'identification structure', 'steer.driver': args.driver,
                       'steer.scenario': scenario,
                       'steer.reference_driver': args.reference_driver})
    else:
        table, truth = simulate_closed_loop(args.driver, scenario, args.duration, args.dt,
                                            args.seed, args.remnant, args.switch_at,
                                            args.switch_driver)
        custom.update({'steer.source': 'closed loop', 'steer.driver': args.driver,
                       'steer.scenario': scenario, 'steer.remnant_std': f'{args.remnant:g}'})
        if args.switch_driver:
            custom['steer.switch'] = f'{args.switch_driver} at {args.switch_at:g} s'
    if not args.csv:
        custom.update({'steer.seed': str(args.seed), 'steer.dt': f'{args.dt:g}'})
    if args.description:
        custom['steer.description'] = args.description
    if args.no_ground_truth:
        truth = []
    info = write_bag(args.bag, table, truth, start_time_ns=args.start_time_ns, topics=topics,
                     custom_data=custom, compression=not args.no_compression,
                     overwrite=args.force)
    return table, info


def main(argv=None) -> int:
    """Entry point of ``steer-record``; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as done:      # --help (0) or a usage error (2, one line printed)
        return done.code if isinstance(done.code, int) else 2
    try:
        table, info = _run(args)
    except (BagError, InputDataError, ValueError, OSError) as error:
        text = ' '.join(str(error).split()) or type(error).__name__
        print(f'{PROG}: error: {text}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted; nothing written', file=sys.stderr)
        return 130
    size = sum(os.path.getsize(f) for f in info.storage_files)
    print(f'wrote {args.bag}: {len(table)} samples, {info.duration:.2f} s, '
          f'{info.message_count} messages, {size / 1e6:.2f} MB')
    for topic in info.topics.values():
        print(f'  {topic.name:32s} {topic.msgtype:30s} {topic.message_count:7d}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
