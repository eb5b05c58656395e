#!/usr/bin/env python3
"""Benchmark of the closed-loop method at a speed that changes (issue 18): by hand, not a test.

A 60 s drive at 100 Hz of the shipped compact car at 10 to 30 m/s
(``mixed-road-speed``), the ``relaxed`` driver with remnant 10 % of the torque
variance, 1 - cos gusts 0.3 m ahead of the centre of gravity, a real car's
sensor noise, the yaw rate fused.  In one run on this machine:

* the warm-up (numba compile or cache load), separate;
* the default fit of the drive (frozen-speed LPV: the observer at each
  interval's speed, the seven LPV regressors, seven parameters, the observer's
  error draws), median of a few seeds, and its CPU time;
* a warm-started refit of the window shifted by 10 s, median of a few;
* the same drive's fit at a constant speed (its mean; the time-invariant
  path) in the same run: the ratio LPV / constant speed is what the speed
  costs;
* a naive baseline in the same run: the regressors of one member at a
  changing speed the plain way -- the regressor filters' first-order-hold
  matrices from ``scipy.linalg.expm`` at every interval's speed, a Python
  loop over the samples -- extrapolated to the member-samples the default fit
  simulates.

Usage::

    .venv/bin/python bench/bench_lpv.py [--repeats 3] [--json OUT]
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
from steer_model.observer import VehicleObserver
from steer_model.vehicles import load_vehicle
from steer_sim.record import simulate_closed_loop
from steer_sim.simulation import REALISTIC_NOISE

from steer_estimator import FitSettings, fit
from steer_estimator.estimation import OBSERVER_TUNING_CHOICES
from steer_estimator import closed_loop
from steer_estimator.closed_loop import regressor_system
from steer_estimator.lpv_regressors import lpv_regressors

TARGET_FIT_S = 1.0
TARGET_WARM_S = 0.1


def naive_lpv_regressors(T_I, tau_p, inputs, speed, dt, vehicle):
    """One member, the plain way: the LPV regressors with scipy's expm per interval."""
    system = regressor_system([T_I], [tau_p], vehicle)
    A, B = system.A[0], system.B[0]
    n, m = A.shape[0], B.shape[1]
    reference = float(np.mean(speed))
    out = np.zeros((inputs.shape[0], 7))
    x = np.zeros(n + 3)           # the eight states and the three _v twins
    for k in range(inputs.shape[0] - 1):
        V = 0.5 * (speed[k] + speed[k + 1])
        gain, nu = 1.0 / V, V / reference - 1.0
        M = np.zeros((n + 2 * m, n + 2 * m))
        M[:n, :n] = A * dt
        M[:n, n:n + m] = B * dt
        M[n:n + m, n + m:] = np.eye(m)
        E = scipy.linalg.expm(M)
        Ad, G1, G2 = E[:n, :n], E[:n, n:n + m], E[:n, n + m:]
        u0, u1 = inputs[k].copy(), inputs[k + 1].copy()
        scaled0, scaled1 = u0.copy(), u1.copy()
        scaled0[1] *= gain
        scaled1[1] *= gain
        plain = x[:n].copy()
        new = Ad @ plain + (G1 - G2) @ u0 + G2 @ u1
        # the near-point chains see the angle over V (the gain inside them)
        near = Ad @ plain + (G1 - G2) @ scaled0 + G2 @ scaled1
        new[2:4] = near[2:4]
        lag = Ad[5:7, 4] * plain[4] + (G1 - G2)[5:7, 1] * u0[1] + G2[5:7, 1] * u1[1]
        new[5:7] = Ad[5:7, 5:7] @ plain[5:7] + gain * lag
        decay = Ad[1, 1]
        twins = [decay * x[n + j] + nu * (new[b] - decay * plain[b])
                 for j, b in enumerate((1, 3, 6))]
        x[:n] = new
        x[n:] = twins
        out[k + 1] = [x[1], x[3], x[6], x[7], x[n], x[n + 1], x[n + 2]]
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
    parser.add_argument('--observer-tuning', choices=OBSERVER_TUNING_CHOICES,
                        default=FitSettings().observer_tuning,
                        help="FitSettings.observer_tuning of every fit (default: the engine's)")
    args = parser.parse_args(argv)

    vehicle = load_vehicle('compact-hatchback').parameters
    drive, truth = simulate_closed_loop('relaxed', 'mixed-road-speed', 70.0, 0.01, 2, 0.1,
                                        vehicle='compact-hatchback', wind_lever_arm=0.3,
                                        noise=REALISTIC_NOISE, sensors=True)
    window = drive.slice(0, 6000)
    shifted = drive.slice(1000, 7000)
    constant = window.replace(speed=np.full(len(window), float(np.mean(window.speed))))
    settings = FitSettings(vehicle=vehicle, sensors=('yaw_rate',),
                           observer_tuning=args.observer_tuning)
    load_start = os.getloadavg()[0]
    print(f'window: {len(window)} samples at 0.01 s, {window.speed.min():.1f} to '
          f'{window.speed.max():.1f} m/s; {os.cpu_count()} CPU(s), '
          f'{platform.python_implementation()} {platform.python_version()}', flush=True)

    start = time.perf_counter()
    fit(window.slice(0, 1500), settings.replace(population=10, generations=1))
    fit(constant.slice(0, 1500), settings.replace(population=10, generations=1))
    warmup = time.perf_counter() - start

    fits, cpu_times, constant_times = [], [], []
    for repeat in range(args.repeats):
        cpu_start = time.process_time()
        with _Counter() as counter:
            result = fit(window, settings.replace(seed=repeat))
        cpu_times.append(time.process_time() - cpu_start)
        fits.append((result, counter.samples))
        constant_times.append(fit(constant, settings.replace(seed=repeat)).wall_time)
        print(f'  LPV fit {repeat}: {result.wall_time:.3f} s wall, {cpu_times[-1]:.2f} s CPU, '
              f'{counter.samples / 1e6:.1f} M simulated samples; constant speed '
              f'{constant_times[-1]:.3f} s', flush=True)
    fit_time = statistics.median(r.wall_time for r, _ in fits)
    fit_cpu = statistics.median(cpu_times)
    constant_time = statistics.median(constant_times)
    samples = statistics.median(n for _, n in fits)

    warm_times, warm_cpu_times = [], []
    for repeat in range(args.repeats):
        cpu_start = time.process_time()
        warm = fit(shifted, settings, initial=fits[repeat % len(fits)][0])
        warm_cpu_times.append(time.process_time() - cpu_start)
        warm_times.append(warm.wall_time)
    warm_time = statistics.median(warm_times)
    warm_cpu = statistics.median(warm_cpu_times)
    print(f'  warm refits: {", ".join(f"{t:.3f}" for t in warm_times)} s wall, '
          f'{", ".join(f"{t:.3f}" for t in warm_cpu_times)} s CPU', flush=True)

    states = VehicleObserver(vehicle).smooth(window.wheel_angle, window.curvature,
                                             window.lateral_error, window.speed,
                                             yaw_rate=window.yaw_rate)
    inputs = np.column_stack([window.curvature, states.near_angle, window.wheel_angle])
    best = fits[0][0].parameters
    n = 2000
    start = time.perf_counter()
    naive = naive_lpv_regressors(best['T_I'], best['tau_p'], inputs[:n], window.speed[:n],
                                 0.01, vehicle)
    naive_per_sample = (time.perf_counter() - start) / n
    middle = 0.5 * (window.speed[:n - 1] + window.speed[1:n])
    system = closed_loop.discretize(regressor_system([best['T_I']], [best['tau_p']], vehicle),
                                    0.01, 'foh')
    compiled = lpv_regressors(system, inputs[:n], 1.0 / middle,
                              middle / float(np.mean(window.speed[:n])) - 1.0)[0]
    if not np.allclose(naive, compiled, rtol=1e-7, atol=1e-10 * np.abs(naive).max()):
        print('warning: the naive and the compiled LPV regressors differ')
    naive_fit = naive_per_sample * samples

    rows = [
        ('JIT warm-up (compile or cache load), separate', f'{warmup:.2f} s', ''),
        ('LPV fit, 60 s, default settings, yaw rate (median)', f'{fit_time:.3f} s',
         f'<= {TARGET_FIT_S:g} s: {"ok" if fit_time <= TARGET_FIT_S else "MISSED"}'),
        ('  CPU time of the process (median)', f'{fit_cpu:.3f} s',
         f'<= {TARGET_FIT_S:g} s: {"ok" if fit_cpu <= TARGET_FIT_S else "MISSED"}'),
        ('  simulated samples (regressor filters, all members)', f'{samples / 1e6:.1f} M', ''),
        ('the same window at a constant speed (median)', f'{constant_time:.3f} s', ''),
        ('ratio LPV / constant speed', f'{fit_time / constant_time:.2f}x', ''),
        ('naive LPV regressors, one member-sample', f'{1e6 * naive_per_sample:.1f} us', ''),
        ('naive fit, the same samples (extrapolated)', f'{naive_fit:.0f} s', ''),
        ('ratio naive / LPV fit', f'{naive_fit / fit_time:.0f}x', ''),
        ('warm-started refit, window shifted 10 s (median)', f'{warm_time:.3f} s',
         f'<= {TARGET_WARM_S:g} s: {"ok" if warm_time <= TARGET_WARM_S else "MISSED"}'),
        ('  CPU time of the process (median)', f'{warm_cpu:.3f} s',
         f'<= {TARGET_WARM_S:g} s: {"ok" if warm_cpu <= TARGET_WARM_S else "MISSED"}'),
        ('OpenMP wait policy (steer_model.openmp)', os.environ.get('OMP_WAIT_POLICY', '-'),
         'idle OpenMP threads sleep' if os.environ.get('OMP_WAIT_POLICY') == 'PASSIVE'
         else ''),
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
                       'constant_speed_fit_s': constant_time, 'simulated_samples': samples,
                       'naive_per_sample_s': naive_per_sample, 'naive_fit_s': naive_fit,
                       'warm_start_s': warm_time, 'warm_start_s_all': warm_times,
                       'warm_start_cpu_s': warm_cpu, 'warm_start_cpu_s_all': warm_cpu_times,
                       'fit_s_all': [r.wall_time for r, _ in fits], 'fit_cpu_s_all': cpu_times,
                       'load_average_start_end': [load_start, os.getloadavg()[0]]},
                      handle, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
