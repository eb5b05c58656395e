"""The output-error objective of one data window (thesis Eq. 3-1), batched.

The identification structure (thesis Eq. 2-22) is driven by the measured road
curvature and lateral error; its simulated driver torque and steering-wheel
angle are compared with the measured ones.  Every evaluation takes a *batch*
of parameter sets and runs one compiled simulation call for all of them
(:func:`steer_model.simulate.sum_squared_error` or
:func:`steer_model.simulate.lsim`), which is what makes a genetic algorithm
of 20,000 simulations take seconds.

Normalization.  Each output's sum of squared errors is divided by the
measured output's energy ``sum y**2`` over the window, so the cost of one
output is ``1 - VAF/100`` (Eq. 3-4) and ``output='both'`` adds the two
normalized costs (the thesis's recommendation 5-2 C) without one signal's
unit dominating.  The residuals used by Levenberg-Marquardt are normalized
the same way, so ``sum(residuals**2)`` equals the cost.

Penalties.  Parameter sets that are not valid (non-finite, or outside
``SANE_PARAMETER_RANGE``, which includes zero and negative values) or
whose simulation diverges get the finite cost :attr:`WindowObjective.penalty`
(``PENALTY_COST_PER_OUTPUT`` times the number of identified outputs; a model
that outputs zero costs 1 per output) -- never ``inf`` or ``nan``.  For
Levenberg-Marquardt, candidates whose continuous-time system is unstable are
penalized too (cheap for a handful of candidates); the genetic algorithm
relies on the cost alone, as an eigenvalue test of every member would cost
about 15 % of its run time, and unstable members have large costs anyway.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
from steer_model.parameters import VehicleParameters, parameter_names
from steer_model.lpv import (GridSystem, grid_discretize, grid_lsim, grid_sum_squared_error,
                             is_constant_speed)
from steer_model.simulate import discretize
from steer_model.simulate import lsim as _lsim
from steer_model.simulate import sum_squared_error as _sum_squared_error
from steer_model.statespace import build_system

__all__ = [
    'OUTPUT_CHOICES',
    'OUTPUT_INDEX',
    'PENALTY_COST_PER_OUTPUT',
    'SANE_PARAMETER_RANGE',
    'WindowObjective',
]

#: Allowed values of the identified output.
OUTPUT_CHOICES = ('torque', 'wheel_angle', 'both')
#: Model output columns (``steer_model.statespace.OUTPUTS``) of each choice.
OUTPUT_INDEX = {'torque': (0,), 'wheel_angle': (1,), 'both': (0, 1)}
#: Normalized cost given to invalid or diverging candidates, per identified output.
PENALTY_COST_PER_OUTPUT = 1.0e3
#: Parameter values outside this range are invalid (penalized): it stops an
#: unconstrained optimizer that runs away along a flat direction.
SANE_PARAMETER_RANGE = (1e-9, 1e6)


def lsim(system, inputs, x0=None) -> np.ndarray:
    """:func:`steer_model.simulate.lsim`, or :func:`steer_model.lpv.grid_lsim` on a grid."""
    if isinstance(system, GridSystem):
        return grid_lsim(system, inputs, x0)
    return _lsim(system, inputs, x0)


def sum_squared_error(system, inputs, targets, weights=None, x0=None) -> np.ndarray:
    """:func:`steer_model.simulate.sum_squared_error`, or its speed-grid counterpart."""
    if isinstance(system, GridSystem):
        return grid_sum_squared_error(system, inputs, targets, weights, x0)
    return _sum_squared_error(system, inputs, targets, weights, x0)


class WindowObjective:
    """Normalized sum-of-squared-errors objective of one window, batched.

    Parameters
    ----------
    inputs : array_like, shape (N, 2)
        Identification inputs: road curvature [1/m], lateral error [m].
    targets : array_like, shape (N, 2)
        Measured outputs: driver torque [N m], steering-wheel angle [rad].
    dt : float
        Sample time of ``inputs`` and ``targets`` [s].
    model : {'full', 'simplified'}
    output : {'torque', 'wheel_angle', 'both'}
        Output(s) whose error is minimized.
    vehicle : VehicleParameters, optional
        Defaults to thesis Table 2-1.
    decimation : int
        Use every ``decimation``-th sample (exact zero-order hold at the
        coarser step ``decimation * dt``); 1 uses every sample.
    speed : array_like, shape (N,), optional
        Measured speed [m/s]: when it changes, the identification structure
        is evaluated at each interval's speed (frozen-speed LPV, the
        population discretized on a speed grid, :class:`steer_model.lpv.GridSystem`),
        and ``vehicle.V_x`` is the reference speed of the combinations.

    Attributes
    ----------
    n_samples : int
        Samples actually simulated (after decimation).
    sample_time : float
        Simulation step [s] (``decimation * dt``).
    energy : ndarray, shape (2,)
        ``sum y**2`` of each measured output over the simulated samples.
    penalty : float
        Cost of an invalid or diverging candidate.
    """

    def __init__(self, inputs, targets, dt: float, model: str = 'full', output: str = 'both',
                 vehicle: Optional[VehicleParameters] = None, decimation: int = 1,
                 speed=None):
        if output not in OUTPUT_CHOICES:
            raise ValueError(f'unknown output {output!r}: expected one of '
                             f'{", ".join(OUTPUT_CHOICES)}')
        self.names = parameter_names(model)
        self.model = model
        self.output = output
        self.vehicle = vehicle or VehicleParameters()
        decimation = int(decimation)
        if decimation < 1:
            raise ValueError(f'decimation must be a positive integer, got {decimation}')
        self.decimation = decimation
        self.inputs = np.ascontiguousarray(np.asarray(inputs, dtype=float)[::decimation])
        self.targets = np.ascontiguousarray(np.asarray(targets, dtype=float)[::decimation])
        if self.inputs.ndim != 2 or self.inputs.shape[1] != 2:
            raise ValueError(f'inputs must have shape (N, 2), got {self.inputs.shape}')
        if self.targets.shape != self.inputs.shape:
            raise ValueError(f'targets must have the shape of inputs {self.inputs.shape}, '
                             f'got {self.targets.shape}')
        self.sample_time = float(dt) * decimation
        self.n_samples = self.inputs.shape[0]
        self.output_index = np.array(OUTPUT_INDEX[output])
        self.energy = np.sum(self.targets ** 2, axis=0)
        for index in self.output_index:
            if not self.energy[index] > 0:
                name = ('torque', 'wheel_angle')[index]
                raise ValueError(f'the measured {name} is identically zero; it cannot be '
                                 'identified')
        self.penalty = PENALTY_COST_PER_OUTPUT * len(self.output_index)
        self._residual_scale = 1.0 / np.sqrt(self.energy[self.output_index])
        self.speed = None
        if speed is not None and not is_constant_speed(speed):
            self.speed = np.ascontiguousarray(np.asarray(speed, dtype=float)[::decimation])
            if self.speed.shape != (self.n_samples,):
                raise ValueError(f'speed must have {len(inputs)} samples, got {len(speed)}')

    @property
    def n_parameters(self) -> int:
        """Number of model parameters."""
        return len(self.names)

    @property
    def n_residuals(self) -> int:
        """Length of the residual vector (samples times identified outputs)."""
        return self.n_samples * len(self.output_index)

    def _valid_parameters(self, parameters: np.ndarray) -> np.ndarray:
        with np.errstate(invalid='ignore'):
            inside = (parameters >= SANE_PARAMETER_RANGE[0]) & \
                (parameters <= SANE_PARAMETER_RANGE[1])
        return np.all(np.isfinite(parameters) & inside, axis=-1)

    def discrete_system(self, parameters):
        """Discretized identification structure of a batch ``(P, n)`` of parameter sets.

        A :class:`steer_model.lpv.GridSystem` at a varying :attr:`speed`.
        """
        params = np.asarray(parameters, dtype=float)
        with np.errstate(all='ignore'):   # diverging members overflow; they are penalized
            if self.speed is not None:
                return grid_discretize(
                    lambda vehicle: build_system(np.atleast_2d(params), vehicle, self.model,
                                                 'ident', validate=False),
                    self.vehicle, self.speed, self.sample_time)
            system = build_system(params, self.vehicle, self.model, 'ident', validate=False)
            return discretize(system, self.sample_time)

    def _speeds_to_check(self):
        """Vehicles at the speeds whose stability counts (the grid's ends and middle)."""
        if self.speed is None:
            return [self.vehicle]
        low, high = float(np.min(self.speed)), float(np.max(self.speed))
        return [self.vehicle.replace(V_x=v) for v in (low, 0.5 * (low + high), high)]

    def max_real_eigenvalue(self, parameters) -> np.ndarray:
        """Largest real part of the continuous-time eigenvalues [1/s], shape (P,)."""
        params = np.atleast_2d(np.asarray(parameters, dtype=float))
        worst = np.full(params.shape[0], -np.inf)
        with np.errstate(all='ignore'):
            for vehicle in self._speeds_to_check():
                system = build_system(params, vehicle, self.model, 'ident', validate=False)
                finite = np.all(np.isfinite(system.A), axis=(-2, -1))
                here = np.full(system.A.shape[0], np.inf)
                if np.any(finite):
                    here[finite] = np.linalg.eigvals(system.A[finite]).real.max(axis=-1)
                worst = np.maximum(worst, here)
        return worst

    def costs(self, parameters) -> np.ndarray:
        """Compute the normalized cost of every member of a batch in one simulation call.

        Parameters
        ----------
        parameters : array_like, shape (P, n)

        Returns
        -------
        ndarray, shape (P,)
            Sum over the identified outputs of ``SSE / sum y**2``; invalid or
            diverging members get :attr:`penalty` (always finite).
        """
        params = np.atleast_2d(np.asarray(parameters, dtype=float))
        valid = self._valid_parameters(params)
        safe = np.where(valid[:, None], params, 1.0)
        sse = sum_squared_error(self.discrete_system(safe), self.inputs, self.targets)
        return self._penalized_cost(sse, self.energy, valid)

    def _penalized_cost(self, sse: np.ndarray, energy: np.ndarray, valid: np.ndarray
                        ) -> np.ndarray:
        """Sum of the identified outputs' ``sse / energy``; :attr:`penalty` where bad."""
        with np.errstate(all='ignore'):
            cost = np.sum(sse[:, self.output_index] / energy[self.output_index], axis=1)
        bad = ~valid | ~np.isfinite(cost) | (cost > self.penalty)
        cost[bad] = self.penalty
        return cost

    def simulate(self, parameters) -> np.ndarray:
        """Simulate the outputs ``[torque, wheel_angle]`` of a batch, shape (P, N, 2).

        Diverging members may contain ``inf``/``nan``; see :meth:`residuals`.
        """
        params = np.atleast_2d(np.asarray(parameters, dtype=float))
        return lsim(self.discrete_system(params), self.inputs)

    def residuals(self, parameters, check_stability: bool = True
                  ) -> Tuple[np.ndarray, np.ndarray]:
        """Compute the normalized residuals of a batch in one simulation call.

        Parameters
        ----------
        parameters : array_like, shape (P, n)
        check_stability : bool
            Also treat members with an unstable continuous-time system as
            invalid.

        Returns
        -------
        residuals : ndarray, shape (P, n_residuals)
            ``(y_model - y) / sqrt(sum y**2)`` per identified output, output
            by output (all torque samples, then all wheel-angle samples).
            Invalid members get constant residuals whose sum of squares is
            :attr:`penalty` (finite, never ``nan``).
        valid : ndarray of bool, shape (P,)
        """
        params = np.atleast_2d(np.asarray(parameters, dtype=float))
        valid = self._valid_parameters(params)
        safe = np.where(valid[:, None], params, 1.0)
        if check_stability:
            valid &= self.max_real_eigenvalue(safe) < 0.0
        y = self.simulate(safe)
        with np.errstate(all='ignore'):
            r = (y[:, :, self.output_index] - self.targets[None, :, self.output_index]) \
                * self._residual_scale
            r = np.ascontiguousarray(np.moveaxis(r, 2, 1)).reshape(params.shape[0], -1)
            cost = np.sum(r * r, axis=1)
        valid &= np.isfinite(cost) & (cost <= self.penalty)
        r[~valid] = np.sqrt(self.penalty / r.shape[1])
        return r, valid

    def log_jacobian(self, parameters, step: float = 1e-4, central: bool = True
                     ) -> Tuple[np.ndarray, np.ndarray, bool]:
        """Jacobian of the residuals with respect to the log-parameters.

        ``d r / d log(theta)`` is the Jacobian with respect to *relative*
        parameter changes, the scaled Jacobian of the identifiability
        analysis.  All perturbed candidates are simulated in one batch.

        Parameters
        ----------
        parameters : array_like, shape (n,)
        step : float
            Finite-difference step in ``log(theta)`` (a relative step).
        central : bool
            Central differences (``2 n + 1`` candidates, error ``O(step**2)``)
            or forward differences (``n + 1`` candidates, ``O(step)``).

        Returns
        -------
        jacobian : ndarray, shape (n_residuals, n)
            Columns of perturbations that hit an invalid candidate are zero.
        residuals : ndarray, shape (n_residuals,)
            Residuals at ``parameters``.
        valid : bool
            Whether ``parameters`` itself is valid.
        """
        theta = np.asarray(parameters, dtype=float).ravel()
        n = theta.size
        x = np.log(theta)
        offsets = [np.zeros(n)] + [step * e for e in np.eye(n)]
        if central:
            offsets += [-step * e for e in np.eye(n)]
        candidates = np.exp(x[None, :] + np.array(offsets))
        r, valid = self.residuals(candidates)
        jac = np.zeros((r.shape[1], n))
        for i in range(n):
            if central:
                if valid[1 + i] and valid[1 + n + i]:
                    jac[:, i] = (r[1 + i] - r[1 + n + i]) / (2.0 * step)
            elif valid[1 + i] and valid[0]:
                jac[:, i] = (r[1 + i] - r[0]) / step
        return jac, r[0], bool(valid[0])
