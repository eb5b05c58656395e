"""ROS 2 node ``replay``: play a rosbag2 bag onto topics with its original timing.

``ros2 run steer_sim replay BAG`` (or ``-p bag:=BAG``) publishes the
recorded topics of a rosbag2 MCAP bag (read with :mod:`steer_common.bags`, no
rosbag2 needed) so that the estimator, or any stack, consumes the bag
exactly as live data.

Published
---------
Every recorded topic (or the ``topics`` subset)
    With its recorded message type, the recorded bytes (``header.stamp``
    and values exactly as recorded; nothing is restamped) and the offered
    QoS recorded in the bag (see :func:`publisher_qos`).  Names are made
    relative by stripping the leading slash (``/road/curvature`` is
    published as ``road/curvature``), so namespaces and remapping work;
    the global names in :data:`GLOBAL_TOPICS` keep their slash.
``/diagnostics``
    ``diagnostic_msgs/DiagnosticArray`` about once a second (wall time):
    progress, messages per topic, lag behind the schedule, loops done.
``/clock``
    ``rosgraph_msgs/Clock`` with ``clock`` true: the bag's receive time,
    before the messages of each new receive time and at ``clock_rate`` Hz
    (wall) in between, so ``use_sim_time`` nodes follow the bag.

Time
----
Message *i* is published at wall time
``start + (log_time_i - bag_start - start_offset) / rate`` (steady clock;
``start`` is when playback starts, after ``wait_for_subscribers``).  A
dedicated thread sleeps until each message is due, so the executor stays
free for the parameter services and in-process subscribers.  A message that
is late (the machine cannot keep up) is published late, never dropped; the
lag is reported in the diagnostics.  With ``loop`` the bag restarts at
``start_offset`` one sample period after its last message; the same bytes
are published again (as ``ros2 bag play --loop`` does), while ``/clock``
keeps increasing (each pass is offset by the duration played).
"""

from __future__ import annotations

import dataclasses
import gc
import importlib
import itertools
import re
import sys
import threading
import time
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
import rclpy
import rclpy.logging
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import InvalidTopicNameException, ParameterException, \
    ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, \
    ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock as ClockMsg

from steer_common.bags import BagError, BagReader, PROFILE_TYPE, SCALAR_TYPE, topic_name
from steer_common.parameter_ranges import float_range, int_range
from steer_common.qos import CLOCK_QOS, DIAGNOSTICS_QOS, PROFILE_QOS, SIGNAL_QOS
from steer_common.spin import quiet_stop, stop_requested

__all__ = ['GLOBAL_TOPICS', 'ReplayError', 'ReplayNode', 'UnknownMessageType',
           'import_message_type', 'main', 'publish_name', 'publisher_qos', 'qos_from_dict']

USAGE = """usage: replay BAG [--ros-args -p NAME:=VALUE ...]

Play a rosbag2 bag (a directory with metadata.yaml, or a .mcap file) onto its
topics with the original timing.  Parameters: bag, topics, rate, loop,
start_offset, clock, clock_rate, wait_for_subscribers (see the steer_sim
README).  Example:

    replay bags/demo_drive_switch --ros-args -p rate:=2.0 -p clock:=true
"""

#: Bag topics published under their absolute name (not moved into the node's namespace).
GLOBAL_TOPICS = frozenset({'/clock', '/diagnostics', '/parameter_events', '/rosout', '/tf',
                           '/tf_static'})

#: Diagnostics period [s, wall].
DIAGNOSTICS_PERIOD = 1.0
#: A message later than this [s, wall] behind its schedule turns the diagnostics WARN.
LAG_WARN = 0.1
#: Poll period [s] while waiting for subscribers.
WAIT_POLL = 0.02
#: Gap [ns of bag time] between the passes of a loop when the bag has a single receive time.
DEFAULT_LOOP_GAP_NS = 100_000_000
#: Messages read into memory before playback starts: up to this many bytes (CDR + overhead).
PRELOAD_BYTES = 128 << 20
#: Memory per preloaded message besides its CDR bytes (tuple, int, bytes object) [bytes].
PRELOAD_OVERHEAD = 150
#: rosbag2 writes this duration (2^63 - 1 ns) for "no deadline / lifespan / lease".
_INFINITE_NS = 2 ** 63 - 1


