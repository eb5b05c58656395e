# In-process tests of the controller node: private rclpy Context, free domain id.
import math
import os
import time

from steer_common import domains
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from steer_common.qos import DIAGNOSTICS_QOS, PROFILE_QOS, SIGNAL_QOS
from steer_model.datasets import remnant_drive
from steer_model.profiles import get_driver
from steer_msgs.msg import DriverProfile, ScalarStamped

from diagnostic_msgs.msg import DiagnosticArray  # noqa: I100 (ROS message package)
from steer_controller import ControllerSettings, HumanLikeController, profile_from_text
from steer_controller.controller_node import ASSIST_TOPIC, ControllerConfigError, \
    ControllerNode, PROFILE_TOPIC, SIGNAL_TOPICS


@pytest.fixture
def context():
    """Yield a private, initialised rclpy context on a free domain id."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with domains.domain_id() as domain_id:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain_id)
        try:
            yield ctx
        finally:
            ctx.try_shutdown()


def spin_until(executor, condition, timeout):
    """Spin until ``condition()`` is true; return whether it became true."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        executor.spin_once(timeout_sec=0.01)
    return condition()


def human_drive(duration=5.0, driver='smooth', seed=2):
    """Return (t, curvature, lateral_error, wheel_angle) of a noise-free human drive."""
    run, _ = remnant_drive(driver, 0.0, 0.0, 'curvy-road', duration=duration, seed=seed)
    return np.column_stack([run.t, run.curvature, run.lateral_error, run.wheel_angle])


class Harness:
    """A controller node plus a peer node publishing its inputs and recording its outputs."""

    def __init__(self, ctx, **parameters):
        self.node = ControllerNode(context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in parameters.items()])
        self.peer = Node('peer', context=ctx)
        self.pubs = {signal: self.peer.create_publisher(ScalarStamped, topic, SIGNAL_QOS)
                     for signal, topic in SIGNAL_TOPICS.items()}
        self.profile_pub = self.peer.create_publisher(DriverProfile, PROFILE_TOPIC, PROFILE_QOS)
        self.assist = []
        self.peer.create_subscription(
            ScalarStamped, ASSIST_TOPIC, lambda m: self.assist.append(
                (m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.value)), SIGNAL_QOS)
        self.diagnostics = []
        self.peer.create_subscription(DiagnosticArray, '/diagnostics',
                                      self.diagnostics.append, DIAGNOSTICS_QOS)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(self.peer)
        assert spin_until(self.executor, self.matched, 10.0), 'discovery timed out'

    def matched(self):
        return all(p.get_subscription_count() > 0 for p in self.pubs.values()) and \
            self.node._assist_pub.get_subscription_count() > 0 and \
            self.profile_pub.get_subscription_count() > 0

    def publish(self, signal, t, value):
        msg = ScalarStamped()
        ns = int(round(t * 1e9))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        msg.value = float(value)
        self.pubs[signal].publish(msg)

    def feed(self, rows, order=('wheel_angle', 'curvature', 'lateral_error')):
        """Publish the rows (t, curvature, lateral_error, wheel_angle), signals in ``order``."""
        column = {'curvature': 1, 'lateral_error': 2, 'wheel_angle': 3}
        for start in range(0, len(rows), 20):
            for row in rows[start:start + 20]:
                for signal in order:
                    self.publish(signal, row[0], row[column[signal]])
            self.executor.spin_once(timeout_sec=0.0)
            for _ in range(3):
                self.executor.spin_once(timeout_sec=0.001)

    def wait_assist(self, count, timeout=10.0):
        return spin_until(self.executor, lambda: len(self.assist) >= count, timeout)

    def last_diagnostic(self):
        return {kv.key: kv.value for kv in self.diagnostics[-1].status[0].values}, \
            self.diagnostics[-1].status[0]

    def close(self):
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.peer.destroy_node()


