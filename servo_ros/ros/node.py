"""Shared ROS 2 plumbing of the servo_ros nodes: the node base :class:`ServoNode`.

Parameters declared from :mod:`servo_ros.core.schema` (descriptors, atomic validation of set
requests), the ``/diagnostics`` helper, integer-nanosecond stamps, the run summary files
and :func:`node_main`.  The launcher's environment variables and sim time:
docs/internals.md (Node plumbing).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import (
    ParameterUninitializedException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rclpy.subscription import Subscription
from rosgraph_msgs.msg import Clock

from servo_ros.core.config import coerce, node_values, read_sections
from servo_ros.core.schema import ParamSpec, Value, spec, specs_for
from servo_ros.errors import ConfigError
from servo_ros.interface import CLOCK, DIAGNOSTICS, status_name
from servo_ros.ros import clockwatch as cw
from servo_ros.ros.bus import LocalBus, raw_time_source
from servo_ros.ros.process import param_files, start_node
from servo_ros.ros.qos import CLOCK_QOS, DIAG_QOS, READERS, WRITERS, expected
from servo_ros.ros.spinning import (
    drain,
    flush_publishers,
    freeze_heap,
    limit_teardown,
    make_executor,
    pin_cpus,
    process_usage,
    realtime_priority,
    spin_nodes,
)

__all__ = [
    'ENV_NODES',
    'ENV_RUN_DIR',
    'ENV_START',
    'ERROR',
    'OK',
    'WARN',
    'ServoNode',
    'key_values',
    'level_name',
    'node_main',
    'run_dir',
]

# -- environment ----------------------------------------------------------------------------
ENV_RUN_DIR = 'SERVO_ROS_RUN_DIR'
ENV_START = 'SERVO_ROS_START'
ENV_NODES = 'SERVO_ROS_NODES'

OK, WARN, ERROR = 0, 1, 2
_LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', 3: 'STALE'}
DIAG_PERIOD = 0.5
"""Wall period of the periodic ``/diagnostics`` report [s] (2 Hz; level changes go out at
once, but not faster than :data:`DIAG_MIN_PERIOD`)."""
DIAG_MIN_PERIOD = 0.1


def level_name(level: int) -> str:
    """``'OK'``, ``'WARN'``, ``'ERROR'`` or ``'STALE'``."""
    return _LEVEL_NAMES.get(level, str(level))


def key_values(values: Mapping[str, object]) -> list[KeyValue]:
    """Diagnostic key/values; floats with 12 significant digits, bools as true/false."""
    out = []
    for k, v in values.items():
        if isinstance(v, bool):
            s = 'true' if v else 'false'
        elif isinstance(v, float):
            s = f'{v:.12g}'
        else:
            s = str(v)
        out.append(KeyValue(key=str(k), value=s))
    return out


def run_dir() -> Path | None:
    """The summary directory given by the launcher (``SERVO_ROS_RUN_DIR``), if any."""
    d = os.environ.get(ENV_RUN_DIR, '')
    return Path(d) if d else None


def _jsonable(v: object) -> object:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if hasattr(v, 'item'):  # numpy scalar
        return _jsonable(v.item())
    return v


def write_json(path: Path, data: Mapping[str, object]) -> None:
    """Write ``data`` as JSON atomically (temporary file, then rename)."""
    tmp = path.with_suffix(path.suffix + '.tmp')
    tmp.write_text(json.dumps(_jsonable(dict(data)), indent=2, allow_nan=False) + '\n')
    tmp.replace(path)


# -- parameters from the schema -------------------------------------------------------------
def _descriptor(p: ParamSpec) -> ParameterDescriptor:
    text = f'{p.doc} {p.unit}'.strip()
    if p.choices:
        text += f' (one of: {", ".join(p.choices)})'
    d = ParameterDescriptor(description=text, read_only=not p.runtime)
    if isinstance(p.default, bool):
        return d
    if isinstance(p.default, int) and p.lo is not None and p.hi is not None:
        d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi), step=1)]
    elif isinstance(p.default, float) and p.lo is not None and p.hi is not None:
        d.floating_point_range = [
            FloatingPointRange(from_value=float(p.lo), to_value=float(p.hi), step=0.0)
        ]
    if p.choices:
        d.additional_constraints = 'one of: ' + ', '.join(p.choices)
    return d


def _value(p: ParamSpec, raw: Any) -> Value:
    if isinstance(p.default, tuple):
        return tuple(float(x) for x in raw)
    return coerce(p, raw)


class ServoNode(Node):
    """Base of the servo_ros nodes: schema parameters, diagnostics, counters, summary.

    Subclasses override :meth:`check` (validate a candidate parameter set, raise
    ConfigError), :meth:`apply` (parameters accepted), :meth:`poll` (timed work, called
    when ``perf_counter() >= self.deadline``), :meth:`health` and :meth:`summary`.

    Parameters
    ----------
    kind : str
        Schema node name (``'plant'``, ...); also the ROS node name.
    context, cli_args
        Passed to ``rclpy.node.Node`` (the container gives each node its own arguments).
    """

    def __init__(
        self,
        kind: str,
        *,
        context: rclpy.Context | None = None,
        cli_args: list[str] | None = None,
        bus: LocalBus | None = None,
    ) -> None:
        super().__init__(kind, context=context, cli_args=cli_args)
        self.kind = kind
        # this node's own sections of the parameter files, strictly (an unknown key, a key of
        # another node, a value out of range: one line naming it); wildcard sections and
        # other nodes' are left to rcl, which applies only what the node declares
        files = [*param_files(sys.argv), *param_files(cli_args or [])]
        try:
            node_values(read_sections(files), kind, fqn=self.get_fully_qualified_name())
        except ConfigError:
            self.destroy_node()
            raise
        self.bus = bus
        self.values: dict[str, Value] = {}
        for p in specs_for(kind):
            desc = _descriptor(p)
            if isinstance(p.default, tuple):
                self.declare_parameter(p.name, Parameter.Type.DOUBLE_ARRAY, desc)
                try:
                    raw: Any = self.get_parameter(p.name).value
                except ParameterUninitializedException:
                    raw = p.default
            else:
                raw = self.declare_parameter(p.name, p.default, desc).value
            self.values[p.name] = _value(p, raw)
        self.counters: dict[str, int] = {}
        self.deadline = math.inf
        self.batch_wait = 0.0
        """Off the critical path: let what arrives wait up to this long [s] (wall) and
        handle it together (see :func:`spin_nodes`); 0: handle every message at once."""
        self.done = False
        self.stopping = False
        """Set when the process was asked to stop (SIGINT/SIGTERM) before the run's end: the
        node only drains what is queued (the plant steps no further)."""
        self.ready = False
        self._candidate: dict[str, Value] | None = None
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAG_QOS)
        self._diag_next = 0.0
        self._diag_last = -math.inf
        self._diag_level: int | None = None
        self._diag_ready: bool | None = None
        self.worst_level = OK
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        self.clock_watch = cw.ClockWatch(self.count, end_ns=cw.run_end_ns(self.values))
        """Validates the ``/clock`` values this node follows (see :meth:`watch_clock`)."""
        self._time_sources: list[Any] = []
        self._clock_watched = False
        self.watch_clock()

    # -- subclass interface --------------------------------------------------------------
    def check(self, values: Mapping[str, Value]) -> None:
        """Validate a complete candidate parameter set (raise ConfigError to refuse)."""

    def apply(self, changed: Sequence[str]) -> None:
        """Parameters ``changed`` were accepted; ``self.values`` holds the new set."""

    def poll(self, now: float) -> None:
        """Timed work; called when ``now >= self.deadline`` (perf_counter seconds)."""
        self.deadline = math.inf

    def health(self) -> tuple[int, str, dict[str, object]]:
        """Level, message and key values for ``/diagnostics``."""
        return OK, 'ok', {}

    def summary(self) -> dict[str, object]:
        """JSON summary written at shutdown."""
        return {}

    def finish(self) -> None:
        """Last work before the summary is written (e.g. data files)."""

    def on_clock(self, t_ns: int) -> None:
        """An accepted ``/clock`` value [ns] (after the node's clocks were set to it)."""

    # -- /clock ----------------------------------------------------------------------------
    def watch_clock(self, *, always: bool = False) -> bool:
        """Follow ``/clock`` through :attr:`clock_watch`; whether a subscription is set up.

        A ``use_sim_time`` node: rclpy's ``TimeSource`` subscription is replaced by a raw one
        that sets the node's clocks to accepted values only and then calls :meth:`on_clock`
        (where the container's bus carries ``/clock``: one reader for all its nodes,
        :meth:`~servo_ros.ros.bus.LocalBus.follow_clock`).  ``always``: subscribe also
        without sim time (a node that reads ``/clock`` itself).  Idempotent.

        See :func:`~servo_ros.ros.clockwatch.take_time_source` for what rclpy keeps.
        """
        self._time_sources += cw.take_time_source(self)
        if self._clock_watched or not (always or self._time_sources):
            return self._clock_watched
        self._clock_watched = True
        if self.bus is not None and self.bus.carries(CLOCK):
            self.bus.follow_clock(self.clock_watch, self._time_sources, self.on_clock)
        else:
            self.sample_subscription(Clock, CLOCK, self._on_clock_data, CLOCK_QOS)
        return True

    def _on_clock_data(self, data: bytes) -> None:
        t = self.clock_watch.feed(data)
        if t >= 0:
            if self._time_sources:
                cw.set_clocks(self._time_sources, t)
            self.on_clock(t)

    # -- helpers -------------------------------------------------------------------------
    def count(self, key: str, n: int = 1) -> None:
        """Increment counter ``key``."""
        self.counters[key] = self.counters.get(key, 0) + n

    def count_of(self, key: str) -> int:
        """Current value of counter ``key`` (0 if never counted)."""
        return self.counters.get(key, 0)

    def sample_publisher(
        self, msg_type: Any, topic: str, qos: QoSProfile
    ) -> tuple[Publisher, Callable[[bytes], None]]:
        """A per-sample publisher and the call that sends one CDR payload with it.

        In the composed container (:class:`~servo_ros.ros.bus.LocalBus`) the call also
        hands the payload to the container's readers of the topic.
        """
        pub = self.create_publisher(msg_type, topic, qos)
        # straight to the C++ publisher (Publisher.publish only dispatches on the type)
        dds = getattr(pub.handle, 'publish_raw', pub.publish)
        bus = self.bus
        if bus is None or not bus.carries(topic):
            return pub, dds
        local = bus.publish

        def send(data: bytes) -> None:
            dds(data)
            local(topic, data)

        return pub, send

    def sample_subscription(
        self, msg_type: Any, topic: str, callback: Callable[[bytes], None], qos: QoSProfile
    ) -> Subscription | None:
        """A raw (CDR bytes) per-sample subscription; None where the container's bus
        delivers the topic instead."""
        if self.bus is not None and self.bus.carries(topic):
            self.bus.subscribe(topic, callback)
            return None
        return self.create_subscription(msg_type, topic, callback, qos, raw=True)

    def local_readers(self, topic: str) -> int:
        """Readers of ``topic`` in this container that the bus serves (0 without a bus)."""
        return 0 if self.bus is None else self.bus.local_readers(topic)

    def loop_nodes(self) -> set[str]:
        """The loop's nodes: ``SERVO_ROS_NODES`` (set by the launcher), else the graph's.

        Participant discovery can be one-sided for a while (a busy process misses another's
        announcements): only the launcher knows for sure which nodes take part.
        """
        raw = os.environ.get(ENV_NODES, '')
        if raw:
            return {n for n in raw.split(',') if n}
        return set(self.get_node_names())

    def unmatched(self, publishers: Iterable[tuple[Any, str]]) -> str:
        """``''`` if every publisher is matched with every subscription of its topic, else
        the first that is not (``'<topic>: <got> of <want> subscriptions matched'``).

        Every subscription means: as many as the graph shows, and at least one for each
        loop node (:meth:`loop_nodes`) that reads the topic
        (:data:`~servo_ros.ros.qos.READERS`).  A volatile topic loses what is
        published before a reader is matched: the nodes report ready only once their
        per-sample publishers pass this check.
        """
        names = self.loop_nodes()
        for pub, topic in publishers:
            if self.bus is not None and self.bus.carries(topic):
                outside = names - self.bus.nodes  # the container's readers use the bus
            else:
                outside = names
            want = max(self.count_subscribers(topic), expected(READERS, topic, outside))
            got = pub.get_subscription_count()
            if got < want:
                return f'{topic}: {got} of {want} subscriptions matched'
        return ''

    def unheard(self, subscriptions: Iterable[tuple[Subscription | None, str]]) -> str:
        """``''`` if every subscription is matched with every writer of its topic, else the
        first that is not (``'<topic>: <got> of <want> publishers matched'``).

        The mirror of :meth:`unmatched` for a node's inputs: discovery can be one-sided, and a
        writer that already sees this reader sends what this reader cannot receive yet.
        Writers: as many as the graph shows, and one for each loop node that writes the topic
        (:data:`~servo_ros.ros.qos.WRITERS`).  None (the container's bus) is skipped.
        """
        names = self.loop_nodes()
        for sub, topic in subscriptions:
            if sub is None:
                continue
            want = max(self.count_publishers(topic), expected(WRITERS, topic, names))
            got = sub.get_publisher_count()
            if got < want:
                return f'{topic}: {got} of {want} publishers matched'
        return ''

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        cand = dict(self.values)
        for prm in params:
            try:
                p = spec(prm.name)
            except KeyError:
                continue  # use_sim_time and other ROS parameters
            if self.kind not in p.nodes:
                continue
            try:
                cand[p.name] = _value(p, prm.value)
            except (ConfigError, TypeError, ValueError) as exc:
                self.count('parameter_requests_refused')
                return SetParametersResult(successful=False, reason=str(exc))
        try:
            self.check(cand)
        except ConfigError as exc:
            self.count('parameter_requests_refused')
            return SetParametersResult(successful=False, reason=str(exc))
        self._candidate = cand
        return SetParametersResult(successful=True, reason='')

    def _post_set(self, params: list[Parameter]) -> None:
        if self._candidate is None:
            return
        changed = [k for k, v in self._candidate.items() if self.values.get(k) != v]
        self.values = self._candidate
        self._candidate = None
        if changed:
            self.count('parameter_changes')
            self.apply(changed)

    def publish_diagnostics(self, now: float, *, force: bool = False) -> DiagnosticArray | None:
        """Publish the node's health (periodic, on level change, or forced); what went out."""
        level, message, values = self.health()
        if self._clock_watched:
            level, message = self.clock_watch.merge(level, message, now)
        self.worst_level = max(self.worst_level, level)
        changed = level != self._diag_level or self.ready != self._diag_ready
        early = now < self._diag_next
        if not force and early and (not changed or now - self._diag_last < DIAG_MIN_PERIOD):
            return None
        vals: dict[str, object] = {'ready': self.ready, **values}
        vals.update({f'count.{k}': v for k, v in sorted(self.counters.items())})
        st = DiagnosticStatus(
            level=bytes([level]),
            name=status_name(self.get_fully_qualified_name()),
            message=message,
            hardware_id='turntable',
            values=key_values(vals),
        )
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st, *self.extra_status()]
        self._diag_pub.publish(arr)
        self._diag_level = level
        self._diag_ready = self.ready
        self._diag_last = now
        self._diag_next = now + DIAG_PERIOD
        return arr

    def extra_status(self) -> list[DiagnosticStatus]:
        """Further statuses to publish with the node's own (default none)."""
        return []

    def write_summary(self) -> None:
        """Write ``<run dir>/<node>.json`` if the launcher gave a run directory."""
        d = run_dir()
        if d is None:
            return
        level, message, _ = self.health()
        if self._clock_watched:
            level, message = self.clock_watch.merge(level, message, time.perf_counter())
        data: dict[str, object] = {
            'node': self.kind,
            'level': level_name(level),
            'worst_level': level_name(max(self.worst_level, level)),
            'message': message,
            'counters': dict(self.counters),
            'process': process_usage(),
        }
        data.update(self.summary())
        write_json(d / f'{self.kind}.json', data)


def node_main(
    factory: Callable[[], ServoNode], name: str, argv: Sequence[str] | None = None
) -> int:
    """Run one node as a process: validate, spin, drain, report; returns the exit status.

    Bad parameter files (unknown key, wrong type, out of range) and parameters the node
    refuses give a one-line error on stderr and exit status 2.
    """
    started = start_node(factory, f'servo_ros {name}', sys.argv if argv is None else argv)
    if started is None:
        return 2
    node, stop = started
    try:
        raw_time_source(node)
        pin_cpus()
        realtime_priority([node])
        executor = make_executor()
        executor.add_node(node)
        freeze_heap()
        try:
            spin_nodes([node], executor, stop)
            if not node.done:
                node.stopping = True
                drain(executor, [node])
            node.finish()
            flush_publishers([node])
            node.publish_diagnostics(time.perf_counter(), force=True)
            node.write_summary()
        finally:
            limit_teardown()
            executor.shutdown(timeout_sec=0.5)
            node.destroy_node()
        return 0
    finally:
        if rclpy.ok():
            rclpy.shutdown()
