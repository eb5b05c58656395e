"""``bench/soak.py`` in short: its loop loses nothing and its bookkeeping adds up.

90 simulated seconds (a driver switch every 30 s, a sample every 5 s, 20 s
windows every 10 s) through :func:`run_soak` on a private context and a free
domain, then the outputs written and read back: so the soak script cannot
rot silently between the (hand-run) soaks.  No timing is checked; the run
takes 20 to 80 s of wall time, depending on the load.

The soak runs every node in one process.  With the estimator's fits in a
thread (``fit_isolation:=thread``), sharing the GIL with the simulator's
publishing, a 20 s fit took 5 to 7 s of wall time (0.3 s alone) and only 3 or
4 of the 8 windows were fitted -- which ones depended on the machine's speed,
so whether a profile came after each driver switch did too (a fresh-clone CI
failed that way).  The node's default, fits in a child process, took 0.3 to
0.7 s per window here and fitted all 8.  The simulator runs at most 4 samples
per 10 ms tick (4x real time), which leaves a slow machine a margin.
"""

import importlib.util
import math
import os

from steer_common import domains
import pytest
import rclpy
from rclpy.context import Context
from rclpy.logging import LoggingSeverity

#: Timing-sensitive (a closed loop of three nodes; its latency and loss figures): ``make test``
#: runs the tests marked ``serial`` alone, after the others (pytest.ini).
pytestmark = pytest.mark.serial

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DURATION = 90.0
SWITCH_EVERY = 30.0
WINDOW = 20.0
HOP = 10.0
#: Two drivers whose 20 s windows are published at the default remnant (the 'relaxed'
#: driver's are mostly refused: too little excitation in 20 s).
DRIVERS = ('smooth', 'tight')
SAMPLE_EVERY = 5.0


def load_soak():
    """Import ``bench/soak.py`` (``bench/`` is not a package)."""
    spec = importlib.util.spec_from_file_location('soak', os.path.join(ROOT, 'bench',
                                                                       'soak.py'))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


soak = load_soak()


def warm_up_the_engine():
    """Fit one window first: a cold numba cache compiles for a minute inside the first fit."""
    from steer_estimator.estimation import fit, FitSettings
    from steer_model.datasets import remnant_drive
    table, _ = remnant_drive('smooth', 0.2, 0.0, 'mixed-road', duration=WINDOW, seed=1)
    fit(table, FitSettings())


@pytest.fixture(scope='module')
def run():
    """Run one short soak for every test of the module."""
    warm_up_the_engine()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with domains.domain_id() as domain_id:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain_id)
        try:
            result = soak.run_soak(
                hours=DURATION / 3600.0, switch_every_s=SWITCH_EVERY,
                sample_every_s=SAMPLE_EVERY, latency_window_s=30.0, warmup_s=10.0,
                drivers=DRIVERS, batch_size=4,
                # accumulate: the estimator's default and soak.py's (--accumulate)
                estimator_parameters={'window_s': WINDOW, 'hop_s': HOP, 'accumulate': True},
                context=ctx, log_level=LoggingSeverity.ERROR, timeout=300.0)
        finally:
            ctx.try_shutdown()
    return result


def test_no_sample_is_lost_on_any_topic(run):
    assert not run.timed_out
    samples = int(DURATION * 100)
    assert run.simulator['samples'] == samples and run.simulator['finished']
    assert run.lost == 0, [row for row in run.topics if row['lost']]
    # nobody else on the domain: one publisher per signal (cross-talk would show here)
    assert set(run.conditions['publishers'].values()) == {1}, run.conditions['publishers']
    rows = {(r['topic'], r['subscriber']): r for r in run.topics}
    for topic in ('road/curvature', 'vehicle/lateral_error', 'steering/torque',
                  'steering/wheel_angle'):
        assert rows[(topic, 'estimator')]['received'] == samples
    for topic in ('road/curvature', 'vehicle/lateral_error', 'steering/wheel_angle'):
        assert rows[(topic, 'controller')]['received'] == samples
    # the controller answered every sample (idle fades come on top); the simulator got each
    assert rows[('steering/assist_torque', 'simulator')]['published'] >= samples
    # what the subscribers saw missing: nothing
    assert run.estimator['late'] == run.estimator['gaps'] == run.estimator['interpolated'] == 0
    assert run.controller['late'] == run.controller['dropped_pending'] == 0
    assert run.controller['pending'] == 0 and run.controller['samples'] == samples
    # the controller core stepped every sample once: none skipped (duplicate, burst), none
    # interpolated over (a hole), no restart, nothing non-finite
    for key in ('skipped', 'interpolated', 'gaps', 'time_jumps', 'nonfinite'):
        assert run.controller[key] == 0, key
    assert run.estimator['duplicates'] == run.estimator['bursts'] == 0
    assert run.estimator['restarts'] == 0


