"""BagWriter: format validated by third-party readers (rosbags, mcap + mcap_ros2)."""

from __future__ import annotations

import gc
import json
import sys
from collections import Counter
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Chunk, ChunkIndex, DataEnd, Footer, MessageIndex, SummaryOffset
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

import servo_ros.bag.mcap_state as mcap_state
from servo_ros.bag import BagReader, BagWriter, MessageDefinition, message_definition
from servo_ros.errors import BagError, ConfigError
from tests.bag.conftest import TOPICS, FakeClock, Written, write_sample

SHARE = Path(sys.prefix) / 'share'


def installed_hash(type_name: str) -> str:
    """RIHS01 hash read straight from the installed type-description JSON."""
    pkg, _, name = type_name.split('/')
    doc = json.loads((SHARE / pkg / 'msg' / f'{name}.json').read_text())
    return next(h['hash_string'] for h in doc['type_hashes'] if h['type_name'] == type_name)


def decoded_value(topic: str, msg: object) -> float:
    if topic == '/joint_states':
        return float(msg.position[0])  # type: ignore[attr-defined]
    if topic == '/clock':
        return float(msg.clock.sec)  # type: ignore[attr-defined]
    return float(msg.status[0].message.split()[1])  # type: ignore[attr-defined]


def test_rosbags_reads_every_message_and_the_metadata(sample: Written) -> None:
    seen: Counter[str] = Counter()
    with AnyReader([sample.path]) as reader:  # verifies RIHS01 of the embedded definitions
        assert reader.message_count == len(sample.data)
        assert reader.start_time == sample.log[0]
        assert reader.end_time == sample.log[-1] + 1  # rosbags reports end + 1 ns
        conns = {c.topic: c for c in reader.connections}
        assert set(conns) == set(TOPICS)
        for topic, (type_name, qos) in TOPICS.items():
            c = conns[topic]
            assert c.msgtype == type_name
            assert c.msgcount == sample.count(topic)
            assert c.digest == installed_hash(type_name)
            got = c.ext.offered_qos_profiles
            assert [q.history.name.lower() for q in got] == [q.history for q in qos]
            assert [q.reliability.name.lower() for q in got] == [q.reliability for q in qos]
            assert [q.durability.name.lower() for q in got] == [q.durability for q in qos]
            assert [q.depth for q in got] == [q.depth for q in qos]
            assert [q.deadline.sec * 10**9 + q.deadline.nsec for q in got] == [
                q.deadline_ns for q in qos
            ]
        for i, (conn, t, raw) in enumerate(reader.messages()):
            assert (conn.topic, t, bytes(raw)) == (sample.topic[i], sample.log[i], sample.data[i])
            msg = reader.deserialize(raw, conn.msgtype)
            assert decoded_value(conn.topic, msg) == pytest.approx(sample.values[i], abs=1e-12)
            seen[conn.topic] += 1
    assert seen == Counter(sample.topic)


