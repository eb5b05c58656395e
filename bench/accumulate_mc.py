"""Monte Carlo of the accumulated profile (steer_estimator.accumulate) on simulated drives.

Drivers that the simulator does not name (``steer_model.datasets.random_driver``),
closed-loop drives on the mixed road with a remnant of 10-20 % of the torque
variance (drawn per drive), 1.2 kN wind gusts, the car's sensors (speed, yaw
rate, heading error, lateral acceleration), replayed through the online core
exactly as ``steer-track`` does (30 s windows every 5 s, the node's default GA).

* one-driver drives (``--drives``, ``--duration`` s): the accumulated profile's
  error and 2-sigma coverage against the seconds of driving, and false alarms;
* switch drives (``--switch-drives``): two drivers' drives of ``--duration / 2``
  each, concatenated (the second's time shifted to follow the first; the seam
  is a jump in the road and the car's state, as a real change of driver is
  not); the delay from the switch to the announced change.

Writes one JSON line per drive to ``--out`` as it goes (a rerun appends);
``--summary FILE.jsonl`` prints the tables of bench/README.md from such a file,
``--plot`` draws the error against time; ``--windows`` records every window the
accumulator is given, for ``bench/change_rules.py`` (other change rules replayed
exactly on the same windows, and the information each switch gives a detector).

    .venv/bin/python bench/accumulate_mc.py --drives 8 --switch-drives 6 --out /tmp/acc.jsonl
    .venv/bin/python bench/accumulate_mc.py --summary /tmp/acc.jsonl --plot bench/figures/acc.png
"""

import argparse
import json
import math
import sys
import time

import numpy as np

QUANTITIES = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L', 'tau_p')
IDENTIFIABLE = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L')


def _truth(spec, speed):
    from steer_model.parameters import identifiable_combinations
    values = dict(spec.values)
    values.update(identifiable_combinations(spec.values, speed))
    return {n: float(values[n]) for n in QUANTITIES}


def _drive(spec, seed, duration, rng):
    """Drive ``spec``; ``None`` when its reaction to the remnant caps the share drawn."""
    from steer_model.datasets import remnant_drive
    share = float(rng.uniform(0.10, 0.20))
    try:
        drive, info = remnant_drive(spec, share, 1200.0, 'mixed-road', duration, seed=seed,
                                    sensors=True)
    except ValueError:
        return None, share
    return drive, info.remnant_share


def _driver_and_drive(rng, seed, duration):
    from steer_model.datasets import random_driver
    while True:
        spec = random_driver(rng)
        drive, share = _drive(spec, seed, duration, rng)
        if drive is not None:
            return spec, drive, share


def _rows(rows, truths, switch_t=None):
    """Reduce the track rows to what the summary needs."""
    out = []
    for r in rows:
        truth = truths[0] if switch_t is None or r['t_end'] < switch_t else truths[1]
        item = {'t_end': r['t_end'], 'kind': r['kind'], 'published': bool(r['published']),
                'since_s': r['since_s'], 'change': bool(r['change']),
                'statistic': r['statistic'], 'threshold': r['threshold'],
                'windows': r['windows'], 'stint_start': r['stint_start'],
                'reason': r['reason'][:80]}
        for n in QUANTITIES:
            v, s = r[n], r[f'{n}_std']
            item[n] = None if not np.isfinite(v) else float(v)
            item[f'{n}_std'] = None if not np.isfinite(s) else float(s)
            item[f'{n}_truth'] = truth[n]
        out.append(item)
    return out


