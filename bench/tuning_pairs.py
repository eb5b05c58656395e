#!/usr/bin/env python3
r"""Paired comparison of two ``accuracy_sensors.py`` runs (issue 18, observer tuning).

Both runs must have fitted the same drives (the same ``--drives``,
``--shares``, ``--speeds``), e.g. with ``--fit-option observer_tuning=none``
and ``--fit-option observer_tuning=likelihood``.  Every fit is scored
(published or not), per (speed, sensor set) and quantity (G*K_p, G*K_c,
K_t, T_I, T_L): the mean signed ``log(estimate/truth)/bound``, the median
``|e|/bound``, the median stated sigma over the bound, the 2-sigma coverage,
the published count and the median side-force rate the tuning chose
[N/sqrt(s)] (10000: the fixed prior); then, paired over the drives, the
mean and standard error of ``|e|/bound`` of the second run minus the first.

Usage::

    .venv/bin/python bench/tuning_pairs.py out/acc_none.json out/acc_moment.json
"""

import json
import sys

import numpy as np

QUANTITIES = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L')
SPEEDS = ('constant', 'varying')
SENSORS = ('thesis', '+yaw rate', '+heading')


def _rows(path):
    with open(path) as stream:
        rows = json.load(stream)['rows']
    return {(r['seed'], r['speed'], r['share'], r['sensors']): r for r in rows
            if 'error' not in r}


def _value(row, name, key):
    quantity = (row.get('quantities') or {}).get(name)
    return np.nan if not quantity else quantity[key]


def _rate(row):
    tuning = row.get('observer_tuning')
    return 1e4 if not tuning else tuning['lateral_force_rate_std']


def _cells(values, form):
    return ' / '.join(form.format(v) for v in values)


def compare(first, second) -> str:
    """Markdown tables of the two runs and of their paired difference."""
    label = {id(first): 'first', id(second): 'second'}
    lines = ['| speed | sensors | run | published | mean error / bound | median \\|e\\|/bound '
             '| median σ/bound | 2σ coverage (all fits) | rate [N/√s] |',
             '|---|---|---|---|---|---|---|---|---|']
    paired = ['| speed | sensors | paired \\|e\\|/bound, second − first (mean ± SE) |',
              '|---|---|---|']
    for speed in SPEEDS:
        for sensors in SENSORS:
            keys = sorted(k for k in first if k[1] == speed and k[3] == sensors
                          and k in second)
            if not keys:
                continue
            for run in (first, second):
                members = [run[k] for k in keys]
                error = np.array([[_value(m, q, 'error_over_bound') for q in QUANTITIES]
                                  for m in members])
                stated = np.array([[_value(m, q, 'std_over_bound') for q in QUANTITIES]
                                   for m in members])
                z = np.array([[_value(m, q, 'z') for q in QUANTITIES] for m in members])
                with np.errstate(invalid='ignore'):
                    covered = np.nanmean(np.where(np.isnan(z), np.nan, np.abs(z) <= 2.0),
                                         axis=0)
                published = sum(m['refusal'] is None for m in members)
                lines.append(
                    f'| {speed} | {sensors} | {label[id(run)]} | {published}/{len(members)} | '
                    f'{_cells(np.nanmean(error, axis=0), "{:+.2f}")} | '
                    f'{_cells(np.nanmedian(np.abs(error), axis=0), "{:.2f}")} | '
                    f'{_cells(np.nanmedian(stated, axis=0), "{:.2f}")} | '
                    f'{_cells(100 * covered, "{:.0f}")} % | '
                    f'{np.median([_rate(m) for m in members]):.0f} |')
            difference = np.array([[abs(_value(second[k], q, 'error_over_bound'))
                                    - abs(_value(first[k], q, 'error_over_bound'))
                                    for q in QUANTITIES] for k in keys])
            count = np.sum(np.isfinite(difference), axis=0)
            mean = np.nanmean(difference, axis=0)
            se = np.nanstd(difference, axis=0, ddof=1) / np.sqrt(count)
            paired.append(f'| {speed} | {sensors} | '
                          + ' / '.join(f'{m:+.2f}±{s:.2f}' for m, s in zip(mean, se)) + ' |')
    return '\n'.join(lines) + '\n\n' + '\n'.join(paired)


def main(argv=None) -> int:
    """Print the comparison; 2 on bad usage."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__.split('\n\n')[-1].strip(), file=sys.stderr)
        return 2
    print(compare(_rows(argv[0]), _rows(argv[1])))
    return 0


if __name__ == '__main__':
    sys.exit(main())
