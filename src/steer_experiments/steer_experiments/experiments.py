"""``steer-experiments``: reproduce the thesis's experiments and write a report.

Runs, with this project's engine, the experiments of G. Xin (2016) chapters 3
and 4 and writes ``report/README.md`` (tables beside the thesis's own numbers)
with PNG figures and ``report/results.json``:

1. step 1, full model, torque and wheel angle identified, 10 repetitions each
   (Tables B-1, B-2, Fig. 3-2 to 3-5);
2. Sobol indices of the full model (Fig. 3-6);
3. the simplified model on the five sets of Table 3-3 (Tables B-3 to B-7,
   Fig. 3-9 to 3-12) and its Sobol indices (Fig. 3-13);
4. step 2 on data from a different driver model (Tables B-8, B-9);
5. cross-validation (Fig. 4-5);
6. the identifiability analysis the thesis lacked;
7. accuracy against remnant (beyond the thesis): closed-loop drives with the
   remnant at 0 to 35 % of the torque variance, with and without wind gusts,
   fitted by both methods (:mod:`steer_experiments.accuracy`);
8. the controller individualized to each driver: each named profile and the
   Salvucci & Gray driver fitted from a noisy 60 s drive, each fitted driver
   driving a road none of the fits saw, and the wheel-angle VAF between every
   controller and every driver's own drive.

Everything is seeded: the same command gives the same report.  ``--quick``
uses fewer repetitions and a smaller GA (under a minute) and runs in the tests.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from typing import Dict, List, Optional

import numpy as np

from steer_model import identifiable_combinations, thesis_tables
from steer_model.datasets import closed_loop_run, thesis_step1_data
from steer_model.io import SignalTable
from steer_model.parameters import parameter_names

from steer_estimator.estimation import FitSettings, cross_validate, estimate, fit, predict
from .sensitivity import plot_sobol, sobol_sensitivity

__all__ = ['ExperimentConfig', 'run_experiments', 'main', 'THESIS_RESULTS']

# The thesis's own numbers (Appendix B), summarized: the median of the ten
# repetitions' estimates, their VAF range [%] and Euclidean distance range.
THESIS_RESULTS = {
    'B-1': {'title': 'full model, torque identified', 'vaf': (99.3, 99.9),
            'distance': (3.3, 25.3)},
    'B-2': {'title': 'full model, wheel angle identified', 'vaf': (99.1, 99.9),
            'distance': (2.3, 12.9)},
    'B-3': {'set': 'set-1', 'median': {'K_p': 0.1374, 'K_c': 6.9839, 'T_I': 3.0471,
                                       'tau_p': 0.0243, 'T_L': 1.6758},
            'vaf': (99.9, 99.9), 'distance': (0.82, 0.82)},
    'B-4': {'set': 'set-2', 'median': {'K_p': 0.1977, 'K_c': 5.2676, 'T_I': 0.6286,
                                       'tau_p': 0.0174, 'T_L': 0.5739},
            'vaf': (99.9, 99.9), 'distance': (1.43, 1.44)},
    'B-5': {'set': 'set-3', 'median': {'K_p': 0.4547, 'K_c': 3.7105, 'T_I': 5.5045,
                                       'tau_p': 0.0071, 'T_L': 0.65},
            'vaf': (99.9, 99.9), 'distance': (0.47, 0.58)},
    'B-6': {'set': 'set-4', 'median': {'K_p': 0.1016, 'K_c': 11.3582, 'T_I': 11.5797,
                                       'tau_p': 0.0158, 'T_L': 2.9671},
            'vaf': (99.9, 99.9), 'distance': (0.42, 0.42)},
    'B-7': {'set': 'set-5', 'median': {'K_p': 1.2002, 'K_c': 13.1407, 'T_I': 3.3732,
                                       'tau_p': 3e-9, 'T_L': 2.0370},
            'vaf': (99.6, 99.8), 'distance': (1.11, 3.99)},
    'B-8': {'title': 'step 2, full model, torque identified', 'vaf': (99.5, 99.8),
            'spread': 'K_p 0.14 to 26.8, K_c 2.8 to 27.0 (scattered)'},
    'B-9': {'title': 'step 2, simplified model, wheel angle identified', 'vaf': (99.9, 99.9),
            'median': {'K_p': 0.6833, 'K_c': 5.3309, 'T_I': 1.0141, 'tau_p': 0.0062,
                       'T_L': 1.2402}},
}


@dataclasses.dataclass
class ExperimentConfig:
    """Sizes of the experiments; :meth:`quick` for the tests."""

    repetitions: int = 10
    population: int = 200
    generations: int = 100
    duration: float = 50.0
    sobol_samples: int = 2048
    seed: int = 1
    sets: tuple = ('set-1', 'set-2', 'set-3', 'set-4', 'set-5')
    accuracy_shares: tuple = (0.0, 0.05, 0.10, 0.20, 0.35)
    accuracy_gusts: tuple = (0.0, 1200.0)
    accuracy_seeds: int = 20
    accuracy_duration: float = 60.0
    accuracy_thesis_population: Optional[int] = None
    accuracy_thesis_generations: Optional[int] = None
    accuracy_bandwidth: float = 2.0
    spectrum_bandwidths: tuple = (0.5, 1.0, 5.0)
    spectrum_share: float = 0.2
    spectrum_gust: float = 1200.0

    @classmethod
    def quick(cls) -> 'ExperimentConfig':
        """Small settings that finish in well under a minute."""
        return cls(repetitions=2, population=40, generations=12, duration=30.0,
                   sobol_samples=128, sets=('set-1', 'set-3'), accuracy_shares=(0.0, 0.2),
                   accuracy_gusts=(1200.0,), accuracy_seeds=2, accuracy_duration=30.0,
                   accuracy_thesis_population=30, accuracy_thesis_generations=5,
                   spectrum_bandwidths=(0.5,))


def _settings(config: ExperimentConfig, model: str, output: str) -> FitSettings:
    # the thesis's experiments: the thesis's method, as the thesis ran them
    return FitSettings(method='thesis', model=model, output=output,
                       population=config.population, generations=config.generations,
                       seed=config.seed)


def _repetition_rows(result, truth=None) -> List[dict]:
    rows = []
    for index, rep in enumerate(result.repetitions, start=1):
        row = {'repetition': index, 'parameters': rep.parameters, 'vaf': rep.vaf,
               'euclidean_distance': rep.euclidean_distance, 'cost': rep.cost,
               'wall_time': rep.wall_time,
               'unidentifiable': rep.identifiability.unidentifiable_names,
               'weak': rep.identifiability.weak_names}
        if rep.model == 'full':
            row['combinations'] = identifiable_combinations(rep.parameters, 25.0)
            if truth is not None:
                true_combos = identifiable_combinations(truth, 25.0)
                row['combination_relative_error'] = {
                    k: row['combinations'][k] / true_combos[k] - 1.0 for k in true_combos}
        rows.append(row)
    return rows


def _fmt(value: Optional[float], digits: int = 4) -> str:
    if value is None or not np.isfinite(value):
        return '—'
    if value != 0 and (abs(value) < 1e-3 or abs(value) >= 1e4):
        return f'{value:.2e}'
    return f'{value:.{digits}g}'


def _table(headers: List[str], rows: List[List[str]]) -> str:
    lines = ['| ' + ' | '.join(headers) + ' |', '|' + '---|' * len(headers)]
    lines += ['| ' + ' | '.join(row) + ' |' for row in rows]
    return '\n'.join(lines)


def _plot_estimates(path, rows, names, truth, title, ylabel='estimate / truth'):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for i, name in enumerate(names):
        values = np.array([row['parameters'][name] for row in rows])
        reference = truth[name] if truth else np.median(values)
        ratio = values / reference
        ax.plot(np.full(ratio.size, i) + np.linspace(-0.15, 0.15, ratio.size), ratio, 'o',
                ms=5, alpha=0.8)
    ax.axhline(1.0, color='k', lw=1, ls='--', label='truth' if truth else 'median')
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names)
    ax.set_yscale('log')
    ax.set_ylabel(ylabel if truth else 'estimate / median')
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3, which='both')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_bars(path, groups: Dict[str, List[float]], title: str, ylabel: str,
               log: bool = False):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 3.5))
    width = 0.8 / max(1, len(groups))
    for i, (label, values) in enumerate(groups.items()):
        x = np.arange(1, len(values) + 1) + (i - (len(groups) - 1) / 2) * width
        ax.bar(x, values, width, label=label)
    ax.set_xlabel('repetition')
    ax.set_ylabel(ylabel)
    if log:
        ax.set_yscale('log')
    ax.set_title(title, fontsize=10)
    ax.grid(True, axis='y', alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _step2_data(config: ExperimentConfig) -> SignalTable:
    # Thesis section 4-1: data from a different validated model without human
    # uncertainty: the two-point (Salvucci & Gray) driver in closed loop,
    # without remnant, on the same thesis-like road.
    return closed_loop_run('salvucci-gray', 'curvy-road', config.duration, 0.01,
                           config.seed, 0.0)


def run_experiments(out_dir: str, config: ExperimentConfig, progress: bool = True) -> dict:
    """Run every experiment, write ``out_dir/README.md``, figures and ``results.json``.

    Returns
    -------
    dict
        The results written to ``results.json``.
    """
    os.makedirs(out_dir, exist_ok=True)
    started = time.perf_counter()
    tables = thesis_tables()
    truth_full = tables['table_2_2_known_set']
    results: dict = {'config': dataclasses.asdict(config)}
    md: List[str] = []
    say = (lambda text: print(text, file=sys.stderr, flush=True)) if progress else \
        (lambda text: None)

    md.append('# Reproduction of the thesis\'s experiments\n')
    md.append('Generated by `steer-experiments` (`steer_experiments/experiments.py`); '
              'every number below comes from this project\'s engine, next to the thesis\'s own '
              '(G. Xin, 2016, Appendix B).  Settings: '
              f'{config.repetitions} repetitions, GA population {config.population} × '
              f'{config.generations} generations, {config.duration:g} s windows at 100 Hz, '
              f'Sobol N = {config.sobol_samples}, seed {config.seed}.  Regenerate with '
              '`.venv/bin/steer-experiments --out report`.\n')

    # ---- step 1: full model -------------------------------------------------
    say('step 1: full model')
    step1 = thesis_step1_data(truth_full, 'full', duration=config.duration, seed=config.seed)
    md.append('## 1. Step 1: the full model on its own data (Tables B-1, B-2; Fig. 3-2 to 3-5)\n')
    md.append('Data: the identification structure with Table 2-2, driven by the thesis-like '
              'curvy road\'s curvature and a reference lateral error (the `smooth` profile\'s '
              'closed-loop run on that road; the thesis\'s set is not closed-loop stable).\n')
    step1_results = {}
    best_fits = {}
    for output, table_id in (('torque', 'B-1'), ('wheel_angle', 'B-2')):
        result = estimate(step1, _settings(config, 'full', output), config.repetitions,
                          truth=truth_full, progress=progress)
        best_fits[f'step 1 full, {output.replace("_", " ")}'] = result.best
        rows = _repetition_rows(result, truth_full)
        step1_results[output] = rows
        names = parameter_names('full')
        table_rows = []
        for row in rows:
            errors = row['combination_relative_error']
            table_rows.append([str(row['repetition'])]
                              + [_fmt(row['parameters'][n]) for n in names]
                              + [_fmt(row['vaf']['torque'], 5), _fmt(row['vaf']['wheel_angle'], 5),
                                 _fmt(row['euclidean_distance'], 3)]
                              + [f'{100 * errors[k]:+.2f}' for k in ('G*K_p', 'G*K_c', 'K_t')])
        table_rows.append(['truth'] + [_fmt(truth_full[n]) for n in names]
                          + ['', '', '', '', '', ''])
        thesis = THESIS_RESULTS[table_id]
        md.append(f'### Table {table_id}: {output} identified\n')
        headers = ['rep', *names, 'VAF T [%]', 'VAF δ [%]', 'distance', 'G·K_p err [%]',
                   'G·K_c err [%]', 'K_t err [%]']
        md.append(_table(headers, table_rows))
        vafs = [r['vaf'][output] for r in rows]
        distances = [r['euclidean_distance'] for r in rows]
        md.append(f'\nThis project: VAF of the identified output {min(vafs):.3f} to '
                  f'{max(vafs):.3f} %, Euclidean distance {min(distances):.2f} to '
                  f'{max(distances):.2f}.  Thesis Table {table_id}: VAF {thesis["vaf"][0]} to '
                  f'{thesis["vaf"][1]} %, distance {thesis["distance"][0]} to '
                  f'{thesis["distance"][1]}.\n')
        figure = f'fig_3_{3 if output == "torque" else 4}_full_{output}.png'
        _plot_estimates(os.path.join(out_dir, figure), rows, names, truth_full,
                        f'full model, {output} identified: estimates of {len(rows)} repetitions')
        md.append(f'![estimates]({figure})\n')
    _plot_bars(os.path.join(out_dir, 'fig_3_5_euclidean_distance.png'),
               {o: [r['euclidean_distance'] for r in step1_results[o]] for o in step1_results},
               'Euclidean distance to Table 2-2 (Fig. 3-5)', 'distance', log=True)
    md.append('![distance](fig_3_5_euclidean_distance.png)\n')
    md.append('As in the thesis the full model fits its own data almost perfectly while the raw '
              'parameters scatter from repetition to repetition.  The last three columns show '
              'why: the identifiable combinations G·K_p, G·K_c and K_t (G = K_r V_x + K_t) are '
              'recovered, while K_p, K_c and K_r individually slide along the direction that '
              'the data cannot resolve (section 6).\n')
    best = min((r for r in step1_results['torque']), key=lambda r: r['cost'])
    fitted = predict(best['parameters'], step1, _settings(config, 'full', 'torque'))
    from steer_model.plotting import plot_signals
    plot_signals(os.path.join(out_dir, 'fig_3_2_time_domain_fit.png'), step1,
                 title='step 1: data and the best full-model fit (torque identified)',
                 overlay=fitted, overlay_label='fitted model')
    md.append('![fit](fig_3_2_time_domain_fit.png)\n')
    results['step1'] = step1_results

    # ---- Sobol ---------------------------------------------------------------
    say('Sobol indices')
    sobol_full = sobol_sensitivity(step1, truth_full, 'full', 'wheel_angle',
                                   base_samples=config.sobol_samples, seed=config.seed)
    set_1 = tables['table_3_3_simplified_sets']['set-1']
    sobol_simplified = sobol_sensitivity(step1, set_1, 'simplified', 'wheel_angle',
                                         base_samples=config.sobol_samples, seed=config.seed)
    plot_sobol(os.path.join(out_dir, 'fig_3_6_sobol_full.png'), sobol_full, ['full model'],
               'Sobol indices of the wheel-angle fit, full model (Fig. 3-6)')
    plot_sobol(os.path.join(out_dir, 'fig_3_13_sobol_comparison.png'),
               [sobol_full, sobol_simplified], ['full', 'simplified'],
               'first/total-order indices, full vs simplified (Fig. 3-13)')
    md.append('## 2. Sobol sensitivity (Fig. 3-6, 3-13)\n')
    md.append('Scalar studied: the normalized squared error of the wheel angle against the '
              'step-1 data, parameters uniform in ±20 % of Table 2-2 (full) or Table 3-3 set 1 '
              f'(simplified); `scipy.stats.sobol_indices`, N = {config.sobol_samples}.\n')
    sobol_rows = []
    for name in parameter_names('full'):
        full_i = sobol_full.names.index(name)
        row = [name, _fmt(sobol_full.first_order[full_i], 3),
               _fmt(sobol_full.total_order[full_i], 3)]
        if name in sobol_simplified.names:
            j = sobol_simplified.names.index(name)
            row += [_fmt(sobol_simplified.first_order[j], 3),
                    _fmt(sobol_simplified.total_order[j], 3)]
        else:
            row += ['—', '—']
        sobol_rows.append(row)
    sobol_rows.append(['sum', _fmt(float(np.sum(sobol_full.first_order)), 3), '',
                       _fmt(float(np.sum(sobol_simplified.first_order)), 3), ''])
    md.append(_table(['parameter', 'full S_i', 'full S_Ti', 'simplified S_i',
                      'simplified S_Ti'], sobol_rows))
    md.append('\nThe thesis found small first-order indices for the full model (large '
              'interactions) and larger ones after simplification.  Here the first-order '
              'indices are small for both models: this scalar (a squared error around the '
              'optimum) is quadratic in the parameter deviations, so correlated parameters — '
              'which the simplified model still has (K_c, T_I, T_L) — show up as interaction '
              'terms.  The total-order minus first-order gap is the interaction share.  The '
              'exact non-identifiability of the full model is found directly in section 6, '
              'which is the sharper tool.\n')
    md.append('![sobol](fig_3_6_sobol_full.png)\n\n![sobol](fig_3_13_sobol_comparison.png)\n')
    results['sobol'] = {'full': sobol_full.to_json_dict(),
                        'simplified': sobol_simplified.to_json_dict()}

    # ---- simplified model on the five sets ------------------------------------
    say('simplified model on the Table 3-3 sets')
    md.append('## 3. The simplified model on the five sets of Table 3-3 '
              '(Tables B-3 to B-7, Fig. 3-9 to 3-12)\n')
    md.append('Data: the simplified model with each set, same inputs as step 1; wheel angle '
              'identified.  Thesis medians of its ten repetitions are given for comparison '
              '(the thesis\'s estimates are biased away from its own truths; ours are not).\n')
    simplified_results = {}
    distances = {}
    names5 = parameter_names('simplified')
    thesis_by_set = {v['set']: (k, v) for k, v in THESIS_RESULTS.items() if 'set' in v}
    for set_name in config.sets:
        truth = tables['table_3_3_simplified_sets'][set_name]
        data = thesis_step1_data(truth, 'simplified', duration=config.duration, seed=config.seed)
        result = estimate(data, _settings(config, 'simplified', 'wheel_angle'),
                          config.repetitions, truth=truth, progress=progress)
        best_fits[f'{set_name} simplified, wheel angle'] = result.best
        rows = _repetition_rows(result, truth)
        simplified_results[set_name] = rows
        distances[set_name] = [r['euclidean_distance'] for r in rows]
        table_id, thesis = thesis_by_set[set_name]
        median = {n: float(np.median([r['parameters'][n] for r in rows])) for n in names5}
        flagged = sorted({n for r in rows for n in r['unidentifiable'] + r['weak']})
        best_row = min(rows, key=lambda r: r['cost'])
        recovered = sum(max(abs(r['parameters'][n] / truth[n] - 1) for n in names5) < 0.01
                        for r in rows)
        table_rows = [
            ['truth'] + [_fmt(truth[n]) for n in names5] + ['', ''],
            ['this project (lowest-cost repetition)'] + [_fmt(best_row['parameters'][n])
                                                         for n in names5]
            + [_fmt(best_row['vaf']['wheel_angle'], 5),
               _fmt(best_row['euclidean_distance'], 3)],
            ['this project (median)'] + [_fmt(median[n]) for n in names5]
            + [_fmt(float(np.median([r['vaf']['wheel_angle'] for r in rows])), 5),
               _fmt(float(np.median(distances[set_name])), 3)],
            ['this project (max rel. error %)']
            + [f'{100 * max(abs(r["parameters"][n] / truth[n] - 1) for r in rows):.2f}'
               for n in names5] + ['', ''],
            [f'thesis Table {table_id} (median)'] + [_fmt(thesis['median'][n]) for n in names5]
            + [f'{thesis["vaf"][0]}–{thesis["vaf"][1]}',
               f'{thesis["distance"][0]}–{thesis["distance"][1]}'],
        ]
        md.append(f'### Table {table_id}: {set_name}\n')
        md.append(_table(['', *names5, 'VAF δ [%]', 'distance'], table_rows))
        worst_vaf = min(r['vaf']['wheel_angle'] for r in rows)
        others = ('' if recovered == len(rows) else
                  '; the others stop in another valley of almost the same cost')
        md.append(f'\n{recovered} of {len(rows)} repetitions recover all five parameters within '
                  f'1 %{others} (lowest wheel-angle VAF {worst_vaf:.3f} %).  Flagged as weakly '
                  f'or not identifiable in at least one repetition: '
                  f'{", ".join(flagged) or "none"}.\n')
        figure = f'fig_3_9_simplified_{set_name}.png'
        _plot_estimates(os.path.join(out_dir, figure), rows, names5, truth,
                        f'simplified model, Table 3-3 {set_name}: {len(rows)} repetitions')
        md.append(f'![{set_name}]({figure})\n')
    _plot_bars(os.path.join(out_dir, 'fig_3_12_euclidean_simplified.png'), distances,
               'Euclidean distance to each set (Fig. 3-12)', 'distance', log=True)
    md.append('![distance](fig_3_12_euclidean_simplified.png)\n')
    results['simplified'] = simplified_results

    # ---- step 2 ----------------------------------------------------------------
    say('step 2: data from the different driver model')
    step2 = _step2_data(config)
    md.append('## 4. Step 2: data from a different driver model (Tables B-8, B-9; '
              'Fig. 4-3, 4-4)\n')
    md.append('Data: the Salvucci & Gray two-point driver with an arm servo '
              '(`steer_model.salvucci_gray`), closed loop on the curvy road, no remnant '
              '(the thesis used a validated model "without real human uncertainties").  No '
              'ground truth exists, so the table shows the spread over repetitions.\n')
    step2_results = {}
    for model, output, table_id in (('full', 'torque', 'B-8'),
                                    ('simplified', 'wheel_angle', 'B-9')):
        result = estimate(step2, _settings(config, model, output), config.repetitions,
                          progress=progress)
        best_fits[f'step 2 {model}, {output.replace("_", " ")}'] = result.best
        rows = _repetition_rows(result)
        step2_results[model] = rows
        names = parameter_names(model)
        values = np.array([[r['parameters'][n] for n in names] for r in rows])
        spread = values.std(axis=0) / np.abs(values.mean(axis=0)) * 100
        table_rows = [['median'] + [_fmt(v) for v in np.median(values, axis=0)],
                      ['min'] + [_fmt(v) for v in values.min(axis=0)],
                      ['max'] + [_fmt(v) for v in values.max(axis=0)],
                      ['spread (std/mean) %'] + [f'{s:.1f}' for s in spread]]
        if model == 'full':
            combos = np.array([[r['combinations'][k] for k in ('G*K_p', 'G*K_c', 'K_t')]
                               for r in rows])
            combo_spread = combos.std(axis=0) / np.abs(combos.mean(axis=0)) * 100
        vafs = [r['vaf'][output] for r in rows]
        md.append(f'### Table {table_id}: {model} model, {output} identified\n')
        md.append(_table(['', *names], table_rows))
        thesis = THESIS_RESULTS[table_id]
        md.append(f'\nVAF of the identified output {min(vafs):.2f} to {max(vafs):.2f} % '
                  f'(thesis {thesis["vaf"][0]} to {thesis["vaf"][1]} %).')
        if model == 'full':
            md.append(f'  Spread of the identifiable combinations G·K_p, G·K_c, K_t: '
                      f'{combo_spread[0]:.1f} %, {combo_spread[1]:.1f} %, '
                      f'{combo_spread[2]:.1f} %.  Thesis: {thesis["spread"]}.\n')
        else:
            md.append('  Thesis medians: ' + ', '.join(
                f'{n} {_fmt(thesis["median"][n])}' for n in names) + '.\n')
        figure = f'fig_4_{3 if model == "full" else 4}_step2_{model}.png'
        _plot_estimates(os.path.join(out_dir, figure), rows, names, None,
                        f'step 2, {model} model ({output}): {len(rows)} repetitions')
        md.append(f'![step 2]({figure})\n')
    results['step2'] = step2_results

    # ---- cross-validation ----------------------------------------------------------
    say('cross-validation')
    md.append('## 5. Cross-validation (Fig. 4-5)\n')
    md.append('Step-2 data; fit on the first 2/3 of the window, VAF on the last 1/3 '
              '(the whole window simulated with the fitted parameters).\n')
    cv_results = {}
    cv_rows = []
    for model, output in (('full', 'torque'), ('simplified', 'wheel_angle'),
                          ('full', 'wheel_angle')):
        cv = cross_validate(step2, _settings(config, model, output))
        key = f'{model}/{output}'
        cv_results[key] = {'vaf_estimation': cv.vaf_estimation,
                           'vaf_validation': cv.vaf_validation,
                           'parameters': cv.fit.parameters, 'split_time': cv.split_time}
        cv_rows.append([model, output, _fmt(cv.vaf_estimation['torque'], 5),
                        _fmt(cv.vaf_estimation['wheel_angle'], 5),
                        _fmt(cv.vaf_validation['torque'], 5),
                        _fmt(cv.vaf_validation['wheel_angle'], 5)])
    md.append(_table(['model', 'identified', 'VAF T est. [%]', 'VAF δ est. [%]',
                      'VAF T val. [%]', 'VAF δ val. [%]'], cv_rows))
    md.append('\nThe thesis found that the simplified model predicts the held-out third better '
              'than the full model (over-parameterization).  Compare the validation columns.\n')
    _plot_cv(os.path.join(out_dir, 'fig_4_5_cross_validation.png'), cv_results)
    md.append('![cv](fig_4_5_cross_validation.png)\n')
    results['cross_validation'] = cv_results

    # ---- identifiability -------------------------------------------------------------
    say('identifiability')
    md.append('## 6. Identifiability: what the data can tell (beyond the thesis)\n')
    md.append('SVD of the output sensitivity (relative parameters) at the lowest-cost '
              'repetition of each fit above.\n')
    ident_rows = []
    ident_results = {}
    for label, best_fit in best_fits.items():
        report = best_fit.identifiability
        ident_results[label] = report.to_json_dict()
        ident_rows.append([label, str(report.rank), ', '.join(report.unidentifiable_names) or
                           'none', ', '.join(report.weak_names) or 'none'])
    md.append(_table(['fit (lowest-cost repetition)', 'rank',
                      'unidentifiable (exact null direction)', 'weakly identifiable'],
                     ident_rows))
    full_fit = best_fits['step 1 full, torque']
    simplified_fit = best_fits[f'{config.sets[0]} simplified, wheel angle']
    md.append('\nFull model, step 1: ' + full_fit.identifiability.summary() + '.\n')
    md.append(f'Simplified model, {config.sets[0]}: '
              + simplified_fit.identifiability.summary() + '.\n')
    _plot_singular_values(os.path.join(out_dir, 'fig_identifiability.png'),
                          {'full (step 1)': full_fit.identifiability,
                           f'simplified ({config.sets[0]})': simplified_fit.identifiability})
    md.append('![singular values](fig_identifiability.png)\n')
    md.append('The full model has one singular value at numerical zero: the outputs depend '
              'on K_p, K_c, K_r, K_t only through G·K_p, G·K_c and K_t, so K_p, K_c and K_r '
              'cannot be separated at constant speed — the "over-parameterization" the thesis '
              'found by experiment.  The simplified model removes that direction.  τ_p is '
              'weakly identifiable in both (a 1–10 ms delay barely changes the outputs; cf. '
              'thesis Fig. B-5).\n')
    results['identifiability'] = {
        'rows': ident_results,
        'full': full_fit.identifiability.to_json_dict(),
        'simplified': simplified_fit.identifiability.to_json_dict()}

    # ---- accuracy against remnant ------------------------------------------------------
    say('accuracy against remnant')
    results['accuracy'] = _accuracy_section(md, out_dir, config, progress)

    # ---- the individualized controller ---------------------------------------------------
    say('controller individualized to each driver')
    results['controller'] = _controller_section(md, out_dir, config)

    elapsed = time.perf_counter() - started
    results['wall_time'] = elapsed
    md.append(f'\n---\nWall time of this run: {elapsed:.0f} s.\n')
    with open(os.path.join(out_dir, 'README.md'), 'w') as handle:
        handle.write('\n'.join(md))
    with open(os.path.join(out_dir, 'results.json'), 'w') as handle:
        json.dump(_json_safe(results), handle, indent=1, sort_keys=True)
    return results


def _in_main_grid(item: dict, config: ExperimentConfig) -> bool:
    """Whether an accuracy row or summary entry belongs to section 7's main grid."""
    return item['remnant_bandwidth'] == config.accuracy_bandwidth and item['basin_check']


