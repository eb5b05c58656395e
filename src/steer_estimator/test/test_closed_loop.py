"""The closed-loop method: noise model, regressors, recovery, honest uncertainty, refusals."""

import json

import numpy as np
import pytest
import scipy.signal
from steer_model import build_system, discretize, get_driver, lsim
from steer_model.datasets import closed_loop_run, remnant_drive
from steer_model.observer import DisturbancePrior, VehicleObserver
from steer_model.parameters import identifiable_combinations
from steer_model.datasets import random_driver

from steer_estimator import FitSettings, fit, predict
from steer_estimator.closed_loop import (DriverWindow, NoiseModel, innovation_whiteness,
                                         regressor_system)
from steer_estimator.estimation import _closed_loop_refusal

V_X = 25.0
# These drives' wind acts at the centre of gravity (remnant_drive's default), and the
# lateral error is the only vehicle signal: the fits are told so (no yaw moment).
CG_WIND = DisturbancePrior(moment_std=0.0)
QUANTITIES = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L')


def _quantities(parameters):
    values = dict(identifiable_combinations(parameters, V_X))
    values.update(T_I=parameters['T_I'], T_L=parameters['T_L'])
    return values


def _errors_and_z(result, truth):
    estimate, true = _quantities(result.parameters), _quantities(truth)
    std = {c['name']: c['std'] for c in result.combinations}
    std.update(T_I=result.std['T_I'], T_L=result.std['T_L'])
    return ({n: estimate[n] / true[n] - 1 for n in QUANTITIES},
            {n: (estimate[n] - true[n]) / std[n] for n in QUANTITIES})


# --- the noise model ----------------------------------------------------------------------

def test_noise_model_recovers_an_ar_process_and_whitens_it():
    rng = np.random.default_rng(3)
    a = [-1.6, 0.8]
    e = rng.standard_normal(20000)
    v = scipy.signal.lfilter([1.0], [1.0, *a], e)
    model = NoiseModel.fit(v, 2)
    np.testing.assert_allclose(model.coefficients, a, atol=0.02)
    assert model.innovation_variance == pytest.approx(1.0, rel=0.03)
    innovations = model.whiten(v)
    assert innovations.size == v.size - 2
    assert innovation_whiteness(innovations, fitted=2)['white']
    assert not innovation_whiteness(v)['white']
    assert innovation_whiteness(v)['std_inflation'] > 1.5


def test_noise_model_of_the_simulators_remnant_needs_a_high_order():
    # White noise through a 2 Hz Butterworth low-pass at 100 Hz: AR(32) whitens it,
    # AR(4) does not (what the closed-loop method's default order rests on).
    from steer_model.scenarios import remnant_torque
    remnant = remnant_torque(np.arange(6000) * 0.01, 1.0, 2.0, np.random.default_rng(1))
    low = innovation_whiteness(NoiseModel.fit(remnant, 4).whiten(remnant), fitted=4)
    high = innovation_whiteness(NoiseModel.fit(remnant, 32).whiten(remnant), fitted=32)
    assert high['max_abs_autocorrelation'] < 0.1 < low['max_abs_autocorrelation']


def test_noise_floor_bounds_the_whitening_gain():
    remnant = scipy.signal.lfilter(*scipy.signal.butter(2, 0.04),
                                   np.random.default_rng(2).standard_normal(6000))
    free = NoiseModel.fit(remnant, 16)
    floored = NoiseModel.fit(remnant, 16, floor_variance=1e-3 * np.var(remnant))
    nyquist = np.array([(-1.0) ** k for k in range(17)])
    assert abs(floored.polynomial @ nyquist) < 0.3 * abs(free.polynomial @ nyquist)


def test_noise_model_is_minimum_phase_and_refuses_short_data():
    rng = np.random.default_rng(5)
    model = NoiseModel.fit(rng.standard_normal(500).cumsum(), 8)
    assert np.all(np.abs(np.roots(model.polynomial)) < 1.0)
    with pytest.raises(ValueError, match='too few'):
        NoiseModel.fit(rng.standard_normal(20), 8)
    # a residual with NaN in it is refused in words (np.roots would raise
    # LinAlgError('Array must not contain infs or NaNs'))
    residual = rng.standard_normal(500)
    residual[7] = np.nan
    with pytest.raises(ValueError, match='1 non-finite sample') as refused:
        NoiseModel.fit(residual, 8)
    assert not isinstance(refused.value, np.linalg.LinAlgError)


