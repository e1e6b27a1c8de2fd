"""``servo-ros replay`` end to end: real processes, an own ROS domain per test, localhost only.

Bag A is one short lockstep run (``servo-ros run --scenario large_step --duration 0.5 --bag
A``), recorded once for the module.  Replaying A while a recorder (started directly, on sim
time) records B must give B == A topic by topic; open-loop replay into a live controller
must reproduce A's commands bit for bit.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from servo_ros.bag import BagReader, info
from servo_ros.cdr import (
    decode_clock,
    decode_diagnostic_array,
    decode_joint_states,
    encode_joint_state,
)
from servo_ros.cli import replay_cmd
from servo_ros.cli.main import main as cli_main
from servo_ros.cli.replay_cmd import compare_streams
from servo_ros.ros.dds_profile import PROFILE_VARS, RANGE_VAR
from servo_ros.ros.spinning import StopFlag
from tests.nodes.loop_helpers import GENEROUS_TIMEOUTS, write

CLI = [sys.executable, '-m', 'servo_ros.cli.main']
JS, REF, CMD, CLK, DIAG = (
    '/turntable/joint_states',
    '/reference',
    '/turntable/command',
    '/clock',
    '/diagnostics',
)
LYA = '/monitor/lyapunov'
JOINT_STATE_TOPICS = (JS, CMD, '/controller/state', REF, LYA)


def _env(domain: int | None = None) -> dict[str, str]:
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)  # the child re-execs itself, like a shell
    env.pop('SERVO_ROS_RUN_DIR', None)
    if domain is not None:
        env['ROS_DOMAIN_ID'] = str(domain)
    return env


@pytest.fixture(scope='module')
def bag_a(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short lockstep large_step run recorded by ``servo-ros run --bag``."""
    tmp = tmp_path_factory.mktemp('replay')
    extra = write(tmp / 'timeouts.yaml', GENEROUS_TIMEOUTS)
    bag = tmp / 'A'
    cmd = [*CLI, 'run', '--scenario', 'large_step', '--duration', '0.5', '--bag', str(bag)]
    p = subprocess.run(
        [*cmd, '--params-file', str(extra), '--quiet', '--json'],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    return bag


@pytest.fixture
def domain() -> Iterator[int]:
    """A ROS domain id held for the test (the launcher's lock-file allocation)."""
    from servo_ros.ros.domain import allocate_domain

    did, lock = allocate_domain()
    try:
        yield did
    finally:
        lock.close()


def replay(*args: str, domain: int | None = None, timeout: float = 180) -> dict[str, Any]:
    # timeout: a hang guard only (start-up of the player and the live nodes on a loaded machine)
    cmd = [*CLI, 'replay', *args, '--json']
    if domain is not None:
        cmd += ['--domain', str(domain), '--wait-subscribers', '1']
    p = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=timeout)
    assert p.returncode == 0, p.stderr
    out: dict[str, Any] = json.loads(p.stdout)
    return out


def record_replay(tmp: Path, domain: int, bag_a: Path, *args: str) -> tuple[Path, dict[str, Any]]:
    """Start a recorder (sim time) in ``domain``, replay A into it, stop it; (B, summary)."""
    bag_b = tmp / 'B'
    err = tmp / 'recorder.err'
    with err.open('wb') as f:
        rec = subprocess.Popen(
            [
                *(sys.executable, '-m', 'servo_ros.nodes.recorder', '--ros-args'),
                *('-p', f'bag_path:={bag_b}', '-p', 'use_sim_time:=true'),
            ],
            env=_env(domain),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=f,
        )
    try:
        out = replay(str(bag_a), *args, domain=domain)  # waits for the recorder's subscriptions
        assert out['unacked'] == [], out  # every reliable message reached the recorder
        rec.send_signal(signal.SIGINT)
        assert rec.wait(30) == 0, err.read_text()
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait(5)
    return bag_b, out


def topics(bag: Path) -> dict[str, Any]:
    with BagReader(bag) as r:
        return r.read_topics(sort=False)


def own_recorder_status(payload: bytes, bag: Path) -> bool:
    """A /diagnostics message of B's own recorder (not one replayed from A)."""
    _, statuses = decode_diagnostic_array(payload)
    return all(
        s['name'] == 'servo_ros/recorder' and s['values'].get('bag') == str(bag)  # type: ignore[union-attr]
        for s in statuses
    )


