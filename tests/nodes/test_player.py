"""The player node: QoS rule, options, and real replays into a peer (own ROS domain each).

The peer is an rclpy node in its own context (its own DDS participant) spinning in a thread,
so every message crosses the middleware as between processes.  The synthetic bag has a
joint-state topic every 10 ms, a recorded /clock (which must not be replayed) and one
message whose log time goes backwards (the schedule key is the running maximum).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from servo_ros.bag import DURATION_INFINITE_NS, BagWriter, QosProfile
from servo_ros.cdr import decode_clock, encode_clock, encode_joint_state

MS = 1_000_000
T0 = 5_000 * MS  # first log time of the synthetic bag [ns]
N = 20  # joint states, one per 10 ms
JS, CLK, REF = '/turntable/joint_states', '/clock', '/reference'
DISCOVERED = QosProfile(  # what Fast DDS discovery reports (history unknown, depth 0)
    history='unknown',
    depth=0,
    reliability='reliable',
    durability='volatile',
    deadline_ns=DURATION_INFINITE_NS,
    lifespan_ns=DURATION_INFINITE_NS,
    liveliness='automatic',
    liveliness_lease_duration_ns=DURATION_INFINITE_NS,
)


def pad4(payload: bytes) -> bytes:
    """Zeros up to a multiple of 4 bytes: RTPS aligns submessages, Fast DDS delivers them."""
    return payload + bytes(-len(payload) % 4)


# -- pure parts: no ROS graph needed ------------------------------------------------------
def test_replay_qos_follows_the_recorded_offers() -> None:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    from servo_ros.ros.qos import REFERENCE_QOS, STEP_QOS, replay_qos

    latched = replace(DISCOVERED, durability='transient_local')
    q, src = replay_qos(REF, [latched, latched])
    assert src == 'recorded' and q.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert (q.history, q.depth) == (HistoryPolicy.KEEP_LAST, REFERENCE_QOS.depth)  # unknown/0
    best = QosProfile(history='keep_last', depth=5, reliability='best_effort')
    q, src = replay_qos('/foreign', [best])
    assert src == 'recorded' and q.reliability == ReliabilityPolicy.BEST_EFFORT and q.depth == 5
    q, src = replay_qos(JS, [DISCOVERED, best])  # mixed offers: the servo_ros profile
    assert src == 'fallback' and q == STEP_QOS
    q, src = replay_qos(JS, [])
    assert src == 'fallback' and q == STEP_QOS
    q, src = replay_qos('/foreign', [])  # rosbag2's default offer
    assert src == 'fallback' and (q.depth, q.reliability) == (10, ReliabilityPolicy.RELIABLE)
    odd = QosProfile(reliability='system_default')
    assert replay_qos(JS, [odd])[1] == 'fallback'


# -- real replays --------------------------------------------------------------------------
@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Joint states every 10 ms, /clock, one /reference with a log time 5 ms in the past."""
    parent = tmp_path_factory.mktemp('player')
    with BagWriter(parent, 'S') as w:
        w.add_topic(JS, 'sensor_msgs/msg/JointState', qos=[DISCOVERED])
        w.add_topic(CLK, 'rosgraph_msgs/msg/Clock', qos=[DISCOVERED])
        latched = replace(DISCOVERED, durability='transient_local')
        w.add_topic(REF, 'sensor_msgs/msg/JointState', qos=[latched])
        for k in range(N):
            t = T0 + 10 * k * MS
            w.write(CLK, encode_clock(t - T0), t, t)
            w.write(JS, js(k), t, t)
            if k == 10:
                w.write(REF, encode_joint_state(0, ['table'], [1.0]), t - 5 * MS, t)
    return parent / 'S'


def js(k: int) -> bytes:
    return encode_joint_state(10 * k * MS, ['table'], [0.001 * k], [0.0], [0.5])


def keys() -> list[int]:
    """The player's /clock for the synthetic bag: the running maximum of the log times."""
    return [T0 + 10 * k * MS for k in range(N)]


@pytest.fixture
def domain() -> Iterator[int]:
    from servo_ros.ros.domain import allocate_domain

    did, lock = allocate_domain()
    try:
        yield did
    finally:
        lock.close()


class Peer:
    """Subscriber to the bag's topics in its own context, spinning in a thread."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import UInt64

        self.ctx = rclpy.Context()
        rclpy.init(
            context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO
        )
        self.node = rclpy.create_node('peer', context=self.ctx)
        self.got: dict[str, list[bytes]] = {JS: [], CLK: [], REF: []}
        durable = QoSProfile(depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        for t, cls, qos in (
            (JS, JointState, 1000),
            (CLK, Clock, 1000),
            (REF, JointState, durable),
        ):
            self.node.create_subscription(cls, t, self.got[t].append, qos, raw=True)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.progress = self.node.create_publisher(UInt64, '/recorder/progress', latched)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._run = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self._run:
            self.ex.spin_once(timeout_sec=0.01)  # constant timeout (see the recorder notes)

    def wait_for(self, topic: str, n: int, timeout: float = 10.0) -> None:
        t_end = time.monotonic() + timeout
        while len(self.got[topic]) < n and time.monotonic() < t_end:
            time.sleep(0.01)

    def close(self) -> None:
        self._run = False
        self.thread.join(5)
        self.ex.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        self.ctx.try_shutdown()


@pytest.fixture
def peer(domain: int) -> Iterator[Peer]:
    p = Peer(domain)
    try:
        yield p
    finally:
        p.close()


def play(domain: int, bag: Path, stop: object = None, **kw: object) -> object:
    """Run a Player in-process (own context) with ``wait_subscribers=1``; its result."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from servo_ros.bag.replay import ReplayOptions
    from servo_ros.nodes.player import Player
    from servo_ros.ros.spinning import StopFlag

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    try:
        player = Player(ReplayOptions(bag=bag, wait_subscribers=1, **kw), context=ctx)  # type: ignore[arg-type]
        try:
            return player.play(stop if isinstance(stop, StopFlag) else StopFlag())
        finally:
            player.destroy_node()
    finally:
        ctx.try_shutdown()


