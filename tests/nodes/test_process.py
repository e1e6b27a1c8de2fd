"""The start of a node process: ``--params-file`` arguments and the one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from servo_ros.nodes.process import one_line, param_files, start_node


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
    bad.write_text('controller:\n  ros__parameters:\n    kg: -5.0\n')
    built: list[int] = []
    got = start_node(lambda: built.append(1), 'servo_ros x', ['--params-file', str(bad)])
    assert got is None and built == []  # refused before rclpy and the node
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('servo_ros x: error: ') and "'kg'" in err[0]
