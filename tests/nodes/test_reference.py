"""The reference node: exact sample times for a moving profile, and the Han 1999 figures."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.signals import SignalHandlerOptions

from servo_ros.core.analysis import closed_loop_response
from servo_ros.core.config import load_scenario
from servo_ros.core.tracking import tracking_spec
from servo_ros.interface import TRACKING
from servo_ros.nodes.reference import AHEAD, MAX_JUMP, ReferenceNode
from servo_ros.ros.domain import allocate_domain
from servo_ros.ros.launcher import LoopRun
from servo_ros.ros.node import OK, WARN
from servo_ros.ros.qos import LATCHED_QOS, STEP_DEPTH
from servo_ros.ros.run_options import RunOptions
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


@pytest.fixture
def reference(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[ReferenceNode, list[int]]]:
    """A lockstep reference node in its own context; the stamps [ns] it publishes from now on."""
    did, lock = allocate_domain()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=did, signal_handler_options=SignalHandlerOptions.NO)
    node = ReferenceNode(context=ctx)
    stamps: list[int] = []
    node._send = lambda data: stamps.append(node._decode(data)[0])
    try:
        yield node, stamps
    finally:
        node.destroy_node()
        ctx.try_shutdown()
        lock.close()


def _clock(node: ReferenceNode, k: int) -> bool:
    """The node receives ``/clock`` = sample ``k``; whether it took it."""
    t = k * node.h_ns
    if not node.clock_watch.take(t):
        return False
    node.on_clock(t)
    return True


def test_a_clock_that_ran_ahead_gets_every_reference_late_not_none(
    reference: tuple[ReferenceNode, list[int]],
) -> None:
    # an external controller need not wait for references: its plant runs on while the
    # reference node is starved (measured: 564 samples past it), and no reference may be lost
    node, stamps = reference
    h = node.h_ns
    assert node.next_k == AHEAD + 1  # 0 .. AHEAD went out at start-up
    assert _clock(node, 100)
    assert _clock(node, 100 + MAX_JUMP)  # the furthest a clock may move at once
    assert stamps == [k * h for k in range(AHEAD + 1, 100 + MAX_JUMP + AHEAD + 1)]
    assert not _clock(node, 101 + 2 * MAX_JUMP)  # one sample further: refused, not taken
    assert node.count_of('rejected.clock_future') == 1
    assert node.count_of('skipped') == 0
    assert node.health()[0] == OK


def test_at_most_one_history_goes_out_at_once_and_the_rest_is_counted(
    reference: tuple[ReferenceNode, list[int]],
) -> None:
    # a resynced clock (a source that restarted far ahead) may be any distance on
    node, stamps = reference
    k_to = 10 * STEP_DEPTH
    node._publish(k_to)
    assert stamps == [k * node.h_ns for k in range(k_to + 1 - STEP_DEPTH, k_to + 1)]
    assert node.count_of('skipped') == k_to + 1 - STEP_DEPTH - (AHEAD + 1)
    level, message, _ = node.health()
    assert level == WARN and 'references skipped' in message
