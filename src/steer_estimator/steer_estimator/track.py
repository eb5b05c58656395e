"""``steer-track``: the online estimator replayed over a recorded drive, one row per hop.

:func:`track` feeds a drive (a :class:`~steer_model.io.SignalTable`) sample by
sample into an :class:`~steer_estimator.online.OnlineEstimator` with
accumulation on (:mod:`steer_estimator.accumulate`), fits every due window
as soon as it is due (as fast as the fits go) and returns, per hop, a
``window`` row (that window's own fit) and an ``accumulated`` row (the pooled
profile of the current driver that the node would publish).  The node and
this tool share the core, so they publish the same accumulated profiles for
the same data.

Row columns (:data:`BASE_COLUMNS`, then every parameter and combination
``<name>``, ``<name>_std`` with the names of ``steer-fleet``'s table):
``input``, ``t_end`` [s] (the window's last stamp), ``kind`` (``window`` |
``accumulated``), ``published`` (the window was accepted / an accumulated
profile exists), ``reason`` (why the window was refused, why nothing is
accumulated, or ''), ``since_s`` (seconds of the current driver's data in
the row), ``change`` (a driver change was announced at this hop),
``statistic``, ``threshold``, ``dof`` (the change test), ``windows`` (pooled
windows; 1 for a window row), ``stint_start`` [s], ``vaf_torque`` [%].
Values SI; NaN where a number does not exist.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np
from steer_model.io import InputDataError, SignalTable
from steer_model.parameters import COMBINATION_NAMES, FULL_PARAMETER_NAMES

from .accumulate import CHANGE_TESTS
from .online import FitOutcome, OnlineConfig, OnlineEstimator

__all__ = ['PROG', 'BASE_COLUMNS', 'QUANTITY_COLUMNS', 'COLUMNS', 'track', 'outcome_rows',
           'write_track', 'plot_track', 'build_parser', 'main']

PROG = 'steer-track'

#: The columns every row has before the quantities.
BASE_COLUMNS = ('input', 't_end', 'kind', 'published', 'reason', 'since_s', 'change',
                'statistic', 'threshold', 'dof', 'windows', 'stint_start', 'vaf_torque')
#: Parameters and combinations, in steer-fleet's order (``K_t`` once).
QUANTITY_COLUMNS = FULL_PARAMETER_NAMES + tuple(n for n in COMBINATION_NAMES
                                                if n not in FULL_PARAMETER_NAMES)
#: All columns of a track table, in order.
COLUMNS = BASE_COLUMNS + tuple(c for n in QUANTITY_COLUMNS for c in (n, f'{n}_std'))

_SIGNAL_COLUMNS = ('curvature', 'lateral_error', 'torque', 'wheel_angle', 'speed', 'yaw_rate',
                   'heading_error', 'lateral_acceleration')


def _record_values(record) -> Dict[str, float]:
    values = {}
    for name, value, std in zip(record.parameter_names, record.values, record.standard_errors):
        values[name], values[f'{name}_std'] = float(value), float(std)
    for name, value, std in zip(record.combination_names, record.combination_values,
                                record.combination_standard_errors):
        values[name], values[f'{name}_std'] = float(value), float(std)
    return values


def _result_values(result) -> Dict[str, float]:
    values = {}
    for name in result.parameter_names:
        std = result.std.get(name)
        values[name] = float(result.parameters[name])
        values[f'{name}_std'] = math.nan if std is None else float(std)
    for combination in result.combinations:
        values[combination['name']] = float(combination['value'])
        std = combination['std']
        values[f'{combination["name"]}_std'] = math.nan if std is None else float(std)
    return values


def outcome_rows(outcome: FitOutcome, source: str = '') -> List[dict]:
    """Return the ``window`` and ``accumulated`` rows of one hop's :class:`FitOutcome`."""
    hop = outcome.hop
    t_end = outcome.window_end_ns * 1e-9
    base = {c: math.nan for c in COLUMNS}
    base.update(input=source, t_end=t_end, change=bool(hop is not None and hop.change),
                statistic=math.nan if hop is None else float(hop.statistic),
                threshold=math.nan if hop is None else float(hop.threshold),
                dof=0 if hop is None else int(hop.dof))
    window = dict(base, kind='window', published=bool(outcome.accepted),
                  reason='' if outcome.accepted else outcome.message, windows=1,
                  since_s=(outcome.window_end_ns - outcome.window_start_ns) * 1e-9,
                  stint_start=math.nan)
    result = outcome.result
    if result is not None:
        window.update(_result_values(result))
        window['vaf_torque'] = float(result.vaf['torque'])
        window['since_s'] = float(result.n_samples * result.dt)
    accumulated = dict(base, kind='accumulated', published=outcome.accumulated is not None,
                       reason='', windows=0, since_s=0.0, stint_start=math.nan)
    record = outcome.accumulated
    if record is not None:
        accumulated.update(_record_values(record))
        accumulated.update(since_s=float(record.since_s), windows=int(record.windows_pooled),
                           stint_start=record.stint_start_ns * 1e-9)
    else:
        accumulated['reason'] = ('no pooled window of the current driver yet'
                                 + (f' ({hop.note})' if hop is not None and hop.note else ''))
    return [window, accumulated]


