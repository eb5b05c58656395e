"""Errors against each drive's own Cramér-Rao bound (``bench/efficiency.py``).

The bound is what makes "within 15 % on every drive" a question of
information rather than of method: these tests check that a case carries the
bound of its own drive, that the summary's efficiency statistics are what
they say, and that the bench script refuses bad usage with exit code 2.
"""

import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest
from steer_model.datasets import remnant_drive

from steer_experiments.accuracy import EFFICIENT_MEDIAN, QUANTITIES, AccuracyCase, \
    cramer_rao_bound, run_case, summarize

REPO = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location('efficiency', REPO / 'bench' / 'efficiency.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_case_with_bound_carries_the_bound_of_its_own_drive():
    case = AccuracyCase('smooth', 0.2, 0.0, 0, 'closed-loop', bound=True)
    row = run_case(case)
    plain = run_case(AccuracyCase('smooth', 0.2, 0.0, 0, 'closed-loop'))
    assert row['error'] is None and plain['error'] is None
    data, truth = remnant_drive('smooth', 0.2, 0.0, duration=60.0, seed=0)
    bound = cramer_rao_bound(data, truth)['joint']
    for name in QUANTITIES:
        q = row['quantities'][name]
        assert q['bound'] == pytest.approx(bound[name], rel=1e-9) and 0.0 < q['bound'] < 0.5
        assert q['error_over_bound'] == pytest.approx(np.log1p(q['error']) / q['bound'])
        assert 'bound' not in plain['quantities'][name]
        assert q['estimate'] == plain['quantities'][name]['estimate']   # the same fit
        # the fit states about what the drive allows (the bound at the truth, the
        # standard error at the estimate, perhaps widened: never far below the bound)
        assert 0.8 < q['std'] / abs(q['estimate']) / q['bound'] < 3.0


def test_a_bound_that_cannot_be_computed_leaves_the_fit(monkeypatch):
    from steer_experiments import accuracy

    def no_bound(*args, **kwargs):
        raise ValueError('the driver model is not finite at the true parameters')
    monkeypatch.setattr(accuracy, 'cramer_rao_bound', no_bound)
    row = run_case(AccuracyCase('tight', 0.2, 0.0, 1, 'closed-loop', duration=30.0, bound=True))
    assert row['error'] is None and 'not finite' in row['bound_error']
    assert all('bound' not in q and np.isfinite(q['estimate'])
               for q in row['quantities'].values())
    (entry,) = summarize([row])
    assert 'median_bound' not in entry['G*K_p']


def _row(errors, bound, refusal=None, std=0.1):
    quantities = {name: {'estimate': 1.0 + errors, 'truth': 1.0, 'error': errors,
                         'std': std * (1.0 + errors), 'z': None, 'covered': None,
                         'bound': bound, 'error_over_bound': float(np.log1p(errors)) / bound}
                  for name in QUANTITIES}
    return {'method': 'closed-loop', 'remnant_share': 0.2, 'gust_amplitude': 0.0,
            'quantities': quantities, 'refusal': refusal, 'error': None}


def test_summary_judges_the_errors_against_the_bounds():
    rows = [_row(np.expm1(0.05), 0.1),           # half a bound off
            _row(np.expm1(-0.1), 0.1),           # one bound
            _row(np.expm1(0.5), 0.1),            # five bounds: outside, and beyond 15 %
            _row(np.expm1(0.01), 0.05, refusal='does not determine the driver')]
    (entry,) = summarize(rows)
    q = entry['G*K_p']
    assert q['median_bound'] == pytest.approx(0.1)
    assert q['median_abs_error_over_bound'] == pytest.approx(0.75)   # of 0.2, 0.5, 1, 5
    assert q['within_2_bounds'] == pytest.approx(0.75)
    assert q['within_tolerance'] == pytest.approx(0.75)
    # 15 % is two bounds only where the bound is at most log(1.15) / 2 = 7 %
    assert q['tolerance_reachable'] == pytest.approx(0.25)
    assert q['median_std_over_bound'] == pytest.approx(1.0)          # 0.1 / 0.1 three times
    # the published fits leave the refused one out
    assert q['published_median_bound'] == pytest.approx(0.1)
    assert q['published_tolerance_reachable'] == 0.0
    assert q['published_median_abs_error_over_bound'] == pytest.approx(1.0)
    assert 0.674 < EFFICIENT_MEDIAN < 0.675


def test_the_bench_prints_the_table_and_refuses_bad_usage(capsys):
    bench = _bench()
    assert bench.main(['--seeds', '2', '--drivers', 'tight', '--jobs', '1',
                       '--no-progress']) == 0
    out = capsys.readouterr().out
    assert re.search(r'share 0\.20 tight +\(2 drives\) +G\*K_p [+-]\d\.\d\d±\d\.\d\d', out), out
    assert 'share 0.20, gusts 1200 N: 2 drives, 0 failed' in out
    assert '|e|/bound' in out and len([line for line in out.splitlines()
                                       if line.strip().startswith('G*K_p')]) >= 1
    for argv, message in ((['--shares', '0'], '--shares must be in (0, 1)'),
                          (['--drivers', 'bogus'], 'unknown driver(s) bogus'),
                          (['--seeds', '0'], '--seeds must be at least 1'),
                          (['--duration', '5'], '--duration must be at least 10 s'),
                          (['--shares', 'x'], 'not a comma-separated list'),
                          (['--observer-tuning', 'magic'], 'unknown observer tuning magic'),
                          (['--fit-option', 'noise_order'], 'is not KEY=VALUE'),
                          (['--fit-option', 'bogus_field=1'], '--fit-option')):
        with pytest.raises(SystemExit) as usage:
            bench.main(argv)
        assert usage.value.code == 2 and message in capsys.readouterr().err


def test_a_noisy_case_is_fitted_as_a_car_measures_it_against_the_states_known_bound():
    from steer_experiments.accuracy import noisy_drive
    import dataclasses
    from steer_sim.simulation import REALISTIC_NOISE
    realistic = dataclasses.asdict(REALISTIC_NOISE)
    case = AccuracyCase('smooth', 0.1, 1200.0, 2, 'closed-loop', duration=30.0, bound=True,
                        sensor_noise=tuple(sorted(realistic.items())),
                        settings=(('observer_tuning', 'likelihood'),))
    row = run_case(case)
    assert row['error'] is None and dict(row['sensor_noise']) == realistic
    assert row['observer_tuning']['lateral_error_std'] == pytest.approx(0.01, rel=0.1)
    clean, truth = remnant_drive('smooth', 0.1, 1200.0, duration=30.0, seed=2, sensors=True)
    noisy, torque_noise = noisy_drive(clean, np.random.default_rng([2, 19]), realistic)
    assert np.std(noisy.lateral_error - clean.lateral_error) == pytest.approx(0.01, rel=0.1)
    near = clean.lateral_error / _l_p() + 2.0 * clean.heading_error     # the true angle
    bound = cramer_rao_bound(clean.replace(torque=noisy.torque, speed=None), truth,
                             near_angle=near, remnant=truth.remnant + torque_noise)['joint']
    for name in QUANTITIES:
        assert row['quantities'][name]['bound'] == pytest.approx(bound[name], rel=1e-6)


def _l_p():
    from steer_model.parameters import VehicleParameters
    return VehicleParameters().l_p


def test_the_bench_compares_observer_tunings_on_noisy_drives(capsys):
    bench = _bench()
    assert bench.main(['--seeds', '1', '--drivers', 'smooth', '--duration', '30',
                       '--shares', '0.1', '--sensor-noise', '--observer-tuning',
                       'none,likelihood', '--jobs', '1', '--no-progress']) == 0
    out = capsys.readouterr().out
    assert 'realistic sensor noise' in out
    for tuning in ('none', 'likelihood'):
        assert f'refused as a profile [observer_tuning={tuning}]' in out
        assert re.search(rf'\| observer_tuning={tuning} \| G\*K_p \| [+-]\d+\.\d % \|', out), out


def test_noisy_drive_puts_the_levels_asked_for_on_the_signals_named_and_refuses_others():
    from steer_experiments.accuracy import noisy_drive
    from steer_model.io import SignalTable
    n = 20_000
    t = np.arange(n) * 0.01
    clean = SignalTable(t, np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n))
    noisy, torque_noise = noisy_drive(clean, np.random.default_rng(1),
                                      {'lateral_error': 0.01, 'torque': 0.02})
    assert np.std(noisy.lateral_error) == pytest.approx(0.01, rel=0.03)
    assert np.std(noisy.torque) == pytest.approx(0.02, rel=0.03)
    np.testing.assert_array_equal(noisy.torque, torque_noise)
    assert np.all(noisy.wheel_angle == 0.0) and np.all(noisy.curvature == 0.0)
    with pytest.raises(ValueError, match='no signal steering'):
        noisy_drive(clean, np.random.default_rng(1), {'steering': 0.1})
    with pytest.raises(ValueError, match='torque noise must be a finite'):
        noisy_drive(clean, np.random.default_rng(1), {'torque': -1.0})
