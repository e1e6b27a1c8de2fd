"""The loop against the floor (tools.bench.floor): the rule that explains overruns and
missed steps, on constructed period errors (no timing involved)."""

from __future__ import annotations

import numpy as np
import pytest

from tools.bench.floor import OVERRUN_US, SAME_SIZE, against_floor, period_errors_us


def _floor(stalls: list[float], duration: float) -> dict[str, object]:
    return {'duration_s': duration, 'stalls_us': sorted(stalls), 'steps': 1000}


def test_period_errors_are_the_distance_from_the_period() -> None:
    t = np.array([0.0, 1e-3, 2.5e-3, 3.4e-3])
    np.testing.assert_allclose(period_errors_us(t, 1e-3), [0.0, 500.0, 100.0], atol=1e-9)
    assert period_errors_us(np.array([1.0]), 1e-3).size == 0


def test_an_overrun_is_explained_by_as_many_floor_stalls_of_its_size() -> None:
    loop = np.array([10.0, 2000.0, 900.0, 20.0, 150.0])  # overruns: 2000, 900, 150
    # the floor ran half as long: each of its stalls counts twice over the loop's run
    cmp = against_floor(
        loop, loop_duration=2.0, missed=0, latency_p50_us=200.0, floor=_floor([1000.0], 1.0)
    )
    assert cmp['loop']['overruns'] == 3
    # 2000: 2 floor stalls >= 1000 scaled >= rank 1; 900: >= 450 -> 2 >= rank 2;
    # 150: >= 75 -> 2 < rank 3: unexplained
    assert cmp['unexplained_overruns'] == 1
    assert 'stalls_us' not in cmp['floor']


def test_a_quiet_floor_explains_nothing() -> None:
    loop = np.array([5.0, 3000.0, 5.0, 400.0])
    cmp = against_floor(
        loop, loop_duration=1.0, missed=7, latency_p50_us=300.0, floor=_floor([], 1.0)
    )
    assert (cmp['unexplained_overruns'], cmp['unexplained_missed']) == (2, 7)


@pytest.mark.parametrize(('stall', 'explained'), [(699.0, 0), (700.0, 2), (5000.0, 2)])
def test_a_missed_step_needs_a_stall_of_the_answers_slack(stall: float, explained: int) -> None:
    """Slack = h - latency p50 = 1000 - 300 us; two stalls over an equal run explain two."""
    cmp = against_floor(
        np.zeros(10),
        loop_duration=1.0,
        missed=5,
        latency_p50_us=300.0,
        floor=_floor([stall, stall], 1.0),
    )
    assert cmp['unexplained_missed'] == 5 - explained
    assert cmp['missed_slack_us'] == pytest.approx(700.0)


def test_the_rule_names_its_constants() -> None:
    cmp = against_floor(
        np.zeros(3), loop_duration=1.0, missed=0, latency_p50_us=None, floor=_floor([], 1.0)
    )
    assert f'{OVERRUN_US:g} us' in cmp['rule'] and f'{SAME_SIZE:g} e' in cmp['rule']
    assert cmp['unexplained_missed'] == 0
