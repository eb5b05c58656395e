"""A change test without a fit of the new data: the newest window's score at the pooled profile.

Issue 19: the committed change test (:mod:`steer_estimator.accumulate`) compares each
new 30 s window's *fit* with the pool; the fits' estimates have heavy tails, which is
why one exceedance is not enough.  This script measures a test that fits nothing: the
closed-loop method's whitened residual of the newest window evaluated *at the pooled
profile's parameters* (the AR noise model and the nuisance re-solved on that residual),
and

* the score ``g = J' e / s^2`` with its information ``I = J' J / s^2`` (``J`` the
  Jacobian of the innovations in the log-quantities, the AR columns projected out), as
  the one-step estimate ``delta = I^-1 g`` against ``I^-1 + C_pool`` over the
  quantities the window's information determines (:func:`steer_estimator.score`);
* the innovations' variance at the pool against the window's own fit's (a likelihood
  ratio ``M log(s_pool^2 / s_fit^2)``, the fit being the one the online core made anyway).

Two steps:

``record``  runs ``bench/accumulate_mc.py``'s Monte Carlo (the same drives, seeds and
            online core) and records, besides every window the accumulator is given
            (``--windows``), the pool before each window (the profile and the windows'
            pool), the block fits, each window fit's innovation variance, and every drive's
            samples (``--tables DIR``, one ``.npz`` per drive).
``replay``  evaluates the statistics on the recorded drives (no fits: an observer and
            one Jacobian per window) and prints the detections, false changes and the
            null distribution beside the committed rule's.

``calibrate`` reads ``replay``'s caches (the scores with the pool's noise model) and
            prints the null of the statistic with the new data's own covariance
            inflated by ``c`` (``AccumulatorConfig.score_inflation``), the ``c``
            that puts one driver's median p-value at 0.5, and the rules
            (``c``, alpha, exceedances in a row, ``score_min_pool_s``) replayed.

    .venv/bin/python bench/score_test.py record --seed 19 --out /tmp/s19.jsonl --tables /tmp/s19
    .venv/bin/python bench/score_test.py replay /tmp/s19.jsonl /tmp/s29.jsonl
    .venv/bin/python bench/score_test.py calibrate /tmp/s19.jsonl --seamless /tmp/q19.jsonl
"""

import argparse
import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import accumulate_mc  # noqa: E402

_BASE = accumulate_mc.WindowRecorder


def _profile_json(profile):
    if profile is None:
        return None
    return {'values': [profile.values[n] for n in profile.names],
            'cov': np.nan_to_num(profile.log_covariance, nan=0.0).tolist(),
            'determined': [bool(profile.determined.get(n, False)) for n in profile.names],
            'windows': int(profile.windows), 'data_s': float(profile.data_s),
            'block_fits': int(profile.block_fits)}


class ScoreRecorder(_BASE):
    """:class:`accumulate_mc.WindowRecorder` plus the pool before each window and block fits."""

    def __init__(self):
        super().__init__()
        from steer_estimator import accumulate
        original = accumulate.Accumulator.add_block
        recorder = self

        def add_block(accumulator, result, start_s, end_s, reason=None):
            used = original(accumulator, result, start_s, end_s, reason)
            recorder.blocks.append({'start': float(start_s), 'end': float(end_s),
                                    'used': bool(used), 'after': len(recorder.log) - 1})
            return used

        self.blocks = []
        accumulate.Accumulator.add_block = add_block
        restore = self._restore

        def _restore():
            restore()
            accumulate.Accumulator.add_block = original
        self._restore = _restore

    @staticmethod
    def entry(accumulator, result, start_s, end_s):
        entry = _BASE.entry(accumulator, result, start_s, end_s)
        entry['profile'] = _profile_json(accumulator.profile)
        entry['wpool'] = None
        if accumulator._names is not None and accumulator._windows:
            estimate, covariance, informed = accumulator._pooled(accumulator._windows_sums)
            _, scale = accumulator._scatter(estimate, informed, accumulator._windows_sums)
            entry['wpool'] = {'x': np.nan_to_num(estimate).tolist(),
                              'C': np.nan_to_num(covariance * scale).tolist(),
                              'informed': informed.tolist(),
                              'windows': int(accumulator._windows)}
        if result is not None and getattr(result, 'noise_model', None):
            entry['fit'] = {'innovation_variance': result.noise_model['innovation_variance'],
                            'order': len(result.noise_model['coefficients']),
                            'n': int(result.n_samples),
                            'parameters': dict(result.parameters)}
        return entry

    def take(self):
        log = super().take()
        blocks, self.blocks = self.blocks, []
        if log:
            log[0]['blocks'] = blocks
        return log


