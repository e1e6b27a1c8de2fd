"""QoS profiles of the loop's topics, who reads and writes each, and integer-ns stamps.

The topic names are :mod:`servo_ros.interface`'s and the CDR codec :mod:`servo_ros.cdr`'s;
the QoS choices are documented in docs/nodes.md.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from typing import Any

from builtin_interfaces.msg import Time as TimeMsg
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from servo_ros.bag.qos import QosProfile as QosOffer
from servo_ros.core.schema import spec
from servo_ros.errors import ConfigError
from servo_ros.interface import (
    CLOCK,
    COMMAND,
    CONTROLLER_STATE,
    DIAGNOSTICS,
    JOINT_STATES,
    LYAPUNOV,
    NS_PER_S,
    REFERENCE,
    TRACKING,
    resolve,
)

__all__ = [
    'CAPTURE_QOS',
    'CLOCK_QOS',
    'DEFAULT_QOS',
    'DIAG_QOS',
    'DURABILITY',
    'LATCHED_QOS',
    'MAX_COMMAND',
    'NEWEST_QOS',
    'PROGRESS_QOS',
    'READERS',
    'REFERENCE_QOS',
    'RELIABILITY',
    'STEP_DEPTH',
    'STEP_QOS',
    'WRITERS',
    'compatible',
    'deep_reader_qos',
    'describe_qos',
    'expected',
    'fallback_qos',
    'message_class',
    'replay_qos',
    'request_qos',
    'set_stamp',
    'stamp_ns',
    'state_qos',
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

CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
"""``/clock`` subscriptions: only the newest matters (rclpy's own sim-time profile)."""
PROGRESS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=STEP_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""The plant's progress subscriptions: latched like the writers' ``LATCHED_QOS``, but with a
deep reader history, so that reports arriving faster than the plant takes them (a burst) are
each seen and validated instead of overwritten unseen."""
RELIABILITY = {
    'reliable': ReliabilityPolicy.RELIABLE,
    'best_effort': ReliabilityPolicy.BEST_EFFORT,
}
"""A reliability by name (the schema's ``state_reliability`` choices, a bag's offers)."""
DURABILITY = {
    'volatile': DurabilityPolicy.VOLATILE,
    'transient_local': DurabilityPolicy.TRANSIENT_LOCAL,
}
"""A durability by name (a bag's offers)."""


def state_qos(reliability: str) -> QoSProfile:
    """``STEP_QOS`` (same depth, volatile) with the reliability ``reliability``: the monitor's
    ``/controller/state`` reader (its ``state_reliability`` parameter, docs/nodes.md) and
    the fault relay's writer."""
    return QoSProfile(
        history=STEP_QOS.history,
        depth=STEP_QOS.depth,
        reliability=RELIABILITY[reliability],
        durability=STEP_QOS.durability,
    )


def deep_reader_qos(*, depth: int, transient_local: bool) -> QoSProfile:
    """A reliable reader with a deep history (the bridge's): latched topics stay latched."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL
        if transient_local
        else DurabilityPolicy.VOLATILE,
    )


# -- recording and replay: rosbag2's rules ------------------------------------------------------
def request_qos(transient_local: bool, offers: Sequence[Any], *, depth: int) -> QoSProfile:
    """The recorder's request: reliable / durable unless an offer is not (rosbag2's
    adapt-to-offers rule)."""
    reliable = all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    if offers:
        durable = all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    else:
        durable = transient_local
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if durable else DurabilityPolicy.VOLATILE,
    )


def compatible(req: QoSProfile, offers: Sequence[Any]) -> bool:
    """Whether every offer can serve the request (reliability and durability only)."""
    want_reliable = req.reliability == ReliabilityPolicy.RELIABLE
    want_durable = req.durability == DurabilityPolicy.TRANSIENT_LOCAL
    return all(
        (o.reliability == ReliabilityPolicy.RELIABLE or not want_reliable)
        and (o.durability == DurabilityPolicy.TRANSIENT_LOCAL or not want_durable)
        for o in offers
    )


DEFAULT_QOS = QoSProfile(depth=10)
"""Keep last 10, reliable, volatile: rosbag2's default offer for a foreign topic."""
CAPTURE_QOS = QoSProfile(depth=10_000)
"""The player's readers of what live nodes answer in open loop."""
_FALLBACK = dict.fromkeys(
    (resolve(t) for t in (JOINT_STATES, COMMAND, CONTROLLER_STATE, LYAPUNOV, CLOCK)), STEP_QOS
) | {resolve(REFERENCE): REFERENCE_QOS, resolve(TRACKING): LATCHED_QOS, DIAGNOSTICS: DIAG_QOS}


def fallback_qos(topic: str) -> QoSProfile:
    """The servo_ros profile of ``topic`` (rosbag2's default offer for a foreign topic)."""
    return _FALLBACK.get(topic, DEFAULT_QOS)


def replay_qos(topic: str, offers: Sequence[QosOffer]) -> tuple[QoSProfile, str]:
    """The QoS to republish ``topic`` with, and ``'recorded'`` or ``'fallback'``.

    ``'recorded'``: every offer agreed on the policies that decide compatibility
    (rosbag2's ``adapt_offer_to_recorded_offers`` rule); ``'fallback'``: no offer, mixed
    offers, or a policy rclpy cannot offer (``unknown``, ``system_default``).
    """
    base = fallback_qos(topic)
    if not offers:
        return base, 'fallback'

    def key(o: QosOffer) -> tuple[object, ...]:
        return (o.reliability, o.durability, o.deadline_ns, o.liveliness)

    first = offers[0]
    same = all(key(o) == key(first) for o in offers)
    if not same or first.reliability not in RELIABILITY or first.durability not in DURABILITY:
        return base, 'fallback'
    history, depth = base.history, base.depth
    if first.history == 'keep_last' and first.depth > 0:
        history, depth = HistoryPolicy.KEEP_LAST, first.depth
    elif first.history == 'keep_all':
        history = HistoryPolicy.KEEP_ALL
    qos = QoSProfile(
        history=history,
        depth=depth,
        reliability=RELIABILITY[first.reliability],
        durability=DURABILITY[first.durability],
    )
    return qos, 'recorded'


def describe_qos(qos: QoSProfile) -> str:
    """``reliable/volatile/keep_last:1000``."""
    return (
        f'{qos.reliability.name.lower()}/{qos.durability.name.lower()}/'
        f'{qos.history.name.lower()}:{qos.depth}'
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
