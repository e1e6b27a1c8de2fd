"""A PD controller for the servo_ros turntable, written only from the contract in docs/nodes.md.

No servo_ros import: a plain rclpy node with typed messages, as a user would write one.  Run it
in the loop's domain (and namespace) instead of ours, e.g. next to
``ros2 launch servo_ros servo_loop.launch.py controller:=false``::

    python3 external_pd.py --ros-args -p kp:=489.13 -p kd:=65.217

The contract it follows: subscribe ``turntable/joint_states`` (reliable, volatile, keep last
1000) and, optionally, ``reference`` (reliable, transient local, keep last 1000); answer every
table state exactly once on ``turntable/command`` (reliable, volatile, keep last 1000) with a
``sensor_msgs/JointState`` of ``name = ['table']``, ``effort = [drive]`` [V] and the state's own
``header.stamp``.  The subscription is created before the publisher (the plant starts once it
sees a command publisher and every ``joint_states`` reader of the graph matched), and no state
is answered before the command publisher is matched with every reader the graph shows (a
volatile topic loses what goes out before): such states are held, then answered in order.

Design (gains as ROS parameters).  The table is ``theta'' = b u`` with ``b = Km/J = 0.46
rad/(s^2 V)``; the drive saturates at 6 V; the sample period is h = 1 ms.  The PD law
``u = -kp (theta - theta_ref) - kd (omega - omega_ref)`` gives the closed loop
``s^2 + b kd s + b kp``, so ``wn^2 = b kp`` and ``2 zeta wn = b kd``.  For a critically damped
loop (``zeta = 1``) at ``wn = 15 rad/s``: ``kp = wn^2 / b = 489.13 V/rad`` and
``kd = 2 zeta wn / b = 65.217 V s/rad``.  From 0.5 deg (8.73e-3 rad) at rest the first drive is
``kp 8.73e-3 = 4.27 V`` (< 6 V, and the error then only shrinks): the loop stays linear, and
``theta(t) = theta0 (1 + wn t) exp(-wn t)`` reaches 1 arcsec (theta0 / 1800) at
``wn t = 9.9``, i.e. t = 0.66 s.  ``wn h = 0.015``: the sampling (and, in real time, one sample
of delay: 0.9 deg of phase) changes that little.

Parameters
----------
kp : float
    Proportional gain [V/rad] (default 489.13).
kd : float
    Derivative gain [V s/rad] (default 65.217).
max_drive : float
    The command is clipped to +-max_drive [V] (default 6.0, the power stage's saturation).
stamp_offset : float
    Test only: answer with the state's stamp plus this [s] (default 0.0: the contract; anything
    else breaks it, and the plant must reject every answer).
"""

from __future__ import annotations

import math
import sys

import rclpy
from builtin_interfaces.msg import Time
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

STEP = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""``turntable/joint_states`` and ``turntable/command`` (docs/nodes.md)."""
REFERENCE = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""``reference``: transient local, so the samples published before we joined arrive too."""
NS = 1_000_000_000


def stamp_ns(t: Time) -> int:
    """A ``builtin_interfaces/Time`` as integer nanoseconds."""
    return int(t.sec) * NS + int(t.nanosec)


class ExternalPD(Node):
    """The PD node ``controller`` (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__('controller')
        self.kp = float(self.declare_parameter('kp', 489.13).value)
        self.kd = float(self.declare_parameter('kd', 65.217).value)
        self.limit = float(self.declare_parameter('max_drive', 6.0).value)
        offset = float(self.declare_parameter('stamp_offset', 0.0).value)
        self.offset_ns = round(offset * NS)
        self.refs: dict[int, tuple[float, float]] = {}  # stamp [ns] -> (theta_ref, omega_ref)
        self.ref_last = (0.0, 0.0)  # the newest reference at or before the last state
        self.held: list[JointState] = []  # states waiting for the command publisher's match
        self.last = -1  # stamp of the newest answered state [ns]
        self.answered = 0
        # inputs first: the plant starts once it sees a command publisher
        self.create_subscription(JointState, 'reference', self.on_reference, REFERENCE)
        self.create_subscription(JointState, 'turntable/joint_states', self.on_state, STEP)
        self.pub = self.create_publisher(JointState, 'turntable/command', STEP)
        self.create_timer(0.01, self.release)
        self.get_logger().info(f'external PD: kp = {self.kp:g} V/rad, kd = {self.kd:g} V s/rad')

    def matched(self) -> bool:
        """The command publisher is matched with every reader of the graph (at least one)."""
        return self.pub.get_subscription_count() >= max(
            1, self.count_subscribers('turntable/command')
        )

    def on_reference(self, msg: JointState) -> None:
        if list(msg.name) == ['table'] and len(msg.position) == 1 and len(msg.velocity) == 1:
            self.refs[stamp_ns(msg.header.stamp)] = (msg.position[0], msg.velocity[0])

    def on_state(self, msg: JointState) -> None:
        if self.held or not self.matched():
            self.held.append(msg)  # answered in order once matched (release)
            return
        self.answer(msg)

    def release(self) -> None:
        if self.held and self.matched():
            held, self.held = self.held, []
            for msg in held:
                self.answer(msg)

    def answer(self, msg: JointState) -> None:
        stamp = stamp_ns(msg.header.stamp)
        if stamp <= self.last:
            return  # answered already: every state exactly once
        if list(msg.name) != ['table'] or not msg.position or not msg.velocity:
            return  # not a table state
        ref = self.refs.pop(stamp, None)  # the reference of this very sample
        if ref is None:  # else the newest earlier one (none yet: 0)
            past = [k for k in self.refs if k < stamp]
            if past:
                ref = self.refs[max(past)]
            for k in past:
                del self.refs[k]
        if ref is not None:
            self.ref_last = ref
        theta_ref, omega_ref = self.ref_last
        u = -self.kp * (msg.position[0] - theta_ref) - self.kd * (msg.velocity[0] - omega_ref)
        drive = min(self.limit, max(-self.limit, u)) if math.isfinite(u) else 0.0
        out = JointState()
        t = stamp + self.offset_ns
        out.header.stamp.sec, out.header.stamp.nanosec = divmod(t, NS)
        out.header.frame_id = msg.header.frame_id
        out.name = ['table']
        out.effort = [drive]
        self.pub.publish(out)
        self.last = stamp
        self.answered += 1


def main() -> int:
    rclpy.init(args=sys.argv)
    node = ExternalPD()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(f'external PD: answered {node.answered} states', flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
