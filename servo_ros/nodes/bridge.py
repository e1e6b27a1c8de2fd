"""Bridge node: the loop's topics, parameters and start service, live in Foxglove.

``ros2 run servo_ros bridge`` (``foxglove:=true`` in the launch file, ``servo-ros run
--foxglove [PORT]``): a `foxglove-sdk <https://pypi.org/project/foxglove-sdk/>`_ WebSocket
server (protocol ``foxglove.sdk.v1``, which Foxglove and Lichtblick accept) that forwards the
loop as it is on the wire.

* **Channels**: one per topic of :data:`~servo_ros.interface.RECORDED_TOPICS` (the
  topics a bag holds), absolute names as in the bag, schema ``ros2msg`` with the text the bag
  layer writes (:func:`~servo_ros.bag.msgdefs.message_definition`), message encoding ``cdr``,
  the raw CDR bytes of the DDS sample (no re-serialisation).  Log time: the message's
  ``header.stamp`` [ns] (the ``Clock`` value for ``clock``; sim time in lockstep); the node
  clock for ``reference/tracking``, which has no header.
* **Cost with no client**: the DDS subscription of a topic exists only while at least one
  client subscribes its channel (set up and torn down in :meth:`Bridge.poll`, on the
  executor's thread).  With no client the bridge is one more participant in the graph,
  reads only ``/diagnostics`` (for the status messages) and, on sim time, the newest
  ``/clock``, and wakes :data:`IDLE_WAIT` apart (20 times per second; a few hundred while
  it forwards: :data:`FORWARD_WAIT`).
* **Flow control (lockstep)**: the bridge never holds the loop; it publishes no progress, so
  the plant's :class:`~servo_ros.ros.stepping.FlowGate` does not wait for it.  "No sample
  dropped for a connected client" holds within two bounds, both parameters of the
  guarantee: the bridge's DDS subscriptions keep the last :data:`BRIDGE_DEPTH` samples
  (forwarding one costs a few microseconds, so the bridge itself keeps up), and the server
  queues up to ``client_backlog`` messages per client.  A client slower than the loop for
  longer than that loses the oldest queued messages (the SDK drops them, the client sees a
  gap in the header stamps, which are on the ``h`` grid); the loop is never slowed down.
  Give a generous ``client_backlog`` to a client that must see every sample of a run.  At
  the end of a run the bridge is stopped after the other nodes
  (:data:`~servo_ros.interface.STOPPED_LAST`), forwards what its subscriptions still hold and
  keeps the server up :data:`FLUSH_LINGER` more, so a client sees the run's last samples.
* **Parameters** capability: ``/<node>.<parameter>`` (as ``foxglove_bridge`` names them,
  e.g. ``/controller.kg``), for the loop's nodes in the bridge's namespace; get and set go to
  each node's own parameter services, so its validation applies.  A refused set answers
  with the old value and a status message with the node's reason
  (:mod:`servo_ros.ros.bridge_params`).  Channels and schemas: :mod:`servo_ros.viewer.channels`,
  shared with the bag server (``servo-ros replay BAG --foxglove``).
* **Services**: ``plant/start`` (``std_srvs/srv/Trigger``, CDR request and response).
* **Status**: a node's ``/diagnostics`` level WARN or ERROR (a Lyapunov alarm of the monitor,
  a watchdog trip of the plant) becomes a Foxglove status message with the node's message,
  removed when the node is OK again.
* **Security**: binds ``foxglove_address`` (127.0.0.1 by default); any other address logs a
  warning that the protocol has no authentication.  ``tls_cert`` and ``tls_key`` (PEM files)
  make the server accept ``wss://`` only.  Client input is never trusted: malformed requests
  are answered with an error status and counted (``count.bad_requests``), a parameter value
  of the wrong type is refused before it reaches a node, and the SDK rejects unknown
  channels and malformed JSON itself.

``/diagnostics``: ready once the server listens and every forwarded topic is matched with its
writers; ``port``, ``clients`` (clients with a subscription), ``subscribed`` topics and
``messages.<topic>`` forwarded.
"""

from __future__ import annotations

import contextlib
import ipaddress
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from foxglove import Channel
from foxglove.websocket import Capability, ServerListener, StatusLevel
from rclpy.parameter_client import AsyncParameterClient
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.subscription import Subscription
from std_srvs.srv import Trigger

