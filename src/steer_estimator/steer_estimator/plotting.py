"""PNG figures of fits: data against model, and parameters per repetition."""

from __future__ import annotations

import os
from typing import Mapping, Optional

import numpy as np
from steer_model.io import SignalTable

__all__ = ['plot_fit', 'plot_repetitions']


def _save(fig, path) -> None:
    """Save to a temporary name and rename, so a failure leaves no half file."""
    path = os.fspath(path)
    directory = os.path.dirname(path)
    if directory:
        os.makedirs(directory, exist_ok=True)
    tmp = f'{path}.tmp{os.getpid()}.png'
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def plot_fit(path, data: SignalTable, predicted: SignalTable, title: str = '',
             closed_loop: bool = False) -> None:
    """Measured signals with the fitted model's dashed on top.

    Parameters
    ----------
    path : str or path-like
        Output PNG.
    data : SignalTable
        Measured window.
    predicted : SignalTable
        Model outputs (e.g. :func:`steer_estimator.estimation.predict`).
    title : str
    closed_loop : bool
        ``predicted`` is the closed-loop method's: the torque of the driver
        model from the measured inputs, the lateral error and wheel angle of
        the fitted driver driving the road in closed loop (labelled so).
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    driven = 'fitted driver in closed loop (road only)'
    rows = (('curvature', 'curvature [1/m]', None),
            ('lateral_error', 'lateral error [m]', driven if closed_loop else None),
            ('torque', 'driver torque [N m]',
             'driver model (measured inputs)' if closed_loop else 'model'),
            ('wheel_angle', 'steering-wheel angle [rad]', driven if closed_loop else 'model'))
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    for ax, (name, label, fitted) in zip(axes, rows):
        ax.plot(data.t, getattr(data, name), lw=1.2, label='data')
        if fitted:
            ax.plot(predicted.t, getattr(predicted, name), '--', lw=1.0, label=fitted)
            ax.legend(loc='upper right', fontsize=8)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel('time [s]')
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot_repetitions(path, names, table, truth: Optional[Mapping] = None,
                     best_index: Optional[int] = None, title: str = '') -> None:
    """Estimated parameters of every repetition, one panel per parameter.

    Parameters
    ----------
    path : str or path-like
        Output PNG.
    names : sequence of str
        Parameter names.
    table : array_like, shape (repetitions, n)
        Estimates per repetition.
    truth : mapping, optional
        Drawn as a horizontal line.
    best_index : int, optional
        Repetition marked as the best.
    title : str
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    table = np.atleast_2d(np.asarray(table, dtype=float))
    n = len(names)
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 2.6 * rows), squeeze=False)
    repetition = np.arange(1, table.shape[0] + 1)
    for k, name in enumerate(names):
        ax = axes[k // cols][k % cols]
        ax.plot(repetition, table[:, k], 'o', ms=4)
        if best_index is not None:
            ax.plot(repetition[best_index], table[best_index, k], 'o', ms=7, mfc='none',
                    color='C3', label='best')
        if truth is not None and name in truth:
            ax.axhline(float(truth[name]), color='k', lw=1.0, ls='--', label='truth')
        ax.set_title(name)
        ax.set_xlabel('repetition')
        ax.grid(True, alpha=0.3)
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].axis('off')
    if best_index is not None or truth is not None:
        axes[0][0].legend(loc='best', fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
