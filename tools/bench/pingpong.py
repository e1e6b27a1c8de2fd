"""The transport limit: a bare rclpy ping-pong, one stamped JointState each way.

``ping`` publishes a state-like ``sensor_msgs/JointState`` (one joint, position, velocity
and effort, stamped like the plant's samples) on :data:`PING`; ``pong`` answers every one
with a command-like message (one effort, same stamp) on :data:`PONG`, exactly the traffic
of one lockstep step of the loop without any of its work.  Both sides use the loop's QoS
(:data:`servo_ros.ros.node.STEP_QOS`) and the loop's executor
(:func:`servo_ros.ros.node.make_executor`, driven by ``spin_once`` like
:func:`servo_ros.ros.node.spin_nodes`); as in the plant, the next ping is published from
inside the callback that received the pong.

``python -m tools.bench.pingpong --role ping|pong|both|listen --count N [--warmup W]``:
``ping`` and ``both`` (ping and pong on one executor in one process) print one JSON line with
the figures; ``pong`` runs until SIGINT/SIGTERM and prints its peak RSS.  ``listen`` is a
passive reader of both topics (like the loop's monitor and recorder): with ``listeners`` the
ping-pong measures what every further matched reader costs the two sides.  The harness calls
:func:`run_pingpong`, which gives the run its own ROS domain and localhost discovery.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import rclpy
from numpy.typing import NDArray
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from servo_ros.cdr import JointStateWire, decode_joint_state
from servo_ros.errors import ConfigError, TransportError
from servo_ros.ros.qos import STEP_QOS, set_stamp, stamp_ns
from servo_ros.ros.spawn import spawn, stop_groups
from servo_ros.ros.spinning import (
    ENV_CPUS,
    ENV_EXECUTOR,
    MAX_WAIT,
    StopFlag,
    make_executor,
    pin_cpus,
)
from tools.bench.system import Domain, proc_status_kb, ros_env

__all__ = ['PING', 'PONG', 'latency_figures', 'main', 'run_pingpong']

PING = '/bench/ping'
PONG = '/bench/pong'
STAMP_STEP_NS = 1_000_000
"""Stamp increment per ping [ns] (the loop's 1 ms sample)."""
RESEND_AFTER = 0.5
"""During the warm-up a ping without answer for this long [s] is sent again (discovery)."""
MATCH_TIMEOUT = 30.0
"""Longest wait for the two sides to match [s]."""


def latency_figures(lat_ns: NDArray[np.int64]) -> dict[str, float]:
    """p50, p99, max, mean and min of round-trip latencies given in [ns], returned in [us]."""
    if lat_ns.size == 0:
        nan = math.nan
        return {'p50': nan, 'p99': nan, 'max': nan, 'mean': nan, 'min': nan}
    us = lat_ns.astype(np.float64) / 1e3
    p50, p99 = np.percentile(us, [50.0, 99.0])
    return {
        'p50': float(p50),
        'p99': float(p99),
        'max': float(np.max(us)),
        'mean': float(np.mean(us)),
        'min': float(np.min(us)),
    }


# -- the two sides (run in the child processes) ---------------------------------------------
class _Pong:
    """Answers every ping with a command-like message carrying the ping's stamp.

    ``raw``: messages as CDR bytes, built and parsed as the loop's nodes do
    (:class:`~servo_ros.cdr.JointStateWire`, ``decode_joint_state``); else typed.
    """

    def __init__(self, node: Any, *, raw: bool = False) -> None:
        self.answered = 0
        self._cmd = JointState(name=['table'])
        self._cmd.header.frame_id = 'turntable'
        self._wire = JointStateWire(['table'], 0, 0, 1).encode
        self.pub = node.create_publisher(JointState, PONG, STEP_QOS)
        cb = self._on_raw if raw else self._on_ping
        self.sub = node.create_subscription(JointState, PING, cb, STEP_QOS, raw=raw)

    def _on_ping(self, msg: Any) -> None:
        c = self._cmd
        set_stamp(c.header.stamp, stamp_ns(msg.header.stamp))
        c.effort = [-float(msg.position[0])]
        self.pub.publish(c)
        self.answered += 1

    def _on_raw(self, data: bytes) -> None:
        stamp, _, pos, _, _ = decode_joint_state(data, names=False)
        self.pub.publish(self._wire(stamp, (), (), (-pos[0],)))
        self.answered += 1


class _Listen:
    """Passive reader of both topics (counts what it receives)."""

    def __init__(self, node: Any) -> None:
        self.received = 0
        self.subs = [
            node.create_subscription(JointState, t, self._on_msg, STEP_QOS) for t in (PING, PONG)
        ]

    def _on_msg(self, msg: Any) -> None:
        self.received += 1


class _Ping:
    """Sends ``warmup + count`` pings, each after the previous pong; times the last ``count``."""

    def __init__(
        self, node: Any, *, count: int, warmup: int, listeners: int = 0, raw: bool = False
    ) -> None:
        self.node = node
        self.raw = raw
        self._wire = JointStateWire(['table'], 1, 1, 1).encode
        self.count, self.warmup, self.listeners = count, warmup, listeners
        self.k = -warmup  # index of the ping in flight; negative during the warm-up
        self.lat = np.zeros(count, dtype=np.int64)
        self.strays = 0
        self.resent = 0
        self.done = False
        self.t_send = 0
        self.publish_ns = 0
        self.t_start = self.t_end = 0
        self._msg = JointState(name=['table'])
        self._msg.header.frame_id = 'turntable'
        self.pub = node.create_publisher(JointState, PING, STEP_QOS)
        cb = self._on_raw if raw else self._on_pong
        self.sub = node.create_subscription(JointState, PONG, cb, STEP_QOS, raw=raw)

    @property
    def expected(self) -> int:
        """Stamp of the ping in flight [ns]."""
        return (self.k + self.warmup) * STAMP_STEP_NS

    def matched(self) -> bool:
        """Both directions are matched (and every listener's readers are discovered)."""
        n = 1 + self.listeners
        return bool(
            self.pub.get_subscription_count() >= n
            and self.sub.get_publisher_count() >= 1
            and self.node.count_subscribers(PONG) >= n
        )

    def send(self) -> None:
        """Publish the ping in flight (state-like: position, velocity, effort)."""
        if self.raw:
            self.t_send = time.perf_counter_ns()
            self.pub.publish(self._wire(self.expected, (float(self.k),), (0.0,), (0.0,)))
        else:
            m = self._msg
            set_stamp(m.header.stamp, self.expected)
            m.position = [float(self.k)]
            m.velocity = [0.0]
            m.effort = [0.0]
            self.t_send = time.perf_counter_ns()
            self.pub.publish(m)
        if self.k >= 0:
            self.publish_ns += time.perf_counter_ns() - self.t_send

    def _on_raw(self, data: bytes) -> None:
        self._pong(decode_joint_state(data, names=False)[0])

    def _on_pong(self, msg: Any) -> None:
        self._pong(stamp_ns(msg.header.stamp))

    def _pong(self, stamp: int) -> None:
        now = time.perf_counter_ns()
        if stamp != self.expected or self.done:
            self.strays += 1  # a duplicate answer to a warm-up ping sent twice
            return
        if self.k >= 0:
            self.lat[self.k] = now - self.t_send
        self.k += 1
        if self.k == 0:
            self.t_start = now
        if self.k >= self.count:
            self.t_end = now
            self.done = True
            return
        self.send()

    def figures(self) -> dict[str, object]:
        """The measured figures (after :attr:`done`)."""
        wall = (self.t_end - self.t_start) / 1e9
        return {
            'count': self.count,
            'warmup': self.warmup,
            'wall_s': wall,
            'roundtrips_per_s': self.count / wall if wall > 0 else math.nan,
            'latency_us': latency_figures(self.lat),
            'publish_call_us_mean': self.publish_ns / self.count / 1e3,
            'strays': self.strays,
            'warmup_resends': self.resent,
        }


def _child(role: str, count: int, warmup: int, timeout: float, listeners: int, raw: bool) -> int:
    stop = StopFlag()
    stop.install()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    try:
        executor = make_executor()
        ping: _Ping | None = None
        pong: _Pong | None = None
        listen: _Listen | None = None
        if role == 'listen':
            nodes.append(rclpy.create_node('bench_listen'))
            listen = _Listen(nodes[-1])
        if role in ('pong', 'both'):
            nodes.append(rclpy.create_node('bench_pong'))
            pong = _Pong(nodes[-1], raw=raw)
        if role in ('ping', 'both'):
            nodes.append(rclpy.create_node('bench_ping'))
            ping = _Ping(nodes[-1], count=count, warmup=warmup, listeners=listeners, raw=raw)
        for n in nodes:
            executor.add_node(n)
        pin_cpus()  # SERVO_ROS_CPUS, as the loop's nodes do
        spin_once = executor.spin_once
        if ping is None:
            while not stop.is_set:
                spin_once(timeout_sec=MAX_WAIT)
            out: dict[str, object] = {
                'answered': pong.answered if pong else 0,
                'received': listen.received if listen else 0,
            }
        else:
            t_end = time.monotonic() + MATCH_TIMEOUT
            while not ping.matched():
                if stop.is_set or time.monotonic() > t_end:
                    print('pingpong: the two sides did not match', file=sys.stderr)
                    return 1
                spin_once(timeout_sec=MAX_WAIT)
            ping.send()
            last_k, last_t = ping.k, time.monotonic()
            while not ping.done and not stop.is_set:
                spin_once(timeout_sec=MAX_WAIT)
                now = time.monotonic()
                if ping.k != last_k:
                    last_k, last_t = ping.k, now
                elif ping.k < 0 and now - last_t > RESEND_AFTER:
                    ping.resent += 1
                    ping.send()
                    last_t = now
                elif now - last_t > timeout:
                    print(
                        f'pingpong: no answer for {timeout:g} s at ping {ping.k}', file=sys.stderr
                    )
                    return 1
            if not ping.done:
                return 1
            out = ping.figures()
        out['role'] = role
        out['executor'] = type(executor).__name__
        out['peak_rss_mb'] = proc_status_kb(os.getpid()).get('VmHWM', 0) / 1024.0
        print(json.dumps(out), flush=True)
        executor.shutdown(timeout_sec=0.5)
        return 0
    finally:
        for n in nodes:
            n.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of a ping-pong process; returns the exit status."""
    ap = argparse.ArgumentParser(prog='python -m tools.bench.pingpong')
    ap.add_argument('--role', choices=('ping', 'pong', 'both', 'listen'), required=True)
    ap.add_argument('--count', type=int, default=10_000, help='timed round trips')
    ap.add_argument('--warmup', type=int, default=200, help='untimed round trips first')
    ap.add_argument('--timeout', type=float, default=10.0, help='longest wait for a pong [s]')
    ap.add_argument('--listeners', type=int, default=0, help='passive readers to wait for')
    ap.add_argument('--raw', action='store_true', help='CDR bytes, as the loop nodes send')
    a = ap.parse_args(argv)
    return _child(a.role, a.count, a.warmup, a.timeout, a.listeners, a.raw)


# -- the orchestrator (harness side) --------------------------------------------------------
def _json_line(text: bytes) -> dict[str, Any]:
    for line in reversed(text.decode(errors='replace').splitlines()):
        line = line.strip()
        if line.startswith('{'):
            out: dict[str, Any] = json.loads(line)
            return out
    return {}


def _tail(text: bytes, n: int = 3) -> str:
    return ' | '.join(text.decode(errors='replace').strip().splitlines()[-n:])


def run_pingpong(
    *,
    count: int,
    warmup: int = 200,
    inprocess: bool = False,
    executor: str | None = None,
    listeners: int = 0,
    raw: bool = True,
    cpus: tuple[int, ...] | None = None,
    timeout: float = 120.0,
) -> dict[str, Any]:
    """Run one ping-pong and return its figures.

    Parameters
    ----------
    count : int
        Timed round trips.
    warmup : int
        Untimed round trips before them (discovery, caches, allocator).
    inprocess : bool
        Ping and pong as two nodes on one executor in one process (else two processes).
    executor : str, optional
        ``SERVO_ROS_EXECUTOR`` for the children (``events`` or ``single``; default: the
        loop's default).
    listeners : int
        Passive reader processes of both topics (the loop's monitor and recorder read the
        state and command topics too).
    raw : bool
        Messages built and parsed as CDR bytes, as the loop's nodes do (else typed rclpy
        messages, converted and serialized by rclpy).
    cpus : tuple of int, optional
        Pin both ends to these CPUs (``SERVO_ROS_CPUS``; the loop's layout puts plant and
        controller on one CPU); listeners are not pinned.
    timeout : float
        Longest wall time of the whole run [s].

    Returns
    -------
    dict
        ``roundtrips_per_s``, ``latency_us`` {p50, p99, max, mean, min} [us], ``wall_s`` [s],
        ``peak_rss_mb`` per process [MB], ``domain_id``, ``executor``, ``mode``,
        ``listeners``.
    """
    if count < 1 or warmup < 1 or listeners < 0:
        msg = (
            f'pingpong count = {count}, warmup = {warmup}, listeners = {listeners}: '
            'count and warmup must be >= 1, listeners >= 0'
        )
        raise ConfigError(msg)
    mod = [sys.executable, '-m', 'tools.bench.pingpong', *(['--raw'] if raw else [])]
    size = ['--count', str(count), '--warmup', str(warmup), '--listeners', str(listeners)]
    with Domain.allocate() as dom:
        env = ros_env(dom.domain_id, {ENV_EXECUTOR: executor} if executor else None)
        extra = [spawn([*mod, '--role', 'listen'], env) for _ in range(listeners)]
        if cpus:
            env = {**env, ENV_CPUS: ','.join(str(c) for c in cpus)}
        pong = None if inprocess else spawn([*mod, '--role', 'pong'], env)
        try:
            ping = spawn([*mod, '--role', 'both' if inprocess else 'ping', *size], env)
            try:
                out_b, err_b = ping.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                stop_groups([ping])
                msg = f'pingpong did not finish within {timeout:g} s'
                raise TransportError(msg) from None
            if ping.returncode != 0:
                msg = f'pingpong ping exited with status {ping.returncode}: {_tail(err_b)}'
                raise TransportError(msg)
            res = _json_line(out_b)
        finally:
            pong_out: dict[str, Any] = {}
            if pong is not None:
                stop_groups([pong])
                pong_out = _json_line(pong.stdout.read() if pong.stdout else b'')
            heard = []
            for p in extra:
                stop_groups([p])
                heard.append(_json_line(p.stdout.read() if p.stdout else b'').get('received'))
    res['mode'] = 'inprocess' if inprocess else 'multiprocess'
    res['messages'] = 'raw CDR' if raw else 'typed'
    res['cpus'] = list(cpus) if cpus else 'not pinned'
    res['domain_id'] = dom.domain_id
    rss = {'ping_pong' if inprocess else 'ping': res.pop('peak_rss_mb', math.nan)}
    if pong is not None:
        rss['pong'] = pong_out.get('peak_rss_mb', math.nan)
        res['pong_answered'] = pong_out.get('answered')
    res['peak_rss_mb'] = rss
    res['listeners'] = listeners
    if listeners:
        res['listener_received'] = heard
    res.pop('role', None)
    return res


if __name__ == '__main__':
    raise SystemExit(main())
