"""Replay the change test on recorded windows: other rules, and what each switch allows.

Reads ``bench/accumulate_mc.py --windows`` output (one JSON line per drive with
every window the online core's accumulator was given) and

1. replays the committed rule (:class:`~steer_estimator.accumulate.AccumulatorConfig`
   defaults) on the recorded windows and checks that it reproduces the Monte
   Carlo's statistics hop by hop -- the replay is exact, not a model of the test;
2. replays variants (``alpha`` x ``consecutive``, ``strong_alpha``): false
   changes over the one-driver drives and the switch drives' first halves, and
   each switch's detection delay;
3. per switch, the information a detector has: the noncentrality
   ``lambda = d' C^-1 d`` of the two drivers' true difference ``d`` under the
   new driver's 30 s windows' covariance ``C`` (over the quantities each
   determines; median over its windows), and the probability that an ideal
   test of 20 s (30 s) of the new driver's data alone finds it at the per-test
   ``alpha``: ``ncx2.sf(chi2.ppf(1 - alpha, k), k, lambda * 20 / 30)``.

    .venv/bin/python bench/accumulate_mc.py --windows --seed 19 --out /tmp/w19.jsonl
    .venv/bin/python bench/change_rules.py /tmp/w19.jsonl [/tmp/w29.jsonl ...]
"""

import argparse
import contextlib
import json
import math

import numpy as np

NAMES = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L', 'tau_p')
LINEAR = ('T_I', 'T_L', 'tau_p')


class _Recorded:
    """A recorded window in the place of its fit (what ``Accumulator.add`` reads)."""

    def __init__(self, entry):
        from steer_estimator.accumulate import WindowInformation
        self.stable = entry['stable']
        self.refusal = entry['refusal']
        self.information = None
        if 'x' in entry:
            names = tuple(entry['names'])
            linear = entry.get('linear') or [n in LINEAR for n in names]
            self.information = WindowInformation(
                names, np.array(entry['x'], dtype=float), np.array(entry['C'], dtype=float),
                np.array(linear, dtype=bool), np.array(entry['informed'], dtype=bool),
                np.array(entry['determined'], dtype=bool), entry['start'], entry['end'])


@contextlib.contextmanager
def _recorded_windows():
    """Let the accumulator take recorded windows for fits (this script only)."""
    from steer_estimator import accumulate
    original = accumulate.window_information
    accumulate.window_information = lambda result, *args, **kwargs: result.information
    try:
        yield
    finally:
        accumulate.window_information = original


def replay(windows, config):
    """Return ``[(end_s, HopUpdate)]`` of a fresh accumulator fed the recorded windows."""
    from steer_estimator.accumulate import Accumulator
    accumulator = Accumulator(config)
    with _recorded_windows():
        return [(e['end'], accumulator.add(None if e['none'] else _Recorded(e), e['start'],
                                           e['end'], e['reason'])) for e in windows]


def load(paths):
    """Return the drives of JSON-lines files that carry recorded windows."""
    drives = []
    for path in paths:
        for line in open(path):
            if not line.strip():
                continue
            record = json.loads(line)
            if record.get('windows') is None:
                raise SystemExit(f'{path}: no recorded windows (run accumulate_mc.py --windows)')
            record['source'] = path
            drives.append(record)
    return drives


def check(drives):
    """Return (differing, total) statistics of the committed rule against the recorded MC."""
    from steer_estimator.accumulate import AccumulatorConfig
    differ = total = 0
    for drive in drives:
        recorded = [x['statistic'] for x in drive['rows'] if x['kind'] == 'window']
        hops = replay(drive['windows'], AccumulatorConfig())
        for statistic, (_, hop) in zip(recorded, hops):
            total += 1
            a = math.nan if statistic is None else float(statistic)
            if not (math.isnan(a) and math.isnan(hop.statistic)) and not (
                    abs(a - hop.statistic) <= 1e-6 * max(1.0, abs(a))):
                differ += 1
    return differ, total


