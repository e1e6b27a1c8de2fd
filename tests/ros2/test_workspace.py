"""The colcon-built package as the real ``ros2 pkg`` and ``ros2 interface`` see it."""

from __future__ import annotations

from pathlib import Path

import pytest

from servo_ros.core.schema import NODES

from .helpers import Ros2

pytestmark = [pytest.mark.ros, pytest.mark.ros2_tools, pytest.mark.timeout(1800)]


def test_colcon_build_installs_the_package(ros2_workspace: Path) -> None:
    share = ros2_workspace / 'install' / 'servo_ros' / 'share' / 'servo_ros'
    for rel in ('package.xml', 'config/servo_loop.yaml', 'launch/servo_loop.launch.py'):
        assert (share / rel).is_file(), rel
    assert sorted(p.name for p in (share / 'config' / 'scenarios').glob('*.yaml'))
    index = ros2_workspace / 'install' / 'servo_ros' / 'share' / 'ament_index'
    assert (index / 'resource_index' / 'packages' / 'servo_ros').is_file()


def test_ros2_pkg_prefix_and_executables(ros2: Ros2) -> None:
    prefix = ros2.run('pkg', 'prefix', 'servo_ros').stdout.strip()
    assert Path(prefix) == ros2.workspace / 'install' / 'servo_ros'
    exes = ros2.run('pkg', 'executables', 'servo_ros').stdout.split('\n')
    got = {line.split()[1] for line in exes if line.strip()}
    assert set(NODES) <= got, exes


def test_ros2_pkg_xml_is_the_project_package_xml(ros2: Ros2) -> None:
    xml = ros2.run('pkg', 'xml', 'servo_ros').stdout
    assert '<package format="3">' in xml
    assert '<name>servo_ros</name>' in xml


def test_ros2_interface_show_of_the_start_service(ros2: Ros2) -> None:
    out = ros2.run('interface', 'show', 'std_srvs/srv/Trigger').stdout
    assert 'bool success' in out
    assert 'string message' in out
