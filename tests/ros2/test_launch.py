"""``ros2 launch servo_ros servo_loop.launch.py`` with the real launch, as a ROS user runs it.

Each test starts the launch in its own domain (the ``ros2`` fixture) and judges it by what a
user sees: the exit status, the log lines of launch and of the nodes, the recorded bag
(``servo-ros check``'s rows, and in lockstep the table angle sample by sample against
``simulate``, which runs the same core code: equal to the last bit), and the processes left.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from servo_ros.core.config import load_scenario
from servo_ros.core.simulate import simulate
from servo_ros.offline.checks import run_checks
from servo_ros.offline.record import load_run

from .helpers import UNTIL_STOPPED, Loop, Ros2, tail

pytestmark = [pytest.mark.ros, pytest.mark.ros2_tools, pytest.mark.slow, pytest.mark.timeout(1800)]

RUN_TIMEOUT = 600.0
"""Longest wait [s] (wall) for a launch of a few seconds of loop to end by itself: start-up
(c* takes ~2 s of CPU, five Python processes import numpy/scipy/rclpy) on a loaded 2-core
machine takes up to a minute; the bound only keeps a hung launch from hanging the suite."""
LOOP = ('controller', 'reference', 'monitor', 'plant')


def wait_end(loop: Loop, timeout: float = RUN_TIMEOUT) -> tuple[int, str]:
    """The launch's exit status once it ends by itself (fails with its log if it does not)."""
    proc = loop.procs[0]
    try:
        rc = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(loop.pgid, signal.SIGKILL)
        proc.wait()
        pytest.fail(f'the launch did not end by itself in {timeout:g} s:\n{tail(loop.output())}')
    return rc, loop.output()


def finished_cleanly(out: str) -> set[str]:
    """Processes that launch reports as finished cleanly (exit status 0)."""
    return set(re.findall(r'\[INFO\] \[(\w+)-\d+\]: process has finished cleanly', out))


def assert_clean_end(rc: int, out: str, names: tuple[str, ...]) -> None:
    assert rc == 0, tail(out)
    assert 'process has died' not in out, tail(out)
    assert finished_cleanly(out) == set(names), tail(out)


def theta_of(bag: Path) -> np.ndarray:
    """The table angle of every recorded state, in stamp order [rad]."""
    rec = load_run(bag)
    js = rec.topics['state']
    order = np.argsort(js.stamp_ns, kind='stable')
    return js.position[order, 0]


def assert_equals_simulate(bag: Path, scenario: str) -> None:
    """The lockstep bag's angle equals ``simulate`` of the same scenario, bit for bit."""
    s = load_scenario(scenario)
    sim = simulate(
        s.loop, theta0=s.theta0, omega0=s.omega0, profile=s.profile, duration=s.duration
    )
    got = theta_of(bag)
    assert got.size == sim.theta.size
    assert np.array_equal(got, sim.theta), float(np.max(np.abs(got - sim.theta)))


def verdicts(bag: Path) -> dict[str, str]:
    return {c.name: c.verdict for c in run_checks(load_run(bag)).checks}