def estimate_message(driver, stamp_s):
    spec = get_driver(driver)
    msg = DriverProfile()
    msg.header.stamp.sec, nanosec = divmod(int(round(stamp_s * 1e9)), 1_000_000_000)
    msg.header.stamp.nanosec = nanosec
    msg.source = DriverProfile.SOURCE_ESTIMATE
    msg.model = spec.model
    msg.parameter_names = list(spec.values)
    msg.values = [float(v) for v in spec.values.values()]
    return msg


def test_bad_start_up_parameters_are_refused_with_the_reason(context):
    cases = {'mode': ('steer-by-wire', 'unknown mode'),
             'profile': ('table-2-2', 'does not keep the lane'),
             'max_torque': (-1.0, 'max_torque')}
    for name, (value, words) in cases.items():
        with pytest.raises(ControllerConfigError, match=words):
            ControllerNode(context=context, parameter_overrides=[Parameter(name, value=value)])
    with pytest.raises(ControllerConfigError, match='no-such-file.json'):
        ControllerNode(context=context, parameter_overrides=[
            Parameter('profile', value='no-such-file.json')])


def test_run_time_parameters_are_validated_and_applied(context):
    node = ControllerNode(context=context, parameter_overrides=[
        Parameter('profile', value='relaxed')])
    try:
        assert not node.set_parameters([Parameter('mode', value='fly')])[0].successful
        assert not node.set_parameters([Parameter('authority', value=1.5)])[0].successful
        refused = node.set_parameters([Parameter('profile', value='table-2-2')])[0]
        assert not refused.successful and 'does not keep the lane' in refused.reason
        assert node._core.profile.source == 'relaxed'           # the good one kept
        assert node.set_parameters([Parameter('authority', value=1)])[0].successful  # int ok
        assert node._core.settings.authority == 1.0
        assert node.set_parameters([Parameter('mode', value='automated')])[0].successful
        assert node._core.settings.mode == 'automated'
        assert not node.set_parameters([Parameter('speed', value=30.0)])[0].successful
    finally:
        node.destroy_node()


def test_an_authority_the_shared_loop_cannot_take_is_refused(context):
    # stiff plus 0.9 x a copy of its torque oscillates, plus 0.5 x is lightly damped
    node = ControllerNode(context=context, parameter_overrides=[
        Parameter('profile', value='stiff'), Parameter('mode', value='automated')])
    try:
        refused = node.set_parameters_atomically([Parameter('mode', value='shared'),
                                                  Parameter('authority', value=0.9)])
        assert not refused.successful and 'settings refused' in refused.reason
        assert 'acceptable up to authority' in refused.reason
        assert node._core.settings.mode == 'automated'              # nothing changed
        assert node.get_parameter('authority').value == 0.5
        damped = node.set_parameters([Parameter('mode', value='shared')])[0]
        assert not damped.successful and 'lightly damped' in damped.reason
        assert node.set_parameters_atomically([Parameter('mode', value='shared'),
                                               Parameter('authority', value=0.3)]).successful
        # a profile that can take it, with the authority, in one call
        both = node.set_parameters_atomically([Parameter('profile', value='relaxed'),
                                               Parameter('authority', value=0.9)])
        assert both.successful, both.reason
        assert node._core.settings.authority == 0.9
        assert node._core.profile.source == 'relaxed'
        back = node.set_parameters([Parameter('profile', value='stiff')])[0]
        assert not back.successful and 'profile refused' in back.reason
        # the damping requirement is a parameter: without it only stability is required
        assert node.set_parameters_atomically([
            Parameter('profile', value='stiff'), Parameter('authority', value=0.5),
            Parameter('min_damping', value=0.0)]).successful
        assert node._core.settings.min_damping == 0.0
    finally:
        node.destroy_node()
    with pytest.raises(ControllerConfigError, match='acceptable up to authority'):
        ControllerNode(context=context, parameter_overrides=[
            Parameter('profile', value='stiff'), Parameter('authority', value=0.9)])


