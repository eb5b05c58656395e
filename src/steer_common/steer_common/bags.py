"""Rosbag2 bags (MCAP storage) of the steering signals, written and read without ROS.

A steer bag is a standard rosbag2 directory (``metadata.yaml`` + one
``.mcap`` file, format version 9) as ``ros2 bag record -s mcap`` makes it, so
``ros2 bag play`` plays it on any ROS 2 Jazzy install.  It is written with
rosbags' :class:`~rosbags.rosbag2.Writer` (the Jazzy typestore plus the
``steer_msgs`` types registered from their ``.msg`` files) and read with
rosbags' reader; nothing here imports rclpy.

Topics (defaults; every name is configurable, see :class:`BagTopics`)
----------------------------------------------------------------------
``/road/curvature`` [1/m], ``/vehicle/lateral_error`` [m], ``/steering/torque``
[N m], ``/steering/wheel_angle`` [rad, steering wheel]
    ``steer_msgs/msg/ScalarStamped``, one message per sample, SI units,
    left positive.  Offered QoS: best effort, volatile, keep last 1000 (the
    simulator's ``SIGNAL_QOS``).
``/vehicle/speed`` [m/s], ``/vehicle/yaw_rate`` [rad/s], ``/vehicle/heading_error``
[rad], ``/vehicle/lateral_acceleration`` [m/s^2] (optional)
    The same type and QoS: where the car measured them, read into the
    table's optional columns (:data:`OPTIONAL_SIGNAL_NAMES`).
``/driver_profile/ground_truth``
    ``steer_msgs/msg/DriverProfile`` with ``source = ground_truth``: the
    parameters of the driver from its stamp on (the simulator's message
    layout).  Offered QoS: reliable, transient local, keep last 10 (the
    simulator's ``PROFILE_QOS``).

The vehicle: ``metadata.yaml``'s ``custom_data`` key ``steer.vehicle`` holds
the car as JSON (:func:`steer_model.vehicles.vehicle_to_json`), so a fit of
the bag needs no vehicle file (:attr:`BagMetadata.vehicle`).

Time: ``header.stamp`` of a sample is ``start_time_ns + round(t * 1e9)`` and
the bag's receive (log) time of every message equals its header stamp.
Reading gives ``t = (stamp - first stamp) / 1e9``, so times round-trip to the
nanosecond and values exactly.

Integrity: the writer fills in the MCAP CRC-32 checksums (chunks, data
section, summary) that rosbags leaves at zero, and the reader checks them, so
a corrupted file is an error (:class:`BagError`) rather than silently wrong
data.  :func:`write_bag` writes in a temporary directory next to the target
and renames it, so an interrupted write leaves nothing half-written.
:class:`BagRecorder` writes a recording as it comes, in place, so that a
kill at any moment leaves a readable bag: an *unfinished* ``.mcap`` (it
starts as an MCAP file but has no footer) is read up to its last complete
record, every complete chunk checked, and :attr:`BagInfo.recovered` says so;
one cut before its first complete message is "truncated" (:class:`BagError`).

API for the replay node and ``steer-fit``
------------------------------------------
- :func:`read_bag` -- the four signals on a common time base as a
  :class:`steer_model.io.SignalTable`, plus :class:`BagMetadata` (topics,
  counts, QoS, alignment, ground-truth profiles).
- :class:`BagReader` / :func:`iter_messages` -- every message in log-time
  order as :class:`BagMessage` (topic, receive time, decoded message, raw CDR
  bytes for ``Publisher.publish(bytes)``, header stamp).
- :func:`bag_info` -- topics, types, counts and offered QoS without decoding.
- :func:`write_bag` -- write a table (and ground-truth profiles) as a bag.
- :class:`BagRecorder` -- write samples and profiles as they come (``steer-record``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import re
import shutil
import struct
import sys
import tempfile
import time
import zlib
from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, List, Mapping, NamedTuple, Optional, \
    Sequence, Tuple, Union

import numpy as np
from rosbags.interfaces import MessageDefinitionFormat, Qos, QosDurability, QosHistory, \
    QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from rosbags.typesys import get_types_from_idl, get_types_from_msg, get_typestore, Stores
from steer_model.io import InputDataError, SignalTable, fsync_directory
from steer_model.parameters import VehicleParameters, identifiable_combinations, parameter_names
from steer_model.statespace import SIMPLIFIED_NMS_REFERENCE
from steer_model.vehicles import VehicleFileError, vehicle_from_json, vehicle_to_json

if sys.version_info >= (3, 14):  # pragma: no cover
    from compression import zstd as _zstd
else:
    from backports import zstd as _zstd

__all__ = [
    'BagError',
    'BagInfo',
    'BagMessage',
    'BagMetadata',
    'BagProfile',
    'BagReader',
    'BagRecorder',
    'BagTopics',
    'DEFAULT_START_TIME_NS',
    'PROFILE_QOS',
    'PROFILE_TYPE',
    'SCALAR_TYPE',
    'SIGNAL_NAMES',
    'OPTIONAL_SIGNAL_NAMES',
    'ALL_SIGNAL_NAMES',
    'VEHICLE_KEY',
    'SIGNAL_QOS',
    'TopicInfo',
    'bag_info',
    'ground_truth_profile',
    'iter_messages',
    'make_typestore',
    'msg_directory',
    'parse_topic_overrides',
    'qos_to_dict',
    'read_bag',
    'topic_name',
    'write_bag',
]

#: The four signals, in the order of :class:`steer_model.io.SignalTable`.
SIGNAL_NAMES = ('curvature', 'lateral_error', 'torque', 'wheel_angle')
#: The optional signals (speed and vehicle sensors), read where a bag has them.
OPTIONAL_SIGNAL_NAMES = ('speed', 'yaw_rate', 'heading_error', 'lateral_acceleration')
ALL_SIGNAL_NAMES = SIGNAL_NAMES + OPTIONAL_SIGNAL_NAMES
#: ``custom_data`` key of the bag's vehicle (JSON).
VEHICLE_KEY = 'steer.vehicle'
SCALAR_TYPE = 'steer_msgs/msg/ScalarStamped'
PROFILE_TYPE = 'steer_msgs/msg/DriverProfile'
STATUS_TYPE = 'steer_msgs/msg/EstimatorStatus'

#: Default header stamp of ``t = 0``: 2016-01-01T00:00:00Z (fixed, so bags are reproducible).
DEFAULT_START_TIME_NS = 1_451_606_400 * 10**9

_MCAP_MAGIC = b'\x89MCAP0\r\n'
_FOOTER_SIZE = 1 + 8 + 20        # opcode, length, summary_start, summary_offset_start, crc
_DATA_END_SIZE = 1 + 8 + 4       # opcode, length, data_section_crc
_INFINITE = QosTime(9223372036, 854775807)   # what rosbag2 records for "no deadline"


def _qos(reliability: QosReliability, durability: QosDurability, depth: int) -> Qos:
    return Qos(QosHistory.KEEP_LAST, depth, reliability, durability, _INFINITE, _INFINITE,
               QosLiveliness.AUTOMATIC, _INFINITE, False)


#: Offered QoS of the signal topics (as steer_common.qos.SIGNAL_QOS).
SIGNAL_QOS = _qos(QosReliability.BEST_EFFORT, QosDurability.VOLATILE, 1000)
#: Offered QoS of the profile topic (as steer_common.qos.PROFILE_QOS).
PROFILE_QOS = _qos(QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, 10)


class BagError(InputDataError):
    """A bag that cannot be written or read, with a message saying why.

    A :class:`ValueError` (via :class:`steer_model.io.InputDataError`), so
    the CLIs' handlers of bad input data catch it.
    """


# ---------------------------------------------------------------------------- topics

_TOPIC_RE = re.compile(r'^/?[A-Za-z_~{][A-Za-z0-9_/{}~]*$')


def topic_name(name: str) -> str:
    """Normalize a topic name to the absolute form stored in bags (``/road/curvature``)."""
    if not isinstance(name, str) or not _TOPIC_RE.match(name.strip()) \
            or '//' in name or name.strip().endswith('/'):
        raise BagError(f'invalid topic name {name!r}')
    name = name.strip()
    return name if name.startswith('/') else '/' + name


@dataclasses.dataclass(frozen=True)
class BagTopics:
    """Topic names of the signals and of the ground-truth profiles.

    Names are normalized to the absolute form (leading slash).
    """

    curvature: str = '/road/curvature'
    lateral_error: str = '/vehicle/lateral_error'
    torque: str = '/steering/torque'
    wheel_angle: str = '/steering/wheel_angle'
    ground_truth: str = '/driver_profile/ground_truth'
    speed: str = '/vehicle/speed'
    yaw_rate: str = '/vehicle/yaw_rate'
    heading_error: str = '/vehicle/heading_error'
    lateral_acceleration: str = '/vehicle/lateral_acceleration'

    def __post_init__(self):
        for field in dataclasses.fields(self):
            object.__setattr__(self, field.name, topic_name(getattr(self, field.name)))
        names = [getattr(self, f.name) for f in dataclasses.fields(self)]
        if len(set(names)) != len(names):
            raise BagError(f'topic names must differ: {", ".join(names)}')

    @classmethod
    def coerce(cls, topics: Union[None, 'BagTopics', Mapping[str, str]]) -> 'BagTopics':
        """``None`` (defaults), a :class:`BagTopics`, or a mapping of overrides."""
        if topics is None:
            return cls()
        if isinstance(topics, cls):
            return topics
        known = [f.name for f in dataclasses.fields(cls)]
        unknown = [k for k in topics if k not in known]
        if unknown:
            raise BagError(f'unknown signal name(s) {", ".join(map(repr, unknown))} '
                           f'(known: {", ".join(known)})')
        return cls(**dict(topics))

    def signals(self) -> Dict[str, str]:
        """Signal name -> topic of the four signals."""
        return {name: getattr(self, name) for name in SIGNAL_NAMES}

    def optional(self) -> Dict[str, str]:
        """Signal name -> topic of the optional signals."""
        return {name: getattr(self, name) for name in OPTIONAL_SIGNAL_NAMES}


def parse_topic_overrides(items: Iterable[str]) -> Dict[str, str]:
    """Parse ``NAME=TOPIC`` strings (``torque=/my/torque``) into :class:`BagTopics` overrides."""
    result = {}
    for item in items:
        name, sep, topic = item.partition('=')
        if not sep or not name.strip() or not topic.strip():
            known = ', '.join(f.name for f in dataclasses.fields(BagTopics))
            raise BagError(f'topic override {item!r} is not NAME=TOPIC (NAME one of {known})')
        result[name.strip()] = topic.strip()
    BagTopics.coerce(result)  # validate names and topics
    return result


def qos_to_dict(qos: Qos) -> Dict[str, Any]:
    """Convert a rosbags QoS profile to a plain dict (the v9 ``metadata.yaml`` form)."""
    def duration(value):
        return {'sec': value.sec, 'nsec': value.nsec}
    return {'history': qos.history.name.lower(), 'depth': qos.depth,
            'reliability': qos.reliability.name.lower(),
            'durability': qos.durability.name.lower(),
            'deadline': duration(qos.deadline), 'lifespan': duration(qos.lifespan),
            'liveliness': qos.liveliness.name.lower(),
            'liveliness_lease_duration': duration(qos.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': qos.avoid_ros_namespace_conventions}


# ---------------------------------------------------------------------------- types

def msg_directory() -> Path:
    """Find the directory holding ``ScalarStamped.msg`` etc. of steer_msgs.

    The installed package's share directory (ament index) first, then the
    source tree next to this package (``src/steer_msgs/msg``).
    """
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('steer_msgs')) / 'msg')
    except Exception:  # not installed, no ament index, or no ament_index_python
        pass
    here = Path(__file__).resolve()
    candidates.append(here.parents[2] / 'steer_msgs' / 'msg')
    for candidate in candidates:
        if (candidate / 'ScalarStamped.msg').is_file():
            return candidate
    raise BagError('cannot find the steer_msgs message definitions (ScalarStamped.msg); '
                   'looked in ' + ', '.join(str(c) for c in candidates))


@functools.lru_cache(maxsize=None)
def _steer_types(directory: str) -> dict:
    types = {}
    for path in sorted(Path(directory).glob('*.msg')):
        types.update(get_types_from_msg(path.read_text(encoding='utf-8'),
                                        f'steer_msgs/msg/{path.stem}'))
    return types


def make_typestore(register_steer: bool = True):
    """Make a new rosbags typestore: ROS 2 Jazzy plus (by default) the steer_msgs types."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    if register_steer:
        typestore.register(_steer_types(str(msg_directory())))
    return typestore


