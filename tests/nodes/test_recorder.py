"""The recorder node: real processes, raw CDR in, bags that rosbags and mcap read back.

Every test has its own ROS domain (``allocate_domain``: locked against every other servo_ros
run and test on this machine) and discovery limited to localhost.  The recorder runs as
``python -m servo_ros.nodes.recorder`` without ``_ROS_WHEELS_BOOTSTRAP_COMPLETE``, so the ROS
wheels' bootstrapper re-executes the interpreter first; the pid the recorder reports must be
the pid that was spawned (execve keeps it), which is what the signal tests signal.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import rclpy
import yaml
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String, UInt64

from servo_ros.bag import BagWriter
from servo_ros.cli.main import main as cli_main
from servo_ros.errors import BagError
from servo_ros.ros.domain import allocate_domain
from servo_ros.ros.spinning import StopFlag, spin_nodes

pytestmark = pytest.mark.ros

JS, CLK, DIAG = '/turntable/joint_states', '/clock', '/diagnostics'
TRACKING, PROGRESS = '/reference/tracking', '/recorder/progress'
MS = 1_000_000
RELIABLE = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE
)
LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
SPIN = 0.01  # constant spin_once timeout (rclpy rebuilds its callback iterator on a new one)


# -- fixtures and helpers ------------------------------------------------------------------
@pytest.fixture
def domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A ROS domain id no other servo_ros run or test on this machine holds.

    Also limits the discovery of this process's own contexts to localhost.
    """
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    did, lock = allocate_domain()
    try:
        yield did
    finally:
        lock.close()


def ros_env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)  # the child re-execs itself, like a shell
    env.pop('SERVO_ROS_RUN_DIR', None)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return env


class RecorderProcess:
    """``python -m servo_ros.nodes.recorder`` with stderr captured to a file."""

    def __init__(self, tmp: Path, domain: int, bag: Path, *params: str) -> None:
        self.err_path = tmp / f'recorder-{time.monotonic_ns()}.err'
        args = ['-p', f'bag_path:={bag}']
        for p in params:
            args += ['-p', p]
        with open(self.err_path, 'wb') as err:
            self.proc = subprocess.Popen(
                [sys.executable, '-m', 'servo_ros.nodes.recorder', '--ros-args', *args],
                env=ros_env(domain),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=err,
            )

    @property
    def stderr(self) -> str:
        return self.err_path.read_text()

    def wait(self, timeout: float = 120.0) -> int:  # a hang bound: 5 start at once
        return self.proc.wait(timeout)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)


@contextlib.contextmanager
def recorder(tmp: Path, domain: int, bag: Path, *params: str) -> Iterator[RecorderProcess]:
    r = RecorderProcess(tmp, domain, bag, *params)
    try:
        yield r
    finally:
        r.kill()


