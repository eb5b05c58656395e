"""steer-demo table lines: each quantity with its standard error and its error to the truth."""

from steer_bringup.demo import format_row, format_truth


def test_a_row_shows_value_sigma_relative_error_and_z():
    truths = [{'since': 0.0, 'model': 'full', 'quantities': {'G*K_p': 50.0, 'T_I': 0.6}}]
    profile = {'t': 30.0, 'start': 0.0, 'kind': 'global', 'vaf_torque': 80.0,
               'vaf_wheel_angle': float('nan'), 'fit_wall_time': 1.5,
               'quantities': {'G*K_p': (55.0, 2.5), 'T_I': (0.6, float('nan'))}}
    row = format_row(profile, truths)
    assert 'G*K_p 55±2.5 (+10.0%, +2.0σ)' in row
    assert 'T_I 0.6 (+0.0%)' in row                      # no sigma: no z
    assert 'VAF       80.00 %' in row and '[1.50 s]' in row
    # a window that straddles a change of driver is marked, not compared
    switched = [truths[0], {'since': 20.0, 'model': 'full', 'quantities': {'G*K_p': 30.0}}]
    assert 'switch in window' in format_row(profile, switched)
    assert 'G*K_p 50' in format_truth(truths[0])
