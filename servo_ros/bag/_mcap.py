"""Minimal MCAP record parser (private): summary, sequential scan, chunk decoding.

Written from the MCAP specification (https://mcap.dev/spec): little-endian records
``<opcode u8><length u64><body>`` between a leading and a trailing magic.  The
``mcap`` package is used for writing; reading is done here because the bag layer needs
(a) tolerant sequential scanning of truncated files for recovery and (b) a vectorised path
that turns the Message Index of a chunk into numpy columns without a per-message Python
object.  Errors are :class:`servo_ros.errors.BagFormatError` with one-line messages.
"""

from __future__ import annotations

import dataclasses
import struct
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from servo_ros.errors import BagFormatError

MAGIC = b'\x89MCAP0\r\n'
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 7, 8, 9, 10
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 11, 12, 13, 14, 15
FOOTER_SIZE = 1 + 8 + 8 + 8 + 4
MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8  # opcode, length, channel, sequence, log, publish

_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')
_OPLEN = struct.Struct('<BQ')
_MSG = struct.Struct('<HIQQ')
_CHUNK_HEAD = struct.Struct('<QQQI')


class ShortError(Exception):
    """A record extends past the available bytes (truncated file)."""


@dataclass(frozen=True)
class SchemaRec:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelRec:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: Mapping[str, str]


@dataclass(frozen=True)
class ChunkInfo:
    offset: int  # of the chunk record (opcode byte) in the file
    length: int  # of the whole chunk record
    message_start_time: int
    message_end_time: int
    compression: str
    uncompressed_size: int
    message_index_offsets: Mapping[int, int] = field(default_factory=dict)


@dataclass(frozen=True)
class Statistics:
    message_count: int
    schema_count: int
    channel_count: int
    attachment_count: int
    metadata_count: int
    chunk_count: int
    message_start_time: int
    message_end_time: int
    channel_message_counts: Mapping[int, int]


@dataclass(frozen=True)
class Summary:
    profile: str
    library: str
    schemas: Mapping[int, SchemaRec]
    channels: Mapping[int, ChannelRec]
    chunks: tuple[ChunkInfo, ...]
    statistics: Statistics | None
    metadata: tuple[tuple[int, str], ...]  # (offset of the Metadata record, name)
    loose_messages: tuple[int, ...] = ()  # offsets of Message records outside chunks


@dataclass(frozen=True)
class ScanResult:
    """Ordered content of a data section read front to back."""

    items: tuple[tuple[int, Any], ...]  # (opcode, SchemaRec | ChannelRec | ChunkInfo | offset)
    good_end: int  # first byte not covered by a complete, valid record
    complete: bool  # a Data End (or Footer) record was reached
    stop_reason: str


# ---------------------------------------------------------------- primitive readers


def _need(buf: Any, pos: int, n: int, end: int) -> None:
    if pos + n > end:
        raise ShortError


def _str(buf: Any, pos: int, end: int) -> tuple[str, int]:
    _need(buf, pos, 4, end)
    (n,) = _U32.unpack_from(buf, pos)
    _need(buf, pos + 4, n, end)
    try:
        return bytes(buf[pos + 4 : pos + 4 + n]).decode('utf-8'), pos + 4 + n
    except UnicodeDecodeError:
        raise BagFormatError('MCAP string is not UTF-8') from None


def _bytes4(buf: Any, pos: int, end: int) -> tuple[bytes, int]:
    _need(buf, pos, 4, end)
    (n,) = _U32.unpack_from(buf, pos)
    _need(buf, pos + 4, n, end)
    return bytes(buf[pos + 4 : pos + 4 + n]), pos + 4 + n


def _map_ss(buf: Any, pos: int, end: int) -> tuple[dict[str, str], int]:
    _need(buf, pos, 4, end)
    (n,) = _U32.unpack_from(buf, pos)
    stop = pos + 4 + n
    _need(buf, pos + 4, n, end)
    out: dict[str, str] = {}
    p = pos + 4
    while p < stop:
        k, p = _str(buf, p, stop)
        v, p = _str(buf, p, stop)
        out[k] = v
    return out, stop


