"""metadata.yaml (rosbag2 version 9): serialisation, parsing, errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from rosbags.rosbag2 import Reader

from servo_ros.bag.metadata import (
    NO_START_NS,
    BagMetadata,
    FileInformation,
    TopicMetadata,
    read_metadata,
    write_metadata,
)
from servo_ros.errors import BagError, BagFormatError, ConfigError
from tests.bag.conftest import QOS_CLOCK, QOS_DISCOVERED, Written


def _meta() -> BagMetadata:
    hash_str = 'RIHS01_' + 'a' * 64
    topics = (
        TopicMetadata('/clock', 'rosgraph_msgs/msg/Clock', 3, 'cdr', (QOS_CLOCK,), hash_str),
        TopicMetadata('/js', 'sensor_msgs/msg/JointState', 2, 'cdr', (QOS_DISCOVERED, QOS_CLOCK)),
    )
    return BagMetadata(
        topics=topics,
        files=(FileInformation('b_0.mcap', 1000, 400, 5),),
        starting_time_ns=1000,
        duration_ns=400,
        message_count=5,
        custom_data={'run': 'step 1', 'note': 'a: b', 'long': 'word ' * 40},
    )


def test_round_trip_through_yaml(tmp_path: Path) -> None:
    m = _meta()
    write_metadata(tmp_path, m)
    assert read_metadata(tmp_path) == m
    assert BagMetadata.from_dict(yaml.safe_load(m.serialized())) == m
    assert not (tmp_path / 'metadata.yaml.tmp').exists()


def test_layout_matches_rosbag2() -> None:
    text = _meta().to_yaml()
    assert text.startswith(
        'rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n'
    )
    assert '  topics_with_message_count:\n    - topic_metadata:\n        name: /clock\n' in text
    assert '        offered_qos_profiles:\n          - history: keep_last\n' in text
    assert '  relative_file_paths:\n    - b_0.mcap\n' in text
    empty = BagMetadata((), (FileInformation('b_0.mcap'),)).to_yaml()
    assert '  custom_data: ~\n' in empty
    assert f'nanoseconds_since_epoch: {NO_START_NS}' in empty


def test_rosbags_accepts_the_file(tmp_path: Path, sample: Written) -> None:
    with Reader(sample.path) as r:
        assert r.message_count == len(sample.data)
        assert r.ros_distro == 'jazzy'
        assert {c.topic: c.msgcount for c in r.connections} == {
            t: sample.count(t) for t in set(sample.topic)
        }


def test_errors(tmp_path: Path) -> None:
    with pytest.raises(BagFormatError, match='does not exist'):
        read_metadata(tmp_path)
    (tmp_path / 'metadata.yaml').write_text('just text')
    with pytest.raises(BagFormatError, match='no rosbag2_bagfile_information'):
        read_metadata(tmp_path)
    info = yaml.safe_load(_meta().to_yaml())
    info['rosbag2_bagfile_information']['version'] = 10
    (tmp_path / 'metadata.yaml').write_text(yaml.safe_dump(info))
    with pytest.raises(BagFormatError, match='newer than 9'):
        read_metadata(tmp_path)
    info['rosbag2_bagfile_information']['version'] = 9
    info['rosbag2_bagfile_information']['message_count'] = 'many'
    (tmp_path / 'metadata.yaml').write_text(yaml.safe_dump(info))
    with pytest.raises(BagFormatError, match='invalid'):
        read_metadata(tmp_path)
    with pytest.raises(BagError):
        write_metadata(tmp_path / 'missing_dir', _meta())
    with pytest.raises(ConfigError):
        BagMetadata((), (), custom_data={'k': 1})  # type: ignore[dict-item]