# --- regressors and the Jacobian ------------------------------------------------------------

def test_regressors_combine_into_the_drivers_torque_exactly():
    # superposition: T = G K_p r_far - (G K_c / V)[(T_L/T_I) r_near + (1 - T_L/T_I) r_lag]
    #                    - K_t r_wheel, the driver alone from a zero state
    params = get_driver('tight').values
    run = closed_loop_run('tight', 'curvy-road', 20.0)
    rng = np.random.default_rng(0)
    near = run.lateral_error / 5.0 + 0.01 * rng.standard_normal(len(run)).cumsum() * 0.01
    inputs = np.column_stack([run.curvature, near, run.wheel_angle])
    window = DriverWindow(run.curvature, near, run.wheel_angle, run.torque, 0.01, 'full')
    z = window.search_vector(params)
    regressors, _ = window.regressors([params['T_I']], [params['tau_p']])
    alone = discretize(build_system(params, structure='driver_only'), 0.01, 'foh')
    expected = lsim(alone, inputs)[:, 0]
    np.testing.assert_allclose(regressors[0] @ window.coefficients(z).beta, expected,
                               rtol=1e-9, atol=1e-12 * np.abs(expected).max())
    assert regressor_system([0.5], [0.05], window.vehicle).A.shape == (1, 8, 8)


def test_whitened_regressors_are_the_regressors_of_the_whitened_inputs():
    run, _ = remnant_drive('smooth', 0.2, 1200.0, duration=20.0, seed=1)
    states = VehicleObserver().smooth(run.wheel_angle, run.curvature, run.lateral_error)
    window = DriverWindow(run.curvature, states.near_angle, run.wheel_angle, run.torque, 0.01)
    noise = NoiseModel.fit(window.profile_residual(0.6, 0.07), 16)
    plain, _ = window.regressors([0.6, 0.3], [0.07, 0.02])
    whitened, _ = window.regressors([0.6, 0.3], [0.07, 0.02], noise)
    np.testing.assert_allclose(whitened, scipy.signal.lfilter(noise.polynomial, [1.0], plain,
                                                              axis=1),
                               rtol=1e-6, atol=1e-6 * np.abs(plain).max())


def test_repeated_points_give_the_same_numbers_as_a_fresh_window():
    # evaluate keeps the last point (Levenberg-Marquardt asks for the residual, then
    # the Jacobian there); what it returns must not depend on what was asked before
    run, _ = remnant_drive('relaxed', 0.15, 1200.0, duration=20.0, seed=2)
    states = VehicleObserver().smooth(run.wheel_angle, run.curvature, run.lateral_error)
    args = (run.curvature, states.near_angle, run.wheel_angle, run.torque, 0.01)
    used = DriverWindow(*args)
    z = used.search_vector(get_driver('relaxed').values)
    ar = np.array(NoiseModel.fit(used.profile_residual(0.37, 0.09), 6).coefficients)
    for point, noise, step in ((z, ar, 1e-6), (z, ar, 1e-4), (z + 0.01, ar, 1e-6),
                               (z + 0.01, (), 1e-6), (z, ar, 1e-6)):
        used.evaluate(point, noise)
        repeated = used.evaluate(point, noise, jacobian=True, step=step)
        fresh = DriverWindow(*args).evaluate(point, noise, jacobian=True, step=step)
        for name in ('innovations', 'error', 'nuisance', 'jacobian', 'nuisance_whitened'):
            np.testing.assert_array_equal(getattr(repeated, name), getattr(fresh, name))
        np.testing.assert_array_equal(used.simulate_torque(point, fresh.nuisance),
                                      DriverWindow(*args).simulate_torque(point, fresh.nuisance))


