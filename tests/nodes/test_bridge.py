"""The Foxglove bridge in a live lockstep run, seen by an independent WebSocket client.

The client (``tests/nodes/foxglove_client.py``) is the ``websockets`` package speaking the
documented ``foxglove.sdk.v1`` protocol; the CDR is decoded with rosbags, not with our code.
"""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip('foxglove')
pytest.importorskip('websockets')

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from websockets import ConnectionClosed

from servo_ros.nodes.bridge import stamp_of
from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.run_options import RunOptions
from servo_ros.ros.summary import run_summary
from tests.nodes.foxglove_client import Client
from tests.nodes.loop_helpers import GENEROUS_TIMEOUTS, write

pytestmark = pytest.mark.ros

TOPICS = {1: '/monitor/lyapunov', 2: '/turntable/joint_states', 3: '/controller/state'}
BIG_BACKLOG = """\
bridge:
  ros__parameters:
    client_backlog: 200000
"""
TS = get_typestore(Stores.ROS2_JAZZY)


def test_stamp_of_reads_the_header_stamp() -> None:
    le = b'\x00\x01\x00\x00' + (3).to_bytes(4, 'little') + (5).to_bytes(4, 'little') + b'x'
    assert stamp_of(le) == 3_000_000_005
    assert stamp_of(b'\x00\x01\x00') == -1  # truncated: no stamp, no exception
    assert stamp_of(b'\x00\x01\x00\x00' + b'\xff' * 8) == -1  # negative seconds


def _bridge_port(lr: LoopRun) -> int:
    while True:
        st = lr.status.get('bridge')
        if st is not None and 'port' in st.values:
            return int(st.values['port'])
        lr.spin(0.05)


def _wait_status(lr: LoopRun, cond: Any, what: str, limit: float = 60.0) -> None:
    import time

    t_end = time.monotonic() + limit
    while not cond(lr.status.get('bridge')):
        assert time.monotonic() < t_end, f'bridge: no {what} ({lr.log_tail("bridge")})'
        lr.spin(0.05)


def _bag(bag: Path) -> dict[str, dict[int, Any]]:
    out: dict[str, dict[int, Any]] = {}
    with AnyReader([bag], default_typestore=TS) as r:
        for conn, _, raw in r.messages():
            if conn.topic in TOPICS.values():
                m = r.deserialize(raw, conn.msgtype)
                stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                out.setdefault(conn.topic, {})[stamp] = (
                    list(m.name),
                    [repr(x) for x in m.position.tolist()],
                )
    return out


def _run_opts(tmp_path: Path, duration: float) -> RunOptions:
    extra = (
        write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS),
        write(tmp_path / 'backlog.yaml', BIG_BACKLOG),
    )
    return RunOptions(
        scenario='large_step',
        duration=duration,
        extra_files=extra,
        run_dir=tmp_path / 'run',
        bag=tmp_path / 'bag',
        foxglove=0,
    )


