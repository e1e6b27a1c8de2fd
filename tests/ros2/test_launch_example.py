"""The ``launch_testing`` example (examples/launch_testing) run by ``launch_test``, as a user does.

The example starts the loop with its launch file and judges the run from the topics (table
states flow, the launch ends by itself, healthy ``/diagnostics``, the monitor's converged
verdict, exit codes).  Run here as a user runs it, and also on a run that must fail (the
conventional allocation diverges), so that the example is known to catch a bad run.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from .helpers import Ros2

pytestmark = [pytest.mark.ros, pytest.mark.ros2_tools, pytest.mark.slow, pytest.mark.timeout(1800)]

EXAMPLE = Path(__file__).resolve().parents[2] / 'examples' / 'launch_testing'
TEST_FILE = EXAMPLE / 'test_servo_loop_launch.py'
TIMEOUT = 900.0


def test_launch_test_example_passes(ros2: Ros2) -> None:
    res = ros2.tool('launch_test', str(TEST_FILE), timeout=TIMEOUT, check=False)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-6000:]
    for name in (
        'test_1_the_loop_publishes',
        'test_2_the_launch_ends_by_itself',
        'test_3_diagnostics_healthy_and_converged',
        'test_every_process_exited_0',
    ):
        assert f'{name} ' in out, name
    assert 'FAILED' not in out
    assert 'converged: |theta - theta_ref| within 1 arcsec' in out


def test_launch_test_example_fails_a_diverging_run(ros2: Ros2) -> None:
    res = ros2.tool(
        'launch_test', str(TEST_FILE), 'scenario:=conventional', timeout=TIMEOUT, check=False
    )
    out = res.stdout + res.stderr
    assert res.returncode != 0, out[-6000:]
    assert 'servo_ros/monitor reported ERROR during the run' in out, out[-6000:]
