"""Issue 18: the observer's disturbance prior chosen by its own innovation likelihood."""

import dataclasses

import numpy as np
import pytest
from steer_model import get_driver
from steer_model.datasets import remnant_drive
from steer_model.observer import DisturbancePrior, ObserverSettings, VehicleObserver
from steer_model.parameters import VehicleParameters, identifiable_combinations

from steer_estimator import FitSettings, fit
from steer_estimator.closed_loop import FORCE_RATE_GRID, tune_observer

CG_WIND = DisturbancePrior(moment_std=0.0)


def _drive(speed, duration, seed, lateral_noise):
    vehicle = VehicleParameters(V_x=speed)
    run, _ = remnant_drive('smooth', 0.10, 1200.0, duration=duration, seed=seed,
                           vehicle=vehicle, speed=speed)
    noise = lateral_noise * np.random.default_rng([seed, 19]).standard_normal(len(run))
    return run.replace(lateral_error=run.lateral_error + noise), vehicle


def test_log_likelihood_is_the_filters_innovation_likelihood():
    # one measurement: the filtered residual z - e_filtered = (R / S) nu and the filtered
    # variance f = a R / (a + R) of the predicted one a = S - R give nu and S from filter()
    run, vehicle = _drive(15.0, 20.0, 4, 0.01)
    settings = ObserverSettings(lateral_force_rate_std=500.0)
    observer = VehicleObserver(vehicle, 0.01, settings)
    value = observer.log_likelihood(run.wheel_angle, run.curvature, run.lateral_error,
                                    skip=100)
    states = observer.filter(run.wheel_angle, run.curvature, run.lateral_error)
    R = settings.lateral_error_std ** 2
    f = states.std[:, 3] ** 2
    S = f * R / (R - f) + R
    nu = (S / R) * (np.asarray(run.lateral_error) - states.states[:, 3])
    expected = -0.5 * np.sum((np.log(S) + nu ** 2 / S)[100:])
    assert value == pytest.approx(expected, rel=1e-6)


def test_a_noisy_lateral_error_asks_for_a_slower_side_force_than_the_default():
    run, vehicle = _drive(15.0, 60.0, 5, 0.01)
    tuned, info = tune_observer(vehicle, 0.01, ObserverSettings(), run.wheel_angle,
                                run.curvature, run.lateral_error, skip=100)
    assert info['grid'] == list(FORCE_RATE_GRID) and len(info['log_likelihood']) == 6
    rate = info['lateral_force_rate_std']
    assert tuned.lateral_force_rate_std == rate
    assert 100.0 < rate < 3000.0, info
    # the other settings are kept, the lateral error's noise is the measured one
    assert tuned.lateral_error_std == pytest.approx(0.01, rel=0.05)    # its measured floor


def test_observer_tuning_is_validated_and_recorded():
    with pytest.raises(ValueError, match='observer_tuning'):
        FitSettings(observer_tuning='magic')
    assert FitSettings().observer_tuning == 'likelihood'   # with the yaw-moment selection
    assert FitSettings(observer_tuning='likelihood').to_json_dict()['observer_tuning'] == \
        'likelihood'


def test_a_noise_free_drive_is_fitted_as_well_with_the_tuned_observer():
    # the default's noise-free accuracy (test_closed_loop: within 1 %) is kept
    spec = get_driver('smooth')
    run, _ = remnant_drive(spec, 0.0, 1200.0, duration=60.0, seed=3)
    result = fit(run, FitSettings(disturbances=CG_WIND, observer_tuning='likelihood'),
                 truth=spec.values)
    estimate = dict(identifiable_combinations(result.parameters, 25.0))
    true = dict(identifiable_combinations(spec.values, 25.0))
    errors = {n: estimate[n] / true[n] - 1 for n in ('G*K_p', 'G*K_c', 'K_t')}
    errors.update({n: result.parameters[n] / spec.values[n] - 1 for n in ('T_I', 'T_L')})
    assert max(abs(e) for e in errors.values()) < 0.01, errors
    assert result.refusal is None


