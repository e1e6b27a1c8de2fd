"""Fault 7: message loss, and whether the monitor and ``check`` detect and count the gaps.

Every loop topic is written reliably, so DDS repairs what the transport loses; only the
monitor's ``/controller/state`` reader may be best effort (``state_reliability``).  Loss is
induced in two ways:

* **bag rewrite** (:func:`tools.faults.bagdrop.drop_messages`): a recording copied with
  chosen messages left out; ``check`` must count the missing ones per topic exactly;
* **lossy relay** (:mod:`tools.faults.relay`): the monitor reads ``/controller/state``
  through a relay that drops 5 % of it (seeded, remap ``-r``); the monitor must count the gaps
  it sees, and ``check`` must find them in the recording of the monitor's output
  (``/monitor/lyapunov``; the recorder reads the real ``/controller/state``: the controller
  reports ready only once each loop node that reads that topic -- monitor and recorder -- is
  matched, so only one of them can be moved to the relay's topic).  Twice: reliable
  throughout, and best effort (the relay publishes best effort, the monitor subscribes with
  ``state_reliability: best_effort``), where the monitor must count exactly the samples the
  relay dropped -- the same stamps -- and nothing else.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from servo_ros.core.schema import spec
from servo_ros.offline.checks import run_checks
from servo_ros.offline.record import load_run
from tests.faults.helpers import report
from tests.offline.synth import write_simulated_bag
from tools.faults.bagdrop import drop_messages

pytestmark = [pytest.mark.faults]

JS, CMD, CTL = '/turntable/joint_states', '/turntable/command', '/controller/state'
LYA, CLK, REF = '/monitor/lyapunov', '/clock', '/reference'
ROLE = {
    JS: 'state',
    CMD: 'command',
    CTL: 'controller',
    LYA: 'lyapunov',
    CLK: 'clock',
    REF: 'reference',
}


@pytest.fixture(scope='module')
def clean_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A complete loop bag (simulated, 1 s of large_step): ``check``'s integrity passes."""
    return write_simulated_bag(
        'large_step', tmp_path_factory.mktemp('loss'), 'clean', duration=1.0
    )


def _integrity(bag: Path) -> Any:
    return next(c for c in run_checks(load_run(bag)).checks if c.name == 'integrity')


@pytest.mark.fast_faults
def test_clean_bag_passes_integrity(clean_bag: Path) -> None:
    c = _integrity(clean_bag)
    assert c.verdict == 'pass', c.reason


@pytest.mark.fast_faults
def test_check_counts_dropped_messages_per_topic(clean_bag: Path, tmp_path: Path) -> None:
    drop = {
        JS: [100, 101, 500],  # two adjacent, one alone
        CMD: [200, 700],
        CTL: [300],
        LYA: [400, 401, 402],
        CLK: [600],
        REF: [800],
    }
    res = drop_messages(clean_bag, tmp_path, 'lossy', indices=drop)
    assert res.dropped == {t: len(v) for t, v in drop.items()}
    c = _integrity(res.bag)
    assert c.verdict == 'fail'
    f = c.figures
    assert f['missing_samples'] == 3  # table states: the sample grid has 3 holes
    assert f['samples'] == 1000 - 3
    # every other topic: the holes inside the run, counted against the states present
    assert f['holes'] == {ROLE[t]: len(v) for t, v in drop.items() if t != JS}
    report('bag rewrite: indexed drops', dropped=res.dropped, check=c.reason, holes=f['holes'])


@pytest.mark.fast_faults
def test_check_counts_random_loss(clean_bag: Path, tmp_path: Path) -> None:
    loss = {CMD: 0.05, CTL: 0.05, LYA: 0.05}
    res = drop_messages(clean_bag, tmp_path, 'random', loss=loss, seed=7)
    assert all(res.dropped[t] > 10 for t in loss)  # ~50 each: the test bites
    c = _integrity(res.bag)
    assert c.verdict == 'fail' and 'missing inside the run' in c.reason
    assert c.figures['missing_samples'] == 0
    assert c.figures['holes'] == {
        ROLE[t]: res.dropped.get(t, 0) for t in (CMD, CTL, REF, LYA, CLK)
    }
    report('bag rewrite: 5 % random loss', dropped=res.dropped, holes=c.figures['holes'])


