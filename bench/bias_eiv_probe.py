#!/usr/bin/env python3
r"""Issue 18: a corrected (errors-in-variables) least squares on the profile grid -- tried, partial.

``python bench/bias_eiv_probe.py SEEDS SET noisy|clean [DRAWS [FORCE_RATE]]``: as
``bias_profile.py``, plus the corrected criterion ``|y_w - X_w beta|^2 - beta' M beta`` with
``beta = (X_w' X_w - M)^-1 X_w' y_w`` and ``M = E[U_w' U_w]``, ``U`` the regressors of the
near-point angle's response to the measurement noise alone (the smoother run on white
noise at each measurement's measured white floor, DRAWS draws), whitened and with the
nuisance projected out.  Measured: it removes about half of the bias with the default
observer prior, and little more once the prior is tuned (bench/README.md).
"""
import sys, numpy as np
import os
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import numba; numba.set_num_threads(1)
import sensors_15ms as h18
import bias_decomposition as bd
from steer_model.observer import DisturbancePrior, ObserverSettings
from steer_model.parameters import VehicleParameters
from steer_model.profiles import get_driver
from steer_model.simulate import discretize, lsim
from steer_estimator.estimation import FitSettings
from steer_estimator.closed_loop import DriverWindow, _orthonormal_basis, regressor_system
from steer_estimator.input_noise import white_floor
from steer_estimator.whitening import fir_valid
seeds = [int(s) for s in sys.argv[1].split(',')]; setname = sys.argv[2]; noise = sys.argv[3] != 'clean'
D = int(sys.argv[4]) if len(sys.argv) > 4 else 16
rate = float(sys.argv[5]) if len(sys.argv) > 5 else 1e4
spec = h18.SETS[setname]
values = dict(get_driver('smooth').values)
TI = np.arange(0.45, 0.851, 0.05); TP = np.array([0.005, 0.02, 0.035, 0.05, 0.06, 0.07, 0.08, 0.09, 0.11])
members = np.array([[a, b] for a in TI for b in TP])
out = []
for seed in seeds:
    noisy, clean, truth, _ = h18.make_drive('smooth', 240, seed, False, noise=noise)
    base = FitSettings(sensors=spec['sensors'], disturbances=DisturbancePrior(moment_std=spec['moment'] if spec['moment'] is not None else 300.0), vehicle=VehicleParameters(V_x=h18.SPEED), observer=ObserverSettings(lateral_force_rate_std=rate))
    data, dt = bd.prepared(noisy, clean, base)
    speed = np.asarray(data.speed); vehicle = base.vehicle.replace(V_x=float(speed[0]))
    sens = {n: np.asarray(getattr(data, n)) for n in spec['sensors']}
    floors = {n: white_floor(v, dt) for n, v in dict(lateral_error=np.asarray(data.lateral_error), **sens).items()}
    gt = (values['K_r']*vehicle.V_x + values['K_t']); t = np.array([gt*values['K_p'], gt*values['K_c'], values['K_t']])
    floor = (base.noise_floor * float(np.std(noisy.torque))) ** 2
    near = bd.observer_near(base, dt, data.wheel_angle, data.curvature, data.lateral_error, speed, sens)
    rng = np.random.default_rng([seed, 77]); n = len(near); zero = np.zeros(n)
    etas = np.array([bd.observer_near(base, dt, zero, zero, floors['lateral_error'] * rng.standard_normal(n), speed,
                                      {k: floors[k] * rng.standard_normal(n) for k in sens}) for _ in range(D)])
    win = DriverWindow(data.curvature, near, data.wheel_angle, noisy.torque, dt, 'full', vehicle, burn_in=1.0, speed=speed)
    costs, coef, models = win.joint_profile(members, 16, floor)
    y = np.asarray(noisy.torque, float)
    ccost = np.full(len(members), np.inf); cbeta = np.zeros((len(members), 4))
    for m, (T_I, tau_p) in enumerate(members):
        a = np.asarray(models[m].coefficients); poly = np.r_[1.0, a]; start = max(a.size, win.skip)
        wh = lambda x: fir_valid(poly, x if x.ndim > 1 else x[:, None], start)
        X, nu = win.regressors([T_I], [tau_p]); X, nu = X[0], nu[0]
        B = _orthonormal_basis(wh(nu)); P = lambda x: x - B @ (B.T @ x)
        Xw = P(wh(X)); yw = P(wh(y)).ravel()
        sysd = discretize(regressor_system([T_I], [tau_p], vehicle), dt, 'foh')
        inp = np.zeros((D, n, 3)); inp[:, :, 1] = etas
        U = lsim(sysd.select(np.zeros(D, dtype=int)), inp)   # (D, n, 4)
        M = sum(P(wh(U[d])).T @ P(wh(U[d])) for d in range(D)) / D
        beta = np.linalg.solve(Xw.T @ Xw - M, Xw.T @ yw)
        r = yw - Xw @ beta
        ccost[m] = r @ r - beta @ M @ beta; cbeta[m] = beta
        if abs(T_I - 0.6) < 1e-9 and abs(tau_p - 0.07) < 1e-9: print(f'  truth member: noise share of whitened residual {beta @ M @ beta / (r @ r + beta @ M @ beta):.3f}, rr/N {r@r/len(r):.3g}')
    row = []
    for name, c, b in (('plain', costs, coef), ('corrected', ccost, cbeta)):
        i = int(np.argmin(c)); bb = b[i]
        g = np.array([bb[0], -(bb[1]+bb[2])*vehicle.V_x, -bb[3]])
        e = 100*(g/t-1); row.append(list(e) + [100*(members[i][0]/0.6-1), 100*(members[i][1]/0.07-1)])
        print(f'seed {seed} {name:9s} floors {dict((k, float("%.3g" % v)) for k, v in floors.items())}: T_I {members[i][0]:.2f} tau_p {members[i][1]:.3f} gains {np.round(e,1)}', flush=True)
    out.append(row)
a = np.array(out)
print(f'SPEED {h18.SPEED} set {setname} noise {noise} D {D} rate {rate:g}: mean over {len(seeds)} seeds (GKp GKc Kt T_I tau_p %)')
for k, name in enumerate(('plain', 'corrected')):
    print(f'  {name:9s}: ' + ' '.join(f'{m:+6.1f}±{s:.1f}' for m, s in zip(a[:, k].mean(0), a[:, k].std(0, ddof=1)/np.sqrt(len(a)) if len(a) > 1 else np.zeros(5))))
