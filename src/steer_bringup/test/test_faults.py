# Fault injection into the ROS-free cores of the online loop (steer_bringup.faults):
# the estimator (OnlineEstimator, synchronous fits on a simulated wall clock) and the
# controller (HumanLikeController).  For each fault: nothing escapes, the diagnostic names
# the problem, the right samples are dropped and counted, and the cores are back to normal
# afterwards.  The node wiring of some of these faults: test_estimator_node.py.
import math
import threading
import time

import numpy as np
import pytest
from steer_controller import ControllerSettings, HumanLikeController, profile_from_text
from steer_bringup import faults
from steer_bringup.faults import (controller_rows, FailingFit, quantity_errors, run_controller,
                                  run_estimator, stream_from_table, WALL_EPOCH_NS)
from steer_estimator.online import ERROR, OK, OnlineConfig, OnlineEstimator, WARN
from steer_estimator.window import Outcome
from steer_model.datasets import remnant_drive
from steer_model.io import SignalTable
from steer_model.parameters import identifiable_combinations, VehicleParameters

#: Timing-sensitive (faults injected into a running loop at wall-time moments): ``make test`` runs
#: the tests marked ``serial`` alone, after the others (pytest.ini).
pytestmark = pytest.mark.serial

S = 1_000_000_000       # ns per s
RATE = 100              # rows per s
# short windows and a small GA keep the fits near a second each; noise-free data with
# the wind at the centre of gravity: no yaw moment, and no observer error draws (they
# would state a real car's sensor noise, which these drives do not have)
CONFIG = OnlineConfig(window_s=20.0, hop_s=20.0, population=20, generations=4,
                      yaw_moment_std=0.0, engine_options='lm_starts=1,observer_draws=0')
QUANTITIES = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L')
ACCURACY = 0.03         # of noise-free 20 s windows (measured: below 0.1 %)


def truth_of(drive_truth):
    values = drive_truth.driver.values
    quantities = dict(identifiable_combinations(values, VehicleParameters().V_x))
    quantities.update({name: values[name] for name in ('T_I', 'T_L', 'tau_p')})
    return quantities


@pytest.fixture(scope='module')
def drive():
    """Return 100 s of the smooth driver on mixed-road (no remnant, no wind) and its truth."""
    table, truth = remnant_drive('smooth', 0.0, 0.0, 'mixed-road', duration=100.0, seed=1)
    return table, truth_of(truth)


def part(table, seconds):
    """Return the first ``seconds`` of a drive."""
    n = int(round(seconds * RATE))
    return SignalTable(table.t[:n], table.curvature[:n], table.lateral_error[:n],
                       table.torque[:n], table.wheel_angle[:n])


@pytest.fixture(scope='module')
def clean(drive):
    """Run the estimator on the first 41 s, untouched: two windows, two profiles."""
    table, _ = drive
    return run_estimator(stream_from_table(part(table, 41.0)), CONFIG)


def assert_accurate(profile, truth, tolerance=ACCURACY):
    errors = quantity_errors(profile, truth)
    assert set(QUANTITIES) <= set(errors)
    for name in QUANTITIES:
        assert abs(errors[name]) < tolerance, (name, errors)


def assert_same_profile(profile, reference, rel=1e-6):
    """Check the same window and data give the same estimate (MINPACK: up to rounding)."""
    assert (profile.window_start_ns, profile.window_end_ns) == \
        (reference.window_start_ns, reference.window_end_ns)
    for name in QUANTITIES:
        assert profile.quantities[name][0] == pytest.approx(reference.quantities[name][0],
                                                            rel=rel), name


def report_at(run, wall):
    """Return the (input, fit) reports taken at ``wall`` [s]."""
    for t, inputs, fit in run.reports:
        if abs(t - wall) < 1e-6:
            return inputs, fit
    raise AssertionError(f'no report at {wall} s')


def warnings(run):
    """Return wall time [s] -> message of every input report that is not OK."""
    return {round(t, 3): i.message for t, i, _ in run.reports if i.level != OK}