# -- live: a lossy relay in front of the monitor --------------------------------------------
@dataclass
class LossyRun:
    relay: dict[str, Any]
    monitor: dict[str, Any]
    controller: dict[str, Any]
    summary: dict[str, Any]
    integrity: Any
    theta_same: bool
    lr: Any
    missing_ns: list[int]  # /controller/state stamps (recorded) without a /monitor/lyapunov
    h_ns: int  # the sample step of the recorded /controller/state stamps


def _lossy_run(tmp: Path, *, best_effort: bool) -> LossyRun:
    """3 s of large_step with the monitor behind a relay that drops 5 % (seeded)."""
    from servo_ros.ros.run_options import RunOptions
    from servo_ros.ros.summary import run_summary
    from tests.faults.helpers import (
        GENEROUS,
        Injector,
        live_pids,
        merge,
        offline,
        params_file,
        plant_log,
        require,
    )
    from tools.faults.run import FaultRun

    mine = {'monitor': {'state_reliability': 'best_effort'}} if best_effort else {}
    extra = params_file(tmp / 'p.yaml', merge(GENEROUS, mine))
    lossy = '/lossy' + CTL
    opts = RunOptions(
        scenario='large_step',
        duration=3.0,
        extra_files=(extra,),
        bag=tmp / 'bag',
        run_dir=tmp / 'run',
    )
    args = ['--from', CTL, '--to', lossy, '--loss', '0.05', '--seed', '3', '--skip', '50']
    with FaultRun(opts, remaps={'monitor': [(CTL, lossy)]}) as lr:
        relay = Injector(
            lr, 'relay', [*args, *(['--best-effort'] if best_effort else [])], 'relay'
        )
        try:
            lr.wait_ready()
            relay.wait_ready(lr)
            require(lr.wait_done(120), 'the run did not finish')
            lr.spin(0.5)  # the relay passes on what is queued
        finally:
            relay.stop()
    rec = json.loads(relay.out.read_text())
    summary = run_summary(lr)
    require(live_pids(lr.run_dir) == [], 'processes left behind')
    s = offline('large_step', (extra,), 3.0)
    same = bool(np.array_equal(plant_log(lr.run_dir)['theta'], s.theta))
    run = load_run(tmp / 'bag')
    evaluated = set(run.topics['lyapunov'].stamp_ns.tolist())
    missing = sorted(set(run.topics['controller'].stamp_ns.tolist()) - evaluated)
    mon = lr.summaries()['monitor']
    report(
        f'lossy relay 5 % on /controller/state ({rec["reliability"]})',
        relay={k: rec[k] for k in ('seen', 'passed', 'dropped', 'readers')},
        monitor_missing=mon['counters'].get('missing_samples', 0),
        gap_count=mon['gap_count'],
    )
    return LossyRun(
        rec,
        mon,
        lr.summaries()['controller'],
        summary,
        _integrity(tmp / 'bag'),
        same,
        lr,
        missing,
        int(np.min(np.diff(run.topics['controller'].stamp_ns))),
    )


@pytest.fixture(scope='module')
def reliable_run(tmp_path_factory: pytest.TempPathFactory) -> LossyRun:
    """The relay run, reliable throughout."""
    return _lossy_run(tmp_path_factory.mktemp('lossy_reliable'), best_effort=False)


@pytest.fixture(scope='module')
def best_effort_run(tmp_path_factory: pytest.TempPathFactory) -> LossyRun:
    """The relay run with its output and the monitor's reader best effort."""
    return _lossy_run(tmp_path_factory.mktemp('lossy_best_effort'), best_effort=True)


@pytest.fixture(params=['reliable_run', 'best_effort_run'])
def lossy_run(request: pytest.FixtureRequest) -> LossyRun:
    """Each of the two relay runs."""
    run: LossyRun = request.getfixturevalue(request.param)
    return run


