#!/usr/bin/env python3
r"""Issue 18: where does the profile criterion's optimum over (T_I, tau_p) go with sensor noise?

``python bench/bias_profile.py SEED`` (smooth, 240 s, thesis car at 15 m/s, set a0 as
``sensors_15ms.py``): ``DriverWindow.joint_profile`` (iterated GLS, each member its own
AR(16)) on a grid of (T_I, tau_p), with the near-point angle the observer reconstructs
from (a) the noisy lateral error with clean wheel angle/curvature, (b) the clean lateral
error with the noisy others; the fit's inputs with AR orders 0, 4, 32; and the observer's
``lateral_force_rate_std`` 3000, 1000, 300 (noisy and clean drives).  Prints the argmin and
the gains' errors there.  ``bench/bias_profile.py SEED oracle`` instead compares the fit's
inputs, the true near-point angle with every other input noisy, and all clean.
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
from steer_estimator.estimation import FitSettings
from steer_estimator.closed_loop import DriverWindow
ORACLE = '''
true_near = clean.lateral_error / vehicle.l_p + 2 * clean.heading_error
near_fit = bd.observer_near(settings, dt, data.wheel_angle, data.curvature, data.lateral_error, speed, {})
near_clean = bd.observer_near(settings, dt, clean.wheel_angle, clean.curvature, clean.lateral_error, speed, {})
floor = (settings.noise_floor * float(np.std(noisy.torque))) ** 2
cases = {
 'fit inputs': (data.curvature, near_fit, data.wheel_angle, noisy.torque),
 'oracle near': (data.curvature, true_near, data.wheel_angle, noisy.torque),
 'fit near, clean others': (clean.curvature, near_fit, clean.wheel_angle, clean.torque),
 'all clean': (clean.curvature, near_clean, clean.wheel_angle, clean.torque),
}
TI = np.array([0.5, 0.55, 0.6, 0.65, 0.7, 0.75]); TP = np.array([0.005, 0.02, 0.035, 0.05, 0.07, 0.09])
members = np.array([[a, b] for a in TI for b in TP])
for name, (k, n, w, T) in cases.items():
    win = DriverWindow(k, n, w, T, dt, 'full', vehicle, burn_in=1.0, speed=speed)
    costs, coef, models = win.joint_profile(members, 16, floor)
    i = int(np.argmin(costs))
    c = costs.reshape(len(TI), len(TP))
    j = list(map(tuple, members)).index((0.6, 0.07))
    def gains(b, V=vehicle.V_x):
        return b[0], -(b[1]+b[2])*V, -b[3]
    gt = (values['K_r']*vehicle.V_x + values['K_t']) 
    t = np.array([gt*values['K_p'], gt*values['K_c'], values['K_t']])
    print(f'{name:24s} argmin T_I {members[i][0]} tau_p {members[i][1]}; cost(truth)-cost(min) {costs[j]-costs[i]:.4g} (innov var {models[j].innovation_variance:.3g}, N {len(T)})')
    print('   gains at min', np.round(100*(np.array(gains(coef[i]))/t-1),1), ' at truth', np.round(100*(np.array(gains(coef[j]))/t-1),1))
    # profile over tau_p at T_I=0.6
    row = c[list(TI).index(0.6)]
    print('   tau_p profile @T_I .6 (cost - min) / innov var:', np.round((row - row.min())/models[j].innovation_variance, 1))
'''
seed = int(sys.argv[1]) if len(sys.argv) > 1 else 100
settings = FitSettings(sensors=(), disturbances=DisturbancePrior(moment_std=0.0), vehicle=VehicleParameters(V_x=15))
values = dict(get_driver('smooth').values)
noisy, clean, truth, _ = h18.make_drive('smooth', 240, seed, False)
data, dt = bd.prepared(noisy, clean, settings)
speed = np.asarray(data.speed); vehicle = settings.vehicle.replace(V_x=float(speed[0]))
true_near = clean.lateral_error / vehicle.l_p + 2 * clean.heading_error
gt = (values['K_r']*vehicle.V_x + values['K_t']); t = np.array([gt*values['K_p'], gt*values['K_c'], values['K_t']])
floor = (settings.noise_floor * float(np.std(noisy.torque))) ** 2
TI = np.array([0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8]); TP = np.array([0.005, 0.02, 0.035, 0.05, 0.07, 0.09])
members = np.array([[a, b] for a in TI for b in TP])
def run(name, near, order=16, k=data.curvature, w=data.wheel_angle, T=noisy.torque):
    win = DriverWindow(k, near, w, T, dt, 'full', vehicle, burn_in=1.0, speed=speed)
    costs, coef, models = win.joint_profile(members, order, floor)
    i = int(np.argmin(costs)); b = coef[i]
    g = np.array([b[0], -(b[1]+b[2])*vehicle.V_x, -b[3]])
    print(f'{name:40s} AR{order:2d} argmin T_I {members[i][0]} tau_p {members[i][1]} gains {np.round(100*(g/t-1),1)}', flush=True)
if len(sys.argv) > 2 and sys.argv[2] == 'oracle':
    exec(compile(ORACLE, 'oracle', 'exec'))
    sys.exit(0)
obs = lambda s, w, k, e: bd.observer_near(settings.replace(observer=s), dt, w, k, e, speed, {})
S0 = ObserverSettings()
run('near: noisy lat, clean wheel/curv', obs(S0, clean.wheel_angle, clean.curvature, data.lateral_error))
run('near: clean lat, noisy wheel/curv', obs(S0, data.wheel_angle, data.curvature, clean.lateral_error))
nf = obs(S0, data.wheel_angle, data.curvature, data.lateral_error)
for order in (0, 4, 32):
    run('fit inputs', nf, order)
for rate in (3e3, 1e3, 3e2):
    run(f'fit inputs, force rate {rate:g}', obs(ObserverSettings(lateral_force_rate_std=rate), data.wheel_angle, data.curvature, data.lateral_error))
    run(f'clean, force rate {rate:g}', obs(ObserverSettings(lateral_force_rate_std=rate), clean.wheel_angle, clean.curvature, clean.lateral_error), k=clean.curvature, w=clean.wheel_angle, T=clean.torque)
