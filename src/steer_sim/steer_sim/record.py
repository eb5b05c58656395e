r"""``steer-record``: write steering data as a rosbag2 (MCAP) bag, without ROS.

Three sources::

    # a signal CSV (t, curvature, lateral_error[, torque, wheel_angle])
    steer-record out/run1 --csv run1.csv

    # rows as they arrive on stdin (a logger, a pipe from another program)
    my-logger | steer-record out/live --csv -

    # closed-loop lane keeping with a driver (optionally switching drivers)
    steer-record out/drive --driver smooth --scenario mixed-road --duration 120 \
        --seed 1 --remnant 0.2 --switch-at 60 --switch-driver tight

    # another car at a speed that changes, with the sensors a car has (noisy)
    steer-record out/car --driver relaxed --vehicle compact-hatchback \
        --scenario mixed-road-speed --sensors --sensor-noise realistic --wind-lever-arm 0.3

    # the thesis's step-1 data: the identification structure with a parameter
    # set, driven by the road's curvature and the lateral error of a
    # closed-loop reference driver on the same road
    steer-record out/step1 --ident --driver table-2-2 --scenario curvy-road

The bag has the four signal topics (``steer_msgs/ScalarStamped``), with
``--sensors`` (or a CSV with those columns) the speed and sensor topics too,
and, for simulated data, the ground-truth ``steer_msgs/DriverProfile`` at the
start (and at a switch).  ``--vehicle`` records the car in the bag's
metadata, so ``steer-fit BAG`` needs no vehicle.  See :mod:`steer_common.bags`
for the format.

The bag is written as the samples come (:class:`steer_common.bags.BagRecorder`:
a chunk per second of data or of wall time, ``metadata.yaml`` from the
start), so it stays readable if ``steer-record`` is killed at any moment:
the readers recover its messages up to the last chunk written, with a note.
SIGINT and SIGTERM finish the bag with what was recorded (exit code 130).

Bad input: one line on stderr, exit code 2, nothing written -- except for
``--csv -``, whose rows cannot be checked before they arrive: a bad row ends
the recording, the bag keeps the samples before it, and the error line says
so.
"""

from __future__ import annotations

import argparse
import csv
import decimal
import math
import os
import select
import shutil
import signal
import sys
from typing import Iterator, List, Optional, Tuple

import numpy as np
from steer_model.datasets import thesis_step1_data
from steer_model.io import InputDataError, MAX_CSV_LINE, read_signal_csv, SignalTable
from steer_model.profiles import DIFFERENT_DRIVER_NAME, driver_names, parse_driver, \
    simulator_profile_names
from steer_model.scenarios import make_scenario, SCENARIOS, scenario_names

from steer_model.vehicles import VehicleFileError, load_vehicle

from steer_common.bags import ALL_SIGNAL_NAMES, BagError, BagRecorder, BagTopics, \
    DEFAULT_START_TIME_NS, parse_topic_overrides, SIGNAL_NAMES

__all__ = ['main', 'build_parser', 'simulate_closed_loop', 'identification_data',
           'closed_loop_simulation', 'closed_loop_steps', 'stream_csv_rows']

PROG = 'steer-record'


def simulate_closed_loop(driver: str, scenario: str = 'curvy-road',
                         duration: Optional[float] = None, dt: float = 0.01, seed: int = 0,
                         remnant_std: float = 0.0, switch_time: float = 0.0,
                         switch_driver: str = '', speed: Optional[float] = None, *,
                         vehicle: str = '', wind_lever_arm: float = 0.0, noise=None,
                         sensors: bool = False) -> Tuple[SignalTable, List[tuple]]:
    """Closed-loop drive with :class:`steer_sim.simulation.ClosedLoopSimulation`.

    Returns the signals (with ``sensors`` also speed, yaw rate, heading error
    and lateral acceleration) and the ground truth as ``(time,
    GroundTruth)`` pairs: the driver at the start and, with a switch, the
    switch driver from the first sample at or after ``switch_time`` (the
    vehicle state is kept across the switch).  ``ValueError`` for invalid
    or unstable input.
    """
    sim = closed_loop_simulation(driver, scenario, duration, dt, seed, remnant_std,
                                 switch_time, switch_driver, speed, vehicle=vehicle,
                                 wind_lever_arm=wind_lever_arm, noise=noise)
    n = sim.total_samples
    data = np.empty((n, 9))
    truth = [(0.0, sim.ground_truth())]
    for k, (row, change) in enumerate(closed_loop_steps(sim, sensors=True)):
        if change is not None:
            truth.append((row[0], change))
        data[k] = row
    if not np.all(np.isfinite(data)):
        raise ValueError('the simulation diverged')
    columns = [data[:, i].copy() for i in range(9)]
    table = SignalTable(*(columns if sensors else columns[:5]))
    return table, truth


