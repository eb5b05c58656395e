"""A driver that is *not* the cybernetic model: Salvucci & Gray two-point steering.

For the thesis's second step ("data from a different validated model",
section 4-1) the data must come from a driver whose structure differs from the
cybernetic model.  This one follows Salvucci & Gray (2004, *Perception* 33,
1233-1248): the desired steering-wheel angle is a PI law on the near-point
angle plus a proportional term on the far-point angle,

    delta_des = k_f theta_f + k_n theta_n + k_I int theta_n dt,

with the points taken on the lane centre line at distances ``l_near`` and
``l_far`` (angles seen from the driver, left positive):

    theta_n = -(psi_L + e / l_near),
    theta_f = l_far rho / 2 - psi_L - e / l_far.

The perceived angles pass through a processing delay (second-order Pade), and
an arm servo produces the torque on the steering column,

    T_a T' + T = K_arm (delta_des - delta_sw) - B_arm delta_sw',

to which the driver remnant is added.  None of these parameters are the
cybernetic model's.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from .parameters import VehicleParameters
from .statespace import (CLOSED_INPUTS, CLOSED_OUTPUTS, StateSpace, steering_column_matrices,
                         vehicle_lateral_matrices)

__all__ = ['SalvucciGrayParameters', 'salvucci_gray_system', 'SG_STATES']

SG_STATES = ('V_y', 'r', 'psi_L', 'lateral_error', 'delta_sw', 'delta_sw_rate',
             'near_integral', 'delay_1', 'delay_2', 'arm_torque')


@dataclasses.dataclass(frozen=True)
class SalvucciGrayParameters:
    """Parameters of the two-point (Salvucci & Gray) driver with an arm servo.

    Parameters
    ----------
    k_f : float
        Far-angle gain [rad of steering wheel per rad].
    k_n : float
        Near-angle gain [rad/rad].
    k_I : float
        Near-angle integral gain [rad/(rad s)].
    l_near, l_far : float
        Near- and far-point distances [m].
    tau : float
        Perceptual processing delay [s] (second-order Pade).
    K_arm : float
        Arm servo stiffness [N m/rad].
    B_arm : float
        Arm servo damping [N m s/rad].
    T_a : float
        Muscle activation time constant [s].

    The defaults were chosen by a grid search for closed-loop stability with
    Table 2-1 (largest eigenvalue real part -0.23 1/s) and lane keeping within
    0.5 m on the ``curvy-road`` scenario.
    """

    k_f: float = 4.0
    k_n: float = 1.0
    k_I: float = 0.5
    l_near: float = 15.0
    l_far: float = 40.0
    tau: float = 0.1
    K_arm: float = 25.0
    B_arm: float = 1.5
    T_a: float = 0.08

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f'{field.name} must be finite and non-negative, got {value!r}')
        for name in ('l_near', 'l_far', 'tau', 'T_a'):
            if getattr(self, name) <= 0:
                raise ValueError(f'{name} must be positive, got {getattr(self, name)!r}')


def salvucci_gray_system(driver: Optional[SalvucciGrayParameters] = None,
                         vehicle: Optional[VehicleParameters] = None,
                         wind_lever_arm: float = 0.0) -> StateSpace:
    """Closed-loop lane keeping with the two-point driver (continuous time).

    Inputs and outputs are those of
    :func:`steer_model.statespace.closed_loop_system`: inputs curvature
    [1/m], lateral force [N], remnant torque [N m], assist torque [N m];
    outputs driver torque [N m], steering-wheel angle [rad], lateral error [m].
    ``wind_lever_arm`` [m]: where the lateral force acts ahead of the centre
    of gravity (see :func:`steer_model.statespace.build_system`).
    """
    d = driver or SalvucciGrayParameters()
    v = vehicle or VehicleParameters()
    n = len(SG_STATES)
    A = np.zeros((n, n))
    B = np.zeros((n, 4))
    Av, Bv = vehicle_lateral_matrices(v)
    Ac, Bc = steering_column_matrices(v)
    iVy, ir, ipsi, ie, idl, idr, iz, iq1, iq2, iT = range(n)
    A[iVy:ir + 1, iVy:ir + 1] = Av
    A[iVy:ir + 1, idl] = Bv[:, 0]
    B[iVy, 1] = 1.0 / v.m
    B[ir, 1] = float(wind_lever_arm) / v.I_z     # the force's yaw moment about the CG
    A[ipsi, ir] = 1.0
    B[ipsi, 0] = -v.V_x
    A[ie, iVy] = 1.0
    A[ie, ipsi] = v.V_x
    A[idl:idr + 1, idl:idr + 1] = Ac
    A[idr, iT] = Bc[1, 0]
    B[idr, 2] = Bc[1, 0]
    B[idr, 3] = Bc[1, 0]
    # Undelayed command c = k_f theta_f + k_n theta_n + k_I z, with z' = theta_n.
    # theta_n = -psi_L - e / l_near ; theta_f = l_far rho / 2 - psi_L - e / l_far.
    c_psi = -(d.k_f + d.k_n)
    c_e = -(d.k_f / d.l_far + d.k_n / d.l_near)
    c_rho = d.k_f * d.l_far / 2.0
    c_z = d.k_I
    A[iz, ipsi] = -1.0
    A[iz, ie] = -1.0 / d.l_near
    # Second-order Pade delay of c in controllable canonical form:
    # (1 - s tau/2 + s^2 tau^2/12) / (1 + s tau/2 + s^2 tau^2/12).
    a1 = 6.0 / d.tau
    a0 = 12.0 / d.tau ** 2
    A[iq1, iq2] = 1.0
    A[iq2, iq1] = -a0
    A[iq2, iq2] = -a1
    # q2' += c (input of the canonical form)
    A[iq2, ipsi] += c_psi
    A[iq2, ie] += c_e
    A[iq2, iz] += c_z
    B[iq2, 0] += c_rho
    # Delayed command = c - 2 a1 q2  (numerator minus denominator, scaled): for
    # H = (s^2 - a1 s + a0)/(s^2 + a1 s + a0) = 1 - 2 a1 s / (s^2 + a1 s + a0).
    # Arm servo: T' = (K_arm (delayed - delta) - B_arm delta' - T) / T_a.
    k = d.K_arm / d.T_a
    A[iT, ipsi] += k * c_psi
    A[iT, ie] += k * c_e
    A[iT, iz] += k * c_z
    B[iT, 0] += k * c_rho
    A[iT, iq2] += -k * 2.0 * a1
    A[iT, idl] += -k
    A[iT, idr] += -d.B_arm / d.T_a
    A[iT, iT] += -1.0 / d.T_a
    C = np.zeros((3, n))
    C[0, iT] = 1.0
    C[1, idl] = 1.0
    C[2, ie] = 1.0
    D = np.zeros((3, 4))
    D[0, 2] = 1.0
    return StateSpace(A, B, C, D, None, SG_STATES, CLOSED_INPUTS, CLOSED_OUTPUTS)
