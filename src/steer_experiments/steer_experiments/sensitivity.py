"""Global (Sobol) sensitivity of the model's fit to its parameters (thesis section 3-3).

The thesis computes first-order Sobol indices (Eq. 3-6, 3-16) of the
steering-wheel-angle fit with respect to each parameter, sampled uniformly in
80 % to 120 % of a known set, with N = 2000 base samples.  Small first-order
indices mean that the output variance comes from interactions between
parameters, a sign of over-parameterization.  Here the indices come from
``scipy.stats.sobol_indices`` (Saltelli sampling with Jansen/Saltelli
estimators, first and total order), not from a hand-written estimator; scipy
needs a power of two, so the default is 2048 base samples.  Every base sample
matrix is simulated in one batched call.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np
import scipy.stats

from steer_model import (VehicleParameters, build_system, discretize, parameter_names,
                         sum_squared_error)
from steer_model.io import SignalTable

__all__ = ['SobolResult', 'sobol_sensitivity', 'plot_sobol']

_OUTPUT_INDEX = {'torque': 0, 'wheel_angle': 1}


@dataclasses.dataclass
class SobolResult:
    """First- and total-order Sobol indices of the fit cost.

    Attributes
    ----------
    names : tuple of str
        Parameter names.
    first_order, total_order : ndarray, shape (n_parameters,)
        Indices S_i and S_Ti (dimensionless, nominally in [0, 1]).
    first_order_interval, total_order_interval : ndarray, shape (2, n_parameters)
        Bootstrap 95 % confidence intervals (low, high).
    model, output : str
    spread : float
        Half-width of the uniform box, relative to the nominal values.
    base_samples : int
    evaluations : int
        Number of simulations run.
    """

    names: tuple
    first_order: np.ndarray
    total_order: np.ndarray
    first_order_interval: np.ndarray
    total_order_interval: np.ndarray
    model: str
    output: str
    spread: float
    base_samples: int
    evaluations: int

    def to_json_dict(self) -> dict:
        """Plain-JSON form (lists of floats, by parameter name)."""
        def by_name(values):
            return {n: float(v) for n, v in zip(self.names, values)}
        return {
            'model': self.model, 'output': self.output, 'spread': self.spread,
            'base_samples': self.base_samples, 'evaluations': self.evaluations,
            'first_order': by_name(self.first_order),
            'total_order': by_name(self.total_order),
            'first_order_interval': {n: [float(lo), float(hi)] for n, lo, hi in
                                     zip(self.names, *self.first_order_interval)},
            'total_order_interval': {n: [float(lo), float(hi)] for n, lo, hi in
                                     zip(self.names, *self.total_order_interval)},
        }


def sobol_sensitivity(data: SignalTable, nominal, model: str = 'full',
                      output: str = 'wheel_angle', spread: float = 0.2,
                      base_samples: int = 2048, seed: int = 0,
                      vehicle: Optional[VehicleParameters] = None,
                      dt: Optional[float] = None, bootstrap: int = 200) -> SobolResult:
    """Sobol indices of the normalized fit cost of ``output`` (thesis section 3-3).

    The scalar studied is the normalized sum of squared errors between the
    model output with the sampled parameters and the measured ``output`` of
    ``data`` (``1 - VAF/100`` before clipping), so that the indices say how
    much each parameter's variability explains the variability of the fit.

    Parameters
    ----------
    data : SignalTable
        Measured window (uniform time base) with torque and wheel angle.
    nominal : mapping
        Nominal parameter values of ``model`` (e.g. Table 2-2).
    model : {'full', 'simplified'}
    output : {'wheel_angle', 'torque'}
        Output whose fit is studied (the thesis used the wheel angle).
    spread : float
        The parameters are uniform in ``[(1 - spread) p, (1 + spread) p]``.
    base_samples : int
        Number of base samples N (a power of two).
    seed : int
    vehicle : VehicleParameters, optional
    dt : float, optional
        Sample time [s]; default the data's.
    bootstrap : int
        Bootstrap resamples for the confidence intervals (0 to skip).
    """
    if output not in _OUTPUT_INDEX:
        raise ValueError(f"output must be 'torque' or 'wheel_angle', got {output!r}")
    if not (0 < spread < 1):
        raise ValueError(f'spread must be in (0, 1), got {spread!r}')
    names = parameter_names(model)
    centre = np.array([float(nominal[n]) for n in names])
    if np.any(centre <= 0):
        raise ValueError('Sobol analysis needs positive nominal parameter values')
    dt = data.dt if dt is None else float(dt)
    inputs = data.inputs()
    target = data.outputs()
    column = _OUTPUT_INDEX[output]
    energy = float(np.sum(target[:, column] ** 2))
    if energy == 0:
        raise ValueError(f'the measured {output} is identically zero')
    counter = {'evaluations': 0}

    def cost(samples: np.ndarray) -> np.ndarray:
        # samples: (d, n) -> (n,) normalized SSE of the chosen output.
        params = samples.T
        system = discretize(build_system(params, vehicle, model, validate=False), dt)
        sse = sum_squared_error(system, inputs, target)[:, column]
        counter['evaluations'] += params.shape[0]
        return np.where(np.isfinite(sse), sse / energy, 1e6)

    dists = [scipy.stats.uniform(loc=(1 - spread) * c, scale=2 * spread * c) for c in centre]
    result = scipy.stats.sobol_indices(func=cost, n=base_samples, dists=dists,
                                       rng=np.random.default_rng(seed))
    if bootstrap:
        interval = result.bootstrap(confidence_level=0.95, n_resamples=bootstrap)
        first_ci = np.array([interval.first_order.confidence_interval.low,
                             interval.first_order.confidence_interval.high])
        total_ci = np.array([interval.total_order.confidence_interval.low,
                             interval.total_order.confidence_interval.high])
    else:
        first_ci = total_ci = np.full((2, len(names)), np.nan)
    return SobolResult(tuple(names), np.asarray(result.first_order),
                       np.asarray(result.total_order), first_ci, total_ci, model, output,
                       float(spread), int(base_samples), counter['evaluations'])


def plot_sobol(path, results, labels=None, title: str = '') -> None:
    """Bar chart of first-order (and total-order) indices of one or more results.

    Parameters
    ----------
    path : str or path-like
        Output PNG.
    results : SobolResult or sequence of SobolResult
        Results to compare; parameters are matched by name.
    labels : sequence of str, optional
        Legend labels (default ``model`` of each result).
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    if isinstance(results, SobolResult):
        results = [results]
    labels = labels or [r.model for r in results]
    names = list(results[0].names)
    for r in results[1:]:
        names += [n for n in r.names if n not in names]
    x = np.arange(len(names))
    width = 0.8 / (2 * len(results))
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, (r, label) in enumerate(zip(results, labels)):
        first = [r.first_order[r.names.index(n)] if n in r.names else np.nan for n in names]
        total = [r.total_order[r.names.index(n)] if n in r.names else np.nan for n in names]
        offset = (2 * i - len(results) + 0.5) * width
        ax.bar(x + offset, first, width, label=f'{label}: first order S_i')
        ax.bar(x + offset + width, total, width, alpha=0.5, label=f'{label}: total order S_Ti')
    ax.set_xticks(x)
    ax.set_xticklabels(names)
    ax.set_ylabel('Sobol index')
    ax.set_ylim(0, 1.05)
    ax.grid(True, axis='y', alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
