"""The noise model's whitening filter ``A(q)`` on many columns, compiled.

The closed-loop method whitens its regressors, residuals and observer-error
responses by the AR polynomial ``A(q) = 1 + a_1 q^-1 + ... + a_n q^-n`` of
its noise model (:class:`steer_estimator.closed_loop.NoiseModel`, order 16 by
default) hundreds of times per fit.  ``scipy.signal.lfilter(A, [1], x,
axis=0)`` and ``numpy.convolve`` give the same numbers, but they compute each
output sample as its own dot product of ``n + 1`` terms (a function call per
sample, a Python call per column): measured, a quarter of a fit's CPU time.
Why hand-written: the loops below are the same multiply-adds, taken a tap at a
time over whole columns (contiguous, so the compiler vectorizes them), with
no call per sample.  The sums run over the taps in order (``a_0 x_k + a_1
x_{k-1} + ...``); ``numpy.convolve``'s dot products add in another order, so
the two agree to rounding, not to the last bit.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ['fir_valid', 'fir_from_rest']


@numba.njit(cache=True)
def _valid_kernel(polynomial, x, start, out):  # pragma: no cover - compiled
    # out[j, k] = sum_i polynomial[i] x[start + k - i, j], k = 0 .. N - start - 1
    taps = polynomial.size
    n_out = out.shape[1]
    for j in range(x.shape[1]):
        column = x[:, j].copy()
        row = out[j]
        first = polynomial[0]
        # slices first: with indices from 0 the loops need no negative-index check
        # and vectorize
        segment = column[start:start + n_out]
        for k in range(n_out):
            row[k] = first * segment[k]
        for i in range(1, taps):
            tap = polynomial[i]
            segment = column[start - i:start - i + n_out]
            for k in range(n_out):
                row[k] += tap * segment[k]


@numba.njit(cache=True)
def _from_rest_kernel(polynomial, x, out):  # pragma: no cover - compiled
    # out[p, k, r] = sum_{i <= k} polynomial[i] x[p, k - i, r] (a zero past), the taps
    # added in order as numpy's whole-array version did (the same bits)
    taps = polynomial.size
    members, n, columns = x.shape
    first = polynomial[0]
    size = n * columns
    for p in range(members):
        # flat views: sample k, column r at k * columns + r; the lag i is a shift by
        # i * columns (indices from 0: no negative-index check, vectorized loops)
        source = x[p].reshape(size)
        target = out[p].reshape(size)
        for k in range(size):
            target[k] = first * source[k]
        for i in range(1, taps):
            tap = polynomial[i]
            shift = i * columns
            if shift >= size:
                break
            later = target[shift:]
            earlier = source[:size - shift]
            for k in range(size - shift):
                later[k] += tap * earlier[k]


def fir_valid(polynomial, x, start: int) -> np.ndarray:
    """Return ``A(q) x`` along axis 0 from sample ``start`` on (full overlaps only).

    What ``scipy.signal.lfilter(polynomial, [1], x, axis=0)[start:]`` returns
    for ``start >= len(polynomial) - 1``, to rounding.

    Parameters
    ----------
    polynomial : array_like, shape (n + 1,)
        ``[1, a_1, ..., a_n]`` (any leading coefficient).
    x : array_like, shape (N,) or (N, c)
        Signals, one per column [any unit].
    start : int
        First output sample, at least ``n``.

    Returns
    -------
    ndarray, shape (N - start,) or (N - start, c)
        Column-major (Fortran order) for 2-D ``x``, as ``lfilter``'s result.
    """
    polynomial = np.ascontiguousarray(polynomial, dtype=float)
    x = np.asarray(x, dtype=float)
    start = int(start)
    if start < polynomial.size - 1:
        raise ValueError(f'start {start} is before the first full overlap '
                         f'({polynomial.size - 1})')
    columns = x[:, None] if x.ndim == 1 else x
    out = np.empty((columns.shape[1], max(columns.shape[0] - start, 0)))
    _valid_kernel(polynomial, columns, start, out)
    return out[0] if x.ndim == 1 else out.T


def fir_from_rest(polynomial, x) -> np.ndarray:
    """Return ``A(q) x`` along axis 1 of ``x`` (P, N, r) from a zero past.

    What ``scipy.signal.lfilter(polynomial, [1], x, axis=1)`` returns, to
    rounding (lfilter runs a 3-D array one column at a time through
    ``numpy.apply_along_axis``).

    Parameters
    ----------
    polynomial : array_like, shape (n + 1,)
    x : ndarray, shape (P, N, r)

    Returns
    -------
    ndarray, shape (P, N, r)
    """
    polynomial = np.ascontiguousarray(polynomial, dtype=float)
    x = np.ascontiguousarray(x, dtype=float)
    out = np.empty_like(x)
    _from_rest_kernel(polynomial, x, out)
    return out
