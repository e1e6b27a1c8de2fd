"""Plant-side rules without ROS: command validation, flow control, step log, period figures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from servo_ros.nodes.stepping import CommandGate, FlowGate, PeriodStats, StepLog, percentiles

H = 1_000_000  # 1 ms in [ns]


def test_gate_lockstep_accepts_only_the_current_stamp() -> None:
    g = CommandGate(1e3, lockstep=True)
    assert g.reason(['table'], [0.5], 5 * H, 5 * H) == ''
    assert g.reason(['table'], [0.5], 4 * H, 5 * H) == 'past'
    assert g.reason(['table'], [0.5], 6 * H, 5 * H) == 'future'


def test_gate_rejects_bad_values_before_looking_at_the_stamp() -> None:
    g = CommandGate(1e3, lockstep=True)
    assert g.reason(['table'], [math.nan], 0, 0) == 'non_finite'
    assert g.reason(['table'], [-math.inf], 0, 0) == 'non_finite'
    assert g.reason(['table'], [1e3 + 1e-9], 0, 0) == 'out_of_range'
    assert g.reason(['table'], [1.0, 2.0], 0, 0) == 'malformed'
    assert g.reason(['other'], [1.0], 0, 0) == 'malformed'
    assert g.reason(['table'], [], 0, 0) == 'malformed'
    assert g.reason(['table'], [-1e3], 0, 0) == ''  # the bound itself is sane


def test_gate_realtime_takes_the_newest_not_older_than_accepted() -> None:
    g = CommandGate(1e3, lockstep=False)
    assert g.reason(['table'], [1.0], 3 * H, 5 * H) == ''  # late answer: still the newest
    assert g.reason(['table'], [1.0], 3 * H, 5 * H) == 'past'  # duplicate
    assert g.reason(['table'], [1.0], 2 * H, 5 * H) == 'past'
    assert g.reason(['table'], [1.0], 5 * H, 5 * H) == ''
    assert g.reason(['table'], [1.0], 6 * H, 5 * H) == 'future'


def test_flow_gate_lag_in_samples_for_counts_and_stamps() -> None:
    f = FlowGate(10, H)
    f.watch('/r', 'count')
    f.watch('/m', 'stamp')
    assert not f.blocked(100, 100 * H)  # nobody reported: nothing to wait for
    assert f.report('/r', 95, 100, 99 * H, 0.0) == ''  # 100 published, 95 received
    assert f.report('/m', 89 * H, 100, 99 * H, 0.0) == ''  # handled samples 0..89 of 0..99
    assert f.lag(100, 100 * H) == (10, '/m')
    assert not f.blocked(100, 100 * H)
    assert f.blocked(101, 101 * H)  # monitor 11 behind
    f.forget('/m')
    assert f.lag(101, 101 * H) == (6, '/r')
    with pytest.raises(ValueError, match='kind'):
        f.watch('/x', 'bytes')


def test_flow_gate_rejects_backwards_and_impossible_reports() -> None:
    f = FlowGate(10, H)
    f.watch('/r', 'count')
    f.watch('/m', 'stamp')
    # 100 states published, the newest stamped 99 h
    assert f.report('/r', 50, 100, 99 * H, 0.0) == ''
    assert f.report('/r', 49, 100, 99 * H, 0.0) == 'past'  # backwards
    assert f.report('/r', 0, 100, 99 * H, 0.0) == 'past'
    assert f.report('/r', 101, 100, 99 * H, 0.0) == 'future'  # more than was published
    assert f.report('/r', 2**64 - 1, 100, 99 * H, 0.0) == 'future'
    assert f.report('/r', 100, 100, 99 * H, 0.0) == ''  # everything: the bound itself
    assert f.report('/m', 100 * H, 100, 99 * H, 0.0) == 'future'  # a stamp not published
    assert f.report('/m', 99 * H, 100, 99 * H, 0.0) == ''
    assert f.report('/m', 99 * H - 1, 100, 99 * H, 0.0) == 'past'
    assert f.progress == {'/r': 100, '/m': 99 * H}  # rejected reports changed nothing
    # a forgotten reader comes back only by moving forward, never by a lower report
    f.forget('/r')
    assert f.report('/r', 90, 120, 119 * H, 0.0) == 'past'
    assert f.report('/r', 100, 120, 119 * H, 0.0) == ''  # the same again: still forgotten
    assert '/r' not in f.progress
    assert f.report('/r', 101, 120, 119 * H, 0.0) == ''
    assert f.progress['/r'] == 101


def test_flow_gate_silent_readers_are_the_blocking_ones_that_do_not_move() -> None:
    f = FlowGate(10, H)
    f.watch('/r', 'count')
    f.watch('/m', 'stamp')
    f.report('/r', 80, 100, 99 * H, 1.0)  # 20 behind at t = 1 s: blocks
    f.report('/m', 95 * H, 100, 99 * H, 1.5)  # 4 behind: does not block
    assert f.silent(100, 100 * H, 1.9, 1.0) == []  # quiet for 0.9 s only
    assert f.silent(100, 100 * H, 2.0, 1.0) == ['/r']  # /m has not moved either, but waits
    f.report('/r', 85, 100, 99 * H, 2.0)  # it moved: alive
    assert f.silent(100, 100 * H, 2.5, 1.0) == []


def test_step_log_round_trip(tmp_path: object) -> None:
    log = StepLog(2)
    big = 1_797_000_000_123_456_789  # a system-time stamp: needs int64, not float64
    for k in range(3000):  # grows past its capacity
        log.add(big + k * H, 0.1 * k, -0.2 * k, 1.5, 1.25)
    path = tmp_path / 'p.npz'  # type: ignore[operator]
    log.save(path)
    d = np.load(path)
    assert len(log) == 3000
    assert d['stamp_ns'][-1] == big + 2999 * H
    assert d['theta'][7] == 0.1 * 7 and d['applied'][0] == 1.25


def test_period_stats_of_an_exact_schedule() -> None:
    h = 1e-3
    st = PeriodStats(h, late_after=0.5 * h)
    for k in range(101):
        st.step(10.0 + k * h, 0.0)
    st.step(10.0 + 101 * h + 0.6 * h, 0.6 * h)  # one late step
    r = st.report()
    assert r['late_steps'] == 1
    assert r['jitter_max_s'] == pytest.approx(0.6 * h, rel=1e-9)
    assert r['jitter_p50_s'] < 1e-12
    # the fit over 102 steps moves by far less than the single 0.6 h excursion
    assert abs(r['period_fit_s'] - h) < 0.6 * h / 50


def test_percentiles_empty_is_nan() -> None:
    assert all(math.isnan(v) for v in percentiles(np.empty(0)).values())
