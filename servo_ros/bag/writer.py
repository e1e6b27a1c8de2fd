"""Writer of rosbag2-compatible bag directories with MCAP storage.

A bag is ``<parent>/<name>/`` holding ``metadata.yaml`` and ``<name>_0.mcap``, laid out as
rosbag2 Jazzy (``rosbag2_storage_mcap``) writes them: profile ``ros2``, one ``ros2msg``
schema per type, ``cdr`` channels with ``offered_qos_profiles`` and ``topic_type_hash``
metadata, chunked records with message indexes, a summary (schemas, channels, statistics,
chunk and metadata indexes, summary offsets), and a ``rosbag2`` metadata record holding
``serialized_metadata`` (written at open and again at close, as rosbag2 does).

Crash safety: a chunk is closed as soon as it holds ``chunk_size`` bytes or has been open
for ``chunk_interval_s`` seconds (checked at every write and by :meth:`BagWriter.tick`);
closing a chunk writes it and its message index to the file and flushes (``fsync`` on
request).  After a SIGKILL at most the open chunk is lost and :func:`servo_ros.bag.recover`
rebuilds a valid bag from the rest.  ``metadata.yaml`` is written at open (zero counts),
whenever a topic is added, and at :meth:`BagWriter.close`.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from operator import index
from pathlib import Path
from typing import IO, Literal

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from servo_ros import __version__
from servo_ros.bag.mcap_state import OpenChunk, spill_chunk_indices
from servo_ros.bag.metadata import (
    METADATA_FILENAME,
    NO_START_NS,
    BagMetadata,
    FileInformation,
    TopicMetadata,
    write_metadata,
)
from servo_ros.bag.msgdefs import MessageDefinition, message_definition, normalize_type_name
from servo_ros.bag.qos import QosProfile, qos_list_to_channel_string
from servo_ros.errors import BagError, ConfigError, check_int_range, check_positive

__all__ = ['LIBRARY', 'BagWriter', 'Compression', 'McapSink', 'resolve_bag_dir']

Compression = Literal['none', 'zstd', 'lz4']
LIBRARY = f'servo_ros/{__version__}; {LIBRARY_IDENTIFIER}'
_COMPRESSION = {
    'none': CompressionType.NONE,
    'zstd': CompressionType.ZSTD,
    'lz4': CompressionType.LZ4,
}
_U64 = 2**64
_RECORD_OVERHEAD = 31  # message record: opcode, length, channel, sequence, log and publish


def resolve_bag_dir(parent: str | os.PathLike[str], name: str, *, overwrite: bool = False) -> Path:
    """Return ``<parent>/<name>`` after the safety checks, ready to be created.

    Raises
    ------
    BagError
        If ``name`` resolves outside ``parent`` (``..``, absolute paths, symlinks), the
        target exists and ``overwrite`` is false, or the target exists but is not a bag
        (a directory with ``metadata.yaml`` or ``*.mcap``) and so is never deleted.
    """
    if not isinstance(name, str) or not name.strip() or '\x00' in name:
        msg = f'bag name {name!r} is empty or invalid'
        raise BagError(msg)
    base = Path(parent).resolve()
    target = (base / name).resolve()
    if target == base or not target.is_relative_to(base):
        msg = f'bag name {name!r} resolves to {target}, outside the parent directory {base}'
        raise BagError(msg)
    if target.exists() or target.is_symlink():
        if not target.is_dir():
            msg = f'{target} exists and is not a bag directory'
            raise BagError(msg)
        entries = list(target.iterdir())
        if entries and not overwrite:
            msg = (
                f'bag {target} already exists (servo-ros run --overwrite, the recorder '
                'parameter overwrite:=true or BagWriter(overwrite=True) replace it)'
            )
            raise BagError(msg)
        is_bag = any(e.name == METADATA_FILENAME or e.suffix == '.mcap' for e in entries)
        if entries and not is_bag:
            msg = f'{target} exists and is not a bag; refusing to delete it'
            raise BagError(msg)
        if entries:
            try:
                shutil.rmtree(target)
            except OSError as exc:
                msg = f'cannot remove the existing bag {target}: {exc}'
                raise BagError(msg) from None
    return target


def _as_times(log_time: object, publish_time: object) -> tuple[int, int]:
    """Accept integer-like times (e.g. numpy integers); refuse floats and others."""
    try:
        return index(log_time), index(publish_time)  # type: ignore[arg-type]
    except TypeError:
        msg = f'log_time_ns = {log_time!r}, publish_time_ns = {publish_time!r} must be int'
        raise ConfigError(msg) from None


class McapSink:
    """An ``mcap.writer.Writer`` on a new file with a size- and time-bounded chunk policy.

    Counts messages per channel and the log-time range.  Not thread-safe.  Messages go
    straight into the writer's open chunk (``mcap_state.OpenChunk``, the same bytes) unless
    ``direct`` is false or the writer does not look as expected: then through
    ``Writer.add_message``.  The chunk indexes wait for the summary on disk
    (``mcap_state.ChunkIndexSpill``; mcap 1.6 holds them in a list otherwise): what stays in
    RAM does not grow with the file.
    """

    def __init__(
        self,
        path: Path,
        *,
        chunk_size: int,
        chunk_interval_s: float,
        compression: Compression,
        fsync: bool,
        clock: Callable[[], float],
        library: str = LIBRARY,
        direct: bool = True,
    ) -> None:
        self.path = path
        self.chunk_size = chunk_size
        self.chunk_interval_s = chunk_interval_s
        self.fsync = fsync
        self.counts: dict[int, int] = {}
        self.t_min = NO_START_NS
        self.t_max = 0
        self.chunks_closed = 0
        self._clock = clock
        try:
            self._file: IO[bytes] = open(path, 'xb')  # noqa: SIM115 - closed in finish()
        except OSError as exc:
            msg = f'cannot create {path}: {exc}'
            raise BagError(msg) from None
        # The mcap Writer never closes a chunk by itself (huge chunk_size): this class does,
        # so it knows when a chunk reached the file and can flush / fsync it.
        self._w = Writer(
            self._file, chunk_size=2**62, compression=_COMPRESSION[compression], enable_crcs=True
        )
        self._index = spill_chunk_indices(self._w, path.parent)
        self._w.start(profile='ros2', library=library)
        fast = OpenChunk.attach(self._w) if direct else None
        self._add = self._w.add_message if fast is None else fast.add
        self._bytes = 0
        self._t_open = clock()
        self._open = True

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        return int(self._w.register_schema(name=name, encoding=encoding, data=data))

    def add_channel(self, topic: str, schema_id: int, metadata: Mapping[str, str]) -> int:
        cid = self._w.register_channel(
            topic=topic, message_encoding='cdr', schema_id=schema_id, metadata=dict(metadata)
        )
        self.counts[cid] = 0
        return cid

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._w.add_metadata(name, dict(data))

    def write(self, channel_id: int, data: bytes, log_time: int, publish_time: int) -> None:
        """Append one message to the open chunk; close the chunk when it is full or old."""
        if type(log_time) is not int or type(publish_time) is not int:
            log_time, publish_time = _as_times(log_time, publish_time)
        if type(data) is not bytes and not isinstance(data, bytearray | memoryview):
            msg = f'message data must be bytes, got {type(data).__name__}'
            raise ConfigError(msg)
        if log_time < 0 or publish_time < 0 or log_time >= _U64 or publish_time >= _U64:
            msg = f'log_time_ns = {log_time}, publish_time_ns = {publish_time}: allowed [0, 2**64)'
            raise ConfigError(msg)
        self._add(channel_id, log_time, data, publish_time)
        self.counts[channel_id] += 1
        if log_time < self.t_min:
            self.t_min = log_time
        if log_time > self.t_max:
            self.t_max = log_time
        self._bytes += _RECORD_OVERHEAD + len(data)
        if self._bytes >= self.chunk_size or self._clock() - self._t_open >= self.chunk_interval_s:
            self.flush()

    def tick(self) -> bool:
        """Close the open chunk if it is older than the interval; return whether it did."""
        if self._open and self._bytes and self._clock() - self._t_open >= self.chunk_interval_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk (if it has messages), write it out and flush the file."""
        try:
            if self._bytes:
                self.chunks_closed += 1
            self._w.flush()  # type: ignore[no-untyped-call]
            if self.fsync:
                os.fsync(self._file.fileno())
        except OSError as exc:
            msg = f'cannot write {self.path}: {exc}'
            raise BagError(msg) from None
        self._bytes = 0
        self._t_open = self._clock()

    def finish(self) -> None:
        """Write the last chunk, the summary and the footer, fsync and close the file."""
        if not self._open:
            return
        self._open = False
        try:
            if self._bytes:
                self.chunks_closed += 1
            self._w.finish()  # type: ignore[no-untyped-call]
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as exc:
            msg = f'cannot finish {self.path}: {exc}'
            raise BagError(msg) from None
        finally:
            self._file.close()
            if self._index is not None:
                self._index.close()

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