class ReplayError(ValueError):
    """The replay cannot start or go on: bad bag, bad parameters (the reason is the message)."""


class UnknownMessageType(ReplayError):
    """A message type that cannot be imported in Python (its package is not installed)."""


# ---------------------------------------------------------------------------- helpers

_PACKAGE_RE = re.compile(r'^[A-Za-z][A-Za-z0-9_]*$')
_TYPE_RE = re.compile(r'^[A-Za-z][A-Za-z0-9_]*$')


def import_message_type(msgtype: str):
    """Return the rclpy message class of ``pkg/msg/Type`` (or ``pkg/Type``).

    Raises
    ------
    UnknownMessageType
        When the name is not a message type name, or the package or the
        type cannot be imported.
    """
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts.insert(1, 'msg')
    if len(parts) != 3 or parts[1] != 'msg' or not _PACKAGE_RE.match(parts[0]) \
            or not _TYPE_RE.match(parts[2]):
        raise UnknownMessageType(f'{msgtype!r} is not a message type name (pkg/msg/Type)')
    package, _, name = parts
    try:
        module = importlib.import_module(f'{package}.msg')
    except ImportError:
        raise UnknownMessageType(f'unknown message type {msgtype} (the Python package '
                                 f'{package}.msg is not installed)') from None
    cls = getattr(module, name, None)
    if not isinstance(cls, type) or not hasattr(cls, 'get_fields_and_field_types'):
        raise UnknownMessageType(f'unknown message type {msgtype} ({package}.msg has no '
                                 f'message {name})')
    return cls


def publish_name(bag_topic: str) -> str:
    """Name a bag topic is published under: relative (no leading slash) unless global."""
    if bag_topic in GLOBAL_TOPICS:
        return bag_topic
    return bag_topic.lstrip('/')


def _policy(enum, value: Any, what: str):
    try:
        return enum[str(value).upper()]
    except KeyError:
        raise ValueError(f'unknown {what} {value!r}') from None


def _duration(value: Any) -> Optional[Duration]:
    """Convert a rosbag2 ``{sec, nsec}`` to a Duration; ``None`` for 0 or infinite (default)."""
    if value is None:
        return None
    ns = int(value['sec']) * 10 ** 9 + int(value['nsec'])
    if ns <= 0 or ns >= _INFINITE_NS:
        return None
    return Duration(nanoseconds=ns)


#: Deepest history a recorded QoS profile may ask for (what rclpy can pass to rmw).
MAX_QOS_DEPTH = 2**31 - 1


def qos_from_dict(profile: Mapping[str, Any]) -> QoSProfile:
    """Make a QoSProfile from an offered profile of ``metadata.yaml`` (a plain dict).

    The keys are those of :func:`steer_common.bags.qos_to_dict` (history, depth,
    reliability, durability, deadline, lifespan, liveliness,
    liveliness_lease_duration, avoid_ros_namespace_conventions).  Durations of
    0 or "infinite" (2^63 - 1 ns) mean the default.  Raises ``ValueError``
    for unknown or ``unknown`` policies and a depth over :data:`MAX_QOS_DEPTH`.
    """
    history = _policy(HistoryPolicy, profile.get('history', 'keep_last'), 'history')
    reliability = _policy(ReliabilityPolicy, profile['reliability'], 'reliability')
    durability = _policy(DurabilityPolicy, profile['durability'], 'durability')
    liveliness = _policy(LivelinessPolicy, profile.get('liveliness', 'system_default'),
                         'liveliness')
    for policy in (history, reliability, durability, liveliness):
        if policy.name == 'UNKNOWN':
            raise ValueError(f'{type(policy).__name__} unknown')
    depth = int(profile.get('depth', 0))
    if depth > MAX_QOS_DEPTH:       # rmw takes an int32 (a larger one was a TypeError)
        raise ValueError(f'depth {depth} is larger than {MAX_QOS_DEPTH}')
    if history == HistoryPolicy.KEEP_LAST and depth <= 0:
        depth = 10
    kwargs = dict(history=history, depth=max(depth, 1), reliability=reliability,
                  durability=durability, liveliness=liveliness,
                  avoid_ros_namespace_conventions=bool(
                      profile.get('avoid_ros_namespace_conventions', False)))
    for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        value = _duration(profile.get(key))
        if value is not None:
            kwargs[key] = value
    return QoSProfile(**kwargs)


