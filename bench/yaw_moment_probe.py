#!/usr/bin/env python3
r"""Probe: tuned observers with and without a yaw-moment state, drive by drive (issue 18).

The drives of ``accuracy_sensors.py`` (compact car, random drivers, 10 %
remnant, 1.2 kN gusts ``ARM`` m ahead of the centre of gravity, realistic
sensor noise, constant 20 m/s), the thesis's signals only.  Each drive is
fitted with fixed observers: ``none`` (10 kN/sqrt(s), no moment state),
``tuned`` (the rate by :func:`steer_estimator.closed_loop.tune_observer`, no
moment state: the five-state candidate of ``observer_tuning='likelihood'``)
and ``mS`` (the rate tuned with a yaw-moment state of stationary standard
deviation S [N m], ``yaw_moment_model='always'``).  Printed per drive and
observer: the tuned rate [N/sqrt(s)], the best log-likelihood over the
five-state tuned one's, the errors ``100 log(estimate/truth)`` of G*K_p,
G*K_c, K_t, T_I, T_L, P (published) or - (refused) and the smoothed
near-point angle's rms error in % of its standard deviation.

Usage::

    .venv/bin/python bench/yaw_moment_probe.py ARM FIRST_SEED END_SEED [S,S,...]
    .venv/bin/python bench/yaw_moment_probe.py 0.3 0 12 30,100,300
"""

import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

QUANTITIES = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L')


def main(argv=None) -> int:
    """Print one line per drive; 2 on bad usage."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (3, 4):
        print(__doc__.split('Usage::')[-1].strip(), file=sys.stderr)
        return 2
    import numba
    numba.set_num_threads(1)
    from accuracy_sensors import _noisy, CONSTANT_SPEED, GUSTS
    from steer_model.datasets import random_driver, remnant_drive
    from steer_model.observer import ObserverSettings, VehicleObserver
    from steer_model.parameters import identifiable_combinations
    from steer_model.vehicles import load_vehicle
    from steer_estimator.closed_loop import tune_observer
    from steer_estimator.estimation import FitSettings, fit

    arm, first, end = float(argv[0]), int(argv[1]), int(argv[2])
    moments = [float(v) for v in (argv[3] if len(argv) == 4 else '30,100,300').split(',')]
    vehicle = load_vehicle('compact-hatchback').parameters
    for seed in range(first, end):
        driver = random_driver(np.random.default_rng([seed, 18]), vehicle, speeds=(10.0, 30.0))
        clean, _ = remnant_drive(driver, 0.1, GUSTS, 'mixed-road', duration=60.0, seed=seed,
                                 vehicle=vehicle, wind_lever_arm=arm, speed=CONSTANT_SPEED,
                                 sensors=True)
        clean = clean.replace(speed=np.full(len(clean), CONSTANT_SPEED))
        noisy, _ = _noisy(clean, np.random.default_rng([seed, 19]))
        near = clean.lateral_error / vehicle.l_p + 2.0 * clean.heading_error
        true = dict(identifiable_combinations(driver.values, CONSTANT_SPEED))
        true.update(driver.values)
        signals = (noisy.wheel_angle, noisy.curvature, noisy.lateral_error, noisy.speed)
        observers = {'none': (ObserverSettings(), None)}
        reference = None
        for label, std in [('tuned', None)] + [(f'm{m:g}', m) for m in moments]:
            base = ObserverSettings() if std is None else \
                ObserverSettings(yaw_moment_model='always', yaw_moment_std=std)
            settings, info = tune_observer(vehicle, 0.01, base, *signals, None, 100)
            best = max(info['log_likelihood'])
            reference = best if reference is None else reference
            observers[label] = (settings, best - reference)
        line = [str(seed)]
        for label, (settings, gain) in observers.items():
            states = VehicleObserver(vehicle, 0.01, settings).smooth(*signals)
            near_error = 100 * np.sqrt(np.mean((states.near_angle[100:] - near[100:]) ** 2)) \
                / np.std(near)
            result = fit(noisy, FitSettings(vehicle=vehicle, sensors=(), observer=settings))
            estimate = {c['name']: c['value'] for c in result.combinations}
            estimate.update(result.parameters)
            errors = ' '.join(f'{100 * np.log(estimate[n] / true[n]):+6.1f}' for n in QUANTITIES)
            head = label if gain is None else \
                f'{label}[{settings.lateral_force_rate_std:.0f}, {gain:+.1f}]'
            line.append(f'{head}: {errors} {"P" if result.refusal is None else "-"} '
                        f'n{near_error:.1f}')
        print(' | '.join(line), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
