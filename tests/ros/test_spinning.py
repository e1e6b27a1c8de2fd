"""The spin-loop plumbing: draining what an EventsExecutor has queued, the teardown limit."""

from __future__ import annotations

import gc
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Iterator
from typing import Any

import pytest
import rclpy
from rclpy.executors import Executor
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import UInt64

from servo_ros.ros.domain import allocate_domain
from servo_ros.ros.spinning import _drain_queued, make_executor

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


def test_draining_keeps_nothing_per_call(executor: Probe) -> None:
    # a batched reader drains a few hundred times per second for hours: nothing may stay
    # behind per call (spin_until_future_complete kept 24 B of Python objects each time)
    ex = executor[0]
    drain = _drain_queued(ex)
    assert drain is not None
    for _ in range(200):
        drain()
    n = 5000
    traced = []
    gc.collect()
    tracemalloc.start()
    try:
        for _ in range(2):  # the first round may allocate once (caches, dict resizes)
            for _ in range(n):
                drain()
            gc.collect()
            traced.append(tracemalloc.get_traced_memory()[0])
    finally:
        tracemalloc.stop()
    kept = traced[1] - traced[0]  # by the second round of n drains
    assert kept < 2 * n  # one 24-B object per call would be 120 kB


_STUCK = """
import re
from servo_ros.ros.spinning import limit_teardown
limit_teardown(0.5)
re.match(r'(a*)*b', 'a' * 64)  # exponential backtracking in C with the GIL held
print('returned')
"""


def test_a_teardown_stuck_in_c_with_the_gil_held_ends_the_process() -> None:
    # what a hang in rcl_node_fini looks like to Python: no signal handler, no thread runs.
    # The work is done: the process ends with status 0 (ros2 launch: 'finished cleanly'),
    # the stacks on stderr say where it was stuck
    t = time.monotonic()
    p = subprocess.run([sys.executable, '-c', _STUCK], capture_output=True, text=True, timeout=120)
    took = time.monotonic() - t
    assert p.returncode == 0, p.stderr
    assert 'returned' not in p.stdout
    assert 'Timeout (0:00:00.500000)!' in p.stderr  # faulthandler's watchdog ...
    assert '<string>", line 5 in <module>' in p.stderr  # ... and the stack of the stuck thread
    # the backtracking alone would take ~2^64 steps: it was cut at 0.5 + 0.2 s (plus the
    # interpreter's start-up)
    assert took < 30.0


def test_a_second_limit_replaces_the_first() -> None:
    code = (
        'import time\nfrom servo_ros.ros.spinning import limit_teardown\n'
        'limit_teardown(0.3)\nlimit_teardown(30.0)\ntime.sleep(1.0)\nprint("ran on")\n'
    )
    p = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout == 'ran on\n' and p.stderr == '', p.stderr


def test_a_teardown_that_ends_in_time_exits_normally() -> None:
    code = 'from servo_ros.ros.spinning import limit_teardown\nlimit_teardown(30.0)\n'
    p = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stderr == ''


_DUMP = """
import os, time
from servo_ros.ros.spinning import STACKS_SIGNAL, dump_stacks_on_signal
dump_stacks_on_signal()
def working():
    os.kill(os.getpid(), STACKS_SIGNAL)
    time.sleep(0.2)
working()
print('ran on')
"""


def test_the_stacks_signal_prints_every_stack_and_the_process_runs_on() -> None:
    p = subprocess.run([sys.executable, '-c', _DUMP], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout == 'ran on\n'
    assert '<string>", line 6 in working' in p.stderr, p.stderr


def test_the_teardown_limit_of_a_block_is_lifted_when_it_ends() -> None:
    # the launcher's own node in servo-ros run: the process prints its results after it
    code = (
        'import time\nfrom servo_ros.ros.spinning import teardown_limit\n'
        'with teardown_limit(0.5):\n    pass\ntime.sleep(1.5)\nprint("ran on")\n'
    )
    p = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout == 'ran on\n'
    assert p.stderr == ''
