"""Fault injection for the online loop, without ROS.

Streams of samples as the ``estimator`` node receives them -- ``(signal,
stamp, value)`` in arrival order, each with its arrival time -- are made
from a recorded or simulated drive (:func:`stream_from_table`), broken on
purpose by the fault functions, and played into the ROS-free cores:
:func:`run_estimator` drives a :class:`~steer_estimator.online.OnlineEstimator`
(a simulated wall clock, the diagnostics every ``report_period``, the fits
synchronously, as the node's worker would run them), :func:`run_controller`
drives a :class:`steer_controller.core.HumanLikeController` with rows
``(t, curvature, lateral_error, wheel_angle)``.  Used by the tests
(``test/test_faults.py``) and usable from ``bench/``.

Faults on a sample stream (each returns a new list; rows are the drive's
sample indices, every sample keeps its row):

- :func:`corrupt` -- NaN or infinite values;
- :func:`drop` -- samples that never arrive (a gap of one topic, a topic
  that stops and returns);
- :func:`delay` -- samples delivered later than younger ones (reordered);
- :func:`duplicate` -- samples delivered twice;
- :func:`restart` -- a second run whose stamps start again (a simulator
  restart; the same drive again is a bag loop), with old samples still
  queued on some topics;
- :func:`shift` -- stamps offset from a row on (a clock switch between wall
  time and ``/clock``: :data:`WALL_EPOCH_NS`);
- :func:`burst` -- rows delivered at ``factor`` times the rate.

:class:`FailingFit` is an engine that raises on chosen calls (a fit that
fails inside the worker).  Controller rows have their own faults
(:func:`controller_rows` and the ``row_*`` functions).  Units: stamps [ns],
times [s], SI values.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from typing import Callable, Dict, Iterable, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np
from steer_model.io import SignalTable

from steer_estimator.estimation import fit
from steer_estimator.online import (DiagnosticReport, FitOutcome, OnlineConfig, OnlineEstimator,
                                    ProfileRecord)
from steer_estimator.window import SIGNALS

__all__ = [
    'WALL_EPOCH_NS', 'Sample', 'stream_from_table', 'corrupt', 'drop', 'delay', 'duplicate',
    'restart', 'shift', 'burst', 'FailingFit', 'ManualClock', 'EstimatorRun', 'run_estimator',
    'quantity_errors', 'controller_rows', 'row_corrupt', 'row_duplicate', 'row_swap',
    'row_jump', 'row_burst', 'ControllerRun', 'run_controller',
]

#: A wall-clock stamp [ns] (2024-06-01T00:00:00Z): what a source on wall time stamps.
WALL_EPOCH_NS = 1_717_200_000 * 1_000_000_000


class Sample(NamedTuple):
    """One sample as delivered.

    Attributes
    ----------
    signal : str
        One of :data:`~steer_estimator.window.SIGNALS`.
    stamp_ns : int
        Its stamp [ns].
    value : float
        SI value.
    wall : float
        Arrival time [s] on the estimator's clock.
    row : int
        Index of the drive's sample it came from (faults select by row).
    """

    signal: str
    stamp_ns: int
    value: float
    wall: float
    row: int


def stream_from_table(table: SignalTable, start_ns: int = 0, wall_start: float = 0.0,
                      rng: Optional[np.random.Generator] = None) -> List[Sample]:
    """Return the samples of a drive, four per row, arriving in real time.

    Parameters
    ----------
    table : SignalTable
        The drive (``t`` [s] and the four signals).
    start_ns : int
        Stamp of the first row [ns] (:data:`WALL_EPOCH_NS` for a source on wall time).
    wall_start : float
        Arrival time of the first row [s].
    rng : numpy.random.Generator, optional
        Shuffle the signals' order within each row.
    """
    t = np.asarray(table.t, dtype=float)
    offsets = np.rint((t - t[0]) * 1e9).astype(np.int64)
    columns = {name: np.asarray(getattr(table, name), dtype=float) for name in SIGNALS}
    samples = []
    for k in range(t.size):
        order = SIGNALS if rng is None else [SIGNALS[i] for i in rng.permutation(len(SIGNALS))]
        wall = wall_start + float(t[k] - t[0])
        for name in order:
            samples.append(Sample(name, int(start_ns + offsets[k]), float(columns[name][k]),
                                  wall, k))
    return samples


def _selected(sample: Sample, signals, rows) -> bool:
    return (signals is None or sample.signal in signals) and sample.row in rows


def _names(signal) -> Optional[Tuple[str, ...]]:
    if signal is None:
        return None
    return (signal,) if isinstance(signal, str) else tuple(signal)


def corrupt(stream: Sequence[Sample], signal, rows: Iterable[int],
            value: float = math.nan) -> List[Sample]:
    """Replace the values of ``signal`` (a name, names or ``None``: all) at ``rows``."""
    rows, names = set(rows), _names(signal)
    return [s._replace(value=value) if _selected(s, names, rows) else s for s in stream]


def drop(stream: Sequence[Sample], signal, rows: Iterable[int]) -> List[Sample]:
    """Leave out the samples of ``signal`` (name, names or ``None``: all) at ``rows``."""
    rows, names = set(rows), _names(signal)
    return [s for s in stream if not _selected(s, names, rows)]


def delay(stream: Sequence[Sample], signal: str, rows: Iterable[int],
          by: int) -> List[Sample]:
    """Deliver the samples of ``signal`` at ``rows`` after that signal's sample ``by`` rows later.

    Their arrival time becomes that of the later sample (stamps unchanged).
    """
    rows = set(rows)
    held: Dict[int, List[Sample]] = collections.defaultdict(list)
    out = []
    for sample in stream:
        if sample.signal == signal and sample.row in rows:
            held[sample.row + by].append(sample)
            continue
        out.append(sample)
        if sample.signal == signal and sample.row in held:
            out.extend(s._replace(wall=sample.wall) for s in held.pop(sample.row))
    for row in sorted(held):
        out.extend(held[row])
    return out


def duplicate(stream: Sequence[Sample], signal, rows: Iterable[int]) -> List[Sample]:
    """Deliver the samples of ``signal`` (name, names or ``None``) at ``rows`` twice."""
    rows, names = set(rows), _names(signal)
    out = []
    for sample in stream:
        out.append(sample)
        if _selected(sample, names, rows):
            out.append(sample)
    return out


def restart(first: Sequence[Sample], second: Sequence[Sample], queued: Sequence[str] = (),
            queued_rows: int = 0) -> List[Sample]:
    """Join two runs: ``second`` (stamps start again) arrives after ``first``.

    ``second``'s arrival times continue ``first``'s, its rows are numbered
    on.  The last ``queued_rows`` samples of each signal in ``queued`` of the
    first run are still queued on their topics: they arrive right after the
    second run's first sample (they are stale by then).
    """
    last_wall = first[-1].wall if first else 0.0
    last_row = max((s.row for s in first), default=-1)
    period = _period(second)
    shift_wall = last_wall + period - (second[0].wall if second else 0.0)
    later = [s._replace(wall=s.wall + shift_wall, row=s.row + last_row + 1) for s in second]
    late_rows = set(range(last_row - queued_rows + 1, last_row + 1))
    stale = [s for s in first if s.signal in queued and s.row in late_rows]
    kept = [s for s in first if not (s.signal in queued and s.row in late_rows)]
    if not later:
        return kept + stale
    stale = [s._replace(wall=later[0].wall) for s in stale]
    return kept + later[:1] + stale + later[1:]


def _period(stream: Sequence[Sample]) -> float:
    walls = sorted({s.wall for s in stream[:64]})
    return float(np.median(np.diff(walls))) if len(walls) > 1 else 0.01


def shift(stream: Sequence[Sample], from_row: int, offset_ns: int) -> List[Sample]:
    """Add ``offset_ns`` to the stamps of the rows from ``from_row`` on (a clock switch)."""
    return [s._replace(stamp_ns=s.stamp_ns + int(offset_ns)) if s.row >= from_row else s
            for s in stream]


def burst(stream: Sequence[Sample], rows: Iterable[int], factor: int = 10) -> List[Sample]:
    """Deliver ``rows`` at ``factor`` times the rate: ``factor`` samples per row and signal.

    The extra samples are stamped ``j / factor`` of the way to the signal's
    next row (``j = 1 .. factor - 1``), with values interpolated linearly
    (after the last row: one row period on, the value held).
    """
    chosen = set(rows)
    period_ns = int(round(_period(stream) * 1e9))
    by_row: Dict[int, Dict[str, Sample]] = collections.defaultdict(dict)
    for sample in stream:
        by_row[sample.row][sample.signal] = sample
    out = []
    for sample in stream:
        if sample.row not in chosen:
            out.append(sample)
        elif sample.signal == next(iter(by_row[sample.row])):
            # the first of the row's samples: the whole row goes out, factor times
            row, following = by_row[sample.row], by_row.get(sample.row + 1, {})
            for j in range(factor):
                frac = j / factor
                for name, this in row.items():
                    after = following.get(name)
                    if after is None:
                        after = this._replace(stamp_ns=this.stamp_ns + period_ns,
                                              wall=this.wall + period_ns * 1e-9)
                    out.append(this._replace(
                        stamp_ns=this.stamp_ns + int(round(frac * (after.stamp_ns
                                                                   - this.stamp_ns))),
                        value=this.value + frac * (after.value - this.value),
                        wall=this.wall + frac * (after.wall - this.wall)))
    return out


class FailingFit:
    """An engine that raises on chosen calls and fits normally otherwise.

    Parameters
    ----------
    fail_on : sequence of int
        1-based numbers of the calls that raise.
    error : Exception
        What they raise.
    engine : callable
        The engine of the other calls (:func:`steer_estimator.estimation.fit`).
    """

    def __init__(self, fail_on: Sequence[int] = (1,),
                 error: Exception = RuntimeError('injected failure in the engine'),
                 engine: Callable = fit):
        self.fail_on = set(fail_on)
        self.error = error
        self.engine = engine
        self.calls = 0

    def __call__(self, *args, **kwargs):
        """Fit, or raise :attr:`error` on the calls in :attr:`fail_on`."""
        self.calls += 1
        if self.calls in self.fail_on:
            raise self.error
        return self.engine(*args, **kwargs)


class ManualClock:
    """A wall clock the harness sets [s] (``clock()`` returns :attr:`now`)."""

    def __init__(self, now: float = 0.0):
        self.now = float(now)

    def __call__(self) -> float:
        """Return :attr:`now` [s]."""
        return self.now


@dataclasses.dataclass
class EstimatorRun:
    """What :func:`run_estimator` saw.

    Attributes
    ----------
    outcomes : list of (float, FitOutcome)
        Every fit's outcome with the wall time [s] it ran at.
    reports : list of (float, DiagnosticReport, DiagnosticReport)
        Wall time [s], ``input`` and ``fit`` reports.
    sample_outcomes : collections.Counter
        :class:`~steer_estimator.window.Outcome` of every sample.
    counters : dict
        :meth:`OnlineEstimator.counters` at the end.
    estimator : OnlineEstimator
    """

    outcomes: List[Tuple[float, FitOutcome]]
    reports: List[Tuple[float, DiagnosticReport, DiagnosticReport]]
    sample_outcomes: collections.Counter
    counters: dict
    estimator: OnlineEstimator

    @property
    def profiles(self) -> List[ProfileRecord]:
        """The published profiles, in order."""
        return [o.profile for _, o in self.outcomes if o.accepted]

    def profiles_after(self, stamp_ns: int) -> List[ProfileRecord]:
        """Return the published profiles of windows that start at or after ``stamp_ns``."""
        return [p for p in self.profiles if p.window_start_ns >= stamp_ns]

    def input_reports(self, since: float = -math.inf,
                      until: float = math.inf) -> List[DiagnosticReport]:
        """Return the ``input`` reports made in ``[since, until)`` [s wall]."""
        return [i for t, i, _ in self.reports if since <= t < until]

    def fit_reports(self, since: float = -math.inf,
                    until: float = math.inf) -> List[DiagnosticReport]:
        """Return the ``fit`` reports made in ``[since, until)`` [s wall]."""
        return [f for t, _, f in self.reports if since <= t < until]


def run_estimator(stream: Sequence[Sample], config: Optional[OnlineConfig] = None, *,
                  estimator: Optional[OnlineEstimator] = None,
                  fit_function: Optional[Callable] = None, report_period: float = 1.0,
                  poll_period: float = 0.05, tail: float = 2.0) -> EstimatorRun:
    """Play a stream into an :class:`OnlineEstimator`; fit and report as the node does.

    The estimator's clock is the samples' arrival times.  Every
    ``poll_period`` [s] the due window (if any) is fitted synchronously
    (fits take no simulated time), every ``report_period`` [s] the
    diagnostics are taken; after the last sample, ``tail`` [s] more of
    both.  Exceptions are not caught: none may escape the estimator.

    Parameters
    ----------
    stream : sequence of Sample
    config : OnlineConfig, optional
        For a new estimator (ignored when ``estimator`` is given).
    estimator : OnlineEstimator, optional
        An estimator made with a :class:`ManualClock` (for several runs).
    fit_function : callable, optional
        The engine of a new estimator (e.g. :class:`FailingFit`).
    """
    if estimator is None:
        estimator = OnlineEstimator(config, fit_function=fit_function,
                                    clock=ManualClock(stream[0].wall if stream else 0.0))
    clock = estimator._clock
    if not isinstance(clock, ManualClock):
        raise ValueError('run_estimator needs an estimator with a ManualClock')
    outcomes: List[Tuple[float, FitOutcome]] = []
    reports = []
    counts: collections.Counter = collections.Counter()
    next_poll = clock.now + poll_period
    next_report = clock.now + report_period

    def advance(until: float) -> None:
        nonlocal next_poll, next_report
        while min(next_poll, next_report) <= until:
            if next_poll <= next_report:
                clock.now = next_poll
                next_poll += poll_period
                outcome = estimator.run_due_fit()
                if outcome is not None:
                    outcomes.append((clock.now, outcome))
            else:
                clock.now = next_report
                next_report += report_period
                reports.append((clock.now, *estimator.diagnostics()))

    for sample in stream:
        advance(sample.wall)
        clock.now = max(clock.now, sample.wall)
        counts[estimator.add_sample(sample.signal, sample.stamp_ns, sample.value)] += 1
    advance(clock.now + tail)
    return EstimatorRun(outcomes, reports, counts, estimator.counters(), estimator)


def quantity_errors(profile: ProfileRecord, truth: Dict[str, float]) -> Dict[str, float]:
    """Relative errors of a profile's identifiable quantities against ``truth`` (by name)."""
    return {name: (value - truth[name]) / truth[name]
            for name, (value, _, _) in profile.quantities.items() if name in truth}


