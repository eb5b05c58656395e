#!/usr/bin/env python3
"""Which sensor's noise biases the gains at 15 m/s?  One drive (smooth, seed 3, 10 % remnant,
const 15 m/s), REALISTIC_NOISE on one signal at a time, fitted with sensor sets a0, b, c, d.

    python bench/sensors_15ms_ablation.py [--duration 240] --json ablation.json
"""
import argparse, json, sys
import numpy as np
import sensors_15ms as h18

NAMES = ('none', 'curvature', 'lateral_error', 'torque', 'wheel_angle', 'speed', 'yaw_rate',
         'heading_error', 'lateral_acceleration', 'all')


def main():
    p = argparse.ArgumentParser()
    p.add_argument('--duration', type=float, default=240.0)
    p.add_argument('--sets', default='a0,b,c,d')
    p.add_argument('--noises', default=','.join(NAMES))
    p.add_argument('--json', default='/tmp/ablation.json')
    args = p.parse_args()
    import numba
    numba.set_num_threads(1)
    h18.patch_r_noise(1e-6)
    from steer_sim.simulation import REALISTIC_NOISE
    from steer_model.profiles import get_driver
    values = dict(get_driver('smooth').values)
    _, clean, _, _ = h18.make_drive('smooth', args.duration, 3, False, noise=False)
    rng_all = np.random.default_rng([3, 19])
    draws = {n: rng_all.standard_normal(len(clean)) for n in NAMES[1:-1]}
    rows = []
    for which in args.noises.split(','):
        changes = {}
        for n in NAMES[1:-1]:
            if which in (n, 'all'):
                changes[n] = getattr(clean, n) + getattr(REALISTIC_NOISE, n) * draws[n]
        data = clean.replace(**changes)
        for s in args.sets.split(','):
            f = h18.fit_set(data, values, s)
            rows.append(dict(noise=which, set=s, fit=f))
            q = f['quantities']
            print(f'{which:22s} {s:3s} ' + ' '.join(
                f'{n} {100 * q[n]["error"]:+6.1f}%' for n in ('G*K_p', 'G*K_c', 'K_t', 'T_I',
                                                               'tau_p')),
                flush=True)
        json.dump(dict(duration=args.duration, rows=rows), open(args.json, 'w'), indent=1)


if __name__ == '__main__':
    sys.exit(main())
