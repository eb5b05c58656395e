#!/usr/bin/env python3
r"""Monte Carlo of the closed-loop method's accuracy under different FitSettings.

How the engine's defaults were chosen (``FitSettings.noise_order``,
``profile_confidence``; ``src/steer_estimator/README.md`` engine steps 5 and
7): the same drives (:func:`steer_model.datasets.remnant_drive`: the named
drivers and random ones in turn, 60 s of ``mixed-road``, remnant shares with
and without gusts, remnant low-passed at each ``--bandwidths``) fitted once
per ``--settings`` entry, and per (settings, bandwidth, share) the published
fits' mean |relative error| and 2-sigma coverage of the gains G*K_p, G*K_c,
K_t and the time constants T_I, T_L, and the refusals, per remnant share
and gusts (:func:`steer_experiments.accuracy.summarize`).

Examples
--------
The noise-order comparison of engine step 5, made before the widening of
step 7 existed (30 seeds: about 1 min per settings entry and bandwidth on 2
cores)::

    .venv/bin/python bench/accuracy_settings.py --seeds 30 --bandwidths 0.5,1,2,5 \
        --settings '{"noise_order": 32, "profile_confidence": 0}' \
                   '{"noise_order": 16, "profile_confidence": 0}'

The profile-likelihood widening (step 7)::

    .venv/bin/python bench/accuracy_settings.py --seeds 30 --bandwidths 1 \
        --settings '{"profile_confidence": 0}' '{}'
"""

import argparse
import json
import sys

from steer_experiments.accuracy import QUANTITIES, accuracy_cases, run_accuracy, summarize


def _floats(text):
    return tuple(float(v) for v in text.split(','))


def _settings(text):
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise argparse.ArgumentTypeError(f'--settings {text!r} is not JSON: {error}')
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f'--settings {text!r} is not a JSON object')
    return value


def main(argv=None) -> int:
    """Run the Monte Carlo; 0 when every case fitted, 1 if any failed, 2 on bad usage."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--settings', nargs='+', type=_settings, default=[{}],
                        metavar='JSON', help='FitSettings fields per entry (default: {})')
    parser.add_argument('--bandwidths', type=_floats, default=(2.0,), metavar='HZ,...',
                        help='remnant low-pass cut-offs [Hz] (default 2)')
    parser.add_argument('--shares', type=_floats, default=(0.05, 0.2, 0.35), metavar='S,...',
                        help='remnant shares of the torque variance (default 0.05,0.2,0.35)')
    parser.add_argument('--gusts', type=_floats, default=(0.0, 1200.0), metavar='N,...',
                        help='largest wind gusts [N] (default 0,1200)')
    parser.add_argument('--seeds', type=int, default=8, help='drives per row (default 8)')
    parser.add_argument('--jobs', type=int, default=None, help='processes (default: the CPUs)')
    parser.add_argument('--json', metavar='OUT.json', help='write the rows and the summary')
    parser.add_argument('--no-progress', action='store_true')
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error('--seeds must be at least 1')
    if args.jobs is not None and args.jobs < 1:
        parser.error('--jobs must be at least 1')
    from steer_estimator import FitSettings
    for extra in args.settings:
        try:
            FitSettings(**extra)
        except (TypeError, ValueError) as error:     # an unknown or invalid field
            print(f'accuracy_settings: --settings {json.dumps(extra)}: {error}', file=sys.stderr)
            return 2
    cases = accuracy_cases(args.shares, args.gusts, args.seeds, ('closed-loop',),
                           remnant_bandwidths=args.bandwidths, settings=args.settings)
    rows = run_accuracy(cases, args.jobs, progress=not args.no_progress)
    summary = summarize(rows)
    print('settings | remnant low-pass [Hz] | share | gusts [N] | fits | refused | published: '
          f'mean |error| {" ".join(QUANTITIES)} [%] | 2-sigma coverage [%]')
    for entry in summary:
        errors = ' '.join(_percent(entry[q]['published_mean_abs_error'], 5, 1)
                          for q in QUANTITIES)
        cover = ' '.join(_percent(entry[q]['published_coverage'], 4, 0) for q in QUANTITIES)
        settings = json.dumps(entry['settings'], sort_keys=True)
        print(f'{settings} | {entry["remnant_bandwidth"]:g} | {entry["remnant_share"]:.2f} | '
              f'{entry["gust_amplitude"]:.0f} | {entry["cases"]} | {entry["refused"]} | '
              f'{errors} | {cover}')
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump({'rows': rows, 'summary': summary}, handle, indent=1, default=str)
    failed = [r for r in rows if r.get('error')]
    for row in failed:
        print(f'failed: {row["driver"]} seed {row["seed"]}: {row["error"]}', file=sys.stderr)
    return 1 if failed else 0


def _percent(value, width, digits):
    return f'{"-":>{width}}' if value is None else f'{100 * value:{width}.{digits}f}'


if __name__ == '__main__':
    sys.exit(main())