def pad4(payload: bytes) -> bytes:
    """``payload`` with zeros up to a multiple of 4 bytes (the RTPS submessage alignment)."""
    return payload + bytes(-len(payload) % 4)


def expected_clock(bag: Path, selected: set[str] | None = None) -> list[int]:
    """The player's /clock: every new running maximum of the log times, in file order."""
    out, key = [], -1
    with BagReader(bag) as r:
        for m in r.messages():
            if m.topic == CLK or (selected is not None and m.topic not in selected):
                continue
            if m.log_time_ns > key:
                key = m.log_time_ns
                out.append(key)
    return out


ROUNDING_S = 1e-6
"""Allowance [s] for the float sums of perf_counter differences in the player's summary."""


def schedule_kept(out: dict[str, Any], *, rate: float) -> None:
    """The replay kept the schedule of :mod:`servo_ros.nodes.player`, whatever the load.

    Message i is due at ``t0 + shift + (key_i - key_0) / rate`` (``shift``: the flow-control
    waits so far) and is never sent before; ``wall_s`` is the last message's send time after
    ``t0``; ``max_lateness_s`` the worst send time after a due time (flow waits excluded).
    The last message is due ``bag_span_s / rate`` after the first, so

        span/rate + flow_wait  <=  wall_s  <=  span/rate + flow_wait + max_lateness

    holds exactly (to float rounding) on an idle or a loaded machine: a stall raises
    ``max_lateness_s``, it cannot break the bounds.  A player that ignored the rate would
    send its last message ``span (1 - 1/rate)`` after that due time and break the upper bound,
    unless the machine also stalled that long at some message (then this check cannot tell,
    it never fails wrongly).  No wall-time figure is asserted (speed is for benchmarks;
    the bench has no replay figure yet).
    """
    span, wall = out['bag_span_s'], out['wall_s']
    flow, late = out['flow_wait_s'], out['max_lateness_s']
    assert late >= 0.0 and flow >= 0.0, out
    assert span / rate + flow - ROUNDING_S <= wall <= span / rate + flow + late + ROUNDING_S, out


# -- replay equality -----------------------------------------------------------------------
@pytest.mark.ros
def test_replay_while_recording_gives_equal_bag(bag_a: Path, tmp_path: Path, domain: int) -> None:
    bag_b, out = record_replay(tmp_path, domain, bag_a)
    a, b = topics(bag_a), topics(bag_b)
    assert set(b) == set(a)
    for t in (*JOINT_STATE_TOPICS, '/reference/tracking'):
        assert len(b[t]) == len(a[t]), t
        assert b[t].data == a[t].data, t  # payload bytes, in order
    # /diagnostics: B also holds its own recorder's statuses; the rest is A, byte for byte,
    # except that the statuses A's recorder recorded from itself (delivered inside its own
    # process) lack the zero padding to a multiple of 4 bytes that every delivery between
    # processes carries (RTPS aligns submessages to 4 bytes; Fast DDS hands the padding to a
    # raw subscriber): replayed across processes, they arrive padded
    replayed = [d for d in b[DIAG].data if not own_recorder_status(d, bag_b)]
    assert replayed == [pad4(d) for d in a[DIAG].data]
    unpadded = [d for d in a[DIAG].data if len(d) % 4]
    assert all(own_recorder_status(d, bag_a) for d in unpadded)
    assert sum(d == pad4(d) for d in a[DIAG].data) > len(a[DIAG].data) // 2  # most: exact
    # /clock is the player's, from A's log times (the recorded /clock is not replayed)
    clock = decode_clock(b[CLK].data).tolist()
    assert clock == expected_clock(bag_a)
    assert out['published'][CLK] == len(clock)
    # B's log times are sim time from that clock (not wall time), inside A's range
    end = info(bag_a).end_ns
    for t in JOINT_STATE_TOPICS:
        log = b[t].log_time_ns
        assert log.min() >= 0 and log.max() <= end and np.all(np.diff(log) >= 0), t
    # each topic was offered with its recorded reliability and durability
    ia, ib = info(bag_a), info(bag_b)
    for t in a:
        qa, qb = ia.topic(t).offered_qos_profiles[0], ib.topic(t).offered_qos_profiles[0]
        assert (qb.reliability, qb.durability) == (qa.reliability, qa.durability), t
    # rate 1: the player kept its schedule (see schedule_kept)
    assert out['bag_span_s'] == pytest.approx(ia.duration_ns / 1e9)
    schedule_kept(out, rate=1.0)