def _map_hq(buf: Any, pos: int, end: int) -> tuple[dict[int, int], int]:
    _need(buf, pos, 4, end)
    (n,) = _U32.unpack_from(buf, pos)
    _need(buf, pos + 4, n, end)
    if n % 10:
        raise BagFormatError('MCAP map<uint16, uint64> has a bad length')
    out = {k: v for k, v in struct.iter_unpack('<HQ', bytes(buf[pos + 4 : pos + 4 + n]))}
    return out, pos + 4 + n


def records(buf: Any, start: int, end: int) -> Iterator[tuple[int, int, int]]:
    """Yield ``(opcode, body_start, body_end)``; raise :class:`ShortError` at a partial record."""
    pos = start
    while pos < end:
        _need(buf, pos, 9, end)
        op, n = _OPLEN.unpack_from(buf, pos)
        _need(buf, pos + 9, n, end)
        yield op, pos + 9, pos + 9 + n
        pos += 9 + n


def parse_schema(buf: Any, p: int, end: int) -> SchemaRec:
    _need(buf, p, 2, end)
    (sid,) = _U16.unpack_from(buf, p)
    name, p = _str(buf, p + 2, end)
    enc, p = _str(buf, p, end)
    data, p = _bytes4(buf, p, end)
    return SchemaRec(sid, name, enc, data)


def parse_channel(buf: Any, p: int, end: int) -> ChannelRec:
    _need(buf, p, 4, end)
    cid, sid = struct.unpack_from('<HH', buf, p)
    topic, p = _str(buf, p + 4, end)
    enc, p = _str(buf, p, end)
    meta, p = _map_ss(buf, p, end)
    return ChannelRec(cid, sid, topic, enc, meta)


def parse_chunk_head(buf: Any, rec_start: int, p: int, end: int) -> tuple[ChunkInfo, int, int]:
    """Return the chunk info, the CRC and the offset of its ``records`` bytes."""
    _need(buf, p, _CHUNK_HEAD.size, end)
    t0, t1, usize, crc = _CHUNK_HEAD.unpack_from(buf, p)
    comp, p = _str(buf, p + _CHUNK_HEAD.size, end)
    _need(buf, p, 8, end)
    (n,) = _U64.unpack_from(buf, p)
    _need(buf, p + 8, n, end)
    info = ChunkInfo(rec_start, end - rec_start, t0, t1, comp, usize)
    return info, crc, p + 8


def decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == '':
        out = data
    elif compression == 'zstd':
        import zstandard

        out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == 'lz4':
        import lz4.frame  # type: ignore[import-untyped]

        out = lz4.frame.decompress(data)
    else:
        raise BagFormatError(f'unsupported MCAP chunk compression {compression!r}')
    if len(out) != size:
        raise BagFormatError(f'chunk decompressed to {len(out)} bytes, expected {size}')
    return out


def chunk_records(buf: Any, info: ChunkInfo, *, verify: bool = False) -> bytes:
    """Return the uncompressed ``records`` bytes of the chunk described by ``info``."""
    end = info.offset + info.length
    try:
        op, n = _OPLEN.unpack_from(buf, info.offset)
        if op != OP_CHUNK or info.offset + 9 + n != end:
            raise BagFormatError(f'no chunk record at offset {info.offset}')
        _, crc, rstart = parse_chunk_head(buf, info.offset, info.offset + 9, end)
        raw = bytes(buf[rstart:end])
        out = decompress(raw, info.compression, info.uncompressed_size)
    except (ShortError, struct.error):
        raise BagFormatError(f'chunk at offset {info.offset} is cut short') from None
    except BagFormatError:
        raise
    except Exception as exc:  # decompressor errors have library-specific types
        raise BagFormatError(f'chunk at offset {info.offset} does not decompress: {exc}') from None
    if verify and crc and zlib.crc32(out) != crc:
        raise BagFormatError(f'chunk at offset {info.offset} fails its CRC check')
    return out


# ---------------------------------------------------------------- file level


