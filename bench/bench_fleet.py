#!/usr/bin/env python3
"""Benchmark of fleet fitting (issue 10): run by hand, not in the tests.

Makes a synthetic fleet -- ``--drivers`` drivers drawn around the
simulator's profiles (``steer_model.profiles.SIMULATOR_PROFILES``: every
parameter times a log-normal factor of ``--variation``, redrawn until the
closed loop is stable with a margin), ``--drives`` closed-loop drives each on
the ``mixed-road`` scenario (seeded bends and gusts, a different seed per
drive) with driver remnant ``--remnant`` -- as CSV files
``fleet/driver_NNN/drive_K.csv``, then fits it with ``steer-fleet``
(:func:`steer_fleet.fleet_cli.main`, the real command) against a
``LocalCluster`` of 1 and of 2 workers (one thread each), and prints:

* throughput (fits/s) per worker count and the parallel efficiency
  ``throughput(N) / (N * throughput(1))``;
* the peak resident memory (RSS) of each worker process;
* the cost per 1,000 drives (core-hours, and at ``--core-hour-price``) and
  what a cluster of ``--machines`` machines of ``--machine-cores`` cores
  would do, extrapolated from the measured per-core throughput and
  efficiency;
* the accuracy against the truth of every identifiable quantity (``G*K_p``,
  ``G*K_c``, ``K_t``, ``T_I``, ``T_L``): median and 90th percentile of the
  absolute relative error, and the share of drives within 15 %; the same
  for each driver's median and pooled profile (``steer-fleet --summary``),
  with the share of drivers whose truth the pooled 2 sigma interval holds.

Usage::

    .venv/bin/python bench/bench_fleet.py [--drivers 200] [--drives 5] [--duration 60]
        [--remnant 0.2] [--workers 1,2] [--method M] [--population P] [--generations G]
        [--json OUT.json] [--summary-plot OUT.png] [--keep DIR]

The full 200 x 5 fleet at default settings takes a long time on two cores;
``--drivers 20 --drives 5`` measures the same per-fit cost in minutes.
"""

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import sys
import tempfile
import time

import numpy as np
import pyarrow.parquet as pq
from steer_model.datasets import closed_loop_run
from steer_model.io import write_signal_csv
from steer_model.parameters import FULL_PARAMETER_NAMES, VehicleParameters, \
    identifiable_combinations
from steer_model.profiles import DriverSpec, SIMULATOR_PROFILES
from steer_model.stability import max_real_eigenvalue

from steer_fleet import fleet
from steer_fleet.fleet_cli import main as steer_fleet

QUANTITIES = fleet.IDENTIFIABLE_QUANTITIES
STABILITY_MARGIN = 0.1      # slowest closed-loop pole's real part below -0.1 1/s
TOLERANCE = 0.15


def make_drivers(count, variation, rng):
    """Drivers around the simulator profiles, closed-loop stable with a margin."""
    names = sorted(SIMULATOR_PROFILES)
    drivers, redraws = [], 0
    for i in range(count):
        base = SIMULATOR_PROFILES[names[i % len(names)]]
        while True:
            values = {n: float(base.values[n] * np.exp(rng.normal(0.0, variation)))
                      for n in FULL_PARAMETER_NAMES}
            if float(max_real_eigenvalue(values, None, 'full', 'closed')) < -STABILITY_MARGIN:
                break
            redraws += 1
        drivers.append(DriverSpec(f'driver_{i:03d}', 'full', values,
                                  f'around {base.name}', True))
    return drivers, redraws


def make_fleet(root, drivers, drives, duration, remnant):
    """Write the drives as CSV files; return {path: driver}."""
    truth = {}
    for i, driver in enumerate(drivers):
        for k in range(drives):
            path = os.path.join(root, driver.name, f'drive_{k}.csv')
            table = closed_loop_run(driver, 'mixed-road', duration, 0.01, 1000 * i + k, remnant)
            write_signal_csv(path, table)
            truth[os.path.abspath(path)] = driver
    return truth


def _peak_rss_bytes():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _warm_up():
    """Load the numba kernels (on-disk cache) in a worker before timing."""
    import numba
    from steer_estimator import FitSettings, estimate
    numba.set_num_threads(1)
    table = closed_loop_run('smooth', 'curvy-road', 10.0, 0.01, 0, 0.0)
    estimate(table, FitSettings(population=20, generations=2), 1, progress=False)
    return os.getpid()