def closed_loop_simulation(driver: str, scenario: str = 'curvy-road',
                           duration: Optional[float] = None, dt: float = 0.01, seed: int = 0,
                           remnant_std: float = 0.0, switch_time: float = 0.0,
                           switch_driver: str = '', speed: Optional[float] = None, *,
                           vehicle: str = '', wind_lever_arm: float = 0.0, noise=None):
    """Set up (and check) the closed-loop drive of :func:`simulate_closed_loop`.

    ``speed`` ``None``: the scenario's speed profile, or its constant speed
    on the thesis's car (else the vehicle's default speed).  ``noise``: a
    :class:`steer_sim.simulation.SensorNoise` (default none).  Returns the
    :class:`steer_sim.simulation.ClosedLoopSimulation`; nothing is simulated
    yet.  ``ValueError`` for invalid or unstable input.
    """
    from .simulation import ClosedLoopSimulation, SensorNoise, SimulationConfig
    spec = make_scenario(scenario)
    duration = spec.default_duration if duration is None else float(duration)
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f'duration must be positive, got {duration!r}')
    if speed is None:
        speed = 0.0 if (spec.varying_speed or vehicle) else spec.speed
    config = SimulationConfig(driver=driver, scenario=scenario, speed=float(speed),
                              remnant_std=float(remnant_std), seed=int(seed), dt=float(dt),
                              duration=duration, switch_time=float(switch_time),
                              switch_driver=switch_driver, vehicle=vehicle,
                              wind_lever_arm=float(wind_lever_arm),
                              noise=noise if noise is not None else SensorNoise())
    return ClosedLoopSimulation(config)