# ---------------------------------------------------------------------------- profiles

@dataclasses.dataclass(frozen=True)
class BagProfile:
    """A ``DriverProfile`` message from a bag (or to be written into one).

    Attributes
    ----------
    time : float
        Time [s] on the signal table's time base (``None`` before reading).
    stamp_ns : int
        ``header.stamp`` [ns].
    source, model : str
        As in the message (``ground_truth``; ``full``, ``simplified`` or
        ``salvucci-gray``, whose parameter lists are empty).
    parameter_names, values, combination_names, combination_values : tuple
    vehicle : str
        The vehicle's name ('' when the message does not say).
    reference_speed : float
        Speed [m/s] of the combinations (0 when the message does not say).
    """

    time: Optional[float]
    stamp_ns: int
    source: str
    model: str
    parameter_names: Tuple[str, ...]
    values: Tuple[float, ...]
    combination_names: Tuple[str, ...] = ()
    combination_values: Tuple[float, ...] = ()
    vehicle: str = ''
    reference_speed: float = 0.0

    @property
    def parameters(self) -> Dict[str, float]:
        """Parameter values by name."""
        return dict(zip(self.parameter_names, self.values))

    @property
    def combinations(self) -> Dict[str, float]:
        """Identifiable combinations by name."""
        return dict(zip(self.combination_names, self.combination_values))


def ground_truth_profile(driver, speed: float = 25.0, vehicle: str = '') -> BagProfile:
    """Make the ground-truth profile of a driver (no time yet), as the simulator publishes it.

    Parameters
    ----------
    driver
        A :class:`steer_model.profiles.DriverSpec`, a
        ``steer_sim.simulation.GroundTruth``, a :class:`BagProfile`, or a
        mapping of parameter values (seven names: full model, five:
        simplified).
    speed : float
        V_x [m/s] for the identifiable combinations (``G*K_p, G*K_c, K_t``;
        a simplified driver's are those of the equivalent full driver with
        the tuned reference K_r, K_t).
    vehicle : str
        The vehicle's name (a simulator ``GroundTruth`` brings its own).
    """
    if isinstance(driver, BagProfile):
        return driver
    if hasattr(driver, 'combination_names') and hasattr(driver, 'parameter_names'):
        return BagProfile(None, 0, 'ground_truth', driver.model,
                          tuple(driver.parameter_names), tuple(map(float, driver.values)),
                          tuple(driver.combination_names),
                          tuple(map(float, driver.combination_values)),
                          getattr(driver, 'vehicle', vehicle) or vehicle,
                          float(getattr(driver, 'speed', speed)))
    if hasattr(driver, 'model') and hasattr(driver, 'values'):
        model, values = driver.model, dict(driver.values)
    elif isinstance(driver, Mapping):
        values = dict(driver)
        model = 'full' if ('K_r' in values or 'K_t' in values) else 'simplified'
    else:
        raise BagError(f'cannot make a driver profile from {driver!r}')
    if model == 'salvucci-gray':
        return BagProfile(None, 0, 'ground_truth', model, (), (), vehicle=vehicle,
                          reference_speed=float(speed))
    if model not in ('full', 'simplified'):
        raise BagError(f'unknown driver model {model!r}')
    names = parameter_names(model)
    missing = [n for n in names if n not in values]
    if missing:
        raise BagError(f'{model} driver profile: missing {", ".join(missing)}')
    full = {n: float(values[n]) for n in names}
    if model == 'simplified':
        full.update(SIMPLIFIED_NMS_REFERENCE)
    combinations = identifiable_combinations(full, speed)
    return BagProfile(None, 0, 'ground_truth', model, tuple(names),
                      tuple(float(values[n]) for n in names), tuple(combinations),
                      tuple(float(v) for v in combinations.values()), vehicle, float(speed))