@pytest.mark.ros
def test_rate_2_halves_the_schedule_and_topics_filter(
    bag_a: Path, tmp_path: Path, domain: int
) -> None:
    bag_b, out = record_replay(tmp_path, domain, bag_a, '--rate', '2', '--topics', f'{JS},{REF}')
    a, b = topics(bag_a), topics(bag_b)
    assert set(b) == {JS, REF, CLK, DIAG}  # DIAG: B's own recorder only
    assert all(own_recorder_status(d, bag_b) for d in b[DIAG].data)
    assert b[JS].data == a[JS].data and b[REF].data == a[REF].data
    assert decode_clock(b[CLK].data).tolist() == expected_clock(bag_a, {JS, REF})
    assert out['bag_span_s'] == pytest.approx(info(bag_a).duration_ns / 1e9)
    schedule_kept(out, rate=2.0)


# -- open loop -----------------------------------------------------------------------------
@pytest.mark.ros
def test_open_loop_reproduces_the_recorded_commands(bag_a: Path, tmp_path: Path) -> None:
    js = decode_joint_states(topics(bag_a)[JS].data).stamp_ns
    h = 1_000_000
    # precondition: A holds the table states 0..n-1 without a gap (else the live
    # controller would integrate a different sequence and its commands would differ)
    assert np.array_equal(js, np.arange(js.size) * h), 'recording A lost table states'
    out = replay(str(bag_a), '--open-loop', '--run-dir', str(tmp_path), timeout=240)
    ol = out['open_loop']
    assert out['published'][JS] == js.size
    assert ol['exit_codes'] == {'controller': 0, 'monitor': 0}
    keys = ('flow_wait_s', 'flow_timeouts', 'max_lateness_s')
    flow = {k: out.get(k) for k in keys} | {'drain_s': ol['drain_s']}
    logs = {n: (tmp_path / f'{n}.log').read_text()[-600:] for n in ('controller', 'monitor')}
    for t, c in ol['comparison'].items():
        # every recorded answer has a live twin, with the same bytes
        assert c['only_recorded'] == 0, (t, c, flow, logs)
        assert c['compared'] == c['recorded'] > 0, (t, c)
        assert c['identical'] == c['compared'], (t, c)
        assert c['max_abs_diff'] == 0.0 and c['first_difference_s'] is None, (t, c)
    assert ol['commands_identical'] is True


