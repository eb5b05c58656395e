#!/usr/bin/env python3
r"""Issue 18 at 15 m/s: what the sensors, the length and a varying speed buy the closed-loop fit.

Drives: the thesis car (``VehicleParameters(V_x=15)``) on ``mixed-road``, remnant
scaled to 10 % of the torque variance (``remnant_drive``; 2 Hz low-passed), 1.2 kN
``1 - cos`` gusts at the centre of gravity (``wind_lever_arm`` 0, as the issue's drive),
at a constant 15 m/s or at a speed that varies 10-20 m/s (``speed_profile(low=10,
high=20)``, mean 14.8 m/s), every signal with the simulator's realistic white noise
(``steer_sim.simulation.REALISTIC_NOISE``; the speed column too).  Fits: the default
closed-loop method, ``FitSettings(sensors=...)`` otherwise defaults, 3 repetitions like
``steer-fit`` (``estimate``), the data carrying every sensor column, the sensor set chosen
by ``sensors``:

    a   thesis signals only (lateral error)         sensors=()
    e   + lateral acceleration only                 ('lateral_acceleration',)
    a0  as a, but --yaw-moment-std 0                sensors=(), moment_std=0
    b   + yaw rate                                  ('yaw_rate',)
    c   + heading error                             ('heading_error',)
    d   + yaw rate + heading + lateral acceleration (all three)

Also the Cramer-Rao bound of a fit that knew the vehicle states
(``steer_experiments.accuracy.cramer_rao_bound``, as ``bench/accuracy_sensors.py``).

Usage::

    python bench/sensors_15ms.py cases --json cases.json          # per-case table
    python bench/sensors_15ms.py mc --seeds 8 --json mc.json      # Monte Carlo, sets a, a0, d
    python bench/sensors_15ms.py report cases.json mc.json        # markdown tables
"""

import argparse
import json
import os
import sys
import time

import numpy as np
# the drive as a car measures it (REALISTIC_NOISE on every signal), as accuracy_sensors.py
# (bench/ is on sys.path when a bench script runs)
from accuracy_sensors import _noisy

SETS = {
    'a': dict(sensors=(), moment=None),
    'a0': dict(sensors=(), moment=0.0),
    'b': dict(sensors=('yaw_rate',), moment=None),
    'c': dict(sensors=('heading_error',), moment=None),
    'd': dict(sensors=('yaw_rate', 'heading_error', 'lateral_acceleration'), moment=None),
    'e': dict(sensors=('lateral_acceleration',), moment=None),
}
SET_LABEL = {'a': 'a: thesis 3', 'a0': 'a, moment_std 0', 'b': 'b: +yaw rate',
             'c': 'c: +heading', 'd': 'd: +yaw+head+a_y',
             'e': 'e: +a_y only'}

#: The constant speed [m/s] of the drives (``STEER_SPEED`` in the environment; 15 by default).
SPEED = float(os.environ.get('STEER_SPEED', '15'))
SHARE = 0.10
#: The observer's ``lateral_force_rate_std`` [N/sqrt(s)] for every fit (``--force-rate``;
#: ``None``: the observer's default).  Issue 18: see ``bench/bias_decomposition.py``.
FORCE_RATE = None
#: Extra ``FitSettings`` options for every fit (``--fit-option name=value``).
FIT_OPTIONS = {}
GUSTS = 1200.0
CONST_Q = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L', 'tau_p')
VARY_Q = CONST_Q + ('K_p', 'K_c', 'K_r')


def random_spec():
    from steer_model.datasets import random_driver
    from steer_model.parameters import VehicleParameters
    return random_driver(np.random.default_rng([18, 15]), VehicleParameters(V_x=SPEED),
                         speeds=(10.0, 20.0))


