"""The plant node in a real loop: watchdog, command validation, real-time pacing.

Every run has its own ROS domain (``allocate_domain``) and localhost discovery.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import JointState

from servo_ros.interface import COMMAND
from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.node import ERROR, OK
from servo_ros.ros.qos import STEP_QOS, set_stamp
from servo_ros.ros.run_options import RunOptions
from tests.nodes.loop_helpers import (
    GENEROUS_TIMEOUTS,
    assert_no_process_left,
    offline,
    plant_log,
    run_loop,
    write,
)

pytestmark = pytest.mark.ros


@pytest.fixture(autouse=True)
def _localhost(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def _wait(lr: LoopRun, cond: object, timeout: float, what: str) -> None:
    t_end = time.monotonic() + timeout
    while not cond():  # type: ignore[operator]
        assert time.monotonic() < t_end, f'timed out waiting for {what}'
        lr.spin(0.02)


def _plant(lr: LoopRun, key: str) -> str:
    st = lr.status.get('plant')
    return st.values.get(key, '') if st is not None else ''


WATCHDOG = 0.2  # [s] short enough to see, long enough not to trip on scheduling stalls


def test_killed_controller_zeroes_the_drive_and_a_restart_resumes(tmp_path: Path) -> None:
    extra = write(
        tmp_path / 'wd.yaml',
        f"""\
