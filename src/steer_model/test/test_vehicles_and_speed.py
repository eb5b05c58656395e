"""Vehicle files, speed as a signal (frozen-speed LPV), the sensors and the observer."""

import json

import numpy as np
import pytest
from steer_model.datasets import closed_loop_run, random_driver, remnant_drive
from steer_model.io import read_signal_csv, write_signal_csv
from steer_model.lpv import (check_speed, discretize_varying, lsim_varying, speed_basis)
from steer_model.observer import ObserverSettings, VehicleObserver
from steer_model.parameters import VehicleParameters
from steer_model.profiles import get_driver
from steer_model.scenarios import make_scenario
from steer_model.simulate import discretize
from steer_model.statespace import CLOSED_INPUT_HOLD, build_system
from steer_model.vehicles import (VehicleFileError, load_vehicle, understeer_gradient,
                                  vehicle_from_json, vehicle_names, vehicle_to_json)

COMPACT = load_vehicle('compact-hatchback').parameters


# ---------------------------------------------------------------- vehicle files

def test_shipped_vehicles():
    assert {'thesis-sedan', 'compact-hatchback'} <= set(vehicle_names())
    thesis = load_vehicle('thesis-sedan')
    assert thesis.parameters.replace(name='') == VehicleParameters()
    assert thesis.defaulted == ()
    assert understeer_gradient(thesis.parameters) == 0.0          # neutral steer
    assert understeer_gradient(COMPACT) > 0                       # understeers
    assert load_vehicle(None).name == 'thesis-sedan'


def test_a_file_with_fields_left_out_takes_the_thesis_values_and_says_so(tmp_path):
    path = tmp_path / 'my_car.yaml'
    path.write_text('name: my-car\nm: 1400\nI_z: 2500.0\nl_f: 1.2\nl_r: 1.5\n')
    vehicle = load_vehicle(str(path))
    assert vehicle.name == 'my-car' and vehicle.parameters.m == 1400.0
    assert vehicle.parameters.C_alpha_f == VehicleParameters().C_alpha_f
    assert 'C_alpha_f' in vehicle.defaulted and 'm' not in vehicle.defaulted
    assert 'C_alpha_f' in vehicle.defaulted_note()
    # JSON is YAML too, and the bag/message form round-trips
    again = tmp_path / 'my_car.json'
    again.write_text(vehicle_to_json(vehicle.parameters))
    assert load_vehicle(str(again)).parameters == vehicle.parameters
    assert vehicle_from_json(vehicle_to_json(COMPACT)).parameters == COMPACT


@pytest.mark.parametrize('text, message', [
    ('name: x\nmass: 1400\n', 'unknown key'),
    ('name: x\nm: heavy\n', 'must be a number'),
    ('name: x\nm: 1.4\n', 'not physical'),            # tonnes, not kg
    ('name: x\nC_alpha_f: 1e8\n', 'not physical'),
    ('name: x\nl_f: -1.0\n', 'not physical'),
    ('m: 1400\n', 'needs a name'),
    ('- 1\n- 2\n', 'mapping'),
    ('name: [unclosed\n', 'not a YAML'),
])
def test_bad_vehicle_files_are_refused_with_the_reason(tmp_path, text, message):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(VehicleFileError, match=message):
        load_vehicle(str(path))


def test_unknown_vehicle_names_are_refused():
    with pytest.raises(VehicleFileError, match='no such vehicle'):
        load_vehicle('no-such-car')


# ---------------------------------------------------------------- speed

def test_speed_is_checked():
    with pytest.raises(ValueError, match='NaN'):
        check_speed([20.0, np.nan])
    with pytest.raises(ValueError, match='positive'):
        check_speed([20.0, 0.0])
    np.testing.assert_array_equal(check_speed(15.0, 3), [15.0, 15.0, 15.0])


