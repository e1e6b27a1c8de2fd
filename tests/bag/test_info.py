"""info(): per-topic counts, types, time range; JSON-able; stale metadata warnings."""

from __future__ import annotations

import json

import yaml

from servo_ros.bag import info
from tests.bag.conftest import TOPICS, Written


def test_info_of_the_sample(sample: Written) -> None:
    i = info(sample.path)
    assert i.message_count == len(sample.data)
    assert (i.start_ns, i.end_ns) == (sample.log[0], sample.log[-1])
    assert i.duration_ns == sample.log[-1] - sample.log[0]
    assert i.storage_identifier == 'mcap' and i.ros_distro == 'jazzy'
    assert i.files == ('sample_0.mcap',)
    assert i.size_bytes == (sample.path / 'sample_0.mcap').stat().st_size
    assert i.chunk_count > 10 and i.warnings == ()
    assert [t.name for t in i.topics] == sorted(TOPICS)
    for name, (type_name, qos) in TOPICS.items():
        t = i.topic(name)
        assert (t.type, t.message_count, t.serialization_format) == (
            type_name,
            sample.count(name),
            'cdr',
        )
        assert t.offered_qos_profiles == qos
        assert t.type_description_hash.startswith('RIHS01_')
    d = json.loads(json.dumps(i.to_dict()))
    assert d['topics'][0]['name'] == '/clock' and d['message_count'] == len(sample.data)


def test_stale_metadata_is_reported(sample: Written) -> None:
    path = sample.path / 'metadata.yaml'
    doc = yaml.safe_load(path.read_text())
    doc['rosbag2_bagfile_information']['message_count'] = 0
    doc['rosbag2_bagfile_information']['topics_with_message_count'][0]['message_count'] = 0
    path.write_text(yaml.safe_dump(doc))
    i = info(sample.path)
    assert i.message_count == len(sample.data)  # the MCAP content is authoritative
    assert len(i.warnings) == 2
    assert 'servo-ros bag recover' in i.warnings[0]