def test_memory_and_queues_stay_bounded(run):
    series = run.series
    # the estimator's ring buffer and the controller's pending stamps never exceed their
    # bounds; the window buffer fills to a window and no further than its capacity
    capacity = run.estimator['buffer_capacity']
    assert 0 < max(series['est_buffered']) <= capacity
    assert max(series['ctl_pending_max']) <= 1000
    # threads: the executor's, DDS's and the estimator's one fit worker -- no thread per fit
    # (eight fits ran) and none left over
    assert max(series['threads']) - min(series['threads']) <= 2
    # resident memory after the warm-up: a minute cannot show a slope below 1 MB/h, but a
    # leak per sample or per fit (a kept window, a growing list) shows as tens of MB here
    # (after the first fit: it imports and compiles the engine, some 50 MB)
    after = [rss for done, rss in zip(series['fits_done'], series['rss_mb']) if done >= 1]
    assert len(after) >= 5
    assert max(after) - min(after) < 30.0, after
    # the fits ran in the estimator's child process (its default): its memory too, and it
    # was started once (never died, no fit cancelled)
    child = [rss for done, rss in zip(series['fits_done'], series['fit_rss_mb']) if done >= 1]
    assert len(child) >= 5 and all(math.isfinite(rss) and rss > 0 for rss in child), child
    assert max(child) - min(child) < 30.0, child
    assert set(series['fit_process_starts']) == {1.0}
    assert run.estimator['fit_process_pid'] not in (0, os.getpid())


def test_drivers_switch_in_turn_and_the_truths_arrive(run):
    assert run.switches == [(SWITCH_EVERY, 'tight'), (2 * SWITCH_EVERY, 'smooth')]
    rows = {(r['topic'], r['subscriber']): r for r in run.topics}
    truth = rows[('driver_profile/ground_truth', 'soak_monitor')]
    assert truth['published'] == truth['received'] == 3         # the start and two switches


def test_profiles_and_fits_add_up(run):
    est = run.estimator
    assert est['windows'] >= 1 and est['fit_errors'] == 0
    # every window on the hop grid (ends at 19.99, 24.99, ... 89.99 s) was fitted or skipped
    # for a newer one while a fit ran -- none dropped for want of data (gap_windows: the
    # soak found windows lost when a fit ended more than 5.5 s after one fell due)
    grid = int((DURATION - WINDOW) / HOP) + 1
    assert est['gap_windows'] == 0
    assert est['windows'] + est['skipped_windows'] == grid, est
    assert est['fits_done'] == est['windows']
    # driver_profile/window: every accepted window's own fit; driver_profile (the
    # controller's): the accumulated profiles, also after a refused window, none while a
    # new driver's pool is empty -- so as many as the estimator says, not one per window
    accepted = est['fits_done'] - est['fits_rejected']
    rows = {(r['topic'], r['subscriber']): r for r in run.topics}
    assert rows[('driver_profile/window', 'soak_monitor')]['received'] == accepted
    assert run.windows.rows == accepted >= 1
    assert all(w > 0 for w in run.windows['fit_wall_time'])
    for who in ('controller', 'soak_monitor'):
        assert rows[('driver_profile', who)]['received'] == est['published']
    assert run.profiles.rows == est['published']
    assert set(run.profiles['accumulated']) == {1.0}
    assert all(s > 0 for s in run.profiles['since_s'])
    assert run.controller['profiles_accepted'] + run.controller['profiles_refused'] == \
        est['published']
    # the pooling's own cost is counted, and a change is in the count and the series
    assert 0.0 < est['pool_wall_s'] and est['pool_wall_max_s'] <= est['pool_wall_s']
    assert len(run.changes) == est['driver_changes'] == run.series['driver_changes'][-1]
    # window fits keep coming: before the first switch and after each one (a window ending
    # after the switch holds the new driver)
    ends = run.windows['t']
    # (the first window ends at 19.99 s, its last sample: a whole window before the switch)
    assert any(WINDOW - HOP / 2 <= t < SWITCH_EVERY for t in ends), ends
    for switch, _ in run.switches:
        assert any(t > switch for t in ends), (switch, ends)
    # and accumulated profiles at hops after each switch (stamped with the hop's window end;
    # their window_end is the newest pooled window's, which may still be before the switch)
    stamps = run.profiles['stamp']
    assert all(s >= t for s, t in zip(stamps, run.profiles['t']))
    for switch, _ in run.switches:
        assert any(s > switch for s in stamps), (switch, stamps)
    # the controller took them: at least one accepted
    assert run.controller['profiles_accepted'] >= 1


