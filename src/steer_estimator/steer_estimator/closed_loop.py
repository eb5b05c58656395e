"""The closed-loop method: prediction-error identification of the driver alone.

Why another method.  The thesis's identification structure (Eq. 2-22)
re-simulates the steering column and the heading from the model's own
torque.  Every real driver adds remnant (control noise) to the torque; it
moves the wheel and the car, so in the thesis's structure it is model error
that the parameters absorb -- in closed loop, where the measured lateral
error is itself a response to the remnant, the estimates are biased (tens of
percent at a remnant of 10 % of the torque variance, see the package README).
This method (``FitSettings(method='closed-loop')``, the default) is the
maximum-likelihood route the thesis recommends in its conclusions:

1. **The driver alone** (:data:`steer_model.statespace.DRIVER_ONLY_INPUTS`):
   the wheel angle the driver feels is *measured*, so it is an input, not a
   simulated state; remnant acting on the column is no longer model error.
2. **Vehicle states from an observer.**  The near-point angle needs the
   heading error to the lane, which is not measured; a Kalman filter / RTS
   smoother on the single-track model (:mod:`steer_model.observer`), driven
   by the measured wheel angle and curvature and corrected by the measured
   lateral error, with the lateral force (wind) as a random-walk state,
   reconstructs it once per window.
3. **First-order hold** of the measured inputs (continuous signals): no
   inter-sample bias.
4. **Separable least squares.**  With ``G = K_r V_x + K_t`` and the Pade
   delay ``P(s) = (1 - tau_p s/2) / ((1 + tau_p s/2)(T_N s + 1))``, the
   driver's torque (Eq. A-1 to A-18) is exactly::

       T = G K_p P theta_far
           - (G K_c / V_x) [(T_L/T_I) P theta_near + (1 - T_L/T_I) P/(T_I s + 1) theta_near]
           - K_t theta_wheel / (T_N s + 1)

   -- *linear* in four coefficients, with filters that depend on T_I and
   tau_p only.  The driver's unknown initial state adds the free responses
   ``exp(-t/T_I)``, ``exp(-2t/tau_p)``, ``exp(-t/T_N)``; the last two have
   decayed after the first second (``burn_in``), which is left out of the
   criterion, so the nuisance regressors are ``exp(-t/T_I)`` and a constant
   (a torque-sensor offset, and the one direction the observer cannot
   resolve: a constant lateral force is indistinguishable from a constant
   heading offset).  The global search is
   therefore over two parameters, (T_I, tau_p): the genetic algorithm of
   :mod:`steer_estimator.ga` with the coefficients solved by least squares
   for every member (Golub & Pereyra's variable projection).
5. **Prediction error with a noise model.**  The remnant is coloured; a
   model ``T_measured = T(theta) + v``, ``v = 1 / A(q) e`` with ``A`` an AR
   polynomial of order ``noise_order`` (:class:`NoiseModel`), is fitted
   jointly: Levenberg-Marquardt on the whitened residual ``A(q)(T_measured
   - T(theta))`` for the parameters, the AR polynomial re-estimated from the
   residual between rounds (iterated generalized least squares; its fixed
   point is the joint prediction-error optimum).  White innovations that do
   not feed back into the inputs within a sample are what makes a
   closed-loop estimate consistent (Ljung, *System Identification*, 1999,
   section 13.4).  The remnant is smooth (its innovations are a few
   percent of it), so the AR order must not be low (16 by default: AR(4)
   leaves the innovations coloured, AR(16) inflates their standard errors
   by 1.02; AR(32), white to 1.005, made the gains' errors 1.5-2 times
   larger, see :class:`~steer_estimator.estimation.FitSettings`).

Uncertainty.  The standard errors are the prediction-error method's
asymptotic covariance ``s**2 (J^T J)^-1`` with ``J`` the Jacobian of the
whitened residual, the nuisance coefficients (initial state, offset, AR
polynomial) projected out (:mod:`steer_estimator.identifiability` does the
rest: rank, unresolved directions, combinations).  Where the innovations
are not white, they are inflated by ``sqrt`` of the innovations' integrated
autocorrelation time and the result says so (:func:`innovation_whiteness`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Optional, Tuple

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.signal
import scipy.stats
from steer_model.lpv import check_speed, interval_speeds, is_constant_speed
from steer_model.observer import ObserverSettings, VehicleObserver, VehicleStates
from steer_model.parameters import VehicleParameters, parameter_names
from steer_model.simulate import discretize, lsim
from steer_model.statespace import (SIMPLIFIED_NMS_REFERENCE, StateSpace, build_system,
                                    to_full_parameters)

from .ga import MemoizedCosts, run_ga
from .identifiability import residual_whiteness
from .lpv_regressors import LPV_REGRESSOR_NAMES, lpv_regressors
from .whitening import fir_from_rest, fir_valid

__all__ = [
    'REGRESSOR_NAMES',
    'NUISANCE_NAMES',
    'LPV_NUISANCE_NAMES',
    'NoiseModel',
    'innovation_whiteness',
    'DriverWindow',
    'regressor_system',
    'ClosedLoopOutcome',
    'fit_closed_loop',
    'closed_loop_response',
    'closed_loop_vaf',
    'tune_observer',
    'tuned_observer_settings',
    'MOMENT_EVIDENCE',
    'FORCE_RATE_GRID',
    'PoolScore',
    'score_at',
]

#: The four regressors whose coefficients carry the gains (module docstring).
REGRESSOR_NAMES = ('far', 'near', 'near_lag', 'wheel')
#: Nuisance regressors: free responses of the driver's states and an offset.
NUISANCE_NAMES = ('mode_T_I', 'offset')
#: At a changing speed (:mod:`steer_estimator.lpv_regressors`): the initial
#: state's mode and a near-point-angle offset (a steady crab in a side wind, which
#: the lateral error cannot tell from none) reach the torque through the gains
#: ``G_k / V_k``, so they come as ``1 / V`` and ``nu / V`` too.
LPV_NUISANCE_NAMES = ('mode_T_I', 'mode_T_I_v', 'offset', 'near_offset', 'near_offset_v')
_GRID = 2.0 ** -36       # see steer_estimator.lm: reproducible MINPACK runs


# ---------------------------------------------------------------------------- noise model

@dataclasses.dataclass(frozen=True)
class NoiseModel:
    """AR noise model ``v = e / A(q)``, ``A(q) = 1 + a_1 q^-1 + ... + a_n q^-n``.

    Attributes
    ----------
    coefficients : tuple of float
        ``a_1 .. a_n``; empty for white noise.
    innovation_variance : float
        Variance of ``e`` in the units of the residual squared.
    """

    coefficients: Tuple[float, ...] = ()
    innovation_variance: float = 0.0

    @property
    def order(self) -> int:
        """Order ``n`` of the AR polynomial."""
        return len(self.coefficients)

    @property
    def polynomial(self) -> np.ndarray:
        """``[1, a_1, ..., a_n]``."""
        return np.concatenate([[1.0], np.asarray(self.coefficients, dtype=float)])

    @classmethod
    def fit(cls, residual, order: int, floor_variance: float = 0.0) -> 'NoiseModel':
        """Fit by least squares (the covariance method), made minimum phase.

        The least-squares (covariance-method) estimate rather than
        Yule-Walker: the remnant is a very smooth signal (a low-pass at a
        fiftieth of the sample rate), whose autocorrelation matrix is so
        ill-conditioned that Yule-Walker's windowed estimate is biased and
        whitens poorly (measured: largest innovation autocorrelation 0.26 at
        any order, against 0.01 at order 32 by least squares).  Zeros of
        ``A`` outside the unit circle, if any, are reflected inside (the
        same spectrum, a stable inverse).

        Parameters
        ----------
        residual : array_like, shape (N,)
            Output error ``T_measured - T(theta)``.
        order : int
            AR order (0: white).
        floor_variance : float
            Variance of a white floor under the residual [its unit squared]:
            the AR polynomial is fitted as if white noise of this variance
            were added (a ridge ``N floor_variance`` on the normal
            equations).  It bounds the whitening filter's gain where the
            residual's spectrum vanishes (noise-free data, a remnant filtered
            to zero at the Nyquist frequency), which would otherwise weight
            the tiny interpolation errors of the model above everything else.
        """
        w = np.asarray(residual, dtype=float)
        if not np.all(np.isfinite(w)):
            # np.roots would raise LinAlgError('Array must not contain infs or NaNs')
            raise ValueError(f'the residual has {int(np.sum(~np.isfinite(w)))} non-finite '
                             f'sample(s) of {w.size}: no noise model can be fitted to it')
        w = w - w.mean()
        n = w.size
        if order < 1:
            return cls((), float(w @ w) / max(n, 1))
        if n <= 4 * order:
            raise ValueError(f'{n} samples are too few for an AR({order}) noise model')
        lagged = np.column_stack([w[order - i:n - i] for i in range(1, order + 1)])
        gram = lagged.T @ lagged + lagged.shape[0] * float(floor_variance) * np.eye(order)
        a = np.linalg.solve(gram, -(lagged.T @ w[order:]))
        roots = np.roots(np.concatenate([[1.0], a]))
        outside = np.abs(roots) >= 1.0
        if np.any(outside):
            roots[outside] = 1.0 / np.conj(roots[outside])
            a = np.real(np.poly(roots))[1:]
        innovations = w[order:] + lagged @ a
        return cls(tuple(float(v) for v in a), float(innovations @ innovations) / innovations.size)

    def whiten(self, x: np.ndarray) -> np.ndarray:
        """Apply ``A(q)`` along axis 0 and drop the first ``order`` samples."""
        x = np.asarray(x, dtype=float)
        if not self.coefficients:
            return x
        return fir_valid(self.polynomial, x, self.order)

    def to_json_dict(self) -> dict:
        """Plain-``dict`` form for JSON."""
        return {'kind': 'AR', 'order': self.order, 'coefficients': list(self.coefficients),
                'innovation_variance': self.innovation_variance}


def innovation_whiteness(innovations, lags: int = 20, fitted: int = 0,
                         alpha: float = 0.01) -> dict:
    """Whiteness of the innovations: Ljung-Box test and autocorrelation time.

    Parameters
    ----------
    innovations : array_like, shape (N,)
        Whitened residuals (one-step prediction errors).
    lags : int
        Number of autocorrelation lags tested.
    fitted : int
        Parameters of the noise model (subtracted from the test's degrees of
        freedom, at least one degree is kept).
    alpha : float
        Significance level of ``white``.

    Returns
    -------
    dict
        ``lags``, ``q_statistic`` (Ljung-Box Q), ``p_value``, ``white``
        (``p_value >= alpha``), ``max_abs_autocorrelation`` over lags 1 ..
        ``lags``, ``bound`` (``2 / sqrt(N)``, the usual 95 % band),
        ``correlation_samples``, ``effective_samples`` and ``std_inflation``
        (:func:`~steer_estimator.identifiability.residual_whiteness`).
    """
    e = np.asarray(innovations, dtype=float)
    e = e - e.mean()
    n = e.size
    lags = int(max(1, min(lags, n - 2)))
    energy = float(e @ e)
    result = residual_whiteness(e)
    if n < 4 or not energy > 0:
        result.update({'lags': lags, 'q_statistic': 0.0, 'p_value': 1.0, 'white': True,
                       'max_abs_autocorrelation': 0.0, 'bound': 2.0 / np.sqrt(max(n, 1))})
        return result
    rho = np.array([e[:n - k] @ e[k:] for k in range(1, lags + 1)]) / energy
    q = float(n * (n + 2) * np.sum(rho ** 2 / (n - np.arange(1, lags + 1))))
    dof = max(lags - int(fitted), 1)
    p_value = float(scipy.stats.chi2.sf(q, dof))
    result.update({'lags': lags, 'q_statistic': q, 'degrees_of_freedom': dof,
                   'p_value': p_value, 'white': bool(p_value >= alpha),
                   'max_abs_autocorrelation': float(np.max(np.abs(rho))),
                   'bound': float(2.0 / np.sqrt(n))})
    return result


# ---------------------------------------------------------------------------- regressors

def regressor_system(T_I, tau_p, vehicle: VehicleParameters) -> StateSpace:
    """Continuous filters of the four regressors for a batch of (T_I, tau_p).

    Inputs :data:`steer_model.statespace.DRIVER_ONLY_INPUTS` (curvature,
    near-point angle, wheel angle); outputs :data:`REGRESSOR_NAMES`:

    * ``far``: ``P(s) D_far rho`` (delay and neuromuscular lag of the
      far-point angle; states 0, 1),
    * ``near``: ``P(s) theta_near`` (states 2, 3),
    * ``near_lag``: ``P(s) / (T_I s + 1) theta_near`` (states 4 to 6),
    * ``wheel``: ``theta_wheel / (T_N s + 1)`` (state 7),

    with ``P(s) = (2 / (1 + tau_p s/2) - 1) / (T_N s + 1)``: a state ``q`` with
    ``q' = (2/tau_p)(u - q)`` and ``b' = (2 q - u - b) / T_N``.

    Parameters
    ----------
    T_I, tau_p : array_like, shape (P,)
        Lag time constant and processing delay [s].
    vehicle : VehicleParameters
        ``D_far`` [m] and ``T_N`` [s].
    """
    T_I = np.atleast_1d(np.asarray(T_I, dtype=float))
    tau_p = np.atleast_1d(np.asarray(tau_p, dtype=float))
    P = T_I.shape[0]
    T_N = vehicle.T_N
    A = np.zeros((P, 8, 8))
    B = np.zeros((P, 8, 3))
    delay = 2.0 / tau_p

    def pade_and_lag(q: int, source_state: Optional[int], source_input: Optional[int],
                     gain: float = 1.0):
        # q' = (2/tau)(u - q); b' = (2 q - u - b) / T_N, b = state q + 1
        b = q + 1
        A[:, q, q] = -delay
        A[:, b, q] = 2.0 / T_N
        A[:, b, b] = -1.0 / T_N
        if source_input is not None:
            B[:, q, source_input] = delay * gain
            B[:, b, source_input] = -gain / T_N
        else:
            A[:, q, source_state] = delay
            A[:, b, source_state] = -1.0 / T_N

    pade_and_lag(0, None, 0, vehicle.D_far)        # far point: D_far rho
    pade_and_lag(2, None, 1)                       # near point
    A[:, 4, 4] = -1.0 / T_I                        # x_1 = theta_near / (T_I s + 1)
    B[:, 4, 1] = 1.0 / T_I
    pade_and_lag(5, 4, None)                       # P(s) x_1
    A[:, 7, 7] = -1.0 / T_N                        # wheel angle through the NMS lag
    B[:, 7, 2] = 1.0 / T_N
    C = np.zeros((4, 8))
    C[0, 1] = C[1, 3] = C[2, 6] = C[3, 7] = 1.0
    return StateSpace(A, B, C, np.zeros((4, 3)), None,
                      ('q_far', 'b_far', 'q_near', 'b_near', 'x_1', 'q_lag', 'b_lag', 'b_wheel'),
                      ('curvature', 'near_angle', 'wheel_angle'), REGRESSOR_NAMES)


@dataclasses.dataclass
class _Coefficients:
    """Regressor coefficients of one parameter set, and its nonlinear part."""

    T_I: float
    tau_p: float
    beta: np.ndarray          # (4,) coefficients of REGRESSOR_NAMES (7 of LPV_REGRESSOR_NAMES)


class DriverWindow:
    """One window prepared for the closed-loop method.

    Parameters
    ----------
    curvature, near_angle, wheel_angle, torque : array_like, shape (N,)
        Driver inputs (the near-point angle from the observer) and the
        measured torque [1/m, rad, rad, N m].
    dt : float
        Sample time [s].
    model : {'full', 'simplified'}
    vehicle : VehicleParameters
    decimation : int
        Use every ``decimation``-th sample (the GA's coarser rate).
    nms_reference : dict, optional
        Simplified model: the fixed K_r, K_t.
    burn_in : float
        Seconds at the start left out of the criterion [s]: the fast free
        responses of the driver's initial state (``exp(-2t/tau_p)``,
        ``exp(-t/T_N)``) have decayed by then.
    speed : array_like, shape (N,), optional
        Measured speed [m/s].  A constant one is the vehicle's ``V_x``; one
        that changes makes the window frozen-speed LPV
        (:mod:`steer_estimator.lpv_regressors`): the regressors and the
        coefficients of :data:`LPV_REGRESSOR_NAMES`, the nuisance of
        :data:`LPV_NUISANCE_NAMES`, the combinations at the reference speed
        :attr:`reference_speed` (the window's mean), and ``K_r`` a parameter
        of the search (the full model).

    Notes
    -----
    Parameterization of the search (*identifiable* parameters, logarithms):
    full model ``log [G*K_p, G*K_c, K_t, T_I, T_L, tau_p]`` (and ``K_r`` when
    the speed changes; ``G = K_r V + K_t`` at the reference speed), simplified
    ``log [K_p, K_c, T_I, T_L, tau_p]`` (:attr:`search_names`).
    """

    def __init__(self, curvature, near_angle, wheel_angle, torque, dt: float,
                 model: str = 'full', vehicle: Optional[VehicleParameters] = None,
                 decimation: int = 1, nms_reference: Optional[dict] = None,
                 burn_in: float = 1.0, speed=None):
        vehicle = vehicle or VehicleParameters()
        self.model = model
        step = int(decimation)
        inputs = np.column_stack([curvature, near_angle, wheel_angle]).astype(float)
        self.inputs = np.ascontiguousarray(inputs[::step])
        self.torque = np.ascontiguousarray(np.asarray(torque, dtype=float)[::step])
        self.dt = float(dt) * step
        self._step = step
        self.n_samples = self.torque.size
        self.lpv = False
        self.speed = None
        if speed is not None:
            speed = check_speed(speed, inputs.shape[0])[::step]
            if is_constant_speed(speed):
                if speed[0] != vehicle.V_x:
                    vehicle = vehicle.replace(V_x=float(speed[0]))
            else:
                self.lpv = True
                self.speed = np.ascontiguousarray(speed)
                reference = float(np.mean(speed))
                vehicle = vehicle.replace(V_x=reference)
                middle = interval_speeds(speed)
                self._gain = np.ascontiguousarray(1.0 / middle)
                self._nu = np.ascontiguousarray(middle / reference - 1.0)
                self._sample_gain = 1.0 / speed
                self._sample_nu = speed / reference - 1.0
        self.vehicle = vehicle
        self.skip = int(round(burn_in / self.dt))
        if self.n_samples - self.skip < 10:
            raise ValueError(f'the window of {self.n_samples} samples is too short for the '
                             f'{burn_in:g} s burn-in')
        reference = dict(SIMPLIFIED_NMS_REFERENCE)
        if nms_reference:
            reference.update(nms_reference)
        self.reference = reference
        self.search_names = (('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L', 'tau_p') if model == 'full'
                             else ('K_p', 'K_c', 'T_I', 'T_L', 'tau_p'))
        if self.lpv and model == 'full':
            self.search_names = self.search_names + ('K_r',)
        self._time = np.arange(self.n_samples) * self.dt
        self._whitened = None
        self._last_member = None          # see _member
        self._last_evaluation = None      # see evaluate
        self._energy = float(self.torque[self.skip:] @ self.torque[self.skip:])
        if not self._energy > 0:
            raise ValueError('the measured torque is identically zero; the closed-loop method '
                             'identifies the driver from it')

    # ------------------------------------------------------------ coefficients
    @property
    def reference_speed(self) -> float:
        """Speed [m/s] of ``G = K_r V + K_t`` in the combinations (the window's mean when LPV)."""
        return float(self.vehicle.V_x)

    @property
    def regressor_names(self) -> tuple:
        """Names of the regressors (:data:`REGRESSOR_NAMES`, or the LPV ones)."""
        return LPV_REGRESSOR_NAMES if self.lpv else REGRESSOR_NAMES

    @property
    def nuisance_names(self) -> tuple:
        """Names of the nuisance regressors."""
        return LPV_NUISANCE_NAMES if self.lpv else NUISANCE_NAMES

    @property
    def _gain_reference(self) -> float:
        """Simplified model: ``G = K_r V_x + K_t`` of the fixed block."""
        return self.reference['K_r'] * self.vehicle.V_x + self.reference['K_t']

    def _share(self, K_r: float, K_t: float) -> float:
        """``lambda = K_r V_ref / (K_r V_ref + K_t)``: the internal model's share of ``G``."""
        internal = K_r * self.vehicle.V_x
        return internal / (internal + K_t)

    def coefficients(self, z: np.ndarray) -> _Coefficients:
        """Regressor coefficients of the log-parameters ``z`` (:attr:`search_names`)."""
        values = np.exp(z)
        V = self.vehicle.V_x
        if self.model == 'full':
            gkp, gkc, k_t, T_I, T_L, tau_p = values[:6]
            share = self._share(values[6], k_t) if self.lpv else 0.0
        else:
            k_p, k_c, T_I, T_L, tau_p = values
            G = self._gain_reference
            gkp, gkc, k_t = G * k_p, G * k_c, self.reference['K_t']
            share = self._share(self.reference['K_r'], k_t)
        ratio = T_L / T_I
        if not self.lpv:
            beta = np.array([gkp, -(gkc / V) * ratio, -(gkc / V) * (1.0 - ratio), -k_t])
        else:
            base = np.array([gkp, -gkc * ratio, -gkc * (1.0 - ratio)])
            beta = np.concatenate([base, [-k_t], share * base])
        return _Coefficients(float(T_I), float(tau_p), beta)

    def coefficient_jacobian(self, z: np.ndarray) -> np.ndarray:
        """Return ``d beta / d z`` through the coefficients only, shape (n_beta, len(z)).

        T_I and tau_p also move the filters; that part is not included here.
        """
        c = self.coefficients(z)
        b = c.beta
        names = self.search_names
        jac = np.zeros((b.size, len(names)))
        blocks = [(0, 1, 2)] + ([(4, 5, 6)] if self.lpv else [])
        share = None
        if self.lpv:
            values = np.exp(np.asarray(z, dtype=float))
            share = (self._share(values[6], values[2]) if self.model == 'full'
                     else self._share(self.reference['K_r'], self.reference['K_t']))
        for j, name in enumerate(names):
            for far, near, lag in blocks:
                ratio_term = -b[near]                       # G K_c T_L / T_I (/ V)
                if name in ('G*K_p', 'K_p'):
                    jac[far, j] = b[far]
                elif name in ('G*K_c', 'K_c'):
                    jac[near, j], jac[lag, j] = b[near], b[lag]
                elif name == 'T_L':
                    jac[near, j], jac[lag, j] = -ratio_term, ratio_term
                elif name == 'T_I':
                    jac[near, j], jac[lag, j] = ratio_term, -ratio_term
            if name == 'K_t':
                jac[3, j] = b[3]
                if self.lpv:      # d log(lambda) / d log(K_t) = -(1 - lambda)
                    jac[4:7, j] = -(1.0 - share) * b[4:7]
            elif name == 'K_r':   # d log(lambda) / d log(K_r) = 1 - lambda
                jac[4:7, j] = (1.0 - share) * b[4:7]
        return jac

    def physical(self, z: np.ndarray, K_r: Optional[float] = None) -> dict:
        """Return the model parameters of ``z``.

        Full model at a constant speed: ``K_r`` picks the point on the
        unidentifiable line (default the simplified model's reference); when
        the speed changes ``K_r`` is part of ``z``.
        """
        values = dict(zip(self.search_names, np.exp(np.asarray(z, dtype=float)).tolist()))
        if self.model == 'simplified':
            return {n: values[n] for n in parameter_names('simplified')}
        if 'K_r' in values:
            K_r = values['K_r']
        K_r = self.reference['K_r'] if K_r is None else float(K_r)
        G = K_r * self.vehicle.V_x + values['K_t']
        return {'K_p': values['G*K_p'] / G, 'K_c': values['G*K_c'] / G, 'T_I': values['T_I'],
                'T_L': values['T_L'], 'tau_p': values['tau_p'], 'K_r': K_r, 'K_t': values['K_t']}

    def search_vector(self, parameters: dict) -> np.ndarray:
        """Log-parameters ``z`` of model parameters (by name)."""
        if self.model == 'simplified':
            return np.log([parameters[n] for n in self.search_names])
        G = parameters['K_r'] * self.vehicle.V_x + parameters['K_t']
        values = [G * parameters['K_p'], G * parameters['K_c'], parameters['K_t'],
                  parameters['T_I'], parameters['T_L'], parameters['tau_p']]
        if self.lpv:
            values.append(parameters['K_r'])
        return np.log(values)

    # ------------------------------------------------------------ simulation
    def regressors(self, T_I, tau_p, noise: Optional['NoiseModel'] = None
                   ) -> Tuple[np.ndarray, np.ndarray]:
        """Regressors and nuisance regressors of a batch of (T_I, tau_p).

        Parameters
        ----------
        T_I, tau_p : array_like, shape (P,)
        noise : NoiseModel, optional
            Return the regressors *whitened* by it, ``A(q)`` applied from a
            zero past: the filters are linear and time invariant, so this is
            the same as filtering the whitened inputs, which costs nothing
            extra per member.  The nuisance regressors are returned as they
            are: ``A(q) exp(-t/T_I)`` and ``A(q) 1`` are proportional to them
            from sample ``order`` on, and their coefficients are free.

        Returns
        -------
        regressors : ndarray, shape (P, N, 4)
            :data:`REGRESSOR_NAMES`, from a zero state at the first sample.
        nuisance : ndarray, shape (P, N, 2)
            :data:`NUISANCE_NAMES`: ``exp(-t/T_I)``, 1.
        """
        T_I = np.atleast_1d(np.asarray(T_I, dtype=float))
        tau_p = np.atleast_1d(np.asarray(tau_p, dtype=float))
        t = self._time
        if self.lpv:
            # time-varying filters: A(q) is applied to their outputs (it does not
            # commute with them), from a zero past as for the inputs at constant speed
            with np.errstate(all='ignore'):
                system = discretize(regressor_system(T_I, tau_p, self.vehicle), self.dt, 'foh')
                y = lpv_regressors(system, self.inputs, self._gain, self._nu)
                if noise is not None and noise.coefficients:
                    self._whitened_inputs(noise)
                    y = fir_from_rest(noise.polynomial, y)
            mode = np.exp(-t[None, :] / T_I[:, None]) * self._sample_gain[None, :]
            nuisance = np.empty((T_I.size, self.n_samples, 5))
            nuisance[:, :, 0] = mode
            nuisance[:, :, 1] = mode * self._sample_nu[None, :]
            nuisance[:, :, 2] = 1.0
            nuisance[:, :, 3] = self._sample_gain[None, :]
            nuisance[:, :, 4] = (self._sample_gain * self._sample_nu)[None, :]
            return y, nuisance
        inputs = self.inputs if noise is None else self._whitened_inputs(noise)
        with np.errstate(all='ignore'):
            system = discretize(regressor_system(T_I, tau_p, self.vehicle), self.dt, 'foh')
            y = lsim(system, inputs)
        nuisance = np.empty((T_I.size, self.n_samples, 2))
        nuisance[:, :, 0] = np.exp(-t[None, :] / T_I[:, None])
        nuisance[:, :, 1] = 1.0
        return y, nuisance

    def _whitened_inputs(self, noise: 'NoiseModel') -> np.ndarray:
        if self._whitened is None or self._whitened[0] != noise.coefficients:
            polynomial = noise.polynomial
            self._whitened = (noise.coefficients,
                              np.ascontiguousarray(scipy.signal.lfilter(
                                  polynomial, [1.0], self.inputs, axis=0)),
                              scipy.signal.lfilter(polynomial, [1.0], self.torque))
        return self._whitened[1]

    def _design(self, regressors: np.ndarray, nuisance: np.ndarray, y: np.ndarray):
        """Least-squares design ``X`` and target of regressors (P, M, r), nuisance, torque (M,).

        Full model: every regressor's coefficient is free (at a changing speed
        seven: the constraint that the ``_v`` coefficients are ``lambda`` times
        their twins' is relaxed, which only lowers the concentrated cost).
        Simplified: the wheel coefficient is fixed (``-K_t`` of the reference
        block) and, at a changing speed, so is ``lambda``.
        """
        if self.model == 'full':
            return np.concatenate([regressors, nuisance], axis=2), y
        y = y[None, :] + self.reference['K_t'] * regressors[:, :, 3]
        base = regressors[:, :, :3]
        if self.lpv:
            share = self._share(self.reference['K_r'], self.reference['K_t'])
            base = base + share * regressors[:, :, 4:7]
        return np.concatenate([base, nuisance], axis=2), y

    def residual_count(self, order: int) -> int:
        """Return the number of innovations with an AR polynomial of ``order``."""
        return self.n_samples - max(order, self.skip)

    def _profile(self, members, noise: Optional['NoiseModel']):
        """Least squares over every coefficient for a batch of (T_I, tau_p).

        Returns the regressor matrices, targets (rows from the start of the
        criterion on) and the solutions.
        """
        members = np.atleast_2d(np.asarray(members, dtype=float))
        regressors, nuisance = self.regressors(members[:, 0], members[:, 1], noise)
        start = self.skip if noise is None else max(noise.order, self.skip)
        regressors, nuisance = regressors[:, start:], nuisance[:, start:]
        torque = self.torque if noise is None else self._whitened[2]
        X, y = self._design(regressors, nuisance, torque[start:])
        y = np.broadcast_to(y, X.shape[:2])
        with np.errstate(all='ignore'):
            transposed = X.transpose(0, 2, 1)
            gram = transposed @ X                                  # batched BLAS
            moment = (transposed @ y[:, :, None])[:, :, 0]
            scale = np.sqrt(np.maximum(np.einsum('pii->pi', gram), 1e-300))
            gram_s = gram / scale[:, :, None] / scale[:, None, :]
            gram_s += 1e-12 * np.eye(gram.shape[-1])
            moment_s = moment / scale
            solution = np.linalg.solve(gram_s, moment_s[..., None])[..., 0] / scale
        return X, y, solution

    def profile_costs(self, members, noise: Optional['NoiseModel'] = None) -> np.ndarray:
        """Concentrated cost of a batch of ``[T_I, tau_p]`` [s].

        Every coefficient is solved by least squares for every member (no
        sign constraint).  Without ``noise`` the cost is ``1 - VAF/100`` of
        the torque (output error); with it, the energy of the innovations
        over that of the whitened torque.  Used by the genetic algorithm.

        Parameters
        ----------
        members : array_like, shape (P, 2)
        noise : NoiseModel, optional
        """
        X, y, solution = self._profile(members, noise)
        with np.errstate(all='ignore'):
            residual = y - (X @ solution[:, :, None])[:, :, 0]
            cost = np.sum(residual * residual, axis=1) / np.sum(y[0] * y[0])
        cost[~np.isfinite(cost)] = 1e3
        return np.minimum(cost, 1e3)

    def joint_profile(self, members, order: int, floor_variance: float = 0.0,
                      iterations: int = 2):
        """Concentrated *joint* cost of a batch of ``[T_I, tau_p]``, each with its own noise model.

        For every member: the coefficients by least squares (output error),
        then ``iterations`` rounds of an AR(``order``) noise model fitted to
        its residual (:meth:`NoiseModel.fit`) and the coefficients again by
        least squares on the whitened data (iterated generalized least
        squares).  Unlike :meth:`profile_costs` with one noise model for the
        whole batch, each member is judged by the noise model of its own
        residual -- a noise model taken from one basin's residual favours that
        basin.

        Parameters
        ----------
        members : array_like, shape (P, 2)
        order : int
        floor_variance : float
            As :meth:`NoiseModel.fit`.
        iterations : int

        Returns
        -------
        costs : ndarray, shape (P,)
            Energy of each member's innovations (its own whitening) [N^2 m^2].
        coefficients : ndarray, shape (P, n_columns)
            The last least-squares coefficients (regressors, then nuisance).
        noise : list of NoiseModel
        """
        X, y, solution = self._profile(members, None)
        costs = np.full(len(X), np.inf)
        models = []
        for p in range(len(X)):
            regressors, target, beta = X[p], y[p], solution[p]
            noise = NoiseModel((), 1.0)
            innovations = None
            with np.errstate(all='ignore'):
                for _ in range(max(1, iterations)):
                    residual = target - regressors @ beta
                    if not (np.all(np.isfinite(beta)) and np.all(np.isfinite(residual))):
                        innovations = None       # a member outside the model's domain
                        break
                    noise = NoiseModel.fit(residual, order, floor_variance)
                    whitened, whitened_target = noise.whiten(regressors), noise.whiten(target)
                    beta = np.linalg.lstsq(whitened, whitened_target, rcond=None)[0]
                    innovations = whitened_target - whitened @ beta
            if innovations is not None and np.all(np.isfinite(innovations)):
                costs[p] = float(innovations @ innovations)
            solution[p] = beta
            models.append(noise)
        return costs, solution, models

    def search_vector_from_coefficients(self, T_I: float, tau_p: float, coefficients,
                                        floors: dict) -> np.ndarray:
        """Log-parameters ``z`` of least-squares coefficients at (T_I, tau_p).

        Coefficients of the wrong sign are replaced by the positive
        ``floors`` (by :attr:`search_names`), as :meth:`initial_coefficients`.
        """
        solution = np.asarray(coefficients, dtype=float)
        V = 1.0 if self.lpv else self.vehicle.V_x     # the LPV regressors carry the 1 / V
        gkp = solution[0]
        gkc = -(solution[1] + solution[2]) * V
        T_L = T_I * solution[1] / (solution[1] + solution[2]) if gkc != 0 else -1.0
        values = {'T_I': T_I, 'tau_p': tau_p, 'T_L': T_L}
        if self.model == 'full':
            values.update({'G*K_p': gkp, 'G*K_c': gkc, 'K_t': -solution[3]})
            if self.lpv:
                # lambda = K_r V / G: the _v coefficients over their twins', by least squares
                base, varying = solution[:3], solution[4:7]
                with np.errstate(all='ignore'):
                    share = float(base @ varying / (base @ base))
                    values['K_r'] = (share * values['K_t'] / ((1.0 - share) * self.vehicle.V_x)
                                     if 0.0 < share < 1.0 else -1.0)
        else:
            G = self._gain_reference
            values.update({'K_p': gkp / G, 'K_c': gkc / G})
        return np.log([values[n] if np.isfinite(values[n]) and values[n] > 0 else floors[n]
                       for n in self.search_names])

    def profile_residual(self, T_I: float, tau_p: float) -> np.ndarray:
        """Output error of the least-squares fit at (T_I, tau_p), from the burn-in on."""
        X, y, solution = self._profile([[T_I, tau_p]], None)
        return y[0] - X[0] @ solution[0]

    def initial_coefficients(self, T_I: float, tau_p: float, floors: dict) -> np.ndarray:
        """Log-parameters ``z`` from the least-squares coefficients at (T_I, tau_p).

        Coefficients of the wrong sign (a misspecified or noisy window) are
        replaced by the positive ``floors`` (by :attr:`search_names`) so
        that Levenberg-Marquardt can start.
        """
        regressors, nuisance = self.regressors([T_I], [tau_p])
        regressors, nuisance = regressors[:, self.skip:], nuisance[:, self.skip:]
        X, y = self._design(regressors, nuisance, self.torque[self.skip:].copy())
        X, y = X[0], np.broadcast_to(y, X.shape[:2])[0]
        solution = np.linalg.lstsq(X, y, rcond=None)[0]
        return self.search_vector_from_coefficients(T_I, tau_p, solution, floors)

    # ------------------------------------------------------------ residuals
    def evaluate(self, z: np.ndarray, ar=(), jacobian: bool = False,
                 step: float = 1e-6) -> '_Evaluation':
        """Innovations of the joint prediction-error problem, and their Jacobian.

        The unknowns are ``x = (z, a)``: the log-parameters
        (:attr:`search_names`) and the AR coefficients of the noise model.
        The nuisance coefficients (initial state, offset) are solved by least
        squares for every ``x`` (variable projection); the Jacobian is
        Kaufman's (the nuisance span projected out): analytic through the
        regressor coefficients and the AR coefficients, forward differences
        of the filters for T_I and tau_p.

        Parameters
        ----------
        z : ndarray
            Log-parameters.
        ar : array_like
            AR coefficients ``a_1 .. a_n`` (empty: white noise).
        jacobian : bool
            Also compute the Jacobian.
        step : float
            Forward-difference step in ``log T_I``, ``log tau_p``.

        Notes
        -----
        The last point's innovations are kept (the arrays are shared: do not
        modify them): Levenberg-Marquardt asks for the residual and then the
        Jacobian at the same point, and scipy's driver evaluates the start
        again.  A repeated point costs nothing, the Jacobian adds the two
        perturbed filters only.
        """
        a = np.asarray(ar, dtype=float).ravel()
        coefficients = self.coefficients(z)
        key = (np.asarray(z, dtype=float).tobytes(), a.tobytes())
        if self._last_evaluation is None or self._last_evaluation[0] != key:
            self._last_evaluation = (key, self._innovations(coefficients, a))
        value, internals = self._last_evaluation[1]
        if not jacobian or not value.valid:
            return value
        regressors, nuisance, whiten, basis = internals
        c, error, nuisance_w = value.nuisance, value.error, value.nuisance_whitened
        # the two members of the forward differences; the unperturbed one is the
        # residual's own (a batch of three before: the same numbers, the members of
        # a batch do not interact)
        factor = np.exp(step)
        T_I, tau_p = coefficients.T_I, coefficients.tau_p
        perturbed, perturbed_nuisance = self.regressors(np.array([T_I * factor, T_I]),
                                                        np.array([tau_p, tau_p * factor]))
        beta = coefficients.beta
        names = self.search_names
        jac_z = -(whiten(regressors) @ self.coefficient_jacobian(z))
        for k, name in enumerate(('T_I', 'tau_p')):
            d_output = ((perturbed[k] - regressors) @ beta
                        + (perturbed_nuisance[k] - nuisance) @ c) / step
            jac_z[:, names.index(name)] -= whiten(d_output)
        n = error.size
        order = a.size
        start = n - jac_z.shape[0]
        jac = np.empty((jac_z.shape[0], jac_z.shape[1] + order))
        jac[:, :jac_z.shape[1]] = jac_z
        if order:
            # column i - 1 is the error delayed by i samples, error[start - i:n - i]
            jac[:, jac_z.shape[1]:] = np.lib.stride_tricks.sliding_window_view(
                error[start - order:n - 1], order)[:, ::-1]
        if not np.all(np.isfinite(jac)):
            return _Evaluation(value.innovations, error, c, None, nuisance_w, False)
        if basis is None:
            basis = internals[3] = _orthonormal_basis(nuisance_w)
        jac -= basis @ (basis.T @ jac)
        return _Evaluation(value.innovations, error, c, jac, nuisance_w, True)

    def _member(self, T_I: float, tau_p: float) -> Tuple[np.ndarray, np.ndarray]:
        """Regressors and nuisance regressors of one (T_I, tau_p), shapes (N, 4), (N, 2).

        The last member is kept: Levenberg-Marquardt asks for the residual and
        then the Jacobian at the same point, and the fit's last steps for the
        torque there.
        """
        key = (float(T_I), float(tau_p))
        if self._last_member is None or self._last_member[0] != key:
            regressors, nuisance = self.regressors([T_I], [tau_p])
            self._last_member = (key, regressors[0], nuisance[0])
        return self._last_member[1], self._last_member[2]

    def _innovations(self, coefficients: _Coefficients, a: np.ndarray):
        """:meth:`evaluate` without the Jacobian, and what the Jacobian reuses."""
        order = a.size
        regressors, nuisance = self._member(coefficients.T_I, coefficients.tau_p)
        polynomial = np.concatenate([[1.0], a])
        start = max(order, self.skip)

        def whiten(x):
            # A(q) x from sample `start` on (start >= order: full overlaps only)
            if not order:
                return x[start:]
            return fir_valid(polynomial, x, start)

        with np.errstate(all='ignore'):
            base = self.torque - regressors @ coefficients.beta
            base_w = whiten(base)
            nuisance_w = whiten(nuisance)
        if not (np.all(np.isfinite(base_w)) and np.all(np.isfinite(nuisance_w))):
            return _Evaluation(None, None, None, None, None, False), None
        c = np.linalg.lstsq(nuisance_w, base_w, rcond=1e-10)[0]
        innovations = base_w - nuisance_w @ c
        error = base - nuisance @ c
        return (_Evaluation(innovations, error, c, None, nuisance_w, True),
                [regressors, nuisance, whiten, None])

    def output_error_nuisance(self, z: np.ndarray) -> np.ndarray:
        """Nuisance coefficients [N m] that best fit the plain torque at ``z``.

        Ordinary least squares on ``T_measured - T(z)`` from the burn-in on.
        The whitened criterion determines them poorly where the whitening
        filter suppresses them: the initial state's mode ``exp(-t/T_I)`` and
        the offset are smooth, and a slow remnant's AR polynomial is nearly
        zero at low frequencies (measured: a 76 N m mode with a 0.5 Hz
        remnant, the model's torque VAF 0 % instead of 80 %).  For the torque
        the fit reports (its VAF, :func:`steer_estimator.predict`) they come
        from here; the parameters and their covariance are unaffected (the
        nuisance is projected out of both).
        """
        coefficients = self.coefficients(z)
        regressors, nuisance = self._member(coefficients.T_I, coefficients.tau_p)
        residual = self.torque - regressors @ coefficients.beta
        return np.linalg.lstsq(nuisance[self.skip:], residual[self.skip:], rcond=None)[0]

    def simulate_torque(self, z: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Driver model's torque ``T(z) + nuisance @ c`` over the window [N m]."""
        coefficients = self.coefficients(z)
        regressors, nuisance = self._member(coefficients.T_I, coefficients.tau_p)
        return regressors @ coefficients.beta + nuisance @ c

    @property
    def scale(self) -> float:
        """``1 / sqrt(sum T_measured**2)``: the fixed scale of the residuals."""
        return 1.0 / np.sqrt(self._energy)

    def near_angle_perturbations(self, z: np.ndarray, ar, errors: np.ndarray) -> np.ndarray:
        """Return what errors in the near-point angle do to the criterion, shape (D, M).

        For each row of ``errors`` (D, N) [rad]: the change of the driver
        model's torque at ``z`` when the near-point angle is off by it (the
        near-point regressors of that input times their coefficients),
        whitened by ``A(q)`` (``ar``) and scaled like the innovations, with
        the nuisance span projected out (as :meth:`evaluate` does): the
        residual a fit sees from an observer error.
        """
        a = np.asarray(ar, dtype=float).ravel()
        coefficients = self.coefficients(z)
        errors = np.atleast_2d(np.asarray(errors, dtype=float))[:, ::self._step]
        draws = errors.shape[0]
        inputs = np.zeros((draws, self.n_samples, 3))
        inputs[:, :, 1] = errors[:, :self.n_samples]
        with np.errstate(all='ignore'):
            system = discretize(regressor_system([coefficients.T_I], [coefficients.tau_p],
                                                 self.vehicle), self.dt, 'foh')
            if self.lpv:
                regressors = np.stack([lpv_regressors(system, inputs[d], self._gain,
                                                      self._nu)[0] for d in range(draws)])
            else:
                regressors = lsim(system.select(np.zeros(draws, dtype=int)), inputs)
        torque = regressors @ coefficients.beta                     # (D, N)
        _, nuisance = self._member(coefficients.T_I, coefficients.tau_p)
        order = a.size
        start = max(order, self.skip)
        polynomial = np.concatenate([[1.0], a])

        def whiten(x):
            if not order:
                return x[start:]
            return fir_valid(polynomial, x, start)

        rows = whiten(torque.T)                                     # (M, D)
        basis = _orthonormal_basis(whiten(nuisance))
        rows = rows - basis @ (basis.T @ rows)
        return rows.T * self.scale


@dataclasses.dataclass
class _Evaluation:
    """What :meth:`DriverWindow.evaluate` returns (``None`` fields when not finite)."""

    innovations: Optional[np.ndarray]
    error: Optional[np.ndarray]
    nuisance: Optional[np.ndarray]
    jacobian: Optional[np.ndarray]
    nuisance_whitened: Optional[np.ndarray]
    valid: bool


def _orthonormal_basis(columns: np.ndarray, rtol: float = 1e-10) -> np.ndarray:
    """Orthonormal basis of the span of ``columns`` (rank-revealing).

    An SVD of the (few) columns' Gram matrix rather than a pivoted QR of the
    tall matrix: the columns are a handful, the rows thousands.
    """
    if columns.size == 0:
        return np.zeros((columns.shape[0], 0))
    norms = np.linalg.norm(columns, axis=0)
    keep = norms > 0
    if not np.any(keep):
        return np.zeros((columns.shape[0], 0))
    scaled = columns[:, keep] / norms[keep]
    values, vectors = np.linalg.eigh(scaled.T @ scaled)
    strong = values > rtol * values.max()
    return scaled @ (vectors[:, strong] / np.sqrt(values[strong]))


# ---------------------------------------------------------------------------- the fit

@dataclasses.dataclass
class ClosedLoopOutcome:
    """Everything :func:`fit_closed_loop` found (assembled into a ``FitResult``).

    Attributes
    ----------
    z : ndarray
        Log-parameters (:attr:`DriverWindow.search_names`).
    parameters : dict
        Model parameters by name.
    search_names : tuple of str
    noise : NoiseModel
    innovations : ndarray
        Normalized whitened residuals at the optimum.
    jacobian : ndarray, shape (M, n_model_parameters)
        Scaled Jacobian of the innovations w.r.t. the log of the model's
        parameters, nuisance (initial state, offset, AR polynomial)
        projected out.
    nuisance : ndarray (2,)
        Coefficients of :data:`NUISANCE_NAMES` [N m].
    torque_model : ndarray (N,)
        The driver model's torque over the window [N m] (its first
        ``burn_in`` seconds lack the fast free responses).
    skip : int
        Samples of the burn-in.
    states : VehicleStates
        Observer output.
    lm : scipy.optimize.OptimizeResult-like dict
        ``cost``, ``start_cost``, ``nfev``, ``njev``, ``status``, ``message``.
    ga : GAResult or None
    rounds : int
        Noise-model rounds (iterated generalized least squares).
    screening : list of dict or None
    basin : dict or None
        What the basin check did (:func:`_basin_check`); ``None`` when it
        did not run (a warm start, ``basin_check`` off, a white noise model).
    reference_speed : float
        Speed [m/s] of ``G`` in the combinations (:attr:`DriverWindow.reference_speed`).
    nuisance_names : tuple of str
        Names of ``nuisance`` (:data:`NUISANCE_NAMES` or :data:`LPV_NUISANCE_NAMES`).
    profile : dict or None
        The basin check's grid as a profile likelihood: ``members`` (P, 2)
        ``[T_I, tau_p]``, ``costs`` (P,) their concentrated joint costs,
        ``values`` the search quantities at each member (by
        :attr:`DriverWindow.search_names`, NaN where a coefficient has the
        wrong sign) and ``samples``, the innovations per cost; ``None`` when
        the check did not run.
    observer_log_covariance : ndarray or None
        The observer's part of the log-parameters' covariance (draws).
    observer_tuning : dict or None
        What :func:`tune_observer` chose (``FitSettings.observer_tuning``
        ``'likelihood'``); ``None`` when the observer was not tuned.
    """

    z: np.ndarray
    parameters: dict
    search_names: tuple
    noise: NoiseModel
    innovations: np.ndarray
    jacobian: np.ndarray
    nuisance: np.ndarray
    torque_model: np.ndarray
    states: VehicleStates
    lm: dict
    ga: object
    skip: int
    screening: Optional[list]
    basin: Optional[dict] = None
    profile: Optional[dict] = None
    reference_speed: Optional[float] = None
    nuisance_names: tuple = NUISANCE_NAMES
    observer_log_covariance: Optional[np.ndarray] = None
    observer_tuning: Optional[dict] = None


def _observer_covariance(window: DriverWindow, z, ar, jac_noise: np.ndarray,
                         jacobian: np.ndarray, errors: np.ndarray,
                         rtol: float) -> np.ndarray:
    """Covariance of the model's log-parameters from the observer's error draws.

    Each draw's residual (:meth:`DriverWindow.near_angle_perturbations`,
    the AR columns projected out as for the Jacobian) moves the fit by the
    least-squares step ``(J^T J)^+ J^T r`` (the Jacobian's pseudo-inverse
    truncated at ``rtol``, as the covariance); the draws' second moment is
    the observer's part of the parameters' covariance (errors-in-variables:
    the near-point angle is estimated, not measured).
    """
    rows = window.near_angle_perturbations(z, ar, errors)          # (D, M)
    if jac_noise.shape[1]:
        basis = _orthonormal_basis(jac_noise)
        rows = rows - (rows @ basis) @ basis.T
    U, s, Vt = np.linalg.svd(jacobian, full_matrices=False)
    keep = s > rtol * (s[0] if s.size else 1.0)
    shifts = ((rows @ U[:, keep]) / s[keep]) @ Vt[keep]             # (D, n)
    return shifts.T @ shifts / max(len(shifts), 1)


def _model_jacobian(window: DriverWindow, z: np.ndarray, parameters: dict,
                    jac_z: np.ndarray) -> np.ndarray:
    """Chain rule from the search log-parameters to the model's log-parameters."""
    if window.model == 'simplified':
        return jac_z
    names = parameter_names('full')
    V = window.vehicle.V_x
    G = parameters['K_r'] * V + parameters['K_t']
    transform = np.zeros((len(window.search_names), 7))     # d z_i / d log theta_j
    if 'K_r' in window.search_names:
        transform[window.search_names.index('K_r'), names.index('K_r')] = 1.0
    transform[0, names.index('K_p')] = 1.0
    transform[1, names.index('K_c')] = 1.0
    transform[2, names.index('K_t')] = 1.0
    transform[3, names.index('T_I')] = 1.0
    transform[4, names.index('T_L')] = 1.0
    transform[5, names.index('tau_p')] = 1.0
    for row in (0, 1):
        transform[row, names.index('K_r')] = parameters['K_r'] * V / G
        transform[row, names.index('K_t')] = parameters['K_t'] / G
    return jac_z @ transform


def _lm(window: DriverWindow, z0: np.ndarray, ar0, joint: bool, max_nfev, gtol, ftol, xtol,
        step, floor_variance: float = 0.0, compress: bool = True
        ) -> Tuple[np.ndarray, np.ndarray, dict]:
    """Levenberg-Marquardt (MINPACK) on the scaled innovations.

    ``joint``: the unknowns are the log-parameters and the AR coefficients
    (the prediction-error optimum of both), with the white noise floor
    ``floor_variance`` [N^2 m^2] as the extra term ``M floor_variance
    |a|^2`` of the criterion (what a white floor under the remnant adds to
    the innovations' energy); otherwise the log-parameters with the AR
    polynomial ``ar0`` fixed.  The unknowns are rounded to a ``2**-36`` grid
    before each evaluation (see :mod:`steer_estimator.lm`: reproducible
    across processes).  ``compress``: see :func:`minpack_lm`.
    """
    n = len(z0)
    ar0 = np.asarray(ar0, dtype=float)
    scale = window.scale
    count = window.residual_count(ar0.size)
    penalty = np.sqrt(1e3 / count)
    ridge = np.sqrt(count * floor_variance) * scale if joint else 0.0

    def on_grid(x):
        return np.round(np.asarray(x, dtype=float) / _GRID) * _GRID

    def split(x):
        x = on_grid(x)
        return (x[:n], x[n:]) if joint else (x, ar0)

    counts = {'jac': 0}

    def with_ridge(innovations, ar):
        return np.concatenate([innovations, ridge * ar]) if joint else innovations

    def fun(x):
        z, ar = split(x)
        if not _sane(z):
            return with_ridge(np.full(count, penalty), ar)
        evaluation = window.evaluate(z, ar)
        if not evaluation.valid:
            return with_ridge(np.full(count, penalty), ar)
        return with_ridge(evaluation.innovations * scale, ar)

    def jac(x):
        counts['jac'] += 1
        z, ar = split(x)
        evaluation = window.evaluate(z, ar, jacobian=True, step=step) if _sane(z) else None
        columns = n + (ar.size if joint else 0)
        if evaluation is None or evaluation.jacobian is None:
            matrix = np.zeros((count, columns))
        else:
            matrix = evaluation.jacobian[:, :columns] * scale
        if joint:
            rows = np.zeros((ar.size, columns))
            rows[:, n:] = ridge * np.eye(ar.size)
            matrix = np.concatenate([matrix, rows])
        return matrix

    x0 = on_grid(np.concatenate([z0, ar0]) if joint else z0)
    r0 = fun(x0)
    start_cost = float(r0 @ r0)
    with np.errstate(all='ignore'):
        solution, nfev, status, message = minpack_lm(fun, jac, x0, gtol, ftol, xtol,
                                                     max_nfev, compress)
    x = on_grid(solution)
    r = fun(x)
    cost = float(r @ r)
    if not np.isfinite(cost) or cost > start_cost:
        x, cost = x0, start_cost
    z, ar = split(x)
    return z, ar, {'cost': cost, 'start_cost': start_cost,
                   'function_evaluations': nfev,
                   'jacobian_evaluations': counts['jac'], 'status': status,
                   'message': message, 'valid': bool(np.isfinite(cost))}


#: MINPACK's ``info`` -> :func:`scipy.optimize.least_squares`' ``status`` and message (what
#: :func:`_lm` reported when it called ``least_squares(method='lm')``, which maps them so);
#: 6-8 (a tolerance too small for the machine) are reported as the tolerance reached.
_MINPACK_STATUS = {0: -1, 1: 2, 2: 3, 3: 4, 4: 1, 5: 0, 6: 2, 7: 3, 8: 1}
_STATUS_MESSAGES = {
    -1: 'Improper input parameters status returned from `leastsq`',
    0: 'The maximum number of function evaluations is exceeded.',
    1: '`gtol` termination condition is satisfied.',
    2: '`ftol` termination condition is satisfied.',
    3: '`xtol` termination condition is satisfied.',
    4: 'Both `ftol` and `xtol` termination conditions are satisfied.',
}


def compress_least_squares(jacobian: np.ndarray, residual: np.ndarray) -> np.ndarray:
    """Return a ``(k + 1, k)`` Jacobian that MINPACK sees as ``jacobian`` (m, k) at ``residual``.

    MINPACK's ``lmder`` uses the Jacobian ``J`` and the residual ``f`` at a
    point only through the pivoted QR of ``J`` (its ``R``, the column
    norms) and through ``Q^T f`` and ``|f|``; at a trial point only through
    ``|f|``.  So it takes the same steps on ``f' = |f| e_(k+1)`` (what
    :func:`minpack_lm` returns as the residual) with ``J' = Q' R`` (this),
    ``J = Q R`` and ``Q'`` (k + 1, k) with orthonormal columns and last row
    ``w = Q^T f / |f|``: then ``J'^T J' = J^T J`` and ``Q'^T f' = Q^T f``.
    ``Q' = [I - w w^T / (1 + q); w^T]`` with ``q = |f - Q Q^T f| / |f|``
    (the share of ``f`` outside the columns' span, computed as such, so that
    ``Q'`` is orthonormal to rounding also when ``|w|`` is near 1).
    """
    k = jacobian.shape[1]
    (factor, tau), _ = scipy.linalg.qr(jacobian, mode='raw', check_finite=False)
    R = np.triu(factor[:k])
    rotated, _, info = scipy.linalg.lapack.dormqr('L', 'T', factor, tau,
                                                  np.asarray(residual, dtype=float)[:, None],
                                                  max(1, 64 * k))
    if info != 0:
        raise np.linalg.LinAlgError(f'dormqr returned info {info}')
    inside, outside = rotated[:k, 0], rotated[k:, 0]
    norm = float(np.sqrt(inside @ inside + outside @ outside))
    if not norm > 0.0:
        return np.vstack([R, np.zeros((1, k))])
    w = inside / norm
    q = float(np.sqrt(outside @ outside)) / norm
    wR = w @ R
    return np.vstack([R - np.outer(w / (1.0 + q), wR), wR[None, :]])


def minpack_lm(fun, jac, x0: np.ndarray, gtol: float, ftol: float, xtol: float,
               max_nfev: Optional[int], compress: bool = True) -> Tuple[np.ndarray, int, int, str]:
    """Run MINPACK's Levenberg-Marquardt (``lmder``) as ``least_squares(method='lm')`` does.

    The same routine with the same tolerances, ``factor`` 100 and scaling
    by the Jacobian's column norms, through :func:`scipy.optimize.leastsq`,
    which unlike ``least_squares`` does not evaluate the Jacobian once more
    at the solution for a result nobody here reads (when MINPACK stops on
    ``ftol``, its last point was not differentiated: one Jacobian of the
    five of the bench's global fit).  ``compress``: MINPACK sees ``k + 1``
    rows instead of the ``m`` residuals (:func:`compress_least_squares`; the
    same steps to rounding, ``test_fast_paths.py``): its unblocked QR of the
    tall Jacobian took about 4 ms per Jacobian (m = 5,916, k = 23; MINPACK
    was 17 of a warm refit's 100 ms), LAPACK's QR and one reflection of the
    residual take 1.5 ms.

    Returns
    -------
    x : ndarray
    nfev : int
        Residual evaluations by MINPACK.
    status : int
        ``least_squares``' status (:data:`_MINPACK_STATUS`).
    message : str
    """
    n = x0.size
    maxfev = 100 * n if max_nfev is None else int(max_nfev)
    if compress and np.size(fun(x0)) <= n + 1:        # (nothing to compress)
        compress = False
    if not compress:
        x, _, info, _, ier = scipy.optimize.leastsq(fun, x0, Dfun=jac, full_output=True,
                                                    ftol=ftol, xtol=xtol, gtol=gtol,
                                                    maxfev=maxfev)
    else:
        last = {}

        def reduced_fun(x):
            f = fun(x)
            out = np.zeros(n + 1)
            out[n] = np.sqrt(f @ f)
            return out

        def reduced_jac(x):
            key = np.asarray(x, dtype=float).tobytes()
            if last.get('key') != key:      # (leastsq checks the shape at x0 first)
                last['key'], last['value'] = key, compress_least_squares(jac(x), fun(x))
            return last['value']

        x, _, info, _, ier = scipy.optimize.leastsq(reduced_fun, x0, Dfun=reduced_jac,
                                                    full_output=True, ftol=ftol, xtol=xtol,
                                                    gtol=gtol, maxfev=maxfev)
    status = _MINPACK_STATUS.get(int(ier), -1)
    return np.asarray(x, dtype=float), int(info['nfev']), status, _STATUS_MESSAGES[status]


def _stage(progress, index: int, stages: int):
    """Report GA stage ``index`` of ``stages`` as generations of one long run."""
    if progress is None:
        return None

    def report(generation, generations, best_cost):
        progress(index * generations + generation, stages * generations, best_cost)
    return report


def _sane(z: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(z)) and np.all(np.abs(z) < np.log(1e6)))


#: Basin check (:func:`_basin_check`): the delays of the grid [s] and the
#: number of T_I values (log-spaced over the bounds) and of joint refinements.
BASIN_TAU_P = (0.003, 0.01, 0.02, 0.04, 0.07, 0.1)
BASIN_T_I_POINTS = 7
BASIN_REFINEMENTS = 3
#: Largest number of residual evaluations of one refinement of the basin check.
BASIN_MAX_NFEV = 60


def _basin_check(window: DriverWindow, z: np.ndarray, ar: np.ndarray, info: dict, bounds: dict,
                 floors: dict, floor_variance: float, order: int, max_nfev: Optional[int],
                 lm_options: dict, min_distance: float = 0.5):
    """Look for a lower joint optimum in another (T_I, tau_p) basin; keep the lowest.

    Why.  The delay tau_p and the gains trade along a direction the data
    determine weakly, and the joint criterion (parameters and noise model)
    often has a second basin at tau_p -> 0 with lower gains.  The GA's
    noise model is the one of its first, output-error stage's residual; a
    noise model taken from one basin's residual favours that basin, and the
    iterated fit stays where it started.  Measured with a remnant low-passed
    at 0.5 Hz (20 % of the torque variance): the fit ended at tau_p -> 0 with
    the gains 35-65 % low in 10 drives of 10, while the joint criterion was
    lower near the truth in all 10.  Here every member of a grid of
    (T_I, tau_p) over the bounds is judged by the noise model of its own
    residual (:meth:`DriverWindow.joint_profile`); the best members at least
    ``min_distance`` from the fit in ``(log T_I, log tau_p)`` are refined
    jointly like the fit (at most :data:`BASIN_MAX_NFEV` evaluations each),
    and a refinement replaces the fit only when its joint criterion is lower
    -- the check can only lower the cost.

    Returns
    -------
    z, ar, info
        The lowest joint optimum (the fit's own when no refinement beats it).
    basin : dict
        ``members``, ``refined`` (their ``[T_I, tau_p]`` starts and costs),
        ``replaced`` (bool) and ``fit_cost``.
    profile : dict
        The grid as a profile likelihood (:attr:`ClosedLoopOutcome.profile`).
    """
    lower_T_I, upper_T_I = bounds['T_I']
    lower_tau, upper_tau = bounds['tau_p']
    T_I_grid = np.geomspace(max(lower_T_I, 0.05), upper_T_I, BASIN_T_I_POINTS)
    here = np.array([np.exp(z[window.search_names.index(n)]) for n in ('T_I', 'tau_p')])
    T_I_grid = np.append(T_I_grid, here[0])
    taus = [t for t in BASIN_TAU_P if lower_tau <= t <= upper_tau] or [upper_tau]
    # member 0: the fit's own (T_I, tau_p), judged the same way as the grid
    members = np.array([here] + [[a, b] for a in T_I_grid for b in taus])
    costs, coefficients, noises = window.joint_profile(members, order, floor_variance)
    # the fit's own basin is refined already: only members away from it that the
    # concentrated joint criterion puts below the fit's own point
    away = np.linalg.norm(np.log(members) - np.log(here), axis=1) >= min_distance
    ranked = [int(k) for k in np.argsort(costs) if np.isfinite(costs[k]) and away[k]
              and costs[k] < costs[0]]
    best = (info['cost'], z, ar, info)
    refined = []
    budget = BASIN_MAX_NFEV if max_nfev is None else min(BASIN_MAX_NFEV, max_nfev)
    for k in ranked[:BASIN_REFINEMENTS]:
        T_I, tau_p = members[k]
        z_start = window.search_vector_from_coefficients(T_I, tau_p, coefficients[k], floors)
        z_k, ar_k, info_k = _lm(window, z_start, noises[k].coefficients, True, budget,
                                floor_variance=floor_variance, **lm_options)
        refined.append({'start': [float(T_I), float(tau_p)], 'cost': info_k['cost']})
        if _sane(z_k) and info_k['cost'] < best[0]:
            best = (info_k['cost'], z_k, ar_k, info_k)
    basin = {'members': int(len(members)), 'refined': refined,
             'replaced': best[1] is not z, 'fit_cost': float(info['cost'])}
    unknown = {n: np.nan for n in window.search_names}
    with np.errstate(invalid='ignore', divide='ignore'):
        values = np.exp([window.search_vector_from_coefficients(T_I, tau_p, c, unknown)
                         for (T_I, tau_p), c in zip(members, coefficients)])
    profile = {'members': members, 'costs': costs,
               'values': dict(zip(window.search_names, values.T)),
               'samples': window.n_samples - window.skip - order}   # as joint_profile's
    return best[1], best[2], best[3], basin, profile


#: Candidates of :func:`tune_observer` [N/sqrt(s)]: half-decades from 30 to 10 kN/sqrt(s)
#: (the observer's default, 10 kN/sqrt(s), is the last).
FORCE_RATE_GRID = (30.0, 100.0, 300.0, 1000.0, 3000.0, 10000.0)
#: Smallest lateral-error noise [m] :func:`tune_observer` assumes from a measured floor.
#: 0.1 mm: on noise-free drives without remnant (the torque all model) 1 mm let the
#: filter lag the gusts (a 200 N/sqrt(s) prior) and moved the gains by 4-8 %; 0.1 mm
#: keeps them within 0.3 % (test_speed_and_sensors.py).
MIN_LATERAL_ERROR_STD = 1e-4
#: The vehicle sensors' smallest noise :func:`tune_observer` assumes from a measured
#: floor, as a share of the observer's default (the lateral error's is 1 % of 1 cm too).
MIN_NOISE_SHARE = 0.01
#: :func:`tune_observer` rounds the chosen rate and the measured noise to this step in
#: ``log10`` (a fortieth of a decade, 6 %): the fit does not notice, and the windows of
#: a drive then share the observer's cached models and covariances.
TUNING_LOG10_STEP = 0.025


def _quantized(value: float) -> float:
    return float(10.0 ** (round(np.log10(value) / TUNING_LOG10_STEP) * TUNING_LOG10_STEP))


def tune_observer(vehicle: VehicleParameters, dt: float, base: ObserverSettings,
                  wheel_angle, curvature, lateral_error, speed=None,
                  sensors: Optional[dict] = None, skip: int = 0,
                  grid=FORCE_RATE_GRID, measured_noise: bool = True
                  ) -> Tuple[ObserverSettings, dict]:
    """Choose the observer's ``lateral_force_rate_std`` by its innovation likelihood.

    With ``measured_noise`` the lateral error's noise (and each vehicle
    sensor's in ``sensors``) is first taken as its measured white floor
    (:func:`steer_estimator.input_noise.white_floor`, at least
    :data:`MIN_LATERAL_ERROR_STD`, a sensor's at least :data:`MIN_NOISE_SHARE`
    of its default) where that is below ``base``'s.
    Empirical Bayes (issue 18): the Kalman filter's log-likelihood of the
    window's measurements (:meth:`VehicleObserver.log_likelihood`) on ``grid``,
    refined by the vertex of the parabola through the best point and its
    neighbours in ``log`` rate (clipped to the grid).  Why: the smoother's
    near-point angle is the minimum-mean-square-error estimate only under its
    own prior; a prior that allows far faster side-force changes than the
    window holds explains the lateral error's sensor noise as force and
    passes it into the near-point angle, where it is independent of the
    driver's torque (errors in variables: the gains come out low).

    The rate and the measured noise are rounded to :data:`TUNING_LOG10_STEP`
    in ``log10``.  At a constant speed each candidate costs a few ms (the
    filter's covariance recursion stops at its steady state,
    :meth:`VehicleObserver.log_likelihood`).

    Returns
    -------
    (ObserverSettings, dict)
        ``base`` with the chosen rate, and ``{'lateral_force_rate_std': rate,
        'lateral_error_std': the lateral error's noise used, (each sensor's)
        'yaw_rate_std': ..., 'grid': [...], 'log_likelihood': [...]}``.
    """
    rates = np.asarray(grid, dtype=float)
    if measured_noise:
        # each measurement's white floor where it is below the assumed noise (noise-free
        # data: a prior that tracks the gusts is what the likelihood then asks for)
        from .input_noise import white_floor
        changes = {}
        for name, values in (('lateral_error', lateral_error),) + tuple(
                (n, v) for n, v in (sensors or {}).items() if v is not None):
            assumed = getattr(base, f'{name}_std')
            smallest = MIN_LATERAL_ERROR_STD if name == 'lateral_error' \
                else MIN_NOISE_SHARE * getattr(ObserverSettings, f'{name}_std')
            measured = _quantized(max(white_floor(values, dt), smallest))
            changes[f'{name}_std'] = float(min(assumed, measured))
        base = dataclasses.replace(base, **changes)
    values = np.array([
        VehicleObserver(vehicle, dt, dataclasses.replace(base, lateral_force_rate_std=float(r)))
        .log_likelihood(wheel_angle, curvature, lateral_error, speed, skip=skip,
                        **(sensors or {}))
        for r in rates])
    best = int(np.nanargmax(values))
    log_rate = float(np.log(rates[best]))
    if 0 < best < rates.size - 1:
        x = np.log(rates[best - 1:best + 2])
        y = values[best - 1:best + 2]
        # the parabola's vertex through the three points (a maximum: y[1] is the largest)
        numerator = (x[1] - x[0]) ** 2 * (y[1] - y[2]) - (x[1] - x[2]) ** 2 * (y[1] - y[0])
        denominator = (x[1] - x[0]) * (y[1] - y[2]) - (x[1] - x[2]) * (y[1] - y[0])
        if denominator != 0 and np.isfinite(numerator / denominator):
            log_rate = float(np.clip(x[1] - 0.5 * numerator / denominator, x[0], x[2]))
    rate = _quantized(float(np.exp(log_rate)))
    noise = {f'{name}_std': getattr(base, f'{name}_std') for name in _measured_names(sensors)}
    return (dataclasses.replace(base, lateral_force_rate_std=rate),
            dict({'lateral_force_rate_std': rate}, **noise, grid=rates.tolist(),
                 log_likelihood=values.tolist()))


#: ``observer_tuning='likelihood'`` without a yaw sensor: the log-likelihood gain
#: [log-units] that a yaw-moment state (``ObserverSettings.yaw_moment_std``, with the
#: tuned rate) must bring over the tuned five-state model for the window to be judged
#: to hold a yaw moment the lateral error alone cannot place; the untuned observer is
#: then kept.  Measured (bench/README.md, "Observer tuning with a yaw moment it cannot
#: see"): 1.2 kN gusts 0.3 m ahead of the centre of gravity give +18 to +34 on the
#: compact car with realistic sensor noise (64 drives), the same gusts at the centre of
#: gravity -16 to +27 there (6 of 32 above 10, fitted as untuned: harmless) and -82 to
#: -26 on the thesis car (40 drives); noise-free drives +260 to +330 even at the centre
#: of gravity (any misfit of the gusts' shape), where the tuning changes nothing.
MOMENT_EVIDENCE = 10.0


def _measured_names(sensors: Optional[dict]) -> Tuple[str, ...]:
    """Return the observer's measurements: the lateral error and each sensor given."""
    return ('lateral_error',) + tuple(n for n, v in (sensors or {}).items() if v is not None)


def _reused_tuning(base: ObserverSettings, previous: Optional[dict],
                   sensors: Optional[dict]) -> Optional[ObserverSettings]:
    """Return ``base`` with the noise levels of a tuning record, or ``None``.

    ``None`` when there is no record or it was made for other measurements
    (its ``*_std`` entries name the lateral error and each fused sensor).
    """
    if not isinstance(previous, dict) or 'lateral_force_rate_std' not in previous:
        return None
    names = _measured_names(sensors)
    measured = {k for k in previous
                if k.endswith('_std') and k != 'lateral_force_rate_std'
                and not k.startswith('tuned_')}
    if measured != {f'{n}_std' for n in names}:
        return None
    if previous.get('selected') == 'prior':
        return base
    changes = {k: float(previous[k]) for k in measured | {'lateral_force_rate_std'}}
    return dataclasses.replace(base, **changes)


def _sees_yaw_moment(base: ObserverSettings, sensors: Optional[dict]) -> bool:
    return base.models_yaw_moment(_measured_names(sensors))


def tuned_observer_settings(settings, dt: float, wheel_angle, curvature, lateral_error,
                            speed=None, sensors: Optional[dict] = None,
                            previous: Optional[dict] = None
                            ) -> Tuple[ObserverSettings, Optional[dict]]:
    """Return the observer settings of a window, and what tuning chose (or ``None``).

    ``settings.observer`` (its defaults when ``None``), with the side-force
    rate chosen on this window by :func:`tune_observer` when
    ``settings.observer_tuning`` is ``'likelihood'`` (the burn-in left out of
    the likelihood): the one place the fit, its prediction and the score test
    take their observer from, so that the same window gets the same one.

    Where the observer's model has no yaw-moment state (no yaw rate or
    heading fused, ``yaw_moment_model='auto'``), the rate is tuned with one
    too (``yaw_moment_std`` of the settings): a model selection.  If the
    moment state raises the best log-likelihood by more than
    :data:`MOMENT_EVIDENCE`, the window holds a yaw moment the lateral error
    alone cannot place (side wind ahead of the centre of gravity); the tuned
    slow side force would then carry its effect into the near-point angle,
    while the untuned fast one absorbs part of it, so the untuned observer
    is kept.  Neither tuned model places the moment well: with a yaw-moment
    state the likelihood prefers a side force of about 30 N/sqrt(s) and a
    near-point angle that is further off (bench/README.md).

    ``previous`` (a warm refit: the record of the fit it starts from) is
    taken as it is when it was made for the same measurements: the window of
    a warm refit is its predecessor's moved on by a hop, and choosing again
    would cost a warm refit at a changing speed about twice its fit (no
    steady-state shortcut; bench/bench_lpv.py).

    Returns
    -------
    (ObserverSettings, dict or None)
        The settings, and :func:`tune_observer`'s record of the choice
        (``None`` when not tuned).  Without a yaw sensor the record also has
        ``yaw_moment_evidence`` (the gain [log-units]),
        ``moment_log_likelihood`` (on the same grid) and ``selected``:
        ``'tuned'``, or ``'prior'`` with the untuned ``lateral_force_rate_std``
        and ``lateral_error_std`` (the five-state candidate's as
        ``tuned_lateral_force_rate_std``, ``tuned_lateral_error_std``).  A
        record taken from ``previous`` has ``reused: True``.
    """
    base = settings.observer or ObserverSettings()
    if getattr(settings, 'observer_tuning', 'none') != 'likelihood':
        return base, None
    reused = _reused_tuning(base, previous, sensors)
    if reused is not None:
        return reused, dict(previous, reused=True)
    skip = int(round(settings.burn_in / dt))
    arguments = (wheel_angle, curvature, lateral_error, speed, sensors, skip)
    chosen, info = tune_observer(settings.vehicle, dt, base, *arguments)
    if base.yaw_moment_model != 'auto' or _sees_yaw_moment(base, sensors):
        return chosen, info
    _, moment = tune_observer(settings.vehicle, dt,
                              dataclasses.replace(base, yaw_moment_model='always'), *arguments)
    evidence = float(np.nanmax(moment['log_likelihood']) - np.nanmax(info['log_likelihood']))
    info = dict(info, yaw_moment_evidence=evidence,
                moment_log_likelihood=moment['log_likelihood'],
                selected='prior' if evidence > MOMENT_EVIDENCE else 'tuned')
    if info['selected'] == 'prior':
        return base, dict(info, lateral_force_rate_std=base.lateral_force_rate_std,
                          lateral_error_std=base.lateral_error_std,
                          tuned_lateral_force_rate_std=info['lateral_force_rate_std'],
                          tuned_lateral_error_std=info['lateral_error_std'])
    return chosen, info


def fit_closed_loop(curvature, lateral_error, wheel_angle, torque, dt: float, settings,
                    initial: Optional[dict] = None, initial_noise: Optional[NoiseModel] = None,
                    progress: Optional[Callable[[int, int, float], None]] = None,
                    states: Optional[VehicleStates] = None,
                    hint: Optional[dict] = None, speed=None,
                    sensors: Optional[dict] = None,
                    previous_observer: Optional[tuple] = None,
                    previous_tuning: Optional[dict] = None) -> ClosedLoopOutcome:
    """Fit the driver alone by prediction error (see the module docstring).

    Parameters
    ----------
    curvature, lateral_error, wheel_angle, torque : array_like, shape (N,)
        Measured signals [1/m, m, rad, N m], uniformly sampled at ``dt``.
    dt : float
        Sample time [s].
    settings : FitSettings
        ``model``, bounds, GA and LM settings, ``noise_order``,
        ``noise_floor``, ``burn_in``, ``observer``.
    initial : dict, optional
        Model parameters to start Levenberg-Marquardt from (a warm start:
        no GA); ``None``: GA over (T_I, tau_p), then LM.
    initial_noise : NoiseModel, optional
        Warm start: the noise model to start from (e.g. the previous
        window's); used when its order is ``noise_order``.
    progress : callable, optional
        ``progress(generation, generations, best_cost)`` of the GA.
    states : VehicleStates, optional
        Observer output if already computed.
    hint : dict, optional
        Global fit: model parameters that are one more Levenberg-Marquardt
        start (screened with the GA's).
    speed : array_like, shape (N,), optional
        Measured speed [m/s] (frozen-speed LPV when it changes; default the
        vehicle's ``V_x``).
    sensors : dict, optional
        Vehicle sensors for the observer by name (``yaw_rate``,
        ``heading_error``, ``lateral_acceleration``; arrays of shape (N,)).
    previous_observer : tuple, optional
        Warm start: ``(covariance, n_samples, measurements)`` of the previous
        fit's observer draws; with the same measurements it is reused, scaled
        by ``n_samples / N`` (the draws' cost is the global fit's).
    previous_tuning : dict, optional
        Warm start: the previous fit's ``observer_tuning`` record, reused
        for the same measurements (:func:`tuned_observer_settings`).

    Returns
    -------
    ClosedLoopOutcome
    """
    vehicle = settings.vehicle
    burn_in = settings.burn_in
    observer_settings, tuning = settings.observer or ObserverSettings(), None
    if states is None:
        observer_settings, tuning = tuned_observer_settings(
            settings, dt, wheel_angle, curvature, lateral_error, speed, sensors,
            previous_tuning if initial is not None else None)
        observer = VehicleObserver(vehicle, dt, observer_settings)
        states = observer.smooth(wheel_angle, curvature, lateral_error, speed, **(sensors or {}))
    near_angle = states.near_angle
    window = DriverWindow(curvature, near_angle, wheel_angle, torque, dt, settings.model,
                          vehicle, burn_in=burn_in, speed=speed)
    names = window.search_names
    lower_bounds, upper_bounds = settings.bounds_arrays()
    bounds = {n: (lower_bounds[i], upper_bounds[i])
              for i, n in enumerate(settings.parameter_names)}
    floors = {n: bounds[n][0] for n in names if n in bounds}
    floors.update({'G*K_p': 1e-3, 'G*K_c': 1e-3, 'K_t': bounds.get('K_t', (1e-3,))[0]})
    lm_options = dict(gtol=settings.tolerance, ftol=settings.lm_ftol, xtol=settings.lm_xtol,
                      step=settings.jacobian_step)
    order = settings.noise_order
    measured = np.asarray(torque, dtype=float)
    floor_variance = (settings.noise_floor * float(np.std(measured))) ** 2
    ga = None
    screening = None
    K_r = None
    ar = None
    if initial is None:
        ga_window = window if settings.ga_step == 1 else DriverWindow(
            curvature, near_angle, wheel_angle, torque, dt, settings.model, vehicle,
            settings.ga_step, burn_in=burn_in, speed=speed)
        lower = np.array([bounds['T_I'][0], bounds['tau_p'][0]])
        upper = np.array([bounds['T_I'][1], bounds['tau_p'][1]])
        rng = np.random.default_rng(settings.seed)
        ga_options = (settings.ga_population, settings.ga_generations,
                      settings.crossover_probability, settings.ga_mutation_probability,
                      settings.elites, settings.fitness_transform, settings.ga_space)
        # Output error first (white noise); the remnant dominates its best
        # member's residual, whose AR model then whitens the search that
        # matters: output error in closed loop with coloured remnant has its
        # own, biased optimum (measured: T_I -> 0 for one random driver).
        # a member repeated within a stage (a child copied from its parent) is not
        # simulated again: its cost is the same (ga.MemoizedCosts)
        first = run_ga(MemoizedCosts(ga_window.profile_costs), lower, upper, rng, *ga_options,
                       _stage(progress, 0, 2), settings.islands)
        ga_order = max(1, order // settings.ga_step) if order else 0
        ga_noise = NoiseModel.fit(ga_window.profile_residual(*first.best), ga_order,
                                  floor_variance)
        ga = run_ga(MemoizedCosts(lambda members: ga_window.profile_costs(members, ga_noise)),
                    lower, upper, rng, *ga_options, _stage(progress, 1, 2), settings.islands)
        candidates = np.concatenate([ga.island_best, first.best[None, :], ga.distinct_starts(
            4 * settings.lm_starts, settings.lm_start_distance)])
        starts = []
        for candidate in candidates:
            if all(np.linalg.norm(np.log(candidate) - np.log(c)) >= settings.lm_start_distance
                   for c in starts):
                starts.append(candidate)
            if len(starts) == settings.lm_starts:
                break
        start_vectors = [window.initial_coefficients(T_I, tau_p, floors)
                         for T_I, tau_p in starts]
        if hint is not None:
            start_vectors.append(window.search_vector(hint))
        # screen the starts at the GA's rate with its noise model; refine the best at
        # the full rate with the noise model of its residual
        screened = []
        for z_start in start_vectors:
            z_screen, _, info = _lm(ga_window, z_start, ga_noise.coefficients, False,
                                    settings.lm_screen_nfev, **lm_options)
            screened.append((info['cost'], z_screen, info))
        screening = [item[2] for item in screened] if len(screened) > 1 else None
        z = min(screened, key=lambda item: item[0])[1]
        if order:
            ar = np.asarray(NoiseModel.fit(window.evaluate(z).error[window.skip:], order,
                                           floor_variance).coefficients)
    else:
        K_r = initial.get('K_r') if settings.model == 'full' else None
        z = window.search_vector(initial)
        if initial_noise is not None and initial_noise.order == order:
            ar = np.asarray(initial_noise.coefficients, dtype=float)
    if ar is None and order:
        # warm start without a noise model: output error first; its residual
        # gives the AR start
        z, _, info = _lm(window, z, (), False, settings.lm_max_nfev, **lm_options)
        if not _sane(z):
            raise ValueError('the closed-loop fit ran away (parameters beyond 1e-6 .. 1e6); '
                             'the window does not determine the driver')
        ar = np.asarray(NoiseModel.fit(window.evaluate(z).error[window.skip:], order,
                                       floor_variance).coefficients)
    z, ar, info = _lm(window, z, () if ar is None else ar, order > 0, settings.lm_max_nfev,
                      floor_variance=floor_variance, **lm_options)
    basin = profile = None
    if initial is None and settings.basin_check and order > 0 and _sane(z):
        z, ar, info, basin, profile = _basin_check(
            window, z, ar, info, bounds, floors, floor_variance, order, settings.lm_max_nfev,
            lm_options, settings.lm_start_distance)
    if not _sane(z):
        raise ValueError('the closed-loop fit ran away (parameters beyond 1e-6 .. 1e6); the '
                         'window does not determine the driver')
    final = window.evaluate(z, ar, jacobian=True, step=settings.covariance_step)
    if final.jacobian is None:
        raise ValueError('the closed-loop fit ended where the model is not finite')
    noise = NoiseModel(tuple(float(v) for v in ar), float(np.var(final.innovations)))
    nuisance = window.output_error_nuisance(z)
    parameters = window.physical(z, K_r)
    scale = window.scale
    jacobian = final.jacobian * scale
    jac_z, jac_noise = jacobian[:, :len(names)], jacobian[:, len(names):]
    # the AR coefficients are estimated too: project their columns out as well
    if jac_noise.shape[1]:
        basis = _orthonormal_basis(jac_noise)
        jac_z = jac_z - basis @ (basis.T @ jac_z)
    model_jacobian = _model_jacobian(window, z, parameters, jac_z)
    observer_covariance = None
    reuse = (initial is not None and previous_observer is not None
             and tuple(previous_observer[2]) == tuple(states.measurements)
             and np.shape(previous_observer[0]) == (model_jacobian.shape[1],) * 2)
    if settings.observer_draws > 0 and reuse:
        observer_covariance = np.asarray(previous_observer[0]) * (
            previous_observer[1] / len(np.asarray(torque)))
    elif settings.observer_draws > 0:
        observer = VehicleObserver(vehicle, dt, observer_settings)
        rng = np.random.default_rng([0 if settings.seed is None else int(settings.seed), 18])
        errors = observer.error_draws(states, settings.observer_draws, rng,
                                      settings.disturbances, speed)
        observer_covariance = _observer_covariance(window, z, ar, jac_noise, model_jacobian,
                                                   errors, settings.unidentifiable_rtol)
    return ClosedLoopOutcome(z, parameters, names, noise, final.innovations * scale,
                             model_jacobian, nuisance,
                             window.simulate_torque(z, nuisance), states, info, ga,
                             window.skip, screening, basin, profile, window.reference_speed,
                             window.nuisance_names, observer_covariance, tuning)


@dataclasses.dataclass(frozen=True)
class PoolScore:
    """The score of one window's data at given parameters (:func:`score_at`).

    Attributes
    ----------
    names : tuple of str
        The log-quantities of the score (:attr:`DriverWindow.search_names`
        without ``K_r``).
    score : ndarray, shape (n,)
        ``g = J' e / s^2``: the gradient of the log-likelihood of the
        window's innovations in the log-quantities (the AR polynomial, the
        nuisance and, at a changing speed, ``K_r`` projected out).
    information : ndarray, shape (n, n)
        ``J' J / s^2``: its covariance when the parameters are the driver's.
    innovation_variance : float
        ``s^2 = e' e / M`` of the innovations at the parameters [N^2 m^2]
        (as :attr:`NoiseModel.innovation_variance`).
    samples : int
        ``M``, the number of innovations.
    noise : NoiseModel
        The AR model fitted to the window's residual at the parameters.
    """

    names: tuple
    score: np.ndarray
    information: np.ndarray
    innovation_variance: float
    samples: int
    noise: NoiseModel


def score_at(window: DriverWindow, quantities: dict, order: int, floor_variance: float = 0.0,
             rounds: int = 2, step: float = 1e-4, K_r: Optional[float] = None,
             noise: Optional[NoiseModel] = None) -> Optional[PoolScore]:
    """Score and information of a window's data at fixed parameters (no fit).

    The closed-loop method's whitened residual (:meth:`DriverWindow.evaluate`)
    at ``quantities`` -- the nuisance coefficients solved by least squares as
    in every evaluation, the AR(``order``) noise model fitted to the
    residual (``rounds`` of iterated generalized least squares at the fixed
    parameters) -- and its Jacobian; the AR columns (and ``K_r`` at a changing
    speed) are projected out of the quantities' columns, as
    :func:`fit_closed_loop` does for the covariance.  The score's covariance
    under the hypothesis that ``quantities`` are the window's driver is the
    information (Rao's score test; Ljung 1999, section 9.2).

    Parameters
    ----------
    window : DriverWindow
    quantities : dict
        :attr:`DriverWindow.search_names` (without ``K_r``) -> value (SI).
    order : int
        AR order of the noise model (the fit's ``noise_order``).
    floor_variance : float
        White floor of the AR fit [N^2 m^2] (:meth:`NoiseModel.fit`).
    rounds : int
        Noise-model rounds at the fixed parameters.
    step : float
        Forward-difference step of the Jacobian (``covariance_step``).
    K_r : float, optional
        At a changing speed: the point on ``K_r`` (default the simplified
        model's reference); it is then a nuisance of the score.
    noise : NoiseModel, optional
        The pool's noise model: its AR polynomial whitens the residual (not
        re-fitted to it, so another driver's misfit is not whitened away;
        the AR columns are then not projected out: they are known); ``s^2``
        is still the window's own innovations' (robust to a remnant whose
        level changes).

    Returns
    -------
    PoolScore or None
        ``None`` where the model is not finite at ``quantities``.
    """
    names = tuple(n for n in window.search_names if n != 'K_r')
    values = [float(quantities[n]) for n in names]
    if not all(math.isfinite(v) and v > 0 for v in values):
        return None
    z = np.log(values)
    if 'K_r' in window.search_names:
        z = np.append(z, math.log(window.reference['K_r'] if K_r is None else float(K_r)))
    ar = np.zeros(0)
    if noise is not None:
        ar = np.asarray(noise.coefficients, dtype=float)
    for _ in range(max(1, int(rounds)) if order and noise is None else 0):
        evaluation = window.evaluate(z, ar)
        if not evaluation.valid:
            return None
        ar = np.asarray(NoiseModel.fit(evaluation.error[window.skip:], order,
                                       floor_variance).coefficients, dtype=float)
    final = window.evaluate(z, ar, jacobian=True, step=step)
    if final.jacobian is None:
        return None
    innovations, jacobian = final.innovations, final.jacobian
    n = len(names)
    jac_z, nuisance = jacobian[:, :n], jacobian[:, n:]
    if noise is not None:
        nuisance = nuisance[:, :len(window.search_names) - n]      # K_r only
    if nuisance.shape[1]:
        basis = _orthonormal_basis(nuisance)
        jac_z = jac_z - basis @ (basis.T @ jac_z)
    samples = int(innovations.size)
    variance = float(innovations @ innovations) / samples
    if not variance > 0:
        return None
    score = jac_z.T @ innovations / variance
    information = jac_z.T @ jac_z / variance
    model = NoiseModel(tuple(float(a) for a in ar), variance)
    return PoolScore(names, score, information, variance, samples, model)


def closed_loop_response(parameters: dict, curvature, wheel_angle, torque,
                         states: VehicleStates, dt: float, model: str,
                         vehicle: VehicleParameters, speed=None
                         ) -> Tuple[Optional[np.ndarray], float]:
    """Drive the measured road in closed loop with the fitted driver.

    From the curvature alone (no wind, no remnant), from the window's first
    state: the observer's vehicle states, the measured wheel angle (its rate
    by a finite difference), the driver's lag and delay states at their
    steady state for the first inputs and its torque at the measured torque.
    At the measured ``speed`` when given (frozen-speed LPV).

    Returns
    -------
    outputs : ndarray, shape (N, 3), or None
        ``torque`` [N m], ``wheel_angle`` [rad], ``lateral_error`` [m];
        ``None`` when the closed loop is unstable.
    max_real_eigenvalue : float
        Of the closed-loop system [1/s] (the largest over the speeds).
    """
    from steer_model.statespace import CLOSED_INPUT_HOLD

    varying = speed is not None and not is_constant_speed(speed)
    if speed is not None and not varying and float(speed[0]) != vehicle.V_x:
        vehicle = vehicle.replace(V_x=float(speed[0]))
    closed = build_system(parameters, vehicle, model, 'closed', validate=False)
    worst = float(np.linalg.eigvals(closed.A).real.max())
    basis = None
    if varying:
        from steer_model.lpv import speed_basis
        basis = speed_basis(lambda v: build_system(parameters, v, model, 'closed',
                                                   validate=False), vehicle)
        grid = np.linspace(float(np.min(speed)), float(np.max(speed)), 9)
        worst = max(worst, float(np.linalg.eigvals(basis.matrices(grid)[0]).real.max()))
    if not worst < 0:
        return None, worst
    full = dict(zip(('K_p', 'K_c', 'T_I', 'T_L', 'tau_p', 'K_r', 'K_t'),
                    to_full_parameters([parameters[n] for n in parameter_names(model)],
                                       model).tolist()))
    near = states.near_angle[0]
    V0 = float(speed[0]) if varying else vehicle.V_x
    x_2 = full['K_p'] * vehicle.D_far * curvature[0] - full['K_c'] / V0 * near
    rate = (wheel_angle[1] - wheel_angle[0]) / dt if len(wheel_angle) > 1 else 0.0
    x0 = np.array([states.V_y[0], states.r[0], states.psi_L[0], wheel_angle[0], rate,
                   near, x_2, torque[0], states.lateral_error[0]])
    u = np.zeros((len(curvature), 4))
    u[:, 0] = curvature
    with np.errstate(all='ignore'):
        if varying:
            from steer_model.lpv import discretize_varying, lsim_varying
            # a report, not the fit: the speed to 0.05 m/s (0.2 % at 25 m/s) needs a few
            # hundred matrix exponentials instead of one per sample. The road is the only
            # input that is not zero, and an input's discrete columns depend on its own
            # continuous column only: the exponentials of the system with that input
            # alone (11 x 11 instead of 16 x 16: a third of the time; the same response
            # to rounding, test_fast_paths.py)
            held = np.round(np.asarray(speed, dtype=float) / _RESPONSE_SPEED_QUANTUM) \
                * _RESPONSE_SPEED_QUANTUM
            road = _first_input(basis)
            y = lsim_varying(discretize_varying(road, held, dt, CLOSED_INPUT_HOLD[:1]),
                             u[:, :1], x0)
        else:
            y = lsim(discretize(closed, dt, CLOSED_INPUT_HOLD), u, x0)
    if not np.all(np.isfinite(y)):
        return None, worst
    return y, worst


#: Speed resolution [m/s] of :func:`closed_loop_response` at a varying speed.
_RESPONSE_SPEED_QUANTUM = 0.05


def _first_input(basis):
    """Return the speed basis ``basis`` (``steer_model.lpv.SpeedBasis``) of its first input."""
    template = basis.template
    return dataclasses.replace(
        basis, B=tuple(np.ascontiguousarray(b[..., :1]) for b in basis.B),
        template=dataclasses.replace(template, B=template.B[..., :1], D=template.D[:, :1],
                                     input_names=template.input_names[:1]))


def closed_loop_vaf(parameters: dict, curvature, lateral_error, wheel_angle, torque,
                    states: VehicleStates, dt: float, model: str, vehicle: VehicleParameters,
                    skip: int = 0, speed=None) -> Tuple[Optional[dict], float]:
    """VAF of :func:`closed_loop_response` against the measured signals.

    Returns
    -------
    vaf : dict or None
        VAF [%] of ``torque``, ``wheel_angle`` and ``lateral_error`` over
        the samples from ``skip`` on; ``None`` when the closed loop is
        unstable.
    max_real_eigenvalue : float
    """
    from .metrics import vaf

    y, worst = closed_loop_response(parameters, curvature, wheel_angle, torque, states, dt,
                                    model, vehicle, speed)
    if y is None:
        return None, worst
    return ({'torque': vaf(torque[skip:], y[skip:, 0]),
             'wheel_angle': vaf(wheel_angle[skip:], y[skip:, 1]),
             'lateral_error': vaf(lateral_error[skip:], y[skip:, 2])}, worst)
