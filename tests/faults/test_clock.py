"""Fault 6: clock faults in sim time (lockstep, every node but the plant on ``/clock``).

One run (module fixture) with two faults:

* **stall**: the clock source, the plant, is stopped (SIGSTOP) for 1 s -- ``/clock`` stands
  still while every other node keeps running;
* **backwards**: an injector publishes ``/clock`` values 0.5 s in the past and 0 (single
  messages and bursts at 10x the loop rate), interleaved with the plant's real clock, so the
  sim time of every ``use_sim_time`` node jumps back and forth.

Asserted: no node hangs or dies (so nothing divides by zero), the run completes with the
trajectory of ``simulate`` bit for bit, the reports stay finite, the recorder's bag is
complete and passes ``check`` (its log times never go back), and the faults are reported:
the stall by the controller (stale state, WARN) and by every sim-time node (``clock_stalls``),
the backwards clock by the node that reads ``/clock`` (``rejected.clock_*``, WARN naming
``/clock``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from servo_ros.offline.checks import run_checks
from servo_ros.offline.record import load_run
from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.run_options import RunOptions
from servo_ros.ros.summary import run_summary
from tests.faults.helpers import (
    WARN,
    Injector,
    StatusLog,
    live_pids,
    offline,
    params_file,
    plant_log,
    report,
    require,
    steps,
    wait_for,
)
from tools.faults.run import paused

pytestmark = [pytest.mark.ros, pytest.mark.faults, pytest.mark.fast_faults]

DURATION = 5.0
STALL_AT = 800
STALL_S = 1.0
INJECT_FROM_NS = 1_500_000_000
STALE = 0.2
"""[s] controller stale timeout: far below the stall, above the scheduling stalls."""


@dataclass
class ClockRun:
    lr: LoopRun
    log: StatusLog
    extra: Path
    summary: dict[str, Any]
    injected: dict[str, Any]
    stall: tuple[float, float]
    bag: Path


@pytest.fixture(scope='module')
def clock_run(tmp_path_factory: pytest.TempPathFactory) -> ClockRun:
    tmp = tmp_path_factory.mktemp('clock')
    extra = params_file(
        tmp / 'p.yaml',
        {'plant': {'watchdog_timeout': 5.0}, 'controller': {'stale_timeout': STALE}},
    )
    opts = RunOptions(
        scenario='large_step',
        duration=DURATION,
        extra_files=(extra,),
        bag=tmp / 'bag',
        run_dir=tmp / 'run',
    )
    log = StatusLog()
    with LoopRun(opts, on_status=log) as lr:
        inj = Injector(
            lr,
            'garbage',
            [
                *('--topic', '/clock', '--kinds', 'backwards,zero,burst', '--rounds', '10'),
                *('--period', '0.02', '--start-stamp', str(INJECT_FROM_NS)),
            ],
            'clock_injector',
        )
        try:
            lr.wait_ready()
            inj.wait_ready(lr)
            wait_for(lr, lambda: steps(lr) >= STALL_AT, 60, 'the stall step')
            t0 = time.monotonic() - log.t0
            with paused(lr.procs['plant'].pid):
                lr.spin(STALL_S)
            t1 = time.monotonic() - log.t0
            injected = inj.result(lr)
            require(lr.wait_done(120), 'the run did not finish')
        finally:
            inj.stop()
    summary = run_summary(lr)
    require(live_pids(lr.run_dir) == [], 'processes left behind')
    report('clock stall + backwards', sent=injected['sent'], stall_s=t1 - t0)
    return ClockRun(lr, log, extra, summary, injected, (t0, t1), tmp / 'bag')


def test_no_hang_no_crash_same_trajectory(clock_run: ClockRun) -> None:
    lr = clock_run.lr
    assert all(lr.exit_codes[n] == 0 for n in lr.node_names), lr.exit_codes
    assert sum(clock_run.injected['sent']['/clock'].values()) > 0
    s = offline('large_step', (clock_run.extra,), DURATION)
    log = plant_log(lr.run_dir)
    assert np.array_equal(log['theta'], s.theta) and np.array_equal(log['drive'], s.drive)
    assert clock_run.summary['matches_simulate'] is True
    pl = lr.summaries()['plant']
    assert pl['counters'].get('watchdog_trips', 0) == 0
    for k in ('steps_per_s', 'real_time_factor', 'wall_s'):  # no 0/0 after a stall
        assert math.isfinite(pl[k]) and pl[k] > 0
    mon = lr.summaries()['monitor']
    assert math.isfinite(mon['max_V']) and mon['alarms'] == {}


def test_stalled_clock_is_reported(clock_run: ClockRun) -> None:
    t0, t1 = clock_run.stall
    warn = clock_run.log.first('controller', WARN, 'stale', after=t0)
    assert warn is not None and warn.t < t1 + 0.6  # reported during the stall (2 Hz reports)
    assert clock_run.lr.summaries()['controller']['counters']['stale_events'] >= 1


def test_recorder_keeps_every_sample(clock_run: ClockRun) -> None:
    rec = load_run(clock_run.bag)
    assert rec.counts['/turntable/joint_states'] == round(DURATION / 1e-3)
    assert np.array_equal(np.sort(rec.stamps), np.arange(rec.stamps.size) * 1_000_000)
    # the injected clocks were recorded too (the recorder records, it does not judge)
    n_inj = sum(clock_run.injected['sent']['/clock'].values())
    assert rec.counts['/clock'] == rec.stamps.size + n_inj


def test_bag_time_base_survives_a_backwards_clock(clock_run: ClockRun) -> None:
    rec = load_run(clock_run.bag)
    assert np.all(np.diff(rec.log_time_ns['state']) >= 0)  # the recorder's log times
    checks = {c.name: c for c in run_checks(rec).checks}
    assert checks['integrity'].figures['reordered'] == 0
    assert checks['integrity'].figures['missing_samples'] == 0
    assert checks['integrity'].verdict == 'pass', checks['integrity'].reason
    assert checks['V decreases'].verdict == 'pass'


def test_backwards_clock_is_detected_and_reported(clock_run: ClockRun) -> None:
    sums = clock_run.lr.summaries()
    ref = sums['reference']['counters']
    counted = sum(v for k, v in ref.items() if k.startswith('rejected.'))
    assert 1 <= counted <= sum(clock_run.injected['sent']['/clock'].values())
    assert set(ref) & {'rejected.clock_past', 'rejected.clock_future'}
    assert any(k.startswith('count.rejected.') for k in clock_run.lr.status['reference'].values)
    assert clock_run.log.first('reference', WARN, '/clock rejected') is not None
    assert sums['reference']['samples'] == round(DURATION / 1e-3) + 250  # every sample + AHEAD
    # the 1 s stall of the clock source: seen by every node that follows /clock
    for node in ('reference', 'controller', 'monitor', 'recorder'):
        assert sums[node]['counters'].get('clock_stalls', 0) >= 1, node
    t0, _ = clock_run.stall
    assert clock_run.log.first('reference', WARN, '/clock stalled', after=t0) is not None