def record(args):
    """Run accumulate_mc's Monte Carlo with :class:`ScoreRecorder` and the drives' tables."""
    from steer_estimator import track as track_module
    os.makedirs(args.tables, exist_ok=True)
    original = track_module.track
    counter = {'k': 0}

    def track(drive, config):
        path = os.path.join(args.tables, f'drive{counter["k"]:03d}.npz')
        counter['k'] += 1
        np.savez_compressed(path, **{n: getattr(drive, n) for n in (
            't', 'curvature', 'lateral_error', 'torque', 'wheel_angle', 'speed', 'yaw_rate',
            'heading_error', 'lateral_acceleration')})
        return original(drive, config.replace(change_test=args.change_test))

    track_module.track = track
    accumulate_mc.WindowRecorder = ScoreRecorder
    mc_args = argparse.Namespace(drives=args.drives, switch_drives=args.switch_drives,
                                 duration=args.duration, window_s=30.0, hop_s=5.0,
                                 seed=args.seed, block_s=240.0, only='', windows=True,
                                 out=args.out)
    try:
        accumulate_mc.run(mc_args)
    finally:
        track_module.track = original


def seamless_drive(drivers, shares, duration, seed, dt=0.01):
    """Return a drive on one road in which the second driver takes over at half time.

    ``accumulate_mc``'s switch drives join two drives (a jump in the road, the car's
    state and the wind at the switch); here one road, one wind and one remnant
    sequence run through, the car's and the driver's states carry over (the second
    driver starts from the first one's states), and each driver's remnant is scaled
    to its share over its own half (as :func:`steer_model.datasets.remnant_drive`).
    """
    import dataclasses
    from steer_model.datasets import (closed_loop_simulation, closed_loop_system_for,
                                      gust_series, sensor_signals)
    from steer_model.io import SignalTable
    from steer_model.parameters import VehicleParameters
    from steer_model.profiles import DriverSpec
    from steer_model.scenarios import ScenarioSignals, make_scenario, remnant_torque
    from steer_model.simulate import discretize, lsim
    from steer_model.statespace import CLOSED_INPUT_HOLD
    vehicle = VehicleParameters()
    base = make_scenario('mixed-road').sample(duration, dt, seed, 0.0)
    t = base.t
    k = t.size // 2
    force = gust_series(t, 1200.0, np.random.default_rng([seed, 4]))
    unit = remnant_torque(t, 1.0, 2.0, np.random.default_rng([seed, 3]))
    specs = [DriverSpec(f'driver{i}', 'full', dict(v), '', True) for i, v in enumerate(drivers)]
    zeros = np.zeros_like(t)
    scales = []
    for spec, share, part in zip(specs, shares, (slice(0, k), slice(k, None))):
        forced = closed_loop_simulation(spec, np.column_stack(
            [base.curvature[part], force[part], zeros[part], zeros[part]]), dt)[0][:, 0]
        response = closed_loop_simulation(spec, np.column_stack(
            [zeros[part], zeros[part], unit[part], zeros[part]]), dt)[0][:, 0]
        f, r = forced - forced.mean(), response - response.mean()
        a = np.var(unit[part]) - share * np.var(response)
        b = -2.0 * share * float(np.mean(f * r))
        c = -share * np.var(forced)
        if not a > 0:
            raise ValueError('the remnant share is capped for this driver')
        scales.append((-b + np.sqrt(b * b - 4.0 * a * c)) / (2.0 * a))
    remnant = np.concatenate([scales[0] * unit[:k], scales[1] * unit[k:]])
    inputs = ScenarioSignals(t, base.curvature, force, remnant, base.speed).closed_loop_inputs()
    outputs, states = [], []
    x0 = None
    for spec, part in zip(specs, (slice(0, k + 1), slice(k, None))):
        system = discretize(closed_loop_system_for(spec, vehicle), dt, CLOSED_INPUT_HOLD)
        n = system.A.shape[0]
        full = dataclasses.replace(system, C=np.eye(n), D=np.zeros((n, system.B.shape[1])))
        y = lsim(system, inputs[part], x0)
        x = lsim(full, inputs[part], x0)
        if x0 is None:          # the first driver: up to the switch; its state there
            x0 = x[-1]
            y, x = y[:-1], x[:-1]
        outputs.append(y)
        states.append(x)
    y, x = np.concatenate(outputs), np.concatenate(states)
    speed = np.full(t.size, vehicle.V_x)
    table = SignalTable(t.copy(), base.curvature.copy(), y[:, 2].copy(), y[:, 0].copy(),
                        y[:, 1].copy())
    table = table.replace(**sensor_signals(x, speed, inputs, vehicle))
    return table, float(t[k])


