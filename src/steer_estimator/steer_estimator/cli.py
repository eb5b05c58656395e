"""``steer-fit``: estimate the steering model's parameters from a recorded window.

::

    steer-fit INPUT [INPUT ...] [--method closed-loop|thesis] [--model full|simplified]
              [--output torque|wheel_angle|both]
              [--repetitions N] [--seed S] [--population P] [--generations G]
              [--truth K_p=..,...|SETNAME] [--json OUT.json] [--plot OUT.png]
              [--initial-state zero|estimate] [--topic NAME=TOPIC ...] [--jobs J]
              [--vehicle NAME|FILE] [--speed V] [--sensors LIST|none] [--min-speed V]
              [--observer-tuning none|likelihood]
              [--no-progress]

INPUT is a CSV with the columns ``t, curvature, lateral_error, torque,
wheel_angle`` (SI units, t in seconds), a rosbag2 directory or a ``.mcap``
file whose four signal topics (``/road/curvature``, ``/vehicle/lateral_error``,
``/steering/torque``, ``/steering/wheel_angle``; ``--topic`` renames them) are
aligned by header stamp (:func:`steer_common.bags.read_bag`).

Batch mode: with several INPUTs they are fitted in parallel processes
(``--jobs``) and one JSON document per input is printed as one line on
stdout (JSON Lines; ``--json`` also writes them to a file), in the order of
the inputs; an input that cannot be fitted gives ``{"input": ..., "error":
...}`` and exit code 2 after the others are done.  A non-uniform time base
(or another step than the model's 0.01 s) is resampled by linear
interpolation, with a note on stderr.
Progress bars go to stderr, the summary table to stdout.  ``--json`` writes
the result (schema in the package README), ``--plot`` a PNG of the data with
the fitted model's outputs plus ``<OUT>_parameters.png`` with the estimates of
every repetition.  Bad input gives one line on stderr and exit code 2; output
files are written to a temporary name and renamed, never half-written.

The car: ``--vehicle`` names a shipped vehicle or a vehicle file
(:mod:`steer_model.vehicles`); a bag that records its vehicle needs none.
The speed: a ``speed`` column (or bag topic) is used sample by sample (the
model at the measured speed, frozen-speed LPV); without one, ``--speed`` or
the vehicle's default speed.  The vehicle sensors in the input
(``yaw_rate``, ``heading_error``, ``lateral_acceleration``) are fused by
the observer unless ``--sensors`` says otherwise.

Input formats are pluggable: :func:`load_input` dispatches on the file
suffix (or ``'directory'`` for a directory) through :data:`INPUT_LOADERS`;
:func:`register_input_loader` adds a format (e.g. rosbag2 ``.mcap``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np
from steer_model.io import SIGNAL_COLUMNS, InputDataError, SignalTable, check_magnitudes, \
    read_signal_csv
from steer_model.lpv import DEFAULT_MIN_SPEED
from steer_model.observer import SENSORS, DisturbancePrior, ObserverSettings
from steer_model.parameters import parse_parameter_string
from steer_model.profiles import get_driver
from steer_model.vehicles import VehicleFileError, load_vehicle

from .estimation import (INITIAL_STATE_CHOICES, METHOD_CHOICES, METHOD_DEFAULTS, MODEL_CHOICES,
                         OBSERVER_TUNING_CHOICES, OUTPUT_CHOICES, EstimateResult, FitSettings,
                         estimate, predict, prepare_window, truth_for_model, vaf_summary)

__all__ = [
    'INPUT_LOADERS',
    'register_input_loader',
    'load_input',
    'prepare_input',
    'parse_truth',
    'build_parser',
    'main',
]

PROG = 'steer-fit'
#: Repetitions (global fits) per method when ``--repetitions`` is not given.
DEFAULT_REPETITIONS = {'thesis': 10, 'closed-loop': 3}


def _load_csv(path: str) -> SignalTable:
    return read_signal_csv(path, required=SIGNAL_COLUMNS)


def _load_bag(path: str, topics: Optional[Dict[str, str]] = None,
              notes: Optional[List[str]] = None, vehicles: Optional[List] = None
              ) -> SignalTable:
    # steer_common.bags is imported here so that CSV fits do not pay for rosbags' import.
    from steer_common.bags import read_bag
    table, metadata = read_bag(path, topics)
    if metadata.info.recovered and notes is not None:
        notes.append(metadata.info.recovered)
    if vehicles is not None:
        vehicles.append(getattr(metadata, 'vehicle', None))
    return table


#: Loaders by lower-case file suffix (``'.csv'``) or ``'directory'``; each
#: takes a path and returns a :class:`~steer_model.io.SignalTable` with all
#: five signals, raising :class:`~steer_model.io.InputDataError` for bad input.
INPUT_LOADERS: Dict[str, Callable[[str], SignalTable]] = {
    '.csv': _load_csv, '.mcap': _load_bag, 'directory': _load_bag}


def register_input_loader(key: str, loader: Callable[[str], SignalTable]) -> None:
    """Register a loader for a file suffix (e.g. ``'.mcap'``) or ``'directory'``."""
    INPUT_LOADERS[key.lower()] = loader


def load_input(path, topics: Optional[Dict[str, str]] = None,
               notes: Optional[List[str]] = None, vehicles: Optional[List] = None
               ) -> SignalTable:
    """Read a window from ``path``, choosing the loader by suffix (or directory).

    ``topics`` (``{'torque': '/my/torque', ...}``) renames the signal topics of
    a bag; it is an error for a CSV input.  ``notes``, a list, receives what
    the caller should tell the user about an input that was read with a
    caveat: a bag recovered from an unfinished recording
    (:attr:`steer_common.bags.BagInfo.recovered`).  ``vehicles``, a list,
    receives the vehicle a bag records (``VehicleParameters`` or ``None``).

    Raises
    ------
    InputDataError
        The path does not exist, its format is not supported, the loader
        rejects its content, or a signal is beyond
        :data:`steer_model.io.PLAUSIBLE_MAGNITUDE` (a wrong unit).
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        key = 'directory'
    elif os.path.exists(path):
        key = os.path.splitext(path)[1].lower()
    else:
        raise InputDataError(f'{path}: no such file or directory')
    loader = INPUT_LOADERS.get(key)
    if loader is None:
        supported = ', '.join(sorted(INPUT_LOADERS))
        what = 'a directory' if key == 'directory' else f'a {key or "suffix-less"} file'
        raise InputDataError(f'{path}: {what} is not a supported input (supported: '
                             f'{supported})')
    if topics and loader is _load_csv:
        raise InputDataError(f'{path}: --topic applies to bag inputs, not to a CSV file')
    if loader is _load_bag:
        table = _load_bag(path, topics, notes, vehicles)
    elif topics:
        table = loader(path, topics)
    else:
        table = loader(path)
    check_magnitudes(table, path)
    return table


