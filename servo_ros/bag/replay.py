"""What a replay of a bag is: its options (validated) and its result, without rclpy.

The player node (:mod:`servo_ros.nodes.player`) takes :class:`ReplayOptions` from its
parameters or from ``servo-ros replay`` and returns a :class:`ReplayResult`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from servo_ros.errors import ConfigError, check_int_range, check_positive, check_range
from servo_ros.interface import CLOCK, STARTUP_TIMEOUT, resolve

__all__ = ['ReplayOptions', 'ReplayResult', 'summary_line']

_CLOCK = resolve(CLOCK)


@dataclass(frozen=True)
class ReplayOptions:
    """What to replay and how.

    Attributes
    ----------
    bag : Path
        Bag directory.
    rate : float
        Speed factor [-]: the log-time spacing is divided by it.
    topics : tuple of str
        Topics to republish (empty: every topic of the bag; ``/clock`` is always the player's).
    loop : bool
        Repeat until stopped.
    start_offset, duration : float
        Skip the first S seconds of the bag [s]; play at most S seconds per pass [s] (0: all).
    wait_subscribers : int
        Wait until every publisher has this many matched subscriptions before the start.
    wait_timeout : float
        Longest wait for subscribers, capture publishers and nodes [s] (wall).
    flow_window : int
        Largest lead over a reader reporting progress [samples] (0: no flow control).
    ack_timeout : float
        Longest wait at the end for every reliable reader to acknowledge everything [s]
        (0: none).  Fast DDS acknowledges on its heartbeats, which can take ~3 s.
    capture : tuple of str
        Topics to capture raw (open loop: what the live controller and monitor send).
    wait_nodes : tuple of str
        servo_ros nodes that must report ``ready`` on ``/diagnostics`` before the start.
    """

    bag: Path
    rate: float = 1.0
    topics: tuple[str, ...] = ()
    loop: bool = False
    start_offset: float = 0.0
    duration: float = 0.0
    wait_subscribers: int = 0
    wait_timeout: float = STARTUP_TIMEOUT
    flow_window: int = 100
    ack_timeout: float = 5.0
    capture: tuple[str, ...] = ()
    wait_nodes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check_range('rate', self.rate, 1e-3, 1e3)
        check_range('start_offset', self.start_offset, 0.0, 1e9)
        check_range('duration', self.duration, 0.0, 1e9)
        check_int_range('wait_subscribers', self.wait_subscribers, 0, 1000)
        check_positive('wait_timeout', self.wait_timeout)
        check_int_range('flow_window', self.flow_window, 0, 10**6)
        check_range('ack_timeout', self.ack_timeout, 0.0, 3600.0)
        bad = [t for t in (*self.topics, *self.capture) if not t.startswith('/')]
        if bad:
            msg = f'parameter topics = {bad!r}: topic names must be absolute (start with /)'
            raise ConfigError(msg)


@dataclass(frozen=True)
class ReplayResult:
    """What a replay did.

    ``published`` counts per topic (``/clock``: the player's clock messages); ``passes`` over
    the bag; ``first_clock_ns``/``last_clock_ns`` [ns]; ``bag_span_s`` the log-time span of one
    pass [s]; ``wall_s`` first to last message [s] (``bag_span_s / rate`` when on time);
    ``max_lateness_s`` the worst delay after a due time [s]; ``flow_wait_s`` [s] and
    ``flow_timeouts`` of flow control; ``interrupted`` by a signal; ``unacked``: topics whose
    reliable readers had not acknowledged everything within ``ack_timeout``; ``qos`` (the
    offered profile and its source) and ``skipped`` topics (and why), per topic.
    """

    published: dict[str, int]
    passes: int
    first_clock_ns: int | None
    last_clock_ns: int | None
    bag_span_s: float
    wall_s: float
    max_lateness_s: float
    flow_wait_s: float
    flow_timeouts: int
    interrupted: bool
    unacked: list[str] = field(default_factory=list)
    qos: dict[str, str] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict."""
        return dataclasses.asdict(self)


def summary_line(r: ReplayResult) -> str:
    """One line: messages, topics, clock messages, passes, wall time."""
    n = sum(v for k, v in r.published.items() if k != _CLOCK)
    return (
        f'{"interrupted" if r.interrupted else "done"}: {n} messages on '
        f'{len(r.published) - 1} topics + {r.published.get(_CLOCK, 0)} clock, '
        f'{r.passes} pass(es), {r.wall_s:.3f} s wall for {r.bag_span_s:.3f} s of bag'
    )
