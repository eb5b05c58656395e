"""The shipped bags under bags/: readable by rosbags and mcap, consistent, current."""

import importlib.util
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
from ruamel.yaml import YAML
from steer_common.bags import (BagTopics, iter_messages, OPTIONAL_SIGNAL_NAMES, read_bag,
                               SIGNAL_NAMES)

REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / 'bags'


def load_make_bags():
    spec = importlib.util.spec_from_file_location('make_bags', REPO / 'tools' / 'make_bags.py')
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault('make_bags', module)   # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


make_bags = load_make_bags()
SHIPPED = sorted(p.parent.name for p in BAGS.glob('*/metadata.yaml'))


def metadata_counts(bag: Path) -> Counter:
    info = YAML(typ='safe').load((bag / 'metadata.yaml').read_text())
    info = info['rosbag2_bagfile_information']
    counts = Counter({t['topic_metadata']['name']: t['message_count']
                      for t in info['topics_with_message_count']})
    assert sum(counts.values()) == info['message_count']
    return counts


def test_the_catalog_is_shipped():
    assert SHIPPED == sorted(make_bags.CATALOG)
    assert any('step1' in name for name in SHIPPED)
    assert len([n for n in SHIPPED if n.startswith('thesis_simplified_set-')]) == 5
    for name in SHIPPED:
        files = sorted(p.name for p in (BAGS / name).iterdir())
        assert files == sorted(['metadata.yaml', f'{name}.mcap'])
        assert (BAGS / name / f'{name}.mcap').stat().st_size < 4e6      # a few MB at most


@pytest.mark.parametrize('name', SHIPPED)
def test_shipped_bag_reads_with_anyreader_and_mcap(name):
    bag = BAGS / name
    expected = metadata_counts(bag)
    counts = Counter()
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection, _, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            assert message.header.stamp is not None
            counts[connection.topic] += 1
    assert counts == expected
    counts = Counter()
    with open(bag / f'{name}.mcap', 'rb') as handle:
        reader = NonSeekingReader(handle, validate_crcs=True,
                                  decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages():
            assert decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec == \
                message.log_time
            counts[channel.topic] += 1
    assert counts == expected


@pytest.mark.parametrize('name', SHIPPED)
def test_shipped_bag_reads_with_read_bag(name):
    table, meta = read_bag(BAGS / name)
    spec = make_bags.CATALOG[name]
    assert meta.alignment == 'exact'
    assert len(table) == round(spec.duration / make_bags.DT)
    assert np.allclose(np.diff(table.t), make_bags.DT, rtol=0, atol=1e-9)
    recorded = SIGNAL_NAMES + (OPTIONAL_SIGNAL_NAMES if spec.sensors else ())
    assert meta.signal_counts == {n: len(table) for n in recorded}
    assert meta.ground_truth and meta.ground_truth[0].time == 0.0
    assert meta.info.custom_data['steer.bag'] == name
    # the car is recorded: a fit needs no vehicle file
    assert meta.vehicle is not None and meta.vehicle.label == spec.vehicle
    assert meta.ground_truth[0].vehicle == spec.vehicle
    if spec.switch:
        assert [p.time for p in meta.ground_truth] == [0.0, spec.switch[0]]
    topics = BagTopics()
    optional = set(topics.optional().values()) if spec.sensors else set()
    assert set(meta.info.topics) == (set(topics.signals().values()) | {topics.ground_truth}
                                     | optional)
    assert table.sensors == (OPTIONAL_SIGNAL_NAMES if spec.sensors else ())


def test_readme_is_current():
    assert (BAGS / 'README.md').read_text(encoding='utf-8') == make_bags.readme_text(BAGS)


def decoded(bag: Path):
    """(topic, log time, stamp, value or profile values) of every message."""
    rows = []
    for m in iter_messages(bag):
        if hasattr(m.message, 'value'):
            rows.append((m.topic, m.log_time_ns, m.stamp_ns, m.message.value))
        else:
            rows.append((m.topic, m.log_time_ns, m.stamp_ns,
                         tuple(m.message.values) + tuple(m.message.combination_values)))
    return rows


def test_make_bags_output_is_current(tmp_path):
    """Regenerate the step-1 bag and compare its decoded messages with the shipped one."""
    spec = make_bags.CATALOG['thesis_step1_table-2-2']
    fresh = make_bags.make_bag(spec, tmp_path)
    shipped = BAGS / spec.name
    assert (fresh / 'metadata.yaml').read_text() == (shipped / 'metadata.yaml').read_text()
    new, old = decoded(fresh), decoded(shipped)
    assert [r[:3] for r in new] == [r[:3] for r in old]
    np.testing.assert_allclose(np.hstack([np.atleast_1d(r[3]) for r in new]),
                               np.hstack([np.atleast_1d(r[3]) for r in old]),
                               rtol=1e-9, atol=1e-15)
    # (the bytes are identical too on the same software stack -- `make_bags.py --check`
    # verifies that -- but may differ with other rosbags/zstd/numerical libraries)
