"""Real recorded runs: nothing lost, both readers accept the bag, check judges it, crash + recover.

Real processes, own ROS domain per run (the launcher allocates it), localhost discovery.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from servo_ros.bag import recover
from servo_ros.offline.checks import run_checks
from servo_ros.offline.record import load_run
from tests.nodes.loop_helpers import GENEROUS_TIMEOUTS, write

pytestmark = pytest.mark.ros

CLI = [sys.executable, '-m', 'servo_ros.cli.main']
STEP_TOPICS = (
    '/turntable/joint_states',
    '/turntable/command',
    '/controller/state',
    '/monitor/lyapunov',
    '/clock',
)


def _env() -> dict[str, str]:
    return {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}


def assert_bag_readable(bag: Path) -> dict[str, int]:
    """Every message deserialised by rosbags (AnyReader) and by mcap's ROS 2 decoder."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    counts: dict[str, int] = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        for conn, _, raw in r.messages():
            r.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    n = 0
    with next(bag.glob('*.mcap')).open('rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _ in reader.iter_decoded_messages():
            n += 1
    assert n == sum(counts.values())
    return counts


def _run(args: list[str], tmp: Path) -> dict[str, object]:
    extra = write(tmp / 'timeouts.yaml', GENEROUS_TIMEOUTS)
    p = subprocess.run(
        [*CLI, 'run', '--json', '--params-file', str(extra), *args],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=240,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    out: dict[str, object] = json.loads(p.stdout)
    return out


def test_lockstep_bag_holds_every_sample_and_passes_check(tmp_path: Path) -> None:
    bag = tmp_path / 'large_step'
    out = _run(['--scenario', 'large_step', '--duration', '2', '--bag', str(bag)], tmp_path)
    steps = out['steps']
    assert isinstance(steps, int) and steps == 2000
    counts = assert_bag_readable(bag)
    for t in STEP_TOPICS:  # nothing lost: one message per sample on every per-step topic
        assert counts[t] >= steps, (t, counts[t])
    assert counts['/turntable/command'] == steps
    report = run_checks(load_run(bag))
    verdicts = {c.name: c.verdict for c in report.checks}
    assert report.passed, report.to_dict()
    assert verdicts['integrity'] == 'pass' and verdicts['V recomputed'] == 'pass'
    assert verdicts['settling'] == 'pass' and verdicts['saturation order'] == 'pass'
    # the bag names the loop that produced it
    assert 'servo_ros.loop' in load_run(bag).custom_data


def test_conventional_bag_fails_check_with_reason(tmp_path: Path) -> None:
    bag = tmp_path / 'conv'
    _run(['--scenario', 'conventional', '--duration', '3', '--bag', str(bag)], tmp_path)
    assert_bag_readable(bag)
    p = subprocess.run([*CLI, 'check', str(bag)], capture_output=True, text=True, check=False)
    assert p.returncode == 1
    assert 'did not settle' in p.stdout and 'amplifier saturated' in p.stdout
    # the monitor's ERROR (diverging ...) reaches the alarms row: it fails with its message
    by = {c.name: c for c in run_checks(load_run(bag)).checks}
    assert by['monitor alarms'].verdict == 'fail', by['monitor alarms'].reason
    assert 'monitor' in by['monitor alarms'].reason


def test_recorder_killed_mid_run_then_recover_then_check(tmp_path: Path) -> None:
    from servo_ros.ros.launcher import LoopRun
    from servo_ros.ros.run_options import RunOptions

    extra = write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS)
    bag = tmp_path / 'killed'
    opts = RunOptions(
        scenario='large_step',
        duration=30.0,
        bag=bag,
        extra_files=(extra,),
        run_dir=tmp_path / 'run',
    )
    with LoopRun(opts) as lr:
        lr.wait_ready()
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end:  # let the loop run 3 s of sim time (several chunks)
            lr.spin(0.2)
            st = lr.status.get('plant')
            if st is not None and float(st.values.get('t', '0') or 0) >= 3.0:
                break
        lr.kill('recorder')
        lr.spin(1.0)
        plant = lr.status['plant']
        assert float(plant.values['t']) > 3.0  # the loop goes on without its recorder
    res = recover(bag)
    assert res.message_count > 0
    counts = assert_bag_readable(bag)
    assert sum(counts.values()) == res.message_count
    rec = load_run(bag)
    report = run_checks(rec)
    verdicts = {c.name: c.verdict for c in report.checks}
    # the kept prefix is consecutive: integrity holds for what survived
    assert verdicts['integrity'] == 'pass', report.to_dict()
    assert rec.stamps.size >= 1000  # most of the first 3 s survived: only the open chunk is lost
    assert verdicts['V recomputed'] == 'pass'