def _time_msg(typestore, ns: int):
    return typestore.types['builtin_interfaces/msg/Time'](sec=int(ns // 10**9),
                                                          nanosec=int(ns % 10**9))


def _header(typestore, ns: int):
    return typestore.types['std_msgs/msg/Header'](stamp=_time_msg(typestore, ns), frame_id='')


def _profile_message(typestore, profile: BagProfile, stamp_ns: int):
    n, m = len(profile.values), len(profile.combination_values)
    return typestore.types[PROFILE_TYPE](
        header=_header(typestore, stamp_ns), source=profile.source, model=profile.model,
        parameter_names=list(profile.parameter_names),
        values=np.array(profile.values, dtype=np.float64),
        standard_errors=np.zeros(n), unidentifiable=np.zeros(n, dtype=bool),
        combination_names=list(profile.combination_names),
        combination_values=np.array(profile.combination_values, dtype=np.float64),
        combination_standard_errors=np.zeros(m), vaf_torque=math.nan,
        vaf_wheel_angle=math.nan, window_start=_time_msg(typestore, stamp_ns),
        window_end=_time_msg(typestore, stamp_ns), sample_count=0, excitation_ok=False,
        fit_wall_time=0.0, fit_kind='none', identified_output='', method='',
        vaf_closed_loop_torque=math.nan, vaf_closed_loop_wheel_angle=math.nan,
        vaf_closed_loop_lateral_error=math.nan, std_inflation=1.0, vehicle=profile.vehicle,
        reference_speed=float(profile.reference_speed),
        speed_min=float(profile.reference_speed), speed_max=float(profile.reference_speed),
        determined=np.zeros(0, dtype=bool), sensors=[], excluded_samples=0,
        kind='', accumulated_s=0.0, accumulated_windows=0,
        stint_start=_time_msg(typestore, stamp_ns), change_statistic=math.nan,
        change_threshold=math.nan, change_dof=0, driver_change=False)


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


def _profile_from_message(msg, time: Optional[float] = None) -> BagProfile:
    return BagProfile(time, _stamp_ns(msg.header), msg.source, msg.model,
                      tuple(msg.parameter_names), tuple(float(v) for v in msg.values),
                      tuple(msg.combination_names),
                      tuple(float(v) for v in msg.combination_values),
                      str(getattr(msg, 'vehicle', '')),
                      float(getattr(msg, 'reference_speed', 0.0)))


# ---------------------------------------------------------------------------- MCAP checksums

def _walk_records(data, start: int, stop: int) -> Iterator[Tuple[int, int, int]]:
    """(opcode, position, content start) of the records in ``data[start:stop]``."""
    pos = start
    while pos < stop:
        if pos + 9 > stop:
            raise BagError('MCAP record header runs past the end of its section')
        opcode = data[pos]
        (length,) = struct.unpack_from('<Q', data, pos + 1)
        if pos + 9 + length > stop:
            raise BagError(f'MCAP record (opcode 0x{opcode:02x}) at offset {pos} runs past '
                           'the end of its section')
        yield opcode, pos, pos + 9
        pos += 9 + length


def _decompress(records: bytes, compression: str, size: int) -> bytes:
    if compression == '':
        return records
    if compression == 'zstd':
        return _zstd.decompress(records)
    if compression == 'lz4':
        import lz4.frame
        return lz4.frame.decompress(records)
    raise BagError(f'unsupported MCAP chunk compression {compression!r}')


def _fill_mcap_checksums(path: Path) -> None:
    """Fill in the chunk, data-section and summary CRC-32s of an MCAP file in place.

    rosbags' writer leaves them zero ("not available"); the MCAP
    specification defines them, and readers check them when non-zero.
    """
    data = bytearray(path.read_bytes())
    footer = len(data) - _FOOTER_SIZE - len(_MCAP_MAGIC)
    summary_start, summary_offset_start = struct.unpack_from('<QQ', data, footer + 9)
    data_end = None
    for opcode, pos, content in _walk_records(data, len(_MCAP_MAGIC), footer):
        if opcode == 0x06:  # chunk: times, uncompressed size, crc, compression, records
            (size,) = struct.unpack_from('<Q', data, content + 16)
            (name_length,) = struct.unpack_from('<I', data, content + 28)
            compression = bytes(data[content + 32:content + 32 + name_length]).decode()
            at = content + 32 + name_length
            (records_length,) = struct.unpack_from('<Q', data, at)
            records = bytes(data[at + 8:at + 8 + records_length])
            raw = _decompress(records, compression, size)
            struct.pack_into('<I', data, content + 24, zlib.crc32(raw))
        elif opcode == 0x0F:
            data_end = pos
            break
    if data_end is None:
        raise BagError(f'{path}: no DataEnd record (not a complete MCAP file)')
    struct.pack_into('<I', data, data_end + 9, zlib.crc32(data[:data_end]))
    if summary_start:
        struct.pack_into('<I', data, footer + 25,
                         zlib.crc32(data[summary_start:footer + 25]))
    del summary_offset_start
    with open(path, 'r+b') as handle:
        handle.write(data)


def _crc_of_range(handle, start: int, stop: int) -> int:
    handle.seek(start)
    crc = 0
    remaining = stop - start
    while remaining > 0:
        block = handle.read(min(remaining, 1 << 22))
        if not block:
            break
        crc = zlib.crc32(block, crc)
        remaining -= len(block)
    return crc


def _check_mcap_file(path: Path, label: str) -> bool:
    """Structure and checksums of an MCAP file (``BagError`` when broken).

    Returns ``True`` for a complete file, ``False`` for an unfinished one: it
    starts like an MCAP file but does not end with the MCAP end magic (what a
    recorder killed mid-write leaves, or a copy cut short); its complete
    records can be recovered (:class:`_UnfinishedMcap`).
    """
    try:
        size = path.stat().st_size
        with open(path, 'rb') as handle:
            if size == 0:
                raise BagError(f'{label}: the .mcap file is empty (0 bytes)')
            head = handle.read(len(_MCAP_MAGIC))
            if head != _MCAP_MAGIC:
                if _MCAP_MAGIC.startswith(head):
                    raise BagError(f'{label}: the .mcap file is truncated ({size} bytes)')
                raise BagError(f'{label}: not an MCAP file (the file does not start with '
                               'the MCAP magic)')
            tail_size = _FOOTER_SIZE + len(_MCAP_MAGIC)
            if size < len(_MCAP_MAGIC) + tail_size:
                return False
            handle.seek(size - tail_size)
            tail = handle.read(tail_size)
            if tail[-len(_MCAP_MAGIC):] != _MCAP_MAGIC:
                return False
            if tail[:9] != b'\x02' + struct.pack('<Q', 20):
                raise BagError(f'{label}: the .mcap file is corrupted (invalid footer)')
            summary_start, summary_offset_start, summary_crc = struct.unpack_from(
                '<QQI', tail, 9)
            footer = size - tail_size
            end_of_data = summary_start or summary_offset_start or footer
            if not (len(_MCAP_MAGIC) + _DATA_END_SIZE <= end_of_data <= footer) or (
                    summary_offset_start and not summary_start <= summary_offset_start
                    <= footer):
                raise BagError(f'{label}: the .mcap file is corrupted (invalid footer '
                               'offsets)')
            handle.seek(end_of_data - _DATA_END_SIZE)
            data_end = handle.read(_DATA_END_SIZE)
            if data_end[:9] != b'\x0f' + struct.pack('<Q', 4):
                raise BagError(f'{label}: the .mcap file is corrupted (no DataEnd record '
                               'before the summary)')
            (data_crc,) = struct.unpack_from('<I', data_end, 9)
            if data_crc and _crc_of_range(handle, 0, end_of_data - _DATA_END_SIZE) != data_crc:
                raise BagError(f'{label}: the .mcap file is corrupted (data section '
                               'checksum mismatch)')
            if summary_crc and summary_start and \
                    _crc_of_range(handle, summary_start, footer + 25) != summary_crc:
                raise BagError(f'{label}: the .mcap file is corrupted (summary checksum '
                               'mismatch)')
    except OSError as error:
        raise BagError(f'{label}: cannot read: {error.strerror or error}') from None
    return True


# ---------------------------------------------------------------------------- unfinished files

#: Largest chunk record read from an unfinished file [bytes, compressed or not].
_RECOVER_CHUNK_LIMIT = 1 << 28


class _Malformed(Exception):
    """A record of an unfinished MCAP file that cannot be parsed (internal)."""


class _Cursor:
    """Little-endian reads from one record's bytes; :class:`_Malformed` past its end."""

    def __init__(self, data, what: str):
        self.data = data
        self.pos = 0
        self.what = what

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise _Malformed(f'{self.what} runs past the end of its record')
        out = bytes(self.data[self.pos:self.pos + n])
        self.pos += n
        return out

    def u16(self) -> int:
        return struct.unpack('<H', self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack('<I', self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack('<Q', self.take(8))[0]

    def blob(self) -> bytes:
        return self.take(self.u32())

    def text(self) -> str:
        try:
            return self.blob().decode('utf-8')
        except UnicodeDecodeError:
            raise _Malformed(f'{self.what} has a string that is not UTF-8') from None

    def rest(self) -> bytes:
        return self.take(len(self.data) - self.pos)


def _decompress_bounded(records: bytes, compression: str, size: int) -> bytes:
    """Decompress a chunk's records to at most ``size`` bytes (a bomb stops there)."""
    if compression == '':
        return records
    if compression == 'zstd':
        try:
            raw = _zstd.ZstdDecompressor().decompress(records, max_length=size + 1)
        except _zstd.ZstdError as error:
            raise _Malformed(f'its zstd data cannot be decompressed ({error})') from None
    elif compression == 'lz4':
        import lz4.frame
        try:
            raw = lz4.frame.LZ4FrameDecompressor().decompress(records, max_length=size + 1)
        except RuntimeError as error:
            raise _Malformed(f'its lz4 data cannot be decompressed ({error})') from None
    else:
        raise _Malformed(f'unsupported chunk compression {compression!r}')
    return raw


class _UnfinishedMcap:
    """The complete records of an unfinished MCAP file, read in file order.

    A recorder killed mid-write leaves a file that starts with the MCAP magic
    and header and whose last record is cut (no index, no footer).  This
    reads every record up to the cut: schemas, channels and messages, inside
    chunks (decompressed, CRC-checked when the CRC is set) or not.  Damage
    within a complete record is :class:`BagError`, never silently skipped;
    the cut itself, and what follows a Data End record (an interrupted
    summary), are not read.
    """

    def __init__(self, path: Path, label: str):
        self.path = path
        self.label = label
        self.size = path.stat().st_size
        self.schemas: Dict[int, Tuple[str, str, str]] = {}
        self.channels: Dict[int, Tuple[int, str, str, bytes]] = {}
        self.counts: Dict[int, int] = {}
        self.start_time = 0
        self.end_time = 0
        self.message_count = 0
        self.data_end = len(_MCAP_MAGIC)
        self.ended_cleanly = False
        previous = None
        for channel, log_time, _ in self._walk(collect=True):
            if previous is not None and log_time < previous:
                raise BagError(f'{label}: the unfinished .mcap file has messages out of time '
                               'order (it can only be read in file order)')
            if not self.message_count:
                self.start_time = log_time
            previous = log_time
            self.end_time = log_time
            self.message_count += 1
            self.counts[channel] = self.counts.get(channel, 0) + 1

    @property
    def unread_bytes(self) -> int:
        """Bytes after the last complete record (the cut record)."""
        return self.size - self.data_end

    def _corrupted(self, pos: int, why: str) -> BagError:
        return BagError(f'{self.label}: the .mcap file is unfinished (no MCAP footer) and '
                        f'corrupted: the record at byte {pos} {why}')

    def _walk(self, collect: bool):
        """Yield (channel id, log time, data) of every complete message, in file order.

        The first pass (``collect``) reads to the cut; a later one stops where
        the first stopped (a file still being written may have grown).
        """
        limit = self.size if collect else self.data_end
        with open(self.path, 'rb') as handle:
            pos = len(_MCAP_MAGIC)
            handle.seek(pos)
            first = True
            while pos + 9 <= limit:
                head = handle.read(9)
                if len(head) < 9:
                    break
                opcode = head[0]
                (length,) = struct.unpack_from('<Q', head, 1)
                if length > limit - pos - 9:
                    break                   # the record that was being written: the cut
                if first and opcode != 0x01:
                    raise self._corrupted(pos, f'(opcode 0x{opcode:02x}) is not the MCAP '
                                          'header')
                first = False
                if opcode == 0x0F:          # Data End: the summary was being written
                    if collect:
                        (crc,) = struct.unpack('<I', handle.read(4).ljust(4, b'\0'))
                        if crc and _crc_of_range(handle, 0, pos) != crc:
                            raise self._corrupted(pos, '(Data End) has a data section '
                                                  'checksum that does not match')
                        self.data_end = self.size
                        self.ended_cleanly = True
                    return
                if opcode in (0x03, 0x04, 0x05, 0x06):
                    if length > _RECOVER_CHUNK_LIMIT:
                        raise self._corrupted(pos, f'claims {length} bytes')
                    body = handle.read(length)
                    try:
                        yield from self._record(opcode, body, collect)
                    except _Malformed as error:
                        raise self._corrupted(pos, str(error)) from None
                else:
                    handle.seek(length, 1)
                pos += 9 + length
                if collect:
                    self.data_end = pos

    def _record(self, opcode: int, body: bytes, collect: bool):
        if opcode == 0x06:
            yield from self._chunk(body, collect)
            return
        cursor = _Cursor(body, {3: 'schema', 4: 'channel', 5: 'message'}[opcode])
        if opcode == 0x03:
            key = cursor.u16()
            schema = (cursor.text(), cursor.text(), cursor.blob().decode('utf-8', 'replace'))
            if collect:
                self.schemas[key] = schema
        elif opcode == 0x04:
            key = cursor.u16()
            schema_id = cursor.u16()
            topic, encoding = cursor.text(), cursor.text()
            metadata = cursor.blob()
            if schema_id not in self.schemas:
                raise _Malformed(f'(channel {topic!r}) names schema {schema_id}, which '
                                 'comes nowhere before it')
            if collect:
                self.channels[key] = (schema_id, topic, encoding, metadata)
        else:
            if len(body) < 22:
                raise _Malformed(f'is a message of {len(body)} bytes (at least 22)')
            channel = cursor.u16()
            cursor.u32()
            log_time = cursor.u64()
            cursor.u64()
            if channel not in self.channels:
                raise _Malformed(f'is a message on channel {channel}, which comes nowhere '
                                 'before it')
            yield channel, log_time, cursor.rest()

    def _chunk(self, body: bytes, collect: bool):
        cursor = _Cursor(body, 'chunk')
        cursor.u64()
        cursor.u64()
        size = cursor.u64()
        crc = cursor.u32()
        compression = cursor.text()
        records = cursor.take(cursor.u64())
        if size > _RECOVER_CHUNK_LIMIT:
            raise _Malformed(f'is a chunk claiming {size} bytes uncompressed')
        raw = _decompress_bounded(records, compression, size)
        if len(raw) != size:
            raise _Malformed(f'is a chunk of {len(raw)} bytes that claims {size}')
        if crc and zlib.crc32(raw) != crc:
            raise _Malformed('is a chunk whose checksum does not match')
        pos = 0
        while pos < size:
            if pos + 9 > size:
                raise _Malformed('is a chunk whose last record is cut')
            opcode = raw[pos]
            (length,) = struct.unpack_from('<Q', raw, pos + 1)
            if length > size - pos - 9:
                raise _Malformed('is a chunk with a record running past its end')
            if opcode in (0x03, 0x04, 0x05):
                yield from self._record(opcode, raw[pos + 9:pos + 9 + length], collect)
            pos += 9 + length

    def messages(self, channels=None, start=None, stop=None):
        """Yield ``(channel id, log time, data)`` of the messages in file order.

        Only those of ``channels`` (ids) when given, in ``[start, stop)``.
        """
        for channel, log_time, data in self._walk(collect=False):
            if channels is not None and channel not in channels:
                continue
            if (start is not None and log_time < start) or (stop is not None
                                                            and log_time >= stop):
                continue
            yield channel, log_time, data


class _RecoveredReader:
    """What :class:`BagReader` needs of a rosbags ``Reader``, for an unfinished file."""

    def __init__(self, path: Path, label: str, document: Optional[dict]):
        from rosbags.interfaces import Connection, ConnectionExtRosbag2
        from rosbags.rosbag2.storage_mcap import get_msgdef, get_qos, Schema
        self.scan = _UnfinishedMcap(path, label)
        info = (document or {}).get('rosbag2_bagfile_information') or {}
        if not isinstance(info, dict):
            info = {}
        mode = str(info.get('compression_mode') or '').lower()
        if mode not in ('', 'none'):
            raise BagError(f'{label}: the .mcap file is unfinished and the bag uses '
                           f'{mode} compression; only storage-compressed bags are recovered')
        hashes = {}
        for entry in info.get('topics_with_message_count') or []:
            try:
                meta = entry['topic_metadata']
                hashes[(meta['name'], meta['type'])] = str(meta.get('type_description_hash')
                                                           or '')
            except (KeyError, TypeError):
                continue
        self.custom_data = _custom_mapping(info.get('custom_data'), label)
        self.connections = []
        for key, (schema_id, topic, encoding, metadata) in sorted(self.scan.channels.items()):
            name, schema_encoding, data = self.scan.schemas[schema_id]
            if encoding != 'cdr':
                raise BagError(f'{label}: topic {topic} is serialized as {encoding!r}; only '
                               'CDR is supported')
            try:
                msgdef = get_msgdef(Schema(schema_id, name, schema_encoding, data))
                qos = get_qos(metadata)
            except Exception as error:
                raise BagError(f'{label}: the unfinished .mcap file has a channel that cannot '
                               f'be read ({topic}: {_reason(error)})') from None
            self.connections.append(Connection(
                key, topic, name, msgdef, hashes.get((topic, name), ''),
                self.scan.counts.get(key, 0), ConnectionExtRosbag2(encoding, qos), None))
        self.message_count = self.scan.message_count
        self.start_time = self.scan.start_time
        self.end_time = self.scan.end_time + 1 if self.message_count else 0

    def messages(self, connections=(), start=None, stop=None):
        """Yield (connection, log time, data) as rosbags' reader does."""
        by_id = {c.id: c for c in (connections or self.connections)}
        for channel, log_time, data in self.scan.messages(set(by_id), start, stop):
            yield by_id[channel], log_time, data

    def close(self) -> None:
        """Nothing is held open between reads."""

    def note(self) -> str:
        """Say what was recovered (for the readers' warnings)."""
        scan = self.scan
        span = (scan.end_time - scan.start_time) / 1e9 if scan.message_count else 0.0
        tail = ('its summary was being written' if scan.ended_cleanly
                else f'the last {scan.unread_bytes} bytes, a record cut short, are not read')
        return (f'unfinished recording (the .mcap file has no footer: the recorder was '
                f'stopped mid-write, or the file was cut short); read the '
                f'{scan.message_count} messages ({span:.3f} s) of its complete records; '
                f'{tail}')


# ---------------------------------------------------------------------------- info

@dataclasses.dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag.

    ``qos`` is the list of offered QoS profiles as plain dicts
    (:func:`qos_to_dict`; history, depth, reliability, durability, ...).
    """

    name: str
    msgtype: str
    message_count: int
    qos: Tuple[Dict[str, Any], ...]
    type_hash: str


@dataclasses.dataclass(frozen=True)
class BagInfo:
    """What a bag holds (without decoding messages).

    Attributes
    ----------
    path : str
        The bag directory or ``.mcap`` file as given.
    storage_files : tuple of str
        The ``.mcap`` file(s) read.
    has_metadata : bool
        Whether a ``metadata.yaml`` was read (False for a bare ``.mcap``).
    start_time_ns, end_time_ns : int
        Receive time of the first and last message [ns] (0 when empty).
    message_count : int
    topics : dict
        Topic name -> :class:`TopicInfo`, in the order stored.
    custom_data : dict
        ``custom_data`` of ``metadata.yaml`` (description of the bag).
    recovered : str or None
        ``None`` for a complete bag.  For a bag whose ``.mcap`` file is
        unfinished (no footer: a recording killed mid-write, or a file cut
        short), what was recovered: its messages up to the last complete
        record are read, the counts and times are those of these messages
        (not of ``metadata.yaml``).  Readers say so (a note, a warning).
    """

    path: str
    storage_files: Tuple[str, ...]
    has_metadata: bool
    start_time_ns: int
    end_time_ns: int
    message_count: int
    topics: Dict[str, TopicInfo]
    custom_data: Dict[str, str]
    recovered: Optional[str] = None

    @property
    def duration(self) -> float:
        """Receive time of the last minus the first message [s]."""
        return (self.end_time_ns - self.start_time_ns) / 1e9

    def describe_topics(self) -> str:
        """Describe the topics as ``/a (type, N messages), ...`` for error messages."""
        if not self.topics:
            return 'none'
        return ', '.join(f'{t.name} ({t.msgtype}, {t.message_count} messages)'
                         for t in self.topics.values())


class BagMessage(NamedTuple):
    """One message of a bag.

    Attributes
    ----------
    topic : str
    log_time_ns : int
        Receive time recorded in the bag [ns] (the replay timing).
    message : object
        Decoded message (rosbags dataclass; ``None`` with ``decode=False``).
    msgtype : str
        ``pkg/msg/Type``.
    rawdata : bytes
        The serialized CDR message as stored (``rclpy`` publishers publish
        ``bytes`` as a serialized message).
    stamp_ns : int or None
        ``header.stamp`` [ns] when decoded and the message has a header.
    """

    topic: str
    log_time_ns: int
    message: Any
    msgtype: str
    rawdata: bytes
    stamp_ns: Optional[int]


def _resolve(path) -> Tuple[Path, str, List[Path], Optional[dict]]:
    """(path for rosbags, label, .mcap files to check, metadata document) or ``BagError``."""
    label = os.fspath(path)
    path = Path(path)
    if not path.exists():
        raise BagError(f'{label}: no such bag (neither a directory nor a .mcap file)')
    if path.is_dir():
        meta = path / 'metadata.yaml'
        if meta.is_file():
            files, document = _storage_files(path, meta, label)
            return path, label, files, document
        mcaps = sorted(path.glob('*.mcap'))
        if len(mcaps) == 1:
            return mcaps[0], label, mcaps, None
        if not mcaps:
            raise BagError(f'{label}: not a rosbag2 bag (no metadata.yaml and no .mcap file)')
        raise BagError(f'{label}: no metadata.yaml and {len(mcaps)} .mcap files; pass one '
                       '.mcap file')
    if path.suffix != '.mcap':
        raise BagError(f'{label}: not a bag (expected a bag directory or a .mcap file)')
    return path, label, [path], None


def _load_metadata_document(text: str):
    """Parse ``metadata.yaml`` (safe loader; libyaml's C parser when PyYAML has it).

    Not ruamel.yaml here: its pure-Python scanner is quadratic in the length
    of a flow sequence, so a damaged or hostile ``metadata.yaml`` (bench/fuzz:
    spliced files, alias bombs) took up to a second to refuse, and a normal
    one takes 45 ms against 4 ms for libyaml.  Aliases stay shared objects
    (nothing is expanded), as with ruamel.
    """
    import yaml
    return yaml.load(text, Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader))


def _storage_files(directory: Path, meta: Path, label: str) -> Tuple[List[Path], dict]:
    try:
        document = _load_metadata_document(meta.read_text(encoding='utf-8'))
        info = document['rosbag2_bagfile_information']
        names = list(info['relative_file_paths'])
        storage = info.get('storage_identifier', '')
    except OSError as error:
        raise BagError(f'{label}: cannot read metadata.yaml: {error.strerror}') from None
    except Exception as error:  # YAML errors, missing keys, wrong types
        raise BagError(f'{label}: invalid metadata.yaml ({type(error).__name__}: '
                       f'{str(error).splitlines()[0] if str(error) else error!r})') from None
    if storage != 'mcap':
        raise BagError(f'{label}: storage {storage!r}; only MCAP bags are supported')
    files = [directory / Path(str(name)).name for name in names]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise BagError(f'{label}: metadata.yaml lists {", ".join(missing)}, which '
                       'does not exist')
    return files, document


class BagReader:
    """An open bag: validated on opening, messages read in log-time order.

    Use as a context manager::

        with BagReader('bags/demo_drive_switch') as bag:
            for m in bag.messages():
                ...   # m.topic, m.log_time_ns, m.message, m.rawdata, m.stamp_ns

    Opening checks the files (truncation, checksums) and raises
    :class:`BagError`; so does reading a message that cannot be decoded.
    ``messages()`` may be called again (e.g. to loop a replay).
    """

    def __init__(self, path):
        self._source, self.label, files, self._document = _resolve(path)
        unfinished = [file for file in files
                      if not _check_mcap_file(file, self.label if len(files) == 1
                                              else f'{self.label}: {file.name}')]
        if unfinished and len(files) > 1:
            raise BagError(f'{self.label}: {unfinished[0].name} is unfinished (no MCAP footer); '
                           'an unfinished file is only read in a bag of one file')
        self._unfinished = bool(unfinished)
        self._files = files
        self._reader = None
        self.typestore = None
        self._typestores: Dict[int, object] = {}     # connections of another type version
        self.info: Optional[BagInfo] = None

    def __enter__(self) -> 'BagReader':
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        """Open the bag (``BagError`` when it cannot be read)."""
        recovered = None
        try:
            if self._unfinished:
                reader = _RecoveredReader(self._files[0], self.label, self._document)
                if not reader.message_count:
                    raise BagError(f'{self.label}: the .mcap file is truncated (unfinished, '
                                   f'{reader.scan.size} bytes: no complete message before '
                                   'the cut)')
                recovered = reader.note()
            else:
                reader = Reader(self._source)
                reader.open()
        except BagError:
            raise
        except Exception as error:
            raise BagError(f'{self.label}: cannot read the bag: {_reason(error)}') from None
        self._reader = reader
        try:
            self.typestore = make_typestore()
            topics = {}
            for conn in reader.connections:
                if not (isinstance(conn.topic, str) and isinstance(conn.msgtype, str)):
                    raise BagError(f'{self.label}: invalid metadata.yaml (a topic '
                                   f'{conn.topic!r} of type {conn.msgtype!r}: names and '
                                   'types are strings)')
                qos = tuple(qos_to_dict(q) for q in conn.ext.offered_qos_profiles)
                known = topics.get(conn.topic)
                if known is not None:     # several connections (e.g. QoS) of one topic
                    if known.msgtype != conn.msgtype:
                        raise BagError(f'{self.label}: topic {conn.topic} is recorded with '
                                       f'two types, {known.msgtype} and {conn.msgtype}')
                    qos = known.qos + tuple(q for q in qos if q not in known.qos)
                    topics[conn.topic] = dataclasses.replace(
                        known, message_count=known.message_count + conn.msgcount, qos=qos)
                    continue
                topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype, conn.msgcount, qos,
                                               conn.digest)
            count, start, end = _extent(reader)
            self.info = BagInfo(self.label, tuple(str(f) for f in self._files),
                                self._document is not None,
                                start if count else 0, end - 1 if count else 0, count, topics,
                                _custom_data(reader, self.label), recovered)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Close the bag."""
        reader, self._reader = self._reader, None
        if reader is not None:
            try:
                reader.close()
            except Exception:
                pass

    def _type_known(self, msgtype: str) -> bool:
        return msgtype in self.typestore.fielddefs

    def _register_from_bag(self, conn, typestore=None) -> None:
        """Register a type from the definition the bag carries (in ``typestore``)."""
        typestore = self.typestore if typestore is None else typestore
        definition = conn.msgdef
        if definition.format == MessageDefinitionFormat.NONE or not definition.data.strip():
            raise BagError(f'{self.label}: unknown message type {conn.msgtype} on topic '
                           f'{conn.topic} (not a ROS 2 Jazzy or steer_msgs type, and the '
                           'bag carries no definition of it)')
        try:
            if definition.format == MessageDefinitionFormat.MSG:
                types = get_types_from_msg(definition.data, conn.msgtype)
            else:
                sep = '=' * 80 + '\n'
                types = {}
                if definition.data.startswith(f'{sep}IDL: '):
                    for part in definition.data.split(sep)[1:]:
                        types.update(get_types_from_idl(part.split('\n', 1)[1]))
                else:
                    types.update(get_types_from_idl(definition.data))
            typestore.register(types)
        except Exception as error:
            raise BagError(f'{self.label}: unknown message type {conn.msgtype} on topic '
                           f'{conn.topic}, and its definition in the bag cannot be used: '
                           f'{_reason(error)}') from None

    def _prepare(self, connections) -> None:
        for conn in connections:
            if not self._type_known(conn.msgtype):
                self._register_from_bag(conn)
            elif conn.digest and conn.digest.startswith('RIHS01_'):
                ours = self.typestore.hash_rihs01(conn.msgtype)
                if ours == conn.digest:
                    continue
                # Another version of the type (e.g. a bag recorded before a field was
                # added): decode this connection with the bag's own definition.
                if conn.msgdef.format == MessageDefinitionFormat.NONE or \
                        not conn.msgdef.data.strip():
                    raise BagError(f'{self.label}: topic {conn.topic}: the bag\'s definition '
                                   f'of {conn.msgtype} differs from the installed one '
                                   f'({conn.digest} vs {ours}) and the bag does not carry it')
                own = make_typestore(register_steer=False)
                self._register_from_bag(conn, own)
                if own.hash_rihs01(conn.msgtype) != conn.digest:
                    raise BagError(f'{self.label}: topic {conn.topic}: the bag\'s definition '
                                   f'of {conn.msgtype} does not match its own hash '
                                   f'{conn.digest} (corrupted?)')
                self._typestores[conn.id] = own

    def messages(self, topics: Optional[Iterable[str]] = None, decode: bool = True,
                 start_ns: Optional[int] = None, stop_ns: Optional[int] = None,
                 check_counts: bool = True) -> Iterator[BagMessage]:
        """Messages of ``topics`` (default all) in log-time order.

        Parameters
        ----------
        topics : iterable of str, optional
            Topic names (leading slash optional); unknown names raise
            :class:`BagError` listing the bag's topics.
        decode : bool
            Decode each message (``message`` and ``stamp_ns`` filled in).
        start_ns, stop_ns : int, optional
            Receive-time window ``[start_ns, stop_ns)``.
        check_counts : bool
            After the last message, compare the number of messages per topic
            with the bag's index (``metadata.yaml`` or the MCAP statistics)
            when the whole bag was read.
        """
        if self._reader is None:
            raise BagError(f'{self.label}: the bag is not open')
        connections = list(self._reader.connections)
        if topics is not None:
            wanted = [topic_name(t) for t in topics]
            missing = [t for t in wanted if t not in self.info.topics]
            if missing:
                raise BagError(f'{self.label}: no topic {", ".join(missing)} in the bag '
                               f'(topics: {self.info.describe_topics()})')
            connections = [c for c in connections if c.topic in wanted]
        if decode:
            self._prepare(connections)
        return self._generate(connections, decode, start_ns, stop_ns, check_counts)

    def _generate(self, connections, decode, start_ns, stop_ns, check_counts):
        if not connections:
            return
        counts = {c.id: 0 for c in connections}
        label = self.label
        try:
            iterator = self._reader.messages(connections=connections, start=start_ns,
                                             stop=stop_ns)
            for conn, log_time, raw in iterator:
                counts[conn.id] += 1
                message = stamp = None
                if decode:
                    try:
                        typestore = self._typestores.get(conn.id, self.typestore)
                        message = typestore.deserialize_cdr(raw, conn.msgtype)
                    except Exception as error:
                        raise BagError(f'{label}: message {counts[conn.id]} on '
                                       f'{conn.topic} ({conn.msgtype}) cannot be decoded '
                                       f'(corrupted?): {_reason(error)}') from None
                    header = getattr(message, 'header', None)
                    if header is not None and hasattr(header, 'stamp'):
                        stamp = _stamp_ns(header)
                yield BagMessage(conn.topic, int(log_time), message, conn.msgtype,
                                 bytes(raw), stamp)
        except BagError:
            raise
        except Exception as error:
            raise BagError(f'{label}: cannot read the bag (corrupted?): '
                           f'{_reason(error)}') from None
        if check_counts and start_ns is None and stop_ns is None:
            for conn in connections:
                if counts[conn.id] != conn.msgcount:
                    where = 'metadata.yaml' if self.info.has_metadata else 'the MCAP index'
                    raise BagError(f'{label}: {where} lists {conn.msgcount} messages on '
                                   f'{conn.topic} but the bag holds {counts[conn.id]} '
                                   '(truncated or inconsistent bag)')


def _extent(reader) -> Tuple[int, int, int]:
    """(message count, first log time, last log time + 1) of the messages themselves.

    For a bag directory, rosbags takes them from ``metadata.yaml``; the
    storage files' own index is what the messages are (a damaged
    ``metadata.yaml`` saying the bag starts in 1970 would make a replay wait
    for decades), so it is used when there is one.  A wrong count per topic
    is still reported when the messages are read (``check_counts``).
    """
    parts = getattr(getattr(reader, 'storage', None), 'storages', None)
    metas = [getattr(part, 'metadata', None) for part in parts or ()]
    if metas and all(m is not None for m in metas):
        count = sum(int(m.message_count) for m in metas)
        full = [m for m in metas if m.message_count]
        if not full:
            return count, 0, 0
        return count, min(int(m.start_time) for m in full), max(int(m.end_time) for m in full)
    return int(reader.message_count), int(reader.start_time), int(reader.end_time)


def _custom_mapping(value, label: str) -> Dict[str, str]:
    """``custom_data`` of ``metadata.yaml`` as str -> str (``BagError`` unless a mapping)."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise BagError(f'{label}: invalid metadata.yaml (custom_data is a '
                       f'{type(value).__name__}, not a mapping of names to strings)')
    result = {}
    for key, item in value.items():
        if item is not None and not isinstance(item, (str, int, float, bool)):
            # never str() it: a YAML alias bomb is cheap as shared lists, not as text
            raise BagError(f'{label}: invalid metadata.yaml (custom_data {str(key)[:40]!r} is '
                           f'a {type(item).__name__}, not a string)')
        result[str(key)] = '' if item is None else str(item)
    return result


def _custom_data(reader, label: str) -> Dict[str, str]:
    if isinstance(reader, _RecoveredReader):
        return dict(reader.custom_data)
    storage = getattr(reader, 'storage', None)
    metadata = getattr(storage, 'metadata', None)
    return _custom_mapping(getattr(metadata, 'custom', None), label)


def _seconds(ns) -> str:
    """Format a stamp [ns] as exact seconds with nine decimals."""
    ns = int(ns)
    return f'{"-" if ns < 0 else ""}{abs(ns) // 10**9}.{abs(ns) % 10**9:09d}'


def _reason(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return f'{type(error).__name__}: {text[0]}' if text else type(error).__name__


def bag_info(path) -> BagInfo:
    """Topics, types, message counts and offered QoS of a bag (:class:`BagError` if bad)."""
    with BagReader(path) as bag:
        return bag.info


def iter_messages(path, topics: Optional[Iterable[str]] = None, decode: bool = True,
                  start_ns: Optional[int] = None,
                  stop_ns: Optional[int] = None) -> Iterator[BagMessage]:
    """Iterate over the messages of a bag in log-time order (see :meth:`BagReader.messages`).

    The bag is validated when the iterator is created (:class:`BagError`),
    and closed when the iteration ends.
    """
    bag = BagReader(path)
    bag.open()
    try:
        messages = bag.messages(topics, decode, start_ns, stop_ns)
    except BaseException:
        bag.close()
        raise

    def generate():
        try:
            yield from messages
        finally:
            bag.close()
    return generate()


# ---------------------------------------------------------------------------- reading

@dataclasses.dataclass(frozen=True)
class BagMetadata:
    """What :func:`read_bag` found besides the samples.

    Attributes
    ----------
    info : BagInfo
    topics : BagTopics
        The topic names read.
    time_origin_ns : int
        Header stamp [ns] of ``t = 0`` (the first aligned sample).
    alignment : str
        ``'exact'`` (all signal stamps coincide), ``'linear'`` or
        ``'nearest'`` (onto the stamps of ``time_base_topic``).
    time_base_topic : str
    dropped_samples : int
        Time-base samples outside the interval covered by every signal.
    signal_counts : dict
        Signal name -> messages read.
    ground_truth : list of BagProfile
        The profiles on ``topics.ground_truth`` (``time`` on the table's
        time base), empty when the bag has none.
    vehicle : VehicleParameters or None
        The vehicle the bag records (``custom_data`` ``steer.vehicle``).
    dropped_optional : dict
        Optional signals the bag has but the table leaves out, with why (one
        that does not cover the time of the four signals).
    """

    info: BagInfo
    topics: BagTopics
    time_origin_ns: int
    alignment: str
    time_base_topic: str
    dropped_samples: int
    signal_counts: Dict[str, int]
    ground_truth: List[BagProfile]
    vehicle: Optional[VehicleParameters] = None
    dropped_optional: Dict[str, str] = dataclasses.field(default_factory=dict)


def read_bag(path, topics: Union[None, BagTopics, Mapping[str, str]] = None, *,
             required: Sequence[str] = SIGNAL_NAMES, interpolation: str = 'linear',
             time_base: str = 'torque', min_samples: int = 2
             ) -> Tuple[SignalTable, BagMetadata]:
    """Read the signals of a bag onto a common time base.

    Parameters
    ----------
    path : path-like
        A rosbag2 directory, or a ``.mcap`` file (also a directory without
        ``metadata.yaml`` holding exactly one ``.mcap``).
    topics : BagTopics or mapping, optional
        Topic names (default :class:`BagTopics`); a mapping overrides some,
        e.g. ``{'torque': '/my/torque'}``.
    required : sequence of str
        Signals that must be present (``curvature`` and ``lateral_error``
        always are); an absent optional output is ``None`` in the table.
    interpolation : {'linear', 'nearest', 'exact'}
        How to align signals whose stamps do not coincide.  When every
        signal has the same stamps the samples are taken as they are
        (alignment ``'exact'``) whatever this says.  Otherwise the time base
        is the stamps of the ``time_base`` signal within the interval that
        every signal covers (samples outside it are dropped and counted);
        the other signals are linearly interpolated (``'linear'``) or take
        the sample nearest in time (``'nearest'``, the earlier one on a tie);
        ``'exact'`` raises :class:`BagError` instead.
    time_base : str
        The signal whose stamps are the time base (default ``torque``; the
        first required signal when it is absent).
    min_samples : int
        Fewest aligned samples accepted.

    Returns
    -------
    (SignalTable, BagMetadata)
        ``t`` [s] starts at 0 (``metadata.time_origin_ns`` is its stamp).
        The optional signals (:data:`OPTIONAL_SIGNAL_NAMES`) the bag has are
        columns of the table, aligned like the others (one that does not
        cover the four signals' time is left out: ``dropped_optional``).

    Raises
    ------
    BagError
        Missing path or metadata.yaml, truncated or corrupted file, empty
        bag, a missing topic (named, with the topics the bag has), a topic of
        the wrong type, an undecodable message, a NaN or infinite value,
        header stamps that do not increase, too few samples, an invalid
        recorded vehicle.
    """
    names = BagTopics.coerce(topics)
    if interpolation not in ('linear', 'nearest', 'exact'):
        raise BagError(f'interpolation must be linear, nearest or exact, got {interpolation!r}')
    required = tuple(dict.fromkeys(('curvature', 'lateral_error') + tuple(required)))
    unknown = [r for r in required if r not in SIGNAL_NAMES]
    if unknown or time_base not in SIGNAL_NAMES:
        raise BagError(f'unknown signal {", ".join(unknown or [time_base])} '
                       f'(signals: {", ".join(SIGNAL_NAMES)})')
    signal_topics = dict(names.signals(), **names.optional())
    with BagReader(path) as bag:
        info = bag.info
        label = bag.label
        if info.message_count == 0:
            raise BagError(f'{label}: the bag is empty (no messages; topics: '
                           f'{info.describe_topics()})')
        present = [n for n in ALL_SIGNAL_NAMES if signal_topics[n] in info.topics]
        missing = [n for n in required if n not in present]
        if missing:
            raise BagError(f'{label}: no topic {", ".join(signal_topics[n] for n in missing)} '
                           f'in the bag (topics: {info.describe_topics()})')
        for name in present:
            topic = info.topics[signal_topics[name]]
            if topic.msgtype != SCALAR_TYPE:
                raise BagError(f'{label}: topic {topic.name} has message type '
                               f'{topic.msgtype}; expected {SCALAR_TYPE}')
        truth_topic = info.topics.get(names.ground_truth)
        if truth_topic is not None and truth_topic.msgtype != PROFILE_TYPE:
            raise BagError(f'{label}: topic {truth_topic.name} has message type '
                           f'{truth_topic.msgtype}; expected {PROFILE_TYPE}')
        wanted = {signal_topics[n]: n for n in present}
        stamps = {n: [] for n in present}
        values = {n: [] for n in present}
        profiles = []
        selected = list(wanted) + ([names.ground_truth] if truth_topic is not None else [])
        for m in bag.messages(selected):
            if m.topic == names.ground_truth:
                profiles.append(_profile_from_message(m.message))
                continue
            name = wanted[m.topic]
            stamps[name].append(m.stamp_ns)
            values[name].append(m.message.value)
    arrays = {}
    for name in present:
        topic = signal_topics[name]
        s = np.array(stamps[name], dtype=np.int64)
        v = np.array(values[name], dtype=np.float64)
        if s.size == 0:
            raise BagError(f'{label}: topic {topic} has no messages')
        bad = ~np.isfinite(v)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise BagError(f'{label}: {topic}: message {i + 1} (stamp {_seconds(s[i])} s) '
                           f'has value {v[i]} (NaN or infinite values are not allowed)')
        steps = np.diff(s)
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0))
            what = 'repeats' if steps[i] == 0 else 'goes backwards'
            raise BagError(f'{label}: {topic}: time {what} at message {i + 2} (header stamp '
                           f'{_seconds(s[i + 1])} s after {_seconds(s[i])} s)')
        arrays[name] = (s, v)
    core = [n for n in present if n in SIGNAL_NAMES]
    dropped_optional = {}
    base = time_base if time_base in present else required[0]
    base_stamps = arrays[base][0]
    lo = max(arrays[n][0][0] for n in core)
    hi = min(arrays[n][0][-1] for n in core)
    for name in [n for n in present if n not in SIGNAL_NAMES]:
        s = arrays[name][0]
        if s[0] > lo or s[-1] < hi:
            dropped_optional[name] = (f'{signal_topics[name]} covers {_seconds(s[0])} .. '
                                      f'{_seconds(s[-1])} s, not the signals\' '
                                      f'{_seconds(lo)} .. {_seconds(hi)} s')
            present.remove(name)
            del arrays[name]
    if all(np.array_equal(arrays[n][0], base_stamps) for n in present):
        alignment, stamps_out, dropped = 'exact', base_stamps, 0
        columns = {n: arrays[n][1] for n in present}
    else:
        if interpolation == 'exact':
            raise BagError(f'{label}: the stamps of the signal topics do not coincide; '
                           'align them with interpolation linear or nearest')
        keep = (base_stamps >= lo) & (base_stamps <= hi)
        stamps_out = base_stamps[keep]
        dropped = int(base_stamps.size - stamps_out.size)
        alignment = interpolation
        columns = {}
        for name in present:
            s, v = arrays[name]
            if name == base:
                columns[name] = v[keep]
            elif interpolation == 'linear':
                columns[name] = np.interp((stamps_out - lo).astype(np.float64),
                                          (s - lo).astype(np.float64), v)
            else:
                right = np.clip(np.searchsorted(s, stamps_out), 1, s.size - 1) \
                    if s.size > 1 else np.zeros(stamps_out.size, dtype=np.int64)
                left = right - 1 if s.size > 1 else right
                choose_right = (s[right] - stamps_out) < (stamps_out - s[left])
                columns[name] = v[np.where(choose_right, right, left)]
    if stamps_out.size < max(min_samples, 1):
        raise BagError(f'{label}: {stamps_out.size} aligned sample(s); at least '
                       f'{max(min_samples, 1)} needed')
    origin = int(stamps_out[0])
    t = (stamps_out - origin).astype(np.float64) / 1e9
    table = SignalTable(t, columns['curvature'], columns['lateral_error'],
                        columns.get('torque'), columns.get('wheel_angle'),
                        *(columns.get(n) for n in OPTIONAL_SIGNAL_NAMES))
    truth = [dataclasses.replace(p, time=(p.stamp_ns - origin) / 1e9) for p in profiles]
    vehicle = None
    recorded = info.custom_data.get(VEHICLE_KEY)
    if recorded:
        try:
            vehicle = vehicle_from_json(recorded, f'{label}: custom_data {VEHICLE_KEY}')
        except VehicleFileError as error:
            raise BagError(str(error)) from None
        vehicle = vehicle.parameters
    metadata = BagMetadata(info, names, origin, alignment, signal_topics[base], dropped,
                           {n: int(arrays[n][0].size) for n in present}, truth, vehicle,
                           dropped_optional)
    return table, metadata


# ---------------------------------------------------------------------------- writing

def _time_to_ns(t: np.ndarray, start_time_ns: int) -> np.ndarray:
    offsets = np.rint(np.asarray(t, dtype=np.float64) * 1e9)
    stamps = [start_time_ns + int(x) for x in offsets]
    if stamps and (stamps[0] < 0 or stamps[-1] >= 2**63):
        raise BagError('header stamps out of range (start_time_ns + t must lie in '
                       '[0, 2^63) ns)')
    return np.array(stamps, dtype=np.int64)


def write_bag(path, table: SignalTable, ground_truth: Optional[Sequence[Tuple[float, Any]]]
              = None, *, start_time_ns: int = DEFAULT_START_TIME_NS,
              topics: Union[None, BagTopics, Mapping[str, str]] = None,
              signal_qos: Qos = SIGNAL_QOS, profile_qos: Qos = PROFILE_QOS,
              speed: float = 25.0, custom_data: Optional[Mapping[str, str]] = None,
              compression: bool = True, overwrite: bool = False,
              vehicle: Optional[VehicleParameters] = None) -> BagInfo:
    """Write a signal table (and ground-truth profiles) as a rosbag2 MCAP bag.

    Parameters
    ----------
    path : path-like
        The bag directory to create (its ``.mcap`` file is named after it).
    table : SignalTable
        Samples; ``torque`` and ``wheel_angle`` may be ``None`` (not written).
        Values must be finite and ``t`` strictly increasing after rounding
        to nanoseconds.
    ground_truth : sequence of (time [s], driver), optional
        Profiles on ``topics.ground_truth`` from ``time`` on (same time base
        as ``table.t``); ``driver`` is anything :func:`ground_truth_profile`
        accepts.  Written before the samples of the same stamp.
    start_time_ns : int
        Header stamp of ``t = 0`` [ns] (default 2016-01-01T00:00:00Z).
    topics : BagTopics or mapping, optional
    signal_qos, profile_qos : rosbags Qos
        Offered QoS profiles recorded in the metadata.
    speed : float
        V_x [m/s] for the profiles' identifiable combinations.
    custom_data : mapping of str to str, optional
        Stored in ``metadata.yaml`` (``custom_data``).
    compression : bool
        zstd-compress the MCAP chunks (MCAP storage compression; readable by
        ``ros2 bag`` and every MCAP reader).
    overwrite : bool
        Replace an existing bag at ``path`` (only once the new one is
        complete); otherwise an existing path is an error.
    vehicle : VehicleParameters, optional
        Recorded in ``custom_data`` (``steer.vehicle``), so the bag says which
        car drove; the optional columns of ``table`` (speed, sensors) are
        written on their topics.

    Returns
    -------
    BagInfo
        Of the bag written.
    """
    path = Path(path)
    if vehicle is not None:
        custom_data = dict(custom_data or {}, **{VEHICLE_KEY: vehicle_to_json(vehicle)})
    names = BagTopics.coerce(topics)
    if path.exists() and not overwrite:
        raise BagError(f'{path}: exists already (pass overwrite to replace it)')
    if path.exists() and not path.is_dir():
        raise BagError(f'{path}: exists and is not a directory')
    columns = {n: getattr(table, n) for n in ALL_SIGNAL_NAMES
               if getattr(table, n, None) is not None}
    t = np.asarray(table.t, dtype=np.float64)
    if t.ndim != 1 or t.size == 0:
        raise BagError('the table has no samples')
    for name, values in columns.items():
        values = np.asarray(values, dtype=np.float64)
        if values.shape != t.shape:
            raise BagError(f'{name} has {values.size} samples, t has {t.size}')
        if not np.all(np.isfinite(values)):
            i = int(np.argmax(~np.isfinite(values)))
            raise BagError(f'{name} is {values[i]} at t = {t[i]:g} s (NaN or infinite values '
                           'cannot be written)')
        columns[name] = values
    if not np.all(np.isfinite(t)):
        raise BagError('t has NaN or infinite values')
    stamps = _time_to_ns(t, int(start_time_ns))
    if np.any(np.diff(stamps) <= 0):
        i = int(np.argmax(np.diff(stamps) <= 0))
        raise BagError(f't does not increase (t = {t[i]:.9g} then {t[i + 1]:.9g} s, '
                       'at nanosecond resolution)')
    profiles = []
    for item in ground_truth or ():
        try:
            time, driver = item
        except (TypeError, ValueError):
            raise BagError(f'ground_truth entries are (time, driver) pairs, got {item!r}') \
                from None
        if not math.isfinite(float(time)):
            raise BagError(f'ground-truth time must be finite, got {time!r}')
        stamp = int(_time_to_ns(np.array([float(time)]), int(start_time_ns))[0])
        profiles.append((stamp, ground_truth_profile(
            driver, speed, vehicle.label if vehicle is not None else '')))
    profiles.sort(key=lambda item: item[0])
    for key, value in (custom_data or {}).items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise BagError(f'custom_data must map str to str, got {key!r}: {value!r}')

    parent = path.absolute().parent
    parent.mkdir(parents=True, exist_ok=True)
    workdir = Path(tempfile.mkdtemp(prefix=f'.{path.name}.', suffix='.tmp', dir=parent))
    try:
        staged = workdir / path.name
        _write_staged(staged, names, columns, stamps, profiles, signal_qos, profile_qos,
                      custom_data or {}, compression)
        previous = None
        if path.exists():
            previous = workdir / 'previous'
            os.rename(path, previous)
        try:
            os.rename(staged, path)
        except OSError:
            if previous is not None:
                os.rename(previous, path)
            raise
    except OSError as error:
        raise BagError(f'{path}: cannot write: {error.strerror or error}') from None
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    return bag_info(path)


def _write_staged(staged: Path, names: BagTopics, columns, stamps, profiles, signal_qos,
                  profile_qos, custom_data, compression) -> None:
    typestore = make_typestore()
    scalar = typestore.types[SCALAR_TYPE]
    serialize = typestore.serialize_cdr
    writer = Writer(staged, version=9, storage_plugin=StoragePlugin.MCAP)
    if compression:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    for key, value in custom_data.items():
        writer.set_custom_data(key, value)
    with writer:
        truth_conn = None
        if profiles:
            truth_conn = writer.add_connection(names.ground_truth, PROFILE_TYPE,
                                               typestore=typestore,
                                               offered_qos_profiles=[profile_qos])
        conns = [(writer.add_connection(getattr(names, n), SCALAR_TYPE, typestore=typestore,
                                        offered_qos_profiles=[signal_qos]), values)
                 for n, values in columns.items()]
        pending = list(profiles)
        for k, stamp in enumerate(stamps.tolist()):
            while pending and pending[0][0] <= stamp:
                when, profile = pending.pop(0)
                writer.write(truth_conn, when,
                             serialize(_profile_message(typestore, profile, when), PROFILE_TYPE))
            header = _header(typestore, stamp)
            for conn, values in conns:
                writer.write(conn, stamp, serialize(scalar(header=header, value=float(values[k])),
                                                    SCALAR_TYPE))
        for when, profile in pending:
            writer.write(truth_conn, when,
                         serialize(_profile_message(typestore, profile, when), PROFILE_TYPE))
    _fill_mcap_checksums(staged / f'{staged.name}.mcap')


# ---------------------------------------------------------------------------- recording

class BagRecorder:
    """Write a bag as the data come, readable after a kill at any moment.

    Unlike :func:`write_bag` (which writes a finished table to a temporary
    directory and renames it), the recorder writes straight into ``path``:

    * the ``.mcap`` file gets a chunk (zstd-compressed, with its CRC) every
      ``chunk_s`` seconds of data or ``sync_s`` seconds of wall time,
      whichever comes first, written to the operating system at once (a
      SIGKILL loses at most the pending chunk);
    * every ``sync_s`` seconds the file is fsynced and ``metadata.yaml`` is
      rewritten (temporary file, fsync, rename), so it exists from the start
      and names the topics, QoS and ``custom_data`` (its counts lag);
    * :meth:`close` writes the final ``metadata.yaml`` first, then the MCAP
      summary and footer.

    A bag whose recorder was killed therefore has a ``metadata.yaml`` and an
    unfinished ``.mcap`` (no footer), which :class:`BagReader` (and so
    :func:`read_bag`, ``steer-fit``, ``steer-fleet`` and ``replay``) reads up
    to its last complete chunk, saying so (:attr:`BagInfo.recovered`).  A
    closed recording is an ordinary, complete bag (CRCs of the chunks, the
    data section and the summary filled in).

    Parameters
    ----------
    path : path-like
        Bag directory to create (its ``.mcap`` file is named after it).
    topics : BagTopics or mapping, optional
    signals : sequence of str
        The signals recorded (``curvature`` and ``lateral_error`` at least;
        any of :data:`ALL_SIGNAL_NAMES`).
    ground_truth : bool
        Create the ground-truth profile topic (:meth:`write_profile`).
    signal_qos, profile_qos : rosbags Qos
    speed : float
        V_x [m/s] for the profiles' identifiable combinations.
    custom_data : mapping of str to str, optional
    compression : bool
        zstd-compress the chunks.
    chunk_s, sync_s : float
        Seconds of data per chunk; seconds of wall time between writes to
        disk (fsync and ``metadata.yaml``), which also bound the wall time a
        message waits in the pending chunk.
    overwrite : bool
        Replace an existing bag at ``path`` (it is removed first).
    vehicle : VehicleParameters, optional
        Recorded in ``custom_data`` (``steer.vehicle``).

    Examples
    --------
    ::

        with BagRecorder('out/drive', custom_data={'steer.driver': 'smooth'}) as bag:
            bag.write_profile(stamp, get_driver('smooth'))
            for stamp, values in samples:          # values: signal name -> float
                bag.write_sample(stamp, values)
    """

    def __init__(self, path, topics: Union[None, BagTopics, Mapping[str, str]] = None, *,
                 signals: Sequence[str] = SIGNAL_NAMES, ground_truth: bool = True,
                 signal_qos: Qos = SIGNAL_QOS, profile_qos: Qos = PROFILE_QOS,
                 speed: float = 25.0, custom_data: Optional[Mapping[str, str]] = None,
                 compression: bool = True, chunk_s: float = 1.0, sync_s: float = 1.0,
                 overwrite: bool = False, vehicle: Optional[VehicleParameters] = None):
        from mcap.writer import CompressionType, Writer as McapWriter
        from rosbags.rosbag2.metadata import dump_qos_v9
        self.path = Path(path)
        self.topics = BagTopics.coerce(topics)
        signals = tuple(dict.fromkeys(('curvature', 'lateral_error') + tuple(signals)))
        unknown = [s for s in signals if s not in ALL_SIGNAL_NAMES]
        if unknown:
            raise BagError(f'unknown signal(s) {", ".join(unknown)} (signals: '
                           f'{", ".join(ALL_SIGNAL_NAMES)})')
        self.signals = tuple(n for n in ALL_SIGNAL_NAMES if n in signals)
        if vehicle is not None:
            custom_data = dict(custom_data or {}, **{VEHICLE_KEY: vehicle_to_json(vehicle)})
        self.vehicle = vehicle
        for key, value in (custom_data or {}).items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise BagError(f'custom_data must map str to str, got {key!r}: {value!r}')
        if not (chunk_s > 0 and sync_s > 0):
            raise BagError(f'chunk_s and sync_s must be positive, got {chunk_s!r}, {sync_s!r}')
        self.custom_data = dict(custom_data or {})
        self.speed = float(speed)
        self.chunk_ns = int(chunk_s * 1e9)
        self.sync_s = float(sync_s)
        if self.path.exists() or self.path.is_symlink():
            if not overwrite:
                raise BagError(f'{self.path}: exists already (pass overwrite to replace it)')
            if not self.path.is_dir():
                raise BagError(f'{self.path}: exists and is not a directory')
            shutil.rmtree(self.path)
        self._typestore = make_typestore()
        self._dump_qos = dump_qos_v9
        try:
            self.path.mkdir(parents=True)
            self.mcap_path = self.path / f'{self.path.name}.mcap'
            self._handle = open(self.mcap_path, 'xb')
        except OSError as error:
            raise BagError(f'{self.path}: cannot create: {error.strerror or error}') from None
        self._writer = McapWriter(self._handle, chunk_size=1 << 20,
                                  compression=CompressionType.ZSTD if compression
                                  else CompressionType.NONE,
                                  enable_crcs=True, enable_data_crcs=True)
        from mcap import __version__ as mcap_version
        self._writer.start(profile='ros2',
                           library=f'steer_common.bags.BagRecorder (mcap {mcap_version})')
        self._channels: Dict[str, dict] = {}
        self._schemas: Dict[str, int] = {}
        for name in self.signals:
            self._add_channel(getattr(self.topics, name), SCALAR_TYPE, signal_qos)
        if ground_truth:
            self._add_channel(self.topics.ground_truth, PROFILE_TYPE, profile_qos)
        self._scalar = self._typestore.types[SCALAR_TYPE]
        self._last_sample = None
        self._last_log = None
        self._chunk_start = None
        self._pending = 0
        self._start = None
        self._end = None
        self._closed = False
        now = time.monotonic()
        self._last_flush = now
        self._last_sync = now
        self._write_metadata()
        os.fsync(self._handle.fileno())
        fsync_directory(self.path)
        fsync_directory(self.path.absolute().parent)

    # ---------------------------------------------------------------- set-up
    def _add_channel(self, topic: str, msgtype: str, qos: Qos) -> None:
        if msgtype not in self._schemas:
            msgdef, _ = self._typestore.generate_msgdef(msgtype, ros_version=2)
            encoding = 'ros2idl' if msgdef.startswith('=' * 80 + '\nIDL: ') else 'ros2msg'
            self._schemas[msgtype] = self._writer.register_schema(msgtype, encoding,
                                                                  msgdef.encode())
        from io import StringIO
        from ruamel.yaml import YAML
        stream = StringIO()
        yaml = YAML(typ='safe')
        yaml.default_flow_style = False
        yaml.dump(self._dump_qos([qos]), stream)
        channel = self._writer.register_channel(
            topic, 'cdr', self._schemas[msgtype],
            {'offered_qos_profiles': stream.getvalue().strip()})
        self._channels[topic] = {'id': channel, 'type': msgtype, 'qos': qos, 'count': 0,
                                 'hash': self._typestore.hash_rihs01(msgtype)}

    # ---------------------------------------------------------------- writing
    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(c['count'] for c in self._channels.values())

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'{self.path}: the recording is closed')

    def _write(self, topic: str, stamp: int, data: bytes) -> None:
        channel = self._channels[topic]
        self._writer.add_message(channel['id'], stamp, data, stamp)
        channel['count'] += 1
        self._pending += 1
        self._last_log = stamp
        if self._start is None:
            self._start = stamp
        self._end = stamp
        if self._chunk_start is None:
            self._chunk_start = stamp

    def _check_stamp(self, stamp) -> int:
        stamp = int(stamp)
        if not 0 <= stamp < 2**63:
            raise BagError(f'stamp {stamp} ns out of range [0, 2^63)')
        if self._last_log is not None and stamp < self._last_log:
            raise BagError(f'stamp {_seconds(stamp)} s before the last one written '
                           f'({_seconds(self._last_log)} s): a recording goes forward in time')
        return stamp

    def write_sample(self, stamp_ns: int, values: Mapping[str, float]) -> None:
        """Write one sample of every recorded signal with header stamp = receive time.

        ``values`` maps each recorded signal name to its value (finite);
        stamps must increase from sample to sample.
        """
        self._check_open()
        stamp = self._check_stamp(stamp_ns)
        if self._last_sample is not None and stamp <= self._last_sample:
            raise BagError(f'sample stamp {_seconds(stamp)} s does not increase (last '
                           f'{_seconds(self._last_sample)} s)')
        self._flush_before(stamp)
        row = []
        for name in self.signals:
            try:
                value = float(values[name])
            except KeyError:
                raise BagError(f'sample at {_seconds(stamp)} s has no {name}') from None
            if not math.isfinite(value):
                raise BagError(f'{name} is {value} at {_seconds(stamp)} s (NaN or infinite '
                               'values cannot be written)')
            row.append((name, value))
        header = _header(self._typestore, stamp)
        serialize = self._typestore.serialize_cdr
        for name, value in row:
            self._write(getattr(self.topics, name), stamp,
                        serialize(self._scalar(header=header, value=value), SCALAR_TYPE))
        self._last_sample = stamp
        self._maybe_flush(stamp)

    def write_profile(self, stamp_ns: int, driver) -> None:
        """Write a ground-truth ``DriverProfile`` (anything :func:`ground_truth_profile` takes)."""
        self._check_open()
        if self.topics.ground_truth not in self._channels:
            raise BagError('this recording has no ground-truth topic (ground_truth=False)')
        stamp = self._check_stamp(stamp_ns)
        self._flush_before(stamp)
        profile = ground_truth_profile(driver, self.speed,
                                       self.vehicle.label if self.vehicle is not None else '')
        data = self._typestore.serialize_cdr(_profile_message(self._typestore, profile, stamp),
                                             PROFILE_TYPE)
        self._write(self.topics.ground_truth, stamp, data)
        self._maybe_flush(stamp)

    def _flush_before(self, stamp: int) -> None:
        """Write the pending chunk before a message ``chunk_s`` or more after its first."""
        if self._chunk_start is not None and stamp - self._chunk_start >= self.chunk_ns:
            self.flush()

    def _maybe_flush(self, stamp: int) -> None:
        if time.monotonic() - self._last_flush >= self.sync_s:
            self.flush()

    def flush(self) -> None:
        """Write the pending chunk to the file now (and sync when ``sync_s`` has passed)."""
        self._check_open()
        if self._pending:
            self._writer.flush()
            self._pending = 0
            self._chunk_start = None
        now = time.monotonic()
        self._last_flush = now
        if now - self._last_sync >= self.sync_s:
            self.sync()

    def sync(self) -> None:
        """Make what is written durable: fsync the file, rewrite ``metadata.yaml``."""
        self._check_open()
        self._handle.flush()
        os.fsync(self._handle.fileno())
        self._write_metadata()
        self._last_sync = time.monotonic()

    def close(self) -> BagInfo:
        """Finish the bag (final ``metadata.yaml``, then the MCAP summary); return its info."""
        if not self._closed:
            self._closed = True
            self._write_metadata()
            self._writer.finish()
            self._handle.flush()
            os.fsync(self._handle.fileno())
            self._handle.close()
            fsync_directory(self.path)
        return bag_info(self.path)

    def __enter__(self) -> 'BagRecorder':
        return self

    def __exit__(self, *exc) -> None:
        if not self._closed:
            self.close()

    # ---------------------------------------------------------------- metadata
    def _write_metadata(self) -> None:
        from io import StringIO
        from ruamel.yaml import YAML
        count = self.message_count
        start = self._start or 0
        duration = (self._end - self._start) if count else 0
        name = self.mcap_path.name
        info = {
            'version': 9, 'storage_identifier': 'mcap', 'relative_file_paths': [name],
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': topic, 'type': c['type'],
                                    'serialization_format': 'cdr',
                                    'offered_qos_profiles': self._dump_qos([c['qos']]),
                                    'type_description_hash': c['hash']},
                 'message_count': c['count']}
                for topic, c in self._channels.items()],
            'compression_format': '', 'compression_mode': '',
            'files': [{'path': name, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration}, 'message_count': count}],
            'custom_data': self.custom_data or None,
            'ros_distro': 'jazzy',
        }
        stream = StringIO()
        yaml = YAML(typ='safe')
        yaml.default_flow_style = False
        yaml.dump({'rosbag2_bagfile_information': info}, stream)
        target = self.path / 'metadata.yaml'
        tmp = self.path / '.metadata.yaml.tmp'
        with open(tmp, 'w', encoding='utf-8') as handle:
            handle.write(stream.getvalue())
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
        fsync_directory(self.path)
