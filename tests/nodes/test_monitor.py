"""The monitor node live: the conventional allocation diverges and the monitor says so."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from servo_ros.nodes.launcher import RunOptions
from servo_ros.nodes.monitor import DIVERGE
from tests.nodes.loop_helpers import GENEROUS_TIMEOUTS, offline, plant_log, run_loop, write

pytestmark = pytest.mark.ros


@pytest.fixture(autouse=True)
def _localhost(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def test_conventional_allocation_raises_the_divergence_alarm(tmp_path: Path) -> None:
    extra = write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS)
    # seed 000 section III: the amplifier saturates first and the loop runs away; simulate
    # passes V0 * DIVERGE between t = 2 s and 3 s, so 4 s is enough
    out, lr = run_loop(
        RunOptions(
            scenario='conventional', duration=4.0, extra_files=(extra,), run_dir=tmp_path / 'run'
        )
    )
    assert out['converged'] is False
    mon = lr.summaries()['monitor']
    assert mon['worst_level'] == 'ERROR'
    assert set(mon['alarms']) == {'diverging'}  # the certificate itself is never contradicted
    assert any(a.startswith('monitor: diverging') for a in out['alarms'])
    s = offline('conventional', (extra,), 4.0)
    assert np.array_equal(plant_log(lr.run_dir)['theta'], s.theta)
    assert out['max_V'] > DIVERGE * mon['V_first']
    assert mon['counters']['samples'] == s.steps
    assert mon['counters']['saturated_samples'] == int(
        np.count_nonzero(s.amp_sat | s.int_sat | s.power_sat)
    )