def test_the_steady_state_likelihood_is_the_full_filters():
    # at a constant speed the covariance recursion stops at the filter's steady state:
    # the same log-likelihood (to 1e-8 relative) as running it to the end, at every rate
    run, vehicle = _drive(25.0, 30.0, 6, 0.01)
    for rate in FORCE_RATE_GRID:
        observer = VehicleObserver(vehicle, 0.01, ObserverSettings(lateral_force_rate_std=rate))
        args = (run.wheel_angle, run.curvature, run.lateral_error)
        steady = observer.log_likelihood(*args, skip=100)
        full = observer.log_likelihood(*args, skip=100, steady_rtol=0.0)
        assert steady == pytest.approx(full, rel=1e-8, abs=1e-3), rate
    # a varying speed has no steady state: the filter runs to the end either way
    speed = np.linspace(20.0, 26.0, len(run))
    observer = VehicleObserver(vehicle, 0.01, ObserverSettings(lateral_force_rate_std=300.0))
    args = (run.wheel_angle, run.curvature, run.lateral_error, speed)
    assert observer.log_likelihood(*args, skip=100) == \
        observer.log_likelihood(*args, skip=100, steady_rtol=0.0)


def test_the_chosen_rate_and_noise_are_recorded_in_the_result_and_its_json():
    run, vehicle = _drive(25.0, 30.0, 7, 0.01)
    common = dict(vehicle=vehicle, disturbances=CG_WIND, sensors=(), population=20,
                  generations=4, seed=1)
    tuned = fit(run, FitSettings(observer_tuning='likelihood', **common))
    plain = fit(run, FitSettings(observer_tuning='none', **common))
    info = tuned.observer_tuning
    assert info is not None and plain.observer_tuning is None
    assert FORCE_RATE_GRID[0] <= info['lateral_force_rate_std'] <= FORCE_RATE_GRID[-1]
    assert info['lateral_force_rate_std'] < 3000.0, info          # a noisy lateral error
    # rounded to a fortieth of a decade, like the measured noise (about the 1 cm added)
    from steer_estimator.closed_loop import TUNING_LOG10_STEP
    for key in ('lateral_force_rate_std', 'lateral_error_std'):
        steps = np.log10(info[key]) / TUNING_LOG10_STEP
        assert steps == pytest.approx(round(steps), abs=1e-9), (key, info)
    assert info['lateral_error_std'] == pytest.approx(0.01, rel=0.1)
    assert len(info['log_likelihood']) == len(info['grid']) == len(FORCE_RATE_GRID)
    document = tuned.to_json_dict()
    assert document['observer_tuning']['lateral_force_rate_std'] == \
        info['lateral_force_rate_std']
    assert plain.to_json_dict()['observer_tuning'] is None


def test_steer_fit_has_an_observer_tuning_flag_and_writes_the_choice(tmp_path, capsys):
    import json

    from steer_model.io import write_signal_csv

    from steer_estimator.cli import main
    run, _ = _drive(25.0, 30.0, 8, 0.01)
    path = tmp_path / 'drive.csv'
    write_signal_csv(path, run)
    fast = ['--population', '20', '--generations', '4', '--repetitions', '1', '--no-progress',
            '--yaw-moment-std', '0']
    documents = {}
    for tuning in ('none', 'likelihood'):
        out = tmp_path / f'{tuning}.json'
        assert main([str(path), *fast, '--observer-tuning', tuning, '--json', str(out)]) == 0, \
            capsys.readouterr().err
        documents[tuning] = json.loads(out.read_text())
        assert documents[tuning]['settings']['observer_tuning'] == tuning
    assert documents['none']['observer_tuning'] is None
    assert 10.0 < documents['likelihood']['observer_tuning']['lateral_force_rate_std'] < 3000.0
    capsys.readouterr()
    assert main([str(path), *fast, '--observer-tuning', 'magic']) == 2      # bad usage
    assert "--observer-tuning: invalid choice: 'magic'" in capsys.readouterr().err