def test_live_lockstep_run_equals_its_bag_and_simulate(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with LoopRun(_run_opts(tmp_path, 2.0)) as lr:
        port = _bridge_port(lr)
        cli = Client(port)
        assert set(TOPICS.values()) <= set(cli.channels)
        ch = cli.channels['/turntable/joint_states']
        assert (ch['encoding'], ch['schemaEncoding']) == ('cdr', 'ros2msg')
        assert ch['schemaName'] == 'sensor_msgs/msg/JointState'
        cli.subscribe(TOPICS)
        want = ','.join(sorted(TOPICS.values()))
        _wait_status(
            lr,
            lambda s: s and s.values.get('subscribed') == want and s.values['ready'] == 'true',
            'DDS subscriptions for the client',
        )
        # parameters: read, and an out-of-range set refused with the old value and a reason
        cli.send({'op': 'getParameters', 'parameterNames': ['/controller.kg'], 'id': 'g'})
        (kg,) = cli.reply('parameterValues', 'g')['parameters']
        assert kg['name'] == '/controller.kg' and kg['value'] > 0
        bad = [{'name': '/controller.kg', 'value': -1.0}]
        cli.send({'op': 'setParameters', 'parameters': bad, 'id': 's'})
        assert cli.reply('parameterValues', 's')['parameters'][0]['value'] == kg['value']
        cli.wait(
            lambda: any('refused' in m.get('message', '') for m in cli.json), 'refusal status'
        )
        # bad input: unknown node, wrong type, garbage; the bridge stays up
        cli.send({'op': 'setParameters', 'parameters': [{'name': '/nobody.x', 'value': 1}]})
        cli.send({'op': 'setParameters', 'parameters': [{'name': '/controller.kg', 'value': 'x'}]})
        cli.send(b'\x02\xff\xff\xff\xff')
        cli.send(b'not json')
        lr.wait_ready()
        # plant/start from Foxglove: the plant answers (it is running now)
        res_type = cli.services['/plant/start']['response']
        name = res_type['schemaName'].replace('/srv/', '/msg/')  # rosbags' name for it
        ts = get_typestore(Stores.ROS2_JAZZY)
        ts.register(get_types_from_msg(res_type['schema'], name))
        res = ts.deserialize_cdr(cli.call('/plant/start', 7, b'\x00\x01\x00\x00\x00'), name)
        assert res.success is True and res.message == 'running'
        # 100 connections come and go during the run, each subscribing to the table state
        stop = threading.Event()
        failed: list[Exception] = []

        def churn() -> None:
            for _ in range(100):
                if stop.is_set():
                    return
                try:
                    c = Client(port)
                    c.subscribe({1: '/turntable/joint_states'})
                    c.close()
                except (ConnectionError, OSError, ConnectionClosed) as exc:  # the bridge stops
                    if not lr.finished:
                        failed.append(exc)
                    return

        th = threading.Thread(target=churn)
        th.start()
        lr.wait_done()
        stop.set()
        th.join(60)
        cli.close()
        assert not failed, failed  # no connection refused during the run
    out = run_summary(lr)
    assert out['matches_simulate'] is True, out['alarms']
    bag = _bag(tmp_path / 'bag')
    for sid, topic in TOPICS.items():
        got = {}
        for log, cdr in cli.data.get(sid, []):
            m = TS.deserialize_cdr(cdr, 'sensor_msgs/msg/JointState')
            stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            assert log == stamp, topic  # log time = header stamp (sim time)
            got[stamp] = (list(m.name), [repr(x) for x in m.position.tolist()])
        assert got == bag[topic], f'{topic}: {len(got)} samples live, {len(bag[topic])} in the bag'
    summary = json.loads((lr.run_dir / 'bridge.json').read_text())
    assert summary['counters']['parameter_sets_refused'] >= 2
    assert summary['counters']['bad_requests'] >= 1
    assert summary['clients_max'] >= 1
    assert lr.exit_codes['bridge'] == 0


def test_a_gain_set_from_foxglove_reaches_the_loop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with LoopRun(_run_opts(tmp_path, 1.0)) as lr:
        cli = Client(_bridge_port(lr))
        cli.send({'op': 'getParameters', 'parameterNames': ['/controller.kg'], 'id': 'g'})
        (kg,) = cli.reply('parameterValues', 'g')['parameters']
        new = kg['value'] * 1.05
        cli.send(
            {
                'op': 'setParameters',
                'parameters': [{'name': '/controller.kg', 'value': new}],
                'id': 's',
            }
        )
        # the SDK parses JSON floats to within an ulp (serde_json without float_roundtrip)
        assert cli.reply('parameterValues', 's')['parameters'][0]['value'] == pytest.approx(new)
        cli.send({'op': 'getParameters', 'parameterNames': ['/controller.kg'], 'id': 'g2'})
        assert cli.reply('parameterValues', 'g2')['parameters'][0]['value'] == pytest.approx(new)
        cli.close()
        lr.wait_ready()
        lr.wait_done()
    ctl = json.loads((lr.run_dir / 'controller.json').read_text())
    assert ctl['counters'].get('parameter_changes') == 1
    # the loop ran with the new gain: not simulate's trajectory (which has the shipped kg)
    assert run_summary(lr)['matches_simulate'] is False


def test_bridge_refuses_a_half_tls_configuration(tmp_path: Path) -> None:
    import subprocess
    import sys

    from servo_ros.ros.domain import allocate_domain

    cert = write(tmp_path / 'cert.pem', 'not a certificate')
    did, lock = allocate_domain()
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': str(did)}
    with lock:
        p = subprocess.run(
            [sys.executable, '-m', 'servo_ros.nodes.bridge', '--ros-args', '-p',
             f'tls_cert:={cert}', '-p', 'foxglove_port:=0'],
            capture_output=True, text=True, env=env, timeout=120,
        )  # fmt: skip
    assert p.returncode == 2
    assert "'tls_cert' and 'tls_key'" in p.stderr


def _start_bridge(tmp_path: Path, *params: str) -> tuple[Any, int, list[str], Any]:
    """The bridge node on its own (no loop) with ``-p`` params: (process, port, log, lock)."""
    import subprocess
    import sys
    import time

    from servo_ros.ros.domain import allocate_domain

    did, lock = allocate_domain()
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': str(did)}
    argv = [sys.executable, '-m', 'servo_ros.nodes.bridge', '--ros-args', '-p', 'foxglove_port:=0']
    for p in params:
        argv += ['-p', p]
    proc = subprocess.Popen(argv, stderr=subprocess.PIPE, text=True, env=env)
    lines: list[str] = []

    def read() -> None:
        assert proc.stderr is not None
        lines.extend(iter(proc.stderr.readline, ''))

    threading.Thread(target=read, daemon=True).start()
    t_end = time.monotonic() + 120.0
    while time.monotonic() < t_end and proc.poll() is None:
        found = [ln for ln in list(lines) if 'Foxglove WebSocket server on port' in ln]
        if found:
            return proc, int(found[0].rsplit(' ', 1)[1]), lines, lock
        time.sleep(0.05)
    proc.kill()
    lock.close()
    pytest.fail(f'the bridge did not start its server: {"".join(lines)}')


def _stop_bridge(proc: Any, lock: Any) -> int:
    import signal

    proc.send_signal(signal.SIGINT)
    try:
        return int(proc.wait(timeout=60))
    finally:
        lock.close()


def test_bridge_serves_wss_with_the_given_certificate_and_only_that(tmp_path: Path) -> None:
    """``tls_cert``/``tls_key``: a client that trusts the certificate connects over wss://
    and sees the channels; plain ws:// and a client that does not trust it are refused."""
    import asyncio
    import shutil
    import ssl
    import subprocess

    import websockets

    openssl = shutil.which('openssl')
    assert openssl is not None, 'openssl (Debian: openssl) makes the test certificate'
    cert, key = tmp_path / 'cert.pem', tmp_path / 'key.pem'
    subprocess.run(
        [openssl, 'req', '-x509', '-newkey', 'rsa:2048', '-nodes', '-days', '1',
         '-keyout', str(key), '-out', str(cert), '-subj', '/CN=localhost',
         '-addext', 'subjectAltName=DNS:localhost,IP:127.0.0.1'],
        check=True, capture_output=True, timeout=60,
    )  # fmt: skip
    proc, port, log, lock = _start_bridge(tmp_path, f'tls_cert:={cert}', f'tls_key:={key}')
    try:
        cli = Client(port, tls=ssl.create_default_context(cafile=str(cert)))
        assert cli.info['op'] == 'serverInfo'
        assert set(TOPICS.values()) <= set(cli.channels)
        assert '/plant/start' in cli.services
        cli.close()

        async def refused(uri: str, ctx: ssl.SSLContext | None) -> BaseException | None:
            try:
                async with websockets.connect(
                    uri, subprotocols=['foxglove.sdk.v1'], ssl=ctx, open_timeout=20
                ):
                    return None
            except Exception as exc:  # what each client raises differs; any refusal counts
                return exc

        plain = asyncio.run(refused(f'ws://127.0.0.1:{port}', None))
        assert plain is not None, 'plain ws:// was accepted by a TLS server'
        untrusted = asyncio.run(refused(f'wss://localhost:{port}', ssl.create_default_context()))
        assert isinstance(untrusted, ssl.SSLCertVerificationError), untrusted
    finally:
        rc = _stop_bridge(proc, lock)
    assert rc == 0, ''.join(log)
    assert 'Traceback' not in ''.join(log)


def _listening(port: int) -> set[str]:
    """Local IPv4 addresses with a TCP socket listening on ``port`` (``/proc/net/tcp``)."""
    import socket
    import struct

    out = set()
    for line in Path('/proc/net/tcp').read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        addr, p = local.split(':')
        if int(p, 16) == port and state == '0A':  # TCP_LISTEN
            out.add(socket.inet_ntoa(struct.pack('<I', int(addr, 16))))
    return out


def test_bridge_binds_only_the_loopback_by_default(tmp_path: Path) -> None:
    proc, port, log, lock = _start_bridge(tmp_path)
    try:
        assert _listening(port) == {'127.0.0.1'}
    finally:
        rc = _stop_bridge(proc, lock)
    assert rc == 0, ''.join(log)
    assert 'not a loopback address' not in ''.join(log)


def test_bridge_warns_when_bound_beyond_the_loopback(tmp_path: Path) -> None:
    proc, port, log, lock = _start_bridge(tmp_path, 'foxglove_address:=0.0.0.0')
    try:
        assert _listening(port) == {'0.0.0.0'}
        cli = Client(port)  # 0.0.0.0 takes loopback connections too
        assert '/turntable/joint_states' in cli.channels
        cli.close()
    finally:
        rc = _stop_bridge(proc, lock)
    text = ''.join(log)
    assert rc == 0, text
    assert "foxglove_address '0.0.0.0' is not a loopback address" in text
    assert 'no authentication' in text


def test_huge_and_malformed_client_messages_do_not_take_the_bridge_down(tmp_path: Path) -> None:
    """A client that sends 64 MiB frames, unknown channels and malformed requests may be
    dropped, but the bridge keeps serving everyone else and exits 0."""
    import asyncio

    import websockets

    proc, port, log, lock = _start_bridge(tmp_path)

    async def abuse() -> None:
        try:
            async with websockets.connect(
                f'ws://127.0.0.1:{port}', subprotocols=['foxglove.sdk.v1'], max_size=None
            ) as ws:
                await ws.send(b'\x01' + b'\xff' * (64 << 20))  # a 64 MiB client message
                await ws.send('x' * (64 << 20))  # 64 MiB of not-JSON
                await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                    {'id': 1, 'channelId': 999999}]}))  # fmt: skip
                await ws.send(json.dumps({'op': 'unsubscribe', 'subscriptionIds': ['a']}))
                await ws.send(json.dumps({'op': 'getParameters', 'parameterNames': 5}))
                await ws.send(b'\x02' + b'\x00' * 3)  # a truncated service call
                await asyncio.sleep(0.5)
        except (websockets.ConnectionClosed, OSError):
            pass  # the server may drop such a client

    try:
        for _ in range(3):
            asyncio.run(abuse())
        cli = Client(port)  # still serving
        assert '/turntable/joint_states' in cli.channels
        cli.send({'op': 'getParameters', 'parameterNames': ['/bridge.client_backlog'], 'id': 'b'})
        assert cli.reply('parameterValues', 'b')['op'] == 'parameterValues'
        cli.close()
        assert proc.poll() is None, ''.join(log)
    finally:
        rc = _stop_bridge(proc, lock)
    assert rc == 0, ''.join(log)
    assert 'Traceback' not in ''.join(log)
