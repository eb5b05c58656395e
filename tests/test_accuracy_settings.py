"""The Monte Carlo of FitSettings (``bench/accuracy_settings.py``, ``steer_experiments.accuracy``).

The engine's defaults (``noise_order``, ``profile_confidence``) were chosen by
this Monte Carlo; here: a setting reaches the fit, rows of different settings
are summarized apart, and bad settings get exit code 2 before any fit.
"""

import importlib.util
import json
from pathlib import Path

import pytest

from steer_experiments.accuracy import accuracy_cases, run_case, summarize

REPO = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location(
        'accuracy_settings', REPO / 'bench' / 'accuracy_settings.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_each_settings_entry_is_one_more_fit_of_the_same_drives():
    cases = accuracy_cases((0.2,), (0.0,), 3, ('closed-loop', 'thesis'),
                           settings=({}, {'noise_order': 8, 'basin_check': False}))
    closed = [c for c in cases if c.method == 'closed-loop']
    assert len(closed) == 6 and len([c for c in cases if c.method == 'thesis']) == 3
    assert {c.settings for c in closed} == {(), (('basin_check', False), ('noise_order', 8))}
    assert all(c.settings == () for c in cases if c.method == 'thesis')
    # the same drives: (driver, seed) pairs repeat across the settings
    pairs = {(c.driver, c.seed) for c in closed}
    assert len(pairs) == 3


def test_a_setting_reaches_the_fit_and_the_summary_keeps_settings_apart():
    default, strict = (c for c in accuracy_cases(
        (0.2,), (0.0,), 1, ('closed-loop',), settings=({}, {'max_relative_std': 1e-6})))
    rows = [run_case(default), run_case(strict)]
    # no quantity is known to 1e-6: the strict settings refuse the same fit
    assert rows[0]['error'] is None and rows[0]['refusal'] is None
    assert 'does not determine the driver' in rows[1]['refusal']
    assert rows[0]['quantities'] == rows[1]['quantities']
    # a row read back from JSON (settings as lists) groups like the original
    again = json.loads(json.dumps(rows[1]))
    summary = summarize(rows + [again])
    groups = {json.dumps(e['settings']): (e['cases'], e['refused']) for e in summary}
    assert groups == {'{}': (1, 0), '{"max_relative_std": 1e-06}': (2, 2)}


def test_bad_settings_exit_2_before_any_fit(capsys):
    bench = _bench()
    assert bench.main(['--settings', '{"no_such_field": 1}', '--no-progress']) == 2
    assert 'no_such_field' in capsys.readouterr().err
    assert bench.main(['--settings', '{"noise_order": -1}', '--no-progress']) == 2
    assert 'noise_order must not be negative' in capsys.readouterr().err
    with pytest.raises(SystemExit) as usage:
        bench.main(['--jobs', '0'])
    assert usage.value.code == 2 and '--jobs must be at least 1' in capsys.readouterr().err