def test_clean_data_gives_accurate_profiles_and_quiet_diagnostics(clean, drive):
    # the reference of the fault tests: it must itself be right
    _, truth = drive
    assert [p.window_start_ns for p in clean.profiles] == [0, 20 * S]
    for profile in clean.profiles:
        assert_accurate(profile, truth)
        assert profile.fit_kind == 'global' and profile.sample_count == 20 * RATE
    assert warnings(clean) == {}
    assert clean.sample_outcomes == {Outcome.ACCEPTED: 4 * 41 * RATE}
    assert all(f.level == OK for f in clean.fit_reports())
    inputs, fit = report_at(clean, 42.0)
    assert inputs.message == 'receiving all signals'
    assert fit.message.startswith('global fit published')


def test_nonfinite_samples_are_dropped_counted_and_filled(clean, drive):
    table, truth = drive
    stream = stream_from_table(part(table, 41.0))
    stream = faults.corrupt(stream, 'torque', [500], math.nan)
    stream = faults.corrupt(stream, 'wheel_angle', [501], math.inf)
    stream = faults.corrupt(stream, 'curvature', [1200], -math.inf)
    stream = faults.corrupt(stream, 'lateral_error', [3000, 3001, 3002], math.nan)
    run = run_estimator(stream, CONFIG)
    # every signal has a counter, the optional ones (not in this stream) at zero
    assert run.counters['nonfinite'] == {'curvature': 1, 'lateral_error': 3, 'torque': 1,
                                         'wheel_angle': 1, 'speed': 0, 'yaw_rate': 0,
                                         'heading_error': 0, 'lateral_acceleration': 0}
    assert run.sample_outcomes[Outcome.NONFINITE] == 6
    # each missing value filled once (short holes), no gap
    assert run.counters['interpolated'] == 6 and run.counters['gaps'] == 0
    # the report after each burst of bad values says how many, the others are quiet
    assert warnings(run) == {6.0: 'since the last report: 2 non-finite',
                             13.0: 'since the last report: 1 non-finite',
                             31.0: 'since the last report: 3 non-finite'}
    assert report_at(run, 6.0)[0].level == WARN
    assert report_at(run, 6.0)[0].values['rejected_nonfinite'] == '2'
    assert report_at(run, 6.0)[0].values['steering/torque nonfinite'] == '1'
    assert len(run.profiles) == 2
    for profile, reference in zip(run.profiles, clean.profiles):
        assert_accurate(profile, truth)
        assert_same_profile(profile, reference, rel=0.01)


@pytest.mark.parametrize('gap_s', [0.1, 2.0, 10.0])
def test_a_gap_on_one_topic_skips_the_windows_across_it(drive, gap_s):
    table, truth = drive
    rows = range(500, 500 + int(round(gap_s * RATE)))
    run = run_estimator(faults.drop(stream_from_table(part(table, 41.0)), 'torque', rows),
                        CONFIG)
    counters = run.counters
    assert counters['received']['torque'] == 41 * RATE - len(rows)
    assert counters['gaps'] == 1 and counters['gap_steps'] == len(rows)
    assert counters['gap_windows'] == 1 and counters['windows'] == 1
    # the window across the gap is not fitted; the next, contiguous one is, as usual
    (profile,) = run.profiles
    assert profile.window_start_ns == 20 * S
    assert_accurate(profile, truth)
    warned = warnings(run)
    gap_reports = [t for t, message in warned.items() if message.endswith('1 gap')]
    assert len(gap_reports) == 1 and 5.0 + gap_s < gap_reports[0] <= 5.0 + gap_s + 2.0
    # silent longer than topic_timeout_s (5 s): named while it lasts
    stopped = {t for t, message in warned.items() if message == 'stopped: steering/torque'}
    expected = {float(t) for t in range(10, 16)} if gap_s > CONFIG.topic_timeout_s else set()
    assert stopped == expected
    assert set(warned) == stopped | set(gap_reports)
    assert run.reports[-1][1].message == 'receiving all signals'


