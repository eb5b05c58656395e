"""Parameter uncertainty and identifiability from the Jacobian at the optimum.

Scaled Jacobian.  ``J = d r / d log(theta)`` of the normalized residuals
(:meth:`~steer_estimator.objective.WindowObjective.log_jacobian`): column
``i`` is the change of the residuals per *relative* change of parameter
``i``, so the columns are comparable whatever the parameters' units.

Identifiability.  From the SVD ``J = U S V^T``: a right singular vector
``v_k`` is a direction in relative-parameter space, and ``s_k / s_1`` how
strongly the data respond to it compared with the best-determined direction.

* ``s_k / s_1 <= unidentifiable_rtol`` (default 1e-6): the data cannot resolve
  the direction at all.  The full model has one at constant speed, along
  ``(-K_p, -K_c, +K_r G / (K_r V_x))`` (relative changes, ``G = K_r V_x +
  K_t``): the outputs depend on K_p, K_c, K_r, K_t only through ``G K_p``,
  ``G K_c`` and ``K_t``.  Its relative singular value is ~1e-9 with the
  central-difference Jacobian used here (exactly zero in exact arithmetic).
* ``s_k / s_1 <= weak_rtol`` (default 1e-3): weakly identifiable; e.g. the
  processing delay tau_p at 1 ms (~5e-4).

A parameter is flagged *unidentifiable* (or *weak*) when its coefficient in
such a direction is at least ``loading_threshold`` (default 0.1) in absolute
value (the directions are unit vectors).  The numerical rank is the number of
singular values above ``unidentifiable_rtol * s_1``.

Covariance.  With ``J^+`` the pseudo-inverse truncated to that rank, the
covariance of ``log(theta)`` is the sandwich ``A J^T Sigma J A`` with ``A =
(J^T J)^+`` and ``Sigma`` the residual variance of each identified output
(``sum r_o**2 / (M_o - n M_o / M)``, the residuals' own scatter); for one
output this is the classic ``s**2 (J^T J)^-1``.  In parameter units
``Cov(theta) = diag(theta) Cov(log theta) diag(theta)`` (first order).
Standard errors of unidentifiable parameters are ``None``: the truncated
inverse gives them a finite but meaningless value (the unresolved direction
is simply left out).  Identifiable combinations (full model: ``G*K_p``,
``G*K_c``, ``K_t``) get standard errors by the delta method; their gradients
are orthogonal to the unresolved direction, so the truncation does not bias
them.

Limits.  These are *local* standard errors: they assume the model structure
is right and the residuals are white.  With a model that does not match the
data (e.g. the thesis's step 2, data from a different driver model) the
residuals are smooth and strongly correlated, and repeated global fits may
end in different near-equivalent minima; both make the standard errors
optimistic.  :func:`residual_whiteness` reports the residuals' integrated
autocorrelation time ``tau`` (in samples): the effective number of
independent samples is about ``M / tau`` and the standard errors would grow
by about ``sqrt(tau)`` if the correlation were accounted for (they are not
inflated here; the factor is reported as ``std_inflation``).
"""

from __future__ import annotations

import dataclasses
from typing import Dict, List, Optional, Sequence

import numpy as np
from steer_model.parameters import COMBINATION_NAMES, identifiable_combinations

__all__ = [
    'DEFAULT_UNIDENTIFIABLE_RTOL',
    'DEFAULT_WEAK_RTOL',
    'DEFAULT_LOADING_THRESHOLD',
    'Uncertainty',
    'IdentifiabilityReport',
    'analyze_jacobian',
    'add_log_covariance',
    'combination_gradients',
    'residual_whiteness',
]

DEFAULT_UNIDENTIFIABLE_RTOL = 1e-6
DEFAULT_WEAK_RTOL = 1e-3
DEFAULT_LOADING_THRESHOLD = 0.1

_COMBINATION_UNITS = {'G*K_p': 'N.m/rad', 'G*K_c': 'N.m/rad', 'K_t': 'N.m/rad'}
_COMBINATION_DESCRIPTIONS = {
    'G*K_p': 'anticipatory gain times G = K_r V_x + K_t',
    'G*K_c': 'compensatory gain times G = K_r V_x + K_t',
    'K_t': 'neuromuscular reflex gain',
}