def test_jacobian_matches_finite_differences():
    run, _ = remnant_drive('relaxed', 0.15, 1200.0, duration=20.0, seed=2)
    states = VehicleObserver().smooth(run.wheel_angle, run.curvature, run.lateral_error)
    window = DriverWindow(run.curvature, states.near_angle, run.wheel_angle, run.torque, 0.01)
    z = window.search_vector(get_driver('relaxed').values) + 0.03
    ar = np.array(NoiseModel.fit(window.profile_residual(0.37, 0.09), 6).coefficients)
    evaluation = window.evaluate(z, ar, jacobian=True, step=1e-7)
    x = np.concatenate([z, ar])
    numeric = np.empty_like(evaluation.jacobian)
    for j in range(x.size):
        step = np.zeros_like(x)
        step[j] = 1e-6
        plus = window.evaluate((x + step)[:z.size], (x + step)[z.size:]).innovations
        minus = window.evaluate((x - step)[:z.size], (x - step)[z.size:]).innovations
        numeric[:, j] = (plus - minus) / 2e-6
    # the nuisance span is projected out of both; Kaufman's variable projection drops
    # the derivative of the projection itself, which shows in the T_I column (the
    # nuisance mode exp(-t/T_I) moves with it): a few percent there, exact elsewhere
    relative = (np.linalg.norm(numeric - evaluation.jacobian, axis=0)
                / np.linalg.norm(numeric, axis=0))
    assert relative[window.search_names.index('T_I')] < 0.05, relative
    assert np.delete(relative, window.search_names.index('T_I')).max() < 1e-3, relative


# --- recovery and honest uncertainty -----------------------------------------------------------

@pytest.mark.parametrize('driver', ['smooth', 'tight', 'random'])
def test_noise_free_closed_loop_drives_within_one_percent(driver):
    spec = random_driver(np.random.default_rng(21)) if driver == 'random' else get_driver(driver)
    run, _ = remnant_drive(spec, 0.0, 1200.0, duration=60.0, seed=3)
    result = fit(run, FitSettings(disturbances=CG_WIND), truth=spec.values)
    errors, _ = _errors_and_z(result, spec.values)
    assert max(abs(e) for e in errors.values()) < 0.01, errors
    assert result.vaf['torque'] > 99.9 and result.refusal is None
    assert result.method == 'closed-loop' and result.stable
    assert {'K_p', 'K_c', 'K_r'} == set(result.identifiability.unidentifiable_names)


def test_a_four_minute_window_with_the_lateral_error_alone_is_fitted(monkeypatch):
    # Issue 18: the thesis car is neutral steer; with the lateral error as the only
    # vehicle signal the observer's smoother was NaN from 234 s on at 25 m/s (140 s at
    # 15 m/s), and every fit of such a window (the online estimator's blocks are 240 s)
    # failed with LinAlgError('Array must not contain infs or NaNs') from the noise model
    from steer_model import observer as observer_module
    spec = get_driver('smooth')
    run, _ = remnant_drive(spec, 0.0, 1200.0, duration=240.0, seed=3)
    result = fit(run, FitSettings(disturbances=CG_WIND), truth=spec.values)
    errors, _ = _errors_and_z(result, spec.values)
    assert max(abs(e) for e in errors.values()) < 0.01, errors
    assert result.refusal is None and result.vaf['torque'] > 99.9
    # were the observer to break down all the same, the fit says why
    monkeypatch.setattr(observer_module, 'YAW_RATE_FLOOR', 0.0)
    with pytest.raises(ValueError, match='observer.s smoother did not give finite') as refused:
        fit(run, FitSettings(disturbances=CG_WIND))
    assert not isinstance(refused.value, np.linalg.LinAlgError)


@pytest.fixture(scope='module')
def remnant_fits():
    """Six drives: two named profiles and a random driver, remnant 10 and 20 %, wind."""
    fits = []
    for seed, (name, share) in enumerate([('smooth', 0.1), ('tight', 0.2), ('random', 0.1),
                                          ('stiff', 0.2), ('relaxed', 0.1), ('random', 0.2)]):
        spec = (random_driver(np.random.default_rng([seed, 5])) if name == 'random'
                else get_driver(name))
        run, truth = remnant_drive(spec, share, 1200.0, duration=60.0, seed=seed)
        fits.append((spec, truth, fit(run, FitSettings(disturbances=CG_WIND), truth=spec.values)))
    return fits


def test_remnant_and_wind_estimates_lie_within_their_uncertainty(remnant_fits):
    z_scores = []
    for spec, truth, result in remnant_fits:
        assert truth.remnant_share > 0.09
        errors, z = _errors_and_z(result, spec.values)
        z_scores += list(z.values())
        assert max(abs(v) for v in z.values()) < 4.0, (spec.values, errors, z)
        assert result.whiteness['std_inflation'] < 1.5       # the AR(32) model whitens
    # the 2-sigma intervals hold the truth (Monte Carlo coverage: >= 70 %)
    assert np.mean(np.abs(z_scores) <= 2.0) >= 0.7