def _compatibility_key(profile: Mapping[str, Any]) -> tuple:
    keys = ('reliability', 'durability', 'deadline', 'liveliness', 'liveliness_lease_duration')
    return tuple(str(profile.get(k)) for k in keys)


def fallback_qos(msgtype: str) -> QoSProfile:
    """Return the steer_common.qos profile of a type, for topics without (usable) recorded QoS."""
    return {
        SCALAR_TYPE: SIGNAL_QOS,
        PROFILE_TYPE: PROFILE_QOS,
        'rosgraph_msgs/msg/Clock': CLOCK_QOS,
        'diagnostic_msgs/msg/DiagnosticArray': DIAGNOSTICS_QOS,
    }.get(msgtype, QoSProfile(depth=10))


def publisher_qos(msgtype: str, offered: Sequence[Mapping[str, Any]]) -> Tuple[QoSProfile, str]:
    """Choose the QoS a topic is replayed with; return ``(profile, how it was chosen)``.

    As ``ros2 bag play``: when every recorded publisher offered the same
    compatibility-relevant policies (reliability, durability, deadline,
    liveliness and its lease) the first offered profile is used; here its
    recorded history and depth are kept too (``ros2 bag play`` resets them to
    keep last 10), so the deep signal queues absorb bursts at high rates.
    Without a recorded profile, with mixed offers, or with a profile that
    cannot be used, the steer_common.qos profile of the type
    (:func:`fallback_qos`; the rclpy default for other types) is used.
    """
    if not offered:
        return fallback_qos(msgtype), 'fallback (no QoS recorded)'
    if len({_compatibility_key(p) for p in offered}) > 1:
        return fallback_qos(msgtype), 'fallback (the recorded publishers offered different QoS)'
    try:
        return qos_from_dict(offered[0]), 'recorded'
    except (KeyError, TypeError, ValueError) as error:
        return fallback_qos(msgtype), f'fallback (recorded QoS unusable: {error})'


def _describe_qos(qos: QoSProfile) -> str:
    history = (f'keep last {qos.depth}' if qos.history == HistoryPolicy.KEEP_LAST
               else qos.history.name.lower().replace('_', ' '))
    return (f'{qos.reliability.name.lower().replace("_", " ")}, '
            f'{qos.durability.name.lower().replace("_", " ")}, {history}')


def _time_msg(nanoseconds: int) -> Time:
    sec, nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def _descriptors(bag_default: str = '') -> Dict[str, tuple]:
    """Parameter name -> (default, ParameterDescriptor); all read-only (start-up settings)."""
    return {
        'bag': (bag_default, ParameterDescriptor(
            description='the bag to play: a rosbag2 directory (metadata.yaml + .mcap) or a '
                        '.mcap file; the first command-line argument sets it',
            read_only=True)),
        'topics': (Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            description='bag topics to play (leading slash optional); not set or empty = '
                        'every topic of the bag',
            read_only=True)),
        'rate': (1.0, ParameterDescriptor(
            description='playback rate: bag seconds per wall second (2.0 = twice as fast); '
                        'must be > 0',
            floating_point_range=float_range(0.001, 1000.0), read_only=True)),
        'loop': (False, ParameterDescriptor(
            description='restart at start_offset at the end of the bag, forever; the same '
                        'bytes (stamps) are published again, /clock keeps increasing',
            read_only=True)),
        'start_offset': (0.0, ParameterDescriptor(
            description='start this many seconds (bag time) after the first message; it '
                        'must not lie past the last message',
            floating_point_range=float_range(0.0, 1.0e9), read_only=True)),
        'clock': (False, ParameterDescriptor(
            description='publish /clock (rosgraph_msgs/Clock) from the bag\'s receive time, '
                        'so use_sim_time nodes follow the bag',
            read_only=True)),
        'clock_rate': (100.0, ParameterDescriptor(
            description='with clock: /clock is published before the messages of each new '
                        'receive time and at least this often [Hz, wall time] in between',
            floating_point_range=float_range(1.0, 1000.0), read_only=True)),
        'wait_for_subscribers': (0, ParameterDescriptor(
            description='start playing only when each replayed signal topic (type '
                        'steer_msgs/msg/ScalarStamped; every replayed topic when there is '
                        'none), and /clock with clock, has at least this many matched '
                        'subscriptions; 0 = at once',
            integer_range=int_range(0, 100), read_only=True)),
    }