def make_drive(driver, duration, seed, varying, noise=True):
    """(noisy table, clean table, DriveTruth, torque noise)."""
    from steer_model.datasets import remnant_drive
    from steer_model.parameters import VehicleParameters
    from steer_model.scenarios import make_scenario, speed_profile
    vehicle = VehicleParameters(V_x=SPEED)
    if varying:
        base = make_scenario('mixed-road').sample(duration, 0.01, seed, 0.0)
        speed = speed_profile(base.t, base.curvature, np.random.default_rng([seed, 5]),
                              low=10.0, high=20.0)
    else:
        speed = SPEED
    clean, truth = remnant_drive(driver, SHARE, GUSTS, 'mixed-road', duration=duration,
                                 seed=seed, vehicle=vehicle, wind_lever_arm=0.0, speed=speed,
                                 sensors=True)
    if clean.speed is None:
        clean = clean.replace(speed=np.full(len(clean), SPEED))
    if noise:
        noisy, torque_noise = _noisy(clean, np.random.default_rng([seed, 19]))
    else:
        noisy, torque_noise = clean, np.zeros(len(clean))
    return noisy, clean, truth, torque_noise


def bound_of(clean, noisy, truth, torque_noise, varying):
    from steer_model.parameters import VehicleParameters
    from steer_experiments.accuracy import cramer_rao_bound
    from steer_estimator.estimation import FitSettings
    reference = float(np.mean(clean.speed))
    vehicle = VehicleParameters(V_x=reference)
    near_angle = clean.lateral_error / vehicle.l_p + 2.0 * clean.heading_error
    data = clean.replace(torque=noisy.torque, speed=clean.speed if varying else None)
    return cramer_rao_bound(data, truth, FitSettings(vehicle=vehicle), near_angle=near_angle,
                            remnant=truth.remnant + torque_noise)['joint']


def fit_set(noisy, values, set_name, repetitions=3):
    """Fit with one sensor set; a dict of per-quantity results."""
    from steer_model.observer import DisturbancePrior
    from steer_model.parameters import identifiable_combinations
    from steer_estimator.estimation import FitSettings, estimate, prepare_window
    spec = SETS[set_name]
    options = dict(sensors=spec['sensors'])
    if spec['moment'] is not None:
        options['disturbances'] = DisturbancePrior(moment_std=spec['moment'])
    if FORCE_RATE is not None:
        from steer_model.observer import ObserverSettings
        options['observer'] = ObserverSettings(lateral_force_rate_std=FORCE_RATE)
    options.update(FIT_OPTIONS)
    settings = FitSettings(**options)
    table, _ = prepare_window(noisy, settings)
    start = time.perf_counter()
    result = estimate(table, settings, repetitions, progress=False).best
    wall = time.perf_counter() - start
    reference = result.reference_speed
    true = dict(identifiable_combinations(values, reference))
    true.update(values)
    estimate_ = {c['name']: (c['value'], c['std']) for c in result.combinations}
    for name in ('K_p', 'K_c', 'K_r', 'K_t', 'T_I', 'T_L', 'tau_p'):
        if name != 'K_t' or 'K_t' not in estimate_:
            estimate_[name] = (result.parameters[name], result.std.get(name))
    quantities = {}
    for name, (value, std) in estimate_.items():
        q = {'value': value, 'truth': true[name], 'error': value / true[name] - 1.0,
             'std': std}
        if std is not None and np.isfinite(std) and std > 0:
            q['rel_std'] = std / abs(value)
            q['z'] = (value - true[name]) / std
        else:
            q['rel_std'] = None
            q['z'] = None
        quantities[name] = q
    growth = {k: v for k, v in (result.observer_growth or {}).items() if v}
    return dict(set=set_name, refusal=result.refusal, quantities=quantities,
                reference_speed=reference, sensors=list(result.sensors),
                observer_growth_max=max(growth.values()) if growth else None,
                std_inflation=result.std_inflation, input_noise=result.input_noise,
                speed_range=result.speed_range, wall_time=wall,
                widened=(result.basin_check or {}).get('profile', {}).get('widened')
                if result.basin_check else None,
                unidentifiable=list(result.identifiability.unidentifiable))


