"""Player node: republish a bag's topics raw, with their recorded timing and QoS, and a /clock.

``python -m servo_ros.nodes.player --ros-args -p bag_path:=DIR [-p rate:=R] [-p topics:=/a,/b]
[-p loop:=true] [-p start_offset:=S] [-p duration:=S] [-p wait_subscribers:=N]
[-p wait_timeout:=S] [-p flow_window:=W]``; ``servo-ros replay`` runs :class:`Player` in-process.

* **Raw**: the stored CDR bytes go out unchanged (``Publisher.publish(bytes)``, which rclpy
  7.1.6 hands to ``publish_raw``), so a subscriber receives exactly the recorded payload.
* **Timing**: file (recording) order.  Message i is due at ``t0 + (key_i - key_0) / rate``
  (wall), ``key_i`` the running maximum of the log times in file order: a topic's order is
  never changed and the schedule never runs backwards.  The schedule is absolute (a late
  message does not delay the next ones); messages with equal keys go out back to back.
* **/clock**: the recorded ``/clock`` is never republished (two clocks would fight); the
  player publishes ``Clock = key_i`` before the first message of every new key, so sim-time
  readers (a recorder with ``use_sim_time``) see the recorded log times again.
* **QoS**, per topic as ``ros2 bag play`` decides it: when every recorded offer agrees on
  reliability, durability, deadline and liveliness, those; otherwise (mixed, none) the
  topic's profile in :mod:`servo_ros.ros.qos` (rosbag2's keep-last-10 reliable volatile
  for a foreign topic).  History/depth: the recorded ones if the middleware reported them
  (Fast DDS reports ``unknown``/0), else servo_ros.ros.qos's (1000 for the step topics: a burst of
  equal keys must not overrun a reader's history).
* **Window**: ``start_offset`` skips the messages logged in the first S seconds of the bag
  (transient-local ones too); ``duration`` stops S bag seconds after that (0: to the end).
* **Loop**: passes repeat until SIGINT/SIGTERM; pass p adds ``p (span + step)`` to ``/clock``
  (``step``: smallest positive key increment, 1 ms if none) so the clock stays monotonic;
  payloads and their header stamps repeat unchanged.
* **Flow control**: while a recorder's ``/recorder/progress`` (sequence number of the newest
  joint state it recorded) or, in open loop, the captured live commands are more than
  ``flow_window`` joint states behind, the next joint state waits (as the lockstep plant
  does), at most :data:`FLOW_TIMEOUT` (then that reader is no longer waited for).  The wait
  shifts the rest of the schedule.
* The player publishes nothing else (no ``/diagnostics`` of its own: it republishes the
  recorded ones, and a replay must equal its recording).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt64

from servo_ros.bag import BagReader
from servo_ros.bag.replay import ReplayOptions, ReplayResult, summary_line
from servo_ros.errors import (
    ConfigError,
    ServoError,
    TransportError,
)
from servo_ros.interface import (
    CLOCK,
    COMMAND,
    CONTROLLER_STATE,
    DIAGNOSTICS,
    JOINT_STATES,
    LYAPUNOV,
    RECORDER_PROGRESS,
    REFERENCE,
    TRACKING,
    resolve,
    status_node,
)
from servo_ros.ros.node import run_dir, write_json
from servo_ros.ros.process import one_line, start_node
from servo_ros.ros.qos import (
    CAPTURE_QOS,
    DIAG_QOS,
    LATCHED_QOS,
    describe_qos,
    message_class,
    replay_qos,
    set_stamp,
)
from servo_ros.ros.spinning import StopFlag, limit_teardown, make_executor

__all__ = [
    'CAPTURE_TOPICS',
    'FLOW_TIMEOUT',
    'OPEN_LOOP_TOPICS',
    'Player',
    'main',
]

NODE_NAME = 'servo_ros_player'
PROGRESS = RECORDER_PROGRESS
# The loop's topics as a bag of a loop in the root namespace names them (absolute); the
# player republishes a bag under the names it holds.
_CLOCK, _COMMAND, _JOINT_STATES = (resolve(t) for t in (CLOCK, COMMAND, JOINT_STATES))
_REFERENCE, _CONTROLLER_STATE = resolve(REFERENCE), resolve(CONTROLLER_STATE)
_LYAPUNOV, _TRACKING = resolve(LYAPUNOV), resolve(TRACKING)
OPEN_LOOP_TOPICS = (_JOINT_STATES, _REFERENCE)
"""The plant-side inputs of the controller, replayed in open loop (plus the player's /clock)."""
CAPTURE_TOPICS = (_COMMAND, _CONTROLLER_STATE, _LYAPUNOV)
"""What a live controller and monitor answer with (captured raw in open loop)."""
FLOW_TIMEOUT = 10.0
"""Longest flow-control wait [s] (wall): a dead reader cannot hang a replay.  Generous: a
live controller starved by a loaded machine stalls for seconds, and a reader given up on
is not waited for again (it then loses what overflows its queue)."""
SETTLE = 0.3
"""Wall time [s] left to discovery once the publishers matched (the readers' side)."""
LIVE_SETTLE = 1.0
"""The same with live nodes, whose own endpoints (controller -> monitor) must match too."""


class Player(Node):
    """The player node (see the module docstring).

    Parameters
    ----------
    opts : ReplayOptions, optional
        What to replay; None reads the ROS parameters (``bag_path``, ``rate``, ...).
    context, cli_args
        Passed to ``rclpy.node.Node``.

    Raises
    ------
    BagError, BagFormatError
        The bag is missing, truncated or foreign.
    ConfigError
        Bad options, or a topic that is not in the bag.
    """

    def __init__(
        self,
        opts: ReplayOptions | None = None,
        *,
        context: rclpy.Context | None = None,
        cli_args: list[str] | None = None,
    ) -> None:
        super().__init__(NODE_NAME, context=context, cli_args=cli_args)
        self._ex: Any = None
        self.opts = opts if opts is not None else self._options_from_parameters()
        self._reader = BagReader(self.opts.bag)
        try:
            self._setup()
        except BaseException:
            self._reader.close()
            raise
        self._ex = make_executor(context)
        self._ex.add_node(self)

    def _options_from_parameters(self) -> ReplayOptions:
        """ReplayOptions from the ROS parameters (``bag_path``; ``topics`` comma-separated)."""
        names: tuple[str, ...] = ('rate', 'loop', 'start_offset', 'duration')
        names += ('wait_subscribers', 'wait_timeout', 'flow_window', 'ack_timeout')
        defaults: dict[str, Any] = {f.name: f.default for f in dataclasses.fields(ReplayOptions)}
        loose = ParameterDescriptor(dynamic_typing=True)  # rate:=2 is as good as rate:=2.0
        kw = {
            k: type(defaults[k])(self.declare_parameter(k, defaults[k], loose).value)
            for k in names
        }
        bag = str(self.declare_parameter('bag_path', '').value)
        topics = str(self.declare_parameter('topics', '').value).split(',')
        if not bag.strip():
            msg = "parameter 'bag_path' = '' is empty: give the bag directory to replay"
            raise ConfigError(msg)
        return ReplayOptions(
            bag=Path(bag).expanduser(), topics=tuple(t.strip() for t in topics if t.strip()), **kw
        )

    def _setup(self) -> None:
        o, ch = self.opts, self._reader.channels
        unknown = sorted(set(o.topics) - set(ch) - {_CLOCK})
        if unknown:
            msg = f'parameter topics: bag {o.bag} has no topic {", ".join(unknown)}'
            raise ConfigError(msg)
        self.skipped: dict[str, str] = {}
        if _CLOCK in ch:
            self.skipped[_CLOCK] = 'recorded clock: replaced by the player clock'
        self.qos: dict[str, str] = {}
        self._pubs: dict[str, Any] = {}
        for t in [t for t in (o.topics or sorted(ch)) if t != _CLOCK]:
            try:
                cls = message_class(ch[t].type)
            except ConfigError as exc:
                self.skipped[t] = str(exc)
                continue
            qos, src = replay_qos(t, ch[t].offered_qos_profiles)
            self._pubs[t] = self.create_publisher(cls, t, qos)
            self.qos[t] = f'{describe_qos(qos)} ({src})'
        qos, src = replay_qos(_CLOCK, ch[_CLOCK].offered_qos_profiles if _CLOCK in ch else ())
        self._clock_pub = self.create_publisher(Clock, _CLOCK, qos)
        self.qos[_CLOCK] = f'{describe_qos(qos)} ({src}; player clock)'
        self.selected = {t: ch[t].message_count for t in self._pubs}
        """Republished topics and their message counts in the bag (one pass, no window)."""
        self._clock_msg = Clock()
        self.captured: dict[str, list[bytes]] = {t: [] for t in o.capture}
        self._capture_subs = [
            self.create_subscription(
                message_class(ch[t].type) if t in ch else JointState,
                t,
                self.captured[t].append,
                CAPTURE_QOS,
                raw=True,
            )
            for t in o.capture
        ]
        self._progress: int | None = None
        self._gate_commands = _COMMAND in self.captured
        self.create_subscription(UInt64, PROGRESS, self._on_progress, LATCHED_QOS)
        self.node_ready: dict[str, bool] = {}
        if o.wait_nodes:
            self.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diag, DIAG_QOS)
        _, t0, _ = self._reader.time_range()
        self.bag_start_ns = t0 if t0 is not None else 0

    # -- callbacks -------------------------------------------------------------------------
    def _on_progress(self, msg: UInt64) -> None:
        self._progress = int(msg.data)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            name = status_node(st.name, self.get_namespace())
            if name in self.opts.wait_nodes:
                ready = any(kv.key == 'ready' and kv.value == 'true' for kv in st.values)
                self.node_ready[name] = ready

    # -- waiting ---------------------------------------------------------------------------
    def not_ready(self) -> list[str]:
        """What the start still waits for (empty: nothing)."""
        o = self.opts
        pubs = [*self._pubs.items(), (_CLOCK, self._clock_pub)]
        need = max(o.wait_subscribers, 1 if o.wait_nodes else 0)  # live nodes read them all
        out = [f'{t} subscribers' for t, p in pubs if p.get_subscription_count() < need]
        if self._clock_pub.get_subscription_count() < len(o.wait_nodes):  # all on sim time
            out.append(f'{_CLOCK} subscribers')
        out += [
            f'{s.topic_name} publisher' for s in self._capture_subs if not s.get_publisher_count()
        ]
        return out + [f'node {n}' for n in o.wait_nodes if not self.node_ready.get(n)]

    def _wait_ready(self, stop: StopFlag, check: Callable[[], None]) -> None:
        o = self.opts
        if not (o.wait_subscribers or o.capture or o.wait_nodes):
            return
        t_end = time.monotonic() + o.wait_timeout
        while not stop.is_set and (missing := self.not_ready()):
            if time.monotonic() > t_end:
                msg = f'replay: not ready after {o.wait_timeout:g} s: {", ".join(missing)}'
                raise TransportError(msg)
            self._ex.spin_once(timeout_sec=0.02)
            check()
        self.spin_for(LIVE_SETTLE if o.wait_nodes else SETTLE, stop)

    def spin_for(self, seconds: float, stop: StopFlag) -> None:
        """Handle callbacks for ``seconds`` [s] (wall) or until ``stop`` is set."""
        t_end = time.perf_counter() + seconds
        while not stop.is_set and time.perf_counter() < t_end:
            self._ex.spin_once(timeout_sec=0.01)

    def _sleep_until(self, due: float, stop: StopFlag) -> None:
        perf = time.perf_counter
        while not stop.is_set and (rem := due - perf()) > 0.0:
            if rem > 2e-3:  # closer than that: busy wait (a timed wait wakes up late)
                self._ex.spin_once(timeout_sec=min(rem - 1e-3, 0.05))

    def _lead(self, sent: int) -> int:
        """Joint states sent that the slowest progress-reporting reader has not handled."""
        lead = sent - self._progress if self._progress is not None else 0
        if self._gate_commands:
            lead = max(lead, sent - len(self.captured[_COMMAND]))
        return lead

    def _gate(self, sent: int, stop: StopFlag) -> float:
        """Hold while a reader lags more than the window; the wall time waited [s]."""
        w = self.opts.flow_window
        if not w or self._lead(sent) <= w:
            return 0.0
        t0 = time.perf_counter()
        while self._lead(sent) > w and not stop.is_set:
            if time.perf_counter() - t0 > FLOW_TIMEOUT:  # gone or stuck: stop waiting for it
                self._flow_timeouts += 1
                self._progress, self._gate_commands = None, False
                break
            self._ex.spin_once(timeout_sec=0.005)
        return time.perf_counter() - t0

    # -- playback --------------------------------------------------------------------------
    def play(self, stop: StopFlag, *, check: Callable[[], None] | None = None) -> ReplayResult:
        """Wait for the readers, replay every pass, wait for the acks; return the result.

        ``check()`` is called while waiting for the readers (it may raise, e.g. when a live
        node died).  Raises TransportError when the readers do not come in time.
        """
        self._flow_timeouts = 0
        self._wait_ready(stop, check if check is not None else (lambda: None))
        o, perf = self.opts, time.perf_counter
        counts = dict.fromkeys(self._pubs, 0)
        counts[_CLOCK] = 0
        start_ns = self.bag_start_ns + round(o.start_offset * 1e9)
        end_ns = start_ns + round(o.duration * 1e9) if o.duration > 0.0 else None
        t0 = t_last = 0.0
        first_stamp = first_clock = None
        last_clock = -1
        shift = lateness = waited = 0.0
        passes = offset = span_ns = js_sent = 0
        step = 0
        while not stop.is_set:
            key, pass_first, pass_last = -1, -1, -1
            for i, m in enumerate(self._reader.messages(list(self._pubs))):
                key = max(key, m.log_time_ns)
                if stop.is_set or (end_ns is not None and key > end_ns):
                    break
                if key < start_ns:
                    continue
                if pass_first < 0:
                    pass_first = key
                elif passes == 0 and key > pass_last:
                    step = key - pass_last if not step else min(step, key - pass_last)
                pass_last = key
                stamp = key + offset
                if first_stamp is None:
                    t0, first_stamp = perf(), stamp
                due = t0 + shift + (stamp - first_stamp) / 1e9 / o.rate
                if due > perf():
                    self._sleep_until(due, stop)
                    if stop.is_set:
                        break
                elif i % 64 == 0:
                    self._ex.spin_once(timeout_sec=0.0)  # progress and captured messages
                if stamp > last_clock:
                    set_stamp(self._clock_msg.clock, stamp)
                    self._clock_pub.publish(self._clock_msg)
                    counts[_CLOCK] += 1
                    last_clock = stamp
                    first_clock = stamp if first_clock is None else first_clock
                w = 0.0
                if m.topic == _JOINT_STATES:
                    w = self._gate(js_sent, stop)
                    js_sent += 1
                self._pubs[m.topic].publish(m.data)
                counts[m.topic] += 1
                t_last = perf()
                shift, waited = shift + w, waited + w
                lateness = max(lateness, t_last - due - w)
            if pass_first < 0:
                break  # nothing in the window: nothing to repeat
            passes += 1
            span_ns = span_ns or pass_last - pass_first
            if not o.loop:
                break
            offset += pass_last - pass_first + (step or 1_000_000)  # the clock goes on
        unacked = self._await_acks() if not stop.is_set and o.ack_timeout > 0.0 else []
        return ReplayResult(
            published=counts,
            passes=passes,
            first_clock_ns=first_clock,
            last_clock_ns=last_clock if last_clock >= 0 else None,
            bag_span_s=span_ns / 1e9,
            wall_s=t_last - t0,
            max_lateness_s=lateness,
            flow_wait_s=waited,
            flow_timeouts=self._flow_timeouts,
            interrupted=stop.is_set,
            unacked=unacked,
            qos=dict(self.qos),
            skipped=dict(self.skipped),
        )

    def _await_acks(self) -> list[str]:
        """Wait (bounded) for every reliable reader to acknowledge; the topics not acked."""
        t_end = time.monotonic() + self.opts.ack_timeout
        out = []
        for t, p in [*self._pubs.items(), (_CLOCK, self._clock_pub)]:
            if p.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                continue
            left = t_end - time.monotonic()
            if left <= 0.0 or not p.wait_for_all_acked(Duration(seconds=left)):
                out.append(t)
        return out

    def destroy_node(self) -> None:
        if self._ex is not None:
            self._ex.shutdown(timeout_sec=0.5)
            self._ex = None
        reader = getattr(self, '_reader', None)
        if reader is not None:
            reader.close()
        super().destroy_node()  # type: ignore[no-untyped-call]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the player as a process until the bag ends (or SIGINT/SIGTERM); the exit status.

    0: replayed (or stopped by a signal); 2: bad parameters or bag, or the readers did not
    come (one line on stderr).  With ``SERVO_ROS_RUN_DIR``, ``player.json`` is written there.
    """
    name = 'servo_ros player'
    started = start_node(Player, name, sys.argv if argv is None else argv, check_files=False)
    if started is None:
        return 2
    node, stop = started
    try:
        try:
            result = node.play(stop)
        except ServoError as exc:
            print(f'{name}: error: {one_line(exc)}', file=sys.stderr)
            return 2
        finally:
            limit_teardown()
            node.destroy_node()
        d = run_dir()
        if d is not None:
            write_json(d / 'player.json', {'pid': os.getpid(), **result.to_dict()})
        print(f'{name}: {summary_line(result)}', file=sys.stderr)
        return 0
    finally:
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == '__main__':
    raise SystemExit(main())
