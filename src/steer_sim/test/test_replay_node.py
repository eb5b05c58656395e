# In-process tests of the replay node: private rclpy Context, free domain id.
import gc
import os
import shutil
import time
from pathlib import Path

from steer_common import domains
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_types_from_msg
from rosgraph_msgs.msg import Clock
from steer_model.io import SignalTable
from steer_model.profiles import get_driver
from steer_msgs.msg import DriverProfile, ScalarStamped
from steer_common import bags
from steer_common.bags import BagReader, DEFAULT_START_TIME_NS, write_bag
from steer_common.qos import DIAGNOSTICS_QOS, PROFILE_QOS, SIGNAL_QOS
from steer_sim.replay_node import main, publish_name, publisher_qos, qos_from_dict, \
    ReplayError, ReplayNode

from diagnostic_msgs.msg import DiagnosticArray  # noqa: I100 (ROS message package)

#: Timing-sensitive (replays in real time: a starved process loses best-effort samples): ``make
#: test`` runs the tests marked ``serial`` alone, after the others (pytest.ini).
pytestmark = pytest.mark.serial

REPO = Path(__file__).resolve().parents[3]
STEP1_BAG = REPO / 'bags' / 'thesis_step1_table-2-2'
DEMO_BAG = REPO / 'bags' / 'demo_drive_switch'
SIGNAL_TOPICS = ('/road/curvature', '/vehicle/lateral_error', '/steering/torque',
                 '/steering/wheel_angle')
TRUTH_TOPIC = '/driver_profile/ground_truth'
# best effort like CLOCK_QOS (compatible with it), but deep, so that the test sees every tick
CLOCK_RECORD_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
TYPES = {
    bags.SCALAR_TYPE: (ScalarStamped, SIGNAL_QOS),
    bags.PROFILE_TYPE: (DriverProfile, PROFILE_QOS),
}


# ---------------------------------------------------------------------------- fixtures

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


def random_table(t, seed=0, outputs=True):
    rng = np.random.default_rng(seed)
    values = rng.standard_normal((4, len(t))) * np.array([[1e-3], [0.5], [2.0], [0.05]])
    if not outputs:
        return SignalTable(np.asarray(t), values[0], values[1])
    return SignalTable(np.asarray(t), *values)


@pytest.fixture(scope='module')
def short_bag(tmp_path_factory):
    """2 s at 100 Hz on the four signal topics, ground truth at 0 s and a switch at 1 s."""
    path = tmp_path_factory.mktemp('replay') / 'short'
    write_bag(path, random_table(np.arange(200) * 0.01),
              ground_truth=[(0.0, get_driver('smooth')), (1.0, get_driver('tight'))])
    return path


@pytest.fixture(scope='module')
def irregular_bag(tmp_path_factory):
    """Two signal topics at irregular intervals (10 ... 150 ms), 1.5 s."""
    rng = np.random.default_rng(3)
    steps = rng.uniform(0.01, 0.15, 40)
    t = np.concatenate([[0.0], np.cumsum(steps)])
    t = t[t <= 1.5]
    path = tmp_path_factory.mktemp('replay') / 'irregular'
    write_bag(path, random_table(t, seed=1, outputs=False))
    return path


@pytest.fixture(scope='module')
def tiny_bag(tmp_path_factory):
    """0.3 s at 100 Hz on two topics (for loops)."""
    path = tmp_path_factory.mktemp('replay') / 'tiny'
    write_bag(path, random_table(np.arange(30) * 0.01, seed=2, outputs=False))
    return path


def bag_messages(path, start_ns=None, topics=None):
    """Topic -> list of (log time, raw bytes) of a bag, read with BagReader."""
    result = {}
    with BagReader(path) as bag:
        for m in bag.messages(topics, decode=False, start_ns=start_ns):
            result.setdefault(m.topic, []).append((m.log_time_ns, m.rawdata))
    return result


