"""Vehicle-state observer: Kalman filter and Rauch-Tung-Striebel smoother.

The cybernetic driver sees the near-point angle ``theta_near = e / l_p +
2 psi_L`` (Eq. 2-13, 2-15), but the heading error to the lane ``psi_L`` is
rarely measured.  Integrating it open loop from the measured wheel angle
drifts wherever the vehicle model misses a disturbance (wind, road camber).
This observer reconstructs the vehicle states from what *is* measured --
steering-wheel angle and road curvature as inputs, lateral error as the
measurement -- on the single-track model (Eq. 2-9, 2-10) with the unknown
lateral force at the centre of gravity (wind gusts) as a random-walk state:

====  ================  ==========================================
 #    state             dynamics
====  ================  ==========================================
 0    ``V_y`` [m/s]     Eq. 2-9 plus ``F_y / m``
 1    ``r`` [rad/s]     Eq. 2-10
 2    ``psi_L`` [rad]   ``r - V_x rho``
 3    ``e`` [m]         ``V_y + V_x psi_L`` (measured)
 4    ``F_y`` [N]       random walk, ``lateral_force_rate_std``
====  ================  ==========================================

The driver's parameters do not enter: the observer runs once per window.
:meth:`VehicleObserver.smooth` (forward Kalman filter, backward RTS pass) is
for recorded windows (the estimator); :meth:`VehicleObserver.filter` and
the one-sample :meth:`VehicleObserver.update` are causal (a controller).
The inputs are held by a first-order hold (continuous signals), the process
noise is discretized exactly (Van Loan, 1978).

Why hand-written: scipy has no Kalman smoother, and the state-space classes
of statsmodels would add a dependency and its time-series model layer for a
five-state linear filter; the loops below are compiled with numba.  The
covariance recursion and the gains do not depend on the signals (one scalar
measurement every sample), so they are computed once per window length and
kept (:func:`_covariances`; 30 to 50 ms for 6,000 samples, measured on a
busy 2-core machine), and a window costs the state recursion only (3 to 7 ms).
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import threading
from typing import Optional, Tuple

import numba
import numpy as np
import scipy.linalg

from .parameters import VehicleParameters
from .simulate import discretize
from .statespace import StateSpace, vehicle_lateral_matrices

__all__ = [
    'OBSERVER_STATES',
    'OBSERVER_INPUTS',
    'ObserverSettings',
    'VehicleStates',
    'VehicleObserver',
    'observer_system',
]

OBSERVER_STATES = ('V_y', 'r', 'psi_L', 'lateral_error', 'lateral_force')
#: Inputs of the observer's model: steering-wheel angle [rad], curvature [1/m].
OBSERVER_INPUTS = ('wheel_angle', 'curvature')
_MEASURED = 3      # the lateral error is the measurement


@dataclasses.dataclass(frozen=True)
class ObserverSettings:
    """Noise model of :class:`VehicleObserver` (all one-sigma, SI).

    Attributes
    ----------
    lateral_error_std : float
        Measurement noise of the lateral error [m].  With the defaults the
        near-point angle of a noise-free closed-loop drive with 1.2 kN gusts
        is reconstructed within 2e-5 of its standard deviation; with 0.5 to
        2 cm of noise on the lateral error within 0.6 to 2.5 % (measured).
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
        Standard deviation of the initial state, per :data:`OBSERVER_STATES`
        (the window starts while driving: the state is unknown).
    """

    lateral_error_std: float = 0.01
    lateral_force_rate_std: float = 1e4
    heading_rate_std: float = 1e-5
    initial_std: Tuple[float, ...] = (1.0, 0.3, 0.1, 1.0, 3000.0)

    def __post_init__(self):
        for name in ('lateral_error_std', 'lateral_force_rate_std', 'heading_rate_std'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be positive, got {value!r}')
        initial = tuple(float(v) for v in self.initial_std)
        if len(initial) != len(OBSERVER_STATES) or not all(
                np.isfinite(v) and v > 0 for v in initial):
            raise ValueError(f'initial_std must be {len(OBSERVER_STATES)} positive values '
                             f'({", ".join(OBSERVER_STATES)}), got {self.initial_std!r}')
        object.__setattr__(self, 'initial_std', initial)


@dataclasses.dataclass
class VehicleStates:
    """Estimated vehicle states of a window.

    Attributes
    ----------
    states : ndarray, shape (N, 5)
        Estimates of :data:`OBSERVER_STATES` at every sample.
    std : ndarray, shape (N, 5)
        Their standard deviations (square roots of the covariance diagonal).
    l_p : float
        Near-point distance [m] of the vehicle, for :attr:`near_angle`.
    """

    states: np.ndarray
    std: np.ndarray
    l_p: float

    def __getattr__(self, name):
        if name in OBSERVER_STATES:
            return self.states[:, OBSERVER_STATES.index(name)]
        raise AttributeError(name)

    @property
    def near_angle(self) -> np.ndarray:
        """Near-point angle ``e / l_p + 2 psi_L`` (Eq. 2-13, 2-15) [rad], shape (N,)."""
        return self.states[:, 3] / self.l_p + 2.0 * self.states[:, 2]


def observer_system(vehicle: Optional[VehicleParameters] = None) -> StateSpace:
    """Continuous model of the observer: states :data:`OBSERVER_STATES`.

    Inputs :data:`OBSERVER_INPUTS`; output the lateral error.
    """
    v = vehicle or VehicleParameters()
    Av, Bv = vehicle_lateral_matrices(v)
    A = np.zeros((5, 5))
    B = np.zeros((5, 2))
    A[0:2, 0:2] = Av
    B[0:2, 0] = Bv[:, 0]
    A[0, 4] = 1.0 / v.m           # lateral force at the centre of gravity (Eq. 2-1)
    A[2, 1] = 1.0                 # psi_L' = r - V_x rho
    B[2, 1] = -v.V_x
    A[3, 0] = 1.0                 # e' = V_y + V_x psi_L
    A[3, 2] = v.V_x
    C = np.zeros((1, 5))
    C[0, _MEASURED] = 1.0
    return StateSpace(A, B, C, np.zeros((1, 2)), None, OBSERVER_STATES, OBSERVER_INPUTS,
                      ('lateral_error',))


def _process_noise(A: np.ndarray, intensity: np.ndarray, dt: float) -> np.ndarray:
    """Exact discrete process-noise covariance (Van Loan's method)."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A * dt
    M[:n, n:] = intensity * dt
    M[n:, n:] = A.T * dt
    E = scipy.linalg.expm(M)
    Q = E[n:, n:].T @ E[:n, n:]
    return 0.5 * (Q + Q.T)


@numba.njit(cache=True)
def _kalman_covariances(Phi, Q, R, P0, N, smooth, gains, smoother_gains,
                        variances):  # pragma: no cover - compiled
    # The data-independent half of the Kalman filter / RTS smoother: the
    # covariance recursion, the filter gains gains[k] (n,) and the smoother
    # gains smoother_gains[k] (n, n), and the variances of the estimates.
    # With the scalar measurement x[3] + noise every sample, none of it
    # depends on the signals (see _kalman_states for the other half).
    n = Phi.shape[0]
    predicted_cov = np.empty((N, n, n))
    filtered_cov = np.empty((N, n, n))
    P = P0.copy()
    for k in range(N):
        if k > 0:
            P = Phi @ P @ Phi.T + Q
        predicted_cov[k] = P
        s = P[3, 3] + R
        gain = P[:, 3] / s
        gains[k] = gain
        P = P - np.outer(gain, P[3, :])
        P = 0.5 * (P + P.T)
        filtered_cov[k] = P
    if smooth:
        for k in range(N - 2, -1, -1):
            J = np.linalg.solve(predicted_cov[k + 1], Phi @ filtered_cov[k]).T
            smoother_gains[k] = J
            P = filtered_cov[k] + J @ (filtered_cov[k + 1] - predicted_cov[k + 1]) @ J.T
            filtered_cov[k] = 0.5 * (P + P.T)
    for k in range(N):
        for i in range(n):
            variances[k, i] = filtered_cov[k, i, i]


@numba.njit(cache=True)
def _kalman_states(Phi, B, B_next, gains, smoother_gains, x0, u, z, smooth,
                   states):  # pragma: no cover - compiled
    # The signal half: the filter's state update with the gains of
    # _kalman_covariances, then (smooth) the Rauch-Tung-Striebel backward pass.
    # u (N, m) with the first-order hold: x[k+1] = Phi x[k] + B u[k] + B_next u[k+1].
    # The arithmetic is that of the one-pass filter this replaced (the same
    # matrix-vector products, the sums in the same order), so the states are
    # the same to the last bit; the products write into buffers (no array
    # allocated per sample: 3 times faster).
    n = Phi.shape[0]
    N = z.shape[0]
    predicted = np.empty((N, n))
    x = x0.copy()
    t1 = np.empty(n)
    t2 = np.empty(n)
    t3 = np.empty(n)
    d = np.empty(n)
    for k in range(N):
        if k > 0:
            np.dot(Phi, x, t1)
            np.dot(B, u[k - 1], t2)
            np.dot(B_next, u[k], t3)
            for i in range(n):
                x[i] = t1[i] + t2[i] + t3[i]
        predicted[k] = x
        innovation = z[k] - x[3]
        for i in range(n):
            x[i] = x[i] + gains[k, i] * innovation
        states[k] = x
    if smooth:
        for k in range(N - 2, -1, -1):
            for i in range(n):
                d[i] = states[k + 1, i] - predicted[k + 1, i]
            np.dot(smoother_gains[k], d, t1)
            for i in range(n):
                states[k, i] = states[k, i] + t1[i]


#: Covariance halves of recent windows (:func:`_covariances`), most recent last.
_COVARIANCE_CACHE: 'collections.OrderedDict' = collections.OrderedDict()
_COVARIANCE_CACHE_SIZE = 8
_COVARIANCE_LOCK = threading.Lock()


def _covariances(Phi, Q, R, P0, N: int, smooth: bool):
    """Filter gains, smoother gains and variances of a window of ``N`` samples.

    They depend on the model and the window length only, not on the signals,
    and cost nine tenths of a smoother run (the 5 x 5 covariance recursion
    and a solve per sample, against a matrix-vector product or two for the
    states).  Successive windows of an estimator (a refit of the shifted
    window, the online estimator's windows) have the same length and model,
    so the last few are kept (read-only arrays).
    """
    key = (Phi.tobytes(), Q.tobytes(), float(R), P0.tobytes(), int(N), bool(smooth))
    with _COVARIANCE_LOCK:
        cached = _COVARIANCE_CACHE.get(key)
        if cached is not None:
            _COVARIANCE_CACHE.move_to_end(key)
            return cached
    n = Phi.shape[0]
    gains = np.empty((N, n))
    smoother_gains = np.zeros((N, n, n))
    variances = np.empty((N, n))
    _kalman_covariances(Phi, Q, R, P0, N, smooth, gains, smoother_gains, variances)
    for array in (gains, smoother_gains, variances):
        array.setflags(write=False)
    cached = (gains, smoother_gains, variances)
    with _COVARIANCE_LOCK:
        _COVARIANCE_CACHE[key] = cached
        while len(_COVARIANCE_CACHE) > _COVARIANCE_CACHE_SIZE:
            _COVARIANCE_CACHE.popitem(last=False)
    return cached


@functools.lru_cache(maxsize=16)
def _discrete_model(vehicle: VehicleParameters, dt: float, settings: ObserverSettings):
    """FOH model, process and measurement noise, initial covariance (read-only arrays).

    Cached: an estimator makes an observer for every window, with the same
    vehicle, sample time and settings (two matrix exponentials each).
    """
    continuous = observer_system(vehicle)
    discrete = discretize(continuous, dt, 'foh')
    intensity = np.zeros((5, 5))
    intensity[2, 2] = settings.heading_rate_std ** 2
    intensity[4, 4] = settings.lateral_force_rate_std ** 2
    arrays = (np.ascontiguousarray(discrete.A), np.ascontiguousarray(discrete.B),
              np.ascontiguousarray(discrete.B_next), _process_noise(continuous.A, intensity, dt),
              np.diag(np.square(settings.initial_std)))
    for array in arrays:
        array.setflags(write=False)
    Phi, B, B_next, Q, P0 = arrays
    return Phi, B, B_next, Q, settings.lateral_error_std ** 2, P0


class VehicleObserver:
    """Kalman filter and RTS smoother of the vehicle's states (see the module).

    Parameters
    ----------
    vehicle : VehicleParameters, optional
        Thesis Table 2-1 by default.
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
        (self._Phi, self._B, self._B_next, self._Q, self._R,
         self._P0) = _discrete_model(self.vehicle, self.dt, self.settings)
        self.reset()

    # ------------------------------------------------------------------ windows
    def _run(self, wheel_angle, curvature, lateral_error, smooth: bool) -> VehicleStates:
        signals = [np.asarray(x, dtype=float).ravel()
                   for x in (wheel_angle, curvature, lateral_error)]
        sizes = [x.size for x in signals]
        if len(set(sizes)) != 1 or sizes[0] == 0:
            raise ValueError('wheel_angle, curvature and lateral_error must be non-empty and '
                             f'of equal length, got {", ".join(map(str, sizes))} samples')
        u = np.ascontiguousarray(np.column_stack(signals[:2]))
        z = np.ascontiguousarray(signals[2])
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(z))):
            raise ValueError('the observer needs finite signals')
        x0 = np.zeros(5)
        x0[_MEASURED] = z[0]
        states = np.empty((z.size, 5))
        gains, smoother_gains, variances = _covariances(self._Phi, self._Q, self._R,
                                                        self._P0, z.size, smooth)
        _kalman_states(self._Phi, self._B, self._B_next, gains, smoother_gains, x0, u, z,
                       smooth, states)
        return VehicleStates(states, np.sqrt(np.maximum(variances, 0.0)), self.vehicle.l_p)

    def smooth(self, wheel_angle, curvature, lateral_error) -> VehicleStates:
        """Smoothed states of a recorded window (each estimate uses the whole window).

        Parameters
        ----------
        wheel_angle : array_like, shape (N,)
            Steering-wheel angle [rad].
        curvature : array_like, shape (N,)
            Road curvature [1/m].
        lateral_error : array_like, shape (N,)
            Lateral error [m] (left positive).

        Returns
        -------
        VehicleStates
        """
        return self._run(wheel_angle, curvature, lateral_error, True)

    def filter(self, wheel_angle, curvature, lateral_error) -> VehicleStates:
        """Causal (filtered) states: each estimate uses the samples up to its own."""
        return self._run(wheel_angle, curvature, lateral_error, False)

    # ------------------------------------------------------------------ online
    def reset(self) -> None:
        """Forget the state: the next :meth:`update` starts a new run."""
        self._x = None
        self._P = None
        self._u_last = None

    def update(self, wheel_angle: float, curvature: float, lateral_error: float) -> np.ndarray:
        """Take one sample and return the filtered state estimate, shape (5,).

        The same filter as :meth:`filter`, one sample at a time (a
        controller's observer).  Non-finite values raise ``ValueError`` and
        change nothing.
        """
        u = np.array([wheel_angle, curvature], dtype=float)
        z = float(lateral_error)
        if not (np.all(np.isfinite(u)) and np.isfinite(z)):
            raise ValueError('the observer needs finite signals')
        if self._x is None:
            x = np.zeros(5)
            x[_MEASURED] = z
            P = self._P0.copy()
        else:
            x = self._Phi @ self._x + self._B @ self._u_last + self._B_next @ u
            P = self._Phi @ self._P @ self._Phi.T + self._Q
        gain = P[:, _MEASURED] / (P[_MEASURED, _MEASURED] + self._R)
        x = x + gain * (z - x[_MEASURED])
        P = P - np.outer(gain, P[_MEASURED, :])
        self._x, self._P, self._u_last = x, 0.5 * (P + P.T), u
        return x.copy()

    def near_angle(self, state) -> float:
        """Near-point angle [rad] of a state vector (:data:`OBSERVER_STATES`)."""
        return float(state[3] / self.vehicle.l_p + 2.0 * state[2])