@dataclasses.dataclass
class Uncertainty:
    """Covariance of the parameters at the optimum (model units).

    Attributes
    ----------
    names : tuple of str
    covariance : ndarray, shape (n, n)
        ``nan`` in the rows and columns of unidentifiable parameters.
    std : dict
        One-sigma standard errors by name; ``None`` where unidentifiable.
    correlation : ndarray, shape (n, n)
        ``nan`` where unidentifiable.
    log_covariance : ndarray, shape (n, n)
        Covariance of ``log(theta)`` (truncated pseudo-inverse; the rows of
        unidentifiable parameters are *not* meaningful).
    residual_variance : dict
        Variance of the normalized residuals of each identified output.
    residual_whiteness : dict
        By identified output, :func:`residual_whiteness` of its residuals.
    """

    names: tuple
    covariance: np.ndarray
    std: Dict[str, Optional[float]]
    correlation: np.ndarray
    log_covariance: np.ndarray
    residual_variance: Dict[str, float]
    residual_whiteness: Dict[str, dict]


@dataclasses.dataclass
class IdentifiabilityReport:
    """What the window can tell about the parameters.

    Attributes
    ----------
    names : tuple of str
        Parameter names (columns of the Jacobian).
    singular_values : list of float
        Singular values of the scaled Jacobian, descending.
    relative_singular_values : list of float
        The same over the largest.
    rank : int
        Numerical rank (relative singular values above ``unidentifiable_rtol``).
    unidentifiable_rtol, weak_rtol, loading_threshold : float
        Thresholds used (see the module docstring).
    directions : list of dict
        The unresolved and weak directions, weakest first: ``kind``
        (``'unidentifiable'`` or ``'weak'``), ``relative_singular_value`` and
        ``coefficients`` (relative parameter changes by name, unit vector,
        largest coefficient positive).
    unidentifiable : dict
        By name: the parameter loads on an unresolved direction.
    weak : dict
        By name: the parameter loads on a weak (but resolved) direction.
    combinations : list of dict
        Identifiable combinations (full model): ``name``, ``value``, ``std``
        (``None`` if it loads on an unresolved direction), ``unit``,
        ``description``.
    """

    names: tuple
    singular_values: List[float]
    relative_singular_values: List[float]
    rank: int
    unidentifiable_rtol: float
    weak_rtol: float
    loading_threshold: float
    directions: List[dict]
    unidentifiable: Dict[str, bool]
    weak: Dict[str, bool]
    combinations: List[dict]

    @property
    def unidentifiable_names(self) -> list:
        """Names of the unidentifiable parameters."""
        return [n for n in self.names if self.unidentifiable[n]]

    @property
    def weak_names(self) -> list:
        """Names of the weakly identifiable parameters."""
        return [n for n in self.names if self.weak[n]]

    def summary(self) -> str:
        """One line saying what cannot be resolved."""
        parts = [f'rank {self.rank} of {len(self.names)}']
        for direction in self.directions:
            coefficients = ', '.join(f'{c:+.2f} {n}' for n, c in
                                     direction['coefficients'].items()
                                     if abs(c) >= self.loading_threshold)
            parts.append(f'{direction["kind"]} direction ({coefficients}) at relative '
                         f'singular value {direction["relative_singular_value"]:.1e}')
        return '; '.join(parts)

    def to_json_dict(self) -> dict:
        """Plain-``dict`` form for JSON."""
        return {
            'rank': self.rank,
            'n_parameters': len(self.names),
            'singular_values': self.singular_values,
            'relative_singular_values': self.relative_singular_values,
            'unidentifiable_rtol': self.unidentifiable_rtol,
            'weak_rtol': self.weak_rtol,
            'loading_threshold': self.loading_threshold,
            'directions': self.directions,
            'unidentifiable': self.unidentifiable_names,
            'weak': self.weak_names,
            'combinations': self.combinations,
            'summary': self.summary(),
        }


def combination_gradients(parameters: Dict[str, float], V_x: float) -> Dict[str, np.ndarray]:
    """Gradients of ``log`` of the full model's combinations w.r.t. ``log(theta)``.

    Parameters
    ----------
    parameters : dict
        Full-model parameters by name.
    V_x : float
        Speed [m/s].

    Returns
    -------
    dict
        By combination name, a vector of length 7 in
        ``FULL_PARAMETER_NAMES`` order.
    """
    K_r, K_t = parameters['K_r'], parameters['K_t']
    G = K_r * V_x + K_t
    d_log_G = np.array([0, 0, 0, 0, 0, K_r * V_x / G, K_t / G])
    return {
        'G*K_p': d_log_G + np.array([1.0, 0, 0, 0, 0, 0, 0]),
        'G*K_c': d_log_G + np.array([0, 1.0, 0, 0, 0, 0, 0]),
        'K_t': np.array([0, 0, 0, 0, 0, 0, 1.0]),
    }