def test_the_series_samples_the_whole_drive(run):
    series = run.series
    t = series['t_sim']
    assert t[0] == 0.0 and t[-1] == DURATION
    assert all(b > a for a, b in zip(t, t[1:]))
    # one row at the start, one per SAMPLE_EVERY crossed before the end, one at the end
    assert series.rows == int(DURATION / SAMPLE_EVERY) + 1
    assert all(r > 0 for r in series['rss_mb']) and all(n >= 1 for n in series['threads'])
    assert max(series['backlog_max']) < run.conditions['signal_depth']
    assert all(1 <= b <= 4 for b in series['batch_size'])
    assert series['samples'][-1] == DURATION * 100
    assert series['fits_done'][-1] == run.estimator['fits_done']
    assert series['profiles_received'][-1] == run.profiles.rows
    assert series['windows_received'][-1] == run.windows.rows
    assert len(series.columns['rss_mb']) == series.rows


def test_outputs_are_written_and_read_back(run, tmp_path):
    summary = soak.summarize(run, warmup_s=10.0)
    assert summary['lost_total'] == 0 and summary['switches'] == 2
    acc = summary['accumulation']
    assert acc['accumulate'] and acc['accumulated_profiles'] == run.estimator['published']
    assert acc['window_profiles'] == run.windows.rows
    assert [d['switch_s'] for d in acc['detected']] == [s for s, _ in run.switches]
    assert len(acc['false_changes']) + sum(d['delay_s'] is not None for d in acc['detected']) \
        == len(run.changes)
    assert summary['fit_latency_s']['count'] == run.windows.rows
    assert math.isfinite(summary['rss_slope_mb_per_sim_hour'])
    assert summary['threads']['max'] >= summary['threads']['min'] >= 1
    lines = soak.report_lines(run, summary)
    assert any('lost in total: 0' in line for line in lines)
    assert summary['fit_process_rss_mb']['starts'] == 1
    assert any('fit process RSS after its first fit' in line for line in lines)
    paths = soak.write_outputs(run, summary, str(tmp_path))
    names = {os.path.basename(p) for p in paths}
    assert {'samples.csv', 'profiles.csv', 'windows.csv', 'summary.json', 'soak_memory.png',
            'soak_latency.png', 'soak_drops.png'} <= names
    from steer_estimator.online import OnlineConfig
    assert any(line.startswith(f'  accumulate on (block_s {OnlineConfig.block_s:g} s): ')
               for line in lines)
    # --replot reads the same run back: the same accumulation figures
    again = soak.load_result(str(tmp_path))
    assert again.windows.rows == run.windows.rows and again.changes == run.changes
    assert soak.summarize(again, warmup_s=10.0)['accumulation'] == acc
    back = soak.load_result(str(tmp_path))
    assert back.series.rows == run.series.rows
    assert back.series['t_sim'] == run.series['t_sim']
    assert back.topics == run.topics
    again = soak.summarize(back, warmup_s=10.0)
    assert again['rss_slope_mb_per_sim_hour'] == pytest.approx(
        summary['rss_slope_mb_per_sim_hour'], rel=1e-4)


def test_helpers():
    assert soak.percentile([3.0, 1.0, 2.0], 50) == 2.0
    assert soak.percentile([1.0, 2.0], 100) == 2.0
    assert math.isnan(soak.percentile([], 50))
    assert soak.fit_slope([0, 1, 2, 3], [1.0, 3.0, 5.0, 7.0]) == pytest.approx(2.0)
    assert math.isnan(soak.fit_slope([0, 1], [0.0, 1.0]))
    status = soak.proc_status()
    assert status['rss_mb'] > 0 and status['threads'] >= 1
    with pytest.raises(ValueError):
        soak.run_soak(hours=0.0)
    with pytest.raises(ValueError):
        soak.run_soak(hours=0.01, pace='sometimes')
    with pytest.raises(SystemExit) as exit_info:
        soak.main(['--help'])
    assert exit_info.value.code == 0
