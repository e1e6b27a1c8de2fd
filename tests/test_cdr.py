"""The vectorised CDR decoder against rclpy's own (de)serialisation."""

from __future__ import annotations

import numpy as np
import pytest

from servo_ros.cdr import (
    decode_clock,
    decode_diagnostic_array,
    decode_joint_states,
    encode_clock,
    encode_joint_state,
)
from servo_ros.errors import BagFormatError

serialization = pytest.importorskip('rclpy.serialization')
JointState = pytest.importorskip('sensor_msgs.msg').JointState


def _js(
    stamp_ns: int,
    names: list[str],
    pos: list[float],
    vel: list[float] = (),  # type: ignore[assignment]
    eff: list[float] = (),
) -> bytes:  # type: ignore[assignment]
    m = JointState(name=names, position=list(pos), velocity=list(vel), effort=list(eff))
    m.header.stamp.sec = stamp_ns // 1_000_000_000
    m.header.stamp.nanosec = stamp_ns % 1_000_000_000
    m.header.frame_id = 'turntable'
    return bytes(serialization.serialize_message(m))


def test_decodes_rclpy_messages_exactly() -> None:
    rng = np.random.default_rng(0)
    vals = rng.normal(size=(50, 3))
    msgs = [
        _js(1_000_000 * k + 7, ['a', 'bb', 'ccc'], list(v), [v[0]], [v[1], v[2]])
        for k, v in enumerate(vals)
    ]
    js = decode_joint_states(msgs)
    assert js.names == ('a', 'bb', 'ccc')
    np.testing.assert_array_equal(js.stamp_ns, 1_000_000 * np.arange(50) + 7)
    np.testing.assert_array_equal(js.position, vals)  # bit-exact: float64 is copied, not parsed
    np.testing.assert_array_equal(js.velocity[:, 0], vals[:, 0])
    assert np.all(np.isnan(js.velocity[:, 1:]))
    np.testing.assert_array_equal(js.effort[:, :2], vals[:, 1:])


def test_mixed_lengths_are_grouped() -> None:
    msgs = [_js(1, ['table'], [1.0], [2.0], [3.0]), _js(2, ['table'], [4.0], [], [6.0])]
    js = decode_joint_states(msgs)
    np.testing.assert_array_equal(js.position[:, 0], [1.0, 4.0])
    assert js.velocity[0, 0] == 2.0 and np.isnan(js.velocity[1, 0])


def test_encoder_round_trips_through_rclpy() -> None:
    b = encode_joint_state(3_000_000_005, ['u_amp', 'q1'], [1.5, -2.25], [], [0.5])
    m = serialization.deserialize_message(b, JointState)
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (3, 5)
    assert list(m.name) == ['u_amp', 'q1']
    assert list(m.position) == [1.5, -2.25] and list(m.effort) == [0.5]
    from rosgraph_msgs.msg import Clock

    c = serialization.deserialize_message(encode_clock(2_000_000_007), Clock)
    assert (c.clock.sec, c.clock.nanosec) == (2, 7)
    assert decode_clock([encode_clock(2_000_000_007)]).tolist() == [2_000_000_007]


def test_diagnostic_array() -> None:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    d = DiagnosticArray()
    d.header.stamp.sec = 4
    d.status = [
        DiagnosticStatus(
            level=b'\x02', name='plant', message='watchdog', values=[KeyValue(key='k', value='v')]
        ),
        DiagnosticStatus(level=b'\x00', name='monitor', message='ok'),
    ]
    stamp, st = decode_diagnostic_array(bytes(serialization.serialize_message(d)))
    assert stamp == 4_000_000_000
    assert [s['name'] for s in st] == ['plant', 'monitor']
    assert st[0]['level'] == 2 and st[0]['values'] == {'k': 'v'}


def test_foreign_bytes_are_a_format_error() -> None:
    with pytest.raises(BagFormatError):
        decode_joint_states([b'\x01\x00\x00\x00garbage'])
    with pytest.raises(BagFormatError):
        decode_joint_states([b'\x00\x01\x00\x00\x00'])
