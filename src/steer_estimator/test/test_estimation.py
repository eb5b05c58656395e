"""Estimation engine, the thesis's method: recovery, uncertainty, identifiability, GA, checks.

The data here are the thesis's: the identification structure driven by a
recorded curvature and lateral error, noise-free, from rest -- what the thesis's
method is for.  The closed-loop method is tested in ``test_closed_loop.py``.
"""

import json

import numpy as np
import pytest
from steer_model import get_driver, identifiable_combinations
from steer_model.datasets import thesis_step1_data
from steer_model.io import InputDataError, SignalTable

from steer_estimator import (ExcitationError, FitSettings, WindowObjective, cross_validate,
                             estimate, excitation_report, fit, prepare_window, validate_window)
from steer_estimator.ga import (MemoizedCosts, initial_population, run_ga,
                                scattered_crossover, uniform_mutation)
from steer_estimator.metrics import euclidean_distance, relative_error, vaf

V_X = 25.0
TABLE_2_2 = get_driver('table-2-2').values


@pytest.fixture(scope='module')
def full_data():
    """Thesis step-1 data: identification structure with Table 2-2, 60 s at 100 Hz."""
    return thesis_step1_data(duration=60.0)


@pytest.fixture(scope='module')
def full_fit(full_data):
    """One global fit at the default (thesis) settings."""
    return fit(full_data, FitSettings(method='thesis'), truth=TABLE_2_2)


def _with_outputs(data, torque, wheel_angle):
    return SignalTable(data.t, data.curvature, data.lateral_error, torque, wheel_angle)


# --- acceptance: noise-free recovery -------------------------------------------------------

def test_full_model_recovers_identifiable_quantities(full_fit):
    result = full_fit
    assert result.kind == 'global'
    for name, error in result.combination_relative_error.items():
        assert abs(error) < 0.01, name
    assert abs(result.relative_error['T_I']) < 0.01
    assert abs(result.relative_error['T_L']) < 0.01
    assert result.vaf['torque'] >= 99.9
    assert result.vaf['wheel_angle'] >= 99.9
    assert result.stable
    assert result.ga_history is not None
    assert np.all(np.diff(result.ga_history) <= 0), 'elitism keeps the best cost'


def test_full_model_has_exactly_one_unresolvable_direction(full_fit):
    report = full_fit.identifiability
    unresolved = [d for d in report.directions if d['kind'] == 'unidentifiable']
    assert len(unresolved) == 1
    assert report.rank == 6
    assert set(report.unidentifiable_names) == {'K_p', 'K_c', 'K_r'}
    # Theory: relative changes (-a, -a, 0, 0, 0, 1, 0) with a = K_r V_x / G.
    p = full_fit.parameters
    a = p['K_r'] * V_X / (p['K_r'] * V_X + p['K_t'])
    expected = np.array([-a, -a, 0, 0, 0, 1.0, 0])
    found = np.array([unresolved[0]['coefficients'][n] for n in full_fit.parameter_names])
    cosine = abs(found @ expected) / np.linalg.norm(expected) / np.linalg.norm(found)
    assert cosine > 0.999
    assert unresolved[0]['relative_singular_value'] < 1e-6
    # The unidentifiable parameters have no standard error; the others and the
    # identifiable combinations do.
    for name in ('K_p', 'K_c', 'K_r'):
        assert full_fit.std[name] is None
    for name in ('T_I', 'T_L', 'K_t', 'tau_p'):
        assert full_fit.std[name] is not None
    assert [c['name'] for c in full_fit.combinations] == ['G*K_p', 'G*K_c', 'K_t']
    assert all(c['std'] is not None for c in full_fit.combinations)
    json.dumps(full_fit.to_json_dict(), allow_nan=False)