class WindowRecorder:
    """Record what the online core's accumulator is given, window by window (``--windows``).

    Wraps :meth:`steer_estimator.accumulate.Accumulator.add` (the bench only: the
    online core offers no hook for it; :meth:`close`, or leaving a ``with`` block,
    puts the original back) and keeps each window's
    :class:`~steer_estimator.accumulate.WindowInformation` (coordinates,
    covariance, which quantities it informs and determines), stamps, the online
    core's reason and the fit's stability and refusal -- everything the change
    test reads, so ``bench/change_rules.py`` can replay other rules exactly.
    """

    def __init__(self):
        from steer_estimator import accumulate
        self.log = []
        original = accumulate.Accumulator.add
        recorder = self

        def add(accumulator, result, start_s, end_s, reason=None, **options):
            entry = recorder.entry(accumulator, result, start_s, end_s)
            entry['reason'] = reason
            recorder.log.append(entry)
            return original(accumulator, result, start_s, end_s, reason, **options)

        accumulate.Accumulator.add = add
        self._restore = lambda: setattr(accumulate.Accumulator, 'add', original)

    def close(self):
        """Put the accumulator's own ``add`` back."""
        self._restore()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @staticmethod
    def entry(accumulator, result, start_s, end_s):
        """Return what the accumulator reads of one fit, as JSON."""
        from steer_estimator import accumulate
        entry = {'start': float(start_s), 'end': float(end_s), 'none': result is None,
                 'stable': bool(getattr(result, 'stable', False)),
                 'refusal': getattr(result, 'refusal', None)}
        if result is not None:
            info = accumulate.window_information(result, start_s, end_s,
                                                 accumulator.config.max_relative_std,
                                                 tuple(accumulator.config.linear))
            if info is not None:
                entry.update(names=list(info.names), x=info.coordinates.tolist(),
                             C=np.nan_to_num(info.covariance).tolist(),
                             linear=info.linear.tolist(), informed=info.informed.tolist(),
                             determined=info.determined.tolist())
        return entry

    def take(self):
        """Return the windows recorded since the last call and forget them."""
        log, self.log = self.log, []
        return log


def run(args):
    """Simulate and track the drives of ``args``, appending JSON lines to ``args.out``."""
    from steer_estimator.online import OnlineConfig
    from steer_estimator.track import track
    recorder = WindowRecorder() if args.windows else None
    config = OnlineConfig(window_s=args.window_s, hop_s=args.hop_s, block_s=args.block_s,
                          change_test=getattr(args, 'change_test', None)
                          or OnlineConfig.change_test)
    only = None if not args.only else {int(i) for i in args.only.split(',')}
    rng = np.random.default_rng(args.seed)
    with open(args.out, 'a') as handle:
        for k in range(args.drives):
            spec, drive, share = _driver_and_drive(rng, 1000 + k, args.duration)
            if only is not None and k not in only:
                continue
            speed = float(np.mean(drive.speed))
            start = time.perf_counter()
            rows = track(drive, config)
            wall = time.perf_counter() - start
            record = {'type': 'one', 'index': k, 'block_s': args.block_s, 'driver': spec.values,
                      'share': share, 'wall_s': wall, 'rows': _rows(rows, [_truth(spec, speed)])}
            if recorder is not None:
                record['windows'] = recorder.take()
            handle.write(json.dumps(record) + '\n')
            handle.flush()
            changes = sum(r['change'] for r in rows if r['kind'] == 'accumulated')
            print(f'one-driver {k}: remnant {share:.2f}, {len(rows) // 2} hops in {wall:.0f} s, '
                  f'{changes} changes', file=sys.stderr, flush=True)
        for k in range(args.switch_drives):
            half = args.duration / 2
            first, a, share_a = _driver_and_drive(rng, 2000 + k, half)
            second, b, share_b = _driver_and_drive(rng, 3000 + k, half)
            from steer_model.io import SignalTable
            dt = float(a.t[1] - a.t[0])
            columns = {}
            for name in ('curvature', 'lateral_error', 'torque', 'wheel_angle', 'speed',
                         'yaw_rate', 'heading_error', 'lateral_acceleration'):
                columns[name] = np.concatenate([getattr(a, name), getattr(b, name)])
            t = np.concatenate([a.t, b.t + a.t[-1] + dt])
            drive = SignalTable(t, columns.pop('curvature'), columns.pop('lateral_error'),
                                columns.pop('torque'), columns.pop('wheel_angle'), **columns)
            switch_t = float(a.t[-1] + dt)
            speed = float(np.mean(drive.speed))
            start = time.perf_counter()
            rows = track(drive, config)
            wall = time.perf_counter() - start
            record = {'type': 'switch', 'index': k, 'drivers': [first.values, second.values],
                      'shares': [share_a, share_b], 'switch_t': switch_t, 'wall_s': wall,
                      'rows': _rows(rows, [_truth(first, speed), _truth(second, speed)],
                                    switch_t)}
            if recorder is not None:
                record['windows'] = recorder.take()
            handle.write(json.dumps(record) + '\n')
            handle.flush()
            changes = [r['t_end'] - switch_t for r in rows
                       if r['kind'] == 'accumulated' and r['change']]
            print(f'switch {k}: changes at {["%+.0f s" % c for c in changes]} of the switch, '
                  f'{wall:.0f} s', file=sys.stderr, flush=True)


