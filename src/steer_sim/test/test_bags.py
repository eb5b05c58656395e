"""Tests of steer_common.bags (bag I/O without ROS) and the steer-record CLI."""

import io
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import StoragePlugin, Writer
from steer_model.io import SignalTable, write_signal_csv
from steer_model.profiles import get_driver
from steer_common import bags
from steer_sim import record
from steer_common.bags import BagError, BagTopics, DEFAULT_START_TIME_NS, read_bag, write_bag

SIGNALS = bags.SIGNAL_NAMES


def random_table(n=500, dt=0.01, seed=0):
    """Make a table with random values (every bit matters) on t = k dt."""
    rng = np.random.default_rng(seed)
    values = rng.standard_normal((4, n)) * np.array([[1e-3], [0.5], [2.0], [0.05]])
    return SignalTable(np.arange(n) * dt, *values)


def raw_bag(path, topics, typestore=None):
    """Write a bag directly with rosbags: ``topics`` = {topic: (type, [(stamp, value)])}.

    ``value`` is a float for ScalarStamped, else raw bytes; a type given as
    ``(type, msgdef)`` is added with that definition instead of the typestore's.
    """
    typestore = typestore or bags.make_typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for topic, (msgtype, _) in topics.items():
            if isinstance(msgtype, tuple):
                msgtype, msgdef = msgtype
                conns[topic] = writer.add_connection(topic, msgtype, msgdef=msgdef,
                                                     rihs01='RIHS01_' + '0' * 64)
            else:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=typestore)
        events = sorted((stamp, i, topic, value) for topic, (_, samples) in topics.items()
                        for i, (stamp, value) in enumerate(samples))
        scalar = typestore.types[bags.SCALAR_TYPE]
        for stamp, _, topic, value in events:
            if isinstance(value, float):
                data = typestore.serialize_cdr(
                    scalar(header=bags._header(typestore, stamp), value=value), bags.SCALAR_TYPE)
            else:
                data = value
            writer.write(conns[topic], stamp, data)
    return path


def scalar_samples(stamps, values):
    return [(int(s), float(v)) for s, v in zip(stamps, values)]


def four_topics(stamps, n=None, skip=(), overrides=None):
    """Make samples of the four default topics with shared stamps (dict for raw_bag)."""
    topics = BagTopics()
    result = {}
    for k, name in enumerate(SIGNALS):
        if name in skip:
            continue
        values = np.sin(np.arange(len(stamps)) * 0.1 + k)
        result[getattr(topics, name)] = (bags.SCALAR_TYPE, scalar_samples(stamps, values))
    result.update(overrides or {})
    return result


STAMPS = DEFAULT_START_TIME_NS + np.arange(50) * 10_000_000


# ---------------------------------------------------------------------------- round trip

def test_round_trip_exact(tmp_path):
    table = random_table()
    truth = [(0.0, get_driver('smooth')), (2.5, get_driver('tight'))]
    info = write_bag(tmp_path / 'b', table, truth, custom_data={'steer.note': 'test'})
    assert info.message_count == 4 * len(table) + 2
    assert info.custom_data == {'steer.note': 'test'}
    back, meta = read_bag(tmp_path / 'b')
    for name in SIGNALS:
        assert np.array_equal(getattr(back, name), getattr(table, name)), name
    # times round-trip to the nanosecond
    assert np.array_equal(np.rint(back.t * 1e9), np.rint(table.t * 1e9))
    assert np.max(np.abs(back.t - table.t)) < 1e-12
    assert meta.alignment == 'exact' and meta.dropped_samples == 0
    assert meta.time_origin_ns == DEFAULT_START_TIME_NS
    assert meta.signal_counts == {n: len(table) for n in SIGNALS}
    assert [p.time for p in meta.ground_truth] == [0.0, 2.5]
    smooth = meta.ground_truth[0]
    assert smooth.source == 'ground_truth' and smooth.model == 'full'
    assert smooth.parameters == get_driver('smooth').values
    assert set(smooth.combinations) == {'G*K_p', 'G*K_c', 'K_t'}
    # the bare .mcap file and a directory without metadata.yaml read the same
    mcap = tmp_path / 'b' / 'b.mcap'
    back2, meta2 = read_bag(mcap)
    assert not meta2.info.has_metadata
    for name in SIGNALS:
        assert np.array_equal(getattr(back2, name), getattr(table, name))
    (tmp_path / 'b' / 'metadata.yaml').unlink()
    back3, _ = read_bag(tmp_path / 'b')
    assert np.array_equal(back3.torque, table.torque)