def run_once(root, out, workers, fit_options):
    """Fit the fleet with steer-fleet on a fresh LocalCluster of ``workers`` workers."""
    from distributed import Client, LocalCluster
    no_dashboard = {'dashboard': False, 'dashboard_address': ':0'}
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      scheduler_kwargs=no_dashboard) as cluster, Client(cluster) as client:
        client.run(_warm_up)
        started = time.perf_counter()
        code = steer_fleet([root, '--out', out, '--scheduler', cluster.scheduler_address]
                           + fit_options)
        wall = time.perf_counter() - started
        rss = sorted(client.run(_peak_rss_bytes).values())
    return code, wall, rss


def driver_accuracy(table_path, truth):
    """Relative errors of each driver's summary (``steer-fleet --summary``) against the truth.

    Two statistics from one :func:`steer_fleet.fleet.summarize`:
    ``'median'`` (the median of the driver's accepted fits) and ``'pooled'``
    (the pooled profile, :func:`steer_fleet.fleet.pooled_estimate`; its
    rows add ``coverage_2sigma``, the share of drivers whose truth lies
    within 1.96 of its standard errors).

    Returns ``{statistic: {quantity: {median_abs, p90_abs, max_abs,
    within_15, drivers}}}`` over the drivers with at least one accepted fit.
    """
    table = fleet.read_table(table_path)
    quantities, summaries = fleet.summarize(table, QUANTITIES)
    by_driver = {}
    for path, driver in truth.items():
        by_driver.setdefault(os.path.basename(os.path.dirname(path)), driver)
    V_x = VehicleParameters().V_x
    errors = {statistic: {q: [] for q in quantities} for statistic in ('median', 'pooled')}
    z = {q: [] for q in quantities}
    for summary in summaries:
        driver = by_driver.get(summary.driver_id)
        if driver is None:
            continue
        values = driver.values
        expected = dict(identifiable_combinations(values, V_x), T_I=values['T_I'],
                        T_L=values['T_L'])
        for q in quantities:
            if np.isfinite(summary.median[q]):
                errors['median'][q].append(summary.median[q] / expected[q] - 1.0)
            if np.isfinite(summary.pooled[q]):
                errors['pooled'][q].append(summary.pooled[q] / expected[q] - 1.0)
                z[q].append((summary.pooled[q] - expected[q]) / summary.pooled_std[q])
    result = {}
    for statistic, by_quantity in errors.items():
        result[statistic] = {}
        for q, e in by_quantity.items():
            e = np.abs(np.array(e))
            if not e.size:
                continue
            row = {'median_abs': float(np.median(e)), 'p90_abs': float(np.percentile(e, 90)),
                   'max_abs': float(e.max()), 'within_15': float(np.mean(e <= TOLERANCE)),
                   'drivers': int(e.size)}
            if statistic == 'pooled':
                row['coverage_2sigma'] = float(np.mean(np.abs(z[q]) <= 1.96))
            result[statistic][q] = row
    return result


def accuracy(table_path, truth, accepted_only=False):
    """Relative errors of the identifiable quantities against the truth, per drive.

    ``accepted_only``: leave out the fits the engine refused as a profile.
    """
    rows = pq.read_table(table_path).to_pylist()
    V_x = VehicleParameters().V_x
    errors = {q: [] for q in QUANTITIES}
    failed = 0
    for row in rows:
        if row['error'] or (accepted_only and row.get('refusal')):
            failed += 1
            continue
        values = truth[row['input']].values
        expected = dict(identifiable_combinations(values, V_x), T_I=values['T_I'],
                        T_L=values['T_L'])
        for q in QUANTITIES:
            errors[q].append(row[q] / expected[q] - 1.0 if row[q] is not None else np.nan)
    return {q: np.array(v) for q, v in errors.items()}, failed, rows


