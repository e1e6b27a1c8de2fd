"""A recorded bag served to Foxglove with playback controls (``servo-ros replay BAG --foxglove``).

A foxglove-sdk WebSocket server with the ``playbackControl`` and ``time`` capabilities: the
app's playback bar plays, pauses, seeks and changes the speed, and the server sends the bag's
messages on the schedule that gives.  No ROS graph is involved: the bag is read with
:class:`~servo_ros.bag.BagReader` and nothing but the WebSocket is opened.

* **Channels** as the live bridge advertises them (:mod:`servo_ros.viewer.channels`): one per
  topic of the bag, the installed ``ros2msg`` text (the bag's stored definition for a type
  that is not installed), ``cdr``, the stored CDR bytes unchanged; log time = the header
  stamp (a bag looks in Foxglove exactly as the live run did), the recorded log time for
  the types without one.
* **Playback clock**: the recorded log time [ns].  The data range (``dataStartTime`` /
  ``dataEndTime``) is the bag's, cut to ``start_offset`` / ``duration``.  Playing at speed
  ``s`` sends every message whose log time is at most ``t0 + s (wall - wall0)``; the
  server never runs ahead of that schedule, and ``max_lateness_s`` in the summary says how
  far behind it fell.  The server's time is broadcast every :data:`TIME_PERIOD`.
* **Requests**: Play / Pause, the speed (finite, in ``[MIN_SPEED, MAX_SPEED]``; anything else
  keeps the old one and answers with an error status) and a seek (clamped to the data
  range).  Every request is answered with the playback state (``status``, current time,
  speed, ``did_seek``, the request id).  After a seek the latest message at or before the
  new time of each transient-local topic (``/reference/tracking``, ``/reference``) is sent
  again, as a late-joining ROS subscriber would get it.  At the end the status is
  ``Ended``; Play then starts again from the beginning of the range.
* It starts **paused** at the start of the range (a client connecting later misses
  nothing); ``play=True`` starts playing at once.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove.websocket import (
    Capability,
    PlaybackCommand,
    PlaybackControlRequest,
    PlaybackState,
    PlaybackStatus,
    ServerListener,
    StatusLevel,
)
from numpy.typing import NDArray

from servo_ros.bag import BagReader
from servo_ros.errors import ConfigError, check_int_range
from servo_ros.viewer.channels import log_time_of, make_channel

__all__ = ['MAX_SPEED', 'MIN_SPEED', 'BagServer', 'ServeOptions']

MIN_SPEED = 1e-3
MAX_SPEED = 1e3
"""Accepted playback speeds (factor of real time)."""
TIME_PERIOD = 0.05
"""Wall period [s] of the server-time broadcasts while playing."""
TICK = 0.005
"""Longest wall sleep [s] of the pacing loop while playing."""
_STATUS = (
    (PlaybackStatus.Playing, 'playing'),
    (PlaybackStatus.Paused, 'paused'),
    (PlaybackStatus.Buffering, 'buffering'),
    (PlaybackStatus.Ended, 'ended'),
)  # the SDK's enum is not hashable


@dataclass(frozen=True)
class ServeOptions:
    """What ``servo-ros replay BAG --foxglove`` serves.

    Parameters
    ----------
    bag : Path
        Bag directory.
    port : int
        TCP port (0: any free port; the chosen one is :attr:`BagServer.port`).
    host : str
        Address to bind (loopback by default: the protocol has no authentication).
    speed : float
        Initial playback speed [1].
    start_offset, duration : float
        Range served [s]: from the bag start + ``start_offset``, ``duration`` long (0: to
        the end).
    topics : tuple of str
        Topics served (empty: all).
    play : bool
        Start playing at once (default: paused at the start).
    client_backlog : int
        Messages the server queues per client before it drops the oldest.
    """

    bag: Path
    port: int = 8765
    host: str = '127.0.0.1'
    speed: float = 1.0
    start_offset: float = 0.0
    duration: float = 0.0
    topics: tuple[str, ...] = ()
    play: bool = False
    client_backlog: int = 100_000

    def __post_init__(self) -> None:
        check_int_range('foxglove', self.port, 0, 65535)
        check_int_range('client_backlog', self.client_backlog, 1, 10**8)
        if not (math.isfinite(self.speed) and MIN_SPEED <= self.speed <= MAX_SPEED):
            msg = f'parameter rate = {self.speed!r} is out of range: [{MIN_SPEED}, {MAX_SPEED}]'
            raise ConfigError(msg)


@dataclass
class _Stats:
    sent: dict[str, int] = field(default_factory=dict)
    requests: int = 0
    refused: int = 0
    seeks: int = 0
    max_lateness_s: float = 0.0


class BagServer(ServerListener):
    """The bag, its channels and the playback state (see the module docstring).

    Parameters
    ----------
    opts : ServeOptions
        What to serve.

    Raises
    ------
    BagError, BagFormatError
        The bag cannot be read.
    ConfigError
        An unknown topic, an empty range, or the server cannot start (port in use).
    """

    def __init__(self, opts: ServeOptions) -> None:
        self.opts = opts
        with BagReader(opts.bag) as r:
            known = r.topics
            unknown = [t for t in opts.topics if t not in known]
            if unknown:
                msg = f'parameter topics: {", ".join(unknown)} not in the bag'
                raise ConfigError(msg)
            names = sorted(opts.topics or known)
            data = r.read_topics(names)
            offers = {t: r.channels[t].offered_qos_profiles for t in names}
            latched = {
                t for t in names if any(q.durability == 'transient_local' for q in offers[t])
            }
            self._ctx = foxglove.Context()
            self._channels = {
                t: make_channel(t, known[t], self._ctx, r.channels[t].definition) for t in names
            }
        self.types = {t: known[t] for t in names}
        logs = [data[t].log_time_ns for t in names]
        every = np.concatenate(logs) if logs else np.zeros(0, np.int64)
        if not every.size:
            msg = f'parameter bag = {str(opts.bag)!r}: no message to serve'
            raise ConfigError(msg)
        first = int(every.min())
        self.start = first + round(opts.start_offset * 1e9)
        last = int(every.max())
        self.end = min(last, self.start + round(opts.duration * 1e9)) if opts.duration else last
        if self.start > self.end:
            msg = (
                f'parameter start_offset = {opts.start_offset!r} is beyond the bag '
                f'({(last - first) / 1e9:g} s)'
            )
            raise ConfigError(msg)
        order = np.argsort(every, kind='stable')
        self._times: NDArray[np.int64] = every[order]
        self.message_count = len(self._times)
        which = np.concatenate([np.full(len(x), i, np.int64) for i, x in enumerate(logs)])
        index = np.concatenate([np.arange(len(x), dtype=np.int64) for x in logs])
        self._which = which[order].tolist()
        self._index = index[order].tolist()
        self._names = names
        self._payloads = [data[t].data for t in names]
        self._topic_times = {t: data[t].log_time_ns for t in latched}
        self._lock = threading.Condition()
        self._status = PlaybackStatus.Playing if opts.play else PlaybackStatus.Paused
        self._speed = opts.speed
        self._cursor = self._position(self.start)
        self._anchor_t, self._anchor_wall = self.start, time.monotonic()
        self.stats = _Stats(sent=dict.fromkeys(names, 0))
        self._resend: list[str] = sorted(latched)
        try:
            self.server = foxglove.start_server(
                name=f'servo_ros replay {Path(opts.bag).name}',
                host=opts.host,
                port=opts.port,
                capabilities=[Capability.PlaybackControl, Capability.Time],
                server_listener=self,
                context=self._ctx,
                playback_time_range=(self.start, self.end),
                message_backlog_size=opts.client_backlog,
            )
        except Exception as exc:  # the SDK raises RuntimeError and friends
            msg = (
                f'parameter foxglove = {opts.port}: the Foxglove server did not start '
                f'({str(exc).splitlines()[0]})'
            )
            raise ConfigError(msg) from None
        self.port: int = self.server.port

    # -- state -----------------------------------------------------------------------------
    def _position(self, t: int) -> int:
        return int(np.searchsorted(self._times, t, side='left'))

    def _now(self) -> int:
        """Playback time [ns] (under the lock)."""
        if self._status != PlaybackStatus.Playing:
            return self._anchor_t
        dt = (time.monotonic() - self._anchor_wall) * self._speed
        return min(self.end, self._anchor_t + round(dt * 1e9))

    def _state(self, request_id: str | None, did_seek: bool = False) -> PlaybackState:
        return PlaybackState(
            status=self._status,
            current_time=self._now(),
            playback_speed=self._speed,
            did_seek=did_seek,
            request_id=request_id,
        )

    def _seek(self, t: int) -> None:
        """Move to ``t`` [ns] (under the lock); transient-local topics get their latest."""
        t = min(max(t, self.start), self.end)
        self._cursor = self._position(t)
        self._anchor_t, self._anchor_wall = t, time.monotonic()
        self.stats.seeks += 1
        for topic in self._resend:
            k = int(np.searchsorted(self._topic_times[topic], t, side='right')) - 1
            if k >= 0:
                i = self._names.index(topic)
                self._send(i, k, int(self._topic_times[topic][k]))

    # -- ServerListener (the SDK's thread) -------------------------------------------------
    def on_playback_control_request(self, req: PlaybackControlRequest) -> PlaybackState:
        """Apply a client's request; the state that results, for the client."""
        with self._lock:
            self.stats.requests += 1
            self._anchor_t, self._anchor_wall = self._now(), time.monotonic()
            speed = req.playback_speed
            if math.isfinite(speed) and MIN_SPEED <= speed <= MAX_SPEED:
                self._speed = float(speed)
            else:
                self.stats.refused += 1
                self.server.publish_status(
                    f'playback speed {speed!r} refused: [{MIN_SPEED:g}, {MAX_SPEED:g}]',
                    StatusLevel.Error,
                )
            seek = req.seek_time
            if seek is not None:
                self._seek(int(seek))
            play = req.playback_command == PlaybackCommand.Play
            if play and self._status == PlaybackStatus.Ended and seek is None:
                self._seek(self.start)  # Play after the end: from the start again
            self._status = PlaybackStatus.Playing if play else PlaybackStatus.Paused
            if play and self._cursor >= len(self._times):
                self._status = PlaybackStatus.Ended
            self._lock.notify_all()
            return self._state(req.request_id or None, did_seek=seek is not None)

    # -- the pacing loop (the caller's thread) ---------------------------------------------
    def _send(self, i: int, k: int, t: int) -> None:
        topic = self._names[i]
        data = self._payloads[i][k]
        self._channels[topic].log(data, log_time=log_time_of(self.types[topic], data, t))
        self.stats.sent[topic] += 1

    def _emit_due(self) -> None:
        """Send what is due (under the lock); Ended at the end of the range."""
        now = self._now()
        times, n = self._times, len(self._times)
        while self._cursor < n and times[self._cursor] <= now:
            k = self._cursor
            t = int(times[k])
            if t > self.end:
                self._cursor = n
                break
            late = (now - t) / 1e9 / self._speed
            self.stats.max_lateness_s = max(self.stats.max_lateness_s, late)
            self._send(self._which[k], self._index[k], t)
            self._cursor += 1
        if self._cursor >= n or times[self._cursor] > self.end:
            self._status = PlaybackStatus.Ended
            self._anchor_t = self.end
            self.server.broadcast_time(self.end)
            self.server.broadcast_playback_state(self._state(None))

    def serve(self, stopped: Callable[[], bool]) -> None:
        """Pace the playback until ``stopped()`` is true (checked every few ms)."""
        last_time = 0.0
        while not stopped():
            with self._lock:
                if self._status != PlaybackStatus.Playing:
                    self._lock.wait(TIME_PERIOD)
                    continue
                self._emit_due()
                wall = time.monotonic()
                if wall - last_time >= TIME_PERIOD and self._status == PlaybackStatus.Playing:
                    self.server.broadcast_time(self._now())
                    last_time = wall
                wait = TICK
                if self._cursor < len(self._times):
                    ahead = (int(self._times[self._cursor]) - self._now()) / 1e9 / self._speed
                    wait = min(TICK, max(ahead, 0.0))
            if wait > 0:
                time.sleep(wait)

    def summary(self) -> dict[str, Any]:
        """Counts: messages sent per topic, requests (refused), seeks, lateness [s]."""
        with self._lock:
            return {
                'bag': str(self.opts.bag),
                'port': self.port,
                'range_s': [self.start / 1e9, self.end / 1e9],
                'sent': dict(self.stats.sent),
                'requests': self.stats.requests,
                'refused_requests': self.stats.refused,
                'seeks': self.stats.seeks,
                'max_lateness_s': self.stats.max_lateness_s,
                'status': next(n for st, n in _STATUS if st == self._status),
            }

    def stop(self) -> None:
        """Stop the server (idempotent)."""
        self.server.stop()
