"""In-process delivery of the per-sample topics between the nodes of the composed container.

In one process the DDS path costs the same work per message as between processes -- a
serialized publish, a listener event, a take and a Python callback -- and in lockstep the
nodes exchange about fifteen such messages per step (state, clock to every sim-time node,
command, controller state, reference, V).  Inside the container (lockstep), the nodes hand
these messages to each other here instead: a publish queues one call per local reader, and
the spin loop runs the queue (a callback never runs inside another one, as with an
executor).  Every message is still published on DDS, unchanged (the same CDR bytes), so that
everyone outside the process -- ``ros2 topic echo``, a second recorder, a replay -- sees
every one of them; the composed nodes just do not read these topics from DDS.

What stays on DDS inside the container: ``/diagnostics``, parameters and their events, the
latched ``/reference/tracking`` and the flow-control progress topics (all rare), and every
topic whose writer is not in the container.

The sim-time nodes' clocks follow the local ``/clock`` instead of one DDS subscription per
node, all through one reader (:meth:`LocalBus.follow_clock`, a
:class:`~servo_ros.ros.clockwatch.ClockGroup`): one parse and one time point per step for
the whole container, each node's own clock watch still deciding; ``use_sim_time`` keeps
its meaning, the clocks take the same values, in the same order relative to the other
messages.
"""

from __future__ import annotations

import struct
import time
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

from rclpy.clock_type import ClockType
from rclpy.time import Time

from servo_ros.interface import (
    CLOCK,
    COMMAND,
    CONTROLLER_STATE,
    JOINT_STATES,
    LYAPUNOV,
    NS_PER_S,
    REFERENCE,
)
from servo_ros.ros.clockwatch import ClockGroup, ClockWatch
from servo_ros.ros.qos import READERS, STEP_DEPTH, WRITERS, expected

__all__ = ['LOCAL_TOPICS', 'RUN_LIMIT', 'LocalBus', 'raw_time_source']

LOCAL_TOPICS = (JOINT_STATES, CLOCK, COMMAND, CONTROLLER_STATE, REFERENCE, LYAPUNOV)
"""The per-sample topics the container's nodes exchange in process (when their writer is
one of them)."""
_HISTORY = {REFERENCE: STEP_DEPTH}
"""Transient-local topics: a local reader that joins late gets the history, as from DDS."""
RUN_LIMIT = 2048
"""Deliveries per :meth:`LocalBus.run` call; the spin loop handles DDS events, node polls
and diagnostics in between.  In lockstep the queue never runs dry while the loop steps
(about a dozen deliveries per step): 2048 is ~170 steps, ~20 ms at 10k steps/s, far below
every wall-time limit a poll checks (the plant's watchdog restarts at every published
state); each pass through the executor costs ~75 us here (3.6 us/step at 256)."""

Callback = Callable[..., None]


