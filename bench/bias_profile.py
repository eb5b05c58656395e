#!/usr/bin/env python3
r"""Issue 18: where the profile criterion's optimum over (T_I, tau_p) goes with sensor noise.

``python bench/bias_profile.py [SEED]`` (``smooth``, 240 s, the thesis car at 15 m/s, sensor
set a0 of ``sensors_15ms.py``): :meth:`DriverWindow.joint_profile` (iterated GLS, each grid
member its own AR(16)) over a grid of (T_I, tau_p), with the near-point angle the observer
reconstructs from (a) the noisy lateral error with a clean wheel angle and curvature, (b)
the clean lateral error with the noisy others; the fit's inputs with AR orders 0, 4, 32;
and the observer's ``lateral_force_rate_std`` at 3000, 1000, 300 N/sqrt(s) (noisy and
clean drives).  Prints each case's argmin and the gains' errors [%] there.

``python bench/bias_profile.py SEED --oracle`` instead compares the fit's inputs, the true
near-point angle with every other input noisy, the fit's near-point angle with every other
input clean, and all clean; also the gains at the true (T_I, tau_p) and the criterion's
profile over tau_p at the true T_I.  bench/README.md, "bias_decomposition.py,
bias_profile.py", holds the recorded output (35 s and 20 s on 2 cores).
"""
import argparse
import os
import sys

import numba
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bias_decomposition  # noqa: E402
import sensors_15ms  # noqa: E402
from steer_estimator.closed_loop import DriverWindow  # noqa: E402
from steer_estimator.estimation import FitSettings  # noqa: E402
from steer_model.observer import DisturbancePrior, ObserverSettings  # noqa: E402
from steer_model.parameters import VehicleParameters  # noqa: E402
from steer_model.profiles import get_driver  # noqa: E402

#: The (T_I [s], tau_p [s]) grids of the two modes (the oracle's without T_I 0.8, as recorded).
T_I_GRID = (0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8)
T_I_GRID_ORACLE = (0.5, 0.55, 0.6, 0.65, 0.7, 0.75)
TAU_P_GRID = (0.005, 0.02, 0.035, 0.05, 0.07, 0.09)
#: The driver's true (T_I, tau_p) (``smooth``), a member of both grids.
TRUE_POINT = (0.6, 0.07)


class Drive:
    """One drive prepared as a fit prepares it, with its truth.

    Attributes: ``noisy``, ``clean`` (SignalTable), ``data`` (the fit's prepared
    noisy signals), ``dt`` [s], ``speed`` [m/s], ``vehicle``, ``settings``,
    ``true_gains`` (G*K_p, G*K_c, K_t), ``floor_variance`` [(N m)^2].
    """

    def __init__(self, seed: int):
        """Simulate the drive of ``seed`` and prepare it."""
        self.settings = FitSettings(sensors=(), disturbances=DisturbancePrior(moment_std=0.0),
                                    vehicle=VehicleParameters(V_x=15))
        values = dict(get_driver('smooth').values)
        self.noisy, self.clean, _, _ = sensors_15ms.make_drive('smooth', 240, seed, False)
        self.data, self.dt = bias_decomposition.prepared(self.noisy, self.clean, self.settings)
        self.speed = np.asarray(self.data.speed)
        self.vehicle = self.settings.vehicle.replace(V_x=float(self.speed[0]))
        gain = values['K_r'] * self.vehicle.V_x + values['K_t']
        self.true_gains = np.array([gain * values['K_p'], gain * values['K_c'], values['K_t']])
        self.floor_variance = (self.settings.noise_floor * float(np.std(self.noisy.torque))) ** 2

    def near_angle(self, observer, wheel_angle, curvature, lateral_error):
        """Return the observer's near-point angle [rad] from these signals."""
        return bias_decomposition.observer_near(self.settings.replace(observer=observer),
                                                self.dt, wheel_angle, curvature,
                                                lateral_error, self.speed, {})

    def gain_errors(self, coefficients) -> np.ndarray:
        """Errors [%] of (G*K_p, G*K_c, K_t) of the linear coefficients of a grid member."""
        gains = np.array([coefficients[0],
                          -(coefficients[1] + coefficients[2]) * self.vehicle.V_x,
                          -coefficients[3]])
        return 100.0 * (gains / self.true_gains - 1.0)

    def profile(self, near_angle, order=16, curvature=None, wheel_angle=None, torque=None,
                t_i_grid=T_I_GRID):
        """``joint_profile`` over the grid: (members, costs, coefficients, noise models)."""
        window = DriverWindow(self.data.curvature if curvature is None else curvature,
                              near_angle,
                              self.data.wheel_angle if wheel_angle is None else wheel_angle,
                              self.noisy.torque if torque is None else torque,
                              self.dt, 'full', self.vehicle, burn_in=1.0, speed=self.speed)
        members = np.array([[t_i, tau_p] for t_i in t_i_grid for tau_p in TAU_P_GRID])
        costs, coefficients, models = window.joint_profile(members, order,
                                                           self.floor_variance)
        return members, costs, coefficients, models