def test_remnant_estimates_are_informative_and_unbiased_on_average(remnant_fits):
    errors = np.array([list(_errors_and_z(r, s.values)[0].values())
                       for s, _, r in remnant_fits])
    assert np.median(np.abs(errors)) < 0.08
    assert abs(np.mean(errors)) < 0.06
    for _, _, result in remnant_fits:
        for combination in result.combinations:
            assert combination['std'] < 0.3 * combination['value']


def test_the_thesis_method_is_biased_on_the_same_drive():
    spec = get_driver('smooth')
    run, _ = remnant_drive(spec, 0.2, 1200.0, duration=60.0, seed=0)
    closed = fit(run, FitSettings(disturbances=CG_WIND), truth=spec.values)
    thesis = fit(run, FitSettings(method='thesis', population=60, generations=20,
                                  initial_state='estimate'), truth=spec.values)
    worst = {name: max(abs(e) for e in r.combination_relative_error.values())
             for name, r in (('closed', closed), ('thesis', thesis))}
    assert worst['thesis'] > 0.25 and worst['thesis'] > 2 * worst['closed'], worst
    assert thesis.method == 'thesis' and thesis.vaf_closed_loop is None


def test_warm_start_uses_the_noise_model_and_agrees_with_the_global_fit():
    spec = get_driver('tight')
    run, _ = remnant_drive(spec, 0.15, 1200.0, duration=80.0, seed=4)
    first = fit(run.slice(0, 6000), FitSettings(disturbances=CG_WIND), truth=spec.values)
    second = run.slice(2000, 8000)
    warm = fit(second, FitSettings(disturbances=CG_WIND), initial=first, truth=spec.values)
    cold = fit(second, FitSettings(disturbances=CG_WIND), truth=spec.values)
    assert warm.kind == 'warm_start' and warm.ga_history is None
    # the same basin: costs within 2 %, the quantities within two standard errors
    assert warm.cost < 1.02 * cold.cost
    for combination, other in zip(warm.combinations, cold.combinations):
        assert abs(combination['value'] - other['value']) < 2 * other['std'], combination
    assert warm.wall_time < cold.wall_time


def test_predict_gives_the_driver_model_and_the_closed_loop_response():
    spec = get_driver('smooth')
    run, _ = remnant_drive(spec, 0.0, 0.0, 'curvy-road', duration=30.0, seed=1)
    result = fit(run, FitSettings(disturbances=CG_WIND), truth=spec.values)
    predicted = predict(result.parameters, run, FitSettings(disturbances=CG_WIND),
                        result.initial_state)
    skip = 100
    assert np.all(np.isnan(predicted.torque[:skip]))
    from steer_estimator.metrics import vaf
    assert vaf(run.torque[skip:], predicted.torque[skip:]) > 99.9
    # no wind, no remnant: the fitted driver in closed loop reproduces the drive
    assert vaf(run.wheel_angle, predicted.wheel_angle) > 99.0
    assert vaf(run.lateral_error, predicted.lateral_error) > 99.0
    assert min(result.vaf_closed_loop.values()) > 99.0
    json.dumps(result.to_json_dict(), allow_nan=False)


# --- what the estimator refuses ----------------------------------------------------------------

def test_a_short_window_at_high_remnant_does_not_determine_the_driver():
    run, _ = remnant_drive('relaxed', 0.3, 0.0, 'curvy-road', duration=12.0, seed=6)
    result = fit(run, FitSettings(disturbances=CG_WIND))
    assert result.refusal is not None and 'does not determine the driver' in result.refusal


def _refusal(worst=-0.5, inflation=1.0, torque_vaf=80.0, relative=0.05, settings=None):
    settings = settings or FitSettings(disturbances=CG_WIND)

    class Report:
        combinations = [{'name': 'G*K_p', 'value': 10.0, 'std': 10.0 * relative}]
    parameters = {'T_I': 0.5, 'T_L': 1.0}

    class Uncertainty:
        std = {'T_I': 0.01, 'T_L': 0.01}
    return _closed_loop_refusal(settings, worst, inflation, {'p_value': 0.0}, torque_vaf,
                                Report, Uncertainty, parameters)


