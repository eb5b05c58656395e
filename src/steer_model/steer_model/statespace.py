"""State-space assemblies of the human-vehicle steering model.

Two assemblies are built from a (batch of) driver parameter vector(s):

* the *identification structure* (thesis Eq. 2-22, 2-23): inputs road
  curvature and measured lateral error, outputs driver torque and
  steering-wheel angle, eight states;
* *closed-loop lane keeping*: the lateral error is a ninth state, so the
  lateral error results from the steering (what a simulator needs);
* the *driver structure* (beyond the thesis): the identification structure
  with the *measured* steering-wheel angle as a third input instead of the
  steering-column states, so the heading error follows the real wheel angle.
  Its torque is the driver's response to measured signals only, which keeps
  remnant acting on the column out of the model error (see ``docs/model.md``);
* the *driver alone* (``'driver_only'``): the three driver states driven by
  the curvature, the near-point angle and the measured wheel angle, output
  the torque -- what the closed-loop estimator fits (with the near-point
  angle from :mod:`steer_model.observer`) and what a controller runs.

The printed thesis matrices contain typos; the corrections used here are
listed in ``docs/model.md`` (and ``shared/notes/model-notes.md``).
Sign convention REP 103: left positive.
"""

from __future__ import annotations

import dataclasses
from typing import Optional, Tuple

import numpy as np

from .parameters import (VehicleParameters, as_parameter_array, parameter_names,
                         validate_driver_parameters)

__all__ = [
    'StateSpace',
    'IDENT_STATES',
    'IDENT_INPUTS',
    'CLOSED_STATES',
    'CLOSED_INPUTS',
    'CLOSED_INPUT_HOLD',
    'SENSOR_SIGNALS',
    'OUTPUTS',
    'CLOSED_OUTPUTS',
    'DRIVER_STATES',
    'DRIVER_INPUTS',
    'DRIVER_ONLY_STATES',
    'DRIVER_ONLY_INPUTS',
    'STRUCTURES',
    'driver_system',
    'SIMPLIFIED_NMS_REFERENCE',
    'to_full_parameters',
    'vehicle_lateral_matrices',
    'steering_column_matrices',
    'identification_system',
    'closed_loop_system',
    'build_system',
]

IDENT_STATES = ('V_y', 'r', 'psi_L', 'delta_sw', 'delta_sw_rate', 'x_1', 'x_2', 'x_3')
IDENT_INPUTS = ('curvature', 'lateral_error')
OUTPUTS = ('torque', 'wheel_angle')
CLOSED_STATES = IDENT_STATES + ('lateral_error',)
#: Closed-loop inputs: road curvature [1/m], lateral force at the centre of
#: gravity (wind gust) [N], driver remnant torque [N m], external (assist)
#: torque on the steering column [N m].
CLOSED_INPUTS = ('curvature', 'lateral_force', 'remnant_torque', 'assist_torque')
#: Sensor signals a car or a driving simulator measures besides the thesis's
#: three (lateral error, torque, wheel angle): speed [m/s], yaw rate [rad/s],
#: heading error to the lane psi_L [rad], lateral acceleration at the centre
#: of gravity ``V_y' + V_x r`` [m/s^2].  Left positive.
SENSOR_SIGNALS = ('speed', 'yaw_rate', 'heading_error', 'lateral_acceleration')
#: How the closed-loop inputs are held between samples when discretized
#: (:func:`steer_model.simulate.discretize`): road curvature, wind force and
#: remnant are continuous signals (first-order hold), the assist torque is a
#: sampled command (zero-order hold).
CLOSED_INPUT_HOLD = ('foh', 'foh', 'foh', 'zoh')
CLOSED_OUTPUTS = ('torque', 'wheel_angle', 'lateral_error')
DRIVER_STATES = ('V_y', 'r', 'psi_L', 'x_1', 'x_2', 'x_3')
#: States of the driver alone (``structure='driver_only'``): lag, delay, torque.
DRIVER_ONLY_STATES = ('x_1', 'x_2', 'x_3')
#: Inputs of the driver alone: curvature [1/m] (the far-point angle is
#: D_far times it), near-point angle theta_near = e / l_p + 2 psi_L [rad],
#: measured steering-wheel angle [rad].
DRIVER_ONLY_INPUTS = ('curvature', 'near_angle', 'wheel_angle')
#: Driver-structure inputs: curvature [1/m], lateral error [m], measured
#: steering-wheel angle [rad].
DRIVER_INPUTS = ('curvature', 'lateral_error', 'wheel_angle')
#: Structures :func:`build_system` assembles.
STRUCTURES = ('ident', 'driver', 'driver_only', 'closed')
_DRIVER_KEEP = (0, 1, 2, 5, 6, 7)   # ident states without delta_sw, delta_sw_rate