def test_mcap_reader_decodes_every_message(sample: Written) -> None:
    mcap_path = sample.path / 'sample_0.mcap'
    with open(mcap_path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == 'ros2'
        assert header.library.startswith('servo_ros/')
        s = reader.get_summary()
        assert s is not None and s.statistics is not None
        assert s.statistics.message_count == len(sample.data)
        assert s.statistics.message_start_time == sample.log[0]
        assert s.statistics.message_end_time == sample.log[-1]
        assert len(s.chunk_indexes) == s.statistics.chunk_count > 10
        assert all(ci.message_index_offsets for ci in s.chunk_indexes)
        by_topic = {c.topic: c for c in s.channels.values()}
        for topic, (type_name, _) in TOPICS.items():
            ch = by_topic[topic]
            schema = s.schemas[ch.schema_id]
            assert ch.message_encoding == 'cdr'
            assert (schema.name, schema.encoding) == (type_name, 'ros2msg')
            assert schema.data.decode() == message_definition(type_name).text
            assert ch.metadata['topic_type_hash'] == installed_hash(type_name)
            assert yaml.safe_load(ch.metadata['offered_qos_profiles'])[0]['history'] in (
                'unknown',
                'keep_last',
            )
        assert len({c.schema_id for c in s.channels.values()}) == len(s.schemas) == 3
        n = 0
        for i, (_, channel, message, decoded) in enumerate(reader.iter_decoded_messages()):
            assert channel.topic == sample.topic[i]
            assert (message.log_time, message.publish_time) == (sample.log[i], sample.pub[i])
            assert decoded_value(channel.topic, decoded) == pytest.approx(sample.values[i])
            n += 1
        assert n == len(sample.data)
        records = list(reader.iter_metadata())
        assert [m.name for m in records] == ['rosbag2', 'rosbag2']  # at open and at close
        final = yaml.safe_load(records[-1].metadata['serialized_metadata'])
        on_disk = yaml.safe_load((sample.path / 'metadata.yaml').read_text())
        assert final == on_disk['rosbag2_bagfile_information']


def test_file_layout_has_message_indexes_and_summary_offsets(sample: Written) -> None:
    with open(sample.path / 'sample_0.mcap', 'rb') as f:
        recs = list(StreamReader(f, emit_chunks=True, validate_crcs=True).records)
    kinds = Counter(type(r).__name__ for r in recs)
    assert kinds[Chunk.__name__] > 10
    assert kinds[MessageIndex.__name__] >= kinds[Chunk.__name__]
    assert kinds[DataEnd.__name__] == 1 and kinds[Footer.__name__] == 1
    groups = {r.group_opcode for r in recs if isinstance(r, SummaryOffset)}
    assert {0x03, 0x04, 0x08, 0x0B, 0x0D} <= groups  # schema, channel, chunk idx, stats, meta idx


def test_metadata_yaml_fields_exact(sample: Written) -> None:
    doc = yaml.safe_load((sample.path / 'metadata.yaml').read_text())
    assert list(doc) == ['rosbag2_bagfile_information']
    m = doc['rosbag2_bagfile_information']
    start, duration = sample.log[0], sample.log[-1] - sample.log[0]
    assert list(m) == [
        'version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
        'topics_with_message_count', 'compression_format', 'compression_mode',
        'relative_file_paths', 'files', 'custom_data', 'ros_distro',
    ]  # fmt: skip
    assert m['version'] == 9
    assert m['storage_identifier'] == 'mcap'
    assert m['duration'] == {'nanoseconds': duration}
    assert m['starting_time'] == {'nanoseconds_since_epoch': start}
    assert m['message_count'] == len(sample.data)
    assert (m['compression_format'], m['compression_mode']) == ('', '')
    assert m['relative_file_paths'] == ['sample_0.mcap']
    assert m['files'] == [
        {
            'path': 'sample_0.mcap',
            'starting_time': {'nanoseconds_since_epoch': start},
            'duration': {'nanoseconds': duration},
            'message_count': len(sample.data),
        }
    ]
    assert m['custom_data'] is None
    assert m['ros_distro'] == 'jazzy'
    topics = {t['topic_metadata']['name']: t for t in m['topics_with_message_count']}
    for name, (type_name, qos) in TOPICS.items():
        t = topics[name]
        assert t['message_count'] == sample.count(name)
        assert t['topic_metadata'] == {
            'name': name,
            'type': type_name,
            'serialization_format': 'cdr',
            'offered_qos_profiles': [q.to_dict() for q in qos],
            'type_description_hash': installed_hash(type_name),
        }
    q = topics['/joint_states']['topic_metadata']['offered_qos_profiles'][0]
    assert q['deadline'] == {'sec': 9223372036, 'nsec': 854775807}  # RMW_DURATION_INFINITE
    assert q['history'] == 'unknown' and q['liveliness'] == 'automatic'


def test_metadata_yaml_written_at_open_and_on_add_topic(tmp_path: Path) -> None:
    w = BagWriter(tmp_path, 'b', custom_data={'run': '7'})
    m = yaml.safe_load((w.path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert m['message_count'] == 0 and m['topics_with_message_count'] == []
    assert m['starting_time'] == {'nanoseconds_since_epoch': 2**63 - 1}  # rosbag2's "unset"
    w.add_topic('/clock', 'rosgraph_msgs/Clock')
    m = yaml.safe_load((w.path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert [t['topic_metadata']['name'] for t in m['topics_with_message_count']] == ['/clock']
    assert m['custom_data'] == {'run': '7'}
    w.close()
    with AnyReader([w.path]) as r:
        assert r.message_count == 0


def test_overwrite_is_refused_unless_asked(tmp_path: Path) -> None:
    first = write_sample(tmp_path, 'bag', n=10)
    with pytest.raises(BagError, match='already exists'):
        BagWriter(tmp_path, 'bag')
    assert (first.path / 'bag_0.mcap').stat().st_size > 0  # untouched
    second = write_sample(tmp_path, 'bag', n=4, overwrite=True)
    with AnyReader([second.path]) as r:
        assert r.message_count == 4


def test_overwrite_never_deletes_a_directory_that_is_not_a_bag(tmp_path: Path) -> None:
    (tmp_path / 'notes').mkdir()
    (tmp_path / 'notes' / 'thesis.txt').write_text('precious')
    with pytest.raises(BagError, match='not a bag'):
        BagWriter(tmp_path, 'notes', overwrite=True)
    assert (tmp_path / 'notes' / 'thesis.txt').read_text() == 'precious'
    (tmp_path / 'afile').write_text('x')
    with pytest.raises(BagError, match='not a bag directory'):
        BagWriter(tmp_path, 'afile', overwrite=True)


@pytest.mark.parametrize('name', ['../escape', '/tmp/abs_bag', 'a/../../escape', '.', '', ' '])
def test_names_resolving_outside_the_parent_are_refused(tmp_path: Path, name: str) -> None:
    parent = tmp_path / 'bags'
    parent.mkdir()
    with pytest.raises(BagError) as err:
        BagWriter(parent, name)
    assert '\n' not in str(err.value)
    assert not (tmp_path / 'escape').exists()


def test_symlink_escape_is_refused(tmp_path: Path) -> None:
    parent, outside = tmp_path / 'bags', tmp_path / 'outside'
    parent.mkdir()
    outside.mkdir()
    (parent / 'link').symlink_to(outside)
    with pytest.raises(BagError, match='outside the parent'):
        BagWriter(parent, 'link/bag')
    assert list(outside.iterdir()) == []


def test_chunk_closed_by_size_reaches_the_file(tmp_path: Path) -> None:
    clock = FakeClock()
    w = BagWriter(tmp_path, 'b', chunk_size=1000, chunk_interval_s=3600.0, clock=clock, fsync=True)
    w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    size0 = w.mcap_path.stat().st_size
    payload = bytes(69)  # record of 31 + 69 = 100 bytes: the 10th message fills the chunk
    for i in range(9):
        w.write('/clock', payload, i + 1, i + 1)
    assert w.chunks_closed == 0 and w.mcap_path.stat().st_size == size0
    w.write('/clock', payload, 10, 10)
    assert w.chunks_closed == 1
    assert w.mcap_path.stat().st_size > size0 + 1000  # flushed without close()
    w.close()


def test_chunk_closed_by_time_and_by_tick(tmp_path: Path) -> None:
    clock = FakeClock()
    w = BagWriter(tmp_path, 'b', chunk_size=10**6, chunk_interval_s=0.5, clock=clock)
    w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    w.write('/clock', bytes(20), 1, 1)
    clock.t = 0.49
    assert not w.tick()
    w.write('/clock', bytes(20), 2, 2)
    assert w.chunks_closed == 0
    clock.t = 0.5
    w.write('/clock', bytes(20), 3, 3)  # the chunk has been open 0.5 s: closed with it
    assert w.chunks_closed == 1
    w.write('/clock', bytes(20), 4, 4)
    clock.t = 1.2
    assert w.tick() and w.chunks_closed == 2
    assert not w.tick()  # nothing open
    w.close()
    assert w.tick() is False


def test_write_argument_errors(tmp_path: Path) -> None:
    w = BagWriter(tmp_path, 'b')
    w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    with pytest.raises(ConfigError, match='add_topic'):
        w.write('/nope', b'\x00', 1, 1)
    with pytest.raises(ConfigError, match='allowed'):
        w.write('/clock', b'\x00', -1, 1)
    with pytest.raises(ConfigError):
        w.write('/clock', b'\x00', 1.5, 1)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match='bytes'):
        w.write('/clock', 'text', 1, 1)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match='was added with type'):
        w.add_topic('/clock', 'std_msgs/msg/Header')
    with pytest.raises(ConfigError, match='no definition found'):
        w.add_topic('/x', 'no_such_pkg/msg/Thing')
    with pytest.raises(ConfigError, match='absolute'):
        w.add_topic('relative', 'std_msgs/msg/Header')
    w.write('/clock', b'\x00\x01\x00\x00' + bytes(8), 5, 5)  # still usable after the errors
    meta = w.close()
    assert meta.message_count == 1
    with pytest.raises(BagError, match='closed'):
        w.write('/clock', b'', 1, 1)
    assert w.close() == meta  # idempotent


def test_unknown_type_with_an_empty_definition(tmp_path: Path) -> None:
    with BagWriter(tmp_path, 'b') as w:
        w.add_topic(
            '/custom', 'my_msgs/msg/Thing', definition=MessageDefinition.empty('my_msgs/Thing')
        )
        w.write('/custom', b'\x00\x01\x00\x00', 1, 1)
    with open(w.mcap_path, 'rb') as f:
        s = make_reader(f).get_summary()
    assert s is not None
    assert [(x.name, x.encoding, x.data) for x in s.schemas.values()] == [
        ('my_msgs/msg/Thing', '', b'')
    ]


@pytest.mark.parametrize('compression', ['zstd', 'lz4'])
def test_compressed_chunks_are_readable(tmp_path: Path, compression: str) -> None:
    sample = write_sample(tmp_path, n=200, compression=compression)
    with AnyReader([sample.path]) as r:
        raws = [bytes(raw) for _, _, raw in r.messages()] if compression == 'zstd' else None
    if raws is not None:  # rosbags decompresses zstd chunks only
        assert raws == sample.data
    with open(sample.path / 'sample_0.mcap', 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert [m.data for _, _, m in reader.iter_messages()] == sample.data
        assert {ci.compression for ci in reader.get_summary().chunk_indexes} == {compression}


def test_many_small_messages_all_arrive(tmp_path: Path) -> None:
    """100 000 small messages in, 100 000 out (the speed is measured by make bench)."""
    n, payload = 100_000, bytes(100)
    with BagWriter(tmp_path, 'perf') as w:
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for i in range(n):
            w.write('/joint_states', payload, i, i)
    with BagReader(tmp_path / 'perf') as r:
        assert dict(r.counts()) == {'/joint_states': n}


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_direct_chunk_writes_what_add_message_writes(tmp_path: Path, compression: str) -> None:
    from servo_ros.bag.mcap_state import OpenChunk
    from servo_ros.bag.writer import McapSink

    files = []
    for direct in (True, False):
        path = tmp_path / f'{direct}.mcap'
        clock = FakeClock()
        sink = McapSink(
            path,
            chunk_size=4000,
            chunk_interval_s=1.0,
            compression=compression,  # type: ignore[arg-type]
            fsync=False,
            clock=clock,
            direct=direct,
        )
        assert (sink._add.__self__.__class__ is OpenChunk) == direct  # type: ignore[attr-defined]
        a = sink.add_schema('std_msgs/msg/String', 'ros2msg', b'string data')
        b = sink.add_schema('std_msgs/msg/Empty', 'ros2msg', b'')
        ca = sink.add_channel('/a', a, {'k': 'v'})
        for i in range(500):  # several chunks; log times out of order within one
            if i == 200:
                sink.add_channel('/b', b, {})
            sink.write(ca if i % 3 else ca + (i >= 200), bytes(i % 40), 10_000 - i % 7 * i, i)
            if i % 97 == 0:
                clock.t += 2.0
                sink.tick()
        sink.add_metadata('m', {'x': 'y'})
        sink.finish()
        files.append(path.read_bytes())
    assert files[0] == files[1]


def _write_chunks(parent: Path, n_chunks: int) -> tuple[Path, int]:
    """``n_chunks`` chunks of one message on each of 3 topics, each chunk closed by ``flush()``.

    Returns the MCAP file and how many ``ChunkIndex`` objects were alive before the close.
    """
    topics = ['/clock', '/turntable/command', '/turntable/joint_states']
    with BagWriter(parent, 'b', clock=FakeClock()) as w:
        w.add_topic(topics[0], 'rosgraph_msgs/msg/Clock')
        w.add_topic(topics[1], 'std_msgs/msg/Float64')
        w.add_topic(topics[2], 'sensor_msgs/msg/JointState')
        for k in range(n_chunks):
            for j, t in enumerate(topics):
                w.write(t, bytes([k % 256, j]) * 8, 3 * k + j, 3 * k + j)
            w.flush()
        assert w.chunks_closed == n_chunks
        alive = sum(isinstance(o, ChunkIndex) for o in gc.get_objects())
    return w.mcap_path, alive


def test_chunk_indexes_wait_for_the_summary_on_disk_not_in_ram(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    n = 300
    spilled, alive = _write_chunks(tmp_path, n)
    assert alive == 0
    # without the spill, mcap's Writer keeps every index in its list until the close, and
    # writes the same file
    with monkeypatch.context() as m:
        m.setattr(mcap_state, 'CHUNK_INDICES', '_not_an_attribute')
        listed, alive = _write_chunks(tmp_path / 'listed', n)
    assert alive == n
    assert listed.read_bytes() == spilled.read_bytes()
    with open(spilled, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and len(summary.chunk_indexes) == n
        assert [ci.message_start_time for ci in summary.chunk_indexes] == [3 * k for k in range(n)]
        assert all(len(ci.message_index_offsets) == 3 for ci in summary.chunk_indexes)
        logs = [m.log_time for _, _, m in reader.iter_messages()]  # found through the indexes
    assert logs == list(range(3 * n))