@dataclasses.dataclass
class _Topic:
    """A replayed topic."""

    bag_name: str
    msgtype: str
    publisher: Any
    resolved: str
    qos_source: str
    count: int = 0


# ---------------------------------------------------------------------------- node

class ReplayNode(Node):
    """The ``replay`` node (see the module docstring).

    Playback starts in a background thread as soon as the node is
    constructed (after ``wait_for_subscribers``); spinning the node is needed
    only for the diagnostics timer and the parameter services.

    Parameters
    ----------
    bag_argument : str, optional
        The bag given on the command line (overrides an unset ``bag``
        parameter; a different ``bag`` parameter is an error).
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``,
        ``parameter_overrides``, ``namespace``, ``cli_args``, ...).

    Attributes
    ----------
    finished : threading.Event
        Set when playback has ended: at the end of the bag (never with
        ``loop``), after an error (``error`` says which), or when the node is
        destroyed.
    error : str or None
        Why playback failed while playing (a bag that turned out to be
        broken), else ``None``.

    Raises
    ------
    ReplayError
        Bad parameters, no bag, a bag that cannot be read, an unknown
        topic in ``topics``, nothing playable (every message type unknown).
    """

    def __init__(self, bag_argument: Optional[str] = None, **kwargs):
        super().__init__('replay', **kwargs)
        self._bag = None
        self._thread = None
        self._destroyed = False
        self._stop = threading.Event()
        self.finished = threading.Event()
        self.error: Optional[str] = None
        try:
            self._configure(bag_argument)
        except ReplayError:
            self._close_bag()
            self.destroy_node()
            raise
        except BagError as exc:
            self._close_bag()
            self.destroy_node()
            raise ReplayError(str(exc)) from None
        except ParameterException as exc:
            self._close_bag()
            self.destroy_node()
            raise ReplayError(f'invalid parameter: {exc}') from None

        self._lock = threading.Lock()
        self._state = 'waiting' if self._wait_for else 'playing'
        self._total = 0
        self._position_ns = None    # receive time of the last published message (this pass)
        self._lag = 0.0
        self._max_lag = 0.0
        self._period_max_lag = 0.0
        self._loops = 0
        self._clock_ns = None       # last /clock published
        self._wall_start = None
        self._wall_end = None

        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self._clock_pub = (self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
                           if self._clock_on else None)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics,
                                             clock=self._steady)
        info = self._bag.info
        extras = ''.join([
            f', from {self._start_offset:g} s' if self._start_offset else '',
            ', looping' if self._loop else '',
            ', publishing /clock' if self._clock_on else '',
            f', waiting for {self._wait_for} subscriber(s) per signal topic'
            if self._wait_for else ''])
        self.get_logger().info(
            f'playing {info.path}: {len(self._topics)} topic(s), {self._window_count} '
            f'message(s), {self._window_duration:.3f} s at rate {self._rate:g}{extras}')
        self._thread = threading.Thread(target=self._run, name='replay-playback', daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ set-up
    def _configure(self, bag_argument: Optional[str]) -> None:
        descriptors = _descriptors(bag_argument or '')
        for name, (default, descriptor) in descriptors.items():
            descriptor.name = name
            self.declare_parameter(name, default, descriptor)
        bag = self.get_parameter('bag').value
        if bag_argument is not None and bag != bag_argument:
            raise ReplayError(f'the bag is given twice: {bag_argument!r} on the command line '
                              f'and {bag!r} as the bag parameter')
        try:
            selected = list(self.get_parameter('topics').value or [])
        except ParameterUninitializedException:
            selected = []
        self._rate = float(self.get_parameter('rate').value)
        self._loop = bool(self.get_parameter('loop').value)
        self._start_offset = float(self.get_parameter('start_offset').value)
        self._clock_on = bool(self.get_parameter('clock').value)
        self._clock_period = 1.0 / float(self.get_parameter('clock_rate').value)
        self._wait_for = int(self.get_parameter('wait_for_subscribers').value)
        if not self._rate > 0.0:
            raise ReplayError(f'rate must be > 0, got {self._rate:g}')
        if not bag:
            raise ReplayError('no bag given: replay BAG (a rosbag2 directory or a .mcap '
                              'file), or -p bag:=BAG')

        self._bag = BagReader(bag)
        self._bag.open()
        info = self._bag.info
        if info.recovered:
            self.get_logger().warn(f'{info.path}: {info.recovered}')
        if info.message_count == 0:
            raise ReplayError(f'{info.path}: the bag is empty (no messages; topics: '
                              f'{info.describe_topics()})')
        if selected:
            try:
                wanted = list(dict.fromkeys(topic_name(t) for t in selected))
            except BagError as exc:
                raise ReplayError(f'topics parameter: {exc}') from None
            missing = [t for t in wanted if t not in info.topics]
            if missing:
                raise ReplayError(f'{info.path}: no topic {", ".join(missing)} in the bag '
                                  f'(topics: {info.describe_topics()})')
        else:
            wanted = list(info.topics)
        self._window_start_ns = info.start_time_ns + int(round(self._start_offset * 1e9))
        if self._window_start_ns > info.end_time_ns:
            raise ReplayError(f'{info.path}: start_offset {self._start_offset:g} s lies past '
                              f'the last message ({info.duration:.3f} s after the first)')

        self._topics: Dict[str, _Topic] = {}
        self.skipped: Dict[str, str] = {}
        for name in wanted:
            topic = info.topics[name]
            reason = self._add_topic(topic)
            if reason is not None:
                self.skipped[name] = reason
                self.get_logger().warn(f'skipping topic {name}: {reason}')
        if not self._topics:
            raise ReplayError(f'{info.path}: nothing to play: ' + '; '.join(
                f'{name}: {reason}' for name, reason in self.skipped.items()))
        # what this playback covers (for the progress and the log)
        self._window_duration = (info.end_time_ns - self._window_start_ns) / 1e9
        self._preload()
        signals = [t.publisher for t in self._topics.values() if t.msgtype == SCALAR_TYPE]
        self._wait_pubs = signals or [t.publisher for t in self._topics.values()]

    def _messages(self):
        """(receive time, topic index, CDR bytes) of the window, read from the bag.

        Tuples of an int, an int and bytes are not tracked by the garbage
        collector, so a large preloaded list does not slow collections down
        (a collection pausing playback would show as lag).
        """
        index = {name: i for i, name in enumerate(self._topics)}
        start_ns = self._window_start_ns if self._start_offset else None
        for m in self._bag.messages(list(index), decode=False, start_ns=start_ns):
            yield m.log_time_ns, index[m.topic], m.rawdata

    def _preload(self) -> None:
        """Read the window into memory (up to PRELOAD_BYTES), before the clock starts.

        Reading a bag in Python stalls for tens of milliseconds whenever a
        chunk is decompressed and parsed, and a reader thread would take the
        GIL from the playback thread just as long; so what fits is read
        before playback starts (a broken bag is then reported before anything
        is published) and played, and looped, from memory.  The rest of a
        larger bag is read while playing (its chunk stalls show as lag).
        """
        items = []
        size = 0
        iterator = self._messages()
        rest = None
        for item in iterator:
            items.append(item)
            size += len(item[2]) + PRELOAD_OVERHEAD
            if size > PRELOAD_BYTES:
                rest = iterator
                break
        self._preloaded = items
        self._rest = rest
        if rest is None:
            self._window_count = len(items)
        elif not self._start_offset:
            self._window_count = sum(self._bag.info.topics[n].message_count
                                     for n in self._topics)
        else:
            self._window_count = None
        if rest is not None:
            self.get_logger().info(f'{len(items)} message(s) read ahead ({size >> 20} MiB); '
                                   'the rest is read while playing')

    def _pass(self, index: int):
        """Return the messages of pass ``index`` (0 = the first)."""
        if self._rest is None:
            return self._preloaded
        if index == 0:
            return itertools.chain(self._preloaded, self._rest)
        return self._messages()

    def _add_topic(self, topic) -> Optional[str]:
        """Create the publisher of a bag topic; return why it is skipped, or ``None``."""
        if self._clock_on and topic.name == '/clock':
            return 'the node publishes /clock itself (clock is true)'
        try:
            msg_class = import_message_type(topic.msgtype)
        except UnknownMessageType as exc:
            return str(exc)
        qos, how = publisher_qos(topic.msgtype, topic.qos)
        try:
            publisher = self.create_publisher(msg_class, publish_name(topic.name), qos)
        except InvalidTopicNameException as exc:    # a bag not recorded by ROS, or damaged
            return f'not a valid ROS topic name ({str(exc).splitlines()[0]})'
        if topic.type_hash and topic.type_hash.startswith('RIHS01_'):
            ours = [str(i.topic_type_hash) for i in
                    self.get_publishers_info_by_topic(publisher.topic_name)
                    if i.node_name == self.get_name()
                    and i.node_namespace == self.get_namespace()]
            if ours and ours[0].startswith('RIHS01_') and topic.type_hash not in ours:
                self.destroy_publisher(publisher)
                return (f'the bag\'s definition of {topic.msgtype} differs from the installed '
                        f'one (type hash {topic.type_hash} vs {ours[0]}); its bytes would be '
                        'misread')
        self._topics[topic.name] = _Topic(topic.name, topic.msgtype, publisher,
                                          publisher.topic_name, how)
        if how != 'recorded':
            self.get_logger().warn(f'{topic.name}: QoS {how}: {_describe_qos(qos)}')
        self.get_logger().debug(f'{topic.name} -> {publisher.topic_name} ({topic.msgtype}, '
                                f'{_describe_qos(qos)}, {how})')
        return None

    # ------------------------------------------------------------------ public
    @property
    def topic_names(self) -> Dict[str, str]:
        """Bag topic -> fully resolved name it is published under."""
        return {name: t.resolved for name, t in self._topics.items()}

    @property
    def publishers_by_topic(self) -> Dict[str, Any]:
        """Bag topic -> its publisher (for tests: QoS, matched subscriptions)."""
        return {name: t.publisher for name, t in self._topics.items()}

    def published_counts(self) -> Dict[str, int]:
        """Bag topic -> messages published so far (all passes)."""
        with self._lock:
            return {name: t.count for name, t in self._topics.items()}

    @property
    def loops_done(self) -> int:
        """Number of times the bag has restarted (``loop``)."""
        return self._loops

    @property
    def lag_stats(self) -> Tuple[float, float]:
        """(lag of the last message, largest lag) behind the schedule [s, wall]."""
        with self._lock:
            return self._lag, self._max_lag

    def destroy_node(self) -> None:
        """Stop the playback thread, close the bag and destroy the node."""
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5.0)
        self._close_bag()
        if not self._destroyed:
            self._destroyed = True
            super().destroy_node()

    def _close_bag(self) -> None:
        bag = self._bag
        if bag is not None:
            bag.close()

    # ------------------------------------------------------------------ playback
    def _run(self) -> None:
        try:
            if self._wait_for_subscribers():
                self._play()
        except BagError as exc:
            self._fail(str(exc))
        except Exception as exc:  # rclpy errors once the context is shut down
            if not (self._stop.is_set() or not self.context.ok()):
                self._fail(f'{type(exc).__name__}: {exc}')
        finally:
            with self._lock:
                if self._state not in ('failed',):
                    self._state = 'finished' if not self._stop.is_set() else 'stopped'
                self._wall_end = time.monotonic()
            self.finished.set()
            if self._state == 'finished':
                wall = self._wall_end - (self._wall_start or self._wall_end)
                self.get_logger().info(f'finished: {self._total} message(s) in {wall:.2f} s '
                                       f'wall, largest lag {self._max_lag * 1e3:.1f} ms')
            if self._state != 'stopped' and self.context.ok():
                try:
                    self._publish_diagnostics()
                except Exception:
                    pass

    def _fail(self, reason: str) -> None:
        with self._lock:
            self._state = 'failed'
        self.error = reason
        self.get_logger().error(f'playback failed: {reason}')

    def _wait_for_subscribers(self) -> bool:
        """Wait until ``wait_for_subscribers`` are matched; False when stopped meanwhile."""
        if self._wait_for == 0:
            return True
        while not self._stop.is_set():
            # with clock, /clock too: a use_sim_time subscriber must not miss the start
            pubs = self._wait_pubs + ([self._clock_pub] if self._clock_pub is not None else [])
            matched = min(p.get_subscription_count() for p in pubs)
            if matched >= self._wait_for:
                self.get_logger().info(f'{matched} subscriber(s) matched: starting')
                with self._lock:
                    self._state = 'playing'
                return True
            self.get_logger().info(
                f'waiting for {self._wait_for} subscriber(s) on each signal topic '
                f'({matched} matched)', throttle_duration_sec=5.0)
            self._stop.wait(WAIT_POLL)
        return False

    def _publish_clock(self, clock_ns: int) -> None:
        if self._clock_ns is not None and clock_ns <= self._clock_ns:
            return
        self._clock_ns = clock_ns
        self._clock_pub.publish(ClockMsg(clock=_time_msg(clock_ns)))

    def _play(self) -> None:
        """Publish the passes (one, or forever with ``loop``) on schedule."""
        window_start = self._window_start_ns
        ns_per_wall_s = self._rate * 1e9
        topics = list(self._topics.values())
        stop = self._stop
        clock = self._clock_pub is not None
        clock_period = self._clock_period
        wall0 = time.monotonic()
        with self._lock:
            self._wall_start = wall0
        next_clock = wall0
        if clock:
            self._publish_clock(window_start)
            next_clock = wall0 + clock_period
        pass_offset = 0      # virtual bag time [ns since window_start] of this pass's start
        smallest_step = None
        index = 0
        while True:
            previous = None
            last_log = window_start
            for log_ns, topic_index, rawdata in self._pass(index):
                topic = topics[topic_index]
                position = log_ns - window_start + pass_offset
                due = wall0 + position / ns_per_wall_s
                # sleep until due, publishing /clock at clock_rate meanwhile
                while True:
                    now = time.monotonic()
                    if clock and now >= next_clock:
                        current = min(position, int((now - wall0) * ns_per_wall_s))
                        self._publish_clock(window_start + current)
                        next_clock += clock_period
                        if next_clock <= now:     # late: no catch-up burst
                            next_clock = now + clock_period
                    if now >= due:
                        break
                    wake = min(due, next_clock) if clock else due
                    if stop.wait(max(wake - now, 0.0)):
                        return
                if stop.is_set():
                    return
                if clock:
                    self._publish_clock(window_start + position)
                topic.publisher.publish(rawdata)
                lag = time.monotonic() - due
                with self._lock:
                    topic.count += 1
                    self._total += 1
                    self._position_ns = log_ns
                    self._lag = lag
                    if lag > self._max_lag:
                        self._max_lag = lag
                    if lag > self._period_max_lag:
                        self._period_max_lag = lag
                if previous is not None and log_ns > previous and (
                        smallest_step is None or log_ns - previous < smallest_step):
                    smallest_step = log_ns - previous
                previous = last_log = log_ns
            if not self._loop or stop.is_set():
                return
            # the next pass starts one sample period after this one's last message
            pass_offset += last_log - window_start + (smallest_step or DEFAULT_LOOP_GAP_NS)
            index += 1
            with self._lock:
                self._loops += 1
            self.get_logger().info(f'end of the bag: restarting (loop {self._loops})',
                                   throttle_duration_sec=10.0)

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        info = self._bag.info if self._bag is not None else None
        if info is None or self._destroyed:
            return
        with self._lock:
            state = self._state
            total = self._total
            position = self._position_ns
            lag, max_lag, period_lag = self._lag, self._max_lag, self._period_max_lag
            self._period_max_lag = 0.0
            loops = self._loops
            counts = {t.resolved: t.count for t in self._topics.values()}
            clock_ns = self._clock_ns
        bag_time = (position - info.start_time_ns) / 1e9 if position is not None else \
            self._start_offset
        played = (position - self._window_start_ns) / 1e9 if position is not None else 0.0
        progress = 100.0 * played / self._window_duration if self._window_duration > 0 \
            else (100.0 if position is not None else 0.0)
        if state == 'finished':
            progress = 100.0
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: bag playback'
        status.hardware_id = info.path
        if state == 'failed':
            status.level = DiagnosticStatus.ERROR
            status.message = f'failed: {self.error}'
        elif state == 'waiting':
            status.level = DiagnosticStatus.OK
            status.message = f'waiting for {self._wait_for} subscriber(s) per signal topic'
        elif state in ('finished', 'stopped'):
            status.level = DiagnosticStatus.OK
            status.message = f'{state}: {total} message(s) published'
        elif period_lag > LAG_WARN:
            status.level = DiagnosticStatus.WARN
            status.message = (f'behind schedule: up to {period_lag:.3f} s late in the last '
                              f'period (rate {self._rate:g})')
        else:
            status.level = DiagnosticStatus.OK
            status.message = (f'playing: {bag_time:.1f} of {info.duration:.1f} s '
                              f'({progress:.0f} %), rate {self._rate:g}')
        values = {
            'state': state,
            'bag': info.path,
            'bag_time_s': f'{bag_time:.3f}',
            'bag_duration_s': f'{info.duration:.3f}',
            'start_offset_s': f'{self._start_offset:g}',
            'progress_percent': f'{progress:.1f}',
            'rate': f'{self._rate:g}',
            'loop': str(self._loop),
            'loops_done': str(loops),
            'messages_published': str(total),
            'messages_per_pass': ('unknown' if self._window_count is None
                                  else str(self._window_count)),
            'lag_s': f'{lag:.4f}',
            'max_lag_s': f'{max_lag:.4f}',
            'period_max_lag_s': f'{period_lag:.4f}',
            'clock': str(self._clock_on),
            'clock_s': ('' if clock_ns is None else f'{clock_ns / 1e9:.3f}'),
            'skipped_topics': ', '.join(self.skipped) or 'none',
        }
        values.update({f'published {name}': str(count) for name, count in counts.items()})
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        self._diag_pub.publish(msg)


