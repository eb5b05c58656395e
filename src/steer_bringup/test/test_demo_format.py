"""steer-demo table lines: each quantity with its standard error and its error to the truth."""

from steer_bringup.demo import _summary, format_row, format_truth, LoopResult, plot_profiles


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


def _pool(t, start, value, std, windows, change=False):
    return {'t': t, 'start': start, 'kind': 'warm_start', 'vaf_torque': 80.0,
            'vaf_wheel_angle': float('nan'), 'fit_wall_time': 0.5,
            'quantities': {'G*K_p': (value, std)}, 'profile_kind': 'accumulated',
            'accumulated_s': 30.0 * windows, 'windows_pooled': windows, 'driver_change': change}


def test_an_accumulated_row_says_pool_its_windows_and_a_detected_change():
    truths = [{'since': 0.0, 'model': 'full', 'quantities': {'G*K_p': 50.0}}]
    row = format_row(_pool(90.0, 0.0, 51.0, 1.0, 3), truths)
    assert ' pool ' in row and '[3 windows, 90 s of this driver]' in row
    assert 'G*K_p 51±1 (+2.0%, +1.0σ)' in row
    assert 'driver change detected' in format_row(_pool(90.0, 0.0, 51.0, 1.0, 1, True), truths)


def test_the_summary_and_the_plot_take_the_pool_beside_the_window_fits(tmp_path):
    result = LoopResult()
    result.truths = [{'since': 0.0, 'model': 'full', 'quantities': {'G*K_p': 50.0}},
                     {'since': 60.0, 'model': 'full', 'quantities': {'G*K_p': 30.0}}]
    result.profiles = [_pool(30.0, 0.0, 55.0, 4.0, 1), _pool(59.99, 0.0, 52.0, 2.0, 2),
                       _pool(120.0, 70.0, 33.0, 3.0, 1, True)]
    window = dict(_pool(59.99, 30.0, 45.0, 4.0, 1), profile_kind='window', kind='global')
    result.windows = [window]
    lines = _summary(result, 60.0, result.profiles, 'accumulated:')
    assert lines[0].startswith('  accumulated: before the switch (2 windows, 60 s of data, to '
                               '60 s): G*K_p +4.0%')
    assert lines[1].startswith('  accumulated: after the switch (1 windows') and '+10.0%' in \
        lines[1]
    assert _summary(result, 60.0, result.windows, 'one window:')[0].startswith(
        '  one window: before the switch (window ending 60 s): G*K_p -10.0%')
    path = tmp_path / 'profile.png'
    plot_profiles(result, str(path), 60.0)
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and path.stat().st_size > 10_000
