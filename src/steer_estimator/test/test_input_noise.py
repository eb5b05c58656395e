"""Sensor noise on the driver's inputs: measured, smoothed, and what it did to the fit."""

import numpy as np
import pytest
from steer_model.datasets import remnant_drive
from steer_model.observer import DisturbancePrior

from steer_estimator.estimation import FitSettings, fit, steady_speed
from steer_estimator.input_noise import smooth_inputs, white_floor, wiener_smooth

DT = 0.01


def _signal(n=6000):
    t = np.arange(n) * DT
    return 0.05 * np.sin(0.5 * t) + 0.02 * np.sin(2.1 * t + 1.0) + 0.01 * np.sin(5.0 * t)


@pytest.mark.parametrize('std', [1e-4, 1e-3, 5e-3])
def test_the_white_floor_is_measured_and_smoothed_away(std):
    clean = _signal()
    noisy = clean + std * np.random.default_rng(1).standard_normal(clean.size)
    floor = white_floor(noisy, DT)
    assert floor == pytest.approx(std, rel=0.1)
    smoothed = wiener_smooth(noisy, DT, floor)
    assert np.std(smoothed - clean) < 0.35 * std
    # the window's ends are not pulled away (point-symmetric extension)
    assert np.max(np.abs(smoothed - clean)[:50]) < 3.0 * std
    assert np.max(np.abs(smoothed - clean)[-50:]) < 3.0 * std


def test_a_signal_without_white_noise_is_left_as_it_is():
    # a falling spectrum is a signal, not a sensor's floor: noise-free data stay exact
    run, _ = remnant_drive('smooth', 0.1, 1200.0, duration=30.0, seed=1)
    for name in ('curvature', 'wheel_angle'):
        assert white_floor(getattr(run, name), DT) == 0.0
    same, noise = smooth_inputs(run, DT)
    assert noise.smoothed() == ()
    assert np.array_equal(same.wheel_angle, run.wheel_angle)
    assert np.array_equal(wiener_smooth(run.curvature, DT, 0.0), run.curvature)
    assert white_floor(np.ones(100), DT) == 0.0          # too short to tell


def test_a_steady_speed_with_sensor_noise_is_a_constant_speed():
    run, _ = remnant_drive('smooth', 0.1, 1200.0, duration=20.0, seed=1)
    rng = np.random.default_rng(2)
    noisy = run.replace(speed=25.0 + 0.05 * rng.standard_normal(len(run)))
    steady = steady_speed(noisy, FitSettings())
    assert np.all(steady.speed == np.mean(noisy.speed))
    ramp = run.replace(speed=np.linspace(20.0, 25.0, len(run)))
    assert steady_speed(ramp, FitSettings()) is ramp
    with pytest.raises(ValueError, match='speed_tolerance'):
        FitSettings(speed_tolerance=-0.1)


def test_wheel_angle_noise_no_longer_biases_the_gains():
    # 1 mrad of white noise on the wheel angle (a steering-angle sensor): used as
    # measured, the regression on it is attenuated (errors in variables); smoothed,
    # the gains are those of the noise-free drive to within a fraction of a sigma
    run, _ = remnant_drive('smooth', 0.2, 1200.0, duration=60.0, seed=1)
    noise = 1e-3 * np.random.default_rng(3).standard_normal(len(run))
    noisy = run.replace(wheel_angle=run.wheel_angle + noise)
    settings = FitSettings(seed=0, disturbances=DisturbancePrior(moment_std=0.0))
    clean = fit(run, settings)
    raw = fit(noisy, settings.replace(smooth_inputs=False))
    smoothed = fit(noisy, settings)
    assert smoothed.input_noise['wheel_angle'] == pytest.approx(1e-3, rel=0.1)
    assert clean.input_noise['wheel_angle'] == 0.0
    for name in ('G*K_p', 'G*K_c', 'K_t'):
        value = {r: {c['name']: c for c in f.combinations}[name]
                 for r, f in (('clean', clean), ('raw', raw), ('smoothed', smoothed))}
        sigma = value['clean']['std']
        assert abs(value['raw']['value'] - value['clean']['value']) > 2.0 * sigma, name
        assert abs(value['smoothed']['value'] - value['clean']['value']) < 1.0 * sigma, name


@pytest.mark.parametrize('samples, segment', [(6000, 256), (5999, 256), (256, 256), (777, 33)])
def test_welch_density_is_scipys_welch(samples, segment):
    import scipy.signal
    from steer_estimator.input_noise import welch_density
    x = np.cumsum(np.random.default_rng(samples).standard_normal(samples))
    frequency, power = scipy.signal.welch(x, fs=100.0, nperseg=segment)
    fast_frequency, fast_power = welch_density(x, 0.01, segment)
    np.testing.assert_array_equal(fast_frequency, frequency)
    np.testing.assert_allclose(fast_power, power, rtol=0, atol=1e-14 * power.max())
