"""The closed-loop method's fast paths give the numbers of the plain ones (issue 18)."""

import numpy as np
import pytest
import scipy.signal
from steer_model.parameters import VehicleParameters

from steer_estimator.closed_loop import DriverWindow, NoiseModel
from steer_estimator.whitening import fir_from_rest, fir_valid


def _polynomial(order, seed=0):
    rng = np.random.default_rng(seed)
    return np.concatenate([[1.0], rng.normal(0.0, 0.3, order)])


@pytest.mark.parametrize('order', [1, 4, 16])
def test_fir_valid_is_lfilter_from_the_first_full_overlap(order):
    polynomial = _polynomial(order)
    x = np.random.default_rng(1).standard_normal((700, 5))
    for start in (order, order + 9):
        plain = scipy.signal.lfilter(polynomial, [1.0], x, axis=0)[start:]
        fast = fir_valid(polynomial, x, start)
        assert fast.shape == plain.shape and fast.flags['F_CONTIGUOUS']
        np.testing.assert_allclose(fast, plain, rtol=0, atol=1e-14 * np.abs(plain).max())
        np.testing.assert_allclose(fir_valid(polynomial, x[:, 2], start), plain[:, 2],
                                   rtol=0, atol=1e-14 * np.abs(plain).max())
    with pytest.raises(ValueError, match='first full overlap'):
        fir_valid(polynomial, x, order - 1)


def test_fir_from_rest_is_lfilter_along_time():
    polynomial = _polynomial(4, seed=2)
    x = np.random.default_rng(3).standard_normal((3, 400, 7))
    plain = scipy.signal.lfilter(polynomial, [1.0], x, axis=1)
    np.testing.assert_allclose(fir_from_rest(polynomial, x), plain, rtol=0,
                               atol=1e-14 * np.abs(plain).max())
    short = x[:, :3]                      # fewer samples than taps
    np.testing.assert_allclose(fir_from_rest(polynomial, short),
                               scipy.signal.lfilter(polynomial, [1.0], short, axis=1),
                               rtol=0, atol=1e-14)


def test_noise_model_whitens_as_the_polynomial_filter():
    noise = NoiseModel(tuple(_polynomial(16, seed=4)[1:]), 1.0)
    x = np.random.default_rng(5).standard_normal((500, 3))
    plain = scipy.signal.lfilter(noise.polynomial, [1.0], x, axis=0)[noise.order:]
    np.testing.assert_allclose(noise.whiten(x), plain, rtol=0, atol=1e-14 * np.abs(plain).max())


def _window(varying: bool, decimation: int = 4):
    rng = np.random.default_rng(6)
    n, dt = 2400, 0.01
    t = np.arange(n) * dt
    curvature = 0.003 * np.sin(0.3 * t)
    near = 0.05 * np.sin(0.7 * t + 1.0) + 0.02 * np.cumsum(rng.standard_normal(n)) * dt
    wheel = 0.1 * np.sin(0.5 * t) + 0.01 * rng.standard_normal(n)
    torque = 3.0 * near - 5.0 * wheel + 0.2 * rng.standard_normal(n)
    speed = 20.0 + 8.0 * np.sin(2 * np.pi * t / 30.0) if varying else None
    return DriverWindow(curvature, near, wheel, torque, dt, 'full', VehicleParameters(),
                        decimation=decimation, speed=speed)


@pytest.mark.parametrize('varying', [False, True])
def test_profile_costs_are_member_by_member(varying):
    # what ga.MemoizedCosts relies on: a member's cost does not depend on its batch
    window = _window(varying)
    rng = np.random.default_rng(7)
    members = np.column_stack([rng.uniform(0.05, 3.0, 12), rng.uniform(0.001, 0.2, 12)])
    noise = NoiseModel.fit(window.profile_residual(0.5, 0.05), 4)
    for model in (None, noise):
        batch = window.profile_costs(members, model)
        alone = np.concatenate([window.profile_costs(m[None, :], model) for m in members])
        np.testing.assert_array_equal(batch, alone)
        np.testing.assert_array_equal(window.profile_costs(members[::-1], model)[::-1], batch)