# ---------------------------------------------------------------------------- the controller
def controller_rows(table: SignalTable, t_offset: float = 0.0) -> np.ndarray:
    """Return the controller's rows ``(t, curvature, lateral_error, wheel_angle)`` of a drive."""
    return np.column_stack([np.asarray(table.t) + t_offset, table.curvature,
                            table.lateral_error, table.wheel_angle])


def row_corrupt(rows: np.ndarray, index: Iterable[int], column: int,
                value: float = math.nan) -> np.ndarray:
    """Set ``column`` (0 t, 1 curvature, 2 lateral error, 3 wheel angle) of some rows."""
    out = np.array(rows, dtype=float)
    out[list(index), column] = value
    return out


def row_duplicate(rows: np.ndarray, index: Iterable[int]) -> np.ndarray:
    """Deliver some rows twice."""
    index = sorted(set(index))
    return np.insert(np.asarray(rows), index, np.asarray(rows)[index], axis=0)


def row_swap(rows: np.ndarray, index: Iterable[int]) -> np.ndarray:
    """Swap each row in ``index`` with the next one (delivered out of order)."""
    out = np.array(rows)
    for k in index:
        out[[k, k + 1]] = out[[k + 1, k]]
    return out


def row_jump(rows: np.ndarray, from_index: int, offset_s: float) -> np.ndarray:
    """Add ``offset_s`` to the times from a row on (back: a restart; forward: a gap)."""
    out = np.array(rows, dtype=float)
    out[from_index:, 0] += offset_s
    return out