def read_header(buf: Any, size: int) -> tuple[str, str, int]:
    """Check the leading magic and parse the Header; return (profile, library, end)."""
    if size < len(MAGIC) or bytes(buf[: len(MAGIC)]) != MAGIC:
        raise BagFormatError('not an MCAP file (bad magic)')
    try:
        op, p, end = next(records(buf, len(MAGIC), size))
        if op != OP_HEADER:
            raise BagFormatError('MCAP file does not start with a Header record')
        profile, p = _str(buf, p, end)
        library, p = _str(buf, p, end)
    except (ShortError, StopIteration):
        raise BagFormatError('MCAP file is truncated inside its Header record') from None
    return profile, library, end


def read_footer(buf: Any, size: int) -> tuple[int, int, int] | None:
    """Return (summary_start, summary_offset_start, summary_crc), or None if absent."""
    if size < 2 * len(MAGIC) + FOOTER_SIZE or bytes(buf[size - len(MAGIC) : size]) != MAGIC:
        return None
    pos = size - len(MAGIC) - FOOTER_SIZE
    op, n = _OPLEN.unpack_from(buf, pos)
    if op != OP_FOOTER or n != FOOTER_SIZE - 9:
        return None
    s0, s1, crc = struct.unpack_from('<QQI', buf, pos + 9)
    return s0, s1, crc


def read_summary(buf: Any, size: int) -> Summary:
    """Parse Header and the Summary section; fall back to a scan if it has no index."""
    profile, library, data_start = read_header(buf, size)
    footer = read_footer(buf, size)
    if footer is None:
        raise BagFormatError('MCAP file is truncated (no footer: an interrupted recording?)')
    footer_pos = size - len(MAGIC) - FOOTER_SIZE
    s_start, _, crc = footer
    if s_start == 0:
        return _summary_from_scan(buf, data_start, footer_pos, profile, library)
    if not data_start <= s_start <= footer_pos:
        raise BagFormatError(f'MCAP summary offset {s_start} is outside the file')
    if crc and zlib.crc32(bytes(buf[s_start : footer_pos + 25])) != crc:
        raise BagFormatError('MCAP summary section fails its CRC check')
    schemas: dict[int, SchemaRec] = {}
    channels: dict[int, ChannelRec] = {}
    chunks: list[ChunkInfo] = []
    meta: list[tuple[int, str]] = []
    stats: Statistics | None = None
    try:
        for op, p, end in records(buf, s_start, footer_pos):
            if op == OP_SCHEMA:
                s = parse_schema(buf, p, end)
                schemas[s.id] = s
            elif op == OP_CHANNEL:
                c = parse_channel(buf, p, end)
                channels[c.id] = c
            elif op == OP_CHUNK_INDEX:
                chunks.append(_parse_chunk_index(buf, p, end))
            elif op == OP_STATISTICS:
                stats = _parse_statistics(buf, p, end)
            elif op == OP_METADATA_INDEX:
                _need(buf, p, 16, end)
                off = _U64.unpack_from(buf, p)[0]
                name, _ = _str(buf, p + 16, end)
                meta.append((off, name))
    except (ShortError, struct.error):
        raise BagFormatError('MCAP summary section is malformed') from None
    if not chunks and (stats is None or stats.message_count > 0):
        return _summary_from_scan(buf, data_start, s_start, profile, library)
    chunks.sort(key=lambda c: c.offset)
    return Summary(profile, library, schemas, channels, tuple(chunks), stats, tuple(meta))


def _parse_chunk_index(buf: Any, p: int, end: int) -> ChunkInfo:
    _need(buf, p, 32, end)
    t0, t1, off, length = struct.unpack_from('<QQQQ', buf, p)
    mio, p = _map_hq(buf, p + 32, end)
    _need(buf, p, 8, end)
    comp, p = _str(buf, p + 8, end)
    _need(buf, p, 16, end)
    _, usize = struct.unpack_from('<QQ', buf, p)
    return ChunkInfo(off, length, t0, t1, comp, usize, mio)


def _parse_statistics(buf: Any, p: int, end: int) -> Statistics:
    _need(buf, p, 42, end)
    vals = struct.unpack_from('<QHIIIIQQ', buf, p)
    counts, _ = _map_hq(buf, p + 42, end)
    n, ns, nc, na, nm, nk, t0, t1 = vals
    return Statistics(n, ns, nc, na, nm, nk, t0, t1, counts)


