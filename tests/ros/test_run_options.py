"""servo_ros.ros.run_options: the validated options of a run and the CPU layout."""

from __future__ import annotations

import pytest

from servo_ros.errors import ConfigError
from servo_ros.ros.run_options import CRITICAL_NODES, LOOP_NODES, RunOptions, cpu_layout

NAMES = ('controller', 'reference', 'monitor', 'plant', 'recorder')


def test_the_round_trip_shares_the_first_cpu_and_the_readers_get_the_rest() -> None:
    got = cpu_layout(NAMES, [3, 1, 2])
    assert {n: got[n] for n in CRITICAL_NODES} == {'plant': (1,), 'controller': (1,)}
    assert got['monitor'] == got['reference'] == got['recorder'] == (2, 3)
    assert set(got) == set(NAMES)


@pytest.mark.parametrize('cpus', [[], [0]])
def test_one_cpu_pins_nothing(cpus: list[int]) -> None:
    assert cpu_layout(NAMES, cpus) == {}


def test_the_container_is_not_pinned() -> None:
    assert cpu_layout(('container',), [0, 1]) == {}


@pytest.mark.parametrize(
    ('given', 'normal'), [('/', '/'), ('table1', '/table1'), ('/a/b/', '/a/b'), ('', '/')]
)
def test_a_namespace_is_made_absolute(given: str, normal: str) -> None:
    assert RunOptions(namespace=given).namespace == normal


@pytest.mark.parametrize(
    ('kw', 'what'),
    [
        ({'namespace': '1table'}, "--namespace '1table' is not a ROS namespace"),
        ({'namespace': 'a//b'}, "--namespace 'a//b' is not a ROS namespace"),
        ({'namespace': 'a-b'}, "--namespace 'a-b' is not a ROS namespace"),
        ({'foxglove': 70000}, '--foxglove 70000: not a TCP port (0..65535)'),
        ({'foxglove': -1}, '--foxglove -1: not a TCP port'),
        ({'foxglove': 8765, 'composed': True}, '--foxglove: not with --composed'),
        (
            {'nodes': ('controller', 'monitor')},
            "'nodes' = ('controller', 'monitor'): must include",
        ),
        ({'nodes': ('plant', 'bridge')}, "must include plant, known ('controller'"),
    ],
)
def test_bad_options_are_one_line_config_errors(kw: dict[str, object], what: str) -> None:
    with pytest.raises(ConfigError) as exc:
        RunOptions(**kw)  # type: ignore[arg-type]
    assert what in str(exc.value)
    assert '\n' not in str(exc.value)


def test_the_default_run_is_the_whole_loop() -> None:
    o = RunOptions()
    assert o.nodes == LOOP_NODES and 'plant' in o.nodes
    assert (o.scenario, o.realtime, o.composed, o.foxglove) == ('large_step', False, False, None)