def test_messages_in_log_time_order_with_receive_time_equal_to_stamp(tmp_path):
    table = random_table(20)
    write_bag(tmp_path / 'b', table, [(0.0, get_driver('table-2-2'))])
    messages = list(bags.iter_messages(tmp_path / 'b'))
    assert len(messages) == 4 * 20 + 1
    assert messages[0].topic == '/driver_profile/ground_truth'   # before the samples at t=0
    assert [m.topic for m in messages[1:5]] == [getattr(BagTopics(), n) for n in SIGNALS]
    log_times = [m.log_time_ns for m in messages]
    assert log_times == sorted(log_times)
    assert all(m.stamp_ns == m.log_time_ns for m in messages)
    typestore = bags.make_typestore()
    for m in messages[1:]:
        assert typestore.deserialize_cdr(m.rawdata, m.msgtype).value == m.message.value
    # raw mode, a subset of topics, a receive-time window
    raw = list(bags.iter_messages(tmp_path / 'b', topics=['steering/torque'], decode=False))
    assert len(raw) == 20 and raw[0].message is None and raw[0].stamp_ns is None
    window = list(bags.iter_messages(tmp_path / 'b', ['/steering/torque'],
                                     start_ns=DEFAULT_START_TIME_NS + 50_000_000,
                                     stop_ns=DEFAULT_START_TIME_NS + 100_000_000))
    assert len(window) == 5
    with bags.BagReader(tmp_path / 'b') as bag:       # re-iterable (replay loop)
        assert len(list(bag.messages())) == len(list(bag.messages()))
        assert bag.info.topics['/steering/torque'].qos[0]['reliability'] == 'best_effort'
        assert bag.info.topics['/driver_profile/ground_truth'].qos[0]['durability'] == \
            'transient_local'


def test_topics_are_configurable(tmp_path):
    table = random_table(30)
    names = {'torque': 'my/torque', 'curvature': '/road/kappa'}
    write_bag(tmp_path / 'b', table, topics=names)
    info = bags.bag_info(tmp_path / 'b')
    assert '/my/torque' in info.topics and '/road/kappa' in info.topics
    back, meta = read_bag(tmp_path / 'b', topics=names)
    assert np.array_equal(back.torque, table.torque)
    assert meta.topics.torque == '/my/torque'
    with pytest.raises(BagError, match=r'no topic /steering/torque in the bag \(topics: '
                       r'.*/my/torque \(steer_msgs/msg/ScalarStamped, 30 messages\)'):
        read_bag(tmp_path / 'b', topics={'curvature': '/road/kappa'})
    assert bags.parse_topic_overrides(['torque=/x']) == {'torque': '/x'}
    with pytest.raises(BagError, match='NAME=TOPIC'):
        bags.parse_topic_overrides(['torque'])
    with pytest.raises(BagError, match='invalid topic name'):
        BagTopics(torque='bad topic')


def test_optional_outputs(tmp_path):
    table = random_table(30)
    inputs = SignalTable(table.t, table.curvature, table.lateral_error)
    write_bag(tmp_path / 'b', inputs)
    back, _ = read_bag(tmp_path / 'b', required=('curvature', 'lateral_error'))
    assert back.torque is None and np.array_equal(back.lateral_error, table.lateral_error)
    with pytest.raises(BagError, match='no topic /steering/torque, /steering/wheel_angle'):
        read_bag(tmp_path / 'b')


def test_alignment_of_unequal_stamps(tmp_path):
    topics = BagTopics()
    base = DEFAULT_START_TIME_NS + np.arange(100) * 10_000_000
    shifted = base + 5_000_000            # curvature 5 ms later, a linear ramp
    samples = four_topics(base)
    ramp = (shifted - DEFAULT_START_TIME_NS) / 1e9 * 2.0
    samples[topics.curvature] = (bags.SCALAR_TYPE, scalar_samples(shifted, ramp))
    raw_bag(tmp_path / 'b', samples)
    table, meta = read_bag(tmp_path / 'b')
    assert meta.alignment == 'linear' and meta.time_base_topic == topics.torque
    assert meta.dropped_samples == 1      # the first torque stamp precedes all curvature
    assert meta.time_origin_ns == base[1]
    assert len(table) == 99
    np.testing.assert_allclose(table.curvature, (base[1:] - DEFAULT_START_TIME_NS) / 1e9 * 2.0,
                               rtol=0, atol=1e-12)
    nearest, meta = read_bag(tmp_path / 'b', interpolation='nearest')
    assert meta.alignment == 'nearest'
    # a tie (5 ms either side) takes the earlier sample
    np.testing.assert_array_equal(nearest.curvature, ramp[:len(nearest)])
    with pytest.raises(BagError, match='stamps of the signal topics do not coincide'):
        read_bag(tmp_path / 'b', interpolation='exact')


def test_write_is_atomic_and_refuses_to_overwrite(tmp_path, monkeypatch):
    table = random_table(30)
    write_bag(tmp_path / 'b', table)
    with pytest.raises(BagError, match='exists already'):
        write_bag(tmp_path / 'b', table)

    def boom(path):
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr(bags, '_fill_mcap_checksums', boom)
    with pytest.raises(BagError, match='No space left on device'):
        write_bag(tmp_path / 'c', table)
    with pytest.raises(BagError, match='No space left on device'):
        write_bag(tmp_path / 'b', table, overwrite=True)
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['b']     # no leftovers
    assert np.array_equal(read_bag(tmp_path / 'b')[0].torque, table.torque)
    other = random_table(40, seed=3)
    write_bag(tmp_path / 'b', other, overwrite=True)
    assert np.array_equal(read_bag(tmp_path / 'b')[0].torque, other.torque)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['b']