def test_lockstep_launch_records_a_bag_that_check_passes(ros2: Ros2, tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    loop = ros2.launch(f'bag:={bag}', name='lockstep')
    rc, out = wait_end(loop)
    assert_clean_end(rc, out, (*LOOP, 'recorder'))
    # the result is visible in the log: the plant's figures and the monitor's verdict
    assert re.search(r'\[plant\]: finished: 5000 steps \(5 s\)', out), tail(out)
    m = re.search(r'\[monitor\]: converged: .* from t = ([0-9.]+) s', out)
    assert m is not None, tail(out)
    assert float(m.group(1)) == pytest.approx(1.207, abs=5e-4)  # simulate: 1.2070 s
    report = run_checks(load_run(bag))
    assert report.passed, [(c.name, c.verdict, c.reason) for c in report.checks]
    assert_equals_simulate(bag, 'large_step')


def test_composed_launch_is_one_process_and_the_same_run(ros2: Ros2, tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    loop = ros2.launch('composed:=true', 'scenario:=fast_start', f'bag:={bag}', name='composed')
    rc, out = wait_end(loop)
    assert_clean_end(rc, out, ('container',))
    assert_equals_simulate(bag, 'fast_start')
    v = verdicts(bag)
    for row in ('integrity', 'plant watchdog', 'V recomputed', 'settling', 'monitor alarms'):
        assert v[row] == 'pass', (row, v)


def test_two_namespaced_loops_share_a_domain_without_cross_talk(
    ros2: Ros2, tmp_path: Path
) -> None:
    bags = {'table1': tmp_path / 'b1', 'table2': tmp_path / 'b2'}
    scenarios = {'table1': 'large_step', 'table2': 'fast_start'}
    loops = {
        ns: ros2.launch(
            f'namespace:={ns}', f'scenario:={scenarios[ns]}', f'bag:={bags[ns]}', name=ns
        )
        for ns in bags
    }
    for ns, loop in loops.items():
        rc, out = wait_end(loop)
        assert_clean_end(rc, out, (*LOOP, 'recorder'))
        assert f'[{ns}.monitor]: converged' in out, tail(out)
    for ns, bag in bags.items():
        rec = load_run(bag)
        assert rec.namespace == f'/{ns}'
        assert all(t.startswith(f'/{ns}/') or t == '/diagnostics' for t in rec.counts), rec.counts
        assert_equals_simulate(bag, scenarios[ns])  # the other loop changed nothing
        v = verdicts(bag)
        for row in ('integrity', 'plant watchdog', 'V recomputed', 'settling', 'monitor alarms'):
            assert v[row] == 'pass', (ns, row, v)


def test_realtime_launch_runs_on_the_wall_clock_and_ends(ros2: Ros2, tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    loop = ros2.launch('mode:=realtime', 'duration:=3', f'bag:={bag}', name='realtime')
    rc, out = wait_end(loop)
    assert_clean_end(rc, out, (*LOOP, 'recorder'))
    m = re.search(r'\[plant\]: finished: 3000 steps \(3 s\) in ([0-9.]+) s wall', out)
    assert m is not None, tail(out)
    assert float(m.group(1)) == pytest.approx(3.0, abs=0.05)  # the wall schedule t0 + k h
    rec = load_run(bag)
    assert rec.custom_data['servo_ros.mode'] == 'realtime'
    assert rec.stamps.size == 3000
    # the start waits for every node to report ready with its inputs matched: no start-up
    # watchdog trip (issue 9 item 7; before, 4 of 4 real-time starts tripped within 1 s).
    # Convergence is not asserted: on a loaded machine the controller skips states (it
    # answers the newest), which is a different loop (check judges it, see the real time row)
    assert verdicts(bag)['plant watchdog'] == 'pass'
    assert 'watchdog trips: 0' in out


def test_ctrl_c_stops_every_process(ros2: Ros2) -> None:
    loop = ros2.launch(f'duration:={UNTIL_STOPPED!r}', name='ctrl_c')
    loop.wait_running()
    os.killpg(loop.pgid, signal.SIGINT)  # what Ctrl-C in the terminal does
    rc = loop.procs[0].wait(timeout=60)
    out = loop.output()
    assert rc == 0, tail(out)
    assert 'process has died' not in out, tail(out)
    left = [p for p in ros2.processes() if 'ros2cli.daemon' not in p[1]]  # ros2's own daemon
    assert left == [], left


@pytest.mark.parametrize(
    ('args', 'text', 'what'),
    [
        (('scenario:=nope',), None, "scenario:='nope' is not a scenario (known: conventional"),
        (('mode:=fast',), None, "mode:='fast' must be 'lockstep' or 'realtime'"),
        ((), '/**/controller:\n  ros__parameters:\n    kg: -3.0\n', "'kg' = -3.0"),
        ((), '/**/controller:\n  ros__parameters:\n    kgg: 1.0\n', "unknown parameter 'kgg'"),
    ],
)
def test_bad_input_ends_the_launch_non_zero_with_the_reason(
    ros2: Ros2, tmp_path: Path, args: tuple[str, ...], text: str | None, what: str
) -> None:
    if text is not None:
        f = tmp_path / 'user.yaml'
        f.write_text(text)
        args = (*args, f'params_file:={f}')
    loop = ros2.launch(*args, name='bad')
    rc, out = wait_end(loop)
    assert rc != 0, tail(out)
    assert what in out, tail(out)
    assert 'Traceback' not in out, tail(out)
    assert [p for p in ros2.processes() if 'ros2cli.daemon' not in p[1]] == []


@pytest.mark.parametrize('scenario', ['conventional', 'default', 'paper', 'sine_tracking'])
def test_every_other_scenario_launches_and_ends(ros2: Ros2, scenario: str) -> None:
    """The scenarios not run above, half a second each: the launch ends by itself, all 0."""
    loop = ros2.launch(f'scenario:={scenario}', 'duration:=0.5', name=scenario)
    rc, out = wait_end(loop)
    assert_clean_end(rc, out, LOOP)
    assert re.search(r'\[plant\]: finished: 500 steps', out), tail(out)
    assert re.search(r'\[monitor\]: (not )?converged: ', out), tail(out)
