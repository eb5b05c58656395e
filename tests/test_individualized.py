"""A profile fitted from a noisy drive steers an unseen road like its driver (issue 9).

The chain a user runs, through the command lines: a closed-loop drive with
remnant at 10 % of the torque variance and wind gusts -> ``steer-fit --json``
-> ``steer-simulate --structure closed --road ROAD.csv --driver FIT.json`` on
a road the fit never saw, without remnant or wind.  The run must reproduce
the true driver's own noise-free drive of that road (wheel-angle VAF >= 95 %,
lateral-error VAF >= 90 %) and be closer to it than to any other driver's.
"""

import json

import numpy as np
import pytest
from steer_estimator.cli import main as steer_fit
from steer_estimator.metrics import vaf
from steer_model.cli import main as steer_simulate
from steer_model.datasets import remnant_drive
from steer_model.io import read_signal_csv, write_signal_csv
from steer_model.profiles import simulator_profile_names
from steer_model.scenarios import make_scenario

NAMED = tuple(n for n in simulator_profile_names() if n != 'salvucci-gray')


@pytest.fixture(scope='module')
def unseen_road(tmp_path_factory):
    """A road CSV of random bends (a seed no drive below uses), 40 s at 100 Hz."""
    road = make_scenario('mixed-road').sample(40.0, 0.01, 4242, 0.0)
    path = tmp_path_factory.mktemp('road') / 'road.csv'
    path.write_text('t,curvature\n' + ''.join(
        f'{float(t)!r},{float(c)!r}\n' for t, c in zip(road.t, road.curvature)))
    return path


def simulate(road, driver, out):
    assert steer_simulate(['--structure', 'closed', '--road', str(road), '--driver', driver,
                           '--csv', str(out)]) == 0
    return read_signal_csv(out)


@pytest.mark.parametrize('driver, seed', [('relaxed', 21), ('stiff', 22)])
def test_a_fitted_profile_drives_an_unseen_road_like_its_driver(driver, seed, unseen_road,
                                                                tmp_path, capsys):
    data, truth = remnant_drive(driver, 0.10, 1200.0, 'mixed-road', duration=60.0, seed=seed)
    assert truth.remnant_share == pytest.approx(0.10)
    drive = tmp_path / 'drive.csv'
    write_signal_csv(drive, data)
    fit = tmp_path / 'fit.json'
    # the drive's gusts act at the centre of gravity, and the CSV has the lateral error
    # only: no yaw moment to allow for
    assert steer_fit([str(drive), '--json', str(fit), '--no-progress',
                      '--yaw-moment-std', '0']) == 0, \
        capsys.readouterr().err
    assert json.loads(fit.read_text())['refusal'] is None
    fitted = simulate(unseen_road, str(fit), tmp_path / 'fitted.csv')
    own = {name: simulate(unseen_road, name, tmp_path / f'{name}.csv') for name in NAMED}
    assert len(fitted) == len(own[driver]) == 4000          # one row per road sample
    wheel = {name: vaf(run.wheel_angle, fitted.wheel_angle) for name, run in own.items()}
    lateral = vaf(own[driver].lateral_error, fitted.lateral_error)
    assert wheel[driver] >= 95.0 and lateral >= 90.0, (wheel, lateral)
    others = {name: value for name, value in wheel.items() if name != driver}
    assert wheel[driver] > max(others.values()), wheel
