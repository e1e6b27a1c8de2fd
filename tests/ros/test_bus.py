"""The composed container's in-process topics: routing, order, history, sim-time clocks."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import rclpy
from rclpy.signals import SignalHandlerOptions

from servo_ros.cdr import encode_clock
from servo_ros.interface import CLOCK, COMMAND, CONTROLLER_STATE, JOINT_STATES, LYAPUNOV, REFERENCE
from servo_ros.ros.bus import LocalBus, raw_time_source


def test_only_topics_written_in_the_container_are_carried() -> None:
    bus = LocalBus(['plant', 'controller', 'recorder'])
    assert bus.topics == {JOINT_STATES, CLOCK, COMMAND, CONTROLLER_STATE}
    assert not bus.carries(REFERENCE) and not bus.carries(LYAPUNOV)  # no reference, no monitor
    assert bus.local_readers(JOINT_STATES) == 2  # controller, recorder
    assert bus.local_readers(COMMAND) == 2  # plant, recorder
    assert bus.local_readers(REFERENCE) == 0


def test_deliveries_are_queued_in_order_never_nested() -> None:
    bus = LocalBus(['plant', 'controller'])
    seen: list[tuple[str, bytes, int]] = []
    depth = [0]

    def controller(data: bytes) -> None:  # answers every state, as the controller does
        depth[0] += 1
        assert depth[0] == 1  # not called from inside another callback
        seen.append(('state', data, 0))
        bus.publish(COMMAND, b'cmd' + data)
        depth[0] -= 1

    bus.subscribe(JOINT_STATES, controller)
    bus.subscribe(COMMAND, lambda d: seen.append(('command', d, 0)))
    bus.tap(lambda t, d, pub: seen.append((t, d, pub)))
    bus.publish(JOINT_STATES, b'1')
    bus.publish(JOINT_STATES, b'2')
    assert seen == []  # nothing runs inside publish
    assert bus.run(limit=1) == 1 and len(seen) == 1
    bus.run()
    kinds = [(k, d) for k, d, _ in seen]
    assert kinds == [
        ('state', b'1'),
        (JOINT_STATES, b'1'),
        ('state', b'2'),
        (JOINT_STATES, b'2'),
        ('command', b'cmd1'),
        (COMMAND, b'cmd1'),
        ('command', b'cmd2'),
        (COMMAND, b'cmd2'),
    ]
    assert all(pub > 0 for k, _, pub in seen if k.startswith('/'))  # taps get a publish time
    assert not bus.queue and bus.delivered == 8


def test_a_late_reader_gets_the_transient_local_history() -> None:
    bus = LocalBus(['reference', 'controller', 'recorder'])
    for k in range(3):
        bus.publish(REFERENCE, bytes([k]))  # before anyone listens (start-up)
    got: list[bytes] = []
    taps: list[str] = []
    bus.subscribe(REFERENCE, got.append)
    bus.tap(lambda t, d, pub: taps.append(t))
    bus.run()
    assert got == [b'\x00', b'\x01', b'\x02']
    assert taps == [REFERENCE] * 3


@pytest.fixture
def ctx(monkeypatch: pytest.MonkeyPatch) -> Iterator[rclpy.Context]:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    c = rclpy.Context()
    rclpy.init(context=c, domain_id=102, signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield c
    finally:
        c.try_shutdown()


def test_sim_time_clocks_follow_the_local_clock(ctx: rclpy.Context) -> None:
    sim = rclpy.create_node(
        'sim', context=ctx, cli_args=['--ros-args', '-p', 'use_sim_time:=true']
    )
    wall = rclpy.create_node('wall', context=ctx)
    try:
        bus = LocalBus(['plant', 'controller'])
        assert bus.drive_clocks([sim, wall]) == 1  # only the sim-time node
        assert sim._time_source._clock_sub is None  # no DDS /clock subscription left
        for ns in (5_000_000, 123_456_789_012):
            bus.publish(CLOCK, encode_clock(ns))
            bus.run()
            assert sim.get_clock().now().nanoseconds == ns
        assert wall.get_clock().now().nanoseconds > 10**18  # system time, untouched
    finally:
        sim.destroy_node()
        wall.destroy_node()


def test_raw_time_source_sets_the_same_time(ctx: rclpy.Context) -> None:
    node = rclpy.create_node('n', context=ctx, cli_args=['--ros-args', '-p', 'use_sim_time:=true'])
    try:
        typed = node._time_source._clock_sub
        assert raw_time_source(node)
        sub = node._time_source._clock_sub
        assert sub is not typed and sub.raw and sub.topic_name == node.resolve_topic_name(CLOCK)
        assert sub.qos_profile.reliability == typed.qos_profile.reliability  # best effort
        sub.callback(encode_clock(42_000_000))
        assert node.get_clock().now().nanoseconds == 42_000_000
        node.set_parameters([rclpy.parameter.Parameter('use_sim_time', value=False)])
        assert node._time_source._clock_sub is None  # rclpy still owns it
    finally:
        node.destroy_node()


def test_one_clock_reader_sets_every_follower_through_its_own_watch(ctx: rclpy.Context) -> None:
    from servo_ros.ros import clockwatch as cw

    args = ['--ros-args', '-p', 'use_sim_time:=true']
    a = rclpy.create_node('a', context=ctx, cli_args=args)
    b = rclpy.create_node('b', context=ctx, cli_args=args)
    try:
        bus = LocalBus(['plant', 'controller', 'monitor'])
        counts: list[str] = []
        seen: list[tuple[str, int]] = []
        watches = []
        for name, node in (('a', a), ('b', b)):
            w = cw.ClockWatch(counts.append)
            watches.append(w)
            bus.follow_clock(w, cw.take_time_source(node), lambda t, n=name: seen.append((n, t)))
        assert len(bus._subs[CLOCK]) == 1  # one reader for the whole container
        bus.publish(CLOCK, encode_clock(5_000_000))
        bus.run()
        assert a.get_clock().now().nanoseconds == b.get_clock().now().nanoseconds == 5_000_000
        assert seen == [('a', 5_000_000), ('b', 5_000_000)]  # in the order they joined
        watches[1].last_ns = 9_000_000  # b's watch alone refuses what goes back for it
        bus.publish(CLOCK, encode_clock(6_000_000))
        bus.publish(CLOCK, b'\x00\x01\x00\x00')  # malformed: refused by both, counted by both
        bus.run()
        assert a.get_clock().now().nanoseconds == 6_000_000
        assert b.get_clock().now().nanoseconds == 5_000_000
        assert seen[2:] == [('a', 6_000_000)]
        assert counts == ['rejected.clock_past'] + ['rejected.clock_malformed'] * 2
        assert a._time_source._last_time_set.nanoseconds == 6_000_000
    finally:
        a.destroy_node()
        b.destroy_node()
