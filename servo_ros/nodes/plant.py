"""Plant node: the simulated turntable (core Plant), its watchdog and, in lockstep, /clock.

Lockstep: state k (stamp ``k h_ns``) goes out on ``/turntable/joint_states`` and ``/clock``;
the command stamped ``t_k`` is integrated and state k+1 follows at once.  No valid command
for ``watchdog_timeout`` (wall) -> drive 0, ERROR, and zero-drive steps at wall pace until a
controller answers again.  Real time: steps on a wall schedule ``t0 + k h`` with the latest
valid command (commands still waiting in the executor's queue are taken at each step).
Invalid commands are counted and never reach the integrator.  Messages go out and come in
as CDR bytes (``topics.JointStateWire``), the same bytes rclpy would send.
"""

from __future__ import annotations

import math
import os
import time
from functools import partial

import rclpy
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.publisher import Publisher
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt64
from std_srvs.srv import Trigger

from servo_ros.core.config import loop_params
from servo_ros.core.plant import Plant, PlantState
from servo_ros.nodes.common import (
    CLOCK,
    COMMAND,
    ENV_START,
    ERROR,
    GRACE,
    JOINT_STATES,
    LATCHED_QOS,
    MAX_COMMAND,
    NS,
    OK,
    REFERENCE,
    STEP_DEPTH,
    STEP_QOS,
    JointStateWire,
    LocalBus,
    ServoNode,
    encode_clock,
    node_main,
    run_dir,
)
from servo_ros.nodes.stepping import CommandGate, FlowGate, PeriodStats, StepLog

__all__ = ['FLOW_TIMEOUT', 'FLOW_WINDOW', 'PROGRESS_TOPICS', 'PlantNode', 'main']