def _error(r, n):
    return math.nan if r[n] is None else abs(r[n] / r[f'{n}_truth'] - 1)


def _inside(r, n):
    if r[n] is None or r[f'{n}_std'] is None:
        return math.nan
    return float(abs(r[n] - r[f'{n}_truth']) <= 2 * r[f'{n}_std'])


def summarize(path, plot=None):
    """Print the tables of bench/README.md from a JSON-lines file; ``plot``: the figure."""
    records = [json.loads(line) for line in open(path) if line.strip()]
    one = [r for r in records if r['type'] == 'one']
    switch = [r for r in records if r['type'] == 'switch']
    lines = []
    if one:
        acc = [[x for x in r['rows'] if x['kind'] == 'accumulated' and x['published']]
               for r in one]
        win = [[x for x in r['rows'] if x['kind'] == 'window' and x[IDENTIFIABLE[0]]
                is not None] for r in one]
        minutes = sum(r['rows'][-1]['t_end'] for r in one) / 60
        # at a change the pool is empty: the hop's row is not published, count all rows
        false = sum(x['change'] for r in one for x in r['rows'] if x['kind'] == 'accumulated')
        lines.append(f'one-driver drives: {len(one)} ({minutes:.0f} min of driving), remnant '
                     f'{min(r["share"] for r in one):.2f}-{max(r["share"] for r in one):.2f} '
                     f'of the torque variance; changes announced: {false}')
        lines.append('| since [s] | hops | mean abs error (5 identifiable) | with tau_p | '
                     'accumulated 2σ coverage (5 / tau_p) | window mean abs error | window '
                     '2σ coverage |')
        lines.append('|---|---|---|---|---|---|---|')
        bins = [(30, 60), (60, 120), (120, 180), (180, 240), (240, 1e9)]
        for low, high in bins:
            sel = [x for rows in acc for x in rows if low <= x['since_s'] < high
                   and x['G*K_p'] is not None]
            wsel = [x for rows, wrows in zip(acc, win) for x in wrows
                    if low <= x['t_end'] < high and x['G*K_p_std'] is not None]
            if not sel:
                continue
            err5 = np.nanmean([_error(x, n) for x in sel for n in IDENTIFIABLE])
            err6 = np.nanmean([_error(x, n) for x in sel for n in QUANTITIES])
            cov5 = np.nanmean([_inside(x, n) for x in sel for n in IDENTIFIABLE])
            covt = np.nanmean([_inside(x, 'tau_p') for x in sel])
            werr = np.nanmean([_error(x, n) for x in wsel for n in IDENTIFIABLE])
            wcov = np.nanmean([_inside(x, n) for x in wsel for n in IDENTIFIABLE])
            label = f'{low:.0f}-{high:.0f}' if high < 1e8 else f'≥ {low:.0f}'
            lines.append(f'| {label} | {len(sel)} | {100 * err5:.1f} % | {100 * err6:.1f} % | '
                         f'{100 * cov5:.0f} % / {100 * covt:.0f} % | {100 * werr:.1f} % | '
                         f'{100 * wcov:.0f} % |')
        per_q = []
        for n in QUANTITIES:
            sel = [x for rows in acc for x in rows if x['since_s'] >= 60 and x[n] is not None]
            per_q.append(f'{n} {100 * np.nanmean([_inside(x, n) for x in sel]):.0f} %')
        lines.append('2σ coverage from 60 s of data on, per quantity: ' + ', '.join(per_q))
        final = [rows[-1] for rows in acc if rows]
        lines.append('at the end of each drive (mean abs error, 5 identifiable): ' + ', '.join(
            f'{100 * np.nanmean([_error(x, n) for n in IDENTIFIABLE]):.1f} %' for x in final))
        walls = [r['wall_s'] / max(1, len(r['rows']) // 2) for r in one]
        lines.append(f'wall time per hop: median {np.median(walls):.2f} s')
    if switch:
        delays, spurious, missed = [], 0, 0
        for r in switch:
            changes = [x['t_end'] - r['switch_t'] for x in r['rows']
                       if x['kind'] == 'accumulated' and x['change']]
            after = [c for c in changes if c > 0]
            spurious += sum(1 for c in changes if c <= 0) + max(0, len(after) - 1)
            if after:
                delays.append(after[0])
            else:
                missed += 1
        lines.append(f'switch drives: {len(switch)}; detected {len(delays)} (delays '
                     f'{", ".join(f"{d:.0f}" for d in sorted(delays))} s after the switch), '
                     f'missed {missed}, other changes {spurious}')
        post = []
        for r in switch:
            rows = [x for x in r['rows'] if x['kind'] == 'accumulated' and x['published']
                    and x['t_end'] > r['switch_t'] and x['G*K_p'] is not None]
            if rows:
                x = rows[-1]
                post.append(np.nanmean([_error(x, n) for n in IDENTIFIABLE]))
        if post:
            lines.append('second driver at the end (mean abs error, 5 identifiable): '
                         + ', '.join(f'{100 * p:.1f} %' for p in post))
    print('\n'.join(lines))
    if plot and one:
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(7, 4))
        edges = np.arange(30, 330, 30)
        for n in IDENTIFIABLE:
            m, s = [], []
            for low in edges:
                sel = [x for rows in acc for x in rows
                       if low <= x['since_s'] < low + 30 and x[n] is not None]
                m.append(np.sqrt(np.mean([(x[n] / x[f'{n}_truth'] - 1) ** 2 for x in sel]))
                         if sel else np.nan)
                s.append(np.median([x[f'{n}_std'] / x[n] for x in sel]) if sel else np.nan)
            line, = ax.plot(edges + 15, 100 * np.array(m), 'o-', label=f'{n} rms error')
            ax.plot(edges + 15, 100 * np.array(s), '--', color=line.get_color(), lw=0.8)
        ax.set_xlabel('seconds of the driver\'s data in the accumulated profile')
        ax.set_ylabel('relative error [%]')
        ax.set_title('accumulated profile: rms error (solid) and stated σ (dashed)')
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(plot, dpi=110)
        print(f'wrote {plot}')


def main():
    """Run the Monte Carlo, or summarize a file of an earlier run."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--drives', type=int, default=8)
    parser.add_argument('--switch-drives', type=int, default=6)
    parser.add_argument('--duration', type=float, default=300.0)
    parser.add_argument('--window-s', type=float, default=30.0)
    parser.add_argument('--hop-s', type=float, default=5.0)
    parser.add_argument('--seed', type=int, default=19)
    parser.add_argument('--block-s', type=float, default=240.0,
                        help='OnlineConfig.block_s: refit blocks of up to this many seconds '
                             '(0: off; default 240, its default)')
    parser.add_argument('--change-test', default=None, choices=('window', 'score'),
                        help="OnlineConfig.change_test (default: OnlineConfig's; the numbers "
                             "in bench/README.md before 2026-12-22 are the window rule's)")
    parser.add_argument('--only', default='', metavar='I,J,...',
                        help='simulate all one-driver drives but track only these (the same '
                             'drives as a full run)')
    parser.add_argument('--windows', action='store_true',
                        help='also record every window the accumulator is given (its estimate '
                             'and covariance; ~0.3 MB per drive) for bench/change_rules.py')
    parser.add_argument('--out', default='/tmp/accumulate_mc.jsonl')
    parser.add_argument('--summary', default=None, metavar='FILE.jsonl')
    parser.add_argument('--plot', default=None)
    args = parser.parse_args()
    if args.summary:
        summarize(args.summary, args.plot)
        return
    run(args)
    summarize(args.out, args.plot)


if __name__ == '__main__':
    main()
