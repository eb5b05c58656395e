"""PNG plots of signal tables (matplotlib, Agg backend)."""

from __future__ import annotations

import os

__all__ = ['plot_signals']

_LABELS = (
    ('curvature', 'curvature [1/m]'),
    ('lateral_error', 'lateral error [m]'),
    ('torque', 'driver torque [N m]'),
    ('wheel_angle', 'steering-wheel angle [rad]'),
)


def plot_signals(path, table, title: str = '', overlay=None, overlay_label: str = 'model'):
    """Plot the four signals of ``table`` against time and save a PNG.

    Parameters
    ----------
    path : str or path-like
        Output PNG.
    table : steer_model.io.SignalTable
    title : str
    overlay : SignalTable, optional
        A second table drawn dashed on top (e.g. a fitted model).
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    for ax, (name, label) in zip(axes, _LABELS):
        values = getattr(table, name)
        if values is not None:
            ax.plot(table.t, values, lw=1.2, label='data' if overlay is not None else None)
        if overlay is not None and getattr(overlay, name) is not None:
            ax.plot(overlay.t, getattr(overlay, name), '--', lw=1.0, label=overlay_label)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    if overlay is not None:
        axes[2].legend(loc='upper right')
    axes[-1].set_xlabel('time [s]')
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    directory = os.path.dirname(os.fspath(path))
    if directory:
        os.makedirs(directory, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