def test_reordered_and_duplicated_samples_are_counted_and_change_nothing(clean, drive):
    table, truth = drive
    stream = stream_from_table(part(table, 41.0))
    stream = faults.delay(stream, 'torque', [1000, 1500, 2200], by=3)    # 30 ms late
    stream = faults.delay(stream, 'lateral_error', [2500], by=80)        # 0.8 s: too late
    stream = faults.duplicate(stream, 'curvature', range(700, 705))
    run = run_estimator(stream, CONFIG)
    counters = run.counters
    assert counters['out_of_order'] == 3 and counters['late'] == 1
    assert counters['duplicates'] == 5 and counters['interpolated'] == 1
    assert run.sample_outcomes[Outcome.OUT_OF_ORDER] == 3
    assert run.sample_outcomes[Outcome.DUPLICATE] == 5
    assert run.sample_outcomes[Outcome.LATE] == 1
    assert warnings(run) == {8.0: 'since the last report: 5 duplicate',
                             11.0: 'since the last report: 1 out-of-order',
                             16.0: 'since the last report: 1 out-of-order',
                             23.0: 'since the last report: 1 out-of-order',
                             26.0: 'since the last report: 1 late'}
    first, second = run.profiles
    # the first window has exactly the clean data: exactly the clean estimate
    assert_same_profile(first, clean.profiles[0])
    assert_accurate(second, truth)
    assert_same_profile(second, clean.profiles[1], rel=0.01)


def test_a_simulator_restart_resets_and_the_new_run_is_fitted(drive):
    table, truth = drive
    tight, tight_truth = remnant_drive('tight', 0.0, 0.0, 'mixed-road', duration=21.0, seed=2)
    # the simulator restarts with another driver; torque and wheel angle still have
    # three samples of the old run queued when the new run's first sample arrives
    stream = faults.restart(stream_from_table(part(table, 21.0)), stream_from_table(tight),
                            queued=('torque', 'wheel_angle'), queued_rows=3)
    run = run_estimator(stream, CONFIG)
    counters = run.counters
    assert counters['restarts'] == 1 and counters['stale'] == 6
    assert run.sample_outcomes[Outcome.RESTART] == 1 and run.sample_outcomes[Outcome.STALE] == 6
    assert counters['gaps'] == 0 and counters['skipped_windows'] == 0
    assert warnings(run) == {22.0: 'since the last report: time went backwards: buffer reset '
                                   '(1 restart(s))'}
    before, after = run.profiles
    assert before.window_start_ns == 0 and after.window_start_ns == 0
    assert_accurate(before, truth)
    # the new run's window: the new driver, from a global fit that says why
    assert_accurate(after, truth_of(tight_truth))
    assert after.fit_kind == 'global' and 'restarted' in after.global_reason


def test_a_bag_loop_fits_the_same_window_again(clean, drive):
    table, _ = drive
    once = stream_from_table(part(table, 21.0))
    run = run_estimator(faults.restart(once, once), CONFIG)
    assert run.counters['restarts'] == 1 and run.counters['stale'] == 0
    received = {name: 2 * 21 * RATE for name in ('curvature', 'lateral_error', 'torque',
                                                 'wheel_angle')}
    assert {k: v for k, v in run.counters['received'].items() if v} == received
    first, second = run.profiles
    assert_same_profile(first, clean.profiles[0])
    assert_same_profile(second, clean.profiles[0])
    assert list(warnings(run).values()) == [
        'since the last report: time went backwards: buffer reset (1 restart(s))']


def test_a_topic_silent_for_a_minute_is_named_and_the_estimator_recovers(drive):
    table, truth = drive
    silent = range(10 * RATE, 70 * RATE)
    run = run_estimator(faults.drop(stream_from_table(table), 'torque', silent), CONFIG)
    counters = run.counters
    assert counters['received']['torque'] == 100 * RATE - len(silent)
    assert counters['gaps'] == 1 and counters['gap_steps'] == len(silent)
    # named from topic_timeout_s after its last sample until it is back
    for t in range(15, 71):
        inputs, _ = report_at(run, float(t))
        assert inputs.level == WARN and inputs.message == 'stopped: steering/torque', t
        assert inputs.values['missing_topics'].startswith('steering/torque (no sample for')
    assert report_at(run, 14.0)[0].level == OK
    after = [(t, m) for t, m in warnings(run).items() if t > 70.0]
    assert [m for _, m in after] == ['since the last report: 1 gap']
    # the first full window after its return is published, as accurate as ever
    (profile,) = run.profiles
    assert profile.window_start_ns == 80 * S
    assert_accurate(profile, truth)
    assert run.reports[-1][1].message == 'receiving all signals'


