"""The loop's graph with no work: what multi-process lockstep costs us beyond the transport.

Five processes -- ``plant``, ``controller``, ``reference``, ``monitor``, ``recorder`` -- with
the real nodes' endpoints (topics, message types, QoS from :mod:`servo_ros.ros.qos`), the
same message sizes, the same lockstep protocol and the same process set-up (each role is a
:class:`~servo_ros.ros.node.ServoNode` run by :func:`~servo_ros.ros.node.node_main`: the
executor of ``make_executor``, the spin loop of ``spin_nodes``, ``/diagnostics`` at 2 Hz,
the pinning of :func:`~servo_ros.ros.run_options.cpu_layout`, the launcher's Fast DDS
profile).  Every callback does the least the protocol needs: the payloads are built once
(:class:`Payloads`, with the nodes' own :class:`~servo_ros.cdr.JointStateWire` layouts) and
published raw with only the stamp patched.

Per step (stamp ``t_k``):

* ``plant`` publishes ``turntable/joint_states`` and ``clock``, and the next state once the
  command of ``t_k`` is back; it holds a state while the recorder or the monitor lags more
  than ``FLOW_WINDOW`` samples (their latched ``*/progress`` reports, the real
  :class:`~servo_ros.ros.stepping.FlowGate`).  It starts once every role reports ready on
  ``/diagnostics`` (as the real plant's auto start does).
* ``controller`` answers each state with ``turntable/command`` and ``controller/state``;
  it also reads ``reference`` and ``clock``.
* ``reference`` publishes ``reference`` up to ``AHEAD`` samples past each ``clock`` it takes
  (in batches, ``batch_wait``), and once the latched ``reference/tracking``.
* ``monitor`` reads ``controller/state`` and ``clock`` and, per batch of ``BATCH`` samples
  (or after ``FLUSH_AFTER``), publishes one ``monitor/lyapunov`` per sample and its
  ``monitor/progress``.
* ``recorder`` subscribes to every recorded topic as the real recorder does (raw, with
  message info, its adapted QoS, depth ``RECORD_DEPTH``) and to ``clock``, counts, and
  publishes ``recorder/progress`` every ``PROGRESS_EVERY`` states and every
  ``PROGRESS_PERIOD``; no bag is written.

What the skeleton leaves out is the work of the real nodes: the plant model and its
records, the command gate and watchdog, the controller step and its input checks, the
reference profile, the monitor's V and its checks, the clock watch of the sim-time nodes,
the bag, the recorder's graph checks, the diagnostics' contents.

``python -m tools.bench.skeleton_nodes --role ROLE [--steps N] [--scenario NAME]`` runs
one role (the plant prints ``{"event": "started"}`` and, at the end, ``{"event": "done",
...}`` on stdout, every other role its counts when stopped);
:func:`tools.bench.skeleton.run_skeleton` runs all five and measures them.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import ParameterEvent
from rclpy.publisher import Publisher
from rclpy.qos import qos_profile_parameter_events
from rclpy.subscription import Subscription
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt64

from servo_ros.cdr import JointStateWire, encode_clock
from servo_ros.core.config import load_scenario
from servo_ros.core.signals import controller_state_names
from servo_ros.interface import (
    CLOCK,
    COMMAND,
    CONTROLLER_STATE,
    DIAGNOSTICS,
    JOINT_STATES,
    LYAPUNOV,
    MONITOR_PROGRESS,
    NS_PER_S,
    RECORDED_TOPICS,
    RECORDER_PROGRESS,
    REFERENCE,
    TRACKING,
    status_name,
    status_node,
)
from servo_ros.nodes import monitor, plant, recorder, reference
from servo_ros.ros.node import OK, ServoNode, node_main
from servo_ros.ros.qos import (
    CLOCK_QOS,
    DIAG_QOS,
    LATCHED_QOS,
    PROGRESS_QOS,
    REFERENCE_QOS,
    STEP_QOS,
    message_class,
    request_qos,
    state_qos,
)
from servo_ros.ros.stepping import FlowGate
from tools.bench.loop_bench import SCENARIO

__all__ = ['ROLES', 'Payloads', 'main', 'payloads', 'stamp_of', 'stamper']

ROLES = ('plant', 'controller', 'reference', 'monitor', 'recorder')
"""The processes of the skeleton: the loop's nodes and the recorder, as ``lockstep`` runs them."""
READY_POLL = 0.02
"""Before its first step a role re-checks its matching this often [s] (wall)."""

