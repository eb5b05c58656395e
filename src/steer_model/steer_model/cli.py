r"""``steer-simulate``: simulate the human-vehicle model and write a CSV.

Closed loop (the driver keeps the lane on a scenario)::

    steer-simulate --structure closed --scenario curvy-road --driver smooth \\
        --duration 50 --dt 0.01 --seed 1 --csv out.csv --plot out.png

A recorded road (a CSV with ``t, curvature``) and a fitted driver (the JSON
``steer-fit --json`` writes, or a DriverProfile as YAML/JSON): how would this
driver take this road? ::

    steer-simulate --structure closed --road ROAD.csv --driver FIT.json --csv out.csv

Another car, another speed, the sensors it has::

    steer-simulate --vehicle compact-hatchback --scenario mixed-road-speed --sensors \
        --wind-lever-arm 0.3 --csv out.csv       # 10-30 m/s; speed, yaw_rate, ... columns
    steer-simulate --vehicle my_car.yaml --speed 15 --csv out.csv

Identification structure (torque and wheel angle computed from a recorded
curvature and lateral error)::

    steer-simulate --structure ident --inputs IN.csv --driver table-2-2 --csv out.csv

Bad input gives one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from .datasets import closed_loop_run, identification_run
from .io import InputDataError, SignalTable, read_signal_csv, resample_uniform, \
    write_signal_csv
from .profiles import DRIVER_FILE_SUFFIXES, driver_names, get_driver, parse_driver, \
    read_driver_document, simulator_profile_names
from .scenarios import SCENARIOS, ScenarioSignals, remnant_torque, scenario_names
from .vehicles import VehicleFileError, load_vehicle, vehicle_names

__all__ = ['main', 'build_parser', 'read_road']


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of ``steer-simulate``."""
    drivers = []
    for name in driver_names():
        spec = get_driver(name)
        drivers.append(f'  {name:20s} {spec.model:14s} {spec.description}')
    scenarios = [f'  {name:20s} {SCENARIOS[name].description}' for name in scenario_names()]
    epilog = ('drivers (--driver NAME, or explicit K_p=..,K_c=..,T_I=..,T_L=..,tau_p=..'
              '[,K_r=..,K_t=..]):\n' + '\n'.join(drivers)
              + '\n\nclosed-loop-stable simulator profiles: '
              + ', '.join(simulator_profile_names())
              + '\n\nscenarios (--scenario):\n' + '\n'.join(scenarios)
              + '\n\nvehicles (--vehicle NAME, or a vehicle file): ' + ', '.join(vehicle_names())
              + '\n\nCSV columns: t [s], curvature [1/m], lateral_error [m], torque [N m], '
              'wheel_angle [rad, steering wheel]; with --sensors (or a speed that changes) '
              'also speed [m/s], yaw_rate [rad/s], heading_error [rad], '
              'lateral_acceleration [m/s^2]; left positive.')
    parser = argparse.ArgumentParser(
        prog='steer-simulate', description='Simulate the cybernetic steering model '
        '(G. Xin, 2016) in closed loop or in the identification structure.',
        epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--structure', choices=('closed', 'ident'), default='closed',
                        help='closed-loop lane keeping, or the identification structure '
                        'driven by --inputs (default: closed)')
    parser.add_argument('--scenario', default='curvy-road',
                        help='closed loop: scenario name (default: curvy-road)')
    parser.add_argument('--driver', default='smooth',
                        help='driver name, explicit parameter values, or a profile file: the '
                        'JSON steer-fit --json writes, a DriverProfile as YAML or JSON '
                        '(default: smooth)')
    parser.add_argument('--road', metavar='ROAD.csv',
                        help='closed loop: drive this road instead of a scenario: a CSV with '
                        't [s] and curvature [1/m] on a uniform time base (its step is the '
                        'sample time); one output row per road sample, no wind')
    parser.add_argument('--duration', type=float, default=None,
                        help='closed loop: seconds to simulate (default: the scenario length)')
    parser.add_argument('--dt', type=float, default=0.01, help='sample time [s] (default 0.01)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    parser.add_argument('--remnant', type=float, default=0.0, metavar='STD',
                        help='closed loop: driver remnant torque std [N m] (default 0)')
    parser.add_argument('--inputs', metavar='IN.csv',
                        help='ident: CSV with at least t, curvature, lateral_error')
    parser.add_argument('--vehicle', metavar='NAME|FILE', default=None,
                        help='the car: a shipped vehicle or a vehicle file (YAML/JSON) '
                        '(default: thesis-sedan)')
    parser.add_argument('--speed', type=float, default=None, metavar='V',
                        help='closed loop: constant speed [m/s] (default: the scenario\'s '
                        'speed profile, or the vehicle\'s default speed); a --road with a '
                        'speed column drives at that speed')
    parser.add_argument('--sensors', action='store_true',
                        help='closed loop: also write the sensors a car measures (speed, '
                        'yaw_rate, heading_error, lateral_acceleration), noise-free')
    parser.add_argument('--wind-lever-arm', type=float, default=0.0, metavar='M',
                        help='closed loop: the wind acts this far ahead of the centre of '
                        'gravity [m] (a centre of pressure; default 0)')
    parser.add_argument('--csv', required=True, metavar='OUT.csv', help='output CSV')
    parser.add_argument('--plot', metavar='PNG', help='also draw the four signals to a PNG')
    return parser


