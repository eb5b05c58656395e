"""steer-fleet: rows per drive from the steer-fit document, resume, errors, a killed worker."""

import contextlib
import dataclasses
import datetime
import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from steer_model.datasets import closed_loop_run
from steer_model.io import SignalTable, write_signal_csv

from steer_estimator.cli import main as steer_fit_main

from steer_fleet import fleet
from steer_fleet.fleet_cli import main

BIN = os.path.dirname(sys.executable)
GA = ['--population', '40', '--generations', '8']
FAST = GA + ['--no-progress', '--dashboard-address', 'none']


def _drive(path, driver='smooth', seed=0, duration=12.0, remnant=0.01):
    write_signal_csv(path, closed_loop_run(driver, 'curvy-road', duration, 0.01, seed, remnant))
    return str(path)


def _broken(path):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text('t,curvature\n0,0.001\n0.01,0.001\n')
    return str(path)


@pytest.fixture()
def fleet_dir(tmp_path):
    root = tmp_path / 'fleet'
    for driver in ('smooth', 'tight'):
        for k in range(2):
            _drive(root / driver / f'drive_{k}.csv', driver, k)
    _broken(root / 'tight' / 'broken.csv')
    return root


def _rows(path):
    return {(r['input'], r['window_index']): r for r in pq.read_table(path).to_pylist()}


# ---------------------------------------------------------------------------- pure functions

def test_discover_inputs_finds_files_and_bags_and_skips_hidden(tmp_path):
    (tmp_path / 'a' / 'bag1').mkdir(parents=True)
    (tmp_path / 'a' / 'bag1' / 'metadata.yaml').write_text('x')
    (tmp_path / 'a' / 'bag1' / 'bag1.mcap').write_bytes(b'1')
    (tmp_path / 'a' / 'sub').mkdir()
    (tmp_path / 'a' / 'sub' / 'y.MCAP').write_bytes(b'2')
    (tmp_path / 'a' / 'x.csv').write_text('t\n')
    (tmp_path / 'a' / '.x.csv.tmp1.csv').write_text('t\n')
    (tmp_path / 'a' / 'notes.txt').write_text('n')
    (tmp_path / 'a' / '.hidden').mkdir()
    (tmp_path / 'a' / '.hidden' / 'z.csv').write_text('t\n')
    explicit = tmp_path / 'z.txt'
    explicit.write_text('given explicitly: an input (its error becomes a row)')
    found = fleet.discover_inputs([tmp_path / 'a', explicit, tmp_path / 'a' / 'x.csv'])
    assert [(os.path.relpath(f.path, tmp_path), f.input_format) for f in found] == [
        ('a/bag1', 'bag'), ('a/sub/y.MCAP', 'mcap'), ('a/x.csv', 'csv'), ('z.txt', 'txt')]
    with pytest.raises(ValueError, match='no such file'):
        fleet.discover_inputs([tmp_path / 'missing'])


def test_content_hash_follows_the_bytes(tmp_path):
    bag = tmp_path / 'bag'
    bag.mkdir()
    (bag / 'metadata.yaml').write_text('meta')
    (bag / 'bag.mcap').write_bytes(b'abc')
    csv = tmp_path / 'x.csv'
    csv.write_bytes(b't\n1\n')
    assert fleet.content_hash(csv) == hashlib.sha256(b't\n1\n').hexdigest()
    before = fleet.content_hash(bag)
    assert fleet.content_hash(bag) == before
    (bag / 'bag.mcap').write_bytes(b'abd')
    assert fleet.content_hash(bag) != before
    assert fleet.config_hash({'a': 1, 'b': 2}) == fleet.config_hash({'b': 2, 'a': 1})
    assert fleet.config_hash({'a': 1}) != fleet.config_hash({'a': 2})


def test_window_bounds():
    assert fleet.window_bounds(3000, 0.01, 12.0, 8.0) == [(0, 1200), (800, 2000),
                                                          (1600, 2800)]
    assert fleet.window_bounds(3000, 0.01, 10.0) == [(0, 1000), (1000, 2000), (2000, 3000)]
    assert fleet.window_bounds(999, 0.01, 10.0) == []


