"""Plant-side rules without ROS: command validation, flow control, step log, period figures."""

from __future__ import annotations

import math
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from servo_ros.ros.spill import BLOCK_ROWS
from servo_ros.ros.stepping import (
    SENT_RING,
    CommandGate,
    FlowGate,
    PeriodStats,
    StepLog,
    percentiles,
)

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


def _members(path: Path) -> dict[str, bytes]:
    """The ``.npy`` members of an ``.npz`` (the zip's own time stamps aside)."""
    with zipfile.ZipFile(path) as z:
        return {n: z.read(n) for n in z.namelist()}


def test_step_log_spilled_to_disk_saves_the_same_file(tmp_path: Path) -> None:
    n = 2 * BLOCK_ROWS + 123  # two blocks in the file, a partial one in RAM
    k = np.arange(n)
    ref = {
        'stamp_ns': 1_797_000_000_123_456_789 + k * H + k % 3,
        'theta': np.sin(1e-3 * k),
        'omega': np.cos(1e-3 * k) * -0.0,  # signed zeros survive
        'drive': 1.5 + 1e-9 * k,
        'applied': np.where(k % 5 == 0, math.nan, 0.25 * k),
    }
    log = StepLog(0, directory=tmp_path)  # 0: unknown length, full-size blocks
    for row in zip(*(ref[c].tolist() for c in ref), strict=True):
        log.add(*row)
    assert len(log) == n and log._rows.spilled == 2 * BLOCK_ROWS
    log.save(tmp_path / 'new.npz')
    np.savez(tmp_path / 'ref.npz', **ref)  # what the in-RAM log wrote: plain arrays
    assert _members(tmp_path / 'new.npz') == _members(tmp_path / 'ref.npz')
    log.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['new.npz', 'ref.npz']


def test_period_stats_figures_cover_every_block(tmp_path: Path) -> None:
    h = 1e-3
    n = 2 * BLOCK_ROWS + 500
    rng = np.random.default_rng(5)
    t = 100.0 + np.arange(n) * h + rng.uniform(0.0, 2e-4, n)
    t[3] += 0.05  # the worst jitter and latency sit in the first block (now on disk)
    lat = rng.uniform(1e-5, 5e-4, n - 7)
    lat[10] = 0.02
    st = PeriodStats(h, late_after=0.5 * h, directory=tmp_path)
    for x in t.tolist():
        st.step(x, 0.0)
    for x in lat.tolist():
        st.latency(x)
    assert st.n_steps == n and st.t_first == t[0] and st.t_last == t[-1]
    r = st.report()
    per = np.diff(t)
    jit = np.abs(per - h)
    k = np.arange(n, dtype=np.float64)
    # the same numpy operations on the whole record: equal to the last bit
    assert r['period_mean_s'] == float(np.mean(per))
    assert r['period_std_s'] == float(np.std(per))
    assert r['period_fit_s'] == float(np.polyfit(k, t - t[0], 1)[0])
    assert r['jitter_max_s'] == float(np.max(jit)) and r['latency_max_s'] == 0.02
    assert r['jitter_p99_s'] == float(np.percentile(jit, 99.0))
    assert r['latency_p50_s'] == float(np.percentile(lat, 50.0))
    assert st.live()['jitter_max_s'] == r['jitter_max_s']  # running max: exact too
    st.save(tmp_path / 'rt.npz')
    with np.load(tmp_path / 'rt.npz') as d:
        assert d['step_s'].tobytes() == t.tobytes() and d['latency_s'].tobytes() == lat.tobytes()
    st.close()
    assert st.report() == r  # the summary, written after finish(), still has its figures
    assert sorted(p.name for p in tmp_path.iterdir()) == ['rt.npz']


def test_command_latency_is_measured_from_the_state_it_answers() -> None:
    # the states' own send times, not k nominal periods before the newest: state 5 went out
    # 0.8 ms late, so an answer to state 3 that arrives just after it is 2.8 ms old, though
    # the nominal estimate (newest send time - 2 h) would say 1.0 ms
    h = 1e-3
    st = PeriodStats(h, late_after=0.5 * h)
    sent = {k: 10.0 + k * h + (8e-4 if k == 5 else 0.0) for k in range(6)}
    for k, t in sent.items():
        st.sent(k, t)
    now = sent[5] + 1e-6
    assert st.answered(3, now) == pytest.approx(now - sent[3], abs=1e-12)
    assert st.answered(5, now) == pytest.approx(1e-6, abs=1e-12)
    # past the ring: k periods before the newest known send time
    for k in range(6, SENT_RING + 6):
        st.sent(k, 10.0 + k * h)
    newest = SENT_RING + 5
    t_new = 10.0 + newest * h
    assert st.answered(2, t_new + 1e-6) == pytest.approx((newest - 2) * h + 1e-6, abs=1e-9)
    with_ring = st.report()['latency_max_s']
    assert with_ring == pytest.approx((newest - 2) * h + 1e-6, abs=1e-9)
    st.close()


def test_period_stats_memory_does_not_grow_with_the_run() -> None:
    h = 1e-3
    n = 3 * BLOCK_ROWS
    times = (np.arange(n) * h).tolist()
    st = PeriodStats(h, late_after=0.5 * h)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for x in times:
            st.step(x, 0.0)
            st.latency(2e-4)
        grown = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    # kept in RAM, 3 blocks of step times and latencies would be 2 x 8 x n = 786 KiB (as
    # Python float lists ~2 x 33 x n); spilled, only two file objects (~8 KiB each) appear
    assert grown < 64 * 1024
    st.close()


def test_percentiles_empty_is_nan() -> None:
    assert all(math.isnan(v) for v in percentiles(np.empty(0)).values())
