"""``servo-ros replay BAG --foxglove``: the bag served with playback controls, seen by an
independent client (``websockets`` and the documented protocol, tests/nodes/foxglove_client.py)
that decodes the CDR with rosbags.  No ROS graph: the bag is a simulated one.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip('foxglove')
pytest.importorskip('websockets')

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from servo_ros.bag.msgdefs import message_definition
from servo_ros.cli.main import main as cli_main
from tests.nodes.foxglove_client import PAUSE, PLAY, Client
from tests.offline.synth import write_simulated_bag

CLI = [sys.executable, '-m', 'servo_ros.cli.main']
TS = get_typestore(Stores.ROS2_JAZZY)
TOPICS = {1: '/monitor/lyapunov', 2: '/turntable/joint_states', 3: '/controller/state'}
SPAN_NS = 2_000_000_000
SEEK_NS = 1_200_000_000
SLOW, FAST = 0.25, 50.0


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_simulated_bag('large_step', tmp_path_factory.mktemp('fox'), 'A', duration=2.0)


def _stamp(m: Any) -> int:
    return int(m.header.stamp.sec) * 10**9 + int(m.header.stamp.nanosec)


@pytest.fixture(scope='module')
def recorded(bag: Path) -> dict[tuple[str, int], tuple[int, list[str], list[str]]]:
    """(topic, header stamp) -> (log time, names, positions), read with rosbags."""
    out = {}
    with AnyReader([bag], default_typestore=TS) as r:
        for conn, log, raw in r.messages():
            if conn.topic in TOPICS.values():
                m = r.deserialize(raw, conn.msgtype)
                out[conn.topic, _stamp(m)] = (log, list(m.name), [repr(x) for x in m.position])
    return out


@pytest.fixture
def server(bag: Path) -> Iterator[tuple[subprocess.Popen[str], int]]:
    p = subprocess.Popen(
        [*CLI, 'replay', str(bag), '--foxglove', '0', '--json'],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert p.stderr is not None
        line = p.stderr.readline()
        m = re.search(r'ws://127\.0\.0\.1:(\d+)', line)
        assert m, line + p.stderr.read()
        yield p, int(m[1])
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(30)


def _stop(p: subprocess.Popen[str]) -> dict[str, Any]:
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    return dict(json.loads(out))


def test_served_bag_equals_the_bag_and_follows_the_controls(
    server: tuple[subprocess.Popen[str], int],
    recorded: dict[tuple[str, int], tuple[int, list[str], list[str]]],
) -> None:
    proc, port = server
    cli = Client(port, services=False)
    assert {'playbackControl', 'time'} <= set(cli.info['capabilities'])
    assert cli.info['dataStartTime'] == {'sec': 0, 'nsec': 0}
    end = cli.info['dataEndTime']
    assert end['sec'] * 10**9 + end['nsec'] == SPAN_NS - 1_000_000  # the last sample
    for topic in TOPICS.values():  # the live bridge's channels: the bag layer's schema text
        ch = cli.channels[topic]
        assert (ch['encoding'], ch['schemaEncoding']) == ('cdr', 'ros2msg')
        assert ch['schema'] == message_definition(ch['schemaName']).text
    cli.subscribe(TOPICS)

    # paused at the start: nothing until Play; at 1/4 speed the bag time advances at most
    # a quarter of the wall time between the request and the pause (any load)
    w0 = time.monotonic()
    play = cli.playback('play', PLAY, SLOW)
    assert play.status == 'playing' and play.speed == SLOW
    assert play.received <= len(TOPICS)  # at most the first sample (t = 0) before the answer
    cli.wait(lambda: len(cli.data.get(2, [])) >= 50, '50 table states')
    pause = cli.playback('pause', PAUSE, SLOW)
    wall = time.monotonic() - w0
    assert pause.status == 'paused'
    assert 49e6 <= pause.current_time <= SLOW * wall * 1e9 + 1e6
    again = cli.playback('still', PAUSE, SLOW)  # a round trip after the pause
    assert again.current_time == pause.current_time

    # a bad speed is refused (the state keeps the old one); seek to 1.2 s at 50x
    bad = cli.playback('bad', PAUSE, -1.0)
    assert bad.speed == SLOW
    cli.wait(lambda: any('refused' in m.get('message', '') for m in cli.json), 'refusal')
    seek = cli.playback('seek', PLAY, FAST, seek=SEEK_NS)
    assert seek.did_seek and seek.speed == FAST and seek.current_time >= SEEK_NS
    last = SPAN_NS - 1_000_000
    cli.wait(lambda: any(log == last for log, _ in cli.data.get(2, [])), 'the last state')
    cli.wait(lambda: any(s.status == 'ended' for s in cli.states), 'the end of the bag')
    cli.close()
    summary = _stop(proc)

    # the states received: every one from 0 to where the pause stopped, none between the
    # pause and the seek time, every one from there to the end (data and control messages
    # travel apart, so this is checked on the whole set, not on the order)
    got = [log for log, _ in cli.data[2]]
    assert len(got) == len(set(got))
    h = 1_000_000
    upto = max(t for t in got if t < SEEK_NS)
    assert 49 * h <= upto <= pause.current_time
    assert sorted(got) == [*range(0, upto + h, h), *range(SEEK_NS, SPAN_NS, h)]
    for sub, log, cdr in cli.order:  # every value equals the bag's (decoded by rosbags)
        m = TS.deserialize_cdr(cdr, 'sensor_msgs/msg/JointState')
        rec_log, names, pos = recorded[TOPICS[sub], _stamp(m)]
        assert log == _stamp(m)  # log time = header stamp, as live
        assert (list(m.name), [repr(x) for x in m.position]) == (names, pos)  # NaN too
        assert rec_log == log  # this bag's log times are the stamps
    assert summary['seeks'] == 1 and summary['refused_requests'] == 1
    assert summary['requests'] == 5 and summary['status'] == 'ended'


def test_bad_foxglove_options_are_one_line_and_status_2(
    bag: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cases = [
        ([str(bag), '--foxglove', '0', '--open-loop'], '--open-loop'),
        ([str(bag), '--foxglove', '0', '--loop'], '--loop'),
        ([str(bag), '--foxglove', '0', '--rate', '5000'], 'rate'),
        ([str(bag), '--foxglove', '0', '--topics', '/nope'], '/nope'),
        ([str(bag), '--foxglove', '0', '--start-offset', '9'], 'beyond'),
        ([str(bag), '--foxglove', '70000'], '--foxglove'),
        ([str(bag), '--play'], '--play'),
    ]
    for argv, word in cases:
        try:
            rc = cli_main(['replay', *argv])
        except SystemExit as exc:  # refused by the option's own check
            rc = exc.code
        assert rc == 2, argv
        err = capsys.readouterr().err
        assert err.startswith('servo-ros replay: error:') and err.count('\n') == 1, err
        assert word in err, err