def parse_truth(text: str, model: str) -> Dict[str, float]:
    """Parse ``--truth``: ``K_p=..,K_c=..,...`` or a named set.

    Named sets are those of :func:`steer_model.profiles.get_driver`
    (``table-2-2``, ``table-3-3-set-1`` ... ``set-5``, the simulator
    profiles); ``set-N`` is short for ``table-3-3-set-N``.  The values are
    expressed in the parameters of ``model`` (:func:`truth_for_model`).

    Raises
    ------
    ValueError
        Malformed values, unknown names, or a set without parameters of this
        model.
    """
    text = text.strip()
    if '=' in text:
        values = parse_parameter_string(text)
    else:
        try:
            spec = get_driver(text)
        except ValueError:
            try:
                spec = get_driver(f'table-3-3-{text}')
            except ValueError:
                raise ValueError(f'unknown --truth set {text!r}; use a driver name such as '
                                 'table-2-2 or table-3-3-set-1 (see steer-simulate --help) '
                                 'or explicit K_p=..,K_c=..,...') from None
        if not spec.values:
            raise ValueError(f'--truth {text!r} is the {spec.model} driver, which has no '
                             'parameters of the cybernetic model')
        values = dict(spec.values)
    try:
        return truth_for_model(values, model)
    except ValueError as error:
        raise ValueError(f'--truth: {error}') from None


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (exit code 2)."""

    def error(self, message):
        self.exit(2, f'{self.prog}: error: {message} (see --help)\n')


def add_vehicle_arguments(parser) -> None:
    """Add the car, speed and sensor options (shared by ``steer-fit`` and ``steer-fleet``).

    ``--vehicle``, ``--speed``, ``--sensors``, ``--yaw-moment-std``,
    ``--observer-tuning``, ``--min-speed``, ``--sensor-noise``;
    :func:`vehicle_options` reads them.
    """
    parser.add_argument('--vehicle', metavar='NAME|FILE', default=None,
                        help='the car: a shipped vehicle (thesis-sedan, compact-hatchback) or '
                        'a vehicle file (YAML/JSON, see steer_model.vehicles); default: the '
                        'one a bag records, else thesis-sedan')
    parser.add_argument('--speed', type=float, default=None, metavar='V',
                        help='constant speed [m/s] of an input without a speed column '
                        '(default: the vehicle\'s default speed)')
    parser.add_argument('--sensors', default=None, metavar='LIST|none',
                        help='vehicle sensors of the input the observer fuses, '
                        f'comma-separated ({", ".join(SENSORS)}); none: the lateral error '
                        'only (default: every one the input has)')
    parser.add_argument('--yaw-moment-std', type=float, default=DisturbancePrior.moment_std,
                        metavar='NM',
                        help='yaw moments the car may meet [N m, one sigma] (side wind ahead '
                        'of the centre of gravity, ruts); what the observer cannot see of them '
                        'without a yaw-rate or heading sensor goes into the standard errors; '
                        '0: every disturbance acts at the centre of gravity (default '
                        f'{DisturbancePrior.moment_std:g})')
    parser.add_argument('--observer-tuning', choices=OBSERVER_TUNING_CHOICES,
                        default=FitSettings.observer_tuning,
                        help='how the observer\'s side-force prior is chosen per window: '
                        'likelihood (by the Kalman filter\'s innovation likelihood, with the '
                        'lateral error\'s noise from its measured floor; issue 18) or none '
                        '(the observer\'s settings as given) (default '
                        f'{FitSettings.observer_tuning})')
    parser.add_argument('--min-speed', type=float, default=DEFAULT_MIN_SPEED, metavar='V',
                        help='slower samples are left out (the single-track model fails '
                        f'near standstill) [m/s] (default {DEFAULT_MIN_SPEED:g})')
    parser.add_argument('--sensor-noise', default=None, metavar='FILE|NAME=STD,...',
                        help='white noise of the observer\'s measurements, one sigma (SI: '
                        'lateral_error [m], yaw_rate [rad/s], heading_error [rad], '
                        'lateral_acceleration [m/s^2]): a YAML/JSON file of name: std, or '
                        'name=std pairs (default: '
                        + ', '.join(f'{n} {getattr(ObserverSettings, n + "_std"):g}'
                                    for n in SENSOR_NOISE_NAMES) + ')')


#: Measurements whose noise ``--sensor-noise`` sets (``ObserverSettings.<name>_std``).
SENSOR_NOISE_NAMES = ('lateral_error',) + tuple(SENSORS)


def parse_sensor_noise(text: str) -> Dict[str, float]:
    """Read ``--sensor-noise``: a YAML/JSON file of ``name: std``, or ``name=std,...``.

    Returns
    -------
    dict
        Standard deviations [SI] by measurement (:data:`SENSOR_NOISE_NAMES`).

    Raises
    ------
    ValueError
        Unknown names, non-numbers, values that are not positive, an unreadable
        file.
    """
    text = text.strip()
    if os.path.isfile(text):
        import yaml
        try:
            with open(text) as stream:
                values = yaml.safe_load(stream)
        except (OSError, yaml.YAMLError) as error:
            raise ValueError(f'--sensor-noise {text}: {error}') from None
        if not isinstance(values, dict):
            raise ValueError(f'--sensor-noise {text}: expected a mapping of name: std')
        source = text
    else:
        values, source = {}, '--sensor-noise'
        for item in filter(None, (part.strip() for part in text.split(','))):
            if '=' not in item:
                raise ValueError(f'--sensor-noise: {item!r} is not name=std (or a file)')
            name, value = (part.strip() for part in item.split('=', 1))
            values[name] = value
    result = {}
    for name, value in values.items():
        if name not in SENSOR_NOISE_NAMES:
            raise ValueError(f'{source}: unknown measurement {name!r} (known: '
                             f'{", ".join(SENSOR_NOISE_NAMES)})')
        try:
            std = float(value)
        except (TypeError, ValueError):
            raise ValueError(f'{source}: {name} must be a number, got {value!r}') from None
        if not (np.isfinite(std) and std > 0):
            raise ValueError(f'{source}: {name} must be a positive standard deviation, '
                             f'got {value!r}')
        result[name] = std
    return result


def vehicle_options(args, prog: str = PROG) -> Dict[str, object]:
    """Return the FitSettings fields of :func:`add_vehicle_arguments`' options.

    Returns
    -------
    dict
        ``sensors``, ``min_speed``, ``disturbances``, ``observer_tuning``, (with ``--vehicle``)
        ``vehicle`` and (with ``--sensor-noise``) ``observer``; the
        defaulted-fields note of a vehicle file is printed on stderr.

    Raises
    ------
    ValueError
        A bad value, with the reason; :class:`steer_model.vehicles.VehicleFileError`
        for a bad vehicle file.
    """
    if args.speed is not None and not (np.isfinite(args.speed) and args.speed > 0):
        raise ValueError(f'--speed must be a positive speed in m/s, got {args.speed}')
    if not (np.isfinite(args.min_speed) and args.min_speed > 0):
        raise ValueError(f'--min-speed must be positive, got {args.min_speed}')
    if not (np.isfinite(args.yaw_moment_std) and args.yaw_moment_std >= 0):
        raise ValueError(f'--yaw-moment-std must not be negative, got {args.yaw_moment_std}')
    sensors = SENSORS
    if args.sensors is not None:
        text = args.sensors.strip()
        sensors = () if text.lower() == 'none' else tuple(
            n.strip() for n in text.split(',') if n.strip())
        unknown = [n for n in sensors if n not in SENSORS]
        if unknown:
            raise ValueError(f'--sensors: unknown sensor(s) {", ".join(unknown)} (known: '
                             f'{", ".join(SENSORS)}, or none)')
    options: Dict[str, object] = dict(
        sensors=sensors, min_speed=args.min_speed,
        disturbances=DisturbancePrior(moment_std=args.yaw_moment_std))
    tuning = getattr(args, 'observer_tuning', None)
    if tuning is not None:
        options['observer_tuning'] = tuning
    if getattr(args, 'sensor_noise', None):
        options['observer'] = ObserverSettings(**{
            f'{n}_std': v for n, v in parse_sensor_noise(args.sensor_noise).items()})
    if args.vehicle is not None:
        vehicle_file = load_vehicle(args.vehicle)
        note = vehicle_file.defaulted_note()
        if note:
            print(f'{prog}: {note}', file=sys.stderr)
        options['vehicle'] = vehicle_file.parameters
    return options


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of ``steer-fit``."""
    parser = _Parser(
        prog=PROG, description='Estimate the parameters of the cybernetic steering model '
        '(G. Xin, 2016) from a window of data: genetic algorithm + Levenberg-Marquardt, with '
        'standard errors, an identifiability report and VAF.  The default method, '
        'closed-loop, fits the driver alone by prediction error (remnant and wind in closed '
        'loop); --method thesis is the thesis\'s output error of the identification '
        'structure (its noise-free data, report/).',
        epilog='INPUT columns: t [s], curvature [1/m], lateral_error [m], torque [N m], '
        'wheel_angle [rad, steering wheel]; left positive.  Exit code 2 on bad input.')
    parser.add_argument('input', metavar='INPUT', nargs='+',
                        help='window(s) to fit: .csv, rosbag2 directory or .mcap; several '
                        'inputs are fitted in parallel, one JSON line each')
    parser.add_argument('--method', choices=METHOD_CHOICES, default='closed-loop',
                        help='closed-loop: the driver alone by prediction error, consistent '
                        'with remnant and wind (default); thesis: output error of the '
                        'identification structure (thesis chapter 3)')
    parser.add_argument('--model', choices=MODEL_CHOICES, default='full',
                        help='driver model (default: full)')
    parser.add_argument('--output', choices=OUTPUT_CHOICES, default='both',
                        help='thesis method: identified output(s), both = sum of the '
                        'normalized errors; closed-loop: the torque is identified, both and '
                        'torque mean that (default: both)')
    parser.add_argument('--repetitions', type=int, default=None, metavar='N',
                        help='global fits with seeds S, S+1, ...; the lowest cost is reported '
                        f'(default: {DEFAULT_REPETITIONS["closed-loop"]} for closed-loop, '
                        f'{DEFAULT_REPETITIONS["thesis"]} for thesis as the thesis)')
    parser.add_argument('--seed', type=int, default=0, metavar='S', help='seed (default 0)')
    parser.add_argument('--population', type=int, default=None, metavar='P',
                        help='GA population (default: '
                        f'{METHOD_DEFAULTS["closed-loop"]["population"]} closed-loop, '
                        f'{METHOD_DEFAULTS["thesis"]["population"]} thesis)')
    parser.add_argument('--generations', type=int, default=None, metavar='G',
                        help='GA generations (default: '
                        f'{METHOD_DEFAULTS["closed-loop"]["generations"]} closed-loop, '
                        f'{METHOD_DEFAULTS["thesis"]["generations"]} thesis)')
    parser.add_argument('--truth', metavar='K_p=..,...|SETNAME',
                        help='ground truth: adds the Euclidean distance and relative errors')
    parser.add_argument('--json', metavar='OUT.json', help='write the result as JSON')
    parser.add_argument('--plot', metavar='OUT.png',
                        help='PNG of data vs model (and OUT_parameters.png per repetition)')
    parser.add_argument('--initial-state', choices=INITIAL_STATE_CHOICES, default='zero',
                        help='thesis method: zero = the model starts from rest (data that '
                        'start from rest, the thesis); estimate = fit the initial state (a '
                        'window cut from the middle of a drive).  The closed-loop method '
                        'always estimates it')
    parser.add_argument('--topic', action='append', default=[], metavar='NAME=TOPIC',
                        help='bag topic of a signal (curvature, lateral_error, torque, '
                        'wheel_angle), e.g. torque=/my/torque; repeatable')
    parser.add_argument('--jobs', type=int, default=None, metavar='J',
                        help='parallel processes in batch mode (default: CPUs, at most the '
                        'number of inputs)')
    add_vehicle_arguments(parser)
    parser.add_argument('--no-progress', action='store_true',
                        help='no progress bars on stderr')
    return parser


