"""Rebuild a valid bag from an MCAP file cut short by a crash (no summary, no footer).

The damaged file is read front to back; every complete record is kept up to the first
incomplete or invalid one (each chunk is decompressed and CRC-checked, so a torn last chunk
is dropped as a whole).  The kept schemas, channels, messages and metadata records are
written to a new, fully indexed MCAP file under the original name, the original is renamed
to ``<file>.truncated`` (never deleted), and ``metadata.yaml`` is rebuilt from the channels
(the previous one is kept as ``metadata.yaml.orig``).  A file that is already valid is left
alone; only a missing or stale ``metadata.yaml`` is rebuilt.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from servo_ros.bag import _mcap
from servo_ros.bag.metadata import (
    METADATA_FILENAME,
    NO_START_NS,
    BagMetadata,
    FileInformation,
    TopicMetadata,
    read_metadata,
    write_metadata,
)
from servo_ros.bag.qos import qos_list_from_yaml
from servo_ros.bag.writer import LIBRARY, Compression, McapSink
from servo_ros.errors import BagError, BagFormatError, ServoError, check_int_range

__all__ = ['RecoverResult', 'recover']


@dataclass(frozen=True)
class RecoverResult:
    """Outcome of :func:`recover`.

    Attributes
    ----------
    kept
        Messages per topic in the recovered bag.
    dropped_bytes
        Bytes of the original data section(s) after the last complete, valid record [B]
        (0 when the data section was complete and only the summary was damaged).
    original_paths
        Where the damaged originals were moved (empty when nothing was rewritten).
    """

    bag_dir: Path
    rewritten: bool
    metadata_rebuilt: bool
    kept: Mapping[str, int]
    message_count: int
    dropped_bytes: int
    original_size: int
    chunks_kept: int
    original_paths: tuple[Path, ...] = ()
    notes: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        return {
            'bag_dir': str(self.bag_dir),
            'rewritten': self.rewritten,
            'metadata_rebuilt': self.metadata_rebuilt,
            'kept': dict(self.kept),
            'message_count': self.message_count,
            'dropped_bytes': self.dropped_bytes,
            'original_size': self.original_size,
            'chunks_kept': self.chunks_kept,
            'original_paths': [str(p) for p in self.original_paths],
            'notes': list(self.notes),
        }


@dataclass(frozen=True)
class _FileOutcome:
    path: Path
    topics: tuple[TopicMetadata, ...]
    t_min: int
    t_max: int
    count: int
    dropped: int
    size: int
    chunks: int
    moved_to: Path | None
    note: str
    rosbag2: Mapping[str, Any]


def _aside(path: Path, suffix: str) -> Path:
    """A free name ``<path><suffix>[.N]`` to move ``path`` to."""
    cand = path.with_name(path.name + suffix)
    n = 1
    while cand.exists():
        cand = path.with_name(f'{path.name}{suffix}.{n}')
        n += 1
    return cand


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _rosbag2_record(buf: Any, offsets: list[int]) -> Mapping[str, Any]:
    """Parsed ``serialized_metadata`` of the last readable ``rosbag2`` metadata record."""
    for off in reversed(offsets):
        try:
            name, data = _mcap.read_metadata_record(buf, off)
            doc = yaml.safe_load(data.get('serialized_metadata', ''))
        except (BagFormatError, yaml.YAMLError):
            continue
        if name == 'rosbag2' and isinstance(doc, Mapping):
            return doc
    return {}


def _topics(
    channels: Mapping[int, _mcap.ChannelRec],
    schemas: Mapping[int, _mcap.SchemaRec],
    counts: Mapping[int, int],
) -> tuple[TopicMetadata, ...]:
    out = []
    for cid in sorted(channels):
        ch = channels[cid]
        schema = schemas.get(ch.schema_id)
        try:
            qos = qos_list_from_yaml(ch.metadata.get('offered_qos_profiles'))
        except BagFormatError:
            qos = ()
        out.append(
            TopicMetadata(
                ch.topic,
                schema.name if schema is not None else '',
                counts.get(cid, 0),
                ch.message_encoding,
                qos,
                ch.metadata.get('topic_type_hash', ''),
            )
        )
    return tuple(out)


def _valid(path: Path, buf: Any, size: int) -> _FileOutcome | None:
    """Describe an intact file, or return None if it needs rebuilding."""
    try:
        s = _mcap.read_summary(buf, size)
    except BagFormatError:
        return None
    if s.statistics is None:
        return None
    st = s.statistics
    meta_offs = [o for o, n in s.metadata if n == 'rosbag2']
    return _FileOutcome(
        path,
        _topics(s.channels, s.schemas, st.channel_message_counts),
        st.message_start_time if st.message_count else NO_START_NS,
        st.message_end_time,
        st.message_count,
        0,
        size,
        len(s.chunks),
        None,
        'intact',
        _rosbag2_record(buf, meta_offs),
    )


def _rebuild(
    path: Path, buf: Any, size: int, chunk_size: int, allow_empty: bool = False
) -> _FileOutcome:
    """Rewrite the readable prefix of a damaged file; move the original aside."""
    try:
        profile, _, data_start = _mcap.read_header(buf, size)
    except BagFormatError as exc:
        if 'truncated' not in str(exc):
            raise BagFormatError(f'{path}: {exc}') from None
        profile, data_start = 'ros2', -1
    if profile != 'ros2':
        raise BagFormatError(f'{path}: MCAP profile is {profile!r}, not ros2')
    if data_start < 0:
        res = _mcap.ScanResult((), len(_mcap.MAGIC), False, 'truncated inside the header')
    else:
        res = _mcap.scan(buf, data_start, size, verify=True)
    chunks = [x for op, x in res.items if op == _mcap.OP_CHUNK]
    if not allow_empty and not chunks and all(op != _mcap.OP_MESSAGE for op, _ in res.items):
        msg = (
            f'{path}: nothing to recover: its {size} bytes hold no complete message '
            '(cut before the first chunk was written); left unchanged'
        )
        raise BagFormatError(msg)
    compression: Compression = 'none'
    if chunks and chunks[0].compression in ('zstd', 'lz4'):
        compression = chunks[0].compression
    tmp = _aside(path, '.recovering')
    sink = McapSink(
        tmp,
        chunk_size=chunk_size,
        chunk_interval_s=float('inf'),
        compression=compression,
        fsync=False,
        clock=time.monotonic,
        library=LIBRARY,
    )
    schema_map: dict[int, int] = {}
    chan_map: dict[int, int] = {}
    schemas: dict[int, _mcap.SchemaRec] = {}
    channels: dict[int, _mcap.ChannelRec] = {}
    meta_offs: list[int] = []
    try:
        for op, item in res.items:
            if op == _mcap.OP_SCHEMA and item.id not in schema_map and item.id != 0:
                schema_map[item.id] = sink.add_schema(item.name, item.encoding, item.data)
                schemas[item.id] = item
            elif op == _mcap.OP_CHANNEL and item.id not in chan_map:
                sid = schema_map.get(item.schema_id, 0)
                chan_map[item.id] = sink.add_channel(item.topic, sid, item.metadata)
                channels[item.id] = item
            elif op == _mcap.OP_CHUNK:
                recs = _mcap.chunk_records(buf, item, verify=True)
                for sub_op, off in _mcap.chunk_items(recs):
                    if sub_op == _mcap.OP_MESSAGE:
                        _copy_message(sink, chan_map, recs, off)
            elif op == _mcap.OP_MESSAGE:
                _copy_message(sink, chan_map, buf, item)
            elif op == _mcap.OP_METADATA:
                name, data = _mcap.read_metadata_record(buf, item)
                if name == 'rosbag2':
                    meta_offs.append(item)
                else:
                    sink.add_metadata(name, data)
        counts = {old: sink.counts[new] for old, new in chan_map.items()}
        topics = _topics(channels, schemas, counts)
        rosbag2 = _rosbag2_record(buf, meta_offs)
        sink.flush()
        outcome_meta = (sink.t_min, sink.t_max, sink.message_count, sink.chunks_closed)
        record = _bag_metadata(
            topics, [(path.name, sink.t_min, sink.t_max, sink.message_count)], rosbag2, None
        )
        sink.add_metadata('rosbag2', {'serialized_metadata': record.serialized()})
        sink.finish()
    except BaseException:
        with contextlib.suppress(Exception):
            sink.finish()
        tmp.unlink(missing_ok=True)
        raise
    moved = _aside(path, '.truncated')
    os.replace(path, moved)
    os.replace(tmp, path)
    _fsync_dir(path.parent)
    t_min, t_max, count, nchunks = outcome_meta
    return _FileOutcome(
        path,
        topics,
        t_min,
        t_max,
        count,
        0 if res.complete else size - res.good_end,
        size,
        nchunks,
        moved,
        res.stop_reason,
        rosbag2,
    )


def _copy_message(sink: McapSink, chan_map: Mapping[int, int], recs: Any, off: int) -> None:
    ch, _, t_log, t_pub, a, b = _mcap.read_message_at(recs, off)
    if ch in chan_map:
        sink.write(chan_map[ch], bytes(recs[a:b]), t_log, t_pub)


def _storage_files(bag_dir: Path, old: BagMetadata | None) -> list[Path]:
    if old is not None and old.relative_file_paths:
        return [bag_dir / Path(p).name for p in old.relative_file_paths]
    return sorted(bag_dir.glob('*.mcap'))


def recover(
    bag_dir: str | os.PathLike[str], *, chunk_size: int = 1024 * 1024, allow_empty: bool = False
) -> RecoverResult:
    """Make the bag at ``bag_dir`` readable again after an interrupted recording.

    Parameters
    ----------
    bag_dir
        Bag directory (``metadata.yaml`` may be missing or stale).
    chunk_size
        Chunk size of the rewritten MCAP file [B].
    allow_empty
        Rebuild a damaged file that holds no complete message as an empty bag (default:
        :class:`BagFormatError`, and nothing is changed).

    Raises
    ------
    BagError
        If the directory does not exist or a file cannot be read, written or renamed.
    BagFormatError
        If the directory holds no MCAP file, a file is not a ros2 MCAP file, or (unless
        ``allow_empty``) a damaged file holds no complete message.
    """
    check_int_range('chunk_size', chunk_size, 1, 2**40)
    path = Path(bag_dir)
    if not path.is_dir():
        msg = f'bag {path} does not exist or is not a directory'
        raise BagError(msg)
    try:
        old: BagMetadata | None = read_metadata(path)
    except ServoError:
        old = None
    files = _storage_files(path, old)
    if not files:
        msg = f'bag {path} holds no .mcap storage file'
        raise BagFormatError(msg)
    outcomes = []
    for f in files:
        try:
            outcomes.append(_recover_file(f, chunk_size, allow_empty))
        except OSError as exc:
            msg = f'cannot recover {f}: {exc.strerror or exc}'
            raise BagError(msg) from None
    return _finish(path, old, outcomes)


def _recover_file(path: Path, chunk_size: int, allow_empty: bool) -> _FileOutcome:
    if not path.is_file():
        msg = f'storage file {path} is missing'
        raise BagFormatError(msg)
    size = path.stat().st_size
    if size < len(_mcap.MAGIC):
        msg = f'{path} is too short to be an MCAP file ({size} bytes)'
        raise BagFormatError(msg)
    with open(path, 'rb') as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        if bytes(buf[: len(_mcap.MAGIC)]) != _mcap.MAGIC:
            msg = f'{path} is not an MCAP file (bad magic)'
            raise BagFormatError(msg)
        intact = _valid(path, buf, size)
        if intact is not None:
            return intact
        return _rebuild(path, buf, size, chunk_size, allow_empty)


def _bag_metadata(
    topics: tuple[TopicMetadata, ...],
    files: list[tuple[str, int, int, int]],
    rosbag2: Mapping[str, Any],
    old: BagMetadata | None,
) -> BagMetadata:
    """Metadata of recovered files given as (name, t_min, t_max, count)."""
    merged: dict[str, TopicMetadata] = {}
    for t in topics:
        prev = merged.get(t.name)
        n = t.message_count + (prev.message_count if prev else 0)
        merged[t.name] = TopicMetadata(
            t.name,
            t.type,
            n,
            t.serialization_format,
            t.offered_qos_profiles,
            t.type_description_hash,
        )
    total = sum(f[3] for f in files)
    starts = [f[1] for f in files if f[3]]
    ends = [f[2] for f in files if f[3]]
    start = min(starts) if starts else NO_START_NS
    custom = rosbag2.get('custom_data') or (old.custom_data if old else {}) or {}
    distro = str(rosbag2.get('ros_distro') or (old.ros_distro if old else '') or 'jazzy')
    return BagMetadata(
        topics=tuple(merged.values()),
        files=tuple(
            FileInformation(name, t0 if n else NO_START_NS, t1 - t0 if n else 0, n)
            for name, t0, t1, n in files
        ),
        starting_time_ns=start,
        duration_ns=max(ends) - start if starts else 0,
        message_count=total,
        custom_data={str(k): str(v) for k, v in dict(custom).items()},
        ros_distro=distro,
    )


def _finish(path: Path, old: BagMetadata | None, outs: list[_FileOutcome]) -> RecoverResult:
    rewritten = any(o.moved_to is not None for o in outs)
    meta = _bag_metadata(
        tuple(t for o in outs for t in o.topics),
        [(o.path.name, o.t_min, o.t_max, o.count) for o in outs],
        next((o.rosbag2 for o in outs if o.rosbag2), {}),
        old,
    )
    stale = old is None or _summary_of(old) != _summary_of(meta)
    if rewritten or stale:
        if (path / METADATA_FILENAME).exists():
            os.replace(path / METADATA_FILENAME, _aside(path / METADATA_FILENAME, '.orig'))
        write_metadata(path, meta)
    return RecoverResult(
        bag_dir=path,
        rewritten=rewritten,
        metadata_rebuilt=rewritten or stale,
        kept={t.name: t.message_count for t in meta.topics},
        message_count=meta.message_count,
        dropped_bytes=sum(o.dropped for o in outs),
        original_size=sum(o.size for o in outs),
        chunks_kept=sum(o.chunks for o in outs),
        original_paths=tuple(o.moved_to for o in outs if o.moved_to is not None),
        notes=tuple(f'{o.path.name}: {o.note}' for o in outs),
    )


def _summary_of(meta: BagMetadata) -> tuple[Any, ...]:
    return (
        meta.message_count,
        meta.starting_time_ns if meta.message_count else None,
        meta.duration_ns,
        sorted((t.name, t.type, t.message_count) for t in meta.topics),
        meta.relative_file_paths,
    )