def track(table: SignalTable, config: Optional[OnlineConfig] = None, settings=None,
          progress: Optional[Callable[[int], None]] = None, source: str = '',
          fit_function=None, on_outcome: Optional[Callable[[FitOutcome], None]] = None,
          listeners: Optional[Dict[str, Callable]] = None) -> List[dict]:
    """Replay a drive through the online estimator with accumulation; return the rows.

    Parameters
    ----------
    table : SignalTable
        The drive (uniform time [s]; the optional signals it has are fed too).
    config : OnlineConfig, optional
        The estimator's configuration (the node's parameters); accumulation
        is switched on.
    settings : FitSettings, optional
        Engine settings to use instead of the configuration's (e.g. a
        vehicle a bag records); ``dt`` must be the configuration's.
    progress : callable, optional
        Called with the number of samples fed since the last call.
    source : str
        The ``input`` column.
    fit_function : callable, optional
        The engine (:class:`OnlineEstimator`'s ``fit_function``).
    on_outcome : callable, optional
        Called with every hop's :class:`FitOutcome`.
    listeners : dict, optional
        The :class:`OnlineEstimator`'s listeners by keyword (``on_state``,
        ``on_profile``, ``on_window_profile``): what the node would publish.

    Returns
    -------
    list of dict
        Two rows per fitted hop (module docstring), in time order.
    """
    config = (config or OnlineConfig()).replace(accumulate=True)
    estimator = OnlineEstimator(config, fit_function=fit_function, clock=lambda: 0.0,
                                **(listeners or {}))
    if settings is not None:
        estimator.settings = settings
    t = np.asarray(table.t, dtype=float)
    columns = [(name, np.asarray(getattr(table, name), dtype=float)) for name in _SIGNAL_COLUMNS
               if getattr(table, name, None) is not None]
    stamps = np.round(t * 1e9).astype(np.int64)
    rows: List[dict] = []
    fed = 0
    for k in range(t.size):
        stamp = int(stamps[k])
        for name, values in columns:
            estimator.add_sample(name, stamp, values[k])
        if estimator.window_due():
            outcome = estimator.run_due_fit()
            if progress is not None:
                progress(k + 1 - fed)
                fed = k + 1
            if outcome is not None:
                rows.extend(outcome_rows(outcome, source))
                if on_outcome is not None:
                    on_outcome(outcome)
    if progress is not None and t.size > fed:
        progress(t.size - fed)
    return rows


def write_track(rows: Sequence[dict], path: str) -> None:
    """Write the rows to ``path``: ``.csv``, or ``.parquet`` (needs pyarrow).

    Written to a temporary name in the same directory and renamed.

    Raises
    ------
    ValueError
        Another suffix, or ``.parquet`` without pyarrow.
    """
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in ('.csv', '.parquet'):
        raise ValueError(f'--out {path}: expected a .csv or .parquet file')
    directory = os.path.dirname(os.path.abspath(path))
    tmp = os.path.join(directory, f'.{os.path.basename(path)}.tmp{os.getpid()}')
    if suffix == '.parquet':
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise ValueError('--out .parquet needs pyarrow, which is not installed '
                             '(write a .csv instead)') from None
        data = {c: [row[c] for row in rows] for c in COLUMNS}
        types = {'input': pa.string(), 'kind': pa.string(), 'reason': pa.string(),
                 'published': pa.bool_(), 'change': pa.bool_(), 'dof': pa.int64(),
                 'windows': pa.int64()}
        schema = pa.schema([(c, types.get(c, pa.float64())) for c in COLUMNS])
        pq.write_table(pa.Table.from_pydict(data, schema=schema), tmp)
    else:
        import csv
        with open(tmp, 'w', newline='') as handle:
            writer = csv.writer(handle)
            writer.writerow(COLUMNS)
            for row in rows:
                writer.writerow(['' if isinstance(row[c], float) and math.isnan(row[c])
                                 else (repr(row[c]) if isinstance(row[c], float) else row[c])
                                 for c in COLUMNS])
    os.replace(tmp, path)