def _write_text(path: str, text: str) -> None:
    """Write ``text`` to a temporary name and rename it: never half a file."""
    directory = os.path.dirname(path)
    if directory:
        os.makedirs(directory, exist_ok=True)
    tmp = f'{path}.tmp{os.getpid()}'
    try:
        with open(tmp, 'w') as handle:
            handle.write(text)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _write_json(path: str, document: dict) -> None:
    _write_text(path, json.dumps(document, indent=2, allow_nan=False) + '\n')


def _parameters_plot_path(path: str) -> str:
    root, ext = os.path.splitext(path)
    return f'{root}_parameters{ext or ".png"}'


def _fmt(value: Optional[float], digits: int = 4) -> str:
    if value is None or not np.isfinite(value):
        return '-'
    return f'{value:.{digits}g}'


def _summary(result: EstimateResult, source: str, truth: Optional[dict]) -> str:
    best = result.best
    settings = result.settings
    names = best.parameter_names
    identified = 'torque (wheel angle as input)' if best.method == 'closed-loop' else best.output
    lines = [f'{PROG}: {source}: {best.n_samples} samples ({best.duration:.2f} s at '
             f'{best.dt:g} s), method {best.method}, {best.model} model, identified output '
             f'{identified}, {len(result.repetitions)} repetition(s), GA '
             f'{settings.ga_population} x {settings.ga_generations}, '
             f'{result.wall_time:.1f} s']
    lines.append(f'  vehicle {best.vehicle}; ' + _speed_line(best)
                 + (f'; observer measured {", ".join(best.sensors)}' if best.sensors else ''))
    noisy = {n: v for n, v in (best.input_noise or {}).items() if v > 0.0}
    if noisy:
        units = {'curvature': '1/m', 'wheel_angle': 'rad', 'speed': 'm/s'}
        lines.append('  sensor noise measured and smoothed: ' + ', '.join(
            f'{n} {v:.2g} {units[n]}' for n, v in noisy.items()))
    second = 'VAF w %' if best.method == 'thesis' else 'VAFcl w%'
    header = f'{"rep":>4} {"seed":>5} {"cost":>10} {"VAF T %":>8} {second:>8}  ' + \
        ' '.join(f'{n:>9}' for n in names)
    lines += ['', header]
    for i, r in enumerate(result.repetitions):
        mark = '*' if i == result.best_index else ' '
        wheel = (r.vaf['wheel_angle'] if r.method == 'thesis'
                 else (r.vaf_closed_loop or {}).get('wheel_angle'))
        lines.append(f'{i:>3}{mark} {str(r.seed):>5} {r.cost:>10.3e} {r.vaf["torque"]:>8.3f} '
                     f'{_fmt(wheel, 5):>8}  '
                     + ' '.join(f'{r.parameters[n]:>9.4g}' for n in names))
    lines += ['', f'best repetition {result.best_index} (* above):',
              f'  {"parameter":<10} {"estimate":>11} {"std":>11}'
              + (f' {"truth":>9} {"rel.err":>9}' if truth else '') + '  flag']
    determined = best.determined()
    for n in names:
        flag = 'unidentifiable' if best.identifiability.unidentifiable[n] else (
            'weak' if best.identifiability.weak[n] else '')
        if not flag and not determined.get(n, True):
            flag = f'not determined (sigma > {100 * settings.max_relative_std:.0f} %)'
        row = f'  {n:<10} {best.parameters[n]:>11.5g} {_fmt(best.std[n]):>11}'
        if truth:
            row += f' {truth[n]:>9.4g} {best.relative_error[n]:>+9.2%}'
        lines.append(row + f'  {flag}')
    if best.combinations:
        at = (f', V_x = {best.reference_speed:.4g} m/s' if best.reference_speed is not None
              else '')
        lines.append(f'  identifiable combinations (G = K_r V_x + K_t{at}):')
        for combo in best.combinations:
            row = f'  {combo["name"]:<10} {combo["value"]:>11.5g} {_fmt(combo["std"]):>11}'
            if truth and best.combination_relative_error:
                row += f' {"":>9} {best.combination_relative_error[combo["name"]]:>+9.2%}'
            lines.append(row + f'  [{combo["unit"]}]')
    kind = 'closed loop (lane keeping)' if best.method == 'closed-loop' else 'identification'
    lines.append(f'  {vaf_summary(best)}; {kind} stable: {best.stable}')
    if best.method == 'closed-loop':
        whiteness = best.whiteness
        lines.append(f'  noise model AR({best.noise_model["order"]}); innovations: '
                     f'autocorrelation time {whiteness["correlation_samples"]:.2f} samples, '
                     f'largest autocorrelation {whiteness["max_abs_autocorrelation"]:.3f} '
                     f'(2/sqrt(N) = {whiteness["bound"]:.3f}); standard errors inflated '
                     f'{best.std_inflation:.2f} times')
        basin = best.basin_check
        if basin is not None:
            lines.append(f'  basin check: {_basin_line(basin, best.parameters)}')
            if basin.get('profile'):
                lines.append(f'  profile likelihood: {_profile_line(basin["profile"])}')
    lines.append(f'  identifiability: {best.identifiability.summary()}')
    if best.refusal:
        lines.append(f'  NOT A PROFILE: {best.refusal}')
    if truth:
        lines.append(f'  Euclidean distance to the truth (Eq. 3-5): {best.euclidean_distance:.4g}')
    return '\n'.join(lines)