def _document(**extra):
    document = {
        'model': 'full', 'output': 'both', 'fit_kind': 'global', 'cost': 0.01, 'stable': True,
        'parameters': {'K_p': 0.2, 'K_c': 1.7, 'T_I': 0.6, 'T_L': 2.2, 'tau_p': 0.07,
                       'K_r': 11.5, 'K_t': 12.0},
        'std': {'K_p': None, 'K_c': None, 'T_I': 0.01, 'T_L': 0.02, 'tau_p': 0.001,
                'K_r': None, 'K_t': 0.1},
        'combinations': [{'name': 'G*K_p', 'value': 57.0, 'std': 0.5},
                         {'name': 'G*K_c', 'value': 510.0, 'std': 4.0},
                         {'name': 'K_t', 'value': 12.0, 'std': 0.1}],
        'unidentifiable': ['K_p', 'K_c', 'K_r'], 'weak': [],
        'vaf': {'torque': 99.5, 'wheel_angle': 99.8},
        'residual_whiteness': {'torque': {'std_inflation': 3.0, 'effective_samples': 50.0,
                                          'correlation_samples': 20.0}},
        'excitation': {'ok': True, 'ranks': {'curvature': 8}},
        'covariance': [[1.0]], 'settings': {'initial_state': 'zero'},
        'repetitions': [{}, {}], 'n_samples': 1200, 'seed': 0, 'wall_time': 1.5,
        'input': '/x.csv'}
    document.update(extra)
    return document


def test_flatten_document_takes_known_and_new_keys_generically():
    row = fleet.flatten_document(_document(
        method='closed-loop', whiteness_ok=False,
        vaf_closed_loop={'torque': 91.0, 'wheel_angle': 95.0, 'lateral_error': 88.0}))
    assert row['K_p'] == 0.2 and row['K_p_std'] is None and row['T_I_std'] == 0.01
    assert row['G*K_p'] == 57.0 and row['G*K_c_std'] == 4.0 and row['K_t'] == 12.0
    assert row['vaf_torque'] == 99.5 and row['vaf_closed_loop_lateral_error'] == 88.0
    assert row['residual_whiteness_torque_std_inflation'] == 3.0
    assert row['method'] == 'closed-loop' and row['whiteness_ok'] is False
    assert row['unidentifiable'] == 'K_p,K_c,K_r' and row['excitation_ok'] is True
    assert row['initial_state_mode'] == 'zero' and row['repetitions'] == 2
    assert 'covariance' not in row and 'settings' not in row and 'input' not in row
    table = fleet.rows_to_table([row])
    assert table.schema.names[:len(fleet.TABLE_SCHEMA)] == fleet.TABLE_SCHEMA.names
    assert table.column('vaf_closed_loop_torque').to_pylist() == [91.0]
    assert table.column('whiteness_ok').to_pylist() == [False]      # a new key: a new column


def test_tables_of_different_versions_and_error_rows_concatenate(tmp_path):
    new = fleet.rows_to_table([dict(fleet.flatten_document(_document(method='thesis')),
                                    input='/b.csv', window_index=0, extra_count=3)])
    # An "older" table: no method column, an extra column that later holds floats.
    old = fleet.rows_to_table([dict(fleet.flatten_document(_document()), input='/a.csv',
                                    window_index=0, extra_count=2.5)]).drop_columns(['method'])
    task = fleet.FitTask('/c.csv', 'csv', None, 'cfg', 'd', None, fleet.FitSettings())
    broken = fleet.rows_to_table([fleet.error_row(task, '/c.csv: broken')])
    merged = fleet.merge_tables(fleet.merge_tables(old, new), broken)
    assert merged.num_rows == 3
    assert merged.column('input').to_pylist() == ['/a.csv', '/b.csv', '/c.csv']
    # The error row carries the requested method (FitSettings' default).
    assert merged.column('method').to_pylist() == [None, 'thesis', 'closed-loop']
    assert merged.column('error').to_pylist() == [None, None, '/c.csv: broken']
    assert merged.column('extra_count').to_pylist() == [2.5, 3.0, None]
    out = tmp_path / 't.parquet'
    fleet.write_table(merged, out)
    assert pq.read_schema(out).field('G*K_p').type == pa.float64()
    assert fleet.read_table(out).equals(merged)
    replaced = fleet.merge_tables(merged, broken, replaced_inputs=['/a.csv', '/c.csv'])
    assert replaced.column('input').to_pylist() == ['/b.csv', '/c.csv']
    assert not [f for f in os.listdir(tmp_path) if f.startswith('.')]   # no temporary left


