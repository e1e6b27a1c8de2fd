"""The /clock watch of the sim-time nodes: the rules of its module docstring, on a fake wall
clock (no ROS graph)."""

from __future__ import annotations

from collections import Counter

import pytest

from servo_ros.cdr import encode_clock
from servo_ros.ros import clockwatch as cw

MS = 1_000_000
S = 1_000_000_000


class Wall:
    """A wall clock the test moves by hand [s]."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def watch(**kw: object) -> tuple[cw.ClockWatch, Counter[str], Wall]:
    counts: Counter[str] = Counter()
    wall = Wall()

    def count(key: str) -> None:
        counts[key] += 1

    return cw.ClockWatch(count, clock=wall, **kw), counts, wall  # type: ignore[arg-type]


def test_parse_clock_reads_the_cdr_and_refuses_what_is_not_a_clock() -> None:
    assert cw.parse_clock(encode_clock(1_500 * MS)) == 1_500 * MS
    assert cw.parse_clock(encode_clock(2**31 * S - 1)) == 2**31 * S - 1
    good = encode_clock(7 * MS)
    assert cw.parse_clock(good[:11]) == -1  # short
    assert cw.parse_clock(b'\x00\x00' + good[2:]) == -1  # big endian / not CDR LE
    assert cw.parse_clock(good[:8] + (10**9).to_bytes(4, 'little')) == -1  # nsec >= 1 s
    assert cw.parse_clock(good[:4] + (-1).to_bytes(4, 'little', signed=True) + good[8:]) == -1


def test_backwards_zero_and_absurd_clocks_are_refused_and_counted() -> None:
    w, counts, wall = watch()
    assert w.take(1_000 * MS)  # the first value, whatever it is
    wall.t += 0.001
    assert w.take(1_001 * MS) and w.take(1_001 * MS)  # equal: taken, no progress
    assert not w.take(500 * MS)  # 0.5 s back
    assert not w.take(0)  # zero
    assert not w.take(1_001 * MS + 1_000 * S)  # 1000 s ahead, 1 ms of wall after the last
    assert not w.take(2**31 * S - 1)  # 2**31 s
    assert w.take(1_002 * MS) and w.last_ns == 1_002 * MS  # the real clock goes on
    assert counts == {'rejected.clock_past': 2, 'rejected.clock_future': 2}
    assert w.rejected == {'clock_past': 2, 'clock_future': 2, 'clock_malformed': 0}
    assert w.feed(b'\x00\x01\x00') == -1 and counts['rejected.clock_malformed'] == 1
    assert w.feed(encode_clock(1_003 * MS)) == 1_003 * MS


def test_the_allowed_advance_grows_with_the_wall_time() -> None:
    # max_jump + rate * wall: 10 s + 1000 s/s x 2 s = 2010 s after 2 s without a clock
    w, counts, wall = watch()
    assert w.take(0) and w.take(round(cw.MAX_JUMP_S * S))  # exactly max_jump: taken
    wall.t += 2.0
    t = w.last_ns
    assert not w.take(t + 2_011 * S)
    assert w.take(t + 2_009 * S)
    assert counts == {'rejected.clock_future': 1, 'clock_stalls': 1}  # 2 s without progress


def test_with_an_origin_the_first_value_is_checked_too() -> None:
    # the reference in lockstep: starts at 0, at most AHEAD + 1 = 251 samples per step
    w, counts, _ = watch(origin_ns=0, max_jump_ns=251 * MS, rate=0.0)
    assert not w.take(2**31 * S - 1) and not w.started
    assert w.take(0) and w.started
    assert w.take(251 * MS)
    assert not w.take(503 * MS)  # 252 samples on
    assert counts == {'rejected.clock_future': 2}


def test_a_stall_is_counted_once_reported_and_cleared() -> None:
    w, counts, wall = watch(end_ns=4_999 * MS)
    assert w.status(wall.t) == (cw.OK, '')  # no clock yet: nothing expected
    w.take(10 * MS)
    wall.t += cw.STALL_S / 2
    assert w.status(wall.t)[0] == cw.OK
    wall.t += cw.STALL_S
    level, why = w.status(wall.t)
    assert level == cw.WARN and why.startswith('/clock stalled at 0.010 s')
    wall.t += 1.0
    assert w.status(wall.t)[0] == cw.WARN
    assert counts == {'clock_stalls': 1}  # one stall, however many reports see it
    w.take(11 * MS)  # resumes
    assert counts == {'clock_stalls': 1}
    level, why = w.status(wall.t)
    assert level == cw.WARN and why.endswith('resumed')
    for k in range(12, 23):  # the clock goes on: OK once the hold is over
        wall.t += cw.HOLD_S / 10
        w.take(k * MS)
    assert w.status(wall.t) == (cw.OK, '')
    assert counts == {'clock_stalls': 1}


def test_a_stall_no_report_saw_is_counted_when_the_clock_moves_again() -> None:
    w, counts, wall = watch()
    w.take(10 * MS)
    wall.t += 2 * cw.STALL_S
    w.take(11 * MS)
    assert counts == {'clock_stalls': 1}
    assert w.status(wall.t) == (
        cw.WARN,
        f'/clock stalled for {2 * cw.STALL_S:.1f} s (wall), resumed',
    )


def test_no_stall_at_the_end_of_the_run() -> None:
    w, counts, wall = watch(end_ns=4_999 * MS)
    w.take(4_999 * MS)  # the last sample
    wall.t += 10.0
    assert w.status(wall.t) == (cw.OK, '') and not counts


def test_a_restarted_source_is_adopted_garbage_never_is() -> None:
    w, counts, wall = watch()
    w.take(5 * S)
    # garbage: the same backwards value again and again (a stalled injector) -- never adopted
    for _ in range(3 * cw.RESYNC_COUNT):
        wall.t += 0.01
        assert not w.take(4 * S)
    # a source restarted at 0 that advances: adopted after RESYNC_COUNT values over RESYNC_S
    taken = []
    for k in range(1, 3 * cw.RESYNC_COUNT):
        wall.t += 2 * cw.RESYNC_S / cw.RESYNC_COUNT
        taken.append(w.take(k * MS))
    first = taken.index(True)
    assert first == cw.RESYNC_COUNT  # the first value starts the streak
    assert all(taken[first:])
    assert counts['clock_resyncs'] == 1


@pytest.mark.parametrize(
    ('level', 'message', 'want'),
    [
        (0, 'ok', (1, 'X')),
        (1, 'saturated', (1, 'saturated; X')),
        (2, 'watchdog', (2, 'watchdog; X')),
    ],
)
def test_merge_raises_the_level_and_names_the_cause(
    level: int, message: str, want: tuple[int, str]
) -> None:
    w, _, wall = watch()
    w.take(S)
    w.take(0)
    why = w.status(wall.t)[1]
    assert why == '/clock rejected: 1 backwards, 0 far ahead, 0 malformed'
    assert w.merge(level, message, wall.t) == (want[0], want[1].replace('X', why))


def test_run_end_from_the_parameters() -> None:
    assert cw.run_end_ns({'sample_period': 1e-3, 'duration': 5.0}) == 4_999 * MS
    assert cw.run_end_ns({'sample_period': 1e-3}) is None