def sources(drive: Drive):
    """Print the optimum per noise source, AR order and side-force prior."""
    def report(name, near_angle, order=16, **signals):
        members, costs, coefficients, _ = drive.profile(near_angle, order, **signals)
        best = int(np.argmin(costs))
        print(f'{name:40s} AR{order:2d} argmin T_I {members[best][0]} tau_p '
              f'{members[best][1]} gains {np.round(drive.gain_errors(coefficients[best]), 1)}',
              flush=True)

    data, clean = drive.data, drive.clean
    default = ObserverSettings()
    report('near: noisy lat, clean wheel/curv',
           drive.near_angle(default, clean.wheel_angle, clean.curvature, data.lateral_error))
    report('near: clean lat, noisy wheel/curv',
           drive.near_angle(default, data.wheel_angle, data.curvature, clean.lateral_error))
    fit_near = drive.near_angle(default, data.wheel_angle, data.curvature, data.lateral_error)
    for order in (0, 4, 32):
        report('fit inputs', fit_near, order)
    clean_signals = dict(curvature=clean.curvature, wheel_angle=clean.wheel_angle,
                         torque=clean.torque)
    for rate in (3e3, 1e3, 3e2):
        observer = ObserverSettings(lateral_force_rate_std=rate)
        report(f'fit inputs, force rate {rate:g}',
               drive.near_angle(observer, data.wheel_angle, data.curvature, data.lateral_error))
        report(f'clean, force rate {rate:g}',
               drive.near_angle(observer, clean.wheel_angle, clean.curvature,
                                clean.lateral_error), **clean_signals)


def oracle(drive: Drive):
    """Print the optimum, the gains there and at the truth, with oracle inputs."""
    data, clean, noisy = drive.data, drive.clean, drive.noisy
    default = ObserverSettings()
    true_near = clean.lateral_error / drive.vehicle.l_p + 2 * clean.heading_error
    fit_near = drive.near_angle(default, data.wheel_angle, data.curvature, data.lateral_error)
    clean_near = drive.near_angle(default, clean.wheel_angle, clean.curvature,
                                  clean.lateral_error)
    noisy_others = dict(curvature=data.curvature, wheel_angle=data.wheel_angle,
                        torque=noisy.torque)
    clean_others = dict(curvature=clean.curvature, wheel_angle=clean.wheel_angle,
                        torque=clean.torque)
    cases = {'fit inputs': (fit_near, noisy_others),
             'oracle near': (true_near, noisy_others),
             'fit near, clean others': (fit_near, clean_others),
             'all clean': (clean_near, clean_others)}
    for name, (near_angle, signals) in cases.items():
        members, costs, coefficients, models = drive.profile(
            near_angle, t_i_grid=T_I_GRID_ORACLE, **signals)
        best = int(np.argmin(costs))
        truth = [tuple(m) for m in members].index(TRUE_POINT)
        innovation = models[truth].innovation_variance
        print(f'{name:24s} argmin T_I {members[best][0]} tau_p {members[best][1]}; '
              f'cost(truth)-cost(min) {costs[truth] - costs[best]:.4g} '
              f'(innov var {innovation:.3g}, N {len(signals["torque"])})')
        print('   gains at min', np.round(drive.gain_errors(coefficients[best]), 1),
              ' at truth', np.round(drive.gain_errors(coefficients[truth]), 1))
        row = costs.reshape(len(T_I_GRID_ORACLE), len(TAU_P_GRID))[
            T_I_GRID_ORACLE.index(TRUE_POINT[0])]
        print('   tau_p profile @T_I .6 (cost - min) / innov var:',
              np.round((row - row.min()) / innovation, 1))


def main(argv=None) -> int:
    """Run the mode the command line names; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('seed', nargs='?', type=int, default=100, help='drive seed (100)')
    parser.add_argument('mode', nargs='?', choices=('sources', 'oracle'), default='sources',
                        help="'sources' (default) or 'oracle'")
    parser.add_argument('--oracle', action='store_const', const='oracle', dest='mode',
                        help='the same as the positional mode oracle')
    args = parser.parse_args(argv)
    numba.set_num_threads(1)
    drive = Drive(args.seed)
    (oracle if args.mode == 'oracle' else sources)(drive)
    return 0


if __name__ == '__main__':
    sys.exit(main())