def test_driver_id_sources(tmp_path):
    from steer_common.bags import write_bag
    table = closed_loop_run('smooth', 'curvy-road', 6.0, 0.01, 0, 0.0)
    named = tmp_path / 'g' / 'bag_named'
    write_bag(named, table, custom_data={'steer.driver_id': 'alice'})
    spaced = tmp_path / 'g' / 'bag_spaced'
    write_bag(spaced, table, topics={name: f'/car_7/{topic}' for name, topic in (
        ('curvature', 'road/curvature'), ('lateral_error', 'vehicle/lateral_error'),
        ('torque', 'steering/torque'), ('wheel_angle', 'steering/wheel_angle'))})
    plain = tmp_path / 'g' / 'bag_plain'
    write_bag(plain, table)
    csv = _drive(tmp_path / 'bob' / 'drive_1.csv', duration=6.0)
    assert fleet.driver_id(named, 'topic') == ('alice', None)
    assert fleet.driver_id(spaced, 'topic') == ('car_7', None)
    driver, note = fleet.driver_id(plain, 'topic')
    assert driver == 'g' and 'no steer.driver_id' in note
    driver, note = fleet.driver_id(csv, 'topic')
    assert driver == 'bob' and 'csv file carries no topic metadata' in note
    assert fleet.driver_id(csv, 'stem') == ('drive_1', None)
    assert fleet.driver_id(named, 'stem') == ('bag_named', None)
    assert fleet.driver_id(csv, 'parent') == ('bob', None)
    assert fleet.recorded_at(named) == datetime.datetime(2016, 1, 1,
                                                         tzinfo=datetime.timezone.utc)
    assert fleet.recorded_at(csv) is None
    # the bag's info is read once for both (cached) and again when its files change
    write_bag(named, table, custom_data={'steer.driver_id': 'carol'}, start_time_ns=10**18,
              overwrite=True)
    assert fleet.driver_id(named, 'topic') == ('carol', None)
    assert fleet.recorded_at(named).year == 2001


def test_summary_medians_spread_drift_and_plot(tmp_path, capsys):
    rows = []
    for d, scale in (('driver_2', 1.0), ('driver_10', 2.0)):
        for k in range(5):
            trend = 1.0 + (0.1 * k if d == 'driver_2' else 0.0)
            rows.append({'input': f'/f/{d}/drive_{k}.csv', 'window_index': 0, 'driver_id': d,
                         'G*K_p': 50.0 * scale * trend, 'G*K_c': 500.0 * scale,
                         'K_t': 10.0 * scale, 'T_I': 0.5, 'T_L': 2.0 + 0.01 * k})
    rows.append({'input': '/f/driver_10/broken.csv', 'window_index': 0,
                 'driver_id': 'driver_10', 'error': 'broken'})
    rows.append({'input': '/f/driver_2/refused.csv', 'window_index': 0, 'driver_id': 'driver_2',
                 'G*K_p': 1e6, 'G*K_c': 1e6, 'K_t': 1e6, 'T_I': 1e6, 'T_L': 1e6,
                 'refusal': 'the innovations are far from white'})
    out = tmp_path / 'p.parquet'
    fleet.write_table(fleet.rows_to_table(rows), out)
    quantities, summaries = fleet.summarize(fleet.read_table(out))
    assert quantities == fleet.IDENTIFIABLE_QUANTITIES
    assert [s.driver_id for s in summaries] == ['driver_2', 'driver_10']
    first, second = summaries
    assert (first.fits, first.errors, first.refused) == (5, 0, 1)    # refused: left out
    assert (second.fits, second.errors, second.refused) == (5, 1, 0)
    assert first.median['G*K_p'] == pytest.approx(60.0)
    assert first.drift['G*K_p'] == pytest.approx(100 * 5.0 / 60.0)   # 5 per drive, % of median
    assert second.drift['G*K_p'] == pytest.approx(0.0) and second.spread['K_t'] == 0.0
    assert second.median['K_t'] == pytest.approx(20.0)
    png = tmp_path / 'fleet.png'
    assert main(['--summary', str(out), '--plot', str(png)]) == 0
    printed = capsys.readouterr().out
    assert re.search(r'^driver_2 +5 +0 +1 ', printed, re.M)
    assert re.search(r'^driver_10 +5 +1 +0 ', printed, re.M)
    assert 'population: 2 driver(s), 10 fit(s), 1 error row(s), 1 refused fit(s)' in printed
    assert png.stat().st_size > 10000


