"""Parameters declared from the schema, and atomic validation of set requests (in-process)."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
import rclpy
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from servo_ros.core.schema import specs_for
from servo_ros.nodes.controller import ControllerNode, state_names
from servo_ros.ros.domain import allocate_domain
from servo_ros.ros.qos import set_stamp, stamp_ns

pytestmark = pytest.mark.ros


@pytest.fixture
def ctx(monkeypatch: pytest.MonkeyPatch) -> Iterator[rclpy.Context]:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    did, lock = allocate_domain()
    c = rclpy.Context()
    rclpy.init(context=c, domain_id=did, signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield c
    finally:
        c.try_shutdown()
        lock.close()


@pytest.fixture
def controller(ctx: rclpy.Context) -> Iterator[ControllerNode]:
    node = ControllerNode(context=ctx)
    try:
        yield node
    finally:
        node.destroy_node()


def test_stamps_are_integer_nanoseconds() -> None:
    from builtin_interfaces.msg import Time

    t = Time()
    set_stamp(t, 4_999_000_000 + 123)
    assert (t.sec, t.nanosec) == (4, 999_000_123)
    assert stamp_ns(t) == 4_999_000_123


def test_every_schema_parameter_is_declared_with_its_descriptor(
    controller: ControllerNode,
) -> None:
    for p in specs_for('controller'):
        d = controller.describe_parameter(p.name)
        assert d.read_only is (not p.runtime), p.name
        assert p.unit in d.description
        if isinstance(p.default, float) and not isinstance(p.default, bool):
            assert d.type == ParameterType.PARAMETER_DOUBLE
            r = d.floating_point_range[0]
            assert (r.from_value, r.to_value) == (p.lo, p.hi)
        elif isinstance(p.default, int) and not isinstance(p.default, bool):
            assert d.type == ParameterType.PARAMETER_INTEGER
            r = d.integer_range[0]
            assert (r.from_value, r.to_value) == (p.lo, p.hi)
        if p.choices:
            assert all(c in d.additional_constraints for c in p.choices)


def test_state_names_follow_the_lead_stages(controller: ControllerNode) -> None:
    n = controller.ctl.params.derivative.lead_stages
    assert controller._st.name == state_names(n)
    assert [x for x in state_names(n) if x.startswith('q')] == [f'q{i + 1}' for i in range(n)]


def test_out_of_range_set_changes_nothing(controller: ControllerNode) -> None:
    kg = controller.ctl.params.amplifier.kg
    res = controller.set_parameters([Parameter('kg', value=-5.0)])
    assert not res[0].successful
    assert controller.get_parameter('kg').value == kg
    assert controller.ctl.params.amplifier.kg == kg


def test_atomic_set_is_refused_as_a_whole(controller: ControllerNode) -> None:
    before = controller.ctl.params
    # integral_gain is fine alone; tau_zero = 30 s > tau_pole = 22 s is not a lag stage
    res = controller.set_parameters_atomically(
        [Parameter('integral_gain', value=100.0), Parameter('tau_zero', value=30.0)]
    )
    assert not res.successful
    assert 'tau_pole' in res.reason
    assert controller.get_parameter('integral_gain').value == before.integral.gain
    assert controller.ctl.params == before


def test_read_only_and_wrong_type_are_refused(controller: ControllerNode) -> None:
    assert not controller.set_parameters([Parameter('lead_stages', value=3)])[0].successful
    assert not controller.set_parameters([Parameter('kg', value='fast')])[0].successful
    assert not controller.set_parameters([Parameter('allocation', value='sideways')])[0].successful


def test_accepted_change_is_bumpless(controller: ControllerNode) -> None:
    ctl = controller.ctl
    for _ in range(50):
        ctl.step(1e-4, 0.0)  # some state in the capacitor and the lead stages
    u_c, lead = ctl.u_c, ctl.lead_states(ctl._last_amp)
    res = controller.set_parameters([Parameter('kg', value=400.0)])
    assert res[0].successful
    assert controller.ctl is ctl and ctl.params.amplifier.kg == 400.0
    assert ctl.u_c == u_c  # physical states carried over (Controller.reconfigure)
    assert ctl.lead_states(ctl._last_amp) == pytest.approx(lead, rel=1e-12, abs=1e-15)


def test_a_sim_time_node_follows_only_the_clocks_its_watch_accepts(ctx: rclpy.Context) -> None:
    """rclpy's TimeSource subscription is replaced: a /clock that goes back (or is absurdly
    far ahead) never reaches the node clock, and is counted and reported (WARN)."""
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock

    from servo_ros.interface import CLOCK
    from servo_ros.ros.node import CLOCK_QOS, WARN

    node = ControllerNode(context=ctx, cli_args=['--ros-args', '-p', 'use_sim_time:=true'])
    peer = rclpy.create_node('clock_peer', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(peer)
    try:
        assert node._time_source._clock_sub is None  # rclpy's own subscription is gone
        pub = peer.create_publisher(Clock, CLOCK, CLOCK_QOS)
        clock = node.get_clock()

        def send(ns: int) -> None:
            msg = Clock()
            set_stamp(msg.clock, ns)
            seen = node.clock_watch.rejected.copy(), node.clock_watch.last_ns
            for _ in range(500):  # best effort: repeat until the node took it
                pub.publish(msg)
                ex.spin_once(timeout_sec=0.01)
                if (node.clock_watch.rejected, node.clock_watch.last_ns) != seen:
                    return
            pytest.fail(f'the node never received /clock {ns}')

        send(2_000_000_000)
        assert clock.now().nanoseconds == 2_000_000_000
        send(1_000_000_000)  # backwards: refused
        send(2_001_000_000 + 1000 * 1_000_000_000)  # 1000 s ahead: refused
        assert clock.now().nanoseconds == 2_000_000_000
        send(2_001_000_000)
        assert clock.now().nanoseconds == 2_001_000_000
        assert node.count_of('rejected.clock_past') == 1
        assert node.count_of('rejected.clock_future') == 1
        arr = node.publish_diagnostics(time.perf_counter(), force=True)
        assert arr is not None and arr.status[0].level == bytes([WARN])
        assert '/clock rejected: 1 backwards, 1 far ahead' in arr.status[0].message
        values = {kv.key: kv.value for kv in arr.status[0].values}
        assert values['count.rejected.clock_past'] == values['count.rejected.clock_future'] == '1'
    finally:
        ex.shutdown(timeout_sec=0.5)
        peer.destroy_node()
        node.destroy_node()