@pytest.mark.parametrize('set_name', ['set-1', 'set-3'])
def test_simplified_model_recovers_its_five_parameters(set_name):
    truth = get_driver(f'table-3-3-{set_name}').values
    data = thesis_step1_data(truth, model='simplified', duration=60.0)
    # Default (thesis) GA size: with 120 x 60 one seed of set 1 ended in the
    # T_I -> 0 corner (VAF 99.98 %).
    settings = FitSettings(method='thesis', model='simplified', output='wheel_angle')
    result = fit(data, settings, truth=truth)
    report = result.identifiability
    assert report.unidentifiable_names == []
    for name, error in result.relative_error.items():
        if not report.weak[name]:
            assert abs(error) < 0.01, name
    assert result.vaf['wheel_angle'] >= 99.9
    assert result.euclidean_distance < 0.05


# --- uncertainty under noise ------------------------------------------------------------------

def test_estimates_with_5_percent_noise_lie_within_their_uncertainty(full_data):
    rng = np.random.default_rng(42)

    def noisy(signal):
        return signal + 0.05 * np.sqrt(np.mean(signal ** 2)) * rng.standard_normal(signal.size)

    noisy_data = _with_outputs(full_data, noisy(full_data.torque), noisy(full_data.wheel_angle))
    result = fit(noisy_data, FitSettings(method='thesis', population=100, generations=50),
                 truth=TABLE_2_2)
    true_combinations = identifiable_combinations(TABLE_2_2, V_X)
    checked = 0
    for combo in result.combinations:
        assert combo['std'] is not None and combo['std'] > 0
        assert combo['std'] < 0.25 * abs(combo['value']), 'uncertainty is informative'
        assert abs(combo['value'] - true_combinations[combo['name']]) <= 3 * combo['std']
        checked += 1
    for name in ('T_I', 'T_L'):
        std = result.std[name]
        assert 0 < std < 0.25 * result.parameters[name]
        assert abs(result.parameters[name] - TABLE_2_2[name]) <= 3 * std
        checked += 1
    assert checked == 5
    assert 99.0 < result.vaf['torque'] < 99.9   # the noise is not fitted


# --- genetic algorithm -------------------------------------------------------------------------

@pytest.fixture(scope='module')
def short_objective():
    data = thesis_step1_data(duration=10.0)
    return WindowObjective(data.inputs(), data.outputs(), 0.01, 'full', 'both')


def test_batched_cost_equals_per_candidate_cost(short_objective):
    settings = FitSettings(method='thesis')
    lower, upper = settings.bounds_arrays()
    members = initial_population(np.random.default_rng(3), lower, upper, 24, 'mixed')
    batched = short_objective.costs(members)
    single = np.array([short_objective.costs(m[None, :])[0] for m in members])
    np.testing.assert_allclose(batched, single, rtol=1e-12, atol=0)


def test_ga_is_deterministic_for_a_seed(short_objective):
    lower, upper = FitSettings(method='thesis').bounds_arrays()

    def run(seed):
        return run_ga(short_objective.costs, lower, upper, np.random.default_rng(seed),
                      population_size=30, generations=8, elite_count=2)
    first, again, other = run(5), run(5), run(6)
    np.testing.assert_array_equal(first.population, again.population)
    np.testing.assert_array_equal(first.history, again.history)
    assert not np.array_equal(first.population, other.population)
    assert first.evaluations == 30 + 8 * 28


@pytest.mark.parametrize('space', ['linear', 'log', 'mixed'])
def test_mutation_and_crossover_respect_bounds(space):
    rng = np.random.default_rng(0)
    lower, upper = FitSettings(method='thesis').bounds_arrays()
    parents = initial_population(rng, lower, upper, 400, space)
    assert np.all((parents >= lower) & (parents <= upper))
    a, b = scattered_crossover(rng, parents[:200], parents[200:], 0.7)
    children = uniform_mutation(rng, np.concatenate([a, b]), lower, upper, 0.3, space)
    assert np.all((children >= lower) & (children <= upper))
    # Scattered crossover copies genes: every child gene comes from a parent.
    pairs_a, pairs_b = parents[:200], parents[200:]
    assert np.all((a == pairs_a) | (a == pairs_b))
    assert np.all((a == pairs_a) == (b == pairs_b))
    # About 30 % of the genes mutated.
    mutated = np.mean(np.concatenate([a, b]) != children)
    assert 0.25 < mutated < 0.35