class Recorder:
    """A node recording raw messages (bytes, receive time) of bag topics, /clock, diagnostics."""

    def __init__(self, ctx, topics, clock=False):
        self.node = Node('recorder', context=ctx)
        self.received = {topic: [] for topic in topics}
        for topic, msgtype in topics.items():
            msg_class, qos = TYPES[msgtype]
            self.node.create_subscription(
                msg_class, publish_name(topic),
                lambda data, topic=topic: self.received[topic].append((time.monotonic(), data)),
                qos, raw=True)
        self.clock = []
        if clock:
            self.node.create_subscription(
                Clock, '/clock',
                lambda m: self.clock.append(m.clock.sec * 10 ** 9 + m.clock.nanosec),
                CLOCK_RECORD_QOS)
        self.diagnostics = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append,
                                      DIAGNOSTICS_QOS)

    def count(self, topic):
        return len(self.received[topic])

    def data(self, topic):
        return [data for _, data in self.received[topic]]

    def last_values(self):
        """Key values of the last diagnostics status received."""
        return {kv.key: kv.value for kv in self.diagnostics[-1].status[0].values}


def topic_types(path, topics=None):
    with BagReader(path) as bag:
        return {name: t.msgtype for name, t in bag.info.topics.items()
                if topics is None or name in topics}


def make_replay(ctx, bag, **parameters):
    overrides = [Parameter('bag', value=str(bag))] + [
        Parameter(name, value=value) for name, value in parameters.items()]
    return ReplayNode(context=ctx, parameter_overrides=overrides)


