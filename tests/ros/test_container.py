"""Determinism: the loop as four processes and composed in one process, against simulate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from servo_ros.ros.run_options import RunOptions
from tests.nodes.loop_helpers import GENEROUS_TIMEOUTS, offline, plant_log, run_loop, write

pytestmark = pytest.mark.ros


@pytest.fixture(autouse=True)
def _localhost(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def test_two_lockstep_runs_are_identical_and_equal_simulate(tmp_path: Path) -> None:
    extra = write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS)
    logs = []
    for composed in (False, True):
        out, lr = run_loop(
            RunOptions(
                scenario='large_step',
                composed=composed,
                extra_files=(extra,),
                run_dir=tmp_path / f'c{composed}',
            )
        )
        assert out['converged'] is True
        assert out['alarms'] == []  # no watchdog, no rejection, no monitor alarm
        assert out['steps'] == 5000
        logs.append(plant_log(lr.run_dir))
    a, b = logs
    for k in ('stamp_ns', 'theta', 'omega', 'drive', 'applied'):
        assert np.array_equal(a[k], b[k]), k
    s = offline('large_step', (extra,))
    # same Controller.step / Plant.step calls with the same floats: bit-identical
    assert np.array_equal(a['theta'], s.theta)
    assert np.array_equal(a['drive'], s.drive)
    assert np.array_equal(a['stamp_ns'], np.arange(s.steps, dtype=np.int64) * 1_000_000)
