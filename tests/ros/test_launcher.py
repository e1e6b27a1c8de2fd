"""The launcher's process handling: domains, process groups, the pid that runs the node."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from servo_ros.errors import TransportError
from servo_ros.ros.domain import allocate_domain
from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.run_options import RunOptions
from servo_ros.ros.spawn import group_alive
from servo_ros.ros.spinning import StopFlag

pytestmark = pytest.mark.ros


def test_domain_ids_are_exclusive_while_held() -> None:
    a, fa = allocate_domain()
    b, fb = allocate_domain()
    assert a != b
    with pytest.raises(Exception, match='in use by another servo_ros run'):
        allocate_domain(a)  # held
    fa.close()
    c, fc = allocate_domain(a)  # released
    assert c == a
    fb.close()
    fc.close()


def test_each_node_is_its_own_group_and_the_pid_runs_the_node(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    names = ('controller', 'reference', 'plant')
    opts = RunOptions(scenario='large_step', nodes=names, run_dir=tmp_path / 'run')
    with LoopRun(opts) as lr:
        while lr.ready():
            lr.spin(0.05)
        graph = set(lr.probe.get_node_names())
        for n in names:
            pid = lr.procs[n].pid
            cmd = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
            assert f'servo_ros.nodes.{n}'.encode() in cmd  # no re-exec under another pid
            assert os.getpgid(pid) == pid  # its own process group (and session)
            assert n in graph
        lr.stop(['controller'])  # SIGINT to its group: a clean stop
        assert lr.exit_codes['controller'] == 0
        assert json.loads((lr.run_dir / 'controller.json').read_text())['node'] == 'controller'
        pids = [p.pid for p in lr.procs.values()]
    assert not any(group_alive(pid) for pid in pids)


def test_a_set_stop_flag_ends_the_wait_at_the_next_spin(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Ctrl-C only sets the flag (a KeyboardInterrupt raised in the handler can land in a
    # finalizer and be dropped): the launcher raises it itself, between two waits, and the
    # with block still stops every node
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    stop = StopFlag()
    opts = RunOptions(scenario='large_step', nodes=('plant',), run_dir=tmp_path / 'run')
    with pytest.raises(KeyboardInterrupt), LoopRun(opts, stop=stop) as lr:
        while lr.ready():  # not set: spins
            lr.spin(0.05)
        stop.set(signal.SIGINT)
        lr.wait_ready()
    assert lr.exit_codes['plant'] == 0
    assert not group_alive(lr.procs['plant'].pid)


def test_a_plant_that_makes_no_progress_ends_the_run_with_every_nodes_stacks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a stopped plant process (or one stuck in C) reports nothing: without the stall limit
    # wait_done() waited for ever; with it the run ends, and the live nodes said where they were
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    opts = RunOptions(duration=600.0, stall_timeout=3.0, run_dir=tmp_path / 'run')
    with LoopRun(opts) as lr:
        lr.wait_ready()
        assert not lr.wait_done(2.0)  # running: 600 s of lockstep take minutes
        plant = lr.procs['plant'].pid
        os.killpg(plant, signal.SIGSTOP)
        try:
            t0 = time.monotonic()
            stalled = r'made no progress for [3-9] s \(at step \d+'
            with pytest.raises(TransportError, match=stalled):
                lr.wait_done(120.0)
            assert time.monotonic() - t0 < 60.0
        finally:
            os.killpg(plant, signal.SIGCONT)
    log = (lr.run_dir / 'controller.log').read_text()
    assert 'Current thread 0x' in log or 'Thread 0x' in log, log[-2000:]
    assert 'spin_nodes' in log, log[-2000:]  # where the controller waited: its spin loop
    assert not any(group_alive(p.pid) for p in lr.procs.values())
