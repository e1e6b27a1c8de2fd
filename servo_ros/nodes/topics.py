"""Topic names, QoS profiles and integer-nanosecond stamps of the servo_ros loop.

Re-exported by :mod:`servo_ros.nodes.common`; kept apart so that the names and the QoS
choices (documented in the node README) live in one short place.
"""

from __future__ import annotations

from builtin_interfaces.msg import Time as TimeMsg
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from servo_ros.core.schema import spec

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
    'NEWEST_QOS',
    'NS',
    'REFERENCE',
    'REFERENCE_QOS',
    'STEP_DEPTH',
    'STEP_QOS',
    'TRACKING',
    'set_stamp',
    'stamp_ns',
]

# -- topics ---------------------------------------------------------------------------------
JOINT_STATES = '/turntable/joint_states'
COMMAND = '/turntable/command'
CONTROLLER_STATE = '/controller/state'
REFERENCE = '/reference'
TRACKING = '/reference/tracking'
LYAPUNOV = '/monitor/lyapunov'
DIAGNOSTICS = '/diagnostics'
CLOCK = '/clock'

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

MAX_COMMAND = float(spec('integral_clamp').hi or 1e3)
"""Largest sane drive command [V]: no valid configuration can command more (the integral
clamp, which bounds ``|u2| = |drive|``, is at most this)."""

NS = 1_000_000_000


def stamp_ns(stamp: TimeMsg) -> int:
    """A ``builtin_interfaces/Time`` as integer nanoseconds."""
    return int(stamp.sec) * NS + int(stamp.nanosec)


def set_stamp(stamp: TimeMsg, ns: int) -> None:
    """Write integer nanoseconds ``ns`` into a ``builtin_interfaces/Time``."""
    stamp.sec, stamp.nanosec = divmod(ns, NS)
