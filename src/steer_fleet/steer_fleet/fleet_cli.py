"""``steer-fleet``: fit a fleet of drives on a Dask cluster into one Parquet table.

::

    steer-fleet INPUT [INPUT ...] --out PROFILES.parquet
                [--scheduler tcp://HOST:PORT | --workers N]
                [--window-s S [--hop-s H]] [--driver-id-from parent|stem|topic]
                [--method closed-loop|thesis] [--model full|simplified]
                [--output torque|wheel_angle|both]
                [--repetitions N] [--seed S] [--population P] [--generations G]
                [--initial-state zero|estimate] [--topic NAME=TOPIC ...]
                [--retries R] [--refit none|errors|all] [--checkpoint-s T]
                [--dashboard-address ADDR] [--no-progress]
    steer-fleet --summary PROFILES.parquet [--plot fleet.png] [--drivers-out DRIVERS.parquet]

INPUTs are CSV files, rosbag2 directories, ``.mcap`` files, or directories
searched recursively for them (:func:`steer_fleet.fleet.discover_inputs`).
Each input -- or each ``--window-s`` window of it -- becomes one row of the
table (schema: :data:`steer_fleet.fleet.TABLE_SCHEMA`, documented in the
package README), built from the JSON document that ``steer-fit --json``
writes.  The fits run on Dask: ``--scheduler`` connects to a running
cluster (``dask scheduler`` / ``dask worker``), otherwise a ``LocalCluster``
of ``--workers`` processes (one thread each) is started.  Re-running with the
same ``--out`` fits only inputs whose content hash (or fit configuration) is
new or changed; the other rows stay as they were.  An input that cannot be
fitted becomes a row with its ``error``.

Exit codes: 0 when every fit of this run succeeded, 1 when any input or
window of this run failed (its row has the error), 2 on bad usage (one line
on stderr), 130 when interrupted (the inputs finished so far are written).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from typing import Optional

from steer_model.io import InputDataError
from steer_model.vehicles import VehicleFileError

from steer_estimator.estimation import (INITIAL_STATE_CHOICES, METHOD_CHOICES, METHOD_DEFAULTS,
                                        MODEL_CHOICES, OUTPUT_CHOICES, FitSettings)
from steer_estimator.cli import add_vehicle_arguments, vehicle_options

from . import fleet

__all__ = ['build_parser', 'main']

PROG = 'steer-fleet'


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (exit code 2)."""

    def error(self, message):
        self.exit(2, f'{self.prog}: error: {message} (see --help)\n')