class LocalBus:
    """The in-process topics of one container (see the module docstring).

    Parameters
    ----------
    nodes : iterable of str
        The loop nodes in the container (``plant``, ``controller``, ...).
    """

    def __init__(self, nodes: Iterable[str]) -> None:
        self.nodes = frozenset(nodes)
        self.topics = frozenset(t for t in LOCAL_TOPICS if expected(WRITERS, t, set(self.nodes)))
        self._subs: dict[str, list[Callable[[bytes], None]]] = {t: [] for t in self.topics}
        self._taps: list[Callable[[str, bytes, int], None]] = []
        self._history: dict[str, deque[tuple[bytes, int]]] = {
            t: deque(maxlen=n) for t, n in _HISTORY.items() if t in self.topics
        }
        self.queue: deque[tuple[Callback, tuple[Any, ...]]] = deque()
        self.delivered = 0
        self.clocks: ClockGroup | None = None
        """The nodes following the local ``/clock`` (:meth:`follow_clock`)."""

    def carries(self, topic: str) -> bool:
        """Whether ``topic`` is exchanged here (a node of the container writes it)."""
        return topic in self.topics

    def local_readers(self, topic: str) -> int:
        """Loop nodes of the container that read ``topic`` here (0 if not carried)."""
        return expected(READERS, topic, set(self.nodes)) if topic in self.topics else 0

    def subscribe(self, topic: str, callback: Callable[[bytes], None]) -> None:
        """Deliver every local message on ``topic`` (its CDR bytes) to ``callback``."""
        self._subs[topic].append(callback)
        for data, _ in self._history.get(topic, ()):
            self.queue.append((callback, (data,)))

    def follow_clock(
        self, watch: ClockWatch, sources: list[Any], on_clock: Callable[[int], None]
    ) -> None:
        """Follow the local ``/clock`` as one more member of the container's
        :class:`~servo_ros.ros.clockwatch.ClockGroup` (one reader for all of them, placed
        where the first member subscribed)."""
        if self.clocks is None:
            self.clocks = ClockGroup()
            self.subscribe(CLOCK, self.clocks.feed)
        self.clocks.add(watch, sources, on_clock)

    def tap(self, callback: Callable[[str, bytes, int], None]) -> None:
        """Deliver every local message to ``callback(topic, data, publish_time_ns)``."""
        self._taps.append(callback)
        for topic, hist in self._history.items():
            for data, t in hist:
                self.queue.append((callback, (topic, data, t)))

    def publish(self, topic: str, data: bytes) -> None:
        """Queue ``data`` for every local reader of ``topic``."""
        q = self.queue
        for cb in self._subs[topic]:
            q.append((cb, (data,)))
        t = time.time_ns() if self._taps or topic in self._history else 0
        for tap in self._taps:
            q.append((tap, (topic, data, t)))
        hist = self._history.get(topic)
        if hist is not None:
            hist.append((data, t))

    def run(self, limit: int = RUN_LIMIT) -> int:
        """Make up to ``limit`` queued deliveries (those they queue included); how many."""
        q = self.queue
        n = 0
        while q and n < limit:
            cb, args = q.popleft()
            cb(*args)
            n += 1
        self.delivered += n
        return n

    def drive_clocks(self, nodes: Iterable[Any]) -> int:
        """Drive the ROS clocks of the sim-time ``nodes`` from the local ``/clock``.

        rclpy gives every node with ``use_sim_time`` its own best-effort ``/clock``
        subscription (``TimeSource``); here that subscription is replaced by one local
        reader that sets the time of every such node.  A node whose time source does not
        look as expected keeps its own subscription.  Returns the number of nodes driven.
        """
        if CLOCK not in self.topics:
            return 0
        sources = []
        for n in nodes:
            ts: Any = getattr(n, '_time_source', None)
            sub = getattr(ts, '_clock_sub', None)
            if sub is None or not hasattr(ts, '_associated_clocks'):
                continue
            n.destroy_subscription(sub)
            ts._clock_sub = None
            sources.append(ts)
        if not sources:
            return 0
        self.subscribe(CLOCK, _time_setter(sources))
        return len(sources)


def _time_setter(sources: list[Any]) -> Callable[[bytes], None]:
    """A raw ``/clock`` callback doing what ``TimeSource.clock_callback`` does."""
    unpack = struct.Struct('<iI').unpack_from

    def on_clock(data: bytes) -> None:
        sec, nsec = unpack(data, 4)
        t = Time(nanoseconds=sec * NS_PER_S + nsec, clock_type=ClockType.ROS_TIME)
        for ts in sources:
            ts._last_time_set = t
            for clock in ts._associated_clocks:
                clock.set_ros_time_override(t)

    return on_clock


def raw_time_source(node: Any) -> bool:
    """Give a sim-time node a raw ``/clock`` subscription instead of rclpy's typed one.

    Same topic and QoS (best effort, depth 1), same effect on the node's clocks; it only
    skips building a ``rosgraph_msgs/Clock`` object and rclpy's dispatch for every sample
    (in lockstep one per step, in every sim-time node).  rclpy still owns it: turning
    ``use_sim_time`` off destroys it as its own.  False if the node is not on sim time or
    its time source does not look as expected (then nothing changes).
    """
    from rosgraph_msgs.msg import Clock

    ts: Any = getattr(node, '_time_source', None)
    sub = getattr(ts, '_clock_sub', None)
    if sub is None or not hasattr(ts, '_associated_clocks'):
        return False
    qos = sub.qos_profile
    node.destroy_subscription(sub)
    ts._clock_sub = node.create_subscription(Clock, CLOCK, _time_setter([ts]), qos, raw=True)
    return True