@pytest.mark.ros
def test_loss_before_the_monitor_leaves_the_loop_alone(lossy_run: LossyRun) -> None:
    assert lossy_run.theta_same and lossy_run.summary['matches_simulate'] is True
    assert lossy_run.relay['seen'] == lossy_run.controller['counters']['commands']
    assert lossy_run.relay['dropped'] > 50  # 5 % of 3000
    # the monitor evaluated exactly what reached it
    assert lossy_run.monitor['counters']['samples'] == lossy_run.relay['passed']


@pytest.mark.ros
def test_check_finds_the_relay_losses_in_the_recording(lossy_run: LossyRun) -> None:
    f = lossy_run.integrity.figures
    n = lossy_run.relay['dropped']
    assert lossy_run.integrity.verdict == 'fail'
    # the monitor's output has a hole for every sample the relay dropped
    assert f['holes']['lyapunov'] + f['short_at_end']['lyapunov'] == n, f
    assert f['missing_samples'] == 0 and f['holes']['controller'] == 0
    # ... and only there: the stamps without a V are the ones the relay dropped
    assert lossy_run.missing_ns == sorted(lossy_run.relay['dropped_stamps_ns'])


@pytest.mark.ros
def test_monitor_counts_the_gaps(lossy_run: LossyRun) -> None:
    c = lossy_run.monitor['counters']
    gaps = sum(v for k, v in c.items() if 'gap' in k or 'missing' in k)
    assert gaps == lossy_run.relay['dropped']
    diag = lossy_run.lr.status['monitor'].values
    assert any(('gap' in k or 'missing' in k) and k.startswith('count.') for k in diag)


@pytest.mark.ros
def test_the_monitor_reads_with_the_reliability_asked_for(lossy_run: LossyRun) -> None:
    # the relay's one reader is the monitor's (a best-effort writer matches only a best-effort
    # reader; its node name may not be discovered yet when the relay gets ready)
    want = lossy_run.relay['reliability']
    assert [r['reliability'] for r in lossy_run.relay['readers']] == [want]
    assert {r['node'] for r in lossy_run.relay['readers']} <= {'monitor', '_NODE_NAME_UNKNOWN_'}


@pytest.mark.ros
def test_best_effort_gaps_are_the_relay_drops(best_effort_run: LossyRun) -> None:
    m, h = best_effort_run.monitor, best_effort_run.h_ns
    drops = sorted(best_effort_run.relay['dropped_stamps_ns'])
    assert m['counters']['missing_samples'] == len(drops)  # no transport loss on top
    # the gaps are the runs of consecutive dropped stamps: (first stamp [ns], how many)
    runs: list[tuple[int, int]] = []
    for st in drops:
        if runs and st == runs[-1][0] + runs[-1][1] * h:
            runs[-1] = (runs[-1][0], runs[-1][1] + 1)
        else:
            runs.append((st, 1))
    assert m['gap_count'] == len(runs)
    listed = [(round(g['t'] * 1e9), g['missing']) for g in m['gaps']]  # the first MAX_GAPS
    assert listed and listed == runs[: len(listed)]


@pytest.mark.ros
@pytest.mark.parametrize('value', ['reliable', 'best_effort'])
def test_state_reliability_sets_the_subscription_qos(
    value: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    import rclpy
    from rclpy.qos import ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    from servo_ros.nodes.monitor import MonitorNode
    from servo_ros.ros.domain import allocate_domain
    from servo_ros.ros.qos import RELIABILITY, STEP_QOS

    assert set(RELIABILITY) == set(spec('state_reliability').choices)
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    did, lock = allocate_domain()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=did, signal_handler_options=SignalHandlerOptions.NO)
    args = ['--ros-args', '-p', 'region_directions:=100', '-p', f'state_reliability:={value}']
    node = MonitorNode(context=ctx, cli_args=args)
    try:
        assert node._sub is not None
        qos = node._sub.qos_profile
        assert qos.reliability == ReliabilityPolicy[value.upper()]
        assert (qos.depth, qos.durability) == (STEP_QOS.depth, STEP_QOS.durability)
    finally:
        node.destroy_node()
        ctx.try_shutdown()
        lock.close()
