"""Any car, any speed, the sensors it has: the closed-loop method at a measured speed.

Drivers drawn by :func:`steer_model.datasets.random_driver` (none of the
named profiles), the shipped compact car (not the thesis's), noise-free
closed-loop drives: the fit must find the driver the data determine.
"""

import numpy as np
import pytest
from steer_model.datasets import closed_loop_run, random_driver, remnant_drive
from steer_model.io import InputDataError
from steer_model.lpv import discretize_varying, interval_speeds, lsim_varying, speed_basis
from steer_model.parameters import VehicleParameters, identifiable_combinations
from steer_model.profiles import get_driver
from steer_model.scenarios import make_scenario
from steer_model.simulate import discretize
from steer_model.statespace import build_system
from steer_model.vehicles import load_vehicle

from steer_estimator.closed_loop import regressor_system
from steer_estimator.estimation import FitSettings, fit
from steer_estimator.lpv_regressors import lpv_regressors

COMPACT = load_vehicle('compact-hatchback').parameters
# These drives are noise-free: the observer's error draws (a world with a real car's
# sensor noise and a yaw moment, engine step 8) would state the error of a drive these
# are not, against a bound near zero. Fits that check what the data determine leave
# the draws out; the last test checks the draws themselves.
NOISE_FREE = 0


def _driver(seed, vehicle=COMPACT, speeds=(10.0, 30.0)):
    return random_driver(np.random.default_rng([seed, 18]), vehicle, speeds=speeds)


def _drive(driver, speed, seconds=60.0, seed=3, vehicle=COMPACT, sensors=True,
           wind_lever_arm=0.0):
    # the mixed road with its gusts, at this speed (a number or a profile)
    signals = make_scenario('mixed-road').sample(seconds, 0.01, seed)
    return closed_loop_run(driver, signals=signals, vehicle=vehicle, sensors=sensors,
                           speed=speed, wind_lever_arm=wind_lever_arm)


def test_lpv_regressors_are_the_frozen_speed_driver():
    # the seven regressors times their coefficients are the driver-alone model
    # evaluated at each interval's speed (docs/model.md), to rounding
    rng = np.random.default_rng(0)
    n, dt = 3000, 0.01
    t = np.arange(n) * dt
    inputs = np.column_stack([0.003 * np.sin(0.3 * t), 0.05 * np.sin(0.7 * t + 1.0)
                              + 0.02 * np.cumsum(rng.standard_normal(n)) * dt,
                              0.1 * np.sin(0.5 * t)])
    speed = 20.0 + 8.0 * np.sin(2 * np.pi * t / 30.0)
    vehicle = VehicleParameters()
    p = dict(K_p=0.4, K_c=3.0, T_I=0.5, T_L=1.8, tau_p=0.05, K_r=2.0, K_t=7.0)
    basis = speed_basis(lambda v: build_system(p, v, 'full', 'driver_only'), vehicle)
    torque = lsim_varying(discretize_varying(basis, speed, dt, 'foh'), inputs)[:, 0]
    middle, reference = interval_speeds(speed), float(np.mean(speed))
    system = discretize(regressor_system([p['T_I']], [p['tau_p']], vehicle), dt, 'foh')
    regressors = lpv_regressors(system, inputs, 1.0 / middle, middle / reference - 1.0)[0]
    G = p['K_r'] * reference + p['K_t']
    share = p['K_r'] * reference / G
    ratio = p['T_L'] / p['T_I']
    base = np.array([G * p['K_p'], -G * p['K_c'] * ratio, -G * p['K_c'] * (1 - ratio)])
    beta = np.concatenate([base, [-p['K_t']], share * base])
    assert np.abs(regressors @ beta - torque).max() < 1e-10 * np.std(torque)


