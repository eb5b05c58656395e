"""Reading and writing signal tables (CSV), with clear errors for bad input.

Columns (SI units): ``t`` [s], ``curvature`` [1/m], ``lateral_error`` [m],
``torque`` [N m] (driver torque on the steering wheel), ``wheel_angle`` [rad]
(steering-wheel angle), and optionally the signals a car measures
(:data:`OPTIONAL_COLUMNS`): ``speed`` [m/s], ``yaw_rate`` [rad/s],
``heading_error`` [rad] (the heading to the lane, psi_L) and
``lateral_acceleration`` [m/s^2].  Left positive (REP 103).
"""

from __future__ import annotations

import array
import csv
import dataclasses
import os
from typing import Optional, Sequence

import numpy as np

__all__ = [
    'SIGNAL_COLUMNS',
    'OPTIONAL_COLUMNS',
    'ALL_COLUMNS',
    'MAX_CSV_ROWS',
    'InputDataError',
    'SignalTable',
    'read_signal_csv',
    'write_signal_csv',
    'resample_uniform',
    'PLAUSIBLE_MAGNITUDE',
    'check_magnitudes',
    'fsync_directory',
]

SIGNAL_COLUMNS = ('t', 'curvature', 'lateral_error', 'torque', 'wheel_angle')
#: Columns a table may have besides :data:`SIGNAL_COLUMNS`: measured speed
#: [m/s] (the model is then evaluated at it, :mod:`steer_model.lpv`) and the
#: vehicle sensors the observer fuses (:mod:`steer_model.observer`).
OPTIONAL_COLUMNS = ('speed', 'yaw_rate', 'heading_error', 'lateral_acceleration')
ALL_COLUMNS = SIGNAL_COLUMNS + OPTIONAL_COLUMNS

#: Most data rows :func:`read_signal_csv` reads by default: 10 million (a day
#: at 100 Hz is 8.6 million; 400 MB of floats for the five columns).  A file
#: beyond it is refused at the first extra row instead of filling memory.
MAX_CSV_ROWS = 10_000_000


class InputDataError(ValueError):
    """Input data that cannot be used, with a message saying why."""


@dataclasses.dataclass
class SignalTable:
    """Sampled signals, each a float array of shape (N,); outputs may be ``None``.

    The :data:`OPTIONAL_COLUMNS` (speed and vehicle sensors) are ``None``
    where not measured.
    """

    t: np.ndarray
    curvature: np.ndarray
    lateral_error: np.ndarray
    torque: Optional[np.ndarray] = None
    wheel_angle: Optional[np.ndarray] = None
    speed: Optional[np.ndarray] = None
    yaw_rate: Optional[np.ndarray] = None
    heading_error: Optional[np.ndarray] = None
    lateral_acceleration: Optional[np.ndarray] = None

    @property
    def sensors(self) -> tuple:
        """Names of the optional columns present (:data:`OPTIONAL_COLUMNS` order)."""
        return tuple(n for n in OPTIONAL_COLUMNS if getattr(self, n) is not None)

    def replace(self, **changes) -> 'SignalTable':
        """Return a copy with some columns replaced (e.g. ``speed=None``)."""
        return dataclasses.replace(self, **changes)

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
        return SignalTable(*(cut(getattr(self, n)) for n in ALL_COLUMNS))


#: Largest magnitude of each signal that can be a steering signal in SI units
#: (:func:`check_magnitudes`): a curvature of 1/m is a 1 m radius, 50 m of
#: lateral error is many lanes, 200 N m is ten times what a driver can hold on
#: a steering wheel, 30 rad are almost five turns of it.  A value beyond is a
#: wrong unit (mm, degrees, N mm) or not a steering signal.
PLAUSIBLE_MAGNITUDE = {'curvature': 1.0, 'lateral_error': 50.0, 'torque': 200.0,
                       'wheel_angle': 30.0, 'speed': 100.0, 'yaw_rate': 5.0,
                       'heading_error': 1.6, 'lateral_acceleration': 30.0}
_UNITS = {'curvature': '1/m', 'lateral_error': 'm', 'torque': 'N m', 'wheel_angle': 'rad',
          'speed': 'm/s', 'yaw_rate': 'rad/s', 'heading_error': 'rad',
          'lateral_acceleration': 'm/s^2'}