class Peer:
    """An rclpy node of the test in its own context: publishes, and listens to the recorder."""

    def __init__(self, domain: int) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(
            context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO
        )
        self.node = rclpy.create_node('peer', context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        n = self.node
        self.js = n.create_publisher(JointState, JS, RELIABLE)
        self.clock = n.create_publisher(Clock, CLK, RELIABLE)
        self.diag = n.create_publisher(DiagnosticArray, DIAG, RELIABLE)
        self.progress = 0
        self.status: dict[str, str] = {}
        n.create_subscription(UInt64, PROGRESS, self._on_progress, LATCHED)
        n.create_subscription(DiagnosticArray, DIAG, self._on_diag, RELIABLE)

    def _on_progress(self, m: UInt64) -> None:
        self.progress = m.data

    def _on_diag(self, m: DiagnosticArray) -> None:
        for s in m.status:
            if s.name == 'servo_ros/recorder':
                self.status = {kv.key: kv.value for kv in s.values}
                self.status['_message'] = s.message

    def spin_until(self, cond: Callable[[], bool], timeout: float, what: str) -> None:
        t_end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > t_end:
                pytest.fail(f'timed out after {timeout} s waiting for {what}')
            self.ex.spin_once(timeout_sec=SPIN)

    def wait_for_recorder(
        self, proc: RecorderProcess | None = None, timeout: float = 15.0
    ) -> None:
        pubs = (self.js, self.clock, self.diag)

        def up() -> bool:
            if proc is not None and proc.proc.poll() is not None:
                pytest.fail(f'recorder exited early: {proc.stderr}')
            matched = all(p.get_subscription_count() >= 1 for p in pubs)
            return matched and self.status.get('ready') == 'true'

        self.spin_until(up, timeout, 'the recorder to come up')

    def publish_steps(self, first: int, last: int) -> None:
        """Steps first..last: /clock = k ms, JointState stamped k ms, diagnostics every 10th."""
        js = JointState(name=['table'], velocity=[0.0], effort=[0.0])
        for k in range(first, last + 1):
            stamp = Time(sec=k // 1000, nanosec=(k % 1000) * MS)
            self.clock.publish(Clock(clock=stamp))
            js.header.stamp = stamp
            js.position = [0.001 * k]
            self.js.publish(js)
            if k % 10 == 0:
                st = DiagnosticStatus(name='peer', hardware_id='peer', message=f'step {k}')
                st.values = [KeyValue(key='k', value=str(k))]
                self.diag.publish(DiagnosticArray(header=js.header, status=[st]))
            if k % 25 == 0:
                self.ex.spin_once(timeout_sec=0.0)

    def close(self) -> None:
        self.ex.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def peer(domain: int) -> Iterator[Peer]:
    p = Peer(domain)
    try:
        yield p
    finally:
        p.close()


def read_rosbags(bag: Path) -> tuple[Counter[str], dict[str, list[tuple[int, object]]]]:
    """Counts per topic and (log time, decoded message) per topic; every message decoded."""
    counts: Counter[str] = Counter()
    decoded: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([bag]) as r:
        for conn, t, raw in r.messages():
            msg = r.deserialize(raw, conn.msgtype)
            counts[conn.topic] += 1
            decoded.setdefault(conn.topic, []).append((t, msg))
        assert r.message_count == sum(counts.values())
    return counts, decoded


def read_mcap(bag: Path) -> tuple[Counter[str], list[tuple[str, int, int]]]:
    """Counts per topic from mcap + mcap_ros2 (every message decoded); (topic, log, publish)."""
    counts: Counter[str] = Counter()
    times = []
    (path,) = bag.glob('*.mcap')
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, ros_msg in reader.iter_decoded_messages():
            assert ros_msg is not None
            counts[channel.topic] += 1
            times.append((channel.topic, message.log_time, message.publish_time))
    return counts, times


def peer_diagnostics(decoded: dict[str, list[tuple[int, object]]]) -> int:
    return sum(
        1
        for _, m in decoded.get(DIAG, [])
        if any(s.name == 'peer' for s in m.status)  # type: ignore[attr-defined]
    )


# -- signals finalise the bag --------------------------------------------------------------
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signal_finalises_a_complete_bag(
    tmp_path: Path, domain: int, peer: Peer, sig: signal.Signals
) -> None:
    n = 400
    bag = tmp_path / 'run'
    with recorder(tmp_path, domain, bag, 'use_sim_time:=true', 'chunk_size:=4096') as rec:
        peer.wait_for_recorder(rec)
        # the signal goes to the pid we spawned: the node must run in that very process
        assert int(peer.status['pid']) == rec.proc.pid
        wall0 = time.time_ns()
        peer.publish_steps(1, n)
        wall1 = time.time_ns()
        # progress = publication sequence number of the newest recorded joint state
        peer.spin_until(lambda: peer.progress >= n, 10.0, 'the recorder progress')
        assert peer.progress == n
        rec.proc.send_signal(sig)
        assert rec.wait() == 0, rec.stderr
    last = rec.stderr.strip().splitlines()[-1]
    counts, decoded = read_rosbags(bag)
    assert last == f'servo_ros recorder: {sig.name}: bag {bag} closed ({counts.total()} messages)'
    assert counts[JS] == n and counts[CLK] == n
    assert peer_diagnostics(decoded) == n // 10
    # samples in order and intact: the k-th joint state carries position 0.001 k
    positions = [m.position[0] for _, m in decoded[JS]]  # type: ignore[attr-defined]
    assert positions == pytest.approx([0.001 * k for k in range(1, n + 1)], abs=1e-12)
    # log time = the recorder's sim clock (/clock, k ms): inside [0, n ms], never backwards
    for topic in (JS, CLK):
        logs = [t for t, _ in decoded[topic]]
        assert logs == sorted(logs)
        assert logs[0] >= 0 and logs[-1] <= n * MS
    assert decoded[JS][-1][0] > 0

    mcap_counts, times = read_mcap(bag)
    assert mcap_counts == counts
    # publish time = the source timestamp: the peer's wall clock while it was publishing
    pubs = [p for topic, _, p in times if topic in (JS, CLK)]
    assert len(pubs) == 2 * n
    assert all(wall0 <= p <= wall1 for p in pubs)

    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9
    assert meta['message_count'] == sum(counts.values())
    per_topic = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    assert per_topic[JS]['message_count'] == n
    qos = per_topic[JS]['topic_metadata']['offered_qos_profiles']
    assert [q['reliability'] for q in qos] == ['reliable']
    assert meta['custom_data']['servo_ros.use_sim_time'] == 'true'


def test_a_second_signal_during_the_drain_still_leaves_a_valid_bag(
    tmp_path: Path, domain: int, peer: Peer
) -> None:
    bag = tmp_path / 'twice'
    with recorder(tmp_path, domain, bag) as rec:
        peer.wait_for_recorder(rec)
        peer.publish_steps(1, 50)
        peer.spin_until(lambda: peer.progress >= 50, 10.0, 'the recorder progress')
        rec.proc.send_signal(signal.SIGTERM)
        rec.proc.send_signal(signal.SIGINT)
        rc = rec.wait()
    # either both arrived before the spin loop looked (clean stop), or the second one made
    # the process exit (128 + signal number) from the drain, whose finally still closed the bag
    assert rc in (0, 128 + signal.SIGINT, 128 + signal.SIGTERM), rec.stderr
    assert f'bag {bag} closed (' in rec.stderr.strip().splitlines()[-1]
    counts, _ = read_rosbags(bag)
    assert counts[JS] == 50


# -- crash and recover ---------------------------------------------------------------------
def test_sigkill_mid_run_then_recover_keeps_the_closed_chunks(
    tmp_path: Path, domain: int, peer: Peer, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / 'crash'
    n1, n2 = 300, 200
    with recorder(tmp_path, domain, bag, 'chunk_interval:=0.05') as rec:
        peer.wait_for_recorder(rec)
        peer.publish_steps(1, n1)
        peer.spin_until(lambda: peer.progress >= n1, 10.0, 'the recorder progress')

        def all_flushed() -> bool:
            s = peer.status
            return s.get(f'messages.{JS}') == str(n1) and s.get('messages_flushed') == s.get(
                'count.recorded'
            )

        # chunk_interval 0.05 s + tick period 0.2 s: the first n1 steps reach the file
        peer.spin_until(all_flushed, 5.0, 'the chunks to be closed')
        flushed = int(peer.status['messages_flushed'])
        peer.publish_steps(n1 + 1, n1 + n2)  # ... and die in the middle of these
        rec.proc.send_signal(signal.SIGKILL)
        assert rec.wait() == -signal.SIGKILL
    # the killed bag has no summary: info refuses it with one line and points to recover
    assert cli_main(['bag', 'info', str(bag)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and 'recover' in err

    assert cli_main(['bag', 'recover', str(bag), '--json']) == 0
    res = json.loads(capsys.readouterr().out)
    assert res['rewritten'] is True
    assert res['message_count'] >= flushed
    assert n1 <= res['kept'][JS] <= n1 + n2
    counts, decoded = read_rosbags(bag)
    assert dict(counts) == res['kept']
    mcap_counts, _ = read_mcap(bag)
    assert mcap_counts == counts
    positions = [m.position[0] for _, m in decoded[JS]]  # type: ignore[attr-defined]
    assert positions == pytest.approx([0.001 * k for k in range(1, len(positions) + 1)])


# -- safe paths ----------------------------------------------------------------------------
def test_refusals_are_one_line_errors_at_startup(tmp_path: Path, domain: int) -> None:
    parent = tmp_path / 'runs'
    parent.mkdir()
    with BagWriter(parent, 'old') as w:
        w.add_topic(JS, 'sensor_msgs/msg/JointState')
    old = {p.name: p.read_bytes() for p in (parent / 'old').iterdir()}
    outside = tmp_path / 'elsewhere'
    outside.mkdir()
    (parent / 'link').symlink_to(outside, target_is_directory=True)
    cases = {
        'exists': (parent / 'old', 'already exists'),
        'symlink': (parent / 'link', 'outside the parent directory'),
        'dotdot': (parent / 'sub' / '..', 'outside the parent directory'),
        'empty': ("''", "'bag_path'"),
        'chunk': (parent / 'new', 'chunk_size out of range'),
    }
    procs = {}
    for key, (path, _) in cases.items():
        extra = ('chunk_size:=10',) if key == 'chunk' else ()
        procs[key] = RecorderProcess(tmp_path, domain, path, *extra)  # type: ignore[arg-type]
    for key, (_, text) in cases.items():
        r = procs[key]
        try:
            assert r.wait() == 2, (key, r.stderr)
        finally:
            r.kill()
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1, (key, lines)
        assert lines[0].startswith('servo_ros recorder: error: ')
        assert text in lines[0], (key, lines[0])
    # nothing was touched
    assert {p.name: p.read_bytes() for p in (parent / 'old').iterdir()} == old
    assert list(outside.iterdir()) == []
    assert not (parent / 'new').exists()


# -- sim time: the log times never go back --------------------------------------------------
def test_a_clock_that_goes_back_never_moves_the_log_time_back(
    tmp_path: Path, domain: int, peer: Peer
) -> None:
    """Steps 1..200 ms, one /clock of 0 (refused), then a source restarted at 0 ms that
    advances steadily: refused until the clock watch adopts it (RESYNC_COUNT values over
    RESYNC_S), after which the node clock is behind the log times already written -- held."""
    from servo_ros.ros.clockwatch import RESYNC_COUNT, RESYNC_S

    bag = tmp_path / 'back'
    with recorder(tmp_path, domain, bag, 'use_sim_time:=true') as rec:
        peer.wait_for_recorder(rec)
        peer.publish_steps(1, 200)
        peer.spin_until(lambda: peer.progress >= 200, 10.0, 'the recorder progress')
        peer.clock.publish(Clock(clock=Time(sec=0)))
        peer.spin_until(
            lambda: peer.status.get('count.rejected.clock_past', '0') != '0', 10.0, 'a refusal'
        )
        n = RESYNC_COUNT + 50
        for k in range(1, n + 1):  # (1.5 RESYNC_S) / n apart
            peer.publish_steps(k, k)
            t_end = time.monotonic() + 1.5 * RESYNC_S / n
            while time.monotonic() < t_end:
                peer.ex.spin_once(timeout_sec=0.001)
        peer.spin_until(lambda: peer.progress >= 200 + n, 10.0, 'the recorder progress')
        rec.proc.send_signal(signal.SIGINT)
        assert rec.wait() == 0, rec.stderr
    _, times = read_mcap(bag)
    logs = [t for _, t, _ in times]
    assert logs == sorted(logs)  # file order = log-time order
    _, decoded = read_rosbags(bag)
    last = [
        {kv.key: kv.value for kv in st.values}
        for _, m in decoded[DIAG]
        for st in m.status  # type: ignore[attr-defined]
        if st.name == 'servo_ros/recorder'
    ][-1]  # written into the bag by the recorder at the close
    assert last['count.clock_resyncs'] == '1'
    assert int(last['count.rejected.clock_past']) >= 2  # the 0 and the restarted source
    assert int(last['count.log_time_held']) >= 1
    assert 'sequence_gaps./turntable/joint_states' not in last  # one writer, nothing lost


# -- in-process (as the composed container runs it) -----------------------------------------
def test_in_process_recorder_on_a_shared_executor(tmp_path: Path, domain: int) -> None:
    from rclpy.experimental import EventsExecutor

    from servo_ros.nodes.recorder import Recorder

    with BagWriter(tmp_path, 'bag'):
        pass  # an old bag: overwrite:=true replaces it
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node('peer_in_process', context=ctx)
        # published before the recorder exists: only a transient-local subscription gets it
        track = node.create_publisher(DiagnosticStatus, TRACKING, LATCHED)
        track.publish(DiagnosticStatus(name='tracking', message='bound'))
        js = node.create_publisher(JointState, JS, RELIABLE)
        cli = ['--ros-args', '-p', f'bag_path:={tmp_path / "bag"}', '-p', 'overwrite:=true']
        rec = Recorder(context=ctx, cli_args=cli, discover=True)
        extra = node.create_publisher(String, '/extra/text', RELIABLE)  # found by discovery
        with pytest.raises(BagError, match='already exists'):
            Recorder(context=ctx, cli_args=cli[:-2])
        # best effort, after the recorder subscribed: its reliable request is incompatible
        # until the graph check adapts it
        clock = node.create_publisher(
            Clock, CLK, QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        )
        ex = EventsExecutor(context=ctx)
        ex.add_node(node)
        ex.add_node(rec)

        def spin_until(cond: Callable[[], bool], what: str) -> None:
            t_end = time.monotonic() + 10.0

            def done() -> bool:
                assert time.monotonic() < t_end, f'timed out waiting for {what}'
                return cond()

            spin_nodes([rec], ex, StopFlag(), until=done)

        spin_until(lambda: js.get_subscription_count() >= 1, 'the match')
        spin_until(lambda: rec.counters.get('resubscriptions', 0) >= 1, 'the QoS adaptation')
        spin_until(lambda: clock.get_subscription_count() >= 1, 'the best-effort match')
        spin_until(lambda: extra.get_subscription_count() >= 1, 'the discovered topic')
        extra.publish(String(data='hello'))
        for k in range(1, 101):
            js.publish(JointState(name=['table'], position=[float(k)]))
            clock.publish(Clock(clock=Time(sec=k)))
            time.sleep(0.0005)  # best effort: do not overrun the history of depth 10
        spin_until(lambda: rec.counts.get(JS, 0) >= 100, 'the recording')
        spin_until(lambda: rec.counts.get(CLK, 0) >= 1, 'a best-effort clock')
        spin_until(lambda: rec.counts.get('/extra/text', 0) >= 1, 'the discovered topic')
        level, _, values = rec.health()
        assert level == 0 and values['messages./turntable/joint_states'] == 100
        rec.finish()
        rec.finish()  # idempotent
        assert rec.health()[1].startswith('recorded ')
        ex.shutdown(timeout_sec=0.5)
        rec.destroy_node()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    counts, decoded = read_rosbags(tmp_path / 'bag')
    assert counts[JS] == 100 and counts[TRACKING] == 1
    assert 1 <= counts[CLK] <= 100
    assert counts['/extra/text'] == 1
    assert '/rosout' not in counts and '/parameter_events' not in counts
    assert '/recorder/progress' not in counts
    assert decoded[TRACKING][0][1].message == 'bound'  # type: ignore[attr-defined]
    mcap_counts, _ = read_mcap(tmp_path / 'bag')
    assert mcap_counts == counts


def test_a_write_failure_turns_the_status_to_error(tmp_path: Path, domain: int) -> None:
    from servo_ros.nodes.recorder import Recorder

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    try:
        rec = Recorder(context=ctx, cli_args=['--ros-args', '-p', f'bag_path:={tmp_path / "b"}'])

        def broken(*args: object) -> None:
            raise BagError('cannot write b_0.mcap: [Errno 28] No space left on device')

        rec.writer.write = broken  # type: ignore[method-assign]
        rec._record(JS, b'\x00\x01\x00\x00', {'source_timestamp': 5})
        level, message, _ = rec.health()
        assert level == 2 and 'No space left' in message
        rec._record(JS, b'\x00\x01\x00\x00', None)  # nothing more is attempted
        assert rec.counters['write_errors'] == 1 and rec.counters['not_recorded'] == 1
        rec.destroy_node()  # closes the bag
    finally:
        rclpy.shutdown(context=ctx)
    assert (tmp_path / 'b' / 'metadata.yaml').is_file()
    read_rosbags(tmp_path / 'b')