class UsageError(ValueError):
    """Bad usage: one line on stderr, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of ``steer-fleet``."""
    parser = _Parser(
        prog=PROG, description='Fit the cybernetic steering model to every drive of a fleet '
        'on a Dask cluster and collect the driver profiles in one Parquet table (one row per '
        'input or window); re-runs fit only new or changed inputs.',
        epilog='Exit codes: 0 all fitted, 1 some input failed (its row has the error), '
        '2 bad usage.  Schema and semantics: src/steer_fleet/README.md.')
    parser.add_argument('input', metavar='INPUT', nargs='*',
                        help='CSV file, rosbag2 directory, .mcap file, or a directory searched '
                        'recursively for them')
    parser.add_argument('--out', metavar='PROFILES.parquet',
                        help='the table to write (and to resume from when it exists)')
    parser.add_argument('--summary', metavar='PROFILES.parquet',
                        help='instead of fitting: per-driver medians, spread and drift of a table')
    parser.add_argument('--plot', metavar='FLEET.png', help='with --summary: population plot')
    parser.add_argument('--drivers-out', metavar='DRIVERS.parquet',
                        help='with --summary: write one row per driver (its pooled profile '
                        'with standard errors, medians, spread, drift)')
    cluster = parser.add_argument_group('cluster')
    cluster.add_argument('--scheduler', metavar='tcp://HOST:PORT',
                         help='address of a running Dask scheduler (default: start a '
                         'LocalCluster)')
    cluster.add_argument('--workers', type=int, default=None, metavar='N',
                         help='LocalCluster worker processes, one thread each (default: the '
                         'number of CPUs)')
    cluster.add_argument('--retries', type=int, default=2, metavar='R',
                         help='re-runs of a task that raised (not of a bad input, which is an '
                         'error row at once); default 2')
    cluster.add_argument('--worker-timeout', type=float, default=60.0, metavar='SECONDS',
                         help='with --scheduler: wait this long for a first worker (default 60)')
    cluster.add_argument('--dashboard-address', default=':8787', metavar='ADDR',
                         help="LocalCluster dashboard address (default ':8787', a free port if "
                         "taken; 'none' for no dashboard)")
    windows = parser.add_argument_group('inputs and windows')
    windows.add_argument('--window-s', type=float, default=None, metavar='S',
                         help='fit windows of S seconds of each input (initial state estimated) '
                         'instead of the whole input')
    windows.add_argument('--hop-s', type=float, default=None, metavar='H',
                         help='with --window-s: start a window every H seconds (default: S, '
                         'back to back)')
    windows.add_argument('--driver-id-from', choices=fleet.DRIVER_ID_SOURCES, default='parent',
                         help='driver id: the parent directory name (default), the file name '
                         'without suffix, or a bag\'s metadata (custom_data steer.driver_id / '
                         'steer.driver, or the topic namespace)')
    windows.add_argument('--topic', action='append', default=[], metavar='NAME=TOPIC',
                         help='bag topic of a signal, e.g. torque=/my/torque; repeatable')
    fit = parser.add_argument_group('fit (defaults: FitSettings)')
    fit.add_argument('--method', choices=METHOD_CHOICES, default=FitSettings.method,
                     help=f'estimation method (default {FitSettings.method}: the driver alone '
                     'by prediction error with a noise model; thesis: output error of the '
                     'identification structure)')
    fit.add_argument('--model', choices=MODEL_CHOICES, default=FitSettings.model,
                     help=f'driver model (default {FitSettings.model})')
    fit.add_argument('--output', choices=OUTPUT_CHOICES, default=FitSettings.output,
                     help=f'thesis method: identified output(s) (default {FitSettings.output})')
    fit.add_argument('--repetitions', type=int, default=1, metavar='N',
                     help='global fits per input or window, the best is kept (default 1)')
    fit.add_argument('--seed', type=int, default=FitSettings.seed, metavar='S',
                     help=f'GA seed (default {FitSettings.seed})')
    defaults = ', '.join(f'{m} {d["population"]} x {d["generations"]}'
                         for m, d in METHOD_DEFAULTS.items())
    fit.add_argument('--population', type=int, default=None, metavar='P',
                     help=f'GA population (default: the method\'s; {defaults})')
    fit.add_argument('--generations', type=int, default=None, metavar='G',
                     help='GA generations (default: the method\'s)')
    fit.add_argument('--initial-state', choices=INITIAL_STATE_CHOICES, default=None,
                     help="default: 'estimate' with --window-s (windows start while "
                     f"driving), else {FitSettings.initial_state!r}")
    add_vehicle_arguments(fit)
    run = parser.add_argument_group('run')
    run.add_argument('--refit', choices=('none', 'errors', 'all'), default='none',
                     help='also refit inputs whose rows are current: those with an error, or '
                     'all (default none)')
    run.add_argument('--checkpoint-s', type=float, default=30.0, metavar='T',
                     help='write the finished inputs to --out at least every T seconds '
                     '(default 30)')
    run.add_argument('--no-progress', action='store_true', help='no progress bar on stderr')
    return parser


def _settings_from(args) -> FitSettings:
    for flag, value, least in (('--repetitions', args.repetitions, 1),
                               ('--population', args.population, 2),
                               ('--generations', args.generations, 0),
                               ('--retries', args.retries, 0)):
        if value is not None and value < least:
            raise UsageError(f'{flag} must be at least {least}, got {value}')
    if args.workers is not None and args.workers < 1:
        raise UsageError(f'--workers must be at least 1, got {args.workers}')
    if args.window_s is not None and not args.window_s > 0:
        raise UsageError(f'--window-s must be positive, got {args.window_s:g}')
    if args.hop_s is not None:
        if args.window_s is None:
            raise UsageError('--hop-s needs --window-s')
        if not args.hop_s > 0:
            raise UsageError(f'--hop-s must be positive, got {args.hop_s:g}')
    if not args.checkpoint_s > 0:
        raise UsageError(f'--checkpoint-s must be positive, got {args.checkpoint_s:g}')
    changes = {'method': args.method, 'model': args.model, 'output': args.output,
               'seed': args.seed}
    if args.population is not None:
        changes['population'] = args.population
    if args.generations is not None:
        changes['generations'] = args.generations
    initial_state = args.initial_state or ('estimate' if args.window_s is not None else None)
    if initial_state is not None:
        changes['initial_state'] = initial_state
    try:
        changes.update(vehicle_options(args, PROG))
    except (ValueError, VehicleFileError) as error:
        raise UsageError(str(error)) from None
    settings = FitSettings(**changes)
    if args.window_s is not None and args.window_s < settings.min_duration:
        raise UsageError(f'--window-s {args.window_s:g} is shorter than the engine\'s '
                         f'min_duration {settings.min_duration:g} s')
    return settings