def read_road(path, seed: int = 0, remnant_std: float = 0.0,
              speed: float = 25.0) -> ScenarioSignals:
    """Read a road CSV (``t`` [s], ``curvature`` [1/m]) as the signals of a closed-loop run.

    The time base must be uniform (its step is the sample time; at most 1e-6
    relative jitter); no wind; remnant of ``remnant_std`` [N m] (the
    scenarios' 2 Hz low-passed noise, seeded).  An optional ``speed`` column
    [m/s] is the speed profile; else ``speed``.  ``InputDataError`` says
    what is wrong with the file.
    """
    table = read_signal_csv(path, required=('t', 'curvature'))
    steps = np.diff(table.t)
    step = float(np.median(steps))
    if np.any(np.abs(steps - step) > 1e-6 * step):
        raise InputDataError(f'{path}: the time base is not uniform (steps from '
                             f'{steps.min():g} to {steps.max():g} s); the road needs one '
                             'sample per step')
    t = np.asarray(table.t, dtype=float)
    remnant = remnant_torque(t - t[0], remnant_std, 2.0, np.random.default_rng([seed, 3]))
    profile = (np.full_like(t, float(speed)) if table.speed is None
               else np.asarray(table.speed, dtype=float))
    if table.speed is not None and np.any(profile <= 0):
        first = int(np.argmax(profile <= 0))
        raise InputDataError(f'{path}: speed is {profile[first]:g} m/s at t = {t[first]:g} s; '
                             'the closed loop needs a positive speed')
    return ScenarioSignals(t, np.asarray(table.curvature, dtype=float), np.zeros_like(t),
                           remnant, profile)


def _run(args) -> SignalTable:
    if not (np.isfinite(args.dt) and args.dt > 0):
        raise ValueError(f'--dt must be positive, got {args.dt}')
    driver = parse_driver(args.driver)
    if args.driver.strip().lower().endswith(DRIVER_FILE_SUFFIXES):
        refusal = read_driver_document(args.driver.strip()).get('refusal')
        if refusal:
            print(f'steer-simulate: warning: the estimator refused this fit as a profile '
                  f'({refusal}); simulating it anyway', file=sys.stderr)
    vehicle_file = load_vehicle(args.vehicle)
    note = vehicle_file.defaulted_note()
    if note:
        print(f'steer-simulate: {note}', file=sys.stderr)
    vehicle = vehicle_file.parameters
    if args.speed is not None:
        if not (np.isfinite(args.speed) and args.speed > 0):
            raise ValueError(f'--speed must be a positive speed in m/s, got {args.speed}')
        vehicle = vehicle.replace(V_x=float(args.speed))
    if not np.isfinite(args.wind_lever_arm):
        raise ValueError(f'--wind-lever-arm must be finite, got {args.wind_lever_arm}')
    if args.structure == 'closed':
        if args.inputs:
            raise ValueError('--inputs is for --structure ident')
        if args.duration is not None and not (args.duration > 0):
            raise ValueError(f'--duration must be positive, got {args.duration}')
        if args.remnant < 0:
            raise ValueError(f'--remnant must not be negative, got {args.remnant}')
        options = dict(vehicle=vehicle, sensors=args.sensors,
                       wind_lever_arm=args.wind_lever_arm, speed=args.speed)
        if args.road:
            signals = read_road(args.road, args.seed, args.remnant, vehicle.V_x)
            args.dt = float(signals.t[1] - signals.t[0])
            if args.speed is None:
                options['speed'] = signals.speed
            return closed_loop_run(driver, signals=signals, dt=args.dt, **options)
        return closed_loop_run(driver, args.scenario, args.duration, args.dt, args.seed,
                               args.remnant, **options)
    if args.road:
        raise ValueError('--road is for --structure closed')
    if not args.inputs:
        raise ValueError('--structure ident needs --inputs IN.csv')
    if driver.model == 'salvucci-gray':
        raise ValueError('the salvucci-gray driver is a closed-loop model; '
                         'use --structure closed')
    table = read_signal_csv(args.inputs, required=('t', 'curvature', 'lateral_error'))
    table, resampled = resample_uniform(table, args.dt)
    if resampled:
        print(f'steer-simulate: resampled {args.inputs} to a uniform {args.dt:g} s time base',
              file=sys.stderr)
    if table.speed is not None:
        from .lpv import is_constant_speed
        if not is_constant_speed(table.speed):
            raise ValueError('--structure ident simulates the thesis\'s identification '
                             'structure at one speed; this input\'s speed changes')
        vehicle = vehicle.replace(V_x=float(table.speed[0]))
    y = identification_run(driver.values, table.curvature, table.lateral_error, args.dt,
                           driver.model, vehicle)
    return SignalTable(table.t, table.curvature, table.lateral_error, y[:, 0].copy(),
                       y[:, 1].copy())


def main(argv=None) -> int:
    """Entry point of ``steer-simulate``; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        table = _run(args)
        if not (np.all(np.isfinite(table.torque)) and np.all(np.isfinite(table.wheel_angle))):
            raise ValueError('the simulation diverged (the driver parameters give an unstable '
                             'system for these inputs)')
        write_signal_csv(args.csv, table)
        if args.plot:
            from .plotting import plot_signals
            plot_signals(args.plot, table, title=f'{args.structure}: driver {args.driver}')
    except (InputDataError, VehicleFileError, ValueError, OSError) as error:
        print(f'steer-simulate: error: {error}', file=sys.stderr)
        return 2
    print(f'wrote {args.csv}: {len(table)} samples, {table.duration + args.dt:.2f} s')
    for name in ('curvature', 'lateral_error', 'torque', 'wheel_angle'):
        values = getattr(table, name)
        print(f'  {name:14s} min {values.min():+.4g}  max {values.max():+.4g}  '
              f'rms {np.sqrt(np.mean(values ** 2)):.4g}')
    if args.plot:
        print(f'wrote {args.plot}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