def test_pooled_estimate_weights_by_the_errors_in_log_space():
    # equal relative errors: the geometric mean, the error shrinks by sqrt(n)
    value, error, birge, n = fleet.pooled_estimate([50.0, 60.0, 55.0], [5.0, 6.0, 5.5])
    assert n == 3 and value == pytest.approx((50.0 * 60.0 * 55.0) ** (1 / 3))
    logs = np.log([50.0, 60.0, 55.0])
    expected_birge = np.sqrt(np.sum((logs - logs.mean()) ** 2) / 0.01 / 2)
    assert birge == pytest.approx(expected_birge)
    assert error == pytest.approx(value * 0.1 / np.sqrt(3))      # R < 1: not scaled down
    # a precise drive dominates
    value, _, _, _ = fleet.pooled_estimate([50.0, 100.0], [0.5, 50.0])
    assert 50.0 < value < 50.1
    # drives that disagree beyond their errors: the error is scaled by R
    value, error, birge, n = fleet.pooled_estimate([10.0, 20.0, 10.0, 20.0], [0.1, 0.2] * 2)
    assert value == pytest.approx(np.sqrt(200.0))
    assert birge == pytest.approx(np.sqrt(4 * (np.log(2) / 2) ** 2 / 1e-4 / 3))   # about 40
    assert error / value == pytest.approx(0.01 / 2 * birge)
    # one drive: its own value and error, no ratio
    assert fleet.pooled_estimate([3.0], [0.3])[:2] == pytest.approx((3.0, 0.3))
    assert np.isnan(fleet.pooled_estimate([3.0], [0.3])[2])
    # a value at or below zero (a delay at 0): pooled as it is
    value, error, _, _ = fleet.pooled_estimate([0.0, 0.01], [0.01, 0.01])
    assert value == pytest.approx(0.005) and error == pytest.approx(0.01 / np.sqrt(2))
    # unusable fits are left out; none usable is nan
    assert fleet.pooled_estimate([5.0, np.nan, 7.0, 9.0], [0.5, 1.0, np.nan, 0.0])[3] == 1
    assert np.isnan(fleet.pooled_estimate([5.0], [np.nan])[0])
    assert fleet.pooled_estimate([], [])[3] == 0
    with pytest.raises(ValueError, match='differ in shape'):
        fleet.pooled_estimate([1.0, 2.0], [0.1])


def test_pooled_estimate_covers_the_truth_at_its_stated_error():
    rng = np.random.default_rng(3)
    truth, hits, trials = 40.0, 0, 2000
    for _ in range(trials):
        relative = rng.uniform(0.05, 0.2, size=5)           # drives of different quality
        values = truth * np.exp(relative * rng.standard_normal(5))
        value, error, _, _ = fleet.pooled_estimate(values, relative * values)
        hits += abs(value - truth) <= 1.96 * error
    # the Birge scaling only widens: at least the nominal 95 %, not much more
    assert 0.94 <= hits / trials <= 0.995


def test_summary_pools_each_driver_and_writes_a_drivers_table(tmp_path, capsys):
    rows = []
    for k, (value, std) in enumerate(((50.0, 5.0), (60.0, 6.0), (55.0, 5.5))):
        rows.append({'input': f'/f/anna/drive_{k}.csv', 'window_index': 0, 'driver_id': 'anna',
                     'G*K_p': value, 'G*K_p_std': std, 'G*K_c': 500.0, 'G*K_c_std': 50.0,
                     'K_t': 10.0, 'T_I': 0.5, 'T_I_std': 0.05, 'T_L': 2.0, 'T_L_std': 0.2})
    rows.append({'input': '/f/anna/refused.csv', 'window_index': 0, 'driver_id': 'anna',
                 'G*K_p': 1e6, 'G*K_p_std': 1.0, 'refusal': 'the innovations are far from white'})
    out, drivers = tmp_path / 'p.parquet', tmp_path / 'drivers.parquet'
    fleet.write_table(fleet.rows_to_table(rows), out)
    (summary,) = fleet.summarize(fleet.read_table(out))[1]
    expected = fleet.pooled_estimate([50.0, 60.0, 55.0], [5.0, 6.0, 5.5])
    assert summary.pooled['G*K_p'] == pytest.approx(expected[0])     # the refused fit is out
    assert summary.pooled_std['G*K_p'] == pytest.approx(expected[1])
    assert summary.pooled['G*K_c'] == pytest.approx(500.0)
    assert summary.pooled_std['G*K_c'] == pytest.approx(50.0 / np.sqrt(3))
    assert np.isnan(summary.pooled['K_t'])                          # no standard errors
    assert main(['--summary', str(out), '--drivers-out', str(drivers)]) == 0
    printed = capsys.readouterr().out
    assert 'pooled profile per driver' in printed
    assert re.search(r'^anna +3 +54\.8\d*±3\.2', printed, re.M), printed
    table = pq.read_table(drivers).to_pylist()
    assert len(table) == 1 and table[0]['driver_id'] == 'anna' and table[0]['fits'] == 3
    assert table[0]['refused'] == 1 and table[0]['K_t'] is None
    assert table[0]['G*K_p'] == pytest.approx(expected[0])
    assert table[0]['G*K_p_std'] == pytest.approx(expected[1])
    assert table[0]['G*K_p_consistency'] == pytest.approx(expected[2])
    assert table[0]['G*K_p_median'] == pytest.approx(55.0)
    assert table[0]['T_I_consistency'] == pytest.approx(0.0)


