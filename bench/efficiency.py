#!/usr/bin/env python3
r"""Is the closed-loop method at the information limit?  Errors against each drive's bound.

The accuracy Monte Carlo (:mod:`steer_experiments.accuracy`) says how far the
fits are from the truth; this says how far they *could* be.  For every drive
(:func:`steer_model.datasets.remnant_drive`: 60 s of ``mixed-road``, remnant
at ``--shares`` of the torque variance, gusts) it fits the driver with the
default settings and computes the drive's own Cramér-Rao bound
(:func:`steer_experiments.accuracy.cramer_rao_bound`, ``'joint'``: the noise
model estimated as well, as a real estimator must).  Per share and
identifiable quantity it prints, over the fitted drives and over the
published ones (not refused):

* the median bound (one sigma, relative);
* the median of ``|log(estimate / truth)| / bound``: 0.674 for an efficient
  unbiased estimator (the median of ``|N(0, 1)|``), more for a method that
  falls short of the bound;
* the share within two bounds (0.95 for an efficient one) and within 15 %;
* ``reach``: the share of drives whose bound makes 15 % two sigma or more --
  the only drives where *any* unbiased estimator is within 15 % in 95 % of
  repetitions;
* the median stated standard error over the bound (1 when the fit states
  what the data allow);
* per named driver, the mean signed error in bounds with its standard error
  (0 within about two for an unbiased estimator): a bias that pooling drives
  would expose.

``--sensor-noise`` fits each drive as a car measures it (the simulator's
realistic white sensor noise on every signal, the speed too; the thesis's
signals only unless ``--fit-option sensors=...``), against the bound of a fit
that knew the vehicle states.  ``--observer-tuning none,likelihood`` fits
every drive once per choice of :attr:`FitSettings.observer_tuning`, and
``--fit-option KEY=VALUE`` (repeatable; VALUE as JSON, else a string) sets
any other :class:`FitSettings` field; a last table compares the settings per
quantity: the mean signed error, the median ``|e|/bound``, the median stated
sigma over the bound and the 2-sigma coverage.

Example (the run in ``bench/README.md``; about 4 min on 2 cores)::

    .venv/bin/python bench/efficiency.py --shares 0.11,0.2 --seeds 100 --drivers random
    .venv/bin/python bench/efficiency.py --shares 0.05,0.2,0.35 --seeds 40
    .venv/bin/python bench/efficiency.py --shares 0.2 --seeds 40 --duration 30   # online windows
    .venv/bin/python bench/efficiency.py --shares 0.1 --seeds 20 --sensor-noise \
        --observer-tuning none,likelihood --jobs 1                          # issue 18

Exit codes: 0 when every drive fitted, 1 if any failed, 2 on bad usage.
"""

import argparse
import json
import sys

from steer_experiments.accuracy import EFFICIENT_MEDIAN, QUANTITIES, accuracy_cases, \
    run_accuracy, summarize

NAMED = ('smooth', 'tight', 'relaxed', 'stiff')


def _realistic():
    """Return the simulator's realistic sensor noise, per signal [SI]."""
    import dataclasses
    from steer_sim.simulation import REALISTIC_NOISE
    return dataclasses.asdict(REALISTIC_NOISE)


def _floats(text):
    try:
        values = tuple(float(v) for v in text.split(','))
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a comma-separated list of numbers')
    return values


def _drivers(text):
    names = tuple(n.strip() for n in text.split(',') if n.strip())
    unknown = [n for n in names if n not in NAMED + ('random',)]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f'unknown driver(s) {", ".join(unknown) if unknown else repr(text)}: choose from '
            f'{", ".join(NAMED + ("random",))}')
    return names


def _fit_option(text):
    key, sep, value = text.partition('=')
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f'{text!r} is not KEY=VALUE')
    try:
        parsed = json.loads(value)
    except ValueError:
        parsed = value
    if isinstance(parsed, list):
        parsed = tuple(parsed)
    return key.strip(), parsed