def seamless(args):
    """Track seamless switch drives of the drivers of an earlier ``record`` file's switches."""
    from steer_estimator import track as track_module
    from steer_estimator.online import OnlineConfig
    os.makedirs(args.tables, exist_ok=True)
    if args.source.isdigit():
        # new drivers, drawn as accumulate_mc draws its switch drives' (seed = the source)
        rng = np.random.default_rng(int(args.source))
        switches = []
        for k in range(args.count):
            first, _, share_a = accumulate_mc._driver_and_drive(rng, 2000 + k, args.duration / 2)
            second, _, share_b = accumulate_mc._driver_and_drive(rng, 3000 + k,
                                                                 args.duration / 2)
            switches.append({'index': k, 'drivers': [first.values, second.values],
                             'shares': [share_a, share_b]})
    else:
        records = [json.loads(line) for line in open(args.source) if line.strip()]
        switches = [r for r in records if r['type'] == 'switch']
    recorder = ScoreRecorder()
    config = OnlineConfig(window_s=30.0, hop_s=5.0, block_s=240.0,
                          change_test=args.change_test)
    with open(args.out, 'a') as handle:
        for k, r in enumerate(switches):
            drive, switch_t = seamless_drive(r['drivers'], r['shares'], args.duration,
                                             6000 + r['index'])
            np.savez_compressed(os.path.join(args.tables, f'drive{k:03d}.npz'), **{
                n: getattr(drive, n) for n in ('t', 'curvature', 'lateral_error', 'torque',
                                               'wheel_angle', 'speed', 'yaw_rate',
                                               'heading_error', 'lateral_acceleration')})
            rows = track_module.track(drive, config)
            speed = float(np.mean(drive.speed))
            from steer_model.profiles import DriverSpec
            truths = [accumulate_mc._truth(DriverSpec('d', 'full', dict(v), '', True), speed)
                      for v in r['drivers']]
            record_ = {'type': 'switch', 'index': r['index'], 'drivers': r['drivers'],
                       'shares': r['shares'], 'switch_t': switch_t, 'seamless': True,
                       'change_test': args.change_test,
                       'rows': accumulate_mc._rows(rows, truths, switch_t),
                       'windows': recorder.take()}
            handle.write(json.dumps(record_) + '\n')
            handle.flush()
            changes = [x['t_end'] - switch_t for x in rows
                       if x['kind'] == 'accumulated' and x['change']]
            print(f'seamless switch {k}: changes at {["%+.0f s" % c for c in changes]}',
                  file=sys.stderr, flush=True)
    recorder.close()


def main():
    """Record or replay (module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    rec = sub.add_parser('record')
    rec.add_argument('--seed', type=int, default=19)
    rec.add_argument('--drives', type=int, default=8)
    rec.add_argument('--switch-drives', type=int, default=6)
    rec.add_argument('--duration', type=float, default=300.0)
    rec.add_argument('--out', required=True)
    rec.add_argument('--tables', required=True)
    rec.add_argument('--change-test', default='window', choices=('window', 'score'),
                     help='OnlineConfig.change_test of the online core')
    sea = sub.add_parser('seamless')
    sea.add_argument('source', help='a record file (its switch drives\' drivers and shares), '
                                    'or a seed: new drivers')
    sea.add_argument('--count', type=int, default=6, help='with a seed: switch drives')
    sea.add_argument('--change-test', default='window', choices=('window', 'score'),
                     help='OnlineConfig.change_test of the online core (the score rule run '
                          'online, not replayed)')
    sea.add_argument('--duration', type=float, default=300.0)
    sea.add_argument('--out', required=True)
    sea.add_argument('--tables', required=True)
    rep = sub.add_parser('replay')
    rep.add_argument('files', nargs='+')
    rep.add_argument('--control', action='store_true',
                     help='also score a control per switch drive: its first half, then the '
                          'same driver again after the same kind of seam')
    cal = sub.add_parser('calibrate')
    cal.add_argument('files', nargs='+', help='record files (one driver; switch drives: '
                                              'their first halves), replayed before')
    cal.add_argument('--seamless', nargs='*', default=[],
                     help='seamless files (replayed before): switch delays and first halves')
    args = parser.parse_args()
    if args.command == 'record':
        record(args)
    elif args.command == 'seamless':
        seamless(args)
    elif args.command == 'calibrate':
        calibrate_main(args)
    else:
        replay_main(args)


NAMES = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L', 'tau_p')
LINEAR = ('T_I', 'T_L', 'tau_p')
TAILS = (None, 20.0, 15.0)


def _load(path):
    """Return the drives of a ``record`` file, each with its table's path."""
    records = [json.loads(line) for line in open(path) if line.strip()]
    ones = [r for r in records if r['type'] == 'one']
    switches = [r for r in records if r['type'] == 'switch']
    # s19.jsonl: tables in t19/ (record); q19.jsonl: in t19-q/ (seamless)
    name = os.path.basename(path)[:-len('.jsonl')]
    tables = os.path.join(os.path.dirname(path),
                          't' + name[1:] + ('-q' if name.startswith('q') else ''))
    for k, r in enumerate(ones + switches):
        r['table'] = os.path.join(tables, f'drive{k:03d}.npz')
        r['source'] = path
    return ones + switches