@pytest.mark.parametrize('argv, message', [
    ([], 'give INPUT'),
    (['{dir}'], '--out'),
    (['{dir}/nowhere', '--out', '{out}'], 'no such file'),
    (['{dir}', '--out', '{out}', '--hop-s', '5'], '--hop-s needs --window-s'),
    (['{dir}', '--out', '{out}', '--window-s', '2'], 'shorter than the engine'),
    (['{dir}', '--out', '{out}', '--workers', '0'], '--workers must be at least 1'),
    (['{dir}', '--out', '{out}', '--bogus'], 'unrecognized arguments'),
    (['{dir}', '--out', '{dir}/bad.parquet'], 'not a readable Parquet file'),
    (['{dir}/empty', '--out', '{out}'], 'no inputs'),
    (['{dir}', '--summary', '{out}'], '--summary takes no INPUT'),
    (['{dir}', '--out', '{out}', '--drivers-out', '{dir}/d.parquet'],
     '--drivers-out goes with --summary'),
    (['{dir}', '--out', '{out}', '--vehicle', 'no-such-car'], 'not a shipped vehicle'),
    (['{dir}', '--out', '{out}', '--yaw-moment-std', '-1'], 'must not be negative'),
    (['{dir}', '--out', '{out}', '--sensors', 'radar'], 'unknown sensor'),
    (['{dir}', '--out', '{out}', '--speed', '0'], '--speed must be a positive speed'),
])
def test_bad_usage_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    (tmp_path / 'empty').mkdir()
    (tmp_path / 'bad.parquet').write_text('not parquet')
    _drive(tmp_path / 'd' / 'x.csv', duration=6.0)
    argv = [a.format(dir=tmp_path, out=tmp_path / 'out.parquet') for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / 'out.parquet').exists()


# ---------------------------------------------------------------------------- with Dask

def test_fleet_rows_resume_and_refit_changed_inputs(fleet_dir, tmp_path, capsys):
    out = tmp_path / 'profiles.parquet'
    argv = [str(fleet_dir), '--out', str(out), '--workers', '2'] + FAST
    assert main(argv) == 1                                   # the broken input failed
    schema = pq.read_schema(out)
    assert schema.names[:len(fleet.TABLE_SCHEMA)] == fleet.TABLE_SCHEMA.names
    assert schema.field('fitted_at').type == pa.timestamp('us', tz='UTC')
    first = _rows(out)
    assert len(first) == 5
    broken = first[(str(fleet_dir / 'tight' / 'broken.csv'), 0)]
    assert 'missing column(s) lateral_error' in broken['error'] and broken['G*K_p'] is None
    fitted = [r for r in first.values() if r['error'] is None]
    assert len(fitted) == 4
    assert {r['driver_id'] for r in fitted} == {'smooth', 'tight'}
    for r in fitted:
        assert r['vaf_torque'] > 90 and r['G*K_p'] > 0 and r['K_t_std'] > 0
        assert r['model'] == 'full' and r['initial_state_mode'] == 'zero'
        assert r['method'] == fleet.FitSettings().method
        assert r['repetitions'] == 1 and r['worker'].startswith('tcp://')
    capsys.readouterr()

    # Same inputs again: nothing is fitted, every row stays as it was.
    assert main(argv) == 0
    assert 'nothing to fit' in capsys.readouterr().out
    assert _rows(out) == first

    # A new drive and a changed one: only those two are fitted.
    _drive(fleet_dir / 'smooth' / 'drive_2.csv', 'smooth', 7)
    changed = str(_drive(fleet_dir / 'tight' / 'drive_0.csv', 'tight', 11))
    assert main(argv) == 0
    third = _rows(out)
    assert len(third) == 6
    refitted = {k for k in third
                if k not in first or third[k]['fitted_at'] != first[k]['fitted_at']}
    assert refitted == {(str(fleet_dir / 'smooth' / 'drive_2.csv'), 0), (changed, 0)}
    assert third[(changed, 0)]['content_hash'] != first[(changed, 0)]['content_hash']
    assert third[(changed, 0)]['G*K_p'] != first[(changed, 0)]['G*K_p']

    # --refit errors tries the broken input again (and it fails again: exit 1).
    assert main(argv + ['--refit', 'errors']) == 1
    fourth = _rows(out)
    key = (str(fleet_dir / 'tight' / 'broken.csv'), 0)
    assert fourth[key]['fitted_at'] > third[key]['fitted_at']
    assert all(fourth[k]['fitted_at'] == third[k]['fitted_at'] for k in fourth if k != key)


