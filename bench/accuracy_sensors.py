#!/usr/bin/env python3
r"""Accuracy by sensor set: a real car's drives, fitted with the signals it has.

Issue 18's Monte Carlo.  Drivers drawn by
:func:`steer_model.datasets.random_driver` (none of the named profiles) drive
another car (``--vehicle``, default the shipped compact hatchback) on
``mixed-road`` at a constant 20 m/s or on ``mixed-road-speed`` (10 to
30 m/s), remnant at ``--shares`` of the torque variance, 1.2 kN gusts acting
0.3 m ahead of the centre of gravity (a yaw moment too), and every signal
with the simulator's realistic white sensor noise
(:data:`steer_sim.simulation.REALISTIC_NOISE`: curvature 1e-5 1/m, lateral
error 1 cm, torque 0.02 N m, wheel angle 1 mrad, speed 0.05 m/s, yaw rate
2 mrad/s, heading 2 mrad, lateral acceleration 0.05 m/s^2).  Each drive is
fitted three times by the closed-loop method with its defaults: with the
thesis's signals only, plus the yaw rate, plus the heading error.  Scored are
the quantities a published profile reports as determined (one sigma within
30 %, :meth:`FitResult.determined`); what it flags as not determined is not a
claim.

Each quantity the fit determines (G*K_p, G*K_c, K_t, T_I, T_L, tau_p, and
K_r at a varying speed) is compared with the drive's Cramér-Rao bound of a
fit that *knew the vehicle states* (the true near-point angle, the true
curvature and wheel angle, the remnant's spectrum estimated; the torque's
sensor noise counted as remnant): ``error / bound`` (efficiency), the stated
sigma over the bound, and 2-sigma coverage.  Refused windows are counted,
not scored.

Example (about 5 minutes on 2 cores)::

    .venv/bin/python bench/accuracy_sensors.py --drives 8 --json out/accuracy_sensors.json
    # the table and the figure of a finished run
    .venv/bin/python bench/accuracy_sensors.py --from-json out/accuracy_sensors.json \
        --plot bench/figures/accuracy_sensors.png
"""

import argparse
import concurrent.futures
import json
import math
import sys
import time

import numpy as np

SENSOR_SETS = {'thesis': (), '+yaw rate': ('yaw_rate',),
               '+heading': ('yaw_rate', 'heading_error')}
CONSTANT_SPEED = 20.0
WIND_LEVER_ARM = 0.3
GUSTS = 1200.0


def _noisy(data, rng):
    """The drive as a car measures it: REALISTIC_NOISE on every signal."""
    from steer_sim.simulation import REALISTIC_NOISE
    changes, torque_noise = {}, None
    for name in ('curvature', 'lateral_error', 'torque', 'wheel_angle', 'speed', 'yaw_rate',
                 'heading_error', 'lateral_acceleration'):
        values = getattr(data, name, None)
        if values is None:
            continue
        noise = getattr(REALISTIC_NOISE, name) * rng.standard_normal(len(values))
        changes[name] = values + noise
        if name == 'torque':
            torque_noise = noise
    return data.replace(**changes), torque_noise


