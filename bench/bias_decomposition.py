#!/usr/bin/env python3
r"""Issue 18: where the sensor-noise bias of the closed-loop gains comes from (exact decomposition).

The drives of ``sensors_15ms.py`` (thesis car, constant ``STEER_SPEED`` m/s, ``mixed-road``,
remnant 10 % of the torque variance, 1.2 kN gusts at the CG, ``REALISTIC_NOISE`` on every
signal).  The closed-loop method's torque model is *linear* in the four coefficients
``beta`` of ``far, near, near_lag, wheel`` given (T_I, tau_p).  With (T_I, tau_p) fixed at
the truth and the AR polynomial fixed (iterated GLS at the truth, as ``joint_profile``; or
white, or another order), the whitened least-squares coefficient error is *exactly* the sum
of the projections of each residual component onto the whitened regressors (the nuisance
``exp(-t/T_I)``, 1 projected out, the burn-in left out):

    y - X_fit beta = -(X_fit - X_true) beta + remnant + torque noise + rest

and ``X_fit - X_true`` is split by input (the regressor filters are linear in them):

* ``near: lateral-error noise``  observer(clean + lateral-error noise) - observer(clean)
* ``near: wheel noise (observer)``  the same with the (smoothed) wheel-angle error
* ``near: curvature noise (observer)``  the same with the (smoothed) curvature error
* ``near: observer on clean data``  observer(clean) - true near-point angle (what the
  observer's model misses in closed loop with no sensor noise at all: M1)
* ``wheel regressor: wheel noise``, ``far regressor: curvature noise``  the smoothed
  measured input minus the true one, used directly as a regressor
* ``remnant``, ``torque noise``, ``rest`` (initial state's fast modes, discretization)

The observer and the input smoothing are those of a fit (``smooth_inputs``, the sensor set's
``VehicleObserver.smooth``).  Printed: the relative error of G*K_p, G*K_c, K_t per component
(linearized, so additive; "total" is the exact linear estimate at the true (T_I, tau_p)).

Usage::

    python bench/bias_decomposition.py --seeds 100,101,102,103 --duration 240 \
        --orders 16,4,2,0 --json /tmp/decomp.json
"""

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import sensors_15ms as h18  # noqa: E402

COMPONENTS = ('near: lateral-error noise', 'near: wheel noise (observer)',
              'near: curvature noise (observer)', 'near: speed/other (observer)',
              'near: observer on clean data', 'wheel regressor: wheel noise',
              'far regressor: curvature noise', 'remnant', 'torque noise', 'rest')


def prepared(noisy, clean, settings):
    """What a fit's observer and regressors are given: (smoothed noisy table, dt)."""
    from steer_estimator.estimation import prepare_window, steady_speed
    from steer_estimator.input_noise import smooth_inputs
    table, _ = prepare_window(noisy, settings)
    dt = float(np.median(np.diff(table.t)))
    data, _ = smooth_inputs(table, dt)
    data = steady_speed(data, settings)
    return data, dt


def observer_near(settings, dt, wheel, curvature, lateral_error, speed, sensors):
    from steer_model.observer import ObserverSettings, VehicleObserver
    observer = VehicleObserver(settings.vehicle, dt, settings.observer or ObserverSettings())
    return observer.smooth(wheel, curvature, lateral_error, speed, **sensors).near_angle