def main(argv=None):
    """Run the benchmark and print the numbers; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--drivers', type=int, default=200)
    parser.add_argument('--drives', type=int, default=5, help='drives per driver')
    parser.add_argument('--duration', type=float, default=60.0, help='seconds per drive')
    parser.add_argument('--remnant', type=float, default=0.2,
                        help='driver remnant std [N m] (simulator default 0.2)')
    parser.add_argument('--variation', type=float, default=0.15,
                        help='log-normal std of each parameter around its profile')
    parser.add_argument('--workers', default='1,2', help='worker counts to time')
    parser.add_argument('--population', type=int, default=None)
    parser.add_argument('--generations', type=int, default=None)
    parser.add_argument('--repetitions', type=int, default=1)
    parser.add_argument('--method', default=None, help='steer-fleet --method (default: its)')
    parser.add_argument('--extra', default='', help='further steer-fleet options, quoted')
    parser.add_argument('--seed', type=int, default=0, help='seed of the drivers')
    parser.add_argument('--core-hour-price', type=float, default=0.05,
                        help='price of one core for one hour [USD] for the cost line')
    parser.add_argument('--machines', type=int, default=100)
    parser.add_argument('--machine-cores', type=int, default=2)
    parser.add_argument('--keep', help='write the fleet and tables here (kept)')
    parser.add_argument('--json', help='also write the numbers to this JSON file')
    parser.add_argument('--summary-plot', help='population plot of the last table')
    args = parser.parse_args(argv)
    worker_counts = [int(w) for w in args.workers.split(',')]

    base = args.keep or tempfile.mkdtemp(prefix='bench_fleet.')
    root = os.path.join(base, 'fleet')
    if os.path.exists(root):
        shutil.rmtree(root)
    rng = np.random.default_rng(args.seed)
    load_start = os.getloadavg()
    started = time.perf_counter()
    drivers, redraws = make_drivers(args.drivers, args.variation, rng)
    truth = make_fleet(root, drivers, args.drives, args.duration, args.remnant)
    made = time.perf_counter() - started
    n = len(truth)
    print(f'fleet: {args.drivers} drivers x {args.drives} drives = {n} drives of '
          f'{args.duration:g} s (mixed-road, remnant {args.remnant:g} N m, parameter variation '
          f'{args.variation:g}, {redraws} unstable draws redrawn), written in {made:.1f} s')
    print(f'machine: {os.cpu_count()} CPUs, {platform.python_implementation()} '
          f'{platform.python_version()}; load average at start {load_start[0]:.2f} '
          f'{load_start[1]:.2f} {load_start[2]:.2f}')
    fit_options = ['--no-progress', '--repetitions', str(args.repetitions)]
    if args.method:
        fit_options += ['--method', args.method]
    if args.population:
        fit_options += ['--population', str(args.population)]
    if args.generations is not None:
        fit_options += ['--generations', str(args.generations)]
    fit_options += args.extra.split()

    results = {}
    for workers in worker_counts:
        out = os.path.join(base, f'profiles_{workers}w.parquet')
        if os.path.exists(out):
            os.remove(out)
        code, wall, rss = run_once(root, out, workers, fit_options)
        rows = pq.read_table(out, columns=['error', 'task_wall_time', 'wall_time_fit'])
        failed = sum(1 for e in rows.column('error').to_pylist() if e)
        fit_s = [t for t in rows.column('wall_time_fit').to_pylist() if t is not None]
        results[workers] = {'wall_s': wall, 'fits': n - failed, 'failed': failed,
                            'fits_per_s': (n - failed) / wall, 'exit_code': code,
                            'peak_rss_mb': [r / 2**20 for r in rss],
                            'median_fit_s': statistics.median(fit_s) if fit_s else None,
                            'table': out}
        print(f'{workers} worker(s): {n - failed} fits in {wall:.1f} s = '
              f'{results[workers]["fits_per_s"]:.3f} fits/s (exit {code}, {failed} failed); '
              f'median fit {results[workers]["median_fit_s"]:.2f} s inside the worker; peak RSS '
              f'per worker {", ".join(f"{r:.0f}" for r in results[workers]["peak_rss_mb"])} MB')
    load_end = os.getloadavg()
    print(f'load average at the end {load_end[0]:.2f} {load_end[1]:.2f} {load_end[2]:.2f}')

    one = results.get(1)
    summary = {}
    if one:
        per_core = one['fits_per_s']
        for workers, r in results.items():
            r['efficiency'] = r['fits_per_s'] / (workers * per_core)
            print(f'parallel efficiency at {workers} worker(s): {r["efficiency"]:.2f}')
        core_hours = 1000.0 / per_core / 3600.0
        widest = max(results)
        efficiency = results[widest]['efficiency']
        cores = args.machines * args.machine_cores
        cluster_rate = cores * per_core * efficiency
        summary = {'core_hours_per_1000': core_hours,
                   'usd_per_1000': core_hours * args.core_hour_price,
                   'cluster_cores': cores, 'cluster_fits_per_s': cluster_rate,
                   'cluster_drives_per_hour': cluster_rate * 3600.0,
                   'cluster_efficiency_assumed': efficiency}
        print(f'cost per 1,000 drives: {core_hours:.2f} core-hours '
              f'(${summary["usd_per_1000"]:.3f} at ${args.core_hour_price:g} per core-hour); '
              f'{1000.0 / (widest * per_core * efficiency) / 60:.1f} min on this '
              f'{widest}-worker machine')
        print(f'{args.machines} machines x {args.machine_cores} cores (efficiency '
              f'{efficiency:.2f} as measured here): {cluster_rate:.1f} fits/s, '
              f'{cluster_rate * 3600:,.0f} drives per hour, 1,000 drives in '
              f'{1000.0 / cluster_rate:.0f} s (extrapolated)')

    accuracy_summary = {}
    table_path = results[max(results)]['table']
    refused = sum(1 for r in pq.read_table(table_path, columns=['refusal']).to_pylist()
                  if r['refusal'])
    for accepted_only in (False, True):
        errors, left_out, rows = accuracy(table_path, truth, accepted_only)
        label = 'accepted' if accepted_only else 'all'
        if accepted_only and not refused:
            break
        print(f'accuracy against the truth, {label} fits ({n - left_out} drives'
              + (f'; {refused} refused as a profile left out' if accepted_only else
                 f', {refused} of them refused as a profile') + '; relative error):')
        print(f'  {"quantity":<8} {"median |e|":>10} {"p90 |e|":>8} {"median e":>9} '
              f'{"within 15%":>10}')
        for q in QUANTITIES:
            e = errors[q][np.isfinite(errors[q])]
            if not e.size:
                continue
            row = {'median_abs': float(np.median(np.abs(e))),
                   'p90_abs': float(np.percentile(np.abs(e), 90)),
                   'median': float(np.median(e)),
                   'within_15': float(np.mean(np.abs(e) <= TOLERANCE)), 'drives': int(e.size)}
            accuracy_summary.setdefault(label, {})[q] = row
            print(f'  {q:<8} {100 * row["median_abs"]:>9.1f}% {100 * row["p90_abs"]:>7.1f}% '
                  f'{100 * row["median"]:>+8.1f}% {100 * row["within_15"]:>9.0f}%')
    if rows and rows[0].get('method') is not None:
        print(f'  method: {rows[0]["method"]}')
    for statistic, per_driver in driver_accuracy(table_path, truth).items():
        if not per_driver:
            continue
        accuracy_summary['per_driver' if statistic == 'median' else 'per_driver_pooled'] = \
            per_driver
        count = max(row['drivers'] for row in per_driver.values())
        what = ('the median of each driver\'s accepted fits' if statistic == 'median' else
                'each driver\'s accepted fits weighted by their standard errors')
        print(f'accuracy of the per-driver {statistic} profiles (steer-fleet --summary: {what}, '
              f'{count} drivers) against the truth:')
        print(f'  {"quantity":<8} {"median |e|":>10} {"p90 |e|":>8} {"max |e|":>8} '
              f'{"within 15%":>10}' + (f' {"in 2 sigma":>10}' if statistic == 'pooled' else ''))
        for q, row in per_driver.items():
            print(f'  {q:<8} {100 * row["median_abs"]:>9.1f}% {100 * row["p90_abs"]:>7.1f}% '
                  f'{100 * row["max_abs"]:>7.1f}% {100 * row["within_15"]:>9.0f}%'
                  + (f' {100 * row["coverage_2sigma"]:>9.0f}%' if 'coverage_2sigma' in row
                     else ''))

    if args.summary_plot:
        table = fleet.read_table(results[max(results)]['table'])
        quantities, summaries = fleet.summarize(table)
        fleet.plot_summary(args.summary_plot, quantities, summaries,
                           title=f'synthetic fleet: {args.drivers} drivers x {args.drives} '
                           f'drives, remnant {args.remnant:g} N m')
        print(f'wrote {args.summary_plot}')
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump({'args': vars(args), 'drives': n, 'results': results,
                       'summary': summary, 'accuracy': accuracy_summary,
                       'load_start': load_start, 'load_end': load_end}, handle, indent=2)
    if not args.keep:
        shutil.rmtree(base, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
