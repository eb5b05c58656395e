"""Levenberg-Marquardt refinement (thesis section 3-1-2) with scipy.

The thesis refines the genetic algorithm's best member with
Levenberg-Marquardt, ``x_{k+1} = x_k - (lambda I + H)^-1 grad f`` (Eq. 3-2),
``lambda = 0.01``, stopping when ``||grad f|| <= epsilon = 1e-6`` (Eq. 3-3).
Here :func:`scipy.optimize.least_squares` with ``method='lm'`` (MINPACK's
``lmder``) does it, and the thesis's settings map onto it as follows:

* ``lambda``: MINPACK does not take a fixed damping.  It is a trust-region
  implementation of Levenberg-Marquardt (More, 1978) that *computes* the
  damping parameter at every iteration from the trust radius, and scipy
  fixes the initial radius (``factor = 100`` times the scaled norm of the
  start).  There is no argument that sets lambda; the thesis's value is kept
  in :class:`~steer_estimator.estimation.FitSettings` for the record only.
* ``epsilon``: ``gtol`` -- MINPACK's gradient test, the largest cosine of
  the angle between the residual vector and a Jacobian column, is the
  scale-free form of Eq. 3-3's gradient-norm test.  ``ftol`` (relative cost
  reduction) and ``xtol`` (relative step) are set separately (defaults
  1e-10) so that noise-free data are fitted to many digits.

Parameterization.  The unknowns are ``log(theta)``: every parameter of the
model is a positive gain or time constant, so positivity holds without
bounds, the refinement is unconstrained as in the thesis, and steps are
relative.  The residuals are those of
:meth:`~steer_estimator.objective.WindowObjective.residuals` (normalized per
output; diverging or unstable candidates get finite penalty residuals, never
``nan``).  The Jacobian is the forward-difference Jacobian of one batched
simulation of the ``1 + n`` candidates ``log(theta)`` and
``log(theta) + h e_i`` (``jac=`` callable).

Reproducibility.  The genetic algorithm is bit-for-bit deterministic for a
seed.  MINPACK by itself is deterministic only up to rounding: its result
depends in the last bit on the memory alignment of the arrays it works on
(measured with scipy 1.17: the same residuals and Jacobian gave a different
first step when the Jacobian started on a 64-byte boundary than 8 bytes past
one), and in a flat valley -- e.g. the full model fitted to data of a
different driver model -- such last-bit differences grew into different
near-equivalent minima in different processes (G*K_p 16.2 vs 16.6).  So the
residual function sees the unknowns rounded to a grid of ``2**-36`` in
``log(theta)`` (:func:`_on_grid`): last-bit differences of MINPACK's
iterates land on the same grid point, the residuals and Jacobians it gets
back are identical, and so is the result.  (A difference could still
survive if an iterate fell within rounding of a grid-cell boundary; the
chance is about 1e-5 per evaluation.)
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.optimize
import scipy.special

from .objective import WindowObjective

__all__ = [
    'LMResult',
    'refine_lm',
]


@dataclasses.dataclass
class LMResult:
    """Outcome of :func:`refine_lm`.

    Attributes
    ----------
    parameters : ndarray, shape (n,)
        Refined parameters (model units).
    cost : float
        Normalized cost ``sum(residuals**2)`` at ``parameters``.
    start_cost : float
        Cost at the start.
    function_evaluations, jacobian_evaluations : int
    status : int
        scipy's ``status`` (see :func:`scipy.optimize.least_squares`).
    message : str
    valid : bool
        Whether the refined parameters give a valid, stable simulation.
    """

    parameters: np.ndarray
    cost: float
    start_cost: float
    function_evaluations: int
    jacobian_evaluations: int
    status: int
    message: str
    valid: bool

    def to_json_dict(self) -> dict:
        """Plain-``dict`` form for JSON (without the parameter vector)."""
        return {'cost': self.cost, 'start_cost': self.start_cost,
                'function_evaluations': self.function_evaluations,
                'jacobian_evaluations': self.jacobian_evaluations,
                'status': self.status, 'message': self.message, 'valid': self.valid}


#: Grid of the unknowns seen by the residual function: 2**-36 (1.5e-11) in
#: ``log(theta)``, far finer than the finite-difference step (1e-6) and the
#: tolerances; see "Reproducibility" in the module docstring.
GRID = 2.0 ** -36


def _on_grid(x: np.ndarray) -> np.ndarray:
    """Round the unknowns to :data:`GRID` (exact in double precision for |x| < 2**16)."""
    return np.round(np.asarray(x, dtype=float) / GRID) * GRID


def _to_unbounded(theta, log_lower, log_upper):
    fraction = (np.log(theta) - log_lower) / (log_upper - log_lower)
    fraction = np.clip(fraction, 1e-6, 1.0 - 1e-6)
    return np.log(fraction / (1.0 - fraction))


def _from_unbounded(z, log_lower, log_upper):
    sigma = scipy.special.expit(z)
    return np.exp(log_lower + (log_upper - log_lower) * sigma), sigma


def refine_lm(objective: WindowObjective, start, gtol: float = 1e-6, ftol: float = 1e-10,
              xtol: float = 1e-10, max_nfev=None, step: float = 1e-6,
              bounds=None) -> LMResult:
    """Refine ``start`` by Levenberg-Marquardt in log-parameters.

    Parameters
    ----------
    objective : WindowObjective
        Objective at the full sampling rate.
    start : array_like, shape (n,)
        Positive starting parameters (model units).
    gtol, ftol, xtol : float
        MINPACK tolerances (see the module docstring); ``gtol`` is the
        thesis's epsilon.
    max_nfev : int, optional
        Maximum residual evaluations (scipy's default ``100 n`` when ``None``).
    step : float
        Forward-difference step in ``log(theta)``.
    bounds : (array_like, array_like), optional
        Positive ``(lower, upper)`` bounds.  When given, the unknowns are
        ``z`` with ``log(theta) = log(lower) + (log(upper) - log(lower)) *
        sigmoid(z)``: still unconstrained for MINPACK, but the estimate stays
        strictly within the bounds (a start outside them is moved just
        inside).  ``None``: plain ``log(theta)``, unbounded (the thesis).

    Returns
    -------
    LMResult
    """
    theta0 = np.asarray(start, dtype=float).ravel()
    if theta0.size != objective.n_parameters:
        raise ValueError(f'start has {theta0.size} values, the model {objective.n_parameters}')
    if not np.all(np.isfinite(theta0) & (theta0 > 0)):
        raise ValueError('the start parameters must be positive and finite')
    counts = {'jac': 0}
    if bounds is None:
        def to_theta(x):
            with np.errstate(over='ignore'):
                return np.exp(x), np.ones_like(x)
        x0 = np.log(theta0)
    else:
        log_lower, log_upper = (np.log(np.asarray(b, dtype=float)) for b in bounds)
        if not np.all(log_upper > log_lower):
            raise ValueError('bounds must have upper > lower > 0')

        def to_theta(x):
            theta, sigma = _from_unbounded(x, log_lower, log_upper)
            return theta, (log_upper - log_lower) * sigma * (1.0 - sigma)
        x0 = _to_unbounded(theta0, log_lower, log_upper)
        theta0 = to_theta(x0)[0]

    def residuals(x):
        r, _ = objective.residuals(to_theta(_on_grid(x))[0][None, :])
        return r[0]

    def jacobian(x):
        counts['jac'] += 1
        theta, chain = to_theta(_on_grid(x))
        jac, _, _ = objective.log_jacobian(theta, step=step, central=False)
        return jac if bounds is None else jac * chain

    x0 = _on_grid(x0)
    r0 = residuals(x0)
    start_cost = float(r0 @ r0)
    solution = scipy.optimize.least_squares(residuals, x0, jac=jacobian, method='lm',
                                            gtol=gtol, ftol=ftol, xtol=xtol,
                                            max_nfev=max_nfev)
    theta = to_theta(_on_grid(solution.x))[0]
    r, valid = objective.residuals(theta[None, :])
    cost = float(r[0] @ r[0])
    if not valid[0] or cost > start_cost:
        # MINPACK never accepts a worse point, but guard anyway: keep the start.
        if cost > start_cost:
            theta, cost = theta0, start_cost
            valid = objective.residuals(theta0[None, :])[1]
    return LMResult(theta, cost, start_cost, int(solution.nfev), counts['jac'],
                    int(solution.status), str(solution.message), bool(valid[0]))