from servo_ros.errors import ConfigError
from servo_ros.interface import (
    DIAGNOSTICS,
    PLANT_START,
    RECORDED_TOPICS,
    TopicSpec,
    resolve,
    status_node,
)
from servo_ros.ros.bridge_params import ParameterForwarding
from servo_ros.ros.node import ERROR, OK, WARN, ServoNode, node_main
from servo_ros.ros.qos import DIAG_QOS, deep_reader_qos, message_class
from servo_ros.viewer.channels import HEADER_FIRST, make_channel, stamp_of, trigger_service

__all__ = ['BRIDGE_DEPTH', 'Bridge', 'main', 'stamp_of']

BRIDGE_DEPTH = 10_000
"""History depth of the bridge's DDS subscriptions [messages] (10 s at 1 kHz)."""
FLUSH_LINGER = 0.5
"""Time [s] the server stays up after the drain at the end, so that the SDK sends the clients
what it queued for them (it has no flush call)."""
POLL_PERIOD = 0.02
"""Wall period [s] of the executor-side work while a client subscribes: subscriptions,
parameter and service calls, readiness."""
FORWARD_WAIT = 0.004
"""Wall period [s] of the process's wake-ups while it forwards (a few hundred per second)."""
IDLE_WAIT = 0.05
"""... and with no subscribed client: the bridge then reads only ``/diagnostics`` and, on sim
time, the newest ``/clock`` (a depth-1 reader), so it wakes 20 times per second."""
CALL_TIMEOUT = 3.0
"""Longest wait [s] (wall) for a node's parameter or start service."""
_LEVELS = {WARN: StatusLevel.Warning, ERROR: StatusLevel.Error}


@dataclass(frozen=True)
class _Topic:
    """A forwarded topic: its spec, absolute name and whether its stamp is in the payload."""

    spec: TopicSpec
    name: str
    stamped: bool


class _Job:
    """A call the SDK's thread hands to the executor's thread, and its result."""

    __slots__ = ('done', 'error', 'result', 'start')

    def __init__(self, start: Callable[[], Any]) -> None:
        self.start = start
        self.done = threading.Event()
        self.result: Any = None
        self.error = ''


