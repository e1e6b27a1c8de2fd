"""Plant node: the simulated turntable (core Plant), its watchdog and, in lockstep, /clock.

Lockstep: state k goes out on ``turntable/joint_states`` and ``clock``, the command answering
it is integrated and state k+1 follows at once; real time: steps on a wall schedule with the
latest valid command.  The watchdog, its resume, the flow control and the records are
described in docs/internals.md (The plant).
"""

from __future__ import annotations

import math
import os
import time
from functools import partial

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.publisher import Publisher
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt64
from std_srvs.srv import Trigger

from servo_ros.cdr import JointStateWire, encode_clock
from servo_ros.core.config import loop_params
from servo_ros.core.plant import Plant, PlantState
from servo_ros.interface import (
    CLOCK,
    COMMAND,
    DIAGNOSTICS,
    JOINT_STATES,
    MONITOR_PROGRESS,
    NS_PER_S,
    PLANT_START,
    RECORDER_PROGRESS,
    REFERENCE,
    status_node,
)
from servo_ros.ros.bus import LocalBus
from servo_ros.ros.node import (
    ENV_NODES,
    ENV_START,
    ERROR,
    OK,
    WARN,
    ServoNode,
    node_main,
    run_dir,
)
from servo_ros.ros.qos import (
    DIAG_QOS,
    MAX_COMMAND,
    PROGRESS_QOS,
    READERS,
    STEP_DEPTH,
    STEP_QOS,
)
from servo_ros.ros.spinning import GRACE
from servo_ros.ros.stepping import CommandGate, FlowGate, PeriodStats, StepLog

__all__ = [
    'CATCH_UP',
    'FLOW_LIVELINESS',
    'FLOW_TIMEOUT',
    'FLOW_WINDOW',
    'PROGRESS_TOPICS',
    'PlantNode',
    'main',
]

PROGRESS_TOPICS = {RECORDER_PROGRESS: 'count', MONITOR_PROGRESS: 'stamp'}
"""Latched ``std_msgs/UInt64`` progress reports of the readers off the critical path."""
PROGRESS_OF = {RECORDER_PROGRESS: 'recorder', MONITOR_PROGRESS: 'monitor'}
"""The loop node that reports on each progress topic."""
FLOW_WINDOW = STEP_DEPTH // 2
"""Lockstep: a state waits while a reporting reader is more than this many samples behind."""
FLOW_TIMEOUT = 10.0
"""A held state waits at most this long [s] (wall) for the slowest reader, which is then no
longer waited for (``flow_timeouts``)."""
FLOW_LIVELINESS = 1.0
"""A held state waits at most this long [s] (wall) for a blocking reader whose progress does
not move: dead (SIGKILL; its writer stays matched until the DDS lease expires) or frozen.  A
live reader reports while it works through its backlog (the recorder every 50 samples, the
monitor after every batch, i.e. every few ms); scheduling stalls of a loaded 2-core machine
reach ~0.3 s.  A reader dropped wrongly loses nothing unless it falls ``STEP_DEPTH`` samples
behind, and it is waited for again at its next report."""
FLOW_POLL = 0.1
"""Wall period [s] of the checks while a state is held."""
CATCH_UP = 2.0
"""Longest time [s] (wall) after a watchdog resume during which late answers that move
forward restart the watchdog (a restarted controller answering the up to ``STEP_DEPTH``
states queued for it)."""
_WARN_KEYS = ('flow_dropped', 'flow_timeouts')
READY_SETTLE = 0.3
"""Auto start: every loop node must have stayed ready this long [s] (wall)."""