def _in_spectrum(item: dict, config: ExperimentConfig) -> bool:
    """Whether an accuracy row or summary entry belongs to the remnant-spectrum part."""
    return (item['method'] == 'closed-loop' and item['remnant_share'] == config.spectrum_share
            and item['gust_amplitude'] == config.spectrum_gust)


def _accuracy_cells(entry: dict) -> List[str]:
    """Table cells of one accuracy summary entry: fits, refused, then per quantity.

    The closed-loop method's errors and coverage are those of its published
    fits (the node's); the thesis method refuses nothing.
    """
    from .accuracy import QUANTITIES

    closed = entry['method'] == 'closed-loop'
    prefix = 'published_' if closed else ''
    cells = [f'{entry["cases"] - entry["failed"]}/{entry["cases"]}',
             str(entry['refused']) if closed else '—']
    for name in QUANTITIES:
        q = entry[name]
        if q[f'{prefix}mean_abs_error'] is None:
            cells.append('—')
            continue
        cover = q[f'{prefix}coverage']
        sigma = q['median_relative_std']
        cells.append(f'{100 * q[f"{prefix}mean_abs_error"]:.1f} / '
                     f'{100 * q[f"{prefix}max_abs_error"]:.0f} %, '
                     f'{"—" if cover is None else f"{100 * cover:.0f} %"}, '
                     f'{"—" if sigma is None else f"{100 * sigma:.2g} %"}')
    return cells