def _speed_line(best) -> str:
    """Where the fit's speed came from, in a few words."""
    low, high = best.speed_range or (best.reference_speed, best.reference_speed)
    if low is None:
        return 'speed unknown'
    text = (f'speed {low:.4g} m/s (constant)' if low == high else
            f'speed {low:.4g} to {high:.4g} m/s (the model at the measured speed; '
            f'combinations at the mean {best.reference_speed:.4g} m/s)')
    if best.excluded_samples:
        text += (f'; {best.excluded_samples} samples below the minimum speed left out')
    return text


def _profile_line(profile: dict) -> str:
    """One line on the profile-likelihood set of the basin check's grid (engine step 7)."""
    text = (f'{profile["plausible"]} of {profile["members"]} grid points within the '
            f'{100 * profile["confidence"]:g} % set')
    if 'tau_p' in profile['ranges']:
        low, high = profile['ranges']['tau_p']
        text += f' (tau_p {1e3 * low:.3g} to {1e3 * high:.3g} ms)'
    widened = profile['widened']
    if not widened:
        return text + '; standard errors as the local curvature gives them'
    return text + '; standard errors widened to reach them: ' + ', '.join(
        name if factor is None else f'{name} x{factor:.2g}' for name, factor in widened.items())


def _basin_line(basin: dict, parameters: dict) -> str:
    """One line on what the basin check (engine step 6) did."""
    if basin['replaced']:
        return (f'a lower joint criterion in another basin replaced the first fit (T_I '
                f'{parameters["T_I"]:.3g} s, tau_p {parameters["tau_p"]:.3g} s; '
                f'{len(basin["refined"])} of {basin["members"]} grid points refined)')
    if basin['refined']:
        return (f'the fit kept its basin ({len(basin["refined"])} other basins refined, none '
                f'lower)')
    return f'the fit kept its basin ({basin["members"]} grid points, none lower)'


