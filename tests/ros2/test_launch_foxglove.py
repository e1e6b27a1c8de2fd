"""``ros2 launch servo_ros servo_loop.launch.py foxglove:=true``, seen by a Foxglove client.

The launch is the real one; the client is the independent one of the bridge tests
(``tests/nodes/foxglove_client.py``: the ``websockets`` package speaking the documented
``foxglove.sdk.v1`` protocol), and the CDR is decoded with rosbags.  A gain set from the
client is read back with the real ``ros2 param get``: the bridge forwards to the node's own
parameter service, so both tools see one parameter.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

pytest.importorskip('foxglove')
pytest.importorskip('websockets')

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from servo_ros.core.config import load_scenario
from servo_ros.core.signals import LYAPUNOV_NAMES, TABLE, controller_state_names
from tests.nodes.foxglove_client import Client

from .helpers import UNTIL_STOPPED, Ros2, tail
from .test_launch import LOOP, finished_cleanly, wait_end

pytestmark = [pytest.mark.ros, pytest.mark.ros2_tools, pytest.mark.slow, pytest.mark.timeout(1800)]

TOPICS = {1: '/turntable/joint_states', 2: '/monitor/lyapunov', 3: '/controller/state'}
TS = get_typestore(Stores.ROS2_JAZZY)
NAMES = {
    '/turntable/joint_states': (TABLE,),
    '/monitor/lyapunov': LYAPUNOV_NAMES,
    '/controller/state': controller_state_names(
        load_scenario('large_step').loop.derivative.lead_stages
    ),
}
SERVER = re.compile(r'\[bridge-\d+\] .*Foxglove WebSocket server on port (\d+)')


def _bag_bytes(bag: Path) -> dict[str, dict[int, bytes]]:
    """The recorded CDR of each topic, by header stamp [ns] (rosbags)."""
    out: dict[str, dict[int, bytes]] = {t: {} for t in TOPICS.values()}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in out]
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            out[conn.topic][m.header.stamp.sec * 10**9 + m.header.stamp.nanosec] = bytes(raw)
    return out


def _recorder_lost(bag: Path) -> dict[str, int]:
    """Samples published but not recorded, per topic: the recorder's own count (its
    ``sequence_gaps`` in its last status in the bag)."""
    from servo_ros.offline.checks import statuses_of
    from servo_ros.offline.record import load_run

    last = statuses_of(load_run(bag), 'recorder')[-1]['values']
    assert isinstance(last, dict)
    pre = 'sequence_gaps.'
    return {k.removeprefix(pre): int(v) for k, v in last.items() if k.startswith(pre)}


def _get_kg(cli: Client, rid: str) -> float:
    cli.send({'op': 'getParameters', 'parameterNames': ['/controller.kg'], 'id': rid})
    (kg,) = cli.reply('parameterValues', rid)['parameters']
    assert kg['name'] == '/controller.kg'
    return float(kg['value'])


def test_a_foxglove_client_watches_and_tunes_a_launched_loop(ros2: Ros2, tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    loop = ros2.launch(
        'foxglove:=true',
        'foxglove_port:=0',
        'mode:=realtime',
        f'duration:={UNTIL_STOPPED!r}',  # ended by Ctrl-C once the client is done
        f'bag:={bag}',
        name='foxglove',
    )
    port = ros2.wait_for(
        lambda: (lambda m: int(m.group(1)) if m else None)(SERVER.search(loop.output())),
        'the bridge to report its port',
        alive=loop.check_alive,
    )
    cli = Client(port)
    try:
        assert set(TOPICS.values()) <= set(cli.channels)
        cli.subscribe(TOPICS)
        cli.wait(lambda: all(len(cli.data.get(i, ())) >= 20 for i in TOPICS), 'samples')

        # a gain set from Foxglove is the node's parameter: ros2 param get reads it back
        kg = _get_kg(cli, 'g0')
        new = round(kg * 1.02, 6)
        cli.send(
            {
                'op': 'setParameters',
                'parameters': [{'name': '/controller.kg', 'value': new}],
                'id': 's1',
            }
        )
        assert cli.reply('parameterValues', 's1')['parameters'][0]['value'] == pytest.approx(new)
        ros2.wait_nodes(['/controller'], alive=loop.check_alive)  # the ros2 daemon's graph
        got = ros2.param('get', '/controller', 'kg').stdout
        assert float(got.split(':')[1]) == pytest.approx(new), got

        # out of range: refused by the node's own validation, the old value stays
        bad = [{'name': '/controller.kg', 'value': -1.0}]
        cli.send({'op': 'setParameters', 'parameters': bad, 'id': 's2'})
        assert cli.reply('parameterValues', 's2')['parameters'][0]['value'] == pytest.approx(new)
        cli.wait(
            lambda: any('refused' in m.get('message', '') for m in cli.json), 'refusal status'
        )
        got = ros2.param('get', '/controller', 'kg').stdout
        assert float(got.split(':')[1]) == pytest.approx(new), got

        # /plant/start from Foxglove: the running plant answers
        res_type = cli.services['/plant/start']['response']
        name = res_type['schemaName'].replace('/srv/', '/msg/')  # rosbags' name for it
        ts = get_typestore(Stores.ROS2_JAZZY)
        ts.register(get_types_from_msg(res_type['schema'], name))
        res = ts.deserialize_cdr(cli.call('/plant/start', 7, b'\x00\x01\x00\x00\x00'), name)
        assert res.success is True, res
    finally:
        cli.close()
        codes = loop.stop()  # Ctrl-C, as a user ends a live session
    out = loop.output()
    assert codes == [0], tail(out)
    assert 'process has died' not in out, tail(out)
    assert finished_cleanly(out) == {*LOOP, 'recorder', 'bridge'}, tail(out)

    # what the client received is what the recorder wrote, byte for byte, stamp for stamp;
    # a real-time recorder starved for over a second (a heavily loaded machine) loses
    # samples, and then it says so: a sample missing from the bag must be one it counted
    recorded = _bag_bytes(bag)
    lost = _recorder_lost(bag)
    for sid, topic in TOPICS.items():
        live = cli.data[sid]
        both = [(log, cdr) for log, cdr in live if log in recorded[topic]]
        assert len(both) >= 20, (topic, len(live), lost)
        for log, cdr in both:
            assert recorded[topic][log] == cdr, (topic, log, tail(out))
        assert len(live) - len(both) <= lost.get(topic, 0), (topic, lost, tail(out))
        # and it decodes (rosbags) to the signals the interface names
        m = TS.deserialize_cdr(live[-1][1], 'sensor_msgs/msg/JointState')
        assert tuple(m.name) == NAMES[topic], topic
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == live[-1][0]


def test_foxglove_without_the_sdk_is_one_line_before_anything_starts(
    ros2: Ros2, tmp_path: Path
) -> None:
    """A ROS user without ``foxglove-sdk``: the launch says what to install, starts nothing."""
    hide = tmp_path / 'no_sdk' / 'foxglove'
    hide.mkdir(parents=True)  # what Python raises for a package that is not installed
    (hide / '__init__.py').write_text(
        "raise ModuleNotFoundError(\"No module named 'foxglove'\", name='foxglove')\n"
    )
    path = os.pathsep.join([str(hide.parent), ros2.env.get('PYTHONPATH', '')])
    loop = ros2.launch('foxglove:=true', name='no_sdk', env={'PYTHONPATH': path})
    rc, out = wait_end(loop)
    assert rc != 0, tail(out)
    assert "launch argument foxglove:=true needs the Python package 'foxglove-sdk'" in out
    assert "pip install 'foxglove-sdk" in out, tail(out)
    assert 'Traceback' not in out, tail(out)
    assert 'process started' not in out, tail(out)  # no node was started
    assert [p for p in ros2.processes() if 'ros2cli.daemon' not in p[1]] == []

    # ros2 run servo_ros bridge the same way: one line, status 2
    env = {**ros2.env, 'PYTHONPATH': path}
    p = subprocess.run(
        [ros2.exe, 'run', 'servo_ros', 'bridge'],
        env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().splitlines() == [
        "servo_ros bridge: error: the bridge node needs the Python package 'foxglove-sdk', "
        "which is not installed here: pip install 'foxglove-sdk>=0.30,<0.31' (or the "
        "project's [foxglove] extra)"
    ], p.stderr