def closed_loop_steps(sim, sensors: bool = False
                      ) -> Iterator[Tuple[Tuple[float, ...], Optional[object]]]:
    """Step ``sim`` to its end: ``((t, curvature, lateral_error, torque, wheel_angle), truth)``.

    With ``sensors`` the row goes on with speed, yaw rate, heading error and
    lateral acceleration.  ``truth`` is the new ground truth when the driver
    changed at this sample (a switch), else ``None``; the driver at the
    start is ``sim.ground_truth()`` before the first step.
    """
    version = sim.truth_version
    for _ in range(sim.total_samples):
        s = sim.step()
        change = None
        if sim.truth_version != version:
            version = sim.truth_version
            change = sim.ground_truth()
        row = (s.t, s.curvature, s.lateral_error, s.torque, s.wheel_angle)
        if sensors:
            row += (s.speed, s.yaw_rate, s.heading_error, s.lateral_acceleration)
        yield row, change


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
        'header stamps = --start-time + t; receive times = stamps.  The bag is written as\n'
        'the samples come and stays readable if steer-record is killed (the readers recover\n'
        'it up to the last chunk written); SIGINT/SIGTERM finish it (exit code 130).\n'
        'Bad input: one line on stderr and exit code 2; nothing is written (--csv -: a bad\n'
        'row ends the recording, the bag keeps the rows before it).')
    parser = _Parser(prog=PROG, description='Write steering data (CSV, closed-loop simulation '
                     'or the thesis identification structure) as a rosbag2 MCAP bag that '
                     '`ros2 bag play` plays.', epilog=epilog,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('bag', metavar='OUT_BAG', help='bag directory to create')
    source = parser.add_argument_group('source (one of --csv, --driver, --ident --driver)')
    source.add_argument('--csv', metavar='IN.csv',
                        help='signal CSV: t, curvature, lateral_error[, torque, wheel_angle]; '
                        '- reads the rows from stdin as they arrive')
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
    sim.add_argument('--vehicle', default=None, metavar='NAME|FILE',
                     help='the car: a shipped vehicle or a vehicle file (default '
                     'thesis-sedan); recorded in the bag (also for --csv)')
    sim.add_argument('--speed', type=float, default=None, metavar='V',
                     help='closed loop: constant speed [m/s] (default: the scenario\'s speed '
                     'profile, or its speed / the vehicle\'s default speed)')
    sim.add_argument('--sensors', action='store_true',
                     help='closed loop: also record vehicle/speed, vehicle/yaw_rate, '
                     'vehicle/heading_error, vehicle/lateral_acceleration')
    sim.add_argument('--sensor-noise', choices=('none', 'realistic'), default='none',
                     help='closed loop: white noise on every recorded signal: none '
                     '(default) or a real car\'s sensors (steer_sim.simulation.REALISTIC_NOISE)')
    sim.add_argument('--wind-lever-arm', type=float, default=0.0, metavar='M',
                     help='closed loop: the wind acts this far ahead of the centre of gravity '
                     '[m] (default 0)')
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
    closed_only = [flag for flag, value in (('--speed', args.speed),
                                            ('--sensors', args.sensors or None),
                                            ('--sensor-noise', None if args.sensor_noise == 'none'
                                             else args.sensor_noise),
                                            ('--wind-lever-arm', args.wind_lever_arm or None))
                   if value is not None]
    if closed_only and (args.csv or args.ident):
        raise ValueError(f'{", ".join(closed_only)}: only for the closed-loop simulation')
    if args.speed is not None and not (math.isfinite(args.speed) and args.speed > 0):
        raise ValueError(f'--speed must be a positive speed in m/s, got {args.speed:g}')
    if not math.isfinite(args.wind_lever_arm):
        raise ValueError(f'--wind-lever-arm must be finite, got {args.wind_lever_arm:g}')
    args.vehicle_parameters = None
    if args.vehicle is not None:
        try:
            vehicle = load_vehicle(args.vehicle)
        except VehicleFileError as error:
            raise ValueError(str(error)) from None
        note = vehicle.defaulted_note()
        if note:
            print(f'{PROG}: {note}', file=sys.stderr)
        args.vehicle_parameters = vehicle.parameters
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


#: Wall seconds without a complete line on stdin after which the pending chunk is written.
IDLE_FLUSH_S = 1.0


def stream_csv_rows(stream, required: Tuple[str, ...] = ('t', 'curvature', 'lateral_error'),
                    idle_s: float = IDLE_FLUSH_S, label: str = '<stdin>'):
    """Parse a signal CSV from a pipe as its lines arrive.

    Parameters
    ----------
    stream : file object with a ``fileno()``
        Read with :func:`os.read` (nothing waits for a full buffer).
    required : tuple of str
        Columns the header must have.
    idle_s : float
        Yield ``None`` when no complete line arrived for this long.
    label : str
        Name of the stream in error messages.

    Yields
    ------
    tuple of str, then tuple of float or None
        First the signal names of the header (``t`` first, in
        :data:`steer_model.io.SIGNAL_COLUMNS` order), then one tuple of values
        per data row in that order, and ``None`` on idle.

    Raises
    ------
    InputDataError
        A bad header, a line over :data:`steer_model.io.MAX_CSV_LINE`
        characters, a cell that is not a number, NaN or infinite values,
        time that does not increase, a stream that ends before the header.
    """
    fd = stream.fileno()
    buffer = b''
    number = 0
    names = indices = None
    last_t = None

    def parse(text: str):
        nonlocal names, indices, last_t
        try:
            cells = next(csv.reader([text]), [])
        except csv.Error as error:
            raise InputDataError(f'{label}: line {number}: not a CSV line ({error})') from None
        if names is None:
            header = [c.strip() for c in cells]
            if header and header[0].startswith('\ufeff'):
                header[0] = header[0][1:]
            missing = [c for c in required if c not in header]
            if missing:
                shown = ', '.join(header)[:200]
                raise InputDataError(f'{label}: missing column(s) {", ".join(missing)} '
                                     f'(found {shown or "none"})')
            twice = [n for n in SIGNAL_COLUMNS_ALL if header.count(n) > 1]
            if twice:
                raise InputDataError(f'{label}: column(s) {", ".join(twice)} appear more '
                                     'than once in the header')
            names = tuple(n for n in SIGNAL_COLUMNS_ALL if n in header)
            indices = [header.index(n) for n in names]
            return names
        if not any(c.strip() for c in cells):
            return ()
        row = []
        for name, index in zip(names, indices):
            cell = cells[index] if index < len(cells) else ''
            try:
                value = float(cell)
            except ValueError:
                raise InputDataError(f'{label}: line {number}: column {name} is not a number '
                                     f'({cell[:40]!r})') from None
            if not math.isfinite(value):
                raise InputDataError(f'{label}: line {number}: column {name} is {value} (NaN '
                                     'or infinite values are not allowed)')
            row.append(value)
        if last_t is not None and row[0] <= last_t:
            what = 'repeated' if row[0] == last_t else 'going backwards'
            raise InputDataError(f'{label}: line {number}: time does not increase (t = '
                                 f'{last_t:.9g} then {row[0]:.9g}: {what})')
        last_t = row[0]
        return tuple(row)

    def lines_of(data: bytes):
        nonlocal number
        for raw in data.split(b'\n'):
            number += 1
            try:
                text = raw.decode('utf-8')
            except UnicodeDecodeError:
                raise InputDataError(f'{label}: line {number}: not UTF-8 text') from None
            if not text.strip():
                continue
            item = parse(text.rstrip('\r'))
            if item != ():
                yield item

    while True:
        ready, _, _ = select.select([fd], [], [], idle_s)
        if not ready:
            yield None
            continue
        block = os.read(fd, 1 << 16)
        if not block:
            break
        buffer += block
        if b'\n' not in buffer:
            if len(buffer) > MAX_CSV_LINE:
                raise InputDataError(f'{label}: line {number + 1} is longer than '
                                     f'{MAX_CSV_LINE} characters (not a signal CSV?)')
            continue
        complete, _, buffer = buffer.rpartition(b'\n')
        yield from lines_of(complete)
    if buffer.strip():
        yield from lines_of(buffer)
    if names is None:
        raise InputDataError(f'{label}: the stream ended before a header line')


SIGNAL_COLUMNS_ALL = ('t',) + ALL_SIGNAL_NAMES


class _Stop:
    """SIGINT/SIGTERM while recording: finish the bag at the next sample."""

    def __init__(self):
        self.requested = False
        self._previous = {}

    def __enter__(self):
        if sys.platform != 'win32':
            for number in (signal.SIGINT, signal.SIGTERM):
                try:
                    self._previous[number] = signal.signal(number, self._handle)
                except ValueError:      # not the main thread: no handler, default behaviour
                    pass
        return self

    def _handle(self, signum, frame):
        self.requested = True

    def __exit__(self, *exc):
        for number, handler in self._previous.items():
            signal.signal(number, handler)


class _Partial(Exception):
    """Bad stdin input after some samples were recorded (the bag keeps them)."""


def _stamp(start_ns: int, t: float) -> int:
    return start_ns + int(np.rint(t * 1e9))


def _table_events(table: SignalTable, truth, signals, start_ns: int):
    """Events of a finished table: profiles before the samples of the same stamp."""
    stamps = [_stamp(start_ns, t) for t in table.t.tolist()]
    if stamps and (stamps[0] < 0 or stamps[-1] >= 2**63):
        raise BagError('header stamps out of range (start time + t must lie in [0, 2^63) ns)')
    if any(b <= a for a, b in zip(stamps, stamps[1:])):
        raise BagError('t does not increase at nanosecond resolution')
    columns = [getattr(table, n) for n in signals[1:]]
    for name, values in zip(signals[1:], columns):
        bad = ~np.isfinite(values)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise BagError(f'{name} is {values[i]} at t = {table.t[i]:g} s (NaN or infinite '
                           'values cannot be written)')
    pending = sorted(((float(t), driver) for t, driver in truth), key=lambda item: item[0])

    def generate():
        rows = zip(table.t.tolist(), *(c.tolist() for c in columns))
        for row in rows:
            while pending and pending[0][0] <= row[0]:
                when, driver = pending.pop(0)
                yield 'profile', when, driver
            yield 'sample', row[0], row[1:]
        for when, driver in pending:
            yield 'profile', when, driver
    return generate()


def _simulation_events(sim, start_ns: int, sensors: bool = False):
    duration = sim.total_samples * sim.config.dt
    if _stamp(start_ns, duration) >= 2**63:
        raise BagError('header stamps out of range (start time + t must lie in [0, 2^63) ns)')

    def generate():
        yield 'profile', 0.0, sim.ground_truth()
        for row, change in closed_loop_steps(sim, sensors):
            if not all(math.isfinite(v) for v in row):
                raise ValueError(f'the simulation diverged at t = {row[0]:g} s')
            if change is not None:
                yield 'profile', row[0], change
            yield 'sample', row[0], row[1:]
    return generate()


def _stdin_events(stream, label: str = '<stdin>'):
    rows = stream_csv_rows(stream, label=label)
    signals = next(rows)

    def generate():
        for row in rows:
            if row is None:
                yield ('idle',)
            else:
                yield 'sample', row[0], row[1:]
    return signals, generate()


def _source(args, scenario: str):
    """(signal names with t first, events, custom data, has ground truth)."""
    custom = {}
    if args.csv == '-':
        custom.update({'steer.source': 'csv (stdin)'})
        signals, events = _stdin_events(sys.stdin)
        return signals, events, custom, False
    if args.csv:
        table = read_signal_csv(args.csv, required=('t', 'curvature', 'lateral_error'))
        custom.update({'steer.source': 'csv', 'steer.csv': os.path.basename(args.csv)})
        signals = ('t',) + tuple(n for n in ALL_SIGNAL_NAMES if getattr(table, n) is not None)
        return signals, _table_events(table, [], signals, args.start_time_ns), custom, False
    if args.ident:
        table, truth = identification_data(args.driver, scenario, args.reference_driver,
                                           args.duration, args.dt, args.seed)
        custom.update({'steer.source': 'identification structure', 'steer.driver': args.driver,
                       'steer.scenario': scenario,
                       'steer.reference_driver': args.reference_driver})
        truth = [] if args.no_ground_truth else truth
        return (('t',) + SIGNAL_NAMES, _table_events(table, truth, ('t',) + SIGNAL_NAMES,
                                                     args.start_time_ns), custom, bool(truth))
    from .simulation import REALISTIC_NOISE, SensorNoise
    noise = REALISTIC_NOISE if args.sensor_noise == 'realistic' else SensorNoise()
    sim = closed_loop_simulation(args.driver, scenario, args.duration, args.dt, args.seed,
                                 args.remnant, args.switch_at, args.switch_driver, args.speed,
                                 vehicle=args.vehicle or '', wind_lever_arm=args.wind_lever_arm,
                                 noise=noise)
    custom.update({'steer.source': 'closed loop', 'steer.driver': args.driver,
                   'steer.scenario': scenario, 'steer.remnant_std': f'{args.remnant:g}'})
    if args.switch_driver:
        custom['steer.switch'] = f'{args.switch_driver} at {args.switch_at:g} s'
    if args.wind_lever_arm:
        custom['steer.wind_lever_arm'] = f'{args.wind_lever_arm:g}'
    if noise.any:
        custom['steer.sensor_noise'] = args.sensor_noise
    args.vehicle_parameters = sim.vehicle if args.vehicle is not None else None
    events = _simulation_events(sim, args.start_time_ns, args.sensors)
    if args.no_ground_truth:
        events = (e for e in events if e[0] != 'profile')
    names = ALL_SIGNAL_NAMES if args.sensors else SIGNAL_NAMES
    return ('t',) + names, events, custom, not args.no_ground_truth


def _remove(path: str) -> None:
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path, ignore_errors=True)
    elif os.path.lexists(path):
        os.remove(path)


