"""The start of a node process: ``--params-file`` arguments and the one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from servo_ros.ros.process import one_line, param_files, start_node


def test_param_files_in_order() -> None:
    argv = ['x', '--ros-args', '--params-file', 'a.yaml', '-p', 'k:=1', '--params-file', 'b.yaml']
    assert param_files(argv) == ['a.yaml', 'b.yaml']
    assert param_files(['--params-file']) == ['']  # dangling: the loader names it
    assert param_files([]) == []


def test_one_line_keeps_the_first_line_or_the_type() -> None:
    assert one_line(ValueError('first\nsecond')) == 'first'
    assert one_line(KeyError()) == 'KeyError'


def test_bad_parameter_file_is_one_line_and_no_node(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text('controller: [1, 2]\n')  # not a ROS parameter file
    built: list[int] = []
    got = start_node(lambda: built.append(1), 'servo_ros x', ['--params-file', str(bad)])
    assert got is None and built == []  # refused before rclpy and the node
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('servo_ros x: error: ') and 'controller' in err[0]


@pytest.mark.ros
@pytest.mark.parametrize(
    ('text', 'ok', 'what'),
    [
        ('/**:\n  ros__parameters:\n    use_sim_time: true\n', True, ''),
        ('camera_driver:\n  ros__parameters:\n    fps: 30\n', True, ''),
        ('/**:\n  ros__parameters:\n    robot_name: t1\n', True, ''),
        ('/**/controller:\n  ros__parameters:\n    kgg: 1.0\n', False, "'kgg'"),
        ('/**/controller:\n  ros__parameters:\n    kg: -5.0\n', False, "'kg'"),
        ('controller:\n  ros__parameters:\n    initial_theta: 0.1\n', False, 'does not belong'),
        ('/**/plant:\n  ros__parameters:\n    kgg: 1.0\n', True, ''),  # another node's
    ],
)
def test_a_node_checks_its_own_sections_only(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    text: str,
    ok: bool,
    what: str,
) -> None:
    import rclpy

    from servo_ros.nodes.controller import ControllerNode

    f = tmp_path / 'p.yaml'
    f.write_text(text)
    args = ['controller', '--ros-args', '--params-file', str(f)]
    monkeypatch.setattr('sys.argv', args)  # a node process reads its own command line
    got = start_node(ControllerNode, 'servo_ros controller', args)
    try:
        err = capsys.readouterr().err.strip().splitlines()
        if ok:
            assert got is not None, err
        else:
            assert got is None
            assert len(err) == 1 and err[0].startswith('servo_ros controller: error: ')
            assert what in err[0]
    finally:
        if got is not None:
            got[0].destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
