# Unit tests of the estimator's ROS-free stamp alignment and sliding window.
import numpy as np
import pytest
from steer_estimator.estimation import FitSettings, validate_window
from steer_estimator.window import Outcome, SIGNALS, SignalWindow, WindowConfig

DT_NS = 10_000_000   # 100 Hz


def value(signal, step):
    """Return a distinct, smooth value per signal and step."""
    return (SIGNALS.index(signal) + 1) * 1000.0 + step * 0.5 + np.sin(step * 0.1)


def feed(window, steps, signals=SIGNALS, offset_ns=0, jitter=None):
    outcomes = []
    for k in steps:
        for signal in signals:
            stamp = offset_ns + k * DT_NS + (0 if jitter is None else jitter(k, signal))
            outcomes.append(window.add(signal, stamp, value(signal, k)))
    return outcomes


def small(**changes):
    settings = dict(rate_hz=100.0, window_s=1.0, hop_s=0.5, tolerance_s=0.1,
                    restart_threshold_s=1.0, max_interpolate_s=0.02, extra_s=0.5)
    settings.update(changes)
    return SignalWindow(WindowConfig(**settings))


def assert_rows(win, first_step, count):
    steps = np.arange(first_step, first_step + count)
    for column, signal in enumerate(SIGNALS):
        got = getattr(win.table, signal)
        np.testing.assert_allclose(got, [value(signal, k) for k in steps], rtol=0, atol=1e-9)


def test_windows_end_on_the_hop_grid_and_pass_the_engine_checks():
    window = small()
    windows = []
    for k in range(300):
        feed(window, [k])
        win = window.next_window()
        if win is not None:
            windows.append(win)
    assert [w.end_step for w in windows] == [99, 149, 199, 249, 299]
    for win in windows:
        assert win.sample_count == 100
        assert_rows(win, win.end_step - 99, 100)
        assert win.start_ns == (win.end_step - 99) * DT_NS and win.end_ns == win.end_step * DT_NS
        np.testing.assert_allclose(np.diff(win.table.t), 0.01, rtol=1e-9)
        assert validate_window(win.table, FitSettings(min_duration=0.5)) == pytest.approx(0.01)
    assert window.stats.windows == 5 and window.stats.skipped_windows == 0


def test_alignment_is_by_stamp_not_arrival_order():
    rng = np.random.default_rng(3)
    window = small(tolerance_s=0.2)
    arrivals = [(signal, k) for k in range(120) for signal in SIGNALS]
    # shuffle in blocks of 10 steps: samples arrive up to 0.1 s out of order, topics interleaved
    shuffled = []
    for start in range(0, len(arrivals), 40):
        block = arrivals[start:start + 40]
        shuffled += [block[i] for i in rng.permutation(len(block))]
    for signal, k in shuffled:
        # stamps jitter by up to 3 ms around the grid
        jitter = int(rng.integers(-3_000_000, 3_000_001))
        assert window.add(signal, k * DT_NS + jitter, value(signal, k)) in Outcome.KEPT
    win = window.next_window()
    assert win is not None
    # the grid took the phase of the first stamp (within 3 ms of step 0's)
    first = int(round(win.start_ns / DT_NS))
    assert abs(win.start_ns - first * DT_NS) <= 3_000_000
    assert_rows(win, first, 100)
    assert window.stats.out_of_order > 0
    assert window.stats.late == 0 and window.stats.bursts == 0


def test_nonfinite_values_are_rejected_counted_and_short_holes_interpolated():
    window = small()
    for k in range(100):
        for signal in SIGNALS:
            v = value(signal, k)
            if k == 50 and signal == 'torque':
                v = float('nan')
            if k == 60 and signal == 'wheel_angle':
                v = float('inf')
            outcome = window.add(signal, k * DT_NS, v)
            if not np.isfinite(v):
                assert outcome == Outcome.NONFINITE
    assert window.stats.nonfinite == {'curvature': 0, 'lateral_error': 0, 'torque': 1,
                                      'wheel_angle': 1, 'speed': 0, 'yaw_rate': 0,
                                      'heading_error': 0, 'lateral_acceleration': 0}
    win = window.next_window()
    assert win is not None and win.interpolated == 2
    assert np.all(np.isfinite(win.table.torque)) and np.all(np.isfinite(win.table.wheel_angle))
    # linear interpolation between the neighbours
    assert win.table.torque[50] == pytest.approx(0.5 * (value('torque', 49)
                                                        + value('torque', 51)))
    assert window.stats.gaps == 0


def test_duplicates_are_counted_and_one_kept():
    window = small()
    feed(window, range(50))
    assert window.add('torque', 45 * DT_NS, 123.0) == Outcome.DUPLICATE
    assert window.add('torque', 49 * DT_NS, -5.0) == Outcome.DUPLICATE
    feed(window, range(50, 100))
    win = window.next_window()
    assert window.stats.duplicates == 2
    assert_rows(win, 0, 100)   # the first value was kept