def evaluate(drives, config):
    """Return (false changes, minutes of one driver tested, delays [s] or None per switch)."""
    false, minutes, delays = 0, 0.0, []
    for drive in drives:
        changes = [t for t, hop in replay(drive['windows'], config) if hop.change]
        if drive['type'] == 'one':
            false += len(changes)
            minutes += drive['windows'][-1]['end'] / 60
        else:
            switch = drive['switch_t']
            false += sum(1 for t in changes if t < switch)
            minutes += switch / 60
            after = [t - switch for t in changes if t >= switch]
            delays.append(round(after[0]) if after else None)
    return false, minutes, delays


def _coordinates(row):
    return np.array([row[f'{n}_truth'] if n in LINEAR else math.log(row[f'{n}_truth'])
                     for n in NAMES])


def information(drive, alpha):
    """Return (lambda, dof, p20, p30) of a switch drive (module docstring, 3)."""
    import scipy.stats
    switch = drive['switch_t']
    rows = [x for x in drive['rows'] if x['kind'] == 'window']
    before = [x for x in rows if x['t_end'] < switch][-1]
    after = [x for x in rows if x['t_end'] - 30.0 > switch][0]
    d = _coordinates(after) - _coordinates(before)
    values = []
    for entry in drive['windows']:
        if entry['start'] < switch or 'x' not in entry:
            continue
        idx = np.flatnonzero(entry['determined'])
        C = np.array(entry['C'])[np.ix_(idx, idx)]
        values.append((float(d[idx] @ np.linalg.solve(C, d[idx])) if idx.size else 0.0,
                       idx.size))
    lam = float(np.median([v for v, _ in values]))
    dof = max(1, int(np.median([k for _, k in values])))
    threshold = scipy.stats.chi2.ppf(1.0 - alpha, dof)
    return (lam, dof, float(scipy.stats.ncx2.sf(threshold, dof, lam * 20.0 / 30.0)),
            float(scipy.stats.ncx2.sf(threshold, dof, lam)))


def main():
    """Print the replay check, the rule variants and the switches' information."""
    from steer_estimator.accumulate import AccumulatorConfig
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('files', nargs='+', metavar='FILE.jsonl')
    parser.add_argument('--alphas', default='1e-3,3e-4,1e-4,1e-5')
    args = parser.parse_args()
    drives = load(args.files)
    differ, total = check(drives)
    print(f'replay of the committed rule: {total - differ} of {total} window statistics as '
          f'recorded')
    print('| rule | false changes | switch delays [s] (None: missed) | within 20 s |')
    print('|---|---|---|---|')
    for alpha in [float(a) for a in args.alphas.split(',')]:
        for consecutive in (1, 2):
            config = AccumulatorConfig(alpha=alpha, consecutive=consecutive)
            false, minutes, delays = evaluate(drives, config)
            within = sum(1 for d in delays if d is not None and d <= 20)
            mark = ' (committed)' if config == AccumulatorConfig() else ''
            print(f'| alpha {alpha:g}, {consecutive} in a row{mark} | {false} in '
                  f'{minutes:.0f} min | {", ".join(str(d) for d in delays)} | '
                  f'{within} of {len(delays)} |')
    alpha = AccumulatorConfig().alpha
    print(f'\nper switch (alpha {alpha:g} per test):')
    print('| drive | delay [s] | lambda (30 s, new driver) | determined | ideal 20 s test '
          'finds it | ideal 30 s |')
    print('|---|---|---|---|---|---|')
    committed = AccumulatorConfig()
    for drive in drives:
        if drive['type'] != 'switch':
            continue
        changes = [t - drive['switch_t'] for t, hop in replay(drive['windows'], committed)
                   if hop.change and t >= drive['switch_t']]
        lam, dof, p20, p30 = information(drive, alpha)
        print(f'| {drive["source"].split("/")[-1]} #{drive["index"]} | '
              f'{round(changes[0]) if changes else "missed"} | {lam:.0f} | {dof} | '
              f'{p20:.2f} | {p30:.2f} |')


if __name__ == '__main__':
    main()