PROGRESS_TOPICS = {'/recorder/progress': 'count', '/monitor/progress': 'stamp'}
"""Latched ``std_msgs/UInt64`` progress reports of the readers off the critical path."""
FLOW_WINDOW = STEP_DEPTH // 2
"""Lockstep: a state waits while a reporting reader is more than this many samples behind."""
FLOW_TIMEOUT = 10.0
"""A reader that makes no progress for this long [s] (wall) is no longer waited for."""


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
        self.h_ns = round(self.h * NS)
        self.lockstep = v['mode'] == 'lockstep'
        dur = float(v['duration'])  # type: ignore[arg-type]
        self.n_steps = max(1, round(dur / self.h)) if dur > 0.0 else 0
        th0, om0 = float(v['initial_theta']), float(v['initial_omega'])  # type: ignore[arg-type]
        self.plant = Plant(self.loop.plant, self.h, PlantState(th0, om0))
        self.log = StepLog(self.n_steps)
        self.gate = CommandGate(MAX_COMMAND, lockstep=self.lockstep)
        self.rt = PeriodStats(self.h, late_after=0.5 * self.h)
        self._js = JointStateWire(['table'], 1, 1, 1).encode  # raw CDR (see topics.py)
        self._decode_cmd = JointStateWire(['table'], 0, 0, 1).decode  # the controller's
        self.js_pub, self._send_js = self.sample_publisher(JointState, JOINT_STATES, STEP_QOS)
        self.clock_pub: Publisher | None = None
        if self.lockstep:
            self.clock_pub, self._send_clock = self.sample_publisher(Clock, CLOCK, STEP_QOS)
        self.cmd_sub = self.sample_subscription(JointState, COMMAND, self._on_command, STEP_QOS)
        self.create_service(Trigger, '/plant/start', self._on_start)
        self.flow = FlowGate(FLOW_WINDOW, self.h_ns)
        self._flow_subs = {}
        if self.lockstep:
            for topic, kind in PROGRESS_TOPICS.items():
                self.flow.watch(topic, kind)
                self._flow_subs[topic] = self.create_subscription(
                    UInt64, topic, partial(self._on_progress, topic), LATCHED_QOS
                )
        self.published = 0
        self._held: tuple[float, float] | None = None  # (applied drive, since): flow control
        self.auto = os.environ.get(ENV_START, 'auto') != 'trigger'
        self.k, self.stamp, self.stamp0 = 0, 0, 0
        self.started = self.tripped = self._grace = False
        self.waiting = 'not started'
        self.t_start = self.t_end = self.t_state = self.t0 = 0.0
        self.latest: tuple[float, int, float] | None = None  # real time: drive, stamp, wall
        self.watchdog_latency = 0.0
        self.max_latency = 0.0  # longest wait for a valid command [s] (wall)
        self.trips: list[tuple[float, float]] = []  # (sim time, wall latency) of each trip
        self.deadline = time.perf_counter()
        self.ready = True

    # -- start -----------------------------------------------------------------------------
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
        if self.clock_pub is not None:
            self._send_clock(encode_clock(self.stamp))
        self.t_state = now
        self._grace = False
        if self.lockstep:
            self.deadline = now + (self.h if self.tripped else self.watchdog)
        else:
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
            return
        if (
            self.flow.progress
            and not self.tripped
            and self.flow.blocked(self.published, self.stamp)
        ):
            self._held = (applied, now)
            self.count('flow_holds')
            self.deadline = now + 0.5
            return
        self._publish(applied, now)

    # -- flow control (lockstep) -----------------------------------------------------------
    def _on_progress(self, topic: str, msg: UInt64) -> None:
        self.flow.report(topic, msg.data)
        if self._held is not None and not self.flow.blocked(self.published, self.stamp):
            self._release(time.perf_counter())

    def _release(self, now: float) -> None:
        assert self._held is not None
        applied, self._held = self._held[0], None
        self._publish(applied, now)

    def _poll_held(self, now: float) -> None:
        assert self._held is not None
        for topic in list(self.flow.progress):
            if self._flow_subs[topic].get_publisher_count() == 0:
                self.flow.forget(topic)  # that reader is gone
        if now - self._held[1] > FLOW_TIMEOUT:
            lag, who = self.flow.lag(self.published, self.stamp)
            self.flow.forget(who)
            self.count('flow_timeouts')
            self.get_logger().warning(
                f'{who}: no progress for {FLOW_TIMEOUT:g} s '
                f'({lag} samples behind); no longer waiting for it'
            )
        if self.flow.blocked(self.published, self.stamp):
            self.deadline = now + 0.5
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
        if why == 'past' and self.tripped and self.lockstep:
            self._resume(now)  # a controller is answering again: wait for it in lockstep
        if why:
            self.count('rejected.' + why)
            return
        self.count('commands')
        lat = now - self.t_state
        if lat > self.max_latency:
            self.max_latency = lat
        drive = float(effort[0])
        if self.tripped:
            self._resume(now)
        if self.lockstep:
            self._advance(drive, now)
        else:
            self.latest = (drive, stamp, now)
            self.rt.latency(now - self.t_state + (self.stamp - stamp) / NS)

    def _resume(self, now: float) -> None:
        self.tripped = False
        self.count('watchdog_resumes')
        if self.lockstep:
            self.deadline = now + self.watchdog

    def _trip(self, now: float, since: float | None = None) -> None:
        """No valid command since ``since`` (default: the last state) for the timeout."""
        self.tripped = True
        self.count('watchdog_trips')
        since = self.t_state if since is None else since
        self.watchdog_latency = max(self.watchdog_latency, now - since)
        if len(self.trips) < 100:
            self.trips.append((self.k * self.h, now - since))
        for topic, kind in self.flow.kinds.items():
            if kind == 'stamp':  # that reader sees no samples until a controller answers
                self.flow.forget(topic)
        self.get_logger().error(f'watchdog: no valid command for {now - since:.3f} s')
        self.publish_diagnostics(now, force=True)

    def poll(self, now: float) -> None:
        if not self.started:
            self.deadline = now + 0.05
            if self.auto:
                self.waiting = self.loop_ready()
                if not self.waiting:
                    self._start(now)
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
        return OK, ('finished' if self.done else 'running') + f' ({self.k} steps)', f

    def summary(self) -> dict[str, object]:
        return {**self.figures(), 'trips': [list(t) for t in self.trips]}

    def finish(self) -> None:
        d = run_dir()
        if d is not None:
            self.log.save(d / 'plant.npz')
            if not self.lockstep:
                self.rt.save(d / 'plant_realtime.npz')


def main() -> int:
    """Entry point ``plant`` (``python -m servo_ros.nodes.plant --ros-args ...``)."""
    return node_main(PlantNode, 'plant')


if __name__ == '__main__':
    raise SystemExit(main())