def _pools(drive):
    """Return, per window, the (profile, windows' pool) the score is evaluated at.

    Before the committed rule announces a change after the switch, the pool it had
    when the window came; from then on the pool it had before that announcement
    (frozen: the old driver's, which a slower score rule would still hold).
    """
    switch = drive.get('switch_t', math.inf)
    changes = [x['t_end'] for x in drive['rows'] if x['kind'] == 'accumulated' and x['change']]
    after = [t for t in changes if t >= switch]
    first_change = after[0] if after else math.inf
    out, frozen = [], None
    for entry in drive['windows']:
        pools = (entry['profile'], entry['wpool'])
        if entry['end'] <= first_change + 1e-6:
            frozen = pools
        out.append(pools if entry['end'] <= first_change + 1e-6 else frozen)
    return out


def _quantities(values):
    return dict(zip(NAMES, values))


def scores(drive, settings):
    """Return per window, per pool kind ('P' profile, 'W' windows' pool), per tail: the score."""
    from steer_model.io import SignalTable
    table = SignalTable(**dict(np.load(drive['table'])))
    return [_score_item(_slice(table, entry), settings, profile, wpool,
                        f' at {entry["end"]:.1f} s')
            for entry, (profile, wpool) in zip(drive['windows'], _pools(drive))]


def _statistic(item, kind, tail, use_pool=True, max_relative_std=0.3, dof_all=False,
               floor=True):
    """Return (statistic, dof) of one window's score (module docstring)."""
    if kind not in item:
        return math.nan, 0
    tails = item[kind]['tails']
    score = tails[TAILS.index(tail)]
    if score is None:
        return math.nan, 0
    values = np.array(item[kind]['values'])
    g, info = np.array(score['g']), np.array(score['I'])
    inverse = np.linalg.pinv(info, rcond=1e-10, hermitian=True)
    delta_z = inverse @ g
    unit = np.array([v if n in LINEAR else 1.0 for n, v in zip(NAMES, values)])
    delta = unit * delta_z
    window_cov = inverse * np.outer(unit, unit)
    pool = item[kind]['pool']
    pool_cov = np.array(pool['cov'] if kind == 'P' else pool['C'])  # 'W', 'F': windows' pool
    if kind == 'P' and not floor:
        # the profile's systematic floor (AccumulatorConfig.systematic) taken out again
        informed = np.diag(pool_cov) > 0
        unit_floor = np.where([n in LINEAR for n in NAMES], np.abs(values), 1.0)
        pool_cov[np.diag_indices_from(pool_cov)] -= np.where(
            informed, (0.05 * unit_floor) ** 2, 0.0)
        pool_cov[np.diag_indices_from(pool_cov)] = np.where(
            informed, np.maximum(np.diag(pool_cov), 1e-12), 0.0)
    relative = np.sqrt(np.clip(np.diag(window_cov), 0, None)) / unit
    informed = np.diag(pool_cov) > 0
    use = informed & (np.ones(len(NAMES), bool) if dof_all else relative <= max_relative_std)
    idx = np.flatnonzero(use)
    if not idx.size:
        return math.nan, 0
    S = window_cov[np.ix_(idx, idx)] + (pool_cov[np.ix_(idx, idx)] if use_pool else 0.0)
    return float(delta[idx] @ np.linalg.solve(S, delta[idx])), int(idx.size)


def _lr(item, kind, entry):
    """Return ``M log(s_pool^2 / s_fit^2)`` of the whole window (the fit's own optimum)."""
    if kind not in item or item[kind]['tails'][0] is None or 'fit' not in entry:
        return math.nan
    score = item[kind]['tails'][0]
    return float(score['M'] * math.log(score['s2'] / entry['fit']['innovation_variance']))


def _control_table(drive, seed):
    """Return the switch drive's first half followed by a new drive of the *same* driver.

    The seam is the same kind of jump (road, car state) as the switch drive's, without a
    change of driver: what a test finds there is the seam, not the driver.
    """
    from steer_model.datasets import remnant_drive
    from steer_model.io import SignalTable
    from steer_model.profiles import DriverSpec
    first = dict(np.load(drive['table']))
    keep = first['t'] < drive['switch_t'] - 1e-9
    spec = DriverSpec('control', 'full', dict(drive['drivers'][0]), '', True)
    half = float(first['t'][keep][-1] - first['t'][0]) + float(first['t'][1] - first['t'][0])
    for attempt in range(20):     # as accumulate_mc: a seed whose remnant caps the share
        try:
            b, _ = remnant_drive(spec, float(drive['shares'][0]) * 0.98 ** attempt, 1200.0,
                                 'mixed-road', half, seed=seed + 100 * attempt, sensors=True)
            break
        except ValueError:
            continue
    columns = {n: np.concatenate([first[n][keep], getattr(b, n)]) for n in first if n != 't'}
    t = np.concatenate([first['t'][keep], b.t + drive['switch_t']])
    return SignalTable(t, **columns)