def plot_track(rows: Sequence[dict], path: str, truth: Optional[Dict[str, float]] = None
               ) -> None:
    """Plot the accumulated and the window estimates with 2-sigma bands over time.

    One panel per identifiable quantity that has values; changes are marked
    by vertical lines.  ``truth`` (name -> value) is drawn as a line.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    names = [n for n in ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L', 'tau_p', 'K_p', 'K_c')
             if any(r['kind'] == 'accumulated' and np.isfinite(r[n]) for r in rows)]
    if names[:3] == ['G*K_p', 'G*K_c', 'K_t']:
        names = [n for n in names if n not in ('K_p', 'K_c')]
    fig, axes = plt.subplots(len(names) or 1, 1, figsize=(9, 1.9 * max(len(names), 1)),
                             sharex=True, squeeze=False)
    changes = [r['t_end'] for r in rows if r['kind'] == 'accumulated' and r['change']]
    for ax, name in zip(axes[:, 0], names):
        for kind, colour, style in (('window', 'tab:grey', 'o'), ('accumulated', 'tab:blue', '-')):
            sel = [r for r in rows if r['kind'] == kind]
            t = np.array([r['t_end'] for r in sel])
            v = np.array([r[name] for r in sel], dtype=float)
            s = np.array([r[f'{name}_std'] for r in sel], dtype=float)
            if kind == 'window':
                ok = np.isfinite(v) & np.isfinite(s)
                ax.errorbar(t[ok], v[ok], yerr=2 * s[ok], fmt=style, ms=3, color=colour,
                            alpha=0.5, lw=0.8, label='window (2σ)')
            else:
                ax.plot(t, v, style, color=colour, label='accumulated')
                ax.fill_between(t, v - 2 * s, v + 2 * s, color=colour, alpha=0.2, lw=0,
                                label='accumulated 2σ')
        if truth and name in truth:
            ax.axhline(truth[name], color='k', lw=0.8, ls='--', label='truth')
        for c in changes:
            ax.axvline(c, color='tab:red', lw=1.0)
        ax.set_ylabel(name)
    axes[0, 0].legend(loc='upper right', fontsize=7, ncol=4)
    axes[-1, 0].set_xlabel('window end [s]' + ('   (red: driver change announced)'
                                               if changes else ''))
    fig.tight_layout()
    directory = os.path.dirname(os.path.abspath(path))
    tmp = os.path.join(directory, f'.{os.path.basename(path)}.tmp{os.getpid()}.png')
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of ``steer-track``."""
    from .cli import _Parser, add_vehicle_arguments
    parser = _Parser(
        prog=PROG, description='Replay the online estimator over a recorded drive: every '
        'window fitted as the node fits it, the current driver\'s windows pooled into an '
        'accumulated profile, driver changes detected; one row per hop and kind.',
        epilog='INPUT: a CSV (t, curvature, lateral_error, torque, wheel_angle, optional '
        'speed and sensors), a rosbag2 directory or an .mcap file.  Exit code 2 on bad '
        'input.')
    parser.add_argument('input', metavar='INPUT', nargs='+', help='recorded drive(s)')
    parser.add_argument('--out', required=True, metavar='TRACK.csv|TRACK.parquet',
                        help='the track table')
    parser.add_argument('--plot', metavar='TRACK.png', default=None,
                        help='accumulated and window estimates with 2-sigma bands (first '
                        'input)')
    parser.add_argument('--window-s', type=float, default=30.0, help='window length [s]')
    parser.add_argument('--hop-s', type=float, default=5.0, help='time between windows [s]')
    parser.add_argument('--forgetting-s', type=float, default=0.0,
                        help='forgetting time constant of the pool [s]; 0: none')
    parser.add_argument('--block-s', type=float, default=OnlineConfig.block_s,
                        help='contiguous pooled windows refitted as one window of up to this '
                             'many seconds, the pool counting that fit [s]; 0: off (the '
                             f'node\'s block_s, default {OnlineConfig.block_s:g})')
    parser.add_argument('--change-alpha', type=float, default=1e-3,
                        help='false-alarm probability of one change test')
    parser.add_argument('--change-consecutive', type=int, default=2,
                        help='consecutive exceedances that announce a change')
    parser.add_argument('--change-test', choices=CHANGE_TESTS,
                        default=OnlineConfig.change_test,
                        help="what is tested against the pool: each window's fit (window, "
                        "--change-alpha, --change-consecutive) or the score of the newest "
                        "20 s at the pooled profile (score: no fit, --score-alpha, the window "
                        "test while the pool holds less than --score-min-pool-s; "
                        "bench/README.md, score_test.py) (default: %(default)s)")
    parser.add_argument('--score-alpha', type=float, default=OnlineConfig.score_alpha,
                        help='with --change-test score: false-alarm probability of one score '
                             'test (default: %(default)g)')
    parser.add_argument('--score-min-pool-s', type=float, default=OnlineConfig.score_min_pool_s,
                        help='with --change-test score: pooled seconds of the current driver '
                             'before the score test decides, the window test until then [s] '
                             '(default: %(default)g)')
    parser.add_argument('--min-vaf', type=float, default=50.0,
                        help='publish a window only from this VAF [%%]')
    parser.add_argument('--model', choices=('full', 'simplified'), default='full')
    parser.add_argument('--population', type=int, default=0,
                        help='GA population (0: the method\'s default)')
    parser.add_argument('--generations', type=int, default=0,
                        help='GA generations (0: the method\'s default)')
    parser.add_argument('--seed', type=int, default=0, help='GA seed')
    parser.add_argument('--rate-hz', type=float, default=100.0, help='model rate [Hz]')
    parser.add_argument('--topic', action='append', default=[], metavar='NAME=TOPIC',
                        help='rename a bag topic (repeatable)')
    parser.add_argument('--truth', default=None, metavar='NAME',
                        help='a driver of steer_model.profiles to draw in the plot')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    add_vehicle_arguments(parser)
    return parser