def row_burst(rows: np.ndarray, index: Iterable[int], factor: int = 10) -> np.ndarray:
    """Deliver some rows at ``factor`` times the rate (linear interpolation to the next row)."""
    rows = np.asarray(rows, dtype=float)
    chosen = set(index)
    out = []
    for k in range(rows.shape[0]):
        if k not in chosen or k + 1 >= rows.shape[0]:
            out.append(rows[k])
            continue
        for j in range(factor):
            out.append(rows[k] + (j / factor) * (rows[k + 1] - rows[k]))
    return np.array(out)


@dataclasses.dataclass
class ControllerRun:
    """What :func:`run_controller` saw.

    Attributes
    ----------
    t : ndarray
        Time of each output [s] (the row's; NaN for an idle step).
    assist, gain : ndarray
        Assist torque [N m] and fade gain of each output.
    reasons : list of str
    counters : dict
        The controller's counters at the end.
    """

    t: np.ndarray
    assist: np.ndarray
    gain: np.ndarray
    reasons: List[str]
    counters: dict


def run_controller(controller, rows, silent_at: Optional[Dict[int, int]] = None) -> ControllerRun:
    """Step a :class:`~steer_controller.core.HumanLikeController` through ``rows``.

    Parameters
    ----------
    controller : HumanLikeController
    rows : array (n, 4)
        ``(t, curvature, lateral_error, wheel_angle)`` per sample.
    silent_at : dict, optional
        Row index -> number of :meth:`idle` calls before it (the inputs are
        silent there, as the node calls ``idle`` while nothing arrives).
    """
    silent_at = silent_at or {}
    t, assist, gain, reasons = [], [], [], []
    for k, row in enumerate(np.asarray(rows, dtype=float)):
        for _ in range(silent_at.get(k, 0)):
            out = controller.idle()
            t.append(math.nan)
            assist.append(out.assist_torque)
            gain.append(out.gain)
            reasons.append(out.reason)
        out = controller.step(float(row[0]), float(row[1]), float(row[2]), float(row[3]))
        t.append(float(row[0]))
        assist.append(out.assist_torque)
        gain.append(out.gain)
        reasons.append(out.reason)
    return ControllerRun(np.array(t), np.array(assist), np.array(gain), reasons,
                         dict(controller.counters))
