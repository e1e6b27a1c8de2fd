"""A minimal ``foxglove.sdk.v1`` WebSocket client for the bridge tests.

Independent of the server library: the ``websockets`` package and the documented protocol
(JSON control messages; binary ``0x01`` message data = opcode, uint32 subscription id,
uint64 log time [ns], payload; ``0x02`` service call request = opcode, uint32 service id,
uint32 call id, uint32 encoding length, encoding, payload; ``0x03`` the response, same layout;
``0x02`` from the server: time = opcode, uint64 [ns]; playback control (capability
``playbackControl``), client to server ``0x03``: opcode, uint8 command (0 play, 1 pause),
float32 speed, uint8 had_seek, uint64 seek time [ns], uint32 request id length, request id;
server to client ``0x05`` playback state: opcode, uint8 status (0 playing, 1 paused,
2 buffering, 3 ended), uint64 current time [ns], float32 speed, uint8 did_seek, uint32 request
id length, request id; all little endian).
Runs its own asyncio loop in a thread; the test thread calls it synchronously.  With ``tls``
(an ``ssl.SSLContext``) it connects to ``wss://localhost:PORT``.
"""

from __future__ import annotations

import asyncio
import json
import ssl
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import websockets

SUBPROTOCOL = 'foxglove.sdk.v1'
PLAY, PAUSE = 0, 1
STATUS = ('playing', 'paused', 'buffering', 'ended')


@dataclass(frozen=True)
class PlaybackState:
    """A ``playbackState`` message (binary opcode 0x05)."""

    status: str
    current_time: int
    speed: float
    did_seek: bool
    request_id: str
    received: int  # messages of every subscription received before it


class Client:
    """One connection: advertised channels and services, received data, control replies."""

    def __init__(
        self,
        port: int,
        *,
        timeout: float = 20.0,
        services: bool = True,
        tls: ssl.SSLContext | None = None,
    ) -> None:
        self.timeout = timeout
        self.tls = tls
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        self.channels: dict[str, dict[str, Any]] = {}
        self.services: dict[str, dict[str, Any]] = {}
        self.json: list[dict[str, Any]] = []
        self.data: dict[int, list[tuple[int, bytes]]] = {}  # subscription id -> (log, cdr)
        self.replies: dict[int, bytes] = {}  # call id -> response payload
        self.times: list[int] = []  # server time messages [ns]
        self.states: list[PlaybackState] = []
        self.n_data = 0
        self.order: list[tuple[int, int, bytes]] = []  # (subscription, log, cdr) as received
        self._cond = threading.Condition()
        self.closed = False
        self.ws: Any = self._run(self._connect(port))
        self._reader = asyncio.run_coroutine_threadsafe(self._read(), self.loop)
        self.wait(lambda: self.channels and (self.services or not services), 'advertise')
        self.info = next(m for m in self.json if m.get('op') == 'serverInfo')

    def _run(self, coro: Any) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(self.timeout)

    async def _connect(self, port: int) -> Any:
        # with TLS the name the test certificate is issued to
        uri = f'ws://127.0.0.1:{port}' if self.tls is None else f'wss://localhost:{port}'
        return await websockets.connect(
            uri,
            subprotocols=[SUBPROTOCOL],
            max_size=None,
            ssl=self.tls,
        )

    async def _read(self) -> None:
        try:
            async for m in self.ws:
                with self._cond:
                    if isinstance(m, str):
                        msg = json.loads(m)
                        self.json.append(msg)
                        if msg.get('op') == 'advertise':
                            self.channels.update({c['topic']: c for c in msg['channels']})
                        elif msg.get('op') == 'advertiseServices':
                            self.services.update({s['name']: s for s in msg['services']})
                    elif m[0] == 1:
                        sub, log = struct.unpack_from('<IQ', m, 1)
                        self.data.setdefault(sub, []).append((log, bytes(m[13:])))
                        self.order.append((sub, log, bytes(m[13:])))
                        self.n_data += 1
                    elif m[0] == 2:
                        self.times.append(struct.unpack_from('<Q', m, 1)[0])
                    elif m[0] == 5:
                        st, now, speed, seek, n = struct.unpack_from('<BQfBI', m, 1)
                        rid = bytes(m[19 : 19 + n]).decode()
                        self.states.append(
                            PlaybackState(STATUS[st], now, speed, bool(seek), rid, self.n_data)
                        )
                    elif m[0] == 3:
                        _, call, n = struct.unpack_from('<III', m, 1)
                        self.replies[call] = bytes(m[13 + n :])
                    self._cond.notify_all()
        except websockets.ConnectionClosed:
            pass
        finally:
            with self._cond:
                self.closed = True
                self._cond.notify_all()

    def wait(self, cond: Callable[[], Any], what: str) -> Any:
        """Wait until ``cond()`` is true (AssertionError naming ``what`` after the timeout,
        ConnectionError if the server closed the connection first)."""
        with self._cond:
            ok = self._cond.wait_for(lambda: cond() or self.closed, self.timeout)
            if not cond() and self.closed:
                msg = f'the server closed the connection before {what}'
                raise ConnectionError(msg)
        assert ok, f'no {what} within {self.timeout} s'
        return ok

    def send(self, msg: dict[str, Any] | bytes) -> None:
        self._run(self.ws.send(msg if isinstance(msg, bytes) else json.dumps(msg)))

    def subscribe(self, topics: dict[int, str]) -> None:
        subs = [{'id': i, 'channelId': self.channels[t]['id']} for i, t in topics.items()]
        self.send({'op': 'subscribe', 'subscriptions': subs})

    def reply(self, op: str, rid: str) -> dict[str, Any]:
        """The JSON message ``op`` answering request id ``rid``."""
        self.wait(lambda: any(m.get('op') == op and m.get('id') == rid for m in self.json), op)
        return next(m for m in self.json if m.get('op') == op and m.get('id') == rid)

    def call(self, service: str, call_id: int, payload: bytes) -> bytes:
        sid = self.services[service]['id']
        enc = b'cdr'
        self.send(struct.pack('<BIII', 2, sid, call_id, len(enc)) + enc + payload)
        self.wait(lambda: call_id in self.replies, f'{service} response')
        return self.replies[call_id]

    def playback(
        self, rid: str, command: int, speed: float = 1.0, seek: int | None = None
    ) -> PlaybackState:
        """Send a playback control request; the playback state answering it."""
        r = rid.encode()
        head = struct.pack('<BBfBQI', 3, command, speed, seek is not None, seek or 0, len(r))
        self.send(head + r)
        self.wait(lambda: any(s.request_id == rid for s in self.states), f'state for {rid}')
        return next(s for s in self.states if s.request_id == rid)

    def close(self) -> None:
        try:
            self._run(self.ws.close())
            self._reader.result(self.timeout)
        finally:
            self.loop.call_soon_threadsafe(self.loop.stop)
            self.thread.join(self.timeout)