@pytest.mark.parametrize('method', ['closed-loop', 'thesis'])
def test_row_holds_the_numbers_of_steer_fit_json(tmp_path, method):
    csv = _drive(tmp_path / 'd' / 'drive.csv', 'relaxed', 3)
    document_path = tmp_path / 'fit.json'
    assert steer_fit_main([csv, '--method', method, '--repetitions', '1', '--json',
                           str(document_path), '--no-progress'] + GA) == 0
    document = json.loads(document_path.read_text())
    out = tmp_path / 'p.parquet'
    assert main([csv, '--out', str(out), '--workers', '1', '--method', method] + FAST) == 0
    (row,) = pq.read_table(out).to_pylist()
    assert row['method'] == document['method'] == method
    for name, value in document['parameters'].items():
        assert row[name] == value and row[f'{name}_std'] == document['std'][name]
    for combination in document['combinations']:
        assert row[combination['name']] == combination['value']
    for key, value in document['vaf'].items():
        assert row[f'vaf_{key}'] == value
    for key, value in (document.get('vaf_closed_loop') or {}).items():
        assert row[f'vaf_closed_loop_{key}'] == value
    assert row['cost'] == document['cost'] and row['n_samples'] == document['n_samples']
    assert row['refusal'] == document.get('refusal')
    if method == 'closed-loop':
        assert row['whiteness_p_value'] == document['whiteness']['p_value']
        assert row['noise_model_order'] == document['noise_model']['order']
        # issue 18: the car, the speed, the sensors, what was determined, the input noise
        assert row['vehicle'] == document['vehicle'] == 'thesis-sedan'
        assert row['reference_speed'] == document['reference_speed']
        assert row['sensors'] == ','.join(document['sensors']) == 'lateral_error'
        assert row['determined'] == ','.join(
            n for n, ok in document['determined'].items() if ok)
        assert row['excluded_samples'] == document['excluded_samples'] == 0
        assert row['input_noise_wheel_angle'] == document['input_noise']['wheel_angle']


def test_a_bag_of_another_car_at_a_varying_speed_is_fitted_as_recorded(tmp_path):
    # no --vehicle: the bag records its car; the row says the car, the speeds, the sensors
    bag = os.path.join(os.path.dirname(__file__), '..', '..', '..', 'bags',
                       'compact_speed_sensors')
    out = tmp_path / 'p.parquet'
    assert main([bag, '--out', str(out), '--workers', '1'] + FAST) == 0
    (row,) = pq.read_table(out).to_pylist()
    assert row['error'] is None and row['vehicle'] == 'compact-hatchback'
    assert row['speed_min'] < 15.0 < 25.0 < row['speed_max']
    assert 'yaw_rate' in row['sensors'].split(',')
    assert row['input_noise_wheel_angle'] == pytest.approx(1e-3, rel=0.2)
    assert row['K_r'] > 0 and row['K_r_std'] is not None


def test_windows_are_rows_with_the_initial_state_estimated(tmp_path):
    long_drive = _drive(tmp_path / 'w' / 'long.csv', 'tight', 2, duration=30.0)
    short_drive = _drive(tmp_path / 'w' / 'short.csv', 'tight', 3, duration=8.0)
    out = tmp_path / 'w.parquet'
    assert main([str(tmp_path / 'w'), '--out', str(out), '--workers', '2', '--window-s', '12',
                 '--hop-s', '8'] + FAST) == 1                 # the short drive has no window
    rows = _rows(out)
    assert sorted(rows) == [(long_drive, 0), (long_drive, 1), (long_drive, 2),
                            (short_drive, 0)]
    assert [rows[(long_drive, i)]['window_start'] for i in range(3)] == [0.0, 8.0, 16.0]
    assert [rows[(long_drive, i)]['window_end'] for i in range(3)] == pytest.approx(
        [11.99, 19.99, 27.99])
    for i in range(3):
        row = rows[(long_drive, i)]
        assert row['error'] is None and row['initial_state_mode'] == 'estimate'
        assert row['n_samples'] == 1200
    assert 'shorter than one window' in rows[(short_drive, 0)]['error']


def _wait_for(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f'timed out waiting for {what}')


def _scheduler_address(scheduler_file):
    """Return the address in a ``dask scheduler --scheduler-file`` (None until it is written)."""
    try:
        return json.loads(scheduler_file.read_text())['address']
    except (OSError, ValueError, KeyError):
        return None