def test_the_node_steers_like_the_core_on_the_same_samples(context):
    rows = human_drive(duration=3.0)
    # a long input timeout: a slow spin of this test must not count as an input silence
    harness = Harness(context, profile='smooth', mode='automated', input_timeout_s=5.0)
    try:
        harness.feed(rows)
        assert harness.wait_assist(len(rows)), len(harness.assist)
        core = HumanLikeController(ControllerSettings(mode='automated'),
                                   profile_from_text('smooth'))
        expected = [o.assist_torque for o in core.run(*rows.T)]
        stamps = [t for t, _ in harness.assist[:len(rows)]]
        np.testing.assert_allclose(stamps, rows[:, 0], atol=1e-9)
        np.testing.assert_allclose([v for _, v in harness.assist[:len(rows)]], expected,
                                   rtol=1e-9, atol=1e-12)
        assert np.max(np.abs(expected)) > 0.1                 # it did steer
        counters = harness.node.counters()
        assert counters['late'] == 0 and counters['dropped_pending'] == 0
    finally:
        harness.close()


def test_a_profile_from_the_topic_steers_and_a_bad_one_is_refused(context):
    rows = human_drive(duration=4.0)
    harness = Harness(context, mode='shared', diagnostics_period_s=0.1)
    try:
        harness.feed(rows[:100])
        assert harness.wait_assist(100)
        assert all(v == 0.0 for _, v in harness.assist)      # no profile yet: no assist
        assert spin_until(harness.executor, lambda: harness.diagnostics, 5.0)
        _, status = harness.last_diagnostic()
        assert status.level == status.WARN and 'no profile' in status.message
        # the simulator's ground truth is not an estimate: ignored
        truth = estimate_message('smooth', 0.5)
        truth.source = DriverProfile.SOURCE_GROUND_TRUTH
        harness.profile_pub.publish(truth)
        harness.profile_pub.publish(estimate_message('smooth', 1.0))
        assert spin_until(harness.executor, lambda: harness.node._core.profile is not None, 5.0)
        assert harness.node.counters()['profiles_received'] == 2
        # an unstable estimate is refused; the good one keeps steering
        harness.profile_pub.publish(estimate_message('table-2-2', 1.5))
        assert spin_until(harness.executor,
                          lambda: harness.node.counters()['profiles_refused'] == 1, 5.0)
        harness.feed(rows[100:])
        assert harness.wait_assist(len(rows))
        assert np.max(np.abs([v for t, v in harness.assist if t > 2.5])) > 0.05
        harness.diagnostics.clear()
        assert spin_until(harness.executor, lambda: harness.diagnostics, 5.0)
        values, status = harness.last_diagnostic()
        assert status.level == status.OK and 'refused' in status.message
        assert 'does not keep the lane' in values['last_refusal']
        assert values['mode'] == 'shared' and values['profile'] == 'driver_profile'
        assert values['shared_authority_limit'] == '0.9'      # smooth: 1 if not for damping
    finally:
        harness.close()


def accumulated_message(driver, stamp_s, since_s, windows, change=False):
    """Return an estimate as the estimator publishes it by default: the accumulated profile."""
    msg = estimate_message(driver, stamp_s)
    msg.kind = DriverProfile.KIND_ACCUMULATED
    msg.accumulated_s = float(since_s)
    msg.accumulated_windows = int(windows)
    msg.driver_change = bool(change)
    return msg


def test_shared_control_starts_with_a_late_first_accumulated_profile_and_blends_the_next(
        context):
    # The estimator's default (accumulate): nothing on driver_profile until a window is
    # pooled -- after refused windows, or a detected change, that can be long after the
    # drive began.  Until then the human steers alone; the first accumulated profile
    # steers at once (no previous profile to blend from); a new driver's first pool
    # (driver_change) is blended in over blend_s like any profile.
    rows = human_drive(duration=5.0)
    harness = Harness(context, mode='shared', blend_s=1.0)
    try:
        harness.feed(rows[:200])
        assert harness.wait_assist(200)
        assert all(v == 0.0 for _, v in harness.assist)      # the pool is empty: no assist
        harness.profile_pub.publish(accumulated_message('smooth', 1.99, 60.0, 2))
        assert spin_until(harness.executor, lambda: harness.node._core.profile is not None, 5.0)
        harness.feed(rows[200:300])
        assert harness.wait_assist(300)
        assert not harness.node._last_output.blending       # the first: at once
        assert np.max(np.abs([v for t, v in harness.assist[200:300]])) > 0.01
        harness.profile_pub.publish(accumulated_message('relaxed', 2.99, 30.0, 1, change=True))
        assert spin_until(harness.executor,
                          lambda: harness.node.counters()['profiles_accepted'] == 2, 5.0)
        harness.feed(rows[300:350])
        assert harness.wait_assist(350)
        assert harness.node._last_output.blending           # half a second into 1 s
        harness.feed(rows[350:])
        assert harness.wait_assist(len(rows))
        assert not harness.node._last_output.blending
        counters = harness.node.counters()
        assert counters['profiles_received'] == 2 and counters['profiles_refused'] == 0
        assert np.max(np.abs([v for t, v in harness.assist if t > 4.0])) > 0.01
    finally:
        harness.close()


