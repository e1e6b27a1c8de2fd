"""The loop across hosts: plant in network namespace A; controller, reference, monitor and
recorder in B; DDS only over the veth link between them (:mod:`tools.faults.netns`).

* lockstep over the link equals the single-host lockstep trajectory (``simulate``) bit for
  bit, and the link carried the loop (every command crossed it);
* pulling the cable (``ip link set down`` on A's side) trips the plant's watchdog within its
  timeout and makes the controller report a stale state; plugging it back resumes the loop;
* real time through the user-space netem bridge (the kernel here has no ``sch_netem``):
  1-5 ms of one-way delay show up in the measured command latency (+2 x delay: state out,
  command back), and the loop stays stable -- or the monitor says it is not;
* an emulated cut (every frame dropped) in real time trips the watchdog; restoring recovers.

Skipped with the reason where namespaces cannot be made (not root, no iproute2).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from servo_ros.offline.record import load_run
from tests.faults.helpers import ERROR, WARN, offline, params_file, plant_log, report
from tools.faults.netem import Netem
from tools.faults.netns import NetnsLink
from tools.faults.split import run_split

pytestmark = [pytest.mark.ros, pytest.mark.faults, pytest.mark.netns]

MakeLink = Callable[..., NetnsLink]
JS = '/turntable/joint_states'
WATCHDOG = 0.2
"""[s] plant watchdog of the cut tests (long enough not to trip on scheduling stalls)."""
SLACK = 0.25
"""[s] a trip is detected by a poll due at the timeout; a loaded machine runs it late."""


def _statuses(out: dict[str, Any], node: str, level: int | None = None) -> list[dict[str, Any]]:
    return [
        s for s in out['statuses'] if s['node'] == node and (level is None or s['level'] == level)
    ]


def _event(out: dict[str, Any], name: str) -> dict[str, Any]:
    return next(e for e in out['events'] if e['event'] == name)


@pytest.mark.fast_faults
def test_lockstep_across_the_link_equals_single_host(netns_link: MakeLink, tmp_path: Path) -> None:
    link = netns_link()
    extra = params_file(
        tmp_path / 'p.yaml',
        {'plant': {'watchdog_timeout': 5.0}, 'controller': {'stale_timeout': 5.0}},
    )
    before = link.link_counters('a')
    out = run_split(
        link,
        tmp_path / 'split',
        {'scenario': 'large_step', 'duration': 2.0, 'extra_files': [str(extra)]},
    )
    after = link.link_counters('a')
    assert out['error'] == '', out['error']
    assert _event(out, 'ready')['netns'] == {
        'plant': 'a',
        'controller': 'b',
        'reference': 'b',
        'monitor': 'b',
    }
    s = offline('large_step', (extra,), 2.0)
    log = plant_log(tmp_path / 'split' / 'run')
    assert np.array_equal(log['theta'], s.theta) and np.array_equal(log['drive'], s.drive)
    assert out['summary']['matches_simulate'] is True and out['summary']['alarms'] == []
    # the loop went over the link: each of the 2000 commands came in on A's interface
    rx = after['rx_packets'] - before['rx_packets']
    assert rx >= 2000
    report(
        'multihost lockstep',
        steps_per_s=out['summary']['steps_per_s'],
        a_rx_packets=rx,
        a_tx_packets=after['tx_packets'] - before['tx_packets'],
    )


def test_link_down_trips_the_watchdog_and_link_up_recovers(
    netns_link: MakeLink, tmp_path: Path
) -> None:
    link = netns_link()
    extra = params_file(
        tmp_path / 'p.yaml',
        {'plant': {'watchdog_timeout': WATCHDOG}, 'controller': {'stale_timeout': 0.1}},
    )
    bag = tmp_path / 'split' / 'bag'
    out = run_split(
        link,
        tmp_path / 'split',
        {'scenario': 'large_step', 'duration': 6.0, 'extra_files': [str(extra)], 'bag': str(bag)},
        plan='link_cut',
        plan_args={'at_steps': 1000, 'cut_s': 1.0},
    )
    assert out['error'] == '', out['error']
    assert link.link_is_up()
    pl = out['node_summaries']['plant']
    trips = pl['trips']
    assert pl['counters']['watchdog_trips'] >= 1 and pl['counters']['watchdog_resumes'] >= 1
    assert WATCHDOG <= trips[0][1] < WATCHDOG + SLACK
    # the controller, cut off from the plant, reported the stale state while the link was down
    down, up = _event(out, 'link_down')['t'], _event(out, 'link_up')['t']
    stale = [s for s in _statuses(out, 'controller', WARN) if down < s['t'] < up + 0.6]
    assert stale and 'stale' in stale[0]['message']
    # the plant's watchdog ERROR reached B once the link was back (reliable /diagnostics)
    err = [s for s in _statuses(out, 'plant', ERROR) if s['t'] > down]
    assert err and 'watchdog' in err[0]['message']
    # recovered: the run finished in lockstep, driven again, and settled
    assert pl['finished'] is True
    log = plant_log(tmp_path / 'split' / 'run')
    k_trip = round(trips[0][0] / 1e-3)
    assert np.all(log['drive'][k_trip : k_trip + 500] == 0.0)  # zero drive while cut off
    assert np.count_nonzero(log['drive'][-1000:]) > 900  # the controller drives again
    assert out['summary']['converged'] is True
    # the recorder in B: what the plant published while the link was down came after the
    # repair (reliable, writer history 1000 > the zero-drive steps of the cut)
    rec = load_run(bag)
    lost = int(log['theta'].size - rec.counts[JS])
    assert lost == 0
    assert np.array_equal(np.sort(rec.stamps), np.arange(log['theta'].size) * 1_000_000)
    report(
        'multihost link down 1 s (lockstep)',
        trips=pl['counters']['watchdog_trips'],
        resumes=pl['counters']['watchdog_resumes'],
        first_trip_latency_s=trips[0][1],
        zero_drive_steps=int(np.count_nonzero(log['drive'] == 0.0)),
        states_lost_by_recorder=lost,
    )


DELAYS_MS = (0.0, 1.0, 3.0, 5.0)


@pytest.fixture(scope='module')
def delay_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[float, dict[str, Any]]:
    from tools.faults.netns import cleanup_stale, udp_rtt, unavailable

    why = unavailable()
    if why:
        pytest.skip(f'network namespaces cannot be made here: {why}')
    cleanup_stale()
    tmp = tmp_path_factory.mktemp('delay')
    link = NetnsLink.new(relay=True, n=7)
    link.destroy()
    out: dict[float, dict[str, Any]] = {}
    with link, Netem(link.nsenter('r'), link.dev('ra'), link.dev('rb'), tmp / 'netem') as ne:
        for d in DELAYS_MS:
            ne.set(delay_ms=d)
            r = run_split(
                link,
                tmp / f'd{d:g}',
                {'scenario': 'large_step', 'duration': 3.0, 'realtime': True},
            )
            r['netem'] = ne.set()
            r['udp_rtt_s'] = udp_rtt(link)
            out[d] = r
    return out


@pytest.mark.parametrize('delay_ms', DELAYS_MS[1:])
def test_netem_delay_shows_in_the_command_latency(
    delay_runs: dict[float, dict[str, Any]], delay_ms: float
) -> None:
    base, run = delay_runs[0.0], delay_runs[delay_ms]
    assert base['error'] == '' and run['error'] == '', (base['error'], run['error'])
    p50 = run['summary']['realtime']['latency_p50_s']
    p50_0 = base['summary']['realtime']['latency_p50_s']
    added = p50 - p50_0
    d, h = delay_ms * 1e-3, 1e-3
    # the link itself: a UDP echo through the bridge takes 2 d longer, plus the bridge's own
    # lateness (late_p99_ms per direction, measured by the bridge) and the wake-up of the echo
    # processes on a busy 2-core machine (< 0.5 ms)
    net = run['udp_rtt_s'] - base['udp_rtt_s']
    assert 2 * d <= net < 2 * d + 2 * run['netem']['late_p99_ms'] * 1e-3 + 0.5e-3
    # the loop: the state goes A -> B and the command B -> A, and the bridge sends nothing
    # early, so every command arrives at least 2 d after the state it answers (the plant
    # measures from that state's own send time: PeriodStats.answered).  Not "the median grew
    # by 2 d": the two runs' processing medians differ by a few us (5 ms came out 2.4 us
    # short once).  A delayed message can also land while its receiver is busy with a step
    # (the plant busy-waits the last 0.2 ms before each deadline), so it is taken up to one
    # period h later at each of the two receivers: the median grows by at most 2 d + 2 h
    with np.load(Path(run['run_dir']) / 'plant_realtime.npz') as z:
        latency = z['latency_s']
    assert latency.size > 0 and float(latency.min()) >= 2 * d, float(latency.min())
    assert added <= 2 * d + 2 * h
    # stable, or the monitor says it is not (the monitor may also flag a stable run: its
    # certificate is for the loop without the extra delay)
    alarms = [a for a in run['summary']['alarms'] if a.startswith('monitor')]
    assert run['summary']['converged'] is True or alarms
    report(
        f'multihost real time, netem delay {delay_ms:g} ms',
        latency_min_ms=float(latency.min()) * 1e3,
        latency_p50_ms=p50 * 1e3,
        latency_p99_ms=run['summary']['realtime']['latency_p99_s'] * 1e3,
        baseline_p50_ms=p50_0 * 1e3,
        added_ms=added * 1e3,
        missed_steps=run['summary']['realtime']['missed_steps'],
        converged=run['summary']['converged'],
        monitor_alarms=alarms,
        bridge_late_mean_ms=run['netem']['late_mean_ms'],
        udp_rtt_added_ms=(run['udp_rtt_s'] - base['udp_rtt_s']) * 1e3,
        bridge_late_p99_ms=run['netem']['late_p99_ms'],
    )


def test_netem_cut_in_real_time_trips_the_watchdog_and_recovers(
    netns_link: MakeLink, tmp_path: Path
) -> None:
    link = netns_link(relay=True)
    extra = params_file(tmp_path / 'p.yaml', {'plant': {'watchdog_timeout': WATCHDOG}})
    with Netem(link.nsenter('r'), link.dev('ra'), link.dev('rb'), tmp_path / 'netem') as ne:
        out = run_split(
            link,
            tmp_path / 'split',
            {
                'scenario': 'large_step',
                'duration': 5.0,
                'realtime': True,
                'extra_files': [str(extra)],
            },
            plan='netem_cut',
            plan_args={'control': str(ne.control_path), 'after_s': 1.5, 'cut_s': 1.0},
        )
        stats = ne.set()
    assert out['error'] == '', out['error']
    assert sum(stats['cut_dropped']) > 1000  # the cut really dropped the traffic
    pl = out['node_summaries']['plant']
    c = pl['counters']
    assert c['watchdog_trips'] >= 1 and c['watchdog_resumes'] >= 1
    cut = _event(out, 'cut')['t'] - _event(out, 'ready')['t']
    # the first trip: a watchdog timeout after the last command before the cut
    t_trip, latency = pl['trips'][0]
    assert WATCHDOG <= latency < WATCHDOG + SLACK
    assert cut - 0.5 < t_trip < cut + 1.0 + WATCHDOG  # (sim time ~ wall time since the start)
    log = plant_log(tmp_path / 'split' / 'run')
    assert np.count_nonzero(log['drive'][-1000:]) > 900  # driven again after the restore
    assert pl['finished'] is True
    report(
        'multihost real time, netem cut 1 s',
        trips=c['watchdog_trips'],
        resumes=c['watchdog_resumes'],
        first_trip_latency_s=latency,
        cut_dropped_frames=stats['cut_dropped'],
    )
