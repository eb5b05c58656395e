"""Goodness-of-fit and parameter-accuracy metrics of the thesis (section 3-1-3).

* :func:`vaf` -- Variance Accounted For, Eq. 3-4, in percent.
* :func:`euclidean_distance` -- Eq. 3-5, between two parameter vectors.
* :func:`relative_error` -- per-parameter ``(estimate - truth) / truth``.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

__all__ = [
    'vaf',
    'euclidean_distance',
    'relative_error',
]


def vaf(measured, predicted, axis=0) -> np.ndarray:
    """Variance Accounted For, thesis Eq. 3-4, in percent.

    ``VAF = max(0, 1 - sum (y - y_est)**2 / sum y**2) * 100``.  As in the
    thesis the denominator is the signal's energy, not its variance about the
    mean (the signals here are zero-mean on average).

    Parameters
    ----------
    measured : array_like, shape (N, ...)
        Measured signal ``y``.
    predicted : array_like, same shape
        Model output ``y_est``.
    axis : int
        Time axis.

    Returns
    -------
    float or ndarray
        VAF in percent, in [0, 100]; 0 where the prediction is not finite or
        the measured signal is identically zero.
    """
    y = np.asarray(measured, dtype=float)
    yhat = np.asarray(predicted, dtype=float)
    with np.errstate(all='ignore'):
        error = np.sum((y - yhat) ** 2, axis=axis)
        energy = np.sum(y ** 2, axis=axis)
        value = np.where(energy > 0, 1.0 - error / np.where(energy > 0, energy, 1.0), 0.0)
    value = np.where(np.isfinite(value), np.maximum(value, 0.0), 0.0) * 100.0
    return float(value) if np.ndim(value) == 0 else value


def _as_vector(values, names: Sequence[str]) -> np.ndarray:
    if isinstance(values, Mapping):
        return np.array([float(values[n]) for n in names])
    return np.asarray(values, dtype=float)


def euclidean_distance(estimate, truth, names: Sequence[str] = ()) -> float:
    """Euclidean distance between two parameter vectors, thesis Eq. 3-5.

    Computed on the raw values (mixed units, as in the thesis's tables),
    so large gains dominate it.

    Parameters
    ----------
    estimate, truth : mapping or array_like
        Parameter values; mappings are ordered by ``names``.
    names : sequence of str
        Parameter order when mappings are given.
    """
    a = _as_vector(estimate, names)
    b = _as_vector(truth, names)
    return float(np.sqrt(np.sum((a - b) ** 2)))


def relative_error(estimate: Mapping, truth: Mapping) -> dict:
    """Per-parameter relative error ``(estimate - truth) / truth`` (dimensionless).

    Only the names present in both mappings are compared; a zero truth gives
    ``nan``.
    """
    result = {}
    for name, true_value in truth.items():
        if name not in estimate:
            continue
        true_value = float(true_value)
        result[name] = (float(estimate[name]) - true_value) / true_value \
            if true_value != 0 else float('nan')
    return result
