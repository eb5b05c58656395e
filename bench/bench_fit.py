#!/usr/bin/env python3
"""Benchmark of the estimation engine (issue 3): run by hand, not in the tests.

For a 60 s window at 100 Hz (thesis-like step-1 data, Table 2-2, full model,
both outputs) it measures, in one run on this machine:

* the warm-up (numba JIT compile or cache load of the simulation kernels),
  reported separately;
* one default fit (GA 200 x 100 + Levenberg-Marquardt), median of a few;
* a naive baseline: per candidate, a Python loop over the 6,000 time steps
  (numpy matrix-vector products, ``scipy.linalg.expm`` for the ZOH), timed
  on a few candidates and extrapolated to the thesis's 20,000 simulations of
  one GA run;
* a warm-started LM refit from a nearby estimate (the global estimate with
  every parameter perturbed by up to +-5 %), median of a few.

Usage::

    .venv/bin/python bench/bench_fit.py [--repeats 3] [--naive-candidates 5] [--json OUT]
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time

import numpy as np
import scipy.linalg
from steer_model import build_system, get_driver
from steer_model.datasets import thesis_step1_data

from steer_estimator import FitSettings, WindowObjective, fit
from steer_estimator.ga import run_ga

TARGET_FIT_S = 3.0
TARGET_RATIO = 50.0
TARGET_WARM_S = 0.3
THESIS_SIMULATIONS = 200 * 100


def naive_sse(params, inputs, targets, dt):
    """One candidate, the plain way: scipy expm ZOH and a Python time loop.

    Kept lean on purpose (two matrix-vector products per step, the outputs
    read off the state as ``C`` selects them, Python-float accumulation), so
    that the speed-up is not inflated by a clumsy baseline.
    """
    system = build_system(params[None, :], validate=False)
    A, B, C = system.A[0], system.B[0], system.C
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A * dt
    M[:n, n:] = B * dt
    E = scipy.linalg.expm(M)
    Ad, Bd = E[:n, :n], E[:n, n:]
    torque_state = int(np.argmax(C[0]))
    wheel_state = int(np.argmax(C[1]))
    x = np.zeros(n)
    sse_torque = sse_wheel = 0.0
    for k in range(inputs.shape[0]):
        error_torque = x[torque_state] - targets[k, 0]
        error_wheel = x[wheel_state] - targets[k, 1]
        sse_torque += error_torque * error_torque
        sse_wheel += error_wheel * error_wheel
        x = Ad @ x + Bd @ inputs[k]
    return np.array([sse_torque, sse_wheel])


def main(argv=None):
    """Run the benchmark and print the table; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--repeats', type=int, default=3, help='timed repeats (median)')
    parser.add_argument('--naive-candidates', type=int, default=5)
    parser.add_argument('--json', help='also write the numbers to this JSON file')
    args = parser.parse_args(argv)

    data = thesis_step1_data(duration=60.0)
    truth = get_driver('table-2-2').values
    settings = FitSettings()
    load_start = os.getloadavg()[0]
    print(f'window: {len(data)} samples, {data.duration + data.dt:.0f} s at {data.dt:g} s; '
          f'{os.cpu_count()} CPU(s), {platform.python_implementation()} '
          f'{platform.python_version()}', flush=True)

    start = time.perf_counter()
    fit(data.slice(0, 1000), FitSettings(population=10, generations=1, lm_starts=1))
    warmup = time.perf_counter() - start

    fits, cpu_times = [], []
    for repeat in range(args.repeats):
        cpu_start = time.process_time()
        result = fit(data, settings.replace(seed=repeat), truth=truth)
        cpu_times.append(time.process_time() - cpu_start)
        fits.append(result)
        print(f'  default fit {repeat}: {result.wall_time:.2f} s wall, {cpu_times[-1]:.2f} s CPU, '
              f'VAF torque '
              f'{result.vaf["torque"]:.3f} %, wheel {result.vaf["wheel_angle"]:.3f} %, '
              f'max |combination error| '
              f'{max(abs(e) for e in result.combination_relative_error.values()):.1e}',
              flush=True)
    fit_time = statistics.median(r.wall_time for r in fits)
    fit_cpu = statistics.median(cpu_times)

    # GA alone (the part the naive loop is compared with), same settings.
    ga_objective = WindowObjective(data.inputs(), data.outputs(), 0.01, 'full', 'both',
                                   decimation=settings.ga_decimation)
    full_rate = WindowObjective(data.inputs(), data.outputs(), 0.01, 'full', 'both')
    lower, upper = settings.bounds_arrays()
    start = time.perf_counter()
    ga = run_ga(ga_objective.costs, lower, upper, np.random.default_rng(0),
                settings.population, settings.generations, settings.crossover_probability,
                settings.mutation_probability, settings.elites, settings.fitness_transform,
                settings.ga_space, islands=settings.islands)
    ga_time = time.perf_counter() - start
    population = ga.archive[:settings.population]
    start = time.perf_counter()
    full_rate.costs(population)
    batch_full_rate = (time.perf_counter() - start) / population.shape[0]

    rng = np.random.default_rng(1)
    candidates = population[rng.choice(population.shape[0], args.naive_candidates,
                                       replace=False)]
    inputs, targets = data.inputs(), data.outputs()
    start = time.perf_counter()
    for candidate in candidates:
        naive_sse(candidate, inputs, targets, 0.01)
    naive_per_sim = (time.perf_counter() - start) / len(candidates)
    check = naive_sse(candidates[0], inputs, targets, 0.01)
    from steer_model import discretize, sum_squared_error
    reference = sum_squared_error(discretize(build_system(candidates[:1], validate=False), 0.01),
                                  inputs, targets)[0]
    if not np.allclose(check, reference, rtol=1e-6, atol=1e-12):
        print(f'warning: naive and batched SSE differ: {check} vs {reference}')
    naive_ga = naive_per_sim * THESIS_SIMULATIONS

    best = fits[0]
    warm_times = []
    for repeat in range(args.repeats):
        factors = np.random.default_rng(100 + repeat).uniform(0.95, 1.05, len(best.vector))
        nearby = dict(zip(best.parameter_names, best.vector * factors))
        warm = fit(data, settings, initial=nearby, truth=truth)
        warm_times.append(warm.wall_time)
    warm_time = statistics.median(warm_times)

    ratio = naive_ga / fit_time
    rows = [
        ('JIT warm-up (compile or cache load), separate', f'{warmup:.2f} s', ''),
        ('default fit, GA 200 x 100 + LM (median)', f'{fit_time:.2f} s',
         f'<= {TARGET_FIT_S:g} s: {"ok" if fit_time <= TARGET_FIT_S else "MISSED"}'),
        ('  CPU time of the process (all threads, median)', f'{fit_cpu:.2f} s', ''),
        (f'  of which the GA alone (decimation {settings.ga_decimation}, '
         f'{ga.evaluations} sims)', f'{ga_time:.2f} s', ''),
        ('naive loop, one simulation at 100 Hz', f'{1e3 * naive_per_sim:.1f} ms', ''),
        ('batched, one simulation at 100 Hz (population of 200)',
         f'{1e3 * batch_full_rate:.3f} ms', f'{naive_per_sim / batch_full_rate:.0f}x faster'),
        (f'naive GA, {THESIS_SIMULATIONS} simulations (extrapolated)', f'{naive_ga:.0f} s', ''),
        ('ratio naive GA / default fit', f'{ratio:.0f}x',
         f'>= {TARGET_RATIO:g}x: {"ok" if ratio >= TARGET_RATIO else "MISSED"}'),
        ('warm-started LM refit from +-5 % (median)', f'{warm_time:.3f} s',
         f'<= {TARGET_WARM_S:g} s: {"ok" if warm_time <= TARGET_WARM_S else "MISSED"}'),
    ]
    rows.append(('load average (1 min) at start / end', f'{load_start:.1f} / '
                 f'{os.getloadavg()[0]:.1f}', 'other jobs slow the wall times'))
    width = max(len(r[0]) for r in rows)
    print()
    for name, value, verdict in rows:
        print(f'{name:<{width}}  {value:>10}  {verdict}')
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump({'warmup_s': warmup, 'fit_s': fit_time, 'fit_cpu_s': fit_cpu,
                       'fit_s_all': [r.wall_time for r in fits],
                       'ga_s': ga_time, 'naive_per_simulation_s': naive_per_sim,
                       'batched_per_simulation_s': batch_full_rate, 'naive_ga_s': naive_ga,
                       'ratio': ratio, 'warm_start_s': warm_time,
                       'warm_start_s_all': warm_times}, handle, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
