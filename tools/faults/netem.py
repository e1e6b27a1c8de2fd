"""A user-space network emulator: an Ethernet bridge between two interfaces that delays,
drops or cuts frames.

The test machine's kernel is built without ``sch_netem`` (``tc qdisc add ... netem`` answers
"Specified qdisc kind is unknown"), so ``tc netem delay`` / ``loss`` cannot be used.  This
bridge does the same at layer 2 in the relay namespace R of :class:`~tools.faults.netns.
NetnsLink` (``relay=True``): every frame that arrives on one interface (``AF_PACKET`` raw
socket, frames the kernel sends itself are ignored) is sent out on the other after
``delay`` [s] (FIFO per direction, like netem's constant delay), or dropped with probability
``loss`` (independent draws from a seeded generator), or dropped while the link is ``cut``.

Run it as ``nsenter --net=/run/netns/<R> python -m tools.faults.netem --left IF --right IF
--control SOCK [--delay-ms D] [--loss P] [--seed S] [--stats FILE]``; it prints ``ready``
once both interfaces are open.  Settings change at run time through the control socket (a
Unix stream socket: one JSON object per connection, answered with the statistics), see
:func:`control`.  :class:`Netem` starts and stops the process from a test.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import select
import signal
import socket
import subprocess
import sys
import time
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from servo_ros.errors import check_range
from servo_ros.ros.spawn import spawn

__all__ = ['Bridge', 'Netem', 'control', 'main']

ETH_P_ALL = 0x0003
PACKET_OUTGOING = 4
MAX_WAIT = 0.05
"""Longest select() wait [s] (the stop flag is seen within this)."""
RCVBUF = 8 * 1024 * 1024


class Bridge:
    """The frame forwarder (one thread, one select loop).

    Parameters
    ----------
    left, right : str
        Interface names (in the calling process's network namespace).
    delay_s : float
        One-way delay, both directions [s].
    loss : float
        Drop probability per frame, both directions [-].
    seed : int
        Seed of the loss draws.
    """

    def __init__(
        self, left: str, right: str, *, delay_s: float = 0.0, loss: float = 0.0, seed: int = 0
    ) -> None:
        self.names = (left, right)
        self.socks = [self._open(left), self._open(right)]
        self.delay_s = 0.0
        self.loss = 0.0
        self.cut = False
        self.configure({'delay_ms': delay_s * 1e3, 'loss': loss})
        self.rng = random.Random(seed)
        self.queues: list[deque[tuple[float, bytes]]] = [deque(), deque()]
        self.forwarded = [0, 0]
        self.dropped = [0, 0]
        self.cut_dropped = [0, 0]
        self.send_errors = 0
        self.max_queue = 0
        self.late: list[float] = []  # send time - due time [s] of delayed frames (sampled)

    @staticmethod
    def _open(ifname: str) -> socket.socket:
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
        s.bind((ifname, ETH_P_ALL))
        s.setblocking(False)
        return s

    def configure(self, cfg: Mapping[str, Any]) -> None:
        """Apply ``delay_ms`` [ms], ``loss`` [-] and ``cut`` (bool) where given.

        Raises
        ------
        ConfigError
            A value out of range (delay [0, 10000] ms, loss [0, 1]) or not a number.
        """
        if 'delay_ms' in cfg:
            self.delay_s = check_range('delay_ms', cfg['delay_ms'], 0.0, 10_000.0) / 1e3
        if 'loss' in cfg:
            self.loss = check_range('loss', cfg['loss'], 0.0, 1.0)
        if 'cut' in cfg:
            self.cut = bool(cfg['cut'])

    def stats(self) -> dict[str, Any]:
        """Counters per direction (``0``: left -> right, ``1``: right -> left)."""
        late = sorted(self.late)
        p99 = late[int(0.99 * (len(late) - 1))] if late else math.nan
        return {
            'interfaces': list(self.names),
            'delay_ms': self.delay_s * 1e3,
            'loss': self.loss,
            'cut': self.cut,
            'forwarded': list(self.forwarded),
            'dropped': list(self.dropped),
            'cut_dropped': list(self.cut_dropped),
            'send_errors': self.send_errors,
            'max_queue': self.max_queue,
            'late_mean_ms': (sum(late) / len(late) * 1e3) if late else math.nan,
            'late_p99_ms': p99 * 1e3,
            'late_max_ms': (late[-1] * 1e3) if late else math.nan,
        }

    def _receive(self, i: int, now: float) -> None:
        s = self.socks[i]
        out = self.queues[1 - i]
        for _ in range(256):
            try:
                frame, addr = s.recvfrom(65536)
            except BlockingIOError:
                return
            if addr[2] == PACKET_OUTGOING:
                continue  # sent by this host (or by us) on that interface
            if self.cut:
                self.cut_dropped[i] += 1
                continue
            if self.loss > 0.0 and self.rng.random() < self.loss:
                self.dropped[i] += 1
                continue
            if self.delay_s == 0.0 and not out:
                self._send(1 - i, frame, now, now)
            else:
                out.append((now + self.delay_s, frame))
                self.max_queue = max(self.max_queue, len(out))

    def _send(self, j: int, frame: bytes, due: float, now: float) -> None:
        try:
            self.socks[j].send(frame)
        except OSError:
            self.send_errors += 1
            return
        self.forwarded[1 - j] += 1
        if self.delay_s > 0.0 and len(self.late) < 200_000:
            self.late.append(now - due)

    def _flush(self, now: float) -> float:
        """Send what is due; returns the time of the next due frame (inf if none)."""
        nxt = math.inf
        for j, q in enumerate(self.queues):
            while q and q[0][0] <= now:
                due, frame = q.popleft()
                self._send(j, frame, due, now)
            if q:
                nxt = min(nxt, q[0][0])
        return nxt

    def run(self, stop: list[bool], ctl: socket.socket | None = None) -> None:
        """Forward until ``stop[0]`` is set; serve the control socket if given."""
        clock = time.monotonic
        watch: list[socket.socket] = [*self.socks] + ([ctl] if ctl is not None else [])
        while not stop[0]:
            now = clock()
            nxt = self._flush(now)
            wait = min(MAX_WAIT, max(0.0, nxt - clock()))
            try:
                ready, _, _ = select.select(watch, [], [], wait)
            except InterruptedError:
                continue
            now = clock()
            for r in ready:
                if r is ctl:
                    self._serve(ctl)
                else:
                    self._receive(self.socks.index(r), now)

    def _serve(self, ctl: socket.socket) -> None:
        conn, _ = ctl.accept()
        with conn:
            conn.settimeout(1.0)
            buf = b''
            with contextlib.suppress(OSError):
                while not buf.endswith(b'\n'):
                    part = conn.recv(4096)
                    if not part:
                        break
                    buf += part
            reply: dict[str, Any]
            try:
                cfg = json.loads(buf or b'{}')
                self.configure(cfg)
                reply = self.stats()
            except (ValueError, TypeError) as exc:
                reply = {'error': str(exc)}
            with contextlib.suppress(OSError):
                conn.sendall(json.dumps(reply).encode() + b'\n')

    def close(self) -> None:
        for s in self.socks:
            s.close()


def control(path: str | os.PathLike[str], **settings: Any) -> dict[str, Any]:
    """Send settings (``delay_ms``, ``loss``, ``cut``) to a running bridge; its statistics.

    With no settings it only asks for the statistics.
    """
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(5.0)
        s.connect(os.fspath(path))
        s.sendall(json.dumps(settings).encode() + b'\n')
        buf = b''
        while not buf.endswith(b'\n'):
            part = s.recv(65536)
            if not part:
                break
            buf += part
    out: dict[str, Any] = json.loads(buf)
    if 'error' in out:
        raise ValueError(out['error'])
    return out


class Netem:
    """The bridge as a process in a namespace (a context manager).

    Parameters
    ----------
    prefix : sequence of str
        Command prefix that enters the relay namespace (``NetnsLink.nsenter('r')``).
    left, right : str
        Interfaces to bridge.
    workdir : Path
        Where the control socket, the statistics and the log go.
    delay_ms, loss, seed
        Initial settings.
    rt_priority : int
        ``SCHED_FIFO`` priority of the bridge (0: normal scheduling).
    """

    def __init__(
        self,
        prefix: Sequence[str],
        left: str,
        right: str,
        workdir: Path,
        *,
        delay_ms: float = 0.0,
        loss: float = 0.0,
        seed: int = 0,
        rt_priority: int = 20,
    ) -> None:
        workdir.mkdir(parents=True, exist_ok=True)
        self.control_path = workdir / 'netem.sock'
        self.stats_path = workdir / 'netem.json'
        self.log_path = workdir / 'netem.log'
        self.cmd = [
            *prefix,
            sys.executable,
            '-m',
            'tools.faults.netem',
            '--left',
            left,
            '--right',
            right,
            '--control',
            str(self.control_path),
            '--stats',
            str(self.stats_path),
            '--delay-ms',
            repr(float(delay_ms)),
            '--loss',
            repr(float(loss)),
            '--seed',
            str(int(seed)),
            '--rt-priority',
            str(int(rt_priority)),
        ]
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self, timeout: float = 20.0) -> None:
        """Start the bridge and wait until it forwards."""
        log = self.log_path.open('ab')
        self.proc = spawn(self.cmd, os.environ, stdout=subprocess.PIPE, stderr=log)
        log.close()
        assert self.proc.stdout is not None
        t_end = time.monotonic() + timeout
        line = b''
        while time.monotonic() < t_end:
            r, _, _ = select.select([self.proc.stdout], [], [], 0.1)
            if r:
                line = self.proc.stdout.readline()
                break
            if self.proc.poll() is not None:
                break
        if line.strip() != b'ready':
            self.stop()
            tail = self.log_path.read_text(errors='replace').strip().splitlines()[-3:]
            msg = f'netem bridge did not start: {" | ".join(tail)}'
            raise RuntimeError(msg)

    def set(self, **settings: Any) -> dict[str, Any]:
        """Change settings at run time; returns the statistics."""
        return control(self.control_path, **settings)

    def stop(self) -> dict[str, Any]:
        """Stop the bridge; returns its final statistics ({} if none)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None
        try:
            out: dict[str, Any] = json.loads(self.stats_path.read_text())
        except (OSError, ValueError):
            out = {}
        return out

    def __enter__(self) -> Netem:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def main(argv: Sequence[str] | None = None) -> int:
    """The bridge process (see the module docstring)."""
    ap = argparse.ArgumentParser(prog='python -m tools.faults.netem')
    ap.add_argument('--left', required=True)
    ap.add_argument('--right', required=True)
    ap.add_argument('--control', type=Path, default=None)
    ap.add_argument('--stats', type=Path, default=None)
    ap.add_argument('--delay-ms', type=float, default=0.0)
    ap.add_argument('--loss', type=float, default=0.0)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--rt-priority', type=int, default=0, help='SCHED_FIFO priority (0: none)')
    a = ap.parse_args(argv)
    if a.rt_priority > 0:  # frames are timed to ~0.1 ms only if the bridge is not preempted
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.rt_priority))
        except OSError as exc:
            print(f'netem: no SCHED_FIFO priority {a.rt_priority}: {exc}', file=sys.stderr)
    try:
        br = Bridge(a.left, a.right, delay_s=a.delay_ms / 1e3, loss=a.loss, seed=a.seed)
    except (OSError, ValueError) as exc:
        print(f'netem: error: {exc}', file=sys.stderr)
        return 2
    ctl = None
    if a.control is not None:
        with contextlib.suppress(FileNotFoundError):
            a.control.unlink()
        ctl = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        ctl.bind(os.fspath(a.control))
        ctl.listen(4)
        ctl.setblocking(False)
    stop = [False]

    def handler(signum: int, frame: FrameType | None) -> None:
        stop[0] = True

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    print('ready', flush=True)
    try:
        br.run(stop, ctl)
    finally:
        if a.stats is not None:
            a.stats.write_text(json.dumps(br.stats(), indent=2) + '\n')
        br.close()
        if ctl is not None:
            ctl.close()
            with contextlib.suppress(FileNotFoundError):
                a.control.unlink()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