_STAMP = struct.Struct('<iI')  # header.stamp (JointState) or clock (Clock), after the CDR header


def stamp_of(data: bytes) -> int:
    """The stamp [ns] of a JointState or Clock CDR payload."""
    sec, nsec = _STAMP.unpack_from(data, 4)
    return int(sec) * NS_PER_S + int(nsec)


def stamper(payload: bytes) -> Callable[[int], bytes]:
    """A call that returns ``payload`` with its stamp set to the given [ns] (nothing else)."""
    head, tail, pack = payload[:4], payload[12:], _STAMP.pack

    def stamped(ns: int) -> bytes:
        return head + pack(ns // NS_PER_S, ns % NS_PER_S) + tail

    return stamped


@dataclass(frozen=True)
class Payloads:
    """The CDR payloads of the per-sample topics, in the real nodes' layouts (values zero).

    Attributes
    ----------
    h_ns : int
        Sample period [ns].
    joint_state, reference : bytes
        ``['table']``, one position, velocity and effort (plant, reference node).
    command : bytes
        ``['table']``, one effort (controller).
    controller_state : bytes
        ``controller_state_names(n_lead)`` as position values (controller).
    lyapunov : bytes
        ``LYAPUNOV_NAMES`` as position values, no ``frame_id`` (monitor).
    clock : bytes
        ``rosgraph_msgs/Clock``.
    """

    h_ns: int
    joint_state: bytes
    reference: bytes
    command: bytes
    controller_state: bytes
    lyapunov: bytes
    clock: bytes


def payloads(scenario: str = SCENARIO) -> Payloads:
    """The payloads of ``scenario``'s loop (its lead stages set the controller state's size)."""
    loop = load_scenario(scenario).loop
    names = controller_state_names(loop.derivative.n_states)
    lyap = monitor.LYAPUNOV_NAMES
    state = JointStateWire(['table'], 1, 1, 1).encode(0, (0.0,), (0.0,), (0.0,))
    return Payloads(
        h_ns=round(loop.sample_period * NS_PER_S),
        joint_state=state,
        reference=state,
        command=JointStateWire(['table'], 0, 0, 1).encode(0, (), (), (0.0,)),
        controller_state=JointStateWire(names, len(names), 0, 0).encode(0, [0.0] * len(names)),
        lyapunov=JointStateWire(lyap, len(lyap), 0, 0, frame_id='').encode(0, [0.0] * len(lyap)),
        clock=encode_clock(0),
    )


def _ignore(*_: object) -> None:
    return None


# -- the roles (run in the child processes) -------------------------------------------------
class _Role(ServoNode):
    """A skeleton node: the real node's endpoints and process, no work in its callbacks.

    Before its first step it reports ready on ``/diagnostics`` once its outputs are matched
    with every reader and its inputs with every writer of the run (``SERVO_ROS_NODES``),
    the check of the real nodes (:meth:`ServoNode.unmatched`, :meth:`ServoNode.unheard`).
    """

    def __init__(self, kind: str, pay: Payloads, steps: int) -> None:
        super().__init__(kind)
        self.pay = pay
        self.outputs: list[tuple[Publisher, str]] = []
        self.inputs: list[tuple[Subscription | None, str]] = []
        self.deadline = time.perf_counter()

    @property
    def steps(self) -> int:
        """Steps this role has taken part in so far."""
        return 0

    def publisher(self, msg_type: Any, topic: str, qos: Any) -> Callable[[bytes], None]:
        """A per-sample publisher (raw CDR, as the real nodes send); its send call."""
        pub, send = self.sample_publisher(msg_type, topic, qos)
        self.outputs.append((pub, topic))
        return send

    def subscription(
        self, msg_type: Any, topic: str, callback: Callable[[bytes], None], qos: Any
    ) -> None:
        """A per-sample raw subscription (an input waited for before the start)."""
        self.inputs.append((self.sample_subscription(msg_type, topic, callback, qos), topic))

    def sim_time(self) -> None:
        """``/clock`` as a sim-time node reads it (raw, ``CLOCK_QOS``), ignored."""
        self.sample_subscription(Clock, CLOCK, _ignore, CLOCK_QOS)

    def poll(self, now: float) -> None:
        self.deadline = math.inf
        if self.steps == 0:
            ready = not (self.unmatched(self.outputs) or self.unheard(self.inputs))
            if ready != self.ready:
                self.ready = ready
                self.publish_diagnostics(now, force=True)
            self.deadline = now + READY_POLL

    def health(self) -> tuple[int, str, dict[str, object]]:
        return OK, 'skeleton', {'steps': self.steps}

    def finish(self) -> None:
        """Print the counts (one JSON line on stdout)."""
        out = {'role': self.kind, 'steps': self.steps, 'counters': self.counters}
        print(json.dumps(out), flush=True)


class _Plant(_Role):
    """Publishes state and clock, the next once the command of this stamp is back."""

    def __init__(self, pay: Payloads, steps: int) -> None:
        super().__init__('plant', pay, steps)
        self.n_steps = steps
        self._js, self._clk = stamper(pay.joint_state), stamper(pay.clock)
        self.send_js = self.publisher(JointState, JOINT_STATES, STEP_QOS)
        self.send_clock = self.publisher(Clock, CLOCK, STEP_QOS)
        self.cmd_sub = self.sample_subscription(JointState, COMMAND, self._on_command, STEP_QOS)
        self.flow = FlowGate(plant.FLOW_WINDOW, pay.h_ns)
        for topic, kind in plant.PROGRESS_TOPICS.items():
            self.flow.watch(topic, kind)
            cb = partial(self._on_progress, topic)
            self.create_subscription(UInt64, topic, cb, PROGRESS_QOS)
        self.peers: dict[str, bool] = {}
        self._diag_sub: Subscription | None = self.create_subscription(
            DiagnosticArray, DIAGNOSTICS, self._on_peer_status, DIAG_QOS
        )
        self._ready_since = math.inf
        self.k = self.stamp = self.published = 0
        self.sent_stamp = -1
        self.started = self.held = False
        self.t_start = self.t_end = 0.0
        self.ready = True

    @property
    def steps(self) -> int:
        return self.k

    # -- start: every role ready (on /diagnostics) for READY_SETTLE, the plant matched ------
    def _on_peer_status(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            name = status_node(st.name, self.get_namespace())
            if name and name != self.kind:
                self.peers[name] = any(
                    kv.key == 'ready' and kv.value == 'true' for kv in st.values
                )

    def _waiting_for(self) -> str:
        peers = [n for n in self.loop_nodes() if n != self.kind and not self.peers.get(n)]
        if peers:
            return 'not ready: ' + ', '.join(sorted(peers))
        if self.cmd_sub is None or self.cmd_sub.get_publisher_count() < 1:
            return f'no controller publishing {COMMAND}'
        if self.count_publishers(REFERENCE) < 1:
            return f'no reference publishing {REFERENCE}'
        return self.unmatched(self.outputs)

    def poll(self, now: float) -> None:
        if self.started:
            self.deadline = math.inf
            if self.held:
                self._release(now)
            return
        self.deadline = now + 0.05
        if self._waiting_for():
            self._ready_since = math.inf
            return
        self._ready_since = min(self._ready_since, now)
        if now - self._ready_since < plant.READY_SETTLE:
            return
        if self._diag_sub is not None:
            self.destroy_subscription(self._diag_sub)
            self._diag_sub = None
        self.started = True
        print(json.dumps({'event': 'started'}), flush=True)
        self.t_start = time.perf_counter()
        self._publish()

    # -- the step ----------------------------------------------------------------------------
    def _publish(self) -> None:
        stamp = self.stamp
        self.send_js(self._js(stamp))
        self.published += 1
        self.sent_stamp = stamp
        self.send_clock(self._clk(stamp))
        self.deadline = math.inf

    def _on_command(self, data: bytes) -> None:
        if not self.started or self.done or self.held or stamp_of(data) != self.stamp:
            self.count('ignored')
            return
        now = time.perf_counter()
        self.count('commands')
        self.k += 1
        self.stamp += self.pay.h_ns
        if self.k >= self.n_steps:
            self.t_end, self.done = now, True
            return
        if self.flow.progress and self.flow.blocked(self.published, self.stamp):
            self.held = True
            self.count('flow_holds')
            self.deadline = now + plant.FLOW_POLL
            return
        self._publish()

    def _on_progress(self, topic: str, msg: UInt64) -> None:
        now = time.perf_counter()
        if self.flow.report(topic, msg.data, self.published, self.sent_stamp, now):
            self.count('rejected_progress')
        elif self.held:
            self._release(now)

    def _release(self, now: float) -> None:
        if self.flow.blocked(self.published, self.stamp):
            self.deadline = now + plant.FLOW_POLL
            return
        self.held = False
        self._publish()

    def finish(self) -> None:
        """Print the run's figures: plant steps over the plant's wall time, as the real plant."""
        wall = self.t_end - self.t_start if self.done else 0.0
        out = {
            'event': 'done',
            'role': self.kind,
            'steps': self.k,
            'finished': self.done,
            'wall_s': wall,
            'steps_per_s': self.k / wall if wall > 0 else 0.0,
            'counters': self.counters,
        }
        print(json.dumps(out), flush=True)


class _Controller(_Role):
    """Answers each state with a command and a controller state of the same stamp."""

    def __init__(self, pay: Payloads, steps: int) -> None:
        super().__init__('controller', pay, steps)
        self._cmd, self._state = stamper(pay.command), stamper(pay.controller_state)
        self.send_cmd = self.publisher(JointState, COMMAND, STEP_QOS)
        self.send_state = self.publisher(JointState, CONTROLLER_STATE, STEP_QOS)
        self.subscription(JointState, REFERENCE, self._on_ref, REFERENCE_QOS)
        self.subscription(JointState, JOINT_STATES, self._on_state, STEP_QOS)
        self.sim_time()

    @property
    def steps(self) -> int:
        return self.count_of('states')

    def _on_ref(self, data: bytes) -> None:
        self.count('references')

    def _on_state(self, data: bytes) -> None:
        stamp = stamp_of(data)
        self.send_cmd(self._cmd(stamp))
        self.send_state(self._state(stamp))
        self.count('states')


class _Reference(_Role):
    """Publishes the references up to ``AHEAD`` samples past each clock it takes."""

    def __init__(self, pay: Payloads, steps: int) -> None:
        super().__init__('reference', pay, steps)
        self._ref = stamper(pay.reference)
        self.send = self.publisher(JointState, REFERENCE, REFERENCE_QOS)
        track = self.create_publisher(DiagnosticStatus, TRACKING, LATCHED_QOS)
        name = status_name(self.get_fully_qualified_name()) + '/tracking'
        track.publish(DiagnosticStatus(name=name, message='skeleton', hardware_id='turntable'))
        self.subscription(Clock, CLOCK, self._on_clock, CLOCK_QOS)  # the clock watch's
        self.batch_wait = reference.BATCH_WAIT
        self.next_k = 0
        self.newest = -1  # sample of the newest clock taken
        self._publish(reference.AHEAD)

    @property
    def steps(self) -> int:
        return self.newest + 1

    def _publish(self, k_to: int) -> None:
        h_ns, send, ref = self.pay.h_ns, self.send, self._ref
        for k in range(self.next_k, k_to + 1):
            send(ref(k * h_ns))
        self.count('published', max(0, k_to + 1 - self.next_k))
        self.next_k = max(self.next_k, k_to + 1)

    def _on_clock(self, data: bytes) -> None:
        h_ns = self.pay.h_ns
        k = (stamp_of(data) + h_ns // 2) // h_ns
        self.newest = max(self.newest, k)
        self.count('clocks')
        self._publish(k + reference.AHEAD)


class _Monitor(_Role):
    """Publishes one V sample per controller state and its progress, per batch."""

    def __init__(self, pay: Payloads, steps: int) -> None:
        super().__init__('monitor', pay, steps)
        self._out = stamper(pay.lyapunov)
        self.send = self.publisher(JointState, LYAPUNOV, STEP_QOS)
        self._progress = UInt64()
        self.progress_pub = self.create_publisher(UInt64, MONITOR_PROGRESS, LATCHED_QOS)
        self.create_subscription(
            ParameterEvent, '/parameter_events', _ignore, qos_profile_parameter_events
        )
        qos = state_qos(str(self.values['state_reliability']))
        self.subscription(JointState, CONTROLLER_STATE, self._on_state, qos)
        self.sim_time()
        self.batch_wait = monitor.BATCH_WAIT
        self._buf: list[int] = []

    @property
    def steps(self) -> int:
        return self.count_of('samples')

    def _on_state(self, data: bytes) -> None:
        self._buf.append(stamp_of(data))
        self.count('samples')
        if len(self._buf) >= monitor.BATCH:
            self._flush()
        elif len(self._buf) == 1:
            self.deadline = time.perf_counter() + monitor.FLUSH_AFTER

    def _flush(self) -> None:
        buf, self._buf = self._buf, []
        send, out = self.send, self._out
        for stamp in buf:
            send(out(stamp))
        self._progress.data = max(buf[-1], 0)
        self.progress_pub.publish(self._progress)

    def poll(self, now: float) -> None:
        super().poll(now)
        if self._buf:
            self._flush()

    def finish(self) -> None:
        if self._buf:
            self._flush()
        super().finish()


class _Recorder(_Role):
    """Takes every recorded topic as the real recorder does; counts instead of writing."""

    def __init__(self, pay: Payloads, steps: int) -> None:
        super().__init__('recorder', pay, steps)
        self.counts = {t.name: 0 for t in RECORDED_TOPICS}
        self.progress = 0
        self._sent = -1
        self._msg = UInt64()
        self._progress_pub = self.create_publisher(UInt64, RECORDER_PROGRESS, LATCHED_QOS)
        for t in RECORDED_TOPICS:
            offers = [i.qos_profile for i in self.get_publishers_info_by_topic(t.name)]
            qos = request_qos(t.transient_local, offers, depth=recorder.RECORD_DEPTH)
            tap = recorder._Tap(self._record, t.name)  # both executors' calling conventions
            sub = self.create_subscription(message_class(t.type), t.name, tap, qos, raw=True)
            sub._callback_type = Subscription.CallbackType.WithMessageInfo
            self.inputs.append((sub, t.name))
        self.sim_time()
        self.batch_wait = recorder.BATCH_WAIT
        self._t_progress = 0.0

    @property
    def steps(self) -> int:
        return self.counts[JOINT_STATES]

    def _record(self, topic: str, data: bytes, info: dict[str, Any] | None) -> None:
        n = self.counts[topic] + 1
        self.counts[topic] = n
        self.count('recorded')
        if topic == JOINT_STATES:
            seq = info.get('publication_sequence_number') if info else None
            self.progress = seq if seq else n
            if n % recorder.PROGRESS_EVERY == 0:
                self._send_progress()

    def _send_progress(self) -> None:
        self._msg.data = self.progress
        self._progress_pub.publish(self._msg)
        self._sent = self.progress

    def poll(self, now: float) -> None:
        super().poll(now)
        if now >= self._t_progress:
            self._t_progress = now + recorder.PROGRESS_PERIOD
            if self.progress != self._sent:
                self._send_progress()
        self.deadline = min(self.deadline, self._t_progress)

    def finish(self) -> None:
        if self.progress != self._sent:
            self._send_progress()
        self.counters.update({f'messages.{t}': n for t, n in self.counts.items()})
        super().finish()


_ROLE_CLASSES: dict[str, Callable[[Payloads, int], _Role]] = {
    'plant': _Plant,
    'controller': _Controller,
    'reference': _Reference,
    'monitor': _Monitor,
    'recorder': _Recorder,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of one skeleton process (``node_main``, as every real node); exit status."""
    ap = argparse.ArgumentParser(prog='python -m tools.bench.skeleton_nodes')
    ap.add_argument('--role', choices=ROLES, required=True)
    ap.add_argument('--steps', type=int, default=1000, help='plant steps of the run')
    ap.add_argument('--scenario', default=SCENARIO, help='the loop whose message sizes to use')
    a, _ = ap.parse_known_args(argv)  # --ros-args ... are rclpy's
    pay = payloads(a.scenario)
    return node_main(partial(_ROLE_CLASSES[a.role], pay, a.steps), f'skeleton {a.role}')


if __name__ == '__main__':
    raise SystemExit(main())