def _settings_from(args) -> FitSettings:
    if args.repetitions is None:
        args.repetitions = DEFAULT_REPETITIONS[args.method]
    if args.repetitions < 1:
        raise ValueError(f'--repetitions must be at least 1, got {args.repetitions}')
    if args.population is not None and args.population < 2:
        raise ValueError(f'--population must be at least 2, got {args.population}')
    if args.generations is not None and args.generations < 0:
        raise ValueError(f'--generations must not be negative, got {args.generations}')
    options = dict(method=args.method, model=args.model, output=args.output,
                   population=args.population, generations=args.generations,
                   seed=args.seed, initial_state=args.initial_state, **vehicle_options(args))
    return FitSettings(**options)


def _apply_speed(table: SignalTable, settings: FitSettings, speed: Optional[float],
                 source: str) -> SignalTable:
    """Give a table without a speed signal the ``--speed`` (refused with one)."""
    if table.speed is not None:
        if speed is not None:
            raise InputDataError(f'{source}: the input has a speed signal; --speed is for '
                                 'inputs without one')
        return table
    if speed is None:
        return table
    return table.replace(speed=np.full(len(table), float(speed)))


def _topics_from(args) -> Optional[Dict[str, str]]:
    if not args.topic:
        return None
    from steer_common.bags import parse_topic_overrides
    return parse_topic_overrides(args.topic)