def _run(args, stop: Optional[_Stop] = None):
    """Record; return (samples, seconds, BagInfo, interrupted)."""
    _check_args(args)
    topics = BagTopics.coerce(parse_topic_overrides(args.topic))
    if not args.force and os.path.lexists(args.bag):
        raise ValueError(f'{args.bag} exists already (use --force to replace it)')
    scenario = args.scenario or 'curvy-road'
    signals, events, custom, truth = _source(args, scenario)
    if not args.csv:
        custom.update({'steer.seed': str(args.seed), 'steer.dt': f'{args.dt:g}'})
    if args.description:
        custom['steer.description'] = args.description
    stdin = args.csv == '-'
    # --force: the old bag is kept aside (hidden) until the new one has samples
    old = None
    if os.path.lexists(args.bag):
        parent, name = os.path.split(os.path.abspath(args.bag))
        old = os.path.join(parent, f'.{name}.replaced-{os.getpid()}')
        os.rename(args.bag, old)
    try:
        recorder = BagRecorder(args.bag, topics, signals=signals[1:], ground_truth=truth,
                               custom_data=custom, compression=not args.no_compression,
                               vehicle=args.vehicle_parameters)
    except BaseException:
        if old is not None:
            os.rename(old, args.bag)
        raise
    samples, first, last, interrupted = 0, None, None, False
    try:
        for event in events:
            if stop is not None and stop.requested:
                interrupted = True
                break
            if event[0] == 'idle':
                recorder.flush()
                continue
            stamp = _stamp(args.start_time_ns, event[1])
            if event[0] == 'profile':
                recorder.write_profile(stamp, event[2])
                continue
            recorder.write_sample(stamp, dict(zip(signals[1:], event[2])))
            samples += 1
            first = event[1] if first is None else first
            last = event[1]
    except (BagError, InputDataError, ValueError, OSError) as error:
        recorder.close()
        if stdin and samples:
            if old is not None:
                _remove(old)
            raise _Partial(f'{error}; the recording ends there: {args.bag} holds the '
                           f'{samples} samples before it') from None
        _remove(args.bag)
        if old is not None:
            os.rename(old, args.bag)
        raise
    except BaseException:       # KeyboardInterrupt outside main's handler, a bug: keep the bag
        recorder.close()
        raise
    interrupted = interrupted or (stop is not None and stop.requested)
    info = recorder.close()
    if not samples:
        _remove(args.bag)
        if old is not None:
            os.rename(old, args.bag)
        if interrupted:
            return 0, 0.0, None, True
        raise InputDataError(f'{"<stdin>" if stdin else "the input"}: no data rows; nothing '
                             'written')
    if old is not None:
        _remove(old)
    return samples, (last - first), info, interrupted


def main(argv=None) -> int:
    """Entry point of ``steer-record``; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as done:      # --help (0) or a usage error (2, one line printed)
        return done.code if isinstance(done.code, int) else 2
    try:
        with _Stop() as stop:
            samples, seconds, info, interrupted = _run(args, stop)
    except (BagError, InputDataError, ValueError, OSError, _Partial) as error:
        text = ' '.join(str(error).split()) or type(error).__name__
        print(f'{PROG}: error: {text}', file=sys.stderr)
        return 2
    if interrupted:
        if info is None:
            print(f'{PROG}: interrupted; nothing written', file=sys.stderr)
        else:
            print(f'{PROG}: interrupted; {args.bag} holds the first {samples} samples '
                  f'({seconds:.2f} s)', file=sys.stderr)
        return 130
    size = sum(os.path.getsize(f) for f in info.storage_files)
    print(f'wrote {args.bag}: {samples} samples, {info.duration:.2f} s, '
          f'{info.message_count} messages, {size / 1e6:.2f} MB')
    for topic in info.topics.values():
        print(f'  {topic.name:32s} {topic.msgtype:30s} {topic.message_count:7d}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