def _tunings(text):
    from steer_estimator.estimation import OBSERVER_TUNING_CHOICES
    names = tuple(n.strip() for n in text.split(',') if n.strip())
    unknown = [n for n in names if n not in OBSERVER_TUNING_CHOICES]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f'unknown observer tuning {", ".join(unknown) if unknown else repr(text)}: '
            f'choose from {", ".join(OBSERVER_TUNING_CHOICES)}')
    return names


def _label(settings) -> str:
    return ', '.join(f'{k}={v}' for k, v in sorted(dict(settings or {}).items())) or 'defaults'


def format_comparison(summary) -> str:
    """Return a Markdown table: per settings and quantity, the errors against the bounds."""
    lines = ['| settings | quantity | mean error | mean e/bound | median \\|e\\|/bound | '
             'median sigma/bound | 2-sigma coverage |', '|---|---|---|---|---|---|---|']
    for entry in summary:
        for q in QUANTITIES:
            row = entry[q]
            if 'median_bound' not in row:
                continue
            se = row.get('mean_error_over_bound_se')
            stated = row['median_std_over_bound']
            coverage = row.get('coverage')
            lines.append(
                f'| {_label(entry.get("settings"))} | {q} | {100 * row["mean_error"]:+.1f} % | '
                f'{row["mean_error_over_bound"]:+.2f}' + (f' ± {se:.2f}' if se else '')
                + f' | {row["median_abs_error_over_bound"]:.2f} | '
                + ('-' if stated is None else f'{stated:.2f}') + ' | '
                + ('-' if coverage is None else f'{100 * coverage:.0f} %') + ' |')
    return '\n'.join(lines)


def format_summary(summary) -> str:
    """Text table of :func:`steer_experiments.accuracy.summarize` entries with bounds."""
    lines = []
    for entry in summary:
        lines.append(f'share {entry["remnant_share"]:.2f}, gusts {entry["gust_amplitude"]:.0f} '
                     f'N: {entry["cases"]} drives, {entry["failed"]} failed, '
                     f'{entry["refused"]} refused as a profile'
                     + (f' [{_label(entry["settings"])}]' if entry.get('settings') else ''))
        for prefix, label in (('', 'fitted'), ('published_', 'published')):
            if f'{prefix}median_bound' not in entry[QUANTITIES[0]]:
                continue
            lines.append(f'  {label:<10} {"bound":>6} {"|e|/bound":>9} {"in 2 bounds":>11} '
                         f'{"in 15%":>6} {"reach":>6} {"std/bound":>9}   (efficient: '
                         f'{EFFICIENT_MEDIAN:.2f}, 95 %)')
            for q in QUANTITIES:
                row = {key[len(prefix):]: value for key, value in entry[q].items()
                       if key.startswith(prefix)}
                if 'median_bound' not in row:
                    continue
                stated = row['median_std_over_bound']
                lines.append(
                    f'  {q:<10} {100 * row["median_bound"]:5.1f}% '
                    f'{row["median_abs_error_over_bound"]:9.2f} '
                    f'{100 * row["within_2_bounds"]:10.0f}% '
                    f'{100 * row["within_tolerance"]:5.0f}% '
                    f'{100 * row["tolerance_reachable"]:5.0f}% '
                    + (f'{stated:9.2f}' if stated is not None else f'{"-":>9}'))
    return '\n'.join(lines)