def prepare_input(path: str, settings: FitSettings, topics: Optional[Dict[str, str]] = None,
                  speed: Optional[float] = None, vehicle_given: bool = True,
                  notes: Optional[List[str]] = None) -> Tuple[SignalTable, Optional[str],
                                                              FitSettings]:
    """Read an input and make it a window the estimator takes (steer-fit, steer-track, fleet).

    :func:`load_input`, then the vehicle a bag recorded (unless one was
    given), the ``--speed`` of an input without a speed signal, and
    :func:`~steer_estimator.estimation.prepare_window` (resampling to the
    settings' ``dt``).

    Parameters
    ----------
    path : str
        A CSV file, a rosbag2 directory or an ``.mcap`` file.
    settings : FitSettings
        The fit's settings; its vehicle is replaced by a bag's recorded one
        unless ``vehicle_given``.
    topics : dict, optional
        Topic overrides of a bag (``--topic``).
    speed : float, optional
        Constant speed [m/s] of an input without a speed signal (``--speed``);
        refused for an input that has one.
    vehicle_given : bool
        The user named the vehicle (``--vehicle``): a recorded one is not used.
    notes : list of str, optional
        Receives the input's notes (a bag recovered from an unfinished
        recording) as soon as it is read, so that a caller can name them when
        preparing fails afterwards.

    Returns
    -------
    table : SignalTable
        The prepared window.
    resample_note : str or None
        What resampling did, or None.
    settings : FitSettings
        The settings to fit it with (with the recorded vehicle, if used).

    Raises
    ------
    InputDataError, ValueError, OSError
        An input that cannot be read or prepared (the message names it).
    """
    if notes is None:
        notes = []
    recorded: List = []
    table = load_input(path, topics, notes, recorded)
    if recorded and recorded[0] is not None and not vehicle_given:
        settings = settings.replace(vehicle=recorded[0])
    table = _apply_speed(table, settings, speed, path)
    table, resample_note = prepare_window(table, settings)
    return table, resample_note, settings


