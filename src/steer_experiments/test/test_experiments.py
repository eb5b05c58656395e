"""steer-experiments --quick: the report is written and says what the thesis says."""

import json
import re

import pytest

from steer_experiments.experiments import ExperimentConfig, main, run_experiments


@pytest.fixture(scope='module')
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp('report')
    results = run_experiments(str(out), ExperimentConfig.quick(), progress=False)
    return out, results


def test_quick_report_has_every_section_and_figure(quick_report):
    out, results = quick_report
    text = (out / 'README.md').read_text()
    for table in ('B-1', 'B-2', 'B-3', 'B-5', 'B-8', 'B-9'):
        assert f'Table {table}' in text
    for section in ('Sobol', 'Cross-validation', 'Identifiability',
                    'Accuracy against remnant'):
        assert section in text
    assert 'fig_accuracy_remnant.png' in text
    assert "The remnant's spectrum" in text and 'fig_accuracy_spectrum.png' in text
    figures = re.findall(r'!\[[^\]]*\]\(([^)]+)\)', text)
    assert len(figures) >= 12
    for figure in figures:
        assert (out / figure).stat().st_size > 5000, figure
    saved = json.loads((out / 'results.json').read_text())
    assert set(saved) >= {'step1', 'sobol', 'simplified', 'step2', 'cross_validation',
                          'identifiability', 'accuracy', 'config'}
    methods = {entry['method'] for entry in saved['accuracy']['summary']}
    assert methods == {'closed-loop', 'thesis'}
    assert all(row['error'] is None for row in saved['accuracy']['rows'])
    assert results['config']['repetitions'] == 2


def test_quick_report_finds_the_full_models_null_direction(quick_report):
    _, results = quick_report
    full = results['identifiability']['full']
    simplified = results['identifiability']['simplified']
    assert full['rank'] == 6
    assert simplified['rank'] == 5
    # The simplified model recovers its own sets (noise-free data).
    for rows in results['simplified'].values():
        best = min(rows, key=lambda r: r['cost'])
        assert best['vaf']['wheel_angle'] > 99.9


def test_quick_accuracy_separates_the_methods(quick_report):
    # noise-free drives: both exact; remnant at 20 %: the thesis method far off
    _, results = quick_report
    entries = results['accuracy']['summary']
    summary = {(e['method'], e['remnant_share']): e for e in entries
               if e['remnant_bandwidth'] == 2.0 and e['basin_check']}
    assert len(summary) == sum(e['remnant_bandwidth'] == 2.0 and e['basin_check']
                               for e in entries)
    # the remnant's spectrum: the slow remnant's drives fitted with and without the check
    spectrum = {(e['remnant_bandwidth'], e['basin_check']): e for e in entries
                if e['method'] == 'closed-loop' and e['remnant_share'] == 0.2}
    assert set(spectrum) == {(0.5, True), (0.5, False), (2.0, True), (2.0, False)}
    assert all(e['cases'] == 2 and e['failed'] == 0 for e in spectrum.values())
    for method in ('closed-loop', 'thesis'):
        assert summary[(method, 0.0)]['G*K_c']['max_abs_error'] < 0.02
    assert summary[('thesis', 0.2)]['G*K_c']['mean_abs_error'] > 0.2
    assert summary[('closed-loop', 0.2)]['G*K_c']['mean_abs_error'] < 0.2


def test_bad_repetitions_exit_code(capsys):
    assert main(['--quick', '--repetitions', '0', '--out', '/nonexistent']) == 2
    assert 'repetitions' in capsys.readouterr().err


def test_quick_controller_matrix_and_the_refused_drivers_output_error_row(quick_report):
    out, results = quick_report
    text = (out / 'README.md').read_text()
    assert 'controller individualized to each driver' in text
    assert (out / 'fig_controller_matrix.png').stat().st_size > 5000
    section = results['controller']
    drivers = section['drivers']
    assert len(section['wheel_angle_vaf']) == len(drivers)
    assert all(len(row) == len(drivers) for row in section['wheel_angle_vaf'])
    verdict = 'yes' if section['diagonal_dominates'] else 'NO'
    assert f'by its own controller): {verdict}.' in text
    # every refused fit is named, and refitted by output error over the same drive
    for name in section['refused']:
        assert f'The fit of `{name}` was refused' in text
        assert name in section['output_error'], name
        row = section['output_error'][name]['wheel_angle_vaf']
        assert len(row) == len(drivers) and all(v == v for v in row)
        assert section['output_error'][name]['closest_driver'] in drivers
    assert set(section['output_error']) <= set(section['refused'])