def run_drive(label, driver, duration, seed, varying, sets, noise=True, bound=True):
    values = dict(driver.values) if not isinstance(driver, str) else None
    if values is None:
        from steer_model.profiles import get_driver
        values = dict(get_driver(driver).values)
    noisy, clean, truth, torque_noise = make_drive(driver, duration, seed, varying, noise)
    row = dict(driver=label, duration=duration, seed=seed,
               speed='10-20' if varying else f'const {SPEED:g}',
               remnant_share=truth.remnant_share, truth=values, fits=[])
    if bound:
        try:
            row['bound'] = {k: float(v) for k, v in
                            bound_of(clean, noisy, truth, torque_noise, varying).items()}
        except Exception as error:  # noqa: B902
            row['bound'] = None
            row['bound_error'] = f'{type(error).__name__}: {error}'
    for set_name in sets:
        try:
            row['fits'].append(fit_set(noisy, values, set_name))
        except Exception as error:  # noqa: B902
            row['fits'].append(dict(set=set_name, error=f'{type(error).__name__}: {error}'))
        f = row['fits'][-1]
        print(f'{label} {duration}s {row["speed"]} seed {seed} set {set_name}: '
              f'{"ERROR " + f["error"] if "error" in f else ("refused" if f["refusal"] else "published")}'
              f' {f.get("wall_time", 0):.1f}s', file=sys.stderr, flush=True)
    return row


def baseline_row():
    """The issue's drive as measured last session (noise-free, remnant_std 0.1, no sensors)."""
    from steer_model.datasets import closed_loop_run
    from steer_model.parameters import VehicleParameters
    from steer_model.profiles import get_driver
    table = closed_loop_run('smooth', 'mixed-road', duration=60, seed=3, remnant_std=0.1,
                            vehicle=VehicleParameters(V_x=15), speed=15)
    values = dict(get_driver('smooth').values)
    row = dict(driver='smooth (issue drive, noise-free, remnant_std 0.1)', duration=60, seed=3,
               speed='const 15', remnant_share=None, truth=values, fits=[])
    row['fits'].append(fit_set(table, values, 'a'))
    row['fits'].append(fit_set(table, values, 'a0'))
    return row


def _fit_globals(args):
    global FORCE_RATE
    FORCE_RATE = args.force_rate
    for item in args.fit_option:
        name, value = item.split('=', 1)
        FIT_OPTIONS[name] = json.loads(value)


def patch_r_noise(std):
    """Work around the observer's yaw-rate variance underflow (bench only; fixed in the observer since).

    On the neutral-steer thesis car the yaw rate is decoupled from V_y and the
    lateral force, and has no process noise: with the lateral error alone its
    variance decays as exp(-3 t) and underflows to 0 after about 235 s, the
    RTS smoother's solve then returns NaN and every fit of the window fails
    (LinAlgError).  A random walk of intensity ``std`` [rad/s/sqrt(s)] on r
    keeps it regular.
    """
    import steer_model.observer as observer
    original = observer._intensity

    def _intensity(settings, moment):
        intensity = original(settings, moment).copy()
        intensity[1, 1] += std ** 2
        return intensity
    observer._intensity = _intensity


def cmd_cases(args):
    import numba
    numba.set_num_threads(1)
    if args.r_noise:
        patch_r_noise(args.r_noise)
    _fit_globals(args)
    rows = [baseline_row()] if args.baseline else []
    spec = random_spec()
    sets = args.sets.split(',')
    for varying in {'const': (False,), 'vary': (True,), 'both': (False, True)}[args.speeds]:
        for duration in [float(d) for d in args.durations.split(',')]:
            for label, driver in (('smooth', 'smooth'), ('random', spec)):
                if label not in args.drivers.split(','):
                    continue
                rows.append(run_drive(label, driver, duration, 3, varying, sets,
                                      noise=args.noise, bound=args.bound))
                with open(args.json, 'w') as stream:
                    json.dump(dict(rows=rows, random_driver=spec.values), stream, indent=1)
    return 0


def cmd_mc(args):
    import numba
    numba.set_num_threads(1)
    from steer_model.datasets import random_driver
    from steer_model.parameters import VehicleParameters
    if args.r_noise:
        patch_r_noise(args.r_noise)
    _fit_globals(args)
    rows, start = [], time.time()
    sets = args.sets.split(',')
    for duration in [float(d) for d in args.durations.split(',')]:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            for label in args.drivers.split(','):
                if label == 'smooth':
                    driver = 'smooth'
                else:   # a different random driver per seed
                    driver = random_driver(np.random.default_rng([seed, 18]),
                                           VehicleParameters(V_x=SPEED))
                rows.append(run_drive(label, driver, duration, seed, False, sets,
                                      noise=args.noise, bound=args.bound))
                with open(args.json, 'w') as stream:
                    json.dump(dict(rows=rows), stream, indent=1)
                if time.time() - start > args.budget:
                    print('budget reached; stopping', file=sys.stderr)
                    return 0
    return 0