def check_magnitudes(table: 'SignalTable', label: str = '') -> None:
    """Refuse signals beyond :data:`PLAUSIBLE_MAGNITUDE` (a wrong unit).

    Raises
    ------
    InputDataError
        Naming the signal, its largest magnitude and the SI unit expected.
    """
    prefix = f'{label}: ' if label else ''
    for name, limit in PLAUSIBLE_MAGNITUDE.items():
        values = getattr(table, name, None)
        if values is None or not len(values):
            continue
        values = np.asarray(values, dtype=float)
        peak = float(np.max(np.abs(values)))
        if peak > limit:
            at = int(np.argmax(np.abs(values)))
            raise InputDataError(
                f'{prefix}{name} reaches {values[at]:.6g} at t = {table.t[at]:.6g} s, beyond '
                f'the {limit:g} {_UNITS[name]} a steering signal can have: the signals must be '
                'SI (t [s], curvature [1/m], lateral_error [m], torque [N m], wheel_angle '
                '[rad], speed [m/s], yaw_rate [rad/s], heading_error [rad], '
                'lateral_acceleration [m/s^2]); a wrong unit (mm, degrees, km/h)?')


#: Longest line [characters] of a signal CSV: a line without a newline for longer than this
#: (binary data, one huge field) is refused before it is held in memory.
MAX_CSV_LINE = 1 << 16


def _bounded_lines(handle, path: str):
    """Yield the lines of a text file, refusing one longer than :data:`MAX_CSV_LINE`."""
    number = 0
    while True:
        text = handle.readline(MAX_CSV_LINE + 1)
        if not text:
            return
        number += 1
        if len(text) > MAX_CSV_LINE and not text.endswith(('\n', '\r')):
            raise InputDataError(f'{path}: line {number} is longer than {MAX_CSV_LINE} '
                                 'characters (not a signal CSV file?)')
        yield text