def _config(args, settings: FitSettings, topics) -> dict:
    """Collect what decides the numbers of a row: a change refits the input."""
    return {'model': settings.model, 'output': settings.output,
            'method': settings.method, 'seed': settings.seed,
            'population': settings.population, 'generations': settings.generations,
            'initial_state': settings.initial_state, 'dt': settings.dt,
            'repetitions': args.repetitions, 'window_s': args.window_s,
            'hop_s': args.hop_s if args.window_s is None or args.hop_s is not None
            else args.window_s, 'topics': topics or None,
            'vehicle': settings.vehicle.numeric_dict() if args.vehicle is not None else None,
            'speed': args.speed, 'sensors': list(settings.sensors),
            'min_speed': settings.min_speed,
            'disturbances': dataclasses.asdict(settings.disturbances),
            'observer_tuning': settings.observer_tuning,
            'observer': None if settings.observer is None
            else dataclasses.asdict(settings.observer)}


def _topics_from(args):
    if not args.topic:
        return None
    from steer_common.bags import parse_topic_overrides    # rosbags only, no ROS
    try:
        return parse_topic_overrides(args.topic)
    except InputDataError as error:
        raise UsageError(str(error)) from None


def _say(text: str) -> None:
    print(f'{PROG}: {text}', file=sys.stderr, flush=True)


def _build_tasks(inputs, args, settings, topics, config_hash):
    tasks, notes = [], []
    for item in inputs:
        try:
            digest = fleet.content_hash(item.path)
        except OSError:
            digest = None       # unreadable: never current; the fit reports why
        driver, note = fleet.driver_id(item.path, args.driver_id_from, topics)
        if note:
            notes.append((item.path, note))
        tasks.append(fleet.FitTask(
            item.path, item.input_format, digest, config_hash, driver,
            fleet.recorded_at(item.path), settings, args.repetitions, args.window_s,
            args.hop_s, topics, args.speed, args.vehicle is not None))
    if notes:
        path, note = notes[0]
        more = f' (and {len(notes) - 1} more input(s) alike)' if len(notes) > 1 else ''
        _say(f'{path}: {note}{more}')
    return tasks


def _start_client(args):
    """Connect to the given scheduler or start a LocalCluster; return (client, cluster)."""
    from distributed import Client, LocalCluster
    if args.scheduler:
        try:
            client = Client(args.scheduler, timeout=args.worker_timeout)
        except (OSError, TimeoutError) as error:
            raise UsageError(f'cannot connect to the scheduler {args.scheduler}: '
                             f'{fleet._one_line(error)}') from None
        try:
            client.wait_for_workers(1, timeout=args.worker_timeout)
        except TimeoutError:
            client.close()
            raise UsageError(f'the scheduler {args.scheduler} has no worker after '
                             f'{args.worker_timeout:g} s (start some with: dask worker '
                             f'{args.scheduler} --nthreads 1 --nworkers N)') from None
        return client, None
    workers = args.workers or os.cpu_count() or 1
    if args.dashboard_address.lower() == 'none':
        # no dashboard; the scheduler's small HTTP server (health, metrics) on a free port
        # rather than the dashboard's 8787
        options = {'scheduler_kwargs': {'dashboard': False, 'dashboard_address': ':0'}}
    else:
        options = {'dashboard_address': args.dashboard_address}
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, **options)
    return Client(cluster), cluster


def _dashboard(client, args) -> Optional[str]:
    """Return the dashboard's address if it answers (bokeh installed, not switched off)."""
    if not args.scheduler and args.dashboard_address.lower() == 'none':
        return None
    import urllib.request
    try:
        if 'dashboard' not in client.scheduler_info().get('services', {}):
            return None
        link = client.dashboard_link
        with urllib.request.urlopen(link, timeout=2) as response:
            return link if response.status == 200 else None
    except (KeyError, AttributeError, OSError, ValueError):
        return None