# -- loop and Ctrl-C -----------------------------------------------------------------------
@pytest.mark.ros
def test_loop_repeats_until_ctrl_c(bag_a: Path) -> None:
    p = subprocess.Popen(
        [*CLI, 'replay', str(bag_a), '--loop', '--topics', JS, '--json'],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    try:
        assert p.stderr is not None
        line = p.stderr.readline()
        assert line.startswith('servo-ros replay:'), line
        time.sleep(1.6)  # > 2 passes of the 0.5 s bag
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, stderr
    out = json.loads(stdout)
    n = len(topics(bag_a)[JS])
    # 1.6 s of a 0.5 s bag: at least one whole pass and the start of the next, whatever the
    # load; every finished pass published the whole topic, the interrupted one a part of it
    passes = out['passes']
    assert out['interrupted'] is True and passes >= 2
    assert (passes - 1) * n <= out['published'][JS] <= passes * n
    # /clock stays monotonic over the passes: it ends beyond two spans
    assert out['last_clock_ns'] > 2 * out['bag_span_s'] * 1e9


# -- bad input and the comparison ----------------------------------------------------------
@pytest.mark.ros
def test_bad_input_is_one_line_and_status_2(
    bag_a: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cases = [
        ([str(tmp_path / 'missing')], 'does not exist'),
        ([str(bag_a), '--rate', '0'], '--rate'),
        ([str(bag_a), '--start-offset', '5'], 'beyond'),
        ([str(bag_a), '--topics', '/nope'], '/nope'),
        ([str(bag_a), '--open-loop', '--loop'], '--open-loop'),
    ]
    for argv, word in cases:
        try:
            rc = cli_main(['replay', *argv])
        except SystemExit as exc:  # refused by the option's own check, before anything starts
            rc = exc.code
        assert rc == 2, argv
        err = capsys.readouterr().err
        assert err.startswith('servo-ros replay: error:') and err.count('\n') == 1, err
        assert word in err, err


def test_compare_streams_finds_the_first_difference() -> None:
    h = 1_000_000
    rec = [encode_joint_state(k * h, ['table'], effort=[0.1 * k]) for k in range(10)]
    live = [*rec[:6], encode_joint_state(6 * h, ['table'], effort=[0.6 + 1e-12]), *rec[7:]]
    live.append(encode_joint_state(10 * h, ['table'], effort=[1.0]))
    c = compare_streams(rec, live)
    assert (c['recorded'], c['live'], c['compared'], c['identical']) == (10, 11, 10, 9)
    assert (c['only_recorded'], c['only_live']) == (0, 1)
    assert c['first_difference_s'] == pytest.approx(6e-3)
    assert c['max_abs_diff'] == pytest.approx(abs(0.6 + 1e-12 - 0.1 * 6), rel=1e-3)
    same = compare_streams(rec, list(reversed(rec)))  # matched by stamp, not by position
    assert same['identical'] == same['compared'] == 10 and same['max_abs_diff'] == 0.0


class _Answering:
    """A stand-in player: each ``spin_for`` delivers the next batch of live answers."""

    def __init__(self, batches: list[dict[str, int]], pause_s: float = 0.0) -> None:
        self.captured: dict[str, list[bytes]] = {CMD: [], LYA: []}
        self.batches, self.pause_s, self.spins = batches, pause_s, 0

    def spin_for(self, seconds: float, stop: object) -> None:
        self.spins += 1
        if self.batches:
            for t, n in self.batches.pop(0).items():
                self.captured[t] += [b''] * n
        time.sleep(self.pause_s or seconds)


def test_drain_waits_for_every_topic_then_stops(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(replay_cmd, 'DRAIN_QUIET', 0.3)
    stop = StopFlag()
    # the monitor's answers trail the commands, with a pause shorter than DRAIN_QUIET between
    batches = [{CMD: 5, LYA: 2}, {}, {}, {LYA: 2}, {LYA: 1}, {LYA: 9}]
    p = _Answering(batches, pause_s=0.08)
    waited = replay_cmd._drain(p, stop, {CMD: 5, LYA: 5})
    assert [len(v) for v in p.captured.values()] == [5, 5]  # complete: it stopped at once
    assert p.spins == 5 and waited >= 4 * 0.08
    # answers that never come: it gives up after DRAIN_QUIET without one
    p = _Answering([{CMD: 5, LYA: 2}])
    t0 = time.monotonic()
    replay_cmd._drain(p, stop, {CMD: 5, LYA: 5})
    assert 0.3 <= time.monotonic() - t0 < 0.3 + 1.0
    assert [len(v) for v in p.captured.values()] == [5, 2]


def test_the_player_runs_under_the_live_nodes_profile(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    live = replay_cmd.LiveNodes({}, mode='lockstep', domain_id=0, run_dir=tmp_path, localhost=True)
    for v in PROFILE_VARS:
        monkeypatch.delenv(v, raising=False)
    monkeypatch.setenv(RANGE_VAR, 'LOCALHOST')
    with replay_cmd._profile(live):
        assert os.environ[PROFILE_VARS[0]] == str(tmp_path / 'fastdds.xml')
        assert os.environ[RANGE_VAR] == 'SYSTEM_DEFAULT'  # see dds_profile.LOCALHOST_XML
    assert not any(v in os.environ for v in PROFILE_VARS)  # restored
    assert os.environ[RANGE_VAR] == 'LOCALHOST'
    monkeypatch.setenv(PROFILE_VARS[1], 'mine.xml')  # the user's profile wins
    with replay_cmd._profile(live):
        assert PROFILE_VARS[0] not in os.environ and os.environ[RANGE_VAR] == 'LOCALHOST'
    assert os.environ[PROFILE_VARS[1]] == 'mine.xml'


@pytest.mark.ros
def test_open_loop_detects_a_different_controller(bag_a: Path, tmp_path: Path) -> None:
    # negative control: a live controller with another sensor gain Kg (400 instead of the
    # recorded loop's) must not reproduce the recorded commands
    kg = write(tmp_path / 'kg.yaml', 'controller:\n  ros__parameters:\n    kg: 400.0\n')
    out = replay(str(bag_a), '--open-loop', '--params-file', str(kg), timeout=240)
    ol = out['open_loop']
    assert ol['commands_identical'] is False
    cmd = ol['comparison'][CMD]
    assert cmd['compared'] > 0 and cmd['identical'] < cmd['compared']
    assert cmd['max_abs_diff'] > 0.0 and cmd['first_difference_s'] is not None
