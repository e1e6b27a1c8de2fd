"""The one CDR codec of the loop's messages: JointState, Clock, DiagnosticArray/Status.

:class:`JointStateWire` and :func:`decode_joint_state` are the nodes' hot path (one
``struct`` call per message); :func:`decode_joint_states` reads a whole recording at once.

A run records hundreds of thousands of ``sensor_msgs/JointState`` messages whose layout never
changes (same joint names, same array lengths), so every message of a given byte length has
its arrays at the same offsets.  :func:`decode_joint_states` parses one message per distinct
length and then reads every value of the group with one numpy view: a million messages
decode in well under a second.  The encoders exist for synthetic recordings and tests.

CDR (XCDR1, little endian, encapsulation ``00 01 00 00``): primitives are aligned to their
size relative to the start of the payload (after the 4-byte encapsulation header).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from servo_ros.errors import BagFormatError
from servo_ros.interface import NS_PER_S

__all__ = [
    'JointStateWire',
    'JointStates',
    'absent',
    'decode_clock',
    'decode_diagnostic_array',
    'decode_diagnostic_status',
    'decode_joint_state',
    'decode_joint_states',
    'encode_clock',
    'encode_diagnostic_array',
    'encode_diagnostic_status',
    'encode_joint_state',
    'join_joint_states',
]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
_ENCAP = b'\x00\x01\x00\x00'


class _Reader:
    __slots__ = ('buf', 'pos')

    def __init__(self, buf: bytes) -> None:
        if len(buf) < 4 or buf[:2] != b'\x00\x01':
            msg = 'not a little-endian CDR message (bad encapsulation header)'
            raise BagFormatError(msg)
        self.buf = buf
        self.pos = 4

    def align(self, n: int) -> None:
        r = (self.pos - 4) % n
        if r:
            self.pos += n - r

    def _need(self, n: int) -> None:
        if self.pos + n > len(self.buf):
            msg = f'truncated CDR message ({len(self.buf)} bytes, needs {self.pos + n})'
            raise BagFormatError(msg)

    def u32(self) -> int:
        self.align(4)
        self._need(4)
        (v,) = struct.unpack_from('<I', self.buf, self.pos)
        self.pos += 4
        return int(v)

    def i32(self) -> int:
        self.align(4)
        self._need(4)
        (v,) = struct.unpack_from('<i', self.buf, self.pos)
        self.pos += 4
        return int(v)

    def u8(self) -> int:
        self._need(1)
        v = self.buf[self.pos]
        self.pos += 1
        return int(v)

    def string(self) -> str:
        n = self.u32()
        if n == 0 or self.pos + n > len(self.buf):
            msg = 'truncated CDR string'
            raise BagFormatError(msg)
        s = self.buf[self.pos : self.pos + n - 1].decode('utf-8', errors='replace')
        self.pos += n
        return s

    def doubles_at(self) -> tuple[int, int]:
        n = self.u32()
        if n:
            self.align(8)
        off = self.pos
        self.pos += 8 * n
        if self.pos > len(self.buf):
            msg = 'truncated CDR double sequence'
            raise BagFormatError(msg)
        return off, n


@dataclass(frozen=True)
class JointStates:
    """Decoded JointState messages of one topic.

    Attributes
    ----------
    stamp_ns : ndarray of int64
        ``header.stamp`` [ns].
    names : tuple of str
        Joint names of the first message.
    position, velocity, effort : ndarray, shape (n, k)
        Values; columns follow ``names`` (NaN where a message has fewer values).
    """

    stamp_ns: I64
    names: tuple[str, ...]
    position: F64
    velocity: F64
    effort: F64

    def column(self, name: str, field: str = 'position') -> F64:
        """One named column of ``position``/``velocity``/``effort``."""
        try:
            i = self.names.index(name)
        except ValueError:
            msg = f'no entry {name!r} in this topic (has: {", ".join(self.names)})'
            raise BagFormatError(msg) from None
        arr: F64 = getattr(self, field)
        return arr[:, i]


def _layout(buf: bytes) -> tuple[tuple[str, ...], tuple[tuple[int, int], ...]]:
    r = _Reader(buf)
    r.i32()
    r.u32()
    r.string()
    names = tuple(r.string() for _ in range(r.u32()))
    arrays = tuple(r.doubles_at() for _ in range(3))
    return names, arrays


def decode_joint_states(messages: Sequence[bytes]) -> JointStates:
    """Decode ``sensor_msgs/msg/JointState`` CDR messages, vectorised per message length."""
    n = len(messages)
    if n == 0:
        empty = np.zeros((0, 0))
        return JointStates(np.zeros(0, dtype=np.int64), (), empty, empty.copy(), empty.copy())
    lengths = np.fromiter((len(m) for m in messages), dtype=np.int64, count=n)
    names0, arrays0 = _layout(messages[0])
    k = max(len(names0), *(a[1] for a in arrays0))
    stamp = np.empty(n, dtype=np.int64)
    groups = [(int(m), np.nonzero(lengths == m)[0]) for m in np.unique(lengths).tolist()]
    layouts = [_layout(messages[int(idx[0])])[1] for _, idx in groups]
    held = [any(arrays[j][1] for arrays in layouts) for j in range(3)]
    out = [np.full((n, k), np.nan) if held[j] else absent(n, k) for j in range(3)]
    for (length, idx), arrays in zip(groups, layouts, strict=True):
        blob = np.frombuffer(b''.join(messages[i] for i in idx.tolist()), dtype=np.uint8)
        rows = blob.reshape(idx.size, length)
        sec = rows[:, 4:8].copy().view('<i4')[:, 0].astype(np.int64)
        nsec = rows[:, 8:12].copy().view('<u4')[:, 0].astype(np.int64)
        stamp[idx] = sec * NS_PER_S + nsec
        for j, (off, cnt) in enumerate(arrays):
            if cnt:
                vals = rows[:, off : off + 8 * cnt].copy().view('<f8')
                out[j][idx, : min(cnt, k)] = vals[:, :k]
    return JointStates(stamp, names0, out[0], out[1], out[2])


def join_joint_states(
    parts: list[JointStates], order: NDArray[np.intp] | None = None
) -> JointStates:
    """Concatenate decoded batches of one topic, rows then taken in ``order`` if given.

    The result is what :func:`decode_joint_states` gives for all the messages at once: the
    names and width are the first batch's, a narrower batch is padded with NaN and a wider
    one cut, as a shorter or longer message would be.  ``parts`` is emptied:
    each field of the batches is released once it is copied, so joining needs the memory of
    the result and one field, not twice the result.  A field no message holds stays a
    read-only NaN view (:func:`absent`).
    """
    full = [p for p in parts if p.stamp_ns.size]
    parts.clear()
    if not full:
        return decode_joint_states([])
    k = full[0].position.shape[1]
    n = sum(p.stamp_ns.size for p in full)
    names = full[0].names

    def take(a: F64 | I64) -> Any:
        return a if order is None else a[order]

    def cat(field: str) -> F64:
        cols: list[F64] = [getattr(p, field) for p in full]
        released: dict[str, Any] = {field: _NO_VALUES}
        for i, p in enumerate(full):
            full[i] = replace(p, **released)
        if all(_is_absent(c) for c in cols):
            return absent(n, k)
        wide = [
            np.pad(c[:, :k], ((0, 0), (0, k - min(k, c.shape[1]))), constant_values=np.nan)
            for c in cols
        ]
        del cols
        out: F64 = np.concatenate(wide)
        del wide
        return take(out)  # type: ignore[no-any-return]

    stamp: I64 = take(np.concatenate([p.stamp_ns for p in full]))
    return JointStates(stamp, names, cat('position'), cat('velocity'), cat('effort'))


def absent(n: int, k: int) -> F64:
    """An ``(n, k)`` field that no message holds: NaN, read-only, no memory per row."""
    return np.broadcast_to(_NAN, (n, k))


def _is_absent(a: F64) -> bool:
    return a.ndim == 2 and a.shape[0] > 0 and a.strides[0] == 0


_NAN = np.array(np.nan)
_NO_VALUES = np.zeros((0, 0))


def decode_clock(messages: Sequence[bytes]) -> I64:
    """``rosgraph_msgs/msg/Clock`` messages -> clock [ns]."""
    if not messages:
        return np.zeros(0, dtype=np.int64)
    lengths = {len(m) for m in messages}
    if lengths != {12}:
        msg = f'unexpected Clock message lengths {sorted(lengths)} (expected 12 bytes)'
        raise BagFormatError(msg)
    rows = np.frombuffer(b''.join(messages), dtype=np.uint8).reshape(-1, 12)
    sec = rows[:, 4:8].copy().view('<i4')[:, 0].astype(np.int64)
    nsec = rows[:, 8:12].copy().view('<u4')[:, 0].astype(np.int64)
    out: I64 = sec * NS_PER_S + nsec
    return out


def decode_diagnostic_array(buf: bytes) -> tuple[int, list[dict[str, object]]]:
    """One ``diagnostic_msgs/msg/DiagnosticArray`` -> (stamp [ns], statuses).

    Each status is ``{'level', 'name', 'message', 'hardware_id', 'values': {key: value}}``.
    """
    r = _Reader(buf)
    sec = r.i32()
    nsec = r.u32()
    r.string()
    statuses = [_status(r) for _ in range(r.u32())]
    return sec * NS_PER_S + nsec, statuses


def decode_diagnostic_status(buf: bytes) -> dict[str, object]:
    """One ``diagnostic_msgs/msg/DiagnosticStatus`` (see :func:`decode_diagnostic_array`)."""
    return _status(_Reader(buf))


def _status(r: _Reader) -> dict[str, object]:
    level = r.u8()
    name = r.string()
    message = r.string()
    hw = r.string()
    values = {}
    for _ in range(r.u32()):
        key = r.string()
        values[key] = r.string()
    return {'level': level, 'name': name, 'message': message, 'hardware_id': hw, 'values': values}


class _Writer:
    def __init__(self) -> None:
        self.buf = bytearray(_ENCAP)

    def align(self, n: int) -> None:
        r = (len(self.buf) - 4) % n
        if r:
            self.buf.extend(b'\x00' * (n - r))

    def u32(self, v: int) -> None:
        self.align(4)
        self.buf.extend(struct.pack('<I', v))

    def i32(self, v: int) -> None:
        self.align(4)
        self.buf.extend(struct.pack('<i', v))

    def string(self, s: str) -> None:
        b = s.encode('utf-8') + b'\x00'
        self.u32(len(b))
        self.buf.extend(b)

    def status(self, st: Mapping[str, object]) -> None:
        self.buf.append(int(st.get('level', 0)) & 0xFF)  # type: ignore[call-overload]
        for k in ('name', 'message', 'hardware_id'):
            self.string(str(st.get(k, '')))
        values = st.get('values', {})
        assert isinstance(values, Mapping)
        self.u32(len(values))
        for k, v in values.items():
            self.string(str(k))
            self.string(str(v))

    def doubles(self, vals: Sequence[float]) -> None:
        self.u32(len(vals))
        if vals:
            self.align(8)
            self.buf.extend(struct.pack(f'<{len(vals)}d', *vals))


def encode_joint_state(
    stamp_ns: int,
    names: Sequence[str],
    position: Sequence[float] = (),
    velocity: Sequence[float] = (),
    effort: Sequence[float] = (),
    *,
    frame_id: str = 'turntable',
) -> bytes:
    """CDR of one ``sensor_msgs/msg/JointState`` of any layout (:class:`JointStateWire`)."""
    wire = JointStateWire(names, len(position), len(velocity), len(effort), frame_id=frame_id)
    return wire.encode(stamp_ns, position, velocity, effort)


def encode_diagnostic_status(status: Mapping[str, object]) -> bytes:
    """CDR of a ``diagnostic_msgs/msg/DiagnosticStatus`` from the dict form of
    :func:`decode_diagnostic_status` (``level``, ``name``, ``message``, ``hardware_id``,
    ``values``)."""
    w = _Writer()
    w.status(status)
    return bytes(w.buf)


def encode_diagnostic_array(stamp_ns: int, statuses: Sequence[Mapping[str, object]]) -> bytes:
    """CDR of a ``diagnostic_msgs/msg/DiagnosticArray`` (for synthetic recordings and tests)."""
    w = _Writer()
    w.i32(stamp_ns // NS_PER_S)
    w.u32(stamp_ns % NS_PER_S)
    w.string('')
    w.u32(len(statuses))
    for st in statuses:
        w.status(st)
    return bytes(w.buf)


# -- the wire format of the per-sample messages (CDR) -----------------------------------------
# XCDR1, little endian (encapsulation 00 01 00 00): each primitive is aligned to its size,
# counted from the start of the payload (after the 4-byte header); a sequence of doubles is
# its uint32 length, then -- only when it is not empty -- padding to 8 and the values.  This
# is what rmw_fastrtps writes for a typed publish, except that its padding bytes are
# whatever was in its buffer, where these are zeros.
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')


def _string(out: bytearray, text: str) -> None:
    raw = text.encode('utf-8') + b'\x00'
    out += bytes(-(len(out) - 4) % 4)
    out += _U32.pack(len(raw)) + raw


class JointStateWire:
    """CDR of ``sensor_msgs/JointState`` messages with a fixed layout, built without rclpy.

    The joint names, ``frame_id`` and the lengths of the three arrays are fixed; only the
    stamp and the values change.  Publishing these bytes (``publisher.publish(bytes)``) is
    the same message on the wire as publishing the typed message (the recorder records the
    same payload, with zero padding), at a fraction of the cost: the typed path converts the
    Python message to C and serializes it (~8 us per message here, ~1 us this way).

    Parameters
    ----------
    names : sequence of str
        ``name[]``.
    n_position, n_velocity, n_effort : int
        Lengths of ``position[]``, ``velocity[]`` and ``effort[]``.
    frame_id : str
        ``header.frame_id``.
    """

    def __init__(
        self,
        names: Sequence[str],
        n_position: int,
        n_velocity: int,
        n_effort: int,
        *,
        frame_id: str = 'turntable',
    ) -> None:
        self.names = tuple(names)
        self.lengths = (n_position, n_velocity, n_effort)
        buf = bytearray(_ENCAP + bytes(8))  # the stamp, then frame_id and the names
        _string(buf, frame_id)
        buf += bytes(-(len(buf) - 4) % 4) + _U32.pack(len(self.names))
        for name in self.names:
            _string(buf, name)
        seg = bytes(buf[12:])
        fmt = ['<4siI', f'{len(seg)}s']
        consts: list[bytes] = [seg]
        size = len(buf)  # offset from the start of the buffer (payload offset + 4)
        for n in self.lengths:
            pad4 = -(size - 4) % 4
            pre = bytes(pad4) + _U32.pack(n)
            size += pad4 + 4
            if n:
                pad8 = -(size - 4) % 8
                pre += bytes(pad8)
                size += pad8
            fmt.append(f'{len(pre)}s{n}d')
            consts.append(pre)
            size += 8 * n
        self.size = size
        layout = struct.Struct(''.join(fmt))
        self._pack, self._unpack = layout.pack, layout.unpack
        self._consts = consts
        n0, n1, _ = self.lengths
        self._at = (4, 5, 5 + n0, 6 + n0, 6 + n0 + n1, 7 + n0 + n1)  # c1, pos, c2, vel, c3, eff

    @property
    def name(self) -> list[str]:
        """The joint names (as ``JointState.name``)."""
        return list(self.names)

    def encode(
        self,
        stamp_ns: int,
        position: Sequence[float] = (),
        velocity: Sequence[float] = (),
        effort: Sequence[float] = (),
    ) -> bytes:
        """The CDR payload (the values' lengths must be the layout's)."""
        c = self._consts
        sec, nsec = divmod(stamp_ns, NS_PER_S)
        return self._pack(_ENCAP, sec, nsec, c[0], c[1], *position, c[2], *velocity, c[3], *effort)

    def decode(
        self, data: bytes
    ) -> tuple[int, tuple[str, ...], tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """As :func:`decode_joint_state`, fast for payloads of this very layout.

        A payload of this layout (as this class writes it: same names, lengths, zero
        padding) is read with one ``struct`` call; any other goes through the general
        parser (e.g. a typed publisher's, whose padding bytes are arbitrary).
        """
        if len(data) == self.size:
            v = self._unpack(data)
            i1, p, i2, q, i3, e = self._at
            c = self._consts
            if (
                v[0] == _ENCAP
                and v[3] == c[0]
                and v[i1] == c[1]
                and v[i2] == c[2]
                and v[i3] == c[3]
            ):
                return v[1] * NS_PER_S + v[2], self.names, v[p:i2], v[q:i3], v[e:]
        return decode_joint_state(data)


def encode_clock(stamp_ns: int) -> bytes:
    """CDR of a ``rosgraph_msgs/Clock``."""
    return _ENCAP + _STAMP.pack(*divmod(stamp_ns, NS_PER_S))


def decode_joint_state(
    data: bytes, *, names: bool = True
) -> tuple[int, tuple[str, ...], tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """Stamp [ns], names (empty unless ``names``), position, velocity, effort of a
    ``sensor_msgs/JointState`` CDR payload (any layout).

    Raises
    ------
    ValueError
        Not a little-endian CDR JointState (bad header, truncated, bad lengths).
    """
    if data[:2] != b'\x00\x01':
        msg = 'not a little-endian CDR payload'
        raise ValueError(msg)
    unpack_from = struct.unpack_from
    try:
        sec, nsec = unpack_from('<iI', data, 4)
        (n,) = unpack_from('<I', data, 12)
        off = 16 + n
        off += -(off - 4) % 4
        (count,) = unpack_from('<I', data, off)
        off += 4
        out: list[str] = []
        for _ in range(count):
            off += -(off - 4) % 4
            (n,) = unpack_from('<I', data, off)
            if names:
                out.append(data[off + 4 : off + 3 + n].decode('utf-8'))
            off += 4 + n
        arrays = []
        for _ in range(3):
            off += -(off - 4) % 4
            (n,) = unpack_from('<I', data, off)
            off += 4
            if n:
                off += -(off - 4) % 8
                arrays.append(unpack_from(f'<{n}d', data, off))
                off += 8 * n
            else:
                arrays.append(())
    except (struct.error, UnicodeDecodeError) as exc:
        msg = f'not a JointState CDR payload ({exc})'
        raise ValueError(msg) from None
    return sec * NS_PER_S + nsec, tuple(out), arrays[0], arrays[1], arrays[2]
