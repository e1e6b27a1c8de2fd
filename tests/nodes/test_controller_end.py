"""The controller at the end of a run: silence after the last state is not a stale plant."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
import rclpy
from rclpy.signals import SignalHandlerOptions

from servo_ros.cdr import JointStateWire
from servo_ros.nodes.controller import ControllerNode
from servo_ros.ros.domain import allocate_domain
from servo_ros.ros.node import OK, WARN

pytestmark = pytest.mark.ros

H = 1_000_000  # the default sample period [ns]
STATE = JointStateWire(['table'], 1, 1, 1).encode
REF = JointStateWire(['table'], 1, 1, 1).encode


@pytest.fixture
def controller(monkeypatch: pytest.MonkeyPatch) -> Iterator[ControllerNode]:
    """A controller for a run of 3 samples (duration 3 ms), outputs taken as matched."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    did, lock = allocate_domain()
    c = rclpy.Context()
    rclpy.init(context=c, domain_id=did, signal_handler_options=SignalHandlerOptions.NO)
    args = ['--ros-args', '-p', 'duration:=0.003', '-p', 'stale_timeout:=0.05']
    node = ControllerNode(context=c, cli_args=args)
    node.outputs_matched = node.ready = True
    try:
        yield node
    finally:
        node.destroy_node()
        c.try_shutdown()
        lock.close()


def feed(node: ControllerNode, stamps: range) -> None:
    for k in stamps:
        node._on_ref(REF(k * H, (0.0,), (0.0,), (0.0,)))
        node._on_state(STATE(k * H, (1e-4,), (0.0,), (0.0,)))


def silence(node: ControllerNode) -> tuple[int, str]:
    """Let the stale timeout pass (grace pass, then the check); the reported level."""
    for _ in range(2):
        node.poll(max(node.deadline, time.perf_counter()) + node.stale_timeout + 1e-3)
    level, msg, _ = node.health()
    return level, msg


def test_silence_after_the_last_state_is_the_end_of_the_run(
    controller: ControllerNode,
) -> None:
    feed(controller, range(3))  # states 0, 1, 2: the whole run
    assert controller.last_stamp == 2 * H
    level, msg = silence(controller)
    assert (level, controller.stale) == (OK, False), msg
    assert msg.startswith('run over: answered the last state')
    assert controller.count_of('stale_events') == 0


def test_silence_before_the_last_state_is_stale(controller: ControllerNode) -> None:
    feed(controller, range(2))  # the plant went quiet one state early
    level, msg = silence(controller)
    assert (level, controller.stale) == (WARN, True), msg
    assert controller.count_of('stale_events') == 1
