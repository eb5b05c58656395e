"""
Cross-package tests of steer_msgs: definitions, rclpy round trip, rosbags.

Needs `make build` (which `make test` runs first): steer_msgs is then
importable from the venv without sourcing anything.
"""

import math
import os
import time
from pathlib import Path

from steer_common import domains
import pytest
import rclpy
from builtin_interfaces.msg import Time
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
from steer_msgs.msg import DriverProfile, EstimatorStatus, ScalarStamped

MSG_DIR = Path(__file__).resolve().parents[1] / 'src' / 'steer_msgs' / 'msg'
MSG_NAMES = ('ScalarStamped', 'DriverProfile', 'EstimatorStatus')
NAN = float('nan')


@pytest.fixture
def context():
    """Yield a private, initialised rclpy context on a free domain id."""
    # discovery only on this host (the Makefile sets this too)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with domains.domain_id() as domain_id:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain_id)
        try:
            yield ctx
        finally:
            ctx.try_shutdown()


def make_profile():
    """Build a DriverProfile with every field set to a non-default value."""
    msg = DriverProfile()
    msg.header.stamp = Time(sec=52, nanosec=500_000_000)
    msg.header.frame_id = 'driver'
    msg.source = DriverProfile.SOURCE_ESTIMATE
    msg.model = DriverProfile.MODEL_SIMPLIFIED
    msg.parameter_names = ['k_p', 'tau_d', 'omega_nm']
    msg.values = [1.25, 0.2, 12.0]
    msg.standard_errors = [0.05, NAN, 0.7]
    msg.unidentifiable = [False, True, False]
    msg.combination_names = ['k_p*tau_d']
    msg.combination_values = [0.25]
    msg.combination_standard_errors = [0.01]
    msg.vaf_torque = 93.5
    msg.vaf_wheel_angle = 88.25
    msg.window_start = Time(sec=22, nanosec=500_000_000)
    msg.window_end = Time(sec=52, nanosec=500_000_000)
    msg.sample_count = 3000
    msg.excitation_ok = True
    msg.fit_wall_time = 0.75
    msg.fit_kind = DriverProfile.FIT_WARM_START
    msg.identified_output = DriverProfile.OUTPUT_BOTH
    msg.method = DriverProfile.METHOD_CLOSED_LOOP
    msg.vaf_closed_loop_torque = 61.5
    msg.vaf_closed_loop_wheel_angle = 90.25
    msg.vaf_closed_loop_lateral_error = NAN
    msg.std_inflation = 1.125
    msg.kind = DriverProfile.KIND_ACCUMULATED
    msg.accumulated_s = 149.99
    msg.accumulated_windows = 5
    msg.stint_start = Time(sec=2, nanosec=750_000_000)
    msg.change_statistic = 3.25
    msg.change_threshold = 22.4577
    msg.change_dof = 6
    msg.driver_change = True
    return msg


def make_scalar():
    """Build a ScalarStamped sample."""
    msg = ScalarStamped()
    msg.header.stamp = Time(sec=3, nanosec=250)
    msg.value = -1.5
    return msg


def assert_profile_equal(got, want):
    """Compare two DriverProfile-like objects field by field (NaN == NaN)."""
    assert got.header.stamp.sec == want.header.stamp.sec
    assert got.header.stamp.nanosec == want.header.stamp.nanosec
    assert got.header.frame_id == want.header.frame_id
    for name in ('source', 'model', 'fit_kind', 'identified_output',
                 'sample_count', 'excitation_ok', 'vaf_torque',
                 'vaf_wheel_angle', 'fit_wall_time', 'method', 'vaf_closed_loop_torque',
                 'vaf_closed_loop_wheel_angle', 'std_inflation', 'kind', 'accumulated_s',
                 'accumulated_windows', 'change_statistic', 'change_threshold', 'change_dof',
                 'driver_change'):
        assert getattr(got, name) == getattr(want, name), name
    assert math.isnan(got.vaf_closed_loop_lateral_error) == math.isnan(
        want.vaf_closed_loop_lateral_error)
    for name in ('parameter_names', 'unidentifiable', 'combination_names'):
        assert list(getattr(got, name)) == list(getattr(want, name)), name
    for name in ('values', 'standard_errors', 'combination_values',
                 'combination_standard_errors'):
        got_values = list(getattr(got, name))
        want_values = list(getattr(want, name))
        assert len(got_values) == len(want_values), name
        for g, w in zip(got_values, want_values):
            assert (math.isnan(g) and math.isnan(w)) or g == w, name
    for name in ('window_start', 'window_end', 'stint_start'):
        assert getattr(got, name).sec == getattr(want, name).sec
        assert getattr(got, name).nanosec == getattr(want, name).nanosec


def test_constants():
    """The string constants documented in the .msg files exist."""
    assert DriverProfile.SOURCE_ESTIMATE == 'estimate'
    assert DriverProfile.SOURCE_GROUND_TRUTH == 'ground_truth'
    assert DriverProfile.FIT_GLOBAL == 'global'
    assert DriverProfile.FIT_WARM_START == 'warm_start'
    assert DriverProfile.FIT_NONE == 'none'
    assert (DriverProfile.MODEL_FULL, DriverProfile.MODEL_SIMPLIFIED) == (
        'full', 'simplified')
    assert (DriverProfile.KIND_WINDOW, DriverProfile.KIND_ACCUMULATED) == (
        'window', 'accumulated')
    assert (DriverProfile.OUTPUT_TORQUE, DriverProfile.OUTPUT_WHEEL_ANGLE,
            DriverProfile.OUTPUT_BOTH) == ('torque', 'wheel_angle', 'both')
    assert [EstimatorStatus.STATE_WAITING, EstimatorStatus.STATE_BUFFERING,
            EstimatorStatus.STATE_FITTING, EstimatorStatus.STATE_PUBLISHED,
            EstimatorStatus.STATE_REJECTED] == [
        'waiting', 'buffering', 'fitting', 'published', 'rejected']