def test_a_refused_estimate_unsuited_to_the_kept_profile_fades_the_assist(context):
    rows = human_drive(duration=6.0, driver='stiff')   # the road bends from 2 s on
    harness = Harness(context, mode='shared', authority=0.6, fade_s=0.2,
                      diagnostics_period_s=0.1)
    try:
        harness.profile_pub.publish(estimate_message('smooth', 0.0))
        assert spin_until(harness.executor, lambda: harness.node._core.profile is not None, 5.0)
        harness.feed(rows[:350])
        assert harness.wait_assist(350)
        assert np.max(np.abs([v for t, v in harness.assist if t > 2.5])) > 0.05
        # the estimator now says stiff: refused at 0.6, and smooth's assist does not suit it
        harness.profile_pub.publish(estimate_message('stiff', 3.5))
        assert spin_until(harness.executor,
                          lambda: harness.node.counters()['mismatch_fades'] == 1, 5.0)
        harness.feed(rows[350:])
        assert harness.wait_assist(len(rows))
        assert all(v == 0.0 for t, v in harness.assist if t > 4.0)
        harness.diagnostics.clear()
        assert spin_until(harness.executor, lambda: harness.diagnostics, 5.0)
        values, status = harness.last_diagnostic()
        assert status.level == status.WARN and 'assist faded: the driver now estimated' \
            in status.message
        assert 'acceptable up to authority 0.5' in values['mismatch']
        assert values['mismatch_fades'] == '1' and values['profiles_refused'] == '1'
    finally:
        harness.close()


def test_the_assist_fades_to_zero_when_the_inputs_stop(context):
    rows = human_drive(duration=4.0)
    harness = Harness(context, profile='smooth', mode='automated', input_timeout_s=0.05,
                      fade_s=0.2)
    try:
        harness.feed(rows)
        assert harness.wait_assist(len(rows))
        last = harness.assist[len(rows) - 1][1]
        assert abs(last) > 1e-3
        # silent inputs: the idle timer fades the assist (stamped like the last sample)
        assert spin_until(harness.executor, lambda: abs(harness.assist[-1][1]) < 1e-9, 10.0)
        fading = [v for _, v in harness.assist[len(rows):]]
        assert len(fading) >= 2 and all(abs(b) <= abs(a) + 1e-12
                                        for a, b in zip(fading, fading[1:]))
        assert harness.node.counters()['idle_steps'] >= len(fading) - 1
    finally:
        harness.close()


def test_late_and_non_finite_samples_are_counted_not_fatal(context):
    rows = human_drive(duration=1.0)
    harness = Harness(context, profile='smooth', mode='automated')
    try:
        harness.feed(rows[:50])
        assert harness.wait_assist(50)
        harness.feed(rows[10:20])                          # older than the last stepped one
        bad = rows[50:51].copy()
        bad[0, 2] = math.nan
        harness.feed(bad)
        harness.feed(rows[51:])
        assert harness.wait_assist(len(rows))
        counters = harness.node.counters()
        assert counters['late'] == 30 and counters['nonfinite'] == 1
        assert all(math.isfinite(v) for _, v in harness.assist)
    finally:
        harness.close()
