#!/usr/bin/env python3
r"""What ``FitSettings.observer_tuning='likelihood'`` costs a fit (issue 18).

One drive per window length (``smooth``, thesis car at 25 m/s, remnant 10 %,
1.2 kN gusts at the centre of gravity), noise-free and with the simulator's
realistic sensor noise; each fitted ``--repeats`` times with the tuning off
and on, alternately (so a busy machine slows both alike), with the defaults
otherwise.  Prints the median wall time of each and their ratio, and the
median time of choosing the observer alone
(:func:`steer_estimator.closed_loop.tuned_observer_settings`: the rate tuned and,
without a yaw sensor, the yaw-moment model selection)::

    .venv/bin/python bench/tuning_cost.py [--repeats 8] [--durations 60,30] [--full-filter]

``--full-filter`` runs the likelihood's covariance recursion to the end of
the window (as before the steady-state stop).
"""

import argparse
import dataclasses
import sys
import time

import numpy as np


def main(argv=None) -> int:
    """Time the fits; 0."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--repeats', type=int, default=8)
    parser.add_argument('--durations', default='60,30')
    parser.add_argument('--full-filter', action='store_true',
                        help='the likelihood without the steady-state stop (as before it)')
    args = parser.parse_args(argv)
    import numba
    numba.set_num_threads(1)
    from steer_model.datasets import remnant_drive
    from steer_model.observer import DisturbancePrior

    from steer_estimator.closed_loop import tuned_observer_settings
    from steer_estimator.estimation import FitSettings, fit, steady_speed
    from steer_estimator.input_noise import smooth_inputs
    from steer_experiments.accuracy import noisy_drive
    from steer_sim.simulation import REALISTIC_NOISE

    if args.full_filter:
        import functools

        from steer_model.observer import VehicleObserver
        VehicleObserver.log_likelihood = functools.partialmethod(
            VehicleObserver.log_likelihood, steady_rtol=0.0)

    print('| window | signals | fit, tuning none | fit, likelihood | ratio | '
          'tuned_observer_settings alone |')
    print('|---|---|---|---|---|---|')
    for duration in (float(v) for v in args.durations.split(',')):
        clean, _ = remnant_drive('smooth', 0.1, 1200.0, duration=duration, seed=1, sensors=True)
        noisy, _ = noisy_drive(clean, np.random.default_rng([1, 19]),
                               dataclasses.asdict(REALISTIC_NOISE))
        for label, data in (('noise-free', clean), ('realistic noise', noisy)):
            data = data.replace(yaw_rate=None, heading_error=None, lateral_acceleration=None)
            common = dict(disturbances=DisturbancePrior(moment_std=0.0), sensors=(), seed=1)
            times = {'none': [], 'likelihood': []}
            fit(data, FitSettings(observer_tuning='likelihood', **common))   # compile, caches
            for _ in range(args.repeats):
                for tuning in times:
                    times[tuning].append(
                        fit(data, FitSettings(observer_tuning=tuning, **common)).wall_time)
            # the window as the fit sees it (inputs smoothed, a steady speed made constant)
            window = steady_speed(smooth_inputs(data, data.dt)[0], FitSettings(**common))
            alone = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                tuned_observer_settings(FitSettings(observer_tuning='likelihood', **common),
                                        window.dt, window.wheel_angle, window.curvature,
                                        window.lateral_error, window.speed)
                alone.append(time.perf_counter() - start)
            off, on = np.median(times['none']), np.median(times['likelihood'])
            print(f'| {duration:g} s | {label} | {off:.3f} s | {on:.3f} s | {on / off:.2f} | '
                  f'{1e3 * np.median(alone):.0f} ms |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