def test_unstable_and_invalid_candidates_get_finite_penalties(short_objective):
    settings = FitSettings(method='thesis')
    lower, upper = settings.bounds_arrays()
    members = initial_population(np.random.default_rng(1), lower, upper, 400, 'linear')
    unstable = short_objective.max_real_eigenvalue(members) >= 0
    assert unstable.sum() > 10, 'the box holds unstable members'
    invalid = np.array([[np.nan, 1, 1, 1, 0.01, 1, 1], [-1.0, 1, 1, 1, 0.01, 1, 1],
                        [0.1, 1, 0.0, 1, 0.01, 1, 1]])
    costs = short_objective.costs(np.concatenate([members, invalid]))
    assert np.all(np.isfinite(costs))
    assert np.all(costs[-3:] == short_objective.penalty)
    assert np.all(costs <= short_objective.penalty)
    residuals, valid = short_objective.residuals(np.concatenate([members[unstable][:5],
                                                                 invalid]))
    assert not np.any(valid)
    assert np.all(np.isfinite(residuals))
    np.testing.assert_allclose(np.sum(residuals ** 2, axis=1), short_objective.penalty)


# --- excitation, validation, cross-validation, warm start -------------------------------------

def test_excitation_check_refuses_constant_and_zero_inputs(full_data):
    assert excitation_report(full_data.inputs()).ok
    n = len(full_data)
    constant = _with_outputs(SignalTable(full_data.t, np.full(n, 1 / 300), np.zeros(n)),
                             full_data.torque, full_data.wheel_angle)
    with pytest.raises(ExcitationError, match='curvature .*constant.*lateral_error is '
                                              'identically zero'):
        fit(constant, FitSettings(method='thesis', generations=1, population=10))
    sine = np.sin(2 * np.pi * 0.1 * full_data.t)
    report = excitation_report(np.column_stack([sine, full_data.lateral_error]))
    assert not report.ok and report.ranks['curvature'] == 2
    assert report.ranks['lateral_error'] == 8


def test_window_validation_gives_clear_errors(full_data):
    settings = FitSettings(method='thesis')
    short = full_data.slice(0, 200)
    with pytest.raises(InputDataError, match='2 s long'):
        validate_window(short, settings)
    torque = full_data.torque.copy()
    torque[10] = np.nan
    with pytest.raises(InputDataError, match='torque is nan at sample 10'):
        validate_window(_with_outputs(full_data, torque, full_data.wheel_angle), settings)
    t = full_data.t.copy()
    t[100:] += 0.003
    jittered = SignalTable(t, full_data.curvature, full_data.lateral_error,
                           full_data.torque, full_data.wheel_angle)
    with pytest.raises(InputDataError, match='not uniform'):
        validate_window(jittered, settings)
    resampled, note = prepare_window(jittered, settings)
    assert note and 'resampled' in note
    assert validate_window(resampled, settings) == pytest.approx(0.01)


def test_cross_validation_scores_the_held_out_third(full_data):
    settings = FitSettings(method='thesis', population=60, generations=25)
    # Corrupt the torque of the last third only: the held-out VAF must see it.
    torque = full_data.torque.copy()
    split = int(round(2 / 3 * len(full_data)))
    torque[split:] = -torque[split:]
    data = _with_outputs(full_data, torque, full_data.wheel_angle)
    result = cross_validate(data, settings)
    assert result.split_index == split
    assert result.fit.n_samples == split
    assert result.vaf_estimation['torque'] > 99.9
    assert result.vaf_validation['wheel_angle'] > 99.9
    assert result.vaf_validation['torque'] == 0.0
    json.dumps(result.to_json_dict(), allow_nan=False)


