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


# ---------------------------------------------------------------- the warm refit's fast paths

def _noisy_inputs(n=2000, dt=0.01, seed=8):
    from steer_model.io import SignalTable
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    return SignalTable(t=t, curvature=0.002 * np.sin(0.2 * t) + 1e-5 * rng.standard_normal(n),
                       lateral_error=0.1 * np.sin(0.3 * t), wheel_angle=0.05 * np.sin(0.4 * t)
                       + 1e-3 * rng.standard_normal(n), torque=np.sin(0.4 * t),
                       speed=20.0 + 5.0 * np.sin(0.1 * t) + 0.05 * rng.standard_normal(n))


def test_smoothing_the_inputs_together_is_the_plain_smoother_of_each():
    # input_noise._wiener_apply: scipy.fft over the inputs of a window at once; the plain
    # way is numpy.fft on each extended signal alone
    from steer_estimator.input_noise import _wiener_plan, smooth_inputs, white_floor, \
        wiener_smooth
    data = _noisy_inputs()
    smoothed, noise = smooth_inputs(data, 0.01)
    assert set(noise.smoothed()) == {'curvature', 'wheel_angle', 'speed'}
    for name in noise.smoothed():
        x = getattr(data, name)
        std = white_floor(x, 0.01)
        extended, gain, trend = _wiener_plan(x, 0.01, std)
        n = x.size
        plain = np.fft.irfft(np.fft.rfft(extended) * gain, extended.size)[n - 1:2 * n - 1] + trend
        scale = np.abs(plain).max()
        np.testing.assert_allclose(getattr(smoothed, name), plain, rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(wiener_smooth(x, 0.01, std), plain, rtol=0,
                                   atol=1e-13 * scale)


def test_relative_singular_values_by_qr_are_the_svds():
    from steer_estimator.excitation import _relative_singular_values, hankel_matrix
    rng = np.random.default_rng(9)
    x, y = np.cumsum(rng.standard_normal((2, 3000)), axis=1)
    for matrix in (hankel_matrix(x, 8), np.vstack([hankel_matrix(x, 8), hankel_matrix(y, 8)])):
        plain = np.linalg.svd(matrix, compute_uv=False)
        np.testing.assert_allclose(_relative_singular_values(matrix), plain / plain[0],
                                   rtol=0, atol=1e-15)
    assert np.array_equal(_relative_singular_values(np.zeros((3, 40))), np.zeros(3))


def test_compressed_least_squares_has_the_normal_equations_of_the_full():
    from steer_estimator.closed_loop import compress_least_squares
    rng = np.random.default_rng(10)
    J = rng.standard_normal((900, 7)) * np.logspace(0, 4, 7)
    for f in (rng.standard_normal(900), J @ rng.standard_normal(7)           # outside, inside
              + 1e-9 * rng.standard_normal(900), np.zeros(900)):
        reduced = compress_least_squares(J, f)
        assert reduced.shape == (8, 7)
        f_reduced = np.zeros(8)
        f_reduced[7] = np.linalg.norm(f)
        np.testing.assert_allclose(reduced.T @ reduced, J.T @ J, rtol=1e-13,
                                   atol=1e-13 * np.abs(J.T @ J).max())
        np.testing.assert_allclose(reduced.T @ f_reduced, J.T @ f, rtol=0,
                                   atol=1e-12 * max(np.abs(J.T @ f).max(), 1e-300))


@pytest.mark.parametrize('joint', [False, True])
def test_levenberg_marquardt_compressed_takes_the_steps_of_least_squares(joint, monkeypatch):
    # closed_loop.minpack_lm: leastsq (MINPACK's lmder, as least_squares(method='lm') runs
    # it) is least_squares' result exactly; the compressed system gives it to rounding
    import scipy.optimize

    from steer_estimator import closed_loop
    window = _window(True, decimation=1)
    z0 = window.initial_coefficients(0.5, 0.05, {n: 1e-3 for n in window.search_names})
    ar0 = NoiseModel.fit(window.evaluate(z0).error[window.skip:], 4).coefficients
    options = dict(gtol=1e-8, ftol=1e-10, xtol=1e-10, step=1e-6)
    z, ar, info = closed_loop._lm(window, z0, ar0, joint, None, **options, compress=True)
    z_full, ar_full, info_full = closed_loop._lm(window, z0, ar0, joint, None, **options,
                                                 compress=False)
    np.testing.assert_allclose(z, z_full, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ar, ar_full, rtol=1e-9, atol=1e-9)
    assert info['function_evaluations'] == info_full['function_evaluations'] > 2
    assert info['cost'] == pytest.approx(info_full['cost'], rel=1e-12)

    calls = []

    def least_squares(fun, x0, jac, gtol, ftol, xtol, max_nfev):
        solution = scipy.optimize.least_squares(fun, x0, jac=jac, method='lm', gtol=gtol,
                                                ftol=ftol, xtol=xtol, max_nfev=max_nfev)
        calls.append(solution)
        return solution.x, int(solution.nfev), int(solution.status), str(solution.message)

    monkeypatch.setattr(closed_loop, 'minpack_lm', lambda fun, jac, x0, gtol, ftol, xtol,
                        max_nfev, compress: least_squares(fun, x0, jac, gtol, ftol, xtol,
                                                          max_nfev))
    z_plain, ar_plain, info_plain = closed_loop._lm(window, z0, ar0, joint, None, **options)
    assert calls
    np.testing.assert_array_equal(z_full, z_plain)
    np.testing.assert_array_equal(ar_full, ar_plain)
    for key in ('function_evaluations', 'status', 'message', 'cost'):
        assert info_full[key] == info_plain[key]


def test_the_observer_s_speed_table_gives_what_a_cold_one_does(monkeypatch):
    from steer_model import observer
    data = _noisy_inputs(3000)
    vehicle = VehicleParameters()

    def near_angle(table):
        return observer.VehicleObserver(vehicle, 0.01).smooth(
            table.wheel_angle, table.curvature, table.lateral_error, table.speed).near_angle

    observer._SPEED_CACHE.clear()
    cold = near_angle(data.slice(500, 3000))
    observer._SPEED_CACHE.clear()
    near_angle(data.slice(0, 2000))                       # part of the speeds known
    np.testing.assert_array_equal(near_angle(data.slice(500, 3000)), cold)
    np.testing.assert_array_equal(near_angle(data.slice(500, 3000)), cold)   # all known
    monkeypatch.setattr(observer, '_SPEED_CACHE_SIZE', 50)                # a full table
    observer._SPEED_CACHE.clear()
    near_angle(data.slice(0, 1000))
    np.testing.assert_array_equal(near_angle(data.slice(500, 3000)), cold)
    for speeds, matrices in observer._SPEED_CACHE.values():       # sorted, one row each
        assert np.all(np.diff(speeds) > 0) and all(m.shape[0] == speeds.size for m in matrices)


def test_the_closed_loop_response_at_a_changing_speed_is_that_of_every_input():
    # closed_loop_response discretizes the road's input alone (the others are zero)
    from steer_model.lpv import discretize_varying, lsim_varying, speed_basis
    from steer_model.observer import VehicleObserver
    from steer_model.statespace import build_system, CLOSED_INPUT_HOLD

    from steer_estimator.closed_loop import (_first_input, _RESPONSE_SPEED_QUANTUM,
                                             closed_loop_response)
    data = _noisy_inputs(3000)
    vehicle = VehicleParameters()
    parameters = {'K_p': 0.5, 'K_c': 2.4, 'T_I': 0.37, 'T_L': 2.1, 'tau_p': 0.1, 'K_r': 1.8,
                  'K_t': 7.4}
    states = VehicleObserver(vehicle, 0.01).smooth(data.wheel_angle, data.curvature,
                                                   data.lateral_error, data.speed)
    y, worst = closed_loop_response(parameters, data.curvature, data.wheel_angle, data.torque,
                                    states, 0.01, 'full', vehicle, data.speed)
    assert y is not None and worst < 0 and np.all(np.isfinite(y))
    basis = speed_basis(lambda v: build_system(parameters, v, 'full', 'closed',
                                               validate=False), vehicle)
    held = np.round(data.speed / _RESPONSE_SPEED_QUANTUM) * _RESPONSE_SPEED_QUANTUM
    u = np.zeros((len(data), 4))
    u[:, 0] = data.curvature
    x0 = np.random.default_rng(11).normal(0.0, 0.01, basis.A[0].shape[0])
    plain = lsim_varying(discretize_varying(basis, held, 0.01, CLOSED_INPUT_HOLD), u, x0)
    fast = lsim_varying(discretize_varying(_first_input(basis), held, 0.01,
                                           CLOSED_INPUT_HOLD[:1]), u[:, :1], x0)
    np.testing.assert_allclose(fast, plain, rtol=0, atol=1e-12 * np.abs(plain).max())
