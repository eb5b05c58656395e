"""``bench/change_rules.py``: recorded windows replay the change test exactly (issue 19)."""

import importlib.util
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]


def _bench(name):
    """Import ``bench/<name>.py`` (``bench/`` is not a package)."""
    spec = importlib.util.spec_from_file_location(name, REPO / 'bench' / f'{name}.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope='module')
def recorded_switch_drive():
    """Track a short switch drive, recording every window the accumulator is given."""
    import numpy as np
    from steer_estimator.accumulate import Accumulator
    from steer_estimator.online import OnlineConfig
    from steer_estimator.track import track
    from steer_model.datasets import remnant_drive
    from steer_model.io import SignalTable
    mc = _bench('accumulate_mc')
    a, _ = remnant_drive('smooth', 0.15, duration=50.0, seed=6, sensors=True)
    b, _ = remnant_drive('tight', 0.15, duration=50.0, seed=7, sensors=True)
    dt = float(a.t[1] - a.t[0])
    names = ('curvature', 'lateral_error', 'torque', 'wheel_angle', 'speed', 'yaw_rate',
             'heading_error', 'lateral_acceleration')
    columns = {n: np.concatenate([getattr(a, n), getattr(b, n)]) for n in names}
    drive = SignalTable(np.concatenate([a.t, b.t + a.t[-1] + dt]), columns.pop('curvature'),
                        columns.pop('lateral_error'), columns.pop('torque'),
                        columns.pop('wheel_angle'), **columns)
    original = Accumulator.add
    # the window rule, which change_rules.py replays (OnlineConfig's default is the score test)
    config = OnlineConfig(window_s=20.0, hop_s=5.0, population=20, generations=3, block_s=0.0,
                          change_test='window')
    with mc.WindowRecorder() as recorder:
        rows = track(drive, config)
        windows = recorder.take()
    assert Accumulator.add is original          # the recorder put the accumulator back
    switch = float(a.t[-1] + dt)
    record = {'type': 'switch', 'index': 0, 'switch_t': switch, 'source': 'test',
              'rows': mc._rows(rows, [mc._truth(a_spec, 25.0) for a_spec in
                                      (_driver('smooth'), _driver('tight'))], switch),
              'windows': windows}
    return record, rows


def _driver(name):
    from steer_model.profiles import get_driver
    return get_driver(name)


def test_the_committed_rule_replays_the_recorded_statistics(recorded_switch_drive):
    rules = _bench('change_rules')
    from steer_estimator.accumulate import AccumulatorConfig
    record, rows = recorded_switch_drive
    windows = [r for r in rows if r['kind'] == 'window']
    assert len(record['windows']) == len(windows) > 10
    assert all('x' in e and len(e['C']) == 6 for e in record['windows'] if not e['none'])
    differ, total = rules.check([record])
    assert total == len(windows) and differ == 0
    # the replayed hops announce the change where the tracked drive did
    tracked = [r['t_end'] for r in rows if r['kind'] == 'accumulated' and r['change']]
    replayed = [t for t, hop in rules.replay(record['windows'], AccumulatorConfig()) if hop.change]
    assert replayed == pytest.approx(tracked) and len(tracked) == 1
    false, minutes, delays = rules.evaluate([record], AccumulatorConfig())
    assert false == 0 and minutes == pytest.approx(record['switch_t'] / 60)
    assert delays == [round(tracked[0] - record['switch_t'])]
    # a rule that can never announce (strong off, more exceedances than hops) finds nothing
    never = AccumulatorConfig(consecutive=1000, strong_alpha=0.0)
    assert rules.evaluate([record], never)[2] == [None]


def test_information_of_a_switch_is_a_noncentrality_and_detection_probabilities(
        recorded_switch_drive):
    rules = _bench('change_rules')
    record, _ = recorded_switch_drive
    lam, dof, p20, p30 = rules.information(record, 1e-3)
    assert lam > 0 and 1 <= dof <= 6
    assert 0.0 <= p20 <= p30 <= 1.0            # more of the new driver's data, more power