def decompose(noisy, clean, truth, values, settings, orders, oracle=False):
    """Per AR order: {component: (dG*K_p, dG*K_c, dK_t) relative}; also the total."""
    from steer_estimator.closed_loop import DriverWindow, NoiseModel, _orthonormal_basis
    from steer_model.parameters import VehicleParameters
    data, dt = prepared(noisy, clean, settings)
    speed = np.asarray(data.speed, dtype=float)
    vehicle = settings.vehicle.replace(V_x=float(speed[0]))
    l_p = vehicle.l_p
    true_near = clean.lateral_error / l_p + 2.0 * clean.heading_error
    sensor_names = settings.sensors
    clean_speed = np.full(len(clean), float(speed[0]))

    def sens(table):
        return {n: np.asarray(getattr(table, n), dtype=float) for n in sensor_names
                if getattr(table, n, None) is not None}

    zero = np.zeros(len(clean))
    zsens = {n: zero for n in sens(clean)}
    obs = lambda w, k, e, s: observer_near(settings, dt, w, k, e, speed, s)  # noqa: E731
    near_fit = obs(data.wheel_angle, data.curvature, data.lateral_error, sens(data))
    near_clean = obs(clean.wheel_angle, clean.curvature, clean.lateral_error, sens(clean))
    d_wheel = np.asarray(data.wheel_angle) - clean.wheel_angle
    d_curv = np.asarray(data.curvature) - clean.curvature
    d_lat = np.asarray(data.lateral_error) - clean.lateral_error
    d_sens = {n: sens(data)[n] - sens(clean)[n] for n in zsens}
    near_parts = {
        'near: lateral-error noise': obs(zero, zero, d_lat, zsens),
        'near: wheel noise (observer)': obs(d_wheel, zero, zero, zsens),
        'near: curvature noise (observer)': obs(zero, d_curv, zero, zsens),
    }
    if d_sens:
        near_parts['near: sensors noise (observer)'] = obs(zero, zero, zero, d_sens)
    near_parts['near: observer on clean data'] = near_clean - true_near
    other = near_fit - true_near - sum(near_parts.values())
    near_parts['near: speed/other (observer)'] = other
    if oracle:     # the true near-point angle, every other input as in the fit
        near_fit = true_near
        near_parts = {k: zero for k in near_parts}
    window = DriverWindow(data.curvature, near_fit, data.wheel_angle, noisy.torque, dt,
                          'full', vehicle, burn_in=settings.burn_in, speed=speed)
    z = window.search_vector(values)
    c = window.coefficients(z)
    beta = c.beta
    X, nuis = window.regressors([c.T_I], [c.tau_p])
    X, nuis = X[0], nuis[0]

    def reg(curv, near, wheel):
        w = DriverWindow(curv, near, wheel, noisy.torque, dt, 'full', vehicle,
                         burn_in=settings.burn_in, speed=speed)
        return w.regressors([c.T_I], [c.tau_p])[0][0]

    X_true = reg(clean.curvature, true_near, clean.wheel_angle)
    comps = {}
    for name, part in near_parts.items():
        comps[name] = -(reg(zero, part, zero) @ beta)
    comps['wheel regressor: wheel noise'] = -(reg(zero, zero, d_wheel) @ beta)
    comps['far regressor: curvature noise'] = -(reg(d_curv, zero, zero) @ beta)
    comps['remnant'] = truth.remnant
    torque_noise = np.asarray(noisy.torque) - clean.torque
    comps['torque noise'] = torque_noise
    y = np.asarray(noisy.torque, dtype=float)
    comps['rest'] = clean.torque - truth.remnant - X_true @ beta
    check = y - X @ beta - sum(comps.values())
    V = vehicle.V_x
    gkc = -(beta[1] + beta[2]) * V
    out = {'check': float(np.max(np.abs(check))), 'orders': {}}
    skip = window.skip
    for order in orders:
        # AR polynomial: iterated GLS at the true (T_I, tau_p) (joint_profile's 3 rounds)
        floor = (settings.noise_floor * float(np.std(y))) ** 2
        costs, coef, models = window.joint_profile([[c.T_I, c.tau_p]], order, floor)
        noise = models[0] if order else NoiseModel((), 1.0)
        a = np.asarray(noise.coefficients)
        start = max(a.size, skip)
        poly = np.concatenate([[1.0], a])

        def whiten(x):
            from steer_estimator.whitening import fir_valid
            x = np.asarray(x, dtype=float)
            if x.ndim == 1:
                x = x[:, None]
            return fir_valid(poly, x, start) if a.size else x[start:]

        Xw = whiten(X)
        B = _orthonormal_basis(whiten(nuis))
        Xw = Xw - B @ (B.T @ Xw)
        pinv = np.linalg.pinv(Xw)
        res = {}
        total = np.zeros(4)
        for name, comp in comps.items():
            cw = whiten(comp)
            cw = cw - B @ (B.T @ cw)
            d = (pinv @ cw).ravel()
            total += d
            res[name] = [d[0] / beta[0], -(d[1] + d[2]) * V / gkc, d[3] / beta[3]]
        res['total'] = [total[0] / beta[0], -(total[1] + total[2]) * V / gkc,
                        total[3] / beta[3]]
        # the same, solved directly (a check of the sum)
        yw = whiten(y)
        direct = (pinv @ (yw - B @ (B.T @ yw))).ravel() - beta
        res['direct'] = [direct[0] / beta[0], -(direct[1] + direct[2]) * V / gkc,
                         direct[3] / beta[3]]
        out['orders'][str(order)] = res
    # spectra: the near-point angle's error against the true one (for the README)
    out['near_error_std_over_true'] = float(np.std((near_fit - true_near)[skip:])
                                            / np.std(true_near[skip:]))
    out['near_parts_std'] = {k: float(np.std(v[skip:])) for k, v in near_parts.items()}
    out['true_near_std'] = float(np.std(true_near[skip:]))
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument('--seeds', default='100,101,102,103')
    p.add_argument('--duration', type=float, default=240.0)
    p.add_argument('--driver', default='smooth')
    p.add_argument('--set', default='a0')
    p.add_argument('--orders', default='16,4,2,0')
    p.add_argument('--oracle', action='store_true', help='true near-point angle')
    p.add_argument('--force-rate', type=float, default=None,
                   help="observer's lateral_force_rate_std [N/sqrt(s)]")
    p.add_argument('--json', default='/tmp/decomp.json')
    args = p.parse_args()
    import numba
    numba.set_num_threads(1)
    from steer_model.observer import DisturbancePrior, ObserverSettings
    from steer_model.parameters import VehicleParameters
    from steer_model.profiles import get_driver
    from steer_estimator.estimation import FitSettings
    spec = h18.SETS[args.set]
    options = dict(sensors=spec['sensors'], vehicle=VehicleParameters(V_x=h18.SPEED))
    if spec['moment'] is not None:
        options['disturbances'] = DisturbancePrior(moment_std=spec['moment'])
    if args.force_rate:
        options['observer'] = ObserverSettings(lateral_force_rate_std=args.force_rate)
    settings = FitSettings(**options)
    values = dict(get_driver(args.driver).values)
    orders = [int(o) for o in args.orders.split(',')]
    rows = []
    for seed in [int(s) for s in args.seeds.split(',')]:
        noisy, clean, truth, _ = h18.make_drive(args.driver, args.duration, seed, False)
        r = decompose(noisy, clean, truth, values, settings, orders, args.oracle)
        r['seed'] = seed
        rows.append(r)
        print(f'seed {seed}: check {r["check"]:.2e}, near error std / true std '
              f'{r["near_error_std_over_true"]:.4f}', flush=True)
        for order in orders:
            res = r['orders'][str(order)]
            print(f'  AR({order}) total ' + ' '.join(f'{100 * v:+6.2f}%' for v in res['total'])
                  + '  direct ' + ' '.join(f'{100 * v:+6.2f}%' for v in res['direct']))
            for name in res:
                if name in ('total', 'direct'):
                    continue
                v = res[name]
                if max(abs(x) for x in v) > 0.002:
                    print(f'    {name:36s} ' + ' '.join(f'{100 * x:+6.2f}%' for x in v))
        json.dump(dict(args=vars(args), rows=rows), open(args.json, 'w'), indent=1)
    # means
    print('mean over seeds (G*K_p, G*K_c, K_t):')
    for order in orders:
        names = list(rows[0]['orders'][str(order)].keys())
        print(f' AR({order})')
        for name in names:
            m = np.mean([r['orders'][str(order)][name] for r in rows], axis=0)
            s = np.std([r['orders'][str(order)][name] for r in rows], axis=0, ddof=1) / np.sqrt(
                len(rows)) if len(rows) > 1 else np.zeros(3)
            print(f'    {name:36s} ' + ' '.join(f'{100 * x:+6.2f}±{100 * e:.2f}%'
                                                for x, e in zip(m, s)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
