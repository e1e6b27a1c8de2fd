"""The plant node's rules driven by hand (one process, no loop): watchdog resume after a
trip, validation of progress reports and the WARN that names what was rejected.

The node is created in its own ROS domain and never spun: callbacks and ``poll`` are called
directly with the CDR bytes a controller would send, so every transition is deterministic.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
import rclpy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import UInt64

from servo_ros.cdr import JointStateWire
from servo_ros.interface import MONITOR_PROGRESS, RECORDER_PROGRESS
from servo_ros.nodes.plant import CATCH_UP, PlantNode
from servo_ros.ros.domain import allocate_domain
from servo_ros.ros.node import ERROR, OK, WARN

pytestmark = pytest.mark.ros

H = 1_000_000  # the default sample period, 1 ms [ns]
CMD = JointStateWire(['table'], 0, 0, 1).encode


@pytest.fixture
def plant(monkeypatch: pytest.MonkeyPatch) -> Iterator[PlantNode]:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('SERVO_ROS_START', 'trigger')  # started by hand below
    did, lock = allocate_domain()
    c = rclpy.Context()
    rclpy.init(context=c, domain_id=did, signal_handler_options=SignalHandlerOptions.NO)
    node = PlantNode(context=c, cli_args=['--ros-args', '-p', 'watchdog_timeout:=0.2'])
    try:
        assert node.lockstep and node.h_ns == H
        node._start(time.perf_counter())
        yield node
    finally:
        node.destroy_node()
        c.try_shutdown()
        lock.close()


def answer(p: PlantNode, stamp: int, drive: float = 0.1) -> None:
    p._on_command(CMD(stamp, (), (), (drive,)))


def expire(p: PlantNode) -> None:
    """Let the next deadline pass: running, the grace pass and the watchdog expiry; tripped,
    one zero-drive step."""
    for _ in range(1 if p.tripped else 2):
        p.poll(max(p.deadline, time.perf_counter()) + 1e-3)


def counters(p: PlantNode, *keys: str) -> list[int]:
    return [p.count_of(k) for k in keys]


def test_one_outage_is_one_trip_however_the_restart_goes(plant: PlantNode) -> None:
    p = plant
    for k in range(5):
        answer(p, k * H)
    assert p.k == 5 and not p.tripped
    expire(p)  # no answer to state 5: trip, zero-drive step 5, state 6 out
    assert p.tripped and p.k == 6 and p.count_of('watchdog_trips') == 1
    expire(p)  # zero-drive steps at wall pace
    assert p.k == 7
    # a stale answer of the dead controller (to the trip state) resumes nothing
    answer(p, 5 * H)
    assert p.tripped and p.count_of('rejected.past') == 1
    # a late answer to a state of the outage: the zero-drive steps stop, lockstep wait
    answer(p, 6 * H)
    assert not p.tripped and p.k == 7
    t_wait = p.deadline
    # while it catches up, every newer late answer restarts the watchdog; older ones do not
    time.sleep(0.01)
    answer(p, 6 * H)
    assert p.deadline == t_wait
    expire(p)  # ... but it went quiet: the same outage goes on, not a second trip
    assert p.tripped and p.k == 8
    assert counters(p, 'watchdog_trips', 'failed_resumes', 'watchdog_resumes') == [1, 1, 0]
    assert p.health()[0] == ERROR
    answer(p, 7 * H)  # catching up again ...
    time.sleep(0.01)
    t_wait = p.deadline
    answer(p, 7 * H + H // 2)  # (not a sample stamp, but newer and in the past: moves on)
    assert p.deadline > t_wait
    answer(p, 8 * H, 0.25)  # ... and the answer to the newest state: resumed
    assert not p.tripped and p.k == 9
    assert counters(p, 'watchdog_trips', 'failed_resumes', 'watchdog_resumes') == [1, 1, 1]
    rows = p.log.array()
    assert rows['drive'][8] == 0.25 and rows['applied'][7] == 0.0
    assert p.trips == [(5 * 1e-3, pytest.approx(p.trips[0][1]))]
    assert p.catch_up_s > 0.0


def test_catching_up_is_bounded(plant: PlantNode) -> None:
    p = plant
    answer(p, 0)
    expire(p)
    expire(p)
    expire(p)  # state 4 out
    answer(p, 2 * H)  # catching up since now
    p._catch_up = (p._catch_up[0] - CATCH_UP, p._catch_up[1])  # as if CATCH_UP ago
    t_wait = p.deadline
    time.sleep(0.01)
    answer(p, 3 * H)  # newer, but too late to restart the watchdog
    assert p.deadline == t_wait


def test_progress_reports_are_validated(plant: PlantNode) -> None:
    p = plant
    for k in range(10):
        answer(p, k * H)
    assert p.published == 11 and p.sent_stamp == 10 * H
    p.health()  # the report after the start: nothing new

    def report(topic: str, v: int) -> None:
        p._on_progress(topic, UInt64(data=v))

    report(RECORDER_PROGRESS, 8)
    report(RECORDER_PROGRESS, 7)  # backwards
    report(RECORDER_PROGRESS, 12)  # more states than published
    report(RECORDER_PROGRESS, 2**64 - 1)
    report(MONITOR_PROGRESS, 9 * H)
    report(MONITOR_PROGRESS, 11 * H)  # a state not published yet
    report(MONITOR_PROGRESS, 0)
    assert p.flow.progress == {RECORDER_PROGRESS: 8, MONITOR_PROGRESS: 9 * H}
    got = {k: v for k, v in p.counters.items() if k.startswith('rejected.')}
    assert got == {'rejected.progress_past': 2, 'rejected.progress_future': 3}
    level, msg, _ = p.health()
    assert level == WARN and msg == 'rejected progress reports: future 3, past 2'
    assert p.health()[0] == OK  # nothing new since
    answer(p, 3 * H)
    assert p.health()[1] == 'rejected commands: past 1'