def test_warm_start_refines_a_nearby_estimate(full_data):
    nearby = {k: v * 1.05 for k, v in TABLE_2_2.items()}
    result = fit(full_data, FitSettings(method='thesis'), initial=nearby, truth=TABLE_2_2)
    assert result.kind == 'warm_start'
    assert result.ga_history is None
    assert max(abs(e) for e in result.combination_relative_error.values()) < 1e-6
    assert min(result.vaf.values()) > 99.99


def test_estimate_keeps_every_repetition(full_data):
    data = full_data.slice(0, 2000)
    result = estimate(data, FitSettings(method='thesis', population=30, generations=5, seed=7),
                      repetitions=3,
                      truth=TABLE_2_2, progress=False)
    assert len(result.repetitions) == 3
    assert [r.seed for r in result.repetitions] == [7, 8, 9]
    assert result.best.cost == min(r.cost for r in result.repetitions)
    document = result.to_json_dict()
    assert len(document['repetitions']) == 3
    assert set(document['repetitions'][0]) >= {'parameters', 'vaf'}
    json.dumps(document, allow_nan=False)


# --- metrics and settings ----------------------------------------------------------------------

def test_metrics_follow_the_thesis_equations():
    y = np.array([1.0, -2.0, 3.0])
    assert vaf(y, y) == 100.0
    assert vaf(y, 0.5 * y) == pytest.approx(75.0)
    assert vaf(y, -y) == 0.0
    assert vaf(y, np.full(3, np.nan)) == 0.0
    assert euclidean_distance({'a': 1.0, 'b': 2.0}, {'a': 4.0, 'b': 6.0}, ('a', 'b')) == 5.0
    assert relative_error({'a': 1.1}, {'a': 1.0})['a'] == pytest.approx(0.1)


def test_settings_are_validated():
    with pytest.raises(ValueError, match='unknown model'):
        FitSettings(method='thesis', model='tiny')
    with pytest.raises(ValueError, match='unknown output'):
        FitSettings(method='thesis', output='speed')
    with pytest.raises(ValueError, match='lower bounds must be positive'):
        names = FitSettings(method='thesis').parameter_names
        FitSettings(method='thesis', bounds={'lower': dict.fromkeys(names, 0.0),
                                             'upper': dict.fromkeys(names, 1.0)})
    assert FitSettings(method='thesis').elites == 10
    assert FitSettings(method='thesis', population=20).elites == 1


def test_islands_evolve_separately_in_one_batched_call(short_objective):
    lower, upper = FitSettings(method='thesis').bounds_arrays()
    calls = []

    def counting_cost(members):
        calls.append(members.shape[0])
        return short_objective.costs(members)
    result = run_ga(counting_cost, lower, upper, np.random.default_rng(2), population_size=31,
                    generations=4, elite_count=3, islands=3, space='mixed')
    # Islands of 10, 11, 10 members with one elite each: 28 children per generation,
    # all in one call.
    assert calls == [31, 28, 28, 28, 28]
    assert result.island_best.shape == (3, 7)
    assert np.all(np.diff(result.island_best_costs) >= 0)
    assert result.island_best_costs[0] == result.best_cost
    assert FitSettings(method='thesis', population=30).islands == 3
    assert FitSettings(method='thesis').islands == 4


def test_memoized_costs_change_nothing_but_the_members_simulated(short_objective):
    lower, upper = FitSettings(method='thesis').bounds_arrays()
    seen = []

    def member_by_member(members):
        seen.append(members.shape[0])
        return np.array([short_objective.costs(m[None, :])[0] for m in members])
    options = dict(population_size=20, generations=6, elite_count=2, islands=2,
                   crossover_probability=0.5, mutation_probability=0.1, space='mixed')
    plain = run_ga(member_by_member, lower, upper, np.random.default_rng(4), **options)
    plain_calls, seen[:] = sum(seen), []
    memoized = MemoizedCosts(member_by_member)
    result = run_ga(memoized, lower, upper, np.random.default_rng(4), **options)
    np.testing.assert_array_equal(result.archive, plain.archive)
    np.testing.assert_array_equal(result.archive_costs, plain.archive_costs)
    np.testing.assert_array_equal(result.history, plain.history)
    assert result.evaluations == plain.evaluations == plain_calls
    distinct = np.unique(plain.archive, axis=0).shape[0]
    assert memoized.evaluated == sum(seen) == distinct < plain_calls