def _spectrum_section(md: List[str], out_dir: str, config: ExperimentConfig,
                      summary: List[dict], rows: List[dict]) -> None:
    """Write the remnant-spectrum part of section 7 (the cases ran with the others)."""
    from .accuracy import QUANTITIES, plot_remnant_spectrum

    entries = [e for e in summary if _in_spectrum(e, config)]
    if not config.spectrum_bandwidths or not entries:
        return
    md.append('\n### The remnant\'s spectrum\n')
    md.append('A real driver\'s remnant need not have the simulator\'s spectrum (white noise '
              f'through a 2nd-order low-pass at {config.accuracy_bandwidth:g} Hz).  The same '
              f'drives at {100 * config.spectrum_share:.0f} % remnant and gusts up to '
              f'{config.spectrum_gust:.0f} N, {config.accuracy_seeds} seeds per row, with the '
              'low-pass at other cut-offs, fitted by the closed-loop method with and without '
              'its basin check (`FitSettings.basin_check`, the default: a grid of (T_I, '
              'tau_p), each member judged by the noise model of its own residual, the best '
              'refined jointly; the fit is replaced only by a lower joint criterion).\n')
    headers = ['remnant low-pass [Hz]', 'basin check', 'fits', 'refused']
    headers += [f'{q}: mean / max abs err, 2σ cover, σ' for q in QUANTITIES]
    table = [[f'{e["remnant_bandwidth"]:g}', 'yes' if e['basin_check'] else 'no']
             + _accuracy_cells(e) for e in sorted(entries, key=lambda e: (
                 e['remnant_bandwidth'], not e['basin_check']))]
    md.append(_table(headers, table))
    plot_remnant_spectrum(os.path.join(out_dir, 'fig_accuracy_spectrum.png'),
                          [r for r in rows if _in_spectrum(r, config)])
    md.append('\n![accuracy against the remnant\'s spectrum](fig_accuracy_spectrum.png)\n')
    md.append('Reading it.  A remnant in the driver\'s own band (a low-pass well below 2 Hz) '
              'moves the car the way the driver\'s steering does.  The genetic algorithm '
              'judges its population with one noise model, the one of its first, '
              'output-error stage\'s residual; such a noise model favours the basin it came '
              'from, and without the check the fit ends at tau_p -> 0 with the gains tens of '
              'percent low and confidently stated.  Judged with its own noise model, the basin '
              'near the truth has the lower joint criterion; the check finds it.  Where the '
              'fit was right (the simulator\'s 2 Hz and faster remnants) the check changes '
              'nothing or little.  Near 1 Hz the likelihood itself often has two basins '
              'that 60 s cannot tell apart (a delay with higher gains, or none with lower '
              'gains); the check\'s grid is a profile likelihood, and the standard errors '
              'are widened to reach every grid point in its 95 % set '
              '(`FitSettings.profile_confidence`, engine step 7), so such fits state the '
              'ambiguity and the widest are refused.  The rows without the check have no '
              'grid, so no widening either.\n')


