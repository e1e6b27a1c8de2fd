"""A minimal ``foxglove.sdk.v1`` WebSocket client for the bridge tests.

Independent of the server library: the ``websockets`` package and the documented protocol
(JSON control messages; binary ``0x01`` message data = opcode, uint32 subscription id,
uint64 log time [ns], payload; ``0x02`` service call request = opcode, uint32 service id,
uint32 call id, uint32 encoding length, encoding, payload; ``0x03`` the response, same layout).
Runs its own asyncio loop in a thread; the test thread calls it synchronously.
"""

from __future__ import annotations

import asyncio
import json
import struct
import threading
from collections.abc import Callable
from typing import Any

import websockets

SUBPROTOCOL = 'foxglove.sdk.v1'


class Client:
    """One connection: advertised channels and services, received data, control replies."""

    def __init__(self, port: int, *, timeout: float = 20.0) -> None:
        self.timeout = timeout
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        self.channels: dict[str, dict[str, Any]] = {}
        self.services: dict[str, dict[str, Any]] = {}
        self.json: list[dict[str, Any]] = []
        self.data: dict[int, list[tuple[int, bytes]]] = {}  # subscription id -> (log, cdr)
        self.replies: dict[int, bytes] = {}  # call id -> response payload
        self._cond = threading.Condition()
        self.closed = False
        self.ws: Any = self._run(self._connect(port))
        self._reader = asyncio.run_coroutine_threadsafe(self._read(), self.loop)
        self.wait(lambda: self.channels and self.services, 'advertise')

    def _run(self, coro: Any) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(self.timeout)

    async def _connect(self, port: int) -> Any:
        return await websockets.connect(
            f'ws://127.0.0.1:{port}', subprotocols=[SUBPROTOCOL], max_size=None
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

    def close(self) -> None:
        try:
            self._run(self.ws.close())
            self._reader.result(self.timeout)
        finally:
            self.loop.call_soon_threadsafe(self.loop.stop)
            self.thread.join(self.timeout)
