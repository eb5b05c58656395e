#!/usr/bin/env python3
"""Benchmark of the closed-loop method (issue 8): run by hand, not in the tests.

For a 60 s closed-loop drive at 100 Hz (``smooth`` on ``mixed-road``, remnant
20 % of the torque variance, 1 - cos gusts up to 1.2 kN) it measures, in one
run on this machine:

* the warm-up (numba JIT compile or cache load), reported separately;
* one default fit (``FitSettings()``: observer, two-stage GA 80 x 10 over
  (T_I, tau_p) at 25 Hz, LM screening, joint prediction-error LM with AR(32)),
  median of a few seeds;
* a warm-started refit (LM from the global estimate and its noise model, on the
  window shifted by 10 s), median of a few, with its CPU time (less sensitive
  to other jobs than the wall time);
* a naive baseline measured in the same run: every simulation the default fit
  runs (counted: members x samples of the regressor filters), done one
  candidate at a time as a Python loop over the samples with the FOH matrices
  from ``scipy.linalg.expm``; the ratio to the default fit.

Usage::

    .venv/bin/python bench/bench_closed_loop.py [--repeats 3] [--json OUT]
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
from steer_model.datasets import remnant_drive
from steer_model.profiles import get_driver

from steer_estimator import FitSettings, fit
from steer_estimator import closed_loop
from steer_estimator.closed_loop import regressor_system

TARGET_FIT_S = 1.0
TARGET_WARM_S = 0.1


def naive_regressors(T_I, tau_p, inputs, dt, vehicle):
    """One candidate, the plain way: FOH matrices by scipy expm, a Python time loop."""
    system = regressor_system([T_I], [tau_p], vehicle)
    A, B, C = system.A[0], system.B[0], system.C
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + 2 * m, n + 2 * m))
    M[:n, :n] = A * dt
    M[:n, n:n + m] = B * dt
    M[n:n + m, n + m:] = np.eye(m)
    E = scipy.linalg.expm(M)
    Ad, G1, G2 = E[:n, :n], E[:n, n:n + m], E[:n, n + m:]
    B0 = G1 - G2
    x = np.zeros(n)
    out = np.empty((inputs.shape[0], C.shape[0]))
    for k in range(inputs.shape[0]):
        out[k] = C @ x
        following = inputs[k + 1] if k + 1 < inputs.shape[0] else inputs[k]
        x = Ad @ x + B0 @ inputs[k] + G2 @ following
    return out


class _Counter:
    """Count the member-samples the regressor filters simulate."""

    def __init__(self):
        self.samples = 0
        self._original = closed_loop.DriverWindow.regressors

    def __enter__(self):
        counter = self

        def counted(window, T_I, tau_p, noise=None):
            counter.samples += np.atleast_1d(T_I).size * window.n_samples
            return counter._original(window, T_I, tau_p, noise)
        closed_loop.DriverWindow.regressors = counted
        return self

    def __exit__(self, *exc):
        closed_loop.DriverWindow.regressors = self._original


def main(argv=None):
    """Run the benchmark and print the table; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--repeats', type=int, default=3, help='timed repeats (median)')
    parser.add_argument('--json', help='also write the numbers to this JSON file')
    args = parser.parse_args(argv)

    spec = get_driver('smooth')
    drive, truth = remnant_drive(spec, 0.2, 1200.0, duration=70.0, seed=3)
    window = drive.slice(0, 6000)
    shifted = drive.slice(1000, 7000)
    settings = FitSettings()
    load_start = os.getloadavg()[0]
    print(f'window: {len(window)} samples at 0.01 s, remnant {100 * truth.remnant_share:.0f} % '
          f'of the torque variance; {os.cpu_count()} CPU(s), '
          f'{platform.python_implementation()} {platform.python_version()}', flush=True)

    start = time.perf_counter()
    fit(window.slice(0, 1500), FitSettings(population=10, generations=1))
    warmup = time.perf_counter() - start

    fits, cpu_times = [], []
    for repeat in range(args.repeats):
        cpu_start = time.process_time()
        with _Counter() as counter:
            result = fit(window, settings.replace(seed=repeat), truth=spec.values)
        cpu_times.append(time.process_time() - cpu_start)
        fits.append((result, counter.samples))
        errors = ', '.join(f'{k} {100 * v:+.1f} %'
                           for k, v in result.combination_relative_error.items())
        print(f'  default fit {repeat}: {result.wall_time:.3f} s wall, {cpu_times[-1]:.2f} s '
              f'CPU, {counter.samples / 1e6:.1f} M simulated samples; {errors}', flush=True)
    fit_time = statistics.median(r.wall_time for r, _ in fits)
    fit_cpu = statistics.median(cpu_times)
    samples = statistics.median(n for _, n in fits)

    warm_times, warm_cpu_times, warm_samples = [], [], []
    for repeat in range(args.repeats):
        cpu_start = time.process_time()
        with _Counter() as counter:
            warm = fit(shifted, settings, initial=fits[repeat % len(fits)][0])
        warm_cpu_times.append(time.process_time() - cpu_start)
        warm_times.append(warm.wall_time)
        warm_samples.append(counter.samples)
    warm_time = statistics.median(warm_times)
    warm_cpu = statistics.median(warm_cpu_times)
    print(f'  warm refits: {", ".join(f"{t:.3f}" for t in warm_times)} s wall, '
          f'{", ".join(f"{t:.3f}" for t in warm_cpu_times)} s CPU; '
          f'{statistics.median(warm_samples) / 1e6:.2f} M simulated samples', flush=True)

    # naive: the same simulated samples, one candidate at a time in Python
    from steer_model.observer import VehicleObserver
    states = VehicleObserver().smooth(window.wheel_angle, window.curvature,
                                      window.lateral_error)
    inputs = np.column_stack([window.curvature, states.near_angle, window.wheel_angle])
    best = fits[0][0].parameters
    start = time.perf_counter()
    reps = 2
    for _ in range(reps):
        naive = naive_regressors(best['T_I'], best['tau_p'], inputs, 0.01, settings.vehicle)
    naive_per_sample = (time.perf_counter() - start) / (reps * inputs.shape[0])
    batched, _ = closed_loop.DriverWindow(window.curvature, states.near_angle,
                                          window.wheel_angle, window.torque, 0.01).regressors(
        [best['T_I']], [best['tau_p']])
    if not np.allclose(naive, batched[0], rtol=1e-8, atol=1e-12 * np.abs(naive).max()):
        print('warning: the naive and the compiled regressors differ')
    naive_fit = naive_per_sample * samples
    ratio = naive_fit / fit_time
    warm_ratio = naive_fit / warm_time

    rows = [
        ('JIT warm-up (compile or cache load), separate', f'{warmup:.2f} s', ''),
        ('default fit, closed-loop method (median)', f'{fit_time:.3f} s',
         f'<= {TARGET_FIT_S:g} s: {"ok" if fit_time <= TARGET_FIT_S else "MISSED"}'),
        ('  CPU time of the process (all threads, median)', f'{fit_cpu:.2f} s', ''),
        ('  simulated samples (regressor filters, all members)', f'{samples / 1e6:.1f} M', ''),
        ('naive loop, one sample of the regressor filters', f'{1e6 * naive_per_sample:.1f} us',
         ''),
        ('naive fit, the same samples (extrapolated)', f'{naive_fit:.0f} s', ''),
        ('ratio naive / default fit', f'{ratio:.0f}x', ''),
        ('warm-started refit, window shifted 10 s (median)', f'{warm_time:.3f} s',
         f'<= {TARGET_WARM_S:g} s: {"ok" if warm_time <= TARGET_WARM_S else "MISSED"}'),
        ('  CPU time of the process (all threads, median)', f'{warm_cpu:.3f} s', ''),
        ('ratio naive fit / warm refit', f'{warm_ratio:.0f}x', ''),
        ('load average (1 min) at start / end',
         f'{load_start:.1f} / {os.getloadavg()[0]:.1f}', 'other jobs slow the wall times'),
    ]
    width = max(len(r[0]) for r in rows)
    print()
    for name, value, verdict in rows:
        print(f'{name:<{width}}  {value:>10}  {verdict}')
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump({'warmup_s': warmup, 'fit_s': fit_time, 'fit_cpu_s': fit_cpu,
                       'fit_s_all': [r.wall_time for r, _ in fits],
                       'simulated_samples': samples,
                       'naive_per_sample_s': naive_per_sample, 'naive_fit_s': naive_fit,
                       'ratio': ratio, 'warm_start_s': warm_time,
                       'warm_start_s_all': warm_times, 'warm_start_cpu_s': warm_cpu,
                       'warm_start_cpu_s_all': warm_cpu_times,
                       'load_average_start_end': [load_start, os.getloadavg()[0]]},
                      handle, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
