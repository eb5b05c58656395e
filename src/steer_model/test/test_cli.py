"""steer-simulate: good runs write the documented CSV, bad input exits 2 with one line."""

import dataclasses

import numpy as np
import pytest

from steer_model.cli import main
from steer_model.io import read_signal_csv, write_signal_csv
from steer_model.datasets import thesis_step1_data


def run(argv, capsys):
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_closed_loop_run_writes_csv_and_plot(tmp_path, capsys):
    out = tmp_path / 'run.csv'
    png = tmp_path / 'run.png'
    code, stdout, _ = run(['--structure', 'closed', '--scenario', 'curvy-road', '--driver',
                           'tight', '--duration', '5', '--dt', '0.01', '--seed', '1',
                           '--remnant', '0.1', '--csv', str(out), '--plot', str(png)], capsys)
    assert code == 0
    assert out.read_text().splitlines()[0] == 't,curvature,lateral_error,torque,wheel_angle'
    table = read_signal_csv(out)
    assert len(table) == 500 and table.t[1] == pytest.approx(0.01)
    assert np.std(table.torque) > 0
    assert png.stat().st_size > 10000
    assert 'lateral_error' in stdout


def test_ident_run_reproduces_the_thesis_data(tmp_path, capsys):
    data = thesis_step1_data(duration=5.0)
    inputs = tmp_path / 'in.csv'
    write_signal_csv(inputs, data)
    out = tmp_path / 'out.csv'
    code, _, _ = run(['--structure', 'ident', '--inputs', str(inputs), '--driver',
                      'K_p=0.11,K_c=7.78,T_I=2.96,T_L=1.53,tau_p=0.001,K_r=2.46,K_t=6.15',
                      '--csv', str(out)], capsys)
    assert code == 0
    result = read_signal_csv(out)
    np.testing.assert_allclose(result.torque, data.torque, atol=1e-8)
    np.testing.assert_allclose(result.wheel_angle, data.wheel_angle, atol=1e-8)