def run_case(case):
    """Drive, bound and fit one case; a dict per sensor set (never raises)."""
    import numba
    numba.set_num_threads(1)
    from steer_model.datasets import random_driver, remnant_drive
    from steer_model.parameters import identifiable_combinations
    from steer_model.vehicles import load_vehicle
    from steer_experiments.accuracy import cramer_rao_bound
    from steer_estimator.estimation import FitSettings, fit

    vehicle = load_vehicle(case['vehicle']).parameters
    seed, share, varying = case['seed'], case['share'], case['speed'] == 'varying'
    rows = []
    try:
        driver = random_driver(np.random.default_rng([seed, 18]), vehicle, speeds=(10.0, 30.0))
        clean, truth = remnant_drive(
            driver, share, GUSTS, 'mixed-road-speed' if varying else 'mixed-road',
            duration=case['duration'], seed=seed, vehicle=vehicle,
            wind_lever_arm=case.get('wind_lever_arm', WIND_LEVER_ARM),
            speed=None if varying else CONSTANT_SPEED, sensors=True)
        if clean.speed is None:
            clean = clean.replace(speed=np.full(len(clean), CONSTANT_SPEED))
        noisy, torque_noise = _noisy(clean, np.random.default_rng([seed, 19]))
        if not case.get('noise', True):
            noisy, torque_noise = clean, np.zeros(len(clean))
        reference = float(np.mean(clean.speed))
        settings = FitSettings(vehicle=vehicle.replace(V_x=reference))
        near_angle = clean.lateral_error / vehicle.l_p + 2.0 * clean.heading_error
        bound_data = clean.replace(torque=noisy.torque,
                                   speed=clean.speed if varying else None)
        bound = cramer_rao_bound(bound_data, truth, settings, near_angle=near_angle,
                                 remnant=truth.remnant + torque_noise)['joint']
    except Exception as error:  # noqa: B902 - a Monte Carlo case reports, never raises
        return [dict(case, error=f'{type(error).__name__}: {error}')]
    values = driver.values
    true = dict(identifiable_combinations(values, reference))
    true.update({n: values[n] for n in ('K_t', 'T_I', 'T_L', 'tau_p', 'K_r')})
    for label, sensors in SENSOR_SETS.items():
        row = dict(case, sensors=label, reference_speed=reference,
                   remnant_share=float(truth.remnant_share))
        try:
            result = fit(noisy, FitSettings(vehicle=vehicle, sensors=sensors,
                                            **dict(case.get('fit_options') or {})))
        except Exception as error:  # noqa: B902
            rows.append(dict(row, error=f'{type(error).__name__}: {error}'))
            continue
        estimate = {c['name']: (c['value'], c['std']) for c in result.combinations}
        estimate.update({n: (result.parameters[n], result.std[n])
                         for n in ('K_t', 'T_I', 'T_L', 'tau_p', 'K_r')})
        determined = result.determined()
        quantities = {}
        for name, relative_bound in bound.items():
            value, std = estimate.get(name, (None, None))
            if value is None or std is None or not value > 0:
                quantities[name] = None
                continue
            log_error = math.log(value / true[name])
            quantities[name] = {
                'error': value / true[name] - 1.0, 'bound': relative_bound,
                'error_over_bound': log_error / relative_bound,
                'std_over_bound': (std / value) / relative_bound,
                'z': (value - true[name]) / std, 'determined': determined.get(name, False)}
        growth = result.observer_growth or {}
        rows.append(dict(row, refusal=result.refusal, wall_time=result.wall_time,
                         observer_tuning=result.observer_tuning,
                         quantities=quantities, input_noise=result.input_noise,
                         observer_growth=max([g for g in growth.values() if g] or [1.0])))
    return rows


