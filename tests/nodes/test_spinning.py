"""The spin-loop plumbing: draining what an EventsExecutor has queued."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
import rclpy
from rclpy.executors import Executor
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import UInt64

from servo_ros.nodes.domain import allocate_domain
from servo_ros.nodes.spinning import _drain_queued, make_executor

pytestmark = pytest.mark.ros

Probe = tuple[Executor, list[int], Any, Any]
"""The executor, the data received, the publisher and the subscription."""


@pytest.fixture
def executor(monkeypatch: pytest.MonkeyPatch) -> Iterator[Probe]:
    monkeypatch.setenv('SERVO_ROS_EXECUTOR', 'events')
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    did, lock = allocate_domain()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=did, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('drain_probe', context=ctx, enable_rosout=False)
    ex = make_executor(ctx)
    ex.add_node(node)
    got: list[int] = []
    topic = f'drain_probe_{time.monotonic_ns()}'
    sub = node.create_subscription(UInt64, topic, lambda m: got.append(m.data), 100)
    pub = node.create_publisher(UInt64, topic, 100)
    try:
        yield ex, got, pub, sub
    finally:
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        ctx.try_shutdown()
        lock.close()


def test_one_drain_handles_everything_queued(executor: Probe) -> None:
    ex, got, pub, sub = executor
    drain = _drain_queued(ex)
    assert drain is not None
    t_end = time.monotonic() + 10.0
    while pub.get_subscription_count() == 0 or sub.get_publisher_count() == 0:
        assert time.monotonic() < t_end
        drain()
        time.sleep(0.01)
    for i in range(50):
        pub.publish(UInt64(data=i))
    time.sleep(0.3)  # delivered (same process): all 50 are queued in the executor
    drain()
    assert got == list(range(50))
