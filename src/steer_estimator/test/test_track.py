"""steer-track: the online core over a recorded drive, one row per hop and kind; bad input: 2."""

import math

import numpy as np
import pytest
from steer_model.datasets import remnant_drive
from steer_model.io import write_signal_csv

from steer_estimator.online import OnlineConfig, OnlineEstimator
from steer_estimator.track import COLUMNS, main, track

FAST = ['--window-s', '20', '--hop-s', '10', '--population', '20', '--generations', '3',
        '--no-progress']
FAST_CONFIG = dict(window_s=20.0, hop_s=10.0, population=20, generations=3)


@pytest.fixture(scope='module')
def drive():
    run, _ = remnant_drive('smooth', 0.15, duration=52.0, seed=5, sensors=True)
    return run


@pytest.fixture(scope='module')
def drive_csv(tmp_path_factory, drive):
    path = tmp_path_factory.mktemp('track') / 'drive.csv'
    write_signal_csv(path, drive)
    return str(path)


def _read_csv(path):
    import csv
    with open(path, newline='') as handle:
        reader = csv.DictReader(handle)
        columns = tuple(reader.fieldnames)
        rows = list(reader)

    def value(text):
        if text in ('True', 'False'):
            return text == 'True'
        try:
            return float(text) if text != '' else math.nan
        except ValueError:
            return text
    return columns, [{k: (v if k in ('input', 'kind', 'reason') else value(v))
                      for k, v in row.items()} for row in rows]


def test_csv_track_has_a_row_per_hop_and_kind(drive_csv, tmp_path, capsys):
    out, png = tmp_path / 'track.csv', tmp_path / 'track.png'
    rc = main([drive_csv, '--out', str(out), '--plot', str(png), *FAST])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert 'wrote' in err and png.stat().st_size > 10000
    columns, rows = _read_csv(out)
    assert columns == COLUMNS
    for name in ('G*K_p', 'G*K_p_std', 'T_I', 'T_I_std', 'K_t_std', 'tau_p'):
        assert name in columns
    # windows of 20 s every 10 s over 52 s: ends at 19.99, 29.99, 39.99, 49.99
    assert len(rows) == 8
    assert [r['kind'] for r in rows] == ['window', 'accumulated'] * 4
    ends = [r['t_end'] for r in rows]
    np.testing.assert_allclose(ends[::2], [19.99, 29.99, 39.99, 49.99], atol=1e-6)
    assert ends[::2] == ends[1::2]
    windows = [r for r in rows if r['kind'] == 'window']
    pooled = [r for r in rows if r['kind'] == 'accumulated']
    np.testing.assert_allclose([r['since_s'] for r in windows], 20.0)
    # the pool holds the non-overlapping windows: 20 s, 20 s, 40 s, 40 s of data
    published = [r for r in pooled if r['published']]
    counts = [r['windows'] for r in published]
    assert counts == sorted(counts)
    assert max(r['since_s'] for r in published) == pytest.approx(40.0 - 0.02, abs=0.02)
    assert not any(r['change'] for r in rows)
    # the first pooled profile is the first window's own fit
    if rows[1]['published'] and rows[1]['windows'] == 1:
        for name in ('G*K_p', 'T_I', 'T_L'):
            assert rows[1][name] == pytest.approx(rows[0][name], rel=1e-9)
    assert all(np.isfinite(r['G*K_p_std']) and r['G*K_p_std'] > 0 for r in published)
    assert rows[0]['input'].endswith('drive.csv')


def test_parquet_output(drive_csv, tmp_path):
    pq = pytest.importorskip('pyarrow.parquet')
    out = tmp_path / 'track.parquet'
    assert main([drive_csv, '--out', str(out), '--window-s', '25', '--hop-s', '25',
                 '--population', '20', '--generations', '3', '--no-progress',
                 '--change-test', 'score']) == 0
    table = pq.read_table(out)
    assert table.column_names == list(COLUMNS)
    assert table.num_rows == 4          # windows ending at 24.99, 49.99: two kinds each
    assert table.schema.field('published').type == 'bool'
    assert set(table.column('kind').to_pylist()) == {'window', 'accumulated'}
    assert not any(table.column('change').to_pylist())      # one driver: no change


