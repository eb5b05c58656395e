"""Stamp alignment and the sliding identification window of the online estimator.

ROS-free (the ``estimator`` node is a thin adapter around it; unit-tested
without ROS).  Four scalar signals arrive one sample at a time, each with its
own header stamp, in any order:

``curvature`` [1/m], ``lateral_error`` [m], ``torque`` [N m],
``wheel_angle`` [rad]

and, where the car measures them, the optional signals
(:data:`OPTIONAL_SIGNALS`): ``speed`` [m/s], ``yaw_rate`` [rad/s],
``heading_error`` [rad], ``lateral_acceleration`` [m/s^2].  Rows are made of
the four; an optional signal rides along in a window when every row of the
window has it (short runs interpolated as below), and is left out of that
window otherwise (a sensor that starts late or drops out costs its windows
that signal, not the window).

:class:`SignalWindow` puts every sample on the model step by its **stamp**
(never by arrival order): step index ``k = round((stamp - origin) / dt)``
with ``origin`` the first stamp seen (after a reset): the grid takes the
phase of the source's stamps, and stamps that jitter around it land in the
right slot.  A step is a row of the window when
all four signals of it are present.  Rows live in a ring buffer of
``capacity`` steps (memory is bounded; when the newest step moves on, the
oldest steps are evicted and counted); it holds a window, the tolerance and
at least a hop more, so the newest due window is whole however late a slow
fit lets the caller take it.

Windows.  The windows handed out for fitting are ``window_steps`` long and
end on a hop grid: the first ends at the first step where ``window_steps``
settled rows are available, each later one ``hop_steps`` after a previous
window end.  :meth:`SignalWindow.next_window` returns the *newest* window
that is due (the hops in between are skipped and counted), so a slow fit
never makes the estimator fall behind.  A step is *settled* when it is
complete or older than ``tolerance_steps`` behind the newest step seen (a
sample may still arrive out of order within that tolerance).

What is counted (:class:`WindowStats`), and what happens:

- ``nonfinite``: NaN or infinite value -- rejected (the step stays missing).
- ``duplicates``: the same signal with the same stamp twice -- one kept.
- ``bursts``: a second, different stamp of a signal in the same model step
  (faster than the model rate) -- the sample nearest to the step's grid time
  is kept.
- ``out_of_order``: older than the newest sample of that signal, within the
  tolerance -- accepted into its slot.
- ``late``: older than everything the buffer still holds or than the
  out-of-order tolerance -- dropped.
- ``restarts``: time went backwards by more than ``restart_threshold`` (a
  simulator restart) -- the buffer is reset and started again from the
  sample; samples of the old run still queued on other topics are dropped
  (``stale``).
- ``forward_jumps``: a stamp further ahead of the newest step than the ring
  buffer reaches (a source switching from simulated to wall-clock time, a
  paused source) -- nothing buffered can be used with it: the buffer is
  reset as for a restart (the hop grid starts again).
- ``gaps``: a run of missing steps inside the settled data.  Runs up to
  ``max_interpolate_steps`` long are filled by linear interpolation of each
  missing signal between its neighbours (``interpolated`` counts the filled
  values); longer gaps make every window that contains them non-contiguous:
  no such window is handed out (``gap_windows``) until a contiguous window
  after the gap exists.  ``gap_steps`` counts the whole run, also the part
  that left the ring buffer before the run ended (one topic silent for
  longer than the buffer).
- ``evicted``: steps pushed out of the ring buffer.
- ``skipped_windows``: due windows that were passed over for a newer one.
- Signals that never arrive, or stop, are named by
  :meth:`SignalWindow.missing_signals` (arrival times are the caller's clock).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Dict, List, Optional, Tuple

import numpy as np
from steer_model.io import SignalTable

__all__ = [
    'SIGNALS',
    'OPTIONAL_SIGNALS',
    'ALL_SIGNALS',
    'Outcome',
    'WindowConfig',
    'WindowStats',
    'Window',
    'SignalWindow',
]

#: The four signals every row needs, in the column order of the buffer.
SIGNALS = ('curvature', 'lateral_error', 'torque', 'wheel_angle')
#: Signals a window carries when it has them throughout (module docstring).
OPTIONAL_SIGNALS = ('speed', 'yaw_rate', 'heading_error', 'lateral_acceleration')
ALL_SIGNALS = SIGNALS + OPTIONAL_SIGNALS
_INDEX = {name: i for i, name in enumerate(ALL_SIGNALS)}
_CORE = len(SIGNALS)
_NONE = np.iinfo(np.int64).min
_UNCHECKED = -1 << 62


class Outcome:
    """What :meth:`SignalWindow.add` did with a sample (string constants)."""

    ACCEPTED = 'accepted'
    OUT_OF_ORDER = 'out_of_order'
    RESTART = 'restart'             # accepted, after a reset of the buffer
    JUMP = 'jump'                   # accepted, after a reset: time jumped forward
    NONFINITE = 'nonfinite'
    DUPLICATE = 'duplicate'
    BURST = 'burst'                 # accepted if nearer to the grid, else dropped
    LATE = 'late'
    STALE = 'stale'
    UNKNOWN = 'unknown_signal'

    #: Outcomes after which the sample is in the buffer.
    KEPT = (ACCEPTED, OUT_OF_ORDER, RESTART, JUMP)


@dataclasses.dataclass(frozen=True)
class WindowConfig:
    """Sizes and tolerances of a :class:`SignalWindow` (times in seconds).

    Attributes
    ----------
    rate_hz : float
        Model rate; the step is ``dt = 1 / rate_hz``.
    window_s : float
        Length of an identification window.
    hop_s : float
        Time between the ends of consecutive windows (``<= window_s``).
    tolerance_s : float
        How far behind the newest sample a sample may arrive and still be
        accepted (out of order); also how long an incomplete step waits.
    restart_threshold_s : float
        A stamp this much older than the newest one of its signal means the
        source restarted: reset.
    max_interpolate_s : float
        Longest run of missing steps filled by interpolation; longer runs are
        gaps.
    extra_s : float
        Buffer beyond ``window_s + tolerance_s`` (so a window can be taken
        while new samples arrive); at least ``hop_s`` is kept whatever it is
        (see :attr:`capacity`).
    """

    rate_hz: float = 100.0
    window_s: float = 30.0
    hop_s: float = 5.0
    tolerance_s: float = 0.5
    restart_threshold_s: float = 1.0
    max_interpolate_s: float = 0.05
    extra_s: float = 5.0

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first invalid setting."""
        for name in ('rate_hz', 'window_s', 'hop_s', 'restart_threshold_s'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be a positive number, got {value!r}')
        for name in ('tolerance_s', 'max_interpolate_s', 'extra_s'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f'{name} must be a non-negative number, got {value!r}')
        if self.hop_s > self.window_s:
            raise ValueError(f'hop_s ({self.hop_s:g} s) must not exceed window_s '
                             f'({self.window_s:g} s)')
        if self.window_steps < 2:
            raise ValueError(f'window_s ({self.window_s:g} s) is shorter than two model steps '
                             f'({self.dt:g} s)')
        if self.restart_threshold_s <= self.tolerance_s:
            raise ValueError(f'restart_threshold_s ({self.restart_threshold_s:g} s) must exceed '
                             f'tolerance_s ({self.tolerance_s:g} s)')

    @property
    def dt(self) -> float:
        """Model step [s]."""
        return 1.0 / self.rate_hz

    @property
    def dt_ns(self) -> int:
        """Model step [ns]."""
        return int(round(1e9 / self.rate_hz))

    def _steps(self, seconds: float) -> int:
        return int(round(seconds * self.rate_hz))

    @property
    def window_steps(self) -> int:
        """Samples in a window."""
        return self._steps(self.window_s)

    @property
    def hop_steps(self) -> int:
        """Steps between window ends (at least 1)."""
        return max(1, self._steps(self.hop_s))

    @property
    def tolerance_steps(self) -> int:
        """Out-of-order tolerance in steps."""
        return self._steps(self.tolerance_s)

    @property
    def max_interpolate_steps(self) -> int:
        """Longest run of missing steps that is interpolated."""
        return self._steps(self.max_interpolate_s)

    @property
    def capacity(self) -> int:
        """Ring-buffer length in steps.

        A window, the out-of-order tolerance and ``extra_s``, but never less
        than a hop beyond the tolerance: the newest due window ends less than
        a hop before the newest complete step, so it is still whole however
        late it is taken (after a long fit; with less, a window taken more
        than ``extra_s + tolerance_s`` after it fell due had lost its first
        rows and was dropped).
        """
        extra = max(self._steps(self.extra_s), self.hop_steps)
        return self.window_steps + self.tolerance_steps + extra + 1

    def replace(self, **changes) -> 'WindowConfig':
        """Return a validated copy with some settings changed."""
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass
class WindowStats:
    """Counters of a :class:`SignalWindow` (see the module docstring)."""

    received: Dict[str, int] = dataclasses.field(
        default_factory=lambda: {name: 0 for name in ALL_SIGNALS})
    accepted: Dict[str, int] = dataclasses.field(
        default_factory=lambda: {name: 0 for name in ALL_SIGNALS})
    nonfinite: Dict[str, int] = dataclasses.field(
        default_factory=lambda: {name: 0 for name in ALL_SIGNALS})
    duplicates: int = 0
    bursts: int = 0
    out_of_order: int = 0
    late: int = 0
    stale: int = 0
    unknown: int = 0
    restarts: int = 0
    forward_jumps: int = 0
    gaps: int = 0
    gap_steps: int = 0
    interpolated: int = 0
    evicted: int = 0
    windows: int = 0
    skipped_windows: int = 0
    gap_windows: int = 0

    def as_dict(self) -> dict:
        """Plain ``dict`` copy."""
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Window:
    """One identification window handed out for fitting.

    Attributes
    ----------
    table : SignalTable
        ``t`` [s] = stamp seconds of each step, and the four signals, uniform
        at the model step, with the optional signals the whole window has.
    start_ns, end_ns : int
        Stamps [ns] of the first and last step (``header.stamp`` clock).
    end_step : int
        Step index of the last row (after the latest reset).
    interpolated : int
        Values filled by interpolation in this window.
    skipped : int
        Due windows passed over to hand out this one.
    epoch : int
        Number of resets before this window (changes at every restart).
    """

    table: SignalTable
    start_ns: int
    end_ns: int
    end_step: int
    interpolated: int
    skipped: int
    epoch: int

    @property
    def sample_count(self) -> int:
        """Number of rows."""
        return len(self.table)


class SignalWindow:
    """Aligns the four signals by stamp and hands out sliding windows.

    Not thread-safe: callers serialize access (the node holds a lock).

    Parameters
    ----------
    config : WindowConfig
    """

    def __init__(self, config: WindowConfig = WindowConfig()):
        config.validate()
        self.config = config
        self.stats = WindowStats()
        self.epoch = 0
        self._last_arrival: Dict[str, Optional[float]] = {name: None for name in ALL_SIGNALS}
        self._first_arrival: Optional[float] = None
        self._pre_restart_newest: Dict[str, Optional[int]] = {name: None
                                                              for name in ALL_SIGNALS}
        self._allocate(config.capacity)
        self._reset_time()

    # ------------------------------------------------------------------ state
    def _allocate(self, capacity: int) -> None:
        self._capacity = capacity
        self._values = np.zeros((capacity, len(ALL_SIGNALS)))
        self._stamps = np.full((capacity, len(ALL_SIGNALS)), _NONE, dtype=np.int64)
        self._steps = np.full(capacity, -1, dtype=np.int64)   # step index held by each slot

    def _reset_time(self) -> None:
        self._origin_ns: Optional[int] = None
        self._head = -1                     # newest step index seen
        self._low: Optional[int] = None     # oldest step index accepted
        self._newest = {name: None for name in ALL_SIGNALS}   # newest stamp per signal [ns]
        self._next_end: Optional[int] = None   # end step of the next due window
        self._grid_from_newest = False          # after reconfigure: newest window first
        self._gap_checked = _UNCHECKED         # steps up to here were checked for gaps
        self._evicted_complete = _UNCHECKED    # newest complete step evicted unchecked
        self._steps[:] = -1
        self._stamps[:] = _NONE

    def reset(self) -> None:
        """Forget every buffered sample (counters are kept)."""
        self._reset_time()
        self.epoch += 1

    def reconfigure(self, config: WindowConfig) -> None:
        """Change the sizes; the buffered samples that still fit are kept.

        The hop grid restarts at the newest full window.  A new model rate
        empties the buffer.
        """
        config.validate()
        if config.dt_ns != self.config.dt_ns:
            self.config = config
            self._allocate(config.capacity)
            self.reset()
            return
        old_values, old_stamps, old_steps = self._values, self._stamps, self._steps
        self.config = config
        self._allocate(config.capacity)
        if self._head >= 0:
            keep = (old_steps >= 0) & (old_steps > self._head - config.capacity)
            slots = old_steps[keep] % config.capacity
            self._values[slots] = old_values[keep]
            self._stamps[slots] = old_stamps[keep]
            self._steps[slots] = old_steps[keep]
        self._next_end = None
        self._grid_from_newest = True

    # ------------------------------------------------------------------ intake
    def add(self, signal: str, stamp_ns: int, value: float,
            arrival: Optional[float] = None) -> str:
        """Add one sample; return its :class:`Outcome`.

        Parameters
        ----------
        signal : str
            One of :data:`ALL_SIGNALS`.
        stamp_ns : int
            Header stamp [ns].
        value : float
            Sample value (SI).
        arrival : float, optional
            Arrival time on the caller's clock [s] (for :meth:`missing_signals`).
        """
        column = _INDEX.get(signal)
        stats = self.stats
        if column is None:
            stats.unknown += 1
            return Outcome.UNKNOWN
        stats.received[signal] += 1
        if arrival is not None:
            self._last_arrival[signal] = arrival
            if self._first_arrival is None:
                self._first_arrival = arrival
        value = float(value)
        if not math.isfinite(value):
            stats.nonfinite[signal] += 1
            return Outcome.NONFINITE
        stamp_ns = int(stamp_ns)
        cfg = self.config
        newest = self._newest[signal]
        threshold_ns = int(round(cfg.restart_threshold_s * 1e9))
        restarted = None
        if newest is not None and stamp_ns < newest - threshold_ns:
            self._restart()
            restarted = Outcome.RESTART
            newest = None
        elif self._is_stale(signal, stamp_ns, threshold_ns):
            stats.stale += 1
            return Outcome.STALE
        elif self._head >= 0 and \
                stamp_ns > self.step_stamp_ns(self._head) + self._capacity * cfg.dt_ns:
            self._restart(forward=True)
            restarted = Outcome.JUMP
            newest = None
        if newest is not None and newest - stamp_ns > int(round(cfg.tolerance_s * 1e9)):
            stats.late += 1          # beyond the out-of-order tolerance
            return Outcome.LATE
        if self._origin_ns is None:
            self._origin_ns = stamp_ns
        dt_ns = cfg.dt_ns
        step = _nearest_step(stamp_ns - self._origin_ns, dt_ns)
        if self._head >= 0 and step <= self._head - self._capacity:
            stats.late += 1          # older than anything the buffer holds
            return Outcome.LATE
        if step > self._head:
            self._head = step
        self._low = step if self._low is None else min(self._low, step)
        slot = step % self._capacity
        if self._steps[slot] != step:          # the slot holds an older step, or nothing
            old = self._steps[slot]
            if old >= 0:
                stats.evicted += 1
                if old > self._gap_checked and (self._stamps[slot, :_CORE] != _NONE).all():
                    self._evicted_complete = max(self._evicted_complete, int(old))
            self._steps[slot] = step
            self._stamps[slot, :] = _NONE
        held = self._stamps[slot, column]
        if held != _NONE:
            if held == stamp_ns:
                stats.duplicates += 1
                return Outcome.DUPLICATE
            # a second sample of this signal in one model step: keep the one nearest the grid
            stats.bursts += 1
            grid = self._origin_ns + step * dt_ns
            if abs(stamp_ns - grid) < abs(held - grid):
                self._values[slot, column] = value
                self._stamps[slot, column] = stamp_ns
            if stamp_ns > self._newest[signal]:
                self._newest[signal] = stamp_ns
            return Outcome.BURST
        self._values[slot, column] = value
        self._stamps[slot, column] = stamp_ns
        stats.accepted[signal] += 1
        if newest is None or stamp_ns > newest:
            self._newest[signal] = stamp_ns
        if restarted is not None:
            return restarted
        if newest is not None and stamp_ns < newest:
            stats.out_of_order += 1
            return Outcome.OUT_OF_ORDER
        return Outcome.ACCEPTED

    def _settled_limit(self) -> int:
        """Newest step that no out-of-order sample can reach any more."""
        return self._head - self.config.tolerance_steps

    def _is_stale(self, signal: str, stamp_ns: int, threshold_ns: int) -> bool:
        """Whether a sample belongs to the run before a restart (still queued on a topic).

        Until a signal delivers a sample of the new run, its samples stamped
        more than ``restart_threshold`` away from the new run's newest step
        (after it: time went backwards; before it: time jumped forward) and no
        later than the newest stamp of any signal before the restart (plus the
        threshold) are taken as stale.
        """
        if self._pre_restart_newest[signal] is None:
            return False
        old = max(v for v in self._pre_restart_newest.values() if v is not None)
        if self._origin_ns is not None and self._newest[signal] is None:
            head_ns = self._origin_ns + self._head * self.config.dt_ns
            if stamp_ns <= old + threshold_ns and abs(stamp_ns - head_ns) > threshold_ns:
                return True
        # this signal delivers the new run now: nothing stale can follow on it
        self._pre_restart_newest[signal] = None
        return False

    def _restart(self, forward: bool = False) -> None:
        if forward:
            self.stats.forward_jumps += 1
        else:
            self.stats.restarts += 1
        newest = [v for v in self._newest.values() if v is not None]
        # every signal may still have samples of the old run queued
        self._pre_restart_newest = {name: max(newest) for name in ALL_SIGNALS}
        self.reset()

    # ------------------------------------------------------------------ queries
    @property
    def head_step(self) -> int:
        """Newest step index seen (-1 when empty)."""
        return self._head

    @property
    def origin_ns(self) -> Optional[int]:
        """Stamp [ns] of step 0 (``None`` when empty)."""
        return self._origin_ns

    def step_stamp_ns(self, step: int) -> int:
        """Stamp [ns] of step ``step`` (on the grid)."""
        return int(self._origin_ns + step * self.config.dt_ns)

    def _first_step(self) -> int:
        """Oldest step index the ring buffer can hold now."""
        return max(self._low, self._head - self._capacity + 1)

    def _present(self, first: int, last: int, columns: int = _CORE) -> np.ndarray:
        """Presence ``(last - first + 1, columns)`` of the signals of steps ``first..last``.

        The four signals of a row by default; ``len(ALL_SIGNALS)`` with the
        optional ones.
        """
        steps = np.arange(first, last + 1)
        slots = steps % self._capacity
        held = self._steps[slots] == steps
        return (self._stamps[slots, :columns] != _NONE) & held[:, None]

    def _complete(self) -> Tuple[int, np.ndarray]:
        """First step of the buffer and the completeness of every step since."""
        first = self._first_step()
        return first, self._present(first, self._head).all(axis=1)

    def buffered_steps(self) -> int:
        """Complete rows currently in the buffer."""
        if self._head < 0:
            return 0
        return int(np.count_nonzero(self._complete()[1]))

    def fill(self) -> float:
        """Fraction 0..1 of a window that the buffer holds (complete rows)."""
        return min(1.0, self.buffered_steps() / self.config.window_steps)

    def complete_head(self) -> int:
        """Newest complete step index (-1: none)."""
        if self._head < 0:
            return -1
        first, complete = self._complete()
        index = np.flatnonzero(complete)
        return int(first + index[-1]) if index.size else -1

    def _segment(self, first: int, last: int):
        """Rows ``first..last`` as ``(values, interpolated count, optional kept)``.

        ``None`` across a gap of the four signals; an optional signal with a
        gap (or missing at an end) is left out (``kept[column]`` False).
        """
        present = self._present(first, last, len(ALL_SIGNALS))
        slots = np.arange(first, last + 1) % self._capacity
        values = self._values[slots].copy()
        filled = 0
        limit = self.config.max_interpolate_steps
        kept = np.ones(len(ALL_SIGNALS), dtype=bool)
        for column in range(len(ALL_SIGNALS)):
            missing = ~present[:, column]
            if not missing.any():
                continue
            if missing[0] or missing[-1] or \
                    any(stop - start > limit for start, stop in _runs(missing)):
                if column < _CORE:
                    return None
                kept[column] = False
                continue
            good = np.flatnonzero(~missing)
            bad = np.flatnonzero(missing)
            values[bad, column] = np.interp(bad, good, values[good, column])
            filled += bad.size
        return values, filled, kept

    def _count_gaps(self) -> None:
        """Count the runs of missing steps longer than the interpolation limit, once each.

        Only settled steps (older than the out-of-order tolerance) are looked
        at; a run still open at the newest settled step is counted later.  A
        run that begins before the oldest step the buffer holds (its first
        steps were evicted while it lasted) is counted from its true start:
        the step after the last complete one checked or evicted.
        """
        upto = min(self.complete_head(), self._settled_limit())
        start = max(self._gap_checked + 1, self._first_step())
        if upto < start:
            return
        missing = ~self._present(start, upto).all(axis=1)
        limit = self.config.max_interpolate_steps
        checked = upto
        last_complete = max(self._gap_checked, self._evicted_complete)
        for run_start, run_stop in _runs(missing):
            first = start + run_start
            if run_start == 0 and last_complete != _UNCHECKED:
                first = min(first, last_complete + 1)     # its evicted beginning
            if run_stop == missing.size:          # open: may still grow
                checked = first - 1
                break
            if start + run_stop - first > limit:
                self.stats.gaps += 1
                self.stats.gap_steps += start + run_stop - first
        self._gap_checked = max(self._gap_checked, checked)

    def window_due(self) -> bool:
        """Whether :meth:`next_window` has something to look at (no side effects)."""
        if self._head < 0:
            return False
        first, complete = self._complete()
        index = np.flatnonzero(complete)
        if index.size == 0:
            return False
        next_end = (self._next_end if self._next_end is not None
                    else int(first + index[0]) + self.config.window_steps - 1)
        return int(first + index[-1]) >= next_end

    def next_window(self) -> Optional[Window]:
        """Return the newest due window, or ``None`` when none is due yet.

        Windows end on the hop grid (the first one ends ``window_steps - 1``
        steps after the oldest complete step); due windows older than the
        newest are skipped (counted).  A due window that contains a gap is
        not returned (``gap_windows``); the next contiguous one is.
        """
        if self._head < 0:
            return None
        self._count_gaps()
        cfg = self.config
        W, hop = cfg.window_steps, cfg.hop_steps
        first, complete = self._complete()
        index = np.flatnonzero(complete)
        if index.size == 0:
            return None
        end = int(first + index[-1])
        if self._next_end is None:
            self._next_end = int(first + index[0]) + W - 1
            if self._grid_from_newest:
                self._next_end = max(self._next_end, end)
                self._grid_from_newest = False
        if end < self._next_end:
            return None
        due = (end - self._next_end) // hop
        window_end = self._next_end + due * hop
        self._next_end = window_end + hop
        self.stats.skipped_windows += due
        start = window_end - W + 1
        segment = None if start < first else self._segment(start, window_end)
        if segment is None:
            self.stats.gap_windows += 1
            return None
        values, filled, kept = segment
        self.stats.windows += 1
        self.stats.interpolated += filled
        start_ns = self.step_stamp_ns(start)
        t = start_ns * 1e-9 + np.arange(W) * cfg.dt
        optional = {name: values[:, _CORE + i].copy()
                    for i, name in enumerate(OPTIONAL_SIGNALS) if kept[_CORE + i]}
        table = SignalTable(t, values[:, 0].copy(), values[:, 1].copy(), values[:, 2].copy(),
                            values[:, 3].copy(), **optional)
        return Window(table, start_ns, self.step_stamp_ns(window_end), window_end, filled,
                      due, self.epoch)

    def missing_signals(self, now: float, timeout: float) -> Dict[str, str]:
        """Signals that never arrived or stopped, with a short reason each.

        ``now`` and the arrival times are on the caller's clock [s].  A signal
        is *missing* when nothing arrived for ``timeout`` seconds since the
        first sample of any signal (or since the caller's start, passed as the
        first ``arrival``); *stopped* when its last sample is older than
        ``timeout`` while another signal arrived within ``timeout``.
        """
        result = {}
        if self._first_arrival is None:
            return result
        latest = max((self._last_arrival[n] for n in SIGNALS
                      if self._last_arrival[n] is not None), default=None)
        for name in SIGNALS:
            last = self._last_arrival[name]
            if last is None:
                if now - self._first_arrival >= timeout:
                    result[name] = 'never received'
            elif now - last >= timeout and latest is not None and now - latest < timeout:
                result[name] = f'no sample for {now - last:.1f} s'
        return result

    def note_start(self, now: float) -> None:
        """Start the clock of :meth:`missing_signals` (even before any sample)."""
        if self._first_arrival is None:
            self._first_arrival = now


def _nearest_step(offset_ns: int, dt_ns: int) -> int:
    """Index of the model step nearest to ``offset_ns`` (ties round up)."""
    return (offset_ns + dt_ns // 2) // dt_ns


def _runs(mask: np.ndarray) -> List[Tuple[int, int]]:
    """``[start, stop)`` index ranges of the runs of True in a 1-D mask."""
    if not mask.any():
        return []
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))
