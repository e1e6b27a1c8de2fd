"""Plant node: the simulated turntable (core Plant), its watchdog and, in lockstep, /clock.

Lockstep: state k (stamp ``k h_ns``) goes out on ``/turntable/joint_states`` and ``/clock``;
the command stamped ``t_k`` is integrated and state k+1 follows at once.  No valid command
for ``watchdog_timeout`` (wall) -> drive 0, ERROR, and zero-drive steps at wall pace until a
controller answers again.  Real time: steps on a wall schedule ``t0 + k h`` with the latest
valid command.  Invalid commands are counted and never reach the integrator.
"""

from __future__ import annotations

import math
import os
import time

import rclpy
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from servo_ros.core.config import loop_params
from servo_ros.core.plant import Plant, PlantState
from servo_ros.nodes.common import (
    CLOCK,
    COMMAND,
    ENV_START,
    ERROR,
    JOINT_STATES,
    MAX_COMMAND,
    NS,
    OK,
    REFERENCE,
    STEP_QOS,
    ServoNode,
    node_main,
    run_dir,
    set_stamp,
    stamp_ns,
)
from servo_ros.nodes.stepping import CommandGate, PeriodStats, StepLog

__all__ = ['PlantNode', 'main']


class PlantNode(ServoNode):
    """The turntable node (see the module docstring)."""

    def __init__(
        self, *, context: rclpy.Context | None = None, cli_args: list[str] | None = None
    ) -> None:
        super().__init__('plant', context=context, cli_args=cli_args)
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
        self._js = JointState(name=['table'])
        self._js.header.frame_id = 'turntable'
        self._clk = Clock()
        self.js_pub = self.create_publisher(JointState, JOINT_STATES, STEP_QOS)
        self.clock_pub = self.create_publisher(Clock, CLOCK, STEP_QOS) if self.lockstep else None
        self.cmd_sub = self.create_subscription(JointState, COMMAND, self._on_command, STEP_QOS)
        self.create_service(Trigger, '/plant/start', self._on_start)
        self.auto = os.environ.get(ENV_START, 'auto') != 'trigger'
        self.k, self.stamp, self.stamp0 = 0, 0, 0
        self.started = self.tripped = False
        self.waiting = 'not started'
        self.t_start = self.t_end = self.t_state = self.t0 = 0.0
        self.latest: tuple[float, int, float] | None = None  # real time: drive, stamp, wall
        self.watchdog_latency = 0.0
        self.deadline = time.perf_counter()
        self.ready = True

    # -- start -----------------------------------------------------------------------------
    def loop_ready(self) -> str:
        """``''`` when the loop is up and matched, else what is missing."""
        if self.cmd_sub.get_publisher_count() < 1:
            return f'no controller publishing {COMMAND}'
        pubs = [(self.js_pub, JOINT_STATES)]
        if self.clock_pub is not None:
            pubs.append((self.clock_pub, CLOCK))
            if self.count_publishers(REFERENCE) < 1:
                return f'no reference publishing {REFERENCE}'
        for pub, topic in pubs:
            want, got = max(1, self.count_subscribers(topic)), pub.get_subscription_count()
            if got < want:
                return f'{topic}: {got} of {want} subscriptions matched'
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
        if not self.lockstep:
            ns = RosClock(clock_type=ClockType.SYSTEM_TIME).now().nanoseconds
            self.stamp = self.stamp0 = ns - ns % self.h_ns
            self.t0 = now
        self._publish(0.0, now)
        self.publish_diagnostics(now, force=True)

    # -- stepping --------------------------------------------------------------------------
    def _publish(self, applied: float, now: float) -> None:
        m = self._js
        set_stamp(m.header.stamp, self.stamp)
        m.position = [self.plant.theta]
        m.velocity = [self.plant.omega]
        m.effort = [applied]
        self.js_pub.publish(m)
        if self.clock_pub is not None:
            set_stamp(self._clk.clock, self.stamp)
            self.clock_pub.publish(self._clk)
        self.t_state = now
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
        self._publish(applied, now)

    @property
    def watchdog(self) -> float:
        """Watchdog timeout [s] (wall)."""
        return float(self.values['watchdog_timeout'])  # type: ignore[arg-type]

    def _on_command(self, msg: JointState) -> None:
        now = time.perf_counter()
        if not self.started or self.done:
            self.count('rejected.not_running')
            return
        stamp = stamp_ns(msg.header.stamp)
        why = self.gate.reason(msg.name, msg.effort, stamp, self.stamp)
        if why:
            self.count('rejected.' + why)
            return
        self.count('commands')
        drive = float(msg.effort[0])
        if self.tripped:
            self.tripped = False
            self.count('watchdog_resumes')
        if self.lockstep:
            self._advance(drive, now)
        else:
            self.latest = (drive, stamp, now)
            self.rt.latency(now - self.t_state - (self.stamp - stamp) / NS)

    def _trip(self, now: float) -> None:
        self.tripped = True
        self.count('watchdog_trips')
        self.watchdog_latency = max(self.watchdog_latency, now - self.t_state)

    def poll(self, now: float) -> None:
        if not self.started:
            self.deadline = now + 0.05
            if self.auto:
                self.waiting = self.loop_ready()
                if not self.waiting:
                    self._start(now)
            return
        if self.lockstep:
            if not self.tripped:
                self._trip(now)
            self._advance(0.0, now)
            return
        due = self.deadline
        drive = 0.0
        if self.latest is not None and now - self.latest[2] <= self.watchdog:
            drive = self.latest[0]
            if self.latest[1] != self.stamp:
                self.count('missed_steps')
        elif not self.tripped:
            self._trip(now)
        self.rt.step(now, now - due)
        self._advance(drive, now)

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
            'finished': self.done,
        }
        if not self.lockstep:
            out.update(self.rt.report())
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
        return self.figures()

    def finish(self) -> None:
        d = run_dir()
        if d is not None:
            self.log.save(d / 'plant.npz')


def main() -> int:
    """Entry point ``plant`` (``python -m servo_ros.nodes.plant --ros-args ...``)."""
    return node_main(PlantNode, 'plant')


if __name__ == '__main__':
    raise SystemExit(main())
