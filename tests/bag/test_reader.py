"""BagReader: round trip, columnar access, topic filters, and bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType, IndexType, Writer
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from servo_ros.bag import BagReader, BagWriter, message_definition
from servo_ros.bag.metadata import BagMetadata, FileInformation, TopicMetadata, write_metadata
from servo_ros.errors import BagError, BagFormatError, ConfigError
from tests.bag.conftest import TOPICS, Written, write_sample


def test_messages_round_trip_in_file_order(sample: Written) -> None:
    with BagReader(sample.path) as r:
        got = list(r.messages())
        assert r.topics == {t: v[0] for t, v in TOPICS.items()}
        assert r.counts() == {t: sample.count(t) for t in TOPICS}
    assert [m.topic for m in got] == sample.topic
    assert [m.type for m in got] == sample.type
    assert [m.log_time_ns for m in got] == sample.log
    assert [m.publish_time_ns for m in got] == sample.pub
    assert [m.data for m in got] == sample.data
    js = deserialize_message(got[0].data, JointState)
    assert list(js.position) == [0.0, -0.0] and js.header.frame_id == 'table'


def test_topic_filter(sample: Written) -> None:
    with BagReader(sample.path) as r:
        clock = list(r.messages(['/clock']))
        both = list(r.messages(('/clock', '/diagnostics')))
        single = list(r.messages('/diagnostics'))
        with pytest.raises(ConfigError, match='no topic /nope'):
            list(r.messages(['/nope']))
    assert [m.data for m in clock] == [
        d for t, d in zip(sample.topic, sample.data, strict=True) if t == '/clock'
    ]
    assert len(both) == sample.count('/clock') + sample.count('/diagnostics')
    assert {m.topic for m in single} == {'/diagnostics'}


def test_columns_match_the_written_messages(sample: Written) -> None:
    with BagReader(sample.path) as r:
        cols = r.read_topics()
        js = r.read_topic('/joint_states')
    assert set(cols) == set(TOPICS)
    for topic in TOPICS:
        idx = [i for i, t in enumerate(sample.topic) if t == topic]
        c = cols[topic]
        assert c.type == TOPICS[topic][0] and len(c) == len(idx)
        assert c.data == [sample.data[i] for i in idx]
        assert c.log_time_ns.dtype == np.int64 and c.publish_time_ns.dtype == np.int64
        np.testing.assert_array_equal(c.log_time_ns, [sample.log[i] for i in idx])
        np.testing.assert_array_equal(c.publish_time_ns, [sample.pub[i] for i in idx])
    assert js.data == cols['/joint_states'].data


def test_columns_sorted_by_log_time_on_request(tmp_path: Path) -> None:
    logs = [50, 10, 30, 10, 20]
    with BagWriter(tmp_path, 'b', chunk_size=64) as w:  # several chunks, out of order
        w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        for k, t in enumerate(logs):
            w.write('/clock', bytes([k]) * 12, t, 1000 + k)
    with BagReader(w.path) as r:
        srt = r.read_topic('/clock')
        raw = r.read_topic('/clock', sort=False)
        file_order = [m.log_time_ns for m in r.messages()]
    assert file_order == logs
    np.testing.assert_array_equal(raw.log_time_ns, logs)
    np.testing.assert_array_equal(srt.log_time_ns, [10, 10, 20, 30, 50])
    np.testing.assert_array_equal(srt.publish_time_ns, [1001, 1003, 1004, 1002, 1000])  # stable
    assert [d[0] for d in srt.data] == [1, 3, 4, 2, 0]


def test_empty_bag_and_empty_topic(tmp_path: Path) -> None:
    with BagWriter(tmp_path, 'b') as w:
        w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    with BagReader(w.path) as r:
        assert list(r.messages()) == []
        c = r.read_topic('/clock')
        assert len(c) == 0 and c.log_time_ns.shape == (0,)
        assert r.time_range() == (0, None, None)


def _foreign_mcap(
    path: Path, *, profile: str = 'ros2', index: bool = True, chunked: bool = True, n: int = 30
) -> list[bytes]:
    """An MCAP file written directly with the mcap package, plus a metadata.yaml."""
    path.mkdir()
    d = message_definition('rosgraph_msgs/msg/Clock')
    payloads = [bytes([0, 1, 0, 0]) + i.to_bytes(4, 'little') + bytes(4) for i in range(n)]
    with open(path / 'f_0.mcap', 'wb') as f:
        w = Writer(
            f,
            chunk_size=100,
            compression=CompressionType.NONE,
            index_types=IndexType.ALL if index else IndexType.NONE,
            use_chunking=chunked,
        )
        w.start(profile=profile, library='test')
        sid = w.register_schema(d.type_name, 'ros2msg', d.text.encode())
        cid = w.register_channel('/clock', 'cdr', sid, {})
        for i, p in enumerate(payloads):
            w.add_message(cid, 100 + i, p, 90 + i)
        w.finish()
    write_metadata(
        path,
        BagMetadata((TopicMetadata('/clock', d.type_name, n),), (FileInformation('f_0.mcap'),)),
    )
    return payloads


@pytest.mark.parametrize(('index', 'chunked'), [(False, True), (True, False)])
def test_files_without_message_index_or_chunks(tmp_path: Path, index: bool, chunked: bool) -> None:
    payloads = _foreign_mcap(tmp_path / 'b', index=index, chunked=chunked)
    with BagReader(tmp_path / 'b') as r:
        assert [m.data for m in r.messages()] == payloads
        c = r.read_topic('/clock')
        assert c.data == payloads
        np.testing.assert_array_equal(c.log_time_ns, np.arange(100, 130))
        np.testing.assert_array_equal(c.publish_time_ns, np.arange(90, 120))
        assert r.counts() == {'/clock': 30}


def _one_line(exc: pytest.ExceptionInfo[BaseException]) -> str:
    text = str(exc.value)
    assert text and '\n' not in text
    return text


def test_missing_path_and_not_a_directory(tmp_path: Path) -> None:
    with pytest.raises(BagError) as e:
        BagReader(tmp_path / 'nope')
    assert 'does not exist' in _one_line(e)
    (tmp_path / 'file').write_text('x')
    with pytest.raises(BagError) as e:
        BagReader(tmp_path / 'file')
    assert 'not a directory' in _one_line(e)


def test_missing_or_bad_metadata(tmp_path: Path, sample: Written) -> None:
    (sample.path / 'metadata.yaml').rename(sample.path / 'moved.yaml')
    with pytest.raises(BagFormatError) as e:
        BagReader(sample.path)
    assert 'recover' in _one_line(e)
    (sample.path / 'metadata.yaml').write_text('rosbag2_bagfile_information: [1, 2\n')
    with pytest.raises(BagFormatError) as e:
        BagReader(sample.path)
    assert 'not valid YAML' in _one_line(e)
    (sample.path / 'metadata.yaml').write_text('rosbag2_bagfile_information: {version: 9}\n')
    with pytest.raises(BagFormatError) as e:
        BagReader(sample.path)
    assert 'missing the key' in _one_line(e)
    text = (sample.path / 'moved.yaml').read_text()
    (sample.path / 'metadata.yaml').write_text(
        text.replace('storage_identifier: mcap', 'storage_identifier: sqlite3')
    )
    with pytest.raises(BagFormatError) as e:
        BagReader(sample.path)
    assert 'sqlite3' in _one_line(e)
    (sample.path / 'metadata.yaml').write_text(text)
    (sample.path / 'sample_0.mcap').unlink()
    with pytest.raises(BagFormatError) as e:
        BagReader(sample.path)
    assert 'missing' in _one_line(e)


@pytest.mark.parametrize('content', [b'', b'hello world, not an mcap file' * 10, b'\x89MCAP0\r'])
def test_foreign_storage_file(sample: Written, content: bytes) -> None:
    (sample.path / 'sample_0.mcap').write_bytes(content)
    with pytest.raises(BagFormatError) as e:
        BagReader(sample.path)
    _one_line(e)


def test_truncated_storage_file_points_to_recover(sample: Written) -> None:
    p = sample.path / 'sample_0.mcap'
    data = p.read_bytes()
    for cut in (20, len(data) // 2, len(data) - 1):
        p.write_bytes(data[:cut])
        with pytest.raises(BagFormatError) as e:
            BagReader(sample.path)
        assert 'recover' in _one_line(e) or 'truncated' in str(e.value)


def test_corrupted_summary_and_chunk(sample: Written) -> None:
    p = sample.path / 'sample_0.mcap'
    data = bytearray(p.read_bytes())
    bad = bytearray(data)
    bad[-60] ^= 0xFF  # inside the summary section: its CRC no longer matches
    p.write_bytes(bytes(bad))
    with pytest.raises(BagFormatError) as e:
        BagReader(sample.path)
    _one_line(e)
    bad = bytearray(data)
    bad[3000] ^= 0xFF  # inside the payload of a chunk: its CRC no longer matches
    p.write_bytes(bytes(bad))
    with BagReader(sample.path) as r, pytest.raises(BagFormatError) as e:
        r.read_topics()
    assert 'CRC' in _one_line(e)


def test_non_ros2_profile_is_refused(tmp_path: Path) -> None:
    _foreign_mcap(tmp_path / 'b', profile='')
    with pytest.raises(BagFormatError) as e:
        BagReader(tmp_path / 'b')
    assert 'not ros2' in _one_line(e)


def test_split_bag_with_two_files(tmp_path: Path) -> None:
    a = write_sample(tmp_path, 'a', n=40)
    b = write_sample(tmp_path, 'b', n=20)
    shutil.copy(b.path / 'b_0.mcap', a.path / 'a_1.mcap')
    meta = BagReader(a.path).metadata
    write_metadata(a.path, BagMetadata(meta.topics, (*meta.files, FileInformation('a_1.mcap'))))
    with BagReader(a.path) as r:
        assert [m.data for m in r.messages()] == a.data + b.data
        assert r.counts()['/clock'] == a.count('/clock') + b.count('/clock')
        assert len(r.read_topic('/clock', sort=False)) == a.count('/clock') + b.count('/clock')


@pytest.mark.slow
def test_one_million_messages_read_as_columns(tmp_path: Path) -> None:
    """Every message of a million read back as columns (the speed: make bench)."""
    n = 1_000_000
    with BagWriter(tmp_path, 'big') as w:
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        payload = bytes(100)
        for i in range(n):
            w.write('/joint_states' if i % 4 else '/clock', payload, i, i)
    with BagReader(w.path) as r:
        js = r.read_topic('/joint_states')
    assert len(js) == 3 * n // 4
    assert list(js.log_time_ns[:3]) == [1, 2, 3]


def _mapped_rss_kib(path: Path) -> int:
    """Resident size of this process's mappings of ``path`` [KiB], from /proc/self/smaps."""
    total, inside = 0, False
    for line in Path('/proc/self/smaps').read_text().splitlines():
        head = line.split()
        if head and '-' in head[0] and len(head) >= 5 and ':' in head[3]:
            inside = line.rstrip().endswith(str(path))
        elif inside and line.startswith('Rss:'):
            total += int(head[1])
    return total


def test_read_chunks_leave_the_resident_set(tmp_path: Path) -> None:
    """A bag read end to end is not kept resident: each chunk's pages are released once decoded.

    16 MiB of payload in 256 KiB chunks; without the release every page the reader touched
    stays mapped in, so the mapping's resident size would be the whole file (~16 MiB).  What
    may remain: the summary (read at open) and the page-rounding margins, far below one chunk.
    """
    payload = bytes(range(256)) * 16  # 4 KiB
    n = 4096
    with BagWriter(tmp_path, 'big', chunk_size=256 * 1024) as w:
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for i in range(n):
            w.write('/joint_states', payload, i, i)
    with BagReader(w.path) as r:
        (f,) = r.files
        assert f.stat().st_size > n * len(payload)
        assert r.chunk_count >= 60
        js = r.read_topic('/joint_states')
        assert len(js) == n and js.data[-1] == payload
        assert _mapped_rss_kib(f) < 256
        assert [m.data for m in r.messages()][n // 2] == payload  # released pages read back
        assert _mapped_rss_kib(f) < 256
