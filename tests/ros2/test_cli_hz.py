"""``ros2 topic hz`` of the table states of a real-time loop (issue 9 item 5).

In real time the plant publishes one state per sample period, ``1 / sample_period`` = 1 kHz.
``ros2 topic hz`` prints the mean rate over its window about once a second; the test
asserts on that mean only (not on min/max/std dev, which a loaded machine spreads), within
20 % of the nominal rate.

``ros2 topic hz`` subscribes best effort with a queue of 5 and counts what it receives: on
this 2-core VM under the load of other test sessions it printed 170-600 Hz while the plant
reported 999.99 steps/s.  A starved hz drops what it cannot take, and a starved plant
catches up after a stall with a burst of states that overflows hz's queue of 5.  So both
run as a real-time user runs them, with real-time scheduling where the system allows it:
the loop with ``SERVO_ROS_RT_PRIORITY`` (plant, controller, reference), the tool with
``chrt -f``.
"""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest
import yaml

from .helpers import Loop, Ros2, fifo_allowed

pytestmark = [pytest.mark.ros, pytest.mark.ros2_tools, pytest.mark.slow, pytest.mark.timeout(1800)]

RATE = re.compile(r'^average rate: ([0-9.]+)$')
REPORTS = 5
LOOP_FIFO = 20
HZ_FIFO = LOOP_FIFO + 10
"""The tool above the loop: the plant busy-waits the last moments before each step at
``LOOP_FIFO`` (``SPIN_MARGIN``), which starves a tool of lower priority on 2 cores (it then
counts the states it dropped: 650 Hz in a CI-like run at FIFO 10); hz needs a fraction of a
core and, above the loop, always gets it."""
"""Mean-rate lines to wait for (the last one averages over about as many seconds)."""


@pytest.fixture(scope='module')
def loop(ros2_module: Ros2) -> Iterator[Loop]:
    # the monitor off: it is the heaviest reader, and on 2 cores it starves hz (without it,
    # plant, controller and reference leave hz a core; with it hz counted 650 Hz in CI)
    env = {'SERVO_ROS_RT_PRIORITY': str(LOOP_FIFO)} if fifo_allowed(LOOP_FIFO) else {}
    lp = ros2_module.launch(
        'mode:=realtime', 'duration:=120.0', 'monitor:=false', name='hz', env=env
    )
    lp.wait_running()
    yield lp
    lp.stop()


def _nominal_rate(ros: Ros2) -> float:
    doc = yaml.safe_load((ros.share / 'config' / 'servo_loop.yaml').read_text())
    return 1.0 / float(doc['/**']['ros__parameters']['sample_period'])


def _rates(lines: list[str]) -> list[float]:
    return [float(m.group(1)) for line in lines if (m := RATE.match(line.strip()))]


def test_ros2_topic_hz_of_the_joint_states(ros2_module: Ros2, loop: Loop) -> None:
    nominal = _nominal_rate(ros2_module)
    assert nominal == 1000.0
    hz = ros2_module.stream('topic', 'hz', '/turntable/joint_states', fifo=HZ_FIFO)
    try:
        hz.wait_until(
            lambda lines: len(_rates(lines)) >= REPORTS, f'{REPORTS} rate reports', timeout=180.0
        )
        loop.check_alive()
    finally:
        hz.stop()
    mean = _rates(hz.lines)[REPORTS - 1]
    assert 0.8 * nominal <= mean <= 1.2 * nominal, hz.text


def test_ctrl_c_stops_the_loop(ros2_module: Ros2, loop: Loop) -> None:
    codes = loop.stop()
    assert codes == [0] * len(codes), loop.output()[-4000:]
    assert not [p for p in ros2_module.processes() if 'ros2-daemon' not in p[1]]