def test_refusal_rules():
    assert _refusal() is None
    assert 'does not keep the lane' in _refusal(worst=0.1)
    assert 'far from white' in _refusal(inflation=3.0)
    # coloured innovations of a model that explains 99.99 %: interpolation error
    assert _refusal(inflation=3.0, torque_vaf=99.99) is None
    assert 'G*K_p is known only to 50 %' in _refusal(relative=0.5)
    assert _refusal(relative=0.5, settings=FitSettings(max_relative_std=0.6)) is None


def test_closed_loop_settings_are_validated():
    with pytest.raises(ValueError, match='unknown method'):
        FitSettings(method='magic')
    with pytest.raises(ValueError, match="output must be 'torque' or 'both'"):
        FitSettings(output='wheel_angle')
    with pytest.raises(ValueError, match='noise_order'):
        FitSettings(noise_order=-1)
    with pytest.raises(ValueError, match='max_std_inflation'):
        FitSettings(max_std_inflation=0.5)
    with pytest.raises(ValueError, match='burn_in'):
        FitSettings(burn_in=-1.0)
    assert FitSettings().ga_population == 80 and FitSettings(method='thesis').ga_population == 200
    assert FitSettings(population=50).ga_population == 50
    assert FitSettings().to_json_dict()['generations'] == 10


# --- global search and reproducibility --------------------------------------------------------

def test_global_search_finds_the_lowest_cost_basin_on_the_step_2_bag():
    # A different driver model (Salvucci & Gray) with remnant, 60 s: every repetition
    # of the GA + LM ends within 1 % of the best cost.
    from steer_estimator.cli import load_input
    import pathlib
    bag = pathlib.Path(__file__).resolve().parents[3] / 'bags' / 'thesis_step2_salvucci-gray'
    data = load_input(str(bag))
    costs = [fit(data, FitSettings(disturbances=CG_WIND, seed=seed)).cost for seed in range(12)]
    best = min(costs)
    assert sum(c <= 1.01 * best for c in costs) >= 0.95 * len(costs), costs


def test_coefficients_and_log_parameters_convert_both_ways():
    spec = get_driver('relaxed')
    run, _ = remnant_drive(spec, 0.0, 0.0, duration=10.0, seed=1)
    for model, values in (('full', spec.values),
                          ('simplified', {n: spec.values[n] for n in
                                          ('K_p', 'K_c', 'T_I', 'T_L', 'tau_p')})):
        window = DriverWindow(run.curvature, np.zeros_like(run.t), run.wheel_angle, run.torque,
                              run.dt, model)
        z = window.search_vector(values)
        c = window.coefficients(z)
        back = window.search_vector_from_coefficients(c.T_I, c.tau_p, c.beta, {})
        np.testing.assert_allclose(back, z, rtol=0, atol=1e-12)
    # a coefficient of the wrong sign is replaced by its floor
    floors = {n: 1e-3 for n in window.search_names}
    wrong = window.search_vector_from_coefficients(c.T_I, c.tau_p, -c.beta, floors)
    assert wrong[window.search_names.index('K_p')] == pytest.approx(np.log(1e-3))


def test_joint_profile_judges_each_member_by_its_own_noise_model():
    spec = get_driver('tight')
    run, truth = remnant_drive(spec, 0.2, 0.0, duration=30.0, seed=2)
    states = VehicleObserver().smooth(run.wheel_angle, run.curvature, run.lateral_error)
    window = DriverWindow(run.curvature, states.near_angle, run.wheel_angle, run.torque, run.dt)
    members = np.array([[spec.values['T_I'], spec.values['tau_p']], [2.0, 0.1]])
    costs, coefficients, noises = window.joint_profile(members, 16)
    # the first member's noise model is the one of its residual: it whitens it
    X, y, _ = window._profile(members[:1], None)
    innovations = noises[0].whiten(y[0]) - noises[0].whiten(X[0]) @ coefficients[0]
    assert costs[0] == pytest.approx(float(innovations @ innovations), rel=1e-9)
    assert costs[0] < costs[1] and len(noises[1].coefficients) == 16
    # data the model cannot take: every member is inf, nothing raises
    window.torque[500] = np.nan
    assert np.all(np.isinf(window.joint_profile(members, 16)[0]))


def _fits_with_and_without(cases, remnant_bandwidth, **without):
    """(driver, default fit, fit with the ``without`` settings) of 60-s drives, 20 % remnant."""
    fits = []
    for name, seed in cases:
        spec = get_driver(name)
        run, _ = remnant_drive(spec, 0.2, 0.0, duration=60.0, seed=seed,
                               remnant_bandwidth=remnant_bandwidth)
        settings = FitSettings(disturbances=CG_WIND, seed=seed)
        fits.append((spec, fit(run, settings, truth=spec.values),
                     fit(run, settings.replace(**without), truth=spec.values)))
    return fits


