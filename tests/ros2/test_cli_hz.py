"""``ros2 topic hz`` of the table states of a real-time loop (issue 9 item 5).

In real time the plant publishes one state per sample period, ``1 / sample_period`` = 1 kHz.
``ros2 topic hz -w WINDOW`` prints, about once a second, the mean rate over the last WINDOW
messages it received; the test asserts on those means only (not on min/max/std dev, which a
loaded machine spreads).

``ros2 topic hz`` subscribes best effort with a queue of 5 and counts what it receives: on
this 2-core VM under the load of other test sessions it printed 170-600 Hz while the plant
reported 999.99 steps/s.  A starved hz drops what it cannot take, and a starved plant
catches up after a stall with a burst of states that overflows hz's queue of 5.  So both
run as a real-time user runs them, with real-time scheduling where the system allows it:
the loop with ``SERVO_ROS_RT_PRIORITY`` (plant, controller, reference), the tool with
``chrt -f``.

Where real-time scheduling is not allowed, or is throttled (``sched_rt_runtime_us``), hz
still drops states under load: at 1 kHz without it, under two ``yes``, its means were
906-935 Hz for four seconds and then fell (699 Hz over 5 s); CI once printed 763 Hz.  The
error of the tool is one-sided: a dropped state lengthens an interval, and nothing makes
one shorter than the publishing schedule except a catch-up burst, which hz's queue of 5
bounds.  So every window must stay below ``1.2 / sample_period`` (no window shows more
states than were published, with the edge jitter of a stall), and the best window, the
one least starved, must reach ``0.8 / sample_period``: a loop at half or double the rate,
or one that stalls for good, fails both ways.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from .helpers import UNTIL_STOPPED, Loop, Ros2, fifo_allowed

pytestmark = [pytest.mark.ros, pytest.mark.ros2_tools, pytest.mark.slow, pytest.mark.timeout(1800)]

RATE = re.compile(r'^average rate: ([0-9.]+)$')
REPORTS = 8
"""Mean-rate lines to wait for (the first averages over fewer than ``WINDOW`` states)."""
WINDOW = 1000
"""Messages per mean: about one second of states, so each report is its own second."""
LOOP_FIFO = 20
HZ_FIFO = LOOP_FIFO + 10
"""The tool above the loop: the plant busy-waits the last moments before each step at
``LOOP_FIFO`` (``SPIN_MARGIN``), which starves a tool of lower priority on 2 cores (it then
counts the states it dropped: 650 Hz in a CI-like run at FIFO 10); hz needs a fraction of a
core and, above the loop, always gets it."""


@pytest.fixture(scope='module')
def loop(ros2_module: Ros2) -> Iterator[Loop]:
    # the monitor off: it is the heaviest reader, and on 2 cores it starves hz (without it,
    # plant, controller and reference leave hz a core; with it hz counted 650 Hz in CI)
    env = {'SERVO_ROS_RT_PRIORITY': str(LOOP_FIFO)} if fifo_allowed(LOOP_FIFO) else {}
    lp = ros2_module.launch(
        'mode:=realtime', f'duration:={UNTIL_STOPPED!r}', 'monitor:=false', name='hz', env=env
    )
    lp.wait_running()
    yield lp
    lp.stop()


def _nominal_rate(ros: Ros2) -> float:
    doc = yaml.safe_load((ros.share / 'config' / 'servo_loop.yaml').read_text())
    return 1.0 / float(doc['/**']['ros__parameters']['sample_period'])


def _rt_runtime() -> str:
    path = Path('/proc/sys/kernel/sched_rt_runtime_us')
    return f'{path.read_text().strip()} us/s' if path.exists() else 'unknown'


def _rates(lines: list[str]) -> list[float]:
    return [float(m.group(1)) for line in lines if (m := RATE.match(line.strip()))]


def test_ros2_topic_hz_of_the_joint_states(ros2_module: Ros2, loop: Loop) -> None:
    nominal = _nominal_rate(ros2_module)
    assert nominal == 1000.0
    hz = ros2_module.stream(
        'topic', 'hz', '-w', str(WINDOW), '/turntable/joint_states', fifo=HZ_FIFO
    )
    try:
        hz.wait_until(
            lambda lines: len(_rates(lines)) >= REPORTS, f'{REPORTS} rate reports', timeout=180.0
        )
        loop.check_alive()
    finally:
        hz.stop()
    rates = _rates(hz.lines)[1:REPORTS]  # the first one averages over fewer than WINDOW
    why = f'{hz.text}\nreal-time scheduling: {fifo_allowed(HZ_FIFO)}, rt runtime: {_rt_runtime()}'
    assert max(rates) <= 1.2 * nominal, why
    assert max(rates) >= 0.8 * nominal, why


def test_ctrl_c_stops_the_loop(ros2_module: Ros2, loop: Loop) -> None:
    codes = loop.stop()
    assert codes == [0] * len(codes), loop.output()[-4000:]
    assert not [p for p in ros2_module.processes() if 'ros2-daemon' not in p[1]]