@pytest.mark.parametrize('change, message', [
    (lambda t: t.torque.__setitem__(3, math.nan), 'torque is nan at t = 0.03 s'),
    (lambda t: t.t.__setitem__(3, t.t[2]), 't does not increase'),
])
def test_write_rejects_bad_tables(tmp_path, change, message):
    table = random_table(30)
    change(table)
    with pytest.raises(BagError, match=message):
        write_bag(tmp_path / 'b', table)
    assert not (tmp_path / 'b').exists()


# ---------------------------------------------------------------------------- bad input

@pytest.fixture(scope='module')
def good_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('good') / 'good'
    write_bag(path, random_table(2000), [(0.0, get_driver('smooth'))])
    return path


def copy_with(good_bag, tmp_path, data):
    """Copy ``good_bag`` with ``data`` as its .mcap."""
    bag = tmp_path / 'good'
    shutil.copytree(good_bag, bag)
    (bag / 'good.mcap').write_bytes(data)
    return bag


@pytest.mark.parametrize('keep', [0.3, 0.05, 8, 5, 0])
def test_truncated_mcap_without_a_complete_message(good_bag, tmp_path, keep):
    # good.mcap is one chunk (the first 44 %, then indexes): cut in it, nothing is left
    data = (good_bag / 'good.mcap').read_bytes()
    size = keep if isinstance(keep, int) else int(len(data) * keep)
    bag = copy_with(good_bag, tmp_path, data[:size])
    for path in (bag, bag / 'good.mcap'):
        with pytest.raises(BagError, match='truncated|empty'):
            read_bag(path)


def recorded_bag(path, table, chunk_s=1.0, truth=None):
    """Write ``table`` with a BagRecorder (a chunk per ``chunk_s`` of data)."""
    with bags.BagRecorder(path, chunk_s=chunk_s, sync_s=3600.0) as recorder:
        if truth is not None:
            recorder.write_profile(DEFAULT_START_TIME_NS, truth)
        for k, t in enumerate(table.t.tolist()):
            recorder.write_sample(DEFAULT_START_TIME_NS + int(np.rint(t * 1e9)),
                                  {n: getattr(table, n)[k] for n in SIGNALS})
    return path


def chunk_spans(data):
    """(start, end) byte offsets of each chunk record of a complete MCAP file."""
    spans, pos = [], 8
    while pos + 9 <= len(data):
        opcode = data[pos]
        length = int.from_bytes(data[pos + 1:pos + 9], 'little')
        if opcode == 0x0F:
            break
        if opcode == 0x06:
            spans.append((pos, pos + 9 + length))
        pos += 9 + length
    return spans


def chunk_ends(data):
    """Byte offsets just after each chunk record of a complete MCAP file."""
    return [end for _, end in chunk_spans(data)]


def test_recorder_round_trip_equals_write_bag(tmp_path):
    table = random_table(1500)
    write_bag(tmp_path / 'w', table, [(0.0, get_driver('smooth'))])
    recorded_bag(tmp_path / 'r', table, truth=get_driver('smooth'))
    a, meta_a = read_bag(tmp_path / 'w')
    b, meta_b = read_bag(tmp_path / 'r')
    for name in ('t',) + SIGNALS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert meta_b.ground_truth == meta_a.ground_truth and meta_b.info.recovered is None
    assert meta_b.info.message_count == 4 * 1500 + 1
    # a complete file with every CRC, as the mcap library checks them
    with open(tmp_path / 'r' / 'r.mcap', 'rb') as handle:
        reader = NonSeekingReader(handle, validate_crcs=True)
        assert sum(1 for _ in reader.iter_messages()) == 4 * 1500 + 1
    assert len(chunk_ends((tmp_path / 'r' / 'r.mcap').read_bytes())) == 15


def test_unfinished_mcap_is_read_up_to_its_last_complete_chunk(tmp_path):
    table = random_table(2000)
    recorded_bag(tmp_path / 'r', table, truth=get_driver('smooth'))
    full, _ = read_bag(tmp_path / 'r')
    data = (tmp_path / 'r' / 'r.mcap').read_bytes()
    ends = chunk_ends(data)
    assert len(ends) == 20
    rng = np.random.default_rng(2)
    cuts = [ends[0], ends[3] + 1, ends[7] - 1, ends[-1]] + \
        sorted(rng.integers(ends[0], len(data) - 8, 8).tolist())
    for cut in cuts:
        bag = tmp_path / f'cut_{cut}'
        shutil.copytree(tmp_path / 'r', bag)
        (bag / 'r.mcap').write_bytes(data[:cut])
        for path in (bag, bag / 'r.mcap'):
            back, meta = read_bag(path)
            complete = sum(1 for e in ends if e <= cut)      # chunks before the cut
            assert len(back) == min(100 * complete, 2000), (cut, path)
            for name in ('t',) + SIGNALS:      # exactly the first samples, nothing else
                assert np.array_equal(getattr(back, name), getattr(full, name)[:len(back)])
            assert 'unfinished recording' in meta.info.recovered
            assert meta.ground_truth[0].model == 'full'
            assert meta.info.message_count == 4 * len(back) + 1
    # the cut inside the first chunk leaves nothing
    (bag / 'r.mcap').write_bytes(data[:ends[0] - 10])
    with pytest.raises(BagError, match='truncated .*no complete message'):
        read_bag(bag)