def test_bursts_at_ten_times_the_rate_keep_one_sample_per_step(clean, drive):
    table, _ = drive
    rows = range(10 * RATE, 12 * RATE)
    run = run_estimator(faults.burst(stream_from_table(part(table, 21.0)), rows, factor=10),
                        CONFIG)
    # nine of every ten samples of each signal in the burst are one too many
    assert run.counters['bursts'] == 9 * len(rows) * 4
    assert run.sample_outcomes[Outcome.BURST] == 9 * len(rows) * 4
    warned = warnings(run)
    assert sorted(warned) == [11.0, 12.0, 13.0]
    counts = [int(message.split(': ')[1].split(' ')[0]) for message in warned.values()]
    assert all(message.endswith(' burst') for message in warned.values())
    assert sum(counts) == 9 * len(rows) * 4
    # the samples on the grid are kept: the clean estimate
    (profile,) = run.profiles
    assert_same_profile(profile, clean.profiles[0])


def test_clock_switches_between_wall_and_sim_time_reset_the_buffer(drive):
    table, truth = drive
    # the source stamps with wall time, switches to /clock (sim time, back by 54 years)
    # at 21 s and to wall time again at 42 s
    stream = stream_from_table(part(table, 63.0), start_ns=WALL_EPOCH_NS)
    stream = faults.shift(stream, 21 * RATE, -WALL_EPOCH_NS)
    stream = faults.shift(stream, 42 * RATE, WALL_EPOCH_NS)
    run = run_estimator(stream, CONFIG)
    counters = run.counters
    assert counters['restarts'] == 1 and counters['forward_jumps'] == 1
    assert run.sample_outcomes[Outcome.RESTART] == 1 and run.sample_outcomes[Outcome.JUMP] == 1
    # no absurd counts from a jump of 54 years
    assert counters['gaps'] == 0 and counters['skipped_windows'] == 0
    assert counters['gap_windows'] == 0 and counters['late'] == 0
    assert warnings(run) == {
        22.0: 'since the last report: time went backwards: buffer reset (1 restart(s))',
        43.0: 'since the last report: time jumped forward: buffer reset (1 jump(s))'}
    assert report_at(run, 43.0)[0].values['forward_jump_resets'] == '1'
    assert [p.window_start_ns for p in run.profiles] == [WALL_EPOCH_NS, 21 * S,
                                                         WALL_EPOCH_NS + 42 * S]
    for profile in run.profiles:
        assert_accurate(profile, truth)


def test_a_fit_that_raises_is_an_error_and_the_next_window_is_published(drive):
    table, truth = drive
    engine = FailingFit(fail_on=(1,), error=RuntimeError('boom in the engine'))
    run = run_estimator(stream_from_table(part(table, 41.0)), CONFIG, fit_function=engine)
    (t_failed, failed), (t_published, published) = run.outcomes
    assert not failed.accepted and failed.error == 'RuntimeError: boom in the engine'
    assert failed.message == 'fit failed: RuntimeError: boom in the engine'
    # ERROR from the failure until the next good fit, then OK
    errors = run.fit_reports(t_failed, t_published)
    assert errors and all(f.level == ERROR and f.message == failed.message for f in errors)
    assert all(f.values['last_error'] == failed.error for f in errors)
    assert all(f.level == OK for f in run.fit_reports(t_published))
    assert run.counters['fit_errors'] == 1 and run.counters['fits_done'] == 2
    assert run.counters['published'] == 1 and engine.calls == 2
    assert published.profile.window_start_ns == 20 * S
    assert_accurate(published.profile, truth)


def test_in_the_worker_thread_a_failing_fit_or_listener_stops_nothing(drive):
    # the estimator as the node runs it: fits in its worker thread; the engine raises on
    # the first window, the listener of the profiles on the second
    table, truth = drive
    engine = FailingFit(fail_on=(1,))
    published, states = [], []

    def broken_listener(profile):
        published.append(profile)
        raise ValueError('listener broken')

    estimator = OnlineEstimator(CONFIG, fit_function=engine, on_profile=broken_listener,
                                on_state=states.append)
    estimator.start()
    try:
        stream = stream_from_table(part(table, 41.0))
        for sample in stream[:4 * 2050]:
            estimator.add_sample(sample.signal, sample.stamp_ns, sample.value)
        assert estimator.wait_idle(30.0)
        assert estimator.counters()['fit_errors'] == 1
        assert estimator.diagnostics()[1].level == ERROR
        assert states[-1].state == 'rejected' and 'injected failure' in states[-1].message
        for sample in stream[4 * 2050:]:
            estimator.add_sample(sample.signal, sample.stamp_ns, sample.value)
        assert estimator.wait_idle(30.0)
        counters = estimator.counters()
        assert counters['published'] == 1 and counters['callback_errors'] == 1
        assert states[-1].state == 'published' and estimator.diagnostics()[1].level == OK
        (profile,) = published
        assert_accurate(profile, truth)
        assert estimator._worker.is_alive()
    finally:
        estimator.stop()
    assert not estimator._worker.is_alive()


