"""Fault 2: the monitor and then the recorder are killed (SIGKILL) mid-run (lockstep).

The readers are off the critical path: the loop's trajectory stays ``simulate``'s bit for
bit.  The killed recorder's bag is recovered with ``servo_ros.bag.recover``; at most its open
chunk is lost, and the loss is counted per topic.

To know exactly what the recorder held when it died, the plant is paused (SIGSTOP) for the
kill: the step topics go quiet, the recorder's next ``/diagnostics`` report has their final
per-topic counts, and the kill follows at once (``/diagnostics`` itself keeps flowing, its
loss is a lower bound).  ``chunk_interval`` is long (30 s) so the open chunk is not closed by
the timer during the pause: what is lost is a real, partly filled chunk.

The nodes get a Fast DDS profile with a 3 s participant lease (``FaultRun(lease_s=3)``).
With Fast DDS's default 20 s lease a SIGKILLed reader's latched progress writer stays matched
for 20 s; the plant's flow control then drops the reader once its progress has not moved for
``FLOW_LIVELINESS`` (1 s) of a hold (see
``test_default_lease_does_not_stall_the_loop_for_a_dead_reader``).
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from servo_ros.bag import RecoverResult, recover
from servo_ros.interface import LYAPUNOV, resolve
from servo_ros.offline.record import load_run
from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.run_options import RunOptions
from servo_ros.ros.summary import run_summary
from tests.faults.helpers import (
    GENEROUS,
    SetupError,
    StatusLog,
    live_pids,
    longest_stall,
    merge,
    offline,
    params_file,
    plant_log,
    report,
    require,
    steps,
    value,
    wait_for,
)
from tools.faults.run import FaultRun, paused

pytestmark = [pytest.mark.ros, pytest.mark.faults]

CHUNK = 128 * 1024
"""[B] chunk size of the recorder: ~130 loop steps per chunk, so a 3 s run closes dozens."""
KILL_MONITOR_AT = 500
KILL_RECORDER_AT = 1500
DURATION = 5.0
"""[s] simulated: the kills (at the steps below, seen on /diagnostics up to 0.5 s late) leave
more than the flow window (500 samples) of the run, so the plant does hold for a dead
reader."""
LEASE = 3.0
"""[s] participant lease of the nodes: a SIGKILLed reader leaves the graph after this.  It
must exceed the pause of the plant (below 0.7 s): a participant silent for longer than its
lease is dropped, and samples its writers had not delivered are lost (a 1 s lease with a
1.1 s pause lost a command here and tripped the watchdog)."""
DEFAULT_LEASE = 20.0
"""[s] Fast DDS's default participant lease."""
PAUSE_MAX = 1.0
"""[s] longest pause of the plant: below LEASE (a participant silent for longer is dropped and
its undelivered samples are lost) and far below the watchdog (GENEROUS: 5 s), which counts the
wall time of the pause when the plant resumes (a 5 s pause on a loaded machine tripped it)."""
PAUSE_TRIES = 20
QUIET = 0.15
"""[s] time after the plant stopped for the last answers to reach the recorder."""
STEP_TOPICS = (
    '/turntable/joint_states',
    '/turntable/command',
    '/controller/state',
    '/clock',
    '/reference',
)


def lyapunov_held(lr: LoopRun) -> int:
    """Monitor outputs the recorder reported it holds (``messages./monitor/lyapunov``).

    Not the monitor's own ``count.samples``: at a SIGKILL the samples its writer had not yet
    delivered are lost (a monitor that reported 500 handled left 498 in the bag), so the kill
    waits until the recorder itself holds them.
    """
    try:
        return int(value(lr, 'recorder', f'messages.{resolve(LYAPUNOV)}', '0'))
    except ValueError:
        return 0


@dataclass
class Run:
    lr: LoopRun
    summary: dict[str, Any]
    extra: Path
    bag: Path
    held: dict[str, int]  # recorder's per-topic counts at its kill
    flushed: int  # messages in closed chunks at the kill
    recorded: int
    recovered: RecoverResult
    paused_s: float
    stall_s: float


@pytest.fixture(scope='module')
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    tmp = tmp_path_factory.mktemp('reader_kill')
    extra = params_file(
        tmp / 'p.yaml',
        merge(GENEROUS, {'recorder': {'chunk_size': CHUNK, 'chunk_interval': 30.0}}),
    )
    bag = tmp / 'bag'
    opts = RunOptions(
        scenario='large_step',
        duration=DURATION,
        extra_files=(extra,),
        bag=bag,
        run_dir=tmp / 'run',
    )
    log = StatusLog()
    with FaultRun(opts, lease_s=LEASE, on_status=log) as lr:
        lr.wait_ready()
        # the recorder's count of the monitor's topic, not the plant's steps: the monitor may
        # lag the plant by up to the flow window (500 samples), and does on a loaded machine
        wait_for(lr, lambda: lyapunov_held(lr) >= KILL_MONITOR_AT, 60, 'the monitor kill')
        lr.kill('monitor')
        wait_for(lr, lambda: steps(lr) >= KILL_RECORDER_AT, 60, 'the recorder kill step')
        for _ in range(PAUSE_TRIES):
            t_pause = time.monotonic() - log.t0
            with paused(lr.procs['plant'].pid):
                # the step topics go quiet once the last state is answered (a few ms); the first
                # recorder report received QUIET s into the pause has the final counts.  The
                # pause is bounded (PAUSE_MAX, below the lease and the watchdog): on a loaded
                # machine the 2 Hz report can come late, then the plant resumes and we retry
                after = time.monotonic() - log.t0 + QUIET
                t_end = time.monotonic() + PAUSE_MAX
                got = False
                while not got and time.monotonic() < t_end:
                    lr.spin(0.01)
                    got = any(s.node == 'recorder' and s.t > after for s in log.seen)
                if got:
                    last = next(s for s in reversed(log.seen) if s.node == 'recorder')
                    lr.kill('recorder')
                    st = last.values
                    held = {
                        k.removeprefix('messages.'): int(v)
                        for k, v in st.items()
                        if k.startswith('messages.')
                    }
                    flushed = int(st['messages_flushed'])
                    recorded = int(st['count.recorded'])
            if got:
                break
            lr.spin(0.2)  # resumed: let the loop move on, then pause again
        else:
            raise SetupError(f'no recorder report within {PAUSE_MAX:g} s of {PAUSE_TRIES} pauses')
        t_resume = time.monotonic() - log.t0
        assert lr.wait_done(120)
    summary = run_summary(lr)
    assert live_pids(lr.run_dir) == []
    stall = longest_stall(log, excluding=(t_pause, t_resume))
    return Run(
        lr, summary, extra, bag, held, flushed, recorded, recover(bag), t_resume - t_pause, stall
    )


