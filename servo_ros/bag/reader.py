"""Reader of rosbag2 bag directories with MCAP storage (as written by :mod:`.writer`).

Two access paths:

* :meth:`BagReader.messages` iterates ``BagMessage(topic, type, log_time_ns,
  publish_time_ns, data)`` in file (recording) order, optionally for some topics only;
* :meth:`BagReader.read_topics` / :meth:`BagReader.read_topic` return, per topic, the raw
  CDR payloads as a list of bytes and the times as int64 numpy arrays;
  :meth:`BagReader.batches` yields the same per chunk, for a caller that decodes as it
  reads.  Chunks without a wanted topic are skipped using the chunk indexes, and each
  chunk's Message Index is decoded with numpy, so no Python object is made per message
  except its bytes.

Every failure is a :class:`~servo_ros.errors.BagError` (missing / unreadable path) or a
:class:`~servo_ros.errors.BagFormatError` (truncated, foreign or inconsistent content)
with a one-line message.
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from servo_ros.bag import _mcap
from servo_ros.bag.metadata import BagMetadata, read_metadata
from servo_ros.bag.msgdefs import MessageDefinition
from servo_ros.bag.qos import QosProfile, qos_list_from_yaml
from servo_ros.errors import BagError, BagFormatError, ConfigError, ServoError

__all__ = ['BagMessage', 'BagReader', 'ChannelInfo', 'TopicData', 'log_order']

_DONTNEED: int | None = getattr(mmap, 'MADV_DONTNEED', None)
"""madvise advice that unmaps read pages (Linux, macOS); None where Python lacks it."""
_MAP_AROUND = 2 * 1024 * 1024
"""How far before an access the kernel may map pages in with it [B]: fault-around and large
folios map a whole aligned block (up to a 2 MiB PMD), so reading a chunk maps in the tail of
the one before, after that one was released; each release reaches back this far."""


class BagMessage(NamedTuple):
    """One recorded message."""

    topic: str
    type: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass(frozen=True)
class TopicData:
    """All messages of one topic: payloads and times [ns], index-aligned."""

    topic: str
    type: str
    data: list[bytes]
    log_time_ns: NDArray[np.int64]
    publish_time_ns: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.data)


def log_order(log_time_ns: NDArray[np.int64]) -> NDArray[np.intp] | None:
    """The stable order that sorts messages by log time; ``None`` if they already are."""
    if log_time_ns.size > 1 and np.any(np.diff(log_time_ns) < 0):
        return np.argsort(log_time_ns, kind='stable')
    return None


@dataclass(frozen=True)
class ChannelInfo:
    """A topic as stored in the MCAP file(s)."""

    topic: str
    type: str
    message_encoding: str
    message_count: int
    offered_qos_profiles: tuple[QosProfile, ...]
    type_description_hash: str
    definition: MessageDefinition | None


@contextmanager
def _translate(path: Path) -> Iterator[None]:
    """Turn low-level failures into one-line bag errors (the library boundary)."""
    try:
        yield
    except ServoError:
        raise
    except OSError as exc:
        msg = f'cannot read {path}: {exc.strerror or exc}'
        raise BagError(msg) from None
    except (struct.error, IndexError, ValueError, zlib.error, _mcap.ShortError) as exc:
        msg = f'{path}: malformed MCAP data ({str(exc) or type(exc).__name__})'
        raise BagFormatError(msg) from None


class _File:
    """One mmapped MCAP storage file and its summary."""

    def __init__(self, path: Path) -> None:
        self.path = path
        if not path.is_file():
            msg = f'storage file {path} listed in metadata.yaml is missing'
            raise BagFormatError(msg)
        with _translate(path):
            self.size = path.stat().st_size
            if self.size == 0:
                msg = f'{path} is empty'
                raise BagFormatError(msg)
            with open(path, 'rb') as f:
                self.buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            with _translate(path):
                self.summary = _mcap.read_summary(self.buf, self.size)
            if self.summary.profile != 'ros2':
                msg = f'MCAP profile is {self.summary.profile!r}, not ros2'
                raise BagFormatError(msg)
        except BagFormatError as exc:
            self.buf.close()
            msg = f'{path}: {exc}'
            if 'truncated' in str(exc):
                msg += f'; repair it with: servo-ros bag recover {path.parent}'
            raise BagFormatError(msg) from None
        except BaseException:
            self.buf.close()
            raise
        s = self.summary
        self.topic_of = {c.id: c.topic for c in s.channels.values()}
        self.units: list[tuple[int, Any]] = sorted(
            [(c.offset, c) for c in s.chunks] + [(o, None) for o in s.loose_messages],
            key=lambda u: u[0],
        )

    def type_of(self, channel_id: int) -> str:
        ch = self.summary.channels[channel_id]
        schema = self.summary.schemas.get(ch.schema_id)
        return schema.name if schema is not None else ''

    def release(self, start: int, end: int) -> None:
        """Drop the mapped pages of bytes ``[start, end)`` from this process's resident set.

        Every read copies what it needs out of the map, so a chunk's pages are dead once it is
        decoded; without this, reading a bag end to end keeps all of it resident (counted in
        RSS, though clean and reclaimable).  The range is widened by :data:`_MAP_AROUND` at its
        start.  The pages stay in the page cache, and a later read of the range faults them
        back in from there.
        """
        if _DONTNEED is None or end <= start:
            return
        lo = max(0, start - _MAP_AROUND)
        lo -= lo % mmap.PAGESIZE
        try:
            self.buf.madvise(_DONTNEED, lo, min(end, self.size) - lo)
        except (OSError, ValueError):  # advice only: a kernel that refuses it loses nothing
            return

    def close(self) -> None:
        self.buf.close()


class BagReader:
    """Open a bag directory for reading (a context manager).

    Parameters
    ----------
    bag_dir
        The directory holding ``metadata.yaml`` and the ``.mcap`` file(s).

    Raises
    ------
    BagError
        If the directory does not exist or cannot be read.
    BagFormatError
        If ``metadata.yaml`` is missing or invalid, the storage is not MCAP, or a storage
        file is truncated (run :func:`servo_ros.bag.recover`) or foreign.
    """

    def __init__(self, bag_dir: str | os.PathLike[str]) -> None:
        path = Path(bag_dir)
        if not path.exists():
            msg = f'bag {path} does not exist'
            raise BagError(msg)
        if not path.is_dir():
            msg = f'bag {path} is not a directory'
            raise BagError(msg)
        self.path = path
        self.metadata: BagMetadata = read_metadata(path)
        if self.metadata.storage_identifier != 'mcap':
            msg = f'bag {path} uses storage {self.metadata.storage_identifier!r}, not mcap'
            raise BagFormatError(msg)
        self._files: list[_File] = []
        try:
            for rel in self.metadata.relative_file_paths:
                self._files.append(_File(path / Path(rel).name))
        except BaseException:
            self.close()
            raise
        self.channels = self._collect_channels()

    # ------------------------------------------------------------------ description

    def _collect_channels(self) -> dict[str, ChannelInfo]:
        yaml_topics = {t.name: t for t in self.metadata.topics}
        counts: dict[str, int] = {}
        first: dict[str, tuple[_File, int]] = {}
        for f in self._files:
            stats = f.summary.statistics
            per = stats.channel_message_counts if stats is not None else None
            for cid, ch in f.summary.channels.items():
                first.setdefault(ch.topic, (f, cid))
                n = per.get(cid, 0) if per is not None else self._count(f, cid)
                counts[ch.topic] = counts.get(ch.topic, 0) + n
        out: dict[str, ChannelInfo] = {}
        for topic, (f, cid) in first.items():
            ch = f.summary.channels[cid]
            schema = f.summary.schemas.get(ch.schema_id)
            with _translate(f.path):
                qos_text = ch.metadata.get('offered_qos_profiles')
                if qos_text is not None:
                    qos = qos_list_from_yaml(qos_text)
                else:
                    qos = yaml_topics[topic].offered_qos_profiles if topic in yaml_topics else ()
            hash_str = ch.metadata.get('topic_type_hash', '')
            if not hash_str and topic in yaml_topics:
                hash_str = yaml_topics[topic].type_description_hash
            definition = None
            if schema is not None and schema.encoding in ('ros2msg', 'ros2idl'):
                try:
                    definition = MessageDefinition(
                        schema.name, schema.encoding, schema.data.decode('utf-8'), hash_str
                    )
                except (ServoError, UnicodeDecodeError):
                    definition = None
            out[topic] = ChannelInfo(
                topic,
                schema.name if schema is not None else '',
                ch.message_encoding,
                counts[topic],
                qos,
                hash_str,
                definition,
            )
        return out

    def _count(self, f: _File, cid: int) -> int:
        return sum(len(c.log_time) for _, c in self._columns(f, {cid}))

    @property
    def topics(self) -> dict[str, str]:
        """Topic name -> type name, for every topic stored in the MCAP file(s)."""
        return {t: c.type for t, c in self.channels.items()}

    @property
    def files(self) -> tuple[Path, ...]:
        return tuple(f.path for f in self._files)

    @property
    def chunk_count(self) -> int:
        return sum(len(f.summary.chunks) for f in self._files)

    @property
    def libraries(self) -> tuple[str, ...]:
        """MCAP header ``library`` strings of the storage files."""
        return tuple(f.summary.library for f in self._files)

    def time_range(self) -> tuple[int, int | None, int | None]:
        """(message count, first log time, last log time) [ns], from the MCAP statistics."""
        total, t0, t1 = 0, None, None
        for f in self._files:
            st = f.summary.statistics
            if st is not None:
                n, lo, hi = st.message_count, st.message_start_time, st.message_end_time
            else:
                logs = [c.log_time for _, c in self._columns(f, None)]
                n = sum(x.size for x in logs)
                lo = min(int(x.min()) for x in logs if x.size) if n else 0
                hi = max(int(x.max()) for x in logs if x.size) if n else 0
            if n:
                total += n
                t0 = lo if t0 is None else min(t0, lo)
                t1 = hi if t1 is None else max(t1, hi)
        return total, t0, t1

    def metadata_records(self, name: str) -> list[dict[str, str]]:
        """Content of the MCAP metadata records called ``name`` (e.g. ``rosbag2``)."""
        out = []
        for f in self._files:
            for off, rec_name in f.summary.metadata:
                if rec_name == name:
                    with _translate(f.path):
                        out.append(_mcap.read_metadata_record(f.buf, off)[1])
        return out

    # ------------------------------------------------------------------ messages

    def _wanted(self, topics: Iterable[str] | None) -> set[str] | None:
        if topics is None:
            return None
        wanted = {topics} if isinstance(topics, str) else set(topics)
        unknown = sorted(wanted - set(self.channels))
        if unknown:
            msg = f'parameter topics: bag {self.path} has no topic {", ".join(unknown)}'
            raise ConfigError(msg)
        return wanted

    def _columns(self, f: _File, cids: set[int] | None) -> Iterator[tuple[bytes, _mcap.Columns]]:
        """(records, columns) of the wanted channels per storage unit, in file order."""
        ends = [u[0] for u in f.units[1:]] + [f.size] * bool(f.units)
        for (offset, chunk), end in zip(f.units, ends, strict=True):
            with _translate(f.path):
                if chunk is None:
                    yield self._loose(f, offset, cids)
                    continue
                mio = chunk.message_index_offsets
                if mio and cids is not None and not cids.intersection(mio):
                    continue
                recs = _mcap.chunk_records(f.buf, chunk, verify=True)
                if mio:
                    offs = _mcap.indexed_offsets(f.buf, chunk, cids)
                else:
                    offs = _mcap.scanned_offsets(recs, cids)
                cols = _mcap.columns_from_offsets(recs, offs)
            # the chunk and its message indexes, up to the next unit: all copied out above
            f.release(offset, end)
            yield recs, cols

    def _loose(self, f: _File, offset: int, cids: set[int] | None) -> tuple[bytes, _mcap.Columns]:
        ch, _, t_log, t_pub, a, b = _mcap.read_message_at(f.buf, offset)
        keep = cids is None or ch in cids
        recs = bytes(f.buf[a:b]) if keep else b''

        def arr(v: int) -> NDArray[np.int64]:
            return np.array([v] if keep else [], dtype=np.int64)

        return recs, _mcap.Columns(arr(ch), arr(t_log), arr(t_pub), arr(0), arr(b - a))

    def messages(self, topics: Iterable[str] | str | None = None) -> Iterator[BagMessage]:
        """Yield every message (of ``topics`` if given) in file order.

        File order is recording order; it is log-time order when the recorder's log
        times did not go backwards.
        """
        wanted = self._wanted(topics)
        for f in self._files:
            cids = None if wanted is None else {c for c, t in f.topic_of.items() if t in wanted}
            types = {c: f.type_of(c) for c in f.topic_of}
            for recs, cols in self._columns(f, cids):
                for ch, t_log, t_pub, a, b in zip(
                    cols.channel.tolist(),
                    cols.log_time.tolist(),
                    cols.publish_time.tolist(),
                    cols.start.tolist(),
                    cols.stop.tolist(),
                    strict=True,
                ):
                    yield BagMessage(f.topic_of[ch], types[ch], t_log, t_pub, recs[a:b])

    def batches(self, topics: Iterable[str] | None = None) -> Iterator[TopicData]:
        """Yield the messages of ``topics`` (default: all) per storage unit and topic.

        One :class:`TopicData` per topic present in each chunk (or unchunked message), in
        file order: a caller that decodes each batch as it comes (:func:`load_run`) holds
        only one chunk's payloads as bytes at a time.
        """
        wanted = self._wanted(topics)
        names = set(self.channels) if wanted is None else wanted
        for f in self._files:
            cids = {c for c, t in f.topic_of.items() if t in names}
            if not cids:
                continue
            for recs, cols in self._columns(f, cids):
                for cid in np.unique(cols.channel).tolist():
                    topic = f.topic_of[cid]
                    mask = cols.channel == cid
                    payloads = [
                        recs[a:b]
                        for a, b in zip(
                            cols.start[mask].tolist(), cols.stop[mask].tolist(), strict=True
                        )
                    ]
                    yield TopicData(
                        topic,
                        self.channels[topic].type,
                        payloads,
                        cols.log_time[mask],
                        cols.publish_time[mask],
                    )

    def read_topics(
        self, topics: Iterable[str] | None = None, *, sort: bool = True
    ) -> dict[str, TopicData]:
        """Return all messages of ``topics`` (default: all) as columns, in one pass.

        Parameters
        ----------
        topics
            Topic names; every one must exist in the bag.
        sort
            Order each topic by log time (stable); otherwise file order.
        """
        wanted = self._wanted(topics)
        names = sorted(self.channels) if wanted is None else sorted(wanted)
        data: dict[str, list[bytes]] = {t: [] for t in names}
        logs: dict[str, list[NDArray[np.int64]]] = {t: [] for t in names}
        pubs: dict[str, list[NDArray[np.int64]]] = {t: [] for t in names}
        for b in self.batches(names):
            data[b.topic].extend(b.data)
            logs[b.topic].append(b.log_time_ns)
            pubs[b.topic].append(b.publish_time_ns)
        out: dict[str, TopicData] = {}
        for t in names:
            log = np.concatenate(logs[t]) if logs[t] else np.zeros(0, np.int64)
            pub = np.concatenate(pubs[t]) if pubs[t] else np.zeros(0, np.int64)
            payloads = data[t]
            order = log_order(log) if sort else None
            if order is not None:
                log, pub = log[order], pub[order]
                payloads = [payloads[i] for i in order.tolist()]
            out[t] = TopicData(t, self.channels[t].type, payloads, log, pub)
        return out

    def read_topic(self, topic: str, *, sort: bool = True) -> TopicData:
        """Return all messages of one topic as columns (see :meth:`read_topics`)."""
        return self.read_topics([topic], sort=sort)[topic]

    # ------------------------------------------------------------------ lifetime

    def close(self) -> None:
        """Release the memory maps."""
        for f in self._files:
            f.close()
        self._files = []

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def counts(self) -> Mapping[str, int]:
        """Messages per topic according to the MCAP statistics."""
        return {t: c.message_count for t, c in self.channels.items()}