def exchange(ctx, msg_type, topic, outgoing, timeout=10.0):
    """Publish outgoing on topic until it comes back, return what arrived."""
    node = rclpy.create_node('steer_msgs_test', context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    received = []
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    try:
        node.create_subscription(msg_type, topic, received.append, qos)
        publisher = node.create_publisher(msg_type, topic, qos)
        deadline = time.monotonic() + timeout
        next_publish = 0.0
        while not received and time.monotonic() < deadline:
            # re-publish until discovery has matched the two endpoints
            if time.monotonic() >= next_publish:
                publisher.publish(outgoing)
                next_publish = time.monotonic() + 0.1
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
    assert received, f'nothing received on {topic} within {timeout} s'
    return received[0]


def test_driver_profile_roundtrip(context):
    """A DriverProfile published in-process arrives with every field intact."""
    sent = make_profile()
    got = exchange(context, DriverProfile, '/steer_test/driver_profile', sent)
    assert isinstance(got, DriverProfile)
    assert_profile_equal(got, sent)


def test_scalar_stamped_roundtrip(context):
    """A ScalarStamped published in-process arrives intact."""
    sent = make_scalar()
    got = exchange(context, ScalarStamped, '/steer_test/scalar', sent)
    assert (got.header.stamp.sec, got.header.stamp.nanosec) == (3, 250)
    assert got.value == -1.5


def rosbags_store():
    """Return a Jazzy typestore with the steer_msgs types registered."""
    types = {}
    for name in MSG_NAMES:
        text = (MSG_DIR / f'{name}.msg').read_text()
        types.update(get_types_from_msg(text, f'steer_msgs/msg/{name}'))
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(types)
    return store


def test_msg_files_parse_with_rosbags():
    """The .msg files parse with rosbags and give the expected fields."""
    store = rosbags_store()
    for name in MSG_NAMES:
        assert f'steer_msgs/msg/{name}' in store.fielddefs
    fields = [f[0] for f in store.fielddefs['steer_msgs/msg/DriverProfile'][1]]
    assert fields == [
        'header', 'source', 'model', 'parameter_names', 'values',
        'standard_errors', 'unidentifiable', 'combination_names',
        'combination_values', 'combination_standard_errors', 'vaf_torque',
        'vaf_wheel_angle', 'window_start', 'window_end', 'sample_count',
        'excitation_ok', 'fit_wall_time', 'fit_kind', 'identified_output', 'method',
        'vaf_closed_loop_torque', 'vaf_closed_loop_wheel_angle',
        'vaf_closed_loop_lateral_error', 'std_inflation', 'vehicle', 'reference_speed',
        'speed_min', 'speed_max', 'determined', 'sensors', 'excluded_samples', 'kind',
        'accumulated_s', 'accumulated_windows', 'stint_start', 'change_statistic',
        'change_threshold', 'change_dof', 'driver_change']
    consts = dict(
        (c[0], c[2]) for c in store.fielddefs['steer_msgs/msg/DriverProfile'][0])
    assert consts['SOURCE_GROUND_TRUTH'] == 'ground_truth'
    assert consts['FIT_NONE'] == 'none'
    assert consts['KIND_ACCUMULATED'] == 'accumulated'


def test_rclpy_cdr_readable_by_rosbags():
    """Bytes serialised by rclpy (as a bag would hold them) decode in rosbags."""
    store = rosbags_store()
    sent = make_profile()
    data = serialize_message(sent)
    got = store.deserialize_cdr(data, 'steer_msgs/msg/DriverProfile')
    assert_profile_equal(got, sent)
    scalar = store.deserialize_cdr(
        serialize_message(make_scalar()), 'steer_msgs/msg/ScalarStamped')
    assert scalar.value == -1.5 and scalar.header.stamp.nanosec == 250


def test_accumulation_fields_roundtrip_through_rclpy_and_rosbags():
    """kind, accumulated_s, stint_start, the change test and driver_change survive both ways.

    A window profile (not tested: NaN statistic and threshold, 0 dof) and an
    accumulated one (tested, a change flagged) serialised by rclpy decode the
    same with rclpy and with rosbags (the bags' reader).
    """
    from rclpy.serialization import deserialize_message
    store = rosbags_store()
    window = make_profile()
    window.kind = DriverProfile.KIND_WINDOW
    window.accumulated_s = 30.0
    window.accumulated_windows = 1
    window.stint_start = window.window_start
    window.change_statistic = NAN
    window.change_threshold = NAN
    window.change_dof = 0
    window.driver_change = False
    for sent in (window, make_profile()):
        data = serialize_message(sent)
        for got in (deserialize_message(data, DriverProfile),
                    store.deserialize_cdr(data, 'steer_msgs/msg/DriverProfile')):
            assert got.kind == sent.kind and got.driver_change == sent.driver_change
            assert got.accumulated_s == sent.accumulated_s
            assert got.accumulated_windows == sent.accumulated_windows
            assert (got.stint_start.sec, got.stint_start.nanosec) == (
                sent.stint_start.sec, sent.stint_start.nanosec)
            assert got.change_dof == sent.change_dof
            for name in ('change_statistic', 'change_threshold'):
                g, w = getattr(got, name), getattr(sent, name)
                assert (math.isnan(g) and math.isnan(w)) or g == w, name
    # a profile that sets none of them: the defaults a publisher that predates them sends
    plain = deserialize_message(serialize_message(DriverProfile()), DriverProfile)
    assert (plain.kind, plain.accumulated_s, plain.driver_change) == ('', 0.0, False)