def test_bursts_faster_than_the_model_rate_keep_one_sample_per_step():
    window = small()
    # 1 kHz: ten samples per model step, the one on the grid carries the step's value;
    # the stream starts on the grid (the grid takes the phase of the first stamp)
    rng = np.random.default_rng(0)
    for k in range(100):
        order = [0] + [-4, -3, -2, -1, 1, 2, 3, 4] if k == 0 else \
            rng.permutation([-4, -3, -2, -1, 0, 1, 2, 3, 4]).tolist()
        for sub in order:
            for signal in SIGNALS:
                stamp = k * DT_NS + sub * 1_000_000
                v = value(signal, k) if sub == 0 else 1e6
                window.add(signal, stamp, v)
    win = window.next_window()
    assert win is not None
    assert window.stats.bursts > 0
    # nearest to the grid wins, whatever the arrival order
    assert_rows(win, win.end_step - 99, 100)


def test_out_of_order_within_tolerance_is_accepted_late_samples_dropped():
    window = small(tolerance_s=0.1)
    feed(window, range(60))
    # a late torque sample 5 steps back fills a hole (it was never sent)
    window2 = small(tolerance_s=0.1)
    for k in range(60):
        feed(window2, [k], [s for s in SIGNALS if not (s == 'torque' and k == 55)])
    assert window2.add('torque', 55 * DT_NS, value('torque', 55)) == Outcome.OUT_OF_ORDER
    # older than the tolerance: dropped
    assert window2.add('torque', 30 * DT_NS + 1, 0.0) == Outcome.LATE
    feed(window2, range(60, 100))
    win = window2.next_window()
    assert_rows(win, 0, 100)
    assert window2.stats.out_of_order == 1 and window2.stats.late == 1
    assert win.interpolated == 0


def test_samples_older_than_the_buffer_are_dropped():
    window = small()
    capacity = window.config.capacity
    # torque lags far behind the other topics: its samples are in order for torque,
    # but older than anything the buffer still holds
    feed(window, range(3 * capacity), ('curvature', 'lateral_error', 'wheel_angle'))
    assert window.add('torque', 5 * DT_NS, 0.0) == Outcome.LATE
    # older than the out-of-order tolerance of its own signal
    assert window.add('curvature', (3 * capacity - 50) * DT_NS, 0.0) == Outcome.LATE
    assert window.stats.late == 2


def test_time_going_backwards_resets_the_buffer_and_drops_stale_samples():
    window = small()
    feed(window, range(150))
    assert window.next_window() is not None
    epoch = window.epoch
    # the source restarts at 0 s: curvature of the new run arrives first, while old
    # samples of the other topics are still queued
    assert window.add('curvature', 0, value('curvature', 0)) == Outcome.RESTART
    assert window.stats.restarts == 1 and window.epoch == epoch + 1
    assert window.buffered_steps() == 0
    # still queued on their topics, even newer than what curvature had reached
    assert window.add('torque', 150 * DT_NS, 1.0) == Outcome.STALE
    assert window.add('wheel_angle', 155 * DT_NS, 1.0) == Outcome.STALE
    for signal in SIGNALS[1:]:
        assert window.add(signal, 0, value(signal, 0)) == Outcome.ACCEPTED
    feed(window, range(1, 100))
    win = window.next_window()
    assert win is not None and win.epoch == epoch + 1 and win.end_step == 99
    assert_rows(win, 0, 100)
    assert window.stats.stale == 2 and window.stats.restarts == 1


def test_a_small_step_back_is_out_of_order_not_a_restart():
    window = small(tolerance_s=0.5)
    feed(window, range(100))
    assert window.add('torque', 95 * DT_NS + 1, 0.0) == Outcome.BURST   # step 95, other stamp
    assert window.stats.restarts == 0


def test_gaps_stop_the_windows_until_a_contiguous_one_exists():
    window = small()
    windows = []
    for k in range(400):
        if 120 <= k < 140:           # 0.2 s without any sample
            continue
        feed(window, [k])
        win = window.next_window()
        if win is not None:
            windows.append(win.end_step)
    # 99 is before the gap; 149..239 contain it; 249 is the first contiguous one after it
    assert windows[0] == 99
    assert all(end - 99 > 139 for end in windows[1:])
    assert windows[1] == 249
    assert window.stats.gaps == 1 and window.stats.gap_steps == 20
    assert window.stats.gap_windows >= 1


def test_a_topic_that_never_arrives_or_stops_is_named():
    window = small()
    window.note_start(0.0)
    for k in range(100):
        for signal in ('curvature', 'lateral_error', 'torque'):
            window.add(signal, k * DT_NS, 1.0, arrival=k * 0.1)
    missing = window.missing_signals(now=10.0, timeout=5.0)
    assert missing == {'wheel_angle': 'never received'}
    assert window.next_window() is None          # no complete row at all
    # torque stops at 9.9 s, the others go on
    for k in range(100, 200):
        for signal in ('curvature', 'lateral_error'):
            window.add(signal, k * DT_NS, 1.0, arrival=k * 0.1)
    missing = window.missing_signals(now=20.0, timeout=5.0)
    assert missing['wheel_angle'] == 'never received'
    assert missing['torque'].startswith('no sample for')
    assert 'curvature' not in missing


