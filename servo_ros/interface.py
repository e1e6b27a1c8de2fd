"""The loop's interface without rclpy: topic and service names, diagnostics status names.

Relative names resolve in the node's namespace, so ``-r __ns:=/table1`` (or the launch
argument ``namespace:=table1``) moves the whole loop, ``clock`` included: two lockstep loops in
one domain each own their clock.  ``/diagnostics`` stays absolute, as diagnostic_updater and
the aggregators have it; a status name carries the node's fully qualified name
(``servo_ros/plant``, ``servo_ros/table1/plant``).  Documented in docs/nodes.md.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    'CLOCK',
    'COMMAND',
    'CONTROLLER_STATE',
    'DIAGNOSTICS',
    'JOINT_STATES',
    'LYAPUNOV',
    'MONITOR_PROGRESS',
    'NS_PER_S',
    'PLANT_START',
    'RECORDED_TOPICS',
    'RECORDER_PROGRESS',
    'REFERENCE',
    'STARTUP_TIMEOUT',
    'STATUS_PREFIX',
    'STOPPED_LAST',
    'TRACKING',
    'TopicSpec',
    'resolve',
    'status_name',
    'status_node',
]

NS_PER_S = 1_000_000_000
"""Nanoseconds per second: stamps are ``(sec, nanosec)`` in a message and integer [ns] in a
bag, on the wire and in the offline tools."""

JOINT_STATES = 'turntable/joint_states'
COMMAND = 'turntable/command'
CONTROLLER_STATE = 'controller/state'
REFERENCE = 'reference'
TRACKING = 'reference/tracking'
LYAPUNOV = 'monitor/lyapunov'
CLOCK = 'clock'
RECORDER_PROGRESS = 'recorder/progress'
"""Latched std_msgs/UInt64: messages the recorder has taken (lockstep flow control)."""
MONITOR_PROGRESS = 'monitor/progress'
"""Latched std_msgs/UInt64: stamp [ns] of the newest sample the monitor handled."""
PLANT_START = 'plant/start'
"""std_srvs/Trigger service: start the plant once the loop is matched."""
DIAGNOSTICS = '/diagnostics'
STATUS_PREFIX = 'servo_ros'
"""``DiagnosticStatus.name`` of a node: ``servo_ros`` + its fully qualified name."""
STOPPED_LAST = ('recorder', 'bridge')
"""Nodes that read the loop's last samples: at the end of a run they are stopped once every
other node has ended (and flushed what it published)."""
STARTUP_TIMEOUT = 60.0
"""[s] longest wait for started nodes to be ready (discovered and matched): ``servo-ros run``
and ``servo-ros replay --open-loop``.  Importing scipy and joining the graph took over 30 s on
two cores at load average 9."""


def resolve(topic: str, namespace: str = '/') -> str:
    """The absolute name of a relative ``topic`` in ``namespace`` (absolute ones unchanged)."""
    if topic.startswith('/'):
        return topic
    ns = '/' + namespace.strip('/')
    return f'{ns.rstrip("/")}/{topic}'


def status_name(fqn: str) -> str:
    """``DiagnosticStatus.name`` of the node ``fqn`` (``servo_ros/plant``, ...)."""
    return STATUS_PREFIX + fqn


def status_node(name: str, namespace: str = '/') -> str:
    """The node name of a status of a node in ``namespace`` (``''``: not one of them)."""
    prefix = status_name(resolve('', namespace))
    rest = name.removeprefix(prefix)
    return rest if name.startswith(prefix) and '/' not in rest else ''


@dataclass(frozen=True)
class TopicSpec:
    """A topic of the loop: name, message type ``pkg/msg/Type`` and whether its writer is
    transient local (a recorder or a bridge requests that durability)."""

    name: str
    type: str
    transient_local: bool = False


RECORDED_TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec(JOINT_STATES, 'sensor_msgs/msg/JointState'),
    TopicSpec(COMMAND, 'sensor_msgs/msg/JointState'),
    TopicSpec(CONTROLLER_STATE, 'sensor_msgs/msg/JointState'),
    TopicSpec(REFERENCE, 'sensor_msgs/msg/JointState', transient_local=True),
    TopicSpec(LYAPUNOV, 'sensor_msgs/msg/JointState'),
    TopicSpec(DIAGNOSTICS, 'diagnostic_msgs/msg/DiagnosticArray'),
    TopicSpec(CLOCK, 'rosgraph_msgs/msg/Clock'),
    TopicSpec(TRACKING, 'diagnostic_msgs/msg/DiagnosticStatus', transient_local=True),
)
"""Every topic of the loop with its message type (durabilities as the loop nodes offer them):
what the recorder records and the bridge shows."""
