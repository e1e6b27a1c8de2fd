"""Where the bag writer works inside ``mcap.writer.Writer`` (mcap 1.x), and why.

Two paths that mcap's public API does not offer, each on the writer's private (name-mangled)
state, each checked before use and falling back to the public path, and each tested to
write the same file byte for byte (tests/bag/test_writer.py):

* :class:`OpenChunk`: a message appended straight to the open chunk (~1.5 us instead of
  ``add_message``'s ~4.4 us of CPU; a recorder writes six per step);
* :class:`ChunkIndexSpill`: the chunk indexes kept for the summary in a temporary file
  instead of a list that grows with the file (:func:`spill_chunk_indices`).
"""

from __future__ import annotations

import os
import struct
import sys
import tempfile
from array import array
from collections.abc import Iterator
from io import BytesIO
from pathlib import Path
from typing import IO, Any, cast

from mcap._chunk_builder import ChunkBuilder
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import ChunkIndex, MessageIndex, Statistics
from mcap.writer import Writer

__all__ = ['CHUNK_INDICES', 'ChunkIndexSpill', 'OpenChunk', 'PackedIndex', 'spill_chunk_indices']

MESSAGE_HEAD = struct.Struct('<BQHIQQ')  # a message record's head (sequence 0, as add_message)
OP_MESSAGE = 5
CHUNK_INDICES = '_Writer__chunk_indices'
"""mcap 1.6 ``Writer``'s list of ``ChunkIndex``, one per chunk, held until ``finish()``."""


class PackedIndex(MessageIndex):
    """A chunk's message index of one channel, kept as packed ``(log_time, offset)`` pairs.

    ``MessageIndex.write`` packs two integers per message in Python at every chunk close;
    this writes the same record from one ``array('Q')`` (little-endian hosts only, see
    :meth:`OpenChunk.attach`).
    """

    def __init__(self, channel_id: int) -> None:
        super().__init__(channel_id=channel_id, records=[])
        self.packed = array('Q')

    def write(self, stream: RecordBuilder) -> None:
        data = self.packed.tobytes()
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(data))
        stream.write(data)
        stream.finish_record()  # type: ignore[no-untyped-call]


class OpenChunk:
    """Message records appended straight to the open chunk of an ``mcap.writer.Writer``.

    ``Writer.add_message`` costs ~4.4 us of CPU per message here (a ``Message`` record, the
    statistics, the chunk builder's generic record writer); a recorder in the composed
    container writes six per step.  This does the same in ~1.5 us: one ``struct`` call and
    a few updates of the writer's state -- the chunk builder's buffer, message index, time
    range and count, and the file statistics -- so that the file is byte for byte what
    ``add_message`` writes (tests/bag/test_writer.py).  That state is the writer's own
    (mcap 1.x, name-mangled): :meth:`attach` returns None when it does not look as expected
    and the sink then calls ``add_message``.
    """

    __slots__ = ('_cb', '_indices', '_stats')

    def __init__(self, cb: ChunkBuilder, stats: Statistics) -> None:
        self._cb = cb
        self._stats = stats
        self._indices = cast('dict[int, PackedIndex]', cb.message_indices)  # only these

    @classmethod
    def attach(cls, w: Writer) -> OpenChunk | None:
        cb: Any = getattr(w, '_Writer__chunk_builder', None)
        stats: Any = getattr(w, '_Writer__statistics', None)
        if not isinstance(cb, ChunkBuilder) or not isinstance(stats, Statistics):
            return None
        if sys.byteorder != 'little' or array('Q').itemsize != 8:
            return None  # PackedIndex writes the array's bytes as they are
        rw = getattr(cb, 'record_writer', None)
        fields = ('message_indices', 'num_messages', 'message_start_time', 'message_end_time')
        if not isinstance(getattr(rw, '_buffer', None), BytesIO) or not all(
            hasattr(cb, f) for f in fields
        ):
            return None
        if not isinstance(cb.message_indices, dict) or not isinstance(
            stats.channel_message_counts, dict
        ):
            return None
        return cls(cb, stats)

    def add(self, channel_id: int, log_time: int, data: bytes, publish_time: int) -> None:
        """``Writer.add_message(channel_id, log_time, data, publish_time)``."""
        cb, st = self._cb, self._stats
        buf = cb.record_writer._buffer  # replaced by a new one when a chunk closes
        offset = buf.tell()
        buf.write(
            MESSAGE_HEAD.pack(OP_MESSAGE, 22 + len(data), channel_id, 0, log_time, publish_time)
        )
        buf.write(data)
        idx = self._indices.get(channel_id)
        if idx is None:
            idx = self._indices[channel_id] = PackedIndex(channel_id)
        idx.packed.extend((log_time, offset))
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        cb.num_messages += 1
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1


class ChunkIndexSpill:
    """The chunk indexes of a file being written, in an unnamed temporary file, not in RAM.

    ``mcap.writer.Writer`` appends one ``ChunkIndex`` per chunk to a list that it holds until
    ``finish()`` writes the summary: ~270 B of Python objects per chunk (the record, its
    ``message_index_offsets`` dict of one entry per channel in the chunk), 2 chunks per
    second in the real-time loop (1 s ``chunk_interval``), 0.03 MiB/min that a recorder
    running for hours kept (tracemalloc, 5-minute run).  This stand-in for that list writes
    each index as its MCAP record (73 B + 10 B per channel: 133 B for 6) to a temporary file
    (RAM: the file's buffer) and reads them back, in order, when ``finish()`` iterates over
    them: the summary holds the same records.

    Parameters
    ----------
    directory : Path
        Where the temporary file is created (the bag's directory: the same file system).
    """

    def __init__(self, directory: Path) -> None:
        self._file: IO[bytes] = tempfile.TemporaryFile(dir=directory)  # noqa: SIM115
        self._n = 0

    def append(self, index: ChunkIndex) -> None:
        """Keep one chunk index (what ``Writer`` does to its list)."""
        b = RecordBuilder()
        index.write(b)
        self._file.write(b.end())  # type: ignore[no-untyped-call]
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[ChunkIndex]:
        f = self._file
        f.flush()
        f.seek(0)
        stream = ReadDataStream(f)
        try:
            for _ in range(self._n):
                stream.read1()  # opcode
                stream.read8()  # record length
                yield ChunkIndex.read(stream)
        finally:
            f.seek(0, os.SEEK_END)

    def close(self) -> None:
        """Drop the temporary file."""
        self._file.close()


def spill_chunk_indices(w: Writer, directory: Path) -> ChunkIndexSpill | None:
    """Give ``w`` a :class:`ChunkIndexSpill` in ``directory`` for its chunk indexes (None,
    and ``w`` unchanged, if it does not keep them in a list as mcap 1.6 does)."""
    if not isinstance(getattr(w, CHUNK_INDICES, None), list):
        return None
    spill = ChunkIndexSpill(directory)
    setattr(w, CHUNK_INDICES, spill)
    return spill