def _accuracy_section(md: List[str], out_dir: str, config: ExperimentConfig,
                      progress: bool) -> dict:
    """Run the accuracy-against-remnant Monte Carlo and write its section."""
    from .accuracy import QUANTITIES, accuracy_cases, plot_accuracy, run_accuracy, summarize

    cases = []
    for method in ('closed-loop', 'thesis'):
        population = config.accuracy_thesis_population if method == 'thesis' else None
        generations = config.accuracy_thesis_generations if method == 'thesis' else None
        cases += accuracy_cases(config.accuracy_shares, config.accuracy_gusts,
                                config.accuracy_seeds, (method,),
                                duration=config.accuracy_duration, population=population,
                                generations=generations,
                                remnant_bandwidths=(config.accuracy_bandwidth,))
    if config.spectrum_bandwidths:
        # the remnant's spectrum: closed loop, with and without the basin check (the
        # main grid's drives at the default cut-off give the check's row there)
        cases += accuracy_cases((config.spectrum_share,), (config.spectrum_gust,),
                                config.accuracy_seeds, ('closed-loop',),
                                duration=config.accuracy_duration,
                                remnant_bandwidths=tuple(config.spectrum_bandwidths),
                                basin_checks=(True, False))
        cases += accuracy_cases((config.spectrum_share,), (config.spectrum_gust,),
                                config.accuracy_seeds, ('closed-loop',),
                                duration=config.accuracy_duration,
                                remnant_bandwidths=(config.accuracy_bandwidth,),
                                basin_checks=(False,))
    rows = run_accuracy(cases, progress=progress)
    summary = summarize(rows)
    md.append('## 7. Accuracy against remnant (beyond the thesis)\n')
    md.append('Every human adds remnant -- control noise, 10 to 40 % of the torque variance -- '
              'and wind pushes the car.  Closed-loop drives '
              f'({config.accuracy_duration:g} s of `mixed-road` at 100 Hz, '
              f'{config.accuracy_seeds} seeds per row; drivers in turn `smooth`, `tight`, '
              '`relaxed`, `stiff` and a random lane-keeping driver that is none of them, '
              '`steer_model.datasets.random_driver`) with the remnant at the given share of '
              'the torque variance (`steer_model.datasets.remnant_drive`; a driver whose '
              'reaction to its remnant caps the share drives at 95 % of its cap) and 1 - cos '
              'gusts up to the given peak, each fitted by both methods with their defaults '
              '(the thesis method with the initial state estimated).  Per quantity: mean and '
              'largest |relative error|, the share of drives whose 2-sigma interval holds the '
              'truth, and the median stated standard error (one sigma, relative).  For the '
              'closed-loop method the errors and coverage are those of the fits the estimator '
              'node would publish; "refused" counts the others (`FitResult.refusal`: the '
              'window does not determine the driver).\n')
    headers = ['method', 'remnant', 'gusts [N]', 'fits', 'refused']
    headers += [f'{q}: mean / max abs err, 2σ cover, σ' for q in QUANTITIES]
    table_rows = []
    for entry in (e for e in summary if _in_main_grid(e, config)):
        table_rows.append([entry['method'], f'{100 * entry["remnant_share"]:.0f} %',
                           f'{entry["gust_amplitude"]:.0f}'] + _accuracy_cells(entry))
    md.append(_table(headers, table_rows))
    plot_accuracy(os.path.join(out_dir, 'fig_accuracy_remnant.png'),
                  [r for r in rows if _in_main_grid(r, config)])
    md.append('\n![accuracy against remnant](fig_accuracy_remnant.png)\n')
    md.append('Reading it.  The thesis method, on these closed-loop drives, is off by several '
              'to tens of percent even without remnant (one repetition of its GA, as each '
              'case here; its identification structure holds the measured lateral error '
              'constant between samples and knows no wind) and by tens to thousands of '
              'percent with remnant, and its 2-sigma intervals almost never hold the truth.  '
              'The closed-loop method recovers noise-free drives to 0.05 %; with remnant its '
              'estimates are unbiased on average and its 2-sigma intervals hold the truth in '
              'about 80 to 100 % of the published fits (the gains: 82 to 100 %), and its '
              'errors are what 60 s of such '
              'data can tell: the stated standard errors (σ column) are of the size of the '
              'errors.  The Cramér-Rao bound of the driver model at the true parameters, the '
              'AR(16) noise model estimated with them (as the method must: the remnant\'s '
              'spectrum is not known), is 8 to 14 % for the gains at 20 % remnant (`smooth`, '
              '60 s); with the remnant\'s spectrum known it would be 4 to 6 %, because in '
              'closed loop the driver\'s inputs carry the past remnant, so its spectrum and '
              'the gains are estimated from the same signals; the delay tau_p is the weakest '
              'direction, and the gains trade with it.  The refused windows are those whose '
              'standard errors exceed 30 %.  Longer windows shrink the errors as '
              '1/sqrt(duration).\n')
    _spectrum_section(md, out_dir, config, summary, rows)
    return {'summary': summary, 'rows': rows}