def control_scores(drive, settings, seed):
    """Score the control drive's windows after the seam at the pool frozen before it."""
    from steer_estimator.estimation import pool_score
    table = _control_table(drive, seed)
    switch = drive['switch_t']
    entries = drive['windows']
    frozen = next(e for e in entries if e['end'] > switch)
    pooled = _pooled_flags(entries)
    reference = max((k for k, e in enumerate(entries) if pooled[k] and e['end'] < switch),
                    default=None)
    wpool = frozen['wpool']
    noise = None
    values = _point(wpool, frozen['profile'])
    if reference is not None and values is not None:
        first = pool_score(_slice(table, entries[reference]), settings, _quantities(values),
                           (None,))[0]
        noise = None if first is None else first.noise
    out = []
    for entry in entries:
        item = {}
        if entry['end'] > switch:
            window = _slice(table, entry)
            item = _score_item(window, settings, frozen['profile'], wpool)
            if noise is not None:
                results = pool_score(window, settings, _quantities(values), TAILS, noise=noise)
                item['F'] = {'values': values, 'pool': wpool, 'tails': [
                    None if r is None else {'g': r.score.tolist(), 'I': r.information.tolist(),
                                            's2': r.innovation_variance, 'M': r.samples}
                    for r in results]}
        out.append(item)
    return out


def _point(wpool, profile):
    """Return the windows' pool's quantities as the score test's point (or None).

    A quantity the windows' pool does not inform takes the profile's value; a value
    pooled linearly that came out at or below 0 (tau_p near the engine's floor: the
    information-weighted mean of values) is taken at 1 ms.
    """
    if wpool is None:
        return None
    values = []
    for i, (n, v) in enumerate(zip(NAMES, wpool['x'])):
        if not wpool['informed'][i]:
            v = (profile or {}).get('values', [math.nan] * 6)[i]
            if not math.isfinite(v):
                return None
            values.append(v)
        elif n in LINEAR:
            values.append(max(v, 1e-3))
        else:
            values.append(math.exp(v))
    return values


def _pooled_flags(entries):
    """Return per window whether the committed rule pooled it (the profile grew after it)."""
    out = []
    for k, entry in enumerate(entries):
        count = (entry['profile'] or {}).get('windows', 0)
        following = entries[k + 1]['profile'] if k + 1 < len(entries) else None
        out.append(following is not None and following['windows'] > count)
    return out


def _slice(table, entry):
    index = np.flatnonzero((table.t >= entry['start'] - 1e-6) & (table.t <= entry['end'] + 1e-6))
    return table.slice(int(index[0]), int(index[-1]) + 1)


def fixed_noise_scores(drive, settings, table=None):
    """Score every window at the windows' pool with the pool's noise model (not re-fitted).

    The pool's noise model: the AR polynomial fitted, at the pool's point, to the
    residual of the last window the pool took (what the online core would keep:
    one window's samples); the tested window is whitened by it (its ``s^2`` its own).
    """
    from steer_estimator.estimation import pool_score
    from steer_model.io import SignalTable
    if table is None:
        table = SignalTable(**dict(np.load(drive['table'])))
    entries = drive['windows']
    pooled = _pooled_flags(entries)
    switch = drive.get('switch_t', math.inf)
    changes = [x['t_end'] for x in drive['rows'] if x['kind'] == 'accumulated' and x['change']]
    first_change = next((t for t in changes if t >= switch), math.inf)
    out, reference, frozen, frozen_profile = [], None, None, None
    for k, entry in enumerate(entries):
        live = entry['end'] <= first_change + 1e-6
        if live:
            frozen = (entry['wpool'], reference)
        wpool, ref = frozen if not live else (entry['wpool'], reference)
        item = {}
        values = _point(wpool, entry['profile'] if live else frozen_profile)
        if live:
            frozen_profile = entry['profile']
        if values is not None and ref is not None:
            if all(np.isfinite(values)) and min(values) > 0:
                try:
                    first = pool_score(_slice(table, entries[ref]), settings,
                                       _quantities(values), (None,))[0]
                    if first is None:
                        raise ValueError('the model is not finite at the pool')
                    results = pool_score(_slice(table, entry), settings, _quantities(values),
                                         TAILS, noise=first.noise)
                    item['W'] = {'values': values, 'pool': wpool, 'tails': [
                        None if r is None else {'g': r.score.tolist(), 'I': r.information.tolist(),
                                                's2': r.innovation_variance, 'M': r.samples}
                        for r in results]}
                except Exception as exc:  # noqa: B902 -- a bench: say it and go on
                    print(f'score failed at {entry["end"]:.1f} s: {exc}', file=sys.stderr)
        out.append(item)
        if live and pooled[k]:
            reference = k
        if live and entry['profile'] is None:
            reference = None
    return out


