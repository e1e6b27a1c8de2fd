"""The Foxglove bridge's cost to the loop: lockstep steps/s without it, with it, with a client.

Lockstep runs of the same length in one harness run, monitor on and no bag (the recorder's
flow control would mix its cost into the figure), the three variants interleaved
(``none, idle, client`` repeated :data:`REPEATS` times, ``steps / REPEATS`` samples each) so
that a machine load that drifts during the harness run (``load_avg_1min`` is recorded
before each run) weighs on every variant alike; a variant's figure is the mean over its runs:

* ``none``: no bridge;
* ``idle``: the bridge (``servo-ros run --foxglove 0``), no client connected: it reads only
  ``/diagnostics``;
* ``client``: the bridge and one client subscribed to every channel it advertises,
  connected and subscribed before the plant starts.  The client is a plain WebSocket reader
  (the ``websockets`` package, ``foxglove.sdk.v1``) that counts what it receives; it stands
  for a Foxglove app showing every topic.

Per run: ``steps_per_s`` (the plant's), CPU microseconds per step of each process (the
bridge's own is the least load-dependent figure of its cost), and for the client runs the
messages the bridge forwarded and the client received (the SDK drops the oldest queued
messages of a client slower than the loop: ``client_backlog``; the loop does not wait for
it).
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from servo_ros.errors import ConfigError, TransportError

__all__ = ['bridge_cost']

SUBPROTOCOL = 'foxglove.sdk.v1'
REPEATS = 2
"""Runs of each variant (interleaved)."""
VARIANTS = ('none', 'idle', 'client')
CONNECT_TIMEOUT = 60.0
"""Longest wait [s] (wall) for the bridge's port, the advertisement and the subscriptions."""


class _Reader:
    """One WebSocket client that subscribes to every channel and counts the data messages."""

    def __init__(self, port: int) -> None:
        try:
            from websockets.sync.client import connect
        except ImportError:
            msg = 'the websockets package is not installed (pip install websockets)'
            raise ConfigError(msg) from None
        self.ws = connect(
            f'ws://127.0.0.1:{port}',
            subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
            max_size=None,
            open_timeout=CONNECT_TIMEOUT,
        )
        self.messages = 0
        self.bytes = 0
        self.channels: list[str] = []
        t_end = time.monotonic() + CONNECT_TIMEOUT
        while not self.channels:
            if time.monotonic() > t_end:
                msg = f'the bridge advertised no channel within {CONNECT_TIMEOUT:g} s'
                raise TransportError(msg)
            m = self.ws.recv(timeout=CONNECT_TIMEOUT)
            if isinstance(m, str) and json.loads(m).get('op') == 'advertise':
                chans = json.loads(m)['channels']
                self.channels = [c['topic'] for c in chans]
                subs = [{'id': i, 'channelId': c['id']} for i, c in enumerate(chans)]
                self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        try:
            for m in self.ws:
                if isinstance(m, bytes) and m[:1] == b'\x01':
                    self.messages += 1
                    self.bytes += len(m)
        except Exception:  # the bridge stops at the end of the run
            return

    def close(self) -> None:
        self.ws.close()
        self.thread.join(CONNECT_TIMEOUT)


def _bridge_port(lr: Any) -> int:
    t_end = time.monotonic() + CONNECT_TIMEOUT
    while True:
        st = lr.status.get('bridge')
        if st is not None and 'port' in st.values:
            return int(st.values['port'])
        if time.monotonic() > t_end:
            msg = f'the bridge reported no port within {CONNECT_TIMEOUT:g} s'
            raise TransportError(msg)
        lr.spin(0.05)


def _subscribed(lr: Any, n_topics: int) -> None:
    """Wait until the bridge holds a DDS subscription for each subscribed topic, ready."""
    t_end = time.monotonic() + CONNECT_TIMEOUT
    while True:
        st = lr.status.get('bridge')
        if st is not None and st.values.get('ready') == 'true':
            subs = [s for s in str(st.values.get('subscribed', '')).split(',') if s]
            if len(subs) >= n_topics:
                return
        if time.monotonic() > t_end:
            msg = f'the bridge did not subscribe the client topics within {CONNECT_TIMEOUT:g} s'
            raise TransportError(msg)
        lr.spin(0.05)


def _one(steps: int, variant: str, run_dir: Path) -> dict[str, Any]:
    from servo_ros.core.config import load_scenario
    from tools.bench.loop_bench import SCENARIO, _per_step, _run

    h = load_scenario(SCENARIO).loop.sample_period
    reader: list[_Reader] = []

    def attach(lr: Any) -> None:
        r = _Reader(_bridge_port(lr))
        reader.append(r)
        _subscribed(lr, len(r.channels))

    load = os.getloadavg()[0]
    out, lr, _, total = _run(
        duration=steps * h,
        realtime=False,
        composed=False,
        bag=None,
        run_dir=run_dir,
        foxglove=None if variant == 'none' else 0,
        before_start=attach if variant == 'client' else None,
    )
    res: dict[str, Any] = {
        'variant': variant,
        'load_avg_1min': load,
        'processes': sorted(lr.procs),
        'steps': out['steps'],
        'steps_per_s': out['steps_per_s'],
        'cpu_us_per_step': _per_step(out['cpu_s'], out['steps']),
        'total_s': total,
        'matches_simulate': out.get('matches_simulate'),
    }
    if variant != 'none':
        bridge = lr.summaries().get('bridge', {})
        res['bridge_forwarded'] = int(bridge.get('counters', {}).get('forwarded', 0))
    if reader:
        reader[0].close()
        res['client_channels'] = len(reader[0].channels)
        res['client_messages'] = reader[0].messages
        res['client_bytes'] = reader[0].bytes
    return res


def bridge_cost(*, steps: int, scratch: Path, repeats: int = REPEATS) -> dict[str, Any]:
    """The interleaved lockstep runs (see the module docstring) and the ratios to ``none``.

    Parameters
    ----------
    steps : int
        Samples per variant, split over its ``repeats`` runs.
    scratch : Path
        Directory for the runs' logs (kept by the caller or removed).
    repeats : int
        Runs of each variant.
    """
    if steps < 1 or repeats < 1:
        msg = f'parameters steps = {steps}, repeats = {repeats}: both must be >= 1'
        raise ConfigError(msg)
    n = max(1, steps // repeats)
    runs: list[dict[str, Any]] = []
    for k in range(repeats):
        for v in VARIANTS:
            runs.append(_one(n, v, scratch / f'bridge_{v}_{k}'))

    def mean(v: str, get: Callable[[dict[str, Any]], Any]) -> float | None:
        xs = [get(r) for r in runs if r['variant'] == v]
        xs = [float(x) for x in xs if isinstance(x, int | float)]
        return sum(xs) / len(xs) if xs else None

    rate = {v: mean(v, lambda r: r['steps_per_s']) for v in VARIANTS}
    cpu = {v: mean(v, lambda r: r['cpu_us_per_step'].get('bridge')) for v in VARIANTS[1:]}
    base = rate['none']

    def ratio(v: str) -> float | None:
        x = rate[v]
        return x / base if x and base else None

    client = [r for r in runs if r['variant'] == 'client']
    return {
        'runs': runs,
        'steps_per_run': n,
        'steps_per_s': rate,
        'bridge_cpu_us_per_step': cpu,
        'idle_over_none': ratio('idle'),
        'client_over_none': ratio('client'),
        'client_messages': sum(r.get('client_messages', 0) for r in client),
        'bridge_forwarded': sum(r.get('bridge_forwarded', 0) for r in client),
        'matches_simulate': all(r.get('matches_simulate') is True for r in runs),
    }