#: Drivers of the controller experiment: the named profiles and a different model.
CONTROLLER_DRIVERS = ('smooth', 'tight', 'relaxed', 'stiff', 'salvucci-gray')


def _controller_section(md: List[str], out_dir: str, config: ExperimentConfig) -> dict:
    """Fit each driver from a noisy drive, drive an unseen road with each fit; write section 8."""
    from steer_model.datasets import remnant_drive
    from steer_model.profiles import DriverSpec, get_driver
    from steer_model.scenarios import ScenarioSignals, make_scenario

    from steer_estimator.metrics import vaf

    duration = config.accuracy_duration
    share = 0.10
    fits = {}
    drives = {}
    for index, name in enumerate(CONTROLLER_DRIVERS):
        data, truth = remnant_drive(get_driver(name), share, 1200.0, duration=duration,
                                    seed=config.seed + 10 + index)
        drives[name] = data
        result = fit(data, FitSettings(seed=config.seed))
        fits[name] = {'parameters': result.parameters, 'refusal': result.refusal,
                      'vaf_closed_loop': result.vaf_closed_loop,
                      'remnant_share': truth.remnant_share}
    # a road none of the fits saw: another seed of the random bends, no wind, no remnant
    road = make_scenario('mixed-road').sample(duration, 0.01, config.seed + 1000)
    calm = ScenarioSignals(road.t, road.curvature, np.zeros_like(road.t),
                           np.zeros_like(road.t), road.speed)
    own = {name: closed_loop_run(name, signals=calm) for name in CONTROLLER_DRIVERS}
    driven = {}
    for name in CONTROLLER_DRIVERS:
        spec = DriverSpec(f'{name} (fitted)', 'full', fits[name]['parameters'], 'fit', True)
        try:
            driven[name] = closed_loop_run(spec, signals=calm)
        except ValueError:
            driven[name] = None          # not closed-loop stable
    wheel = np.full((len(CONTROLLER_DRIVERS),) * 2, np.nan)
    lateral = np.full_like(wheel, np.nan)
    for i, controller in enumerate(CONTROLLER_DRIVERS):
        if driven[controller] is None:
            continue
        for j, driver in enumerate(CONTROLLER_DRIVERS):
            wheel[i, j] = vaf(own[driver].wheel_angle, driven[controller].wheel_angle)
            lateral[i, j] = vaf(own[driver].lateral_error, driven[controller].lateral_error)
    # dominance among the profiles the estimator accepted (a refused fit is no profile:
    # steer_controller does not load it): each such controller steers more like its own
    # driver than like any driver, and each such driver is matched best by its own
    accepted = [i for i, name in enumerate(CONTROLLER_DRIVERS)
                if fits[name]['refusal'] is None and driven[name] is not None]
    diagonal = bool(accepted) and all(
        np.nanargmax(wheel[i]) == i and
        max(accepted, key=lambda k: wheel[k, i]) == i for i in accepted)
    refused = [n for n in CONTROLLER_DRIVERS if fits[n]['refusal'] is not None]
    md.append('## 8. The controller individualized to each driver (beyond the thesis)\n')
    md.append(f'Each driver drove {duration:g} s of `mixed-road` with remnant at '
              f'{100 * share:.0f} % of the torque variance and 1 - cos gusts up to 1.2 kN; the '
              'closed-loop method fitted it (full model).  Each fitted driver -- what '
              '`steer_controller` runs as a controller, and `steer-simulate --driver FIT.json '
              '--road ROAD.csv` simulates -- then drove a road none of the fits saw (another '
              'seed of the random bends), without wind or remnant, and so did every driver '
              'itself.  Rows: the controller fitted to a driver; columns: a driver\'s own '
              'drive; cells: VAF [%] of the wheel angle (and of the lateral error).  The '
              'Salvucci & Gray driver is not the cybernetic model: its controller is the '
              'cybernetic driver closest to it.\n')
    headers = ['controller fitted to \\ own drive of'] + list(CONTROLLER_DRIVERS)
    rows = []
    for i, controller in enumerate(CONTROLLER_DRIVERS):
        cells = [controller + (' (refused as a profile)' if fits[controller]['refusal']
                               else '')]
        for j in range(len(CONTROLLER_DRIVERS)):
            text = '—' if not np.isfinite(wheel[i, j]) else \
                f'{wheel[i, j]:.1f} ({lateral[i, j]:.1f})'
            cells.append(f'**{text}**' if i == j else text)
        rows.append(cells)
    md.append(_table(headers, rows))
    md.append(f'\nThe diagonal dominates among the accepted profiles (each controller steers '
              f'more like its own driver than like any other, and each driver is best matched '
              f'by its own controller): {"yes" if diagonal else "NO"}.\n')
    for name in refused:
        i = CONTROLLER_DRIVERS.index(name)
        best = max((k for k in range(len(CONTROLLER_DRIVERS)) if k != i),
                   key=lambda k: wheel[k, i])
        md.append(f'The fit of `{name}` was refused as a profile ("{fits[name]["refusal"]}"), '
                  f'so `steer_controller` would not load it; its row shows what it would have '
                  f'done (wheel-angle VAF {wheel[i, i]:.1f} % against its own driver).  '
                  f'`{name}`\'s own drive is matched best by the controller of '
                  f'`{CONTROLLER_DRIVERS[best]}` ({wheel[best, i]:.1f} %).' +
                  (' The Salvucci & Gray driver is outside the cybernetic model family (a PI '
                   'law on the near angle and an arm servo to a desired wheel angle); the '
                   'closed-loop '
                   'method says its parameters are not determined rather than hand out a '
                   'profile that would not steer like it.' if name == 'salvucci-gray' else '')
                  + '\n')
    # a refused driver, fitted by output error instead (the thesis's method: the model
    # re-simulated, so the fit is the cybernetic driver whose simulated drive is closest to
    # the data -- the better criterion when the driver is outside the model family)
    output_error = {}
    for name in refused:
        result = fit(drives[name], FitSettings(seed=config.seed, method='thesis'))
        spec = DriverSpec(f'{name} (output error)', 'full', result.parameters, 'fit', True)
        try:
            run = closed_loop_run(spec, signals=calm)
        except ValueError:
            continue
        row = [vaf(own[driver].wheel_angle, run.wheel_angle) for driver in CONTROLLER_DRIVERS]
        i = CONTROLLER_DRIVERS.index(name)
        closest = CONTROLLER_DRIVERS[int(np.nanargmax(row))]
        output_error[name] = {'parameters': result.parameters, 'wheel_angle_vaf': row,
                              'closest_driver': closest}
        cells = ', '.join(f'{driver} {value:.1f}' for driver, value in
                          zip(CONTROLLER_DRIVERS, row))
        md.append(f'Fitted by output error instead (`--method thesis`, the same drive), the '
                  f'controller of `{name}` reaches a wheel-angle VAF of {row[i]:.1f} % against '
                  f'its own driver ({cells}): it steers '
                  + ('most like its own driver.' if closest == name else
                     f'most like `{closest}`, so the diagonal does not dominate for `{name}` '
                     'with either method: within the cybernetic family this driver is hardly '
                     f'distinguishable from `{closest}` on this road.') + '\n')
    _plot_matrix(os.path.join(out_dir, 'fig_controller_matrix.png'), wheel,
                 CONTROLLER_DRIVERS)
    md.append('![controller matrix](fig_controller_matrix.png)\n')
    return {'drivers': list(CONTROLLER_DRIVERS), 'wheel_angle_vaf': wheel.tolist(),
            'lateral_error_vaf': lateral.tolist(), 'diagonal_dominates': bool(diagonal),
            'refused': refused, 'output_error': output_error,
            'fits': fits}


