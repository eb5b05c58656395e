"""The loop: simulator and estimator in one process, connected only by topics.

One drive (module fixture, about a minute of wall time): the ``smooth``
driver on ``mixed-road``, remnant 0.002 N m, the ``tight`` driver takes the
wheel at 60 s, 150 s simulated as fast as possible; the estimator fits 60 s
windows every 10 s, estimating each window's initial state (the node's
default).

Why these settings (measured, see ``src/steer_estimator/README.md``,
"Accuracy in the loop"): with the simulator's default remnant of 0.2 N m the
remnant is as large as the driver's own torque (VAF about 55 % even for the
best fit) and the output-error fit is off by 50 % and more; the error grows
about linearly with the remnant, and at 0.002 N m 60 s windows are within
about 3 %; 30 s windows scatter by about 5 % (the tight driver's T_I, T_L).
tau_p of the tight driver (10 ms) is practically unidentifiable (off by
tens of percent, sometimes flagged), so the check after the switch leaves it
out.
"""

import os

import domain_coordinator
import pytest
import rclpy
from rclpy.context import Context
from rclpy.logging import LoggingSeverity
from steer_estimator.demo import run_loop, truth_at

SWITCH_TIME = 60.0
DURATION = 150.0
TOLERANCE = 0.05
ESTIMATOR = {'window_s': 60.0, 'hop_s': 10.0, 'population': 80, 'generations': 50,
             'seed': 0, 'output': 'both', 'min_vaf': 90.0}


@pytest.fixture(scope='module')
def loop():
    """Run the drive once for every test of the module."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with domain_coordinator.domain_id() as domain_id:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain_id)
        try:
            result = run_loop(duration=DURATION, scenario='mixed-road', driver='smooth',
                              switch_driver='tight', switch_time=SWITCH_TIME, remnant=0.002,
                              seed=1, batch_size=3, estimator_parameters=ESTIMATOR,
                              context=ctx, log_level=LoggingSeverity.WARN, timeout=240.0)
        finally:
            ctx.try_shutdown()
    return result


def errors_against_truth(profile, truths):
    truth = truth_at(truths, profile['t'])
    return {name: (value - truth['quantities'][name]) / truth['quantities'][name]
            for name, (value, _) in profile['quantities'].items()
            if name in truth['quantities']}


def test_loop_runs_to_the_end_without_losing_samples(loop):
    counters = loop.counters
    assert not getattr(loop, 'timed_out', False)
    samples = int(DURATION * 100)
    assert counters['received'] == {name: samples for name in counters['received']}
    for key in ('late', 'gaps', 'duplicates', 'bursts', 'restarts', 'fit_errors'):
        assert counters[key] == 0, key
    assert [t['since'] for t in loop.truths] == [0.0, SWITCH_TIME]
    assert loop.profiles, 'no profile published'


def test_profile_after_60_s_is_within_5_percent_of_the_truth(loop):
    first = loop.profiles[0]
    assert first['kind'] == 'global'
    assert first['start'] == 0.0 and first['t'] == pytest.approx(59.99)
    errors = errors_against_truth(first, loop.truths)
    # every identifiable quantity of the full model (tau_p is identified for smooth)
    assert set(errors) == {'G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L', 'tau_p'}
    assert all(abs(e) < TOLERANCE for e in errors.values()), errors
    assert min(first['vaf_torque'], first['vaf_wheel_angle']) > 99.0


def test_the_switch_triggers_a_global_refit_and_nothing_before_it_does(loop):
    assert loop.counters['global_refits'] >= 1
    before = [p for p in loop.profiles if p['t'] <= SWITCH_TIME]
    assert [p['kind'] for p in before] == ['global']      # the first fit, nothing else
    straddling = [p for p in loop.profiles if p['start'] < SWITCH_TIME < p['t']]
    assert any(p['kind'] == 'global' for p in straddling), [
        (p['t'], p['kind']) for p in loop.profiles]


def test_reconverges_to_the_new_driver_after_the_switch(loop):
    after = [p for p in loop.profiles if p['start'] >= SWITCH_TIME]
    assert after, 'no profile of a window after the switch'
    assert after[-1]['t'] == pytest.approx(DURATION - 0.01)
    errors = errors_against_truth(after[-1], loop.truths)
    core = {n: e for n, e in errors.items() if n != 'tau_p'}   # tau_p = 10 ms: see above
    assert set(core) == {'G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L'}
    assert all(abs(e) < TOLERANCE for e in core.values()), errors