def _score_item(window, settings, profile, wpool, where=''):
    """Score ``window`` at the block pool ``P`` and the windows' pool ``W`` (``TAILS``)."""
    from steer_estimator.estimation import pool_score
    item = {}
    for kind, pool in (('P', profile), ('W', wpool)):
        if pool is None or wpool is None:
            continue
        values = [v if n in LINEAR else math.exp(v) for n, v in zip(NAMES, wpool['x'])]
        if kind == 'P':
            # a quantity the block fits give no error for (tau_p at times): the
            # windows' pool's value, untested (its pool variance is 0)
            values = [p if math.isfinite(p) else w for p, w in zip(pool['values'], values)]
        if not all(np.isfinite(values)) or min(values) <= 0:
            continue
        try:
            results = pool_score(window, settings, _quantities(values), TAILS)
        except Exception as exc:  # noqa: B902 -- a bench: say it and go on
            print(f'score failed{where}: {exc}', file=sys.stderr)
            continue
        item[kind] = {'values': list(values), 'pool': pool, 'tails': [
            None if r is None else {'g': r.score.tolist(), 'I': r.information.tolist(),
                                    's2': r.innovation_variance, 'M': r.samples}
            for r in results]}
    return item


def replay_main(args):
    """Compute (or load) the scores of every recorded window and print the comparison."""
    from steer_estimator.online import OnlineConfig
    settings = OnlineConfig().fit_settings
    drives = []
    for path in args.files:
        cache = path + '.scores.json'
        loaded = _load(path)
        cached = json.load(open(cache)) if os.path.exists(cache) else []
        for drive in loaded[len(cached):]:
            cached.append(scores(drive, settings))
            print(f'{path}: drive {len(cached)} of {len(loaded)} scored', file=sys.stderr,
                  flush=True)
            json.dump(cached, open(cache, 'w'))
        cache = path + '.fixed.json'
        fixed = json.load(open(cache)) if os.path.exists(cache) else []
        for drive in loaded[len(fixed):]:
            fixed.append(fixed_noise_scores(drive, settings))
            print(f'{path}: drive {len(fixed)} of {len(loaded)} scored (fixed noise)',
                  file=sys.stderr, flush=True)
            json.dump(fixed, open(cache, 'w'))
        for drive, items, more in zip(loaded, cached, fixed):
            for item, extra in zip(items, more):
                if 'W' in extra:
                    item['F'] = extra['W']
            drive['scores'] = items
            drives.append(drive)
        if args.control:
            cache = path + '.control.json'
            switches = [d for d in loaded if d['type'] == 'switch' and not d.get('seamless')]
            controls = json.load(open(cache)) if os.path.exists(cache) else []
            for drive in switches[len(controls):]:
                controls.append(control_scores(drive, settings, 5000 + drive['index']))
                print(f'{path}: control {len(controls)} of {len(switches)} scored',
                      file=sys.stderr, flush=True)
                json.dump(controls, open(cache, 'w'))
            for drive, items in zip(switches, controls):
                control = dict(drive, scores=items, type='control')
                drives.append(control)
    report(drives)


def _fresh(drive):
    """Return per window whether it overlaps none of the pool's windows (the profile's).

    A window pooled shows as the profile's window count growing at the next entry.
    """
    entries = drive['windows']
    pooled_end = -math.inf
    out = []
    for k, entry in enumerate(entries):
        out.append(entry['start'] > pooled_end)
        count = (entry['profile'] or {}).get('windows', 0)
        following = entries[k + 1]['profile'] if k + 1 < len(entries) else None
        if following is None:
            pooled_end = -math.inf
        elif following['windows'] > count:
            pooled_end = entry['end']
    return out


def _series(drive, kind, tail, fresh_only=False, **options):
    """Return [(end, statistic, dof, null)] of a drive's windows."""
    switch = drive.get('switch_t', math.inf)
    out = []
    fresh = _fresh(drive)
    for entry, item, new in zip(drive['windows'], drive['scores'], fresh):
        if fresh_only and not new:
            out.append((entry['end'], math.nan, 0, entry['end'] < switch))
            continue
        if kind == 'LR':
            statistic, dof = _lr(item, 'P', entry), 6
        else:
            statistic, dof = _statistic(item, kind, tail, **options)
        out.append((entry['end'], statistic, dof, entry['end'] < switch))
    return out


def _rule(series, alpha, consecutive, strong=1e-8, switch=math.inf):
    """Return (false changes before the switch, delay after it or None) of a rule."""
    import scipy.stats
    run, false, delay = 0, 0, None
    for end, statistic, dof, _ in series:
        if dof == 0 or not math.isfinite(statistic):
            continue
        p = float(scipy.stats.chi2.sf(statistic, dof))
        if p < alpha:
            run += 1
            if run >= consecutive or p < strong:
                run = 0
                if end < switch:
                    false += 1
                elif delay is None:
                    delay = round(end - switch)
        else:
            run = 0
    return false, delay