class Bridge(ParameterForwarding, ServoNode, ServerListener):
    """The bridge node (see the module docstring).

    Parameters
    ----------
    context, cli_args
        As for every servo_ros node (``rclpy.node.Node``).

    Raises
    ------
    ConfigError
        The server cannot start (port in use, bad address, unreadable TLS files), naming the
        parameter.
    """

    def __init__(
        self,
        *,
        context: rclpy.Context | None = None,
        cli_args: list[str] | None = None,
    ) -> None:
        super().__init__('bridge', context=context, cli_args=cli_args)
        v = self.values
        self.batch_wait = IDLE_WAIT  # off the critical path; the deadline sets the pace (poll)
        self._next_sync = 0.0
        self._ns = self.get_namespace()
        self._lock = threading.Lock()
        self._jobs: deque[_Job] = deque()
        self._wanted: dict[str, set[int]] = {}  # topic -> client ids subscribed (SDK thread)
        self._subs: dict[str, Subscription] = {}
        self._param_clients: dict[str, AsyncParameterClient] = {}
        self._start_client = self.create_client(Trigger, PLANT_START)
        self._status_ids: dict[str, int] = {}  # node -> level of its shown status
        self.counts: dict[str, int] = {}
        self.counters['forwarded'] = 0
        self.clients_max = 0
        self._topics: dict[str, _Topic] = {}
        self._channels: dict[str, Channel] = {}
        self._ctx = foxglove.Context()
        for t in RECORDED_TOPICS:
            name = self.resolve_topic_name(t.name)
            self._topics[name] = _Topic(t, name, t.type in HEADER_FIRST)
            self._channels[name] = make_channel(name, t.type, self._ctx)
            self.counts[name] = 0
        self._chan_topic = {ch.id(): n for n, ch in self._channels.items()}
        self._diag_sub = self.create_subscription(
            DiagnosticArray, DIAGNOSTICS, self._on_diagnostics, DIAG_QOS, raw=True
        )
        self.server = self._start_server(v)
        self.port = self.server.port
        self.deadline = time.perf_counter()
        self.get_logger().info(f'Foxglove WebSocket server on port {self.port}')

    # -- setup -----------------------------------------------------------------------------
    def _start_server(self, v: Mapping[str, Any]) -> Any:
        host = str(v['foxglove_address']).strip()
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = host == 'localhost'
        if not loopback:
            self.get_logger().warning(
                f'foxglove_address {host!r} is not a loopback address: the Foxglove WebSocket '
                'protocol has no authentication, anyone who reaches the port can read every '
                'topic and set parameters'
            )
        tls: dict[str, bytes] = {}
        for key in ('tls_cert', 'tls_key'):
            path = str(v[key]).strip()
            if path:
                try:
                    tls[key] = Path(path).expanduser().read_bytes()
                except OSError as exc:
                    msg = f'parameter {key!r} = {path!r}: {exc.strerror or exc}'
                    raise ConfigError(msg) from None
        if len(tls) == 1:
            msg = "parameters 'tls_cert' and 'tls_key' go together: give both or neither"
            raise ConfigError(msg)
        start = trigger_service(self.resolve_topic_name(PLANT_START), self._on_start_call)
        try:
            return foxglove.start_server(
                name=f'servo_ros{self.get_fully_qualified_name()}',
                host=host,
                port=int(v['foxglove_port']),
                capabilities=[Capability.Parameters, Capability.Services],
                server_listener=self,
                supported_encodings=['cdr'],
                services=[start],
                context=self._ctx,
                message_backlog_size=int(v['client_backlog']),
                tls_cert=tls.get('tls_cert'),
                tls_key=tls.get('tls_key'),
            )
        except Exception as exc:  # the SDK raises RuntimeError and friends
            msg = (
                f'parameter foxglove_port = {v["foxglove_port"]} / foxglove_address = '
                f'{host!r}: the Foxglove server did not start ({str(exc).splitlines()[0]})'
            )
            raise ConfigError(msg) from None

    # -- executor side ---------------------------------------------------------------------
    def _forward(self, name: str) -> Callable[[bytes], None]:
        log = self._channels[name].log
        counts, counters = self.counts, self.counters  # counters: what the drain watches
        if self._topics[name].stamped:

            def cb(data: bytes) -> None:
                t = stamp_of(data)
                log(data, log_time=t if t >= 0 else self.get_clock().now().nanoseconds)
                counts[name] += 1
                counters['forwarded'] += 1
        else:

            def cb(data: bytes) -> None:
                log(data, log_time=self.get_clock().now().nanoseconds)
                counts[name] += 1
                counters['forwarded'] += 1

        return cb

    def _sync_subscriptions(self) -> None:
        with self._lock:
            wanted = {t for t, ids in self._wanted.items() if ids}
        for name in list(self._subs):
            if name not in wanted:
                self.destroy_subscription(self._subs.pop(name))
        for name in wanted - set(self._subs):
            t = self._topics[name]
            self._subs[name] = self.create_subscription(
                message_class(t.spec.type),
                name,
                self._forward(name),
                deep_reader_qos(depth=BRIDGE_DEPTH, transient_local=t.spec.transient_local),
                raw=True,
            )
            self.count('subscriptions')

    def _on_diagnostics(self, data: bytes) -> None:
        if self.server is None:
            return
        try:
            arr = deserialize_message(data, DiagnosticArray)
        except Exception:  # not ours to judge: the recorder and check do
            return
        for st in arr.status:
            node = status_node(st.name, self._ns)
            if not node:
                continue
            level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
            shown = self._status_ids.get(node, OK)
            sid = f'servo_ros.{node}'
            if level in _LEVELS and (level != shown or level == ERROR):
                if level != shown:
                    self.count('status_messages')
                self.server.publish_status(f'{node}: {st.message}', _LEVELS[level], id=sid)
                self._status_ids[node] = level
            elif level == OK and shown != OK:
                self.server.remove_status([sid])
                self._status_ids[node] = OK

    def poll(self, now: float) -> None:
        forwarding = bool(self._subs)
        self.deadline = now + (FORWARD_WAIT if forwarding else IDLE_WAIT)
        if forwarding and now < self._next_sync:
            return  # the wake-up only lets the executor take what arrived
        self._next_sync = now + POLL_PERIOD
        self._sync_subscriptions()
        waiting: list[_Job] = []
        while self._jobs:
            job = self._jobs.popleft()
            try:
                fut = job.start()
            except Exception as exc:
                job.error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                job.done.set()
                continue
            if fut is None:  # the service is not discovered yet: try again next poll
                waiting.append(job)
                continue
            fut.add_done_callback(lambda f, j=job: self._finish_job(j, f))
        self._jobs.extend(waiting)
        subs = [(s, n) for n, s in self._subs.items()]
        ready = not self.unheard(subs)
        if ready != self.ready:
            self.ready = ready
            self.publish_diagnostics(now, force=True)
        if self._subs and not forwarding:
            self.deadline = now + FORWARD_WAIT

    @staticmethod
    def _finish_job(job: _Job, fut: Any) -> None:
        try:
            job.result = fut.result()
        except Exception as exc:
            job.error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        job.done.set()

    def _call(self, start: Callable[[], Any], what: str) -> Any:
        """Run ``start`` on the executor; its future's result (called on the SDK's thread).

        ``start`` returns an rclpy future, or None while its service is not discovered yet
        (then it is tried again at the next poll, until :data:`CALL_TIMEOUT`).
        """
        job = _Job(start)
        self._jobs.append(job)
        if not job.done.wait(CALL_TIMEOUT):
            with contextlib.suppress(ValueError):
                self._jobs.remove(job)
            msg = f'{what}: no answer within {CALL_TIMEOUT:g} s'
            raise TimeoutError(msg)
        if job.error:
            msg = f'{what}: {job.error}'
            raise RuntimeError(msg)
        return job.result

    def _params(self, node: str) -> AsyncParameterClient:
        cli = self._param_clients.get(node)
        if cli is None:  # created on the executor's thread (inside a job)
            cli = AsyncParameterClient(self, resolve(node, self._ns))
            self._param_clients[node] = cli
        return cli

    def _when_ready(self, node: str, method: str, *args: Any) -> Any:
        cli = self._params(node)
        return getattr(cli, method)(*args) if cli.services_are_ready() else None

    # -- ServerListener (the SDK's threads) ------------------------------------------------
    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            name = self._chan_topic.get(channel.id)
            if name is not None:
                self._wanted.setdefault(name, set()).add(client.id)
                n = len(set().union(*self._wanted.values()))
                self.clients_max = max(self.clients_max, n)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            name = self._chan_topic.get(channel.id)
            if name is not None:
                self._wanted.get(name, set()).discard(client.id)

    def _bad(self, text: str) -> None:
        self.count('bad_requests')
        if self.server is not None:
            self.server.publish_status(text, StatusLevel.Error)
        self.get_logger().warning(f'client request refused: {text}')

    def _on_start_call(self, request: Any) -> bytes:
        self.count('service_calls')
        if len(request.payload) > 64 or request.encoding != 'cdr':
            self._bad(f'{request.service_name}: not a cdr Trigger request')
            msg = 'not a cdr std_srvs/srv/Trigger request'
            raise ValueError(msg)
        cli = self._start_client
        res = self._call(
            lambda: cli.call_async(Trigger.Request()) if cli.service_is_ready() else None,
            PLANT_START,
        )
        return bytes(serialize_message(res))

    # -- ServoNode interface ---------------------------------------------------------------
    def health(self) -> tuple[int, str, dict[str, object]]:
        with self._lock:
            clients = len(set().union(*self._wanted.values())) if self._wanted else 0
        values: dict[str, object] = {
            'port': self.port,
            'clients': clients,
            'clients_max': self.clients_max,
            'subscribed': ','.join(sorted(self._subs)),
        }
        values.update({f'messages.{t}': n for t, n in sorted(self.counts.items())})
        return OK, f'serving port {self.port} to {clients} client(s)', values

    def summary(self) -> dict[str, object]:
        return {
            'port': self.port,
            'clients_max': self.clients_max,
            'messages': dict(self.counts),
        }

    def finish(self) -> None:
        server = getattr(self, 'server', None)
        if server is not None:
            if self.counters.get('forwarded', 0) > 0:
                time.sleep(FLUSH_LINGER)  # the SDK has no flush: let it send what is queued
            server.stop()
            self.server = None

    def destroy_node(self) -> None:
        self.finish()
        for job in list(getattr(self, '_jobs', ())):
            job.error = 'the bridge is stopping'
            job.done.set()
        super().destroy_node()  # type: ignore[no-untyped-call]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the bridge as a process until SIGINT/SIGTERM; returns the exit status (2: bad
    parameters, e.g. the port is taken)."""
    return node_main(lambda: Bridge(), 'bridge', sys.argv if argv is None else argv)


if __name__ == '__main__':
    raise SystemExit(main())