def scan(buf: Any, start: int, end: int, *, verify: bool) -> ScanResult:
    """Read the data section front to back, stopping at the first incomplete record.

    With ``verify``, every chunk is decompressed and CRC-checked and its inner Schema and
    Channel records are listed (before the chunk); a chunk that fails ends the scan (it and
    everything after it are dropped).
    """
    items: list[tuple[int, Any]] = []
    pos, complete, reason = start, False, 'end of file'
    last_chunk: int | None = None
    mio: dict[int, int] = {}
    it = records(buf, start, end)
    while True:
        try:
            op, p, rend = next(it)
        except StopIteration:
            break
        except (ShortError, struct.error):
            reason = f'record at offset {pos} is cut short'
            break
        try:
            if op == OP_SCHEMA:
                items.append((op, parse_schema(buf, p, rend)))
            elif op == OP_CHANNEL:
                items.append((op, parse_channel(buf, p, rend)))
            elif op == OP_CHUNK:
                _flush_mio(items, last_chunk, mio)
                info, _, _ = parse_chunk_head(buf, pos, p, rend)
                if verify:
                    inner = list(chunk_items(chunk_records(buf, info, verify=True)))
                    items.extend(x for x in inner if x[0] in (OP_SCHEMA, OP_CHANNEL))
                last_chunk, mio = len(items), {}
                items.append((op, info))
            elif op == OP_MESSAGE_INDEX:
                _need(buf, p, 2, rend)
                mio[_U16.unpack_from(buf, p)[0]] = pos
            elif op in (OP_MESSAGE, OP_METADATA, OP_ATTACHMENT):
                items.append((op, pos))
            elif op in (OP_DATA_END, OP_FOOTER):
                complete, reason = True, 'data end'
                pos = rend
                break
        except (ShortError, struct.error, BagFormatError) as exc:
            reason = f'record at offset {pos} is invalid ({str(exc) or "cut short"})'
            break
        pos = rend
    _flush_mio(items, last_chunk, mio)
    return ScanResult(tuple(items), pos, complete, reason)


def _flush_mio(items: list[tuple[int, Any]], idx: int | None, mio: dict[int, int]) -> None:
    if idx is not None and mio:
        info = items[idx][1]
        items[idx] = (OP_CHUNK, dataclasses.replace(info, message_index_offsets=mio))


def _summary_from_scan(buf: Any, start: int, end: int, profile: str, library: str) -> Summary:
    res = scan(buf, start, end, verify=True)
    if not res.complete:
        raise BagFormatError(f'MCAP data section is damaged: {res.stop_reason}')
    schemas = {x.id: x for op, x in res.items if op == OP_SCHEMA}
    channels = {x.id: x for op, x in res.items if op == OP_CHANNEL}
    chunks = tuple(x for op, x in res.items if op == OP_CHUNK)
    loose = tuple(x for op, x in res.items if op == OP_MESSAGE)
    meta = tuple((x, read_metadata_record(buf, x)[0]) for op, x in res.items if op == OP_METADATA)
    return Summary(profile, library, schemas, channels, chunks, None, meta, loose)


def chunk_items(recs: bytes) -> Iterator[tuple[int, Any]]:
    """Yield (opcode, record) for Schema/Channel and (OP_MESSAGE, offset) inside a chunk."""
    for op, p, end in records(recs, 0, len(recs)):
        if op == OP_SCHEMA:
            yield op, parse_schema(recs, p, end)
        elif op == OP_CHANNEL:
            yield op, parse_channel(recs, p, end)
        elif op == OP_MESSAGE:
            if end - p < _MSG.size:
                raise BagFormatError('MCAP message record is too short')
            yield op, p - 9


def read_metadata_record(buf: Any, offset: int) -> tuple[str, dict[str, str]]:
    """Parse the Metadata record at ``offset``: (name, key/value map)."""
    try:
        op, n = _OPLEN.unpack_from(buf, offset)
        if op != OP_METADATA:
            raise BagFormatError(f'no metadata record at offset {offset}')
        end = offset + 9 + n
        name, p = _str(buf, offset + 9, end)
        data, _ = _map_ss(buf, p, end)
    except (ShortError, struct.error):
        raise BagFormatError(f'metadata record at offset {offset} is cut short') from None
    return name, data