def format_bias(rows) -> str:
    """Per share and named driver: the mean signed error in bounds, with its standard error.

    An efficient unbiased estimator gives 0 within about two standard
    errors; a driver whose quantity stays off by more is biased there (a
    per-drive bias matters once drives are pooled: ``steer-fleet --summary``).
    Random drivers are left out: each is another driver.
    """
    import numpy as np
    groups = {}
    for row in rows:
        if row.get('error') is None and row['driver'] != 'random':
            groups.setdefault((_label(row.get('settings')), row['remnant_share'],
                               row['driver']), []).append(row)
    if not groups:
        return ''
    lines = ['mean signed error in bounds (± its standard error), per driver:']
    labelled = len({key[0] for key in groups}) > 1
    for (label, share, driver), members in sorted(groups.items()):
        parts = []
        for q in QUANTITIES:
            z = np.array([m['quantities'][q]['error_over_bound'] for m in members
                          if 'error_over_bound' in m['quantities'][q]])
            parts.append(f'{q} {z.mean():+.2f}±{z.std(ddof=1) / np.sqrt(z.size):.2f}'
                         if z.size >= 2 else f'{q} -')
        lines.append(f'  {"[" + label + "] " if labelled else ""}share {share:.2f} '
                     f'{driver:<8} ({len(members)} drives)  ' + '  '.join(parts))
    return '\n'.join(lines)


def main(argv=None) -> int:
    """Run the drives and print the table; 0 when all fitted, 1 if any failed, 2 bad usage."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--shares', type=_floats, default=(0.2,), metavar='S,...',
                        help='remnant shares of the torque variance (default 0.2)')
    parser.add_argument('--gusts', type=float, default=1200.0, metavar='N',
                        help='largest wind gust [N] (default 1200)')
    parser.add_argument('--seeds', type=int, default=20, help='drives per share (default 20)')
    parser.add_argument('--duration', type=float, default=60.0, metavar='S',
                        help='drive length [s] (default 60; the online windows are 30)')
    parser.add_argument('--drivers', type=_drivers, default=NAMED, metavar='NAME,...',
                        help='drivers in turn: named profiles and/or random (default: the '
                        'four named profiles)')
    parser.add_argument('--sensor-noise', action='store_true',
                        help='realistic white sensor noise on every signal (the bound: of a '
                        'fit that knew the vehicle states)')
    parser.add_argument('--observer-tuning', type=_tunings, default=None, metavar='T,...',
                        help='fit every drive once per FitSettings.observer_tuning '
                        '(none,likelihood; default: the default only)')
    parser.add_argument('--fit-option', type=_fit_option, action='append', default=[],
                        metavar='KEY=VALUE', help='one more FitSettings field (VALUE as JSON, '
                        'else a string); repeatable')
    parser.add_argument('--jobs', type=int, default=None, help='processes (default: the CPUs)')
    parser.add_argument('--json', metavar='OUT.json', help='write the rows and the summary')
    parser.add_argument('--no-progress', action='store_true')
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error('--seeds must be at least 1')
    if args.jobs is not None and args.jobs < 1:
        parser.error('--jobs must be at least 1')
    if not args.duration >= 10.0:
        parser.error('--duration must be at least 10 s')
    if not all(0.0 < s < 1.0 for s in args.shares):
        parser.error('--shares must be in (0, 1): the bound needs a remnant')
    extra = dict(args.fit_option)
    try:
        from steer_estimator.estimation import FitSettings
        FitSettings(**extra)
    except (TypeError, ValueError) as error:
        parser.error(f'--fit-option: {error}')
    variants = [dict(extra, observer_tuning=t) for t in args.observer_tuning] \
        if args.observer_tuning else [extra]
    cases = accuracy_cases(args.shares, (args.gusts,), args.seeds, ('closed-loop',),
                           drivers=args.drivers, duration=args.duration, bound=True,
                           settings=variants, sensor_noise=_realistic() if args.sensor_noise
                           else None)
    rows = run_accuracy(cases, args.jobs, progress=not args.no_progress)
    summary = summarize(rows)
    print(f'{args.duration:g} s drives of mixed-road, drivers {", ".join(args.drivers)} in turn'
          + (', realistic sensor noise (bound: vehicle states known)' if args.sensor_noise
             else ''))
    print(format_summary(summary))
    bias = format_bias(rows)
    if bias:
        print(bias)
    print(format_comparison(summary))
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump({'rows': rows, 'summary': summary}, handle, indent=1, default=str)
    failed = [r for r in rows if r.get('error')]
    for row in failed:
        print(f'failed: {row["driver"]} seed {row["seed"]}: {row["error"]}', file=sys.stderr)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
