"""Vehicle-state observer: Kalman filter and Rauch-Tung-Striebel smoother.

The cybernetic driver sees the near-point angle ``theta_near = e / l_p +
2 psi_L`` (Eq. 2-13, 2-15), but the heading error to the lane ``psi_L`` is
not always measured.  Integrating it open loop from the measured wheel angle
drifts wherever the vehicle model misses a disturbance (wind, road camber,
ruts).  This observer reconstructs the vehicle states from what *is*
measured -- steering-wheel angle and road curvature as inputs; the lateral
error, and each of yaw rate, heading error and lateral acceleration where the
car measures them -- on the single-track model (Eq. 2-9, 2-10) with the
unknown disturbances as random-walk states:

====  =====================  ==============================================
 #    state                  dynamics
====  =====================  ==============================================
 0    ``V_y`` [m/s]          Eq. 2-9 plus ``F_y / m``
 1    ``r`` [rad/s]          Eq. 2-10 plus ``M_z / I_z``
 2    ``psi_L`` [rad]        ``r - V_x rho``
 3    ``e`` [m]              ``V_y + V_x psi_L``
 4    ``F_y`` [N]            random walk, ``lateral_force_rate_std``
 5    ``M_z`` [N m]          Gauss-Markov, ``yaw_moment_std``, ``yaw_moment_time``
====  =====================  ==============================================

``F_y`` is a lateral force at the centre of gravity and ``M_z`` a yaw moment
about it: together any lateral force at any point (side wind at its centre of
pressure, ahead of the centre of gravity on a car) and the moments of road
bank and ruts.  The yaw moment is a first-order Gauss-Markov process (a
stationary standard deviation and a correlation time), not a random walk:
a constant yaw moment balanced by a lateral force and a heading offset (the
car crabbing in a steady side wind) changes neither the lateral error nor
the yaw rate, and a random walk would let that direction wander without
bound.

Which model (``ObserverSettings.yaw_moment_model``, default ``'auto'``): the
yaw moment is a state when a yaw rate or a heading error is measured, which
observe it; with the lateral error alone (or with the lateral acceleration,
which does not see a moment either) it is left out.  Measured on closed-loop
drives with 1.2 kN gusts: with the lateral error alone, modelling the moment
cut the near-point angle's error under gusts 0.3 m ahead of the centre of
gravity only from 170-240 % of its standard deviation to 110-160 %, and
raised it under gusts at the centre of gravity from 0.002 % to 2 %; with the
yaw rate measured it falls to 0.005-0.14 % in every case.  Without a yaw
sensor the information is not in the data; the estimator's standard errors
say what that costs.

Measurements (:data:`MEASUREMENTS`): the lateral error always; ``yaw_rate``
(``r``), ``heading_error`` (``psi_L``) and ``lateral_acceleration`` (``V_y' +
V_x r``, which reads the wheel angle and the disturbances directly) when
given, each with its white noise (:class:`ObserverSettings`).  With the
lateral error alone, the yaw moment is seen only through the third
derivative of the lateral error; a yaw-rate or heading measurement observes
it directly.  What the data leave unknown shows in the smoother's
covariance, which :meth:`VehicleObserver.posterior_draws` samples (the
estimator turns it into the parameters' standard errors).

Speed.  Given a speed signal, the model is evaluated at it sample by sample
(frozen-speed LPV, :mod:`steer_model.lpv`); without one at the vehicle's
``V_x``.

The driver's parameters do not enter: the observer runs once per window.
:meth:`VehicleObserver.smooth` (forward Kalman filter, backward RTS pass) is
for recorded windows (the estimator); :meth:`VehicleObserver.filter` and
the one-sample :meth:`VehicleObserver.update` are causal (a controller).
The inputs are held by a first-order hold (continuous signals), the process
noise is discretized exactly (Van Loan, 1978).

The yaw rate's predicted variance has a floor (:data:`YAW_RATE_FLOOR`).  On a
neutral-steer car (``C_f l_f = C_r l_r``, as the thesis's Table 2-1) with no
yaw-moment state the model has no process noise on the yaw rate: it is a
deterministic response to the wheel angle, its variance decays as ``exp(-2 a t)``
(``a = 2 (C_f l_f^2 + C_r l_r^2) / (I_z V_x)``, 3 to 5 1/s) and underflows, and the
backward pass, which runs the stable yaw dynamics backwards, amplifies the
rounding of a yaw rate known far better than its last bit.  The floor is the
process noise that tops the variance up to ``YAW_RATE_FLOOR ** 2`` where it is
smaller (see :func:`_variance_floor`).

Why hand-written: scipy has no Kalman smoother, and the state-space classes
of statsmodels would add a dependency and its time-series model layer for a
six-state linear filter; the loops below are compiled with numba.  The
covariance recursion and the gains do not depend on the signals' values, only
on which sensors there are, the speed and the window length; they are kept
for recent windows (:func:`_covariances`), so that a window costs the state
recursion only (3 to 7 ms for 6,000 samples).
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import hashlib
import threading
from typing import Optional, Sequence, Tuple

import numba
import numpy as np

from .lpv import check_speed, interval_speeds, is_constant_speed, speed_basis
from .parameters import VehicleParameters
from .simulate import _expm_batched, discretize
from .statespace import StateSpace, vehicle_lateral_matrices

__all__ = [
    'OBSERVER_STATES',
    'OBSERVER_INPUTS',
    'MEASUREMENTS',
    'SENSORS',
    'YAW_MOMENT_MODELS',
    'ObserverSettings',
    'DisturbancePrior',
    'VehicleStates',
    'VehicleObserver',
    'observer_system',
]

OBSERVER_STATES = ('V_y', 'r', 'psi_L', 'lateral_error', 'lateral_force', 'yaw_moment')
#: Inputs of the observer's model: steering-wheel angle [rad], curvature [1/m].
OBSERVER_INPUTS = ('wheel_angle', 'curvature')
#: What the observer can be corrected by; the lateral error is always measured.
MEASUREMENTS = ('lateral_error', 'yaw_rate', 'heading_error', 'lateral_acceleration')
#: The optional measurements (vehicle sensors).
SENSORS = MEASUREMENTS[1:]
_LATERAL_ERROR = 3
_BASE_STATES = 5        # the states without the yaw moment
#: ``ObserverSettings.yaw_moment_model``.
YAW_MOMENT_MODELS = ('auto', 'always', 'never')
#: Resolution [m/s] of the speeds at which the observer's model is discretized
#: over a window whose speed changes (:func:`_model`).
SPEED_QUANTUM = 0.01
#: Smallest standard deviation [rad/s] of the predicted yaw rate (:func:`_variance_floor`).
YAW_RATE_FLOOR = 1e-7


@dataclasses.dataclass(frozen=True)
class ObserverSettings:
    """Noise model of :class:`VehicleObserver` (all one-sigma, SI).

    Attributes
    ----------
    lateral_error_std : float
        Measurement noise of the lateral error [m].  With the defaults the
        near-point angle of a noise-free closed-loop drive with 1.2 kN gusts
        is reconstructed within 2e-5 of its standard deviation; with 0.5 to
        2 cm of noise on the lateral error within 0.6 to 2.5 % (measured,
        force at the centre of gravity only).
    lateral_force_rate_std : float
        Intensity of the random walk of the lateral force [N/sqrt(s)]: how
        fast wind gusts may change (``1 - cos`` gusts of 1.2 kN over 1 to 3 s
        need about 10 kN/sqrt(s); 1 kN/sqrt(s) lags them by 0.05 % of the
        near-point angle, which the weakly determined gain-delay direction of
        the driver turns into a 10 % parameter error on noise-free data).
    heading_rate_std : float
        Intensity of a random walk on the heading error [rad/sqrt(s)]: model
        error of the yaw kinematics (curvature measured with an error, road
        camber).  It keeps the smoother's covariances regular; 1e-3 would
        already cost 0.25 % of the near-point angle.
    initial_std : tuple of float
        Standard deviation of the initial state of the first five states of
        :data:`OBSERVER_STATES` (the window starts while driving: the state
        is unknown).
    yaw_moment_model : {'auto', 'always', 'never'}
        Whether the yaw moment is a state: ``'auto'`` when a yaw rate or a
        heading error is measured (module docstring).
    yaw_moment_std : float
        Stationary standard deviation of the yaw moment [N m].  Gusts of
        1.2 kN acting 0.3 m ahead of the centre of gravity give up to 360 N m.
    yaw_moment_time : float
        Correlation time of the yaw moment [s] (a gust lasts 1 to 3 s).
    yaw_rate_std : float
        Noise of a yaw-rate sensor [rad/s] (an ESC gyro: about 2e-3).
    heading_error_std : float
        Noise of a heading-error measurement [rad] (a lane camera: about 2e-3).
    lateral_acceleration_std : float
        Noise of a lateral accelerometer [m/s^2] (about 0.05).
    """

    lateral_error_std: float = 0.01
    lateral_force_rate_std: float = 1e4
    heading_rate_std: float = 1e-5
    initial_std: Tuple[float, ...] = (1.0, 0.3, 0.1, 1.0, 3000.0)
    yaw_moment_model: str = 'auto'
    yaw_moment_std: float = 300.0
    yaw_moment_time: float = 2.0
    yaw_rate_std: float = 2e-3
    heading_error_std: float = 2e-3
    lateral_acceleration_std: float = 0.05

    def __post_init__(self):
        for name in ('lateral_error_std', 'lateral_force_rate_std', 'heading_rate_std',
                     'yaw_moment_std', 'yaw_moment_time', 'yaw_rate_std', 'heading_error_std',
                     'lateral_acceleration_std'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be positive, got {value!r}')
        if self.yaw_moment_model not in YAW_MOMENT_MODELS:
            raise ValueError(f'yaw_moment_model must be one of {", ".join(YAW_MOMENT_MODELS)}, '
                             f'got {self.yaw_moment_model!r}')
        initial = tuple(float(v) for v in self.initial_std)
        if len(initial) != _BASE_STATES or not all(np.isfinite(v) and v > 0 for v in initial):
            raise ValueError(f'initial_std must be {_BASE_STATES} positive values '
                             f'({", ".join(OBSERVER_STATES[:_BASE_STATES])}), got '
                             f'{self.initial_std!r}')
        object.__setattr__(self, 'initial_std', initial)

    def models_yaw_moment(self, measurements: Sequence[str]) -> bool:
        """Whether the model has the yaw-moment state with these measurements."""
        if self.yaw_moment_model == 'auto':
            return 'yaw_rate' in measurements or 'heading_error' in measurements
        return self.yaw_moment_model == 'always'

    def n_states(self, measurements: Sequence[str] = ('lateral_error',)) -> int:
        """Return the number of states of the model (5 or 6) with these measurements."""
        return _BASE_STATES + int(self.models_yaw_moment(measurements))

    def measurement_std(self, name: str) -> float:
        """Noise of measurement ``name`` (:data:`MEASUREMENTS`)."""
        return float(getattr(self, f'{name}_std'))


@dataclasses.dataclass
class VehicleStates:
    """Estimated vehicle states of a window.

    Attributes
    ----------
    states : ndarray, shape (N, n)
        Estimates of :data:`OBSERVER_STATES` (the first ``n``: five without
        the yaw moment) at every sample.
    std : ndarray, shape (N, n)
        Their standard deviations (square roots of the covariance diagonal).
    l_p : float
        Near-point distance [m] of the vehicle, for :attr:`near_angle`.
    measurements : tuple of str
        What corrected the estimates (:data:`MEASUREMENTS`).
    near_angle_std : ndarray, shape (N,) or None
        Standard deviation of :attr:`near_angle` (``None`` when not computed).
    """

    states: np.ndarray
    std: np.ndarray
    l_p: float
    measurements: Tuple[str, ...] = ('lateral_error',)
    near_angle_std: Optional[np.ndarray] = None

    def __getattr__(self, name):
        if name in OBSERVER_STATES:
            index = OBSERVER_STATES.index(name)
            if index >= self.states.shape[1]:
                return np.zeros(self.states.shape[0])
            return self.states[:, index]
        raise AttributeError(name)

    @property
    def near_angle(self) -> np.ndarray:
        """Near-point angle ``e / l_p + 2 psi_L`` (Eq. 2-13, 2-15) [rad], shape (N,)."""
        return self.states[:, 3] / self.l_p + 2.0 * self.states[:, 2]


@dataclasses.dataclass(frozen=True)
class DisturbancePrior:
    """The disturbances a car meets, for :meth:`VehicleObserver.error_draws` (one sigma, SI).

    First-order Gauss-Markov processes (stationary standard deviation,
    correlation time): a lateral force at the centre of gravity and a yaw
    moment about it -- together a side wind's force at its centre of pressure
    (a 1.2 kN gust 0.3 m ahead of the centre of gravity is 360 N m), road bank,
    ruts.

    Attributes
    ----------
    force_std : float
        [N].
    force_time : float
        [s].
    moment_std : float
        [N m]; 0: the disturbances act at the centre of gravity (a simulator
        whose wind has no moment).
    moment_time : float
        [s].
    """

    force_std: float = 600.0
    force_time: float = 2.0
    moment_std: float = 180.0
    moment_time: float = 2.0

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            zero_ok = field.name == 'moment_std'
            if not (np.isfinite(value) and (value >= 0 if zero_ok else value > 0)):
                raise ValueError(f'{field.name} must be positive{" or 0" if zero_ok else ""}, '
                                 f'got {value!r}')


def observer_system(vehicle: Optional[VehicleParameters] = None,
                    yaw_moment_time: Optional[float] = 2.0) -> StateSpace:
    """Continuous model of the observer: states :data:`OBSERVER_STATES`.

    Inputs :data:`OBSERVER_INPUTS`; output the lateral error.  With
    ``yaw_moment_time`` [s] ``None`` the yaw moment is left out.
    """
    yaw_moment = yaw_moment_time is not None
    v = vehicle or VehicleParameters()
    n = _BASE_STATES + int(yaw_moment)
    Av, Bv = vehicle_lateral_matrices(v)
    A = np.zeros((n, n))
    B = np.zeros((n, 2))
    A[0:2, 0:2] = Av
    B[0:2, 0] = Bv[:, 0]
    A[0, 4] = 1.0 / v.m           # lateral force at the centre of gravity (Eq. 2-1)
    if yaw_moment:
        A[1, 5] = 1.0 / v.I_z     # yaw moment about the centre of gravity
        A[5, 5] = -1.0 / yaw_moment_time
    A[2, 1] = 1.0                 # psi_L' = r - V_x rho
    B[2, 1] = -v.V_x
    A[3, 0] = 1.0                 # e' = V_y + V_x psi_L
    A[3, 2] = v.V_x
    C = np.zeros((1, n))
    C[0, _LATERAL_ERROR] = 1.0
    return StateSpace(A, B, C, np.zeros((1, 2)), None, OBSERVER_STATES[:n], OBSERVER_INPUTS,
                      ('lateral_error',))


def _measurement_rows(system: StateSpace, names: Sequence[str], speed: float):
    """``H`` (p, n) and the feedthrough ``J`` (p, 2) of the measurements at one speed."""
    n = system.A.shape[-1]
    H = np.zeros((len(names), n))
    J = np.zeros((len(names), 2))
    for row, name in enumerate(names):
        if name == 'lateral_error':
            H[row, 3] = 1.0
        elif name == 'yaw_rate':
            H[row, 1] = 1.0
        elif name == 'heading_error':
            H[row, 2] = 1.0
        elif name == 'lateral_acceleration':
            # a_y = V_y' + V_x r at the centre of gravity
            H[row] = system.A[0]
            H[row, 1] += speed
            J[row] = system.B[0]
        else:
            raise ValueError(f'unknown measurement {name!r}; known: {", ".join(MEASUREMENTS)}')
    return H, J


def _process_noise_batched(A: np.ndarray, intensity: np.ndarray, dt: float) -> np.ndarray:
    """Exact discrete process-noise covariance (Van Loan's method), batched over ``A``."""
    n = A.shape[-1]
    M = np.zeros(A.shape[:-2] + (2 * n, 2 * n))
    M[..., :n, :n] = -A * dt
    M[..., :n, n:] = intensity * dt
    M[..., n:, n:] = np.swapaxes(A, -1, -2) * dt
    E = _expm_batched(M)
    Q = np.swapaxes(E[..., n:, n:], -1, -2) @ E[..., :n, n:]
    return 0.5 * (Q + np.swapaxes(Q, -1, -2))


@numba.njit(cache=True)
def _predict_covariance(Phi_j, Q_j, P, floor):  # pragma: no cover - compiled
    # One interval of the covariance recursion, Phi P Phi^T + Q, each variance at least
    # floor (n,) (_variance_floor: where the prediction's is smaller, the difference is
    # process noise of that interval).
    P = Phi_j @ P @ Phi_j.T + Q_j
    for i in range(P.shape[0]):
        if P[i, i] < floor[i]:
            P[i, i] = floor[i]
    return P


@numba.njit(cache=True)
def _predict_state(Phi_j, B_j, B_next_j, u_now, u_next, x, buffer):  # pragma: no cover
    # x <- Phi x + B u_now + B_next u_next (first-order hold), in place (buffer (n,)).
    n = x.shape[0]
    for i in range(n):
        acc = 0.0
        for c in range(n):
            acc += Phi_j[i, c] * x[c]
        for c in range(u_now.shape[0]):
            acc += B_j[i, c] * u_now[c] + B_next_j[i, c] * u_next[c]
        buffer[i] = acc
    for i in range(n):
        x[i] = buffer[i]


@numba.njit(cache=True)
def _innovation(z_k, H_k, Jd_k, u_k, x, innovation):  # pragma: no cover - compiled
    # innovation <- z - H x - Jd u (in place).
    for r in range(z_k.shape[0]):
        acc = z_k[r]
        for c in range(x.shape[0]):
            acc -= H_k[r, c] * x[c]
        for c in range(u_k.shape[0]):
            acc -= Jd_k[r, c] * u_k[c]
        innovation[r] = acc


@numba.njit(cache=True)
def _correct_state(x, gain, innovation):  # pragma: no cover - compiled
    # x <- x + gain innovation (in place).
    for i in range(x.shape[0]):
        acc = x[i]
        for r in range(innovation.shape[0]):
            acc += gain[i, r] * innovation[r]
        x[i] = acc


@numba.njit(cache=True)
def _kalman_covariances(Phi, Q, index, H, R, P0, floor, smooth, gains, smoother_gains,
                        variances, near_variance, l_p):  # pragma: no cover - compiled
    # The data-independent half of the Kalman filter / RTS smoother: the
    # covariance recursion, the filter gains gains[k] (n, p) and the smoother
    # gains smoother_gains[k] (n, n), the variances of the estimates and of the
    # near-point angle e / l_p + 2 psi_L.  Phi[j], Q[j] of interval k: j =
    # index[k]; H[k] (p, n) of sample k.  None of it depends on the signals.
    # floor (n,): the smallest variances of the prediction (_predict_covariance; the
    # smoother uses the same predicted covariances, so it stays the exact RTS
    # smoother of that model).
    N = H.shape[0]
    n = Phi.shape[1]
    predicted_cov = np.empty((N, n, n))
    filtered_cov = np.empty((N, n, n))
    P = P0.copy()
    for k in range(N):
        if k > 0:
            j = index[k - 1]
            P = _predict_covariance(Phi[j], Q[j], P, floor)
        predicted_cov[k] = P
        Hk = H[k]
        S = Hk @ P @ Hk.T + R
        PHt = P @ Hk.T
        gain = np.linalg.solve(S, PHt.T).T           # P H^T S^-1, (n, p)
        gains[k] = gain
        P = P - gain @ (Hk @ P)
        P = 0.5 * (P + P.T)
        filtered_cov[k] = P
    if smooth:
        for k in range(N - 2, -1, -1):
            j = index[k]
            J = np.linalg.solve(predicted_cov[k + 1], Phi[j] @ filtered_cov[k]).T
            smoother_gains[k] = J
            P = filtered_cov[k] + J @ (filtered_cov[k + 1] - predicted_cov[k + 1]) @ J.T
            filtered_cov[k] = 0.5 * (P + P.T)
    for k in range(N):
        for i in range(n):
            variances[k, i] = filtered_cov[k, i, i]
        near_variance[k] = (filtered_cov[k, 3, 3] / (l_p * l_p)
                            + 4.0 * filtered_cov[k, 3, 2] / l_p + 4.0 * filtered_cov[k, 2, 2])


@numba.njit(cache=True)
def _kalman_states(Phi, B, B_next, index, H, Jd, gains, smoother_gains, x0, u, z, smooth,
                   states):  # pragma: no cover - compiled
    # The signal half: the filter's state update with the gains of
    # _kalman_covariances, then (smooth) the Rauch-Tung-Striebel backward pass.
    # u (N, m) with the first-order hold: x[k+1] = Phi x[k] + B u[k] + B_next u[k+1];
    # the measurements z[k] (p,) = H[k] x[k] + Jd[k] u[k] + noise.  The products
    # write into buffers (no array allocated per sample).
    N = z.shape[0]
    n = Phi.shape[1]
    p = z.shape[1]
    predicted = np.empty((N, n))
    x = x0.copy()
    t1 = np.empty(n)
    d = np.empty(n)
    innovation = np.empty(p)
    for k in range(N):
        if k > 0:
            j = index[k - 1]
            _predict_state(Phi[j], B[j], B_next[j], u[k - 1], u[k], x, t1)
        predicted[k] = x
        _innovation(z[k], H[k], Jd[k], u[k], x, innovation)
        _correct_state(x, gains[k], innovation)
        states[k] = x
    if smooth:
        for k in range(N - 2, -1, -1):
            for i in range(n):
                d[i] = states[k + 1, i] - predicted[k + 1, i]
            for i in range(n):
                acc = 0.0
                for c in range(n):
                    acc += smoother_gains[k, i, c] * d[c]
                states[k, i] = states[k, i] + acc


@numba.njit(cache=True)
def _kalman_log_likelihood(Phi, Q, index, H, R, P0, floor, B, B_next, Jd, x0, u, z,
                           skip, steady_rtol):  # pragma: no cover - compiled
    # The Kalman filter's prediction-error log-likelihood of the measurements,
    # -1/2 sum_k (log det S_k + nu_k^T S_k^-1 nu_k) over k >= skip (the constant left
    # out): the covariance and the state recursions of _kalman_covariances and
    # _kalman_states in one pass, with the innovations nu_k and their covariance S_k.
    # steady_rtol > 0 (a time-invariant model: one Phi, Q and H for the whole window):
    # once a sample changes log det S by at most steady_rtol and no gain element by
    # more than steady_rtol sqrt(P_ii / S_cc), the filter is at its steady state and
    # the gain, S^-1 and log det S are frozen (the state recursion alone is a fraction
    # of the cost).
    N = z.shape[0]
    n = Phi.shape[1]
    p = z.shape[1]
    P = P0.copy()
    x = x0.copy()
    total = 0.0
    steady = False
    gain = np.zeros((n, p))
    S_inv = np.zeros((p, p))
    logdet = 0.0
    t1 = np.empty(n)
    innovation = np.empty(p)
    for k in range(N):
        if k > 0:
            j = index[k - 1]
            if not steady:
                P = _predict_covariance(Phi[j], Q[j], P, floor)
            _predict_state(Phi[j], B[j], B_next[j], u[k - 1], u[k], x, t1)
        Hk = H[k]
        if not steady:
            S = Hk @ P @ Hk.T + R
            previous_gain = gain
            gain = np.linalg.solve(S, (P @ Hk.T).T).T
            previous_logdet = logdet
            S_inv = np.linalg.inv(S)
            logdet = np.linalg.slogdet(S)[1]
            if steady_rtol > 0.0 and k > 1:
                # the gain and S settled (the covariance itself may still grow along
                # what the measurements cannot see, which no longer reaches either)
                # (each gain element in units of its state's and its measurement's
                # standard deviations: a correction of sigma_i per sigma of innovation)
                steady = abs(logdet - previous_logdet) <= steady_rtol
                for i in range(n):
                    for c in range(p):
                        change = abs(gain[i, c] - previous_gain[i, c]) * np.sqrt(S[c, c])
                        if change > steady_rtol * np.sqrt(P[i, i]):
                            steady = False
        _innovation(z[k], Hk, Jd[k], u[k], x, innovation)
        if k >= skip:
            quadratic = 0.0
            for r in range(p):
                for c in range(p):
                    quadratic += innovation[r] * S_inv[r, c] * innovation[c]
            total += -0.5 * (logdet + quadratic)
        _correct_state(x, gain, innovation)
        if not steady:
            P = P - gain @ (Hk @ P)
            P = 0.5 * (P + P.T)
    return total


#: Relative change of the Kalman gain (and of log det S) below which
#: :meth:`VehicleObserver.log_likelihood` freezes a time-invariant filter at its
#: steady state.
STEADY_RTOL = 1e-10


#: Covariance halves of recent windows (:func:`_covariances`), most recent last.
_COVARIANCE_CACHE: 'collections.OrderedDict' = collections.OrderedDict()
_COVARIANCE_CACHE_SIZE = 8
_COVARIANCE_LOCK = threading.Lock()


def _covariances(model: '_Model', H: np.ndarray, R: np.ndarray, N: int, smooth: bool, key):
    """Filter gains, smoother gains and variances of a window of ``N`` samples.

    They depend on the model (vehicle, speeds, settings), the measurements
    and the window length only, not on the signals' values, and cost nine
    tenths of a smoother run (the covariance recursion and a solve per
    sample, against a matrix-vector product or two for the states).
    Successive windows of an estimator (a refit of the shifted window, the
    online estimator's windows at a constant speed) have the same length and
    model, so the last few are kept (read-only arrays).
    """
    key = key + (YAW_RATE_FLOOR,)
    with _COVARIANCE_LOCK:
        cached = _COVARIANCE_CACHE.get(key)
        if cached is not None:
            _COVARIANCE_CACHE.move_to_end(key)
            return cached
    n = model.Phi.shape[1]
    p = H.shape[1]
    gains = np.empty((N, n, p))
    smoother_gains = np.zeros((N, n, n))
    variances = np.empty((N, n))
    near_variance = np.empty(N)
    _kalman_covariances(model.Phi, model.Q, model.index, H, R, model.P0, _variance_floor(n),
                        smooth, gains, smoother_gains, variances, near_variance, model.l_p)
    for array in (gains, smoother_gains, variances, near_variance):
        array.setflags(write=False)
    cached = (gains, smoother_gains, variances, near_variance)
    with _COVARIANCE_LOCK:
        _COVARIANCE_CACHE[key] = cached
        while len(_COVARIANCE_CACHE) > _COVARIANCE_CACHE_SIZE:
            _COVARIANCE_CACHE.popitem(last=False)
    return cached


@dataclasses.dataclass(frozen=True)
class _Model:
    """Discrete observer model over a window (read-only arrays)."""

    Phi: np.ndarray          # (K, n, n)
    B: np.ndarray            # (K, n, 2)
    B_next: np.ndarray       # (K, n, 2)
    Q: np.ndarray            # (K, n, n)
    index: np.ndarray        # (N - 1,) interval -> model
    P0: np.ndarray           # (n, n)
    speeds: np.ndarray       # (N,) sample speeds
    continuous: StateSpace   # at the first sample's speed (for the measurement rows)
    l_p: float
    key: bytes


def _intensity(settings: ObserverSettings, moment: bool) -> np.ndarray:
    n = _BASE_STATES + int(moment)
    intensity = np.zeros((n, n))
    intensity[2, 2] = settings.heading_rate_std ** 2
    intensity[4, 4] = settings.lateral_force_rate_std ** 2
    if moment:
        intensity[5, 5] = 2.0 * settings.yaw_moment_std ** 2 / settings.yaw_moment_time
    return intensity


def _variance_floor(n: int) -> np.ndarray:
    """Smallest variances of the predicted states, shape (n,): the yaw rate's only.

    Why.  On a neutral-steer car (``C_f l_f = C_r l_r``: the thesis's Table
    2-1) the yaw rate depends neither on ``V_y`` nor on the lateral force,
    and without the yaw-moment state (no yaw-rate or heading sensor) no
    process noise reaches it: the model makes it a deterministic response to
    the wheel angle.  Its variance decays as ``exp(-2 a t)``, ``a = 2 (C_f
    l_f^2 + C_r l_r^2) / (I_z V_x)`` (5 1/s at 15 m/s, 3 1/s at 25 m/s): the
    standard deviation is below the last bit of the yaw rate (1e-17 rad/s)
    after 7 to 13 s and the variance reaches the smallest denormal after
    about 75 to 120 s.  The backward pass runs the stable yaw
    dynamics backwards (a gain ``1 / Phi_rr > 1``) and so amplifies the
    rounding of a yaw rate known far better than it can be represented.
    Without the floor, measured against the same smoother in 120- to
    400-digit arithmetic: windows with a measured (changing) speed had
    errors of up to 0.8 (30 s) and 2.9 (120 s at 10 to 20 m/s) of the
    near-point angle's standard deviation in their first two seconds, 1e-3
    later; from 140 s (15 m/s) or 234 s (25 m/s) on the predicted covariance
    was singular and every smoothed sample NaN.  Other states get process
    noise directly (lateral force, yaw moment, heading) or through them.

    What.  Where the predicted yaw rate's variance is below
    ``YAW_RATE_FLOOR ** 2`` it is raised to it: a process noise added only
    where the model has too little, 1e-7 rad/s (0.02 deg/h; the yaw-rate
    sensor of :class:`ObserverSettings` has 2e-3 rad/s of noise).  It moves
    the heading by 1e-9 rad a sample, a thousandth of the heading random walk
    the model already has (``heading_rate_std`` 1e-5 rad/sqrt(s): 1e-6 rad a
    sample at 100 Hz); as a white yaw moment it is about 1e-3 N m/sqrt(s).
    Measured against the many-digit smoother without the floor (thesis car,
    15 and 25 m/s, constant and measured speed, with and without a lateral
    accelerometer, 30 s; 120 s at 10 to 20 m/s): the smoothed states within
    1.3e-9 of their standard deviations, the near-point angle within 3e-9 of
    its own, the standard deviations within 1e-10 (relative; the floor's own
    effect grows as its square: 2.5e-9 at 1e-6 rad/s, while its rounding
    error grows as it shrinks: 7e-5 at 1e-12 rad/s); windows of any length
    finite.  A car that is clearly not neutral steer (the compact hatchback:
    the yaw rate's standard deviation stays above 1e-3 rad/s with the
    lateral error alone) and any window with a yaw-rate or heading sensor
    (above 5e-4 rad/s) never reach it: their results are bit for bit those
    without it.
    """
    floor = np.zeros(n)
    floor[1] = YAW_RATE_FLOOR ** 2
    return floor


def _initial_covariance(settings: ObserverSettings, moment: bool) -> np.ndarray:
    initial = list(settings.initial_std)
    if moment:
        initial.append(settings.yaw_moment_std)
    return np.diag(np.square(initial))


@functools.lru_cache(maxsize=16)
def _constant_model(vehicle: VehicleParameters, dt: float, settings: ObserverSettings,
                    moment: bool):
    """FOH model, process noise, initial covariance at the vehicle's speed (read-only).

    Cached: an estimator makes an observer for every window, with the same
    vehicle, sample time and settings (two matrix exponentials each).
    """
    continuous = observer_system(vehicle, _time(settings, moment))
    discrete = discretize(continuous, dt, 'foh')
    arrays = (np.ascontiguousarray(discrete.A[None]), np.ascontiguousarray(discrete.B[None]),
              np.ascontiguousarray(discrete.B_next[None]),
              _process_noise_batched(continuous.A, _intensity(settings, moment), dt)[None],
              _initial_covariance(settings, moment))
    for array in arrays:
        array.setflags(write=False)
    return arrays + (continuous,)


def _time(settings: ObserverSettings, moment: bool) -> Optional[float]:
    return settings.yaw_moment_time if moment else None


@functools.lru_cache(maxsize=16)
def _basis(vehicle: VehicleParameters, yaw_moment_time: Optional[float]):
    return speed_basis(lambda v: observer_system(v, yaw_moment_time), vehicle)


def _model(vehicle: VehicleParameters, dt: float, settings: ObserverSettings,
           speeds: Optional[np.ndarray], n: int, moment: bool) -> _Model:
    """Return the discrete model over ``n`` samples at ``speeds`` (or the vehicle's)."""
    if speeds is None or is_constant_speed(speeds):
        speed = vehicle.V_x if speeds is None else float(speeds[0])
        v = vehicle if speed == vehicle.V_x else vehicle.replace(V_x=speed)
        Phi, B, B_next, Q, P0, continuous = _constant_model(v, dt, settings, moment)
        index = np.zeros(max(n - 1, 0), dtype=np.int64)
        key = ('constant', v, float(dt), settings, moment)
        return _Model(Phi, B, B_next, Q, index, P0, np.full(n, speed), continuous, v.l_p,
                      repr(key).encode())
    basis = _basis(vehicle.replace(V_x=25.0), _time(settings, moment))
    # the interval speeds to SPEED_QUANTUM: a state estimator's model need not be
    # exact to 1e-4 of the speed, and a window then needs ~1,000 matrix
    # exponentials rather than one per sample
    quantized = np.round(interval_speeds(speeds) / SPEED_QUANTUM).astype(np.int64)
    distinct, index = np.unique(quantized, return_inverse=True)
    cache_key = ('observer', vehicle.replace(V_x=25.0), float(dt), settings, moment)
    Phi, B, B_next, Q = _discretized_at(cache_key, basis, _intensity(settings, moment), dt,
                                        distinct)
    digest = hashlib.sha1(np.ascontiguousarray(speeds).tobytes()).hexdigest()
    key = ('varying', vehicle.replace(V_x=25.0), float(dt), settings, moment, digest)
    return _Model(Phi, B, B_next, Q, np.ascontiguousarray(index, dtype=np.int64),
                  _initial_covariance(settings, moment),
                  np.asarray(speeds, dtype=float), basis.system([float(speeds[0])]).select(0),
                  vehicle.l_p, repr(key).encode())


#: Discrete models by speed (``SPEED_QUANTUM`` steps), per model kind: an online
#: estimator's windows overlap, so most of a window's speeds were discretized for
#: the previous one.  Bounded: ``_SPEED_CACHE_SIZE`` speeds per kind (a full table
#: starts again), ``_SPEED_CACHE_KINDS`` kinds (the oldest out).  A kind's table is
#: its speeds (sorted quanta) and the four matrices stacked in that order, so that a
#: window's look-up is a search and a gather (a dict of per-speed matrices stacked
#: anew took 4 ms of a 6,000-sample window's ~1,000 speeds, most of a warm
#: observer run).
_SPEED_CACHE: 'collections.OrderedDict' = collections.OrderedDict()
_SPEED_CACHE_SIZE = 20000
_SPEED_CACHE_KINDS = 8
_SPEED_CACHE_LOCK = threading.Lock()


def _discretized_at(key, basis, intensity: np.ndarray, dt: float, quanta: np.ndarray):
    """FOH ``Phi, B, B_next`` and process noise ``Q`` at ``quanta * SPEED_QUANTUM`` m/s.

    Parameters
    ----------
    key : hashable
        What the model is (kind, vehicle, dt, settings): the cache's first key.
    basis : steer_model.lpv.SpeedBasis
        The continuous model's speed basis.
    intensity : ndarray
        Continuous process-noise intensity.
    quanta : ndarray of int, shape (K,)
        Distinct speeds in ``SPEED_QUANTUM`` steps.

    Returns
    -------
    tuple of ndarray
        Shapes ``(K, n, n)``, ``(K, n, 2)``, ``(K, n, 2)``, ``(K, n, n)``.
    """
    quanta = np.asarray(quanta, dtype=np.int64)
    with _SPEED_CACHE_LOCK:
        table = _SPEED_CACHE.get(key)
        if table is None:
            table = _SPEED_CACHE[key] = (np.zeros(0, dtype=np.int64), None)
        _SPEED_CACHE.move_to_end(key)
    known, stored = table
    position = np.minimum(np.searchsorted(known, quanta), max(known.size - 1, 0))
    hit = (known[position] == quanta) if known.size else np.zeros(quanta.size, dtype=bool)
    if stored is not None and hit.all():
        return tuple(np.ascontiguousarray(m[position]) for m in stored)
    missing = quanta[~hit]
    continuous = basis.system(missing * SPEED_QUANTUM)
    discrete = discretize(continuous, dt, 'foh')
    fresh = (discrete.A, discrete.B, discrete.B_next,
             _process_noise_batched(continuous.A, intensity, dt))
    result = []
    for j, matrices in enumerate(fresh):
        out = np.empty((quanta.size,) + matrices.shape[1:])
        out[~hit] = matrices
        if stored is not None:
            out[hit] = stored[j][position[hit]]
        result.append(out)
    with _SPEED_CACHE_LOCK:
        known, stored = _SPEED_CACHE.get(key, table)     # (another thread may have added)
        new = ~np.isin(missing, known)
        if known.size + int(new.sum()) > _SPEED_CACHE_SIZE or stored is None:
            merged = (quanta.copy(), tuple(m.copy() for m in result))
        else:
            keys = np.concatenate([known, missing[new]])
            order = np.argsort(keys, kind='stable')
            merged = (keys[order], tuple(np.concatenate([old, m[new]])[order]
                                         for old, m in zip(stored, fresh)))
        _SPEED_CACHE[key] = merged
        _SPEED_CACHE.move_to_end(key)
        while len(_SPEED_CACHE) > _SPEED_CACHE_KINDS:
            _SPEED_CACHE.popitem(last=False)
    return tuple(np.ascontiguousarray(m) for m in result)


def _world_system(vehicle: VehicleParameters, prior: DisturbancePrior) -> StateSpace:
    """Return the vehicle with a Gauss-Markov lateral force and yaw moment (six states)."""
    system = observer_system(vehicle, prior.moment_time)
    A = system.A.copy()
    A[4, 4] = -1.0 / prior.force_time
    return dataclasses.replace(system, A=A)


def _world_model(vehicle: VehicleParameters, dt: float, prior: DisturbancePrior,
                 speeds: Optional[np.ndarray], n: int) -> _Model:
    """Return the discrete world of :meth:`VehicleObserver.error_draws` over ``n`` samples."""
    intensity = np.zeros((6, 6))
    intensity[4, 4] = 2.0 * prior.force_std ** 2 / prior.force_time
    intensity[5, 5] = 2.0 * prior.moment_std ** 2 / prior.moment_time
    P0 = np.diag([1e-12] * 4 + [prior.force_std ** 2, max(prior.moment_std, 1e-9) ** 2])
    if speeds is None or is_constant_speed(speeds):
        speed = vehicle.V_x if speeds is None else float(speeds[0])
        v = vehicle if speed == vehicle.V_x else vehicle.replace(V_x=speed)
        continuous = _world_system(v, prior)
        discrete = discretize(continuous, dt, 'foh')
        Q = _process_noise_batched(continuous.A, intensity, dt)
        return _Model(discrete.A[None], discrete.B[None], discrete.B_next[None], Q[None],
                      np.zeros(max(n - 1, 0), dtype=np.int64), P0, np.full(n, speed),
                      continuous, v.l_p, b'world')
    basis = _world_basis(vehicle.replace(V_x=25.0), prior)
    quantized = np.round(interval_speeds(speeds) / SPEED_QUANTUM).astype(np.int64)
    distinct, index = np.unique(quantized, return_inverse=True)
    Phi, B, B_next, Q = _discretized_at(('world', vehicle.replace(V_x=25.0), float(dt), prior),
                                        basis, intensity, dt, distinct)
    return _Model(Phi, B, B_next, Q, np.ascontiguousarray(index, dtype=np.int64), P0,
                  np.asarray(speeds, dtype=float), basis.system([float(speeds[0])]).select(0),
                  vehicle.l_p, b'world')


@functools.lru_cache(maxsize=16)
def _world_basis(vehicle: VehicleParameters, prior: DisturbancePrior):
    return speed_basis(lambda v: _world_system(v, prior), vehicle)


def _world_measurements(world: _Model, names: Tuple[str, ...], n: int,
                        vehicle: VehicleParameters, prior: DisturbancePrior) -> np.ndarray:
    """Per-sample measurement rows ``H`` (N, p, 6) of the world's states."""
    speeds = world.speeds
    H0, _ = _measurement_rows(world.continuous, names, float(speeds[0]))
    H = np.repeat(H0[None], n, axis=0)
    if 'lateral_acceleration' in names and not is_constant_speed(speeds):
        # a_y = V_y' + V r: row 0 of the world's model at each sample's speed
        basis = speed_basis(lambda v: _world_system(v, prior), vehicle.replace(V_x=25.0))
        A0, A1, A2 = (a[0] for a in basis.A)
        v = speeds[:, None]
        row = names.index('lateral_acceleration')
        H[:, row] = A0 + v * A1 + A2 / v
        H[:, row, 1] += speeds
    return np.ascontiguousarray(H)


@numba.njit(cache=True)
def _simulate_world(Phi, roots, index, noise, start, x):  # pragma: no cover - compiled
    # x[d, k] = Phi[j] x[d, k-1] + roots[j] noise[d, k], j = index[k - 1]; x[d, 0] = start[d]
    draws, N, n = x.shape
    for d in range(draws):
        for i in range(n):
            x[d, 0, i] = start[d, i]
        for k in range(1, N):
            j = index[k - 1]
            for i in range(n):
                acc = 0.0
                for c in range(n):
                    acc += Phi[j, i, c] * x[d, k - 1, c] + roots[j, i, c] * noise[d, k, c]
                x[d, k, i] = acc


class VehicleObserver:
    """Kalman filter and RTS smoother of the vehicle's states (see the module).

    Parameters
    ----------
    vehicle : VehicleParameters, optional
        Thesis Table 2-1 by default; its ``V_x`` is the speed when no speed
        signal is given.
    dt : float
        Sample time [s] of the signals.
    settings : ObserverSettings, optional
    """

    def __init__(self, vehicle: Optional[VehicleParameters] = None, dt: float = 0.01,
                 settings: Optional[ObserverSettings] = None):
        self.vehicle = vehicle or VehicleParameters()
        self.settings = settings or ObserverSettings()
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f'sample time must be positive, got {dt!r}')
        self.dt = float(dt)
        self._online_models = collections.OrderedDict()
        self.reset()

    # ------------------------------------------------------------------ windows
    def _signals(self, wheel_angle, curvature, lateral_error, speed, sensors):
        signals = [np.asarray(x, dtype=float).ravel()
                   for x in (wheel_angle, curvature, lateral_error)]
        sizes = [x.size for x in signals]
        if len(set(sizes)) != 1 or sizes[0] == 0:
            raise ValueError('wheel_angle, curvature and lateral_error must be non-empty and '
                             f'of equal length, got {", ".join(map(str, sizes))} samples')
        n = sizes[0]
        u = np.ascontiguousarray(np.column_stack(signals[:2]))
        names = ['lateral_error']
        columns = [signals[2]]
        for name in SENSORS:
            values = sensors.get(name)
            if values is None:
                continue
            values = np.asarray(values, dtype=float).ravel()
            if values.size != n:
                raise ValueError(f'{name} has {values.size} samples, the other signals {n}')
            names.append(name)
            columns.append(values)
        unknown = [k for k, v in sensors.items() if k not in SENSORS and v is not None]
        if unknown:
            raise ValueError(f'unknown sensor(s) {", ".join(unknown)}; known: '
                             f'{", ".join(SENSORS)}')
        z = np.ascontiguousarray(np.column_stack(columns))
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(z))):
            raise ValueError('the observer needs finite signals')
        if speed is not None:
            speed = check_speed(speed, n)
        return u, z, tuple(names), speed

    def _measurement_model(self, model: _Model, names: Tuple[str, ...], n: int):
        """Per-sample ``H`` (N, p, n), ``J`` (N, p, 2) and ``R`` (p, p)."""
        R = np.diag([self.settings.measurement_std(name) ** 2 for name in names])
        speeds = model.speeds
        if 'lateral_acceleration' in names and not is_constant_speed(speeds):
            moment = model.Phi.shape[1] > _BASE_STATES
            basis = _basis(self.vehicle.replace(V_x=25.0), _time(self.settings, moment))
            H0, J0 = _measurement_rows(model.continuous, names, float(speeds[0]))
            H = np.repeat(H0[None], n, axis=0)
            J = np.repeat(J0[None], n, axis=0)
            row = names.index('lateral_acceleration')
            # a_y = V_y' + V r: row 0 of the model at each sample's speed
            A0, A1, A2 = (a[0] for a in basis.A)
            B0, B1, B2 = (b[0] for b in basis.B)
            v = speeds[:, None]
            H[:, row] = A0 + v * A1 + A2 / v
            H[:, row, 1] += speeds
            J[:, row] = B0 + v * B1 + B2 / v
        else:
            H0, J0 = _measurement_rows(model.continuous, names, float(speeds[0]))
            H = np.ascontiguousarray(np.broadcast_to(H0, (n,) + H0.shape))
            J = np.ascontiguousarray(np.broadcast_to(J0, (n,) + J0.shape))
        return np.ascontiguousarray(H), np.ascontiguousarray(J), R

    def _run(self, wheel_angle, curvature, lateral_error, smooth: bool, speed=None,
             **sensors) -> VehicleStates:
        u, z, names, speed = self._signals(wheel_angle, curvature, lateral_error, speed,
                                           sensors)
        n = z.shape[0]
        moment = self.settings.models_yaw_moment(names)
        model = _model(self.vehicle, self.dt, self.settings, speed, n, moment)
        H, J, R = self._measurement_model(model, names, n)
        x0 = self._initial_state(z[0], names)
        key = (model.key, names, n, bool(smooth), H.tobytes() if 'lateral_acceleration'
               in names else b'')
        gains, smoother_gains, variances, near_variance = _covariances(model, H, R, n, smooth,
                                                                       key)
        states = np.empty((n, model.Phi.shape[1]))
        _kalman_states(model.Phi, model.B, model.B_next, model.index, H, J, gains,
                       smoother_gains, x0, u, z, smooth, states)
        if not (np.all(np.isfinite(states)) and np.all(np.isfinite(variances))):
            # finite signals and a regular model give finite states: what is left is a
            # numerical breakdown, which must not reach a fit as NaN
            bad = np.flatnonzero(~np.all(np.isfinite(states), axis=1))
            where = (f'at {bad.size} of {n} samples (the first {bad[0]})' if bad.size
                     else 'in their variances')
            raise ValueError(f'the vehicle observer\'s {"smoother" if smooth else "filter"} '
                             f'did not give finite states {where} over this window of {n} '
                             f'samples (measurements: {", ".join(names)}); the window cannot '
                             'be used')
        return VehicleStates(states, np.sqrt(np.maximum(variances, 0.0)), self.vehicle.l_p,
                             names, np.sqrt(np.maximum(near_variance, 0.0)))

    def _initial_state(self, z0: np.ndarray, names: Tuple[str, ...]) -> np.ndarray:
        """Prior mean of the first state: zero but what the first sample measures."""
        x0 = np.zeros(_BASE_STATES + int(self.settings.models_yaw_moment(names)))
        x0[_LATERAL_ERROR] = z0[0]
        if 'yaw_rate' in names:
            x0[1] = z0[names.index('yaw_rate')]
        if 'heading_error' in names:
            x0[2] = z0[names.index('heading_error')]
        return x0

    def smooth(self, wheel_angle, curvature, lateral_error, speed=None, *,
               yaw_rate=None, heading_error=None, lateral_acceleration=None) -> VehicleStates:
        """Smoothed states of a recorded window (each estimate uses the whole window).

        Parameters
        ----------
        wheel_angle : array_like, shape (N,)
            Steering-wheel angle [rad].
        curvature : array_like, shape (N,)
            Road curvature [1/m].
        lateral_error : array_like, shape (N,)
            Lateral error [m] (left positive).
        speed : array_like, shape (N,), optional
            Measured speed [m/s] (default: the vehicle's ``V_x`` throughout).
        yaw_rate, heading_error, lateral_acceleration : array_like, shape (N,), optional
            Vehicle sensors [rad/s, rad, m/s^2], fused where given.

        Returns
        -------
        VehicleStates
        """
        return self._run(wheel_angle, curvature, lateral_error, True, speed,
                         yaw_rate=yaw_rate, heading_error=heading_error,
                         lateral_acceleration=lateral_acceleration)

    def log_likelihood(self, wheel_angle, curvature, lateral_error, speed=None, *,
                       yaw_rate=None, heading_error=None, lateral_acceleration=None,
                       skip: int = 0, steady_rtol: float = STEADY_RTOL) -> float:
        """Prediction-error log-likelihood of the measurements under this observer's model.

        ``-1/2 sum_k (log det S_k + nu_k^T S_k^-1 nu_k)`` over the samples from
        ``skip`` on (the ``2 pi`` constant left out), ``nu_k`` the Kalman filter's
        innovations and ``S_k`` their covariance: the marginal likelihood of the
        noise model (:class:`ObserverSettings`) given the window, by which its
        disturbance prior can be chosen (empirical Bayes; issue 18,
        ``FitSettings.observer_tuning``).  Arguments as :meth:`smooth`;
        ``steady_rtol``: at a constant speed the covariance recursion stops
        once the filter is at its steady state (its gain and ``log det S``
        change by less than ``steady_rtol`` relative in a sample; 0: never),
        which makes the likelihood of a window several times cheaper.
        """
        sensors = dict(yaw_rate=yaw_rate, heading_error=heading_error,
                       lateral_acceleration=lateral_acceleration)
        u, z, names, speed = self._signals(wheel_angle, curvature, lateral_error, speed,
                                           sensors)
        n = z.shape[0]
        moment = self.settings.models_yaw_moment(names)
        model = _model(self.vehicle, self.dt, self.settings, speed, n, moment)
        H, J, R = self._measurement_model(model, names, n)
        x0 = self._initial_state(z[0], names)
        # a steady state exists for one model over the window (a constant speed) and one
        # measurement matrix (a lateral accelerometer's row follows the speed)
        invariant = model.Phi.shape[0] == 1 and (n < 2 or bool(np.all(H == H[:1])))
        return float(_kalman_log_likelihood(model.Phi, model.Q, model.index, H, R, model.P0,
                                            _variance_floor(model.Phi.shape[1]), model.B,
                                            model.B_next, J, x0, u, z, int(skip),
                                            float(steady_rtol) if invariant else 0.0))

    def filter(self, wheel_angle, curvature, lateral_error, speed=None, *, yaw_rate=None,
               heading_error=None, lateral_acceleration=None) -> VehicleStates:
        """Causal (filtered) states: each estimate uses the samples up to its own."""
        return self._run(wheel_angle, curvature, lateral_error, False, speed,
                         yaw_rate=yaw_rate, heading_error=heading_error,
                         lateral_acceleration=lateral_acceleration)

    def error_draws(self, states: VehicleStates, draws: int, rng: np.random.Generator,
                    prior: Optional['DisturbancePrior'] = None, speed=None) -> np.ndarray:
        """Draws of this observer's error in the near-point angle, shape (draws, N).

        What the smoother gets wrong depends on the disturbances the world
        has, not on the ones its own model assumes: its random-walk force
        lets an unobservable crab wander without bound, and without a yaw
        sensor it has no yaw moment at all.  So each draw simulates a world
        with the disturbances of ``prior`` (a lateral force *and* a yaw
        moment, bounded Gauss-Markov processes) and the measurement noise of
        the settings, measured as ``states`` was (the same sensors, speed and
        window), smoothed by this observer, and returns the difference of the
        simulated and the smoothed near-point angle.  The model is linear and
        the inputs are known, so the error does not depend on them: the
        draws are simulated from rest with no road and no steering.  The
        estimator turns them into the parameters' standard errors
        (what a missing yaw sensor costs).

        Parameters
        ----------
        states : VehicleStates
            A :meth:`smooth` result (its measurements are simulated).
        draws : int
        rng : numpy.random.Generator
        prior : DisturbancePrior, optional
        speed : array_like, optional
            The speed the states were smoothed at.
        """
        prior = prior or DisturbancePrior()
        names = states.measurements
        n = states.states.shape[0]
        speed = None if speed is None else check_speed(speed, n)
        model = _model(self.vehicle, self.dt, self.settings, speed, n,
                       self.settings.models_yaw_moment(names))
        H, J, R = self._measurement_model(model, names, n)
        key = (model.key, names, n, True, H.tobytes() if 'lateral_acceleration'
               in names else b'')
        gains, smoother_gains, _, _ = _covariances(model, H, R, n, True, key)
        world = _world_model(self.vehicle, self.dt, prior, speed, n)
        world_H = _world_measurements(world, names, n, self.vehicle, prior)
        size = world.Phi.shape[1]
        values, vectors = np.linalg.eigh(world.Q)
        roots = np.ascontiguousarray(vectors * np.sqrt(np.maximum(values, 0.0))[..., None, :])
        P0_root = np.linalg.cholesky(world.P0)
        x = np.empty((int(draws), n, size))
        noise = rng.standard_normal((int(draws), n, size))
        start = noise[:, 0] @ P0_root.T
        _simulate_world(world.Phi, roots, world.index, noise, start, x)
        R_root = np.sqrt(np.diag(R))
        zeros_u = np.zeros((n, 2))
        zero_b = np.zeros_like(model.B)
        zero_j = np.zeros_like(J)
        smoothed = np.empty((n, model.Phi.shape[1]))
        result = np.empty((int(draws), n))
        l_p = self.vehicle.l_p
        for draw in range(int(draws)):
            z = np.einsum('kpn,kn->kp', world_H, x[draw]) + \
                rng.standard_normal((n, len(names))) * R_root
            _kalman_states(model.Phi, zero_b, zero_b, model.index, H, zero_j, gains,
                           smoother_gains, self._initial_state(z[0], names), zeros_u,
                           np.ascontiguousarray(z), True, smoothed)
            true_near = x[draw, :, 3] / l_p + 2.0 * x[draw, :, 2]
            result[draw] = true_near - (smoothed[:, 3] / l_p + 2.0 * smoothed[:, 2])
        return result

    # ------------------------------------------------------------------ online
    def reset(self) -> None:
        """Forget the state: the next :meth:`update` starts a new run."""
        self._x = None
        self._P = None
        self._u_last = None
        self._speed_last = None
        self._moment = None

    def _online_model(self, speed: float):
        """Discrete model at one interval speed (an LRU of the last few speeds)."""
        key = (speed, self._moment)
        model = self._online_models.get(key)
        if model is None:
            v = self.vehicle if speed == self.vehicle.V_x else self.vehicle.replace(V_x=speed)
            Phi, B, B_next, Q, P0, continuous = _constant_model(v, self.dt, self.settings,
                                                                self._moment)
            model = (Phi[0], B[0], B_next[0], Q[0], continuous)
            self._online_models[key] = model
            while len(self._online_models) > 64:
                self._online_models.popitem(last=False)
        else:
            self._online_models.move_to_end(key)
        return model

    def update(self, wheel_angle: float, curvature: float, lateral_error: float,
               speed: Optional[float] = None, **sensors) -> np.ndarray:
        """Take one sample and return the filtered state estimate, shape (n,).

        The same filter as :meth:`filter`, one sample at a time (a
        controller's observer); ``speed`` [m/s] and the sensors (keyword
        arguments of :data:`SENSORS`) as there.  The model (with or without
        the yaw moment) is chosen by the sensors of the first sample after
        :meth:`reset`; a yaw sensor that first comes later (topics start in
        any order) adds the yaw moment to the state with its prior
        (``yaw_moment_std``); a later sample without a sensor is corrected
        by the others.  Non-finite values raise ``ValueError`` and change
        nothing.
        """
        u = np.array([wheel_angle, curvature], dtype=float)
        names = ['lateral_error'] + [k for k in SENSORS if sensors.get(k) is not None]
        unknown = [k for k in sensors if k not in SENSORS]
        if unknown:
            raise ValueError(f'unknown sensor(s) {", ".join(unknown)}')
        z = np.array([lateral_error] + [sensors[k] for k in names[1:]], dtype=float)
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(z))):
            raise ValueError('the observer needs finite signals')
        speed = self.vehicle.V_x if speed is None else float(check_speed([speed])[0])
        if self._x is None:
            self._moment = self.settings.models_yaw_moment(names)
            x = np.zeros(_BASE_STATES + int(self._moment))
            x[_LATERAL_ERROR] = z[0]
            P = _initial_covariance(self.settings, self._moment)
        else:
            if not self._moment and self.settings.models_yaw_moment(names):
                # a yaw-rate or heading sensor after the first sample: without the moment
                # state a yaw moment (wind ahead of the centre of gravity) biases the
                # heading for as long as the run lasts
                n = self._x.size
                self._x = np.append(self._x, 0.0)
                grown = np.zeros((n + 1, n + 1))
                grown[:n, :n] = self._P
                grown[n, n] = _initial_covariance(self.settings, True)[n, n]
                self._P, self._moment = grown, True
            # the interval's speed, quantized as the windows' (:func:`_model`)
            interval = speed if self._speed_last == speed else float(
                np.round(0.5 * (speed + self._speed_last) / SPEED_QUANTUM) * SPEED_QUANTUM)
            Phi, B, B_next, Q, _ = self._online_model(interval)
            x = Phi @ self._x + B @ self._u_last + B_next @ u
            P = Phi @ self._P @ Phi.T + Q
            diagonal = np.diag_indices(P.shape[0])
            P[diagonal] = np.maximum(P[diagonal], _variance_floor(P.shape[0]))
        continuous = self._online_model(speed)[4]
        H, J = _measurement_rows(continuous, names, speed)
        S = H @ P @ H.T + np.diag([self.settings.measurement_std(k) ** 2 for k in names])
        gain = np.linalg.solve(S, H @ P).T
        x = x + gain @ (z - H @ x - J @ u)
        P = P - gain @ (H @ P)
        self._x, self._P, self._u_last, self._speed_last = x, 0.5 * (P + P.T), u, speed
        return x.copy()

    def near_angle(self, state) -> float:
        """Near-point angle [rad] of a state vector (:data:`OBSERVER_STATES`)."""
        return float(state[3] / self.vehicle.l_p + 2.0 * state[2])
