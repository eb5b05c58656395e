"""The loop: simulator and estimator in one process, connected only by topics.

One drive (module fixture, about a minute of wall time): the ``smooth``
driver on ``mixed-road`` with the simulator's realistic default remnant
(0.2 N m, about 20 % of the torque variance) and wind gusts; the ``tight``
driver takes the wheel at 60 s; 150 s simulated as fast as possible.  The
estimator runs with its defaults (the closed-loop method, global fits that
also start from the last estimate, ``accumulate`` on: ``driver_profile``
carries the accumulated profile, ``driver_profile/window`` each window's
fit) on 60 s windows every 10 s.

What is checked is what the method promises on such data (measured, see
``src/steer_estimator/README.md``, "Accuracy against remnant"): every
published fit of a window that one driver drove holds that driver
within three of its standard errors, the first one also within 15 %.  With
remnant at 20 % a 60 s window determines the gains to about 5 to 15 % (one
sigma, more for the tight driver, whose 10 ms delay is barely
identifiable); the standard errors say so.
"""

import os

from steer_common import domains
import pytest
import rclpy
from rclpy.context import Context
from rclpy.logging import LoggingSeverity
from steer_bringup.demo import run_loop, truth_at

#: Timing-sensitive (a closed loop of two nodes; late samples are counted): ``make test`` runs the
#: tests marked ``serial`` alone, after the others (pytest.ini).
pytestmark = pytest.mark.serial

SWITCH_TIME = 60.0
DURATION = 150.0
#: accumulate is the estimator's default, stated: the window tests read driver_profile/window
ESTIMATOR = {'window_s': 60.0, 'hop_s': 10.0, 'seed': 0, 'accumulate': True}
HOP = ESTIMATOR['hop_s']
QUANTITIES = {'G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L'}


@pytest.fixture(scope='module')
def loop():
    """Run the drive once for every test of the module."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with domains.domain_id() as domain_id:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain_id)
        try:
            result = run_loop(duration=DURATION, scenario='mixed-road', driver='smooth',
                              switch_driver='tight', switch_time=SWITCH_TIME, remnant=0.2,
                              seed=1, batch_size=3, estimator_parameters=ESTIMATOR,
                              context=ctx, log_level=LoggingSeverity.WARN, timeout=240.0)
        finally:
            ctx.try_shutdown()
    return result


def errors_against_truth(profile, truths):
    truth = truth_at(truths, profile['t'])
    return {name: ((value - truth['quantities'][name]) / truth['quantities'][name],
                   (value - truth['quantities'][name]) / std)
            for name, (value, std) in profile['quantities'].items()
            if name in truth['quantities'] and name in QUANTITIES}


def test_loop_runs_to_the_end_without_losing_samples(loop):
    counters = loop.counters
    assert not getattr(loop, 'timed_out', False)
    samples = int(DURATION * 100)
    assert counters['received'] == {name: samples for name in counters['received']}
    for key in ('late', 'gaps', 'duplicates', 'bursts', 'restarts', 'fit_errors'):
        assert counters[key] == 0, key
    assert [t['since'] for t in loop.truths] == [0.0, SWITCH_TIME]
    assert loop.profiles, 'no profile published'
    assert loop.windows, 'no window fit published'


def test_first_profile_holds_the_truth_within_its_uncertainty(loop):
    first = loop.windows[0]
    assert first['kind'] == 'global'
    assert first['start'] == 0.0 and first['t'] == pytest.approx(59.99)
    errors = errors_against_truth(first, loop.truths)
    assert set(errors) == QUANTITIES
    for name, (relative, z) in errors.items():
        assert abs(relative) < 0.15 and abs(z) < 3.0, (name, relative, z)
    # the remnant is a fifth of the torque: the driver model explains the rest
    assert 70.0 < first['vaf_torque'] < 95.0


def test_every_single_driver_window_holds_its_driver(loop):
    single = [p for p in loop.windows
              if p['t'] <= SWITCH_TIME or p['start'] >= SWITCH_TIME]
    after = [p for p in single if p['start'] >= SWITCH_TIME]
    assert after, 'no profile of a window after the switch'
    assert after[-1]['t'] == pytest.approx(DURATION - 0.01)
    for profile in single:
        for name, (relative, z) in errors_against_truth(profile, loop.truths).items():
            assert abs(z) < 3.0, (profile['t'], name, relative, z)


def test_driver_profile_carries_the_accumulated_profile_beside_the_window_fits(loop):
    pooled, windows = loop.profiles, loop.windows
    assert all(p['profile_kind'] == 'accumulated' for p in pooled), pooled
    assert all(w['profile_kind'] == 'window' and w['windows_pooled'] == 1 for w in windows)
    # the first pool is the first window's fit, published with it
    first, window = pooled[0], windows[0]
    assert first['t'] == window['t'] and first['windows_pooled'] == 1
    assert first['accumulated_s'] == pytest.approx(60.0, abs=0.02)
    for name, (value, std) in first['quantities'].items():
        assert value == pytest.approx(window['quantities'][name][0], rel=1e-9), name
    # then at hops of the grid (also after a refused window; none while a new driver's pool
    # is empty), each of at least one window and of no more data than the stint has had;
    # its window_end ('t') is the newest pooled window's end: the same after a refused one
    ends = [p['t'] for p in pooled]
    assert all(b >= a for a, b in zip(ends, ends[1:]))
    for p in pooled:
        assert (p['t'] - first['t']) / HOP == pytest.approx(round((p['t'] - first['t']) / HOP),
                                                            abs=1e-6)
        assert 60.0 - 0.02 <= p['accumulated_s'] <= p['t'] - p['start'] + 0.02, p
    # until a change is detected the stint is the first driver's, from the start
    stint = [p for p in pooled if not any(q['driver_change'] for q in pooled
                                          if q['t'] <= p['t'])]
    assert stint and all(p['start'] == 0.0 for p in stint)