def test_unfinished_mcap_with_damage_before_the_cut_is_an_error(tmp_path):
    table = random_table(1000)
    recorded_bag(tmp_path / 'r', table)
    data = (tmp_path / 'r' / 'r.mcap').read_bytes()
    spans = chunk_spans(data)
    cut = bytearray(data[:spans[5][1] + 100])
    start, end = spans[3]
    cut[(start + end) // 2] ^= 0x04     # inside the fourth chunk (compressed bytes)
    (tmp_path / 'x.mcap').write_bytes(bytes(cut))
    with pytest.raises(BagError, match='unfinished .* corrupted'):
        read_bag(tmp_path / 'x.mcap')


def test_recorder_refuses_bad_samples(tmp_path):
    with bags.BagRecorder(tmp_path / 'b', ground_truth=False) as recorder:
        recorder.write_sample(10**9, {n: 0.0 for n in SIGNALS})
        with pytest.raises(BagError, match='does not increase'):
            recorder.write_sample(10**9, {n: 0.0 for n in SIGNALS})
        with pytest.raises(BagError, match='NaN or infinite'):
            recorder.write_sample(2 * 10**9, {**{n: 0.0 for n in SIGNALS}, 'torque': math.nan})
        with pytest.raises(BagError, match='has no wheel_angle'):
            recorder.write_sample(3 * 10**9, {'curvature': 0.0, 'lateral_error': 0.0,
                                              'torque': 0.0})
        with pytest.raises(BagError, match='no ground-truth topic'):
            recorder.write_profile(4 * 10**9, get_driver('smooth'))
    with pytest.raises(BagError, match='exists already'):
        bags.BagRecorder(tmp_path / 'b')
    info = bags.bag_info(tmp_path / 'b')       # the refused samples are not in it
    assert info.message_count == 4 and info.recovered is None


def test_corrupted_bytes_anywhere(good_bag, tmp_path):
    data = (good_bag / 'good.mcap').read_bytes()
    rng = np.random.default_rng(5)
    positions = sorted(set(rng.integers(0, len(data) - 8, 40).tolist())
                       | {0, 10, 40, len(data) // 2, len(data) - 50, len(data) - 30,
                          len(data) - 20})
    bag = copy_with(good_bag, tmp_path, data)
    for pos in positions:
        corrupted = bytearray(data)
        corrupted[pos] ^= 0x10
        (bag / 'good.mcap').write_bytes(bytes(corrupted))
        with pytest.raises(BagError, match='corrupted|truncated|not an MCAP file') as error:
            read_bag(bag)
        assert str(error.value).startswith(str(bag)), pos
    # a damaged end magic makes the file "unfinished": read to its Data End record, whose
    # data-section CRC vouches for every byte before it
    corrupted = bytearray(data)
    corrupted[len(data) - 3] ^= 0x10
    (bag / 'good.mcap').write_bytes(bytes(corrupted))
    back, meta = read_bag(bag)
    assert len(back) == 2000 and 'its summary was being written' in meta.info.recovered
    corrupted[len(data) // 2] ^= 0x10
    (bag / 'good.mcap').write_bytes(bytes(corrupted))
    with pytest.raises(BagError, match='unfinished .* corrupted'):
        read_bag(bag)
    # a whole block of garbage in the middle
    corrupted = bytearray(data)
    corrupted[len(data) // 3:len(data) // 3 + 64] = bytes(range(64))
    (bag / 'good.mcap').write_bytes(bytes(corrupted))
    with pytest.raises(BagError, match='corrupted'):
        read_bag(bag)


def test_missing_paths(good_bag, tmp_path):
    with pytest.raises(BagError, match='no such bag'):
        read_bag(tmp_path / 'nothing')
    (tmp_path / 'empty_dir').mkdir()
    with pytest.raises(BagError, match=r'not a rosbag2 bag \(no metadata.yaml and no .mcap'):
        read_bag(tmp_path / 'empty_dir')
    bag = tmp_path / 'nomcap'
    shutil.copytree(good_bag, bag)
    (bag / 'good.mcap').unlink()
    with pytest.raises(BagError, match='metadata.yaml lists good.mcap, which does not exist'):
        read_bag(bag)
    two = tmp_path / 'two'
    two.mkdir()
    for name in ('a.mcap', 'b.mcap'):
        shutil.copy(good_bag / 'good.mcap', two / name)
    with pytest.raises(BagError, match='no metadata.yaml and 2 .mcap files'):
        read_bag(two)
    text = tmp_path / 'x.txt'
    text.write_text('hello')
    with pytest.raises(BagError, match='not a bag'):
        read_bag(text)
    fake = tmp_path / 'x.mcap'
    fake.write_text('hello, not an mcap file at all' * 3)
    with pytest.raises(BagError, match='not an MCAP file'):
        read_bag(fake)


def test_bad_metadata_yaml(good_bag, tmp_path):
    bag = tmp_path / 'bad'
    shutil.copytree(good_bag, bag)
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed\n')
    with pytest.raises(BagError, match='invalid metadata.yaml'):
        read_bag(bag)
    # a metadata.yaml whose counts disagree with the .mcap (e.g. a shortened bag)
    text = (good_bag / 'metadata.yaml').read_text().replace('message_count: 2000',
                                                            'message_count: 2001', 1)
    (bag / 'metadata.yaml').write_text(text)
    with pytest.raises(BagError, match=r'metadata.yaml lists 2001 messages on /\S+ but the '
                       'bag holds 2000'):
        read_bag(bag)


def test_empty_bags(tmp_path):
    raw_bag(tmp_path / 'none', {})
    with pytest.raises(BagError, match=r'the bag is empty \(no messages; topics: none\)'):
        read_bag(tmp_path / 'none')
    raw_bag(tmp_path / 'nomsgs', four_topics([]))
    with pytest.raises(BagError, match='the bag is empty'):
        read_bag(tmp_path / 'nomsgs')
    raw_bag(tmp_path / 'onempty', four_topics(STAMPS, overrides={
        '/steering/torque': (bags.SCALAR_TYPE, [])}))
    with pytest.raises(BagError, match='topic /steering/torque has no messages'):
        read_bag(tmp_path / 'onempty')


def test_missing_topic_named_with_the_topics_present(tmp_path):
    raw_bag(tmp_path / 'b', four_topics(STAMPS, skip=('wheel_angle',)))
    with pytest.raises(BagError, match=r'no topic /steering/wheel_angle in the bag \(topics: '
                       r'/road/curvature \(steer_msgs/msg/ScalarStamped, 50 messages\), '):
        read_bag(tmp_path / 'b')


def test_wrong_and_unknown_types(tmp_path):
    typestore = bags.make_typestore()
    f64 = typestore.types['std_msgs/msg/Float64']
    raw = typestore.serialize_cdr(f64(data=1.0), 'std_msgs/msg/Float64')
    raw_bag(tmp_path / 'wrong', four_topics(STAMPS, overrides={
        '/steering/torque': ('std_msgs/msg/Float64', [(int(STAMPS[0]), raw)])}))
    with pytest.raises(BagError, match='topic /steering/torque has message type '
                       'std_msgs/msg/Float64; expected steer_msgs/msg/ScalarStamped'):
        read_bag(tmp_path / 'wrong')
    # a type nobody knows, without a definition in the bag
    raw_bag(tmp_path / 'unknown', four_topics(STAMPS, overrides={
        '/other': (('acme_msgs/msg/Mystery', ''), [(int(STAMPS[0]), b'\x00\x01\x00\x00')])}))
    read_bag(tmp_path / 'unknown')        # the signals are fine; /other is not read
    with pytest.raises(BagError, match='unknown message type acme_msgs/msg/Mystery on topic '
                       '/other'):
        list(bags.iter_messages(tmp_path / 'unknown'))
    raw_only = list(bags.iter_messages(tmp_path / 'unknown', ['/other'], decode=False))
    assert raw_only[0].rawdata == b'\x00\x01\x00\x00'
    # an unknown type whose definition the bag carries is decoded with it
    raw_bag(tmp_path / 'defined', {'/other': (('acme_msgs/msg/Known', 'float64 x\n'), [
        (int(STAMPS[0]), b'\x00\x01\x00\x00' + np.float64(2.5).tobytes())])})
    (message,) = bags.iter_messages(tmp_path / 'defined')
    assert message.message.x == 2.5
    # a signal topic of an unknown type
    raw_bag(tmp_path / 'unknown_signal', four_topics(STAMPS, overrides={
        '/steering/torque': (('acme_msgs/msg/Mystery', ''), [(int(STAMPS[0]), b'\x00')])}))
    with pytest.raises(BagError, match='topic /steering/torque has message type '
                       'acme_msgs/msg/Mystery'):
        read_bag(tmp_path / 'unknown_signal')


def test_a_bag_with_an_older_profile_definition_is_read_with_its_own(tmp_path):
    # Bags recorded before DriverProfile gained its method fields carry the older
    # definition (and its hash): the ground truth decodes with that definition.
    from rosbags.typesys import get_types_from_msg
    current = (bags.msg_directory() / 'DriverProfile.msg').read_text()
    older = current[:current.index('string identified_output')] + 'string identified_output\n'
    old_store = bags.make_typestore(register_steer=False)
    old_store.register(get_types_from_msg(older, bags.PROFILE_TYPE))
    old_type = old_store.types[bags.PROFILE_TYPE]
    time_type = old_store.types['builtin_interfaces/msg/Time']
    profile = old_type(
        header=bags._header(old_store, int(STAMPS[0])), source='ground_truth', model='full',
        parameter_names=['K_p'], values=np.array([0.5]), standard_errors=np.zeros(1),
        unidentifiable=np.zeros(1, dtype=bool), combination_names=[],
        combination_values=np.zeros(0), combination_standard_errors=np.zeros(0),
        vaf_torque=math.nan, vaf_wheel_angle=math.nan,
        window_start=time_type(sec=0, nanosec=0), window_end=time_type(sec=0, nanosec=0),
        sample_count=0, excitation_ok=False, fit_wall_time=0.0, fit_kind='none',
        identified_output='')
    raw = old_store.serialize_cdr(profile, bags.PROFILE_TYPE)
    path = tmp_path / 'older'
    typestore = bags.make_typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection('/driver_profile/ground_truth', bags.PROFILE_TYPE,
                                     msgdef=older, rihs01=old_store.hash_rihs01(
                                         bags.PROFILE_TYPE))
        signals = {name: writer.add_connection(getattr(BagTopics(), name), bags.SCALAR_TYPE,
                                               typestore=typestore) for name in SIGNALS}
        scalar = typestore.types[bags.SCALAR_TYPE]
        writer.write(conn, int(STAMPS[0]), raw)
        for k, stamp in enumerate(STAMPS):
            for name, signal_conn in signals.items():
                writer.write(signal_conn, int(stamp), typestore.serialize_cdr(
                    scalar(header=bags._header(typestore, int(stamp)), value=float(k)),
                    bags.SCALAR_TYPE))
    assert old_store.hash_rihs01(bags.PROFILE_TYPE) != typestore.hash_rihs01(bags.PROFILE_TYPE)
    table, metadata = read_bag(path)
    assert len(table) == len(STAMPS)
    (truth,) = metadata.ground_truth
    assert truth.parameter_names == ('K_p',) and truth.values == (0.5,)


def test_nan_and_time_going_backwards(tmp_path):
    values = [(int(s), 1.0) for s in STAMPS]
    values[7] = (values[7][0], math.nan)
    raw_bag(tmp_path / 'nan', four_topics(STAMPS, overrides={
        '/vehicle/lateral_error': (bags.SCALAR_TYPE, values)}))
    with pytest.raises(BagError, match=r'/vehicle/lateral_error: message 8 \(stamp '
                       r'1451606400.070000000 s\) has value nan'):
        read_bag(tmp_path / 'nan')
    # header stamps that go backwards although the receive times increase
    typestore = bags.make_typestore()
    scalar = typestore.types[bags.SCALAR_TYPE]
    samples = []
    for k, stamp in enumerate(STAMPS):
        header_ns = int(stamp) if k != 10 else int(STAMPS[5])
        samples.append((int(stamp), typestore.serialize_cdr(
            scalar(header=bags._header(typestore, header_ns), value=0.0), bags.SCALAR_TYPE)))
    raw_bag(tmp_path / 'back', four_topics(STAMPS, overrides={
        '/steering/torque': (bags.SCALAR_TYPE, samples)}))
    with pytest.raises(BagError, match=r'/steering/torque: time goes backwards at message 11'):
        read_bag(tmp_path / 'back')
    repeated = [(int(STAMPS[k]), typestore.serialize_cdr(
        scalar(header=bags._header(typestore, int(STAMPS[min(k, 48)])), value=0.0),
        bags.SCALAR_TYPE)) for k in range(50)]
    raw_bag(tmp_path / 'repeat', four_topics(STAMPS, overrides={
        '/steering/torque': (bags.SCALAR_TYPE, repeated)}))
    with pytest.raises(BagError, match='time repeats at message 50'):
        read_bag(tmp_path / 'repeat')


def test_undecodable_message(tmp_path):
    raw_bag(tmp_path / 'b', four_topics(STAMPS, overrides={
        '/steering/torque': (bags.SCALAR_TYPE, [(int(STAMPS[0]), b'\x00\x01\x00\x00\x01')])}))
    with pytest.raises(BagError, match=r'message 1 on /steering/torque .* cannot be decoded'):
        read_bag(tmp_path / 'b')


# ---------------------------------------------------------------------------- checksums

def test_checksums_agree_with_the_mcap_library(good_bag, tmp_path):
    # our CRCs pass the mcap library's validation (chunks and data section) ...
    with open(good_bag / 'good.mcap', 'rb') as handle:
        reader = NonSeekingReader(handle, validate_crcs=True,
                                  decoder_factories=[DecoderFactory()])
        assert sum(1 for _ in reader.iter_decoded_messages()) == 4 * 2000 + 1
    # ... and a file from the mcap library's writer (which computes all CRCs) passes ours
    from mcap.writer import Writer as McapWriter
    buffer = io.BytesIO()
    writer = McapWriter(buffer)
    writer.start(profile='ros2', library='test')
    schema = writer.register_schema('std_msgs/msg/Float64', 'ros2msg', b'float64 data')
    channel = writer.register_channel('/x', 'cdr', schema)
    for k in range(10):
        writer.add_message(channel, k, b'\x00\x01\x00\x00' + np.float64(k).tobytes(), k)
    writer.finish()
    data = buffer.getvalue()
    assert data[-37 + 25:-37 + 29] != b'\x00\x00\x00\x00'      # a summary CRC is present
    (tmp_path / 'x.mcap').write_bytes(data)
    bags._check_mcap_file(tmp_path / 'x.mcap', 'x')
    assert len(list(bags.iter_messages(tmp_path / 'x.mcap'))) == 10


def test_type_hashes_match_the_generated_interfaces():
    """The hashes rosbags computes are the ones rosidl generated (recorded by ros2 bag)."""
    repo = Path(__file__).resolve().parents[3]
    candidates = [bags.msg_directory(), repo / 'install' / 'steer_msgs' / 'share' / 'steer_msgs'
                  / 'msg']
    generated = [d for d in candidates if (d / 'ScalarStamped.json').is_file()]
    if not generated:
        pytest.skip('steer_msgs is not built (no rosidl type description JSON)')
    typestore = bags.make_typestore()
    for name in ('ScalarStamped', 'DriverProfile', 'EstimatorStatus'):
        text = (generated[0] / f'{name}.json').read_text()
        assert typestore.hash_rihs01(f'steer_msgs/msg/{name}') in text, name


# ---------------------------------------------------------------------------- simulation

def test_closed_loop_recording_matches_the_batch_simulation():
    from steer_model.datasets import closed_loop_run
    table, truth = record.simulate_closed_loop('smooth', 'curvy-road', 10.0, 0.01, 3, 0.2)
    reference = closed_loop_run('smooth', 'curvy-road', 10.0, 0.01, 3, 0.2)
    for name in ('t',) + SIGNALS:
        np.testing.assert_allclose(getattr(table, name), getattr(reference, name),
                                   rtol=1e-9, atol=1e-12)
    assert [t for t, _ in truth] == [0.0]
    table, truth = record.simulate_closed_loop('smooth', 'curvy-road', 2.0, 0.01, 0, 0.0,
                                               1.0, 'tight')
    assert [t for t, _ in truth] == [0.0, 1.0]
    assert truth[1][1].parameter_names and truth[1][1].values[0] == 0.6


# ---------------------------------------------------------------------------- CLI

def run_cli(capsys, *argv):
    code = record.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_sources(tmp_path, capsys):
    table = random_table(100)
    write_signal_csv(tmp_path / 'in.csv', table)
    code, out, err = run_cli(capsys, tmp_path / 'csv', '--csv', tmp_path / 'in.csv')
    assert code == 0 and err == '' and 'wrote' in out
    back, meta = read_bag(tmp_path / 'csv')
    np.testing.assert_allclose(back.torque, table.torque, rtol=1e-9)   # CSV has 10 digits
    assert meta.ground_truth == [] and meta.info.custom_data['steer.source'] == 'csv'

    code, out, err = run_cli(capsys, tmp_path / 'ident', '--ident', '--driver',
                             'table-3-3-set-2', '--duration', 5)
    assert code == 0, err
    back, meta = read_bag(tmp_path / 'ident')
    assert len(back) == 500 and meta.ground_truth[0].model == 'simplified'

    code, out, err = run_cli(capsys, tmp_path / 'closed', '--driver', 'smooth', '--scenario',
                             'curvy-road', '--duration', 3, '--remnant', 0.2, '--switch-at', 1.5,
                             '--switch-driver', 'tight', '--start-time', '100.5',
                             '--topic', 'torque=/t', '--no-compression')
    assert code == 0, err
    back, meta = read_bag(tmp_path / 'closed', topics={'torque': '/t'})
    assert meta.time_origin_ns == 100_500_000_000
    assert [p.time for p in meta.ground_truth] == [0.0, 1.5]


@pytest.mark.parametrize('argv, message', [
    ([], 'give a source'),
    (['--csv', 'missing.csv'], 'missing.csv: no such file'),
    (['--driver', 'table-2-2'], 'not closed-loop stable'),
    (['--driver', 'nobody'], "unknown driver 'nobody'"),
    (['--driver', 'smooth', '--scenario', 'moon'], "unknown scenario 'moon'"),
    (['--driver', 'smooth', '--duration', '-1'], '--duration must be positive'),
    (['--ident', '--driver', 'salvucci-gray'], 'closed-loop model'),
    (['--driver', 'smooth', '--switch-at', '5'], 'go together'),
    (['--driver', 'smooth', '--topic', 'compass=/v'], "unknown signal name"),
    (['--driver', 'smooth', '--dt', 'x'], "invalid float value"),
    (['--bogus'], 'unrecognized arguments'),
])
def test_cli_bad_input(tmp_path, capsys, argv, message):
    code, out, err = run_cli(capsys, tmp_path / 'b', *argv)
    assert code == 2
    assert err.count('\n') == 1 and err.startswith('steer-record: error: ')
    assert message in err
    assert not (tmp_path / 'b').exists()
    assert [p.name for p in tmp_path.iterdir()] == []


def test_cli_refuses_to_overwrite(tmp_path, capsys):
    write_signal_csv(tmp_path / 'in.csv', random_table(10))
    assert run_cli(capsys, tmp_path / 'b', '--csv', tmp_path / 'in.csv')[0] == 0
    code, _, err = run_cli(capsys, tmp_path / 'b', '--csv', tmp_path / 'in.csv')
    assert code == 2 and 'exists already' in err
    assert run_cli(capsys, tmp_path / 'b', '--csv', tmp_path / 'in.csv', '--force')[0] == 0


def test_cli_process_exit_codes(tmp_path):
    import steer_model
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(Path(bags.__file__).parents[1]), str(Path(steer_model.__file__).parents[1])]
        + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    (tmp_path / 'in.csv').write_text('t,curvature,lateral_error\n0,0,0\n1,0,nan\n')
    bad = subprocess.run([sys.executable, '-m', 'steer_sim.record', str(tmp_path / 'c'),
                          '--csv', str(tmp_path / 'in.csv')], env=env,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2, bad.stderr
    assert bad.stderr.count('\n') == 1 and 'Traceback' not in bad.stderr
    assert 'NaN or infinite values are not allowed' in bad.stderr
    assert not (tmp_path / 'c').exists()


def test_cli_help(capsys):
    code, out, _ = run_cli(capsys, '--help')
    assert code == 0
    for text in ('--ident', '--csv', '--switch-driver', '/steering/torque', 'table-3-3-set-5',
                 'exit code 2'):
        assert text in out


# ---------------------------------------------------------------------------- fuzz findings

def test_metadata_topic_type_that_is_not_a_string_is_invalid_metadata(good_bag, tmp_path):
    # found by bench/fuzz_inputs.py: "type: [1, 2]" in metadata.yaml reached replay as a
    # list (AttributeError: 'list' object has no attribute 'split')
    bag = tmp_path / 'typed'
    shutil.copytree(good_bag, bag)
    meta = bag / 'metadata.yaml'
    meta.write_text(meta.read_text().replace('type: steer_msgs/msg/ScalarStamped',
                                             'type: [1, 2]', 1))
    with pytest.raises(BagError, match=r'invalid metadata.yaml \(a topic .* of type \[1, 2\]'):
        bags.bag_info(bag)


def test_the_bag_extent_comes_from_the_mcap_index_not_metadata_yaml(good_bag, tmp_path):
    # found by bench/fuzz_inputs.py: "nanoseconds_since_epoch: -1" in metadata.yaml made
    # replay schedule the first message 46 years after the start (a hang)
    bag = tmp_path / 'dated'
    shutil.copytree(good_bag, bag)
    meta = bag / 'metadata.yaml'
    meta.write_text(meta.read_text().replace(f'nanoseconds_since_epoch: {DEFAULT_START_TIME_NS}',
                                             'nanoseconds_since_epoch: -1'))
    assert 'nanoseconds_since_epoch: -1' in meta.read_text()
    info = bags.bag_info(bag)
    assert info.start_time_ns == DEFAULT_START_TIME_NS
    assert info.end_time_ns == DEFAULT_START_TIME_NS + 1999 * 10_000_000
    assert info.message_count == 4 * 2000 + 1


@pytest.mark.parametrize('value', ['[1]', '"text"', '42'])
def test_custom_data_that_is_not_a_mapping_is_invalid_metadata(good_bag, tmp_path, value):
    # found by bench/fuzz_inputs.py: "custom_data: [1]" was a TypeError out of every reader
    bag = tmp_path / 'custom'
    shutil.copytree(good_bag, bag)
    meta = bag / 'metadata.yaml'
    text = meta.read_text()
    assert 'custom_data: null' in text
    meta.write_text(text.replace('custom_data: null', f'custom_data: {value}'))
    with pytest.raises(BagError, match=r'invalid metadata.yaml \(custom_data is a \w+, not a '
                       'mapping'):
        read_bag(bag)
    # the same metadata.yaml beside an unfinished .mcap (the recovery path)
    data = (bag / 'good.mcap').read_bytes()
    (bag / 'good.mcap').write_bytes(data[:len(data) - 100])
    with pytest.raises(BagError, match='custom_data is a'):
        read_bag(bag)
    meta.write_text(text.replace('custom_data: null', 'custom_data: {steer.driver_id: 7}'))
    assert bags.bag_info(bag).custom_data == {'steer.driver_id': '7'}


def test_a_yaml_alias_bomb_in_custom_data_is_refused_at_once(good_bag, tmp_path):
    # found by bench/fuzz_inputs.py: nine levels of aliases (9^8 strings when expanded) in
    # custom_data hung every reader once the values were turned into text
    bag = tmp_path / 'laughs'
    shutil.copytree(good_bag, bag)
    meta = bag / 'metadata.yaml'
    lines = ['  custom_data:', '    a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    lines += [f'    {chr(97 + k)}: &{chr(97 + k)} [' + ','.join([f'*{chr(96 + k)}'] * 9) + ']'
              for k in range(1, 9)]
    meta.write_text(meta.read_text().replace('  custom_data: null\n', '\n'.join(lines) + '\n'))
    started = time.perf_counter()
    with pytest.raises(BagError, match=r"custom_data 'a' is a \w+, not a string"):
        read_bag(bag)
    assert time.perf_counter() - started < 10