def _fit_input(path: str, settings: FitSettings, repetitions: int, truth, topics,
               progress: bool, notes: Optional[List[str]] = None,
               speed: Optional[float] = None, vehicle_given: bool = True):
    """Load, prepare and fit one input; return (table, note, input note, EstimateResult).

    ``notes`` (a list) receives the input's notes (a recovered bag) as soon as
    it is read, so that a caller can name them when preparing or the fit
    fails.  ``speed``, ``vehicle_given``: see :func:`prepare_input`.
    """
    notes = [] if notes is None else notes
    table, note, settings = prepare_input(path, settings, topics, speed, vehicle_given, notes)
    input_note = '; '.join(notes) or None
    result = estimate(table, settings, repetitions, truth=truth, progress=progress)
    return table, note, input_note, result


def _document(path: str, result: EstimateResult, note, input_note: Optional[str] = None
              ) -> dict:
    document = result.to_json_dict()
    document['input'] = os.path.abspath(path)
    document['resampled'] = note
    document['input_note'] = input_note
    return document


def _batch_worker(task):
    """Fit one input of a batch in a worker process; never raises."""
    path, settings, repetitions, truth, topics, threads, speed, vehicle_given = task
    notes: List[str] = []
    try:
        import numba
        numba.set_num_threads(threads)
        _, note, input_note, result = _fit_input(path, settings, repetitions, truth, topics,
                                                 False, notes, speed, vehicle_given)
        return _document(path, result, note, input_note)
    except (InputDataError, ValueError, OSError) as error:
        message = ' '.join(str(error).split())
        if not message.startswith(path):
            message = f'{path}: {message}'
        if notes:
            message += f' (note: {notes[0]})'
        return {'input': os.path.abspath(path), 'error': message}