# ---------------------------------------------------------------- report
def _pct(v, signed=True):
    if v is None or not np.isfinite(v):
        return '-'
    if abs(v) >= 10:
        return f'{100 * v:+.0f} %' if signed else f'{100 * v:.0f} %'
    return f'{100 * v:+.1f} %' if signed else f'{100 * v:.1f} %'


def _short_refusal(text):
    if not text:
        return 'published'
    if 'does not determine' in text:
        name = text.split('the driver: ')[1].split(' is known')[0] if 'the driver: ' in text \
            else '?'
        pct = text.split('known only to ')[1].split(' ')[0] if 'known only to ' in text else '?'
        tail = ' (yaw moment)' if 'yaw moment' in text else ''
        return f'refused: {name} sigma {pct}{tail}'
    if 'white' in text:
        return 'refused: innovations not white'
    if 'stabl' in text:
        return 'refused: not stable'
    return 'refused: ' + text[:60]


def case_tables(rows):
    out = []
    for row in rows:
        quantities = VARY_Q if row['speed'] == '10-20' else CONST_Q
        head = (f'**{row["driver"]}, {row["duration"]:.0f} s, speed {row["speed"]} m/s'
                + (f', remnant share {row["remnant_share"]:.2f}' if row['remnant_share'] else '')
                + '**')
        out.append(head)
        out.append('')
        out.append('| set | ' + ' | '.join(quantities) + ' | verdict | obs. growth |')
        out.append('|---|' + '---|' * (len(quantities) + 2))
        for f in row['fits']:
            if 'error' in f:
                out.append(f'| {SET_LABEL[f["set"]]} | error: {f["error"][:80]} |')
                continue
            cells = []
            for name in quantities:
                q = f['quantities'].get(name)
                if q is None:
                    cells.append('-')
                    continue
                if q['rel_std'] is None:
                    cells.append(f'{_pct(q["error"])} (unid.)')
                    continue
                cells.append(f'{_pct(q["error"])} / {_pct(q["rel_std"], False)} / '
                             f'{abs(q["z"]):.1f}')
            growth = f['observer_growth_max']
            out.append(f'| {SET_LABEL[f["set"]]} | ' + ' | '.join(cells)
                       + f' | {_short_refusal(f["refusal"])} | '
                       + (f'{growth:.2g}' if growth else '-') + ' |')
        if row.get('bound'):
            cells = [_pct(row['bound'].get(n), False) if n in row['bound'] else '-'
                     for n in quantities]
            out.append('| CRB, states known | ' + ' | '.join(cells) + ' | | |')
        out.append('')
    return '\n'.join(out)


def mc_table(rows):
    groups = {}
    for row in rows:
        for f in row['fits']:
            if 'error' in f:
                continue
            groups.setdefault((row['driver'], row['duration'], f['set']), []).append((row, f))
    out = ['| driver | T | set | published | ' + ' | '.join(CONST_Q) + ' |',
           '|---|---|---|---|' + '---|' * len(CONST_Q)]
    for (driver, duration, set_name), members in sorted(
            groups.items(), key=lambda kv: (kv[0][0], kv[0][1], list(SETS).index(kv[0][2]))):
        published = sum(f['refusal'] is None for _, f in members)
        cells = []
        for name in CONST_Q:
            qs = [f['quantities'][name] for _, f in members if f['quantities'].get(name)]
            zs = [abs(q['z']) for q in qs if q['z'] is not None]
            rs = [q['rel_std'] for q in qs if q['rel_std'] is not None]
            es = [abs(q['error']) for q in qs]
            if not zs:
                cells.append('-')
                continue
            cover = np.mean([z <= 2.0 for z in zs])
            cells.append(f'{np.mean(zs):.2f} / {100 * cover:.0f} % / '
                         f'{100 * np.median(rs):.3g} % / {100 * np.median(es):.3g} %')
        out.append(f'| {driver} | {duration:.0f} s | {SET_LABEL[set_name]} | '
                   f'{published}/{len(members)} | ' + ' | '.join(cells) + ' |')
    # bounds
    bgroups = {}
    for row in rows:
        if row.get('bound'):
            bgroups.setdefault((row['driver'], row['duration']), []).append(row['bound'])
    for (driver, duration), bounds in sorted(bgroups.items()):
        cells = [f'median CRB {100 * np.median([b[n] for b in bounds]):.3g} %'
                 for n in CONST_Q]
        out.append(f'| {driver} | {duration:.0f} s | CRB, states known | - | '
                   + ' | '.join(cells) + ' |')
    return '\n'.join(out)