@dataclass(frozen=True)
class _Topic:
    channel_id: int
    meta: TopicMetadata


class BagWriter:
    """Write a rosbag2 (MCAP) bag directory ``<parent>/<name>/`` from raw CDR payloads.

    Parameters
    ----------
    parent
        Directory in which the bag directory is created (created if missing).
    name
        Bag directory name; must resolve inside ``parent``.
    overwrite
        Replace an existing bag of that name (never deletes a directory that is not a bag).
    chunk_size
        A chunk is closed once it holds this many bytes [B].
    chunk_interval_s
        A chunk is closed once it has been open this long [s] (at the next write or
        :meth:`tick`), bounding the data lost on a crash.
    compression
        Chunk compression (``none`` is rosbag2's default).
    fsync
        ``os.fsync`` the file whenever a chunk is closed.
    custom_data
        ``custom_data`` of the metadata (str -> str).
    ros_distro
        ``ros_distro`` of the metadata.
    search_paths
        Extra install prefixes searched for message definitions.
    clock
        Monotonic clock [s] used for the chunk interval (injectable for tests).

    Notes
    -----
    Not thread-safe: call from one thread (the recorder's executor).  The writer is also a
    context manager; leaving the block closes (finalises) the bag even on an exception.
    """

    def __init__(
        self,
        parent: str | os.PathLike[str],
        name: str,
        *,
        overwrite: bool = False,
        chunk_size: int = 1024 * 1024,  # the mcap C++ library's default
        chunk_interval_s: float = 1.0,
        compression: Compression = 'none',
        fsync: bool = False,
        custom_data: Mapping[str, str] | None = None,
        ros_distro: str = 'jazzy',
        search_paths: Sequence[str | os.PathLike[str]] = (),
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        check_int_range('chunk_size', chunk_size, 1, 2**40)
        check_positive('chunk_interval_s', chunk_interval_s)
        if compression not in _COMPRESSION:
            msg = f'parameter compression = {compression!r} must be one of none, zstd, lz4'
            raise ConfigError(msg)
        self._custom = dict(custom_data or {})
        self._distro = ros_distro
        BagMetadata((), (), custom_data=self._custom)  # validates custom_data
        self._search = tuple(search_paths)
        bag_dir = resolve_bag_dir(parent, name, overwrite=overwrite)
        try:
            bag_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            msg = f'cannot create the bag directory {bag_dir}: {exc}'
            raise BagError(msg) from None
        self.path = bag_dir
        self.file_name = f'{bag_dir.name}_0.mcap'
        self._sink = McapSink(
            bag_dir / self.file_name,
            chunk_size=chunk_size,
            chunk_interval_s=float(chunk_interval_s),
            compression=compression,
            fsync=fsync,
            clock=clock,
        )
        self._topics: dict[str, _Topic] = {}
        self._channel_of: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._closed = False
        initial = self.metadata()
        self._sink.add_metadata('rosbag2', {'serialized_metadata': initial.serialized()})
        self._sink.flush()
        write_metadata(bag_dir, initial)

    @property
    def mcap_path(self) -> Path:
        """Path of the MCAP storage file."""
        return self.path / self.file_name

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def chunks_closed(self) -> int:
        """Chunks written to the file so far."""
        return self._sink.chunks_closed

    def add_topic(
        self,
        name: str,
        type_name: str,
        *,
        qos: Sequence[QosProfile] = (),
        definition: MessageDefinition | None = None,
        type_hash: str | None = None,
    ) -> None:
        """Register a topic (and its type's schema on first use).

        Parameters
        ----------
        name
            Absolute topic name, e.g. ``/joint_states``.
        type_name
            ``pkg/msg/Type``.
        qos
            Offered QoS profiles of the publishers (rosbag2 records one per publisher).
        definition
            Schema to store; looked up in the installed interfaces when omitted.
        type_hash
            ``type_description_hash`` to record; defaults to the definition's hash.

        Raises
        ------
        ConfigError
            Bad name or type, type not installed, or the topic exists with another type.
        """
        self._check_open()
        full_type = normalize_type_name(type_name)
        if name in self._topics:
            if self._topics[name].meta.type != full_type:
                msg = (
                    f'topic {name!r} was added with type {self._topics[name].meta.type}, '
                    f'not {full_type}'
                )
                raise ConfigError(msg)
            return
        if definition is None:
            definition = message_definition(full_type, search_paths=self._search)
        elif definition.type_name != full_type:
            msg = f'definition is for {definition.type_name}, topic {name!r} is {full_type}'
            raise ConfigError(msg)
        hash_str = definition.type_hash if type_hash is None else type_hash
        meta = TopicMetadata(name, full_type, 0, 'cdr', tuple(qos), hash_str)
        if full_type not in self._schemas:
            self._schemas[full_type] = self._sink.add_schema(
                full_type, definition.encoding, definition.text.encode('utf-8')
            )
        cid = self._sink.add_channel(
            name,
            self._schemas[full_type],
            {
                'offered_qos_profiles': qos_list_to_channel_string(meta.offered_qos_profiles),
                'topic_type_hash': hash_str,
            },
        )
        self._topics[name] = _Topic(cid, meta)
        self._channel_of[name] = cid
        write_metadata(self.path, self.metadata())

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Record one serialized (CDR) message.

        Parameters
        ----------
        topic
            A topic registered with :meth:`add_topic`.
        data
            Raw CDR bytes as received.
        log_time_ns
            Receive time [ns] (rosbag2: ``recv_timestamp``, MCAP ``log_time``).
        publish_time_ns
            Source time [ns] (rosbag2: ``send_timestamp``, MCAP ``publish_time``).
        """
        try:
            cid = self._channel_of[topic]
        except KeyError:
            self._check_open()
            msg = f'topic {topic!r} was not added; call add_topic() first'
            raise ConfigError(msg) from None
        self._sink.write(cid, data, log_time_ns, publish_time_ns)

    def tick(self) -> bool:
        """Close the open chunk if it is older than ``chunk_interval_s`` (call from a timer)."""
        return False if self._closed else self._sink.tick()

    def flush(self) -> None:
        """Close the open chunk now and flush it to the file."""
        self._check_open()
        self._sink.flush()

    def message_counts(self) -> dict[str, int]:
        """Messages written so far per topic."""
        return {n: self._sink.counts[t.channel_id] for n, t in self._topics.items()}

    def metadata(self) -> BagMetadata:
        """Metadata describing what has been written so far."""
        s = self._sink
        counts = self.message_counts()
        total = sum(counts.values())
        start = s.t_min if total else NO_START_NS
        duration = s.t_max - s.t_min if total else 0
        topics = tuple(
            TopicMetadata(
                t.meta.name,
                t.meta.type,
                counts[n],
                'cdr',
                t.meta.offered_qos_profiles,
                t.meta.type_description_hash,
            )
            for n, t in self._topics.items()
        )
        files = (FileInformation(self.file_name, start, duration, total),)
        return BagMetadata(
            topics=topics,
            files=files,
            starting_time_ns=start,
            duration_ns=duration,
            message_count=total,
            custom_data=self._custom,
            ros_distro=self._distro,
        )

    def close(self) -> BagMetadata:
        """Finalise: last chunk, ``rosbag2`` metadata record, summary, footer, metadata.yaml.

        Idempotent; returns the final metadata.
        """
        meta = self.metadata()
        if self._closed:
            return meta
        self._closed = True
        self._channel_of = {}
        self._sink.flush()
        self._sink.add_metadata('rosbag2', {'serialized_metadata': meta.serialized()})
        self._sink.finish()
        write_metadata(self.path, meta)
        return meta

    def _check_open(self) -> None:
        if self._closed:
            msg = f'bag writer for {self.path} is closed'
            raise BagError(msg)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