# ---------------------------------------------------------------------------- the controller
SETTINGS = ControllerSettings(mode='automated', fade_s=0.5)


@pytest.fixture(scope='module')
def control_rows(drive):
    """Return 80 s of the drive as the controller's rows, and the clean run's output."""
    table, _ = drive
    rows = controller_rows(part(table, 80.0))
    return rows, run_controller(HumanLikeController(SETTINGS, profile_from_text('smooth')), rows)


def controller_run(rows, silent_at=None):
    return run_controller(HumanLikeController(SETTINGS, profile_from_text('smooth')), rows,
                          silent_at)


def assert_safe(run):
    """Check the assist is finite, within the torque limit, never faster than the rate limit."""
    assert np.all(np.isfinite(run.assist))
    assert np.max(np.abs(run.assist)) <= SETTINGS.max_torque + 1e-12
    steps = np.abs(np.diff(run.assist))
    assert np.max(steps) <= SETTINGS.max_torque_rate * SETTINGS.dt + 1e-12


def assist_at(run, t):
    """Return the output of the row stepped at time ``t`` [s] (the last one)."""
    index = np.flatnonzero(np.isclose(run.t, t, atol=1e-6))
    return run.assist[index[-1]], run.gain[index[-1]]


WITHOUT_RESTART = {
    # name: (rows from the clean ones, counters expected)
    'non-finite': (lambda r: faults.row_corrupt(faults.row_corrupt(
        faults.row_corrupt(r, [500], 2), [501], 3, math.inf), [900], 1, -math.inf),
        {'nonfinite': 3, 'interpolated': 3}),
    'gap of 0.1 s': (lambda r: np.delete(r, range(1000, 1010), axis=0), {'interpolated': 10}),
    'duplicated': (lambda r: faults.row_duplicate(r, range(700, 705)), {'skipped': 5}),
    'reordered': (lambda r: faults.row_swap(r, [600, 1300]), {'skipped': 2, 'interpolated': 2}),
    'burst 10x': (lambda r: faults.row_burst(r, range(1000, 1200)), {'skipped': 9 * 200}),
}


@pytest.mark.parametrize('name', list(WITHOUT_RESTART))
def test_controller_faults_that_need_no_restart_leave_the_assist_as_it_was(control_rows, name):
    rows, clean = control_rows
    make, expected = WITHOUT_RESTART[name]
    run = controller_run(make(rows[:3000]))
    assert_safe(run)
    counters = {k: v for k, v in run.counters.items()
                if k not in ('samples', 'profiles_accepted') and v}
    assert counters == expected
    # a bad sample fades the assist a little; otherwise it steers on, and after the fault
    # it is the clean run's
    assert run.gain[-1] == 1.0 and np.min(run.gain[300:]) >= 1.0 - 3 * SETTINGS.dt / 0.5
    tail = np.arange(2500, 3000) / RATE
    got = np.array([assist_at(run, t)[0] for t in tail])
    assert np.max(np.abs(got - clean.assist[2500:3000])) < 0.005 * np.max(np.abs(clean.assist))
    if name == 'non-finite':
        assert run.reasons[500] == 'non-finite input' and run.gain[500] < 1.0


def test_controller_restart_from_rest_fades_in_and_steers_as_the_first_run(control_rows):
    # a bag loop or a simulator restart: time goes back to 0 and the drive starts again
    rows, clean = control_rows
    run = controller_run(np.concatenate([rows[:1500], rows[:3000]]))
    assert_safe(run)
    assert run.counters['time_jumps'] == 1 and run.counters['gaps'] == 0
    assert run.reasons[1500] == 'time went backwards: restarted' and run.gain[1500] < 0.05
    np.testing.assert_allclose(run.assist[1500:], clean.assist[:3000], rtol=0, atol=1e-12)


@pytest.mark.parametrize('name', ['gap of 2 s', 'gap of 10 s', 'silent for a minute',
                                  'clock to wall time', 'clock to sim time'])