@pytest.mark.parametrize('speed', [12.0, 30.0])
def test_a_noise_free_drive_without_remnant_is_fitted_as_well_with_the_tuned_observer(speed):
    # the compact car, no remnant, no sensor noise (test_speed_and_sensors): with the
    # lateral error's noise assumed at 1 mm the tuned prior (~200 N/sqrt(s)) lagged the
    # gusts and the gains came out 4-8 % high; at its measured floor (0, so 0.1 mm) the
    # identifiable quantities are within 1 %, as with the fixed 10 kN/sqrt(s)
    from steer_model.datasets import closed_loop_run, random_driver
    from steer_model.scenarios import make_scenario
    from steer_model.vehicles import load_vehicle
    compact = load_vehicle('compact-hatchback').parameters
    driver = random_driver(np.random.default_rng([1, 18]), compact, speeds=(10.0, 30.0))
    run = closed_loop_run(driver, signals=make_scenario('mixed-road').sample(60.0, 0.01, 3),
                          vehicle=compact, sensors=False, speed=speed)
    result = fit(run, FitSettings(vehicle=compact, observer_draws=0,
                                  observer_tuning='likelihood'), truth=driver.values)
    assert result.refusal is None
    # the floor measured (a noise-free lateral error punishes any misfit of the model,
    # so the yaw-moment state may win the selection and the untuned prior be kept)
    info = result.observer_tuning
    assert info.get('tuned_lateral_error_std', info['lateral_error_std']) < 2e-4
    errors = dict(result.combination_relative_error)
    errors.update({n: result.relative_error[n] for n in ('T_I', 'T_L')})
    assert max(abs(e) for e in errors.values()) < 0.01, errors


def test_a_fused_sensor_s_noise_is_taken_from_its_measured_floor_too():
    # noise-free, 10 to 30 m/s with the yaw rate (test_speed_and_sensors, seed 6): with
    # the yaw rate's noise assumed at 2 mrad/s the likelihood asked for a 100 N/sqrt(s)
    # prior and the window was refused (T_L to 87 %); at its floor all seven are within 2 %
    from steer_model.datasets import closed_loop_run, random_driver
    from steer_model.scenarios import make_scenario
    from steer_model.vehicles import load_vehicle
    compact = load_vehicle('compact-hatchback').parameters
    driver = random_driver(np.random.default_rng([6, 18]), compact, speeds=(10.0, 30.0))
    t = np.arange(6000) * 0.01
    run = closed_loop_run(driver, signals=make_scenario('mixed-road').sample(60.0, 0.01, 3),
                          vehicle=compact, sensors=True,
                          speed=20.0 + 9.5 * np.sin(2 * np.pi * t / 45.0))
    result = fit(run, FitSettings(vehicle=compact, sensors=('yaw_rate',), observer_draws=0,
                                  observer_tuning='likelihood'), truth=driver.values)
    info = result.observer_tuning
    assert set(info) >= {'lateral_error_std', 'yaw_rate_std'} and 'heading_error_std' not in info
    assert info['yaw_rate_std'] < 1e-4 < ObserverSettings.yaw_rate_std
    assert result.refusal is None
    assert max(abs(e) for e in result.relative_error.values()) < 0.02, result.relative_error


def test_the_online_estimator_has_an_observer_tuning_parameter():
    from steer_estimator.online import ENGINE_OPTION_FIELDS, OnlineConfig
    assert OnlineConfig().fit_settings.observer_tuning == FitSettings().observer_tuning
    assert OnlineConfig(observer_tuning='likelihood').fit_settings.observer_tuning == \
        'likelihood'
    assert 'observer_tuning' not in ENGINE_OPTION_FIELDS      # a parameter of its own
    with pytest.raises(ValueError, match='observer_tuning'):
        OnlineConfig(observer_tuning='magic')


def _compact_drive(seed, wind_lever_arm):
    # a random driver of the compact car at 20 m/s, 10 % remnant, 1.2 kN gusts, with
    # 1 cm of lateral-error and 1 mrad of wheel-angle noise (bench/accuracy_sensors.py)
    from steer_model.datasets import random_driver
    from steer_model.vehicles import load_vehicle
    compact = load_vehicle('compact-hatchback').parameters
    driver = random_driver(np.random.default_rng([seed, 18]), compact, speeds=(10.0, 30.0))
    run, _ = remnant_drive(driver, 0.1, 1200.0, 'mixed-road', duration=60.0, seed=seed,
                           vehicle=compact, wind_lever_arm=wind_lever_arm, speed=20.0,
                           sensors=True)
    rng = np.random.default_rng([seed, 19])
    run = run.replace(lateral_error=run.lateral_error + 0.01 * rng.standard_normal(len(run)),
                      wheel_angle=run.wheel_angle + 1e-3 * rng.standard_normal(len(run)))
    return run, compact


