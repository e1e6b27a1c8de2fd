"""``ros2 node`` and ``ros2 topic`` against a running loop (lockstep, issue 9 item 5).

One loop for the module, started as a ROS user does (:func:`helpers.start_loop`), with a
long duration so that it runs while the tests query it; the last test stops it with Ctrl-C.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
import yaml

from .helpers import LOOP_NODES, Loop, Ros2, start_loop

pytestmark = [pytest.mark.ros, pytest.mark.ros2_tools, pytest.mark.slow, pytest.mark.timeout(1800)]

JS = 'sensor_msgs/msg/JointState'
TOPICS = {
    '/turntable/joint_states': JS,
    '/turntable/command': JS,
    '/controller/state': JS,
    '/reference': JS,
    '/reference/tracking': 'diagnostic_msgs/msg/DiagnosticStatus',
    '/monitor/lyapunov': JS,
    '/monitor/progress': 'std_msgs/msg/UInt64',
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
"""Every topic of a lockstep loop (docs/nodes.md, Topics) and its type."""
TRANSIENT_LOCAL = {'/reference', '/reference/tracking', '/monitor/progress'}


@pytest.fixture(scope='module')
def loop(ros2_module: Ros2) -> Iterator[Loop]:
    lp = start_loop(ros2_module, 'large_step', mode='lockstep')
    yield lp
    lp.stop()


def _sections(info: str) -> dict[str, dict[str, str]]:
    """``ros2 node info`` output: section -> {name: type}."""
    out: dict[str, dict[str, str]] = {}
    cur: dict[str, str] | None = None
    for line in info.splitlines():
        if line.startswith('  ') and line.strip().endswith(':') and ': ' not in line.strip():
            cur = out.setdefault(line.strip()[:-1], {})
        elif cur is not None and line.startswith('    ') and ': ' in line:
            name, typ = line.strip().split(': ', 1)
            cur[name] = typ
    return out


def test_ros2_node_list_shows_the_loop(ros2_module: Ros2, loop: Loop) -> None:
    got = ros2_module.wait_nodes([f'/{n}' for n in LOOP_NODES], alive=loop.check_alive)
    assert {f'/{n}' for n in LOOP_NODES} <= set(got)


@pytest.mark.parametrize(
    ('node', 'subs', 'pubs', 'services'),
    [
        (
            'controller',
            {'/turntable/joint_states': JS, '/reference': JS},
            {'/turntable/command': JS, '/controller/state': JS},
            {'/controller/set_parameters': 'rcl_interfaces/srv/SetParameters'},
        ),
        (
            'plant',
            {'/turntable/command': JS},
            {'/turntable/joint_states': JS, '/clock': 'rosgraph_msgs/msg/Clock'},
            {'/plant/start': 'std_srvs/srv/Trigger'},
        ),
        (
            'monitor',
            {'/controller/state': JS},
            {'/monitor/lyapunov': JS, '/monitor/progress': 'std_msgs/msg/UInt64'},
            {},
        ),
        ('reference', {'/clock': 'rosgraph_msgs/msg/Clock'}, {'/reference': JS}, {}),
    ],
)
def test_ros2_node_info(
    ros2_module: Ros2,
    loop: Loop,
    node: str,
    subs: dict[str, str],
    pubs: dict[str, str],
    services: dict[str, str],
) -> None:
    ros2_module.wait_nodes([f'/{node}'], alive=loop.check_alive)
    info = _sections(ros2_module.run('node', 'info', f'/{node}').stdout)
    assert subs.items() <= info['Subscribers'].items(), info['Subscribers']
    want_pubs = {**pubs, '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
    assert want_pubs.items() <= info['Publishers'].items(), info['Publishers']
    assert services.items() <= info['Service Servers'].items(), info['Service Servers']


def test_ros2_topic_list_with_types(ros2_module: Ros2, loop: Loop) -> None:
    def probe() -> dict[str, str] | None:
        res = ros2_module.run('topic', 'list', '-t', check=False)
        got = {}
        for line in res.stdout.splitlines():
            name, _, typ = line.partition(' ')
            got[name] = typ.strip('[]')
        return got if set(TOPICS) <= set(got) else None

    what = 'ros2 topic list -t to show the loop'
    got = ros2_module.wait_for(probe, what, alive=loop.check_alive)
    assert {k: got[k] for k in TOPICS} == TOPICS


def _echo_once(ros: Ros2, topic: str) -> dict[str, Any]:
    args = ['topic', 'echo', '--once', '--no-lost-messages', topic, TOPICS[topic]]
    if topic in TRANSIENT_LOCAL:  # the QoS of docs/nodes.md's table
        args += ['--qos-durability', 'transient_local', '--qos-reliability', 'reliable']
    out = ros.run(*args, timeout=120.0).stdout
    docs = [d for d in yaml.safe_load_all(out) if d is not None]
    assert docs, out
    return docs[0]


def _values(kv: list[dict[str, str]]) -> dict[str, str]:
    return {d['key']: d['value'] for d in kv}


def _check_joint_state(msg: dict[str, Any], names: list[str] | None = None) -> None:
    assert msg['header']['frame_id'] == 'turntable'
    if names is not None:
        assert msg['name'] == names


@pytest.mark.parametrize('topic', sorted(TOPICS))
def test_ros2_topic_echo_once(ros2_module: Ros2, loop: Loop, topic: str) -> None:
    msg = _echo_once(ros2_module, topic)
    if topic in ('/turntable/joint_states', '/reference'):
        _check_joint_state(msg, ['table'])
        assert len(msg['position']) == len(msg['velocity']) == len(msg['effort']) == 1
    elif topic == '/turntable/command':
        _check_joint_state(msg, ['table'])
        assert len(msg['effort']) == 1
    elif topic == '/controller/state':
        _check_joint_state(msg)
        assert {'u_amp', 'u1', 'u2', 'u_c', 'delta', 'drive'} <= set(msg['name'])
        assert len(msg['position']) == len(msg['name'])
    elif topic == '/monitor/lyapunov':  # frame_id '' (as docs/nodes.md says)
        assert {'V', 'dVdt_model', 'c_star', 'inside'} <= set(msg['name'])
        vals = dict(zip(msg['name'], msg['position'], strict=True))
        assert vals['V'] >= 0.0
        assert vals['c_star'] > 0.0
    elif topic == '/reference/tracking':
        assert msg['hardware_id'] == 'turntable'
        keys = set(_values(msg['values']))
        assert 'nu' in keys or 'error' in keys, keys
    elif topic == '/monitor/progress':
        assert msg['data'] >= 0
    elif topic == '/clock':
        assert msg['clock']['sec'] >= 0
    elif topic == '/diagnostics':
        names = {s['name'] for s in msg['status']}
        assert names and all(n.startswith('servo_ros/') for n in names), names
        for s in msg['status']:
            assert 'ready' in _values(s['values'])
    else:  # pragma: no cover - TOPICS and this test must agree
        pytest.fail(f'no check for {topic}')


def test_the_loop_advances_while_queried(ros2_module: Ros2, loop: Loop) -> None:
    """Two echoes of the table state in turn: the second is a later sample (stamps grow)."""
    first = _echo_once(ros2_module, '/turntable/joint_states')['header']['stamp']
    second = _echo_once(ros2_module, '/turntable/joint_states')['header']['stamp']
    ns = [s['sec'] * 10**9 + s['nanosec'] for s in (first, second)]
    assert ns[1] > ns[0] > 0


def test_ctrl_c_stops_the_loop(ros2_module: Ros2, loop: Loop) -> None:
    """SIGINT to the process group (Ctrl-C): every process exits 0, none is left."""
    codes = loop.stop()
    assert codes == [0] * len(codes), loop.output()[-4000:]
    assert not [p for p in ros2_module.processes() if 'ros2-daemon' not in p[1]]
