"""The reference node: exact sample times for a moving profile, and the seed 002 figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from servo_ros.core.analysis import closed_loop_response
from servo_ros.core.config import load_scenario
from servo_ros.core.tracking import tracking_spec
from servo_ros.interface import TRACKING
from servo_ros.nodes.launcher import LoopRun, RunOptions
from servo_ros.nodes.topics import LATCHED_QOS
from tests.nodes.loop_helpers import (
    GENEROUS_TIMEOUTS,
    assert_no_process_left,
    offline,
    plant_log,
    write,
)

pytestmark = pytest.mark.ros


@pytest.fixture(autouse=True)
def _localhost(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def test_sine_reference_matches_simulate_and_publishes_the_tracking_figures(
    tmp_path: Path,
) -> None:
    extra = write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS)
    opts = RunOptions(
        scenario='sine_tracking',
        duration=2.0,
        composed=True,
        extra_files=(extra,),
        run_dir=tmp_path / 'run',
    )
    got: list[DiagnosticStatus] = []
    with LoopRun(opts) as lr:
        lr.probe.create_subscription(DiagnosticStatus, TRACKING, got.append, LATCHED_QOS)
        lr.wait_ready()
        assert lr.wait_done(120)
        lr.spin(0.2)
    assert_no_process_left(lr.run_dir)
    # theta_ref(k h) is Profile.sample(k * h) in both: a sine makes any time error visible
    s = offline('sine_tracking', (extra,), 2.0)
    assert np.array_equal(plant_log(lr.run_dir)['theta'], s.theta)
    assert len(got) == 1  # latched: published once
    vals = {kv.key: kv.value for kv in got[0].values}
    scn = load_scenario('sine_tracking', extra_files=(extra,))
    ref = scn.values['reference']

    def r_of_t(t: np.ndarray) -> np.ndarray:
        return np.vectorize(lambda x: scn.profile.sample(float(x))[0])(t)

    spec = tracking_spec(
        r_of_t,
        float(ref['tracking_period']),
        float(ref['tracking_eps_r']),
        lambda w: closed_loop_response(scn.loop, w),
    )
    assert int(vals['nu']) == spec.nu
    # published with 12 significant digits: relative rounding <= 5e-12
    for key in ('omega_s', 'predicted_max_error', 'error_budget', 'harmonic_error'):
        assert float(vals[key]) == pytest.approx(getattr(spec, key), rel=1e-11), key
    assert vals['meets_spec'] == ('true' if spec.meets_spec else 'false')
