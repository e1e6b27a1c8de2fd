"""``servo-ros run`` end to end: real processes, own ROS domain, localhost discovery."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from servo_ros.cli.simulate_cmd import summarize
from servo_ros.core.config import load_scenario
from servo_ros.core.simulate import simulate
from tests.nodes.loop_helpers import GENEROUS_TIMEOUTS, assert_no_process_left, write

pytestmark = pytest.mark.ros

CLI = [sys.executable, '-m', 'servo_ros.cli.main']


def _env() -> dict[str, str]:
    return {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}


def test_large_step_converges_like_simulate(tmp_path: Path) -> None:
    extra = write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS)
    run_dir = tmp_path / 'run'
    p = subprocess.run(
        [*CLI, 'run', '--json', '--params-file', str(extra), '--run-dir', str(run_dir)],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=180,
    )
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    scn = load_scenario('large_step', extra_files=(extra,))
    tr = simulate(
        scn.loop, theta0=scn.theta0, omega0=scn.omega0, profile=scn.profile, duration=scn.duration
    )
    ref = summarize(scn.name, scn.loop, tr, scn)  # what `servo-ros simulate --json` prints
    for key in ('converged', 'settle_time_s', 'final_theta_rad', 'steps', 'max_V'):
        assert out[key] == ref[key], key
    assert out['converged'] is True and out['matches_simulate'] is True
    assert out['alarms'] == []
    assert out['steps_per_s'] > 0 and out['real_time_factor'] > 0
    assert {n['exit_code'] for n in out['nodes'].values()} == {0}
    assert_no_process_left(run_dir)


def test_ctrl_c_stops_every_node_cleanly(tmp_path: Path) -> None:
    run_dir = tmp_path / 'run'
    p = subprocess.Popen(
        [*CLI, 'run', '--duration', '600', '--run-dir', str(run_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    try:
        assert p.stdout is not None
        t_end = time.monotonic() + 90
        while time.monotonic() < t_end:  # the first live line: the loop is running
            line = p.stdout.readline()
            if line.startswith('  t =') or not line:
                break
        assert line.startswith('  t ='), p.stderr.read() if p.stderr else ''
        p.send_signal(signal.SIGINT)
        # communicate, not wait: both pipes are drained while the run stops (a CLI writing into
        # a full pipe would block and never exit); 120 s is a hang guard
        try:
            _, err = p.communicate(timeout=120)
        except subprocess.TimeoutExpired as e:
            raise AssertionError(f'no exit 120 s after SIGINT; stderr: {e.stderr!r}') from None
        rc = p.returncode
    finally:
        if p.poll() is None:
            p.kill()
    assert rc == 130, err
    assert_no_process_left(run_dir)
    # every node got the SIGINT itself (not a kill): it drained and wrote its summary
    for n in ('plant', 'controller', 'monitor', 'reference'):
        assert json.loads((run_dir / f'{n}.json').read_text())['node'] == n


def test_bad_parameter_file_is_one_line_and_status_2(tmp_path: Path) -> None:
    bad = write(tmp_path / 'bad.yaml', '/**:\n  ros__parameters:\n    kg: -1.0\n')
    p = subprocess.run(
        [*CLI, 'run', '--params-file', str(bad)],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=60,
    )
    assert p.returncode == 2
    assert p.stderr.count('\n') == 1 and "'kg'" in p.stderr and 'range' in p.stderr
    unknown = write(tmp_path / 'unknown.yaml', 'plant:\n  ros__parameters:\n    kgg: 1.0\n')
    p = subprocess.run(
        [*CLI, 'run', '--params-file', str(unknown)],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=60,
    )
    assert p.returncode == 2 and "'kgg'" in p.stderr and p.stderr.count('\n') == 1
    # a node started by hand validates its files the same way
    p = subprocess.run(
        [
            sys.executable,
            '-m',
            'servo_ros.nodes.controller',
            '--ros-args',
            '--params-file',
            str(bad),
        ],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=60,
    )
    assert p.returncode == 2 and p.stderr.count('\n') == 1 and "'kg'" in p.stderr
    # ... and a -p override outside the descriptor's range is refused by rclpy, in one line
    node = [sys.executable, '-m', 'servo_ros.nodes.controller', '--ros-args', '-p']
    for arg, word in (('kg:=-1.0', 'range'), ('kg:=fast', 'type')):
        p = subprocess.run([*node, arg], capture_output=True, text=True, env=_env(), timeout=60)
        assert p.returncode == 2 and p.stderr.count('\n') == 1 and word in p.stderr, p.stderr


def test_bag_option_records_the_run(tmp_path: Path) -> None:
    extra = write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS)
    bag = tmp_path / 'bag'
    p = subprocess.run(
        [*CLI, 'run', '--json', '--duration', '1', '--bag', str(bag), '--params-file', str(extra)],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=180,
    )
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out['nodes']['recorder']['exit_code'] == 0
    assert out['matches_simulate'] is True  # flow control keeps lockstep exact
    assert (bag / 'metadata.yaml').is_file()