@contextlib.contextmanager
def _dask_cluster(tmp_path, allowed_failures=None):
    """``dask scheduler`` and ``dask worker --nworkers 2`` from the venv; yields the address."""
    env = dict(os.environ)
    if allowed_failures is not None:
        env['DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES'] = str(allowed_failures)
    scheduler_file = tmp_path / 'scheduler.json'
    logs = open(tmp_path / 'dask.log', 'w')
    processes = [subprocess.Popen(
        [os.path.join(BIN, 'dask'), 'scheduler', '--host', '127.0.0.1', '--port', '0',
         '--dashboard-address', '127.0.0.1:0', '--scheduler-file', str(scheduler_file)],
        stdout=logs, stderr=subprocess.STDOUT, env=env)]
    try:
        # the file exists before the scheduler has finished writing it: wait for its JSON
        _wait_for(lambda: _scheduler_address(scheduler_file), 30, 'the scheduler file')
        address = _scheduler_address(scheduler_file)
        processes.append(subprocess.Popen(
            [os.path.join(BIN, 'dask'), 'worker', address, '--nthreads', '1', '--nworkers', '2',
             '--host', '127.0.0.1', '--no-dashboard'],
            stdout=logs, stderr=subprocess.STDOUT, env=env))
        yield address
    finally:
        for process in reversed(processes):
            process.terminate()
        for process in reversed(processes):
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
        logs.close()