def _run_batch(args, settings, truth, topics) -> int:
    if args.plot:
        raise ValueError('--plot takes a single INPUT (batch mode prints JSON lines)')
    import concurrent.futures
    import multiprocessing
    cpus = os.cpu_count() or 1
    jobs = args.jobs if args.jobs is not None else min(cpus, len(args.input))
    if jobs < 1:
        raise ValueError(f'--jobs must be at least 1, got {jobs}')
    threads = max(1, cpus // jobs)
    tasks = [(path, settings, args.repetitions, truth, topics, threads, args.speed,
              args.vehicle is not None) for path in args.input]
    # 'spawn': the parent may hold numba/OpenMP threads, which do not survive fork.
    context = multiprocessing.get_context('spawn')
    with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        documents = list(pool.map(_batch_worker, tasks))
    lines = [json.dumps(d, allow_nan=False, separators=(',', ':')) for d in documents]
    print('\n'.join(lines))
    if args.json:
        _write_text(args.json, '\n'.join(lines) + '\n')
        print(f'wrote {args.json}', file=sys.stderr)
    for document in documents:
        if document.get('input_note'):
            print(f'{PROG}: {document["input"]}: note: {document["input_note"]}',
                  file=sys.stderr)
    failed = [d for d in documents if 'error' in d]
    for document in failed:
        print(f'{PROG}: error: {document["error"]}', file=sys.stderr)
    return 2 if failed else 0


def main(argv=None) -> int:
    """Entry point of ``steer-fit``; returns the exit code."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit_:   # usage errors (one line, code 2) and --help (0)
        return int(exit_.code or 0)
    input_notes: List[str] = []
    try:
        settings = _settings_from(args)
        truth = None if args.truth is None else parse_truth(args.truth, args.model)
        topics = _topics_from(args)
        if len(args.input) > 1:
            return _run_batch(args, settings, truth, topics)
        (source,) = args.input
        table, note, input_note, result = _fit_input(
            source, settings, args.repetitions, truth, topics, not args.no_progress,
            input_notes, args.speed, args.vehicle is not None)
        settings = result.settings
        if input_note:
            print(f'{PROG}: {source}: note: {input_note}', file=sys.stderr)
        if note:
            print(f'{PROG}: {source}: {note}', file=sys.stderr)
        print(_summary(result, source, truth))
        if args.json:
            _write_json(args.json, _document(source, result, note, input_note))
            print(f'wrote {args.json}')
        if args.plot:
            from .plotting import plot_fit, plot_repetitions
            predicted = predict(result.best.parameters, table, settings,
                                result.best.initial_state)
            plot_fit(args.plot, table, predicted,
                     title=f'{os.path.basename(os.path.normpath(source))}: {args.method} '
                     f'method, {args.model} model; {vaf_summary(result.best)}',
                     closed_loop=settings.method == 'closed-loop')
            second = _parameters_plot_path(args.plot)
            plot_repetitions(second, result.best.parameter_names, result.parameter_table(),
                             truth, result.best_index,
                             title=f'{args.model} model: estimates per repetition')
            print(f'wrote {args.plot} and {second}')
    except (InputDataError, VehicleFileError, ValueError, OSError) as error:
        message = ' '.join(str(error).split())
        if input_notes:         # one line: why it failed, and what the input was
            message += f' (note: {"; ".join(input_notes)})'
        print(f'{PROG}: error: {message}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