def summarize(rows):
    """Per (speed, share, sensor set): efficiency, honesty and coverage of the published fits."""
    groups = {}
    for row in rows:
        if 'error' in row:
            continue
        groups.setdefault((row['speed'], row['share'], row['sensors']), []).append(row)
    lines = ['| speed | remnant | sensors | published | mean abs(error)/bound | '
             'max abs(error)/bound | median sigma/bound | 2-sigma coverage | '
             'observer growth |', '|---|---|---|---|---|---|---|---|---|']
    summary = []
    for (speed, share, sensors), members in sorted(groups.items(),
                                                   key=lambda kv: (kv[0][0], kv[0][1],
                                                                   list(SENSOR_SETS).index(
                                                                       kv[0][2]))):
        published = [m for m in members if m['refusal'] is None]
        # what the profile reports as determined (sigma within 30 %); the rest is flagged
        scored = [q for m in published for q in m['quantities'].values()
                  if q and q.get('determined', True)]
        efficiency = [abs(q['error_over_bound']) for q in scored]
        honesty = [q['std_over_bound'] for q in scored]
        covered = [abs(q['z']) <= 2.0 for q in scored]
        growth = [m['observer_growth'] for m in published]
        entry = dict(speed=speed, share=share, sensors=sensors, drives=len(members),
                     published=len(published),
                     mean_error_over_bound=float(np.mean(efficiency)) if scored else None,
                     max_error_over_bound=float(np.max(efficiency)) if scored else None,
                     median_std_over_bound=float(np.median(honesty)) if scored else None,
                     coverage=float(np.mean(covered)) if scored else None,
                     median_growth=float(np.median(growth)) if growth else None)
        summary.append(entry)
        fmt = (lambda v, f='{:.2f}': '-' if v is None else f.format(v))
        lines.append(f'| {speed} | {share:.0%} | {sensors} | {len(published)}/{len(members)} | '
                     f'{fmt(entry["mean_error_over_bound"])} | '
                     f'{fmt(entry["max_error_over_bound"])} | '
                     f'{fmt(entry["median_std_over_bound"])} | '
                     f'{fmt(entry["coverage"], "{:.0%}")} | {fmt(entry["median_growth"])} |')
    return summary, '\n'.join(lines)