def _fleet_with_a_kill(client, data, out, generations='30'):
    """Run steer-fleet against ``client``'s scheduler, SIGKILL a worker running a fit."""
    pids = client.run(os.getpid)
    fit = subprocess.Popen(
        [os.path.join(BIN, 'steer-fleet'), str(data), '--out', str(out), '--scheduler',
         client.scheduler.address, '--population', '40', '--generations', generations,
         '--no-progress'], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def busy_worker():
        for worker, keys in client.processing().items():
            if any(str(k).startswith('steer-fit-') for k in keys) and worker in pids:
                return worker
        return None

    victim = _wait_for(busy_worker, 60, 'a worker running a fit')
    killed_keys = {str(k) for k in client.processing()[victim]}
    os.kill(pids[victim], signal.SIGKILL)
    _, stderr = fit.communicate(timeout=120)
    return fit.returncode, stderr, victim, killed_keys


def _task_key(row):
    return 'steer-fit-' + fleet.FitTask(row['input'], '', row['content_hash'],
                                        row['config_hash'], '', None, fleet.FitSettings()).key


def test_killed_worker_is_retried_against_dask_scheduler_and_workers(tmp_path):
    """``dask scheduler`` + ``dask worker`` from the venv; one worker is SIGKILLed mid-fit."""
    from distributed import Client
    from steer_common.bags import write_bag
    data = tmp_path / 'fleet'
    inputs = [_drive(data / f'driver_{d}' / f'drive_{k}.csv', driver, 10 * d + k)
              for d, driver in enumerate(('smooth', 'tight', 'relaxed')) for k in range(2)]
    bag = data / 'driver_3' / 'drive_0'
    write_bag(bag, closed_loop_run('stiff', 'curvy-road', 12.0, 0.01, 5, 0.01))
    inputs.append(str(bag))
    inputs.append(_broken(data / 'driver_3' / 'broken.csv'))
    out = tmp_path / 'fleet.parquet'
    with _dask_cluster(tmp_path) as address, Client(address, timeout=30) as client:
        client.wait_for_workers(2, timeout=60)
        code, stderr, victim, killed_keys = _fleet_with_a_kill(client, data, out)
    assert code == 1, stderr                              # the broken input, nothing else
    rows = _rows(out)
    assert sorted(k[0] for k in rows) == sorted(inputs) and len(rows) == 8
    errors = {k[0]: r['error'] for k, r in rows.items() if r['error']}
    assert list(errors) == [inputs[-1]] and 'missing column' in errors[inputs[-1]]
    assert rows[(str(bag), 0)]['input_format'] == 'bag'
    assert rows[(str(bag), 0)]['driver_id'] == 'driver_3'
    # The fits the killed worker was running were run again on another worker.
    rerun = [r for r in rows.values() if _task_key(r) in killed_keys]
    assert rerun and all(r['worker'] != victim and r['error'] is None for r in rerun)
    assert 'Remove worker' in (tmp_path / 'dask.log').read_text()
    assert np.isfinite([r['G*K_p'] for r in rows.values() if not r['error']]).all()


def test_a_fit_that_kills_its_workers_too_often_is_an_error_row(tmp_path):
    """With ``allowed-failures`` 0 the first death gives KilledWorker: a row, not a stop."""
    from distributed import Client
    data = tmp_path / 'fleet'
    inputs = [_drive(data / 'driver_0' / f'drive_{k}.csv', 'tight', k) for k in range(4)]
    out = tmp_path / 'fleet.parquet'
    with _dask_cluster(tmp_path, allowed_failures=0) as address, \
            Client(address, timeout=30) as client:
        client.wait_for_workers(2, timeout=60)
        code, stderr, victim, killed_keys = _fleet_with_a_kill(client, data, out)
    rows = _rows(out)
    assert code == 1 and sorted(k[0] for k in rows) == sorted(inputs)
    killed = [r for r in rows.values() if _task_key(r) in killed_keys]
    assert killed and all('workers died while running this fit' in r['error']
                          and 'KilledWorker' in r['error'] for r in killed)
    # Other rows are fitted, or lost the same way (a task queued on the victim meanwhile).
    for row in rows.values():
        assert row['error'] is None or 'KilledWorker' in row['error'], row['error']
    assert sum(1 for r in rows.values() if r['error'] is None) >= 2


def test_pooled_profiles_of_remnant_laden_drives_against_a_dask_scheduler(tmp_path, capsys):
    """Issue 10's accuracy through ``dask scheduler`` + ``dask worker``, per driver.

    One 60 s drive at realistic remnant determines the gains to about 10 %
    (one sigma): no fit is within 15 % on every drive.  Five drives of one
    driver, pooled by ``--summary``, determine them to about 4.5 %: each
    driver's pooled profile within 15 % and within 3.5 of its stated errors.
    Measured margins (2026-12-20): ``smooth``'s gains come out 10-13 % low at
    -2.7 to -2.9 sigma (its drives are about 0.3 bounds low on average,
    ``bench/README.md`` efficiency.py, which pooling five drives makes about
    0.6 pooled sigma), ``tight`` within 8 % and 1 sigma.
    """
    from distributed import Client
    from steer_model.parameters import VehicleParameters, identifiable_combinations
    from steer_model.profiles import get_driver
    data = tmp_path / 'fleet'
    drivers = ('smooth', 'tight')
    for d, driver in enumerate(drivers):
        for k in range(5):
            write_signal_csv(data / driver / f'drive_{k}.csv',
                             closed_loop_run(driver, 'mixed-road', 60.0, 0.01, 100 * d + k, 0.2))
    out, table = tmp_path / 'fleet.parquet', tmp_path / 'drivers.parquet'
    with _dask_cluster(tmp_path) as address, Client(address, timeout=30) as client:
        client.wait_for_workers(2, timeout=60)
        # the drives' gusts act at the centre of gravity: no yaw moment to allow for
        assert main([str(data), '--out', str(out), '--scheduler', address, '--no-progress',
                     '--yaw-moment-std', '0']) == 0
    rows = _rows(out)
    assert len(rows) == 10 and all(r['error'] is None for r in rows.values())
    assert main(['--summary', str(out), '--drivers-out', str(table)]) == 0
    capsys.readouterr()
    pooled = {r['driver_id']: r for r in pq.read_table(table).to_pylist()}
    assert sorted(pooled) == sorted(drivers)
    for driver in drivers:
        values = get_driver(driver).values
        truth = dict(identifiable_combinations(values, VehicleParameters().V_x),
                     T_I=values['T_I'], T_L=values['T_L'])
        row = pooled[driver]
        assert row['fits'] >= 3, row
        for q in fleet.IDENTIFIABLE_QUANTITIES:
            error = row[q] / truth[q] - 1.0
            z = (row[q] - truth[q]) / row[f'{q}_std']
            assert abs(error) <= 0.15 and abs(z) <= 3.5, (driver, q, error, z)


def test_fleet_windows_of_an_input_longer_than_max_window_samples_are_fitted(tmp_path):
    # the limit applies to one fit, not to the input: steer-fleet --window-s cuts it
    from steer_estimator.estimation import FitSettings, MAX_WINDOW_SAMPLES, validate_window
    n = MAX_WINDOW_SAMPLES + 6000
    t = np.arange(n) * 0.01
    wave = np.sin(t)
    path = tmp_path / 'long.csv'
    write_signal_csv(path, SignalTable(t, 1e-3 * wave, 0.1 * wave, wave, 0.01 * wave))
    task = fleet.FitTask(str(path), 'csv', None, 'x', 'd', None, FitSettings(), 1,
                         window_s=600.0)
    loaded = fleet.load_prepared(task)
    assert loaded[2] is None and len(loaded[0]) == n
    windows = fleet.plan_windows(loaded, task)
    assert len(windows) == 6
    for start, stop, _, _ in windows:
        validate_window(loaded[0].slice(start, stop))
    whole = dataclasses.replace(task, window_s=None)
    assert fleet.fit_input(whole)[0]['error'].endswith(
        'one fit takes at most 360000 (memory grows with the window): fit it in windows '
        '(steer-fleet --window-s)')