def residual_whiteness(residuals) -> dict:
    """Integrated autocorrelation time of one output's residual sequence.

    ``tau = 1 + 2 sum_k rho_k``, summed over the lags ``k >= 1`` up to the
    first lag whose autocorrelation ``rho_k`` is not positive (Geyer's
    initial positive sequence, simplified).

    Parameters
    ----------
    residuals : array_like, shape (N,)
        Residual time series of one output.

    Returns
    -------
    dict
        ``correlation_samples`` (tau, in samples), ``effective_samples``
        (``N / tau``) and ``std_inflation`` (``sqrt(tau)``).
    """
    r = np.asarray(residuals, dtype=float)
    r = r - r.mean()
    n = r.size
    energy = float(r @ r)
    if n < 3 or energy == 0.0 or not np.isfinite(energy):
        return {'correlation_samples': 1.0, 'effective_samples': float(n),
                'std_inflation': 1.0}
    size = 1 << int(np.ceil(np.log2(2 * n)))
    spectrum = np.fft.rfft(r, size)
    rho = np.fft.irfft(spectrum * np.conj(spectrum), size)[:n] / energy
    positive = rho[1:] > 0
    stop = int(np.argmin(positive)) if not np.all(positive) else n - 1
    tau = max(1.0, 1.0 + 2.0 * float(np.sum(rho[1:1 + stop])))
    return {'correlation_samples': tau, 'effective_samples': n / tau,
            'std_inflation': float(np.sqrt(tau))}


def _residual_groups(n_residuals: int, n_groups: int):
    size = n_residuals // n_groups
    return [slice(i * size, (i + 1) * size) for i in range(n_groups)]


def analyze_jacobian(jacobian, residuals, names: Sequence[str], parameters,
                     output_names: Sequence[str], model: str, V_x: float,
                     unidentifiable_rtol: float = DEFAULT_UNIDENTIFIABLE_RTOL,
                     weak_rtol: float = DEFAULT_WEAK_RTOL,
                     loading_threshold: float = DEFAULT_LOADING_THRESHOLD):
    """Analyze the scaled Jacobian: identifiability report and covariance.

    Parameters
    ----------
    jacobian : ndarray, shape (M, n)
        ``d r / d log(theta)`` of the normalized residuals at the optimum.
    residuals : ndarray, shape (M,)
        Normalized residuals at the optimum, output by output.
    names : sequence of str
        Parameter names.
    parameters : array_like, shape (n,)
        Parameter values at the optimum (model units).
    output_names : sequence of str
        The identified outputs, in the order of the residual blocks.
    model : {'full', 'simplified'}
        The full model also gets its identifiable combinations.
    V_x : float
        Speed [m/s].
    unidentifiable_rtol, weak_rtol, loading_threshold : float
        See the module docstring.

    Returns
    -------
    (IdentifiabilityReport, Uncertainty)
    """
    J = np.asarray(jacobian, dtype=float)
    r = np.asarray(residuals, dtype=float)
    theta = np.asarray(parameters, dtype=float).ravel()
    names = tuple(names)
    n = len(names)
    M = J.shape[0]
    if not np.all(np.isfinite(J)):
        raise ValueError('the Jacobian is not finite')
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    s_max = float(s[0]) if s.size and s[0] > 0 else 1.0
    relative = s / s_max
    keep = relative > unidentifiable_rtol
    rank = int(np.sum(keep))

    directions = []
    unidentifiable = {name: False for name in names}
    weak = {name: False for name in names}
    for k in np.argsort(relative):
        if relative[k] > weak_rtol:
            continue
        v = Vt[k].copy()
        if v[np.argmax(np.abs(v))] < 0:
            v = -v
        kind = 'unidentifiable' if relative[k] <= unidentifiable_rtol else 'weak'
        for name, coefficient in zip(names, v):
            if abs(coefficient) >= loading_threshold:
                (unidentifiable if kind == 'unidentifiable' else weak)[name] = True
        directions.append({'kind': kind, 'relative_singular_value': float(relative[k]),
                           'coefficients': {nm: float(c) for nm, c in zip(names, v)}})
    for name in names:
        if unidentifiable[name]:
            weak[name] = False

    # Truncated pseudo-inverse of J^T J and the sandwich covariance.
    inv_s2 = np.where(keep, 1.0 / np.where(keep, s, 1.0) ** 2, 0.0)
    A = (Vt.T * inv_s2) @ Vt
    groups = _residual_groups(M, len(output_names))
    residual_variance = {}
    meat = np.zeros((n, n))
    for name, group in zip(output_names, groups):
        m_o = group.stop - group.start
        dof = max(m_o - rank * m_o / M, 1.0)
        variance = float(r[group] @ r[group]) / dof
        residual_variance[name] = variance
        Jg = J[group]
        meat += variance * (Jg.T @ Jg)
    log_cov = A @ meat @ A
    D = np.diag(theta)
    cov = D @ log_cov @ D
    std = {}
    for i, name in enumerate(names):
        if unidentifiable[name]:
            std[name] = None
            cov[i, :] = np.nan
            cov[:, i] = np.nan
        else:
            std[name] = float(np.sqrt(max(cov[i, i], 0.0)))
    with np.errstate(all='ignore'):
        scale = np.sqrt(np.diag(cov))
        correlation = cov / np.outer(scale, scale)
    whiteness = {name: residual_whiteness(r[group]) for name, group in zip(output_names, groups)}
    uncertainty = Uncertainty(names, cov, std, correlation, log_cov, residual_variance,
                              whiteness)

    combinations = []
    if model == 'full':
        values = dict(zip(names, theta))
        combos = identifiable_combinations(values, V_x)
        gradients = combination_gradients(values, V_x)
        null_basis = Vt[~keep]
        for name in COMBINATION_NAMES:
            g = gradients[name]
            leak = float(np.linalg.norm(null_basis @ g) / np.linalg.norm(g)) \
                if null_basis.size else 0.0
            value = float(combos[name])
            combo_std = None if leak >= loading_threshold else \
                float(abs(value) * np.sqrt(max(g @ log_cov @ g, 0.0)))
            combinations.append({'name': name, 'value': value, 'std': combo_std,
                                 'unit': _COMBINATION_UNITS[name],
                                 'description': _COMBINATION_DESCRIPTIONS[name]})
    report = IdentifiabilityReport(names, [float(v) for v in s],
                                   [float(v) for v in relative], rank,
                                   float(unidentifiable_rtol), float(weak_rtol),
                                   float(loading_threshold), directions, unidentifiable,
                                   weak, combinations)
    return report, uncertainty


