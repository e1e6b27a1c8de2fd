"""Fault 4: garbage on every input topic (lockstep).

A second node (:mod:`tools.faults.garbage`) publishes, while the loop runs, NaN and Inf
values, huge values (1e300), wrong array lengths and names, stamps going backwards, and
bursts of backwards-stamped messages at 10x the loop rate, on one input topic per run.
Every message is invalid by a rule the receiving node can check alone (see the injector's
docstring), so the asserted outcome is the same for every topic:

* every node survives (exit status 0 at the end);
* the node that reads the topic rejects each garbage message, counts it under
  ``rejected.<reason>`` and reports the counts on ``/diagnostics``;
* the trajectory equals ``simulate`` bit for bit (nothing of the garbage reached the loop);
* the monitor raises no alarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from servo_ros.errors import TransportError
from servo_ros.offline.record import load_run
from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.run_options import RunOptions
from servo_ros.ros.summary import run_summary
from tests.faults.helpers import (
    GENEROUS,
    Injector,
    StatusLog,
    live_pids,
    offline,
    params_file,
    plant_log,
    report,
    require,
)

pytestmark = [pytest.mark.ros, pytest.mark.faults]

DURATION = 3.0
READER = {
    '/turntable/command': 'plant',
    '/turntable/joint_states': 'controller',
    '/reference': 'controller',
    '/controller/state': 'monitor',
    '/clock': 'reference',
    '/recorder/progress': 'plant',
    '/monitor/progress': 'plant',
    '/parameter_events': 'monitor',
}
"""The node whose input each topic is (in lockstep)."""


@dataclass
class GarbageRun:
    lr: LoopRun
    log: StatusLog
    sent: dict[str, int]
    total: int
    summary: dict[str, Any]
    extra: Path
    bag: Path | None
    error: str


def garbage_run(
    tmp: Path,
    topic: str,
    *,
    bag: bool = False,
    args: tuple[str, ...] = (),
    duration: float = DURATION,
) -> GarbageRun:
    """One lockstep run with garbage on ``topic``; a node failure is recorded, not raised."""
    extra = params_file(tmp / 'p.yaml', GENEROUS)
    bag_dir = tmp / 'bag' if bag else None
    opts = RunOptions(
        scenario='large_step',
        duration=duration,
        extra_files=(extra,),
        bag=bag_dir,
        run_dir=tmp / 'run',
    )
    log = StatusLog()
    error = ''
    sent: dict[str, int] = {}
    with LoopRun(opts, on_status=log) as lr:
        inj = Injector(lr, 'garbage', ['--topic', topic, *args], 'garbage')
        try:
            lr.wait_ready()
            inj.wait_ready(lr)
            res = inj.result(lr)
            sent = res['sent'][topic]
            if not lr.wait_done(120):
                error = 'the run did not finish in 120 s (a node hangs)'
        except TransportError as exc:  # a node died: the test asserts on it
            error = f'{type(exc).__name__}: {exc}'
        finally:
            inj.stop()
    summary = run_summary(lr) if not error else {}
    require(live_pids(lr.run_dir) == [], 'processes left behind')
    total = sum(sent.values())
    report(f'garbage on {topic}', sent=sent, error=error)
    return GarbageRun(lr, log, sent, total, summary, extra, bag_dir, error)


def rejected(counters: dict[str, int]) -> dict[str, int]:
    """``rejected.<reason>`` counters without the prefix."""
    return {
        k.removeprefix('rejected.'): v for k, v in counters.items() if k.startswith('rejected.')
    }


def assert_contract(g: GarbageRun, topic: str, *, exact: bool = True) -> None:
    """The common outcome (module docstring) for garbage on ``topic``.

    ``exact``: every garbage message must be counted; otherwise at least one and at most all
    (a best-effort, depth-1 subscription such as the reference's ``/clock`` may see a
    message overwritten by the next one before it takes it).
    """
    assert g.error == '', g.error
    codes = g.lr.exit_codes
    assert all(codes[n] == 0 for n in g.lr.node_names), codes
    node = READER[topic]
    counters = g.lr.summaries()[node]['counters']
    got = rejected(counters)
    if exact:
        assert sum(got.values()) == g.total, (got, g.sent)
    else:
        assert 1 <= sum(got.values()) <= g.total, (got, g.sent)
    # ... and reported on /diagnostics (the node's last status)
    diag = g.lr.status[node].values
    assert {k: int(v) for k, v in diag.items() if k.startswith('count.rejected.')} == {
        f'count.rejected.{k}': v for k, v in got.items()
    }
    s = offline('large_step', (g.extra,), g.lr.opts.duration)
    log = plant_log(g.lr.run_dir)
    assert np.array_equal(log['theta'], s.theta) and np.array_equal(log['drive'], s.drive)
    assert g.summary['matches_simulate'] is True
    mon = g.lr.summaries()['monitor']
    assert mon['alarms'] == {}


# -- the plant's command input --------------------------------------------------------------
@pytest.mark.fast_faults
def test_plant_rejects_garbage_commands(tmp_path: Path) -> None:
    g = garbage_run(tmp_path, '/turntable/command', bag=True)
    assert_contract(g, '/turntable/command')
    got = rejected(g.lr.summaries()['plant']['counters'])
    s = g.sent
    assert got == {
        'non_finite': s['nan'] + s['inf'],
        'out_of_range': s['huge'],
        'malformed': s['length'],
        'past': s['backwards'] + s['burst'],
    }
    # the recorder recorded the garbage as it came: nothing lost, nothing invented
    assert g.bag is not None
    rec = load_run(g.bag)
    assert rec.counts['/turntable/command'] == len(plant_log(g.lr.run_dir)['theta']) + g.total
    eff = rec.topics['command']
    assert int(np.count_nonzero(~np.isfinite(eff.effort).all(axis=1))) >= s['nan'] + s['inf']


# -- the controller's inputs ------------------------------------------------------------------
def _controller_reasons(g: GarbageRun) -> None:
    """Each kind under its reason: the value rules come before the stamp rule, and a
    backwards stamp (``newest - j h``, j >= 1) is never newer than the answered state: the
    plant publishes state ``newest`` only after the command for ``newest - h``."""
    got = rejected(g.lr.summaries()['controller']['counters'])
    s = g.sent
    assert got == {
        'non_finite': s['nan'] + s['inf'],
        'out_of_range': s['huge'],
        'malformed': s['length'],
        'past': s['backwards'] + s['burst'],
    }


def test_controller_rejects_garbage_states(tmp_path: Path) -> None:
    g = garbage_run(tmp_path, '/turntable/joint_states')
    assert_contract(g, '/turntable/joint_states')
    _controller_reasons(g)


def test_controller_rejects_garbage_references(tmp_path: Path) -> None:
    g = garbage_run(tmp_path, '/reference')
    assert_contract(g, '/reference')
    _controller_reasons(g)


# -- the monitor's inputs ---------------------------------------------------------------------
def test_monitor_rejects_garbage_controller_states(tmp_path: Path) -> None:
    assert_contract(garbage_run(tmp_path, '/controller/state'), '/controller/state')


def test_monitor_rejects_garbage_parameter_events(tmp_path: Path) -> None:
    assert_contract(garbage_run(tmp_path, '/parameter_events'), '/parameter_events')


# -- the reference's input and the plant's flow control -------------------------------------
def test_reference_rejects_garbage_clock(tmp_path: Path) -> None:
    g = garbage_run(tmp_path, '/clock', bag=True)
    assert_contract(g, '/clock', exact=False)
    # backwards/zero/burst are in the past, 1000 s ahead and 2**31 s far ahead: the reference
    # took none of them and published every real sample (plus the AHEAD ones)
    got = rejected(g.lr.summaries()['reference']['counters'])
    assert set(got) <= {'clock_past', 'clock_future'}, got
    assert g.lr.summaries()['reference']['samples'] == round(DURATION / 1e-3) + 250
    assert g.log.first('reference', 1, '/clock rejected') is not None  # WARN


def test_plant_rejects_garbage_progress(tmp_path: Path) -> None:
    from tests.faults.helpers import WARN

    # The progress garbage starts only once the injector has matched and the recorder has
    # reported (its first report may be a legitimate 0), and takes about 1 s of wall time.
    # The loop does not wait for the injector: at 1977 steps/s (idle, after issue 13's
    # speed-up) a run of 5 x 3 s of sim time ended 0.26 s before the first garbage (sent at
    # the recorder's report 11187 of 15000).  Fifteen times as long: ~15 s of margin.
    g = garbage_run(tmp_path, '/recorder/progress', bag=True, duration=15 * DURATION)
    assert_contract(g, '/recorder/progress')
    # 0 is below the recorder's last report, 2**64-1 beyond anything the plant published
    got = rejected(g.lr.summaries()['plant']['counters'])
    s = g.sent
    assert got == {'progress_past': s['backwards'] + s['burst'], 'progress_future': s['huge']}
    assert 'rejected progress reports' in ' '.join(
        x.message for x in g.log.of('plant', WARN)
    )  # WARN at the next report, naming the cause


def test_garbage_kinds_are_all_invalid() -> None:
    """The injector's messages break a rule a node can check alone (no ROS needed)."""
    from servo_ros.errors import ConfigError
    from tools.faults.garbage import CLOCK_KINDS, KINDS, kinds_for

    assert kinds_for('/turntable/command') == KINDS
    assert kinds_for('/clock') == CLOCK_KINDS
    assert kinds_for('/clock', ('nan', 'backwards')) == ('backwards',)
    with pytest.raises(ConfigError, match='not a loop input'):
        kinds_for('/rosout')
    # 'huge' is finite and beyond anything valid: the largest command and every state range
    from servo_ros.core.schema import spec
    from servo_ros.ros.qos import MAX_COMMAND
    from tools.faults.garbage import HUGE

    limits = [MAX_COMMAND] + [spec(n).hi or 0.0 for n in ('initial_theta', 'initial_omega')]
    assert math.isfinite(HUGE) and all(1e6 * x < HUGE for x in limits)