@pytest.mark.parametrize('speed', [12.0, 30.0])
def test_another_car_at_a_constant_speed(speed):
    # the car's file, the speed as a column: the identifiable quantities within 1 %
    driver = _driver(1)
    run = _drive(driver, speed, sensors=False)
    result = fit(run, FitSettings(vehicle=COMPACT, observer_draws=NOISE_FREE),
                 truth=driver.values)
    assert result.refusal is None
    assert result.reference_speed == speed
    assert 'K_r' in result.identifiability.unidentifiable_names
    errors = dict(result.combination_relative_error)
    errors.update({n: result.relative_error[n] for n in ('T_I', 'T_L')})
    assert max(abs(e) for e in errors.values()) < 0.01, errors


def test_a_speed_the_model_was_not_told_is_wrong_and_the_told_one_is_right():
    # the case: a drive at 15 m/s fitted with the 25 m/s model is far off;
    # with its speed it is right
    driver = _driver(2, VehicleParameters(), speeds=(12.0, 28.0))
    run = _drive(driver, 15.0, vehicle=VehicleParameters(), sensors=False)
    truth = identifiable_combinations(driver.values, 15.0)
    told = fit(run, FitSettings(observer_draws=NOISE_FREE))
    assert told.reference_speed == 15.0
    untold = fit(run.replace(speed=None), FitSettings(observer_draws=NOISE_FREE))
    gkc = [c['value'] for c in told.combinations if c['name'] == 'G*K_c'][0]
    assert abs(gkc / truth['G*K_c'] - 1) < 0.01
    wrong = identifiable_combinations(untold.parameters, 15.0)['G*K_c']
    assert abs(wrong / truth['G*K_c'] - 1) > 0.1


@pytest.mark.parametrize('seed, sensors', [(4, ()), (6, ('yaw_rate',))])
def test_a_varying_speed_separates_all_seven(seed, sensors):
    # 10 to 30 m/s: K_p, K_c and K_r separate; noise-free, all seven within 2 %.
    # (Seed 3 draws T_L = 1.002 T_I: a lead-lag that cancels leaves T_I and T_L
    # individually weakly determined, which the fit says -- 0.6 % standard errors
    # noise-free, 39 % with the yaw rate and refused -- rather than a miss.)
    driver = _driver(seed)
    t = np.arange(6000) * 0.01
    speed = 20.0 + 9.5 * np.sin(2 * np.pi * t / 45.0)          # |a| <= 1.33 m/s^2
    run = _drive(driver, speed)
    result = fit(run, FitSettings(vehicle=COMPACT, sensors=sensors, observer_draws=NOISE_FREE),
                 truth=driver.values)
    assert result.refusal is None
    assert result.identifiability.unidentifiable_names == []
    assert set(result.sensors) == {'lateral_error', *sensors}
    assert result.speed_range[0] < 11.0 and result.speed_range[1] > 29.0
    worst = max(abs(e) for e in result.relative_error.values())
    assert worst < 0.02, result.relative_error
    assert all(result.std[n] is not None for n in result.parameter_names)


def test_slow_samples_are_excluded_and_counted():
    driver = get_driver('relaxed')      # keeps the lane down to 1 m/s
    t = np.arange(6000) * 0.01
    speed = np.where(t < 10.0, 2.0 + 1.8 * t, 20.0)        # from 2 m/s to 20 m/s by 10 s
    run = _drive(driver, speed, vehicle=VehicleParameters(), sensors=False)
    result = fit(run, FitSettings(observer_draws=NOISE_FREE), truth=driver.values)
    slow = int(np.sum(speed < FitSettings().min_speed))
    assert result.excluded_samples == slow
    assert result.n_samples == 6000 - slow
    crawling = run.replace(speed=np.full(6000, 1.0))
    with pytest.raises(InputDataError, match='slower than the minimum speed'):
        fit(crawling, FitSettings())