def test_the_model_is_affine_in_speed_and_its_inverse():
    driver = get_driver('smooth')
    basis = speed_basis(lambda v: build_system(driver.values, v, 'full', 'closed'), COMPACT)
    for speed in (7.0, 33.0):
        A, B = (m[0] for m in basis.matrices([speed]))
        exact = build_system(driver.values, COMPACT.replace(V_x=speed), 'full', 'closed')
        np.testing.assert_allclose(A, exact.A, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(B, exact.B, rtol=1e-12, atol=1e-12)


def test_a_constant_speed_profile_is_the_time_invariant_model():
    driver = get_driver('smooth')
    signals = make_scenario('curvy-windy').sample(20.0, 0.01, 1, remnant_std=0.2)
    inputs = signals.closed_loop_inputs()
    basis = speed_basis(lambda v: build_system(driver.values, v, 'full', 'closed'))
    varying = discretize_varying(basis, np.full(len(inputs), 25.0), 0.01, CLOSED_INPUT_HOLD)
    assert varying.A.shape[0] == 1
    lti = discretize(build_system(driver.values, structure='closed'), 0.01, CLOSED_INPUT_HOLD)
    from steer_model.simulate import lsim
    np.testing.assert_allclose(lsim_varying(varying, inputs), lsim(lti, inputs),
                               rtol=1e-9, atol=1e-12)


def test_a_drive_at_a_changing_speed_is_frozen_speed_lpv():
    # the driver alone, fed the closed loop's own signals at the same speeds,
    # gives back the driver's torque state (the identity of docs/model.md, now LPV)
    driver = get_driver('relaxed')
    run = closed_loop_run(driver, 'curvy-road-speed', 30.0, sensors=True)
    assert run.speed.max() - run.speed.min() > 2.0
    signals = make_scenario('curvy-road-speed').sample(30.0, 0.01, 0)
    from steer_model.datasets import closed_loop_simulation
    _, states, speed = closed_loop_simulation(driver, signals.closed_loop_inputs(), 0.01,
                                              signals.speed)
    np.testing.assert_array_equal(speed, run.speed)
    near = states[:, 8] / 5.0 + 2.0 * states[:, 2]
    alone = speed_basis(lambda v: build_system(driver.values, v, 'full', 'driver_only'))
    torque = lsim_varying(discretize_varying(alone, speed, 0.01, 'foh'),
                          np.column_stack([signals.curvature, near, states[:, 3]]),
                          states[0, 5:8])[:, 0]
    assert np.abs(torque - states[:, 7]).max() < 1e-3 * np.std(states[:, 7])
    # the sensors are the states (yaw rate, heading) and a_y = V_y' + V r
    np.testing.assert_array_equal(run.yaw_rate, states[:, 1])
    np.testing.assert_array_equal(run.heading_error, states[:, 2])
    derivative = np.gradient(states[:, 0], 0.01) + speed * states[:, 1]
    assert np.abs(derivative - run.lateral_acceleration)[5:-5].max() < 2e-3 * np.std(
        run.lateral_acceleration)


def test_a_driver_unstable_at_some_speed_of_the_run_is_refused():
    stiff = get_driver('stiff')            # keeps the lane at 25 m/s, not at 10
    with pytest.raises(ValueError, match='stably at'):
        closed_loop_run(stiff, 'curvy-road', 20.0, speed=np.linspace(25.0, 10.0, 2000))


def test_speed_profiles_of_the_scenarios_are_a_drivers():
    signals = make_scenario('mixed-road-speed').sample(300.0, 0.01, 2)
    acceleration = np.diff(signals.speed) / 0.01
    assert 10.0 <= signals.speed.min() and signals.speed.max() <= 30.0
    assert np.abs(acceleration).max() <= 2.0
    assert signals.speed.max() - signals.speed.min() > 10.0
    assert np.max(signals.speed ** 2 * np.abs(signals.curvature)) <= 3.0 + 1e-9


def test_sensor_columns_round_trip_through_csv(tmp_path):
    run = closed_loop_run('smooth', 'curvy-road-speed', 10.0, sensors=True)
    path = tmp_path / 'drive.csv'
    write_signal_csv(path, run)
    back = read_signal_csv(path)
    assert back.sensors == ('speed', 'yaw_rate', 'heading_error', 'lateral_acceleration')
    np.testing.assert_allclose(back.yaw_rate, run.yaw_rate, rtol=1e-8, atol=1e-14)


# ---------------------------------------------------------------- observer

def _cop_drive(lever=0.3, speed=None, seed=3):
    return remnant_drive('relaxed', 0.1, 1200.0, duration=60.0, seed=seed, vehicle=COMPACT,
                         wind_lever_arm=lever, sensors=True, speed=speed)[0]


def _near_error(run, states):
    near = run.lateral_error / COMPACT.l_p + 2.0 * run.heading_error
    error = states.near_angle - near
    return np.std(error - error.mean()) / np.std(near)


def test_a_yaw_sensor_observes_gusts_ahead_of_the_centre_of_gravity():
    run = _cop_drive()
    observer = VehicleObserver(COMPACT, 0.01)
    alone = observer.smooth(run.wheel_angle, run.curvature, run.lateral_error)
    with_yaw = observer.smooth(run.wheel_angle, run.curvature, run.lateral_error,
                               yaw_rate=run.yaw_rate)
    with_heading = observer.smooth(run.wheel_angle, run.curvature, run.lateral_error,
                                   heading_error=run.heading_error)
    assert alone.states.shape[1] == 5 and with_yaw.states.shape[1] == 6
    assert with_yaw.measurements == ('lateral_error', 'yaw_rate')
    # measured: 4.8 % of the near-point angle alone, 0.03 % with either sensor
    assert _near_error(run, alone) > 0.02
    assert _near_error(run, with_yaw) < 0.002
    assert _near_error(run, with_heading) < 0.002
    # the yaw moment it found is the gust's
    moment = 0.3 * remnant_drive('relaxed', 0.1, 1200.0, duration=60.0, seed=3,
                                 vehicle=COMPACT, wind_lever_arm=0.3)[1].lateral_force
    assert np.std(with_yaw.yaw_moment - moment) < 0.05 * np.std(moment)


def test_the_observer_at_a_changing_speed_and_sample_by_sample():
    t = np.arange(6000) * 0.01
    speed = 20.0 + 8.0 * np.sin(2 * np.pi * t / 40.0)
    run = _cop_drive(speed=speed)
    observer = VehicleObserver(COMPACT, 0.01)
    wrong = observer.smooth(run.wheel_angle, run.curvature, run.lateral_error,
                            yaw_rate=run.yaw_rate)              # told the default 20 m/s
    right = observer.smooth(run.wheel_angle, run.curvature, run.lateral_error, run.speed,
                            yaw_rate=run.yaw_rate)
    assert _near_error(run, right) < 0.003 < _near_error(run, wrong)
    filtered = observer.filter(run.wheel_angle[:1500], run.curvature[:1500],
                               run.lateral_error[:1500], run.speed[:1500],
                               yaw_rate=run.yaw_rate[:1500],
                               lateral_acceleration=run.lateral_acceleration[:1500])
    observer.reset()
    online = np.array([observer.update(a, c, e, v, yaw_rate=r, lateral_acceleration=y)
                       for a, c, e, v, r, y in zip(
                           run.wheel_angle[:1500], run.curvature[:1500],
                           run.lateral_error[:1500], run.speed[:1500], run.yaw_rate[:1500],
                           run.lateral_acceleration[:1500])])
    scale = np.abs(filtered.states).max(axis=0)
    assert np.all(np.abs(online - filtered.states) <= 1e-6 * scale)


def test_a_yaw_rate_that_comes_after_the_first_sample_adds_the_yaw_moment_online():
    # a controller's topics start in any order: the first samples may have no yaw rate yet
    run = _cop_drive()
    near = run.lateral_error / COMPACT.l_p + 2.0 * run.heading_error
    observer = VehicleObserver(COMPACT, 0.01)
    late = 5
    errors = []
    for n in range(run.t.size):
        sensors = {'yaw_rate': float(run.yaw_rate[n])} if n >= late else {}
        state = observer.update(float(run.wheel_angle[n]), float(run.curvature[n]),
                                float(run.lateral_error[n]), **sensors)
        errors.append(observer.near_angle(state) - near[n])
    assert state.size == ObserverSettings().n_states(('lateral_error', 'yaw_rate'))
    settled = np.array(errors[500:])
    assert np.std(settled) < 0.01 * np.std(near)
    # without the sensor the gusts' yaw moment biases the near-point angle
    observer.reset()
    alone = [observer.near_angle(observer.update(float(a), float(c), float(e))) - z
             for a, c, e, z in zip(run.wheel_angle, run.curvature, run.lateral_error, near)]
    assert np.std(alone[500:]) > 5 * np.std(settled)


def test_observer_settings_are_checked():
    with pytest.raises(ValueError, match='yaw_moment_model'):
        ObserverSettings(yaw_moment_model='sometimes')
    with pytest.raises(ValueError, match='yaw_rate_std'):
        ObserverSettings(yaw_rate_std=0.0)
    settings = ObserverSettings(yaw_moment_model='always')
    assert settings.n_states(('lateral_error',)) == 6
    assert ObserverSettings().n_states(('lateral_error', 'lateral_acceleration')) == 5
    with pytest.raises(ValueError, match='unknown sensor'):
        VehicleObserver().update(0.0, 0.0, 0.0, compass=1.0)


def test_random_drivers_keep_the_lane_over_a_speed_range():
    driver = random_driver(np.random.default_rng(7), COMPACT, speeds=(10.0, 30.0))
    from steer_model.stability import max_real_eigenvalue
    for speed in (10.0, 17.0, 30.0):
        assert max_real_eigenvalue(driver.values, COMPACT.replace(V_x=speed), 'full',
                                   'closed') < -0.25
    assert json.dumps(driver.values)


def test_a_population_on_a_speed_grid_is_the_frozen_speed_model():
    # grid_lsim (quadratic interpolation between grid speeds, 0.25 m/s apart) against
    # the exact frozen-speed discretization of every interval: within 3e-5 of the
    # outputs' spread, member by member
    from steer_model.lpv import (discretize_varying, grid_discretize, grid_lsim,
                                 grid_sum_squared_error, lsim_varying, speed_basis)
    from steer_model.profiles import get_driver
    from steer_model.statespace import build_system
    names = ('K_p', 'K_c', 'T_I', 'T_L', 'tau_p', 'K_r', 'K_t')
    rng = np.random.default_rng(4)
    t = np.arange(4000) * 0.01
    speed = 20.0 + 8.0 * np.sin(2 * np.pi * t / 40.0)
    inputs = np.column_stack([0.002 * np.sin(0.3 * t), 0.1 * np.sin(0.7 * t)
                              + 0.05 * np.sin(2.3 * t)])
    members = [get_driver(n).values for n in ('smooth', 'tight')]
    theta = np.array([[m[n] for n in names] for m in members])
    grid = grid_discretize(lambda v: build_system(theta, v, 'full', 'ident', validate=False),
                           VehicleParameters(), speed, 0.01)
    simulated = grid_lsim(grid, inputs)
    for member, values in zip(simulated, members):
        basis = speed_basis(lambda v: build_system(values, v, 'full', 'ident'),
                            VehicleParameters())
        exact = lsim_varying(discretize_varying(basis, speed, 0.01), inputs)
        assert np.all(np.abs(member - exact).max(axis=0) < 3e-5 * exact.std(axis=0))
    targets = simulated[0] + rng.standard_normal(simulated[0].shape) * 1e-3
    sse = grid_sum_squared_error(grid, inputs, targets)
    assert np.allclose(sse, ((simulated - targets) ** 2).sum(axis=1))
