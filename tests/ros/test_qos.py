"""The loop's wire format: CDR built and parsed without rclpy equals rclpy's own."""

from __future__ import annotations

import random

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from servo_ros.cdr import JointStateWire, decode_joint_state, encode_clock
from servo_ros.ros.qos import READERS, WRITERS, expected, set_stamp

# (names, frame_id, lengths): the loop's own layouts and a few odd ones
LAYOUTS = [
    (['table'], 'turntable', (1, 1, 1)),  # state, reference
    (['table'], 'turntable', (0, 0, 1)),  # command
    ([f'n{i}' for i in range(11)], 'turntable', (11, 0, 0)),  # controller state (2 leads)
    ([f'n{i}' for i in range(10)], '', (10, 0, 0)),  # V (no frame_id)
    ([], 'abcde', (0, 0, 0)),
    (['a', 'bb', 'ccc'], 'x', (3, 2, 5)),
]


def _typed(names: list[str], frame: str, stamp: int, vals: list[list[float]]) -> JointState:
    m = JointState(name=names)
    m.header.frame_id = frame
    set_stamp(m.header.stamp, stamp)
    m.position, m.velocity, m.effort = vals
    return m


@pytest.mark.parametrize(('names', 'frame', 'lengths'), LAYOUTS)
def test_wire_round_trips_through_rclpy(
    names: list[str], frame: str, lengths: tuple[int, int, int]
) -> None:
    rng = random.Random(7)
    wire = JointStateWire(names, *lengths, frame_id=frame)
    for _ in range(20):
        vals = [[rng.uniform(-1e3, 1e3) for _ in range(n)] for n in lengths]
        stamp = rng.randrange(0, 2**31 * 10**9)
        data = wire.encode(stamp, *vals)
        assert len(data) == wire.size
        # rclpy reads our bytes as the very message ...
        back = deserialize_message(data, JointState)
        assert list(back.name) == names and back.header.frame_id == frame
        assert (back.header.stamp.sec, back.header.stamp.nanosec) == divmod(stamp, 10**9)
        assert [list(back.position), list(back.velocity), list(back.effort)] == vals
        # ... and we read rclpy's bytes (its padding bytes are arbitrary: the general parser)
        want = (stamp, tuple(names), *(tuple(v) for v in vals))
        assert decode_joint_state(serialize_message(_typed(names, frame, stamp, vals))) == want
        assert wire.decode(data) == want == decode_joint_state(data)


def test_fast_decode_falls_back_for_another_layout() -> None:
    ours = JointStateWire(['table'], 1, 1, 1)
    other = JointStateWire(['table', 'x'], 1, 1, 1).encode(5, (1.0,), (2.0,), (3.0,))
    assert ours.decode(other) == (5, ('table', 'x'), (1.0,), (2.0,), (3.0,))
    with pytest.raises(ValueError, match='CDR'):
        ours.decode(b'\x00\x00\x00\x00' + bytes(80))  # big endian: not ours
    with pytest.raises(ValueError, match='JointState'):
        decode_joint_state(ours.encode(5, (1.0,), (2.0,), (3.0,))[:40])  # truncated


def test_clock_is_rclpys() -> None:
    for ns in (0, 1, 999_999_999, 123_456_789_012):
        c = Clock()
        set_stamp(c.clock, ns)
        assert encode_clock(ns) == serialize_message(c)


def test_every_per_sample_topic_has_a_writer_and_readers() -> None:
    assert set(READERS) <= set(WRITERS)
    loop = {'plant', 'controller', 'reference', 'monitor', 'recorder'}
    for topic in READERS:
        assert expected(WRITERS, topic, loop) == 1, topic
        assert expected(READERS, topic, loop) >= 1, topic
        assert expected(READERS, topic, set()) == 0