def add_log_covariance(report: IdentifiabilityReport, uncertainty: Uncertainty,
                       extra: np.ndarray, parameters: Dict[str, float], V_x: float) -> dict:
    """Add an independent error's covariance of ``log(theta)`` to a fit's, in place.

    The standard errors, the covariance, the correlations and the
    combinations' standard errors follow (unidentifiable parameters keep
    ``None``).  Returns, by name, the factor by which each standard error
    grew.

    Parameters
    ----------
    report, uncertainty
        Of :func:`analyze_jacobian` (and any inflation since).
    extra : ndarray, shape (n, n)
        Covariance of the relative parameter errors (``log(theta)``).
    parameters : dict
        The estimates (model units).
    V_x : float
        Speed of the combinations [m/s].
    """
    names = list(uncertainty.names)
    theta = np.array([parameters[n] for n in names], dtype=float)
    extra = 0.5 * (np.asarray(extra, dtype=float) + np.asarray(extra, dtype=float).T)
    old = dict(uncertainty.std)
    log_cov = uncertainty.log_covariance + extra
    uncertainty.log_covariance = log_cov
    D = np.diag(theta)
    cov = D @ log_cov @ D
    grown = {}
    for i, name in enumerate(names):
        if report.unidentifiable.get(name):
            cov[i, :] = np.nan
            cov[:, i] = np.nan
            continue
        std = float(np.sqrt(max(cov[i, i], 0.0)))
        if old[name]:
            grown[name] = std / old[name]
        uncertainty.std[name] = std
    uncertainty.covariance = cov
    with np.errstate(all='ignore'):
        scale = np.sqrt(np.diag(cov))
        uncertainty.correlation = cov / np.outer(scale, scale)
    if report.combinations:
        gradients = combination_gradients(dict(zip(names, theta)), V_x)
        for combination in report.combinations:
            if combination['std'] is None:
                continue
            g = gradients[combination['name']]
            std = float(abs(combination['value']) * np.sqrt(max(g @ log_cov @ g, 0.0)))
            grown[combination['name']] = std / combination['std'] if combination['std'] \
                else None
            combination['std'] = std
    return grown
