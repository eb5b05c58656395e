"""steer-fit: a good run writes the documented JSON; bad input exits 2 with one line."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from steer_model.datasets import thesis_step1_data
from steer_model.io import SignalTable, write_signal_csv

from steer_estimator.cli import load_input, main, parse_truth

# the thesis's identification-structure data: the thesis's method
FAST = ['--method', 'thesis', '--population', '30', '--generations', '6', '--repetitions', '2',
        '--no-progress']
CLOSED = ['--population', '30', '--generations', '4', '--repetitions', '1', '--no-progress']


@pytest.fixture(scope='module')
def window():
    return thesis_step1_data(duration=20.0)


@pytest.fixture(scope='module')
def good_csv(tmp_path_factory, window):
    path = tmp_path_factory.mktemp('fit') / 'step1.csv'
    write_signal_csv(path, window)
    return str(path)


@pytest.fixture(scope='module')
def drive_csv(tmp_path_factory):
    """Write a closed-loop drive with remnant (20 % of the torque variance) and wind."""
    from steer_model.datasets import remnant_drive
    run, _ = remnant_drive('smooth', 0.2, 1200.0, duration=40.0, seed=4)
    path = tmp_path_factory.mktemp('drive') / 'drive.csv'
    write_signal_csv(path, run)
    return str(path)


def _write_rows(path, header, rows):
    with open(path, 'w') as handle:
        handle.write(header + '\n')
        for row in rows:
            handle.write(','.join(f'{v:.10g}' for v in row) + '\n')
    return str(path)


def test_good_run_writes_json_and_plots(good_csv, tmp_path, capsys):
    out = tmp_path / 'result.json'
    png = tmp_path / 'fit.png'
    rc = main([good_csv, *FAST, '--truth', 'table-2-2', '--json', str(out), '--plot', str(png)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert 'best repetition' in captured.out and 'G*K_p' in captured.out
    document = json.loads(out.read_text())
    for key in ('model', 'output', 'parameters', 'std', 'vaf', 'repetitions',
                'identifiability', 'euclidean_distance', 'combinations', 'covariance',
                'excitation', 'settings', 'wall_time'):
        assert key in document, key
    assert document['model'] == 'full' and document['output'] == 'both'
    assert set(document['parameters']) == {'K_p', 'K_c', 'T_I', 'T_L', 'tau_p', 'K_r', 'K_t'}
    assert set(document['vaf']) == {'torque', 'wheel_angle'}
    # The full model's unresolvable direction: no standard error for K_p, K_c, K_r.
    assert document['std']['K_p'] is None and document['std']['K_r'] is None
    assert isinstance(document['std']['T_I'], float)
    assert len(document['repetitions']) == 2
    for repetition in document['repetitions']:
        assert set(repetition['parameters']) == set(document['parameters'])
        assert set(repetition['vaf']) == {'torque', 'wheel_angle'}
    assert document['identifiability']['rank'] <= 6
    assert {'K_p', 'K_c', 'K_r'} <= set(document['identifiability']['unidentifiable'])
    assert png.stat().st_size > 1000
    assert (tmp_path / 'fit_parameters.png').stat().st_size > 1000
    assert not [p for p in os.listdir(tmp_path) if '.tmp' in p]


def test_non_uniform_time_is_resampled_with_a_note(window, tmp_path, capsys):
    t = window.t.copy()
    t[1::2] += 0.002
    path = tmp_path / 'jitter.csv'
    write_signal_csv(path, SignalTable(t, window.curvature, window.lateral_error,
                                       window.torque, window.wheel_angle))
    rc = main([str(path), *FAST, '--model', 'simplified', '--output', 'wheel_angle',
               '--initial-state', 'estimate'])
    captured = capsys.readouterr()
    assert rc == 0
    assert 'resampled' in captured.err


def _bad_inputs(tmp_path, window):
    n = len(window)
    rows = np.column_stack([window.t, window.curvature, window.lateral_error, window.torque,
                            window.wheel_angle])
    header = 't,curvature,lateral_error,torque,wheel_angle'
    nan_rows = rows.copy()
    nan_rows[5, 3] = np.nan
    back = rows.copy()
    back[50, 0] = back[49, 0]
    flat = rows.copy()
    flat[:, 1] = 1 / 300.0
    flat[:, 2] = 0.0
    cases = {
        'missing column': _write_rows(tmp_path / 'missing.csv', 't,curvature,torque,wheel_angle',
                                      rows[:, [0, 1, 3, 4]]),
        'nan': _write_rows(tmp_path / 'nan.csv', header, nan_rows),
        'too short': _write_rows(tmp_path / 'short.csv', header, rows[:150]),
        'time not increasing': _write_rows(tmp_path / 'back.csv', header, back),
        'not exciting': _write_rows(tmp_path / 'flat.csv', header, flat),
        'no such file': str(tmp_path / 'absent.csv'),
        'unsupported format': _write_rows(tmp_path / 'data.txt', header, rows[:n]),
    }
    return cases


@pytest.mark.parametrize('case', ['missing column', 'nan', 'too short', 'time not increasing',
                                  'not exciting', 'no such file', 'unsupported format'])
def test_bad_input_exits_2_with_one_line(case, window, tmp_path, capsys):
    path = _bad_inputs(tmp_path, window)[case]
    out = tmp_path / 'out.json'
    rc = main([path, *FAST, '--json', str(out)])
    captured = capsys.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith('steer-fit: error: ')
    assert not out.exists()


def test_a_four_minute_window_of_the_thesis_signals_is_fitted(tmp_path, capsys, monkeypatch):
    # issue 18: steer-fit exited 2 with 'Array must not contain infs or NaNs' on every
    # window longer than about 230 s of the thesis car with the lateral error alone
    from steer_model import observer as observer_module
    from steer_model.datasets import remnant_drive
    run, _ = remnant_drive('smooth', 0.1, 1200.0, duration=240.0, seed=3)
    path = tmp_path / 'four_minutes.csv'
    write_signal_csv(path, run)
    out = tmp_path / 'four_minutes.json'
    assert main([str(path), *CLOSED, '--json', str(out)]) == 0, capsys.readouterr().err
    document = json.loads(out.read_text())
    assert document['sensors'] == ['lateral_error']
    assert all(np.isfinite(v) for v in document['parameters'].values())
    # an observer that breaks down is one line and exit code 2, saying what broke
    monkeypatch.setattr(observer_module, 'YAW_RATE_FLOOR', 0.0)
    capsys.readouterr()
    assert main([str(path), *CLOSED]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "observer's smoother did not give finite states" in lines[0]


def test_closed_loop_method_is_the_default_and_says_what_it_did(drive_csv, tmp_path, capsys):
    out = tmp_path / 'drive.json'
    png = tmp_path / 'drive.png'
    rc = main([drive_csv, *CLOSED, '--truth', 'smooth', '--json', str(out), '--plot', str(png)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert 'method closed-loop' in captured.out and 'noise model AR(16)' in captured.out
    assert 'closed loop:' in captured.out
    document = json.loads(out.read_text())
    assert document['method'] == 'closed-loop'
    assert document['settings']['method'] == 'closed-loop'
    assert set(document['vaf_closed_loop']) == {'torque', 'wheel_angle', 'lateral_error'}
    assert document['vaf']['wheel_angle'] is None and 60 < document['vaf']['torque'] < 95
    assert document['noise_model']['order'] == 16
    assert len(document['noise_model']['coefficients']) == 16
    for key in ('q_statistic', 'p_value', 'std_inflation', 'max_abs_autocorrelation'):
        assert key in document['whiteness'], key
    assert document['std_inflation'] >= 1.0
    assert {'K_p', 'K_c', 'K_r'} <= set(document['unidentifiable'])
    # every identifiable combination with a standard error that holds the truth
    for combination in document['combinations']:
        assert combination['std'] > 0
        error = document['combination_relative_error'][combination['name']]
        assert abs(error * combination['value'] / (1 + error)) < 3 * combination['std'], (
            combination, error)
    assert png.stat().st_size > 1000
    assert 'basin check: the fit kept its basin' in captured.out
    assert document['basin_check']['replaced'] is False
    assert document['basin_check']['members'] > 1
    # the profile likelihood's set on the basin check's grid, and what it widened
    profile = document['basin_check']['profile']
    assert 1 <= profile['plausible'] <= profile['members'] == document['basin_check']['members']
    assert profile['threshold'] == pytest.approx(3.84, abs=0.01)
    low, high = profile['ranges']['G*K_p']
    value = next(c['value'] for c in document['combinations'] if c['name'] == 'G*K_p')
    assert low <= value <= high
    assert f'profile likelihood: {profile["plausible"]} of {profile["members"]} grid points' \
        in captured.out


def test_the_basin_check_says_when_it_replaced_the_fit(tmp_path, capsys):
    # a remnant low-passed at 0.5 Hz: the first fit ends at tau_p -> 0, the check finds
    # the driver's basin (test_closed_loop.py has the numbers)
    from steer_model.datasets import remnant_drive
    run, _ = remnant_drive('stiff', 0.2, 0.0, duration=60.0, seed=3, remnant_bandwidth=0.5)
    path = tmp_path / 'slow.csv'
    write_signal_csv(path, run)
    out = tmp_path / 'slow.json'
    assert main([str(path), '--no-progress', '--repetitions', '1', '--seed', '3',
                 '--json', str(out)]) == 0
    captured = capsys.readouterr()
    assert 'basin check: a lower joint criterion in another basin replaced the first fit' \
        in captured.out
    document = json.loads(out.read_text())
    basin = document['basin_check']
    assert basin['replaced'] is True and basin['refined']
    assert min(r['cost'] for r in basin['refined']) < basin['fit_cost']
    assert document['parameters']['tau_p'] > 0.045


def test_closed_loop_method_refuses_to_fit_the_wheel_angle(drive_csv, capsys):
    assert main([drive_csv, *CLOSED, '--output', 'wheel_angle']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "method 'thesis'" in err[0]


@pytest.mark.parametrize('arguments', [
    ['--method', 'magic'],
    ['--model', 'tiny'],
    ['--output', 'speed'],
    ['--initial-state', 'guess'],
    ['--truth', 'K_p=abc'],
    ['--truth', 'no-such-set'],
    ['--truth', 'K_p=0.1,K_c=7'],
    ['--truth', 'salvucci-gray'],
    ['--repetitions', '0'],
    ['--population', 'many'],
    ['--sensor-noise', 'yaw_rate=0'],
    ['--sensor-noise', 'radar=1'],
    ['--sensor-noise', 'lateral_error'],
    ['--yaw-moment-std', '-5'],
    ['--vehicle', 'no-such-car'],
])
def test_bad_arguments_exit_2_with_one_line(arguments, good_csv, tmp_path, capsys):
    out = tmp_path / 'out.json'
    rc = main([good_csv, *FAST, *arguments, '--json', str(out)])
    captured = capsys.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert 'error' in lines[0]
    assert not out.exists()


def test_console_entry_point_prints_no_traceback(tmp_path, window):
    rows = np.column_stack([window.t, window.curvature, window.lateral_error, window.torque,
                            window.wheel_angle])[:100]
    path = _write_rows(tmp_path / 'short.csv', 't,curvature,lateral_error,torque,wheel_angle',
                       rows)
    completed = subprocess.run([sys.executable, '-m', 'steer_estimator.cli', path],
                               capture_output=True, text=True, timeout=120)
    assert completed.returncode == 2
    assert 'Traceback' not in completed.stderr
    assert len(completed.stderr.strip().splitlines()) == 1


def test_truth_sets_and_loader_dispatch(good_csv):
    assert parse_truth('set-1', 'simplified')['K_c'] == 7.78
    full = parse_truth('table-3-3-set-1', 'full')
    assert full['K_r'] == 2.46 and full['K_t'] == 6.15
    assert parse_truth('table-2-2', 'simplified') == {
        'K_p': 0.11, 'K_c': 7.78, 'T_I': 2.96, 'T_L': 1.53, 'tau_p': 0.001}
    assert len(load_input(good_csv)) == 2000


def test_sensor_noise_from_a_file_or_pairs_reaches_the_observer(drive_csv, tmp_path, capsys):
    noise_file = tmp_path / 'sensors.yaml'
    noise_file.write_text('lateral_error: 0.004\nyaw_rate: 0.001\n')
    for given, expected in ((str(noise_file), {'lateral_error_std': 0.004,
                                               'yaw_rate_std': 0.001}),
                            ('heading_error=0.003', {'heading_error_std': 0.003})):
        out = tmp_path / 'fit.json'
        assert main([drive_csv, *FAST, '--sensor-noise', given, '--yaw-moment-std', '0',
                     '--json', str(out)]) == 0, capsys.readouterr().err
        observer = json.loads(out.read_text())['settings']['observer']
        for name, value in expected.items():
            assert observer[name] == value