@quiet_stop
def main(args: Optional[List[str]] = None) -> int:
    """Play a bag until its end (or Ctrl-C with ``loop``); return the exit code.

    0 at the end of the bag or on SIGINT or SIGTERM (once or repeated), 2 for
    bad input (no or unreadable bag, bad parameters, nothing playable, a bag
    found broken while playing).
    """
    args = list(sys.argv if args is None else args)
    logger = rclpy.logging.get_logger('replay')
    try:
        positional = remove_ros_args(args)[1:]
    except Exception as exc:  # rclpy's RCLInvalidROSArgsError
        logger.error(f'cannot play: invalid ROS arguments: {str(exc).split(", at ")[0]}')
        return 2
    if any(a in ('-h', '--help') for a in positional):
        print(USAGE, end='')
        return 0
    rclpy.init(args=args)
    node = None
    try:
        if stop_requested():        # before rclpy's signal handlers were installed
            return 0
        if len(positional) > 1:
            logger.error(f'cannot play: one bag expected, got {len(positional)} arguments '
                         f'({" ".join(positional)}); usage: replay BAG [--ros-args ...]')
            return 2
        try:
            node = ReplayNode(bag_argument=positional[0] if positional else None)
        except ReplayError as exc:
            logger.error(f'cannot play: {exc}')
            return 2
        except Exception:
            if stop_requested() or not rclpy.ok():
                return 0            # stopped while the bag was being loaded
            raise
        # Exclude everything alive now (the imported libraries, the preloaded bag) from
        # garbage collection: a full collection of it takes ~50 ms here, which would
        # pause the playback thread and show as lag.
        gc.freeze()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok() and not node.finished.is_set():
            executor.spin_once(timeout_sec=0.1)
        return 2 if node.error else 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    except Exception:
        if stop_requested() or not rclpy.ok():
            return 0                # the loop ended by the stop raised (a shut-down context)
        raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