def test_residual_whiteness_measures_correlation():
    from steer_estimator.identifiability import residual_whiteness
    rng = np.random.default_rng(0)
    white = residual_whiteness(rng.standard_normal(20000))
    assert 0.8 < white['correlation_samples'] < 1.2
    smooth = residual_whiteness(np.convolve(rng.standard_normal(20000), np.ones(50) / 50, 'same'))
    assert 30 < smooth['correlation_samples'] < 70     # a 50-sample moving average
    assert smooth['std_inflation'] == pytest.approx(np.sqrt(smooth['correlation_samples']))


def test_initial_state_estimation_removes_the_start_transient_bias():
    # A window cut from the middle of a drive: the model's state is not zero at its start.
    drive = thesis_step1_data(duration=70.0)
    window = drive.slice(2000, 7000)   # 20 s to 70 s
    settings = FitSettings(method='thesis', population=100, generations=50)
    from_rest = fit(window, settings, truth=TABLE_2_2)
    assert max(abs(e) for e in from_rest.combination_relative_error.values()) > 0.05
    assert from_rest.initial_state is None
    result = fit(window, settings.replace(initial_state='estimate'), truth=TABLE_2_2)
    for name, error in result.combination_relative_error.items():
        assert abs(error) < 0.01, name
    assert abs(result.relative_error['T_I']) < 0.01 and abs(result.relative_error['T_L']) < 0.01
    assert min(result.vaf.values()) > 99.9
    # Two of the states are measured outputs: the fitted start matches them.
    assert result.initial_state['x_3'] == pytest.approx(window.torque[0], rel=1e-3)
    assert result.initial_state['delta_sw'] == pytest.approx(window.wheel_angle[0], rel=1e-3)
    from steer_estimator import predict
    replay = predict(result.parameters, window, settings, result.initial_state)
    assert vaf(window.torque, replay.torque) > 99.9
    json.dumps(result.to_json_dict(), allow_nan=False)


_REPRODUCE = """
import json
from steer_estimator import FitSettings, fit
from steer_model.datasets import closed_loop_run
data = closed_loop_run('salvucci-gray', 'curvy-road', duration=60.0, dt=0.01, seed=0)
result = fit(data, FitSettings(method='thesis', output='torque', seed=1))
print(json.dumps([v.hex() for v in result.parameters.values()]))
"""


def test_a_seed_reproduces_the_fit_in_other_processes(outputs_side_by_side):
    # The full model on data of a different driver model: a flat valley.  Before the
    # unknowns were rounded to a grid (steer_estimator.lm.GRID), MINPACK's dependence on
    # memory alignment sent half of the processes to another minimum (G*K_p 16.2 vs 16.6).
    outputs = outputs_side_by_side(_REPRODUCE, 3)
    assert outputs[0] == outputs[1] == outputs[2]


def test_a_window_over_max_window_samples_is_refused_before_the_fit():
    from steer_estimator.estimation import MAX_WINDOW_SAMPLES, validate_window
    n = MAX_WINDOW_SAMPLES
    assert n == 360_000                      # an hour at 100 Hz: the shipped bags are 50 s
    t = np.arange(n + 1) * 0.01
    wave = np.sin(t)
    table = SignalTable(t, 1e-3 * wave, 0.1 * wave, wave, 0.01 * wave)
    with pytest.raises(InputDataError, match=r'the window has 360001 samples \(3600 s\); one '
                       r'fit takes at most 360000 .*\(steer-fleet --window-s\)'):
        validate_window(table)
    assert validate_window(table.slice(0, n)) == pytest.approx(0.01)   # exactly the limit