def refusal_counts(rows):
    counts = {}
    for row in rows:
        for f in row['fits']:
            key = (row['driver'], row['duration'], f['set'])
            counts.setdefault(key, {})
            r = _short_refusal(f.get('refusal')) if 'error' not in f else 'error'
            r = r.split(' sigma')[0] + (' (yaw moment)' if 'yaw moment' in r else '')
            counts[key][r] = counts[key].get(r, 0) + 1
    return '\n'.join(f'- {d} {t:.0f} s {SET_LABEL[s]}: ' + ', '.join(
        f'{k} x{v}' for k, v in sorted(c.items())) for (d, t, s), c in sorted(
        counts.items(), key=lambda kv: (kv[0][0], kv[0][1], list(SETS).index(kv[0][2]))))


def cmd_report(args):
    for path in args.cases:
        with open(path) as stream:
            cases = json.load(stream)
        print(f'<!-- {path} -->')
        print(case_tables(cases['rows']))
    for path in args.mc:
        with open(path) as stream:
            mc = json.load(stream)
        print(f'<!-- {path} -->')
        print(mc_table(mc['rows']))
        print()
        print(refusal_counts(mc['rows']))
    return 0


def main(argv=None):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest='cmd', required=True)
    p = sub.add_parser('cases')
    p.add_argument('--json', default='/tmp/cases.json')
    p.add_argument('--sets', default=','.join(SETS))
    p.add_argument('--durations', default='60,240')
    p.add_argument('--drivers', default='smooth,random')
    p.add_argument('--speeds', default='both', choices=('const', 'vary', 'both'))
    p.add_argument('--no-baseline', dest='baseline', action='store_false')
    p.add_argument('--no-bound', dest='bound', action='store_false')
    p.add_argument('--no-noise', dest='noise', action='store_false')
    p.add_argument('--r-noise', type=float, default=0.0,
                   help='workaround: yaw-rate random walk in the observer [rad/s/sqrt(s)]')
    p.add_argument('--force-rate', type=float, default=None,
                   help="the observer's lateral_force_rate_std [N/sqrt(s)] (issue 18)")
    p.add_argument('--fit-option', action='append', default=[],
                   help='a FitSettings option for every fit, name=JSON value')
    p = sub.add_parser('mc')
    p.add_argument('--seeds', type=int, default=8)
    p.add_argument('--first-seed', type=int, default=100)
    p.add_argument('--durations', default='60,240')
    p.add_argument('--sets', default='a,a0,d')
    p.add_argument('--drivers', default='smooth')
    p.add_argument('--budget', type=float, default=2400.0)
    p.add_argument('--no-bound', dest='bound', action='store_false')
    p.add_argument('--no-noise', dest='noise', action='store_false')
    p.add_argument('--r-noise', type=float, default=0.0)
    p.add_argument('--force-rate', type=float, default=None,
                   help="the observer's lateral_force_rate_std [N/sqrt(s)] (issue 18)")
    p.add_argument('--fit-option', action='append', default=[],
                   help='a FitSettings option for every fit, name=JSON value')
    p.add_argument('--json', default='/tmp/mc.json')
    p = sub.add_parser('report')
    p.add_argument('cases', nargs='+')
    p.add_argument('--mc', action='append', default=[])
    args = parser.parse_args(argv)
    return {'cases': cmd_cases, 'mc': cmd_mc, 'report': cmd_report}[args.cmd](args)


if __name__ == '__main__':
    sys.exit(main())
