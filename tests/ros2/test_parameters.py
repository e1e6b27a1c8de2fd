"""Standard ROS parameter habits with the real tools: files, ``-p``, precedence, remaps, logs.

A node started by ``ros2 run`` with the shipped files, a user's robot-wide file and ``-p``
must show, through ``ros2 param get``, the value rcl's precedence gives each kind of key
(double, integer, bool, string, double array; rclpy's own ``use_sim_time``): ``-p`` and a
later file beat the shipped ``/**`` values, a node's own section beats ``-p`` (rcl's rule,
which is why the shipped file has no node sections), and other nodes' sections and keys are
left alone.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from .helpers import UNTIL_STOPPED, Ros2, tail

pytestmark = [pytest.mark.ros, pytest.mark.ros2_tools, pytest.mark.slow, pytest.mark.timeout(900)]

USER = """\
camera_driver:
  ros__parameters:
    fps: 30
    kg: -1.0
/**:
  ros__parameters:
    use_sim_time: true
    robot_name: turntable_1
    stale_timeout: 0.7
/**/controller:
  ros__parameters:
    integral_gain: 150.0
/**/reference:
  ros__parameters:
    profile: sines
    sines: [0.001, 0.5, 0.0, 0.0005, 1.5, 0.25]
"""


def shipped(ros: Ros2, scenario: str = 'large_step') -> list[str]:
    cfg = ros.share / 'config'
    return [
        '--params-file',
        str(cfg / 'servo_loop.yaml'),
        '--params-file',
        str(cfg / 'scenarios' / f'{scenario}.yaml'),
    ]


def param(ros: Ros2, node: str, name: str) -> str:
    """``ros2 param get NODE NAME``: the printed value."""
    out = ros.param('get', node, name).stdout.strip()
    m = re.fullmatch(r'\w+ (?:value is|values are): (.*)', out, re.S)
    assert m is not None, out
    return m.group(1)


def test_every_kind_of_override_reaches_the_node(ros2: Ros2, tmp_path: Path) -> None:
    user = tmp_path / 'robot.yaml'
    user.write_text(USER)
    over = ['-p', 'kg:=400.0', '-p', 'lead_stages:=4', '-p', 'computation_delay:=true']
    over += ['-p', 'discretization:=zoh', '-p', 'integral_gain:=180.0']
    ctl = ros2.stream(
        'run', 'servo_ros', 'controller', '--ros-args', *shipped(ros2), *over,
        '--params-file', str(user),
    )  # fmt: skip
    ref = ros2.stream(
        'run', 'servo_ros', 'reference', '--ros-args', *shipped(ros2), '--params-file', str(user)
    )
    try:
        ros2.wait_nodes(['/controller', '/reference'])
        assert param(ros2, '/controller', 'kg') == '400.0'  # -p beats the shipped /**
        assert param(ros2, '/controller', 'lead_stages') == '4'
        assert param(ros2, '/controller', 'computation_delay') == 'True'
        assert param(ros2, '/controller', 'discretization') == 'zoh'
        assert param(ros2, '/controller', 'stale_timeout') == '0.7'  # the later /** file
        assert param(ros2, '/controller', 'integral_gain') == '150.0'  # node section beats -p
        assert param(ros2, '/controller', 'use_sim_time') == 'True'  # rclpy's own
        assert param(ros2, '/controller', 'tau_pole') == '22.0'  # untouched: as shipped
        assert param(ros2, '/reference', 'profile') == 'sines'
        got = param(ros2, '/reference', 'sines')
        assert re.findall(r'[-0-9.e]+', got) == [
            '0.001',
            '0.5',
            '0.0',
            '0.0005',
            '1.5',
            '0.25',
        ], got
        listed = ros2.param('list', '/controller').stdout.split()
        assert 'robot_name' not in listed and 'fps' not in listed  # not ours: left alone
        assert 'not servo_ros parameters, left to other nodes: robot_name' in ctl.text
    finally:
        assert ctl.stop() == 0, tail(ctl.text)
        assert ref.stop() == 0, tail(ref.text)


def test_a_use_sim_time_file_starts_every_node(ros2: Ros2, tmp_path: Path) -> None:
    """The issue's reproducer: ``/**: use_sim_time: true`` was refused by our own loader."""
    f = tmp_path / 'sim.yaml'
    f.write_text('/**:\n  ros__parameters:\n    use_sim_time: true\n')
    names = ('controller', 'reference', 'monitor', 'plant')
    args = [
        *shipped(ros2),
        '--params-file',
        str(f),
        '-p',
        f'duration:={UNTIL_STOPPED!r}',
    ]  # still running
    procs = [ros2.stream('run', 'servo_ros', n, '--ros-args', *args) for n in names]
    try:
        ros2.wait_nodes([f'/{n}' for n in names])
        for n in names:
            assert param(ros2, f'/{n}', 'use_sim_time') == 'True'
    finally:
        for n, p in zip(names, procs, strict=True):
            assert p.stop() == 0, (n, tail(p.text))


def test_remapping_one_topic(ros2: Ros2) -> None:
    mon = ros2.stream(
        'run', 'servo_ros', 'monitor', '--ros-args', *shipped(ros2),
        '-r', 'monitor/lyapunov:=lyapunov_v',
    )  # fmt: skip

    def topics() -> list[str] | None:
        res = ros2.run('topic', 'list', check=False)
        names = res.stdout.split()
        return names if '/lyapunov_v' in names else None

    try:
        names = ros2.wait_for(topics, '/lyapunov_v in ros2 topic list')
        assert '/monitor/lyapunov' not in names
        assert '/monitor/progress' in names  # only the remapped one moved
    finally:
        assert mon.stop() == 0, tail(mon.text)


def test_log_level_debug_shows_what_the_nodes_wait_for(ros2: Ros2, tmp_path: Path) -> None:
    loop = ros2.launch('log_level:=debug', 'duration:=0.5', name='debug')
    rc = loop.procs[0].wait(timeout=600)
    out = loop.output()
    assert rc == 0, tail(out)
    assert re.search(r'\[DEBUG\] \[[0-9.]+\] \[monitor\]: certified region c\* = ', out), out
    assert re.search(r'\[DEBUG\] \[[0-9.]+\] \[plant\]: start waits: ', out), out
    assert '[rcl]' not in out  # our loggers only: rcl's and rmw's stay at their level
