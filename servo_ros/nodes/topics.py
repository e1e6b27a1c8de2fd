"""Topic names, QoS profiles and integer-nanosecond stamps of the servo_ros loop.

Re-exported by :mod:`servo_ros.nodes.common`; kept apart so that the names and the QoS
choices (documented in the node README) live in one short place.
"""

from __future__ import annotations

import importlib
import struct
from collections.abc import Sequence

from builtin_interfaces.msg import Time as TimeMsg
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from servo_ros.core.schema import spec
from servo_ros.errors import ConfigError
from servo_ros.interface import (
    CLOCK,
    COMMAND,
    CONTROLLER_STATE,
    DIAGNOSTICS,
    JOINT_STATES,
    LYAPUNOV,
    MONITOR_PROGRESS,
    NS_PER_S,
    PLANT_START,
    RECORDER_PROGRESS,
    REFERENCE,
    STATUS_PREFIX,
    TRACKING,
    resolve,
    status_name,
    status_node,
)

__all__ = [
    'CLOCK',
    'COMMAND',
    'CONTROLLER_STATE',
    'DIAGNOSTICS',
    'DIAG_QOS',
    'JOINT_STATES',
    'LATCHED_QOS',
    'LYAPUNOV',
    'MAX_COMMAND',
    'MONITOR_PROGRESS',
    'NEWEST_QOS',
    'PLANT_START',
    'READERS',
    'RECORDER_PROGRESS',
    'REFERENCE',
    'REFERENCE_QOS',
    'STATUS_PREFIX',
    'STEP_DEPTH',
    'STEP_QOS',
    'TRACKING',
    'WRITERS',
    'JointStateWire',
    'decode_joint_state',
    'encode_clock',
    'expected',
    'message_class',
    'resolve',
    'set_stamp',
    'stamp_ns',
    'status_name',
    'status_node',
]

# -- topics and services: servo_ros.interface ----------------------------------------------
# -- QoS ------------------------------------------------------------------------------------
STEP_DEPTH = 1000
"""History depth of the per-sample topics: 1 s of samples at 1 kHz.

In lockstep a sample only follows once its command is back, so the controller never has
more than one state in flight; the depth is for the readers off the critical path (monitor,
recorder), which may fall behind for up to ``STEP_DEPTH`` samples without losing one."""

STEP_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=STEP_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
REFERENCE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=STEP_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""``/reference`` is transient local: a controller that matches late (or restarts) still
receives the samples published before it joined (``t_0`` is published before the start)."""
NEWEST_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Real time: the controller and the reference read only the newest table state; one that
falls behind skips the stale states instead of answering a backlog."""
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
DIAG_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

# -- who writes and reads what (the loop's wiring) -------------------------------------------
WRITERS: dict[str, tuple[str, ...]] = {
    JOINT_STATES: ('plant',),
    CLOCK: ('plant',),
    COMMAND: ('controller',),
    CONTROLLER_STATE: ('controller',),
    REFERENCE: ('reference',),
    TRACKING: ('reference',),
    LYAPUNOV: ('monitor',),
}
"""Loop nodes that publish each per-sample topic."""
READERS: dict[str, tuple[str, ...]] = {
    JOINT_STATES: ('controller', 'recorder'),
    CLOCK: ('controller', 'monitor', 'reference', 'recorder'),
    COMMAND: ('plant', 'recorder'),
    CONTROLLER_STATE: ('monitor', 'recorder'),
    REFERENCE: ('controller', 'recorder'),
    LYAPUNOV: ('recorder',),
}
"""Loop nodes that read each per-sample topic.

Discovery is asynchronous: a writer may know a reader before the reader knows the writer
(and what a volatile writer sends in between is lost to that reader).  With these tables a
node expects the endpoints of every loop node the graph already shows, instead of only the
endpoints the graph happens to show (see ``ServoNode.unmatched``)."""


def expected(table: dict[str, tuple[str, ...]], topic: str, nodes: set[str]) -> int:
    """How many of the loop nodes in ``nodes`` write (or read) ``topic``, per ``table``."""
    return sum(1 for n in table.get(topic, ()) if n in nodes)


MAX_COMMAND = float(spec('integral_clamp').hi or 1e3)
"""Largest sane drive command [V]: no valid configuration can command more (the integral
clamp, which bounds ``|u2| = |drive|``, is at most this)."""

# -- the wire format of the per-sample messages (CDR) -----------------------------------------
# XCDR1, little endian (encapsulation 00 01 00 00): each primitive is aligned to its size,
# counted from the start of the payload (after the 4-byte header); a sequence of doubles is
# its uint32 length, then -- only when it is not empty -- padding to 8 and the values.  This
# is what rmw_fastrtps writes for a typed publish, except that its padding bytes are
# whatever was in its buffer, where these are zeros.
_ENCAP = b'\x00\x01\x00\x00'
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


def stamp_ns(stamp: TimeMsg) -> int:
    """A ``builtin_interfaces/Time`` as integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def set_stamp(stamp: TimeMsg, ns: int) -> None:
    """Write integer nanoseconds ``ns`` into a ``builtin_interfaces/Time``."""
    stamp.sec, stamp.nanosec = divmod(ns, NS_PER_S)


def message_class(type_name: str) -> type:
    """The Python class of the message type ``pkg/msg/Type`` (ConfigError if not installed)."""
    pkg, _, name = type_name.partition('/msg/')
    try:
        cls: type = getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError, ValueError):
        msg = f'message type {type_name!r} is not installed'
        raise ConfigError(msg) from None
    return cls
