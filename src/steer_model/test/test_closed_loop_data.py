"""First-order hold, the vehicle observer, the driver alone, and drives with remnant."""

import dataclasses

import numpy as np
import pytest
import scipy.signal

from steer_model import build_system, discretize, get_driver, lsim
from steer_model.datasets import (closed_loop_run, closed_loop_system_for, random_driver,
                                  remnant_drive)
from steer_model.observer import ObserverSettings, VehicleObserver, observer_system
from steer_model.profiles import SIMULATOR_PROFILES
from steer_model.simulate import DiscreteStepper
from steer_model.stability import max_real_eigenvalue
from steer_model.statespace import CLOSED_INPUT_HOLD, DRIVER_ONLY_INPUTS


def _smooth_inputs(n, dt, m, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    columns = [np.sin(2 * np.pi * f * t + p) for f, p in rng.uniform(0.05, 2.0, (m, 2))]
    return np.column_stack(columns)


def test_first_order_hold_equals_scipy_linear_interpolation():
    # scipy.signal.lsim interpolates the input linearly between samples (interp=True):
    # the same continuous input the FOH discretization integrates exactly.
    system = build_system(get_driver('smooth').values, structure='closed')
    dt = 0.01
    u = _smooth_inputs(500, dt, 4)
    u[:, 1] *= 500.0                       # lateral force [N]
    y = lsim(discretize(system, dt, 'foh'), u)
    t = np.arange(500) * dt
    _, reference, _ = scipy.signal.lsim((system.A, system.B, system.C, system.D), u, t,
                                        interp=True)
    np.testing.assert_allclose(y, reference, rtol=1e-7, atol=1e-9 * np.abs(reference).max())
    # zero-order hold differs from it by O(dt)
    held = lsim(discretize(system, dt), u)
    assert np.abs(held - reference).max() > 100 * np.abs(y - reference).max()


def test_mixed_hold_treats_each_input_as_told():
    system = build_system(get_driver('tight').values, structure='closed')
    dt = 0.02
    mixed = discretize(system, dt, CLOSED_INPUT_HOLD)
    assert mixed.hold == CLOSED_INPUT_HOLD
    # the ZOH input (assist torque) has no next-sample column
    np.testing.assert_array_equal(mixed.B_next[:, 3], 0.0)
    u = _smooth_inputs(300, dt, 4)
    u[:, 1] *= 300.0
    foh = lsim(discretize(system, dt, 'foh'), np.column_stack([u[:, :3], 0 * u[:, 3]]))
    np.testing.assert_allclose(lsim(mixed, np.column_stack([u[:, :3], 0 * u[:, 3]])), foh,
                               rtol=1e-12, atol=1e-15)
    zoh = lsim(discretize(system, dt), np.column_stack([0 * u[:, :3], u[:, 3]]))
    np.testing.assert_allclose(lsim(mixed, np.column_stack([0 * u[:, :3], u[:, 3]])), zoh,
                               rtol=1e-12, atol=1e-15)


def test_stepper_with_the_next_input_reproduces_lsim():
    system = discretize(build_system(get_driver('relaxed').values, structure='closed'), 0.01,
                        CLOSED_INPUT_HOLD)
    u = _smooth_inputs(200, 0.01, 4)
    expected = lsim(system, u)
    stepper = DiscreteStepper(system)
    steps = [stepper.step(u[k], u[k + 1] if k + 1 < len(u) else None) for k in range(len(u))]
    np.testing.assert_allclose(np.array(steps), expected, rtol=1e-10, atol=1e-14)


def test_bad_holds_are_refused():
    system = build_system(get_driver('smooth').values, structure='closed')
    with pytest.raises(ValueError, match='unknown hold'):
        discretize(system, 0.01, 'cubic')
    with pytest.raises(ValueError, match='sequence of 4'):
        discretize(system, 0.01, ('foh', 'zoh'))


def test_driver_alone_is_the_driver_rows_of_the_identification_structure():
    params = get_driver('stiff').values
    alone = build_system(params, structure='driver_only')
    ident = build_system(params, structure='ident')
    assert alone.input_names == DRIVER_ONLY_INPUTS and alone.A.shape == (3, 3)
    np.testing.assert_array_equal(alone.A, ident.A[5:8, 5:8])
    # theta_near = e / l_p + 2 psi_L enters through e (B) and psi_L (A) alike
    np.testing.assert_allclose(alone.B[:, 1], ident.B[5:8, 1] * 5.0, rtol=1e-12)
    np.testing.assert_allclose(alone.B[:, 1], ident.A[5:8, 2] / 2.0, rtol=1e-12)
    np.testing.assert_array_equal(alone.B[:, 2], ident.A[5:8, 3])


def _closed_loop_states(driver, signals):
    system = discretize(closed_loop_system_for(driver), 0.01, CLOSED_INPUT_HOLD)
    n = system.A.shape[0]
    full = dataclasses.replace(system, C=np.eye(n), D=np.zeros((n, 4)))
    return lsim(full, signals.closed_loop_inputs())


def test_the_driver_alone_with_the_true_states_gives_the_driver_torque():
    driver = get_driver('smooth')
    _, truth = remnant_drive(driver, 0.2, 1200.0, duration=30.0, seed=3)
    from steer_model.scenarios import make_scenario, ScenarioSignals
    base = make_scenario('mixed-road').sample(30.0, 0.01, 3)
    signals = ScenarioSignals(base.t, base.curvature, truth.lateral_force, truth.remnant,
                              base.speed)
    X = _closed_loop_states(driver, signals)
    near = X[:, 8] / 5.0 + 2.0 * X[:, 2]
    alone = discretize(build_system(driver.values, structure='driver_only'), 0.01, 'foh')
    torque = lsim(alone, np.column_stack([base.curvature, near, X[:, 3]]), X[0, 5:8])[:, 0]
    error = np.abs(torque - X[:, 7]).max()
    assert error < 1e-3 * np.std(X[:, 7]), error / np.std(X[:, 7])


def test_observer_reconstructs_the_heading_and_the_wind():
    driver = get_driver('relaxed')
    run, truth = remnant_drive(driver, 0.2, 1200.0, duration=60.0, seed=5)
    from steer_model.scenarios import make_scenario, ScenarioSignals
    base = make_scenario('mixed-road').sample(60.0, 0.01, 5)
    X = _closed_loop_states(driver, ScenarioSignals(base.t, base.curvature, truth.lateral_force,
                                                    truth.remnant, base.speed))
    observer = VehicleObserver()
    smoothed = observer.smooth(run.wheel_angle, run.curvature, run.lateral_error)
    near = X[:, 8] / 5.0 + 2.0 * X[:, 2]
    assert np.std(smoothed.near_angle - near) < 1e-3 * np.std(near)
    assert np.std(smoothed.lateral_force - truth.lateral_force) < 0.02 * np.std(
        truth.lateral_force)
    # the causal filter is worse than the smoother, but close
    filtered = observer.filter(run.wheel_angle, run.curvature, run.lateral_error)
    assert np.std(filtered.near_angle - near) < 2e-2 * np.std(near)
    # one sample at a time gives the filter's estimates
    observer.reset()
    online = np.array([observer.update(a, c, e) for a, c, e in
                       zip(run.wheel_angle, run.curvature, run.lateral_error)])
    # to rounding (the two sum the same products in other orders)
    scale = np.abs(filtered.states).max(axis=0)
    np.testing.assert_allclose(online, filtered.states, rtol=1e-9, atol=1e-12 * scale.max())


def test_observer_refuses_bad_signals():
    observer = VehicleObserver()
    with pytest.raises(ValueError, match='finite'):
        observer.smooth([0.0, np.nan], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match='equal length'):
        observer.smooth([0.0, 0.1], [0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match='finite'):
        observer.update(0.0, np.inf, 0.0)
    with pytest.raises(ValueError, match='positive'):
        ObserverSettings(lateral_error_std=0.0)
    assert observer_system().state_names[2] == 'psi_L'


@pytest.mark.parametrize('share', [0.05, 0.2])
def test_remnant_drive_has_the_requested_share(share):
    run, truth = remnant_drive('tight', share, 1200.0, duration=40.0, seed=2)
    assert truth.remnant_share == pytest.approx(share, rel=1e-9)
    assert np.var(truth.remnant) / np.var(run.torque) == pytest.approx(share, rel=1e-9)
    assert np.max(np.abs(truth.lateral_force)) > 600.0
    # without remnant and wind it is the scenario's closed-loop run (curvy-road: no gusts)
    calm, _ = remnant_drive('tight', 0.0, 0.0, 'curvy-road', duration=40.0, seed=2)
    reference = closed_loop_run('tight', 'curvy-road', 40.0, seed=2)
    np.testing.assert_allclose(calm.torque, reference.torque, rtol=1e-12, atol=1e-15)


def test_remnant_drive_says_when_the_driver_caps_the_share():
    with pytest.raises(ValueError, match='caps the remnant share'):
        remnant_drive('smooth', 0.6, duration=30.0)
    with pytest.raises(ValueError, match='in \\[0, 1\\)'):
        remnant_drive('smooth', 1.0)


def test_random_drivers_keep_the_lane_and_are_none_of_the_profiles():
    rng = np.random.default_rng(11)
    drivers = [random_driver(rng) for _ in range(3)]
    for driver in drivers:
        assert max_real_eigenvalue(driver.values, structure='closed') < -0.25
        run = closed_loop_run(driver, 'curvy-road')
        assert np.max(np.abs(run.lateral_error)) <= 0.8
        assert all(driver.values != p.values for p in SIMULATOR_PROFILES.values())
    assert drivers[0].values != drivers[1].values


def test_observer_covariances_are_shared_by_windows_of_one_length():
    # the gains do not depend on the signals: two windows of one length share them,
    # and each window's states are those of its own run from an empty cache
    from steer_model import observer as observer_module
    run, _ = remnant_drive(get_driver('smooth'), 0.2, 1200.0, duration=30.0, seed=2)
    first, second = slice(0, 2000), slice(1000, 3000)
    observer = VehicleObserver()
    observer_module._COVARIANCE_CACHE.clear()
    alone = observer.smooth(run.wheel_angle[second], run.curvature[second],
                            run.lateral_error[second])
    observer_module._COVARIANCE_CACHE.clear()
    observer.smooth(run.wheel_angle[first], run.curvature[first], run.lateral_error[first])
    assert len(observer_module._COVARIANCE_CACHE) == 1
    shared = VehicleObserver().smooth(run.wheel_angle[second], run.curvature[second],
                                      run.lateral_error[second])
    assert len(observer_module._COVARIANCE_CACHE) == 1
    np.testing.assert_array_equal(shared.states, alone.states)
    np.testing.assert_array_equal(shared.std, alone.std)
    # another length, another entry; the filter's gains are not the smoother's
    observer.filter(run.wheel_angle[first], run.curvature[first], run.lateral_error[first])
    observer.smooth(run.wheel_angle[:500], run.curvature[:500], run.lateral_error[:500])
    assert len(observer_module._COVARIANCE_CACHE) == 3


# ------------------------------------------------------- long windows (issue 18)

def _long_neutral_steer_drive(varying, duration=400.0, seed=7):
    """Drive the thesis car (neutral steer) in its lane for minutes, with its sensors.

    At 15 m/s, or at a speed that changes over 10 to 20 m/s (given to the
    observer); the lateral error with 1 cm of white noise, the observer's only
    measurement.
    """
    from steer_model.parameters import VehicleParameters
    from steer_model.scenarios import make_scenario, speed_profile
    vehicle = VehicleParameters(V_x=15.0)
    speed = None
    if varying:
        base = make_scenario('mixed-road').sample(duration, 0.01, seed, 0.0)
        speed = speed_profile(base.t, base.curvature, np.random.default_rng([seed, 5]),
                              low=10.0, high=20.0)
    run, truth = remnant_drive('smooth', 0.1, 1200.0, duration=duration, seed=seed,
                               vehicle=vehicle, speed=speed, sensors=True)
    measured = run.lateral_error + 0.01 * np.random.default_rng(seed).standard_normal(len(run))
    return vehicle, run, truth, measured, speed


@pytest.mark.parametrize('varying', [False, True], ids=['15 m/s', '10-20 m/s'])
def test_long_windows_with_the_lateral_error_alone_are_smoothed(varying):
    # Issue 18: on a neutral-steer car without a yaw-rate or heading sensor no process
    # noise reaches the yaw rate; its variance decayed until the predicted covariance was
    # singular and every smoothed sample NaN (from 140 s at 15 m/s, 137 s at 10-20 m/s, 234 s
    # at 25 m/s), so that every fit of such a window failed.  The yaw-rate floor keeps it.
    from steer_model import observer as observer_module
    from steer_model.vehicles import understeer_gradient
    vehicle, run, truth, measured, speed = _long_neutral_steer_drive(varying)
    assert understeer_gradient(vehicle) == 0.0
    observer = VehicleObserver(vehicle)
    smoothed = observer.smooth(run.wheel_angle, run.curvature, measured, speed)
    filtered = observer.filter(run.wheel_angle, run.curvature, measured, speed)
    for states in (smoothed, filtered):
        assert np.all(np.isfinite(states.states)) and np.all(np.isfinite(states.std))
        assert np.all(np.isfinite(states.near_angle_std))
    late = slice(200, None)
    # the yaw rate is the wheel angle's response: known to about the floor, and said so
    assert np.sqrt(np.mean((smoothed.r - run.yaw_rate)[late] ** 2)) < 1e-3 * np.std(run.yaw_rate)
    assert np.all(smoothed.std[late, 1] >= 0.5 * observer_module.YAW_RATE_FLOOR)
    assert np.median(smoothed.std[late, 1]) < 10 * observer_module.YAW_RATE_FLOOR
    # the smoother removes most of the lateral error's noise
    assert np.std((smoothed.lateral_error - run.lateral_error)[late]) < 0.3 * 0.01
    # the near-point angle: as good over the whole drive as over its first minute
    # (a constant offset, a crab in the steady wind, is what the lateral error cannot
    # tell: the estimator fits it as a nuisance)
    near = run.lateral_error / vehicle.l_p + 2.0 * run.heading_error
    minute = observer.smooth(run.wheel_angle[:6000], run.curvature[:6000], measured[:6000],
                             None if speed is None else speed[:6000])
    error = np.std((smoothed.near_angle - near)[late])
    assert error < 0.1 * np.std(near)
    assert error < 1.05 * np.std((minute.near_angle - near[:6000])[late])
    if not varying:
        # the window's far end does not reach back: its first 80 s are those of a
        # 100 s window (which the floor leaves as it was)
        shorter = observer.smooth(run.wheel_angle[:10000], run.curvature[:10000],
                                  measured[:10000])
        head = slice(200, 8000)
        np.testing.assert_allclose(smoothed.states[head], shorter.states[head], rtol=0,
                                   atol=1e-9 * float(np.max(shorter.std[head])))


def test_without_the_yaw_rate_floor_the_observer_says_it_broke_down(monkeypatch):
    # what the floor prevents: the singular predicted covariance makes every smoothed
    # sample NaN; the observer refuses the window in words rather than passing NaN on
    from steer_model import observer as observer_module
    vehicle, run, _, measured, _ = _long_neutral_steer_drive(False, duration=200.0)
    monkeypatch.setattr(observer_module, 'YAW_RATE_FLOOR', 0.0)
    with pytest.raises(ValueError, match='smoother did not give finite states at .* samples'):
        VehicleObserver(vehicle).smooth(run.wheel_angle, run.curvature, measured)


def test_the_yaw_rate_floor_leaves_the_cars_and_windows_it_does_not_reach(monkeypatch):
    # bit for bit: a car that is not neutral steer, and a neutral-steer car with a yaw
    # sensor; a short window at a constant speed of the thesis car to rounding
    from steer_model import observer as observer_module
    from steer_model.parameters import VehicleParameters
    from steer_model.vehicles import load_vehicle
    compact = load_vehicle('compact-hatchback').parameters
    thesis = VehicleParameters()
    cases = []
    for vehicle, sensors in ((compact, {}), (thesis, {'yaw_rate': True}), (thesis, {})):
        run = closed_loop_run('smooth', 'mixed-road', 60.0, seed=2, vehicle=vehicle,
                              sensors=True)
        cases.append((vehicle, run, {k: run.yaw_rate for k in sensors}))

    def smooth_all():
        return [VehicleObserver(v).smooth(run.wheel_angle, run.curvature, run.lateral_error,
                                          **sensors) for v, run, sensors in cases]

    floored = smooth_all()
    monkeypatch.setattr(observer_module, 'YAW_RATE_FLOOR', 0.0)
    bare = smooth_all()
    for with_floor, without in zip(floored[:2], bare[:2]):
        np.testing.assert_array_equal(with_floor.states, without.states)
        np.testing.assert_array_equal(with_floor.std, without.std)
    with_floor, without = floored[2], bare[2]
    others = [0, 2, 3, 4]          # the yaw rate's std is the floor's by construction
    change = np.abs(with_floor.states[:, others] - without.states[:, others])
    assert np.max(change / without.std[:, others]) < 1e-8
    np.testing.assert_allclose(with_floor.std[:, others], without.std[:, others], rtol=1e-8)
