"""Persistent-excitation check of the identification inputs (thesis section 2-3).

A scalar input sequence ``u`` is persistently exciting of order ``n`` when the
Hankel matrix ::

    [ u(0)    u(1)  ...  u(N-1)   ]
    [ u(1)    u(2)  ...  u(N)     ]
    [  ...                        ]
    [ u(n-1)  u(n)  ...  u(N+n-2) ]

has full rank ``n``.  The model has ``n = 8`` states, so each of the two
inputs (road curvature and lateral error) must be persistently exciting of
order 8: a constant signal has rank 1, a ramp or one sinusoid rank 2, zero
rank 0, and none of them can identify the model.

Numerical rank.  Each input is first divided by its RMS (so that the
curvature, ~1e-3 1/m, and the lateral error, ~0.1 m, are treated alike); the
rank is the number of singular values above ``rtol`` times the largest.
Exactly rank-deficient Hankel matrices of double-precision data have their
trailing singular values at the round-off level, about 1e-15 of the largest.
Smooth but genuinely exciting road signals sampled at 100 Hz have much smaller
trailing singular values than one might expect (consecutive samples are
nearly collinear): for the 60 s curvy road the smallest relative singular
value of order 8 is about 5e-8 for the curvature and 1.5e-11 for the lateral
error.  The default ``rtol = 1e-13`` sits between the two levels, a factor of
about 100 from each.  The margin (smallest relative singular value) is
reported so that a caller can see how close a window is.

The joint block Hankel matrix of both inputs is reported too (its rank may be
lower than 16 for noise-free closed-loop data, where the lateral error is a
linear filter of the curvature); it is informative only and not required.
"""

from __future__ import annotations

import dataclasses
from typing import Dict, Sequence

import numpy as np

__all__ = [
    'ExcitationError',
    'ExcitationReport',
    'DEFAULT_EXCITATION_ORDER',
    'DEFAULT_EXCITATION_RTOL',
    'hankel_matrix',
    'excitation_report',
    'require_excitation',
]

#: Order required: the number of states of the identification structure.
DEFAULT_EXCITATION_ORDER = 8
#: Relative singular-value tolerance of the numerical rank (see the module docstring).
DEFAULT_EXCITATION_RTOL = 1e-13


class ExcitationError(ValueError):
    """The window's inputs are not persistently exciting: the model cannot be identified."""


@dataclasses.dataclass
class ExcitationReport:
    """Result of the persistent-excitation check.

    Attributes
    ----------
    order : int
        Required order ``n`` (number of model states).
    rtol : float
        Relative singular-value tolerance of the numerical rank.
    ranks : dict
        Numerical Hankel rank of each input, by input name.
    smallest_relative_singular_value : dict
        ``s_n / s_1`` of each input's Hankel matrix (0 for a zero input).
    joint_rank : int
        Numerical rank of the block Hankel matrix of all inputs (informative).
    joint_relative_singular_values : list of float
        Its singular values over the largest.
    ok : bool
        Every input is persistently exciting of order ``order``.
    message : str
        Why the check failed (empty when ``ok``).
    """

    order: int
    rtol: float
    ranks: Dict[str, int]
    smallest_relative_singular_value: Dict[str, float]
    joint_rank: int
    joint_relative_singular_values: list
    ok: bool
    message: str = ''

    def to_json_dict(self) -> dict:
        """Plain-``dict`` form for JSON."""
        return dataclasses.asdict(self)


def hankel_matrix(signal, order: int) -> np.ndarray:
    """Hankel matrix of a scalar sequence, shape ``(order, N - order + 1)``.

    Row ``i`` is ``signal[i : N - order + 1 + i]`` (thesis section 2-3).
    """
    x = np.asarray(signal, dtype=float).ravel()
    if x.size < order:
        raise ValueError(f'a Hankel matrix of order {order} needs at least {order} samples, '
                         f'got {x.size}')
    return np.lib.stride_tricks.sliding_window_view(x, x.size - order + 1)


def _relative_singular_values(matrix: np.ndarray) -> np.ndarray:
    """Singular values of a wide ``matrix`` (rows <= columns) over the largest.

    Those of the triangular factor of its transpose's QR (``H^T = Q R``:
    ``H`` and ``R^T`` have the same singular values; a QR first is how SVD
    algorithms treat a long matrix anyway), three times faster than
    ``numpy.linalg.svd`` of the strided Hankel view (measured: 2.2 against
    7.3 ms for a window's three matrices of 6,000 columns; the same values
    to 1e-16 of the largest, ``test_fast_paths.py``).
    """
    matrix = np.asarray(matrix, dtype=float)
    if matrix.shape[0] < matrix.shape[1] and matrix.shape[0] > 0:
        matrix = np.linalg.qr(matrix.T, mode='r')
    sv = np.linalg.svd(matrix, compute_uv=False)
    if sv.size == 0 or sv[0] == 0 or not np.isfinite(sv[0]):
        return np.zeros(sv.size)
    return sv / sv[0]


def excitation_report(inputs, names: Sequence[str] = ('curvature', 'lateral_error'),
                      order: int = DEFAULT_EXCITATION_ORDER,
                      rtol: float = DEFAULT_EXCITATION_RTOL) -> ExcitationReport:
    """Check that every input is persistently exciting of order ``order``.

    Parameters
    ----------
    inputs : array_like, shape (N, m)
        Input samples (curvature [1/m], lateral error [m]).
    names : sequence of str
        Names of the ``m`` inputs, for the report and the message.
    order : int
        Required order (8 for the steering model).
    rtol : float
        Relative tolerance on the singular values (see the module docstring).

    Returns
    -------
    ExcitationReport
    """
    u = np.asarray(inputs, dtype=float)
    if u.ndim != 2 or u.shape[1] != len(names):
        raise ValueError(f'inputs must have shape (N, {len(names)}), got {u.shape}')
    ranks, margins, scaled = {}, {}, []
    problems = []
    for column, name in enumerate(names):
        x = u[:, column]
        rms = float(np.sqrt(np.mean(x ** 2))) if x.size else 0.0
        if rms == 0.0 or not np.isfinite(rms):
            ranks[name] = 0
            margins[name] = 0.0
            scaled.append(np.zeros_like(x))
            problems.append(f'{name} is identically zero')
            continue
        x = x / rms
        scaled.append(x)
        rel = _relative_singular_values(hankel_matrix(x, order))
        rank = int(np.sum(rel > rtol))
        ranks[name] = rank
        margins[name] = float(rel[-1])
        if rank < order:
            kind = ' (constant)' if rank == 1 and np.ptp(x) == 0 else ''
            problems.append(f'{name}{kind} has Hankel rank {rank} < {order}')
    joint = np.vstack([hankel_matrix(x, order) for x in scaled])
    joint_rel = _relative_singular_values(joint)
    ok = not problems
    message = '' if ok else (
        'the inputs are not persistently exciting of order '
        f'{order} (thesis section 2-3): ' + '; '.join(problems)
        + ' -- the window cannot identify the model')
    return ExcitationReport(order, float(rtol), ranks, margins, int(np.sum(joint_rel > rtol)),
                            [float(v) for v in joint_rel], ok, message)


def require_excitation(inputs, names: Sequence[str] = ('curvature', 'lateral_error'),
                       order: int = DEFAULT_EXCITATION_ORDER,
                       rtol: float = DEFAULT_EXCITATION_RTOL) -> ExcitationReport:
    """Like :func:`excitation_report`, but raise :class:`ExcitationError` on failure."""
    report = excitation_report(inputs, names, order, rtol)
    if not report.ok:
        raise ExcitationError(report.message)
    return report
