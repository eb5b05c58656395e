"""Windows that start while driving: the model's initial state as a nuisance.

The thesis's data start from rest, so the identification structure is
simulated from a zero state.  A window cut from the middle of a drive (the
online estimator's sliding windows) starts with the vehicle turning, the
wheel turned and the driver's internal states busy; a zero initial state then
adds a transient that the parameters try to absorb, which biases them.

:class:`InitialStateObjective` (``FitSettings(initial_state='estimate')``)
treats the initial state ``x0`` (8 states, see
:data:`steer_model.statespace.IDENT_STATES`) as unknown:

* Levenberg-Marquardt and every reported number: variable projection.  The
  outputs are linear in ``x0``: ``y = y_0(theta) + Psi(theta) x0`` with
  ``Psi`` the free responses from the unit states.  For every ``theta`` the
  best ``x0`` follows by linear least squares, and the residual is the part
  of ``y - y_0`` that no initial state explains.  One batched simulation of
  ``1 + 8`` members gives ``y_0`` and ``Psi``.  The Jacobian for LM is
  Kaufman's approximation (the fixed-``x0`` Jacobian projected off the span
  of ``Psi``; ``9 + n`` members per call); the Jacobian for the covariance
  and identifiability is the exact central difference of the projected
  residual (``9 (2 n + 1)`` members), so the parameters' standard errors
  account for the unknown initial state.
* Genetic algorithm (speed: one member per candidate): the initial state is
  the steady state of the first input sample, ``x0 = -A^-1 B u(0)``, and the
  first ``burn_in`` seconds are left out of the cost.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
from .objective import WindowObjective, lsim, sum_squared_error

__all__ = ['InitialStateObjective', 'project_out']


def project_out(free: np.ndarray, zero_state: np.ndarray, rtol: float = 1e-7):
    """Least-squares initial state and the residual no initial state explains.

    Solves ``min_x || zero_state + free @ x ||`` through the Gram matrix of
    the column-normalized free responses (8 x 8: about 50 times cheaper than
    ``numpy.linalg.lstsq`` for 12,000 residuals); directions whose singular
    value is below ``rtol`` times the largest are left out (minimum-norm
    solution).

    Parameters
    ----------
    free : ndarray, shape (M, k)
        Free responses (residual space) from the unit initial states.
    zero_state : ndarray, shape (M,)
        Residuals from a zero initial state.
    rtol : float
        Relative singular-value cut-off.

    Returns
    -------
    state : ndarray, shape (k,)
    residual : ndarray, shape (M,)
    basis : ndarray, shape (M, r)
        Orthonormal basis of the span used (for projections).
    """
    norms = np.sqrt(np.sum(free * free, axis=0))
    used = norms > 0
    scaled = np.where(used, free / np.where(used, norms, 1.0), 0.0)
    w, V = np.linalg.eigh(scaled.T @ scaled)
    keep = w > (rtol ** 2) * max(float(w.max()), 0.0) if w.size else w > 0
    keep &= w > 0
    basis = scaled @ (V[:, keep] / np.sqrt(w[keep]))
    coefficients = basis.T @ (-zero_state)
    residual = zero_state + basis @ coefficients
    state = np.where(used, (V[:, keep] @ (coefficients / np.sqrt(w[keep])))
                     / np.where(used, norms, 1.0), 0.0)
    return state, residual, basis


class InitialStateObjective(WindowObjective):
    """A :class:`~steer_estimator.objective.WindowObjective` with an unknown initial state.

    Parameters
    ----------
    *args, **kwargs
        As for :class:`~steer_estimator.objective.WindowObjective`.
    burn_in : float
        Seconds at the start of the window left out of the GA's cost [s].
    """

    def __init__(self, *args, burn_in: float = 5.0, **kwargs):
        super().__init__(*args, **kwargs)
        if not (np.isfinite(burn_in) and burn_in >= 0):
            raise ValueError(f'burn_in must not be negative, got {burn_in!r}')
        self.burn_in = float(burn_in)
        skip = min(int(round(burn_in / self.sample_time)), self.n_samples // 2)
        self._ga_weights = np.ones(self.n_samples)
        self._ga_weights[:skip] = 0.0
        self._ga_energy = np.sum(self.targets[skip:] ** 2, axis=0)
        self._n_states = 8

    # --- genetic algorithm: steady-state start and burn-in ---------------------------------

    def steady_states(self, parameters) -> np.ndarray:
        """Steady state ``-A^-1 B u(0)`` of the first input sample, shape (P, 8)."""
        from steer_model.statespace import build_system
        vehicle = self.vehicle if self.speed is None else self.vehicle.replace(
            V_x=float(self.speed[0]))
        with np.errstate(all='ignore'):
            system = build_system(np.atleast_2d(np.asarray(parameters, dtype=float)),
                                  vehicle, self.model, 'ident', validate=False)
            rhs = -(system.B @ self.inputs[0])[..., None]
            states = np.zeros(system.A.shape[:-1])
            finite = np.all(np.isfinite(system.A), axis=(-2, -1)) & \
                np.all(np.isfinite(rhs), axis=(-2, -1))
            try:
                states[finite] = np.linalg.solve(system.A[finite], rhs[finite])[..., 0]
            except np.linalg.LinAlgError:   # a singular member: solve one by one
                for index in np.flatnonzero(finite):
                    try:
                        states[index] = np.linalg.solve(system.A[index], rhs[index])[:, 0]
                    except np.linalg.LinAlgError:
                        states[index] = 0.0
        states[~np.isfinite(states)] = 0.0
        return states

    def costs(self, parameters) -> np.ndarray:
        """GA cost: steady-state start, the first ``burn_in`` seconds left out.

        Parameters
        ----------
        parameters : array_like, shape (P, n)

        Returns
        -------
        ndarray, shape (P,)
            Normalized cost after the burn-in; invalid or diverging members
            get :attr:`penalty`.
        """
        params = np.atleast_2d(np.asarray(parameters, dtype=float))
        valid = self._valid_parameters(params)
        safe = np.where(valid[:, None], params, 1.0)
        x0 = self.steady_states(safe)
        sse = sum_squared_error(self.discrete_system(safe), self.inputs, self.targets,
                                self._ga_weights, x0)
        return self._penalized_cost(sse, self._ga_energy, valid)

    # --- variable projection ----------------------------------------------------------------

    def _normalized(self, y: np.ndarray, subtract_targets: bool) -> np.ndarray:
        """Map outputs (P, N, 2) to residual-space vectors (P, M), output by output."""
        index = self.output_index
        values = y[:, :, index]
        if subtract_targets:
            values = values - self.targets[None, :, index]
        values = values * self._residual_scale
        return np.ascontiguousarray(np.moveaxis(values, 2, 1)).reshape(y.shape[0], -1)

    def _projected(self, parameters: np.ndarray):
        """Compute the zero-state residuals, free responses, best x0 and projection.

        Returns
        -------
        residuals : ndarray (P, M)
        states : ndarray (P, 8)
        bases : list of ndarray (M, r)
            Orthonormal bases of the free responses' span.
        finite : ndarray of bool (P,)
        """
        P = parameters.shape[0]
        k = self._n_states
        members = np.repeat(parameters, 1 + k, axis=0)
        inputs = np.zeros((P, 1 + k) + self.inputs.shape)
        inputs[:, 0] = self.inputs
        x0 = np.zeros((P, 1 + k, k))
        x0[:, 1:, :] = np.eye(k)
        with np.errstate(all='ignore'):
            y = lsim(self.discrete_system(members), inputs.reshape((-1,) + self.inputs.shape),
                     x0.reshape(-1, k))
            y = y.reshape((P, 1 + k) + y.shape[1:])
            residuals = np.empty((P, self.n_residuals))
            states = np.zeros((P, k))
            bases = []
            finite = np.ones(P, dtype=bool)
            for p in range(P):
                zero_state = self._normalized(y[p, :1], True)[0]
                free = np.ascontiguousarray(self._normalized(y[p, 1:], False).T)
                if not (np.all(np.isfinite(zero_state)) and np.all(np.isfinite(free))):
                    finite[p] = False
                    residuals[p] = 0.0
                    bases.append(np.zeros((self.n_residuals, 0)))
                    continue
                states[p], residuals[p], basis = project_out(free, zero_state)
                bases.append(basis)
        return residuals, states, bases, finite

    def residuals(self, parameters, check_stability: bool = True
                  ) -> Tuple[np.ndarray, np.ndarray]:
        """Residuals with the best initial state of each member (variable projection).

        Parameters
        ----------
        parameters : array_like, shape (P, n)
        check_stability : bool
            Treat members with an unstable continuous-time system as invalid.

        Returns
        -------
        residuals : ndarray, shape (P, n_residuals)
            Invalid members get constant residuals of total square
            :attr:`penalty`.
        valid : ndarray of bool, shape (P,)
        """
        params = np.atleast_2d(np.asarray(parameters, dtype=float))
        valid = self._valid_parameters(params)
        safe = np.where(valid[:, None], params, 1.0)
        if check_stability:
            valid &= self.max_real_eigenvalue(safe) < 0.0
        r, _, _, finite = self._projected(safe)
        with np.errstate(all='ignore'):
            cost = np.sum(r * r, axis=1)
        valid &= finite & np.isfinite(cost) & (cost <= self.penalty)
        r[~valid] = np.sqrt(self.penalty / r.shape[1])
        return r, valid

    def initial_state(self, parameters) -> np.ndarray:
        """Best initial state (least squares) for one parameter set, shape (8,)."""
        theta = np.asarray(parameters, dtype=float).reshape(1, -1)
        return self._projected(theta)[1][0]

    def simulate(self, parameters, x0: Optional[np.ndarray] = None) -> np.ndarray:
        """Simulate a batch from its best initial states (or from ``x0``), (P, N, 2)."""
        params = np.atleast_2d(np.asarray(parameters, dtype=float))
        if x0 is None:
            x0 = self._projected(params)[1]
        return lsim(self.discrete_system(params), self.inputs, x0)

    def log_jacobian(self, parameters, step: float = 1e-4, central: bool = True
                     ) -> Tuple[np.ndarray, np.ndarray, bool]:
        """Jacobian of the projected residuals w.r.t. the log-parameters.

        Parameters
        ----------
        parameters : array_like, shape (n,)
        step : float
            Finite-difference step in ``log(theta)``.
        central : bool
            ``True``: exact central differences of the projected residuals
            (the initial state re-fitted for every perturbation); ``False``:
            Kaufman's forward-difference approximation at the fitted initial
            state (cheaper, for Levenberg-Marquardt).

        Returns
        -------
        jacobian : ndarray, shape (n_residuals, n)
        residuals : ndarray, shape (n_residuals,)
        valid : bool
        """
        theta = np.asarray(parameters, dtype=float).ravel()
        n = theta.size
        x = np.log(theta)
        if central:
            offsets = np.concatenate([np.zeros((1, n)), step * np.eye(n), -step * np.eye(n)])
            candidates = np.exp(x[None, :] + offsets)
            r, valid = self.residuals(candidates)
            jac = np.zeros((r.shape[1], n))
            for i in range(n):
                if valid[1 + i] and valid[1 + n + i]:
                    jac[:, i] = (r[1 + i] - r[1 + n + i]) / (2.0 * step)
            return jac, r[0], bool(valid[0])
        valid = self._valid_parameters(theta[None, :])
        valid &= self.max_real_eigenvalue(theta[None, :]) < 0.0
        r, states, bases, finite = self._projected(theta[None, :])
        base = r[0]
        if not (valid[0] and finite[0] and float(base @ base) <= self.penalty):
            return np.zeros((base.size, n)), np.full(base.size, np.sqrt(self.penalty /
                                                                        base.size)), False
        perturbed = np.exp(x[None, :] + step * np.eye(n))
        ok = self._valid_parameters(perturbed) & (self.max_real_eigenvalue(perturbed) < 0)
        safe = np.where(ok[:, None], perturbed, theta[None, :])
        with np.errstate(all='ignore'):
            y = lsim(self.discrete_system(safe), self.inputs,
                     np.repeat(states, n, axis=0))
            fixed = self._normalized(y, True)
            jac = np.ascontiguousarray(((fixed - base[None, :]) / step).T)
        jac[:, ~ok | ~np.all(np.isfinite(jac), axis=0)] = 0.0
        # Kaufman: project the fixed-x0 Jacobian off the span of the free responses.
        jac = jac - bases[0] @ (bases[0].T @ jac)
        return jac, base, True
