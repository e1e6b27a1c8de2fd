"""Shared fixtures of the bag tests: real CDR payloads made with rclpy.serialization."""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from servo_ros.bag import DURATION_INFINITE_NS, BagWriter, QosProfile

T0 = 1_700_000_000_000_000_000  # log time of the first message [ns]

# What Fast DDS discovery reports for a default rclpy publisher (history/depth unknown).
QOS_DISCOVERED = QosProfile(
    history='unknown',
    depth=0,
    reliability='reliable',
    durability='volatile',
    deadline_ns=DURATION_INFINITE_NS,
    lifespan_ns=DURATION_INFINITE_NS,
    liveliness='automatic',
    liveliness_lease_duration_ns=DURATION_INFINITE_NS,
)
QOS_CLOCK = QosProfile(
    history='keep_last', depth=1, reliability='best_effort', durability='transient_local'
)

TOPICS = {
    '/joint_states': ('sensor_msgs/msg/JointState', (QOS_DISCOVERED, QosProfile())),
    '/diagnostics': ('diagnostic_msgs/msg/DiagnosticArray', (QOS_DISCOVERED,)),
    '/clock': ('rosgraph_msgs/msg/Clock', (QOS_CLOCK,)),
}


@dataclass(frozen=True)
class Written:
    """What a test wrote into a bag, in write order."""

    path: Path
    topic: list[str]
    type: list[str]
    log: list[int]
    pub: list[int]
    data: list[bytes]
    values: list[float]  # a field value per message to check after decoding

    def count(self, topic: str) -> int:
        return self.topic.count(topic)


def joint_state(i: int) -> JointState:
    m = JointState()
    m.header.stamp = Time(sec=1_700_000_000 + i // 1000, nanosec=(i % 1000) * 1_000_000)
    m.header.frame_id = 'table'
    m.name = ['azimuth', 'elevation']
    m.position = [0.001 * i, -0.002 * i]
    m.velocity = [0.5, 0.25]
    m.effort = [1.0, float(i)]
    return m


def diagnostics(i: int) -> DiagnosticArray:
    m = DiagnosticArray()
    m.header.frame_id = 'monitor'
    s = DiagnosticStatus(level=bytes([i % 3]), name='loop', message=f'tick {i}', hardware_id='t1')
    s.values = [KeyValue(key='overshoot', value=f'{0.01 * i:.3f}')]
    m.status = [s]
    return m


def clock(i: int) -> Clock:
    return Clock(clock=Time(sec=i // 100, nanosec=(i % 100) * 10_000_000))


def write_sample(
    parent: Path,
    name: str = 'sample',
    *,
    n: int = 600,
    chunk_size: int = 4096,
    **kwargs: object,
) -> Written:
    """Write ``n`` interleaved messages on the three TOPICS and close the bag."""
    w = Written(parent / name, [], [], [], [], [], [])
    with BagWriter(parent, name, chunk_size=chunk_size, **kwargs) as bag:  # type: ignore[arg-type]
        for topic, (type_name, qos) in TOPICS.items():
            bag.add_topic(topic, type_name, qos=qos)
        for i in range(n):
            if i % 10 == 3:
                topic, msg, value = '/diagnostics', diagnostics(i), float(i)
            elif i % 2:
                topic, msg, value = '/clock', clock(i), float(i // 100)
            else:
                topic, msg, value = '/joint_states', joint_state(i), 0.001 * i
            data = serialize_message(msg)
            log = T0 + 1_000_000 * i + 17  # 1 ms apart
            pub = log - 250_000 - (i % 7)  # sent earlier than received
            bag.write(topic, data, log, pub)
            w.topic.append(topic)
            w.type.append(TOPICS[topic][0])
            w.log.append(log)
            w.pub.append(pub)
            w.data.append(data)
            w.values.append(value)
    return w


@pytest.fixture
def sample(tmp_path: Path) -> Written:
    return write_sample(tmp_path)


def record_ends(path: Path) -> list[int]:
    """End offsets of the top-level MCAP records of an intact file (test-local walk)."""
    buf = path.read_bytes()
    ends, pos = [], 8
    while pos < len(buf) - 8:
        _, n = struct.unpack_from('<BQ', buf, pos)
        pos += 9 + n
        ends.append(pos)
    return ends


class FakeClock:
    """Monotonic clock [s] under test control."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def fake_clock() -> Callable[[], float]:
    return FakeClock()