def plot_summary(rows, summary, path) -> None:
    """Draw |error|/bound per sensor set (box plots) and the published share and coverage."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    speeds = sorted({entry['speed'] for entry in summary})
    labels = list(SENSOR_SETS)
    fig, axes = plt.subplots(2, len(speeds), figsize=(5.5 * len(speeds), 7.0), squeeze=False,
                             sharey='row')
    for column, speed in enumerate(speeds):
        top, bottom = axes[0, column], axes[1, column]
        scored = {label: [abs(q['error_over_bound']) for r in rows
                          if 'error' not in r and r['speed'] == speed and
                          r['sensors'] == label and r['refusal'] is None
                          for q in r['quantities'].values() if q and q.get('determined', True)]
                  for label in labels}
        top.boxplot([scored[label] or [math.nan] for label in labels], whis=(5, 95),
                    showfliers=True)
        top.set_xticks(range(1, len(labels) + 1), labels)
        top.axhline(1.0, color='0.5', lw=0.8, ls='--')
        top.axhline(2.0, color='0.5', lw=0.8, ls=':')
        top.set_title(f'{speed} speed: |error| / Cramer-Rao bound (states known)')
        top.set_ylabel('|log error| / bound')
        width = 0.8 / len(labels)
        shares = sorted({entry['share'] for entry in summary if entry['speed'] == speed})
        for k, label in enumerate(labels):
            entries = {e['share']: e for e in summary
                       if e['speed'] == speed and e['sensors'] == label}
            x = np.arange(len(shares)) + (k - (len(labels) - 1) / 2) * width
            published = [entries[s]['published'] / max(entries[s]['drives'], 1)
                         if s in entries else math.nan for s in shares]
            coverage = [entries[s]['coverage'] if s in entries and
                        entries[s]['coverage'] is not None else math.nan for s in shares]
            bars = bottom.bar(x, published, width, label=f'{label}: published', alpha=0.45)
            bottom.plot(x, coverage, 'o', color=bars.patches[0].get_facecolor()[:3],
                        label=f'{label}: 2-sigma coverage')
        bottom.axhline(0.95, color='0.5', lw=0.8, ls='--')
        bottom.set_xticks(range(len(shares)), [f'remnant {s:.0%}' for s in shares])
        bottom.set_ylim(0, 1.05)
        bottom.set_ylabel('share of windows / of quantities')
        bottom.legend(fontsize=7, ncol=2, loc='center')
    fig.suptitle('Accuracy by sensor set: random drivers, compact car, gusts 0.3 m ahead of the '
                 'CG, realistic sensor noise, 60 s windows', fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    """Run the Monte Carlo; 0 when every case ran, 1 if any failed, 2 on bad usage."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--drives', type=int, default=8, help='drives per case (default 8)')
    parser.add_argument('--shares', default='0.05,0.1,0.2', metavar='S,...',
                        help='remnant shares of the torque variance (default 0.05,0.1,0.2)')
    parser.add_argument('--speeds', default='constant,varying', metavar='MODE,...',
                        help='constant (20 m/s) and/or varying (10-30 m/s)')
    parser.add_argument('--duration', type=float, default=60.0, help='drive length [s]')
    parser.add_argument('--vehicle', default='compact-hatchback', help='vehicle name or file')
    parser.add_argument('--wind-lever-arm', type=float, default=WIND_LEVER_ARM, metavar='M',
                        help='where the gusts act, ahead of the centre of gravity [m] (default '
                        f'{WIND_LEVER_ARM}; 0: at the centre of gravity, no yaw moment)')
    parser.add_argument('--no-noise', action='store_true',
                        help='noise-free sensors (what the sensor noise costs, by difference)')
    parser.add_argument('--fit-option', action='append', default=[], metavar='KEY=VALUE',
                        help='one more FitSettings field for every fit (VALUE as JSON, else '
                        'a string; repeatable), e.g. observer_tuning=likelihood')
    parser.add_argument('--workers', type=int, default=2, help='processes (default 2)')
    parser.add_argument('--json', metavar='FILE', help='write the rows and the summary')
    parser.add_argument('--from-json', metavar='FILE',
                        help='summarize (and --plot) the rows of a finished run; no fits')
    parser.add_argument('--plot', metavar='PNG', help='draw the summary figure')
    args = parser.parse_args(argv)
    if args.from_json:
        try:
            with open(args.from_json) as stream:
                rows = json.load(stream)['rows']
        except (OSError, ValueError, KeyError, TypeError) as error:
            print(f'accuracy_sensors: {args.from_json}: not a run of this script ({error})',
                  file=sys.stderr)
            return 2
        summary, table = summarize(rows)
        print(table)
        if args.plot:
            plot_summary(rows, summary, args.plot)
        return 0
    try:
        shares = [float(v) for v in args.shares.split(',')]
        speeds = [v.strip() for v in args.speeds.split(',')]
    except ValueError as error:
        parser.error(f'--shares: {error}')
    if not set(speeds) <= {'constant', 'varying'} or args.drives < 1 or args.workers < 1:
        parser.error('--speeds takes constant,varying; --drives and --workers at least 1')
    options = {}
    for text in args.fit_option:
        key, sep, value = text.partition('=')
        if not sep or not key.strip():
            parser.error(f'--fit-option {text!r} is not KEY=VALUE')
        try:
            options[key.strip()] = json.loads(value)
        except ValueError:
            options[key.strip()] = value
    cases = [dict(seed=seed, share=share, speed=speed, duration=args.duration,
                  vehicle=args.vehicle, noise=not args.no_noise, fit_options=options,
                  wind_lever_arm=args.wind_lever_arm)
             for speed in speeds for share in shares for seed in range(args.drives)]
    start = time.perf_counter()
    rows = []
    with concurrent.futures.ProcessPoolExecutor(args.workers) as pool:
        for done, case_rows in enumerate(pool.map(run_case, cases), 1):
            rows.extend(case_rows)
            print(f'\r{done}/{len(cases)} drives', end='', file=sys.stderr, flush=True)
    print(file=sys.stderr)
    summary, table = summarize(rows)
    print(table)
    failed = [r for r in rows if 'error' in r]
    for row in failed:
        print(f'failed: seed {row["seed"]} {row["speed"]} {row["share"]}: {row["error"]}',
              file=sys.stderr)
    print(f'{len(cases)} drives in {time.perf_counter() - start:.0f} s', file=sys.stderr)
    if args.json:
        with open(args.json, 'w') as stream:
            json.dump({'rows': rows, 'summary': summary}, stream, indent=1)
    if args.plot:
        plot_summary(rows, summary, args.plot)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
