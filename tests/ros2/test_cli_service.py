"""``ros2 service`` on the plant's start service (std_srvs/Trigger, issue 9 item 5)."""

from __future__ import annotations

import re

import pytest

from .helpers import Ros2, start_loop

pytestmark = [pytest.mark.ros, pytest.mark.ros2_tools, pytest.mark.slow, pytest.mark.timeout(1800)]

RESPONSE = re.compile(r"std_srvs\.srv\.Trigger_Response\(success=(True|False), message='(.*)'\)")
TRIGGER = 'std_srvs/srv/Trigger'


def _call_start(ros: Ros2, name: str = '/plant/start') -> tuple[bool, str]:
    out = ros.run('service', 'call', name, TRIGGER, timeout=120.0).stdout
    m = RESPONSE.search(out)
    assert m is not None, out
    return m.group(1) == 'True', m.group(2)


def _service_types(ros: Ros2) -> dict[str, str]:
    out = ros.run('service', 'list', '-t', check=False).stdout
    return {n: t.strip('[]') for n, _, t in (line.partition(' ') for line in out.splitlines())}


def test_ros2_service_call_start_on_a_running_loop(ros2: Ros2) -> None:
    loop = start_loop(ros2, 'large_step', mode='lockstep')
    types = ros2.wait_for(
        lambda: (lambda t: t if '/plant/start' in t else None)(_service_types(ros2)),
        'ros2 service list -t to show /plant/start',
        alive=loop.check_alive,
    )
    assert types['/plant/start'] == TRIGGER
    assert _call_start(ros2) == (True, 'running')
    loop.check_alive()
    assert loop.stop() == [0] * len(loop.procs), loop.output()[-4000:]


def test_ros2_service_call_start_in_a_namespace(ros2: Ros2) -> None:
    """``namespace:=table1`` moves the service with the loop: ``/table1/plant/start``."""
    loop = start_loop(ros2, 'large_step', mode='lockstep', namespace='table1')
    nodes = ros2.wait_nodes(['/table1/plant', '/table1/controller'], alive=loop.check_alive)
    assert '/plant' not in nodes
    types = ros2.wait_for(
        lambda: (lambda t: t if '/table1/plant/start' in t else None)(_service_types(ros2)),
        'ros2 service list -t to show /table1/plant/start',
        alive=loop.check_alive,
    )
    assert types['/table1/plant/start'] == TRIGGER
    assert '/plant/start' not in types
    assert _call_start(ros2, '/table1/plant/start') == (True, 'running')
    assert loop.stop() == [0] * len(loop.procs), loop.output()[-4000:]


def test_ros2_service_call_start_refused_while_the_loop_is_incomplete(ros2: Ros2) -> None:
    """The plant alone: the start is refused, with what it waits for."""
    plant = ros2.run_loop('large_step', mode='lockstep', nodes=('plant',), name='plant')
    ros2.wait_nodes(['/plant'], alive=plant.check_alive)
    ok, message = _call_start(ros2)
    assert not ok
    assert message.startswith('waiting: '), message
    assert 'turntable/command' in message, message
    plant.check_alive()
    assert plant.stop() == [0], plant.output()[-4000:]