def test_controller_gaps_and_clock_switches_restart_and_fade_in(control_rows, name):
    rows, _ = control_rows
    at = 1000
    silent = {}
    if name.startswith('gap'):
        faulty = np.delete(rows, range(at, at + int(name.split()[2]) * RATE), axis=0)
    elif name == 'silent for a minute':
        # the node calls idle() every input_timeout_s while nothing arrives
        faulty = np.delete(rows, range(at, at + 60 * RATE), axis=0)
        silent = {at: int(60 / SETTINGS.input_timeout_s)}
    else:
        offset = WALL_EPOCH_NS * 1e-9 * (1 if name.endswith('wall time') else -1)
        faulty = faults.row_jump(rows, at, offset)
    run = controller_run(faulty, silent)
    assert_safe(run)
    key = 'time_jumps' if name == 'clock to sim time' else 'gaps'
    assert run.counters[key] == 1
    assert run.counters['time_jumps'] + run.counters['gaps'] == 1
    first = at + silent.get(at, 0)          # the first row after the fault
    if silent:
        # silent inputs: the assist fades monotonically to zero and stays there
        fading = np.abs(run.assist[at:first])
        assert np.all(np.diff(fading) <= 1e-12) and fading[-1] == 0.0
        assert all(reason == 'inputs silent' for reason in run.reasons[at:first])
    assert 'restarted' in run.reasons[first] and run.gain[first] < 0.05
    # it fades in again over fade_s, and steers
    settle = first + int(SETTINGS.fade_s / SETTINGS.dt)
    assert run.gain[settle] == 1.0 and np.max(np.abs(run.assist[settle:])) > 0.1


@pytest.mark.xfail(strict=True, reason='the observer cannot tell a constant side force from a '
                   'crab angle (neutral-steer vehicle): after a restart in the middle of a drive '
                   'the assist keeps an offset (see steer_controller/README.md)')
def test_controller_after_a_mid_drive_restart_steers_as_without_it(control_rows):
    rows, clean = control_rows
    run = controller_run(np.delete(rows, range(1000, 2000), axis=0))
    tail = np.arange(7500, 8000) / RATE
    got = np.array([assist_at(run, t)[0] for t in tail])
    assert np.max(np.abs(got - clean.assist[7500:8000])) < 0.02 * np.max(np.abs(clean.assist))


def test_the_harness_itself_injects_what_it_says():
    # the fault functions, on a tiny stream
    table = SignalTable(np.arange(5) * 0.01, np.arange(5.0), np.arange(5.0), np.arange(5.0),
                        np.arange(5.0))
    stream = stream_from_table(table)
    assert len(stream) == 20 and [s.row for s in stream[:5]] == [0, 0, 0, 0, 1]
    assert [s.stamp_ns for s in stream if s.signal == 'torque'] == [0, 10 ** 7, 2 * 10 ** 7,
                                                                    3 * 10 ** 7, 4 * 10 ** 7]
    delayed = faults.delay(stream, 'torque', [1], by=2)
    order = [s.row for s in delayed if s.signal == 'torque']
    assert order == [0, 2, 3, 1, 4]
    assert len(faults.duplicate(stream, None, [2])) == 24
    assert len(faults.drop(stream, ('torque', 'curvature'), [0, 1])) == 16
    bursty = faults.burst(stream, [1], factor=10)
    assert len(bursty) == 20 + 4 * 9
    torque = [s for s in bursty if s.signal == 'torque' and s.row == 1]
    assert [s.stamp_ns for s in torque] == [10 ** 7 + j * 10 ** 6 for j in range(10)]
    assert torque[5].value == pytest.approx(1.5)
    joined = faults.restart(stream, stream, queued=('torque',), queued_rows=1)
    assert [s.signal for s in joined[16:22]] == ['curvature', 'lateral_error', 'wheel_angle',
                                                 'curvature', 'torque', 'lateral_error']
    assert joined[20].stamp_ns == 4 * 10 ** 7 and joined[20].wall == joined[19].wall
    assert max(s.row for s in joined) == 9
    engine = FailingFit(fail_on=(2,), engine=lambda *a, **k: 'fitted')
    assert engine() == 'fitted'
    with pytest.raises(RuntimeError):
        engine()
    assert engine() == 'fitted' and engine.calls == 3