@pytest.mark.parametrize('case', ['missing', 'columns', 'suffix', 'short', 'option', 'block',
                                  'test', 'alpha', 'young'])
def test_bad_input_exits_2_with_one_line(case, drive_csv, tmp_path, capsys):
    out = str(tmp_path / 'track.csv')
    path = drive_csv
    extra = []
    if case == 'missing':
        path = str(tmp_path / 'nothing.csv')
    elif case == 'columns':
        path = str(tmp_path / 'bad.csv')
        with open(path, 'w') as handle:
            handle.write('t,curvature\n0,0\n0.01,0\n')
    elif case == 'suffix':
        out = str(tmp_path / 'track.txt')
    elif case == 'short':
        extra = ['--window-s', '120']
    elif case == 'option':
        extra = ['--hop-s', '-1']
    elif case == 'block':
        extra = ['--block-s', '700']
    elif case == 'test':
        extra = ['--change-test', 'fit']
    elif case == 'alpha':
        extra = ['--score-alpha', '2']
    elif case == 'young':
        extra = ['--score-min-pool-s', '-1']
    rc = main([path, '--out', out, '--no-progress', *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.startswith('steer-track: error:') and '\n' not in err, err
    assert 'Traceback' not in err
    assert not (tmp_path / 'track.csv').exists()


def _concatenate(a, b):
    from steer_model.io import SignalTable
    dt = a.t[1] - a.t[0]
    both = {n: np.concatenate([getattr(a, n), getattr(b, n)])
            for n in ('curvature', 'lateral_error', 'torque', 'wheel_angle', 'speed',
                      'yaw_rate', 'heading_error', 'lateral_acceleration')}
    return SignalTable(np.concatenate([a.t, b.t + a.t[-1] + dt]), **both), a.t[-1] + dt


def test_a_driver_switch_is_detected_and_the_pool_restarts():
    """Drive smooth for 60 s, then tight: one change within 20 s; the new pool is tight's.

    What the node would publish says so: the status at the change, the window
    profile of the change hop (when accepted) and the first accumulated profile
    of the new driver's stint (``change``); the accumulated profiles are the
    only ones on ``on_profile``, a window's own fit only on ``on_window_profile``.
    """
    a, _ = remnant_drive('smooth', 0.15, duration=60.0, seed=6, sensors=True)
    b, _ = remnant_drive('tight', 0.15, duration=60.0, seed=7, sensors=True)
    drive, switch = _concatenate(a, b)
    profiles, window_profiles, states = [], [], []
    rows = track(drive, OnlineConfig(window_s=20.0, hop_s=5.0, population=20, generations=3),
                 listeners=dict(on_profile=profiles.append,
                                on_window_profile=window_profiles.append,
                                on_state=states.append))
    pooled = [r for r in rows if r['kind'] == 'accumulated']
    changes = [r['t_end'] for r in pooled if r['change']]
    assert len(changes) == 1 and 0 < changes[0] - switch <= 20.0, (changes, switch)
    before = [r for r in pooled if r['t_end'] < switch and r['published']]
    after = [r for r in pooled if r['t_end'] > changes[0] and r['published']]
    assert after and all(r['stint_start'] >= switch - 10.0 for r in after)
    assert after[-1]['since_s'] < drive.t[-1] - switch + 1e-6
    # the accumulated G*K_p: smooth's (56.9) before, tight's (30.7) after
    assert before[-1]['G*K_p'] > 45.0 and after[-1]['G*K_p'] < 40.0
    # the announcement: in the status at the change hop ...
    announced = [s.message for s in states if 'driver change detected at' in s.message]
    assert len(announced) == 1 and f'{changes[0]:.2f} s' in announced[0], announced
    # ... on the first accumulated profile of the new stint, not before, not after ...
    assert [p.kind for p in profiles] == ['accumulated'] * len(profiles)
    assert len(profiles) == len([r for r in pooled if r['published']])
    flagged = [p for p in profiles if p.change]
    first_after = next(p for p in profiles if p.stamp * 1e-9 > changes[0])
    assert flagged == [first_after]
    assert first_after.stint_start_ns * 1e-9 == pytest.approx(after[0]['stint_start'])
    assert first_after.stint_start_ns > profiles[0].stint_start_ns
    # ... and on the change hop's own window profile (when it was accepted)
    assert [p.kind for p in window_profiles] == ['window'] * len(window_profiles)
    accepted = [r['t_end'] for r in rows if r['kind'] == 'window' and r['published']]
    assert [p.stamp * 1e-9 for p in window_profiles] == pytest.approx(accepted)
    assert [p.stamp * 1e-9 for p in window_profiles if p.change] == pytest.approx(
        [t for t in accepted if t in changes])


def test_track_publishes_what_the_estimator_publishes(drive):
    """The same samples fed to an OnlineEstimator (as the node does): the same profiles."""
    config = OnlineConfig(accumulate=True, **FAST_CONFIG)
    rows = track(drive, config)
    published = []
    estimator = OnlineEstimator(config, on_profile=published.append, clock=lambda: 0.0)
    names = [n for n in ('curvature', 'lateral_error', 'torque', 'wheel_angle', 'speed',
                         'yaw_rate', 'heading_error', 'lateral_acceleration')]
    for k, t in enumerate(drive.t):
        for name in names:
            estimator.add_sample(name, int(round(t * 1e9)), getattr(drive, name)[k])
        estimator.run_due_fit()
    accumulated = [r for r in rows if r['kind'] == 'accumulated' and r['published']]
    assert accumulated and len(published) == len(accumulated)
    for record, row in zip(published, accumulated):
        assert record.kind == 'accumulated'
        assert record.window_end_ns * 1e-9 <= row['t_end'] + 1e-9
        values = dict(zip(record.combination_names, record.combination_values))
        for name in ('G*K_p', 'G*K_c', 'K_t'):
            assert values[name] == pytest.approx(row[name], rel=1e-12)
        assert record.since_s == pytest.approx(row['since_s'])
        assert not math.isnan(record.statistic) or record.windows_pooled == 1 or \
            math.isnan(row['statistic'])


def test_blocks_count_with_the_fit_of_all_their_data():
    """block_s: the pooled windows are refitted together; the profile is that fit's."""
    run, _ = remnant_drive('smooth', 0.15, duration=61.0, seed=5, sensors=True)
    calls = []

    def recording_fit(table, settings, **kwargs):
        from steer_estimator.estimation import fit
        result = fit(table, settings, **kwargs)
        calls.append((float(table.t[0]), float(table.t[-1]), result))
        return result

    rows = track(run, OnlineConfig(block_s=60.0, **FAST_CONFIG), fit_function=recording_fit)
    spans = [(round(a, 2), round(b, 2)) for a, b, _ in calls]
    # every hop's window, and after the second and third pooled windows their block
    assert (0.0, 39.99) in spans and (0.0, 59.99) in spans, spans
    assert spans.count((0.0, 59.99)) == 1
    block = next(r for a, b, r in calls if (round(a, 2), round(b, 2)) == (0.0, 59.99))
    last = [r for r in rows if r['kind'] == 'accumulated' and r['published']][-1]
    assert last['t_end'] == pytest.approx(59.99) and last['windows'] == 3
    assert last['since_s'] == pytest.approx(3 * 19.99)
    fitted = {c['name']: c['value'] for c in block.combinations}
    for name in ('G*K_p', 'G*K_c', 'K_t'):
        assert last[name] == pytest.approx(fitted[name], rel=1e-9)
    with pytest.raises(ValueError):
        OnlineConfig(block_s=601.0)