def test_the_likelihood_sees_a_yaw_moment_the_lateral_error_cannot_place():
    # the model selection of 'likelihood': gusts 0.3 m ahead of the centre of gravity
    # give the yaw-moment state a log-likelihood gain of 24-34 (measured, 10 drives), so
    # the untuned prior is kept; the same gusts at the centre of gravity give -15..+10
    # (with noise), so the rate is tuned
    from steer_estimator.closed_loop import MOMENT_EVIDENCE, tuned_observer_settings
    choices = {}
    for arm in (0.3, 0.0):
        run, compact = _compact_drive(0, arm)
        settings = FitSettings(vehicle=compact, observer_tuning='likelihood')
        observer, info = tuned_observer_settings(settings, 0.01, run.wheel_angle,
                                                 run.curvature, run.lateral_error)
        choices[arm] = info['selected']
        if arm:
            assert info['yaw_moment_evidence'] > 2 * MOMENT_EVIDENCE, info
            assert observer == ObserverSettings()          # the untuned prior
            assert info['lateral_force_rate_std'] == ObserverSettings.lateral_force_rate_std
        else:
            assert info['yaw_moment_evidence'] < MOMENT_EVIDENCE / 2, info
            assert observer.lateral_force_rate_std < 3000.0
            assert observer.yaw_moment_model == 'auto'     # no moment state in the fit
        # with a yaw rate fused the moment is a state already: tuned, nothing to select
        sensed, sensed_info = tuned_observer_settings(
            settings, 0.01, run.wheel_angle, run.curvature, run.lateral_error,
            sensors={'yaw_rate': run.yaw_rate})
        assert 'selected' not in sensed_info and sensed.lateral_force_rate_std < 3000.0
    assert choices == {0.3: 'prior', 0.0: 'tuned'}


def test_a_window_judged_to_hold_a_yaw_moment_is_fitted_as_without_tuning():
    run, compact = _compact_drive(0, 0.3)
    common = dict(vehicle=compact, observer_draws=0, sensors=())     # the thesis's signals
    selected = fit(run, FitSettings(observer_tuning='likelihood', **common))
    plain = fit(run, FitSettings(observer_tuning='none', **common))
    assert selected.observer_tuning['selected'] == 'prior'
    assert selected.to_json_dict()['observer_tuning']['selected'] == 'prior'
    assert selected.parameters == pytest.approx(plain.parameters, rel=1e-9)


def test_a_warm_refit_takes_the_tuning_of_the_fit_it_starts_from():
    # the window moved on by a hop is observed as its predecessor was (no second choice:
    # at a changing speed it would cost a warm refit about twice its fit, bench_lpv.py)
    from steer_estimator.closed_loop import tuned_observer_settings
    run, vehicle = _drive(25.0, 40.0, 7, 0.01)
    settings = FitSettings(vehicle=vehicle, disturbances=CG_WIND, sensors=(), population=20,
                           generations=4, seed=1)
    first = fit(run.slice(0, 3000), settings)
    shifted = run.slice(1000, 4000)
    warm = fit(shifted, settings, initial=first)
    chosen = dict(first.observer_tuning)
    assert warm.observer_tuning == dict(chosen, reused=True)
    # ... and fitted with that observer: the same as a warm refit told those settings
    observer = settings.observer or ObserverSettings()
    told = settings.replace(observer_tuning='none', observer=dataclasses.replace(
        observer, lateral_force_rate_std=chosen['lateral_force_rate_std'],
        lateral_error_std=chosen['lateral_error_std']))
    assert warm.parameters == pytest.approx(fit(shifted, told, initial=first).parameters,
                                            rel=1e-9)
    # a record made for other measurements is not taken: the window is tuned anew
    data = {n: getattr(shifted, n) for n in ('wheel_angle', 'curvature', 'lateral_error')}
    _, own = tuned_observer_settings(settings, 0.01, data['wheel_angle'], data['curvature'],
                                     data['lateral_error'])
    _, other = tuned_observer_settings(
        settings, 0.01, data['wheel_angle'], data['curvature'], data['lateral_error'],
        previous=dict(chosen, yaw_rate_std=2e-3))
    assert 'reused' not in other and other == own