def _run_summary(args) -> int:
    if args.input or args.out:
        raise UsageError('--summary takes no INPUT and no --out')
    table = fleet.read_table(args.summary)
    quantities, summaries = fleet.summarize(table)
    if not summaries:
        raise UsageError(f'{args.summary}: the table has no rows')
    print(fleet.format_summary(quantities, summaries))
    if args.plot:
        fleet.plot_summary(args.plot, quantities, summaries,
                           title=f'{os.path.basename(args.summary)}: {len(summaries)} drivers, '
                           f'{sum(s.fits for s in summaries)} fits')
        print(f'wrote {args.plot}')
    if args.drivers_out:
        fleet.write_table(fleet.drivers_table(quantities, summaries), args.drivers_out,
                          conform=False)
        print(f'wrote {args.drivers_out}')
    return 0


def _run_fleet(args) -> int:
    from tqdm import tqdm
    if not args.input:
        raise UsageError('give INPUT(s) to fit (or --summary TABLE)')
    if not args.out:
        raise UsageError('--out PROFILES.parquet is required')
    if args.plot:
        raise UsageError('--plot goes with --summary')
    if args.drivers_out:
        raise UsageError('--drivers-out goes with --summary')
    settings = _settings_from(args)
    topics = _topics_from(args)
    try:
        inputs = fleet.discover_inputs(args.input)
    except InputDataError as error:
        raise UsageError(str(error)) from None
    if not inputs:
        raise UsageError(f'no inputs ({", ".join(fleet.input_suffixes())} files or rosbag2 '
                         f'directories) found in {" ".join(args.input)}')
    existing = fleet.read_table(args.out) if os.path.exists(args.out) else None
    config_hash = fleet.config_hash(_config(args, settings, topics))
    tasks = _build_tasks(inputs, args, settings, topics, config_hash)
    todo, kept = fleet.plan_tasks(tasks, existing, args.refit)
    kept_errors = 0
    if existing is not None and kept:
        kept_paths = {t.path for t in kept}
        kept_errors = sum(1 for path, error in zip(existing.column('input').to_pylist(),
                                                   existing.column('error').to_pylist())
                          if path in kept_paths and error)
    _say(f'{len(inputs)} input(s): {len(todo)} to fit, {len(kept)} up to date in {args.out}'
         + (f' ({kept_errors} kept row(s) with an error; --refit errors fits them again)'
            if kept_errors else ''))
    if not todo:
        if existing is None:
            fleet.write_table(fleet.rows_to_table([]), args.out)
        print(f'{args.out}: nothing to fit ({existing.num_rows if existing else 0} rows)')
        return 0
    rows, done_inputs = [], []
    state = {'written': time.monotonic()}

    def write():
        table = fleet.merge_tables(existing, fleet.rows_to_table(rows), done_inputs)
        fleet.write_table(table, args.out)
        state['written'] = time.monotonic()
        return table

    def on_input(task, task_rows):
        rows.extend(task_rows)
        done_inputs.append(task.path)
        for row in task_rows:
            if row.get('error'):
                tqdm.write(f'{PROG}: error: {row["error"]}', file=sys.stderr)
        if time.monotonic() - state['written'] >= args.checkpoint_s:
            write()

    client, cluster = _start_client(args)
    try:
        link = _dashboard(client, args)
        workers = len(client.scheduler_info().get('workers', {}))
        _say(f'Dask {"scheduler " + args.scheduler if args.scheduler else "LocalCluster"}, '
             f'{workers} worker(s)' + (f'; dashboard {link}' if link else ''))
        started = time.monotonic()
        try:
            fleet.run_fleet(client, todo, on_input, retries=args.retries,
                            progress=not args.no_progress)
        except KeyboardInterrupt:
            write()
            _say(f'interrupted: wrote the {len(done_inputs)} finished input(s) to {args.out}; '
                 'run again to fit the rest')
            return 130
        wall = time.monotonic() - started
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    table = write()
    failed = sum(1 for r in rows if r.get('error'))
    refused = sum(1 for r in rows if not r.get('error') and r.get('refusal'))
    print(f'wrote {args.out}: {table.num_rows} row(s); this run {len(rows)} row(s) from '
          f'{len(done_inputs)} input(s), {failed} error(s), {refused} fit(s) refused as a '
          f'profile, {wall:.1f} s ({(len(rows) - failed) / wall if wall > 0 else 0:.2f} fits/s)')
    return 1 if failed else 0


def main(argv=None) -> int:
    """Entry point of ``steer-fleet``; returns the exit code."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit_:   # usage errors (one line, code 2) and --help (0)
        return int(exit_.code or 0)
    try:
        if args.summary:
            return _run_summary(args)
        return _run_fleet(args)
    except (UsageError, InputDataError, ValueError, OSError) as error:
        print(f'{PROG}: error: {fleet._one_line(error)}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
