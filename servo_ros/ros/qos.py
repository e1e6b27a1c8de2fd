"""QoS profiles of the loop's topics, who reads and writes each, and integer-ns stamps.

The topic names are :mod:`servo_ros.interface`'s and the CDR codec :mod:`servo_ros.cdr`'s;
the QoS choices are documented in docs/nodes.md.
"""

from __future__ import annotations

import importlib

from builtin_interfaces.msg import Time as TimeMsg
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from servo_ros.core.schema import spec
from servo_ros.errors import ConfigError
from servo_ros.interface import (
    CLOCK,
    COMMAND,
    CONTROLLER_STATE,
    JOINT_STATES,
    LYAPUNOV,
    NS_PER_S,
    REFERENCE,
    TRACKING,
)

__all__ = [
    'DIAG_QOS',
    'LATCHED_QOS',
    'MAX_COMMAND',
    'NEWEST_QOS',
    'READERS',
    'REFERENCE_QOS',
    'STEP_DEPTH',
    'STEP_QOS',
    'WRITERS',
    'expected',
    'message_class',
    'set_stamp',
    'stamp_ns',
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
