"""The monitor node: live, the conventional allocation diverges and the monitor says so;
in-process, what it does with invalid samples, gaps and refused parameter events."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from servo_ros.cdr import decode_joint_state, encode_joint_state
from servo_ros.core.signals import controller_state_names
from servo_ros.nodes.monitor import DIVERGE, LYAPUNOV_NAMES, MonitorNode
from servo_ros.ros.domain import allocate_domain
from servo_ros.ros.node import WARN
from servo_ros.ros.run_options import RunOptions
from tests.nodes.loop_helpers import GENEROUS_TIMEOUTS, offline, plant_log, run_loop, write

pytestmark = pytest.mark.ros


@pytest.fixture(autouse=True)
def _localhost(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def test_conventional_allocation_raises_the_divergence_alarm(tmp_path: Path) -> None:
    extra = write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS)
    # Wang 1979 section III: the amplifier saturates first and the loop runs away; simulate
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


# -- in-process: the monitor's input validation, gap detection and parameter events ----------
@pytest.fixture
def monitor(monkeypatch: pytest.MonkeyPatch) -> Iterator[MonitorNode]:
    """A monitor node (default parameters: lockstep, h = 1 ms, 5 s) fed by hand."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    did, lock = allocate_domain()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=did, signal_handler_options=SignalHandlerOptions.NO)
    node = MonitorNode(context=ctx, cli_args=['--ros-args', '-p', 'region_directions:=100'])
    try:
        yield node
    finally:
        node.destroy_node()
        ctx.try_shutdown()
        lock.close()


MS = 1_000_000  # the stamp step of h = 1 ms [ns]


def _names(node: MonitorNode) -> list[str]:
    return list(controller_state_names(node.cert.params.derivative.n_states))


def _sample(
    node: MonitorNode, stamp: int, value: float = 1e-3, *, names: list[str] | None = None
) -> bytes:
    """A /controller/state payload: ``delta = value``, everything else 0 (or all ``value``
    when it is not finite or huge)."""
    names = _names(node) if names is None else names
    row = dict.fromkeys(names, value if not math.isfinite(value) or value > 1 else 0.0)
    row['delta'] = value
    return encode_joint_state(stamp, names, list(row.values()), [], [])


def _published(node: MonitorNode) -> list[bytes]:
    out: list[bytes] = []
    node._send = out.append  # type: ignore[method-assign]
    return out


def _column(rows: list[bytes], name: str) -> list[float]:
    i = LYAPUNOV_NAMES.index(name)
    return [decode_joint_state(r)[2][i] for r in rows]


def test_monitor_rejects_invalid_samples_without_evaluating_them(monitor: MonitorNode) -> None:
    out = _published(monitor)
    names = _names(monitor)
    for k in range(3):
        monitor._on_state(_sample(monitor, k * MS))
    bad = [
        _sample(monitor, 3 * MS, math.nan),  # non_finite
        _sample(monitor, 3 * MS, -math.inf),  # non_finite
        _sample(monitor, 3 * MS, 1e300),  # out_of_range (garbage injector's 'huge')
        encode_joint_state(3 * MS, names, [], [], []),  # malformed: no values
        encode_joint_state(3 * MS, names, [0.0] * (len(names) + 1), [], []),  # malformed
        _sample(monitor, 3 * MS, names=['garbage'] * len(names)),  # malformed: names
        b'\x00\x01\x00\x00\x01',  # malformed: truncated CDR
        _sample(monitor, 1 * MS),  # past
        _sample(monitor, 2 * MS),  # past (the same stamp again)
        _sample(monitor, 5000 * MS),  # future: the run (5 s) ends with stamp 4999 ms
    ]
    for data in bad:
        monitor._on_state(data)
    monitor._on_state(_sample(monitor, 3 * MS))
    monitor.finish()
    c = monitor.counters
    assert monitor.rejections() == {
        'non_finite': 2,
        'out_of_range': 1,
        'malformed': 4,
        'past': 2,
        'future': 1,
    }
    assert c['samples'] == 4 and len(out) == 4  # only the valid ones were evaluated
    assert all(math.isfinite(v) for v in _column(out, 'V'))
    assert monitor.alarms == {} and c.get('missing_samples', 0) == 0
    level, message, _ = monitor.health()
    assert level == WARN and 'rejected 10 input(s)' in message and 'non_finite 2' in message


def test_monitor_counts_gaps_and_takes_no_derivative_across_them(monitor: MonitorNode) -> None:
    out = _published(monitor)
    stamps = [0, 1, 2, 5, 6, 10, 11]  # [ms]: 3, 4 missing, then 7, 8, 9
    for s in stamps:
        monitor._on_state(_sample(monitor, s * MS, 1e-3 + 1e-6 * s))
    monitor.finish()
    assert monitor.count_of('missing_samples') == 5 and monitor.alarms == {}
    assert monitor.n_gaps == 2 and monitor.gaps == [(0.003, 2), (0.007, 3)]
    meas = _column(out, 'dVdt_measured')
    after_gap = [math.isnan(m) for m in meas]
    assert after_gap == [True, False, False, True, False, True, False]  # first, 5 ms, 10 ms
    level, message, vals = monitor.health()
    assert level == WARN
    assert '2 gap(s)' in message and '5 sample(s) missing' in message
    assert 't = 0.007000 s: 3 missing' in message
    assert vals['gaps'] == 2 and vals['last_gap_missing'] == 3
    assert monitor.summary()['gaps'] == [{'t': 0.003, 'missing': 2}, {'t': 0.007, 'missing': 3}]


def test_monitor_counts_the_samples_missing_before_the_first_in_lockstep(
    monitor: MonitorNode,
) -> None:
    monitor._on_state(_sample(monitor, 4 * MS))  # lockstep stamps start at 0: 0..3 missing
    assert monitor.count_of('missing_samples') == 4 and monitor.gaps == [(0.0, 4)]


def _event(**values: object) -> ParameterEvent:
    ev = ParameterEvent()
    ev.node = '/controller'
    ev.changed_parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
    return ev


def test_monitor_counts_refused_parameter_events(monitor: MonitorNode) -> None:
    kg = float(monitor.values['kg'])  # type: ignore[arg-type]
    for values in (
        {'kg': math.nan},  # rclpy: NaN is outside the descriptor range ...
        {'kg': 1e300},  # ... and so is 1e300
        {'kg': 'garbage'},  # rclpy: a string for a double
        {'lead_stages': 3},  # rclpy: read-only
        {'tau_pole': 0.1},  # the node: tau_pole below tau_zero is no loop
    ):
        monitor._on_event(_event(**values))
    unset = _event(kg=1.0)
    unset.changed_parameters[0].value.type = 0  # PARAMETER_NOT_SET: would undeclare kg
    monitor._on_event(unset)
    assert monitor.rejections() == {'parameter': 6}
    assert monitor.values['kg'] == kg and monitor.count_of('parameter_changes') == 0
    level, message, _ = monitor.health()
    assert level == WARN and 'last refused /controller parameter event' in message
    # a valid change is followed, a repeated one (no difference) is no request at all
    monitor._on_event(_event(kg=2 * kg))
    monitor._on_event(_event(kg=2 * kg))
    assert monitor.values['kg'] == 2 * kg and monitor.count_of('parameter_changes') == 1
    assert monitor.rejections() == {'parameter': 6}
    # events of other nodes and of parameters the monitor does not have are ignored
    other = _event(kg=math.nan)
    other.node = '/plant'
    monitor._on_event(other)
    monitor._on_event(_event(stale_timeout=-1.0))
    assert monitor.rejections() == {'parameter': 6}