@pytest.fixture(scope='module')
def slow_remnant_fits():
    """Drives whose remnant is low-passed at 0.5 Hz (20 %), fitted with and without the check."""
    return _fits_with_and_without((('stiff', 3), ('smooth', 5)), 0.5, basin_check=False)


def test_the_basin_check_finds_the_driver_under_a_slow_remnant(slow_remnant_fits):
    # a remnant in the driver's own band: the GA's noise model (from its output-error
    # stage) leads the fit to tau_p -> 0 with the gains far too low and confident; judged
    # with each member's own noise model, the basin near the truth has the lower cost
    for spec, checked, unchecked in slow_remnant_fits:
        gains = ('G*K_p', 'G*K_c', 'K_t')
        errors, z = _errors_and_z(checked, spec.values)
        old_errors, old_z = _errors_and_z(unchecked, spec.values)
        # within what the window allows (stated sigma 11-13 % on `stiff`) and a third of
        # the unchecked fit's error at most
        assert max(abs(errors[n]) for n in gains) < 0.15, errors
        assert max(abs(errors[n]) for n in gains) < 0.3 * max(abs(old_errors[n]) for n in gains)
        assert max(abs(v) for v in z.values()) < 3.0, z
        assert checked.parameters['tau_p'] > 0.5 * spec.values['tau_p']
        assert checked.cost < unchecked.cost                 # the check only lowers it
        # the model's torque, its initial state and offset by least squares on the plain
        # torque (the whitened criterion leaves them loose under a slow remnant)
        assert checked.vaf['torque'] > 60.0, checked.vaf
        assert abs(checked.initial_state['mode_T_I']) < 5.0, checked.initial_state
        assert unchecked.parameters['tau_p'] < 0.01
        assert min(old_errors[n] for n in gains) < -0.3, old_errors
        assert max(abs(v) for v in old_z.values()) > 4.0    # confidently wrong


def test_the_basin_check_leaves_a_fit_in_the_right_basin_alone():
    spec = get_driver('smooth')
    run, _ = remnant_drive(spec, 0.2, 1200.0, duration=60.0, seed=0)
    checked = fit(run, FitSettings(disturbances=CG_WIND, seed=0))
    unchecked = fit(run, FitSettings(disturbances=CG_WIND, seed=0, basin_check=False))
    assert checked.parameters == unchecked.parameters and checked.cost == unchecked.cost


# --- the profile likelihood's second basin -----------------------------------------------------

def _synthetic_profile_case(costs, tau_values, inflation=1.0, confidence=0.95):
    """Widen a fit at tau_p = 0.05 s with 1 % standard errors over a grid along tau_p."""
    from steer_estimator.estimation import _profile_widening
    from steer_estimator.identifiability import IdentifiabilityReport, Uncertainty
    names = ('K_p', 'K_c', 'T_I', 'T_L', 'tau_p')
    parameters = dict(K_p=1.0, K_c=2.0, T_I=0.5, T_L=1.0, tau_p=0.05)
    std = {n: 0.01 * v for n, v in parameters.items()}
    covariance = np.diag([s ** 2 for s in std.values()])
    uncertainty = Uncertainty(names, covariance.copy(), dict(std), np.eye(5),
                              np.diag(np.full(5, 1e-4)), {}, {})
    report = IdentifiabilityReport.__new__(IdentifiabilityReport)
    report.combinations = []
    members = np.array([[0.5, tau] for tau in tau_values])
    values = {n: np.full(len(members), parameters[n]) for n in names}
    values['tau_p'] = members[:, 1]
    values['K_p'] = 1.0 + 10 * (members[:, 1] - 0.05)       # the gain trades with the delay
    profile = {'members': members, 'costs': np.asarray(costs, dtype=float), 'values': values,
               'samples': 1000}
    summary = _profile_widening(report, uncertainty, profile, inflation, parameters, confidence)
    return summary, uncertainty