def spin_until(executor, condition, timeout):
    """Spin until ``condition()`` is true; return whether it became true."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        executor.spin_once(timeout_sec=0.01)
    return condition()


def play(ctx, bag, record=None, clock=False, settle=0.3, timeout=20.0, **parameters):
    """Replay ``bag`` into a Recorder (wait_for_subscribers=1) until finished; return both."""
    parameters.setdefault('wait_for_subscribers', 1)
    replay = make_replay(ctx, bag, clock=clock, **parameters)
    recorder = Recorder(ctx, topic_types(bag, record), clock=clock)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(recorder.node)
    executor.add_node(replay)
    try:
        assert spin_until(executor, replay.finished.is_set, timeout)
        spin_until(executor, lambda: False, settle)    # let the last messages arrive
    finally:
        executor.shutdown()
        replay.destroy_node()
        recorder.node.destroy_node()
    return replay, recorder


# ---------------------------------------------------------------------------- content

def test_every_message_arrives_with_the_recorded_bytes_stamps_and_values(context, short_bag):
    replay = make_replay(context, short_bag, rate=4.0, wait_for_subscribers=1)
    recorder = None
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(replay)
    try:
        # nothing is played before a subscriber is matched on each signal topic
        spin_until(executor, lambda: False, 0.3)
        assert sum(replay.published_counts().values()) == 0
        recorder = Recorder(context, topic_types(short_bag))
        executor.add_node(recorder.node)
        assert spin_until(executor, replay.finished.is_set, 10.0)
        assert spin_until(executor, lambda: any(
            {kv.key: kv.value for kv in d.status[0].values}['state'] == 'finished'
            for d in recorder.diagnostics), 3.0)
        spin_until(executor, lambda: False, 0.2)
    finally:
        executor.shutdown()
        replay.destroy_node()
        if recorder is not None:
            recorder.node.destroy_node()
    assert replay.error is None
    want = bag_messages(short_bag)
    assert set(want) == set(SIGNAL_TOPICS) | {TRUTH_TOPIC}
    for topic, messages in want.items():
        # the recorded CDR bytes, every message, in order
        assert recorder.data(topic) == [raw for _, raw in messages], topic
        assert replay.published_counts()[topic] == len(messages)
    # ... i.e. the stamps and values of read_bag
    table, meta = bags.read_bag(short_bag)
    for name, topic in zip(bags.SIGNAL_NAMES, SIGNAL_TOPICS):
        msgs = [deserialize_message(d, ScalarStamped) for d in recorder.data(topic)]
        stamps = [m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for m in msgs]
        assert stamps == [meta.time_origin_ns + round(t * 1e9) for t in table.t]
        assert [m.value for m in msgs] == list(getattr(table, name))
    truth = [deserialize_message(d, DriverProfile) for d in recorder.data(TRUTH_TOPIC)]
    assert [p.model for p in truth] == ['full', 'full']
    assert list(truth[1].values) == list(get_driver('tight').values.values())
    assert truth[1].header.stamp.sec * 10 ** 9 + truth[1].header.stamp.nanosec == \
        DEFAULT_START_TIME_NS + 1_000_000_000
    # diagnostics: progress, counts per topic
    done = [d for d in recorder.diagnostics
            if {kv.key: kv.value for kv in d.status[0].values}['state'] == 'finished']
    values = {kv.key: kv.value for kv in done[-1].status[0].values}
    assert values['progress_percent'] == '100.0' and values['messages_published'] == '802'
    assert values['published /road/curvature'] == '200'
    assert values['published /driver_profile/ground_truth'] == '2'
    assert values['loops_done'] == '0' and float(values['bag_duration_s']) == 1.99


def test_shipped_bag_with_start_offset_and_recorded_qos(context):
    # the last 5 s of the thesis step-1 bag at rate 5: the ground truth (at 0 s) is skipped
    replay, recorder = play(context, STEP1_BAG, rate=5.0, start_offset=45.0)
    with BagReader(STEP1_BAG) as bag:
        start = bag.info.start_time_ns
    want = bag_messages(STEP1_BAG, start_ns=start + 45_000_000_000)
    assert TRUTH_TOPIC not in want and recorder.count(TRUTH_TOPIC) == 0
    for topic in SIGNAL_TOPICS:
        assert len(want[topic]) == 500
        assert recorder.data(topic) == [raw for _, raw in want[topic]], topic
        first = deserialize_message(recorder.data(topic)[0], ScalarStamped)
        assert first.header.stamp.sec * 10 ** 9 + first.header.stamp.nanosec == \
            start + 45_000_000_000
    # the QoS offered in the recording
    pubs = replay.publishers_by_topic
    signal = pubs['/steering/torque'].qos_profile
    assert signal.reliability == ReliabilityPolicy.BEST_EFFORT and signal.depth == 1000
    assert signal.durability == DurabilityPolicy.VOLATILE
    truth = pubs[TRUTH_TOPIC].qos_profile
    assert truth.reliability == ReliabilityPolicy.RELIABLE and truth.depth == 10
    assert truth.durability == DurabilityPolicy.TRANSIENT_LOCAL


def test_topic_subset(context, short_bag):
    replay, recorder = play(context, short_bag, record=['/steering/torque', TRUTH_TOPIC],
                            rate=8.0, topics=['/steering/torque', 'driver_profile/ground_truth'])
    assert set(replay.topic_names) == {'/steering/torque', TRUTH_TOPIC}
    want = bag_messages(short_bag)
    assert recorder.data('/steering/torque') == [raw for _, raw in want['/steering/torque']]
    assert recorder.count(TRUTH_TOPIC) == 2


def test_names_are_relative_so_namespaces_and_remapping_work(context, short_bag):
    replay = ReplayNode(context=context, namespace='/car1',
                        cli_args=['--ros-args', '-r', 'steering/torque:=/other/torque'],
                        parameter_overrides=[Parameter('bag', value=str(short_bag)),
                                             Parameter('wait_for_subscribers', value=1)])
    try:
        names = replay.topic_names
    finally:
        replay.destroy_node()
    assert names['/road/curvature'] == '/car1/road/curvature'
    assert names[TRUTH_TOPIC] == '/car1/driver_profile/ground_truth'
    assert names['/steering/torque'] == '/other/torque'
    assert publish_name('/clock') == '/clock' and publish_name('/tf') == '/tf'


# ---------------------------------------------------------------------------- timing

@pytest.fixture
def frozen_gc():
    """Exclude the objects alive now from garbage collection, as main() does.

    A full collection of the test process (scipy, numba, ...) pauses every
    thread for tens of milliseconds, which would show as playback lag.
    """
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


@pytest.mark.parametrize('rate', [1.0, 2.0])
def test_timing_follows_the_recorded_intervals(context, irregular_bag, frozen_gc, rate):
    replay, recorder = play(context, irregular_bag, rate=rate)
    want = bag_messages(irregular_bag)['/road/curvature']
    got = recorder.received['/road/curvature']
    assert [d for _, d in got] == [raw for _, raw in want]
    recorded = np.diff([log for log, _ in want]) / 1e9
    arrived = np.diff([w for w, _ in got])
    # the whole run takes the bag's duration / rate ...
    ratio = arrived.sum() / recorded.sum()
    assert ratio == pytest.approx(1.0 / rate, rel=0.03)
    # ... and each interval follows the recorded one (10 ... 150 ms at rate 1)
    errors = arrived - recorded / rate
    assert np.median(np.abs(errors)) < 0.004
    assert np.max(np.abs(errors)) < 0.030
    assert replay.lag_stats[1] < 0.030


def test_loop_restarts_with_the_same_bytes_and_a_monotonic_clock(context, tiny_bag):
    replay = make_replay(context, tiny_bag, rate=2.0, loop=True, clock=True,
                         wait_for_subscribers=1)
    recorder = Recorder(context, topic_types(tiny_bag), clock=True)
    follower = Node('follower', context=context,
                    parameter_overrides=[Parameter('use_sim_time', value=True)])
    executor = SingleThreadedExecutor(context=context)
    for node in (replay, recorder.node, follower):
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: replay.loops_done >= 3
                          and recorder.count('/road/curvature') >= 90, 10.0)
        assert not replay.finished.is_set()
        # a use_sim_time node follows /clock into the later passes
        end_ns = DEFAULT_START_TIME_NS + 290_000_000
        assert spin_until(executor, lambda: follower.get_clock().now().nanoseconds > end_ns,
                          2.0)
    finally:
        executor.shutdown()
        replay.destroy_node()
        recorder.node.destroy_node()
        follower.destroy_node()
    assert replay.finished.is_set() and replay.error is None    # stopped by destroy_node
    want = [raw for _, raw in bag_messages(tiny_bag)['/road/curvature']]
    got = recorder.data('/road/curvature')
    assert len(got) >= 3 * len(want)
    # each pass republishes the recorded bytes (stamps repeat, as with ros2 bag play --loop)
    assert got[:3 * len(want)] == want * 3
    clock = recorder.clock
    assert clock[0] == DEFAULT_START_TIME_NS
    assert all(b > a for a, b in zip(clock, clock[1:]))
    # each pass starts a sample period (10 ms) after the last message of the previous one
    # (0 ... 290 ms, 300 ... 590 ms, 600 ... 890 ms of /clock)
    for k in (1, 2):
        assert DEFAULT_START_TIME_NS + k * 300_000_000 in clock
        assert DEFAULT_START_TIME_NS + k * 300_000_000 - 5_000_000 not in clock


def test_clock_runs_from_the_first_to_the_last_receive_time(context, irregular_bag):
    replay, recorder = play(context, irregular_bag, rate=3.0, clock=True)
    logs = [log for log, _ in bag_messages(irregular_bag)['/road/curvature']]
    clock = recorder.clock
    assert clock[0] == logs[0] and clock[-1] == logs[-1]
    assert all(b > a for a, b in zip(clock, clock[1:]))
    # before each message's receive time, and at ~100 Hz wall in between
    assert set(logs) <= set(clock)
    assert len(clock) > len(logs) + 0.5 * 100 * (logs[-1] - logs[0]) / 1e9 / 3.0


# ---------------------------------------------------------------------------- QoS

def test_qos_from_the_metadata_and_fallbacks():
    with BagReader(DEMO_BAG) as bag:
        info = bag.info
    qos, how = publisher_qos(bags.PROFILE_TYPE, info.topics[TRUTH_TOPIC].qos)
    assert how == 'recorded' and qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
    signal = info.topics['/road/curvature'].qos[0]
    assert qos_from_dict(signal).reliability == ReliabilityPolicy.BEST_EFFORT
    # no recorded profile, or offers that differ: the steer_common.qos profile of the type
    assert publisher_qos(bags.SCALAR_TYPE, ())[0] == SIGNAL_QOS
    reliable = dict(signal, reliability='reliable')
    qos, how = publisher_qos(bags.SCALAR_TYPE, (signal, reliable))
    assert qos == SIGNAL_QOS and 'different' in how
    qos, how = publisher_qos('std_msgs/msg/String', (dict(signal, durability='unknown'),))
    assert qos.reliability == ReliabilityPolicy.RELIABLE and qos.depth == 10
    assert 'unusable' in how


def test_a_recorded_depth_rmw_cannot_take_falls_back(tmp_path, capfd, monkeypatch):
    # found by bench/fuzz_inputs.py: "depth: 99999999999" in metadata.yaml was a TypeError
    # from create_publisher (rmw takes an int32 depth)
    signal = dict(bags.qos_to_dict(bags.SIGNAL_QOS), depth=99_999_999_999)
    qos, how = publisher_qos(bags.SCALAR_TYPE, (signal,))
    assert qos == SIGNAL_QOS and 'depth 99999999999 is larger than 2147483647' in how
    assert qos_from_dict(dict(signal, depth=2**31 - 1)).depth == 2**31 - 1
    # that metadata.yaml no longer matches the .mcap's channels: one clear error
    path = tmp_path / 'deep'
    write_bag(path, random_table(np.arange(20) * 0.01))
    meta = path / 'metadata.yaml'
    meta.write_text(meta.read_text().replace('depth: 1000', 'depth: 99999999999', 1))
    with domains.domain_id() as domain_id:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
        code = main(['replay', str(path), '--ros-args', '--log-level', 'warn'])
    captured = capfd.readouterr()
    errors = [line for line in (captured.err + captured.out).splitlines() if 'ERROR' in line]
    assert code == 2 and len(errors) == 1 and 'Traceback' not in captured.err
    assert 'cannot play' in errors[0] and 'inconsistent bag' in errors[0]


# ---------------------------------------------------------------------------- bad input

def unknown_type_bag(path, with_signal):
    """Write a bag with a topic of a type no Python package provides (and a signal)."""
    typestore = bags.make_typestore()
    typestore.register(get_types_from_msg('float64 x', 'foo_msgs/msg/Bar'))
    bar = typestore.types['foo_msgs/msg/Bar']
    scalar = typestore.types[bags.SCALAR_TYPE]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        foo = writer.add_connection('/foo', 'foo_msgs/msg/Bar', typestore=typestore)
        signal = (writer.add_connection('/road/curvature', bags.SCALAR_TYPE,
                                        typestore=typestore,
                                        offered_qos_profiles=[bags.SIGNAL_QOS])
                  if with_signal else None)
        for k in range(20):
            stamp = DEFAULT_START_TIME_NS + k * 10_000_000
            writer.write(foo, stamp, typestore.serialize_cdr(bar(x=float(k)), 'foo_msgs/msg/Bar'))
            if signal is not None:
                writer.write(signal, stamp, typestore.serialize_cdr(
                    scalar(header=bags._header(typestore, stamp), value=float(k)),
                    bags.SCALAR_TYPE))
    return path


def test_topics_of_unknown_types_are_skipped(context, tmp_path):
    path = unknown_type_bag(tmp_path / 'mixed', with_signal=True)
    replay, recorder = play(context, path, record=['/road/curvature'], rate=5.0)
    assert set(replay.skipped) == {'/foo'} and 'foo_msgs' in replay.skipped['/foo']
    assert set(replay.topic_names) == {'/road/curvature'}
    assert recorder.count('/road/curvature') == 20


def test_a_topic_name_ros_does_not_accept_is_skipped_not_a_traceback(context, tmp_path):
    # found by bench/fuzz_inputs.py: a metadata.yaml naming a topic "/a/%" made
    # create_publisher raise InvalidTopicNameException out of the node
    path = tmp_path / 'named'
    write_bag(path, random_table(np.arange(20) * 0.01))
    meta = path / 'metadata.yaml'
    meta.write_text(meta.read_text().replace('name: /steering/torque', 'name: /a/%'))
    replay, recorder = play(context, path, rate=5.0, record=[
        '/road/curvature', '/vehicle/lateral_error', '/steering/wheel_angle'])
    assert set(replay.skipped) == {'/a/%'}
    assert 'not a valid ROS topic name' in replay.skipped['/a/%']
    assert recorder.count('/road/curvature') == 20 and replay.error is None


def broken_copy(short_bag, tmp_path, how):
    path = tmp_path / 'broken'
    shutil.copytree(short_bag, path)
    mcap = path / 'short.mcap'
    data = bytearray(mcap.read_bytes())
    if how == 'truncated':          # inside the bag's only chunk: nothing to recover
        mcap.write_bytes(bytes(data[:len(data) // 8]))
    elif how == 'corrupted':
        data[len(data) // 3] ^= 0xFF
        mcap.write_bytes(bytes(data))
    elif how == 'no-metadata':
        (path / 'metadata.yaml').unlink()
        mcap.unlink()
    elif how == 'bad-metadata':
        (path / 'metadata.yaml').write_text('rosbag2_bagfile_information: [1, 2\n')
    return path


@pytest.mark.parametrize('case, extra, message', [
    ('missing', [], 'no such bag'),
    ('truncated', [], 'truncated'),
    ('corrupted', [], 'corrupted'),
    ('no-metadata', [], 'not a rosbag2 bag'),
    ('bad-metadata', [], 'invalid metadata.yaml'),
    ('unknown-type', [], 'unknown message type foo_msgs/msg/Bar'),
    ('good', ['-p', 'rate:=0.0'], 'rate'),
    ('good', ['-p', 'topics:=[/nope]'], 'no topic /nope in the bag'),
    ('good', ['-p', 'start_offset:=5.0'], 'past the last message'),
    ('none', [], 'no bag given'),
    ('two', [], 'one bag expected'),
    ('good', ['-p', 'bag:=/elsewhere'], 'the bag is given twice'),
])
def test_bad_input_exits_2_with_one_clear_message(short_bag, tmp_path, capfd, monkeypatch,
                                                  case, extra, message):
    if case in ('truncated', 'corrupted', 'no-metadata', 'bad-metadata'):
        bag = [str(broken_copy(short_bag, tmp_path, case))]
    elif case == 'unknown-type':
        bag = [str(unknown_type_bag(tmp_path / 'unknown', with_signal=False))]
    elif case == 'missing':
        bag = [str(tmp_path / 'nothing-here')]
    elif case == 'none':
        bag = []
    elif case == 'two':
        bag = [str(short_bag), str(short_bag)]
    else:
        bag = [str(short_bag)]
    with domains.domain_id() as domain_id:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
        code = main(['replay'] + bag + ['--ros-args', '--log-level', 'warn'] + extra)
    captured = capfd.readouterr()
    assert code == 2
    errors = [line for line in (captured.err + captured.out).splitlines() if 'ERROR' in line]
    assert len(errors) == 1, captured.err
    assert message in errors[0] and 'cannot play' in errors[0]
    assert 'Traceback' not in captured.err


def test_an_unfinished_recording_plays_what_it_holds(context, tmp_path, capfd, monkeypatch):
    """A bag whose recorder was killed plays up to its last chunk, with a warning."""
    table = random_table(np.arange(200) * 0.01)
    path = tmp_path / 'killed'
    with bags.BagRecorder(path, chunk_s=0.5, sync_s=3600.0, ground_truth=False) as recorder:
        for k, t in enumerate(table.t.tolist()):
            recorder.write_sample(DEFAULT_START_TIME_NS + int(np.rint(t * 1e9)),
                                  {n: getattr(table, n)[k] for n in bags.SIGNAL_NAMES})
    mcap = path / 'killed.mcap'
    data = mcap.read_bytes()
    chunks = []
    pos = 8
    while data[pos] != 0x0F:
        end = pos + 9 + int.from_bytes(data[pos + 1:pos + 9], 'little')
        if data[pos] == 0x06:
            chunks.append(end)
        pos = end
    assert len(chunks) == 4
    mcap.write_bytes(data[:chunks[1] + 40])       # killed while writing the third chunk
    replay, received = play(context, path, record=list(topic_types(path)), rate=10.0)
    assert replay.error is None
    assert all(received.count(topic) == 100 for topic in topic_types(path))
    capfd.readouterr()
    with domains.domain_id() as domain_id:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
        code = main(['replay', str(path), '--ros-args', '-p', 'rate:=100.0',
                     '--log-level', 'warn'])
    captured = capfd.readouterr()
    warnings = [line for line in (captured.err + captured.out).splitlines()
                if 'unfinished recording' in line]
    assert code == 0 and len(warnings) == 1 and 'read the 400 messages' in warnings[0]
    assert 'ERROR' not in captured.err + captured.out


def test_constructor_raises_replay_error(context, tmp_path):
    with pytest.raises(ReplayError, match='no such bag'):
        make_replay(context, tmp_path / 'nothing-here')


def test_main_plays_to_the_end_and_returns_0(short_bag, monkeypatch, capsys):
    with domains.domain_id() as domain_id:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
        start = time.monotonic()
        assert main(['replay', str(short_bag), '--ros-args', '-p', 'rate:=10.0',
                     '--log-level', 'warn']) == 0
        assert time.monotonic() - start < 5.0
    assert main(['replay', '--help']) == 0
    assert 'usage: replay BAG' in capsys.readouterr().out