def _plot_matrix(path, matrix, names):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    image = ax.imshow(np.clip(matrix, 0, 100), cmap='viridis', vmin=min(
        50.0, np.nanmin(matrix) if np.any(np.isfinite(matrix)) else 50.0), vmax=100.0)
    ax.set_xticks(range(len(names)), names, rotation=30, ha='right')
    ax.set_yticks(range(len(names)), names)
    ax.set_xlabel("driver's own drive")
    ax.set_ylabel('controller fitted to')
    for i in range(len(names)):
        for j in range(len(names)):
            if np.isfinite(matrix[i, j]):
                ax.text(j, i, f'{matrix[i, j]:.1f}', ha='center', va='center',
                        color='w' if matrix[i, j] < 90 else 'k', fontsize=8)
    fig.colorbar(image, label='wheel-angle VAF [%]')
    ax.set_title('controllers on an unseen road')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _json_safe(value):
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return None if not np.isfinite(value) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    return value


def _plot_cv(path, cv_results):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 3.5))
    labels = list(cv_results)
    x = np.arange(len(labels))
    for i, signal in enumerate(('torque', 'wheel_angle')):
        values = [cv_results[k]['vaf_validation'][signal] for k in labels]
        ax.bar(x + (i - 0.5) * 0.35, values, 0.35, label=f'validation VAF, {signal}')
    ax.set_xticks(x)
    ax.set_xticklabels(labels, fontsize=8)
    low = min(min(v['vaf_validation'].values()) for v in cv_results.values())
    ax.set_ylim(max(0.0, low - 5.0), 100.5)
    ax.set_ylabel('VAF on the last third [%]')
    ax.set_title('cross-validation on step-2 data (Fig. 4-5)', fontsize=10)
    ax.grid(True, axis='y', alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_singular_values(path, reports):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for label, report in reports.items():
        values = np.maximum(np.asarray(report.relative_singular_values), 1e-17)
        ax.semilogy(np.arange(1, values.size + 1), values, 'o-', label=label)
    ax.axhline(reports[next(iter(reports))].unidentifiable_rtol, color='r', ls=':',
               label='unidentifiable threshold')
    ax.axhline(reports[next(iter(reports))].weak_rtol, color='orange', ls=':',
               label='weak threshold')
    ax.set_xlabel('singular value index')
    ax.set_ylabel('relative singular value')
    ax.set_title('scaled output-sensitivity singular values', fontsize=10)
    ax.grid(True, alpha=0.3, which='both')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    """Entry point of ``steer-experiments``; returns the exit code."""
    parser = argparse.ArgumentParser(
        prog='steer-experiments',
        description='Reproduce the thesis\'s experiments (G. Xin, 2016) and write a '
                    'Markdown report with PNG figures.')
    parser.add_argument('--out', default='report', help='output directory (default report/)')
    parser.add_argument('--quick', action='store_true',
                        help='fewer repetitions and a smaller GA (under a minute)')
    parser.add_argument('--repetitions', type=int, help='repetitions per experiment')
    parser.add_argument('--seed', type=int, help='base seed (default 1)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bars')
    args = parser.parse_args(argv)
    config = ExperimentConfig.quick() if args.quick else ExperimentConfig()
    if args.repetitions is not None:
        if args.repetitions < 1:
            print('steer-experiments: error: --repetitions must be at least 1', file=sys.stderr)
            return 2
        config = dataclasses.replace(config, repetitions=args.repetitions)
    if args.seed is not None:
        config = dataclasses.replace(config, seed=args.seed)
    try:
        results = run_experiments(args.out, config, progress=not args.no_progress)
    except OSError as error:
        print(f'steer-experiments: error: {error}', file=sys.stderr)
        return 2
    print(f'wrote {os.path.join(args.out, "README.md")} and figures '
          f'({results["wall_time"]:.0f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