def _csv(tmp_path, text, name='in.csv'):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize('content, message', [
    ('t,curvature\n0,0\n0.01,0\n', 'missing column(s) lateral_error'),
    ('t,curvature,lateral_error\n0,0,0\n0.01,nan,0\n0.02,0,0\n', 'NaN'),
    ('t,curvature,lateral_error\n0,0,0\n0.02,0,0\n0.01,0,0\n', 'time does not increase'),
    ('t,curvature,lateral_error\n0,0,0\n0.01,abc,0\n', 'not a number'),
])
def test_bad_input_files_exit_2_with_one_line(tmp_path, capsys, content, message):
    out = tmp_path / 'out.csv'
    code, _, err = run(['--structure', 'ident', '--inputs', _csv(tmp_path, content),
                        '--driver', 'table-2-2', '--csv', str(out)], capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and message in err
    assert not out.exists()


@pytest.mark.parametrize('argv, message', [
    (['--driver', 'nobody'], 'unknown driver'),
    (['--scenario', 'moon'], 'unknown scenario'),
    (['--driver', 'table-2-2'], 'unstable'),
    (['--driver', 'K_p=1,K_c=2'], 'missing'),
    (['--dt', '-1'], '--dt'),
    (['--structure', 'ident'], '--inputs'),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys, argv, message):
    out = tmp_path / 'out.csv'
    code, _, err = run(argv + ['--csv', str(out), '--duration', '2'], capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and message in err
    assert not out.exists()


def test_missing_input_file(tmp_path, capsys):
    code, _, err = run(['--structure', 'ident', '--inputs', str(tmp_path / 'nope.csv'),
                        '--csv', str(tmp_path / 'o.csv')], capsys)
    assert code == 2 and 'no such file' in err


def test_help_lists_drivers_and_scenarios(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(['--help'])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    for name in ('smooth', 'tight', 'relaxed', 'stiff', 'salvucci-gray', 'table-2-2',
                 'table-3-3-set-5', 'curvy-road', 'mixed-road'):
        assert name in text


def write_road(path, t, curvature):
    path.write_text('t,curvature\n' + ''.join(f'{float(a)!r},{float(b)!r}\n'
                                              for a, b in zip(t, curvature)))


def test_a_recorded_road_gives_one_row_per_road_sample(tmp_path, capsys):
    from steer_model.datasets import closed_loop_run
    from steer_model.profiles import get_driver
    from steer_model.scenarios import make_scenario
    base = make_scenario('curvy-road').sample(12.0, 0.02, 5, 0.0)
    road = tmp_path / 'road.csv'
    write_road(road, base.t + 3.0, base.curvature)            # a road that starts at 3 s
    out = tmp_path / 'run.csv'
    code, _, err = run(['--structure', 'closed', '--road', str(road), '--driver', 'relaxed',
                        '--csv', str(out)], capsys)
    assert code == 0, err
    table = read_signal_csv(out)
    assert len(table) == base.t.size                           # one row per road sample
    np.testing.assert_allclose(table.t, base.t + 3.0, atol=1e-9)
    np.testing.assert_allclose(table.curvature, base.curvature)
    # the road alone (no wind, no remnant) driven by the same model
    signals = dataclasses.replace(base, lateral_force=np.zeros_like(base.t),
                                  remnant_torque=np.zeros_like(base.t))
    expected = closed_loop_run(get_driver('relaxed'), signals=signals, dt=0.02)
    np.testing.assert_allclose(table.wheel_angle, expected.wheel_angle, rtol=1e-6,
                               atol=1e-9)
    assert np.std(table.lateral_error) > 1e-3


def test_a_fitted_driver_file_drives_like_its_values(tmp_path, capsys):
    import json
    from steer_model.profiles import get_driver
    spec = get_driver('tight')
    fit = tmp_path / 'fit.json'
    fit.write_text(json.dumps({'method': 'closed-loop', 'model': spec.model,
                               'parameters': dict(spec.values), 'vaf': {'torque': 80.0}}))
    runs = {}
    for label, driver in (('file', str(fit)), ('name', 'tight')):
        out = tmp_path / f'{label}.csv'
        code, _, err = run(['--structure', 'closed', '--scenario', 'curvy-road', '--duration',
                            '8', '--driver', driver, '--csv', str(out)], capsys)
        assert code == 0, err
        runs[label] = read_signal_csv(out)
    np.testing.assert_array_equal(runs['file'].torque, runs['name'].torque)
    refused = tmp_path / 'refused.json'
    refused.write_text(json.dumps({'model': spec.model, 'parameters': dict(spec.values),
                                   'refusal': 'far from white'}))
    code, _, err = run(['--structure', 'closed', '--duration', '2', '--driver', str(refused),
                        '--csv', str(tmp_path / 'r.csv')], capsys)
    assert code == 0 and 'warning: the estimator refused this fit' in err
    failed = tmp_path / 'failed.json'
    failed.write_text(json.dumps({'input': 'x.csv', 'error': 'the window is too short'}))
    code, _, err = run(['--structure', 'closed', '--duration', '2', '--driver', str(failed),
                        '--csv', str(tmp_path / 'x.csv')], capsys)
    assert code == 2 and 'the fit failed' in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize('rows, message', [
    ([(0.0, 0.0), (0.01, 0.001), (0.03, 0.002), (0.04, 0.0)], 'not uniform'),
    ([(0.0, 0.0), (0.01, float('nan')), (0.02, 0.0)], 'curvature'),
    ([(0.0, 0.0), (0.01, 'bend'), (0.02, 0.0)], 'curvature'),
])
def test_a_bad_road_exits_2_with_one_line(tmp_path, capsys, rows, message):
    road = tmp_path / 'road.csv'
    road.write_text('t,curvature\n' + ''.join(f'{a},{b}\n' for a, b in rows))
    out = str(tmp_path / 'run.csv')
    code, _, err = run(['--structure', 'closed', '--road', str(road), '--csv', out], capsys)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    code, _, err = run(['--structure', 'ident', '--road', str(road), '--csv', out], capsys)
    assert code == 2 and '--road is for --structure closed' in err