class PlantNode(ServoNode):
    """The turntable node (see the module docstring)."""

    def __init__(
        self,
        *,
        context: rclpy.Context | None = None,
        cli_args: list[str] | None = None,
        bus: LocalBus | None = None,
    ) -> None:
        super().__init__('plant', context=context, cli_args=cli_args, bus=bus)
        v = self.values
        self.loop = loop_params(v)
        self.h = self.loop.sample_period
        self.h_ns = round(self.h * NS_PER_S)
        self.lockstep = v['mode'] == 'lockstep'
        dur = float(v['duration'])  # type: ignore[arg-type]
        self.n_steps = max(1, round(dur / self.h)) if dur > 0.0 else 0
        th0, om0 = float(v['initial_theta']), float(v['initial_omega'])  # type: ignore[arg-type]
        self.plant = Plant(self.loop.plant, self.h, PlantState(th0, om0))
        spill = run_dir()  # the step records beyond one block go to a temporary file here
        self.log = StepLog(self.n_steps, directory=spill)
        self.gate = CommandGate(MAX_COMMAND, lockstep=self.lockstep)
        self.rt = PeriodStats(self.h, late_after=0.5 * self.h, directory=spill)
        self._js = JointStateWire(['table'], 1, 1, 1).encode  # raw CDR (servo_ros.cdr)
        self._decode_cmd = JointStateWire(['table'], 0, 0, 1).decode  # the controller's
        self.js_pub, self._send_js = self.sample_publisher(JointState, JOINT_STATES, STEP_QOS)
        self.clock_pub: Publisher | None = None
        if self.lockstep:
            self.clock_pub, self._send_clock = self.sample_publisher(Clock, CLOCK, STEP_QOS)
        self.cmd_sub = self.sample_subscription(JointState, COMMAND, self._on_command, STEP_QOS)
        self.create_service(Trigger, PLANT_START, self._on_start)
        self.flow = FlowGate(FLOW_WINDOW, self.h_ns)
        self._flow_subs = {}
        if self.lockstep:
            for topic, kind in PROGRESS_TOPICS.items():
                if self._on_bus(PROGRESS_OF[topic]):
                    continue
                self.flow.watch(topic, kind)
                self._flow_subs[topic] = self.create_subscription(
                    UInt64, topic, partial(self._on_progress, topic), PROGRESS_QOS
                )
        self.published = 0
        self.sent_stamp = -1  # stamp of the newest published state [ns]
        self._held: tuple[float, float] | None = None  # (applied drive, since): flow control
        self._flow_grace = False
        self._reported: dict[str, int] = {}  # warning counters at the last report
        self._trip_stamp = -1  # stamp of the last trip step [ns]
        self._catch_up: tuple[float, int] | None = None  # (resumed at, newest late answer)
        self.catch_up_s = 0.0  # longest wait from a resume to the first accepted command [s]
        self.auto = os.environ.get(ENV_START, 'auto') != 'trigger'
        self.peers_ready: dict[str, bool] = {}
        """Auto start: the ready flags the other loop nodes report on ``/diagnostics``."""
        self._all_ready_since = math.inf
        self._diag_sub = None
        if self.auto:  # what ``servo-ros run`` does before it calls plant/start
            self._diag_sub = self.create_subscription(
                DiagnosticArray, DIAGNOSTICS, self._on_peer_status, DIAG_QOS
            )
        self.k, self.stamp, self.stamp0 = 0, 0, 0
        self.started = self.tripped = self._grace = False
        self.waiting = 'not started'
        self.t_start = self.t_end = self.t_state = self.t0 = 0.0
        self.latest: tuple[float, int, float] | None = None  # real time: drive, stamp, wall
        self.watchdog_latency = 0.0
        self.max_latency = 0.0  # longest wait for a valid command [s] (wall)
        self.trips: list[tuple[float, float]] = []  # (sim time, wall latency) of each trip
        # each trip's wall times (perf_counter [s]): its last state, the trip, the last hold
        self.trip_wall: list[dict[str, float | None]] = []
        self._last_hold: tuple[float, float] | None = None  # (held since, released at)
        self.deadline = time.perf_counter()
        self.ready = True

    def _on_bus(self, reader: str) -> bool:
        """Whether loop node ``reader`` is in this container and takes every per-sample topic
        it reads from the container's bus: then it is never behind (the bus runs every
        delivery of a state before the answer that steps the plant, and loses nothing), and
        flow control does not wait for it (nor read its progress reports every step)."""
        bus = self.bus
        if bus is None or reader not in bus.nodes:
            return False
        return all(bus.carries(t) for t, readers in READERS.items() if reader in readers)

    # -- start -----------------------------------------------------------------------------
    def _on_peer_status(self, msg: DiagnosticArray) -> None:
        ns = self.get_namespace()
        for st in msg.status:
            name = status_node(st.name, ns)
            if name and name != self.kind:
                ready = any(kv.key == 'ready' and kv.value == 'true' for kv in st.values)
                self.peers_ready[name] = ready

    def peers_waited_for(self) -> list[str]:
        """Auto start: the loop nodes (``SERVO_ROS_NODES``) not reporting ready yet."""
        raw = os.environ.get(ENV_NODES, '')
        names = [n for n in raw.split(',') if n and n != self.kind]
        return [n for n in names if not self.peers_ready.get(n)]

    def loop_ready(self) -> str:
        """``''`` when the loop is up and matched, else what is missing."""
        if self.cmd_sub is not None and self.cmd_sub.get_publisher_count() < 1:
            return f'no controller publishing {COMMAND}'  # (on the bus: in the container)
        pubs = [(self.js_pub, JOINT_STATES)]
        if self.clock_pub is not None:
            pubs.append((self.clock_pub, CLOCK))
            if self.count_publishers(REFERENCE) < 1:
                return f'no reference publishing {REFERENCE}'
        for pub, topic in pubs:
            if pub.get_subscription_count() + self.local_readers(topic) < 1:
                return f'{topic}: 0 of 1 subscriptions matched'
        return self.unmatched(pubs)

    def _auto_start_wait(self, now: float) -> str:
        """What the auto start still waits for (``''``: start now).

        Every loop node must report ready on ``/diagnostics`` (its endpoints matched: what
        it publishes before is lost to a volatile reader) and stay so for
        :data:`READY_SETTLE` (a node that discovers a new reader reports not ready again),
        and the plant's own endpoints must be matched (:meth:`loop_ready`).
        """
        peers = self.peers_waited_for()
        why = f'not ready: {", ".join(peers)}' if peers else self.loop_ready()
        if why:
            self._all_ready_since = math.inf
            return why
        if self._all_ready_since == math.inf:
            self._all_ready_since = now
        if now - self._all_ready_since < READY_SETTLE:
            return 'settling'
        if self._diag_sub is not None:  # only needed before the start
            self.destroy_subscription(self._diag_sub)
            self._diag_sub = None
        return ''

    def _on_start(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        if not self.started:
            self.waiting = self.loop_ready()
            if not self.waiting:
                self._start(time.perf_counter())
        res.success = self.started
        res.message = 'running' if self.started else 'waiting: ' + self.waiting
        return res

    def _start(self, now: float) -> None:
        self.started = True
        self.t_start = now
        mode = 'lockstep' if self.lockstep else 'realtime'
        self.get_logger().info(
            f'loop matched: running {self.n_steps} steps of {self.h:g} s ({mode}), '
            f'theta0 = {self.plant.theta:.6g} rad'
        )
        if not self.lockstep:
            ns = RosClock(clock_type=ClockType.SYSTEM_TIME).now().nanoseconds
            self.stamp = self.stamp0 = ns - ns % self.h_ns
            self.t0 = now
        self._publish(0.0, now)
        self.publish_diagnostics(now, force=True)

    # -- stepping --------------------------------------------------------------------------
    def _publish(self, applied: float, now: float) -> None:
        p = self.plant
        self._send_js(self._js(self.stamp, (p.theta,), (p.omega,), (applied,)))
        self.published += 1
        self.sent_stamp = self.stamp
        if self.clock_pub is not None:
            self._send_clock(encode_clock(self.stamp))
        self.t_state = now
        self._grace = False
        if self.lockstep:
            self.deadline = now + (self.h if self.tripped else self.watchdog)
        else:
            self.rt.sent(self.k, now)
            self.deadline = self.t0 + (self.k + 1) * self.h

    def _advance(self, drive: float, now: float) -> None:
        p = self.plant
        th, om = p.theta, p.omega
        applied = p.step(drive)
        self.log.add(self.stamp, th, om, drive, applied)
        self.k += 1
        self.stamp = self.stamp0 + self.k * self.h_ns
        if self.n_steps and self.k >= self.n_steps:
            self.t_end, self.done, self.deadline = now, True, math.inf
            self.publish_diagnostics(now, force=True)
            f = self.figures()
            self.get_logger().info(
                f'finished: {self.k} steps ({self.k * self.h:g} s) in {f["wall_s"]:.3f} s wall '
                f'({f["steps_per_s"]:.0f} steps/s), theta = {self.plant.theta:.6g} rad, '
                f'watchdog trips: {self.count_of("watchdog_trips")}'
            )
            return
        if (
            self.flow.progress
            and not self.tripped
            and self.flow.blocked(self.published, self.stamp)
        ):
            self._held = (applied, now)
            self.count('flow_holds')
            self.deadline = now + FLOW_POLL
            return
        self._publish(applied, now)

    # -- flow control (lockstep) -----------------------------------------------------------
    def _on_progress(self, topic: str, msg: UInt64) -> None:
        now = time.perf_counter()
        why = self.flow.report(topic, msg.data, self.published, self.sent_stamp, now)
        if why:
            self.count('rejected.progress_' + why)
            return
        if self._held is not None and not self.flow.blocked(self.published, self.stamp):
            self._release(now)

    def _release(self, now: float) -> None:
        assert self._held is not None
        applied, since = self._held
        self._held = None
        self._last_hold = (since, now)
        self._flow_grace = False
        self._publish(applied, now)

    def _poll_held(self, now: float) -> None:
        assert self._held is not None
        for topic in list(self.flow.progress):
            if self._flow_subs[topic].get_publisher_count() == 0:
                self.flow.forget(topic)  # that reader is gone
        since = self._held[1]
        silent: list[str] = []
        if now - since >= FLOW_LIVELINESS:
            silent = self.flow.silent(self.published, self.stamp, now, FLOW_LIVELINESS)
        timeout = now - since > FLOW_TIMEOUT
        if (silent or timeout) and not self._flow_grace:
            self._flow_grace = True  # first handle the reports that arrived meanwhile
            self.deadline = now + GRACE
            return
        self._flow_grace = False
        for who in silent:
            self.flow.forget(who)
            self.count('flow_dropped')
            self.get_logger().warning(
                f'{who}: no progress for {FLOW_LIVELINESS:g} s while the plant waits for it '
                '(reader dead or frozen); no longer waiting for it until it reports again'
            )
        if timeout and self.flow.blocked(self.published, self.stamp):
            lag, who = self.flow.lag(self.published, self.stamp)
            self.flow.forget(who)
            self.count('flow_timeouts')
            self.get_logger().warning(
                f'{who}: not caught up in {FLOW_TIMEOUT:g} s '
                f'({lag} samples behind); no longer waiting for it'
            )
        if self.flow.blocked(self.published, self.stamp):
            left = since + FLOW_LIVELINESS - now  # the liveliness check is due then
            self.deadline = now + (min(FLOW_POLL, left) if left > 0.0 else FLOW_POLL)
        else:
            self._release(now)

    @property
    def watchdog(self) -> float:
        """Watchdog timeout [s] (wall)."""
        return float(self.values['watchdog_timeout'])  # type: ignore[arg-type]

    def _on_command(self, data: bytes) -> None:
        now = time.perf_counter()
        if self.done:
            self.count('after_end')  # answers to the last states: expected, ignored
            return
        if self.stopping:  # asked to stop: no further step (the drain must end)
            self.count('after_stop')
            return
        if not self.started:
            self.count('rejected.not_running')
            return
        try:
            stamp, names, _, _, effort = self._decode_cmd(data)
        except ValueError:
            self.count('rejected.malformed')
            return
        newest = self.stamp - self.h_ns if self._held is not None else self.stamp  # published
        why = self.gate.reason(names, effort, stamp, newest)
        if why:
            if why == 'past' and self.lockstep and stamp > self._trip_stamp:
                self._late_answer(stamp, now)
            self.count('rejected.' + why)
            return
        self.count('commands')
        if self._catch_up is not None:  # the first regular answer after a trip
            self.catch_up_s = max(self.catch_up_s, now - self._catch_up[0])
            self._catch_up = None
            self.count('watchdog_resumes')
        self.max_latency = max(self.max_latency, now - self.t_state)
        drive = float(effort[0])
        if self.tripped:
            self.tripped = False
            self.count('watchdog_resumes')
        if self.lockstep:
            self._advance(drive, now)
        else:
            self.latest = (drive, stamp, now)
            self.rt.answered((stamp - self.stamp0) // self.h_ns, now)

    def _late_answer(self, stamp: int, now: float) -> None:
        """Lockstep: a valid but late answer to a state published after the last trip step.

        Tripped: a controller answers again; stop the zero-drive steps and wait for it in
        lockstep (*catching up*).  Catching up, each late answer newer than the previous one
        restarts the watchdog, up to :data:`CATCH_UP` after the first: a restarted controller
        works through the states queued for it before it answers the newest.  The loop has
        resumed (``watchdog_resumes``) with the first accepted command.
        """
        cu = self._catch_up
        if self.tripped:
            self.tripped = False
            self._catch_up = (now, stamp)
        elif cu is not None and stamp > cu[1] and now - cu[0] < CATCH_UP:
            self._catch_up = (cu[0], stamp)
        else:
            return
        self.deadline = now + self.watchdog
        self._grace = False

    def _trip(self, now: float, since: float | None = None) -> None:
        """No valid command since ``since`` (default: the last state) for the timeout.

        A trip while catching up (no command accepted since the last trip) continues that
        outage: ERROR and zero drive again, counted as ``failed_resumes``, not as a trip.
        """
        self.tripped = True
        if self._catch_up is not None:
            self.catch_up_s = max(self.catch_up_s, now - self._catch_up[0])
            self._catch_up = None
            self.count('failed_resumes')
            self.get_logger().error(
                f'watchdog: the answering controller went quiet again for {self.watchdog:g} s'
            )
            self.publish_diagnostics(now, force=True)
            return
        self.count('watchdog_trips')
        self._trip_stamp = self.stamp
        since = self.t_state if since is None else since
        self.watchdog_latency = max(self.watchdog_latency, now - since)
        if len(self.trips) < 100:
            self.trips.append((self.k * self.h, now - since))
            hold = self._last_hold or (None, None)
            self.trip_wall.append(
                {'state': since, 'trip': now, 'hold_start': hold[0], 'hold_end': hold[1]}
            )
        for topic, kind in self.flow.kinds.items():
            if kind == 'stamp':  # that reader sees no samples until a controller answers
                self.flow.forget(topic)
        self.get_logger().error(f'watchdog: no valid command for {now - since:.3f} s')
        self.publish_diagnostics(now, force=True)

    def poll(self, now: float) -> None:
        if not self.started:
            self.deadline = now + 0.05
            if self.auto:
                why = self._auto_start_wait(now)
                if why and why != self.waiting:
                    self.get_logger().debug(f'start waits: {why}')
                self.waiting = why
                if not self.waiting:  # the checks may have taken long: the watchdog
                    self._start(time.perf_counter())  # times the first state from now on
            return
        if self.lockstep:
            if self._held is not None:
                self._poll_held(now)
                return
            if not self.tripped:
                if not self._grace:
                    self._grace = True  # first handle what arrived while we were not running
                    self.deadline = now + GRACE
                    return
                self._trip(now)
            self._advance(0.0, now)
            return
        self._take_commands()
        due = self.deadline
        drive = 0.0
        last = self.latest[2] if self.latest is not None else self.t_start
        if now - last > self.watchdog:
            if not self.tripped:
                self._trip(now, last)
        elif self.latest is not None:
            drive = self.latest[0]
        if self.latest is None or self.latest[1] != self.stamp:
            self.count('missed_steps')  # no answer to the latest state yet
        self.rt.step(now, now - due)
        self._advance(drive, now)

    def _take_commands(self) -> None:
        """Real time: handle the commands that arrived but wait in the executor's queue.

        The spin loop busy-waits the last ``SPIN_MARGIN`` before a deadline (a timed wait
        wakes up to ~0.2 ms late); a command that arrives then would otherwise only be seen
        after the step, which would count as missed.  Taken here, straight from the
        subscription; the executor's event for it then finds nothing.
        """
        sub = self.cmd_sub
        if sub is None:
            return  # delivered by the container's bus
        take = sub.handle.take_message
        with sub.handle:
            while (got := take(sub.msg_type, True)) is not None:
                self._on_command(got[0])

    # -- reports ---------------------------------------------------------------------------
    def figures(self) -> dict[str, object]:
        """Run figures: steps, rates, state (and the real-time statistics)."""
        end = self.t_end if self.done else time.perf_counter()
        wall = end - self.t_start if self.started else 0.0
        sim = self.k * self.h
        out: dict[str, object] = {
            'mode': 'lockstep' if self.lockstep else 'realtime',
            'steps': self.k,
            'steps_target': self.n_steps,
            't': sim,
            'theta': self.plant.theta,
            'omega': self.plant.omega,
            'wall_s': wall,
            'steps_per_s': self.k / wall if wall > 0 else 0.0,
            'real_time_factor': sim / wall if wall > 0 else 0.0,
            'watchdog_latency_s': self.watchdog_latency,
            'max_command_wait_s': self.max_latency,
            'catch_up_s': self.catch_up_s,
            'finished': self.done,
        }
        if not self.lockstep:  # live: cheap running figures; at the end: exact ones
            out.update(self.rt.report() if self.done else self.rt.live())
        return out

    def health(self) -> tuple[int, str, dict[str, object]]:
        f = self.figures()
        if self.tripped:
            msg = f'watchdog: no valid command for {self.watchdog:g} s, drive set to 0'
            return ERROR, msg, f
        if not self.started:
            return OK, 'waiting for the loop: ' + self.waiting, f
        news = self._news()
        if news:
            return WARN, news, f
        return OK, ('finished' if self.done else 'running') + f' ({self.k} steps)', f

    def _news(self) -> str:
        """What was rejected or dropped since the last report (``''``: nothing).

        Called once per report: what it returns counts as reported.
        """
        new = {
            k: v - self._reported.get(k, 0)
            for k, v in self.counters.items()
            if (k.startswith('rejected.') or k in _WARN_KEYS) and v != self._reported.get(k, 0)
        }
        if not new:
            return ''
        self._reported.update({k: self.counters[k] for k in new})
        cmd, prog = [], []
        for k, n in sorted(new.items()):
            reason = k.removeprefix('rejected.')
            if reason.startswith('progress_'):
                prog.append(f'{reason.removeprefix("progress_")} {n}')
            elif reason != k:
                cmd.append(f'{reason} {n}')
        parts = []
        if cmd:
            parts.append('rejected commands: ' + ', '.join(cmd))
        if prog:
            parts.append('rejected progress reports: ' + ', '.join(prog))
        if 'flow_dropped' in new:
            parts.append(f'flow control: {new["flow_dropped"]} silent reader(s) dropped')
        if 'flow_timeouts' in new:
            parts.append(f'flow control: {new["flow_timeouts"]} reader(s) too slow, dropped')
        return '; '.join(parts)

    def summary(self) -> dict[str, object]:
        return {
            **self.figures(),
            'trips': [list(t) for t in self.trips],
            'trip_wall': self.trip_wall,
        }

    def finish(self) -> None:
        """Save ``plant.npz`` (and ``plant_realtime.npz``) in the run dir, drop the logs."""
        d = run_dir()
        try:
            if d is not None:
                self.log.save(d / 'plant.npz')
                if not self.lockstep:
                    self.rt.save(d / 'plant_realtime.npz')
        finally:  # the final real-time report stays available for the summary
            self.log.close()
            self.rt.close()


def main() -> int:
    """Entry point ``plant`` (``python -m servo_ros.nodes.plant --ros-args ...``)."""
    return node_main(PlantNode, 'plant')


if __name__ == '__main__':
    raise SystemExit(main())
