"""Validation of the ``/clock`` a sim-time node follows: backwards, far ahead, stalled.

rclpy's ``TimeSource`` sets a node's ROS clock to every ``/clock`` it receives; one stray
``/clock`` (a second publisher, a replay, garbage) then moves every ``use_sim_time`` clock
back or far ahead, silently.  :class:`ClockWatch` decides, message by message, whether a
``/clock`` value may be taken, counts what it refuses and reports it; the node (see
``ServoNode`` in :mod:`servo_ros.ros.node`) sets its clocks only from accepted values.

Rules, for a value ``t`` [ns] against the last accepted one ``last``:

* ``t < last``: refused, ``rejected.clock_past`` (a backwards or zero clock);
* ``t - last > max_jump + rate * (wall time since last)``: refused,
  ``rejected.clock_future`` (absurdly far ahead);
* otherwise accepted (``t == last``: accepted, no progress).

The first value is accepted whatever it is unless an ``origin`` is given (then it is checked
against the origin like any other).  A source that really restarted or took over (a plant
restarted at 0, a node that joined a running loop) sends refused values that advance
consistently: after :data:`RESYNC_COUNT` such values spanning :data:`RESYNC_S` of wall time
with no accepted one in between, the watch adopts them (``clock_resyncs``).  Stall: no
advancing value for :data:`STALL_S` (wall) while the node expects progress (a clock was
accepted and the run's end has not been reached) counts ``clock_stalls`` once per stall
(seen by a report, or at the latest when the clock moves again).  :meth:`ClockWatch.status`
gives WARN while stalled and for :data:`HOLD_S` after a stall or a refusal.

Per message: one ``perf_counter`` call and a few integer comparisons.  The node side
(:func:`take_time_source`, :func:`set_clocks`) does what rclpy's ``TimeSource`` does, for
accepted values only.  In the composed container every sim-time node follows the same
in-process ``/clock``: :class:`ClockGroup` parses each message once, reads the wall clock
once and builds one time point for all of them, and still lets each node's own watch decide.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Mapping
from typing import Any

from rclpy.clock_type import ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.time import Time

from servo_ros.interface import CLOCK, NS_PER_S

__all__ = [
    'HOLD_S',
    'MAX_JUMP_S',
    'RATE',
    'RESYNC_COUNT',
    'RESYNC_S',
    'STALL_S',
    'ClockGroup',
    'ClockWatch',
    'parse_clock',
    'run_end_ns',
    'set_clocks',
    'take_time_source',
]

MAX_JUMP_S = 10.0
"""[s] sim time a ``/clock`` may always advance at once (a reader off the critical path
sees only the newest clock of a batch; a loaded machine stalls a process for ~0.3 s)."""
RATE = 1000.0
"""[s/s] further sim time allowed per wall second since the last accepted clock (a lockstep
run reaches ~10, a replay at ``rate`` R runs at R)."""
STALL_S = 0.5
"""[s] wall time without an advancing ``/clock`` that counts as a stall."""
HOLD_S = 1.0
"""[s] wall time the status stays WARN after a refused ``/clock`` (>= one report period)."""
RESYNC_COUNT = 100
RESYNC_S = 1.0
"""A source that sends :data:`RESYNC_COUNT` consistently advancing refused values over at
least this long [s] (wall), with no accepted value in between, is adopted."""
OK, WARN = 0, 1
REASONS = ('clock_past', 'clock_future', 'clock_malformed')
_unpack = struct.Struct('<iI').unpack_from


def parse_clock(data: bytes) -> int:
    """``rosgraph_msgs/Clock`` CDR (little endian) -> time [ns]; -1 if malformed."""
    if len(data) < 12 or data[0] != 0 or data[1] != 1:
        return -1
    sec, nsec = _unpack(data, 4)
    if sec < 0 or nsec >= NS_PER_S:
        return -1
    ns: int = sec * NS_PER_S + nsec
    return ns


def run_end_ns(values: Mapping[str, object]) -> int | None:
    """[ns] stamp of the last sample of a run (``duration``, ``sample_period``), or None."""
    try:
        h = float(values['sample_period'])  # type: ignore[arg-type]
        duration = float(values['duration'])  # type: ignore[arg-type]
    except (KeyError, TypeError, ValueError):
        return None
    h_ns = round(h * NS_PER_S)
    return (round(duration / h) - 1) * h_ns if h_ns > 0 else None


def take_time_source(node: Any) -> list[Any]:
    """Remove rclpy's ``/clock`` subscription of a sim-time node; its ``TimeSource`` in a list.

    Empty if the node is not on sim time (or its time source does not look as expected).
    rclpy no longer owns a ``/clock`` subscription then: turning ``use_sim_time`` off at run
    time leaves the node's own in place (the clocks ignore the override), turning it on
    again adds rclpy's unvalidated one.  ``bus.raw_time_source`` and
    ``LocalBus.drive_clocks`` find nothing to replace afterwards.
    """
    ts = getattr(node, '_time_source', None)
    sub = getattr(ts, '_clock_sub', None)
    if sub is None or not hasattr(ts, '_associated_clocks'):
        return []
    node.destroy_subscription(sub)
    ts._clock_sub = None  # type: ignore[union-attr]
    return [ts]


def set_clocks(sources: list[Any], t_ns: int) -> None:
    """Set the clocks of the time ``sources`` to ``t_ns`` (``TimeSource.clock_callback``)."""
    t = Time(nanoseconds=t_ns, clock_type=ClockType.ROS_TIME)
    for ts in sources:
        ts._last_time_set = t
        for clock in ts._associated_clocks:
            clock.set_ros_time_override(t)


def _ros_time(t_ns: int) -> Time:
    """``Time(nanoseconds=t_ns, clock_type=ROS_TIME)`` without its argument checks.

    ``t_ns`` comes from :func:`parse_clock` (0 <= t_ns < 2**63): the checks cannot fail.
    """
    t = Time.__new__(Time)
    t._time_handle = _rclpy.rcl_time_point_t(t_ns, ClockType.ROS_TIME)
    return t


class ClockGroup:
    """The nodes of one process that follow the same ``/clock`` (the container's bus).

    :meth:`feed` does for every member what ``ServoNode`` does for its own ``/clock``
    subscription -- its :class:`ClockWatch` accepts or refuses the value (and counts), an
    accepted value sets the member's clocks, then its ``on_clock`` -- in the order the
    members joined, with one parse, one wall-clock reading and one time point per message.
    """

    __slots__ = ('_clock', 'members')

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self._clock = clock
        self.members: list[tuple[ClockWatch, list[Any], Callable[[int], None]]] = []

    def add(self, watch: ClockWatch, sources: list[Any], on_clock: Callable[[int], None]) -> None:
        """A member: its watch, its time sources (the list is read at every message, so
        sources taken later count) and its ``on_clock(t_ns)``."""
        self.members.append((watch, sources, on_clock))

    def feed(self, data: bytes) -> None:
        """One ``/clock`` message (CDR) for every member."""
        t = parse_clock(data)
        now = self._clock()
        if t < 0:
            for watch, _, _ in self.members:
                watch._refuse('clock_malformed', now)
            return
        tp: Time | None = None
        for watch, sources, on_clock in self.members:
            if not watch.take_at(t, now):
                continue
            if sources:
                if tp is None:
                    tp = _ros_time(t)
                handle = tp._time_handle
                for ts in sources:
                    ts._last_time_set = tp
                    # Clock.set_ros_time_override without its type check and in-use
                    # guard: a node's clocks live as long as the node, which outlives the spin
                    for clock in ts._associated_clocks:
                        clock.handle.set_ros_time_override(handle)
            on_clock(t)


class ClockWatch:
    """Accepts or refuses ``/clock`` values for one node (see the module docstring).

    Parameters
    ----------
    count : callable
        ``count(key)`` increments a node counter (``ServoNode.count``).
    end_ns : int or None
        [ns] last clock of the run (``duration``; None: unknown): no stall is reported once
        the clock has reached ``end_ns``.
    origin_ns : int or None
        [ns] clock before the first message (None: the first value is taken as it comes).
    max_jump_ns : int
        [ns] advance always allowed (default :data:`MAX_JUMP_S`).
    rate : float
        [s/s] further advance allowed per wall second since the last accepted value.
    clock : callable
        Wall clock [s] (``time.perf_counter``; injectable for tests).
    """

    __slots__ = (
        '_cand',
        '_clock',
        '_count',
        '_in_stall',
        '_streak',
        '_t_cand',
        '_t_streak',
        'end_ns',
        'last_ns',
        'max_jump_ns',
        'origin',
        'rate',
        'rejected',
        'stall_s',
        't_last',
        't_progress',
        't_rejected',
        't_stall_end',
    )

    def __init__(
        self,
        count: Callable[[str], None],
        *,
        end_ns: int | None = None,
        origin_ns: int | None = None,
        max_jump_ns: int = round(MAX_JUMP_S * NS_PER_S),
        rate: float = RATE,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self._count = count
        self._clock = clock
        self.end_ns = end_ns
        self.origin = origin_ns is not None
        self.last_ns = origin_ns if origin_ns is not None else -(2**62)
        self.max_jump_ns = max_jump_ns
        self.rate = rate * NS_PER_S  # [ns/s]
        self.t_last = clock()
        self.t_progress = -1.0  # wall time of the last advancing value (-1: none yet)
        self.t_rejected = -1e300
        self.rejected = dict.fromkeys(REASONS, 0)
        self._cand = -1
        self._t_cand = 0.0
        self._streak = 0
        self._t_streak = 0.0
        self._in_stall = False
        self.stall_s = 0.0
        self.t_stall_end = -1e300

    @property
    def started(self) -> bool:
        """Whether a value was accepted."""
        return self.t_progress >= 0.0

    def take(self, t_ns: int) -> bool:
        """Whether the node may set its clock to ``t_ns`` (counted when refused)."""
        return self.take_at(t_ns, self._clock())

    def take_at(self, t_ns: int, now: float) -> bool:
        """As :meth:`take`, with the wall clock [s] already read (``now``)."""
        d = t_ns - self.last_ns
        if 0 <= d <= self.max_jump_ns:  # (before the first value of no origin: d is huge)
            if d or self.t_progress < 0.0:
                if now - self.t_progress > STALL_S and self.t_progress >= 0.0:
                    self._resumed(now)
                self.t_progress = now
            self.last_ns = t_ns
            self.t_last = now
            self._streak = 0
            return True
        return self._odd(t_ns, d, now)

    def feed(self, data: bytes) -> int:
        """A ``/clock`` message (CDR): its time [ns] if accepted, else -1 (counted)."""
        t = parse_clock(data)
        if t < 0:
            self._refuse('clock_malformed', self._clock())
            return -1
        return t if self.take(t) else -1

    def _odd(self, t: int, d: int, now: float) -> bool:
        """Slow path: first value, large advance (within the rate), refusal, resync."""
        if not self.origin and self.t_progress < 0.0:
            return self._accept(t, now)
        if d >= 0 and d <= self.max_jump_ns + self.rate * (now - self.t_last):
            return self._accept(t, now)
        c = self._cand
        if c >= 0 and 0 < t - c <= self.max_jump_ns + self.rate * (now - self._t_cand):
            self._streak += 1
            if self._streak >= RESYNC_COUNT and now - self._t_streak >= RESYNC_S:
                self._count('clock_resyncs')
                return self._accept(t, now)
        else:
            self._streak = 0
            self._t_streak = now
        self._cand, self._t_cand = t, now
        self._refuse('clock_past' if d < 0 else 'clock_future', now)
        return False

    def _accept(self, t: int, now: float) -> bool:
        if self.t_progress >= 0.0 and now - self.t_progress > STALL_S:
            self._resumed(now)
        self.last_ns = t
        self.t_last = self.t_progress = now
        self._cand = -1
        self._streak = 0
        return True

    def _refuse(self, reason: str, now: float) -> None:
        self.rejected[reason] += 1
        self.t_rejected = now
        self._count('rejected.' + reason)

    def _resumed(self, now: float) -> None:
        """The clock advances after a stall (counted here if no report saw it)."""
        if not self._in_stall:
            self._count('clock_stalls')
        self._in_stall = False
        self.stall_s = now - self.t_progress
        self.t_stall_end = now

    def stalled(self, now: float) -> bool:
        """Whether the clock stands still while progress is expected (counts the stall)."""
        expect = self.t_progress >= 0.0 and (self.end_ns is None or self.last_ns < self.end_ns)
        stall = expect and now - self.t_progress > STALL_S
        if stall and not self._in_stall:
            self._count('clock_stalls')
            self._in_stall = True
        return stall

    def status(self, now: float) -> tuple[int, str]:
        """``(WARN, why)`` while stalled or shortly after a stall or refusal, else ``(OK, '')``."""
        why = []
        if self.stalled(now):
            why.append(
                f'/{CLOCK} stalled at {self.last_ns / NS_PER_S:.3f} s for '
                f'{now - self.t_progress:.1f} s (wall)'
            )
        elif now - self.t_stall_end < HOLD_S:
            why.append(f'/{CLOCK} stalled for {self.stall_s:.1f} s (wall), resumed')
        if now - self.t_rejected < HOLD_S:
            r = self.rejected
            why.append(
                f'/{CLOCK} rejected: {r["clock_past"]} backwards, {r["clock_future"]} far ahead, '
                f'{r["clock_malformed"]} malformed'
            )
        return (WARN, '; '.join(why)) if why else (OK, '')

    def merge(self, level: int, message: str, now: float) -> tuple[int, str]:
        """A node's ``/diagnostics`` level and message with :meth:`status` folded in."""
        cl, why = self.status(now)
        if not cl:
            return level, message
        return (cl, why) if level < cl else (level, f'{message}; {why}')