@pytest.mark.ros
def test_raw_payloads_timing_and_clock(bag: Path, domain: int, peer: Peer) -> None:
    r = play(domain, bag, rate=2.0)
    peer.wait_for(JS, N)
    assert peer.got[JS] == [pad4(js(k)) for k in range(N)]  # the stored bytes, in order
    assert len(peer.got[REF]) == 1
    # the recorded /clock (values from 0) is not replayed; the player's clock is the log time
    assert decode_clock(peer.got[CLK]).tolist() == keys()
    assert r.published == {JS: N, REF: 1, CLK: N}  # type: ignore[attr-defined]
    assert r.skipped == {CLK: 'recorded clock: replaced by the player clock'}  # type: ignore[attr-defined]
    assert r.bag_span_s == pytest.approx(0.19)  # type: ignore[attr-defined]
    # never early (absolute schedule); late by less than the span (a loaded machine)
    assert 0.19 / 2 - 1e-3 <= r.wall_s <= 0.19 / 2 + 0.19  # type: ignore[attr-defined]
    assert r.qos[REF].startswith('reliable/transient_local/keep_last:1000 (recorded')  # type: ignore[attr-defined]


@pytest.mark.ros
def test_start_offset_and_duration_select_a_window(bag: Path, domain: int, peer: Peer) -> None:
    r = play(domain, bag, start_offset=0.1, duration=0.05, rate=4.0)
    peer.wait_for(JS, 6)
    peer.wait_for(REF, 1)
    time.sleep(0.1)
    # keys in [T0 + 100 ms, T0 + 150 ms]: samples 10..15, and the /reference logged at
    # T0 + 95 ms but stored after sample 10: its key is the running maximum, T0 + 100 ms
    assert peer.got[JS] == [pad4(js(k)) for k in range(10, 16)]
    assert len(peer.got[REF]) == 1
    assert decode_clock(peer.got[CLK]).tolist() == keys()[10:16]
    assert r.published == {JS: 6, REF: 1, CLK: 6}  # type: ignore[attr-defined]


@pytest.mark.ros
def test_loop_keeps_the_clock_monotonic(bag: Path, domain: int, peer: Peer) -> None:
    from servo_ros.ros.spinning import StopFlag

    stop = StopFlag()

    def stopper() -> None:
        peer.wait_for(JS, 3 * N + 1, timeout=20.0)
        stop.set()

    th = threading.Thread(target=stopper, daemon=True)
    th.start()
    r = play(domain, bag, stop, topics=(JS,), loop=True, rate=4.0)
    th.join(5)
    assert r.interrupted and r.passes >= 4  # type: ignore[attr-defined]
    got = peer.got[JS][: 3 * N]
    assert got == [pad4(js(k)) for k in range(N)] * 3  # payloads repeat unchanged
    clock = decode_clock(peer.got[CLK]).tolist()[: 3 * N]
    period = 190 * MS + 10 * MS  # span + the smallest log-time step
    assert clock == [t + p * period for p in range(3) for t in keys()]


@pytest.mark.ros
def test_a_stuck_reader_delays_the_replay_at_most_flow_timeout(
    bag: Path, domain: int, peer: Peer
) -> None:
    from std_msgs.msg import UInt64

    from servo_ros.nodes.player import FLOW_TIMEOUT

    peer.progress.publish(UInt64(data=0))  # a "recorder" that never records anything
    r = play(domain, bag, topics=(JS,), rate=10.0, flow_window=5)
    peer.wait_for(JS, N)
    assert r.flow_timeouts == 1  # type: ignore[attr-defined]
    assert FLOW_TIMEOUT <= r.flow_wait_s < FLOW_TIMEOUT + 1.0  # type: ignore[attr-defined]
    assert len(peer.got[JS]) == N


@pytest.mark.ros
def test_node_process(bag: Path, domain: int, peer: Peer, tmp_path: Path) -> None:
    env = {
        **os.environ,
        'ROS_DOMAIN_ID': str(domain),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
    }
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    node = [sys.executable, '-m', 'servo_ros.nodes.player', '--ros-args']
    args = ['-p', f'bag_path:={bag}', '-p', 'wait_subscribers:=1', '-p', 'rate:=4.0']
    p = subprocess.run([*node, *args], capture_output=True, text=True, env=env, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stderr.strip().splitlines()[-1].startswith('servo_ros player: done: 21 messages')
    peer.wait_for(JS, N)
    assert peer.got[JS] == [pad4(js(k)) for k in range(N)]
    for bad, word in ((f'bag_path:={tmp_path}/none', 'does not exist'), ('rate:=0.0', "'rate'")):
        q = subprocess.run(
            [*node, '-p', f'bag_path:={bag}', '-p', bad],
            capture_output=True,
            text=True,
            env=env,
            timeout=60,
        )
        assert q.returncode == 2 and q.stderr.count('\n') == 1 and word in q.stderr, q.stderr