@pytest.mark.fast_faults
def test_loop_unaffected_by_the_killed_readers(run: Run) -> None:
    s = offline('large_step', (run.extra,), DURATION)
    log = plant_log(run.lr.run_dir)
    assert np.array_equal(log['theta'], s.theta) and np.array_equal(log['drive'], s.drive)
    assert run.summary['matches_simulate'] is True
    pl = run.lr.summaries()['plant']
    assert pl['finished'] is True and pl['counters'].get('watchdog_trips', 0) == 0
    assert run.lr.exit_codes['plant'] == 0 and run.lr.exit_codes['controller'] == 0
    assert run.lr.exit_codes['monitor'] == -signal.SIGKILL
    assert run.lr.exit_codes['recorder'] == -signal.SIGKILL
    # with a 3 s participant lease the plant stops waiting for a dead reader within ~3.5 s
    assert run.stall_s < LEASE + 1.5


@pytest.mark.fast_faults
def test_killed_recorder_loses_at_most_its_open_chunk(run: Run) -> None:
    res = run.recovered
    assert res.rewritten  # the file had no summary/footer: it was rebuilt
    kept = dict(res.kept)
    lost = {t: run.held[t] - kept.get(t, 0) for t in run.held}
    # exactly the closed chunks survive; the open one (everything after them) is lost
    assert res.message_count == run.flushed
    assert sum(lost.values()) <= run.recorded - run.flushed
    assert all(v >= 0 for v in lost.values())
    assert run.recorded - run.flushed > 0  # a partly filled chunk was open: the test bites
    # an open chunk holds at most chunk_size bytes of records (~1 KiB per loop step here)
    step_lost = sum(lost[t] for t in STEP_TOPICS if t in lost)
    assert step_lost * 60 <= CHUNK  # every step topic record is > 60 B
    report(
        'recorder SIGKILL',
        held=run.held,
        kept=kept,
        lost=lost,
        lost_total=sum(lost.values()),
        chunks_kept=res.chunks_kept,
        dropped_bytes=res.dropped_bytes,
        paused_s=run.paused_s,
    )


@pytest.mark.fast_faults
def test_recovered_bag_is_a_consistent_prefix(run: Run) -> None:
    rec = load_run(run.bag)
    st = rec.stamps
    assert st[0] == 0 and np.array_equal(np.diff(st), np.full(st.size - 1, 1_000_000))
    log = plant_log(run.lr.run_dir)
    theta = rec.topics['state'].column('table', 'position')
    assert np.array_equal(theta, log['theta'][: theta.size])  # the run as it was, no gap
    assert theta.size <= run.held['/turntable/joint_states']  # ... up to the kill
    # the monitor was killed first: its topic stops there, the others go on
    lyap = rec.topics['lyapunov'].stamp_ns
    assert KILL_MONITOR_AT <= lyap.size < theta.size


def test_default_lease_does_not_stall_the_loop_for_a_dead_reader(tmp_path: Path) -> None:
    """The dead monitor's writer stays matched (20 s lease): dropped for its silence."""
    extra = params_file(tmp_path / 'p.yaml', GENEROUS)
    opts = RunOptions(
        scenario='large_step', duration=8.0, extra_files=(extra,), run_dir=tmp_path / 'run'
    )
    log = StatusLog()
    # Fast DDS's default lease (the launcher's own profile has 2 s: the dead reader would
    # leave the graph before its silence is noticed)
    with FaultRun(opts, lease_s=DEFAULT_LEASE, on_status=log) as lr:
        lr.wait_ready()
        wait_for(lr, lambda: steps(lr) >= KILL_MONITOR_AT, 60, 'the monitor kill step')
        lr.kill('monitor')
        require(lr.wait_done(120), 'the run did not finish')
    stall = longest_stall(log)
    report('monitor SIGKILL, default DDS lease', stall_s=stall)
    c = lr.summaries()['plant']['counters']
    assert c.get('flow_timeouts', 0) == 0 and c.get('flow_dropped', 0) == 1
    # the loop stands still for FLOW_LIVELINESS (1 s) + the 2 Hz report granularity at most
    assert stall < 3.0
    s = offline('large_step', (extra,), 8.0)
    pl = plant_log(lr.run_dir)
    assert np.array_equal(pl['theta'], s.theta) and np.array_equal(pl['drive'], s.drive)