#: K_r and K_t of the tuned steering-column/NMS block of the simplified model
#: (Table 2-2 values).  See :func:`to_full_parameters`.
SIMPLIFIED_NMS_REFERENCE = {'K_r': 2.46, 'K_t': 6.15}


@dataclasses.dataclass
class StateSpace:
    """A (batch of) linear time-invariant system(s) ``x' = A x + B u, y = C x + D u``.

    A discrete system with a first-order hold on some inputs (see
    :func:`steer_model.simulate.discretize`) also depends on the next input
    sample: ``x[k+1] = A x[k] + B u[k] + B_next u[k+1]``.

    Attributes
    ----------
    A : ndarray, shape (..., n, n)
    B : ndarray, shape (..., n, m)
    C : ndarray, shape (p, n)
    D : ndarray, shape (p, m)
    dt : float or None
        Sample time [s] of a discrete system, ``None`` for continuous time.
    state_names, input_names, output_names : tuple of str
    B_next : ndarray, shape (..., n, m), or None
        Discrete systems with a first-order hold: the matrix of the next
        input sample (zero columns for zero-order-hold inputs); ``None``
        when every input is held constant over a sample (zero-order hold).
    hold : tuple of str
        Discrete systems: ``'zoh'`` or ``'foh'`` per input (empty when not
        discretized or all ``'zoh'``).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: Optional[float] = None
    state_names: Tuple[str, ...] = ()
    input_names: Tuple[str, ...] = ()
    output_names: Tuple[str, ...] = ()
    B_next: Optional[np.ndarray] = None
    hold: Tuple[str, ...] = ()

    @property
    def batch_shape(self) -> tuple:
        """Leading (batch) shape of ``A``."""
        return self.A.shape[:-2]

    def poles(self) -> np.ndarray:
        """Eigenvalues of ``A``, shape ``(..., n)``."""
        return np.linalg.eigvals(self.A)

    def select(self, index) -> 'StateSpace':
        """Return the member(s) ``index`` of the batch."""
        return dataclasses.replace(self, A=self.A[index], B=self.B[index],
                                   B_next=None if self.B_next is None else self.B_next[index])


def to_full_parameters(params, model: str = 'full',
                       nms_reference: Optional[dict] = None) -> np.ndarray:
    """Map driver parameters of ``model`` to the seven full-model parameters.

    The simplified model (thesis section 3-4) takes K_r and K_t out of the
    driver: its neuromuscular block and steering column are replaced by a
    *fixed, tuned* block equal to the full model's at the reference values
    ``nms_reference`` (default Table 2-2, K_r = 2.46, K_t = 6.15).  Its
    wheel angle is therefore the full model's at the first parameter set.
    See ``docs/model.md`` for why this structure was chosen.

    Parameters
    ----------
    params : mapping or array_like, shape (..., n_parameters)
    model : {'full', 'simplified'}
    nms_reference : dict, optional
        ``{'K_r': ..., 'K_t': ...}`` for the simplified model.

    Returns
    -------
    ndarray, shape (..., 7)
    """
    array = as_parameter_array(params, model)
    if model == 'full':
        return array
    reference = dict(SIMPLIFIED_NMS_REFERENCE)
    if nms_reference:
        reference.update(nms_reference)
    extra = np.broadcast_to(np.array([reference['K_r'], reference['K_t']]),
                            array.shape[:-1] + (2,))
    return np.concatenate([array, extra], axis=-1)


def vehicle_lateral_matrices(vehicle: VehicleParameters):
    """Single-track lateral dynamics, Eq. 2-9 and 2-10.

    Returns
    -------
    A : ndarray, shape (2, 2)
        States ``[V_y, r]`` (lateral velocity [m/s], yaw rate [rad/s]).
    B : ndarray, shape (2, 1)
        Input steering-wheel angle ``delta_sw`` [rad].
    """
    v = vehicle
    a11 = -2.0 * (v.C_alpha_f + v.C_alpha_r) / (v.m * v.V_x)
    a12 = -v.V_x - 2.0 * (v.C_alpha_f * v.l_f - v.C_alpha_r * v.l_r) / (v.m * v.V_x)
    a21 = 2.0 * (-v.l_f * v.C_alpha_f + v.l_r * v.C_alpha_r) / (v.I_z * v.V_x)
    a22 = 2.0 * (-v.l_f ** 2 * v.C_alpha_f - v.l_r ** 2 * v.C_alpha_r) / (v.I_z * v.V_x)
    b1 = 2.0 * v.C_alpha_f / (v.m * v.S_r)
    b2 = 2.0 * v.l_f * v.C_alpha_f / (v.I_z * v.S_r)
    return np.array([[a11, a12], [a21, a22]]), np.array([[b1], [b2]])


def steering_column_matrices(vehicle: VehicleParameters):
    """Steering-column mass-spring-damper, Eq. 2-11.

    Returns
    -------
    A : ndarray, shape (2, 2)
        States ``[delta_sw, delta_sw_rate]`` [rad, rad/s].
    B : ndarray, shape (2, 1)
        Input torque on the column [N m].
    """
    v = vehicle
    return (np.array([[0.0, 1.0], [-v.K_w / v.J_w, -v.B_w / v.J_w]]),
            np.array([[0.0], [1.0 / v.J_w]]))


def _assemble(full_params: np.ndarray, vehicle: VehicleParameters, closed: bool,
              wind_lever_arm: float = 0.0):
    """Vectorized assembly over the leading axes of ``full_params`` (..., 7)."""
    v = vehicle
    batch = full_params.shape[:-1]
    K_p, K_c, T_I, T_L, tau_p, K_r, K_t = np.moveaxis(full_params, -1, 0)
    V = v.V_x
    T_N = v.T_N
    G = K_r * V + K_t                      # gain of (1 - tau s/2) x_2, Eq. A-11
    n = 9 if closed else 8
    m = 4 if closed else 2
    A = np.zeros(batch + (n, n))
    B = np.zeros(batch + (n, m))
    Av, Bv = vehicle_lateral_matrices(v)
    Ac, Bc = steering_column_matrices(v)
    # Vehicle lateral dynamics, Eq. 2-9, 2-10; input delta_sw (state 3).
    A[..., 0:2, 0:2] = Av
    A[..., 0:2, 3] = Bv[:, 0]
    # Heading error: psi_L' = r - V_x rho (notes #4: the printed -r is a typo).
    A[..., 2, 1] = 1.0
    B[..., 2, 0] = -V
    # Steering column, Eq. 2-11, driven by the driver torque x_3.
    A[..., 3:5, 3:5] = Ac
    A[..., 4, 7] = Bc[1, 0]
    # theta_near = e / l_p + 2 psi_L (Eq. 2-13, 2-15 combined; notes #3).
    # theta_far = D_far rho (notes #1).
    # x_1 = theta_near / (T_I s + 1), Eq. A-3.
    A[..., 5, 2] = 2.0 / T_I
    A[..., 5, 5] = -1.0 / T_I
    b_x1_e = 1.0 / (v.l_p * T_I)   # notes #6: 1/(l_p T_I), not the printed 1/l_p
    # x_2 = [K_p theta_far - (K_c / V)(1 + T_L s) x_1] / (tau_p s / 2 + 1), Eq. A-9.
    ratio = T_L / T_I
    A[..., 6, 2] = -(2.0 / tau_p) * (K_c / V) * ratio * 2.0
    A[..., 6, 5] = (2.0 / tau_p) * (K_c / V) * (ratio - 1.0)
    A[..., 6, 6] = -2.0 / tau_p
    b_x2_rho = (2.0 / tau_p) * K_p * v.D_far
    b_x2_e = -(2.0 / tau_p) * (K_c / V) * ratio / v.l_p
    # x_3 = T_dr, Eq. A-18 (notes #5: +2 G / T_N on x_2).
    A[..., 7, 2] = (G * (K_c / V) * ratio * 2.0) / T_N
    A[..., 7, 3] = -K_t / T_N
    A[..., 7, 5] = -(G * (K_c / V) * (ratio - 1.0)) / T_N
    A[..., 7, 6] = 2.0 * G / T_N
    A[..., 7, 7] = -1.0 / T_N
    b_x3_rho = -K_p * G * v.D_far / T_N
    b_x3_e = G * (K_c / V) * ratio / (v.l_p * T_N)

    if not closed:
        B[..., 5, 1] = b_x1_e
        B[..., 6, 0] = b_x2_rho
        B[..., 6, 1] = b_x2_e
        B[..., 7, 0] = b_x3_rho
        B[..., 7, 1] = b_x3_e
        C = np.zeros((2, 8))
        C[0, 7] = 1.0
        C[1, 3] = 1.0
        D = np.zeros((2, 2))
        return A, B, C, D

    # Closed loop: the lateral error is state 8, e' = V_y + V_x psi_L.
    A[..., 8, 0] = 1.0
    A[..., 8, 2] = V
    A[..., 5, 8] = b_x1_e
    A[..., 6, 8] = b_x2_e
    A[..., 7, 8] = b_x3_e
    B[..., 6, 0] = b_x2_rho
    B[..., 7, 0] = b_x3_rho
    # Lateral force (wind gust), Eq. 2-1, acting wind_lever_arm ahead of the
    # centre of gravity: the force and a yaw moment wind_lever_arm * F_y.
    B[..., 0, 1] = 1.0 / v.m
    B[..., 1, 1] = wind_lever_arm / v.I_z
    # Remnant and assist torques act on the steering column like T_dr.
    B[..., 4, 2] = Bc[1, 0]
    B[..., 4, 3] = Bc[1, 0]
    C = np.zeros((3, 9))
    C[0, 7] = 1.0       # the measured driver torque is x_3 plus the remnant
    C[1, 3] = 1.0
    C[2, 8] = 1.0
    D = np.zeros((3, 4))
    D[0, 2] = 1.0
    return A, B, C, D


def build_system(params, vehicle: Optional[VehicleParameters] = None,
                 model: str = 'full', structure: str = 'ident',
                 nms_reference: Optional[dict] = None,
                 validate: bool = True, wind_lever_arm: float = 0.0) -> StateSpace:
    """Continuous state space of the human-vehicle model for a batch of drivers.

    Parameters
    ----------
    params : mapping or array_like, shape (..., n_parameters)
        Driver parameters of ``model`` (names :func:`parameter_names`).
    vehicle : VehicleParameters, optional
        Defaults to Table 2-1.
    model : {'full', 'simplified'}
    structure : {'ident', 'driver', 'driver_only', 'closed'}
        Identification structure (Eq. 2-22), the driver structure (measured
        wheel angle as an input; outputs torque and, passed through, the
        wheel angle), the driver alone (inputs curvature, near-point angle,
        wheel angle; output torque) or closed-loop lane keeping.
    nms_reference : dict, optional
        Reference K_r, K_t of the simplified model.
    validate : bool
        Raise ``ValueError`` for invalid parameter sets (see
        :func:`validate_driver_parameters`).
    wind_lever_arm : float
        Closed loop: distance [m] of the point where the lateral force input
        acts ahead of the centre of gravity (the side wind's centre of
        pressure; negative behind it).  The force then also gives the yaw
        moment ``wind_lever_arm * F_y``.  0: at the centre of gravity.
    """
    vehicle = vehicle or VehicleParameters()
    wind_lever_arm = float(wind_lever_arm)
    if not np.isfinite(wind_lever_arm):
        raise ValueError(f'wind_lever_arm must be finite, got {wind_lever_arm!r}')
    array = as_parameter_array(params, model)
    if validate:
        validate_driver_parameters(array, parameter_names(model))
    full = to_full_parameters(array, model, nms_reference)
    if structure not in STRUCTURES:
        raise ValueError(f"unknown structure {structure!r}: expected one of "
                         f"{', '.join(STRUCTURES)}")
    closed = structure == 'closed'
    A, B, C, D = _assemble(full, vehicle, closed, wind_lever_arm)
    if structure == 'driver':
        return _driver_from_ident(A, B)
    if structure == 'driver_only':
        return _driver_only_from_ident(A, B)
    return StateSpace(A, B, C, D, None,
                      CLOSED_STATES if closed else IDENT_STATES,
                      CLOSED_INPUTS if closed else IDENT_INPUTS,
                      CLOSED_OUTPUTS if closed else OUTPUTS)


def _driver_from_ident(A: np.ndarray, B: np.ndarray) -> StateSpace:
    """Cut the column states out of the identification structure.

    The column's angle becomes an input: its column of ``A`` moves to ``B``
    (the rate state only fed the column itself).  The outputs are the torque
    ``x_3`` and the wheel-angle input passed through, so that the outputs keep
    the identification structure's ``[torque, wheel_angle]`` layout.
    """
    keep = np.array(_DRIVER_KEEP)
    A_driver = A[..., keep, :][..., :, keep]
    B_driver = np.concatenate([B[..., keep, :], A[..., keep, 3:4]], axis=-1)
    C = np.zeros((2, keep.size))
    C[0, 5] = 1.0
    D = np.zeros((2, 3))
    D[1, 2] = 1.0
    return StateSpace(np.ascontiguousarray(A_driver), np.ascontiguousarray(B_driver), C, D,
                      None, DRIVER_STATES, DRIVER_INPUTS, OUTPUTS)


def _driver_only_from_ident(A: np.ndarray, B: np.ndarray) -> StateSpace:
    """Cut the driver's three states out of the identification structure.

    In the identification structure theta_near = e / l_p + 2 psi_L enters the
    driver rows through psi_L (column 2 of ``A``, coefficient 2 per unit of
    theta_near); the wheel angle through column 3.
    """
    rows = slice(5, 8)
    A_driver = A[..., rows, rows]
    B_driver = np.stack([B[..., rows, 0], 0.5 * A[..., rows, 2], A[..., rows, 3]], axis=-1)
    C = np.zeros((1, 3))
    C[0, 2] = 1.0
    return StateSpace(np.ascontiguousarray(A_driver), np.ascontiguousarray(B_driver), C,
                      np.zeros((1, 3)), None, DRIVER_ONLY_STATES, DRIVER_ONLY_INPUTS,
                      ('torque',))


def driver_system(params, vehicle=None, model='full', **kwargs) -> StateSpace:
    """Driver structure: measured wheel angle as an input (see :func:`build_system`)."""
    return build_system(params, vehicle, model, 'driver', **kwargs)


def identification_system(params, vehicle=None, model='full', **kwargs) -> StateSpace:
    """Identification structure, thesis Eq. 2-22 (see :func:`build_system`)."""
    return build_system(params, vehicle, model, 'ident', **kwargs)


def closed_loop_system(params, vehicle=None, model='full', **kwargs) -> StateSpace:
    """Closed-loop lane-keeping structure (see :func:`build_system`)."""
    return build_system(params, vehicle, model, 'closed', **kwargs)
