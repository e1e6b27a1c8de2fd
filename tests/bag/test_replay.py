"""The options and the result of a replay (servo_ros.bag.replay): validated, one line."""

from __future__ import annotations

from pathlib import Path

import pytest

from servo_ros.bag.replay import ReplayOptions, ReplayResult, summary_line
from servo_ros.errors import ConfigError


@pytest.mark.parametrize(
    ('kw', 'word'),
    [
        ({'rate': 0.0}, "'rate'"),
        ({'rate': 1e4}, "'rate'"),
        ({'start_offset': -1.0}, "'start_offset'"),
        ({'duration': float('nan')}, "'duration'"),
        ({'wait_subscribers': -1}, "'wait_subscribers'"),
        ({'wait_timeout': 0.0}, "'wait_timeout'"),
        ({'flow_window': -1}, "'flow_window'"),
        ({'ack_timeout': 4000.0}, "'ack_timeout'"),
        ({'topics': ('joint_states',)}, 'absolute'),
        ({'capture': ('turntable/command',)}, 'absolute'),
    ],
)
def test_options_name_the_bad_value(tmp_path: Path, kw: dict[str, object], word: str) -> None:
    with pytest.raises(ConfigError, match=word):
        ReplayOptions(bag=tmp_path, **kw)  # type: ignore[arg-type]


def test_defaults_are_valid(tmp_path: Path) -> None:
    o = ReplayOptions(bag=tmp_path)
    assert (o.rate, o.loop, o.topics, o.flow_window) == (1.0, False, (), 100)


def test_summary_line_counts_the_clock_apart() -> None:
    r = ReplayResult(
        published={'/clock': 7, '/turntable/joint_states': 5, '/reference': 5},
        passes=1,
        first_clock_ns=0,
        last_clock_ns=6_000_000,
        bag_span_s=0.006,
        wall_s=0.0061,
        max_lateness_s=0.0,
        flow_wait_s=0.0,
        flow_timeouts=0,
        interrupted=False,
    )
    line = summary_line(r)
    assert line.startswith('done: 10 messages on 2 topics + 7 clock, 1 pass(es)')
    assert r.to_dict()['published'] == r.published
