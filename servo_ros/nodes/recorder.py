"""Recorder node: every loop topic, as raw CDR, into a rosbag2 (MCAP) bag directory.

``python -m servo_ros.nodes.recorder --ros-args -p bag_path:=DIR [-p overwrite:=true]
[-p chunk_size:=B] [-p chunk_interval:=S] [-p use_sim_time:=true]``, or :class:`Recorder`
on a composed executor.

* Subscriptions: :data:`RECORDED_TOPICS` (plus, with ``SERVO_ROS_RECORD_DISCOVER=1``, every
  other visible topic but ``/rosout``, ``/parameter_events``, hidden ones and
  :data:`PROGRESS`), ``raw=True``, reliable, keep last :data:`RECORD_DEPTH`; reliability and
  durability adapted to the publishers' offers (as ``ros2 bag record`` does).
* ``log_time``: receive time on the node clock (sim time: :mod:`~servo_ros.ros.clockwatch`),
  never below the last one (``log_time_held``: log-time order is recording order);
  ``publish_time``: ``source_timestamp`` (publisher wall clock, rosbag2's ``send_timestamp``).
  Offered QoS (``get_publishers_info_by_topic``) is read when a topic enters the bag.
* Crash bound: chunks close at ``chunk_size`` [B] or ``chunk_interval`` [s], checked every
  :data:`TICK_PERIOD` (wall); a SIGKILL loses at most ``chunk_interval + TICK_PERIOD``.
  SIGINT / SIGTERM: stop, drain the queues (waiting, at most :data:`UNSETTLED_IDLE` of quiet,
  while the per-sample topics are not complete: :meth:`Recorder.settled`), finalise the bag.
* Off the critical path: messages are taken in batches (:data:`BATCH_WAIT`), so the process
  wakes a few hundred times per second instead of once per message.  Ready (``/diagnostics``)
  once every subscription is matched with every writer the run has (``SERVO_ROS_NODES``, see
  ``topics.WRITERS``): what a volatile writer sends before the match is lost.
* In the composed container (lockstep) the per-sample topics of its own nodes come from its
  in-process bus (:mod:`servo_ros.ros.bus`, the same CDR bytes), not from DDS too.
* ``/diagnostics``: counts and the bag path; OK, ERROR after a write failure (after which
  nothing more is written); ``sequence_gaps.<topic>``: published, never received
  (:mod:`~servo_ros.ros.sequences`); the last status before the close goes into the bag.
* Flow control: :data:`PROGRESS` (``std_msgs/msg/UInt64``, reliable, transient local,
  depth 1) is the publication sequence number of the newest recorded
  ``/turntable/joint_states`` sample (= samples the plant had published when it sent it; the
  recorded count without sequence numbers), sent every :data:`PROGRESS_EVERY` samples, every
  :data:`PROGRESS_PERIOD` [s] when changed, and at the close.  A lockstep plant that has
  published ``k`` samples holds the next while ``k - progress > W`` (W = 100 measured
  lossless with the keep-last-1000 step QoS), for a bounded time.

Notes
-----
rclpy 7.1.6: the SingleThreadedExecutor calls a message-info callback as ``cb(msg, info)``,
the EventsExecutor as ``cb((msg, info))``; :class:`_Tap` takes both.  ``info`` holds
``source_timestamp``, ``received_timestamp`` [ns, wall], ``publication_sequence_number`` and
``reception_sequence_number`` (None with Fast DDS).
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import rclpy
import yaml
from rclpy.serialization import serialize_message
from rclpy.subscription import Subscription
from std_msgs.msg import UInt64

from servo_ros import __version__
from servo_ros.bag import BagWriter, QosProfile
from servo_ros.core.config import load_files
from servo_ros.core.schema import LOOP, PARAMETERS
from servo_ros.errors import ConfigError, ServoError
from servo_ros.interface import (
    CLOCK,
    COMMAND,
    CONTROLLER_STATE,
    DIAGNOSTICS,
    JOINT_STATES,
    LYAPUNOV,
    RECORDED_TOPICS,
    RECORDER_PROGRESS,
    TopicSpec,
)
from servo_ros.ros.bus import LocalBus
from servo_ros.ros.node import ERROR, OK, ServoNode
from servo_ros.ros.process import param_files, start_node
from servo_ros.ros.qos import (
    LATCHED_QOS,
    WRITERS,
    compatible,
    expected,
    message_class,
    request_qos,
)
from servo_ros.ros.sequences import SequenceGaps
from servo_ros.ros.spinning import (
    drain,
    freeze_heap,
    limit_teardown,
    make_executor,
    pin_cpus,
    spin_nodes,
)

__all__ = [
    'ENV_DISCOVER',
    'PROGRESS',
    'PROGRESS_EVERY',
    'RECORD_DEPTH',
    'Recorder',
    'main',
]


PROGRESS = RECORDER_PROGRESS
PROGRESS_EVERY = 50
"""Progress goes out every this many recorded ``/turntable/joint_states`` samples."""
PROGRESS_PERIOD = 0.05
"""...and, when it changed, at least this often [s] (wall)."""
RECORD_DEPTH = 10_000
"""History depth of the recording subscriptions [messages]."""
TICK_PERIOD = 0.2
"""Wall period of ``BagWriter.tick()`` [s] (closes chunks older than ``chunk_interval``)."""
GRAPH_PERIOD = 0.5
"""Wall period of the QoS compatibility check and of topic discovery [s]."""
DRAIN_LIMIT = 10.0
"""Longest time spent handling queued messages after a stop request [s]."""
BATCH_WAIT = 0.004
"""Messages are taken in batches at most this old [s] (wall): the recorder is off the
critical path and wakes a few hundred times per second instead of once per message."""
UNSETTLED_IDLE = 1.0
"""After a stop request: how long [s] to wait for more while the per-sample topics are not
complete yet (see :meth:`Recorder.settled`); 0.1 s once they are."""
ENV_DISCOVER = 'SERVO_ROS_RECORD_DISCOVER'
EXCLUDED = frozenset({'/rosout', '/parameter_events'})
"""Never recorded (with the recorder's own progress topic, resolved in its namespace)."""


class _Tap:
    """Subscription callback for one topic (both executors' calling conventions)."""

    __slots__ = ('record', 'topic')

    def __init__(self, record: Any, topic: str) -> None:
        self.record = record
        self.topic = topic

    def __call__(self, *args: Any) -> None:
        if len(args) == 1:  # EventsExecutor: one (msg, info) tuple
            args = args[0] if isinstance(args[0], tuple) else (args[0], None)
        self.record(self.topic, args[0], args[1])


class Recorder(ServoNode):
    """The recorder node (see the module docstring).

    Parameters
    ----------
    context, cli_args
        As for every servo_ros node (``rclpy.node.Node``).
    discover
        Also record every other visible topic; None reads ``SERVO_ROS_RECORD_DISCOVER``.

    Raises
    ------
    ConfigError
        ``bag_path`` is empty.
    BagError
        The bag exists and ``overwrite`` is false, the path escapes its parent directory
        (``..``, a symbolic link), or the directory cannot be created.
    """

    def __init__(
        self,
        *,
        context: rclpy.Context | None = None,
        cli_args: list[str] | None = None,
        discover: bool | None = None,
        bus: LocalBus | None = None,
    ) -> None:
        super().__init__('recorder', context=context, cli_args=cli_args, bus=bus)
        v = self.values
        self._files = param_files(sys.argv if cli_args is None else cli_args)
        self.discover = os.environ.get(ENV_DISCOVER, '') == '1' if discover is None else discover
        try:
            self.writer = self._open(v)
        except ServoError:
            self.destroy_node()
            raise
        self.bag_dir = self.writer.path
        self.lockstep = v['mode'] == 'lockstep'
        self._now_h = self.get_clock().handle  # the node clock: sim time with use_sim_time
        self._sim_ns = 0  # ... its time while it follows /clock (0 before the first one)
        self.batch_wait = BATCH_WAIT
        self._specs: dict[str, TopicSpec] = {}
        self._subs: dict[str, Subscription] = {}
        self._added: set[str] = set()
        self._skipped: set[str] = set()
        self.counts: dict[str, int] = {}
        self._seq = SequenceGaps()
        self.sequence_gaps = self._seq.gaps
        self._log_max = 0
        self.counters['recorded'] = 0  # also what spinning.drain() watches
        self.flushed = 0
        self._chunks = self.writer.chunks_closed
        self.error = ''
        self.progress = 0
        self._progress_sent = -1
        self._progress_msg = UInt64()
        self._progress_pub = self.create_publisher(UInt64, PROGRESS, LATCHED_QOS)
        # the loop's topic names resolved in the node's namespace (and remapped): the bag
        # holds absolute names, as rosbag2 records them
        self._abs = {t.name: self.resolve_topic_name(t.name) for t in RECORDED_TOPICS}
        self._excluded = EXCLUDED | {self.resolve_topic_name(PROGRESS)}
        self._rel = {v: k for k, v in self._abs.items()}
        self._js = self._abs[JOINT_STATES]
        self._tapped: set[str] = set()  # topics the container's bus delivers
        topics = [replace(t, name=self._abs[t.name]) for t in RECORDED_TOPICS]
        if bus is not None:
            self._tapped = {self._abs[t.name] for t in RECORDED_TOPICS if bus.carries(t.name)}
            self._specs.update({t.name: t for t in topics if t.name in self._tapped})
            bus.tap(self._record_local)
        for t in topics:
            if t.name not in self._tapped:
                self._subscribe(t)
        now = time.perf_counter()
        self._t_tick = now + TICK_PERIOD
        self._t_progress = now + PROGRESS_PERIOD
        self._t_graph = now if self.discover else now + GRAPH_PERIOD
        self.deadline = now
        self.ready = True
        self.get_logger().info(f'recording to {self.bag_dir}')

    @property
    def total(self) -> int:
        """Messages written to the bag so far."""
        return self.counters['recorded']

    # -- setup -----------------------------------------------------------------------------
    def _open(self, v: dict[str, Any]) -> BagWriter:
        raw = str(v['bag_path'])
        if not raw.strip():
            msg = "parameter 'bag_path' = '' is empty: give the bag directory to write"
            raise ConfigError(msg)
        path = Path(raw).expanduser()
        custom = {
            'servo_ros.version': __version__,
            'servo_ros.scenario': str(v['scenario']),
            'servo_ros.mode': str(v['mode']),
            'servo_ros.sample_period': repr(float(v['sample_period'])),
            'servo_ros.use_sim_time': str(bool(self.get_parameter('use_sim_time').value)).lower(),
            'servo_ros.namespace': self.get_namespace(),
        }
        loop = _loop_values(self._files, self.get_namespace())
        if loop:
            custom['servo_ros.loop'] = loop
        return BagWriter(
            path.parent,
            path.name,
            overwrite=bool(v['overwrite']),
            chunk_size=int(v['chunk_size']),
            chunk_interval_s=float(v['chunk_interval']),
            custom_data=custom,
        )

    def _subscribe(self, t: TopicSpec) -> None:
        offers = [i.qos_profile for i in self.get_publishers_info_by_topic(t.name)]
        cls = message_class(t.type)
        sub = self.create_subscription(
            cls,
            t.name,
            _Tap(self._record, t.name),
            request_qos(t.transient_local, offers, depth=RECORD_DEPTH),
            raw=True,
        )
        # rclpy picks the calling convention from the signature; _Tap takes both.
        sub._callback_type = Subscription.CallbackType.WithMessageInfo
        self._specs[t.name] = t
        self._subs[t.name] = sub
        self.get_logger().debug(f'subscribed to {t.name} ({t.type}, {len(offers)} offer(s))')

    def _check_graph(self) -> None:
        """Re-subscribe where an offer is incompatible; subscribe to new topics."""
        for name, sub in list(self._subs.items()):
            if name in self._skipped:
                self.destroy_subscription(self._subs.pop(name))
                continue
            offers = [i.qos_profile for i in self.get_publishers_info_by_topic(name)]
            if offers and not compatible(sub.qos_profile, offers):
                self.destroy_subscription(sub)
                self.count('resubscriptions')
                self._subscribe(self._specs[name])
        if not self.discover:
            return
        for name, types in self.get_topic_names_and_types():
            if name in self._subs or name in self._skipped or name in self._tapped:
                continue
            if name in self._excluded:
                continue
            if len(types) == 1 and not any(p.startswith('_') for p in name.split('/')):
                try:
                    self._subscribe(TopicSpec(name, types[0]))
                except ConfigError as exc:
                    self._skip(name, exc)

    def _skip(self, topic: str, exc: Exception) -> None:
        """Stop recording ``topic`` (its type cannot be recorded), keep the rest going."""
        self._skipped.add(topic)  # its subscription goes at the next graph check
        self.count('topics_skipped')
        self.get_logger().warning(f'not recording {topic}: {exc}')

    def _add_topic(self, topic: str) -> None:
        offers = [
            QosProfile.from_rclpy(i.qos_profile) for i in self.get_publishers_info_by_topic(topic)
        ]
        self.writer.add_topic(topic, self._specs[topic].type, qos=offers)
        self._added.add(topic)
        self.counts[topic] = 0

    def _add_tapped(self) -> None:
        """Put the topics the container's bus delivers into the bag before the run.

        Once a topic's writers are in the graph (their offered QoS goes into the bag): every
        topic added rewrites ``metadata.yaml`` (~10 ms of YAML), which would otherwise
        happen during the run's first steps.  A topic whose writers are not there yet still
        enters the bag with its first message.
        """
        local = set(self.bus.nodes) if self.bus is not None else set()
        for t in RECORDED_TOPICS:
            name = self._abs[t.name]
            if name not in self._tapped or name in self._added or name in self._skipped:
                continue
            if self.count_publishers(name) < max(1, self._expected_writers(name, local)):
                continue
            try:
                self._add_topic(name)
            except ConfigError as exc:
                self._skip(name, exc)
            except ServoError as exc:
                self._fail(exc)
                return

    # -- per message -----------------------------------------------------------------------
    def on_clock(self, t_ns: int) -> None:
        self._sim_ns = t_ns  # what the node clock was just set to

    def _record_local(self, topic: str, data: bytes, publish_time: int) -> None:
        """A message from the container's bus (see :mod:`servo_ros.ros.bus`)."""
        name = self._abs.get(topic, topic)
        if name in self._tapped:
            ts = self._time_sources
            if ts and ts[0].ros_time_is_active:  # the node clock reads the last /clock taken
                self._write(name, data, publish_time, None, self._sim_ns)
            else:
                self._write(name, data, publish_time, None)

    def _record(self, topic: str, data: bytes, info: dict[str, Any] | None) -> None:
        """A message from a DDS subscription (``info``: its message info, if any)."""
        if info:
            self._write(
                topic, data, info.get('source_timestamp'), info.get('publication_sequence_number')
            )
        else:
            self._write(topic, data, None, None)

    def _write(
        self, topic: str, data: bytes, pub: int | None, seq: int | None, now: int = -1
    ) -> None:
        """Record one message; ``now``: the node clock's time [ns] if known (-1: read it)."""
        if self.error or self.writer.closed:
            self.count('not_recorded')
            return
        log = now if now >= 0 else self._now_h.get_now().nanoseconds
        if log < self._log_max:
            log = self._log_max
            self.count('log_time_held')
        else:
            self._log_max = log
        if topic not in self._added:
            if topic in self._skipped:
                return
            try:
                self._add_topic(topic)
            except ConfigError as exc:  # no definition of the type: lose the topic only
                self._skip(topic, exc)
                return
            except ServoError as exc:
                self._fail(exc)
                return
        try:
            self.writer.write(topic, data, log, pub if pub else log)
        except ServoError as exc:
            self._fail(exc)
            return
        counters, counts = self.counters, self.counts
        counters['recorded'] += 1
        n = counts[topic] + 1
        counts[topic] = n
        chunks = self.writer.chunks_closed
        if chunks != self._chunks:  # this message filled the chunk, which went to the file
            self._chunks = chunks
            self.flushed = counters['recorded']
        if seq:
            self._seq.see(topic, seq, self.count_publishers)
        if topic == self._js:
            self.progress = seq if seq else n
            if n % PROGRESS_EVERY == 0:
                self._send_progress()

    def _expected_writers(self, topic: str, names: set[str]) -> int:
        rel = self._rel.get(topic, topic)
        if rel == CLOCK and not self.lockstep:
            return 0  # the plant publishes /clock in lockstep only
        return expected(WRITERS, rel, names)

    def settled(self) -> bool:
        """Whether the per-sample topics are complete relative to each other.

        Every ``/controller/state`` has its ``/turntable/command`` and, while a monitor
        publishes, its ``/monitor/lyapunov``; in lockstep every table state has its
        ``/controller/state``.  At the end of a run the readers off the critical path may
        still be publishing their last samples: the drain waits for them.
        """

        def n(topic: str) -> int:
            return self.counts.get(self._abs[topic], 0)

        st = n(CONTROLLER_STATE)
        if n(COMMAND) < st:
            return False
        if n(LYAPUNOV) < st and self.count_publishers(LYAPUNOV) > 0:
            return False
        return not self.lockstep or st >= n(JOINT_STATES)

    def _send_progress(self) -> None:
        self._progress_msg.data = self.progress
        self._progress_pub.publish(self._progress_msg)
        self._progress_sent = self.progress

    def _fail(self, exc: Exception) -> None:
        self.error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        self.count('write_errors')
        self.get_logger().error(f'recording stopped: {self.error}')
        self.publish_diagnostics(time.perf_counter(), force=True)

    # -- ServoNode interface ---------------------------------------------------------------
    def poll(self, now: float) -> None:
        if not self.counts.get(self._js):  # before the run: matched with every writer?
            if self._tapped - self._added - self._skipped:
                self._add_tapped()
            names = self.loop_nodes()
            ready = all(
                sub.get_publisher_count()
                >= max(self.count_publishers(t), self._expected_writers(t, names))
                for t, sub in self._subs.items()
            )
            if ready != self.ready:
                self.ready = ready
                self.publish_diagnostics(now, force=True)
        if now >= self._t_tick:
            self._t_tick = now + TICK_PERIOD
            if not self.error:
                try:
                    if self.writer.tick():
                        self._chunks = self.writer.chunks_closed
                        self.flushed = self.total
                except ServoError as exc:
                    self._fail(exc)
        if now >= self._t_progress:
            self._t_progress = now + PROGRESS_PERIOD
            if self.progress != self._progress_sent:
                self._send_progress()
        if now >= self._t_graph:
            self._t_graph = now + GRAPH_PERIOD
            self._check_graph()
        self.deadline = min(self._t_tick, self._t_progress, self._t_graph)

    def health(self) -> tuple[int, str, dict[str, object]]:
        values: dict[str, object] = {
            'bag': str(self.bag_dir),
            'pid': os.getpid(),
            'messages_flushed': self.flushed,
            'chunks_closed': self._chunks,
            'progress': self.progress,
            'closed': self.writer.closed,
        }
        values.update({f'messages.{t}': n for t, n in sorted(self.counts.items())})
        values.update({f'sequence_gaps.{t}': n for t, n in sorted(self.sequence_gaps.items())})
        if self.error:
            return ERROR, f'recording stopped: {self.error}', values
        verb = 'recorded' if self.writer.closed else 'recording'
        return OK, f'{verb} {self.total} messages on {len(self.counts)} topics', values

    def summary(self) -> dict[str, object]:
        return {
            'bag': str(self.bag_dir),
            'message_count': self.total,
            'messages': dict(self.counts),
            'sequence_gaps': dict(self.sequence_gaps),
            'closed': self.writer.closed,
            'error': self.error,
        }

    def finish(self) -> None:
        """Finalise the bag (idempotent): last chunk, summary, footer, ``metadata.yaml``."""
        if self.writer.closed:
            return
        ok = self.context.ok() and not self.error
        arr = self.publish_diagnostics(time.perf_counter(), force=True) if ok else None
        if arr is not None:  # the final counts, in the bag itself (for check)
            self._write(self._abs[DIAGNOSTICS], serialize_message(arr), time.time_ns(), None)
        try:
            self.writer.close()
        except ServoError as exc:
            self._fail(exc)
            return
        self.flushed = self.total
        self._chunks = self.writer.chunks_closed
        if self.progress != self._progress_sent:
            self._send_progress()

    def destroy_node(self) -> None:
        writer: BagWriter | None = getattr(self, 'writer', None)
        if writer is not None and not writer.closed:
            self.finish()
        super().destroy_node()  # type: ignore[no-untyped-call]


# -- process ------------------------------------------------------------------------------
def _loop_values(files: Sequence[str], namespace: str = '/') -> str:
    """The loop parameters of the given parameter files as YAML ('' if none given).

    Stored in the bag's custom data so that ``servo-ros check`` judges a recording against
    the loop that produced it.
    """
    if not files:
        return ''
    values = load_files(files, namespace=namespace)['controller']
    loop = {p.name: values[p.name] for p in PARAMETERS if p.nodes == LOOP}
    text: str = yaml.safe_dump(
        {k: list(v) if isinstance(v, tuple) else v for k, v in loop.items()}, sort_keys=True
    )
    return text


def main(argv: Sequence[str] | None = None) -> int:
    """Run the recorder as a process until SIGINT/SIGTERM; returns the exit status.

    0: the bag was finalised; 1: a write failed (the bag holds what came before);
    2: bad parameters or the bag path was refused (one line on stderr).
    """
    name = 'servo_ros recorder'
    started = start_node(Recorder, name, sys.argv if argv is None else argv)
    if started is None:
        return 2
    node, stop = started
    try:
        pin_cpus()  # (sim time: the node follows /clock through its clock watch)
        executor = make_executor()
        executor.add_node(node)
        freeze_heap()
        try:
            spin_nodes([node], executor, stop)
            drain(
                executor,
                [node],
                limit=DRAIN_LIMIT,
                settled=node.settled,
                idle_unsettled=UNSETTLED_IDLE,
            )
        finally:  # also after a second signal (SystemExit) during the drain
            node.finish()
            node.publish_diagnostics(time.perf_counter(), force=True)
            node.write_summary()
            limit_teardown()
            executor.shutdown(timeout_sec=0.5)
            node.destroy_node()
            why = signal.Signals(stop.signum).name if stop.signum else 'stopped'
            end = f'error: {node.error}' if node.error else f'{why}: bag {node.bag_dir} closed'
            print(f'{name}: {end} ({node.total} messages)', file=sys.stderr)
        return 1 if node.error else 0
    finally:
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == '__main__':
    raise SystemExit(main())