def read_signal_csv(path, required: Sequence[str] = SIGNAL_COLUMNS,
                    min_samples: int = 2, max_rows: Optional[int] = MAX_CSV_ROWS
                    ) -> SignalTable:
    """Read a signal CSV (header row, comma-separated) and check it.

    The rows are parsed one at a time into float arrays (8 bytes per value),
    so memory stays proportional to the numbers read, not to the text.

    Parameters
    ----------
    path : path-like
    required : sequence of str
        Columns that must be present.
    min_samples : int
        Fewest data rows accepted.
    max_rows : int or None
        Most data rows accepted (default :data:`MAX_CSV_ROWS`); reading stops
        with an error at the first row beyond it.  ``None``: no limit.

    Raises
    ------
    InputDataError
        Missing file or columns, a column named twice, not a text file (or a
        line too long for a CSV field), non-numeric cells, NaN or infinite
        values, fewer than ``min_samples`` or more than ``max_rows`` rows, or
        time that does not increase.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputDataError(f'{path}: no such file')
    line = 1
    reader = None
    try:
        # utf-8-sig: a byte-order mark (spreadsheet exports) is not part of the first name
        with open(path, newline='', encoding='utf-8-sig') as handle:
            reader = csv.reader(_bounded_lines(handle, path))
            header = next(reader, None)
            if header is None:
                raise InputDataError(f'{path}: the file is empty')
            header = [h.strip() for h in header]
            missing = [c for c in required if c not in header]
            if missing:
                shown = ', '.join(header)
                if len(shown) > 200:
                    shown = shown[:200] + '...'
                raise InputDataError(f'{path}: missing column(s) {", ".join(missing)} '
                                     f'(found {shown or "none"})')
            names = [n for n in ALL_COLUMNS if n in header]
            twice = [n for n in names if header.count(n) > 1]
            if twice:
                raise InputDataError(f'{path}: column(s) {", ".join(twice)} appear more '
                                     'than once in the header')
            indices = [header.index(n) for n in names]
            columns = {n: array.array('d') for n in names}
            lines = array.array('q')
            targets = list(zip(names, indices, (columns[n].append for n in names)))
            for row in reader:
                line = reader.line_num
                if not row or not any(c.strip() for c in row):
                    continue
                if max_rows is not None and len(lines) >= max_rows:
                    raise InputDataError(f'{path}: more than {max_rows} data rows (line '
                                         f'{line}); cut the file into shorter windows')
                for name, index, append in targets:
                    try:
                        append(float(row[index]))
                    except (IndexError, ValueError):
                        cell = row[index] if index < len(row) else ''
                        if len(cell) > 40:
                            cell = cell[:40] + '...'
                        raise InputDataError(f'{path}: line {line}: column {name} is not a '
                                             f'number ({cell!r})') from None
                lines.append(line)
    except UnicodeDecodeError:
        raise InputDataError(f'{path}: not a text CSV file (not UTF-8)') from None
    except csv.Error as error:
        where = reader.line_num if reader is not None else line
        raise InputDataError(f'{path}: line {where}: not a CSV file ({error})') from None
    if len(lines) < min_samples:
        raise InputDataError(f'{path}: {len(lines)} data row(s); at least {min_samples} needed')
    values = {n: np.frombuffer(columns[n], dtype=np.float64) for n in names}
    line_numbers = np.frombuffer(lines, dtype=np.int64)
    for name in names:
        bad = ~np.isfinite(values[name])
        if np.any(bad):
            first = int(np.argmax(bad))
            raise InputDataError(f'{path}: line {line_numbers[first]}: column {name} is '
                                 f'{values[name][first]} (NaN or infinite values are not '
                                 'allowed)')
    t = values['t']
    steps = np.diff(t)
    if np.any(steps <= 0):
        first = int(np.argmax(steps <= 0))
        what = 'repeated' if steps[first] == 0 else 'going backwards'
        raise InputDataError(f'{path}: line {line_numbers[first + 1]}: time does not increase '
                             f'(t = {t[first]:.9g} then {t[first + 1]:.9g}: {what})')
    return SignalTable(t, *(values.get(n) for n in ALL_COLUMNS[1:]))


def write_signal_csv(path, table: SignalTable) -> None:
    """Write a signal table as CSV: the columns of :data:`ALL_COLUMNS` it has.

    The file is written to a temporary name and renamed, so a failure never
    leaves half a file.
    """
    path = os.fspath(path)
    directory = os.path.dirname(path)
    if directory:
        os.makedirs(directory, exist_ok=True)
    names = [n for n in ALL_COLUMNS if getattr(table, n) is not None]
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


def fsync_directory(path) -> None:
    """Make a rename or a new file in the directory ``path`` durable.

    ``fsync`` of the directory itself (POSIX); silently nothing where the
    platform or the file system does not allow it.
    """
    try:
        handle = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(handle)
    except OSError:
        pass
    finally:
        os.close(handle)


def resample_uniform(table: SignalTable, dt: Optional[float] = None,
                     rtol: float = 1e-3, max_samples: Optional[int] = MAX_CSV_ROWS):
    """Resample onto a uniform time base by linear interpolation if needed.

    Parameters
    ----------
    table : SignalTable
    dt : float, optional
        Target sample time [s]; default the median interval of ``table``.
    rtol : float
        Relative tolerance on the intervals below which the time base counts
        as uniform already.
    max_samples : int or None
        Most samples the resampled table may have (default
        :data:`MAX_CSV_ROWS`); a time base that would need more (a gap of
        years, a time in the wrong unit) raises :class:`InputDataError`
        before anything is allocated.  ``None``: no limit.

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
    span = float(table.t[-1] - table.t[0])
    count = span / target + 1e-9
    if not np.isfinite(count) or (max_samples is not None and count >= max_samples):
        largest = int(np.argmax(steps))
        raise InputDataError(
            f'the time base spans {span:.6g} s: resampling it onto {target:g} s steps would '
            f'make more than {max_samples or 2**63} samples from {len(table)} (largest step '
            f'{steps[largest]:.6g} s, after t = {table.t[largest]:.6g}); is t in seconds?')
    n = int(np.floor(count)) + 1
    t_new = table.t[0] + np.arange(n) * target

    def interp(a):
        return None if a is None else np.interp(t_new, table.t, a)
    return SignalTable(t_new, *(interp(getattr(table, n)) for n in ALL_COLUMNS[1:])), True
