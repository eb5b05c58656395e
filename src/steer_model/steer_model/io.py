"""Reading and writing signal tables (CSV), with clear errors for bad input.

Columns (SI units): ``t`` [s], ``curvature`` [1/m], ``lateral_error`` [m],
``torque`` [N m] (driver torque on the steering wheel), ``wheel_angle`` [rad]
(steering-wheel angle).  Left positive (REP 103).
"""

from __future__ import annotations

import csv
import dataclasses
import os
from typing import Optional, Sequence

import numpy as np

__all__ = [
    'SIGNAL_COLUMNS',
    'InputDataError',
    'SignalTable',
    'read_signal_csv',
    'write_signal_csv',
    'resample_uniform',
]

SIGNAL_COLUMNS = ('t', 'curvature', 'lateral_error', 'torque', 'wheel_angle')


class InputDataError(ValueError):
    """Input data that cannot be used, with a message saying why."""


@dataclasses.dataclass
class SignalTable:
    """Sampled signals, each a float array of shape (N,); outputs may be ``None``."""

    t: np.ndarray
    curvature: np.ndarray
    lateral_error: np.ndarray
    torque: Optional[np.ndarray] = None
    wheel_angle: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def dt(self) -> float:
        """Median sample interval [s]."""
        return float(np.median(np.diff(self.t)))

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]`` [s]."""
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    def inputs(self) -> np.ndarray:
        """Identification-structure inputs ``[curvature, lateral_error]``, (N, 2)."""
        return np.column_stack([self.curvature, self.lateral_error])

    def outputs(self) -> np.ndarray:
        """Return the outputs ``[torque, wheel_angle]``, (N, 2)."""
        if self.torque is None or self.wheel_angle is None:
            raise InputDataError('the data has no torque and wheel_angle columns')
        return np.column_stack([self.torque, self.wheel_angle])

    def slice(self, start: int, stop: int) -> 'SignalTable':
        """Return the samples ``start:stop``."""
        def cut(a):
            return None if a is None else a[start:stop]
        return SignalTable(self.t[start:stop], self.curvature[start:stop],
                           self.lateral_error[start:stop], cut(self.torque),
                           cut(self.wheel_angle))


def read_signal_csv(path, required: Sequence[str] = SIGNAL_COLUMNS,
                    min_samples: int = 2) -> SignalTable:
    """Read a signal CSV (header row, comma-separated) and check it.

    Raises
    ------
    InputDataError
        Missing file or columns, non-numeric cells, NaN or infinite values,
        fewer than ``min_samples`` rows, or time that does not increase.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputDataError(f'{path}: no such file')
    try:
        with open(path, newline='') as handle:
            reader = csv.reader(handle)
            header = next(reader, None)
            if header is None:
                raise InputDataError(f'{path}: the file is empty')
            header = [h.strip() for h in header]
            rows = [row for row in reader if row and any(c.strip() for c in row)]
    except UnicodeDecodeError:
        raise InputDataError(f'{path}: not a text CSV file') from None
    missing = [c for c in required if c not in header]
    if missing:
        raise InputDataError(f'{path}: missing column(s) {", ".join(missing)} '
                             f'(found {", ".join(header) or "none"})')
    if len(rows) < min_samples:
        raise InputDataError(f'{path}: {len(rows)} data row(s); at least {min_samples} needed')
    columns = {}
    for name in SIGNAL_COLUMNS:
        if name not in header:
            continue
        index = header.index(name)
        values = np.empty(len(rows))
        for line, row in enumerate(rows, start=2):
            try:
                values[line - 2] = float(row[index])
            except (IndexError, ValueError):
                cell = row[index] if index < len(row) else ''
                raise InputDataError(f'{path}: line {line}: column {name} is not a number '
                                     f'({cell!r})') from None
        bad = ~np.isfinite(values)
        if np.any(bad):
            first = int(np.argmax(bad))
            raise InputDataError(f'{path}: line {first + 2}: column {name} is '
                                 f'{values[first]} (NaN or infinite values are not allowed)')
        columns[name] = values
    t = columns['t']
    steps = np.diff(t)
    if np.any(steps <= 0):
        first = int(np.argmax(steps <= 0))
        raise InputDataError(f'{path}: line {first + 3}: time does not increase '
                             f'(t = {t[first]:g} then {t[first + 1]:g})')
    return SignalTable(t, columns.get('curvature'), columns.get('lateral_error'),
                       columns.get('torque'), columns.get('wheel_angle'))


def write_signal_csv(path, table: SignalTable) -> None:
    """Write a signal table as CSV with the columns of :data:`SIGNAL_COLUMNS`.

    The file is written to a temporary name and renamed, so a failure never
    leaves half a file.
    """
    path = os.fspath(path)
    directory = os.path.dirname(path)
    if directory:
        os.makedirs(directory, exist_ok=True)
    names = [n for n in SIGNAL_COLUMNS if getattr(table, n) is not None]
    data = np.column_stack([getattr(table, n) for n in names])
    tmp = f'{path}.tmp{os.getpid()}'
    try:
        with open(tmp, 'w', newline='') as handle:
            handle.write(','.join(names) + '\n')
            np.savetxt(handle, data, delimiter=',', fmt='%.10g')
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def resample_uniform(table: SignalTable, dt: Optional[float] = None,
                     rtol: float = 1e-3):
    """Resample onto a uniform time base by linear interpolation if needed.

    Parameters
    ----------
    table : SignalTable
    dt : float, optional
        Target sample time [s]; default the median interval of ``table``.
    rtol : float
        Relative tolerance on the intervals below which the time base counts
        as uniform already.

    Returns
    -------
    (SignalTable, bool)
        The (possibly) resampled table and whether it was resampled.
    """
    steps = np.diff(table.t)
    target = float(np.median(steps)) if dt is None else float(dt)
    if target <= 0 or not np.isfinite(target):
        raise InputDataError(f'sample time must be positive, got {target!r}')
    if np.all(np.abs(steps - target) <= rtol * target):
        return table, False
    n = int(np.floor((table.t[-1] - table.t[0]) / target + 1e-9)) + 1
    t_new = table.t[0] + np.arange(n) * target

    def interp(a):
        return None if a is None else np.interp(t_new, table.t, a)
    return SignalTable(t_new, interp(table.curvature), interp(table.lateral_error),
                       interp(table.torque), interp(table.wheel_angle)), True