def read_message_at(buf: Any, offset: int) -> tuple[int, int, int, int, int, int]:
    """Return (channel, sequence, log_time, publish_time, data_start, data_end)."""
    _, n = _OPLEN.unpack_from(buf, offset)
    ch, seq, t_log, t_pub = _MSG.unpack_from(buf, offset + 9)
    return ch, seq, t_log, t_pub, offset + MESSAGE_HEADER, offset + 9 + n


# ---------------------------------------------------------------- columnar decoding


@dataclass(frozen=True)
class Columns:
    """Messages of one chunk in file order; ``start``/``stop`` index into ``recs``."""

    channel: NDArray[np.int64]
    log_time: NDArray[np.int64]
    publish_time: NDArray[np.int64]
    start: NDArray[np.int64]
    stop: NDArray[np.int64]


def _gather(arr: NDArray[np.uint8], pos: NDArray[np.int64], dtype: str) -> NDArray[Any]:
    width = np.dtype(dtype).itemsize
    idx = pos[:, None] + np.arange(width, dtype=np.int64)
    out: NDArray[Any] = arr[idx].view(dtype).reshape(-1)
    return out


def indexed_offsets(buf: Any, info: ChunkInfo, channels: set[int] | None) -> NDArray[np.int64]:
    """Offsets (in the uncompressed chunk) of the wanted messages, from the Message Index."""
    parts: list[NDArray[np.int64]] = []
    for cid, off in info.message_index_offsets.items():
        if channels is not None and cid not in channels:
            continue
        try:
            op, n = _OPLEN.unpack_from(buf, off)
            body = off + 9
            rid, nbytes = struct.unpack_from('<HI', buf, body)
        except struct.error:
            raise BagFormatError(f'message index at offset {off} is outside the file') from None
        if op != OP_MESSAGE_INDEX or rid != cid or nbytes % 16 or 6 + nbytes > n:
            raise BagFormatError(f'message index at offset {off} is malformed')
        pairs = np.frombuffer(bytes(buf[body + 6 : body + 6 + nbytes]), dtype='<u8')
        parts.append(pairs[1::2].astype(np.int64))
    if not parts:
        return np.zeros(0, dtype=np.int64)
    return np.sort(np.concatenate(parts))


def columns_from_offsets(recs: bytes, offsets: NDArray[np.int64]) -> Columns:
    """Vectorised decoding of the Message records at ``offsets`` of a chunk."""
    arr = np.frombuffer(recs, dtype=np.uint8)
    if offsets.size and (offsets[0] < 0 or offsets[-1] + MESSAGE_HEADER > arr.size):
        raise BagFormatError('message index points outside its chunk')
    ops = arr[offsets]
    length = _gather(arr, offsets + 1, '<u8').astype(np.int64)
    stop = offsets + 9 + length
    if np.any(ops != OP_MESSAGE) or np.any(length < _MSG.size) or np.any(stop > arr.size):
        raise BagFormatError('message index does not point at message records')
    return Columns(
        channel=_gather(arr, offsets + 9, '<u2').astype(np.int64),
        log_time=_gather(arr, offsets + 15, '<u8').astype(np.int64),
        publish_time=_gather(arr, offsets + 23, '<u8').astype(np.int64),
        start=offsets + MESSAGE_HEADER,
        stop=stop,
    )


def scanned_offsets(recs: bytes, channels: set[int] | None) -> NDArray[np.int64]:
    """Offsets of the wanted messages of a chunk without a Message Index (Python walk)."""
    out: list[int] = []
    try:
        for op, p, _ in records(recs, 0, len(recs)):
            if op == OP_MESSAGE and (channels is None or _U16.unpack_from(recs, p)[0] in channels):
                out.append(p - 9)
    except (ShortError, struct.error):
        raise BagFormatError('chunk records are malformed') from None
    return np.asarray(out, dtype=np.int64)