def test_the_estimator_survives_a_worker_callback_that_is_slow_and_a_stop_mid_fit(drive):
    # stop() while a fit runs: the GA is cancelled at its next generation, nothing escapes
    table, _ = drive
    started = threading.Event()

    def slow_engine(*args, **kwargs):
        started.set()
        progress = kwargs['progress']
        for generation in range(1000):
            progress(generation, 1000, 1.0)
            time.sleep(0.01)
        raise AssertionError('not cancelled')

    estimator = OnlineEstimator(CONFIG, fit_function=slow_engine)
    estimator.start()
    for sample in stream_from_table(part(table, 21.0)):
        estimator.add_sample(sample.signal, sample.stamp_ns, sample.value)
    assert started.wait(10.0)
    begin = time.monotonic()
    estimator.stop()
    assert time.monotonic() - begin < 1.0
    assert not estimator._worker.is_alive()
    assert estimator.counters()['fit_errors'] == 0 and estimator.counters()['fits_done'] == 0


def test_counters_report_the_buffer_and_a_running_fit(drive):
    # what bench/soak.py samples: the ring buffer's fill against its capacity, and whether a
    # fit is running (the node forwards these counters)
    table, _ = drive
    started, release = threading.Event(), threading.Event()

    def held_engine(*args, **kwargs):
        started.set()
        release.wait(10.0)
        raise RuntimeError('released')

    estimator = OnlineEstimator(CONFIG, fit_function=held_engine)
    counters = estimator.counters()
    capacity = counters['buffer_capacity']
    assert counters['buffered_samples'] == 0 and not counters['fitting']
    assert capacity >= CONFIG.window_s * RATE
    estimator.start()
    try:
        for sample in stream_from_table(part(table, 5.0)):
            estimator.add_sample(sample.signal, sample.stamp_ns, sample.value)
        assert estimator.counters()['buffered_samples'] == 5 * RATE
        for sample in stream_from_table(part(table, 60.0)):
            if sample.stamp_ns >= 5 * S:
                estimator.add_sample(sample.signal, sample.stamp_ns, sample.value)
        assert started.wait(10.0)
        counters = estimator.counters()
        # 60 s went in; the buffer holds its capacity, no more (the oldest rows evicted)
        assert counters['fitting'] and counters['buffered_samples'] == capacity
        assert counters['evicted'] == 60 * RATE - capacity
        release.set()
        assert estimator.wait_idle(10.0)
        assert not estimator.counters()['fitting']
        assert estimator.counters()['fit_errors'] >= 1
    finally:
        release.set()
        estimator.stop()


def test_idle_is_false_while_a_window_is_due_even_after_the_wake_up(drive):
    # the worker clears its wake-up flag and only then takes the due window; idle() in
    # between said True (bench/soak.py's drain stopped there, one fit short)
    table, _ = drive
    estimator = OnlineEstimator(CONFIG, fit_function=lambda *a, **k: 'unused')
    assert estimator.idle()
    for sample in stream_from_table(part(table, 21.0)):
        estimator.add_sample(sample.signal, sample.stamp_ns, sample.value)
    assert estimator.window_due() and not estimator.idle()
    estimator._wake.clear()             # the worker woke up, has not taken the window yet
    assert not estimator.idle()


def test_the_node_counts_fits_whose_basin_check_found_a_lower_basin():
    # a remnant low-passed at 0.5 Hz (in the driver's own band): the first fit of the
    # window ends at tau_p -> 0, the basin check replaces it (test_closed_loop.py), and the
    # estimator's counters and its fit report say so
    table, truth = remnant_drive('stiff', 0.2, 0.0, duration=61.0, seed=3,
                                 remnant_bandwidth=0.5)
    run = run_estimator(stream_from_table(table), OnlineConfig(window_s=60.0, hop_s=60.0,
                                                               seed=3, yaw_moment_std=0.0))
    assert run.counters['global_fits'] == 1 and run.counters['basin_replaced'] == 1
    assert run.reports[-1][2].values['basin_check_replaced'] == '1'
    # the delay-free basin it left stays inside the profile likelihood's 95 % set: the
    # standard errors were widened to reach it, and the report counts that too
    assert run.counters['profile_widened'] == 1
    assert run.reports[-1][2].values['profile_widened'] == '1'
    (profile,) = run.profiles
    values = dict(zip(profile.parameter_names, profile.values))
    assert values['tau_p'] > 0.5 * truth.driver.values['tau_p']