@pytest.mark.parametrize('bad, message', [(np.nan, 'NaN'), (-3.0, 'negative')])
def test_bad_speeds_are_refused(bad, message):
    run = closed_loop_run('smooth', 'curvy-road', 20.0)
    speed = np.full(len(run), 25.0)
    speed[500] = bad
    with pytest.raises(InputDataError, match=message):
        fit(run.replace(speed=speed), FitSettings())


def test_the_thesis_method_at_a_varying_speed_separates_all_seven():
    # the identification structure at each interval's speed (the GA's population on a
    # speed grid): its own noise-free response at 17-23 m/s gives back all seven
    from steer_model.lpv import discretize_varying, lsim_varying, speed_basis
    driver = get_driver('smooth')
    run = closed_loop_run('smooth', 'curvy-road-speed', 50.0)
    assert np.ptp(run.speed) > 4.0
    basis = speed_basis(lambda v: build_system(driver.values, v, 'full', 'ident'),
                        VehicleParameters())
    outputs = lsim_varying(discretize_varying(basis, run.speed, run.dt),
                           np.column_stack([run.curvature, run.lateral_error]))
    data = run.replace(torque=outputs[:, 0], wheel_angle=outputs[:, 1])
    result = fit(data, FitSettings(method='thesis', population=60, generations=20,
                                   initial_state='zero'), truth=driver.values)
    assert result.identifiability.unidentifiable_names == []
    assert result.speed_range == (float(run.speed.min()), float(run.speed.max()))
    assert result.reference_speed == pytest.approx(float(np.mean(run.speed)))
    assert max(abs(e) for e in result.relative_error.values()) < 1e-3, result.relative_error


def _growth(result):
    # the largest factor by which the observer's error widens a standard error
    return max(g for g in result.observer_growth.values() if g is not None)


def test_wind_ahead_of_the_centre_of_gravity_needs_the_yaw_sensors():
    # Gusts 0.3 m ahead of the CG turn the car as well as push it. From the lateral
    # error alone the observer cannot tell the push from the turn: the default prior
    # (a yaw moment may act) says so -- standard errors well above the torque's bound,
    # or a refusal that names the yaw-rate sensor. With the yaw rate and the heading
    # error it is the bound again.
    driver = _driver(8)
    run, _ = remnant_drive(driver, 0.15, 1200.0, duration=120.0, seed=8, vehicle=COMPACT,
                           wind_lever_arm=0.3, speed=20.0, sensors=True)
    blind = fit(run, FitSettings(vehicle=COMPACT, sensors=()), truth=driver.values)
    assert blind.sensors == ('lateral_error',)
    assert _growth(blind) > 1.5
    assert blind.refusal is None or 'yaw-rate' in blind.refusal
    seen = fit(run, FitSettings(vehicle=COMPACT, sensors=('yaw_rate', 'heading_error')),
               truth=driver.values)
    assert seen.refusal is None and _growth(seen) < 1.1
    std = {c['name']: c['std'] for c in seen.combinations}
    assert std['G*K_c'] < min(c['std'] for c in blind.combinations if c['name'] == 'G*K_c')


def test_a_warm_start_carries_the_observer_covariance():
    # the draws are the global fit's cost: a warm start a window later reuses them, scaled
    # by the window lengths; with other sensors it draws its own
    driver = _driver(8)
    run, _ = remnant_drive(driver, 0.15, 1200.0, duration=50.0, seed=8, vehicle=COMPACT,
                           wind_lever_arm=0.3, speed=20.0, sensors=True)
    settings = FitSettings(vehicle=COMPACT, sensors=('yaw_rate',))
    first = fit(run.slice(0, 3000), settings)
    later = fit(run.slice(1000, 5000), settings, initial=first)
    assert later.kind == 'warm_start'
    assert np.allclose(later.observer_covariance, first.observer_covariance * 3000 / 4000)
    other = fit(run.slice(1000, 5000), settings.replace(sensors=('yaw_rate', 'heading_error')),
                initial=first)
    assert not np.allclose(other.observer_covariance, later.observer_covariance)
