"""recover(): rebuild valid bags from truncated MCAP files, keep the originals aside."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from servo_ros.bag import BagReader, recover
from servo_ros.errors import BagError, BagFormatError
from tests.bag.conftest import Written, record_ends, write_sample


def _chunks(path: Path) -> list[tuple[int, int, int]]:
    """(end offset, message count, start offset) of every chunk, from the intact summary."""
    with open(path, 'rb') as f:
        s = make_reader(f).get_summary()
    assert s is not None
    out = []
    for ci in s.chunk_indexes:
        n = sum(
            (rec_len - 15) // 16
            for rec_len in _index_lengths(path, ci.message_index_offsets.values())
        )
        out.append((ci.chunk_start_offset + ci.chunk_length, n, ci.chunk_start_offset))
    return out


def _index_lengths(path: Path, offsets: object) -> list[int]:
    data = path.read_bytes()
    return [int.from_bytes(data[o + 1 : o + 9], 'little') + 9 for o in offsets]  # type: ignore[attr-defined]


def _both_readers_accept(bag: Path) -> list[bytes]:
    with AnyReader([bag]) as r:
        raws = [bytes(raw) for _, _, raw in r.messages()]
        for conn, _, raw in r.messages():
            r.deserialize(raw, conn.msgtype)
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = [m.data for _, _, m, _ in reader.iter_decoded_messages()]
    assert decoded == raws
    return raws


@pytest.fixture
def intact(tmp_path: Path) -> Written:
    return write_sample(tmp_path, 'orig', n=800, chunk_size=3000)


@pytest.mark.parametrize(
    'where',
    ['in_header', 'after_metadata', 'mid_chunk', 'chunk_boundary', 'last_chunk', 'in_summary'],
)
def test_truncated_file_is_rebuilt(tmp_path: Path, intact: Written, where: str) -> None:
    src = intact.path / 'orig_0.mcap'
    chunks = _chunks(src)
    ends = record_ends(src)
    cut = {
        'in_header': 20,
        'after_metadata': ends[1] + 5,
        'mid_chunk': (chunks[3][0] + chunks[4][0]) // 2,
        'chunk_boundary': chunks[5][0],
        'last_chunk': chunks[-1][0] - 10,
        'in_summary': src.stat().st_size - 100,
    }[where]
    bag = tmp_path / 'cut'
    shutil.copytree(intact.path, bag, ignore=shutil.ignore_patterns('metadata.yaml'))
    (bag / 'orig_0.mcap').write_bytes(src.read_bytes()[:cut])
    with pytest.raises(BagFormatError):  # not readable before recovery
        BagReader(bag)

    complete = sum(n for end, n, _ in chunks if end <= cut)
    if not complete:  # nothing to keep: an error by default, and nothing changes
        with pytest.raises(BagFormatError, match='nothing to recover'):
            recover(bag)
        assert (bag / 'orig_0.mcap').read_bytes() == src.read_bytes()[:cut]
    res = recover(bag, allow_empty=not complete)

    good_end = max([8] + [e for e in ends if e <= cut])
    assert res.rewritten and res.metadata_rebuilt
    assert res.message_count == complete  # exactly the messages of complete chunks
    # the summary is an index: rebuilt, not lost
    assert res.dropped_bytes == (0 if where == 'in_summary' else cut - good_end)
    assert res.original_size == cut
    assert res.original_paths == (bag / 'orig_0.mcap.truncated',)
    assert (bag / 'orig_0.mcap.truncated').read_bytes() == src.read_bytes()[:cut]
    raws = _both_readers_accept(bag)
    assert raws == intact.data[:complete]
    assert sum(res.kept.values()) == complete
    for topic, n in res.kept.items():
        assert n == intact.topic[:complete].count(topic)
    with BagReader(bag) as r:
        assert [m.log_time_ns for m in r.messages()] == intact.log[:complete]
        assert [m.publish_time_ns for m in r.messages()] == intact.pub[:complete]
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == complete
    if complete:
        assert meta['starting_time']['nanoseconds_since_epoch'] == intact.log[0]
        assert meta['duration']['nanoseconds'] == intact.log[complete - 1] - intact.log[0]
    assert recover(bag).rewritten is False  # idempotent


def test_kept_aside_metadata_and_qos_survive(tmp_path: Path, intact: Written) -> None:
    src = intact.path / 'orig_0.mcap'
    before = yaml.safe_load((intact.path / 'metadata.yaml').read_text())
    src.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    res = recover(intact.path)
    assert (intact.path / 'metadata.yaml.orig').exists()
    after = yaml.safe_load((intact.path / 'metadata.yaml').read_text())
    b = {
        t['topic_metadata']['name']: t['topic_metadata']
        for t in before['rosbag2_bagfile_information']['topics_with_message_count']
    }
    a = {
        t['topic_metadata']['name']: t['topic_metadata']
        for t in after['rosbag2_bagfile_information']['topics_with_message_count']
    }
    assert a == b  # names, types, QoS lists and type hashes rebuilt from the channels
    assert res.message_count < len(intact.data)


def test_intact_bag_is_left_alone(intact: Written) -> None:
    mcap_bytes = (intact.path / 'orig_0.mcap').read_bytes()
    res = recover(intact.path)
    assert not res.rewritten and not res.metadata_rebuilt and res.dropped_bytes == 0
    assert res.message_count == len(intact.data)
    assert (intact.path / 'orig_0.mcap').read_bytes() == mcap_bytes
    assert sorted(p.name for p in intact.path.iterdir()) == ['metadata.yaml', 'orig_0.mcap']


def test_missing_metadata_of_an_intact_bag_is_rebuilt_identically(intact: Written) -> None:
    original = (intact.path / 'metadata.yaml').read_text()
    (intact.path / 'metadata.yaml').unlink()
    res = recover(intact.path)
    assert res.metadata_rebuilt and not res.rewritten
    assert yaml.safe_load((intact.path / 'metadata.yaml').read_text()) == yaml.safe_load(original)


def test_corrupted_chunk_ends_the_recovery(tmp_path: Path, intact: Written) -> None:
    src = intact.path / 'orig_0.mcap'
    chunks = _chunks(src)
    data = bytearray(src.read_bytes()[: chunks[6][0] + 3])  # also truncated
    data[chunks[3][2] + 200] ^= 0xFF  # a byte inside the records of chunk 3 (0-based)
    src.write_bytes(bytes(data))
    res = recover(intact.path)
    assert res.message_count == sum(n for _, n, _ in chunks[:3])
    assert _both_readers_accept(intact.path) == intact.data[: res.message_count]


_CHILD = textwrap.dedent(
    """
    import os, signal, sys
    from servo_ros.bag import BagWriter
    w = BagWriter(sys.argv[1], 'killed', chunk_size=10**7, chunk_interval_s=3600.0)
    w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    for i in range(700):
        w.write('/clock', b'\\x00\\x01\\x00\\x00' + i.to_bytes(8, 'little'), 10 + i, 5 + i)
        if i == 599:
            w.flush()  # what a full or old chunk does
    os.kill(os.getpid(), signal.SIGKILL)
    """
)


def test_sigkill_loses_at_most_the_open_chunk(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, '-c', _CHILD, str(tmp_path)], check=False)
    assert proc.returncode == -signal.SIGKILL
    bag = tmp_path / 'killed'
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == 0  # written at open / add_topic only
    res = recover(bag)
    assert res.kept == {'/clock': 600}
    raws = _both_readers_accept(bag)
    assert raws[-1][4:] == (599).to_bytes(8, 'little')


_CHILD_TIMED = textwrap.dedent(
    """
    import os, signal, sys, time
    from servo_ros.bag import BagWriter
    w = BagWriter(sys.argv[1], 'killed', chunk_size=10**7, chunk_interval_s=0.5)
    w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    payload = bytes([0, 1, 0, 0]) + bytes(8)
    for i in range(50):
        w.write('/clock', payload, 10 + i, 10 + i)
    time.sleep(0.6)
    w.write('/clock', payload, 100, 100)  # the chunk is older than 0.5 s: closed with this one
    for i in range(10):
        w.write('/clock', payload, 200 + i, 200 + i)  # in the open chunk: lost
    os.kill(os.getpid(), signal.SIGKILL)
    """
)


def test_sigkill_after_a_time_bounded_chunk(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, '-c', _CHILD_TIMED, str(tmp_path)], check=False)
    assert proc.returncode == -signal.SIGKILL
    res = recover(tmp_path / 'killed')
    assert res.kept == {'/clock': 51}
    assert res.dropped_bytes == 0  # the open chunk never reached the file


def test_killed_before_the_first_chunk_gives_an_empty_valid_bag(tmp_path: Path) -> None:
    child = _CHILD.replace('if i == 599', 'if False')
    subprocess.run([sys.executable, '-c', child, str(tmp_path)], check=False)
    mcap = next((tmp_path / 'killed').glob('*.mcap'))
    before = mcap.read_bytes()
    with pytest.raises(BagFormatError, match='nothing to recover'):  # by default an error ...
        recover(tmp_path / 'killed')
    assert mcap.read_bytes() == before  # ... that changes nothing
    res = recover(tmp_path / 'killed', allow_empty=True)
    assert res.message_count == 0 and res.kept == {}
    assert _both_readers_accept(tmp_path / 'killed') == []


def test_bad_input(tmp_path: Path) -> None:
    with pytest.raises(BagError) as e:
        recover(tmp_path / 'nope')
    assert '\n' not in str(e.value)
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagFormatError, match=r'no \.mcap'):
        recover(tmp_path / 'empty')
    (tmp_path / 'foreign').mkdir()
    (tmp_path / 'foreign' / 'x_0.mcap').write_bytes(os.urandom(200))
    with pytest.raises(BagFormatError, match='not an MCAP file'):
        recover(tmp_path / 'foreign')
    assert (tmp_path / 'foreign' / 'x_0.mcap').stat().st_size == 200