def report(drives):
    """Print the null quantiles and the rules' detections (bench/README.md)."""
    import scipy.stats
    real = [d for d in drives if d['type'] != 'control']
    controls = [d for d in drives if d['type'] == 'control']
    minutes = sum((d['windows'][-1]['end'] if d['type'] == 'one' else d['switch_t']) / 60
                  for d in real)
    variants = [('F', None, {}), ('F', 20.0, {}), ('F', 15.0, {}),
                ('F', 20.0, {'dof_all': True}),
                ('P', None, {}), ('P', 20.0, {}),
                ('P', None, {'floor': False}), ('P', 20.0, {'floor': False}),
                ('W', None, {}), ('W', 20.0, {}), ('W', 15.0, {}),
                ('P', 20.0, {'use_pool': False}), ('P', 20.0, {'dof_all': True}),
                ('W', 20.0, {'dof_all': True})]
    print(f'{len(real)} drives, {minutes:.0f} min of one driver; {len(controls)} seam controls')
    print('\nnull (one driver): p = chi2.sf(statistic, dof) -- uniform if chi-square')
    print('| variant | tests | mean dof | median p | P(p<1e-2) | P(p<1e-3) | P(p<1e-5) | '
          'P(p<1e-8) | median stat/dof | controls after the seam: tests, P(p<1e-3) |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for kind, tail, options in variants + [('LR', None, {}), ('P', None, {'fresh_only': True}),
                                           ('W', 20.0, {'fresh_only': True})]:
        null = [(s, k) for d in real for _, s, k, n in _series(d, kind, tail, **options)
                if n and k > 0 and math.isfinite(s)]
        seam = [(s, k) for d in controls for _, s, k, n in _series(d, kind, tail, **options)
                if not n and k > 0 and math.isfinite(s)]
        p = np.array([scipy.stats.chi2.sf(s, k) for s, k in null])
        q = np.array([scipy.stats.chi2.sf(s, k) for s, k in seam]) if seam else np.zeros(0)
        label = f'{kind} tail {tail or 30:g} s {options or ""}'
        print(f'| {label} | {len(p)} | {np.mean([k for _, k in null]):.1f} | '
              f'{np.median(p):.2f} | {np.mean(p < 1e-2):.4f} | {np.mean(p < 1e-3):.4f} | '
              f'{np.mean(p < 1e-5):.4f} | {np.mean(p < 1e-8):.4f} | '
              f'{np.median([s / k for s, k in null]):.2f} | '
              f'{len(q)}, {np.mean(q < 1e-3) if len(q) else math.nan:.4f} |')
    print('\n| variant, rule | false changes | switch delays [s] | within 20 s | '
          'seam controls: false changes (delays) |')
    print('|---|---|---|---|---|')
    for kind, tail, options in variants:
        for alpha in (1e-3, 1e-4, 1e-5):
            for consecutive in (1, 2):
                false, delays, seams = 0, [], []
                for d in drives:
                    f, delay = _rule(_series(d, kind, tail, **options), alpha, consecutive,
                                     switch=d.get('switch_t', math.inf))
                    if d['type'] == 'control':
                        if delay is not None:
                            seams.append(delay)
                        continue
                    false += f
                    if d['type'] == 'switch':
                        delays.append(delay)
                within = sum(1 for x in delays if x is not None and x <= 20)
                print(f'| {kind} tail {tail or 30:g} {options or ""}, alpha {alpha:g}, '
                      f'{consecutive} | {false} | {", ".join(str(x) for x in delays)} | '
                      f'{within} of {len(delays)} | {len(seams)} ({", ".join(map(str, seams))}) |')


def _inflated(item, inflation, tail=20.0):
    """Return (statistic, dof) of a window's score at the windows' pool (noise: the pool's).

    ``delta' (c I^-1 + C_pool)^-1 delta`` over every quantity the pool informs, as
    :func:`steer_estimator.accumulate.score_statistic` with ``inflation = c``.
    """
    if 'F' not in item:
        return math.nan, 0
    score = item['F']['tails'][TAILS.index(tail)]
    if score is None:
        return math.nan, 0
    values = np.array(item['F']['values'])
    g, info = np.array(score['g']), np.array(score['I'])
    inverse = np.linalg.pinv(0.5 * (info + info.T), rcond=1e-10, hermitian=True)
    unit = np.array([v if n in LINEAR else 1.0 for n, v in zip(NAMES, values)])
    delta = unit * (inverse @ g)
    own = inverse * np.outer(unit, unit)
    pool = np.array(item['F']['pool']['C'])
    idx = np.flatnonzero((np.diag(pool) > 0) & np.isfinite(delta))
    if not idx.size:
        return math.nan, 0
    S = inflation * own[np.ix_(idx, idx)] + pool[np.ix_(idx, idx)]
    return float(delta[idx] @ np.linalg.solve(S, delta[idx])), int(idx.size)


def _calibration_drives(paths):
    """Return the drives of record/seamless files with their cached fixed-noise scores."""
    drives = []
    for path in paths:
        cache = path + '.fixed.json'
        if not os.path.exists(cache):
            raise SystemExit(f'{cache} missing: run `score_test.py replay {path}` first')
        for drive, items in zip(_load(path), json.load(open(cache))):
            for item in items:
                if 'W' in item:
                    item['F'] = item.pop('W')
            drive['scores'] = items
            drives.append(drive)
    return drives