def test_memory_is_bounded_and_evictions_counted():
    window = small()
    capacity = window.config.capacity
    feed(window, range(20 * capacity))
    assert window._values.shape[0] == capacity
    assert window.stats.evicted == 20 * capacity - capacity
    assert window.buffered_steps() == capacity


def test_a_slow_consumer_gets_the_newest_window_and_skipped_hops_are_counted():
    window = small(extra_s=5.0)
    feed(window, range(100))
    assert window.next_window().end_step == 99
    feed(window, range(100, 400))      # 6 hops while a fit was running
    win = window.next_window()
    assert win.end_step == 399 and win.skipped == 5
    assert window.stats.skipped_windows == 5
    assert window.next_window() is None
    assert_rows(win, 300, 100)


@pytest.mark.parametrize('late_steps', [1, 40, 99])
def test_a_due_window_taken_up_to_a_hop_late_is_whole(late_steps):
    # found by bench/soak.py (60 s windows every 10 s, fits of 3-7 s): a window that fell
    # due while a fit was running was lost when the fit ended more than extra_s +
    # tolerance_s after the due point -- its first rows had left the ring buffer -- and it
    # was counted as a gap window without any gap; the buffer must reach back a whole hop
    window = small(window_s=1.0, hop_s=1.0, extra_s=0.2)
    feed(window, range(100))
    assert window.next_window().end_step == 99
    feed(window, range(100, 200 + late_steps))     # due at 199, taken late_steps later
    win = window.next_window()
    assert win is not None and win.end_step == 199 and win.skipped == 0
    assert_rows(win, 100, 100)
    assert window.stats.gap_windows == 0 and window.stats.gaps == 0
    assert window.config.capacity >= 100 + 100 + 10


def test_reconfigure_keeps_the_samples_and_validates():
    window = small(extra_s=2.0)
    feed(window, range(250))
    window.reconfigure(window.config.replace(window_s=2.0, hop_s=1.0))
    win = window.next_window()
    assert win is not None and win.sample_count == 200 and win.end_step == 249
    assert_rows(win, 50, 200)
    for changes, message in [({'hop_s': 3.0}, 'must not exceed'),
                             ({'window_s': -1.0}, 'positive'),
                             ({'rate_hz': 0.0}, 'positive'),
                             ({'restart_threshold_s': 0.05}, 'must exceed')]:
        with pytest.raises(ValueError, match=message):
            window.config.replace(**changes)


def test_unknown_signal_is_counted():
    window = small()
    assert window.add('compass', 0, 1.0) == Outcome.UNKNOWN
    assert window.stats.unknown == 1


def test_time_jumping_forward_beyond_the_buffer_resets_it():
    # a source switching from simulated to wall-clock stamps: nothing buffered can be
    # used with the new samples; no absurd gap or skipped-hop counts
    window = small()
    feed(window, range(150))
    assert window.next_window() is not None
    epoch, skipped = window.epoch, window.stats.skipped_windows
    wall_ns = 1_717_200_000 * 10 ** 9
    assert window.add('curvature', wall_ns, value('curvature', 0)) == Outcome.JUMP
    assert window.stats.forward_jumps == 1 and window.stats.restarts == 0
    assert window.epoch == epoch + 1 and window.buffered_steps() == 0
    # a sample of the old clock still queued on another topic is stale
    assert window.add('torque', 150 * DT_NS, 1.0) == Outcome.STALE
    for signal in SIGNALS[1:]:
        assert window.add(signal, wall_ns, value(signal, 0)) == Outcome.ACCEPTED
    feed(window, range(1, 100), offset_ns=wall_ns)
    win = window.next_window()
    assert win is not None and win.epoch == epoch + 1 and win.start_ns == wall_ns
    assert_rows(win, 0, 100)
    assert window.stats.gaps == 0 and window.stats.skipped_windows == skipped
    assert window.stats.stale == 1
    # a jump within the buffer's reach is a gap, not a reset
    feed(window, range(130, 200), offset_ns=wall_ns)
    assert window.stats.forward_jumps == 1
    window.next_window()
    assert window.stats.gaps == 1 and window.stats.gap_steps == 30


def test_a_topic_silent_longer_than_the_buffer_is_one_gap_of_its_whole_length():
    window = small()
    capacity = window.config.capacity
    silent = range(100, 100 + 3 * capacity)
    for k in range(100 + 3 * capacity + 150):
        feed(window, [k], [s for s in SIGNALS if not (s == 'torque' and k in silent)])
        window.next_window()           # polled as the node's worker does
    assert window.stats.gaps == 1 and window.stats.gap_steps == len(silent)
    # the same, polled rarely: the evicted complete steps are not taken for missing ones
    window = small()
    for k in range(100 + 3 * capacity + 150):
        feed(window, [k], [s for s in SIGNALS if not (s == 'torque' and k in silent)])
        if k % (capacity // 2) == 0:
            window.next_window()
    assert window.stats.gaps == 1 and window.stats.gap_steps == len(silent)