def _load(path: str, args, topics, config: OnlineConfig, options: dict):
    from .cli import prepare_input
    notes: List[str] = []
    settings = config.fit_settings.replace(**options)
    try:
        table, note, settings = prepare_input(path, settings, topics, args.speed,
                                              'vehicle' in options, notes)
    finally:
        for input_note in notes:
            print(f'{PROG}: {path}: note: {input_note}', file=sys.stderr)
    if note:
        print(f'{PROG}: {path}: {note}', file=sys.stderr)
    if table.t[-1] - table.t[0] < config.window_s:
        raise InputDataError(f'{path}: the drive ({table.t[-1] - table.t[0]:.1f} s) is '
                             f'shorter than one window ({config.window_s:g} s)')
    return table, settings


def main(argv=None) -> int:
    """Entry point of ``steer-track``; returns the exit code."""
    from .cli import _topics_from, vehicle_options
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    try:
        suffix = os.path.splitext(args.out)[1].lower()
        if suffix not in ('.csv', '.parquet'):
            raise ValueError(f'--out {args.out}: expected a .csv or .parquet file')
        if suffix == '.parquet':
            try:
                import pyarrow  # noqa: F401
            except ImportError:
                raise ValueError('--out .parquet needs pyarrow, which is not installed') \
                    from None
        options = vehicle_options(args, PROG)
        config = OnlineConfig(window_s=args.window_s, hop_s=args.hop_s, model=args.model,
                              population=args.population, generations=args.generations,
                              seed=args.seed, rate_hz=args.rate_hz, min_vaf=args.min_vaf,
                              accumulate=True, forgetting_s=args.forgetting_s,
                              block_s=args.block_s,
                              change_alpha=args.change_alpha,
                              change_consecutive=args.change_consecutive,
                              change_test=args.change_test,
                              score_alpha=args.score_alpha,
                              score_min_pool_s=args.score_min_pool_s)
        truth = None
        if args.truth:
            from .cli import parse_truth
            from steer_model.parameters import identifiable_combinations
            truth = parse_truth(args.truth, args.model)
            if args.model == 'full':
                truth = dict(truth, **identifiable_combinations(
                    truth, config.fit_settings.vehicle.V_x))
        topics = _topics_from(args)
        loaded = [(path, *_load(path, args, topics, config, options)) for path in args.input]
    except (InputDataError, ValueError, OSError) as error:
        message = ' '.join(str(error).split())
        print(f'{PROG}: error: {message}', file=sys.stderr)
        return 2
    rows: List[dict] = []
    total = sum(len(table.t) for _, table, _ in loaded)
    from tqdm import tqdm
    with tqdm(total=total, desc=PROG, unit='sample', unit_scale=True, file=sys.stderr,
              disable=args.no_progress) as bar:
        for path, table, settings in loaded:
            rows.extend(track(table, config, settings, progress=bar.update, source=path))
    try:
        write_track(rows, args.out)
        if args.plot:
            first = [r for r in rows if r['input'] == args.input[0]]
            plot_track(first, args.plot, truth)
    except (ValueError, OSError) as error:
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return 2
    windows = [r for r in rows if r['kind'] == 'window']
    changes = sum(1 for r in rows if r['kind'] == 'accumulated' and r['change'])
    print(f'{PROG}: {len(windows)} hops, {sum(r["published"] for r in windows)} windows '
          f'accepted, {changes} driver change(s); wrote {args.out}'
          + (f' and {args.plot}' if args.plot else ''), file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
