"""Sobol sensitivity (thesis section 3-3) of the model fit."""

import numpy as np
import pytest

from steer_experiments.sensitivity import plot_sobol, sobol_sensitivity
from steer_model import get_driver
from steer_model.datasets import thesis_step1_data


@pytest.fixture(scope='module')
def step1_data():
    return thesis_step1_data(duration=30.0)


def test_full_model_shows_strong_interactions(step1_data):
    result = sobol_sensitivity(step1_data, get_driver('table-2-2').values, base_samples=512,
                               bootstrap=0)
    assert result.names == ('K_p', 'K_c', 'T_I', 'T_L', 'tau_p', 'K_r', 'K_t')
    assert result.evaluations == 512 * (7 + 2)
    # The delay of 1 ms hardly matters at +-20 %.
    tau = result.names.index('tau_p')
    assert result.total_order[tau] < 0.01
    # Over-parameterization: the first-order indices explain little of the
    # variance; the interactions (total minus first order) dominate.
    assert np.sum(result.first_order) < 0.5
    assert np.sum(result.total_order - result.first_order) > 0.5
    # K_r acts only through G = K_r V_x + K_t, with K_p and K_c: mostly interaction.
    k_r = result.names.index('K_r')
    assert result.total_order[k_r] > 3 * result.first_order[k_r]


def test_indices_are_reproducible_and_have_intervals(step1_data, tmp_path):
    values = get_driver('table-3-3-set-2').values
    a = sobol_sensitivity(step1_data, values, model='simplified', base_samples=256, seed=3,
                          bootstrap=50)
    b = sobol_sensitivity(step1_data, values, model='simplified', base_samples=256, seed=3,
                          bootstrap=0)
    np.testing.assert_array_equal(a.first_order, b.first_order)
    assert a.first_order_interval.shape == (2, 5)
    assert np.all(a.first_order_interval[0] <= a.first_order_interval[1])
    assert set(a.to_json_dict()['total_order']) == set(a.names)
    plot_sobol(tmp_path / 'sobol.png', [a, b], ['a', 'b'])
    assert (tmp_path / 'sobol.png').stat().st_size > 1000


@pytest.mark.parametrize('kwargs, message', [
    (dict(output='lateral_error'), 'output'),
    (dict(spread=1.5), 'spread'),
])
def test_bad_arguments_are_rejected(step1_data, kwargs, message):
    with pytest.raises(ValueError, match=message):
        sobol_sensitivity(step1_data, get_driver('table-2-2').values, base_samples=64, **kwargs)