def _null_tests(drives, inflation, low_s=60.0, high_s=math.inf):
    """Return the p-values of one driver's windows whose pool held [low_s, high_s) seconds."""
    import scipy.stats
    out = []
    for drive in drives:
        switch = drive.get('switch_t', math.inf)
        for entry, item in zip(drive['windows'], drive['scores']):
            pool = entry.get('wpool')
            held = 0.0 if pool is None else 30.0 * pool['windows']
            if entry['end'] >= switch or not 0.99 * low_s <= held < 0.99 * high_s:
                continue
            statistic, dof = _inflated(item, inflation)
            if dof:
                out.append(float(scipy.stats.chi2.sf(statistic, dof)))
    return np.array(out)


def _hybrid_rule(drive, inflation, alpha, consecutive, young_s, strong=1e-8):
    """Return (false changes before the switch, delay after it or None) of a score rule.

    While the pool holds less than ``young_s`` of windows the committed window rule's
    own test (the drive's recorded rows: exceeded or not, two in a row) decides, as
    ``AccumulatorConfig.score_min_pool_s`` does online; from then on the score.
    """
    import scipy.stats
    switch = drive.get('switch_t', math.inf)
    rows = [x for x in drive['rows'] if x['kind'] == 'accumulated']
    run, false, delay = 0, 0, None
    for k, (entry, item) in enumerate(zip(drive['windows'], drive['scores'])):
        pool = entry.get('wpool')
        held = 0.0 if pool is None else 30.0 * pool['windows']
        if held < 0.99 * young_s:
            row = rows[k] if k < len(rows) else None
            if row is None or not (math.isfinite(row['statistic'])
                                   and math.isfinite(row['threshold'])):
                continue
            exceeded, need, at_once = row['statistic'] > row['threshold'], 2, False
        else:
            statistic, dof = _inflated(item, inflation)
            if not dof:
                continue
            p = float(scipy.stats.chi2.sf(statistic, dof))
            exceeded, need, at_once = p < alpha, consecutive, p < strong
        if not exceeded:
            run = 0
            continue
        run += 1
        if run >= need or at_once:
            run = 0
            if entry['end'] < switch:
                false += 1
            elif delay is None:
                delay = round(entry['end'] - switch)
    return false, delay


def calibrate_main(args):
    """Print the inflated statistic's null, the calibrating ``c`` and the rules replayed."""
    import scipy.optimize
    nulls = _calibration_drives(args.files)
    seams = _calibration_drives(args.seamless)
    minutes = sum((d['windows'][-1]['end'] if d['type'] == 'one' else d['switch_t']) / 60
                  for d in nulls + seams)
    c_half = scipy.optimize.brentq(
        lambda c: np.median(_null_tests(nulls + seams, c)) - 0.5, 1.0, 4.0)
    print(f'{len(nulls)} recorded drives, {len(seams)} seamless; {minutes:.0f} min of one '
          f'driver; c with median p 0.5 (pools >= 60 s): {c_half:.3f}')
    print('\n| c | pool [s] | tests | median p | p < 1e-2 | p < 1e-3 | p < 1e-4 | smallest p |')
    print('|---|---|---|---|---|---|---|---|')
    for c in (1.0, 1.3, 1.5, 2.0):
        for low, high in ((60.0, math.inf), (60.0, 120.0), (120.0, 180.0), (180.0, 240.0),
                          (240.0, math.inf)):
            p = _null_tests(nulls + seams, c, low, high)
            if not p.size:
                continue
            print(f'| {c:g} | {low:.0f}-{high:.0f} | {p.size} | {np.median(p):.2f} | '
                  f'{np.mean(p < 1e-2):.3f} | {np.mean(p < 1e-3):.4f} | {int(np.sum(p < 1e-4))} | '
                  f'{p.min():.1e} |')
    print('\n| c | alpha | in a row | score_min_pool_s | false changes | seamless delays [s] '
          '| within 20 s |')
    print('|---|---|---|---|---|---|---|')
    for c in (1.0, 1.5, 2.0):
        for alpha in (1e-5, 1e-4, 1e-3):
            for consecutive in (1, 2):
                for young in (0.0, 60.0):
                    false, delays = 0, []
                    for drive in nulls + seams:
                        f, delay = _hybrid_rule(drive, c, alpha, consecutive, young)
                        false += f
                        if drive in seams:
                            delays.append(delay)
                    within = sum(1 for x in delays if x is not None and x <= 20)
                    print(f'| {c:g} | {alpha:g} | {consecutive} | {young:g} | {false} | '
                          f'{", ".join(str(x) for x in delays)} | {within} of {len(delays)} |')


if __name__ == '__main__':
    main()