/**:
  ros__parameters:
    duration: 600.0
plant:
  ros__parameters:
    watchdog_timeout: {WATCHDOG}
""",
    )
    # a moving reference keeps the drive away from zero while the controller runs
    opts = RunOptions(
        scenario='sine_tracking',
        extra_files=(extra,),
        run_dir=tmp_path / 'run',
        nodes=('controller', 'reference', 'plant'),
    )
    with LoopRun(opts) as lr:
        lr.wait_ready()
        _wait(lr, lambda: int(_plant(lr, 'steps') or 0) > 1500, 30, '1500 steps')
        lr.kill('controller')
        t_dead = time.perf_counter()  # the plant's wall clock too (CLOCK_MONOTONIC)
        _wait(lr, lambda: lr.status['plant'].level == ERROR, 10, 'the watchdog ERROR')
        assert 'watchdog' in lr.status['plant'].message
        lr.spin(0.5)  # zero-drive steps at wall pace
        commands_dead = int(_plant(lr, 'count.commands'))
        lr.spawn('controller')
        _wait(  # what is asserted below: 1500 commands of the restarted controller
            lr,
            lambda: (
                lr.status['plant'].level == OK
                and int(_plant(lr, 'count.commands')) > commands_dead + 1600
            ),
            60,
            'the loop to resume',
        )
    pl = lr.summaries()['plant']
    c = pl['counters']
    assert c['watchdog_trips'] >= 1 and c['watchdog_resumes'] >= 1
    # the kill's trip: the last one whose unanswered state went out before the controller was
    # dead (a loaded machine can stall the controller past the timeout before the kill, which
    # trips the watchdog as well; a trip after the restart has a state after it)
    i = max(j for j, w in enumerate(pl['trip_wall']) if w['state'] <= t_dead)
    # trip = timeout after the last state, detected by a poll scheduled at that very time;
    # 0.25 s covers the scheduling stalls of a loaded test machine
    t_trip, latency = pl['trips'][i]
    assert WATCHDOG <= latency < WATCHDOG + 0.25
    wall = pl['trip_wall'][i]  # the same trip in wall time (perf_counter [s])
    assert wall['trip'] - wall['state'] == pytest.approx(latency, abs=1e-9)
    assert wall['hold_end'] is None or wall['hold_end'] <= wall['state']
    log = plant_log(lr.run_dir)
    zero = (log['drive'] == 0.0) & (log['applied'] == 0.0)
    k0 = round(t_trip / 1e-3)  # the first zero-drive step of the trip
    assert zero[k0] and not zero[k0 - 1]
    # the controller drove from the end of the previous trip (or the start) to the kill
    k_prev = 10
    if i > 0:
        k_prev = round(pl['trips'][i - 1][0] / 1e-3)
        k_prev += int(np.argmin(zero[k_prev:]))
    assert not np.any(zero[k_prev:k0])
    k1 = k0 + int(np.argmin(zero[k0:]))  # first commanded step after it: the resumption
    assert k1 - k0 >= 0.25 / 1e-3  # at least 0.5 s of wall-pace zero-drive steps (1 kHz)
    assert np.count_nonzero(log['drive'][k1:] != 0.0) > 1500  # the restarted controller drives
    assert_no_process_left(lr.run_dir)


def _command(stamp_ns: int, effort: list[float], name: str = 'table') -> JointState:
    m = JointState(name=[name], effort=effort)
    set_stamp(m.header.stamp, stamp_ns)
    return m


def test_bad_commands_and_parameters_change_nothing(tmp_path: Path) -> None:
    extra = write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS)
    opts = RunOptions(
        scenario='large_step', duration=3.0, extra_files=(extra,), run_dir=tmp_path / 'run'
    )
    results: dict[str, object] = {}
    bad = [
        _command(0, [math.nan]),
        _command(0, [math.inf]),
        _command(0, [1e6]),  # beyond any configurable clamp
        _command(0, [1.0, 2.0]),  # malformed
        _command(-1_000_000_000, [1.0]),  # a valid drive with a stamp in the past
        _command(10**15, [1.0]),  # ... and one in the future
    ]

    def during(lr: LoopRun) -> None:
        pub = results['pub']
        for m in bad:
            pub.publish(m)  # type: ignore[attr-defined]
        cli = AsyncParameterClient(lr.probe, 'controller')
        calls = {
            'range': cli.set_parameters([Parameter('kg', value=-5.0)]),
            'atomic': cli.set_parameters_atomically(
                [Parameter('integral_gain', value=100.0), Parameter('tau_zero', value=30.0)]
            ),
            'read_only': cli.set_parameters([Parameter('lead_stages', value=3)]),
        }
        _wait(lr, lambda: all(f.done() for f in calls.values()), 20, 'parameter replies')
        results.update({k: f.result() for k, f in calls.items()})
        got = cli.get_parameters(['kg', 'integral_gain', 'tau_zero', 'lead_stages'])
        _wait(lr, got.done, 20, 'get_parameters')
        results['after'] = [v.double_value or v.integer_value for v in got.result().values]

    def start_hook(lr: LoopRun) -> None:
        pub = lr.probe.create_publisher(JointState, COMMAND, STEP_QOS)
        results['pub'] = pub

    from servo_ros.ros.summary import run_summary

    with LoopRun(opts) as lr:
        start_hook(lr)
        lr.wait_ready()
        assert results['pub'].get_subscription_count() >= 1  # type: ignore[attr-defined]
        during(lr)
        assert lr.wait_done(120)
    out = run_summary(lr)
    assert_no_process_left(lr.run_dir)
    counters = lr.summaries()['plant']['counters']
    assert {k: v for k, v in counters.items() if k.startswith('rejected.')} == {
        'rejected.non_finite': 2,
        'rejected.out_of_range': 1,
        'rejected.malformed': 1,
        'rejected.past': 1,
        'rejected.future': 1,
    }
    assert not results['range'].results[0].successful  # type: ignore[attr-defined]
    assert not results['atomic'].result.successful  # type: ignore[attr-defined]
    assert 'tau_pole' in results['atomic'].result.reason  # type: ignore[attr-defined]
    assert not results['read_only'].results[0].successful  # type: ignore[attr-defined]
    s = offline('large_step', (extra,), 3.0)
    loop = lr.scenario.loop
    assert results['after'] == [
        loop.amplifier.kg,
        loop.integral.gain,
        loop.integral.tau_zero,
        loop.derivative.lead_stages,
    ]
    # nothing of it reached the integrator or the controller: simulate, bit for bit
    log = plant_log(lr.run_dir)
    assert np.array_equal(log['theta'], s.theta) and np.array_equal(log['drive'], s.drive)
    assert out['matches_simulate'] is True


def test_realtime_run_holds_its_rate(tmp_path: Path) -> None:
    """The schedule is absolute (``t0 + k h``): delays never accumulate, on any load.

    Each step's lateness as the plant measured it (``now - deadline``) must be what an
    absolute schedule gives from its step times, ``t_k - t_0 - k h + lateness_0``; a
    schedule that restarted from a late step would differ by that delay from then on.  The
    least-squares period then differs from ``h`` only by the slope of the lateness: at
    most ``(max - min lateness)`` times the largest weight sum of the fit (exact, below),
    which on an idle machine is a few ppm and under load grows with the stalls, not with
    the run.
    """
    h = 1e-3
    out, _ = run_loop(
        RunOptions(scenario='large_step', realtime=True, duration=2.0, run_dir=tmp_path / 'run')
    )
    rt = out['realtime']
    assert out['steps'] == 2000
    with np.load(tmp_path / 'run' / 'plant_realtime.npz') as d:
        t, late = np.asarray(d['step_s']), np.asarray(d['lateness_s'])
    k = np.arange(t.size, dtype=np.float64)
    assert t.size == late.size == 2000
    absolute = (t - t[0]) - k * h + late[0]
    # perf_counter values near 1e4 s: rounding of t_k - t_0 - k h stays below 1e-9 s
    assert np.max(np.abs(late - absolute)) < 1e-9, 'the schedule is not t0 + k h'
    assert np.min(late) >= 0.0  # never before its deadline
    w = (k - k.mean()) / np.sum((k - k.mean()) ** 2)  # the fit's slope = sum w_k t_k
    bound = (late.max() - late.min()) * np.sum(w[w > 0])
    assert abs(rt['period_fit_s'] - h) <= bound + 1e-12, (rt['period_fit_s'], bound)