def test_profile_widening_reaches_the_other_basin_the_likelihood_allows():
    # member 1 (tau_p 0.01 s, K_p 0.6) is 1000 log(1.003) = 3.0 below the best in twice
    # the log-likelihood: inside the 95 % set (3.84); member 2 (8.0 above) is not
    summary, uncertainty = _synthetic_profile_case([1.0, 1.003, 1.008], [0.05, 0.01, 0.15])
    assert summary['plausible'] == 2 and summary['members'] == 3
    assert summary['threshold'] == pytest.approx(3.841, abs=1e-3)
    assert summary['ranges']['tau_p'] == pytest.approx([0.01, 0.05])
    assert summary['ranges']['K_p'] == pytest.approx([0.6, 1.0])
    # 1.96 sigma reaches the other basin: sigma = 0.4 / 1.96; a 40-fold widening
    assert uncertainty.std['K_p'] == pytest.approx(0.4 / np.sqrt(3.841), rel=1e-3)
    assert summary['widened']['K_p'] == pytest.approx(0.4 / np.sqrt(3.841) / 0.01, rel=1e-3)
    assert uncertainty.covariance[0, 0] == pytest.approx(uncertainty.std['K_p'] ** 2)
    # quantities that do not change across the set keep their standard errors
    assert uncertainty.std['T_I'] == 0.005 and 'T_I' not in summary['widened']


def test_profile_widening_counts_coloured_innovations_as_less_information():
    # inflation 1.5: the ratio 8.0 becomes 8.0 / 2.25 = 3.6, inside the set
    summary, uncertainty = _synthetic_profile_case([1.0, 1.003, 1.008], [0.05, 0.01, 0.15],
                                                   inflation=1.5)
    assert summary['plausible'] == 3
    assert summary['ranges']['K_p'] == pytest.approx([0.6, 2.0])
    assert uncertainty.std['K_p'] == pytest.approx(1.0 / np.sqrt(3.841), rel=1e-3)


def test_profile_widening_never_narrows_and_is_off_at_zero_confidence():
    summary, uncertainty = _synthetic_profile_case([1.0, 1.1, 1.2], [0.05, 0.01, 0.15])
    assert summary['plausible'] == 1 and summary['widened'] == {}
    assert uncertainty.std['K_p'] == 0.01                   # the local curvature's
    assert _synthetic_profile_case([1.0, 1.003], [0.05, 0.01], confidence=0.0)[0] is None
    with pytest.raises(ValueError, match='profile_confidence'):
        FitSettings(profile_confidence=1.0)


@pytest.fixture(scope='module')
def two_basin_fits():
    """1 Hz remnant (20 %): drives whose likelihood has a second basin in the delay."""
    return _fits_with_and_without((('smooth', 0), ('tight', 1)), 1.0, profile_confidence=0.0)


def test_a_second_basin_widens_the_interval_to_cover_the_driver(two_basin_fits):
    for spec, widened, local in two_basin_fits:
        assert widened.parameters == local.parameters        # the estimate is the same
        assert 'profile' in widened.basin_check and 'profile' not in local.basin_check
        for a, b in zip(widened.combinations, local.combinations):
            assert a['std'] >= b['std']
        _, z_local = _errors_and_z(local, spec.values)
        _, z = _errors_and_z(widened, spec.values)
        gains = ('G*K_p', 'G*K_c', 'K_t')
        assert max(abs(z_local[n]) for n in gains) > 2.5, z_local     # local: overconfident
        assert max(abs(z[n]) for n in gains) < 2.0, z                   # widened: covers
        assert widened.basin_check['profile']['widened']
    smooth_widened, smooth_local = two_basin_fits[0][1:]
    # the delay collapsed (tau_p -> 0, gains 40-50 % low): with the local curvature the fit
    # was published 17 sigma off; the widened errors refuse it and say why
    assert smooth_local.refusal is None
    assert 'the likelihood allows delays tau_p from' in smooth_widened.refusal
    # the other one is published, its interval holding the driver
    assert two_basin_fits[1][1].refusal is None


_REPRODUCE = """
import json
from steer_estimator import FitSettings, fit
from steer_model.datasets import remnant_drive
data, _ = remnant_drive('smooth', 0.2, 1200.0, duration=40.0, seed=2)
result = fit(data, FitSettings(seed=1))
print(json.dumps([v.hex() for v in result.parameters.values()]))
"""


def test_a_seed_reproduces_the_closed_loop_fit_in_other_processes(outputs_side_by_side):
    outputs = outputs_side_by_side(_REPRODUCE, 2)
    assert outputs[0] == outputs[1]
