"""Controller node: the core Controller answering each table state with a drive command.

State k (``/turntable/joint_states``) is answered once the reference with the same stamp is
there (``/reference``, usually already received): ``Controller.step(theta - theta_ref,
omega - omega_ref)``, exactly as ``simulate`` calls it, so a lockstep run reproduces
``simulate`` bit for bit.  The command and the controller's internal signals go out stamped
with the state's stamp.  Runtime parameter changes are validated as a whole by building a
new LoopParams (a bad request changes nothing) and applied bumplessly
(``Controller.reconfigure``).  Without states for ``stale_timeout`` (wall) the controller
holds: no integration, no command (the plant's watchdog drives 0), WARN; a state whose
reference does not come within ``stale_timeout`` is not answered, ERROR.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence

import rclpy
from sensor_msgs.msg import JointState

from servo_ros.core.config import loop_params
from servo_ros.core.controller import Controller
from servo_ros.core.schema import Value
from servo_ros.core.signals import controller_state_names
from servo_ros.nodes.common import (
    COMMAND,
    CONTROLLER_STATE,
    ERROR,
    GRACE,
    JOINT_STATES,
    NEWEST_QOS,
    OK,
    REFERENCE,
    REFERENCE_QOS,
    STEP_QOS,
    WARN,
    ServoNode,
    node_main,
    set_stamp,
    stamp_ns,
)

__all__ = ['ControllerNode', 'main', 'state_names']


def state_names(n_lead: int) -> list[str]:
    """Names of the ``/controller/state`` entries (values in ``position[]``, bools as 0/1)."""
    return list(controller_state_names(n_lead))


class ControllerNode(ServoNode):
    """The controller node (see the module docstring)."""

    def __init__(
        self, *, context: rclpy.Context | None = None, cli_args: list[str] | None = None
    ) -> None:
        super().__init__('controller', context=context, cli_args=cli_args)
        self.ctl = Controller(loop_params(self.values))
        self.refs: dict[int, tuple[float, float]] = {}
        self.pending: dict[int, tuple[float, float, float]] = {}
        self.last_stamp = -1
        self.t_state = 0.0
        self.stale = False
        self._grace = False
        self.no_ref = ''
        self._cmd = JointState(name=['table'])
        self._cmd.header.frame_id = 'turntable'
        self._st = JointState(name=state_names(self.ctl.params.derivative.n_states))
        self._st.header.frame_id = 'turntable'
        self.cmd_pub = self.create_publisher(JointState, COMMAND, STEP_QOS)
        self.state_pub = self.create_publisher(JointState, CONTROLLER_STATE, STEP_QOS)
        self.create_subscription(JointState, REFERENCE, self._on_ref, REFERENCE_QOS)
        rt = self.values['mode'] == 'realtime'
        qos = NEWEST_QOS if rt else STEP_QOS
        self.create_subscription(JointState, JOINT_STATES, self._on_state, qos)
        self.ready = True

    # -- parameters ------------------------------------------------------------------------
    def check(self, values: Mapping[str, Value]) -> None:
        loop_params(values)  # raises ConfigError naming the parameter

    def apply(self, changed: Sequence[str]) -> None:
        self.ctl.reconfigure(loop_params(self.values))
        self.get_logger().info('reconfigured (bumpless): ' + ', '.join(changed))

    @property
    def stale_timeout(self) -> float:
        """Stale-state timeout [s] (wall)."""
        return float(self.values['stale_timeout'])  # type: ignore[arg-type]

    # -- samples ---------------------------------------------------------------------------
    def _on_ref(self, msg: JointState) -> None:
        self.count('references')
        stamp = stamp_ns(msg.header.stamp)
        if stamp <= self.last_stamp:
            return  # history of a transient-local reference older than what we answered
        ref = (float(msg.position[0]), float(msg.velocity[0]))
        st = self.pending.pop(stamp, None)
        if st is None:
            self.refs[stamp] = ref
        else:
            self._answer(stamp, st[0], st[1], ref)

    def _on_state(self, msg: JointState) -> None:
        self.count('states')
        now = time.perf_counter()
        if self.stale:
            self.stale = False
            self.count('stale_recoveries')
        self.t_state = now
        self.deadline = now + self.stale_timeout
        stamp = stamp_ns(msg.header.stamp)
        theta, omega = float(msg.position[0]), float(msg.velocity[0])
        ref = self.refs.pop(stamp, None)
        if ref is None:
            self.pending[stamp] = (theta, omega, now)
        else:
            self._answer(stamp, theta, omega, ref)

    def _answer(self, stamp: int, theta: float, omega: float, ref: tuple[float, float]) -> None:
        delta = theta - ref[0]
        rate = omega - ref[1]
        out = self.ctl.step(delta, rate)
        self.last_stamp = stamp
        c = self._cmd
        set_stamp(c.header.stamp, stamp)
        set_stamp(self._st.header.stamp, stamp)
        c.effort = [out.drive]
        self.cmd_pub.publish(c)
        self._st.position = [
            out.u_amp,
            out.u1,
            out.u2,
            out.u_c,
            *out.lead,
            float(out.amp_saturated),
            float(out.integral_clamped),
            delta,
            rate,
            out.drive,
        ]
        self.state_pub.publish(self._st)
        self.count('commands')
        if len(self.refs) > 2 or self.pending:
            self._prune(stamp)

    def _prune(self, stamp: int) -> None:
        self.refs = {k: v for k, v in self.refs.items() if k > stamp}
        self.pending = {k: v for k, v in self.pending.items() if k > stamp}
        self.no_ref = ''

    def poll(self, now: float) -> None:
        stale = bool(self.t_state) and not self.stale and now - self.t_state > self.stale_timeout
        old = [k for k, v in self.pending.items() if now - v[2] > self.stale_timeout]
        if (stale or (old and not self.no_ref)) and not self._grace:
            self._grace = True  # first handle what arrived while this process was not running
            self.deadline = now + GRACE
            return
        self._grace = False
        self.deadline = now + 0.5 * self.stale_timeout
        if stale:
            self.stale = True
            self.count('stale_events')
        if old and not self.no_ref:
            self.count('unanswered_no_reference')
            self.no_ref = f'no reference for the state at t = {min(old) / 1e9:.6f} s'
        if self.stale and not self.pending:
            self.deadline = math.inf  # nothing to watch until the next state

    def health(self) -> tuple[int, str, dict[str, object]]:
        vals: dict[str, object] = {
            'last_stamp_s': self.last_stamp / 1e9,
            'u_c': self.ctl.u_c,
            'pending_states': len(self.pending),
        }
        if self.no_ref:
            return ERROR, self.no_ref + ': holding (no command)', vals
        if self.stale:
            msg = f'stale: no state for {self.stale_timeout:g} s; holding (no integration)'
            return WARN, msg, vals
        return OK, 'running' if self.last_stamp >= 0 else 'waiting for states', vals

    def summary(self) -> dict[str, object]:
        return {'last_stamp_s': self.last_stamp / 1e9, 'u_c': self.ctl.u_c}


def main() -> int:
    """Entry point ``controller``."""
    return node_main(ControllerNode, 'controller')


if __name__ == '__main__':
    raise SystemExit(main())
